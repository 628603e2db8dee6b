"""The arms table of docs/arms.md: every serial arm of example-robot-data from its URDF alone, through the planner.

Run (one thread, niced, data cached in a fresh folder so that the training times include the data):

    PLANNER_CACHE=$(mktemp -d) OMP_NUM_THREADS=1 nice -n 5 python docs/robots_table.py [--json F] [ARM ...]

Per arm: how it is loaded (a named robot, or ``planner.Robot.load(urdf)`` with nothing else: the SRDF beside it
when there is one, the default tool frame, no locked joints), its joints and which are continuous, where its
limits come from (``planner.robot.limits``: "urdf", the table or the rule); FK: the largest entry of (our FK -
Pinocchio's) over the body transforms at 50 random configurations, continuous joints drawn in [-3 turns, 3 turns]
(batched NumPy, CasADi and torch float64 FK against ``pin.framesForwardKinematics`` at ``Robot.pin_q(q)``); the
tiny model: an SDF of 2,000 points per body trained for 1 epoch and an SVM of 2,000 configurations per split
(``train_small_model``), as the tests train; plans: free space, 3 problems between random self-collision-free
configurations (on a robot with continuous joints the first one starts at 3.0 rad and ends at -3.0 rad: across
+-pi), with the default ``PlanOptions()`` (no acceleration or jerk given), counted when ``solve`` returns
``success`` (exact verification) with a timed trajectory within its limits.

``ARMS`` and ``EXCLUDED`` between them name every URDF in example-robot-data (tests/test_arms.py holds it).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import torch

import planner
from planner.learned.sdf.pipeline import train_small_model
from planner.resources import example_robot_data_share
from planner.robot.limits import DefaultLimitsWarning

torch.set_num_threads(1)
ERD = example_robot_data_share() / "example-robot-data" / "robots"

# name -> (how it is given to Robot.load, kind): a robot name or a URDF path under example-robot-data's robots/
ARMS: dict[str, tuple[str, str]] = {
    "panda": ("panda", "arm (named; fingers locked at 0.04 m)"),
    "ur5": ("ur5", "arm (named)"),
    "xarm7": ("xarm7", "arm (named)"),
    "kinova": ("kinova", "arm (named; no table: the rule)"),
    "panda.urdf": ("panda_description/urdf/panda.urdf", "arm, fingers as joints"),
    "panda_collision.urdf": ("panda_description/urdf/panda_collision.urdf", "arm, fingers as joints"),
    "z1": ("z1_description/urdf/z1.urdf", "arm + gripper joint"),
    "ur3": ("ur_description/urdf/ur3_joint_limited_robot.urdf", "arm"),
    "ur3_robot": ("ur_description/urdf/ur3_robot.urdf", "arm (+-2 pi joints)"),
    "ur3_gripper": ("ur_description/urdf/ur3_gripper.urdf", "arm + fixed gripper"),
    "ur5.urdf": ("ur_description/urdf/ur5_joint_limited_robot.urdf", "arm (the named ur5's URDF)"),
    "ur5_robot": ("ur_description/urdf/ur5_robot.urdf", "arm (+-2 pi joints)"),
    "ur5_gripper": ("ur_description/urdf/ur5_gripper.urdf", "arm + fixed gripper"),
    "ur10": ("ur_description/urdf/ur10_joint_limited_robot.urdf", "arm"),
    "ur10_robot": ("ur_description/urdf/ur10_robot.urdf", "arm (+-2 pi joints)"),
    "xarm7.urdf": ("xarm_description/urdf/xarm7.urdf", "arm"),
    "kinova.urdf": ("kinova_description/robots/kinova.urdf", "arm"),
    "so100": ("so_arm_description/urdf/so100.urdf", "arm + jaw joint"),
    "so101": ("so_arm_description/urdf/so101.urdf", "arm + jaw joint"),
    "talos_left_arm": ("talos_data/robots/talos_left_arm.urdf", "humanoid's arm alone + gripper joint"),
    "finger_edu": ("finger_edu_description/robots/finger_edu.urdf", "3-joint finger (TriFinger)"),
    "hextilt_flying_arm_5": ("hextilt_description/urdf/hextilt_flying_arm_5.urdf", "aerial arm, base held fixed"),
    "borinot_flying_arm_2": ("borinot_description/urdf/borinot_flying_arm_2.urdf", "aerial arm, base held fixed"),
    "double_pendulum_continuous": (
        "double_pendulum_description/urdf/double_pendulum_continuous.urdf",
        "2-link chain, continuous",
    ),
}

LEGGED = "legged robot: a tree of legs on a floating base"
HUMANOID = "humanoid: a tree (legs, arms, head) on a floating base"
EXCLUDED: dict[str, str] = {
    "a1_description/urdf/a1.urdf": LEGGED,
    "anymal_b_simple_description/robots/anymal.urdf": LEGGED,
    "anymal_c_simple_description/urdf/anymal.urdf": LEGGED,
    "b1_description/urdf/b1.urdf": LEGGED,
    "go1_description/urdf/go1.urdf": LEGGED,
    "go2_description/urdf/go2.urdf": LEGGED,
    "hyq_description/robots/hyq_no_sensors.urdf": LEGGED,
    "laikago_description/urdf/laikago.urdf": LEGGED,
    "quadruped_description/urdf/quadruped.urdf": LEGGED,
    "solo_description/robots/solo.urdf": LEGGED,
    "solo_description/robots/solo12.urdf": LEGGED,
    "bolt_description/robots/bolt.urdf": "biped: two legs (a tree) on a floating base",
    "anymal_b_simple_description/robots/anymal-kinova.urdf": "an arm on a legged base: a tree of 18 joints",
    "b1_description/urdf/b1-z1.urdf": "an arm on a legged base: a tree of 19 joints",
    "alex_description/urdf/alex_nub_hands.urdf": HUMANOID,
    "alex_description/urdf/alex_psyonic_hands.urdf": HUMANOID,
    "alex_description/urdf/alex_sake_hands.urdf": HUMANOID,
    "alexander_description/urdf/alexander_v1.lowerBodyOnly.urdf": HUMANOID,
    "g1_description/urdf/g1_29dof_rev_1_0.urdf": HUMANOID,
    "g1_description/urdf/g1_29dof_with_hand_rev_1_0.urdf": HUMANOID,
    "human_description/robots/human.urdf": HUMANOID,
    "icub_description/robots/icub.urdf": HUMANOID,
    "icub_description/robots/icub_reduced.urdf": HUMANOID,
    "romeo_description/urdf/romeo.urdf": HUMANOID,
    "romeo_description/urdf/romeo_laas_small.urdf": HUMANOID,
    "romeo_description/urdf/romeo_small.urdf": HUMANOID,
    "simple_humanoid_description/urdf/simple_humanoid.urdf": HUMANOID,
    "simple_humanoid_description/urdf/simple_humanoid_classical.urdf": HUMANOID,
    "talos_data/robots/talos_full_v2.urdf": HUMANOID,
    "talos_data/robots/talos_full_v2_box.urdf": HUMANOID,
    "talos_data/robots/talos_reduced.urdf": HUMANOID,
    "talos_data/robots/talos_reduced_box.urdf": HUMANOID,
    "talos_data/robots/talos_reduced_corrected.urdf": HUMANOID,
    "centauro_description/urdf/centauro.urdf": "two arms on a legged, wheeled base: a tree of 39 joints",
    "baxter_description/urdf/baxter.urdf": "two arms and a head on one torso: a tree of 19 joints",
    "pr2_description/urdf/pr2.urdf": "mobile base with two arms and a head: a tree of 30 joints",
    "tiago_description/robots/tiago.urdf": "mobile base (wheels), torso, arm, head: a tree",
    "tiago_description/robots/tiago_dual.urdf": "mobile base (wheels), torso, two arms, head: a tree",
    "tiago_description/robots/tiago_no_hand.urdf": "mobile base (wheels), torso, arm, head: a tree",
    "tiago_pro_description/robots/tiago_pro.urdf": "mobile base (wheels), torso, arms, head: a tree",
    "allegro_hand_description/urdf/allegro_left_hand.urdf": "hand: four fingers, a tree of 16 joints",
    "allegro_hand_description/urdf/allegro_right_hand.urdf": "hand: four fingers, a tree of 16 joints",
    "hector_description/robots/quadrotor_base.urdf": "quadrotor without joints",
    "iris_description/robots/iris.urdf": "quadrotor: 4 propeller joints on the body, no arm",
    "iris_description/robots/iris_simple.urdf": "quadrotor without joints",
    "ur_description/urdf/ur3.urdf": "not loadable: no robot name (a xacro fragment; ur3_robot.urdf is the UR3)",
    "double_pendulum_description/urdf/double_pendulum.urdf": "revolute joints without <limit> (read as [0, 0]): "
    "RobotError naming them; the continuous variant is in the table",
    "double_pendulum_description/urdf/double_pendulum_simple.urdf": "revolute joints without <limit> (read as "
    "[0, 0]): RobotError naming them",
    "asr_twodof_description/urdf/TwoDofs.urdf": "no <collision> geometry: RobotError (nothing for the planner to "
    "keep clear)",
}


def every_urdf() -> list[str]:
    """Every URDF under example-robot-data's robots/, relative to it."""
    return sorted(str(p.relative_to(ERD)) for p in ERD.rglob("*.urdf"))


