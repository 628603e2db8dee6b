"""The UR5 through the same code paths as the Panda: nothing Panda-specific in the pipeline."""

import numpy as np
import pytest
import torch

import planner
from planner.resources import models_dir, problems_dir


@pytest.fixture(scope="module")
def ur5_model():
    return planner.load_model("ur5")


def test_both_robots_load_through_the_same_paths(panda, ur5):
    for robot, n, K in ((panda, 7, 9), (ur5, 6, 8)):
        assert robot.n == n and robot.K == K
        assert robot.fk_casadi.n_out() == K
        q = 0.5 * (robot.lower + robot.upper)
        assert robot.body_poses(q).shape == (K, 4, 4)
        assert robot.exact_distance(q, np.zeros((3, 3))).shape == (3,)


def test_ur5_learned_model_matches_twin_and_exact(ur5_model, ur5, rng):
    exact = ur5_model.to(dtype=torch.float64)
    exact.cutoff = None
    P = rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 1.0], size=(40, 3))
    f = exact.casadi(len(P))
    for q in ur5.random_configurations(3, rng):
        d, J = exact.distance_and_jacobian(q, P)
        assert np.abs(np.array(f(q, P.T)).ravel() - d).max() < 1e-10
        h = 1e-6
        fd = np.stack([(exact.distance(q + h * e, P) - exact.distance(q - h * e, P)) / (2 * h) for e in np.eye(6)], 1)
        assert np.abs(J - fd).max() < 1e-5
        near = ur5.exact_distance(q, P) < 0.3
        assert np.sqrt(np.mean((exact.sdf(q, P) - ur5.exact_distance(q, P))[near] ** 2)) < 0.01


def test_ur5_plans_its_shelf_scene(ur5_model):
    problems = planner.load_problems(problems_dir() / "ur5_shelf.yaml")
    assert len(problems) == 10 and problems[0].robot == "ur5"
    p = problems[1]  # the success rate over all ten is a benchmark figure (closing note), not a unit test
    r = planner.solve(p.start, p.goal, robot=ur5_model, scene=p.scene)
    assert r.success, r.message
    assert r.q.shape[1] == 6 and r.joint_names[0] == "shoulder_pan_joint"


def test_models_refuse_the_other_robot(ur5):
    with pytest.raises(planner.ModelError, match="not for 'ur5'"):
        planner.load_model(ur5, folder=models_dir() / "panda")


def test_reactive_scenarios_for_the_ur5(ur5):
    """The moving-sphere scenarios name no robot's bodies: spheres aim at the UR5's distal bodies."""
    from planner.reactive import ScenarioSettings, build_servo, make_scenario

    settings = ScenarioSettings(duration=0.3)
    scenario = make_scenario(ur5, 3, build_servo(ur5), settings)
    assert scenario.q_start.shape == (6,)
    assert set(scenario.aims) <= set(ur5.bodies[settings.shoulder :])
    with pytest.raises(planner.InputError, match="not bodies of ur5"):
        make_scenario(ur5, 3, build_servo(ur5), ScenarioSettings(duration=0.3, aim_bodies=("panda_hand",)))


def _erd_robot(*parts):
    from planner.resources import example_robot_data_share

    return example_robot_data_share() / "example-robot-data" / "robots" / "/".join(parts)


def test_an_arm_naming_a_joint_like_a_link_loads(rng):
    """Unitree's Z1 has a fixed joint and a link both called "gripperStator": the link keeps the name."""
    z1 = planner.Robot.load(_erd_robot("z1_description", "urdf", "z1.urdf"))
    assert z1.srdf_path is not None and z1.srdf_path.name == "z1.srdf"  # found beside the URDF, in ../srdf
    names = [f.name for f in z1.model.frames]
    assert len(names) == len(set(names)) and "gripperStator:FIXED_JOINT" in names
    assert "gripperStator" in z1.bodies
    import pinocchio as pin

    q = z1.random_configurations(1, rng)[0]
    data = z1.model.createData()
    pin.framesForwardKinematics(z1.model, data, q)
    for body in z1.bodies_info:  # each body frame is the link's (BODY) frame
        assert z1.model.frames[body.frame_id].type == pin.FrameType.BODY
        np.testing.assert_allclose(z1.body_poses(q)[z1.bodies.index(body.name)], data.oMf[body.frame_id].homogeneous)


def test_srdf_is_found_beside_a_urdf_only_when_there_is_one(tmp_path):
    from planner.robot.arm import srdf_beside

    (tmp_path / "urdf").mkdir()
    urdf = tmp_path / "urdf" / "arm.urdf"
    assert srdf_beside(urdf) is None
    (tmp_path / "srdf").mkdir()
    (tmp_path / "srdf" / "other.srdf").write_text("<robot/>")
    assert srdf_beside(urdf) == tmp_path / "srdf" / "other.srdf"
    (tmp_path / "srdf" / "third.srdf").write_text("<robot/>")
    assert srdf_beside(urdf) is None  # two, neither named like the URDF: none is guessed
    (tmp_path / "urdf" / "arm.srdf").write_text("<robot/>")
    assert srdf_beside(urdf) == tmp_path / "urdf" / "arm.srdf"


def test_the_shipped_xarm7_model_matches_exact_geometry_and_plans(rng):
    """The third shipped arm (issue 23): its SDF near the meshes, its SVM's verdicts, one verified plan."""
    model = planner.load_model("xarm7")
    robot = model.robot
    assert robot.n == 7 and model.selfcollision is not None
    P = rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 1.0], size=(400, 3))
    errors = []
    for q in robot.random_configurations(5, rng):
        exact = robot.exact_distance(q, P)
        near = exact < 0.1
        errors.append(model.sdf(q, P)[near] - exact[near])
    assert np.sqrt(np.mean(np.concatenate(errors) ** 2)) < 0.005  # well under a centimetre near the surfaces
    Q = robot.random_configurations(300, rng)
    colliding = np.array([robot.in_self_collision(q) for q in Q])
    caught = model.selfcollision.is_colliding(Q[colliding])
    assert colliding.sum() > 10 and caught.mean() > 0.9
    free = [q for q in robot.random_configurations(50, rng) if not robot.in_self_collision(q)]
    pose = np.eye(4)
    pose[:3, 3] = [0.45, 0.0, 0.2]
    scene = planner.Scene([planner.Obstacle("box", (0.1, 0.6, 0.4), pose, "block")])  # in front of the arm
    clear = [q for q in free if scene.clearance(robot, q) > 0.05]
    start, goal = clear[0], clear[1]
    result = planner.solve(start, goal, robot=model, scene=scene)
    assert result.success, result.message
