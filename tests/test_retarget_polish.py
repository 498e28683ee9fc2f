"""Polish (echo_model.retarget.polish): its FK and Jacobian against pytorch-kinematics, and the
promises the retargeter relies on, on the real URDFs and the shipped checkpoint: the direction
objective never goes up, outputs stay inside the limits, 0 steps is the network's output, and a
batch gives what each pose gives alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from echo_model.retarget.polish import DirectionKinematics, Polisher
from echo_model.retarget.retargeter import DEFAULT_POLISH_ITERS, Retargeter
from echo_model.retarget.semantics import canonical_joints, human_segment_directions, robot_segment_directions
from echo_model.robots.search_path import shared_robots_dir
from protocol.layouts import J

torch.set_num_threads(1)
ROBOTS = ("tiago_dual", "jvrc1")
_URDF = {"tiago_dual": "tiago_dual/tiago_dual.urdf", "jvrc1": "jvrc1/jvrc1.urdf"}
pytestmark = pytest.mark.skipif(not all((shared_robots_dir() / p).is_file() for p in _URDF.values()),
                                reason=f"robot URDFs absent under {shared_robots_dir()} (../shared not checked out)")


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_humans(n: int, seed: int) -> np.ndarray:
    """(n, 22, 3) body-frame humans: random lean, head and arm directions (reachable or not)."""
    rng = np.random.default_rng(seed)
    out = np.zeros((n, 22, 3), np.float32)
    out[:, J["l_hip"]], out[:, J["r_hip"]] = (0.1, 0, 0), (-0.1, 0, 0)
    out[:, J["l_knee"]], out[:, J["r_knee"]] = (0.1, -0.45, 0), (-0.1, -0.45, 0)
    out[:, J["l_ankle"]], out[:, J["r_ankle"]] = (0.1, -0.85, 0), (-0.1, -0.85, 0)
    torso = _unit(rng.normal(size=(n, 3)) * 0.3 + [0, 1, 0])
    out[:, J["spine2"]] = 0.3 * torso
    out[:, J["neck"]] = 0.55 * torso
    out[:, J["head"]] = out[:, J["neck"]] + 0.15 * _unit(rng.normal(size=(n, 3)) * 0.4 + [0, 1, 0])
    for side, x in (("l", 0.18), ("r", -0.18)):
        sh = out[:, J["neck"]] + [x, -0.05, 0]
        out[:, J[f"{side}_shoulder"]] = sh
        out[:, J[f"{side}_elbow"]] = sh + 0.28 * _unit(rng.normal(size=(n, 3)))
        out[:, J[f"{side}_wrist"]] = out[:, J[f"{side}_elbow"]] + 0.25 * _unit(rng.normal(size=(n, 3)))
    return canonical_joints(out)


def objective(robot, q: np.ndarray, local: np.ndarray) -> np.ndarray:
    """mean(1 - cos) over the six segments, through the semantics' own FK (pytorch-kinematics)."""
    d = robot_segment_directions(robot, torch.as_tensor(q, dtype=torch.float64)).numpy()
    return (1.0 - (d * human_segment_directions(local.astype(np.float64))).sum(-1)).mean(-1)


@pytest.fixture(scope="module")
def retargeters() -> dict[str, Retargeter]:
    return {r: Retargeter.load(None, robot=r, polish=0) for r in ROBOTS}


