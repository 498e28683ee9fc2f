"""Intents without a stall: a new intent mid-run leaves no gap in the forecast stream (the
sentence encoder loaded before the worker declared itself up; the text is encoded off the loop);
a forecast worker started after an intent was published (and its publisher gone) uses it."""

from __future__ import annotations

import time

import pytest

from helpers import Probe, spawn_service, tiny_echo_checkpoint, wait_until, write_profile
from protocol import keys
from protocol.messages import Intent

pytestmark = pytest.mark.timeout(180)


def _gaps(times_ns: list[int]) -> float:
    return max((b - a) / 1e9 for a, b in zip(times_ns, times_ns[1:])) if len(times_ns) > 1 else float("inf")


def test_an_intent_mid_run_leaves_no_gap_and_later_workers_get_it(tmp_path, namespace, zenoh_port):
    echo = tiny_echo_checkpoint(tmp_path / "echo.pt")
    services = {"router": {}, "ingest": {"source": "synthetic?n=2&seed=3&duration=4", "rate_hz": 30},
                "forecast": {"checkpoint": str(echo), "scenes": ["s0"]},
                "forecast_late": {"kind": "forecast", "checkpoint": str(echo), "scenes": ["s1"]}}
    profile = write_profile(tmp_path, namespace, zenoh_port, services, name="p.yaml",
                            scenes=[{"id": "s0", "persons": ["p0", "p1"]}, {"id": "s1", "persons": ["p0", "p1"]}])
    procs = [spawn_service(n, profile, tmp_path) for n in ("router", "ingest", "forecast")]
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    late = None
    try:
        fc = probe.collect(keys.forecast(namespace, "s0"))
        wait_until(lambda: len(fc) > 60 or not all(p.alive() for p in procs), 90, what="forecasts flowing")
        assert all(p.alive() for p in procs), "\n".join(p.log()[-2000:] for p in procs)
        before = len(fc)
        t_intent = time.time_ns()
        probe.put(keys.intent(namespace, "s0"), Intent(scene="s0", text="two people shake hands",
                                                       issued_time_ns=t_intent, source="test"))
        probe.put(keys.intent(namespace, "s1"), Intent(scene="s1", text="one waves at the other",
                                                       issued_time_ns=t_intent, source="test"))
        wait_until(lambda: sum(1 for _, m, _ in fc[before:] if m.intent) > 60, 30, what="forecasts with the intent")
        rx = [t for _, _, t in fc]
        pre = [t for t in rx if t_intent - 2_000_000_000 <= t < t_intent]
        post = [t for t in rx if t_intent - 50_000_000 <= t <= t_intent + 2_000_000_000]
        first = next(t for _, m, t in fc if m.intent == "two people shake hands")
        print(f"forecast gaps: before the intent {_gaps(pre) * 1e3:.0f} ms, around it {_gaps(post) * 1e3:.0f} ms; "
              f"intent used {(first - t_intent) / 1e6:.0f} ms after it was issued")
        # 100 ms: three 30 Hz ticks. A machine so loaded that the stream already had longer gaps
        # before the intent is judged against that (the old code stalled 4-6 s here).
        assert _gaps(post) <= max(0.1, 2 * _gaps(pre)), (_gaps(pre), _gaps(post))
        assert (first - t_intent) / 1e9 < 1.0  # encoded off the loop in ~15 ms; the old code loaded the encoder here (4-6 s)
        assert "scene s0: intent 'two people shake hands'" in procs[2].log()

        # A worker started now (the intent's publisher is long gone) forecasts s1 with its intent.
        late = spawn_service("forecast_late", profile, tmp_path)
        fc1 = probe.collect(keys.forecast(namespace, "s1"))
        wait_until(lambda: fc1 or not late.alive(), 90, what="the late worker's forecasts")
        assert late.alive(), late.log()[-3000:]
        assert fc1[0][1].intent == "one waves at the other", fc1[0][1].intent  # from its first forecast on
        assert "latched intent 'one waves at the other'" in late.log()
    finally:
        probe.close()
        for p in ([late] if late else []) + procs[::-1]:
            p.stop()
