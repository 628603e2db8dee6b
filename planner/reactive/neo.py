"""NEO's obstacle rows: velocity dampers on exact closest-point distances between robot bodies and obstacles.

For each collision object of a moving body and each obstacle closer than d_i (coal), with
p_l, p_o the closest points and n = (p_o - p_l) / |p_o - p_l|, the row is
n^T J_l qdot - n^T pdot_o <= xi (d - d_s) / (d_i - d_s), J_l the base-frame translational Jacobian
of the body point at p_l. (The reference code multiplies the world-frame normal by a link-frame
Jacobian taken at the shape's origin; this is the consistent form.)
"""

from __future__ import annotations

import coal
import igl
import numpy as np
import pinocchio as pin

from ..robot.arm import Robot
from .configuration import ArmConfiguration
from .controller import ControllerSettings, ReactiveController
from .limits import Constraint, DamperSettings, JointLimitDamper, Limit, damper_constraint
from .neoss import BodyParts, CloudRadius, LearnedObstacles, cloud_radius
from .selfrows import geometry_bodies
from .world import Observation


def bounding_radius(shape: coal.ShapeBase) -> float:
    """Radius (m) of a sphere about the shape's origin that contains it (sphere, box, cylinder)."""
    if isinstance(shape, coal.Sphere):
        return float(shape.radius)
    if isinstance(shape, coal.Box):
        return float(np.linalg.norm(shape.halfSide))
    return float(np.hypot(shape.radius, shape.halfLength))


class ClosestPointObstacles:
    """NEO's obstacle limit: one row per (robot collision object, obstacle) pair closer than d_i, the closest
    ``max_rows``. Rows per collision object, as in the reference (the Panda hand is its mesh and eight
    finger boxes), so a second object of a body cannot close in unconstrained while another holds d_s.
    """

    def __init__(self, robot: Robot, settings: DamperSettings, max_rows: int):
        self.robot = robot
        self.settings = settings
        self.max_rows = max_rows
        self.geometry_data = pin.GeometryData(robot.collision_model)
        self.owner = geometry_bodies(robot)  # (G,) body of each collision object
        moving = np.array([j >= 0 for j in robot.chain.body_joint])
        self.body_geometries = {int(k): np.flatnonzero(self.owner == k).tolist() for k in np.flatnonzero(moving)}
        self.spheres = [b.bounding_sphere for b in robot.bodies_info]  # (centre (3,) body frame, radius m)
        self.request = coal.DistanceRequest()

    def closest_points(self, conf: ArmConfiguration, world: Observation) -> list[tuple]:
        """Pairs closer than d_i: (body, obstacle, d m, p_link (3,), p_obstacle (3,), coal normal (3,)), world.

        Bodies whose bounding sphere is farther than d_i from the obstacle's are skipped without a coal call.
        """
        robot, d_i = self.robot, self.settings.influence
        pin.updateGeometryPlacements(robot.model, conf.data, robot.collision_model, self.geometry_data)
        objects = robot.collision_model.geometryObjects
        out = []
        for o, obstacle in enumerate(world.obstacles):
            shape, pose = obstacle.coal_shape(), obstacle.pose
            T_o, r_o = coal.Transform3s(pose[:3, :3], pose[:3, 3]), bounding_radius(shape)
            for k, geoms in self.body_geometries.items():
                centre, radius = self.spheres[k]
                T_k = conf.body_poses[k]
                if np.linalg.norm(T_k[:3, :3] @ centre + T_k[:3, 3] - pose[:3, 3]) - radius - r_o >= d_i:
                    continue
                for g in geoms:
                    oMg = self.geometry_data.oMg[g]
                    res = coal.DistanceResult()
                    T_g = coal.Transform3s(oMg.rotation, oMg.translation)
                    d = coal.distance(objects[g].geometry, T_g, shape, T_o, self.request, res)
                    if d < d_i:
                        out.append(
                            (k, o, d, res.getNearestPoint1().copy(), res.getNearestPoint2().copy(), res.normal.copy())
                        )
        return out

    def compute_qp_inequalities(self, conf: ArmConfiguration, world: Observation) -> Constraint:
        n = self.robot.n
        pairs = sorted(self.closest_points(conf, world), key=lambda p: p[2])[: self.max_rows]
        if not pairs:
            return Constraint(np.zeros((0, n)), np.zeros(0))
        bodies = np.array([p[0] for p in pairs])
        d = np.array([p[2] for p in pairs])
        p_link = np.array([p[3] for p in pairs])
        gap = np.array([p[4] for p in pairs]) - p_link
        length = np.linalg.norm(gap, axis=1, keepdims=True)
        fallback = np.array([p[5] for p in pairs])  # coal's normal, for touching shapes
        normal = np.where(length > 1e-9, gap / np.maximum(length, 1e-12), fallback)
        rate = np.einsum("mi,mi->m", normal, world.velocities[[p[1] for p in pairs]])
        J = conf.point_jacobians(bodies, p_link)  # (m, 3, n)
        grad = -np.einsum("mi,min->mn", normal, J)  # dd/dq: the link moving along n closes the gap
        return damper_constraint(d, grad, rate, self.settings)


