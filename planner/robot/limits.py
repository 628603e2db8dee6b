"""Joint velocity, acceleration and jerk limits: velocity from the URDF, the rest from a table or from one rule.

The table (``TABLE``):

- panda: acceleration 15, 7.5, 10, 12.5, 15, 20, 20 rad/s^2; jerk 7500, 3750, 5000, 6250, 7500, 10000, 10000
  rad/s^3 (Franka Control Interface, "Robot and interface specifications", joint space limits).
- ur5: acceleration 3.14 rad/s^2 and jerk 100 rad/s^3 for every joint: this project's conservative choice
  (Universal Robots publish joint speeds but no per-joint acceleration or jerk limits).
- xarm7: the UR5's conservative choice (3.14 rad/s^2, 100 rad/s^3), for the same reason.

Any other robot (a URDF given alone, the Kinova, the Z1, ...) gets its limits from the rule below, with one
warning (``DefaultLimitsWarning``, once per robot); ``PlanResult.info["limits"]`` names the source of each.

**The rule** (per joint j; the units are rad or m):

- velocity v_j: the URDF's ``<limit velocity>``; where it is missing or not positive, 1.0 (the default MoveIt's
  time parameterisation falls back to); where it exceeds 3.2 (the fastest joint of the tabled arms, the UR5's
  wrist), 3.2: URDFs carry placeholders such as 1000 or 10000 rad/s (example-robot-data's finger_edu and
  flying arms), and no arm in the table moves a joint faster.
- acceleration a_j = min(v_j / 1.0 s, 3.14): full speed from rest in no less than one second, the ratio of the
  least agile tabled arms (UR5, xArm7: 3.14 rad/s^2 for 3.14-3.2 rad/s; the Panda needs 0.13-0.29 s), and
  never more than the smallest tabled acceleration (3.14 rad/s^2).
- jerk jk_j = min(a_j x 31.8 /s, 100), a_j the acceleration in force (given or the rule's): the acceleration
  built up in no less than 1/31.8 s, again the least agile tabled ratio (UR5 and xArm7: 100 / 3.14; the Panda's
  is 500 /s), never more than the smallest tabled jerk (100 rad/s^3).

So the rule gives back the UR5's and the xArm7's table from their own URDF velocities, and less than the Panda's
table from the Panda's: on the three arms whose limits are known it is never above them (tested). A user with
real figures passes them (``TimingOptions.acceleration`` / ``.jerk``, source "given"), or scales any of them
(``vel_scale``, ``acc_scale``, ``jerk_scale``).
"""

from __future__ import annotations

import threading
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

