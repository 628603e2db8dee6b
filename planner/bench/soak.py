"""``planner bench soak``: many solves in one process, to show that a long-running planner does not grow.

Plans the shipped problems in turn (the 70 MotionBenchMaker Panda problems, each with its own scene, and the first
ten of ``problems/simple.yaml``, ``complex.yaml`` and ``ur5_shelf.yaml``, a second robot), every fifth solve from
a point cloud freshly sampled from the problem's scene (2,000 points per m^2, a new seed each time), the others
from the scene's primitives. Every ``every`` solves it records the process's resident memory (``VmRSS``) and its
peak (``VmHWM``), open file descriptors, threads (Python's and the kernel's count) and the size of every cache
(``planner.cache.cache_sizes`` and each ``functools.lru_cache`` in a loaded ``planner`` module). The figure of
merit is the growth after warm-up: from the sample at ``warmup`` solves to the last one.
"""

from __future__ import annotations

import os
import platform
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..cache import cache_sizes
from ..errors import InputError, PlannerError
from ..files import write_json
from ..planning.solver import solve
from ..resources import problems_dir
from ..world.scene import Problem, load_mbm_family, load_problems, mbm_families

CLOUD_EVERY = 5  # every fifth solve plans from a cloud
CLOUD_DENSITY = 2000.0  # points per m^2 of obstacle surface, as ``bench cloud``'s surface2k
YAML_FILES = ("simple.yaml", "complex.yaml", "ur5_shelf.yaml")
YAML_PER_FILE = 10
TARGET_RSS_GROWTH_MB = 50.0  # issue 34: after the first 100 solves, over 2,000


def soak_problems() -> list[Problem]:
    """The shipped problems, interleaved (a fixed shuffle) so that scenes and robots alternate."""
    problems = [p for family in mbm_families() for p in load_mbm_family(family)]
    for name in YAML_FILES:
        problems += load_problems(problems_dir() / name)[:YAML_PER_FILE]
    order = np.random.default_rng(0).permutation(len(problems))
    return [problems[i] for i in order]


def process_stats() -> dict:
    """This process's memory (MB), open file descriptors and threads, from ``/proc/self``."""
    status = {}
    with open("/proc/self/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            status[key] = value.split()
    return {
        "rss_mb": int(status["VmRSS"][0]) / 1024,
        "peak_rss_mb": int(status["VmHWM"][0]) / 1024,
        "open_files": len(os.listdir("/proc/self/fd")),
        "threads_python": threading.active_count(),
        "threads_os": int(status["Threads"][0]),
    }


def lru_cache_sizes() -> dict[str, dict]:
    """``{module.function: {"entries": n, "maxsize": m}}`` for every ``functools`` cache at the top level of a loaded
    ``planner`` module (``functools.cache`` has maxsize None: unbounded)."""
    out = {}
    for module_name, module in sorted(sys.modules.items()):
        if not module_name.startswith("planner.") or module is None:
            continue
        for attr, value in sorted(vars(module).items()):
            info = getattr(value, "cache_info", None)
            if callable(info) and getattr(value, "__module__", None) == module_name:
                stats = info()
                out[f"{module_name}.{attr}"] = {"entries": stats.currsize, "maxsize": stats.maxsize}
    return out


def _solve_one(problem: Problem, index: int) -> tuple[str, bool]:
    """Solve ``problem``; from a new cloud when ``index`` is a cloud turn. (kind, success)."""
    if index % CLOUD_EVERY == CLOUD_EVERY - 1:
        cloud = problem.scene.pointcloud(CLOUD_DENSITY, seed=index)
        return "cloud", solve(problem.start, problem.goal, cloud, robot=problem.robot).success
    return "scene", solve(problem.start, problem.goal, robot=problem.robot, scene=problem.scene).success


def bench_soak(
    solves: int = 2000,
    every: int = 100,
    warmup: int = 100,
    out: str | os.PathLike | None = None,
    progress: bool = True,
    solve_one: Callable[[Problem, int], tuple[str, bool]] = _solve_one,
) -> dict:
    """``solves`` solves over ``soak_problems()`` in this process; a sample of ``process_stats`` and the cache
    sizes at 0 solves and every ``every`` solves (and at the end). ``out``: the JSON rewritten (atomically) at every
    sample, so a run stopped early keeps what it measured. A solve that raises is counted by error type and the
    run goes on."""
    for value, name in ((solves, "solves"), (every, "every"), (warmup, "warmup")):
        if isinstance(value, bool) or not isinstance(value, int) or value < (0 if name == "warmup" else 1):
            raise InputError(f"soak {name} must be an int >= {0 if name == 'warmup' else 1}; got {value!r}")
    problems = soak_problems()
    scenes = list({id(p.scene): p.scene for p in problems}.values())
    report: dict = {
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()},
        "command": f"planner bench soak --solves {solves} --every {every}",
        "solves": solves,
        "every": every,
        "warmup": warmup,
        "cloud_every": CLOUD_EVERY,
        "cloud_density": CLOUD_DENSITY,
        "problems": len(problems),
        "scenes": len(scenes),
        "robots": sorted({p.robot for p in problems}),
        "samples": [],
        "errors": {},
    }
    counts = {"scene": 0, "cloud": 0, "success": 0}
    window: list[float] = []
    t_start = time.perf_counter()

    def sample(done: int) -> None:
        row = {"solves": done, "elapsed_s": time.perf_counter() - t_start, **process_stats(), **counts}
        row["median_solve_s"] = float(np.median(window)) if window else None
        row["caches"] = cache_sizes()
        row["lru_caches"] = lru_cache_sizes()
        kept = [scene.samples_cached for scene in scenes]
        row["scene_samples"] = {"entries": sum(kept), "most_per_scene": max(kept), "scenes": len(kept)}
        window.clear()
        report["samples"].append(row)
        report["summary"] = summarise(report["samples"], warmup)
        if out is not None:
            write_json(out, report)
        if progress:
            print(
                f"soak {done:5d}/{solves}: RSS {row['rss_mb']:7.1f} MB (peak {row['peak_rss_mb']:7.1f}), "
                f"files {row['open_files']}, threads {row['threads_python']}/{row['threads_os']}, "
                f"solved {counts['success']}/{done}, {row['elapsed_s']:.0f} s",
                file=sys.stderr,
                flush=True,
            )

    sample(0)
    for i in range(solves):
        problem = problems[i % len(problems)]
        t = time.perf_counter()
        try:
            kind, ok = solve_one(problem, i)
        except Exception as exc:  # a soak records every failure and goes on
            kind, ok = "error", False
            name = type(exc).__name__ if isinstance(exc, PlannerError) else f"escape:{type(exc).__name__}"
            report["errors"][name] = report["errors"].get(name, 0) + 1
        window.append(time.perf_counter() - t)
        counts[kind] = counts.get(kind, 0) + 1
        counts["success"] += bool(ok)
        if (i + 1) % every == 0 or i + 1 == solves:
            sample(i + 1)
    return report


