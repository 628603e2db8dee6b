"""Self-collision rows the controller can trust: velocity dampers on certified lower bounds of the self distances.

The SVM score of NEO-SS is a classifier's margin, not a distance: arms were seen in exact self contact at
scores the SVM calls free. These rows use the robot's own geometry instead, as ``ExactGeometry.self_clearance``
does: the SRDF-filtered self pairs between the collision objects' convex hulls (one C++ pass; each hull holds
its mesh, so a hull distance bounds the mesh distance from below). For each pair with hull distance d < d_i
(the closest ``max_rows``), with p_a, p_b its witness points on objects a, b and n = (p_b - p_a) / |p_b - p_a|,
the row is -n^T (J_b(p_b) - J_a(p_a)) qdot <= xi (d - d_s) / (d_i - d_s): the damper of ``limits`` on d, so
every hull pair, hence every mesh pair, stays at least d_s apart (up to the step's discretisation).

``gate`` spends the pass only where it is needed: with the SVM's score s (``SelfPenalty.score``, the distance
to its colliding threshold) above ``gate`` the rows are skipped, as the SVM puts the arm far from any self
contact there. ``gate = inf`` runs the pass at every step.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..errors import InputError
from ..robot.arm import Robot
from .configuration import ArmConfiguration
from .limits import Constraint, DamperSettings, damper_constraint
from .world import Observation


def geometry_bodies(robot: Robot) -> np.ndarray:
    """(G,) index in ``robot.bodies`` of each collision object: its URDF link, or the link it was merged into.

    Links behind a locked joint (the Panda's fingers) belong to their parent link's body, as in
    ``Robot``'s own grouping; the reduced model loses that tree, so it is read from the full model.
    """
    full = robot.full_model
    index = []
    for geom in robot.collision_model.geometryObjects:
        fid = full.getFrameId(robot.model.frames[geom.parentFrame].name)
        while full.frames[full.frames[fid].parentFrame].name in robot.locked:
            fid = full.frames[full.frames[fid].parentFrame].parentFrame
        index.append(robot.bodies.index(full.frames[fid].name))
    return np.array(index)


class ExactSelfDamper:
    """Damper rows on the convex-hull distances of the robot's self pairs (see the module docstring).

    Never relaxed (``relaxable``): the arm alone sets its self distances, so these rows and the joint limits'
    can always be met together (qdot = 0 meets them wherever they hold), and a relaxation shared with the
    obstacle rows let the arm into self contact while dodging between obstacles (scenario 34).
    """

    relaxable = False

    def __init__(self, robot: Robot, settings: DamperSettings, max_rows: int = 4, gate: float = np.inf, score=None):
        if max_rows < 1:
            raise InputError(f"max_rows must be >= 1; got {max_rows}")
        if gate < np.inf and score is None:
            raise InputError("a finite gate needs the SVM score (a SelfPenalty); give score= or gate=inf")
        self.robot = robot
        self.settings = settings
        self.max_rows = max_rows
        self.gate = gate
        self.score = score
        self.model = robot.geometry.self_hull_model
        self.data = pin.GeometryData(self.model)
        owner = geometry_bodies(robot)
        self._pairs = np.array([(p.first, p.second) for p in self.model.collisionPairs], dtype=int).reshape(-1, 2)
        self._bodies = owner[self._pairs]  # (pairs, 2) body of each side
        self.passes = 0  # steps that ran the hull pass (the others were gated off)

    def distances(self, conf: ArmConfiguration) -> np.ndarray:
        """Hull distances (pairs,) m at the configuration of ``conf`` (< 0: the hulls overlap by that much)."""
        pin.updateGeometryPlacements(self.robot.model, conf.data, self.model, self.data)
        pin.computeDistances(self.model, self.data)
        return np.array([r.min_distance for r in self.data.distanceResults])

    def rows(self, conf: ArmConfiguration) -> tuple[np.ndarray, np.ndarray]:
        """(m,) hull distances below d_i (the closest ``max_rows``) and their gradients dd/dq (m, n)."""
        n = self.robot.n
        d = self.distances(conf)
        self.passes += 1
        pick = np.flatnonzero(d < self.settings.influence)
        pick = pick[np.argsort(d[pick])][: self.max_rows]
        if len(pick) == 0:
            return np.zeros(0), np.zeros((0, n))
        results = [self.data.distanceResults[int(i)] for i in pick]
        p1 = np.array([r.getNearestPoint1() for r in results]).reshape(-1, 3)
        p2 = np.array([r.getNearestPoint2() for r in results]).reshape(-1, 3)
        gap = p2 - p1
        length = np.linalg.norm(gap, axis=1, keepdims=True)
        # apart: n = (p_b - p_a) / |p_b - p_a|; overlapping, the witness points cross over, and coal's normal
        # (from a to b, the direction that separates them fastest) stands in
        coal_normal = np.array([r.normal for r in results]).reshape(-1, 3)
        normal = np.where((d[pick, None] > 0) & (length > 1e-9), gap / np.maximum(length, 1e-12), coal_normal)
        a, b = self._bodies[pick, 0], self._bodies[pick, 1]
        Ja = conf.point_jacobians(a, p1)  # (m, 3, n)
        Jb = conf.point_jacobians(b, p2)
        grad = np.einsum("mi,min->mn", normal, Jb - Ja)  # d grows as b moves along n away from a
        return d[pick], grad

    def compute_qp_inequalities(self, conf: ArmConfiguration, world: Observation) -> Constraint:
        if self.gate < np.inf and self.score(conf.q)[0] > self.gate:
            return Constraint(np.zeros((0, self.robot.n)), np.zeros(0))
        d, grad = self.rows(conf)
        return damper_constraint(d, grad, np.zeros(len(d)), self.settings)
