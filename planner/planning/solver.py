"""``planner.solve``: seed (OMPL), optimise (IPOPT on the learned distance), verify (exact geometry)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from .. import validate
from ..cache import Cache
from ..errors import InputError
from ..learned.model import CollisionModel, shared_model, warn_if_no_selfcollision
from ..robot.held import with_held
from ..world.cloud import estimate_radius, filter_robot, point_tree, voxel_downsample, within_reach
from ..world.scene import Scene, as_scene, surface_area
from ..world.surface import split_views
from .cloudsettings import CloudSettings
from .constraints import as_constraints, check_path, project_path, task_function
from .held import HeldBodies
from .result import PlanResult, path_cost
from .seed import SeedSettings, plan_joint_path, resample, retreat
from .timing import Curve, TimingOptions, chord_bounds, curve_check, time_trajectory
from .trajopt import TrajectoryOptimiser, TrajOptSettings
from .verify import PathChecker, Verification

DENSE_RADIUS = 0.005  # m: a cloud whose r is at most this is dense (``cloud_ipopt``; why 5 mm: docs/tuning.md)
REACH_MARGIN = 0.1  # m: cloud points kept beyond the robot's reach (> r + every margin a check or repair uses)


@dataclass(frozen=True)
class PlanOptions:
    """Every setting of ``solve``: the seed, the optimiser, the cloud, the timing. Why each default: docs/tuning.md."""

    trajopt: TrajOptSettings = field(default_factory=TrajOptSettings)  # the optimiser (IPOPT on the learned rows)
    seed: SeedSettings = field(default_factory=SeedSettings)  # the OMPL seed
    cloud: CloudSettings = field(default_factory=CloudSettings)  # the cloud certificate, rows, seed and self filter
    seed_validity: str = "exact"  # "exact" (coal / libigl) or "learned" (D > seed_clearance)
    seed_clearance: float = 0.0  # m, extra clearance the seed's states must keep (learned validity)
    seed_attempts: int = 3  # new OMPL seeds after a failed seed or a failed optimisation
    retreat_first: bool = True  # an endpoint with < 2.5 cm of room is backed out first (``seed.retreat``) for OMPL
    seed_quick: float = 0.5  # s: OMPL between the endpoints themselves first, then from their retreats
    restart_range: float | None = 1.0  # rad: RRTConnect's extension in the restarts after the quick run failed
    refine_attempts: int = 4  # repairs after a failed verification: re-solves constrained where it failed
    fallback_to_seed: bool = True  # return the exact-verified seed path if optimisation cannot verify
    time_limit: float = 10.0  # s: no new seed or re-solve starts after this
    project_seed: bool = True  # with task constraints, each seed is projected onto their rows (``project_path``)
    tool_line_seed: bool = True  # held object or task constraint: the tool's straight line is the first seed tried
    timing: TimingOptions = field(default_factory=TimingOptions)  # the executed trajectory: spline, limits, rate

    def __post_init__(self):
        if self.seed_validity not in ("exact", "learned"):
            raise InputError(f"seed_validity must be 'exact' or 'learned'; got {self.seed_validity!r}")
        if not isinstance(self.cloud, CloudSettings):
            raise InputError(f"PlanOptions.cloud must be a planner.CloudSettings; got {type(self.cloud).__name__}")
        if self.restart_range is not None:
            validate.positive(self.restart_range, "restart_range", "rad")


def solve(
    start,
    goal,
    pointcloud=None,
    *,
    robot: str | CollisionModel = "panda",
    scene: Scene | None = None,
    options: PlanOptions | None = None,
    attached=(),
    constraints=(),
    approach=None,
    retreat=None,
) -> PlanResult:
    """Plan from start (n,) to goal around ``pointcloud`` and/or the primitives of ``scene``.

    ``attached``: ``planner.Attached`` objects held along the whole path (part of the robot in every check);
    ``constraints``: ``planner.constraints`` that hold along the whole path; ``approach`` / ``retreat``: a
    ``planner.Approach`` / ``planner.Retreat``: the last / first part of the motion a straight tool line
    (``planner.planning.cartesian``).

    ``goal``: a joint configuration (n,), a 4x4 world-from-tool transform, or a ``planner.Pose``; pose
    goals go through collision-aware IK and the solutions are planned to in order until one verifies.
    ``success`` is true only when the exact geometry certified the whole returned path.
    ``scene``: a ``Scene``, or a list of ``Obstacle`` (wrapped in one). ``pointcloud``: finite points within
    ``validate.WORKSPACE_BOUND_M`` of the base (``load_cloud`` drops sensor sentinels; here they raise), as (N, 3),
    or one ``planner.DepthView`` or a list of them (with (N, 3) arrays, if any): their valid pixels are the cloud,
    and the surface certificate uses their pixel grid instead of estimating the surface (``planner.world.surface``,
    the approach and retreat lines too; IK sees the points alone).
    """
    if approach is not None or retreat is not None:
        from .cartesian import solve_with_lines

        return solve_with_lines(
            start,
            goal,
            pointcloud,
            robot=robot,
            scene=scene,
            options=options,
            attached=attached,
            constraints=constraints,
            approach=approach,
            retreat=retreat,
        )
    pointcloud, views = split_views(pointcloud)
    scene = as_scene(scene)
    if pointcloud is not None:  # None stays None: IK then samples the scene's primitives
        pointcloud = validate.cloud(pointcloud, "pointcloud")
    if options is not None and not isinstance(options, PlanOptions):
        raise InputError(f"options must be a planner.PlanOptions or None; got {type(options).__name__}")
    options = options or PlanOptions()
    model = robot if isinstance(robot, CollisionModel) else shared_model(robot)
    warn_if_no_selfcollision(model)
    task = Task(as_attached(attached), as_constraints(constraints))
    from .ik import Pose, as_pose, ik

    if not (isinstance(goal, Pose) or _shape(goal) == (4, 4)):
        return _solve_joint(model, start, goal, pointcloud, scene, options, task, views)
    t_start = time.perf_counter()
    start = validate.configuration(start, model.robot.n, "start")
    found = ik(model, as_pose(goal), pointcloud, scene=scene, start=start)
    if not found.success:
        pos, rot = found.best_residual
        return PlanResult.failure(
            "ik_failed",
            f"no verified IK solution: best residual {pos * 1e3:.2f} mm, {rot:.4f} rad",
            model.robot.joint_names,
            timings={"ik": found.timings.get("total", 0.0), "total": time.perf_counter() - t_start},
        )
    result = None
    for i, q_goal in enumerate(found.solutions):
        result = _solve_joint(model, start, q_goal, pointcloud, scene, options, task, views)
        result.info["ik_solution"] = i
        if result.success:
            break
    result.timings["ik"] = found.timings.get("total", 0.0)
    result.timings["total"] = time.perf_counter() - t_start
    return result


def _shape(value) -> tuple[int, ...] | None:
    """``np.shape(value)``, or None for a ragged nesting (which the joint-goal check then reports)."""
    try:
        return np.shape(value)
    except ValueError:
        return None


@dataclass(frozen=True)
class Task:
    """What a solve carries and keeps besides the empty arm: held objects and task constraints."""

    attached: tuple = ()
    constraints: tuple = ()

    @property
    def held_or_constrained(self) -> bool:
        return bool(self.attached or self.constraints)


def as_attached(value) -> tuple:
    """``value`` (None, one ``Attached`` or a sequence of them) as a tuple; anything else an ``InputError``."""
    from ..world.attached import Attached

    if value is None:
        return ()
    if not isinstance(value, Attached) and not isinstance(value, (list, tuple)):
        raise InputError(f"attached must be a planner.Attached, a list of them or None; got {type(value).__name__}")
    items = (value,) if isinstance(value, Attached) else tuple(value)
    bad = [type(a).__name__ for a in items if not isinstance(a, Attached)]
    if bad:
        raise InputError(f"attached must be planner.Attached objects; got {bad}")
    return items


def _solve_joint(
    model: CollisionModel,
    start,
    goal,
    pointcloud,
    scene: Scene | None,
    options: PlanOptions,
    task: Task = Task(),
    views: tuple = (),
):
    """``solve`` for a joint-space goal: inputs checked, the cloud prepared, the endpoints judged, then up to
    ``seed_attempts`` seeds, each optimised and repaired (``_Attempts``). ``views``: the ``DepthView`` s the
    cloud's points came from, for the surface certificate."""
    t_start = time.perf_counter()
    rob = holding(model.robot, task.attached)  # the arm with what it holds: every exact check judges both
    start = validate.configuration(start, rob.n, "start")
    goal = rob.unwrap_goal(start, validate.configuration(goal, rob.n, "goal"))  # continuous joints: the short way
    cloud = validate.cloud(pointcloud, "pointcloud")
    info: dict = {"seeds": 0, "solves": 0, "iterations": 0, "exact_checks": 0}
    cloud, radius, learned_cloud, tree = prepare_cloud(rob, cloud, start, options, info)
    if scene is not None and len(scene.obstacles):
        samples = scene.pointcloud(options.cloud.scene_density, seed=options.seed.seed, method="grid")
        learned_cloud = np.vstack([learned_cloud, samples])
    obstacles = scene.obstacles if scene is not None else None
    surface = options.cloud.surface
    checker = PathChecker(rob, obstacles, cloud, cloud_radius=radius, cloud_tree=tree, surface=surface, views=views)
    if checker.surface_edge:
        info["surface_edge"] = checker.surface_edge
        info["surface"] = checker.surface_source
    attempts = _Attempts(model, checker, start, goal, learned_cloud, scene, options, radius, info, t_start, task)
    if task.attached:
        info["attached"] = [a.describe(model.robot) for a in task.attached]
    if task.constraints:
        info["constraints"] = [c.describe() for c in task.constraints]
    failure = endpoint_failure(rob, checker, start, goal, radius, info, task.constraints)
    return attempts.fail(*failure) if failure else attempts.run()


