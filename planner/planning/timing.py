"""Executable trajectories: a smooth curve through the certified waypoints, certified itself, timed optimally.

The waypoints become a cubic spline P(s) in joint space (s in [0, 1] by chord length). The exact check
runs on the curve the robot will follow: P is sampled into a polyline fine enough that no body point of the
robot strays more than ``deviation`` metres from it between samples, and the polyline is verified with that
margin added to every clearance it must keep. On a cubic piece P'' is linear, so over a sub-interval of width
h the chord's joint error is at most h^2 / 8 max|P''_j| (at its ends), and a joint error e moves no body point
by more than sum_j lever_j e_j (``lever_arms``).

Time: TOPP-RA (toppra) gives the time-optimal speed profile sd(s) under the velocity and acceleration limits;
s(t) is a quintic through it, at rest at both ends, so q(t) = P(s(t)) stays exactly on the certified curve
with continuous acceleration; a uniform time scaling then brings the sampled velocity, acceleration and jerk within the
limits (toppra limits no jerk). When the curve fails the exact check the robot stops at every waypoint
instead: each segment a straight, jerk-limited rest-to-rest motion (ruckig, phase-synchronised), which is the
certified polyline itself.
"""

from __future__ import annotations

import importlib
import numbers
import sys
import threading
import types
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline, make_interp_spline

from .. import validate
from ..errors import InputError
from ..robot.geometry import lever_arms
from ..robot.limits import JointLimits, joint_limits
from .verify import Verification

MAX_RATE = 10_000.0  # Hz: arm controllers run at 0.1-1 kHz (Franka 1 kHz, UR 500 Hz); more is a typo
MIN_SCALE = 1e-3  # of the limits: slower still, a 3 s motion would take an hour
MAX_SAMPLES = 2_000_000  # per exported trajectory (7 joints x 4 arrays: 450 MB); past it, an input error


