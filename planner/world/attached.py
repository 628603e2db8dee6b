"""Objects held in the hand: ``Attached`` (a primitive or a closed mesh, rigid on a robot link) and
``attach_from_scene`` (an object taken out of the scene, or out of a cloud, at a grasp).

A held object is part of the robot from the grasp on (DESIGN §8): the exact geometry judges it with the arm
(``planner.robot.held``), the trajectory optimiser keeps it clear with rows of its exact signed distance
(``planner.planning.held``). Nothing about it is learned.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import coal
import numpy as np

from .. import validate
from ..errors import InputError
from .obstacle import OBSTACLE_KINDS, Obstacle, primitive_distance

MESH_SUFFIXES = (".stl", ".obj", ".ply")


@dataclass(frozen=True, eq=False)
class Attached:
    """An object held rigidly by ``link`` (a robot body; None: the tool frame's parent, ``panda_hand``).

    ``shape``: an ``Obstacle`` (box, sphere or cylinder; its own pose is ignored), a ``(kind, size)`` pair in
    the ``Obstacle`` convention, or the path of a closed mesh (.stl, .obj, .ply, in metres).
    ``T_link_object`` (4, 4): link-from-object. ``allowed``: robot bodies it may touch besides ``link`` (whose
    bodies include the fingers on the Panda). ``allowed_obstacles``: names of scene obstacles it may touch (its
    support while it is lifted off it, as MoveIt's allowed collision matrix); nothing else may."""

    shape: Obstacle | tuple | str | Path
    link: str | None = None
    T_link_object: np.ndarray = field(default_factory=lambda: np.eye(4))
    name: str = "object"
    allowed: tuple[str, ...] = ()
    allowed_obstacles: tuple[str, ...] = ()

    def __post_init__(self):
        shape = self.shape
        if isinstance(shape, tuple) and len(shape) == 2 and isinstance(shape[0], str):
            shape = Obstacle(shape[0], tuple(float(s) for s in np.atleast_1d(shape[1])), name=self.name)
        if isinstance(shape, Obstacle):
            shape = Obstacle(shape.kind, tuple(float(s) for s in shape.size), name=self.name)
        elif isinstance(shape, (str, Path)):
            path = Path(shape)
            if path.suffix.lower() not in MESH_SUFFIXES:
                raise InputError(
                    f"an attached mesh must be one of {MESH_SUFFIXES}; got {str(path)!r} (or give a primitive: "
                    f"one of {OBSTACLE_KINDS} as an Obstacle or (kind, size))"
                )
            if not path.is_file():
                raise InputError(f"attached mesh file not found: {str(path)!r}")
            shape = path
        else:
            raise InputError(
                f"Attached.shape must be an Obstacle, a (kind, size) pair with kind in {OBSTACLE_KINDS}, or a mesh "
                f"path ({', '.join(MESH_SUFFIXES)}); got {type(self.shape).__name__}"
            )
        object.__setattr__(self, "shape", shape)
        T = validate.finite_array(self.T_link_object, "Attached.T_link_object", (4, 4))
        R = T[:3, :3]
        if not (
            np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0 and np.allclose(T[3], [0, 0, 0, 1])
        ):
            raise InputError("Attached.T_link_object must be a rigid transform (a rotation and a translation)")
        object.__setattr__(self, "T_link_object", T)
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"Attached.name must be a non-empty string; got {self.name!r}")
        for what in ("allowed", "allowed_obstacles"):
            value = getattr(self, what)
            if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                raise InputError(f"Attached.{what} must be a tuple of names; got {value!r}")
            object.__setattr__(self, what, tuple(value))
        if isinstance(shape, Path):
            _ = self.mesh_arrays  # read now: an unreadable or open mesh is an error at construction

    @property
    def kind(self) -> str:
        return "mesh" if isinstance(self.shape, Path) else self.shape.kind

    @cached_property
    def mesh_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (V, 3) m, faces (F, 3)) of a mesh shape, in the object frame; closed and consistently oriented."""
        import trimesh

        try:
            mesh = trimesh.load(self.shape, force="mesh", process=True)
        except Exception as exc:  # trimesh raises many kinds for a bad file
            raise InputError(f"could not read attached mesh {str(self.shape)!r}: {exc}") from exc
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise InputError(f"attached mesh {str(self.shape)!r} holds no triangles")
        if not mesh.is_watertight:
            raise InputError(f"attached mesh {str(self.shape)!r} is not closed (watertight): its inside is undefined")
        if mesh.volume < 0:
            mesh.invert()
        return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)

    def coal_shape(self) -> coal.CollisionGeometry:
        """The exact geometry: coal's primitive, or the mesh as an OBBRSS tree."""
        if isinstance(self.shape, Obstacle):
            return self.shape.coal_shape()
        from ..robot.geometry import bvh_of

        return bvh_of(*self.mesh_arrays)

    def part(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices, faces) in the object frame: the mesh, or the primitive tessellated (vertices on its surface)."""
        if isinstance(self.shape, Path):
            return self.mesh_arrays
        return tessellate(self.shape.kind, self.shape.size)

    def signed_distance(self, p_object: np.ndarray, grad: bool = True):
        """(m,) exact signed distance (m, negative inside) of object-frame points (m, 3) and, if ``grad``, its
        gradient in the point (m, 3): analytic for primitives, libigl's closest points for a mesh."""
        p = np.asarray(p_object, dtype=np.float64)
        if isinstance(self.shape, Path):
            import igl

            V, F = self.mesh_arrays
            d, _, closest = igl.signed_distance(p, V, F, sign_type=igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[:3]
            if not grad:
                return d, None
            diff = p - closest
            norm = np.maximum(np.linalg.norm(diff, axis=1), 1e-12)
            return d, np.sign(d)[:, None] * diff / norm[:, None]
        return primitive_distance(self.shape.kind, self.shape.size, p, grad)

    def surface_samples(self, count: int = 160) -> np.ndarray:
        """(count, 3) points on the object's surface, object frame (a fixed seed: the same rows every solve)."""
        rng = np.random.default_rng(0)
        if isinstance(self.shape, Obstacle):
            return self.shape.sample_surface(count, rng, method="grid")
        import trimesh

        V, F = self.mesh_arrays
        points, _ = trimesh.sample.sample_surface_even(trimesh.Trimesh(V, F, process=False), count, seed=0)
        return np.asarray(points)

    def as_obstacle(self, T_world_object: np.ndarray) -> Obstacle | None:
        """The object as a scene obstacle at ``T_world_object`` (after a place); None for a mesh."""
        if isinstance(self.shape, Obstacle):
            return Obstacle(self.shape.kind, self.shape.size, np.asarray(T_world_object, float), self.name)
        return None

    @classmethod
    def from_description(cls, data: dict) -> Attached:
        """The object ``describe`` wrote (an exported plan's ``info["attached"]`` entry); an ``InputError`` when the
        entry is not one."""
        try:
            shape = data["shape"]
            kind = shape["kind"]
            source = shape["mesh"] if kind == "mesh" else (kind, tuple(shape["size"]))
            return cls(
                source,
                data.get("link"),
                np.asarray(data["T_link_object"], float),
                name=data.get("name", "object"),
                allowed=tuple(data.get("allowed", ())),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"not a held object's description (name, shape, link, T_link_object): {exc}") from exc

    def describe(self, robot=None) -> dict:
        """The object for an exported plan: its name, shape, link (resolved on ``robot`` when the default) and pose
        in the link (row-major 4x4)."""
        shape = {"kind": self.kind}
        if isinstance(self.shape, Obstacle):
            shape["size"] = list(self.shape.size)
        else:
            shape["mesh"] = str(self.shape)
        return {
            "name": self.name,
            "shape": shape,
            "link": self.link if robot is None or self.link else _default_link(robot),
            "T_link_object": self.T_link_object.tolist(),
            "allowed": list(self.allowed),
        }


def tessellate(kind: str, size, sections: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of a primitive (``Obstacle`` sizes), vertices on its surface, faces outward: a box's 12
    triangles; a cylinder of ``sections`` sides; a sphere of ``sections`` longitudes and half as many latitudes.
    Plain NumPy: planning does not import trimesh (0.3 s of a fresh process)."""
    if kind == "box":
        from ..robot.arm import box_part

        return box_part(0.5 * np.asarray(size, float))
    a = 2 * np.pi * np.arange(sections) / sections
    ring = np.c_[np.cos(a), np.sin(a)]
    i = np.arange(sections)
    j = (i + 1) % sections
    if kind == "cylinder":
        h, r = 0.5 * size[0], size[1]
        V = np.vstack(
            [np.c_[r * ring, np.full(sections, -h)], np.c_[r * ring, np.full(sections, h)], [[0, 0, -h], [0, 0, h]]]
        )
        bottom, top = 2 * sections, 2 * sections + 1
        F = np.vstack([np.c_[i, j, sections + j], np.c_[i, sections + j, sections + i]])  # the side
        F = np.vstack(
            [F, np.c_[np.full(sections, bottom), j, i], np.c_[np.full(sections, top), sections + i, sections + j]]
        )
        return V, F.astype(np.int64)
    r, rows = size[0], sections // 2
    polar = np.pi * np.arange(1, rows) / rows
    V = (
        [[0, 0, r]]
        + [[r * np.sin(t) * c, r * np.sin(t) * s_, r * np.cos(t)] for t in polar for c, s_ in ring]
        + [[0, 0, -r]]
    )
    V = np.asarray(V, float)
    F = [np.c_[np.zeros(sections, int), 1 + i, 1 + j]]
    for k in range(rows - 2):
        a0, a1 = 1 + k * sections, 1 + (k + 1) * sections
        F += [np.c_[a0 + i, a1 + i, a1 + j], np.c_[a0 + i, a1 + j, a0 + j]]
    last, south = 1 + (rows - 2) * sections, len(V) - 1
    F.append(np.c_[last + i, np.full(sections, south), last + j])
    return V, np.vstack(F).astype(np.int64)


def attach_from_scene(
    scene_or_cloud,
    name_or_region,
    q_grasp,
    link: str | None = None,
    *,
    robot="panda",
    allowed: tuple[str, ...] = (),
):
    """Take an object out of the world at the grasp ``q_grasp`` (n,): (``Attached`` on ``link``, the world without it).

    ``scene_or_cloud``: a ``Scene`` (then ``name_or_region`` names one of its obstacles) or a cloud (N, 3)
    (then ``name_or_region`` is a box (lower (3,), upper (3,)) in the base frame: the points inside it are the
    object, held as the box that bounds them, and the cloud is returned without them). The object's support
    (the obstacles it touches at the grasp) goes into ``allowed_obstacles``, so that it may be lifted off it."""
    from ..robot.arm import Robot, shared_robot
    from ..robot.held import holding_link
    from .scene import Scene

    rob = robot if isinstance(robot, Robot) else getattr(robot, "robot", None) or shared_robot(robot)
    q = rob.check_q(q_grasp, "q_grasp")
    link = holding_link(rob, link)
    T_world_link = rob.frame_pose(q, link)
    if isinstance(scene_or_cloud, Scene):
        names = [o.name for o in scene_or_cloud.obstacles]
        if name_or_region not in names:
            raise InputError(f"attach_from_scene: no obstacle named {name_or_region!r}; the scene has {names}")
        target = scene_or_cloud.obstacles[names.index(name_or_region)]
        rest = [o for o in scene_or_cloud.obstacles if o is not target]
        support = tuple(o.name for o in rest if _touching(target, o))
        held = Attached(
            Obstacle(target.kind, target.size),
            link,
            np.linalg.inv(T_world_link) @ target.pose,
            name=target.name,
            allowed=allowed,
            allowed_obstacles=support,
        )
        return held, Scene(rest, scene_or_cloud.name, scene_or_cloud.source)
    cloud = validate.cloud(scene_or_cloud, "cloud")
    try:
        lower, upper = (validate.finite_array(v, "region bound", (3,)) for v in name_or_region)
    except (TypeError, ValueError) as exc:
        raise InputError("with a cloud, name_or_region must be a box (lower (3,), upper (3,)) in m") from exc
    if np.any(upper <= lower):
        raise InputError(f"region upper must exceed lower on every axis; got {lower} and {upper}")
    inside = np.all((cloud >= lower) & (cloud <= upper), axis=1)
    if not inside.any():
        raise InputError(f"no cloud point lies in the region {lower.tolist()} .. {upper.tolist()}")
    pts = cloud[inside]
    lo, hi = pts.min(0), pts.max(0)
    T_world_object = np.eye(4)
    T_world_object[:3, 3] = 0.5 * (lo + hi)
    size = tuple(float(s) for s in np.maximum(hi - lo, 1e-3))
    held = Attached(("box", size), link, np.linalg.inv(T_world_link) @ T_world_object, name="object", allowed=allowed)
    return held, cloud[~inside]


def _touching(a: Obstacle, b: Obstacle, margin: float = 1e-4) -> bool:
    """Whether two obstacles touch or overlap (exact, coal)."""
    request, result = coal.DistanceRequest(), coal.DistanceResult()
    Ta = coal.Transform3s(a.pose[:3, :3], a.pose[:3, 3])
    Tb = coal.Transform3s(b.pose[:3, :3], b.pose[:3, 3])
    return coal.distance(a.coal_shape(), Ta, b.coal_shape(), Tb, request, result) <= margin


def _default_link(robot) -> str:
    from ..robot.held import holding_link

    return holding_link(robot, None)
