"""InterGen (InterHuman) loader, reading the dataset exactly as it ships.

Layout under ROOT::

    motions_processed/person1/<id>.npy   (T, 492) float, per frame
    motions_processed/person2/<id>.npy   (T, 492)
    annots/<id>.txt                      three descriptions, one per line
    split/train.txt, val.txt, test.txt   one id per line
    ignore_list.txt                      optional: ids to leave out

Only the first 66 columns are used: 22 joint positions (SMPL order = intergen22), metres,
Z up; they are turned to Y up with (x, y, z) -> (x, z, -y) (a proper rotation, so the frame
stays right-handed). 30 fps. The pair is put into the canonical frame of canonical.py (floor
y = 0, person 1's pelvis at the origin facing +Z at frame 0, person 2 in the same frame).
The dataset is not redistributable and not in this repository.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from echo_model.data.canonical import canonicalize
from echo_model.data.spec import Params, SpecError
from echo_model.data.types import InteractionSequence

log = logging.getLogger("echo_model.data.intergen")

FPS = 30.0
NUM_COLUMNS = 492
SPLITS = ("train", "val", "test")
# Z-up (x, y, z) -> Y-up (x, z, -y): p_yup = p_zup @ Z_TO_Y.T
Z_TO_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _read_ids(path: Path) -> list[str]:
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise SpecError(str(path), f"cannot read: {exc.strerror or exc}") from None
    return [ln.strip() for ln in lines if ln.strip()]


def read_motion(path: Path) -> np.ndarray:
    """One person's ``<id>.npy`` -> (T, 22, 3) float32 positions, Y up."""
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except FileNotFoundError:
        raise SpecError(str(path), "motion file not found") from None
    except (OSError, ValueError) as exc:
        raise SpecError(str(path), f"unreadable .npy ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] != NUM_COLUMNS:
        raise SpecError(str(path), f"expected shape (T, {NUM_COLUMNS}), got {arr.shape}")
    if arr.shape[0] < 1:
        raise SpecError(str(path), "no frames")
    pos = np.asarray(arr[:, :66], dtype=np.float64).reshape(-1, 22, 3)
    if not np.isfinite(pos).all():
        raise SpecError(str(path), "non-finite joint positions")
    return (pos @ Z_TO_Y.T).astype(np.float32)


def read_annotation(path: Path) -> list[str]:
    try:
        texts = [ln.strip() for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
    except FileNotFoundError:
        raise SpecError(str(path), "annotation file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(str(path), f"unreadable annotation ({exc})") from None
    if not texts:
        raise SpecError(str(path), "annotation file is empty")
    return texts


def list_ids(root: Path, split: str | None = None) -> list[str]:
    """Clip ids of ``split`` (all person1 motions if None), minus ``ignore_list.txt``."""
    motions = root / "motions_processed" / "person1"
    if not motions.is_dir():
        raise SpecError(str(root), "not an InterGen root (no motions_processed/person1/)")
    if split is None:
        ids = sorted((p.stem for p in motions.glob("*.npy")), key=_id_key)
    else:
        if split not in SPLITS:
            raise SpecError(str(root), f"split={split!r} must be one of {list(SPLITS)}")
        split_file = root / "split" / f"{split}.txt"
        if not split_file.is_file():
            raise SpecError(str(split_file), "split file not found")
        ids = _read_ids(split_file)
    ignore = root / "ignore_list.txt"
    if ignore.is_file():
        skip = set(_read_ids(ignore))
        ids = [i for i in ids if i not in skip]
    return ids


def _id_key(clip_id: str) -> tuple[int, int | str]:
    return (0, int(clip_id)) if clip_id.isdigit() else (1, clip_id)


def load_clip(root: Path, clip_id: str, canonical: bool = True) -> InteractionSequence:
    p1 = read_motion(root / "motions_processed" / "person1" / f"{clip_id}.npy")
    p2 = read_motion(root / "motions_processed" / "person2" / f"{clip_id}.npy")
    if p1.shape[0] != p2.shape[0]:
        raise SpecError(str(root / "motions_processed" / "person2" / f"{clip_id}.npy"),
                        f"{p2.shape[0]} frames but person1 has {p1.shape[0]}")
    texts = read_annotation(root / "annots" / f"{clip_id}.txt")
    joints = np.stack([p1, p2])
    seq = InteractionSequence(
        name=f"intergen/{clip_id}", joints=joints, valid=np.ones(joints.shape[:3], dtype=bool), fps=FPS,
        text=texts[0], label="", source="intergen", meta={"id": clip_id, "texts": texts, "root": str(root)},
    )
    return canonicalize(seq) if canonical else seq


def load_intergen(root: Path | str, split: str | None = None, limit: int | None = None,
                  canonical: bool = True) -> list[InteractionSequence]:
    root = Path(root)
    if not root.is_dir():
        raise SpecError(str(root), "InterGen root folder not found")
    ids = list_ids(root, split)
    if limit is not None:
        ids = ids[:limit]
    return [load_clip(root, i, canonical) for i in ids]


def from_spec(target: str, params: Params) -> list[InteractionSequence]:
    """``intergen:ROOT[?split=train|val|test][&limit=N][&canonical=1]``."""
    if not target:
        raise SpecError(params.spec, "intergen needs a root folder: intergen:ROOT")
    split = params.get_str("split", None, SPLITS)
    limit = params.get_int("limit", None, minimum=1)
    canonical = params.get_bool("canonical", True)
    params.finish()
    return load_intergen(Path(target).expanduser(), split, limit, canonical)
