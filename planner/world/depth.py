"""Depth images to clouds: what a real camera delivers (a depth image, its intrinsics K and where it sits) turned into
the organized cloud the planner reads, and several views fused.

``cloud_from_depth`` back-projects every pixel (u, v) with depth z along the optical axis to
``T_base_camera @ [z (u - cx) / fx, z (v - cy) / fy, z]`` (OpenCV's pinhole convention: pixel centres at integer
coordinates, x right, y down, z forward). Depth arrives as uint16 millimetres (0 = no return; ``depth_scale`` 0.001
by default) or float32 metres (NaN, 0 or inf = no return); the result keeps the image's shape, (H, W, 3) metres in the
base frame (float32: 0.1 um at 2 m), NaN where there was no return or the depth is beyond ``max_range``. The
simulated ``DepthCamera`` gives its ``intrinsics`` and ``pose`` in the same convention, so tests and benchmarks can
take the path a real camera takes.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..errors import InputError

RIGID_TOLERANCE = 1e-6  # |R^T R - I| and |det R - 1| allowed in a camera pose


def _intrinsics(K, shape: tuple[int, int]) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) of a 3x3 pinhole K, checked against the image's (H, W)."""
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise InputError(f"K must be a finite 3x3 intrinsics matrix; got shape {K.shape}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if fx <= 0 or fy <= 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0 or K[0, 1] != 0:
        raise InputError(f"K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0; got {K.tolist()}")
    H, W = shape
    if not (0.0 <= cx <= W - 1 and 0.0 <= cy <= H - 1):
        raise InputError(
            f"K's principal point ({cx:g}, {cy:g}) lies outside the {W}x{H} depth image: K and the image do not match"
        )
    return float(fx), float(fy), float(cx), float(cy)


def rigid_transform(T, name: str = "T_base_camera") -> np.ndarray:
    """``T`` as a (4, 4) float array, or an ``InputError`` when it is not a rigid transform."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"{name} must be a finite 4x4 transform; got shape {T.shape}")
    R = T[:3, :3]
    rigid = np.abs(R.T @ R - np.eye(3)).max() <= RIGID_TOLERANCE and abs(np.linalg.det(R) - 1.0) <= RIGID_TOLERANCE
    if not rigid or not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise InputError(f"{name} must be rigid (a rotation and a translation, last row 0 0 0 1); got {T.tolist()}")
    return T


def cloud_from_depth(
    depth, K, T_base_camera, *, depth_scale: float | None = None, max_range: float | None = None
) -> np.ndarray:
    """The organized cloud (H, W, 3) m in the base frame of a depth image (H, W), NaN where there is no return.

    ``depth``: uint16 (or any integer type: ``depth_scale`` m per unit, default 0.001, 0 = no return) or floating
    (metres unless ``depth_scale`` is given; NaN, inf and 0 = no return), the distance along the optical axis.
    ``K``: 3x3 pinhole intrinsics; ``T_base_camera``: (4, 4) rigid pose of the camera (x right, y down, z forward) in
    the base frame; ``max_range`` (m): depths beyond it are no return."""
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.size == 0:
        raise InputError(f"depth must be a non-empty (H, W) image; got shape {depth.shape}")
    integer = np.issubdtype(depth.dtype, np.integer)
    if not integer and not np.issubdtype(depth.dtype, np.floating):
        raise InputError(f"depth must be an integer (e.g. uint16 mm) or floating (m) image; got dtype {depth.dtype}")
    scale = (0.001 if integer else 1.0) if depth_scale is None else float(depth_scale)
    if not (np.isfinite(scale) and scale > 0):
        raise InputError(f"depth_scale must be a positive number of m per unit; got {depth_scale}")
    if max_range is not None and not (np.isfinite(max_range) and max_range > 0):
        raise InputError(f"max_range must be a positive distance in m; got {max_range}")
    fx, fy, cx, cy = _intrinsics(K, depth.shape)
    T = rigid_transform(T_base_camera)
    z = np.multiply(depth, np.float32(scale), dtype=np.float32)
    with np.errstate(invalid="ignore"):
        valid = z > 0.0  # False for NaN too
        valid &= z <= max_range if max_range is not None else z < np.inf
    np.copyto(z, np.float32(np.nan), where=~valid)
    rays = _rays(_K_key(fx, fy, cx, cy), T.tobytes(), depth.shape)
    out = np.empty((*depth.shape, 3), dtype=np.float32)
    t = T[:3, 3].astype(np.float32)
    scratch = np.empty(depth.shape, dtype=np.float32)  # contiguous: writing the strided output once is the cost
    for k in range(3):  # base_k = z ray_k + t_k, ray_k = x R[k, 0] + y R[k, 1] + R[k, 2]: one (H, W) pass each
        np.multiply(z, rays[k], out=scratch)
        np.add(scratch, t[k], out=out[..., k])
    return out


def _K_key(fx: float, fy: float, cx: float, cy: float) -> bytes:
    """The intrinsics as a hashable key of ``_rays``."""
    return np.array([fx, fy, cx, cy]).tobytes()


@lru_cache(maxsize=16)
def _rays(K_bytes: bytes, T_bytes: bytes, shape: tuple[int, int]) -> tuple[np.ndarray, ...]:
    """The three (H, W) float32 components of each pixel's ray in the base frame (z = 1 in the camera), per camera:
    a fixed camera's K and pose repeat frame after frame (``lru_cache`` is thread-safe; the arrays are read-only)."""
    fx, fy, cx, cy = np.frombuffer(K_bytes)
    R = np.frombuffer(T_bytes).reshape(4, 4)[:3, :3]
    H, W = shape
    x = ((np.arange(W) - cx) / fx)[None, :]  # (1, W): x / z of each column
    y = ((np.arange(H) - cy) / fy)[:, None]  # (H, 1): y / z of each row
    rays = tuple((x * R[k, 0] + (y * R[k, 1] + R[k, 2])).astype(np.float32) for k in range(3))
    for r in rays:
        r.flags.writeable = False
    return rays


def fuse_clouds(clouds, cell: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(points (M, 3), view (M,)): the valid points of several clouds (each organized (H, W, 3) or (N, 3), NaN rows
    dropped), with the index of the cloud each came from. ``cell`` (m): keep one point per cubic cell, the first view's
    (so a point's view is always one that saw it)."""
    flat, keep = [], []
    for i, cloud in enumerate(clouds):
        P = np.asarray(cloud)
        if P.ndim < 2 or P.shape[-1] != 3 or not np.issubdtype(P.dtype, np.floating):
            raise InputError(f"cloud {i} must be (N, 3) or (H, W, 3) floating points; got {P.dtype} {P.shape}")
        P = P.reshape(-1, 3)
        flat.append(P)
        keep.append(~(np.isnan(P[:, 0]) | np.isnan(P[:, 1]) | np.isnan(P[:, 2])))
    if not flat:
        raise InputError("fuse_clouds needs at least one cloud")
    counts = [int(k.sum()) for k in keep]
    points = np.empty((sum(counts), 3), dtype=np.result_type(*flat))  # one allocation: the copies go straight in
    view = np.repeat(np.arange(len(flat), dtype=np.int32), counts)
    start = 0
    for P, k, count in zip(flat, keep, counts):
        np.compress(k, P, axis=0, out=points[start : start + count])
        start += count
    if cell is None or not len(points):
        return points, view
    if not (np.isfinite(cell) and cell > 0):
        raise InputError(f"cell must be a positive length in m; got {cell}")
    cells = np.floor(points / cell).astype(np.int64)
    cells -= cells.min(axis=0)
    if cells.max() >= 1 << 21:
        raise InputError(f"cell {cell} m is too small for a cloud {np.ptp(points, axis=0).max():.1f} m across")
    keys = (cells[:, 0] << 42) | (cells[:, 1] << 21) | cells[:, 2]  # one int64 per cell: a 1-D unique, not rows
    _, first = np.unique(keys, return_index=True)  # the first occurrence: the lowest view index
    first.sort()
    return points[first], view[first]
