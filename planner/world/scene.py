"""Scenes and problems: primitive obstacles, their point clouds, our YAML format, and the MotionBenchMaker loader.

Our problem file (``problems/*.yaml``) holds one scene and any number of start/goal pairs::

    robot: panda                  # optional, default panda; a name Robot.load knows
    name: simple                  # optional, default the file name without .yaml
    pointcloud: {density: 2000}   # optional: points per m^2 of obstacle surface
    obstacles:                    # poses in the robot base frame; lengths in m
      - {name: box1, type: box, size: [0.2, 0.2, 0.2], position: [0.5, 0.0, 0.3], orientation: [0, 0, 0, 1]}
      - {name: ball, type: sphere, size: [0.1], position: [0.4, 0.3, 0.4]}
      - {name: post, type: cylinder, size: [0.6, 0.03], position: [0.4, -0.3, 0.3], orientation: [0, 0, 0, 1]}
    problems:                     # joint vectors in rad, one value per actuated joint (robot.joint_names order)
      - {name: p00, start: [0, -0.785, 0, -2.356, 0, 1.571, 0.785], goal: [...]}

``size`` follows MoveIt's SolidPrimitive: box [x, y, z] full side lengths, sphere [radius], cylinder
[height, radius] with the axis along local z; every shape is centred on its pose. ``orientation`` is a unit
quaternion [x, y, z, w] (w last), default identity; ``name`` defaults to ``obstacle<i>`` / ``p<ii>``.
Start and goal are checked for length and finiteness, not against the joint limits: the planner reports an
out-of-limit start or goal as ``invalid_start`` / ``invalid_goal``.

MotionBenchMaker (MBM) problems are a moveit_msgs/PlanningScene (``sceneNNNN.yaml``) and a
moveit_msgs/MotionPlanRequest (``requestNNNN.yaml``) in robowflex YAML form; see
``problems/motionbenchmaker/README.md``. Their root is ``$PLANNER_MBM`` or, by default, the project's own
copy ``problems/motionbenchmaker`` (BSD-3, licence files beside it): nothing outside the project is read.

Every problem raised while reading a file is a ``ProblemError`` naming the file, what was given and what is valid.
"""

from __future__ import annotations

import math
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, get_args

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from .. import validate
from ..errors import InputError, PlannerError, ProblemError
from ..files import write_text
from ..resources import problems_dir
from .obstacle import OBSTACLE_KINDS, Obstacle, SurfaceSampling, apportion

if TYPE_CHECKING:
    from ..robot.arm import Robot

DEFAULT_DENSITY = 2000.0  # points per m^2 of obstacle surface
SAMPLES_KEPT = 1  # clouds a Scene keeps: the last one asked for (solve asks for the same one on every call; a
# caller's new seeds replace it, where keeping each grew a long run by 0.5 MB per cloud: docs/soak.md)
SIZE_FIELDS = {
    "box": (3, "[x, y, z] (full side lengths)"),
    "sphere": (1, "[radius]"),
    "cylinder": (2, "[height, radius]"),
}
MOVEIT_TYPES = {1: "box", 2: "sphere", 3: "cylinder", 4: "cone"}  # shape_msgs/SolidPrimitive enum
_OBSTACLE_KEYS = ("name", "type", "size", "position", "orientation")
_FILE_KEYS = ("robot", "name", "pointcloud", "obstacles", "problems")
_PROBLEM_KEYS = ("name", "start", "goal")


def surface_area(obstacle: Obstacle) -> float:
    """Exact surface area (m^2) of a primitive."""
    s = obstacle.size
    if obstacle.kind == "box":
        return 2.0 * (s[0] * s[1] + s[1] * s[2] + s[0] * s[2])
    if obstacle.kind == "sphere":
        return 4.0 * math.pi * s[0] ** 2
    return 2.0 * math.pi * s[1] * (s[0] + s[1])


