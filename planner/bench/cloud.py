"""``planner bench cloud``: planning from point clouds the planner is given instead of the primitives.

Sources, side by side in one run on the same MotionBenchMaker problems (fingers at the model's 0.04 m):
``primitives`` (the scene itself, the reference), ``surface2k`` / ``surface20k`` (even surface samples at
2,000 / 20,000 points per m^2), ``rig`` (four simulated depth cameras on the robot's side, 0.5 mm depth
noise at 1 m growing as depth^2, the robot's own surface in view: the self filter removes it; given to the planner as
the cameras' ``DepthView`` s, so its surface certificate is their pixel grid). Every returned
path is judged by the exact check against the scene's primitives, which the cloud planner never saw.
Problems whose goal is invalid (touching the primitives, outside the joint limits, in self-collision) are
counted apart; for the rig, goals within 5 mm of the true surfaces too.
Also measured: exact validity checks per second and time to plan at 10k / 100k / 1M points.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from .. import parallel
from ..errors import InputError
from ..learned.model import shared_model
from ..planning.cloudsettings import CloudSettings
from ..planning.solver import PlanOptions, solve
from ..planning.verify import PathChecker
from ..world.camera import DepthCamera, capture_views
from ..world.cloud import CloudCollision, forget_clouds
from ..world.scene import Problem, load_mbm_family, mbm_families
from ..world.surface import DepthView, SurfaceSettings, split_views
from .common import machine
from .generate import GENERATED_PREFIX, generated_by_family

SOURCES = ("primitives", "surface2k", "surface20k", "rig")
CERTIFICATES = ("surface", "points")  # each cloud with the surface certificate (the default) and the points' alone
RIG_CLOSE_GOAL = 0.005  # m: rig goals nearer the true surfaces than this are counted apart


def workspace_rig(width: int = 200, height: int = 150, noise: float = 0.0005) -> list[DepthCamera]:
    """Four depth cameras on the robot's side of the workspace, as a lab mounts them: on an arc of 1.4 m
    radius around (0.6, 0, 0.4) m, 70 and 35 degrees either side of straight behind the robot, 0.9 m up,
    all looking at that point (0.5 mm depth noise at 1 m by default, growing as depth^2)."""
    centre = np.array([0.6, 0.0, 0.4])
    angles = np.radians([180.0 - 70.0, 180.0 - 35.0, 180.0 + 35.0, 180.0 + 70.0])
    return [
        DepthCamera(centre + [1.4 * np.cos(a), 1.4 * np.sin(a), 0.5], centre, width=width, height=height, noise=noise)
        for a in angles
    ]


def rig_views(problem: Problem, seed: int = 0) -> list[DepthView]:
    """The workspace rig's four ``DepthView`` s of the problem's scene, the robot at its start in view: the organized
    clouds a real rig delivers, which ``solve`` certifies against their pixel grid."""
    robot = shared_model(problem.robot).robot
    return capture_views(workspace_rig(), problem.scene.obstacles, robot, problem.start, seed=seed)


def rig_cloud(problem: Problem, seed: int = 0) -> np.ndarray:
    """The workspace rig's cloud of the problem's scene, the robot at its start in view: ``rig_views`` flattened."""
    return flatten(rig_views(problem, seed))


def flatten(cloud) -> np.ndarray:
    """(N, 3) points of a cloud as ``solve`` takes it: an array as it is, ``DepthView`` s' valid pixels stacked."""
    return split_views(cloud)[0]


def make_cloud(problem: Problem, source: str, seed: int) -> np.ndarray | list[DepthView]:
    """The cloud of ``source``: random surface samples (N, 3), or the rig's views (``rig_views``)."""
    if source == "surface2k":
        return problem.scene.pointcloud(2000.0, seed=seed)
    if source == "surface20k":
        return problem.scene.pointcloud(20000.0, seed=seed)
    if source == "rig":
        return rig_views(problem, seed)
    raise ValueError(source)


def _judge(problem: Problem, q: np.ndarray, cloud: np.ndarray | None) -> dict:
    """The exact check of the returned path against the true primitives; for a contact, whether a cloud point
    lay within 1 cm of the contact (a seen surface) or not."""
    check = PathChecker(shared_model(problem.robot).robot, problem.scene.obstacles).verify(q, every_failure=False)
    out = {"contact": not check.ok, "true_clearance_m": None if not check.ok else float(check.min_clearance)}
    if not check.ok and cloud is not None and len(cloud) and check.witnesses:
        d, _ = cKDTree(cloud).query(check.witnesses[0][0])
        out["contact_seen"] = bool(d < 0.01)
    return out


