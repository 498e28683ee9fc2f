"""Polish distillation (``retarget train --distill-polish N``): the targets are the starting
retargeter's polished outputs (mirrored poses included), and only the robot side learns them."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from typer.testing import CliRunner

from echo_model.retarget.retargeter import Retargeter
from echo_model.retarget.semantics import mirror_body
from echo_model.robots.search_path import shared_robots_dir
from test_retarget import synthetic_humans

torch.set_num_threads(1)
pytestmark = pytest.mark.skipif(not (shared_robots_dir() / "jvrc1/jvrc1.urdf").is_file(),
                                reason=f"jvrc1 URDF absent under {shared_robots_dir()}")
ITERS = 2


@pytest.fixture(scope="module")
def setup():
    from echo_model.retarget.train import TrainConfig, build_model
    from echo_model.robots import get_robot

    robot = get_robot("jvrc1")
    humans = synthetic_humans(96, seed=5)
    torch.manual_seed(0)
    cfg = TrainConfig(latent_dim=8, hidden=32, layers=1)
    return robot, humans, build_model([robot], humans, cfg).eval()


def _human_side(model) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.state_dict().items() if k.startswith(("human_", "bone_lengths"))}


def test_targets_are_the_retargeters_polished_outputs(setup):
    from echo_model.retarget.polish import Polisher
    from echo_model.retarget.semantics import human_segment_directions
    from echo_model.retarget.train import polish_targets

    robot, humans, model = setup
    t = polish_targets(model, [robot], humans, ITERS)["jvrc1"]
    rt = Retargeter(model, robot, polish=ITERS)
    np.testing.assert_array_equal(t, rt.retarget_local(humans).positions)
    net = rt.retarget_network(humans).positions
    assert not np.allclose(t, net)  # polished, not the network's output
    pol = Polisher(robot, rt._lower_np, rt._upper_np)
    dirs = human_segment_directions(humans)
    before = pol.polish(net, dirs, 0).objective_after
    after = pol.polish(t, dirs, 0).objective_after
    assert after.mean() < 0.9 * before.mean() and (after <= before + 1e-9).all()
    assert (t >= rt._lower_np).all() and (t <= rt._upper_np).all()
    with pytest.raises(ValueError, match="polish step"):
        polish_targets(model, [robot], humans, 0)


def test_first_step_distills_the_polished_pose_of_each_sampled_and_mirrored_human(setup):
    """The logged distill terms of step 1 equal the MSEs against the retargeter's polish of the
    very poses in the batch (a mirrored pose's target is the polish of the mirrored pose)."""
    from echo_model.retarget.train import TrainConfig, train

    robot, humans, model = setup
    start = copy.deepcopy(model)
    cfg = TrainConfig(steps=1, batch=64, latent_dim=8, hidden=32, layers=1, log_every=1, distill_polish=ITERS)
    res = train([robot], humans, cfg, model=copy.deepcopy(model), only_robots=True)
    rng = np.random.default_rng(cfg.seed)  # the batch train() draws first
    idx = rng.integers(0, len(humans), cfg.batch)
    flip = rng.random(cfg.batch) < 0.5
    batch = np.where(flip[:, None, None], mirror_body(humans)[idx], humans[idx]).astype(np.float32)
    assert flip.any() and (~flip).any()
    target = torch.as_tensor(Retargeter(start, robot, polish=ITERS).retarget_local(batch).positions)
    with torch.no_grad():
        tn = start.normalize_q("jvrc1", target)
        qn = start.decode_robot_normalized("jvrc1", start.encode_human(torch.as_tensor(batch)))
        rec = start.decode_robot_normalized("jvrc1", start.encode_robot("jvrc1", target))
    row = res.history[0]
    assert row["distill"] == pytest.approx(float(F.mse_loss(qn, tn)), rel=1e-4)
    assert row["distill_cycle"] == pytest.approx(float(F.mse_loss(rec, tn)), rel=1e-4)


def test_distillation_trains_only_the_robot_side_and_lowers_its_terms(setup):
    from echo_model.retarget.shared_train import human_fingerprint
    from echo_model.retarget.train import TrainConfig, train

    robot, humans, model = setup
    model = copy.deepcopy(model)
    human, fp = _human_side(model), human_fingerprint(model)
    robot_before = [p.clone() for p in model.robot_parameters("jvrc1")]
    cfg = TrainConfig(steps=80, batch=64, latent_dim=8, hidden=32, layers=1, log_every=20, lr=3e-3, lr_final=1e-3,
                      distill_polish=ITERS)
    res = train([robot], humans, cfg, model=model, only_robots=True)
    after = res.model.state_dict()
    assert human_fingerprint(res.model) == fp
    for k, v in human.items():
        assert torch.equal(after[k], v), k
    assert any(not torch.equal(a, b) for a, b in zip(res.model.robot_parameters("jvrc1"), robot_before))
    first, last = res.history[0], res.history[-1]
    assert last["distill"] < 0.7 * first["distill"] and last["distill_cycle"] < 0.7 * first["distill_cycle"]


def test_distillation_needs_a_trained_space(setup, tmp_path):
    from echo_model.retarget.train import TrainConfig, train
    from services.cli import app

    robot, humans, _ = setup
    with pytest.raises(ValueError, match="distill_polish needs"):
        train([robot], humans, TrainConfig(steps=1, distill_polish=1))
    r = CliRunner().invoke(app, ["retarget", "train", "--robots", "jvrc1", "--out", str(tmp_path / "x.pt"),
                                 "--data", "synthetic?n=1&seed=3&duration=1", "--distill-polish", "1"])
    assert r.exit_code != 0 and "--distill-polish needs --init" in r.output
