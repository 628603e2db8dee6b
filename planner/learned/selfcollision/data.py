"""Self-collision data: configurations labelled by the exact check (here or on a Dask cluster), cached, and the
training set's bisected pairs next to the boundary."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ... import parallel
from ...cache import Cache
from ...errors import RobotError
from ...files import save_npz
from ...resources import cache_dir
from ...robot.arm import Robot
from .features import normalise
from .settings import COLLIDING, FREE, SPLITS, SelfCollisionSettings

LABEL_CHUNK = 2_000  # configurations per labelling task on a Dask cluster (about 0.2 s of exact checks)


def _robot_ref(robot: Robot) -> tuple:
    """What a worker needs to rebuild ``robot``: name, URDF, SRDF, tool frame, locked joints, fingerprint."""
    srdf = None if robot.srdf_path is None else str(robot.srdf_path)
    locked = tuple(sorted(robot.locked.items()))
    return robot.name, str(robot.urdf_path), srdf, robot.tool_frame, locked, robot.fingerprint


def _build_worker_robot(ref: tuple) -> Robot:
    """The robot of ``ref`` in this (worker) process: the shared named robot when it is the same, else rebuilt from
    the files (which must be at the same paths on the worker's machine)."""
    from ...robot.arm import ROBOTS, shared_robot

    name, urdf, srdf, tool_frame, locked, fingerprint = ref
    if name in ROBOTS:
        robot = shared_robot(name)
        own_srdf = None if robot.srdf_path is None else robot.srdf_path.name
        same_srdf = own_srdf == (None if srdf is None else Path(srdf).name)
        if robot.fingerprint == fingerprint and robot.tool_frame == tool_frame and same_srdf:
            return robot
    robot = Robot(name, Path(urdf), None if srdf is None else Path(srdf), tool_frame, dict(locked))
    if robot.fingerprint != fingerprint:
        raise RobotError(f"the worker's {urdf} is not the file the labelling run was given (fingerprints differ)")
    return robot


_worker_robots: Cache[tuple, Robot] = Cache(_build_worker_robot, "robots of labelling tasks")


def _label_chunk(ref: tuple, q: np.ndarray) -> np.ndarray:
    """(B,) bool: exact self-collision of configurations (B, n) (a task: the robot is built once per process)."""
    robot = _worker_robots(ref)
    return np.array([robot.in_self_collision(x) for x in q], dtype=bool)


def label_configurations(robot: Robot, q: np.ndarray, desc: str = "label", progress: bool = False) -> np.ndarray:
    """(B,) int8 labels of configurations (B, n) by the exact check: +1 free, -1 colliding. On a Dask cluster
    (``parallel.current()``) in chunks of ``LABEL_CHUNK`` configurations; the same labels either way."""
    runner = parallel.current()
    if runner.distributed:
        tasks = [(_robot_ref(robot), q[s]) for s in parallel.chunks(len(q), LABEL_CHUNK)]
        parts = runner.map(_label_chunk, tasks, desc=desc, progress=progress)
        hits = np.concatenate(parts) if parts else np.zeros(0, bool)
    else:
        from tqdm.auto import tqdm  # labelling and training only: planning imports this module without it

        bar = tqdm(q, desc=desc, disable=not progress, unit="cfg", mininterval=0.5)
        hits = np.array([robot.in_self_collision(x) for x in bar], dtype=bool)
    return np.where(hits, COLLIDING, FREE).astype(np.int8)


def _cached(robot: Robot, name: str, spec: dict, make) -> dict[str, np.ndarray]:
    """Arrays from cache_dir()/selfcollision/, keyed by ``spec`` and the robot's fingerprint; else ``make()``."""
    key = hashlib.sha256((json.dumps(spec, sort_keys=True) + robot.fingerprint).encode()).hexdigest()[:12]
    folder = cache_dir() / "selfcollision"
    path = folder / f"{robot.name}-{name}-{key}.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    arrays = make()
    save_npz(path, **arrays)
    return arrays


def uniform_split(robot: Robot, split: str, count: int, seed: int, progress: bool = True) -> dict[str, np.ndarray]:
    """``count`` configurations uniform within the limits, labelled; one independent rng stream per split.

    Returns {"q": (count, n) rad/m, "y": (count,) int8, +1 free / -1 colliding}; cached.
    """

    def make():
        q = robot.random_configurations(count, np.random.default_rng([seed, SPLITS[split]]))
        return {"q": q, "y": label_configurations(robot, q, f"label {split}", progress)}

    return _cached(robot, split, {"split": split, "count": count, "seed": seed}, make)


def boundary_pairs(
    robot: Robot, q: np.ndarray, y: np.ndarray, count: int, steps: int, progress: bool = True
) -> dict[str, np.ndarray]:
    """2 * count configurations next to the self-collision boundary, from labelled uniform samples.

    Each colliding configuration is paired with its nearest free neighbours (normalised coordinates;
    first neighbours of every colliding configuration, then second ones, ... until ``count`` pairs);
    each segment is bisected ``steps`` times with the exact check and both ends of the last bracket
    are returned: {"q": (2 count, n), "y": (2 count,) int8}, colliding ends first.
    """
    colliding, free = q[y == COLLIDING], q[y == FREE]
    if count == 0 or len(colliding) == 0 or len(free) == 0:
        return {"q": np.empty((0, robot.n)), "y": np.empty(0, np.int8)}
    per = min(math.ceil(count / len(colliding)), len(free))
    x = normalise(q, robot.lower, robot.upper, "symmetric", robot.continuous)
    _, idx = cKDTree(x[y == FREE]).query(x[y == COLLIDING], k=per)
    idx = idx.reshape(len(colliding), per)
    order = np.argsort(np.arange(idx.size) % per, kind="stable")[:count]  # rank-major: all 1st neighbours first
    a, b = colliding[order // per], free[idx.ravel()[order]]  # a colliding, b free
    for step in range(steps):
        mid = 0.5 * (a + b)
        hit = label_configurations(robot, mid, f"bisect {step + 1}/{steps}", progress)[:, None] == COLLIDING
        a, b = np.where(hit, mid, a), np.where(hit, b, mid)
    return {"q": np.vstack([a, b]), "y": np.r_[np.full(len(a), COLLIDING), np.full(len(b), FREE)].astype(np.int8)}


def make_dataset(robot: Robot, settings: SelfCollisionSettings, progress: bool = True) -> dict[str, np.ndarray]:
    """Train (uniform + boundary), validation and test (plain uniform) sets, labelled and cached.

    Keys: ``train_q`` (N, n), ``train_y`` (N,) int8 (+1 free, -1 colliding), ``train_boundary`` (N,) bool
    (True for bisected samples), ``validation_q``, ``validation_y``, ``test_q``, ``test_y``.
    """
    s = settings
    train = uniform_split(robot, "train", s.train, s.seed, progress)
    spec = {"train": s.train, "seed": s.seed, "boundary": s.boundary, "steps": s.bisection_steps}
    near = _cached(
        robot,
        "boundary",
        spec,
        lambda: boundary_pairs(robot, train["q"], train["y"], s.boundary, s.bisection_steps, progress),
    )
    val = uniform_split(robot, "validation", s.validation, s.seed, progress)
    test = uniform_split(robot, "test", s.test, s.seed, progress)
    return {
        "train_q": np.vstack([train["q"], near["q"]]),
        "train_y": np.r_[train["y"], near["y"]],
        "train_boundary": np.r_[np.zeros(len(train["y"]), bool), np.ones(len(near["y"]), bool)],
        "validation_q": val["q"],
        "validation_y": val["y"],
        "test_q": test["q"],
        "test_y": test["y"],
    }
