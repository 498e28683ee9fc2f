"""Losses on hand-computed cases."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from echo_model.forecast.losses import LossWeights, bone_loss, bone_lengths, echo_loss, interaction_loss, joint_weights, pose_mse
from protocol.layouts import bone_lengths as np_bone_lengths


def test_pose_mse_one_joint_off_by_3_4_0():
    true = torch.zeros(1, 1, 2, 22, 3)
    pred = true.clone()
    pred[0, 0, 1, 5] = torch.tensor([0.3, 0.4, 0.0])  # squared error 0.25 on one joint
    all_valid = torch.ones(1, 1, 2, 22, dtype=torch.bool)
    assert pose_mse(pred, true, all_valid).item() == pytest.approx(0.25 / 44)
    only = torch.zeros_like(all_valid)
    only[0, 0, 1, 5] = True
    assert pose_mse(pred, true, only).item() == pytest.approx(0.25)
    # An invalid joint with a huge error is ignored.
    pred[0, 0, 0, 7] = 100.0
    assert pose_mse(pred, true, only).item() == pytest.approx(0.25)


def test_filled_joints_weighted_in_real_frames_only():
    valid = torch.tensor([[True, False, False], [False, False, False]])  # frame 2 is padding
    w = joint_weights(valid, 0.5)
    assert w.tolist() == [[1.0, 0.5, 0.5], [0.0, 0.0, 0.0]]
    assert joint_weights(valid, 0.0).tolist() == [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    pred = torch.zeros(2, 3, 3)
    true = torch.zeros(2, 3, 3)
    true[0, 1, 0] = 1.0  # filled joint, error 1
    true[1, :, 0] = 9.0  # padding frame, ignored
    # (1 * 0 + 0.5 * 1 + 0.5 * 0) / (1 + 0.5 + 0.5)
    assert pose_mse(pred, true, valid, filled=0.5).item() == pytest.approx(0.25)


def test_interaction_loss_distance_matrix():
    true = torch.zeros(1, 2, 1, 22, 3)
    true[:, 1, ..., 0] = 1.0  # person 1 one metre along x: every distance is 1
    pred = true.clone()
    pred[:, 1, ..., 0] = 3.0  # predicted distances 3 -> squared error 4 everywhere
    valid = torch.ones(1, 2, 1, 22, dtype=torch.bool)
    assert interaction_loss(pred, true, valid).item() == pytest.approx(4.0)
    assert interaction_loss(true, true, valid).item() == pytest.approx(0.0)
    # Shifting both persons together keeps every distance: zero loss.
    assert interaction_loss(true + 5.0, true, valid).item() == pytest.approx(0.0, abs=1e-6)
    # Only pairs with both joints valid count.
    pred2 = true.clone()
    pred2[0, 1, 0, 3, 0] = 2.0  # person 1 joint 3 moves to distance 2 from all of person 0
    v = valid.clone()
    assert interaction_loss(pred2, true, v).item() == pytest.approx(22 * 1.0 / (22 * 22))
    v[0, 1, 0, 3] = False
    assert interaction_loss(pred2, true, v).item() == pytest.approx(0.0)
    assert interaction_loss(pred[:, :1], true[:, :1], valid[:, :1]).item() == 0.0


def _random_skeleton(seed=0):
    rng = np.random.default_rng(seed)
    return torch.from_numpy(rng.normal(size=(22, 3)).astype(np.float32) * 0.3)


def test_bone_lengths_match_protocol():
    x = _random_skeleton()
    assert np.allclose(bone_lengths(x).numpy(), np_bone_lengths(x.numpy()), atol=1e-6)


def test_bone_loss_doubled_skeleton():
    pose = _random_skeleton(1)
    obs = pose.expand(1, 1, 4, 22, 3).clone()
    pred = (pose * 2).expand(1, 1, 3, 22, 3).clone()  # every bone twice as long
    ov = torch.ones(1, 1, 4, 22, dtype=torch.bool)
    fv = torch.ones(1, 1, 3, 22, dtype=torch.bool)
    lengths = np_bone_lengths(pose.numpy())
    assert bone_loss(pred, obs, ov, fv).item() == pytest.approx(float(np.mean(lengths ** 2)), rel=1e-5)
    assert bone_loss(obs[:, :, :3], obs, ov, fv).item() == pytest.approx(0.0, abs=1e-10)


def test_bone_loss_masks_bones_with_an_invalid_end():
    pose = _random_skeleton(2)
    obs = pose.expand(1, 1, 2, 22, 3).clone()
    pred = obs[:, :, :1].clone()
    pred[..., 21, :] += 1.0  # r_wrist: changes only bone (19, 21)
    ov = torch.ones(1, 1, 2, 22, dtype=torch.bool)
    fv = torch.ones(1, 1, 1, 22, dtype=torch.bool)
    assert bone_loss(pred, obs, ov, fv).item() > 0
    ov[..., 21] = False  # no observed reference for that bone
    assert bone_loss(pred, obs, ov, fv).item() == pytest.approx(0.0, abs=1e-10)


def test_echo_loss_weights_and_terms():
    torch.manual_seed(0)
    fut = torch.randn(2, 2, 3, 22, 3)
    obs = torch.randn(2, 2, 4, 22, 3)
    out = {"pred": fut + 0.1, "ind": fut + 0.2}
    fv = torch.ones(2, 2, 3, 22, dtype=torch.bool)
    ov = torch.ones(2, 2, 4, 22, dtype=torch.bool)
    w = LossWeights(ind=1.0, soc=2.0, int=3.0, bone=0.5)
    total, terms = echo_loss(out, fut, fv, obs, ov, w)
    assert set(terms) == {"ind", "soc", "int", "bone"}
    assert terms["ind"] == pytest.approx(3 * 0.04, rel=1e-5)
    assert terms["soc"] == pytest.approx(3 * 0.01, rel=1e-5)
    assert terms["int"] == pytest.approx(0.0, abs=1e-6)  # same shift for both persons
    expect = terms["ind"] + 2 * terms["soc"] + 3 * terms["int"] + 0.5 * terms["bone"]
    assert total.item() == pytest.approx(expect, rel=1e-5)
    _, no_ind = echo_loss(out, fut, fv, obs, ov, LossWeights(ind=0.0))
    assert "ind" not in no_ind
    # Single person: no L_int, and the one forecast is scored once.
    _, single = echo_loss({k: v[:, :1] for k, v in out.items()}, fut[:, :1], fv[:, :1], obs[:, :1], ov[:, :1], w)
    assert set(single) == {"soc", "bone"}
    with pytest.raises(ValueError, match="zero"):
        echo_loss(out, fut, fv, obs, ov, LossWeights(0, 0, 0, 0))


def test_single_forecast_models_are_scored_once():
    """A baseline whose pred *is* its ind (MLP) gets one pose term, plus L_int for dyads."""
    fut = torch.zeros(1, 2, 2, 22, 3)
    pred = fut + 0.1
    v = torch.ones(1, 2, 2, 22, dtype=torch.bool)
    ov = torch.ones(1, 2, 3, 22, dtype=torch.bool)
    _, terms = echo_loss({"pred": pred, "ind": pred}, fut, v, torch.zeros(1, 2, 3, 22, 3), ov, LossWeights())
    assert set(terms) == {"soc", "int", "bone"}
    assert terms["soc"] == pytest.approx(0.03, rel=1e-5)


def test_half_life_weighs_future_frames_by_their_distance():
    """An error only in frame h costs 0.5 ** (h / half_life) of what it costs in frame 0 (pose and velocity)."""
    torch.manual_seed(0)
    obs = torch.zeros(1, 1, 3, 22, 3)
    fut = torch.zeros(1, 1, 6, 22, 3)
    ones = torch.ones(1, 1, 6, 22, dtype=torch.bool)
    w = LossWeights(ind=0.0, int=0.0, bone=0.0, vel=1.0, half_life=2.0)

    def loss(frame: int) -> dict:
        pred = fut.clone()
        pred[:, :, frame, :, 0] = 0.1
        return echo_loss({"pred": pred, "ind": pred}, fut, ones, obs, ones[:, :, :3], w)[1]

    first, later = loss(0), loss(4)
    assert later["soc"] == pytest.approx(first["soc"] * 0.25, rel=1e-5)
    # velocity: frame 4's error enters the steps into frame 4 and out of it (weights 0.25, 0.5 ** 2.5)
    assert later["vel"] / first["vel"] == pytest.approx((0.25 + 0.5 ** 2.5) / (1.0 + 0.5 ** 0.5), rel=1e-5)
    uniform = echo_loss({"pred": fut + 0.1, "ind": fut + 0.1}, fut, ones, obs, ones[:, :, :3], replace(w, half_life=0.0))[1]
    assert uniform["soc"] == pytest.approx(3 * 0.1 ** 2, rel=1e-5)  # every joint off by 0.1 m on each axis
