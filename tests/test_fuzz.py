"""Property-based tests of the library's boundary: whatever a caller or a file gives, only a ``PlannerError``
subclass escapes, its message names the input, and a failure writes nothing.

The boundary: ``planner.solve`` (start/goal shapes and dtypes, NaN/inf, huge and tiny values, empty and misshapen
clouds, goals at and past the joint limits), ``planner.load_cloud`` on corrupted .ply/.pcd/.npy/.npz files,
``Robot.load`` on mangled URDFs, ``load_problems`` on mangled YAML and the CLI's arguments.

Sized for CI (derandomized, no example database, well under a minute on one core). ``docs/fuzz_long.py`` runs the
same tests for minutes with random seeds: ``FUZZ_SCALE`` multiplies every test's example count and ``FUZZ_RANDOM=1``
turns derandomization off; ``EXAMPLES`` counts the examples each test ran.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
import warnings
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import planner
from planner.errors import PlannerError

SCALE = float(os.environ.get("FUZZ_SCALE", "1"))
RANDOM = os.environ.get("FUZZ_RANDOM") == "1"
EXAMPLES: Counter = Counter()  # test name -> examples run (read by docs/fuzz_long.py)


def fuzz(examples: int) -> settings:
    """The CI settings: ``examples`` (times ``FUZZ_SCALE``), no deadline, derandomized unless ``FUZZ_RANDOM``."""
    return settings(
        max_examples=max(1, int(examples * SCALE)),
        deadline=None,
        derandomize=not RANDOM,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
    )


@contextlib.contextmanager
def only_planner_errors(*names: str):
    """The block may return or raise a ``PlannerError`` whose message names one of ``names``; NumPy's warnings are
    errors (a ComplexWarning means an input was silently changed)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", np.exceptions.ComplexWarning)
        try:
            yield
        except PlannerError as exc:
            message = str(exc)
            assert message, f"{type(exc).__name__} without a message"
            assert any(n in message for n in names), f"message names none of {names}: {message}"


def panda_robot():
    """The Panda (``Robot.load`` by name is cached)."""
    from planner.robot.arm import shared_robot

    return shared_robot("panda")


# --- planner.solve ------------------------------------------------------------------------------------------------

FREE_START = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])  # the Panda's ready pose
FREE_GOAL = np.array([0.5, -0.5, 0.2, -2.0, 0.1, 1.8, 0.5])

ODD_FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 5e-324, 1e-300, 1e300, 1.7976931348623157e308, np.nan, np.inf, -np.inf]),
)
DTYPES = st.sampled_from(
    [np.float64, np.float32, np.float16, np.int64, np.int8, np.uint8, np.bool_, np.complex128, "U4", "S4", "M8[s]"]
)


def _elements(dtype):
    kind = np.dtype(dtype).kind
    if kind == "f":
        return st.floats(width=8 * np.dtype(dtype).itemsize, allow_nan=True, allow_infinity=True)
    if kind == "c":
        return st.complex_numbers(max_magnitude=1e6)
    return None  # hypothesis's default elements for the dtype


arrays = DTYPES.flatmap(
    lambda dt: hnp.arrays(dt, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=9), elements=_elements(dt))
)
python_values = st.recursive(
    st.one_of(ODD_FLOATS, st.integers(), st.booleans(), st.none(), st.text(max_size=4), st.complex_numbers()),
    lambda inner: st.lists(inner, max_size=9) | st.tuples(inner, inner),
    max_leaves=20,
)
vectors = st.one_of(
    arrays,
    python_values,
    st.lists(ODD_FLOATS, min_size=7, max_size=7),  # the right length, odd values
    st.lists(st.integers(min_value=-(10**400), max_value=10**400), min_size=7, max_size=7),  # ints past float
    st.builds(lambda v: np.array(v, dtype=object), st.lists(st.one_of(ODD_FLOATS, st.none()), min_size=7, max_size=7)),
    st.just({}),
    st.just(b"1234567"),
)