def cloud_ipopt(options: PlanOptions, radius: float) -> dict:
    """IPOPT's iterations per trust-region round and barrier against a cloud of radius r, as ``TrajOptSettings``
    fields: a dense cloud (r <= ``DENSE_RADIUS``) keeps the optimiser's own (its iterations at most 10), a sparse
    one gets 20 iterations and the adaptive barrier (``CloudSettings.max_iter`` says the iterations instead).
    Why the sparse cloud's 20 adaptive iterations: docs/tuning.md."""
    dense, own = radius <= DENSE_RADIUS, options.trajopt.max_iter
    max_iter = options.cloud.max_iter or (min(own, 10) if dense else max(own, 20))
    return {"max_iter": max_iter, "barrier": options.trajopt.barrier if dense else "adaptive"}


def endpoint_failure(
    robot, checker: PathChecker, start, goal, radius: float, info: dict, constraints: tuple = ()
) -> tuple[str, str] | None:
    """(status, message) when start or goal is outside the limits, in self-collision, touching an obstacle or
    outside a task constraint (each named); records their exact clearances (and which sit within the cloud
    radius) in ``info``."""
    for name, q in (("start", start), ("goal", goal)):
        for c in constraints:
            v, (lower, upper) = c.value(robot, q), c.bounds()
            if np.any(v < lower - 1e-9) or np.any(v > upper + 1e-9):
                return f"invalid_{name}", f"{name} violates {c.describe()}: value {np.round(v, 5).tolist()}"
        bad = np.flatnonzero((q < robot.limit_lower) | (q > robot.limit_upper))
        if bad.size:
            j = int(bad[0])
            limits = f"[{robot.lower[j]:.4f}, {robot.upper[j]:.4f}]"
            past = max(robot.limit_lower[j] - q[j], q[j] - robot.limit_upper[j])  # rad or m: 1e-12 shows as 0.0000
            return f"invalid_{name}", f"{name}[{j}] = {q[j]:.4f} is outside the joint limits {limits} by {past:.3g}"
        if robot.in_self_collision(q):
            pair = f": {touching_pair(robot, q, checker)}" if robot.held_count else ""
            return f"invalid_{name}", f"{name} is in self-collision{pair} (exact check)"
        c = checker.clearance(q)
        if c <= 0:
            pair = f": {touching_pair(robot, q, checker)}" if robot.held_count else ""
            return f"invalid_{name}", f"{name} touches an obstacle{pair} (exact clearance {c * 1e3:.2f} mm)"
        info[f"{name}_clearance"] = float(c)
        if checker.cloud is not None and c < radius:
            info.setdefault("endpoints_within_radius", []).append(name)
    return None


