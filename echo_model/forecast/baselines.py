"""Baselines ECHO must beat, and the autoregressive model it is timed against.

- ``zero_velocity``: repeat the last observed pose (strong at short horizons).
- ``constant_velocity``: extrapolate the velocity of the last observed step.
- :class:`MLPBaseline`: single-person siMLPe-style forecaster (DCT over time, MLPs mixing along
  time, IDCT, plus the last pose), each person in its own frame, blind to the other person.
  Trained with ``echo-hri train --model mlp`` on the same data as ECHO.
- :class:`AutoregressiveBaseline`: a GRU that emits one frame at a time for the dyad, of size
  similar to ECHO; the bench uses it to check the paper's claim that one-shot is faster.

The learned baselines share ECHO's ``forward(obs, text_emb, has_text) -> {"pred", "ind"}``
so the trainer, evaluator and checkpoints treat all models alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from echo_model.forecast.model import TemporalMLP, WindowConfig, dct_matrix, from_frame, person_frame, to_frame


def _check_obs(obs, fn: str) -> None:
    if obs.ndim < 3 or tuple(obs.shape[-1:]) != (3,) or obs.shape[-3] < 1:
        raise ValueError(f"{fn}: obs must be (..., To, J, 3), got {tuple(obs.shape)}")


def zero_velocity(obs, horizon: int):
    """(..., To, J, 3) -> (..., horizon, J, 3): the last observed pose, repeated."""
    _check_obs(obs, "zero_velocity")
    last = obs[..., -1:, :, :]
    if isinstance(obs, Tensor):
        return last.expand(*obs.shape[:-3], horizon, *obs.shape[-2:]).clone()
    return np.repeat(np.asarray(last), horizon, axis=-3)


def constant_velocity(obs, horizon: int):
    """(..., To, J, 3) -> (..., horizon, J, 3): last pose + k * (last - previous), k = 1..H."""
    _check_obs(obs, "constant_velocity")
    if obs.shape[-3] < 2:
        raise ValueError("constant_velocity: needs at least 2 observed frames")
    last, prev = obs[..., -1:, :, :], obs[..., -2:-1, :, :]
    if isinstance(obs, Tensor):
        k = torch.arange(1, horizon + 1, dtype=obs.dtype, device=obs.device)[:, None, None]
    else:
        last, prev = np.asarray(last), np.asarray(prev)
        k = np.arange(1, horizon + 1, dtype=last.dtype)[:, None, None]
    return last + k * (last - prev)


@dataclass(frozen=True)
class MLPConfig(WindowConfig):
    num_joints: int = 22
    observe: int = 15
    horizon: int = 45
    d_model: int = 128
    n_blocks: int = 16
    use_dct: bool = True
    use_l_ind: bool = True  # read by the trainer (the MLP's only output is its "individual" forecast)



class MLPBaseline(nn.Module):
    """siMLPe-like single-person forecaster; ignores text and the other person."""

    def __init__(self, config: MLPConfig) -> None:
        super().__init__()
        c = self.config = config
        self.fc_in = nn.Linear(c.num_joints * 3, c.d_model)
        self.blocks = nn.Sequential(*(TemporalMLP(c.window, c.d_model) for _ in range(c.n_blocks)))
        self.fc_out = nn.Linear(c.d_model, c.num_joints * 3)
        nn.init.zeros_(self.fc_out.weight)  # start as zero-velocity, as siMLPe does
        nn.init.zeros_(self.fc_out.bias)
        if c.use_dct:
            self.register_buffer("dct", dct_matrix(c.window), persistent=False)

    def forward(self, obs: Tensor, text_emb: Tensor | None = None, has_text: Tensor | None = None) -> dict[str, Tensor]:
        c = self.config
        if obs.ndim != 5 or obs.shape[2] != c.observe or obs.shape[3:] != (c.num_joints, 3):
            raise ValueError(f"obs must be (B, P, {c.observe}, {c.num_joints}, 3), got {tuple(obs.shape)}")
        b, p = obs.shape[:2]
        single = obs.reshape(b * p, 1, c.observe, c.num_joints, 3)
        origin, rot = person_frame(single)  # each person in its own frame
        x = to_frame(single, origin, rot)[:, 0]  # (N, To, J, 3)
        last = x[:, -1:]
        x = torch.cat([x, last.expand(-1, c.horizon, -1, -1)], dim=1).flatten(-2)  # (N, T, J*3)
        if c.use_dct:
            x = torch.einsum("kt,ntf->nkf", self.dct, x)
        y = self.fc_out(self.blocks(self.fc_in(x)))
        if c.use_dct:
            y = torch.einsum("kt,nkf->ntf", self.dct, y)
        y = y[:, c.observe:].unflatten(-1, (c.num_joints, 3)) + last
        pred = from_frame(y[:, None], origin, rot).reshape(b, p, c.horizon, c.num_joints, 3)
        return {"pred": pred, "ind": pred}


@dataclass(frozen=True)
class ARConfig(WindowConfig):
    num_joints: int = 22
    observe: int = 15
    horizon: int = 45
    persons: int = 2
    hidden: int = 256
    layers: int = 2


class AutoregressiveBaseline(nn.Module):
    """GRU over the dyad's observed frames, then one GRU step per future frame.

    Each step feeds the previous (predicted) dyad pose back in and emits a velocity; the
    horizon costs H sequential steps, which is what one-shot ECHO avoids.
    """

    def __init__(self, config: ARConfig) -> None:
        super().__init__()
        c = self.config = config
        feat = c.persons * c.num_joints * 3
        self.gru = nn.GRU(feat, c.hidden, c.layers, batch_first=True)
        self.head = nn.Linear(c.hidden, feat)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(self, obs: Tensor, text_emb: Tensor | None = None, has_text: Tensor | None = None) -> dict[str, Tensor]:
        c = self.config
        if obs.ndim != 5 or obs.shape[1:] != (c.persons, c.observe, c.num_joints, 3):
            raise ValueError(f"obs must be (B, {c.persons}, {c.observe}, {c.num_joints}, 3), got {tuple(obs.shape)}")
        origin, rot = person_frame(obs)
        x = to_frame(obs, origin, rot).permute(0, 2, 1, 3, 4).flatten(2)  # (B, To, P*J*3)
        out, state = self.gru(x)
        pose = x[:, -1]
        step_out = out[:, -1]
        frames = []
        for _ in range(c.horizon):
            pose = pose + self.head(step_out)
            frames.append(pose)
            step, state = self.gru(pose[:, None], state)
            step_out = step[:, 0]
        y = torch.stack(frames, 1).unflatten(-1, (c.persons, c.num_joints, 3)).permute(0, 2, 1, 3, 4)
        pred = from_frame(y, origin, rot)
        return {"pred": pred, "ind": pred}
