"""Faults a careful user meets, probed as a reviewer would (issue 18): threads sharing one robot and one scene,
writes cut short, corrupt or inconsistent model files, command-line mistakes and edge values. Each test can fail:
it names the fault and checks the outcome the README's reliability table promises.

Model files: each test corrupts a copy of the shipped Panda model folder and loads it with
``load_model(folder=...)``. Command-line errors are one stderr line ``planner <command>: error: <message>`` with
a non-zero exit code and no traceback; output paths are checked before planning; a failed plan never replaces a
file. Edge values raise a specific ``PlannerError`` saying what was given and what is valid. Planning is stubbed
wherever the planner itself is not what is tested."""

import json
import logging
import os
import re
import shutil
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import planner
from planner import validate
from planner.errors import InputError, ModelError, PlannerError, RobotError
from planner.learned.model import CollisionModel, load_model, warn_if_no_selfcollision
from planner.learned.sdf.network import LinkSDF
from planner.learned.sdf.store import SDF_ARRAYS, SDF_META, load_sdf, save_sdf
from planner.learned.selfcollision import SC_ARRAYS, SC_META
from planner.planning.result import PlanResult
from planner.resources import models_dir, problems_dir
from planner.tools import cli
from planner.tools.cli import build_parser
from planner.world.cloud import CloudCollision
from planner.world.collision import SceneCollision
from planner.world.scene import as_scene, load_mbm_family, load_problems

# --- threads ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def simple_problems():
    return load_problems(problems_dir() / "simple.yaml")


@pytest.fixture(scope="module")
def seeded_problems():
    """Four MotionBenchMaker problems that need an OMPL seed (its seed generator is process-wide), fast ones."""
    root = problems_dir() / "motionbenchmaker"
    picks = [("bookshelf_thin_panda", 0), ("box_panda", 2), ("bookshelf_small_panda", 2), ("bookshelf_thin_panda", 1)]
    return [load_mbm_family(root / family)[index] for family, index in picks]


@pytest.fixture
def short_switch_interval():
    """Python switches threads every microsecond: a check that reads state another thread wrote shows up."""
    before = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    yield
    sys.setswitchinterval(before)


def _solve(problem):
    return planner.solve(problem.start, problem.goal, robot=problem.robot, scene=problem.scene)


@pytest.mark.parametrize("threads", [2, 4])
def test_threads_solving_at_once_give_the_one_thread_results(seeded_problems, threads, short_switch_interval):
    problems = seeded_problems[:threads]
    sys.setswitchinterval(0.005)
    alone = [_solve(p) for p in problems]
    sys.setswitchinterval(1e-5)
    with ThreadPoolExecutor(threads) as pool:
        together = list(pool.map(_solve, problems))
    for p, a, b in zip(problems, alone, together):
        assert a.success and b.success, p.name
        assert a.status == b.status
        np.testing.assert_array_equal(b.q, a.q, err_msg=f"{p.name}: a concurrent solve gave another path")
        assert b.min_clearance == a.min_clearance


