"""Reactive control: QP rows against finite differences, damper behaviour, solver failures, scenarios, short runs."""

import json

import coal
import numpy as np
import pytest
import torch

from planner.bench import reactive as bench_module
from planner.bench.reactive import bench_reactive, failure_cause, run_scenario_cli, wilson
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
    Sensing,
    build_neo,
    build_neoss,
    build_servo,
    make_scenario,
    manipulability_and_gradient,
    simulate,
)
from planner.reactive.neo import ExactCloudObstacles, geometry_bodies
from planner.reactive.neoss import CloudRadius, LearnedObstacles, SelfCollisionDamper, SelfPenalty
from planner.reactive.selfrows import ExactSelfDamper
from planner.reactive.sim import ObservationStream, RunResult, reach_exists, target_clearance
from planner.resources import models_dir
from planner.world.cloud import estimate_radius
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


def _centres_near_bodies(conf, count, reach, rng):
    """(count, 3) points ``reach`` (low, high) m from the origins of random distal bodies (3-8) at ``conf``."""
    bodies = rng.integers(3, 9, size=count)
    offsets = rng.normal(size=(count, 3))
    offsets *= rng.uniform(*reach, size=(count, 1)) / np.linalg.norm(offsets, axis=1, keepdims=True)
    return conf.body_poses[bodies, :3, 3] + offsets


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
        centres = _centres_near_bodies(conf, 3, (0.2, 0.35), rng)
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
    settings = ControllerSettings(solver=solver, relaxation_cost=0.0)  # hard rows, as in NEO
    controller = ReactiveController(panda, [_Infeasible()], settings)
    q, target, _ = _approach(panda)
    controller.set_target(target)
    result = controller.step(q, Observation())
    assert not result.ok and controller.failures == 1 and np.all(result.qdot == 0)
    feasible = build_servo(panda, settings)
    feasible.set_target(target)
    result = feasible.step(q, Observation())
    assert result.ok and feasible.failures == 0 and np.abs(result.qdot).max() > 0


@pytest.mark.parametrize("solver", list(QPSolver))
def test_relaxed_rows_keep_the_qp_feasible(panda, solver):
    """Rows that cannot all hold: the relaxation r takes the least violation (here 1 rad/s) instead of failing."""
    controller = ReactiveController(panda, [_Infeasible()], ControllerSettings(solver=solver))
    q, target, _ = _approach(panda)
    controller.set_target(target)
    result = controller.step(q, Observation())
    assert result.ok and controller.failures == 0
    assert result.relaxation == pytest.approx(1.0, abs=1e-4) and abs(result.qdot[0]) < 1e-4
    feasible = build_servo(panda, ControllerSettings(solver=solver))
    feasible.set_target(target)
    assert feasible.step(q, Observation()).relaxation < 1e-6  # r = 0 whenever the rows can all be met


def test_qp_has_fixed_structure(panda):
    controller = build_neo(panda)
    q, target, centre = _approach(panda)
    controller.set_target(target)
    far, near = Observation(), Observation((_sphere_at(centre),), np.zeros((1, 3)))
    (qp_far, _), (qp_near, _) = controller.build_qp(q, far), controller.build_qp(q, near)
    rows = 6 + 2 * panda.n + controller.settings.obstacle_rows
    assert qp_far.A.shape == qp_near.A.shape == (rows, panda.n + 7)  # qdot, the servo slack, the relaxation
    obstacle = slice(6 + 2 * panda.n, rows)
    assert np.all(qp_far.A[obstacle, : panda.n] == 0) and np.all(np.isinf(qp_far.uba[obstacle]))
    joints = slice(6, 6 + 2 * panda.n)  # the joint-limit rows are never relaxed
    assert (
        np.all(qp_far.A[obstacle, -1] == -1.0) and np.all(qp_far.A[:6, -1] == 0) and np.all(qp_far.A[joints, -1] == 0)
    )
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


# --- reaching the target ----------------------------------------------------------------------------------
def _free_run(panda, controller, seed, settings):
    scenario = make_scenario(panda, seed, build_servo(panda, controller.settings), settings)
    return simulate(panda, controller, scenario.without_obstacles(), "free", settings)


def test_free_space_targets_are_reached(panda):
    """Every reachable target is reached in free space: pose error under 1 cm and 0.02 rad (summed under 0.01)."""
    settings = ScenarioSettings(duration=6.0)
    for seed in (3, 6, 30):  # 30: with the reference manipulability weight, a joint limit near a singularity traps it
        controller = build_neo(panda)
        run = _free_run(panda, controller, seed, settings)
        assert run.reached and run.reach_time < 5.0 and not run.collided
        controller.conf.update(run.q[-1])
        error = controller.pose_task.compute_error(controller.conf)
        assert np.linalg.norm(error[:3]) < 0.01 and np.linalg.norm(error[3:]) < 0.02
        assert run.pose_error[-1] < 1e-3 and run.solver_failures == 0


