"""Arms beyond the shipped-model ones through the whole pipeline (issues 23 and 34): load from a URDF alone, FK
against Pinocchio, exact geometry, a tiny SDF and SVM trained here, one exact-verified plan timed with the limits
rule when the robot has no table; the rule itself; every URDF of example-robot-data accounted for; the errors of
``Robot.load`` on URDFs and arguments it cannot use. (The Kinova, with continuous joints: tests/test_continuous.py;
the full table of every serial arm: docs/robots_table.py, docs/arms.md.)"""

import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import planner
from planner.learned.sdf.pipeline import train_small_model
from planner.resources import example_robot_data_share
from planner.robot import limits
from planner.robot.limits import DefaultLimitsWarning, joint_limits, rule_limits, urdf_velocity

ROOT = Path(__file__).resolve().parents[1]
ERD = example_robot_data_share() / "example-robot-data" / "robots"
ARMS = {"xarm7": ("xarm7", 7), "z1": (ERD / "z1_description" / "urdf" / "z1.urdf", 7)}


def _robots_table():
    spec = importlib.util.spec_from_file_location("robots_table", ROOT / "docs" / "robots_table.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", sorted(ARMS))
def test_an_arm_loads_matches_pinocchio_trains_and_plans(name, tmp_path):
    spec, joints = ARMS[name]
    robot = planner.Robot.load(spec)
    assert robot.n == joints and robot.srdf_path is not None
    rng = np.random.default_rng(0)
    Q = robot.random_configurations(10, rng)
    data = robot.model.createData()
    batch = robot.batch_kinematics(Q)[0]
    for b, q in enumerate(Q):
        pin.framesForwardKinematics(robot.model, data, robot.pin_q(q))
        reference = np.array([data.oMf[body.frame_id].homogeneous for body in robot.bodies_info])
        np.testing.assert_allclose(robot.body_poses(q), reference, atol=1e-10)
        np.testing.assert_allclose(batch[b], reference, atol=1e-10)
    P = rng.uniform(-0.5, 0.5, (50, 3)) + [0.3, 0.0, 0.4]
    assert np.isfinite(robot.exact_distance(Q[0], P)).all()
    model = planner.load_model(robot, folder=train_small_model(robot, tmp_path))
    up = [q for q in robot.random_configurations(60, rng) if robot.frame_pose(q)[2, 3] > 0.1]  # tool above the floor
    free = sorted(up, key=robot.geometry.self_clearance, reverse=True)  # the roomiest first
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultLimitsWarning)  # the z1 has no table: the rule, warned once
        result = planner.solve(free[0], free[1], robot=model)  # no limits given: the URDF alone
    assert result.success, result.message
    assert np.allclose(result.q[0], free[0]) and np.allclose(result.q[-1], free[1])
    used = joint_limits(robot)
    assert max(result.trajectory.peaks(used).values()) <= 1 + 1e-6  # timed within the limits it names
    expected = "table" if name == "xarm7" else "rule"
    assert result.info["limits"]["velocity"] == "urdf"
    assert all(result.info["limits"][k].startswith(expected + ":") for k in ("acceleration", "jerk"))


def test_the_rule_is_never_above_a_table_and_gives_back_the_chosen_ones():
    for name in limits.TABLE:
        robot = planner.Robot.load(name)
        table = joint_limits(robot)
        acceleration, jerk = rule_limits(robot.velocity_limits)
        assert np.all(acceleration <= table.acceleration) and np.all(jerk <= table.jerk + 1e-9)
        if name in ("ur5", "xarm7"):  # the least agile tabled arms: the rule is their table
            np.testing.assert_allclose(acceleration, table.acceleration)
            np.testing.assert_allclose(jerk, table.jerk, rtol=1e-9)
    # the velocity line: placeholders capped, missing ones set, real ones kept, each named
    velocity, source = urdf_velocity(np.array([1000.0, 0.0, 2.0]), ["a", "b", "c"])
    assert velocity.tolist() == [limits.VELOCITY_CAP, limits.VELOCITY_DEFAULT, 2.0]
    assert "capped" in source and "a" in source and "none in the URDF for b" in source
    assert urdf_velocity(np.array([2.0, 3.0]), ["a", "b"]) == (pytest.approx([2.0, 3.0]), "urdf")


