"""The generator's figures in docs/generator.md: per family, time per problem, the share of scene draws that gave a
valid grasp, the goals' exact clearance against the shipped goals', and `planner.solve` on the first few.

    OMP_NUM_THREADS=1 .venv/bin/python docs/generator_figures.py [--count 10] [--seed 0] [--solve 3] [--json F]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

import planner
from planner.bench import generate as gen
from planner.bench.manipulation import grasp_target
from planner.files import write_json
from planner.planning.verify import PathChecker
from planner.robot.arm import shared_robot
from planner.world.scene import load_mbm_family, load_mbm_problem


def _mm(values: list[float]) -> dict[str, float]:
    v = 1e3 * np.asarray(values)
    return {"min": round(float(v.min()), 1), "median": round(float(np.median(v)), 1), "max": round(float(v.max()), 1)}


def shipped_clearances(family: str, robot) -> dict:
    """The shipped goals' exact clearance (mm) to the scene less the grasped object, and to that object."""
    rest, target, valid = [], [], 0
    for p in load_mbm_family(gen.shipped_root() / family):
        name = grasp_target(p, robot)
        held = [o for o in p.scene.obstacles if o.name == name]
        rest.append(PathChecker(robot, [o for o in p.scene.obstacles if o.name != name]).clearance(p.goal))
        target.append(PathChecker(robot, held).clearance(p.goal))
        valid += PathChecker(robot, p.scene.obstacles).valid(p.goal)
    return {"rest_mm": _mm(rest), "target_mm": _mm(target), "valid_goals": valid}


def family_figures(family: str, count: int, seed: int, solve: int, folder: Path, robot) -> dict:
    """Generate ``count`` problems (timed one by one), then plan the first ``solve`` of them."""
    runs, problems = [], []
    for index in range(count):
        g = gen.generate_one(family, seed, index)
        runs.append(g)
        problems.append(load_mbm_problem(*gen.write_problem(folder / family, index + 1, g)))
    draws = sum(g.draws for g in runs)
    with_start = draws - sum(g.failures["start"] for g in runs)
    solved = []
    for p in problems[:solve]:
        t0 = time.perf_counter()
        result = planner.solve(p.start, p.goal, scene=p.scene)
        solved.append({"problem": p.name, "status": result.status, "seconds": round(time.perf_counter() - t0, 2)})
    seconds = [g.seconds for g in runs]
    return {
        "problems": count,
        "seconds_per_problem": {"mean": round(float(np.mean(seconds)), 2), "max": round(float(np.max(seconds)), 2)},
        "draws": draws,
        "start_failures": draws - with_start,
        "grasp_share": round(count / with_start, 3),  # draws with a valid start that gave a valid grasp
        "ik_calls": sum(g.ik_calls for g in runs),
        "targets": sorted({g.target for g in runs}),
        "goal_rest_mm": _mm([g.goal_clearance for g in runs]),
        "goal_target_mm": _mm([g.target_clearance for g in runs]),
        "shipped": shipped_clearances(family, robot),
        "solve": solved,
    }


def markdown(figures: dict) -> str:
    lines = [
        "| family | s / problem (mean, max) | draws with a valid grasp | goal clearance to the rest, mm (min / median"
        " / max): generated; shipped | to the target, mm: generated; shipped | solve |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for family, f in figures["families"].items():

        def trio(d: dict) -> str:
            return f"{d['min']} / {d['median']} / {d['max']}"

        ok = sum(s["status"] == "success" for s in f["solve"])
        lines.append(
            f"| {family} | {f['seconds_per_problem']['mean']}, {f['seconds_per_problem']['max']} | "
            f"{f['problems']}/{f['draws'] - f['start_failures']} ({100 * f['grasp_share']:.0f} %) | "
            f"{trio(f['goal_rest_mm'])}; {trio(f['shipped']['rest_mm'])} | "
            f"{trio(f['goal_target_mm'])}; {trio(f['shipped']['target_mm'])} | {ok}/{len(f['solve'])} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--solve", type=int, default=3)
    parser.add_argument("--families", default=",".join(gen.FAMILIES))
    parser.add_argument("--json", help="write the figures here too")
    args = parser.parse_args()
    robot = shared_robot("panda")
    figures = {"count": args.count, "seed": args.seed, "generator_version": gen.GENERATOR_VERSION, "families": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for family in args.families.split(","):
            figures["families"][family] = family_figures(family, args.count, args.seed, args.solve, Path(tmp), robot)
            print(family, json.dumps(figures["families"][family]), flush=True)
    print(markdown(figures))
    if args.json:
        write_json(args.json, figures)


if __name__ == "__main__":
    main()
