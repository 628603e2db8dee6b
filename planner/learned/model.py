"""``CollisionModel``: the learned unified distance D(q, p) = Gamma(q, p) + P(S(q)) and its Jacobian.

Gamma is the minimum over bodies of the link networks evaluated at the points mapped into each
body frame; S is the self-collision SVM score and P its bounded penalty. FK once per configuration
(Pinocchio), all bodies in one batched pass, a fused analytic gradient, and bodies farther than
``cutoff`` from a point (by their bounding sphere) skipped, since their distance is then at least
``cutoff`` (the sphere bound is returned for them). Two backends do the same arithmetic: NumPy
(``planner.learned.sdf.kernel``, the CPU default: a NumPy call costs a few microseconds, a torch op ten) and
torch (CUDA, or any device and activation); the tests hold them equal.
"""

from __future__ import annotations

import logging
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from .. import validate
from ..cache import Cache
from ..errors import InputError, ModelError
from ..resources import models_dir
from ..robot.arm import Robot, shared_robot
from ..robot.kinematics import point_jacobian
from .sdf.kernel import NumpySDF
from .sdf.store import load_weights
from .sdf.weights import SPHERE_EPS, SdfWeights

if TYPE_CHECKING:
    import torch

    from .sdf.network import LinkSDF

NUMPY_DTYPES = ("float32", "float64")  # the dtypes the NumPy kernel evaluates in
BACKENDS = ("numpy", "torch")  # numpy: the CPU default (cheaper per call); torch: CUDA


def _dtype_name(dtype) -> str:
    """ "float32" for None, else the name of a torch dtype (torch.float64), a NumPy dtype or a name."""
    if dtype is None:
        return "float32"
    name = str(dtype)
    return name.removeprefix("torch.") if name.startswith("torch.") else np.dtype(dtype).name


