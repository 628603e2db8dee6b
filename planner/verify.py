"""The judge: a path is accepted only if the exact geometry certifies every configuration along it.

Obstacle clearance is certified continuously by conservative advancement: at a configuration
with exact clearance c, no point of the robot can reach an obstacle before some body point moves
by c, and a joint step dq moves no body point by more than sum_j lever_j |dq_j| (lever_j bounds the
distance from joint j to any point downstream of it). Self-collision is checked at steps of at most
``resolution`` metres of body-point motion, and joint limits at every waypoint.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .collision import SceneCollision
from .geometry import Obstacle
from .robot import Robot


@dataclass
class Verification:
    ok: bool
    min_clearance: float  # m, smallest certified clearance met (exact below 2 cm; inf without obstacles)
    checks: int  # exact clearance evaluations
    self_checks: int  # exact self-collision evaluations
    reason: str = ""
    segment: int | None = None  # first failing segment
    position: float | None = None  # where it fails, in waypoint units (segment + fraction)
    positions: list[float] = field(default_factory=list)  # every failure found (one per segment at most)
    self_collision: bool = False  # some failure is a self-collision
    witnesses: list[tuple[np.ndarray, int]] = field(default_factory=list)  # (obstacle point, obstacle index)
    # nearest the robot where a failure came too close to a primitive obstacle


def lever_arms(robot: Robot) -> np.ndarray:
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


class PathChecker:
    """Exact clearance of a robot against primitive obstacles and/or a point cloud."""

    def __init__(self, robot: Robot, obstacles: list[Obstacle] | None = None, cloud: np.ndarray | None = None):
        self.robot = robot
        self.obstacles = list(obstacles or [])
        self.cloud = None if cloud is None or len(cloud) == 0 else np.asarray(cloud, dtype=float)
        self.lever = lever_arms(robot)
        self.scene = SceneCollision(robot, self.obstacles)

    def clearance(self, q: np.ndarray) -> float:
        """Certified signed clearance (m) at q: exact within 2 cm of contact, a lower bound beyond; inf when
        there is nothing to hit."""
        c = self.scene.clearance(q)
        if self.cloud is not None:
            c = min(c, float(self.robot.geometry.distance(q, self.cloud).min()))
        return c

    def valid(self, q: np.ndarray) -> bool:
        """q is free of self-collision and of contact with the obstacles and the cloud (exact)."""
        if self.scene.collides(q):
            return False
        return self.cloud is None or float(self.robot.geometry.distance(q, self.cloud).min()) > 0

    def motion_bound(self, dq: np.ndarray) -> float:
        """Upper bound (m) on how far any body point moves along the straight joint step dq."""
        return float(np.abs(dq) @ self.lever)

    def verify(
        self, path: np.ndarray, resolution: float = 0.01, certify_below: float = 1e-4, every_failure: bool = False
    ) -> Verification:
        """Certify the piecewise-linear joint path (M, n); stops at the first uncertifiable point, or with
        ``every_failure`` goes on to the next segment and lists every failing position (for the repair)."""
        robot = self.robot
        path = np.asarray(path, dtype=float)
        out = Verification(True, np.inf, 0, 0)
        for i, q in enumerate(path):
            if np.any(q < robot.lower - 1e-9) or np.any(q > robot.upper + 1e-9):
                return _fail(out, f"waypoint {i} leaves the joint limits", max(i - 1, 0))
        for seg, (qa, qb) in enumerate(zip(path[:-1], path[1:])):
            failure = self._segment(out, seg, qa, qb, resolution, certify_below)
            if failure is not None:
                _fail(out, *failure)
                if not every_failure:
                    return out
        return out

    def _segment(self, out: Verification, seg: int, qa, qb, resolution: float, certify_below: float):
        """(reason, segment, position) of the first failure on the segment qa -> qb, or None."""
        dq = qb - qa
        L = self.motion_bound(dq)
        steps = max(1, int(np.ceil(L / resolution)))  # self-collision at <= resolution of body motion
        for s in np.linspace(0.0, 1.0, steps + 1)[(1 if seg else 0) :]:
            out.self_checks += 1
            if self.robot.geometry.in_self_collision(qa + s * dq):
                out.self_collision = True
                return f"self-collision on segment {seg} at s={s:.3f}", seg, seg + s
        if not (self.obstacles or self.cloud is not None):
            return None
        s = 0.0
        while True:
            c = self.clearance(qa + s * dq)
            out.checks += 1
            out.min_clearance = min(out.min_clearance, c)
            if c < certify_below:
                why = "collision" if c <= 0 else f"clearance {c * 1e3:.3f} mm too small to certify"
                if self.obstacles and self.scene.clearance(qa + s * dq) <= c:
                    out.witnesses.append(self.scene.witness(qa + s * dq))
                return f"{why} on segment {seg} at s={s:.3f}", seg, seg + s
            if s >= 1.0 or L == 0.0:
                return None
            s = min(1.0, s + c / L)


def _fail(out: Verification, reason: str, segment: int, position: float | None = None) -> Verification:
    """Record a failure; the first one names the reason, segment and position."""
    if out.ok:
        out.ok, out.reason, out.segment, out.position = False, reason, segment, position
    if position is not None:
        out.positions.append(position)
    return out
