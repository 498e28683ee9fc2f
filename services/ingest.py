"""``echo-hri run ingest``: every source becomes intergen22 SkeletonFrames, once, here.

Sources (``services.ingest.source`` in the profile):

* a data spec (``synthetic?seed=0`` — the default —, ``sbu:...``, ``bvh:...``, ``intergen:...``,
  ``mcap:FILE``): loaded with ``echo_model.data.spec.load``, resampled to ``rate_hz`` and played in
  a loop at that real rate, one clip after another per scene;
* ``external``: SkeletonFrames in any layout on ``.../human/<person>/external`` (trackers, other
  programs) are validated by the codec, converted to intergen22 with ``protocol.layouts`` (derived
  joints marked invalid) and republished on the skeleton key with their own capture time;
* ``camera:DEVICE|VIDEO[...]``: ``echo_model.perception.camera.CameraPoseSource`` (MediaPipe),
  paced by the camera itself.

Each frame is stamped with ``capture_time_ns`` (host clock when it entered the system; for
trackers, theirs), a per-person ``seq`` and a ``source_id`` (``<service>@<host>/<pid>``, or the
tracker's own), so the forecaster keeps one source per person. External frames stamped beyond
now + ``EXTERNAL_MAX_FUTURE_MS`` or older than ``EXTERNAL_STALE_MS`` are rejected and counted.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

from echo_model.data.types import InteractionSequence
from services.profile import IngestConfig, Profile, Scene

log = logging.getLogger("echo.ingest")
EXTERNAL_STALE_MS = 1000.0  # the forecaster's default stale window: older tracker frames are useless


@dataclass
class _Cursor:
    clip: int
    frame: int = 0
    plays: int = 0  # how many clips this scene has played: it tags frames with the clip they belong to
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))


class Playback:
    """Loops clips per scene at a fixed frame rate; zenoh-free so it is testable on its own.

    Scene i starts at clip i (so scenes differ); when a clip ends the next one follows, shifted
    on the floor so that the pair's centre continues where the previous clip left it: a live
    scene never teleports, and forecasts across clip boundaries stay meaningful. Poses still
    jump at a switch, which no forecaster can predict: frames carry ``source#<play index>``
    (``clip_tag``) so an offline evaluation can leave out futures that cross a switch.
    """

    def __init__(self, clips: list[InteractionSequence], scenes: list[Scene], loop: bool = True) -> None:
        if not clips:
            raise ValueError("ingest: the source produced no clips")
        self.clips = clips
        self.scenes = scenes
        self.loop = loop
        self.cursors = {s.id: _Cursor(clip=i % len(clips)) for i, s in enumerate(scenes)}
        self.finished = False

    @staticmethod
    def _centre(clip: InteractionSequence, t: int) -> np.ndarray:
        c = clip.joints[:, t, 0].mean(axis=0)  # mean pelvis of the persons
        return np.array([c[0], 0.0, c[2]], np.float32)

    def clip_tag(self, scene_id: str) -> int:
        """Index of the clip the scene's latest frames came from (counts every switch)."""
        return self.cursors[scene_id].plays

    def step(self) -> list[tuple[Scene, str, np.ndarray, np.ndarray]]:
        """The frame of every (scene, person) for this tick, then advance."""
        out = []
        for scene in self.scenes:
            cur = self.cursors[scene.id]
            clip = self.clips[cur.clip]
            if cur.frame >= clip.num_frames:
                nxt = cur.clip + 1
                if nxt >= len(self.clips) and not self.loop:
                    self.finished = True
                    continue
                nxt %= len(self.clips)
                end = self._centre(clip, clip.num_frames - 1) + cur.offset
                cur.clip, cur.frame = nxt, 0
                cur.plays += 1
                clip = self.clips[nxt]
                cur.offset = end - self._centre(clip, 0)
            for p, person in enumerate(scene.persons[: clip.num_persons]):
                joints = clip.joints[p, cur.frame] + cur.offset
                out.append((scene, person, joints.astype(np.float32), clip.valid[p, cur.frame]))
            cur.frame += 1
        return out


def load_clips(spec: str, rate_hz: float) -> list[InteractionSequence]:
    from echo_model.data.resample import resample
    from echo_model.data.spec import load

    clips = [resample(c, rate_hz) for c in load(spec)]
    return [c for c in clips if c.num_frames >= 2]


def to_intergen22(frame: Any) -> tuple[np.ndarray, np.ndarray]:
    """An external SkeletonFrame (any known layout) → (22, 3) joints and (22,) validity."""
    from protocol.layouts import get_layout

    layout = get_layout(frame.layout)
    valid = frame.valid
    if frame.confidence is not None and valid is None:
        valid = np.ones(len(frame.joints), dtype=bool)
    return layout.convert(frame.joints, valid)


class _Publisher:
    """Stamps and publishes frames; owns the per-person sequence numbers."""

    def __init__(self, svc: Any, source: str) -> None:
        self.svc = svc
        self.source = source[:120]
        self.source_id = f"{svc.name}@{socket.gethostname()}/{os.getpid()}"[:120]
        self.seq: dict[tuple[str, str], int] = {}

    def publish(self, scene: str, person: str, joints: np.ndarray, valid: np.ndarray, capture_ns: int,
                seq: int | None = None, confidence: np.ndarray | None = None, source: str | None = None,
                source_id: str | None = None) -> None:
        from protocol import keys
        from protocol.messages import SkeletonFrame

        k = (scene, person)
        if seq is None:
            seq = self.seq.get(k, 0)
            self.seq[k] = seq + 1
        frame = SkeletonFrame(scene=scene, person=person, layout="intergen22", joints=joints, capture_time_ns=capture_ns,
                              seq=seq, valid=np.asarray(valid, bool), confidence=confidence,
                              source=self.source if source is None else source,
                              source_id=self.source_id if source_id is None else source_id)
        self.svc.publish(keys.skeleton(self.svc.ns, scene, person), frame)


