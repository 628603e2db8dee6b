"""The stored self-collision model: the SVM's score S(q) and its gradient, P(s), the verdict, save and load."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.special import expit

from ... import validate
from ...errors import InputError, ModelError
from ...files import save_npz, write_json
from ...robot.arm import Robot
from .features import input_columns, normalise
from .settings import NORM_MODES

SC_ARRAYS, SC_META = "selfcollision.npz", "selfcollision.json"
P_LOW, P_HIGH = -0.95, -0.001  # P(mu - sigma), P(mu + sigma)
ARRAY_KEYS = (
    "support_vectors",
    "dual_coef",
    "intercept",
    "gamma",
    "norm_lower",
    "norm_upper",
    "norm_mode",
    "mu",
    "sigma",
    "k",
    "b0",
    "threshold",
)
PERIODIC_KEY = "periodic"  # (n,) bool: the inputs that enter as (cos, sin); saved only when one does, so a model of
# a robot without continuous joints keeps the files (and checksums) it always had


@dataclass(eq=False)
class SelfCollisionModel:
    """The stored SVM and its score statistics; everything is a plain array or number (float64).

    ``support_vectors`` (M, m) normalised coordinates, ``dual_coef`` (M,) alpha_i y_i, ``intercept`` b,
    ``gamma`` (1 / normalised-unit^2), ``norm_lower``/``norm_upper`` (n,) rad, ``norm_mode``; ``mu``,
    ``sigma`` of the misclassified validation scores, ``k``/``b0`` of P(s), ``threshold`` of the verdict;
    ``periodic`` (n,) bool, the continuous joints, each two inputs (cos, sin) (``normalise``): m = n + their count
    (None: none).
    """

    robot_name: str
    robot_fingerprint: str
    support_vectors: np.ndarray
    dual_coef: np.ndarray
    intercept: float
    gamma: float
    norm_lower: np.ndarray
    norm_upper: np.ndarray
    norm_mode: str
    mu: float
    sigma: float
    k: float
    b0: float
    threshold: float
    metadata: dict = field(default_factory=dict)
    periodic: np.ndarray | None = None
    _sv_scaled_t: np.ndarray = field(init=False, repr=False)
    _sv_bias: np.ndarray = field(init=False, repr=False)
    _coef_sv: np.ndarray = field(init=False, repr=False)
    _screen: tuple = field(init=False, repr=False)

    def __post_init__(self):
        self.support_vectors = np.ascontiguousarray(self.support_vectors, dtype=np.float64)
        self.dual_coef = np.asarray(self.dual_coef, dtype=np.float64).ravel()
        self.norm_lower = np.asarray(self.norm_lower, dtype=np.float64)
        self.norm_upper = np.asarray(self.norm_upper, dtype=np.float64)
        for name in ("intercept", "gamma", "mu", "sigma", "k", "b0", "threshold"):
            setattr(self, name, float(getattr(self, name)))
        self.norm_mode = str(self.norm_mode)
        n = len(self.norm_lower)
        self.periodic = np.zeros(n, bool) if self.periodic is None else np.asarray(self.periodic, bool)
        M, m = self.support_vectors.shape
        shapes_ok = self.norm_upper.shape == (n,) and self.periodic.shape == (n,)
        if self.dual_coef.shape != (M,) or not shapes_ok or m != n + int(self.periodic.sum()):
            raise ModelError(
                f"inconsistent SVM arrays: support_vectors {self.support_vectors.shape}, dual_coef "
                f"{self.dual_coef.shape}, norm_lower {self.norm_lower.shape}, "
                f"norm_upper {self.norm_upper.shape}, periodic {self.periodic.shape} ({int(self.periodic.sum())} set)"
            )
        if self.norm_mode not in NORM_MODES:
            raise ModelError(f"norm_mode '{self.norm_mode}' is not one of {NORM_MODES}")
        self._sv_scaled_t = np.ascontiguousarray(2.0 * self.gamma * self.support_vectors.T)  # (n, M)
        self._sv_bias = -self.gamma * np.einsum("ij,ij->i", self.support_vectors, self.support_vectors)
        # [c_i, c_i x_i] (M, 1 + n): one pass over the kernel row gives the score and its gradient sum
        self._coef_sv = np.column_stack([self.dual_coef, self.dual_coef[:, None] * self.support_vectors])
        self._screen = tuple(a.astype(np.float32) for a in (self._sv_scaled_t, self._sv_bias, self.dual_coef))

    @property
    def n(self) -> int:
        """The number of joints (the inputs are more where a joint is periodic)."""
        return len(self.norm_lower)

    @property
    def dx_dq(self) -> np.ndarray:
        """(n,) derivative of the normalised coordinates by the joint values (1/rad); of a periodic joint, the
        scale of its (cos, sin) pair (1 symmetric, 1/2 unit: dx/dq = scale (-sin q, cos q))."""
        linear = (2.0 if self.norm_mode == "symmetric" else 1.0) / (self.norm_upper - self.norm_lower)
        return np.where(self.periodic, 1.0 if self.norm_mode == "symmetric" else 0.5, linear)

    def features(self, q: np.ndarray) -> np.ndarray:
        """The SVM inputs (B, m) of configurations (B, n) (``normalise``)."""
        return normalise(q, self.norm_lower, self.norm_upper, self.norm_mode, self.periodic)

    def _chain(self, Q: np.ndarray, g: np.ndarray) -> np.ndarray:
        """dS/dq (B, n) from dS/dx (B, m) at configurations Q (B, n)."""
        if not self.periodic.any():
            return g * self.dx_dq
        p, first = self.periodic, input_columns(self.periodic)
        out = g[:, first] * self.dx_dq
        angle = Q[:, p]
        out[:, p] = self.dx_dq[p] * (np.cos(angle) * g[:, first[p] + 1] - np.sin(angle) * g[:, first[p]])
        return out

    def _scores(self, q, gradient: bool) -> tuple[np.ndarray, np.ndarray | None]:
        try:
            Q = validate.configurations(q, self.n)
        except InputError:
            raise
        except (TypeError, ValueError) as exc:  # not numeric at all
            raise InputError(f"q must be numeric with shape (B, {self.n}) or ({self.n},); got {q!r:.80}") from exc
        x = self.features(Q)
        s = np.empty(len(x))
        g = np.empty_like(x) if gradient else None
        rows = max(1, 2**22 // max(len(self.dual_coef), 1))  # keep each (rows, M) kernel block near 32 MB
        for i in range(0, len(x), rows):
            xc = x[i : i + rows]  # K = exp(-gamma |x - x_i|^2) = exp(2 gamma x.x_i - gamma |x_i|^2 - gamma |x|^2)
            K = xc @ self._sv_scaled_t
            K += self._sv_bias
            K -= self.gamma * np.einsum("ij,ij->i", xc, xc)[:, None]
            np.exp(np.minimum(K, 0.0, out=K), out=K)
            if gradient:  # eq. 8: dS/dx = -2 gamma sum_i c_i K_i (x - x_i)
                sums = K @ self._coef_sv
                s_raw = sums[:, 0]
                g[i : i + rows] = -2.0 * self.gamma * (xc * s_raw[:, None] - sums[:, 1:])
            else:
                s_raw = K @ self.dual_coef
            s[i : i + rows] = s_raw + self.intercept
        return s, None if g is None else self._chain(Q, g)

    def score(self, q) -> np.ndarray:
        """(B,) SVM score S of configurations q (B, n) or (n,) (then B = 1); positive = free."""
        return self._scores(q, gradient=False)[0]

    def screen(self, q) -> np.ndarray:
        """(B,) S of configurations q (B, n) in single precision: within 0.01 of ``score`` (|S| ~ 10; measured
        0.005 on uniform configurations) at a quarter of its time. For choosing where the optimiser needs S rows
        (a band of 1.0 score units), never for a verdict that is reported."""
        A, bias, coef = self._screen
        x = self.features(validate.configurations(q, self.n)).astype(np.float32)
        K = x @ A
        K += bias
        K -= np.float32(self.gamma) * np.einsum("ij,ij->i", x, x)[:, None]
        np.exp(np.minimum(K, 0.0, out=K), out=K)
        return (K @ coef).astype(np.float64) + self.intercept

    def score_and_gradient(self, q) -> tuple[np.ndarray, np.ndarray]:
        """S (B,) and its analytic gradient dS/dq (B, n) (1/rad) for q (B, n) or (n,)."""
        return self._scores(q, gradient=True)

    def penalty(self, s):
        """P(s) = -1 / (1 + exp(k s + b0)) in (-1, 0), increasing: 0 deep in the free region. Same shape as s."""
        z = self.k * scores_array(s) + self.b0
        return -expit(-z)

    def penalty_derivative(self, s):
        """dP/ds = k sigma(z) sigma(-z) with z = k s + b0 (> 0). Same shape as s."""
        z = self.k * scores_array(s) + self.b0
        return self.k * expit(z) * expit(-z)

    def is_colliding(self, q) -> bool | np.ndarray:
        """Self-collision verdict S < threshold: a bool for q (n,), a (B,) bool array for q (B, n)."""
        hit = self.score(q) < self.threshold
        return bool(hit[0]) if np.ndim(q) == 1 else hit

    def check_robot(self, robot: Robot) -> None:
        """Raise ModelError unless this model was trained for ``robot`` (same name and URDF fingerprint, periodic
        inputs on its continuous joints)."""
        if (self.robot_name, self.robot_fingerprint) != (robot.name, robot.fingerprint):
            raise ModelError(
                f"self-collision model is for robot '{self.robot_name}' (fingerprint "
                f"{self.robot_fingerprint}), not for '{robot.name}' (fingerprint {robot.fingerprint})"
            )
        check_periodic(self.periodic, robot, "self-collision model")

    def save(self, folder: str | Path) -> None:
        """Write ``selfcollision.npz`` (the plain arrays), then ``selfcollision.json`` (metadata with the arrays'
        SHA-256, ``arrays_sha256``), each atomically; a ``sdf.json`` beside them then expects this part."""
        from ..sdf.store import mark_selfcollision

        folder = Path(folder)
        own = {"robot": self.robot_name, "fingerprint": self.robot_fingerprint, "support_vectors": len(self.dual_coef)}
        meta = {**own, **self.metadata} | own  # these keys first and from the arrays, whatever ``metadata`` holds
        meta.pop("arrays_sha256", None)
        json.dumps(meta)  # metadata JSON cannot hold fails here, before the arrays are replaced
        arrays = {k: np.asarray(getattr(self, k)) for k in ARRAY_KEYS}
        if self.periodic.any():
            arrays[PERIODIC_KEY] = self.periodic
        meta["arrays_sha256"] = save_npz(folder / SC_ARRAYS, **arrays)
        write_json(folder / SC_META, meta)
        mark_selfcollision(folder)

    @classmethod
    def load(cls, folder: str | Path, robot: Robot) -> SelfCollisionModel:
        """Read a saved model without pickle; a ``ModelError`` naming the file for one made for another robot,
        missing, truncated or corrupt files, missing, misshapen or non-finite arrays, or arrays and metadata that
        do not belong together (``arrays_sha256``)."""
        from ..sdf.store import load_arrays, read_meta

        folder = Path(folder)
        meta_path, arrays_path = folder / SC_META, folder / SC_ARRAYS
        meta = read_meta(folder, SC_META, robot)
        arrays, digest = load_arrays(arrays_path)
        _check_arrays(arrays, robot.n, arrays_path)
        periodic = arrays.get(PERIODIC_KEY, np.zeros(robot.n, bool))
        check_periodic(periodic, robot, str(arrays_path))
        if digest != meta["arrays_sha256"]:
            raise ModelError(
                f"{arrays_path} and {meta_path} do not belong together: the arrays' SHA-256 is {digest[:12]}..., "
                f"the metadata records {meta['arrays_sha256'][:12]}... (arrays replaced without their metadata or the "
                "reverse, or an interrupted save); re-save or re-train the model"
            )
        M = len(arrays["dual_coef"])
        if meta.get("support_vectors", M) != M:
            raise ModelError(f"{meta_path}: support_vectors is {meta['support_vectors']!r:.40}; the arrays hold {M}")
        values = {k: arrays[k][()] if arrays[k].ndim == 0 else arrays[k] for k in ARRAY_KEYS}
        return cls(robot.name, robot.fingerprint, metadata=meta, periodic=periodic, **values)


def check_periodic(periodic: np.ndarray, robot: Robot, what: str) -> None:
    """Raise ``ModelError`` unless the periodic inputs are exactly ``robot``'s continuous joints."""
    if not np.array_equal(np.asarray(periodic, bool), robot.continuous):
        names = [robot.joint_names[j] for j in np.flatnonzero(robot.continuous)]
        raise ModelError(
            f"{what}: periodic inputs {np.flatnonzero(periodic).tolist()} do not match the continuous joints of "
            f"'{robot.name}', {np.flatnonzero(robot.continuous).tolist()} {names}; re-train the model"
        )