class _NoPenalty:
    """NEO has no self-collision term: P = 0."""

    def __init__(self, n: int):
        self._value = (0.0, np.zeros(n))

    def __call__(self, q: np.ndarray) -> tuple[float, np.ndarray]:
        return self._value


class ExactCloudObstacles(LearnedObstacles):
    """NEO's obstacle rows from a point cloud: eq. 14 with the exact distance from each body's collision meshes
    to the points in place of the learned d_k, so the two controllers differ only in the distance they use.

    The worst point per (body part, cluster) is found as NEO-SS finds it (part spheres rank the points, the
    ``candidates`` best per part and cluster are measured), here by libigl AABB trees built once per body, in
    the body frame, over all its meshes (the Panda hand's mesh and its eight finger boxes); the distance is
    unsigned (a point inside a body is a collision already) and its gradient in the point is the unit vector
    from the closest surface point. The rows are -dd/dq qdot <= xi (d - d_s) / (d_i - d_s) - v_p, as NEO-SS's:
    a cloud carries no velocities, only the speed bound.
    """

    def __init__(
        self,
        robot: Robot,
        settings: DamperSettings,
        max_rows: int,
        parts: BodyParts | None = None,
        candidates: int = 8,
        radius: CloudRadius | None = None,
    ):
        self.model = None
        self._setup(robot, settings, max_rows, _NoPenalty(robot.n), parts, candidates, radius)
        self._meshes, self._trees = [], []
        for k in self._moving:
            V, F, offset = [], [], 0
            for vertices, faces in robot.geometry.components[k]:
                V.append(vertices)
                F.append(faces + offset)
                offset += len(vertices)
            V, F = np.ascontiguousarray(np.vstack(V)), np.ascontiguousarray(np.vstack(F))
            tree = igl.AABB()
            tree.init(V, F)
            self._meshes.append((V, F))
            self._trees.append(tree)

    def _closest(self, i: int, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (m,) and closest surface points (m, 3) of body-frame points p (m, 3) to moving body i."""
        V, F = self._meshes[i]
        sq, _, closest = self._trees[i].squared_distance(V, F, np.ascontiguousarray(p, dtype=np.float64))
        return np.sqrt(np.ravel(sq)), np.reshape(closest, (-1, 3))

    def body_distances(self, p_body: np.ndarray, valid: np.ndarray, index: np.ndarray) -> np.ndarray:
        out = np.full(valid.shape, np.inf)
        for i in np.flatnonzero(valid.any(1)):
            used = np.flatnonzero(valid[i])
            _, first, inverse = np.unique(index[i, used], return_index=True, return_inverse=True)
            out[i, used] = self._closest(i, p_body[i, used[first]])[0][inverse]
        return out

    def body_gradients(self, p_body: np.ndarray, b: np.ndarray, g: np.ndarray) -> np.ndarray:
        out = np.zeros((len(b), 3))
        for i in np.unique(b):
            rows = np.flatnonzero(b == i)
            p = p_body[i, g[rows]]
            d, closest = self._closest(i, p)
            out[rows] = (p - closest) / np.maximum(d, 1e-9)[:, None]
        return out


def build_neo(robot: Robot, settings: ControllerSettings | None = None, cloud: bool = False) -> ReactiveController:
    """The NEO baseline: pose servo, manipulability, joint-limit dampers and exact obstacle rows: closest points
    to the exact primitives (``cloud=False``, the paper's NEO) or to the points of a cloud (``cloud=True``)."""
    settings = settings or ControllerSettings()
    rows: Limit = (
        ExactCloudObstacles(
            robot,
            settings.obstacles,
            settings.obstacle_rows,
            radius=cloud_radius(settings),
        )
        if cloud
        else ClosestPointObstacles(robot, settings.obstacles, settings.obstacle_rows)
    )
    limits = [JointLimitDamper(robot.limit_lower, robot.limit_upper, settings.joints), rows]
    return ReactiveController(robot, limits, settings)
