"""Integration: real processes, real zenoh on loopback (peer mode, multicast off, own port and
namespace per test): the launched pipeline produces forecasts, targets (and commands when the
smoother is installed); intents change the forecast."""

from __future__ import annotations

import signal
import subprocess
import time

import numpy as np
import pytest

from helpers import Probe, ServiceProcess, cli_command, spawn_service, wait_until
from protocol import keys
from protocol.messages import SkeletonFrame

pytestmark = pytest.mark.timeout(120)

def _services(ckpts) -> dict:
    echo, rt = ckpts
    return {"router": {}, "ingest": {"source": "synthetic?n=3&seed=1&duration=3"},
            "forecast": {"checkpoint": str(echo)}, "retarget": {"checkpoint": str(rt)},
            "smooth": {"rate_hz": 100, "stale_after_ms": 300}}


def test_launched_pipeline_produces_forecasts_targets_and_commands(tmp_path, namespace, zenoh_port, tiny_checkpoints):
    profile = tmp_path / "p.yaml"
    from helpers import write_profile

    write_profile(tmp_path, namespace, zenoh_port, _services(tiny_checkpoints), name="p.yaml")
    launcher = ServiceProcess(["launch", str(profile), "--duration", "60"], tmp_path / "launch.log")
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    try:
        skel = probe.collect(keys.all_skeletons(namespace))
        fc = probe.collect(keys.all_forecasts(namespace))
        tg = probe.collect(keys.robot_target(namespace, "tiago_dual"))
        cmd = probe.collect(keys.robot_command(namespace, "tiago_dual"))
        wait_until(lambda: len(tg) >= 10 and len(cmd) >= 50 or not launcher.alive(), 90,
                   what="targets and commands")
        assert launcher.alive(), launcher.log()
        _, f, f_recv = fc[-1]
        assert f.persons == ["p0", "p1"] and f.joints.shape == (2, 45, 22, 3) and np.isfinite(f.joints).all()
        assert f.fps == 30.0 and f.model_id.startswith("echo:") and "inference" in f.timings_ms
        captures = {m.capture_time_ns for _, m, _ in skel}
        assert f.input_capture_time_ns in captures  # answers a frame that was really published
        assert 0 < f.published_time_ns - f.input_capture_time_ns < 5e9
        # frames of one person arrive at ~30 Hz with consecutive sequence numbers
        p0 = [m for k, m, _ in skel if k.endswith("/s0/human/p0/skeleton")]
        assert np.all(np.diff([m.seq for m in p0]) == 1)
        dt = np.diff([m.capture_time_ns for m in p0]) / 1e6
        assert 25 < float(np.median(dt)) < 42
        _, t, _ = tg[-1]
        assert t.person == "p1" and t.scene == "s0" and t.positions.shape == (45, len(t.joint_names))
        assert t.start_time_ns == t.input_capture_time_ns + 33_333_333
        assert t.input_capture_time_ns in {m.input_capture_time_ns for _, m, _ in fc}
        assert "retarget" in t.timings_ms and "inference" in t.timings_ms
        _, c, _ = cmd[-1]
        assert c.joint_names == t.joint_names and np.isfinite(c.positions).all()
        assert c.input_capture_time_ns in {m.input_capture_time_ns for _, m, _ in tg}
        probe.wait_alive(keys.all_health(namespace), {"router", "ingest", "forecast", "retarget", "smooth"})
        launcher.signal(signal.SIGTERM)
        assert launcher.proc.wait(30) == 0, launcher.log()
        log = launcher.log()
        assert "all services stopped" in log and "[ingest  ]" in log and "health: forecast up" in log
        wait_until(lambda: not probe.alive_tokens(keys.all_health(namespace)), 10, what="all tokens gone")
    finally:
        probe.close()
        launcher.stop()


def _frames(rng_seed: int, n: int) -> np.ndarray:
    from echo_model.data.synthetic import generate

    return generate(1, seed=rng_seed, duration=2.0)[0].joints[:, :n]  # (2, n, 22, 3)


