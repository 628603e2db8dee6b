"""planner.solve: verified success, named failures, the exact check that can fail, plan files."""

import json

import numpy as np
import pytest

import planner
from planner.planning.result import PlanResult
from planner.planning.verify import PathChecker
from planner.resources import problems_dir
from planner.robot.geometry import lever_arms
from planner.world.obstacle import Obstacle
from planner.world.scene import Scene, load_mbm_problem, load_problems, mbm_root

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


@pytest.fixture(scope="module")
def simple():
    return planner.load_problems(problems_dir() / "simple.yaml")


def _independent_check(robot, scene, q, step=0.005):
    """Dense re-check at <= 5 mm of body motion, by another route (primitive SDF of posed mesh vertices)."""
    lever = lever_arms(robot)
    worst = np.inf
    for a, b in zip(q[:-1], q[1:]):
        n = max(1, int(np.ceil(np.abs(b - a) @ lever / step)))
        for s in np.linspace(0, 1, n + 1):
            x = a + s * (b - a)
            assert not robot.in_self_collision(x)
            poses = robot.body_poses(x)
            verts = np.vstack(
                [m.vertices @ T[:3, :3].T + T[:3, 3] for body, T in zip(robot.bodies_info, poses) for m in body.meshes]
            )
            worst = min(worst, scene.signed_distance(verts).min())
    return worst


def test_solve_simple_problems_verified(simple, panda):
    for p in simple[:3]:
        r = planner.solve(p.start, p.goal, robot="panda", scene=p.scene)
        assert r.success and r.status == "success", r.message
        assert np.allclose(r.q[0], p.start) and np.allclose(r.q[-1], p.goal)
        assert r.min_clearance > 0 and np.all(np.diff(r.t) >= 0)
        assert set(r.timings) == {"seed", "optimise", "verify", "timing", "total"}
        # vertices of the meshes never enter an obstacle along the path (an independent, necessary condition)
        assert _independent_check(panda, p.scene, r.q) > 0


def test_solve_with_pointcloud_only(simple):
    p = simple[1]
    cloud = p.scene.pointcloud(800.0, seed=1)
    r = planner.solve(p.start, p.goal, cloud)
    assert r.success, r.message
    assert r.min_clearance > 0


def test_invalid_start_and_goal(simple, panda):
    p = simple[0]
    goal = p.goal.copy()
    goal[3] = panda.upper[3] + 0.02
    assert planner.solve(p.start, goal, scene=p.scene).status == "invalid_goal"
    ball = Obstacle("sphere", (0.1,), _translation(panda.frame_pose(READY)[:3, 3]))
    r = planner.solve(READY, p.goal, scene=Scene([ball]))
    assert r.status == "invalid_start" and not r.success and "obstacle" in r.message


def _translation(p):
    T = np.eye(4)
    T[:3, 3] = p
    return T


def test_mbm_goal_outside_limits_is_invalid_goal():
    root = mbm_root() / "table_under_pick_panda"
    if not root.is_dir():
        pytest.skip("MotionBenchMaker problems not present")
    p = load_mbm_problem(root / "scene0003.yaml", root / "request0003.yaml")
    r = planner.solve(p.start, p.goal, scene=p.scene)
    assert r.status == "invalid_goal" and "outside" in r.message


def test_checker_fails_on_colliding_path(panda):
    """The judge can say no: a straight line through a box fails, the same line beside it passes."""
    a, b = READY.copy(), READY.copy()
    a[0], b[0] = -1.2, 1.2
    tool = panda.frame_pose(READY)[:3, 3]
    box = Obstacle("box", (0.1, 0.1, 0.1), _translation(tool + [0.0, 0.0, 0.0]))
    check = PathChecker(panda, [box]).verify(np.vstack([a, b]))
    # conservative advancement never steps into the box: it stops where clearance can no longer be certified
    assert not check.ok and ("collision" in check.reason or "certify" in check.reason)
    far = Obstacle("box", (0.1, 0.1, 0.1), _translation([0.0, 0.0, 2.0]))
    assert PathChecker(panda, [far]).verify(np.vstack([a, b])).ok
    folded = READY.copy()
    folded[1], folded[3], folded[5] = 1.7, panda.lower[3], 2.0
    check = PathChecker(panda).verify(np.vstack([READY, folded]))
    assert not check.ok and "self-collision" in check.reason


