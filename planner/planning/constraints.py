"""Task constraints along the whole path: ``Orientation`` (carry upright), ``PositionBox`` (the tool point in a
box), ``Custom`` (any ``casadi.Function`` of q), and ``Line`` (a straight tool move; ``solve_cartesian``).

Each is a g(q) within [lower, upper], used three ways (DESIGN §8):
- in the trajectory optimiser, rows g(q(tau)) within a tightened band at every waypoint, midpoint and repair
  location (``rows``; CasADi from the symbolic FK, so IPOPT has their exact Jacobian);
- in the seed: a path is projected onto the band state by state (``project_path``);
- in the verification, along the executed curve: a value v(q) (an angle, a point, g itself) with a Lipschitz
  bound |v(q + dq) - v(q)| <= w . |dq| per joint, so conservative advancement certifies every point between
  samples, not only the samples (``check_path``). A revolute joint turns every vector downstream by at most its
  own angle (w = 1 rad/rad); it moves the tool point by at most its lever (m/rad, ``tool_levers``). ``Custom``
  takes its bound from the user, or estimates it and says the check is then sampled, not certified.

Writing a ``Custom``: ``fk = robot.tool_fk_casadi`` maps q (n,) to the 4x4 world-from-tool transform as CasADi
expressions; for instance the tool height above 0.3 m::

    q = casadi.SX.sym("q", robot.n)
    height = casadi.Function("height", [q], [robot.tool_fk_casadi(q)[2, 3]])
    levers = planner.constraints.tool_levers(robot)
    planner.constraints.Custom(height, lower=[0.3], upper=[np.inf], lipschitz_bound=levers)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .. import validate
from ..errors import InputError

ROW_SHARE = 0.7  # of a tolerance: the optimiser's rows ask for this much of it, the rest is the certificate's room
# between constraint locations (a waypoint step turns the tool by up to ~0.2 rad; the rows at midpoints and the
# repair catch what remains)


def tool_levers(robot) -> np.ndarray:
    """(n,) m/rad: for each joint, an upper bound on how far the tool point moves per radian of it (the distance
    from its axis to the tool point, by the triangle inequality along the chain); 1 m/m for a prismatic joint."""
    from ..robot.kinematics import chain_from_pinocchio

    chain = chain_from_pinocchio(robot.model, [robot.tool_frame_id])
    lever = np.zeros(chain.n)
    reach = float(np.linalg.norm(chain.T_joint_body[0][:3, 3]))
    j = chain.body_joint[0]
    while j >= 0:
        lever[j] = reach
        reach += float(np.linalg.norm(chain.T_parent_joint[j][:3, 3]))
        j = chain.parents[j]
    return np.where(np.array(chain.revolute), lever, 1.0)


def tool_poses(robot, Q) -> np.ndarray:
    """(B, 4, 4) world-from-tool at each configuration of Q (B, n): the symbolic FK in one CasADi call over the
    columns (3 us a configuration, against 11 us for Pinocchio's FK one call at a time)."""
    Q = np.atleast_2d(np.asarray(Q, float))
    return np.asarray(robot.tool_fk_casadi(Q.T)).reshape(4, len(Q), 4).transpose(1, 0, 2)


def _turns(robot) -> np.ndarray:
    """(n,) rad/rad: how far a joint turns any vector downstream (1 revolute, 0 prismatic)."""
    return np.array(robot.chain.revolute, dtype=float)


def _unit(v, name: str) -> np.ndarray:
    v = validate.finite_array(v, name, (3,))
    norm = float(np.linalg.norm(v))
    if norm < 1e-9:
        raise InputError(f"{name} must be a non-zero 3-vector; got {v.tolist()}")
    return v / norm


@dataclass(frozen=True, eq=False)
class Orientation:
    """The tool axis ``tool_axis`` (tool frame) within ``tolerance`` rad of ``world_axis`` along the whole path:
    ``Orientation((0, 0, 1), (0, 0, 1), np.radians(10))`` keeps a cup held along tool z upright."""

    tool_axis: tuple = (0.0, 0.0, 1.0)
    world_axis: tuple = (0.0, 0.0, 1.0)
    tolerance: float = np.radians(10.0)
    name: str = "orientation"

    def __post_init__(self):
        object.__setattr__(self, "tool_axis", _unit(self.tool_axis, "Orientation.tool_axis"))
        object.__setattr__(self, "world_axis", _unit(self.world_axis, "Orientation.world_axis"))
        _tolerance(self.tolerance, "Orientation.tolerance", "rad", upper=np.pi)

    def rows(self, robot) -> tuple[ca.Function, np.ndarray, np.ndarray]:
        q = ca.SX.sym("q", robot.n)
        R = robot.tool_fk_casadi(q)[:3, :3]
        g = ca.dot(ca.mtimes(R, ca.DM(self.tool_axis)), ca.DM(self.world_axis))
        # no upper bound: cos <= 1 always holds, and a bound at 1 sits where the row's gradient vanishes (an upright
        # seed), which cost IPOPT 3-4x the iterations of the same carry unconstrained (measured)
        return ca.Function(self.name, [q], [g]), np.array([np.cos(ROW_SHARE * self.tolerance)]), np.array([np.inf])

    def value(self, robot, q) -> np.ndarray:
        return self.values(robot, np.asarray(q, float)[None])[0]

    def values(self, robot, Q) -> np.ndarray:
        """(B, 1) rad: the angle between the tool axis and the world axis at each configuration of Q (B, n)."""
        axis = tool_poses(robot, Q)[:, :3, :3] @ self.tool_axis
        cross = np.linalg.norm(np.cross(axis, self.world_axis), axis=1)
        return np.arctan2(cross, axis @ self.world_axis)[:, None]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-np.inf]), np.array([self.tolerance])

    def lipschitz(self, robot) -> np.ndarray:
        return _turns(robot)[None]

    def describe(self) -> str:
        tool, world = self.tool_axis.round(3).tolist(), self.world_axis.round(3).tolist()
        return f"{self.name} (tool {tool} within {np.degrees(self.tolerance):.1f} deg of world {world})"


