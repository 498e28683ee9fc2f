"""Integration: a recording replayed through a fresh forecaster reproduces the recorded forecasts.

Same weights, same inputs (replay publishes the recorded payloads, restamped: every time field
shifted by one offset, because a forecaster rejects capture times older than its stale window),
so every forecast of the replay that answers the same input frame (input time minus the offset)
must equal the recorded one within float tolerance. Real processes, real zenoh on loopback, own
ports and namespaces.
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from echo_model.data.recording import read_recording
from helpers import Probe, ServiceProcess, cli_command, free_port, open_router, spawn_service, unique_namespace, \
    wait_until, write_profile
from protocol import keys

pytestmark = pytest.mark.timeout(180)


def _forecasts_by_input(forecasts) -> dict[tuple[str, int, tuple[str, ...]], np.ndarray]:
    return {(f.scene, int(f.input_capture_time_ns), tuple(f.persons)): f.joints for f in forecasts}


def test_replayed_recording_through_the_forecaster_reproduces_recorded_forecasts(tmp_path, tiny_checkpoints):
    echo_ckpt, _ = tiny_checkpoints
    recording = tmp_path / "live.mcap"

    # 1. A live run: synthetic ingest -> forecast, everything recorded.
    live_ns, live_port = unique_namespace("live"), free_port()
    live = write_profile(tmp_path, live_ns, live_port, {
        "router": {}, "ingest": {"source": "synthetic?n=2&seed=3&duration=3"},
        "forecast": {"checkpoint": str(echo_ckpt)}, "recorder": {"out": str(recording), "chunk_ms": 100},
    }, name="live.yaml")
    live_probe = Probe(f"tcp/127.0.0.1:{live_port}")
    live_forecasts = live_probe.collect(keys.all_forecasts(live_ns))
    launcher = ServiceProcess(["launch", str(live)], tmp_path / "live.log")
    try:  # until enough forecasts were made (model load time varies), not for a fixed duration
        wait_until(lambda: len(live_forecasts) >= 40 or not launcher.alive(), 120, what="40 live forecasts")
    finally:
        live_probe.close()
        assert launcher.stop(30) == 0, launcher.log()
    recorded = read_recording(recording)
    assert len(recorded.forecasts) >= 30, f"only {len(recorded.forecasts)} forecasts recorded"

    # 2. Replay only the skeletons into another namespace where a fresh forecaster listens.
    replay_ns, replay_port = unique_namespace("rep"), free_port()
    router = open_router(replay_port)
    probe = Probe(f"tcp/127.0.0.1:{replay_port}")
    replay_profile = write_profile(tmp_path, replay_ns, replay_port, {"forecast": {"checkpoint": str(echo_ckpt)}},
                                   name="replay.yaml")
    forecaster = spawn_service("forecast", replay_profile, tmp_path)
    try:
        replayed = probe.collect(keys.all_forecasts(replay_ns))
        replayed_skeletons = probe.collect(keys.all_skeletons(replay_ns))
        wait_until(lambda: probe.alive_tokens(keys.health(replay_ns, "forecast")) or not forecaster.alive(), 60,
                   what="the replay forecaster to be healthy")
        assert forecaster.alive(), forecaster.log()
        done = subprocess.run(cli_command("replay", str(recording), "--profile", str(replay_profile),
                                          "--topics", "skeleton", "--wait", "1", "--restamp"),
                              capture_output=True, text=True, timeout=90)
        assert done.returncode == 0, done.stdout + done.stderr
        n_recorded = len(recorded.forecasts)
        wait_until(lambda: len(replayed) >= 0.9 * n_recorded, 10, what="replayed forecasts")
    finally:
        forecaster.stop()
        probe.close()
        router.close()

    # 3. Every replayed forecast answering the same input frame equals the recorded one.
    from echo_model.recording_io import scan
    from protocol.codec import decode_key

    _, first, _ = replayed_skeletons[0]
    original = next(decode_key(m.topic, m.data) for m in scan(recording) if m.topic.endswith("/skeleton")
                    and (lambda f: (f.scene, f.person, f.seq) == (first.scene, first.person, first.seq))(
                        decode_key(m.topic, m.data)))
    offset = first.capture_time_ns - original.capture_time_ns  # the replay's one restamp shift
    live_by_input = _forecasts_by_input(recorded.forecasts)
    replay_by_input = {(sc, t - offset, ps): j for (sc, t, ps), j in _forecasts_by_input(m for _, m, _ in replayed).items()}
    common = sorted(set(live_by_input) & set(replay_by_input))
    assert len(common) >= 0.8 * len(live_by_input), (len(common), len(live_by_input), len(replay_by_input))
    worst = max(float(np.abs(live_by_input[k] - replay_by_input[k]).max()) for k in common)
    assert worst < 1e-4, f"replayed forecasts differ from the recorded ones by up to {worst} m"
    # A forecaster that ignores its input would fail here: forecasts of different inputs differ.
    assert not np.allclose(live_by_input[common[0]], live_by_input[common[-1]])
