"""A 3D viewer in the browser (viser) for a robot, its obstacles, a point cloud and a plan.

``show(robot, q, scene=..., pointcloud=..., plan=..., model=...)`` serves the scene on loopback and returns a
``Viewer``; ``view_cli`` is what ``planner view`` runs. The scene tree names every node after what it draws:
``/robot/<body>`` for each of ``robot.bodies`` (its visual meshes are children), ``/obstacles/<name>``,
``/pointcloud``, ``/plan/tool_path``. With a learned model the cloud is coloured by D at the configuration shown.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
import trimesh
import viser
import viser.transforms as vtf

from .. import validate
from ..cache import Cache
from ..errors import InputError, ModelError, RobotError
from ..planning.result import PlanResult
from ..resources import example_robot_data_share
from ..robot.arm import ROBOTS, Robot, object_mesh, shared_robot
from ..world.obstacle import Obstacle
from .render import (
    CLOUD_COLOR,
    D_LIMITS,
    OBSTACLE_COLOR,
    ROBOT_COLOR,
    DistanceModel,
    cloud_colors,
    obstacles_of,
    render_png,
)

if TYPE_CHECKING:
    from IPython.display import Image

    from ..world.scene import Scene

DEFAULT_PORT = 8080  # viser's default; the next free port is taken when it is busy
POINT_SIZE = 0.008  # m, side of a drawn cloud point
PLAY_FPS = 20.0  # frames per second while a plan plays

_servers: dict[tuple[str, int], viser.ViserServer] = {}  # (host, port) -> a server this process started
_viewers: dict[int, Viewer] = {}  # id(server) -> the viewer drawing on it now


@dataclass(frozen=True)
class VisualPart:
    """One visual mesh and the robot body it moves with (None: fixed to the world)."""

    body: str | None
    mesh: trimesh.Trimesh  # in the body frame (m)


def visual_parts(robot: Robot) -> tuple[VisualPart, ...]:
    """The robot's visual meshes grouped by collision body; the collision meshes if the visuals cannot be loaded."""
    try:
        return _visual_parts((str(robot.urdf_path), tuple(sorted(robot.locked.items())), tuple(robot.bodies)))
    except (RuntimeError, ValueError, ImportError, RobotError):
        return tuple(VisualPart(b.name, b.mesh) for b in robot.bodies_info)


def _load_visual_parts(
    urdf: str, locked: tuple[tuple[str, float], ...], bodies: tuple[str, ...]
) -> tuple[VisualPart, ...]:
    """Pinocchio's VISUAL geometry on the model reduced exactly as ``Robot`` reduces it (locked joints fixed)."""
    package_dirs = [str(example_robot_data_share()), str(Path(urdf).parent)]
    full = pin.buildModelFromUrdf(urdf)
    visual = pin.buildGeomFromUrdf(full, urdf, pin.GeometryType.VISUAL, package_dirs=package_dirs)
    q_lock = pin.neutral(full)
    for joint, value in locked:
        q_lock[full.joints[full.getJointId(joint)].idx_q] = value
    model, visual = pin.buildReducedModel(full, visual, [full.getJointId(j) for j, _ in locked], q_lock)
    data, geom_data = model.createData(), pin.GeometryData(visual)
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    pin.updateGeometryPlacements(model, data, visual, geom_data)
    parts = []
    for geom, oMg in zip(visual.geometryObjects, geom_data.oMg):
        # links behind a locked joint belong to a body up the tree; walk the full model, whose frame tree is intact
        fid = full.getFrameId(model.frames[geom.parentFrame].name)
        while fid != 0 and full.frames[fid].name not in bodies:
            fid = full.frames[fid].parentFrame
        body = full.frames[fid].name if fid != 0 else None
        T_world_body = data.oMf[model.getFrameId(body)] if body is not None else pin.SE3.Identity()
        T_body_geom = (T_world_body.inverse() * oMg).homogeneous
        parts.append(VisualPart(body, _geometry_mesh(geom).apply_transform(T_body_geom)))
    return tuple(parts)


_visual_parts: Cache[tuple, tuple[VisualPart, ...]] = Cache(lambda key: _load_visual_parts(*key), "visual meshes")