@dataclass(frozen=True, eq=False)
class PositionBox:
    """The tool point within the axis-aligned box [lower, upper] (m, base frame) along the whole path."""

    lower: tuple
    upper: tuple
    name: str = "position_box"

    def __post_init__(self):
        lower = validate.finite_array(self.lower, "PositionBox.lower", (3,))
        upper = validate.finite_array(self.upper, "PositionBox.upper", (3,))
        if np.any(upper <= lower):
            raise InputError(
                f"PositionBox.upper must exceed lower on every axis; got {lower.tolist()}, {upper.tolist()}"
            )
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    def rows(self, robot) -> tuple[ca.Function, np.ndarray, np.ndarray]:
        q = ca.SX.sym("q", robot.n)
        room = np.minimum(0.005, 0.5 * (1 - ROW_SHARE) * (self.upper - self.lower))
        fn = ca.Function(self.name, [q], [robot.tool_fk_casadi(q)[:3, 3]])
        return fn, self.lower + room, self.upper - room

    def value(self, robot, q) -> np.ndarray:
        return self.values(robot, np.asarray(q, float)[None])[0]

    def values(self, robot, Q) -> np.ndarray:
        """(B, 3) m: the tool point at each configuration of Q (B, n)."""
        return tool_poses(robot, Q)[:, :3, 3]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.lower, self.upper

    def lipschitz(self, robot) -> np.ndarray:
        return np.tile(tool_levers(robot), (3, 1))

    def describe(self) -> str:
        return f"{self.name} (tool point in {self.lower.round(3).tolist()} .. {self.upper.round(3).tolist()} m)"


