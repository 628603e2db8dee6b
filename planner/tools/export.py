"""The learned distance as a portable artefact: the CasADi twin's D and dD/dq as a serialised ``casadi.Function``
(``casadi.Function.load`` in Python, C++ or MATLAB, e.g. inside another MPC) or as C sources with a header.

The exported function ``planner_distance(q, points) -> (d, dd_dq)``: q (n,) joint positions (rad; m for a
prismatic joint), points (3, N) in the robot's base frame (m), d (N,) the unified distance D = Gamma + P(S(q))
(m; negative = collision, the self-collision penalty included when the model has an SVM) and dd_dq (N, n),
dense. It is the twin of ``planner.learned.symbolic``: float64, every body evaluated (no cutoff), so it equals
``CollisionModel.distance`` / ``distance_and_jacobian`` of the model in float64 with ``cutoff=None`` (the tests
hold 1e-6). The shipped model runs in float32 with a 0.3 m cutoff: the two agree to float32 rounding (measured
5e-7 m on d, 4e-6 on dD/dq) at points with Gamma below the cutoff; farther out the model returns a bounding-sphere
bound (>= the cutoff) where the export returns the network.

N is fixed when the function is built (CasADi functions have fixed shapes): export once per N, or pad the
points (extra columns far away, their rows ignored), or evaluate blocks of N with ``Function.map``.
Beside each artefact a JSON sidecar names the robot, its URDF fingerprint, the joints, N, the units, the model
arrays' SHA-256 and the SHA-256 of the files written.
"""

from __future__ import annotations

import re
import shutil
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import InputError
from ..files import sha256, write_bytes, write_json
from ..learned.symbolic import symbolic_model

DEFAULT_NAME = "planner_distance"
INPUTS, OUTPUTS = ["q", "points"], ["d", "dd_dq"]
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def check_points(points) -> int:
    """``points`` as an int >= 1 (the number of point columns the function takes), else an InputError."""
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 1:
        raise InputError(
            f"points must be a whole number >= 1 (the fixed number of point columns per call); got {points!r}"
        )
    return int(points)


def check_name(name) -> str:
    """``name`` as a C identifier (the function's and the C files' name), else an InputError."""
    if not isinstance(name, str) or not _IDENTIFIER.fullmatch(name):
        raise InputError(f"name must be a C identifier (letters, digits, '_', not starting with a digit); got {name!r}")
    return name


def distance_jacobian_function(model, points: int, name: str = DEFAULT_NAME) -> ca.Function:
    """``casadi.Function`` ``name``: (q (n,), points (3, N)) -> (d (N,), dd_dq (N, n) dense), N = ``points``."""
    N, name = check_points(points), check_name(name)
    q = ca.MX.sym("q", model.robot.n)
    P = ca.MX.sym("points", 3, N)
    d = symbolic_model(model).distance(q, P).T
    J = ca.densify(ca.jacobian(d, q))
    return ca.Function(name, [q, P], [d, J], INPUTS, OUTPUTS)


def describe(model, points: int, name: str, artefact: str, files: dict[str, str]) -> dict:
    """The sidecar: what the function computes, for which model, and the SHA-256 of ``files`` (name -> digest)."""
    robot = model.robot
    units = ["rad" if r else "m" for r in robot.chain.revolute]
    sc = model.selfcollision
    return {
        "artefact": artefact,
        "function": name,
        "casadi_version": ca.__version__,
        "robot": robot.name,
        "fingerprint": robot.fingerprint,
        "joints": list(robot.joint_names),
        "joint_units": units,
        "points": int(points),
        "inputs": {
            "q": {"shape": [robot.n], "units": units, "meaning": "joint positions, in the order of 'joints'"},
            "points": {
                "shape": [3, int(points)],
                "units": "m",
                "meaning": "points in the robot's base frame, one per column (column-major: x0 y0 z0 x1 ...)",
            },
        },
        "outputs": {
            "d": {
                "shape": [int(points)],
                "units": "m",
                "meaning": "D = Gamma + P(S(q)) per point: Gamma the learned distance of the point to the robot"
                " (negative = inside), P(S(q)) in [-1, 0] the self-collision penalty"
                + ("" if sc is not None else " (this model has no SVM: P = 0)"),
            },
            "dd_dq": {
                "shape": [int(points), robot.n],
                "units": [f"m/{u}" for u in units],
                "meaning": "dD/dq, dense, column-major (entry (i, j) at i + N j)",
            },
        },
        "fixed_points": "the function takes exactly this many points; export again for another count",
        "equals": "CollisionModel.distance and distance_and_jacobian in float64 with cutoff=None (every body)",
        "model": {
            "sdf_arrays_sha256": model.meta.get("arrays_sha256"),
            "selfcollision_arrays_sha256": None if sc is None else sc.metadata.get("arrays_sha256"),
            "activation": model.weights.act_name,
        },
        "files_sha256": files,
    }


def _scratch(folder: Path) -> str:
    """A temporary folder inside ``folder`` (created if missing) for CasADi's own writers."""
    folder.mkdir(parents=True, exist_ok=True)
    return tempfile.mkdtemp(prefix=".planner-export.", dir=folder)


def export_casadi(model, points: int, path, name: str = DEFAULT_NAME) -> list[Path]:
    """Write ``distance_jacobian_function`` to ``path`` (``.casadi``, ``Function.save``; load it with
    ``casadi.Function.load``) and its sidecar beside it (``path`` with ``.json``); returns both paths."""
    path = Path(path)
    if path.suffix != ".casadi":
        given = f"the suffix '{path.suffix}'" if path.suffix else "no suffix"
        raise InputError(f"the CasADi file '{path}' has {given}; valid: .casadi")
    f = distance_jacobian_function(model, points, name)
    tmp = _scratch(path.parent)
    try:
        f.save(str(Path(tmp) / path.name))
        write_bytes(path, (Path(tmp) / path.name).read_bytes())  # atomic, fsync'ed, permissions kept
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    sidecar = path.with_suffix(".json")
    write_json(sidecar, describe(model, points, name, "casadi.Function (Function.save)", {path.name: sha256(path)}))
    return [path, sidecar]


def export_c(model, points: int, folder, name: str = DEFAULT_NAME) -> list[Path]:
    """Write C sources ``folder/<name>.c`` and ``folder/<name>.h`` (CasADi ``CodeGenerator`` with a header: call
    ``<name>_work`` for the work sizes, then ``<name>(arg, res, iw, w, mem)`` with arg = {q, points}, res = {d,
    dd_dq}) and the sidecar ``folder/<name>.json``; returns the three paths."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"the C folder '{folder}' is an existing file; give a folder (existing or to be created)")
    f = distance_jacobian_function(model, points, name)
    tmp = _scratch(folder)
    written = []
    try:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": True})
        cg.add(f)
        cg.generate(tmp + "/")
        for filename in (f"{name}.c", f"{name}.h"):  # the source first: a header never names a missing source
            written.append(write_bytes(folder / filename, (Path(tmp) / filename).read_bytes()))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    files = {p.name: sha256(p) for p in written}
    sidecar = write_json(folder / f"{name}.json", describe(model, points, name, "C sources (CasADi codegen)", files))
    return [*written, sidecar]
