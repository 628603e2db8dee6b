"""``planner bench distance``: time of D and of D with dD/dq for 1 ... 10,000 points, side by side.

Rows: our NumPy kernel (the CPU default; with the bounding-sphere cutoff, and without), our torch
path (the CUDA path, here on the CPU), the CasADi twin (no cutoff), and the exact geometry (libigl
signed distance over the meshes; the paper's "GJK" row; no Jacobian). One configuration, points
uniform in a box around the arm; one thread and all threads (torch and BLAS pools both).
"""

from __future__ import annotations

import os

import casadi as ca
import numpy as np
import torch
from threadpoolctl import threadpool_limits

from .. import parallel
from ..learned.model import load_model
from .common import machine, median_ms

POINTS = (1, 100, 1000, 10000)
BOX = ((-0.9, -0.9, -0.1), (0.9, 0.9, 1.3))  # m, around the Panda's reach


def _casadi_pair(model, n_points: int):
    f = model.casadi(n_points)
    q, P = f.mx_in(0), f.mx_in(1)
    d = f(q, P)
    jac = ca.Function("distance_jacobian", [q, P], [d, ca.jacobian(d, q)])
    return f, jac


def bench_distance(repeats: int = 50, seed: int = 0, casadi_max_points: int = 10000) -> dict:
    """The rows, measured where ``planner.parallel`` runs work: in this process, or as one task on a Dask worker
    (the latency of single calls on that worker's machine, which the JSON's ``machine`` names; one task, so no
    other benchmark task shares the machine with it)."""
    task = (repeats, seed, casadi_max_points)
    return parallel.current().map(_bench_distance, [task], desc="bench distance", progress=False)[0]


def _bench_distance(repeats: int, seed: int, casadi_max_points: int) -> dict:
    rng = np.random.default_rng(seed)
    model = load_model("panda")
    robot = model.robot
    q = next(q for q in robot.random_configurations(100, rng) if not robot.in_self_collision(q))
    clouds = {n: rng.uniform(*BOX, size=(n, 3)) for n in POINTS}
    exact = load_model("panda", cutoff=None)
    variants = (
        (f"numpy float32, cutoff {model.cutoff} m", model),
        ("numpy float32, no cutoff", exact),
        (f"torch float32, cutoff {model.cutoff} m", model.to(backend="torch")),
    )
    rows: dict[str, dict] = {}
    for threads in (1, os.cpu_count() or 2):
        torch.set_num_threads(threads)
        threadpool_limits(threads)
        suffix = f", {threads} thread{'s' if threads > 1 else ''}"
        for name, m in variants:
            rows[name + suffix] = {
                "distance_ms": [median_ms(lambda P=P, m=m: m.distance(q, P), repeats) for P in clouds.values()],
                "jacobian_ms": [
                    median_ms(lambda P=P, m=m: m.distance_and_jacobian(q, P), repeats) for P in clouds.values()
                ],
            }
        if threads == 1:
            dist, jac = [], []
            for n, P in clouds.items():
                if n > casadi_max_points:
                    dist.append(None)
                    jac.append(None)
                    continue
                f, J = _casadi_pair(model, n)
                reps = max(3, repeats // (1 + n // 1000))
                dist.append(median_ms(lambda f=f, P=P: f(q, P.T), reps, warmup=2))
                jac.append(median_ms(lambda J=J, P=P: J(q, P.T), reps, warmup=2))
            rows["casadi twin (MX, no cutoff), 1 thread"] = {"distance_ms": dist, "jacobian_ms": jac}
            rows["exact geometry (libigl), 1 thread"] = {
                "distance_ms": [
                    median_ms(lambda P=P: robot.exact_distance(q, P), max(3, repeats // 5), 2) for P in clouds.values()
                ],
                "jacobian_ms": [None] * len(POINTS),
            }
    torch.set_num_threads(1)
    threadpool_limits(1)
    err = {  # Gamma with the cutoff equals Gamma without it wherever Gamma < cutoff
        n: float(np.abs(model.sdf(q, P) - exact.sdf(q, P))[exact.sdf(q, P) < model.cutoff].max(initial=0.0))
        for n, P in clouds.items()
    }
    return {
        "points": list(POINTS),
        "rows": rows,
        "box_m": BOX,
        "cutoff_m": model.cutoff,
        "cutoff_max_abs_difference_below_cutoff_m": err,
        "self_collision_term": model.selfcollision is not None,
        "machine": machine(),
        "repeats": repeats,
    }


def markdown(result: dict) -> str:
    """The README table of a bench_distance result."""
    head = (
        "| row | "
        + " | ".join(f"D {n}" for n in result["points"])
        + " | "
        + " | ".join(f"D+J {n}" for n in result["points"])
        + " |"
    )
    lines = [head, "|" + "---|" * (1 + 2 * len(result["points"]))]
    for name, r in result["rows"].items():
        cells = [f"{v:.3f}" if v is not None else "-" for v in r["distance_ms"] + r["jacobian_ms"]]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