def _valid_free(q) -> bool:
    """q would be planned: seven finite real numbers within the Panda's limits (too slow for hundreds of cases)."""
    try:
        arr = np.asarray(q)
        if arr.dtype.kind not in "iuf" or arr.shape != (7,):
            return False
        arr = arr.astype(float)
    except (TypeError, ValueError, OverflowError):
        return False
    robot = panda_robot()
    return bool(np.all(np.isfinite(arr)) and np.all((arr >= robot.limit_lower) & (arr <= robot.limit_upper)))


@fuzz(120)
@given(start=vectors)
def test_solve_start_of_any_shape_and_dtype(start):
    EXAMPLES["solve start"] += 1
    assume(not _valid_free(start))
    with only_planner_errors("start"):
        result = planner.solve(start, FREE_GOAL)
        assert not result.success and result.status == "invalid_start"


@fuzz(120)
@given(goal=vectors | arrays.map(lambda a: np.resize(a, (4, 4)) if a.size else a))
def test_solve_goal_of_any_shape_and_dtype(goal):
    EXAMPLES["solve goal"] += 1
    assume(not _valid_free(goal))
    with only_planner_errors("goal", "pose"):
        result = planner.solve(FREE_START, goal)
        assert not result.success


clouds = st.one_of(
    arrays,
    python_values,
    hnp.arrays(np.float64, st.tuples(st.integers(0, 40), st.sampled_from([0, 1, 2, 3, 4])), elements=ODD_FLOATS),
    hnp.arrays(
        np.float64, st.tuples(st.integers(0, 40), st.just(3)), elements=st.floats(-2.0, 2.0) | ODD_FLOATS
    ),  # (N, 3): finite, far, tiny
    st.just(np.zeros((0, 3))),
    st.just(np.zeros((0,))),
    st.just(np.full((5, 3), 1e300)),
)


@fuzz(120)
@given(cloud=clouds)
def test_solve_cloud_of_any_shape_and_dtype(cloud):
    """The cloud is checked and prepared (self filter, radius); the start is outside the limits so that no plan
    runs: the verdict is ``invalid_start`` or an error naming the cloud."""
    EXAMPLES["solve cloud"] += 1
    start = FREE_START.copy()
    start[0] = 10.0
    with only_planner_errors("pointcloud", "cloud"):
        result = planner.solve(start, FREE_GOAL, cloud)
        assert result.status == "invalid_start"


@fuzz(6)
@example(which=["upper"] + ["inside"] * 6, past=0.0)  # joint 1 at its limit: planned
@example(which=["inside"] * 6 + ["lower"], past=1e-3)  # joint 7 past its limit: invalid_goal
@given(
    which=st.lists(st.sampled_from(["lower", "upper", "inside"]), min_size=7, max_size=7),
    past=st.sampled_from([0.0, 1e-12, 1e-6, 1e-3, 0.5, 1e300]),
)
def test_solve_goal_at_and_past_the_joint_limits(which, past):
    """At a limit the goal is valid (planned, or failed with a status); past it by more than the tolerance it is
    ``invalid_goal``; never an exception."""
    EXAMPLES["solve goal at limits"] += 1
    robot = panda_robot()
    goal = np.where(
        np.array(which) == "lower",
        robot.limit_lower - past,
        np.where(np.array(which) == "upper", robot.limit_upper + past, FREE_GOAL),
    )
    with only_planner_errors("goal"):
        result = planner.solve(FREE_START, goal)
        if past > 1e-6 and set(which) != {"inside"}:
            assert result.status == "invalid_goal", result.status
        if past == 0.0 and which == ["upper"] + ["inside"] * 6:
            assert result.success, result.message