@dataclass(frozen=True)
class TimingOptions:
    rate: float = 100.0  # Hz: the controller's sampling rate of the exported trajectory
    vel_scale: float = 1.0  # fractions of the robot's velocity, acceleration and jerk limits
    acc_scale: float = 1.0
    jerk_scale: float = 1.0
    acceleration: tuple[float, ...] | None = None  # rad/s^2 per joint (or one for all); None: table, else the rule
    jerk: tuple[float, ...] | None = None  # rad/s^3 (``planner.robot.limits``)
    smooth: bool = True  # a certified spline through the waypoints; False: stop at every waypoint
    deviation: float = 3e-4  # m: the most any body point strays from the verified polyline along the curve
    gridpoints: int = 200  # TOPP-RA's discretisation of the path

    def __post_init__(self):
        validate.positive(self.rate, "TimingOptions.rate", "Hz")
        if self.rate > MAX_RATE:
            raise InputError(f"TimingOptions.rate must be at most {MAX_RATE:.0f} Hz; got {self.rate}")
        for name in ("vel_scale", "acc_scale", "jerk_scale"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not MIN_SCALE <= value <= 1:
                raise InputError(
                    f"TimingOptions.{name} must be in [{MIN_SCALE}, 1] (a fraction of the limits); got {value!r}"
                )
        validate.positive(self.deviation, "TimingOptions.deviation", "m")
        if not (isinstance(self.gridpoints, int) and self.gridpoints >= 10):
            raise InputError(f"TimingOptions.gridpoints must be an integer >= 10; got {self.gridpoints!r}")

    def limits(self, robot) -> JointLimits:
        return joint_limits(robot, self.acceleration, self.jerk).scaled(self.vel_scale, self.acc_scale, self.jerk_scale)


@dataclass
class Trajectory:
    """The trajectory sampled at ``rate``: times (S,) s from the start, positions, velocities, accelerations
    and jerks (S, n); ``kind``: "spline" (certified curve, time-optimal) or "stops" (rest at every waypoint)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qddd: np.ndarray
    kind: str
    waypoint_times: np.ndarray  # (M,) s: when it passes each waypoint
    info: dict = field(default_factory=dict)
    source: np.ndarray | None = None  # (W, n) the waypoints it was made from (the NLP's), kept for comparisons

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0

    def peaks(self, limits: JointLimits) -> dict[str, float]:
        """max over samples and joints of |v| / v_max, |a| / a_max, |j| / j_max."""
        return {
            "velocity": float(np.max(np.abs(self.qd) / limits.velocity, initial=0.0)),
            "acceleration": float(np.max(np.abs(self.qdd) / limits.acceleration, initial=0.0)),
            "jerk": float(np.max(np.abs(self.qddd) / limits.jerk, initial=0.0)),
        }


def spline_path(Q: np.ndarray) -> tuple[CubicSpline, np.ndarray]:
    """The cubic spline P(s) through the waypoints Q (M, n), s by normalised chord length, and its knots (M,).
    Natural ends (P'' = 0): no overshoot forced at the endpoints."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Q, axis=0), axis=1))])
    knots = arc / arc[-1]
    return CubicSpline(knots, Q, bc_type="natural"), knots


def certification_polyline(robot, spline: CubicSpline, knots: np.ndarray, deviation: float):
    """(parameters (P,), polyline (P, n), bound (m), joint bounds (P - 1, n) rad): samples of the spline whose
    chords stray from it by at most ``bound`` <= ``deviation`` metres of body motion, and on chord i by at most
    joint bounds[i] per joint; the knots (the waypoints) are among the samples.

    On a sub-interval of width h the chord's error is at most h^2 / 8 max|P''|, and P'' is linear on each cubic
    piece, so its largest magnitude there is at one of the sub-interval's ends."""
    lever = lever_arms(robot)
    second = np.abs(spline(knots, 2))  # (M, n): |P''| at the knots; linear in between
    params = [knots[:1]]
    for k in range(len(knots) - 1):
        width = knots[k + 1] - knots[k]
        curvature = float(lever @ np.maximum(second[k], second[k + 1]))  # m per unit s^2
        pieces = max(1, int(np.ceil(width / np.sqrt(8.0 * deviation / curvature)))) if curvature > 0 else 1
        params.append(knots[k] + (width / pieces) * np.arange(1, pieces + 1))
    s = np.concatenate(params)
    s[-1] = 1.0
    at = np.abs(spline(s, 2))  # (P, n)
    h = np.diff(s)[:, None]
    joint = h * h / 8.0 * np.maximum(at[:-1], at[1:])  # (P - 1, n)
    return s, spline(s), float(np.max(joint @ lever, initial=0.0)), joint


class _Deferred(types.ModuleType):
    """Stands in for ``matplotlib`` and ``matplotlib.pyplot`` while toppra is imported (``_import_toppra``):
    toppra imports pyplot at the top of two modules for plotting helpers the planner never calls, 0.45 s of a
    cold ``planner plan`` (measured). Any other attribute waits for that import to end, then comes from the real
    module, so a thread that met a stand-in, or toppra's own ``plt``, still gets matplotlib."""

    def __getattr__(self, name: str):
        if _TOPPRA_OWNER[0] == threading.get_ident():
            raise AttributeError(name)  # toppra's import itself asks: the stand-in has no more to give
        with _TOPPRA_LOCK:  # the stand-ins are gone once it is free
            pass
        return getattr(importlib.import_module(self.__name__), name)


_TOPPRA_LOCK = threading.Lock()
_TOPPRA_OWNER: list[int | None] = [None]  # the thread importing toppra behind the stand-ins


def _import_toppra():
    """``toppra``, imported without matplotlib (unless something imported matplotlib already)."""
    if "toppra.algorithm" in sys.modules:
        import toppra

        return toppra
    with _TOPPRA_LOCK:
        stubs = {}
        if "matplotlib" not in sys.modules:
            pyplot, package = _Deferred("matplotlib.pyplot"), _Deferred("matplotlib")
            package.pyplot = pyplot  # what ``import matplotlib.pyplot as plt`` reads
            stubs = {"matplotlib": package, "matplotlib.pyplot": pyplot}
        _TOPPRA_OWNER[0] = threading.get_ident()
        sys.modules.update(stubs)
        try:
            import toppra
            import toppra.algorithm
            import toppra.constraint
        finally:
            for name, stub in stubs.items():  # the real matplotlib imports normally from here on
                if sys.modules.get(name) is stub:
                    del sys.modules[name]
            _TOPPRA_OWNER[0] = None
        return toppra


def time_optimal(
    spline: CubicSpline, knots: np.ndarray, limits: JointLimits, options: TimingOptions, at: np.ndarray | None = None
) -> Trajectory:
    """TOPP-RA's time-optimal profile along P under the velocity and acceleration limits, made C2 (a cubic
    s(t)) and uniformly slowed until the samples keep every limit, jerk included."""
    toppra = _import_toppra()
    algorithm, constraint = toppra.algorithm, toppra.constraint

    path = toppra.SplineInterpolator(knots, spline(knots), bc_type="natural")
    vel = constraint.JointVelocityConstraint(np.column_stack([-limits.velocity, limits.velocity]))
    acc = constraint.JointAccelerationConstraint(np.column_stack([-limits.acceleration, limits.acceleration]))
    instance = algorithm.TOPPRA([vel, acc], path, gridpoints=np.linspace(0.0, 1.0, options.gridpoints))
    instance.compute_parameterization(0.0, 0.0)  # at rest at both ends
    data = instance.problem_data
    if data.return_code != algorithm.ParameterizationReturnCode.Ok:
        raise RuntimeError(f"TOPP-RA found no feasible speed profile ({data.return_code})")
    grid, sd = np.asarray(data.gridpoints, float), np.maximum(np.asarray(data.sd_vec, float), 0.0)
    mean = 0.5 * (sd[1:] + sd[:-1])
    t_grid = np.concatenate([[0.0], np.cumsum(np.diff(grid) / np.maximum(mean, 1e-9))])
    # s(t): a quintic through the profile, at rest at both ends (speed and acceleration zero: no jerk impulse)
    s_of_t = make_interp_spline(t_grid, grid, k=5, bc_type=([(1, 0.0), (2, 0.0)], [(1, 0.0), (2, 0.0)]))
    scale = 1.0
    for _ in range(8):  # slow down uniformly until the sampled trajectory keeps every limit
        traj = _sample(spline, s_of_t, t_grid[-1], scale, options.rate, knots if at is None else at, t_grid, grid)
        peak = traj.peaks(limits)
        k = max(1.0, peak["velocity"], np.sqrt(peak["acceleration"]), np.cbrt(peak["jerk"]))
        if k <= 1.0 + 1e-9:
            break
        scale *= k * 1.001
    traj.info.update({"time_scale": scale, "toppra_duration": float(t_grid[-1])})
    return traj


def _check_samples(duration: float, rate: float) -> None:
    """An ``InputError`` when the trajectory at ``rate`` would hold more than ``MAX_SAMPLES`` samples."""
    if not duration * rate < MAX_SAMPLES:
        raise InputError(
            f"the timed trajectory lasts {duration:.4g} s: at {rate:.4g} Hz that is more than {MAX_SAMPLES:,} samples; "
            "lower the rate or raise the velocity and acceleration scales"
        )


def _sample(spline, s_of_t, duration, scale, rate, knots, t_grid, grid) -> Trajectory:
    """q(t) = P(s(t / scale)) and its derivatives at ``rate``, the end included."""
    total = duration * scale
    _check_samples(total, rate)
    t = np.arange(0.0, total, 1.0 / rate)
    t = np.append(t, total) if len(t) == 0 or t[-1] < total - 1e-12 else t
    u = t / scale
    s = np.clip(s_of_t(u), 0.0, 1.0)
    sd, sdd, sddd = (s_of_t(u, nu=k) / scale**k for k in (1, 2, 3))
    P1, P2, P3 = spline(s, 1), spline(s, 2), spline(s, 3)
    q = spline(s)
    qd = P1 * sd[:, None]
    qdd = P2 * (sd**2)[:, None] + P1 * sdd[:, None]
    qddd = P3 * (sd**3)[:, None] + 3.0 * P2 * (sd * sdd)[:, None] + P1 * sddd[:, None]
    waypoint_times = np.interp(knots, grid, t_grid) * scale
    return Trajectory(t, q, qd, qdd, qddd, "spline", waypoint_times)


def stop_at_waypoints(Q: np.ndarray, limits: JointLimits, rate: float) -> Trajectory:
    """Rest at every waypoint: each segment a straight, time-optimal, jerk-limited rest-to-rest motion.

    On segment a -> b the robot is at a + lam (b - a), lam from 0 to 1, so joint j's velocity, acceleration and
    jerk are those of lam times |b_j - a_j|: lam's binding limits are the smallest limit_j / |b_j - a_j|, and
    ruckig gives lam's time-optimal one-dimensional profile (the straight segment exactly)."""
    from ruckig import InputParameter, Result, Ruckig
    from ruckig import Trajectory as RuckigTrajectory

    otg, inp = Ruckig(1), InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [1.0]
    pieces, starts, t0 = [], [0.0], 0.0
    for qa, qb in zip(Q[:-1], Q[1:]):
        d = np.abs(qb - qa)
        moving = d > 0
        traj = None
        if moving.any():
            inp.max_velocity = [float(np.min(limits.velocity[moving] / d[moving]))]
            inp.max_acceleration = [float(np.min(limits.acceleration[moving] / d[moving]))]
            inp.max_jerk = [float(np.min(limits.jerk[moving] / d[moving]))]
            traj = RuckigTrajectory(1)
            if otg.calculate(inp, traj) not in (Result.Working, Result.Finished):
                raise RuntimeError(f"ruckig found no rest-to-rest motion from waypoint {len(pieces)} to the next")
            t0 += traj.duration
        pieces.append((starts[-1], traj))
        starts.append(t0)
    _check_samples(t0, rate)
    t = np.append(np.arange(0.0, t0, 1.0 / rate), t0)
    n = Q.shape[1]
    q, qd, qdd, qddd = (np.zeros((len(t), n)) for _ in range(4))
    index = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(pieces) - 1)
    for i, ti in enumerate(t):
        start, traj = pieces[index[i]]
        a, d = Q[index[i]], Q[index[i] + 1] - Q[index[i]]
        if traj is None:
            q[i] = a
            continue
        (lam,), (lam_d,), (lam_dd,) = traj.at_time(min(ti - start, traj.duration))
        q[i], qd[i], qdd[i] = a + lam * d, lam_d * d, lam_dd * d
    if len(t) > 1:  # ruckig keeps the jerk within its limit by construction; the samples' jerk by differences
        qddd = np.gradient(qdd, t, axis=0)
    return Trajectory(t, q, qd, qdd, qddd, "stops", np.asarray(starts))