@dataclass(frozen=True, eq=False)
class Custom:
    """g(q) = ``fn(q)`` within [lower, upper], ``fn`` a ``casadi.Function`` of q (n,) returning (m,).

    ``lipschitz``: |g_i(q + dq) - g_i(q)| <= lipschitz_i . |dq| (per joint (n,), per row and joint (m, n), or
    one number per rad of any joint), which makes the verification a certificate; None estimates it from the
    Jacobian along the path (twice its largest entries), and the check is then sampled, not certified."""

    fn: ca.Function
    lower: tuple
    upper: tuple
    lipschitz_bound: object = None
    name: str = "custom"
    _m: int = field(default=0, init=False, repr=False)

    def __post_init__(self):
        if not isinstance(self.fn, ca.Function):
            raise InputError(f"Custom.fn must be a casadi.Function of q (n,); got {type(self.fn).__name__}")
        if self.fn.n_in() != 1 or self.fn.size2_in(0) != 1 or self.fn.n_out() < 1 or self.fn.size2_out(0) != 1:
            raise InputError(
                f"Custom.fn must take one column q (n, 1) and return one column (m, 1); got inputs "
                f"{[self.fn.size_in(i) for i in range(self.fn.n_in())]}, outputs "
                f"{[self.fn.size_out(i) for i in range(self.fn.n_out())]}"
            )
        m = self.fn.size1_out(0)
        lower = np.broadcast_to(np.asarray(self.lower, float), (m,)).copy()
        upper = np.broadcast_to(np.asarray(self.upper, float), (m,)).copy()
        if np.any(np.isnan(lower)) or np.any(np.isnan(upper)) or np.any(upper < lower):
            raise InputError(
                f"Custom bounds must be numbers with lower <= upper for its {m} rows; got {lower}, {upper}"
            )
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        object.__setattr__(self, "_m", m)

    def _check(self, robot) -> None:
        if self.fn.size1_in(0) != robot.n:
            raise InputError(f"Custom.fn takes q of size {self.fn.size1_in(0)}; the robot has n = {robot.n} joints")

    def rows(self, robot) -> tuple[ca.Function, np.ndarray, np.ndarray]:
        self._check(robot)
        q = ca.MX.sym("q", robot.n)
        return ca.Function(self.name, [q], [self.fn(q)]), self.lower, self.upper

    def value(self, robot, q) -> np.ndarray:
        return np.asarray(self.fn(np.asarray(q, float))).ravel()

    def values(self, robot, Q) -> np.ndarray:
        """(B, m): ``fn`` at each configuration of Q (B, n), in one call (CasADi maps it over the columns)."""
        Q = np.atleast_2d(np.asarray(Q, float))
        return np.asarray(self.fn(Q.T)).reshape(self._m, len(Q)).T

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.lower, self.upper

    def lipschitz(self, robot, path: np.ndarray | None = None) -> np.ndarray | None:
        """(m, n) bound, or None when it must be estimated along ``path``."""
        self._check(robot)
        if self.lipschitz_bound is None:
            return None
        w = np.asarray(self.lipschitz_bound, float)
        if w.ndim == 0:
            w = np.full(robot.n, float(w))
        w = np.broadcast_to(w, (self._m, robot.n)) if w.ndim == 1 else w
        if w.shape != (self._m, robot.n) or np.any(~np.isfinite(w)) or np.any(w < 0):
            raise InputError(
                f"Custom.lipschitz_bound must be >= 0 and shaped (), ({robot.n},) or ({self._m}, {robot.n})"
            )
        return w

    def describe(self) -> str:
        return f"{self.name} ({self.fn.name()} within {self.lower.tolist()} .. {self.upper.tolist()})"


@dataclass(frozen=True, eq=False)
class Line:
    """The tool point within ``position_tolerance`` m of the line through ``origin`` along ``direction`` and the
    tool's rotation within ``angle_tolerance`` rad of ``rotation``: a straight move (verification only; the
    Cartesian planner keeps it by construction)."""

    origin: np.ndarray
    direction: np.ndarray
    rotation: np.ndarray
    position_tolerance: float = 1e-3
    angle_tolerance: float = np.radians(1.0)
    name: str = "line"

    def value(self, robot, q) -> np.ndarray:
        return self.values(robot, np.asarray(q, float)[None])[0]

    def values(self, robot, Q) -> np.ndarray:
        """(B, 2): the tool point's distance from the line (m) and the tool's rotation from ``rotation`` (rad) at each
        configuration of Q (B, n)."""
        T = tool_poses(robot, Q)
        off = T[:, :3, 3] - self.origin
        across = off - (off @ self.direction)[:, None] * self.direction
        trace = np.einsum("ij,bij->b", self.rotation, T[:, :3, :3])  # trace(rotation^T R)
        angle = np.arccos(np.clip(0.5 * (trace - 1.0), -1.0, 1.0))
        return np.stack([np.linalg.norm(across, axis=1), angle], axis=1)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-np.inf, -np.inf]), np.array([self.position_tolerance, self.angle_tolerance])

    def lipschitz(self, robot) -> np.ndarray:
        return np.vstack([tool_levers(robot), _turns(robot)])

    def describe(self) -> str:
        mm, deg = self.position_tolerance * 1e3, np.degrees(self.angle_tolerance)
        return f"{self.name} (within {mm:.1f} mm and {deg:.1f} deg)"


def _tolerance(value, name: str, unit: str, upper: float = np.inf) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not (0 <= value <= upper):
        raise InputError(f"{name} must be a number in [0, {upper:g}] {unit}; got {value!r}")