@dataclass(eq=False)
class Scene:
    """Primitive obstacles in the robot base frame. ``source``: the file it came from, if any."""

    obstacles: list[Obstacle]
    name: str = ""
    source: str = ""
    _samples: dict = field(default_factory=dict, init=False, repr=False)  # pointcloud() by arguments: LRU

    def pointcloud(
        self,
        density_per_m2: float = DEFAULT_DENSITY,
        *,
        count: int | None = None,
        seed: int | np.random.Generator | None = 0,
        method: SurfaceSampling = "even",
    ) -> np.ndarray:
        """(N, 3) points (m) on the obstacles' surfaces, spread over obstacles in proportion to their area.

        N is ``count`` if given, else round(density_per_m2 * total area). The same integer seed gives the same
        cloud, None a fresh one; a Generator is used (and advanced) as is. ``method``: "even" (trimesh's
        Poisson-disk sampling, the sensor-like default) or "grid" (a jittered grid per face, a Fibonacci lattice on a
        sphere: the planner's own samples of given primitives, 10-20x faster; ``Obstacle.sample_surface``). Where
        obstacles overlap, the points of one that lie inside another are kept: they are never the nearest to anything
        outside, only redundant.
        """
        if count is None:
            if not (np.isfinite(density_per_m2) and density_per_m2 > 0):
                raise InputError(f"density_per_m2 must be a positive number of points per m^2; got {density_per_m2}")
        elif count < 0:
            raise InputError(f"count must be >= 0; got {count}")
        validate.choice(method, get_args(SurfaceSampling), "method")
        if not self.obstacles:
            return np.zeros((0, 3))
        key = None
        if isinstance(seed, (int, np.integer)):  # sampled once per scene: ``solve`` asks for it on every call
            key = (
                float(density_per_m2),
                count,
                int(seed),
                method,
                tuple((o.kind, o.size, o.pose.tobytes()) for o in self.obstacles),
            )
            cached = self._samples.pop(key, None)
            if cached is not None:
                self._samples[key] = cached  # re-inserted: the most recently used is last
                return cached.copy()
        areas = np.array([surface_area(o) for o in self.obstacles])
        total = count if count is not None else round(density_per_m2 * areas.sum())
        counts = apportion(total, areas)
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        parts = [o.sample_surface(int(c), rng, method) for o, c in zip(self.obstacles, counts, strict=True) if c > 0]
        points = np.vstack(parts) if parts else np.zeros((0, 3))
        if key is not None:
            self._samples[key] = points.copy()
            while len(self._samples) > SAMPLES_KEPT:  # the least recently used go (a race only costs a resample)
                try:
                    self._samples.pop(next(iter(self._samples)), None)
                except (RuntimeError, StopIteration):
                    break
        return points

    @property
    def samples_cached(self) -> int:
        """How many sampled clouds ``pointcloud`` keeps (at most ``SAMPLES_KEPT``; for long-run reports)."""
        return len(self._samples)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) exact signed distance (m, negative inside) from world points (N, 3) to the nearest obstacle."""
        points = validate.points(points)
        d = np.full(len(points), np.inf)
        for o in self.obstacles:
            d = np.minimum(d, o.signed_distance(points))
        return d

    def clearance(self, robot: Robot, q: np.ndarray) -> float:
        """Exact minimum distance (m) between the robot at q (n,) and the obstacles; <= 0 is contact, inf if none."""
        return robot.geometry.obstacle_clearance(robot.check_q(q), self.obstacles)


def as_scene(value, name: str = "scene") -> Scene | None:
    """``value`` as a ``Scene`` (or None): a Scene as it is, a list or tuple of ``Obstacle`` wrapped in one;
    anything else an ``InputError`` saying what it was."""
    if value is None or isinstance(value, Scene):
        return value
    if isinstance(value, (list, tuple)):
        bad = [i for i, o in enumerate(value) if not isinstance(o, Obstacle)]
        if not bad:
            return Scene(list(value))
        what = f"a {type(value).__name__} whose item {bad[0]} is a {type(value[bad[0]]).__name__}"
    else:
        what = type(value).__name__
    raise InputError(f"{name} must be a planner.Scene, a list of planner.Obstacle or None; got {what}")


@dataclass(eq=False)
class Problem:
    """One planning query: go from ``start`` to ``goal`` (both (n,), rad) among ``scene``'s obstacles.

    ``name`` is unique within a benchmark (``simple/p00``, ``box_panda/0001``); ``source`` is the file it came
    from; ``pointcloud_density`` (points per m^2) is the file's choice for the obstacle cloud, if it made one.
    """

    name: str
    scene: Scene
    start: np.ndarray
    goal: np.ndarray
    robot: str = "panda"
    source: str = ""
    pointcloud_density: float | None = None

    def pointcloud(self, seed: int | np.random.Generator | None = 0) -> np.ndarray:
        """(N, 3) obstacle surface points at the problem's density (default 2000 per m^2)."""
        return self.scene.pointcloud(self.pointcloud_density or DEFAULT_DENSITY, seed=seed)