def test_exact_checks_never_pass_a_colliding_configuration_under_threads(panda, simple_problems, short_switch_interval):
    """4 threads share one cloud checker, one scene checker and the robot's exact distance; each checks a
    fixed set of known colliding and free configurations in its own random order."""
    scene = simple_problems[0].scene
    cloud = scene.pointcloud(count=3000, seed=0)
    cloud_check, scene_check = CloudCollision(panda, cloud), SceneCollision(panda, scene.obstacles)
    Q = panda.random_configurations(300, np.random.default_rng(0))
    sys.setswitchinterval(0.005)  # the references, one thread
    cloud_free = np.array([cloud_check.valid(q) for q in Q])
    scene_hit = np.array([scene_check.collides(q) for q in Q])
    distance = np.array([panda.exact_distance(q, cloud[:200]).min() for q in Q])
    assert 10 < (~cloud_free).sum() < len(Q) - 10 and 10 < scene_hit.sum() < len(Q) - 10  # both kinds present
    sys.setswitchinterval(1e-6)
    calls, wrong = 600, {"cloud false pass": 0, "cloud false alarm": 0, "scene": 0, "distance": 0}
    lock = threading.Lock()

    def work(seed: int) -> None:
        local = dict.fromkeys(wrong, 0)
        for i in np.random.default_rng(seed).integers(0, len(Q), calls):
            free = cloud_check.valid(Q[i])
            local["cloud false pass"] += bool(free and not cloud_free[i])
            local["cloud false alarm"] += bool(not free and cloud_free[i])
            local["scene"] += bool(scene_check.collides(Q[i]) != scene_hit[i])
            local["distance"] += bool(panda.exact_distance(Q[i], cloud[:200]).min() != distance[i])
        with lock:
            for key, count in local.items():
                wrong[key] += count

    workers = [threading.Thread(target=work, args=(seed,)) for seed in range(4)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert wrong == dict.fromkeys(wrong, 0), f"{4 * calls} calls per check"


# --- writes cut short ----------------------------------------------------------------------------------


def _plan(n: int = 7) -> planner.PlanResult:
    q = np.linspace(np.zeros(n), np.full(n, 0.3), 5)
    names = [f"j{i}" for i in range(n)]
    return planner.PlanResult(True, "success", q, np.linspace(0, 1, 5), names, 0.05, 0.1)


def _writers(tmp_path):
    """(name, target, write): every kind of file the library writes, each writing new content."""
    from planner.files import save_figure, write_json
    from planner.world.cloudio import save_cloud
    from planner.world.scene import save_problems

    def figure(path):
        from matplotlib.figure import Figure

        fig = Figure()
        fig.subplots().plot([0, 1], [1, 0])
        save_figure(fig, path)

    problems = load_problems(problems_dir() / "simple.yaml")[:2]
    return [
        ("plan json", tmp_path / "plan.json", lambda p: _plan().save(p)),
        ("plan csv", tmp_path / "plan.csv", lambda p: _plan().save(p)),
        ("plan npz", tmp_path / "plan.npz", lambda p: _plan().save(p)),
        ("cloud ply", tmp_path / "cloud.ply", lambda p: save_cloud(np.ones((50, 3)), p)),
        ("cloud npz", tmp_path / "cloud.npz", lambda p: save_cloud(np.ones((50, 3)), p)),
        ("benchmark json", tmp_path / "bench.json", lambda p: write_json(p, {"rows": list(range(100))})),
        ("problems yaml", tmp_path / "problems.yaml", lambda p: save_problems(p, problems)),
        ("figure png", tmp_path / "plot.png", figure),
    ]


class CutShortError(Exception):
    pass


def _raise(*args, **kwargs):
    raise CutShortError("cut here")


STAGES = {"while writing": None, "at fsync": "fsync", "at chmod": "chmod", "at rename": "replace"}


@pytest.mark.parametrize("stage", list(STAGES))
def test_a_write_cut_short_at_any_point_leaves_the_old_file(tmp_path, monkeypatch, stage):
    import os

    for name, target, write in _writers(tmp_path):
        target.write_bytes(b"the good old file\n")
        with monkeypatch.context() as patch:
            attr = STAGES[stage]
            if attr is not None:
                patch.setattr(os, attr, _raise)
            else:  # the file the writer gets takes 10 bytes, then fails as a full disk does
                patch.setattr(os, "fdopen", _failing_fdopen(os.fdopen))
            with pytest.raises((CutShortError, planner.PlannerError, OSError)):
                write(target)
        assert target.read_bytes() == b"the good old file\n", f"{name}: {stage} replaced the good file"
        leftovers = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("."))
        assert leftovers == [], f"{name}: {stage} left temporaries {leftovers}"


def _failing_fdopen(real_fdopen):
    """``os.fdopen`` whose file accepts 10 bytes, then raises as a full disk would."""

    def fdopen(fd, mode="r", *args, **kwargs):
        f = real_fdopen(fd, mode, *args, **kwargs)
        write, written = f.write, [0]

        def limited(data):
            written[0] += len(data)
            if written[0] > 10:
                raise CutShortError("disk full")
            return write(data)

        f.write = limited
        return f

    return fdopen


def test_every_writer_writes_when_nothing_fails(tmp_path):
    for name, target, write in _writers(tmp_path):
        write(target)
        assert target.stat().st_size > 10, name
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


# --- model files ---------------------------------------------------------------------------------------


@pytest.fixture
def folder(tmp_path) -> Path:
    """A copy of the shipped Panda model, to corrupt."""
    dst = tmp_path / "panda"
    shutil.copytree(models_dir() / "panda", dst)
    return dst


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _rewrite_npz(path: Path, edit) -> None:
    arrays = _arrays(path)
    edit(arrays)
    np.savez(path, **arrays)