LIMIT_INSET = 0.005  # rad: interior waypoints on a joint limit are moved this far in before the spline


@dataclass(frozen=True)
class Curve:
    """A spline the exact check certified as executed: P(s), its knots, the body bound (m) its certification
    polyline was verified with, that polyline's parameters (P,) and vertices (P, n), and how much it blends."""

    spline: CubicSpline
    knots: np.ndarray
    bound: float
    s: np.ndarray
    polyline: np.ndarray
    blend: str  # "waypoints" or "less"


def curve_check(
    robot, Q: np.ndarray, checker, options: TimingOptions, polyline_ok=None
) -> tuple[Verification, Curve | None] | None:
    """(Verification, ``Curve`` or None) of a spline through Q checked as executed (``certification_polyline``
    inside the joint limits by its per-joint bound, verified with the body bound as margin); the curve is None
    when no spline passed. Blend: "waypoints" (through Q's waypoints) or, when that one fails, "less" (through Q
    with two more points on every segment: the curve hugs the polyline, bending only near its corners).
    ``polyline_ok()``, if given, is asked before "less": when the polyline Q itself fails, a curve hugging it
    is not tried (a failing round of the optimiser pays one curve check, not two).
    Interior waypoints on a joint limit are moved ``LIMIT_INSET`` inside it (the spline would cross the limit
    there); the curve is certified as it is, so this changes nothing the check has not seen. None when Q has
    no corner to smooth."""
    if not options.smooth or len(Q) <= 2:
        return None
    inner = Q.copy()
    inner[1:-1] = np.clip(Q[1:-1], robot.limit_lower + LIMIT_INSET, robot.limit_upper - LIMIT_INSET)
    check = None
    for blend, knots_q in (("waypoints", inner), ("less", _densify(inner, 3))):
        if blend == "less" and polyline_ok is not None and not polyline_ok():
            break
        spline, knots = spline_path(knots_q)
        s, polyline, bound, joint = certification_polyline(robot, spline, knots, options.deviation)
        if not _within_limits(robot, spline, s, polyline, joint):
            check = Verification(False, np.nan, 0, 0, reason=f"the spline ({blend}) leaves the joint limits")
            continue
        check = checker.verify(polyline, every_failure=False, margin=bound)
        if check.ok:
            return check, Curve(spline, knots, bound, s, polyline, blend)
    return check, None


