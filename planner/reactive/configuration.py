"""``ArmConfiguration``: the kinematics of one robot at one configuration, computed once per control step."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..robot.arm import Robot


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3, 3) cross-product matrices of vectors (..., 3): skew(a) @ b = a x b."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


class ArmConfiguration:
    """Frame poses and Jacobians at ``q`` (like mink's ``Configuration``), on a private ``pin.Data``.

    The private data keeps the controller from disturbing (or being disturbed by) other users of
    ``robot.data``. ``update(q)`` runs forward kinematics and the joint Jacobians once; frame
    Jacobians are read from them on demand and cached until the next update.
    """

    def __init__(self, robot: Robot, q: np.ndarray | None = None):
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.moving = np.array([j >= 0 for j in robot.chain.body_joint])  # (K,) bodies whose pose depends on q
        self._jacobians: dict[tuple[int, pin.ReferenceFrame], np.ndarray] = {}
        self.update(0.5 * (robot.lower + robot.upper) if q is None else q)

    def update(self, q: np.ndarray) -> None:
        """Recompute everything at q (n,) rad; q is trusted (validated by the caller)."""
        self.q = np.array(q, dtype=float)
        pin.computeJointJacobians(self.model, self.data, self.robot.pin_q(self.q))
        pin.updateFramePlacements(self.model, self.data)
        self.body_poses = np.array([self.data.oMf[b.frame_id].homogeneous for b in self.robot.bodies_info])
        self._jacobians.clear()

    def frame_pose(self, frame_id: int) -> np.ndarray:
        """(4, 4) world-from-frame transform."""
        return self.data.oMf[frame_id].homogeneous

    def frame_jacobian(self, frame_id: int, reference: pin.ReferenceFrame = pin.LOCAL_WORLD_ALIGNED) -> np.ndarray:
        """(6, n) frame Jacobian (linear; angular), in ``reference`` (LOCAL: the frame's own axes)."""
        key = (frame_id, reference)
        if key not in self._jacobians:
            self._jacobians[key] = pin.getFrameJacobian(self.model, self.data, frame_id, reference)
        return self._jacobians[key]

    def point_jacobians(self, bodies: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(m, 3, n) translational Jacobians, in the base frame, of world points (m, 3) fixed to ``bodies`` (m,).

        A point p on body k moves at v_k + w_k x (p - t_k): J_p = J_v - skew(p - t_k) J_w, with J_v, J_w
        the body frame's LOCAL_WORLD_ALIGNED Jacobian at its origin t_k.
        """
        J = np.array([self.frame_jacobian(self.robot.bodies_info[k].frame_id) for k in bodies])  # (m, 6, n)
        r = points - self.body_poses[bodies, :3, 3]
        return J[:, :3] - skew(r) @ J[:, 3:]
