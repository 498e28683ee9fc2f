"""``echo-hri eval``: JSON format, skipped windows, default horizons, MLP row, shipped weights on SBU."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from echo_model.forecast import checkpoint as ckpt_io
from echo_model.forecast.evaluate import default_horizons, evaluate
from echo_model.data.spec import shared_dir

torch.set_num_threads(1)

SPEC = "synthetic?n=2&seed=0"
TINY = {"d_model": 32, "n_heads": 2, "n_self_layers": 1, "n_temporal_mlp": 1, "n_refine": 1}


def _ckpt(tmp_path: Path, kind: str, overrides: dict) -> Path:
    cfg = ckpt_io.make_config(kind, overrides)
    torch.manual_seed(0)
    model = ckpt_io.build_model(kind, cfg)
    return ckpt_io.save(tmp_path / f"{kind}.pt", ckpt_io.Checkpoint(kind=kind, config=cfg, state_dict=model.state_dict()))


def test_eval_json_format_on_tiny_synthetic(tmp_path):
    echo = _ckpt(tmp_path, "echo", TINY)
    res = evaluate(SPEC, checkpoint=echo, horizons_s=[0.2, 0.5, 1.0, 1.5], mlp_checkpoint=tmp_path / "absent.pt",
                   simlpe_checkpoint=tmp_path / "absent_simlpe.pt")
    r = res.result
    assert list(r)[:6] == ["fps", "observe_s", "horizons_s", "windows", "skipped", "methods"]
    assert {"intent", "clips", "ci95", "per_label", "label_windows"} <= set(r)
    assert r["fps"] == 30 and r["observe_s"] == 0.5 and r["horizons_s"] == [0.2, 0.5, 1.0, 1.5]
    assert r["windows"] > 0 and r["skipped"] >= 0
    assert set(r["methods"]) == {"echo", "zero_velocity", "constant_velocity"}  # mlp omitted...
    assert any("mlp" in w for w in res.warnings) and any("simlpe" in w for w in res.warnings)  # ...and warnings say so
    for row in r["methods"].values():
        assert set(row) == {"JPE", "AJPE", "FDE"}
        assert all(len(v) == 4 and all(math.isfinite(x) for x in v) for v in row.values())
    # An untrained ECHO (zero-initialised output) is exactly zero-velocity.
    assert np.allclose(r["methods"]["echo"]["JPE"], r["methods"]["zero_velocity"]["JPE"], atol=0.05)
    json.dumps(r)


def test_eval_counts_skipped_windows(tmp_path):
    echo = _ckpt(tmp_path, "echo", TINY)
    short = evaluate(SPEC, checkpoint=echo, horizons_s=[0.2], mlp_checkpoint=tmp_path / "x.pt").result
    long = evaluate(SPEC, checkpoint=echo, horizons_s=[0.2, 1.5], mlp_checkpoint=tmp_path / "x.pt").result
    # Every window start that fits the observation is either evaluated or skipped.
    assert short["windows"] + short["skipped"] == long["windows"] + long["skipped"]
    assert long["skipped"] - short["skipped"] == 2 * (45 - 6)  # 2 clips of >= 60 frames
    # The 0.2 s column does not depend on which other horizons were asked for... up to window set.
    assert long["windows"] < short["windows"]


def test_cli_eval_with_mlp_row_json_and_plot(tmp_path):
    from services.cli import app

    echo = _ckpt(tmp_path, "echo", TINY)
    mlp = _ckpt(tmp_path, "mlp", {"d_model": 16, "n_blocks": 2})
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    simlpe = _ckpt(tmp_path, "simlpe", {"n_blocks": 2})
    result = CliRunner().invoke(app, ["eval", "--data", SPEC, "--checkpoint", str(echo), "--mlp", str(mlp),
                                      "--simlpe", str(simlpe), "--horizons", "0.5,1.0", "--json", str(out),
                                      "--plot", str(png), "--intent", "none"])
    assert result.exit_code == 0, result.output
    r = json.loads(out.read_text())
    assert set(r["methods"]) == {"echo", "zero_velocity", "constant_velocity", "mlp", "simlpe"}
    assert r["intent"] == "none"
    assert r["horizons_s"] == [0.5, 1.0]
    assert png.stat().st_size > 1000
    assert "zero_velocity" in result.output and "JPE" in result.output


def test_cli_eval_errors_are_one_clear_line(tmp_path):
    from services.cli import app

    r = CliRunner().invoke(app, ["eval", "--data", SPEC, "--checkpoint", str(tmp_path / "nope.pt")])
    assert r.exit_code == 2 and "nope.pt" in r.output
    r = CliRunner().invoke(app, ["eval", "--data", "bogus:thing"])
    assert r.exit_code == 2 and "bogus" in r.output


def test_default_horizons_follow_what_the_data_holds():
    assert default_horizons([4.0, 4.0, 1.0], 0.5) == [0.2, 0.5, 1.0, 1.5]
    assert default_horizons([1.6, 1.5, 1.57, 2.7], 0.5) == [0.2, 0.5, 1.0]  # SBU-like
    assert default_horizons([0.8, 0.8], 0.5) == [0.2]


def test_mcap_spec_dispatches_to_recording_evaluator(monkeypatch):
    import echo_model.data.recording as rec

    calls = []

    def fake(path, horizons_s=None, observe_s=0.5):
        calls.append((path, horizons_s, observe_s))
        return {"fps": 30, "observe_s": observe_s, "horizons_s": horizons_s, "windows": 0, "skipped": 0, "methods": {}}

    monkeypatch.setattr(rec, "evaluate_recording", fake)
    res = evaluate("mcap:/tmp/x.mcap", horizons_s=[0.5], observe_s=0.5)
    assert calls == [("/tmp/x.mcap", [0.5], 0.5)]
    assert res.result["horizons_s"] == [0.5]


SBU_DIR = shared_dir() / "data" / "sbu_kinect"


@pytest.mark.needs_sbu
@pytest.mark.skipif(not SBU_DIR.is_dir(), reason=f"SBU Kinect data not found at {SBU_DIR}")
@pytest.mark.skipif(not ckpt_io.DEFAULT_ECHO.is_file(), reason="shipped echo_default.pt not built yet")
@pytest.mark.skipif(not ckpt_io.DEFAULT_SIMLPE.is_file(), reason="shipped simlpe_default.pt not built yet")
def test_cli_eval_sbu_with_shipped_weights(tmp_path):
    """The honest bars of docs/model.md on the held-out SBU pairs, with and without intent texts."""
    from services.cli import app

    for intent in ("label", "none"):
        out = tmp_path / f"sbu_{intent}.json"
        r = CliRunner().invoke(app, ["eval", "--data", f"sbu:{SBU_DIR}?split=test", "--intent", intent, "--json", str(out)])
        assert r.exit_code == 0, r.output
        res = json.loads(out.read_text())
        assert res["horizons_s"] == [0.2, 0.5, 1.0]  # SBU clips cannot hold 1.5 s after 0.5 s
        assert res["intent"] == intent and res["clips"] > 20
        methods = res["methods"]
        assert {"echo", "zero_velocity", "constant_velocity", "simlpe", "mlp"} <= set(methods)
        echo, zv = methods["echo"], methods["zero_velocity"]
        for i, h in enumerate(res["horizons_s"]):
            # ECHO beats siMLPe, the MLP and constant velocity at every horizon (0.2 s: by 5 %, inside the intervals)...
            for base in ("simlpe", "mlp", "constant_velocity"):
                assert echo["JPE"][i] < methods[base]["JPE"][i], (intent, h, base, methods)
            # ...and is no worse than standing still on JPE and AJPE, 0.2 s included.
            assert echo["JPE"][i] <= zv["JPE"][i] and echo["AJPE"][i] <= zv["AJPE"][i], (intent, h, methods)
        assert echo["JPE"][2] <= RATIO_1S[intent] * zv["JPE"][2], (intent, echo, zv)


RATIO_1S = {"label": 0.72, "none": 0.80}  # the bars; v7 on test 0.718 / 0.764 (docs/model.md)
