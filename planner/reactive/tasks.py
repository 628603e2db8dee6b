"""Objective terms of the reactive QP (mink-style tasks): the tool-pose servo and manipulability."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .configuration import ArmConfiguration


class PoseTask:
    """Proportional servo of the tool pose (NEO's ``p_servo``): the twist nu = gain * e, in the tool frame.

    e (6,) = (translation, rotation vector) of T_tool^-1 T_target: m and rad in the tool frame.
    The equality J_e qdot + delta = nu uses J_e, the tool Jacobian in the same frame (Pinocchio LOCAL).
    The rotation error is the rotation vector (log map), not the reference code's roll-pitch-yaw.
    """

    def __init__(self, frame_id: int, gain: float, threshold: float, knee: float = 0.0, max_gain: float = np.inf):
        self.frame_id = frame_id
        self.gain = gain  # 1/s
        self.threshold = threshold  # summed |e| (m + rad) below which the target counts as reached
        self.knee = knee  # summed |e| below which the gain grows as sqrt(knee / |e|) (0: a constant gain)
        self.max_gain = max_gain  # 1/s, cap of the grown gain
        self.target = pin.SE3.Identity()

    def twist(self, error: np.ndarray) -> np.ndarray:
        """(6,) nu = k(|e|) e: k = gain above the knee, gain sqrt(knee / |e|) below it (at most max_gain), |e| the
        summed error. A constant gain closes the last centimetre as exp(-gain t), the slowest part of the motion;
        the square-root law closes the error below the knee in finite time, 2 sqrt(knee) / gain."""
        e = float(np.abs(error).sum())
        k = self.gain
        if 0.0 < e < self.knee:
            k = min(self.gain * np.sqrt(self.knee / e), max(self.max_gain, self.gain))
        return k * error

    def set_target(self, T_world_target: np.ndarray) -> None:
        """Target pose (4, 4), world-from-tool."""
        self.target = pin.SE3(np.asarray(T_world_target, dtype=float))

    def compute_error(self, conf: ArmConfiguration) -> np.ndarray:
        """(6,) pose error in the tool frame: m, rad."""
        T_tool_target = conf.data.oMf[self.frame_id].actInv(self.target)
        return np.concatenate([T_tool_target.translation, pin.log3(T_tool_target.rotation)])

    def compute_jacobian(self, conf: ArmConfiguration) -> np.ndarray:
        """(6, n) tool Jacobian in the tool frame (linear; angular)."""
        return conf.frame_jacobian(self.frame_id, pin.LOCAL)

    def arrived(self, error: np.ndarray) -> bool:
        return bool(np.abs(error).sum() < self.threshold)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (m, 3) arrays (np.cross is slow for small inputs)."""
    return a[:, [1, 2, 0]] * b[:, [2, 0, 1]] - a[:, [2, 0, 1]] * b[:, [1, 2, 0]]


def manipulability_and_gradient(J: np.ndarray) -> tuple[float, np.ndarray]:
    """Yoshikawa manipulability m = sqrt(det(J J^T)) and its gradient J_m = dm/dq (n,), analytic.

    J (6, n) is the world-aligned Jacobian (linear; angular) of the tool point of a serial chain whose
    joints are ordered base to tip. Its q-derivative (the kinematic Hessian) follows from J alone
    (Haviland & Corke 2023): column i differentiated by q_j is (w_j x v_i, w_j x w_i) for j <= i and
    (w_i x v_j, 0) for j > i, with (v_i, w_i) the columns of J (w = 0 for prismatic joints). Then
    dm/dq_j = m tr(B^T H_j) with B = (J J^T)^-1 J; the triple products reduce to prefix/suffix sums, O(n).
    """
    n = J.shape[1]
    A = J @ J.T
    det = np.linalg.det(A)
    if det <= 1e-18:
        return 0.0, np.zeros(n)
    m = float(np.sqrt(det))
    B = np.linalg.solve(A, J)
    v, w, Bv, Bw = J[:3].T, J[3:].T, B[:3].T, B[3:].T  # (n, 3) each
    # j <= i: Bv_i . (w_j x v_i) + Bw_i . (w_j x w_i) = w_j . (v_i x Bv_i + w_i x Bw_i)
    suffix = np.cumsum((_cross(v, Bv) + _cross(w, Bw))[::-1], axis=0)[::-1]
    # j > i: Bv_i . (w_i x v_j) = v_j . (Bv_i x w_i)
    prefix = np.vstack([np.zeros(3), np.cumsum(_cross(Bv, w), axis=0)[:-1]])
    return m, m * ((w * suffix).sum(1) + (v * prefix).sum(1))


class ManipulabilityTask:
    """NEO's linear objective term: c = -weight * J_m, which steers the arm away from singularities."""

    def __init__(self, frame_id: int, weight: float):
        self.frame_id = frame_id
        self.weight = weight

    def compute_gradient(self, conf: ArmConfiguration) -> np.ndarray:
        """(n,) J_m = dm/dq at the tool point, world-aligned Jacobian (1/rad)."""
        return manipulability_and_gradient(conf.frame_jacobian(self.frame_id))[1]
