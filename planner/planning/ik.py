"""Collision-aware inverse kinematics for pose goals: a CasADi NLP on the learned distance, solved by IPOPT.

Decision: q (n,) within the joint limits. Objective: the squared pose error of the target frame (position
in m, orientation as ||R_goal^T R(q) - I||_F^2 / 2 ~ angle^2, weighted by ``rotation_weight`` m/rad) plus a
small regulariser ||q - q_ref||^2 towards the start (or, without one, the seed). Constraints:
  d_k(q, p) >= eps     per body k and active cloud point p: D >= eps split into one row per body;
  S(q) >= threshold    the SVM's self-collision verdict, added once a solution is in self-collision.
D = min_k d_k + P(S), but P(threshold) ~ 0 (the verdict threshold lies above mu + sigma), so where the
S row holds, D >= eps is d_k >= eps: leaving P out keeps the SVM and its derivatives out of every
clearance row. The exact self-collision check (~0.05 ms) decides when the S row is needed: the verdict
is tuned to catch 99 % of collisions and so flags many free configurations.
The pose tolerances are not rows: the least-squares objective drives the pose error to ~0 wherever a
collision-free configuration at the pose exists near the seed, rows would only add iterations from an
infeasible start, and Pinocchio's FK confirms every solution against the tolerances afterwards.

One NLP is built per (target frame, row layout) and cached: the goal pose, q_ref and the active points
are parameters, so seeds, poses and active-set refreshes reuse it. Per seed (the start, remembered
solutions near the goal, then uniform random configurations):
1. project: damped least-squares steps (Pinocchio) move the seed onto the pose, ignoring obstacles;
   IPOPT then polishes it without rows (seeds the projection cannot bring to the pose are dropped, up
   to ``skip_unprojected`` of them: a fresh seed is cheaper than rescuing one);
2. check: the learned distance of the whole cloud at the solution (NumPy kernel, KD-tree for the
   points near each body) and the exact self-collision check; if clear, the exact geometry judges it;
3. otherwise it becomes a candidate: after ``pose_only_first`` seeds, candidates are solved with rows
   for the points within ``margin`` of each body (and the S row if in self-collision), least shortfall
   first, the rows refreshed after each solve until nothing outside them violates the clearance.
Every returned solution is confirmed by Pinocchio's FK and by the exact geometry: the learned model
proposes, the exact geometry judges.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import pinocchio as pin
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .. import validate
from ..cache import Cache
from ..errors import InputError, ModelError, RobotError
from ..learned.model import CollisionModel, load_model
from ..learned.symbolic import symbolic_model
from ..resources import models_dir
from ..robot.arm import Robot, shared_robot
from ..robot.kinematics import chain_from_pinocchio, fk_casadi
from ..world.scene import Scene
from .verify import PathChecker

_SLOTS = (0, 2, 4, 8, 16, 32, 64)  # per-body row counts an NLP is built for (fewer distinct NLPs)


@dataclass(frozen=True, eq=False)
class Pose:
    """A goal pose of ``frame`` (None: the robot's tool frame) in the robot base frame.

    ``position`` (3,) m; ``quaternion_xyzw`` (4,) unit quaternion, scalar last (normalised on entry).
    """

    position: np.ndarray
    quaternion_xyzw: np.ndarray
    frame: str | None = None

    def __post_init__(self):
        position = validate.finite_array(self.position, "position", (3,))
        quat = validate.finite_array(self.quaternion_xyzw, "quaternion_xyzw", (4,))
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > 1e-3:
            raise InputError(f"quaternion_xyzw must be a unit quaternion [x, y, z, w]; got {quat} (norm {norm:.6g})")
        if self.frame is not None and not isinstance(self.frame, str):
            raise InputError(f"frame must be a frame name or None (the tool frame); got {self.frame!r}")
        object.__setattr__(self, "position", position)
        object.__setattr__(self, "quaternion_xyzw", quat / norm)

    @classmethod
    def from_matrix(cls, T, frame: str | None = None) -> Pose:
        """The pose of a (4, 4) homogeneous world-from-frame transform (rotation orthonormal within 1e-6)."""
        T = validate.finite_array(T, "pose matrix", (4, 4))
        R = T[:3, :3]
        if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
            raise InputError(f"pose matrix must have last row [0, 0, 0, 1]; got {T[3]}")
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise InputError("pose matrix rotation block must be orthonormal with determinant +1")
        return cls(T[:3, 3].copy(), Rotation.from_matrix(R).as_quat(), frame)

    def matrix(self) -> np.ndarray:
        """(4, 4) world-from-frame transform."""
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(self.quaternion_xyzw).as_matrix()
        T[:3, 3] = self.position
        return T

    def __repr__(self) -> str:
        p, quat = np.round(self.position, 4).tolist(), np.round(self.quaternion_xyzw, 4).tolist()
        return f"Pose(position={p}, quaternion_xyzw={quat}, frame={self.frame!r})"


def as_pose(goal, frame: str | None = None) -> Pose:
    """A ``Pose`` as is, or one from a (4, 4) matrix of ``frame``."""
    if isinstance(goal, Pose):
        return goal
    return Pose.from_matrix(goal, frame)


@dataclass(frozen=True)
class IKSettings:
    """Tolerances, clearance and the seed / solve budget of one IK call."""

    position_tolerance: float = 1e-3  # m, Pinocchio-confirmed position error of every solution
    orientation_tolerance: float = 0.01  # rad, confirmed rotation angle error
    clearance: float = 0.005  # m, eps: learned d_k >= eps for the active points
    margin: float = 0.03  # m beyond eps: points closer than this to a body enter its rows
    max_points_per_body: int = 16  # rows per body: the closest active points
    seeds: int = 32  # most seeds tried per call: the start, recent solutions, then uniform random
    solutions: int = 1  # stop once this many distinct verified solutions are found
    distinct: float = 1e-2  # rad, joint-space distance below which two solutions are the same
    time_limit: float = 1.0  # s, no new seed is started after this
    max_iter: int = 60  # IPOPT iterations per solve
    tol: float = 1e-6  # IPOPT tolerance (objective in m^2)
    refresh: int = 3  # solves with rows per candidate, the active set refreshed between them
    projection_steps: int = 50  # damped least-squares steps that move each seed onto the pose first (0: none)
    skip_unprojected: int = 16  # the first this many seeds whose projection misses the pose get no IPOPT solve
    pose_only_first: int = 8  # seeds solved without rows before any candidate gets rows (rows cost 10-100x more)
    rotation_weight: float = 0.1  # m per rad: orientation error weight in the objective
    regularisation: float = 1e-7  # m^2 per rad^2: weight of ||q - q_ref||^2 (small: it must not bend the pose)
    self_margin: float = 0.0  # added to the SVM threshold for the self-collision row
    cloud_density: float = 1500.0  # points per m^2 sampled from a scene's primitives when no cloud is given
    recent: int = 8  # solutions remembered as seeds for later calls
    recent_radius: float = 0.1  # m: a remembered solution seeds a call whose goal is this close to its pose
    seed: int = 0  # random seed for the seeds and the sampled cloud

    def __post_init__(self):
        positive = ("position_tolerance", "orientation_tolerance", "distinct", "time_limit", "tol", "rotation_weight")
        for name in positive:
            if not getattr(self, name) > 0:
                raise InputError(f"IKSettings.{name} must be positive; got {getattr(self, name)}")
        for name in ("seeds", "solutions", "max_iter", "max_points_per_body"):
            if getattr(self, name) < 1:
                raise InputError(f"IKSettings.{name} must be >= 1; got {getattr(self, name)}")


@dataclass
class IKSolution:
    """One verified solution: q (n,) rad, its Pinocchio pose residual and exact clearance."""

    q: np.ndarray
    position_error: float  # m
    orientation_error: float  # rad
    clearance: float  # m, exact; inf when there are no obstacles
    attempt: int  # which seed produced it (0-based)
    iterations: int  # IPOPT iterations over all refresh rounds


@dataclass
class IKResult:
    """``solutions``: distinct verified configurations (n,), nearest to ``start`` first (``details`` alike)."""

    success: bool
    status: str  # "success" or "ik_failed"
    solutions: list[np.ndarray]
    details: list[IKSolution]
    best_residual: tuple[float, float]  # (m, rad) of the best solution, or of the best attempt on failure
    pose: Pose
    frame: str
    timings: dict[str, float]  # s: "project", "build", "solve", "check" (learned), "verify" (exact), "total"
    attempts: int  # seeds tried
    # attempts that gave no new solution, by reason: unprojected, pose_not_reached, learned_collision,
    # self_collision, collision (exact), duplicate; time_limit counts the seeds never tried
    rejected: dict[str, int] = field(default_factory=dict)
    message: str = ""

    @property
    def q(self) -> np.ndarray | None:
        """The first (nearest to start) solution, or None."""
        return self.solutions[0] if self.solutions else None


@dataclass
class IKProblem:
    """One built, not yet solved NLP: ``solver`` takes x0 (n,) and p (the parameter vector below).

    p = [position (3), vec(R_goal) (9, column-major), q_ref (n), then per body with slots: its points (3, m)
    column-major]. ``layout`` gives the slots per movable body (``bodies``); unused slots get lbg = -inf.
    """

    solver: ca.Function
    constraints: ca.Function  # (q (n,), p) -> g (rows,), the same expressions the solver sees
    objective: ca.Function  # (q (n,), p) -> f
    frame: str
    bodies: tuple[int, ...]  # indices into robot.bodies of the movable bodies
    layout: tuple[int, ...]  # row slots per movable body
    self_row: bool  # the last row is S(q) >= threshold
    build_time: float  # s

    @property
    def rows(self) -> int:
        return sum(self.layout) + int(self.self_row)

    def parameters(self, T_goal: np.ndarray, q_ref: np.ndarray, points: list[np.ndarray]) -> np.ndarray:
        """p for a goal (4, 4), q_ref (n,) and per movable body its active points (m_k, 3), m_k <= slot."""
        parts = [T_goal[:3, 3], T_goal[:3, :3].T.ravel(), q_ref]
        for slots, P in zip(self.layout, points):
            if slots:
                padded = np.zeros((slots, 3))
                padded[: len(P)] = P
                padded[len(P) :] = P[0] if len(P) else 0.0
                parts.append(padded.ravel())
        return np.concatenate(parts)

    def bounds(self, points: list[np.ndarray], eps: float, s_min: float | None) -> tuple[np.ndarray, np.ndarray]:
        """lbg, ubg: eps for used slots, free (-inf) for padding, s_min for the self-collision row."""
        lbg = []
        for slots, P in zip(self.layout, points):
            row = np.full(slots, -np.inf)
            row[: len(P)] = eps
            lbg.append(row)
        if self.self_row:
            lbg.append([s_min])
        lbg = np.concatenate(lbg) if lbg else np.zeros(0)
        return lbg, np.full(len(lbg), np.inf)


@dataclass
class _Query:
    """What every seed of one call shares."""

    frame: str
    T_goal: np.ndarray  # (4, 4)
    cloud: np.ndarray  # (N, 3) m
    tree: cKDTree | None  # over the cloud, to find the points near each body; None without a cloud
    s_min: float | None  # SVM score the self-collision row asks for; None without an SVM
    timings: dict[str, float]


@dataclass
class _Candidate:
    """A configuration at the pose that still needs clearance rows or the SVM row."""

    q: np.ndarray  # (n,) rad
    q_ref: np.ndarray  # (n,) rad, the regulariser's target
    active: list[np.ndarray] | None  # per movable body: cloud point indices in its rows
    self_row: bool
    shortfall: float  # m, worst learned clearance shortfall outside the rows at q
    attempt: int  # which seed it came from
    iterations: int  # IPOPT iterations so far


def _bucket(count: int) -> int:
    return next((s for s in _SLOTS if s >= count), count)


class IKProblems:
    """The IK NLPs of one robot (and learned model), built once per (frame, row layout, S row, polish) and kept:
    the NLP factory, apart from the solve loop that uses them (``IKSolver``)."""

    def __init__(self, robot: Robot, sym, settings: IKSettings, movable: tuple[int, ...]):
        self.robot, self.sym, self.settings, self.movable = robot, sym, settings, movable
        self._problems: dict[tuple, IKProblem] = {}
        self._fk: dict[str, ca.Function] = {}

    def frame_fk(self, frame: str) -> ca.Function:
        """``casadi.Function``: q (n,) -> 4x4 world-from-frame transform."""
        if frame not in self._fk:
            if frame == self.robot.tool_frame:
                self._fk[frame] = self.robot.tool_fk_casadi
            else:
                chain = chain_from_pinocchio(self.robot.model, [self.robot.model.getFrameId(frame)])
                self._fk[frame] = fk_casadi(chain, "frame_fk")
        return self._fk[frame]

    def build(self, frame: str, layout: tuple[int, ...], self_row: bool, polish: bool = False) -> IKProblem:
        """The NLP for ``frame`` with ``layout`` row slots per movable body (cached).

        ``polish``: IPOPT starts with a small barrier parameter, for seeds already projected onto the pose.
        """
        key = (frame, layout, self_row, polish)
        if key in self._problems:
            return self._problems[key]
        t0 = time.perf_counter()
        s, robot, n = self.settings, self.robot, self.robot.n
        if any(layout) and self.sym is None:
            raise ModelError(f"collision rows need a learned model for '{robot.name}'")
        q = ca.MX.sym("q", n)
        position, R_goal, q_ref = ca.MX.sym("position", 3), ca.MX.sym("R_goal", 3, 3), ca.MX.sym("q_ref", n)
        points = [ca.MX.sym(f"points{k}", 3, m) for k, m in zip(self.movable, layout) if m]
        T = self.frame_fk(frame)(q)
        R_err = ca.mtimes(R_goal.T, T[:3, :3])
        f = (
            ca.sumsqr(T[:3, 3] - position)
            + s.rotation_weight**2 * ca.sumsqr(R_err - ca.DM.eye(3)) / 2
            + s.regularisation * ca.sumsqr(q - q_ref)
        )
        g = []
        if any(layout):
            poses = robot.fk_casadi(q)
            P_iter = iter(points)
            for k, m in zip(self.movable, layout):
                if m:
                    g.append(self.sym.body_distance(k, poses[k], next(P_iter)).T)
        if self_row:
            g.append(self.sym.score(q))
        g = ca.vertcat(*g) if g else ca.MX(0, 1)
        p = ca.vertcat(position, ca.vec(R_goal), q_ref, *[ca.vec(P) for P in points])
        opts = {
            "print_time": False,
            "expand": not any(layout) and not self_row,  # SX only without the networks and the SVM
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": s.max_iter,
            "ipopt.tol": s.tol,
            "ipopt.mu_strategy": "adaptive",
            "ipopt.hessian_approximation": "exact",
        }
        if polish:
            opts.update(
                {
                    "ipopt.mu_init": 1e-5,
                    "ipopt.warm_start_init_point": "yes",
                    "ipopt.warm_start_bound_push": 1e-9,
                    "ipopt.warm_start_mult_bound_push": 1e-9,
                }
            )
        solver = ca.nlpsol(f"ik_{len(self._problems)}", "ipopt", {"x": q, "p": p, "f": f, "g": g}, opts)
        problem = IKProblem(
            solver,
            ca.Function("ik_g", [q, p], [g], ["q", "p"], ["g"]),
            ca.Function("ik_f", [q, p], [f], ["q", "p"], ["f"]),
            frame,
            self.movable,
            layout,
            self_row,
            time.perf_counter() - t0,
        )
        self._problems[key] = problem
        return problem


class IKSolver:
    """Collision-aware IK for one robot (and its learned model); NLPs are cached across calls and poses."""

    def __init__(self, robot_or_model: Robot | CollisionModel, settings: IKSettings | None = None):
        self.settings = settings or IKSettings()
        if isinstance(robot_or_model, CollisionModel):
            self.model, self.robot = robot_or_model, robot_or_model.robot
        elif isinstance(robot_or_model, Robot):
            self.robot, self.model = robot_or_model, _model_for(robot_or_model)
        else:
            raise InputError(f"ik needs a Robot or a CollisionModel; got {type(robot_or_model).__name__}")
        self.sym = symbolic_model(self.model) if self.model is not None else None
        self.movable = tuple(k for k, j in enumerate(self.robot.chain.body_joint) if j >= 0)
        # a copy with the cutoff at eps + margin: farther bodies are never selected, so skip their networks
        self._fast = None
        if self.model is not None:
            m = self.model
            cutoff = self.settings.clearance + self.settings.margin
            self._fast = CollisionModel(m.robot, m.weights, m.selfcollision, m.meta, m._device, m._dtype_name, cutoff)
            arrays = m.weights.arrays
            self._centres = np.asarray(arrays["centre"], dtype=float)[list(self.movable)]  # (k, 3) body frame
            self._radii = np.asarray(arrays["radius"], dtype=float)[list(self.movable)]  # (k,) m
        self.sc = self.model.selfcollision if self.model is not None else None
        self.problems = IKProblems(self.robot, self.sym, self.settings, self.movable)
        self._clouds: dict[int, tuple[Scene, np.ndarray, cKDTree]] = {}  # by id, the scene kept: no reuse
        self._recent: dict[str, deque] = {}
        self._lock = threading.Lock()  # the NLPs, the clouds and the recent solutions are this solver's state

    def forget(self) -> None:
        """Drop the remembered solutions (they seed later calls with goals nearby)."""
        self._recent.clear()

    # --- frames and NLPs ------------------------------------------------------------------------
    def frame_name(self, pose: Pose) -> str:
        """The target frame of ``pose``; RobotError listing the frames if it is not one of the robot's."""
        frame = pose.frame or self.robot.tool_frame
        if not self.robot.model.existFrame(frame):
            frames = [f.name for f in self.robot.model.frames]
            raise RobotError(f"unknown frame '{frame}' for robot '{self.robot.name}'; frames: {frames}")
        return frame

    def frame_fk(self, frame: str) -> ca.Function:
        """``casadi.Function``: q (n,) -> 4x4 world-from-frame transform."""
        return self.problems.frame_fk(frame)

    def build(self, frame: str, layout: tuple[int, ...], self_row: bool, polish: bool = False) -> IKProblem:
        """The NLP for ``frame`` with ``layout`` row slots per movable body (``IKProblems.build``, cached)."""
        return self.problems.build(frame, layout, self_row, polish)

    # --- learned distances --------------------------------------------------------------------
    def per_body(self, q: np.ndarray, query: _Query) -> np.ndarray:
        """(len(movable), N) learned d_k (m) of the cloud points at q; inf for points beyond eps + margin of
        body k's bounding sphere (found by the KD-tree, so the networks see only the points near the robot)."""
        s = self.settings
        T = self.model.body_frames(q)[0][list(self.movable)]
        centres = np.einsum("kij,kj->ki", T[:, :3, :3], self._centres) + T[:, :3, 3]
        near = query.tree.query_ball_point(centres, self._radii + s.clearance + s.margin)
        out = np.full((len(self.movable), len(query.cloud)), np.inf)
        idx = np.unique(np.concatenate([np.asarray(i, dtype=int) for i in near]))
        if idx.size:
            out[:, idx] = self._fast.body_distances(q, query.cloud[idx])[list(self.movable)]
        return out

    def _select(self, d: np.ndarray, active: list[np.ndarray] | None) -> list[np.ndarray]:
        """Per movable body: the union of ``active`` and the points within eps + margin, nearest first, capped."""
        s = self.settings
        out = []
        for i in range(len(self.movable)):
            near = np.flatnonzero(d[i] < s.clearance + s.margin)
            if active is not None:
                near = np.union1d(near, active[i])
            out.append(near[np.argsort(d[i, near], kind="stable")][: s.max_points_per_body])
        return out

    # --- solving ---------------------------------------------------------------------------------
    def cloud_for(self, pointcloud, scene: Scene | None) -> tuple[np.ndarray, cKDTree | None]:
        """(N, 3) the given cloud, or one sampled once (and cached) from the primitives of ``scene``; its KD-tree."""
        if pointcloud is not None:
            cloud = validate.points(pointcloud, "pointcloud")
            return cloud, cKDTree(cloud) if len(cloud) else None
        if scene is None or not scene.obstacles:
            return np.zeros((0, 3)), None
        cached = self._clouds.get(id(scene))
        if cached is None or cached[0] is not scene:
            cloud = scene.pointcloud(self.settings.cloud_density, seed=self.settings.seed, method="grid")
            cached = (scene, cloud, cKDTree(cloud))
            if len(self._clouds) >= 8:  # the scenes of the last few calls; an old one is sampled again
                self._clouds.pop(next(iter(self._clouds)))
            self._clouds[id(scene)] = cached
        return cached[1], cached[2]

    def residual(self, q: np.ndarray, frame: str, T_goal: np.ndarray) -> tuple[float, float]:
        """Pinocchio's (position m, rotation angle rad) error of ``frame`` at q against T_goal (4, 4)."""
        T = self.robot.frame_pose(q, frame)
        angle = float(np.linalg.norm(pin.log3(T_goal[:3, :3].T @ T[:3, :3])))
        return float(np.linalg.norm(T[:3, 3] - T_goal[:3, 3])), angle

    def solve(self, pose, pointcloud=None, *, scene: Scene | None = None, start=None) -> IKResult:
        """Configurations reaching ``pose`` (Pose or (4, 4)) clear of ``pointcloud`` (N, 3) and/or ``scene``.
        Calls from several threads take turns (one solver's NLPs and caches are not shared state to race on)."""
        with self._lock:
            return self._solve(pose, pointcloud, scene, start)

    def _solve(self, pose, pointcloud, scene: Scene | None, start) -> IKResult:
        """Inputs checked, then the attempt loop, then the solutions remembered and the result built."""
        t_start = time.perf_counter()
        robot = self.robot
        pose = as_pose(pose)
        frame = self.frame_name(pose)
        start = None if start is None else robot.check_q(start, "start", limits=True)
        cloud, tree = self.cloud_for(pointcloud, scene)
        if len(cloud) and self.model is None:
            raise ModelError(f"IK among obstacles needs a learned model for '{robot.name}'; none was found")
        obstacles = scene.obstacles if scene is not None and scene.obstacles else None
        checker = PathChecker(robot, obstacles, None if obstacles else cloud)
        timings = {"project": 0.0, "build": 0.0, "solve": 0.0, "check": 0.0, "verify": 0.0}
        s_min = self.sc.threshold + self.settings.self_margin if self.sc is not None else None
        query = _Query(frame, pose.matrix(), cloud, tree, s_min, timings)
        found, best, attempts, rejected = self._attempts(query, checker, start, t_start)
        self._remember(frame, query.T_goal, found, start)
        timings["total"] = time.perf_counter() - t_start
        return _ik_result(pose, frame, found, best, attempts, rejected, timings)

    def _seeds(self, frame: str, T_goal: np.ndarray, start) -> list[np.ndarray]:
        """The first seeds: the start, then recent solutions for goals nearby (random ones follow)."""
        s = self.settings
        recent = self._recent.setdefault(frame, deque(maxlen=s.recent))
        near = [q for q, p in recent if np.linalg.norm(p - T_goal[:3, 3]) <= s.recent_radius]
        return ([start] if start is not None else []) + near

    def _attempts(self, query: _Query, checker: PathChecker, start, t_start: float):
        """The attempt loop: pose-only first passes from the seeds, then the candidates that fell short of the
        clearance refined with collision rows, nearest to clear first; each result judged exactly.
        Returns (solutions, best residual, attempts, rejected counts by reason)."""
        s, robot = self.settings, self.robot
        seeds = self._seeds(query.frame, query.T_goal, start)
        rng = np.random.default_rng(s.seed)
        rejected: dict[str, int] = {}
        found: list[IKSolution] = []
        best, best_score = (np.inf, np.inf), np.inf
        attempt, pending = 0, []
        while len(found) < s.solutions:
            if attempt and time.perf_counter() - t_start > s.time_limit:
                rejected["time_limit"] = s.seeds - attempt + len(pending)
                break
            if pending and attempt >= min(s.pose_only_first, s.seeds):
                # the candidate nearest to clear first: rows cost far more than the pose-only solves
                cand = pending.pop(int(np.argmin([c.shortfall for c in pending])))
                q, iterations, outcome = self._refine(cand, query)
                which, cand = cand.attempt, None
            elif attempt < s.seeds:
                seed = seeds[attempt] if attempt < len(seeds) else robot.random_configurations(1, rng)[0]
                skip = rejected.get("unprojected", 0) < s.skip_unprojected
                q, iterations, outcome, cand = self._first_pass(seed, start, query, skip, attempt)
                which, attempt = attempt, attempt + 1
            else:
                break
            res = self.residual(q, query.frame, query.T_goal)
            score = res[0] / s.position_tolerance + res[1] / s.orientation_tolerance
            if score < best_score:
                best, best_score = res, score
            if cand is not None:
                pending.append(cand)
                continue
            clearance = np.nan
            if outcome is None:
                outcome, clearance = self._judge(q, res, found, checker, query.timings)
            if outcome is not None:
                rejected[outcome] = rejected.get(outcome, 0) + 1
                continue
            found.append(IKSolution(q, res[0], res[1], clearance, which, iterations))
        return found, best, attempt, rejected

    def _remember(self, frame: str, T_goal: np.ndarray, found: list[IKSolution], start) -> None:
        """Sort the solutions nearest the start (or the first) first, and keep the new ones as seeds for later
        goals nearby (distances the short way round on continuous joints)."""
        s = self.settings
        ref = start if start is not None else (found[0].q if found else None)
        if ref is not None:
            found.sort(key=lambda sol: float(np.linalg.norm(self.robot.wrap(sol.q - ref))))
        recent = self._recent.setdefault(frame, deque(maxlen=s.recent))
        for sol in found:
            if not any(np.linalg.norm(sol.q - r) <= s.distinct for r, _ in recent):
                recent.appendleft((sol.q, T_goal[:3, 3].copy()))

    def _nlp(self, q, q_ref, active, self_row: bool, polish: bool, query: _Query) -> tuple[np.ndarray, int]:
        """One IPOPT solve from q (n,) with the rows of ``active`` (per movable body: point indices)."""
        s, robot, timings = self.settings, self.robot, query.timings
        layout = tuple(_bucket(len(a)) for a in active) if active is not None else ()
        layout = layout if any(layout) else ()
        t0 = time.perf_counter()
        problem = self.build(query.frame, layout, self_row, polish and not layout and not self_row)
        timings["build"] += time.perf_counter() - t0
        points = [query.cloud[a] for a in active] if layout else []
        lbg, ubg = problem.bounds(points, s.clearance, query.s_min)
        t0 = time.perf_counter()
        sol = problem.solver(
            x0=q,
            p=problem.parameters(query.T_goal, q_ref, points),
            lbx=robot.limit_lower,
            ubx=robot.limit_upper,
            lbg=lbg,
            ubg=ubg,
        )
        timings["solve"] += time.perf_counter() - t0
        iterations = int(problem.solver.stats().get("iter_count", 0))
        # a continuous joint's solution comes back within one turn: ``solve`` takes the short way to it
        return robot.wrap(
            np.clip(np.array(sol["x"], dtype=float).ravel(), robot.limit_lower, robot.limit_upper)
        ), iterations

    def _check(self, q: np.ndarray, cand: _Candidate, query: _Query) -> bool:
        """Whether q needs more rows: grows ``cand``'s active set (learned check over the whole cloud) and
        adds the SVM row when q is in self-collision (exact check); sets its shortfall (m)."""
        s, timings = self.settings, query.timings
        t0 = time.perf_counter()
        grow, cand.shortfall = False, 0.0
        if query.tree is not None:
            d = self.per_body(q, query)
            outside = d < s.clearance - 1e-4
            for i, a in enumerate(cand.active):
                outside[i, a] = False
            grow = bool(outside.any())
            if grow:
                cand.shortfall = float(np.max(s.clearance - d[outside]))
                cand.active = self._select(d, cand.active)
        bad_self = query.s_min is not None and not cand.self_row and self.robot.in_self_collision(q)
        cand.self_row = cand.self_row or bad_self
        timings["check"] += time.perf_counter() - t0
        return grow or bad_self

    def _first_pass(
        self, seed: np.ndarray, start: np.ndarray | None, query: _Query, skip: bool, attempt: int
    ) -> tuple[np.ndarray, int, str | None, _Candidate | None]:
        """Project the seed, solve pose-only and check: q, iterations, failure or None, and a candidate for
        ``_refine`` when q reaches the pose but needs rows.

        ``skip``: give up at once when the projection misses the pose (a fresh seed costs a few projection
        steps, rescuing this one an IPOPT solve that succeeds about half the time: measured 8 vs 12 ms median).
        """
        t0 = time.perf_counter()
        q, polish = self.project(seed, query)
        query.timings["project"] += time.perf_counter() - t0
        if skip and not polish:
            return q, 0, "unprojected", None
        q_ref = start if start is not None else seed
        active = None if query.tree is None else [np.zeros(0, dtype=int)] * len(self.movable)
        q, iterations = self._nlp(q, q_ref, active, False, polish, query)
        cand = _Candidate(q, q_ref, active, False, 0.0, attempt, iterations)
        if not self._check(q, cand, query):
            return q, iterations, None, None
        res = self.residual(q, query.frame, query.T_goal)
        if res[0] > self.settings.position_tolerance or res[1] > self.settings.orientation_tolerance:
            return q, iterations, "pose_not_reached", None
        return q, iterations, None, cand

    def _refine(self, cand: _Candidate, query: _Query) -> tuple[np.ndarray, int, str | None]:
        """Solve with the candidate's rows, refreshing them, until nothing outside violates the clearance."""
        q, iterations = cand.q, cand.iterations
        for _ in range(self.settings.refresh):
            q, its = self._nlp(q, cand.q_ref, cand.active, cand.self_row, False, query)
            iterations += its
            if not self._check(q, cand, query):
                return q, iterations, None
        return q, iterations, "learned_collision"

    def project(self, q: np.ndarray, query: _Query) -> tuple[np.ndarray, bool]:
        """Damped least-squares steps (Pinocchio, no obstacles) from q (n,) towards the goal pose, and whether
        they reached it: a seed on the pose leaves IPOPT only the clearance and a polish of a few iterations.
        """
        robot, fid = self.robot, self.robot.model.getFrameId(query.frame)
        model, data = robot.model, robot.data  # the calling thread's own data
        oMdes = pin.SE3(query.T_goal[:3, :3], query.T_goal[:3, 3])
        damping = 1e-6 * np.eye(6)
        s = self.settings
        err = np.full(6, np.inf)
        for _ in range(s.projection_steps + 1):
            pin.computeJointJacobians(model, data, robot.pin_q(q))  # FK and all joint Jacobians in one pass
            iMd = pin.updateFramePlacement(model, data, fid).actInv(oMdes)
            err = pin.log6(iMd).vector
            if np.linalg.norm(err) < 1e-6:
                break
            J = pin.Jlog6(iMd.inverse()) @ pin.getFrameJacobian(model, data, fid, pin.LOCAL)
            # all joints are 1-dof (a continuous joint: one angle), so integrating is adding
            q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + damping, err), robot.limit_lower, robot.limit_upper)
        # reached: within a tenth of the tolerances (the polish does the rest)
        reached = (
            np.linalg.norm(err[:3]) <= 0.1 * s.position_tolerance
            and np.linalg.norm(err[3:]) <= 0.1 * s.orientation_tolerance
        )
        return robot.wrap(q), bool(reached)

    def _judge(self, q, res, found, checker: PathChecker, timings) -> tuple[str | None, float]:
        """(None, exact clearance m) if q is a new solution within tolerance and exactly collision-free,
        else (why not, nan)."""
        s = self.settings
        if res[0] > s.position_tolerance or res[1] > s.orientation_tolerance:
            return "pose_not_reached", np.nan
        if any(np.linalg.norm(self.robot.wrap(q - sol.q)) <= s.distinct for sol in found):
            return "duplicate", np.nan
        t0 = time.perf_counter()
        try:
            if self.robot.in_self_collision(q):
                return "self_collision", np.nan
            clearance = float(checker.clearance(q))
        finally:
            timings["verify"] += time.perf_counter() - t0
        return ("collision", np.nan) if clearance <= 0 else (None, clearance)


