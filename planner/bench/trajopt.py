"""``planner bench trajopt``: ours vs the paper's route, RRT*, and RRTConnect + shortcutting, side by side.

Scenes: the paper's simple (3 obstacles) and complex (10 obstacles) problems and the MotionBenchMaker
families (fingers at the model's 0.04 m, not MBM's 0.065 m). Every path of every planner is judged by
the same exact checker (conservative advancement against the primitives, dense self-collision).
Problems whose start or goal is invalid under the exact geometry are counted apart.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from .. import parallel
from ..errors import PlannerError
from ..learned.model import shared_model
from ..planning.result import time_parametrise
from ..planning.solver import PlanOptions, repair_settings, solve
from ..planning.timing import TimingOptions, curve_check, stop_at_waypoints, time_trajectory
from ..planning.verify import PathChecker
from ..resources import problems_dir
from ..world.scene import load_mbm_family, load_problems, mbm_families
from .baselines import comparable_cost, paper_route, path_metrics, sampling_planner
from .common import machine
from .generate import GENERATED_PREFIX, generated_by_family

PLANNERS = ("ours", "paper_route", "rrtconnect", "rrtstar")


def _scenes(problems: int, families: int, generated: str | None = None) -> dict[str, list]:
    """Scene name -> problems: the paper's two (``problems`` each), the shipped MBM families (``families`` each),
    and the generated problems of ``generated`` (``bench.generate.parse_spec``) under ``generated/<family>``."""
    scenes = {name: load_problems(problems_dir() / f"{name}.yaml")[:problems] for name in ("simple", "complex")}
    for family in mbm_families():
        scenes[family] = load_mbm_family(family)[:families]
    for family, items in generated_by_family(generated) if generated else ():
        scenes.setdefault(f"{GENERATED_PREFIX}{family}", []).extend(items)
    return {name: items for name, items in scenes.items() if items}


def _pooled(per_scene: dict[str, list]) -> dict[str, list]:
    """The rows pooled: all shipped MBM families, and all generated ones (the held-out figure)."""
    pools = {"mbm (shipped, all)": [], "generated (held out, all)": []}
    for scene, rows in per_scene.items():
        if scene.startswith(GENERATED_PREFIX):
            pools["generated (held out, all)"] += rows
        elif scene not in ("simple", "complex"):
            pools["mbm (shipped, all)"] += rows
    return {name: rows for name, rows in pools.items() if rows}


SPLIT = ("seed", "optimise", "verify", "timing")


def _tail(rows: list[dict]) -> dict | None:
    """The slowest 10 % of our rows (at least one): how many, their times, where the time went (summed shares of
    seed, optimise, verify, timing) and how many needed a second seed or a repair round."""
    timed = sorted((r for r in rows if "seed_s" in r), key=lambda r: r["time_s"])
    if not timed:
        return None
    slow = timed[-max(1, len(timed) // 10) :]
    total = sum(r["time_s"] for r in slow)
    return {
        "problems": [r["name"] for r in slow],
        "time_min_s": slow[0]["time_s"],
        "time_median_s": float(np.median([r["time_s"] for r in slow])),
        "share": {k: sum(r[f"{k}_s"] for r in slow) / total for k in SPLIT},
        "second_seed": sum(r.get("seeds", 1) > 1 for r in slow),
        "repaired": sum(r.get("solves", 1) > 1 for r in slow),
        "failed": sum(not r["success"] for r in slow),
    }


def _summary(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["success"]]
    times = [r["time_s"] for r in rows]

    def med(key):
        vals = [r[key] for r in ok if r.get(key) is not None]
        return float(np.median(vals)) if vals else None

    out = {
        "problems": len(rows),
        "success": len(ok) / len(rows) if rows else None,
        "cost_median": med("cost"),
        "length_median_rad": med("length_rad"),
        "min_clearance_m": min((r["min_clearance_m"] for r in ok), default=None),
        "time_median_s": float(np.median(times)) if times else None,
        "time_p95_s": float(np.percentile(times, 95)) if times else None,
        "time_max_s": float(np.max(times)) if times else None,
    }
    if rows and "seed_s" in rows[0]:  # ours: the time split, medians over all problems
        out["split_median_s"] = {k: float(np.median([r[f"{k}_s"] for r in rows])) for k in SPLIT}
        out["false_successes"] = sum(
            r["success"] and (not r.get("executed_certified", True) or r.get("samples_touch", False)) for r in rows
        )
        out["slowest_tenth"] = _tail(rows)
    timed = [r for r in ok if "duration_s" in r]
    if timed:  # ours: the executed trajectories
        ratio = [r["duration_s"] / r["stops_duration_s"] for r in timed if r["stops_duration_s"] > 0]
        out.update(
            {
                "duration_median_s": med("duration_s"),
                "stops_duration_median_s": med("stops_duration_s"),
                "polyline_duration_median_s": med("polyline_duration_s"),
                "duration_over_stops_median": float(np.median(ratio)) if ratio else None,
                "duration_over_stops_max": float(np.max(ratio)) if ratio else None,
                "peak_acceleration_ratio_max": max(r["peak_acceleration_ratio"] for r in timed),
                "peak_jerk_ratio_max": max(r["peak_jerk_ratio"] for r in timed),
                "peak_velocity_ratio_max": max(r["peak_velocity_ratio"] for r in timed),
                "spline": sum(r["trajectory"] == "spline" for r in timed),
                "stops": sum(r["trajectory"] == "stops" for r in timed),
                "executed_certified": sum(r["executed_certified"] for r in timed),
                "timing_median_s": med("timing_s"),
                "added_median_s": med("added_s"),
                "added_p95_s": float(np.percentile([r["added_s"] for r in timed if "added_s" in r], 95))
                if any("added_s" in r for r in timed)
                else None,
            }
        )
    return out


def _trajopt_problem(p, planners: tuple[str, ...], options: PlanOptions, rrtstar_budget: float) -> dict | str:
    """One problem, every planner (a task, on a Dask worker or here): ``{planner: row}``, or why the problem is
    counted apart (its start or goal invalid under the exact geometry)."""
    torch.set_num_threads(1)
    model = shared_model("panda")  # loaded once per process
    robot = model.robot
    rows = {}
    checker = PathChecker(robot, p.scene.obstacles)
    ours = solve(p.start, p.goal, robot=model, scene=p.scene, options=options)
    if ours.status in ("invalid_start", "invalid_goal"):
        return f"{p.name}: {ours.status} ({ours.message})"
    cloud = p.scene.pointcloud(1500.0, seed=0)
    for planner in planners:
        t = time.perf_counter()
        if planner == "ours":
            row = {
                "success": ours.success,
                "time_s": ours.timings["total"],
                **{f"{k}_s": ours.timings.get(k, 0.0) for k in ("seed", "optimise", "verify", "timing")},
                "cost": comparable_cost(robot, ours.q) if ours.success else None,
                "cost_native": ours.cost,
                "waypoints": ours.info.get("optimised_waypoints", len(ours.q)),
                "length_rad": float(np.linalg.norm(np.diff(ours.q, axis=0), axis=1).sum()) if ours.success else None,
                "min_clearance_m": ours.min_clearance if ours.success else None,
                "source": ours.info.get("source"),
                "status": ours.status,
                **{k: ours.info.get(k, 0) for k in ("seeds", "solves", "iterations")},
                **(_timing_row(robot, ours, checker) if ours.success else {}),
            }
        elif planner == "paper_route":
            path, secs = paper_route(model, checker, p.start, p.goal, cloud)
            row = path_metrics(robot, path, checker, secs)
        else:
            limit = rrtstar_budget if planner == "rrtstar" else 5.0
            path, secs = sampling_planner(checker, p.start, p.goal, planner, limit)
            row = path_metrics(robot, path, checker, secs)
        row["name"] = p.name
        row["wall_s"] = time.perf_counter() - t
        rows[planner] = row
    return rows


def bench_trajopt(
    problems: int = 50,
    families: int = 10,
    rrtstar_budget: float = 50.0,
    planners: tuple[str, ...] = PLANNERS,
    progress: bool = True,
    seed_validity: str = "exact",
    smooth: bool = True,
    generated: str | None = None,
) -> dict:
    """Our planner (and the baselines) on the paper's scenes and MBM; ``smooth=False``: executed trajectories
    rest at every waypoint (no spline to certify: the time a smooth trajectory adds, measured). ``generated``:
    also generated problems (``F:N:SEED[,...]``, ``bench.generate``), reported apart as held out."""
    unknown = sorted(set(planners) - set(PLANNERS))
    if unknown:
        raise PlannerError(f"unknown planner(s) {', '.join(unknown)}; valid: {', '.join(PLANNERS)}")
    planners = ("ours",) + tuple(p for p in planners if p != "ours")  # ours decides which problems are valid
    options = PlanOptions(seed_validity=seed_validity, timing=TimingOptions(smooth=smooth))
    torch.set_num_threads(1)
    results: dict[str, dict[str, list]] = {p: {} for p in planners}
    invalid: dict[str, list[str]] = {}
    scenes = _scenes(problems, families, generated)
    runner = parallel.current()
    tasks = [(p, planners, options, rrtstar_budget) for items in scenes.values() for p in items]
    outcomes = iter(runner.map(_trajopt_problem, tasks, desc="bench trajopt", progress=progress))
    for scene_name, items in scenes.items():
        for outcome in (next(outcomes) for _ in items):
            if isinstance(outcome, str):
                invalid.setdefault(scene_name, []).append(outcome)
                continue
            for planner, row in outcome.items():
                results[planner].setdefault(scene_name, []).append(row)
    summary = {
        planner: {scene: _summary(rows) for scene, rows in {**per, **_pooled(per)}.items()}
        for planner, per in results.items()
    }
    return {
        "rows": summary,
        "invalid": invalid,
        "machine": machine(),
        "threads": 1,
        "ran_on": {"where": runner.description, "workers": runner.workers},
        "settings": {
            "problems_per_scene": problems,
            "mbm_per_family": families,
            "rrtstar_budget_s": rrtstar_budget,
            "rrtconnect_budget_s": 5.0,
            "finger_opening_m": 0.04,
            "cloud_density_per_m2": 1500.0,
            "seed_validity": seed_validity,
            "smooth": smooth,
            "generated": generated,  # the spec: families, counts and the seed (used for nothing else)
        },
        "per_problem": results,
    }


def _timing_row(robot, result, checker: PathChecker) -> dict:
    """The executed trajectory next to the same waypoints stopping at each (same limits) and today's polyline
    timing (each segment at half the slowest joint's velocity limit: velocity jumps at every waypoint); the
    executed samples judged again by the exact check, and their peaks against the limits."""
    traj = result.trajectory
    limits = PlanOptions().timing.limits(robot)
    waypoints = traj.source if traj.source is not None else result.q  # the NLP's waypoints, not the spline's samples
    stops = stop_at_waypoints(waypoints, limits, 100.0)
    polyline = time_parametrise(waypoints, robot.velocity_limits)
    peaks = traj.peaks(limits)
    return {
        "trajectory": traj.kind,
        "duration_s": traj.duration,
        "stops_duration_s": stops.duration,
        "polyline_duration_s": float(polyline[-1]),
        "peak_velocity_ratio": peaks["velocity"],
        "peak_acceleration_ratio": peaks["acceleration"],
        "peak_jerk_ratio": peaks["jerk"],
        "executed_certified": bool(checker.verify(traj.q).ok),
        "samples_touch": _samples_touch(robot, checker, traj.q),
        "timing_s": result.timings.get("timing", 0.0),
        **({"added_s": _added_time(robot, waypoints, checker)} if traj.kind == "spline" else {}),
    }


def _samples_touch(robot, checker: PathChecker, Q: np.ndarray) -> bool:
    """A second, simpler judge of the executed 100 Hz samples: the exact distance to the obstacles at each sample
    (coal, no advancement) and the exact self-collision check: whether any sample touches."""
    return bool(any(checker.scene.clearance(q) <= 0.0 or robot.in_self_collision(q) for q in Q))


def _added_time(robot, Q: np.ndarray, checker: PathChecker, repeats: int = 3) -> float:
    """s a smooth trajectory adds to a plan of the waypoints Q, the plan held fixed: the curve's exact check
    and its time-optimal timing, less the polyline's check and the stop-at-waypoints timing (best of
    ``repeats`` each, the two measured alternately on the same checker)."""
    options = PlanOptions().timing
    smooth, stops = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        found = curve_check(robot, Q, checker, options, lambda: checker.verify(Q).ok)
        time_trajectory(robot, Q, None if found is None else found[1], options)
        t1 = time.perf_counter()
        checker.verify(Q, every_failure=True)
        time_trajectory(robot, Q, None, options)
        smooth.append(t1 - t0)
        stops.append(time.perf_counter() - t1)
    return min(smooth) - min(stops)


def _injected_trajectory(start: np.ndarray, q_c: np.ndarray, goal: np.ndarray, samples: int) -> dict:
    """One trajectory start -> q_c -> goal of the injection run (a task): detected, optimised, repaired."""
    from ..planning.seed import resample
    from ..planning.trajopt import TrajectoryOptimiser, TrajOptSettings

    torch.set_num_threads(1)
    model = shared_model("panda")
    robot = model.robot
    checker = PathChecker(robot)
    half = samples // 2
    path = np.vstack([resample(np.vstack([start, q_c]), half), resample(np.vstack([q_c, goal]), half)])
    exact = np.array([robot.in_self_collision(q) for q in path])
    flagged = np.array([model.is_colliding(q) for q in path])
    settings = TrajOptSettings(waypoints=24)
    result = TrajectoryOptimiser(model, start, goal, np.zeros((0, 3)), settings).solve(resample(path, 24))
    check = checker.verify(result.q, every_failure=True)
    repaired = check
    if not check.ok:  # solve's repair after an exact self-collision: a score margin where it failed
        settings = repair_settings(settings, check)
        again = TrajectoryOptimiser(model, start, goal, np.zeros((0, 3)), settings).solve(result.q)
        repaired = checker.verify(again.q)
    return {
        "detected": bool(flagged.any()),
        "exact_colliding_samples": int(exact.sum()),
        "flagged_samples": int(flagged.sum()),
        "optimised_free": bool(check.ok),
        "free_after_repair": bool(repaired.ok),
        "solver_status": result.status,
    }


def bench_injected_selfcollision(trajectories: int = 20, seed: int = 0, samples: int = 50) -> dict:
    """The paper's experiment: trajectories through an injected self-colliding configuration.

    Each trajectory runs start -> q_c -> goal with q_c in exact self-collision and start, goal free.
    Detection: the model's verdict flags at least one of ``samples`` configurations along it.
    Then the trajectory is optimised (it seeds our NLP, no obstacles) and the result is checked
    exactly for self-collision; where it still collides, ``solve``'s repair (a score margin at the
    failing positions, one re-solve) is applied and checked again (``free_after_repair``).
    """
    robot = shared_model("panda").robot
    rng = np.random.default_rng(seed)
    tasks = []  # drawn here, in one rng stream; each trajectory is then a task
    while len(tasks) < trajectories:
        q_c = robot.random_configurations(1, rng)[0]
        if not robot.in_self_collision(q_c):
            continue
        start, goal = (robot.random_configurations(1, rng)[0] for _ in range(2))
        if robot.in_self_collision(start) or robot.in_self_collision(goal):
            continue
        tasks.append((start, q_c, goal, samples))
    rows = parallel.current().map(_injected_trajectory, tasks, desc="self-collision injection", progress=False)
    return {
        "trajectories": trajectories,
        "detected": float(np.mean([r["detected"] for r in rows])),
        "optimised_free": float(np.mean([r["optimised_free"] for r in rows])),
        "free_after_repair": float(np.mean([r["free_after_repair"] for r in rows])),
        "rows": rows,
    }