def test_the_manipulability_term_stalls_the_unfaded_servo(panda):
    """The stall's cause: with NEO's constant manipulability weight (no fade near the target) the slack, priced
    1/e, pulls the arm towards the target with a force that does not grow as e shrinks, and J_m holds it off."""
    settings = ScenarioSettings(duration=10.0)
    stalled = ControllerSettings(gain=1.0, manipulability_weight=1.0, manipulability_fade=0.0, gain_knee=0.0)  # NEO
    run = _free_run(panda, build_servo(panda, stalled), 6, settings)
    assert not run.reached and run.pose_error[-1] > 0.03


def test_exact_cloud_rows_are_the_exact_distance_gradient(panda, rng):
    """NEO from points: the worst point per (body, cluster) is the full cloud's (nearly always), and the row is
    d(exact mesh distance)/dq."""
    limit = ExactCloudObstacles(panda, ControllerSettings().obstacles, 64)
    conf = ArmConfiguration(panda)
    errors = []
    for _ in range(6):
        q = _q(panda, rng)
        conf.update(q)
        points = np.vstack([_cloud(c, 0.05, 150, rng) for c in _centres_near_bodies(conf, 2, (0.2, 0.3), rng)])
        labels = np.repeat(np.arange(2), 150)
        worst = limit.worst_points(conf, points, labels)
        found: dict[tuple[int, int], float] = {}
        for k, p, D in zip(worst.bodies, worst.points, worst.D):
            key = (int(k), int(labels[np.flatnonzero((points == p).all(1))[0]]))
            found[key] = min(found.get(key, np.inf), D)
        for (k, c), D in found.items():
            T = conf.body_poses[k]
            exact = np.abs(panda.geometry.body_distance(k, (points[labels == c] - T[:3, 3]) @ T[:3, :3]))
            errors.append(D - exact.min())
        k, p, D, grad = worst.bodies[0], worst.points[0], worst.D[0], worst.grad[0]

        def distance(x, k=k, p=p):
            conf.update(x)
            T = conf.body_poses[k]
            return np.abs(panda.geometry.body_distance(k, ((p - T[:3, 3]) @ T[:3, :3])[None]))

        assert distance(q)[0] == pytest.approx(D, abs=1e-9)
        assert np.allclose(grad, _fd(distance, q)[0], atol=1e-5)
    errors = np.array(errors)
    assert len(errors) > 10 and np.all(errors > -1e-9) and np.mean(errors < 1e-9) > 0.9 and errors.max() < 5e-3


def test_self_row_acts_on_the_svm_score(panda, model):
    """The self row's distance is S(q) - threshold with gradient dS/dq (the penalty P is flat far too long)."""
    penalty = SelfPenalty(model)
    damper = SelfCollisionDamper(penalty, ControllerSettings().self_collision)
    q = np.array([0.1, -0.3, 0.2, -2.2, 0.1, 2.0, 0.8])
    conf = ArmConfiguration(panda, q)
    s, ds = model.selfcollision.score_and_gradient(q)
    value, grad = penalty.score(q)
    assert value == pytest.approx(s[0] - model.selfcollision.threshold) and np.allclose(grad, ds[0])
    G, h = damper.compute_qp_inequalities(conf, Observation())
    assert np.allclose(G, -ds) and np.allclose(h, ControllerSettings().self_collision.bound(np.array([value])))


def test_parked_obstacle_leaves_no_reach(panda, servo):
    settings = ScenarioSettings()
    parked = make_scenario(panda, 1000, servo, settings, parked=True)
    assert parked.parked and parked.spheres[0].stop < settings.duration
    assert target_clearance(panda, parked, settings)[-1] < 0  # the sphere rests on the tool bodies at the target
    assert not reach_exists(panda, parked, settings, 0.02)
    assert reach_exists(panda, make_scenario(panda, 3, servo, settings), settings, 0.02)


