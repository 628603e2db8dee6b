"""Trajectory optimisation (the paper's eq. 10) as a native CasADi NLP solved by IPOPT.

Decision: interior waypoints q_1..q_{T-2} (q_0 = start, q_{T-1} = goal fixed). Cost: sum over
steps and bodies of the squared displacement of the body frames' origins. Constraints, for every
constraint location (each interior waypoint, each segment midpoint, and where a repair asks):
  softmin_p d_k(q, p) >= eps(tau)  one row per (location, body) over its active points;
  S(q) >= s_min                    the self-collision verdict says free, at locations near the boundary;
  |q_{t+1} - q_t| <= step_max, |ee_{t+1} - ee_t| <= ee_step_max, joint limits.
Together they are D(q, p) = min_k d_k + P(S(q)) >= eps: where S >= s_min (the verdict threshold, far
above mu + sigma) P(S) is below 1e-4 m, so leaving P out of the clearance rows keeps the SVM's
thousands of support vectors out of every row; S rows enter only where S comes within
``self_band`` of s_min, refreshed like the point rows.
eps(tau) shrinks linearly towards the endpoints, never below the model's distance at start and goal,
and never above the initial trajectory's own distance at tau (less ``slack``, at least ``floor``).
Points enter a location's rows when within ``margin`` of a body there (learned distance). The NLPs
are solved in a trust region (``solve``): after each one all points are checked at all locations, a
solution that falls short at points outside the active set is rejected and the set grows (DESIGN §1).
IPOPT gets the Gauss-Newton Hessian of the cost and step rows (``_smooth_terms``) and the rows'
Jacobian from ``planner.planning.rows`` (NumPy, equal to the twin's expressions: ``rows="casadi"``).
The exact geometry judges the result afterwards.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, get_args

import casadi as ca
import numpy as np
from scipy.spatial import cKDTree

from .. import validate
from ..cache import Cache
from ..errors import InputError
from ..learned.symbolic import symbolic_model
from .constraints import task_function
from .rows import NumericRows, TrajectoryRows, body_networks

TASK_TOLERANCE = 1e-4  # a round is accepted only with the task rows met to this (their units: cos, m, ...)
Hessian = Literal["gauss-newton", "limited-memory"]
RowsBackend = Literal["numpy", "casadi"]
Barrier = Literal["monotone", "adaptive"]


@dataclass(frozen=True)
class TrajOptSettings:
    """The trajectory optimiser's settings (IPOPT on the learned rows). Why each default: docs/tuning.md."""

    waypoints: int = 24  # T, including start and goal
    clearance: float = 0.02  # m, eps required at the interior of the path
    ramp: float = 0.01  # m per waypoint: how fast eps may grow away from the endpoints
    slack: float = 0.001  # m, eps near an endpoint sits this far below the model's distance there
    margin: float = 0.03  # m beyond eps: pairs closer than this enter the constraints
    max_points_per_body: int = 16  # per location and body: the closest active points (refresh adds more)
    midpoints: bool = True  # also constrain each segment's midpoint
    step_max: float = 0.35  # rad, joint-space step norm
    ee_step_max: float = 0.15  # m, tool step
    max_iter: int = 8  # IPOPT iterations per round; a round that stops here still moves the trajectory if accepted
    barrier: Barrier = "monotone"  # IPOPT's mu_strategy: "monotone" (Fiacco-McCormick from ``mu_init``) or "adaptive"
    mu_init: float = 1e-3  # the first barrier parameter: small, as each round starts near a feasible trajectory
    tol: float = 1e-3  # IPOPT's convergence tolerance
    hessian: Hessian = "gauss-newton"  # "gauss-newton" (cost and steps; see _smooth_terms) or "limited-memory"
    refresh: int = 6  # rounds: NLPs solved in the trust region, each with a refreshed active set
    max_wall_time: float = 10.0  # s per IPOPT run
    self_margin: float = 0.0  # added to the SVM's threshold for the self-collision rows
    self_band: float = 1.0  # score units: an S row enters where S < s_min + self_band
    floor: float | None = 0.005  # m: eps <= max(this, the initial distance - slack) at a location; None: full eps
    shortfall: float = 1e-3  # m: a round is accepted when no point falls further than this below eps
    accept_shortfall: float = 0.005  # m: a rejected round this close is still offered to the exact check
    min_gain: float = 0.03  # stop when an accepted round lowers the cost by less than this fraction
    max_time: float = 4.0  # s: no new round starts after this
    trust_region: float = 0.15  # rad per joint and waypoint, the first round's region (see ``solve``)
    extra_locations: tuple[float, ...] = ()  # taus (waypoints) where an exact check failed: pushed away, eps raised
    temperature: float | None = 0.001  # m: soft-minimum rows per (location, body); None: a row per point
    rows: RowsBackend = "numpy"  # "numpy" (``TrajectoryRows``) or "casadi" (the twin's expressions): same values

    def __post_init__(self):
        validate.choice(self.hessian, get_args(Hessian), "TrajOptSettings.hessian")
        validate.choice(self.rows, get_args(RowsBackend), "TrajOptSettings.rows")
        validate.choice(self.barrier, get_args(Barrier), "TrajOptSettings.barrier")
        if not (isinstance(self.waypoints, int) and self.waypoints >= 3):
            raise InputError(
                f"TrajOptSettings.waypoints must be an integer >= 3 (start, goal, one between); got {self.waypoints!r}"
            )
        for name in ("step_max", "ee_step_max", "tol", "max_wall_time", "max_time", "trust_region", "mu_init"):
            validate.positive(getattr(self, name), f"TrajOptSettings.{name}")


