"""The reactive benchmark: NEO vs NEO-SS on the same moving-sphere scenarios (SDF-SC Fig. 7 and §IV-C).

``bench_reactive`` runs both controllers on ``trials`` scenarios (seeds 0..trials-1) plus ``parked``
scenarios whose target an obstacle occupies (seeds 1000..), under each ``Sensing`` (exact spheres, noisy
surface samples, a depth-camera cloud), and on the same start and target in free space; it returns (and
writes) JSON and plots the distance and pose error of a few runs. ``run_scenario_cli`` runs one scenario
with one controller and writes its trajectory. Step times are the controller alone (kinematics, obstacle
rows, QP) on one torch thread, as wall time and as the thread's CPU time (the honest number on a shared
machine); the exact collision judge and the sensing are not timed.

Success as a user counts it: ``success`` = collision-free (no exact obstacle contact or self-collision) over
all scenarios; ``reached`` = the summed pose error fell below the threshold within the duration, and
``reached_and_free`` = both, over the scenarios where a collision-free reach exists (``reach_exists``: the
parked ones, and any whose tool bodies at the target stay blocked to the end, are counted apart).
"""

from __future__ import annotations

import functools
import json
import os
import threading
from dataclasses import asdict, fields, is_dataclass
from enum import Enum
from pathlib import Path

import numpy as np
import torch

from .. import parallel
from ..errors import InputError
from ..files import save_figure, save_npz, write_json
from ..learned.model import CollisionModel, load_model
from ..reactive.controller import ControllerSettings, ReactiveController, build_servo
from ..reactive.neo import build_neo
from ..reactive.neoss import build_neoss
from ..reactive.sim import (
    MovingSphere,
    ObservationStream,
    RunResult,
    Scenario,
    ScenarioSettings,
    Sensing,
    make_scenario,
    reach_exists,
    simulate,
)
from ..robot.arm import Robot
from .common import machine

CONTROLLERS = ("NEO", "NEO-SS")
PARKED_SEEDS = 1000  # parked scenarios use seeds 1000, 1001, ...


def _settings_dict(settings) -> dict:
    """A settings dataclass as JSON-ready values (enums by value)."""
    return json.loads(json.dumps(asdict(settings), default=lambda v: v.value if isinstance(v, Enum) else str(v)))


def _controller(
    name: str,
    robot: Robot,
    model: CollisionModel | None,
    settings: ControllerSettings,
    sensing: Sensing = Sensing.SPHERES,
) -> ReactiveController:
    if name == "NEO":
        return build_neo(robot, settings, cloud=sensing is not Sensing.SPHERES)
    if name == "NEO-SS":
        return build_neoss(model if model is not None else load_model(robot), settings)
    raise InputError(f"controller '{name}' is not one of {CONTROLLERS}")