def _rewrite_json(path: Path, edit) -> None:
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta, indent=2))


def _refused(folder: Path, filename: str, what: str) -> str:
    """load_model fails with a ModelError naming ``folder / filename`` and matching ``what``; the message."""
    with pytest.raises(ModelError, match=re.escape(str(folder / filename)) + ".*" + what) as err:
        load_model("panda", folder=folder)
    return str(err.value)


def test_shipped_models_load():
    for robot in ("panda", "ur5"):
        model = load_model(robot)
        assert model.selfcollision is not None and len(model.meta["arrays_sha256"]) == 64


# --- sdf.npz --------------------------------------------------------------------------------
def test_truncated_npz(folder):
    path = folder / SDF_ARRAYS
    path.write_bytes(path.read_bytes()[:-5000])
    _refused(folder, SDF_ARRAYS, "truncated or corrupt .npz")


def test_garbage_npz(folder):
    (folder / SDF_ARRAYS).write_bytes(b"\x00garbage" * 500)
    _refused(folder, SDF_ARRAYS, "not an .npz archive")


def test_flipped_byte_npz(folder):
    path = folder / SDF_ARRAYS
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside a weight array: the zip CRC or the checksum catches it
    path.write_bytes(bytes(data))
    _refused(folder, SDF_ARRAYS, "corrupt|do not belong together")


def test_npz_missing_key(folder):
    _rewrite_npz(folder / SDF_ARRAYS, lambda a: a.pop("b1"))
    _refused(folder, SDF_ARRAYS, "array\\(s\\) b1 missing")


def test_npz_wrong_shape(folder):
    _rewrite_npz(folder / SDF_ARRAYS, lambda a: a.update(W1=a["W1"][:, :, :32]))
    msg = _refused(folder, SDF_ARRAYS, re.escape("W1 has shape (9, 64, 32), expected (9, 64, 64)"))
    assert "sdf.json architecture" in msg and "hidden 64" in msg


def test_npz_mixed_dtype(folder):
    _rewrite_npz(folder / SDF_ARRAYS, lambda a: a.update(W1=a["W1"].astype(np.float64)))
    _refused(folder, SDF_ARRAYS, "W1 has dtype float64")


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_npz_non_finite_weight(folder, value):
    _rewrite_npz(folder / SDF_ARRAYS, lambda a: a["W1"].__setitem__((2, 3, 4), value))
    _refused(folder, SDF_ARRAYS, re.escape("W1 holds 1 NaN/inf value(s), the first at (2, 3, 4)"))


def test_arrays_replaced_beside_stale_metadata(folder):
    _rewrite_npz(folder / SDF_ARRAYS, lambda a: a.update(W1=a["W1"] * 1.01))
    _refused(folder, SDF_ARRAYS, "do not belong together")


def test_metadata_replaced_beside_other_arrays(folder, panda, tmp_path):
    """The reverse: a consistent pair's metadata copied over another pair's."""
    net, _ = load_sdf(folder, panda)
    net.weights[1].data *= 1.01
    save_sdf(net, panda, {}, tmp_path / "other")
    shutil.copy(tmp_path / "other" / SDF_META, folder / SDF_META)
    _refused(folder, SDF_ARRAYS, "do not belong together")


# --- sdf.json -------------------------------------------------------------------------------
def test_metadata_invalid_json(folder):
    (folder / SDF_META).write_text('{"robot": "panda",')
    _refused(folder, SDF_META, "not valid JSON")


def test_metadata_not_an_object(folder):
    (folder / SDF_META).write_text("[1, 2, 3]")
    _refused(folder, SDF_META, "must be a JSON object")


def test_metadata_without_architecture(folder):
    _rewrite_json(folder / SDF_META, lambda m: m.pop("architecture"))
    _refused(folder, SDF_META, "no 'architecture'")


def test_metadata_names_another_activation(folder):
    _rewrite_json(folder / SDF_META, lambda m: m["architecture"].update(activation="silu"))
    _refused(folder, SDF_META, "activation is 'silu', but sdf.npz was saved with activation 'relu'")


def test_metadata_names_an_unknown_activation(folder):
    _rewrite_json(folder / SDF_META, lambda m: m["architecture"].update(activation="tanh"))
    _refused(folder, SDF_META, "'tanh' is not a known activation")


