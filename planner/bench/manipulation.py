"""``planner bench manipulation``: pick and place on MotionBenchMaker problems, stage by stage.

The sequence (``pick_and_place``), each stage one public call, on every problem with a valid grasp goal:

1. approach: ``solve(start, q_grasp, approach=Approach(d, axis))``, the target still an obstacle;
2. grasp and attach: ``attach_from_scene(scene, target, q_grasp)``: the target (the obstacle nearest the tool point
   at the grasp) leaves the world and is held; the obstacles it touches at the grasp (MBM sinks its cans up to 1 cm
   into their boards) are its support, which it may touch during the lift only (MoveIt's allowed collision
   matrix), nothing else at any time;
3. lift: ``solve_cartesian`` straight up by the sink depth + ``LIFT`` m, then retreat: straight back along the
   approach axis by d (the held object may touch nothing);
4. carry: ``solve(..., attached=[held], constraints=[Orientation(object axis, world z, UPRIGHT)])`` to above the
   place pose;
5. place: ``solve_cartesian`` in along the approach axis, then straight down to the place pose;
6. detach: the object joins the world at its place pose; 7. retreat: straight back along the approach axis by d.

Fixed rules: the approach axis is the first of tool +z, world -z, tool +-x, tool +-y along which the line of
``APPROACHES`` m (8, else 5, else 3 cm) out of the grasp is free and trackable (from a cloud, first those the
cloud's certificate passes); where the approach stage's certificate refuses that line, the next one is tried, up to
``APPROACH_TRIES`` (every try's time counts); the place pose is the object's
start pose moved 0.20, 0.15 or 0.25 m (in that order) along world +-x, +-y or a diagonal, standing on the top of the
obstacle under it 1 mm above it, at least 5 mm from every other obstacle, with a verified IK solution at which the
held object is clear, and free lines in and down (every straight move chosen certified as the stage will be).
Sources: the primitives, and the workspace depth rig's views of the scene (``bench.cloud.rig_views``; the target's
points within 5 mm of it, or within the certificate radius r + 2 mm, removed at the attach, samples of it added at
the place). Every stage's executed trajectory is judged at every 100 Hz sample by the exact geometry with
the object attached, against the true primitives. Side by side: the same sequence with the object ignored while
carried (no ``attached``, no constraint), judged the same way, and the carry without the constraint (its time).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import replace

import numpy as np

from .. import parallel
from ..learned.model import shared_model
from ..planning.cartesian import Approach, CartesianSettings, solve_cartesian, track_line
from ..planning.constraints import Orientation
from ..planning.ik import IKSettings, forget_solutions, ik
from ..planning.solver import PlanOptions, holding, solve
from ..planning.verify import PathChecker
from ..world.attached import attach_from_scene
from ..world.cloud import estimate_radius, forget_clouds
from ..world.collision import SceneCollision
from ..world.scene import Problem, Scene, load_mbm_family, mbm_families
from ..world.surface import split_views
from .common import machine
from .generate import GENERATED_PREFIX, generated_by_family

RETREATS = (0.2, 0.15, 0.1)  # m: the retreat out of the grasp and the line into the place, longest free first
APPROACHES = (0.08, 0.05, 0.03)  # m: the straight approach into the grasp (and out of the place), longest first
APPROACH_TRIES = 3  # approaches of the rule tried in turn while the stage's certificate refuses the line itself
LIFTS = (0.03, 0.02, 0.01, 0.005)  # m above the object's start (beyond the depth it sits in its support), in order
LIFT_ENOUGH = 0.002  # m: a lift cut short (a joint limit, a shelf above) still counts once the object is this far
# above its support: the retreat that follows is certified clear of it
UPRIGHT = np.radians(10.0)  # rad: the carry's orientation tolerance
PLACE_GAP = 0.001  # m: the placed object's bottom above its support
PLACE_SHIFTS = (0.20, 0.15, 0.25, 0.175, 0.225)  # m from the object's start, in this order
PLACE_SHIFTS_NEAR = (0.10, 0.125)  # m: tried only where none of those has a place (a cage leaves little room)
REACH = 0.95  # m from the shoulder (the Panda's second joint): place tool points farther are not tried
PLACE_ROOM = 0.1  # m: candidates with at least this much room around the object rank equal (then in the order above)
PLACE_ANGLES = np.radians([0, 90, 180, 270, 45, 135, 225, 315, 22.5, 112.5, 202.5, 292.5, 67.5, 157.5, 247.5, 337.5])
PLACE_YAWS = np.radians([0.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0])  # the object turned about its vertical axis
LINE_CANDIDATES = 40  # place candidates tried with a straight tool line from where the carry starts
IK_CANDIDATES = 21  # place candidates that may ask collision-aware IK when no straight tool line reaches one
SOURCES = ("primitives", "rig")
TARGET_POINTS = 0.005  # m: cloud points this close to the target (or inside it) are its own, removed at the attach,
TARGET_BEYOND_RADIUS = 0.002  # and those within the cloud's certificate radius r + this: the lift out of a board starts
# certifiable (a held can sunk in its board kept 5.0 mm to the board's points with r = 5.0 mm and could not lift)
TUNED_ON = 4  # the rules above were chosen on MBM problems 0001-0004 of every family; the rest are held out
STAGES = ("approach", "lift", "retreat", "carry", "place", "release")


def grasp_target(problem: Problem, robot) -> str:
    """The obstacle whose centre is nearest the tool point at the grasp goal (MBM names its target in none of its
    files: bookshelf goals grasp Can2-Can9 as often as Can1)."""
    p = robot.frame_pose(problem.goal)[:3, 3]
    return min(problem.scene.obstacles, key=lambda o: np.linalg.norm(o.pose[:3, 3] - p)).name


def _vertices(obstacle) -> np.ndarray:
    return np.asarray(obstacle.mesh().vertices)


def _support_top(obstacles, target) -> tuple[object | None, float]:
    """(the obstacle under the target, the height of its top): the highest top below the target's bottom + 1.5 cm
    whose footprint holds the target's centre."""
    bottom, centre = _vertices(target)[:, 2].min(), target.pose[:3, 3]
    best, top = None, -np.inf
    for o in obstacles:
        V = _vertices(o)
        lo, hi = V.min(0), V.max(0)
        if lo[0] <= centre[0] <= hi[0] and lo[1] <= centre[1] <= hi[1] and top < hi[2] <= bottom + 0.015:
            best, top = o, hi[2]
    return best, top


