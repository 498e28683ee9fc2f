"""The simulated robot: MuJoCo model from the real URDFs, the sim service over real zenoh, and the
closed loop (smoother feedback, restart after SIGKILL under the launcher)."""

from __future__ import annotations

import io
import os
import signal
import threading
import time

import numpy as np
import pytest

from helpers import Probe, spawn_service, wait_until, write_profile
from protocol import keys
from protocol.codec import encode
from protocol.messages import JointCommand, JointTarget

pytestmark = pytest.mark.timeout(180)


def _robot(name: str):
    from echo_model.robots.registry import get_robot
    from echo_model.robots.search_path import UrdfNotFoundError

    try:
        return get_robot(name)
    except UrdfNotFoundError as exc:
        pytest.skip(f"{name} URDF not found: {exc}")


@pytest.mark.parametrize("name", ["tiago_dual", "jvrc1"])
def test_mujoco_model_from_the_urdf_tracks_holds_and_limits_effort(name):
    from echo_model.robots.mujoco_model import SimRobot

    robot = _robot(name)
    sim = SimRobot(robot)
    assert sim.joint_names == robot.joint_names and set(robot.joint_names) <= set(sim.all_joints)
    start = sim.positions()
    goal = np.clip(start + 0.2, robot.lower, robot.upper)
    sim.command(goal)
    sim.step(int(1.5 / sim.timestep_s))
    np.testing.assert_allclose(sim.positions(), goal, atol=2e-3)
    sim.hold()
    sim.step(int(0.5 / sim.timestep_s))
    np.testing.assert_allclose(sim.positions(), goal, atol=1e-3)  # gravity-compensated: holds
    # a command far away saturates the actuators at their URDF effort limits, never beyond
    sim.command(np.clip(goal + 2.0, robot.lower, robot.upper))
    sim.step(5)
    assert (np.abs(sim.efforts()) <= sim.effort_limit * (1 + 1e-9)).all()
    assert np.isclose(np.abs(sim.efforts()), sim.effort_limit).any()


def test_sim_service_applies_commands_publishes_state_rejects_bad_ones(tmp_path, namespace, zenoh_port):
    robot = _robot("tiago_dual")
    profile = write_profile(tmp_path, namespace, zenoh_port, {"router": {}, "sim": {"rate_hz": 100}})
    router = spawn_service("router", profile, tmp_path)
    sim = spawn_service("sim", profile, tmp_path)
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    try:
        states = probe.collect(keys.robot_state(namespace, "tiago_dual"))
        stats = probe.collect(keys.stats(namespace, "sim"))
        wait_until(lambda: len(states) > 5 or not sim.alive(), 60, what="first states")
        assert sim.alive(), sim.log()
        names = list(robot.joint_names)
        goal = np.clip(np.array(states[-1][1].positions, np.float64) + 0.1, robot.lower, robot.upper).astype(np.float32)
        key = keys.robot_command(namespace, "tiago_dual")
        z = np.zeros(len(names), np.float32)
        cmd = JointCommand("tiago_dual", names, goal, z, z, time.time_ns(), 0, 7)
        probe.put(key, cmd)
        wait_until(lambda: np.abs(states[-1][1].positions - goal).max() < 2e-3, 10, what="state reaches the command")
        last = states[-1][1]
        assert last.command_seq == 7 and last.source == "sim" and last.joint_names == names
        assert last.velocities is not None and last.efforts is not None
        # another robot's joints: rejected, counted, the robot keeps the good command
        probe.put(key, JointCommand("tiago_dual", ["a", "b"], [0, 0], [0, 0], [0, 0], time.time_ns(), 0, 8))
        probe.session.put(key, encode(cmd)[:-3] + b"\xff\xff\xff")  # garbage
        wait_until(lambda: stats and stats[-1][1].counters.get("rejected_command.joint_names") == 1
                   and stats[-1][1].counters.get("rejected.command", 0) >= 1, 10, what="rejections counted")
        assert np.abs(states[-1][1].positions - goal).max() < 2e-3 and states[-1][1].command_seq == 7
        # a restarted smoother asks the command key for the command the robot holds
        from services.smooth import last_command

        held = last_command(probe.session, key, 2.0)
        assert held is not None and held.seq == 7 and held == cmd
        stamps = [m.stamp_ns for _, m, _ in states[-50:]]
        rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)
        assert rate > 70, f"state at {rate:.0f} Hz, expected ~100"
    finally:
        probe.close()
        rc = sim.stop()
        router.stop()
    log = sim.log_path.read_text()
    assert rc == 0, log
    assert "rejected: joint_names: unknown ['a', 'b']" in log


