"""Forecast errors in millimetres per future frame (the contract of ``errors_mm``).

- JPE: L2 error per joint, averaged over valid joints, both persons and all windows.
- AJPE: the same after subtracting each person's own pelvis (pred pelvis from pred, true
  pelvis from true); the pelvis itself is left out (it is zero by construction).
- FDE: pelvis L2 error.

The pelvis of SBU/MediaPipe skeletons is *derived* (hip midpoint, valid=False), yet these
metrics need a root. The root of a person at a frame is therefore the pelvis where it is
valid, else the midpoint of both hips where both are valid (else unavailable) -- computed the
same way for prediction and truth, so a model is never scored on a joint nobody measured.
FDE averages over frames with an available root; AJPE uses only those frames. A future frame
with nothing valid gives NaN.
"""

from __future__ import annotations

import numpy as np

from protocol.layouts import J as JOINT_INDEX

PELVIS, L_HIP, R_HIP = JOINT_INDEX["pelvis"], JOINT_INDEX["l_hip"], JOINT_INDEX["r_hip"]


def _as_array(name: str, x) -> np.ndarray:
    try:
        import torch

        if isinstance(x, torch.Tensor):
            x = x.detach().cpu().numpy()
    except ImportError:  # pragma: no cover
        pass
    return np.asarray(x)


def root_available(valid: np.ndarray) -> np.ndarray:
    """(..., 22) validity -> (...,) whether the pelvis is measured or derivable from both hips."""
    return valid[..., PELVIS] | (valid[..., L_HIP] & valid[..., R_HIP])


def root(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(..., 22, 3) -> (..., 3): the pelvis where valid, else the hip midpoint."""
    mid = 0.5 * (x[..., L_HIP, :] + x[..., R_HIP, :])
    return np.where(valid[..., PELVIS, None], x[..., PELVIS, :], mid)


def _check(pred, true, valid, fn: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pred = _as_array("pred", pred).astype(np.float64)
    true = _as_array("true", true).astype(np.float64)
    valid = _as_array("valid", valid).astype(bool)
    if pred.ndim != 5 or pred.shape[-2:] != (22, 3):
        raise ValueError(f"{fn}: pred must be (N, P, H, 22, 3), got {pred.shape}")
    if true.shape != pred.shape:
        raise ValueError(f"{fn}: true {true.shape} does not match pred {pred.shape}")
    if valid.shape != pred.shape[:-1]:
        raise ValueError(f"{fn}: valid must be {pred.shape[:-1]}, got {valid.shape}")
    return pred, true, valid


def error_sums(pred, true, valid) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per-window error sums and counts: {metric: (sum (N, H) mm, count (N, H))}.

    ``errors_mm`` is ``sum.sum(0) / count.sum(0)``; keeping the per-window parts lets the
    evaluator bootstrap over clips and split by class without re-deriving the metric.
    """
    pred, true, valid = _check(pred, true, valid, "error_sums")
    err = np.linalg.norm(pred - true, axis=-1) * 1000.0  # (N, P, H, 22)
    out = {"JPE": (np.where(valid, err, 0.0).sum(axis=(1, 3)), valid.sum(axis=(1, 3)))}

    root_ok = root_available(valid)  # (N, P, H)
    pred_root, true_root = root(pred, valid), root(true, valid)  # (N, P, H, 3)
    rel_err = np.linalg.norm((pred - pred_root[..., None, :]) - (true - true_root[..., None, :]), axis=-1) * 1000.0
    rel_mask = valid & root_ok[..., None]
    rel_mask[..., PELVIS] = False
    out["AJPE"] = (np.where(rel_mask, rel_err, 0.0).sum(axis=(1, 3)), rel_mask.sum(axis=(1, 3)))
    root_err = np.linalg.norm(pred_root - true_root, axis=-1) * 1000.0
    out["FDE"] = (np.where(root_ok, root_err, 0.0).sum(axis=1), root_ok.sum(axis=1))
    return out


def errors_mm(pred, true, valid) -> dict[str, np.ndarray]:
    """pred/true (N, P, H, 22, 3) metres, valid (N, P, H, 22) -> {"JPE","AJPE","FDE"}: (H,) mm."""
    pred, true, valid = _check(pred, true, valid, "errors_mm")
    out = {}
    for name, (total, count) in error_sums(pred, true, valid).items():
        t, c = total.sum(axis=0), count.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[name] = np.where(c > 0, t / np.maximum(c, 1), np.nan)
    return out


def horizon_indices(horizons_s: list[float], fps: float) -> list[int]:
    """Future-frame index of each horizon in seconds: the frame at exactly t (1 s -> frame 30 -> index 29)."""
    out = []
    for h in horizons_s:
        k = int(round(h * fps))
        if k < 1:
            raise ValueError(f"horizon {h} s is shorter than one frame at {fps} fps")
        out.append(k - 1)
    return out
