"""Trajectory optimisation (the paper's eq. 10) as a native CasADi NLP solved by IPOPT.

Decision: interior waypoints q_1..q_{T-2} (q_0 = start, q_{T-1} = goal fixed). Cost: sum over
steps and bodies of the squared displacement of the body frames' origins. Constraints, for every
constraint location (each interior waypoint and each segment midpoint):
  d_k(q, p) >= eps(tau)  for the active (body, point) pairs (one row per body keeps rows smooth);
  S(q) >= s_min          the self-collision verdict says free, at the locations near the boundary.
Together they are D(q, p) = min_k d_k + P(S(q)) >= eps: where S >= s_min (the verdict threshold, far
above mu + sigma) P(S) is below 1e-4 m, so leaving P out of the clearance rows keeps the SVM's
thousands of support vectors out of every row; S rows enter only where S comes within
``self_band`` of s_min, refreshed like the point rows.
and |q_{t+1} - q_t| <= step_max, |ee_{t+1} - ee_t| <= ee_step_max, joint limits.
eps(tau) shrinks linearly towards the endpoints, never below the model's distance at start and goal.
Points enter a location's constraints when within ``margin`` of a body there (learned distance);
after each solve all points are checked at all locations and the active set grows until no point
outside it violates the clearance (DESIGN §1). The exact geometry judges the result afterwards.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import torch

from .symbolic import RowsWithJacobian, symbolic_model


@dataclass(frozen=True)
class TrajOptSettings:
    waypoints: int = 24  # T, including start and goal
    clearance: float = 0.02  # m, eps required at the interior of the path
    ramp: float = 0.01  # m per waypoint: how fast eps may grow away from the endpoints
    slack: float = 0.001  # m, eps near an endpoint sits this far below the model's distance there
    margin: float = 0.03  # m beyond eps: pairs closer than this enter the constraints
    max_points_per_body: int = 8  # per location and body: the closest active points (refresh adds more)
    midpoints: bool = True  # also constrain each segment's midpoint
    step_max: float = 0.35  # rad, joint-space step norm
    ee_step_max: float = 0.15  # m, tool step
    max_iter: int = 60
    tol: float = 1e-3
    hessian: str = "limited-memory"  # or "exact": fewer iterations, but building its Hessian costs 1-2 s per NLP
    refresh: int = 4  # active-set refresh rounds
    max_wall_time: float = 10.0  # s per IPOPT run
    self_margin: float = 0.0  # added to the SVM's threshold for the self-collision rows
    self_band: float = 1.0  # score units: an S row enters where S < s_min + self_band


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


def _location_configs(Q: np.ndarray, midpoints: bool) -> tuple[np.ndarray, np.ndarray]:
    """(L,) taus and (L, n) configurations: interior waypoints, plus every segment midpoint."""
    T = len(Q)
    taus = [float(t) for t in range(1, T - 1)]
    if midpoints:
        taus += [t + 0.5 for t in range(T - 1)]
    taus = np.array(sorted(taus))
    lo = np.floor(taus).astype(int)
    w = (taus - lo)[:, None]
    hi = np.minimum(lo + 1, T - 1)
    return taus, (1 - w) * Q[lo] + w * Q[hi]


_SMOOTH: dict[tuple[int, int], tuple[ca.Function, ca.Function]] = {}


def _smooth_terms(robot, T: int) -> tuple[ca.Function, ca.Function]:
    """SX Functions, cached per robot and T: the eq. 10 cost (X (n(T-2),), start, goal) -> f, and the
    step rows with their Jacobian (X, start, goal) -> (rows (2(T-1),), d rows / dX).

    Scalar SX keeps the cost's derivatives cheap; the step rows' Jacobian is formed once symbolically,
    so IPOPT's Jacobian needs one evaluation instead of one AD sweep per colour.
    """
    key = (id(robot), T)
    if key not in _SMOOTH:
        n = robot.n
        X, a, b = ca.SX.sym("X", n * (T - 2)), ca.SX.sym("start", n), ca.SX.sym("goal", n)
        cols = [a] + [X[t * n : (t + 1) * n] for t in range(T - 2)] + [b]
        fk, tool = robot.fk_casadi, robot.tool_fk_casadi
        origins = [ca.horzcat(*[Tk[:3, 3] for Tk in fk(c)]) for c in cols]
        ee = [tool(c)[:3, 3] for c in cols]
        cost = sum(ca.sumsqr(origins[t + 1] - origins[t]) for t in range(T - 1))
        steps = ca.vertcat(
            *[ca.vertcat(ca.sumsqr(cols[t + 1] - cols[t]), ca.sumsqr(ee[t + 1] - ee[t])) for t in range(T - 1)]
        )
        _SMOOTH[key] = (
            ca.Function("trajopt_cost", [X, a, b], [cost]),
            ca.Function("trajopt_steps", [X, a, b], [steps, ca.jacobian(steps, X)]),
        )
    return _SMOOTH[key]


class TrajectoryOptimiser:
    """Builds and solves the NLP for one model, start, goal and point cloud."""

    def __init__(self, model, start: np.ndarray, goal: np.ndarray, cloud: np.ndarray, settings: TrajOptSettings):
        self.model, self.robot, self.settings = model, model.robot, settings
        self.sym = symbolic_model(model)
        self.start, self.goal = np.asarray(start, float), np.asarray(goal, float)
        self.cloud = np.asarray(cloud, float).reshape(-1, 3)
        self._cloud_t = torch.as_tensor(self.cloud, dtype=model.dtype, device=model.device)
        sc = model.selfcollision
        self.d_start = self._min_distance(self.start)
        self.d_goal = self._min_distance(self.goal)
        if sc is not None:
            s0, s1 = float(sc.score(self.start)[0]), float(sc.score(self.goal)[0])
            self.s_min = min(sc.threshold + settings.self_margin, s0, s1)
        else:
            self.s_min = None

    # --- learned distances on the torch fast path -------------------------------------------
    def _per_body(self, q: np.ndarray) -> np.ndarray:
        """(K, N) per-body learned distances d_k of every cloud point at q.

        Only pairs that can matter go through the networks: a pair whose bounding-sphere bound exceeds
        eps + margin keeps that bound, which is already above every row's threshold.
        """
        m = self.model
        if len(self.cloud) == 0:
            return np.zeros((self.robot.K, 0))
        cutoff = self.settings.clearance * 2 + self.settings.margin + 0.01
        with torch.no_grad():
            T, _, _ = m._kinematics(q)
            d = m._per_body(m._body_points(T, self._cloud_t), cutoff=cutoff)
        return d.cpu().numpy().astype(float)

    def _min_distance(self, q: np.ndarray) -> float:
        return float(self._per_body(q).min()) if len(self.cloud) else np.inf

    def eps(self, taus: np.ndarray) -> np.ndarray:
        """(L,) required clearance at each location: eps, shrunk towards the endpoints."""
        s, T = self.settings, self.settings.waypoints
        near_start = self.d_start - s.slack + s.ramp * taus
        near_goal = self.d_goal - s.slack + s.ramp * (T - 1 - taus)
        return np.minimum.reduce([np.full_like(taus, s.clearance), near_start, near_goal])

    def select(self, Q: np.ndarray, active: dict | None = None) -> tuple[dict, float]:
        """Grow the active set at trajectory Q (T, n); returns it and the worst shortfall outside it."""
        s = self.settings
        taus, configs = _location_configs(Q, s.midpoints)
        eps = self.eps(taus)
        active = {} if active is None else {key: val.copy() for key, val in active.items()}
        worst = 0.0
        if self.s_min is not None:  # S rows: key (location, -1)
            scores = self.model.selfcollision.score(configs)
            for i in np.flatnonzero(scores < self.s_min + s.self_band):
                if (i, -1) not in active and scores[i] < self.s_min:
                    worst = max(worst, 1.0)  # a violated verdict outside the rows forces another round
                active[(i, -1)] = np.zeros(1, dtype=int)
        for i, q in enumerate(configs):
            d = self._per_body(q)
            worst = max(worst, float(np.max(eps[i] - d, initial=0.0)))
            for k in range(self.robot.K):
                near = np.flatnonzero(d[k] < eps[i] + s.margin)
                if near.size == 0:
                    continue
                near = near[np.argsort(d[k, near])[: s.max_points_per_body]]
                old = active.get((i, k))
                active[(i, k)] = near if old is None else np.union1d(old, near)
        return active, worst

    # --- the NLP ---------------------------------------------------------------------------------
    def build(self, Q0: np.ndarray, active: dict) -> TrajOptProblem:
        """The NLP around initial trajectory Q0 (T, n) with the given active set."""
        t0 = time.perf_counter()
        s, robot, sym = self.settings, self.robot, self.sym
        T, n = Q0.shape
        x = ca.MX.sym("q", n * (T - 2))
        cols = [ca.DM(self.start)] + [x[t * n : (t + 1) * n] for t in range(T - 2)] + [ca.DM(self.goal)]
        cost_fn, steps_fn = _smooth_terms(robot, T)
        cost = cost_fn(x, self.start, self.goal)
        steps, steps_jac = steps_fn(x, self.start, self.goal)
        lbg, ubg = [np.tile([-np.inf], 2 * (T - 1))], [np.tile([s.step_max**2, s.ee_step_max**2], T - 1)]
        rows = {"collision": 0, "self": 0, "step": T - 1, "ee_step": T - 1}
        taus = _location_configs(Q0, s.midpoints)[0]
        eps = self.eps(taus)
        d_blocks, j_blocks = [steps], [steps_jac]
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
        ubg.append(np.full(sum(len(v) for v in lbg[1:]), np.inf))
        rows_fn = RowsWithJacobian("trajopt_rows", x, ca.vertcat(*d_blocks), ca.vertcat(*j_blocks))
        nlp = {"x": x, "f": cost, "g": rows_fn(x)}
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": s.max_iter,
            "ipopt.tol": s.tol,
            "ipopt.acceptable_tol": 10 * s.tol,
            "ipopt.constr_viol_tol": 1e-5,
            "ipopt.hessian_approximation": s.hessian,
            "ipopt.mu_strategy": "adaptive",
            "ipopt.warm_start_init_point": "yes",
            "ipopt.max_wall_time": s.max_wall_time,
        }
        solver = ca.nlpsol("trajopt", "ipopt", nlp, opts)
        lbx = np.tile(robot.lower, T - 2)
        ubx = np.tile(robot.upper, T - 2)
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

    def solve(self, Q0: np.ndarray) -> TrajOptResult:
        """Solve from the initial trajectory Q0 (T, n), refreshing the active set between solves."""
        t0 = time.perf_counter()
        s, n = self.settings, self.robot.n
        Q, active, iterations, status, converged = Q0.copy(), None, 0, "not_run", False
        rounds = 0
        active, worst = self.select(Q, active)
        for _ in range(s.refresh):
            rounds += 1
            problem = self.build(Q, active)
            sol = problem.solver(x0=problem.x0, lbx=problem.lbx, ubx=problem.ubx, lbg=problem.lbg, ubg=problem.ubg)
            stats = problem.solver.stats()
            iterations += int(stats.get("iter_count", 0))
            status = stats.get("return_status", "unknown")
            converged = bool(stats.get("success", False))
            X = np.clip(
                np.array(sol["x"]).reshape(-1, n), self.robot.lower, self.robot.upper
            )  # IPOPT relaxes bounds by 1e-8
            Q = np.vstack([self.start, X, self.goal])
            grown, worst = self.select(Q, active)
            if worst <= 1e-4:  # no point outside the active set violates the clearance
                break
            active = grown
        return TrajOptResult(
            Q,
            converged and worst <= 1e-3,
            status,
            iterations,
            rounds,
            sum(v.size for key, v in active.items() if key[1] >= 0),
            time.perf_counter() - t0,
            worst,
        )