def _free_line(arm, checker, q, T, offset, settings) -> np.ndarray | None:
    """The configurations of a straight tool move by ``offset`` (3,) m from q (tool pose T), if trackable and
    certified by ``checker`` as a polyline (what ``solve_cartesian`` will ask of it: a line that only passes the
    state checks failed the cloud's certificate by hundredths of a millimetre beside box walls)."""
    T_to = T.copy()
    T_to[:3, 3] += offset
    Q, complete, _ = track_line(arm, q, T, T_to, checker.valid, settings)
    return Q if complete and checker.verify(Q).ok else None


def approach_axis(arm, checker, q_grasp, certifier=None) -> tuple[Approach, np.ndarray] | None:
    """The approach (``Approach``) by the rule of the module docstring and its world direction (3,), or None: the
    first of ``approach_axes``."""
    return next(approach_axes(arm, checker, q_grasp, certifier), None)


def approach_axes(arm, checker, q_grasp, certifier=None):
    """The approaches by the rule of the module docstring, in its order, each with its world direction (3,): a
    generator, so each line is tracked and checked only when asked for. ``certifier``: from a cloud, the cloud's
    certificate (``_CloudMargin``): the free lines it passes too come first (the rig's approaches failed the stage's
    certificate by hundredths of a millimetre beside boards), then the other free ones (the stage's certificate, with
    its endpoint allowances, passes lines this one refuses)."""
    T = arm.frame_pose(q_grasp)
    settings = CartesianSettings()
    candidates = [((0, 0, 1), "tool"), ((0, 0, -1), "world")]
    candidates += [(tuple(s * e), "tool") for e in np.eye(3)[:2] for s in (1, -1)]
    refused = []
    for distance in APPROACHES:
        for axis, frame in candidates:
            move = Approach(distance, axis, frame)
            Q = _free_line(arm, checker, q_grasp, T, -move.offset(T), settings)
            if Q is None:
                continue
            found = move, move.offset(T) / distance
            if certifier is None or certifier.verify(Q[::-1]).ok:
                yield found
            else:
                refused.append(found)
    yield from refused


def lift_height(arm, lifting, carrying, q_grasp, sink: float, back: np.ndarray) -> float:
    """The lift (m) by the rule: the first of sink + 3, 2, 1, 0.5 cm whose straight line up (the support allowed,
    ``lifting``) and then back by ``back`` (3,) (``carrying``) are free and trackable; else the first with any
    retreat (``retreat_move``); else as high as the line up goes less 1 mm, if that is 2 mm clear of the support;
    else sink + 3 cm (the certified lift then says how far it got)."""
    T = arm.frame_pose(q_grasp)
    settings = CartesianSettings()
    for straight_back in (True, False):  # a lift from which the object backs straight out first, any retreat after
        for extra in LIFTS:
            up = _free_line(arm, lifting, q_grasp, T, np.array([0.0, 0.0, sink + extra]), settings)
            if up is None:
                continue
            if straight_back and _free_line(arm, carrying, up[-1], arm.frame_pose(up[-1]), back, settings) is not None:
                return sink + extra
            if not straight_back and retreat_move(arm, carrying, up[-1], back, settings) is not None:
                return sink + extra
    # none: as high as the line up goes (a shelf above, a joint limit), less 1 mm, if that clears the support
    T_top = T.copy()
    T_top[2, 3] += sink + LIFTS[0]
    Q, _, _ = track_line(arm, q_grasp, T, T_top, lifting.valid, settings)
    rise = arm.frame_pose(Q[-1])[2, 3] - T[2, 3] - 0.001
    if rise >= sink + LIFT_ENOUGH:
        up = _free_line(arm, lifting, q_grasp, T, np.array([0.0, 0.0, rise]), settings)
        if up is not None and retreat_move(arm, carrying, up[-1], back, settings) is not None:
            return rise
    return sink + LIFTS[0]