def _trajectory(names, lower, upper, t0_ns: int, t_ns: int, fps: float = 30.0, horizon: int = 45) -> np.ndarray:
    """A smooth 0.25 Hz sweep through the middle of every joint's range, sampled over the horizon."""
    mid, amp = (lower + upper) / 2, 0.25 * (upper - lower)
    t = (t_ns - t0_ns) / 1e9 + np.arange(horizon) / fps
    return (mid + amp * np.sin(2 * np.pi * 0.25 * t)[:, None]).astype(np.float32)


def test_smoother_killed_under_launch_continues_from_the_robot_without_a_jump(tmp_path, namespace, zenoh_port):
    """SIGKILL the smoother mid-motion; the launcher restarts it; the new one starts from the
    simulated robot's measured state, so no command step exceeds velocity limit x period."""
    from echo_model.robots.smoothing import JointLimits
    from services.launch import Launcher

    robot = _robot("tiago_dual")
    lim = JointLimits.from_robot(robot)
    rate = 100
    profile = write_profile(tmp_path, namespace, zenoh_port, {
        "router": {}, "sim": {"rate_hz": rate}, "smooth": {"rate_hz": rate, "stale_after_ms": 300}}, name="p.yaml")
    launcher = Launcher(profile, out=io.StringIO())
    runner = threading.Thread(target=launcher.run, daemon=True)
    runner.start()
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    stop = threading.Event()
    names = list(robot.joint_names)
    try:
        commands = probe.collect(keys.robot_command(namespace, "tiago_dual"))
        wait_until(lambda: launcher.health().get("smooth") and launcher.health().get("sim"), 90, what="services up")
        pub = probe.session.declare_publisher(keys.robot_target(namespace, "tiago_dual"))
        t0 = time.time_ns()

        def feed() -> None:  # 30 Hz targets over the whole test, as the retargeter sends them
            while not stop.is_set():
                now = time.time_ns()
                pub.put(encode(JointTarget("tiago_dual", "s0", "p1", names, 30.0,
                                           _trajectory(names, lim.lower, lim.upper, t0, now), now, now)))
                time.sleep(1 / 30)

        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        wait_until(lambda: sum(not m.stopping for _, m, _ in commands) > rate, 30, what="tracking")
        smooth = next(c for c in launcher.children if c.name == "smooth")
        old_pid = smooth.proc.pid
        n_before = len(commands)
        os.kill(old_pid, signal.SIGKILL)
        wait_until(lambda: smooth.proc.pid != old_pid, 10, what="respawn")
        wait_until(lambda: len(commands) > n_before + 2 * rate and not commands[-1][1].stopping, 90,
                   what="commands from the restarted smoother, tracking again")
        got = [m for _, m, _ in commands]
    finally:
        stop.set()
        launcher.stop()
        runner.join(30)
        probe.close()
    assert smooth.exits[0] == -signal.SIGKILL and smooth.restarts >= 1
    period = 1.0 / rate
    P = np.array([m.positions for m in got], dtype=np.float64)
    steps = np.abs(np.diff(P, axis=0))
    bound = lim.max_velocity * period
    worst = steps / bound
    gap = n_before - 1 + int(np.argmax(np.abs(np.diff(P[n_before - 1:n_before + 1], axis=0)).max(axis=1)))
    seq_jump = [i for i in range(1, len(got)) if got[i].seq != got[i - 1].seq + 1]
    assert seq_jump == [] or all(got[i].seq > got[i - 1].seq for i in seq_jump), "seq restarted from zero"
    print(f"{len(got)} commands, restart at #{n_before}; worst step / (v_max x period) = {worst.max():.3f} "
          f"(across the restart {worst[n_before - 1].max():.4f}), joint {names[int(worst.max(axis=0).argmax())]}")
    assert (steps <= bound * (1 + 1e-3) + 1e-6).all(), \
        f"step {steps.max():.4f} over the bound at command {int(worst.max(axis=1).argmax())} (restart at {gap})"


