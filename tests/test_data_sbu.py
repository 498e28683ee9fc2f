"""SBU Kinect loader: parsing, geometry, masks, the fixed actor-pair split."""

from __future__ import annotations

import numpy as np
import pytest

from echo_model.data import sbu
from echo_model.data.spec import SpecError, load
from protocol.layouts import J, SBU15

SBU_DIR = sbu.default_dir()
needs_sbu = pytest.mark.skipif(not SBU_DIR.is_dir(), reason=f"SBU Kinect data not found at {SBU_DIR}")


def _line(frame: int, values: np.ndarray) -> str:
    return ",".join([str(frame)] + [f"{v:.6f}" for v in values.ravel()])


def _write_clip(root, pair="s01s02", cls="05", take="001", frames=6, seed=0):
    """A synthetic clip in the raw SBU format: two upright people, 1 m apart, 1.3 m from the camera."""
    rng = np.random.default_rng(seed)
    # metres in the (left, up, away) frame, joint order of SBU15
    body = np.array([
        [0, 1.60, 0], [0, 1.40, 0], [0, 1.15, 0], [0.18, 1.40, 0], [0.25, 1.15, 0], [0.28, 0.90, 0],
        [-0.18, 1.40, 0], [-0.25, 1.15, 0], [-0.28, 0.90, 0], [0.10, 0.90, 0], [0.10, 0.48, 0],
        [0.10, 0.05, 0], [-0.10, 0.90, 0], [-0.10, 0.48, 0], [-0.10, 0.05, 0]])
    lines = []
    for t in range(frames):
        people = []
        for dx in (0.5, -0.5):
            p = body + np.array([dx, -0.9, 2.5]) + 0.002 * rng.standard_normal(body.shape)
            raw = np.stack([(1280 - 1000 * p[:, 0]) / 2560, (960 - 1000 * p[:, 1]) / 1920, 1000 * p[:, 2] / 1280], -1)
            people.append(raw)
        lines.append(_line(100 + t, np.stack(people)))
    d = root / pair / cls / take
    d.mkdir(parents=True, exist_ok=True)
    (d / "skeleton_pos.txt").write_text("\n".join(lines) + "\n")
    return d / "skeleton_pos.txt"


def test_parse_and_geometry_on_written_clip(tmp_path):
    _write_clip(tmp_path, frames=8)
    (seq,) = load(f"sbu:{tmp_path}")
    assert seq.joints.shape == (2, 8, 22, 3) and seq.fps == 15.0
    assert seq.text == "two people shake hands" and seq.label == "shaking_hands"
    # untilted input: tilt estimate ~0, floor at the lowest ankle
    assert abs(seq.meta["tilt_deg"]) < 1.0
    assert seq.joints[:, :, [J["l_ankle"], J["r_ankle"]], 1].min() == pytest.approx(0.0, abs=1e-5)
    assert np.median(seq.joints[:, :, J["head"], 1]) == pytest.approx(1.55, abs=0.02)
    # person A is on the image left = +X
    assert seq.joints[0, :, J["pelvis"], 0].mean() > seq.joints[1, :, J["pelvis"], 0].mean()
    # masks: derived joints and the Kinect "foot" are invalid, measured ones valid
    assert not seq.valid[:, :, [J["pelvis"], J["spine1"], J["spine3"], J["l_collar"], J["l_foot"]]].any()
    assert seq.valid[:, :, [J["head"], J["l_wrist"], J["r_knee"], J["l_ankle"]]].all()
    assert seq.valid.sum(-1).max() == SBU15.measured.sum()


def test_tilt_is_removed(tmp_path):
    path = _write_clip(tmp_path, frames=5)
    rows = np.loadtxt(path, delimiter=",")
    m = sbu.to_metres(rows[:, 1:].reshape(-1, 2, 15, 3))
    a = np.radians(9.0)
    tilted = m @ sbu.rotation_x(a).T
    assert np.degrees(sbu.estimate_tilt([tilted]) - sbu.estimate_tilt([m])) == pytest.approx(-9.0, abs=1e-6)
    raw = np.stack([(1280 - 1000 * tilted[..., 0]) / 2560, (960 - 1000 * tilted[..., 1]) / 1920, 1000 * tilted[..., 2] / 1280], -1)
    path.write_text("\n".join(_line(i, r) for i, r in enumerate(raw)) + "\n")
    (seq,) = load(f"sbu:{tmp_path}")
    up = seq.joints[:, :, J["neck"]] - 0.5 * (seq.joints[:, :, J["l_hip"]] + seq.joints[:, :, J["r_hip"]])
    up = up.reshape(-1, 3).mean(0)
    assert abs(np.degrees(np.arctan2(up[2], up[1]))) < 1e-3