def retreat_move(arm, checker, q, back: np.ndarray, settings) -> np.ndarray | None:
    """The retreat's displacement (3,) by the rule: along ``back`` (the approach, reversed) as far as ``RETREATS`` allow
    (out of a shelf bay, not only out of the grasp), at least ``back``'s length; else the first free one of that length
    up (world +z) or along the tool's -z, +-x, +-y that does not go down; None if none is free."""
    T = arm.frame_pose(q)
    length = float(np.linalg.norm(back))
    unit = back / max(length, 1e-12)
    options = [unit * extra for extra in RETREATS if extra > length] + [back, np.array([0.0, 0.0, length])]
    options += [length * s * T[:3, i] for i, s in ((2, -1), (0, 1), (0, -1), (1, 1), (1, -1))]
    options = [m for m in options if m[2] >= -0.1 * length]  # never down: a held object is not lowered to get out
    for move in options:
        if _free_line(arm, checker, q, T, move, settings) is not None:
            return move
    return None


def _lines_in(arm, checker, q, forward: np.ndarray, lift: float, settings) -> np.ndarray | None:
    """The configuration at the end of the straight moves in by ``forward`` (3,) and down by ``lift``, if free."""
    into = _free_line(arm, checker, q, arm.frame_pose(q), forward, settings)
    if into is None:
        return None
    down = _free_line(arm, checker, into[-1], arm.frame_pose(into[-1]), np.array([0.0, 0.0, -lift]), settings)
    return None if down is None else down[-1]


def place_pose(
    model,
    held,
    world: list,
    target,
    q_grasp,
    q_from,
    direction,
    distance,
    lift,
    gap=PLACE_GAP,
    tally=None,
    lines=None,
    cloud=None,
    shifts=PLACE_SHIFTS,
):
    """(object pose (4, 4), q at the place, q above and out of it, in-direction (3,)) by the rule of the module
    docstring, or None. ``q_from``: where the carry starts; a place the tool reaches from it on a straight line is
    taken first. ``tally``: a dict that counts why candidates were turned down. ``lines``: what judges the straight
    moves' states (default the primitives; from a cloud, the cloud with a margin); ``cloud``: the cloud the release
    will see, less the placed object's samples (None: the primitives)."""
    tally = {} if tally is None else tally

    def no(why: str) -> None:
        tally[why] = tally.get(why, 0) + 1

    arm = model.robot
    rob = holding(arm, (held,))
    support, top = _support_top(world, target)
    if support is None:
        return None
    checker = PathChecker(rob, world)
    lines = checker if lines is None else lines
    others = [o for o in world if o is not support]
    T_tool_object = np.linalg.inv(arm.frame_pose(q_grasp)) @ target.pose
    half_height = target.pose[2, 3] - _vertices(target)[:, 2].min()
    settings = CartesianSettings()
    line_settings = CartesianSettings(step=0.02, angle_step=np.radians(5.0), jump=0.3)
    S = held.surface_samples(200)
    V = _vertices(support)
    shoulder = arm.frame_pose(np.zeros(arm.n), arm.bodies[2])[:3, 3]
    free = []  # (room, yaw, object pose, in-direction): over the support, clear of everything else
    for shift in shifts:
        for angle in PLACE_ANGLES:
            for yaw in PLACE_YAWS:
                c, s_ = np.cos(yaw), np.sin(yaw)
                Rz = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
                T_obj = target.pose.copy()
                T_obj[:3, :3] = Rz @ target.pose[:3, :3]  # turned about the vertical through the object
                T_obj[:2, 3] += shift * np.array([np.cos(angle), np.sin(angle)])
                T_obj[2, 3] = top + half_height + gap
                samples = S @ T_obj[:3, :3].T + T_obj[:3, 3]
                if np.any(samples[:, :2] < V.min(0)[:2]) or np.any(samples[:, :2] > V.max(0)[:2]):
                    continue  # not over the support's top
                room = Scene(others).signed_distance(samples).min() if others else np.inf
                tool = (T_obj @ np.linalg.inv(T_tool_object))[:3, 3]
                # 5 mm from everything else, and from a cloud as much more as the gap is: the descent is certified
                # against the cloud with its radius
                if (
                    room >= 0.005 + gap - PLACE_GAP and np.linalg.norm(tool - shoulder) <= REACH
                ):  # beyond reach: no IK anyway
                    free.append((-min(room, PLACE_ROOM), yaw, T_obj, Rz @ direction))
    free.sort(key=lambda c: (c[0], abs(c[1])))  # roomiest, least turned first
    # IK takes the turns in rotation: a grasp at a wrist limit (the generator's cage grasps) reaches no place unturned
    by_yaw = {yaw: [c for c in free if c[1] == yaw] for yaw in PLACE_YAWS}
    turns = [c for group in itertools.zip_longest(*by_yaw.values()) for c in group if c is not None]
    free = [(T, d) for *_, T, d in free]
    turns = [(T, d) for *_, T, d in turns]

    def released(T_obj, q_place, into) -> bool:
        """Whether the empty hand backs straight out of the placed object (the release's line) free and certified,
        against what the release stage will see (the primitives, or the cloud with the placed object's samples)."""
        placed = held.as_obstacle(T_obj)
        after = PathChecker(arm, [*world, placed]) if cloud is None else _CloudMargin(arm, with_samples(cloud, placed))
        return _free_line(arm, after, q_place, arm.frame_pose(q_place), -distance * into, settings) is not None

    for T_obj, into in free[:LINE_CANDIDATES]:  # from where the arm is: the tool's straight line, then in and down
        T_tool = T_obj @ np.linalg.inv(T_tool_object)
        T_above = T_tool.copy()
        T_above[:3, 3] += np.array([0.0, 0.0, lift]) - distance * into
        Q, complete, why = track_line(arm, q_from, arm.frame_pose(q_from), T_above, lines.valid, line_settings)
        if not complete:
            no(f"line from the carry's start: {why}")
        elif not checker.verify(Q).ok:  # certified as a polyline: the carry's tool-line seed will pass
            no("line from the carry's start: not certified")
        else:
            down = _lines_in(arm, lines, Q[-1], distance * into, lift, settings)
            if down is None:
                no("lines in and down")
            elif not released(T_obj, down, into):
                no("the release line")
            else:
                return T_obj, down, Q[-1], into
    for T_obj, into in turns[:IK_CANDIDATES]:  # else collision-aware IK at the place, and the lines up and out of it
        T_tool = T_obj @ np.linalg.inv(T_tool_object)
        for q in _place_configurations(model, T_tool, world, q_grasp, q_from, no):
            if not checker.valid(q):
                continue
            up = _free_line(arm, checker, q, T_tool, np.array([0, 0, lift]), settings)
            out = (
                None
                if up is None
                else _free_line(arm, checker, up[-1], arm.frame_pose(up[-1]), -distance * into, settings)
            )
            # the place stage tracks forward from above: that line, not only the one tracked back out, must be free
            down = None if out is None else _lines_in(arm, lines, out[-1], distance * into, lift, settings)
            if down is None:
                no("lines in and down (after IK)")
            elif released(T_obj, down, into):
                return T_obj, down, out[-1], into
            else:
                no("the release line")
    return None


