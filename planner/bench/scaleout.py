"""``planner bench scaleout``: throughput of the parallel loops in-process and on local Dask clusters, same run.

Three workloads, each run in this process (one core; the SDF data also on ``n_jobs`` local cores with joblib, as
``planner train sdf --jobs 2`` runs it) and on a fresh local cluster of each size in ``workers``: SDF data
generation with its exact labelling (points per second), self-collision labelling (configurations per second) and
``bench_trajopt`` with our planner only (problems per minute). Each run's output is compared with the
in-process one (arrays bit for bit; benchmark rows with their timings left out). The clusters' start-up is
timed apart, and so are the workers' imports and robot (``_warm_up``, which this process has done before its clock
starts); the work is timed from the first task submitted to the last result, so the workers' first trajopt tasks
include loading the model (once per worker), as the in-process run's first one does.
"""

from __future__ import annotations

import os
import time

import numpy as np

from .. import parallel
from ..learned.sdf.data import SdfDataSettings, generate
from ..learned.selfcollision import label_configurations
from ..robot.arm import shared_robot
from .common import machine
from .trajopt import bench_trajopt

_TIMING_KEYS = {"time_s", "wall_s", "timings", "timing_s", "added_s", "seed_s", "optimise_s", "verify_s"}


def _untimed(value):
    """``value`` with every timing field (and the medians and percentiles of times) left out."""
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if k not in _TIMING_KEYS and not k.startswith("time_")}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


def _warm_up() -> None:
    """On each worker before the clock starts: the imports and the robot this process has already."""
    import planner.bench.trajopt
    import planner.learned.sdf.data  # noqa: F401

    shared_robot("panda").geometry  # noqa: B018


def _differing(bench: dict, reference: dict) -> list[str]:
    """Names of the problems whose rows (timings left out) or validity differ from the reference run's."""
    names = []
    for scene, rows in bench["per_problem"]["ours"].items():
        theirs = {r["name"]: _untimed(r) for r in reference["per_problem"]["ours"].get(scene, [])}
        names += [r["name"] for r in rows if theirs.get(r["name"]) != _untimed(r)]
    if bench["invalid"] != reference["invalid"]:
        names.append("(the problems counted apart)")
    return names


def _workloads(sdf: SdfDataSettings, configurations: int, problems: int, families: int, n_jobs: int = 1) -> dict:
    robot = shared_robot("panda")
    out = {}
    t = time.perf_counter()
    data = generate(robot, sdf, n_jobs=n_jobs, progress=False)
    out["sdf"] = (time.perf_counter() - t, data)
    q = robot.random_configurations(configurations, np.random.default_rng([sdf.seed, 99]))
    t = time.perf_counter()
    labels = label_configurations(robot, q)
    out["selfcollision"] = (time.perf_counter() - t, labels)
    t = time.perf_counter()
    bench = bench_trajopt(problems=problems, families=families, planners=("ours",), progress=False)
    out["trajopt"] = (time.perf_counter() - t, bench)
    return out


