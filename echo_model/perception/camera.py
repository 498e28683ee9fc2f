"""``camera:`` ingest source: camera devices or video files → intergen22 skeletons per person.

Spec (what ``services.ingest`` dispatches here)::

    camera:DEVICE|VIDEO[,DEVICE|VIDEO][?key=value&...]

    camera:0                          one camera, one person (p0)
    camera:clip.mp4?split=halves      one image, left half = p0, right half = p1
    camera:0,2                        two cameras, one person each (p0, p1)

Keys: ``split`` (none|halves), ``persons`` (ids, comma separated; default p0[,p1]),
``min_visibility`` (0.5: MediaPipe visibility → validity), ``spacing`` (metres between the
people's pelvises along x, 1.2), ``facing`` (camera|each_other: turn two camera-facing
people towards each other), ``floor`` (1: keep feet on y = 0), ``realtime`` (1: pace video
files at their frame rate), ``loop`` (0), ``max_frames``, ``static`` (0: MediaPipe
static-image mode), ``width``/``height``/``fps`` (camera request), ``python`` (an interpreter
that has mediapipe; else $ECHO_HRI_CAMERA_PYTHON, else this interpreter if it has mediapipe,
else ``../venv-camera/bin/python`` beside the repository).

Iterating a ``CameraPoseSource`` yields ``PoseFrame(capture_time_ns, persons)`` where
``persons`` maps each person id *that was found* to ``(joints (22, 3) float32, valid (22,)
bool)``. A person who is not found is absent from the dict (and counted and logged as "no
person found"): skeletons are never invented.
"""

from __future__ import annotations

import logging
import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, NamedTuple
from urllib.parse import parse_qsl

import numpy as np

from echo_model.perception.capture import CameraError, CaptureConfig, RawFrame, is_device
from echo_model.perception.estimator import INSTALL_HINT, MediaPipeUnavailable, mediapipe_available
from echo_model.perception.landmarks import DEFAULT_MIN_VISIBILITY, Placement, landmarks_to_person

log = logging.getLogger("echo_model.perception.camera")

PREFIX = "camera:"
REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_CAMERA_PYTHON = REPO_ROOT / ".." / "venv-camera" / "bin" / "python"
PYTHON_ENV = "ECHO_HRI_CAMERA_PYTHON"
_KEYS = {
    "split", "persons", "min_visibility", "spacing", "facing", "floor", "realtime", "loop", "max_frames",
    "static", "width", "height", "fps", "python",
}


class CameraSpecError(ValueError):
    """A ``camera:`` spec does not parse; the message names the spec and the bad part."""


