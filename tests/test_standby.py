"""Hot standby: killing the active forecast worker leaves a short gap in the forecast stream (the
standby, loaded and fed all along, takes the active token over), and the restarted worker becomes
the new standby instead of a second publisher."""

from __future__ import annotations

import os
import signal
import time

import pytest

from helpers import Probe, spawn_service, tiny_echo_checkpoint, wait_until, write_profile
from protocol import keys

pytestmark = pytest.mark.timeout(180)


def _max_gap(times: list[int]) -> float:
    return max((b - a) / 1e9 for a, b in zip(times, times[1:]))


def test_killing_the_active_forecaster_hands_over_to_the_standby(tmp_path, namespace, zenoh_port):
    echo = tiny_echo_checkpoint(tmp_path / "echo.pt")
    profile = write_profile(tmp_path, namespace, zenoh_port,
                            {"router": {}, "ingest": {"source": "synthetic?n=2&seed=3&duration=4"},
                             "forecast": {"checkpoint": str(echo), "standby": True}}, name="p.yaml")
    procs = {n: spawn_service(n, profile, tmp_path) for n in ("router", "ingest", "forecast")}
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    health = keys.all_health(namespace)
    try:
        wait_until(lambda: keys.health(namespace, "forecast") in probe.alive_tokens(health)
                   or not procs["forecast"].alive(), 90, what="active forecaster up")
        procs["standby"] = spawn_service("forecast_standby", profile, tmp_path)
        wait_until(lambda: keys.health(namespace, "forecast_standby") in probe.alive_tokens(health)
                   or not procs["standby"].alive(), 90, what="standby up")
        assert all(p.alive() for p in procs.values()), "\n".join(p.log()[-2000:] for p in procs.values())
        fc = probe.collect(keys.forecast(namespace, "s0"))
        wait_until(lambda: len(fc) > 60, 30, what="forecasts")
        assert "hot standby for forecast" in procs["standby"].log()
        killed = time.time_ns()
        os.kill(procs["forecast"].pid, signal.SIGKILL)
        wait_until(lambda: sum(1 for _, _, t in fc if t > killed) > 30, 30, what="forecasts after the kill")
        rx = [t for _, _, t in fc]
        before = [t for t in rx if t < killed]
        around = [t for t in rx if t >= before[-1]]
        gap, base = _max_gap(around[:40]), _max_gap(before[-60:])
        print(f"forecast gap across the kill {gap * 1e3:.0f} ms (largest before it {base * 1e3:.0f} ms)")
        # 300 ms (the standby takes over within 200 ms); a machine that already stalls the stream
        # longer before the kill is judged against that. A cold restart takes seconds.
        assert gap <= max(0.3, 2 * base), (gap, base)
        wait_until(lambda: "this standby takes over" in procs["standby"].log(), 10, what="the standby's takeover line")

        def renamed() -> bool:  # the token swap reaches the router on its own schedule, not with the forecasts
            tokens = probe.alive_tokens(health)
            return keys.health(namespace, "forecast") in tokens and keys.health(namespace, "forecast_standby") not in tokens

        wait_until(renamed, 10, what="the standby's health token renamed to the active one")

        # The old active worker, started again, finds the token held and becomes the standby.
        procs["forecast"].stop()
        again = tmp_path / "again"
        again.mkdir()
        procs["forecast"] = spawn_service("forecast", profile, again)
        try:
            wait_until(lambda: keys.health(namespace, "forecast_standby") in probe.alive_tokens(health)
                       or not procs["forecast"].alive(), 90, what="restarted worker as standby")
        except AssertionError as exc:
            raise AssertionError(f"{exc}\nrestarted worker's log:\n{procs['forecast'].log()[-3000:]}") from None
        assert "hot standby for forecast" in procs["forecast"].log()
        n = len(fc)
        wait_until(lambda: len(fc) > n + 30, 30, what="forecasts go on")
        seqs = [m.seq for _, m, t in fc[n:]]
        assert len(seqs) == len(set(seqs)), "two workers publish the scene's forecasts"
    finally:
        probe.close()
        for p in reversed(list(procs.values())):
            p.stop()


def test_the_launcher_starts_the_standby_beside_its_worker(tmp_path, namespace, zenoh_port):
    from services.launch import Launcher

    profile = write_profile(tmp_path, namespace, zenoh_port, {"router": {}, "forecast": {"standby": True}},
                            name="p.yaml")
    children = Launcher(profile).children
    assert [(c.name, c.kind) for c in children] == [("router", "router"), ("forecast", "forecast"),
                                                    ("forecast_standby", "forecast")]
    assert children[2].args[-3:] == ["forecast_standby", "--profile", str(profile)]
