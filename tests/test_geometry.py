"""Exact geometry: signed point distance against independent methods, self-collision, obstacles."""

import coal
import igl
import numpy as np
import pytest

import planner
from planner.world.obstacle import Obstacle

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def test_signed_distance_sign_agrees_with_containment(panda, rng):
    body = panda.bodies_info[3]
    points = body.mesh.bounds[0] - 0.02 + rng.uniform(size=(3000, 3)) * (np.ptp(body.mesh.bounds, 0) + 0.04)
    d = panda.geometry.body_distance(3, points)
    V, F = np.asarray(body.meshes[0].vertices), np.asarray(body.meshes[0].faces, dtype=np.int64)
    inside = igl.winding_number(V, F, points) > 0.5  # generalised winding number: an independent sign
    confident = np.abs(d) > 1e-6
    assert np.all((d < 0)[confident] == inside[confident])
    assert inside.sum() > 100 and (~inside).sum() > 100


def test_signed_distance_magnitude_agrees_with_coal(panda, rng):
    body = panda.bodies_info[5]
    bvh = panda.collision_model.geometryObjects[5].geometry  # coal's BVH of the same STL, in its own frame
    points = rng.uniform(-0.4, 0.4, size=(300, 3))
    d = panda.geometry.body_distance(5, points)
    outside = d > 1e-4
    req, point = coal.DistanceRequest(), coal.Sphere(1e-12)
    ref = []
    for p in points[outside]:
        res = coal.DistanceResult()
        ref.append(coal.distance(bvh, coal.Transform3s(), point, coal.Transform3s(np.eye(3), p), req, res))
    assert outside.sum() > 100 and len(body.meshes) == 1
    assert np.allclose(d[outside], ref, atol=1e-6)


def test_whole_robot_distance_is_min_over_bodies(panda, rng):
    q = panda.random_configurations(1, rng)[0]
    points = rng.uniform(-0.8, 0.8, size=(500, 3)) + [0, 0, 0.5]
    poses = panda.body_poses(q)
    per_body = [panda.geometry.body_distance(k, (points - T[:3, 3]) @ T[:3, :3]) for k, T in enumerate(poses)]
    assert np.allclose(panda.exact_distance(q, points), np.min(per_body, axis=0), atol=1e-12)


def test_within_agrees_with_the_distance(panda, rng):
    """``within(q, P, m)`` is exactly ``distance(q, P) <= m``, for points inside, near and far from the arm."""
    q = panda.random_configurations(1, rng)[0]
    poses = panda.body_poses(q)
    near = np.concatenate([T[:3, 3] + rng.normal(scale=0.06, size=(300, 3)) for T in poses])  # around every body
    points = np.vstack([near, rng.uniform(-1.0, 1.0, (500, 3))])
    d = panda.geometry.distance(q, points)
    for margin in (0.0, 0.02, 0.05):
        np.testing.assert_array_equal(panda.geometry.within(q, points, margin), d <= margin)
    assert (d <= 0.0).any() and ((d > 0.0) & (d <= 0.02)).any()  # the test has points inside and in the band


def test_self_collision(panda):
    assert not panda.in_self_collision(READY)
    folded = READY.copy()
    folded[1], folded[3], folded[5] = 1.7, panda.lower[3], 2.0  # elbow folded fully, hand into the upper arm
    assert panda.in_self_collision(folded)
    assert panda.geometry.num_self_pairs == 44
    rng = np.random.default_rng(0)
    frac = np.mean([panda.in_self_collision(q) for q in panda.random_configurations(2000, rng)])
    assert 0.03 < frac < 0.10  # about 6 % for the Panda with fingers at 0.04 m


def test_self_clearance_bounds_the_mesh_distance_and_is_exact_near_contact(panda):
    """The hull pass bounds every self pair's mesh distance from below; under 2 cm it is the meshes' own."""
    import pinocchio as pin

    geometry = panda.geometry
    data, meshes = panda.model.createData(), pin.GeometryData(geometry.self_model)
    near = 0
    for q in panda.random_configurations(120, np.random.default_rng(3)):
        bound = geometry.self_clearance(q)
        assert (bound <= 0) == panda.in_self_collision(q) or (panda.in_self_collision(q) and bound < 1e-4)
        if bound <= 0:
            continue
        pin.computeDistances(panda.model, data, geometry.self_model, meshes, q)
        exact = min(r.min_distance for r in meshes.distanceResults)
        assert bound <= exact + 1e-9
        if exact < 0.02:
            near += 1
            assert bound == pytest.approx(exact, abs=1e-9)
    assert near >= 3  # the exact branch ran


def test_self_collision_is_certified_between_samples(panda):
    """Advancement on the self distance: a short step into self-contact fails wherever along it the contact
    starts, and the folded arm's approach fails just before the contact, not at a sample beyond it."""
    folded = READY.copy()
    folded[1], folded[3], folded[5] = 1.7, panda.lower[3], 2.0
    check = planner.PathChecker(panda).verify(np.vstack([READY, folded]))
    assert not check.ok and check.self_collision and check.reason.startswith("self-collision")
    s = check.positions[0]
    q_fail = READY + s * (folded - READY)
    assert not panda.in_self_collision(q_fail)  # stopped before the contact ...
    assert panda.geometry.self_clearance(q_fail) < 1e-4  # ... within the certification tolerance of it
    assert planner.PathChecker(panda).verify(np.vstack([READY, READY + 0.9 * s * (folded - READY)])).ok


