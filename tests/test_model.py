"""ECHO network: shapes, ablation switches, single-person mode, person-frame invariance."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from echo_model.forecast.model import ABLATIONS, EchoConfig, EchoModel, PoseDecoder, PoseEncoder, ablation, dct_matrix, person_frame, to_frame

torch.set_num_threads(1)

SMALL = EchoConfig(d_model=32, n_heads=2, n_self_layers=1, n_temporal_mlp=1, n_refine=2, dropout=0.0)


def _skeleton_batch(b: int, p: int = 2, seed: int = 0) -> torch.Tensor:
    """Plausible-ish dyads: a random pose per person, offset 1.5 m apart, with small motion."""
    g = torch.Generator().manual_seed(seed)
    base = torch.randn(b, p, 1, 22, 3, generator=g) * 0.2 + torch.tensor([0.0, 1.0, 0.0])
    if p == 2:
        base[:, 1] += torch.tensor([0.3, 0.0, 1.5])
    motion = torch.cumsum(torch.randn(b, p, 15, 1, 3, generator=g) * 0.01, dim=2)
    return base + motion


def _model(cfg: EchoConfig, seed: int = 0) -> EchoModel:
    """A model as after some training: the zero-initialised output layer gets random weights."""
    torch.manual_seed(seed)
    m = EchoModel(cfg).eval()
    torch.nn.init.normal_(m.decoder.net[-1].weight, std=0.05)
    return m


def _rot_y(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_shapes_two_persons_and_text():
    m = _model(SMALL)
    obs = _skeleton_batch(3)
    out = m(obs, torch.randn(3, 384), torch.tensor([True, False, True]))
    assert out["pred"].shape == (3, 2, 45, 22, 3)
    assert out["ind"].shape == (3, 2, 45, 22, 3)
    assert torch.isfinite(out["pred"]).all()


def test_default_config_matches_paper_windows():
    cfg = EchoConfig()
    assert (cfg.observe, cfg.horizon, cfg.window) == (15, 45, 60)


def test_single_person_mode_skips_social_refinement():
    m = _model(SMALL)
    obs = _skeleton_batch(2, p=1)
    out = m(obs)
    assert out["pred"].shape == (2, 1, 45, 22, 3)
    assert torch.equal(out["pred"], out["ind"])
    # With two persons the refinement changes the forecast.
    out2 = m(_skeleton_batch(2, p=2))
    assert not torch.allclose(out2["pred"], out2["ind"])


def test_single_person_forecast_ignores_absent_partner():
    """Person 0 alone must not depend on what a partner would have done (there is none)."""
    m = _model(SMALL)
    obs = _skeleton_batch(1, p=2)
    alone = m(obs[:, :1])["pred"]
    assert alone.shape == (1, 1, 45, 22, 3)
    ind_pair = m(obs)["ind"][:, :1]  # individual branch of person 0 never sees person 1...
    # ...except through the shared person frame, which is person 0's in both cases.
    assert torch.allclose(alone, ind_pair, atol=1e-5)


@pytest.mark.parametrize("name", [n for n in ABLATIONS if n not in ("full", "no_l_ind")])
def test_each_ablation_switch_changes_the_computation(name):
    """Same weights (where shared), switch flipped -> different forecast."""
    full = _model(SMALL)
    abl = EchoModel(ablation(name, SMALL)).eval()
    missing, _ = abl.load_state_dict(full.state_dict(), strict=False)
    assert not missing, f"{name}: ablated model has parameters the full one lacks: {missing}"
    obs = _skeleton_batch(2)
    emb, has = torch.randn(2, 384), torch.tensor([True, True])
    with torch.no_grad():
        a, b = full(obs, emb, has)["pred"], abl(obs, emb, has)["pred"]
    assert a.shape == b.shape
    assert not torch.allclose(a, b, atol=1e-5), f"ablation {name} did not change the output"


def test_no_l_ind_is_a_loss_switch():
    from echo_model.forecast.losses import LossWeights
    from echo_model.forecast.train import TrainConfig, _loss_weights

    cfg = TrainConfig(data=["x"], out="y")
    assert _loss_weights(cfg, ablation("no_l_ind")).ind == 0.0
    assert _loss_weights(cfg, EchoConfig()).ind == LossWeights().ind > 0


def test_text_token_matters_and_no_text_ignores_it():
    m = _model(SMALL)
    obs = _skeleton_batch(1)
    e1, e2 = torch.randn(1, 384), torch.randn(1, 384)
    yes = torch.tensor([True])
    with torch.no_grad():
        p1, p2 = m(obs, e1, yes)["pred"], m(obs, e2, yes)["pred"]
        none_a, none_b = m(obs, e1, ~yes)["pred"], m(obs)["pred"]
    assert not torch.allclose(p1, p2)
    assert torch.allclose(none_a, none_b)  # has_text False -> learned no-intent token
    blind = _model(replace(SMALL, use_text=False))
    with torch.no_grad():
        assert torch.allclose(blind(obs, e1, yes)["pred"], blind(obs, e2, yes)["pred"])


def test_residual_starts_near_last_pose():
    """With the residual, a forecast stays within decoder range of the last observed pose."""
    m = _model(SMALL)
    obs = _skeleton_batch(1) + torch.tensor([5.0, 0.0, -3.0])
    with torch.no_grad():
        pred = m(obs)["pred"]
    last = obs[:, :, -1:]
    assert (pred - last).abs().max() < 2.0


@pytest.mark.parametrize("angle,shift", [(0.7, (1.0, 0.0, -2.0)), (-2.5, (-3.0, 0.0, 0.5)), (math.pi, (0.0, 0.0, 0.0))])
def test_person_frame_invariance(angle, shift):
    """Rotating about Y / translating the input moves the forecast the same way."""
    m = _model(SMALL)
    obs = _skeleton_batch(2, seed=3)
    r, t = _rot_y(angle), torch.tensor(shift)
    moved = obs @ r.T + t
    with torch.no_grad():
        a = m(obs)["pred"] @ r.T + t
        b = m(moved)["pred"]
    assert torch.allclose(a, b, atol=1e-4)


def test_without_person_frame_the_model_is_not_invariant():
    """The invariance above comes from the person frame (the test would catch its loss)."""
    m = _model(replace(SMALL, person_frame=False))
    obs = _skeleton_batch(1, seed=3)
    r, t = _rot_y(0.7), torch.tensor([1.0, 0.0, -2.0])
    with torch.no_grad():
        a = m(obs)["pred"] @ r.T + t
        b = m(obs @ r.T + t)["pred"]
    assert not torch.allclose(a, b, atol=1e-3)


def test_person_frame_faces_plus_z():
    obs = torch.zeros(1, 1, 15, 22, 3)
    # Hips/shoulders across +X (left) -> -X (right): a person facing +Z.
    for j, x in ((1, 0.1), (2, -0.1), (16, 0.2), (17, -0.2)):
        obs[..., j, 0] = x
    obs[..., 0, :] = torch.tensor([0.0, 0.9, 0.0])
    r = _rot_y(1.0)
    turned = obs @ r.T + torch.tensor([2.0, 0.0, 1.0])
    origin, rot = person_frame(turned)
    local = to_frame(turned, origin, rot)
    assert torch.allclose(local, obs, atol=1e-5)
    assert origin[0, 1] == 0.0  # height is not translated


def test_swappable_encoder_decoder_are_used():
    class CountingEncoder(PoseEncoder):
        calls = 0

        def forward(self, pose):
            CountingEncoder.calls += 1
            return super().forward(pose)

    enc, dec = CountingEncoder(22, SMALL.d_model), PoseDecoder(22, SMALL.d_model)
    m = EchoModel(SMALL, encoder=enc, decoder=dec).eval()
    assert m.encoder is enc and m.decoder is dec
    m(_skeleton_batch(1))
    assert CountingEncoder.calls == 1


def test_untrained_model_starts_at_zero_velocity():
    torch.manual_seed(0)
    m = EchoModel(SMALL).eval()
    obs = _skeleton_batch(2)
    with torch.no_grad():
        pred = m(obs)["pred"]
    assert torch.allclose(pred, obs[:, :, -1:].expand_as(pred), atol=1e-5)


@pytest.mark.parametrize("cfg", [SMALL, replace(SMALL, use_dct=True)])
def test_inference_without_ind_gives_the_same_forecast(cfg):
    m = _model(cfg)
    obs = _skeleton_batch(2)
    with torch.no_grad():
        full, fast = m(obs), m(obs, need_ind=False)
    assert "ind" not in fast
    assert torch.allclose(full["pred"], fast["pred"], atol=1e-6)
    assert torch.equal(m(obs[:, :1], need_ind=False)["pred"], m(obs[:, :1], need_ind=False)["ind"])


def test_dct_matrix_is_orthonormal():
    d = dct_matrix(60)
    assert torch.allclose(d @ d.T, torch.eye(60), atol=1e-5)


def test_bad_input_names_obs():
    m = _model(SMALL)
    with pytest.raises(ValueError, match="obs"):
        m(torch.zeros(1, 2, 10, 22, 3))
    with pytest.raises(ValueError, match="persons"):
        m(torch.zeros(1, 3, 15, 22, 3))
    with pytest.raises(ValueError, match="text_emb"):
        m(torch.zeros(1, 2, 15, 22, 3), torch.zeros(1, 10), torch.tensor([True]))


def test_config_round_trip_and_unknown_key():
    cfg = ablation("dct_input")
    assert EchoConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="bogus"):
        EchoConfig.from_dict({"bogus": 1})
    with pytest.raises(ValueError, match="unknown ablation"):
        ablation("nope")


def test_simlpe_and_echo_with_simlpe_path_start_as_zero_velocity_and_keep_invariance():
    from echo_model.forecast.simlpe import SiMLPe, SiMLPeConfig

    obs = _skeleton_batch(3)
    last = obs[:, :, -1:].expand(-1, -1, 45, -1, -1)
    sim = SiMLPe(SiMLPeConfig(n_blocks=3)).eval()
    echo = EchoModel(replace(SMALL, use_dct=True, simlpe_path=True, simlpe_blocks=2)).eval()
    with torch.no_grad():
        assert torch.allclose(sim(obs)["pred"], last, atol=1e-5)
        out = echo(obs)
        assert torch.allclose(out["pred"], last, atol=1e-5) and out["base"].shape == last.shape
        for m in (sim.core.fc_out, echo.simlpe.fc_out):
            torch.nn.init.normal_(m.weight, std=0.05)
        torch.nn.init.normal_(echo.decoder.net[-1].weight, std=0.05)
        rot = _rot_y(0.7)
        shift = torch.tensor([0.4, 0.0, -1.1])
        moved = obs @ rot.T + shift
        for model in (sim, echo):
            a = model(obs)["pred"] @ rot.T + shift
            b = model(moved)["pred"]
            assert torch.allclose(a, b, atol=1e-4)


def test_path_gate_blends_the_plain_echo_and_the_simlpe_path():
    cfg = replace(SMALL, use_dct=True, simlpe_path=True, simlpe_blocks=2, path_gate=True)
    gated = _model(cfg)
    plain = EchoModel(replace(cfg, simlpe_path=False, path_gate=False)).eval()
    missing, unexpected = plain.load_state_dict(gated.state_dict(), strict=False)
    assert not missing and unexpected and all(k.startswith(("simlpe.", "path_gate")) for k in unexpected)
    obs = _skeleton_batch(2)
    with torch.no_grad():
        torch.nn.init.normal_(gated.simlpe.fc_out.weight, std=0.05)
        base = gated(obs)["base"]
        e = plain(obs)["pred"]
        assert torch.allclose(gated(obs)["pred"], 0.5 * (base + e), atol=1e-5)  # gate 0 -> sigmoid 0.5
        gated.path_gate.fill_(-30.0)
        assert torch.allclose(gated(obs)["pred"], base, atol=1e-5)
        gated.path_gate.fill_(30.0)
        assert torch.allclose(gated(obs)["pred"], e, atol=1e-5)


def test_fewer_tokens_keep_shapes_invariance_and_refuse_what_does_not_fit():
    """patch (several poses per token) and dct_keep (only the lowest DCT coefficients) cut the tokens."""
    for cfg, tokens in ((replace(SMALL, use_dct=True, patch=3), SMALL.window // 3),
                        (replace(SMALL, use_dct=False, patch=3), SMALL.window // 3),
                        (replace(SMALL, use_dct=True, dct_keep=20), 20)):
        m = _model(cfg)
        assert m.time_emb.shape[0] == tokens
        obs = _skeleton_batch(2)
        rot, shift = _rot_y(0.7), torch.tensor([0.4, 0.0, -1.1])
        with torch.no_grad():
            out = m(obs)
            assert out["pred"].shape == (2, 2, SMALL.horizon, 22, 3)
            assert torch.allclose(out["pred"] @ rot.T + shift, m(obs @ rot.T + shift)["pred"], atol=1e-4)
    with pytest.raises(ValueError, match="patch=4 must divide"):
        replace(SMALL, use_dct=False, patch=4)
    with pytest.raises(ValueError, match="own pose encoder"):
        EchoModel(replace(SMALL, patch=3), encoder=PoseEncoder(22, SMALL.d_model))
    with pytest.raises(ValueError, match="dct_keep=20 needs use_dct"):
        replace(SMALL, use_dct=False, dct_keep=20)
    # Keeping every coefficient is the plain DCT model, weight for weight.
    full, kept = _model(replace(SMALL, use_dct=True)), EchoModel(replace(SMALL, use_dct=True, dct_keep=SMALL.window)).eval()
    kept.load_state_dict(full.state_dict())
    obs = _skeleton_batch(2)
    with torch.no_grad():
        assert torch.allclose(full(obs)["pred"], kept(obs)["pred"], atol=1e-5)