def test_plan_files_round_trip(simple, tmp_path):
    p = simple[0]
    r = planner.solve(p.start, p.goal, scene=p.scene)
    for suffix in (".json", ".csv", ".npz"):
        path = r.save(tmp_path / f"plan{suffix}")
        assert path.stat().st_size > 0
    data = json.loads((tmp_path / "plan.json").read_text())
    assert data["joint_names"][0] == "panda_joint1" and len(data["waypoints"]) == len(r.q)
    assert len(data["points"]) == len(r.trajectory.t)  # the executed samples, as a controller takes them
    assert {"positions", "velocities", "accelerations", "time_from_start"} <= set(data["points"][0])
    assert data["points"][-1]["time_from_start"] == pytest.approx(r.trajectory.duration)
    back = PlanResult.load(tmp_path / "plan.json")
    assert np.allclose(back.q, r.q) and back.success == r.success
    assert np.allclose(back.trajectory.q, r.trajectory.q) and np.allclose(back.trajectory.qdd, r.trajectory.qdd)
    status, header = (tmp_path / "plan.csv").read_text().splitlines()[:2]
    assert status == "# status: success success: true"
    assert header.startswith("t,panda_joint1") and "panda_joint7_acc" in header
    with np.load(tmp_path / "plan.npz", allow_pickle=False) as f:
        assert f["traj_qdd"].shape == r.trajectory.qdd.shape
    with pytest.raises(planner.InputError, match=r"\.json, \.csv or \.npz"):
        r.save(tmp_path / "plan.txt")


def test_solve_bad_input():
    with pytest.raises(planner.InputError, match="start"):
        planner.solve(np.zeros(6), READY)
    with pytest.raises(planner.InputError, match="pointcloud"):
        planner.solve(READY, READY, np.zeros((3, 2)))


def test_waypoints_for_keeps_the_seed_within_the_step_bounds(panda):
    """A long seed gets enough waypoints that its resampled steps start the NLP feasible."""
    from planner.planning.seed import resample
    from planner.planning.solver import waypoints_for
    from planner.planning.trajopt import TrajOptSettings

    settings = TrajOptSettings()
    far = READY + np.array([2.7, 0.6, 0.0, 0.8, 2.0, -0.5, 2.0])
    path = np.vstack([READY, far, READY - np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0])])
    T = waypoints_for(panda, path, settings)
    assert settings.waypoints < T < 80
    Q = resample(path, T)
    assert np.linalg.norm(np.diff(Q, axis=0), axis=1).max() <= settings.step_max
    tool = np.array([panda.frame_pose(q)[:3, 3] for q in Q])
    assert np.linalg.norm(np.diff(tool, axis=0), axis=1).max() <= settings.ee_step_max
    assert waypoints_for(panda, np.vstack([READY, READY + 0.01]), settings) == settings.waypoints


def test_failed_verification_reports_where(panda):
    """The exact check names the failing position in waypoint units: the repair constrains it there."""
    pose = np.eye(4)
    pose[:3, 3] = [0.3, 0.0, 0.5]
    wall = Obstacle("box", (0.05, 2.0, 2.0), pose, "wall")
    checker = PathChecker(panda, [wall])
    a, b = READY.copy(), READY.copy()
    a[0], b[0] = -1.2, 1.2  # sweeps the arm through the wall in front
    check = checker.verify(np.vstack([a, b]))
    assert not check.ok and check.segment == 0
    assert 0.0 < check.position < 1.0


