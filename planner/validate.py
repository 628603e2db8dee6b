"""Checks applied once where data enters the library; inside, arrays are trusted."""

from __future__ import annotations

import numbers
import os
from pathlib import Path

import numpy as np

from .errors import InputError, ProblemError

WORKSPACE_BOUND_M = 1e3  # m from the robot base: no real point lies farther (sensor sentinels such as FLT_MAX do)


def _as_float(value, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a float64 array (any shape), or an InputError saying what it was: a ragged list (rows of
    different lengths), or something that is not real numbers. Integers and reals of any width pass; booleans,
    complex numbers (NumPy would drop the imaginary part), strings (NumPy would parse "1.5"), dates and records are
    refused rather than converted."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numeric with shape {_fmt(shape)}; got {_describe(value)}") from exc
    if arr.dtype.kind == "O":
        bad = [v for v in arr.flat if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real)][:1]
        if bad:
            what = f"{_describe(value)}, an entry of type {type(bad[0]).__name__} ({_short(bad[0])})"
            got = what if arr.ndim else _short(value)
            raise InputError(f"{name} must be real numbers with shape {_fmt(shape)}; got {got}")
    elif arr.dtype.kind not in "iuf":
        raise InputError(
            f"{name} must be real numbers with shape {_fmt(shape)}; got {_KINDS.get(arr.dtype.kind, 'a')} "
            f"array (dtype {arr.dtype}) of shape {arr.shape}"
        )
    try:
        return np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InputError(f"{name} must be numeric with shape {_fmt(shape)}; got {_describe(value)}") from exc


_KINDS = {
    "b": "a boolean",
    "c": "a complex",
    "U": "a string",
    "S": "a bytes",
    "M": "a datetime",
    "m": "a timedelta",
    "V": "a record (structured)",
}


def _short(value, width: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def _describe(value) -> str:
    """What a value that numpy cannot turn into a float array is, for an error message."""
    kind = type(value).__name__
    if isinstance(value, (list, tuple)):
        lengths = sorted({len(v) if isinstance(v, (list, tuple, np.ndarray)) else 0 for v in value})
        if len(lengths) > 1:
            shown = ", ".join("a number" if n == 0 else str(n) for n in lengths)
            return f"a ragged {kind} of {len(value)} rows (row lengths {shown}); every row needs the same length"
        return f"a {kind} holding non-numeric entries"
    return kind


def finite_array(value, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """Return ``value`` as a float64 array of ``shape`` (None = any size) or raise InputError."""
    arr = _as_float(value, name, shape)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise InputError(f"{name} must have shape {_fmt(shape)}; got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.sum(~np.isfinite(arr)))
        raise InputError(f"{name} contains {bad} NaN or inf value(s); all entries must be finite")
    return arr


def configuration(q, n: int, name: str = "q") -> np.ndarray:
    """A joint configuration of shape (n,)."""
    return finite_array(q, name, (n,))


def configurations(q, n: int, name: str = "q") -> np.ndarray:
    """One (n,) or several (B, n) configurations, returned as (B, n); (0, n) is an empty batch."""
    q = _as_float(q, name, (None, n))
    if q.ndim == 1:
        return configuration(q, n, name)[None]
    return finite_array(q, name, (None, n))


def points(p, name: str = "points") -> np.ndarray:
    """Query points of shape (N, 3); a single (3,) point is accepted and returned as (1, 3)."""
    p = _as_float(p, name, (None, 3))
    if p.shape == (3,):
        return finite_array(p, name, (3,))[None]
    return finite_array(p, name, (None, 3))


MAX_CLOUD_POINTS = 20_000_000  # ~1.5 GB of exact-check structures; beyond it, downsample before planning


def cloud(p, name: str = "pointcloud") -> np.ndarray:
    """A point cloud (N, 3) in m; None or an empty array is an empty cloud. NaN/inf and points farther than
    ``WORKSPACE_BOUND_M`` from the base raise (a depth image's no-return pixels and a sensor's sentinel values
    are dropped by ``planner.load_cloud``, never here)."""
    if p is None:
        return np.zeros((0, 3))
    p = _as_float(p, name, (None, 3))
    if p.size == 0 and p.ndim <= 2:
        return np.zeros((0, 3))
    if p.ndim == 2 and p.shape[0] > MAX_CLOUD_POINTS:
        raise InputError(
            f"{name} has {p.shape[0]:,} points; at most {MAX_CLOUD_POINTS:,} fit the exact check's memory: "
            "downsample it first (planner.voxel_downsample)"
        )
    arr = finite_array(p, name, (None, 3))
    far = beyond_workspace(arr)
    if far.any():
        i = int(np.flatnonzero(far)[0])
        example = ", ".join(f"{v:.6g}" for v in arr[i])
        raise InputError(
            f"{name} has {int(far.sum())} point(s) farther than {WORKSPACE_BOUND_M:g} m from the robot base, e.g. "
            f"point {i} = [{example}]: sensor sentinels (no return), not obstacles; drop them first "
            "(planner.load_cloud does)"
        )
    return arr


def beyond_workspace(points: np.ndarray) -> np.ndarray:
    """(N,) bool: the rows of a finite (N, 3) array farther than ``WORKSPACE_BOUND_M`` from the origin."""
    with np.errstate(over="ignore"):  # |p|^2 of a 1e200 sentinel overflows to inf, which still compares right
        return np.einsum("ij,ij->i", points, points) > WORKSPACE_BOUND_M**2


def within_limits(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, name: str, tol: float = 1e-9) -> None:
    """Raise InputError naming the first joint outside [lower, upper]."""
    bad = np.flatnonzero((q < lower - tol) | (q > upper + tol))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"{name}[{i}] = {q[i]:.6g} is outside the joint limits [{lower[i]:.6g}, {upper[i]:.6g}]")


def _fmt(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def choice(value, valid: tuple[str, ...], name: str) -> str:
    """``value`` if it is one of ``valid`` (the ``Literal`` an option is typed with); an ``InputError`` naming
    the option, what was given and what is valid otherwise."""
    if value not in valid:
        raise InputError(f"{name} must be one of {', '.join(repr(v) for v in valid)}; got {value!r}")
    return value


def positive(value, name: str, unit: str = "") -> float:
    """``value`` as a float if finite and > 0; an ``InputError`` saying what was given otherwise."""
    if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a finite number > 0{' ' + unit if unit else ''}; got {value!r}")
    return float(value)


def as_path(value, what: str) -> Path:
    """``value`` (a str or an ``os.PathLike``) as a Path; an ``InputError`` naming ``what`` otherwise."""
    if not isinstance(value, (str, os.PathLike)):
        raise InputError(f"{what} must be a path (str or os.PathLike); got {type(value).__name__} {_short(value)}")
    try:
        return Path(value)
    except TypeError as exc:  # a PathLike whose __fspath__ returns bytes
        raise InputError(f"{what} must be a path (str or os.PathLike); got {_short(value)}: {exc}") from exc


def is_file(path: Path, what: str) -> bool:
    """``path.is_file()``, with a name the system refuses (too long, a NUL byte) a ``ProblemError`` naming it."""
    try:
        return path.is_file()
    except (OSError, ValueError) as exc:
        text = str(path) if len(str(path)) <= 120 else str(path)[:117] + "..."
        raise ProblemError(f"{what} '{text}' cannot be opened: {getattr(exc, 'strerror', None) or exc}") from exc