@fuzz(30)
@given(
    kwargs=st.fixed_dictionaries(
        {},
        optional={
            "robot": st.one_of(st.text(max_size=8), st.integers(), st.none(), st.just("x.urdf")),
            "scene": st.one_of(st.text(max_size=4), st.lists(st.integers(), min_size=1, max_size=2), st.integers()),
            "options": st.one_of(st.integers(), st.text(max_size=3), st.just({})),
            "attached": st.one_of(st.integers(), st.text(max_size=3), st.lists(st.integers(), min_size=1, max_size=2)),
            "constraints": st.one_of(
                st.integers(), st.text(min_size=1, max_size=3), st.lists(st.integers(), min_size=1, max_size=2)
            ),
            "approach": st.one_of(st.integers(), st.text(max_size=3)),
            "retreat": st.one_of(st.integers(), st.text(max_size=3)),
        },
    ).filter(bool)
)
def test_solve_keywords_of_the_wrong_type(kwargs):
    EXAMPLES["solve keywords"] += 1
    given = [v for v in kwargs.values() if isinstance(v, str) and len(v) >= 3]  # a message may name the value
    with only_planner_errors(*kwargs, *given, "robot"):
        planner.solve(FREE_START, FREE_GOAL, **kwargs)
        pytest.fail(f"solve accepted {kwargs}")


# --- planner.load_cloud --------------------------------------------------------------------------------------------


def _cloud_bytes(suffix: str, points: np.ndarray, ascii_text: bool) -> bytes:
    """A valid cloud file's bytes: written by ``save_cloud``, or an ASCII .ply / .pcd by hand."""
    if ascii_text and suffix == ".ply":
        head = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\nproperty float x\nproperty float y\n"
        body = "".join(f"{x} {y} {z}\n" for x, y, z in points)
        return (head + "property float z\nend_header\n" + body).encode()
    if ascii_text and suffix == ".pcd":
        head = (
            "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
            f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\nDATA ascii\n"
        )
        return (head + "".join(f"{x} {y} {z}\n" for x, y, z in points)).encode()
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"c{suffix}"
        planner.save_cloud(points, path)
        return path.read_bytes()


@st.composite
def corrupted_cloud(draw):
    """(suffix, bytes): a valid file of one format, then truncated, overwritten, spliced or replaced."""
    suffix = draw(st.sampled_from([".ply", ".pcd", ".npy", ".npz"]))
    n = draw(st.integers(0, 6))
    points = draw(hnp.arrays(np.float64, (n, 3), elements=st.floats(-3, 3) | ODD_FLOATS))
    data = bytearray(_cloud_bytes(suffix, points, draw(st.booleans())))
    how = draw(st.sampled_from(["truncate", "flip", "splice", "random", "header", "valid"]))
    if how == "truncate" and data:
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif how == "flip" and data:
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    elif how == "splice":
        at = draw(st.integers(0, len(data)))
        data[at:at] = draw(st.binary(max_size=64))
    elif how == "random":
        data = bytearray(draw(st.binary(max_size=512)))
    elif how == "header":  # a header line replaced by garbage or by a wrong value
        text = data.decode("latin-1").split("\n")
        i = draw(st.integers(0, max(0, min(len(text), 12) - 1)))
        text[i] = draw(
            st.sampled_from(
                [
                    "",
                    "element vertex 999999999999",
                    "element vertex -3",
                    "POINTS 999999999999",
                    "FIELDS a b c",
                    "DATA binary_compressed",
                    "SIZE 8 8",
                    "TYPE U U U",
                    "format binary_big_endian 1.0",
                    "property list uchar int x",
                    "\x93NUMPY",
                ]
            )
            | st.text(max_size=30)
        )
        data = bytearray("\n".join(text).encode("latin-1", errors="replace"))
    return suffix, bytes(data)


@fuzz(150)
@given(case=corrupted_cloud())
def test_load_cloud_of_a_corrupted_file(case):
    EXAMPLES["load_cloud corrupted"] += 1
    suffix, data = case
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"cloud{suffix}"
        path.write_bytes(data)
        with only_planner_errors(str(path)):
            points = planner.load_cloud(path)
            assert points.ndim == 2 and points.shape[1] == 3 and points.dtype == np.float64
            assert np.all(np.isfinite(points))
        assert sorted(os.listdir(folder)) == [path.name]  # loading writes nothing beside


ODD_PATHS = st.one_of(
    st.text(min_size=1, max_size=12).filter(lambda s: "/" not in s),
    st.sampled_from(["", ".", "a\x00b", "x" * 300, "x" * 5000, "nosuch/dir/f"]),
    st.integers(),
    st.none(),
    st.binary(max_size=8),
    st.lists(st.integers(), max_size=2),
)


