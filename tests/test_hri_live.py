"""``hri: shared`` live (issue 11): the forecast worker publishes the robot's JointTarget itself.

Real processes on real zenoh (loopback, own port and namespace): router + ingest +
forecast (hri: shared, shipped shared-space weights) + smooth + sim, and no retarget service.
"""

from __future__ import annotations

import signal

import numpy as np
import pytest

from helpers import Probe, ServiceProcess, profile_dict, wait_until, write_profile
from protocol import keys

pytestmark = pytest.mark.timeout(120)


def test_shared_profile_publishes_robot_targets_without_a_retarget_service(tmp_path, namespace, zenoh_port,
                                                                           tiny_checkpoints):
    from echo_model.robots.registry import get_robot

    echo, _ = tiny_checkpoints
    services = {"router": {}, "ingest": {"source": "synthetic?n=3&seed=1&duration=3"},
                "forecast": {"checkpoint": str(echo), "hri": "shared"},
                "smooth": {"rate_hz": 100, "stale_after_ms": 300}, "sim": {"rate_hz": 100}}
    profile = write_profile(tmp_path, namespace, zenoh_port, services, name="p.yaml")
    launcher = ServiceProcess(["launch", str(profile), "--duration", "60"], tmp_path / "launch.log")
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    robot = get_robot("tiago_dual")
    try:
        tg = probe.collect(keys.robot_target(namespace, "tiago_dual"))
        cmd = probe.collect(keys.robot_command(namespace, "tiago_dual"))
        stats = probe.collect(keys.stats(namespace, "forecast"))
        # The robot's past comes from its simulated state once the sim reports it.
        wait_until(lambda: (len(tg) >= 10 and len(cmd) >= 50
                            and any(m.counters.get("hri.robot_past.state", 0) > 0 for _, m, _ in stats))
                   or not launcher.alive(), 90, what="targets from the robot's state, and commands")
        assert launcher.alive(), launcher.log()
        for _, t, _ in list(tg):
            assert t.robot == "tiago_dual" and t.person == "p1" and t.scene == "s0"
            assert t.joint_names == list(robot.joint_names)
            assert t.positions.shape == (45, robot.num_joints) and np.isfinite(t.positions).all()
            assert (t.positions >= robot.lower - 1e-6).all() and (t.positions <= robot.upper + 1e-6).all()
            assert t.start_time_ns == t.input_capture_time_ns + 33_333_333
            assert "hri" in t.timings_ms and "inference" in t.timings_ms and "retarget" not in t.timings_ms
        _, c, _ = cmd[-1]
        assert c.joint_names == list(robot.joint_names) and np.isfinite(c.positions).all()
        assert c.input_capture_time_ns in {m.input_capture_time_ns for _, m, _ in tg}
        alive = probe.wait_alive(keys.all_health(namespace), {"router", "ingest", "forecast", "smooth", "sim"})
        assert "retarget" not in alive
        launcher.signal(signal.SIGTERM)
        assert launcher.proc.wait(30) == 0, launcher.log()
        assert "hri: shared: forecasting robot tiago_dual as p1 of scene s0 (partner p0)" in launcher.log()
    finally:
        probe.close()
        launcher.stop()


@pytest.mark.parametrize("forecast, extra, expected", [
    ({"hri": "both"}, {}, "services.forecast.hri: one of ['retarget', 'shared'], got 'both'"),
    ({"hri": "shared"}, {"retarget": {}}, "services.forecast.hri: no retarget service in the profile"),
    ({"hri": "shared", "scenes": ["s1"]}, {}, "services.forecast.hri: the robot's scene 's0' among"),
])
def test_bad_hri_settings_are_profile_errors(forecast, extra, expected):
    from services.profile import ProfileError, profile_from_dict

    raw = profile_dict("t0", 7447, {"forecast": forecast, **extra},
                       scenes=[{"id": "s0", "persons": ["p0", "p1"]}, {"id": "s1", "persons": ["p0", "p1"]}])
    with pytest.raises(ProfileError) as err:
        profile_from_dict(raw)
    assert expected in str(err.value)


def test_shared_needs_a_robot_and_default_is_retarget():
    from services.profile import ProfileError, profile_from_dict

    raw = profile_dict("t0", 7447, {"forecast": {"hri": "shared"}})
    del raw["robot"]
    with pytest.raises(ProfileError, match="services.forecast.hri: a robot section"):
        profile_from_dict(raw)
    assert profile_from_dict(profile_dict("t0", 7447, {"forecast": {}})).services["forecast"].hri == "retarget"