# --- shared helpers -----------------------------------------------------------------------------------------


def _load_robot(name: str) -> Robot:
    """The shared robot of that name: the loaders need joint names and counts for every problem."""
    from ..robot.arm import shared_robot

    return shared_robot(name)


def _resolve_robot(robot: Robot | str, where: str) -> Robot:
    if not isinstance(robot, str):
        return robot
    try:
        return _load_robot(robot)
    except PlannerError as exc:
        raise ProblemError(f"{where}: cannot load robot '{robot}': {exc}") from exc


_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's: 10x faster, the same safe subset


def _read_yaml(path: str | Path) -> dict[str, Any]:
    """The top-level mapping of a YAML file, read with the safe loader (plain data, never objects): libyaml's
    when PyYAML has it (a MotionBenchMaker family's 20 files: 0.5 s in pure Python)."""
    path = validate.as_path(path, "problem file")
    if not validate.is_file(path, "problem file"):
        raise ProblemError(f"problem file not found: {path}" + (" (it is a folder)" if path.is_dir() else ""))
    try:
        data = yaml.load(path.read_text(), Loader=_SAFE_LOADER)
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ProblemError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ProblemError(f"{path}: expected a YAML mapping at the top level; got {type(data).__name__}")
    return data


def _get(mapping: Any, key: str, where: str, kind: type | tuple[type, ...] | None = None) -> Any:
    """mapping[key], or a ProblemError saying which key is missing where and which keys are there."""
    if not isinstance(mapping, dict):
        raise ProblemError(f"{where}: expected a mapping with key '{key}'; got {type(mapping).__name__}")
    if key not in mapping:
        raise ProblemError(f"{where}: missing key '{key}'; keys given: {sorted(mapping)}")
    value = mapping[key]
    if kind is not None and not isinstance(value, kind):
        names = " or ".join(k.__name__ for k in (kind if isinstance(kind, tuple) else (kind,)))
        raise ProblemError(f"{where}: '{key}' must be a {names}; got {type(value).__name__} {value!r}")
    return value


def _check_keys(mapping: dict, valid: Sequence[str], where: str) -> None:
    unknown = sorted(set(mapping) - set(valid))
    if unknown:
        raise ProblemError(f"{where}: unknown key(s) {unknown}; valid keys: {list(valid)}")


def _numbers(value: Any, count: int | None, where: str, what: str) -> np.ndarray:
    """A finite float vector of ``count`` entries (any length if None). Mappings {x, y, z[, w]} are accepted."""
    if isinstance(value, dict) and set(value) in ({"x", "y", "z"}, {"x", "y", "z", "w"}):
        value = [value[k] for k in "xyzw" if k in value]
    ok = isinstance(value, list) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    if not ok:
        raise ProblemError(f"{where}: {what} must be a list of numbers; got {value!r}")
    try:
        arr = np.array(value, dtype=float)
    except OverflowError as exc:  # a YAML integer past float's range (1e308)
        raise ProblemError(
            f"{where}: {what} must be finite; got an integer too large for a float in {value!r:.80}"
        ) from exc
    if count is not None and len(arr) != count:
        raise ProblemError(f"{where}: {what} needs {count} numbers; got {len(arr)}: {value}")
    if not np.all(np.isfinite(arr)):
        raise ProblemError(f"{where}: {what} must be finite; got {value}")
    return arr


def _pose(position: Any, orientation: Any, where: str) -> np.ndarray:
    """(4, 4) transform from a position [x, y, z] (m) and a unit quaternion [x, y, z, w]."""
    t = _numbers(position, 3, where, "position [x, y, z]")
    quat = _numbers(orientation, 4, where, "orientation [x, y, z, w]")
    norm = np.linalg.norm(quat)
    if abs(norm - 1.0) > 1e-3:
        raise ProblemError(
            f"{where}: orientation must be a unit quaternion [x, y, z, w]; got {orientation} (norm {norm:.6g})"
        )
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quat / norm).as_matrix()  # scipy's quaternions are scalar-last, like ours
    T[:3, 3] = t
    return T


