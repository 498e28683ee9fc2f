"""Shared latent space: semantics, each loss, a short training run, clamping, checkpoints, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from echo_model.retarget import checkpoint as ck
from echo_model.retarget import losses as L
from echo_model.retarget.model import SharedSpace, SharedSpaceConfig
from echo_model.retarget.retargeter import Retargeter
from echo_model.retarget.semantics import (angle_deg, direction_distance, from_body_frame, human_body_frame,
                                           human_limb_directions, mirror_body, robot_limb_directions, to_body_frame)
from echo_model.robots.search_path import shared_robots_dir
from protocol.layouts import J

torch.set_num_threads(1)
HAVE_JVRC = (shared_robots_dir() / "jvrc1/jvrc1.urdf").is_file()
HAVE_TIAGO = (shared_robots_dir() / "tiago_dual/tiago_dual.urdf").is_file()
needs_jvrc = pytest.mark.skipif(not HAVE_JVRC, reason=f"jvrc1 URDF absent under {shared_robots_dir()}")
needs_both = pytest.mark.skipif(not (HAVE_JVRC and HAVE_TIAGO), reason=f"robot URDFs absent under {shared_robots_dir()}")

# Body-frame template (x left, y up, z forward) for test-only synthetic humans.
_TEMPLATE = {
    "pelvis": (0, 0, 0), "l_hip": (0.1, -0.05, 0), "r_hip": (-0.1, -0.05, 0), "spine1": (0, 0.1, 0),
    "l_knee": (0.1, -0.45, 0), "r_knee": (-0.1, -0.45, 0), "spine2": (0, 0.25, 0), "l_ankle": (0.1, -0.85, 0),
    "r_ankle": (-0.1, -0.85, 0), "spine3": (0, 0.4, 0), "l_foot": (0.1, -0.9, 0.1), "r_foot": (-0.1, -0.9, 0.1),
    "neck": (0, 0.55, 0), "l_collar": (0.08, 0.5, 0), "r_collar": (-0.08, 0.5, 0), "head": (0, 0.7, 0),
    "l_shoulder": (0.18, 0.5, 0), "r_shoulder": (-0.18, 0.5, 0),
}


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def synthetic_humans(n: int, seed: int = 0) -> np.ndarray:
    """(n, 22, 3) body-frame humans with random arm directions (tests only)."""
    rng = np.random.default_rng(seed)
    out = np.zeros((n, 22, 3), np.float32)
    for name, p in _TEMPLATE.items():
        out[:, J[name]] = p
    for side in ("l", "r"):
        up = _unit(rng.normal(size=(n, 3)) + [0, -1.0, 0.3])
        fo = _unit(rng.normal(size=(n, 3)) + [0, -0.5, 0.5])
        out[:, J[f"{side}_elbow"]] = out[:, J[f"{side}_shoulder"]] + 0.28 * up
        out[:, J[f"{side}_wrist"]] = out[:, J[f"{side}_elbow"]] + 0.25 * fo
    return out


def _to_world(local: np.ndarray, yaw: float, offset) -> np.ndarray:
    s, c = math.sin(yaw), math.cos(yaw)
    rot = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])  # rows: left, up, forward
    return (local @ rot + np.asarray(offset)).astype(np.float32)


# --------------------------------------------------------------------------- semantics
def test_body_frame_is_invariant_to_yaw_and_translation():
    local = synthetic_humans(8)
    world = _to_world(local, 2.1, [1.5, 0.9, -3.0])
    np.testing.assert_allclose(to_body_frame(world), local, atol=1e-5)
    rot, origin = human_body_frame(world)
    np.testing.assert_allclose(from_body_frame(local, rot, origin), world, atol=1e-5)


def test_body_frame_rejects_bad_shape_and_degenerate_pose():
    with pytest.raises(ValueError, match=r"\(N, 22, 3\)"):
        to_body_frame(np.zeros((22, 3)))
    with pytest.raises(ValueError, match="no horizontal left-right"):
        to_body_frame(np.zeros((1, 22, 3)))


def test_limb_directions_unit_and_mirror():
    local = synthetic_humans(5, seed=3)
    d = human_limb_directions(local)
    assert d.shape == (5, 4, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(mirror_body(mirror_body(local)), local)
    m = human_limb_directions(mirror_body(local))
    # Mirrored left upper arm = original right upper arm with x negated.
    np.testing.assert_allclose(m[:, 0], d[:, 2] * [-1, 1, 1], atol=1e-6)
    t = human_limb_directions(torch.as_tensor(local))
    np.testing.assert_allclose(t.numpy(), d, atol=1e-6)


def test_direction_distance_and_angles():
    a = torch.tensor([[[1.0, 0, 0]] * 4, [[0, 1.0, 0]] * 4])
    dist = direction_distance(a, a)
    assert torch.allclose(dist, torch.tensor([[0.0, 1.0], [1.0, 0.0]]))
    assert angle_deg([1, 0, 0], [0, 1, 0]) == pytest.approx(90.0)
    assert angle_deg([1, 0, 0], [-1, 0, 0]) == pytest.approx(180.0)


# --------------------------------------------------------------------------- local joint rotations
def _random_skeleton_poses(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Poses of one fixed skeleton (bone lengths from the template) with random bone directions."""
    from echo_model.retarget.rotations import bone_lengths
    from protocol.layouts import INTERGEN22_BONES

    rng = np.random.default_rng(seed)
    base = synthetic_humans(1)[0]
    lengths = bone_lengths(base[None])[0].numpy()
    out = np.zeros((n, 22, 3), np.float32)
    for b, (p, c) in enumerate(INTERGEN22_BONES):  # chain order: parents come first
        d = _unit(rng.normal(size=(n, 3)))
        out[:, c] = out[:, p] + lengths[b] * d
    return out, lengths


