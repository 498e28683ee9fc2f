"""Shared human–robot latent space: semantics, model, losses, training, Retargeter, HRI."""

from echo_model.retarget.retargeter import RetargetResult, Retargeter

__all__ = ["Retargeter", "RetargetResult"]
