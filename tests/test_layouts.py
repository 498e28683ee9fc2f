"""Skeleton layouts: maps into intergen22, measured vs derived masks, bones."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.errors import ProtocolError
from protocol.layouts import (
    INTERGEN22,
    INTERGEN22_BONES,
    INTERGEN22_CHAINS,
    INTERGEN22_JOINTS,
    LAYOUTS,
    MEDIAPIPE33,
    SBU15,
    Layout,
    bone_lengths,
    get_layout,
)

J = {n: i for i, n in enumerate(INTERGEN22_JOINTS)}


def _random(layout: Layout, *batch: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(*batch, layout.num_joints, 3)).astype(np.float32)


def test_intergen22_is_the_smpl_order():
    assert INTERGEN22_JOINTS == (
        "pelvis", "l_hip", "r_hip", "spine1", "l_knee", "r_knee", "spine2", "l_ankle", "r_ankle", "spine3",
        "l_foot", "r_foot", "neck", "l_collar", "r_collar", "head", "l_shoulder", "r_shoulder", "l_elbow",
        "r_elbow", "l_wrist", "r_wrist",
    )
    x = _random(INTERGEN22, 4)
    out, valid = INTERGEN22.convert(x)
    np.testing.assert_array_equal(out, x)
    assert valid.all() and INTERGEN22.measured.all()


def test_bones_come_from_the_chains_and_form_a_tree():
    assert len(INTERGEN22_BONES) == 21
    expected = [(c[i], c[i + 1]) for c in INTERGEN22_CHAINS for i in range(len(c) - 1)]
    assert list(INTERGEN22_BONES) == expected
    children = [c for _, c in INTERGEN22_BONES]
    assert sorted(children) == list(range(1, 22))  # every joint but the pelvis has exactly one parent
    assert INTERGEN22_BONES[0] == (0, 2) and (20 in children and 21 in children)


def test_bone_lengths():
    x = np.zeros((3, 22, 3), np.float32)
    x[:, J["l_hip"]] = [0.1, 0.0, 0.0]
    lengths = bone_lengths(x)
    assert lengths.shape == (3, 21)
    pelvis_lhip = INTERGEN22_BONES.index((J["pelvis"], J["l_hip"]))
    np.testing.assert_allclose(lengths[:, pelvis_lhip], 0.1, rtol=1e-6)
    assert np.count_nonzero(lengths[0]) == 2  # pelvis->l_hip and l_hip->l_knee


SBU_MEASURED = {"l_hip", "r_hip", "l_knee", "r_knee", "spine2", "l_ankle", "r_ankle", "neck", "head",
                "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist"}
MP_MEASURED = {"l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle", "l_foot", "r_foot",
               "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist"}


@pytest.mark.parametrize("layout, measured", [(SBU15, SBU_MEASURED), (MEDIAPIPE33, MP_MEASURED)], ids=["sbu15", "mediapipe33"])
def test_measured_versus_derived_masks(layout, measured):
    got = {INTERGEN22_JOINTS[i] for i in np.flatnonzero(layout.measured)}
    assert got == measured
    out, valid = layout.convert(_random(layout))
    assert {INTERGEN22_JOINTS[i] for i in np.flatnonzero(valid)} == measured  # derived never reported valid
    assert np.isfinite(out).all()  # ... but still filled, so the model sees a full skeleton


def test_sbu15_map():
    x = _random(SBU15, 5)
    s = {n: i for i, n in enumerate(SBU15.joints)}
    out, _ = SBU15.convert(x)
    np.testing.assert_allclose(out[:, J["pelvis"]], (x[:, s["l_hip"]] + x[:, s["r_hip"]]) / 2, atol=1e-6)
    np.testing.assert_array_equal(out[:, J["l_wrist"]], x[:, s["l_hand"]])
    np.testing.assert_array_equal(out[:, J["r_wrist"]], x[:, s["r_hand"]])
    np.testing.assert_array_equal(out[:, J["l_ankle"]], x[:, s["l_foot"]])
    np.testing.assert_array_equal(out[:, J["spine2"]], x[:, s["torso"]])
    np.testing.assert_array_equal(out[:, J["head"]], x[:, s["head"]])
    np.testing.assert_allclose(out[:, J["l_collar"]], (x[:, s["neck"]] + x[:, s["l_shoulder"]]) / 2, atol=1e-6)
    # Kinect's foot is an ankle: intergen's foot copies it but is flagged as an approximation.
    np.testing.assert_array_equal(out[:, J["l_foot"]], x[:, s["l_foot"]])
    assert not SBU15.measured[J["l_foot"]] and "l_foot" in SBU15.approximations


def test_mediapipe33_map():
    x = _random(MEDIAPIPE33, 2)
    m = {n: i for i, n in enumerate(MEDIAPIPE33.joints)}
    out, _ = MEDIAPIPE33.convert(x)
    hips = (x[:, m["left_hip"]] + x[:, m["right_hip"]]) / 2
    shoulders = (x[:, m["left_shoulder"]] + x[:, m["right_shoulder"]]) / 2
    np.testing.assert_allclose(out[:, J["pelvis"]], hips, atol=1e-6)
    np.testing.assert_allclose(out[:, J["neck"]], shoulders, atol=1e-6)
    np.testing.assert_allclose(out[:, J["spine2"]], (hips + shoulders) / 2, atol=1e-6)
    np.testing.assert_allclose(out[:, J["head"]], (x[:, m["left_ear"]] + x[:, m["right_ear"]]) / 2, atol=1e-6)
    np.testing.assert_array_equal(out[:, J["l_wrist"]], x[:, m["left_wrist"]])
    np.testing.assert_array_equal(out[:, J["r_foot"]], x[:, m["right_foot_index"]])
    assert len(MEDIAPIPE33.joints) == 33


def test_weights_are_affine_so_translation_commutes():
    for layout in LAYOUTS.values():
        x = _random(layout, 3)
        shift = np.array([1.0, -2.0, 0.5], np.float32)
        a, _ = layout.convert(x + shift)
        b, _ = layout.convert(x)
        np.testing.assert_allclose(a, b + shift, atol=1e-5)


def test_invalid_source_joints_invalidate_their_targets():
    s = {n: i for i, n in enumerate(SBU15.joints)}
    x = _random(SBU15, 2)
    valid = np.ones((2, 15), bool)
    valid[1, s["l_hand"]] = False
    valid[0, s["head"]] = False
    _, out_valid = SBU15.convert(x, valid)
    assert out_valid.shape == (2, 22)
    assert not out_valid[1, J["l_wrist"]] and out_valid[0, J["l_wrist"]]
    assert not out_valid[0, J["head"]] and out_valid[1, J["head"]]
    assert out_valid[0, J["r_wrist"]]


def test_convert_checks_shapes():
    with pytest.raises(ProtocolError) as info:
        SBU15.convert(np.zeros((22, 3)))
    assert info.value.field == "joints" and "sbu15" in info.value.reason
    with pytest.raises(ProtocolError) as info:
        SBU15.convert(np.zeros((4, 15, 3)), np.ones((4, 14), bool))
    assert info.value.field == "valid"


def test_get_layout():
    assert get_layout("sbu15") is SBU15 and set(LAYOUTS) == {"intergen22", "sbu15", "mediapipe33"}
    with pytest.raises(ProtocolError) as info:
        get_layout("openpose25")
    assert info.value.field == "layout" and "openpose25" in info.value.reason


def test_layout_definitions_are_checked():
    rules = {n: ((n, 1.0),) for n in INTERGEN22_JOINTS[:-1]}
    with pytest.raises(ValueError, match="no rule"):
        Layout("broken", INTERGEN22_JOINTS, rules)
    rules = {n: ((n, 1.0),) for n in INTERGEN22_JOINTS} | {"pelvis": (("l_hip", 0.5), ("r_hip", 0.4))}
    with pytest.raises(ValueError, match="sum to 1"):
        Layout("broken", INTERGEN22_JOINTS, rules)
