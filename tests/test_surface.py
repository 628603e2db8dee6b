"""The surface certificate: triangles over the cloud's samples close the holes between them (``planner.world.surface``),
and a path through a hole that the point certificate passes is failed; a depth camera's ``DepthView`` gives them from
its pixel grid, in ``PathChecker`` and through ``solve`` and ``planner plan --bag --depth-topic``."""

import numpy as np
import pytest

import planner
from planner import InputError
from planner.learned.model import shared_model
from planner.planning.verify import PathChecker
from planner.world.depth import cloud_from_depth
from planner.world.surface import (
    DepthView,
    PixelIndex,
    SurfaceSettings,
    cloud_surface,
    drop_crossing,
    grid_surface,
    split_views,
)

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def _plane(spacing: float, half: float, z: float = 0.0, centre=(0.0, 0.0)) -> np.ndarray:
    xs = np.arange(-half, half + 1e-9, spacing)
    X, Y = np.meshgrid(xs + centre[0], xs + centre[1])
    return np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)


def _covered(surface, p: np.ndarray) -> bool:
    """Whether p lies on one of the surface's triangles (barycentric test, the triangles in the plane z = p_z)."""
    T = surface.triangles()[:, :, :2]
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    v0, v1, v2 = b - a, c - a, p[:2] - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    u = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    v = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    return bool(np.any((u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)))


@pytest.mark.parametrize(("hole", "closed"), [(0.011, True), (0.05, False)])
def test_holes_narrower_than_h_are_closed_wider_ones_not(hole, closed):
    """A 1 cm grid (h = 3 cm, the estimate for its spacing) with a round hole: closed where the rim's samples are
    2-3 cm apart across it (five samples missing), open where they are 10 cm apart."""
    P = _plane(0.01, 0.2)
    P = P[np.linalg.norm(P[:, :2], axis=1) > hole]
    surface = cloud_surface(P, 0.03)
    assert len(surface) > 0 and surface.edge == 0.03
    edges = np.linalg.norm(surface.triangles() - np.roll(surface.triangles(), 1, axis=1), axis=2)
    assert edges.max() <= 0.03 + 1e-12
    assert _covered(surface, np.zeros(3)) is closed


def test_covered_triangles_are_left_to_the_points():
    """With r = 1 cm on a 1 cm grid, every small triangle lies within r of its corners: none is kept."""
    P = _plane(0.01, 0.1)
    assert len(cloud_surface(P, 0.04, radius=0.0)) > 0
    assert len(cloud_surface(P, 0.04, radius=0.01)) == 0


def test_facing_surfaces_are_not_bridged():
    """Two parallel 1 cm grids 3 cm apart, h = 4 cm: no triangle crosses the gap (a bridge would tilt more than
    45 degrees from the samples' normals: only gaps under h / sqrt(2) can be bridged)."""
    P = np.vstack([_plane(0.01, 0.1, 0.0), _plane(0.01, 0.1, 0.03)])
    surface = cloud_surface(P, 0.04)
    z = surface.triangles()[:, :, 2]
    assert len(surface) and np.all(np.ptp(z, axis=1) < 1e-9)