Z95 = 1.959963984540054  # two-sided 95 % normal quantile


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval (lower, upper) of a proportion ``successes`` / ``n`` (95 % by default): honest
    near 0 and 1, where the normal interval leaves [0, 1] or shrinks to a point."""
    if n < 1 or not 0 <= successes <= n:
        raise InputError(f"wilson needs 0 <= successes <= n and n >= 1; got {successes} of {n}")
    p, z2 = successes / n, z * z
    centre, half = (p + z2 / (2 * n)) / (1 + z2 / n), z * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def _rate(flags: list[bool]) -> dict | None:
    """A proportion with its count and 95 % Wilson interval; None over no runs."""
    if not flags:
        return None
    k = int(sum(flags))
    return {"rate": k / len(flags), "count": k, "of": len(flags), "ci95": list(wilson(k, len(flags)))}


def failure_cause(run: RunResult) -> str | None:
    """Why a run failed as a user counts it: "self contact" or "obstacle contact" (the exact judge, the run
    stops there), else "joint limit" (a configuration outside the limits); None for a collision-free run
    within the limits (not reaching the target is reported apart)."""
    if run.collided:
        return "self contact" if run.self_collided else "obstacle contact"
    return None if run.within_limits else "joint limit"


def _run_record(run: RunResult, exists: bool) -> dict:
    """One run in a line: what the tables count and why it failed."""
    return {
        "seed": run.seed,
        "free": run.success,
        "reached": run.reached,
        "reach_exists": exists,
        "cause": failure_cause(run),
        "time": run.collision_time,
        "min_distance_m": round(float(run.clearance.min()), 5),
    }


def _summary(runs: list[RunResult], exists: list[bool]) -> dict:
    """One controller's row: success = no collision (obstacle or self) over the whole run, over all scenarios;
    reached and reached_and_free over the scenarios where a reach exists (``exists``), the others apart; each
    rate also with its count and 95 % Wilson interval (``intervals``); every failed run with its cause."""
    wall = np.concatenate([r.step_ms for r in runs])
    cpu = np.concatenate([r.step_cpu_ms for r in runs])
    minima = np.array([r.clearance.min() for r in runs])
    able = [r for r, e in zip(runs, exists) if e]
    unable = [r for r, e in zip(runs, exists) if not e]
    return {
        "success": float(np.mean([r.success for r in runs])),
        "reached": float(np.mean([r.reached for r in able])) if able else None,
        "reached_and_free": float(np.mean([r.reached and r.success for r in able])) if able else None,
        "no_reach": {
            "scenarios": len(unable),
            "success": float(np.mean([r.success for r in unable])) if unable else None,
            "seeds": [r.seed for r in unable],
        },
        "reach_time_median": float(np.median(times)) if (times := [r.reach_time for r in able if r.reached]) else None,
        "final_pose_error_median": float(np.median([r.final_error for r in runs])),
        "obstacle_collisions": int(sum(r.collided and not r.self_collided for r in runs)),
        "self_collisions": int(sum(r.self_collided for r in runs)),
        "limit_violations": int(sum(not r.within_limits for r in runs)),
        "step_ms_median": float(np.median(wall)),
        "step_ms_p95": float(np.percentile(wall, 95)),
        "step_cpu_ms_median": float(np.median(cpu)),
        "step_cpu_ms_p95": float(np.percentile(cpu, 95)),
        "min_distance_m": float(np.median(minima)),
        "min_distance_m_worst": float(minima.min()),
        "solver_failures": int(sum(r.solver_failures for r in runs)),
        "runs_with_solver_failures": int(sum(r.solver_failures > 0 for r in runs)),
        "relaxed_steps": int(sum(r.relaxed_steps for r in runs)),
        "runs_relaxed": int(sum(r.relaxed_steps > 0 for r in runs)),
        "collided_seeds": [r.seed for r in runs if r.collided],
        "unreached_seeds": [r.seed for r, e in zip(runs, exists) if e and not r.reached],
        "intervals": {
            "collision_free": _rate([r.success for r in runs]),
            "reached": _rate([r.reached for r in able]),
            "reached_and_free": _rate([r.reached and r.success for r in able]),
        },
        "failures": {str(r.seed): cause for r in runs if (cause := failure_cause(r)) is not None},
        "runs": [_run_record(r, e) for r, e in zip(runs, exists)],
    }


def _free_summary(runs: list[RunResult], settings: ControllerSettings) -> dict:
    """Free space (the same starts and targets, no obstacles): every target is reachable."""
    times = [r.reach_time for r in runs if r.reached]
    final = [r.pose_error[-1] for r in runs]
    return {
        "reached": float(np.mean([r.reached for r in runs])),
        "collision_free": float(np.mean([r.success for r in runs])),
        "reach_time_median": float(np.median(times)) if times else None,
        "reach_time_max": float(np.max(times)) if times else None,
        "final_pose_error_max": float(np.max(final)),
        "unreached_seeds": [r.seed for r in runs if not r.reached],
        "step_ms_median": float(np.median(np.concatenate([r.step_ms for r in runs]))),
    }


def plot_runs(
    runs: dict[int, dict[str, RunResult]], path: str | Path, settings: ControllerSettings, titles: dict[int, str]
) -> Path:
    """The exact minimum robot-obstacle distance (top) and the summed pose error (bottom, log) over time for a
    few scenarios (columns), one line per controller (Fig. 7a, with the reach it buys)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = list(runs)
    fig, axes = plt.subplots(2, len(columns), figsize=(4.2 * len(columns), 5.6), dpi=110, sharex=True, squeeze=False)
    for c, seed in enumerate(columns):
        top, bottom = axes[0, c], axes[1, c]
        for name, run in runs[seed].items():
            outcome = "reached" if run.reached else "not reached"
            outcome = ("self-collision" if run.self_collided else "obstacle contact") if run.collided else outcome
            (line,) = top.plot(run.t, np.minimum(run.clearance, 1.0), label=f"{name} ({outcome})")
            bottom.semilogy(run.t, np.maximum(run.pose_error, 1e-5), color=line.get_color())
            if run.collided:
                top.plot(run.t[-1], run.clearance[-1], "x", color=line.get_color())
        top.axhline(settings.obstacles.influence, color="grey", ls=":", lw=0.8, label="d_i")
        top.axhline(settings.obstacles.stop, color="grey", ls="--", lw=0.8, label="d_s")
        top.axhline(0.0, color="black", lw=0.8)
        top.set_ylim(-0.02, 1.25 * settings.obstacles.influence)
        top.set_title(titles.get(seed, f"scenario {seed}"), fontsize=9)
        top.legend(fontsize=7)
        bottom.axhline(settings.threshold, color="grey", ls="--", lw=0.8)
        bottom.set_xlabel("time (s)")
    axes[0, 0].set_ylabel("min distance to obstacles (m)")
    axes[1, 0].set_ylabel("summed pose error (m + rad)")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return Path(path)


