"""Metrics and simple baselines on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from echo_model.forecast.baselines import MLPBaseline, MLPConfig, ARConfig, AutoregressiveBaseline, constant_velocity, zero_velocity
from echo_model.forecast.metrics import errors_mm, horizon_indices


def _zeros(n=1, p=2, h=3):
    x = np.zeros((n, p, h, 22, 3), np.float32)
    return x, x.copy(), np.ones((n, p, h, 22), bool)


def test_global_offset_is_jpe_and_fde_not_ajpe():
    pred, true, valid = _zeros()
    pred[..., 0] += 0.1  # 10 cm along x, every joint
    e = errors_mm(pred, true, valid)
    assert np.allclose(e["JPE"], 100.0, atol=1e-4)
    assert np.allclose(e["FDE"], 100.0, atol=1e-4)
    assert np.allclose(e["AJPE"], 0.0, atol=1e-4)
    assert e["JPE"].shape == (3,)


def test_one_joint_error_averaged_over_valid_joints_and_persons():
    pred, true, valid = _zeros(h=2)
    pred[0, 1, 1, 20] = [0.003, 0.004, 0.0]  # 5 mm, person 1, frame 1, left wrist
    e = errors_mm(pred, true, valid)
    assert e["JPE"][0] == pytest.approx(0.0)
    assert e["JPE"][1] == pytest.approx(5.0 / 44, rel=1e-5)
    # AJPE leaves the pelvis out: 21 joints per person
    assert e["AJPE"][1] == pytest.approx(5.0 / 42, rel=1e-5)
    valid[0, 0, 1] = False  # person 0 not valid at frame 1 -> 22 joints remain
    valid[0, 1, 1, :10] = False  # and 10 joints of person 1 (pelvis and hips included)
    e = errors_mm(pred, true, valid)
    assert e["JPE"][1] == pytest.approx(5.0 / 12, rel=1e-5)
    assert np.isnan(e["FDE"][1])  # no root available for anyone at frame 1
    assert np.isnan(e["AJPE"][1])


def test_derived_pelvis_uses_hip_midpoint():
    pred, true, valid = _zeros(p=1, h=1)
    valid[..., 0] = False  # pelvis derived (SBU), hips measured
    pred[..., 0, :] = 5.0  # a wild unmeasured pelvis is not scored...
    pred[..., 1, 0] += 0.02  # ...the hips are: midpoint moves 1 cm along x
    pred[..., 2, 0] += 0.0
    e = errors_mm(pred, true, valid)
    assert e["FDE"][0] == pytest.approx(10.0, rel=1e-5)
    # AJPE relative to the hip midpoint: l_hip 1 cm, every other valid joint 1 cm (20 joints + r_hip).
    assert e["AJPE"][0] == pytest.approx(10.0, rel=1e-5)
    assert e["JPE"][0] == pytest.approx(20.0 / 21, rel=1e-5)


def test_metrics_accept_torch_and_check_shapes():
    pred, true, valid = _zeros()
    e = errors_mm(torch.from_numpy(pred), torch.from_numpy(true), torch.from_numpy(valid))
    assert np.allclose(e["JPE"], 0.0)
    with pytest.raises(ValueError, match="valid"):
        errors_mm(pred, true, valid[..., :5])
    with pytest.raises(ValueError, match="true"):
        errors_mm(pred, true[:, :1], valid)


def test_horizon_indices():
    assert horizon_indices([0.2, 0.5, 1.0, 1.5], 30) == [5, 14, 29, 44]
    with pytest.raises(ValueError):
        horizon_indices([0.01], 30)


def test_zero_and_constant_velocity_by_hand():
    obs = np.zeros((1, 1, 3, 22, 3), np.float32)
    obs[..., 1, :, 0] = 1.0
    obs[..., 2, :, 0] = 3.0  # last step velocity: +2 along x
    zv = zero_velocity(obs, 4)
    cv = constant_velocity(obs, 4)
    assert zv.shape == cv.shape == (1, 1, 4, 22, 3)
    assert np.allclose(zv[..., 0], 3.0)
    assert np.allclose(cv[0, 0, :, 0, 0], [5.0, 7.0, 9.0, 11.0])
    assert torch.allclose(constant_velocity(torch.from_numpy(obs), 4), torch.from_numpy(cv))
    assert torch.allclose(zero_velocity(torch.from_numpy(obs), 4), torch.from_numpy(zv))
    with pytest.raises(ValueError):
        constant_velocity(obs[..., :1, :, :], 4)


def test_learned_baselines_shapes_and_initial_zero_velocity():
    obs = torch.randn(2, 2, 15, 22, 3)
    mlp = MLPBaseline(MLPConfig(d_model=16, n_blocks=2)).eval()
    ar = AutoregressiveBaseline(ARConfig(hidden=32, layers=1)).eval()
    with torch.no_grad():
        for m in (mlp, ar):
            pred = m(obs)["pred"]
            assert pred.shape == (2, 2, 45, 22, 3)
            # zero-initialised output heads: untrained forecasts are zero-velocity
            assert torch.allclose(pred, zero_velocity(obs, 45), atol=1e-4)
        assert mlp(obs[:, :1])["pred"].shape == (2, 1, 45, 22, 3)
