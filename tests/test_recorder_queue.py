"""Recorder accounting without zenoh: queue overflow (count and bytes), undecodable, unknown keys."""

from __future__ import annotations

import json

from echo_model.recording_io import metadata_dict, read_all
from protocol.codec import encode
from services.recorder import Recorder, output_path, unique_path
from tests.helpers import wait_until
from tests.recording_util import pose, skeleton


def test_full_queue_drops_and_counts_and_metadata_balances(tmp_path):
    rec = Recorder(tmp_path / "q.mcap", "q", chunk_ms=50, compression="lz4", queue_size=5)
    items = [skeleton("q", "s0", "p0", i, 10**18, pose(0.0)) for i in range(8)]
    for topic, msg, t in items:  # writer thread not started yet: the queue fills up
        rec.offer(topic, encode(msg), t)
    rec.start()
    # the writer drains the 5 queued first, so the next three find room (a condition, not a sleep)
    wait_until(lambda: rec.snapshot()[items[0][0]].written == 5, 10, what="queued frames written")
    rec.offer(items[0][0], b"\xffnot protobuf", 10**18)
    rec.offer("echo/q/what/is/this", b"x", 10**18)
    rec.offer_health("echo/q/health/forecast", True, 10**18)
    counts = rec.close()
    key = items[0][0]
    assert (counts[key].received, counts[key].written, counts[key].dropped_queue_full,
            counts[key].dropped_undecodable) == (9, 5, 3, 1)
    assert counts["echo/q/what/is/this"].dropped_unknown_key == 1
    messages, contents, report = read_all(tmp_path / "q.mcap")
    assert report.complete and [m.sequence for m in messages if m.topic == key] == [0, 1, 2, 3, 4]
    meta = {t: json.loads(v) for t, v in metadata_dict(contents, "echo-hri.topics").items()}
    assert meta[key]["dropped_queue_full"] == 3 and meta["echo/q/health/forecast"]["written"] == 1
    health = [json.loads(m.data) for m in messages if m.topic.endswith("/health/forecast")]
    assert health == [{"alive": True, "service": "forecast", "time_ns": 10**18}]


def test_queue_is_bounded_in_bytes_too(tmp_path):
    rec = Recorder(tmp_path / "b.mcap", "b", queue_size=1000, max_queue_bytes=10_000)
    big = b"\x00" * 4_000
    accepted = [rec.offer("echo/b/scene/s0/forecast", big, 1) for _ in range(5)]
    assert accepted == [True, True, False, False, False]
    rec.start()
    counts = rec.close()
    assert counts["echo/b/scene/s0/forecast"].dropped_queue_full == 3


def test_output_path_template():
    p = output_path("recordings/{namespace}-{time}.mcap", "demo", now=0)
    assert str(p) == "recordings/demo-19700101T000000Z.mcap"
    import pytest

    from echo_model.recording_io import RecordingError

    with pytest.raises(RecordingError, match="unknown placeholder"):
        output_path("recordings/{nmespace}.mcap", "demo")


def test_a_restarted_recorder_never_overwrites_the_previous_file(tmp_path):
    first = tmp_path / "demo.mcap"
    assert unique_path(first) == first
    first.write_bytes(b"crashed run")
    assert unique_path(first) == tmp_path / "demo.part1.mcap"
    (tmp_path / "demo.part1.mcap").write_bytes(b"second crash")
    assert unique_path(first) == tmp_path / "demo.part2.mcap"