def test_sensed_observations(panda, servo):
    """Noisy samples and the camera cloud carry points only (no exact primitives), labelled per sphere."""
    settings = ScenarioSettings(duration=0.3)
    scenario = make_scenario(panda, 3, servo, settings)
    rng = np.random.default_rng(0)
    t = 2.0
    samples = scenario.observation(t, Sensing.SAMPLES, settings, rng)
    exact = scenario.observation(t, Sensing.SPHERES, settings, np.random.default_rng(0))
    assert samples.obstacles == () and len(exact.obstacles) == len(scenario.spheres)
    assert 0.001 < np.abs(samples.points - exact.points).mean() < 0.01  # the same samples, moved by the noise
    camera = scenario.observation(t, Sensing.CAMERA, settings, rng)
    assert camera.obstacles == () and len(camera.points) > 20 and camera.speed_bound == scenario.speed_bound
    for label in np.unique(camera.labels):
        sphere = scenario.spheres[label].at(t)
        d = np.linalg.norm(camera.points[camera.labels == label] - sphere.pose[:3, 3], axis=1) - sphere.size[0]
        assert np.abs(d).max() < 0.01  # on the sphere's surface, up to the depth noise


def test_bench_json_keys_and_plot_where_told(panda, sphere_model, tmp_path, monkeypatch):
    """The rows carry success, reached and reached_and_free per controller and sensing; the plot goes where it is
    told (or beside the JSON) and nothing is written into the working directory."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    settings = ScenarioSettings(duration=0.2)
    out = bench_reactive(
        1, model=sphere_model, settings=settings, parked=1, plot_path=tmp_path / "p" / "runs.png", progress=False
    )
    for rows in [out["rows"], *out["sensed"].values()]:
        for name in ("NEO", "NEO-SS"):
            row = rows[name]
            assert {"success", "reached", "reached_and_free", "no_reach", "step_ms_median", "step_ms_p95"} <= set(row)
            assert 0 <= row["reached_and_free"] <= min(row["reached"], 1.0)
    assert set(out["sensed"]) == {"samples", "camera"} and set(out["free_space"]) == {"NEO", "NEO-SS"}
    assert out["scenarios"]["random"] == 1 and out["scenarios"]["parked"] == 1
    assert (tmp_path / "p" / "runs.png").stat().st_size > 1000
    json.dumps(out)
    bench_reactive(
        1,
        model=sphere_model,
        settings=settings,
        parked=0,
        sensing=(Sensing.SPHERES,),
        json_path=tmp_path / "j" / "bench.json",
        progress=False,
    )
    assert (tmp_path / "j" / "bench.png").is_file() and (tmp_path / "j" / "bench.json").is_file()
    assert list((tmp_path / "work").iterdir()) == []


# --- issue 35: trusted self rows, rows between points, the held-out report ---------------------------------
def test_exact_self_rows_are_hull_distance_gradients(panda, rng):
    """The rows' distances are the hull pass's (a lower bound of the exact self clearance, equal to
    ``self_clearance`` where no pair needs refining) and their gradients match finite differences."""
    damper = ExactSelfDamper(panda, DamperSettings(0.5, 0.005, 0.5), max_rows=3)
    conf = ArmConfiguration(panda)
    checked = 0
    for _ in range(20):
        q = _q(panda, rng)
        conf.update(q)
        d, grad = damper.rows(conf)
        hull = damper.distances(conf)
        assert np.allclose(d, np.sort(hull)[: len(d)])
        if len(d) == 0 or d[0] <= 0.002:
            continue
        assert d[0] <= panda.geometry.self_clearance(q, refine_below=1.0) + 1e-9  # a lower bound of the meshes
        order = np.argsort(hull)[: len(d)]

        def f(x, order=order):
            conf.update(x)
            return damper.distances(conf)[order]

        fd = _fd(f, q, h=1e-3)  # GJK's tolerance (about 1e-6 m) swamps smaller steps
        conf.update(q)
        assert np.allclose(grad, fd, atol=5e-3), (grad, fd)
        checked += 1
    assert checked >= 10


def test_exact_self_rows_are_hard_and_stop_the_approach(panda):
    """The self rows take no relaxation, and a servo driving the hand into link 0 stops short of contact."""
    settings = ControllerSettings()
    damper = ExactSelfDamper(panda, settings.exact_self, 4)
    controller = ReactiveController(
        panda, [JointLimitDamper(panda.limit_lower, panda.limit_upper, settings.joints), damper], settings
    )
    assert not controller._relaxable.any()
    q = np.array([0.0, 0.2, 0.0, -2.6, 0.0, 2.6, 0.8])
    T = panda.frame_pose(q)
    T[:3, 3] = [0.0, 0.0, 0.15]  # the tool inside the base link's reach
    controller.set_target(T)
    for _ in range(400):
        q = q + 0.01 * controller.step(q, Observation()).qdot
        assert panda.geometry.self_clearance(q) > 0.003
    with pytest.raises(InputError):
        ExactSelfDamper(panda, settings.exact_self, 4, gate=1.0)  # a gate needs the score


def test_cloud_radius_is_the_certificate_radius_and_moves_the_rows(panda, model, rng):
    """r is estimate_radius of the cloud, kept for ``every`` calls; the rows' distances are D - r."""
    points = _cloud(np.array([0.4, 0.0, 0.5]), 0.08, 300, rng)
    radius = CloudRadius(every=3)
    r = radius(points)
    assert r == pytest.approx(estimate_radius(points, sample=200)) and 0.002 <= r <= 0.03
    assert radius(points[:20]) == r and radius(points[:20]) == r and radius(points[:20]) != r  # every 3rd call
    radius.reset()
    assert radius(points) == r
    plain = LearnedObstacles(model, DamperSettings(0.4, 0.02, 1.0), 64, SelfPenalty(model))
    inflated = LearnedObstacles(model, DamperSettings(0.4, 0.02, 1.0), 64, SelfPenalty(model), radius=CloudRadius())
    q = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])
    conf = ArmConfiguration(panda, q)
    near = conf.body_poses[7, :3, 3] + np.array([0.15, 0.0, 0.0])
    cloud = _cloud(near, 0.06, 300, rng)
    world = Observation(points=cloud, labels=np.zeros(len(cloud), dtype=int), speed_bound=0.2)
    r = estimate_radius(cloud, sample=200)
    w0, w1 = plain.worst_points(conf, cloud, world.labels), plain.worst_points(conf, cloud, world.labels, r)
    assert len(w0.D) > 0 and np.allclose(w1.D[: len(w0.D)], w0.D - r)
    _, h = inflated.compute_qp_inequalities(conf, world)
    assert np.allclose(h, DamperSettings(0.4, 0.02, 1.0).bound(w1.D) - 0.2)