def test_metadata_hidden_disagrees_with_arrays(folder):
    _rewrite_json(folder / SDF_META, lambda m: m["architecture"].update(hidden=32))
    _refused(folder, SDF_ARRAYS, re.escape("expected (9, 3, 32) from sdf.json architecture"))


def test_metadata_without_checksum(folder):
    _rewrite_json(folder / SDF_META, lambda m: m.pop("arrays_sha256"))
    _refused(folder, SDF_META, "no arrays_sha256: written by an older version")


# --- the self-collision part ------------------------------------------------------------------
def test_missing_selfcollision_npz(folder):
    (folder / SC_ARRAYS).unlink()
    _refused(folder, SC_ARRAYS, "is missing")


def test_explicitly_no_selfcollision(folder, caplog):
    (folder / SC_ARRAYS).unlink()
    (folder / SC_META).unlink()
    _rewrite_json(folder / SDF_META, lambda m: m.update(selfcollision=False))
    model = load_model("panda", folder=folder)
    assert model.selfcollision is None
    with caplog.at_level(logging.WARNING, logger="planner.learned.model"):
        warn_if_no_selfcollision(model)
        warn_if_no_selfcollision(model)
    assert len([r for r in caplog.records if "no self-collision part" in r.message]) == 1


def test_selfcollision_npz_truncated(folder):
    path = folder / SC_ARRAYS
    path.write_bytes(path.read_bytes()[:1000])
    _refused(folder, SC_ARRAYS, "truncated or corrupt .npz")


def test_selfcollision_npz_missing_key(folder):
    _rewrite_npz(folder / SC_ARRAYS, lambda a: a.pop("gamma"))
    _refused(folder, SC_ARRAYS, "array\\(s\\) gamma missing")


def test_selfcollision_npz_wrong_shape(folder):
    _rewrite_npz(folder / SC_ARRAYS, lambda a: a.update(dual_coef=a["dual_coef"][:-1]))
    _refused(folder, SC_ARRAYS, "dual_coef has shape \\(16879,\\), expected \\(16880,\\)")


def test_selfcollision_npz_nan(folder):
    _rewrite_npz(folder / SC_ARRAYS, lambda a: a["support_vectors"].__setitem__((5, 1), np.nan))
    _refused(folder, SC_ARRAYS, "support_vectors holds 1 NaN/inf")


def test_selfcollision_arrays_replaced(folder):
    _rewrite_npz(folder / SC_ARRAYS, lambda a: a.update(threshold=a["threshold"] + 0.1))
    _refused(folder, SC_ARRAYS, "do not belong together")


def test_selfcollision_metadata_invalid(folder):
    (folder / SC_META).write_text("[]")
    _refused(folder, SC_META, "must be a JSON object")


# --- writing ------------------------------------------------------------------------------------
def test_save_load_round_trip_and_selfcollision_flag(folder, panda, tmp_path, rng):
    shipped = load_model("panda", folder=folder)
    out = tmp_path / "fresh"
    meta = save_sdf(shipped.net.cpu(), panda, {"note": 1}, out)
    assert meta["selfcollision"] is False and json.loads((out / SDF_META).read_text()) == meta
    fresh = load_model("panda", folder=out)
    assert fresh.selfcollision is None and fresh.meta["note"] == 1
    for key, value in shipped.net.to_arrays().items():
        np.testing.assert_array_equal(fresh.net.to_arrays()[key], value)
    shipped.selfcollision.save(out)  # the sdf.json beside it now expects the part
    assert json.loads((out / SDF_META).read_text())["selfcollision"] is True
    q, points = panda.random_configurations(1, rng)[0], rng.uniform(-1, 1, (20, 3))
    np.testing.assert_allclose(load_model("panda", folder=out).distance(q, points), shipped.distance(q, points))
    (out / SC_ARRAYS).unlink()
    _refused(out, SC_ARRAYS, "is missing")


def _failing_replace(monkeypatch, fail_at: int) -> None:
    """``os.replace`` raises at its ``fail_at``-th call (1-based): an interrupted save."""
    real, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == fail_at:
            raise OSError(28, "No space left on device")
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)


