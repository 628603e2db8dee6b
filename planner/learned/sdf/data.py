"""Training points per body, in the body's own frame, labelled with the exact signed distance.

Near the surface: surface samples displaced by Gaussian noise at several scales (mm to cm).
Around the body: uniform samples in a 0.4 m box and in a box reaching past 1.2 m. Work is split
into (body, chunk) tasks, each seeded by (seed, body, chunk): in-process they run on local cores with joblib, inside
``planner.parallel.where(...)`` on a Dask cluster, with the same arrays either way.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

import igl
import numpy as np
import trimesh

from ... import parallel
from ...files import save_npz
from ...resources import cache_dir
from ...robot.arm import Robot

_PSEUDONORMAL = igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL


@dataclass(frozen=True)
class SdfDataSettings:
    points_per_body: int = 2_000_000
    near_fraction: float = 0.5  # share of surface + noise samples
    mid_fraction: float = 0.25  # share uniform in the mid box; the rest is uniform in the far box
    noise_scales: tuple[float, ...] = (0.001, 0.003, 0.01, 0.03, 0.08)  # m, Gaussian sigma
    mid_half_extent: float = 0.4  # m, around the body's bounding-box centre
    far_half_extent: float = 1.3  # m
    chunk: int = 100_000
    seed: int = 0

    def key(self, robot: Robot) -> str:
        text = json.dumps(asdict(self), sort_keys=True) + robot.fingerprint
        return hashlib.sha256(text.encode()).hexdigest()[:12]


def _chunk_task(components, surface, centre, settings: SdfDataSettings, k: int, c: int, count: int):
    """Sample and label ``count`` points for body k, chunk c (deterministic in (seed, k, c))."""
    rng = np.random.default_rng([settings.seed, k, c])
    n_near = int(round(count * settings.near_fraction))
    n_mid = int(round(count * settings.mid_fraction))
    n_far = count - n_near - n_mid
    mesh = trimesh.Trimesh(*surface, process=False)
    base, _ = trimesh.sample.sample_surface(mesh, n_near, seed=int(rng.integers(2**31)))
    sigma = rng.choice(np.asarray(settings.noise_scales), size=(n_near, 1))
    near = base + rng.normal(size=(n_near, 3)) * sigma
    mid = centre + rng.uniform(-settings.mid_half_extent, settings.mid_half_extent, size=(n_mid, 3))
    far = centre + rng.uniform(-settings.far_half_extent, settings.far_half_extent, size=(n_far, 3))
    points = np.vstack([near, mid, far])
    d = np.full(count, np.inf)
    for V, F in components:
        d = np.minimum(d, igl.signed_distance(points, V, F, sign_type=_PSEUDONORMAL)[0])
    return k, c, points.astype(np.float32), d.astype(np.float32)


def generate(
    robot: Robot, settings: SdfDataSettings, n_jobs: int = 2, backend: str = "loky", progress: bool = True
) -> dict[str, np.ndarray]:
    """``{"points": (K, N, 3), "distance": (K, N)}`` in body frames (m), float32. Runs on ``parallel.current()``
    when that is a Dask cluster, else in this process on ``n_jobs`` local cores (joblib ``backend``)."""
    geometry = robot.geometry
    K, N = robot.K, settings.points_per_body
    chunks = [
        (k, c, min(settings.chunk, N - c * settings.chunk))
        for k in range(K)
        for c in range((N + settings.chunk - 1) // settings.chunk)
    ]
    points = np.empty((K, N, 3), np.float32)
    distance = np.empty((K, N), np.float32)
    surfaces = [(b.mesh.vertices, b.mesh.faces) for b in robot.bodies_info]
    centres = [b.bounding_sphere[0] for b in robot.bodies_info]
    tasks = [(geometry.components[k], surfaces[k], centres[k], settings, k, c, n) for k, c, n in chunks]
    runner = parallel.current()
    if not runner.distributed:
        runner = parallel.Runner(n_jobs=n_jobs, backend=backend)
    for _, (k, c, p, d) in runner.imap(_chunk_task, tasks, desc="sdf data", progress=progress):
        s = c * settings.chunk
        points[k, s : s + len(d)], distance[k, s : s + len(d)] = p, d
    return {"points": points, "distance": distance}


def load_or_generate(
    robot: Robot, settings: SdfDataSettings, n_jobs: int = 2, progress: bool = True, use_cache: bool = True
) -> dict[str, np.ndarray]:
    """Cached under ``PLANNER_CACHE/sdf``, keyed by the settings and the robot's fingerprint."""
    path = cache_dir() / "sdf" / f"{robot.name}-{settings.key(robot)}.npz"
    if use_cache and path.exists():
        with np.load(path, allow_pickle=False) as f:
            return {"points": f["points"], "distance": f["distance"]}
    data = generate(robot, settings, n_jobs=n_jobs, progress=progress)
    if use_cache:
        save_npz(path, **data, settings=np.array(json.dumps(asdict(settings))))
    return data