def test_grid_surface_keeps_depth_jumps_open():
    """An organized cloud of two planes at 1 m and 1.3 m depth: triangles within each, none across the step."""
    H, W, f = 40, 60, 300.0
    v, u = np.mgrid[0:H, 0:W]
    z = np.where(u < W // 2, 1.0, 1.3)
    P = np.stack([(u - W / 2) / f * z, (v - H / 2) / f * z, z], axis=2)
    P[5, 7] = np.nan  # no return: no triangle at it
    surface = grid_surface(P, edge=0.05)
    Z = surface.triangles()[:, :, 2]
    assert len(surface) > 2 * (H - 1) * (W - 2) - 20
    assert np.all(np.ptp(Z, axis=1) < 1e-9)
    with pytest.raises(InputError, match="organized"):
        grid_surface(P[0], edge=0.05)


def _hole_scene(robot):
    """A 1 cm grid of points 6 mm above the lowest fingertip at the ready pose, with the points within r + 3 mm of
    the hand's dip removed: the dip passes the point certificate through the holes it made."""
    tool = robot.frame_pose(READY)[:3, 3]
    up = READY.copy()
    up[3] += 0.35
    up[5] -= 0.35
    for z in np.arange(tool[2] - 0.08, tool[2] + 0.06, 0.001):
        if robot.geometry.distance(READY, _plane(0.01, 0.2, z, tool[:2])).min() < 0:
            break
    G = _plane(0.01, 0.2, z + 0.006, tool[:2])
    keep = np.ones(len(G), dtype=bool)
    for t in np.linspace(0.0, 1.0, 60):
        keep &= robot.geometry.distance(up + t * (READY - up), G) > 0.008
    return G[keep], np.array([up, READY, up]), G


def test_surface_certificate_fails_a_path_through_a_hole_the_point_certificate_passes():
    robot = shared_model("panda").robot
    cloud, path, full = _hole_scene(robot)
    assert len(cloud) < len(full)  # the dip made holes
    points = PathChecker(robot, None, cloud, cloud_radius=0.005).verify(path)
    surface = PathChecker(robot, None, cloud, cloud_radius=0.005, surface=SurfaceSettings(edge=0.05)).verify(path)
    assert points.ok
    assert not surface.ok and surface.surface_failure and "sensed surface" in surface.reason
    assert surface.cloud_witnesses  # where it failed, for the repair
    high = [path[0], path[0] + np.array([0, 0, 0, 0.1, 0, -0.1, 0]), path[0]]  # stays above the plane: passes both
    assert PathChecker(robot, None, cloud, cloud_radius=0.005, surface=SurfaceSettings(edge=0.05)).verify(high).ok


def test_triangles_through_the_robot_at_an_endpoint_are_dropped():
    robot = shared_model("panda").robot
    cloud, _path, _ = _hole_scene(robot)
    surface = cloud_surface(cloud, 0.05)
    kept = drop_crossing(surface, robot, [READY])
    assert 0 < len(kept) < len(surface)
    assert len(drop_crossing(kept, robot, [READY])) == len(kept)  # what is left does not meet the robot there


def test_surface_settings_reject_bad_values():
    for bad in ({"edge": -0.01}, {"edge": float("nan")}, {"neighbours": 2}, {"max_tilt": 0.0}, {"neighbours": True}):
        with pytest.raises(InputError):
            SurfaceSettings(**bad)
    with pytest.raises(InputError, match="edge"):
        cloud_surface(_plane(0.01, 0.05), -1.0)


def _plane_view(robot, spacing: float, size: int, height: float = 0.8):
    """A camera ``height`` above the plane 6 mm above the lowest fingertip at the ready pose (``_hole_scene``'s),
    looking straight down, its pixels ``spacing`` apart on the plane, a ``size`` x ``size`` depth image back-projected
    by ``cloud_from_depth``; the grid is placed so that each fingertip (16 x 14 mm where it dips, 94 mm apart) sits
    in the middle of a cell. Returns the organized cloud and the camera centre."""
    tool = robot.frame_pose(READY)[:3, 3]
    for z in np.arange(tool[2] - 0.08, tool[2] + 0.06, 0.001):
        if robot.geometry.distance(READY, _plane(0.01, 0.2, z, tool[:2])).min() < 0:
            break
    f, c = height / spacing, (size - 1) / 2
    K = np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # x right, y down, z forward: looking down
    T[:3, 3] = [tool[0] + spacing / 2, tool[1] + 0.047 + spacing / 2, z + 0.006 + height]
    return cloud_from_depth(np.full((size, size), height, dtype=np.float32), K, T), T[:3, 3]


def _dip():
    up = READY.copy()
    up[3] += 0.35
    up[5] -= 0.35
    return np.array([up, READY, up])


def test_the_pixel_grid_fails_a_dip_between_pixels_the_point_certificate_passes():
    """A camera whose pixels land 31 mm apart on a plane (three cells between the fingertips): the fingertips dip
    6 mm through the plane between four pixels each, keeping 9 mm from every one, so the points (r = 5 mm) pass
    the dip; the view's pixel grid (h = 5 cm spans a cell's 44 mm diagonal) fails it, and says which surface it
    used. The path above the plane passes both."""
    robot = shared_model("panda").robot
    organized, origin = _plane_view(robot, 0.094 / 3, 15)
    view = DepthView(organized, origin)
    cloud, path, settings = view.flat(), _dip(), SurfaceSettings(edge=0.05)
    assert PathChecker(robot, None, cloud, cloud_radius=0.005).verify(path).ok
    grid = PathChecker(robot, None, cloud, cloud_radius=0.005, surface=settings, views=[view]).verify(path)
    assert not grid.ok and grid.surface_failure and grid.cloud_witnesses
    assert grid.reason.startswith("sensed surface (pixel grid, h 50 mm)") and grid.surface_source == "grid"
    assert 0 < grid.surface_faces <= 2 * 14 * 14  # two per 2 x 2 block of pixels, the near ones only
    high = [path[0], path[0] + np.array([0, 0, 0, 0.1, 0, -0.1, 0]), path[0]]
    passed = PathChecker(robot, None, cloud, cloud_radius=0.005, surface=settings, views=[view]).verify(high)
    assert passed.ok and passed.surface_source in ("", "grid")
    estimated = PathChecker(robot, None, cloud, cloud_radius=0.005, surface=settings).verify(path)
    assert not estimated.ok and estimated.surface_source == "estimated"  # fans over a regular grid close it too
    assert estimated.reason.startswith("sensed surface (h 50 mm)")


def test_the_pixel_grid_leaves_no_return_holes_open():
    """What the grid does not close: pixels with no return. A 1 cm pixel grid with the pixels within 8 mm of the
    dip's sweep made NaN: the grid has no triangle across that hole and passes the dip, where the surface
    estimated from the same points (fans across the hole's rim) fails it."""
    robot = shared_model("panda").robot
    organized, origin = _plane_view(robot, 0.01, 41)
    organized = organized.astype(float)
    path, flat = _dip(), organized.reshape(-1, 3)
    near = np.zeros(len(flat), dtype=bool)
    for t in np.linspace(0.0, 1.0, 60):
        near |= robot.geometry.distance(path[0] + t * (READY - path[0]), flat) <= 0.008
    flat[near] = np.nan
    view, settings = DepthView(organized, origin), SurfaceSettings(edge=0.05)
    assert 0 < (~view.valid).sum() < 100
    grid = PathChecker(robot, None, view.flat(), cloud_radius=0.005, surface=settings, views=[view]).verify(path)
    assert grid.ok and grid.surface_source == "grid"
    estimated = PathChecker(robot, None, view.flat(), cloud_radius=0.005, surface=settings).verify(path)
    assert not estimated.ok and estimated.surface_failure


def _bar_view(**camera):
    """An 80 x 60 camera's view of a bar in front of the Panda (``test_cloud``'s solve scene), the bar, the camera."""
    pose = np.eye(4)
    pose[:3, 3] = [0.45, 0.0, 0.45]
    bar = planner.Obstacle("box", (0.1, 0.6, 0.1), pose, "bar")
    cam = planner.DepthCamera(position=[1.3, 0.3, 1.0], target=[0.45, 0.0, 0.45], width=80, height=60, **camera)
    return DepthView(cloud_from_depth(cam.depth_image([bar]), cam.intrinsics, cam.pose), cam.position), bar, cam


GOAL = np.array([0.9, -0.3, 0.4, -2.2, 0.2, 1.9, 0.6])


def test_a_view_plans_as_its_points_and_certifies_against_its_grid():
    """With the surface off, a view plans exactly as its flattened points (the rows, the self filter, r: nothing
    else changed); with it on, the certificate's triangles are the grid's, and the result says so."""
    view, bar, _ = _bar_view(noise=0.0)
    off = planner.PlanOptions(cloud=planner.CloudSettings(surface=None))
    a, b = planner.solve(READY, GOAL, view, options=off), planner.solve(READY, GOAL, view.flat(), options=off)
    assert a.success and b.success and a.message == b.message
    np.testing.assert_array_equal(a.q, b.q)
    drop = ("surface", "surface_edge", "surface_faces")
    assert {k: v for k, v in a.info.items() if k not in drop} == {k: v for k, v in b.info.items() if k not in drop}
    assert a.info["cloud_points"] == int(view.valid.sum()) and "surface" not in a.info
    grid = planner.solve(READY, GOAL, [view])
    assert grid.success and grid.info["surface"] == "grid" and "pixel grid" in grid.message
    assert PathChecker(shared_model("panda").robot, [bar]).verify(grid.q).ok  # and clear of the true bar
    estimated = planner.solve(READY, GOAL, view.flat())
    assert estimated.success and estimated.info["surface"] == "estimated" and "pixel grid" not in estimated.message
    far = np.array([[1.5, 1.5, 0.2], [1.5, 1.6, 0.2]])  # with (N, 3) points: they join the cloud
    mixed = planner.solve(READY, GOAL, [view, far], options=off)
    assert mixed.success and mixed.info["cloud_points"] == int(view.valid.sum()) + 2


def test_pixel_index_finds_the_pixels_of_points():
    """Each point back to its view and pixel, bit for bit: a subset in any order, a point two pixels share (both),
    and points no view holds (none)."""
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(4, 5, 3)), rng.normal(size=(3, 3, 3))
    a[1, 2] = np.nan
    b[2, 2] = a[0, 0]  # one point, two pixels
    index = PixelIndex([DepthView(a, np.zeros(3)), DepthView(b, np.ones(3))])
    query = np.array([b[1, 0], a[3, 4], a[0, 0], a[3, 4] + 1e-12, [9.0, 9.0, 9.0]])
    view, pixel, row = index.lookup(query)
    found = sorted(zip(row.tolist(), view.tolist(), pixel.tolist()))
    assert found == [(0, 1, 3), (1, 0, 19), (2, 0, 0), (2, 1, 8)]
    v, u = np.mgrid[0:40, 0:50]  # a plane 1 m in front of the camera, 1 cm pixels: only the pixels asked for
    plane = DepthView(np.stack([0.01 * u, 0.01 * v, np.ones(u.shape)], axis=2), np.zeros(3))
    block = plane.points[10:13, 20:24].reshape(-1, 3)  # 3 x 4 pixels: 2 x 3 blocks, two triangles each
    surface, rest = PixelIndex([plane]).grid_surface(np.vstack([block, [[5.0, 5.0, 5.0]]]), 0.05)
    assert len(surface) == 12 and rest.tolist() == [False] * 12 + [True]
    assert np.isin(surface.vertices.view("V24"), block.view("V24")).all()  # real points, the asked ones


