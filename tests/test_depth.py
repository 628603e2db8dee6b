"""Depth images to clouds (``planner.cloud_from_depth``, ``planner.fuse_clouds``): the simulated camera's depth image,
back-projected with its own K and pose, must give the points its ray casting hit; bad input names what is wrong."""

import numpy as np
import pytest

import planner
from planner.world.obstacle import Obstacle

BOXES = [
    Obstacle("box", (0.4, 0.4, 0.4), np.r_[np.c_[np.eye(3), [1.0, 0.1, 0.3]], [[0, 0, 0, 1]]], name="a"),
    Obstacle("sphere", (0.15,), np.r_[np.c_[np.eye(3), [0.8, -0.4, 0.5]], [[0, 0, 0, 1]]], name="b"),
]


def _camera(**kw):
    return planner.DepthCamera(position=[0.0, 0.0, 1.0], target=[1.0, 0.0, 0.3], width=64, height=48, **kw)


def test_depth_image_back_projects_to_the_captured_points():
    camera = _camera(noise=0.001)
    depth = camera.depth_image(BOXES, rng=np.random.default_rng(3))
    organized = planner.cloud_from_depth(depth, camera.intrinsics, camera.pose)
    assert organized.shape == (48, 64, 3)
    hit = np.isfinite(depth)
    assert 200 < hit.sum() < depth.size  # the scene fills part of the view
    np.testing.assert_array_equal(np.isfinite(organized).all(axis=2), hit)
    captured = camera.capture(BOXES, rng=np.random.default_rng(3))  # the same noise, cast point by point
    np.testing.assert_allclose(organized[hit], captured, atol=1e-5)  # float32 coordinates


def test_uint16_millimetres_and_max_range():
    camera = _camera(noise=0.0)
    depth = camera.depth_image(BOXES)
    mm = np.where(np.isfinite(depth), np.round(depth * 1000.0), 0).astype(np.uint16)
    from_mm = planner.cloud_from_depth(mm, camera.intrinsics, camera.pose)
    from_m = planner.cloud_from_depth(depth.astype(np.float32), camera.intrinsics, camera.pose)
    both = np.isfinite(from_m).all(axis=2)
    np.testing.assert_array_equal(np.isfinite(from_mm).all(axis=2), both)
    assert np.abs(from_mm[both] - from_m[both]).max() < 0.002  # half a millimetre of depth, at up to ~2x range
    near = planner.cloud_from_depth(depth, camera.intrinsics, camera.pose, max_range=1.0)
    kept = np.isfinite(near).all(axis=2)
    assert 0 < kept.sum() < both.sum() and np.all(depth[kept] <= 1.0)


def test_fuse_clouds_keeps_each_points_view():
    cameras = planner.camera_rig([1.0, 0.0, 0.3], 1.2, 1.0, count=3, width=40, height=30, noise=0.0)
    clouds = [planner.cloud_from_depth(c.depth_image(BOXES), c.intrinsics, c.pose) for c in cameras]
    points, view = planner.fuse_clouds(clouds)
    assert len(points) == sum(int(np.isfinite(c).all(axis=2).sum()) for c in clouds)
    for i, c in enumerate(clouds):
        np.testing.assert_array_equal(points[view == i], c[np.isfinite(c).all(axis=2)])
    thin, thin_view = planner.fuse_clouds(clouds, cell=0.05)
    assert 0 < len(thin) < len(points)
    keys = np.floor(thin / 0.05).astype(int)
    assert len(np.unique(keys, axis=0)) == len(thin)  # one point per cell
    for p, v in zip(thin[:50], thin_view[:50]):  # each kept point is one its view saw
        assert np.any(np.all(clouds[v].reshape(-1, 3) == p, axis=1))


def test_bad_input_names_what_is_wrong():
    camera = _camera()
    depth = camera.depth_image(BOXES)
    K, T = camera.intrinsics, camera.pose
    with pytest.raises(planner.InputError, match="outside the 32x24 depth image"):
        planner.cloud_from_depth(depth[:24, :32], K, T)  # K of a 64x48 camera
    with pytest.raises(planner.InputError, match="rigid"):
        planner.cloud_from_depth(depth, K, np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(planner.InputError, match="3x3"):
        planner.cloud_from_depth(depth, K[:2], T)
    with pytest.raises(planner.InputError, match="dtype"):
        planner.cloud_from_depth(depth.astype(bool), K, T)
    with pytest.raises(planner.InputError, match=r"\(H, W\)"):
        planner.cloud_from_depth(depth.ravel(), K, T)
    with pytest.raises(planner.InputError, match="cell"):
        planner.fuse_clouds([np.zeros((3, 3))], cell=-1.0)
    with pytest.raises(planner.InputError, match="cloud 0"):
        planner.fuse_clouds([np.zeros((3, 2))])
