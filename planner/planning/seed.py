"""Seeds for trajectory optimisation: OMPL RRTConnect in joint space, then resampled to T waypoints."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from .. import validate
from ..robot.arm import Robot

SeedPlanner = Literal["rrtconnect", "rrtstar"]


@dataclass(frozen=True)
class SeedSettings:
    planner: SeedPlanner = "rrtconnect"
    time_limit: float = 5.0  # s per attempt
    resolution: float = 0.05  # rad, joint-space step between OMPL's motion checks (the optimiser and the
    # exact verification take care of what passes between them; 0.02 costs 2.5x the checks, measured)
    simplify: bool = True  # shortcut and smooth the raw path
    simplify_time: float = 0.1  # s: OMPL's simplifier runs at least once, then until this budget is spent
    seed: int = 0

    def __post_init__(self):
        validate.choice(self.planner, get_args(SeedPlanner), "SeedSettings.planner")
        for name in ("time_limit", "resolution"):
            validate.positive(getattr(self, name), f"SeedSettings.{name}", "(s or rad)")


def plan_joint_path(
    robot: Robot, start: np.ndarray, goal: np.ndarray, is_valid: Callable[[np.ndarray], bool], settings: SeedSettings
) -> np.ndarray | None:
    """A valid joint path (M, n) from start to goal by OMPL, or None if none was found in time.

    OMPL draws every sampler's seed from one process-wide generator, so two threads seeding and planning
    at once would each see the other's draws; one OMPL run at a time keeps every seed run the one it is
    alone (the validity checks it calls are Python, which the GIL serialises anyway)."""
    with _OMPL_LOCK:
        return _plan(robot, start, goal, is_valid, settings)


_OMPL_LOCK = threading.Lock()


def _plan(
    robot: Robot, start: np.ndarray, goal: np.ndarray, is_valid: Callable[[np.ndarray], bool], settings: SeedSettings
) -> np.ndarray | None:
    n = robot.n
    ou.setLogLevel(ou.LogLevel.LOG_WARN)  # set where a plan runs: importing planner leaves OMPL's level alone
    ou.RNG.setSeed(int(settings.seed) + 1)
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(robot.lower[i]))
        bounds.setHigh(i, float(robot.upper[i]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(lambda s: bool(is_valid(np.array([s[i] for i in range(n)]))))
    si.setStateValidityCheckingResolution(min(1.0, settings.resolution / space.getMaximumExtent()))
    si.setup()
    a, b = space.allocState(), space.allocState()
    for i in range(n):
        a[i], b[i] = float(start[i]), float(goal[i])
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(a, b)
    if settings.planner == "rrtstar":
        pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
        planner = og.RRTstar(si)
    else:
        planner = og.RRTConnect(si)
    planner.setProblemDefinition(pdef)
    planner.setup()
    status = planner.solve(settings.time_limit)
    if not pdef.hasExactSolution() or not bool(status):
        return None
    path = pdef.getSolutionPath()
    if settings.simplify:
        og.PathSimplifier(si).simplify(path, settings.simplify_time)
    return np.array([[path.getState(k)[i] for i in range(n)] for k in range(path.getStateCount())])


def resample(path: np.ndarray, count: int) -> np.ndarray:
    """(count, n) waypoints evenly spaced in joint-space arc length along the polyline ``path``."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] == 0.0:
        return np.repeat(path[:1], count, axis=0)
    targets = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(targets, s, path[:, j]) for j in range(path.shape[1])], axis=1)
