"""SBU Kinect Interaction v2.0 (clean set) skeletons -> intergen22 sequences.

Raw format (see the dataset's NOTICE.md): ``SBU/sAAsBB/CC/NNN/skeleton_pos.txt``, one line
per frame: ``frame, A1x, A1y, A1z, ..., A15z, B1x, ..., B15z`` (91 values), 15 fps.

Geometry, in order:
1. Units: X = 1280 - 2560 x, Y = 960 - 1920 y, Z = 1280 z (mm), then /1000 -> metres.
   Handedness: x grows to the image right, so X grows to the image *left*; with Y up and Z
   away from the camera, (left, up, away) is already right-handed (left x up = away). We
   checked it on the data: with these axes each person's forward, (l_hip - r_hip) x up,
   points at the other person in the handshake clips, so no flip.
2. Camera tilt (~9 deg about the camera's X axis): estimated per actor-pair folder (one
   recording session) as the rotation about X that makes the mean pelvis->neck vector over all
   its clips vertical. Per clip would be biased by leaning (pushing, hugging).
3. Floor: y = 0 at the lowest foot/ankle over the clip (both persons).
4. Layout: protocol.layouts.SBU15 -> intergen22; derived joints (pelvis, spines, collars)
   and the Kinect "foot" (really an ankle) copied into l_foot/r_foot are masked invalid.
x/z stay in the camera's ground frame (people are ~1.5-3 m in front of it).
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from echo_model.data.spec import SHARED_ENV, Params, SpecError, shared_dir
from echo_model.data.types import InteractionSequence
from protocol.layouts import J, SBU15

log = logging.getLogger("echo_model.data.sbu")

FPS = 15.0
NUM_VALUES = 91  # frame + 2 persons x 15 joints x 3

# class folder -> (label, intent text)
CLASSES: dict[str, tuple[str, str]] = {
    "01": ("approaching", "two people approach each other"),
    "02": ("departing", "two people walk away from each other"),
    "03": ("kicking", "one person kicks the other"),
    "04": ("pushing", "one person pushes the other"),
    "05": ("shaking_hands", "two people shake hands"),
    "06": ("hugging", "two people hug"),
    "07": ("exchanging", "two people exchange an object"),
    "08": ("punching", "one person punches the other"),
}

# Fixed split by actor pair (docs/data.md). s04s03 is the same two actors as s03s04 with
# roles swapped, so it is held out with it. s03s04 and s06s04 contain all 8 classes.
TEST_PAIRS: tuple[str, ...] = ("s03s04", "s04s03", "s05s02", "s06s04")
VAL_PAIRS: tuple[str, ...] = ("s02s07",)
SPLITS = ("train", "val", "test")

_PAIR_RE = re.compile(r"^s\d\ds\d\d$")
_FOOT_JOINTS = [J["l_ankle"], J["r_ankle"], J["l_foot"], J["r_foot"]]


def default_dir() -> Path:
    """``<repo>/../shared/data/sbu_kinect/SBU`` (``$ECHO_HRI_SHARED`` moves ``shared``)."""
    return shared_dir() / "data" / "sbu_kinect" / "SBU"


def _missing_folder_hint(explicit: bool) -> str:
    """What to do when the SBU folder is not there, in the user's terms (which variable, which spec)."""
    if explicit:
        return ("SBU folder not found (it should hold sAAsBB/CC/NNN/skeleton_pos.txt); check the path, or write "
                f"plain 'sbu' to use ${SHARED_ENV}/data/sbu_kinect/SBU")
    env = os.environ.get(SHARED_ENV)
    where = f"${SHARED_ENV} is {env!r}" if env else f"${SHARED_ENV} is not set, so ../shared beside the checkout is used"
    return (f"SBU folder not found ({where}); set ${SHARED_ENV} to the folder that holds data/sbu_kinect, "
            "or name the folder: 'sbu:/path/to/SBU'")


def split_of(pair: str) -> str:
    """The split an actor pair folder (``sAAsBB``) belongs to."""
    if pair in TEST_PAIRS:
        return "test"
    if pair in VAL_PAIRS:
        return "val"
    return "train"


