"""The trajectory optimiser's constraint rows and their Jacobian in NumPy, handed to IPOPT as one callback.

The same arithmetic as the CasADi twin's ``SymbolicModel.body_rows`` and ``score_and_gradient``
(tests hold them equal), evaluated in a few batched array operations per body instead of a CasADi
graph of one small node group per (location, body): on the shelf problems with ~1,000 rows the graph
cost 5 ms per evaluation and 16 ms per Jacobian, and 0.2-0.7 s to build per NLP (measured).
"""

from __future__ import annotations

import itertools
import weakref
from collections.abc import Callable

import casadi as ca
import numpy as np

from ..cache import Cache
from ..learned.sdf.activations import mlp
from ..learned.sdf.weights import SPHERE_EPS
from ..robot.kinematics import point_jacobian


class BodyNetworks:
    """A ``LinkSDF``'s per-body networks in float64 NumPy, for points in each body's own frame."""

    def __init__(self, model):
        arrays = model.weights.to_arrays()
        count = model.weights.layers + 1
        self.act = model.weights.act
        self.W = [arrays[f"W{i}"].astype(np.float64) for i in range(count)]  # (K, a, b)
        self.b = [arrays[f"b{i}"].astype(np.float64).reshape(len(self.W[i]), 1, -1) for i in range(count)]
        self.centre = arrays["centre"].astype(np.float64)
        self.radius = arrays["radius"].astype(np.float64)
        self.scale = arrays["scale"].astype(np.float64)

    def distance(self, k: int, p_body: np.ndarray) -> np.ndarray:
        """Distance (m,) of body k to body-frame points (m, 3)."""
        return self.distance_and_gradient(k, p_body, grad=False)[0]

    def near_pairs(self, poses: np.ndarray, P: np.ndarray, cutoff: float, tree=None):
        """All (location, body, point, distance) with the point within ``cutoff`` of the body's bounding
        sphere, for poses (L, K, 4, 4) and world points P (N, 3). Candidates come from a k-d tree over P
        (``scipy.spatial.cKDTree``, built here if not given): the pairs near the arm are a few percent of
        all L K N, which a dense screening product paid for in full (measured: 25 ms of 52 per call)."""
        from scipy.spatial import cKDTree

        L, K = poses.shape[:2]
        R, t = poses[..., :3, :3], poses[..., :3, 3]
        centres = (np.einsum("lkij,kj->lki", R, self.centre) + t).reshape(-1, 3)  # (L K, 3)
        tree = cKDTree(P) if tree is None else tree
        hits = tree.query_ball_point(centres, np.tile(self.radius, L) + cutoff, return_sorted=False)
        counts = np.fromiter(map(len, hits), dtype=np.intp, count=len(hits))
        lk = np.repeat(np.arange(L * K), counts)
        point = np.fromiter(itertools.chain.from_iterable(hits), dtype=np.intp, count=int(counts.sum()))
        loc, body = lk // K, lk % K
        dist = np.empty(len(point))
        for k in np.unique(body):
            sel = np.flatnonzero(body == k)
            p_body = np.einsum("mji,mj->mi", R[loc[sel], k], P[point[sel]] - t[loc[sel], k])
            dist[sel] = self.distance(k, p_body)
        return loc, body, point, dist

    def distance_and_gradient(self, k: int, p_body: np.ndarray, grad: bool = True):
        """Distance (m,) of body k to body-frame points (m, 3) and, if ``grad``, its gradient w.r.t. the points
        (m, 3) (``activations.mlp``; the network's input scaling cancels its output scaling)."""
        rel = p_body - self.centre[k]
        norm = np.sqrt(np.einsum("ij,ij->i", rel, rel) + SPHERE_EPS**2)
        weights, biases = [W[k] for W in self.W], [b[k] for b in self.b]
        with np.errstate(over="ignore"):
            res, g = mlp(rel / self.scale[k], weights, biases, self.act, np, grad)
        d = norm - self.radius[k] + self.scale[k] * res
        return d, None if g is None else g + rel / norm[:, None]