def _geometry_mesh(geom: pin.GeometryObject) -> trimesh.Trimesh:
    """A visual object's triangles, in its own frame."""
    shape = geom.geometry
    if hasattr(shape, "tri_indices"):  # a mesh Pinocchio itself read (assimp, scale applied): no .dae reader needed
        tris = [shape.tri_indices(i) for i in range(shape.num_tris)]
        faces = np.array([[t[0], t[1], t[2]] for t in tris], dtype=np.int64)
        return trimesh.Trimesh(np.array(shape.vertices()), faces, process=False)
    return object_mesh(geom)


def _wxyz_position(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """viser's (wxyz quaternion, position) of a 4x4 transform."""
    return vtf.SO3.from_matrix(T[:3, :3]).wxyz, T[:3, 3]


def _read_plan(path: str | Path) -> PlanResult:
    """A plan saved as JSON by ``PlanResult.save``."""
    try:
        return PlanResult.load(path)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"could not read plan '{path}' (a .json written by PlanResult.save): {exc}") from exc


def _plan(plan: PlanResult | str | Path | None, robot: Robot) -> PlanResult | None:
    """A plan (or its saved JSON) checked against the robot: the same joints, at least one waypoint."""
    if plan is None:
        return None
    if not isinstance(plan, PlanResult):
        plan = _read_plan(plan)
    if list(plan.joint_names) != robot.joint_names:
        raise InputError(f"plan joints {list(plan.joint_names)} are not {robot.name}'s joints {robot.joint_names}")
    if len(plan.q) == 0:
        raise InputError(f"plan has no waypoints (status '{plan.status}'): nothing to show")
    return plan


