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