def load(spec: str) -> planner.Robot:
    return planner.Robot.load(spec if "/" not in spec else ERD / spec)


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
    """The configuration of most self-clearance among 50 random ones, its tool above the floor where any is."""
    candidates = robot.random_configurations(50, rng)
    up = [q for q in candidates if robot.frame_pose(q)[2, 3] > 0.1]
    return max(up or list(candidates), key=robot.geometry.self_clearance)


def _short(source: str) -> str:
    """ "urdf", "table", "rule" or "given" of a limit's source (``PlanResult.info["limits"]``)."""
    return source.split(":")[0]


def row(name: str, folder: Path) -> dict:
    spec, kind = ARMS[name]
    out = {"arm": name, "kind": kind, "urdf": spec}
    try:
        robot = load(spec)
    except planner.PlannerError as exc:
        return out | {"loads": f"no: {exc}"}
    rng = np.random.default_rng(0)
    continuous = [int(j) + 1 for j in np.flatnonzero(robot.continuous)]
    out |= {"joints": f"{robot.n} ({', '.join(map(str, continuous)) or 'none'})", "loads": "yes"}
    out["srdf"] = "none" if robot.srdf_path is None else robot.srdf_path.name
    out["fk"] = f"{fk_error(robot, rng):.1e}"
    t0 = time.perf_counter()
    model_folder = folder / name
    train_small_model(robot, model_folder)
    model = planner.load_model(robot, folder=model_folder)
    sc = model.selfcollision
    verdict = sc.metadata["accuracy"]["test"]["verdict"]
    out["train"] = (
        f"{time.perf_counter() - t0:.1f} s, {len(sc.dual_coef)} SV, caught {verdict['caught']:.2f} "
        f"kept {verdict['kept']:.2f}"
    )
    verified, times, travel, limits, messages = 0, [], "", {}, []
    for i in range(3):
        start, goal = free_configuration(robot, rng), free_configuration(robot, rng)
        if i == 0 and robot.continuous.any():
            j = int(np.flatnonzero(robot.continuous)[0])
            start[j], goal[j] = 3.0, -3.0
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DefaultLimitsWarning)
            result = planner.solve(start, goal, robot=model)
        times.append(time.perf_counter() - t0)
        timed = result.success and result.trajectory is not None
        within = timed and max(result.trajectory.peaks(planner.PlanOptions().timing.limits(robot)).values()) <= 1 + 1e-6
        verified += bool(within)
        limits = result.info.get("limits", limits)
        if not within:
            messages.append(result.message)
        if i == 0 and robot.continuous.any() and result.success:
            net, path = result.q[-1, j] - result.q[0, j], np.abs(np.diff(result.q[:, j])).sum()
            travel = f"; joint {j + 1} 3.0 -> -3.0 rad: net {net:+.3f}, path {path:.3f} rad"
    out["limits"] = "/".join(_short(limits.get(k, "?")) for k in ("velocity", "acceleration", "jerk"))
    out["limits_detail"] = limits
    out["plans"] = f"{verified}/3 verified + timed, {np.median(times):.1f} s median{travel}"
    if messages:
        out["failures"] = messages
    return out


COLUMNS = ("arm", "kind", "joints", "srdf", "limits", "loads", "fk", "train", "plans")
HEADER = (
    "| arm | kind | joints (continuous) | SRDF | limits v/a/j | loads | FK max error vs Pinocchio | tiny SDF+SVM "
    "train | verified plan |"
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("arms", nargs="*", help=f"default: all of {list(ARMS)}")
    parser.add_argument("--json", help="also write the rows to this JSON file")
    args = parser.parse_args()
    unknown = sorted(set(args.arms) - set(ARMS))
    if unknown:
        sys.exit(f"unknown arms {unknown}; known: {list(ARMS)}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.arms or list(ARMS):
            rows.append(row(name, Path(tmp)))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)  # progress, one line per arm
    print(HEADER)
    print("|" + "---|" * len(COLUMNS))
    for r in rows:
        print("| " + " | ".join(r.get(k, "-") for k in COLUMNS) + " |")
    if args.json:
        path = Path(args.json)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(rows, indent=1) + "\n")
        os.replace(tmp, path)


if __name__ == "__main__":
    main()
