"""End-to-end: generate data, train, evaluate on independent data, write the model files."""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

from ...robot.arm import Robot
from .data import SdfDataSettings, load_or_generate
from .store import save_sdf
from .train import SdfTrainSettings, train


def train_sdf_model(
    robot: Robot,
    folder: Path,
    data_settings: SdfDataSettings,
    train_settings: SdfTrainSettings,
    n_jobs: int = 2,
    progress: bool = True,
    use_cache: bool = True,
    selfcollision: bool | None = None,
) -> dict:
    """Train and save ``sdf.npz`` + ``sdf.json`` into ``folder`` (``store.save_sdf``: the arrays, then the metadata,
    each atomically); returns the metadata written. ``selfcollision``: whether the model has a self-collision
    part (None: whether ``folder`` holds one already; see ``save_sdf``)."""
    start = time.perf_counter()
    data = load_or_generate(robot, data_settings, n_jobs=n_jobs, progress=progress, use_cache=use_cache)
    data_time = time.perf_counter() - start
    net, log = train(robot, data, train_settings, progress=progress)
    meta = {
        "data": {**asdict(data_settings), "generation_time_s": data_time},
        "training": log,
        "total_time_s": time.perf_counter() - start,
    }
    return save_sdf(net, robot, meta, folder, selfcollision)


def train_small_model(
    robot: Robot, folder: str | Path, points_per_body: int = 2000, configurations: int = 2000, seed: int = 3
) -> Path:
    """An SDF (``points_per_body`` per body, one epoch) and a self-collision SVM (``configurations`` per split) in
    ``folder``, in seconds: a smoke test of a new arm through the whole pipeline (``load_model(robot,
    folder=folder)`` loads it), not a model to plan with in earnest. Returns the folder."""
    from ..selfcollision import SelfCollisionSettings, train_selfcollision

    folder = Path(folder)
    data = SdfDataSettings(points_per_body=points_per_body)
    settings = SdfTrainSettings(max_epochs=1, time_budget_s=5)
    train_sdf_model(robot, folder, data, settings, n_jobs=1, progress=False, selfcollision=True)
    train_selfcollision(robot, SelfCollisionSettings.small(configurations, seed=seed), progress=False).save(folder)
    return folder
