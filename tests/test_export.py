"""``planner export casadi``: the twin's D and dD/dq as a casadi.Function file and as C sources equal the model.

Tolerance: 1e-6 absolute on d (m) and on dD/dq (m/rad), against the model in float64 with cutoff=None (the
function the export claims to be); measured differences are ~1e-12.
"""

import json
import shutil
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
import torch

import planner
from planner.errors import InputError
from planner.files import sha256
from planner.tools.cli import main
from planner.tools.export import export_c, export_casadi

TOL = 1e-6  # absolute, m and m/rad


@pytest.fixture(scope="module")
def model():
    return planner.load_model("panda")


@pytest.fixture(scope="module")
def exact(model):
    """What the export computes: the model in float64, every body evaluated."""
    out = model.to(dtype=torch.float64)
    out.cutoff = None
    return out


def _points(rng, n):
    """n points uniform in the 1 m ball around the base."""
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(0, 1, (n, 1)) ** (1 / 3)


def test_casadi_file_equals_the_model(model, exact, panda, rng, tmp_path):
    N = 64
    path, sidecar = export_casadi(model, N, tmp_path / "panda_d.casadi")
    f = ca.Function.load(str(path))
    assert f.name_in() == ["q", "points"] and f.name_out() == ["d", "dd_dq"]
    assert f.size_in(1) == (3, N) and f.size_out(1) == (N, panda.n)
    worst_d = worst_j = 0.0
    for q in panda.random_configurations(5, rng):
        P = _points(rng, N)
        d, J = exact.distance_and_jacobian(q, P)
        out_d, out_j = (np.array(v) for v in f(q, P.T))
        assert np.allclose(exact.distance(q, P), d)
        worst_d = max(worst_d, np.abs(out_d.ravel() - d).max())
        worst_j = max(worst_j, np.abs(out_j - J).max())
    print(f"casadi file vs model: d {worst_d:.2e} m, J {worst_j:.2e} m/rad")
    assert worst_d < TOL and worst_j < TOL
    meta = json.loads(sidecar.read_text())
    assert meta["robot"] == "panda" and meta["fingerprint"] == panda.fingerprint and meta["points"] == N
    assert meta["joints"] == panda.joint_names and meta["model"]["sdf_arrays_sha256"] == model.meta["arrays_sha256"]
    assert meta["files_sha256"] == {path.name: sha256(path)}


DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "planner_distance.h"

