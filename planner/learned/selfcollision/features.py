"""The SVM's inputs: configurations normalised by the joint limits, a continuous joint as (cos q, sin q)."""

from __future__ import annotations

import numpy as np


def normalise(
    q: np.ndarray, lower: np.ndarray, upper: np.ndarray, mode: str, periodic: np.ndarray | None = None
) -> np.ndarray:
    """Configurations (B, n) to the SVM's inputs (B, m): [-1, 1] ("symmetric") or [0, 1] ("unit") at the limits,
    one per joint; a ``periodic`` (continuous) joint gives two in its place, (cos q, sin q) ("symmetric") or
    ((1 + cos q) / 2, (1 + sin q) / 2) ("unit", the same kernel at gamma / 4 as for the other joints);
    m = n + the number of periodic joints."""
    q = np.asarray(q, dtype=np.float64)
    unit = (q - lower) / (upper - lower)
    x = 2.0 * unit - 1.0 if mode == "symmetric" else unit
    if periodic is None or not np.any(periodic):
        return x
    periodic = np.asarray(periodic, bool)
    first = input_columns(periodic)
    scale, offset = (1.0, 0.0) if mode == "symmetric" else (0.5, 0.5)
    out = np.empty(x.shape[:-1] + (len(periodic) + int(periodic.sum()),))
    out[..., first[~periodic]] = x[..., ~periodic]
    out[..., first[periodic]] = offset + scale * np.cos(q[..., periodic])
    out[..., first[periodic] + 1] = offset + scale * np.sin(q[..., periodic])
    return out


def input_columns(periodic: np.ndarray) -> np.ndarray:
    """(n,) the SVM input column of each joint (a periodic joint's cos; its sin is the next column)."""
    periodic = np.asarray(periodic, bool)
    return np.concatenate([[0], np.cumsum(1 + periodic)[:-1]]).astype(int)
