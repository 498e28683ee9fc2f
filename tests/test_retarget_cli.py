"""``echo-hri retarget train|eval|demo`` end to end on a tiny run (needs SBU + the jvrc1 URDF)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from echo_model.data.spec import shared_dir
from echo_model.robots.search_path import shared_robots_dir

pytestmark = [
    pytest.mark.skipif(not (shared_dir() / "data/sbu_kinect").is_dir(), reason=f"SBU data absent under {shared_dir()}"),
    pytest.mark.skipif(not (shared_robots_dir() / "jvrc1/jvrc1.urdf").is_file(), reason="jvrc1 URDF absent"),
]


def test_train_eval_demo(tmp_path):
    from services.cli import app

    runner = CliRunner()
    ckpt = tmp_path / "tiny.pt"
    r = runner.invoke(app, ["retarget", "train", "--robots", "jvrc1", "--out", str(ckpt), "--data", "sbu?split=val",
                            "--steps", "3", "--batch", "16", "--eval-data", "sbu?split=val"])
    assert r.exit_code == 0, r.output
    side = json.loads(ckpt.with_suffix(".json").read_text())
    assert side["steps_done"] == 3 and "retarget train" in side["command"]
    assert side["metrics"]["jvrc1"]["poses"] > 0

    out = tmp_path / "eval.json"
    r = runner.invoke(app, ["retarget", "eval", "--checkpoint", str(ckpt), "--robot", "jvrc1", "--data", "sbu?split=val",
                            "--json", str(out), "--robot-poses", "200"])
    assert r.exit_code == 0, r.output
    m = json.loads(out.read_text())
    assert m["robot"] == "jvrc1" and m["poses"] == side["metrics"]["jvrc1"]["poses"]
    assert m["joint_mse_rad2"] > 0 and 0 <= m["limb_direction_error_deg"]["mean"] <= m["limb_direction_error_deg"]["p90"] <= 180

    demo = tmp_path / "demo"
    r = runner.invoke(app, ["retarget", "demo", "--checkpoint", str(ckpt), "--robot", "jvrc1", "--data", "sbu?split=val",
                            "--out", str(demo), "--frames", "3"])
    assert r.exit_code == 0, r.output
    traj = json.loads((demo / "trajectory.json").read_text())
    npz = np.load(demo / "trajectory.npz")
    pos = np.asarray(traj["positions"])
    assert pos.shape == npz["positions"].shape and pos.shape[1] == len(traj["joint_names"]) == 20
    assert (demo / "strip.png").stat().st_size > 10_000

    r = runner.invoke(app, ["retarget", "eval", "--checkpoint", str(ckpt), "--robot", "tiago_dual", "--data", "sbu?split=val"])
    assert r.exit_code != 0 and "no robot 'tiago_dual'" in str(r.exception)
