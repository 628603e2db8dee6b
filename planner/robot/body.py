"""Collision bodies as plain arrays: a body's closed meshes, and the arrays of one collision object's shape.

Planning reads only the arrays; trimesh objects are made on first use (drawing, surface sampling, data)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from ..errors import RobotError

if TYPE_CHECKING:
    import trimesh

Part = tuple[np.ndarray, np.ndarray]
"""A closed triangle mesh as plain arrays: vertices (V, 3) float64 (m) and faces (F, 3) int64."""


@dataclass(frozen=True)
class Body:
    """A rigid body that carries collision geometry; its frame is its URDF link frame.

    ``parts`` hold the geometry as arrays, which is all planning reads; ``meshes`` and ``mesh`` are the same
    triangles as trimesh objects, made on first use (drawing, surface sampling, data generation), so that
    planning never imports trimesh (0.3 s of a fresh process's start, measured)."""

    name: str
    frame_id: int  # Pinocchio frame id in the reduced model
    parts: tuple[Part, ...]  # closed components, in the body frame (m)

    @cached_property
    def meshes(self) -> tuple[trimesh.Trimesh, ...]:
        """The components as trimesh meshes (``parts``, same vertices and faces)."""
        import trimesh

        return tuple(trimesh.Trimesh(V, F, process=False) for V, F in self.parts)

    @cached_property
    def mesh(self) -> trimesh.Trimesh:
        """All components as one mesh (for drawing and sampling)."""
        import trimesh

        return trimesh.Trimesh(*concatenate(self.parts), process=False)

    @cached_property
    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        """Centre (3,) of the vertices' bounding box and radius enclosing every vertex."""
        vertices = np.vstack([V for V, _ in self.parts])
        centre = 0.5 * (vertices.min(0) + vertices.max(0))
        return centre, float(np.linalg.norm(vertices - centre, axis=1).max())


def concatenate(parts: tuple[Part, ...] | list[Part]) -> Part:
    """One (vertices, faces) of several meshes' arrays, face indices shifted to the stacked vertices."""
    offsets = np.cumsum([0] + [len(V) for V, _ in parts])
    return np.vstack([V for V, _ in parts]), np.vstack([F + o for (_, F), o in zip(parts, offsets)])


def object_part(geom: pin.GeometryObject) -> Part:
    """(vertices, faces) of one collision object's closed mesh, in the object's own frame.

    A mesh is the triangles coal loaded for the exact check (scaled, identical vertices merged: the same vertices
    and oriented faces as trimesh's ``load(process=True)``, measured on the Panda, UR5 and xArm7); a box is its 12
    triangles; other primitives come from trimesh."""
    shape = geom.geometry
    kind = type(shape).__name__
    if kind.startswith("BVHModel"):
        vertices = np.array(shape.vertices(), dtype=np.float64).reshape(-1, 3)
        triangles = (shape.tri_indices(i) for i in range(shape.num_tris))
        faces = np.array([[t[0], t[1], t[2]] for t in triangles], dtype=np.int64).reshape(-1, 3)
        return vertices, faces
    if kind == "Box":
        return box_part(np.asarray(shape.halfSide, dtype=np.float64))
    mesh = object_mesh(geom)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def box_part(half: np.ndarray) -> Part:
    """(vertices, faces) of a box of half extents ``half`` (3,) about the origin: 8 corners, 12 outward triangles."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    faces = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1]]
    faces += [[2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    return corners * half, np.array(faces, dtype=np.int64)


def object_mesh(geom: pin.GeometryObject) -> trimesh.Trimesh:
    """A closed triangle mesh of one collision object, in the object's own frame (trimesh, for drawing)."""
    import trimesh

    shape = geom.geometry
    kind = type(shape).__name__
    if kind == "Sphere":
        return trimesh.creation.icosphere(subdivisions=3, radius=shape.radius)
    if kind == "Cylinder":
        return trimesh.creation.cylinder(radius=shape.radius, height=2 * shape.halfLength, sections=32)
    if kind == "Capsule":
        return trimesh.creation.capsule(radius=shape.radius, height=2 * shape.halfLength)
    if kind == "Box" or kind.startswith("BVHModel"):
        return trimesh.Trimesh(*object_part(geom), process=False)
    raise RobotError(f"collision object '{geom.name}' has unsupported geometry {kind}")