class _Attempts:
    """One ``solve``'s seeds, optimisations and repairs, with the state they share: timings, counts, the
    exact checks already made (a trajectory is checked once) and the first seed found (the fallback)."""

    def __init__(self, model, checker, start, goal, learned_cloud, scene, options, radius, info, t_start, task):
        self.model, self.robot, self.checker = model, model.robot, checker
        self.task = task
        self.held = HeldBodies(model, checker.robot) if task.attached else None
        self.start, self.goal, self.learned_cloud, self.scene = start, goal, learned_cloud, scene
        self.options, self.radius, self.info, self.t_start = options, radius, info, t_start
        self.timings = {"seed": 0.0, "optimise": 0.0, "verify": 0.0}
        self.checks: dict[bytes, Verification] = {}
        self.curves: dict[bytes, Curve | None] = {}  # the certified spline of each checked Q (None: stops)
        self.best_seed: np.ndarray | None = None
        self.retreats: tuple[np.ndarray, np.ndarray] | None = None  # (start, goal) backed out (``seed.retreat``)
        self.task_seed = False  # OMPL's states must meet the task constraints too (``ompl_valid``)
        self.task_rows: tuple | None = None  # the constraints' (row Function, lower, upper), built on first use

    def out_of_time(self) -> bool:
        return time.perf_counter() - self.t_start > self.options.time_limit

    def run(self) -> PlanResult:
        options = self.options
        for attempt in range(options.seed_attempts):
            if self.out_of_time():
                break
            raw = self.seed(attempt)
            if raw is None:
                continue
            self.best_seed = raw if self.best_seed is None else self.best_seed
            result = self.optimise_and_repair(raw)
            if result is not None:
                return result
        if self.best_seed is None:
            return self.fail("seed_failed", f"OMPL found no path in {options.seed_attempts} attempts")
        if options.fallback_to_seed:
            check = self.verify(self.best_seed)
            if check.ok:
                self.info["source"] = "seed"
                return self.succeed(self.best_seed, check)
        return self.fail(
            "verification_failed", self.info.get("last_failure", "no optimised path passed the exact check")
        )

    def valid(self, q: np.ndarray) -> bool:
        """The seed's state check: exact (the default) or the learned distance."""
        options, rob = self.options, self.robot
        if options.seed_validity == "learned":
            if rob.in_self_collision(q):
                return False
            cloud = self.learned_cloud
            return len(cloud) == 0 or float(self.model.distance(q, cloud).min()) > options.seed_clearance
        return self.checker.seed_valid(q)

    def ompl_valid(self, q: np.ndarray) -> bool:
        """OMPL's state check: ``valid``, and (``task_seed``) every task constraint within its bounds too. A free
        path projected onto the constraints ignores the obstacles: a carry's projected seed ran 3 cm into a table
        and no repair round pulled it out (10.6 s, then a second seed); constrained from the start, 3.8 s
        (table_under_pick, generated seed 0)."""
        if not self.valid(q):
            return False
        if not self.task_seed:
            return True
        if self.task_rows is None:  # the optimiser's bands (``rows``), tighter than the bounds: the spline has room
            self.task_rows = task_function(self.robot, self.task.constraints)
        fn, lower, upper = self.task_rows
        v = np.asarray(fn(q)).ravel()
        return not (np.any(v < lower) or np.any(v > upper))

    def seed(self, attempt: int) -> np.ndarray | None:
        """The straight line if it verifies (first attempt), else an OMPL path; None when OMPL found none."""
        options, t0 = self.options, time.perf_counter()
        # OMPL's states meet the task constraints, but for the second try: OMPL's free path projected onto them
        self.task_seed = bool(self.task.constraints) and attempt != 1
        straight = np.vstack([self.start, self.goal])
        tool_line = (
            self.tool_line() if attempt == 0 and options.tool_line_seed and self.task.held_or_constrained else None
        )
        if attempt == 0 and self.line_valid() and self.checker.verify(straight).ok and self._task_ok(straight):
            raw = straight
            self.info["straight_line"] = True
        elif tool_line is not None:
            raw = tool_line
            self.info["tool_line_seed"] = True
        else:
            seed_settings = replace(options.seed, seed=options.seed.seed + attempt)
            if self.checker.cloud is not None:
                seed_settings = replace(
                    seed_settings, resolution=options.cloud.seed_resolution, simplifier=options.cloud.seed_simplifier
                )
            quick = replace(seed_settings, time_limit=min(options.seed_quick, seed_settings.time_limit))
            raw, tried = None, False  # tried: the quick run between the retreated endpoints, which failed
            if options.retreat_first:  # an endpoint in a tight spot: plan from its way out, append the way out
                out_of_start, out_of_goal = self.retreated()
                if len(out_of_start) > 1 or len(out_of_goal) > 1:
                    raw = self.through_retreats(
                        plan_joint_path(self.robot, out_of_start[-1], out_of_goal[-1], self.ompl_valid, quick)
                    )
                    tried = raw is None
                    if raw is not None:
                        self.info["seed_from_retreat"] = True
            if raw is None:
                raw = plan_joint_path(self.robot, self.start, self.goal, self.ompl_valid, quick)
            if raw is None:  # a hard one: back the endpoints out of their tight spots (once per solve), plan between
                out_of_start, out_of_goal = self.retreated()
                same = len(out_of_start) == 1 and len(out_of_goal) == 1  # no way out: the quick run was this one
                raw = self.through_retreats(
                    self.restarts(out_of_start[-1], out_of_goal[-1], seed_settings, tried or same)
                )
        if raw is not None and self.task.constraints and options.project_seed:  # onto the rows, state by state
            projected = project_path(self.robot, self.task.constraints, raw)
            self.info["seed_projected"] = projected is not None
            raw = raw if projected is None else projected
        self.info["seeds"] += 1
        self.timings["seed"] += time.perf_counter() - t0
        return raw

    def tool_line(self) -> np.ndarray | None:
        """A seed for a held or constrained motion: the tool on the straight line from the start's pose to the
        goal's (orientation by slerp, ``cartesian.track``), then joint-space to the goal configuration (the arm's
        redundancy may end elsewhere), if the exact check passes it. A carry sideways in a shelf bay: OMPL took
        4 s with the object held (bookshelf_tall 0002), this line a few ms."""
        from .cartesian import CartesianSettings, track

        rob = self.robot
        settings = CartesianSettings(step=0.02, angle_step=np.radians(5.0), jump=0.3)
        T_a, T_b = rob.frame_pose(self.start), rob.frame_pose(self.goal)
        Q, complete, _ = track(rob, self.start, T_a, T_b, self.valid, settings, toward=self.goal)
        if not complete:
            return None
        Q = np.vstack([Q, self.goal]) if np.max(np.abs(Q[-1] - self.goal)) > 1e-9 else Q
        return Q if self.checker.verify(Q).ok and self._task_ok(Q) else None

    def _task_ok(self, Q: np.ndarray) -> bool:
        return check_path(self.robot, self.task.constraints, Q).ok

    def retreated(self) -> tuple[np.ndarray, np.ndarray]:
        """The start's and the goal's way out of a tight spot (``seed.retreat``), made once per solve."""
        if self.retreats is None:
            self.retreats = tuple(
                retreat(self.robot, q, self.valid, self.checker.clear_by) for q in (self.start, self.goal)
            )
        return self.retreats

    def through_retreats(self, between: np.ndarray | None) -> np.ndarray | None:
        """A path planned between the retreated endpoints, extended by the ways out (None stays None)."""
        if between is None:
            return None
        out_of_start, out_of_goal = self.retreats
        return np.vstack([out_of_start[:-1], between, out_of_goal[::-1][1:]])

    def line_valid(self) -> bool:
        """Whether the straight line's states at the seed's resolution are valid: a few boolean checks (under a
        millisecond) that spare most MotionBenchMaker problems the line's exact verification (15-25 ms)."""
        steps = int(np.ceil(np.max(np.abs(self.goal - self.start)) / self.options.seed.resolution))
        return all(self.valid(q) for q in np.linspace(self.start, self.goal, steps + 1))

    def restarts(self, a: np.ndarray, b: np.ndarray, settings: SeedSettings, tried: bool = False) -> np.ndarray | None:
        """OMPL from a to b in runs of doubling budgets (from ``seed_quick``), each with its own seed, until one
        finds a path or ``settings.time_limit`` is spent: RRTConnect's time to a path is heavy-tailed (the same
        bookshelf goal: 0.05, 3.5 and 8.9 s with three seeds), so short restarts beat one long run. ``tried``: the
        first run (``seed_quick`` with this seed) was made already and failed; it is not repeated."""
        budget, left, run = self.options.seed_quick, settings.time_limit, 0
        settings = replace(settings, range=self.options.restart_range)
        if tried:
            budget, left, run = 2.0 * budget, left - budget, 1
        while left > 1e-3 and not self.out_of_time():
            limit = min(budget, left)
            raw = plan_joint_path(
                self.robot, a, b, self.ompl_valid, replace(settings, time_limit=limit, seed=settings.seed + 7919 * run)
            )
            if raw is not None:
                return raw
            left, budget, run = left - limit, 2.0 * budget, run + 1
        return None

    def verify(self, Q: np.ndarray) -> Verification:
        """The exact check of Q as the robot will execute it, timed and counted; a trajectory is checked once.

        First the spline through Q (``timing.curve_check``); if it fails, the polyline Q itself, which the
        robot then follows stopping at every waypoint. A failure of both is the polyline's (for the repair)."""
        key = Q.tobytes()
        if key not in self.checks:
            t0 = time.perf_counter()
            polyline: list[Verification] = []  # the polyline's check, made once if the curve needs it

            def polyline_check() -> Verification:
                if not polyline:
                    polyline.append(self.checker.verify(Q, every_failure=True))
                return polyline[0]

            found = curve_check(self.checker.robot, Q, self.checker, self.options.timing, lambda: polyline_check().ok)
            spline_check, curve = found if found is not None else (None, None)
            if curve is not None:
                check = spline_check
                if polyline:  # a curve through more points passed after the polyline's check: count that one too
                    self.info["exact_checks"] += polyline[0].checks + polyline[0].self_checks
            else:
                check = polyline_check()
                if spline_check is not None:
                    self.info["exact_checks"] += spline_check.checks + spline_check.self_checks
                    if check.ok:
                        self.info["spline_rejected"] = spline_check.reason
            if check.ok and self.task.constraints:
                check, curve = self._task_check(Q, check, curve, polyline_check)
            self.checks[key], self.curves[key] = check, curve
            self.timings["verify"] += time.perf_counter() - t0
            self.info["exact_checks"] += check.checks + check.self_checks
        return self.checks[key]

    def _task_check(self, Q: np.ndarray, check: Verification, curve, polyline_check):
        """The task constraints along what the robot executes: the certified curve (each chord's joint bounds as
        margin), else the polyline Q stopping at every waypoint. A failure is a failed verification at the
        place in Q's waypoint units (for the repair)."""
        constraints = self.task.constraints

        def held(found, on: str) -> None:  # the constraints held: say how it was certified
            self.info["task_check"] = {"certified": found.certified, "worst": found.worst, "on": on}

        if curve is not None:
            found = check_path(self.robot, constraints, curve.polyline, chord_bounds(curve))
            if found.ok:
                held(found, "curve")
                return check, curve
            where = np.interp(found.position, np.arange(len(curve.s)), curve.s)
            position = float(np.interp(where, curve.knots, np.linspace(0, len(Q) - 1, len(curve.knots))))
            polyline = polyline_check()
            if polyline.ok:
                found = check_path(self.robot, constraints, Q)
                if found.ok:
                    held(found, "polyline")
                    return polyline, None
        else:
            found = check_path(self.robot, constraints, Q)
            if found.ok:
                held(found, "polyline")
                return check, curve
            position = found.position
        seg = int(min(np.floor(position), len(Q) - 2))
        failed = Verification(False, check.min_clearance, check.checks, check.self_checks, found.reason, seg, position)
        failed.positions = [position]
        return failed, None

    def trajopt_settings(self, raw: np.ndarray) -> TrajOptSettings:
        """The optimiser's settings for this seed: enough waypoints, and with a cloud the certificate's needs."""
        options = self.options
        settings = replace(options.trajopt, waypoints=waypoints_for(self.robot, raw, options.trajopt))
        if self.checker.cloud is None:
            return settings
        T = settings.waypoints  # near the endpoints the certificate's rho climbs to r within a few segments
        ends = tuple(t + f for t in (0, 1, T - 3, T - 2) for f in (0.25, 0.75))
        return replace(
            settings,
            clearance=max(settings.clearance, self.radius + options.cloud.clearance),
            ramp=max(settings.ramp, options.cloud.ramp),
            # the seed keeps no margin: without a floor at r the rows could never ask more than it had
            floor=None if settings.floor is None else max(settings.floor, self.radius + options.cloud.floor),
            # pushed away like a failed check's locations: within r of an endpoint the certificate is weakest
            # (rho climbs from half the endpoint's clearance), and a surface between sparse samples can pass
            # there; constrained at the ordinary eps, bookshelf_small 0004's 2k/m^2 path touched a shelf 4.5 mm
            extra_locations=settings.extra_locations + ends,
            **cloud_ipopt(options, self.radius),
        )

    def optimise_and_repair(self, raw: np.ndarray) -> PlanResult | None:
        """Optimise the seed; after a failed exact check, re-solve from the failed trajectory with the surface
        around each failure added and the failing places constrained. The first verified trajectory, or None."""
        options, info = self.options, self.info
        settings = self.trajopt_settings(raw)
        Q0 = resample(raw, settings.waypoints)
        previous: Verification | None = None  # the last failed check, to tell a repair that is getting nowhere
        for refine in range(options.refine_attempts + 1):
            if refine and self.out_of_time():
                break
            t0, verify_before = time.perf_counter(), self.timings["verify"]
            optimiser = TrajectoryOptimiser(
                self.model,
                self.start,
                self.goal,
                self.learned_cloud,
                settings,
                held=self.held,
                constraints=self.task.constraints,
            )
            result = optimiser.solve(Q0, accept=lambda Q: self.verify(Q).ok)
            self.timings["optimise"] += time.perf_counter() - t0 - (self.timings["verify"] - verify_before)
            info["solves"] += 1
            info["iterations"] += result.iterations
            info["active_pairs"] = result.active_pairs
            info["solver_status"] = result.status
            check = self.verify(result.q)
            if check.ok:
                info["source"] = "optimised" if not refine else f"optimised (repaired {refine}x)"
                return self.succeed(result.q, check)
            for Q in reversed(result.history[-3:]):  # the last accepted rounds' trajectories, newest first
                earlier = self.verify(Q)
                if earlier.ok:
                    info["source"] = "optimised (an earlier round)"
                    return self.succeed(Q, earlier)
            info["last_failure"] = check.reason
            if previous is not None and _stuck(previous, check):
                info["abandoned_repairs"] = info.get("abandoned_repairs", 0) + 1
                return None  # a new seed: this route keeps failing at one place (MBM bookshelf goals, 8 mm deep)
            previous = check
            self.add_failure_surfaces(check)
            settings = repair_settings(settings, check)
            Q0 = result.q
        return None

    def add_failure_surfaces(self, check: Verification) -> None:
        """The surface near each failure joins the rows' cloud: the primitive's own where the scene was given
        (the samples had no point near the contact), the full cloud where the voxel means were too coarse."""
        if self.scene is not None and check.witnesses:
            self.learned_cloud = np.vstack([self.learned_cloud, *_patches(self.scene, check.witnesses)])
        if check.cloud_witnesses:
            self.learned_cloud = np.vstack([self.learned_cloud, *_cloud_patches(self.checker, check.cloud_witnesses)])
        if check.surface_patches:  # a hole the sensed surface closed: the rows see its triangles' samples
            self.learned_cloud = np.vstack([self.learned_cloud, *check.surface_patches])

    def fail(self, status: str, message: str) -> PlanResult:
        self.timings["total"] = time.perf_counter() - self.t_start
        return PlanResult.failure(status, message, self.robot.joint_names, self.timings, self.info)

    def succeed(self, q: np.ndarray, check: Verification) -> PlanResult:
        """The result of a certified Q. With a certified spline its waypoints become the spline's certification
        samples: the polyline through them is certified too (with a margin), so a user who interpolates the
        waypoints linearly still has a certified path, and the robot's spline stays within 0.3 mm of it."""
        t0 = time.perf_counter()
        curve = self.curves.get(q.tobytes())
        trajectory = time_trajectory(self.robot, q, curve, self.options.timing)
        self.timings["timing"] = time.perf_counter() - t0
        self.info.update(trajectory.info)
        cost = path_cost(self.robot, q)  # eq. 10 on the optimised waypoints, as the NLP measured it
        if curve is not None:
            self.info["optimised_waypoints"] = len(q)
            q = curve.polyline
        return _success(self.robot, q, check, self.timings, self.t_start, self.info, trajectory, cost)


