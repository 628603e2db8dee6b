"""Straight tool moves: ``solve_cartesian`` (a tool path through given poses, MoveIt's Cartesian path) and the
``Approach`` / ``Retreat`` ends of ``solve`` (cuRobo's grasp approach: the last or first part of a motion a
straight line along a tool axis with the orientation fixed).

The tool poses are interpolated every ``step`` metres (and ``angle_step`` radians) and tracked by damped least
squares from the previous configuration (Pinocchio's frame Jacobian); a target that cannot be reached within
``1e-5`` m, a joint jump above ``jump`` rad, a joint limit or an invalid state ends the path there (``fraction``
says how far it got). The result is then certified like any plan: the exact geometry along the executed curve,
and the line itself (``constraints.Line``: the tool point within 1 mm of the line and its rotation within 1
degree, by conservative advancement with the tool's Lipschitz bounds) between every pair of samples.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Literal, get_args

import numpy as np
import pinocchio as pin

from .. import validate
from ..errors import InputError
from ..world.surface import split_views
from .constraints import Line, as_constraints, check_path
from .result import PlanResult, path_cost
from .timing import Trajectory, chord_bounds, curve_check, time_trajectory
from .verify import PathChecker

Frame = Literal["tool", "world"]


@dataclass(frozen=True)
class StraightMove:
    """``distance`` m along ``axis`` (a unit direction in ``frame``: the tool's axes at that end, or the world's)."""

    distance: float = 0.1
    axis: tuple = (0.0, 0.0, 1.0)
    frame: Frame = "tool"

    def __post_init__(self):
        validate.positive(self.distance, f"{type(self).__name__}.distance", "m")
        axis = validate.finite_array(self.axis, f"{type(self).__name__}.axis", (3,))
        if np.linalg.norm(axis) < 1e-9:
            raise InputError(f"{type(self).__name__}.axis must be a non-zero 3-vector; got {axis.tolist()}")
        object.__setattr__(self, "axis", axis / np.linalg.norm(axis))
        validate.choice(self.frame, get_args(Frame), f"{type(self).__name__}.frame")

    def offset(self, T_world_tool: np.ndarray) -> np.ndarray:
        """(3,) m: the move's displacement of the tool point from a tool pose (4, 4)."""
        axis = T_world_tool[:3, :3] @ self.axis if self.frame == "tool" else self.axis
        return self.distance * axis


@dataclass(frozen=True)
class Approach(StraightMove):
    """The last ``distance`` m of a motion: a straight tool line along ``axis`` into the goal (default tool +z)."""


@dataclass(frozen=True)
class Retreat(StraightMove):
    """The first ``distance`` m of a motion: a straight tool line along ``axis`` out of the start (default tool -z)."""

    axis: tuple = (0.0, 0.0, -1.0)


@dataclass(frozen=True)
class CartesianSettings:
    step: float = 0.005  # m of tool motion between tracked targets
    angle_step: float = np.radians(2.0)  # rad of tool rotation between tracked targets
    jump: float = 0.1  # rad: the largest joint change between two targets (MoveIt's jump threshold)
    position_tolerance: float = 1e-3  # m: the certified distance of the tool point from the line
    angle_tolerance: float = np.radians(1.0)  # rad: the certified tool rotation away from the line's

    def __post_init__(self):
        for name in ("step", "angle_step", "jump", "position_tolerance", "angle_tolerance"):
            validate.positive(getattr(self, name), f"CartesianSettings.{name}")


