"""Launcher: restarts a SIGKILLed service fast, health follows the liveliness tokens, stops all;
CLI errors for bad profiles and services are one line and non-zero."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import threading
import time

import pytest

from helpers import Probe, cli_command, wait_until, write_profile
from protocol import keys
from services.launch import BACKOFF_START_S, Launcher

pytestmark = pytest.mark.timeout(120)


def test_launcher_restarts_a_killed_service_and_health_shows_it(tmp_path, namespace, zenoh_port):
    profile = write_profile(tmp_path, namespace, zenoh_port,
                            {"router": {}, "ingest": {"source": "synthetic?n=2&seed=0&duration=2"}}, name="p.yaml")
    out = io.StringIO()
    launcher = Launcher(profile, out=out)
    events: list[tuple[float, str, bool]] = []
    launcher.on_health.append(lambda name, alive: events.append((time.monotonic(), name, alive)))
    runner = threading.Thread(target=launcher.run, daemon=True)
    runner.start()
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    try:
        frames = probe.collect(keys.skeleton(namespace, "s0", "p0"))
        wait_until(lambda: launcher.health().get("ingest") and len(frames) > 5, 60, what="ingest up and publishing")
        assert [c.name for c in launcher.children] == ["router", "ingest"]  # router first
        ingest = launcher.children[1]
        old_pid = ingest.proc.pid
        killed = time.monotonic()
        os.kill(old_pid, signal.SIGKILL)
        wait_until(lambda: ingest.proc.pid != old_pid, 5, interval=0.01, what="respawn")
        respawn_s = time.monotonic() - killed  # measured and printed; a loaded machine must not fail it
        assert ingest.exits == [-signal.SIGKILL] and ingest.restarts == 1
        wait_until(lambda: any(n == "ingest" and not a for _, n, a in events), 10, what="health: ingest down")
        n_before = len(frames)
        wait_until(lambda: any(n == "ingest" and a and t > killed for t, n, a in events), 60, what="health: ingest up again")
        up_s = next(t for t, n, a in events if n == "ingest" and a and t > killed) - killed
        print(f"SIGKILL -> respawn {respawn_s * 1e3:.0f} ms, -> healthy again {up_s:.2f} s")
        wait_until(lambda: len(frames) > n_before + 5, 30, what="frames again after restart")
        assert launcher.health() == {"router": True, "ingest": True}
        assert ingest.backoff_s == pytest.approx(2 * BACKOFF_START_S)  # backoff doubled for the next crash
    finally:
        launcher.stop()
        runner.join(30)
        probe.close()
    assert not runner.is_alive()
    assert all(c.proc.poll() is not None for c in launcher.children)
    log = out.getvalue()
    assert "[ingest] " in log and "[router] " in log  # prefixed child output


def test_launch_stops_after_duration_with_children(tmp_path, namespace, zenoh_port):
    profile = write_profile(tmp_path, namespace, zenoh_port, {"router": {}}, name="p.yaml")
    t0 = time.monotonic()
    res = subprocess.run(cli_command("launch", str(profile), "--duration", "3"), capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
    assert 3 <= time.monotonic() - t0 < 30
    assert "duration 3.0 s reached" in res.stderr + res.stdout
    assert "all services stopped" in res.stderr + res.stdout


@pytest.mark.parametrize("args, message", [
    (["launch", "{dir}/missing.yaml"], "missing.yaml: <file>"),
    (["launch", "{profile}", "--set", "zenoh.mode=mesh"], "zenoh.mode: one of"),
    (["run", "nosuch", "--profile", "{profile}"], "services.nosuch: no such service"),
    (["intent", "hi", "--scene", "s9", "--profile", "{profile}"], "--scene 's9'"),
])
def test_cli_errors_are_one_line(tmp_path, namespace, zenoh_port, args, message):
    profile = write_profile(tmp_path, namespace, zenoh_port, {"router": {}}, name="p.yaml")
    argv = [a.format(dir=tmp_path, profile=profile) for a in args]
    res = subprocess.run(cli_command(*argv), capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0], res.stderr


def test_a_service_that_finishes_is_not_restarted(tmp_path, namespace, zenoh_port):
    profile = write_profile(tmp_path, namespace, zenoh_port,
                            {"router": {}, "ingest": {"source": "synthetic?n=1&seed=0&duration=1", "loop": False}},
                            name="p.yaml")
    launcher = Launcher(profile, out=io.StringIO())
    runner = threading.Thread(target=launcher.run, daemon=True)
    runner.start()
    try:
        ingest = launcher.children[1]
        wait_until(lambda: ingest.finished, 60, what="ingest finished its one clip")
        # ``finished`` is set where a restart would be decided: a finished child is never restarted
        assert ingest.exits == [0] and ingest.restarts == 0 and launcher.children[0].proc.poll() is None
    finally:
        launcher.stop()
        runner.join(30)


def _children(pid: int) -> list[int]:
    try:
        text = open(f"/proc/{pid}/task/{pid}/children").read()
    except OSError:
        pytest.skip("/proc/<pid>/task/<pid>/children not available here")
    return [int(x) for x in text.split()]


def test_children_stop_when_the_launcher_is_killed(tmp_path, namespace, zenoh_port):
    from helpers import ServiceProcess

    profile = write_profile(tmp_path, namespace, zenoh_port, {"router": {}}, name="p.yaml")
    launcher = ServiceProcess(["launch", str(profile)], tmp_path / "launch.log")
    kids: list[int] = []
    try:
        kids = wait_until(lambda: _children(launcher.pid), 30, what="the router child")
        probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
        try:
            wait_until(lambda: probe.alive_tokens(keys.all_health(namespace)), 30, what="router token")
        finally:
            probe.close()
        launcher.signal(signal.SIGKILL)  # no chance to stop its children
        launcher.proc.wait(5)

        def gone(pid: int) -> bool:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return True
            return open(f"/proc/{pid}/stat").read().split()[2] == "Z"

        wait_until(lambda: all(gone(k) for k in kids), 5, what="orphaned children to stop")
        kids = []  # gone: their pids may be reused, never signal them again
    finally:
        launcher.stop()
        for k in kids:  # only when the test failed: do not leave our orphan behind
            try:
                os.kill(k, signal.SIGKILL)
            except ProcessLookupError:
                pass
