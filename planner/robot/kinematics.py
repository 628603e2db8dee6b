"""Forward kinematics generated from the Pinocchio model's own data, as CasADi and batched NumPy (torch: ``torchfk``).

Both FKs are built from one ``Chain`` (joint placements, joint types and axes, body frame
placements) read off the Pinocchio model, so they cannot drift apart from it or from each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin

from ..errors import RobotError

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class Chain:
    """A kinematic tree of 1-dof joints and the bodies attached to it.

    Joint j (0-based, Pinocchio joint j + 1) has parent ``parents[j]`` (-1 = world), a fixed
    placement ``T_parent_joint[j]`` (4, 4), a unit ``axes[j]`` (3,), ``revolute[j]`` (else prismatic)
    and reads ``q[q_index[j]]`` (its idx_v: one angle per joint, continuous joints included). Body k sits
    on joint ``body_joint[k]`` (-1 = world) at ``T_joint_body[k]`` (4, 4).
    """

    parents: tuple[int, ...]
    T_parent_joint: np.ndarray
    axes: np.ndarray
    revolute: tuple[bool, ...]
    q_index: tuple[int, ...]
    body_joint: tuple[int, ...]
    T_joint_body: np.ndarray

    @property
    def n(self) -> int:
        return len(self.parents)


def is_continuous(joint) -> bool:
    """Whether a Pinocchio joint model is an unbounded revolute joint (URDF ``continuous``: nq = 2, (cos, sin))."""
    kind = joint.shortname()
    return kind.startswith("JointModelRUB") or kind == "JointModelRevoluteUnboundedUnaligned"


def check_joint(model: pin.Model, j: int, where: str = "") -> None:
    """A ``RobotError`` unless Pinocchio joint j is a 1-dof revolute, prismatic or continuous joint."""
    joint = model.joints[j]
    if joint.nv != 1 or joint.nq != (2 if is_continuous(joint) else 1):
        raise RobotError(
            f"joint '{model.names[j]}'{where} is {joint.shortname()} (nq={joint.nq}, nv={joint.nv}); only 1-dof "
            "revolute, prismatic and continuous joints are supported"
        )


def chain_from_pinocchio(model: pin.Model, body_frames: list[int]) -> Chain:
    """Read the joint tree and the given body frames from a Pinocchio model of 1-dof joints (nv = 1 each). A
    continuous joint (Pinocchio's unbounded revolute, nq = 2: (cos, sin)) is a revolute joint of its angle; every
    joint reads the user's q (nv,) at its ``idx_v``."""
    parents, placements, axes, revolute, q_index = [], [], [], [], []
    at_rest = model.createData()  # the motion subspaces of unaligned joints (Pinocchio exposes no axis for some)
    pin.forwardKinematics(model, at_rest, pin.neutral(model))
    for j in range(1, model.njoints):
        joint = model.joints[j]
        kind = joint.shortname()
        check_joint(model, j)
        if kind.startswith("JointModelR") and kind[-1] in _AXES:
            axis, is_rev = _AXES[kind[-1]], True
        elif kind.startswith("JointModelP") and kind[-1] in _AXES:
            axis, is_rev = _AXES[kind[-1]], False
        elif kind in (
            "JointModelRevoluteUnaligned",
            "JointModelPrismaticUnaligned",
            "JointModelRevoluteUnboundedUnaligned",
        ):
            is_rev = kind.startswith("JointModelR")
            S = np.array(at_rest.joints[j].S, dtype=float).ravel()  # (linear, angular) of the unit joint velocity
            axis = tuple(S[3:] if is_rev else S[:3])
        else:
            raise RobotError(f"joint '{model.names[j]}' has unsupported type {kind}")
        if not 0.999 < np.linalg.norm(axis) < 1.001:
            axis_given = [round(float(a), 6) for a in axis]
            raise RobotError(f"joint '{model.names[j]}' has axis {axis_given}: a joint needs a non-zero axis")
        parents.append(model.parents[j] - 1)
        placements.append(model.jointPlacements[j].homogeneous)
        axes.append(axis)
        revolute.append(is_rev)
        q_index.append(joint.idx_v)
    body_joint = [model.frames[f].parentJoint - 1 for f in body_frames]
    T_joint_body = [model.frames[f].placement.homogeneous for f in body_frames]
    return Chain(
        tuple(parents),
        np.array(placements),
        np.array(axes, dtype=float),
        tuple(revolute),
        tuple(q_index),
        tuple(body_joint),
        np.array(T_joint_body),
    )


def _motion_casadi(axis: np.ndarray, revolute: bool, qj: ca.SX) -> ca.SX:
    """4x4 transform of a 1-dof joint at position qj."""
    T = ca.SX.eye(4)
    a = ca.DM(axis)
    if revolute:
        K = ca.skew(a)
        T[:3, :3] = ca.DM.eye(3) + ca.sin(qj) * K + (1 - ca.cos(qj)) * (K @ K)
    else:
        T[:3, 3] = a * qj
    return T


def _world_joint_transforms(chain: Chain, q: ca.SX) -> list[ca.SX]:
    """4x4 world-from-joint transform of every joint at q, parents before children."""
    T_world_joint: list[ca.SX] = []
    for j in range(chain.n):
        T_parent = ca.SX.eye(4) if chain.parents[j] < 0 else T_world_joint[chain.parents[j]]
        motion = _motion_casadi(chain.axes[j], chain.revolute[j], q[chain.q_index[j]])
        T_world_joint.append(T_parent @ ca.DM(chain.T_parent_joint[j]) @ motion)
    return T_world_joint


def fk_casadi(chain: Chain, name: str = "fk") -> ca.Function:
    """``casadi.Function`` named ``name``: q (n,) -> one 4x4 world-from-body transform per body."""
    q = ca.SX.sym("q", chain.n)
    T_world_joint = _world_joint_transforms(chain, q)
    outputs = []
    for k, j in enumerate(chain.body_joint):
        T_joint = ca.SX.eye(4) if j < 0 else T_world_joint[j]
        outputs.append(ca.simplify(T_joint @ ca.DM(chain.T_joint_body[k])))
    names = [f"T_world_body{k}" for k in range(len(outputs))]
    return ca.Function(name, [q], outputs, ["q"], names)


def joints_casadi(chain: Chain, name: str = "joints") -> ca.Function:
    """``casadi.Function`` named ``name``: q (n,) -> (world joint axes (3, n), world joint origins (3, n))."""
    q = ca.SX.sym("q", chain.n)
    T_world_joint = _world_joint_transforms(chain, q)
    axes = ca.horzcat(*[T[:3, :3] @ ca.DM(chain.axes[j]) for j, T in enumerate(T_world_joint)])
    origins = ca.horzcat(*[T[:3, 3] for T in T_world_joint])
    return ca.Function(name, [q], [ca.simplify(axes), ca.simplify(origins)], ["q"], ["axes", "origins"])


def _skew(axes: np.ndarray) -> np.ndarray:
    """(n, 3, 3) cross-product matrices of (n, 3) axes."""
    K = np.zeros((len(axes), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
    return K - K.transpose(0, 2, 1)


def batch_kinematics(chain: Chain, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-from-body transforms (B, K, 4, 4), world joint axes (B, n, 3) and joint origins (B, n, 3) at
    configurations Q (B, n), float64 NumPy: one batched pass per joint, where a Pinocchio call per
    configuration costs 3.5x as much at B = 50 (measured), the trajectory optimiser's every evaluation."""
    Q = np.asarray(Q, dtype=np.float64).reshape(-1, chain.n)
    B, eye = len(Q), np.eye(4)
    K = _skew(chain.axes)
    T_world_joint: list[np.ndarray] = []
    for j in range(chain.n):
        qj = Q[:, chain.q_index[j], None, None]
        motion = np.broadcast_to(eye, (B, 4, 4)).copy()
        if chain.revolute[j]:
            motion[:, :3, :3] += np.sin(qj) * K[j] + (1.0 - np.cos(qj)) * (K[j] @ K[j])
        else:
            motion[:, :3, 3] = chain.axes[j] * qj[:, :, 0]
        parent = eye if chain.parents[j] < 0 else T_world_joint[chain.parents[j]]
        T_world_joint.append(parent @ chain.T_parent_joint[j] @ motion)
    world = np.broadcast_to(eye, (B, 4, 4))
    poses = np.stack(
        [(world if j < 0 else T_world_joint[j]) @ chain.T_joint_body[k] for k, j in enumerate(chain.body_joint)], 1
    )
    joints = np.stack(T_world_joint, axis=1)  # (B, n, 4, 4)
    return poses, np.einsum("bnij,nj->bni", joints[..., :3, :3], chain.axes), joints[..., :3, 3]


def point_jacobian(
    g: np.ndarray,
    P: np.ndarray,
    axes: np.ndarray,
    origins: np.ndarray,
    revolute,
    moves: np.ndarray,
    slot: np.ndarray | None = None,
) -> np.ndarray:
    """dd/dq (m, n) of distances d between a robot body and fixed world points P (m, 3), from the world
    gradient g (m, 3) of each d in its point: the one chain rule of the learned rows and the model.

    Joint j (world axis w_j through o_j) moves a body point y at w_j x (y - o_j) (revolute) or w_j
    (prismatic); moving the body by that equals moving the point the other way, so dd/dq_j =
    -g . (w_j x (p - o_j)) = (w_j x o_j) . g - w_j . (p x g), or -w_j . g. ``axes`` and ``origins``: (n, 3)
    for one configuration, (m, n, 3) one per point, or with ``slot`` (m,) (U, n, 3) per location and each point's
    location (w_j x o_j then made once per location, not per point); ``revolute`` (n,) bool; ``moves`` (n,) or
    (m, n): whether joint j moves the point's body (zero columns where it does not)."""
    w_x_o = _cross(axes, origins)
    if axes.ndim == 2:  # one configuration for every point: matrix products
        rot, trans = g @ w_x_o.T - _cross(P, g) @ axes.T, -(g @ axes.T)
    else:
        if slot is not None:
            w_x_o, axes = w_x_o[slot], axes[slot]
        rot = np.einsum("mnj,mj->mn", w_x_o, g) - np.einsum("mnj,mj->mn", axes, _cross(P, g))
        trans = -np.einsum("mnj,mj->mn", axes, g)
    return np.where(np.asarray(revolute, bool), rot, trans) * moves


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (3) of broadcasting arrays: ``np.cross`` without its axis bookkeeping (1.5x)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)
