"""The CasADi twin of the learned distance, built from the stored arrays and the CasADi FK.

Networks are written as MX matrix expressions over a block of points (one weight matrix product
per layer, not one scalar node per weight), so evaluation and derivatives stay fast inside IPOPT.
The twin evaluates every body (no cutoff): it equals the torch model with ``cutoff=None``.
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from .sdf.network import SPHERE_EPS


def _act(name: str, z: ca.MX) -> ca.MX:
    if name == "relu":
        return ca.fmax(z, 0)
    if name == "silu":
        return z / (1 + ca.exp(-z))
    return ca.log1p(ca.exp(z))


class SymbolicModel:
    """CasADi building blocks of one ``CollisionModel``: per-body distance, Gamma, S(q), P(s), D."""

    def __init__(self, model):
        self.model = model
        self.robot = model.robot
        arrays = model.net.to_arrays()
        self.act = model.net.act_name
        self.layers = [
            (arrays[f"W{i}"].astype(np.float64), arrays[f"b{i}"].astype(np.float64))
            for i in range(model.net.layers + 1)
        ]
        self.centre = arrays["centre"].astype(np.float64)
        self.radius = arrays["radius"].astype(np.float64)
        self.scale = arrays["scale"].astype(np.float64)
        self.sc = model.selfcollision

    def body_distance(self, k: int, T: ca.MX, P: ca.MX) -> ca.MX:
        """(1, m) distance of body k posed at T (4x4) to points P (3, m), world frame."""
        R, t = T[:3, :3], T[:3, 3]
        m = P.shape[1]
        p_body = ca.mtimes(R.T, P - ca.repmat(t, 1, m))
        rel = p_body - ca.repmat(ca.DM(self.centre[k]), 1, m)
        sphere = ca.sqrt(ca.sum1(rel * rel) + SPHERE_EPS**2) - self.radius[k]
        h = rel / self.scale[k]
        for i, (W, b) in enumerate(self.layers):
            h = ca.mtimes(ca.DM(W[k].T), h) + ca.repmat(ca.DM(b[k].T), 1, m)
            if i < len(self.layers) - 1:
                h = _act(self.act, h)
        return sphere + self.scale[k] * h

    def gamma(self, q: ca.MX, P: ca.MX) -> ca.MX:
        """(1, m) Gamma(q, P): minimum over bodies."""
        poses = self.robot.fk_casadi(q)
        per_body = [self.body_distance(k, poses[k], P) for k in range(self.robot.K)]
        out = per_body[0]
        for d in per_body[1:]:
            out = ca.fmin(out, d)
        return out

    def score(self, q: ca.MX) -> ca.MX:
        """SVM score S(q) (positive = free); 0 when the model has no SVM."""
        sc = self.sc
        if sc is None:
            return ca.MX(0)
        x = _normalise(sc, q)
        sv = ca.DM(sc.support_vectors)
        sq = ca.DM(np.sum(sc.support_vectors**2, axis=1))
        dist2 = sq - 2 * ca.mtimes(sv, x) + ca.sumsqr(x)
        return ca.dot(ca.DM(sc.dual_coef), ca.exp(-sc.gamma * dist2)) + float(sc.intercept)

    def penalty(self, s: ca.MX) -> ca.MX:
        """P(s) = -1 / (1 + exp(k s + b0)); 0 without an SVM."""
        if self.sc is None:
            return ca.MX(0) * s
        return -1 / (1 + ca.exp(self.sc.k * s + self.sc.b0))

    def distance(self, q: ca.MX, P: ca.MX) -> ca.MX:
        """(1, m) D(q, P) = Gamma + P(S(q))."""
        return self.gamma(q, P) + self.penalty(self.score(q))


def _normalise(sc, q):
    lower, upper = np.asarray(sc.norm_lower, float), np.asarray(sc.norm_upper, float)
    unit = (q - ca.DM(lower)) / ca.DM(upper - lower)
    return 2 * unit - 1 if sc.norm_mode == "symmetric" else unit


@cache
def _symbolic(model) -> SymbolicModel:
    return SymbolicModel(model)


def distance_function(model, n_points: int | None = None) -> ca.Function:
    """``casadi.Function`` "distance": (q (n,), points (3, N)) -> d (N,), N = ``n_points`` (default 1)."""
    sym = _symbolic(model)
    N = 1 if n_points is None else int(n_points)
    q = ca.MX.sym("q", model.robot.n)
    P = ca.MX.sym("points", 3, N)
    d = sym.distance(q, P).T
    return ca.Function("distance", [q, P], [d], ["q", "points"], ["d"])


def symbolic_model(model) -> SymbolicModel:
    """The cached CasADi building blocks of ``model`` (used by trajectory optimisation and IK)."""
    return _symbolic(model)
