"""Shared-space ECHO with ``scene_prior``: every agent's forecast corrects the frozen xyz ECHO's
forecast of the scene, a robot seen by that ECHO as its pseudo-human."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import TOY_ROBOT as ROBOT
from helpers import ToyWindows
from helpers import toy_shared_space as _space
from helpers import two_people_facing
from echo_model.forecast import checkpoint as fck
from echo_model.forecast.model import to_frame
from echo_model.retarget import shared_train as st
from echo_model.retarget.shared_forecast import SharedForecastConfig, SharedForecaster
from protocol.layouts import J

torch.set_num_threads(1)


def _model() -> SharedForecaster:
    torch.manual_seed(0)
    m = SharedForecaster(_space(), SharedForecastConfig(
        d_model=16, n_heads=2, n_self_layers=1, n_refine=1, dropout=0.0, human_residual=True, scene_prior=True))
    m.load_scene_prior()  # the shipped xyz ECHO
    return m.eval()


def _shipped(world: torch.Tensor) -> torch.Tensor:
    """The shipped xyz ECHO's forecast of a scene (no intent), built apart from the model under test."""
    echo = fck.load(fck.DEFAULT_ECHO).build()
    with torch.no_grad():
        return echo(world, None, None, need_ind=False)["pred"]


def test_scene_prior_needs_human_residual_and_its_weights():
    with pytest.raises(ValueError, match="human_residual"):
        SharedForecastConfig(scene_prior=True)
    m = SharedForecaster(_space(), SharedForecastConfig(d_model=16, n_heads=2, human_residual=True, scene_prior=True))
    with pytest.raises(ValueError, match="no scene prior loaded"):
        m.forecast_humans(two_people_facing(15))


def test_untrained_model_forecasts_exactly_the_shipped_echo_for_humans_and_robot():
    """Zero decoder: both humans get the shipped ECHO's forecast; with a robot, ECHO sees its
    pseudo-human (robot encoder → human decoder, stood where the robot stands), the human gets
    ECHO's forecast of that scene, and the robot's joints are its decoder's of ECHO's robot forecast."""
    obs = two_people_facing(15, wave=True)
    m = _model()
    q = torch.rand(2, 15, 5) * 2 - 1
    root, fwd = obs[:, 1, :, 0], torch.tensor([[0.0, -1.0]]).expand(2, 15, 2)
    with torch.no_grad():
        pred, _ = m.forecast_humans(obs)
        human, joints, reading = m.forecast_with_robot(obs[:, 0], ROBOT, q, root, fwd)
        # the pseudo-human, built here from its parts: decoded body-frame pose, turned to face fwd, at root
        z = m.space.encode_robot(ROBOT, q.reshape(-1, 5))
        local = m.space.decode_human(z).reshape(2, 15, 22, 3)
        local = local - local[:, :, :1]
        left = torch.tensor([-1.0, 0.0, 0.0])  # facing -z: left is -x, up y, forward -z
        rows = torch.stack([left, torch.tensor([0.0, 1.0, 0.0]), torch.tensor([0.0, 0.0, -1.0])])
        pseudo = torch.einsum("ji,btkj->btki", rows, local) + root[:, :, None]
        scene = _shipped(torch.stack([obs[:, 0], pseudo], dim=1))
        origin, rot = m.scene_frame(obs[:, 0])
        robot_tok = m.human_tokens(to_frame(scene, origin, rot)[:, 1])
        want_joints = m.robot_joints(ROBOT, robot_tok)
    np.testing.assert_allclose(pred.numpy(), _shipped(obs).numpy(), atol=1e-5)
    np.testing.assert_allclose(human.numpy(), scene[:, 0].numpy(), atol=1e-5)
    np.testing.assert_allclose(reading.numpy(), scene[:, 1].numpy(), atol=1e-5)
    np.testing.assert_allclose(joints.numpy(), want_joints.numpy(), atol=1e-5)
    assert (scene[:, 0] - _shipped(obs)[:, 0]).abs().max() > 1e-4  # the robot's presence changes the human's