def _place_configurations(model, T_tool, world, q_grasp, q_from, no):
    """Configurations with the tool at ``T_tool`` (4, 4), first choice first: where the grasp's configuration
    goes when its tool slides over to the place (joint-continuous with a known solution; in a cage the IK's
    seeds rarely thread the bars), then collision-aware IK's, nearest ``q_from`` first. A generator: the
    IK runs only when the slid configuration is turned down."""
    arm = model.robot
    Q, complete, _ = track_line(arm, q_grasp, arm.frame_pose(q_grasp), T_tool, lambda q: True, CartesianSettings())
    if complete:
        yield Q[-1]
    found = ik(model, T_tool, scene=Scene(world), start=q_from, settings=IKSettings(solutions=4))
    if not found.success:
        no("IK")
    yield from sorted(found.solutions, key=lambda q: float(np.abs(q - q_from).sum()))


class _CloudMargin:
    """A state check against what the planner sees: the primitives, or a cloud with its certificate's radius r as
    the margin (a straight move chosen on it can be certified from it)."""

    def __init__(self, robot, cloud, radius: float | None = None):
        points, views = split_views(cloud)  # (N, 3), or DepthViews (with arrays), as ``solve`` takes them
        self.radius = estimate_radius(points) if radius is None else radius
        # with the sensed surface, as the stages certify (``CloudSettings.surface``, on by default)
        surface = PlanOptions().cloud.surface
        self.checker = PathChecker(robot, None, points, cloud_radius=self.radius, surface=surface, views=views)

    def valid(self, q) -> bool:  # half of r: the certificate asks half an endpoint's clearance near it
        return self.checker.valid(q, 0.5 * self.radius)

    def verify(self, Q):
        """The cloud's certificate of the polyline Q (``PathChecker.verify``)."""
        return self.checker.verify(Q)


def _chooser(robot, world: list, cloud, radius: float | None = None):
    """How the lift and retreat are chosen: on the primitives, or on the cloud (``_CloudMargin``; ``radius``: its r,
    when the caller has it)."""
    return PathChecker(robot, world) if cloud is None else _CloudMargin(robot, cloud, radius)


def judge(robot, obstacles, trajectory, line=None, upright=None, cloud=None) -> dict:
    """The executed trajectory (its 100 Hz samples) checked by the exact geometry: contact of the robot and what it
    holds with the obstacles or itself, the object's upright error, the deviation from a straight line. With the
    ``cloud`` the planner saw: whether a contact is on a surface it saw (a cloud point within 1 cm of the contact)."""
    scene = SceneCollision(robot, obstacles)
    Q = trajectory.q
    clearance = np.array([scene.clearance(q) for q in Q])
    self_contact = any(robot.in_self_collision(q) for q in Q)
    out = {
        "contact": bool(clearance.min(initial=np.inf) <= 0 or self_contact),
        "depth_mm": float(max(0.0, -clearance.min(initial=np.inf)) * 1e3),
        "self_contact": bool(self_contact),
        "samples": len(Q),
    }
    if clearance.min(initial=np.inf) <= 0 and obstacles:
        point, index = scene.witness(Q[int(np.argmin(clearance))])
        out["contact_with"] = obstacles[index].name
        if cloud is not None and len(cloud):
            out["contact_seen"] = bool(np.linalg.norm(cloud - point, axis=1).min() < 0.01)
    arm = robot.unheld
    if upright is not None:
        axis = upright
        errors = [np.arccos(np.clip((arm.frame_pose(q)[:3, :3] @ axis)[2], -1, 1)) for q in Q]
        out["upright_error_deg"] = float(np.degrees(max(errors)))
    if line is not None:
        origin, direction, R0 = line
        dev_p, dev_r = 0.0, 0.0
        for q in Q:
            T = arm.frame_pose(q)
            off = T[:3, 3] - origin
            dev_p = max(dev_p, float(np.linalg.norm(off - np.dot(off, direction) * direction)))
            dev_r = max(dev_r, float(np.arccos(np.clip(0.5 * (np.trace(R0.T @ T[:3, :3]) - 1), -1, 1))))
        out["line_mm"], out["line_deg"] = dev_p * 1e3, float(np.degrees(dev_r))
    return out


