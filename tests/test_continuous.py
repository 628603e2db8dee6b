"""Continuous joints (the Kinova Jaco's joints 1, 4 and 6): one angle per joint for the user, Pinocchio's
(cos, sin) inside ``Robot``; FKs, exact geometry, the SVM and planning periodic in those angles."""

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
import torch

import planner
from planner.learned.sdf.pipeline import train_small_model
from planner.learned.selfcollision import SC_ARRAYS, SelfCollisionModel
from planner.learned.symbolic import SymbolicModel
from planner.planning.timing import TimingOptions
from planner.planning.verify import PathChecker

CONTINUOUS = [0, 3, 5]  # joints 1, 4, 6
TURN = 2 * np.pi
# the Kinova is no named robot: no acceleration or jerk table; the UR5's conservative figures
TIMING = TimingOptions(acceleration=(3.14,), jerk=(100.0,))
BOX_CENTRE = (0.45, 0.0, 0.25)  # m


def _kinova_urdf():
    from planner.resources import example_robot_data_share

    return example_robot_data_share() / "example-robot-data/robots/kinova_description/robots/kinova.urdf"


@pytest.fixture(scope="module")
def kinova():
    return planner.Robot.load(_kinova_urdf())


@pytest.fixture(scope="module")
def tiny_model(kinova, tmp_path_factory):
    """A tiny SDF (2,000 points per body, 1 epoch) and a tiny SVM (2,000 configurations per split)."""
    folder = train_small_model(kinova, tmp_path_factory.mktemp("kinova"))
    return planner.load_model(kinova, folder=folder), folder


def _angles(rng, count, n=6):
    """Configurations with every joint far outside [-pi, pi] on the continuous joints (limited ones random)."""
    return rng.uniform(-3 * TURN, 3 * TURN, (count, n))


def test_kinova_loads_with_its_continuous_joints(kinova):
    assert kinova.n == 6 == kinova.model.nv and kinova.model.nq == 9
    assert np.flatnonzero(kinova.continuous).tolist() == CONTINUOUS
    assert np.allclose(kinova.lower[CONTINUOUS], -np.pi) and np.allclose(kinova.upper[CONTINUOUS], np.pi)
    assert np.all(np.isinf(kinova.limit_lower[CONTINUOUS])) and np.all(np.isfinite(kinova.limit_lower[[1, 2, 4]]))
    q = np.array([7.0, 2.0, 2.0, -9.0, 2.0, 100.0])
    assert kinova.check_q(q, limits=True) is not None  # any finite angle on a continuous joint
    with pytest.raises(planner.InputError, match=r"q\[1\]"):
        kinova.check_q(np.array([0.0, 0.1, 2.0, 0.0, 2.0, 0.0]), limits=True)  # joint 2 keeps its limits
    with pytest.raises(planner.InputError):
        kinova.check_q(np.array([np.inf, 2.0, 2.0, 0.0, 2.0, 0.0]))
    x = kinova.pin_q(q)
    assert x.shape == (9,) and np.allclose(x[[0, 1]], [np.cos(7.0), np.sin(7.0)])
    assert kinova.pin_q(np.stack([q, q])).shape == (2, 9)
    wrapped = kinova.wrap(q)
    assert np.all(np.abs(wrapped[CONTINUOUS]) <= np.pi) and np.array_equal(wrapped[[1, 2, 4]], q[[1, 2, 4]])
    assert np.allclose(kinova.pin_q(wrapped), x)
    Q = kinova.random_configurations(500, np.random.default_rng(0))
    assert np.all((kinova.lower <= Q) & (kinova.upper >= Q)) and Q[:, 0].min() < -3 and Q[:, 0].max() > 3


def test_every_fk_matches_pinocchio_outside_one_turn(kinova, rng):
    Q = kinova.wrap(kinova.random_configurations(20, rng))
    Q[:, CONTINUOUS] += rng.choice([-2, -1, 1, 2, 3], (20, 3)) * TURN + rng.uniform(-1, 1, (20, 3))
    assert np.abs(Q[:, CONTINUOUS]).max() > 2 * TURN
    data = kinova.model.createData()
    batch, _, origins = kinova.batch_kinematics(Q)
    torch_poses = kinova.fk_torch(torch.as_tensor(Q)).numpy()
    for b, q in enumerate(Q):
        pin.framesForwardKinematics(kinova.model, data, kinova.pin_q(q))
        ref = np.array([data.oMf[body.frame_id].homogeneous for body in kinova.bodies_info])
        casadi = np.array([np.array(T) for T in kinova.fk_casadi(q)])
        for poses in (kinova.body_poses(q), batch[b], casadi, torch_poses[b]):
            assert np.abs(poses - ref).max() < 1e-10
        joint_frames = [data.oMi[j] for j in range(1, kinova.model.njoints)]
        np.testing.assert_allclose(origins[b], [M.translation for M in joint_frames], atol=1e-10)
        tool = np.array(kinova.tool_fk_casadi(q))
        np.testing.assert_allclose(tool, data.oMf[kinova.tool_frame_id].homogeneous, atol=1e-10)
        assert np.abs(kinova.frame_pose(q) - tool).max() < 1e-10