def test_verification_lists_every_failure_and_its_witness(panda):
    """With every_failure the check goes on past the first failing segment (the repair constrains them
    all at once) and names, for each contact with a primitive, the obstacle point nearest the robot."""
    pose = np.eye(4)
    pose[:3, 3] = [0.3, 0.0, 0.5]
    wall = Obstacle("box", (0.05, 2.0, 2.0), pose, "wall")
    checker = PathChecker(panda, [wall])
    a, b = READY.copy(), READY.copy()
    a[0], b[0] = -1.2, 1.2
    path = np.vstack([a, b, a])  # through the wall and back
    first = checker.verify(path)
    every = checker.verify(path, every_failure=True)
    assert first.positions == [first.position] and not every.ok
    assert len(every.positions) == 2 and 0 < every.positions[0] < 1 < every.positions[1] < 2
    assert every.reason == first.reason and len(every.witnesses) == 2
    for (point, index), at in zip(every.witnesses, every.positions):
        assert index == 0
        assert abs(wall.signed_distance(point[None])[0]) < 1e-6  # on the wall's surface
        lo = int(at)
        q = (1 - (at - lo)) * path[lo] + (at - lo) * path[lo + 1]
        assert panda.geometry.distance(q, point[None]).min() < 1e-3  # where the robot touches it


