"""Profile ``planner.solve`` on MotionBenchMaker problems: `python docs/profile_solve.py FIRST STOP OUT.prof`
profiles problems FIRST..STOP-1 of every family (warm: one solve first) and prints the split per problem and the
top functions by internal time (docs/profile_trajopt.md)."""

import cProfile
import pstats
import sys

import numpy as np

import planner
from planner.resources import problems_dir
from planner.world.scene import load_mbm_family

first, stop, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
root = problems_dir() / "motionbenchmaker"
problems = [p for family in sorted(root.iterdir()) if family.is_dir() for p in load_mbm_family(family)[first:stop]]
warm = problems[0]
planner.solve(warm.start, warm.goal, robot=warm.robot, scene=warm.scene)
profile, rows = cProfile.Profile(), []
profile.enable()
for p in problems:
    r = planner.solve(p.start, p.goal, robot=p.robot, scene=p.scene)
    rows.append((p.name, r.status, r.timings))
profile.disable()
for name, status, timings in rows:
    print(name, status, {k: round(v, 2) for k, v in timings.items()})
solved = [t["total"] for _, status, t in rows if status == "success"]
print(f"median {np.median(solved):.2f} s over {len(solved)} solved of {len(rows)}")
profile.dump_stats(out)
pstats.Stats(out).sort_stats("tottime").print_stats(20)
