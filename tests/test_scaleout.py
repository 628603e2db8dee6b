"""Scale-out (issue 21): the parallel loops on a local Dask cluster give the in-process results bit for bit,
a worker killed mid-run loses nothing, and a scheduler that does not answer is a clear error within seconds."""

import json
import logging
import os
import time
from pathlib import Path

import numpy as np
import pytest
from distributed import LocalCluster, WorkerPlugin

from planner import parallel
from planner.errors import InputError
from planner.learned import selfcollision
from planner.learned.sdf.data import SdfDataSettings, generate
from planner.resources import problems_dir
from planner.tools.cli import main

SDF = SdfDataSettings(points_per_body=2_000, chunk=500, seed=7)  # 9 bodies x 4 chunks: 36 tasks


def _cluster(workers: int = 2) -> LocalCluster:
    return LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=logging.ERROR
    )


@pytest.fixture(scope="module")
def cluster():
    with _cluster() as c:
        yield c


@pytest.fixture(scope="module")
def sdf_here(panda):
    return generate(panda, SDF, n_jobs=1, progress=False)


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes() for k in a)


def test_sdf_data_on_a_cluster_is_the_in_process_data_bit_for_bit(panda, cluster, sdf_here):
    with parallel.where(cluster=cluster) as run:
        assert run.distributed and run.workers == 2 and parallel.current() is run
        there = generate(panda, SDF, progress=False)
    assert not parallel.current().distributed  # the block ended: in-process again
    assert _same(sdf_here, there)
    assert _same(sdf_here, generate(panda, SDF, n_jobs=2, progress=False))  # joblib on local cores: the same too


def test_selfcollision_labels_on_a_cluster_equal_in_process(panda, cluster):
    q = panda.random_configurations(2 * selfcollision.LABEL_CHUNK + 200, np.random.default_rng(3))  # 3 chunks
    here = selfcollision.label_configurations(panda, q)
    with parallel.where(cluster=cluster):
        there = selfcollision.label_configurations(panda, q)
    assert here.dtype == there.dtype == np.int8 and np.array_equal(here, there)
    assert (here == selfcollision.COLLIDING).any() and (here == selfcollision.FREE).any()


class _KillOnce(WorkerPlugin):
    """Kills the worker process it runs in as its ``after``-th task starts, once per marker file across the cluster."""

    def __init__(self, marker: str, after: int):
        self.marker, self.after, self.started = marker, after, 0

    def transition(self, key, start, finish, **kwargs):
        if finish != "executing":
            return
        self.started += 1
        if self.started < self.after:
            return
        try:
            fd = os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:  # another worker died already
            return
        os.close(fd)
        os._exit(1)


def test_a_worker_killed_mid_run_loses_nothing(panda, sdf_here, tmp_path):
    marker = tmp_path / "killed"
    with _cluster() as c, parallel.where(cluster=c) as run:
        run.client.register_plugin(_KillOnce(str(marker), after=5), name="kill-once")
        there = generate(panda, SDF, progress=False)
    assert marker.exists(), "no worker was killed: the test proved nothing"
    assert _same(sdf_here, there)


def test_a_scheduler_that_does_not_answer_is_a_clear_error_within_seconds(capsys, monkeypatch):
    with monkeypatch.context() as m:  # the API: an InputError (1 s here to keep the test short; 5 s by default)
        m.setattr(parallel, "CONNECT_TIMEOUT_S", 1)
        t = time.perf_counter()
        refused = r"no Dask scheduler answers at tcp://127\.0\.0\.1:1 within 1 s"
        with pytest.raises(InputError, match=refused), parallel.where(scheduler="tcp://127.0.0.1:1"):
            pass
        assert time.perf_counter() - t < 5
    t = time.perf_counter()
    code = main(["plan", str(problems_dir() / "simple.yaml"), "--scheduler", "tcp://127.0.0.1:1", "--out", "x.json"])
    assert code == 2 and time.perf_counter() - t < 15
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("planner plan: error: no Dask scheduler answers at tcp://127.0.0.1:1 within 5 s")


def test_where_refuses_two_places_and_bad_counts():
    with pytest.raises(InputError, match="give one of"), parallel.where(scheduler="tcp://h:1", workers=2):
        pass
    with pytest.raises(InputError, match="workers must be an integer >= 1"), parallel.where(workers=0):
        pass
    assert main(["plan", "p.yaml", "--workers", "2", "--scheduler", "tcp://h:1"]) == 2  # argparse: not both


def _plans(folder: Path) -> dict[str, list]:
    """Every saved plan's waypoints and executed samples (timings left out)."""
    out = {}
    for path in sorted(folder.glob("*.json")):
        data = json.loads(path.read_text())
        data.pop("timings", None)
        out[path.name] = data
    return out


def test_plan_over_a_problem_file_on_two_workers_writes_the_in_process_plans(tmp_path, capsys):
    lines = (problems_dir() / "simple.yaml").read_text().splitlines()
    head = lines[: lines.index("problems:") + 1]
    problems = [line for line in lines[len(head) :] if line.lstrip().startswith("- {name:")][:3]
    file = tmp_path / "three.yaml"
    file.write_text("\n".join(head + problems) + "\n")
    assert main(["plan", str(file), "--out", str(tmp_path / "here" / "plan.json")]) == 0
    assert main(["plan", str(file), "--workers", "2", "--out", str(tmp_path / "there" / "plan.json")]) == 0
    here, there = _plans(tmp_path / "here"), _plans(tmp_path / "there")
    assert len(here) == 3 and here.keys() == there.keys()
    for name in here:
        differ = sorted(k for k in here[name].keys() | there[name].keys() if here[name].get(k) != there[name].get(k))
        assert not differ, f"{name}: {differ} differ ({here[name]['status']} here, {there[name]['status']} on workers)"
    assert "local Dask cluster, 2 worker process(es)" in capsys.readouterr().err


def test_reactive_bench_on_a_cluster_gives_the_in_process_rows(cluster):
    """``bench reactive``: one scenario per task; every row but the step times is the in-process one."""
    from planner.bench.reactive import bench_reactive
    from planner.reactive.sim import ScenarioSettings, Sensing

    def run():
        out = bench_reactive(
            2, settings=ScenarioSettings(duration=0.2), parked=1, sensing=(Sensing.SPHERES,), progress=False
        )
        rows = {name: {k: v for k, v in row.items() if "_ms" not in k} for name, row in out["rows"].items()}
        free = {name: {k: v for k, v in row.items() if "_ms" not in k} for name, row in out["free_space"].items()}
        return rows, free, out["scenarios"], out["naive"]

    here = run()
    with parallel.where(cluster=cluster):
        there = run()
    assert here == there
