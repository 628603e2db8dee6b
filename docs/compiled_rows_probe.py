"""Compiled rows, measured (issue 19): one body's network and its gradient for N points, as the CasADi twin's
expression generated as C (``Function.map`` over a one-point function, ``gcc -O3 -march=native``), against the
NumPy rows' batched matrix products. `OMP_NUM_THREADS=1 python docs/compiled_rows_probe.py [N]` (N = 829: the rows
of a bookshelf_tall problem). Needs a C compiler."""

import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from planner.bench.common import median_ms
from planner.learned.model import load_model
from planner.learned.sdf.activations import mlp
from planner.planning.rows import body_networks


def main(points: int = 829, body: int = 6) -> None:
    nets = body_networks(load_model("panda"))
    weights, biases = [W[body] for W in nets.W], [b[body] for b in nets.b]
    p = ca.SX.sym("p", 3)
    h = p
    for i, (W, b) in enumerate(zip(weights, biases)):
        h = ca.mtimes(ca.DM(W).T, h) + ca.DM(b.ravel())
        h = ca.fmax(h, 0) if i < len(weights) - 1 else h
    one = ca.Function("one", [p], [h, ca.gradient(h, p)])
    batch = one.map(points, "serial")
    with tempfile.TemporaryDirectory() as tmp:
        source, library = Path(tmp) / "rows.c", Path(tmp) / "librows.so"
        batch.generate(str(source.name), {"with_header": False})
        Path(source.name).replace(source)
        subprocess.run(["gcc", "-O3", "-march=native", "-shared", "-fPIC", str(source), "-o", str(library)], check=True)
        compiled = ca.external(batch.name(), str(library))
        P = np.random.default_rng(0).uniform(-0.2, 0.2, (3, points))
        c_ms = median_ms(lambda: compiled(P), 20)
        x = P.T.copy()
        np_ms = median_ms(lambda: mlp(x, weights, biases, nets.act, np, True), 50)
        diff = np.abs(np.array(compiled(P)[0]).ravel() - mlp(x, weights, biases, nets.act, np, True)[0]).max()
    print(
        f"{points} points, body {body}: compiled C {c_ms:.2f} ms, NumPy {np_ms:.2f} ms ({c_ms / np_ms:.1f}x); "
        f"largest difference {diff:.1e}"
    )


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 829)
