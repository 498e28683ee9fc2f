"""Shared-space ECHO with ``human_prior``: a human's forecast corrects the frozen ECHO path's."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import TOY_ROBOT as ROBOT
from helpers import ToyWindows
from helpers import toy_shared_space as _space
from helpers import two_people_facing
from echo_model.forecast import checkpoint as fck
from echo_model.forecast.simlpe import residual_forecast
from echo_model.retarget import shared_train as st
from echo_model.retarget.model import SharedSpace
from echo_model.retarget.shared_forecast import SharedForecastConfig, SharedForecaster

torch.set_num_threads(1)


def _obs(to: int, b: int = 2) -> torch.Tensor:
    return two_people_facing(to, b, wave=True)  # the path has work to do


def _model(prior: bool = True, space: SharedSpace | None = None) -> SharedForecaster:
    torch.manual_seed(0)
    m = SharedForecaster(space or _space(), SharedForecastConfig(
        d_model=16, n_heads=2, n_self_layers=1, n_refine=1, dropout=0.0, human_residual=True,
        human_prior=prior))
    if prior:
        m.load_prior()  # the shipped ECHO's per-person path
    return m.eval()


def _shipped_path(obs: torch.Tensor) -> torch.Tensor:
    """The shipped xyz ECHO's own path forecast (``out["base"]``) of each person."""
    echo = fck.load(fck.DEFAULT_ECHO).build()
    with torch.no_grad():
        return echo(obs, None, None, need_ind=True)["base"]


def test_prior_needs_human_residual():
    with pytest.raises(ValueError, match="human_residual"):
        SharedForecastConfig(human_prior=True)


def test_untrained_prior_model_forecasts_exactly_the_shipped_path():
    """Zero decoder: the human forecast is the frozen ECHO path's, not the last observed pose."""
    obs = _obs(15)
    m = _model()
    with torch.no_grad():
        pred, _ = m.forecast_humans(obs)
        q = torch.rand(2, 15, 5) * 2 - 1
        human, _, _ = m.forecast_with_robot(obs[:, 0], ROBOT, q, obs[:, 1, :, 0], torch.tensor([[0.0, -1.0]]).expand(2, 15, 2))
    path = _shipped_path(obs)
    np.testing.assert_allclose(pred.numpy(), path.numpy(), atol=1e-5)
    np.testing.assert_allclose(human.numpy(), path[:, 0].numpy(), atol=1e-5)
    assert (path - obs[:, :, -1:]).norm(dim=-1).mean() > 0.01  # the path is not "hold the last pose"


def test_robot_agent_is_unchanged_by_the_prior():
    """Same trunk weights with and without the switch: the robot's joints are identical."""
    space = _space()
    on, off = _model(True, space=space), _model(False, space=space)
    off.echo.load_state_dict(on.echo.state_dict())
    for p in on.echo.decoder.parameters():  # a trained-looking (non-zero) decoder
        torch.nn.init.normal_(p, std=0.1)
    off.echo.load_state_dict(on.echo.state_dict())
    obs = _obs(15)
    q = torch.rand(2, 15, 5) * 2 - 1
    root, fwd = obs[:, 1, :, 0], torch.tensor([[0.0, -1.0]]).expand(2, 15, 2)
    with torch.no_grad():
        h_on, j_on, _ = on.forecast_with_robot(obs[:, 0], ROBOT, q, root, fwd)
        h_off, j_off, _ = off.forecast_with_robot(obs[:, 0], ROBOT, q, root, fwd)
    np.testing.assert_array_equal(j_on.numpy(), j_off.numpy())
    assert (h_on - h_off).abs().max() > 1e-3  # the human's forecast does change


