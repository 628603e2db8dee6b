"""ROS bags (``planner.world.bags``): a PointCloud2 in a camera frame, written with its tf into a bag by rosbags,
reads back in the base frame as the cloud the simulated camera captured; a plan's JointTrajectory round-trips."""

import re

import numpy as np
import pytest

import planner
from planner.world import bags
from planner.world.obstacle import Obstacle

BOX = Obstacle("box", (0.4, 0.4, 0.4), np.r_[np.c_[np.eye(3), [1.0, 0.1, 0.3]], [[0, 0, 0, 1]]], name="a")


def _quaternion(R):
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()  # x, y, z, w


def _write_cloud_bag(path, points_camera, T_world_camera, storage, dtype="<f4", padding=4):
    """A bag with /points (x y z at offsets 0, 4 + padding, ... of ``dtype``) in frame camera, and /tf_static
    world -> mount -> camera (two links)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = bags._typestore()
    T = store.types
    size = np.dtype(dtype).itemsize
    offsets = [0, size + padding, 2 * (size + padding)]
    step = offsets[2] + size + padding
    raw = np.zeros((len(points_camera), step), np.uint8)
    for k, off in enumerate(offsets):
        raw[:, off : off + size] = points_camera[:, k].astype(dtype).view(np.uint8).reshape(-1, size)
    code = {"<f4": 7, "<f8": 8, ">f4": 7}[dtype]
    fields = [T["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=code, count=1) for n, o in zip("xyz", offsets)]
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=5, nanosec=0), frame_id="camera")
    cloud = T["sensor_msgs/msg/PointCloud2"](
        header=header,
        height=1,
        width=len(points_camera),
        fields=fields,
        is_bigendian=dtype.startswith(">"),
        point_step=step,
        row_step=step * len(points_camera),
        data=raw.ravel(),
        is_dense=True,
    )
    mount = np.eye(4)
    mount[:3, 3] = [0.1, -0.2, 0.05]
    links = [("world", "mount", mount), ("mount", "camera", np.linalg.inv(mount) @ T_world_camera)]
    stamped = []
    for parent, child, M in links:
        q = _quaternion(M[:3, :3])
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        h = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=parent)
        stamped.append(T["geometry_msgs/msg/TransformStamped"](header=h, child_frame_id=child, transform=tr))
    tf = T["tf2_msgs/msg/TFMessage"](transforms=stamped)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        c_tf = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=store)
        c_pc = writer.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=store)
        writer.write(c_tf, 1, store.serialize_cdr(tf, "tf2_msgs/msg/TFMessage"))
        writer.write(c_pc, 5_000_000_000, store.serialize_cdr(cloud, "sensor_msgs/msg/PointCloud2"))


@pytest.mark.parametrize("storage, dtype", [("sqlite3", "<f4"), ("mcap", "<f8"), ("mcap", ">f4")])
def test_cloud_read_back_in_the_base_frame(tmp_path, storage, dtype):
    camera = planner.DepthCamera(position=[0.0, 0.0, 1.0], target=[1.0, 0.0, 0.3], width=32, height=24, noise=0.0)
    world = camera.capture([BOX])
    assert len(world) > 100
    T = camera.pose
    in_camera = (world - T[:3, 3]) @ T[:3, :3]
    _write_cloud_bag(tmp_path / "bag", in_camera, T, storage, dtype)
    back = bags.read_bag_cloud(tmp_path / "bag", "/points", base_frame="world")
    np.testing.assert_allclose(back, world, atol=1e-5 if "4" in dtype else 1e-9)


def test_bad_bags_name_what_is_wrong(tmp_path):
    camera = planner.DepthCamera(position=[0.0, 0.0, 1.0], target=[1.0, 0.0, 0.3], width=16, height=12, noise=0.0)
    _write_cloud_bag(tmp_path / "bag", camera.capture([BOX]) - 0.0, camera.pose, "sqlite3")
    with pytest.raises(planner.InputError, match=r"no topic '/depth'; its topics: \['/points', '/tf_static'\]"):
        bags.read_bag_cloud(tmp_path / "bag", "/depth", base_frame="world")
    with pytest.raises(planner.InputError, match="no tf chain from 'panda_link0' to 'camera'"):
        bags.read_bag_cloud(tmp_path / "bag", "/points", base_frame="panda_link0")
    with pytest.raises(planner.InputError, match="bag not found"):
        bags.read_bag_cloud(tmp_path / "missing", "/points", base_frame="world")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_trajectory_round_trip(tmp_path, storage):
    problem = planner.load_problems(planner.resources.problems_dir() / "simple.yaml")[0]
    result = planner.solve(problem.start, problem.goal, scene=problem.scene)
    assert result.success
    out = bags.write_bag_trajectory(tmp_path / "plan", result.trajectory, result.joint_names, storage=storage)
    names, t, q = bags.read_bag_trajectory(out)
    assert names == list(result.joint_names)
    np.testing.assert_allclose(t, result.trajectory.t, atol=1e-9)
    np.testing.assert_allclose(q, result.trajectory.q, atol=1e-12)
    with pytest.raises(planner.InputError, match="never overwritten"):
        bags.write_bag_trajectory(out, result.trajectory, result.joint_names)


def test_plan_from_a_bag_writes_a_trajectory_bag(tmp_path):
    """``planner plan --bag B --cloud-topic /points --base-frame world ... --bag-out DIR``: the rig's cloud of an MBM
    scene, stored in its camera's frame with the tf to the base, is planned around and the plan comes back as a
    JointTrajectory bag equal to the JSON plan; the path is clear of the true primitives."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from planner.world.scene import load_mbm_family, mbm_root

    problem = load_mbm_family("box_panda")[1]
    cloud = planner.capture_cloud(
        planner.camera_rig((0.6, 0.0, 0.3), 1.4, 1.2, count=4, width=120, height=90),
        problem.scene.obstacles,
        planner.Robot.load("panda"),
        problem.start,
    )
    camera = planner.DepthCamera(position=[0.0, 0.0, 1.0], target=[1.0, 0.0, 0.3])  # any frame: the tf holds it
    T = camera.pose
    _write_cloud_bag(tmp_path / "scan", (cloud - T[:3, 3]) @ T[:3, :3], T, "mcap")
    request = mbm_root() / "box_panda" / "request0002.yaml"
    args = ["plan", "--bag", str(tmp_path / "scan"), "--cloud-topic", "/points", "--base-frame", "world"]
    args += ["--request", str(request), "--out", str(tmp_path / "p.json"), "--bag-out", str(tmp_path / "plan")]
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-m", "planner.tools.cli", *args], capture_output=True, text=True, cwd=root)
    assert out.returncode == 0, out.stdout + out.stderr
    plan = json.loads((tmp_path / "p.json").read_text())
    names, t, q = bags.read_bag_trajectory(tmp_path / "plan")
    np.testing.assert_allclose(q, [p["positions"] for p in plan["points"]], atol=1e-9)
    assert names == plan["joint_names"] and len(t) == len(q)
    judge = planner.PathChecker(planner.Robot.load("panda"), problem.scene.obstacles)
    assert judge.verify(q).ok
    again = subprocess.run([sys.executable, "-m", "planner.tools.cli", *args], capture_output=True, text=True, cwd=root)
    assert again.returncode != 0 and "never overwritten" in again.stderr


