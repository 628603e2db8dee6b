"""Baseline planners for ``planner bench trajopt``, judged by the same exact checker as ours.

- ``rrtconnect``: OMPL RRTConnect with exact validity, then OMPL's shortcutting/smoothing.
- ``rrtstar``: OMPL RRT* with exact validity and the path-length objective, fixed time budget.
- ``paper_route``: the published SDF-SC pipeline: RRTConnect seed, 20 waypoints, SciPy SLSQP with
  gradients from the learned model (one inequality per segment: the sum over densified configurations
  of min(D - 0.03, 0)), at most 20 iterations.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from scipy.optimize import minimize

from ..planning.result import path_cost
from ..planning.seed import SeedSettings, plan_joint_path, resample
from ..planning.verify import PathChecker


def _valid(checker: PathChecker):
    """The exact validity our seeds use (meshes, SRDF self pairs, obstacles), so every planner checks alike."""
    return checker.valid


def sampling_planner(checker: PathChecker, start, goal, planner: str, time_limit: float, seed: int = 0):
    """(path or None, seconds) for OMPL RRTConnect (+ OMPL's full simplification, as MoveIt's default pipeline
    does) or RRT* (raw, budget spent)."""
    t = time.perf_counter()
    settings = SeedSettings(
        planner=planner, time_limit=time_limit, simplify=planner == "rrtconnect", simplifier="full", seed=seed
    )
    path = plan_joint_path(checker.robot, start, goal, _valid(checker), settings)
    return path, time.perf_counter() - t


def paper_route(
    model,
    checker: PathChecker,
    start,
    goal,
    cloud: np.ndarray,
    seed: int = 0,
    waypoints: int = 20,
    iterations: int = 20,
    clearance: float = 0.03,
    densify: int = 4,
):
    """(path or None, seconds): RRTConnect seed, then SLSQP on the learned distance as in the published code."""
    t = time.perf_counter()
    robot = model.robot
    raw = plan_joint_path(robot, start, goal, _valid(checker), SeedSettings(seed=seed))
    if raw is None:
        return None, time.perf_counter() - t
    Q0 = resample(raw, waypoints)
    n = robot.n
    fk = robot.fk_torch

    def full(x):
        return np.vstack([start, x.reshape(-1, n), goal])

    def cost(x):
        Q = torch.tensor(full(x), requires_grad=True)
        origins = fk(Q)[:, :, :3, 3]
        c = ((origins[1:] - origins[:-1]) ** 2).sum()
        c.backward()
        return float(c), Q.grad[1:-1].numpy().ravel()

    weights = np.linspace(0, 1, densify + 1)[:-1]

    def constraint(x):
        Q = full(x)
        g = np.zeros(waypoints - 1)
        J = np.zeros((waypoints - 1, len(x)))
        for s in range(waypoints - 1):
            for w in weights:
                q = (1 - w) * Q[s] + w * Q[s + 1]
                d, dq = model.distance_and_jacobian(q, cloud)
                i = int(np.argmin(d))
                if d[i] - clearance < 0:
                    g[s] += d[i] - clearance
                    for idx, a in ((s, 1 - w), (s + 1, w)):
                        if 0 < idx < waypoints - 1:
                            J[s, (idx - 1) * n : idx * n] += a * dq[i]
        return g, J

    cache: dict = {}

    def cons_fun(x):
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = constraint(x)
        return cache[key]

    bounds = list(zip(np.tile(robot.limit_lower, waypoints - 2), np.tile(robot.limit_upper, waypoints - 2)))
    res = minimize(
        cost,
        Q0[1:-1].ravel(),
        jac=True,
        method="SLSQP",
        bounds=bounds,
        constraints=[{"type": "ineq", "fun": lambda x: cons_fun(x)[0], "jac": lambda x: cons_fun(x)[1]}],
        options={"maxiter": iterations},
    )
    return full(res.x), time.perf_counter() - t


COST_WAYPOINTS = 64


def comparable_cost(robot, path: np.ndarray) -> float:
    """Eq. 10 cost of ``path`` cut into ``COST_WAYPOINTS`` waypoints evenly spaced in joint arc length.

    The sum of squared steps depends on how finely a path is cut (halving every step halves it), so
    a 4-waypoint RRT path and an 80-waypoint optimised one are only comparable when cut alike.
    """
    return path_cost(robot, resample(path, COST_WAYPOINTS))


def path_metrics(robot, path: np.ndarray | None, checker: PathChecker, seconds: float) -> dict:
    """Exact verdict and costs of one path."""
    if path is None:
        return {"success": False, "time_s": seconds, "cost": None, "length_rad": None, "min_clearance_m": None}
    check = checker.verify(path)
    return {
        "success": bool(check.ok),
        "time_s": seconds,
        "cost": comparable_cost(robot, path),
        "cost_native": path_cost(robot, path),
        "waypoints": len(path),
        "length_rad": float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()),
        "min_clearance_m": float(check.min_clearance) if check.ok else None,
        "failure": check.reason,
    }