def chord_bounds(curve: Curve) -> np.ndarray:
    """(P - 1, n) rad: how far the curve strays per joint from each chord of its certification polyline
    (``certification_polyline``'s joint bounds, for checks of other quantities along the executed curve)."""
    at = np.abs(curve.spline(curve.s, 2))
    h = np.diff(curve.s)[:, None]
    return h * h / 8.0 * np.maximum(at[:-1], at[1:])


def _within_limits(robot, spline: CubicSpline, s: np.ndarray, polyline: np.ndarray, joint: np.ndarray) -> bool:
    """The whole curve within the joint limits: each chord's range widened by its bound, and where that is not
    enough (a waypoint on a limit), the cubic's exact extremes on that chord (roots of its derivative)."""
    low = np.minimum(polyline[:-1], polyline[1:]) - joint
    high = np.maximum(polyline[:-1], polyline[1:]) + joint
    for i, j in np.argwhere((low < robot.limit_lower) | (high > robot.limit_upper)):
        k = min(int(np.searchsorted(spline.x, s[i], side="right")) - 1, len(spline.x) - 2)
        c3, c2, c1, c0 = spline.c[:, k, j]  # P_j = c3 u^3 + c2 u^2 + c1 u + c0, u = s - x_k
        a, b = s[i] - spline.x[k], s[i + 1] - spline.x[k]
        u = np.array([a, b, *[r.real for r in np.roots([3 * c3, 2 * c2, c1]) if abs(r.imag) < 1e-12]])
        u = u[(u >= a) & (u <= b)]
        values = ((c3 * u + c2) * u + c1) * u + c0
        if values.min() < robot.limit_lower[j] - 1e-12 or values.max() > robot.limit_upper[j] + 1e-12:
            return False
    return True