@pytest.mark.parametrize("name", ROBOTS)
def test_kinematics_match_pytorch_kinematics_and_finite_differences(retargeters, name):
    robot = retargeters[name].robot
    kin = DirectionKinematics(robot)
    q = robot.sample(32, np.random.default_rng(1))
    m = robot.fk_matrices(torch.as_tensor(q, dtype=torch.float64)).numpy()
    rot, pos = kin.link_poses(q)
    np.testing.assert_allclose(pos, m[..., :3, 3], atol=1e-6)
    np.testing.assert_allclose(rot, m[..., :3, :3], atol=1e-6)
    dirs, jac = kin.directions(q)
    ref = robot_segment_directions(robot, torch.as_tensor(q, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(dirs @ kin.b2r.T, ref, atol=1e-6)
    np.testing.assert_allclose(kin.directions(q, False)[0], dirs, atol=1e-12, rtol=0)  # the FK-only path (LM candidates)
    _, jt = kin.directions_jt(q)
    np.testing.assert_array_equal(jt.reshape(len(q), -1, 6, 3).transpose(0, 2, 3, 1), jac)  # the layout the LM step uses
    eps = 1e-6
    for c, col in enumerate(kin.active_cols):
        hi, lo = q.copy(), q.copy()
        hi[:, col] += eps
        lo[:, col] -= eps
        fd = (kin.directions(hi, False)[0] - kin.directions(lo, False)[0]) / (2 * eps)
        np.testing.assert_allclose(jac[..., c], fd, atol=1e-6, err_msg=robot.joint_names[col])
    assert 0 < len(kin.active_cols) < robot.num_joints  # joints that move no segment get no column


@pytest.mark.parametrize("name", ROBOTS)
def test_polish_never_increases_the_objective_and_stays_inside_limits(retargeters, name):
    rt = retargeters[name]
    robot = rt.robot
    pol = Polisher(robot, rt._lower_np, rt._upper_np)
    local = random_humans(300, seed=7)
    target = human_segment_directions(local)
    rng = np.random.default_rng(3)
    starts = {"learned": rt.retarget_local(local).positions,
              "uniform": rt._clamp_np(robot.sample(len(local), rng).astype(np.float32)).positions,
              "on_limits": np.where(rng.random((len(local), robot.num_joints)) < 0.5, rt._lower_np, rt._upper_np)}
    for start, q0 in starts.items():
        before = objective(robot, q0, local)
        for iters in (1, 3):
            out = pol.polish(q0, target, iters)
            after = objective(robot, out.positions, local)
            assert out.positions.dtype == np.float32
            assert np.all(after <= before + 1e-6), (start, iters, float((after - before).max()))
            assert after.mean() < before.mean(), (start, iters)  # it does something
            assert np.all(out.positions >= robot.lower) and np.all(out.positions <= robot.upper), (start, iters)
            np.testing.assert_allclose(out.objective_after, after, atol=1e-5)


@pytest.mark.parametrize("name", ROBOTS)
def test_zero_steps_is_the_network_output_exactly(retargeters, name):
    rt = retargeters[name]
    local = random_humans(40, seed=11)
    net = rt.retarget_network(local).positions
    np.testing.assert_array_equal(rt.retarget_local(local).positions, net)
    pol = Polisher(rt.robot, rt._lower_np, rt._upper_np)
    np.testing.assert_array_equal(pol.polish(net, human_segment_directions(local), 0).positions, net)
    polished = Retargeter(rt.model, rt.robot, polish=2).retarget_local(local)
    assert not np.array_equal(polished.positions, net)
    assert polished.clamped == rt.retarget_local(local).clamped  # the network's clamp count


@pytest.mark.parametrize("name", ROBOTS)
def test_batched_equals_per_pose(retargeters, name):
    rt = retargeters[name]
    pol = Polisher(rt.robot, rt._lower_np, rt._upper_np)
    local = random_humans(24, seed=5)
    q0, target = rt.retarget_network(local).positions, human_segment_directions(local)
    batch = pol.polish(q0, target, 3).positions
    one = np.concatenate([pol.polish(q0[i:i + 1], target[i:i + 1], 3).positions for i in range(len(q0))])
    np.testing.assert_allclose(batch, one, atol=1e-6, rtol=0)


def test_default_retargeter_polishes():
    """The shipped default (what services/retarget.py loads) runs the chosen number of steps."""
    assert DEFAULT_POLISH_ITERS >= 1
    with pytest.raises(ValueError, match="polish"):
        Retargeter.load(None, robot="jvrc1", polish=-1)
