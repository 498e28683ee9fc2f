"""Text encoder (offline, cached), checkpoints and the runtime Forecaster."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from echo_model.forecast import checkpoint as ckpt_io
from echo_model.forecast.forecaster import Forecaster
from echo_model.forecast.text import TEXT_DIM, TextEncoder, normalise

torch.set_num_threads(1)

TINY = {"d_model": 32, "n_heads": 2, "n_self_layers": 1, "n_temporal_mlp": 1, "n_refine": 1}


@pytest.fixture(scope="module")
def encoder():
    return TextEncoder()


def test_text_encoder_offline_384d_and_cached(encoder, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    a = encoder.embed("two people shake hands")
    assert a.shape == (TEXT_DIM,) and a.dtype == torch.float32
    assert torch.isclose(a.norm(), torch.tensor(1.0), atol=1e-3)  # all-MiniLM-L6-v2 normalises
    size = encoder.cache_size
    assert encoder.embed("  two people   shake hands ") is a  # same text -> cached tensor, no re-encode
    assert encoder.cache_size == size
    b = encoder.embed("two people hug")
    hi5 = encoder.embed("two people give each other a high five")
    # Semantics: handshake is closer to hug than to an unrelated sentence.
    other = encoder.embed("the stock market fell sharply today")
    assert float(a @ b) > float(a @ other)
    emb, has = encoder.batch(["two people hug", None, ""])
    assert emb.shape == (3, TEXT_DIM) and has.tolist() == [True, False, False]
    assert torch.equal(emb[0], b) and not emb[1].any()
    assert hi5.shape == (TEXT_DIM,)
    with pytest.raises(ValueError, match="empty"):
        encoder.embed("   ")
    assert normalise(None) is None and normalise(" a  b ") == "a b"


def _save_tiny(tmp_path, **kw):
    cfg = ckpt_io.make_config("echo", {**TINY, **kw})
    torch.manual_seed(0)
    model = ckpt_io.build_model("echo", cfg)
    torch.nn.init.normal_(model.decoder.net[-1].weight, std=0.05)
    ck = ckpt_io.Checkpoint(kind="echo", config=cfg, state_dict=model.state_dict(), data=["synthetic"], metrics={"x": 1})
    return ckpt_io.save(tmp_path / "tiny.pt", ck, half=True), model


def test_checkpoint_round_trip_fp16_and_errors(tmp_path):
    path, model = _save_tiny(tmp_path)
    ck = ckpt_io.load(path)
    assert ck.kind == "echo" and ck.data == ["synthetic"] and ck.metrics == {"x": 1}
    rebuilt = ck.build()
    for k, v in model.state_dict().items():
        assert torch.allclose(rebuilt.state_dict()[k], v, atol=2e-3), k
    with pytest.raises(ckpt_io.CheckpointError, match="missing.pt"):
        ckpt_io.load(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ckpt_io.CheckpointError, match="bad.pt"):
        ckpt_io.load(bad)


def test_forecaster_predicts_world_coordinates(tmp_path, encoder):
    path, _ = _save_tiny(tmp_path)
    f = Forecaster.load(path)
    assert (f.fps, f.observe_frames, f.horizon_frames) == (30.0, 15, 45)
    assert f.model_id.startswith("echo:tiny")
    rng = np.random.default_rng(0)
    obs = (rng.normal(size=(3, 2, 20, 22, 3)) * 0.2 + [4.0, 1.0, -2.0]).astype(np.float32)  # 20 >= 15 frames
    pred = f.predict(obs, ["two people hug", None, "two people hug"])
    assert pred.shape == (3, 2, 45, 22, 3) and pred.dtype == np.float32
    # World coordinates: forecasts stay near the observed scene, far from the origin.
    assert np.abs(pred.mean(axis=(1, 2, 3)) - obs[:, :, -1].mean(axis=(1, 2))).max() < 1.0
    # Only the last observe_frames are used.
    same = f.predict(obs[:, :, -15:], ["two people hug", None, "two people hug"])
    assert np.allclose(pred, same, atol=1e-5)
    single = f.predict(obs[:1, :1], None)
    assert single.shape == (1, 1, 45, 22, 3)


def test_forecaster_never_reencodes_a_known_intent(tmp_path, monkeypatch):
    path, _ = _save_tiny(tmp_path)
    f = Forecaster.load(path)
    obs = np.zeros((2, 2, 15, 22, 3), np.float32)
    obs[..., 1, 0], obs[..., 2, 0] = 0.1, -0.1
    f.predict(obs, ["two people hug", "two people hug"])
    calls = []
    original = f._text._encode
    monkeypatch.setattr(f._text, "_encode", lambda texts: (calls.append(texts), original(texts))[1])
    for _ in range(3):
        f.predict(obs, ["two people hug", None])
    assert calls == []  # cached: no encoder call on the hot path
    f.predict(obs, ["two people wave", None])
    assert len(calls) == 1


def test_the_intent_cache_is_bounded():
    from echo_model.forecast.text import TextEncoder

    enc = TextEncoder(max_cache=3)
    for text in ["a", "b", "c", "d"]:
        enc.embed(text)
    assert enc.cache_size == 3 and not enc.cached("a") and enc.cached("d")
    enc.embed("b")  # used again: now the most recent
    enc.embed("e")
    assert enc.cached("b") and not enc.cached("c")


def test_forecaster_rejects_bad_input(tmp_path):
    path, _ = _save_tiny(tmp_path)
    f = Forecaster.load(path)
    with pytest.raises(ValueError, match="observed frames"):
        f.predict(np.zeros((1, 2, 5, 22, 3), np.float32), [None])
    with pytest.raises(ValueError, match="obs must be"):
        f.predict(np.zeros((1, 2, 15, 17, 3), np.float32), [None])
    with pytest.raises(ValueError, match="intents"):
        f.predict(np.zeros((2, 2, 15, 22, 3), np.float32), [None])
    bad = np.zeros((1, 2, 15, 22, 3), np.float32)
    bad[0, 0, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        f.predict(bad, [None])


@pytest.mark.skipif(not ckpt_io.DEFAULT_ECHO.is_file(), reason="shipped echo_default.pt not built yet")
def test_shipped_default_loads_and_is_small():
    f = Forecaster.load()
    assert (f.fps, f.observe_frames, f.horizon_frames) == (30.0, 15, 45)
    assert ckpt_io.DEFAULT_ECHO.stat().st_size < 8 * 2**20
    ck = ckpt_io.load(ckpt_io.DEFAULT_ECHO)
    assert ck.data and ck.metrics and ck.meta.get("command")


def test_onnxruntime_forecasts_match_torch(tmp_path):
    path, _ = _save_tiny(tmp_path)
    ref = Forecaster.load(path)
    fast = Forecaster.load(path, runtime="onnxruntime")
    assert fast.runtime == "onnxruntime" and ref.runtime == "torch"
    rng = np.random.default_rng(1)
    for persons in (2, 1):
        for batch in (3, 1):  # the dynamic graph, and the fixed-batch session of the live call
            obs = rng.normal(0, 0.3, (batch, persons, 15, 22, 3)).astype(np.float32) + np.float32([0, 1, 0])
            intents = ["two people hug", None, "wave"][:batch]
            np.testing.assert_allclose(fast.predict(obs, intents), ref.predict(obs, intents), atol=1e-4)
    graph = fast._exported.graphs[2]
    assert graph.fixed[1].get_inputs()[0].shape[0] == 1  # batch 1 really has its own static session
    assert isinstance(graph.dynamic.get_inputs()[0].shape[0], str)
    with pytest.raises(ValueError, match="runtime 'tensorrt'"):
        Forecaster.load(path, runtime="tensorrt")
