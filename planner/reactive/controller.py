"""The reactive QP (NEO, Haviland & Corke 2021), built once as a CasADi ``conic`` problem and re-solved every step.

Decision x = (qdot, delta, r) in R^(n+7). Minimise 1/2 x^T Q x + c^T x with Q = diag(lambda_q I_n, 1/e I_6, w_r)
(e the summed pose error, so the slack grows dear as the target nears) and c = (-J_m, 0, c_r); subject to
J_e qdot + delta = nu (the pose servo), the limits' rows G qdot - r <= h, |qdot| <= the velocity limits,
|delta| <= the slack bound and r >= 0. r relaxes every damper row at once, at a linear price c_r far above
any multiplier the rows carry, so r = 0 whenever the rows can all be met (an exact penalty) and otherwise
the QP moves with the least violation of the worst row instead of failing (dampers that demand retreats in
opposing directions, between two obstacles). ``relaxation_cost = 0`` drops r: the rows are hard, as in NEO.
The sparsity is fixed when the controller is built (6 equality rows plus each limit's ``max_rows``);
unused rows get G = 0, h = +inf, so only numbers change per step.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

import casadi as ca
import numpy as np

from ..errors import PlannerError
from ..robot.arm import Robot
from .configuration import ArmConfiguration
from .limits import DamperSettings, JointLimitDamper, Limit
from .tasks import ManipulabilityTask, PoseTask
from .world import Observation


class QPSolver(Enum):
    """CasADi conic plugins the controller can use."""

    QPOASES = "qpoases"
    OSQP = "osqp"


@dataclass(frozen=True)
class ControllerSettings:
    """NEO's settings (the robotics-toolbox example's values unless noted) and the paper's damper values."""

    gain: float = 2.0  # 1/s, pose servo gain above the knee (reference: 0.5-1.0; 2 halves the time to arrive)
    gain_knee: float = 0.5  # summed error (m + rad) below which the gain grows as sqrt(knee / e) (0: constant)
    max_gain: float = 10.0  # 1/s, cap of the grown gain (dt = 0.01 s: Euler steps stay monotone below 100)
    threshold: float = 0.01  # summed |pose error| (m + rad) below which the target is reached
    joint_weight: float = 0.01  # lambda_q, weight of qdot in Q
    min_error: float = 1e-3  # floor of e in the slack weight 1/e (keeps Q finite at the target)
    # c = -weight * J_m (reference: 1). 3 keeps the arm off the singular configurations where a joint limit
    # traps the servo short of a reachable target (1 of 50 free-space targets at 1; 0 of 55 at 3)
    manipulability_weight: float = 3.0
    # summed error (m + rad) below which the manipulability weight falls linearly to 0 (0: never, as in NEO, where
    # it stalls the servo short of the target: the slack's pull, J^T delta / e, does not grow as e shrinks)
    manipulability_fade: float = 1.0
    slack_bound: float = 10.0  # |delta| bound (m/s, rad/s)
    relaxation_cost: float = 1e4  # c_r, linear price of the row relaxation r (0: hard rows, no r)
    relaxation_weight: float = 1.0  # w_r, its quadratic weight (keeps Q positive definite)
    joints: DamperSettings = field(default_factory=lambda: DamperSettings(0.9, 0.05, 1.0))  # rad, rad, rad/s
    obstacles: DamperSettings = field(default_factory=lambda: DamperSettings(0.4, 0.02, 1.0))  # m, m, m/s (paper)
    # SVM score minus its colliding threshold, score units and score / s (NEO-SS's self row, ``SelfCollisionDamper``)
    self_collision: DamperSettings = field(default_factory=lambda: DamperSettings(3.0, -0.6, 5.0))
    obstacle_rows: int = 64  # fixed maximum number of obstacle rows (NEO: 16 moving Panda collision objects x 3)
    # NEO-SS's exact self rows (``selfrows.ExactSelfDamper``): dampers on the convex-hull distances of the SRDF self
    # pairs (m, m, m/s), the closest ``self_rows`` of them (0: none), run where the SVM score is below ``self_gate``
    exact_self: DamperSettings = field(default_factory=lambda: DamperSettings(0.04, 0.005, 0.5))
    # self_gate = inf: every step. The SVM cannot gate them: of 6000 random Panda configurations, those with hulls
    # overlapping scored up to +4.9 (1 % above -0.28), and those with hulls within 4 cm up to +10.1
    self_rows: int = 4
    self_gate: float = np.inf
    # point-cloud rows (NEO-SS, and NEO from a cloud) hold the cloud radius r off the points, r re-estimated every
    # this many steps (``neoss.CloudRadius``); 0: the distance to the points themselves
    cloud_radius_every: int = 25
    solver: QPSolver = QPSolver.QPOASES