def test_malformed_line_names_file_and_line(tmp_path):
    path = _write_clip(tmp_path, frames=4)
    lines = path.read_text().splitlines()
    lines[2] = ",".join(lines[2].split(",")[:50])
    path.write_text("\n".join(lines))
    with pytest.raises(SpecError, match=r"skeleton_pos.txt.*line 3: expected 91"):
        load(f"sbu:{tmp_path}")
    lines[2] = lines[1].replace("0.", "x.", 1)
    path.write_text("\n".join(lines))
    with pytest.raises(SpecError, match="line 3: non-numeric"):
        load(f"sbu:{tmp_path}")


def test_root_may_be_dataset_folder_or_one_pair(tmp_path):
    _write_clip(tmp_path / "SBU", pair="s01s02", cls="01")
    _write_clip(tmp_path / "SBU", pair="s03s04", cls="02")
    assert len(load(f"sbu:{tmp_path}")) == 2
    (seq,) = load(f"sbu:{tmp_path / 'SBU' / 's03s04'}")
    assert seq.label == "departing" and seq.meta["split"] == "test"


def test_bad_dirs_and_pairs(tmp_path):
    with pytest.raises(SpecError, match="not found"):
        load(f"sbu:{tmp_path / 'nope'}")
    with pytest.raises(SpecError, match="no sAAsBB"):
        load(f"sbu:{tmp_path}")
    _write_clip(tmp_path)
    with pytest.raises(SpecError, match=r"s09s08.*not found"):
        load(f"sbu:{tmp_path}?pairs=s09s08")
    with pytest.raises(SpecError, match="split='dev'"):
        load(f"sbu:{tmp_path}?split=dev")


def test_split_constants_are_disjoint_and_cover_all_classes():
    assert not set(sbu.TEST_PAIRS) & set(sbu.VAL_PAIRS)
    assert sbu.split_of("s03s04") == "test" and sbu.split_of("s02s07") == "val" and sbu.split_of("s01s02") == "train"


@needs_sbu
@pytest.mark.needs_sbu
def test_real_data_split():
    train = load("sbu?split=train")
    test = load("sbu?split=test")
    val = load("sbu?split=val")
    assert len(train) + len(test) + len(val) == 229
    train_pairs = {s.meta["pair"] for s in train}
    assert not train_pairs & set(sbu.TEST_PAIRS) and not train_pairs & set(sbu.VAL_PAIRS)
    assert {s.meta["pair"] for s in test} == set(sbu.TEST_PAIRS)
    assert {s.label for s in test} == {lab for lab, _ in sbu.CLASSES.values()}
    for s in test + val + train:
        assert np.isfinite(s.joints).all()


@needs_sbu
@pytest.mark.needs_sbu
def test_real_data_geometry():
    seqs = load("sbu?pairs=s01s02,s05s02")
    assert {s.meta["pair"] for s in seqs} == {"s01s02", "s05s02"}
    for s in seqs:
        assert 5 < abs(s.meta["tilt_deg"]) < 15  # NOTICE: about 9 degrees
    heads = np.concatenate([s.joints[:, :, J["head"], 1].ravel() for s in seqs])
    assert 1.3 < np.median(heads) < 1.7
    ankles = np.concatenate([s.joints[:, :, J["l_ankle"], 1].ravel() for s in seqs])
    assert 0.0 <= np.median(ankles) < 0.2
    # handshakes: right wrists meet
    shakes = [s for s in seqs if s.label == "shaking_hands"]
    closest = [np.linalg.norm(s.joints[0, :, J["r_wrist"]] - s.joints[1, :, J["r_wrist"]], axis=-1).min() for s in shakes]
    assert np.median(closest) < 0.12


@needs_sbu
@pytest.mark.needs_sbu
def test_real_data_is_right_handed():
    """In handshakes each person's forward, (l_hip - r_hip) x up, points at the partner.

    A left-handed (mirrored) frame would flip it; this is what the axis choice rests on.
    """
    seqs = [s for s in load("sbu?pairs=s01s02,s02s06,s03s04,s06s04") if s.label == "shaking_hands"]
    assert seqs
    for s in seqs:
        j = s.joints
        across = j[:, :, J["l_hip"]] - j[:, :, J["r_hip"]]
        fwd = np.cross(across, np.array([0.0, 1.0, 0.0]))
        to_other = j[::-1, :, J["pelvis"]] - j[:, :, J["pelvis"]]
        assert ((fwd * to_other).sum(-1) > 0).mean() > 0.9, s.name