def test_scene_prior_is_frozen_trains_both_agents_and_travels_with_the_checkpoint(tmp_path):
    obs = two_people_facing(60, b=4, wave=True)
    m = _model()
    scene0 = {k: v.clone() for k, v in m.scene.state_dict().items()}
    assert all(not p.requires_grad for p in m.scene.parameters())
    w = st.tokenize(m, obs[:, :, :15], obs[:, :, 15:], torch.ones(4, 2, 45, 22, dtype=torch.bool))
    assert w.prior.shape == w.fut.shape and w.prior_robot_like.shape == w.fut.shape
    assert (w.prior[:, 0] - w.prior_robot_like[:, 0]).abs().max() > 1e-5  # person 0's prior sees person 1 as a robot
    summary = st.train_shared(m, ToyWindows(obs), st.SharedTrainConfig(steps=3, batch=4, log_every=1))
    assert summary["steps_done"] == 3 and np.isfinite(summary["history"][-1]["pose_m"])
    for k, v in m.scene.state_dict().items():
        assert torch.equal(v, scene0[k]), k
    path = st.save(tmp_path / "sf.pt", m, {"command": "test"})
    loaded, _ = st.load(path, m.space)
    assert loaded.config.scene_prior and loaded.prior_source["sha256"] == m.prior_source["sha256"]
    with torch.no_grad():
        np.testing.assert_allclose(loaded.forecast_humans(obs[:, :, :15])[0].numpy(),
                                   m.forecast_humans(obs[:, :, :15])[0].numpy(), atol=1e-3)  # the copy is fp16
    blob = torch.load(path, weights_only=True)
    del blob["scene_prior"]
    torch.save(blob, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="no scene_prior weights"):
        st.load(tmp_path / "bad.pt", m.space)


def test_cli_trains_a_scene_prior_checkpoint(tmp_path):
    from typer.testing import CliRunner

    from echo_model.retarget import checkpoint as ck
    from services.cli import app

    runner = CliRunner()
    out = tmp_path / "sf.pt"
    base = ["hri", "train", "--out", str(out), "--data", "synthetic?n=2&seed=3&duration=2.5", "--steps", "2",
            "--batch", "4", "--d-model", "16"]
    r = runner.invoke(app, base + ["--scene-prior"])
    assert r.exit_code != 0 and "--human-residual" in r.output
    r = runner.invoke(app, base + ["--human-residual", "--scene-prior"])
    assert r.exit_code == 0, r.output
    model, meta = st.load(out, ck.load(None)[0])
    assert model.config.scene_prior and "--scene-prior" in meta["command"]
    assert meta["prior"]["checkpoint"].endswith("echo_default.pt")


def test_direction_term_scores_segment_directions():
    """The term is added with its weight only when asked, and it has something to score."""
    m = _model()
    obs = two_people_facing(60, b=2, wave=True)
    w = st.tokenize(m, obs[:, :, :15], obs[:, :, 15:], torch.ones(2, 2, 45, 22, dtype=torch.bool))
    frames = torch.arange(0, 45, 9)
    plain = st.loss_terms(m, w.obs, w.fut, w.fut_pose, w.fut_valid, frames, 1.0, w.prior)
    terms = st.loss_terms(m, w.obs, w.fut, w.fut_pose, w.fut_valid, frames, 1.0, w.prior, direction_weight=2.0)
    assert "direction" not in plain and terms["direction"] > 0
    torch.testing.assert_close(terms["total"], plain["total"] + 2.0 * terms["direction"])
    # as SBU: derived joints (pelvis, spine, collars, toes) unmeasured; the term still scores every frame
    sbu = w.fut_valid.clone()
    sbu[..., [J["pelvis"], J["spine1"], J["spine3"], J["l_collar"], J["r_collar"], J["l_foot"], J["r_foot"]]] = False
    partial = st.loss_terms(m, w.obs, w.fut, w.fut_pose, sbu, frames, 1.0, w.prior, direction_weight=2.0)
    torch.testing.assert_close(partial["direction"], terms["direction"])
    sbu[..., J["l_wrist"]] = False  # a scored joint missing everywhere: nothing to score
    assert st.loss_terms(m, w.obs, w.fut, w.fut_pose, sbu, frames, 1.0, w.prior, direction_weight=2.0)["direction"] == 0


