"""Times of ``planner.cloud_from_depth`` on a 640x480 image (float32 m and uint16 mm, 10 % no return) and of
``planner.fuse_clouds`` over 4 such views (with and without 1 cm cells): one thread, median-free mean of repeats.

    OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python docs/depth_timing.py
"""

from __future__ import annotations

import time

import numpy as np

import planner


def mean_ms(fn, repeats: int) -> float:
    fn()  # warm: the camera's rays are cached after the first frame
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats * 1e3


def main() -> None:
    rng = np.random.default_rng(0)
    camera = planner.DepthCamera(position=[0.0, 0.0, 1.0], target=[1.0, 0.0, 0.3], width=640, height=480)
    K, T = camera.intrinsics, camera.pose
    depth = rng.uniform(0.3, 2.5, (480, 640)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = np.nan
    millimetres = np.where(np.isfinite(depth), depth * 1000.0, 0).astype(np.uint16)
    print(f"cloud_from_depth, float32 m:  {mean_ms(lambda: planner.cloud_from_depth(depth, K, T), 50):.2f} ms")
    print(f"cloud_from_depth, uint16 mm:  {mean_ms(lambda: planner.cloud_from_depth(millimetres, K, T), 50):.2f} ms")
    views = [planner.cloud_from_depth(depth, K, T) for _ in range(4)]
    print(f"fuse_clouds, 4 views:         {mean_ms(lambda: planner.fuse_clouds(views), 20):.2f} ms")
    print(f"fuse_clouds, 4 views, 1 cm:   {mean_ms(lambda: planner.fuse_clouds(views, cell=0.01), 5):.2f} ms")


if __name__ == "__main__":
    main()
