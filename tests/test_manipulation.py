"""Manipulation: held objects, task constraints, straight moves; each check is one that can fail."""

import casadi as ca
import numpy as np
import pytest

import planner
from planner.planning.cartesian import CartesianSettings, certify_line, track
from planner.planning.constraints import Line, Orientation, PositionBox, check_path, tool_levers
from planner.planning.held import HeldBodies
from planner.planning.rows import TrajectoryRows
from planner.planning.solver import holding
from planner.planning.verify import PathChecker
from planner.robot.held import held_pairs
from planner.world.obstacle import Obstacle
from planner.world.scene import Scene

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def _box(model, size=(0.05, 0.05, 0.12), below=0.08):
    """A box held under the tool point: ``below`` m further along the tool z."""
    arm = model.robot
    T_link_tool = np.linalg.inv(arm.frame_pose(READY, "panda_hand")) @ arm.frame_pose(READY)
    T = T_link_tool.copy()
    T[:3, 3] += T[:3, 2] * below
    return planner.Attached(("box", size), "panda_hand", T, name="box")


@pytest.fixture(scope="module")
def model():
    return planner.load_model("panda")


def test_attached_bad_input_names_what_was_given(tmp_path, panda):
    with pytest.raises(planner.InputError, match="positive"):
        planner.Attached(("box", (0.05, -0.01, 0.1)))
    with pytest.raises(planner.InputError, match="not found"):
        planner.Attached(str(tmp_path / "missing.stl"))
    bad = tmp_path / "bad.stl"
    bad.write_text("not a mesh")
    with pytest.raises(planner.InputError, match=r"bad\.stl"):
        planner.Attached(str(bad))
    with pytest.raises(planner.InputError, match="rigid"):
        planner.Attached(("sphere", 0.03), T_link_object=np.diag([2.0, 1, 1, 1]))
    with pytest.raises(planner.InputError, match="one of the robot's bodies"):
        holding(panda, (planner.Attached(("sphere", 0.03), link="panda_link99"),))
    with pytest.raises(planner.InputError, match=r"\.stl"):
        planner.Attached(str(tmp_path / "cup.xyz"))


def test_held_object_is_checked_against_the_arm_except_its_allowed_bodies(model):
    rob = holding(model.robot, (_box(model),))
    pairs = {(rob.geometry_body[a], rob.geometry_body[b]) for a, b in held_pairs(rob)}
    bodies = {a for a, _ in pairs}
    assert "panda_hand" not in bodies and "panda_link5" in bodies and "panda_link0" in bodies
    assert rob.geometry.num_self_pairs == model.robot.geometry.num_self_pairs + len(held_pairs(rob))


def test_a_held_box_that_would_hit_a_shelf_fails_the_path_that_passes_without_it(model):
    arm = model.robot
    pose = np.eye(4)
    pose[:3, 3] = arm.frame_pose(READY)[:3, 3] + [0.0, 0.0, -0.135]  # under the tool: the box reaches it, the arm not
    shelf = Obstacle("box", (0.25, 0.06, 0.02), pose, name="shelf")  # narrow: only the middle of the swing meets it
    a, b = READY.copy(), READY.copy()
    a[0], b[0] = -0.3, 0.3
    path = np.vstack([a, b])
    assert PathChecker(arm, [shelf]).verify(path).ok
    held = holding(arm, (_box(model),))
    assert PathChecker(held, [shelf]).clearance(a) > 0 and PathChecker(held, [shelf]).clearance(b) > 0
    assert PathChecker(held, [shelf]).clearance(0.5 * (a + b)) < 0  # the box is in the shelf half way
    assert not PathChecker(held, [shelf]).verify(path).ok
    # the planner, told about the box, goes around it: the executed path keeps the box clear by the exact check
    result = planner.solve(a, b, scene=[shelf], attached=[_box(model)], robot=model)
    assert result.success, result.message
    assert PathChecker(held, [shelf]).verify(result.trajectory.q).ok
    blind = planner.solve(a, b, scene=[shelf], robot=model)  # the arm alone: the straight swing, through the box
    assert blind.success and not PathChecker(held, [shelf]).verify(blind.trajectory.q).ok


