"""The robot as an agent of the forecast: a new robot joins the shared space and runs through `hri eval`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from echo_model.robots.search_path import shared_robots_dir

torch.set_num_threads(1)
JVRC = shared_robots_dir() / "jvrc1/jvrc1.urdf"
pytestmark = pytest.mark.skipif(not JVRC.is_file(), reason=f"jvrc1 URDF absent under {shared_robots_dir()}")
DATA = "synthetic?n=2&seed=3&duration=2.5"


def _arms_only_config(tmp_path) -> str:
    """A robot the shared space has never seen: JVRC-1's arms only (14 joints, torso and neck held)."""
    base = yaml.safe_load((Path(__file__).resolve().parents[1] / "echo_model/robots/configs/jvrc1.yaml").read_text())
    base.pop("controllers", None)  # ros2_control groups name the torso and neck joints left out here
    base["name"] = "jvrc1_arms"
    base["urdf"] = [str(JVRC)]
    base["joints"] = [j for j in base["joints"] if "SHOULDER" in j or "ELBOW" in j or "WRIST" in j]
    path = tmp_path / "jvrc1_arms.yaml"
    path.write_text(yaml.safe_dump(base))
    return str(path)


def test_new_robot_gets_an_encoder_decoder_and_runs_through_hri_eval(tmp_path):
    from echo_model.retarget import checkpoint as ck
    from echo_model.retarget.data import human_poses
    from echo_model.retarget.train import TrainConfig, build_model
    from echo_model.robots import get_robot
    from services.cli import app

    # A (tiny, barely trained) shared space for jvrc1, as `retarget train` writes it.
    jvrc = get_robot("jvrc1")
    humans = human_poses(DATA)
    space = build_model([jvrc], humans, TrainConfig(latent_dim=8, hidden=32, layers=1)).eval()
    table = {"jvrc1": {"joint_names": list(jvrc.joint_names), "lower": jvrc.lower.tolist(), "upper": jvrc.upper.tolist()}}
    base = ck.save(tmp_path / "base.pt", space, table, {"command": "test"})

    runner = CliRunner()
    cfg = _arms_only_config(tmp_path)
    grown = tmp_path / "grown.pt"
    r = runner.invoke(app, ["retarget", "add-robot", "--robot", "jvrc1_arms", "--robot-config", cfg, "--checkpoint", str(base),
                            "--out", str(grown), "--data", DATA, "--steps", "3", "--batch", "16"])
    assert r.exit_code == 0, r.output
    new_space, new_table, meta = ck.load(grown)
    assert sorted(new_space.config.robots) == ["jvrc1", "jvrc1_arms"] and new_space.config.robots["jvrc1_arms"] == 14
    assert meta["added_robots"][0]["robot"] == "jvrc1_arms"
    # The human side and the old robot are untouched.
    for k, v in space.state_dict().items():
        torch.testing.assert_close(new_space.state_dict()[k], v)

    # ECHO in the shared space, trained on human–human data only, before the new robot existed.
    sf = tmp_path / "sf.pt"
    r = runner.invoke(app, ["hri", "train", "--out", str(sf), "--data", DATA, "--checkpoint", str(base), "--steps", "2",
                            "--batch", "4", "--d-model", "16"])
    assert r.exit_code == 0, r.output

    out = tmp_path / "hri.json"
    r = runner.invoke(app, ["hri", "eval", "--robot", "jvrc1_arms", "--robot-config", cfg, "--data", DATA,
                            "--checkpoint", str(grown), "--shared", str(sf), "--echo", "none", "--json", str(out), "--stride", "8"])
    assert r.exit_code == 0, r.output
    res = json.loads(out.read_text())
    assert res["robot"] == "jvrc1_arms" and res["windows"] > 0
    m = res["methods"]["shared"]
    for key in ("joint_rmse_rad", "limb_direction_error_deg", "human_jpe_mm"):
        assert len(m[key]) == len(res["horizons_s"]) and all(np.isfinite(m[key]))
    assert all(0 <= v <= 180 for v in m["limb_direction_error_deg"])

    # A shared forecaster refuses a shared space whose human side it was not trained on.
    from echo_model.retarget import shared_train as st

    torch.manual_seed(1)
    other = build_model([jvrc], humans, TrainConfig(latent_dim=8, hidden=32, layers=1))
    with pytest.raises(ck.CheckpointError, match="human side"):
        st.load(sf, other)


def test_shipped_shared_forecaster_fits_the_shipped_shared_space():
    from echo_model.retarget import checkpoint as ck
    from echo_model.retarget import shared_train as st

    space, _, _ = ck.load(None)
    model, meta = st.load(None, space)
    assert meta["command"].startswith("echo-hri hri train")
    obs = torch.zeros(1, 2, model.config.observe, 22, 3)
    obs[..., :, 1] = torch.linspace(0, 1.5, 22)  # heights; hips/shoulders apart along x for a facing
    obs[..., 1, 0], obs[..., 2, 0], obs[..., 16, 0], obs[..., 17, 0] = 0.1, -0.1, 0.2, -0.2
    obs[:, 1, ..., 2] += 1.5
    with torch.no_grad():
        pred, _ = model.forecast_humans(obs)
    assert pred.shape == (1, 2, model.config.horizon, 22, 3) and torch.isfinite(pred).all()