def _densify(Q: np.ndarray, parts: int) -> np.ndarray:
    """Q with each segment split into ``parts`` equal steps (the same polyline, more waypoints)."""
    w = np.arange(parts) / parts
    inner = [(1 - wi) * a + wi * b for a, b in zip(Q[:-1], Q[1:]) for wi in w]
    return np.vstack([*inner, Q[-1]])


def time_trajectory(robot, Q: np.ndarray, curve: Curve | None, options: TimingOptions) -> Trajectory:
    """The executed trajectory: time-optimal along the certified spline ``curve`` (from ``curve_check``), or
    with ``curve`` None, resting at every waypoint of the certified polyline Q."""
    limits = options.limits(robot)
    info: dict = {"limits": dict(limits.sources)}  # where each limit came from: "urdf", "table: ...", "rule: ..."
    if curve is not None:
        traj = time_optimal(curve.spline, curve.knots, limits, options, at=curve.s)  # times at the certified samples
        info.update(
            traj.info,
            trajectory="spline",
            blend=curve.blend,
            deviation_bound_m=float(curve.bound),
            certified_samples=len(curve.polyline),
        )
    else:
        traj = stop_at_waypoints(Q, limits, options.rate)
        info["trajectory"] = "stops"
    info["duration_s"] = traj.duration
    traj.source = np.asarray(Q)
    info.update({f"peak_{k}_ratio": v for k, v in traj.peaks(limits).items()})
    traj.info = info
    return traj
