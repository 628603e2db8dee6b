"""``planner bench ik``: our collision-aware IK against Pinocchio's damped least-squares CLIK, side by side.

Goals are tool poses of random configurations: collision-free in the paper's complex scene (10 obstacles)
for "clutter", free of self-collision for "free". For each pose both solvers run in turn, with the same
tolerances, start and time budget (``IKSettings.time_limit`` per pose). Ours succeeds when a returned
solution is within tolerance by Pinocchio's FK and exactly collision-free (it verifies that itself); CLIK
succeeds when it reaches the tolerance within the joint limits, and its solutions are then judged by the
same exact geometry to count how many are in collision (with the obstacles or, in both scenes, itself).
Poses go in chunks of ``IK_CHUNK`` (one task each on ``parallel.current()``): each chunk starts with no remembered
IK solutions and CLIK restarts drawn from its own stream, so the results do not depend on where chunks run.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
import torch

from .. import parallel
from ..cache import Cache
from ..errors import InputError
from ..learned.model import CollisionModel, shared_model
from ..planning.ik import IKSettings, IKSolver
from ..planning.verify import PathChecker
from ..resources import problems_dir
from ..robot.arm import Robot
from ..world.scene import Scene, load_problems
from .common import machine

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])  # rad, the Panda's usual ready pose


def clik(
    robot: Robot,
    T_goal: np.ndarray,
    q0: np.ndarray,
    *,
    frame_id: int | None = None,
    position_tolerance: float = 1e-3,
    orientation_tolerance: float = 0.01,
    max_iter: int = 1000,
    damping: float = 1e-6,
) -> tuple[np.ndarray, bool, int]:
    """Pinocchio's CLIK loop from q0 (n,): q += J^+ (damped) log6 error, step 1, clipped to the joint limits.

    Returns the final q (n,), whether it is within the tolerances (m, rad), and the iterations used.
    """
    model, data = robot.model, robot.data
    fid = robot.tool_frame_id if frame_id is None else frame_id
    oMdes = pin.SE3(T_goal[:3, :3], T_goal[:3, 3])
    damping_matrix = damping * np.eye(6)
    q = q0.copy()
    for i in range(max_iter):
        pin.computeJointJacobians(model, data, robot.pin_q(q))  # FK and all joint Jacobians in one pass
        oMf = pin.updateFramePlacement(model, data, fid)
        iMd = oMf.actInv(oMdes)
        if (
            np.linalg.norm(oMdes.translation - oMf.translation) <= position_tolerance
            and np.linalg.norm(pin.log3(iMd.rotation)) <= orientation_tolerance
        ):
            return q, True, i
        err = pin.log6(iMd).vector
        J = -pin.Jlog6(iMd.inverse()) @ pin.getFrameJacobian(model, data, fid, pin.LOCAL)  # LOCAL, like log6
        v = -J.T @ np.linalg.solve(J @ J.T + damping_matrix, err)
        q = np.clip(q + v, robot.limit_lower, robot.limit_upper)  # pin.integrate, in one angle per joint
    return q, False, max_iter


def clik_restarts(
    robot: Robot, T_goal: np.ndarray, start: np.ndarray, budget: float, rng: np.random.Generator, **kwargs
) -> tuple[np.ndarray | None, int]:
    """CLIK from ``start``, then from uniform random configurations until one succeeds or ``budget`` s pass."""
    t0 = time.perf_counter()
    q0, restarts = start, 0
    while True:
        q, ok, _ = clik(robot, T_goal, q0, **kwargs)
        restarts += 1
        if ok:
            return q, restarts
        if time.perf_counter() - t0 > budget:
            return None, restarts
        q0 = robot.random_configurations(1, rng)[0]


def goal_configurations(
    robot: Robot, scene: Scene | None, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, int]:
    """(count, n) uniform configurations free of self-collision and, with a scene, clear of its obstacles.

    Also returns how many were drawn.
    """
    goals, drawn = [], 0
    while len(goals) < count:
        q = robot.random_configurations(1, rng)[0]
        drawn += 1
        if robot.in_self_collision(q):
            continue
        if scene is not None and robot.geometry.obstacle_clearance(q, scene.obstacles) <= 0:
            continue
        goals.append(q)
    return np.array(goals), drawn


def _times(times: list[float]) -> dict:
    return {
        "time_median_ms": float(1e3 * np.median(times)) if times else None,
        "time_p95_ms": float(1e3 * np.percentile(times, 95)) if times else None,
    }


IK_CHUNK = 50  # poses per task; each chunk starts with no remembered IK solutions and its own CLIK restart stream
_ik_solvers: Cache[tuple, IKSolver] = Cache(lambda key: IKSolver(*key), "bench ik solvers by (model, settings)")


def _ik_chunk(
    model: CollisionModel | None,
    scene: Scene | None,
    goals: np.ndarray,
    start: np.ndarray,
    settings: IKSettings,
    clik_seed: list[int],
) -> tuple[dict, dict]:
    """Ours and CLIK on the poses of ``goals`` (a task, on a Dask worker or here; ``model`` None: the shipped one,
    loaded once per process). The solver's NLPs are built by a warm-up solve first, then its memory is cleared,
    so a chunk's results do not depend on what the process solved before."""
    torch.set_num_threads(1)
    model = model or shared_model("panda")
    robot = model.robot
    solver = _ik_solvers((model, settings))
    checker = PathChecker(robot, scene.obstacles if scene is not None else None)
    solver.solve(robot.frame_pose(goals[0]), scene=scene, start=start)  # warm-up: builds the pose-only NLPs
    solver.forget()
    clik_rng = np.random.default_rng(clik_seed)
    ours = {"success": 0, "times": [], "attempts": [], "residual_mm": [], "rejected": {}}
    base = {"success": 0, "in_collision": 0, "times": [], "restarts": []}
    for qg in goals:
        T_goal = robot.frame_pose(qg)
        t0 = time.perf_counter()
        result = solver.solve(T_goal, scene=scene, start=start)
        ours["times"].append(time.perf_counter() - t0)
        ours["attempts"].append(result.attempts)
        ours["success"] += result.success
        if result.success:
            ours["residual_mm"].append(1e3 * result.best_residual[0])
        for why, count in result.rejected.items():
            ours["rejected"][why] = ours["rejected"].get(why, 0) + count
        t0 = time.perf_counter()
        q, restarts = clik_restarts(
            robot,
            T_goal,
            start,
            settings.time_limit,
            clik_rng,
            position_tolerance=settings.position_tolerance,
            orientation_tolerance=settings.orientation_tolerance,
        )
        base["times"].append(time.perf_counter() - t0)
        base["restarts"].append(restarts)
        if q is not None:
            base["success"] += 1
            base["in_collision"] += bool(robot.in_self_collision(q) or checker.clearance(q) <= 0)
    return ours, base


