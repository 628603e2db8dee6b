"""PerThread scratch: one value per thread, and an owner that builds it with its own method is freed by reference
counting alone (no cycle left to the cyclic collector: the soak grew 250 MB over 2,000 solves that way)."""

import gc
import threading
import weakref

import numpy as np
import pytest

from planner.scratch import PerThread


class _Owner:
    def __init__(self):
        self.scratch = PerThread(self._new)

    def _new(self) -> list:
        return []


def _freed_without_the_collector(make) -> bool:
    """Whether the object ``make()`` returns is gone as soon as its last reference is, with the collector off."""
    gc.collect()
    gc.disable()
    try:
        ref = weakref.ref(make())
        return ref() is None
    finally:
        gc.enable()


def test_each_thread_gets_its_own_value_and_keeps_it():
    owner = _Owner()
    mine = owner.scratch.get()
    assert owner.scratch.get() is mine
    theirs = []
    thread = threading.Thread(target=lambda: theirs.append(owner.scratch.get()))
    thread.start()
    thread.join()
    assert theirs[0] is not mine and theirs[0] == []


def test_an_owner_building_its_scratch_with_a_method_is_freed_by_reference_counting():
    def make():
        owner = _Owner()
        owner.scratch.get()
        return owner

    assert _freed_without_the_collector(make)


def test_a_plain_callable_is_kept():
    scratch = PerThread(lambda: np.zeros(3))
    assert scratch.get().shape == (3,)


@pytest.mark.parametrize("kind", ["scene", "cloud"])
def test_collision_checkers_are_freed_by_reference_counting(panda, kind):
    """A solve makes a checker per scene or cloud: with its Pinocchio data in a cycle, each waited for the
    collector."""
    from planner.world.cloud import CloudCollision
    from planner.world.collision import SceneCollision
    from planner.world.obstacle import Obstacle

    q = np.zeros(panda.n)
    pose = np.eye(4)
    pose[:3, 3] = [0.6, 0.0, 0.3]

    def make():
        if kind == "scene":
            checker = SceneCollision(panda, [Obstacle("box", (0.1, 0.1, 0.1), pose)])
            checker.clearance(q)
        else:
            checker = CloudCollision(panda, np.random.default_rng(0).uniform(0.4, 0.6, (200, 3)))
            checker.signed_clearance(q)
        return checker

    assert _freed_without_the_collector(make)


def test_numeric_rows_are_freed_by_reference_counting():
    """The optimiser's rows and their Jacobian callback: a strong reference back from the Jacobian kept every
    solve's rows for the collector."""
    import casadi as ca

    from planner.planning.rows import NumericRows

    sparsity = ca.Sparsity.dense(2, 3)

    def make():
        rows = NumericRows("r", 3, sparsity, lambda x: (np.array([x.sum(), x[0]]), ca.DM(sparsity, 1.0)))
        x = ca.MX.sym("x", 3)
        jac = ca.Function("j", [x], [ca.jacobian(rows(x), x)])
        assert np.allclose(np.array(jac(np.ones(3))), 1.0)
        return rows

    assert _freed_without_the_collector(make)
