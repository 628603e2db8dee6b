"""Arms beyond the shipped-model ones through the whole pipeline (issue 23): load, FK against Pinocchio, exact
geometry, a tiny SDF and SVM trained here, one exact-verified plan. (The Kinova, with continuous joints, has its
own file: tests/test_continuous.py.)"""

import numpy as np
import pinocchio as pin
import pytest

import planner
from planner.learned.sdf.pipeline import train_small_model
from planner.planning.timing import TimingOptions
from planner.resources import example_robot_data_share

ERD = example_robot_data_share() / "example-robot-data" / "robots"
ARMS = {"xarm7": ("xarm7", 7), "z1": (ERD / "z1_description" / "urdf" / "z1.urdf", 7)}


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
    options = planner.PlanOptions(timing=TimingOptions(acceleration=(3.14,), jerk=(100.0,)))
    result = planner.solve(free[0], free[1], robot=model, options=options)
    assert result.success, result.message
    assert np.allclose(result.q[0], free[0]) and np.allclose(result.q[-1], free[1])
