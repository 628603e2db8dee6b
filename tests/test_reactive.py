"""Reactive control: QP rows against finite differences, damper behaviour, solver failures, scenarios, short runs."""

import json

import coal
import numpy as np
import pytest
import torch

from planner.bench.reactive import run_scenario_cli
from planner.errors import InputError
from planner.learned.model import CollisionModel, load_model
from planner.learned.sdf.network import LinkSDF
from planner.learned.sdf.train import body_frames
from planner.learned.selfcollision import SelfCollisionModel, penalty_coefficients
from planner.reactive import (
    ArmConfiguration,
    ClosestPointObstacles,
    Constraint,
    ControllerSettings,
    DamperSettings,
    JointLimitDamper,
    Observation,
    QPSolver,
    ReactiveController,
    ScenarioSettings,
    build_neo,
    build_neoss,
    build_servo,
    make_scenario,
    manipulability_and_gradient,
    simulate,
)
from planner.reactive.neo import geometry_bodies
from planner.reactive.neoss import LearnedObstacles, SelfPenalty
from planner.resources import models_dir
from planner.world.obstacle import Obstacle

SHORT = ScenarioSettings(duration=0.3)


@pytest.fixture(scope="module")
def model(panda):
    """An untrained network (float64) and a small random SVM: the derivative identities hold for any weights."""
    c, r, s = body_frames(panda)
    rng = np.random.default_rng(3)
    k, b0 = penalty_coefficients(0.0, 1.0)
    svm = SelfCollisionModel(
        panda.name, panda.fingerprint, rng.uniform(-1, 1, (50, panda.n)), rng.normal(size=50), 0.5, 1.0,
        panda.lower, panda.upper, "symmetric", 0.0, 1.0, k, b0, -1.0,
    )  # fmt: skip
    return CollisionModel(panda, LinkSDF(c, r, s, act="silu", seed=7), svm, dtype=torch.float64, cutoff=None)


@pytest.fixture(scope="module")
def sphere_model(panda):
    """Each body's bounding sphere as its SDF (zero residual), no SVM: a conservative model for full runs."""
    c, r, s = body_frames(panda)
    net = LinkSDF(c, r, s, act="relu", seed=0)
    with torch.no_grad():
        net.weights[-1].zero_()
    return CollisionModel(panda, net)


@pytest.fixture(scope="module")
def servo(panda):
    return build_servo(panda)


def _q(panda, rng):
    return rng.uniform(panda.lower + 0.3, panda.upper - 0.3)


def _sphere_at(centre, radius=0.06):
    pose = np.eye(4)
    pose[:3, 3] = centre
    return Obstacle("sphere", (radius,), pose)


def _cloud(centre, radius, count, rng):
    v = rng.normal(size=(count, 3))
    return centre + radius * v / np.linalg.norm(v, axis=1, keepdims=True)


def _fd(f, q, h=1e-6):
    """(m, n) central finite differences of f: (n,) -> (m,)."""
    return np.stack([(f(q + h * e) - f(q - h * e)) / (2 * h) for e in np.eye(len(q))], axis=-1)


# --- Jacobians ------------------------------------------------------------------------------------
def test_point_jacobian_matches_finite_differences(panda, rng):
    conf = ArmConfiguration(panda)
    q = _q(panda, rng)
    bodies = np.array([3, 5, 8])
    p_body = rng.normal(size=(3, 3)) * 0.05
    conf.update(q)
    points = np.einsum("mij,mj->mi", conf.body_poses[bodies, :3, :3], p_body) + conf.body_poses[bodies, :3, 3]
    J = conf.point_jacobians(bodies, points)

    def world(x):
        conf.update(x)
        T = conf.body_poses[bodies]
        return (np.einsum("mij,mj->mi", T[:, :3, :3], p_body) + T[:, :3, 3]).ravel()

    assert np.allclose(J.reshape(-1, panda.n), _fd(world, q), atol=1e-7)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_manipulability_gradient_matches_finite_differences(name, request, rng):
    robot = request.getfixturevalue(name)
    conf = ArmConfiguration(robot)

    def m(x):
        conf.update(x)
        return np.array([manipulability_and_gradient(conf.frame_jacobian(robot.tool_frame_id))[0]])

    for _ in range(3):
        q = _q(robot, rng)
        conf.update(q)
        _, grad = manipulability_and_gradient(conf.frame_jacobian(robot.tool_frame_id))
        assert np.allclose(grad, _fd(m, q)[0], atol=1e-8)


