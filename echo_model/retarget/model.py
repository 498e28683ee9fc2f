"""The shared human–robot latent space: MLP encoders/decoders, one latent for all bodies.

Human side: a body-frame intergen22 pose (66 values, standardised with training statistics)
↔ z. Robot side, one pair per robot: joint angles normalised to [-1, 1] by their limits ↔ z.
Normalisation constants are buffers, so a checkpoint is self-contained.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

HUMAN_DIM = 22 * 3


@dataclass
class SharedSpaceConfig:
    latent_dim: int = 32
    hidden: int = 256
    layers: int = 3  # hidden layers per encoder/decoder
    robots: dict[str, int] = field(default_factory=dict)  # robot name -> number of joints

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
        self.human_encoder = mlp(HUMAN_DIM, c.latent_dim, c.hidden, c.layers)
        self.human_decoder = mlp(c.latent_dim, HUMAN_DIM, c.hidden, c.layers)
        self.robot_encoders = nn.ModuleDict({n: mlp(j, c.latent_dim, c.hidden, c.layers) for n, j in c.robots.items()})
        self.robot_decoders = nn.ModuleDict({n: mlp(c.latent_dim, j, c.hidden, c.layers) for n, j in c.robots.items()})
        self.register_buffer("human_mean", torch.zeros(HUMAN_DIM))
        self.register_buffer("human_std", torch.ones(HUMAN_DIM))
        for n, j in c.robots.items():
            self.register_buffer(f"mid_{n}", torch.zeros(j))
            self.register_buffer(f"half_{n}", torch.ones(j))

    # ---------------------------------------------------------------- normalisation
    def set_human_stats(self, mean: np.ndarray, std: np.ndarray) -> None:
        self.human_mean.copy_(torch.as_tensor(mean, dtype=torch.float32).reshape(-1))
        self.human_std.copy_(torch.as_tensor(np.maximum(std, 1e-3), dtype=torch.float32).reshape(-1))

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
    def encode_human(self, local: torch.Tensor) -> torch.Tensor:
        """(B, 22, 3) body-frame poses → (B, latent)."""
        x = (local.reshape(local.shape[0], HUMAN_DIM) - self.human_mean) / self.human_std
        return self.human_encoder(x)

    def decode_human(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent) → (B, 22, 3) body-frame poses."""
        return (self.human_decoder(z) * self.human_std + self.human_mean).reshape(z.shape[0], 22, 3)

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
