"""MotionBenchMaker-style problem generator: new Panda problems for the 7 shipped MBM families, as MBM makes them.

MBM is itself a generator: it moves a family's furniture as one rigid group (a yaw about the robot's base axis and
a shift in that turned frame), slides the small objects on their boards, then solves IK for a grasp of a target
object. This module does the same with ranges MEASURED from the 10 shipped problems per family
(``problems/motionbenchmaker``; ``measure_family`` measures, ``RANGES`` holds the result, ``docs/generator.md``
prints it, ``planner problems ranges`` too):

- group: the anchor object (``ANCHORS``) and every object whose pose in the anchor's frame is the same in all 10
  shipped scenes (rigid: the furniture, and the cage's cube). Its yaw is uniform in the measured yaw range; its
  position, expressed in the frame turned by that yaw, is uniform in the measured box. Relative poses come from the
  family's scene0001 (exact).
- movers: the objects whose pose in the anchor frame varies (cans sliding along a board, the table's objects):
  x, y, z and yaw in the anchor frame, each uniform in its measured range. z never varies in the shipped files, so
  an object keeps its height on its support (MBM sinks bookshelf cans 1 cm into their board; the doc lists the
  gaps). Objects may overlap one another, as in MBM (the table's Cube overlaps Object3 in 4 of the 10 shipped scenes).
- target: one of the objects the shipped goals grasp (``planner.bench.manipulation.grasp_target``), by the RNG.
- goal: a tool (``panda_hand_tcp``) pose in the target's frame, measured from the shipped goals that the exact check
  finds valid, plus a uniform jitter within their spread (MBM's goal tolerances): side grasps from the furniture's
  front for bookshelf and table cans and the cage's cube, a top grasp for the box's can. Solved by the collision-aware
  IK (``planner.planning.ik``) against the scene less the target, seeded by a random configuration from the RNG
  (MBM's IK is random-restart too); kept when the exact check of the whole scene passes, the clearance to the scene
  less the target is at least ``MIN_CLEARANCE`` and to the target at least ``MIN_TARGET_CLEARANCE``.
- start: the family's common shipped start (SRDF "ready"), or for table_under_pick, where MBM solves IK for a tool
  pose under the table, the same IK query (measured: ``RANGES[...].start_frame``), seeded by a shipped start.

Every draw comes from ``numpy.random.default_rng([seed, crc32(family), index])``: the same seed gives byte-identical
files, problem i does not depend on ``count``, and the IK is deterministic (no time limit, no remembered solutions,
its own seed fixed; the random part is the seed configuration drawn here). A scene draw with no valid start or grasp
is drawn again, ``MAX_DRAWS`` times at most, then ``GenerationError``.
"""

from __future__ import annotations

import logging
import math
import os
import re
import shutil
import tempfile
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from ..errors import InputError, PlannerError
from ..files import write_text
from ..resources import cache_dir, problems_dir
from ..world.obstacle import Obstacle
from ..world.scene import Problem, Scene, load_mbm_family, load_mbm_problem

GENERATOR_VERSION = 1  # bump when the same (family, count, seed) would give other files: it keys the cache
MIN_CLEARANCE = 0.007  # m: a goal's exact clearance to the scene less the target (the least of the 70 shipped goals),
# and a start's to the whole scene
MIN_TARGET_CLEARANCE = 0.001  # m: a goal's exact clearance to the target (the fingers straddle it)
MAX_DRAWS = 100  # scene draws per problem before GenerationError
FINGERS = 0.065  # m: the finger joints' value in every shipped start state (written the same way)
ANCHORS = {  # the object whose frame is the group's frame (the support of the targets)
    "bookshelf_small_panda": "shelf_bottom",
    "bookshelf_tall_panda": "shelf_bottom",
    "bookshelf_thin_panda": "shelf_bottom",
    "box_panda": "base",
    "cage_panda": "base",
    "table_pick_panda": "table_top",
    "table_under_pick_panda": "table_top",
}
FAMILIES = tuple(sorted(ANCHORS))
_RIGID = 1e-6  # m / rad: a coordinate whose spread over the shipped scenes is below this never moves

log = logging.getLogger(__name__)


class GenerationError(PlannerError):
    """No valid problem could be drawn (every scene draw lacked a valid start or grasp)."""


# --- the measured table ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Spread:
    """Uniform ranges of x, y, z (m) and yaw (rad): ``low`` and ``high``; where they are equal it never moves."""

    low: tuple[float, float, float, float]
    high: tuple[float, float, float, float]

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """(4,) x, y, z, yaw; always four draws, so that the stream does not depend on which coordinates move."""
        lo, hi = np.array(self.low), np.array(self.high)
        return lo + (hi - lo) * rng.random(4)


