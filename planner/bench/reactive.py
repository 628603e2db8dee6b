"""The reactive benchmark: NEO vs NEO-SS on the same moving-sphere scenarios (SDF-SC Fig. 7 and §IV-C).

``bench_reactive`` runs both controllers on ``trials`` scenarios (seeds 0..trials-1) and writes JSON;
``run_scenario_cli`` runs one scenario with one controller and writes its trajectory. Step times are
the controller alone (kinematics, obstacle rows, QP) on one torch thread, as wall time and as the
thread's CPU time (the honest number on a shared machine); the exact collision judge is not timed.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from enum import Enum
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from ..errors import InputError
from ..files import save_figure, write_json
from ..learned.model import CollisionModel, load_model
from ..reactive.controller import ControllerSettings, ReactiveController, build_servo
from ..reactive.neo import build_neo
from ..reactive.neoss import build_neoss
from ..reactive.sim import RunResult, ScenarioSettings, make_scenario, simulate
from ..robot.arm import Robot
from .common import machine

CONTROLLERS = ("NEO", "NEO-SS")


def _settings_dict(settings) -> dict:
    """A settings dataclass as JSON-ready values (enums by value)."""
    return json.loads(json.dumps(asdict(settings), default=lambda v: v.value if isinstance(v, Enum) else str(v)))


def _controller(
    name: str, robot: Robot, model: CollisionModel | None, settings: ControllerSettings
) -> ReactiveController:
    if name == "NEO":
        return build_neo(robot, settings)
    if name == "NEO-SS":
        return build_neoss(model if model is not None else load_model(robot), settings)
    raise InputError(f"controller '{name}' is not one of {CONTROLLERS}")


def _summary(runs: list[RunResult]) -> dict:
    """One controller's row: success = no collision (obstacle or self) over the whole run."""
    wall = np.concatenate([r.step_ms for r in runs])
    cpu = np.concatenate([r.step_cpu_ms for r in runs])
    minima = np.array([r.clearance.min() for r in runs])
    return {
        "success": float(np.mean([r.success for r in runs])),
        "reached": float(np.mean([r.reached for r in runs])),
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
        "collided_seeds": [r.seed for r in runs if r.collided],
    }


def plot_distance(runs: dict[str, RunResult], path: str | Path, settings: ControllerSettings) -> Path:
    """Exact minimum robot-obstacle distance over time for one scenario, one line per controller (Fig. 7a)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for name, run in runs.items():
        label = f"{name} ({'collided' if run.collided else 'no collision'})"
        ax.plot(run.t, run.clearance, label=label)
        if run.collided:
            ax.plot(run.t[-1], run.clearance[-1], "x", color=ax.lines[-1].get_color())
    ax.axhline(settings.obstacles.influence, color="grey", ls=":", lw=0.8, label="d_i")
    ax.axhline(settings.obstacles.stop, color="grey", ls="--", lw=0.8, label="d_s")
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("min distance to obstacles (m)")
    ax.set_ylim(min(-0.01, min(r.clearance.min() for r in runs.values())), 1.25 * settings.obstacles.influence)
    seed = next(iter(runs.values())).seed
    ax.set_title(f"scenario {seed}: exact robot-obstacle distance")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def bench_reactive(
    trials: int = 50,
    *,
    model: CollisionModel | str | Path | None = None,
    settings: ScenarioSettings | None = None,
    controller_settings: ControllerSettings | None = None,
    json_path: str | Path | None = None,
    plot_path: str | Path | None = "docs/reactive_distance.png",
    progress: bool = True,
) -> dict:
    """NEO and NEO-SS on scenarios 0..trials-1; returns (and optionally writes) the benchmark JSON.

    ``model``: a CollisionModel, a model folder, or None for the shipped Panda model. The plotted
    scenario is the first whose outcomes differ between the controllers, else scenario 0.
    """
    if trials < 1:
        raise InputError(f"trials must be >= 1; got {trials}")
    torch.set_num_threads(1)
    settings = settings or ScenarioSettings()
    controller_settings = controller_settings or ControllerSettings()
    robot = model.robot if isinstance(model, CollisionModel) else Robot.load("panda")
    source = "given" if isinstance(model, CollisionModel) else str(model or "shipped (models/panda)")
    if not isinstance(model, CollisionModel):
        model = load_model(robot, folder=model)
    load_start = os.getloadavg()
    servo = build_servo(robot, controller_settings)
    controllers = {name: _controller(name, robot, model, controller_settings) for name in CONTROLLERS}
    runs: dict[str, list[RunResult]] = {name: [] for name in CONTROLLERS}
    naive_hit, naive_reached = [], []
    for seed in tqdm(range(trials), desc="reactive scenarios", disable=not progress):
        scenario = make_scenario(robot, seed, servo, settings)
        naive_hit.append(scenario.naive_collision_time is not None)
        naive_reached.append(scenario.naive_reach_time is not None)
        for name, controller in controllers.items():
            runs[name].append(simulate(robot, controller, scenario, name, settings))
    rows = {name: _summary(r) for name, r in runs.items()}
    learned = controllers["NEO-SS"].limits[1]
    differs = [i for i in range(trials) if len({runs[n][i].collided for n in CONTROLLERS}) > 1]
    plot_seed = differs[0] if differs else 0
    if plot_path is not None:
        plot_distance({n: runs[n][plot_seed] for n in CONTROLLERS}, plot_path, controller_settings)
    result = {
        "rows": rows,
        "naive": {
            "collided": float(np.mean(naive_hit)),
            "reached": float(np.mean(naive_reached)),
            "note": "the same QP without obstacle rows; spheres are aimed at its motion",
        },
        "settings": {
            "trials": trials,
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
            "threads": torch.get_num_threads(),
            "success": "no exact obstacle contact and no exact self-collision at any step of the run",
            "reached": f"summed pose error below {controller_settings.threshold} within {settings.duration} s",
            "step_time": "controller.step only (kinematics, rows, QP), excluding the exact judge",
            "min_distance_m": "median over runs of each run's minimum exact clearance (worst: the minimum)",
            "plot_seed": plot_seed,
        },
        "machine": {**machine(), "loadavg_start": load_start, "loadavg_end": os.getloadavg()},
    }
    if json_path is not None:
        write_json(json_path, result)
    return result


def run_scenario_cli(
    seed: int,
    controller: str,
    out: str,
    *,
    model: CollisionModel | str | Path | None = None,
    settings: ScenarioSettings | None = None,
) -> int:
    """Run scenario ``seed`` with ``controller`` ("NEO" or "NEO-SS"), write the trajectory JSON to ``out``.

    Returns 0 when the run was collision-free, 1 when it collided (the JSON is written either way).
    """
    if controller not in CONTROLLERS:
        raise InputError(f"controller '{controller}' is not one of {CONTROLLERS}")
    torch.set_num_threads(1)
    settings = settings or ScenarioSettings()
    controller_settings = ControllerSettings()
    robot = model.robot if isinstance(model, CollisionModel) else Robot.load("panda")
    if controller == "NEO-SS" and not isinstance(model, CollisionModel):
        model = load_model(robot, folder=model)
    scenario = make_scenario(robot, seed, build_servo(robot, controller_settings), settings)
    run = simulate(robot, _controller(controller, robot, model, controller_settings), scenario, controller, settings)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    run.save(out)
    return 1 if run.collided else 0
