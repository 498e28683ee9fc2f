"""Helpers shared by the recording tests: build MCAP files and synthetic streams by hand."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable

import numpy as np

from echo_model.recording_io import RecordingWriter
from protocol import keys
from protocol.codec import MESSAGE_FOR_KIND, encode, schema
from protocol.messages import Forecast, SkeletonFrame

FPS = 30.0
DT_NS = int(round(1e9 / FPS))


def write_recording(path: Path, items: Iterable[tuple[str, Any, int]], flush_every: int | None = None) -> Path:
    """Write (topic, message, log_time_ns) items with the project's writer and codec.

    ``flush_every`` closes a chunk every N messages (deterministic stand-in for the time bound).
    """
    with RecordingWriter(path) as w:
        for n, (topic, msg, log_time) in enumerate(items, 1):
            cid = w.channel(topic, schema(MESSAGE_FOR_KIND[keys.parse(topic).kind]))
            stamp = getattr(msg, "capture_time_ns", 0) or getattr(msg, "published_time_ns", 0) or log_time
            w.write(cid, encode(msg), log_time, stamp, getattr(msg, "seq", 0))
            if flush_every and n % flush_every == 0:
                w.flush()
    return path


def pose(x: float, y: float = 0.0) -> np.ndarray:
    """A (22, 3) skeleton: every joint at a distinct fixed offset, translated by (x, y, 0)."""
    base = np.stack([np.arange(22) * 0.01, np.arange(22) * 0.05, np.zeros(22)], axis=1)
    return (base + np.array([x, y, 0.0])).astype(np.float32)


def skeleton(ns: str, scene: str, person: str, seq: int, t0_ns: int, joints: np.ndarray) -> tuple[str, SkeletonFrame, int]:
    cap = t0_ns + seq * DT_NS
    msg = SkeletonFrame(scene=scene, person=person, layout="intergen22", joints=joints,
                        capture_time_ns=cap, seq=seq, source="test")
    return keys.skeleton(ns, scene, person), msg, cap + 2_000_000


def forecast(ns: str, scene: str, persons: list[str], joints: np.ndarray, input_capture_ns: int, seq: int) -> tuple[str, Forecast, int]:
    msg = Forecast(scene=scene, persons=persons, fps=FPS, joints=joints, model_id="test-model",
                   input_capture_time_ns=input_capture_ns, seq=seq, published_time_ns=input_capture_ns + 5_000_000)
    return keys.forecast(ns, scene), msg, input_capture_ns + 6_000_000


# ----------------------------------------------------------------------------- zenoh helpers
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import yaml  # noqa: E402

from tests.helpers import free_port  # noqa: F401  (re-exported for the recording tests)

REPO = Path(__file__).resolve().parents[1]


def write_profile(path: Path, ns: str, listen_port: int, connect: list[str] | None = None, **services: dict) -> Path:
    """A loopback-only profile: peer mode, multicast scouting off, explicit endpoints."""
    raw = {
        "namespace": ns,
        "zenoh": {"mode": "peer", "listen": [f"tcp/127.0.0.1:{listen_port}"], "connect": connect or [],
                  "multicast": False},
        "scenes": [{"id": "s0", "persons": ["p0", "p1"]}],
        "services": services or {"recorder": {}},
    }
    path.write_text(yaml.safe_dump(raw))
    return path


def peer_session(connect_port: int | None = None, listen_port: int | None = None):
    """A test-side zenoh peer on loopback (no scouting)."""
    import json

    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{listen_port}"] if listen_port else []))
    cfg.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{connect_port}"] if connect_port else []))
    return zenoh.open(cfg)


def start_module(module: str, *args: str, log_path: Path | None = None) -> subprocess.Popen:
    """Run ``python -m module args`` from the repo root, stdout+stderr to ``log_path``."""
    out = open(log_path, "wb") if log_path else subprocess.DEVNULL
    return subprocess.Popen([sys.executable, "-m", module, *args], cwd=REPO, stdout=out, stderr=subprocess.STDOUT,
                            env={**__import__("os").environ, "RUST_LOG": "warn"})


def wait_matching(publisher, timeout_s: float = 15.0) -> None:
    """Block until a subscriber matches ``publisher`` (the other process is ready)."""
    deadline = time.monotonic() + timeout_s
    while not publisher.matching_status.matching:
        if time.monotonic() > deadline:
            raise TimeoutError(f"no subscriber matched {publisher.key_expr} within {timeout_s} s")
        time.sleep(0.02)


def wait_file(path: Path, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path} did not appear within {timeout_s} s")
        time.sleep(0.02)