def test_interrupted_arrays_write_keeps_previous_model(folder, panda, monkeypatch):
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    model = load_model("panda", folder=folder)
    model.net.weights[1].data *= 1.01
    _failing_replace(monkeypatch, 1)
    with pytest.raises(OSError, match="No space"):
        save_sdf(model.net.cpu(), panda, {}, folder)
    monkeypatch.undo()
    _failing_replace(monkeypatch, 1)
    with pytest.raises(OSError, match="No space"):
        model.selfcollision.save(folder)
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # no temporaries either
    load_model("panda", folder=folder)


def test_interrupted_metadata_write_is_refused_not_mixed(folder, panda, monkeypatch):
    net, _ = load_sdf(folder, panda)
    net.weights[1].data *= 1.01
    _failing_replace(monkeypatch, 2)  # the arrays are replaced, the metadata is not
    with pytest.raises(OSError, match="No space"):
        save_sdf(net, panda, {}, folder)
    monkeypatch.undo()
    assert sorted(p.name for p in folder.iterdir()) == sorted([SDF_ARRAYS, SDF_META, SC_ARRAYS, SC_META])
    _refused(folder, SDF_ARRAYS, "do not belong together")


def test_from_arrays_refuses_bad_input(folder, panda):
    arrays = load_sdf(folder, panda)[0].to_arrays()
    with pytest.raises(ModelError, match="activation 'tanh'"):
        LinkSDF.from_arrays(arrays, "tanh")
    with pytest.raises(ModelError, match="W0 missing"):
        LinkSDF.from_arrays({k: v for k, v in arrays.items() if k != "W0"}, "relu")


# --- the command line ------------------------------------------------------------------------
def test_train_never_writes_the_shipped_folder_by_default(monkeypatch, tmp_path):
    import planner.learned.sdf.pipeline as pipeline

    written = []

    def train(robot, folder, *args, **kwargs):
        written.append(folder)
        return {"training": {}, "selfcollision": False}

    monkeypatch.setattr(pipeline, "train_sdf_model", train)
    monkeypatch.chdir(tmp_path)
    args = build_parser().parse_args(["train", "sdf"])
    assert args.func(args) == 0 and written == [Path("out/models/panda")]
    shipped = models_dir() / "panda"
    args = build_parser().parse_args(["train", "sdf", "--out", str(shipped)])
    with pytest.raises(PlannerError, match="--replace-shipped"):
        args.func(args)
    args = build_parser().parse_args(["train", "sdf", "--replace-shipped"])
    assert args.func(args) == 0 and written[-1] == shipped
    assert len(written) == 2


def test_eval_record_keeps_the_checksum_valid(folder, monkeypatch):
    import planner.learned.sdf.evaluate as evaluate

    monkeypatch.setattr(evaluate, "evaluate_sdf", lambda *a, **k: {"rmse_near_cm": 0.5})
    args = build_parser().parse_args(["eval", "sdf", "--model", str(folder), "--record"])
    assert args.func(args) == 0
    model = load_model("panda", folder=folder)
    assert model.meta["accuracy"] == {"rmse_near_cm": 0.5} and model.selfcollision is not None
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]
    assert isinstance(model, CollisionModel)


# --- the command line and edge values ------------------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
SIMPLE = str(ROOT / "problems" / "simple.yaml")  # 50 problems, Panda
UR5 = str(ROOT / "problems" / "ur5_shelf.yaml")  # 10 problems, UR5
PANDA_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code: int, err: str, command: str = "plan") -> str:
    """The error contract: non-zero exit, exactly one stderr line ``planner <command>: error: ...``."""
    assert code != 0
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"planner {command}: error: "), err
    return lines[0]


def failed(*args, **kwargs) -> PlanResult:
    return PlanResult.failure("seed_failed", "no collision-free seed in 3 attempts", PANDA_JOINTS, {"total": 0.01})


@pytest.fixture
def no_planning(monkeypatch):
    """Planning must not start: the checks under test come first."""

    def refuse(*args, **kwargs):
        raise AssertionError("solve was called: the check should have come before planning")

    monkeypatch.setattr("planner.planning.solver.solve", refuse)


@pytest.fixture
def failing_plan(monkeypatch):
    """Every plan fails at once (a seed failure), without planning."""
    monkeypatch.setattr("planner.planning.solver.solve", failed)


# --- item 3: a failed plan never replaces a good file -----------------------------------------------------