@fuzz(40)
@given(name=ODD_PATHS, suffix=st.sampled_from(["", ".ply", ".npz", ".yaml", ".x"]))
def test_loaders_of_a_missing_or_odd_path(name, suffix):
    """A path that is not one (an int, None, bytes), is too long for the system, holds a NUL or names nothing."""
    EXAMPLES["loaders odd path"] += 1
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, name + suffix) if isinstance(name, str) else name
        for load, what in ((planner.load_cloud, "point-cloud file"), (planner.load_problems, "problem file")):
            with only_planner_errors(what, "problem file"):
                load(path)
                pytest.fail(f"{load.__name__} read {path!r}, which does not exist")
        with only_planner_errors("problem file"):
            planner.load_scene(path)
            pytest.fail(f"load_scene read {path!r}, which does not exist")
        assert os.listdir(folder) == []


# --- Robot.load ------------------------------------------------------------------------------------------------------

ROBOT_URDF = """<robot name="fuzzbot">
  <link name="base"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>
  <link name="l1"><collision><origin xyz="0 0 0.1" rpy="0 0 0"/>
    <geometry><cylinder radius="0.03" length="0.2"/></geometry></collision></link>
  <link name="l2"><collision><geometry><sphere radius="0.04"/></geometry></collision></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.2"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
</robot>
"""
URDF_VALUES = st.sampled_from(
    ["", "nan", "inf", "-1", "0", "1e308", "abc", "0 0", "1 2 3 4", "base", "l1", "fixed", "floating", "planar"]
) | st.text(max_size=8)


@st.composite
def mangled_urdf(draw) -> str:
    """The small robot's URDF with elements removed or duplicated, attributes set to odd values, or cut short."""
    import copy
    import xml.etree.ElementTree as ET

    root = ET.fromstring(ROBOT_URDF)
    for _ in range(draw(st.integers(1, 4))):
        elements = list(root.iter())
        element = draw(st.sampled_from(elements))
        how = draw(st.sampled_from(["remove", "attribute", "duplicate", "rename"]))
        parent = next((p for p in root.iter() if element in list(p)), None)
        if how == "remove" and parent is not None:
            parent.remove(element)
        elif how == "attribute" and element.attrib:
            key = draw(st.sampled_from(sorted(element.attrib)))
            element.set(key, draw(URDF_VALUES))
        elif how == "duplicate" and parent is not None:
            parent.append(copy.deepcopy(element))
        elif how == "rename":
            element.tag = draw(st.sampled_from(["link", "joint", "robot", "geometry", "mesh", "limit", "x"]))
    text = ET.tostring(root, encoding="unicode")
    if draw(st.booleans()) and draw(st.booleans()):
        text = text[: draw(st.integers(0, len(text)))]
    return text


ONE_LINK_URDF = (
    '<robot name="fuzzbot"><link name="base"><collision><geometry><box size="1 1 1"/></geometry></collision></link>'
    "</robot>"
)


@fuzz(80)
@example(text=ONE_LINK_URDF)  # issue 34: a bare IndexError once
@example(text=ROBOT_URDF.replace('type="revolute"', 'type="fixed"'))  # links and joints, none actuated
@given(text=mangled_urdf())
def test_robot_load_of_a_mangled_urdf(text):
    EXAMPLES["Robot.load mangled"] += 1
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzzbot.urdf"
        path.write_text(text)
        with only_planner_errors(str(path), "fuzzbot", "robot", "URDF", "urdf"):
            robot = planner.Robot.load(path)
            assert robot.n >= 1
        assert sorted(os.listdir(folder)) == ["fuzzbot.urdf"]


@fuzz(30)
@given(
    name=ODD_PATHS.filter(lambda n: not (isinstance(n, str) and len(n) > 255)), suffix=st.sampled_from(["", ".urdf"])
)
def test_robot_load_of_a_missing_or_odd_path(name, suffix):
    EXAMPLES["Robot.load odd path"] += 1
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, name + suffix) if isinstance(name, str) else name
        with only_planner_errors("robot", "URDF", "urdf"):
            planner.Robot.load(path)
            pytest.fail(f"Robot.load loaded {path!r}, which does not exist")


