"""Per-pose IK baseline: optimise joint angles so the robot's segments point where the human's do.

Used as the reference the learned retargeter is compared against (accuracy: what the joint
limits allow; speed: what a per-frame optimiser costs). Same objective as the learned model's
direction term: mean (1 - cos) over the arm, torso and head segments. Joints are parametrised
as mid + half·tanh(u), so every iterate is inside the limits.
"""

from __future__ import annotations

import numpy as np
import torch

from echo_model.retarget.semantics import human_segment_directions, robot_segment_directions
from echo_model.robots.urdf import RobotModel


def ik_directions(robot: RobotModel, local: np.ndarray, iters: int = 100, lr: float = 0.1,
                  init: np.ndarray | None = None, chunk: int = 4096) -> np.ndarray:
    """(N, 22, 3) body-frame humans → (N, J) joint positions (independent per pose, batched)."""
    local = np.asarray(local, np.float32)
    if len(local) > chunk:
        parts = [ik_directions(robot, local[i:i + chunk], iters, lr, None if init is None else init[i:i + chunk], chunk)
                 for i in range(0, len(local), chunk)]
        return np.concatenate(parts)
    target = torch.as_tensor(human_segment_directions(local))
    lo = torch.as_tensor(robot.lower, dtype=torch.float32)
    hi = torch.as_tensor(robot.upper, dtype=torch.float32)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    n = target.shape[0]
    if init is None:
        u0 = torch.zeros(n, robot.num_joints)
    else:
        u0 = torch.atanh(((torch.as_tensor(init, dtype=torch.float32) - mid) / half).clamp(-0.999, 0.999))
    u = u0.clone().requires_grad_(True)
    opt = torch.optim.Adam([u], lr=lr)
    for _ in range(iters):
        q = mid + half * torch.tanh(u)
        dirs = robot_segment_directions(robot, q)
        loss = (1.0 - (dirs * target).sum(-1)).mean(-1).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        return (mid + half * torch.tanh(u)).numpy()