@pytest.mark.parametrize("suffix", [".json", ".csv", ".npz"])
def test_a_failed_plan_leaves_an_existing_plan_file_as_it_was(capsys, tmp_path, failing_plan, suffix):
    good = tmp_path / f"g{suffix}"
    good.write_bytes(b"a good plan from an earlier run")
    code, out, _ = run(capsys, "plan", SIMPLE, "--index", "3", "--out", str(good))
    assert code == 1
    assert good.read_bytes() == b"a good plan from an earlier run"
    note = [line for line in out.splitlines() if "not written" in line]
    assert len(note) == 1 and "seed_failed" in note[0] and "--save-failures" in note[0]


def test_save_failures_writes_the_failed_plan_with_its_status(capsys, tmp_path, failing_plan):
    csv_path, json_path = tmp_path / "f.csv", tmp_path / "f.json"
    code, _, _ = run(capsys, "plan", SIMPLE, "--index", "3", "--out", str(csv_path), "--save-failures")
    assert code == 1
    lines = csv_path.read_text().splitlines()
    assert lines[0] == "# status: seed_failed success: false" and lines[1].startswith("t,panda_joint1")
    run(capsys, "plan", SIMPLE, "--index", "3", "--out", str(json_path), "--save-failures")
    back = PlanResult.load(json_path)
    assert not back.success and back.status == "seed_failed"


def test_a_csv_plan_starts_with_its_status(tmp_path):
    rows = np.column_stack([np.linspace(0, 1, 3), np.zeros((3, 7))])
    ok = PlanResult(True, "success", rows[:, 1:], rows[:, 0], PANDA_JOINTS, 0.01, 0.5)
    lines = ok.save(tmp_path / "ok.csv").read_text().splitlines()
    assert lines[0] == "# status: success success: true"
    table = np.loadtxt(tmp_path / "ok.csv", delimiter=",", skiprows=2)  # the comment, then the column names
    assert table.shape == (3, 8)


# --- item 5: the command line ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("option", "value", "words"),
    [
        ("--out", "plan.txt", ["'.txt'", ".json, .csv, .npz"]),
        ("--out", "plan", ["no suffix", ".json, .csv, .npz"]),
        ("--json", "summary.yaml", ["--json", "'.yaml'", ".json"]),
        ("--plot", "trajectory.jpg", ["--plot", "'.jpg'", ".png"]),
    ],
)
def test_output_suffixes_are_checked_before_planning(capsys, tmp_path, no_planning, option, value, words):
    argv = ["plan", SIMPLE, "--index", "0", "--out", str(tmp_path / "p.json"), option, str(tmp_path / value)]
    line = assert_one_line_error(*run(capsys, *argv)[::2])
    assert all(w in line for w in words), line


@pytest.mark.parametrize("option", ["--out", "--json", "--plot"])
def test_an_existing_folder_is_no_output_file(capsys, tmp_path, no_planning, option):
    folder = tmp_path / "a_folder.json" if option != "--plot" else tmp_path / "a_folder.png"
    folder.mkdir()
    argv = ["plan", SIMPLE, "--index", "0", option, str(folder)]
    if option != "--out":
        argv += ["--out", str(tmp_path / "p.json")]
    line = assert_one_line_error(*run(capsys, *argv)[::2])
    assert "existing folder" in line and str(folder) in line


@pytest.mark.parametrize("target", ["/proc/version/x.json", "/proc/x.json"])
def test_an_unwritable_out_fails_before_planning(capsys, no_planning, target):
    line = assert_one_line_error(*run(capsys, "plan", SIMPLE, "--index", "0", "--out", target)[::2])
    assert target in line


def test_out_below_a_file_is_refused(capsys, tmp_path, no_planning):
    (tmp_path / "file").write_text("x")
    target = tmp_path / "file" / "sub" / "p.json"
    line = assert_one_line_error(*run(capsys, "plan", SIMPLE, "--out", str(target))[::2])
    assert "is a file, not a folder" in line


def test_index_out_of_range_names_the_valid_range(capsys, no_planning, tmp_path):
    line = assert_one_line_error(*run(capsys, "plan", SIMPLE, "--index", "99", "--out", str(tmp_path / "p.json"))[::2])
    assert "--index 99" in line and "50 problem(s)" in line and "0 to 49" in line


def test_threads_zero_is_a_one_line_error(capsys):
    line = assert_one_line_error(*run(capsys, "plan", SIMPLE, "--threads", "0")[::2])
    assert "--threads must be >= 1" in line and "got 0" in line