def test_a_robot_without_a_table_warns_once_and_names_its_sources(tmp_path):
    urdf = tmp_path / "pendulum.urdf"  # a fresh fingerprint: never warned before in this process
    source = ERD / "double_pendulum_description" / "urdf" / "double_pendulum_continuous.urdf"
    urdf.write_text(source.read_text() + "\n<!-- a copy -->\n")
    robot = planner.Robot.load(urdf)
    assert robot.velocity_source.startswith("rule: none in the URDF") and np.all(robot.velocity_limits == 1.0)
    with pytest.warns(DefaultLimitsWarning, match="pendulum"):
        first = joint_limits(robot)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DefaultLimitsWarning)
        again = joint_limits(robot)  # once per robot
        given = joint_limits(planner.Robot.load("panda"), acceleration=[5.0], jerk=[50.0])
    assert first.sources == again.sources and first.sources["acceleration"] == limits.ACCELERATION_RULE
    np.testing.assert_allclose(first.acceleration, 1.0)
    np.testing.assert_allclose(first.jerk, 100.0 / 3.14)
    assert given.sources == {"velocity": "urdf", "acceleration": "given", "jerk": "given"}
    half = joint_limits(robot, acceleration=[2.0, 0.5])  # the rule's jerk from the acceleration given
    np.testing.assert_allclose(half.jerk, [2.0 * 100 / 3.14, 0.5 * 100 / 3.14])
    assert half.sources["acceleration"] == "given" and half.sources["jerk"] == limits.JERK_RULE
    with pytest.raises(planner.InputError, match="jerk"):
        joint_limits(robot, jerk=[1.0, -2.0])


def test_the_kinova_is_a_named_robot():
    named = planner.Robot.load("kinova")  # the robot a URDF path gives (same name, file, fingerprint), named
    assert named.name == "kinova" and named.urdf_path == ERD / "kinova_description" / "robots" / "kinova.urdf"
    assert named.tool_frame == "j2s6s200_end_effector" and named.srdf_path.name == "kinova.srdf"
    assert named.n == 6 and named.continuous.sum() == 3


def test_every_urdf_of_example_robot_data_is_in_the_arms_table_or_excluded_with_a_reason():
    table = _robots_table()
    listed = [spec for spec, _ in table.ARMS.values() if "/" in spec]
    assert len(listed) == len(set(listed))
    every = set(table.every_urdf())
    assert not every - set(listed) - set(table.EXCLUDED), "URDFs neither in ARMS nor EXCLUDED"
    assert not (set(listed) | set(table.EXCLUDED)) - every, "names that are not URDFs of example-robot-data"
    assert not set(listed) & set(table.EXCLUDED) and all(table.EXCLUDED.values())


def test_load_names_what_is_wrong_with_a_urdf_or_an_argument(tmp_path):
    one = tmp_path / "one.urdf"
    one.write_text(
        '<robot name="one"><link name="base"><collision><geometry><box size="0.1 0.1 0.1"/></geometry>'
        "</collision></link></robot>"
    )
    with pytest.raises(planner.RobotError, match=r"one.urdf has no actuated joint.*1 link"):
        planner.Robot.load(one)
    pendulum = ERD / "double_pendulum_description" / "urdf" / "double_pendulum.urdf"
    with pytest.raises(planner.RobotError, match=r"joint1 \[0, 0\].*continuous"):
        planner.Robot.load(pendulum)
    ur5 = ERD / "ur_description" / "urdf" / "ur5_robot.urdf"
    broken = tmp_path / "broken.srdf"
    broken.write_text("<robot><disable_collisions link1='a' link2='b'")
    with pytest.raises(planner.RobotError, match=r"could not parse SRDF .*broken\.srdf"):
        planner.Robot.load(ur5, broken)
    with pytest.raises(planner.InputError, match="tool_frame"):
        planner.Robot.load(ur5, tool_frame=3)
    with pytest.raises(planner.InputError, match="locked must be a dict"):
        planner.Robot.load(ur5, locked=["elbow_joint"])
    for value in ("x", float("nan")):
        with pytest.raises(planner.InputError, match=r"elbow_joint.*finite"):
            planner.Robot.load(ur5, locked={"elbow_joint": value})
    with pytest.raises(planner.InputError, match=r"elbow_joint.*outside its limits"):
        planner.Robot.load(ur5, locked={"elbow_joint": 100.0})
    everything = {j: 0.0 for j in planner.Robot.load(ur5).joint_names}
    with pytest.raises(planner.RobotError, match=r"no actuated joint.*once"):
        planner.Robot.load(ur5, locked=everything)


