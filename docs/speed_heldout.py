"""Before / after on the same problems: ``planner.solve`` on MBM-format problem folders, primitives given (or, with
``--cloud rig`` / ``surface2k``, the cloud alone, as ``planner bench cloud`` makes it), one thread, warm in one
process, each success judged again on its executed 100 Hz samples against the true primitives (exact distance at
every sample, exact self-collision). Rig goals nearer the true surfaces than 5 mm are counted apart, as in
``planner bench cloud``. Runs against whichever ``planner`` is on the path, so an older commit can be measured with
the same script:

    git worktree add /tmp/old e11f5fd
    PYTHONPATH=/tmp/old .venv/bin/python docs/speed_heldout.py --json before.json FOLDER ...
    .venv/bin/python docs/speed_heldout.py --json after.json FOLDER ...

FOLDER: an MBM family folder (``problems/motionbenchmaker/box_panda``) or a generated one
(``planner problems generate ... --out DIR``; the benchmarks' cache: ``bench.generate.generated_folder``).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch

import planner
from planner.learned.model import shared_model
from planner.world.collision import SceneCollision
from planner.world.scene import load_mbm_family

SPLIT = ("seed", "optimise", "verify", "timing")


def judge(robot, obstacles, result) -> bool:
    """Whether any executed sample touches an obstacle or the robot itself."""
    scene = SceneCollision(robot, obstacles)
    return any(scene.clearance(q) <= 0.0 or robot.in_self_collision(q) for q in result.trajectory.q)


def summary(rows: list[dict]) -> dict:
    valid = [r for r in rows if r["status"] not in ("invalid_start", "invalid_goal") and not r.get("apart")]
    times = np.array([r["time_s"] for r in valid])
    slow = sorted(valid, key=lambda r: r["time_s"])[-max(1, len(valid) // 10) :] if valid else []
    total = sum(r["time_s"] for r in slow) or 1.0
    return {
        "problems": len(rows),
        "valid": len(valid),
        "solved": sum(r["success"] for r in valid),
        "false_successes": sum(r["success"] and r["touches"] for r in valid),
        "time_median_s": float(np.median(times)) if len(times) else None,
        "time_p95_s": float(np.percentile(times, 95)) if len(times) else None,
        "time_max_s": float(times.max()) if len(times) else None,
        "split_median_s": {k: float(np.median([r[k] for r in valid])) for k in SPLIT} if valid else None,
        "slowest_tenth": {
            "problems": [r["problem"] for r in slow],
            "time_median_s": float(np.median([r["time_s"] for r in slow])) if slow else None,
            "share": {k: sum(r[k] for r in slow) / total for k in SPLIT},
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+")
    parser.add_argument("--json", required=True)
    parser.add_argument("--cloud", choices=["rig", "surface2k"], help="plan from this cloud of the scene alone")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = shared_model("panda")
    rows = []
    for folder in args.folders:
        for index, p in enumerate(load_mbm_family(Path(folder))):
            apart = False
            if args.cloud:
                from planner.bench.cloud import RIG_CLOSE_GOAL, make_cloud

                cloud = make_cloud(p, args.cloud, seed=1000 + index)
                r = planner.solve(p.start, p.goal, cloud, robot=model)
                apart = args.cloud == "rig" and p.scene.clearance(model.robot, p.goal) < RIG_CLOSE_GOAL
            else:
                r = planner.solve(p.start, p.goal, robot=model, scene=p.scene)
            row = {"folder": Path(folder).name, "problem": p.name, "status": r.status, "success": bool(r.success)}
            row["apart"] = bool(apart)
            row["time_s"] = float(r.timings["total"])
            row.update({k: float(r.timings.get(k, 0.0)) for k in SPLIT})
            row["touches"] = bool(r.success and judge(model.robot, p.scene.obstacles, r))
            rows.append(row)
            print(f"{p.name} {r.status} {row['time_s']:.3f} s", flush=True)
    out = {"planner": planner.__file__, "when": time.strftime("%Y-%m-%d %H:%M:%S"), "rows": rows}
    folders = dict.fromkeys(r["folder"] for r in rows)
    out["summary"] = {f: summary([r for r in rows if r["folder"] == f]) for f in folders}
    out["summary"]["all"] = summary(rows)
    Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
