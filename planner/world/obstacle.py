"""Primitive obstacles: box, sphere, cylinder, with their exact signed distance, mesh and surface samples."""

from __future__ import annotations

from dataclasses import dataclass, field

import coal
import numpy as np
import trimesh

from ..errors import InputError

OBSTACLE_KINDS = ("box", "sphere", "cylinder")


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
        if self.kind == "box":
            m = trimesh.creation.box(extents=self.size)
        elif self.kind == "sphere":
            m = trimesh.creation.icosphere(subdivisions=4, radius=self.size[0])
        else:
            m = trimesh.creation.cylinder(radius=self.size[1], height=self.size[0], sections=64)
        return m.apply_transform(self.pose)

    def sample_surface(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """(count, 3) points uniformly on the surface, world frame."""
        points, _ = trimesh.sample.sample_surface_even(self.mesh(), count, seed=int(rng.integers(2**31)))
        if len(points) < count:  # even sampling may return fewer
            extra, _ = trimesh.sample.sample_surface(self.mesh(), count - len(points), seed=int(rng.integers(2**31)))
            points = np.vstack([points, extra])
        return np.asarray(points)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) exact signed distance from world points to this primitive (negative inside)."""
        R, t = self.pose[:3, :3], self.pose[:3, 3]
        p = (points - t) @ R
        if self.kind == "sphere":
            return np.linalg.norm(p, axis=1) - self.size[0]
        if self.kind == "box":
            q = np.abs(p) - 0.5 * np.asarray(self.size)
            return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
        h, r = 0.5 * self.size[0], self.size[1]
        q = np.stack([np.linalg.norm(p[:, :2], axis=1) - r, np.abs(p[:, 2]) - h], axis=1)
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