def test_depth_views_are_checked():
    """Bad views name what was given and what is valid, in ``DepthView`` and where ``solve`` takes them."""
    good = np.zeros((4, 5, 3))
    good[..., 2] = 1.0
    bad = {
        "organized cloud .H, W, 3.": (good[0], np.zeros(3)),
        "shape .1, 5, 3.": (good[:1], np.zeros(3)),
        "origin must be the camera centre": (good, np.zeros(2)),
        "3 finite coordinates": (good, [0.0, np.nan, 0.0]),
        "no valid pixel": (np.full((4, 5, 3), np.nan), np.zeros(3)),
        "farther than": (np.where(np.arange(5)[None, :, None] == 3, 1e9, good), np.zeros(3)),
        "numbers in m": ([["a"]], np.zeros(3)),
    }
    for message, (points, origin) in bad.items():
        with pytest.raises(InputError, match=message):
            DepthView(points, origin)
    view = DepthView(np.where(np.arange(5)[None, :, None] == 1, np.inf, good), np.zeros(3))
    assert view.valid.sum() == 16 and np.isnan(view.points[0, 1]).all()  # inf: no return, as NaN
    with pytest.raises(ValueError):
        view.points[0, 0, 0] = 1.0  # read-only: what a checker triangulated cannot change
    with pytest.raises(InputError, match=r"pointcloud\[1\] is an organized array"):
        split_views([view, good])
    with pytest.raises(InputError, match=r"pointcloud\[1\]"):
        split_views([view, np.zeros((4, 2))])
    assert split_views(good.reshape(-1, 3))[1] == ()  # no view: as it was