def test_exact_geometry_is_periodic(kinova, rng):
    P = rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 1.0], (60, 3))
    Q = kinova.random_configurations(40, rng)
    Q = Q[[not kinova.in_self_collision(q) for q in Q]][:4]
    for q in Q:
        for j, turns in zip(CONTINUOUS, (1, -2, 3)):
            q2 = q.copy()
            q2[j] += turns * TURN
            np.testing.assert_allclose(kinova.exact_distance(q2, P), kinova.exact_distance(q, P), atol=1e-12)
            # coal's distance (GJK) converges to ~1e-6 m: a rotation equal to roundoff may move its answer that much
            assert kinova.geometry.self_clearance(q2) == pytest.approx(kinova.geometry.self_clearance(q), abs=1e-5)
            assert kinova.in_self_collision(q2) == kinova.in_self_collision(q)


def test_tiny_svm_is_periodic_with_right_gradient(kinova, tiny_model, rng, tmp_path):
    model, folder = tiny_model
    sc = model.selfcollision
    assert np.flatnonzero(sc.periodic).tolist() == CONTINUOUS
    assert sc.support_vectors.shape[1] == 9  # 3 limited inputs + 3 (cos, sin) pairs
    with np.load(folder / SC_ARRAYS, allow_pickle=False) as z:
        assert z["periodic"].tolist() == kinova.continuous.tolist()
    Q = _angles(rng, 8)
    Q[:, [1, 2, 4]] = kinova.random_configurations(8, rng)[:, [1, 2, 4]]
    s = sc.score(Q)
    assert np.ptp(s) > 1e-3  # not a constant score: periodicity below is a real test
    for j in CONTINUOUS:
        shifted = Q.copy()
        shifted[:, j] += TURN * np.array([1, -1, 2, -3, 1, 1, -1, 4])
        np.testing.assert_allclose(sc.score(shifted), s, rtol=1e-10, atol=1e-10)
    s, g = sc.score_and_gradient(Q)
    h = 1e-6
    fd = np.stack([(sc.score(Q + h * e) - sc.score(Q - h * e)) / (2 * h) for e in np.eye(6)], axis=1)
    assert np.abs(g[:, CONTINUOUS]).max() > 1e-3  # the periodic inputs carry gradient
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6)
    # the CasADi twin: the same score and gradient
    q_sym = ca.MX.sym("q", 6)
    score_sym, grad_sym = SymbolicModel(model).score_and_gradient(q_sym)
    twin = ca.Function("sc", [q_sym], [score_sym, grad_sym])
    for q, s_q, g_q in zip(Q, s, g):
        s_t, g_t = twin(q)
        assert abs(float(s_t) - s_q) < 1e-9 and np.abs(np.array(g_t).ravel() - g_q).max() < 1e-9
    # the whole learned distance and its Jacobian against central differences, periodic too
    exact = model.to(dtype=torch.float64)
    exact.cutoff = None
    P = rng.uniform([-0.5, -0.5, 0.1], [0.5, 0.5, 0.9], (10, 3))
    q = Q[0]
    d, J = exact.distance_and_jacobian(q, P)
    fd = np.stack([(exact.distance(q + h * e, P) - exact.distance(q - h * e, P)) / (2 * h) for e in np.eye(6)], 1)
    assert np.abs(J - fd).max() < 1e-5
    np.testing.assert_allclose(exact.distance(q + TURN * np.isin(np.arange(6), CONTINUOUS), P), d, atol=1e-9)


def test_svm_periodic_inputs_are_checked_on_load(kinova, panda, tiny_model, tmp_path):
    model, _ = tiny_model
    sc = model.selfcollision
    flat = SelfCollisionModel(
        sc.robot_name,
        sc.robot_fingerprint,
        sc.support_vectors[:, :6],
        sc.dual_coef,
        sc.intercept,
        sc.gamma,
        sc.norm_lower,
        sc.norm_upper,
        sc.norm_mode,
        sc.mu,
        sc.sigma,
        sc.k,
        sc.b0,
        sc.threshold,
    )  # a model of the same robot without periodic inputs (as an old model would be)
    assert not flat.periodic.any()
    with pytest.raises(planner.ModelError, match="continuous joints"):
        flat.check_robot(kinova)
    flat.save(tmp_path)
    with np.load(tmp_path / SC_ARRAYS, allow_pickle=False) as z:
        assert "periodic" not in z.files  # no periodic input: the files an old model has
    with pytest.raises(planner.ModelError, match="continuous joints"):
        SelfCollisionModel.load(tmp_path, kinova)
    with pytest.raises(planner.ModelError, match="inconsistent SVM arrays"):
        SelfCollisionModel(**{**_fields(sc), "support_vectors": sc.support_vectors[:, :8]})
    # the shipped Panda model (no continuous joints) loads unchanged
    shipped = planner.load_model("panda")
    assert not shipped.selfcollision.periodic.any() and shipped.selfcollision.support_vectors.shape[1] == 7