def test_a_chain_of_short_segments_is_judged_as_the_one_segment_it_traces(panda):
    """verify carries what a check certified across short segments (a spline's samples): the chain must fail
    exactly where the straight segment does, and pass where it passes."""
    a, b = READY.copy(), READY + np.array([0.9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    mid = panda.body_poses(0.5 * (a + b))[-1][:3, 3]  # the hand halfway along
    pose = np.eye(4)
    pose[:3, 3] = mid
    blocked = PathChecker(panda, [planner.Obstacle("sphere", (0.03,), pose, "ball")])
    chain = np.linspace(a, b, 400)
    one, many = blocked.verify(np.vstack([a, b])), blocked.verify(chain)
    assert not one.ok and not many.ok
    assert abs(many.position / (len(chain) - 1) - one.position) < 0.05  # found at the same place
    pose[:3, 3] = mid + [0.0, 0.0, 0.5]  # the ball well above the hand's sweep
    free = PathChecker(panda, [planner.Obstacle("sphere", (0.03,), pose, "ball")])
    assert free.verify(np.vstack([a, b])).ok and free.verify(chain).ok
    assert free.verify(chain).checks < 100  # the chain is not checked at each of its 400 vertices


def test_a_goal_in_a_shelf_is_backed_out_before_the_seed(panda):
    """``seed.retreat``: from a goal 4 mm from a shelf, straight back along the tool axis to 2.5 cm of clearance,
    every state valid; a state with room already comes back as it is."""
    from planner.planning.seed import retreat
    from planner.world.scene import load_mbm_family

    p = load_mbm_family(problems_dir() / "motionbenchmaker" / "bookshelf_tall_panda")[0]
    checker = PathChecker(panda, p.scene.obstacles)
    assert checker.clearance(p.goal) < 0.005
    path = retreat(panda, p.goal, checker.seed_valid, checker.clear_by)
    assert np.array_equal(path[0], p.goal) and len(path) > 2
    assert checker.clearance(path[-1]) >= 0.025 and all(checker.seed_valid(q) for q in path)
    assert np.max(np.abs(np.diff(path, axis=0))) < 0.05  # small steps (3 mm of tool motion each)
    free = retreat(panda, path[-1], checker.seed_valid, checker.clear_by)
    assert free.shape == (1, panda.n)


def test_a_goal_in_a_shelf_is_planned_to_from_its_way_out(panda):
    """With ``retreat_first`` the seed runs to the goal's retreat and then along it (RRTConnect into the bay spent
    its whole quick budget first); without it, the endpoints themselves first. Both exact-verified."""
    from planner.world.scene import load_mbm_family

    p = load_mbm_family(problems_dir() / "motionbenchmaker" / "bookshelf_tall_panda")[0]
    first = planner.solve(p.start, p.goal, robot=p.robot, scene=p.scene)
    assert first.success and first.info.get("seed_from_retreat")
    direct = planner.solve(
        p.start, p.goal, robot=p.robot, scene=p.scene, options=planner.PlanOptions(retreat_first=False)
    )
    assert direct.success and not direct.info.get("seed_from_retreat")
    assert first.timings["seed"] < direct.timings["seed"]


def test_a_retreat_holds_the_tool_orientation_out_of_a_deep_bay(panda):
    """bookshelf_small 0005: the goal's hand sits 6 mm inside a bay; turning while backing out (a position-only
    retreat) met a wall within 6 steps on every axis, and RRTConnect then took seconds. Held upright it gets out."""
    from planner.planning.seed import retreat
    from planner.world.scene import load_mbm_family

    p = load_mbm_family(problems_dir() / "motionbenchmaker" / "bookshelf_small_panda")[4]
    checker = PathChecker(panda, p.scene.obstacles)
    assert checker.clearance(p.goal) < 0.007
    path = retreat(panda, p.goal, checker.seed_valid, checker.clear_by)
    assert len(path) > 2 and checker.clearance(path[-1]) >= 0.025 and all(checker.seed_valid(q) for q in path)
    import pinocchio as pin

    R0 = panda.frame_pose(path[0])[:3, :3]  # the tool frame's
    turned = max(np.linalg.norm(pin.log3(R0.T @ panda.frame_pose(q)[:3, :3])) for q in path)
    assert turned < np.radians(2.0)  # the hand backs out without turning (a position-only retreat: 4 degrees)


def test_min_clearance_is_an_exact_value_on_the_path(panda):
    p = load_problems(problems_dir() / "complex.yaml")[0]
    result = planner.solve(p.start, p.goal, robot=p.robot, scene=p.scene)
    ends = min(p.scene.clearance(panda, p.start), p.scene.clearance(panda, p.goal))
    assert result.success and result.min_clearance <= ends + 1e-9
    assert result.min_clearance > 0.5 * ends  # not a bound decayed along a chain of segments


def test_a_retreat_that_gets_half_the_room_is_taken(panda):
    """bookshelf_small 0009: no tool axis backs the goal out to 2.5 cm of room, -x gets past half of it: that
    partial retreat comes back (the planner seeds from its end) rather than none."""
    from planner.planning.seed import retreat
    from planner.world.scene import load_mbm_family

    p = load_mbm_family(problems_dir() / "motionbenchmaker" / "bookshelf_small_panda")[8]
    checker = PathChecker(panda, p.scene.obstacles)
    assert not checker.clear_by(p.goal, 0.0125)
    path = retreat(panda, p.goal, checker.seed_valid, checker.clear_by)
    assert len(path) > 2 and all(checker.seed_valid(q) for q in path)
    assert checker.clear_by(path[-1], 0.0125) and not checker.clear_by(path[-1], 0.025)


def test_a_repair_that_fails_again_in_the_same_place_is_abandoned():
    """A re-solve that fails within half a waypoint of the last failure and no clearer is stuck (a new seed
    follows); one that fails elsewhere, gets clearer, or fails on a self-collision goes on repairing."""
    from planner.planning.solver import _stuck
    from planner.planning.verify import Verification

    def failed(position, clearance, self_collision=False):
        return Verification(
            False, clearance, 1, 1, position=position, positions=[position], self_collision=self_collision
        )

    before = failed(47.23, 8.4e-5)
    assert _stuck(before, failed(47.25, 7.9e-5))
    assert not _stuck(before, failed(47.9, 7.9e-5))  # elsewhere
    assert not _stuck(before, failed(47.25, 3e-4))  # clearer by more than 0.1 mm
    assert not _stuck(before, failed(47.25, 7.9e-5, self_collision=True))
    assert _stuck(Verification(False, 7e-5, 1, 1, position=29.5, positions=[29.5, 32.17]), failed(32.21, 6e-5))


def test_seed_range_settings_reject_non_positive_values():
    """RRTConnect's range (``SeedSettings.range``, ``PlanOptions.restart_range``): a length in rad or None."""
    from planner.planning.seed import SeedSettings

    assert SeedSettings(range=None).range is None and planner.PlanOptions(restart_range=None).restart_range is None
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(planner.InputError, match="range"):
            SeedSettings(range=bad)
        with pytest.raises(planner.InputError, match="restart_range"):
            planner.PlanOptions(restart_range=bad)
