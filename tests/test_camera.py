"""Simulated depth camera: hits lie on the analytic surfaces, depth is optical-axis z, noise grows as z**2, the robot
occludes what is behind it, and bad cameras are refused."""

import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planner.errors import InputError
from planner.world.camera import DepthCamera, camera_rig, capture_cloud, ray_primitive, ray_triangles
from planner.world.obstacle import Obstacle

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def pose(xyz, rotvec=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 world-from-shape: rotation vector (rad) then translation (m)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = xyz
    return T


def test_box_face_points_lie_on_the_face_and_depth_is_axis_distance():
    box = Obstacle("box", (0.4, 0.6, 0.8), pose((0.0, 0.0, 0.5)))
    camera = DepthCamera((2.0, 0.0, 0.5), (0.0, 0.0, 0.5), width=161, height=121, noise=0.0)
    depth = camera.depth_image([box])
    assert depth[60, 80] == pytest.approx(1.8, abs=1e-12)  # the centre pixel's ray is the optical axis
    finite = np.isfinite(depth)
    assert 500 < finite.sum() < depth.size
    assert np.allclose(depth[finite], 1.8, atol=1e-12)  # a face square to the axis has constant z-depth
    points = camera.capture([box])
    assert len(points) == finite.sum()
    assert np.abs(box.signed_distance(points)).max() < 1e-9
    assert np.allclose(points[:, 0], 0.2, atol=1e-12)


def test_rotated_box_hits_lie_on_its_surface():
    box = Obstacle("box", (0.3, 0.5, 0.2), pose((0.1, -0.2, 0.3), (0.3, -0.5, 0.8)))
    camera = DepthCamera((1.2, 0.6, 1.1), (0.1, -0.2, 0.3), noise=0.0)
    points = camera.capture([box])
    assert len(points) > 500
    assert np.abs(box.signed_distance(points)).max() < 1e-9


def test_sphere_and_cylinder_hits_lie_on_their_surfaces():
    sphere = Obstacle("sphere", (0.15,), pose((0.3, 0.3, 0.4)))
    cylinder = Obstacle("cylinder", (0.5, 0.1), pose((0.0, -0.2, 0.4), (0.5, 0.2, 0.0)))
    camera = DepthCamera((1.5, 0.4, 1.4), (0.1, 0.0, 0.4), noise=0.0)
    points = camera.capture([sphere, cylinder])
    d_sphere, d_cylinder = sphere.signed_distance(points), cylinder.signed_distance(points)
    assert np.abs(np.minimum(d_sphere, d_cylinder)).max() < 1e-9
    assert (np.abs(d_sphere) < 1e-9).sum() > 200
    on_cylinder = points[np.abs(d_cylinder) < 1e-9]
    local = (on_cylinder - cylinder.pose[:3, 3]) @ cylinder.pose[:3, :3]
    on_cap = np.isclose(np.abs(local[:, 2]), 0.25, atol=1e-9)
    on_side = np.isclose(np.linalg.norm(local[:, :2], axis=1), 0.1, atol=1e-9)
    assert on_cap.sum() > 50 and on_side.sum() > 50  # this camera sees the top cap and the side
    assert np.all(on_cap | on_side)


def test_nearest_obstacle_wins():
    near = Obstacle("sphere", (0.1,), pose((1.0, 0.0, 0.0)))
    far = Obstacle("box", (0.1, 2.0, 2.0), pose((0.0, 0.0, 0.0)))
    camera = DepthCamera((2.0, 0.0, 0.0), (0.0, 0.0, 0.0), width=41, height=31, noise=0.0)
    for order in ([near, far], [far, near]):
        assert camera.depth_image(order)[15, 20] == pytest.approx(0.9, abs=1e-12)


def test_pixels_that_see_nothing_are_nan_and_not_captured():
    sphere = Obstacle("sphere", (0.1,), pose((0.0, 0.0, 0.0)))
    camera = DepthCamera((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), noise=0.001)
    depth = camera.depth_image([sphere])
    missed = np.isnan(depth)
    assert 0 < (~missed).sum() < 0.2 * depth.size
    assert len(camera.capture([sphere])) == (~missed).sum()
    assert np.isnan(camera.depth_image([])).all()
    assert camera.capture([]).shape == (0, 3)


def test_range_limits_give_no_return_and_a_too_near_object_still_blocks():
    wall = Obstacle("box", (0.02, 5.0, 5.0), pose((0.0, 0.0, 0.0)))
    blocker = Obstacle("sphere", (0.01,), pose((0.95, 0.0, 0.0)))
    camera = DepthCamera((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), width=41, height=31, noise=0.0, max_range=0.5)
    assert np.isnan(camera.depth_image([wall])).all()  # the wall at 0.99 m is beyond max_range
    camera = DepthCamera((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), width=41, height=31, noise=0.0, min_range=0.1)
    depth = camera.depth_image([wall, blocker])
    assert np.isnan(depth[15, 20]) and np.isfinite(depth).sum() > 1000  # the blocker is 0.04 m away


def test_camera_inside_a_sphere_sees_its_inner_surface():
    sphere = Obstacle("sphere", (0.5,), pose((0.0, 0.0, 0.0)))
    camera = DepthCamera((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), width=20, height=10, noise=0.0)
    assert np.allclose(np.linalg.norm(camera.capture([sphere]), axis=1), 0.5, atol=1e-12)


def _depth_noise(distance: float, noise: float) -> float:
    """Std (m) of the depth error of a camera square to a wall ``distance`` m away."""
    wall = Obstacle("box", (0.02, 10.0, 10.0), pose((-0.01, 0.0, 0.0)))
    camera = DepthCamera((distance, 0.0, 0.0), (0.0, 0.0, 0.0), noise=noise)
    noisy = camera.depth_image([wall], rng=np.random.default_rng(7))
    assert np.isfinite(noisy).all()
    return float(np.std(noisy - distance))


def test_noise_grows_with_depth_squared():
    std1, std2 = _depth_noise(1.0, 0.002), _depth_noise(2.0, 0.002)
    assert std1 == pytest.approx(0.002, rel=0.15)  # along-ray noise projected on the axis (cos >= 0.84)
    assert std2 / std1 == pytest.approx(4.0, rel=0.1)


def test_noise_is_reproducible_from_the_generator():
    box = Obstacle("box", (0.5, 0.5, 0.5), pose((0.0, 0.0, 0.0)))
    camera = DepthCamera((1.5, 0.3, 0.4), (0.0, 0.0, 0.0), noise=0.005)
    a = camera.capture([box], rng=np.random.default_rng(3))
    b = camera.capture([box], rng=np.random.default_rng(3))
    c = camera.capture([box], rng=np.random.default_rng(4))
    assert np.array_equal(a, b) and not np.allclose(a, c)
    assert np.array_equal(camera.capture([box]), camera.capture([box]))  # rng=None is seeded too


def test_robot_surface_is_seen_and_occludes_the_wall_behind(panda):
    wall = Obstacle("box", (0.02, 4.0, 4.0), pose((-0.6, 0.0, 0.5)))
    camera = DepthCamera((1.6, 0.3, 0.6), (0.1, 0.0, 0.45), noise=0.0)
    without = camera.depth_image([wall])
    with_robot = camera.depth_image([wall], panda, READY)
    assert np.isfinite(without).all() and np.isfinite(with_robot).all()
    occluded = with_robot < without - 1e-9
    assert occluded.sum() > 500
    assert not np.any(with_robot > without + 1e-9)
    points = camera.capture([wall], panda, READY)
    on_robot = np.abs(panda.exact_distance(READY, points)) < 1e-6
    on_wall = np.abs(wall.signed_distance(points)) < 1e-9
    assert np.all(on_robot ^ on_wall)
    assert on_robot.sum() == occluded.sum()


def test_robot_needs_both_robot_and_a_valid_q(panda):
    camera = DepthCamera((1.6, 0.3, 0.6), (0.1, 0.0, 0.45), width=8, height=6)
    with pytest.raises(InputError, match="robot and q"):
        camera.depth_image([], robot=panda)
    with pytest.raises(InputError):
        camera.depth_image([], robot=panda, q=READY[:6])
    with pytest.raises(InputError, match="Obstacle"):
        camera.depth_image(["box"])


def test_rig_capture_with_the_robot_is_fast(panda):
    floor = Obstacle("box", (2.0, 2.0, 0.02), pose((0.0, 0.0, -0.011)))
    rig = camera_rig((0.2, 0.0, 0.4), 1.5, 1.0)
    capture_cloud(rig[:1], [floor], panda, READY)  # warm the cached meshes and bounding spheres
    start = time.perf_counter()
    cloud = capture_cloud(rig, [floor], panda, READY)
    elapsed = time.perf_counter() - start
    assert cloud.shape[1] == 3 and len(cloud) > 10_000
    assert elapsed < 3.0, f"4-camera 160x120 rig capture took {elapsed:.2f} s"  # ~0.15 s measured


def test_mesh_intersection_matches_the_analytic_box(rng):
    box = Obstacle("box", (0.3, 0.4, 0.5), pose((0.2, -0.1, 0.3), (0.4, 0.1, -0.7)))
    origin = np.array([1.0, 0.8, 0.9])
    dirs = box.pose[:3, 3] + rng.uniform(-0.4, 0.4, size=(2000, 3)) - origin
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    mesh = box.mesh()
    analytic = ray_primitive(origin, dirs, box)
    meshed = ray_triangles(origin, dirs, np.asarray(mesh.vertices)[np.asarray(mesh.faces)])
    hit = np.isfinite(analytic)
    assert 200 < hit.sum() < len(dirs)
    assert np.array_equal(hit, np.isfinite(meshed))
    assert np.allclose(analytic[hit], meshed[hit], atol=1e-9)


def test_rig_cameras_sit_on_the_circle_and_look_at_the_centre():
    center = np.array([0.3, -0.2, 0.4])
    rig = camera_rig(center, 1.2, 1.1, count=5, width=33, height=25, fov=50.0)
    assert len(rig) == 5
    for camera in rig:
        assert np.linalg.norm(camera.position[:2] - center[:2]) == pytest.approx(1.2)
        assert camera.position[2] == pytest.approx(1.1)
        axis = (center - camera.position) / np.linalg.norm(center - camera.position)
        assert np.allclose(camera.rotation[:, 2], axis)
        _, dirs = camera.rays()
        assert np.allclose(dirs[12 * 33 + 16], axis)  # the centre pixel looks at the centre
        assert (camera.width, camera.height, camera.fov) == (33, 25, 50.0)
    angles = np.sort(np.arctan2(*(np.array([c.position for c in rig]) - center)[:, [1, 0]].T) % (2 * np.pi))
    assert np.allclose(np.diff(angles), 2 * np.pi / 5)


def test_capture_cloud_stacks_cameras_with_one_seeded_generator():
    box = Obstacle("box", (0.5, 0.5, 0.5), pose((0.0, 0.0, 0.25)))
    rig = camera_rig((0.0, 0.0, 0.25), 1.5, 1.0, count=3, width=40, height=30, noise=0.003)
    rng = np.random.default_rng(11)
    expected = np.vstack([camera.capture([box], rng=rng) for camera in rig])
    assert np.array_equal(capture_cloud(rig, [box], seed=11), expected)
    assert capture_cloud([], [box]).shape == (0, 3)


def test_rays_are_unit_and_span_the_field_of_view():
    camera = DepthCamera((0.0, 0.0, 1.0), (1.0, 0.0, 1.0), width=64, height=48, fov=90.0)
    origins, dirs = camera.rays()
    assert origins.shape == dirs.shape == (64 * 48, 3)
    assert np.allclose(origins, camera.position) and np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
    local = dirs @ camera.rotation
    half = np.degrees(np.arctan(np.abs(local[:, 0]) / local[:, 2])).max()
    assert half == pytest.approx(np.degrees(np.arctan((31.5 / 32.0) * np.tan(np.radians(45.0)))))
    assert np.allclose(camera.rotation[:, 1], [0.0, 0.0, -1.0])  # image y points down in the world


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"width": -160}, "width"),
        ({"height": 0}, "height"),
        ({"width": 10.5}, "width"),
        ({"fov": 0.0}, "fov"),
        ({"fov": 180.0}, "fov"),
        ({"fov": -30.0}, "fov"),
        ({"position": (np.nan, 0.0, 1.0)}, "position"),
        ({"target": (1.0, 2.0)}, "target"),
        ({"position": (1.0, 0.0, 0.0), "target": (1.0, 0.0, 0.0)}, "differ"),
        ({"position": (0.0, 0.0, 2.0), "target": (0.0, 0.0, 0.0)}, "parallel"),
        ({"up": (0.0, 0.0, 0.0)}, "up"),
        ({"noise": -0.001}, "noise"),
        ({"min_range": 2.0, "max_range": 1.0}, "min_range"),
        ({"max_range": np.inf}, "max_range"),
    ],
)
def test_bad_camera_raises_input_error(kwargs, match):
    args = {"position": (1.0, 0.0, 1.0), "target": (0.0, 0.0, 0.0), **kwargs}
    with pytest.raises(InputError, match=match):
        DepthCamera(**args)


