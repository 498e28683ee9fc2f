"""Runtime retargeting: world-frame human poses → robot joint positions inside the limits."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from echo_model.retarget import checkpoint as ckpt
from echo_model.retarget.model import SharedSpace
from echo_model.retarget.semantics import canonical_joints, to_body_frame
from echo_model.robots.registry import get_robot
from echo_model.robots.urdf import RobotModel

log = logging.getLogger("echo_model.retarget.retargeter")


@dataclass
class RetargetResult:
    positions: np.ndarray  # (N, J) float32, rad / m, inside [lower, upper]
    clamped: int  # how many values were moved onto a limit


def _inside_float32(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float32 bounds rounded *inwards*, so clamped float32 outputs satisfy the float64 URDF limits."""
    lo = np.asarray(lower, np.float64).astype(np.float32)
    hi = np.asarray(upper, np.float64).astype(np.float32)
    lo = np.where(lo < lower, np.nextafter(lo, np.float32(np.inf)), lo).astype(np.float32)
    hi = np.where(hi > upper, np.nextafter(hi, np.float32(-np.inf)), hi).astype(np.float32)
    return lo, hi


class Retargeter:
    """Human encoder + one robot's decoder of a trained shared space, plus limit clamping."""

    def __init__(self, model: SharedSpace, robot: RobotModel, device: str = "cpu", meta: dict | None = None) -> None:
        self.model = model.to(device).eval()
        self.robot = robot
        self.device = torch.device(device)
        self.meta = meta or {}
        lo, hi = _inside_float32(robot.lower, robot.upper)
        self._lower = torch.as_tensor(lo, device=self.device)
        self._upper = torch.as_tensor(hi, device=self.device)

    @classmethod
    def load(cls, checkpoint: str | Path | None = None, robot: str = "tiago_dual",
             robot_path=None, device: str = "cpu") -> "Retargeter":
        """Load ``checkpoint`` (None → shipped default) for ``robot`` (URDF via ``robot_path``/search path)."""
        model, robots, meta = ckpt.load(checkpoint, device)
        rm = get_robot(robot, robot_path)
        where = ckpt.DEFAULT_CHECKPOINT if checkpoint in (None, "", "default") else checkpoint
        if rm.name not in robots or rm.name not in model.config.robots:
            raise ckpt.CheckpointError(f"retarget checkpoint {where}: has no robot {rm.name!r}; it covers {sorted(robots)}")
        trained = robots[rm.name]
        if tuple(trained["joint_names"]) != rm.joint_names:
            raise ckpt.CheckpointError(
                f"retarget checkpoint {where}: robot {rm.name} was trained on joints {trained['joint_names']}, "
                f"the loaded config has {list(rm.joint_names)}")
        if not (np.allclose(trained["lower"], rm.lower, atol=1e-6) and np.allclose(trained["upper"], rm.upper, atol=1e-6)):
            log.warning("robot %s: URDF %s limits differ from the checkpoint's; clamping uses the URDF", rm.name, rm.urdf_path)
        return cls(model, rm, device, meta)

    # ------------------------------------------------------------------ contract
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.robot.joint_names

    @property
    def lower(self) -> np.ndarray:
        return self.robot.lower

    @property
    def upper(self) -> np.ndarray:
        return self.robot.upper

    def retarget(self, poses: np.ndarray) -> RetargetResult:
        """(N, 22, 3) world intergen22 poses (Y up) → RetargetResult((N, J), clamped count)."""
        poses = np.asarray(poses, dtype=np.float32)
        if poses.ndim == 2:
            raise ValueError(f"poses must be (N, 22, 3); got {poses.shape} (add a batch axis for one pose)")
        if not np.isfinite(poses).all():
            raise ValueError("poses contain NaN/inf; fill or drop invalid joints before retargeting")
        return self.retarget_local(to_body_frame(canonical_joints(poses)))

    def retarget_local(self, local: np.ndarray) -> RetargetResult:
        """As :meth:`retarget` for poses already in the body frame (derived joints are rebuilt
        from the measured ones first, :func:`canonical_joints`)."""
        local = canonical_joints(np.asarray(local, dtype=np.float32))
        with torch.inference_mode():
            z = self.model.encode_human(torch.as_tensor(local, dtype=torch.float32, device=self.device))
            q, n = self._clamp(self.model.decode_robot(self.robot.name, z))
        return RetargetResult(q.cpu().numpy(), n)

    def clamp(self, q: np.ndarray) -> RetargetResult:
        """(N, J) joint angles (e.g. a robot decoder's forecast) → clamped into the URDF limits."""
        out, n = self._clamp(torch.as_tensor(np.asarray(q, np.float32), device=self.device))
        return RetargetResult(out.cpu().numpy(), n)

    # ------------------------------------------------------------------ latent access (HRI)
    def _clamp(self, q: torch.Tensor) -> tuple[torch.Tensor, int]:
        out = torch.minimum(torch.maximum(q, self._lower), self._upper)
        return out, int((out != q).sum())

    def encode_human(self, local: np.ndarray) -> torch.Tensor:
        local = canonical_joints(np.asarray(local, dtype=np.float32))
        with torch.inference_mode():
            return self.model.encode_human(torch.as_tensor(local, dtype=torch.float32, device=self.device))

    def decode_robot(self, z: torch.Tensor) -> RetargetResult:
        with torch.inference_mode():
            q, n = self._clamp(self.model.decode_robot(self.robot.name, z))
        return RetargetResult(q.cpu().numpy(), n)

    def robot_to_human(self, q: np.ndarray) -> np.ndarray:
        """(N, J) robot joint positions → (N, 22, 3) body-frame pseudo-human poses (robot enc → human dec)."""
        q = np.asarray(q, dtype=np.float32)
        if q.ndim != 2 or q.shape[1] != self.robot.num_joints:
            raise ValueError(f"robot {self.robot.name}: joint states must be (N, {self.robot.num_joints}), got {q.shape}")
        with torch.inference_mode():
            z = self.model.encode_robot(self.robot.name, torch.as_tensor(q, device=self.device))
            return self.model.decode_human(z).cpu().numpy()

    def autoencode_robot(self, q: np.ndarray) -> np.ndarray:
        """(N, J) → robot enc → robot dec (unclamped), for the joint-MSE metric."""
        with torch.inference_mode():
            z = self.model.encode_robot(self.robot.name, torch.as_tensor(np.asarray(q, np.float32), device=self.device))
            return self.model.decode_robot(self.robot.name, z).cpu().numpy()