def prepare_cloud(robot, cloud: np.ndarray, start: np.ndarray, options: PlanOptions, info: dict):
    """(cloud the exact check judges, its radius r, cloud the learned rows see, a k-d tree over the first):
    the self filter at the start, r given or estimated, voxel means for the rows. Counts go into ``info``."""
    if len(cloud) == 0:
        return cloud, 0.0, cloud, None
    info["cloud_points"] = len(cloud)
    if options.cloud.self_filter:
        kept = filter_robot(cloud, robot, start, options.cloud.self_filter_padding)
        info["self_filter_removed"] = len(cloud) - len(kept)
        cloud = kept
    given = options.cloud.radius
    margin = REACH_MARGIN if given is None else max(REACH_MARGIN, given + 0.07)  # estimated r <= 3 cm
    reach = within_reach(robot, cloud, margin)  # points no configuration can come near: exact to drop
    info["beyond_reach_removed"] = int(len(cloud) - reach.sum())
    cloud = cloud[reach]
    if len(cloud) == 0:
        return cloud, 0.0, cloud, None
    tree = point_tree(cloud)
    radius = estimate_radius(cloud, tree=tree) if given is None else float(given)
    info["cloud_radius"] = radius
    info["cloud_radius_source"] = "estimated" if given is None else "given"
    learned, _ = voxel_downsample(cloud, options.cloud.cell)
    info["learned_points"] = len(learned)
    return cloud, radius, learned, tree