def test_a_usage_error_is_one_line(capsys):
    code, _, err = run(capsys, "plan", SIMPLE, "--index", "two")
    line = assert_one_line_error(code, err)
    assert code == 2 and "--index" in line and "'two'" in line
    assert run(capsys, "plan", "--help")[0] == 0


def test_robot_option_must_match_the_problem_file(capsys, no_planning, tmp_path):
    line = assert_one_line_error(
        *run(capsys, "plan", SIMPLE, "--index", "0", "--robot", "ur5", "--out", str(tmp_path / "p.json"))[::2]
    )
    assert line.endswith(f"problem file {SIMPLE} is for robot 'panda', --robot says 'ur5'"), line


def test_without_robot_the_problem_files_robot_plans(capsys, monkeypatch, tmp_path):
    asked = []

    def record(start, goal, cloud=None, *, robot, **kwargs):
        asked.append(robot)
        return PlanResult.failure("seed_failed", "stub", [f"j{i}" for i in range(len(start))], {"total": 0.0})

    monkeypatch.setattr("planner.planning.solver.solve", record)
    run(capsys, "plan", UR5, "--index", "0", "--out", str(tmp_path / "p.json"))
    run(capsys, "plan", UR5, "--index", "0", "--robot", "ur5", "--out", str(tmp_path / "p.json"))
    assert asked == ["ur5", "ur5"]


@pytest.mark.parametrize(
    ("raised", "code", "words"),
    [
        (RuntimeError("boom"), 70, "internal error: RuntimeError: boom (run with --debug for the traceback)"),
        (
            OSError(28, "No space left on device", "/full/disk/p.json"),
            74,
            "No space left on device: '/full/disk/p.json'",
        ),
        (KeyboardInterrupt(), 130, "interrupted"),
        (InputError("first line\nsecond line"), 2, "first line second line"),
    ],
)
def test_every_exception_is_one_line_and_an_exit_code(capsys, monkeypatch, tmp_path, raised, code, words):
    def explode(*args, **kwargs):
        raise raised

    monkeypatch.setattr("planner.planning.solver.solve", explode)
    got, _, err = run(capsys, "plan", SIMPLE, "--index", "0", "--out", str(tmp_path / "p.json"))
    line = assert_one_line_error(got, err)
    assert got == code and line.endswith(words), line


