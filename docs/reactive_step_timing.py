"""NEO-SS's step time with and without issue 35's rows, interleaved in one process (docs/reactive.md).

    OMP_NUM_THREADS=1 .venv/bin/python docs/reactive_step_timing.py --seed 3 --repeats 2 --json out/step_timing.json

For each sensing, one scenario (a tuning seed) runs with NEO-SS as shipped (exact self rows, cloud radius) and
with both switched off (``self_rows=0, cloud_radius_every=0``: the rows before issue 35), alternately, on one
torch thread; both see the same observation stream. Reported: the step's wall and thread-CPU median and p95, and
the two new terms alone (the self rows' hull pass, the cloud radius when it is re-estimated) at the run's
configurations. On a shared machine the wall times are inflated; the CPU times less so.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np
import torch

from planner.bench.reactive import _worker_model
from planner.reactive.configuration import ArmConfiguration
from planner.reactive.controller import ControllerSettings, build_servo
from planner.reactive.neoss import CloudRadius, build_neoss
from planner.reactive.selfrows import ExactSelfDamper
from planner.reactive.sim import ObservationStream, ScenarioSettings, Sensing, make_scenario, simulate


def _stats(values: np.ndarray) -> dict:
    return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = _worker_model(None)
    robot, settings = model.robot, ScenarioSettings()
    after = ControllerSettings()
    before = replace(after, self_rows=0, cloud_radius_every=0)
    controllers = {"after": build_neoss(model, after), "before": build_neoss(model, before)}
    scenario = make_scenario(robot, args.seed, build_servo(robot, after), settings)
    out: dict = {"seed": args.seed, "repeats": args.repeats, "threads": torch.get_num_threads(), "sensing": {}}
    configurations = None
    for sensing in Sensing:
        stream = ObservationStream(scenario, sensing, settings)
        wall: dict = {name: [] for name in controllers}
        cpu: dict = {name: [] for name in controllers}
        for _ in range(args.repeats):
            for name, controller in controllers.items():
                run = simulate(robot, controller, scenario, "NEO-SS", settings, sensing, stream)
                wall[name].append(run.step_ms)
                cpu[name].append(run.step_cpu_ms)
                configurations = run.q if configurations is None else configurations
        out["sensing"][sensing.value] = {
            name: {"wall_ms": _stats(np.concatenate(wall[name])), "cpu_ms": _stats(np.concatenate(cpu[name]))}
            for name in controllers
        }
        print(sensing.value, json.dumps(out["sensing"][sensing.value]), flush=True)
    damper = ExactSelfDamper(robot, after.exact_self, after.self_rows)
    conf = ArmConfiguration(robot)
    times = []
    for q in configurations:
        conf.update(q)
        start = time.perf_counter()
        damper.compute_qp_inequalities(conf, None)
        times.append(time.perf_counter() - start)
    out["exact_self_rows_ms"] = _stats(1e3 * np.array(times))
    cloud = ObservationStream(scenario, Sensing.CAMERA, settings).at(0).points
    radius, times = CloudRadius(every=1), []
    for _ in range(200):
        start = time.perf_counter()
        radius(cloud)
        times.append(time.perf_counter() - start)
    out["cloud_radius_ms"] = {**_stats(1e3 * np.array(times)), "points": len(cloud), "every_steps": 25}
    print(json.dumps({k: out[k] for k in ("exact_self_rows_ms", "cloud_radius_ms")}), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
