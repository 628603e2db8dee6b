"""Isosurfaces of the learned robot SDF at one configuration (the paper's Fig. 4): mesh files and a PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh
from skimage.measure import marching_cubes

from ...files import save_figure, write_bytes

COLOURS = np.array(
    [
        [0.55, 0.55, 0.6],
        [0.89, 0.1, 0.11],
        [0.22, 0.49, 0.72],
        [0.3, 0.69, 0.29],
        [0.6, 0.31, 0.64],
        [1.0, 0.5, 0.0],
        [0.65, 0.34, 0.16],
        [0.97, 0.51, 0.75],
        [0.2, 0.7, 0.7],
        [0.9, 0.8, 0.2],
        [0.4, 0.4, 0.9],
        [0.1, 0.1, 0.1],
    ]
)


@torch.no_grad()
def sdf_grid(model, q: np.ndarray, resolution: float = 0.01, pad: float = 0.1):
    """Gamma and the nearest body on a regular grid around the posed robot: (values, bodies, origin)."""
    robot = model.robot
    poses = robot.body_poses(q)
    corners = [
        trimesh.transform_points(
            b.mesh.bounds_corners if hasattr(b.mesh, "bounds_corners") else trimesh.bounds.corners(b.mesh.bounds), T
        )
        for b, T in zip(robot.bodies_info, poses)
    ]
    lo = np.min([c.min(0) for c in corners], axis=0) - pad
    hi = np.max([c.max(0) for c in corners], axis=0) + pad
    axes = [np.arange(lo[i], hi[i] + resolution, resolution) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    T, _, _ = model.body_frames_tensor(q)
    values, bodies = [], []
    for i in range(0, len(grid), 50_000):
        P = torch.as_tensor(grid[i : i + 50_000], dtype=model.dtype, device=model.device)
        d = model.body_frame_distances(model.points_in_body_frames(T, P))
        v, k = d.min(0)
        values.append(v.cpu().numpy())
        bodies.append(k.cpu().numpy())
    shape = tuple(len(a) for a in axes)
    return np.concatenate(values).reshape(shape), np.concatenate(bodies).reshape(shape), lo


def reconstruct(
    model, q: np.ndarray, out: Path, levels: tuple[float, ...] = (0.0, 0.05), resolution: float = 0.01
) -> list[Path]:
    """Write ``<out>_<level>.ply`` per level (vertices coloured by nearest body) and ``<out>.png``."""
    from matplotlib.figure import Figure  # no pyplot: a caller's backend (a notebook's) is left alone
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    q = model.robot.check_q(q, limits=True)
    values, bodies, origin = sdf_grid(model, q, resolution)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    written, meshes = [], []
    for level in levels:
        verts, faces, _, _ = marching_cubes(values, level=level, spacing=(resolution,) * 3)
        idx = np.clip(np.round(verts / resolution).astype(int), 0, np.array(values.shape) - 1)
        colour = COLOURS[bodies[idx[:, 0], idx[:, 1], idx[:, 2]] % len(COLOURS)]
        mesh = trimesh.Trimesh(verts + origin, faces, vertex_colors=(255 * colour).astype(np.uint8), process=False)
        path = out.with_name(f"{out.name}_{int(round(level * 1000))}mm.ply")
        write_bytes(path, mesh.export(file_type="ply"))
        written.append(path)
        meshes.append((level, mesh, colour))
    fig = Figure(figsize=(5 * len(meshes), 5))
    for i, (level, mesh, colour) in enumerate(meshes):
        ax = fig.add_subplot(1, len(meshes), i + 1, projection="3d")
        tri = mesh.vertices[mesh.faces]
        face_colour = colour[mesh.faces].mean(1)
        ax.add_collection3d(
            Poly3DCollection(tri, facecolors=face_colour, edgecolor="none", alpha=1.0 if level == 0 else 0.35)
        )
        lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
        centre, half = (lo + hi) / 2, (hi - lo).max() / 2
        ax.set(
            xlim=(centre[0] - half, centre[0] + half),
            ylim=(centre[1] - half, centre[1] + half),
            zlim=(centre[2] - half, centre[2] + half),
            title=f"learned SDF = {level * 100:.0f} cm",
        )
        ax.view_init(elev=20, azim=-60)
    fig.tight_layout()
    png = out.with_suffix(".png")
    save_figure(fig, png, dpi=110)
    return [*written, png]