def _cloud_patches(checker: PathChecker, witnesses: list[np.ndarray], radius: float = 0.02) -> list[np.ndarray]:
    """Every cloud point within ``radius`` of each witness: the rows see the full cloud where it failed."""
    tree = checker.cloud_collision.tree
    return [checker.cloud[tree.query_ball_point(w, radius)].reshape(-1, 3) for w in witnesses]


def _stuck(before: Verification, after: Verification) -> bool:
    """Whether a repair got nowhere: it fails within half a waypoint of a place where the last attempt failed, and
    no clearer by 0.1 mm. On MBM a route into a shelf bay that failed twice like this failed twice more
    (bookshelf_tall 0005, bookshelf_thin 0010: 4 repairs, 2.7-3.8 s), and a new seed got through."""
    if after.position is None or not before.positions or before.self_collision or after.self_collision:
        return False
    near = min(abs(after.position - p) for p in before.positions) < 0.5
    return near and after.min_clearance < before.min_clearance + 1e-4


def repair_settings(settings: TrajOptSettings, check: Verification) -> TrajOptSettings:
    """Settings for the re-solve after a failed exact check: constrain everywhere it failed (and a quarter
    waypoint either side); a self-collision the verdict let through also asks for a score margin."""
    spots = check.positions or [settings.waypoints / 2]
    return replace(
        settings,
        extra_locations=settings.extra_locations + tuple(at + d for at in spots for d in (-0.25, 0.0, 0.25)),
        self_margin=settings.self_margin + (0.5 if check.self_collision else 0.0),
        self_band=settings.self_band * (2.0 if check.self_collision else 1.0),
    )