TABLE: dict[str, dict] = {
    "panda": {
        "acceleration": (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
        "jerk": (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0),
        "source": "Franka Control Interface: Robot and interface specifications (joint space limits)",
    },
    "ur5": {
        "acceleration": (3.14,) * 6,
        "jerk": (100.0,) * 6,
        "source": "chosen (Universal Robots publish no per-joint acceleration or jerk limits)",
    },
    "xarm7": {
        "acceleration": (3.14,) * 7,
        "jerk": (100.0,) * 7,
        "source": "chosen (the xArm7's URDF gives 3.14 rad/s per joint and no acceleration or jerk limits)",
    },
}

VELOCITY_DEFAULT = 1.0  # rad/s (m/s) where the URDF gives none: MoveIt's fallback
VELOCITY_CAP = 3.2  # rad/s: the fastest tabled joint (UR5 wrist)
RISE_TIME_S = 1.0  # s: a = v / RISE_TIME_S, the UR5's and xArm7's ratio
ACCELERATION_CAP = 3.14  # rad/s^2: the smallest tabled acceleration
JERK_PER_ACCELERATION = 100.0 / 3.14  # 1/s: the UR5's and xArm7's ratio
JERK_CAP = 100.0  # rad/s^3: the smallest tabled jerk

ACCELERATION_RULE = f"rule: min(velocity / {RISE_TIME_S:g} s, {ACCELERATION_CAP:g})"
JERK_RULE = f"rule: min(acceleration x {JERK_PER_ACCELERATION:.1f} /s, {JERK_CAP:g})"


class DefaultLimitsWarning(UserWarning):
    """A robot without a table entry is timed with the rule's acceleration and jerk limits (``limits``)."""


@dataclass(frozen=True)
class JointLimits:
    """Symmetric limits per joint: |qd| <= velocity, |qdd| <= acceleration, |qddd| <= jerk (rad, s); ``sources``
    names where each came from ("urdf", "table: ...", "rule: ...", "given")."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    sources: dict[str, str] = field(default_factory=dict)

    def scaled(self, velocity: float = 1.0, acceleration: float = 1.0, jerk: float = 1.0) -> JointLimits:
        """The limits times the given fractions (each in (0, 1]: a robot runs below its limits, never above)."""
        for name, value in (("vel_scale", velocity), ("acc_scale", acceleration), ("jerk_scale", jerk)):
            if not (np.isfinite(value) and 0 < value <= 1):
                raise InputError(f"{name} must be in (0, 1]; got {value}")
        return JointLimits(
            self.velocity * velocity, self.acceleration * acceleration, self.jerk * jerk, dict(self.sources)
        )


def urdf_velocity(raw: np.ndarray, joint_names: list[str]) -> tuple[np.ndarray, str]:
    """(velocity (n,), source) from the URDF's velocities ``raw`` (n,) by the rule's first line: missing or not
    positive -> ``VELOCITY_DEFAULT``, above ``VELOCITY_CAP`` -> the cap. The source is "urdf" when nothing
    changed, else says which joints the rule set."""
    raw = np.asarray(raw, dtype=float)
    missing = ~(np.isfinite(raw) & (raw > 0))
    fast = ~missing & (raw > VELOCITY_CAP)
    velocity = np.where(missing, VELOCITY_DEFAULT, np.minimum(raw, VELOCITY_CAP))
    notes = []
    if missing.any():
        notes.append(f"none in the URDF for {_names(joint_names, missing)}: {VELOCITY_DEFAULT:g}")
    if fast.any():
        notes.append(f"capped at {VELOCITY_CAP:g} for {_names(joint_names, fast)} (URDF {raw[fast].max():g})")
    return velocity, "urdf" if not notes else "rule: " + "; ".join(notes)


def _names(names: list[str], mask: np.ndarray) -> str:
    chosen = [names[j] for j in np.flatnonzero(mask)]
    return ", ".join(chosen) if len(chosen) <= 3 else f"{len(chosen)} joints"


def rule_limits(velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(acceleration, jerk) (n,) of the rule from the velocities (n,) (after ``urdf_velocity``); a given acceleration
    replaces the rule's in the jerk line (``joint_limits``)."""
    acceleration = np.minimum(np.asarray(velocity, float) / RISE_TIME_S, ACCELERATION_CAP)
    return acceleration, np.minimum(acceleration * JERK_PER_ACCELERATION, JERK_CAP)


_warned: set[tuple[str, str]] = set()
_warned_lock = threading.Lock()


def _warn_once(robot) -> None:
    key = (robot.name, robot.fingerprint)
    with _warned_lock:
        if key in _warned:
            return
        _warned.add(key)
    warnings.warn(
        f"robot '{robot.name}' has no acceleration / jerk table (table: {sorted(TABLE)}): timing with the "
        f"conservative rule, acceleration {ACCELERATION_RULE[6:]}, jerk {JERK_RULE[6:]} (planner.robot.limits); "
        "give real figures with TimingOptions(acceleration=..., jerk=...)",
        DefaultLimitsWarning,
        stacklevel=4,
    )


def table_entry(robot) -> dict | None:
    """The robot's ``TABLE`` entry: by name, and only when it has one value per joint (a URDF that shares a tabled
    robot's name but not its joints gets the rule)."""
    entry = TABLE.get(robot.name)
    if entry is None or len(entry["acceleration"]) != robot.n:
        return None
    return entry


def joint_limits(robot, acceleration=None, jerk=None) -> JointLimits:
    """The robot's limits: velocity from its URDF (``Robot.velocity_limits``, after ``urdf_velocity``),
    acceleration and jerk given, else from ``TABLE``, else from the rule (one ``DefaultLimitsWarning`` per robot)."""
    n = robot.n
    velocity = np.asarray(robot.velocity_limits, float)
    entry = table_entry(robot)
    sources = {"velocity": getattr(robot, "velocity_source", "urdf")}
    given = {"acceleration": acceleration, "jerk": jerk}
    if entry is not None:
        defaults = {k: np.asarray(entry[k], float) for k in ("acceleration", "jerk")}
        origin = f"table: {entry['source']}"
        rules = {"acceleration": origin, "jerk": origin}
    else:
        defaults = dict(zip(("acceleration", "jerk"), rule_limits(velocity)))
        rules = {"acceleration": ACCELERATION_RULE, "jerk": JERK_RULE}
    values = {}
    for name in ("acceleration", "jerk"):
        if given[name] is None:
            values[name], sources[name] = defaults[name], rules[name]
            if name == "jerk" and entry is None:  # the rule's jerk follows the acceleration in force, given or not
                values[name] = np.minimum(values["acceleration"] * JERK_PER_ACCELERATION, JERK_CAP)
            continue
        try:
            value = np.asarray(given[name], dtype=float)
        except (TypeError, ValueError):
            value = np.full(0, np.nan)
        if value.size not in (1, n) or value.ndim > 1 or not np.all(np.isfinite(value) & (value > 0)):
            raise InputError(f"{name} limits must be 1 or {n} positive numbers (rad/s^k); got {given[name]!r:.80}")
        values[name], sources[name] = np.broadcast_to(value, (n,)).copy(), "given"
    if entry is None and (acceleration is None or jerk is None):
        _warn_once(robot)
    return JointLimits(velocity, values["acceleration"], values["jerk"], sources)
