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