/* reads q (n) then points (3 N, column-major) from stdin until EOF; prints d (N) then dd_dq (N n, column-major) */
int main(void) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  if (planner_distance_work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return 2;
  const casadi_int *sq = planner_distance_sparsity_in(0), *sp = planner_distance_sparsity_in(1);
  const casadi_int *sd = planner_distance_sparsity_out(0), *sj = planner_distance_sparsity_out(1);
  casadi_int nq = sq[0] * sq[1], np = sp[0] * sp[1], nd = sd[0] * sd[1], nj = sj[0] * sj[1];
  casadi_real *q = malloc(nq * sizeof *q), *p = malloc(np * sizeof *p);
  casadi_real *d = malloc(nd * sizeof *d), *J = malloc(nj * sizeof *J);
  const casadi_real **arg = malloc((sz_arg + 1) * sizeof *arg);
  casadi_real **res = malloc((sz_res + 1) * sizeof *res);
  casadi_int *iw = malloc((sz_iw + 1) * sizeof *iw);
  casadi_real *w = malloc((sz_w + 1) * sizeof *w);
  planner_distance_incref();
  for (;;) {
    for (casadi_int i = 0; i < nq; ++i)
      if (scanf("%lf", &q[i]) != 1) goto done;
    for (casadi_int i = 0; i < np; ++i)
      if (scanf("%lf", &p[i]) != 1) return 3;
    arg[0] = q; arg[1] = p; res[0] = d; res[1] = J;
    int mem = planner_distance_checkout();
    int flag = planner_distance(arg, res, iw, w, mem);
    planner_distance_release(mem);
    if (flag) return 4;
    for (casadi_int i = 0; i < nd; ++i) printf("%.17g\n", d[i]);
    for (casadi_int i = 0; i < nj; ++i) printf("%.17g\n", J[i]);
  }
done:
  planner_distance_decref();
  return 0;
}
"""


def test_generated_c_equals_the_model(model, exact, panda, rng, tmp_path):
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler (cc/gcc) on PATH; CI installs gcc")
    N, cases = 16, 3
    written = export_c(model, N, tmp_path / "gen")
    assert [p.name for p in written] == ["planner_distance.c", "planner_distance.h", "planner_distance.json"]
    (tmp_path / "gen" / "main.c").write_text(DRIVER)
    build = subprocess.run(
        [cc, "-O1", "-o", "prog", "main.c", "planner_distance.c", "-lm"],
        cwd=tmp_path / "gen",
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert build.returncode == 0, build.stderr[-2000:]
    inputs = [(q, _points(rng, N)) for q in panda.random_configurations(cases, rng)]
    feed = "\n".join(" ".join(f"{v:.17g}" for v in np.concatenate([q, P.ravel()])) for q, P in inputs)
    run = subprocess.run([str(tmp_path / "gen" / "prog")], input=feed, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    values = np.array(run.stdout.split(), dtype=float).reshape(cases, N * (1 + panda.n))
    worst_d = worst_j = 0.0
    for (q, P), row in zip(inputs, values):
        d, J = exact.distance_and_jacobian(q, P)
        worst_d = max(worst_d, np.abs(row[:N] - d).max())
        worst_j = max(worst_j, np.abs(row[N:].reshape(panda.n, N).T - J).max())  # column-major (N, n)
    print(f"C vs model: d {worst_d:.2e} m, J {worst_j:.2e} m/rad")
    assert worst_d < TOL and worst_j < TOL


def test_cli_round_trip_and_a_bare_casadi_loads_it(exact, panda, rng, tmp_path, capsys):
    out, c = tmp_path / "out" / "panda_d.casadi", tmp_path / "out" / "c"
    assert main(["export", "casadi", "--robot", "panda", "--points", "8", "--out", str(out), "--c", str(c)]) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and f"wrote {c / 'planner_distance.h'}" in printed
    assert out.is_file() and out.with_suffix(".json").is_file()
    assert sorted(p.name for p in c.iterdir()) == ["planner_distance.c", "planner_distance.h", "planner_distance.json"]
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temporaries left behind
    q, P = panda.random_configurations(1, rng)[0], _points(rng, 8)
    script = (
        "import sys, casadi, numpy; f = casadi.Function.load(sys.argv[1]); "
        "q = numpy.array(sys.argv[2].split(), float); "
        "P = numpy.array(sys.argv[3].split(), float).reshape(3, -1, order='F'); "
        "print(' '.join(format(v, '.17g') for v in numpy.array(f(q, P)[0]).ravel())); "
        "print(any(m.startswith('planner') for m in sys.modules))"
    )
    args = [str(out), " ".join(f"{v:.17g}" for v in q), " ".join(f"{v:.17g}" for v in P.ravel())]
    bare = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=120)
    assert bare.returncode == 0, bare.stderr
    lines = bare.stdout.split("\n")
    assert lines[1] == "False"
    assert np.abs(np.array(lines[0].split(), float) - exact.distance(q, P)).max() < TOL


@pytest.mark.parametrize(
    "args, words",
    [
        (["--points", "0", "--out", "x.casadi"], "points must be a whole number >= 1"),
        (["--points", "4", "--out", "x.txt"], "valid: .casadi"),
        (["--points", "4"], "give --out"),
        (["--points", "4", "--c", "FILE"], "is an existing file"),
        (["--points", "4", "--out", "x.casadi", "--name", "9bad"], "C identifier"),
        (["--points", "four", "--out", "x.casadi"], "invalid int value"),
        (["--points", "4", "--out", "x.casadi", "--robot", "nosuchrobot"], "nosuchrobot"),
        (["--points", "4", "--out", "d/planner_distance.casadi", "--c", "d"], "would share the sidecar"),
    ],
)
def test_cli_bad_arguments_are_one_line_errors(args, words, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("")
    assert main(["export", "casadi", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "planner export" in err and words in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["FILE"]  # nothing written


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "8", None])
def test_points_must_be_a_whole_number(model, bad, tmp_path):
    with pytest.raises(InputError, match="points must be a whole number >= 1"):
        export_casadi(model, bad, tmp_path / "f.casadi")
    with pytest.raises(InputError, match=r"valid: \.casadi"):
        export_casadi(model, 4, tmp_path / "f.json")
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match="existing file"):
        export_c(model, 4, tmp_path / "file")