def test_robot_load_of_a_name_too_long():
    """Found by docs/fuzz_long.py: Path.is_file raised OSError (ENAMETOOLONG), not a RobotError."""
    with only_planner_errors("URDF", "urdf", "robot"):
        planner.Robot.load("x" * 5000 + ".urdf")
        pytest.fail("Robot.load loaded a file that cannot exist")


# --- load_problems ---------------------------------------------------------------------------------------------------

PROBLEMS = {
    "robot": "panda",
    "name": "fuzz",
    "pointcloud": {"density": 2000.0},
    "obstacles": [
        {"name": "box", "type": "box", "size": [0.2, 0.2, 0.2], "position": [0.5, 0, 0.3], "orientation": [0, 0, 0, 1]},
        {"name": "post", "type": "cylinder", "size": [0.6, 0.03], "position": [0.4, -0.3, 0.3]},
    ],
    "problems": [{"name": "p00", "start": FREE_START.tolist(), "goal": FREE_GOAL.tolist()}],
}
HUGE_INTS = st.sampled_from([10**400, -(10**400), 2**64, 2**1024]) | st.integers(-(10**400), 10**400)  # past float
YAML_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    HUGE_INTS,
    ODD_FLOATS,
    st.text(max_size=6),
    st.lists(st.one_of(ODD_FLOATS, st.integers(), HUGE_INTS, st.text(max_size=3)), max_size=8),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def _nodes(tree):
    """(container, key) for every value below ``tree`` (a dict/list nest), depth first."""
    items = tree.items() if isinstance(tree, dict) else enumerate(tree)
    for key, value in list(items):
        yield tree, key
        if isinstance(value, (dict, list)):
            yield from _nodes(value)


@st.composite
def mangled_problems(draw) -> str:
    """Our problem file with one to three nodes replaced, deleted or added, or its text cut or garbled."""
    import copy

    data = copy.deepcopy(PROBLEMS)
    for _ in range(draw(st.integers(1, 3))):
        nodes = list(_nodes(data))  # (container, key) of every value, leaves and branches alike
        if not nodes or draw(st.integers(0, 9)) == 0:
            data[draw(st.text(max_size=5))] = draw(YAML_VALUES)  # an unknown top-level key
            continue
        parent, key = draw(st.sampled_from(nodes))
        if draw(st.integers(0, 3)):
            parent[key] = draw(YAML_VALUES)
        elif isinstance(parent, dict):
            del parent[key]
        else:
            parent.pop(key)
    text = yaml.safe_dump(data, sort_keys=False)
    how = draw(st.sampled_from(["as is", "as is", "cut", "garble"]))
    if how == "cut":
        text = text[: draw(st.integers(0, len(text)))]
    elif how == "garble" and text:
        at = draw(st.integers(0, len(text) - 1))
        text = text[:at] + draw(st.text(min_size=1, max_size=6)) + text[at + 1 :]
    return text


@fuzz(150)
@given(text=mangled_problems())
def test_load_problems_of_mangled_yaml(text):
    EXAMPLES["load_problems mangled"] += 1
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzz.yaml"
        path.write_text(text, encoding="utf-8", errors="surrogateescape")
        with only_planner_errors(str(path)):
            problems = planner.load_problems(path)
            assert problems and all(p.start.shape == (7,) for p in problems)
        with only_planner_errors(str(path)):
            planner.load_scene(path)
        assert sorted(os.listdir(folder)) == ["fuzz.yaml"]


# --- the CLI ---------------------------------------------------------------------------------------------------------

TOKENS = st.sampled_from(
    ["", "-", "--", "nan", "inf", "-inf", "1e309", "-1", "0", "1", "0.5", "abc", "panda", "ur5", "x.urdf", "é"]
)
FLOAT = st.one_of(ODD_FLOATS.map(repr), st.floats(-4, 4).map(repr), TOKENS)  # mostly parsed by float()
INT = st.one_of(st.integers(-3, 60).map(str), TOKENS)


