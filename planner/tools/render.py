"""Offscreen PNG of a robot, its obstacles, a point cloud and a plan (matplotlib Agg): for reports and CI.

No browser, no display and no GPU: the robot is drawn from its collision meshes (light enough for Agg, and
exactly the geometry the planner checks), shaded by a fixed light; matplotlib sorts the triangles by depth.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import matplotlib as mpl
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from .. import validate
from ..errors import InputError
from ..files import save_figure, write_bytes
from ..world.obstacle import Obstacle

if TYPE_CHECKING:
    from ..planning.result import PlanResult
    from ..robot.arm import Robot
    from ..world.scene import Scene

ROBOT_COLOR = (70, 130, 220)  # RGB 0-255, the robot in the browser and in the PNG
OBSTACLE_COLOR = (235, 135, 50)  # RGB 0-255
CLOUD_COLOR = (60, 60, 60)  # RGB 0-255, a cloud without a model
D_LIMITS = (-0.02, 0.30)  # m: D at or below the first is red, at or above the second green
_LIGHT = np.array([0.4, -0.5, 0.8]) / np.linalg.norm([0.4, -0.5, 0.8])


class DistanceModel(Protocol):
    """Anything with the learned distance D, such as ``planner.CollisionModel``."""

    def distance(self, q: np.ndarray, points: np.ndarray) -> np.ndarray: ...


def obstacles_of(scene: Scene | Sequence[Obstacle] | None) -> list[Obstacle]:
    """The obstacles of a ``Scene``, or a list of ``Obstacle`` checked as such."""
    obstacles = [] if scene is None else list(getattr(scene, "obstacles", scene))
    if not all(isinstance(o, Obstacle) for o in obstacles):
        raise InputError(f"scene must be a planner.Scene or a list of planner.Obstacle; got {type(scene).__name__}")
    return obstacles


def cloud_colors(d: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours of distances d (N,) m: red (close or colliding) through yellow to green (far)."""
    x = np.clip((np.asarray(d, dtype=float) - D_LIMITS[0]) / (D_LIMITS[1] - D_LIMITS[0]), 0.0, 1.0)
    return (mpl.colormaps["RdYlGn"](x)[:, :3] * 255).astype(np.uint8)


def _shaded(triangles: np.ndarray, rgb: Sequence[int], alpha: float) -> np.ndarray:
    """(F, 4) RGBA face colours of triangles (F, 3, 3): ambient plus Lambert light, both faces lit."""
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    shade = 0.45 + 0.55 * np.abs(normals @ _LIGHT)
    colors = np.empty((len(triangles), 4))
    colors[:, :3] = np.clip(shade[:, None] * np.asarray(rgb) / 255.0, 0.0, 1.0)
    colors[:, 3] = alpha
    return colors


def _robot_triangles(robot: Robot, q: np.ndarray) -> np.ndarray:
    """(F, 3, 3) world triangles of the robot's collision meshes at q."""
    parts = []
    for body, T in zip(robot.bodies_info, robot.body_poses(q)):
        vertices = body.mesh.vertices @ T[:3, :3].T + T[:3, 3]
        parts.append(vertices[body.mesh.faces])
    return np.concatenate(parts)


def render_png(
    robot: Robot,
    q: np.ndarray,
    scene: Scene | Sequence[Obstacle] | None = None,
    pointcloud: np.ndarray | None = None,
    path: str | Path | None = None,
    *,
    model: DistanceModel | None = None,
    plan: PlanResult | None = None,
    size: tuple[int, int] = (1024, 768),
) -> bytes:
    """PNG bytes (also written to ``path`` if given) of the robot at q (n,) with the scene and cloud (N, 3) m.

    A ``model`` (anything with ``distance(q, points)``) colours the cloud by D at q; a ``plan`` adds the tool's
    path and a faint robot at the plan's last waypoint. ``size``: (width, height) pixels.
    """
    q = robot.check_q(q)
    obstacles = obstacles_of(scene)
    triangles = [_robot_triangles(robot, q)]
    colors = [_shaded(triangles[0], ROBOT_COLOR, 1.0)]
    for obstacle in obstacles:
        mesh = obstacle.mesh()
        triangles.append(mesh.vertices[mesh.faces])
        colors.append(_shaded(triangles[-1], OBSTACLE_COLOR, 1.0))
    if plan is not None and len(plan.q) > 1:
        triangles.append(_robot_triangles(robot, plan.q[-1]))
        colors.append(_shaded(triangles[-1], ROBOT_COLOR, 0.2))
    all_triangles = np.concatenate(triangles)

    fig = Figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d", computed_zorder=False)
    ax.add_collection3d(Poly3DCollection(all_triangles, facecolors=np.concatenate(colors), linewidths=0))
    extent_points = [all_triangles.reshape(-1, 3)]
    if pointcloud is not None:
        points = validate.points(pointcloud, "pointcloud")
        rgb = CLOUD_COLOR if model is None else cloud_colors(model.distance(q, points))
        ax.scatter(*points.T, s=2, c=np.asarray(rgb).reshape(-1, 3) / 255.0, depthshade=False, zorder=2)
        extent_points.append(points)
    if plan is not None:
        tool = np.array([robot.frame_pose(x)[:3, 3] for x in plan.q])
        ax.plot(*tool.T, color="black", linewidth=1.5, zorder=3)
    lo, hi = np.min([p.min(0) for p in extent_points], 0), np.max([p.max(0) for p in extent_points], 0)
    centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) + 0.02
    ax.set(xlim=(centre[0] - half, centre[0] + half), ylim=(centre[1] - half, centre[1] + half))
    ax.set(zlim=(max(lo[2] - 0.02, centre[2] - half), max(lo[2] - 0.02, centre[2] - half) + 2 * half))
    ax.set_box_aspect((1, 1, 1))
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax.view_init(elev=20, azim=-60)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    data = buffer.getvalue()
    if path is not None:
        write_bytes(path, data)
    return data


def plot_trajectory(result: PlanResult, limits, path: str | Path, title: str = "") -> Path:
    """PNG of an executed trajectory: joint positions, velocities and accelerations over time, the velocity
    and acceleration limits dashed (each joint's curve divided by its limit, so one pair of lines serves all)."""
    traj = result.trajectory
    if traj is None:
        raise InputError("the plan has no executed trajectory to plot (a failed plan, or one loaded from a file)")
    fig = Figure(figsize=(8, 7.5), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 1, sharex=True)
    curves = ((traj.q, "position (rad)", None), (traj.qd / limits.velocity, "velocity / limit", 1.0))
    curves += ((traj.qdd / limits.acceleration, "acceleration / limit", 1.0),)
    for ax, (values, label, bound) in zip(axes, curves):
        for j in range(values.shape[1]):
            ax.plot(traj.t, values[:, j], lw=1.2, label=result.joint_names[j])
        if bound is not None:
            for sign in (-1, 1):
                ax.axhline(sign * bound, color="0.3", ls="--", lw=0.8)
        for t in result.t:  # when the trajectory passes each certified waypoint
            ax.axvline(t, color="0.85", lw=0.5, zorder=0)
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7, ncol=4, loc="upper right")
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(title or f"{traj.kind} trajectory, {traj.duration:.2f} s")
    fig.tight_layout()
    return save_figure(fig, path)
