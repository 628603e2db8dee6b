"""Primitive obstacles: box, sphere, cylinder, with their exact signed distance, mesh and surface samples."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import coal
import numpy as np

from ..errors import InputError

if TYPE_CHECKING:
    import trimesh

OBSTACLE_KINDS = ("box", "sphere", "cylinder")
SurfaceSampling = Literal["even", "grid"]


@dataclass(frozen=True)
class Obstacle:
    """A primitive obstacle. ``size``: box (x, y, z) full side lengths, sphere (r,), cylinder (height, radius), m.

    ``pose`` (4, 4) is world-from-shape; shapes are centred on it, a cylinder's axis is local z.
    """

    kind: str
    size: tuple[float, ...]
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    name: str = ""

    def __post_init__(self):
        expected = {"box": 3, "sphere": 1, "cylinder": 2}
        if self.kind not in expected:
            raise InputError(f"obstacle kind '{self.kind}' is not one of {OBSTACLE_KINDS}")
        if len(self.size) != expected[self.kind] or not all(np.isfinite(s) and s > 0 for s in self.size):
            raise InputError(f"{self.kind} '{self.name}' needs {expected[self.kind]} positive sizes; got {self.size}")
        pose = np.asarray(self.pose, dtype=float)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise InputError(f"obstacle '{self.name}' pose must be a finite 4x4 matrix; got shape {pose.shape}")
        object.__setattr__(self, "pose", pose)

    def coal_shape(self) -> coal.ShapeBase:
        if self.kind == "box":
            return coal.Box(*self.size)
        if self.kind == "sphere":
            return coal.Sphere(self.size[0])
        return coal.Cylinder(self.size[1], self.size[0])

    def mesh(self) -> trimesh.Trimesh:
        """Triangle mesh in the world frame (spheres and cylinders tessellated finely)."""
        import trimesh

        if self.kind == "box":
            m = trimesh.creation.box(extents=self.size)
        elif self.kind == "sphere":
            m = trimesh.creation.icosphere(subdivisions=4, radius=self.size[0])
        else:
            m = trimesh.creation.cylinder(radius=self.size[1], height=self.size[0], sections=64)
        return m.apply_transform(self.pose)

    def sample_surface(self, count: int, rng: np.random.Generator, method: SurfaceSampling = "even") -> np.ndarray:
        """(count, 3) points uniformly on the surface, world frame. ``method``: "even", trimesh's Poisson-disk
        sampling of the mesh (a sensor-like sample, any kind); "grid", a jittered grid on each face of a box or
        cylinder (``_patch_grid``: as even, 10-20x faster) or a randomly turned Fibonacci lattice on a sphere."""
        if method == "grid":
            local = _grid_surface(self.kind, self.size, count, rng)
            return local @ self.pose[:3, :3].T + self.pose[:3, 3]
        import trimesh

        points, _ = trimesh.sample.sample_surface_even(self.mesh(), count, seed=int(rng.integers(2**31)))
        if len(points) < count:  # even sampling may return fewer
            extra, _ = trimesh.sample.sample_surface(self.mesh(), count - len(points), seed=int(rng.integers(2**31)))
            points = np.vstack([points, extra])
        return np.asarray(points)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) exact signed distance from world points to this primitive (negative inside)."""
        R, t = self.pose[:3, :3], self.pose[:3, 3]
        return primitive_distance(self.kind, self.size, (points - t) @ R, grad=False)[0]


def primitive_distance(kind: str, size, p: np.ndarray, grad: bool = True):
    """Signed distance (m,) of points p (m, 3) in a primitive's frame (``Obstacle`` sizes) and its gradient (m, 3)."""
    if kind == "sphere":
        norm = np.linalg.norm(p, axis=1)
        g = p / np.maximum(norm, 1e-12)[:, None] if grad else None
        return norm - size[0], g
    if kind == "box":
        half = 0.5 * np.asarray(size, float)
        q = np.abs(p) - half
    else:
        h, r = 0.5 * size[0], size[1]
        rho = np.linalg.norm(p[:, :2], axis=1)
        q = np.stack([rho - r, np.abs(p[:, 2]) - h], axis=1)
    outside = np.maximum(q, 0.0)
    out_norm = np.linalg.norm(outside, axis=1)
    inside = np.minimum(q.max(1), 0.0)
    d = out_norm + inside
    if not grad:
        return d, None
    # gradient in q-coordinates: outward normal of the rounded box in q-space, then through q(p)
    gq = np.where((out_norm > 0)[:, None], outside / np.maximum(out_norm, 1e-12)[:, None], 0.0)
    deep = out_norm == 0
    if deep.any():
        arg = np.argmax(q[deep], axis=1)
        gq[deep] = 0.0
        gq[np.flatnonzero(deep), arg] = 1.0
    if kind == "box":
        return d, gq * np.sign(p + (p == 0) * 1e-30)
    radial = p[:, :2] / np.maximum(rho, 1e-12)[:, None]
    g = np.column_stack([gq[:, 0:1] * radial, gq[:, 1] * np.sign(p[:, 2] + (p[:, 2] == 0) * 1e-30)])
    return d, g