@dataclass
class TrajOptProblem:
    """An inspectable, not yet solved NLP."""

    solver: ca.Function
    x0: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    locations: np.ndarray  # (L,) tau of each constraint location, in waypoint units
    active: dict[tuple[int, int], np.ndarray]  # (location, body) -> point indices
    n_rows: dict[str, int] = field(default_factory=dict)
    build_time: float = 0.0
    rows: object = None  # the constraint-row Callback; CasADi needs it alive as long as the solver


@dataclass
class TrajOptResult:
    q: np.ndarray  # (T, n)
    converged: bool
    status: str
    iterations: int
    rounds: int
    active_pairs: int
    time: float
    violation: float  # m, worst learned-clearance shortfall over all points and locations
    history: list = field(default_factory=list)  # accepted trajectories, oldest first: fallbacks for the exact check
    verdict_violated: bool = False  # some location's self-collision verdict was violated outside the rows


def _location_configs(Q: np.ndarray, midpoints: bool, extra=()) -> tuple[np.ndarray, np.ndarray]:
    """(L,) taus and (L, n) configurations: interior waypoints, every segment midpoint, and ``extra`` taus."""
    T = len(Q)
    taus = [float(t) for t in range(1, T - 1)]
    if midpoints:
        taus += [t + 0.5 for t in range(T - 1)]
    taus += [float(t) for t in extra if 0.0 < t < T - 1]
    taus = np.unique(np.round(taus, 6))
    return taus, _configs_at(Q, taus)


