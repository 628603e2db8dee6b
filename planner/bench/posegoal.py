"""Pose goals vs joint goals on the paper's scenes: the same problems, the goal given both ways."""

from __future__ import annotations

import numpy as np
import torch

from ..learned.model import shared_model
from ..planning.solver import solve
from ..resources import problems_dir
from ..world.scene import load_problems
from .common import machine


def bench_pose_goals(problems: int = 10) -> dict:
    """Success and time of ``solve`` with the goal as joint configuration and as its tool pose (4x4)."""
    torch.set_num_threads(1)
    model = shared_model("panda")
    rows = {}
    for scene in ("simple", "complex"):
        joint, pose = [], []
        for p in load_problems(problems_dir() / f"{scene}.yaml")[:problems]:
            rj = solve(p.start, p.goal, robot=model, scene=p.scene)
            rp = solve(p.start, model.robot.frame_pose(p.goal), robot=model, scene=p.scene)
            joint.append((rj.success, rj.timings["total"]))
            pose.append((rp.success, rp.timings["total"]))
        tj, tp = np.median([t for _, t in joint]), np.median([t for _, t in pose])
        rows[scene] = {
            "problems": len(joint),
            "joint_goal": {"success": float(np.mean([s for s, _ in joint])), "time_median_s": float(tj)},
            "pose_goal": {"success": float(np.mean([s for s, _ in pose])), "time_median_s": float(tp)},
            "time_ratio_pose_over_joint": float(tp / tj),
        }
    return {"rows": rows, "machine": machine(), "threads": 1}
