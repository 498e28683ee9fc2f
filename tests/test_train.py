"""Training: a tiny run lowers the loss, resume continues exactly, augmentation is sound."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from echo_model.forecast import checkpoint as ckpt_io
from echo_model.data.types import InteractionSequence
from echo_model.data.windows import make_windows
from echo_model.forecast.losses import bone_lengths
from echo_model.forecast.train import TrainConfig, augment, lr_lambda, train

torch.set_num_threads(1)

TINY = {"d_model": 32, "n_heads": 2, "n_self_layers": 1, "n_temporal_mlp": 1, "n_refine": 1, "dropout": 0.0}


def _walking_pair(k: int, frames: int = 40) -> InteractionSequence:
    """Two rigid skeletons walking toward each other at different speeds (learnable motion)."""
    rng = np.random.default_rng(k)
    pose = rng.normal(size=(22, 3)).astype(np.float32) * 0.2 + np.array([0, 1.0, 0], np.float32)
    t = np.arange(frames, dtype=np.float32)[:, None, None] / 30.0
    speed = 0.5 + 0.1 * k
    p0 = pose + np.array([0, 0, -1.5], np.float32) + t * np.array([0, 0, speed], np.float32)
    p1 = pose[..., ::1] * np.array([-1, 1, -1], np.float32) + np.array([0, 0, 1.5], np.float32) - t * np.array([0, 0, speed], np.float32)
    joints = np.stack([p0, p1])
    return InteractionSequence(f"walk{k}", joints, np.ones(joints.shape[:3], bool), 30.0, text="")


def _windows(n: int = 4):
    return [make_windows([_walking_pair(k) for k in range(n)], 15, 45, stride=2, allow_partial=True, min_future=5)]


def _cfg(tmp_path, **kw) -> TrainConfig:
    base = dict(data=["test:walking"], out=str(tmp_path / "m.pt"), epochs=4, batch_size=16, lr=3e-3, warmup_epochs=1,
                decay=0.9, model_config=dict(TINY), progress=False, threads=1, augment=False)
    base.update(kw)
    return TrainConfig(**base)


def test_tiny_training_lowers_the_loss_and_writes_a_checkpoint(tmp_path):
    summary = train(_cfg(tmp_path, epochs=6), windows=_windows())
    losses = [h["loss"] for h in summary["history"]]
    assert len(losses) == 6
    assert losses[-1] < 0.5 * losses[0], losses
    ck = ckpt_io.load(tmp_path / "m.pt")
    assert ck.kind == "echo" and ck.layout == "intergen22" and ck.fps == 30.0
    assert ck.data == ["test:walking"]
    assert ck.metrics["history"][-1]["loss"] == pytest.approx(losses[-1])
    assert ck.meta["train_time_s"] >= 0 and ck.code_version
    assert not (tmp_path / "m.pt.resume").exists()  # completed: sidecar removed
    model = ck.build()
    assert model.config.d_model == 32


def test_resume_continues_like_an_uninterrupted_run(tmp_path):
    full_dir, part_dir = tmp_path / "full", tmp_path / "part"
    full = train(_cfg(full_dir, epochs=3, augment=True), windows=_windows(2))
    train(_cfg(part_dir, epochs=2, augment=True, keep_state=True), windows=_windows(2))
    assert (part_dir / "m.pt.resume").exists()
    resumed = train(_cfg(part_dir, epochs=3, augment=True, resume=True), windows=_windows(2))
    assert [h["epoch"] for h in resumed["history"]] == [1, 2, 3]
    assert resumed["history"][-1]["loss"] == pytest.approx(full["history"][-1]["loss"], rel=1e-4)
    a = ckpt_io.load(full_dir / "m.pt").state_dict
    b = ckpt_io.load(part_dir / "m.pt").state_dict
    assert all(torch.allclose(a[k], b[k], atol=1e-5) for k in a)


def test_resume_without_state_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="resume"):
        train(_cfg(tmp_path, resume=True), windows=_windows(1))


def test_init_fine_tunes_from_a_checkpoint_and_mlp_trains(tmp_path):
    train(_cfg(tmp_path, epochs=1, half=True), windows=_windows(1))
    ft = train(_cfg(tmp_path, epochs=1, out=str(tmp_path / "ft.pt"), init=str(tmp_path / "m.pt")), windows=_windows(1))
    assert ft["epochs"] == 1
    with pytest.raises(ValueError, match="echo"):
        train(_cfg(tmp_path, model="mlp", model_config={"d_model": 16, "n_blocks": 2}, init=str(tmp_path / "m.pt")),
              windows=_windows(1))
    mlp = train(_cfg(tmp_path, model="mlp", epochs=3, out=str(tmp_path / "mlp.pt"),
                     model_config={"d_model": 16, "n_blocks": 2}), windows=_windows())
    assert mlp["history"][-1]["loss"] < mlp["history"][0]["loss"]
    assert ckpt_io.load(tmp_path / "mlp.pt").kind == "mlp"


def test_augment_keeps_skeletons_rigid_and_swaps_persons():
    rng = np.random.default_rng(0)
    obs = torch.from_numpy(rng.normal(size=(64, 2, 3, 22, 3)).astype(np.float32))
    fut = obs[:, :, -1:].repeat(1, 1, 2, 1, 1) + 0.1
    ov = torch.from_numpy(rng.random((64, 2, 3, 22)) > 0.2)
    fv = torch.ones(64, 2, 2, 22, dtype=torch.bool)
    g = torch.Generator().manual_seed(0)
    a_obs, a_ov, a_fut, a_fv = augment(obs, ov, fut, fv, g)
    # Bone lengths are preserved as a multiset per person (mirror swaps left/right bones).
    before = torch.sort(bone_lengths(obs), dim=-1).values
    after = torch.sort(bone_lengths(a_obs), dim=-1).values
    ok = [(torch.allclose(after[i], before[i], atol=1e-5) or torch.allclose(after[i], before[i].flip(0), atol=1e-5))
          for i in range(64)]
    assert all(ok)
    # Heights (y) never change under rotation about Y / mirror; persons get swapped sometimes.
    y_before = torch.sort(obs[..., 1].flatten(1), dim=1).values
    y_after = torch.sort(a_obs[..., 1].flatten(1), dim=1).values
    assert torch.allclose(y_before, y_after, atol=1e-5)
    swapped = [not torch.allclose(a_obs[i, 0, :, :, 1].sort().values, obs[i, 0, :, :, 1].sort().values) for i in range(64)]
    assert 5 < sum(swapped) < 59
    assert a_ov.sum() == ov.sum()


def test_lr_schedule_warmup_then_decay():
    f = lr_lambda(5, 0.9)
    assert [round(f(e), 6) for e in range(7)] == [0.2, 0.4, 0.6, 0.8, 1.0, 1.0, 0.9]
    assert math.isclose(f(10), 0.9 ** 5)


def test_cli_train_on_a_tiny_synthetic_spec(tmp_path):
    from typer.testing import CliRunner

    from services.cli import app

    out = tmp_path / "cli.pt"
    sets = [a for k, v in TINY.items() for a in ("--set", f"{k}={v}")]
    r = CliRunner().invoke(app, ["train", "--data", "synthetic?n=2&seed=0", "--out", str(out), "--epochs", "1",
                                 "--stride", "8", "--threads", "1", "--loss", "bone=0.2", *sets])
    assert r.exit_code == 0, r.output
    assert "1 epochs" in r.output
    ck = ckpt_io.load(out)
    assert ck.data == ["synthetic?n=2&seed=0"] and ck.config.d_model == 32
    assert ck.meta["train_config"]["loss"]["bone"] == 0.2
    assert ck.meta["command"].startswith("echo-hri train")
    bad = CliRunner().invoke(app, ["train", "--data", "synthetic?n=1", "--out", str(out), "--loss", "nope=1"])
    assert bad.exit_code != 0 and "nope" in bad.output
    bad = CliRunner().invoke(app, ["train", "--data", "nosuch:x", "--out", str(out)])
    assert bad.exit_code == 2 and "nosuch" in bad.output


def test_speed_resample_plays_windows_faster_or_slower():
    from echo_model.forecast.train import speed_resample

    t = torch.arange(20, dtype=torch.float32)
    seq = torch.zeros(2, 1, 20, 22, 3)
    seq[..., 0] = t[None, None, :, None]  # x = frame index: a constant-speed walk
    valid = torch.ones(2, 1, 20, 22, dtype=torch.bool)
    obs, ov, fut, fv = speed_resample(seq[:, :, :5], valid[:, :, :5], seq[:, :, 5:], valid[:, :, 5:],
                                      torch.tensor([1.0, 1.5]))
    new = torch.cat([obs, fut], 2)[..., 0, 0]
    assert torch.allclose(new[0, 0], t)  # factor 1: unchanged
    nv = torch.cat([ov, fv], 2)[1, 0, :, 0]
    assert torch.allclose(new[1, 0][nv], 1.5 * t[nv])  # 1.5x as fast
    assert nv[:13].all() and not nv[13:].any()  # past the old window's end: not valid


def test_simlpe_trains_with_its_own_loss_and_ema_resumes_exactly(tmp_path):
    from echo_model.forecast.train import default_loss

    assert default_loss("simlpe").vel == 1.0 and default_loss("simlpe").l2 and default_loss("echo").vel == 0.0
    kw = dict(model="simlpe", model_config={"n_blocks": 2}, ema=0.9, augment=True, speed=0.2, root_shift=0.02, lr=3e-4)
    full = train(_cfg(tmp_path / "f", epochs=3, **kw), windows=_windows(2))
    train(_cfg(tmp_path / "p", epochs=2, keep_state=True, **kw), windows=_windows(2))
    resumed = train(_cfg(tmp_path / "p", epochs=3, resume=True, **kw), windows=_windows(2))
    assert resumed["history"][-1]["loss"] == pytest.approx(full["history"][-1]["loss"], rel=1e-4)
    a, b = ckpt_io.load(tmp_path / "f" / "m.pt"), ckpt_io.load(tmp_path / "p" / "m.pt")
    assert a.kind == "simlpe" and a.meta["train_config"]["loss"]["vel"] == 1.0
    assert all(torch.allclose(a.state_dict[k], b.state_dict[k], atol=1e-5) for k in a.state_dict)


def test_echo_with_simlpe_path_trains_and_paraphrases_are_used(tmp_path):
    from echo_model.forecast.text import TextEncoder, TRAIN_PARAPHRASES
    from echo_model.forecast.train import to_batches

    w = _windows(2)
    w[0].labels = ["hugging"] * len(w[0])
    w[0].texts = ["two people hug"] * len(w[0])
    data = to_batches(w, TextEncoder(), paraphrases=True)
    assert data.text_alts.shape == (len(w[0]), 1 + len(TRAIN_PARAPHRASES["hugging"]))
    assert data.text_table.shape[0] == 1 + len(TRAIN_PARAPHRASES["hugging"])
    cfg = dict(TINY, use_dct=True, simlpe_path=True, simlpe_blocks=2)
    s = train(_cfg(tmp_path, epochs=3, model_config=cfg, loss=None), windows=w)
    assert s["history"][-1]["loss"] < s["history"][0]["loss"]
    ck = ckpt_io.load(tmp_path / "m.pt")
    assert any(k.startswith("simlpe.") for k in ck.state_dict)


def test_init_path_starts_echo_as_the_trained_simlpe(tmp_path):
    from echo_model.forecast.simlpe import SiMLPe

    train(_cfg(tmp_path, model="simlpe", model_config={"n_blocks": 2}, epochs=1, out=str(tmp_path / "s.pt"), lr=1e-2),
          windows=_windows(1))
    sim = ckpt_io.load(tmp_path / "s.pt").build()
    cfg = dict(TINY, simlpe_path=True, simlpe_blocks=2)
    train(_cfg(tmp_path, epochs=1, lr=0.0, warmup_epochs=0, model_config=cfg, init_path=str(tmp_path / "s.pt")),
          windows=_windows(1))
    echo = ckpt_io.load(tmp_path / "m.pt").build()
    obs = torch.from_numpy(_windows(1)[0].obs[:3])
    with torch.no_grad():
        assert torch.allclose(echo(obs)["pred"], sim(obs)["pred"], atol=1e-5)
    assert isinstance(sim, SiMLPe)
    frozen = train(_cfg(tmp_path, epochs=2, model_config=cfg, init_path=str(tmp_path / "s.pt"), simlpe_lr_scale=0.0,
                        out=str(tmp_path / "fr.pt")), windows=_windows(1))
    assert frozen["history"][-1]["loss"] < frozen["history"][0]["loss"]
    fr = ckpt_io.load(tmp_path / "fr.pt").state_dict
    src = ckpt_io.load(tmp_path / "s.pt").state_dict
    assert all(torch.equal(fr["simlpe." + k[len("core."):]], v) for k, v in src.items() if k.startswith("core."))
    with pytest.raises(ValueError, match="simlpe_blocks"):
        train(_cfg(tmp_path, epochs=1, model_config=dict(cfg, simlpe_blocks=3), init_path=str(tmp_path / "s.pt")),
              windows=_windows(1))


def test_gate_ramp_is_the_grid_point_with_the_lowest_val_error_and_is_written_to_the_checkpoint(tmp_path):
    from echo_model.forecast.text import TextEncoder
    from echo_model.forecast.train import RAMP_OFFSETS, RAMP_SLOPES, choose_gate_ramp, masked_jpe_mm, to_batches

    cfg = dict(TINY, use_dct=True, simlpe_path=True, simlpe_blocks=1, path_gate=True)
    first = train(TrainConfig(**{**_cfg(tmp_path).__dict__, "epochs": 1, "model_config": cfg}), windows=_windows())
    val = to_batches(_windows(3), TextEncoder())
    model = ckpt_io.load(first["out"]).build().eval()
    torch.nn.init.normal_(model.simlpe.fc_out.weight, std=0.05)  # the two parts disagree
    a, b, jpe = choose_gate_ramp(model, val)
    h = model.config.horizon
    frac = torch.arange(1, h + 1, dtype=torch.float32) / h

    def val_jpe(a_: float, b_: float) -> float:
        with torch.no_grad():
            model.path_gate.copy_((a_ + b_ * frac).view(h, 1, 1).expand_as(model.path_gate))
        return masked_jpe_mm(model, val, "cpu")

    assert val_jpe(a, b) == pytest.approx(jpe, rel=1e-4)
    for other in ((RAMP_OFFSETS[0], RAMP_SLOPES[0]), (RAMP_OFFSETS[-1], RAMP_SLOPES[-1]), (0.0, 5.0)):
        assert jpe <= val_jpe(*other) + 1e-6
    out = tmp_path / "ramp.pt"
    summary = train(TrainConfig(**{**_cfg(tmp_path).__dict__, "out": str(out), "init": first["out"], "gate_ramp": True,
                                   "model_config": cfg}), windows=_windows(), val_windows=_windows(3))
    ramp = summary["history"][-1]["gate_ramp"]
    gate = ckpt_io.load(out).build().path_gate.detach().float()
    assert torch.allclose(gate[:, 0, 0], ramp[0] + ramp[1] * frac, atol=1e-2)  # fp16 checkpoints are not stored here
    with pytest.raises(ValueError, match="--gate-ramp needs --val"):
        train(TrainConfig(**{**_cfg(tmp_path).__dict__, "out": str(tmp_path / "x.pt"), "gate_ramp": True,
                             "model_config": cfg}), windows=_windows())
