"""Locate bundled data (models/, problems/) and example-robot-data, from a clone or an installed wheel."""

from __future__ import annotations

import os
import sys
from functools import cache
from pathlib import Path

from .errors import RobotError


def _data_root(name: str) -> Path:
    """``models`` or ``problems``: the clone's top level first, then the wheel's shared data."""
    here = Path(__file__).resolve().parent
    for candidate in (here.parent / name, Path(sys.prefix) / "share" / "planner" / name):
        if candidate.is_dir():
            return candidate
    return here.parent / name


def models_dir() -> Path:
    """Folder holding ``<robot>/model.json`` and its arrays."""
    return Path(os.environ.get("PLANNER_MODELS", _data_root("models")))


def problems_dir() -> Path:
    """Folder holding the bundled problem YAML files."""
    return _data_root("problems")


def cache_dir() -> Path:
    """Where generated data sets are cached (``PLANNER_CACHE``, default ``~/.cache/planner``)."""
    path = Path(os.environ.get("PLANNER_CACHE", Path.home() / ".cache" / "planner"))
    path.mkdir(parents=True, exist_ok=True)
    return path


PANDA_URDF = Path("robots/panda_description/urdf/panda.urdf")


@cache
def example_robot_data_share() -> Path:
    """The ``share`` folder of the installed example-robot-data (it resolves ``package://`` paths): the wheel's
    ``cmeel.prefix/share`` on ``sys.path`` where it is there, else wherever the package's metadata says (importing
    ``importlib.metadata`` costs 25 ms of a cold start)."""
    marker = Path("example-robot-data") / PANDA_URDF
    for entry in sys.path:
        share = Path(entry or ".") / "cmeel.prefix" / "share"
        if (share / marker).is_file():
            return share.resolve()
    import importlib.metadata

    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:
        raise RobotError("example-robot-data is not installed; `pip install example-robot-data`") from exc
    for f in dist.files or ():
        if str(f).endswith(str(PANDA_URDF)):
            return Path(dist.locate_file(f)).resolve().parents[4]
    raise RobotError("example-robot-data is installed but its robots folder was not found")