def bench_ik(
    poses: int = 1000,
    *,
    settings: IKSettings | None = None,
    model: CollisionModel | None = None,
    seed: int = 0,
    progress: bool = True,
) -> dict:
    """Success rate and median / 95th percentile time per pose, ours and CLIK, in clutter and without obstacles."""
    torch.set_num_threads(1)
    settings = settings or IKSettings()
    given = model is not None
    model = model or shared_model("panda")
    robot = model.robot
    scene = load_problems(problems_dir() / "complex.yaml")[0].scene
    rng = np.random.default_rng(seed)
    rows: dict = {"ours": {}, "clik": {}}
    info: dict = {}
    runner = parallel.current()
    if runner.distributed and given:
        raise InputError("bench_ik(model=...) runs in this process only: a loaded model does not go to Dask workers")
    for index, (name, sc) in enumerate((("clutter", scene), ("free", None))):
        goals, drawn = goal_configurations(robot, sc, poses, rng)
        checker = PathChecker(robot, sc.obstacles if sc is not None else None)
        start = READY if checker.clearance(READY) > 0 and not robot.in_self_collision(READY) else goals[0]
        ours = {"success": 0, "times": [], "attempts": [], "residual_mm": [], "rejected": {}}
        base = {"success": 0, "in_collision": 0, "times": [], "restarts": []}
        tasks = [
            (None if runner.distributed else model, sc, goals[part], start, settings, [seed + 1, index, chunk])
            for chunk, part in enumerate(parallel.chunks(len(goals), IK_CHUNK))
        ]
        for part_ours, part_base in runner.map(_ik_chunk, tasks, desc=f"bench ik {name}", progress=progress):
            for key in ("times", "attempts", "residual_mm"):
                ours[key] += part_ours[key]
            ours["success"] += part_ours["success"]
            for why, count in part_ours["rejected"].items():
                ours["rejected"][why] = ours["rejected"].get(why, 0) + count
            for key in ("success", "in_collision", "times", "restarts"):
                base[key] += part_base[key]
        rows["ours"][name] = {
            "poses": poses,
            "success": ours["success"] / poses,
            **_times(ours["times"]),
            "attempts_mean": float(np.mean(ours["attempts"])),
            "position_error_median_mm": float(np.median(ours["residual_mm"])) if ours["residual_mm"] else None,
            "rejected": ours["rejected"],
        }
        clik_row = {
            "poses": poses,
            "success": base["success"] / poses,
            **_times(base["times"]),
            "restarts_mean": float(np.mean(base["restarts"])),
        }
        clik_row["in_collision"] = base["in_collision"]  # solutions touching an obstacle or themselves (exact)
        clik_row["collision_free_success"] = (base["success"] - base["in_collision"]) / poses
        rows["clik"][name] = clik_row
        info[name] = {"configurations_drawn": drawn, "start": start.tolist()}
    cloud, _ = _ik_solvers((model, settings)).cloud_for(None, scene)
    return {
        "rows": rows,
        "settings": {k: getattr(settings, k) for k in settings.__dataclass_fields__},
        "scene": {"name": scene.name, "obstacles": len(scene.obstacles), "cloud_points": len(cloud)},
        "model": {"selfcollision": model.selfcollision is not None, "cutoff_m": settings.clearance + settings.margin},
        "clik": {"damping": 1e-6, "step": 1.0, "max_iter": 1000, "joint_limits": "clipped each step"},
        "goals": info,
        "machine": machine(),
        "threads": torch.get_num_threads(),
    }