@functools.lru_cache(maxsize=4)
def _worker_model(folder: str | None) -> CollisionModel:
    """The Panda model (shipped, or from ``folder``), once per process."""
    return load_model(Robot.load("panda"), folder=folder)


_CONTROLLERS: dict = {}  # (model id, settings, sensing, thread) -> (controllers, free-space ones, servo, model)
_CONTROLLERS_LOCK = threading.Lock()


def _controllers(model: CollisionModel, settings: ControllerSettings, sensing: tuple[Sensing, ...]) -> tuple:
    """({sensing: {name: controller}}, {name: free-space controller}, servo), built once per thread and model
    (controllers carry a run's state: a worker running tasks in several threads gives each its own). Each run
    starts with ``controller.reset()``, so a reused controller runs a scenario as a new one would."""
    key = (id(model), settings, sensing, threading.get_ident())
    with _CONTROLLERS_LOCK:
        if key not in _CONTROLLERS:
            while len(_CONTROLLERS) >= 4:  # a model sent with each task arrives as a new object each time
                _CONTROLLERS.pop(next(iter(_CONTROLLERS)))
            robot = model.robot
            _CONTROLLERS[key] = (
                {m: {name: _controller(name, robot, model, settings, m) for name in CONTROLLERS} for m in sensing},
                {name: _controller(name, robot, model, settings) for name in CONTROLLERS},
                build_servo(robot, settings),
                model,  # keeps id(model) from being reused while the entry lives
            )
        return _CONTROLLERS[key]


def _scenario_task(
    seed: int,
    park: bool,
    model_ref: CollisionModel | str | None,
    settings: ScenarioSettings,
    controller_settings: ControllerSettings,
    sensing: tuple[Sensing, ...],
    free_space: bool = True,
) -> tuple[Scenario, bool, dict, dict]:
    """One scenario (a task, here or on a Dask worker): (scenario, whether a reach exists, {sensing: {controller:
    run}}, {controller: free-space run}, empty without ``free_space``). Both controllers see one observation
    stream per sensing (the same clouds, drawn once)."""
    torch.set_num_threads(1)
    model = model_ref if isinstance(model_ref, CollisionModel) else _worker_model(model_ref)
    robot = model.robot
    controllers, free_controllers, servo, _ = _controllers(model, controller_settings, sensing)
    scenario = make_scenario(robot, seed, servo, settings, parked=park)
    exists = reach_exists(robot, scenario, settings, controller_settings.obstacles.stop)
    runs = {}
    for m in sensing:
        stream = ObservationStream(scenario, m, settings)
        runs[m] = {
            name: simulate(robot, controllers[m][name], scenario, name, settings, m, stream) for name in CONTROLLERS
        }
        del stream  # a camera run's clouds: tens of MB
    free = {
        name: simulate(robot, free_controllers[name], scenario.without_obstacles(), name, settings)
        for name in (CONTROLLERS if free_space else ())
    }
    return scenario, exists, runs, free


# what a kept scenario may hold: these dataclasses, arrays, Sensing, tuples, lists, dicts and plain scalars. Read
# back by name from this table, never by a name the file gives (loading a cache never runs code from it)
_KEPT_TYPES = {cls.__name__: cls for cls in (Scenario, MovingSphere, RunResult)}