def as_constraints(value) -> tuple:
    """``value`` (None, one constraint or a sequence of them) as a tuple; anything else an ``InputError``."""
    kinds = (Orientation, PositionBox, Custom, Line)
    if value is None:
        return ()
    if not isinstance(value, (*kinds, list, tuple)):
        raise InputError(
            f"constraints must be a planner.constraints object, a list of them or None; got {type(value).__name__}"
        )
    items = (value,) if isinstance(value, kinds) else tuple(value)
    bad = [type(c).__name__ for c in items if not isinstance(c, kinds)]
    if bad:
        raise InputError(f"constraints must be planner.constraints.Orientation, PositionBox or Custom; got {bad}")
    return items


@dataclass
class ConstraintCheck:
    ok: bool
    worst: dict  # constraint name -> the largest value of each row at the samples (rad, m, the fn's units)
    reason: str = ""
    position: float | None = None  # where it fails, in waypoint units of the checked polyline
    certified: bool = True  # False when a Custom's bound was estimated (sampled, not certified)
    checks: int = 0


def check_path(robot, constraints, path: np.ndarray, joint_bounds: np.ndarray | None = None) -> ConstraintCheck:
    """Whether every constraint holds everywhere on the polyline ``path`` (M, n), and on any curve that strays at
    most ``joint_bounds`` (M - 1, n) rad per joint from its chords: conservative advancement on each value with
    its Lipschitz bound (module docstring). ``worst``: each constraint's largest values at the samples it checked."""
    path = np.asarray(path, float)
    out = ConstraintCheck(True, {})
    if not constraints:
        return out
    for c in constraints:
        W = c.lipschitz(robot)
        if W is None:  # a Custom without a bound: twice the largest Jacobian entries along the path
            q = ca.MX.sym("q", robot.n)
            J = ca.Function("J", [q], [ca.jacobian(c.fn(q), q)])
            W = 2.0 * np.max([np.abs(np.asarray(J(p))) for p in path], axis=0)
            out.certified = False
        if not _certify(robot, c, path, W, joint_bounds, out):
            return out
    return out


CERTIFY_SAMPLES = 200_000  # samples of one constraint along one path, at most: beyond, it is too close to certify


