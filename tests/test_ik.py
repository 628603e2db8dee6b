"""Collision-aware IK: Pinocchio-confirmed poses, exact clearance, failure on unreachable goals, NLP derivatives."""

import numpy as np
import pinocchio as pin
import pytest

import planner
from planner.bench.ik import bench_ik, clik, goal_configurations
from planner.planning.ik import IKSettings, IKSolver, Pose, as_pose, format_solutions, ik
from planner.resources import problems_dir
from planner.world.scene import load_problems


@pytest.fixture(scope="module")
def model():
    try:
        return planner.load_model("panda")
    except planner.ModelError as exc:
        pytest.skip(f"no learned Panda model: {exc}")


@pytest.fixture(scope="module")
def scene():
    return load_problems(problems_dir() / "complex.yaml")[0].scene


@pytest.fixture(scope="module")
def solver(model):
    return IKSolver(model, IKSettings(seed=3))


def pinocchio_error(robot, q, frame_id, T_goal) -> tuple[float, float]:
    """(position m, angle rad) of the frame at q against T_goal, from Pinocchio's own FK and log6."""
    pin.framesForwardKinematics(robot.model, robot.data, q)
    err = pin.log6(robot.data.oMf[frame_id].actInv(pin.SE3(T_goal[:3, :3], T_goal[:3, 3]))).vector
    position = np.linalg.norm(robot.data.oMf[frame_id].translation - T_goal[:3, 3])
    return float(position), float(np.linalg.norm(err[3:]))