def read_skeleton_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Parse one ``skeleton_pos.txt`` -> (frame numbers (T,), raw values (T, 2, 15, 3)).

    Raises SpecError naming the file and the 1-based line number of the first bad line.
    """
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise SpecError(str(path), f"cannot read: {exc.strerror or exc}") from None
    frames, rows = [], []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split(",")
        if len(parts) != NUM_VALUES:
            raise SpecError(str(path), f"line {lineno}: expected {NUM_VALUES} comma-separated values, got {len(parts)}")
        try:
            values = np.array([float(p) for p in parts], dtype=np.float64)
        except ValueError:
            raise SpecError(str(path), f"line {lineno}: non-numeric value") from None
        if not np.isfinite(values).all():
            raise SpecError(str(path), f"line {lineno}: non-finite value")
        frames.append(int(values[0]))
        rows.append(values[1:])
    if not rows:
        raise SpecError(str(path), "no frames")
    return np.asarray(frames, dtype=np.int64), np.stack(rows).reshape(-1, 2, 15, 3)


def to_metres(raw: np.ndarray) -> np.ndarray:
    """Normalised SBU values (..., 3) -> metres in a right-handed (left, up, away) camera frame."""
    out = np.empty(raw.shape, dtype=np.float64)
    out[..., 0] = (1280.0 - 2560.0 * raw[..., 0]) / 1000.0
    out[..., 1] = (960.0 - 1920.0 * raw[..., 1]) / 1000.0
    out[..., 2] = 1280.0 * raw[..., 2] / 1000.0
    return out


def rotation_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def estimate_tilt(clips_m: list[np.ndarray]) -> float:
    """Angle (rad) about X that makes the mean pelvis->neck vector of ``clips_m`` vertical.

    clips_m: list of (T, 2, 15, 3) metre arrays. Rotating by the returned angle with
    :func:`rotation_x` maps the mean up-vector onto +Y.
    """
    ups = []
    for c in clips_m:
        pelvis = 0.5 * (c[..., 9, :] + c[..., 12, :])
        ups.append((c[..., 1, :] - pelvis).reshape(-1, 3))
    u = np.concatenate(ups).mean(axis=0)
    # R_x(a) @ (0, uy, uz) has z' = uy sin a + uz cos a = 0.
    return float(-np.arctan2(u[2], u[1]))


@dataclass(frozen=True)
class _Clip:
    pair: str
    cls: str
    take: str
    path: Path


def _find_clips(pair_dir: Path) -> list[_Clip]:
    clips = []
    for cls_dir in sorted(p for p in pair_dir.iterdir() if p.is_dir()):
        if cls_dir.name not in CLASSES:
            log.warning("%s: unknown class folder, ignored", cls_dir)
            continue
        for take_dir in sorted(p for p in cls_dir.iterdir() if p.is_dir()):
            f = take_dir / "skeleton_pos.txt"
            if f.is_file():
                clips.append(_Clip(pair_dir.name, cls_dir.name, take_dir.name, f))
    return clips


def load_pair(pair_dir: Path) -> list[InteractionSequence]:
    """Every clip of one actor-pair folder, tilt-corrected with one angle for the folder."""
    clips = _find_clips(pair_dir)
    if not clips:
        raise SpecError(str(pair_dir), "no CC/NNN/skeleton_pos.txt clips in this actor-pair folder")
    parsed = [read_skeleton_file(c.path) for c in clips]
    metres = [to_metres(raw) for _, raw in parsed]
    tilt = estimate_tilt(metres)
    rot = rotation_x(tilt)
    seqs = []
    for clip, (frames, _), m in zip(clips, parsed, metres):
        m = m @ rot.T  # (T, 2, 15, 3)
        joints, valid = SBU15.convert(np.transpose(m, (1, 0, 2, 3)).astype(np.float32))
        floor = float(joints[:, :, _FOOT_JOINTS, 1].min())
        joints[..., 1] -= floor
        label, text = CLASSES[clip.cls]
        seqs.append(InteractionSequence(
            name=f"sbu/{clip.pair}/{clip.cls}/{clip.take}",
            joints=joints, valid=valid, fps=FPS, text=text, label=label, source="sbu",
            meta={"pair": clip.pair, "class": clip.cls, "take": clip.take, "path": str(clip.path),
                  "split": split_of(clip.pair), "tilt_deg": float(np.degrees(tilt)), "floor_m": floor,
                  "first_frame": int(frames[0])},
        ))
    return seqs


def load_sbu(root: Path | str | None = None, pairs: list[str] | None = None, split: str | None = None) -> list[InteractionSequence]:
    """Load SBU clips from ``root`` (the ``SBU`` folder, its parent, or one ``sAAsBB`` folder).

    ``pairs`` keeps only those actor-pair folders, ``split`` only pairs of that split.
    """
    explicit = root is not None
    root = Path(root) if explicit else default_dir()
    if not root.is_dir():
        raise SpecError(str(root), _missing_folder_hint(explicit))
    if split is not None and split not in SPLITS:
        raise SpecError(str(root), f"split={split!r} must be one of {list(SPLITS)}")
    if not _PAIR_RE.match(root.name) and (root / "SBU").is_dir():
        root = root / "SBU"  # the dataset folder (sbu_kinect) instead of its SBU/ subfolder
    if _PAIR_RE.match(root.name):
        pair_dirs = [root]
    else:
        pair_dirs = sorted(p for p in root.iterdir() if p.is_dir() and _PAIR_RE.match(p.name))
        if not pair_dirs:
            raise SpecError(str(root), "no sAAsBB actor-pair folders")
    if pairs is not None:
        known = {p.name for p in pair_dirs}
        unknown = [p for p in pairs if p not in known]
        if unknown:
            raise SpecError(str(root), f"actor pair(s) {unknown} not found; available: {sorted(known)}")
        pair_dirs = [p for p in pair_dirs if p.name in pairs]
    if split is not None:
        pair_dirs = [p for p in pair_dirs if split_of(p.name) == split]
    seqs: list[InteractionSequence] = []
    for pair_dir in pair_dirs:
        seqs.extend(load_pair(pair_dir))
    return seqs


def from_spec(target: str, params: Params) -> list[InteractionSequence]:
    """``sbu[:DIR][?pairs=s01s02,s03s04][&split=train|val|test]``."""
    pairs = params.get_list("pairs")
    split = params.get_str("split", None, SPLITS)
    params.finish()
    return load_sbu(Path(target).expanduser() if target else None, pairs=pairs, split=split)
