"""10,000 random and mutated payloads into the recorder and the monitor: no crash, every one
accounted for, one log line per topic, and valid traffic interleaved with them all recorded."""

from __future__ import annotations

import logging

import numpy as np

from echo_model.recording_io import read_all
from protocol import keys
from protocol.codec import decode_key, encode
from protocol.errors import ProtocolError
from services.monitor import MonitorState
from services.recorder import Recorder
from tests.recording_util import forecast, pose, skeleton

NS = "fz"
N_BAD = 10_000


def _bad_payloads(valid: list[bytes], rng: np.random.Generator):
    """Random bytes, truncations, bit flips, splices and empty payloads of valid messages."""
    for i in range(N_BAD):
        base = valid[i % len(valid)]
        mode = i % 5
        if mode == 0:
            yield rng.bytes(int(rng.integers(0, 300)))
        elif mode == 1:
            yield base[: int(rng.integers(0, len(base)))]
        elif mode == 2:
            b = bytearray(base)
            for _ in range(int(rng.integers(1, 8))):
                b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
            yield bytes(b)
        elif mode == 3:
            cut = int(rng.integers(0, len(base)))
            yield base[:cut] + rng.bytes(int(rng.integers(0, 50))) + base[cut:]
        else:
            yield b"\x08\x02" + base[2:]  # wrong version field


def test_recorder_and_monitor_survive_garbage_and_account_for_all_of_it(tmp_path, caplog):
    rng = np.random.default_rng(0)
    topics = [keys.skeleton(NS, "s0", "p0"), keys.forecast(NS, "s0")]
    valid = [encode(skeleton(NS, "s0", "p0", 0, 10**18, pose(0.1))[1]),
             encode(forecast(NS, "s0", ["p0"], np.zeros((1, 45, 22, 3), np.float32), 10**18, 0)[1])]
    rec = Recorder(tmp_path / "fz.mcap", NS, queue_size=N_BAD * 2 + 100)
    mon = MonitorState(NS)
    caplog.set_level(logging.WARNING)
    rec.start()
    sent_valid, expected_bad = 0, 0
    for i, bad in enumerate(_bad_payloads(valid, rng)):
        topic = topics[i % 2]
        try:  # the oracle: does the codec itself reject it? (a bit flip in a float may stay valid)
            decode_key(topic, bad)
        except ProtocolError:
            expected_bad += 1
        rec.offer(topic, bad)
        mon.on_message(topic, bad)
        if i % 10 == 0:  # valid traffic keeps flowing in between
            _, msg, _ = skeleton(NS, "s0", "p0", i, 10**18, pose(0.01 * i))
            rec.offer(topics[0], encode(msg))
            mon.on_message(topics[0], encode(msg))
            sent_valid += 1
    counts = rec.close()
    total_received = sum(c.received for c in counts.values())
    assert total_received == N_BAD + sent_valid
    for t, c in counts.items():
        assert c.received == c.written + c.dropped, t
    assert sum(c.dropped_undecodable for c in counts.values()) == expected_bad > N_BAD // 2
    assert sum(c.dropped_queue_full for c in counts.values()) == 0
    messages, _, report = read_all(tmp_path / "fz.mcap")
    assert report.complete and len(messages) == sum(c.written for c in counts.values())
    for m in messages:  # whatever was written decodes (a mutation may happen to stay valid)
        decode_key(m.topic, m.data)
    seqs = {decode_key(m.topic, m.data).seq for m in messages if m.topic == topics[0]}
    assert {i for i in range(0, N_BAD, 10)} <= seqs  # every valid frame made it
    rec_warnings = [r for r in caplog.records if r.name == "echo.recorder" and "undecodable" in r.getMessage()]
    mon_warnings = [r for r in caplog.records if r.name == "echo.monitor" and "undecodable" in r.getMessage()]
    assert len(rec_warnings) == 2 and len(mon_warnings) == 2  # once per topic, not 10,000 times
    snap = mon.snapshot()
    assert sum(snap["undecodable"].values()) == expected_bad
    assert sum(s["count"] for s in snap["streams"].values()) == N_BAD - expected_bad + sent_valid
