"""Shared-space ECHO with ``human_residual``: a human's own xyz pose beside the frozen latent."""

from __future__ import annotations

import numpy as np
import torch

from helpers import TOY_ROBOT as ROBOT
from helpers import ToyWindows
from helpers import toy_shared_space as _space
from helpers import two_people_facing as _obs
from echo_model.retarget import shared_train as st
from echo_model.retarget.shared_forecast import SharedForecastConfig, SharedForecaster

torch.set_num_threads(1)


def _model(residual: bool) -> SharedForecaster:
    torch.manual_seed(0)
    return SharedForecaster(_space(), SharedForecastConfig(d_model=16, n_heads=2, n_self_layers=1, n_refine=1,
                                                           dropout=0.0, human_residual=residual)).eval()


def test_untrained_residual_model_holds_the_last_observed_pose_exactly():
    """Zero-initialised heads: the forecast is the last observed pose, not its latent reconstruction."""
    obs = _obs(15)
    with torch.no_grad():
        pred, _ = _model(True).forecast_humans(obs)
        latent_only, _ = _model(False).forecast_humans(obs)
    last = obs[:, :, -1:].expand_as(pred)
    np.testing.assert_allclose(pred.numpy(), last.numpy(), atol=1e-4)
    assert (latent_only - last).norm(dim=-1).mean() > 0.05  # the latent alone cannot (the floor this fixes)


def test_robot_agent_enters_only_through_its_robot_encoder():
    """The robot's token is a function of its joint angles (xyz part = frozen human decoder of its latent)."""
    m = _model(True)
    q = torch.rand(1, 15, 5) * 2 - 1
    root, fwd = torch.zeros(1, 15, 3), torch.tensor([[0.0, 1.0]]).expand(1, 15, 2)
    with torch.no_grad():
        tok = m.robot_tokens(ROBOT, q, root, fwd)
        z = m.space.encode_robot(ROBOT, q.reshape(15, 5)).reshape(1, 15, -1)
        np.testing.assert_allclose(tok[..., m.core_dim:].numpy(), m._decoded_local(z).flatten(-2).numpy(), atol=1e-6)
        human, joints, _ = m.forecast_with_robot(_obs(15)[:, 0], ROBOT, q.expand(2, -1, -1), root.expand(2, -1, -1),
                                              fwd.expand(2, -1, -1))
    assert human.shape == (2, m.config.horizon, 22, 3) and joints.shape == (2, m.config.horizon, 5)
    assert torch.isfinite(human).all() and torch.isfinite(joints).all()


def test_residual_checkpoint_round_trips(tmp_path):
    obs = _obs(60, b=4)
    m = _model(True)
    summary = st.train_shared(m, ToyWindows(obs), st.SharedTrainConfig(steps=3, batch=4, log_every=1))
    assert summary["steps_done"] == 3 and np.isfinite(summary["history"][-1]["pose_m"])
    path = st.save(tmp_path / "sf.pt", m, {"command": "test"})
    loaded, _ = st.load(path, m.space)
    assert loaded.config.human_residual
    with torch.no_grad():
        np.testing.assert_allclose(loaded.forecast_humans(obs[:, :, :15])[0].numpy(),
                                   m.forecast_humans(obs[:, :, :15])[0].numpy(), atol=1e-6)


def test_augmented_training_runs_and_differs():
    """`augment` (mirror, person swap, speed) acts per batch: same seed, other batches, finite losses."""
    obs = _obs(60, b=4)
    runs = []
    for aug in (False, False, True):
        cfg = st.SharedTrainConfig(steps=3, batch=4, log_every=1, augment=aug, speed=0.2)
        runs.append([row["pose_m"] for row in st.train_shared(_model(False), ToyWindows(obs), cfg)["history"]])
    assert all(np.isfinite(runs[2]))
    assert runs[0] == runs[1] and runs[0] != runs[2]