def _encode(value, arrays: dict):
    """``value`` as JSON-able data, its arrays moved into ``arrays`` (named a0, a1, ...)."""
    if isinstance(value, np.ndarray):
        key = f"a{len(arrays)}"
        arrays[key] = value
        return {"array": key}
    if is_dataclass(value) and type(value).__name__ in _KEPT_TYPES:
        return {
            "type": type(value).__name__,
            "fields": {f.name: _encode(getattr(value, f.name), arrays) for f in fields(value)},
        }
    if isinstance(value, Sensing):
        return {"sensing": value.value}
    if isinstance(value, tuple | list):
        return {"tuple" if isinstance(value, tuple) else "list": [_encode(v, arrays) for v in value]}
    if isinstance(value, dict):
        return {"dict": [[_encode(k, arrays), _encode(v, arrays)] for k, v in value.items()]}
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise InputError(f"a kept scenario cannot hold a {type(value).__name__}")


def _decode(data, arrays):
    if not isinstance(data, dict):
        return data
    if "array" in data:
        return arrays[data["array"]]
    if "type" in data:
        return _KEPT_TYPES[data["type"]](**{k: _decode(v, arrays) for k, v in data["fields"].items()})
    if "sensing" in data:
        return Sensing(data["sensing"])
    if "tuple" in data or "list" in data:
        items = [_decode(v, arrays) for v in data.get("tuple", data.get("list"))]
        return tuple(items) if "tuple" in data else items
    return {_decode(k, arrays): _decode(v, arrays) for k, v in data["dict"]}


def _kept_task(cache: str | None, *args) -> tuple[Scenario, bool, dict, dict]:
    """``_scenario_task(*args)``, kept in ``cache`` (a folder, one ``.npz`` of plain arrays and a JSON layout per
    scenario) and read back from there when it was run before with the same arguments (a long benchmark,
    stopped, goes on where it was)."""
    if cache is None:
        return _scenario_task(*args)
    seed, park, model_ref, settings, controller_settings, sensing, free_space = args
    key = repr((model_ref if not isinstance(model_ref, CollisionModel) else "given", settings, controller_settings))
    path = (
        Path(cache) / f"{'parked' if park else 'scenario'}_{seed}_{'-'.join(m.value for m in sensing)}"
        f"{'_free' if free_space else ''}.npz"
    )
    if path.is_file():
        with np.load(path, allow_pickle=False) as kept:
            arrays = {name: kept[name] for name in kept.files}
        layout = json.loads(str(arrays.pop("layout")))
        if layout["key"] == key:
            return _decode(layout["result"], arrays)
    result = _scenario_task(*args)
    arrays: dict = {}
    layout = {"key": key, "result": _encode(result, arrays)}
    path.parent.mkdir(parents=True, exist_ok=True)
    save_npz(path, layout=np.array(json.dumps(layout)), **arrays)
    return result


