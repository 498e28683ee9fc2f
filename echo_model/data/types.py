"""The one in-memory form every data source produces."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class InteractionSequence:
    """A multi-person motion clip in the canonical ``intergen22`` layout.

    joints: (P, T, 22, 3) float32 metres, Y up, right-handed (P = 1 or 2 persons).
    valid:  (P, T, 22) bool, False for joints the source did not measure (derived/missing).
    """

    name: str
    joints: np.ndarray
    valid: np.ndarray
    fps: float
    text: str = ""
    label: str = ""
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.joints = np.asarray(self.joints, dtype=np.float32)
        self.valid = np.asarray(self.valid, dtype=bool)
        if self.joints.ndim != 4 or self.joints.shape[2:] != (22, 3):
            raise ValueError(f"{self.name}: joints must be (P, T, 22, 3), got {self.joints.shape}")
        if self.valid.shape != self.joints.shape[:3]:
            raise ValueError(f"{self.name}: valid must be {self.joints.shape[:3]}, got {self.valid.shape}")

    @property
    def num_persons(self) -> int:
        return int(self.joints.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.joints.shape[1])

    @property
    def duration_s(self) -> float:
        return self.num_frames / self.fps