def _runs(sources: tuple[str, ...], certificates: tuple[str, ...]) -> list[tuple[str, str | None]]:
    """(source, certificate) pairs: the primitives once, each cloud once per certificate."""
    return [
        (s, None) if s == "primitives" else (s, c)
        for s in sources
        for c in (certificates if s != "primitives" else ("",))
    ]


def run_key(source: str, certificate: str | None) -> str:
    """A summary's key: the source, and for a cloud its certificate (``surface2k:surface``)."""
    return source if not certificate else f"{source}:{certificate}"


def _cloud_problem(
    family: str, index: int, problem: Problem, sources: tuple[str, ...], certificates: tuple[str, ...] = CERTIFICATES
) -> list[dict]:
    """One problem planned from every source, each cloud with every certificate on the same cloud (a task, on a Dask
    worker or here): its rows."""
    rows = []
    robot = shared_model(problem.robot).robot
    true_goal = problem.scene.clearance(robot, problem.goal)
    goal_ok = bool(np.all((problem.goal >= robot.limit_lower) & (problem.goal <= robot.limit_upper)))
    goal_ok = goal_ok and not robot.in_self_collision(problem.goal)  # MBM has a goal outside the Panda's limits
    clouds: dict[str, np.ndarray] = {}
    for source, certificate in _runs(sources, certificates):
        if source != "primitives" and source not in clouds:
            clouds[source] = make_cloud(problem, source, seed=1000 + index)
        cloud = clouds.get(source)
        forget_clouds()  # each run from scratch: the second certificate on a cloud gets no BVH the first built
        t = time.perf_counter()
        if cloud is None:
            result = solve(problem.start, problem.goal, robot=problem.robot, scene=problem.scene)
        else:
            surface = SurfaceSettings() if certificate == "surface" else None
            options = PlanOptions(cloud=CloudSettings(surface=surface))
            result = solve(problem.start, problem.goal, cloud, robot=problem.robot, options=options)
        elapsed = time.perf_counter() - t
        row = {
            "family": family,
            "problem": problem.name,
            "source": source,
            "certificate": certificate,
            "surface_faces": result.info.get("surface_faces"),
            "surface_edge_m": result.info.get("surface_edge"),
            "points": 0 if cloud is None else len(flatten(cloud)),
            "success": bool(result.success),
            "status": result.status,
            "time_s": elapsed,
            "goal_true_clearance_m": float(true_goal),
            "counted_apart": bool(not goal_ok or true_goal <= 0 or (source == "rig" and true_goal < RIG_CLOSE_GOAL)),
            "cloud_radius_m": result.info.get("cloud_radius"),
            "self_filter_removed": result.info.get("self_filter_removed"),
            "timings": result.timings,
        }
        if result.success:
            row.update(_judge(problem, result.q, None if cloud is None else flatten(cloud)))
        rows.append(row)
    return rows


def bench_cloud(
    per_family: int = 3,
    first: int = 0,
    sources: tuple[str, ...] = SOURCES,
    families: tuple[str, ...] | None = None,
    scaling: bool = True,
    progress: bool = True,
    generated: str | None = None,
    certificates: tuple[str, ...] = CERTIFICATES,
) -> dict:
    """Rows per (problem, source, certificate) and summaries per source and per (source, family), each cloud with
    each certificate (``surface``: the sensed surface's triangles and the points; ``points``: the points alone), on
    the same cloud. ``generated``: also the
    generated problems of that spec (``F:N:SEED[,...]``, ``bench.generate``), as families ``generated/<family>``,
    pooled apart as the held-out figure."""
    rows = []
    fams = families or tuple(mbm_families())
    jobs = [(f, i, p) for f in fams for i, p in enumerate(load_mbm_family(f)) if first <= i < first + per_family]
    for family, items in generated_by_family(generated) if generated else ():
        jobs += [(f"{GENERATED_PREFIX}{family}", i, p) for i, p in enumerate(items)]
    unknown = sorted(set(certificates) - set(CERTIFICATES))
    if unknown or not certificates:
        raise InputError(f"certificates: unknown {unknown or 'none given'}; valid: {list(CERTIFICATES)}")
    tasks = [(family, index, problem, sources, tuple(certificates)) for family, index, problem in jobs]
    for per_problem in parallel.current().map(_cloud_problem, tasks, desc="bench cloud", progress=progress):
        rows += per_problem
    out = {"machine": machine(), "threads": 1, "rows": rows, "summary": _summaries(rows, _runs(sources, certificates))}
    out["generated"] = generated  # the spec: families, counts and the seed (used for nothing else)
    if scaling:
        out["scaling"] = bench_scaling()
    return out