def test_tracking_report_pairs_each_state_with_its_command(tmp_path):
    from viz_recording_util import write_demo_recording

    from echo_model.robots.registry import default_registry
    from echo_model.robots.tracking import recording_tracking

    info = write_demo_recording(tmp_path / "r.mcap", seconds=1.0)
    groups = default_registry().config("tiago_dual").joint_groups()
    tr = recording_tracking(tmp_path / "r.mcap", groups)
    assert tr["pairs"] == info["states"] and tr["unpaired"] == 0
    # states are 0.98 x their command: the error is 2 % of the commanded position, exactly
    k = np.arange(1, 100, 2)
    expected = 0.02 * np.abs(0.3 * np.sin(k / 100.0)).astype(np.float32)
    arm = tr["groups"]["arm_left_controller"]
    assert arm["max"] == pytest.approx(expected.max(), rel=1e-5)
    assert arm["p50"] == pytest.approx(np.percentile(expected, 50), rel=1e-3)
    assert tr["groups"]["torso_controller"]["max"] == 0.0  # commanded 0, measured 0
    assert tr["capture_to_state_ms"]["p50"] == pytest.approx(21.0)  # state 1 ms after a command 20 ms after capture


def test_smoother_without_state_starts_from_the_command_the_robot_holds(tmp_path, namespace, zenoh_port):
    """No state stream: the smoother asks the command key; it starts at the held pose and
    continues its sequence numbers, instead of jumping to the neutral pose."""
    robot = _robot("tiago_dual")
    names = list(robot.joint_names)
    held = JointCommand("tiago_dual", names, np.clip(np.full(len(names), 0.4), robot.lower, robot.upper)
                        .astype(np.float32), np.zeros(len(names), np.float32), np.zeros(len(names), np.float32),
                        time.time_ns(), 0, 4242)
    profile = write_profile(tmp_path, namespace, zenoh_port, {"router": {}, "smooth": {"rate_hz": 100,
                                                                                        "state_wait_ms": 300}})
    router = spawn_service("router", profile, tmp_path)
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    key = keys.robot_command(namespace, "tiago_dual")
    queryable = probe.session.declare_queryable(key, lambda q: q.reply(key, encode(held)))
    smooth = spawn_service("smooth", profile, tmp_path)
    try:
        commands = probe.collect(key)
        wait_until(lambda: len(commands) > 3 or not smooth.alive(), 60, what="first commands")
        first = commands[0][1]
    finally:
        queryable.undeclare()
        probe.close()
        smooth.stop()
        router.stop()
    log = smooth.log_path.read_text()
    assert "starting from the last command the robot holds (seq 4242)" in log, log
    assert first.seq == 4243
    np.testing.assert_allclose(first.positions, held.positions, atol=1e-6)


