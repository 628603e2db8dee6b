"""Self-collision score: an RBF-kernel SVM on normalised joint configurations (SDF-SC eq. 4-9).

S(q) = sum_i alpha_i y_i exp(-gamma ||x(q) - x_i||^2) + b, positive = free, with x(q) the configuration
normalised by the joint limits; a continuous joint enters as (cos q, sin q), so that S is periodic in it.
P(s) = -1 / (1 + exp(k s + b0)) maps the score into [-1, 0] so that it adds to the SDF: D = Gamma + P(S).
The data are labelled by the robot's exact check over the SRDF pairs.

Validation and test sets are plain uniform samples drawn from independent streams; only the training
set is enriched with pairs of nearby (free, colliding) configurations bisected towards the boundary.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import expit

from .. import parallel, validate
from ..cache import Cache
from ..errors import InputError, ModelError, RobotError
from ..files import save_figure, save_npz, write_json
from ..resources import cache_dir
from ..robot.arm import Robot

SC_ARRAYS, SC_META = "selfcollision.npz", "selfcollision.json"
NORM_MODES = ("symmetric", "unit")  # x in [-1, 1] or in [0, 1] at the joint limits
P_LOW, P_HIGH = -0.95, -0.001  # P(mu - sigma), P(mu + sigma)
FREE, COLLIDING = 1, -1  # labels (the paper's convention: positive = free)
_SPLITS = {"train": 0, "validation": 1, "test": 2, "search": 3}  # rng stream per split
_ARRAY_KEYS = (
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


@dataclass(frozen=True)
class SelfCollisionSettings:
    """Data sizes, boundary sampling, hyper-parameter grid and verdict rule of one training run.

    ``boundary``: number of (free, colliding) pairs added to the training set, each bisected
    ``bisection_steps`` times with the exact check; both ends of the final bracket are kept (2 samples
    per pair). ``search_train``/``search_keep``: the successive-halving search (see ``search``); the chosen
    setting is then refit on the whole training set.
    ``target_caught``: the verdict threshold is the validation score below which this fraction of the
    colliding validation configurations falls; None uses the paper's S < mu - sigma.
    Defaults (measured on the Panda): 200 k uniform configurations beat 100 k plus any boundary set at equal
    support-vector count, and 3,000 pairs bisected twice add about 0.007 kept at 0.99 caught; more pairs
    add support vectors (nearly every bisected sample becomes one) without gain. The larger validation
    set (100 k, about 6,000 colliding) pins the quantile that sets the verdict threshold; its sampling
    error there is about 0.0013, so a target of 0.993 keeps caught >= 0.99 on fresh data with ~99 %
    confidence (at 0.99 the 50 k test set caught 0.989).
    """

    train: int = 200_000
    validation: int = 100_000
    test: int = 50_000
    boundary: int = 3_000
    bisection_steps: int = 2
    norm_modes: tuple[str, ...] = ("symmetric", "unit")
    Cs: tuple[float, ...] = (20.0, 50.0)
    gammas: tuple[float, ...] = (0.5, 1.0, 2.0)
    colliding_weights: tuple[float, ...] = (1.0, 2.0)  # class weight of the colliding class (free: 1)
    search_train: tuple[int, ...] = (30_000, 100_000)  # subset size per search stage
    search_keep: int = 4  # kernels kept after each stage
    target_caught: float | None = 0.993
    seed: int = 0

    def __post_init__(self):
        for name in ("train", "validation", "test"):
            if getattr(self, name) < 10:
                raise InputError(f"SelfCollisionSettings.{name} must be at least 10; got {getattr(self, name)}")
        if self.boundary < 0 or self.bisection_steps < 0:
            raise InputError(f"boundary and bisection_steps must be >= 0; got {self.boundary}, {self.bisection_steps}")
        bad = sorted(set(self.norm_modes) - set(NORM_MODES))
        if bad or not self.norm_modes:
            raise InputError(f"norm_modes must be a non-empty subset of {NORM_MODES}; got {self.norm_modes}")
        if not (self.Cs and self.gammas and self.colliding_weights):
            raise InputError("Cs, gammas and colliding_weights must each hold at least one value")
        if min(self.Cs) <= 0 or min(self.gammas) <= 0 or min(self.colliding_weights) <= 0:
            raise InputError(
                f"C, gamma and class weights must be > 0; got {self.Cs}, {self.gammas}, {self.colliding_weights}"
            )
        if not self.search_train or min(self.search_train) < 10 or self.search_keep < 1:
            raise InputError(
                f"search_train must list subset sizes >= 10 and search_keep must be >= 1; got {self.search_train}, "
                f"{self.search_keep}"
            )
        if self.target_caught is not None and not 0 < self.target_caught < 1:
            raise InputError(f"target_caught must be in (0, 1) or None; got {self.target_caught}")

    @classmethod
    def small(cls, count: int, seed: int = 0) -> SelfCollisionSettings:
        """A quick run on ``count`` configurations per split and a one-point grid (tests, smoke runs)."""
        return cls(
            train=count,
            validation=count,
            test=count,
            boundary=max(count // 20, 1),
            norm_modes=("symmetric",),
            Cs=(50.0,),
            gammas=(1.0,),
            colliding_weights=(1.0,),
            search_train=(count,),
            seed=seed,
        )

    @classmethod
    def from_dict(cls, values: dict) -> SelfCollisionSettings:
        """Settings from their JSON form (lists back to tuples); unknown keys are ignored."""
        known = {f.name for f in fields(cls)}
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items() if k in known})


# --- data ---------------------------------------------------------------------------------------
LABEL_CHUNK = 2_000  # configurations per labelling task on a Dask cluster (about 0.2 s of exact checks)


def _robot_ref(robot: Robot) -> tuple:
    """What a worker needs to rebuild ``robot``: name, URDF, SRDF, tool frame, locked joints, fingerprint."""
    srdf = None if robot.srdf_path is None else str(robot.srdf_path)
    locked = tuple(sorted(robot.locked.items()))
    return robot.name, str(robot.urdf_path), srdf, robot.tool_frame, locked, robot.fingerprint


def _build_worker_robot(ref: tuple) -> Robot:
    """The robot of ``ref`` in this (worker) process: the shared named robot when it is the same, else rebuilt from
    the files (which must be at the same paths on the worker's machine)."""
    from ..robot.arm import ROBOTS, shared_robot

    name, urdf, srdf, tool_frame, locked, fingerprint = ref
    if name in ROBOTS:
        robot = shared_robot(name)
        own_srdf = None if robot.srdf_path is None else robot.srdf_path.name
        same_srdf = own_srdf == (None if srdf is None else Path(srdf).name)
        if robot.fingerprint == fingerprint and robot.tool_frame == tool_frame and same_srdf:
            return robot
    robot = Robot(name, Path(urdf), None if srdf is None else Path(srdf), tool_frame, dict(locked))
    if robot.fingerprint != fingerprint:
        raise RobotError(f"the worker's {urdf} is not the file the labelling run was given (fingerprints differ)")
    return robot


_worker_robots: Cache[tuple, Robot] = Cache(_build_worker_robot, "robots of labelling tasks")


def _label_chunk(ref: tuple, q: np.ndarray) -> np.ndarray:
    """(B,) bool: exact self-collision of configurations (B, n) (a task: the robot is built once per process)."""
    robot = _worker_robots(ref)
    return np.array([robot.in_self_collision(x) for x in q], dtype=bool)


def _label(robot: Robot, q: np.ndarray, desc: str, progress: bool) -> np.ndarray:
    """(B,) int8 labels of configurations (B, n) by the exact check: +1 free, -1 colliding. On a Dask cluster
    (``parallel.current()``) in chunks of ``LABEL_CHUNK`` configurations; the same labels either way."""
    runner = parallel.current()
    if runner.distributed:
        tasks = [(_robot_ref(robot), q[s]) for s in parallel.chunks(len(q), LABEL_CHUNK)]
        parts = runner.map(_label_chunk, tasks, desc=desc, progress=progress)
        hits = np.concatenate(parts) if parts else np.zeros(0, bool)
    else:
        from tqdm.auto import tqdm  # labelling and training only: planning imports this module without it

        bar = tqdm(q, desc=desc, disable=not progress, unit="cfg", mininterval=0.5)
        hits = np.array([robot.in_self_collision(x) for x in bar], dtype=bool)
    return np.where(hits, COLLIDING, FREE).astype(np.int8)


def _cached(robot: Robot, name: str, spec: dict, make) -> dict[str, np.ndarray]:
    """Arrays from cache_dir()/selfcollision/, keyed by ``spec`` and the robot's fingerprint; else ``make()``."""
    key = hashlib.sha256((json.dumps(spec, sort_keys=True) + robot.fingerprint).encode()).hexdigest()[:12]
    folder = cache_dir() / "selfcollision"
    path = folder / f"{robot.name}-{name}-{key}.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    arrays = make()
    save_npz(path, **arrays)
    return arrays


def uniform_split(robot: Robot, split: str, count: int, seed: int, progress: bool = True) -> dict[str, np.ndarray]:
    """``count`` configurations uniform within the limits, labelled; one independent rng stream per split.

    Returns {"q": (count, n) rad/m, "y": (count,) int8, +1 free / -1 colliding}; cached.
    """

    def make():
        q = robot.random_configurations(count, np.random.default_rng([seed, _SPLITS[split]]))
        return {"q": q, "y": _label(robot, q, f"label {split}", progress)}

    return _cached(robot, split, {"split": split, "count": count, "seed": seed}, make)


def boundary_pairs(
    robot: Robot, q: np.ndarray, y: np.ndarray, count: int, steps: int, progress: bool = True
) -> dict[str, np.ndarray]:
    """2 * count configurations next to the self-collision boundary, from labelled uniform samples.

    Each colliding configuration is paired with its nearest free neighbours (normalised coordinates;
    first neighbours of every colliding configuration, then second ones, ... until ``count`` pairs);
    each segment is bisected ``steps`` times with the exact check and both ends of the last bracket
    are returned: {"q": (2 count, n), "y": (2 count,) int8}, colliding ends first.
    """
    colliding, free = q[y == COLLIDING], q[y == FREE]
    if count == 0 or len(colliding) == 0 or len(free) == 0:
        return {"q": np.empty((0, robot.n)), "y": np.empty(0, np.int8)}
    per = min(math.ceil(count / len(colliding)), len(free))
    x = normalise(q, robot.lower, robot.upper, "symmetric", robot.continuous)
    _, idx = cKDTree(x[y == FREE]).query(x[y == COLLIDING], k=per)
    idx = idx.reshape(len(colliding), per)
    order = np.argsort(np.arange(idx.size) % per, kind="stable")[:count]  # rank-major: all 1st neighbours first
    a, b = colliding[order // per], free[idx.ravel()[order]]  # a colliding, b free
    for step in range(steps):
        mid = 0.5 * (a + b)
        hit = _label(robot, mid, f"bisect {step + 1}/{steps}", progress)[:, None] == COLLIDING
        a, b = np.where(hit, mid, a), np.where(hit, b, mid)
    return {"q": np.vstack([a, b]), "y": np.r_[np.full(len(a), COLLIDING), np.full(len(b), FREE)].astype(np.int8)}


def make_dataset(robot: Robot, settings: SelfCollisionSettings, progress: bool = True) -> dict[str, np.ndarray]:
    """Train (uniform + boundary), validation and test (plain uniform) sets, labelled and cached.

    Keys: ``train_q`` (N, n), ``train_y`` (N,) int8 (+1 free, -1 colliding), ``train_boundary`` (N,) bool
    (True for bisected samples), ``validation_q``, ``validation_y``, ``test_q``, ``test_y``.
    """
    s = settings
    train = uniform_split(robot, "train", s.train, s.seed, progress)
    spec = {"train": s.train, "seed": s.seed, "boundary": s.boundary, "steps": s.bisection_steps}
    near = _cached(
        robot,
        "boundary",
        spec,
        lambda: boundary_pairs(robot, train["q"], train["y"], s.boundary, s.bisection_steps, progress),
    )
    val = uniform_split(robot, "validation", s.validation, s.seed, progress)
    test = uniform_split(robot, "test", s.test, s.seed, progress)
    return {
        "train_q": np.vstack([train["q"], near["q"]]),
        "train_y": np.r_[train["y"], near["y"]],
        "train_boundary": np.r_[np.zeros(len(train["y"]), bool), np.ones(len(near["y"]), bool)],
        "validation_q": val["q"],
        "validation_y": val["y"],
        "test_q": test["q"],
        "test_y": test["y"],
    }


def normalise(
    q: np.ndarray, lower: np.ndarray, upper: np.ndarray, mode: str, periodic: np.ndarray | None = None
) -> np.ndarray:
    """Configurations (B, n) to the SVM's inputs (B, m): [-1, 1] ("symmetric") or [0, 1] ("unit") at the limits,
    one per joint; a ``periodic`` (continuous) joint gives two in its place, (cos q, sin q) ("symmetric") or
    ((1 + cos q) / 2, (1 + sin q) / 2) ("unit", the same kernel at gamma / 4 as for the other joints);
    m = n + the number of periodic joints."""
    q = np.asarray(q, dtype=np.float64)
    unit = (q - lower) / (upper - lower)
    x = 2.0 * unit - 1.0 if mode == "symmetric" else unit
    if periodic is None or not np.any(periodic):
        return x
    periodic = np.asarray(periodic, bool)
    first = input_columns(periodic)
    scale, offset = (1.0, 0.0) if mode == "symmetric" else (0.5, 0.5)
    out = np.empty(x.shape[:-1] + (len(periodic) + int(periodic.sum()),))
    out[..., first[~periodic]] = x[..., ~periodic]
    out[..., first[periodic]] = offset + scale * np.cos(q[..., periodic])
    out[..., first[periodic] + 1] = offset + scale * np.sin(q[..., periodic])
    return out


def input_columns(periodic: np.ndarray) -> np.ndarray:
    """(n,) the SVM input column of each joint (a periodic joint's cos; its sin is the next column)."""
    periodic = np.asarray(periodic, bool)
    return np.concatenate([[0], np.cumsum(1 + periodic)[:-1]]).astype(int)


# --- the model ----------------------------------------------------------------------------------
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
        z = self.k * _scores_array(s) + self.b0
        return -expit(-z)

    def penalty_derivative(self, s):
        """dP/ds = k sigma(z) sigma(-z) with z = k s + b0 (> 0). Same shape as s."""
        z = self.k * _scores_array(s) + self.b0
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
        _check_periodic(self.periodic, robot, "self-collision model")

    def save(self, folder: str | Path) -> None:
        """Write ``selfcollision.npz`` (the plain arrays), then ``selfcollision.json`` (metadata with the arrays'
        SHA-256, ``arrays_sha256``), each atomically; a ``sdf.json`` beside them then expects this part."""
        from .sdf.store import mark_selfcollision

        folder = Path(folder)
        own = {"robot": self.robot_name, "fingerprint": self.robot_fingerprint, "support_vectors": len(self.dual_coef)}
        meta = {**own, **self.metadata} | own  # these keys first and from the arrays, whatever ``metadata`` holds
        meta.pop("arrays_sha256", None)
        json.dumps(meta)  # metadata JSON cannot hold fails here, before the arrays are replaced
        arrays = {k: np.asarray(getattr(self, k)) for k in _ARRAY_KEYS}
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
        from .sdf.store import load_arrays, read_meta

        folder = Path(folder)
        meta_path, arrays_path = folder / SC_META, folder / SC_ARRAYS
        meta = read_meta(folder, SC_META, robot)
        arrays, digest = load_arrays(arrays_path)
        _check_arrays(arrays, robot.n, arrays_path)
        periodic = arrays.get(PERIODIC_KEY, np.zeros(robot.n, bool))
        _check_periodic(periodic, robot, str(arrays_path))
        if digest != meta["arrays_sha256"]:
            raise ModelError(
                f"{arrays_path} and {meta_path} do not belong together: the arrays' SHA-256 is {digest[:12]}..., "
                f"the metadata records {meta['arrays_sha256'][:12]}... (arrays replaced without their metadata or the "
                "reverse, or an interrupted save); re-save or re-train the model"
            )
        M = len(arrays["dual_coef"])
        if meta.get("support_vectors", M) != M:
            raise ModelError(f"{meta_path}: support_vectors is {meta['support_vectors']!r:.40}; the arrays hold {M}")
        values = {k: arrays[k][()] if arrays[k].ndim == 0 else arrays[k] for k in _ARRAY_KEYS}
        return cls(robot.name, robot.fingerprint, metadata=meta, periodic=periodic, **values)


def _check_periodic(periodic: np.ndarray, robot: Robot, what: str) -> None:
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
    missing = [k for k in _ARRAY_KEYS if k not in arrays]
    if missing:
        raise ModelError(f"{path}: array(s) {', '.join(missing)} missing (expected {', '.join(_ARRAY_KEYS)})")
    extra = sorted(set(arrays) - set(_ARRAY_KEYS) - {PERIODIC_KEY})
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
    for key in _ARRAY_KEYS:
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


def _scores_array(s):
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


def _caught_threshold(scores: np.ndarray, labels: np.ndarray, target: float) -> float:
    """Smallest threshold t with fraction(S < t) >= target over the colliding configurations (midpoint)."""
    s = np.sort(scores[labels == COLLIDING])
    j = math.ceil(target * len(s)) - 1
    return float(0.5 * (s[j] + s[j + 1])) if j + 1 < len(s) else float(np.nextafter(s[j], np.inf))


def _rates(scores: np.ndarray, labels: np.ndarray, threshold: float) -> dict[str, float]:
    """accuracy, caught (colliding with S < t) and kept (free with S >= t) at threshold t."""
    said = np.where(scores < threshold, COLLIDING, FREE)
    colliding = labels == COLLIDING
    return {
        "threshold": float(threshold),
        "accuracy": float(np.mean(said == labels)),
        "caught": float(np.mean(said[colliding] == COLLIDING)) if colliding.any() else float("nan"),
        "kept": float(np.mean(said[~colliding] == FREE)) if (~colliding).any() else float("nan"),
    }


def _table(scores: np.ndarray, labels: np.ndarray, model: SelfCollisionModel) -> dict:
    return {
        "configurations": len(labels),
        "colliding": int(np.sum(labels == COLLIDING)),
        "verdict": _rates(scores, labels, model.threshold),
        "mu_sigma": _rates(scores, labels, model.mu - model.sigma),
        "zero": _rates(scores, labels, 0.0),
    }


def evaluate(robot: Robot, model: SelfCollisionModel, q, labels) -> dict:
    """Accuracy, caught and kept of ``model`` on configurations q (B, n) with labels (B,) (+1 free, -1 colliding).

    Reported at the verdict threshold, at mu - sigma and at S = 0.
    """
    model.check_robot(robot)
    Q = validate.configurations(q, robot.n)
    y = validate.finite_array(labels, "labels", (len(Q),))
    if not np.all(np.isin(y, (FREE, COLLIDING))):
        raise InputError(f"labels must be +1 (free) or -1 (colliding); got values {np.unique(y)[:5]}")
    return _table(model.score(Q), y.astype(np.int8), model)


def evaluate_selfcollision(
    robot: Robot, model: SelfCollisionModel, settings: SelfCollisionSettings | None = None, progress: bool = True
) -> dict:
    """The table on the plain uniform test set (regenerated from the settings, cached).

    ``settings`` default to those stored in the model's metadata (else the defaults).
    """
    if settings is None:
        settings = SelfCollisionSettings.from_dict(model.metadata.get("settings", {}))
    test = uniform_split(robot, "test", settings.test, settings.seed, progress)
    return {
        "test": evaluate(robot, model, test["q"], test["y"]),
        "seed": settings.seed,
        "support_vectors": len(model.dual_coef),
        "threshold_rule": model.metadata.get("threshold_rule", ""),
    }


# --- training -----------------------------------------------------------------------------------
def _fit(x: np.ndarray, y: np.ndarray, C: float, gamma: float, weight: float):
    from sklearn.svm import SVC

    return SVC(kernel="rbf", C=C, gamma=gamma, class_weight={COLLIDING: weight, FREE: 1.0}, cache_size=2000).fit(x, y)


def _from_svc(svc, robot: Robot, mode: str, metadata: dict | None = None) -> SelfCollisionModel:
    """A model with the SVM's arrays and placeholder statistics (mu 0, sigma 1, threshold 0)."""
    k, b0 = penalty_coefficients(0.0, 1.0)
    return SelfCollisionModel(
        robot.name,
        robot.fingerprint,
        svc.support_vectors_,
        svc.dual_coef_[0],
        float(svc.intercept_[0]),
        float(svc.gamma),
        robot.lower,
        robot.upper,
        mode,
        0.0,
        1.0,
        k,
        b0,
        0.0,
        metadata or {},
        robot.continuous,
    )


def search(
    robot: Robot, data: dict[str, np.ndarray], settings: SelfCollisionSettings, progress: bool = True
) -> list[dict]:
    """Successive-halving grid search on growing training subsets, scored on the validation set.

    Stage i fits the surviving kernels on the first ``search_train[i]`` configurations of one shuffle of
    the training set (boundary samples included); the best ``search_keep`` go on to the next stage. Rows
    of every stage are returned, last stage first, best first within a stage: ``rows[0]`` is the choice.
    Ranking: validation accuracy at S = 0, then fewer support vectors; the verdict threshold is calibrated
    afterwards. Kept at the ``target_caught`` threshold is listed but not ranked on, and small subsets
    cannot tell gamma 0.5 from 1 (Panda, 30 k: accuracy equal to 1e-5), yet on the full set gamma 1 keeps
    0.939 against 0.919 at 0.99 caught: hence the larger last stage.
    [0, 1] coordinates with gamma g are the same kernel as [-1, 1] with g / 4: such duplicates are fitted once.
    """
    s = settings
    order = np.random.default_rng([s.seed, _SPLITS["search"]]).permutation(len(data["train_y"]))
    grid = [(m, C, g, w) for m in s.norm_modes for C in s.Cs for g in s.gammas for w in s.colliding_weights]
    survivors = {}  # effective kernel -> its first grid point
    for point in grid:
        mode, C, gamma, weight = point
        survivors.setdefault((C, gamma / 4 if mode == "unit" else gamma, weight), point)
    duplicates = [(p, (p[1], p[2] / 4 if p[0] == "unit" else p[2], p[3])) for p in grid if p not in survivors.values()]
    stages = []
    from tqdm.auto import tqdm

    for stage, size in enumerate(s.search_train):
        pick = order[:size]
        rows = {}
        for key, (mode, C, gamma, weight) in tqdm(
            survivors.items(), desc=f"SVM search {stage + 1}/{len(s.search_train)}", disable=not progress
        ):
            t0 = time.perf_counter()
            x = normalise(data["train_q"][pick], robot.lower, robot.upper, mode, robot.continuous)
            model = _from_svc(_fit(x, data["train_y"][pick], C, gamma, weight), robot, mode)
            fit_s = time.perf_counter() - t0
            scores, y = model.score(data["validation_q"]), data["validation_y"]
            rows[key] = {
                "stage": stage + 1,
                "train_size": len(pick),
                "norm_mode": mode,
                "C": C,
                "gamma": gamma,
                "colliding_weight": weight,
                "support_vectors": len(model.dual_coef),
                "fit_s": round(fit_s, 2),
                **{f"val_{k}_S0": v for k, v in _rates(scores, y, 0.0).items() if k != "threshold"},
            }
            if s.target_caught is not None:
                t = _caught_threshold(scores, y, s.target_caught)
                rows[key] |= {"val_threshold_at_target": t, "val_kept_at_target": _rates(scores, y, t)["kept"]}
        if stage == 0:  # the same kernel in the other coordinates: the same result, listed for the record
            for point, key in duplicates:
                rows[point] = rows[key] | dict(zip(("norm_mode", "C", "gamma", "colliding_weight"), point))
        ranked = sorted(rows.items(), key=lambda item: (-item[1]["val_accuracy_S0"], item[1]["support_vectors"]))
        stages.append([row for _, row in ranked])
        best = [key for key, _ in ranked if key in survivors][: s.search_keep]
        survivors = {key: survivors[key] for key in best}
    return [row for rows in reversed(stages) for row in rows]


def train_selfcollision(
    robot: Robot, settings: SelfCollisionSettings | None = None, progress: bool = True
) -> SelfCollisionModel:
    """Data, grid search, final fit on the whole training set, score statistics, P(s) and the table."""
    s = settings or SelfCollisionSettings()
    t_start = time.perf_counter()
    data = make_dataset(robot, s, progress)
    t_data = time.perf_counter()
    table = search(robot, data, s, progress)
    best = table[0]
    t_search = time.perf_counter()
    x = normalise(data["train_q"], robot.lower, robot.upper, best["norm_mode"], robot.continuous)
    model = _from_svc(
        _fit(x, data["train_y"], best["C"], best["gamma"], best["colliding_weight"]), robot, best["norm_mode"]
    )
    t_fit = time.perf_counter()
    val_s, val_y = model.score(data["validation_q"]), data["validation_y"]
    wrong = np.where(val_s < 0, COLLIDING, FREE) != val_y
    if wrong.sum() < 2:
        raise ModelError(f"only {int(wrong.sum())} misclassified validation configurations: cannot set mu, sigma")
    model.mu, model.sigma = float(val_s[wrong].mean()), float(val_s[wrong].std())
    model.k, model.b0 = penalty_coefficients(model.mu, model.sigma)
    if s.target_caught is None:
        model.threshold, rule = model.mu - model.sigma, "S < mu - sigma (paper)"
    else:
        model.threshold = _caught_threshold(val_s, val_y, s.target_caught)
        paper = _rates(val_s, val_y, model.mu - model.sigma)["caught"]
        rule = (
            f"S < t, t chosen on the validation set so that {s.target_caught} of its colliding configurations "
            f"fall below it (the paper's mu - sigma = {model.mu - model.sigma:.4g} catches {paper:.3f} of them)"
        )
    accuracy = {
        "train": _table(model.score(data["train_q"]), data["train_y"], model),
        "validation": _table(val_s, val_y, model),
        "test": _table(model.score(data["test_q"]), data["test_y"], model),
    }
    model.metadata = {
        "kind": "rbf-svm self-collision score, positive = free",
        "settings": asdict(s),
        "seed": s.seed,
        "data": {
            "train_uniform": int(np.sum(~data["train_boundary"])),
            "train_boundary": int(data["train_boundary"].sum()),
            "train_colliding": int(np.sum(data["train_y"] == COLLIDING)),
            "validation": len(val_y),
            "test": len(data["test_y"]),
            "labels": "exact check over the SRDF pairs (Pinocchio + coal)",
            "validation_and_test": "plain uniform within the joint limits, independent rng streams",
        },
        "hyperparameters": {k: best[k] for k in ("norm_mode", "C", "gamma", "colliding_weight")},
        "search": table,
        "search_rule": f"successive halving: the grid fitted on {s.search_train[0]} training configurations, the "
        f"best {s.search_keep} kernels again on the next subset sizes {list(s.search_train[1:])}; ranked by "
        "validation accuracy at S = 0 (then fewer support vectors); the best refitted on the whole training set. "
        "[0, 1] coordinates with gamma g are the [-1, 1] kernel with gamma g / 4: fitted once, listed twice",
        "statistics": {
            "mu": model.mu,
            "sigma": model.sigma,
            "k": model.k,
            "b0": model.b0,
            "threshold": model.threshold,
            "P_at_threshold": float(model.penalty(model.threshold)),
        },
        "threshold_rule": rule,
        "accuracy": accuracy,
        "timing_s": {
            "data": round(t_data - t_start, 1),
            "search": round(t_search - t_data, 1),
            "fit": round(t_fit - t_search, 1),
            "total": round(time.perf_counter() - t_start, 1),
        },
        "score": "S(q) = sum_i dual_coef_i exp(-gamma ||x(q) - x_i||^2) + intercept; x = 2 (q - norm_lower) / "
        "(norm_upper - norm_lower) - 1 (symmetric) or (q - norm_lower) / (norm_upper - norm_lower) (unit); a periodic "
        "(continuous) joint: (cos q, sin q) (symmetric) or (1 + cos q, 1 + sin q) / 2 (unit)",
    }
    return model


def plot_scores(model: SelfCollisionModel, q, labels, path: str | Path) -> Path:
    """Histogram of S for free vs colliding configurations (paper Fig. 5a), with the thresholds; a PNG."""
    from matplotlib.figure import Figure  # no pyplot: a caller's backend (a notebook's) is left alone

    s, y = model.score(q), np.asarray(labels)
    bins = np.linspace(np.quantile(s, 0.001), np.quantile(s, 0.999), 120)
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    ax.hist(s[y == FREE], bins, density=True, alpha=0.6, label=f"free ({np.sum(y == FREE)})", color="tab:blue")
    ax.hist(
        s[y == COLLIDING], bins, density=True, alpha=0.6, label=f"colliding ({np.sum(y == COLLIDING)})", color="tab:red"
    )
    for value, name, style in (
        (model.threshold, "verdict threshold", "-"),
        (model.mu - model.sigma, "mu - sigma", "--"),
        (model.mu + model.sigma, "mu + sigma", ":"),
        (0.0, "S = 0", "-."),
    ):
        ax.axvline(value, color="k", linestyle=style, linewidth=1, label=f"{name} ({value:.2f})")
    ax.set_xlabel("SVM score S(q)  (positive = free)")
    ax.set_ylabel("density")
    ax.set_title(f"{model.robot_name}: self-collision scores on {len(y)} uniform test configurations")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=120)
    return path
