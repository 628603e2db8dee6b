"""Executable trajectories: limits kept at every sample, continuity, rest at the ends, the exact check on the
curve the robot follows (passing on a planned one, failing on a spline that cuts a corner through an obstacle)."""

import numpy as np
import pytest

import planner
from planner.planning.timing import (
    TimingOptions,
    certification_polyline,
    curve_check,
    spline_path,
    stop_at_waypoints,
    time_trajectory,
)
from planner.planning.verify import PathChecker
from planner.robot.geometry import lever_arms
from planner.robot.limits import joint_limits
from planner.world.obstacle import Obstacle

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
TOL = 1e-6  # relative: every sample within its limit up to rounding


@pytest.fixture(scope="module")
def planned(panda):
    p = planner.load_problems(planner.resources.problems_dir() / "simple.yaml")[1]
    return p, planner.solve(p.start, p.goal, scene=p.scene)


def _within_limits(traj, limits):
    peaks = traj.peaks(limits)
    assert peaks["velocity"] <= 1 + TOL and peaks["acceleration"] <= 1 + TOL and peaks["jerk"] <= 1 + TOL, peaks


def _continuous(traj, limits, rate):
    """Consecutive samples differ by no more than the next derivative's limit allows over one period."""
    dt = np.diff(traj.t)[:, None]
    assert np.all(np.abs(np.diff(traj.q, axis=0)) <= limits.velocity * dt * (1 + 1e-6) + 1e-12)
    assert np.all(np.abs(np.diff(traj.qd, axis=0)) <= limits.acceleration * dt * (1 + 1e-6) + 1e-12)
    assert np.all(np.abs(np.diff(traj.qdd, axis=0)) <= limits.jerk * dt * (1 + 1e-3) + 1e-9)
    assert np.all(dt <= 1.0 / rate + 1e-12)


def test_planned_trajectory_keeps_limits_rests_at_the_ends_and_is_certified(planned, panda):
    p, result = planned
    assert result.success and result.trajectory is not None
    traj, limits = result.trajectory, joint_limits(panda)
    assert traj.kind == "spline" and result.info["trajectory"] == "spline"
    _within_limits(traj, limits)
    _continuous(traj, limits, 100.0)
    assert np.allclose(traj.q[0], p.start) and np.allclose(traj.q[-1], p.goal, atol=1e-9)
    for i in (0, -1):  # at rest at both ends
        assert np.abs(traj.qd[i]).max() < 1e-9 and np.abs(traj.qdd[i]).max() < 1e-6 * limits.acceleration.max()
    assert np.all(np.diff(result.t) >= 0) and result.t[-1] == pytest.approx(traj.duration, rel=1e-6)
    dense = PathChecker(panda, p.scene.obstacles).verify(traj.q)  # the executed samples, judged independently
    assert dense.ok, dense.reason
    waypoints = PathChecker(panda, p.scene.obstacles).verify(result.q)  # and the returned waypoints' polyline
    assert waypoints.ok and len(result.q) > result.info["optimised_waypoints"], waypoints.reason
    stops = stop_at_waypoints(traj.source, limits, 100.0)
    assert traj.duration <= 0.7 * stops.duration  # smoothing pays


def test_stopping_at_every_waypoint_follows_the_polyline_within_limits(panda):
    Q = np.vstack([READY, READY + 0.3, READY + [0.3, -0.2, 0.3, 0.1, 0.3, 0.0, -0.4]])
    limits = joint_limits(panda)
    traj = stop_at_waypoints(Q, limits, 250.0)
    assert traj.kind == "stops" and len(traj.waypoint_times) == len(Q)
    _within_limits(traj, limits)
    for k, t in enumerate(traj.waypoint_times):  # at rest on each waypoint
        i = int(np.argmin(np.abs(traj.t - t)))
        assert np.allclose(traj.q[i], Q[k], atol=1e-4)  # the nearest sample, within 2 ms of rest
    seg = 0  # every sample on the straight segment it belongs to (phase synchronisation)
    for t, q in zip(traj.t, traj.q):
        while seg < len(Q) - 2 and t > traj.waypoint_times[seg + 1]:
            seg += 1
        a, b = Q[seg], Q[seg + 1]
        w = float(np.dot(q - a, b - a) / np.dot(b - a, b - a))
        assert np.linalg.norm(q - (a + w * (b - a))) < 1e-9