def _configs_at(Q: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """(L, n) configurations of trajectory Q (T, n) at taus (L,) in waypoint units, linear between waypoints."""
    lo = np.floor(taus).astype(int)
    w = (taus - lo)[:, None]
    return (1 - w) * Q[lo] + w * Q[np.minimum(lo + 1, len(Q) - 1)]


_LOG = logging.getLogger(__name__)  # rounds at DEBUG: `planner --log-level debug ...` or logging.basicConfig


def _segment_terms_of(robot) -> tuple[ca.Function, ca.Function, ca.Function, ca.Function]:
    """SX Functions built once per robot: of one step (q_a, q_b), its eq. 10 cost |o(q_b) - o(q_a)|^2 (body origins
    o) and its step rows (|q_b - q_a|^2, |ee(q_b) - ee(q_a)|^2) with their Jacobian in (q_a, q_b); of one waypoint
    q, the Gram matrices G = J^T J of the origins' and the tool's Jacobians, and J itself; of one step, the (2n, 2n)
    Gauss-Newton Hessian of lam_f cost + lam_step |q_b - q_a|^2 (exact) + lam_ee |ee step|^2 from its waypoints'
    Jacobians and Gram matrices. The Jacobians per waypoint, not per step: each waypoint's once, where the step
    function took them twice (and Ja^T Ja twice), 0.66 ms per Hessian at T = 24 (measured)."""
    n = robot.n
    qa, qb = ca.SX.sym("qa", n), ca.SX.sym("qb", n)
    q = ca.vertcat(qa, qb)
    origins = [ca.vertcat(*[Tk[:3, 3] for Tk in robot.fk_casadi(c)]) for c in (qa, qb)]
    ee = [robot.tool_fk_casadi(c)[:3, 3] for c in (qa, qb)]
    rows = ca.vertcat(ca.sumsqr(qb - qa), ca.sumsqr(ee[1] - ee[0]))
    Jo, Je = ca.jacobian(origins[0], qa), ca.jacobian(ee[0], qa)  # at one waypoint, q_a
    Go, Ge = ca.densify(Jo.T @ Jo), ca.densify(Je.T @ Je)
    waypoint = ca.Function("waypoint_jacobians", [qa], [Jo, Je, Go, Ge])  # Jo keeps its zeros: a serial chain's
    Ja, Jb = ca.SX.sym("Ja", Jo.sparsity()), ca.SX.sym("Jb", Jo.sparsity())  # origin k moves with joints <= k only
    Ea, Eb = ca.SX.sym("Ea", Je.sparsity()), ca.SX.sym("Eb", Je.sparsity())
    Ga, Gb, Fa, Fb = (ca.SX.sym(name, n, n) for name in ("Ga", "Gb", "Fa", "Fb"))
    lf, ls, le = ca.SX.sym("lam_f"), ca.SX.sym("lam_step"), ca.SX.sym("lam_ee")
    eye = ca.DM.eye(n)
    cross = -2 * lf * (Ja.T @ Jb) - 2 * ls * eye - 2 * le * (Ea.T @ Eb)
    H = ca.blockcat(
        [
            [2 * lf * Ga + 2 * ls * eye + 2 * le * Fa, cross],
            [cross.T, 2 * lf * Gb + 2 * ls * eye + 2 * le * Fb],
        ]
    )
    return (
        ca.Function("segment_cost", [qa, qb], [ca.sumsqr(origins[1] - origins[0])]),
        ca.Function("segment_steps", [qa, qb], [rows, ca.jacobian(rows, q)]),
        waypoint,
        ca.Function("segment_hessian", [Ja, Jb, Ea, Eb, Ga, Gb, Fa, Fb, lf, ls, le], [ca.densify(H)]),
    )


_SEGMENT: Cache[object, tuple[ca.Function, ca.Function, ca.Function, ca.Function]] = Cache(
    _segment_terms_of, "trajopt step terms by robot", maxsize=8
)  # bounded: each held object makes a new robot
_SMOOTH: Cache[tuple, tuple[ca.Function, ca.Function, ca.Function]] = Cache(
    lambda key: _smooth_terms_of(*key), "trajopt smooth terms by (robot, T)", maxsize=32
)  # bounded: 0.6 MB each, T from 24 to 80 per robot


def _smooth_terms(robot, T: int) -> tuple[ca.Function, ca.Function, ca.Function]:
    """``_smooth_terms_of`` built once per (robot, T)."""
    return _SMOOTH((robot, T))


def _assembly(T: int, n: int, rows: int, upper: bool) -> tuple[ca.DM, int]:
    """Constant 0/1 matrix taking the T - 1 steps' blocks, each (rows, 2n) over (q_t, q_{t+1}) and laid side by
    side column-major, into one (R, N) matrix over the interior waypoints X (N = n (T - 2)) flattened
    column-major; R = rows (T - 1) for Jacobians (step t's rows at t rows), R = N for Hessians (rows = 2n,
    blocks summed where steps share a waypoint, upper triangle only). Fixed endpoints' columns are dropped."""
    N = n * (T - 2)
    R = N if upper else rows * (T - 1)
    out_rows, in_cols = [], []
    for t in range(T - 1):
        for c in range(2 * n):
            w = t + c // n  # the waypoint of the block's column c
            if not 0 < w < T - 1:
                continue
            col = (w - 1) * n + c % n
            for r in range(rows):
                if upper:
                    wr = t + r // n
                    if not 0 < wr < T - 1:
                        continue
                    row = (wr - 1) * n + r % n
                    if row > col:
                        continue
                else:
                    row = t * rows + r
                out_rows.append(col * R + row)
                in_cols.append((t * 2 * n + c) * rows + r)
    S = ca.DM(ca.Sparsity.triplet(R * N, rows * 2 * n * (T - 1), out_rows, in_cols), 1.0)
    return S, R


def _smooth_terms_of(robot, T: int) -> tuple[ca.Function, ca.Function, ca.Function]:
    """Functions of the whole trajectory for one T: the eq. 10 cost (X (n(T-2),), start, goal) -> f; the
    step rows with their Jacobian (X, start, goal) -> (rows (2(T-1),), d rows / dX); and the Hessian of the
    Lagrangian's smooth part (X, start, goal, lam_f, lam_steps) -> triu H.

    Each is the per-robot step function (``_segment_terms_of``) mapped over the T - 1 steps, its blocks
    placed by a constant sparse matrix (``_assembly``): building one for a new T takes milliseconds, where
    expanding the whole trajectory as SX took 0.12 s (a cold ``planner plan`` pays it once, a benchmark once per
    T), and evaluating is as fast. The step rows' Jacobian is formed symbolically, so IPOPT's Jacobian needs one
    evaluation instead of one AD sweep per colour. The Hessian is Gauss-Newton for the cost and the tool steps
    (positive semi-definite, exact where residuals vanish) and leaves out the collision rows' curvature: IPOPT
    then takes SQP-like steps on the linearised distances, where L-BFGS needed its full iteration budget
    (measured: 60 of 60).
    """
    n, steps = robot.n, T - 1
    seg_cost, seg_steps, waypoint, seg_hess = _SEGMENT(robot)
    X, a, b = ca.MX.sym("X", n * (T - 2)), ca.MX.sym("start", n), ca.MX.sym("goal", n)
    cols = ca.horzcat(a, ca.reshape(X, n, T - 2), b)
    A, B = cols[:, :-1], cols[:, 1:]
    cost = ca.sum2(seg_cost.map(steps)(A, B))
    rows, jac = seg_steps.map(steps)(A, B)  # (2, T - 1) and (2, 2n (T - 1))
    S_jac, R_jac = _assembly(T, n, 2, upper=False)
    J = ca.reshape(ca.mtimes(S_jac, ca.vec(jac)), R_jac, n * (T - 2))
    lam_f, lam = ca.MX.sym("lam_f"), ca.MX.sym("lam_steps", 2 * steps)
    lam_rows = ca.reshape(lam, 2, steps)
    Jo, Je, Go, Ge = waypoint.map(T)(cols)  # per waypoint, side by side: (3K, n T), (3, n T), (n, n T) twice
    a_cols, b_cols = slice(0, n * steps), slice(n, n * T)  # each step's first and second waypoint
    blocks = seg_hess.map(steps)(
        Jo[:, a_cols],
        Jo[:, b_cols],
        Je[:, a_cols],
        Je[:, b_cols],
        Go[:, a_cols],
        Go[:, b_cols],
        Ge[:, a_cols],
        Ge[:, b_cols],
        lam_f,
        lam_rows[0, :],
        lam_rows[1, :],
    )  # (2n, 2n (T - 1))
    S_hess, N = _assembly(T, n, 2 * n, upper=True)
    H = ca.reshape(ca.mtimes(S_hess, ca.vec(blocks)), N, N)
    return (
        ca.Function("trajopt_cost", [X, a, b], [cost]),
        ca.Function("trajopt_steps", [X, a, b], [ca.vec(rows), J]),
        ca.Function("trajopt_hessian", [X, a, b, lam_f, lam], [H]),
    )


def _runs(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and stop indices of the runs of equal consecutive values in ``keys``."""
    if len(keys) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    first = np.flatnonzero(np.r_[True, np.diff(keys) != 0])
    return first, np.r_[first[1:], len(keys)]


def _twin_softmin(d: ca.MX, J: ca.MX, sizes: list[int], t: float) -> tuple[ca.MX, ca.MX]:
    """Soft minimum rows (as ``TrajectoryRows``) of consecutive groups of ``sizes`` rows of (d, J)."""
    rows, jac, start = [], [], 0
    for m in sizes:
        dg, Jg = d[start : start + m], J[start : start + m, :]
        low = ca.mmin(dg)
        e = ca.exp(-(dg - low) / t)
        total = ca.sum1(e)
        rows.append(low - t * ca.log(total))
        jac.append(ca.mtimes((e / total).T, Jg))
        start += m
    return ca.vertcat(*rows), ca.vertcat(*jac)


class TrajectoryOptimiser:
    """Builds and solves the NLP for one model, start, goal and point cloud."""

    def __init__(
        self,
        model,
        start: np.ndarray,
        goal: np.ndarray,
        cloud: np.ndarray,
        settings: TrajOptSettings,
        *,
        held=None,
        constraints: tuple = (),
    ):
        """``held``: the held objects (``planner.planning.held.HeldBodies``), kept clear by rows of their own;
        ``constraints``: task constraints (``planner.constraints``), rows at every location."""
        self.model, self.robot, self.settings = model, model.robot, settings
        self.held = held
        self.kin = model.robot if held is None else held.kin  # the robot whose FK places every row's body
        if held is not None and settings.rows != "numpy":
            raise InputError("held objects need TrajOptSettings.rows='numpy' (the twin has no rows for them)")
        self.constraints = tuple(constraints)
        self._task = task_function(self.robot, self.constraints) if self.constraints else None
        self.sym = symbolic_model(model)
        self.start, self.goal = np.asarray(start, float), np.asarray(goal, float)
        self.bounds = self.robot.planning_bounds(self.start, self.goal)  # (lower, upper) (n,) of every waypoint
        self.cloud = np.asarray(cloud, float).reshape(-1, 3)
        self._tree = cKDTree(self.cloud) if len(self.cloud) else None
        sc = model.selfcollision
        self.d_start = self._min_distance(self.start)
        self.d_goal = self._min_distance(self.goal)
        if sc is not None:
            s0, s1 = float(sc.score(self.start)[0]), float(sc.score(self.goal)[0])
            self.s_min = min(sc.threshold + settings.self_margin, s0, s1)
        else:
            self.s_min = None
        self.cap: np.ndarray | None = None  # (L,) per-location ceiling on eps, set from the initial trajectory
        self.last_min = np.zeros(0)
        self.verdict_only = False  # the last ``select`` fell short only on S verdicts outside the rows

    # --- learned distances -----------------------------------------------------------------------
    def _per_body(self, q: np.ndarray) -> np.ndarray:
        """(K, N) per-body learned distances d_k of every cloud point at q.

        Only pairs that can matter go through the networks: a pair whose bounding-sphere bound exceeds
        eps + margin keeps that bound, which is already above every row's threshold.
        """
        if len(self.cloud) == 0:
            return np.zeros((self.robot.K, 0))
        return self.model.body_distances(q, self.cloud, self._cutoff)

    @property
    def _cutoff(self) -> float:
        """m: pairs farther than this from a body's sphere cannot enter a row or fall short of eps: eps never
        exceeds the clearance, rows take pairs within eps + margin (2 x clearance here evaluated 1.85x the
        pairs for the same active sets and rounds, MBM 0001-0004)."""
        return self.settings.clearance + self.settings.margin + 0.01

    def _min_distance(self, q: np.ndarray) -> float:
        d = float(self._per_body(q).min()) if len(self.cloud) else np.inf
        if self.held is not None:
            d = min(d, self.held.min_distance(q, self.cloud, self._tree))
        return d

    def _locations(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(L,) taus and (L, n) configurations of every constrained location of trajectory Q (T, n)."""
        s = self.settings
        return _location_configs(Q, s.midpoints, s.extra_locations)

    def eps(self, taus: np.ndarray) -> np.ndarray:
        """(L,) required clearance at each location: eps, shrunk towards the endpoints."""
        s, T = self.settings, self.settings.waypoints
        near_start = self.d_start - s.slack + s.ramp * taus
        near_goal = self.d_goal - s.slack + s.ramp * (T - 1 - taus)
        eps = np.minimum.reduce([np.full_like(taus, s.clearance), near_start, near_goal])
        return eps if self.cap is None else np.minimum(eps, self.cap)

    def select(self, Q: np.ndarray, active: dict | None = None) -> tuple[dict, float, bool]:
        """Grow the active set at trajectory Q (T, n): (the set, the worst clearance shortfall (m) of all points,
        whether some location's self-collision verdict is violated outside the set's S rows)."""
        s = self.settings
        taus, configs = self._locations(Q)
        eps = self.eps(taus)
        active = {} if active is None else {key: val.copy() for key, val in active.items()}
        worst, verdict = 0.0, False
        if self.s_min is not None:  # S rows: key (location, -1)
            scores = self.model.selfcollision.screen(configs)  # single precision: the band is 1.0 wide
            for i in np.flatnonzero(scores < self.s_min + s.self_band):
                if (i, -1) not in active and scores[i] < self.s_min:
                    verdict = True  # a violated verdict outside the rows forces another round
                active[(i, -1)] = np.zeros(1, dtype=int)
        self.last_min = np.full(len(configs), np.inf)  # learned clearance at each location (inf: none near)
        if len(self.cloud) or self.held is not None:
            worst = self._select_points(configs, eps, active)
        self.verdict_only = verdict and worst <= s.shortfall
        return active, worst, verdict

    def _select_points(self, configs: np.ndarray, eps: np.ndarray, active: dict) -> float:
        """Grow ``active`` with the closest points of each (location, body); the worst shortfall of all points."""
        s = self.settings
        poses = self.kin.batch_kinematics(configs)[0]
        K = self.robot.K
        if len(self.cloud):
            loc, body, point, d = body_networks(self.model).near_pairs(
                poses[:, :K], self.cloud, self._cutoff, self._tree
            )
        else:
            loc, body, point, d = np.zeros(0, int), np.zeros(0, int), np.zeros(0, int), np.zeros(0)
        if self.held is not None:
            extra = [
                self.held.near_cloud(poses, self.cloud, self._cutoff, self._tree),
                self.held.near_self(poses, self._cutoff),
            ]
            loc, body, point, d = (
                np.concatenate([a, *[e[i] for e in extra]]) for i, a in enumerate((loc, body, point, d))
            )
        np.minimum.at(self.last_min, loc, d)
        worst = float(np.max(eps[loc] - d, initial=0.0))
        near = np.flatnonzero(d < eps[loc] + s.margin)
        near = near[np.lexsort((d[near], body[near], loc[near]))]  # by location, body, then distance
        keys = int(body.max(initial=0)) + 1
        group = loc[near] * keys + body[near]
        first = np.flatnonzero(np.r_[True, np.diff(group) != 0])
        rank = np.arange(len(near)) - np.repeat(first, np.diff(np.r_[first, len(near)]))
        near = near[rank < s.max_points_per_body]  # the closest points of each (location, body)
        group = loc[near] * keys + body[near]
        for start, stop in zip(*_runs(group)):
            key = (int(loc[near[start]]), int(body[near[start]]))
            picked = point[near[start:stop]]
            active[key] = picked if key not in active else np.union1d(active[key], picked)
        return worst

    # --- the NLP ---------------------------------------------------------------------------------
    def build(self, Q0: np.ndarray, active: dict) -> TrajOptProblem:
        """The NLP around initial trajectory Q0 (T, n) with the given active set."""
        t0 = time.perf_counter()
        s, robot = self.settings, self.robot
        T, n = Q0.shape
        x = ca.MX.sym("q", n * (T - 2))
        cols = [ca.DM(self.start)] + [x[t * n : (t + 1) * n] for t in range(T - 2)] + [ca.DM(self.goal)]
        cost_fn, steps_fn, hess_fn = _smooth_terms(robot, T)
        cost = cost_fn(x, self.start, self.goal)
        steps, steps_jac = steps_fn(x, self.start, self.goal)
        lbg, ubg = [np.full(2 * (T - 1), -np.inf)], [np.tile([s.step_max**2, s.ee_step_max**2], T - 1)]
        rows = {"collision": 0, "self": 0, "step": T - 1, "ee_step": T - 1}
        taus = self._locations(Q0)[0]
        eps = self.eps(taus)
        if s.rows == "numpy":
            rows_fn, lb_rows = self._numpy_rows(T, taus, eps, active, steps_fn, rows)
        else:
            rows_fn, lb_rows = self._twin_rows(x, cols, T, taus, eps, active, steps, steps_jac, rows)
        lbg.append(lb_rows)
        ubg.append(np.full(len(lb_rows), np.inf))
        g = rows_fn(x)
        if self.constraints:  # task constraints: rows at every location, their Jacobian by CasADi's AD
            g_task, lb_task, ub_task = self._task_rows(cols, T, self._task_taus(taus, T))
            g = ca.vertcat(g, g_task)
            lbg.append(lb_task)
            ubg.append(ub_task)
            rows["task"] = len(lb_task)
        nlp = {"x": x, "f": cost, "g": g}
        n_g = len(np.concatenate(lbg))
        opts = {
            "ipopt.print_level": 5 if _LOG.isEnabledFor(logging.DEBUG - 5) else 0,  # IPOPT's own log below DEBUG
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": s.max_iter,
            "ipopt.tol": s.tol,
            "ipopt.acceptable_tol": 10 * s.tol,
            # without the rows' curvature in the Hessian IPOPT can circle a flat optimum on curved
            # constraints for its whole budget (measured); stop once feasible and the cost has settled
            "ipopt.acceptable_iter": 2,
            "ipopt.acceptable_constr_viol_tol": 1e-4,
            "ipopt.acceptable_obj_change_tol": 1e-3,
            "ipopt.constr_viol_tol": 1e-5,
            "ipopt.hessian_approximation": s.hessian,
            "ipopt.mu_strategy": s.barrier,
            "ipopt.mu_init": s.mu_init,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.max_wall_time": s.max_wall_time,
        }
        if s.hessian == "gauss-newton":
            lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", n_g)
            H = hess_fn(x, self.start, self.goal, lam_f, lam_g[: 2 * (T - 1)])
            opts["hess_lag"] = ca.Function(
                "trajopt_hess_lag",
                [x, ca.MX.sym("p", 0), lam_f, lam_g],
                [H],
                ["x", "p", "lam_f", "lam_g"],
                ["triu_hess_gamma_x_x"],
            )
            opts["ipopt.hessian_approximation"] = "exact"
        solver = ca.nlpsol("trajopt", "ipopt", nlp, opts)
        lbx, ubx = np.tile(self.bounds[0], T - 2), np.tile(self.bounds[1], T - 2)
        x0 = np.clip(Q0[1:-1].reshape(-1), lbx, ubx)
        return TrajOptProblem(
            solver,
            x0,
            lbx,
            ubx,
            np.concatenate(lbg),
            np.concatenate(ubg),
            taus,
            active,
            rows,
            time.perf_counter() - t0,
            rows_fn,
        )

    def _task_rows(self, cols, T: int, taus: np.ndarray):
        """(g, lower, upper) of the task constraints at every location tau (configurations interpolated)."""
        from scipy.sparse import csc_matrix

        fn, lower, upper = self._task
        lo = np.floor(taus).astype(int)
        w = taus - lo
        hi = np.minimum(lo + 1, T - 1)
        # one sparse product interpolates every location (a Python loop of MX sums cost 12 ms a build, measured)
        at = np.arange(len(taus))
        weights = csc_matrix((np.r_[1 - w, w], (np.r_[lo, hi], np.r_[at, at])), shape=(T, len(taus)))
        weights.eliminate_zeros()
        configs = ca.mtimes(ca.horzcat(*cols), ca.DM(weights))
        g = ca.vec(fn.map(len(taus))(configs))
        return g, np.tile(lower, len(taus)), np.tile(upper, len(taus))

    @staticmethod
    def _task_taus(taus: np.ndarray, T: int) -> np.ndarray:
        """Where the task rows go: every location, and every quarter of every segment (a row costs little, and a
        long carry's segments turned the tool past its tolerance between waypoint and midpoint rows)."""
        quarters = np.arange(1, 4 * (T - 1)) / 4.0
        return np.unique(np.round(np.concatenate([taus, quarters]), 6))

    def task_violation(self, Q: np.ndarray) -> float:
        """The largest task-row violation (the rows' own units) at the task locations of trajectory Q; 0 with none."""
        if not self.constraints:
            return 0.0
        fn, lower, upper = self._task
        configs = _configs_at(Q, self._task_taus(self._locations(Q)[0], len(Q)))
        g = np.asarray(fn.map(len(configs))(configs.T))  # (m, L)
        return float(np.max(np.maximum(lower[:, None] - g, g - upper[:, None]), initial=0.0))

    def _twin_rows(self, x, cols, T, taus, eps, active, steps, steps_jac, rows):
        """The rows as CasADi expressions of the twin (``SymbolicModel.body_rows``), one callback."""
        robot, sym, n = self.robot, self.sym, self.robot.n
        lbg, d_blocks, j_blocks = [], [steps], [steps_jac]
        for i, tau in enumerate(taus):
            lo = int(np.floor(tau))
            w = tau - lo
            hi = min(lo + 1, T - 1)
            q = cols[lo] if w == 0 else (1 - w) * cols[lo] + w * cols[hi]
            bodies = [
                (k, self.cloud[active[(i, k)]]) for k in range(robot.K) if (i, k) in active and active[(i, k)].size
            ]
            d, J = sym.body_rows(q, bodies) if bodies else (ca.MX(0, 1), ca.MX(0, n))
            count = sum(len(p) for _, p in bodies)
            if self.settings.temperature is not None and bodies:  # one soft-minimum row per body
                d, J = _twin_softmin(d, J, [len(p) for _, p in bodies], self.settings.temperature)
                count = len(bodies)
            lbg.append(np.full(count, eps[i]))
            rows["collision"] += count
            if (i, -1) in active:
                score, grad = sym.score_and_gradient(q)
                d, J = ca.vertcat(d, score), ca.vertcat(J, grad)
                lbg.append([self.s_min])
                rows["self"] += 1
            if d.numel() == 0:
                continue
            d_blocks.append(d)
            weights = {lo: 1.0 - w, hi: w} if w else {lo: 1.0}
            j_blocks.append(
                ca.horzcat(*[weights[t] * J if weights.get(t) else ca.MX(J.shape[0], n) for t in range(1, T - 1)])
            )
        g_fn = ca.Function("trajopt_rows_g", [x], [ca.vertcat(*d_blocks)])
        J_fn = ca.Function("trajopt_rows_J", [x], [ca.vertcat(*j_blocks)])
        fn = NumericRows(
            "trajopt_rows", x.numel(), J_fn.sparsity_out(0), lambda X: (np.array(g_fn(X)).ravel(), J_fn(X))
        )
        return fn, np.concatenate(lbg) if lbg else np.zeros(0)

    def _numpy_rows(self, T, taus, eps, active, steps_fn, rows):
        """The step rows (SX) and the collision and S rows (``TrajectoryRows``, NumPy) as one callback."""
        entries = [(i, k, idx) for (i, k), idx in active.items() if idx.size]
        body_rows = TrajectoryRows(
            self.model, self.start, self.goal, T, taus, entries, self.cloud, self.settings.temperature, self.held
        )
        rows["collision"], rows["self"] = body_rows.n_collision, body_rows.n_self
        lb = np.where(body_rows.body < 0, self.s_min if self.s_min is not None else 0.0, eps[body_rows.loc])
        sparsity = ca.vertcat(steps_fn.sparsity_out(1), body_rows.sparsity)
        start, goal = self.start, self.goal

        def evaluate(X: np.ndarray):
            steps, steps_jac = steps_fn(X, start, goal)
            g, values = body_rows.evaluate(X)
            J = ca.vertcat(steps_jac, ca.DM(body_rows.sparsity, values))
            return np.concatenate([np.asarray(steps).ravel(), g]), J

        fn = NumericRows("trajopt_rows", self.robot.n * (T - 2), sparsity, evaluate)
        return fn, lb

    def solve(self, Q0: np.ndarray, accept: Callable[[np.ndarray], bool] | None = None) -> TrajOptResult:
        """Solve from the initial trajectory Q0 (T, n): sequential NLPs in a joint-space trust region.

        Each round solves around the current trajectory with every waypoint kept within ``trust_region``
        (rad, per joint) of it, then checks the solution against all points at all locations. A
        solution that violates the clearance at points outside the active set (it reached an obstacle
        none of whose points were active, or passed through one) is rejected: those points, and the
        points near the way there, join the set and the region halves. An accepted solution becomes
        the current trajectory and the region doubles; the rounds end when a solution is accepted
        with the region not binding. Restarting from an infeasible solution instead cost IPOPT its
        whole iteration budget (measured). ``accept(Q)`` (the exact check) ends the rounds early when
        a rejected solution already passes it.
        """
        t0 = time.perf_counter()
        s, n = self.settings, self.robot.n
        current, iterations, status, converged, accepted = Q0.copy(), 0, "not_run", False, False
        Q, rounds, delta = Q0.copy(), 0, s.trust_region
        active, worst, verdict = self.select(Q0)
        if s.floor is not None:  # where Q0 runs closer than eps, ask only that it keep its distance (or floor)
            self.cap = np.maximum(self.last_min - s.slack, s.floor)
            taus = self._locations(Q0)[0]
            extra = np.isin(taus, np.round(s.extra_locations, 6))  # where the exact check failed: push away
            self.cap[extra] = np.maximum(self.last_min[extra] + s.floor, s.floor)
            eps = self.eps(taus)
            worst = float(np.max(eps - self.last_min, initial=0.0))
        current_worst, current_verdict = worst, verdict
        tol = s.shortfall  # m
        feasible = (
            worst <= tol and not verdict and self.task_violation(Q0) <= TASK_TOLERANCE
        )  # the current trajectory keeps the clearance and the verdicts
        history, best_cost = [Q0] if feasible else [], np.inf  # accepted, learned-feasible trajectories
        for _ in range(s.refresh):
            rounds += 1
            problem = self.build(current, active)
            lbx = np.maximum(problem.lbx, problem.x0 - delta)
            ubx = np.minimum(problem.ubx, problem.x0 + delta)
            sol = problem.solver(x0=problem.x0, lbx=lbx, ubx=ubx, lbg=problem.lbg, ubg=problem.ubg)
            stats = problem.solver.stats()
            iterations += int(stats.get("iter_count", 0))
            status = stats.get("return_status", "unknown")
            converged = bool(stats.get("success", False))
            X = np.clip(np.array(sol["x"]).reshape(-1, n), *self.bounds)  # IPOPT relaxes bounds
            Q = np.vstack([self.start, X, self.goal])
            grown, worst, verdict = self.select(Q, active)
            binding = float(np.max(np.abs(X.ravel() - problem.x0), initial=0.0)) > 0.9 * delta
            if _LOG.isEnabledFor(logging.DEBUG):
                g = np.array(sol["g"]).ravel()
                _LOG.debug(
                    "round %d it %s %s worst %.4f viol %.1e rows %s delta %.3f binding %s f %.3f t %.2f",
                    rounds,
                    stats.get("iter_count"),
                    status[:14],
                    worst,
                    np.maximum(problem.lbg - g, 0).max(),
                    problem.n_rows,
                    delta,
                    binding,
                    float(sol["f"]),
                    time.perf_counter() - t0,
                )
            ok = worst <= tol and not verdict and self.task_violation(Q) <= TASK_TOLERANCE
            fewer = not verdict and (current_verdict or worst < current_worst - tol)
            if ok or (not feasible and fewer):
                # no point outside the active set violates the clearance and no verdict is violated (or, from an
                # infeasible seed, less is violated): accept
                current, active, current_worst, current_verdict, feasible = Q, grown, worst, verdict, ok
                f = float(sol["f"])
                if feasible:
                    history.append(Q)
                small_gain = f > (1.0 - s.min_gain) * best_cost
                best_cost = min(best_cost, f)
                if feasible and (not binding or small_gain):  # a free region would not move it much further
                    break
                delta *= 2.0 if feasible else 1.0
                continue
            if accept is not None and (converged or (worst <= s.accept_shortfall and not verdict)) and accept(Q):
                # close in learned terms (IPOPT often stops at max_iter from a start short of the floor):
                # the exact check decides
                accepted = True
                history.append(Q)
                break
            if time.perf_counter() - t0 > s.max_time:
                break
            if self.verdict_only:  # only S verdicts fell outside the rows: add them, keep the region
                active = grown
                continue
            active = self.select(0.5 * (current + Q), grown)[0]
            delta *= 0.5
        return TrajOptResult(
            Q if accepted else current,
            accepted or (feasible and converged),
            status,
            iterations,
            rounds,
            sum(v.size for key, v in active.items() if key[1] >= 0),
            time.perf_counter() - t0,
            worst,
            history,
            verdict,
        )