def test_rotations_round_trip_to_positions_on_a_fixed_skeleton():
    from echo_model.retarget.rotations import (matrix_to_rot6d, pose_to_rot6d, positions_to_rotations,
                                               rot6d_to_matrix, rot6d_to_pose, rotations_to_positions)

    poses, lengths = _random_skeleton_poses(200, seed=1)
    rot = positions_to_rotations(poses)
    assert rot.shape == (200, 21, 3, 3)
    eye = torch.eye(3).expand_as(rot)
    torch.testing.assert_close(rot.transpose(-1, -2) @ rot, eye, atol=1e-5, rtol=0)
    assert torch.all(torch.linalg.det(rot) > 0.999)
    torch.testing.assert_close(rotations_to_positions(rot, lengths), torch.as_tensor(poses), atol=1e-5, rtol=0)
    x6 = pose_to_rot6d(poses)
    assert x6.shape == (200, 126)
    torch.testing.assert_close(rot6d_to_pose(x6, lengths), torch.as_tensor(poses), atol=1e-5, rtol=0)
    torch.testing.assert_close(rot6d_to_matrix(matrix_to_rot6d(rot)), rot, atol=1e-5, rtol=0)
    # Relative to the parent: bending only the left elbow changes only the forearm's rotation.
    from protocol.layouts import INTERGEN22_BONES

    moved = poses.copy()
    moved[:, J["l_wrist"]] = poses[:, J["l_elbow"]] + np.linalg.norm(poses[:, J["l_wrist"]] - poses[:, J["l_elbow"]],
                                                                    axis=-1, keepdims=True) * _unit(np.ones((200, 3)))
    changed = (positions_to_rotations(moved) - rot).abs().amax(dim=(0, 2, 3)) > 1e-4
    bone = {c: b for b, (_, c) in enumerate(INTERGEN22_BONES)}
    assert changed[bone[J["l_wrist"]]] and changed.sum() == 1


