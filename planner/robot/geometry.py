"""Exact geometry, the judge: signed point distance (libigl), self-collision and obstacle clearance (coal)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import coal
import igl
import numpy as np
import pinocchio as pin

from ..errors import RobotError
from ..scratch import PerThread
from .body import Body
from .kinematics import Chain


class JudgedRobot(Protocol):
    """What the exact geometry reads of a robot (``planner.robot.arm.Robot`` is one, a holding copy from
    ``planner.robot.held`` another): this module never imports the arm, which builds its geometry from it."""

    model: pin.Model
    collision_model: pin.GeometryModel
    data: pin.Data
    srdf_path: Path | None
    chain: Chain
    bodies_info: list[Body]
    geometry_body: list[str]
    held_count: int
    held_geometries: list[tuple[int, set[str]]]
    unheld: JudgedRobot

    def body_poses(self, q) -> np.ndarray: ...

    def pin_q(self, q) -> np.ndarray: ...


class Primitive(Protocol):
    """What the exact geometry needs of an obstacle (``planner.world.obstacle.Obstacle`` is one): a coal
    shape and its world-from-shape pose; the robot layer never imports the world layer."""

    pose: np.ndarray

    def coal_shape(self) -> coal.ShapeBase: ...


_PSEUDONORMAL = igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL


def _obb_tree(shape):
    """A mesh (coal BVH) as an OBB tree of the same triangles; any other shape unchanged."""
    if not isinstance(shape, coal.BVHModelBase):
        return shape
    vertices = np.asarray(shape.vertices(), dtype=np.float64)
    triangles = [shape.tri_indices(i) for i in range(shape.num_tris)]
    triangles = np.array([[t[0], t[1], t[2]] for t in triangles], dtype=np.int64).reshape(-1, 3)
    return bvh_of(vertices, triangles, coal.BVHModelOBB)


def bvh_of(vertices: np.ndarray, faces: np.ndarray, kind=coal.BVHModelOBBRSS):
    """A coal BVH of ``kind`` over the triangles (vertices (V, 3), faces (F, 3))."""
    tree = kind()
    tree.beginModel(len(faces), len(vertices))
    tree.addVertices(np.ascontiguousarray(vertices, dtype=np.float64))
    tree.addTriangles(np.ascontiguousarray(faces, dtype=np.int64))
    tree.endModel()
    return tree


def lever_arms(robot: JudgedRobot) -> np.ndarray:
    """(n,) m: for joint j, an upper bound on the distance from its origin to any point of a downstream body.

    By the triangle inequality along the chain: joint-to-joint offsets, then the body's
    bounding-sphere centre and radius. Prismatic joints move points by exactly |dq|: lever 1.
    """
    chain = robot.chain
    lever = np.zeros(chain.n)
    offset = [np.linalg.norm(T[:3, 3]) for T in chain.T_parent_joint]
    for k, body in enumerate(robot.bodies_info):
        c, r = body.bounding_sphere
        T = chain.T_joint_body[k]
        reach = np.linalg.norm(T[:3, :3] @ c + T[:3, 3]) + r
        j = chain.body_joint[k]
        while j >= 0:
            lever[j] = max(lever[j], reach)
            reach += offset[j]
            j = chain.parents[j]
    return np.where(np.array(chain.revolute), lever, 1.0)


def held_pairs(robot: JudgedRobot) -> list[tuple[int, int]]:
    """The self pairs that involve held objects: each held geometry against every robot geometry whose body
    it may not touch (``planner.robot.held.with_held``). Empty for a robot that holds nothing."""
    pairs = []
    for g, allowed in robot.held_geometries:
        pairs += [(other, g) for other, body in enumerate(robot.unheld.geometry_body) if body not in allowed]
    return pairs


def _pairs(gm: pin.GeometryModel) -> list[tuple[int, int]]:
    """The model's collision pairs as plain index tuples. (Pinocchio hands out references into its vector of pairs:
    after a removal they name other pairs, so a loop that removes while it holds them skips some.)"""
    return [(p.first, p.second) for p in gm.collisionPairs]


def _remove_pairs(gm: pin.GeometryModel, pairs: list[tuple[int, int]]) -> None:
    for a, b in pairs:
        gm.removeCollisionPair(pin.CollisionPair(a, b))


class ExactGeometry:
    """Exact distances for one robot; built once, reused for every query."""

    def __init__(self, robot: JudgedRobot):
        self.robot = robot
        self.components = [
            [
                (np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64))
                for V, F in body.parts
            ]
            for body in robot.bodies_info
        ]
        self.spheres = [body.bounding_sphere for body in robot.bodies_info]
        gm = robot.collision_model.copy()
        gm.addAllCollisionPairs()
        if robot.srdf_path is not None:
            try:
                pin.removeCollisionPairs(robot.model, gm, str(robot.srdf_path))
            except (RuntimeError, ValueError) as exc:  # checked well-formed on load; Pinocchio's reader is stricter
                raise RobotError(f"could not read the SRDF {robot.srdf_path}: {exc}") from exc
        self._remove_adjacent_pairs(gm)
        if robot.held_count:  # a held object: against every body but the ones it may touch (``robot.held``)
            held = {g for g, _ in robot.held_geometries}
            _remove_pairs(gm, [(a, b) for a, b in _pairs(gm) if a in held or b in held])
            for a, b in held_pairs(robot):
                gm.addCollisionPair(pin.CollisionPair(a, b))
        self.self_model = gm
        self._self_data = PerThread(lambda: pin.GeometryData(gm))
        self._collision_data = PerThread(lambda: pin.GeometryData(robot.collision_model))
        self.hulls: list = []  # per collision object: its convex hull (a primitive is its own), contains the mesh
        for geom in robot.collision_model.geometryObjects:
            shape = geom.geometry
            if isinstance(shape, coal.BVHModelBase):
                shape.buildConvexHull(True, "Qt")
                self.hulls.append(shape.convex)
            else:
                self.hulls.append(shape)
        # per collision object as an OBB tree (meshes converted; primitives as they are): coal collides BVHs
        # of one kind only, and the cloud's is an OBB tree (``planner.world.cloud``)
        self.obb_trees = [_obb_tree(geom.geometry) for geom in robot.collision_model.geometryObjects]
        # the self pairs between convex hulls: lower bounds on the meshes' distances, one C++ pass (``self_clearance``)
        hull_model = gm.copy()
        for geom, hull in zip(hull_model.geometryObjects, self.hulls):
            geom.geometry = hull
        self.self_hull_model = hull_model
        self._self_hull_data = PerThread(lambda: pin.GeometryData(hull_model))
        self._self_pairs = _pairs(gm)
        self._distance_request = coal.DistanceRequest()

    def _remove_adjacent_pairs(self, gm: pin.GeometryModel) -> None:
        """Objects on the same or on directly connected joints always touch; never check them."""
        parents = self.robot.model.parents
        joint = [g.parentJoint for g in gm.geometryObjects]
        adjacent = [
            (a, b)
            for a, b in _pairs(gm)
            if joint[a] == joint[b] or parents[joint[a]] == joint[b] or parents[joint[b]] == joint[a]
        ]
        _remove_pairs(gm, adjacent)

    @property
    def self_data(self) -> pin.GeometryData:
        """The self-pair model's geometry data, the calling thread's own."""
        return self._self_data.get()

    @property
    def collision_data(self) -> pin.GeometryData:
        """The collision model's geometry data, the calling thread's own."""
        return self._collision_data.get()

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

    def within(self, q: np.ndarray, points: np.ndarray, margin: float) -> np.ndarray:
        """(N,) bool: points within ``margin`` (m) of the robot at q, inside it included (exact, as ``distance``
        <= margin). A body is asked only about the points its bounding sphere comes within ``margin`` of and no
        body closer in has claimed: a yes/no needs far fewer distances than the minimum over all bodies."""
        poses = self.robot.body_poses(q)
        hit = np.zeros(len(points), dtype=bool)
        for k, (T, (c, r)) in enumerate(zip(poses, self.spheres)):
            ask = np.flatnonzero(~hit)
            ask = ask[np.linalg.norm(points[ask] - (T[:3, :3] @ c + T[:3, 3]), axis=1) - r <= margin]
            if len(ask):
                hit[ask] = self.body_distance(k, (points[ask] - T[:3, 3]) @ T[:3, :3]) <= margin
        return hit

    # --- self-collision -----------------------------------------------------------------------
    def in_self_collision(self, q: np.ndarray) -> bool:
        return bool(
            pin.computeCollisions(
                self.robot.model, self.robot.data, self.self_model, self.self_data, self.robot.pin_q(q), True
            )
        )

    def self_clearance(self, q: np.ndarray, refine_below: float = 0.02) -> float:
        """Certified lower bound (m) on the distance between the robot's SRDF-filtered self pairs at q; exact
        (the meshes) where it is below ``refine_below``, <= 0 in self-contact.

        Each body's convex hull contains its mesh, so hull distances (one C++ pass, ~50 us for the Panda's 44
        pairs, about a boolean check's cost) bound the mesh distances from below; pairs whose hull distance is
        under ``refine_below`` are refined with the meshes in increasing hull distance. Along a joint step the
        distance of two bodies of one chain changes by at most the motion of the joints between them, so
        ``PathChecker`` advances by it (certified between samples, unlike a boolean check at a resolution)."""
        robot, data = self.robot, self._self_hull_data.get()
        pin.computeDistances(robot.model, robot.data, self.self_hull_model, data, robot.pin_q(q))
        hull = np.array([r.min_distance for r in data.distanceResults])
        if len(hull) == 0:
            return np.inf
        best = float(hull.min())
        if best >= refine_below:
            return best
        exact, unrefined = np.inf, np.inf  # exact minimum over refined pairs; lower bound of the others
        meshes = self.robot.collision_model.geometryObjects
        for idx in np.argsort(hull):
            if hull[idx] >= min(exact, refine_below):
                unrefined = float(hull[idx])
                break
            a, b = self._self_pairs[idx]
            if meshes[a].geometry is self.hulls[a] and meshes[b].geometry is self.hulls[b]:
                exact = min(exact, float(hull[idx]))  # two primitives: their own hulls, the distance is exact
                continue
            M_a, M_b = data.oMg[a], data.oMg[b]
            d = coal.distance(
                meshes[a].geometry,
                coal.Transform3s(M_a.rotation, M_a.translation),
                meshes[b].geometry,
                coal.Transform3s(M_b.rotation, M_b.translation),
                self._distance_request,
                coal.DistanceResult(),
            )
            exact = min(exact, float(d))
        return min(exact, unrefined)

    # --- obstacles ----------------------------------------------------------------------------
    def obstacle_clearance(self, q: np.ndarray, obstacles: Sequence[Primitive]) -> float:
        """Minimum distance (m) between the robot's collision objects and the obstacles (<= 0: contact).

        Convex hulls contain the meshes, so hull distances are lower bounds: pairs are refined with
        the exact mesh in increasing hull distance until no hull can beat the best mesh distance.
        """
        if not obstacles:
            return np.inf
        robot, placed = self.robot, self.collision_data
        pin.updateGeometryPlacements(robot.model, robot.data, robot.collision_model, placed, robot.pin_q(q))
        shapes = [(o.coal_shape(), coal.Transform3s(o.pose[:3, :3], o.pose[:3, 3])) for o in obstacles]
        req, candidates = coal.DistanceRequest(), []
        for g, (_geom, hull) in enumerate(zip(robot.collision_model.geometryObjects, self.hulls)):
            T_g = coal.Transform3s(placed.oMg[g].rotation, placed.oMg[g].translation)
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