def test_change_gate_keeps_the_prior_for_the_first_frames_then_ramps():
    import dataclasses

    m = _model()
    for p in m.echo.decoder.parameters():  # a trained-looking (non-zero) decoder: the trunk changes things
        torch.nn.init.normal_(p, std=0.1)
    obs = two_people_facing(15, wave=True)
    with torch.no_grad():
        full = m.forecast_humans(obs)[0]
        m.config = dataclasses.replace(m.config, change_gate=(10, 0.5))
        w = m.gate_weights()
        gated = m.forecast_humans(obs)[0]
    assert torch.all(w[:10] == 0) and w[-1] == 0.5 and torch.all(w[10:].diff() > 0)
    np.testing.assert_allclose(gated[:, :, :10].numpy(), _shipped(obs)[:, :, :10].numpy(), atol=1e-5)
    assert (gated[:, :, 10:] - full[:, :, 10:]).abs().max() > 1e-4 and (full - _shipped(obs)).abs().max() > 1e-3
    with pytest.raises(ValueError, match="change_gate"):
        SharedForecastConfig(change_gate=(45, 1.0))


def test_choose_gate_applies_the_rule():
    from echo_model.retarget.hri_eval import choose_gate

    def run(limb, jpe):
        return {"limb_direction_error_deg": limb, "human_jpe_mm": jpe}

    ungated = {r: {"methods": {"forecast_then_retarget": run([10.0, 15.0, 20.0], [60.0, 125.0, 250.0])},
                   "both_humans_seen": {"echo": {"human_jpe_mm": [60.0, 125.0, 250.0]}}} for r in ("a", "b")}
    gated = {
        (0, 1.0): {"a": run([9.0, 14.0, 18.0], [60.0, 125.0, 250.0]), "b": run([10.1, 14.0, 18.0], [60.0, 125.0, 250.0])},
        (6, 1.0): {"a": run([10.0, 14.9, 19.0], [60.0, 125.0, 250.0]), "b": run([10.0, 14.9, 19.0], [60.0, 125.0, 280.0])},
        (6, 0.5): {"a": run([10.0, 15.0, 19.5], [60.0, 125.0, 250.0]), "b": run([10.0, 15.0, 19.5], [60.0, 125.0, 250.0])},
        (15, 0.5): {"a": run([10.0, 15.0, 19.5], [60.0, 125.0, 250.0]), "b": run([10.0, 15.0, 19.5], [66.0, 125.0, 250.0])},
        (15, 1.0): {"a": run([10.0, 15.0, 19.5], [60.0, 125.0, 250.0]), "b": run([10.0, 15.0, 19.5], [60.0, 125.0, 250.0])},
    }
    # (0, 1) loses robot b at 0.2 s; (6, 1) misses the JPE limit (280 > 275); of the rest, equal limbs: the
    # smaller w, then the smaller K
    assert choose_gate([(ungated, gated)]) == (6, 0.5)
    assert choose_gate([(ungated, {g: gated[g] for g in ((0, 1.0), (6, 1.0))})]) is None
    # a second held-out set where (6, 0.5) loses robot a at the last horizon: it is out although it wins
    # the first set alone; of what holds on both, the smaller w
    fold = {g: {r: run(v["limb_direction_error_deg"], v["human_jpe_mm"]) for r, v in per.items()} for g, per in gated.items()}
    fold[(6, 0.5)]["a"] = run([10.0, 15.0, 20.5], [60.0, 125.0, 250.0])
    assert choose_gate([(ungated, gated), (ungated, fold)]) == (15, 0.5)
    # rounding apart (1e-4 deg) is a tie; a hundredth of a degree is a loss
    tie = {g: {r: run([10.0001, 15.0, 19.0], [60.0, 125.0, 250.0]) for r in ("a", "b")} for g in ((6, 0.5),)}
    assert choose_gate([(ungated, tie)]) == (6, 0.5)
    tie[(6, 0.5)]["b"] = run([10.01, 15.0, 19.0], [60.0, 125.0, 250.0])
    assert choose_gate([(ungated, tie)]) is None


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