class Viewer:
    """A robot, its scene and a cloud drawn on a viser server; moves the robot along a plan (slider, play)."""

    def __init__(
        self,
        server: viser.ViserServer,
        robot: Robot,
        q: np.ndarray,
        obstacles: list[Obstacle],
        plan: PlanResult | None,
        model: DistanceModel | None,
    ):
        self.server, self.robot, self.q, self.obstacles = server, robot, q, obstacles
        self.plan, self.model = plan, model
        self.points = np.zeros((0, 3))
        self.nodes: dict[str, viser.SceneNodeHandle] = {}  # scene tree name -> handle, for what this viewer drew
        self._cloud: viser.PointCloudHandle | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()  # the play thread and GUI callbacks both move the robot
        server.scene.set_up_direction("+z")
        server.gui.configure_theme(show_share_button=False)
        # no HDR environment map: decoding it keeps the canvas nearly transparent for seconds (~15 s in software GL);
        # a hemisphere light stands in for its soft fill
        server.scene.configure_environment_map(None)
        server.initial_camera.position = (1.1, -0.9, 0.8)
        server.initial_camera.look_at = (0.3, 0.0, 0.35)
        self._add("/light", server.scene.add_light_hemisphere, ground_color=(120, 120, 120), intensity=1.2)
        self._add("/grid", server.scene.add_grid, width=2.0, height=2.0, cell_size=0.1, section_size=0.5)
        self._frames = {b: self._add(f"/robot/{b}", server.scene.add_frame, show_axes=False) for b in robot.bodies}
        for i, part in enumerate(visual_parts(robot)):
            parent = f"/robot/{part.body}" if part.body is not None else "/robot"
            self._add(
                f"{parent}/visual_{i}",
                server.scene.add_mesh_simple,
                part.mesh.vertices,
                part.mesh.faces,
                color=ROBOT_COLOR,
                cast_shadow=False,
            )
        for i, obstacle in enumerate(obstacles):
            mesh = obstacle.mesh()
            self._add(
                f"/obstacles/{obstacle.name or f'obstacle{i}'}",
                server.scene.add_mesh_simple,
                mesh.vertices,
                mesh.faces,
                color=OBSTACLE_COLOR,
                cast_shadow=False,
            )
        self._legend = server.gui.add_markdown("")
        if plan is not None:
            self._add_plan_controls(plan)
        self.set_configuration(q)

    @property
    def url(self) -> str:
        """The address to open in a browser."""
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def _add(self, name: str, add: Callable[..., Any], *args, **kwargs) -> Any:
        """Add a scene node through viser's ``add`` and remember it under its scene tree name."""
        self.nodes[name] = add(name, *args, **kwargs)
        return self.nodes[name]

    def set_configuration(self, q: np.ndarray) -> None:
        """Draw the robot at q (n,) rad; recolour the cloud by D there when a model is given."""
        q = self.robot.check_q(q)
        with self._lock, self.server.atomic():
            self.q = q
            for body, T in zip(self.robot.bodies, self.robot.body_poses(q)):
                self._frames[body].wxyz, self._frames[body].position = _wxyz_position(T)
            if self._cloud is not None and self.model is not None:
                self._cloud.colors = self._colors()

    def set_pointcloud(self, points: np.ndarray) -> None:
        """Draw (or replace) the cloud (N, 3) m, in the robot base frame."""
        points = validate.points(points, "pointcloud")
        with self._lock:
            self.points = points
            colors = self._colors()
            self._cloud = self._add(
                "/pointcloud",
                self.server.scene.add_point_cloud,
                points.astype(np.float32),
                colors,
                point_size=POINT_SIZE,
                point_shape="circle",
            )

    def set_time(self, t: float) -> None:
        """Move the robot to the plan's configuration at time t (s): on its executed trajectory (the samples,
        linearly between them), or linearly between waypoints for a plan without one."""
        if self.plan is None:
            raise InputError("this viewer shows no plan; pass plan= to show()")
        times, Q = _timeline(self.plan)
        q = np.array([np.interp(t, times, Q[:, j]) for j in range(self.robot.n)])
        self.set_configuration(q)

    def notebook_fallback(self) -> Image:
        """A static PNG of what is shown (``IPython.display.Image``): for notebooks run where no browser is."""
        from IPython.display import Image

        pointcloud = self.points if len(self.points) else None
        return Image(data=render_png(self.robot, self.q, self.obstacles, pointcloud, model=self.model, plan=self.plan))

    def close(self) -> None:
        """Stop playback and the server."""
        self._stop.set()
        if _viewers.get(id(self.server)) is self:
            del _viewers[id(self.server)]
            for key, server in list(_servers.items()):
                if server is self.server:
                    del _servers[key]
            self.server.stop()

    def _colors(self) -> np.ndarray | tuple[int, int, int]:
        """Per-point colours from D at the current q, or one grey when there is no model."""
        if self.model is None or len(self.points) == 0:
            return CLOUD_COLOR
        d = np.asarray(self.model.distance(self.q, self.points), dtype=float)
        low, high = D_LIMITS
        self._legend.content = (
            f"**Cloud colour:** learned distance D, red at <= {low:.2f} m to green at >= {high:.2f} m; "
            f"min D here {d.min():.3f} m"
        )
        return cloud_colors(d)

    def _add_plan_controls(self, plan: PlanResult) -> None:
        """Time slider, play/pause and the tool's path; a thread advances the slider while playing."""
        end = float(_timeline(plan)[0][-1])
        tool = np.array([self.robot.frame_pose(q)[:3, 3] for q in _timeline(plan)[1]])
        if len(tool) > 1:
            segments = np.stack([tool[:-1], tool[1:]], axis=1)
            self._add("/plan/tool_path", self.server.scene.add_line_segments, segments, (20, 20, 20), thickness=0.008)
        self.server.gui.add_markdown(
            f"**Plan:** {plan.status}, {len(plan.q)} waypoints, {end:.2f} s, min clearance {plan.min_clearance:.3f} m"
        )
        self.time_slider = slider = self.server.gui.add_slider("time (s)", 0.0, max(end, 1e-3), 0.01, 0.0)
        self.play = playing = self.server.gui.add_checkbox("play", initial_value=False)
        slider.on_update(lambda _: self.set_time(slider.value))

        def play() -> None:
            last = time.perf_counter()
            while not self._stop.wait(1.0 / PLAY_FPS):
                now = time.perf_counter()
                if playing.value:
                    slider.value = (slider.value + now - last) % end if end > 0 else 0.0
                last = now

        threading.Thread(target=play, name="planner-viewer-play", daemon=True).start()


