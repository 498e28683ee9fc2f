"""The InterGen canonical frame of a pair, reusable by every source.

Floor at y = 0 (lowest valid joint of both persons over the clip), the first person's pelvis
at the origin in x/z at the reference frame, facing +Z, where "facing" is InterGen's
definition: forward = up x across, across = (r_hip - l_hip) + (r_shoulder - l_shoulder).
The second person goes through the same rigid transform, so relative geometry is untouched.
Unlike InterGen's per-person floor, one floor for both keeps the pair rigid.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from echo_model.data.types import InteractionSequence
from protocol.layouts import J

UP = np.array([0.0, 1.0, 0.0])


def rotation_y(angle: float) -> np.ndarray:
    """Rotation about +Y (right-handed): maps +Z to (sin a, 0, cos a)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class RigidTransform:
    """x' = rotation @ x + translation (metres)."""

    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, dtype=np.float64)
        return (pts @ self.rotation.T + self.translation).astype(np.float32)

    def inverse(self) -> "RigidTransform":
        r_inv = self.rotation.T
        return RigidTransform(r_inv, -r_inv @ self.translation)


def facing_yaw(joints: np.ndarray) -> float:
    """Yaw (rad about +Y) of the forward direction of one (22, 3) intergen22 pose."""
    across = (joints[J["r_hip"]] - joints[J["l_hip"]]) + (joints[J["r_shoulder"]] - joints[J["l_shoulder"]])
    across = np.asarray(across, dtype=np.float64)
    across[1] = 0.0
    forward = np.cross(UP, across)
    if np.linalg.norm(forward) < 1e-9:
        raise ValueError("cannot tell the facing direction: hips and shoulders are degenerate")
    return float(np.arctan2(forward[0], forward[2]))


def canonical_transform(joints: np.ndarray, valid: np.ndarray | None = None, person: int = 0, frame: int = 0) -> RigidTransform:
    """The transform that puts (P, T, 22, 3) ``joints`` into the canonical frame."""
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 4 or joints.shape[2:] != (22, 3):
        raise ValueError(f"joints must be (P, T, 22, 3), got {joints.shape}")
    heights = joints[..., 1]
    if valid is not None and np.asarray(valid).any():
        floor = float(heights[np.asarray(valid, dtype=bool)].min())
    else:
        floor = float(heights.min())
    pose = joints[person, frame]
    rot = rotation_y(-facing_yaw(pose))
    root = pose[J["pelvis"]].copy()
    root[1] = floor
    return RigidTransform(rot, -rot @ root)


def canonicalize(seq: InteractionSequence, person: int = 0, frame: int = 0) -> InteractionSequence:
    """``seq`` in the canonical frame; the transform used is kept in ``meta["canonical"]``."""
    tf = canonical_transform(seq.joints, seq.valid, person, frame)
    meta = dict(seq.meta)
    meta["canonical"] = {"rotation": tf.rotation.tolist(), "translation": tf.translation.tolist()}
    return dataclasses.replace(seq, joints=tf.apply(seq.joints), meta=meta)
