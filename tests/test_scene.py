"""Scenes and problems: our YAML format, the MotionBenchMaker loader, point clouds, the bundled problem files."""

from pathlib import Path

import coal
import numpy as np
import pytest
import yaml

from planner.errors import InputError, ProblemError
from planner.resources import problems_dir
from planner.robot.arm import Robot
from planner.world.obstacle import Obstacle
from planner.world.scene import (
    Problem,
    Scene,
    load_any,
    load_mbm_family,
    load_mbm_problem,
    load_mbm_scene,
    load_problems,
    load_scene,
    mbm_families,
    mbm_root,
    save_problems,
    surface_area,
)

QZ90 = [0.0, 0.0, 0.5**0.5, 0.5**0.5]  # quaternion [x, y, z, w]: 90 degrees about z
READY = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
MBM_COUNTS = {
    "bookshelf_small_panda": 7,
    "bookshelf_tall_panda": 15,
    "bookshelf_thin_panda": 21,
    "box_panda": 7,
    "cage_panda": 8,
    "table_pick_panda": 12,
    "table_under_pick_panda": 12,
}
needs_mbm = pytest.mark.skipif(not mbm_root().is_dir(), reason=f"MotionBenchMaker problems not found at {mbm_root()}")


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.load("panda")


def pose(position, rotvec=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(4, 4) transform from a position and a rotation vector (rad)."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = position
    return T


def write(tmp_path: Path, data, name: str = "scene.yaml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def mbm_scene(*objects: dict) -> dict:
    return {"world": {"collision_objects": list(objects)}}


def mbm_object(name: str, kind, dims, position, orientation=(0, 0, 0, 1), **extra) -> dict:
    return {
        "id": name,
        "primitives": [{"type": kind, "dimensions": list(dims)}],
        "primitive_poses": [{"position": list(position), "orientation": list(orientation)}],
        **extra,
    }


# --- our format ---------------------------------------------------------------------------------------------


def test_round_trip_keeps_every_number(tmp_path, robot, rng):
    scene = Scene(
        [
            Obstacle("box", (0.2, 0.1, 0.3), pose([0.5, 0.1, 0.3], [0.1, 0.2, 0.3]), "box1"),
            Obstacle("sphere", (0.1,), pose([0.4, -0.3, 0.5]), "ball"),
            Obstacle("cylinder", (0.6, 0.03), pose([0.3, 0.3, 0.3], [np.pi / 2, 0, 0]), "post"),
        ],
        "roundtrip",
    )
    problems = [
        Problem(f"roundtrip/p{i}", scene, robot.random_configurations(1, rng)[0], rng.normal(size=7), "panda", "", 1500)
        for i in range(3)
    ]
    path = tmp_path / "rt.yaml"
    save_problems(path, problems, comment="a test file\nsecond line")
    loaded = load_problems(path, robot)
    assert [p.name for p in loaded] == [p.name for p in problems]
    assert all(p.scene is loaded[0].scene and p.pointcloud_density == 1500 and p.source == str(path) for p in loaded)
    for a, b in zip(problems, loaded, strict=True):
        assert np.array_equal(a.start, b.start) and np.array_equal(a.goal, b.goal)
    for a, b in zip(scene.obstacles, load_scene(path).obstacles, strict=True):
        assert (a.kind, a.size, a.name) == (b.kind, b.size, b.name)
        assert np.allclose(a.pose, b.pose, atol=1e-12)
    save_problems(tmp_path / "rounded.yaml", problems, decimals=4)
    rounded = load_problems(tmp_path / "rounded.yaml", robot)
    assert np.allclose(rounded[0].start, problems[0].start, atol=5e-5)
    assert rounded[0].scene.name == "roundtrip" and path.read_text().startswith("# a test file\n# second line\n")


def test_defaults_for_optional_keys(tmp_path, robot):
    text = "obstacles:\n  - {type: sphere, size: [0.1], position: [0.5, 0, 0.5]}\nproblems:\n"
    text += f"  - {{start: {READY}, goal: {READY}}}\n"
    (p,) = load_problems(write(tmp_path, text, "bare.yaml"), robot)
    assert p.name == "bare/p00" and p.robot == "panda" and p.pointcloud_density is None
    assert p.scene.obstacles[0].name == "obstacle0" and np.allclose(p.scene.obstacles[0].pose[:3, :3], np.eye(3))


# --- point clouds and distances -------------------------------------------------------------------------------


def test_pointcloud_is_deterministic_on_the_surfaces_and_proportional_to_area():
    scene = Scene(
        [
            Obstacle("box", (0.2, 0.4, 0.1), pose([0.5, 0.0, 0.2], [0, 0, 0.4]), "box"),
            Obstacle("sphere", (0.1,), pose([0.0, 0.6, 0.5]), "ball"),
            Obstacle("cylinder", (0.5, 0.04), pose([-0.5, 0.0, 0.4], [0.3, 0, 0]), "post"),
        ]
    )
    a, b, c = scene.pointcloud(count=3000, seed=7), scene.pointcloud(count=3000, seed=7), scene.pointcloud(seed=8)
    assert a.shape == (3000, 3) and np.array_equal(a, b) and not np.array_equal(a[:100], c[:100])
    areas = np.array([surface_area(o) for o in scene.obstacles])
    assert len(c) == round(2000 * areas.sum())
    assert np.abs(scene.signed_distance(a)).max() < 1e-3  # tessellated spheres and cylinders sit within 1 mm
    nearest = np.argmin([np.abs(o.signed_distance(a)) for o in scene.obstacles], axis=0)
    assert np.allclose(np.bincount(nearest) / len(a), areas / areas.sum(), atol=2e-3)
    assert Scene([]).pointcloud().shape == (0, 3)


def test_grid_samples_lie_on_every_face_in_proportion_and_leave_no_wide_hole():
    """``method="grid"``: boxes and cylinders sampled on a jittered grid per face, spheres on a turned Fibonacci
    lattice, lie exactly on the surface, each face in proportion to its area, with no surface point farther from
    a sample than a cell's diagonal."""
    from scipy.spatial import cKDTree

    box = Obstacle("box", (0.2, 0.4, 0.1), pose([0.5, 0.0, 0.2], [0, 0, 0.4]), "box")
    ball = Obstacle("sphere", (0.1,), pose([0.0, 0.6, 0.5]), "ball")
    post = Obstacle("cylinder", (0.5, 0.04), pose([-0.5, 0.0, 0.4], [0.3, 0, 0]), "post")
    density = 2000.0
    for obstacle in (box, ball, post):
        scene = Scene([obstacle])
        grid = scene.pointcloud(density, seed=3, method="grid")
        assert len(grid) == round(density * surface_area(obstacle))
        assert np.abs(obstacle.signed_distance(grid)).max() < 1e-12  # exact: no tessellation
        assert np.array_equal(grid, Scene([obstacle]).pointcloud(density, seed=3, method="grid"))
        dense = scene.pointcloud(100 * density, seed=4)  # the surface, finely
        hole = cKDTree(grid).query(dense)[0].max()
        assert hole < np.sqrt(2.0 / density)  # a cell of area 1 / density has a diagonal of sqrt(2 / density)
    local = (scene.pointcloud(density, seed=3, method="grid") - post.pose[:3, 3]) @ post.pose[:3, :3]
    on_cap = np.abs(np.abs(local[:, 2]) - 0.25) < 1e-12
    caps = 2 * np.pi * 0.04**2 / surface_area(post)
    assert on_cap.mean() == pytest.approx(caps, abs=2 / len(local))
    with pytest.raises(InputError, match="method"):
        scene.pointcloud(method="poisson")


def test_signed_distance_and_clearance(robot):
    scene = Scene([Obstacle("sphere", (0.1,), pose([1.0, 0, 0])), Obstacle("box", (0.2, 0.2, 0.2), pose([0, 1.0, 0]))])
    d = scene.signed_distance(np.array([[1.3, 0, 0], [0, 1.0, 0.3], [1.0, 0.0, 0.05]]))
    assert np.allclose(d, [0.2, 0.2, -0.05])
    assert Scene([]).clearance(robot, READY) == np.inf
    assert scene.clearance(robot, READY) > 0.3
    with pytest.raises(ValueError, match="shape"):
        scene.clearance(robot, READY[:6])


# --- MotionBenchMaker ---------------------------------------------------------------------------------------


@needs_mbm
def test_mbm_families_load_with_their_object_counts(robot):
    assert mbm_families() == sorted(MBM_COUNTS)
    for family, count in MBM_COUNTS.items():
        problems = load_mbm_family(family, robot)
        assert [p.name for p in problems] == [f"{family}/{i:04d}" for i in range(1, 11)]
        assert all(len(p.scene.obstacles) == count for p in problems)
        assert {o.kind for p in problems for o in p.scene.obstacles} <= {"box", "cylinder"}
        assert all(p.start.shape == p.goal.shape == (7,) for p in problems)
        if family != "table_under_pick_panda":
            assert all(np.allclose(p.start, [0, -0.785, 0, -2.356, 0, 1.571, 0.785]) for p in problems)


@needs_mbm
def test_mbm_goal_outside_the_limits_still_loads(robot):
    folder = mbm_root() / "table_under_pick_panda"
    p = load_mbm_problem(folder / "scene0003.yaml", folder / "request0003.yaml", robot)
    assert robot.upper[3] == pytest.approx(-0.0698)
    assert p.goal[3] > robot.upper[3]
    assert p.goal[3] == pytest.approx(-0.04277618327782673)
    assert p.start[0] == pytest.approx(2.137633914213135) and p.name == "table_under_pick_panda/0003"


@needs_mbm
def test_mbm_cylinder_is_height_then_radius():
    """box_panda/scene0001 Can1 is a cylinder [0.14, 0.03]: 7 cm half-height along its z axis, 3 cm radius."""
    (can,) = [o for o in load_mbm_scene(mbm_root() / "box_panda" / "scene0001.yaml").obstacles if o.name == "Can1"]
    assert can.kind == "cylinder" and can.size == (0.14, 0.03)
    R, t = can.pose[:3, :3], can.pose[:3, 3]
    above, beside = t + R @ [0, 0, 0.07 + 0.01], t + R @ [0.03 + 0.01, 0, 0]
    assert np.allclose(can.signed_distance(np.array([above, beside, t])), [0.01, 0.01, -0.03])
    shape, probe = (can.coal_shape(), coal.Transform3s(R, t)), (coal.Sphere(0.005), coal.Transform3s(np.eye(3), above))
    d = coal.distance(*shape, *probe, coal.DistanceRequest(), coal.DistanceResult())  # the clearance's convention
    assert d == pytest.approx(0.005, abs=1e-6)


def test_mbm_enums_and_object_pose(tmp_path):
    path = write(
        tmp_path,
        mbm_scene(
            mbm_object("b", 1, [0.1, 0.2, 0.3], [0, 0, 0]),
            mbm_object("s", 2, [0.05], [0, 0, 0]),
            mbm_object("c", "CYLINDER", [0.4, 0.05], [0.5, 0, 0], pose={"position": [1, 0, 0], "orientation": QZ90}),
        ),
    )
    scene = load_mbm_scene(path)
    assert [o.kind for o in scene.obstacles] == ["box", "sphere", "cylinder"]
    assert np.allclose(scene.obstacles[2].pose[:3, 3], [1.0, 0.5, 0.0])  # world_T_shape = pose * primitive_pose
    assert load_scene(path).obstacles[2].size == (0.4, 0.05)


@needs_mbm
def test_load_any_accepts_names_paths_and_pairs(robot):
    assert len(load_any("simple", robot)) == 50 and len(load_any("cage_panda", robot)) == 10
    folder = mbm_root() / "box_panda"
    (p,) = load_any((folder / "scene0002.yaml", folder / "request0002.yaml"), robot)
    assert p.name == "box_panda/0002" and len(load_any(folder, robot)) == 10
    with pytest.raises(ProblemError, match=r"no problem file.*bundled problems: \['complex', 'simple'"):
        load_any("nowhere")


# --- bundled problems ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "count", "kinds"), [("simple", 3, {"sphere", "box"}), ("complex", 10, {"sphere", "box", "cylinder"})]
)
def test_bundled_problems_are_valid_and_interesting(robot, name, count, kinds):
    problems = load_problems(problems_dir() / f"{name}.yaml", robot)
    scene = problems[0].scene
    assert len(problems) == 50 and len(scene.obstacles) == count and scene.name == name
    assert {o.kind for o in scene.obstacles} == kinds
    margin = 0.05 * (robot.upper - robot.lower)
    hits = 0
    for p in problems:
        for q in (p.start, p.goal):
            assert np.all((q >= robot.lower + margin - 1e-4) & (q <= robot.upper - margin + 1e-4))
            assert scene.clearance(robot, q) >= 0.03 and not robot.in_self_collision(q)
        assert np.linalg.norm(robot.frame_pose(p.start)[:3, 3] - robot.frame_pose(p.goal)[:3, 3]) >= 0.3
        hits += any(scene.clearance(robot, p.start + s * (p.goal - p.start)) < 0 for s in np.linspace(0, 1, 50))
    assert hits >= 25


# --- errors -------------------------------------------------------------------------------------------------

OK_OBSTACLE = "{name: a, type: sphere, size: [0.1], position: [0.5, 0, 0.5]}"


def our_file(obstacle: str = OK_OBSTACLE, start: str = str(READY), extra: str = "") -> str:
    return (
        f"robot: panda\n{extra}obstacles:\n  - {obstacle}\nproblems:\n  - {{name: p, start: {start}, goal: {READY}}}\n"
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("obstacles: [\n", r"not valid YAML"),
        ("- just a list\n", r"expected a YAML mapping at the top level; got list"),
        ("robot: panda\nproblems: []\n", r"missing key 'obstacles'; keys given: \['problems', 'robot'\]"),
        (
            our_file("{type: pyramid, size: [1], position: [0, 0, 0]}"),
            r"obstacle 'obstacle0': unknown type 'pyramid'; valid types: \['box', 'sphere', 'cylinder'\]",
        ),
        (
            our_file("{name: c, type: cylinder, size: [0.3], position: [0, 0, 0]}"),
            r"obstacle 'c': cylinder size needs 2 number\(s\) \[height, radius\], m; got 1: \[0.3\]",
        ),
        (our_file("{name: s, type: sphere, size: [0.1, 0.2], position: [0, 0, 0]}"), r"sphere size needs 1 number"),
        (our_file("{name: b, type: box, size: [0.1, 0.2, -0.3], position: [0, 0, 0]}"), r"must be positive"),
        (our_file("{name: b, type: box, size: [1, 1, 1], position: [0, 0]}"), r"position \[x, y, z\] needs 3 numbers"),
        (
            our_file("{name: b, type: box, size: [1, 1, 1], position: [0, 0, 0], orientation: [0, 0, 0, 2]}"),
            r"unit quaternion \[x, y, z, w\].*norm 2",
        ),
        (our_file("{name: b, type: box, dims: [1, 1, 1], position: [0, 0, 0]}"), r"unknown key\(s\) \['dims'\]"),
        (our_file(start="[0, 0, 0, -1, 0, 1]"), r"problems\[0\]: start \(7 joint values for panda: \['panda_joint1'"),
        (our_file(start="[0, 0, 0, -1, 0, 1, .nan]"), r"start .* must be finite"),
        (our_file(start="[0, 0, 0, -1, 0, 1, one]"), r"start .* must be a list of numbers"),
        (our_file(extra="pointcloud: {density: -5}\n"), r"density must be a positive number of points per m\^2"),
        (our_file(extra="name: x\n").replace("robot: panda", "robot: r2d2"), r"cannot load robot 'r2d2'.*available"),
        (our_file().split("problems:")[0] + "problems: []\n", r"'problems' is empty"),
    ],
)
def test_bad_problem_files_say_what_is_wrong(tmp_path, robot, text, message):
    path = write(tmp_path, text, "bad.yaml")
    with pytest.raises(ProblemError, match=message) as info:
        load_problems(path, robot if "r2d2" not in text else None)
    assert str(path) in str(info.value)


