"""``planner plan --bag`` from a fresh process: a ROS 2 bag (MCAP) with one 640x480 16UC1 depth image of MBM box_panda
0002 (the robot at its start in view), its CameraInfo and tf_static; wall time from the command's start to the written
plan (JSON and trajectory bag), each repeat a new process (imports, model load and all). ``--compressed``: the image
as a compressedDepth ``CompressedImage`` (16UC1 PNG, as compressed_depth_image_transport publishes it).

    OMP_NUM_THREADS=1 .venv/bin/python docs/bag_timing.py [repeats] [--compressed]
"""

from __future__ import annotations

import io
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

import planner
from planner.world import bags
from planner.world.scene import load_mbm_family, mbm_root


def _quaternion(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()  # x, y, z, w


def write_depth_bag(path: Path, depth: np.ndarray, camera: planner.DepthCamera, compressed: bool = False) -> None:
    """/depth (16UC1 mm; ``compressed``: a compressedDepth PNG), /camera_info and /tf_static world -> camera_optical."""
    store = bags._typestore()
    T = store.types
    pixels = np.where(np.isfinite(depth), np.round(depth * 1000.0), 0).astype("<u2")
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=2, nanosec=0), frame_id="camera_optical"
    )
    h, w = depth.shape
    image = T["sensor_msgs/msg/Image"](
        header=header,
        height=h,
        width=w,
        encoding="16UC1",
        is_bigendian=0,
        step=w * 2,
        data=pixels.view(np.uint8).ravel(),
    )
    if compressed:
        from PIL import Image

        png = io.BytesIO()
        Image.fromarray(pixels.astype(np.uint16)).save(png, format="PNG")
        image = T["sensor_msgs/msg/CompressedImage"](
            header=header,
            format="16UC1; compressedDepth png",
            data=np.frombuffer(struct.pack("<iff", 0, 0.0, 0.0) + png.getvalue(), dtype=np.uint8),
        )
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    K = camera.intrinsics
    info = T["sensor_msgs/msg/CameraInfo"](
        header=header, height=h, width=w, distortion_model="plumb_bob", d=np.zeros(5), k=K.ravel(), r=np.eye(3).ravel(),
        p=np.c_[K, np.zeros(3)].ravel(), binning_x=0, binning_y=0, roi=roi,
    )  # fmt: skip
    M = camera.pose
    x, y, z, qw = _quaternion(M[:3, :3])
    transform = T["geometry_msgs/msg/Transform"](
        translation=T["geometry_msgs/msg/Vector3"](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
        rotation=T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=qw),
    )
    world = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="world")
    stamped = T["geometry_msgs/msg/TransformStamped"](
        header=world, child_frame_id="camera_optical", transform=transform
    )
    tf = T["tf2_msgs/msg/TFMessage"](transforms=[stamped])
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, msg in (("/tf_static", tf), ("/camera_info", info), ("/depth", image)):
            connection = writer.add_connection(topic, msg.__msgtype__, typestore=store)
            writer.write(connection, 2_000_000_000, store.serialize_cdr(msg, msg.__msgtype__))


def main(repeats: int = 3, compressed: bool = False) -> None:
    problem = load_mbm_family("box_panda")[1]
    camera = planner.DepthCamera(position=[-0.5, 0.6, 1.3], target=[0.6, 0.0, 0.3], width=640, height=480)
    depth = camera.depth_image(problem.scene.obstacles, planner.Robot.load("panda"), problem.start)
    request = mbm_root() / "box_panda" / "request0002.yaml"
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "scan"
        write_depth_bag(bag, depth, camera, compressed)
        for i in range(repeats):
            out, plan = Path(tmp) / f"plan{i}.json", Path(tmp) / f"plan{i}"
            args = ["plan", "--bag", str(bag), "--depth-topic", "/depth", "--info-topic", "/camera_info"]
            args += ["--base-frame", "world", "--request", str(request), "--out", str(out), "--bag-out", str(plan)]
            t0 = time.perf_counter()
            run = subprocess.run([sys.executable, "-m", "planner.tools.cli", *args], capture_output=True, text=True)
            wall = time.perf_counter() - t0
            ok = run.returncode == 0 and out.exists() and plan.exists()
            last = (run.stdout.strip().splitlines() or [""])[0]
            print(f"run {i}: {wall:.2f} s wall, plan written: {ok}; {last[:150]}")
            if not ok:
                print(run.stderr[-2000:])


if __name__ == "__main__":
    numbers = [a for a in sys.argv[1:] if a.isdigit()]
    main(int(numbers[0]) if numbers else 3, "--compressed" in sys.argv[1:])