def _ik_result(pose, frame, found: list[IKSolution], best, attempts: int, rejected: dict, timings: dict) -> IKResult:
    """The ``IKResult`` of one call: its solutions, or the best residual and the outcomes when there is none."""
    if found:
        first = found[0]
        message = f"{len(found)} solution(s) verified by Pinocchio FK and the exact geometry"
        residual = (first.position_error, first.orientation_error)
    else:
        message = (
            f"no seed of {attempts} gave a verified solution (best residual {best[0] * 1e3:.3g} mm, "
            f"{best[1]:.3g} rad; outcomes {rejected})"
        )
        residual = best
    return IKResult(
        success=bool(found),
        status="success" if found else "ik_failed",
        solutions=[sol.q for sol in found],
        details=list(found),
        best_residual=residual,
        pose=pose,
        frame=frame,
        timings=timings,
        attempts=attempts,
        rejected=rejected,
        message=message,
    )


def _load_model_or_none(robot: Robot) -> CollisionModel | None:
    """The shipped learned model for ``robot``, or None when it has no model folder (pose-only IK, exact checks);
    a model folder that fails to load is an error, never a silent fall-back."""
    if not (models_dir() / robot.name).is_dir():
        return None
    return load_model(robot)


_model_for: Cache[Robot, CollisionModel | None] = Cache(_load_model_or_none, "IK models by robot", maxsize=8)
_solvers: Cache[tuple, IKSolver] = Cache(
    lambda key: IKSolver(*key), "IK solvers by (robot or model, settings)", maxsize=8
)