def _line_of(arm, q_from, result):
    """(origin, direction, rotation) of the straight tool move from q_from to the end of ``result``'s path (None
    when it has none)."""
    if not len(result.q):
        return None
    Ta, Tb = arm.frame_pose(q_from), arm.frame_pose(result.q[-1])
    d = Tb[:3, 3] - Ta[:3, 3]
    return Ta[:3, 3], d / max(np.linalg.norm(d), 1e-12), Ta[:3, :3]


def pick_and_place(
    problem: Problem, source: str = "primitives", ignore_object: bool = False, seed: int = 0, options=None
) -> dict:
    """The whole sequence on one problem (module docstring): per stage success, status, time and the judge's
    verdict; ``ignore_object``: plan the held stages as if the hand were empty (what a user had before)."""
    from .cloud import flatten, rig_views

    model = shared_model(problem.robot)
    arm = model.robot
    forget_solutions()
    forget_clouds()  # each task from scratch; its stages share what they build from the same cloud, as a user's would
    world = list(problem.scene.obstacles)
    name = grasp_target(problem, arm)
    target = next(o for o in world if o.name == name)
    options = options or PlanOptions()
    cloud = views = None  # the points the planner is given, and the rig's DepthViews they are the valid pixels of
    if source == "rig":
        from ..world.cloud import robot_points

        views = _kept(rig_views(problem, seed), lambda points: ~robot_points(points, arm, problem.start, 0.02))
        cloud = flatten(views)
    out = {"problem": problem.name, "target": name, "source": source, "object_ignored": ignore_object, "stages": {}}
    stages = out["stages"]

    def plan_world(obstacles, given):
        return {"scene": Scene(obstacles)} if given is None else {"pointcloud": given}

    def record(stage, result, judged_robot, obstacles, seen=None, **judge_kw) -> bool:
        row = {"success": bool(result.success), "status": result.status, "time_s": float(result.timings["total"])}
        if result.trajectory is not None and len(result.q):
            row.update(judge(judged_robot, obstacles, result.trajectory, cloud=seen, **judge_kw))
            tilted = row.get("upright_error_deg", 0.0) > np.degrees(UPRIGHT) + 1e-9
            row["ok"] = bool(result.success and not row["contact"] and not tilted)
        else:
            row["ok"] = False
        row["message"] = result.message[:200]
        keys = ("source", "seeds", "solves", "iterations", "straight_line", "seed_projected", "last_failure")
        row["info"] = {k: result.info[k] for k in keys if k in result.info}
        row["timings"] = {k: float(v) for k, v in result.timings.items()}
        stages[stage] = row
        return row["success"]  # the sequence goes on where the planner claims success: the judge only records

    t_all = time.perf_counter()
    # 1. approach, the target still in the world
    chooser = PathChecker(arm, world)
    axes = approach_axes(arm, chooser, problem.goal, None if views is None else _CloudMargin(arm, views))
    spent, tried = 0.0, 0  # a line the stage's certificate refuses: the next approach of the rule, as a user would
    for found in itertools.islice(axes, APPROACH_TRIES):
        move, direction = found
        out["approach_axis"] = {"axis": move.axis.tolist(), "frame": move.frame, "distance": move.distance}
        r = solve(
            problem.start,
            problem.goal,
            views,
            robot=model,
            options=options,
            approach=move,
            **({"scene": Scene(world)} if cloud is None else {}),
        )
        spent, tried = spent + float(r.timings["total"]), tried + 1
        if r.success or not r.message.startswith("approach:"):  # done, or the plan to the line's start failed
            break
    if not tried:
        out["failed_at"], out["why"] = "approach", "no free straight approach into the grasp"
        return _done(out, t_all)
    r.timings["total"] = spent  # every try counts in the stage's time
    ok = record("approach", r, arm, world, cloud)
    stages["approach"]["tries"] = tried
    if not ok:
        return _done(out, t_all, "approach")
    q_grasp = problem.goal
    # 2. grasp + attach: the target leaves the world
    held, rest = attach_from_scene(Scene(world), name, q_grasp, robot=arm)
    world_rest = list(rest.obstacles)
    cloud_rest = views_rest = None
    if views is not None:
        own = max(TARGET_POINTS, estimate_radius(cloud) + TARGET_BEYOND_RADIUS)
        views_rest = _kept(views, lambda points: target.signed_distance(points) > own)
        cloud_rest = flatten(views_rest)
        # the cloud holds no robot point (filtered at the capture): no stage filters it again, which would also
        # blind it to the support beside the held object
        options = replace(options, cloud=replace(options.cloud, self_filter=False))
    lifting = () if ignore_object else (held,)
    _, top = _support_top(world_rest, target)
    sink = max(0.0, top - _vertices(target)[:, 2].min()) if np.isfinite(top) else 0.0
    clean = replace(held, allowed_obstacles=())
    radius_rest = None if cloud_rest is None else estimate_radius(cloud_rest)  # r of what every later stage sees
    lifting_check, carrying_check = (
        _chooser(holding(arm, (h,)), world_rest, views_rest, radius_rest) for h in (held, clean)
    )
    lift = lift_height(arm, lifting_check, carrying_check, q_grasp, sink, -move.distance * direction)
    out["sink_mm"], out["lift_mm"] = sink * 1e3, lift * 1e3
    # 3. lift (support contact allowed), then retreat out along the approach axis
    T = arm.frame_pose(q_grasp)
    T_up = T.copy()
    T_up[2, 3] += lift
    r = solve_cartesian(
        q_grasp, [T_up], robot=model, attached=lifting, options=options, **plan_world(world_rest, views_rest)
    )
    if r.status == "partial" and len(r.q):  # a joint limit on the way up: enough once the object is clear by 1 cm
        rise = arm.frame_pose(r.q[-1])[2, 3] - T[2, 3]
        if rise >= sink + LIFT_ENOUGH:
            r.success, r.status = True, "success"
            r.message = f"lifted {rise * 1e3:.1f} mm of {lift * 1e3:.1f} (a joint limit): clear of the support"
    judge_held = holding(arm, (held,))  # the lift's judge allows the support, as the plan does
    if not record("lift", r, judge_held, world_rest, cloud_rest, line=_line_of(arm, q_grasp, r)):
        return _done(out, t_all, "lift")
    carried = () if ignore_object else (clean,)
    holding_robot = holding(arm, (clean,))
    q = r.q[-1]
    T_out = arm.frame_pose(q)
    away = retreat_move(arm, carrying_check, q, -move.distance * direction, CartesianSettings())
    T_out[:3, 3] += -move.distance * direction if away is None else away
    out["retreat_move_m"] = None if away is None else away.tolist()
    out_len = move.distance if away is None or abs(np.dot(away, direction)) < 1e-9 else float(np.linalg.norm(away))
    r = solve_cartesian(
        q, [T_out], robot=model, attached=carried, options=options, **plan_world(world_rest, views_rest)
    )
    if not record("retreat", r, holding_robot, world_rest, cloud_rest, line=_line_of(arm, q, r)):
        return _done(out, t_all, "retreat")
    q_carry = r.q[-1]
    # 4. carry, upright, to above the place pose
    t0 = time.perf_counter()
    gap = PLACE_GAP
    if cloud_rest is not None:  # released where the cloud's certificate holds: r above the seen support, and 2 mm
        gap = radius_rest + 0.002
    out["place_gap_mm"] = gap * 1e3
    tally = out["place_refused"] = {}
    placed = None
    lengths = sorted({out_len, move.distance}, reverse=True)  # in as far as the pick came out, else the approach
    for shifts, length in itertools.product((PLACE_SHIFTS, PLACE_SHIFTS_NEAR), lengths):
        placed = place_pose(
            model,
            clean,
            world_rest,
            target,
            q_grasp,
            q_carry,
            direction,
            length,
            lift,
            gap,
            tally,
            carrying_check,
            views_rest,
            shifts,
        )
        if placed is not None:
            out["place_line_m"] = length
            break
    out["place_choice_s"] = time.perf_counter() - t0
    if placed is None:
        out["failed_at"], out["why"] = "carry", "no place pose by the rule"
        return _done(out, t_all)
    T_obj, q_place, q_above, into = placed
    out["place_shift_m"] = float(np.linalg.norm(T_obj[:2, 3] - target.pose[:2, 3]))
    axis_tool = arm.frame_pose(q_grasp)[:3, :3].T @ target.pose[:3, 2]
    upright = () if ignore_object else (Orientation(axis_tool, (0, 0, 1), UPRIGHT, name="upright"),)
    out["carry_endpoints"] = [q_carry.tolist(), q_above.tolist()]
    r = solve(
        q_carry,
        q_above,
        views_rest,
        robot=model,
        options=options,
        attached=carried,
        constraints=upright,
        **({"scene": Scene(world_rest)} if cloud_rest is None else {}),
    )
    ok = record("carry", r, holding_robot, world_rest, cloud_rest, upright=axis_tool)
    if not ignore_object and source == "primitives":  # the same stage without the constraint: what it costs
        free = solve(q_carry, q_above, robot=model, options=options, attached=carried, scene=Scene(world_rest))
        stages["carry"]["unconstrained_time_s"] = float(free.timings["total"])
        stages["carry"]["unconstrained_success"] = bool(free.success)
    if not ok:
        return _done(out, t_all, "carry")
    # 5. place: in along the approach axis, then down
    T_place = arm.frame_pose(q_place)
    T_in = T_place.copy()
    T_in[2, 3] += lift
    r = solve_cartesian(
        q_above, [T_in, T_place], robot=model, attached=carried, options=options, **plan_world(world_rest, views_rest)
    )
    if not record("place", r, holding_robot, world_rest, cloud_rest):
        return _done(out, t_all, "place")
    q_placed = r.q[-1]
    # 6. detach: the object stands at its place pose; 7. retreat out of it
    obj = clean.as_obstacle(T_obj)
    world_after = world_rest + [obj]
    cloud_after = given_after = None
    if views_rest is not None:
        given_after = with_samples(views_rest, obj, seed)
        cloud_after = flatten(given_after)
    T_back = arm.frame_pose(q_placed)
    T_back[:3, 3] -= out["place_line_m"] * into
    r = solve_cartesian(q_placed, [T_back], robot=model, options=options, **plan_world(world_after, given_after))
    record("release", r, arm, world_after, cloud_after, line=_line_of(arm, q_placed, r))
    return _done(out, t_all, None if stages["release"]["ok"] else "release")


