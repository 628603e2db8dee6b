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

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline, make_interp_spline

from .. import validate
from ..errors import InputError
from ..robot.geometry import lever_arms
from ..robot.limits import JointLimits, joint_limits


@dataclass(frozen=True)
class TimingOptions:
    rate: float = 100.0  # Hz: the controller's sampling rate of the exported trajectory
    vel_scale: float = 1.0  # fractions of the robot's velocity, acceleration and jerk limits
    acc_scale: float = 1.0
    jerk_scale: float = 1.0
    acceleration: tuple[float, ...] | None = None  # rad/s^2 per joint (or one for all); None: the robot's table
    jerk: tuple[float, ...] | None = None  # rad/s^3
    smooth: bool = True  # a certified spline through the waypoints; False: stop at every waypoint
    deviation: float = 3e-4  # m: the most any body point strays from the verified polyline along the curve
    gridpoints: int = 200  # TOPP-RA's discretisation of the path

    def __post_init__(self):
        validate.positive(self.rate, "TimingOptions.rate", "Hz")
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
    """(parameters (P,), polyline (P, n), bound (m)): samples of the spline whose chords stray from it by at most
    ``bound`` <= ``deviation`` metres of body motion; the knots (the waypoints) are among the samples."""
    lever = lever_arms(robot)
    second = np.abs(spline(knots, 2))  # (M, n): |P''| at the knots; linear in between
    params, bound = [knots[:1]], 0.0
    for k in range(len(knots) - 1):
        width = knots[k + 1] - knots[k]
        curvature = float(lever @ np.maximum(second[k], second[k + 1]))  # m per unit s^2
        pieces = max(1, int(np.ceil(width / np.sqrt(8.0 * deviation / curvature)))) if curvature > 0 else 1
        h = width / pieces
        bound = max(bound, h * h / 8.0 * curvature)
        params.append(knots[k] + h * np.arange(1, pieces + 1))
    s = np.concatenate(params)
    s[-1] = 1.0
    return s, spline(s), bound


def time_optimal(spline: CubicSpline, knots: np.ndarray, limits: JointLimits, options: TimingOptions) -> Trajectory:
    """TOPP-RA's time-optimal profile along P under the velocity and acceleration limits, made C2 (a cubic
    s(t)) and uniformly slowed until the samples keep every limit, jerk included."""
    import toppra
    import toppra.algorithm as algorithm
    import toppra.constraint as constraint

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
        traj = _sample(spline, s_of_t, t_grid[-1], scale, options.rate, knots, t_grid, grid)
        peak = traj.peaks(limits)
        k = max(1.0, peak["velocity"], np.sqrt(peak["acceleration"]), np.cbrt(peak["jerk"]))
        if k <= 1.0 + 1e-9:
            break
        scale *= k * 1.001
    traj.info.update({"time_scale": scale, "toppra_duration": float(t_grid[-1])})
    return traj


def _sample(spline, s_of_t, duration, scale, rate, knots, t_grid, grid) -> Trajectory:
    """q(t) = P(s(t / scale)) and its derivatives at ``rate``, the end included."""
    total = duration * scale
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


def curve_check(robot, Q: np.ndarray, checker, options: TimingOptions, resolution: float = 0.01):
    """(Verification, curve) of the spline through Q, checked as executed (``certification_polyline`` verified
    with the deviation bound as margin); curve = (spline, knots, bound). None when Q has no corner to smooth."""
    if not options.smooth or len(Q) <= 2:
        return None
    spline, knots = spline_path(Q)
    _, polyline, bound = certification_polyline(robot, spline, knots, options.deviation)
    return checker.verify(polyline, resolution, every_failure=False, margin=bound), (
        spline,
        knots,
        bound,
        len(polyline),
    )


def time_trajectory(robot, Q: np.ndarray, curve, options: TimingOptions) -> Trajectory:
    """The executed trajectory: time-optimal along the certified spline ``curve`` (from ``curve_check``), or
    with ``curve`` None, resting at every waypoint of the certified polyline Q."""
    limits = options.limits(robot)
    info: dict = {"limits_source": limits.source}
    if curve is not None:
        spline, knots, bound, samples = curve
        traj = time_optimal(spline, knots, limits, options)
        info.update(traj.info, trajectory="spline", deviation_bound_m=float(bound), certified_samples=samples)
    else:
        traj = stop_at_waypoints(Q, limits, options.rate)
        info["trajectory"] = "stops"
    info["duration_s"] = traj.duration
    info.update({f"peak_{k}_ratio": v for k, v in traj.peaks(limits).items()})
    traj.info = info
    return traj
