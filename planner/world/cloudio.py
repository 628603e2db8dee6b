"""Point-cloud files: load and save (N, 3) clouds as .ply, .pcd, .npy or .npz; saves are atomic.

Loading drops non-finite points (a depth image's no-return pixels) and points farther than
``WORKSPACE_BOUND_M`` (1 km) from the origin (a sensor's sentinel values, e.g. FLT_MAX) and reports how many.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..errors import InputError, ProblemError
from ..files import atomic_open
from ..validate import WORKSPACE_BOUND_M, as_path, beyond_workspace, is_file

logger = logging.getLogger(__name__)

SUFFIXES = (".ply", ".pcd", ".npy", ".npz")
_EMPTY_PLY = (
    b"ply\nformat binary_little_endian 1.0\nelement vertex 0\n"
    b"property float x\nproperty float y\nproperty float z\nend_header\n"
)
_PLY_VERTEX = re.compile(rb"^element\s+vertex\s+(\d+)\s*$", re.MULTILINE)


# --- loading ----------------------------------------------------------------------------------


def load_cloud(path: str | os.PathLike) -> np.ndarray:
    """(N, 3) float64 finite points (m) from a .ply, .pcd, .npy or .npz file; logs how many non-finite and how
    many far (sentinel) points were dropped."""
    points, stats = load_cloud_with_stats(path)
    logger.info(
        "loaded %d points from %s (dropped %d non-finite, %d beyond %g m)",
        stats["points"],
        stats["path"],
        stats["dropped_nonfinite"],
        stats["dropped_far"],
        WORKSPACE_BOUND_M,
    )
    return points


def load_cloud_with_stats(path: str | os.PathLike) -> tuple[np.ndarray, dict]:
    """(N, 3) float64 finite points and ``{"path": str, "points": N, "dropped_nonfinite": n, "dropped_far": m}``.

    ``dropped_far``: finite points farther than ``WORKSPACE_BOUND_M`` from the origin (sensor sentinels such as
    FLT_MAX), dropped with a logged warning: ``planner.solve`` refuses them.

    Raises ProblemError naming the file for a missing file, an unknown suffix, an unreadable or truncated file, a
    non-numeric array or a shape other than (N, 3).
    """
    path = as_path(path, "point-cloud file")
    suffix = _suffix(path)
    if not is_file(path, "point-cloud file"):
        raise ProblemError(f"point-cloud file '{path}' does not exist or is not a file")
    reader = _READERS[suffix]
    try:
        raw = reader(path)
    except ProblemError:
        raise
    except Exception as exc:
        raise ProblemError(f"cannot read point-cloud file '{path}': {type(exc).__name__}: {exc}") from exc
    points = _as_points(raw, path)
    finite = np.isfinite(points).all(axis=1)
    kept = points[finite]
    far = beyond_workspace(kept)
    n_far = int(far.sum())
    if n_far:
        example = ", ".join(f"{v:.6g}" for v in kept[np.flatnonzero(far)[0]])
        logger.warning(
            "%s: dropped %d point(s) farther than %g m from the origin (sensor sentinels?), e.g. [%s]",
            path,
            n_far,
            WORKSPACE_BOUND_M,
            example,
        )
        kept = kept[~far]
    kept = np.ascontiguousarray(kept)
    stats = {
        "path": str(path),
        "points": len(kept),
        "dropped_nonfinite": int(len(points) - finite.sum()),
        "dropped_far": n_far,
    }
    return kept, stats


def _suffix(path: Path) -> str:
    """The lower-case suffix of ``path`` if it is a supported cloud format, else ProblemError."""
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ProblemError(f"point-cloud file '{path}' has suffix '{path.suffix}'; valid suffixes are {SUFFIXES}")
    return suffix


def _as_points(raw, path: Path) -> np.ndarray:
    """``raw`` checked as a numeric (N, 3) array and returned as float64, else ProblemError naming ``path``."""
    arr = np.asarray(raw)
    if arr.dtype.kind not in "biuf":
        raise ProblemError(f"point-cloud file '{path}' holds non-numeric data (dtype {arr.dtype}); expected numbers")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ProblemError(f"point-cloud file '{path}' holds an array of shape {arr.shape}; expected (N, 3)")
    return arr.astype(np.float64)


def _read_ply(path: Path) -> np.ndarray:
    """Vertices of a PLY file; the count must match the header (trimesh accepts short ASCII files silently)."""
    import trimesh

    expected = _ply_vertex_count(path)
    if expected == 0:  # trimesh loads an empty PLY as an empty Scene
        return np.empty((0, 3))
    loaded = trimesh.load(path, file_type="ply", process=False)
    vertices = getattr(loaded, "vertices", None)
    if vertices is None:
        raise ProblemError(f"point-cloud file '{path}' loaded as {type(loaded).__name__}, which has no vertices")
    vertices = np.asarray(vertices)
    if len(vertices) != expected:
        raise ProblemError(
            f"point-cloud file '{path}' is truncated: header says {expected} vertices, read {len(vertices)}"
        )
    return vertices


def _ply_vertex_count(path: Path) -> int:
    """The vertex count in a PLY header (0 if it declares no vertex element)."""
    with path.open("rb") as f:
        head = f.read(65536)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise ProblemError(f"point-cloud file '{path}' is not a PLY file: no 'ply ... end_header' header")
    match = _PLY_VERTEX.search(head[:end].replace(b"\r\n", b"\n"))
    return int(match.group(1)) if match else 0


def _read_pcd(path: Path) -> np.ndarray:
    """x, y, z fields of a PCD file (ASCII, binary or binary_compressed); the count must match the header."""
    from pypcd4 import PointCloud

    cloud = PointCloud.from_path(path)
    missing = [name for name in ("x", "y", "z") if name not in cloud.fields]
    if missing:
        raise ProblemError(f"point-cloud file '{path}' has fields {cloud.fields}; x, y and z are required")
    points = cloud.numpy(("x", "y", "z"))
    if len(points) != cloud.metadata.points:
        raise ProblemError(
            f"point-cloud file '{path}' is truncated: header says {cloud.metadata.points} points, read {len(points)}"
        )
    return points


def _read_npy(path: Path) -> np.ndarray:
    return np.load(path, allow_pickle=False)


def _read_npz(path: Path) -> np.ndarray:
    """The array named ``points``, or the only array in the archive."""
    with np.load(path, allow_pickle=False) as archive:
        keys = list(archive.keys())
        if "points" in keys:
            return archive["points"]
        if len(keys) == 1:
            return archive[keys[0]]
    raise ProblemError(f"point-cloud file '{path}' holds arrays {keys}; expected one array or one named 'points'")


_READERS: dict[str, Callable[[Path], np.ndarray]] = {
    ".ply": _read_ply,
    ".pcd": _read_pcd,
    ".npy": _read_npy,
    ".npz": _read_npz,
}


# --- saving -----------------------------------------------------------------------------------


def save_cloud(points, path: str | os.PathLike) -> None:
    """Write ``points`` (N, 3) m to ``path`` (.ply and .pcd as float32, .npy and .npz as float64, npz key
    ``points``). Atomic: written to a temporary file in the same folder, then renamed over ``path``; on failure the
    temporary is removed and an existing file is left untouched. Non-finite points are written as they are.
    """
    path = as_path(path, "point-cloud file")
    suffix = _suffix(path)
    points = _check_points(points)
    if not path.parent.is_dir():
        raise ProblemError(f"cannot save point cloud to '{path}': folder '{path.parent}' does not exist")
    try:
        with atomic_open(path, "wb") as f:
            _WRITERS[suffix](points, f)
    except Exception as exc:
        if isinstance(exc, ProblemError):
            raise
        raise ProblemError(f"cannot save point cloud to '{path}': {type(exc).__name__}: {exc}") from exc


def _check_points(points) -> np.ndarray:
    """``points`` as a float64 (N, 3) array (NaN allowed), else InputError."""
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"points must be a numeric (N, 3) array; got {type(points).__name__}") from exc
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3); got {arr.shape}")
    return arr


def _write_ply(points: np.ndarray, f: BinaryIO) -> None:
    import trimesh

    if len(points) == 0:  # trimesh cannot export an empty cloud
        f.write(_EMPTY_PLY)
        return
    f.write(trimesh.PointCloud(points).export(file_type="ply"))


def _write_pcd(points: np.ndarray, f: BinaryIO) -> None:
    from pypcd4 import PointCloud

    PointCloud.from_xyz_points(points).save(f)


def _write_npy(points: np.ndarray, f: BinaryIO) -> None:
    np.save(f, points, allow_pickle=False)


def _write_npz(points: np.ndarray, f: BinaryIO) -> None:
    np.savez(f, points=points)


_WRITERS: dict[str, Callable[[np.ndarray, BinaryIO], None]] = {
    ".ply": _write_ply,
    ".pcd": _write_pcd,
    ".npy": _write_npy,
    ".npz": _write_npz,
}
