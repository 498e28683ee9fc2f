"""Robot registry, URDF search path, limits and FK (cross-checked against yourdfpy)."""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from echo_model.robots import (Registry, RobotConfigError, RobotModelError, UnknownRobotError,
                               UrdfNotFoundError, get_robot, search_dirs)
from echo_model.robots.search_path import ROBOT_PATH_ENV, example_robot_data_dir, find_urdf, shared_robots_dir

SHARED = shared_robots_dir()
HAVE = {
    "tiago_dual": (SHARED / "tiago_dual/tiago_dual.urdf").is_file() or example_robot_data_dir() is not None,
    "jvrc1": (SHARED / "jvrc1/jvrc1.urdf").is_file(),
}


def needs(robot: str):
    return pytest.mark.skipif(not HAVE[robot], reason=f"{robot} URDF not found under {SHARED} (nor example-robot-data)")


TIAGO_JOINTS = ("torso_lift_joint", "head_1_joint", "head_2_joint",
                *[f"arm_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 8)])
JVRC_JOINTS = ("WAIST_Y", "WAIST_P", "WAIST_R", "NECK_Y", "NECK_R", "NECK_P",
               *[f"{s}_{j}" for s in "RL" for j in ("SHOULDER_P", "SHOULDER_R", "SHOULDER_Y", "ELBOW_P",
                                                     "ELBOW_Y", "WRIST_R", "WRIST_Y")])


@pytest.mark.parametrize("name,joints", [("tiago_dual", TIAGO_JOINTS), ("jvrc1", JVRC_JOINTS)])
def test_builtin_joint_subset_and_limits(name, joints):
    if not HAVE[name]:
        pytest.skip(f"{name} URDF absent")
    r = get_robot(name)
    assert r.joint_names == joints
    assert r.lower.shape == r.upper.shape == r.velocity.shape == (len(joints),)
    assert np.all(r.lower < r.upper) and np.all(r.velocity > 0) and np.all(np.isfinite(r.velocity))


@needs("tiago_dual")
def test_tiago_limits_match_urdf_values():
    r = get_robot("tiago_dual")
    i = r.joint_names.index("arm_left_3_joint")
    assert (r.lower[i], r.upper[i], r.velocity[i]) == pytest.approx((-0.785398, 3.926991, 2.35), abs=1e-5)
    t = r.joint_names.index("torso_lift_joint")
    assert (r.lower[t], r.upper[t], r.velocity[t]) == pytest.approx((0.0, 0.35, 0.07))
    assert r.joint_types[t] == "prismatic"


def _yourdfpy_positions(robot, q: np.ndarray) -> np.ndarray:
    import yourdfpy

    u = yourdfpy.URDF.load(str(robot.urdf_path), load_meshes=False, build_collision_scene_graph=False,
                           load_collision_meshes=False)
    cfg = {n: robot.fixed_positions.get(n, 0.0) for n in u.actuated_joint_names}
    cfg.update(dict(zip(robot.joint_names, q)))
    u.update_cfg(cfg)
    return np.stack([u.get_transform(l, robot.root_link)[:3, 3] for l in robot.semantic_links])


@pytest.mark.parametrize("name", ["tiago_dual", "jvrc1"])
def test_fk_matches_yourdfpy(name):
    if not HAVE[name]:
        pytest.skip(f"{name} URDF absent")
    r = get_robot(name)
    q = r.sample(4, np.random.default_rng(1))
    ours = r.fk(torch.as_tensor(q, dtype=torch.float64)).numpy()
    for b in range(len(q)):
        np.testing.assert_allclose(ours[b], _yourdfpy_positions(r, q[b]), atol=1e-6)


@needs("jvrc1")
def test_fk_is_batched_differentiable_and_body_frame():
    r = get_robot("jvrc1")
    q = torch.zeros(3, r.num_joints, requires_grad=True)
    p = r.fk_body(q)
    assert p.shape == (3, len(r.semantic_links), 3)
    # Zero pose of JVRC-1: arms hang down, left arm on +x (body frame: x left, y up, z forward).
    names = r.semantic_links
    l_sh, l_wr = p[0, names.index(r.links.left.shoulder)], p[0, names.index(r.links.left.wrist)]
    assert l_sh[0] > 0.1 and l_wr[1] < l_sh[1] - 0.4
    p.sum().backward()
    assert q.grad is not None and torch.isfinite(q.grad).all()


@pytest.mark.parametrize("name", ["tiago_dual", "jvrc1"])
def test_sampling_inside_limits_and_clamp_counts(name):
    if not HAVE[name]:
        pytest.skip(f"{name} URDF absent")
    r = get_robot(name)
    q = r.sample(5000, np.random.default_rng(0))
    assert np.all(q >= r.lower) and np.all(q <= r.upper)
    # Uniform: every joint's samples cover most of its range.
    span = (q.max(0) - q.min(0)) / (r.upper - r.lower)
    assert np.all(span > 0.98)
    out = q[:2].copy()
    out[0, 0] = r.upper[0] + 1.0
    out[1, -1] = r.lower[-1] - 0.5
    clamped, n = r.clamp(out)
    assert n == 2 and clamped[0, 0] == r.upper[0] and clamped[1, -1] == r.lower[-1]
    with pytest.raises(ValueError, match="expected"):
        r.clamp(np.zeros((1, r.num_joints + 1)))


def test_unknown_robot_lists_registered():
    with pytest.raises(UnknownRobotError) as e:
        get_robot("r2d2")
    msg = str(e.value)
    assert "r2d2" in msg and "tiago_dual" in msg and "jvrc1" in msg


def test_missing_urdf_error_lists_every_place(tmp_path, monkeypatch):
    a, b = tmp_path / "a", tmp_path / "b"
    monkeypatch.setenv(ROBOT_PATH_ENV, os.pathsep.join([str(a), str(b)]))
    with pytest.raises(UrdfNotFoundError) as e:
        find_urdf("ghost", ["ghost/ghost.urdf", "ghost.urdf"], explicit=tmp_path / "cli")
    msg = str(e.value)
    for place in (tmp_path / "cli" / "ghost/ghost.urdf", a / "ghost/ghost.urdf", b / "ghost.urdf",
                  SHARED / "ghost/ghost.urdf"):
        assert str(place) in msg
    assert msg.index(str(tmp_path / "cli")) < msg.index(str(a)) < msg.index(str(b)) < msg.index(str(SHARED))


def test_search_path_order(tmp_path, monkeypatch):
    env_dir, cli_dir = tmp_path / "env", tmp_path / "cli"
    for d in (env_dir, cli_dir):
        (d / "bot").mkdir(parents=True)
        (d / "bot" / "bot.urdf").write_text("<robot name='bot'/>")
    monkeypatch.setenv(ROBOT_PATH_ENV, str(env_dir))
    dirs = search_dirs(cli_dir)
    assert dirs[:2] == [cli_dir, env_dir] and dirs[2] == SHARED
    assert find_urdf("bot", ["bot/bot.urdf"], cli_dir) == (cli_dir / "bot/bot.urdf").resolve()
    assert find_urdf("bot", ["bot/bot.urdf"]) == (env_dir / "bot/bot.urdf").resolve()
    # An explicit URDF file wins outright.
    explicit = tmp_path / "other.urdf"
    explicit.write_text("<robot name='x'/>")
    assert find_urdf("bot", ["bot/bot.urdf"], explicit) == explicit.resolve()


TWO_LINK = """<robot name="arm2">
  <link name="base"/><link name="sh"/><link name="el"/><link name="wr"/><link name="hd"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="sh"/>
    <origin xyz="0 0.2 1"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" velocity="2" effort="1"/></joint>
  <joint name="j2" type="revolute"><parent link="sh"/><child link="el"/>
    <origin xyz="0 0 -0.3"/><axis xyz="0 1 0"/><limit lower="0.5" upper="2" velocity="3" effort="1"/></joint>
  <joint name="j3" type="fixed"><parent link="el"/><child link="wr"/><origin xyz="0 0 -0.25"/></joint>
  <joint name="j4" type="fixed"><parent link="base"/><child link="hd"/><origin xyz="0 0 1.5"/></joint>
</robot>"""

CONFIG = """name: arm2
urdf: arm2.urdf
joints: [j1]
links:
  torso: base
  head: hd
  left: {shoulder: sh, elbow: el, wrist: wr}
  right: {shoulder: sh, elbow: el, wrist: wr}
frame: {forward: +x, left: +y, up: +z}
"""


def test_register_file_adds_robot_without_code(tmp_path):
    (tmp_path / "arm2.urdf").write_text(TWO_LINK)
    (tmp_path / "arm2.yaml").write_text(CONFIG)
    reg = Registry()
    assert reg.register_file(tmp_path / "arm2.yaml") == "arm2"
    r = reg.get("arm2")
    assert r.joint_names == ("j1",) and r.lower.tolist() == [-1.0] and r.velocity.tolist() == [2.0]
    # j2 is not retargeted and 0 is outside its limits -> held at mid-range 1.25.
    assert r.fixed_positions["j2"] == pytest.approx(1.25)
    p = r.fk(torch.zeros(1, 1, dtype=torch.float64)).numpy()[0]
    wrist = p[r.semantic_links.index("wr")]
    # elbow at (0,0.2,0.7); forearm 0.25 rotated 1.25 rad about y.
    np.testing.assert_allclose(wrist, [-0.25 * np.sin(1.25), 0.2, 0.7 - 0.25 * np.cos(1.25)], atol=1e-9)
    assert r.root_link == "base"


def test_config_errors_name_file_and_key(tmp_path):
    (tmp_path / "arm2.urdf").write_text(TWO_LINK)
    bad = tmp_path / "bad.yaml"
    bad.write_text(CONFIG.replace("joints: [j1]", "joints: j1"))
    with pytest.raises(RobotConfigError, match=r"bad.yaml: joints"):
        Registry().register_file(bad)
    bad.write_text(CONFIG.replace("left: +y", "left: +q"))
    with pytest.raises(RobotConfigError, match=r"frame.left"):
        Registry().register_file(bad)
    bad.write_text(CONFIG.replace("left: +y", "left: -y"))
    with pytest.raises(RobotConfigError, match="right-handed"):
        Registry().register_file(bad)
    bad.write_text(CONFIG.replace("joints: [j1]", "joints: [j1, nope]"))
    reg = Registry()
    reg.register_file(bad)
    with pytest.raises(RobotModelError, match=r"no movable joints \['nope'\]"):
        reg.get("arm2")
    with pytest.raises(RobotConfigError, match="no such file"):
        Registry().register_file(tmp_path / "absent.yaml")


@pytest.mark.skipif(example_robot_data_dir() is None or not (SHARED / "tiago_dual/tiago_dual.urdf").is_file(),
                    reason="needs both the example-robot-data wheel and ../shared/robots/tiago_dual")
def test_example_robot_data_tiago_matches_shared_copy():
    erd = example_robot_data_dir() / "tiago_description/robots/tiago_dual.urdf"
    a, b = get_robot("tiago_dual"), get_robot("tiago_dual", erd)
    assert b.urdf_path == erd.resolve() and a.urdf_path != b.urdf_path
    np.testing.assert_allclose(a.lower, b.lower)
    np.testing.assert_allclose(a.upper, b.upper)
    np.testing.assert_allclose(a.velocity, b.velocity)
    q = torch.as_tensor(a.sample(8, np.random.default_rng(2)), dtype=torch.float64)
    np.testing.assert_allclose(a.fk(q).numpy(), b.fk(q).numpy(), atol=1e-9)
