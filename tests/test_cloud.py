"""Point clouds as obstacles: exact queries against libigl, the certificate's radius, the self filter, solve."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

import planner
from planner.world.cloud import (
    CloudCollision,
    estimate_radius,
    filter_robot,
    point_triangles,
    robot_points,
    voxel_downsample,
    winding_number,
)
from planner.world.scene import Scene, load_mbm_family

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


@pytest.fixture(scope="module")
def robot():
    return planner.Robot.load("panda")


@pytest.fixture(scope="module")
def shelf():
    return load_mbm_family("bookshelf_small_panda")[0]


def test_cloud_queries_match_libigl(robot, shelf):
    cloud = shelf.scene.pointcloud(1500.0, seed=3)
    collision = CloudCollision(robot, cloud, cutoff=0.05)
    Q = np.vstack([shelf.goal, robot.random_configurations(40, np.random.default_rng(1))])
    for q in Q:
        exact = float(robot.geometry.distance(q, cloud).min())
        signed = collision.signed_clearance(q)
        assert signed <= exact + 1e-9  # a lower bound everywhere
        if exact < 0.05:
            assert signed == pytest.approx(exact, abs=1e-9)  # exact where it matters
        assert collision.valid(q) == (exact > 0)
        assert collision.valid(q, 0.01) == (exact > 0.01)


def test_reduced_cloud_keeps_a_certified_bound(robot, shelf):
    cloud = shelf.scene.pointcloud(1500.0, seed=4)
    collision = CloudCollision(robot, cloud, max_points=len(cloud) // 4)
    assert collision.slack > 0 and len(collision.points) <= len(cloud) // 4
    for q in robot.random_configurations(20, np.random.default_rng(2)):
        exact = float(np.abs(robot.geometry.distance(q, cloud)).min())  # surface distance, every original point
        if exact < 0.05:
            d, _ = collision.nearest_point(q, 0.05)
            assert d <= exact + 1e-9  # a lower bound on every original point, not only the representatives
        assert collision.surface_clear(q, exact - 1e-6 - collision.slack) or exact < collision.slack


def test_point_triangles_cover_every_point_once_within_one_cell():
    points = np.random.default_rng(0).uniform(-0.5, 0.5, (20_000, 3)) * [1.0, 1.0, 0.02]  # a thin slab
    cell = 0.02
    T = point_triangles(points, cell)
    assert np.array_equal(np.unique(T), np.arange(len(points)))
    assert sum(len(np.unique(t)) for t in T) == len(points)  # each point in one triangle only
    keys = np.floor(points / cell)
    assert all((keys[t] == keys[t[0]]).all() for t in T)  # a triangle's points share a cell
    assert len(T) < 0.5 * len(points)
    assert np.array_equal(point_triangles(points[:5]), np.repeat(np.arange(5)[:, None], 3, axis=1))


def test_a_grouped_cloud_is_exact_where_it_decides_and_conservative_in_its_margins(robot, shelf):
    """A cloud above ``group_above`` points goes into the tree as triangles: validity stays exact (a triangle
    hit goes to libigl on the points), margin queries only err towards "not clear"."""
    cloud = shelf.scene.pointcloud(40000.0, seed=6)  # a dense cloud (spacing ~3 mm), around the goal's hand
    cloud = cloud[np.linalg.norm(cloud - robot.frame_pose(shelf.goal)[:3, 3], axis=1) < 0.3]
    exact = CloudCollision(robot, cloud)
    grouped = CloudCollision(robot, cloud, group_above=1000)
    assert exact.exact_hits and not grouped.exact_hits and len(grouped._triangles) < 0.6 * len(cloud)
    rng = np.random.default_rng(4)
    near = np.clip(shelf.goal + rng.normal(0.0, 0.15, (60, robot.n)), robot.lower, robot.upper)
    disagree = 0
    for q in np.vstack([shelf.goal, near]):
        for margin in (0.0, 0.01):
            assert grouped.valid(q, margin) == exact.valid(q, margin)
        for margin in (0.005, 0.02):
            if grouped.surface_clear(q, margin):
                assert exact.surface_clear(q, margin)  # clear of the triangles: clear of every point
            else:
                disagree += exact.surface_clear(q, margin)
    assert disagree < 10  # conservative by less than a cell: rarely


def test_nearest_point_bisects_margin_queries_to_the_exact_distance(robot, shelf):
    cloud = shelf.scene.pointcloud(1500.0, seed=5)
    collision = CloudCollision(robot, cloud)
    found = 0
    near_goal = shelf.goal + np.random.default_rng(3).normal(0.0, 0.1, (30, robot.n))  # the shelf within reach
    for q in np.vstack([shelf.goal, np.clip(near_goal, robot.lower, robot.upper)]):
        surface = robot.geometry.distance(q, cloud)
        exact = float(surface.min())
        if exact <= 0:  # a point inside: primitive objects are solid to coal, meshes hollow (both fine on paths)
            continue
        hit = collision.nearest_point(q, 0.03)
        if exact > 0.03:
            assert hit is None
            continue
        found += 1
        d, point = hit
        assert exact - 2e-4 <= d <= exact + 1e-9  # within the bisection's tolerance, never above
        p_index = int(np.argmin(np.linalg.norm(cloud - point, axis=1)))
        assert np.allclose(cloud[p_index], point) and surface[p_index] <= d + 2e-4  # a real point that near
    assert found >= 5


def test_voxel_downsample_slack_bounds_every_point():
    points = np.random.default_rng(0).uniform(-1, 1, (5000, 3))
    means, slack = voxel_downsample(points, 0.1)
    assert len(means) < len(points) and 0 < slack <= 0.1 * np.sqrt(3) / 2
    nearest = np.min(np.linalg.norm(points[:, None] - means[None], axis=2), axis=1)
    assert nearest.max() <= slack + 1e-12
    with pytest.raises(planner.InputError):
        voxel_downsample(points, 0.0)


def test_winding_number_tells_inside(robot):
    V, F = robot.geometry.components[4][0]
    P = np.random.default_rng(0).uniform(-0.2, 0.2, (200, 3))
    inside = np.array([winding_number(V, F, p) > 0.5 for p in P])
    assert np.array_equal(inside, robot.geometry.body_distance(4, P) < 0)


def _wall_touching(robot, q, depth: float = 0.002, spacing: float = 0.03):
    """A wall whose face the robot at q enters by ``depth``, and a grid cloud on that face whose points sit
    away from where the robot enters (it passes between them)."""
    vertices = np.vstack(
        [(T[:3, :3] @ b.mesh.vertices.T).T + T[:3, 3] for T, b in zip(robot.body_poses(q), robot.bodies_info)]
    )
    tip = vertices[np.argmax(vertices[:, 0])]
    x0 = tip[0] - depth
    pose = np.eye(4)
    pose[:3, 3] = [x0 + 0.01, tip[1], tip[2]]
    wall = planner.Obstacle("box", (0.02, 1.0, 1.0), pose, "wall")
    offsets = (np.arange(-15, 16) + 0.5) * spacing  # the tip sits in the middle of a grid cell
    y, z = np.meshgrid(tip[1] + offsets, tip[2] + offsets)
    cloud = np.column_stack([np.full(y.size, x0), y.ravel(), z.ravel()])
    return wall, cloud


def test_certificate_fails_a_path_passing_between_sparse_points(robot):
    q = np.array([0.0, 0.3, 0.0, -1.8, 0.0, 2.1, 0.785])
    wall, cloud = _wall_touching(robot, q)
    path = np.vstack([q, q])
    assert not planner.PathChecker(robot, [wall]).verify(path).ok  # the robot touches the true face
    assert planner.PathChecker(robot, None, cloud, cloud_radius=0.0).verify(path).ok  # no point is touched
    r = estimate_radius(cloud)
    assert r == pytest.approx(0.75 * 0.03)  # on a grid every face point lies within 0.71 x spacing of a sample
    check = planner.PathChecker(robot, None, cloud, cloud_radius=r).verify(np.vstack([q - 0.05, q]))
    assert not check.ok and "certificate needs" in check.reason and check.cloud_witnesses


def test_endpoint_closer_than_r_is_accepted_at_its_own_clearance(robot):
    q = np.array([0.0, 0.3, 0.0, -1.8, 0.0, 2.1, 0.785])
    _, cloud = _wall_touching(robot, q, depth=-0.006)  # the robot stops 6 mm short of the face
    c = planner.PathChecker(robot, None, cloud, cloud_radius=0.02)
    assert 0 < c.clearance(q) < 0.02
    back = q.copy()
    back[1] -= 0.4  # away from the wall
    check = c.verify(np.vstack([back, q]))
    assert check.ok, check.reason
    # a certified lower bound: at least half the goal's own clearance, never above it
    assert 0.5 * c.clearance(q) - 1e-9 <= check.cloud_clearance <= c.clearance(q) + 1e-9


def test_self_filter_removes_the_arm_from_a_rig_cloud(robot):
    floor = planner.Obstacle("box", (2.0, 2.0, 0.02), np.diag([1.0, 1.0, 1.0, 1.0]), "floor")
    floor.pose[2, 3] = -0.011
    cameras = planner.camera_rig((0.3, 0.0, 0.4), 1.4, 1.0, count=4, width=96, height=72)
    cloud = planner.capture_cloud(cameras, [floor], robot, READY, seed=0)
    on_robot = robot.exact_distance(READY, cloud) < 0.005
    assert on_robot.sum() > 200  # the cameras see the arm
    kept = filter_robot(cloud, robot, READY, padding=0.01)
    assert len(kept) == len(cloud) - on_robot.sum() - np.sum(
        (robot.exact_distance(READY, cloud) >= 0.005) & (robot.exact_distance(READY, cloud) <= 0.01)
    )
    assert robot.exact_distance(READY, kept).min() > 0.01
    assert np.abs(floor.signed_distance(kept)).max() < 0.01  # what is left is the floor
    np.testing.assert_array_equal(cloud[~robot_points(cloud, robot, READY, 0.01)], kept)  # the same points, a mask


def test_what_depends_on_the_points_alone_is_kept_by_content(robot):
    """Two checkers of equal clouds (different arrays) share the points' BVH and r; a cloud changed in place after a
    call is a new cloud: its checker sees the new points, not the kept ones."""
    from planner.world.cloud import CloudCollision, estimate_radius

    cloud = Scene([planner.Obstacle("box", (0.1, 0.6, 0.1), np.eye(4), "bar")]).pointcloud(3000.0, seed=0) + [
        0.5,
        0,
        0.4,
    ]
    a, b = CloudCollision(robot, cloud), CloudCollision(robot, cloud.copy())
    assert a._shape is b._shape and estimate_radius(cloud) == estimate_radius(cloud.copy())
    d, _ = cKDTree(cloud).query(cloud, k=2)
    assert estimate_radius(cloud) == pytest.approx(np.clip(0.75 * np.percentile(d[:, 1], 90), 0.002, 0.03))
    cloud[:, 2] += 1.0  # moved in place
    c = CloudCollision(robot, cloud)
    assert c._shape is not a._shape and c.points[:, 2].min() > a.points[:, 2].max()
    np.testing.assert_allclose(a.points, cloud - [0, 0, 1.0], atol=1e-12)  # the kept copy did not move with it
    from planner.world import cloud as clouds

    for cache in (clouds._SPACINGS, clouds._POINT_SHAPES):  # the keys compare by digest: they hold no cloud
        assert len(cache) and all(key.points is None and key.tree is None for key in cache._values)


def test_solve_from_a_cloud_is_certified_and_reports_r(robot):
    pose = np.eye(4)
    pose[:3, 3] = [0.45, 0.0, 0.45]
    scene = Scene([planner.Obstacle("box", (0.1, 0.6, 0.1), pose, "bar")])
    cloud = scene.pointcloud(3000.0, seed=0)
    start = READY
    goal = np.array([0.9, -0.3, 0.4, -2.2, 0.2, 1.9, 0.6])
    result = planner.solve(start, goal, cloud)
    assert result.success, result.message
    assert result.info["cloud_radius"] == pytest.approx(estimate_radius(cloud))
    assert (
        result.info["cloud_clearance"] >= min(result.info["cloud_radius"], 0.5 * result.info["goal_clearance"]) - 1e-9
    )
    assert planner.PathChecker(robot, scene.obstacles).verify(result.q).ok  # and clear of the true box
    empty = planner.solve(start, goal, np.zeros((0, 3)))
    assert empty.success


def test_cloud_input_errors():
    with pytest.raises(planner.InputError, match="NaN"):
        planner.solve(READY, READY, np.array([[0.0, 0.0, np.nan]]))
    with pytest.raises(planner.InputError, match="shape"):
        planner.solve(READY, READY, np.zeros((4, 2)))
    with pytest.raises(planner.InputError, match=r"CloudSettings\.radius"):
        planner.PlanOptions(cloud=planner.CloudSettings(radius=-1.0))
    for bad in (0, 2.5, True, "10"):
        with pytest.raises(planner.InputError, match=r"CloudSettings\.max_iter"):
            planner.CloudSettings(max_iter=bad)
    for bad in (0.0, -0.05, float("nan")):
        with pytest.raises(planner.InputError, match=r"CloudSettings\.seed_resolution"):
            planner.CloudSettings(seed_resolution=bad)


def test_ipopt_iterations_follow_the_clouds_density():
    """``CloudSettings.max_iter=None``: the optimiser's own iterations (at most 10) and barrier for a dense cloud
    (r <= 5 mm), 20 with the adaptive barrier for a sparse one; a given ``max_iter`` wins."""
    from planner.planning.solver import DENSE_RADIUS, cloud_ipopt

    default = planner.PlanOptions()
    own = {"max_iter": default.trajopt.max_iter, "barrier": default.trajopt.barrier}
    assert own == {"max_iter": 8, "barrier": "monotone"}
    assert cloud_ipopt(default, DENSE_RADIUS) == own and cloud_ipopt(default, 0.002) == own
    assert cloud_ipopt(default, 0.0145) == {"max_iter": 20, "barrier": "adaptive"}
    assert cloud_ipopt(planner.PlanOptions(cloud=planner.CloudSettings(max_iter=7)), 0.0145)["max_iter"] == 7


def test_points_beyond_reach_never_come_near(robot):
    from planner.world.cloud import within_reach

    points = np.random.default_rng(0).uniform(-2.0, 2.0, (20000, 3))
    keep = within_reach(robot, points, 0.05)
    assert 0 < keep.sum() < len(points)
    far = points[~keep]
    for q in robot.random_configurations(30, np.random.default_rng(1)):
        assert robot.exact_distance(q, far).min() > 0.05
