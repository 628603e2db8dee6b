"""Save and load the link networks as plain arrays (.npz) plus JSON metadata; never pickles.

A model file pair is written as one unit: the arrays first, then the metadata, each atomically
(``planner.files``), the metadata last and holding ``arrays_sha256``, which names the arrays it belongs to. A save
interrupted while writing the arrays leaves the previous pair as it was; one interrupted between the two files
leaves new arrays beside the old metadata, which loading refuses (the checksum differs) instead of mixing them.

Checksum design: ``sdf.json``'s ``arrays_sha256`` is the SHA-256 of (the SHA-256 of the ``sdf.npz`` bytes, a
newline, the canonical JSON of the architecture fields the arrays are evaluated with: hidden, layers,
activation). Hidden and layers can be read off the array shapes, but the activation is not in the arrays, and
the shipped ``.npz`` files are never rewritten; binding the activation into the checksum catches metadata that
names another activation than the one trained with, for the shipped models too, with one key and no second
file. (``selfcollision.json``'s ``arrays_sha256`` is the plain SHA-256 of its ``.npz``: every number the SVM
is evaluated with is in the arrays.) Loading checks, in order: the metadata (a JSON object, for this robot, with
a checksum), the archive (a readable zip of plain arrays), every array (present, shaped as the metadata says,
one floating dtype, finite), then the checksum; every failure is a ``ModelError`` naming the file.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
import zlib
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ...errors import ModelError
from ...files import save_npz, write_json
from ...robot.arm import Robot
from .activations import ACTIVATIONS
from .weights import SdfWeights, check_arrays

if TYPE_CHECKING:
    from .network import LinkSDF

SDF_ARRAYS, SDF_META = "sdf.npz", "sdf.json"
SC_ARRAYS = "selfcollision.npz"  # ``selfcollision.SC_ARRAYS`` (not imported: that module needs no torch)
BOUND_ARCHITECTURE = ("hidden", "layers", "activation")  # the metadata fields ``arrays_sha256`` covers


def sdf_checksum(npz_sha256: str, architecture: dict) -> str:
    """``arrays_sha256`` of ``sdf.json``: SHA-256 over the arrays' SHA-256 and the bound architecture fields."""
    bound = json.dumps({k: architecture.get(k) for k in BOUND_ARCHITECTURE}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(f"{npz_sha256}\n{bound}".encode()).hexdigest()


def save_sdf(net: LinkSDF, robot: Robot, meta: dict, folder: Path, selfcollision: bool | None = None) -> dict:
    """Write ``sdf.npz`` then ``sdf.json`` (with ``arrays_sha256``) into ``folder``; returns the metadata written.

    ``selfcollision``: whether the model has a self-collision part, recorded as ``"selfcollision"`` (loading
    then requires its files); None: whether ``folder`` holds ``selfcollision.npz`` now (``SelfCollisionModel.save``
    sets it to true when it saves into the folder later).
    """
    folder = Path(folder)
    if selfcollision is None:
        selfcollision = (folder / SC_ARRAYS).is_file()
    own = {
        "robot": robot.name,
        "fingerprint": robot.fingerprint,
        "bodies": robot.bodies,
        "selfcollision": bool(selfcollision),
        "architecture": {
            "hidden": net.hidden,
            "layers": net.layers,
            "activation": net.act_name,
            "inputs": "body-frame point, normalised (p - centre) / scale",
            "output": "sphere prior |p - c| - r plus scale * MLP residual",
        },
    }
    meta = {**own, **meta} | own  # these keys first and from the network, whatever ``meta`` holds
    meta.pop("arrays_sha256", None)
    json.dumps(meta)  # metadata JSON cannot hold fails here, before the arrays are replaced
    digest = save_npz(folder / SDF_ARRAYS, **net.to_arrays())
    meta["arrays_sha256"] = sdf_checksum(digest, meta["architecture"])
    write_json(folder / SDF_META, meta)
    return meta


def mark_selfcollision(folder: Path) -> None:
    """A ``sdf.json`` in ``folder`` that says ``"selfcollision": false`` says true from now on (rewritten atomically;
    the checksum does not cover the flag). Called when a self-collision model is saved beside the networks."""
    path = Path(folder) / SDF_META
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        return  # no readable metadata: nothing to update (loading reports a broken file)
    if isinstance(meta, dict) and meta.get("selfcollision") is False:
        write_json(path, {**meta, "selfcollision": True})


def read_meta(folder: Path, filename: str, robot: Robot) -> dict:
    """Metadata of a model file, checked against the robot it is loaded for."""
    path = Path(folder) / filename
    if not path.is_file():
        raise ModelError(f"model metadata not found: {path}; train it with `planner train ... --robot {robot.name}`")
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelError(f"{path}: cannot read the metadata: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise ModelError(f"{path} is not valid JSON: {exc}") from exc
    if not isinstance(meta, dict):
        raise ModelError(f"{path}: the metadata must be a JSON object; got a JSON {type(meta).__name__}")
    if meta.get("robot") != robot.name or meta.get("fingerprint") != robot.fingerprint:
        raise ModelError(
            f"{path} was trained for robot '{meta.get('robot')}' (fingerprint {meta.get('fingerprint')}), "
            f"not for '{robot.name}' (fingerprint {robot.fingerprint})"
        )
    if "arrays_sha256" not in meta:
        raise ModelError(
            f"{path} has no arrays_sha256: written by an older version of planner; re-save the model with this one"
        )
    if not isinstance(meta["arrays_sha256"], str):
        raise ModelError(f"{path}: arrays_sha256 must be a hex string; got {meta['arrays_sha256']!r:.80}")
    return meta


def load_arrays(path: Path) -> tuple[dict[str, np.ndarray], str]:
    """The arrays of an ``.npz`` (without pickle) and the SHA-256 of its bytes, read once; a ``ModelError``
    naming the file if it is missing, not a zip archive, truncated, corrupt or holds anything but plain arrays."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"model arrays not found: {path}")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ModelError(f"{path}: cannot read the arrays: {exc}") from exc
    if not data.startswith(b"PK\x03\x04"):
        raise ModelError(f"{path}: not an .npz archive ({len(data)} bytes without a zip header)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except (zipfile.BadZipFile, EOFError, zlib.error, ValueError, OSError, KeyError) as exc:
        raise ModelError(f"{path}: truncated or corrupt .npz archive ({type(exc).__name__}: {exc})") from exc
    odd = [k for k, v in arrays.items() if not isinstance(v, np.ndarray)]
    if odd:
        raise ModelError(f"{path}: member(s) {', '.join(odd)} are not .npy arrays")
    return arrays, hashlib.sha256(data).hexdigest()


def _architecture(meta: dict, path: Path) -> tuple[int, int, str]:
    """(hidden, layers, activation) from the metadata at ``path``, checked."""
    arch = meta.get("architecture")
    if not isinstance(arch, dict):
        raise ModelError(f"{path}: no 'architecture' object (hidden, layers, activation)")
    hidden, layers, act = (arch.get(k) for k in BOUND_ARCHITECTURE)
    for name, value in (("hidden", hidden), ("layers", layers)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ModelError(f"{path}: architecture.{name} must be an integer >= 1; got {value!r:.80}")
    if act not in ACTIVATIONS:
        raise ModelError(f"{path}: architecture.activation {act!r:.80} is not a known activation {tuple(ACTIVATIONS)}")
    return hidden, layers, act


def load_sdf(folder: Path, robot: Robot) -> tuple[LinkSDF, dict]:
    """``load_weights`` as a torch module (for training and the torch evaluator)."""
    from .network import LinkSDF

    weights, meta = load_weights(folder, robot)
    return LinkSDF.from_weights(weights), meta


def load_weights(folder: Path, robot: Robot) -> tuple[SdfWeights, dict]:
    """The link networks in ``folder`` as plain arrays and their metadata, every part checked (see the module
    docstring); torch is not needed."""
    folder = Path(folder)
    meta_path, arrays_path = folder / SDF_META, folder / SDF_ARRAYS
    meta = read_meta(folder, SDF_META, robot)
    if meta.get("bodies") != robot.bodies:
        raise ModelError(f"{meta_path}: bodies {meta.get('bodies')!r:.200} are not {robot.name}'s {robot.bodies}")
    if not isinstance(meta.get("selfcollision", True), bool):
        raise ModelError(f"{meta_path}: selfcollision must be true or false; got {meta['selfcollision']!r:.80}")
    hidden, layers, act = _architecture(meta, meta_path)
    arrays, digest = load_arrays(arrays_path)
    check_arrays(arrays, robot.K, hidden, layers, str(arrays_path), f"{SDF_META} architecture")
    actual = sdf_checksum(digest, meta["architecture"])
    if actual != meta["arrays_sha256"]:
        arch = meta["architecture"]
        trained = [a for a in ACTIVATIONS if sdf_checksum(digest, {**arch, "activation": a}) == meta["arrays_sha256"]]
        if trained:
            raise ModelError(
                f"{meta_path}: architecture.activation is '{act}', but {arrays_path.name} was saved with "
                f"activation '{trained[0]}'"
            )
        raise ModelError(
            f"{arrays_path} and {meta_path} do not belong together: their checksum is {actual[:12]}... with "
            f"this architecture, not the {meta['arrays_sha256'][:12]}... the metadata records (arrays replaced "
            "without their metadata or the reverse, an interrupted save, or the architecture edited); re-save or "
            "re-train the model"
        )
    return SdfWeights(arrays, act, str(arrays_path)), meta
