"""The recorder as a real process on real zenoh (loopback): read-back, accounting, SIGKILL + recover."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

import zenoh  # noqa: E402  (a declared dependency)

from mcap.reader import make_reader  # noqa: E402

from echo_model.recording_io import read_all  # noqa: E402
from protocol import keys  # noqa: E402
from protocol.codec import decode, decode_key, encode  # noqa: E402
from protocol.messages import Intent, ServiceStats  # noqa: E402
from echo_model.recording_recover import recover  # noqa: E402
from tests.recording_util import (  # noqa: E402
    DT_NS, REPO, forecast, free_port, peer_session, pose, skeleton, start_module, wait_file, wait_matching, write_profile,
)


def _start_recorder(tmp_path, chunk_ms=100, cli=False):
    """The recorder process: via ``echo-hri run recorder`` (cli) or ``python -m services.recorder``."""
    ns = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    profile = write_profile(tmp_path / "p.yaml", ns, port, recorder={"chunk_ms": chunk_ms})
    out = tmp_path / "rec.mcap"
    log_path = tmp_path / "recorder.log"
    if cli:
        proc = subprocess.Popen(
            [sys.executable, "-c", "from services.cli import main; main()", "run", "recorder", "--profile", str(profile),
             "--set", f"services.recorder.out={out}"], cwd=REPO, stdout=open(log_path, "wb"), stderr=subprocess.STDOUT)
    else:
        proc = start_module("services.recorder", "--profile", str(profile), "--out", str(out), log_path=log_path)
    return ns, port, out, proc


def _publisher(session, key):
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


def _wait_received(session, ns, expected_total, timeout_s=10.0, kinds=None):
    """Wait until the recorder's own stats say it has received `expected_total` samples (of
    every kind but stats and health, or of ``kinds``)."""
    seen = {}

    def on_stats(sample):
        st = decode(ServiceStats, sample.payload.to_bytes())
        seen["n"] = sum(v for k, v in st.counters.items() if k.startswith("received.") and (
            k.split(".", 1)[1] in kinds if kinds else k not in ("received.stats", "received.health")))
        seen["counters"] = st.counters

    sub = session.declare_subscriber(keys.stats(ns, "recorder"), on_stats)
    deadline = time.monotonic() + timeout_s
    try:
        while seen.get("n", -1) < expected_total:
            if time.monotonic() > deadline:
                raise TimeoutError(f"recorder stats {seen.get('counters')} never reached {expected_total} received")
            time.sleep(0.05)
    finally:
        sub.undeclare()
    return seen["counters"]


def test_recording_reads_back_with_official_reader_and_counts_match(tmp_path):
    ns, port, out, proc = _start_recorder(tmp_path, cli=True)
    session = peer_session(connect_port=port)
    try:
        token = session.liveliness().declare_token(keys.health(ns, "tester"))
        pubs = {k: _publisher(session, k) for k in (keys.skeleton(ns, "s0", "p0"), keys.skeleton(ns, "s0", "p1"),
                                                    keys.forecast(ns, "s0"), keys.intent(ns, "s0"),
                                                    f"echo/{ns}/not/in/the/contract")}
        for pub in pubs.values():
            wait_matching(pub)
        t0 = time.time_ns()
        for i in range(40):
            for p in ("p0", "p1"):
                topic, msg, _ = skeleton(ns, "s0", p, i, t0, pose(0.01 * i))
                pubs[topic].put(encode(msg))
            if i % 4 == 3:
                topic, msg, _ = forecast(ns, "s0", ["p0", "p1"], np.zeros((2, 45, 22, 3), np.float32), t0 + i * DT_NS, i)
                pubs[topic].put(encode(msg))
        pubs[keys.intent(ns, "s0")].put(encode(Intent(scene="s0", text="shake hands", issued_time_ns=time.time_ns())))
        for _ in range(3):  # garbage on a valid key: received, then dropped as undecodable
            pubs[keys.skeleton(ns, "s0", "p0")].put(b"\x00garbage\xff")
        pubs[f"echo/{ns}/not/in/the/contract"].put(b"whatever")
        counters = _wait_received(session, ns, 40 * 2 + 10 + 1 + 3 + 1)
        assert counters["dropped_undecodable.skeleton"] == 3
        token.undeclare()
        _wait_received(session, ns, 2, kinds=("health",))  # the token's up and down events are in
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=15) == 0, (tmp_path / "recorder.log").read_text()
    finally:
        session.close()
        if proc.poll() is None:
            proc.kill()

    with open(out, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.chunk_count >= 1
        assert {c.compression for c in summary.chunk_indexes} <= {"lz4", "zstd"}
        schemas = {s.name: s.encoding for s in summary.schemas.values()}
        assert schemas["echo_hri.v1.SkeletonFrame"] == "protobuf" and "echo_hri.v1.Forecast" in schemas
        per_topic, health = {}, []
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                health.append(json.loads(message.data))
                continue
            msg = decode_key(channel.topic, message.data)  # every stored message decodes
            per_topic[channel.topic] = per_topic.get(channel.topic, 0) + 1
            if channel.topic.endswith("/skeleton"):
                assert message.publish_time == msg.capture_time_ns and message.log_time >= t0
                assert message.sequence == msg.seq
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert per_topic[keys.skeleton(ns, "s0", "p0")] == 40 and per_topic[keys.skeleton(ns, "s0", "p1")] == 40
    assert per_topic[keys.forecast(ns, "s0")] == 10 and per_topic[keys.intent(ns, "s0")] == 1
    assert f"echo/{ns}/not/in/the/contract" not in per_topic
    assert {"service": "tester", "alive": True} in [{k: h[k] for k in ("service", "alive")} for h in health]
    assert {"service": "tester", "alive": False} in [{k: h[k] for k in ("service", "alive")} for h in health]
    topics = {t: json.loads(v) for t, v in metadata["echo-hri.topics"].items()}
    p0 = topics[keys.skeleton(ns, "s0", "p0")]
    assert (p0["received"], p0["written"], p0["dropped_undecodable"]) == (43, 40, 3)
    assert topics[f"echo/{ns}/not/in/the/contract"]["dropped_unknown_key"] == 1
    assert topics[keys.forecast(ns, "s0")]["written"] == 10
    for t, c in topics.items():
        assert c["received"] == c["written"] + c["dropped_undecodable"] + c["dropped_queue_full"] + c["dropped_unknown_key"], t
    assert metadata["echo-hri.recording"]["namespace"] == ns


def test_sigkill_mid_run_then_recover_loses_at_most_100ms(tmp_path):
    ns, port, out, proc = _start_recorder(tmp_path, chunk_ms=100)
    session = peer_session(connect_port=port)
    sent: dict[int, int] = {}
    try:
        pub = _publisher(session, keys.skeleton(ns, "s0", "p0"))
        wait_matching(pub)
        wait_file(out)
        t0 = time.time_ns()
        i = 0
        start = time.monotonic()
        while time.monotonic() - start < 1.5:  # 100 Hz for 1.5 s, then kill without warning
            _, msg, _ = skeleton(ns, "s0", "p0", i, t0, pose(0.01 * i))
            sent[i] = time.time_ns()
            pub.put(encode(msg))
            i += 1
            time.sleep(0.01)
        kill_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        session.close()
        if proc.poll() is None:
            proc.kill()

    _, _, broken = read_all(out)
    assert not broken.complete  # no footer: an indexed reader cannot use it as is
    fixed = tmp_path / "fixed.mcap"
    result = recover(out, fixed)
    with open(fixed, "rb") as fh:  # valid and indexed now
        reader = make_reader(fh)
        assert reader.get_summary() is not None
        got = {decode_key(c.topic, m.data).seq for _, c, m in reader.iter_messages(topics=[keys.skeleton(ns, "s0", "p0")])}
        names = {m.name for m in reader.iter_metadata()}
    assert result.report.messages >= len(got) > 0
    must_have = {s for s, t in sent.items() if t <= kill_ns - 100_000_000}
    missing = sorted(must_have - got)
    assert not missing, f"lost {len(missing)} messages sent more than 100 ms before the kill: {missing[:10]}"
    assert "echo-hri.recording" in names and "echo-hri.recover" in names
