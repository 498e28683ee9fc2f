"""Replay: original timing, topic selection, namespace remap, truncated files; in-process and as a process."""

from __future__ import annotations

import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

from echo_model.recording_io import read_all
from protocol import keys
from protocol.codec import encode
from protocol.messages import ServiceStats
from services.replay import ReplayOptions, TopicFilter, key_matches, play, remap_namespace
from tests.recording_util import REPO, forecast, free_port, peer_session, pose, skeleton, write_profile, write_recording

NS, T0 = "orig", 1_800_000_000_000_000_000
GAPS_MS = [0, 100, 20, 200, 60, 100, 20, 150]  # irregular on purpose: replay must keep the pattern


def _recording(tmp_path, name="r.mcap"):
    items, t = [], T0
    for i, gap in enumerate(GAPS_MS):
        t += gap * 1_000_000
        topic, msg, _ = skeleton(NS, "s0", "p0", i, T0, pose(0.01 * i))
        items.append((topic, msg, t))
    stats = ServiceStats(service="ingest", stamp_ns=T0, uptime_s=1.0, rates_hz={}, counters={}, latency_ms={})
    items.append((keys.stats(NS, "ingest"), stats, T0 + 5_000_000))
    items.append(forecast(NS, "s0", ["p0"], np.zeros((1, 45, 22, 3), np.float32), T0, 0)[:2] + (T0 + 7_000_000,))
    items.sort(key=lambda it: it[2])
    return write_recording(tmp_path / name, items, flush_every=2)


def _assert_schedule(times_ns, want_ms, tol_ms):
    """Arrivals follow the wanted timeline. The least-delayed message sets the baseline (the
    transport floor); a loaded 2-core box may stall a delivery (late), so 3 in 4 messages must
    be within ``tol_ms`` of schedule. A replay that ignored timing (all at once) fails this."""
    got = (np.asarray(times_ns, dtype=np.float64) - times_ns[0]) / 1e6
    dev = got - np.asarray(want_ms, dtype=np.float64)
    dev -= dev.min()
    assert np.mean(dev <= tol_ms) >= 0.75, (got, want_ms)


def test_key_globs_kinds_and_namespace_remap():
    assert key_matches("echo/orig/scene/*/human/*/skeleton", "echo/orig/scene/s0/human/p0/skeleton")
    assert key_matches("scene/**", "scene/s0/forecast") and not key_matches("scene/*", "scene/s0/forecast")
    assert key_matches("scene/s*/forecast", "scene/s12/forecast")
    f = TopicFilter(None)
    assert f("echo/a/scene/s0/forecast", "protobuf") is None and f("echo/a/stats/ingest", "protobuf") is not None
    assert f("echo/a/health/x", "json") == "health events"
    only = TopicFilter(["forecast,scene/s1/**"])
    assert only("echo/a/scene/s0/forecast", "protobuf") is None
    assert only("echo/a/scene/s1/human/p0/skeleton", "protobuf") is None
    assert only("echo/a/scene/s0/human/p0/skeleton", "protobuf") is not None
    with pytest.raises(ValueError, match="neither a key kind"):
        TopicFilter(["forecasts"])
    assert remap_namespace("echo/orig/scene/s0/forecast", "new") == "echo/new/scene/s0/forecast"
    with pytest.raises(ValueError, match="rate"):
        ReplayOptions(rate=0)


def test_play_keeps_recorded_timing_at_rate_and_skips_stats(tmp_path):
    path = _recording(tmp_path)
    sent = []
    report = play(path, ReplayOptions(rate=2.0, namespace="new"),
                  lambda topic, data: sent.append((topic, data, time.monotonic_ns())))
    skel = [(d, t) for topic, d, t in sent if topic.endswith("/skeleton")]
    assert len(skel) == len(GAPS_MS) and all(topic.startswith("echo/new/") for topic, _, _ in sent)
    assert report.skipped == {"stats (not replayed by default)": 1} and report.published["echo/new/scene/s0/forecast"] == 1
    _assert_schedule([t for _, t in skel], np.cumsum(GAPS_MS) / 2.0, tol_ms=15.0)
    recorded, _, _ = read_all(path)
    assert [d for d, _ in skel] == [m.data for m in recorded if m.topic.endswith("/skeleton")]  # byte for byte


def test_loop_restamp_and_truncated_recording(tmp_path):
    path = _recording(tmp_path)
    sent = []
    report = play(path, ReplayOptions(rate=50.0, loop=True, max_loops=2, topics=["skeleton"], restamp=True),
                  lambda topic, data: sent.append((topic, data)))
    assert report.passes == 2 and len(sent) == 2 * len(GAPS_MS)
    from protocol.codec import decode
    from protocol.messages import SkeletonFrame

    caps = [decode(SkeletonFrame, d).capture_time_ns for _, d in sent]
    assert abs(caps[0] - time.time_ns()) < 5e9 and caps[len(GAPS_MS)] > caps[len(GAPS_MS) - 1]  # now-based, monotone
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 10])  # ends inside a chunk of the data section
    report = play(cut, ReplayOptions(rate=100.0), lambda topic, data: None)
    assert 0 < report.total < len(GAPS_MS) + 1
    assert not report.scan.complete and "recording incomplete" in report.summary()
    assert "a cut-off chunk lost the messages" in report.summary()


def test_echo_hri_replay_process_publishes_with_timing_under_the_profile_namespace(tmp_path):
    import zenoh
    path = _recording(tmp_path)
    new_ns = f"r{uuid.uuid4().hex[:8]}"
    listen = free_port()
    # No --namespace: keys go out under the profile's namespace (the recorded "orig" is remapped).
    profile = write_profile(tmp_path / "p.yaml", new_ns, free_port(), connect=[f"tcp/127.0.0.1:{listen}"])
    session = peer_session(listen_port=listen)
    got, wrong = [], []
    sub = session.declare_subscriber(f"echo/{new_ns}/scene/**", lambda s: got.append((str(s.key_expr), time.monotonic_ns())))
    sub2 = session.declare_subscriber(f"echo/{NS}/**", lambda s: wrong.append(str(s.key_expr)))
    try:
        proc = subprocess.run(
            [sys.executable, "-c", "from services.cli import main; main()", "replay", str(path), "--profile",
             str(profile), "--rate", "1", "--wait", "10"],
            cwd=REPO, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        time.sleep(0.2)
    finally:
        sub.undeclare()
        sub2.undeclare()
        session.close()
    assert "replayed 9 messages" in proc.stdout
    skel = [t for k, t in got if k.endswith("/skeleton")]
    assert len(skel) == len(GAPS_MS) and not wrong
    _assert_schedule(skel, np.cumsum(GAPS_MS), tol_ms=25.0)  # across processes, on a loaded machine