@dataclass(frozen=True)
class QPData:
    """One step's QP: minimise 1/2 x^T diag(H) x + g^T x s.t. lba <= A x <= uba, lbx <= x <= ubx."""

    H: np.ndarray  # (nx,) diagonal of Q; nx = n + 6, plus 1 with the row relaxation
    g: np.ndarray  # (nx,)
    A: np.ndarray  # (6 + rows, nx): the servo equality, then each limit's rows in order
    lba: np.ndarray
    uba: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray


@dataclass(frozen=True)
class StepResult:
    """What one control step decided."""

    qdot: np.ndarray  # (n,) rad/s; zero when the solver failed
    slack: np.ndarray  # (6,) delta, tool frame (m/s, rad/s)
    error: np.ndarray  # (6,) pose error, tool frame (m, rad)
    arrived: bool
    ok: bool  # False: the QP solve failed, the arm holds still, and the failure was counted
    status: str  # the solver's return status
    active_rows: int  # inequality rows with a finite bound
    relaxation: float = 0.0  # r: how far the worst row was violated (its unit / s); 0 when all rows held


class ReactiveController:
    """NEO-type QP controller for one robot and a fixed set of limits; ``step`` gives qdot for one period."""

    def __init__(self, robot: Robot, limits: Sequence[Limit], settings: ControllerSettings | None = None):
        self.robot = robot
        self.settings = settings or ControllerSettings()
        self.limits = list(limits)
        self.conf = ArmConfiguration(robot)
        s, n = self.settings, robot.n
        self.pose_task = PoseTask(robot.tool_frame_id, s.gain, s.threshold, s.gain_knee, s.max_gain)
        self.manipulability = ManipulabilityTask(robot.tool_frame_id, s.manipulability_weight)
        self.rows = sum(limit.max_rows for limit in self.limits)
        self.relaxed = s.relaxation_cost > 0
        self.nx = n + 6 + int(self.relaxed)  # decision size
        self._mask = np.zeros((6 + self.rows, self.nx), dtype=bool)
        self._mask[:, :n] = True
        self._mask[np.arange(6), n + np.arange(6)] = True
        # the relaxation column, on the rows of relaxable limits: not the joint limits (alone they can always be
        # met, and a relaxation shared with them let joints run past their limits between two obstacles)
        self._relaxable = np.concatenate(
            [np.full(limit.max_rows, getattr(limit, "relaxable", True)) for limit in self.limits] or [np.zeros(0)]
        ).astype(bool)
        self._mask[6:, n + 6 :] = self._relaxable[:, None]
        rows, cols = np.nonzero(self._mask)
        self._a_sparsity = ca.Sparsity.triplet(*self._mask.shape, rows.tolist(), cols.tolist())
        self._h_sparsity = ca.Sparsity.diag(self.nx)
        self._messages = io.StringIO()
        self.solver = self._build_solver()
        self.lbx = -np.concatenate([robot.velocity_limits, np.full(6, s.slack_bound), np.zeros(int(self.relaxed))])
        self.ubx = np.concatenate(
            [robot.velocity_limits, np.full(6, s.slack_bound), np.full(int(self.relaxed), np.inf)]
        )
        self.failures = 0  # solves that failed (the arm held still instead)
        self.steps = 0  # solves attempted

    def _build_solver(self) -> ca.Function:
        problem = {"h": self._h_sparsity, "a": self._a_sparsity}
        if self.settings.solver is QPSolver.QPOASES:
            # qpOASES' default homotopy start (ramping, bounds initially at their lower value) fails with
            # "division by zero" on about 1 in 12 of these QPs when started cold; these two settings do not
            options = {
                "printLevel": "none",
                "enableRamping": False,
                "initialStatusBounds": "inactive",
                "error_on_fail": False,
            }
        else:
            options = {
                "osqp": {"verbose": False, "eps_abs": 1e-6, "eps_rel": 1e-6},
                "error_on_fail": False,
                "warm_start_primal": True,
            }
        # qpOASES prints a licence banner on construction whatever printLevel says; CasADi routes it to sys.stdout
        with contextlib.redirect_stdout(io.StringIO()):
            return ca.conic("neo_qp", self.settings.solver.value, problem, options)

    def reset(self) -> None:
        """A fresh solver. qpOASES warm-starts from its last active set: runs repeat exactly only after a reset,
        and after a failed solve every later warm start fails too, so ``step`` resets after each failure. Limits
        that keep state between steps (a cloud radius) forget it."""
        self.solver = self._build_solver()
        for limit in self.limits:
            if hasattr(limit, "reset"):
                limit.reset()

    def set_target(self, T_world_target: np.ndarray) -> None:
        """Tool target pose (4, 4), world-from-tool."""
        self.pose_task.set_target(T_world_target)

    def build_qp(self, q: np.ndarray, world: Observation) -> tuple[QPData, np.ndarray]:
        """The QP at configuration q (n,) rad for this observation, and the pose error (6,); solving is separate."""
        self.conf.update(q)
        s, n = self.settings, self.robot.n
        error = self.pose_task.compute_error(self.conf)
        e = max(float(np.abs(error).sum()), s.min_error)
        H = np.concatenate(
            [np.full(n, s.joint_weight), np.full(6, 1.0 / e), np.full(int(self.relaxed), s.relaxation_weight)]
        )
        weight = s.manipulability_weight * (min(1.0, e / s.manipulability_fade) if s.manipulability_fade > 0 else 1.0)
        g = np.concatenate(
            [
                -weight * self.manipulability.compute_gradient(self.conf),
                np.zeros(6),
                np.full(int(self.relaxed), s.relaxation_cost),
            ]
        )
        A = np.zeros((6 + self.rows, self.nx))
        A[:6, :n] = self.pose_task.compute_jacobian(self.conf)
        A[:6, n : n + 6] = np.eye(6)
        A[6:, n + 6 :] = np.where(self._relaxable, -1.0, 0.0)[:, None]
        nu = self.pose_task.twist(error)
        upper = np.full(6 + self.rows, np.inf)
        upper[:6] = nu
        row = 6
        for limit in self.limits:
            G, h = limit.compute_qp_inequalities(self.conf, world)
            if len(h) > limit.max_rows:
                raise PlannerError(f"{type(limit).__name__} gave {len(h)} rows; its max_rows is {limit.max_rows}")
            finite = np.isfinite(h)
            A[row : row + len(h), :n] = np.where(finite[:, None], G, 0.0)
            upper[row : row + len(h)] = h
            row += limit.max_rows
        lower = np.full(6 + self.rows, -np.inf)
        lower[:6] = nu
        return QPData(H, g, A, lower, upper, self.lbx, self.ubx), error

    def solve(self, qp: QPData) -> tuple[np.ndarray, bool, str]:
        """x (nx,), success, solver status. A failed solve is reported, never hidden."""
        with contextlib.redirect_stdout(self._messages):  # qpOASES reports failures on stdout; the status says it
            sol = self.solver(
                h=ca.DM(self._h_sparsity, qp.H),
                g=qp.g,
                a=ca.DM(self._a_sparsity, qp.A.T[self._mask.T]),
                lba=qp.lba,
                uba=qp.uba,
                lbx=qp.lbx,
                ubx=qp.ubx,
            )
        self._messages.seek(0)
        self._messages.truncate()
        stats = self.solver.stats()
        x = np.asarray(sol["x"]).ravel()
        ok = bool(stats["success"]) and bool(np.all(np.isfinite(x)))
        return x, ok, str(stats["return_status"])

    def step(self, q: np.ndarray, world: Observation) -> StepResult:
        """Joint velocities for the next period at q (n,) rad; a failed solve holds still (qdot = 0) and is counted."""
        q = self.robot.check_q(q)
        qp, error = self.build_qp(q, world)
        x, ok, status = self.solve(qp)
        n = self.robot.n
        self.steps += 1
        if not ok:
            self.failures += 1
            self.reset()
            x = np.zeros(self.nx)
        active = int(np.isfinite(qp.uba[6:]).sum())
        relaxation = float(x[n + 6]) if self.relaxed else 0.0
        arrived = self.pose_task.arrived(error)
        return StepResult(x[:n], x[n : n + 6], error, arrived, ok, status, active, relaxation)


def build_servo(robot: Robot, settings: ControllerSettings | None = None) -> ReactiveController:
    """NEO without obstacle rows (joint-limit dampers only): the naive straight-to-target motion."""
    settings = settings or ControllerSettings()
    return ReactiveController(
        robot, [JointLimitDamper(robot.limit_lower, robot.limit_upper, settings.joints)], settings
    )