class CollisionModel:
    """Learned collision distance for one robot. Distances in metres, negative = collision."""

    def __init__(
        self,
        robot: Robot,
        sdf: SdfWeights | LinkSDF,
        selfcollision=None,
        meta: dict | None = None,
        device: str | torch.device | None = None,
        dtype: torch.dtype | str | None = None,
        cutoff: float | None = 0.3,
        backend: str | None = None,
    ):
        """``sdf``: the link networks, as plain ``SdfWeights`` or a torch ``LinkSDF``. ``device``: "cpu" (the
        default) or a torch device ("cuda"); ``dtype``: float32 (the default) or float64 (a torch dtype or a
        name). Torch is imported only when something needs it (the torch backend, ``net``, tensors): planning
        on the CPU never does."""
        self.robot = robot
        self.selfcollision = selfcollision
        self.meta = meta or {}
        self.weights = sdf if isinstance(sdf, SdfWeights) else SdfWeights(sdf.to_arrays(), sdf.act_name)
        self._device = "cpu" if device is None else str(device)
        self._dtype_name = _dtype_name(dtype)
        self.cutoff = cutoff  # m; None evaluates every body for every point
        numpy_capable = self._device == "cpu" and self._dtype_name in NUMPY_DTYPES
        self.backend = backend or ("numpy" if numpy_capable else "torch")
        if self.backend not in BACKENDS or (self.backend == "numpy" and not numpy_capable):
            raise ModelError(
                f"backend {backend!r} is not available here; valid: 'torch', and 'numpy' on CPU in float32/float64"
                f" (this model: {self._device}, {self._dtype_name})"
            )
        self._kernel = NumpySDF(self.weights, np.dtype(self._dtype_name)) if self.backend == "numpy" else None
        self._prepare()

    @property
    def device(self) -> torch.device:
        import torch

        return torch.device(self._device)

    @property
    def dtype(self) -> torch.dtype:
        import torch

        return getattr(torch, self._dtype_name)

    @cached_property
    def net(self) -> LinkSDF:
        """The link networks as a torch module on the model's device (built on first use)."""
        from .sdf.network import LinkSDF

        return LinkSDF.from_weights(self.weights).to(self.device)

    @cached_property
    def _frozen(self):
        from .sdf.network import FrozenSDF

        return FrozenSDF(self.net, self.dtype, self.device)

    def _prepare(self) -> None:
        chain = self.robot.chain
        ancestors = np.zeros((self.robot.K, chain.n), dtype=bool)
        for k, j in enumerate(chain.body_joint):
            while j >= 0:
                ancestors[k, j] = True
                j = chain.parents[j]
        self.ancestors = ancestors  # (K, n) bool: body k moves with joint j (the chain rule's mask)

    def to(self, device=None, dtype=None, backend: str | None = None) -> CollisionModel:
        """The same model on another device, in another precision or with another backend."""
        device = self._device if device is None else str(device)
        dtype = self._dtype_name if dtype is None else _dtype_name(dtype)
        same_place = device == self._device and dtype == self._dtype_name
        return CollisionModel(
            self.robot,
            self.weights,
            self.selfcollision,
            self.meta,
            device,
            dtype,
            self.cutoff,
            backend or (self.backend if same_place else None),
        )

    # --- kinematics for one configuration (public: the rows, the twin, IK and reconstruction build on them) ----
    def body_frames(self, q: np.ndarray, with_joints: bool = False):
        """World-from-body transforms (K, 4, 4) and, if asked, world joint axes and origins (n, 3) each, else
        None, None; float64 NumPy. Pinocchio, on scratch data of the calling thread's own (one configuration:
        27 us, where ``Robot.batch_kinematics`` takes 121 us for a batch of one, measured)."""
        robot = self.robot
        data = robot.data  # the calling thread's own (``Robot.data``)
        pin.forwardKinematics(robot.model, data, robot.pin_q(q))
        poses = np.empty((robot.K, 4, 4))
        for k, body in enumerate(robot.bodies_info):
            poses[k] = pin.updateFramePlacement(robot.model, data, body.frame_id).homogeneous
        if not with_joints:
            return poses, None, None
        oMi = [data.oMi[j] for j in range(1, robot.model.njoints)]
        axes = np.array([M.rotation @ a for M, a in zip(oMi, robot.chain.axes)])
        return poses, axes, np.array([M.translation for M in oMi])

    def body_frames_tensor(self, q: np.ndarray, with_joints: bool = False):
        """``body_frames`` as tensors in the model's dtype and on its device."""
        import torch

        return tuple(
            None if a is None else torch.as_tensor(a, dtype=self.dtype, device=self.device)
            for a in self.body_frames(q, with_joints)
        )

    def _cutoff(self, cutoff: float | str | None) -> float | None:
        """A cutoff argument as metres or None: "model" is the model's own."""
        if isinstance(cutoff, str):
            if cutoff != "model":
                raise InputError(f"cutoff must be a length in m, None (no cutoff) or 'model'; got {cutoff!r}")
            return self.cutoff
        return cutoff

    def _gamma(self, q: np.ndarray, P: np.ndarray, grad: bool):
        """Gamma (N,), nearest body (N,) and world gradient (N, 3) or None, as float64 arrays."""
        T, _, _ = self.body_frames(q)
        if self.backend == "numpy":
            dt = self._kernel.dtype
            out = self._kernel.nearest(T.astype(dt), P.astype(dt), self.cutoff, grad)
        else:
            import torch

            T = torch.as_tensor(T, dtype=self.dtype, device=self.device)
            with torch.no_grad():
                out = self._nearest(T, torch.as_tensor(P, dtype=self.dtype, device=self.device), grad)
            out = tuple(None if a is None else a.cpu().numpy() for a in out)
        gamma, k, g = out
        return gamma.astype(np.float64), k, None if g is None else g.astype(np.float64)

    def body_distances(self, q: np.ndarray, P: np.ndarray, cutoff: float | str | None = "model") -> np.ndarray:
        """Learned distances (K, N) of every body at q to points P (N, 3), float64; pairs farther than
        ``cutoff`` (m; "model": the model's own, None: none) from a body's bounding sphere keep the sphere bound."""
        cutoff = self._cutoff(cutoff)
        T, _, _ = self.body_frames(q)
        if self.backend == "numpy":
            dt = self._kernel.dtype
            return self._kernel.per_body(T.astype(dt), np.asarray(P, dt), cutoff).astype(np.float64)
        import torch

        T = torch.as_tensor(T, dtype=self.dtype, device=self.device)
        with torch.no_grad():
            d = self.body_frame_distances(
                self.points_in_body_frames(T, torch.as_tensor(P, dtype=self.dtype, device=self.device)), cutoff
            )
        return d.cpu().numpy().astype(np.float64)

    def points_in_body_frames(self, T: torch.Tensor, P: torch.Tensor) -> torch.Tensor:
        """(K, N, 3) points in each body frame: R^T (p - t)."""
        import torch

        return torch.matmul(P[None] - T[:, None, :3, 3], T[:, :3, :3])

    def body_frame_distances(self, p_body: torch.Tensor, cutoff: float | str | None = "model") -> torch.Tensor:
        """Distances (K, N) of body-frame points (K, N, 3).

        Pairs farther than ``cutoff`` (m; "model": the model's own, None: none) from a body's bounding sphere
        get the sphere bound instead of the network.
        """
        import torch

        cutoff = self._cutoff(cutoff)
        frozen = self._frozen
        rel = p_body - frozen.centre[:, None, :]
        out = torch.sqrt((rel * rel).sum(-1) + SPHERE_EPS**2) - frozen.radius[:, None]
        mask = torch.ones_like(out, dtype=torch.bool) if cutoff is None else out < cutoff
        k_idx, n_idx = mask.nonzero(as_tuple=True)
        if k_idx.numel():
            order, slot = self._slots(k_idx, n_idx)
            x = rel.gather(1, order[..., None].expand(-1, -1, 3))
            out[k_idx, n_idx] = self._networks(x)[k_idx, slot]
        return out

    def _slots(self, k_idx: torch.Tensor, n_idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pack (body, point) pairs sorted by body into a padded (K, M) table of point indices, and each pair's slot."""
        import torch

        counts = torch.bincount(k_idx, minlength=self.robot.K)
        slot = torch.arange(k_idx.numel(), device=self.device) - (torch.cumsum(counts, 0) - counts)[k_idx]
        order = torch.zeros(self.robot.K, int(counts.max()), dtype=torch.long, device=self.device)
        order[k_idx, slot] = n_idx  # padding slots point at point 0 and are discarded
        return order, slot

    CHUNK = 512  # points per body per pass: activations stay in L2

    def _networks(self, rel: torch.Tensor) -> torch.Tensor:
        """Network distances (K, M) for points relative to body centres (K, M, 3), in L2-sized chunks."""
        import torch

        M = rel.shape[1]
        if M <= self.CHUNK:
            return self._frozen.value(rel)
        return torch.cat(
            [self._frozen.value(rel[:, i : i + self.CHUNK].contiguous()) for i in range(0, M, self.CHUNK)], 1
        )

    def _nearest(self, T: torch.Tensor, P: torch.Tensor, grad: bool):
        """Gamma (N,), the nearest body (N,) and, if asked, the world-frame gradient (N, 3) of its distance.

        Everything stays in the world frame: bodies are screened by their bounding spheres (one matrix
        product), the body transforms are folded into each network's first layer, and only the (body,
        point) pairs within ``cutoff`` of a sphere go through the networks.
        """
        import torch

        frozen = self._frozen
        R, t = T[:, :3, :3], T[:, :3, 3]
        c_world = torch.baddbmm(t[:, :, None], R, frozen.centre[:, :, None]).squeeze(-1)  # (K, 3)
        d2 = torch.addmm((P * P).sum(1)[None], c_world, P.T, alpha=-2.0).add_((c_world * c_world).sum(1)[:, None])
        out = d2.clamp_min_(0.0).add_(SPHERE_EPS**2).sqrt_()  # (K, N) |p - c_k|_eps
        if grad:
            norm = out.clone()
        out.sub_(frozen.radius[:, None])  # sphere distances, a lower bound of each body's distance
        k_idx, n_idx = (
            out < self.cutoff if self.cutoff is not None else torch.ones_like(out, dtype=torch.bool)
        ).nonzero(as_tuple=True)  # sorted by body
        if k_idx.numel():
            order, slot = self._slots(k_idx, n_idx)
            W0, b0 = frozen.fold(R, c_world)
            res, g_res = frozen.world_residual(P[order], W0, b0, grad)
            out[k_idx, n_idx] += res[k_idx, slot]
        gamma, k = out.min(0)
        if not grad:
            return gamma, k, None
        g_world = (P - c_world[k]).div_(norm.gather(0, k[None])[0][:, None])
        if k_idx.numel():
            hit = k[n_idx] == k_idx  # pairs that are the nearest body of their point
            g_world[n_idx[hit]] += g_res[k_idx[hit], slot[hit]]
        return gamma, k, g_world

    # --- public API --------------------------------------------------------------------------
    def sdf(self, q, points) -> np.ndarray:
        """(N,) learned robot SDF Gamma(q, p): minimum over bodies, no self-collision term."""
        return self._gamma(self.robot.check_q(q), validate.points(points), grad=False)[0]

    def self_penalty(self, q) -> float:
        """P(S(q)) in [-1, 0]: 0 deep in the free region, -1 past the self-collision boundary."""
        if self.selfcollision is None:
            return 0.0
        s = self.selfcollision.score(self.robot.check_q(q))
        return float(self.selfcollision.penalty(s)[0])

    def distance(self, q, points) -> np.ndarray:
        """(N,) unified distance D = Gamma + P(S(q)), m."""
        q = self.robot.check_q(q)
        return self.sdf(q, points) + self.self_penalty(q)

    def distance_and_jacobian(self, q, points) -> tuple[np.ndarray, np.ndarray]:
        """D (N,) and dD/dq (N, n) at one configuration."""
        q = self.robot.check_q(q)
        P = validate.points(points)
        gamma, k, g = self._gamma(q, P, grad=True)
        _, axes, origins = self.body_frames(q, with_joints=True)
        J = point_jacobian(g, P, axes, origins, self.robot.chain.revolute, self.ancestors[k])
        if self.selfcollision is not None:
            s, ds = self.selfcollision.score_and_gradient(q)
            gamma = gamma + self.selfcollision.penalty(s)[0]
            J += self.selfcollision.penalty_derivative(s)[0] * ds[0][None]
        return gamma, J

    def distance_batch(self, Q, points) -> np.ndarray:
        """(B, N) D for several configurations (B, n) against the same points (batched torch FK).

        Empty batches give empty results of the same contract: B = 0 configurations (a (0, n) array) give a
        (0, N) array, N = 0 points (a (0, 3) array) a (B, 0) one; a shape other than (B, n) / (N, 3) raises.
        """
        Q = validate.configurations(Q, self.robot.n)
        points = validate.points(points)
        if len(Q) == 0:
            return np.zeros((0, len(points)))
        import torch

        P = torch.as_tensor(points, dtype=self.dtype, device=self.device)
        with torch.no_grad():
            T = self.robot.fk_torch.to(self.device)(torch.as_tensor(Q, dtype=torch.float64, device=self.device))
            T = T.to(self.dtype)
            out = []
            for b in range(len(Q)):
                d = self.body_frame_distances(self.points_in_body_frames(T[b], P))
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
        """CasADi twin of D: Function (q (n,), points (3, N)) -> d (N,); see ``planner.learned.symbolic``."""
        from .symbolic import distance_function

        return distance_function(self, n_points)

    def __repr__(self) -> str:
        return (
            f"CollisionModel({self.robot.name!r}, device={self._device}, dtype={self._dtype_name}, "
            f"cutoff={self.cutoff}, backend={self.backend!r})"
        )


def load_model(robot: str | Robot = "panda", folder: str | Path | None = None, **kwargs) -> CollisionModel:
    """The shipped (or a given folder's) learned model for ``robot``; refuses a model for another robot.

    Every file is checked (``planner.learned.sdf.store``): any fault is a ``ModelError`` naming the file. The
    self-collision files are required unless ``sdf.json`` says ``"selfcollision": false`` (the model then has
    none: ``selfcollision`` is None, and ``solve`` logs a warning once).
    """
    robot = robot if isinstance(robot, Robot) else shared_robot(robot)
    folder = Path(folder) if folder is not None else models_dir() / robot.name
    if not folder.is_dir():
        raise ModelError(
            f"no model folder for '{robot.name}' at {folder}; available: "
            f"{sorted(p.name for p in models_dir().iterdir() if p.is_dir())}"
        )
    sdf, meta = load_weights(folder, robot)
    selfcollision = None
    sc_arrays, sc_meta = folder / "selfcollision.npz", folder / "selfcollision.json"
    if meta.get("selfcollision", True) or sc_arrays.is_file() or sc_meta.is_file():
        from .selfcollision import SelfCollisionModel

        if not sc_arrays.is_file():
            raise ModelError(
                f"{sc_arrays} is missing: the model in {folder} has a self-collision part (its sdf.json does not say"
                f' "selfcollision": false); restore the file or re-train it (`planner train selfcollision --out'
                f" {folder}`)"
            )
        selfcollision = SelfCollisionModel.load(folder, robot)
    return CollisionModel(robot, sdf, selfcollision, meta, **kwargs)


def warn_if_no_selfcollision(model: CollisionModel) -> None:
    """Log a warning, once per model, when ``model`` has no self-collision part (``solve`` calls this)."""
    if model.selfcollision is None and not model.__dict__.get("_warned_no_selfcollision"):
        model._warned_no_selfcollision = True
        logging.getLogger(__name__).warning(
            "the learned model for '%s' has no self-collision part: the optimiser does not keep the arm off "
            "itself (the exact check still refuses self-colliding paths)",
            model.robot.name,
        )


shared_model: Cache[str, CollisionModel] = Cache(lambda name: load_model(name), "shipped models by robot name")
"""``shared_model(name)``: the shipped model of the shared robot ``name``, loaded once (``solve``, IK, benchmarks)."""