def _obstacle(kind: str, dims: Any, pose: np.ndarray, name: str, where: str) -> Obstacle:
    expected, fields = SIZE_FIELDS[kind]
    size = _numbers(dims, None, where, f"{kind} size {fields}")
    if len(size) != expected:
        raise ProblemError(f"{where}: {kind} size needs {expected} number(s) {fields}, m; got {len(size)}: {dims}")
    if np.any(size <= 0):
        raise ProblemError(f"{where}: {kind} size {fields} must be positive; got {dims}")
    return Obstacle(kind, tuple(float(s) for s in size), pose, name)


def _check_unique(names: list[str], what: str, path: Path) -> None:
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ProblemError(f"{path}: {what} names must be unique; repeated: {repeated}")


def _joint_vector(value: Any, robot: Robot, where: str, what: str) -> np.ndarray:
    """A finite (n,) joint vector; not checked against the limits (that is the planner's verdict)."""
    return _numbers(value, robot.n, where, f"{what} ({robot.n} joint values for {robot.name}: {robot.joint_names})")


# --- our format -----------------------------------------------------------------------------------------------


def _mappings(data: dict, key: str, valid: Sequence[str], path: Path) -> list[tuple[int, dict, str]]:
    """The list ``data[key]`` as (index, mapping, location) triples, each mapping checked for known keys."""
    out = []
    for i, entry in enumerate(_get(data, key, str(path), list)):
        where = f"{path}: {key}[{i}]"
        if not isinstance(entry, dict):
            raise ProblemError(f"{where}: expected a mapping with keys {list(valid)}; got {entry!r}")
        _check_keys(entry, valid, where)
        out.append((i, entry, where))
    return out


def _parse_scene(data: dict, path: Path) -> Scene:
    parsed = []
    for i, entry, _ in _mappings(data, "obstacles", _OBSTACLE_KEYS, path):
        name = str(entry.get("name", f"obstacle{i}"))
        where = f"{path}: obstacle '{name}'"
        kind = _get(entry, "type", where)
        if kind not in OBSTACLE_KINDS:
            raise ProblemError(f"{where}: unknown type {kind!r}; valid types: {list(OBSTACLE_KINDS)}")
        pose = _pose(_get(entry, "position", where), entry.get("orientation", [0, 0, 0, 1]), where)
        parsed.append(_obstacle(kind, _get(entry, "size", where), pose, name, where))
    _check_unique([o.name for o in parsed], "obstacle", path)
    return Scene(parsed, str(data.get("name", path.stem)), str(path))


def _density(data: dict, path: Path) -> float | None:
    if "pointcloud" not in data:
        return None
    cloud = data["pointcloud"]
    where = f"{path}: pointcloud"
    if not isinstance(cloud, dict):
        raise ProblemError(f"{where}: expected a mapping like {{density: 2000}}; got {cloud!r}")
    _check_keys(cloud, ("density",), where)
    density = _get(cloud, "density", where, (int, float))
    if isinstance(density, bool) or not 0 < density <= sys.float_info.max:  # NaN, inf and ints past a float fail
        raise ProblemError(f"{where}: density must be a positive number of points per m^2; got {density!r:.40}")
    return float(density)


def load_scene(path: str | Path) -> Scene:
    """The obstacles of one of our problem files, or of a MoveIt PlanningScene file (it has a ``world`` key)."""
    path = validate.as_path(path, "problem file")
    data = _read_yaml(path)
    if "world" in data:
        return _parse_mbm_scene(data, path)
    _check_keys(data, _FILE_KEYS, str(path))
    return _parse_scene(data, path)


def load_problems(path: str | Path, robot: Robot | None = None) -> list[Problem]:
    """Every start/goal pair of one of our problem files, sharing one Scene.

    ``robot``: the Robot to check joint vectors against (default: the one the file names, loaded once).
    """
    path = validate.as_path(path, "problem file")
    data = _read_yaml(path)
    _check_keys(data, _FILE_KEYS, str(path))
    robot_name = _get(data, "robot", str(path), str) if "robot" in data else "panda"
    if robot is not None and robot.name != robot_name:
        raise ProblemError(f"{path}: the file is for robot '{robot_name}' but robot '{robot.name}' was given")
    robot = _resolve_robot(robot or robot_name, str(path))
    scene = _parse_scene(data, path)
    density = _density(data, path)
    entries = _mappings(data, "problems", _PROBLEM_KEYS, path)
    if not entries:
        raise ProblemError(f"{path}: 'problems' is empty; give at least one {{name, start, goal}}")
    problems = []
    for i, entry, where in entries:
        name = f"{scene.name}/{entry.get('name', f'p{i:02d}')}"
        start = _joint_vector(_get(entry, "start", where), robot, where, "start")
        goal = _joint_vector(_get(entry, "goal", where), robot, where, "goal")
        problems.append(Problem(name, scene, start, goal, robot_name, str(path), density))
    _check_unique([p.name for p in problems], "problem", path)
    return problems