def test_neo_row_is_the_closest_point_distance_gradient(panda):
    """-n^T J_l (the consistent form) is d(exact body-sphere distance)/dq: compare with coal by finite differences."""
    q = np.array([0.1, -0.3, 0.2, -2.2, 0.1, 2.0, 0.8])
    conf = ArmConfiguration(panda, q)
    k = panda.bodies.index("panda_link5")
    T = conf.body_poses[k]
    obstacle = _sphere_at(T[:3, 3] + T[:3, :3] @ panda.bodies_info[k].bounding_sphere[0] + [0.0, 0.25, 0.0])
    limit = ClosestPointObstacles(panda, ControllerSettings().obstacles, 24)
    world = Observation((obstacle,), np.zeros((1, 3)))
    G, _ = limit.compute_qp_inequalities(conf, world)
    pairs = limit.closest_points(conf, world)
    row = next(i for i, p in enumerate(sorted(pairs, key=lambda p: p[2])) if p[0] == k)
    geoms = [g for g, b in enumerate(geometry_bodies(panda)) if b == k]

    def distance(x):
        conf.update(x)
        limit.closest_points(conf, world)  # updates the geometry placements
        ds = []
        for g in geoms:
            M = limit.geometry_data.oMg[g]
            T_o = coal.Transform3s(obstacle.pose[:3, :3], obstacle.pose[:3, 3])
            ds.append(
                coal.distance(
                    panda.collision_model.geometryObjects[g].geometry,
                    coal.Transform3s(M.rotation, M.translation),
                    obstacle.coal_shape(),
                    T_o,
                    coal.DistanceRequest(),
                    coal.DistanceResult(),
                )
            )
        return np.array([min(ds)])

    assert np.allclose(-G[row], _fd(distance, q, 1e-5)[0], atol=2e-4)


def test_learned_row_is_the_gradient_of_D(panda, model, rng):
    """The NEO-SS row direction is dD/dq of the body's learned distance plus P(S(q)), by finite differences."""
    conf = ArmConfiguration(panda)
    penalty = SelfPenalty(model)
    limit = LearnedObstacles(model, ControllerSettings().obstacles, 24, penalty)
    q = _q(panda, rng)
    conf.update(q)
    hand = conf.body_poses[panda.bodies.index("panda_hand"), :3, 3]
    points = _cloud(hand + [0.15, 0.05, 0.05], 0.07, 200, rng)
    worst = limit.worst_points(conf, points, np.zeros(len(points), dtype=int))
    assert len(worst.D) > 0
    for k, p, D, grad in zip(worst.bodies, worst.points, worst.D, worst.grad):

        def d_body(x, k=k, p=p):
            conf.update(x)
            T = torch.as_tensor(conf.body_poses, dtype=torch.float64)
            with torch.no_grad():
                d = model.net(model.points_in_body_frames(T, torch.as_tensor(p[None], dtype=torch.float64)))
            return np.array([float(d[k, 0]) + model.self_penalty(x)])

        assert d_body(q)[0] == pytest.approx(D, abs=1e-9)
        assert np.allclose(grad, _fd(d_body, q)[0], atol=1e-6)


