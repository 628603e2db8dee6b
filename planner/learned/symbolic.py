"""The CasADi twin of the learned distance, built from the stored arrays and the CasADi FK.

Networks are written as MX matrix expressions over a block of points (one weight matrix product
per layer, not one scalar node per weight), so evaluation and derivatives stay fast inside IPOPT.
The twin evaluates every body (no cutoff): it equals the torch model with ``cutoff=None``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..cache import Cache
from ..errors import InputError
from .sdf.weights import SPHERE_EPS
from .selfcollision import input_columns


class SymbolicModel:
    """CasADi building blocks of one ``CollisionModel``: per-body distance, Gamma, S(q), P(s), D."""

    def __init__(self, model):
        self.model = model
        self.robot = model.robot
        arrays = model.weights.to_arrays()
        self.act = model.weights.act  # the same Activation the torch and NumPy evaluators use, on casadi
        self.layers = [
            (arrays[f"W{i}"].astype(np.float64), arrays[f"b{i}"].astype(np.float64))
            for i in range(model.weights.layers + 1)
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
                h = self.act(ca, h)
        return sphere + self.scale[k] * h

    def body_distance_and_gradient(self, k: int, T: ca.MX, P: ca.MX) -> tuple[ca.MX, ca.MX]:
        """``body_distance`` (1, m) and its world-frame gradient w.r.t. the points (3, m), by a manual backward pass."""
        R, t = T[:3, :3], T[:3, 3]
        m = P.shape[1]
        rel = ca.mtimes(R.T, P - ca.repmat(t, 1, m)) - ca.repmat(ca.DM(self.centre[k]), 1, m)
        norm = ca.sqrt(ca.sum1(rel * rel) + SPHERE_EPS**2)
        h, pre, last = rel / self.scale[k], [], len(self.layers) - 1
        for i, (W, b) in enumerate(self.layers):
            z = ca.mtimes(ca.DM(W[k].T), h) + ca.repmat(ca.DM(b[k].T), 1, m)
            if i < last:
                h, slope = self.act.value_and_slope(ca, z)
                pre.append(slope)
            else:
                h = z
        delta = ca.repmat(ca.DM(self.layers[last][0][k]), 1, m)  # d out / d a_last, (H, m)
        for i in range(last - 1, -1, -1):
            delta = ca.mtimes(ca.DM(self.layers[i][0][k]), delta * pre[i])
        g_body = delta + rel / ca.repmat(norm, 3, 1)  # the network's input scaling cancels its output scaling
        return norm - self.radius[k] + self.scale[k] * h, ca.mtimes(R, g_body)

    def body_rows(self, q: ca.MX, bodies: list[tuple[int, np.ndarray]]) -> tuple[ca.MX, ca.MX]:
        """Distances (R,) of each (body, points (m, 3)) pair at q, and their analytic Jacobian (R, n) in q.

        Joint j moves body points with velocity w_j x (y - o_j), so a fixed point p sees
        dd/dq_j = -g . (w_j x (p - o_j)) = -w_j . (p x g) + (w_j x o_j) . g (revolute) or -w_j . g (prismatic).
        """
        poses = self.robot.fk_casadi(q)
        axes, origins = self.robot.joints_casadi(q)
        w_x_o = ca.cross(axes, origins)
        chain = self.robot.chain
        revolute = np.asarray(chain.revolute, float)
        d_rows, j_rows = [], []
        for k, points in bodies:
            P = ca.DM(np.asarray(points, float).T)
            d, g = self.body_distance_and_gradient(k, poses[k], P)
            anc = self.model.ancestors[k]  # (n,) joints that move body k
            rot = ca.mtimes(w_x_o.T, g) - ca.mtimes(axes.T, ca.cross(P, g))  # (n, m)
            trans = -ca.mtimes(axes.T, g)
            J_t = ca.mtimes(ca.DM(np.diag(revolute * anc)), rot) + ca.mtimes(
                ca.DM(np.diag((1 - revolute) * anc)), trans
            )
            d_rows.append(d.T)
            j_rows.append(J_t.T)
        return ca.vertcat(*d_rows), ca.vertcat(*j_rows)

    def _kernel(self, q: ca.MX) -> tuple[ca.MX, ca.MX]:
        """The SVM inputs x(q) (m,) and the RBF kernel row exp(-gamma |x - x_i|^2) (M,) as matrix expressions."""
        sc = self.sc
        x = _normalise(sc, q)
        sq = ca.DM(np.sum(sc.support_vectors**2, axis=1))
        return x, ca.exp(-sc.gamma * (sq - 2 * ca.mtimes(ca.DM(sc.support_vectors), x) + ca.sumsqr(x)))

    def score_and_gradient(self, q: ca.MX) -> tuple[ca.MX, ca.MX]:
        """S(q) and its analytic gradient (1, n) (the paper's eq. 8), as matrix expressions."""
        sc = self.sc
        x, kernel = self._kernel(q)
        s_raw = ca.dot(ca.DM(sc.dual_coef), kernel)
        coef_sv = ca.DM(sc.dual_coef[:, None] * sc.support_vectors)
        grad_x = -2 * sc.gamma * (x * s_raw - ca.mtimes(coef_sv.T, kernel))
        if not sc.periodic.any():
            return s_raw + float(sc.intercept), (grad_x * ca.DM(sc.dx_dq)).T
        first, scale = input_columns(sc.periodic), sc.dx_dq  # the NumPy model's ``_chain``
        grad_q = [
            scale[j] * (ca.cos(q[j]) * grad_x[c + 1] - ca.sin(q[j]) * grad_x[c]) if p else grad_x[c] * scale[j]
            for j, (c, p) in enumerate(zip(first, sc.periodic))
        ]
        return s_raw + float(sc.intercept), ca.vertcat(*grad_q).T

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
        return ca.dot(ca.DM(sc.dual_coef), self._kernel(q)[1]) + float(sc.intercept)

    def penalty(self, s: ca.MX) -> ca.MX:
        """P(s) = -1 / (1 + exp(k s + b0)); 0 without an SVM."""
        if self.sc is None:
            return ca.MX(0) * s
        return -1 / (1 + ca.exp(self.sc.k * s + self.sc.b0))

    def distance(self, q: ca.MX, P: ca.MX) -> ca.MX:
        """(1, m) D(q, P) = Gamma + P(S(q))."""
        return self.gamma(q, P) + self.penalty(self.score(q))


def _normalise(sc, q):
    """The SVM inputs (m,) of q (n,): ``selfcollision.normalise`` as an expression."""
    lower, upper = np.asarray(sc.norm_lower, float), np.asarray(sc.norm_upper, float)
    unit = (q - ca.DM(lower)) / ca.DM(upper - lower)
    x = 2 * unit - 1 if sc.norm_mode == "symmetric" else unit
    if not sc.periodic.any():
        return x
    scale, offset = (1.0, 0.0) if sc.norm_mode == "symmetric" else (0.5, 0.5)
    parts = []
    for j, p in enumerate(sc.periodic):
        parts += [offset + scale * ca.cos(q[j]), offset + scale * ca.sin(q[j])] if p else [x[j]]
    return ca.vertcat(*parts)


_symbolic: Cache[object, SymbolicModel] = Cache(SymbolicModel, "CasADi twins by model", maxsize=8)


def distance_function(model, n_points: int | None = None) -> ca.Function:
    """``casadi.Function`` "distance": (q (n,), points (3, N)) -> d (N,), N = ``n_points`` (default 1; a whole
    number >= 0, else InputError)."""
    valid = isinstance(n_points, (int, np.integer)) and not isinstance(n_points, bool) and n_points >= 0
    if n_points is not None and not valid:
        raise InputError(
            f"n_points must be a whole number >= 0 (the points' columns per call) or None (1); got {n_points!r}"
        )
    sym = _symbolic(model)
    N = 1 if n_points is None else int(n_points)
    q = ca.MX.sym("q", model.robot.n)
    P = ca.MX.sym("points", 3, N)
    d = sym.distance(q, P).T
    return ca.Function("distance", [q, P], [d], ["q", "points"], ["d"])


def symbolic_model(model) -> SymbolicModel:
    """The cached CasADi building blocks of ``model`` (used by trajectory optimisation and IK)."""
    return _symbolic(model)