def test_rotations_handle_opposite_and_zero_length_bones():
    from echo_model.retarget.rotations import REST_DIRECTIONS, minimal_rotation, positions_to_rotations, rotations_to_positions

    a = torch.as_tensor(REST_DIRECTIONS, dtype=torch.float32)
    r = minimal_rotation(a, -a)  # exactly opposite: a half turn, still a rotation
    torch.testing.assert_close((r @ a[..., None])[..., 0], -a, atol=1e-5, rtol=0)
    pose = synthetic_humans(1)
    pose[0, J["l_foot"]] = pose[0, J["l_ankle"]]  # Kinect: foot copied from the ankle
    rot = positions_to_rotations(pose)
    from echo_model.retarget.rotations import bone_lengths

    torch.testing.assert_close(rotations_to_positions(rot, bone_lengths(pose)), torch.as_tensor(pose), atol=1e-5, rtol=0)


@needs_both
def test_segment_directions_whole_body():
    from echo_model.retarget.semantics import SEGMENTS, human_segment_directions, robot_segment_directions
    from echo_model.robots import get_robot

    local = synthetic_humans(4)
    d = human_segment_directions(local)
    assert d.shape == (4, len(SEGMENTS), 3)
    np.testing.assert_allclose(d[:, 4], [[0, 1, 0]] * 4, atol=1e-6)  # template torso is upright
    for name in ("tiago_dual", "jvrc1"):
        robot = get_robot(name)
        zero = robot_segment_directions(robot, np.zeros((1, robot.num_joints), np.float32))
        np.testing.assert_allclose(zero[0, 4:].numpy(), [[0, 1, 0], [0, 1, 0]], atol=1e-5)  # up at q = 0
    jvrc = get_robot("jvrc1")
    q = np.zeros((1, jvrc.num_joints), np.float32)
    q[0, jvrc.joint_names.index("WAIST_P")] = 0.3  # pitch forward: the torso axis leans by 0.3 rad
    lean = robot_segment_directions(jvrc, q)[0, 4].numpy()
    assert math.degrees(math.acos(float(lean[1]))) == pytest.approx(math.degrees(0.3), abs=0.5)


@needs_jvrc
def test_derived_joints_cannot_steer_the_retargeting():
    """SBU has no pelvis/spine1/spine3/collars/toes: a forecaster is never scored on them, so
    whatever it puts there must not change the robot pose (they are rebuilt from measured joints)."""
    from echo_model.retarget.semantics import DERIVED_JOINTS, canonical_joints
    from echo_model.robots import get_robot
    from protocol.layouts import SBU15

    sbu, _ = SBU15.convert(np.random.default_rng(0).normal(size=(4, 15, 3)))
    np.testing.assert_allclose(canonical_joints(sbu), sbu, atol=1e-6)  # SBU poses are already canonical
    robot = get_robot("jvrc1")
    rt = Retargeter(_tiny_space(robot), robot)
    world = _to_world(synthetic_humans(3), 0.3, [0, 1, 2])
    garbage = world.copy()
    garbage[:, list(DERIVED_JOINTS)] += np.random.default_rng(1).normal(scale=0.3, size=(3, len(DERIVED_JOINTS), 3))
    np.testing.assert_allclose(rt.retarget(garbage).positions, rt.retarget(world).positions, atol=1e-5)


# --------------------------------------------------------------------------- losses
def test_reconstruction_cycle_direction_and_limit_losses():
    x = torch.randn(4, 5)
    assert L.reconstruction_loss(x, x) == 0 and L.reconstruction_loss(x + 1, x) == pytest.approx(1.0)
    assert L.latent_cycle_loss(x, x + 2) == pytest.approx(4.0)
    d = torch.nn.functional.normalize(torch.randn(3, 4, 3), dim=-1)
    assert L.direction_loss(d, d) == pytest.approx(0.0, abs=1e-6)
    assert L.direction_loss(-d, d) == pytest.approx(2.0, abs=1e-6)
    assert L.limit_penalty(torch.tensor([0.3, -0.99, 1.0])) == 0
    assert L.limit_penalty(torch.tensor([1.5, -1.5])) == pytest.approx(0.25)


