"""Losses of the shared latent space (in the spirit of ImitationNet, Yan et al. 2023).

* :func:`triplet_loss` — the only term that ties bodies together: positives/negatives are
  chosen by pose semantics (limb directions), never by paired data.
* :func:`reconstruction_loss` — robot auto-encoding (normalised joints) and human decoding.
* :func:`latent_cycle_loss` — z → robot → z must return to z (robot and human latents alike),
  so every latent a human produces is one the robot decoder can realise.
* :func:`direction_loss` — optional extension beyond ImitationNet: FK of the robot pose decoded
  from a human latent must point its limbs where the human does (differentiable FK, still no
  paired data). Weighted separately so it can be switched off.
* :func:`limit_penalty` — keeps decoded human→robot poses inside the normalised limits.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from echo_model.retarget.semantics import direction_distance


def reconstruction_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return F.mse_loss(pred, target)


def latent_cycle_loss(z: torch.Tensor, z_again: torch.Tensor) -> torch.Tensor:
    return F.mse_loss(z_again, z)


def direction_loss(pred_dirs: torch.Tensor, target_dirs: torch.Tensor) -> torch.Tensor:
    """Mean (1 - cos) between matching unit limb directions (B, L, 3)."""
    return (1.0 - (pred_dirs * target_dirs).sum(-1)).mean()


def limit_penalty(q_normalized: torch.Tensor) -> torch.Tensor:
    """Squared excess beyond [-1, 1] of normalised joint positions."""
    return F.relu(q_normalized.abs() - 1.0).pow(2).mean()


def triplet_loss(
    z: torch.Tensor,
    dirs: torch.Tensor,
    domain: torch.Tensor,
    generator: torch.Generator | None = None,
    negatives: int = 4,
    min_gap: float = 0.05,
    margin_scale: float = 1.0,
) -> torch.Tensor:
    """Semantic triplet loss over a pool of latents from several bodies.

    z (N, D) latents, dirs (N, 4, 3) their limb directions, domain (N,) body id (human=0,
    robots 1..). For each anchor the positive is its semantically nearest sample from *another*
    body; ``negatives`` random samples at least ``min_gap`` further away (in mean 1-cos) are
    negatives. The margin grows with the semantic gap (``margin_scale`` × gap), so latent
    distances are asked to order like semantic ones. Returns 0 (with grad) if no valid triplet.
    """
    n = z.shape[0]
    if dirs.shape[0] != n or domain.shape[0] != n:
        raise ValueError(f"triplet_loss: z {tuple(z.shape)}, dirs {tuple(dirs.shape)}, domain {tuple(domain.shape)} disagree")
    with torch.no_grad():
        sem = direction_distance(dirs, dirs)  # (N, N)
        other = domain[:, None] != domain[None, :]
        if not other.any():
            return z.sum() * 0.0
        masked = sem.masked_fill(~other, float("inf"))
        pos = masked.argmin(dim=1)  # (N,)
        has_pos = torch.isfinite(masked.gather(1, pos[:, None]))[:, 0]
        neg = torch.randint(0, n, (n, negatives), generator=generator, device=z.device)
        s_pos = sem.gather(1, pos[:, None])  # (N, 1)
        s_neg = sem.gather(1, neg)  # (N, k)
        gap = s_neg - s_pos
        valid = (gap > min_gap) & (neg != torch.arange(n, device=z.device)[:, None]) & has_pos[:, None]
    if not valid.any():
        return z.sum() * 0.0
    d_pos = (z - z[pos]).norm(dim=-1, keepdim=True)  # (N, 1)
    d_neg = (z[:, None, :] - z[neg]).norm(dim=-1)  # (N, k)
    loss = F.relu(d_pos - d_neg + margin_scale * gap)
    return loss[valid].mean()
