"""K small MLPs, one per body, stored as stacked weight tensors and evaluated with batched matmul.

Each body's network predicts a non-negative residual over the signed distance to its bounding
sphere: d_k(p) = sphere_k(p) + s_k * mlp_k((p - c_k) / s_k), where sphere_k(p) = |p - c_k|_eps - r_k.
The sphere contains the body, so the exact residual is >= 0, bounded, and slowly varying far away:
the network spends its capacity near the surface. (An improvement over the paper's plain MLP.)
"""

from __future__ import annotations

import numpy as np
import torch

from .activations import activation, mlp
from .weights import SPHERE_EPS, SdfWeights


class LinkSDF(torch.nn.Module):
    """Stacked per-body SDF networks: points (K, N, 3) in each body's frame -> distances (K, N)."""

    def __init__(
        self,
        centre: np.ndarray,
        radius: np.ndarray,
        scale: np.ndarray,
        hidden: int = 64,
        layers: int = 2,
        act: str = "silu",
        seed: int = 0,
    ):
        super().__init__()
        K = len(centre)
        self.K, self.hidden, self.layers, self.act_name = K, hidden, layers, act
        self.act = activation(act)
        self.register_buffer("centre", torch.as_tensor(centre, dtype=torch.float32))  # (K, 3) m
        self.register_buffer("radius", torch.as_tensor(radius, dtype=torch.float32))  # (K,) m
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32))  # (K,) m
        gen = torch.Generator().manual_seed(seed)
        sizes = [3] + [hidden] * layers + [1]
        self.weights = torch.nn.ParameterList()
        self.biases = torch.nn.ParameterList()
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            bound = (6.0 / a) ** 0.5 if i < layers else (1.0 / a) ** 0.5
            self.weights.append(torch.nn.Parameter((torch.rand(K, a, b, generator=gen) * 2 - 1) * bound * 0.5))
            self.biases.append(torch.nn.Parameter(torch.zeros(K, 1, b)))

    def residual(self, x: torch.Tensor) -> torch.Tensor:
        """MLP on normalised inputs x (K, N, 3) -> (K, N) (``activations.mlp``, differentiable by autograd)."""
        weights = [W.to(x.dtype) for W in self.weights]
        return mlp(x, weights, [b.to(x.dtype) for b in self.biases], self.act, torch, inplace=False)[0]

    def forward(self, p_body: torch.Tensor) -> torch.Tensor:
        centre = self.centre.to(p_body.dtype)
        scale = self.scale.to(p_body.dtype)[:, None]
        rel = p_body - centre[:, None, :]
        sphere = torch.sqrt((rel * rel).sum(-1) + SPHERE_EPS**2) - self.radius.to(p_body.dtype)[:, None]
        return sphere + scale * self.residual(rel / scale[..., None])

    # --- plain-array storage (never pickles) -------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        arrays = {"centre": self.centre.numpy(), "radius": self.radius.numpy(), "scale": self.scale.numpy()}
        for i, (W, b) in enumerate(zip(self.weights, self.biases)):
            arrays[f"W{i}"] = W.detach().numpy().astype(np.float32)
            arrays[f"b{i}"] = b.detach().numpy().astype(np.float32)
        return arrays

    @classmethod
    def from_weights(cls, weights: SdfWeights) -> LinkSDF:
        """The torch module of checked plain weights (``planner.learned.sdf.weights``)."""
        arrays, layers = weights.arrays, weights.layers
        net = cls(arrays["centre"], arrays["radius"], arrays["scale"], weights.hidden, layers, weights.act_name)
        with torch.no_grad():
            for i in range(layers + 1):
                net.weights[i].copy_(torch.as_tensor(arrays[f"W{i}"]))
                net.biases[i].copy_(torch.as_tensor(arrays[f"b{i}"]))
        return net

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], act: str, where: str = "arrays") -> LinkSDF:
        """The networks stored by ``to_arrays``; a ``ModelError`` naming ``where`` unless ``SdfWeights`` accepts
        them (sizes inferred from the arrays themselves, ``act`` a known activation)."""
        return cls.from_weights(SdfWeights(arrays, act, where))


class FrozenSDF:
    """The networks' tensors detached once in the evaluation dtype: the fast path does no per-call conversions."""

    def __init__(self, net: LinkSDF, dtype: torch.dtype, device: torch.device):
        self.K, self.hidden, self.layers, self.act = net.K, net.hidden, net.layers, net.act
        self.act_name = net.act_name
        self.W = [w.detach().to(device, dtype).contiguous() for w in net.weights]
        self.b = [b.detach().to(device, dtype).contiguous() for b in net.biases]
        self.centre = net.centre.to(device, dtype)
        self.radius = net.radius.to(device, dtype)
        self.scale = net.scale.to(device, dtype)

    @torch.no_grad()
    def value(self, rel: torch.Tensor) -> torch.Tensor:
        """d_k (K, M) for points relative to each body's centre, rel = p_body - c_k (K, M, 3)."""
        return self.value_and_gradient(rel, grad=False)[0]

    @torch.no_grad()
    def value_and_gradient(self, rel: torch.Tensor, grad: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
        """d_k (K, M) and, if ``grad``, its gradient w.r.t. the body-frame point (K, M, 3) (``activations.mlp``:
        the network's input scaling cancels its output scaling)."""
        scale = self.scale[:, None]
        norm = torch.sqrt((rel * rel).sum(-1, keepdim=True) + SPHERE_EPS**2)
        res, g = mlp(rel / scale[..., None], self.W, self.b, self.act, torch, grad, affine=torch.baddbmm)
        value = norm.squeeze(-1) - self.radius[:, None] + scale * res
        return value, None if g is None else g + rel / norm

    def fold(self, R: torch.Tensor, c_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """First layer (K, 3, H), (K, 1, H) acting on world points: the body transforms and input scaling folded in.

        (R^T (p - t) - c) / s @ W0 + b0 = p @ (R W0 / s) + (b0 - c_world @ (R W0 / s)), with c_world = R c + t.
        """
        W0 = torch.bmm(R, self.W[0]).div_(self.scale[:, None, None])
        return W0, torch.baddbmm(self.b[0], c_world[:, None, :], W0, alpha=-1.0)

    @torch.no_grad()
    def world_residual(self, X: torch.Tensor, W0: torch.Tensor, b0: torch.Tensor, grad: bool):
        """s_k * mlp_k (K, M) at world points X (K, M, 3) through the folded first layer, and its world gradient."""
        scale = self.scale[:, None]
        res, g = mlp(X, [W0, *self.W[1:]], [b0, *self.b[1:]], self.act, torch, grad, affine=torch.baddbmm)
        return res * scale, None if g is None else g * scale[..., None]


def value_and_gradient(net: LinkSDF, p_body: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """d_k (K, M) and its gradient w.r.t. body-frame points (K, M, 3); frozen weights cached per dtype/device."""
    key = (p_body.dtype, p_body.device)
    cache = net.__dict__.setdefault("_frozen_cache", {})
    if key not in cache:
        cache[key] = FrozenSDF(net, p_body.dtype, p_body.device)
    frozen = cache[key]
    return frozen.value_and_gradient(p_body - frozen.centre[:, None, :])
