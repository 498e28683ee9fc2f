"""ECHO training losses, all masked by per-joint validity.

Partial windows (SBU clips end before the 1.5 s horizon) and derived joints (never measured)
must not pull the model toward filler values, so every term averages only over valid entries.
Squared errors are per joint (summed over x, y, z), in metres^2.

Joints the source *filled* but did not measure (derived joints such as the SBU pelvis, spine
and collars, valid=False) are still supervised in real frames, with weight ``filled`` (< 1):
downstream (retargeting) uses all 22 joints, and an unsupervised pelvis would drift freely.
A frame is real for a person when any of its joints is valid; padding frames of partial
windows have none and never count.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor

from protocol.layouts import INTERGEN22_BONES

_PARENTS = [p for p, _ in INTERGEN22_BONES]
_CHILDREN = [c for _, c in INTERGEN22_BONES]


@dataclass(frozen=True)
class LossWeights:
    ind: float = 1.0    # L_ind: individual (pre-refinement) forecast
    soc: float = 1.0    # L_soc: socially refined forecast
    int: float = 1.0    # L_int: inter-person joint distance matrices
    bone: float = 0.1   # L_bone: bone lengths vs observed
    filled: float = 0.5  # weight of filled-but-unmeasured joints in real frames (L_ind, L_soc)
    vel: float = 0.0    # L_vel: frame-to-frame velocity error of the final forecast (siMLPe's term)
    base: float = 0.0   # L_base: the siMLPe path's own forecast (ECHO with simlpe_path)
    l2: bool = False    # pose terms as mean per-joint L2 distance (siMLPe / the JPE metric) instead of MSE
    half_life: float = 0.0  # > 0: pose and velocity terms weigh future frame h (from 0) by 0.5 ** (h / half_life)

    def to_dict(self) -> dict:
        return asdict(self)


def _masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    mask = mask.to(values.dtype)
    return (values * mask).sum() / mask.sum().clamp_min(1.0)


def pose_mse(pred: Tensor, true: Tensor, valid: Tensor, filled: float = 0.0, l2: bool = False,
             frame_w: Tensor | None = None) -> Tensor:
    """Weighted mean of the per-joint squared L2 error (``l2``: the L2 distance itself).

    pred/true (..., J, 3), valid (..., J). Valid joints weigh 1; invalid joints of frames with
    any valid joint weigh ``filled``; ``frame_w`` (H,) scales each future frame (axis -2 of valid).
    """
    weight = joint_weights(valid, filled)
    if frame_w is not None:
        weight = weight * frame_w[:, None]
    err = (pred - true).pow(2).sum(-1)
    if l2:
        err = (err + 1e-8).sqrt()
    return err.mul(weight).sum() / weight.sum().clamp_min(1e-8)


def velocity_loss(pred: Tensor, fut: Tensor, fut_valid: Tensor, obs: Tensor, obs_valid: Tensor,
                  filled: float = 0.0, l2: bool = False, frame_w: Tensor | None = None) -> Tensor:
    """Error of frame-to-frame displacements, the step from the last observed pose included.

    pred/fut (B, P, H, J, 3). A step counts where the joint is valid at both ends (the
    ``filled`` weight applies as in :func:`pose_mse`, taking the smaller weight of the two).
    """
    seq_p = torch.cat([obs[:, :, -1:], pred], dim=2)
    seq_t = torch.cat([obs[:, :, -1:], fut], dim=2)
    w = joint_weights(torch.cat([obs_valid[:, :, -1:], fut_valid], dim=2), filled)
    w = torch.minimum(w[:, :, 1:], w[:, :, :-1])
    if frame_w is not None:
        w = w * frame_w[:, None]
    err = ((seq_p[:, :, 1:] - seq_p[:, :, :-1]) - (seq_t[:, :, 1:] - seq_t[:, :, :-1])).pow(2).sum(-1)
    if l2:
        err = (err + 1e-8).sqrt()
    return err.mul(w).sum() / w.sum().clamp_min(1e-8)


def joint_weights(valid: Tensor, filled: float) -> Tensor:
    """(..., J) bool -> (..., J) float: 1 for valid, ``filled`` for unmeasured joints of real frames."""
    w = valid.to(torch.float32)
    if filled > 0:
        real = valid.any(-1, keepdim=True)
        w = torch.where(valid, w, real.to(w.dtype) * filled)
    return w


def interaction_loss(pred: Tensor, true: Tensor, valid: Tensor) -> Tensor:
    """L_int: MSE between predicted and true person-0-to-person-1 joint distance matrices.

    pred/true (B, 2, H, J, 3), valid (B, 2, H, J). Entry (i, j) counts where joint i of
    person 0 and joint j of person 1 are both valid. Zero for single-person input.
    """
    if pred.shape[1] < 2:
        return pred.new_zeros(())
    d_pred = torch.cdist(pred[:, 0], pred[:, 1])  # (B, H, J, J)
    d_true = torch.cdist(true[:, 0], true[:, 1])
    mask = valid[:, 0, ..., :, None] & valid[:, 1, ..., None, :]
    return _masked_mean((d_pred - d_true).pow(2), mask)


def bone_lengths(x: Tensor) -> Tensor:
    """(..., 22, 3) -> (..., 21) intergen22 bone lengths."""
    return (x[..., _CHILDREN, :] - x[..., _PARENTS, :]).norm(dim=-1)


def bone_loss(pred: Tensor, obs: Tensor, obs_valid: Tensor, fut_valid: Tensor) -> Tensor:
    """L_bone: squared error of predicted bone lengths against each person's observed ones.

    pred (B, P, H, 22, 3), obs (B, P, To, 22, 3), obs_valid (B, P, To, 22), fut_valid
    (B, P, H, 22). The reference length of a bone is its mean over observed frames where both
    ends are valid; a bone counts at a future frame only if it has a reference and both ends
    are valid in the target (so padding frames of partial windows do not count).
    """
    obs_bone_valid = (obs_valid[..., _PARENTS] & obs_valid[..., _CHILDREN]).to(obs.dtype)  # (B,P,To,21)
    n = obs_bone_valid.sum(2)
    ref = (bone_lengths(obs) * obs_bone_valid).sum(2) / n.clamp_min(1.0)  # (B,P,21)
    has_ref = n > 0
    fut_bone_valid = fut_valid[..., _PARENTS] & fut_valid[..., _CHILDREN]  # (B,P,H,21)
    mask = fut_bone_valid & has_ref[:, :, None]
    return _masked_mean((bone_lengths(pred) - ref[:, :, None]).pow(2), mask)


def echo_loss(
    out: dict[str, Tensor],
    fut: Tensor,
    fut_valid: Tensor,
    obs: Tensor,
    obs_valid: Tensor,
    weights: LossWeights,
) -> tuple[Tensor, dict[str, float]]:
    """Weighted sum of L_ind, L_soc, L_int, L_bone; returns (total, per-term floats).

    Without social refinement (single-person input, or a model whose ``pred`` *is* its
    ``ind``) the one forecast is scored once, by L_soc (by L_ind if L_soc is off); L_int
    still applies to two-person forecasts.
    """
    pred, ind = out["pred"], out["ind"]
    terms: dict[str, Tensor] = {}
    # No refinement ran (one person, or a single-person baseline): one forecast, scored once.
    social = pred.shape[1] == 2 and pred is not ind
    l2 = weights.l2
    fw = None
    if weights.half_life > 0:  # a model that only the short horizons are taken from (ECHO's path)
        fw = 0.5 ** (torch.arange(fut.shape[2], dtype=fut.dtype, device=fut.device) / weights.half_life)
    if weights.ind > 0 and (social or weights.soc == 0):
        terms["ind"] = pose_mse(ind, fut, fut_valid, weights.filled, l2, fw)
    if weights.soc > 0 and (social or "ind" not in terms):
        terms["soc"] = pose_mse(pred, fut, fut_valid, weights.filled, l2, fw)
    if weights.vel > 0:
        terms["vel"] = velocity_loss(pred, fut, fut_valid, obs, obs_valid, weights.filled, l2, fw)
    if weights.base > 0 and "base" in out:
        terms["base"] = pose_mse(out["base"], fut, fut_valid, weights.filled, l2, fw)
    if weights.int > 0 and pred.shape[1] == 2:
        terms["int"] = interaction_loss(pred, fut, fut_valid)
    if weights.bone > 0:
        terms["bone"] = bone_loss(pred, obs, obs_valid, fut_valid)
    if not terms:
        raise ValueError("echo_loss: every loss weight is zero")
    w = weights.to_dict()
    total = sum(float(w[k]) * v for k, v in terms.items())
    return total, {k: float(v.detach()) for k, v in terms.items()}