def bench_reactive(
    trials: int = 50,
    *,
    model: CollisionModel | str | Path | None = None,
    settings: ScenarioSettings | None = None,
    controller_settings: ControllerSettings | None = None,
    json_path: str | Path | None = None,
    plot_path: str | Path | None = None,
    parked: int = 5,
    sensing: tuple[Sensing, ...] = tuple(Sensing),
    progress: bool = True,
    first: int = 0,
    free_space: bool = True,
    cache: str | Path | None = None,
) -> dict:
    """NEO and NEO-SS on scenarios first..first+trials-1 and ``parked`` parked ones, under each ``sensing``, and
    in free space (unless ``free_space`` is False); returns the benchmark JSON, written to ``json_path`` when given.

    ``first`` > 0 holds scenarios out: the controllers' settings were tuned on seeds 0..49, so a report on
    seeds 50.. is on scenarios they never saw. ``cache``: a folder where each finished scenario is kept, and read
    back by a later call with the same settings (and the same code: the folder does not know it), so a long run
    can go in pieces.

    ``model``: a CollisionModel, a model folder, or None for the shipped Panda model. ``plot_path``: where the
    distance / pose-error figure goes; None: beside ``json_path`` (same name, .png), or nowhere without one.
    Plotted: scenario 0, the first whose outcomes differ between the controllers, and the first parked one.
    """
    if trials < 1:
        raise InputError(f"trials must be >= 1; got {trials}")
    if parked < 0:
        raise InputError(f"parked must be >= 0; got {parked}")
    if first < 0 or first + trials > PARKED_SEEDS:
        raise InputError(f"first must be >= 0 with first + trials <= {PARKED_SEEDS} (parked seeds); got {first}")
    if not sensing:
        raise InputError(f"sensing must name at least one of {[m.value for m in Sensing]}")
    torch.set_num_threads(1)
    settings = settings or ScenarioSettings()
    controller_settings = controller_settings or ControllerSettings()
    if plot_path is None and json_path is not None:
        plot_path = Path(json_path).with_suffix(".png")
    given, folder = isinstance(model, CollisionModel), None if isinstance(model, CollisionModel) else model
    source = "given" if given else str(model or "shipped (models/panda)")
    model = model if given else _worker_model(None if folder is None else str(folder))
    load_start = os.getloadavg()
    draws = [(seed, False) for seed in range(first, first + trials)] + [(PARKED_SEEDS + i, True) for i in range(parked)]
    # one scenario per task: in-process by default, on Dask workers inside ``planner.parallel.where``; a given
    # CollisionModel travels with its tasks, a model folder is loaded once per worker
    model_ref = model if given else (None if folder is None else str(folder))
    kept = None if cache is None else str(cache)
    tasks = [(kept, seed, park, model_ref, settings, controller_settings, sensing, free_space) for seed, park in draws]
    results = parallel.current().map(_kept_task, tasks, desc="reactive scenarios", progress=progress)
    scenarios = [scenario for scenario, _, _, _ in results]
    exists = [exist for _, exist, _, _ in results]
    runs = {m: {name: [r[2][m][name] for r in results] for name in CONTROLLERS} for m in sensing}
    free = {name: [r[3][name] for r in results if name in r[3]] for name in CONTROLLERS}
    controllers = _controllers(model, controller_settings, sensing)[0]
    rows = {m: {name: _summary(r, exists) for name, r in runs[m].items()} for m in sensing}
    main = sensing[0]
    outcome = [{(runs[main][n][i].collided, runs[main][n][i].reached) for n in CONTROLLERS} for i in range(trials)]
    differs = [i for i in range(trials) if len(outcome[i]) > 1]
    columns = list(dict.fromkeys([0] + differs[:1] + ([trials] if parked else [])))
    titles = {
        i: f"scenario {scenarios[i].seed}" + (" (parked on the target)" if scenarios[i].parked else "") for i in columns
    }
    if plot_path is not None:
        lines = {
            i: {
                **{f"{n} ({main.value})": runs[main][n][i] for n in CONTROLLERS},
                **(
                    {"NEO-SS (camera)": runs[Sensing.CAMERA]["NEO-SS"][i]}
                    if Sensing.CAMERA in sensing and main is not Sensing.CAMERA
                    else {}
                ),
            }
            for i in columns
        }
        plot_runs(lines, plot_path, controller_settings, titles)
    learned = controllers[main]["NEO-SS"].limits[1]
    result = {
        "rows": rows[main],
        "sensing": main.value,
        "sensed": {m.value: rows[m] for m in sensing if m is not main},
        "free_space": {name: _free_summary(r, controller_settings) for name, r in free.items() if r},
        "scenarios": {
            "random": trials,
            "parked": parked,
            "reach_exists": int(sum(exists)),
            "no_reach_seeds": [sc.seed for sc, e in zip(scenarios, exists) if not e],
            "note": "no reach: from the naive arrival to the end a sphere stays within d_s of the tool bodies at the "
            "target (every configuration reaching the target pose has them there)",
        },
        "naive": {
            "collided": float(np.mean([sc.naive_collision_time is not None for sc in scenarios])),
            "reached": float(np.mean([sc.naive_reach_time is not None for sc in scenarios])),
            "note": "the same QP without obstacle rows, in free space; spheres are aimed at its motion",
        },
        "failing": {m.value: {name: rows[m][name]["failures"] for name in CONTROLLERS} for m in sensing},
        "settings": {
            "trials": trials,
            "first": first,
            "seeds": f"{first}..{first + trials - 1}"
            + (f" and parked {PARKED_SEEDS}..{PARKED_SEEDS + parked - 1}" if parked else ""),
            "parked": parked,
            "sensing": [m.value for m in sensing],
            "scenario": _settings_dict(settings),
            "controller": _settings_dict(controller_settings),
            "model": {
                "source": source,
                "self_collision_svm": model.selfcollision is not None,
                "dtype": str(model.dtype),
                "device": str(model.device),
            },
            "neoss_rows": f"worst point per (body part, cluster): {learned.parts.radii.shape[1]} parts per body, "
            f"{learned.candidates} network evaluations per (part, cluster)",
            "neo_cloud_rows": "the same worst points, the exact mesh distance (libigl AABB) in place of the network",
            "sensings": {
                "spheres": "NEO: exact primitives and velocities; NEO-SS: exact surface samples "
                f"({settings.points_per_sphere} per sphere per step)",
                "samples": f"surface samples, Gaussian noise of {settings.sample_noise} m per axis, both from points",
                "camera": f"{settings.cameras} depth cameras {settings.camera_pixels[0]}x{settings.camera_pixels[1]} "
                f"on a {settings.camera_radius} m circle at {settings.camera_height} m (noise 0.0005 z^2), "
                "segmented per sphere, the arm not cast; both from points",
            },
            "threads": torch.get_num_threads(),
            "success": "no exact obstacle contact and no exact self-collision at any step of the run, all scenarios",
            "reached": f"summed pose error below {controller_settings.threshold} (m + rad) within "
            f"{settings.duration} s, over the scenarios where a reach exists",
            "reached_and_free": "reached and collision-free, over the scenarios where a reach exists",
            "step_time": "controller.step only (kinematics, rows, QP), excluding the exact judge and the sensing",
            "min_distance_m": "median over runs of each run's minimum exact clearance (worst: the minimum)",
            "plot": str(plot_path) if plot_path is not None else None,
            "plot_seeds": [scenarios[i].seed for i in columns],
        },
        "machine": {**machine(), "loadavg_start": load_start, "loadavg_end": os.getloadavg()},
    }
    if json_path is not None:
        write_json(json_path, result)
    return result


