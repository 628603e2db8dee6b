"""Exact robot-vs-scene queries in C++: one Pinocchio ``GeometryModel`` per scene, built once.

``collides`` is the boolean check a sampling planner calls thousands of times: the robot's meshes
against the obstacles and the SRDF-filtered self pairs, stopping at the first contact. ``clearance``
is what conservative advancement needs: a certified lower bound on the robot-obstacle distance.
Each body's convex hull contains its mesh, so hull distances are lower bounds (to qhull's ~1e-7 m); pairs whose hull
distance is below ``refine_below`` are refined with the exact mesh, so the value is exact where it
matters (near contact) and a tight lower bound elsewhere. Both are ~10x cheaper than looping over
pairs in Python.
"""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from ..robot.arm import Robot
from ..scratch import PerThread
from .obstacle import Obstacle


def _bounding_sphere(shape) -> tuple[np.ndarray, float]:
    """(centre (3,) in the shape's frame, radius) of a sphere holding a coal shape: its local AABB's."""
    shape.computeLocalAABB()
    return np.asarray(shape.aabb_center, dtype=float).copy(), float(shape.aabb_radius)


def _bounding_box(obj: pin.GeometryObject) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rotation (3, 3), centre (3,), half extents (3,)) in the world of a box holding an obstacle's shape: its
    local AABB placed where the (world-fixed) object is."""
    shape = obj.geometry
    shape.computeLocalAABB()
    lo, hi = np.asarray(shape.aabb_local.min_, dtype=float), np.asarray(shape.aabb_local.max_, dtype=float)
    M = obj.placement
    return M.rotation.copy(), M.act(0.5 * (lo + hi)), 0.5 * (hi - lo)


def _scene_model(robot: Robot, obstacles: list[Obstacle], geometries: list) -> tuple[pin.GeometryModel, int]:
    """Robot objects (with the given collision geometries) then the obstacles on the world joint."""
    gm = pin.GeometryModel()
    for geom, shape in zip(robot.collision_model.geometryObjects, geometries):
        obj = pin.GeometryObject(geom)
        obj.geometry = shape
        gm.addGeometryObject(obj)
    n_robot = len(geometries)
    for i, ob in enumerate(obstacles):
        placement = pin.SE3(ob.pose[:3, :3].copy(), ob.pose[:3, 3].copy())
        gm.addGeometryObject(pin.GeometryObject(f"obstacle_{i}_{ob.name}", 0, placement, ob.coal_shape()))
    return gm, n_robot


@dataclass
class _Scratch:
    """One thread's working data: the queries fill it, then read their results back from it."""

    mesh_data: pin.GeometryData
    broadphase: pin.BroadPhaseManager_DynamicAABBTreeCollisionManager  # holds mesh_data
    hull_data: pin.GeometryData