def _kept(views: list, keep) -> list:
    """The views with only the pixels whose points ``keep`` (N, 3) -> (N,) bool keeps; a view left with none goes."""
    masks = [keep(v.flat()) for v in views]
    return [v.keep(m) for v, m in zip(views, masks) if m.any()]


def with_samples(views: list, obstacle, seed: int = 0) -> list:
    """The rig's views and a placed object's surface on a grid of 20,000 points/m^2 (what a rig would see of it), as
    ``solve`` takes them: the views, then the samples (N, 3)."""
    from ..world.scene import surface_area

    grid = obstacle.sample_surface(int(20000 * surface_area(obstacle)), np.random.default_rng(seed), "grid")
    return [*views, grid]


def _done(out: dict, t_all: float, failed: str | None = None) -> dict:
    if failed is not None:
        out["failed_at"] = failed
    out["success"] = "failed_at" not in out and all(s["ok"] for s in out["stages"].values())
    out["time_s"] = float(sum(s["time_s"] for s in out["stages"].values()))
    out["wall_s"] = time.perf_counter() - t_all
    return out


def _task(problem: Problem, source: str, ignore: bool) -> dict:
    import torch

    torch.set_num_threads(1)
    return pick_and_place(problem, source, ignore)


def _valid_goal(problem: Problem) -> bool:
    robot = shared_model(problem.robot).robot
    g = problem.goal
    return bool(
        np.all((g >= robot.limit_lower) & (g <= robot.limit_upper))
        and not robot.in_self_collision(g)
        and problem.scene.clearance(robot, g) > 0
    )