def test_missing_files_and_folders(tmp_path, robot):
    missing = tmp_path / "nope.yaml"
    for load in (load_problems, load_scene, load_mbm_scene):
        with pytest.raises(ProblemError, match=f"problem file not found: {missing}"):
            load(missing)
    with pytest.raises(ProblemError, match=r"family folder not found.*families under"):
        load_mbm_family(tmp_path / "no_family", robot)
    with pytest.raises(ProblemError, match="MotionBenchMaker folder not found"):
        mbm_families(tmp_path / "no_root")
    write(tmp_path, mbm_scene(), "scene0001.yaml")
    with pytest.raises(ProblemError, match=r"must pair up by number; unpaired: \['0001'\]"):
        load_mbm_family(tmp_path, robot)


@pytest.mark.parametrize(
    ("obj", "message"),
    [
        (mbm_object("cone1", "cone", [0.2, 0.1], [0, 0, 0]), r"'cone1' primitive 0: primitive type 'cone' \(cone\)"),
        (mbm_object("cone2", 4, [0.2, 0.1], [0, 0, 0]), r"type 4 \(cone\) is not supported"),
        (mbm_object("blob", "torus", [0.2], [0, 0, 0]), r"unknown primitive type 'torus'; valid: \['box'"),
        (mbm_object("box", "box", [0.2, 0.1], [0, 0, 0]), r"box size needs 3 number\(s\) \[x, y, z\]"),
        (mbm_object("m", "box", [1, 1, 1], [0, 0, 0], meshes=[{"vertices": []}]), r"has meshes; only primitives"),
        ({"id": "x", "primitives": [{"type": "box", "dimensions": [1, 1, 1]}]}, r"missing key 'primitive_poses'"),
    ],
)
def test_bad_mbm_scenes_say_what_is_wrong(tmp_path, obj, message):
    path = write(tmp_path, mbm_scene(obj))
    with pytest.raises(ProblemError, match=message) as info:
        load_mbm_scene(path)
    assert str(path) in str(info.value)