def test_plan_from_a_depth_bag_uses_the_view(tmp_path):
    """``read_bag_view``: the bag's organized cloud with the camera centre as its origin; ``planner plan --bag
    --depth-topic --info-topic`` certifies against its pixel grid."""
    import json

    from test_bags import _write_depth_bag

    from planner.tools.cli import main
    from planner.world import bags

    view, bar, cam = _bar_view(noise=0.0)
    _write_depth_bag(tmp_path / "bag", cam.depth_image([bar]), cam, "32FC1")
    read = bags.read_bag_view(tmp_path / "bag", "/depth", "/camera_info", base_frame="world")
    organized = bags.read_bag_depth(tmp_path / "bag", "/depth", "/camera_info", base_frame="world")
    np.testing.assert_allclose(read.origin, cam.position, atol=1e-9)
    np.testing.assert_array_equal(read.points, organized.astype(float))
    np.testing.assert_allclose(read.flat(), view.flat(), atol=1e-6)
    args = ["plan", "--bag", str(tmp_path / "bag"), "--depth-topic", "/depth", "--info-topic", "/camera_info"]
    args += ["--base-frame", "world", "--start", *map(str, READY), "--goal", *map(str, GOAL)]
    assert main([*args, "--out", str(tmp_path / "p.json")]) == 0
    info = json.loads((tmp_path / "p.json").read_text())["info"]
    assert info["surface"] == "grid" and info["cloud_points"] == int(read.valid.sum())


