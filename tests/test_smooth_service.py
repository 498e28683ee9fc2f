"""The smooth service as a real process over real zenoh: targets in, limit-safe commands out.

Peer mode, multicast off, a router on tcp/127.0.0.1:<free port>, a unique namespace per test.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from helpers import Probe, spawn_service, wait_until, write_profile

RATE_HZ = 200
STALE_MS = 200


@pytest.fixture(scope="module")
def tiago_limits():
    from echo_model.robots.registry import get_robot
    from echo_model.robots.search_path import UrdfNotFoundError
    from echo_model.robots.smoothing import JointLimits

    try:
        return JointLimits.from_robot(get_robot("tiago_dual"))
    except UrdfNotFoundError as exc:
        pytest.skip(f"tiago_dual URDF not found: {exc}")


def _stats(messages, service: str) -> dict:
    got = [m for _, m, _ in messages if m.service == service]
    return got[-1].counters if got else {}


def test_profile_errors_name_the_key(tmp_path, namespace, zenoh_port, tiago_limits):
    from services.profile import ProfileError, load_profile
    from services.smooth import build_smoother

    def profile(smooth: dict):
        return load_profile(write_profile(tmp_path, namespace, zenoh_port, {"smooth": smooth}))

    sm = build_smoother(profile({"rate_hz": 500, "stale_after_ms": 250, "latency_ms": 20,
                                 "limits": {"max_jerk": 30, "position_margin": 0.02}}))
    assert sm.dt == pytest.approx(0.002) and sm.config.stale_after_s == pytest.approx(0.25)
    assert sm.config.latency_s == pytest.approx(0.02) and sm.config.position_margin == 0.02
    assert (sm.limits.max_jerk == 30).all()
    with pytest.raises(ProfileError, match=r"services\.smooth\.limits\.max_acceleration\.nope"):
        build_smoother(profile({"limits": {"max_acceleration": {"nope": 1}}}))
    with pytest.raises(ProfileError, match=r"services\.smooth\.rate_hz"):
        build_smoother(profile({"rate_hz": 100000}))
    with pytest.raises(ProfileError, match=r"services\.smooth\.limits\.typo"):
        build_smoother(profile({"limits": {"typo": 1}}))
    sm = build_smoother(profile({"tracking_error_bound": {"default": 0.1, "arm_right_1_joint": 0.5},
                                 "tracking_error_ms": 150}))
    assert sm.tracking_bound.min() == 0.1 and sm.tracking_bound[sm.limits.joint_names.index("arm_right_1_joint")] == 0.5
    assert sm.config.tracking_error_after_s == pytest.approx(0.15)
    with pytest.raises(ProfileError, match=r"services\.smooth\.tracking_error_bound\.nope: not a joint"):
        build_smoother(profile({"tracking_error_bound": {"nope": 1}}))
    with pytest.raises(ProfileError, match=r"services\.smooth\.tracking_error_bound\.default"):
        build_smoother(profile({"tracking_error_bound": {"default": "x"}}))


def test_float32_wire_positions_stay_inside_the_limits():
    from echo_model.robots.smoothing import SmoothedCommand
    from services.smooth import float32_bounds, to_command

    lower = np.array([-2.0943951023931953, 0.0, -1.1780972450961724])
    upper = np.array([2.0943951023931953, 0.35, 1.5707963267948966])
    assert (np.float32(upper).astype(np.float64) > upper).any()  # plain rounding would leave them
    b32 = float32_bounds(lower, upper)
    for p in (lower, upper):
        cmd = SmoothedCommand(p.copy(), np.zeros(3), np.zeros(3), "tracking", False, 0, 1)
        wire = to_command(cmd, "r", ["a", "b", "c"], 1, 1, b32).positions.astype(np.float64)
        assert (wire >= lower).all() and (wire <= upper).all()
        np.testing.assert_allclose(wire, p, atol=1e-6)


def test_smooth_service_tracks_targets_stops_when_stale_and_counts(tmp_path, namespace, zenoh_port, tiago_limits):
    from protocol import keys
    from protocol.messages import JointTarget

    lim = tiago_limits
    profile = write_profile(tmp_path, namespace, zenoh_port,
                            {"router": {}, "smooth": {"rate_hz": RATE_HZ, "stale_after_ms": STALE_MS}})
    router = spawn_service("router", profile, tmp_path)
    smooth = spawn_service("smooth", profile, tmp_path)
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    try:
        commands = probe.collect(keys.robot_command(namespace, "tiago_dual"))
        stats = probe.collect(keys.stats(namespace, "smooth"))
        wait_until(lambda: commands or not smooth.alive(), 60, what="first command")
        assert smooth.alive(), smooth.log()
        first = commands[0][1]
        assert first.stopping and first.joint_names == list(lim.joint_names)  # idle: holding

        names = list(lim.joint_names)
        # far enough to take a while, near enough for the slow torso (0.07 m/s) to get there
        goal = lim.lower + np.where(lim.max_velocity < 0.5, 0.1, 0.7) * (lim.upper - lim.lower)
        key = keys.robot_target(namespace, "tiago_dual")
        pub = probe.session.declare_publisher(key)
        wait_until(lambda: pub.matching_status.matching, 10, what="route to the smoother")
        from protocol.codec import encode

        captures = []
        t_end = time.monotonic() + 2.5
        while time.monotonic() < t_end:  # 30 Hz targets: the goal pose, held
            cap = time.time_ns()
            captures.append(cap)
            pub.put(encode(JointTarget(robot="tiago_dual", scene="s0", person="p1", joint_names=names, fps=30.0,
                                       positions=np.tile(goal, (45, 1)).astype(np.float32),
                                       start_time_ns=cap, input_capture_time_ns=cap)))
            if len(captures) == 10:  # a protocol-valid target for another robot: unusable here
                pub.put(encode(JointTarget(robot="tiago_dual", scene="s0", person="p1", joint_names=["a", "b"],
                                           fps=30.0, positions=np.zeros((45, 2), np.float32),
                                           start_time_ns=cap, input_capture_time_ns=cap)))
            time.sleep(1 / 30)
        n_tracking = len(commands)
        # silence: stale → controlled stop → hold (wait for a second of held commands, not a fixed time)
        wait_until(lambda: sum(1 for _, m, _ in commands[n_tracking:] if m.stopping and not m.velocities.any())
                   >= RATE_HZ, 30, what="a second of held commands after the targets stopped")
        wait_until(lambda: _stats(stats, "smooth").get("stale_stops", 0) >= 1, 5, what="stale stop in stats")
        got = list(commands)
    finally:
        probe.close()
        rc = smooth.stop()
        router.stop()
    assert rc == 0, smooth.log_path.read_text()

    msgs = [m for _, m, _ in got]
    seqs = [m.seq for m in msgs]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    span_s = (msgs[-1].stamp_ns - msgs[0].stamp_ns) / 1e9
    assert len(msgs) / span_s > 0.8 * RATE_HZ, f"{len(msgs)} commands in {span_s:.2f} s"
    tracking = [m for m in msgs[:n_tracking] if not m.stopping]
    assert tracking, "never tracked"
    assert {m.input_capture_time_ns for m in tracking} <= set(captures)
    # converged onto the goal while targets came
    np.testing.assert_allclose(tracking[-1].positions, goal, atol=2e-3)
    # then stopped and held the pose
    tail = msgs[-int(0.5 * RATE_HZ):]
    assert all(m.stopping for m in tail)
    for m in tail:
        np.testing.assert_array_equal(m.positions, tail[0].positions)
        assert not m.velocities.any()
    # every command inside the limits (float32 on the wire: tolerance at that precision)
    P = np.array([m.positions for m in msgs], dtype=np.float64)
    V = np.array([m.velocities for m in msgs], dtype=np.float64)
    A = np.array([m.accelerations for m in msgs], dtype=np.float64)
    tol = 1e-5
    assert (P >= lim.lower).all() and (P <= lim.upper).all()  # exactly: float32 bounds are inside
    assert (np.abs(V) <= lim.max_velocity * (1 + 1e-5) + tol).all()
    assert (np.abs(A) <= lim.max_acceleration * (1 + 1e-5) + tol).all()
    contiguous = np.diff(seqs) == 1  # finite differences only across commands that all arrived
    dP = np.diff(P, axis=0)[contiguous] * RATE_HZ
    assert (np.abs(dP) <= lim.max_velocity * 1.001 + 1e-3).all()

    log = smooth.log_path.read_text()
    counters = _stats(stats, "smooth")  # the last stats before it stopped
    assert counters.get("cycles", 0) > 0 and counters.get("targets_accepted", 0) >= 30
    assert counters.get("target_rejected.joint_names") == 1 and "not usable by the smoother (joint_names)" in log
    # One stale stop when the targets ended, plus one per gap in our own 30 Hz stream longer than the
    # stale window (a loaded test machine can pause this process); gaps near the window may go either way.
    gaps = np.diff(captures) / 1e6
    assert 1 + int((gaps > 1.2 * STALE_MS).sum()) <= counters.get("stale_stops", 0) <= 1 + int((gaps > 0.8 * STALE_MS).sum())
    assert "control loop ended" in log
