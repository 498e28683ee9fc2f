"""`echo-hri demo` end to end (slow): every stream recorded, a summary with stage latencies and
the run's own forecast accuracy. Uses the shipped weights when present, else tiny networks."""

from __future__ import annotations

import subprocess

import pytest

from helpers import cli_command, free_port
from echo_model.forecast import checkpoint as ckpt_io

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


def test_demo_records_every_stream_and_summarises(tmp_path, tiny_checkpoints):
    from mcap.reader import make_reader

    from echo_model.retarget import checkpoint as rck

    echo, rt = tiny_checkpoints
    out = tmp_path / "demo-{time}.mcap"
    args = ["demo", "--duration", "12", "--set", f"zenoh.router=tcp/127.0.0.1:{free_port()}",
            "--set", f"namespace=demo{free_port()}", "--set", f"services.recorder.out='{out}'"]
    if not ckpt_io.DEFAULT_ECHO.is_file():
        args += ["--set", f"services.forecast.checkpoint={echo}"]
    if not rck.DEFAULT_CHECKPOINT.is_file():
        args += ["--set", f"services.retarget.checkpoint={rt}"]
    res = subprocess.run(cli_command(*args), capture_output=True, text=True, timeout=150)
    text = res.stdout + res.stderr
    assert res.returncode == 0, text[-4000:]
    assert "== summary ==" in res.stdout
    for stage in ("capture_to_forecast", "capture_to_target", "capture_to_command"):
        line = next(ln for ln in res.stdout.splitlines() if ln.startswith(stage))
        assert line.split()[1] != "-", line  # a measured p50
    assert "forecast accuracy on this run" in res.stdout and "constant_velocity" in res.stdout and "AJPE" in res.stdout
    recordings = [p for p in tmp_path.glob("demo-*.mcap") if not p.is_symlink()]
    assert len(recordings) == 1
    with open(recordings[0], "rb") as f:  # the official reader
        topics = {ch.topic for ch in make_reader(f).get_summary().channels.values()}
    kinds = {t.rsplit("/", 1)[-1] for t in topics}
    assert {"skeleton", "forecast", "target", "command", "state"} <= kinds  # the sim closes the loop
    stats = {t.rsplit("/", 1)[-1] for t in topics if t.rsplit("/", 2)[-2] == "stats"}
    assert {"ingest", "forecast", "retarget", "smooth", "sim"} <= stats
    assert "robot tracking (" in res.stdout and "arm_right_controller" in res.stdout
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("capture_to_state"))
    assert line.split()[1] != "-", line  # capture -> joint state measured