def _interpolator(T_a: np.ndarray, T_b: np.ndarray, settings: CartesianSettings):
    """(pose(s) for s in [0, 1], the step in s that moves ``settings.step`` m or ``angle_step`` rad): positions
    on the line, rotations by slerp."""
    from scipy.spatial.transform import Rotation, Slerp

    length = float(np.linalg.norm(T_b[:3, 3] - T_a[:3, 3]))
    angle = float(np.linalg.norm(pin.log3(T_a[:3, :3].T @ T_b[:3, :3])))
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix([T_a[:3, :3], T_b[:3, :3]]))

    def pose(s: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = slerp([s]).as_matrix()[0]
        T[:3, 3] = (1 - s) * T_a[:3, 3] + s * T_b[:3, 3]
        return T

    return pose, 1.0 / max(1.0, length / settings.step, angle / settings.angle_step)


def _reach(robot, x: np.ndarray, T: np.ndarray, toward: np.ndarray | None = None) -> np.ndarray | None:
    """The configuration near x that puts the tool at T (damped least squares; joints that would pass a limit
    held there), or None when it does not get within 1e-6 m and 1e-5 rad. ``toward`` (n,): the arm's redundancy
    (the Jacobian's null space) moves it towards this configuration meanwhile."""
    model, data, fid = robot.model, robot.data, robot.tool_frame_id
    y = x.copy()
    for _ in range(60):
        pin.framesForwardKinematics(model, data, robot.pin_q(y))
        M = data.oMf[fid]
        v = np.r_[T[:3, 3] - M.translation, pin.log3(T[:3, :3] @ M.rotation.T)]
        if np.linalg.norm(v[:3]) < 1e-6 and np.linalg.norm(v[3:]) < 1e-5:
            return y
        pin.computeJointJacobians(model, data, robot.pin_q(y))
        J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED).copy()
        for _ in range(robot.n):
            pinv = J.T @ np.linalg.inv(J @ J.T + 1e-8 * np.eye(6))
            dq = pinv @ v
            if toward is not None:
                dq += (np.eye(robot.n) - pinv @ J) @ (0.5 * (toward - y))
            dq *= min(1.0, 0.05 / max(float(np.max(np.abs(dq))), 1e-12))  # at most 0.05 rad an iteration
            out = ((y + dq < robot.limit_lower) | (y + dq > robot.limit_upper)) & np.any(J != 0, axis=0)
            if not out.any():
                break
            J[:, out] = 0.0
        y = np.clip(y + dq, robot.limit_lower, robot.limit_upper)
    return None


def track(robot, q0: np.ndarray, T_a: np.ndarray, T_b: np.ndarray, valid, settings: CartesianSettings, toward=None):
    """((k, n) configurations, whether they reach T_b, why not): q0 and configurations along the tool line from T_a
    (q0's pose) to T_b, ending at T_b when it could be tracked all the way, else before the first place it could
    not: a step that needs more than ``jump`` rad (near a singularity) is halved, down to 1/32 of ``step``.
    ``toward`` (n,): a configuration the redundancy drifts to, in proportion to the progress along the line."""
    pose, ds_max = _interpolator(T_a, T_b, settings)
    path, x, s, ds = [np.asarray(q0, float).copy()], np.asarray(q0, float).copy(), 0.0, ds_max
    why = ""
    while s < 1.0 - 1e-12:
        s_next = min(1.0, s + ds)
        bias = None if toward is None else q0 + s_next * (np.asarray(toward, float) - q0)
        y = _reach(robot, x, pose(s_next), bias)
        if y is None:
            why = "unreachable (a joint limit or a singularity)"
        elif np.max(np.abs(y - x)) > settings.jump:
            why = f"a joint jump over {settings.jump} rad"
        elif not valid(y):
            why = "a contact"
        else:
            why = ""
        if why:
            ds *= 0.5
            if ds < ds_max / 32:
                break
            continue
        if np.max(np.abs(y - x)) > 1e-12:  # a step the arm already stands at adds nothing
            path.append(y)
        x, s, ds = y, s_next, min(ds_max, 1.5 * ds)
    done = s >= 1.0 - 1e-12
    return np.array(path), done, "" if done else why


def track_line(robot, q0: np.ndarray, T_a: np.ndarray, T_b: np.ndarray, valid, settings: CartesianSettings):
    """``track``, and when that stops short, again with the redundancy drifting to the middle of the joint ranges
    (joint-limit avoidance: MBM's grasps sit at joint limits, where the plain least-norm steps stall)."""
    Q, complete, why = track(robot, q0, T_a, T_b, valid, settings)
    if not complete:
        middle = 0.5 * (robot.lower + robot.upper)
        Q2, complete2, why2 = track(robot, q0, T_a, T_b, valid, settings, middle)
        if complete2 or len(Q2) > len(Q):
            return Q2, complete2, why2
    return Q, complete, why


@dataclass
class LinePart:
    """One certified straight move: its configurations, the executed trajectory and the checks' figures."""

    q: np.ndarray
    trajectory: Trajectory
    min_clearance: float
    fraction: float
    deviation: dict = field(default_factory=dict)