def run(profile: Profile, name: str = "ingest", duration_s: float | None = None) -> None:
    from services.runtime import Service

    cfg = profile.service(name)
    if not isinstance(cfg, IngestConfig):
        raise ValueError(f"{profile.path}: services.{name}: not an ingest service (kind {cfg.kind})")
    scenes = profile.select_scenes(cfg.scenes, f"services.{name}.scenes")
    source = cfg.source.strip()
    svc = Service(name, profile)
    pub = _Publisher(svc, source)
    if source == "external":
        starter = lambda: _start_external(svc, pub, scenes)  # noqa: E731
    elif source.startswith("camera:"):
        starter = lambda: _start_camera(svc, pub, source, scenes)  # noqa: E731
    else:
        clips = load_clips(source, cfg.rate_hz)  # before the session: a bad spec fails fast
        log.info("source %s: %d clips, %.1f s at %g Hz, %d scene(s)", source, len(clips),
                 sum(c.duration_s for c in clips), cfg.rate_hz, len(scenes))
        starter = lambda: _start_playback(svc, pub, Playback(clips, scenes, cfg.loop), cfg.rate_hz)  # noqa: E731
    svc.start()
    try:
        starter()
        svc.run(duration_s)
    finally:
        svc.close()


def _start_playback(svc: Any, pub: _Publisher, playback: Playback, rate_hz: float) -> None:
    def tick() -> None:
        now = time.time_ns()
        for scene, person, joints, valid in playback.step():
            pub.publish(scene.id, person, joints, valid, now, source=f"{pub.source}#{playback.clip_tag(scene.id)}")
        svc.stats.count("ticks")
        if playback.finished:
            svc.log.info("source finished (loop: false)")
            svc.stop()

    svc.every(1.0 / rate_hz, tick)


def _start_external(svc: Any, pub: _Publisher, scenes: list[Scene]) -> None:
    from protocol import keys
    from protocol.errors import ProtocolError
    from protocol.timecheck import describe, stamp_problem

    wanted = {(s.id, p) for s in scenes for p in s.persons}
    warned: set[tuple[str, ...]] = set()

    def on_external(frame: Any) -> None:
        if (frame.scene, frame.person) not in wanted:
            svc.stats.count("ignored.external")
            if (frame.scene, frame.person) not in warned and len(warned) < 256:  # hostile names: bounded
                warned.add((frame.scene, frame.person))
                svc.log.warning("external skeleton for %s/%s: not a scene/person of this ingest, ignored",
                                frame.scene, frame.person)
            return
        problem = stamp_problem(frame.capture_time_ns, EXTERNAL_STALE_MS)
        if problem is not None:
            svc.stats.count(f"rejected.external_{problem}")
            if (frame.scene, frame.person, problem) not in warned and len(warned) < 256:
                warned.add((frame.scene, frame.person, problem))
                svc.log.warning("external skeleton %s/%s: %s (further ones counted in rejected.external_%s)",
                                frame.scene, frame.person, describe(problem, frame.capture_time_ns, time.time_ns()),
                                problem)
            return
        try:
            joints, valid = to_intergen22(frame)
        except ProtocolError as exc:
            svc.stats.count("rejected.external")
            svc.log.warning("external skeleton %s/%s: %s", frame.scene, frame.person, exc)
            return
        # A source's per-joint confidence does not map 1:1 onto derived joints: keep it only as-is.
        conf = frame.confidence if frame.layout == "intergen22" else None
        # A tracker without its own id is told apart by its source text: two of them on one
        # person must still look like two sources to the forecaster.
        sid = frame.source_id or f"{pub.source_id}/{frame.source or 'external'}"
        pub.publish(frame.scene, frame.person, joints, valid, frame.capture_time_ns, seq=frame.seq,
                    confidence=conf, source=frame.source or "external", source_id=sid[:1000])
        svc.stats.latency("external_to_skeleton", (time.time_ns() - frame.capture_time_ns) / 1e6)

    for scene in scenes:
        svc.subscribe(keys.all_external_skeletons(svc.ns, scene.id), on_external, inline=True)


def _camera_source(spec: str) -> Iterator[Any]:
    from echo_model.perception.camera import CameraPoseSource  # imports without mediapipe

    return iter(CameraPoseSource(spec))


def _start_camera(svc: Any, pub: _Publisher, spec: str, scenes: list[Scene]) -> None:
    if len(scenes) != 1:
        raise ValueError(f"ingest source {spec!r}: a camera feeds one scene, the selector gives {len(scenes)}")
    scene = scenes[0]
    frames = _camera_source(spec)

    def pump() -> None:
        try:
            for frame in frames:
                if svc.stopping:
                    break
                for person, (joints, valid) in frame.persons.items():
                    if person in scene.persons:
                        pub.publish(scene.id, person, joints, valid, frame.capture_time_ns)
                svc.stats.count("camera_frames")
        except Exception:
            svc.log.exception("camera source %s failed", spec)
        finally:
            svc.stop()

    threading.Thread(target=pump, name="camera", daemon=True).start()
