"""The one resampling function: every source reaches the model's fps through here.

Positions are linearly interpolated in time. An output joint is valid only if both source
frames it interpolates between are valid (or, when it falls exactly on a source frame, that
frame is valid), so interpolation never turns a missing measurement into a "measured" one.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from echo_model.data.types import InteractionSequence

_EPS = 1e-6


def resample_arrays(joints: np.ndarray, valid: np.ndarray, src_fps: float, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample (P, T, ...) positions and (P, T, ...) validity from ``src_fps`` to ``fps``.

    The output covers the same time span [0, (T-1)/src_fps]; its length is
    ``floor((T-1) * fps / src_fps) + 1``.
    """
    if src_fps <= 0 or fps <= 0:
        raise ValueError(f"fps must be > 0 (source {src_fps}, target {fps})")
    joints = np.asarray(joints, dtype=np.float32)
    valid = np.asarray(valid, dtype=bool)
    t_src = joints.shape[1]
    if t_src == 0:
        raise ValueError("cannot resample an empty sequence")
    n_out = int(np.floor((t_src - 1) * fps / src_fps + _EPS)) + 1
    pos = np.arange(n_out, dtype=np.float64) * (src_fps / fps)  # fractional source index
    i0 = np.clip(np.floor(pos + _EPS).astype(np.int64), 0, t_src - 1)
    frac = pos - i0
    frac[np.abs(frac) < _EPS] = 0.0
    i1 = np.minimum(i0 + 1, t_src - 1)
    w = frac.astype(np.float32).reshape((1, n_out) + (1,) * (joints.ndim - 2))
    out = joints[:, i0] * (1.0 - w) + joints[:, i1] * w
    exact = frac == 0.0
    v_exact = valid[:, i0]
    v_both = valid[:, i0] & valid[:, i1]
    sel = exact.reshape((1, n_out) + (1,) * (valid.ndim - 2))
    out_valid = np.where(sel, v_exact, v_both)
    return out.astype(np.float32), out_valid


def resample(seq: InteractionSequence, fps: float) -> InteractionSequence:
    """Return ``seq`` at ``fps`` (the same object if it already is)."""
    if fps <= 0:
        raise ValueError(f"{seq.name}: target fps must be > 0, got {fps}")
    if abs(seq.fps - fps) < 1e-9:
        return seq
    joints, valid = resample_arrays(seq.joints, seq.valid, seq.fps, fps)
    meta = dict(seq.meta)
    meta["resampled_from_fps"] = seq.fps
    return dataclasses.replace(seq, joints=joints, valid=valid, fps=float(fps), meta=meta)