def test_invalid_start_names_the_touching_pair(model):
    arm = model.robot
    tool = arm.frame_pose(READY)[:3, 3]
    pose = np.eye(4)
    pose[:3, 3] = tool + [0.0, 0.0, -0.12]
    block = Obstacle("box", (0.3, 0.3, 0.02), pose, name="board")
    goal = READY + 0.3
    r = planner.solve(READY, goal, scene=[block], attached=[_box(model)], robot=model)
    assert r.status == "invalid_start" and "box touches obstacle board" in r.message


def test_held_rows_jacobian_against_finite_differences(model):
    arm = model.robot
    held = HeldBodies(model, holding(arm, (_box(model),)))
    rng = np.random.default_rng(3)
    tool = arm.frame_pose(READY)[:3, 3]
    cloud = tool + rng.uniform(-0.2, 0.2, (40, 3))
    T = 5
    start, goal = READY, READY + 0.2
    taus = np.array([1.0, 1.5, 2.0, 2.5, 3.0])
    K = arm.K
    entries = [(i, K, np.arange(40)) for i in range(len(taus))]  # the box against every point
    entries += [(i, held.code(0, 5), np.arange(0, 160, 7)) for i in range(len(taus))]  # its samples against link5
    rows = TrajectoryRows(model, start, goal, T, taus, entries, cloud, temperature=0.001, held=held)
    X = np.linspace(start, goal, T)[1:-1].ravel() + rng.normal(0, 0.05, 3 * arm.n)
    g, values = rows.evaluate(X)
    J = np.asarray(ca.DM(rows.sparsity, values))
    fd = np.zeros_like(J)
    for j in range(len(X)):
        e = np.zeros_like(X)
        e[j] = 1e-6
        fd[:, j] = (rows.evaluate(X + e)[0] - rows.evaluate(X - e)[0]) / 2e-6
    assert np.allclose(J, fd, atol=1e-4, rtol=1e-3), np.abs(J - fd).max()
    # the object's own distance rows are its exact signed distance (the soft minimum sits just below the minimum)
    configs = rows.configurations(X)
    poses = holding(arm, (_box(model),)).batch_kinematics(configs)[0]
    Tb = poses[0, K]
    exact = Obstacle("box", (0.05, 0.05, 0.12), Tb).signed_distance(cloud).min()
    assert exact - 0.005 < g[0] <= exact + 1e-9


def test_upright_violated_between_waypoints_is_caught(panda):
    """Two configurations with the tool pointing straight down whose straight joint segment tilts it by 20 degrees
    in between (found by projecting random configurations onto the constraint)."""
    c = Orientation((0, 0, 1), (0, 0, -1), np.radians(10.0))
    a = np.array([0.2872, -0.9749, 0.2058, -2.3528, 0.1727, 1.3905, 1.034])
    b = np.array([-0.5716, 0.3697, -0.5061, -2.5153, 0.5428, 2.7955, 1.8292])
    assert c.value(panda, a)[0] < 1e-3 and c.value(panda, b)[0] < 1e-3
    angles = [c.value(panda, a + s * (b - a))[0] for s in np.linspace(0, 1, 101)]
    assert max(angles) > c.tolerance  # the segment leaves the tolerance between its ends
    found = check_path(panda, (c,), np.vstack([a, b]))
    assert not found.ok and "orientation" in found.reason and 0 < found.position < 1
    assert check_path(panda, (Orientation((0, 0, 1), (0, 0, -1), 0.4),), np.vstack([a, b])).ok  # 23 deg: it holds


