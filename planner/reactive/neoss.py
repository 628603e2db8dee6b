"""NEO-SS (SDF-SC eq. 14): obstacle rows from the learned distance D over a point cloud, and a self-collision row.

Per part of each moving body and per cluster (one segmented obstacle), the worst point among those
with D < d_i gives the row -dD/dq qdot <= xi (D - d_s) / (d_i - d_s) - v_p: D is 1-Lipschitz in the point, so
obstacle points moving at most at v_p lower D by at most v_p per second. D here is body k's own
learned distance d_k(T_k^-1 p) plus the self-collision penalty P(S(q)) (the model's D restricted to
that body), so every body part nearing an obstacle keeps its own row, as NEO's collision objects
do. The self-collision row
is the same damper on P(S(q)), with gradient P'(S) dS/dq.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh
from scipy.cluster.vq import kmeans2

from ..errors import InputError
from ..learned.model import CollisionModel
from ..learned.sdf.network import value_and_gradient
from ..robot.arm import Robot
from ..world.cloud import estimate_radius
from .configuration import ArmConfiguration
from .controller import ControllerSettings, ReactiveController
from .limits import Constraint, DamperSettings, JointLimitDamper, Limit, damper_constraint
from .selfrows import ExactSelfDamper
from .world import Observation


class CloudRadius:
    """The cloud radius r (m) of the planner's certificate (``planner.world.cloud.estimate_radius``: 0.75 x the
    90th percentile of the nearest-neighbour spacing) of the clouds a controller is given, so that its rows hold
    between the sensed points too: every surface point lies within about r of a sensed one, so a distance to the
    points less r bounds the distance to the surface. A sensor's spacing changes slowly (spheres at 0.2 m/s move
    5 cm in a quarter second), so r is re-estimated every ``every`` calls on ``sample`` points, not every step;
    ``reset`` (each run's start) forgets it."""

    def __init__(self, every: int = 25, sample: int = 200):
        if every < 1 or sample < 2:
            raise InputError(f"CloudRadius needs every >= 1 and sample >= 2; got {every}, {sample}")
        self.every, self.sample = every, sample
        self.reset()

    def reset(self) -> None:
        self._calls, self._r = 0, 0.0

    def __call__(self, points: np.ndarray) -> float:
        """r (m) for the cloud (N, 3); 0 for fewer than two points."""
        if self._calls % self.every == 0 or self._r == 0.0:
            self._r = estimate_radius(points, sample=self.sample) if len(points) >= 2 else 0.0
        self._calls += 1
        return self._r


def cloud_radius(settings: ControllerSettings) -> CloudRadius | None:
    """The controller's cloud radius (re-estimated every ``settings.cloud_radius_every`` steps), None when 0."""
    return CloudRadius(settings.cloud_radius_every) if settings.cloud_radius_every > 0 else None


class SelfPenalty:
    """P(S(q)) and dP/dq (n,) of a model's self-collision SVM, and the score S with dS/dq, cached for the last q
    (the obstacle rows and the self row both need them)."""

    def __init__(self, model: CollisionModel):
        self.selfcollision = model.selfcollision
        self.n = model.robot.n
        self._q: np.ndarray | None = None
        self._value: tuple[float, np.ndarray] = (0.0, np.zeros(self.n))
        self._score: tuple[float, np.ndarray] = (np.inf, np.zeros(self.n))

    def _update(self, q: np.ndarray) -> None:
        if self.selfcollision is not None and (self._q is None or not np.array_equal(q, self._q)):
            s, ds = self.selfcollision.score_and_gradient(q)
            value = float(self.selfcollision.penalty(s)[0])
            self._value = (value, self.selfcollision.penalty_derivative(s)[0] * ds[0])
            self._score = (float(s[0]), ds[0])
            self._q = q.copy()

    def __call__(self, q: np.ndarray) -> tuple[float, np.ndarray]:
        self._update(q)
        return self._value

    def score(self, q: np.ndarray) -> tuple[float, np.ndarray]:
        """S(q) - the SVM's colliding threshold (< 0: the SVM says colliding) and dS/dq (n,); inf without an SVM."""
        self._update(q)
        offset = self.selfcollision.threshold if self.selfcollision is not None else 0.0
        return self._score[0] - offset, self._score[1]


@dataclass(frozen=True)
class WorstPoints:
    """The points that give the obstacle rows: the worst per (body part, cluster) with D < d_i, one row per point."""

    bodies: np.ndarray  # (m,) body index
    points: np.ndarray  # (m, 3) m, world
    D: np.ndarray  # (m,) m, d_k + P(S(q))
    grad: np.ndarray  # (m, n) dD/dq, 1/rad


@dataclass(frozen=True)
class BodyParts:
    """Each body split into ``P`` parts (k-means of its surface), each with a sphere holding its surface samples.

    Rows are made per (part, cluster), not per (body, cluster): a body that turns can bring one of its
    parts towards an obstacle while another part recedes (the Panda hand's fingers: NEO has them as
    separate collision objects), and a single row per body would not see it.
    """

    centres: np.ndarray  # (K, P, 3) m, body frames
    radii: np.ndarray  # (K, P) m

    @classmethod
    def build(cls, robot: Robot, parts: int = 4, seed: int = 0) -> BodyParts:
        rng = np.random.default_rng(seed)
        centres, radii = [], []
        for body in robot.bodies_info:
            surface, _ = trimesh.sample.sample_surface_even(body.mesh, 3000, seed=seed)
            surface = np.vstack([surface, body.mesh.vertices])
            c, owner = kmeans2(surface, parts, seed=rng, minit="++")
            r = [
                np.linalg.norm(surface[owner == j] - c[j], axis=1).max() if (owner == j).any() else 0.0
                for j in range(parts)
            ]
            centres.append(c)
            radii.append(np.array(r) + 0.003)  # the surface between samples
        return cls(np.array(centres), np.array(radii))


class LearnedObstacles:
    """NEO-SS obstacle limit: rows from the learned D at the worst point per (moving body part, cluster).

    Finding the worst points without running the networks on the whole cloud: each part's sphere
    distance |p - c| - r ranks the cluster's points (the spheres hold the body's surface, so a point
    farther than d_i from all of them is farther than d_i from the body and is culled), the
    ``candidates`` best-ranked points per (part, cluster) are evaluated in one batched pass, and the
    value and gradient at each winner in a second, tiny pass. The networks run without the model's
    cutoff, whose sphere-prior values in the cutoff band would understate D. With the shipped model,
    on clouds from the simulated scenarios, the worst point of 99.9 % of the (body, cluster) pairs is
    the one a full evaluation of the cloud finds, and the others miss it by under 2 mm (tested).
    """

    def __init__(
        self,
        model: CollisionModel,
        settings: DamperSettings,
        max_rows: int,
        penalty: SelfPenalty,
        parts: BodyParts | None = None,
        candidates: int = 8,
        radius: CloudRadius | None = None,
    ):
        self.model = model
        self._setup(model.robot, settings, max_rows, penalty, parts, candidates, radius)

    def _setup(self, robot, settings, max_rows, penalty, parts, candidates, radius) -> None:
        """What every obstacle-row source from points keeps, whatever gives its distance (NEO's exact meshes too)."""
        self.robot = robot
        self.settings = settings
        self.max_rows = max_rows
        self.penalty = penalty
        self.candidates = candidates
        self.radius = radius
        self._moving = np.flatnonzero([j >= 0 for j in robot.chain.body_joint])
        self.parts = parts or BodyParts.build(robot)
        self._centres = self.parts.centres[self._moving]  # (B, P, 3) m, body frames
        self._radii = self.parts.radii[self._moving]  # (B, P) m

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        """Body-frame points of the moving bodies (B, M, 3) as the networks' (K, M, 3) input (fixed bodies: 0)."""
        full = np.zeros((self.model.robot.K, *x.shape[1:]))
        full[self._moving] = x
        return torch.as_tensor(full, dtype=self.model.dtype, device=self.model.device)

    def body_distances(self, p_body: np.ndarray, valid: np.ndarray, index: np.ndarray) -> np.ndarray:
        """(B, M) distance of body-frame points (B, M, 3) to their moving body (the learned d_k). ``valid`` (B, M)
        marks the points whose value is used and ``index`` (B, M) their cloud indices (repeats are one point);
        the network evaluates all of them in one batch."""
        with torch.no_grad():
            return self.model.net(self._tensor(p_body)).cpu().numpy().astype(np.float64)[self._moving]

    def body_gradients(self, p_body: np.ndarray, b: np.ndarray, g: np.ndarray) -> np.ndarray:
        """(m, 3) gradient of that distance in the point, body frame, at the points p_body[b, g] of (B, M, 3)."""
        _, g_body = value_and_gradient(self.model.net, self._tensor(p_body))
        return g_body.cpu().numpy().astype(np.float64)[self._moving][b, g]

    def worst_points(
        self, conf: ArmConfiguration, points: np.ndarray, labels: np.ndarray, margin: float = 0.0
    ) -> WorstPoints:
        """Worst points of the cloud (N, 3) m with cluster labels (N,) at the configuration of ``conf``; their D
        is less ``margin`` (m: the cloud radius, for the surface between the points)."""
        d_i, n = self.settings.influence, self.robot.n
        empty = WorstPoints(np.zeros(0, dtype=int), np.zeros((0, 3)), np.zeros(0), np.zeros((0, n)))
        if len(points) == 0:
            return empty
        pen, dpen = self.penalty(conf.q)
        pen = pen - margin
        T = conf.body_poses[self._moving]
        R, t = T[:, :3, :3], T[:, :3, 3]
        B, P = self._radii.shape
        centres = (self._centres @ R.transpose(0, 2, 1) + t[:, None]).reshape(B * P, 3)  # world, group g = (b, j)
        sq = (centres * centres).sum(1)[:, None] - 2.0 * centres @ points.T + (points * points).sum(1)[None]
        prior = np.sqrt(np.maximum(sq, 0.0)) - self._radii.reshape(-1, 1) + pen  # (B P, N)
        near = prior < d_i
        if not near.any():
            return empty
        clusters = [np.flatnonzero(labels == c) for c in np.unique(labels[near.any(0)])]
        C, s = len(clusters), min(self.candidates, *(len(m) for m in clusters))
        top, valid = [], []  # per cluster: (B P, s) candidate indices and whether each is within d_i
        for members in clusters:
            masked = np.where(near[:, members], prior[:, members], np.inf)
            pick = np.argpartition(masked, s - 1, axis=1)[:, :s]
            top.append(members[pick])
            valid.append(np.isfinite(masked[np.arange(B * P)[:, None], pick]))
        # (C, B, P, s) -> (B, P C, s): group (part j, cluster c) of body b at column j C + c
        top = np.stack(top).reshape(C, B, P, s).transpose(1, 2, 0, 3).reshape(B, P * C, s)
        valid = np.stack(valid).reshape(C, B, P, s).transpose(1, 2, 0, 3).reshape(B, P * C, s)
        p_body = (points[top.reshape(B, -1)] - t[:, None]) @ R  # (B, P C s, 3): R^T (p - t)
        value = self.body_distances(p_body, valid.reshape(B, -1), top.reshape(B, -1))
        value = np.where(valid, value.reshape(B, P * C, s) + pen, np.inf)
        slot = value.argmin(2)  # (B, P C)
        rows, cols = np.arange(B)[:, None], np.arange(P * C)[None]
        D, index = value[rows, cols, slot], top[rows, cols, slot]  # (B, P C): each group's worst point
        b, g = np.nonzero(d_i > D)
        # parts of one body often share a winner: one row per (body, point)
        _, first = np.unique(b * len(points) + index[b, g], return_index=True)
        b, g = b[first], g[first]
        keep = np.argsort(D[b, g])[: self.max_rows]
        b, g = b[keep], g[keep]
        if len(b) == 0:
            return empty
        winners = p_body.reshape(B, P * C, s, 3)[rows, cols, slot]
        g_body = self.body_gradients(winners, b, g)
        bodies, index = self._moving[b], index[b, g]
        g_world = (R[b] @ g_body[..., None])[..., 0]
        J = conf.point_jacobians(bodies, points[index])  # (m, 3, n)
        return WorstPoints(bodies, points[index], D[b, g], -(g_world[:, None] @ J)[:, 0] + dpen[None])

    def reset(self) -> None:
        """A new run: forget the last cloud radius."""
        if self.radius is not None:
            self.radius.reset()

    def compute_qp_inequalities(self, conf: ArmConfiguration, world: Observation) -> Constraint:
        margin = self.radius(world.points) if self.radius is not None and len(world.points) else 0.0
        worst = self.worst_points(conf, world.points, world.labels, margin)
        return damper_constraint(worst.D, worst.grad, np.full(len(worst.D), -world.speed_bound), self.settings)


class SelfCollisionDamper:
    """One row from the self-collision SVM: -dS/dq qdot <= xi (s - s_s) / (s_i - s_s), s = S(q) - threshold.

    The damper acts on the score itself, not on P(S): P is flat (above -0.001) down to scores where the SVM
    already says colliding (P(threshold) is about -2e-5 for the shipped Panda SVM), so a damper on P wakes up
    only inside the colliding region, too late to stop the arm (contacts at P = -0.003 and -0.015 were seen).
    On the score, s_i = +3 and s_s = -0.6 span about 8 cm to 2 cm of exact self distance for the Panda SVM
    (random contacts: 95 % below s = -2.0, but a hand sliding past link 0 was in contact at s = -0.95; the
    lowest start or goal score of the scenarios: s = -0.39, so every target stays reachable).
    """

    max_rows = 1

    def __init__(self, penalty: SelfPenalty, settings: DamperSettings):
        self.penalty = penalty
        self.settings = settings

    def compute_qp_inequalities(self, conf: ArmConfiguration, world: Observation) -> Constraint:
        value, grad = self.penalty.score(conf.q)
        return damper_constraint(np.array([value]), grad[None], np.zeros(1), self.settings)


def build_neoss(model: CollisionModel, settings: ControllerSettings | None = None) -> ReactiveController:
    """NEO-SS: NEO's QP with the obstacle rows from the learned D and, when the model has an SVM, a self row."""
    settings = settings or ControllerSettings()
    robot = model.robot
    penalty = SelfPenalty(model)
    limits: list[Limit] = [
        JointLimitDamper(robot.limit_lower, robot.limit_upper, settings.joints),
        LearnedObstacles(model, settings.obstacles, settings.obstacle_rows, penalty, radius=cloud_radius(settings)),
    ]
    if model.selfcollision is not None:
        limits.append(SelfCollisionDamper(penalty, settings.self_collision))
    if settings.self_rows > 0:
        gate = settings.self_gate if model.selfcollision is not None else np.inf
        limits.append(
            ExactSelfDamper(
                robot, settings.exact_self, settings.self_rows, gate, penalty.score if gate < np.inf else None
            )
        )
    return ReactiveController(robot, limits, settings)
