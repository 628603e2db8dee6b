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


def value_and_gradient(net: LinkSDF, p_body: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """d_k (K, M) and its gradient w.r.t. the body-frame point (K, M, 3), by a fused manual backward pass."""
    dtype = p_body.dtype
    centre = net.centre.to(dtype)
    scale = net.scale.to(dtype)[:, None]
    rel = p_body - centre[:, None, :]
    norm = torch.sqrt((rel * rel).sum(-1, keepdim=True) + SPHERE_EPS**2)
    h = rel / scale[..., None]
    slopes = []
    last = len(net.weights) - 1
    for i, (W, b) in enumerate(zip(net.weights, net.biases)):
        z = torch.baddbmm(b.to(dtype), h, W.to(dtype))
        if i < last:
            h, slope = _act_and_grad(net.act_name, z)
            slopes.append(slope)
        else:
            h = z
    value = norm.squeeze(-1) - net.radius.to(dtype)[:, None] + scale * h.squeeze(-1)
    g = net.weights[last].to(dtype).transpose(1, 2)  # (K, 1, H)
    g = g * slopes[-1]
    for i in range(last - 1, 0, -1):
        g = torch.bmm(g, net.weights[i].to(dtype).transpose(1, 2)) * slopes[i - 1]
    grad = torch.bmm(g, net.weights[0].to(dtype).transpose(1, 2))  # d mlp / d x; x = rel / scale cancels scale
    return value, grad + rel / norm


class Workspace:
    """Reusable activation buffers: fresh multi-MB tensors per call cost more in page faults than the maths."""

    def __init__(self):
        self._buffers: dict[tuple, list[torch.Tensor]] = {}

    def get(self, net: LinkSDF, M: int, dtype: torch.dtype, device: torch.device, count: int) -> list[torch.Tensor]:
        key = (M, dtype, device, count)
        if key not in self._buffers:
            if len(self._buffers) > 16:
                self._buffers.clear()
            sizes = [net.hidden] * net.layers + [1]
            self._buffers[key] = [torch.empty(net.K, M, s, dtype=dtype, device=device) for s in sizes * count]
        return self._buffers[key]


@torch.no_grad()
def fast_value(net: LinkSDF, p_body: torch.Tensor, work: Workspace) -> torch.Tensor:
    """d_k (K, M) like ``net(p_body)``, with in-place activations into reused buffers."""
    dtype = p_body.dtype
    centre, scale = net.centre.to(dtype), net.scale.to(dtype)[:, None]
    rel = p_body - centre[:, None, :]
    sphere = torch.sqrt((rel * rel).sum(-1) + SPHERE_EPS**2) - net.radius.to(dtype)[:, None]
    h = rel.div_(scale[..., None])
    bufs = work.get(net, p_body.shape[1], dtype, p_body.device, 1)
    last = len(net.weights) - 1
    for i, (W, b) in enumerate(zip(net.weights, net.biases)):
        torch.baddbmm(b.detach().to(dtype), h, W.detach().to(dtype), out=bufs[i])
        h = bufs[i]
        if i < last:
            _activate_(net.act_name, h)
    return sphere.add_(scale * h.squeeze(-1))


def _activate_(name: str, z: torch.Tensor) -> None:
    if name == "relu":
        z.clamp_min_(0)
    elif name == "silu":
        z.mul_(torch.sigmoid(z))
    else:
        z.copy_(torch.nn.functional.softplus(z))
