"""``CollisionModel``: the learned unified distance D(q, p) = Gamma(q, p) + P(S(q)) and its Jacobian.

Gamma is the minimum over bodies of the link networks evaluated at the points mapped into each
body frame; S is the self-collision SVM score and P its bounded penalty. The fast path is torch:
FK once per configuration (Pinocchio), all bodies in one batched pass, a fused analytic gradient,
and bodies farther than ``cutoff`` from a point (by their bounding sphere) skipped, since their
distance is then at least ``cutoff`` (the sphere bound is returned for them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import torch

from . import validate
from .errors import ModelError
from .resources import models_dir
from .robot import Robot
from .sdf.network import SPHERE_EPS, FrozenSDF, LinkSDF
from .sdf.store import load_sdf


class CollisionModel:
    """Learned collision distance for one robot. Distances in metres, negative = collision."""

    def __init__(
        self,
        robot: Robot,
        sdf: LinkSDF,
        selfcollision=None,
        meta: dict | None = None,
        device: str | torch.device | None = None,
        dtype: torch.dtype = torch.float32,
        cutoff: float | None = 0.3,
    ):
        self.robot = robot
        self.selfcollision = selfcollision
        self.meta = meta or {}
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.dtype = dtype
        self.cutoff = cutoff  # m; None evaluates every body for every point
        self.net = sdf.to(self.device)
        self._frozen = FrozenSDF(self.net, dtype, self.device)
        self._prepare()

    def _prepare(self) -> None:
        chain = self.robot.chain
        ancestors = np.zeros((self.robot.K, chain.n), dtype=bool)
        for k, j in enumerate(chain.body_joint):
            while j >= 0:
                ancestors[k, j] = True
                j = chain.parents[j]
        self._ancestors = torch.as_tensor(ancestors, device=self.device)
        self._revolute = torch.as_tensor(chain.revolute, device=self.device)
        self._axes_local = np.asarray(chain.axes)
        self._joint_ids = list(range(1, self.robot.model.njoints))

    def to(self, device=None, dtype: torch.dtype | None = None) -> CollisionModel:
        """The same model on another device or in another precision."""
        return CollisionModel(
            self.robot,
            self.net.cpu(),
            self.selfcollision,
            self.meta,
            device or self.device,
            dtype or self.dtype,
            self.cutoff,
        )

    # --- kinematics for one configuration --------------------------------------------------------
    def _kinematics(self, q: np.ndarray, with_joints: bool = False):
        robot = self.robot
        pin.forwardKinematics(robot.model, robot.data, q)
        poses = np.empty((robot.K, 4, 4))
        for k, body in enumerate(robot.bodies_info):
            poses[k] = pin.updateFramePlacement(robot.model, robot.data, body.frame_id).homogeneous
        T = torch.as_tensor(poses, dtype=self.dtype, device=self.device)
        if not with_joints:
            return T, None, None
        oMi = [robot.data.oMi[j] for j in self._joint_ids]
        axes = np.array([M.rotation @ a for M, a in zip(oMi, self._axes_local)])
        origins = np.array([M.translation for M in oMi])
        return (
            T,
            torch.as_tensor(axes, dtype=self.dtype, device=self.device),
            torch.as_tensor(origins, dtype=self.dtype, device=self.device),
        )

    def _body_points(self, T: torch.Tensor, P: torch.Tensor) -> torch.Tensor:
        """(K, N, 3) points in each body frame: R^T (p - t)."""
        return torch.matmul(P[None] - T[:, None, :3, 3], T[:, :3, :3])

    def _per_body(self, p_body: torch.Tensor, grad: bool, cutoff: float | None = -1.0):
        """Distances (K, N) of body-frame points (K, N, 3) and, if asked, body-frame gradients (K, N, 3).

        Pairs farther than ``cutoff`` (default the model's) from a body's bounding sphere get the sphere bound
        instead of the network.
        """
        cutoff = self.cutoff if cutoff == -1.0 else cutoff
        frozen = self._frozen
        rel = p_body - frozen.centre[:, None, :]
        norm = torch.sqrt((rel * rel).sum(-1) + SPHERE_EPS**2)
        out = norm - frozen.radius[:, None]
        mask = torch.ones_like(out, dtype=torch.bool) if cutoff is None else out < cutoff
        k_idx, n_idx = mask.nonzero(as_tuple=True)
        g_out = rel / norm[..., None] if grad else None
        if k_idx.numel():
            order, slot = self._slots(k_idx, n_idx)
            x = rel.gather(1, order[..., None].expand(-1, -1, 3))
            val, g = self._networks(x, grad)
            out[k_idx, n_idx] = val[k_idx, slot]
            if grad:
                g_out[k_idx, n_idx] = g[k_idx, slot]
        return out, g_out

    def _slots(self, k_idx: torch.Tensor, n_idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pack (body, point) pairs sorted by body into a padded (K, M) table of point indices, and each pair's slot."""
        counts = torch.bincount(k_idx, minlength=self.robot.K)
        slot = torch.arange(k_idx.numel(), device=self.device) - (torch.cumsum(counts, 0) - counts)[k_idx]
        order = torch.zeros(self.robot.K, int(counts.max()), dtype=torch.long, device=self.device)
        order[k_idx, slot] = n_idx  # padding slots point at point 0 and are discarded
        return order, slot

    CHUNK = 512  # points per body per pass: activations stay in L2

    def _networks(self, rel: torch.Tensor, grad: bool):
        """Network distances (K, M) (and body-frame gradients) for points relative to body centres (K, M, 3)."""
        if grad:
            return self._frozen.value_and_gradient(rel)
        M = rel.shape[1]
        if M <= self.CHUNK:
            return self._frozen.value(rel), None
        chunks = [self._frozen.value(rel[:, i : i + self.CHUNK].contiguous()) for i in range(0, M, self.CHUNK)]
        return torch.cat(chunks, dim=1), None

    def _nearest(self, T: torch.Tensor, P: torch.Tensor, grad: bool):
        """Gamma (N,), the nearest body (N,) and, if asked, the world-frame gradient (N, 3) of its distance.

        Bodies are screened in the world frame by their bounding spheres (one ``cdist``); only the
        (body, point) pairs within ``cutoff`` are transformed and go through the networks.
        """
        frozen = self._frozen
        R, t = T[:, :3, :3], T[:, :3, 3]
        c_world = torch.einsum("kij,kj->ki", R, frozen.centre) + t
        sphere = torch.sqrt(torch.cdist(P, c_world).square_() + SPHERE_EPS**2) - frozen.radius  # (N, K)
        out = sphere.T.clone()
        mask = torch.ones_like(out, dtype=torch.bool) if self.cutoff is None else out < self.cutoff
        k_idx, n_idx = mask.nonzero(as_tuple=True)  # sorted by body
        if k_idx.numel():
            order, slot = self._slots(k_idx, n_idx)
            bias = -(torch.einsum("kj,kji->ki", t, R) + frozen.centre)[:, None, :]
            rel = torch.baddbmm(bias, P[order], R)  # R^T (p - t) - c, (K, M, 3)
            val, g_rel = self._networks(rel, grad)
            out[k_idx, n_idx] = val[k_idx, slot]
        gamma, k = out.min(0)
        if not grad:
            return gamma, k, None
        diff = P - c_world[k]
        g_world = diff / torch.sqrt((diff * diff).sum(-1, keepdim=True) + SPHERE_EPS**2)
        if k_idx.numel():
            hit = k[n_idx] == k_idx  # pairs that are the nearest body of their point
            kk, nn, ss = k_idx[hit], n_idx[hit], slot[hit]
            g_world[nn] = torch.einsum("nij,nj->ni", R[kk], g_rel[kk, ss])
        return gamma, k, g_world

    # --- public API --------------------------------------------------------------------------
    @torch.no_grad()
    def sdf(self, q, points) -> np.ndarray:
        """(N,) learned robot SDF Gamma(q, p): minimum over bodies, no self-collision term."""
        q = self.robot.check_q(q)
        P = torch.as_tensor(validate.points(points), dtype=self.dtype, device=self.device)
        T, _, _ = self._kinematics(q)
        return self._nearest(T, P, grad=False)[0].cpu().numpy().astype(np.float64)

    def self_penalty(self, q) -> float:
        """P(S(q)) in [-1, 0]: 0 deep in the free region, -1 past the self-collision boundary."""
        if self.selfcollision is None:
            return 0.0
        s = self.selfcollision.score(self.robot.check_q(q))
        return float(self.selfcollision.penalty(s)[0])

    def distance(self, q, points) -> np.ndarray:
        """(N,) unified distance D = Gamma + P(S(q)), m."""
        return self.sdf(q, points) + self.self_penalty(q)

    @torch.no_grad()
    def distance_and_jacobian(self, q, points) -> tuple[np.ndarray, np.ndarray]:
        """D (N,) and dD/dq (N, n) at one configuration."""
        q = self.robot.check_q(q)
        P = torch.as_tensor(validate.points(points), dtype=self.dtype, device=self.device)
        T, axes, origins = self._kinematics(q, with_joints=True)
        gamma, k, g_world = self._nearest(T, P, grad=True)
        # revolute j: dD/dq_j = -w_j . ((p - o_j) x g) = -(p x g) . w_j + g . (w_j x o_j)
        rot = g_world @ torch.cross(axes, origins, dim=-1).T - torch.cross(P, g_world, dim=-1) @ axes.T
        trans = -(g_world @ axes.T)
        J = torch.where(self._revolute[None], rot, trans) * self._ancestors[k]
        gamma, J = gamma.cpu().numpy().astype(np.float64), J.cpu().numpy().astype(np.float64)
        if self.selfcollision is not None:
            s, ds = self.selfcollision.score_and_gradient(q)
            gamma = gamma + self.selfcollision.penalty(s)[0]
            J = J + self.selfcollision.penalty_derivative(s)[0] * ds[0][None]
        return gamma, J

    def distance_batch(self, Q, points) -> np.ndarray:
        """(B, N) D for several configurations (B, n) against the same points (batched torch FK)."""
        Q = validate.configurations(Q, self.robot.n)
        P = torch.as_tensor(validate.points(points), dtype=self.dtype, device=self.device)
        with torch.no_grad():
            T = self.robot.fk_torch.to(self.device)(torch.as_tensor(Q, dtype=torch.float64, device=self.device))
            T = T.to(self.dtype)
            out = []
            for b in range(len(Q)):
                d, _ = self._per_body(self._body_points(T[b], P), grad=False)
                out.append(d.min(0).values)
            gamma = torch.stack(out).cpu().numpy().astype(np.float64)
        if self.selfcollision is not None:
            gamma = gamma + self.selfcollision.penalty(self.selfcollision.score(Q))[:, None]
        return gamma

    def is_colliding(self, q) -> bool:
        """Self-collision verdict of the SVM at its threshold (no obstacles involved)."""
        if self.selfcollision is None:
            raise ModelError(f"the model for '{self.robot.name}' has no self-collision SVM")
        return bool(self.selfcollision.is_colliding(self.robot.check_q(q)))

    def casadi(self, n_points: int | None = None):
        """CasADi twin of D: Function (q (n,), points (3, N)) -> d (N,); see ``planner.symbolic``."""
        from .symbolic import distance_function

        return distance_function(self, n_points)

    def __repr__(self) -> str:
        return f"CollisionModel({self.robot.name!r}, device={self.device}, dtype={self.dtype}, cutoff={self.cutoff})"


def load_model(robot: str | Robot = "panda", folder: str | Path | None = None, **kwargs) -> CollisionModel:
    """The shipped (or a given folder's) learned model for ``robot``; refuses a model for another robot."""
    robot = robot if isinstance(robot, Robot) else Robot.load(robot)
    folder = Path(folder) if folder is not None else models_dir() / robot.name
    if not folder.is_dir():
        raise ModelError(
            f"no model folder for '{robot.name}' at {folder}; available: "
            f"{sorted(p.name for p in models_dir().iterdir() if p.is_dir())}"
        )
    sdf, meta = load_sdf(folder, robot)
    selfcollision = None
    if (folder / "selfcollision.npz").is_file():
        from .selfcollision import SelfCollisionModel

        selfcollision = SelfCollisionModel.load(folder, robot)
    return CollisionModel(robot, sdf, selfcollision, meta, **kwargs)