@st.composite
def cli_argv(draw, folder: str) -> tuple[list[str], list[str]]:
    """(argv, output paths it names): a command with random options, values odd or not; outputs go to ``folder``."""
    out = os.path.join(folder, "out")
    outputs: list[str] = []
    path = lambda name: os.path.join(folder, name)  # noqa: E731

    def output(suffixes):
        outputs.append(out + draw(st.sampled_from(suffixes)))
        return outputs[-1]

    def maybe(flag, values, p=4):
        return [flag, draw(values)] if draw(st.integers(0, p - 1)) == 0 else []

    command = draw(st.sampled_from(["plan", "plan", "plan", "ik", "problems", "export", "view", "junk"]))
    argv: list[str] = maybe("--threads", st.sampled_from(["-1", "0", "1", "x"]), 6)
    if command == "junk":
        return argv + draw(st.lists(st.text(max_size=6) | TOKENS, max_size=5)), outputs
    argv.append(command)
    if command == "plan":
        if draw(st.booleans()):  # a problem file
            argv.append(draw(st.sampled_from([path("ok.yaml"), path("bad.yaml"), "nosuch.yaml", "simple", folder])))
            argv += maybe("--index", INT, 2)
        else:  # a cloud and a start and goal
            argv += ["--cloud", draw(st.sampled_from([path("ok.npy"), path("bad.ply"), "none.pcd", folder]))]
            joints = st.lists(FLOAT, min_size=1, max_size=8)
            argv += ["--start", *draw(st.just(list(map(repr, FREE_START))) | joints)]
            argv += ["--goal", *draw(st.just(list(map(repr, FREE_GOAL))) | joints)]
        for flag in ("--rate", "--vel-scale", "--acc-scale", "--cloud-radius", "--upright", "--approach", "--retreat"):
            argv += maybe(flag, FLOAT, 6)
        argv += maybe("--attach", st.sampled_from(["box:0.05,0.05,0.1", "box:a,b", "cylinder:0.1,0.02@nolink", "x:1"]))
        argv += maybe("--robot", TOKENS, 6)
        argv += ["--out", output([".json", ".json", ".csv", ".npz", ".txt", ""])]
        argv += maybe("--json", st.sampled_from([out + "-summary.json", out + ".x"]))
        if argv[-2:-1] == ["--json"]:
            outputs.append(argv[-1])
        argv += maybe("--plot", st.sampled_from([out + ".png", out + ".jpg"]), 6)
        if argv[-2:-1] == ["--plot"]:
            outputs.append(argv[-1])
        if draw(st.integers(0, 5)) == 0:
            argv += ["--bag", path("bad.bag"), "--cloud-topic", draw(TOKENS), "--base-frame", draw(TOKENS)]
    elif command == "ik":
        argv += ["--pose", *draw(st.lists(FLOAT, min_size=7, max_size=7) | st.lists(FLOAT, max_size=8))]
        argv += maybe("--frame", TOKENS)
        argv += maybe("--robot", TOKENS)
        argv += maybe("--scene", st.sampled_from([path("bad.yaml"), "nosuch.yaml"]))
    elif command == "problems":
        argv.append(draw(st.sampled_from(["generate", "ranges", "x"])))
        if argv[-1] == "generate":
            argv += ["--family", draw(st.sampled_from(["box_panda", "nosuch", ""]))]
            argv += ["--count", draw(st.sampled_from(["-1", "0", "x", "1e3", "2.5"]))]
            argv += ["--seed", draw(st.sampled_from(["-1", "0", "x"]))]
            argv += ["--out", output(["", ".d"])]
    elif command == "export":
        argv += ["casadi", "--points", draw(st.sampled_from(["-1", "0", "x", "1.5", ""]))]
        argv += ["--out", output([".casadi", ".json", ""])]
        argv += maybe("--robot", TOKENS)
    elif command == "view":
        argv += [draw(st.sampled_from([path("bad.json"), "nosuch.json", folder]))]
        argv += ["--png", output([".png", ".jpg"])]
    if draw(st.integers(0, 5)) == 0:
        argv.insert(draw(st.integers(0, len(argv))), draw(TOKENS))  # a stray token anywhere
    return argv, outputs


