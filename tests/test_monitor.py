"""Monitor: stage latencies from message stamps (hand-checkable), health gaps, and the CLI's JSON."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

from protocol import keys
from protocol.codec import encode
from protocol.messages import Intent, JointCommand, JointTarget, LatencySummary, ServiceStats
from services.monitor import MonitorState, render_table, write_plot
from tests.recording_util import REPO, DT_NS, forecast, free_port, peer_session, pose, skeleton, write_profile

MS = 1_000_000


def _command(ns, input_ns, stamp_ns, seq):
    msg = JointCommand(robot="tiago_dual", joint_names=["a", "b"], positions=np.zeros(2), velocities=np.zeros(2),
                       accelerations=np.zeros(2), stamp_ns=stamp_ns, input_capture_time_ns=input_ns, seq=seq)
    return keys.robot_command(ns, "tiago_dual"), encode(msg)


def test_stage_latency_counts_the_first_message_per_input_and_health_gaps():
    ns, t0 = "m", 1_900_000_000_000_000_000
    st = MonitorState(ns)
    for i in range(30):
        cap = t0 + i * DT_NS
        topic, msg, _ = skeleton(ns, "s0", "p0", i, t0, pose(0.0))
        st.on_message(topic, encode(msg), cap + 3 * MS)
        topic, fc, _ = forecast(ns, "s0", ["p0"], np.zeros((1, 45, 22, 3), np.float32), cap, i)
        fc.published_time_ns = cap + 10 * MS
        st.on_message(topic, encode(fc), cap + 11 * MS)
        target = JointTarget(robot="tiago_dual", scene="s0", person="p0", joint_names=["a", "b"], fps=30.0,
                             positions=np.zeros((45, 2)), start_time_ns=cap, input_capture_time_ns=cap)
        st.on_message(keys.robot_target(ns, "tiago_dual"), encode(target), cap + 12 * MS)
        for k in range(6):  # a 200 Hz smoother repeats the input: only the first command is a latency
            st.on_message(*_command(ns, cap, cap + (15 + 5 * k) * MS, i * 6 + k), cap + (16 + 5 * k) * MS)
    st.on_message(keys.robot_command(ns, "tiago_dual"), b"\x01garbage")
    st.on_health("forecast", True, t0)
    st.on_health("forecast", False, t0 + 1_000 * MS)
    st.on_health("forecast", True, t0 + 1_400 * MS)
    stats = ServiceStats(service="forecast", stamp_ns=t0, uptime_s=3.0, rates_hz={"published.forecast": 30.0},
                         counters={"published.forecast": 90},
                         latency_ms={"inference": LatencySummary(p50=4.0, p99=6.0, max=7.0, count=90)})
    st.on_message(keys.stats(ns, "forecast"), encode(stats))
    snap = st.snapshot(now_ns=t0 + 30 * DT_NS)
    lat = snap["latency_ms"]
    assert lat["capture_to_skeleton"] == {"p50": 3.0, "p99": 3.0, "max": 3.0, "count": 30, "window_count": 30}
    assert lat["capture_to_forecast"] == {"p50": 10.0, "p99": 10.0, "max": 10.0, "count": 30, "window_count": 30}
    assert lat["capture_to_target"]["p50"] == 12.0
    assert lat["capture_to_command"] == {"p50": 15.0, "p99": 15.0, "max": 15.0, "count": 30, "window_count": 30}
    # the hops between them, each joined on the input it carries
    assert lat["forecast_hop"]["p50"] == 1.0 and lat["forecast_to_target"]["p50"] == 2.0
    assert lat["target_to_command"]["p50"] == 3.0
    cmd = snap["streams"][keys.robot_command(ns, "tiago_dual")]
    assert cmd["count"] == 180 and snap["undecodable"] == {keys.robot_command(ns, "tiago_dual"): 1}
    skel = snap["streams"][keys.skeleton(ns, "s0", "p0")]
    assert skel["rate_hz"] == pytest.approx(30.0, rel=1e-3)
    svc = snap["services"]["forecast"]
    assert svc["alive"] and svc["health_changes"] == 3 and svc["gaps_s"] == [0.4]
    assert svc["stats"]["latency_ms"]["inference"]["p99"] == 6.0


def test_monitor_command_writes_json_of_live_streams(tmp_path):
    import zenoh
    ns = f"m{uuid.uuid4().hex[:8]}"
    listen = free_port()
    profile = write_profile(tmp_path / "p.yaml", ns, free_port(), connect=[f"tcp/127.0.0.1:{listen}"])
    out = tmp_path / "monitor.json"
    session = peer_session(listen_port=listen)
    proc = subprocess.Popen(
        [sys.executable, "-c", "from services.cli import main; main()", "monitor", "--duration", "4", "--json", str(out),
         "--profile", str(profile), "--no-live"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        token = session.liveliness().declare_token(keys.health(ns, "fakesvc"))
        skel_pub = session.declare_publisher(keys.skeleton(ns, "s0", "p0"))
        fc_pub = session.declare_publisher(keys.forecast(ns, "s0"))
        stats_pub = session.declare_publisher(keys.stats(ns, "fakesvc"))
        deadline = time.monotonic() + 20
        while not (skel_pub.matching_status.matching and fc_pub.matching_status.matching):
            assert time.monotonic() < deadline and proc.poll() is None, "monitor never subscribed"
            time.sleep(0.02)
        for i in range(60):  # 2 s at 30 Hz
            cap = time.time_ns()
            _, msg, _ = skeleton(ns, "s0", "p0", i, cap - i * DT_NS, pose(0.0))
            skel_pub.put(encode(msg))
            _, fc, _ = forecast(ns, "s0", ["p0"], np.zeros((1, 45, 22, 3), np.float32), cap, i)
            fc.published_time_ns = cap + 10 * MS
            fc_pub.put(encode(fc))
            if i % 30 == 0:
                stats_pub.put(encode(ServiceStats(service="fakesvc", stamp_ns=cap, uptime_s=i / 30, rates_hz={},
                                                  counters={"n": i}, latency_ms={})))
            time.sleep(1 / 30)
        stdout, _ = proc.communicate(timeout=30)
        token.undeclare()
    finally:
        session.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stdout.decode()
    snap = json.loads(out.read_text())
    assert snap["namespace"] == ns
    skel = snap["streams"][keys.skeleton(ns, "s0", "p0")]
    assert skel["count"] == 60 and 20.0 < skel["rate_hz"] < 40.0
    assert snap["latency_ms"]["capture_to_forecast"]["p50"] == 10.0
    assert snap["latency_ms"]["capture_to_forecast"]["count"] == 60
    assert snap["services"]["fakesvc"]["alive"] and snap["services"]["fakesvc"]["stats"]["counters"] == {"n": 30}
    assert b"stage latency" in stdout  # the final table


def test_rolling_window_stalls_intents_and_plot(tmp_path):
    ns, t0 = "m", 1_900_000_000_000_000_000
    st = MonitorState(ns, window_s=10.0)
    for i in range(30 * 30):  # 30 s at 30 Hz: 50 ms forecasts for 20 s, then 5 ms ones
        cap = t0 + i * DT_NS
        if i == 318:
            early = st.snapshot(now_ns=cap)  # 0.6 s after the skeletons stopped
        topic, fc, _ = forecast(ns, "s0", ["p0"], np.zeros((1, 45, 22, 3), np.float32), cap, i)
        fc.published_time_ns = cap + (50 if i < 600 else 5) * MS
        fc.intent = "" if i < 450 else "shake hands"
        st.on_message(topic, encode(fc), fc.published_time_ns + MS)
        topic, msg, _ = skeleton(ns, "s0", "p0", i, t0, pose(0.0))
        if i < 300:  # the skeleton stream stops after 10 s
            st.on_message(topic, encode(msg), cap + 2 * MS)
    st.on_message(keys.intent(ns, "s0"), encode(Intent(scene="s0", text="shake hands", issued_time_ns=t0 + 14_990 * MS)),
                  t0 + 14_990 * MS)
    now = t0 + 30 * 30 * DT_NS
    snap = st.snapshot(now_ns=now)
    lat = snap["latency_ms"]["capture_to_forecast"]
    assert lat["p50"] == 5.0 and 300 <= lat["window_count"] <= 301 and lat["count"] == 900  # only the last 10 s
    assert MonitorState(ns, window_s=None).snapshot()["window_s"] is None
    skel = snap["streams"][keys.skeleton(ns, "s0", "p0")]
    assert skel["status"] == "gone"  # silent for 20 s: not in the window any more
    assert early["streams"][keys.skeleton(ns, "s0", "p0")]["status"] == "STALLED"
    assert early["stalled"] == [keys.skeleton(ns, "s0", "p0")]
    assert snap["streams"][keys.forecast(ns, "s0")]["status"] == "ok"
    intent = snap["intents"]["s0"]
    assert intent["intent"] == "shake hands" and intent["requested"] == "shake hands"
    assert intent["since_s"] == pytest.approx(15.0, abs=0.1)
    from rich.console import Console

    console = Console(record=True, width=160)
    console.print(render_table(early))
    text = console.export_text()
    assert "STALLED" in text and "shake hands" not in text  # intent changes at 15 s, after `early`
    console.print(render_table(snap))
    assert "'shake hands'" in console.export_text()
    out = write_plot(st.history(), tmp_path / "latency.png", t0)
    assert out.stat().st_size > 1000 and out.read_bytes()[:4] == b"\x89PNG"


def test_tracking_error_per_joint_group_pairs_each_state_with_its_command():
    """|measured - commanded| per controller group, paired by command_seq (not by time)."""
    from protocol.messages import JointState

    ns = "trk"
    groups = {"arm": ("a1", "a2"), "head": ("h1",)}
    state = MonitorState(ns, joint_groups=groups)
    names = ["a1", "a2", "h1"]
    t0 = time.time_ns()
    for seq in (1, 2):
        cmd = JointCommand("r", names, np.array([0.1, 0.2, 0.3]) * seq, np.zeros(3), np.zeros(3), t0 + seq, t0, seq)
        state.on_message(keys.robot_command(ns, "r"), encode(cmd), t0 + seq)
    # Measured under command 1 (arm a2 off by 5 mrad, head by 1 mrad), then under command 2 exactly.
    measured = [(1, [0.1, 0.205, 0.301]), (2, [0.2, 0.4, 0.6])]
    for k, (cseq, pos) in enumerate(measured):
        st = JointState("r", names, np.array(pos), t0 + 10 + k, k + 1, command_seq=cseq, input_capture_time_ns=t0)
        state.on_message(keys.robot_state(ns, "r"), encode(st), t0 + 10 + k)
    # A state naming a command the monitor never saw is not paired.
    st = JointState("r", names, np.zeros(3), t0 + 20, 3, command_seq=99, input_capture_time_ns=t0)
    state.on_message(keys.robot_state(ns, "r"), encode(st), t0 + 20)
    snap = state.snapshot(now_ns=t0 + 30)
    arm, head = snap["tracking_error_mrad"]["arm"], snap["tracking_error_mrad"]["head"]
    assert arm["window_count"] == head["window_count"] == 2
    assert arm["max"] == pytest.approx(5.0, abs=1e-3) and head["max"] == pytest.approx(1.0, abs=1e-3)
    assert arm["p50"] == pytest.approx(2.5, abs=1e-3)
    from rich.console import Console

    console = Console(record=True, width=120)
    console.print(render_table(snap))
    assert "tracking error" in console.export_text()