def _patches(scene: Scene, witnesses: list, radius: float = 0.02, spacing: float = 0.003) -> list[np.ndarray]:
    """Per witness (point, obstacle index): the point and its obstacle's surface within ``radius``, about
    ``spacing`` apart (each obstacle's surface is sampled once, however many witnesses lie on it).

    A cloud at 1500 points/m^2 leaves ~2.6 cm between points: a finger can touch a face between them
    while every point is millimetres away. The exact check names the contact; the repair adds the
    surface around it, so the learned distance there is the distance to the surface.
    """
    surfaces: dict[int, np.ndarray] = {}
    patches = []
    for point, index in witnesses:
        if index not in surfaces:
            obstacle = scene.obstacles[index]
            count = min(int(np.ceil(surface_area(obstacle) / spacing**2)), 200_000)
            surfaces[index] = obstacle.sample_surface(count, np.random.default_rng(0))
        samples = surfaces[index]
        patches.append(np.vstack([point[None], samples[np.linalg.norm(samples - point, axis=1) < radius]]))
    return patches


def waypoints_for(robot, path: np.ndarray, settings: TrajOptSettings, most: int = 80) -> int:
    """Waypoints T for ``path``: at least ``settings.waypoints``, and enough that the resampled path's steps
    keep within 80 % of the joint and tool step bounds (a seed that breaks them starts the NLP infeasible).

    Resampling spaces waypoints evenly in joint arc length, so the tool bound uses the largest tool
    speed per radian along the path, not its average.
    """
    dense = resample(path, 64)
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    joint = float(seg.sum())
    if joint == 0.0:
        return settings.waypoints
    tool = np.array([robot.frame_pose(q)[:3, 3] for q in dense])
    tool_seg = np.linalg.norm(np.diff(tool, axis=0), axis=1)
    speed = float(np.max(tool_seg[seg > 0] / seg[seg > 0]))  # m of tool motion per rad
    steps = joint * max(1.0 / settings.step_max, speed / settings.ee_step_max) / 0.8
    return int(min(most, max(settings.waypoints, np.ceil(steps) + 1)))