def _triplet_case():
    # Two semantic clusters (arms along +x vs along +y), each with a human and a robot sample.
    dirs = torch.tensor([[[1.0, 0, 0]] * 4, [[1.0, 0, 0]] * 4, [[0, 1.0, 0]] * 4, [[0, 1.0, 0]] * 4])
    domain = torch.tensor([0, 1, 0, 1])
    return dirs, domain


def test_triplet_loss_zero_when_latent_matches_semantics_and_positive_otherwise():
    dirs, domain = _triplet_case()
    good = torch.tensor([[0.0, 0], [0.01, 0], [5.0, 0], [5.01, 0]])
    bad = torch.tensor([[0.0, 0], [5.0, 0], [5.01, 0], [0.01, 0]])  # cross-cluster pairs close
    g = torch.Generator().manual_seed(0)
    assert L.triplet_loss(good, dirs, domain, g, negatives=8) == pytest.approx(0.0)
    bad_loss = L.triplet_loss(bad.requires_grad_(), dirs, domain, g, negatives=8)
    assert bad_loss > 1.0
    bad_loss.backward()
    assert bad.grad.abs().sum() > 0


def test_triplet_loss_needs_two_bodies_and_checks_shapes():
    dirs, _ = _triplet_case()
    z = torch.randn(4, 2, requires_grad=True)
    assert L.triplet_loss(z, dirs, torch.zeros(4, dtype=torch.long)) == 0
    with pytest.raises(ValueError, match="disagree"):
        L.triplet_loss(z, dirs[:3], torch.zeros(4, dtype=torch.long))


# --------------------------------------------------------------------------- training
@needs_jvrc
def test_short_training_run_lowers_the_loss():
    from echo_model.retarget.train import TrainConfig, train
    from echo_model.robots import get_robot

    robot = get_robot("jvrc1")
    cfg = TrainConfig(steps=60, batch=64, hidden=64, layers=2, latent_dim=16, log_every=10, lr=3e-3, lr_final=1e-3)
    res = train([robot], synthetic_humans(512), cfg)
    first, last = res.history[0], res.history[-1]
    assert res.steps_done == 60 and not res.stopped_early
    assert last["total"] < 0.8 * first["total"]
    assert last["robot_rec"] < first["robot_rec"] and last["direction"] < first["direction"]


def test_train_rejects_empty_inputs():
    from echo_model.retarget.train import TrainConfig, train

    with pytest.raises(ValueError, match="human poses"):
        train([], np.zeros((1, 22, 3)), TrainConfig(steps=1))
    with pytest.raises(ValueError, match="one robot"):
        train([], synthetic_humans(4), TrainConfig(steps=1))


# --------------------------------------------------------------------------- retargeter, clamping, checkpoints
def _tiny_space(robot, bias: float | None = None) -> SharedSpace:
    torch.manual_seed(0)
    m = SharedSpace(SharedSpaceConfig(latent_dim=8, hidden=16, layers=1, robots={robot.name: robot.num_joints}))
    m.set_robot_limits(robot.name, robot.lower, robot.upper)
    if bias is not None:
        last = m.robot_decoders[robot.name][-1]
        with torch.no_grad():
            last.weight.zero_()
            last.bias.fill_(bias)
    return m.eval()


@needs_jvrc
def test_retarget_clamps_and_counts():
    from echo_model.robots import get_robot

    robot = get_robot("jvrc1")
    world = _to_world(synthetic_humans(3), 0.4, [0, 1, 2])
    over = Retargeter(_tiny_space(robot, bias=3.0), robot, polish=0).retarget(world)  # normalised 3 = beyond upper
    assert over.positions.shape == (3, robot.num_joints)
    assert over.clamped == 3 * robot.num_joints
    np.testing.assert_allclose(over.positions, np.broadcast_to(robot.upper, over.positions.shape), rtol=1e-6)
    assert np.all(over.positions <= robot.upper)  # float32 outputs vs float64 URDF limits
    under = Retargeter(_tiny_space(robot, bias=-3.0), robot, polish=0).retarget(world)
    assert under.clamped == 3 * robot.num_joints and np.all(under.positions >= robot.lower)
    inside = Retargeter(_tiny_space(robot, bias=0.5), robot, polish=0).retarget(world)
    assert inside.clamped == 0
    assert np.all(inside.positions >= robot.lower) and np.all(inside.positions <= robot.upper)