def save_problems(
    path: str | Path, problems: Sequence[Problem], *, decimals: int | None = None, comment: str = ""
) -> None:
    """Write problems that share one Scene and robot in our format (``comment`` becomes ``#`` header lines).

    ``decimals``: round every number to that many places; None keeps floats exact, so loading gives them back.
    """
    if not problems:
        raise InputError("save_problems needs at least one problem")
    scene, robot = problems[0].scene, problems[0].robot
    if any(p.scene is not scene or p.robot != robot for p in problems):
        raise InputError("save_problems writes one scene and robot per file; the problems do not share them")

    def num(values) -> list[float]:
        return [float(v) if decimals is None else round(float(v), decimals) + 0.0 for v in np.ravel(values)]  # no -0.0

    def flow(mapping: dict) -> str:
        return yaml.safe_dump(mapping, default_flow_style=True, sort_keys=False, width=10**6).strip()

    lines = [f"# {line}".rstrip() for line in comment.splitlines()]
    lines.append(yaml.safe_dump({"robot": robot, "name": scene.name}, sort_keys=False).strip())
    if problems[0].pointcloud_density is not None:
        lines.append(f"pointcloud: {flow({'density': float(problems[0].pointcloud_density)})}")
    lines.append("obstacles:")
    for o in scene.obstacles:
        quat = Rotation.from_matrix(o.pose[:3, :3]).as_quat()
        entry = {
            "name": o.name,
            "type": o.kind,
            "size": num(o.size),
            "position": num(o.pose[:3, 3]),
            "orientation": num(quat),
        }
        lines.append(f"  - {flow(entry)}")
    lines.append("problems:")
    for p in problems:
        entry = {"name": p.name.removeprefix(f"{scene.name}/"), "start": num(p.start), "goal": num(p.goal)}
        lines.append(f"  - {flow(entry)}")
    write_text(path, "\n".join(lines) + "\n")


# --- MotionBenchMaker -----------------------------------------------------------------------------------------


def mbm_root() -> Path:
    """The MotionBenchMaker problem folder: ``$PLANNER_MBM``, else the project's ``problems/motionbenchmaker``."""
    return Path(os.environ.get("PLANNER_MBM", problems_dir() / "motionbenchmaker"))


def mbm_families(root: str | Path | None = None) -> list[str]:
    """Sorted names of the MBM families (folders holding sceneNNNN.yaml files) under root (default mbm_root())."""
    root = mbm_root() if root is None else Path(root)
    if not root.is_dir():
        raise ProblemError(
            f"MotionBenchMaker folder not found: {root} (set PLANNER_MBM to the folder that holds "
            "the families, e.g. box_panda/)"
        )
    return sorted(d.name for d in root.iterdir() if d.is_dir() and any(d.glob("scene[0-9]*.yaml")))


def _primitive_kind(value: Any, where: str) -> str:
    """'box' / 'sphere' / 'cylinder' from a MoveIt type string or SolidPrimitive enum (BOX=1 ... CONE=4)."""
    kind = MOVEIT_TYPES.get(value) if isinstance(value, int) else str(value).lower()
    if kind == "cone":
        raise ProblemError(
            f"{where}: primitive type {value!r} (cone) is not supported; supported: "
            f"{list(OBSTACLE_KINDS)} or their MoveIt enums 1, 2, 3"
        )
    if kind not in OBSTACLE_KINDS:
        raise ProblemError(
            f"{where}: unknown primitive type {value!r}; valid: {list(OBSTACLE_KINDS)} or "
            f"MoveIt enums {{1: box, 2: sphere, 3: cylinder}}"
        )
    return kind