class SceneCollision:
    """Boolean collision and clearance of one robot among fixed primitive obstacles."""

    def __init__(self, robot: Robot, obstacles: list[Obstacle], refine_below: float = 0.02):
        self.robot = robot
        self.obstacles = list(obstacles)
        self.refine_below = refine_below  # m: hull distances below this are refined with the meshes
        exact = robot.geometry
        meshes = [g.geometry for g in robot.collision_model.geometryObjects]
        # boolean model: meshes; self pairs (SRDF-filtered) first, they are cheap and often the cause
        self._mesh, n_robot = _scene_model(robot, self.obstacles, meshes)
        for pair in exact.self_model.collisionPairs:
            self._mesh.addCollisionPair(pin.CollisionPair(pair.first, pair.second))
        self._n_self = len(exact.self_model.collisionPairs)
        allowed = robot.held_allowed_obstacles  # a held object may touch these (its support, while lifted off it)
        pairs = [
            (g, n_robot + i)
            for g in range(n_robot)
            for i, ob in enumerate(self.obstacles)
            if not (ob.name and ob.name in allowed.get(g, ()))
        ]
        for g, o in pairs:
            self._mesh.addCollisionPair(pin.CollisionPair(g, o))
        # distance model: hulls against obstacles only
        self._hull, _ = _scene_model(robot, self.obstacles, exact.hulls)
        for g, o in pairs:
            self._hull.addCollisionPair(pin.CollisionPair(g, o))
        self._scratch = PerThread(self._new_scratch)
        self._pairs = [(p.first, p.second) for p in self._hull.collisionPairs]
        self._is_mesh = [shape is not hull for shape, hull in zip(meshes, exact.hulls)]
        self._request = coal.DistanceRequest()
        # lower bounds on each pair's distance without computing it: the robot object's bounding sphere against the
        # obstacle's bounding box (both from coal's local AABBs), so ``clearance`` computes the pairs in the order of
        # their bound and stops where the bound passes the best distance found
        robot_objects = self._hull.geometryObjects[:n_robot]
        spheres = [_bounding_sphere(g.geometry) for g in robot_objects]
        self._joints = sorted({g.parentJoint for g in robot_objects})
        self._joint_row = np.array([self._joints.index(g.parentJoint) for g in robot_objects], dtype=np.intp)
        self._local_centres = np.array([g.placement.act(c) for g, (c, _) in zip(robot_objects, spheres)]).reshape(-1, 3)
        self._radii = np.array([r for _, r in spheres])
        boxes = [_bounding_box(g) for g in self._hull.geometryObjects[n_robot:]]
        self._box_R = np.array([R for R, _, _ in boxes]).reshape(-1, 3, 3)
        self._box_t = np.array([t for _, t, _ in boxes]).reshape(-1, 3)
        self._box_half = np.array([h for _, _, h in boxes]).reshape(-1, 3)
        self._first = np.array([g for g, _ in self._pairs], dtype=np.intp)
        self._second = np.array([o - n_robot for _, o in self._pairs], dtype=np.intp)

    def _new_scratch(self) -> _Scratch:
        mesh_data = pin.GeometryData(self._mesh)
        # a dynamic AABB tree over the same objects and pairs: 8x fewer narrow-phase tests (measured, MBM shelf)
        broadphase = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(self.robot.model, self._mesh, mesh_data)
        return _Scratch(mesh_data, broadphase, pin.GeometryData(self._hull))

    @property
    def _hull_data(self) -> pin.GeometryData:
        return self._scratch.get().hull_data

    def collides(self, q: np.ndarray) -> bool:
        """True if the robot at q touches an obstacle or itself (exact meshes, through the AABB tree)."""
        broadphase = self._scratch.get().broadphase
        return bool(pin.computeCollisions(self.robot.model, self.robot.data, broadphase, self.robot.pin_q(q), True))

    def clearance(self, q: np.ndarray) -> float:
        """Certified lower bound (m) on the robot-obstacle distance at q, exact below ``refine_below``.

        The hull distances are computed pair by pair in the order of a cheap lower bound (``_pair_bounds``) until the
        next bound is above the best distance found (the others cannot be nearer): 4-5 pairs of the 119-357 of an MBM
        scene (measured: 1.6x faster than every pair in one C++ pass, equal to GJK's 1e-6 m)."""
        if not self.obstacles:
            return np.inf
        robot, data = self.robot, self._hull_data
        pin.updateGeometryPlacements(robot.model, robot.data, self._hull, data, robot.pin_q(q))
        bounds = self._pair_bounds(robot.data.oMi)
        order = np.argsort(bounds)
        hull = np.full(len(bounds), np.inf)
        best = np.inf
        for idx in order:
            if bounds[idx] >= best:
                break
            hull[idx] = float(pin.computeDistance(self._hull, data, int(idx)).min_distance)
            best = min(best, hull[idx])
        if best >= self.refine_below:
            return best  # most calls: no pair near
        # every pair that may be near; a bound is <= 0 for a penetrating pair but no bound on its depth: in contact,
        # every pair with a bound <= 0 is computed (the deepest is reported, as computing all pairs did)
        for idx in np.flatnonzero((bounds < self.refine_below) & ~np.isfinite(hull)):
            hull[idx] = float(pin.computeDistance(self._hull, data, int(idx)).min_distance)
        hull = np.where(np.isfinite(hull), hull, bounds)  # the rest: their bound, >= refine_below
        exact, unrefined = np.inf, np.inf  # exact minimum over refined pairs; lower bound of the others
        for idx in np.argsort(hull):
            if hull[idx] >= min(exact, self.refine_below):
                unrefined = float(hull[idx])
                break
            g, o = self._pairs[idx]
            if not self._is_mesh[g]:
                exact = min(exact, float(hull[idx]))
                continue
            exact = min(exact, self._mesh_distance(g, o)[0])
        return min(exact, unrefined)

    def _pair_bounds(self, oMi) -> np.ndarray:
        """(pairs,) lower bounds (m) on the pairs' distances at the joint placements ``oMi``: each robot object's
        bounding sphere against each obstacle's bounding box (every object against every box, then the pairs')."""
        M = np.array([oMi[j].homogeneous for j in self._joints])[self._joint_row]  # (G, 4, 4)
        centres = np.einsum("gij,gj->gi", M[:, :3, :3], self._local_centres) + M[:, :3, 3]  # (G, 3)
        local = np.einsum("oji,goj->goi", self._box_R, centres[:, None, :] - self._box_t)  # (G, O, 3) box frames
        outside = np.maximum(np.abs(local) - self._box_half, 0.0)
        gaps = np.sqrt(np.einsum("goi,goi->go", outside, outside)) - self._radii[:, None]
        return gaps[self._first, self._second]

    def _mesh_distance(self, g: int, o: int) -> tuple[float, coal.DistanceResult]:
        """Distance of robot mesh g to obstacle o at the hull model's placements of the last query (``clearance``
        or ``witness``)."""
        M_g, M_o = self._hull_data.oMg[g], self._hull_data.oMg[o]
        res = coal.DistanceResult()
        d = coal.distance(
            self._mesh.geometryObjects[g].geometry,
            coal.Transform3s(M_g.rotation, M_g.translation),
            self._hull.geometryObjects[o].geometry,
            coal.Transform3s(M_o.rotation, M_o.translation),
            self._request,
            res,
        )
        return float(d), res

    def witness(self, q: np.ndarray) -> tuple[np.ndarray, int]:
        """(point (3,), obstacle index): the obstacle point nearest the robot's meshes at q (exact, slow:
        every pair; for the repair after a failed check, where the learned cloud had no point near it)."""
        robot = self.robot
        pin.computeDistances(robot.model, robot.data, self._hull, self._hull_data, robot.pin_q(q))
        best, point, index = np.inf, np.zeros(3), -1
        n_robot = len(self._is_mesh)
        for g, o in self._pairs:
            d, res = self._mesh_distance(g, o)
            if d < best:
                best, point, index = float(d), np.array(res.getNearestPoint2()), o - n_robot
        return point, index
