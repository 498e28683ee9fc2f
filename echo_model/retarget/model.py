"""The shared human–robot latent space: MLP encoders/decoders, one latent for all bodies.

Human side (``human_input``): ``"rot6d"`` (default, as the paper) — the 21 local bone rotations
of a body-frame intergen22 pose in 6D (126 values, :mod:`echo_model.retarget.rotations`); the
decoder's rotations are turned back into positions by FK on the training set's mean bone
lengths. ``"positions"`` — the 66 body-frame coordinates. Either is standardised with training
statistics. Robot side, one pair per robot: joint angles normalised to [-1, 1] by their limits
↔ z. Normalisation constants and bone lengths are buffers, so a checkpoint is self-contained.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from echo_model.retarget.rotations import NUM_BONES, ROT6D_DIM, pose_to_rot6d, rot6d_to_pose

HUMAN_DIM = 22 * 3
HUMAN_INPUTS: dict[str, int] = {"rot6d": ROT6D_DIM, "positions": HUMAN_DIM}


@dataclass
class SharedSpaceConfig:
    latent_dim: int = 12
    hidden: int = 256
    layers: int = 3  # hidden layers per encoder/decoder
    robots: dict[str, int] = field(default_factory=dict)  # robot name -> number of joints
    human_input: str = "rot6d"  # "rot6d" (local bone rotations) | "positions"

    def __post_init__(self) -> None:
        if self.human_input not in HUMAN_INPUTS:
            raise ValueError(f"SharedSpaceConfig.human_input {self.human_input!r}: expected one of {sorted(HUMAN_INPUTS)}")

    @property
    def human_dim(self) -> int:
        return HUMAN_INPUTS[self.human_input]

    def to_dict(self) -> dict:
        return asdict(self)


def mlp(n_in: int, n_out: int, hidden: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = n_in
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.SiLU()]
        d = hidden
    mods.append(nn.Linear(d, n_out))
    return nn.Sequential(*mods)


class SharedSpace(nn.Module):
    """Encoders/decoders for the human and every robot into one latent space."""

    def __init__(self, config: SharedSpaceConfig) -> None:
        super().__init__()
        if not config.robots:
            raise ValueError("SharedSpaceConfig.robots is empty: name at least one robot")
        self.config = config
        c = config
        hd = c.human_dim
        self.human_encoder = mlp(hd, c.latent_dim, c.hidden, c.layers)
        self.human_decoder = mlp(c.latent_dim, hd, c.hidden, c.layers)
        self.robot_encoders = nn.ModuleDict({n: mlp(j, c.latent_dim, c.hidden, c.layers) for n, j in c.robots.items()})
        self.robot_decoders = nn.ModuleDict({n: mlp(c.latent_dim, j, c.hidden, c.layers) for n, j in c.robots.items()})
        self.register_buffer("human_mean", torch.zeros(hd))
        self.register_buffer("human_std", torch.ones(hd))
        self.register_buffer("bone_lengths", torch.full((NUM_BONES,), 0.2))
        for n, j in c.robots.items():
            self.register_buffer(f"mid_{n}", torch.zeros(j))
            self.register_buffer(f"half_{n}", torch.ones(j))

    def add_robot(self, robot: str, num_joints: int) -> None:
        """A new robot's (untrained) encoder/decoder in this latent; train them with the rest frozen."""
        if robot in self.config.robots:
            raise ValueError(f"shared space already has robot {robot!r}")
        c = self.config
        self.config.robots = {**c.robots, robot: num_joints}
        ref = self.human_mean
        self.robot_encoders[robot] = mlp(num_joints, c.latent_dim, c.hidden, c.layers).to(ref.device)
        self.robot_decoders[robot] = mlp(c.latent_dim, num_joints, c.hidden, c.layers).to(ref.device)
        self.register_buffer(f"mid_{robot}", torch.zeros(num_joints, device=ref.device))
        self.register_buffer(f"half_{robot}", torch.ones(num_joints, device=ref.device))

    def robot_parameters(self, robot: str) -> list[nn.Parameter]:
        self._check(robot)
        return [*self.robot_encoders[robot].parameters(), *self.robot_decoders[robot].parameters()]

    # ---------------------------------------------------------------- normalisation
    def set_human_stats(self, mean: np.ndarray, std: np.ndarray, bone_lengths: np.ndarray | None = None) -> None:
        """Feature mean/std (of :meth:`human_features`) and the skeleton the rot6d decoder uses."""
        self.human_mean.copy_(torch.as_tensor(mean, dtype=torch.float32).reshape(-1))
        self.human_std.copy_(torch.as_tensor(np.maximum(std, 1e-3), dtype=torch.float32).reshape(-1))
        if bone_lengths is not None:
            self.bone_lengths.copy_(torch.as_tensor(bone_lengths, dtype=torch.float32).reshape(-1))

    def set_robot_limits(self, robot: str, lower: np.ndarray, upper: np.ndarray) -> None:
        self._check(robot)
        lo = torch.as_tensor(lower, dtype=torch.float32)
        hi = torch.as_tensor(upper, dtype=torch.float32)
        getattr(self, f"mid_{robot}").copy_((lo + hi) / 2)
        getattr(self, f"half_{robot}").copy_((hi - lo) / 2)

    def _check(self, robot: str) -> None:
        if robot not in self.config.robots:
            raise KeyError(f"shared space has no robot {robot!r}; it covers {sorted(self.config.robots)}")

    def normalize_q(self, robot: str, q: torch.Tensor) -> torch.Tensor:
        return (q - getattr(self, f"mid_{robot}")) / getattr(self, f"half_{robot}")

    def denormalize_q(self, robot: str, qn: torch.Tensor) -> torch.Tensor:
        return qn * getattr(self, f"half_{robot}") + getattr(self, f"mid_{robot}")

    # ---------------------------------------------------------------- maps
    def human_features(self, local: torch.Tensor) -> torch.Tensor:
        """(B, 22, 3) body-frame poses → (B, human_dim) raw (unstandardised) encoder input."""
        if self.config.human_input == "rot6d":
            return pose_to_rot6d(local)
        return local.reshape(local.shape[0], HUMAN_DIM)

    def encode_human_features(self, feats: torch.Tensor) -> torch.Tensor:
        return self.human_encoder((feats - self.human_mean) / self.human_std)

    def encode_human(self, local: torch.Tensor) -> torch.Tensor:
        """(B, 22, 3) body-frame poses → (B, latent)."""
        return self.encode_human_features(self.human_features(local))

    def decode_human_features(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent) → (B, human_dim) raw features (rot6d: not yet orthonormalised)."""
        return self.human_decoder(z) * self.human_std + self.human_mean

    def decode_human(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent) → (B, 22, 3) body-frame poses (rot6d: FK on the stored bone lengths)."""
        f = self.decode_human_features(z)
        if self.config.human_input == "rot6d":
            return rot6d_to_pose(f, self.bone_lengths)
        return f.reshape(z.shape[0], 22, 3)

    def encode_robot(self, robot: str, q: torch.Tensor) -> torch.Tensor:
        """(B, J) joint positions (rad / m) → (B, latent)."""
        self._check(robot)
        return self.robot_encoders[robot](self.normalize_q(robot, q))

    def decode_robot_normalized(self, robot: str, z: torch.Tensor) -> torch.Tensor:
        self._check(robot)
        return self.robot_decoders[robot](z)

    def decode_robot(self, robot: str, z: torch.Tensor) -> torch.Tensor:
        """(B, latent) → (B, J) joint positions, *not* clamped (callers clamp and count)."""
        return self.denormalize_q(robot, self.decode_robot_normalized(robot, z))