def test_bad_mbm_requests_say_what_is_wrong(tmp_path, robot):
    scene = write(tmp_path, mbm_scene(mbm_object("b", "box", [0.1, 0.1, 0.1], [0.5, 0, 0.5])))
    names = [f"panda_joint{i}" for i in range(1, 8)]
    goal = [{"joint_constraints": [{"joint_name": j, "position": 0.1} for j in names]}]

    def request(start_names: list, start_values: list, goals: list) -> Path:
        state = {"joint_state": {"name": start_names, "position": start_values}}
        return write(tmp_path, {"start_state": state, "goal_constraints": goals}, "request0001.yaml")

    p = load_mbm_problem(scene, request([*names[::-1], "panda_finger_joint1"], [*range(7), 0.065], goal), robot)
    assert np.array_equal(p.start, np.arange(7)[::-1]) and np.allclose(p.goal, 0.1)  # picked by name, not order
    short_goal = [{"joint_constraints": goal[0]["joint_constraints"][:5]}]
    cases = [
        (names[:6], [0.0] * 6, goal, r"start_state.joint_state lacks joints \['panda_joint7'\]"),
        (names, [0.0] * 6, goal, r"parallel lists of joint names and positions"),
        (names, [0.0] * 7, short_goal, r"joint_constraints lacks joints \['panda_joint6', 'panda_joint7'\]"),
        (names, [0.0] * 7, [{"position_constraints": [{}]}], r"missing key 'joint_constraints'"),
        (names, [0.0] * 7, [], r"only joint-space goals are supported"),
        (names, [0.0] * 6 + [float("nan")], goal, r"must be finite"),
    ]
    for start_names, start_values, goals, message in cases:
        path = request(start_names, start_values, goals)
        with pytest.raises(ProblemError, match=message) as info:
            load_mbm_problem(scene, path, robot)
        assert str(path) in str(info.value)


def test_pointcloud_is_sampled_once_per_scene_and_follows_its_obstacles():
    scene = Scene([Obstacle("box", (0.2, 0.2, 0.2), name="a")])
    first = scene.pointcloud(2000.0, seed=3)
    first[:] = 0.0  # the caller's copy: the next call is not affected
    again = scene.pointcloud(2000.0, seed=3)
    assert np.array_equal(again, Scene(list(scene.obstacles)).pointcloud(2000.0, seed=3))
    assert not np.array_equal(again, first)
    scene.obstacles.append(Obstacle("sphere", (0.1,), name="b"))
    assert len(scene.pointcloud(2000.0, seed=3)) > len(again)  # a new obstacle: sampled anew