def _certify(robot, c, path: np.ndarray, W: np.ndarray, joint_bounds, out: ConstraintCheck) -> bool:
    """``check_path`` for one constraint, every segment at once. An interval [a, b] of a segment whose value changes by
    at most L per unit of s holds when room(a) + room(b) > L (b - a), room being the distance to the nearer bound
    (less the curve's allowance): the value cannot climb from both ends to a bound in between. Intervals that do not
    hold yet are split where the rooms say, and all their new samples are valued in one batch per round."""
    lower, upper = c.bounds()
    single = len(path) == 1
    starts, steps = (path, np.zeros_like(path)) if single else (path[:-1], np.diff(path, axis=0))
    L = np.abs(steps) @ W.T  # (S, m): each row's change bound over each whole segment
    extra = np.zeros_like(L) if joint_bounds is None or single else np.asarray(joint_bounds) @ W.T
    worst = np.full(len(lower), -np.inf)

    def valued(seg: np.ndarray, s: np.ndarray) -> np.ndarray | None:
        """The values at s along the segments ``seg``, or None with ``out`` failed at the first sample off its band."""
        nonlocal worst
        v = c.values(robot, starts[seg] + s[:, None] * steps[seg])
        out.checks += len(s)
        worst = np.maximum(worst, v.max(axis=0))
        bad = np.flatnonzero((room(v, seg) <= 0).any(axis=1))
        if not len(bad):
            return v
        k = bad[np.argmin(seg[bad] + s[bad])]
        i = int(np.argmin(room(v[k : k + 1], seg[k : k + 1])[0]))
        out.ok, out.position = False, float(seg[k] + s[k])
        out.reason = f"{c.describe()} violated on segment {seg[k]} at s={s[k]:.3f}: value {v[k, i]:.5g}"
        out.worst[c.name] = worst.tolist()
        return None

    def room(v: np.ndarray, seg: np.ndarray) -> np.ndarray:
        return np.minimum(upper - v, v - lower) - extra[seg]

    ends = valued(np.r_[np.arange(len(starts)), len(starts) - 1], np.r_[np.zeros(len(starts)), 1.0])
    if ends is None:
        return False
    seg = np.arange(len(starts))
    sa, sb = np.zeros(len(seg)), np.ones(len(seg))
    va, vb = ends[:-1], ends[1:]  # a single configuration: its value at both ends of its one zero-length segment
    while len(seg):
        both = room(va, seg) + room(vb, seg)
        need = L[seg] * (sb - sa)[:, None]
        open_ = ~(both > need).all(axis=1)
        seg, sa, sb, va, vb, both, need = (x[open_] for x in (seg, sa, sb, va, vb, both, need))
        if not len(seg):
            break
        if out.checks > CERTIFY_SAMPLES or np.any(sb - sa < 1e-7):
            k = int(np.argmin(sb - sa))
            out.ok, out.position = False, float(seg[k] + sa[k])
            out.reason = f"{c.describe()} too close to its bound to certify segment {seg[k]}"
            out.worst[c.name] = worst.tolist()
            return False
        pieces = np.clip(np.ceil(2.0 * np.max(need / np.maximum(both, 1e-300), axis=1)), 2, 64).astype(int)
        owner = np.repeat(np.arange(len(seg)), pieces - 1)  # the open interval each new interior sample splits
        k = np.arange(len(owner)) - np.repeat(np.cumsum(pieces - 1) - (pieces - 1), pieces - 1) + 1
        s_new = sa[owner] + (sb - sa)[owner] * k / pieces[owner]
        v_new = valued(seg[owner], s_new)
        if v_new is None:
            return False
        # the new intervals: each open one's samples in order, from its a end through the interior to its b end
        first = np.cumsum(pieces) - pieces  # where each open interval's pieces begin among the new intervals
        s_left = np.empty(pieces.sum())
        v_left = np.empty((pieces.sum(), va.shape[1]))
        s_left[first], v_left[first] = sa, va
        inner = np.setdiff1d(np.arange(pieces.sum()), first)
        s_left[inner], v_left[inner] = s_new, v_new
        s_right = np.empty_like(s_left)
        v_right = np.empty_like(v_left)
        last = first + pieces - 1
        s_right[last], v_right[last] = sb, vb
        s_right[inner - 1], v_right[inner - 1] = s_new, v_new
        seg = np.repeat(seg, pieces)
        sa, sb, va, vb = s_left, s_right, v_left, v_right
    out.worst[c.name] = worst.tolist()
    return True


def task_function(robot, constraints) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """All the constraints' rows as one Function q (n,) -> g (m,) with its bands (lower, upper): what the optimiser
    asks at each location, the projection moves states into and a constrained seed's states keep."""
    q = ca.MX.sym("q", robot.n)
    parts = [c.rows(robot) for c in constraints]
    fn = ca.Function("task", [q], [ca.vertcat(*[f(q) for f, _, _ in parts])])
    return fn, np.concatenate([lo for _, lo, _ in parts]), np.concatenate([up for _, _, up in parts])


def project_path(robot, constraints, path: np.ndarray, max_step: float = 0.05) -> np.ndarray | None:
    """The path (M, n) densified to ``max_step`` rad and each state moved onto the constraints' rows (least-norm
    Gauss-Newton steps from the previous projected state plus the path's own step); None if a state cannot be
    brought inside (the seed then starts infeasible and the optimiser's rows pull it in)."""
    if not constraints:
        return path
    fn, lower, upper = task_function(robot, constraints)
    q = ca.MX.sym("q", robot.n)
    g = fn(q)
    fg = ca.Function("g", [q], [g, ca.jacobian(g, q)])
    steps = np.maximum(1, np.ceil(np.max(np.abs(np.diff(path, axis=0)), axis=1) / max_step)).astype(int)
    dense = [path[0]]
    for a, b, k in zip(path[:-1], path[1:], steps):
        dense += [a + (b - a) * (i / k) for i in range(1, k + 1)]
    out = [dense[0]]
    for i in range(1, len(dense)):
        x = out[-1] + (dense[i] - dense[i - 1])
        if i == len(dense) - 1:
            x = dense[-1]  # the goal stays the goal
        else:
            for _ in range(20):
                value, J = fg(x)
                value, J = np.asarray(value).ravel(), np.asarray(J)
                miss = value - np.clip(value, lower, upper)
                if np.all(np.abs(miss) < 1e-9):
                    break
                x = np.clip(x - np.linalg.lstsq(J, miss * 1.05, rcond=None)[0], robot.limit_lower, robot.limit_upper)
            else:
                return None
        out.append(x)
    return np.array(out)
