"""OpenCV capture + pose estimation loop, producing raw MediaPipe detections per person.

This is the part that needs mediapipe, so it runs either in-process (when this interpreter has
mediapipe) or inside the worker process (``echo_model.perception.worker``). It imports nothing
of ours beyond the estimator so it runs in the camera environment (numpy < 2) unchanged.

Capture time is the host clock (``time.time_ns``) right after the frame was grabbed: that is
the instant every later latency in ECHO-HRI is measured from.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from echo_model.perception.estimator import Detection, MediaPipePose

log = logging.getLogger("echo_model.perception.capture")

SPLITS = ("none", "halves")


class CameraError(RuntimeError):
    """A camera device or video file cannot be opened or read."""


@dataclass
class CaptureConfig:
    """What to open and how to cut it into people (plain data: it crosses a process boundary).

    sources: camera indices ("0") or video paths, one per camera; persons: ids in order —
    one per camera, or (left, right) for split="halves" on a single source.
    """

    sources: list[str]
    persons: list[str]
    split: str = "none"
    realtime: bool = True  # video files: pace reads at the file's frame rate
    loop: bool = False  # video files: start again at the end
    max_frames: int | None = None
    static_image_mode: bool = False
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    width: int | None = None  # camera devices: requested resolution
    height: int | None = None
    fps: float | None = None  # camera devices: requested rate

    def __post_init__(self) -> None:
        if not self.sources:
            raise ValueError("camera source: no device or video given")
        if self.split not in SPLITS:
            raise ValueError(f"camera source: split must be one of {SPLITS}, got {self.split!r}")
        if self.split == "halves" and len(self.sources) != 1:
            raise ValueError(f"camera source: split=halves takes one device or video, got {len(self.sources)}")
        expected = 2 if self.split == "halves" else len(self.sources)
        if len(self.persons) != expected:
            raise ValueError(
                f"camera source: {expected} person id(s) needed for {len(self.sources)} source(s) "
                f"with split={self.split}, got persons={self.persons}"
            )
        if len(set(self.persons)) != len(self.persons):
            raise ValueError(f"camera source: person ids must be distinct, got {self.persons}")


@dataclass
class RawFrame:
    """One capture instant: a detection (or None = no person found) per person id."""

    capture_time_ns: int
    index: int
    media_time_s: float
    estimate_ms: float
    detections: dict[str, Detection | None]
    skew_ms: float = 0.0  # spread of grab times across cameras
    info: dict = field(default_factory=dict)


def is_device(source: str) -> bool:
    return source.isdigit() or source.startswith("/dev/video")


def open_capture(source: str, cfg: CaptureConfig):
    """cv2.VideoCapture for a device index, /dev/videoN or a video file; CameraError names it."""
    import cv2

    if is_device(source):
        cap = cv2.VideoCapture(int(source) if source.isdigit() else source)
        # keep at most one frame queued: a deeper driver buffer hands out old frames, and the
        # capture stamp (taken at grab) would then hide that age from every latency downstream
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        if cfg.width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width)
        if cfg.height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height)
        if cfg.fps:
            cap.set(cv2.CAP_PROP_FPS, cfg.fps)
    else:
        if not Path(source).is_file():
            raise CameraError(f"camera source: video file {source!r} does not exist")
        cap = cv2.VideoCapture(source)
    if not cap.isOpened():
        raise CameraError(f"camera source: OpenCV cannot open {'device' if is_device(source) else 'video'} {source!r}")
    return cap


def nominal_fps(cap) -> float | None:
    import cv2

    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    return fps if np.isfinite(fps) and 0.5 < fps < 1000 else None


def regions(bgr: np.ndarray, split: str) -> list[np.ndarray]:
    """Cut one BGR image into the RGB regions searched for one person each."""
    rgb = bgr[:, :, ::-1]
    if split == "halves":
        mid = rgb.shape[1] // 2
        return [np.ascontiguousarray(rgb[:, :mid]), np.ascontiguousarray(rgb[:, mid:])]
    return [np.ascontiguousarray(rgb)]


def capture_frames(cfg: CaptureConfig) -> Iterator[RawFrame]:
    """Grab, stamp, estimate; one RawFrame per capture instant until the sources end."""
    caps = [open_capture(s, cfg) for s in cfg.sources]
    files = [not is_device(s) for s in cfg.sources]
    n_est = 2 if cfg.split == "halves" else len(caps)
    estimators = [
        MediaPipePose(cfg.static_image_mode, 1, cfg.min_detection_confidence, cfg.min_tracking_confidence)
        for _ in range(n_est)
    ]
    fps = nominal_fps(caps[0])
    pace = cfg.realtime and all(files) and fps is not None
    t0 = time.monotonic()
    index = 0
    try:
        while cfg.max_frames is None or index < cfg.max_frames:
            if pace:
                delay = t0 + index / fps - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            grab_ns = []
            ok = True
            for cap in caps:  # grab all first, decode after: keeps cameras close in time
                ok = cap.grab() and ok
                grab_ns.append(time.time_ns())
            if not ok and cfg.loop and all(files):
                import cv2

                for cap in caps:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                grab_ns = []
                ok = True
                for cap in caps:
                    ok = cap.grab() and ok
                    grab_ns.append(time.time_ns())
            if not ok:
                log.info("camera source %s ended after %d frames", cfg.sources, index)
                return
            images = []
            for cap, src in zip(caps, cfg.sources):
                ok, bgr = cap.retrieve()
                if not ok or bgr is None:
                    raise CameraError(f"camera source: {src!r} grabbed a frame it cannot decode (frame {index})")
                images.append(bgr)
            import cv2

            media_s = float(caps[0].get(cv2.CAP_PROP_POS_MSEC) or 0.0) / 1000.0
            crops = regions(images[0], "halves") if cfg.split == "halves" else [regions(im, "none")[0] for im in images]
            t_est = time.perf_counter()
            detections = {pid: est.process(crop) for pid, est, crop in zip(cfg.persons, estimators, crops)}
            estimate_ms = (time.perf_counter() - t_est) * 1e3
            yield RawFrame(
                capture_time_ns=grab_ns[0],
                index=index,
                media_time_s=media_s,
                estimate_ms=estimate_ms,
                detections=detections,
                skew_ms=(max(grab_ns) - min(grab_ns)) / 1e6,
                info={"fps": fps, "size": [int(images[0].shape[1]), int(images[0].shape[0])]},
            )
            index += 1
    finally:
        for cap in caps:
            cap.release()
        for est in estimators:
            est.close()