def test_worst_points_match_a_full_evaluation(panda, rng):
    """Ranking by the part spheres and evaluating the best 8 per (part, cluster) finds, for (nearly) every
    (body, cluster), the worst point that evaluating the whole cloud finds (trained model: the ranking relies
    on the network being close to a true distance)."""
    if not (models_dir() / "panda" / "sdf.npz").is_file():
        pytest.skip("needs the shipped Panda model")
    model = load_model(panda)
    conf = ArmConfiguration(panda)
    limit = LearnedObstacles(model, ControllerSettings().obstacles, 64, SelfPenalty(model))
    errors = []
    for _ in range(20):
        q = _q(panda, rng)
        conf.update(q)
        bodies = rng.integers(3, 9, size=3)
        offsets = rng.normal(size=(3, 3))
        offsets *= rng.uniform(0.2, 0.35, size=(3, 1)) / np.linalg.norm(offsets, axis=1, keepdims=True)
        centres = conf.body_poses[bodies, :3, 3] + offsets
        points = np.vstack([_cloud(c, rng.uniform(0.05, 0.1), 200, rng) for c in centres])
        labels = np.repeat(np.arange(3), 200)
        worst = limit.worst_points(conf, points, labels)
        T = torch.as_tensor(conf.body_poses, dtype=model.dtype)
        with torch.no_grad():
            d = model.net(model.points_in_body_frames(T, torch.as_tensor(points, dtype=model.dtype))).numpy()
        d = d + model.self_penalty(q)  # worst.D is the unified D = Gamma + P(S(q))
        found: dict[tuple[int, int], float] = {}
        for k, p, D in zip(worst.bodies, worst.points, worst.D):
            key = (int(k), int(labels[np.flatnonzero((points == p).all(1))[0]]))
            found[key] = min(found.get(key, np.inf), D)
        errors += [D - d[k, labels == c].min() for (k, c), D in found.items()]
    errors = np.array(errors)
    assert len(errors) > 50 and np.all(errors > -1e-6)
    assert np.mean(errors < 1e-6) > 0.98 and errors.max() < 5e-3


# --- dampers ----------------------------------------------------------------------------------------
def test_damper_bound():
    damper = DamperSettings(0.4, 0.02, 1.0)
    assert damper.bound(np.array([0.5]))[0] == np.inf
    assert damper.bound(np.array([0.02]))[0] == pytest.approx(0.0)
    assert damper.bound(np.array([-5.0]))[0] == pytest.approx(-1.0)  # recovery demand capped at xi
    with pytest.raises(InputError):
        DamperSettings(0.02, 0.4, 1.0)


def _approach(panda):
    """A configuration, a target pose 0.4 m ahead of the tool, and a static sphere in the way."""
    q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
    T = panda.frame_pose(q)
    target = T.copy()
    target[:3, 3] += [0.4, 0.0, 0.0]
    return q, target, T[:3, 3] + [0.19, 0.0, 0.0]


def test_learned_damper_stops_the_approach(panda, model, rng):
    """Servoing into a static sphere: D at the worst points never falls below d_s, step after step."""
    controller = build_neoss(model)
    q, target, centre = _approach(panda)
    controller.set_target(target)
    limit, d_s = controller.limits[1], controller.settings.obstacles.stop
    points = _cloud(centre, 0.06, 200, rng)
    world = Observation(points=points, labels=np.zeros(200, dtype=int), speed_bound=0.0)
    start = limit.worst_points(controller.conf, points, world.labels).D.min()
    moved = 0.0
    for _ in range(150):
        result = controller.step(q, world)
        assert result.ok
        q = q + 0.01 * result.qdot
        moved += 0.01 * np.abs(result.qdot).sum()
        controller.conf.update(q)
        assert limit.worst_points(controller.conf, points, world.labels).D.min() >= d_s - 1e-4
    assert moved > 0.05 and start > d_s


def test_neo_damper_stops_the_approach(panda):
    """The same with exact closest points; the mesh distance is only piecewise smooth, so allow 1 mm."""
    controller = build_neo(panda)
    q, target, centre = _approach(panda)
    controller.set_target(target)
    sphere = _sphere_at(centre)
    world = Observation((sphere,), np.zeros((1, 3)))
    for _ in range(150):
        result = controller.step(q, world)
        assert result.ok
        q = q + 0.01 * result.qdot
        assert panda.geometry.obstacle_clearance(q, [sphere]) >= controller.settings.obstacles.stop - 1e-3