def test_intent_changes_the_forecast(tmp_path, namespace, zenoh_port, tiny_checkpoints):
    from helpers import write_profile

    echo, _ = tiny_checkpoints
    profile = write_profile(tmp_path, namespace, zenoh_port, {"router": {}, "forecast": {"checkpoint": str(echo)}},
                            name="p.yaml")
    router = spawn_service("router", profile, tmp_path)
    forecast = spawn_service("forecast", profile, tmp_path)
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    try:
        fc = probe.collect(keys.forecast(namespace, "s0"))
        wait_until(lambda: keys.health(namespace, "forecast") in probe.alive_tokens(keys.all_health(namespace))
                   or not forecast.alive(), 60, what="forecast service up")
        assert forecast.alive(), forecast.log()
        pubs = {p: probe.session.declare_publisher(keys.skeleton(namespace, "s0", p)) for p in ("p0", "p1")}
        wait_until(lambda: all(pub.matching_status.matching for pub in pubs.values()), 10, what="routes")
        motion = _frames(3, 15)
        from protocol.codec import encode

        def send_pass() -> int:
            for i in range(motion.shape[1]):
                t = time.time_ns()
                for k, p in enumerate(("p0", "p1")):
                    pubs[p].put(encode(SkeletonFrame("s0", p, "intergen22", motion[k, i], t, i)))
                time.sleep(0.005)
            return t

        def forecast_for(capture: int):
            return wait_until(lambda: next((m for _, m, _ in fc if m.input_capture_time_ns == capture), None), 60,
                              what="forecast of the pass")

        a = forecast_for(send_pass())
        b = forecast_for(send_pass())
        assert a.intent == b.intent == ""
        np.testing.assert_allclose(a.joints, b.joints, atol=1e-5)  # same input, same forecast
        # The command waits until a forecast carries the intent: keep the scene moving meanwhile.
        cmd = subprocess.Popen(cli_command("intent", "two people hug", "--scene", "s0", "--profile", str(profile),
                                           "--timeout", "30"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while cmd.poll() is None and time.monotonic() < deadline:
            send_pass()
        stdout, stderr = cmd.communicate(timeout=10)
        assert cmd.returncode == 0, stderr
        assert "scene s0" in stdout and "applied after" in stdout, stdout
        c = forecast_for(send_pass())
        assert c.intent == "two people hug"
        assert np.abs(c.joints - a.joints).max() > 1e-3  # the intent conditions the forecast
        assert "intent 'two people hug'" in forecast.log()
    finally:
        probe.close()
        forecast.stop()
        router.stop()


@pytest.mark.slow
def test_two_forecast_workers_split_the_scenes(tmp_path, namespace, zenoh_port, tiny_checkpoints):
    """Scale-out: each scene is forecast by exactly one worker (no duplicates, none missing)."""
    from helpers import write_profile

    echo, _ = tiny_checkpoints
    services = {"router": {}, "ingest": {"source": "synthetic?n=4&seed=2&duration=3"},
                "fa": {"kind": "forecast", "scenes": "shard 0/2", "checkpoint": str(echo)},
                "fb": {"kind": "forecast", "scenes": "shard 1/2", "checkpoint": str(echo)}}
    profile = write_profile(tmp_path, namespace, zenoh_port, services, name="p.yaml",
                            scenes={"count": 4, "persons": ["p0", "p1"]})
    launcher = ServiceProcess(["launch", str(profile), "--duration", "60"], tmp_path / "launch.log")
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    try:
        fc = probe.collect(keys.all_forecasts(namespace))
        wait_until(lambda: len({m.scene for _, m, _ in fc}) == 4 and len(fc) > 80 or not launcher.alive(), 90,
                   what="forecasts of all 4 scenes")
        assert launcher.alive(), launcher.log()
        per_scene: dict[str, list[int]] = {}
        for _, m, _ in list(fc):
            per_scene.setdefault(m.scene, []).append(m.input_capture_time_ns)
        assert sorted(per_scene) == ["s0", "s1", "s2", "s3"]
        for scene, captures in per_scene.items():
            assert len(captures) == len(set(captures)), f"{scene} forecast twice for one input"
        log = launcher.log()
        assert "forecasting 2 scene(s) ['s0', 's2']" in log and "forecasting 2 scene(s) ['s1', 's3']" in log
    finally:
        probe.close()
        launcher.stop()