def _ci(rate: dict | None) -> str:
    if rate is None:
        return "-"
    low, high = rate["ci95"]
    return f"{rate['rate']:.3f} [{low:.3f}, {high:.3f}] ({rate['count']}/{rate['of']})"


def markdown_table(result: dict) -> str:
    """The benchmark's rows as a Markdown table: per sensing and controller, the three rates with their 95 %
    Wilson intervals (count / scenarios), the step time (wall and thread CPU, median / p95) and the failed
    scenarios with their causes."""
    lines = [
        "| sensing | controller | collision-free | reached | reached and free | step ms wall med / p95 "
        "| step ms CPU med / p95 | failed (cause) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    tables = {result["sensing"]: result["rows"], **result["sensed"]}
    for sensing, rows in tables.items():
        for name, row in rows.items():
            ci = row["intervals"]
            failed = ", ".join(f"{seed} ({cause})" for seed, cause in row["failures"].items()) or "none"
            lines.append(
                f"| {sensing} | {name} | {_ci(ci['collision_free'])} | {_ci(ci['reached'])} "
                f"| {_ci(ci['reached_and_free'])} | {row['step_ms_median']:.2f} / {row['step_ms_p95']:.2f} "
                f"| {row['step_cpu_ms_median']:.2f} / {row['step_cpu_ms_p95']:.2f} | {failed} |"
            )
    return "\n".join(lines)


def run_scenario_cli(
    seed: int,
    controller: str,
    out: str,
    *,
    model: CollisionModel | str | Path | None = None,
    settings: ScenarioSettings | None = None,
    sensing: Sensing | str = Sensing.SPHERES,
) -> int:
    """Run scenario ``seed`` with ``controller`` ("NEO" or "NEO-SS") seeing the obstacles as ``sensing``, write
    the trajectory JSON to ``out``.

    Returns 0 when the run was collision-free, 1 when it collided (the JSON is written either way).
    """
    if controller not in CONTROLLERS:
        raise InputError(f"controller '{controller}' is not one of {CONTROLLERS}")
    try:
        sensing = Sensing(sensing)
    except ValueError:
        raise InputError(f"sensing '{sensing}' is not one of {[m.value for m in Sensing]}") from None
    torch.set_num_threads(1)
    settings = settings or ScenarioSettings()
    controller_settings = ControllerSettings()
    robot = model.robot if isinstance(model, CollisionModel) else Robot.load("panda")
    if controller == "NEO-SS" and not isinstance(model, CollisionModel):
        model = load_model(robot, folder=model)
    scenario = make_scenario(robot, seed, build_servo(robot, controller_settings), settings)
    built = _controller(controller, robot, model, controller_settings, sensing)
    run = simulate(robot, built, scenario, controller, settings, sensing)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    run.save(out)
    return 1 if run.collided else 0