def _write_depth_bag(path, depth, camera, encoding, compressed=None):
    """A bag with /depth (one Image, or with ``compressed`` = (format, data) one CompressedImage), /camera_info and
    /tf_static world -> camera_optical (the camera's pose)."""
    from rosbags.rosbag2 import Writer

    store = bags._typestore()
    T = store.types
    if encoding == "16UC1":
        pixels = np.where(np.isfinite(depth), np.round(depth * 1000.0), 0).astype("<u2")
    else:
        pixels = depth.astype("<f4")
    stamp = T["builtin_interfaces/msg/Time"](sec=2, nanosec=0)
    header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="camera_optical")
    h, w = depth.shape
    image = T["sensor_msgs/msg/Image"](
        header=header,
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=w * pixels.itemsize,
        data=pixels.view(np.uint8).ravel(),
    )
    if compressed is not None:
        fmt, data = compressed
        image = T["sensor_msgs/msg/CompressedImage"](header=header, format=fmt, data=np.frombuffer(data, np.uint8))
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    info = T["sensor_msgs/msg/CameraInfo"](
        header=header,
        height=h,
        width=w,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=camera.intrinsics.ravel(),
        r=np.eye(3).ravel(),
        p=np.c_[camera.intrinsics, np.zeros(3)].ravel(),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )
    M = camera.pose
    q = _quaternion(M[:3, :3])
    tr = T["geometry_msgs/msg/Transform"](
        translation=T["geometry_msgs/msg/Vector3"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
        rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    th = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="world")
    tf = T["tf2_msgs/msg/TFMessage"](
        transforms=[T["geometry_msgs/msg/TransformStamped"](header=th, child_frame_id="camera_optical", transform=tr)]
    )
    with Writer(path, version=9) as writer:
        for topic, msg in (("/tf_static", tf), ("/camera_info", info), ("/depth", image)):
            conn = writer.add_connection(topic, msg.__msgtype__, typestore=store)
            writer.write(conn, 2_000_000_000, store.serialize_cdr(msg, msg.__msgtype__))


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_depth_image_and_camera_info_from_a_bag(tmp_path, encoding):
    camera = planner.DepthCamera(position=[0.0, 0.0, 1.0], target=[1.0, 0.0, 0.3], width=40, height=30, noise=0.0)
    depth = camera.depth_image([BOX])
    _write_depth_bag(tmp_path / "bag", depth, camera, encoding)
    cloud = bags.read_bag_depth(tmp_path / "bag", "/depth", "/camera_info", base_frame="world")
    stored = np.where(np.isfinite(depth), np.round(depth * 1000.0) / 1000.0, np.nan) if encoding == "16UC1" else depth
    expected = planner.cloud_from_depth(stored.astype(np.float32), camera.intrinsics, camera.pose)
    assert cloud.shape == (30, 40, 3)
    np.testing.assert_array_equal(np.isnan(cloud), np.isnan(expected))
    np.testing.assert_allclose(cloud[np.isfinite(cloud)], expected[np.isfinite(expected)], atol=2e-6)
    hit = np.isfinite(depth)
    np.testing.assert_allclose(cloud[hit], camera.capture([BOX]), atol=2e-3)  # the true hits, within mm rounding
    with pytest.raises(planner.InputError, match="carries sensor_msgs/msg/CameraInfo, not sensor_msgs/msg/Image"):
        bags.read_bag_depth(tmp_path / "bag", "/camera_info", "/camera_info", base_frame="world")


def _png(values, bits=16):
    """A grayscale PNG (8 or 16 bit, filter 0) of ``values`` (H, W), written by hand: independent of Pillow, which
    reads it."""
    import struct
    import zlib

    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    h, w = values.shape
    rows = np.asarray(values, dtype=">u2" if bits == 16 else "u1").view(np.uint8).reshape(h, -1)
    raw = np.c_[np.zeros((h, 1), np.uint8), rows].tobytes()  # each row: filter type 0 (None), then its samples
    ihdr = struct.pack(">IIBBBBB", w, h, bits, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


# compressed_depth_image_transport's defaults: depth_quantization Z0 = 100, depth_max = 10 m give
# depthQuantA = Z0 (Z0 + 1), depthQuantB = 1 - depthQuantA / depth_max
QUANT_A = 100.0 * 101.0
QUANT_B = 1.0 - QUANT_A / 10.0
DEPTH_MAX = 10.0


def _compressed_depth(depth, encoding, *, fmt=None, png=None):
    """(format, data) of a compressedDepth CompressedImage of ``depth`` (m, NaN = no return), as its ROS encoder
    writes it: the 12-byte ConfigHeader, then a 16-bit PNG of mm (16UC1) or of the truncated inverse depth
    v = depthQuantA / depth + depthQuantB (32FC1; 0 for no return and from depth_max on)."""
    import struct

    if encoding == "16UC1":
        values = np.where(np.isfinite(depth), np.round(depth * 1000.0), 0).astype(np.uint16)
    else:
        hit = np.isfinite(depth) & (depth > 0) & (depth < DEPTH_MAX)
        with np.errstate(divide="ignore", invalid="ignore"):
            values = np.where(hit, np.floor(QUANT_A / depth + QUANT_B), 0).astype(np.uint16)
    header = struct.pack("<iff", 0, QUANT_A, QUANT_B)
    return fmt or f"{encoding}; compressedDepth png", header + (_png(values) if png is None else png)


def _camera(width=40, height=30):
    return planner.DepthCamera(position=[0.0, 0.0, 1.0], target=[1.0, 0.0, 0.3], width=width, height=height, noise=0)


@pytest.mark.parametrize("fmt", ["16UC1; compressedDepth png", "16UC1; compressedDepth"])
def test_compressed_depth_16uc1_reads_as_the_raw_image(tmp_path, fmt):
    """A 16UC1 compressedDepth image (ROS 2 format string, or the older one without "png") gives exactly the cloud
    of the same millimetres written as a raw Image."""
    camera = _camera()
    depth = camera.depth_image([BOX])
    depth[3, :5] = 0.0  # no return written as 0 too
    _write_depth_bag(tmp_path / "raw", depth, camera, "16UC1")
    _write_depth_bag(tmp_path / "png", depth, camera, "16UC1", compressed=_compressed_depth(depth, "16UC1", fmt=fmt))
    raw = bags.read_bag_depth(tmp_path / "raw", "/depth", "/camera_info", base_frame="world")
    png = bags.read_bag_depth(tmp_path / "png", "/depth", "/camera_info", base_frame="world")
    assert png.shape == (30, 40, 3) and png.dtype == raw.dtype
    assert np.isfinite(png).all(axis=2).sum() > 100
    np.testing.assert_array_equal(png, raw)  # NaN at the same pixels, every other value bit for bit


def test_compressed_depth_32fc1_within_its_quantization(tmp_path):
    """A 32FC1 compressedDepth image (quantized inverse depth) gives the true depth within the quantization step:
    v = floor(A / d + B) decodes to d' = A / (v - B), so 0 <= d' - d < d'^2 / (A + d'); no return (NaN, 0) is NaN."""
    camera = _camera()
    depth = camera.depth_image([BOX]).astype(np.float32).astype(np.float64)
    depth[3, :5] = 0.0
    hit = np.isfinite(depth) & (depth > 0)
    assert hit.sum() > 100 and (~hit).sum() > 100
    _write_depth_bag(tmp_path / "bag", depth, camera, "32FC1", compressed=_compressed_depth(depth, "32FC1"))
    cloud = bags.read_bag_depth(tmp_path / "bag", "/depth", "/camera_info", base_frame="world")
    assert cloud.shape == (30, 40, 3)
    np.testing.assert_array_equal(np.isfinite(cloud).all(axis=2), hit)
    np.testing.assert_array_equal(np.isnan(cloud).all(axis=2), ~hit)
    R, t = camera.pose[:3, :3], camera.pose[:3, 3]
    z = ((cloud[hit] - t) @ R)[:, 2]  # the depth read back: along the optical axis
    error = z - depth[hit]
    bound = z**2 / (QUANT_A + z)
    assert bound.max() < 2e-4  # ~0.15 mm at 1.26 m: the quantization is fine, and the test can see a wrong decode
    assert np.all(error >= -1e-6) and np.all(error <= bound + 1e-6), (error.min(), (error - bound).max())
    assert error.max() > 1e-5  # the depth did go through the quantization
    # and the points are those of the true depth, moved along their rays by at most that error
    exact = planner.cloud_from_depth(np.where(hit, depth, np.nan).astype(np.float32), camera.intrinsics, camera.pose)
    np.testing.assert_allclose(cloud[hit], exact[hit], atol=2 * bound.max() + 1e-6)


def test_compressed_depth_that_is_not_read_names_why(tmp_path):
    camera = _camera(8, 6)
    depth = camera.depth_image([BOX])
    depth[np.isnan(depth)] = 1.0
    values = np.round(depth * 1000).astype(np.uint16)
    good = _compressed_depth(depth, "16UC1")[1]
    cases = {
        "rvl": (planner.InputError, ("16UC1; compressedDepth rvl", good), r"format '16UC1; compressedDepth rvl'"),
        "plain": (planner.InputError, ("16UC1; png compressed", good), r"format '16UC1; png compressed'"),
        "bare": (planner.InputError, ("png", good), r"format 'png', which is not read; valid: '<encoding>; comp"),
        "8bit": (planner.InputError, ("8UC1; compressedDepth png", good), r"encoding '8UC1' is not read; valid:"),
        "short": (planner.ProblemError, ("16UC1; compressedDepth png", good[:8]), "message of 8 bytes"),
        "cut": (planner.ProblemError, ("16UC1; compressedDepth png", good[: len(good) // 2]), "PNG cannot be decoded"),
        "junk": (
            planner.ProblemError,
            ("16UC1; compressedDepth png", good[:12] + b"\x00" * 64),
            "PNG cannot be decoded: it is no PNG",
        ),
        "L": (
            planner.ProblemError,
            _compressed_depth(depth, "16UC1", png=_png(values % 256, 8)),
            "PNG is mode 'L', not 16-bit",
        ),
        "size": (
            planner.InputError,
            _compressed_depth(depth[:, :7], "16UC1"),
            "CameraInfo is 8x6, the depth image 7x6",
        ),
    }
    for name, (error, compressed, message) in cases.items():
        path = tmp_path / name
        _write_depth_bag(path, depth, camera, "16UC1", compressed=compressed)
        if error is planner.ProblemError:
            message = rf"bag '{re.escape(str(path))}': '/depth' compressedDepth {message}"
        with pytest.raises(error, match=message):
            bags.read_bag_depth(path, "/depth", "/camera_info", base_frame="world")
    with pytest.raises(planner.InputError, match="carries sensor_msgs/msg/CameraInfo, not sensor_msgs/msg/Image or s"):
        bags.read_bag_depth(tmp_path / "rvl", "/camera_info", "/camera_info", base_frame="world")


def test_plan_from_a_bag_needs_its_topics(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    args = ["plan", "--bag", str(tmp_path / "b"), "--depth-topic", "/depth", "--base-frame", "world"]
    args += ["--start", *["0"] * 7, "--goal", *["0.1"] * 7, "--out", str(tmp_path / "p.json")]
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-m", "planner.tools.cli", *args], capture_output=True, text=True, cwd=root)
    assert out.returncode == 2 and "--info-topic" in out.stderr and "Traceback" not in out.stderr
