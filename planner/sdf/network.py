"""K small MLPs, one per body, stored as stacked weight tensors and evaluated with batched matmul.

Each body's network predicts a non-negative residual over the signed distance to its bounding
sphere: d_k(p) = sphere_k(p) + s_k * mlp_k((p - c_k) / s_k), where sphere_k(p) = |p - c_k|_eps - r_k.
The sphere contains the body, so the exact residual is >= 0, bounded, and slowly varying far away:
the network spends its capacity near the surface. (An improvement over the paper's plain MLP.)
"""

from __future__ import annotations

import numpy as np
import torch

ACTIVATIONS = ("relu", "silu", "softplus")
SPHERE_EPS = 1e-2  # m; smooths |p - c| at the centre so the prior has second derivatives everywhere


def activation(name: str):
    if name == "relu":
        return torch.relu
    if name == "silu":
        return torch.nn.functional.silu
    if name == "softplus":
        return torch.nn.functional.softplus
    raise ValueError(f"activation '{name}' is not one of {ACTIVATIONS}")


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
        """MLP on normalised inputs x (K, N, 3) -> (K, N)."""
        h = x
        last = len(self.weights) - 1
        for i, (W, b) in enumerate(zip(self.weights, self.biases)):
            h = torch.baddbmm(b.to(h.dtype), h, W.to(h.dtype))
            if i < last:
                h = self.act(h)
        return h.squeeze(-1)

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
    def from_arrays(cls, arrays: dict[str, np.ndarray], act: str) -> LinkSDF:
        layers = sum(1 for k in arrays if k.startswith("W")) - 1
        hidden = arrays["W0"].shape[2]
        net = cls(arrays["centre"], arrays["radius"], arrays["scale"], hidden, layers, act)
        with torch.no_grad():
            for i in range(layers + 1):
                net.weights[i].copy_(torch.as_tensor(arrays[f"W{i}"]))
                net.biases[i].copy_(torch.as_tensor(arrays[f"b{i}"]))
        return net


def _act_and_grad(name: str, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Activation value and its derivative, elementwise."""
    if name == "relu":
        return torch.relu(z), (z > 0).to(z.dtype)
    s = torch.sigmoid(z)
    if name == "silu":
        return z * s, s * (1 + z * (1 - s))
    return torch.nn.functional.softplus(z), s


class FrozenSDF:
    """The networks' tensors detached once in the evaluation dtype: the fast path does no per-call conversions."""

    def __init__(self, net: LinkSDF, dtype: torch.dtype, device: torch.device):
        self.K, self.hidden, self.layers, self.act_name = net.K, net.hidden, net.layers, net.act_name
        self.W = [w.detach().to(device, dtype).contiguous() for w in net.weights]
        self.b = [b.detach().to(device, dtype).contiguous() for b in net.biases]
        self.centre = net.centre.to(device, dtype)
        self.radius = net.radius.to(device, dtype)
        self.scale = net.scale.to(device, dtype)
        self.Wt = [w.transpose(1, 2).contiguous() for w in self.W]  # for the backward pass
        self._buffers: dict[tuple, list[torch.Tensor]] = {}

    def _bufs(self, M: int) -> list[torch.Tensor]:
        """Activation buffers reused across calls: fresh multi-MB tensors cost more in page faults than the maths."""
        if M not in self._buffers:
            if len(self._buffers) > 16:
                self._buffers.clear()
            sizes = [self.hidden] * self.layers + [1]
            self._buffers[M] = [
                torch.empty(self.K, M, s, dtype=self.W[0].dtype, device=self.W[0].device) for s in sizes
            ]
        return self._buffers[M]

    @torch.no_grad()
    def value(self, rel: torch.Tensor) -> torch.Tensor:
        """d_k (K, M) for points relative to each body's centre, rel = p_body - c_k (K, M, 3)."""
        scale = self.scale[:, None]
        sphere = torch.sqrt((rel * rel).sum(-1) + SPHERE_EPS**2) - self.radius[:, None]
        h = rel / scale[..., None]
        bufs = self._bufs(rel.shape[1])
        last = len(self.W) - 1
        for i in range(last + 1):
            torch.baddbmm(self.b[i], h, self.W[i], out=bufs[i])
            h = bufs[i]
            if i < last:
                _activate_(self.act_name, h)
        return sphere.add_(scale * h.squeeze(-1))

    @torch.no_grad()
    def value_and_gradient(self, rel: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """d_k (K, M) and its gradient w.r.t. the body-frame point (K, M, 3), by a fused manual backward pass."""
        scale = self.scale[:, None]
        norm = torch.sqrt((rel * rel).sum(-1, keepdim=True) + SPHERE_EPS**2)
        h = rel / scale[..., None]
        slopes = []
        last = len(self.W) - 1
        for i in range(last + 1):
            z = torch.baddbmm(self.b[i], h, self.W[i])
            if i < last:
                h, slope = _act_and_grad(self.act_name, z)
                slopes.append(slope)
            else:
                h = z
        value = norm.squeeze(-1) - self.radius[:, None] + scale * h.squeeze(-1)
        g = self.Wt[last] * slopes[-1]
        for i in range(last - 1, 0, -1):
            g = torch.bmm(g, self.Wt[i]).mul_(slopes[i - 1])
        return value, torch.bmm(g, self.Wt[0]).add_(rel / norm)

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
        last = len(self.W) - 1
        weights = [W0] + self.W[1:]
        biases = [b0] + self.b[1:]
        if not grad:
            bufs = self._bufs(X.shape[1])
            h = X
            for i in range(last + 1):
                torch.baddbmm(biases[i], h, weights[i], out=bufs[i])
                h = bufs[i]
                if i < last:
                    _activate_(self.act_name, h)
            return h.squeeze(-1).mul_(scale), None
        h, slopes = X, []
        for i in range(last + 1):
            z = torch.baddbmm(biases[i], h, weights[i])
            if i < last:
                h, slope = _act_and_grad(self.act_name, z)
                slopes.append(slope)
            else:
                h = z
        g = self.Wt[last] * slopes[-1]
        for i in range(last - 1, 0, -1):
            g = torch.bmm(g, self.Wt[i]).mul_(slopes[i - 1])
        g = torch.bmm(g, W0.transpose(1, 2)).mul_(scale[..., None])
        return h.squeeze(-1).mul_(scale), g


def _activate_(name: str, z: torch.Tensor) -> None:
    if name == "relu":
        z.clamp_min_(0)
    elif name == "silu":
        z.mul_(torch.sigmoid(z))
    else:
        z.copy_(torch.nn.functional.softplus(z))


def value_and_gradient(net: LinkSDF, p_body: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """d_k (K, M) and its gradient w.r.t. body-frame points (K, M, 3); frozen weights cached per dtype/device."""
    key = (p_body.dtype, p_body.device)
    cache = net.__dict__.setdefault("_frozen_cache", {})
    if key not in cache:
        cache[key] = FrozenSDF(net, p_body.dtype, p_body.device)
    frozen = cache[key]
    return frozen.value_and_gradient(p_body - frozen.centre[:, None, :])