def test_certification_polyline_bounds_the_curve(panda):
    Q = np.vstack([READY, READY + 0.4, READY + [0.8, 0.1, 0.0, 0.3, 0.0, 0.0, 0.2], READY + 0.1])
    spline, knots = spline_path(Q)
    s, polyline, bound, joint = certification_polyline(panda, spline, knots, 3e-4)
    assert bound <= 3e-4 and np.all(np.isin(knots, s))
    lever = lever_arms(panda)
    fine = np.linspace(0.0, 1.0, 20001)  # the curve between samples stays within the bound of the chords
    idx = np.clip(np.searchsorted(s, fine) - 1, 0, len(s) - 2)
    w = ((fine - s[idx]) / (s[idx + 1] - s[idx]))[:, None]
    chord = (1 - w) * polyline[idx] + w * polyline[idx + 1]
    assert float(np.max(np.abs(spline(fine) - chord) @ lever)) <= bound * (1 + 1e-9)
    assert np.all(np.abs(spline(fine) - chord) <= joint[idx] * (1 + 1e-9) + 1e-15)


def test_a_spline_cutting_a_corner_through_an_obstacle_fails_and_a_tighter_one_is_taken(panda):
    b = READY + [0.0, 0.8, 0.0, 0.0, 0.0, 0.0, 0.0]
    c = b + [0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    Q = np.vstack([READY, b, c, c - [0.0, 0.8, 0.0, 0.0, 0.0, 0.0, 0.0]])
    spline, _ = spline_path(Q)
    curve = spline(np.linspace(0.0, 1.0, 2001))
    q_over = curve[np.argmax(curve[:, 1])]  # the spline overshoots the shoulder past the corner

    def tip(q):
        T = panda.body_poses(q)[-1]
        return T[:3, :3] @ np.array([0.0, 0.0, 0.1]) + T[:3, 3]

    away = tip(q_over) - tip(0.5 * (b + c))
    pose = np.eye(4)
    pose[:3, 3] = tip(q_over) + 0.01 * away / np.linalg.norm(away)
    checker = PathChecker(panda, [Obstacle("sphere", (0.005,), pose, "corner")])
    dense_polyline = np.vstack([np.linspace(x, y, 300) for x, y in zip(Q[:-1], Q[1:])])
    assert min(checker.clearance(q) for q in dense_polyline) > 0.003  # the waypoints' polyline is clear
    assert min(checker.clearance(q) for q in curve) < 0  # the spline through them is not
    assert checker.verify(Q).ok
    spline, knots = spline_path(Q)
    _, polyline, bound, _ = certification_polyline(panda, spline, knots, 3e-4)
    assert not checker.verify(polyline, margin=bound).ok  # the check fails the spline through the waypoints
    check, curve = curve_check(panda, Q, checker, TimingOptions())
    assert check.ok and curve.blend == "less"  # blending less: the spline through the densified polyline passes
    hugging = curve.spline(np.linspace(0.0, 1.0, 4001))
    assert min(checker.clearance(q) for q in hugging) > 0
    traj = time_trajectory(panda, Q, None, TimingOptions())  # and stopping at every waypoint, the last resort
    assert traj.kind == "stops" and checker.verify(traj.q).ok


def test_timing_options_and_limits_are_checked(panda):
    with pytest.raises(planner.InputError, match="rate"):
        TimingOptions(rate=0.0)
    with pytest.raises(planner.InputError, match="vel_scale"):
        TimingOptions(vel_scale=1.5).limits(panda)
    with pytest.raises(planner.InputError, match="acceleration"):
        joint_limits(panda, acceleration=[1.0, 2.0])
    slow = TimingOptions(vel_scale=0.5, acc_scale=0.5).limits(panda)
    assert np.allclose(slow.velocity, 0.5 * panda.velocity_limits)


STAND_IN_SCRIPT = r"""
import sys, threading, time
import planner.planning.timing as timing
assert "matplotlib" not in sys.modules
toppra = timing._import_toppra()
assert "matplotlib" not in sys.modules and "matplotlib.pyplot" not in sys.modules  # toppra without matplotlib
plt = toppra.algorithm.algorithm.plt  # toppra's stand-in
assert callable(plt.figure) and plt.figure is sys.modules["matplotlib.pyplot"].figure  # the real one, on use
# a thread that meets the stand-ins while toppra imports waits, then gets the real module
for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
    del sys.modules[name]
seen = []
with timing._TOPPRA_LOCK:
    stand_in = timing._Deferred("matplotlib")
    sys.modules["matplotlib"] = stand_in
    other = threading.Thread(target=lambda: seen.append(__import__("matplotlib").get_backend()))
    other.start()
    time.sleep(0.3)
    assert not seen and other.is_alive()  # waiting for the window to close
    del sys.modules["matplotlib"]
other.join(20)
assert seen and isinstance(seen[0], str), seen
print("ok")
"""


def test_toppra_imports_without_matplotlib_and_its_stand_ins_answer_from_it():
    """toppra is imported behind stand-ins for matplotlib (0.45 s of a cold start); toppra's ``plt``, and any
    thread that meets a stand-in while toppra imports, get the real matplotlib."""
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", STAND_IN_SCRIPT], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stdout.strip().endswith("ok"), run.stderr[-2000:]
