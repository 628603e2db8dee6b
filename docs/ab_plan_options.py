"""A / B of ``PlanOptions`` variants in one process: each problem planned under every variant in turn (the order
rotating per problem), so that a loaded machine slows them alike; primitives given, one thread.

    .venv/bin/python docs/ab_plan_options.py --shipped FOLDER ... \
        --variants '{"restart_range": null}' '{"restart_range": 1.0}'

FOLDER: MBM-format problem folders (generated ones: ``bench.generate.generated_folder``); ``--shipped`` adds the
shipped MBM families. Each variant is the JSON of ``PlanOptions`` keyword arguments; a nested object builds its
settings (``'{"cloud": {"cell": 0.025}}'``: ``CloudSettings``; ``seed``, ``trajopt`` alike). Prints, per variant,
the valid problems, how many were solved, the median / p95 / max / mean time and the seed's median / p95 / max.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch

from planner.learned.model import shared_model
from planner.planning.cloudsettings import CloudSettings
from planner.planning.seed import SeedSettings
from planner.planning.solver import PlanOptions, solve
from planner.planning.trajopt import TrajOptSettings
from planner.world.scene import load_mbm_family, mbm_families

NESTED = {"cloud": CloudSettings, "seed": SeedSettings, "trajopt": TrajOptSettings}


def _options(kwargs: dict) -> PlanOptions:
    """``PlanOptions`` from a variant's JSON: a nested object (``cloud``, ``seed``, ``trajopt``) builds its settings."""
    nested = {k: NESTED[k](**v) for k, v in kwargs.items() if k in NESTED and isinstance(v, dict)}
    return PlanOptions(**{**kwargs, **nested})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="*")
    parser.add_argument("--shipped", action="store_true", help="also the shipped MBM families")
    parser.add_argument("--variants", nargs="+", required=True, help="PlanOptions keyword arguments as JSON")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = shared_model("panda")
    problems = [p for folder in args.folders for p in load_mbm_family(Path(folder))]
    if args.shipped:
        problems += [p for family in mbm_families() for p in load_mbm_family(family)]
    variants = {text: _options(json.loads(text)) for text in args.variants}
    names = list(variants)
    times: dict[str, list] = {v: [] for v in names}
    seeds: dict[str, list] = {v: [] for v in names}
    solved = dict.fromkeys(names, 0)
    for i, p in enumerate(problems):
        order = names[i % len(names) :] + names[: i % len(names)]
        results = {v: solve(p.start, p.goal, robot=model, scene=p.scene, options=variants[v]) for v in order}
        if all(r.status in ("invalid_start", "invalid_goal") for r in results.values()):
            continue
        for v, r in results.items():
            times[v].append(r.timings["total"])
            seeds[v].append(r.timings.get("seed", 0.0))
            solved[v] += bool(r.success)
    for v in names:
        t, s = np.array(times[v]), np.array(seeds[v])
        print(
            f"{v}: {len(t)} valid, {solved[v]} solved; median {np.median(t):.3f} s, p95 {np.percentile(t, 95):.3f} s, "
            f"max {t.max():.3f} s, mean {t.mean():.3f} s; seed median {np.median(s):.3f} s, "
            f"p95 {np.percentile(s, 95):.3f} s, max {s.max():.3f} s"
        )


if __name__ == "__main__":
    main()