def show(
    robot: Robot,
    q: np.ndarray | None = None,
    scene: Scene | Sequence[Obstacle] | None = None,
    pointcloud: np.ndarray | None = None,
    plan: PlanResult | str | Path | None = None,
    model: DistanceModel | None = None,
    port: int | None = None,
    host: str = "127.0.0.1",
) -> Viewer:
    """Serve the robot at q (default: the plan's start, else mid-limits) with its scene, cloud and plan.

    Reuses a server this process started on ``host`` (and ``port``, if given), clearing what it showed;
    otherwise starts one on ``port`` (None: 8080 or the next free one; 0: any free one). Only ``host``
    listens: loopback unless told otherwise.
    """
    plan = _plan(plan, robot)
    if q is None:
        q = plan.q[0] if plan is not None else 0.5 * (robot.lower + robot.upper)
    q = robot.check_q(q)
    obstacles = obstacles_of(scene)
    server = _server(host, port)
    previous = _viewers.pop(id(server), None)
    if previous is not None:
        previous._stop.set()
        server.scene.reset()
        server.gui.reset()
    viewer = Viewer(server, robot, q, obstacles, plan, model)
    if pointcloud is not None:
        viewer.set_pointcloud(pointcloud)
    _viewers[id(server)] = viewer
    return viewer


def _server(host: str, port: int | None) -> viser.ViserServer:
    """A running server of ours on host (and port), or a new one."""
    for (h, p), server in _servers.items():
        if h == host and (port is None or p == port):
            return server
    server = viser.ViserServer(host=host, port=DEFAULT_PORT if port is None else port, verbose=False)
    # viser's share button asks its server to tunnel the page through a public relay: refuse, stay on `host`
    server._websock_server.unregister_handler(viser._messages.ShareUrlRequest)
    _servers[(host, server.get_port())] = server
    return server


def robot_for_joints(joint_names: Sequence[str]) -> Robot:
    """The named robot whose joints are ``joint_names`` (a plan file names its joints, not its robot)."""
    for name in ROBOTS:
        robot = shared_robot(name)
        if robot.joint_names == list(joint_names):
            return robot
    raise InputError(f"no known robot has joints {list(joint_names)}; known robots: {sorted(ROBOTS)}")


def holding_robot(robot: Robot, attached: Sequence[dict] | None) -> Robot:
    """``robot`` holding the objects a plan describes (``info["attached"]``); ``robot`` itself when there are none."""
    if not attached:
        return robot
    from ..planning.solver import holding
    from ..world.attached import Attached

    return holding(robot, tuple(Attached.from_description(d) for d in attached))


def view_cli(
    plan_path: str | Path,
    scene_path: str | Path | None = None,
    port: int | None = None,
    host: str = "127.0.0.1",
    png: str | Path | None = None,
    cloud_path: str | Path | None = None,
) -> int:
    """``planner view``: serve a saved plan (and its scene or cloud) until Ctrl-C, or with ``png`` render it
    offscreen."""
    from ..learned.model import load_model
    from ..world.scene import load_scene

    plan = _read_plan(plan_path)
    arm = robot_for_joints(plan.joint_names)
    plan = _plan(plan, arm)
    robot = holding_robot(arm, plan.info.get("attached"))  # the plan's held objects drawn on their links
    scene = load_scene(scene_path) if scene_path is not None else None
    pointcloud = scene.pointcloud() if scene is not None and scene.obstacles else None
    if cloud_path is not None:
        from ..world.cloudio import load_cloud

        pointcloud = load_cloud(cloud_path)
    model = None
    if pointcloud is not None:
        try:
            model = load_model(arm)
        except ModelError as exc:
            print(f"no learned model, the cloud is drawn uncoloured: {exc}")
    if png is not None:
        render_png(robot, plan.q[0], scene, pointcloud, path=png, model=model, plan=plan)
        print(f"wrote {png}")
        return 0
    viewer = show(robot, scene=scene, pointcloud=pointcloud, plan=plan, model=model, port=port, host=host)
    print(f"planner viewer: open {viewer.url} (Ctrl-C to stop)")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
    return 0


def _timeline(plan: PlanResult) -> tuple[np.ndarray, np.ndarray]:
    """(times (S,), configurations (S, n)) the viewer plays in real time: the executed samples if any."""
    if plan.trajectory is not None and len(plan.trajectory.t):
        return plan.trajectory.t, plan.trajectory.q
    return plan.t, plan.q