def apportion(total: int, weights: np.ndarray) -> np.ndarray:
    """(len(weights),) integer counts summing to ``total``, in proportion to ``weights``: each gets the floor of
    its share, the largest remainders one more."""
    share = total * weights / weights.sum()
    counts = np.floor(share).astype(int)
    counts[np.argsort(counts - share)[: total - counts.sum()]] += 1
    return counts


def _patch_grid(count: int, extent: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    """(count, 2) points in the unit square, one in each of ``count`` cells of a grid shaped like a patch of the
    given extent (m), at a uniform place in its cell: stratified, so no hole is much wider than a cell."""
    cols = max(1, round(np.sqrt(count * extent[0] / extent[1])))
    rows = max(1, -(-count // cols))
    cells = rng.choice(cols * rows, count, replace=False)
    return np.column_stack([(cells % cols + rng.random(count)) / cols, (cells // cols + rng.random(count)) / rows])


def _grid_surface(kind: str, size: tuple[float, ...], count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 3) points on a primitive's surface in its own frame: on a box or cylinder each flat or curved patch
    (6 faces; side and two caps) gets its share by area, on an area-preserving jittered grid (``_patch_grid``); on
    a sphere, ``_sphere_lattice``."""
    if kind == "sphere":
        return _sphere_lattice(size[0], count, rng)
    patches = []  # (area, extent, map from the unit square)
    if kind == "box":
        half = 0.5 * np.asarray(size, float)
        for axis in range(3):
            u, v = [a for a in range(3) if a != axis]
            for sign in (-1.0, 1.0):

                def face(uv, axis=axis, u=u, v=v, sign=sign):
                    p = np.empty((len(uv), 3))
                    p[:, axis] = sign * half[axis]
                    p[:, u], p[:, v] = (2 * uv[:, 0] - 1) * half[u], (2 * uv[:, 1] - 1) * half[v]
                    return p

                patches.append((4 * half[u] * half[v], (half[u], half[v]), face))
    else:
        height, radius = size

        def side(uv):
            angle = 2 * np.pi * uv[:, 0]
            return np.column_stack([radius * np.cos(angle), radius * np.sin(angle), (uv[:, 1] - 0.5) * height])

        patches.append((2 * np.pi * radius * height, (2 * np.pi * radius, height), side))
        for z in (-0.5 * height, 0.5 * height):

            def cap(uv, z=z):
                rho, angle = radius * np.sqrt(uv[:, 0]), 2 * np.pi * uv[:, 1]  # equal areas in (rho^2, angle)
                return np.column_stack([rho * np.cos(angle), rho * np.sin(angle), np.full(len(uv), z)])

            patches.append((np.pi * radius**2, (radius, 2 * np.pi * radius), cap))
    counts = apportion(count, np.array([a for a, _, _ in patches]))
    parts = [f(_patch_grid(int(c), e, rng)) for (_, e, f), c in zip(patches, counts, strict=True) if c > 0]
    return np.vstack(parts) if parts else np.zeros((0, 3))


def _sphere_lattice(radius: float, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 3) points on a sphere of ``radius`` about the origin: the Fibonacci lattice (equal-area bands in z,
    golden-angle turns; neighbours about sqrt(4 pi / count) r apart), turned by a random rotation from ``rng``."""
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    angle = np.pi * (1.0 + np.sqrt(5.0)) * i
    ring = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    points = radius * np.column_stack([ring * np.cos(angle), ring * np.sin(angle), z])
    R, upper = np.linalg.qr(rng.standard_normal((3, 3)))
    R = R * np.sign(np.diag(upper))  # uniform over rotations and reflections; a reflection maps the sphere to itself
    return points @ R.T
