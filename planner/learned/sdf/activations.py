"""The one description of the link networks' arithmetic: activations and the stacked MLP pass.

Each activation's value and slope is written once against an array namespace ``xp`` (``numpy``,
``torch`` or ``casadi``), using only operators and ``xp.exp`` / ``xp.log1p``, so the torch module
(training), the torch and NumPy evaluators, the NLP rows and the CasADi twin compute the same
formula. ``mlp`` is the forward pass and its manual backward pass, written once for NumPy arrays and
torch tensors alike (``@``, broadcasting, ``.mT``); the CasADi twin runs the same layers in its
transposed layout (``planner.learned.symbolic``). A new activation is one entry of ``ACTIVATIONS``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Activation:
    name: str
    value_and_slope: Callable[..., tuple[Any, Any]]  # (xp, z, inplace=False, slope=True) -> (a(z), a'(z));
    # inplace: z may be overwritten with a(z) (NumPy arrays, torch tensors without autograd); slope=False: the
    # slope may be skipped (None) when nobody needs it

    def __call__(self, xp, z):
        return self.value_and_slope(xp, z)[0]


def _relu(xp, z, inplace=False, slope=True):
    on = z > 0 if slope else None
    if not inplace:
        return z * (z > 0 if on is None else on), on
    if xp.__name__ == "numpy":  # in place without a mask where the namespace has it (the CPU fast path)
        xp.maximum(z, 0, out=z)
    elif xp.__name__ == "torch":
        z.clamp_(min=0)
    else:
        z *= z > 0 if on is None else on
    return z, on


def _sigmoid(xp, z):
    return 1 / (1 + xp.exp(-z))


def _silu(xp, z, inplace=False, slope=True):
    s = _sigmoid(xp, z)
    return z * s, s * (1 + z * (1 - s))


def _softplus(xp, z, inplace=False, slope=True):
    # log(1 + e^z) = max(z, 0) + log1p(e^-|z|): no overflow for large |z|
    return z * (z > 0) + xp.log1p(xp.exp(-abs(z))), _sigmoid(xp, z)


ACTIVATIONS: dict[str, Activation] = {
    a.name: a for a in (Activation("relu", _relu), Activation("silu", _silu), Activation("softplus", _softplus))
}


def activation(name: str) -> Activation:
    """The activation called ``name``; a ``ValueError`` naming the valid ones otherwise."""
    if name not in ACTIVATIONS:
        raise ValueError(f"activation '{name}' is not one of {tuple(ACTIVATIONS)}")
    return ACTIVATIONS[name]


def mlp(x, weights: list, biases: list, act: Activation, xp, grad: bool = False, inplace: bool = True, affine=None):
    """The stacked MLP at inputs x (..., M, d): output (..., M) and, if ``grad``, its gradient w.r.t. x
    (..., M, d), else None. ``weights[i]`` (..., a, b) and ``biases[i]`` (..., 1, b) broadcast against x
    (a leading body axis K, or none for one body); ``xp``: the ``numpy`` or ``torch`` module of the arrays.

    Forward z_i = h_{i-1} W_i + b_i, h_i = a(z_i) (the last layer linear); backward by the chain rule,
    d out / d z_i = (d out / d z_{i+1}) W_{i+1}^T * a'(z_i), d out / d x = (d out / d z_0) W_0^T.
    ``inplace``: intermediate arrays are updated in place (False where autograd records the pass: training);
    ``affine(h, W, b)``: a fused h W + b where the namespace has one (``torch.baddbmm``)."""
    h, slopes, last = x, [], len(weights) - 1
    for i, (W, b) in enumerate(zip(weights, biases)):
        if affine is not None:
            h = affine(b, h, W)
        elif inplace:
            h = h @ W
            h += b
        else:
            h = h @ W + b
        if i < last:
            h, slope = act.value_and_slope(xp, h, inplace, grad)
            if grad:
                slopes.append(slope)
    out = h[..., 0]
    if not grad:
        return out, None
    g = weights[last][..., 0][..., None, :] * slopes[-1]  # d out / d z_{last-1}: (..., M, H)
    for i in range(last - 1, 0, -1):
        g = g @ weights[i].mT
        g *= slopes[i - 1]
    return out, g @ weights[0].mT
