"""Joint velocity, acceleration and jerk limits per robot: velocity from the URDF, the rest from a table.

- panda: acceleration 15, 7.5, 10, 12.5, 15, 20, 20 rad/s^2; jerk 7500, 3750, 5000, 6250, 7500, 10000, 10000
  rad/s^3 (Franka Control Interface, "Robot and interface specifications", joint space limits).
- ur5: acceleration 3.14 rad/s^2 and jerk 100 rad/s^3 for every joint: this project's conservative choice
  (Universal Robots publish joint speeds but no per-joint acceleration or jerk limits).
- xarm7: the UR5's conservative choice (3.14 rad/s^2, 100 rad/s^3), for the same reason.

The URDF velocities are the manufacturers' (Panda: 2.175 / 2.61 rad/s). A user with other figures passes
them (``TimingOptions.acceleration`` / ``.jerk``), or scales the table (``vel_scale``, ``acc_scale``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, RobotError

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


@dataclass(frozen=True)
class JointLimits:
    """Symmetric limits per joint: |qd| <= velocity, |qdd| <= acceleration, |qddd| <= jerk (rad, s)."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    source: str = ""

    def scaled(self, velocity: float = 1.0, acceleration: float = 1.0, jerk: float = 1.0) -> JointLimits:
        """The limits times the given fractions (each in (0, 1]: a robot runs below its limits, never above)."""
        for name, value in (("vel_scale", velocity), ("acc_scale", acceleration), ("jerk_scale", jerk)):
            if not (np.isfinite(value) and 0 < value <= 1):
                raise InputError(f"{name} must be in (0, 1]; got {value}")
        return JointLimits(self.velocity * velocity, self.acceleration * acceleration, self.jerk * jerk, self.source)


def joint_limits(robot, acceleration=None, jerk=None) -> JointLimits:
    """The robot's limits: velocity from its URDF, acceleration and jerk given or from ``TABLE``."""
    n = robot.n
    entry = TABLE.get(robot.name, {})
    given = {"acceleration": acceleration, "jerk": jerk}
    values = {}
    for name in ("acceleration", "jerk"):
        value = given[name] if given[name] is not None else entry.get(name)
        if value is None:
            raise RobotError(
                f"no {name} limits for robot '{robot.name}' (table: {sorted(TABLE)}); give them, one per joint"
                f" (TimingOptions.{name})"
            )
        value = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy() if np.size(value) in (1, n) else None
        if value is None or not np.all(np.isfinite(value) & (value > 0)):
            raise InputError(f"{name} limits must be {n} positive numbers (rad/s^k); got {given[name] or entry[name]}")
        values[name] = value
    source = entry.get("source", "") if acceleration is None and jerk is None else "given"
    return JointLimits(np.asarray(robot.velocity_limits, float), values["acceleration"], values["jerk"], source)
