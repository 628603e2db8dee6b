"""Shared fixtures: seeded generators, robots loaded once per session, one torch thread."""

import numpy as np
import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def panda():
    import planner

    return planner.Robot.load("panda")


@pytest.fixture(scope="session")
def ur5():
    import planner

    return planner.Robot.load("ur5")