def test_keep_drops_pixels_and_checks_its_mask():
    """``DepthView.keep`` makes the pixels it drops no return, from a mask over the valid pixels or over the image;
    a mask of another shape or type is an ``InputError`` naming both shapes it takes."""
    view, *_ = _bar_view(noise=0.0)
    near = view.flat()[:, 1] > 0.0  # the bar's half on the camera's side of the Panda's x axis
    assert 0 < near.sum() < len(near)
    kept = view.keep(~near)
    np.testing.assert_array_equal(kept.flat(), view.flat()[~near])
    assert kept.valid.sum() == (~near).sum() and np.all(np.isnan(kept.points[~kept.valid]))
    rows = np.flatnonzero(view.valid.any(axis=1))
    top = np.zeros(view.valid.shape, dtype=bool)
    top[: rows[len(rows) // 2]] = True  # the upper half of the rows with a return
    np.testing.assert_array_equal(view.keep(top).valid, view.valid & top)
    with pytest.raises(InputError, match="no valid pixel"):
        view.keep(np.zeros(view.valid.shape, dtype=bool))
    for bad in (near[:-1], near.astype(int), np.ones((3, 3), dtype=bool)):
        with pytest.raises(InputError, match=r"DepthView.keep needs a bool mask of shape \(\d+,\)"):
            view.keep(bad)


def test_straight_moves_certify_against_the_views_grid():
    """``solve_cartesian`` and ``solve(approach=...)`` take views as ``solve`` does: the line's certificate uses the
    pixel grid, and gives the same path as the flattened points with the surface off."""
    view, _, _ = _bar_view(noise=0.0)
    robot = shared_model("panda").robot
    T = robot.frame_pose(READY)
    T[2, 3] += 0.05
    grid = planner.solve_cartesian(READY, [T], [view])
    assert grid.success and grid.info["surface"] == "grid"
    off = planner.PlanOptions(cloud=planner.CloudSettings(surface=None))
    a, b = (
        planner.solve_cartesian(READY, [T], view, options=off),
        planner.solve_cartesian(READY, [T], view.flat(), options=off),
    )
    assert a.success and b.success
    np.testing.assert_array_equal(a.q, b.q)
    lined = planner.solve(READY, GOAL, [view], approach=planner.Approach(0.03))
    assert lined.success and lined.info["surface"] == "grid"
