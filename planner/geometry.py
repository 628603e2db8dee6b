"""Exact geometry, the judge: signed point distance (libigl), self-collision and obstacle clearance (coal)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import coal
import igl
import numpy as np
import pinocchio as pin
import trimesh

from .errors import InputError

if TYPE_CHECKING:
    from .robot import Robot

_PSEUDONORMAL = igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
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


def _obb_tree(shape):
    """A mesh (coal BVH) as an OBB tree of the same triangles; any other shape unchanged."""
    if not isinstance(shape, coal.BVHModelBase):
        return shape
    vertices = np.asarray(shape.vertices(), dtype=np.float64)
    triangles = [shape.tri_indices(i) for i in range(shape.num_tris)]
    triangles = np.array([[t[0], t[1], t[2]] for t in triangles], dtype=np.int64).reshape(-1, 3)
    tree = coal.BVHModelOBB()
    tree.beginModel(len(triangles), len(vertices))
    tree.addVertices(vertices)
    tree.addTriangles(triangles)
    tree.endModel()
    return tree


class ExactGeometry:
    """Exact distances for one robot; built once, reused for every query."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.components = [
            [
                (np.ascontiguousarray(m.vertices, dtype=np.float64), np.ascontiguousarray(m.faces, dtype=np.int64))
                for m in body.meshes
            ]
            for body in robot.bodies_info
        ]
        self.spheres = [body.bounding_sphere for body in robot.bodies_info]
        gm = robot.collision_model.copy()
        gm.addAllCollisionPairs()
        if robot.srdf_path is not None:
            pin.removeCollisionPairs(robot.model, gm, str(robot.srdf_path))
        self._remove_adjacent_pairs(gm)
        self.self_model = gm
        self.self_data = pin.GeometryData(gm)
        self.collision_data = pin.GeometryData(robot.collision_model)
        self.hulls: list = []  # per collision object: its convex hull (a primitive is its own), contains the mesh
        for geom in robot.collision_model.geometryObjects:
            shape = geom.geometry
            if isinstance(shape, coal.BVHModelBase):
                shape.buildConvexHull(True, "Qt")
                self.hulls.append(shape.convex)
            else:
                self.hulls.append(shape)
        # per collision object as an OBB tree (meshes converted; primitives as they are): coal collides BVHs
        # of one kind only, and the cloud's is an OBB tree (``planner.cloud``)
        self.obb_trees = [_obb_tree(geom.geometry) for geom in robot.collision_model.geometryObjects]

    def _remove_adjacent_pairs(self, gm: pin.GeometryModel) -> None:
        """Objects on the same or on directly connected joints always touch; never check them."""
        model = self.robot.model
        for pair in list(gm.collisionPairs):
            ja = gm.geometryObjects[pair.first].parentJoint
            jb = gm.geometryObjects[pair.second].parentJoint
            if ja == jb or model.parents[ja] == jb or model.parents[jb] == ja:
                gm.removeCollisionPair(pair)

    @property
    def num_self_pairs(self) -> int:
        return len(self.self_model.collisionPairs)

    # --- points -------------------------------------------------------------------------------
    def body_distance(self, k: int, p_body: np.ndarray) -> np.ndarray:
        """(N,) signed distance from points in body k's frame to body k (min over its closed components)."""
        d = np.full(len(p_body), np.inf)
        for V, F in self.components[k]:
            d = np.minimum(d, igl.signed_distance(p_body, V, F, sign_type=_PSEUDONORMAL)[0])
        return d

    def distance(self, q: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(N,) exact signed distance to the whole robot; bodies whose bounding sphere is farther
        than the best distance so far are skipped (their distance cannot be smaller)."""
        poses = self.robot.body_poses(q)
        lower = np.stack(
            [np.linalg.norm(points - (T[:3, :3] @ c + T[:3, 3]), axis=1) - r for T, (c, r) in zip(poses, self.spheres)],
            axis=1,
        )
        best = np.full(len(points), np.inf)
        for k in np.argsort(lower.min(0)):
            need = lower[:, k] < best
            if not need.any():
                continue
            T = poses[k]
            p_body = (points[need] - T[:3, 3]) @ T[:3, :3]
            best[need] = np.minimum(best[need], self.body_distance(k, p_body))
        return best

    # --- self-collision -----------------------------------------------------------------------
    def in_self_collision(self, q: np.ndarray) -> bool:
        return bool(pin.computeCollisions(self.robot.model, self.robot.data, self.self_model, self.self_data, q, True))

    # --- obstacles ----------------------------------------------------------------------------
    def obstacle_clearance(self, q: np.ndarray, obstacles: list[Obstacle]) -> float:
        """Minimum distance (m) between the robot's collision objects and the obstacles (<= 0: contact).

        Convex hulls contain the meshes, so hull distances are lower bounds: pairs are refined with
        the exact mesh in increasing hull distance until no hull can beat the best mesh distance.
        """
        if not obstacles:
            return np.inf
        robot = self.robot
        pin.updateGeometryPlacements(robot.model, robot.data, robot.collision_model, self.collision_data, q)
        shapes = [(o.coal_shape(), coal.Transform3s(o.pose[:3, :3], o.pose[:3, 3])) for o in obstacles]
        req, candidates = coal.DistanceRequest(), []
        for g, (_geom, hull) in enumerate(zip(robot.collision_model.geometryObjects, self.hulls)):
            T_g = coal.Transform3s(self.collision_data.oMg[g].rotation, self.collision_data.oMg[g].translation)
            for shape, T_o in shapes:
                res = coal.DistanceResult()
                candidates.append((coal.distance(hull, T_g, shape, T_o, req, res), g, T_g, shape, T_o))
        candidates.sort(key=lambda c: c[0])
        best = np.inf
        for hull_d, g, T_g, shape, T_o in candidates:
            if hull_d >= best:
                break
            geom = robot.collision_model.geometryObjects[g].geometry
            if geom is self.hulls[g]:
                best = min(best, hull_d)
                continue
            res = coal.DistanceResult()
            best = min(best, coal.distance(geom, T_g, shape, T_o, req, res))
        return float(best)
