"""Re-count a ``planner bench cloud`` JSON's valid goals with the current rule (``planner.bench.cloud``: a goal
outside the joint limits or in self-collision is counted apart too) and rewrite its summaries; rows unchanged
otherwise. Used once on docs/bench_cloud_{a,b}.json, whose run predates the rule (table_under_pick 0003's goal
has joint 4 at -0.0428 rad, above the Panda's -0.0698 limit).

    python docs/recount_cloud.py docs/bench_cloud_a.json docs/bench_cloud_b.json
"""

import json
import sys

import numpy as np

import planner
from planner.bench.cloud import RIG_CLOSE_GOAL, _summaries
from planner.files import write_json
from planner.world.scene import load_mbm_family

robot = planner.Robot.load("panda")
for path in sys.argv[1:]:
    with open(path) as file:
        result = json.load(file)
    goals = {}
    for row in result["rows"]:
        family, index = row["problem"].split("/")
        if row["problem"] not in goals:
            goal = load_mbm_family(family)[int(index) - 1].goal
            inside = bool(np.all((goal >= robot.limit_lower) & (goal <= robot.limit_upper)))
            goals[row["problem"]] = inside and not robot.in_self_collision(goal)
        true_goal = row["goal_true_clearance_m"]
        rig_close = row["source"] == "rig" and true_goal < RIG_CLOSE_GOAL
        row["counted_apart"] = bool(not goals[row["problem"]] or true_goal <= 0 or rig_close)
    sources = tuple(dict.fromkeys(row["source"] for row in result["rows"]))
    result["summary"] = _summaries(result["rows"], sources)
    write_json(path, result)
    print(path, {s: result["summary"][s]["all"] for s in sources})