class TrajectoryRows:
    """Rows d(q(tau)) >= eps for active (location, body, points) groups and S(q(tau)) >= s_min rows.

    ``entries``: (location, body, point indices) with body -1 for a location's S row. A group's row
    is the soft minimum of its points' distances, -t log sum exp(-d_i / t) with t = ``temperature``:
    smooth, never above the smallest d_i (so the row is conservative), and within t log(m) of it. One
    row per group keeps IPOPT's systems small (the per-point rows it replaces were 8x as many).
    ``temperature=None``: one row per point instead. Rows come in the twin's order
    (``TrajectoryOptimiser._twin_rows``): by location, bodies ascending, the S row last.
    A location tau sits between waypoints floor(tau) and floor(tau) + 1 with weight tau - floor(tau);
    the Jacobian is taken in X, the interior waypoints (T - 2, n) flattened, with its sparsity fixed
    at construction (each row touches the n joints of at most two waypoints).
    """

    def __init__(
        self,
        model,
        start,
        goal,
        T: int,
        taus,
        entries,
        cloud: np.ndarray,
        temperature: float | None = None,
        held=None,
    ):
        """``held``: the held objects (``planner.planning.held.HeldBodies``); their entries have bodies >= K."""
        self.model, self.robot = model, model.robot if held is None else held.kin
        self.held = held
        self.start, self.goal, self.T = np.asarray(start, float), np.asarray(goal, float), T
        self.nets = body_networks(model)
        self.temperature = temperature
        n, K = self.robot.n, model.robot.K
        taus = np.asarray(taus, float)
        terms, row_loc, row_body = [], [], []  # terms: (row, location, body, point)
        for i, k, idx in sorted(entries, key=lambda e: (e[0], e[1] if e[1] >= 0 else K)):
            points = [0] if k < 0 else list(np.asarray(idx, int))
            groups = [points] if k < 0 or temperature is not None else [[p] for p in points]
            for group in groups:
                terms += [(len(row_loc), i, k, p) for p in group]
                row_loc.append(i)
                row_body.append(k)
        self.row_of = np.array([t[0] for t in terms], dtype=int)
        self.loc = np.array(row_loc, dtype=int)  # per row
        self.body = np.array(row_body, dtype=int)
        self.term_body = np.array([t[2] for t in terms], dtype=int)
        self.points = np.zeros((len(terms), 3))
        index = np.array([t[3] for t in terms], dtype=int)
        on_cloud = self.term_body < (K if held is None else K + held.A)
        if len(cloud) and on_cloud.any():
            self.points[on_cloud] = cloud[index[on_cloud]]
        self._held_terms = self._held_gathers(index) if held is not None else None
        self.starts = np.flatnonzero(np.r_[True, np.diff(self.row_of) != 0]) if terms else np.zeros(0, int)
        self.self_rows = np.flatnonzero(self.body < 0)
        self.self_terms = self.starts[self.self_rows]
        self.n_self = len(self.self_rows)
        self.n_collision = len(row_loc) - self.n_self
        self.used = np.unique(self.loc)  # the locations any row needs, and each row's index into them
        self.slot = np.searchsorted(self.used, self.loc)
        lo = np.floor(taus[self.used]).astype(int)
        self.lo, self.w = lo, taus[self.used] - lo
        self.hi = np.minimum(lo + 1, T - 1)
        # the collision terms (body >= 0), gathered once: their rows' location slots, bodies, points and masks
        self.coll_terms = np.flatnonzero((self.term_body >= 0) & (self.term_body < K))
        self._coll_slot = self.slot[self.row_of[self.coll_terms]]
        self._coll_body = self.term_body[self.coll_terms]
        self._coll_points = self.points[self.coll_terms]
        self._coll_moves = self.model.ancestors[self._coll_body].astype(np.float64)  # (m, n): joint j moves it
        self._coll_by_body = {k: np.flatnonzero(self._coll_body == k) for k in np.unique(self._coll_body)}
        # sparsity in triplet order: every row's lo block, then every row's hi block
        r_lo, r_hi = self.lo[self.slot], self.hi[self.slot]
        w_row = self.w[self.slot]
        self._lo_rows = np.flatnonzero((r_lo >= 1) & (r_lo <= T - 2))
        self._hi_rows = np.flatnonzero((w_row > 0) & (r_hi >= 1) & (r_hi <= T - 2))
        rr, cc = [], []
        for sel, wp in ((self._lo_rows, r_lo), (self._hi_rows, r_hi)):
            rr.append(np.repeat(sel, n))
            cc.append(((wp[sel] - 1)[:, None] * n + np.arange(n)).ravel())
        rr, cc = np.concatenate(rr).astype(int), np.concatenate(cc).astype(int)
        self.sparsity, mapping = ca.Sparsity.triplet(self.size, n * (T - 2), rr.tolist(), cc.tolist(), True)
        self._order = np.argsort(np.asarray(mapping))  # triplet position of each nonzero (CCS order)

    def _held_gathers(self, index: np.ndarray) -> list:
        """Per held object a: its terms against the world's points and, per body, against the arm, with the
        points they use (world points; object-frame surface samples)."""
        held, K = self.held, self.robot.unheld.K
        out = []
        for a in range(held.A):
            cloud_terms = np.flatnonzero(self.term_body == K + a)
            arm = {}
            for k in held.targets[a]:
                sel = np.flatnonzero(self.term_body == held.code(a, k))
                if len(sel):
                    arm[k] = (sel, held.samples[a][index[sel]])
            out.append((cloud_terms, arm))
        return out

    @property
    def size(self) -> int:
        return len(self.loc)

    def configurations(self, X: np.ndarray) -> np.ndarray:
        """(U, n) configurations at the used locations for interior waypoints X (n (T - 2),)."""
        Q = np.vstack([self.start, np.asarray(X, float).reshape(self.T - 2, -1), self.goal])
        return (1 - self.w)[:, None] * Q[self.lo] + self.w[:, None] * Q[self.hi]

    def evaluate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows (R,) and the Jacobian's nonzeros in ``sparsity`` order (nnz,) at X.

        Everything but the networks runs once over all collision terms (the kinematics' gathers, the world
        gradients and the chain rule, ``point_jacobian``'s arithmetic): per body it was 2.6x the NumPy calls."""
        model, n = self.model, self.robot.n
        configs = self.configurations(X)
        poses, axes, origins = self.robot.batch_kinematics(configs)
        d, J = np.empty(len(self.row_of)), np.empty((len(self.row_of), n))
        if len(self.coll_terms):
            u, P = self._coll_slot, self._coll_points
            R, t = poses[u, self._coll_body, :3, :3], poses[u, self._coll_body, :3, 3]
            p_body = np.einsum("mji,mj->mi", R, P - t)
            dk, g_body = np.empty(len(u)), np.empty((len(u), 3))
            for k, sel in self._coll_by_body.items():
                dk[sel], g_body[sel] = self.nets.distance_and_gradient(k, p_body[sel])
            g = np.einsum("mij,mj->mi", R, g_body)  # world gradient of d in the point
            d[self.coll_terms] = dk
            J[self.coll_terms] = point_jacobian(g, P, axes, origins, self.robot.chain.revolute, self._coll_moves, u)
        if self._held_terms is not None:
            self._held_rows(d, J, poses, axes, origins)
        if self.n_self:
            d[self.self_terms], J[self.self_terms] = model.selfcollision.score_and_gradient(
                configs[self.slot[self.self_rows]]
            )
        g_rows, J_q = self._reduce(d, J)
        w_row = self.w[self.slot]
        values = np.concatenate(
            [
                ((1 - w_row[self._lo_rows])[:, None] * J_q[self._lo_rows]).ravel(),
                (w_row[self._hi_rows][:, None] * J_q[self._hi_rows]).ravel(),
            ]
        )
        return g_rows, values[self._order]

    def _held_rows(self, d, J, poses, axes, origins) -> None:
        """Fill the held objects' terms of (d, J): exact object distances to points, learned body distances to
        object samples (the module docstring of ``planner.planning.held``)."""
        held, K, revolute = self.held, self.robot.unheld.K, self.robot.chain.revolute
        term_slot = self.slot[self.row_of]
        for a, (cloud_terms, arm) in enumerate(self._held_terms):
            if len(cloud_terms):
                u, P = term_slot[cloud_terms], self.points[cloud_terms]
                R, t = poses[u, K + a, :3, :3], poses[u, K + a, :3, 3]
                da, g_obj = held.distance(a, np.einsum("mji,mj->mi", R, P - t))
                g = np.einsum("mij,mj->mi", R, g_obj)
                d[cloud_terms] = da
                J[cloud_terms] = point_jacobian(g, P, axes, origins, revolute, held.moves[a], u)
            for k, (sel, S) in arm.items():
                u = term_slot[sel]
                Ra, ta = poses[u, K + a, :3, :3], poses[u, K + a, :3, 3]
                P = np.einsum("mij,mj->mi", Ra, S) + ta  # the samples in the world
                R, t = poses[u, k, :3, :3], poses[u, k, :3, 3]
                dk, g_body = self.nets.distance_and_gradient(k, np.einsum("mji,mj->mi", R, P - t))
                g = np.einsum("mij,mj->mi", R, g_body)
                d[sel] = dk
                moves = self.model.ancestors[k].astype(np.float64) - held.moves[a]
                J[sel] = point_jacobian(g, P, axes, origins, revolute, moves, u)

    def _reduce(self, d: np.ndarray, J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-row soft minimum of the terms and its Jacobian (softmax-weighted term Jacobians)."""
        if self.temperature is None or len(d) == self.size:
            return d, J
        t, starts = self.temperature, self.starts
        low = np.minimum.reduceat(d, starts)
        e = np.exp(-(d - low[self.row_of]) / t)
        total = np.add.reduceat(e, starts)
        weight = e / total[self.row_of]
        return low - t * np.log(total), np.add.reduceat(weight[:, None] * J, starts, axis=0)


body_networks: Cache[object, BodyNetworks] = Cache(BodyNetworks, "NumPy networks by model", maxsize=8)
"""``body_networks(model)``: the model's networks in NumPy, converted once per model."""


class NumericRows(ca.Callback):
    """Constraint rows g(x) with an explicit Jacobian of fixed sparsity, both from one Python evaluation.

    ``evaluate(x) -> (g (m,), J as a DM of ``sparsity``)``; the last point is remembered, since IPOPT
    asks for the rows and their Jacobian at the same x.
    """

    def __init__(self, name: str, nx: int, sparsity: ca.Sparsity, evaluate: Callable):
        ca.Callback.__init__(self)
        self._nx, self._sparsity, self._evaluate = nx, sparsity, evaluate
        self._x: np.ndarray | None = None
        self._g = self._J = None
        self._jac = _Jacobian(f"{name}_jac", self)
        self.construct(name, {"enable_fd": False})

    def at(self, x) -> tuple[ca.DM, ca.DM]:
        x = np.asarray(x, float).ravel()
        if self._x is None or not np.array_equal(x, self._x):
            g, J = self._evaluate(x)
            self._x, self._g, self._J = x.copy(), ca.DM(g), J
        return self._g, self._J

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._nx, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._sparsity.size1(), 1)

    def eval(self, arg):
        return [self.at(arg[0])[0]]

    def has_jacobian(self) -> bool:
        return True

    def has_jac_sparsity(self, oind: int, iind: int) -> bool:
        return True

    def get_jac_sparsity(self, oind: int, iind: int, symmetric: bool) -> ca.Sparsity:
        return self._sparsity

    def get_jacobian(self, name, inames, onames, opts):
        x, out = ca.MX.sym("x", self._nx), ca.MX.sym("out", self._sparsity.size1())
        return ca.Function(name, [x, out], [self._jac(x)], inames, onames, opts)


class _Jacobian(ca.Callback):
    """The Jacobian output of a ``NumericRows``."""

    def __init__(self, name: str, rows: NumericRows):
        ca.Callback.__init__(self)
        # weakly: the rows own this callback, and a strong reference back made a cycle that kept every solve's
        # rows (their points and Jacobians) until the cyclic collector ran; CasADi calls it only while they live
        self._rows = weakref.proxy(rows)
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._rows._nx, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return self._rows._sparsity

    def eval(self, arg):
        return [self._rows.at(arg[0])[1]]