def summarise(samples: list[dict], warmup: int) -> dict:
    """Growth from the first sample at or after ``warmup`` solves to the last sample, and the targets met."""
    last = samples[-1]
    base = next((s for s in samples if s["solves"] >= warmup), last)
    growth = {
        "rss_mb": last["rss_mb"] - base["rss_mb"],
        "peak_rss_mb": last["peak_rss_mb"] - base["peak_rss_mb"],
        "open_files": last["open_files"] - base["open_files"],
        "threads_python": last["threads_python"] - base["threads_python"],
        "threads_os": last["threads_os"] - base["threads_os"],
    }
    before = {**base["caches"], **base["lru_caches"]}
    grown = {}  # unbounded caches with more entries at the end than after warm-up: [after warm-up, at the end]
    for name, c in {**last["caches"], **last["lru_caches"]}.items():  # Scene.pointcloud's are bounded (SAMPLES_KEPT)
        then = before.get(name, {"entries": 0})["entries"]
        if c["maxsize"] is None and c["entries"] > then:
            grown[name] = [then, c["entries"]]
    return {
        "from_solves": base["solves"],
        "to_solves": last["solves"],
        "rss_at_warmup_mb": base["rss_mb"],
        "rss_last_mb": last["rss_mb"],
        "peak_last_mb": last["peak_rss_mb"],
        "growth": growth,
        "unbounded_caches_grown": grown,
        "target_rss_growth_mb": TARGET_RSS_GROWTH_MB,
        "rss_ok": growth["rss_mb"] <= TARGET_RSS_GROWTH_MB and growth["peak_rss_mb"] <= TARGET_RSS_GROWTH_MB,
        "files_threads_ok": growth["open_files"] <= 0 and growth["threads_os"] <= 0 and growth["threads_python"] <= 0,
    }


def markdown(report: dict) -> str:
    """The samples as a Markdown table (solves, RSS, peak, files, threads, cache entries)."""
    lines = [
        "| solves | RSS MB | peak MB | open files | threads (Python/OS) | cache entries | solved |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in report["samples"]:
        entries = sum(c["entries"] for c in s["caches"].values()) + sum(c["entries"] for c in s["lru_caches"].values())
        lines.append(
            f"| {s['solves']} | {s['rss_mb']:.1f} | {s['peak_rss_mb']:.1f} | {s['open_files']} | "
            f"{s['threads_python']}/{s['threads_os']} | {entries} | {s['success']} |"
        )
    return "\n".join(lines)


def soak_cli(solves: int, every: int, out: str | None) -> dict:
    """The CLI's run: the report, the table on stdout."""
    report = bench_soak(solves=solves, every=every, out=Path(out) if out else None)
    print(markdown(report))
    return report