@dataclass(frozen=True)
class ToolFrame:
    """A tool pose in an object's frame: the tool point at ``position`` (m), turned by ``quaternion`` (x, y, z, w),
    each draw moved by up to ``jitter`` (m, per axis, uniform) and turned by up to ``angle_jitter`` (rad)."""

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    jitter: tuple[float, float, float]
    angle_jitter: float

    def matrix(self) -> np.ndarray:
        """(4, 4) object-from-tool transform, no jitter."""
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(self.quaternion).as_matrix()
        T[:3, 3] = self.position
        return T

    def sample(self, T_object: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(4, 4) world-from-tool: the frame on the object at ``T_object`` (4, 4), jittered (always 7 draws)."""
        draws = rng.random(7)
        T = self.matrix()
        T[:3, 3] += (2.0 * draws[:3] - 1.0) * np.array(self.jitter)
        axis = draws[3:6] - 0.5
        axis /= max(float(np.linalg.norm(axis)), 1e-12)
        T[:3, :3] = Rotation.from_rotvec(axis * self.angle_jitter * draws[6]).as_matrix() @ T[:3, :3]
        return T_object @ T


@dataclass(frozen=True)
class FamilyRanges:
    """How one family's problems vary, as measured from its shipped problems (``measure_family``)."""

    family: str
    anchor: str  # the group's frame: this object's
    group: Spread  # anchor yaw (world) and position in the frame turned by that yaw (x, y, z)
    movers: tuple[tuple[str, Spread], ...]  # objects moving on their own: pose in the anchor frame
    targets: tuple[str, ...]  # objects the shipped goals grasp
    grasp: ToolFrame  # the goal's tool pose in the target's frame
    start: tuple[float, ...] | None  # the common shipped start, or None: IK for start_frame
    start_frame: ToolFrame | None = None  # the start's tool pose in the anchor frame (when the starts differ)


_H = math.sqrt(0.5)  # the quaternion component of a quarter turn
# Measured by ``measure_family`` from problems/motionbenchmaker, outwards to 0.1 mm and 1e-4 rad, written out by
# ``table_source``; tests/test_generate.py checks that the shipped files still measure so.
_MEASURED = (
    FamilyRanges(
        "bookshelf_small_panda",
        "shelf_bottom",
        Spread((1.1385, -0.0913, -0.0751, -1.5385), (1.2914, 0.0709, 0.6581, 0.7698)),
        (
            ("Can1", Spread((-0.1, -0.4044, 0.08, 0.0), (-0.1, 0.1243, 0.08, 0.0))),
            ("Can2", Spread((-0.3, -0.1758, 0.08, 0.0), (-0.3, 0.4343, 0.08, 0.0))),
            ("Can3", Spread((-0.5, -0.2908, 0.08, 0.0), (-0.5, 0.3456, 0.08, 0.0))),
        ),
        ("Can2", "Can3"),
        ToolFrame((-0.0168, 0.0, 0.0498), (0.0, _H, 0.0, _H), (0.0036, 0.0046, 0.0051), 0.0119),
        (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
        None,
    ),
    FamilyRanges(
        "bookshelf_tall_panda",
        "shelf_bottom",
        Spread((1.1959, -0.0639, 0.0, -1.0868), (1.3993, 0.0605, 0.0, 1.4262)),
        (
            ("Can1", Spread((-0.1, -0.3546, 0.68, 0.0), (-0.1, 0.3967, 0.68, 0.0))),
            ("Can2", Spread((-0.3, -0.4312, 0.68, 0.0), (-0.3, 0.4408, 0.68, 0.0))),
            ("Can3", Spread((-0.5, -0.4432, 0.68, 0.0), (-0.5, 0.3453, 0.68, 0.0))),
            ("Can4", Spread((-0.1, -0.3319, 0.08, 0.0), (-0.1, 0.1262, 0.08, 0.0))),
            ("Can5", Spread((-0.3, -0.3311, 0.08, 0.0), (-0.3, 0.4164, 0.08, 0.0))),
            ("Can6", Spread((-0.5, -0.4304, 0.08, 0.0), (-0.5, 0.2164, 0.08, 0.0))),
            ("Can7", Spread((-0.1, -0.3802, 0.38, 0.0), (-0.1, 0.4261, 0.38, 0.0))),
            ("Can8", Spread((-0.3, -0.2992, 0.38, 0.0), (-0.3, 0.4424, 0.38, 0.0))),
            ("Can9", Spread((-0.5, -0.3151, 0.38, 0.0), (-0.5, 0.4289, 0.38, 0.0))),
        ),
        ("Can3", "Can6", "Can8", "Can9"),
        ToolFrame((-0.0156, -0.0009, 0.0502), (0.0, _H, 0.0, _H), (0.0032, 0.0064, 0.0036), 0.0139),
        (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
        None,
    ),
    FamilyRanges(
        "bookshelf_thin_panda",
        "shelf_bottom",
        Spread((0.8377, -0.0804, -0.35, -0.9748), (0.913, 0.0771, -0.35, 1.3225)),
        (
            ("Can1", Spread((0.1, 0.0666, 0.09, 0.0), (0.1, 0.4472, 0.09, 0.0))),
            ("Can10", Spread((-0.2, 0.0578, 1.09, 0.0), (-0.2, 0.4367, 1.09, 0.0))),
            ("Can2", Spread((-0.2, 0.1203, 0.09, 0.0), (-0.2, 0.4106, 0.09, 0.0))),
            ("Can3", Spread((0.1, -0.3487, 0.34, 0.0), (0.1, -0.0714, 0.34, 0.0))),
            ("Can4", Spread((-0.2, -0.3947, 0.34, 0.0), (-0.2, -0.0927, 0.34, 0.0))),
            ("Can5", Spread((0.1, 0.0877, 0.59, 0.0), (0.1, 0.4233, 0.59, 0.0))),
            ("Can6", Spread((-0.2, 0.1002, 0.59, 0.0), (-0.2, 0.445, 0.59, 0.0))),
            ("Can7", Spread((0.1, -0.4355, 0.84, 0.0), (0.1, -0.0616, 0.84, 0.0))),
            ("Can8", Spread((-0.2, -0.3682, 0.84, 0.0), (-0.2, -0.054, 0.84, 0.0))),
            ("Can9", Spread((0.1, 0.0693, 1.09, 0.0), (0.1, 0.4314, 1.09, 0.0))),
        ),
        ("Can2", "Can4", "Can6", "Can8"),
        ToolFrame((-0.0159, -0.0006, 0.0485), (0.0, _H, 0.0, _H), (0.005, 0.0042, 0.0044), 0.0123),
        (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
        None,
    ),
    FamilyRanges(
        "box_panda",
        "base",
        Spread((0.5547, -0.0823, -0.5424, -1.0147), (0.6063, 0.0771, -0.4862, 1.3183)),
        (("Can1", Spread((0.0, -0.139, 0.11, 0.0), (0.0, 0.1972, 0.11, 0.0))),),
        ("Can1",),
        ToolFrame((-0.0018, 0.0012, 0.0667), (_H, _H, 0.0, 0.0), (0.0029, 0.0019, 0.0046), 0.0141),
        (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
        None,
    ),
    FamilyRanges(
        "cage_panda",
        "base",
        Spread((0.7423, -0.1026, 0.1682, -0.2604), (0.8699, 0.0929, 0.2537, 0.4571)),
        (),
        ("Cube1",),
        ToolFrame((-0.0282, 0.0016, 0.03), (_H, 0.0, _H, 0.0), (0.0031, 0.0013, 0.0013), 0.0124),
        (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
        None,
    ),
    FamilyRanges(
        "table_pick_panda",
        "table_top",
        Spread((1.0287, 0.0792, 0.1212, -1.305), (1.1582, 0.1829, 0.2602, 1.5662)),
        (
            ("Can1", Spread((-0.2449, -0.0499, 0.1, 0.0), (-0.1516, 0.0484, 0.1, 0.0))),
            ("Cube", Spread((-0.3165, 0.3033, 0.15, -1.5402), (-0.2046, 0.4651, 0.15, 1.4445))),
            ("Object1", Spread((0.239, -0.0743, 0.15, -1.4621), (0.3932, 0.0849, 0.15, 1.3148))),
            ("Object2", Spread((-0.0769, -0.2863, 0.2, -1.374), (0.0833, -0.1167, 0.2, 1.0159))),
            ("Object3", Spread((-0.4983, 0.1534, 0.2, -0.6878), (-0.332, 0.2964, 0.2, 1.4169))),
            ("Object4", Spread((-0.4765, -0.288, 0.2, -1.3797), (-0.3299, -0.1275, 0.2, 1.2186))),
            ("Object5", Spread((-0.0566, 0.1235, 0.2, -1.4948), (0.0927, 0.2649, 0.2, 1.2925))),
        ),
        ("Can1",),
        ToolFrame((-0.0166, 0.0002, 0.0251), (0.0, _H, 0.0, _H), (0.0001, 0.0003, 0.0005), 0.0054),
        (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
        None,
    ),
    FamilyRanges(
        "table_under_pick_panda",
        "table_top",
        Spread((1.0505, 0.0078, 0.1861, -1.5053), (1.1546, 0.1874, 0.2996, 1.534)),
        (
            ("Can1", Spread((-0.2445, -0.0448, 0.1, 0.0), (-0.1737, 0.0482, 0.1, 0.0))),
            ("Cube", Spread((-0.3952, 0.334, 0.15, -1.3749), (-0.2004, 0.4566, 0.15, 0.9799))),
            ("Object1", Spread((0.2274, -0.0947, 0.15, -0.5962), (0.3878, 0.0868, 0.15, 1.4269))),
            ("Object2", Spread((-0.0614, -0.2694, 0.2, -1.4453), (0.087, -0.1127, 0.2, 0.8397))),
            ("Object3", Spread((-0.4973, 0.1582, 0.2, -1.2773), (-0.325, 0.2809, 0.2, 1.3382))),
            ("Object4", Spread((-0.481, -0.2643, 0.2, -1.123), (-0.3049, -0.1058, 0.2, 0.8816))),
            ("Object5", Spread((-0.0989, 0.1116, 0.2, -1.5653), (0.0976, 0.2761, 0.2, 1.2823))),
        ),
        ("Can1",),
        ToolFrame((-0.0166, -0.0001, 0.0251), (0.0, _H, 0.0, _H), (0.0001, 0.0003, 0.0004), 0.0049),
        None,
        ToolFrame((-0.3166, 0.0, -0.3), (0.0, _H, 0.0, _H), (0.0001, 0.0002, 0.0005), 0.0046),
    ),
)
RANGES: dict[str, FamilyRanges] = {r.family: r for r in _MEASURED}


# --- measuring the shipped problems ------------------------------------------------------------------------------


def shipped_root() -> Path:
    """The project's own MBM copy (never ``$PLANNER_MBM``: the generator must not change with the environment)."""
    return problems_dir() / "motionbenchmaker"


@cache
def _shipped(family: str) -> tuple[Problem, ...]:
    return tuple(load_mbm_family(shipped_root() / family))


def _yaw(T: np.ndarray) -> float:
    return math.atan2(T[1, 0], T[0, 0])


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pose(position: Sequence[float], yaw: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _rz(yaw)
    T[:3, 3] = position
    return T


def _by_name(problem: Problem) -> dict[str, Obstacle]:
    return {o.name: o for o in problem.scene.obstacles}


def _spread(rows: np.ndarray) -> Spread:
    """Spread of (k, 4) x, y, z, yaw samples, rounded to 0.1 mm / 1e-4 rad (outwards)."""
    lo, hi = rows.min(0), rows.max(0)
    same = hi - lo < _RIGID
    lo = np.where(same, np.round(lo, 4), np.floor(lo * 1e4) / 1e4)
    hi = np.where(same, lo, np.ceil(hi * 1e4) / 1e4)
    return Spread(tuple(float(v) + 0.0 for v in lo), tuple(float(v) + 0.0 for v in hi))


def _snap(R: np.ndarray) -> np.ndarray:
    """The signed permutation matrix nearest the rotation R (3, 3): the grasp's nominal axes."""
    S = np.zeros((3, 3))
    for i, j in enumerate(np.argmax(np.abs(R), axis=1)):
        S[i, j] = np.sign(R[i, j])
    if abs(abs(np.linalg.det(S)) - 1.0) > 1e-9 or np.linalg.det(S) < 0:
        raise PlannerError(f"the measured grasp rotation is not near an axis-aligned one: {R.round(3).tolist()}")
    return S


def _tool_frame(relative: list[np.ndarray]) -> ToolFrame:
    """The nominal tool frame (axis-aligned rotation, mean position) of (4, 4) object-from-tool samples and
    their spread: the largest deviation per axis (0.1 mm) and angle (1e-4 rad), rounded up."""
    P = np.array([T[:3, 3] for T in relative])
    S = _snap(np.mean([T[:3, :3] for T in relative], axis=0))
    centre = np.round(0.5 * (P.min(0) + P.max(0)), 4)
    jitter = np.ceil(np.abs(P - centre).max(0) * 1e4) / 1e4
    angle = max(float(np.linalg.norm(Rotation.from_matrix(S.T @ T[:3, :3]).as_rotvec())) for T in relative)
    quat = Rotation.from_matrix(S).as_quat()
    quat = quat * np.sign(quat[np.argmax(np.abs(quat))])  # one of the two signs, always the same
    return ToolFrame(
        tuple(float(v) + 0.0 for v in centre),
        tuple(float(v) + 0.0 for v in quat),
        tuple(float(v) + 0.0 for v in jitter),
        math.ceil(angle * 1e4) / 1e4,
    )


def measure_family(family: str) -> FamilyRanges:
    """The ranges of one family, measured from its 10 shipped problems (``RANGES`` holds the result).

    Rigid objects keep their pose in the anchor's frame in every shipped scene; the others are movers. The grasp
    frame comes from the shipped goals that are valid under the exact check (4 of cage_panda's 10 are not: the cube
    cuts into the fingers), the start from the shipped starts (one vector, or a tool pose under the anchor)."""
    from ..planning.verify import PathChecker
    from ..robot.arm import shared_robot
    from .manipulation import grasp_target

    check_family(family)
    robot = shared_robot("panda")
    problems = _shipped(family)
    anchor = ANCHORS[family]
    anchors = [_by_name(p)[anchor].pose for p in problems]
    yaws = np.unwrap([_yaw(T) for T in anchors])
    local = np.array([_rz(-y) @ T[:3, 3] for y, T in zip(yaws, anchors)])
    group = _spread(np.column_stack([local, yaws]))
    movers = []
    for name in _by_name(problems[0]):
        rel = [np.linalg.inv(A) @ _by_name(p)[name].pose for A, p in zip(anchors, problems)]
        rows = np.array([[*T[:3, 3], _yaw(T)] for T in rel])
        rows[:, 3] = np.unwrap(rows[:, 3])
        tilt = max(float(np.abs(T[:3, :3] - _rz(_yaw(T))).max()) for T in rel)
        if np.all(rows.max(0) - rows.min(0) < _RIGID):
            continue
        if tilt > _RIGID:
            raise PlannerError(f"{family}: '{name}' moves and is tilted; the generator moves only upright objects")
        movers.append((name, _spread(rows)))
    targets, grasps = set(), []
    for p in problems:
        target = grasp_target(p, robot)
        targets.add(target)
        if PathChecker(robot, p.scene.obstacles).valid(p.goal):
            grasps.append(np.linalg.inv(_by_name(p)[target].pose) @ robot.frame_pose(p.goal))
    starts = np.array([p.start for p in problems])
    common = bool(np.all(np.abs(starts - starts[0]) < 1e-12))
    start_frame = None
    if not common:
        start_frame = _tool_frame([np.linalg.inv(A) @ robot.frame_pose(p.start) for A, p in zip(anchors, problems)])
    return FamilyRanges(
        family,
        anchor,
        group,
        tuple(movers),
        tuple(sorted(targets, key=_natural)),
        _tool_frame(grasps),
        tuple(float(v) for v in starts[0]) if common else None,
        start_frame,
    )


def _natural(name: str) -> tuple:
    """Can2 before Can10."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name))


def table_source(ranges: Iterable[FamilyRanges]) -> str:
    """Python source of ``_MEASURED`` for the given ranges (how the table below was written)."""

    def tup(values) -> str:
        return "(" + ", ".join(repr(float(v)) for v in values) + ("," if len(values) == 1 else "") + ")"

    def spread(s: Spread) -> str:
        return f"Spread({tup(s.low)}, {tup(s.high)})"

    def frame(f: ToolFrame | None) -> str:
        if f is None:
            return "None"
        return f"ToolFrame({tup(f.position)}, {tup(f.quaternion)}, {tup(f.jitter)}, {f.angle_jitter!r})"

    lines = ["_MEASURED = ("]
    for r in ranges:
        movers = "".join(f"            ({name!r}, {spread(s)}),\n" for name, s in r.movers)
        lines.append(
            f"    FamilyRanges(\n        {r.family!r},\n        {r.anchor!r},\n        {spread(r.group)},\n"
            f"        (\n{movers}        ),\n        {r.targets!r},\n        {frame(r.grasp)},\n"
            f"        {None if r.start is None else tup(r.start)},\n        {frame(r.start_frame)},\n    ),"
        )
    lines.append(")")
    return "\n".join(lines)


# --- input ------------------------------------------------------------------------------------------------------


def check_family(family) -> str:
    """``family`` if it is one of ``FAMILIES``, else an ``InputError`` naming what was given and what is valid."""
    if not isinstance(family, str) or family not in ANCHORS:
        raise InputError(f"unknown MotionBenchMaker family {family!r}; valid: {list(FAMILIES)}")
    return family


def _check_int(value, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise InputError(f"{name} must be an integer >= {minimum}; got {value!r}")
    return int(value)


# --- the ranges as a document ---------------------------------------------------------------------------------


def _support(family: str, name: str) -> tuple[str, float]:
    """(the rigid object under ``name`` in scene0001, the gap (m) from its top to ``name``'s bottom; < 0: sunk)."""
    movers = dict(RANGES[family].movers)
    template = {o.name: (o, rel) for o, rel in _template(family)}
    obstacle, rel = template[name]
    centre = rel[:3, 3]
    height = obstacle.size[0] if obstacle.kind == "cylinder" else obstacle.size[2]
    bottom = centre[2] - 0.5 * height
    best, top = "-", -np.inf
    for other, rel_other in template.values():
        if other.name == name or other.name in movers:
            continue
        A_inv_T = rel_other @ np.linalg.inv(other.pose)  # world -> anchor, applied to the other's world mesh
        V = other.mesh().vertices @ A_inv_T[:3, :3].T + A_inv_T[:3, 3]
        lo, hi = V.min(0), V.max(0)
        if lo[0] <= centre[0] <= hi[0] and lo[1] <= centre[1] <= hi[1] and top < hi[2] <= centre[2]:
            best, top = other.name, float(hi[2])
    return best, bottom - top


def _range(lo: float, hi: float, scale: float = 1.0, digits: int = 3) -> str:
    if hi - lo < _RIGID:
        return f"{lo * scale:.{digits}f}"
    return f"{lo * scale:.{digits}f} … {hi * scale:.{digits}f}"


def _axes(frame: ToolFrame) -> str:
    """Where the tool's z (approach) and x axes point, in the object's axes: 'z→+x, x→−z'."""
    R = Rotation.from_quat(frame.quaternion).as_matrix()

    def axis(v: np.ndarray) -> str:
        i = int(np.argmax(np.abs(v)))
        return ("+" if v[i] > 0 else "−") + "xyz"[i]

    return f"tool z → {axis(R[:, 2])}, tool x → {axis(R[:, 0])}"


def _frame_text(frame: ToolFrame) -> str:
    p = ", ".join(f"{1e3 * v:.1f}" for v in frame.position)
    j = ", ".join(f"{1e3 * v:.1f}" for v in frame.jitter)
    return f"tool point ({p}) ± ({j}) mm, {_axes(frame)}, turned ≤ {math.degrees(frame.angle_jitter):.2f}°"


def ranges_markdown(families: Sequence[str] = FAMILIES) -> str:
    """The measured ranges (``RANGES``) and each object's spread over the shipped scenes, as Markdown tables: what
    ``planner problems ranges`` prints and docs/generator.md holds."""
    out = []
    for family in families:
        spec = RANGES[check_family(family)]
        movers = dict(spec.movers)
        names = [o.name for o, _ in _template(family)]
        rigid = [n for n in names if n not in movers and n != spec.anchor]
        g = spec.group
        out += [
            f"### {family}",
            "",
            f"- group: `{spec.anchor}` (the frame) and {', '.join(f'`{n}`' for n in rigid) or 'nothing else'}, "
            f"rigid: yaw {_range(g.low[3], g.high[3], 180 / math.pi, 1)}°, position in the frame turned by that yaw "
            f"x {_range(g.low[0], g.high[0])}, y {_range(g.low[1], g.high[1])}, z {_range(g.low[2], g.high[2])} m",
            f"- targets: {', '.join(f'`{t}`' for t in spec.targets)}; goal: {_frame_text(spec.grasp)} (target frame)",
        ]
        if spec.start is not None:
            out.append(f"- start: {[round(v, 3) for v in spec.start]} (every shipped problem)")
        else:
            out.append(f"- start: IK for {_frame_text(spec.start_frame)} (`{spec.anchor}` frame)")
        out += [
            "",
            "| object | shape (m) | moves | x (m) | y (m) | z (m) | yaw (°) | on, bottom − top (mm) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        shapes = {o.name: f"{o.kind} {', '.join(f'{v:g}' for v in o.size)}" for o, _ in _template(family)}
        world = {n: [] for n in names}
        for p in _shipped(family):
            for o in p.scene.obstacles:
                world[o.name].append([*o.pose[:3, 3], _yaw(o.pose)])
        for name in names:
            if name in movers:
                s = movers[name]
                cells = [_range(s.low[i], s.high[i]) for i in range(3)] + [
                    _range(s.low[3], s.high[3], 180 / math.pi, 1)
                ]
                moves = f"on its own (`{spec.anchor}` frame)"
            else:
                W = np.array(world[name])
                W[:, 3] = np.unwrap(W[:, 3])
                lo, hi = W.min(0), W.max(0)
                cells = [_range(lo[i], hi[i]) for i in range(3)] + [_range(lo[3], hi[3], 180 / math.pi, 1)]
                moves = "the frame" if name == spec.anchor else "with the group (world ranges)"
            on = ""
            if name in movers or name in spec.targets:
                support, gap = _support(family, name)
                on = f"{support}, {round(1e3 * gap, 1) + 0.0:+.1f}"
            out.append(f"| {name} | {shapes[name]} | {moves} | " + " | ".join(cells) + f" | {on} |")
        out.append("")
    return "\n".join(out)


# --- drawing scenes, starts and goals ------------------------------------------------------------------------------

IK_CLEARANCE = 0.009  # m: the IK's learned clearance (eps), above MIN_CLEARANCE by the learned distance's error
IK_SEEDS = 8  # seeds per IK call (the first one drawn here, the rest from the IK's own fixed seed)
GRASP_TRIES = 2  # jittered grasp poses (each with its own seed configuration) per scene draw


@cache
def _ik_settings():
    """The IK's settings: deterministic (no time limit, no solutions remembered between calls)."""
    from ..planning.ik import IKSettings

    return IKSettings(
        clearance=IK_CLEARANCE, seeds=IK_SEEDS, solutions=2, skip_unprojected=4, time_limit=1e9, recent=0, seed=0
    )


@cache
def _template(family: str) -> tuple[tuple[Obstacle, np.ndarray], ...]:
    """The family's objects as in its shipped scene0001, each with its (4, 4) pose in the anchor's frame."""
    problem = _shipped(family)[0]
    A_inv = np.linalg.inv(_by_name(problem)[ANCHORS[family]].pose)
    return tuple((o, A_inv @ o.pose) for o in problem.scene.obstacles)


def sample_scene(family: str, rng: np.random.Generator) -> list[Obstacle]:
    """One draw of the family's objects in the robot base frame: the group's pose, then each mover's (file order)."""
    spec = RANGES[check_family(family)]
    g = spec.group.sample(rng)
    A = _pose(_rz(g[3]) @ g[:3], g[3])
    movers = dict(spec.movers)
    out = []
    for obstacle, rel in _template(family):
        if obstacle.name in movers:
            m = movers[obstacle.name].sample(rng)
            rel = _pose(m[:3], m[3])
        out.append(Obstacle(obstacle.kind, obstacle.size, A @ rel, obstacle.name))
    return out


@dataclass
class Generated:
    """One generated problem before it is written, with how it was found (for the figures in docs/generator.md)."""

    family: str
    seed: int
    index: int  # 0-based
    obstacles: list[Obstacle]
    start: np.ndarray  # (7,) rad
    goal: np.ndarray  # (7,) rad
    target: str
    draws: int  # scene draws it took (1: the first was kept)
    ik_calls: int
    seconds: float
    goal_clearance: float  # m, exact, goal to the scene less the target
    target_clearance: float  # m, exact, goal to the target
    failures: dict[str, int] = field(default_factory=dict)  # rejected draws by reason: start, grasp


def _clear(checker, q: np.ndarray) -> bool:
    return bool(checker.valid(q)) and checker.clearance(q) >= MIN_CLEARANCE


def _start(spec: FamilyRanges, robot, model, obstacles: list[Obstacle], rng) -> tuple[np.ndarray | None, int]:
    """(a valid start with MIN_CLEARANCE, or None; IK calls made): the common start, or IK for the measured tool
    pose in the anchor frame seeded by a shipped start picked by the RNG."""
    from ..planning.ik import Pose, ik
    from ..planning.verify import PathChecker

    checker = PathChecker(robot, obstacles)
    if spec.start is not None:
        q = np.array(spec.start)
        return (q if _clear(checker, q) else None), 0
    shipped = _shipped(spec.family)
    seed_q = shipped[int(rng.integers(len(shipped)))].start
    anchor = next(o.pose for o in obstacles if o.name == spec.anchor)
    T = spec.start_frame.sample(anchor, rng)
    result = ik(model, Pose.from_matrix(T), scene=Scene(obstacles), start=seed_q, settings=_ik_settings())
    return next((q for q in result.solutions if _clear(checker, q)), None), 1


def _goal(spec: FamilyRanges, robot, model, obstacles: list[Obstacle], target: str, rng):
    """((goal, clearance to the rest, to the target) or None; IK calls made): a grasp of ``target`` by IK among the
    other objects, kept when the whole scene's exact check passes with the clearances of the module docstring."""
    from ..planning.ik import Pose, ik
    from ..planning.verify import PathChecker

    held = next(o for o in obstacles if o.name == target)
    rest = [o for o in obstacles if o.name != target]
    whole, others, touched = PathChecker(robot, obstacles), PathChecker(robot, rest), PathChecker(robot, [held])
    scene = Scene(rest)
    for attempt in range(GRASP_TRIES):
        T = spec.grasp.sample(held.pose, rng)
        seed_q = robot.random_configurations(1, rng)[0]
        result = ik(model, Pose.from_matrix(T), scene=scene, start=seed_q, settings=_ik_settings())
        for q in result.solutions:
            if not whole.valid(q):
                continue
            c_rest, c_target = float(others.clearance(q)), float(touched.clearance(q))
            if c_rest >= MIN_CLEARANCE and c_target >= MIN_TARGET_CLEARANCE:
                return (q, c_rest, c_target), attempt + 1
    return None, GRASP_TRIES


def generate_one(family: str, seed: int, index: int) -> Generated:
    """Problem ``index`` (0-based) of ``family`` for ``seed``: scene draws until one has a valid start and grasp."""
    import time

    from ..learned.model import shared_model
    from ..robot.arm import shared_robot

    spec = RANGES[check_family(family)]
    seed, index = _check_int(seed, "seed", 0), _check_int(index, "index", 0)
    robot, model = shared_robot("panda"), shared_model("panda")
    rng = np.random.default_rng([seed, zlib.crc32(family.encode()), index])
    t0, ik_calls, failures = time.perf_counter(), 0, {"start": 0, "grasp": 0}
    for draw in range(1, MAX_DRAWS + 1):
        obstacles = sample_scene(family, rng)
        target = spec.targets[int(rng.integers(len(spec.targets)))]
        start, calls = _start(spec, robot, model, obstacles, rng)
        ik_calls += calls
        if start is None:
            failures["start"] += 1
            continue
        found, calls = _goal(spec, robot, model, obstacles, target, rng)
        ik_calls += calls
        if found is None:
            failures["grasp"] += 1
            continue
        goal, c_rest, c_target = found
        seconds = time.perf_counter() - t0
        return Generated(
            family, seed, index, obstacles, start, goal, target, draw, ik_calls, seconds, c_rest, c_target, failures
        )
    raise GenerationError(
        f"{family}, seed {seed}, problem {index + 1}: no scene draw of {MAX_DRAWS} had a valid start and a valid "
        f"grasp (rejected for the start: {failures['start']}, for the grasp: {failures['grasp']}); try another seed"
    )


# --- MoveIt YAML -------------------------------------------------------------------------------------------------


@cache
def _raw(family: str, kind: str) -> dict:
    """The family's shipped scene0001 / request0001 as plain YAML data: the template of what is written."""
    return yaml.safe_load((shipped_root() / family / f"{kind}0001.yaml").read_text())


def _quaternion(R: np.ndarray) -> list[float]:
    """x, y, z, w of R (3, 3) with w >= 0 and rounding dust (< 1e-15) set to 0."""
    q = Rotation.from_matrix(R).as_quat()
    q = np.where(np.abs(q) < 1e-15, 0.0, q * (1.0 if q[3] >= 0 else -1.0))
    return [float(v) + 0.0 for v in q]


class _Dumper(yaml.SafeDumper):
    """The shipped files' layout: block mappings, flow lists of scalars, block lists indented under their key."""

    def increase_indent(self, flow: bool = False, indentless: bool = False):
        return super().increase_indent(flow, False)


def _represent_list(dumper: yaml.SafeDumper, data: list):
    flow = all(not isinstance(v, (list, dict)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


def _represent_dict(dumper: yaml.SafeDumper, data: dict):
    return dumper.represent_mapping("tag:yaml.org,2002:map", data, flow_style=False)


_Dumper.add_representer(list, _represent_list)
_Dumper.add_representer(dict, _represent_dict)


def _dump(data: dict, header: str) -> str:
    """YAML in the shipped files' layout (``_Dumper``), keys in template order, after ``header`` as comments."""
    body = yaml.dump(data, Dumper=_Dumper, sort_keys=False, width=10**6)
    return "".join(f"# {line}\n" for line in header.splitlines()) + body


def scene_yaml(family: str, obstacles: Sequence[Obstacle], header: str = "") -> str:
    """A moveit_msgs/PlanningScene like the family's shipped ones, with ``obstacles`` as its collision objects."""
    data = _raw(check_family(family), "scene").copy()
    data["world"] = {
        "collision_objects": [
            {
                "id": o.name,
                "primitives": [{"type": o.kind, "dimensions": [float(v) for v in o.size]}],
                "primitive_poses": [
                    {"position": [float(v) + 0.0 for v in o.pose[:3, 3]], "orientation": _quaternion(o.pose[:3, :3])}
                ],
            }
            for o in obstacles
        ]
    }
    return _dump(data, header)


def request_yaml(family: str, start: np.ndarray, goal: np.ndarray, header: str = "") -> str:
    """A moveit_msgs/MotionPlanRequest like the family's shipped ones: ``start`` and the joint ``goal`` (7,) rad."""
    from ..robot.arm import shared_robot

    names = shared_robot("panda").joint_names
    data = _raw(check_family(family), "request").copy()
    state = dict(data["start_state"])
    joints = dict(state["joint_state"])
    values = dict(zip(names, (float(v) for v in start)))
    joints["position"] = [values.get(n, FINGERS) for n in joints["name"]]
    state["joint_state"] = joints
    data["start_state"] = state
    data["goal_constraints"] = [
        {"joint_constraints": [{"joint_name": n, "position": float(v)} for n, v in zip(names, goal)]}
    ]
    return _dump(data, header)


def write_problem(folder: str | Path, number: int, generated: Generated) -> tuple[Path, Path]:
    """sceneNNNN.yaml and requestNNNN.yaml of one generated problem in ``folder``, each written atomically."""
    folder = Path(folder)
    header = (
        f"generated by planner.bench.generate v{GENERATOR_VERSION}: {generated.family}, seed {generated.seed}, "
        f"problem {generated.index + 1}, target {generated.target} (not an original MotionBenchMaker problem)"
    )
    scene = write_text(folder / f"scene{number:04d}.yaml", scene_yaml(generated.family, generated.obstacles, header))
    request = write_text(
        folder / f"request{number:04d}.yaml", request_yaml(generated.family, generated.start, generated.goal, header)
    )
    return scene, request


# --- the library calls ----------------------------------------------------------------------------------------


def _check_out(out_dir, count: int) -> Path:
    """``out_dir`` as a folder to write into: not a file, and holding no sceneNNNN / requestNNNN beyond ``count``
    (``load_mbm_family`` would read them as part of the set)."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"out_dir '{out}' is an existing file; give a folder (existing or to be created)")
    if out.is_dir():
        ours = {f"{kind}{i:04d}.yaml" for kind in ("scene", "request") for i in range(1, count + 1)}
        other = sorted(
            p.name
            for p in out.glob("*.yaml")
            if re.fullmatch(r"(scene|request)\d+\.yaml", p.name) and p.name not in ours
        )
        if other:
            raise InputError(
                f"out_dir '{out}' holds problem files this run would not write ({', '.join(other[:4])}"
                f"{', ...' if len(other) > 4 else ''}); give an empty folder or remove them"
            )
    return out


def generate_problems(family: str, count: int, seed: int, out_dir: str | Path | None = None) -> list[Problem]:
    """``count`` new problems of the MBM ``family`` for ``seed``, as ``load_mbm_family`` reads them back.

    With ``out_dir`` they are written there as sceneNNNN.yaml + requestNNNN.yaml (NNNN = 0001 ...), each file
    atomically, and the problems returned are read from those files; without, they go through the same YAML in a
    temporary folder (names ``<family>-seed<S>/NNNN``, no source file). The same (family, seed) gives byte-identical
    files, and problem i does not depend on ``count``.
    """
    check_family(family)
    count, seed = _check_int(count, "count", 1), _check_int(seed, "seed", 0)
    if out_dir is None:
        with tempfile.TemporaryDirectory(prefix="planner-generate-") as tmp:
            problems = generate_problems(family, count, seed, Path(tmp) / f"{family}-seed{seed}")
        for p in problems:  # the files are gone
            p.source = p.scene.source = ""
        return problems
    out = _check_out(out_dir, count)
    problems = []
    for index in range(count):
        generated = generate_one(family, seed, index)
        problems.append(load_mbm_problem(*write_problem(out, index + 1, generated)))
        log.info("%s: %d draw(s), %.1f s", problems[-1].name, generated.draws, generated.seconds)
    return problems


def parse_spec(spec: str) -> list[tuple[str, int, int]]:
    """(family, count, seed) of each comma-separated ``F:N:SEED`` in ``spec``; F ``all`` stands for every family."""
    if not isinstance(spec, str) or not spec.strip():
        raise InputError(f"a generated-problem spec is F:N:SEED[,F:N:SEED...]; got {spec!r}")
    out = []
    for part in spec.split(","):
        fields = part.strip().split(":")
        if len(fields) != 3 or not all(f.strip().isdigit() for f in fields[1:]):
            raise InputError(
                f"'{part.strip()}' in {spec!r} is not F:N:SEED (a family or 'all', a count >= 1, a seed >= 0); "
                f"families: {list(FAMILIES)}"
            )
        name, count, seed = fields[0].strip(), int(fields[1]), int(fields[2])
        _check_int(count, f"the count in '{part.strip()}'", 1)
        families = FAMILIES if name == "all" else (check_family(name),)
        out += [(family, count, seed) for family in families]
    return out


def generated_folder(family: str, count: int, seed: int) -> Path:
    """Where ``generated_problems`` caches one (family, count, seed): keyed by them and ``GENERATOR_VERSION``."""
    return cache_dir() / "generated" / f"v{GENERATOR_VERSION}" / f"{family}-n{count}-seed{seed}"


GENERATED_PREFIX = "generated/"  # the family key of generated problems in the benchmarks' tables (held out)


def generated_by_family(spec: str) -> list[tuple[str, list[Problem]]]:
    """(family, its problems) for each (family, count, seed) of ``spec`` (``parse_spec``), generated once into the
    cache (``generated_folder``) and read from there after: held-out input for the benchmarks.

    A folder appears whole or not at all (generated into a temporary sibling, then renamed); problem names are
    ``<family>-n<N>-seed<S>/NNNN``."""
    out = []
    for family, count, seed in parse_spec(spec):
        folder = generated_folder(family, count, seed)
        if not folder.is_dir():
            folder.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
            try:
                generate_problems(family, count, seed, tmp)
                os.rename(tmp, folder)
            except OSError:
                if not folder.is_dir():  # not another process having finished the same folder first
                    raise
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        out.append((family, load_mbm_family(folder)))
    return out


def generated_problems(spec: str) -> list[Problem]:
    """The problems of ``spec`` (``generated_by_family``), all families in one list."""
    return [p for _, problems in generated_by_family(spec) for p in problems]