class PoseFrame(NamedTuple):
    capture_time_ns: int
    persons: dict[str, tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class FrameInfo:
    """Side data of the last yielded frame (for stats and latency)."""

    index: int
    capture_time_ns: int
    media_time_s: float
    estimate_ms: float  # MediaPipe time for all regions of this frame
    latency_ms: float  # capture → skeletons ready in this process
    skew_ms: float
    missing: tuple[str, ...]


@dataclass
class CameraSpec:
    capture: CaptureConfig
    min_visibility: float = DEFAULT_MIN_VISIBILITY
    spacing: float = 1.2
    facing: str = "camera"
    floor: bool = True
    python: str | None = None

    @classmethod
    def parse(cls, spec: str) -> "CameraSpec":
        text = spec[len(PREFIX):] if spec.startswith(PREFIX) else spec
        body, _, query = text.partition("?")
        if not body:
            raise CameraSpecError(f"camera spec {spec!r}: no device or video before '?'")
        sources = [s.strip() for s in body.split(",") if s.strip()]
        params = dict(parse_qsl(query, keep_blank_values=True, strict_parsing=False))
        unknown = sorted(set(params) - _KEYS)
        if unknown:
            raise CameraSpecError(f"camera spec {spec!r}: unknown key(s) {unknown}; known: {sorted(_KEYS)}")

        def num(key: str, conv, default):
            if key not in params:
                return default
            try:
                return conv(params[key])
            except ValueError:
                raise CameraSpecError(f"camera spec {spec!r}: {key}={params[key]!r} is not a {conv.__name__}") from None

        def flag(key: str, default: bool) -> bool:
            if key not in params:
                return default
            value = params[key].lower()
            if value not in ("0", "1", "true", "false", "yes", "no"):
                raise CameraSpecError(f"camera spec {spec!r}: {key}={params[key]!r} is not 0/1")
            return value in ("1", "true", "yes")

        split = params.get("split", "none")
        n_persons = 2 if split == "halves" else len(sources)
        persons = [p for p in params["persons"].split(",")] if "persons" in params else [f"p{i}" for i in range(n_persons)]
        facing = params.get("facing", "camera")
        if facing not in ("camera", "each_other"):
            raise CameraSpecError(f"camera spec {spec!r}: facing must be camera or each_other, got {facing!r}")
        for s in sources:
            if not is_device(s) and not Path(s).is_file():
                raise CameraSpecError(f"camera spec {spec!r}: {s!r} is neither a camera index, /dev/videoN, nor an existing video file")
        try:
            capture = CaptureConfig(
                sources=sources,
                persons=persons,
                split=split,
                realtime=flag("realtime", True),
                loop=flag("loop", False),
                max_frames=num("max_frames", int, None),
                static_image_mode=flag("static", False),
                width=num("width", int, None),
                height=num("height", int, None),
                fps=num("fps", float, None),
            )
        except ValueError as exc:
            raise CameraSpecError(f"camera spec {spec!r}: {exc}") from None
        min_vis = num("min_visibility", float, DEFAULT_MIN_VISIBILITY)
        if not 0.0 <= min_vis <= 1.0:
            raise CameraSpecError(f"camera spec {spec!r}: min_visibility must be in [0, 1], got {min_vis}")
        return cls(
            capture=capture, min_visibility=min_vis, spacing=num("spacing", float, 1.2), facing=facing,
            floor=flag("floor", True), python=params.get("python"),
        )

    def placements(self) -> dict[str, Placement]:
        """Side by side along x, `spacing` apart, centred on the origin."""
        persons = self.capture.persons
        n = len(persons)
        out = {}
        for i, pid in enumerate(persons):
            x = (i - (n - 1) / 2.0) * self.spacing
            yaw = 0.0
            if self.facing == "each_other" and n == 2:
                yaw = 90.0 if i == 0 else -90.0  # +z (towards camera) turned to face the other person
            out[pid] = Placement(offset=(x, 0.0), yaw_deg=yaw, floor=self.floor)
        return out


def resolve_python(explicit: str | None) -> str | None:
    """Interpreter for the worker, or None to run MediaPipe in this process."""
    for given, where in ((explicit, "python="), (os.environ.get(PYTHON_ENV), f"${PYTHON_ENV}")):
        if given:
            if not Path(given).exists():
                raise MediaPipeUnavailable(f"camera python {given!r} (from {where}) does not exist. {INSTALL_HINT}")
            return given
    if mediapipe_available():
        return None
    if DEFAULT_CAMERA_PYTHON.exists():
        return os.path.abspath(DEFAULT_CAMERA_PYTHON)  # not resolve(): a venv python is a symlink
    raise MediaPipeUnavailable(INSTALL_HINT)


class CameraPoseSource:
    """Iterator over camera/video frames as placed intergen22 skeletons per person.

    Raises CameraSpecError for a bad spec and MediaPipeUnavailable when no interpreter with
    mediapipe is available, both at construction; CameraError while iterating when a device or
    file cannot be read.
    """

    def __init__(self, spec: str | CameraSpec) -> None:
        self.spec = spec if isinstance(spec, CameraSpec) else CameraSpec.parse(spec)
        self.python = resolve_python(self.spec.python)
        self.persons: list[str] = list(self.spec.capture.persons)
        self.frames = 0
        self.missing: Counter[str] = Counter()
        self.last: FrameInfo | None = None
        self._nominal_fps: float | None = None
        self._measured_fps: float | None = None
        self._prev_capture_ns: int | None = None
        self._absent_since: dict[str, int | None] = {p: None for p in self.persons}

    @property
    def fps(self) -> float | None:
        """The source's frame rate: the file's/camera's nominal rate, else the measured one."""
        return self._nominal_fps or self._measured_fps

    def _raw_frames(self) -> Iterator[RawFrame]:
        if self.python is None:
            from echo_model.perception.capture import capture_frames

            return capture_frames(self.spec.capture)
        from echo_model.perception.worker import worker_frames

        return worker_frames(self.spec.capture, self.python)

    def _report(self, raw: RawFrame) -> tuple[str, ...]:
        missing = tuple(pid for pid, det in raw.detections.items() if det is None)
        for pid in self.persons:
            if pid in missing:
                self.missing[pid] += 1
                if self._absent_since[pid] is None:
                    self._absent_since[pid] = raw.index
                    log.warning("no person found for %s in %s (frame %d)", pid, self._where(pid), raw.index)
            elif self._absent_since[pid] is not None:
                log.info("%s found again at frame %d after %d frame(s) without", pid, raw.index, raw.index - self._absent_since[pid])
                self._absent_since[pid] = None
        return missing

    def _where(self, pid: str) -> str:
        cap = self.spec.capture
        i = self.persons.index(pid)
        if cap.split == "halves":
            return f"{cap.sources[0]!r} ({'left' if i == 0 else 'right'} half)"
        return repr(cap.sources[i])

    def __iter__(self) -> Iterator[PoseFrame]:
        import time

        placements = self.spec.placements()
        for raw in self._raw_frames():
            fps = raw.info.get("fps")
            self._nominal_fps = float(fps) if fps else None
            if self._prev_capture_ns is not None and raw.capture_time_ns > self._prev_capture_ns:
                inst = 1e9 / (raw.capture_time_ns - self._prev_capture_ns)
                self._measured_fps = inst if self._measured_fps is None else 0.9 * self._measured_fps + 0.1 * inst
            self._prev_capture_ns = raw.capture_time_ns
            missing = self._report(raw)
            persons = {
                pid: landmarks_to_person(det.world, det.visibility, placements[pid], self.spec.min_visibility)
                for pid, det in raw.detections.items()
                if det is not None
            }
            self.frames += 1
            self.last = FrameInfo(
                index=raw.index, capture_time_ns=raw.capture_time_ns, media_time_s=raw.media_time_s,
                estimate_ms=raw.estimate_ms, latency_ms=(time.time_ns() - raw.capture_time_ns) / 1e6,
                skew_ms=raw.skew_ms, missing=missing,
            )
            yield PoseFrame(raw.capture_time_ns, persons)


__all__ = ["CameraError", "CameraPoseSource", "CameraSpec", "CameraSpecError", "FrameInfo", "MediaPipeUnavailable", "PoseFrame"]