def forget_solutions() -> None:
    """Every cached IK solver forgets its remembered solutions: the next pose goal is solved as in a fresh process
    (what makes a pose goal's result independent of what this process solved before, e.g. on a Dask worker)."""
    for solver in _solvers.values():
        solver.forget()


def ik(
    robot_or_model: Robot | CollisionModel | str,
    pose,
    pointcloud=None,
    *,
    scene: Scene | None = None,
    start=None,
    settings: IKSettings | None = None,
) -> IKResult:
    """Joint configurations (n,) that put ``pose.frame`` (default the tool) at ``pose`` (Pose or (4, 4)).

    Among ``pointcloud`` (N, 3) m and/or the primitives of ``scene`` (a cloud is sampled from them when no
    cloud is given); ``start`` (n,) rad: seeds first and ranks the solutions. Solvers are cached per
    robot/model and settings, so repeated calls reuse the built NLPs.
    """
    if isinstance(robot_or_model, str):
        robot_or_model = shared_robot(robot_or_model)
    return _solvers((robot_or_model, settings or IKSettings())).solve(pose, pointcloud, scene=scene, start=start)


def format_solutions(result: IKResult, joint_names: list[str] | None = None) -> str:
    """Human-readable lines for the CLI: status, residuals, then one line per solution (rad)."""
    lines = [
        f"status: {result.status}  frame: {result.frame}  attempts: {result.attempts}  "
        f"time: {result.timings.get('total', 0.0) * 1e3:.1f} ms",
        f"residual: {result.best_residual[0] * 1e3:.3f} mm, {result.best_residual[1]:.4f} rad",
    ]
    if not result.success:
        lines.append(result.message)
    if joint_names and result.solutions:
        lines.append("joints: " + " ".join(joint_names))
    for i, sol in enumerate(result.details):
        clearance = "inf" if np.isinf(sol.clearance) else f"{sol.clearance * 1e3:.1f} mm"
        values = " ".join(f"{v:.4f}" for v in sol.q)
        lines.append(
            f"[{i}] {values}  (error {sol.position_error * 1e3:.3f} mm, {sol.orientation_error:.4f} rad; "
            f"clearance {clearance})"
        )
    return "\n".join(lines)