def test_path_is_frozen_and_checkpoint_is_self_contained(tmp_path):
    obs = _obs(60, b=4)
    m = _model()
    prior0 = {k: v.clone() for k, v in m.prior.state_dict().items()}
    assert all(not p.requires_grad for p in m.prior.parameters())
    # gradients reach the trunk but never the path
    w = st.tokenize(m, obs[:, :, :15], obs[:, :, 15:], torch.ones(4, 2, 45, 22, dtype=torch.bool))
    m.train()
    terms = st.loss_terms(m, w.obs, w.fut, w.fut_pose, w.fut_valid, torch.arange(0, 45, 6), 1.0, w.prior)
    terms["total"].backward()
    assert all(p.grad is None for p in m.prior.parameters())
    assert m.echo.decoder.net[-1].weight.grad.abs().sum() > 0
    m.zero_grad(set_to_none=True)
    summary = st.train_shared(m, ToyWindows(obs), st.SharedTrainConfig(steps=3, batch=4, log_every=1))
    assert summary["steps_done"] == 3 and np.isfinite(summary["history"][-1]["pose_m"])
    for k, v in m.prior.state_dict().items():
        assert torch.equal(v, prior0[k]), k
    path = st.save(tmp_path / "sf.pt", m, {"command": "test"})
    # a fresh model with an untrained (zero-velocity) path gets the path back from the checkpoint alone
    loaded, _ = st.load(path, m.space)
    assert loaded.config.human_prior
    assert loaded.prior_source["sha256"] == m.prior_source["sha256"]
    for k, v in m.prior.state_dict().items():
        assert torch.equal(loaded.prior.state_dict()[k], v), k
    with torch.no_grad():
        np.testing.assert_allclose(loaded.forecast_humans(obs[:, :, :15])[0].numpy(),
                                   m.forecast_humans(obs[:, :, :15])[0].numpy(), atol=1e-6)
    blob = torch.load(path, weights_only=True)
    del blob["prior_state_dict"]
    torch.save(blob, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="prior_state_dict"):
        st.load(tmp_path / "bad.pt", m.space)


def test_prior_tokens_are_the_path_forecast():
    m = _model()
    obs = _obs(15)
    with torch.no_grad():
        tok = m.prior_tokens(obs[:, 0])
        want = residual_forecast(m.prior, obs[:, :1])[:, 0]
        np.testing.assert_allclose(m.human_pose(tok, tok).numpy(), want.numpy(), atol=1e-5)


def test_cli_trains_a_self_contained_prior_checkpoint(tmp_path):
    from typer.testing import CliRunner

    from echo_model.retarget import checkpoint as ck
    from services.cli import app

    runner = CliRunner()
    data = "synthetic?n=2&seed=3&duration=2.5"
    out = tmp_path / "sf.pt"
    r = runner.invoke(app, ["hri", "train", "--out", str(out), "--data", data, "--steps", "2", "--batch", "4",
                            "--d-model", "16", "--human-prior"])
    assert r.exit_code != 0 and "--human-residual" in r.output
    r = runner.invoke(app, ["hri", "train", "--out", str(out), "--data", data, "--steps", "2", "--batch", "4",
                            "--d-model", "16", "--human-residual", "--human-prior"])
    assert r.exit_code == 0, r.output
    model, meta = st.load(out, ck.load(None)[0])
    assert model.config.human_prior
    assert "--human-residual --human-prior" in meta["command"] and meta["prior"]["checkpoint"].endswith("echo_default.pt")
    shipped = fck.load(fck.DEFAULT_ECHO).state_dict
    for k, v in model.prior.state_dict().items():
        torch.testing.assert_close(v, shipped["simlpe." + k])


def test_cli_seed_fixes_the_whole_run(tmp_path):
    """Same --seed, same weights (initialisation included); another seed, other weights."""
    from typer.testing import CliRunner

    from echo_model.retarget import checkpoint as ck
    from services.cli import app

    space = ck.load(None)[0]
    runner = CliRunner()

    def train(seed: int, name: str) -> dict:
        out = tmp_path / name
        r = runner.invoke(app, ["hri", "train", "--out", str(out), "--data", "synthetic?n=2&seed=3&duration=2.5",
                                "--steps", "3", "--batch", "4", "--d-model", "16", "--seed", str(seed)])
        assert r.exit_code == 0, r.output
        return st.load(out, space)[0].echo.state_dict()

    a, b, c = train(0, "a.pt"), train(0, "b.pt"), train(1, "c.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], c[k]) for k in a)
