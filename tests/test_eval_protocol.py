"""The honest eval protocol: intent modes, bootstrap intervals over clips, per-label rows, npz clips."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from echo_model.forecast import checkpoint as ckpt_io
from echo_model.forecast import evaluate as ev
from echo_model.data.spec import SpecError, load
from echo_model.forecast.text import HELDOUT_PARAPHRASES, TRAIN_PARAPHRASES

torch.set_num_threads(1)

TINY = {"d_model": 32, "n_heads": 2, "n_self_layers": 1, "n_temporal_mlp": 1, "n_refine": 1}


def _echo(tmp_path: Path) -> Path:
    cfg = ckpt_io.make_config("echo", TINY)
    torch.manual_seed(0)
    model = ckpt_io.build_model("echo", cfg)
    with torch.no_grad():  # a non-zero output layer, so the forecast depends on the text
        model.decoder.net[-1].weight.normal_(0, 0.01)
    return ckpt_io.save(tmp_path / "echo.pt", ckpt_io.Checkpoint(kind="echo", config=cfg, state_dict=model.state_dict()))


def _write_clips(folder: Path, n: int = 4) -> list:
    """Synthetic scenes saved as npz clips; half labelled hugging, half punching (SBU labels)."""
    folder.mkdir(parents=True, exist_ok=True)
    seqs = load(f"synthetic?n={n}&seed=3&duration=3")
    for i, s in enumerate(seqs):
        label = "hugging" if i % 2 == 0 else "punching"
        np.savez(folder / f"clip{i}.npz", joints=s.joints, fps=np.float64(s.fps), layout=np.str_("intergen22"),
                 valid=s.valid, text=np.str_(f"sentence {label}"), label=np.str_(label))
    return seqs


@pytest.fixture(scope="module")
def encoder():
    from echo_model.forecast.text import TextEncoder

    return TextEncoder()


def _eval(spec, echo, tmp_path, encoder, **kw):
    return ev.evaluate(spec, checkpoint=echo, horizons_s=[0.2, 0.5, 1.0], mlp_checkpoint=tmp_path / "none.pt",
                       simlpe_checkpoint=tmp_path / "none.pt", text_encoder=encoder, **kw).result


def test_npz_clips_round_trip_into_eval(tmp_path, encoder):
    seqs = _write_clips(tmp_path / "clips")
    back = load(f"npz:{tmp_path / 'clips'}")
    assert [b.name for b in back] == [f"clip{i}" for i in range(len(seqs))]
    for a, b in zip(seqs, back):
        assert np.allclose(a.joints, b.joints) and (a.valid == b.valid).all() and b.fps == a.fps
    assert back[0].label == "hugging" and back[1].text == "sentence punching"
    one = load(f"npz:{tmp_path / 'clips' / 'clip0.npz'}")
    assert len(one) == 1
    r = _eval(f"npz:{tmp_path / 'clips'}", _echo(tmp_path), tmp_path, encoder)
    assert r["clips"] == len(seqs) and r["windows"] > 0
    assert set(r["per_label"]["echo"]) == {"hugging", "punching"}


def test_npz_other_layout_and_unmeasured_joints(tmp_path):
    rng = np.random.default_rng(0)
    joints = rng.normal(size=(2, 20, 15, 3)) * 0.2 + [0, 1, 0]
    valid = np.ones((2, 20, 15), bool)
    valid[1, 3:6, 4] = False
    joints[1, 3:6, 4] = np.nan  # not measured: any value, NaN included
    np.savez(tmp_path / "k.npz", joints=joints, fps=np.array(15.0), layout=np.str_("sbu15"), valid=valid)
    (seq,) = load(f"npz:{tmp_path / 'k.npz'}")
    assert seq.joints.shape == (2, 20, 22, 3) and np.isfinite(seq.joints).all() and seq.fps == 15.0
    assert not seq.valid.all() and seq.valid[0].any()


@pytest.mark.parametrize("arrays, needle", [
    ({"fps": 30.0, "layout": "intergen22"}, "missing array(s) ['joints']"),
    ({"joints": np.zeros((3, 10, 22, 3)), "fps": 30.0, "layout": "intergen22"}, "array 'joints'"),
    ({"joints": np.zeros((1, 10, 21, 3)), "fps": 30.0, "layout": "intergen22"}, "array 'joints'"),
    ({"joints": np.full((1, 10, 22, 3), np.nan), "fps": 30.0, "layout": "intergen22"}, "array 'joints': NaN"),
    ({"joints": np.zeros((1, 10, 22, 3)), "fps": -1.0, "layout": "intergen22"}, "array 'fps'"),
    ({"joints": np.zeros((1, 10, 22, 3)), "fps": 30.0, "layout": "nosuch"}, "array 'layout'"),
    ({"joints": np.zeros((1, 10, 22, 3)), "fps": 30.0, "layout": "intergen22", "valid": np.ones((1, 10, 21), bool)},
     "array 'valid'"),
    ({"joints": np.zeros((1, 10, 22, 3)), "fps": 30.0, "layout": "intergen22", "valid": np.ones((1, 10, 22))},
     "array 'valid': must be bool"),
    ({"joints": np.zeros((1, 10, 22, 3)), "fps": 30.0, "layout": "intergen22", "text": np.zeros(3)}, "array 'text'"),
])
def test_malformed_npz_names_the_file_and_the_array(tmp_path, arrays, needle):
    path = tmp_path / "bad.npz"
    np.savez(path, **{k: (np.str_(v) if isinstance(v, str) else np.asarray(v)) for k, v in arrays.items()})
    with pytest.raises(SpecError) as exc:
        load(f"npz:{path}")
    msg = str(exc.value)
    assert needle in msg and str(path) in msg and "\n" not in msg


def test_unreadable_npz_and_cli_error_is_one_line(tmp_path):
    from services.cli import app

    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    with pytest.raises(SpecError, match="junk.npz: not a readable .npz"):
        load(f"npz:{tmp_path / 'junk.npz'}")
    np.savez(tmp_path / "obj.npz", joints=np.array([object()], dtype=object), fps=30.0, layout=np.str_("intergen22"))
    r = CliRunner().invoke(app, ["eval", "--data", f"npz:{tmp_path / 'obj.npz'}"])
    assert r.exit_code == 2 and "obj.npz" in r.output and len(r.output.strip().splitlines()) == 1, r.output
    with pytest.raises(SpecError, match="no such file"):
        load(f"npz:{tmp_path / 'absent'}")


def test_intent_modes_change_only_the_text(tmp_path, monkeypatch, encoder):
    _write_clips(tmp_path / "clips")
    echo = _echo(tmp_path)
    seen = {}
    real = ev._predict

    def spy(model, obs, texts, horizon, encoder, batch_size=256):
        seen.setdefault(current, []).append((obs.copy(), list(texts)))
        return real(model, obs, texts, horizon, encoder, batch_size)

    monkeypatch.setattr(ev, "_predict", spy)
    results = {}
    for current in ("label", "none", "one person hugs the other", "heldout:1"):
        results[current] = _eval(f"npz:{tmp_path / 'clips'}", echo, tmp_path, encoder, intent=current)
    (obs_label, texts_label), = seen["label"]
    labels = ["hugging" if t.endswith("hugging") else "punching" for t in texts_label]
    assert set(texts_label) == {"sentence hugging", "sentence punching"}
    assert seen["none"][0][1] == [None] * len(texts_label)
    assert seen["one person hugs the other"][0][1] == ["one person hugs the other"] * len(texts_label)
    assert seen["heldout:1"][0][1] == [HELDOUT_PARAPHRASES[lbl][1] for lbl in labels]
    for mode, r in results.items():
        assert np.array_equal(seen[mode][0][0], obs_label)  # same windows, same observations
        assert r["intent"] == mode and r["windows"] == results["label"]["windows"]
        for base in ("zero_velocity", "constant_velocity"):  # text-blind rows do not move
            assert r["methods"][base] == results["label"]["methods"][base]
    assert results["none"]["methods"]["echo"] != results["label"]["methods"]["echo"]  # the text does reach ECHO
    with pytest.raises(ValueError, match="heldout:9"):
        _eval(f"npz:{tmp_path / 'clips'}", echo, tmp_path, encoder, intent="heldout:9")


def test_intervals_contain_the_mean_and_per_label_sums_match(tmp_path, encoder):
    _write_clips(tmp_path / "clips", n=6)
    echo = _echo(tmp_path)
    r = _eval(f"npz:{tmp_path / 'clips'}", echo, tmp_path, encoder)
    assert r["clips"] == 6 and sum(r["label_windows"].values()) == r["windows"]
    for name, row in r["methods"].items():
        for metric, means in row.items():
            for mean, (lo, hi) in zip(means, r["ci95"][name][metric]):
                assert lo <= mean <= hi, (name, metric, mean, lo, hi)
                assert hi - lo > 0  # 6 different clips: the bootstrap does vary
    # Per-label JPE is the JPE of that label's clips alone; weighted by their joint counts they give the total.
    for label in ("hugging", "punching"):
        sub = tmp_path / label
        sub.mkdir()
        for f in sorted((tmp_path / "clips").glob("*.npz")):
            if str(np.load(f)["label"]) == label:
                (sub / f.name).write_bytes(f.read_bytes())
        alone = _eval(f"npz:{sub}", echo, tmp_path, encoder)
        for name in ("echo", "zero_velocity"):
            assert np.allclose(r["per_label"][name][label], alone["methods"][name]["JPE"], atol=0.011)
        assert alone["windows"] == r["label_windows"][label]
    seqs = load(f"npz:{tmp_path / 'clips'}")
    from echo_model.data.windows import make_windows
    from echo_model.forecast.metrics import error_sums

    win = make_windows(seqs, 15, 30, fps=30)
    sums = error_sums(win.obs[:, :, -1:].repeat(30, axis=2), win.fut, win.fut_valid)["JPE"]
    lab = np.asarray(win.labels)
    total, count = sums[0][:, [5, 14, 29]], sums[1][:, [5, 14, 29]]
    combined = sum(np.asarray(r["per_label"]["zero_velocity"][k]) * count[lab == k].sum(0) for k in ("hugging", "punching"))
    assert np.allclose(combined / count.sum(0), r["methods"]["zero_velocity"]["JPE"], atol=0.01)
    assert np.allclose(total.sum(0) / count.sum(0), r["methods"]["zero_velocity"]["JPE"], atol=0.01)
    json.dumps(r)


def test_paraphrase_sets_are_disjoint_and_cover_the_sbu_classes():
    from echo_model.data.sbu import CLASSES

    labels = {lbl for lbl, _ in CLASSES.values()}
    assert set(TRAIN_PARAPHRASES) == labels == set(HELDOUT_PARAPHRASES)
    for lbl in labels:
        assert len(HELDOUT_PARAPHRASES[lbl]) == 3
        seen = {t for t in TRAIN_PARAPHRASES[lbl]} | {text for l2, text in CLASSES.values() if l2 == lbl}
        assert not seen & set(HELDOUT_PARAPHRASES[lbl])
