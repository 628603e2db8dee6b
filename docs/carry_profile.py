"""The carry stage alone, with and without the upright constraint, on shipped MBM problems (the tuning set), from the
carry endpoints that ``planner bench manipulation`` wrote into docs/bench_manipulation.json: the time ratio per
problem (the second of two solves each, so no first-call cost) and the median.

    OMP_NUM_THREADS=1 .venv/bin/python docs/carry_profile.py [problems]
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace

import numpy as np
import torch

from planner.bench.manipulation import UPRIGHT, grasp_target
from planner.learned.model import shared_model
from planner.planning.constraints import Orientation
from planner.planning.solver import solve
from planner.world.attached import attach_from_scene
from planner.world.scene import Scene, load_mbm_family, mbm_root


def carry_ratio(row: dict, families: dict) -> float:
    """Constrained / unconstrained time of one problem's carry (second solve of each)."""
    family, number = row["problem"].split("/")
    if family not in families:
        families[family] = load_mbm_family(mbm_root() / family)
    problem = families[family][int(number) - 1]
    model = shared_model(problem.robot)
    arm = model.robot
    world = list(problem.scene.obstacles)
    name = grasp_target(problem, arm)
    held, rest = attach_from_scene(Scene(world), name, problem.goal, robot=arm)
    clean = replace(held, allowed_obstacles=())
    target = next(o for o in world if o.name == name)
    axis_tool = arm.frame_pose(problem.goal)[:3, :3].T @ target.pose[:3, 2]
    a, b = map(np.array, row["carry_endpoints"])
    upright = (Orientation(axis_tool, (0, 0, 1), UPRIGHT, name="upright"),)
    totals = {}
    for key, constraints in (("free", ()), ("upright", upright)):
        for _ in range(2):
            result = solve(a, b, robot=model, attached=(clean,), constraints=constraints, scene=rest)
        totals[key] = result.timings["total"]
        print(f"  {key}: {result.status}, {result.timings['total']:.3f} s, {result.info.get('iterations')} iterations")
    return totals["upright"] / totals["free"]


def main(count: int = 30) -> None:
    torch.set_num_threads(1)
    with open("docs/bench_manipulation.json") as f:
        rows = [r for r in json.load(f)["rows"]["primitives"]["problems"] if r.get("carry_endpoints")]
    rows = rows[:: max(1, len(rows) // count)][:count]
    families: dict = {}
    ratios = []
    for row in rows:
        print(row["problem"])
        ratios.append(carry_ratio(row, families))
        print(f"  ratio {ratios[-1]:.2f}")
    print(f"median ratio over {len(ratios)} carries: {np.median(ratios):.2f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 30)
