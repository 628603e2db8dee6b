"""Pose goals vs joint goals on the paper's scenes: the same problems, the goal given both ways."""

from __future__ import annotations

import numpy as np
import torch

from .. import parallel
from ..learned.model import shared_model
from ..planning.solver import solve
from ..resources import problems_dir
from ..world.scene import load_problems
from .common import machine


def _pose_goal_problem(p) -> tuple[tuple[bool, float], tuple[bool, float]]:
    """(success, s) with the joint goal and with its tool pose (a task); the IK memory is cleared first, so the pose
    goal's result is the same whichever process runs it after whatever else."""
    from ..planning.ik import forget_solutions

    torch.set_num_threads(1)
    model = shared_model("panda")
    forget_solutions()
    rj = solve(p.start, p.goal, robot=model, scene=p.scene)
    rp = solve(p.start, model.robot.frame_pose(p.goal), robot=model, scene=p.scene)
    return (rj.success, rj.timings["total"]), (rp.success, rp.timings["total"])


def bench_pose_goals(problems: int = 10) -> dict:
    """Success and time of ``solve`` with the goal as joint configuration and as its tool pose (4x4); one task per
    problem on ``parallel.current()``."""
    rows = {}
    for scene in ("simple", "complex"):
        tasks = [(p,) for p in load_problems(problems_dir() / f"{scene}.yaml")[:problems]]
        outcomes = parallel.current().map(_pose_goal_problem, tasks, desc=f"bench posegoal {scene}")
        joint, pose = [o[0] for o in outcomes], [o[1] for o in outcomes]
        tj, tp = np.median([t for _, t in joint]), np.median([t for _, t in pose])
        rows[scene] = {
            "problems": len(joint),
            "joint_goal": {"success": float(np.mean([s for s, _ in joint])), "time_median_s": float(tj)},
            "pose_goal": {"success": float(np.mean([s for s, _ in pose])), "time_median_s": float(tp)},
            "time_ratio_pose_over_joint": float(tp / tj),
        }
    return {"rows": rows, "machine": machine(), "threads": 1}