def summarise(rows: list[dict]) -> dict:
    """Per family and overall: whole-task and per-stage success, contacts among successes, worst upright and line
    errors, median times."""

    def stats(sel: list[dict]) -> dict:
        if not sel:
            return {}
        out = {"problems": len(sel), "task_success": float(np.mean([r["success"] for r in sel]))}
        ok = [r for r in sel if r["success"]]
        claimed = [r for r in sel if "failed_at" not in r or all(st["success"] for st in r["stages"].values())]
        claimed = [
            r for r in claimed if len(r["stages"]) == len(STAGES) and all(st["success"] for st in r["stages"].values())
        ]
        out["no_place_by_rule"] = int(sum(r.get("why") == "no place pose by the rule" for r in sel))
        out["no_approach_by_rule"] = int(sum(r.get("why") == "no free straight approach into the grasp" for r in sel))
        defined = len(sel) - out["no_place_by_rule"] - out["no_approach_by_rule"]
        out["task_success_where_defined"] = float(sum(r["success"] for r in sel) / defined) if defined else None
        out["claimed_success"] = len(claimed)  # every stage's planner said success
        out["claimed_but_wrong"] = int(sum(not r["success"] for r in claimed))  # ... and the judge disagrees
        out["contacts_among_successes"] = int(sum(any(s.get("contact") for s in r["stages"].values()) for r in ok))
        touched = [s for r in sel for s in r["stages"].values() if s.get("success") and s.get("contact")]
        out["claimed_stage_contacts"] = len(touched)  # stages the planner certified that touch the true world
        out["claimed_stage_contacts_seen"] = int(sum(s.get("contact_seen", True) for s in touched))  # ... seen
        out["task_time_median_s"] = float(np.median([r["time_s"] for r in ok])) if ok else None
        for stage in STAGES:
            reached = [r["stages"][stage] for r in sel if stage in r["stages"]]
            attempted = len(reached) + sum(r.get("failed_at") == stage and stage not in r["stages"] for r in sel)
            if attempted:
                out[f"{stage}_success"] = float(sum(s["ok"] for s in reached) / attempted)
                out[f"{stage}_attempted"] = attempted
                times = [s["time_s"] for s in reached if s["ok"]]
                out[f"{stage}_time_median_s"] = float(np.median(times)) if times else None
        carries = [r["stages"]["carry"] for r in ok if "carry" in r["stages"]]
        if carries:
            out["upright_error_max_deg"] = float(max(c.get("upright_error_deg", 0.0) for c in carries))
            ratios = [c["time_s"] / c["unconstrained_time_s"] for c in carries if c.get("unconstrained_time_s")]
            if ratios:
                out["carry_time_ratio_median"] = float(np.median(ratios))
        lines = [s for r in ok for s in r["stages"].values() if "line_mm" in s]
        if lines:
            out["line_max_mm"] = float(max(s["line_mm"] for s in lines))
            out["line_max_deg"] = float(max(s["line_deg"] for s in lines))
        return out

    by_family = {}
    for r in rows:
        by_family.setdefault(r.get("family", r["problem"].split("/")[0]), []).append(r)
    shipped = [r for r in rows if not r.get("generated")]
    tuned = [r for r in shipped if int(r["problem"].split("/")[-1]) <= TUNED_ON]
    held_out = [r for r in shipped if int(r["problem"].split("/")[-1]) > TUNED_ON]
    out = {"families": {f: stats(v) for f, v in sorted(by_family.items())}, "all": stats(rows)}
    if shipped:
        out[f"tuned_on (0001-{TUNED_ON:04d})"] = stats(tuned)
        out[f"held_out (from {TUNED_ON + 1:04d})"] = stats(held_out)
    if len(shipped) < len(rows):
        out["held_out (generated)"] = stats([r for r in rows if r.get("generated")])
    return out