def bench_scaleout(
    points_per_body: int = 300_000,
    chunk: int = 25_000,
    configurations: int = 40_000,
    problems: int = 5,
    families: int = 2,
    workers: tuple[int, ...] = (1, 2),
    n_jobs: int = 2,
) -> dict:
    """Rows per place (in-process, in-process joblib on ``n_jobs`` cores, N local workers): throughputs,
    seconds, and whether the output equals the in-process one."""
    sdf = SdfDataSettings(points_per_body=points_per_body, chunk=chunk, seed=0)
    K = shared_robot("panda").K
    load = [os.getloadavg()]
    places: list[tuple[str, dict, float | None]] = []
    places.append(("in-process, 1 core", _workloads(sdf, configurations, problems, families), None))
    load.append(os.getloadavg())
    for n in workers:
        t = time.perf_counter()
        with parallel.where(workers=n) as run:
            start = time.perf_counter() - t
            run.client.run(_warm_up)  # every worker up, its modules imported and the robot built, as here
            places.append(
                (f"{n} local worker{'s' if n > 1 else ''}", _workloads(sdf, configurations, problems, families), start)
            )
        load.append(os.getloadavg())
    t = time.perf_counter()
    data = generate(shared_robot("panda"), sdf, n_jobs=n_jobs, progress=False)
    joblib_s = time.perf_counter() - t
    load.append(os.getloadavg())

    reference = places[0][1]
    rows = []
    for name, result, start in places:
        sdf_s, sc_s, tr_s = result["sdf"][0], result["selfcollision"][0], result["trajopt"][0]
        bench = result["trajopt"][1]
        counted = sum(s["problems"] for s in bench["rows"]["ours"].values())
        counted += sum(len(v) for v in bench["invalid"].values())  # planned too, then counted apart
        rows.append(
            {
                "where": name,
                "cluster_start_s": start,
                "sdf_points_per_s": K * points_per_body / sdf_s,
                "sdf_s": sdf_s,
                "selfcollision_configurations_per_s": configurations / sc_s,
                "selfcollision_s": sc_s,
                "trajopt_problems_per_min": 60.0 * counted / tr_s,
                "trajopt_s": tr_s,
                "sdf_identical": all(
                    result["sdf"][1][k].tobytes() == reference["sdf"][1][k].tobytes() for k in ("points", "distance")
                ),
                "selfcollision_identical": bool(
                    np.array_equal(result["selfcollision"][1], reference["selfcollision"][1])
                ),
                "trajopt_rows_differing": _differing(bench, reference["trajopt"][1]),
            }
        )
    one = rows[1] if len(rows) > 2 else None
    ratios = {}
    if one is not None:
        for row in rows[2:]:
            ratios[f"{row['where']} / 1 local worker"] = {
                key: row[key] / one[key]
                for key in ("sdf_points_per_s", "selfcollision_configurations_per_s", "trajopt_problems_per_min")
            }
    trajopt_problems = rows[0]["trajopt_problems_per_min"] * rows[0]["trajopt_s"] / 60.0
    return {
        "rows": rows,
        "ratios": ratios,
        "joblib": {
            "where": f"in-process, joblib {n_jobs} processes (planner train sdf --jobs {n_jobs})",
            "sdf_points_per_s": K * points_per_body / joblib_s,
            "sdf_s": joblib_s,
            "sdf_identical": all(data[k].tobytes() == reference["sdf"][1][k].tobytes() for k in ("points", "distance")),
        },
        "settings": {
            "sdf": {
                "bodies": K,
                "points_per_body": points_per_body,
                "chunk": chunk,
                "tasks": K * -(-points_per_body // chunk),
            },
            "selfcollision": {"configurations": configurations, "chunk": 2000},
            "trajopt": {
                "problems": round(trajopt_problems),
                "problems_per_scene": problems,
                "mbm_per_family": families,
                "planners": ["ours"],
                "injection": False,
            },
        },
        "loadavg": load,
        "note": "measured with other work on the machine (other engineers' tests and benchmarks share its cores)",
        "machine": machine(),
    }


def markdown(result: dict) -> str:
    """The README table of a bench_scaleout result."""
    lines = [
        "| where | SDF data: points labelled / s | self-collision: configurations / s "
        "| bench trajopt: problems / min | same output |",
        "|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        arrays = "arrays bit for bit" if r["sdf_identical"] and r["selfcollision_identical"] else "arrays DIFFER"
        rows = (
            f"rows of {len(r['trajopt_rows_differing'])} problem(s) differ" if r["trajopt_rows_differing"] else "rows"
        )
        lines.append(
            f"| {r['where']} | {r['sdf_points_per_s']:,.0f} | {r['selfcollision_configurations_per_s']:,.0f} | "
            f"{r['trajopt_problems_per_min']:.1f} | {arrays}; {rows} |"
        )
    j = result["joblib"]
    same = "arrays bit for bit" if j["sdf_identical"] else "arrays DIFFER"
    lines.append(f"| {j['where']} | {j['sdf_points_per_s']:,.0f} | - | - | {same} |")
    for name, ratio in result["ratios"].items():
        lines.append(
            f"| ratio {name} | {ratio['sdf_points_per_s']:.2f} | {ratio['selfcollision_configurations_per_s']:.2f} | "
            f"{ratio['trajopt_problems_per_min']:.2f} | |"
        )
    return "\n".join(lines)