def test_preflight_names_a_missing_shared_checkpoint(tmp_path):
    from services.preflight import PreflightError, preflight
    from services.profile import profile_from_dict

    missing = tmp_path / "nope.pt"
    profile = profile_from_dict(profile_dict("t0", 7447, {"forecast": {"hri": "shared",
                                                                       "shared_checkpoint": str(missing)}}))
    with pytest.raises(PreflightError) as err:
        preflight(profile, ["forecast"])
    assert f"services.forecast.shared_checkpoint: shared forecast checkpoint {missing}: no such file" in str(err.value)


def test_robot_past_prefers_state_then_command_then_retargeted_person():
    """Zenoh-free: the robot's past joint angles at the window's frame times, by name, by source."""
    import time

    from echo_model.data.synthetic import generate
    from services.hri_shared import STALE_MS, SharedRobotForecaster
    from services.profile import profile_from_dict

    profile = profile_from_dict(profile_dict("t0", 7447, {"forecast": {"hri": "shared"}}))
    hri = SharedRobotForecaster.load(profile.services["forecast"], profile, 30.0)
    names = list(hri.retargeter.joint_names)
    lo, hi = hri.retargeter.lower, hri.retargeter.upper
    obs = generate(1, seed=1, duration=1.0)[0].joints[:, :hri.observe]
    now = time.time_ns()
    times = now - np.arange(hri.observe)[::-1] * 33_333_333

    q, source = hri.robot_past(obs[1], times, now)
    assert source == "retargeted" and q.shape == (hri.observe, len(names))
    mid = ((lo + hi) / 2).astype(np.float32)
    assert hri.command.add(names, mid, now - 10**9) is None  # one old command: before every frame
    assert hri.robot_past(obs[1], times, now)[1] == "retargeted"  # silent longer than STALE_MS
    assert hri.command.add(names, mid, now) is None
    q, source = hri.robot_past(obs[1], times, now)
    assert source == "command" and np.allclose(q[-1], mid)
    # state in another joint order, with an extra joint: mapped by name into the robot's order
    shuffled = names[::-1] + ["gripper_extra"]
    values = np.concatenate([lo[::-1], [9.0]]).astype(np.float32)
    assert hri.state.add(shuffled, values, now - 200_000_000) is None
    assert hri.state.add(shuffled, values[:-2], now) == "shape"
    assert hri.state.add(shuffled[1:], values[1:], now) == "joints"
    assert hri.state.add(shuffled, np.full(len(shuffled), np.nan, np.float32), now) == "nonfinite"
    q, source = hri.robot_past(obs[1], times, now)
    assert source == "state" and np.allclose(q[-1], lo.astype(np.float32))
    assert hri.robot_past(obs[1], times, now + int(STALE_MS * 1e6) + 300_000_000)[1] == "retargeted"
    target, source = hri.target("s0", ["p0", "p1"], obs, now, {"inference": 1.0}, now_ns=now)
    assert source == "state" and target.joint_names == names and target.positions.shape == (45, len(names))
    assert ((target.positions >= lo - 1e-6) & (target.positions <= hi + 1e-6)).all()
    assert hri.target("s0", ["p0"], obs[:1], now, {})[0] is None  # the robot's place is p1's: absent, none


def test_live_shared_forecast_runs_in_onnxruntime_and_matches_torch():
    """The live robot forecast (``hri: shared``) is the shared-space model's, on either runtime."""
    import torch

    from echo_model.data.synthetic import generate
    from echo_model.retarget.shared_forecast import facing
    from services.hri_shared import RUNTIME_TOLERANCE_M, RUNTIME_TOLERANCE_RAD, SharedRobotForecaster
    from services.profile import profile_from_dict

    profile = profile_from_dict(profile_dict("t0", 7447, {"forecast": {"hri": "shared"}}))
    hri = SharedRobotForecaster.load(profile.services["forecast"], profile, 30.0)
    assert hri.runtime == "onnxruntime"
    ref = SharedRobotForecaster(hri.shared, hri.retargeter, hri.robot, hri.person, hri.human, 30.0, runtime="torch")
    assert ref.runtime == "torch"
    clip = generate(1, seed=3, duration=3.0)[0].joints
    for start in (0, 40):  # two windows with motion in them
        obs = clip[:, start:start + hri.observe].astype(np.float32)
        q_past = hri.retargeter.retarget(obs[1]).positions
        fwd = facing(torch.as_tensor(obs[1]))[0].numpy()
        got, got_reading = hri.forecast(obs[0], q_past, obs[1][:, 0], fwd)
        want, want_reading = ref.forecast(obs[0], q_past, obs[1][:, 0], fwd)
        assert got.shape == (45, len(hri.retargeter.joint_names)) and got_reading.shape == (45, 22, 3)
        assert np.abs(got - want).max() <= RUNTIME_TOLERANCE_RAD
        assert np.abs(got_reading - want_reading).max() <= RUNTIME_TOLERANCE_M  # the polish target
        assert np.abs(want - q_past[-1]).max() > 1e-3  # the forecast moves: the check is not on a constant