def test_obstacle_clearance_matches_point_distance(panda, rng):
    box = Obstacle("box", (0.2, 0.3, 0.1), np.array([[1, 0, 0, 0.55], [0, 1, 0, 0.0], [0, 0, 1, 0.3], [0, 0, 0, 1.0]]))
    clearance = panda.geometry.obstacle_clearance(READY, [box])
    cloud = box.sample_surface(20000, rng)
    cloud_min = panda.exact_distance(READY, cloud).min()
    assert clearance > 0
    assert clearance <= cloud_min + 1e-9 and cloud_min - clearance < 0.01  # dense cloud ~ true clearance
    far = Obstacle("sphere", (0.05,), np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3.0], [0, 0, 0, 1.0]]))
    assert panda.geometry.obstacle_clearance(READY, [far]) > 1.5
    hit = Obstacle("sphere", (0.05,), np.eye(4))  # at the base origin, inside link0
    assert panda.geometry.obstacle_clearance(READY, [hit]) <= 0


@pytest.mark.parametrize("kind,size", [("box", (0.2, 0.4, 0.6)), ("sphere", (0.3,)), ("cylinder", (0.5, 0.2))])
def test_primitive_signed_distance(kind, size, rng):
    ob = Obstacle(kind, size)
    surface = ob.sample_surface(500, rng)
    assert np.abs(ob.signed_distance(surface)).max() < 2e-3  # tessellated surface vs analytic
    assert ob.signed_distance(np.zeros((1, 3)))[0] < 0
    top = {"box": 0.3, "sphere": 0.3, "cylinder": 0.25}[kind]  # half extent along z
    assert np.isclose(ob.signed_distance(np.array([[0.0, 0.0, 2.0]]))[0], 2.0 - top)


def test_bad_inputs_raise_specific_errors(panda):
    with pytest.raises(planner.InputError, match=r"shape \(7,\)"):
        panda.body_poses(np.zeros(6))
    with pytest.raises(planner.InputError, match="NaN"):
        panda.exact_distance(np.full(7, np.nan), np.zeros((1, 3)))
    with pytest.raises(planner.InputError, match=r"\(N, 3\)"):
        panda.exact_distance(READY, np.zeros((4, 2)))
    with pytest.raises(planner.InputError, match="inf"):
        panda.exact_distance(READY, np.array([[0, 0, np.inf]]))
    with pytest.raises(planner.InputError, match="kind"):
        Obstacle("cone", (1.0, 1.0))
    with pytest.raises(planner.InputError, match="positive"):
        Obstacle("box", (1.0, -1.0, 1.0))


def test_robot_errors(tmp_path):
    with pytest.raises(planner.RobotError, match="available"):
        planner.Robot.load("pandaa")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(planner.RobotError, match="parse"):
        planner.Robot.load(bad)
    with pytest.raises(planner.RobotError, match="not found"):
        planner.Robot.load(tmp_path / "missing.urdf")


def test_scene_collision_matches_the_python_reference(panda, rng):
    """The C++ scene model: clearance is a lower bound of the pairwise mesh clearance and exact near
    contact; the boolean check agrees with self-collision plus clearance <= 0."""
    from planner.world.collision import SceneCollision
    from planner.world.scene import load_mbm_family, mbm_root

    scene = load_mbm_family(mbm_root() / "bookshelf_small_panda")[0].scene
    fast = SceneCollision(panda, scene.obstacles)
    near = hits = 0
    for q in panda.random_configurations(300, rng):
        exact = panda.geometry.obstacle_clearance(q, scene.obstacles)
        c = fast.clearance(q)
        assert c <= exact + 1e-6  # qhull places hull vertices to ~1e-7 m; certification needs 1e-4 m
        if exact < fast.refine_below:
            near += 1
            assert abs(c - exact) < 1e-9
        truth = panda.in_self_collision(q) or exact <= 0
        hits += truth
        assert fast.collides(q) == truth or abs(exact) < 1e-6
    assert near > 5 and 10 < hits < 290  # both regimes and both verdicts were exercised
    assert SceneCollision(panda, []).clearance(READY) == np.inf


def test_scene_collision_pair_bounds_are_below_every_pair_distance(panda, rng):
    """``clearance`` skips the pairs whose bound (bounding sphere vs bounding box) is above the best distance found:
    each bound must lie below that pair's hull distance, at every configuration, on a turned shelf (boxes at a yaw)."""
    import pinocchio as pin

    from planner.world.collision import SceneCollision
    from planner.world.scene import load_mbm_family, mbm_root

    scene = load_mbm_family(mbm_root() / "bookshelf_thin_panda")[0].scene
    sc = SceneCollision(panda, scene.obstacles)
    tight = 0
    for q in panda.random_configurations(200, rng):
        pin.computeDistances(panda.model, panda.data, sc._hull, sc._hull_data, panda.pin_q(q))
        hull = np.array([r.min_distance for r in sc._hull_data.distanceResults])
        bounds = sc._pair_bounds(panda.data.oMi)
        assert np.all(bounds <= np.maximum(hull, 0.0) + 1e-9)  # a penetrating pair: a bound <= 0, not its depth
        tight += int(np.sum(bounds > hull - 0.05))  # bounds within 5 cm of the truth: the culling can stop early
    assert tight > 200
