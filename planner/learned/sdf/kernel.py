"""The learned robot SDF at one configuration, in NumPy: the CPU fast path of ``CollisionModel``.

Same mathematics as the torch path (``FrozenSDF.fold`` / ``world_residual``): bodies are screened
in the world frame by their bounding spheres, the body transforms are folded into each network's
first layer, and only the (body, point) pairs within the cutoff go through the networks. On one CPU
thread a NumPy call costs a few microseconds against torch's ten or so, which dominates below
~5,000 points; above that the torch path's batched kernels win, so ``CollisionModel`` picks by size.
"""

from __future__ import annotations

import numpy as np

from .activations import mlp
from .weights import SPHERE_EPS

CHUNK = 512  # padded points per body per pass: the (K, CHUNK, H) activations stay in L2


class NumpySDF:
    """The link networks (``SdfWeights``, or a ``LinkSDF``: anything with ``to_arrays`` and ``act``) as NumPy
    arrays (float32 by default), evaluated for all bodies of one configuration."""

    def __init__(self, weights, dtype=np.float32):
        self.dtype = np.dtype(dtype)
        arrays = weights.to_arrays()
        count = sum(1 for k in arrays if k[:1] == "W" and k[1:].isdigit())
        self.W = [np.asarray(arrays[f"W{i}"]).astype(dtype) for i in range(count)]  # (K, a, b)
        self.b = [np.asarray(arrays[f"b{i}"]).astype(dtype) for i in range(count)]  # (K, 1, b)
        self.act = weights.act
        self.centre = np.asarray(arrays["centre"]).astype(dtype)
        self.radius = np.asarray(arrays["radius"]).astype(dtype)
        self.scale = np.asarray(arrays["scale"]).astype(dtype)
        self.K = len(self.centre)

    def per_body(self, T: np.ndarray, P: np.ndarray, cutoff: float | None) -> np.ndarray:
        """Distances (K, N) of every body to every point; pairs beyond ``cutoff`` keep the sphere bound."""
        return self._distances(T, P, cutoff, grad=False)[0]

    def nearest(self, T: np.ndarray, P: np.ndarray, cutoff: float | None, grad: bool):
        """Gamma (N,), nearest body (N,) and, if ``grad``, the world gradient (N, 3) of its distance.

        ``T`` (K, 4, 4) world-from-body, ``P`` (N, 3) world points, both in this kernel's dtype. Pairs
        farther than ``cutoff`` from a body's sphere get the sphere distance, a lower bound.
        """
        out, c, norm, pairs = self._distances(T, P, cutoff, grad)
        k = out.argmin(0)
        gamma = out[k, np.arange(out.shape[1])]
        if not grad:
            return gamma, k, None
        g_world = (P - c[k]) / norm[k, np.arange(len(k))][:, None]
        if pairs is not None:
            k_idx, n_idx, slot, g_res = pairs
            hit = k[n_idx] == k_idx  # pairs that are the nearest body of their point
            g_world[n_idx[hit]] += g_res[k_idx[hit], slot[hit]]
        return gamma, k, g_world

    def _distances(self, T: np.ndarray, P: np.ndarray, cutoff: float | None, grad: bool):
        """(K, N) distances, world sphere centres (K, 3), sphere norms (K, N) if ``grad``, and the
        evaluated pairs (body, point, slot, residual gradient) or None."""
        R, t = T[:, :3, :3], T[:, :3, 3]
        c = np.einsum("kij,kj->ki", R, self.centre) + t  # sphere centres, world (K, 3)
        out = (c @ P.T).__imul__(-2.0)
        out += np.einsum("ij,ij->i", P, P)[None]
        out += np.einsum("ij,ij->i", c, c)[:, None]
        np.maximum(out, 0.0, out=out)
        out += self.dtype.type(SPHERE_EPS**2)
        np.sqrt(out, out=out)
        norm = out.copy() if grad else None
        out -= self.radius[:, None]
        mask = out < cutoff if cutoff is not None else np.ones(out.shape, dtype=bool)
        k_idx, n_idx = np.nonzero(mask)  # sorted by body
        if not len(k_idx):
            return out, c, norm, None
        counts = np.count_nonzero(mask, axis=1)
        slot = np.arange(len(k_idx)) - (np.cumsum(counts) - counts)[k_idx]
        order = np.zeros((self.K, counts.max()), dtype=np.intp)
        order[k_idx, slot] = n_idx  # padding slots point at point 0 and are discarded
        W0 = np.matmul(R, self.W[0]) / self.scale[:, None, None]  # (K, 3, H)
        b0 = self.b[0] - np.matmul(c[:, None, :], W0)  # (K, 1, H)
        res, g_res = self._residual(P[order], W0, b0, grad)
        out[k_idx, n_idx] += res[k_idx, slot]
        return out, c, norm, (k_idx, n_idx, slot, g_res)

    def _residual(self, X: np.ndarray, W0: np.ndarray, b0: np.ndarray, grad: bool):
        """s_k * mlp_k (K, M) at world points X (K, M, 3) and, if asked, its world gradient (K, M, 3)."""
        M = X.shape[1]
        if M > CHUNK:
            parts = [self._residual(X[:, i : i + CHUNK], W0, b0, grad) for i in range(0, M, CHUNK)]
            res = np.concatenate([p[0] for p in parts], axis=1)
            return res, np.concatenate([p[1] for p in parts], axis=1) if grad else None
        with np.errstate(over="ignore"):  # exp of a large |z| in silu / softplus: inf, then the exact limit
            res, g = mlp(X, [W0, *self.W[1:]], [b0, *self.b[1:]], self.act, np, grad)
        scale = self.scale[:, None]
        return res * scale, None if g is None else g * scale[..., None]
