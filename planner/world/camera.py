"""A simulated depth camera: analytic ray casting against primitives (and the robot's meshes) for tests and benchmarks.

Camera frame (OpenCV convention): x right, y down, z along the optical axis. Depth is the camera-frame z of the hit
(m), NaN where nothing is hit between ``min_range`` and ``max_range``. Noise is structured-light-like:
sigma(z) = noise * z**2, added to the hit distance along the ray.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ..robot.arm import concatenate
from .obstacle import Obstacle

if TYPE_CHECKING:
    from ..robot.arm import Robot
    from .surface import DepthView

_EPS = 1e-12  # smallest accepted hit distance along a ray (m) and the parallel-ray threshold
_MESH_CHUNK = 1_000_000  # rays x triangles entries per Möller–Trumbore block (~8 MB per float64 array)


def _vector3(value, name: str) -> np.ndarray:
    """A finite (3,) float64 vector, read-only, or InputError."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be 3 finite numbers (m); got {value!r}") from exc
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be 3 finite numbers (m); got {value!r}")
    arr.flags.writeable = False
    return arr


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
        raise InputError(f"{name} must be a positive integer (pixels); got {value!r}")
    return int(value)


def _finite_float(value, name: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a finite number; got {value!r}") from exc
    if not np.isfinite(out):
        raise InputError(f"{name} must be a finite number; got {value!r}")
    return out


@dataclass(frozen=True, eq=False)
class DepthCamera:
    """A pinhole depth camera at ``position`` (3,) m looking at ``target`` (3,) m; ``up`` (3,) fixes the roll.

    ``fov`` is the horizontal field of view (degrees, square pixels); ``noise`` is the depth-noise standard deviation
    at 1 m (m), growing with z**2; hits with depth outside [``min_range``, ``max_range``] m give no return.
    """

    position: np.ndarray
    target: np.ndarray
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    width: int = 160
    height: int = 120
    fov: float = 60.0
    noise: float = 0.0005
    max_range: float = 3.0
    min_range: float = 0.1

    def __post_init__(self):
        for name in ("position", "target", "up"):
            object.__setattr__(self, name, _vector3(getattr(self, name), name))
        for name in ("width", "height"):
            object.__setattr__(self, name, _positive_int(getattr(self, name), name))
        for name in ("fov", "noise", "max_range", "min_range"):
            object.__setattr__(self, name, _finite_float(getattr(self, name), name))
        if not 0.0 < self.fov < 180.0:
            raise InputError(f"fov must be in (0, 180) degrees; got {self.fov}")
        if self.noise < 0.0:
            raise InputError(f"noise must be >= 0 m; got {self.noise}")
        if not 0.0 <= self.min_range < self.max_range:
            raise InputError(
                f"need 0 <= min_range < max_range (m); got min_range={self.min_range}, max_range={self.max_range}"
            )
        view = self.target - self.position
        if np.linalg.norm(view) < 1e-9:
            raise InputError(f"position and target must differ; both are {self.position.tolist()}")
        up_norm = np.linalg.norm(self.up)
        if up_norm == 0.0 or np.linalg.norm(np.cross(view / np.linalg.norm(view), self.up / up_norm)) < 1e-9:
            raise InputError(
                f"up {self.up.tolist()} must be non-zero and not parallel to the view direction "
                f"{(view / np.linalg.norm(view)).tolist()}"
            )

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) world-from-camera rotation; columns are the camera's x (right), y (down), z (forward) axes."""
        forward = self.target - self.position
        forward = forward / np.linalg.norm(forward)
        right = np.cross(forward, self.up)
        right /= np.linalg.norm(right)
        return np.stack([right, np.cross(forward, right), forward], axis=1)

    @property
    def focal(self) -> float:
        """Focal length in pixels (same for x and y)."""
        return 0.5 * self.width / np.tan(np.radians(0.5 * self.fov))

    @property
    def intrinsics(self) -> np.ndarray:
        """(3, 3) pinhole K in OpenCV's convention (pixel centres at integer coordinates), for ``cloud_from_depth``."""
        f = self.focal
        return np.array([[f, 0.0, 0.5 * (self.width - 1)], [0.0, f, 0.5 * (self.height - 1)], [0.0, 0.0, 1.0]])

    @property
    def pose(self) -> np.ndarray:
        """(4, 4) world-from-camera transform (x right, y down, z forward), for ``cloud_from_depth``."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.rotation, self.position
        return T

    def _camera_directions(self) -> np.ndarray:
        """(P, 3) unnormalised camera-frame ray directions with z = 1, row-major over (height, width) pixel centres."""
        f = self.focal
        u = (np.arange(self.width) + 0.5 - 0.5 * self.width) / f
        v = (np.arange(self.height) + 0.5 - 0.5 * self.height) / f
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1)

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """World-frame rays, one per pixel (row-major): origins (P, 3) m and unit directions (P, 3), P = h * w."""
        d = self._camera_directions()
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.broadcast_to(self.position, d.shape).copy(), d @ self.rotation.T

    def _cast(self, obstacles, robot: Robot | None, q, rng: np.random.Generator | None) -> tuple[np.ndarray, ...]:
        """Noisy hit distance along each ray (P,) m (NaN: no return), unit directions (P, 3), cos to the axis (P,).

        The no-return mask uses the noiseless depth, so it does not depend on ``rng``.
        """
        _, dirs = self.rays()
        cos = dirs @ self.rotation[:, 2]
        limit = self.max_range / cos  # hits farther along the ray than this are beyond max_range
        t = cast_rays(self.position, dirs, obstacles, robot, q, limit)
        depth = t * cos
        t[(depth < self.min_range) | ~np.isfinite(t)] = np.nan
        if self.noise > 0.0:
            rng = np.random.default_rng(0) if rng is None else rng
            t = t + rng.standard_normal(t.shape) * (self.noise * depth**2)
        return t, dirs, cos

    def depth_image(
        self, obstacles, robot: Robot | None = None, q=None, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """(height, width) depth along the optical axis (m), NaN where nothing is hit within range.

        ``obstacles``: list of ``Obstacle``; ``robot`` and ``q`` (n,) add the robot's posed collision meshes;
        ``rng`` draws the noise (default: a generator seeded with 0, so calls are reproducible).
        """
        t, _, cos = self._cast(obstacles, robot, q, rng)
        return (t * cos).reshape(self.height, self.width)

    def capture(
        self, obstacles, robot: Robot | None = None, q=None, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """(M, 3) world-frame points (m) of the pixels with a return, noisy along their rays; arguments as
        ``depth_image``."""
        t, dirs, _ = self._cast(obstacles, robot, q, rng)
        hit = np.isfinite(t)
        return self.position + t[hit, None] * dirs[hit]

    def capture_view(
        self, obstacles, robot: Robot | None = None, q=None, rng: np.random.Generator | None = None
    ) -> DepthView:
        """The capture as a ``DepthView``: the organized (height, width, 3) world points, NaN for no return, and this
        camera's centre, what ``solve``'s surface certificate triangulates; its valid pixels, row by row, are
        ``capture``'s points for the same ``rng`` draws. Arguments as ``depth_image``; a capture with no return at all
        is an ``InputError`` (``capture_views`` leaves such a camera out)."""
        from .surface import DepthView

        return DepthView(self._organized(obstacles, robot, q, rng), self.position)

    def _organized(self, obstacles, robot: Robot | None, q, rng: np.random.Generator | None) -> np.ndarray:
        """(height, width, 3) world points of every pixel, NaN where there was no return (the noise as ``capture``)."""
        t, dirs, _ = self._cast(obstacles, robot, q, rng)
        return (self.position + t[:, None] * dirs).reshape(self.height, self.width, 3)


def camera_rig(center, radius: float, height: float, /, count: int = 4, **camera_kwargs) -> list[DepthCamera]:
    """``count`` cameras evenly spaced on a circle of ``radius`` (m) around ``center`` (3,) m, at world z = ``height``
    (m), all looking at ``center``; ``camera_kwargs`` go to ``DepthCamera`` (width, height, fov, noise, ...).

    ``center``, ``radius`` and ``height`` are positional-only so that ``height=`` in ``camera_kwargs`` can still set
    the image height (pixels) instead of clashing with the rig height.
    """
    center = _vector3(center, "center")
    radius = _finite_float(radius, "radius")
    height = _finite_float(height, "height")
    if radius <= 0.0:
        raise InputError(f"radius must be > 0 m; got {radius}")
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 1:
        raise InputError(f"count must be a positive integer; got {count!r}")
    clash = sorted({"position", "target"} & set(camera_kwargs))
    if clash:
        raise InputError(f"camera_rig sets position and target itself; do not pass {clash}")
    angles = 2.0 * np.pi * np.arange(count) / count
    return [
        DepthCamera(
            position=(center[0] + radius * np.cos(a), center[1] + radius * np.sin(a), height),
            target=center,
            **camera_kwargs,
        )
        for a in angles
    ]


def capture_cloud(
    cameras: Sequence[DepthCamera], obstacles, robot: Robot | None = None, q=None, seed: int = 0
) -> np.ndarray:
    """(N, 3) world points (m) of every camera's capture, stacked in camera order; one generator seeded with
    ``seed`` draws all the noise."""
    rng = np.random.default_rng(seed)
    clouds = [camera.capture(obstacles, robot, q, rng) for camera in cameras]
    return np.concatenate(clouds, axis=0) if clouds else np.empty((0, 3))


def capture_views(
    cameras: Sequence[DepthCamera], obstacles, robot: Robot | None = None, q=None, seed: int = 0
) -> list[DepthView]:
    """Every camera's ``DepthView``, in camera order, the noise drawn as in ``capture_cloud`` (their valid pixels,
    stacked, are its points): the organized form a real rig delivers, for ``solve``'s pixel-grid certificate. A
    camera that saw nothing within its range gives no view (a ``DepthView`` holds at least one return)."""
    from .surface import DepthView

    rng = np.random.default_rng(seed)
    views = []
    for camera in cameras:
        points = camera._organized(obstacles, robot, q, rng)
        if np.isfinite(points).any():
            views.append(DepthView(points, camera.position))
    return views


# --- ray casting ------------------------------------------------------------------------------


def cast_rays(origin, dirs: np.ndarray, obstacles, robot: Robot | None = None, q=None, limit=np.inf) -> np.ndarray:
    """(P,) distance (m) along each unit ray from one ``origin`` (3,) m along ``dirs`` (P, 3) to the nearest hit
    closer than ``limit`` (scalar or (P,), m), over the obstacles and (with ``robot`` and ``q``) the robot; inf if none.
    """
    if (robot is None) != (q is None):
        raise InputError(f"pass both robot and q or neither; got robot={robot!r}, q={q!r}")
    obstacles = _check_obstacles(obstacles)
    q = None if robot is None else robot.check_q(q)
    origin = np.asarray(origin, dtype=np.float64)
    best = np.broadcast_to(np.asarray(limit, dtype=np.float64), (len(dirs),)).copy()
    for obstacle in obstacles:
        best = np.minimum(best, ray_primitive(origin, dirs, obstacle))
    if robot is not None:
        best = _cast_robot(origin, dirs, robot, q, best)
    best[best >= np.asarray(limit)] = np.inf
    return best


def _check_obstacles(obstacles) -> list[Obstacle]:
    obstacles = [] if obstacles is None else list(obstacles)
    for i, obstacle in enumerate(obstacles):
        if not isinstance(obstacle, Obstacle):
            raise InputError(f"obstacles[{i}] must be a planner.Obstacle; got {type(obstacle).__name__}")
    return obstacles


def ray_primitive(origins, dirs: np.ndarray, obstacle: Obstacle) -> np.ndarray:
    """(P,) distance (m) along unit rays (origins (3,) or (P, 3) m, dirs (P, 3)) to the first positive hit with
    ``obstacle``'s surface, inf where missed; a ray starting inside hits the surface on its way out."""
    R, c = obstacle.pose[:3, :3], obstacle.pose[:3, 3]
    o = np.broadcast_to((np.asarray(origins) - c) @ R, dirs.shape)
    d = dirs @ R
    if obstacle.kind == "sphere":
        candidates = _sphere_roots(o, d, obstacle.size[0])
    elif obstacle.kind == "box":
        candidates = _box_roots(o, d, 0.5 * np.asarray(obstacle.size))
    else:
        candidates = _cylinder_roots(o, d, 0.5 * obstacle.size[0], obstacle.size[1])
    candidates = np.where(candidates > _EPS, candidates, np.inf)
    return candidates.min(axis=1)


