"""Synthetic generator: exact bone lengths, determinism, coverage, floor contact, contacts."""

from __future__ import annotations

import numpy as np
import pytest

from echo_model.data import synthetic
from echo_model.data.canonical import canonical_transform, canonicalize, facing_yaw
from echo_model.data.spec import SpecError, load
from protocol.layouts import J, bone_lengths

REQUIRED = {"handshake", "high_five", "hug", "wave", "handover", "push", "walk_together", "depart"}


@pytest.fixture(scope="module")
def seqs():
    return synthetic.generate(n=2 * len(synthetic.SCENARIOS), seed=7)


def test_coverage_and_texts(seqs):
    labels = {s.label for s in seqs}
    assert REQUIRED <= labels and labels == set(synthetic.SCENARIOS)
    for s in seqs:
        assert s.text == synthetic.SCENARIOS[s.label] and s.text
    assert synthetic.SCENARIOS["handshake"] == "two people shake hands"


def test_shapes_finite_valid(seqs):
    for s in seqs:
        assert s.joints.shape == (2, 120, 22, 3) and s.fps == 30.0
        assert np.isfinite(s.joints).all() and s.valid.all()


def test_bone_lengths_constant_per_person_and_bodies_vary(seqs):
    heights = []
    for s in seqs:
        bl = bone_lengths(s.joints)  # (2, T, 21)
        assert (bl.max(axis=1) - bl.min(axis=1)).max() < 1e-4, s.name
        assert (bl > 0.02).all()
        heights.extend(s.meta["heights_m"])
    assert np.ptp(heights) > 0.2


def test_floor_contact_every_frame(seqs):
    for s in seqs:
        lowest = s.joints[:, :, [J["l_ankle"], J["r_ankle"], J["l_foot"], J["r_foot"]], 1].min(axis=2)
        # grounding is smoothed over ~0.05 s: within a few cm of the floor, never deep below it
        assert lowest.max() < 0.04 and lowest.min() > -0.015, s.name
        assert abs(np.median(lowest)) < 5e-3, s.name
        assert np.median(s.joints[:, :, J["head"], 1]) > 1.2


def test_plausible_speeds_and_smoothness(seqs):
    for s in seqs:
        vel = np.diff(s.joints, axis=1) * s.fps
        speed = np.linalg.norm(vel, axis=-1)
        assert speed.max() < 12.0, s.name  # a punch peaks around 8-10 m/s
        root_speed = speed[:, :, J["pelvis"]]
        assert root_speed.max() < 3.5, s.name
        acc = np.linalg.norm(np.diff(vel, axis=1) * s.fps, axis=-1)
        assert acc[:, :, J["pelvis"]].max() < 15.0, s.name


def test_determinism_and_independence_of_n():
    a = synthetic.generate(n=5, seed=3)
    b = synthetic.generate(n=12, seed=3)[:5]
    c = synthetic.generate(n=5, seed=4)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.joints, y.joints)
        assert x.name == y.name
    assert not np.allclose(a[0].joints, c[0].joints)


def _min_dist(s, pa, ja, pb, jb):
    return float(np.linalg.norm(s.joints[pa, :, J[ja]] - s.joints[pb, :, J[jb]], axis=-1).min())


def test_planted_feet_do_not_skate():
    """While walking, a foot on the ground moves far slower than the body."""
    seqs = synthetic.generate(n=9, seed=2, scenarios=["approach", "walk_together", "depart"])
    foot_speed, root_speed = [], []
    for s in seqs:
        feet = s.joints[:, :, [J["l_foot"], J["r_foot"]]]
        v = np.linalg.norm(np.diff(feet[..., [0, 2]], axis=1), axis=-1) * s.fps
        rv = np.linalg.norm(np.diff(s.joints[:, :, J["pelvis"]][..., [0, 2]], axis=1), axis=-1) * s.fps
        planted = (feet[:, 1:, :, 1] < 0.01) & (rv > 0.5)[..., None]
        foot_speed.append(v[planted])
        root_speed.append(rv[rv > 0.5])
    assert np.median(np.concatenate(foot_speed)) < 0.25 * np.median(np.concatenate(root_speed))


def test_interactions_make_contact():
    seqs = synthetic.generate(n=6 * 3, seed=11, scenarios=["handshake", "high_five", "handover", "hug", "approach", "depart"])
    for s in seqs:
        pel = np.linalg.norm(s.joints[0, :, J["pelvis"]] - s.joints[1, :, J["pelvis"]], axis=-1)
        if s.label in ("handshake", "high_five", "handover"):
            assert _min_dist(s, 0, "r_wrist", 1, "r_wrist") < 0.06, s.name
        if s.label == "hug":
            assert pel.min() < 0.55 and _min_dist(s, 0, "r_wrist", 1, "spine3") < 0.2, s.name
        if s.label == "approach":
            assert pel[0] - pel[-1] > 1.5, s.name
        if s.label == "depart":
            assert pel[-1] - pel[0] > 1.5, s.name


def test_handshake_hand_height_and_wave_above_shoulder():
    hs, wave = synthetic.generate(n=2, seed=5, scenarios=["handshake", "wave"])
    i = np.argmin(np.linalg.norm(hs.joints[0, :, J["r_wrist"]] - hs.joints[1, :, J["r_wrist"]], axis=-1))
    assert 0.8 < hs.joints[0, i, J["r_wrist"], 1] < 1.3
    assert (wave.joints[0, :, J["r_wrist"], 1] > wave.joints[0, :, J["r_shoulder"], 1]).any()


def test_spec_and_canonical():
    seqs = load("synthetic?n=3&seed=2&fps=15&duration=2&canonical=1")
    assert len(seqs) == 3 and all(s.fps == 15 and s.num_frames == 30 for s in seqs)
    for s in seqs:
        root = s.joints[0, 0, J["pelvis"]]
        assert abs(root[0]) < 1e-5 and abs(root[2]) < 1e-5
        assert abs(facing_yaw(s.joints[0, 0])) < 1e-5
        assert s.joints[..., 1].min() == pytest.approx(0.0, abs=1e-5)  # canonical floor: lowest joint
    with pytest.raises(SpecError, match="scenarios: unknown"):
        load("synthetic?scenarios=dance")
    with pytest.raises(SpecError, match="n=0 must be >= 1"):
        load("synthetic?n=0")
    with pytest.raises(SpecError, match="no target"):
        load("synthetic:foo")


def test_canonical_transform_round_trip():
    s = synthetic.generate(n=1, seed=9, scenarios=["hug"])[0]
    tf = canonical_transform(s.joints)
    back = tf.inverse().apply(tf.apply(s.joints))
    np.testing.assert_allclose(back, s.joints, atol=1e-4)
    c = canonicalize(s)
    # rigid: inter-person distances unchanged
    d0 = np.linalg.norm(s.joints[0] - s.joints[1], axis=-1)
    d1 = np.linalg.norm(c.joints[0] - c.joints[1], axis=-1)
    np.testing.assert_allclose(d0, d1, atol=1e-4)
    assert "canonical" in c.meta