def test_watchdog_brakes_and_reports_when_the_simulated_robot_cannot_follow(tmp_path, namespace, zenoh_port):
    """A joint whose actuator is far too weak (kp 1e-3) lags its command: the smoother's
    tracking-error watchdog brakes the robot to a stop and reports the joint."""
    from echo_model.robots.smoothing import JointLimits
    from services.launch import Launcher

    robot = _robot("tiago_dual")
    lim = JointLimits.from_robot(robot)
    names = list(robot.joint_names)
    weak = "arm_right_1_joint"
    profile = write_profile(tmp_path, namespace, zenoh_port, {
        "router": {}, "sim": {"rate_hz": 100, "gains": {weak: 0.001}},
        "smooth": {"rate_hz": 100, "tracking_error_bound": 0.1, "tracking_error_ms": 200}}, name="p.yaml")
    out = io.StringIO()
    launcher = Launcher(profile, out=out)
    runner = threading.Thread(target=launcher.run, daemon=True)
    runner.start()
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    try:
        commands = probe.collect(keys.robot_command(namespace, "tiago_dual"))
        stats = probe.collect(keys.stats(namespace, "smooth"))
        wait_until(lambda: launcher.health().get("smooth") and launcher.health().get("sim"), 90, what="services up")
        pub = probe.session.declare_publisher(keys.robot_target(namespace, "tiago_dual"))
        t0 = time.time_ns()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            now = time.time_ns()
            pub.put(encode(JointTarget("tiago_dual", "s0", "p1", names, 30.0,
                                       _trajectory(names, lim.lower, lim.upper, t0, now), now, now)))
            if stats and stats[-1][1].counters.get("tracking_faults", 0) >= 1:
                break
            time.sleep(1 / 30)
        assert stats and stats[-1][1].counters.get("tracking_faults", 0) >= 1, "watchdog never tripped"
        n = len(commands)
        keep = time.monotonic() + 1.0
        while time.monotonic() < keep or len(commands) < n + 50:  # targets keep coming after the fault
            now = time.time_ns()
            pub.put(encode(JointTarget("tiago_dual", "s0", "p1", names, 30.0,
                                       _trajectory(names, lim.lower, lim.upper, t0, now), now, now)))
            time.sleep(1 / 30)
        msgs = [m for _, m, _ in commands]
        counters = stats[-1][1].counters
    finally:
        launcher.stop()
        runner.join(30)
        probe.close()
    # Targets were fresh throughout, so every stop is the watchdog's: braked to rest and held (it then
    # resumes once the robot has caught up, and trips again while the joint keeps lagging).
    tracking_from = next(i for i, m in enumerate(msgs) if not m.stopping)
    held = [m for m in msgs[tracking_from:] if m.stopping and not m.velocities.any()]
    assert held, "never braked to a stop"
    assert counters.get("stale_stops", 0) == 0 and counters["tracking_faults"] >= 1
    log = out.getvalue()
    assert "tracking-error watchdog: braking to a stop; joints over the bound:" in log and weak in log


def test_monitor_measures_capture_to_state_at_the_first_state_of_each_input():
    from protocol.messages import JointState
    from services.monitor import MonitorState

    ns, t0, ms = "m", 1_900_000_000_000_000_000, 1_000_000
    st = MonitorState(ns)
    key = keys.robot_state(ns, "tiago_dual")
    seq = 0
    for i in range(20):
        cap = t0 + i * 33 * ms
        for k in range(7):  # a 200 Hz sim reports the same command input several times: the first counts
            seq += 1
            stamp = cap + (25 + 5 * k) * ms
            msg = JointState("tiago_dual", ["a"], [0.0], stamp, seq, command_seq=seq, input_capture_time_ns=cap)
            st.on_message(key, encode(msg), stamp + ms)
    st.on_message(key, encode(JointState("tiago_dual", ["a"], [0.0], t0, 999)))  # no command yet: no latency
    lat = st.snapshot(now_ns=t0 + 20 * 33 * ms)["latency_ms"]["capture_to_state"]
    assert (lat["p50"], lat["max"], lat["count"]) == (25.0, 25.0, 20)