@pytest.mark.parametrize("axis", ["0 0.6 0.8", "0 0 0"])
def test_a_continuous_joint_on_a_tilted_axis_loads_and_a_zero_axis_is_refused(axis, tmp_path):
    source = ERD / "double_pendulum_description" / "urdf" / "double_pendulum_continuous.urdf"
    urdf = tmp_path / "tilted.urdf"  # Pinocchio's unbounded unaligned joint: it exposes no axis of its own
    urdf.write_text(source.read_text().replace('xyz="1 0 0" />', f'xyz="{axis}" />', 1))
    if axis == "0 0 0":
        with pytest.raises(planner.RobotError, match=r"tilted.urdf: joint 'joint1' has axis \[0.0, 0.0, 0.0\]"):
            planner.Robot.load(urdf)
        return
    robot = planner.Robot.load(urdf)
    assert robot.continuous.all() and robot.model.joints[1].shortname() == "JointModelRevoluteUnboundedUnaligned"
    np.testing.assert_allclose(robot.chain.axes[0], [0.0, 0.6, 0.8], atol=1e-12)
    Q = robot.random_configurations(5, np.random.default_rng(0)) + [7.0, -9.0]  # beyond one turn
    data = robot.model.createData()
    batch = robot.batch_kinematics(Q)[0]
    for b, q in enumerate(Q):
        pin.framesForwardKinematics(robot.model, data, robot.pin_q(q))
        reference = np.array([data.oMf[body.frame_id].homogeneous for body in robot.bodies_info])
        np.testing.assert_allclose(batch[b], reference, atol=1e-10)
        np.testing.assert_allclose(np.array([np.array(T) for T in robot.fk_casadi(q)]), reference, atol=1e-10)


def _boxes_urdf(links: int = 4, boxes: int = 3) -> str:
    """A chain of ``links`` links, each with ``boxes`` collision boxes (several objects per link, as the SO-101's)."""
    parts = ['<robot name="boxes">']
    for i in range(links):
        geoms = "".join(
            f'<collision><origin xyz="0 0 {0.05 * b}"/><geometry><box size="0.04 0.04 0.04"/></geometry></collision>'
            for b in range(boxes)
        )
        parts.append(f'<link name="l{i}">{geoms}</link>')
        if i:
            parts.append(
                f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/><child link="l{i}"/><origin xyz="0 0 '
                '0.2"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" velocity="1" effort="1"/></joint>'
            )
    return "".join(parts) + "</robot>"


def test_no_self_pair_is_on_the_same_or_adjacent_joints_without_an_srdf(tmp_path):
    urdf = tmp_path / "boxes.urdf"
    urdf.write_text(_boxes_urdf())
    robot = planner.Robot.load(urdf)
    assert robot.srdf_path is None
    gm, parents = robot.geometry.self_model, robot.model.parents
    joint = [g.parentJoint for g in gm.geometryObjects]
    pairs = [(p.first, p.second) for p in gm.collisionPairs]

    def near(j: int, k: int) -> bool:
        return j == k or parents[j] == k or parents[k] == j

    assert pairs and not [(a, b) for a, b in pairs if near(joint[a], joint[b])]
    everything = len(joint) * (len(joint) - 1) // 2
    adjacent = sum(near(j, k) for i, j in enumerate(joint) for k in joint[i + 1 :])
    assert len(pairs) == everything - adjacent == 27  # and every other pair is kept (12 boxes: 66 - 12 - 27)
