"""``Robot``: a serial arm loaded from URDF + SRDF through Pinocchio, with its collision bodies."""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from .. import validate
from ..cache import Cache
from ..errors import InputError, RobotError
from ..resources import example_robot_data_share
from ..scratch import PerThread
from .body import Body as Body
from .body import Part as Part
from .body import box_part as box_part
from .body import concatenate as concatenate
from .body import object_mesh as object_mesh
from .body import object_part as object_part
from .kinematics import (
    Chain,
    batch_kinematics,
    chain_from_pinocchio,
    check_joint,
    fk_casadi,
    is_continuous,
    joints_casadi,
)
from .limits import urdf_velocity

if TYPE_CHECKING:
    from .geometry import ExactGeometry

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class RobotSpec:
    """Where a named robot lives inside example-robot-data and how it is configured."""

    urdf: str  # path under example-robot-data's share folder
    srdf: str
    tool_frame: str
    locked: dict[str, float] = field(default_factory=dict)  # joint -> fixed value (m or rad)


ROBOTS: dict[str, RobotSpec] = {
    "panda": RobotSpec(
        "example-robot-data/robots/panda_description/urdf/panda.urdf",
        "example-robot-data/robots/panda_description/srdf/panda.srdf",
        tool_frame="panda_hand_tcp",
        locked={"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04},
    ),
    "ur5": RobotSpec(
        "example-robot-data/robots/ur_description/urdf/ur5_joint_limited_robot.urdf",
        "example-robot-data/robots/ur_description/srdf/ur5_joint_limited_robot.srdf",
        tool_frame="tool0",
    ),
    "xarm7": RobotSpec(
        "example-robot-data/robots/xarm_description/urdf/xarm7.urdf",
        "example-robot-data/robots/xarm_description/srdf/xarm7.srdf",
        tool_frame="link_eef",
    ),
    "kinova": RobotSpec(  # Kinova Jaco 2 j2s6s200: three continuous joints, no acceleration table (the rule)
        "example-robot-data/robots/kinova_description/robots/kinova.urdf",
        "example-robot-data/robots/kinova_description/srdf/kinova.srdf",
        tool_frame="j2s6s200_end_effector",
    ),
}


class Robot:
    """A robot arm: joints, limits, collision bodies, FK, and the exact geometry that judges plans."""

    def __init__(self, name: str, urdf: Path, srdf: Path | None, tool_frame: str | None, locked: dict[str, float]):
        urdf, srdf = Path(urdf), None if srdf is None else Path(srdf)
        if not validate.is_file(urdf, "URDF file"):
            raise RobotError(f"URDF file not found: {str(urdf)[:200]}")
        if srdf is not None and not validate.is_file(srdf, "SRDF file"):
            raise RobotError(f"SRDF file not found: {str(srdf)[:200]}")
        if srdf is not None:
            _check_srdf(srdf)
        if tool_frame is not None and not isinstance(tool_frame, str):
            raise InputError(f"tool_frame must be a frame name (str) or None; got {tool_frame!r:.60}")
        locked = _locked_values(locked)
        package_dirs = [str(example_robot_data_share()), str(urdf.parent)]
        try:
            full = pin.buildModelFromUrdf(str(urdf))
            collision = pin.buildGeomFromUrdf(full, str(urdf), pin.GeometryType.COLLISION, package_dirs=package_dirs)
        except (RuntimeError, ValueError) as exc:
            raise RobotError(f"could not parse URDF {urdf}: {exc}") from exc
        _unique_frame_names(full)
        unknown = sorted(set(locked) - set(list(full.names)[1:]))
        if unknown:
            raise RobotError(f"locked joints {unknown} are not in {urdf.name}; joints: {list(full.names)[1:]}")
        q_lock = pin.neutral(full)
        for joint, value in locked.items():
            j = full.getJointId(joint)
            locked_joint = full.joints[j]
            low, high = full.lowerPositionLimit[locked_joint.idx_q], full.upperPositionLimit[locked_joint.idx_q]
            if locked_joint.nq == 1 and not low <= value <= high:
                raise InputError(f"locked joint {joint!r} = {value:g} is outside its limits [{low:g}, {high:g}]")
            if locked_joint.nq == 2:  # continuous: (cos, sin)
                q_lock[locked_joint.idx_q : locked_joint.idx_q + 2] = np.cos(value), np.sin(value)
            else:
                q_lock[locked_joint.idx_q] = value
        lock_ids = [full.getJointId(j) for j in locked]
        try:
            self.model, self.collision_model = pin.buildReducedModel(full, collision, lock_ids, q_lock)
        except (RuntimeError, ValueError) as exc:
            raise RobotError(f"could not build the model of {urdf}: {exc}") from exc
        if self.model.nv == 0:
            raise RobotError(
                f"{urdf} has no actuated joint: {_joint_summary(full)}; the planner needs a chain of at least one "
                "revolute, prismatic or continuous joint" + (f" once {sorted(locked)} are locked" if locked else "")
            )
        self._scratch = PerThread(self.model.createData)
        self.name = name
        self.urdf_path, self.srdf_path = urdf, srdf
        self.locked = dict(locked)
        self.joint_names: list[str] = list(self.model.names)[1:]
        self.n: int = self.model.nv  # one angle (rad) or length (m) per joint, continuous joints included
        joints = [self.model.joints[j] for j in range(1, self.model.njoints)]
        for j in range(1, self.model.njoints):
            check_joint(self.model, j, f" of {urdf.name}")
        self._idx_q = np.array([joint.idx_q for joint in joints])  # joint order = v order (a serial tree)
        self.continuous: np.ndarray = np.array([is_continuous(joint) for joint in joints])
        """(n,) bool: the continuous (unbounded revolute) joints, whose angle Pinocchio holds as (cos, sin)."""
        self._has_continuous = bool(self.continuous.any())  # ``pin_q`` runs in every exact state check
        lower = np.array(self.model.lowerPositionLimit, dtype=float)[self._idx_q]
        upper = np.array(self.model.upperPositionLimit, dtype=float)[self._idx_q]
        # sampling and normalising ranges: a continuous joint spans one turn
        self.lower = np.where(self.continuous, -np.pi, lower)
        self.upper = np.where(self.continuous, np.pi, upper)
        # the limits that bind (validation, clipping, certification): none on a continuous joint
        self.limit_lower = np.where(self.continuous, -np.inf, self.lower)
        self.limit_upper = np.where(self.continuous, np.inf, self.upper)
        self.urdf_velocity_limits = np.array(self.model.velocityLimit, dtype=float)
        """(n,) the URDF's ``<limit velocity>`` as given (0 where it gives none)."""
        self.velocity_limits, self.velocity_source = urdf_velocity(self.urdf_velocity_limits, self.joint_names)
        """(n,) rad/s (m/s) the velocity limits that bind (timing, the reactive controllers): the URDF's, set by the
        rule of ``planner.robot.limits`` where it gives none or a placeholder; ``velocity_source`` says which."""
        bad = ~(np.isfinite(self.lower) & np.isfinite(self.upper) & (self.upper > self.lower))
        if bad.any():
            given = ", ".join(f"{self.joint_names[j]} [{lower[j]:g}, {upper[j]:g}]" for j in np.flatnonzero(bad))
            raise RobotError(
                f"{urdf.name} must give finite joint limits, lower < upper, for every actuated joint; got {given} "
                "(a revolute or prismatic joint without <limit lower upper> reads as [0, 0]; make an unbounded one "
                'type="continuous")'
            )
        self.full_model = full  # before locking joints (the reactive controllers need the gripper's)
        self.bodies_info = self._collect_bodies(full, set(locked))
        self.bodies: list[str] = [b.name for b in self.bodies_info]
        self.K = len(self.bodies)
        if tool_frame is None:
            tool_frame = self.model.frames[self.bodies_info[-1].frame_id].name
        if not self.model.existFrame(tool_frame):
            raise RobotError(f"tool frame '{tool_frame}' is not a frame of {urdf.name}")
        self.tool_frame = tool_frame
        self.tool_frame_id = self.model.getFrameId(tool_frame)
        self.fingerprint = hashlib.sha256(urdf.read_bytes() + repr(sorted(self.locked.items())).encode()).hexdigest()[
            :16
        ]
        try:
            self.chain: Chain = chain_from_pinocchio(self.model, [b.frame_id for b in self.bodies_info])
        except RobotError as exc:
            raise RobotError(f"{urdf.name}: {exc}") from exc
        # held objects (``planner.robot.held.with_held`` makes a copy that holds some): none here
        self.held: tuple = ()
        self.held_count = 0
        self.held_geometries: list[tuple[int, set[str]]] = []  # (collision object, bodies it may touch)
        self.held_allowed_obstacles: dict[int, set[str]] = {}  # collision object -> obstacle names it may touch
        self.unheld: Robot = self  # the robot without what it holds (the learned model's)

    @classmethod
    def load(
        cls,
        name_or_urdf: str | Path,
        srdf: str | Path | None = None,
        *,
        tool_frame: str | None = None,
        locked: dict[str, float] | None = None,
    ) -> Robot:
        """A named robot (``ROBOTS``: "panda", "ur5", "xarm7", "kinova") from example-robot-data, or any URDF path
        (+ an SRDF; else the one beside it, ``srdf_beside``). ``RobotError`` / ``InputError`` name what is wrong."""
        key = str(name_or_urdf)
        if key in ROBOTS:
            spec = ROBOTS[key]
            share = example_robot_data_share()
            return cls(
                key,
                share / spec.urdf,
                share / spec.srdf,
                tool_frame or spec.tool_frame,
                spec.locked if locked is None else locked,
            )
        path = Path(key)
        if path.suffix.lower() != ".urdf":
            raise RobotError(f"unknown robot '{key}'; available: {sorted(ROBOTS)}, or a path to a .urdf file")
        return cls(path.stem, path, Path(srdf) if srdf is not None else srdf_beside(path), tool_frame, locked or {})

    def _collect_bodies(self, full: pin.Model, locked: set[str]) -> list[Body]:
        """Group collision geometry by URDF link; links behind a locked joint merge into their parent link."""

        def owner(frame_name: str) -> str:
            fid = full.getFrameId(frame_name)
            while True:
                joint_frame = full.frames[full.frames[fid].parentFrame]
                if joint_frame.name not in locked:
                    return full.frames[fid].name
                fid = joint_frame.parentFrame

        groups: dict[str, list[Part]] = {}
        owners = []
        for geom in self.collision_model.geometryObjects:
            link = self.model.frames[geom.parentFrame].name
            body = owner(link)
            owners.append(body)
            body_frame = self.model.frames[self.model.getFrameId(body)]
            # geometry placements are relative to the parent joint, which merged links share
            T_body_geom = body_frame.placement.inverse() * geom.placement
            V, F = object_part(geom)
            groups.setdefault(body, []).append((V @ T_body_geom.rotation.T + T_body_geom.translation, F))
        if not groups:
            raise RobotError(
                f"{self.urdf_path.name} has no collision geometry: none of its "
                f"{sum(f.type == pin.FrameType.BODY for f in full.frames)} links has a "
                "<collision> element (a <visual> is not used); the planner needs at least one collision body"
            )
        order = sorted(groups, key=lambda b: self.model.getFrameId(b))
        self.geometry_body: list[str] = owners  # per collision object: the body it belongs to
        return [Body(b, self.model.getFrameId(b), tuple(groups[b])) for b in order]

    @property
    def data(self) -> pin.Data:
        """Pinocchio data of the calling thread's own: FK writes it and the caller reads it back in a later
        step, so threads sharing this robot never see each other's placements."""
        return self._scratch.get()

    # --- kinematics -------------------------------------------------------------------------
    def check_q(self, q, name: str = "q", limits: bool = False) -> np.ndarray:
        """Validate one configuration (n,); optionally require it within the joint limits (any finite angle of a
        continuous joint is within them)."""
        q = validate.configuration(q, self.n, name)
        if limits:
            validate.within_limits(q, self.limit_lower, self.limit_upper, name)
        return q

    def pin_q(self, q) -> np.ndarray:
        """Pinocchio's configuration (nq,) or (N, nq) of q (n,) or (N, n): a continuous joint's angle becomes
        (cos, sin); without continuous joints q itself (float64)."""
        q = np.asarray(q, dtype=np.float64)
        if not self._has_continuous:
            return q
        out = np.empty(q.shape[:-1] + (self.model.nq,))
        out[..., self._idx_q] = np.where(self.continuous, np.cos(q), q)
        out[..., self._idx_q[self.continuous] + 1] = np.sin(q[..., self.continuous])
        return out

    def wrap(self, q) -> np.ndarray:
        """q (n,) or (N, n) with every continuous joint's angle brought into [-pi, pi); other joints unchanged."""
        q = np.asarray(q, dtype=np.float64)
        return np.where(self.continuous, wrap_angle(q), q)

    def unwrap_goal(self, start, goal) -> np.ndarray:
        """``goal`` (n,) with each continuous joint moved by whole turns to within half a turn of ``start``: the
        short way round (start + wrap(goal - start)); other joints unchanged."""
        start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
        return np.where(self.continuous, start + wrap_angle(goal - start), goal)

    def planning_bounds(self, *configurations) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) (n,) box that planners between ``configurations`` (each (n,)) search: the joint limits,
        and on a continuous joint from half a turn below the least of them to half a turn above the greatest."""
        Q = np.array(configurations, dtype=np.float64).reshape(-1, self.n)
        lower = np.where(self.continuous, Q.min(0, initial=np.inf) - np.pi, self.lower)
        upper = np.where(self.continuous, Q.max(0, initial=-np.inf) + np.pi, self.upper)
        return lower, upper

    def body_poses(self, q) -> np.ndarray:
        """(K, 4, 4) world-from-body transforms at q (n,), in ``bodies`` order (Pinocchio FK)."""
        q = self.check_q(q)
        data = self.data
        pin.framesForwardKinematics(self.model, data, self.pin_q(q))
        return np.array([data.oMf[b.frame_id].homogeneous for b in self.bodies_info])

    def batch_kinematics(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """At configurations Q (B, n): world-from-body transforms (B, K, 4, 4), world joint axes (B, n, 3) and
        joint origins (B, n, 3) (``kinematics.batch_kinematics``; equal to Pinocchio's, tests hold them)."""
        return batch_kinematics(self.chain, Q)

    def frame_pose(self, q, frame: str | None = None) -> np.ndarray:
        """(4, 4) world-from-frame transform (default: the tool frame)."""
        q = self.check_q(q)
        fid = self.tool_frame_id if frame is None else self.model.getFrameId(frame)
        data = self.data
        pin.framesForwardKinematics(self.model, data, self.pin_q(q))
        return data.oMf[fid].homogeneous.copy()

    @cached_property
    def fk_casadi(self):
        """``casadi.Function`` "fk": q (n,) -> K outputs, each a 4x4 world-from-body transform."""
        return fk_casadi(self.chain)

    @cached_property
    def joints_casadi(self):
        """``casadi.Function`` "joints": q (n,) -> world joint axes (3, n) and origins (3, n)."""
        return joints_casadi(self.chain)

    @cached_property
    def tool_fk_casadi(self):
        """``casadi.Function`` "tool_fk": q (n,) -> 4x4 world-from-tool transform."""
        return fk_casadi(chain_from_pinocchio(self.model, [self.tool_frame_id]), "tool_fk")

    @cached_property
    def fk_torch(self):
        """Batched torch FK: q (B, n) -> (B, K, 4, 4)."""
        from .torchfk import TorchFK

        return TorchFK(self.chain)

    def random_configurations(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """(count, n) configurations uniform within the joint limits (one turn, [-pi, pi], on a continuous joint)."""
        return rng.uniform(self.lower, self.upper, size=(count, self.n))

    # --- exact geometry (the judge) -----------------------------------------------------------
    @cached_property
    def geometry(self) -> ExactGeometry:
        """The exact geometry (signed distance, self-collision, clearance), built on first use (libigl is imported
        then: 0.3 s that a process which never judges a path does not spend)."""
        from .geometry import ExactGeometry

        return ExactGeometry(self)

    def exact_distance(self, q, points) -> np.ndarray:
        """(N,) exact signed distance (m, negative inside) from each point (N, 3) to the whole robot at q."""
        return self.geometry.distance(self.check_q(q), validate.points(points))

    def in_self_collision(self, q) -> bool:
        """Exact self-collision check over the SRDF-filtered pairs."""
        return self.geometry.in_self_collision(self.check_q(q))

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, n={self.n}, bodies={self.bodies})"


def wrap_angle(a):
    """Angles (rad) brought into [-pi, pi)."""
    return np.mod(np.asarray(a, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi


def srdf_beside(urdf: Path) -> Path | None:
    """The SRDF that belongs to a URDF given alone: the one ``.srdf`` in its folder or in ``../srdf`` (the
    example-robot-data layout), or the one of those named like the URDF; None when there is none or no single
    one (then every non-adjacent pair of bodies is checked for self-collision)."""
    found = sorted({*urdf.parent.glob("*.srdf"), *(urdf.parent.parent / "srdf").glob("*.srdf")})
    same = [p for p in found if p.stem == urdf.stem]
    if len(same) == 1 or len(found) == 1:
        chosen = same[0] if len(same) == 1 else found[0]
        _LOG.info("%s: using the SRDF beside it, %s", urdf.name, chosen)
        return chosen
    return None


def _locked_values(locked) -> dict[str, float]:
    """``locked`` as {joint name: finite float}; an ``InputError`` naming what was given otherwise."""
    if not isinstance(locked, dict):
        raise InputError(f"locked must be a dict {{joint name: value (rad or m)}}; got {type(locked).__name__}")
    out = {}
    for joint, value in locked.items():
        if not isinstance(joint, str):
            raise InputError(f"locked joints must be named by str; got {joint!r:.60}")
        try:
            out[joint] = float(value)
        except (TypeError, ValueError):
            out[joint] = np.nan
        if not np.isfinite(out[joint]):
            raise InputError(f"locked joint {joint!r} needs a finite value (rad or m); got {value!r:.60}")
    return out


def _check_srdf(srdf: Path) -> None:
    """A ``RobotError`` naming the file unless the SRDF is well-formed XML with a <robot> root (Pinocchio reads it
    only when the exact geometry is built, and then fails with a bare parser error)."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(srdf).getroot()
    except (ET.ParseError, UnicodeDecodeError, OSError) as exc:
        raise RobotError(f"could not parse SRDF {srdf}: {exc}") from exc
    if root.tag != "robot":
        raise RobotError(f"SRDF {srdf} must have a <robot> root element; got <{root.tag}>")


def _joint_summary(model: pin.Model) -> str:
    """The joints and links of a Pinocchio model in a few words (for errors about a URDF's structure)."""
    links = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
    joints = list(model.names)[1:]
    return f"{len(joints)} joint(s) {joints[:5]} and {len(links)} link(s) {links[:5]}"


def _unique_frame_names(model: pin.Model) -> None:
    """Give every frame a name of its own: a URDF may name a joint like a link (Unitree's Z1: the fixed joint
    and the link "gripperStator"), and Pinocchio's lookups by name alone then fail. The link (BODY) keeps its
    name; the other frames of that name get their type appended ("gripperStator:FIXED_JOINT")."""
    counts: dict[str, int] = {}
    for frame in model.frames:
        counts[frame.name] = counts.get(frame.name, 0) + 1
    for i, frame in enumerate(model.frames):
        if counts[frame.name] > 1 and frame.type != pin.FrameType.BODY:
            frame.name = f"{frame.name}:{frame.type.name}"  # ``frame`` is a copy: written back below
            model.frames[i] = frame


shared_robot: Cache[str, Robot] = Cache(lambda name: Robot.load(name), "robots by name")
"""``shared_robot(name)``: the one ``Robot`` per known name that the planner, IK, scenes and models share."""