def _check_arrays(arrays: dict[str, np.ndarray], n: int, path: Path) -> None:
    """Raise ``ModelError`` naming ``path`` unless ``arrays`` are exactly what ``SelfCollisionModel.save`` writes for
    a robot with ``n`` joints: every key (``periodic`` only where a joint is), support vectors (M, m) with m = n +
    the periodic joints, dual coefficients (M,), limits (n,) with upper > lower, 0-d scalars, float64-compatible
    floating values, all finite, gamma and sigma > 0."""
    missing = [k for k in ARRAY_KEYS if k not in arrays]
    if missing:
        raise ModelError(f"{path}: array(s) {', '.join(missing)} missing (expected {', '.join(ARRAY_KEYS)})")
    extra = sorted(set(arrays) - set(ARRAY_KEYS) - {PERIODIC_KEY})
    if extra:
        raise ModelError(f"{path}: unexpected array(s) {', '.join(extra)}")
    periodic = arrays.get(PERIODIC_KEY, np.zeros(n, bool))
    if periodic.dtype != bool or periodic.shape != (n,):
        raise ModelError(f"{path}: array {PERIODIC_KEY} has {periodic.dtype} {periodic.shape}; expected bool ({n},)")
    m = n + int(periodic.sum())
    sv = arrays["support_vectors"]
    if sv.ndim != 2 or sv.shape[0] < 1 or sv.shape[1] != m:
        raise ModelError(
            f"{path}: array support_vectors has shape {sv.shape}, expected (M >= 1, {m}) for {n} joints"
            + (f", {m - n} of them periodic (two inputs each)" if m > n else "")
        )
    M = sv.shape[0]
    shapes = {"support_vectors": (M, m), "dual_coef": (M,), "norm_lower": (n,), "norm_upper": (n,)}
    for key in ARRAY_KEYS:
        a, shape = arrays[key], shapes.get(key, ())
        if a.shape != shape:
            raise ModelError(
                f"{path}: array {key} has shape {a.shape}, expected {shape} ({M} support vectors, {n} joints)"
            )
        if key == "norm_mode":
            if a.dtype.kind != "U" or str(a[()]) not in NORM_MODES:
                raise ModelError(f"{path}: norm_mode {a[()]!r:.40} is not one of {NORM_MODES}")
            continue
        if a.dtype.kind != "f":
            raise ModelError(f"{path}: array {key} has dtype {a.dtype}; expected floating point")
        bad = ~np.isfinite(a)
        if bad.any():
            at = f", the first at {tuple(int(i) for i in np.argwhere(bad)[0])}" if a.ndim else ""
            raise ModelError(f"{path}: array {key} holds {int(bad.sum())} NaN/inf value(s){at}")
    for key in ("gamma", "sigma"):
        if not arrays[key][()] > 0:
            raise ModelError(f"{path}: {key} must be > 0; got {arrays[key][()]}")
    if not (arrays["norm_upper"] > arrays["norm_lower"]).all():
        raise ModelError(f"{path}: norm_upper must exceed norm_lower in every joint")


def scores_array(s):
    try:
        return np.asarray(s, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"scores must be numeric; got {type(s).__name__}") from exc


def penalty_coefficients(mu: float, sigma: float) -> tuple[float, float]:
    """(k, b0) with P(mu - sigma) = -0.95 and P(mu + sigma) = -0.001 (closed form, eq. 9)."""
    if not sigma > 0:
        raise ModelError(f"sigma of the misclassified validation scores must be > 0 to set P(s); got {sigma}")
    z_low, z_high = math.log(-1 / P_LOW - 1), math.log(-1 / P_HIGH - 1)  # z = k s + b0 at the two points
    k = (z_high - z_low) / (2 * sigma)
    return k, z_low - k * (mu - sigma)
