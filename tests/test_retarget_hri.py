"""HRI generation: a real (small, untrained) ECHO Forecaster + the shared space for one robot."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from echo_model.retarget.hri import HRIGenerator, RobotBase
from echo_model.retarget.model import SharedSpace, SharedSpaceConfig
from echo_model.retarget.retargeter import Retargeter
from echo_model.retarget.semantics import to_body_frame
from echo_model.robots.search_path import shared_robots_dir
from protocol.layouts import J

torch.set_num_threads(1)
needs_jvrc = pytest.mark.skipif(not (shared_robots_dir() / "jvrc1/jvrc1.urdf").is_file(),
                                reason=f"jvrc1 URDF absent under {shared_robots_dir()}")


def _small_forecaster():
    from echo_model.checkpoint import Checkpoint, build_model, make_config
    from echo_model.forecaster import Forecaster

    torch.manual_seed(0)
    cfg = make_config("echo", {"d_model": 32, "n_heads": 2, "use_text": False, "n_self_layers": 1, "n_refine": 1})
    return Forecaster(Checkpoint("echo", cfg, build_model("echo", cfg).state_dict()))


def _retargeter():
    from echo_model.robots import get_robot

    robot = get_robot("jvrc1")
    torch.manual_seed(0)
    m = SharedSpace(SharedSpaceConfig(latent_dim=8, hidden=32, layers=1, robots={robot.name: robot.num_joints}))
    m.set_robot_limits(robot.name, robot.lower, robot.upper)
    return Retargeter(m.eval(), robot)


def _two_people(to: int) -> np.ndarray:
    """Two standing people 1.5 m apart facing each other, slight sway (world, Y up)."""
    base = np.zeros((22, 3), np.float32)
    ys = {"pelvis": 0.95, "l_hip": 0.9, "r_hip": 0.9, "spine1": 1.05, "l_knee": 0.5, "r_knee": 0.5, "spine2": 1.2,
          "l_ankle": 0.08, "r_ankle": 0.08, "spine3": 1.35, "l_foot": 0.02, "r_foot": 0.02, "neck": 1.5,
          "l_collar": 1.45, "r_collar": 1.45, "head": 1.65, "l_shoulder": 1.45, "r_shoulder": 1.45,
          "l_elbow": 1.18, "r_elbow": 1.18, "l_wrist": 0.95, "r_wrist": 0.95}
    for n, y in ys.items():
        x = 0.0 if n in ("pelvis", "spine1", "spine2", "spine3", "neck", "head") else (0.1 if n.startswith("l_") else -0.1)
        if "shoulder" in n or "elbow" in n or "wrist" in n:
            x *= 1.8
        base[J[n]] = (x, y, 0.0)
    a = base.copy()  # faces +Z at z=0
    b = base * [-1, 1, 1] + [0, 0, 1.5]  # rotated 180 deg about Y: faces -Z, at z=1.5
    t = np.arange(to, dtype=np.float32)[:, None, None] * 0.002
    return np.stack([a[None] + t, b[None] - t]).astype(np.float32)


@needs_jvrc
def test_step_forecasts_human_and_robot_trajectory_inside_limits():
    f, rt = _small_forecaster(), _retargeter()
    gen = HRIGenerator(f, rt, robot_person=1)
    obs = _two_people(f.observe_frames)
    human, traj = gen.step(obs, intent=None)
    assert human.shape == (f.horizon_frames, 22, 3)
    assert traj.shape == (f.horizon_frames, rt.robot.num_joints)
    assert np.all(traj >= rt.lower) and np.all(traj <= rt.upper)
    full = gen.step_full(obs)
    # The robot trajectory is exactly the retargeted forecast of the robot's slot.
    np.testing.assert_allclose(full.robot_trajectory, rt.retarget(full.forecast[1]).positions, atol=1e-6)
    np.testing.assert_allclose(full.human_forecast, full.forecast[0])
    with pytest.raises(ValueError, match=r"\(2, To, 22, 3\)"):
        gen.step(obs[:1])


@needs_jvrc
def test_step_with_robot_state_places_pseudo_human_at_base():
    f, rt = _small_forecaster(), _retargeter()
    gen = HRIGenerator(f, rt, robot_person=1)
    human = _two_people(f.observe_frames)[0]
    q = np.tile((rt.lower + rt.upper) / 2, (f.observe_frames, 1)).astype(np.float32)
    target = human[-1, J["pelvis"]]
    base = RobotBase.facing((0.3, 0.0, 1.5), target=target)
    assert base.yaw == pytest.approx(math.atan2(target[0] - 0.3, target[2] - 1.5))
    step = gen.step_with_robot_state(human, q, base)
    pseudo = step.pseudo_human
    assert pseudo.shape == (f.observe_frames, 22, 3)
    np.testing.assert_allclose(pseudo[:, J["pelvis"], [0, 2]], np.tile([0.3, 1.5], (f.observe_frames, 1)), atol=1e-5)
    feet = pseudo[:, [J["l_ankle"], J["r_ankle"], J["l_foot"], J["r_foot"]], 1].min(axis=1)
    assert np.median(feet) == pytest.approx(0.0, abs=1e-5)
    # Its body frame is the robot decoder's pose turned to the base heading.
    np.testing.assert_allclose(to_body_frame(pseudo), to_body_frame(base.place(rt.robot_to_human(q))), atol=1e-5)
    assert step.robot_trajectory.shape == (f.horizon_frames, rt.robot.num_joints)
    assert np.all(step.robot_trajectory >= rt.lower) and np.all(step.robot_trajectory <= rt.upper)
    with pytest.raises(ValueError, match="robot_q"):
        gen.step_with_robot_state(human, q[:3], base)


def test_robot_base_rotation_and_errors():
    b = RobotBase((0.0, 0.0, 0.0), math.pi / 2)  # forward = world +X, left = world -Z
    r = b.rotation()
    np.testing.assert_allclose(r[2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(r[0], [0, 0, -1], atol=1e-12)
    with pytest.raises(ValueError, match="straight above"):
        RobotBase.facing((0, 0, 0), (0, 2, 0))
    with pytest.raises(ValueError, match="robot_person"):
        HRIGenerator(None, None, robot_person=2)
