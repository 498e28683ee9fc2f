"""SIGKILL of every service of the full pipeline under the launcher, one after another.

Extends tests/test_launch.py (one ingest behind a router) to the whole pipeline: router,
ingest, forecast, retarget, smooth and recorder run under ``services.launch.Launcher``. Each
service in turn is SIGKILLed; for each kill the test checks:

* the launcher respawns it (within the 5 s deadline; the time is measured and printed, not
  asserted, as is becoming healthy again, which takes as long as imports and model load);
* health shows the gap: the service's liveliness token goes DOWN, then up again;
* the pipeline resumes: forecasts, targets and commands made from input captured after the
  service was healthy again arrive;
* the recorder keeps writing while any other service is down (messages with receive times
  inside the gap); when the recorder itself is killed, its replacement writes a new file.
"""

from __future__ import annotations

import io
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from helpers import Probe, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

KILL_ORDER = ("ingest", "forecast", "retarget", "smooth", "recorder", "router")


def _recorded_log_times(directory: Path) -> dict[Path, list[int]]:
    from echo_model.recording_io import read_all

    out = {}
    for path in sorted(directory.glob("rec*.mcap")):
        try:
            out[path] = [m.log_time_ns for m in read_all(path)[0]]
        except Exception:  # a file the recorder is creating right now
            out[path] = []
    return out


def test_sigkill_each_service_under_launch(tmp_path: Path, namespace: str, zenoh_port: int, profile_factory,
                                           tiny_checkpoints) -> None:
    from protocol import keys
    from services.launch import Launcher

    echo_ckpt, rt_ckpt = tiny_checkpoints
    rec_dir = tmp_path / "rec"
    rec_dir.mkdir()
    profile = profile_factory(services={
        "router": {},
        "ingest": {"source": "synthetic?n=4&seed=2&duration=4", "rate_hz": 30},
        "forecast": {"checkpoint": str(echo_ckpt)},
        "retarget": {"checkpoint": str(rt_ckpt)},
        "smooth": {"rate_hz": 100, "stale_after_ms": 300},
        "recorder": {"out": str(rec_dir / "rec-{time}.mcap"), "chunk_ms": 100},
    })
    out = io.StringIO()
    launcher = Launcher(profile, out=out)
    events: list[tuple[float, str, bool]] = []
    launcher.on_health.append(lambda name, alive: events.append((time.time(), name, alive)))
    runner = threading.Thread(target=launcher.run, daemon=True)
    runner.start()
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    ns, robot = namespace, "tiago_dual"
    outputs = {
        "forecast": probe.collect(keys.forecast(ns, "s0")),
        "target": probe.collect(keys.robot_target(ns, robot)),
        "command": probe.collect(keys.robot_command(ns, robot)),
    }
    report = []
    try:
        names = [c.name for c in launcher.children]
        wait_until(lambda: all(launcher.health().get(n) for n in names), 120, interval=0.2, what=f"all of {names} healthy")
        wait_until(lambda: all(len(v) > 5 for v in outputs.values()), 60, interval=0.2, what="forecasts/targets/commands")
        children = {c.name: c for c in launcher.children}
        for name in KILL_ORDER:
            child = children[name]
            old_pid = child.proc.pid
            recorded_before = _recorded_log_times(rec_dir)
            killed = time.time()
            os.kill(old_pid, signal.SIGKILL)
            wait_until(lambda: child.proc.pid != old_pid, 5, interval=0.01, what=f"{name} respawned")
            respawn_s = time.time() - killed
            wait_until(lambda: any(n == name and a and t > killed for t, n, a in events), 90, interval=0.05,
                       what=f"health: {name} up again")
            healthy_at = next(t for t, n, a in events if n == name and a and t > killed)
            down = [t for t, n, a in events if n == name and not a and t > killed]
            assert down and down[0] < healthy_at, f"{name}: health showed no gap ({events[-6:]})"
            # Resumed: outputs built from input captured after the service was back.
            after_ns = int(healthy_at * 1e9)
            wait_until(lambda: all(any(m.input_capture_time_ns > after_ns for _, m, _ in v[-50:])
                                   for v in outputs.values()), 60, interval=0.1, what=f"pipeline resumed after {name}")
            resumed_at = time.time()
            recorded = _recorded_log_times(rec_dir)
            gap_lo, gap_hi = int(killed * 1e9), after_ns
            in_gap = sum(1 for ts in recorded.values() for t in ts if gap_lo < t < gap_hi)
            if name == "recorder":
                def new_file_written() -> bool:
                    now = _recorded_log_times(rec_dir)
                    return any(p not in recorded_before and now[p] for p in now)
                wait_until(new_file_written, 15, interval=0.2, what="the restarted recorder writing a new file")
                assert all(recorded[p] for p in recorded_before), "the killed recorder's file became unreadable"
            else:
                assert in_gap > 0, f"the recorder wrote nothing while {name} was down"
            report.append(f"{name:<8} respawn {respawn_s * 1e3:4.0f} ms, healthy again {healthy_at - killed:5.2f} s, "
                          f"pipeline resumed {resumed_at - killed:5.2f} s, recorded during gap {in_gap}")
        print("\n" + "\n".join(report))
        assert all(c.restarts == 1 for c in launcher.children), {c.name: c.restarts for c in launcher.children}
    finally:
        launcher.stop()
        runner.join(60)
        probe.close()
    assert not runner.is_alive()