def _parse_mbm_scene(data: dict, path: Path) -> Scene:
    world = _get(data, "world", str(path), dict)
    objects = world.get("collision_objects") or []
    if not isinstance(objects, list):
        raise ProblemError(f"{path}: world.collision_objects must be a list; got {type(objects).__name__}")
    obstacles = []
    for i, obj in enumerate(objects):
        where = f"{path}: world.collision_objects[{i}]"
        if not isinstance(obj, dict):
            raise ProblemError(f"{where}: expected a CollisionObject mapping; got {obj!r}")
        name = str(obj.get("id", f"object{i}"))
        where = f"{path}: collision object '{name}'"
        for unsupported in ("meshes", "planes"):
            if obj.get(unsupported):
                raise ProblemError(f"{where}: has {unsupported}; only primitives (box, sphere, cylinder) are supported")
        primitives = _get(obj, "primitives", where, list)
        poses = _get(obj, "primitive_poses", where, list)
        if len(primitives) != len(poses):
            raise ProblemError(
                f"{where}: {len(primitives)} primitives but {len(poses)} primitive_poses; they must pair up"
            )
        object_pose = np.eye(4)
        if obj.get("pose") is not None:
            object_pose = _pose(
                _get(obj["pose"], "position", f"{where} pose"),
                _get(obj["pose"], "orientation", f"{where} pose"),
                f"{where} pose",
            )
        for j, (primitive, pose) in enumerate(zip(primitives, poses, strict=True)):
            label = name if len(primitives) == 1 else f"{name}/{j}"
            at = f"{where} primitive {j}"
            kind = _primitive_kind(_get(primitive, "type", at), at)
            shape_pose = _pose(_get(pose, "position", at), _get(pose, "orientation", at), at)
            obstacles.append(_obstacle(kind, _get(primitive, "dimensions", at), object_pose @ shape_pose, label, at))
    return Scene(obstacles, f"{path.parent.name}/{path.stem}", str(path))


def load_mbm_scene(scene_yaml: str | Path) -> Scene:
    """The primitive obstacles of a MoveIt PlanningScene YAML (``world.collision_objects``), base frame."""
    path = Path(scene_yaml)
    return _parse_mbm_scene(_read_yaml(path), path)


def _by_name(names: Any, values: Any, robot: Robot, where: str, what: str) -> np.ndarray:
    """The robot's joint values, in robot.joint_names order, picked by name from parallel lists."""
    if not isinstance(names, list) or not isinstance(values, list) or len(names) != len(values):
        raise ProblemError(
            f"{where}: {what} needs parallel lists of joint names and positions; got names {names!r}"
            f" and positions {values!r}"
        )
    table = dict(zip(names, values, strict=True))
    missing = [j for j in robot.joint_names if j not in table]
    if missing:
        raise ProblemError(f"{where}: {what} lacks joints {missing} of {robot.name}; joints given: {names}")
    return _joint_vector([table[j] for j in robot.joint_names], robot, where, what)


def load_mbm_request(request_yaml: str | Path, robot: Robot | str = "panda") -> tuple[np.ndarray, np.ndarray]:
    """(start, goal), both (n,) rad in robot.joint_names order, from a MoveIt MotionPlanRequest.

    Start: ``start_state.joint_state`` by name; goal: ``goal_constraints[0].joint_constraints`` by joint_name
    (extra joints such as the fingers are ignored). The goal is not checked against the joint limits: some
    MBM goals lie outside them and the planner reports ``invalid_goal``.
    """
    request_path = Path(request_yaml)
    request = _read_yaml(request_path)
    robot = _resolve_robot(robot, str(request_path))
    where = str(request_path)
    state = _get(_get(request, "start_state", where, dict), "joint_state", f"{where}: start_state", dict)
    start = _by_name(state.get("name"), state.get("position"), robot, where, "start_state.joint_state")
    goals = _get(request, "goal_constraints", where, list)
    constraints = _get(goals[0], "joint_constraints", f"{where}: goal_constraints[0]", list) if goals else []
    if not constraints:
        raise ProblemError(
            f"{where}: goal_constraints[0] has no joint_constraints; only joint-space goals are "
            "supported (position/orientation goals are not)"
        )
    if not all(isinstance(c, dict) for c in constraints):
        raise ProblemError(f"{where}: joint_constraints must be mappings {{joint_name, position}}; got {constraints}")
    goal = _by_name(
        [c.get("joint_name") for c in constraints],
        [c.get("position") for c in constraints],
        robot,
        where,
        "goal_constraints[0].joint_constraints",
    )
    return start, goal


