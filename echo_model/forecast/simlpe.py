"""siMLPe (Guo et al., "Back to MLP: A Simple Baseline for Human Motion Prediction", WACV 2023).

Written from the paper, per person (blind to the other person and to text):

1. The observed poses are padded to the full window by repeating the last observed pose
   (the one-shot form for a horizon longer than the paper's 10 frames; the paper iterates).
2. DCT over time (orthonormal DCT-II over the T = observe + horizon frames).
3. A spatial fully-connected layer (J*3 -> J*3, the pose vector itself is the feature).
4. ``n_blocks`` temporal FC blocks: ``x + LN(FC_time(x))``, FC mixing the T coefficients,
   LayerNorm over the spatial features, initialised near zero as in the paper's code.
5. A spatial FC out, IDCT, keep the future frames, add the last observed pose (residual).

Trained with the paper's loss: mean L2 per joint plus the same on frame-to-frame velocities
(``LossWeights(l2=True, vel=1)``, set by the trainer for this kind). Each person is put in its
own frame (its last pelvis on the floor, facing +Z), which only makes the baseline stronger.

:func:`residual_forecast` is the same network as a function, so ECHO can carry one as its
per-person path (``EchoConfig.simlpe_path``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from echo_model.forecast.model import WindowConfig, dct_matrix, from_frame, person_frame, to_frame


@dataclass(frozen=True)
class SiMLPeConfig(WindowConfig):
    num_joints: int = 22
    observe: int = 15
    horizon: int = 45
    n_blocks: int = 48          # the paper's depth
    use_dct: bool = True
    use_l_ind: bool = True      # read by the trainer (its forecast is its individual one)



class TemporalFC(nn.Module):
    """``x + LayerNorm(FC_time(x))`` on (N, T, F): FC along time, LN over the F features."""

    def __init__(self, length: int, features: int) -> None:
        super().__init__()
        self.fc = nn.Linear(length, length)
        self.norm = nn.LayerNorm(features)
        nn.init.xavier_uniform_(self.fc.weight, gain=1e-8)  # as the paper's code: blocks start as identity
        nn.init.zeros_(self.fc.bias)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.norm(self.fc(x.transpose(1, 2)).transpose(1, 2))


class SiMLPeCore(nn.Module):
    """(N, To, J, 3) poses in a person's own frame -> (N, H, J, 3) forecast in that frame."""

    def __init__(self, num_joints: int, observe: int, horizon: int, n_blocks: int, use_dct: bool = True) -> None:
        super().__init__()
        self.observe, self.horizon, self.num_joints = observe, horizon, num_joints
        f = num_joints * 3
        t = observe + horizon
        self.fc_in = nn.Linear(f, f)
        self.blocks = nn.Sequential(*(TemporalFC(t, f) for _ in range(n_blocks)))
        self.fc_out = nn.Linear(f, f)
        nn.init.zeros_(self.fc_out.weight)  # an untrained model is exactly zero-velocity
        nn.init.zeros_(self.fc_out.bias)
        self.use_dct = use_dct
        if use_dct:
            self.register_buffer("dct", dct_matrix(t), persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        last = x[:, -1:]
        seq = torch.cat([x, last.expand(-1, self.horizon, -1, -1)], dim=1).flatten(-2)  # (N, T, F)
        if self.use_dct:
            seq = torch.matmul(self.dct, seq)
        y = self.fc_out(self.blocks(self.fc_in(seq)))
        if self.use_dct:
            y = torch.matmul(self.dct.t(), y)
        y = y[:, self.observe:].unflatten(-1, (self.num_joints, 3))
        return y + last.expand_as(y)


def residual_forecast(core: SiMLPeCore, obs: Tensor) -> Tensor:
    """(B, P, To, J, 3) world -> (B, P, H, J, 3) world, each person in its own frame."""
    b, p, to, j, _ = obs.shape
    single = obs.reshape(b * p, 1, to, j, 3)
    origin, rot = person_frame(single)
    y = core(to_frame(single, origin, rot)[:, 0])
    return from_frame(y[:, None], origin, rot).reshape(b, p, core.horizon, j, 3)


class SiMLPe(nn.Module):
    """siMLPe baseline with the common ``forward(obs, text_emb, has_text) -> {"pred", "ind"}``."""

    def __init__(self, config: SiMLPeConfig) -> None:
        super().__init__()
        c = self.config = config
        self.core = SiMLPeCore(c.num_joints, c.observe, c.horizon, c.n_blocks, c.use_dct)

    def forward(self, obs: Tensor, text_emb: Tensor | None = None, has_text: Tensor | None = None) -> dict[str, Tensor]:
        c = self.config
        if obs.ndim != 5 or obs.shape[2] != c.observe or obs.shape[3:] != (c.num_joints, 3):
            raise ValueError(f"obs must be (B, P, {c.observe}, {c.num_joints}, 3), got {tuple(obs.shape)}")
        pred = residual_forecast(self.core, obs)
        return {"pred": pred, "ind": pred}
