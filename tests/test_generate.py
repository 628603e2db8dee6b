"""The MotionBenchMaker-style generator: measured ranges, valid and reproducible problems, the cache, bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from planner.bench import generate as gen
from planner.errors import InputError
from planner.planning.verify import PathChecker
from planner.robot.arm import shared_robot
from planner.tools.cli import main
from planner.world.scene import load_mbm_family

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def robot():
    return shared_robot("panda")


@pytest.fixture(scope="module")
def box_runs(tmp_path_factory):
    """box_panda generated twice with seed 0 (2 problems) and once with seed 1 (1 problem)."""
    root = tmp_path_factory.mktemp("generated")
    first = gen.generate_problems("box_panda", 2, 0, root / "a")
    gen.generate_problems("box_panda", 2, 0, root / "b")
    gen.generate_problems("box_panda", 1, 1, root / "c")
    return root, first


def _bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _close(a, b) -> bool:
    """Two measured tables equal to 1e-9 (dataclasses of floats, tuples and strings)."""
    if isinstance(a, float | int) and isinstance(b, float | int):
        return math.isclose(a, b, abs_tol=1e-9)
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if hasattr(a, "__dataclass_fields__") and type(a) is type(b):
        return all(_close(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)
    return a == b


def test_the_table_is_what_the_shipped_problems_measure():
    for family in gen.FAMILIES:
        assert _close(gen.measure_family(family), gen.RANGES[family]), family
    small = gen.RANGES["bookshelf_small_panda"]
    assert dict(small.movers).keys() == {"Can1", "Can2", "Can3"}  # the shelf's boards and sides are rigid
    assert gen.RANGES["cage_panda"].movers == ()  # the cube sits fixed in the cage
    assert gen.RANGES["table_under_pick_panda"].start is None  # its starts differ: IK under the table


def test_the_doc_holds_the_current_ranges():
    assert gen.ranges_markdown() in (ROOT / "docs" / "generator.md").read_text()


def test_scenes_stay_within_the_measured_ranges():
    rng = np.random.default_rng(7)
    spec = gen.RANGES["table_pick_panda"]
    for _ in range(20):
        obstacles = {o.name: o for o in gen.sample_scene("table_pick_panda", rng)}
        A = obstacles["table_top"].pose
        yaw = math.atan2(A[1, 0], A[0, 0])
        local = gen._rz(-yaw) @ A[:3, 3]
        assert spec.group.low[3] - 1e-9 <= yaw <= spec.group.high[3] + 1e-9
        assert np.all(np.array(spec.group.low[:3]) - 1e-9 <= local) and np.all(local <= spec.group.high[:3])
        for name, spread in spec.movers:
            rel = np.linalg.inv(A) @ obstacles[name].pose
            x = np.array([*rel[:3, 3], math.atan2(rel[1, 0], rel[0, 0])])
            assert np.all(np.array(spread.low) - 1e-9 <= x) and np.all(x <= np.array(spread.high) + 1e-9), name
        leg = np.linalg.inv(A) @ obstacles["table_leg_left_back"].pose  # rigid: as in the shipped scene0001
        assert np.allclose(leg[:3, 3], [0.45, 0.85, -0.35], atol=1e-9)


def test_generated_problems_load_and_are_valid(box_runs, robot):
    root, first = box_runs
    problems = load_mbm_family(root / "a")
    assert [p.name for p in problems] == ["a/0001", "a/0002"] == [p.name for p in first]
    shipped = load_mbm_family(gen.shipped_root() / "box_panda")[0]
    spec = gen.RANGES["box_panda"]
    for p in problems:
        assert [o.name for o in p.scene.obstacles] == [o.name for o in shipped.scene.obstacles]
        checker = PathChecker(robot, p.scene.obstacles)
        assert checker.valid(p.start) and checker.valid(p.goal)
        rest = [o for o in p.scene.obstacles if o.name != "Can1"]
        assert PathChecker(robot, rest).clearance(p.goal) >= gen.MIN_CLEARANCE
        np.testing.assert_allclose(p.start, spec.start)
        # the goal grasps the can: the tool frame relative to the can within the measured jitter and IK tolerance
        can = next(o for o in p.scene.obstacles if o.name == "Can1")
        rel = np.linalg.inv(can.pose) @ robot.frame_pose(p.goal)
        offset = np.abs(rel[:3, 3] - spec.grasp.position)
        assert np.all(offset <= np.array(spec.grasp.jitter) + 1.5e-3), offset
        assert rel[2, 2] < -0.99  # a top grasp: the tool's z axis points down the can


def test_same_seed_same_bytes_other_seed_other_scene(box_runs):
    root, _ = box_runs
    a, b, c = _bytes(root / "a"), _bytes(root / "b"), _bytes(root / "c")
    assert a == b and len(a) == 4
    assert c["scene0001.yaml"] != a["scene0001.yaml"] and c["request0001.yaml"] != a["request0001.yaml"]


def test_a_start_by_ik_is_valid(tmp_path, robot):
    (p,) = gen.generate_problems("table_under_pick_panda", 1, 4, tmp_path)
    checker = PathChecker(robot, p.scene.obstacles)
    assert checker.valid(p.start) and checker.valid(p.goal)
    table = next(o for o in p.scene.obstacles if o.name == "table_top")
    rel = np.linalg.inv(table.pose) @ robot.frame_pose(p.start)
    assert np.allclose(rel[:3, 3], gen.RANGES["table_under_pick_panda"].start_frame.position, atol=2e-3)


def test_generated_problems_are_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("PLANNER_CACHE", str(tmp_path))
    problems = gen.generated_problems("box_panda:1:0")
    folder = gen.generated_folder("box_panda", 1, 0)
    assert folder.is_dir() and folder.is_relative_to(tmp_path) and f"v{gen.GENERATOR_VERSION}" in folder.parts
    assert [p.name for p in problems] == ["box_panda-n1-seed0/0001"]
    before = _bytes(folder)

    def fail(*args, **kwargs):
        raise AssertionError("generated again instead of read from the cache")

    monkeypatch.setattr(gen, "generate_problems", fail)
    again = gen.generated_problems("box_panda:1:0")
    assert np.array_equal(again[0].goal, problems[0].goal) and _bytes(folder) == before
    assert not [p for p in folder.parent.iterdir() if p.name.startswith(".")]  # no temporary left behind


def test_specs():
    assert gen.parse_spec("box_panda:3:7") == [("box_panda", 3, 7)]
    assert gen.parse_spec(" all:2:0 , cage_panda:1:5") == [(f, 2, 0) for f in gen.FAMILIES] + [("cage_panda", 1, 5)]
    for bad, words in [
        ("box_panda:2", "F:N:SEED"),
        ("nosuch:1:0", "nosuch"),
        ("box_panda:0:1", ">= 1"),
        ("box_panda:1:-1", "F:N:SEED"),
        ("", "F:N:SEED"),
    ]:
        with pytest.raises(InputError, match=words):
            gen.parse_spec(bad)


def test_bad_input_says_what_is_valid(tmp_path):
    with pytest.raises(InputError, match=r"'nosuch'.*box_panda"):
        gen.generate_problems("nosuch", 1, 0)
    with pytest.raises(InputError, match="count must be an integer >= 1; got 0"):
        gen.generate_problems("box_panda", 0, 0)
    with pytest.raises(InputError, match="seed must be an integer >= 0; got -3"):
        gen.generate_problems("box_panda", 1, -3)
    with pytest.raises(InputError, match="count"):
        gen.generate_problems("box_panda", True, 0)
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match="existing file"):
        gen.generate_problems("box_panda", 1, 0, tmp_path / "file")
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "scene0005.yaml").write_text("")
    with pytest.raises(InputError, match=r"scene0005\.yaml"):
        gen.generate_problems("box_panda", 1, 0, tmp_path / "old")


def test_no_valid_draw_is_an_error(monkeypatch):
    monkeypatch.setattr(gen, "MAX_DRAWS", 2)
    monkeypatch.setattr(gen, "MIN_CLEARANCE", 10.0)  # no start is 10 m clear of anything
    with pytest.raises(gen.GenerationError, match=r"no scene draw of 2 .*start: 2"):
        gen.generate_one("box_panda", 0, 0)


def test_cli(tmp_path, capsys, box_runs):
    root, _ = box_runs
    assert main(["problems", "ranges"]) == 0
    assert "### cage_panda" in capsys.readouterr().out
    assert (
        main(["problems", "generate", "--family", "box_panda", "--count", "1", "--seed", "0", "--out", str(tmp_path)])
        == 0
    )
    # problem 1 does not depend on the count: the same bytes as the first of the two generated above
    assert _bytes(tmp_path) == {k: v for k, v in _bytes(root / "a").items() if "0001" in k}
    assert main(["problems", "generate", "--family", "nosuch", "--count", "1", "--out", str(tmp_path)]) == 2
    assert "valid" in capsys.readouterr().err
