"""``PlanResult``: what ``planner.solve`` returns, and how it is written (JSON, CSV, .npz)."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..files import atomic_open
from .timing import Trajectory

STATUSES = (
    "success",
    "invalid_start",
    "invalid_goal",
    "seed_failed",
    "solver_failed",
    "verification_failed",
    "ik_failed",
    "partial",  # a Cartesian path certified only part of the way (``info["fraction"]``)
)


@dataclass
class PlanResult:
    """A plan and its verdict. ``success`` is true only when the exact geometry checked the whole path."""

    success: bool
    status: str  # one of STATUSES
    q: np.ndarray  # (M, n) rad, waypoints from start to goal (empty when planning failed)
    t: np.ndarray  # (M,) s, time from start of each waypoint (velocity limits respected)
    joint_names: list[str]
    min_clearance: float  # m, smallest exact clearance the check evaluated along the path (``Verification``; nan
    # if not checked); the certificate itself holds everywhere between
    cost: float  # eq. 10 cost: sum over steps and bodies of squared body-origin displacement, m^2
    timings: dict[str, float] = field(default_factory=dict)  # s: seed, optimise, verify, total
    message: str = ""  # human-readable detail of the status
    info: dict = field(default_factory=dict)  # counts: checks, solver iterations, source of the path
    trajectory: Trajectory | None = None  # the executed trajectory sampled at the controller rate (``timing``)

    def __post_init__(self):
        if self.status not in STATUSES:
            raise InputError(f"status '{self.status}' is not one of {STATUSES}")

    @classmethod
    def failure(
        cls, status: str, message: str, joint_names: list[str], timings: dict | None = None, info: dict | None = None
    ) -> PlanResult:
        """A result without a path: ``success`` false, no waypoints, clearance and cost not defined."""
        n = len(joint_names)
        return cls(
            success=False,
            status=status,
            q=np.zeros((0, n)),
            t=np.zeros(0),
            joint_names=list(joint_names),
            min_clearance=np.nan,
            cost=np.nan,
            timings=dict(timings or {}),
            message=message,
            info=dict(info or {}),
        )

    def to_dict(self) -> dict:
        """JSON shaped like a ROS trajectory_msgs/JointTrajectory plus the result fields: ``points`` are the
        executed trajectory's samples (positions, velocities, accelerations, time_from_start) when there is one,
        else the waypoints; ``waypoints`` the certified waypoints with the times the trajectory passes them."""
        waypoints = [{"positions": [float(v) for v in q], "time_from_start": float(t)} for q, t in zip(self.q, self.t)]
        traj = self.trajectory
        points = waypoints
        if traj is not None:
            points = [
                {
                    "positions": [float(v) for v in q],
                    "velocities": [float(v) for v in qd],
                    "accelerations": [float(v) for v in qdd],
                    "time_from_start": float(t),
                }
                for t, q, qd, qdd in zip(traj.t, traj.q, traj.qd, traj.qdd)
            ]
        return {
            "joint_names": list(self.joint_names),
            "points": points,
            "waypoints": waypoints,
            "success": bool(self.success),
            "status": self.status,
            "message": self.message,
            "min_clearance": _num(self.min_clearance),
            "cost": _num(self.cost),
            "timings": {k: float(v) for k, v in self.timings.items()},
            "info": self.info,
        }

    def save(self, path: str | Path) -> Path:
        """Write ``.json``, ``.csv`` (t, q1..qn) or ``.npz`` by the file's suffix."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".json", ".csv", ".npz"):
            raise InputError(f"plan file '{path}' must end in .json, .csv or .npz")
        # written beside the target, then renamed over it: a failure never leaves a partial plan file
        with atomic_open(path, "w" if suffix != ".npz" else "wb", newline="" if suffix == ".csv" else None) as f:
            self._write(f, suffix)
        return path

    def _write(self, f, suffix: str) -> None:
        traj = self.trajectory
        if suffix == ".json":  # a key per line, each value compact: CPython's C encoder runs only without indent
            # (indent=1 took 30 ms of a 190 kB plan, a tenth of a cold ``planner plan``)
            items = [f" {json.dumps(key)}: {json.dumps(value)}" for key, value in self.to_dict().items()]
            f.write("{\n" + ",\n".join(items) + "\n}\n")
        elif suffix == ".csv":  # the executed samples (or the waypoints): t, q, qd, qdd per joint
            # first line: a comment with the verdict (readers skip '#' lines: np.loadtxt, pandas comment="#")
            writer = csv.writer(f)
            f.write(
                f"# status: {self.status} success: {str(bool(self.success)).lower()}{writer.dialect.lineterminator}"
            )
            names = self.joint_names
            if traj is None:
                writer.writerow(["t", *names])
                writer.writerows([[float(t), *map(float, q)] for t, q in zip(self.t, self.q)])
                return
            writer.writerow(["t", *names, *[f"{j}_vel" for j in names], *[f"{j}_acc" for j in names]])
            rows = np.column_stack([traj.t, traj.q, traj.qd, traj.qdd])
            writer.writerows([[float(v) for v in row] for row in rows])
        else:
            arrays = (
                {} if traj is None else {"traj_t": traj.t, "traj_q": traj.q, "traj_qd": traj.qd, "traj_qdd": traj.qdd}
            )
            np.savez(
                f,
                q=self.q,
                t=self.t,
                joint_names=np.array(self.joint_names),
                success=self.success,
                status=np.array(self.status),
                min_clearance=self.min_clearance,
                cost=self.cost,
                **arrays,
            )

    @classmethod
    def load(cls, path: str | Path) -> PlanResult:
        """Read a plan written by ``save`` as JSON."""
        data = json.loads(Path(path).read_text())
        waypoints = data.get("waypoints", data["points"])
        q = np.array([p["positions"] for p in waypoints], dtype=float).reshape(-1, len(data["joint_names"]))
        t = np.array([p["time_from_start"] for p in waypoints], dtype=float)
        trajectory = None
        points = data["points"]
        if "waypoints" in data and points and "velocities" in points[0]:  # the executed samples, as written
            ts = np.array([p["time_from_start"] for p in points], dtype=float)
            qs, qds, qdds = (
                np.array([p[k] for p in points], dtype=float) for k in ("positions", "velocities", "accelerations")
            )
            jerk = np.gradient(qdds, ts, axis=0) if len(ts) > 1 else np.zeros_like(qdds)
            kind = data.get("info", {}).get("trajectory", "spline")
            trajectory = Trajectory(ts, qs, qds, qdds, jerk, kind, t.copy())
        return cls(
            success=data["success"],
            status=data["status"],
            q=q,
            t=t,
            joint_names=data["joint_names"],
            min_clearance=_den(data["min_clearance"]),
            cost=_den(data["cost"]),
            timings=data.get("timings", {}),
            message=data.get("message", ""),
            info=data.get("info", {}),
            trajectory=trajectory,
        )


def _num(x: float):
    return None if x is None or not np.isfinite(x) else float(x)


def _den(x):
    return float("nan") if x is None else float(x)


def time_parametrise(q: np.ndarray, velocity_limits: np.ndarray, scale: float = 0.5) -> np.ndarray:
    """(M,) times: each segment takes as long as its slowest joint needs at ``scale`` x its velocity limit."""
    if len(q) == 0:
        return np.zeros(0)
    steps = np.abs(np.diff(q, axis=0)) / (scale * velocity_limits)
    return np.concatenate([[0.0], np.cumsum(steps.max(axis=1))])


def path_cost(robot, q: np.ndarray) -> float:
    """Eq. 10 cost of a path (M, n): sum over consecutive waypoints and bodies of |body origin step|^2."""
    if len(q) < 2:
        return 0.0
    origins = np.array([robot.body_poses(x)[:, :3, 3] for x in q])
    return float(np.sum(np.diff(origins, axis=0) ** 2))