def test_cli_gate_writes_the_chosen_gate_or_says_none_qualifies(tmp_path):
    """`hri gate` on real URDFs and a synthetic dyad: it runs the whole grid through `hri eval`,
    and either writes the weights with the gate its rule picked (and the grid beside them) or
    exits 1 with one line and writes nothing."""
    import json

    from typer.testing import CliRunner

    from echo_model.retarget import checkpoint as ck
    from echo_model.robots.search_path import shared_robots_dir
    from services.cli import app

    if not (shared_robots_dir() / "jvrc1/jvrc1.urdf").is_file():
        pytest.skip(f"jvrc1 URDF absent under {shared_robots_dir()}")
    runner = CliRunner()
    data = "synthetic?n=2&seed=3&duration=2.5"
    trunk, out = tmp_path / "trunk.pt", tmp_path / "gated.pt"
    r = runner.invoke(app, ["hri", "train", "--out", str(trunk), "--data", data, "--steps", "2", "--batch", "4",
                            "--d-model", "16", "--human-residual", "--scene-prior"])
    assert r.exit_code == 0, r.output
    other = "synthetic?n=2&seed=4&duration=2.5"  # a fold: its own dyads, scored with its own trunk
    r = runner.invoke(app, ["hri", "gate", "--shared", str(trunk), "--out", str(out), "--data", data, "--robots", "jvrc1",
                            "--knees", "0,6", "--weights", "0,1", "--stride", "8", "--fold", f"{trunk}={other}"])
    assert r.exit_code in (0, 1), r.output
    assert r.output.count("K=") >= 8  # every candidate of the grid was scored, on both sets
    bad = tmp_path / "bad.pt"
    assert runner.invoke(app, ["hri", "gate", "--shared", str(trunk), "--out", str(bad), "--fold", "no-equals-sign"]
                         ).exit_code == 2 and not bad.exists()
    # a missing fold checkpoint is named before any set is scored
    missing = runner.invoke(app, ["hri", "gate", "--shared", str(trunk), "--out", str(bad), "--data", data, "--robots",
                                  "jvrc1", "--fold", f"{tmp_path / 'absent.pt'}={other}"])
    assert missing.exit_code != 0 and "absent.pt" in str(missing.exception) and "K=" not in missing.output
    assert not bad.exists()
    if r.exit_code == 1:
        assert "no gate meets the rule" in r.output and not out.exists()
        return
    model, meta = st.load(out, ck.load(None)[0])
    chosen = tuple(meta["gate"]["chosen"])
    assert model.config.change_gate == chosen and chosen in {(0, 0.0), (0, 1.0), (6, 0.0), (6, 1.0)}
    record = json.loads(out.with_suffix(".json").read_text())["gate"]
    assert len(record["candidates"]) == 4 and [f["data"] for f in record["folds"]] == [other]
    assert len(record["folds"][0]["candidates"]) == 4 and "--fold" in record["command"]


def test_cli_gate_refuses_test_dyads(tmp_path):
    """A gate is a choice: `hri gate` refuses a set holding SBU test pairs, before loading any model."""
    from typer.testing import CliRunner

    from echo_model.data.sbu import TEST_PAIRS, default_dir
    from services.cli import app

    sbu = default_dir()
    if not any((sbu / p).is_dir() for p in TEST_PAIRS):
        pytest.skip(f"SBU test pairs absent under {sbu}")
    out = tmp_path / "gated.pt"
    for args in (["--data", "sbu?split=test"], ["--fold", f"{tmp_path / 'absent.pt'}=sbu?pairs=s01s02,s03s04"]):
        r = CliRunner().invoke(app, ["hri", "gate", "--shared", str(tmp_path / "absent.pt"), "--out", str(out), *args])
        assert r.exit_code == 2 and "test dyads" in r.output and "s03s04" in r.output, r.output
        assert not out.exists()

