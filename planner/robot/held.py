"""A robot holding objects: each held object becomes one more rigid body of the robot, on its link's frame.

The exact geometry (self pairs, obstacle and cloud checks, the self filter, lever arms) is built from the
robot's collision model and bodies, so a robot with an object added to both judges the object with the arm.
The learned model is not: it keeps the original robot, whose first K bodies are the same (the held bodies
come last, in ``bodies_info`` order), and the planner adds the held objects' rows itself
(``planner.planning.held``).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Protocol

import coal
import numpy as np
import pinocchio as pin

from ..errors import InputError
from ..scratch import PerThread
from .arm import Robot
from .body import Body, Part
from .geometry import held_pairs as held_pairs
from .kinematics import chain_from_pinocchio

_CACHED = ("geometry", "fk_casadi", "joints_casadi", "tool_fk_casadi", "fk_torch")


class HeldShape(Protocol):
    """What the robot layer needs of a held object (``planner.Attached`` is one)."""

    name: str
    link: str | None
    T_link_object: np.ndarray
    allowed: tuple[str, ...]
    allowed_obstacles: tuple[str, ...]

    def coal_shape(self) -> coal.CollisionGeometry: ...

    def part(self) -> Part: ...


def holding_link(robot: Robot, link: str | None) -> str:
    """The robot body that holds an object: ``link``, or by default the body of the tool frame's parent joint
    (``panda_hand`` on the Panda). An unknown name is an ``InputError`` listing the bodies."""
    if link is None:
        joint = robot.model.frames[robot.tool_frame_id].parentJoint
        on_joint = [b.name for b in robot.bodies_info if robot.model.frames[b.frame_id].parentJoint == joint]
        if not on_joint:
            raise InputError(f"the tool frame {robot.tool_frame!r} has no collision body on its joint: name a link")
        return on_joint[-1]
    if link not in robot.bodies:
        raise InputError(f"an attached object's link must be one of the robot's bodies {robot.bodies}; got {link!r}")
    return link


def with_held(robot: Robot, held: Sequence[HeldShape]) -> Robot:
    """A copy of ``robot`` with each held object a rigid body on its link (a new frame "held_<name>"), its
    collision object checked against every robot body except its link and ``allowed``, and against every
    obstacle except ``allowed_obstacles``. ``robot.held_count`` says how many bodies at the end are held."""
    if not held:
        return robot
    if robot.held_count:
        raise InputError(f"{robot.name} already holds {[h.name for h in robot.held]}: attach everything at once")
    out = copy.copy(robot)
    for name in _CACHED:
        out.__dict__.pop(name, None)
    out.model = pin.Model(robot.model)
    out.collision_model = robot.collision_model.copy()
    base = robot.collision_model.ngeoms
    bodies = list(robot.bodies_info)
    allowed_pairs: list[tuple[int, set[str]]] = []
    names = set()
    for item in held:
        link = holding_link(robot, item.link)
        if item.name in names or item.name in robot.bodies:
            raise InputError(f"held objects need names of their own; {item.name!r} is used twice or is a body")
        names.add(item.name)
        link_frame = out.model.frames[out.model.getFrameId(link)]
        T = np.asarray(item.T_link_object, dtype=float)
        placement = link_frame.placement * pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
        frame_id = out.model.addFrame(
            pin.Frame(
                f"held_{item.name}",
                link_frame.parentJoint,
                out.model.getFrameId(link),
                placement,
                pin.FrameType.OP_FRAME,
            )
        )
        geom = pin.GeometryObject(f"held_{item.name}", link_frame.parentJoint, frame_id, placement, item.coal_shape())
        out.collision_model.addGeometryObject(geom)
        bodies.append(Body(item.name, frame_id, (item.part(),)))
        unknown = sorted(set(item.allowed) - set(robot.bodies))
        if unknown:
            raise InputError(f"attached {item.name!r}: allowed bodies {unknown} are not among {robot.bodies}")
        allowed_pairs.append((base + len(allowed_pairs), {link, *item.allowed}))
    out.geometry_body = list(robot.geometry_body) + [item.name for item in held]
    out._scratch = PerThread(out.model.createData)
    out.bodies_info = bodies
    out.bodies = [b.name for b in bodies]
    out.K = len(bodies)
    out.chain = chain_from_pinocchio(out.model, [b.frame_id for b in bodies])
    out.held_count = len(held)
    out.held = tuple(held)
    out.held_geometries = allowed_pairs  # (geometry index, bodies it may touch)
    out.held_allowed_obstacles = {base + i: set(item.allowed_obstacles) for i, item in enumerate(held)}
    out.unheld = getattr(robot, "unheld", robot)
    return out