def load_mbm_problem(scene_yaml: str | Path, request_yaml: str | Path, robot: Robot | str = "panda") -> Problem:
    """One MBM problem: obstacles from the PlanningScene, start and joint goal from the MotionPlanRequest
    (``load_mbm_request``)."""
    request_path = Path(request_yaml)
    robot = _resolve_robot(robot, str(request_path))
    start, goal = load_mbm_request(request_path, robot)
    scene = load_mbm_scene(scene_yaml)
    number = re.sub(r"\D", "", request_path.stem) or request_path.stem
    return Problem(f"{request_path.parent.name}/{number}", scene, start, goal, robot.name, str(request_path))


def load_mbm_family(folder: str | Path, robot: Robot | str = "panda", index: int | None = None) -> list[Problem]:
    """All problems of one MBM family, sceneNNNN paired with requestNNNN, in NNNN order; with ``index`` only that
    one (0-based; a command line planning one problem reads two files, not the family's 20).

    ``folder``: a path, or a family name under mbm_root() such as ``box_panda``.
    """
    folder = Path(folder)
    if not folder.is_dir() and (mbm_root() / folder).is_dir():
        folder = mbm_root() / folder
    if not folder.is_dir():
        known = mbm_families() if mbm_root().is_dir() else []
        raise ProblemError(f"MotionBenchMaker family folder not found: {folder}; families under {mbm_root()}: {known}")

    def numbered(prefix: str) -> dict[str, Path]:
        """NNNN -> path of prefixNNNN.yaml."""
        matches = ((re.fullmatch(rf"{prefix}(\d+)", p.stem), p) for p in folder.glob(f"{prefix}*.yaml"))
        return {m.group(1): p for m, p in matches if m}

    scenes, requests = numbered("scene"), numbered("request")
    unpaired = sorted(set(scenes) ^ set(requests))
    if unpaired:
        raise ProblemError(f"{folder}: scene/request files must pair up by number; unpaired: {unpaired}")
    if not scenes:
        raise ProblemError(f"{folder}: no sceneNNNN.yaml / requestNNNN.yaml pairs found")
    robot = _resolve_robot(robot, str(folder))
    keys = pick_index(sorted(scenes), index, str(folder))
    return [load_mbm_problem(scenes[k], requests[k], robot) for k in keys]


def pick_index(items: list, index: int | None, source: str) -> list:
    """``items``, or with ``index`` just that one; an ``InputError`` naming the valid range otherwise."""
    if index is None:
        return items
    if not 0 <= index < len(items):
        raise InputError(
            f"--index {index} is out of range: {source} has {len(items)} problem(s); valid: 0 to {len(items) - 1}"
        )
    return [items[index]]


def load_any(
    path_or_pair: str | Path | tuple[str | Path, str | Path], robot: Robot | str = "panda", index: int | None = None
) -> list[Problem]:
    """Problems from whatever names them, for command lines and benchmarks; with ``index`` only that one.

    Accepts an MBM (scene, request) pair; one of our YAML files; an MBM family folder; or a bare name: a bundled
    problem file (``simple``, ``complex``) or an MBM family (``box_panda``). ``robot`` is the robot of MBM
    problems; our files name their own (a Robot given here must match it).
    """
    if isinstance(path_or_pair, tuple | list):
        if len(path_or_pair) != 2:
            raise ProblemError(f"an MBM problem is a (scene, request) pair of files; got {path_or_pair!r}")
        return pick_index([load_mbm_problem(path_or_pair[0], path_or_pair[1], robot)], index, str(path_or_pair[1]))
    path = Path(path_or_pair)
    if path.is_dir():
        return load_mbm_family(path, robot, index)
    if path.is_file():
        return pick_index(load_problems(path, None if isinstance(robot, str) else robot), index, str(path))
    bundled = problems_dir() / f"{path}.yaml"
    if bundled.is_file():
        return pick_index(load_problems(bundled, None if isinstance(robot, str) else robot), index, str(path))
    if (mbm_root() / path).is_dir():
        return load_mbm_family(mbm_root() / path, robot, index)
    names = sorted(p.stem for p in problems_dir().glob("*.yaml"))
    families = mbm_families() if mbm_root().is_dir() else []
    raise ProblemError(
        f"no problem file, folder or name '{path_or_pair}'; bundled problems: {names}, "
        f"MotionBenchMaker families: {families}"
    )
