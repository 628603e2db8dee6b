"""Seeds for trajectory optimisation: OMPL RRTConnect in joint space, then resampled to T waypoints."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import pinocchio as pin
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from .. import validate
from ..robot.arm import Robot

SeedPlanner = Literal["rrtconnect", "rrtstar"]
Simplifier = Literal["shortcut", "full"]


@dataclass(frozen=True)
class SeedSettings:
    """The OMPL seed's settings. Why each default: docs/tuning.md."""

    planner: SeedPlanner = "rrtconnect"
    time_limit: float = 5.0  # s per attempt
    resolution: float = 0.1  # rad, joint-space step between OMPL's motion checks (the exact check sees between)
    simplify: bool = True  # shorten the raw path (``simplifier``)
    simplifier: Simplifier = "shortcut"  # "shortcut": vertex reduction + rope shortcut; "full": OMPL's ``simplify``
    simplify_time: float = 0.1  # s: "full" runs at least once, then until this budget is spent
    seed: int = 0  # OMPL's random seed (``solve`` adds the attempt's index)
    range: float | None = None  # rad: RRTConnect's longest extension; None: OMPL's (a fifth of the space's extent)

    def __post_init__(self):
        validate.choice(self.planner, get_args(SeedPlanner), "SeedSettings.planner")
        validate.choice(self.simplifier, get_args(Simplifier), "SeedSettings.simplifier")
        for name in ("time_limit", "resolution"):
            validate.positive(getattr(self, name), f"SeedSettings.{name}", "(s or rad)")
        if self.range is not None:
            validate.positive(self.range, "SeedSettings.range", "rad")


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
    # OMPL logs an error when the seed is set after its first sampler ("will not lead to deterministic
    # sampling"), yet it does reseed the generator every sampler draws from: with the runs taking turns
    # (``_OMPL_LOCK``) each run is the one it is alone (tests/test_faults.py holds the paths equal), so quiet it
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(int(settings.seed) + 1)
    ou.setLogLevel(ou.LogLevel.LOG_WARN)  # set where a plan runs: importing planner leaves OMPL's level alone
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    lower, upper = robot.planning_bounds(start, goal)  # a continuous joint: a real line around both, not a circle
    for i in range(n):
        bounds.setLow(i, float(lower[i]))
        bounds.setHigh(i, float(upper[i]))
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
        if settings.range is not None:
            planner.setRange(float(settings.range))
    planner.setProblemDefinition(pdef)
    planner.setup()
    status = planner.solve(float(settings.time_limit))
    if not pdef.hasExactSolution() or not bool(status):
        return None
    path = pdef.getSolutionPath()
    if settings.simplify:
        simplifier = og.PathSimplifier(si)
        if settings.simplifier == "full":
            simplifier.simplify(path, settings.simplify_time)
        else:
            simplifier.reduceVertices(path)
            simplifier.ropeShortcutPath(path)
    return np.array([[path.getState(k)[i] for i in range(n)] for k in range(path.getStateCount())])


def retreat(
    robot: Robot,
    q: np.ndarray,
    is_valid: Callable[[np.ndarray], bool],
    clear_by: Callable[[np.ndarray, float], bool],
    want: float = 0.025,
    step: float = 0.003,
    most: float = 0.15,
) -> np.ndarray:
    """(k, n) joint path from q (first row) backing the tool out of a tight spot: straight along one of its own
    axes (-z first: out of a grasp) with its orientation held (a hand that turns as it backs out meets the walls
    of a shelf bay within millimetres), in ``step`` m of tool motion by damped least squares, while every state is
    valid, until nothing is within ``want`` (m) of the robot (``clear_by(q, want)``, a cheap boolean query) or
    ``most`` m are travelled. The first axis that gets there wins; else the first that got half as far out
    (bookshelf_small 0009: -x reaches 2.3 cm, RRTConnect from the goal itself took 0.05 to 8.9 s); just [q] when q
    already has ``want`` of room or no axis gets half.

    A goal 4-9 mm inside a shelf is where RRTConnect spends seconds (MotionBenchMaker's bookshelves: 100k+
    state checks); planning to the retreated state and appending the retreat takes tens of ms (measured)."""
    if clear_by(q, want):
        return q[None].copy()
    half: np.ndarray | None = None  # the first way out that reached half the room, if none reaches all of it
    model, data, fid = robot.model, robot.data, robot.tool_frame_id
    held = robot.frame_pose(q)[:3, :3]  # the tool's orientation at q, kept all the way out
    for axis, sign in ((2, -1.0), (2, 1.0), (0, -1.0), (0, 1.0), (1, -1.0), (1, 1.0)):
        path, x, roomy = [q.copy()], q.copy(), 0
        for _ in range(int(round(most / step))):
            pin.computeJointJacobians(model, data, robot.pin_q(x))
            J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)  # (6, n): translation, rotation
            R = pin.updateFramePlacement(model, data, fid).rotation
            v = np.r_[sign * step * R[:, axis], pin.log3(held @ R.T)]  # the step, and back to the held orientation
            x = np.clip(x + J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), v), robot.limit_lower, robot.limit_upper)
            if not is_valid(x):
                break
            path.append(x.copy())
            if clear_by(x, want):
                return np.array(path)
            if clear_by(x, 0.5 * want):
                roomy = len(path)  # the way out so far ends with half the room
        if half is None and roomy > 1:
            half = np.array(path[:roomy])
    return half if half is not None else q[None].copy()


def resample(path: np.ndarray, count: int) -> np.ndarray:
    """(count, n) waypoints evenly spaced in joint-space arc length along the polyline ``path``."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] == 0.0:
        return np.repeat(path[:1], count, axis=0)
    targets = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(targets, s, path[:, j]) for j in range(path.shape[1])], axis=1)
