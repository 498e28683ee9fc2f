"""The onnxruntime retarget path gives today's (torch) joint angles: numpy rot6d features and the
ONNX Runtime head against the torch reference, for the shipped checkpoint's robots."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from echo_model.retarget import checkpoint as ck
from echo_model.retarget.retargeter import RUNTIME_TOLERANCE_RAD, Retargeter, rot6d_features
from echo_model.retarget.rotations import pose_to_rot6d
from protocol.layouts import J

torch.set_num_threads(1)
ROBOTS = ("tiago_dual", "jvrc1")


@pytest.fixture(scope="module")
def pairs() -> dict[str, tuple[Retargeter, Retargeter]]:
    if not ck.DEFAULT_CHECKPOINT.is_file():
        pytest.fail(f"shipped checkpoint {ck.DEFAULT_CHECKPOINT} is missing")
    # polish=0: the runtimes run the network; the polish after it is numpy either way (and can
    # amplify the runtimes' 1e-6 differences past the tolerance near singular arm poses)
    return {r: (Retargeter.load(None, robot=r, polish=0), Retargeter.load(None, robot=r, runtime="onnxruntime", polish=0))
            for r in ROBOTS}


def _world_poses(rt: Retargeter, n: int = 64) -> np.ndarray:
    """Synthetic clips plus the check poses turned into random world frames (yaw, offset, Y up)."""
    from echo_model.data.spec import load
    from echo_model.retarget.data import frames_from_sequences

    rng = np.random.default_rng(1)
    local = rt.check_poses(n, seed=3)
    yaw = rng.uniform(-np.pi, np.pi, len(local))
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.zeros((len(local), 3, 3))
    rot[:, 0, 0], rot[:, 0, 2], rot[:, 1, 1], rot[:, 2, 0], rot[:, 2, 2] = c, s, 1.0, -s, c
    world = np.einsum("nij,nkj->nki", rot, local) + rng.uniform(-2, 2, (len(local), 1, 3)) * [1, 0.2, 1]
    clips = frames_from_sequences(load("synthetic?n=2&seed=3&duration=2.5"))
    return np.concatenate([world.astype(np.float32), clips])


def test_rot6d_features_match_the_torch_features_on_awkward_poses(pairs):
    rt = pairs["tiago_dual"][0]
    poses = rt.check_poses(32)  # the last one: every bone opposite its rest direction
    short = poses[:3].copy()
    short[:, J["l_foot"]] = short[:, J["l_ankle"]]  # zero-length bones keep their rest direction
    short[1, J["r_foot"]] = short[1, J["r_ankle"]]
    short[2, J["l_wrist"]] = short[2, J["l_elbow"]]
    for batch in (poses, poses[-1:], short, poses[:1]):
        want = pose_to_rot6d(torch.as_tensor(batch)).numpy()
        got = rot6d_features(batch)
        assert got.dtype == np.float32 and got.shape == want.shape
        np.testing.assert_allclose(got, want, atol=1e-6, rtol=0)


@pytest.mark.parametrize("robot", ROBOTS)
def test_onnxruntime_retargets_the_shipped_space_as_torch_does(pairs, robot):
    ref, fast = pairs[robot]
    assert ref.runtime == "torch" and fast.runtime == "onnxruntime"
    world = _world_poses(ref)
    want, got = ref.retarget(world), fast.retarget(world)
    assert got.positions.dtype == np.float32 and got.positions.shape == want.positions.shape
    assert float(np.abs(got.positions - want.positions).max()) <= RUNTIME_TOLERANCE_RAD
    assert abs(got.clamped - want.clamped) <= 2  # a value on the limit may round to either side
    assert (got.positions >= fast._lower_np).all() and (got.positions <= fast._upper_np).all()
    one = fast.retarget(world[:1]).positions  # batch 1, as a single-pose caller sends it
    np.testing.assert_allclose(one, want.positions[:1], atol=RUNTIME_TOLERANCE_RAD, rtol=0)
    assert fast.retarget(world[:0]).positions.shape == want.positions[:0].shape


def test_onnxruntime_that_disagrees_stays_on_torch(pairs, monkeypatch):
    import echo_model.retarget.retargeter as mod

    ref = pairs["jvrc1"][0]
    real = mod.OnnxRuntimeHead.__call__
    monkeypatch.setattr(mod.OnnxRuntimeHead, "__call__", lambda self, f: real(self, f) + 1e-3)
    rt = Retargeter(ref.model, ref.robot, runtime="onnxruntime", polish=0)
    assert rt.runtime == "torch"
    world = _world_poses(ref, 8)
    np.testing.assert_array_equal(rt.retarget(world).positions, ref.retarget(world).positions)


def test_unknown_runtime_is_refused(pairs):
    ref = pairs["jvrc1"][0]
    with pytest.raises(ValueError, match="runtime 'tensorrt'"):
        Retargeter(ref.model, ref.robot, runtime="tensorrt")
