"""Save and load the link networks as plain arrays (.npz) plus JSON metadata; never pickles."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ...errors import ModelError
from ...robot.arm import Robot
from .network import LinkSDF

SDF_ARRAYS, SDF_META = "sdf.npz", "sdf.json"


def save_sdf(net: LinkSDF, robot: Robot, meta: dict, folder: Path) -> None:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / SDF_ARRAYS, **net.to_arrays())
    meta = {
        "robot": robot.name,
        "fingerprint": robot.fingerprint,
        "bodies": robot.bodies,
        "architecture": {
            "hidden": net.hidden,
            "layers": net.layers,
            "activation": net.act_name,
            "inputs": "body-frame point, normalised (p - centre) / scale",
            "output": "sphere prior |p - c| - r plus scale * MLP residual",
        },
        **meta,
    }
    (folder / SDF_META).write_text(json.dumps(meta, indent=2))


def read_meta(folder: Path, filename: str, robot: Robot) -> dict:
    """Metadata of a model file, checked against the robot it is loaded for."""
    path = Path(folder) / filename
    if not path.is_file():
        raise ModelError(f"model metadata not found: {path}; train it with `planner train ... --robot {robot.name}`")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ModelError(f"{path} is not valid JSON: {exc}") from exc
    if meta.get("robot") != robot.name or meta.get("fingerprint") != robot.fingerprint:
        raise ModelError(
            f"{path} was trained for robot '{meta.get('robot')}' (fingerprint {meta.get('fingerprint')}), "
            f"not for '{robot.name}' (fingerprint {robot.fingerprint})"
        )
    return meta


def load_arrays(path: Path) -> dict[str, np.ndarray]:
    if not Path(path).is_file():
        raise ModelError(f"model arrays not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except (ValueError, OSError) as exc:
        raise ModelError(f"could not read {path} as plain arrays: {exc}") from exc


def load_sdf(folder: Path, robot: Robot) -> tuple[LinkSDF, dict]:
    meta = read_meta(folder, SDF_META, robot)
    arrays = load_arrays(Path(folder) / SDF_ARRAYS)
    if arrays["W0"].shape[0] != robot.K:
        raise ModelError(f"{folder} holds {arrays['W0'].shape[0]} body networks; {robot.name} has {robot.K} bodies")
    return LinkSDF.from_arrays(arrays, meta["architecture"]["activation"]), meta