def test_observation_stream_is_the_scenario_stream_and_checked(panda, servo, sphere_model):
    settings = ScenarioSettings(duration=0.05)
    scenario = make_scenario(panda, 3, servo, settings)
    stream = ObservationStream(scenario, Sensing.SAMPLES, settings)
    rng = np.random.default_rng([scenario.seed, 1])
    for i in range(3):
        expected = scenario.observation(i * settings.dt, Sensing.SAMPLES, settings, rng)
        assert np.array_equal(stream.at(i).points, expected.points)
    assert stream.at(1) is stream.at(1)  # kept: a second run sees the same cloud
    with pytest.raises(InputError):
        simulate(panda, build_neo(panda), scenario, "NEO", settings, Sensing.SPHERES, stream)


def test_wilson_interval_and_failure_causes():
    assert wilson(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson(196, 200) == pytest.approx((0.9497, 0.9922), abs=1e-4)
    with pytest.raises(InputError):
        wilson(3, 2)

    def run(collided, self_hit, within):
        z = np.zeros(2)
        return RunResult("NEO", 0, z, np.zeros((2, 7)), z, collided, self_hit, None, True, 0.0, 0.0, within, 0)

    assert failure_cause(run(True, True, True)) == "self contact"
    assert failure_cause(run(True, False, False)) == "obstacle contact"
    assert failure_cause(run(False, False, False)) == "joint limit"
    assert failure_cause(run(False, False, True)) is None


def test_bench_keeps_scenarios_and_reports_held_out_seeds(panda, sphere_model, tmp_path, monkeypatch):
    """--first moves the seeds, --cache keeps each scenario (a second call runs none), failures carry a cause."""
    settings = ScenarioSettings(duration=0.1)
    kwargs = dict(model=sphere_model, settings=settings, parked=0, sensing=(Sensing.SPHERES,), progress=False)
    out = bench_reactive(2, first=60, free_space=False, cache=tmp_path / "kept", **kwargs)
    assert out["settings"]["seeds"] == "60..61" and out["free_space"] == {}
    assert [r["seed"] for r in out["rows"]["NEO-SS"]["runs"]] == [60, 61]
    ci = out["rows"]["NEO"]["intervals"]["collision_free"]
    assert ci["of"] == 2 and ci["ci95"][0] <= ci["rate"] <= ci["ci95"][1]
    assert set(out["failing"]["spheres"]) == {"NEO", "NEO-SS"}
    kept = list((tmp_path / "kept").iterdir())
    assert len(kept) == 2 and all(p.suffix == ".npz" for p in kept)  # plain arrays: read back without pickle

    def fail(*args):
        raise AssertionError("a kept scenario was run again")

    table = bench_module.markdown_table(out)
    assert table.count("\n") == 3 and "| spheres | NEO-SS |" in table and "/2)" in table
    monkeypatch.setattr(bench_module, "_scenario_task", fail)
    again = bench_reactive(2, first=60, free_space=False, cache=tmp_path / "kept", **kwargs)
    assert again["rows"]["NEO"]["runs"] == out["rows"]["NEO"]["runs"]
    with pytest.raises(InputError):
        bench_reactive(2, first=999, **kwargs)
