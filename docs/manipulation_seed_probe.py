"""The upright carry's seed measures, on the problems the manipulation rules were tuned on (MBM 0001-0004 of every
family, primitives): the whole pick and place with ``PlanOptions`` defaults, or one seed option switched off.

    python docs/manipulation_seed_probe.py none              # the defaults
    python docs/manipulation_seed_probe.py project_seed      # no projection of the seed onto the constraint rows
    python docs/manipulation_seed_probe.py tool_line_seed    # no straight tool line tried before OMPL
"""

import sys

import numpy as np
import torch

import planner
from planner.bench.manipulation import TUNED_ON, _valid_goal, load_mbm_family_range, pick_and_place
from planner.world.scene import mbm_families

torch.set_num_threads(1)
flag = sys.argv[1] if len(sys.argv) > 1 else "none"
options = planner.PlanOptions(**({} if flag == "none" else {flag: False}))
rows = [
    pick_and_place(p, "primitives", options=options)
    for family in mbm_families()
    for p in load_mbm_family_range(family, 0, TUNED_ON)
    if _valid_goal(p)
]
carries = [r["stages"]["carry"] for r in rows if "carry" in r["stages"]]
times = [c["time_s"] for c in carries if c["ok"]]
print(
    f"{flag} off: tasks {sum(r['success'] for r in rows)} / {len(rows)}, carries {len(times)} / {len(carries)}, "
    f"carry median {np.median(times):.3f} s"
)