def _cli_files(folder: str) -> None:
    """Inputs the argv strategy names: a one-problem file, a small cloud, and bad ones (a mangled problem file, a
    corrupted cloud, plan and bag garbage)."""
    problem = {**PROBLEMS, "obstacles": PROBLEMS["obstacles"][:1]}
    Path(folder, "ok.yaml").write_text(yaml.safe_dump(problem))
    np.save(Path(folder, "ok.npy"), np.random.default_rng(0).uniform([0.4, -0.3, 0.0], [0.6, 0.3, 0.1], (200, 3)))
    Path(folder, "bad.yaml").write_text("robot: panda\nobstacles: [{type: box, size: [1, 2]}]\nproblems: 3\n")
    Path(folder, "bad.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 5\nend_header\n1 2\n")
    Path(folder, "bad.json").write_text('{"q": [[1, 2], [3]], "joint_names": 5}')
    Path(folder, "bad.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(range(64)))


@fuzz(80)
@given(data=st.data())
def test_cli_with_random_arguments(data):
    """Exit 0 (done), 1 (a plan failed), 2 (bad input or usage) or 74 (I/O), never 70 (an internal error) and never
    a traceback; after an input error none of the outputs it names exists, after a failed plan not its --out."""
    from planner.tools.cli import EXIT_SOFTWARE, main

    EXAMPLES["cli argv"] += 1
    with tempfile.TemporaryDirectory() as folder:
        _cli_files(folder)
        argv, outputs = data.draw(cli_argv(folder))
        assume("simple" not in argv or "--index" in argv)  # the bundled simple file plans 50 problems
        stderr = io.StringIO()
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
            code = main(argv)
        text = stderr.getvalue()
        EXAMPLES[f"cli exit {code}"] += 1
        assert code != EXIT_SOFTWARE and "Traceback" not in text, f"{argv}: exit {code}\n{text}"
        assert code in (0, 1, 2, 74), f"{argv}: exit {code}\n{text}"
        written = [p for p in outputs if os.path.exists(p)]
        if code in (2, 74):
            assert not written, f"{argv}: exit {code} but wrote {written}\n{text}"
        if code == 1 and outputs and "plan" in argv and "--bag" not in argv:
            assert outputs[0] not in written, f"{argv}: the plan failed but wrote {outputs[0]}\n{text}"


def test_cli_plan_with_a_corrupted_bag_is_an_input_error(tmp_path):
    """Found by docs/fuzz_long.py: a bag rosbags cannot open was exit 70 (AnyReaderError), not an input error."""
    from planner.tools.cli import main

    _cli_files(str(tmp_path))
    argv = ["plan", str(tmp_path / "ok.yaml"), "--out", str(tmp_path / "out.json"), "--bag", str(tmp_path / "bad.bag")]
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
        code = main([*argv, "--cloud-topic", "/points", "--base-frame", "base"])
    assert code == 2, stderr.getvalue()
    assert "bad.bag" in stderr.getvalue() and not (tmp_path / "out.json").exists()


@pytest.mark.parametrize(
    "flag, value",
    [("--rate", "1e300"), ("--rate", "1e9"), ("--vel-scale", "5e-324"), ("--acc-scale", "1e-300")],
)
def test_cli_plan_with_a_rate_or_scale_that_would_fill_memory_is_an_input_error(tmp_path, flag, value):
    """Found by docs/fuzz_long.py (the process reached 20 GB): a rate of 1e9 Hz or a velocity scale of 5e-324
    asked for billions of samples (MemoryError, exit 70), an acceleration scale of 1e-300 failed in TOPP-RA."""
    from planner.tools.cli import main

    _cli_files(str(tmp_path))
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
        code = main(["plan", str(tmp_path / "ok.yaml"), "--out", str(tmp_path / "out.json"), flag, value])
    assert code == 2, stderr.getvalue()
    assert flag.strip("-").replace("-", "_") in stderr.getvalue() and not (tmp_path / "out.json").exists()


def test_a_trajectory_past_the_sample_limit_is_an_input_error():
    from planner.planning import timing

    with pytest.raises(planner.InputError, match="samples"):
        timing._check_samples(3600.0, 1000.0)
    timing._check_samples(10.0, 1000.0)