def central_difference(fn, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """(rows, n) central finite differences of fn: (n,) -> (rows,) at q."""
    return np.column_stack(
        [(np.array(fn(q + h * e)) - np.array(fn(q - h * e))).ravel() / (2 * h) for e in np.eye(len(q))]
    )


def test_pose_round_trip_and_validation():
    T = np.eye(4)
    T[:3, :3] = pin.rpy.rpyToMatrix(0.3, -0.2, 1.1)
    T[:3, 3] = [0.4, -0.1, 0.5]
    pose = Pose.from_matrix(T)
    np.testing.assert_allclose(pose.matrix(), T, atol=1e-12)
    assert as_pose(pose) is pose
    np.testing.assert_allclose(as_pose(T).matrix(), T, atol=1e-12)
    with pytest.raises(planner.InputError, match="unit quaternion"):
        Pose([0, 0, 0], [0, 0, 0, 2])
    with pytest.raises(planner.InputError, match="shape"):
        Pose([0, 0], [0, 0, 0, 1])
    with pytest.raises(planner.InputError, match="NaN"):
        Pose([0, np.nan, 0], [0, 0, 0, 1])
    with pytest.raises(planner.InputError, match="orthonormal"):
        Pose.from_matrix(np.diag([2.0, 1, 1, 1]))
    with pytest.raises(planner.InputError, match="shape"):
        as_pose(np.eye(3))


def test_unknown_frame_lists_frames(panda):
    with pytest.raises(planner.RobotError, match="panda_hand_tcp"):
        ik(panda, Pose([0.4, 0, 0.4], [1, 0, 0, 0], frame="no_such_frame"))


def test_ik_in_clutter_is_exact_and_clear(model, scene, solver, rng):
    robot = model.robot
    goals, _ = goal_configurations(robot, scene, 3, rng)
    start = goals[-1]
    for qg in goals[:2]:
        T_goal = robot.frame_pose(qg)
        result = solver.solve(T_goal, scene=scene, start=start)
        assert result.success and result.status == "success", result.message
        for q in result.solutions:
            position, angle = pinocchio_error(robot, q, robot.tool_frame_id, T_goal)
            assert position <= 1e-3 and angle <= 0.01
            assert np.all(q >= robot.lower) and np.all(q <= robot.upper)
            assert scene.clearance(robot, q) >= 0
            assert not robot.in_self_collision(q)


def test_several_solutions_are_distinct_and_ranked(model, scene, rng):
    robot = model.robot
    settings = IKSettings(solutions=3, seeds=12, seed=5)
    qg, start = goal_configurations(robot, scene, 2, rng)[0]
    result = ik(model, Pose.from_matrix(robot.frame_pose(qg)), scene=scene, start=start, settings=settings)
    assert result.success
    Q = np.array(result.solutions)
    gaps = [np.linalg.norm(a - b) for i, a in enumerate(Q) for b in Q[i + 1 :]]
    assert all(g > settings.distinct for g in gaps)
    dist = np.linalg.norm(Q - start, axis=1)
    assert np.all(np.diff(dist) >= 0)
    text = format_solutions(result, robot.joint_names)
    assert "status: success" in text and text.count("\n[") == len(Q)


def test_frame_other_than_tool(model, rng):
    robot = model.robot
    q = goal_configurations(robot, None, 1, rng)[0][0]
    T = robot.frame_pose(q, "panda_link7")
    result = ik(model, Pose.from_matrix(T, frame="panda_link7"), settings=IKSettings(seed=1))
    assert result.success and result.frame == "panda_link7"
    fid = robot.model.getFrameId("panda_link7")
    position, angle = pinocchio_error(robot, result.q, fid, T)
    assert position <= 1e-3 and angle <= 0.01


def test_unreachable_pose_fails_with_residual(solver):
    settings = IKSettings(seeds=3)
    result = IKSolver(solver.model, settings).solve(Pose([2.0, 0.0, 0.5], [0, 0, 0, 1]))
    assert not result.success and result.status == "ik_failed"
    assert result.solutions == [] and result.best_residual[0] > 0.5
    assert "residual" in format_solutions(result)


def test_nlp_constraint_derivatives_match_finite_differences(model, scene, solver):
    import casadi as ca

    robot = model.robot
    rng = np.random.default_rng(7)
    cloud = scene.pointcloud(300, seed=0)
    layout = tuple(2 if k in (3, 7) else 0 for k in range(len(solver.movable)))
    problem = solver.build(robot.tool_frame, layout, self_row=model.selfcollision is not None)
    points = [cloud[rng.choice(len(cloud), m, replace=False)] for m in layout]
    q = robot.random_configurations(1, rng)[0]
    p = problem.parameters(robot.frame_pose(q), q, points)
    q = q + rng.normal(0, 0.1, robot.n)
    qs = ca.MX.sym("q", robot.n)
    jac = ca.Function("jac_g", [qs], [ca.jacobian(problem.constraints(qs, p), qs)])
    J = np.array(jac(q))
    assert J.shape == (problem.rows, robot.n)
    clearance = sum(layout)
    fd = central_difference(lambda x: problem.constraints(x, p)[:clearance], q)
    np.testing.assert_allclose(J[:clearance], fd, rtol=1e-4, atol=1e-6)
    if problem.self_row:  # S sums ~20k kernel terms: roundoff ~1e-10 calls for a larger step
        fd = central_difference(lambda x: problem.constraints(x, p)[clearance:], q, h=1e-4)
        np.testing.assert_allclose(J[clearance:], fd, rtol=1e-4, atol=1e-5)
    grad = ca.Function("grad_f", [qs], [ca.gradient(problem.objective(qs, p), qs)])
    fd = central_difference(lambda x: problem.objective(x, p), q)
    np.testing.assert_allclose(np.array(grad(q)).T, fd, rtol=1e-4, atol=1e-8)


def test_clik_baseline_and_bench_smoke(model, panda, rng):
    q = goal_configurations(panda, None, 1, rng)[0][0]
    T = panda.frame_pose(q)
    q_sol, ok, _ = clik(panda, T, np.clip(q + 0.1, panda.lower, panda.upper))
    assert ok and pinocchio_error(panda, q_sol, panda.tool_frame_id, T)[0] <= 1e-3
    out = bench_ik(2, model=model, settings=IKSettings(time_limit=0.3), progress=False)
    assert set(out["rows"]) == {"ours", "clik"} and set(out["rows"]["ours"]) == {"clutter", "free"}
    assert out["threads"] == 1 and "in_collision" in out["rows"]["clik"]["clutter"]