def _summary(rows: list[dict]) -> dict:
    valid = [r for r in rows if not r["counted_apart"]]
    ok = [r for r in valid if r["success"]]
    times = [r["time_s"] for r in valid]
    radii = [r["cloud_radius_m"] for r in valid if r["cloud_radius_m"] is not None]
    return {
        "valid_goals": len(valid),
        "counted_apart": len(rows) - len(valid),
        "solved": len(ok),
        "success": len(ok) / len(valid) if valid else None,
        "contacts": sum(bool(r.get("contact")) for r in ok),
        "contacts_unseen": sum(bool(r.get("contact")) and not r.get("contact_seen", True) for r in ok),
        "time_median_s": float(np.median(times)) if times else None,
        "time_p95_s": float(np.percentile(times, 95)) if times else None,
        "time_max_s": float(np.max(times)) if times else None,
        "split_median_s": {
            k: float(np.median([r["timings"].get(k, 0.0) for r in valid])) for k in ("seed", "optimise", "verify")
        }
        if valid
        else None,
        "radius_median_m": float(np.median(radii)) if radii else None,
    }


def _summaries(rows: list[dict], runs: list[tuple[str, str | None]]) -> dict:
    out = {}
    for source, certificate in runs:
        key = run_key(source, certificate)
        mine = [r for r in rows if r["source"] == source and r.get("certificate") == certificate]
        out[key] = {"all": _summary(mine)}
        held_out = [r for r in mine if r["family"].startswith(GENERATED_PREFIX)]
        if held_out:
            shipped = [r for r in mine if not r["family"].startswith(GENERATED_PREFIX)]
            out[key]["mbm (shipped, all)"] = _summary(shipped)
            out[key]["generated (held out, all)"] = _summary(held_out)
        for family in sorted({r["family"] for r in mine}):
            out[key][family] = _summary([r for r in mine if r["family"] == family])
    return out


def bench_scaling(sizes: tuple[int, ...] = (10_000, 100_000, 1_000_000), checks: int = 2000) -> list[dict]:
    """Exact validity checks per second (uniform configurations) and time to plan, per cloud size, on the
    first bookshelf_small problem sampled at the density that gives each size: one task where
    ``planner.parallel`` runs work (the sizes one after another, so no other task shares the timing)."""
    return parallel.current().map(_scaling, [(tuple(sizes), checks)], desc="cloud scaling", progress=False)[0]


def _scaling(sizes: tuple[int, ...], checks: int) -> list[dict]:
    problem = load_mbm_family("bookshelf_small_panda")[0]
    robot = shared_model(problem.robot).robot
    Q = robot.random_configurations(checks, np.random.default_rng(0))
    rows = []
    for size in sizes:
        cloud = problem.scene.pointcloud(count=size, seed=7)
        t = time.perf_counter()
        collision = CloudCollision(robot, cloud)
        build = time.perf_counter() - t
        t = time.perf_counter()
        for q in Q:
            collision.valid(q)
        per_check = (time.perf_counter() - t) / len(Q)
        t = time.perf_counter()
        result = solve(problem.start, problem.goal, cloud, robot=problem.robot)
        plan = time.perf_counter() - t
        judged = _judge(problem, result.q, cloud) if result.success else {}
        rows.append(
            {
                "points": size,
                "build_s": build,
                "slack_m": collision.slack,
                "checks_per_s": 1.0 / per_check,
                "plan_s": plan,
                "success": result.success,
                "status": result.status,
                "cloud_radius_m": result.info.get("cloud_radius"),
                "contact": judged.get("contact"),
                "timings": result.timings,
            }
        )
    return rows