def _sphere_roots(o: np.ndarray, d: np.ndarray, r: float) -> np.ndarray:
    """(P, 2) ray parameters where unit rays o + t d (shape frame) cross a sphere of radius r; NaN if missed."""
    b = np.einsum("ij,ij->i", o, d)
    disc = b * b - (np.einsum("ij,ij->i", o, o) - r * r)
    with np.errstate(invalid="ignore"):
        s = np.sqrt(disc)
    return np.stack([-b - s, -b + s], axis=1)


def _box_roots(o: np.ndarray, d: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(P, 2) entry and exit parameters of rays o + t d with an axis-aligned box of half sides ``half`` (slab method);
    NaN if missed."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / d, (half - o) / d
    parallel = d == 0.0
    inside = np.abs(o) <= half
    t1 = np.where(parallel, np.where(inside, -np.inf, np.inf), t1)
    t2 = np.where(parallel, np.where(inside, np.inf, -np.inf), t2)
    near, far = np.minimum(t1, t2).max(axis=1), np.maximum(t1, t2).min(axis=1)
    miss = near > far
    return np.stack([np.where(miss, np.nan, near), np.where(miss, np.nan, far)], axis=1)


def _cylinder_roots(o: np.ndarray, d: np.ndarray, h: float, r: float) -> np.ndarray:
    """(P, 4) parameters where rays o + t d cross a z-axis cylinder (half height h, radius r): two on the side, one
    per cap; NaN where a crossing misses."""
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - r * r
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.sqrt(b * b - a * c)
        side = np.stack([(-b - s) / a, (-b + s) / a], axis=1)
        side[np.abs(o[:, 2:3] + side * d[:, 2:3]) > h] = np.nan
        caps = np.stack([(-h - o[:, 2]) / d[:, 2], (h - o[:, 2]) / d[:, 2]], axis=1)
        rho2 = (o[:, 0:1] + caps * d[:, 0:1]) ** 2 + (o[:, 1:2] + caps * d[:, 1:2]) ** 2
    caps[~(rho2 <= r * r)] = np.nan
    return np.concatenate([side, caps], axis=1)


def _cast_robot(origin: np.ndarray, dirs: np.ndarray, robot: Robot, q: np.ndarray, best: np.ndarray) -> np.ndarray:
    """``best`` (P,) m lowered to the nearest hit with the robot's posed collision meshes; each body only sees the
    rays that cross its bounding sphere nearer than the best hit so far."""
    best = best.copy()
    for body, T in zip(robot.bodies_info, robot.body_poses(q)):
        centre, radius = body.bounding_sphere
        rays = _rays_near_sphere(origin, dirs, T[:3, :3] @ centre + T[:3, 3], radius, best)
        if rays.size == 0:
            continue
        vertices, faces = concatenate(body.parts)
        triangles = (vertices @ T[:3, :3].T + T[:3, 3])[faces]
        best[rays] = np.minimum(best[rays], ray_triangles(origin, dirs[rays], triangles))
    return best


def _rays_near_sphere(origin: np.ndarray, dirs: np.ndarray, centre: np.ndarray, radius: float, best: np.ndarray):
    """Indices of the unit rays that enter the sphere (centre (3,), radius, m) before their current ``best`` (P,)."""
    oc = centre - origin
    b = dirs @ oc
    disc = b * b - (oc @ oc - radius * radius)
    with np.errstate(invalid="ignore"):
        entry = b - np.sqrt(disc)
    exit_ = b + np.sqrt(np.maximum(disc, 0.0))
    return np.flatnonzero((disc >= 0.0) & (exit_ > 0.0) & (entry < best))


def ray_triangles(origin: np.ndarray, dirs: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(P,) distance (m) along unit rays from one ``origin`` (3,) m along ``dirs`` (P, 3) to the nearest of the
    ``triangles`` (T, 3, 3) m, inf if none (Möller–Trumbore, both faces).

    With a shared origin every per-triangle term folds into a vector, so each block is three (P, 3) @ (3, T) products.
    """
    v0, e1, e2 = triangles[:, 0], triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    s = origin - v0
    qv = np.cross(s, e1)
    terms = np.stack([np.cross(e2, e1), np.cross(e2, s), qv], axis=0).transpose(2, 0, 1)  # (3, 3 terms, T)
    t_num = np.einsum("ij,ij->i", e2, qv)
    out = np.full(len(dirs), np.inf)
    step = max(1, _MESH_CHUNK // max(1, len(triangles)))
    for start in range(0, len(dirs), step):
        out[start : start + step] = _triangles_block(dirs[start : start + step], terms, t_num)
    return out


def _triangles_block(dirs: np.ndarray, terms: np.ndarray, t_num: np.ndarray) -> np.ndarray:
    """Nearest hit (B,) for a block of rays; ``terms`` (3, 3, T) give det, u and v numerators as dirs @ terms[:, k]."""
    det, u_num, v_num = (dirs @ terms[:, k] for k in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        u, v, t = u_num * inv, v_num * inv, t_num * inv
    ok = (np.abs(det) > _EPS) & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t > _EPS)
    return np.where(ok, t, np.inf).min(axis=1)