def _fields(sc):
    from dataclasses import fields

    return {f.name: getattr(sc, f.name) for f in fields(sc) if f.init}


def _free_start(kinova, rng):
    """A configuration with joint 1 at 3.0 rad and the most self-clearance of a few random ones."""
    best = (-np.inf, None)
    for q in kinova.random_configurations(200, rng):
        q[0] = 3.0
        c = kinova.geometry.self_clearance(q)
        if c > best[0]:
            best = (c, q)
    return best[1]


def test_plan_goes_the_short_way_across_pi(kinova, tiny_model):
    model, _ = tiny_model
    start = _free_start(kinova, np.random.default_rng(0))
    goal = start.copy()
    goal[0] = -3.0  # 6 rad the long way, 0.28 rad across +-pi
    goal[5] = start[5] + 2 * TURN + 0.2  # two turns away on joint 6: 0.2 rad to go
    options = planner.PlanOptions(timing=TIMING)
    pose = np.eye(4)
    pose[:3, 3] = BOX_CENTRE
    box = planner.Obstacle("box", (0.2, 0.2, 0.2), pose, "box")
    checker = PathChecker(kinova, [box], None)
    assert min(checker.clearance(start), checker.clearance(goal)) > 0.05  # a scene, not a contact at an end
    result = planner.solve(start, goal, robot=model, scene=[box], options=options)
    assert result.success, result.message
    travel = np.abs(np.diff(result.q, axis=0)).sum(0)
    assert travel[0] == pytest.approx(TURN - 6.0, abs=0.02)  # 0.283 rad, not 6
    assert 0.18 <= travel[5] < 0.3  # 0.2 rad to go, not two turns (8 iterations a round leave a small detour)
    np.testing.assert_allclose(result.q[0], start, atol=1e-12)
    # the final configuration is the goal modulo whole turns on the continuous joints (and the goal elsewhere)
    turns = (result.q[-1] - goal) / TURN
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
    assert np.all(np.round(turns)[[1, 2, 4]] == 0)
    assert result.q[-1][0] > np.pi  # the commanded angle leaves [-pi, pi]: the path actually taken
    assert np.abs(result.q[-1] - kinova.unwrap_goal(start, goal)).max() < 1e-12
    assert checker.verify(result.q).ok  # the path as returned, judged again


def test_pose_goal_across_pi(kinova, tiny_model):
    model, _ = tiny_model
    start = _free_start(kinova, np.random.default_rng(1))
    target = start.copy()
    target[0] = -3.0
    T_goal = kinova.frame_pose(target)
    result = planner.solve(start, T_goal, robot=model, options=planner.PlanOptions(timing=TIMING))
    assert result.success, result.message
    np.testing.assert_allclose(kinova.frame_pose(result.q[-1])[:3, 3], T_goal[:3, 3], atol=2e-3)
    assert np.all(np.abs(result.q[-1] - start)[CONTINUOUS] <= np.pi + 1e-9)  # each within half a turn of the start


def test_ompl_and_trajopt_boxes_hold_start_and_unwrapped_goal(kinova):
    start = np.array([3.0, 3.0, 3.0, 8.0, 3.0, -10.0])
    goal = kinova.unwrap_goal(start, np.array([-3.0, 3.0, 3.0, 1.0, 3.0, 10.0]))
    assert goal[0] == pytest.approx(TURN - 3.0) and goal[3] == pytest.approx(1.0 + TURN)
    lower, upper = kinova.planning_bounds(start, goal)
    assert np.all((lower <= np.minimum(start, goal) - np.pi + 1e-12)[CONTINUOUS])
    assert np.all((upper >= np.maximum(start, goal) + np.pi - 1e-12)[CONTINUOUS])
    np.testing.assert_array_equal(lower[[1, 2, 4]], kinova.lower[[1, 2, 4]])


def test_reactive_controllers_run_on_continuous_joints(kinova, tiny_model):
    """NEO and NEO-SS on the Kinova: a short scenario runs inside the limits, and a step decides the same at
    q and at q plus whole turns on the continuous joints."""
    from planner.reactive import (
        Observation,
        ScenarioSettings,
        build_neo,
        build_neoss,
        build_servo,
        make_scenario,
        simulate,
    )

    model, _ = tiny_model
    settings = ScenarioSettings(duration=0.3)
    scenario = make_scenario(kinova, 3, build_servo(kinova), settings)
    turns = TURN * np.array([2, 0, 0, -1, 0, 3])
    for name, controller in (("NEO", build_neo(kinova)), ("NEO-SS", build_neoss(model))):
        run = simulate(kinova, controller, scenario, name, settings)
        assert len(run.t) == settings.steps + 1 and run.within_limits and run.solver_failures == 0
        controller.set_target(scenario.target)
        controller.reset()
        a = controller.step(scenario.q_start, Observation())
        controller.reset()
        b = controller.step(scenario.q_start + turns, Observation())
        np.testing.assert_allclose(b.qdot, a.qdot, atol=1e-7)
