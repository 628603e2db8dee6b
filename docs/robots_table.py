"""The arms table of docs/robots.md: load, FK against Pinocchio, a tiny SDF + SVM, verified plans with it.

Run (pinned to one core, data cached in a fresh folder so that the training times include the data):

    PLANNER_CACHE=$(mktemp -d) OMP_NUM_THREADS=1 taskset -c 0 python docs/robots_table.py

Per arm: the number of joints and which are continuous; FK: the largest entry of (our FK - Pinocchio's) over the
body transforms at 50 random configurations, continuous joints drawn in [-3 turns, 3 turns] (batched NumPy,
CasADi and torch float64 FK against ``pin.framesForwardKinematics`` at ``Robot.pin_q(q)``); the tiny model: an
SDF of 2,000 points per body trained for 1 epoch and an SVM of 2,000 configurations per split
(``train_small_model``), as the tests train; plans: free space, 3 problems between
random self-collision-free configurations (on a robot with continuous joints the first one starts at 3.0 rad
and ends at -3.0 rad: across +-pi), counted when ``solve`` returns ``success`` (exact verification).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import torch

import planner
from planner.learned.sdf.pipeline import train_small_model
from planner.planning.timing import TimingOptions
from planner.resources import example_robot_data_share
from planner.robot.limits import TABLE as LIMITS_TABLE

torch.set_num_threads(1)
ERD = example_robot_data_share() / "example-robot-data" / "robots"
ARMS = {
    "panda": "panda",
    "ur5": "ur5",
    "xarm7": "xarm7",
    "z1": ERD / "z1_description" / "urdf" / "z1.urdf",
    "kinova": ERD / "kinova_description" / "robots" / "kinova.urdf",
}
TIMING = TimingOptions(acceleration=(3.14,), jerk=(100.0,))  # for arms without a table entry (z1, kinova)


def fk_error(robot: planner.Robot, rng: np.random.Generator) -> float:
    Q = robot.random_configurations(50, rng)
    Q[:, robot.continuous] = rng.uniform(-6 * np.pi, 6 * np.pi, (50, int(robot.continuous.sum())))
    data = robot.model.createData()
    batch = robot.batch_kinematics(Q)[0]
    torch_poses = robot.fk_torch(torch.as_tensor(Q)).numpy()
    worst = 0.0
    for b, q in enumerate(Q):
        pin.framesForwardKinematics(robot.model, data, robot.pin_q(q))
        ref = np.array([data.oMf[body.frame_id].homogeneous for body in robot.bodies_info])
        casadi = np.array([np.array(T) for T in robot.fk_casadi(q)])
        worst = max(worst, *(float(np.abs(P - ref).max()) for P in (batch[b], casadi, torch_poses[b])))
    return worst


def free_configuration(robot: planner.Robot, rng: np.random.Generator) -> np.ndarray:
    """The configuration of most self-clearance among 50 random ones, its tool above the floor."""
    candidates = [q for q in robot.random_configurations(50, rng) if robot.frame_pose(q)[2, 3] > 0.1]
    return max(candidates, key=robot.geometry.self_clearance)


def row(name: str, spec, folder: Path) -> dict:
    out = {"arm": name}
    try:
        robot = planner.Robot.load(spec)
    except planner.PlannerError as exc:
        return out | {"loads": f"no: {exc}"}
    rng = np.random.default_rng(0)
    continuous = [int(j) + 1 for j in np.flatnonzero(robot.continuous)]
    out |= {"joints": f"{robot.n} ({', '.join(map(str, continuous)) or 'none'})", "loads": "yes"}
    out["fk"] = f"{fk_error(robot, rng):.1e}"
    t0 = time.perf_counter()
    model_folder = folder / name
    train_small_model(robot, model_folder)
    model = planner.load_model(robot, folder=model_folder)
    sc = model.selfcollision
    verdict = sc.metadata["accuracy"]["test"]["verdict"]
    out["train"] = (
        f"{time.perf_counter() - t0:.1f} s, {len(sc.dual_coef)} SV, test caught {verdict['caught']:.2f} "
        f"kept {verdict['kept']:.2f}"
    )
    options = planner.PlanOptions() if robot.name in LIMITS_TABLE else planner.PlanOptions(timing=TIMING)
    verified, times, travel = 0, [], ""
    for i in range(3):
        start, goal = free_configuration(robot, rng), free_configuration(robot, rng)
        if i == 0 and robot.continuous.any():
            j = int(np.flatnonzero(robot.continuous)[0])
            start[j], goal[j] = 3.0, -3.0
        t0 = time.perf_counter()
        result = planner.solve(start, goal, robot=model, options=options)
        times.append(time.perf_counter() - t0)
        verified += bool(result.success)
        if i == 0 and robot.continuous.any() and result.success:
            net, path = result.q[-1, j] - result.q[0, j], np.abs(np.diff(result.q[:, j])).sum()
            travel = f"; joint {j + 1} 3.0 -> -3.0 rad: net {net:+.3f} rad, path {path:.3f} rad (the long way: 6)"
    out["plans"] = f"{verified}/3 verified, {np.median(times):.1f} s median{travel}"
    return out


def main() -> None:
    names = sys.argv[1:] or list(ARMS)
    with tempfile.TemporaryDirectory() as tmp:
        rows = [row(name, ARMS[name], Path(tmp)) for name in names]
    print("| arm | joints (continuous) | loads | FK max error vs Pinocchio | tiny SDF+SVM train | verified plan |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        cells = [r.get(k, "-") for k in ("arm", "joints", "loads", "fk", "train", "plans")]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
