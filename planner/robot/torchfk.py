"""Batched forward kinematics in torch (``Robot.fk_torch``), from the same ``Chain`` as the CasADi and NumPy FK;
a module of its own so that planning, which needs no torch, never imports it."""

from __future__ import annotations

import torch

from .kinematics import Chain


class TorchFK(torch.nn.Module):
    """Batched FK: q (B, n) -> (B, K, 4, 4) world-from-body transforms, in q's dtype and device."""

    def __init__(self, chain: Chain):
        super().__init__()
        self.chain = chain
        self.register_buffer("T_parent_joint", torch.as_tensor(chain.T_parent_joint))
        self.register_buffer("axes", torch.as_tensor(chain.axes))
        self.register_buffer("T_joint_body", torch.as_tensor(chain.T_joint_body))

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        chain = self.chain
        B = q.shape[0]
        dtype, device = q.dtype, q.device
        eye = torch.eye(4, dtype=dtype, device=device).expand(B, 4, 4)
        axes = self.axes.to(dtype)
        K = torch.zeros(chain.n, 3, 3, dtype=dtype, device=device)
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
        K = K - K.transpose(1, 2)
        T_world_joint: list[torch.Tensor] = []
        for j in range(chain.n):
            qj = q[:, chain.q_index[j]].view(B, 1, 1)
            motion = eye.clone()
            if chain.revolute[j]:
                motion[:, :3, :3] = eye[:, :3, :3] + torch.sin(qj) * K[j] + (1 - torch.cos(qj)) * (K[j] @ K[j])
            else:
                motion[:, :3, 3] = axes[j] * qj.view(B, 1)
            parent = eye if chain.parents[j] < 0 else T_world_joint[chain.parents[j]]
            T_world_joint.append(parent @ self.T_parent_joint[j].to(dtype) @ motion)
        T_joint_body = self.T_joint_body.to(dtype)
        poses = [(eye if j < 0 else T_world_joint[j]) @ T_joint_body[k] for k, j in enumerate(chain.body_joint)]
        return torch.stack(poses, dim=1)