def test_joint_damper_rows(panda):
    damper = JointLimitDamper(panda.lower, panda.upper, DamperSettings(0.9, 0.05, 1.0))
    conf = ArmConfiguration(panda, panda.lower + 0.05)  # at the stop distance of every lower limit
    G, h = damper.compute_qp_inequalities(conf, Observation())
    assert G.shape == (2 * panda.n, panda.n)
    assert np.allclose(h[: panda.n], 0.0) and np.all(np.isinf(h[panda.n :]) | (panda.upper - conf.q < 0.9))


# --- the QP -------------------------------------------------------------------------------------------
class _Infeasible:
    """qdot_0 <= -1 and qdot_0 >= 1 at once."""

    max_rows = 2

    def compute_qp_inequalities(self, conf, world):
        G = np.zeros((2, conf.robot.n))
        G[0, 0], G[1, 0] = 1.0, -1.0
        return Constraint(G, np.array([-1.0, -1.0]))


@pytest.mark.parametrize("solver", list(QPSolver))
def test_solver_failure_holds_still_and_is_counted(panda, solver):
    settings = ControllerSettings(solver=solver)
    controller = ReactiveController(panda, [_Infeasible()], settings)
    q, target, _ = _approach(panda)
    controller.set_target(target)
    result = controller.step(q, Observation())
    assert not result.ok and controller.failures == 1 and np.all(result.qdot == 0)
    feasible = build_servo(panda, settings)
    feasible.set_target(target)
    result = feasible.step(q, Observation())
    assert result.ok and feasible.failures == 0 and np.abs(result.qdot).max() > 0


def test_qp_has_fixed_structure(panda):
    controller = build_neo(panda)
    q, target, centre = _approach(panda)
    controller.set_target(target)
    far, near = Observation(), Observation((_sphere_at(centre),), np.zeros((1, 3)))
    (qp_far, _), (qp_near, _) = controller.build_qp(q, far), controller.build_qp(q, near)
    rows = 6 + 2 * panda.n + controller.settings.obstacle_rows
    assert qp_far.A.shape == qp_near.A.shape == (rows, panda.n + 6)
    obstacle = slice(6 + 2 * panda.n, rows)
    assert np.all(qp_far.A[obstacle] == 0) and np.all(np.isinf(qp_far.uba[obstacle]))
    assert np.isfinite(qp_near.uba[obstacle]).sum() > 0


# --- scenarios and runs ---------------------------------------------------------------------------------
def test_scenario_is_deterministic_and_aimed_at_the_naive_motion(panda, servo):
    a, b = make_scenario(panda, 3, servo), make_scenario(panda, 3, servo)
    assert np.array_equal(a.q_start, b.q_start) and np.array_equal(a.target, b.target)
    assert all(np.array_equal(s.centre, t.centre) for s, t in zip(a.spheres, b.spheres))
    assert 1 <= len(a.spheres) <= 3 and a.naive_collision_time is not None


def test_short_runs_complete_and_repeat(panda, sphere_model, servo):
    scenario = make_scenario(panda, 3, servo, SHORT)
    for name, controller in [("NEO", build_neo(panda)), ("NEO-SS", build_neoss(sphere_model))]:
        first = simulate(panda, controller, scenario, name, SHORT)
        again = simulate(panda, controller, scenario, name, SHORT)
        assert not first.collided and len(first.t) == SHORT.steps + 1
        assert np.array_equal(first.q, again.q)
        assert first.solver_failures == 0 and first.within_limits


def test_run_scenario_cli_writes_the_trajectory(panda, tmp_path):
    out = tmp_path / "run.json"
    assert run_scenario_cli(3, "NEO", str(out), settings=SHORT) == 0
    data = json.loads(out.read_text())
    assert len(data["t"]) == len(data["q"]) == len(data["min_distance"]) == SHORT.steps + 1
    assert data["collided"] is False and "reached" in data
    with pytest.raises(InputError, match="NEO-SS"):
        run_scenario_cli(3, "RRT", str(out), settings=SHORT)