def _success(
    robot, q, check: Verification, timings: dict, t_start: float, info: dict, trajectory, cost: float
) -> PlanResult:
    timings["total"] = time.perf_counter() - t_start
    message = "exact-verified"
    if np.isfinite(check.cloud_clearance):
        info["cloud_clearance"] = float(check.cloud_clearance)
        message += f"; every robot point kept >= {check.cloud_radius * 1e3:.1f} mm from every cloud point"
        if check.surface_edge:
            grid = "the depth views' pixel grid, " if check.surface_source.startswith("grid") else ""
            message += f" and from the sensed surface's triangles ({grid}edges <= {check.surface_edge * 1e3:.0f} mm)"
            info["surface_faces"] = check.surface_faces
            info["surface"] = check.surface_source or info.get("surface", "")
        if info.get("endpoints_within_radius"):
            message += f" (less near {' and '.join(info['endpoints_within_radius'])}, accepted at their own clearance)"
    return PlanResult(
        success=True,
        status="success",
        q=q,
        t=trajectory.waypoint_times,
        joint_names=robot.joint_names,
        min_clearance=float(check.min_clearance),
        cost=cost,
        timings=timings,
        message=message,
        info=info,
        trajectory=trajectory,
    )


def _holding(key: tuple) -> object:
    robot, attached = key
    return with_held(robot, attached)