def test_debug_prints_the_traceback_before_the_line(capsys, monkeypatch, tmp_path):
    def explode(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr("planner.planning.solver.solve", explode)
    for argv in (["--debug", "plan"], ["plan", "--debug"]):  # before or after the command, like --threads
        code, _, err = run(capsys, *argv, SIMPLE, "--index", "0", "--out", str(tmp_path / "p.json"))
        assert code == 70 and "Traceback" in err and "RuntimeError: boom" in err
        assert err.splitlines()[-1] == "planner plan: error: internal error: RuntimeError: boom"


def test_other_commands_check_their_outputs_first(capsys, tmp_path, monkeypatch):
    (tmp_path / "file").write_text("x")
    line = assert_one_line_error(*run(capsys, "demo", "--out", str(tmp_path / "file"))[::2], command="demo")
    assert "existing file" in line
    monkeypatch.setattr("planner.bench.distance.bench_distance", lambda **k: pytest.fail("the bench ran"))
    (tmp_path / "results.json").mkdir()
    argv = ["bench", "distance", "--json", str(tmp_path / "results.json")]
    line = assert_one_line_error(*run(capsys, *argv)[::2], command="bench")
    assert "existing folder" in line
    line = assert_one_line_error(*run(capsys, "view", "p.json", "--png", "x.jpg")[::2], command="view")
    assert "'.jpg'" in line and ".png" in line
    line = assert_one_line_error(*run(capsys, "react", "1", "--out", "/proc/version/r.json")[::2], command="react")
    assert "/proc/version" in line


# --- item 6: edge values --------------------------------------------------------------------------------


def test_a_urdf_without_collision_geometry_is_a_robot_error(tmp_path):
    urdf = tmp_path / "visual_only.urdf"
    urdf.write_text(
        """<?xml version="1.0"?>
<robot name="visual_only">
  <link name="base"/>
  <link name="arm"><visual><geometry><box size="0.1 0.1 0.1"/></geometry></visual></link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>
"""
    )
    with pytest.raises(RobotError, match=r"visual_only.urdf has no collision geometry: none of its 2 links"):
        planner.Robot.load(urdf)


RAGGED = [[0.0, 0.0, 0.0], [1.0, 2.0]]


def test_ragged_points_are_an_input_error():
    for check in (validate.points, validate.cloud):
        with pytest.raises(InputError, match=r"ragged list of 2 rows \(row lengths 2, 3\)"):
            check(RAGGED)
    with pytest.raises(InputError, match="ragged"):
        validate.configurations([[0.0] * 7, [0.0] * 6], 7)
    with pytest.raises(InputError, match=r"pointcloud must be numeric with shape \(N, 3\); got a ragged list"):
        planner.solve(np.zeros(7), np.zeros(7), pointcloud=RAGGED)


def test_points_beyond_the_workspace_bound_are_refused_by_solve():
    assert validate.WORKSPACE_BOUND_M == 1e3
    sentinel = float(np.finfo(np.float32).max)
    cloud = np.array([[0.5, 0.0, 0.3], [sentinel] * 3, [0.0, 1e15, 0.0]])
    with pytest.raises(InputError, match=r"2 point\(s\) farther than 1000 m .* point 1 = \[3\.40282e\+38"):
        planner.solve(np.zeros(7), np.zeros(7), pointcloud=cloud)
    assert len(validate.cloud(np.array([[999.0, 0.0, 0.0]]))) == 1  # within the bound: a point like any other


def test_load_cloud_drops_sentinel_points_and_counts_them(tmp_path, caplog):
    from planner.world.cloudio import load_cloud_with_stats

    points = np.array([[0.5, 0.0, 0.3], [np.finfo(np.float32).max] * 3, [np.nan, 0, 0], [2e3, 0, 0], [0, 0.4, 0.2]])
    np.save(tmp_path / "c.npy", points)
    with caplog.at_level(logging.WARNING, logger="planner.world.cloudio"):
        cloud, stats = load_cloud_with_stats(tmp_path / "c.npy")
    assert stats == {"path": str(tmp_path / "c.npy"), "points": 2, "dropped_nonfinite": 1, "dropped_far": 2}
    assert np.allclose(cloud, points[[0, 4]])
    assert any("dropped 2 point(s) farther than 1000 m" in r.getMessage() for r in caplog.records)
    assert len(planner.load_cloud(tmp_path / "c.npy")) == 2


def test_scene_may_be_a_list_of_obstacles_and_nothing_else():
    box = planner.Obstacle("box", (0.2, 0.2, 0.2), name="b")
    wrapped = as_scene([box])
    assert isinstance(wrapped, planner.Scene) and len(wrapped.obstacles) == 1 and wrapped.obstacles[0] is box
    assert as_scene(None) is None
    with pytest.raises(InputError, match=r"must be a planner\.Scene, a list of planner\.Obstacle or None; got str"):
        planner.solve(np.zeros(7), np.zeros(7), scene="box")
    with pytest.raises(InputError, match="got a list whose item 1 is a dict"):
        planner.solve(np.zeros(7), np.zeros(7), scene=[box, {"kind": "box"}])


def test_solve_plans_among_a_list_of_obstacles():
    problem = planner.load_problems(SIMPLE)[2]
    result = planner.solve(problem.start, problem.goal, scene=list(problem.scene.obstacles))
    assert result.success, result.message


@pytest.fixture(scope="module")
def model():
    from planner.learned.model import shared_model

    return shared_model("panda")


def test_distance_batch_of_nothing_is_an_empty_result(model):
    """Decision: empty batches keep the (B, N) contract, like ``sdf`` of no points gives (0,)."""
    q = 0.5 * (model.robot.lower + model.robot.upper)
    points = np.array([[0.5, 0.0, 0.3], [0.0, 0.5, 0.3]])
    assert model.distance_batch(np.zeros((0, 7)), points).shape == (0, 2)
    assert model.distance_batch(np.stack([q, q]), np.zeros((0, 3))).shape == (2, 0)
    assert model.distance_batch(q, points).shape == (1, 2)
    with pytest.raises(InputError, match=r"shape \(N, 7\)"):
        model.distance_batch(np.zeros((0, 6)), points)


@pytest.mark.parametrize("bad", [-1, 2.5, True, "3"])
def test_casadi_needs_a_point_count_of_zero_or_more(model, bad):
    with pytest.raises(InputError, match=r"n_points must be a whole number >= 0 .* got"):
        model.casadi(bad)