@needs_jvrc
def test_retarget_input_errors():
    from echo_model.robots import get_robot

    rt = Retargeter(_tiny_space(get_robot("jvrc1")), get_robot("jvrc1"))
    with pytest.raises(ValueError, match="batch axis"):
        rt.retarget(np.zeros((22, 3)))
    bad = _to_world(synthetic_humans(1), 0, [0, 0, 0])
    bad[0, 3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        rt.retarget(bad)
    with pytest.raises(ValueError, match=r"\(N, 20\)"):
        rt.robot_to_human(np.zeros((2, 3)))


@needs_jvrc
def test_checkpoint_round_trip_and_mismatch_errors(tmp_path):
    from echo_model.robots import get_robot

    robot = get_robot("jvrc1")
    m = _tiny_space(robot)
    table = {robot.name: {"joint_names": list(robot.joint_names), "lower": robot.lower.tolist(), "upper": robot.upper.tolist()}}
    p = ck.save(tmp_path / "a.pt", m, table, {"command": "test"})
    rt = Retargeter.load(p, robot="jvrc1")
    world = _to_world(synthetic_humans(2), 0, [0, 0, 0])
    np.testing.assert_allclose(rt.retarget(world).positions, Retargeter(m, robot).retarget(world).positions, atol=1e-6)
    assert rt.meta["command"] == "test" and rt.joint_names == robot.joint_names
    with pytest.raises(ck.CheckpointError, match=r"no robot 'tiago_dual'.*\['jvrc1'\]"):
        Retargeter.load(p, robot="tiago_dual")
    table[robot.name]["joint_names"] = list(reversed(robot.joint_names))
    p2 = ck.save(tmp_path / "b.pt", m, table)
    with pytest.raises(ck.CheckpointError, match="trained on joints"):
        Retargeter.load(p2, robot="jvrc1")
    with pytest.raises(ck.CheckpointError, match="no such file"):
        Retargeter.load(tmp_path / "absent.pt", robot="jvrc1")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ck.CheckpointError, match="cannot read"):
        Retargeter.load(tmp_path / "junk.pt", robot="jvrc1")


# --------------------------------------------------------------------------- shipped default
@needs_both
def test_shipped_default_covers_both_robots_and_stays_inside_limits():
    if not ck.DEFAULT_CHECKPOINT.is_file():
        pytest.fail(f"shipped checkpoint {ck.DEFAULT_CHECKPOINT} is missing")
    side = json.loads(ck.DEFAULT_CHECKPOINT.with_suffix(".json").read_text())
    assert side["command"].startswith("echo-hri retarget train")
    assert ck.DEFAULT_CHECKPOINT.stat().st_size < 10e6
    world = _to_world(synthetic_humans(64, seed=7), 1.0, [0.5, 0.95, 2.0])
    for name in ("tiago_dual", "jvrc1"):
        assert name in side["metrics"]
        rt = Retargeter.load(None, robot=name)
        res = rt.retarget(world)
        assert res.positions.shape == (64, len(rt.joint_names))
        assert np.all(res.positions >= rt.lower) and np.all(res.positions <= rt.upper)
        # Trained: retargeted arms point where the person's do far better than a fixed pose.
        from echo_model.retarget.evaluate import direction_errors

        local = to_body_frame(world)
        learned = direction_errors(rt.robot, res.positions, local).mean()
        mid = direction_errors(rt.robot, np.tile((rt.lower + rt.upper) / 2, (64, 1)), local).mean()
        assert learned < 0.6 * mid