_HOLDING: Cache[tuple, object] = Cache(_holding, "robots holding objects", maxsize=8)


def holding(robot, attached: tuple):
    """The robot holding ``attached`` (``with_held``), built once per (robot, objects): a pick and place asks
    for the same one in several stages."""
    return _HOLDING((robot, tuple(attached))) if attached else robot


def touching_pair(robot, q: np.ndarray, checker: PathChecker) -> str:
    """Which held object touches what at q: "Can1 touches panda_link5" or "Can1 touches obstacle shelf_top"
    (exact, coal), for the message of an invalid start or goal."""
    import coal
    import pinocchio as pin

    geometry = robot.geometry
    placed = pin.GeometryData(robot.collision_model)
    pin.updateGeometryPlacements(robot.model, robot.data, robot.collision_model, placed, robot.pin_q(q))
    objects = robot.collision_model.geometryObjects
    request, found = coal.DistanceRequest(), []

    def distance(a, shape_b, T_b) -> float:
        T_a = coal.Transform3s(placed.oMg[a].rotation, placed.oMg[a].translation)
        return coal.distance(objects[a].geometry, T_a, shape_b, T_b, request, coal.DistanceResult())

    for pair in geometry.self_model.collisionPairs:
        b = pair.first
        T_b = coal.Transform3s(placed.oMg[b].rotation, placed.oMg[b].translation)
        d = distance(pair.second, objects[b].geometry, T_b)
        found.append((d, f"{robot.geometry_body[pair.second]} touches {robot.geometry_body[b]}"))
    for g, _ in robot.held_geometries:
        for ob in checker.obstacles:
            if ob.name and ob.name in robot.held_allowed_obstacles.get(g, ()):
                continue
            d = distance(g, ob.coal_shape(), coal.Transform3s(ob.pose[:3, :3], ob.pose[:3, 3]))
            found.append((d, f"{robot.geometry_body[g]} touches obstacle {ob.name or '(unnamed)'}"))
    if not found:
        return "the arm itself"
    d, what = min(found, key=lambda f: f[0])
    return what if d <= 0 else f"the arm (nearest held pair: {what}, {d * 1e3:.2f} mm)"
