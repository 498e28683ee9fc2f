"""Data sources, all producing InteractionSequence in intergen22 (see spec.load)."""

from echo_model.data.types import InteractionSequence

__all__ = ["InteractionSequence"]