def test_batched_values_equal_the_single_ones(panda):
    """Each constraint's ``values`` (one CasADi call over a batch) equals its ``value`` at each configuration, and the
    Line's rows are the tool's distance from the line and its turn, measured here from Pinocchio's FK."""
    Q = panda.random_configurations(6, np.random.default_rng(3))
    T0 = panda.frame_pose(Q[0])
    q = ca.SX.sym("q", panda.n)
    height = ca.Function("height", [q], [ca.vertcat(panda.tool_fk_casadi(q)[2, 3], ca.sum1(q))])
    kinds = (
        Orientation((0, 0, 1), (0, 0, -1), 0.2),
        PositionBox((-1, -1, 0), (1, 1, 1)),
        planner.constraints.Custom(height, [0.0, -9.0], [2.0, 9.0], lipschitz_bound=1.0),
        Line(T0[:3, 3], T0[:3, 2], T0[:3, :3]),
    )
    for c in kinds:
        np.testing.assert_allclose(c.values(panda, Q), [c.value(panda, q) for q in Q], atol=1e-12)
    line = kinds[-1].values(panda, Q)
    for q, (across, angle) in zip(Q, line):
        T = panda.frame_pose(q)
        off = T[:3, 3] - T0[:3, 3]
        assert abs(across - np.linalg.norm(off - off @ T0[:3, 2] * T0[:3, 2])) < 1e-12
        R = T0[:3, :3].T @ T[:3, :3]
        assert abs(angle - np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 1e-7  # arccos near 1: 1e-16 -> 1e-8


def test_check_path_is_sound_and_not_blind_against_dense_samples(panda):
    """On random joint paths and Line / Orientation tolerances: whenever ``check_path`` passes, 400 samples per
    segment all lie within the tolerance (the certificate is sound), and wherever those samples leave it by more
    than 1 % it fails (it is not blind). Both outcomes occur."""
    rng = np.random.default_rng(11)
    outcomes = set()
    for _ in range(60):
        q0 = panda.random_configurations(1, rng)[0]
        path = q0 + np.cumsum(rng.normal(0.0, 0.03, (int(rng.integers(2, 6)), panda.n)), axis=0)
        T = panda.frame_pose(path[0])
        tol = float(rng.uniform(0.02, 0.2))
        for c in (
            Orientation(T[:3, :3].T @ [0.0, 0.0, 1.0], (0, 0, 1), tol),
            Line(T[:3, 3], T[:3, 2], T[:3, :3], position_tolerance=tol / 10, angle_tolerance=tol),
        ):
            dense = np.vstack([a + s * (b - a) for a, b in zip(path[:-1], path[1:]) for s in np.linspace(0, 1, 400)])
            ratio = (c.values(panda, dense) / c.bounds()[1]).max()
            found = check_path(panda, (c,), path)
            outcomes.add(found.ok)
            if found.ok:
                assert ratio < 1.0
            if ratio > 1.01:
                assert not found.ok and ("violated" in found.reason or "too close" in found.reason)
    assert outcomes == {True, False}


def test_position_box_and_custom_are_checked_along_the_path(panda):
    tool = panda.frame_pose(READY)[:3, 3]
    box = PositionBox(tool - 0.05, tool + 0.05)
    moved = READY.copy()
    moved[0] += 0.5  # the tool swings ~20 cm: out of the box
    assert check_path(panda, (box,), np.vstack([READY, READY])).ok
    assert not check_path(panda, (box,), np.vstack([READY, moved])).ok
    q = ca.SX.sym("q", panda.n)
    height = ca.Function("height", [q], [panda.tool_fk_casadi(q)[2, 3]])
    low = planner.constraints.Custom(height, tool[2] - 0.01, np.inf, lipschitz_bound=tool_levers(panda))
    assert check_path(panda, (low,), np.vstack([READY, moved])).ok  # turning about z keeps the height
    dropped = READY.copy()
    dropped[1] += 0.4  # the shoulder leans forward: the tool goes down
    assert panda.frame_pose(dropped)[2, 3] < tool[2] - 0.05
    assert not check_path(panda, (low,), np.vstack([READY, dropped])).ok


def test_constraint_bad_input():
    with pytest.raises(planner.InputError, match="tolerance"):
        Orientation((0, 0, 1), (0, 0, 1), -0.1)
    with pytest.raises(planner.InputError, match="non-zero"):
        Orientation((0, 0, 0), (0, 0, 1), 0.1)
    x = ca.SX.sym("x", 2, 2)
    with pytest.raises(planner.InputError, match="one column"):
        planner.constraints.Custom(ca.Function("f", [x], [x]), 0, 1)
    with pytest.raises(planner.InputError, match=r"casadi\.Function"):
        planner.constraints.Custom(lambda q: q, 0, 1)
    with pytest.raises(planner.InputError, match="exceed"):
        PositionBox((0, 0, 0), (1, -1, 1))


def test_a_goal_that_violates_a_constraint_is_invalid_goal(model):
    c = Orientation((0, 0, 1), (0, 0, -1), np.radians(5.0))
    goal = READY.copy()
    goal[5] += 0.5  # tilts the tool 0.5 rad
    r = planner.solve(READY, goal, robot=model, constraints=[c])
    assert r.status == "invalid_goal" and "orientation" in r.message


def test_upright_carry_is_certified_and_holds_at_every_executed_sample(model):
    arm = model.robot
    c = Orientation((0, 0, 1), (0, 0, -1), np.radians(10.0), name="upright")
    goal = READY.copy()
    goal[0] += 1.2
    goal[3] += 0.3
    goal[5] -= 0.3  # the tool turns about the world z and moves, still pointing down
    pose = np.eye(4)
    pose[:3, 3] = [0.45, 0.25, 0.25]
    pillar = Obstacle("box", (0.08, 0.08, 0.5), pose, name="pillar")
    r = planner.solve(READY, goal, scene=[pillar], robot=model, attached=[_box(model)], constraints=[c])
    assert r.success, r.message
    angles = [c.value(arm, q)[0] for q in r.trajectory.q]
    assert max(angles) <= c.tolerance
    held = holding(arm, (_box(model),))
    assert PathChecker(held, [pillar]).verify(r.trajectory.q).ok
    assert r.info["attached"][0]["name"] == "box" and "upright" in r.info["constraints"][0]


def test_a_straight_move_that_deviates_is_rejected(panda):
    T_a = panda.frame_pose(READY)
    T_b = T_a.copy()
    T_b[:3, 3] += [0.0, 0.0, -0.08]
    Q, complete, _ = track(panda, READY, T_a, T_b, lambda q: True, CartesianSettings())
    assert complete and len(Q) > 5
    line = Line(T_a[:3, 3], np.array([0.0, 0.0, -1.0]), T_a[:3, :3])
    checker = PathChecker(panda, [])
    timing = planner.PlanOptions().timing
    assert certify_line(panda, checker, Q, line, (), timing)[0]
    bent = Q.copy()
    bent[len(Q) // 2] += 0.01  # one waypoint off: the tool leaves the line by millimetres
    ok, reason, *_ = certify_line(panda, checker, bent, line, (), timing)
    assert not ok and "line" in reason


def test_solve_cartesian_reports_the_fraction_it_certified(model):
    arm = model.robot
    T = arm.frame_pose(READY)
    T_down = T.copy()
    T_down[:3, 3] += [0.0, 0.0, -0.2]
    pose = np.eye(4)
    pose[:3, 3] = T[:3, 3] + [0.0, 0.0, -0.2]
    floor = Obstacle("box", (0.4, 0.4, 0.02), pose, name="floor")  # the line ends inside it
    r = planner.solve_cartesian(READY, [T_down], robot=model, scene=[floor])
    assert not r.success and r.status == "partial"
    assert 0.3 < r.info["fraction"] < 1.0
    assert PathChecker(arm, [floor]).verify(r.trajectory.q).ok  # what it returns is certified
    free = planner.solve_cartesian(READY, [T_down], robot=model)
    assert free.success and free.info["fraction"] == 1.0
    assert np.linalg.norm(arm.frame_pose(free.q[-1])[:3, 3] - T_down[:3, 3]) < 1e-5


def _off_the_line(arm, Q, end, axis, length) -> list[float]:
    """Distances (m) of the tool point from the line through ``end`` along ``axis``, at the samples of Q whose tool
    point lies less than ``length`` along it from ``end``, in order."""
    points = [arm.frame_pose(q)[:3, 3] for q in Q]
    near = [p for p in points if np.dot(p - end, axis) <= length - 1e-4]
    return [float(np.linalg.norm(np.cross(p - end, axis))) for p in near]


def test_approach_ends_on_a_straight_line_into_the_goal(model):
    arm = model.robot
    goal = READY.copy()
    goal[0] += 0.6
    r = planner.solve(READY, goal, robot=model, approach=planner.Approach(0.06))
    assert r.success, r.message
    assert r.info["stages"] == ["plan", "approach"]
    T_goal = arm.frame_pose(goal)
    assert max(_off_the_line(arm, r.trajectory.q, T_goal[:3, 3], -T_goal[:3, 2], 0.06)[-20:]) < 1e-3


def test_attach_from_scene_takes_the_object_out_and_names_its_support(panda):
    q = READY
    tool = panda.frame_pose(q)
    can = Obstacle("cylinder", (0.12, 0.03), tool, name="can")
    pose = tool.copy()
    pose[:3, :3] = np.eye(3)
    pose[2, 3] = tool[2, 3] - 0.07  # a board the can's end sits in
    board = Obstacle("box", (0.3, 0.3, 0.02), pose, name="board")
    held, rest = planner.attach_from_scene(Scene([can, board]), "can", q, robot=panda)
    assert [o.name for o in rest.obstacles] == ["board"] and held.allowed_obstacles == ("board",)
    T_world_object = panda.frame_pose(q, "panda_hand") @ held.T_link_object
    assert np.allclose(T_world_object, can.pose, atol=1e-9)
    with pytest.raises(planner.InputError, match="no obstacle named"):
        planner.attach_from_scene(Scene([can]), "cup", q, robot=panda)


def test_the_exported_plan_names_the_held_object_and_the_viewer_draws_it(model, tmp_path):
    from planner.tools.viewer import holding_robot

    goal = READY.copy()
    goal[0] += 0.5
    r = planner.solve(READY, goal, robot=model, attached=[_box(model)])
    assert r.success, r.message
    r.save(tmp_path / "plan.json")
    loaded = planner.PlanResult.load(tmp_path / "plan.json")
    entry = loaded.info["attached"][0]
    assert entry["name"] == "box" and entry["link"] == "panda_hand" and entry["shape"]["kind"] == "box"
    drawn = holding_robot(model.robot, loaded.info["attached"])
    assert drawn.bodies[-1] == "box" and drawn.K == model.robot.K + 1
    T = drawn.body_poses(goal)[-1]
    expected = model.robot.frame_pose(goal, "panda_hand") @ _box(model).T_link_object
    assert np.allclose(T, expected, atol=1e-9)
    png = planner.render_png(drawn, goal, path=tmp_path / "held.png")  # the object drawn on its link
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / "held.png").stat().st_size > 10_000


def test_a_held_mesh_is_exact_and_its_points_leave_the_cloud(model, tmp_path):
    import trimesh

    path = tmp_path / "block.stl"
    trimesh.creation.box(extents=(0.05, 0.05, 0.12)).export(path)
    mesh_box = planner.Attached(str(path), "panda_hand", _box(model).T_link_object, name="box")
    p = np.random.default_rng(0).uniform(-0.1, 0.1, (200, 3))
    d_mesh, g_mesh = mesh_box.signed_distance(p)
    d_box, g_box = _box(model).signed_distance(p)
    assert np.allclose(d_mesh, d_box, atol=1e-9)  # libigl on the mesh = the analytic box
    outside = d_box > 1e-3
    assert np.allclose(g_mesh[outside], g_box[outside], atol=1e-6)
    # the cloud the cameras see includes the held block: solve's self filter removes it at the start
    arm = model.robot
    T = arm.frame_pose(READY, "panda_hand") @ mesh_box.T_link_object
    on_block = Obstacle("box", (0.05, 0.05, 0.12), T).sample_surface(300, np.random.default_rng(1), "grid")
    far = np.array([[0.6, 0.4, 0.2], [0.6, -0.4, 0.2]])
    goal = READY.copy()
    goal[0] += 0.4
    r = planner.solve(READY, goal, np.vstack([on_block, far]), robot=model, attached=[mesh_box])
    assert r.success, r.message
    assert r.info["self_filter_removed"] == len(on_block)


def test_attach_from_a_cloud_region(panda):
    tool = panda.frame_pose(READY)
    rng = np.random.default_rng(0)
    can = Obstacle("cylinder", (0.12, 0.03), tool).sample_surface(400, rng, "grid")
    wall = np.c_[rng.uniform(0.5, 0.7, 300), rng.uniform(-0.2, 0.2, 300), np.full(300, 0.1)]
    region = (tool[:3, 3] - 0.08, tool[:3, 3] + 0.08)
    held, rest = planner.attach_from_scene(np.vstack([can, wall]), region, READY, robot=panda)
    assert len(rest) == len(wall) and held.kind == "box"
    assert np.allclose(sorted(held.shape.size), [0.06, 0.06, 0.12], atol=0.01)  # the box bounding the points
    with pytest.raises(planner.InputError, match="no cloud point"):
        planner.attach_from_scene(wall, region, READY, robot=panda)


def test_solve_keeps_a_custom_constraint_and_a_position_box(model):
    arm = model.robot
    q = ca.SX.sym("q", arm.n)
    height = ca.Function("height", [q], [arm.tool_fk_casadi(q)[2, 3]])
    floor = arm.frame_pose(READY)[2, 3] - 0.02
    keep_high = planner.constraints.Custom(height, floor, np.inf, lipschitz_bound=tool_levers(arm), name="high")
    goal = READY.copy()
    goal[0] += 1.0
    pose = np.eye(4)
    pose[:3, 3] = [0.3, 0.3, arm.frame_pose(READY)[2, 3]]
    post = Obstacle("box", (0.06, 0.06, 0.08), pose, name="post")  # in the tool's way at its own height
    r = planner.solve(READY, goal, scene=[post], robot=model, constraints=[keep_high])
    assert r.success, r.message
    assert r.info["task_check"]["certified"]
    assert min(float(height(x)) for x in r.trajectory.q) >= floor  # the tool went over the post, not below it
    unbounded = planner.constraints.Custom(height, floor, np.inf)
    assert not check_path(arm, (unbounded,), r.q).certified  # estimated bound: sampled, and it says so
    lo, hi = arm.frame_pose(READY)[:3, 3] - 0.4, arm.frame_pose(READY)[:3, 3] + 0.4
    lo[2] = floor
    boxed = planner.solve(READY, goal, robot=model, constraints=[PositionBox(lo, hi)])
    assert boxed.success, boxed.message
    tool = np.array([arm.frame_pose(x)[:3, 3] for x in boxed.trajectory.q])
    assert np.all(tool >= lo) and np.all(tool <= hi)


def test_retreat_starts_on_a_straight_line_out_of_the_start(model):
    arm = model.robot
    goal = READY.copy()
    goal[0] += 0.6
    r = planner.solve(READY, goal, robot=model, retreat=planner.Retreat(0.05))
    assert r.success, r.message
    assert r.info["stages"] == ["retreat", "plan"]
    T0 = arm.frame_pose(READY)
    assert max(_off_the_line(arm, r.trajectory.q, T0[:3, 3], -T0[:3, 2], 0.05)[:20]) < 1e-3  # along the tool's -z
    with pytest.raises(planner.InputError, match="Retreat"):
        planner.solve(READY, goal, robot=model, retreat=planner.Approach(0.05))


def test_the_benchmark_rule_offers_approaches_the_cloud_certifies_first():
    """``approach_axes`` yields the rule's free lines in its order, those the certifier passes before those it
    refuses; ``approach_axis`` is the first. A certifier refusing the first line puts it last."""
    from types import SimpleNamespace

    from planner.bench.manipulation import approach_axes, approach_axis
    from planner.world.scene import load_mbm_family

    problem = load_mbm_family("table_pick_panda")[0]
    arm = planner.learned.model.shared_model("panda").robot
    checker = PathChecker(arm, problem.scene.obstacles)
    free = [m for m, _ in approach_axes(arm, checker, problem.goal)]
    assert len(free) >= 2 and approach_axis(arm, checker, problem.goal)[0] is not None
    key = [(m.distance, tuple(m.axis), m.frame) for m in free]
    T = arm.frame_pose(problem.goal)
    far = T[:3, 3] - free[0].offset(T)  # where the first line starts

    class Refuse:
        def verify(self, Q):  # Q runs from the line's far end into the grasp
            return SimpleNamespace(ok=bool(np.linalg.norm(arm.frame_pose(Q[0])[:3, 3] - far) > 1e-4))

    order = [(m.distance, tuple(m.axis), m.frame) for m, _ in approach_axes(arm, checker, problem.goal, Refuse())]
    refused = key[0]
    assert order[-1] == refused and sorted(order) == sorted(key)
