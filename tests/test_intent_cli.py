"""``echo-hri intent`` against a live pipeline: it waits for a forecast that carries the intent
and prints how long that took; with nobody forecasting the scene it says so and exits 1."""

from __future__ import annotations

import re
import subprocess

import pytest

from helpers import Probe, cli_command, spawn_service, tiny_echo_checkpoint, wait_until, write_profile
from protocol import keys

pytestmark = pytest.mark.timeout(180)

APPLIED = re.compile(r"^intent 'shake hands' → scene s0: applied after (\d+) ms \(forecast #(\d+) carries it\)$")


def test_intent_waits_for_a_forecast_and_prints_the_latency(tmp_path, namespace, zenoh_port):
    echo = tiny_echo_checkpoint(tmp_path / "echo.pt")
    services = {"router": {}, "ingest": {"source": "synthetic?n=2&seed=3", "rate_hz": 30},
                "forecast": {"checkpoint": str(echo), "scenes": ["s0"]}}
    profile = write_profile(tmp_path, namespace, zenoh_port, services, name="p.yaml",
                            scenes=[{"id": "s0", "persons": ["p0", "p1"]}, {"id": "s9", "persons": ["p0", "p1"]}])
    procs = [spawn_service(n, profile, tmp_path) for n in ("router", "ingest", "forecast")]
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    try:
        fc = probe.collect(keys.forecast(namespace, "s0"))
        wait_until(lambda: len(fc) > 10 or not all(p.alive() for p in procs), 90, what="forecasts flowing")
        assert all(p.alive() for p in procs), "\n".join(p.log()[-2000:] for p in procs)

        res = subprocess.run(cli_command("intent", "shake hands", "--profile", str(profile), "--timeout", "30"),
                             capture_output=True, text=True, timeout=90)
        assert res.returncode == 0, res.stdout + res.stderr
        line = res.stdout.strip().splitlines()[-1]
        m = APPLIED.match(line)
        assert m, line
        latency_ms, seq = int(m.group(1)), int(m.group(2))
        assert 0 <= latency_ms < 30_000
        # the forecast it names is the first the pipeline published with the intent
        def carried() -> list[int]:
            return [f.seq for _, f, _ in fc if f.intent == "shake hands"]

        wait_until(lambda: seq in carried(), 10, what="that forecast at the probe")
        assert seq == min(carried())

        # a scene no worker forecasts: bounded wait, a plain reason, exit 1
        res = subprocess.run(cli_command("intent", "wave", "--scene", "s9", "--profile", str(profile), "--timeout", "1"),
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 1
        assert "no forecast carried it within 1 s" in res.stdout and "Traceback" not in res.stderr
    finally:
        probe.close()
        for p in procs[::-1]:
            p.stop()


def test_summary_lists_the_intents_applied(tmp_path):
    from viz_recording_util import write_demo_recording

    from services.intent import intents_applied
    from services.launch import format_summary

    path = tmp_path / "run.mcap"
    write_demo_recording(path, seconds=2.0)  # intent 'shake hands' at 0.5 s; every forecast carries it
    rows = intents_applied(path)
    assert len(rows) == 1 and rows[0].text == "shake hands" and rows[0].at_s == pytest.approx(0.5)
    # forecasts every 3rd frame at 30 Hz, published 8 ms after their input: the first after 0.5 s
    assert rows[0].forecast_seq == 5 and rows[0].latency_ms == pytest.approx(75.0, abs=1.0)
    import dataclasses

    text = format_summary({"intents": [dataclasses.asdict(r) for r in rows]})
    assert "intents applied (1 of 1):" in text
    assert "'shake hands' scene s0 from cli at 0.5 s: applied 75 ms later (forecast #5)" in text
    assert "intents applied: none given" in format_summary({"intents": []})