def bench_manipulation(
    per_family: int = 10,
    first: int = 0,
    sources: tuple[str, ...] = SOURCES,
    ignored: bool = True,
    families=None,
    generated: str | None = None,
) -> dict:
    """The sequence on problems ``first`` .. ``first + per_family - 1`` of every MBM family with a valid grasp goal
    (``per_family`` 0: none), and on the generated problems of ``generated`` (``F:N:SEED[,...]``,
    ``bench.generate``: held out), from every source, and (``ignored``) with the object ignored; one task per
    problem and variant."""
    problems, family_of = [], {}
    for family in families or mbm_families():
        for p in load_mbm_family_range(family, first, per_family):
            if _valid_goal(p):
                problems.append(p)
    for family, items in generated_by_family(generated) if generated else ():
        for p in items:
            family_of[p.name] = f"{GENERATED_PREFIX}{family}"
            problems.append(p)  # valid by construction (the generator's exact check)
    out = {"machine": machine(), "threads": 1, "first": first, "per_family": per_family, "rows": {}}
    out["generated"] = generated  # the spec: families, counts and the seed (used for nothing else)
    for source in sources:
        variants = [False, True] if ignored else [False]
        for ignore in variants:
            key = source + ("_object_ignored" if ignore else "")
            tasks = [(p, source, ignore) for p in problems]
            rows = parallel.current().map(_task, tasks, desc=f"bench manipulation {key}")
            for row in rows:
                if row["problem"] in family_of:
                    row["generated"], row["family"] = True, family_of[row["problem"]]
            out["rows"][key] = {"summary": summarise(rows), "problems": rows}
    return out


def load_mbm_family_range(family: str, first: int, count: int) -> list[Problem]:
    """Problems ``first`` .. ``first + count - 1`` (0-based, in file order: index 0 is 0001) of an MBM family."""
    from ..world.scene import mbm_root

    return load_mbm_family(mbm_root() / family)[first : first + count]


def markdown_table(out: dict) -> str:
    """Per family and source: whole-task and stage success, contacts, errors and times, as a Markdown table."""
    columns = ["source", "family", "problems", "task", "task (rule defined)", *STAGES, "contacts", "claimed but wrong"]
    columns += ["upright max"]
    columns += ["line max", "median task s", "carry / unconstrained"]
    lines = ["| " + " | ".join(columns) + " |", "|" + " --- |" * len(columns)]
    for key, block in out["rows"].items():
        summary = block["summary"]
        splits = [(k, v) for k, v in summary.items() if k.startswith(("tuned_on", "held_out"))]
        for family, row in [*summary["families"].items(), ("all", summary["all"]), *splits]:
            lines.append("| " + " | ".join([key, family, *_cells(row)]) + " |")
    return "\n".join(lines)


def _cells(row: dict) -> list[str]:
    """The table's cells of one summary row (``summarise``)."""

    def pct(name: str) -> str:
        v = row.get(name)
        return "-" if v is None else f"{100 * v:.0f} %"

    def num(name: str, fmt: str) -> str:
        v = row.get(name)
        return "-" if v is None else fmt.format(v)

    return [
        str(row.get("problems", 0)),
        pct("task_success"),
        pct("task_success_where_defined"),
        *[pct(f"{s}_success") for s in STAGES],
        str(row.get("contacts_among_successes", "-")),
        f"{row.get('claimed_but_wrong', '-')} of {row.get('claimed_success', '-')}"
        + (f" ({row['claimed_stage_contacts_seen']} seen)" if row.get("claimed_stage_contacts") else ""),
        num("upright_error_max_deg", "{:.1f} deg"),
        f"{num('line_max_mm', '{:.3f} mm')} / {num('line_max_deg', '{:.3f} deg')}",
        num("task_time_median_s", "{:.2f}"),
        num("carry_time_ratio_median", "{:.2f}"),
    ]