def certify_line(robot, checker: PathChecker, Q: np.ndarray, line: Line, constraints: tuple, timing):
    """(ok, reason, min clearance, curve or None): the exact check of Q as executed (a spline if it passes, else
    the polyline) and the line and constraints along it (``check_path``)."""
    everything = (line, *constraints)
    found = curve_check(checker.robot, Q, checker, timing)
    if found is not None and found[1] is not None:
        check, curve = found
        task = check_path(robot, everything, curve.polyline, chord_bounds(curve))
        if task.ok:
            return True, "", check.min_clearance, curve, task.worst
    check = checker.verify(Q)
    if not check.ok:
        return False, check.reason, check.min_clearance, None, {}
    task = check_path(robot, everything, Q)
    return task.ok, task.reason, check.min_clearance, None, task.worst


def line_part(
    robot, checker: PathChecker, Q: np.ndarray, T_from: np.ndarray, T_to: np.ndarray, constraints, settings, timing
):
    """The certified straight move Q (M, n) from tool pose T_from to T_to, or (None, reason)."""
    direction = T_to[:3, 3] - T_from[:3, 3]
    length = float(np.linalg.norm(direction))
    line = Line(
        T_from[:3, 3],
        direction / length if length > 0 else np.array([0.0, 0.0, 1.0]),
        T_from[:3, :3],
        settings.position_tolerance,
        settings.angle_tolerance,
    )
    if len(Q) < 2:
        return None, "no step of the line could be tracked"
    ok, reason, clearance, curve, worst = certify_line(robot, checker, Q, line, constraints, timing)
    if not ok:
        return None, reason
    peak = worst.get(line.name, [np.nan, np.nan])
    worst = {
        "line_mm": peak[0] * 1e3,
        "line_deg": float(np.degrees(peak[1])),
        **{k: v for k, v in worst.items() if k != line.name},
    }
    trajectory = time_trajectory(robot, Q if curve is None else curve.polyline, curve, timing)
    return LinePart(Q if curve is None else curve.polyline, trajectory, clearance, 1.0, worst), ""


def _joint_q(model, goal, start, pointcloud, scene):
    """A joint goal as is; a pose goal through collision-aware IK (the best verified solution)."""
    from .ik import Pose, as_pose, ik

    if isinstance(goal, Pose) or np.shape(goal) == (4, 4):
        found = ik(model, as_pose(goal), pointcloud, scene=scene, start=start)
        return found.solutions[0] if found.success else None
    return validate.configuration(goal, model.robot.n, "goal")


def judged_world(arm, attached: tuple, constraints: tuple, scene, pointcloud, start, goal, options, views=()):
    """(the exact checker of the arm holding ``attached`` among the scene and the prepared cloud, the info dict
    begun, the endpoints' (status, message) failure or None): what both straight-move entry points start from.
    ``views``: the ``DepthView`` s the cloud came from (``split_views``), for the surface certificate's grid."""
    from ..world.scene import as_scene
    from .solver import endpoint_failure, holding, prepare_cloud

    scene = as_scene(scene)
    rob = holding(arm, attached)
    info: dict = {"exact_checks": 0}
    if attached:
        info["attached"] = [a.describe(arm) for a in attached]
    if constraints:
        info["constraints"] = [c.describe() for c in constraints]
    cloud, radius, _, tree = prepare_cloud(rob, validate.cloud(pointcloud, "pointcloud"), start, options, info)
    obstacles = scene.obstacles if scene is not None else None
    checker = PathChecker(
        rob, obstacles, cloud, cloud_radius=radius, cloud_tree=tree, surface=options.cloud.surface, views=views
    )
    if checker.surface_edge:  # which surface the lines are certified against, as ``solve`` says
        info["surface_edge"], info["surface"] = checker.surface_edge, checker.surface_source
    return checker, info, endpoint_failure(rob, checker, start, goal, radius, info, constraints)


