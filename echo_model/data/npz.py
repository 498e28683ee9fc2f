"""Bring-your-own dyads: ``npz:PATH`` loads one ``.npz`` file or a folder of them (one clip each).

Arrays of a file (``numpy.savez``; no pickled objects):

- ``joints`` (P, T, J, 3) float, metres, Y up, right-handed, P = 1 or 2, J the layout's joints;
- ``fps`` scalar > 0;
- ``layout`` a protocol layout name (``protocol.layouts.LAYOUTS``: intergen22, sbu15, mediapipe33);
- optional ``valid`` (P, T, J) bool: False = not measured (never scored, never in a loss);
- optional ``text`` (the clip's intent sentence) and ``label`` (its class, for ``per_label``).

Joints that are not valid may hold any value, NaN included (they are replaced by the nearest
valid frame's value, or 0, so no NaN reaches a model). Every problem raises :class:`SpecError`
naming the file and the array.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from echo_model.data.spec import Params, SpecError
from echo_model.data.types import InteractionSequence
from protocol.layouts import LAYOUTS

REQUIRED = ("joints", "fps", "layout")
KNOWN = (*REQUIRED, "valid", "text", "label")


def _scalar_str(path: Path, arrays, key: str) -> str:
    value = arrays[key]
    if value.ndim != 0 or value.dtype.kind not in "US":
        raise SpecError(str(path), f"array {key!r} must be a string scalar, got dtype {value.dtype} shape {value.shape}")
    return str(value.item().decode() if isinstance(value.item(), bytes) else value.item())


def _fill_invalid(joints: np.ndarray) -> np.ndarray:
    """Replace non-finite entries of unmeasured joints by the nearest frame where they are finite (else 0)."""
    out = joints.copy()
    p, t, j = joints.shape[:3]
    finite = np.isfinite(joints).all(-1)
    for a in range(p):
        for k in range(j):
            bad = ~finite[a, :, k]
            if not bad.any():
                continue
            good = np.flatnonzero(~bad)
            if good.size == 0:
                out[a, :, k] = 0.0
                continue
            nearest = good[np.abs(np.arange(t)[:, None] - good[None]).argmin(axis=1)]
            out[a, bad, k] = joints[a, nearest[bad], k]
    return out


def load_file(path: Path) -> InteractionSequence:
    """One clip; raises SpecError(path, "array 'x': ...") for anything wrong."""
    try:
        arrays = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise SpecError(str(path), f"not a readable .npz file ({type(exc).__name__}: {exc})".replace("\n", " ")) from None
    with arrays:
        missing = [k for k in REQUIRED if k not in arrays.files]
        if missing:
            raise SpecError(str(path), f"missing array(s) {missing}; has {sorted(arrays.files)}")
        try:
            data = {k: arrays[k] for k in arrays.files if k in KNOWN}
        except ValueError as exc:  # object arrays need pickle
            raise SpecError(str(path), f"unreadable array ({exc}); save plain numeric/string arrays") from None
    layout_name = _scalar_str(path, data, "layout")
    layout = LAYOUTS.get(layout_name)
    if layout is None:
        raise SpecError(str(path), f"array 'layout': unknown layout {layout_name!r}; known: {sorted(LAYOUTS)}")
    joints = data["joints"]
    if joints.dtype.kind not in "fiu":
        raise SpecError(str(path), f"array 'joints': must be numeric, got dtype {joints.dtype}")
    if joints.ndim != 4 or joints.shape[0] not in (1, 2) or joints.shape[2:] != (layout.num_joints, 3):
        raise SpecError(str(path), f"array 'joints': must be (P in 1..2, T, {layout.num_joints}, 3) for layout "
                                   f"{layout_name}, got {joints.shape}")
    if joints.shape[1] < 2:
        raise SpecError(str(path), f"array 'joints': needs at least 2 frames, got {joints.shape[1]}")
    fps = data["fps"]
    if fps.ndim != 0 or fps.dtype.kind not in "fiu" or not np.isfinite(fps) or float(fps) <= 0:
        raise SpecError(str(path), f"array 'fps': must be a positive finite scalar, got {fps!r}")
    joints = joints.astype(np.float64)
    if "valid" in data:
        valid = data["valid"]
        if valid.dtype != np.bool_:
            raise SpecError(str(path), f"array 'valid': must be bool, got dtype {valid.dtype}")
        if valid.shape != joints.shape[:3]:
            raise SpecError(str(path), f"array 'valid': must be {joints.shape[:3]} (P, T, J), got {valid.shape}")
    else:
        valid = np.ones(joints.shape[:3], dtype=bool)
    finite = np.isfinite(joints).all(-1)
    if (valid & ~finite).any():
        a, t, k = np.argwhere(valid & ~finite)[0]
        raise SpecError(str(path), f"array 'joints': NaN/inf at person {a}, frame {t}, joint {k} marked valid "
                                   f"(mark it False in 'valid')")
    if np.abs(np.where(valid[..., None], joints, 0.0)).max(initial=0.0) > 100.0:
        raise SpecError(str(path), "array 'joints': coordinates beyond 100 m; joints must be in metres")
    joints = _fill_invalid(joints)
    out, out_valid = layout.convert(joints.astype(np.float32), valid)
    text = _scalar_str(path, data, "text") if "text" in data else ""
    label = _scalar_str(path, data, "label") if "label" in data else ""
    return InteractionSequence(
        name=path.stem, joints=out, valid=out_valid, fps=float(fps), text=text, label=label, source="npz",
        meta={"file": str(path), "layout": layout_name},
    )


def load_npz(target: str) -> list[InteractionSequence]:
    if not target:
        raise SpecError("npz:", "needs a path: npz:FILE.npz or npz:FOLDER")
    path = Path(target).expanduser()
    if path.is_dir():
        files = sorted(path.glob("*.npz"))
        if not files:
            raise SpecError(str(path), "folder holds no .npz files")
    elif path.is_file():
        files = [path]
    else:
        raise SpecError(str(path), "no such file or folder")
    return [load_file(f) for f in files]


def from_spec(target: str, params: Params) -> list[InteractionSequence]:
    """``npz:FILE.npz`` or ``npz:FOLDER`` (every ``*.npz`` in it, sorted by name)."""
    return load_npz(target)
