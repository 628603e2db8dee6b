"""planner bench soak: samples of memory, files, threads and caches; JSON rewritten at each sample; errors counted."""

import json

import pytest

from planner.bench.soak import bench_soak, lru_cache_sizes, markdown, process_stats
from planner.errors import InputError, PlannerError


def test_process_stats_reads_proc():
    stats = process_stats()
    assert stats["rss_mb"] > 0 and stats["peak_rss_mb"] >= stats["rss_mb"]
    assert stats["open_files"] >= 3 and stats["threads_os"] >= 1 and stats["threads_python"] >= 1


def test_soak_samples_every_n_solves_and_writes_json(tmp_path):
    calls = []

    def solve_one(problem, index):
        calls.append(index)
        if index == 1:
            raise PlannerError("bad input")
        if index == 2:
            raise KeyError("a bug")
        return ("cloud" if index % 5 == 4 else "scene"), True

    out = tmp_path / "soak.json"
    report = bench_soak(solves=5, every=2, warmup=2, out=out, progress=False, solve_one=solve_one)
    assert calls == [0, 1, 2, 3, 4]
    assert [s["solves"] for s in report["samples"]] == [0, 2, 4, 5]
    assert report["errors"] == {"PlannerError": 1, "escape:KeyError": 1}
    last = report["samples"][-1]
    assert last["success"] == 3 and last["cloud"] == 1 and last["scene"] == 2
    assert "robots by name" in last["caches"] and last["scene_samples"]["scenes"] == report["scenes"]
    assert report["summary"]["from_solves"] == 2 and report["summary"]["to_solves"] == 5
    assert json.loads(out.read_text())["samples"][-1]["solves"] == 5
    assert markdown(report).count("\n") == len(report["samples"]) + 1


@pytest.mark.parametrize("kwargs", [{"solves": 0}, {"every": 0}, {"warmup": -1}, {"solves": 2.5}, {"every": True}])
def test_soak_rejects_bad_counts(kwargs):
    with pytest.raises(InputError, match="soak"):
        bench_soak(progress=False, **kwargs)


def test_lru_cache_sizes_lists_planner_functools_caches():
    import planner.resources

    planner.resources.example_robot_data_share()
    sizes = lru_cache_sizes()
    assert sizes["planner.resources.example_robot_data_share"] == {"entries": 1, "maxsize": None}