def solve_cartesian(
    start,
    poses,
    pointcloud=None,
    *,
    step: float | None = None,
    robot="panda",
    scene=None,
    attached=(),
    constraints=(),
    options=None,
    settings: CartesianSettings | None = None,
) -> PlanResult:
    """A straight tool path from ``start`` (n,) through ``poses`` (each a ``Pose`` or 4x4 world-from-tool) among
    ``pointcloud`` (N, 3) or ``DepthView`` s as ``solve`` takes them, and/or ``scene``, certified: no contact (held
    objects included) and the tool within ``settings``' tolerances of each line. ``step`` (m): the tracked targets'
    spacing (``settings.step``).

    ``success`` when the whole path was tracked and certified; otherwise status ``partial`` with the part that was
    (``info["fraction"]`` of the total tool length), or ``invalid_start``. The trajectory rests at each pose."""
    from ..learned.model import CollisionModel, shared_model
    from .ik import as_pose
    from .solver import PlanOptions, as_attached

    t0 = time.perf_counter()
    settings = settings or CartesianSettings()
    if step is not None:
        settings = replace(settings, step=validate.positive(step, "step", "m"))
    options = options or PlanOptions()
    model = robot if isinstance(robot, CollisionModel) else shared_model(robot)
    arm = model.robot
    start = validate.configuration(start, arm.n, "start")
    if isinstance(poses, (np.ndarray,)) and poses.shape == (4, 4):
        poses = [poses]
    targets = [as_pose(p).matrix() for p in poses]
    if not targets:
        raise InputError("solve_cartesian needs at least one pose")
    constraints = as_constraints(constraints)
    pointcloud, views = split_views(pointcloud)
    checker, info, failure = judged_world(
        arm, as_attached(attached), constraints, scene, pointcloud, start, start, options, views
    )
    if failure:
        return PlanResult.failure(
            "invalid_start", failure[1], arm.joint_names, {"total": time.perf_counter() - t0}, info
        )
    parts, reason = [], ""
    total = sum(float(np.linalg.norm(b[:3, 3] - a[:3, 3])) for a, b in zip([arm.frame_pose(start)] + targets, targets))
    done, q = 0.0, start
    for T in targets:
        T_from = arm.frame_pose(q)
        Q, complete, why = track_line(arm, q, T_from, T, checker.valid, settings)
        if complete and len(Q) == 1:  # already there
            continue
        while len(Q) >= 2:
            part, failed = line_part(arm, checker, Q, T_from, T, constraints, settings, options.timing)
            if part is not None:
                break
            why = why if not complete else f"the certificate: {failed}"
            Q = Q[: max(1, (len(Q) * 3) // 4)]  # certify what can be: a shorter part of the line
            complete = False
        else:
            part = None
            reason = why
        if part is None:
            reason = reason or "the first step of the line could not be tracked"
            break
        parts.append(part)
        done += float(np.linalg.norm(arm.frame_pose(part.q[-1])[:3, 3] - T_from[:3, 3]))
        q = part.q[-1]
        if not complete:
            reason = reason or f"the line could be tracked only part of the way: then {why}"
            break
    whole = not reason
    info["fraction"] = 1.0 if whole else min(done / total, 1.0) if total > 0 else 0.0
    info["line_deviation"] = [p.deviation for p in parts]
    return _combined(arm, parts, info, t0, reason, whole)


def _combined(arm, parts: list[LinePart], info: dict, t0: float, reason: str, success: bool) -> PlanResult:
    """One ``PlanResult`` of consecutive certified parts (each at rest at its ends)."""
    timings = {"total": time.perf_counter() - t0}
    if not parts:
        return PlanResult.failure("partial", reason, arm.joint_names, timings, info)
    q = np.vstack([parts[0].q] + [p.q[1:] for p in parts[1:]])
    trajectory = concatenate([p.trajectory for p in parts])
    t_way, offset = [], 0.0
    for i, p in enumerate(parts):
        t_way.append(p.trajectory.waypoint_times[(1 if i else 0) :] + offset)
        offset += p.trajectory.duration
    return PlanResult(
        success=success,
        status="success" if success else "partial",
        q=q,
        t=np.concatenate(t_way),
        joint_names=arm.joint_names,
        min_clearance=float(min(p.min_clearance for p in parts)),
        cost=path_cost(arm, q),
        timings=timings,
        message="exact-verified; straight within the line's tolerances" if success else reason,
        info=info,
        trajectory=trajectory,
    )


def concatenate(parts: list[Trajectory]) -> Trajectory:
    """Trajectories one after the other (each ends at rest where the next starts), times shifted."""
    t, q, qd, qdd, qddd, way, offset = [], [], [], [], [], [], 0.0
    for i, p in enumerate(parts):
        first = 1 if i else 0
        t.append(p.t[first:] + offset)
        for out, values in ((q, p.q), (qd, p.qd), (qdd, p.qdd), (qddd, p.qddd)):
            out.append(values[first:])
        way.append(p.waypoint_times[first:] + offset)
        offset += p.duration
    kinds = sorted({p.kind for p in parts})
    info = dict(parts[0].info) if parts else {}
    info["trajectory"] = kinds[0] if len(kinds) == 1 else "mixed"
    info["duration_s"] = offset
    info["parts"] = len(parts)
    return Trajectory(
        np.concatenate(t),
        np.vstack(q),
        np.vstack(qd),
        np.vstack(qdd),
        np.vstack(qddd),
        info["trajectory"],
        np.concatenate(way),
        info,
        np.vstack(q),
    )


def solve_with_lines(
    start,
    goal,
    pointcloud=None,
    *,
    robot="panda",
    scene=None,
    options=None,
    attached=(),
    constraints=(),
    approach=None,
    retreat=None,
) -> PlanResult:
    """``solve`` whose first part is ``retreat`` and/or last part ``approach``: straight tool lines (certified as
    in ``solve_cartesian``) joined by an ordinary plan between their far ends."""
    from ..learned.model import CollisionModel, shared_model
    from ..world.scene import as_scene
    from .solver import PlanOptions, as_attached, solve

    t0 = time.perf_counter()
    settings = CartesianSettings()
    for name, move in (("approach", approach), ("retreat", retreat)):
        wanted = Approach if name == "approach" else Retreat
        if move is not None and not isinstance(move, wanted):
            raise InputError(f"{name} must be a planner.{wanted.__name__} or None; got {type(move).__name__}")
    options = options or PlanOptions()
    model = robot if isinstance(robot, CollisionModel) else shared_model(robot)
    arm = model.robot
    start = validate.configuration(start, arm.n, "start")
    scene = as_scene(scene)
    given, (pointcloud, views) = pointcloud, split_views(pointcloud)  # the middle plan gets the views as given
    q_goal = _joint_q(model, goal, start, pointcloud, scene)
    if q_goal is None:
        return PlanResult.failure("ik_failed", "no verified IK solution for the goal pose", arm.joint_names)
    attached, constraints = as_attached(attached), as_constraints(constraints)
    checker, info, failure = judged_world(arm, attached, constraints, scene, pointcloud, start, q_goal, options, views)
    if failure:
        return PlanResult.failure(*failure, arm.joint_names, {"total": time.perf_counter() - t0}, info)

    def failed(message: str) -> PlanResult:
        return PlanResult.failure(
            "verification_failed", message, arm.joint_names, {"total": time.perf_counter() - t0}, info
        )

    parts: list = []
    a, b = start, q_goal
    if retreat is not None:
        T = arm.frame_pose(start)
        T_out = T.copy()
        T_out[:3, 3] += retreat.offset(T)
        Q, complete, why = track_line(arm, start, T, T_out, checker.valid, settings)
        part, reason = line_part(arm, checker, Q, T, T_out, constraints, settings, options.timing)
        if part is None or not complete:
            return failed(f"retreat: {reason or why}")
        parts.append(("retreat", part))
        a = part.q[-1]
    tail = None
    if approach is not None:
        T = arm.frame_pose(q_goal)
        T_pre = T.copy()
        T_pre[:3, 3] -= approach.offset(T)
        back, complete, why = track_line(arm, q_goal, T, T_pre, checker.valid, settings)
        if not complete:
            return failed(f"approach: the line into the goal could not be tracked: {why}")
        part, reason = line_part(arm, checker, back[::-1], T_pre, T, constraints, settings, options.timing)
        if part is None:
            return failed(f"approach: {reason}")
        tail = ("approach", part)
        b = part.q[0]
    middle = solve(a, b, given, robot=model, scene=scene, options=options, attached=attached, constraints=constraints)
    info.update({f"middle_{k}": v for k, v in middle.info.items() if k in ("source", "seeds", "solves", "task_check")})
    if not middle.success:
        middle.info.update(info)
        return middle
    pieces = [p for _, p in parts]
    pieces.append(LinePart(middle.q, middle.trajectory, middle.min_clearance, 1.0))
    if tail is not None:
        pieces.append(tail[1])
    info["stages"] = [name for name, _ in parts] + ["plan"] + (["approach"] if tail else [])
    info["line_deviation"] = [p.deviation for p in pieces if p.deviation]
    result = _combined(arm, pieces, info, t0, "", True)
    result.timings.update({f"plan_{k}": v for k, v in middle.timings.items()})
    return result
