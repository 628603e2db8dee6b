"""The surface certificate: triangles over the cloud's samples close the holes between them (``planner.world.surface``),
and a path through a hole that the point certificate passes is failed."""

import numpy as np
import pytest

from planner import InputError
from planner.learned.model import shared_model
from planner.planning.verify import PathChecker
from planner.world.surface import SurfaceSettings, cloud_surface, drop_crossing, grid_surface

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