def test_bad_rig_raises_input_error():
    with pytest.raises(InputError, match="radius"):
        camera_rig((0.0, 0.0, 0.0), -1.0, 1.0)
    with pytest.raises(InputError, match="count"):
        camera_rig((0.0, 0.0, 0.0), 1.0, 1.0, count=0)
    with pytest.raises(InputError, match="position"):
        camera_rig((0.0, 0.0, 0.0), 1.0, 1.0, position=(1.0, 1.0, 1.0))


def test_views_flatten_to_the_captured_cloud():
    """``capture_views`` gives each camera's organized cloud (NaN for no return) whose valid pixels, stacked, are
    ``capture_cloud``'s points for the same seed, bit for bit, with the camera centre as the view's origin."""
    from planner.world.camera import capture_views

    pose = np.eye(4)
    pose[:3, 3] = [0.5, 0.0, 0.3]
    box = Obstacle("box", (0.2, 0.3, 0.2), pose)
    cameras = camera_rig([0.5, 0.0, 0.3], 1.0, 0.8, count=3, width=40, height=30)
    views = capture_views(cameras, [box], seed=4)
    cloud = capture_cloud(cameras, [box], seed=4)
    np.testing.assert_array_equal(np.vstack([v.flat() for v in views]), cloud)
    for view, camera in zip(views, cameras):
        assert view.points.shape == (30, 40, 3) and 0 < view.valid.sum() < 30 * 40
        np.testing.assert_array_equal(view.origin, camera.position)
    away = DepthCamera(position=[2.0, 0.0, 0.3], target=[5.0, 0.0, 0.3], width=8, height=6)  # looks away
    assert len(capture_views([*cameras, away], [box], seed=4)) == 3
    with pytest.raises(InputError, match="no valid pixel"):
        away.capture_view([box])
