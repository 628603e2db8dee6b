"""The link networks as plain arrays: what a model file holds, what the NumPy evaluators, the NLP rows and the
CasADi twin read. No torch here: planning from a shipped model never imports it (1.4 s of a cold start)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ...errors import ModelError
from .activations import ACTIVATIONS, Activation

SPHERE_EPS = 1e-2  # m; smooths |p - c| at the centre so the prior has second derivatives everywhere


@dataclass(frozen=True, eq=False)
class SdfWeights:
    """The stacked per-body networks (``W0..WL`` (K, a, b), ``b0..bL`` (K, 1, b), ``centre`` (K, 3), ``radius``
    and ``scale`` (K,)) and their activation's name; checked on construction (``check_arrays``)."""

    arrays: dict
    act_name: str
    where: str = "arrays"

    def __post_init__(self):
        if self.act_name not in ACTIVATIONS:
            raise ModelError(f"{self.where}: activation {self.act_name!r} is not one of {tuple(ACTIVATIONS)}")
        W0, centre = np.asarray(self.arrays.get("W0", np.empty(0))), np.asarray(self.arrays.get("centre", np.empty(0)))
        hidden = W0.shape[2] if W0.ndim == 3 else 0
        check_arrays(self.arrays, len(centre) if centre.ndim else 0, hidden, self.layers, self.where, "their own sizes")

    @property
    def layers(self) -> int:
        return sum(1 for k in self.arrays if k[:1] == "W" and k[1:].isdigit()) - 1

    @property
    def hidden(self) -> int:
        return int(np.asarray(self.arrays["W0"]).shape[2])

    @property
    def K(self) -> int:
        return len(self.arrays["centre"])

    @cached_property
    def act(self) -> Activation:
        return ACTIVATIONS[self.act_name]

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays (as ``LinkSDF.to_arrays`` gives them)."""
        return dict(self.arrays)


def check_arrays(arrays: dict, K: int, hidden: int, layers: int, where: str, source: str) -> None:
    """Raise ``ModelError`` (message starting with ``where``) unless ``arrays`` are exactly the stacked networks of
    ``K`` bodies with ``layers`` hidden layers of width ``hidden`` (``source``: where those sizes come from): every
    key present and none extra, the shapes ``to_arrays`` writes, one floating dtype, finite values, scale > 0."""
    sizes = [3] + [hidden] * layers + [1]
    expected = {"centre": (K, 3), "radius": (K,), "scale": (K,)}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        expected |= {f"W{i}": (K, a, b), f"b{i}": (K, 1, b)}
    missing = [k for k in expected if k not in arrays]
    if missing:
        raise ModelError(f"{where}: array(s) {', '.join(missing)} missing (expected {', '.join(expected)})")
    extra = sorted(set(arrays) - set(expected))
    if extra:
        raise ModelError(f"{where}: unexpected array(s) {', '.join(extra)} for {layers} hidden layers ({source})")
    dtype = np.asarray(arrays["W0"]).dtype
    for key, shape in expected.items():
        a = np.asarray(arrays[key])
        if a.dtype.kind != "f":
            raise ModelError(f"{where}: array {key} has dtype {a.dtype}; expected floating point")
        if a.dtype != dtype:
            raise ModelError(f"{where}: array {key} has dtype {a.dtype}, W0 has {dtype}; expected one dtype for all")
        if a.shape != shape:
            raise ModelError(
                f"{where}: array {key} has shape {a.shape}, expected {shape} from {source} "
                f"({K} bodies, hidden {hidden}, layers {layers})"
            )
        bad = ~np.isfinite(a)
        if bad.any():
            first = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ModelError(f"{where}: array {key} holds {int(bad.sum())} NaN/inf value(s), the first at {first}")
    if not (np.asarray(arrays["scale"]) > 0).all():
        raise ModelError(f"{where}: array scale must be > 0 for every body; got {np.asarray(arrays['scale'])}")
