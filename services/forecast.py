"""``echo-hri run forecast``: ring buffers per person per scene → ECHO → Forecast per scene.

A scene is *due* when every active person of it has a frame newer than the last forecast
(or, if one of them lags, ``grace_ms`` after the newest frame arrived); all due scenes are batched
into one ``Forecaster.predict`` call per person count (waiting up to ``batch_window_ms`` for the
other live scenes' frames of the same tick) (two-person scenes together, single-person
scenes together). A person is active while their latest frame is within ``stale_after_ms`` of the
scene's newest; with only one active person the scene is forecast in single-person mode.
The latest Intent of a scene conditions every following forecast of that scene.

Several forecast workers split the scenes with their ``scenes`` selector (``shard k/n``, a list),
so adding a worker (or a host) adds capacity.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

from services.profile import ForecastConfig, Profile, Scene

log = logging.getLogger("echo.forecast")


class RingBuffer:
    """The last ``size`` frames of one person, oldest first on read."""

    def __init__(self, size: int, joints: int = 22) -> None:
        self.data = np.zeros((size, joints, 3), np.float32)
        self.size = size
        self.count = 0
        self.head = 0  # next write index
        self.last_capture_ns = 0
        self.last_seq = -1

    def push(self, joints: np.ndarray, capture_ns: int, seq: int) -> None:
        self.data[self.head] = joints
        self.head = (self.head + 1) % self.size
        self.count += 1
        self.last_capture_ns = capture_ns
        self.last_seq = seq

    @property
    def full(self) -> bool:
        return self.count >= self.size

    def window(self) -> np.ndarray:
        return np.concatenate([self.data[self.head:], self.data[: self.head]]) if self.head else self.data.copy()


@dataclass
class SceneState:
    scene: Scene
    buffers: dict[str, RingBuffer]
    used_ns: dict[str, int] = field(default_factory=dict)  # capture time used by the last forecast
    pending_since: float | None = None  # arrival (monotonic) of the scene's newest frame, until forecast
    newest_ns: int = 0  # capture time of the scene's newest frame
    intent: str = ""
    seq: int = 0


@dataclass
class Job:
    """One scene's model input."""

    scene: str
    persons: list[str]
    obs: np.ndarray  # (P, To, 22, 3)
    input_capture_ns: int
    intent: str
    seq: int


class Scheduler:
    """Buffers, due-ness and intents of the scenes one worker owns (zenoh- and torch-free)."""

    def __init__(self, scenes: list[Scene], observe_frames: int, stale_after_ms: float = 1000.0,
                 grace_ms: float = 50.0, batch_window_ms: float = 0.0) -> None:
        self.observe = observe_frames
        self.stale_ns = int(stale_after_ms * 1e6)
        self.grace_s = grace_ms / 1e3
        self.window_s = batch_window_ms / 1e3
        self.hold_until: float | None = None
        self.scenes = {s.id: SceneState(s, {p: RingBuffer(observe_frames) for p in s.persons}) for s in scenes}

    def add(self, scene: str, person: str, joints: np.ndarray, capture_ns: int, seq: int,
            now: float | None = None) -> str | None:
        """Buffer a frame; returns why it was dropped (or None)."""
        st = self.scenes.get(scene)
        if st is None:
            return "other_scene"
        buf = st.buffers.get(person)
        if buf is None:
            return "unknown_person"
        if capture_ns <= buf.last_capture_ns:
            return "out_of_order"
        buf.push(joints, capture_ns, seq)
        if capture_ns > st.newest_ns or st.pending_since is None:
            # The grace for lagging persons runs from the arrival of the newest instant, not of
            # an older frame: a loop delayed by a long inference must not skip the wait.
            st.newest_ns = max(st.newest_ns, capture_ns)
            st.pending_since = time.monotonic() if now is None else now
        return None

    def set_intent(self, scene: str, text: str) -> bool:
        st = self.scenes.get(scene)
        if st is None:
            return False
        st.intent = text.strip()
        return True

    def due(self, now: float | None = None) -> list[Job]:
        """Jobs of the scenes due now (their buffers marked used).

        With a ``batch_window_ms``, scenes that became due are held (``hold_until`` says until
        when) while other live scenes of this worker have not reported the same tick yet, so a
        tick of N scenes published together goes to the model as one batch, not several.
        """
        now = time.monotonic() if now is None else now
        self.hold_until = None
        ready: list[tuple[SceneState, list[str]]] = []
        for st in self.scenes.values():
            if st.pending_since is None:
                continue
            newest = max(b.last_capture_ns for b in st.buffers.values())
            present = [p for p in st.scene.persons
                       if st.buffers[p].count and st.buffers[p].last_capture_ns >= newest - self.stale_ns]
            active = [p for p in present if st.buffers[p].full]
            if not active:
                continue
            fresh = [p for p in active if st.buffers[p].last_capture_ns > st.used_ns.get(p, 0)]
            if not fresh:
                continue
            lagging = any(st.buffers[p].last_capture_ns < newest for p in present)
            if lagging and now - st.pending_since < self.grace_s:
                continue  # wait a moment for the other person's frame of the same instant
            ready.append((st, active))
        if ready and self.window_s > 0 and len(self.scenes) > 1:
            first = min(st.pending_since for st, _ in ready)  # arrival of the earliest due tick
            live = self._live_scenes()
            if len(ready) < live and now - first < self.window_s:
                self.hold_until = first + self.window_s
                return []
        jobs = []
        for st, active in ready:
            obs = np.stack([st.buffers[p].window() for p in active])
            capture = max(st.buffers[p].last_capture_ns for p in active)
            for p in active:
                st.used_ns[p] = st.buffers[p].last_capture_ns
            st.pending_since = None
            jobs.append(Job(st.scene.id, active, obs, capture, st.intent, st.seq))
            st.seq += 1
        return jobs

    def _live_scenes(self) -> int:
        """Scenes whose newest frame is within the stale window of this worker's newest frame."""
        newest = max(st.newest_ns for st in self.scenes.values())
        return sum(1 for st in self.scenes.values() if st.newest_ns and st.newest_ns >= newest - self.stale_ns)


def run_batches(forecaster: Any, jobs: list[Job], max_batch: int) -> Iterator[tuple[Job, np.ndarray, float, int]]:
    """Group jobs by person count, one ``predict`` per group (chunked by ``max_batch``).

    Yields ``(job, prediction (P, H, 22, 3), inference ms, batch size)`` chunk by chunk, so the
    first chunk's forecasts can be published before the next chunk runs.
    """
    for p in (2, 1):
        group = [j for j in jobs if len(j.persons) == p]
        for i in range(0, len(group), max_batch):
            chunk = group[i:i + max_batch]
            obs = np.stack([j.obs for j in chunk])
            t0 = time.perf_counter()
            pred = forecaster.predict(obs, [j.intent or None for j in chunk])
            ms = (time.perf_counter() - t0) * 1e3
            for k, j in enumerate(chunk):
                yield j, pred[k], ms, len(chunk)


def load_forecaster(cfg: ForecastConfig) -> Any:
    from echo_model.forecaster import Forecaster

    return Forecaster.load(None if cfg.checkpoint in ("", "default") else cfg.checkpoint, device=cfg.device)


def run(profile: Profile, name: str = "forecast", duration_s: float | None = None) -> None:
    import torch

    from protocol import keys
    from protocol.messages import Forecast
    from services.runtime import Service

    cfg = profile.service(name)
    if not isinstance(cfg, ForecastConfig):
        raise ValueError(f"{profile.path}: services.{name}: not a forecast service (kind {cfg.kind})")
    torch.set_num_threads(cfg.threads)
    scenes = profile.select_scenes(cfg.scenes, f"services.{name}.scenes")
    forecaster = load_forecaster(cfg)  # before the session: a bad checkpoint fails fast
    sched = Scheduler(scenes, forecaster.observe_frames, cfg.stale_after_ms, cfg.grace_ms, cfg.batch_window_ms)
    svc = Service(name, profile)
    svc.start()
    svc.log.info("forecasting %d scene(s) %s with %s (%d→%d frames at %g fps)", len(scenes),
                 [s.id for s in scenes][:8], forecaster.model_id, forecaster.observe_frames,
                 forecaster.horizon_frames, forecaster.fps)

    def on_skeleton(frame: Any) -> None:
        if frame.layout != "intergen22":
            svc.stats.count("dropped.layout")
            return
        why = sched.add(frame.scene, frame.person, frame.joints, frame.capture_time_ns, frame.seq)
        if why is not None:
            svc.stats.count(f"dropped.{why}")

    def on_intent(intent: Any) -> None:
        if sched.set_intent(intent.scene, intent.text):
            svc.log.info("scene %s: intent %r", intent.scene, intent.text)

    held = [False]

    def flush() -> None:
        jobs = sched.due()
        if not jobs:
            if sched.hold_until is not None and not held[0]:
                held[0] = True  # one wake-up at the end of the batch window
                svc.after(max(0.0, sched.hold_until - time.monotonic()), release)
            return
        start_ns = time.time_ns()
        for job, pred, ms, batch in run_batches(forecaster, jobs, cfg.max_batch):
            now = time.time_ns()
            msg = Forecast(scene=job.scene, persons=job.persons, fps=forecaster.fps, joints=pred,
                           model_id=forecaster.model_id, input_capture_time_ns=job.input_capture_ns, seq=job.seq,
                           intent=job.intent,
                           timings_ms={"wait": max(0.0, (start_ns - job.input_capture_ns) / 1e6), "inference": ms,
                                       "batch": float(batch)},
                           published_time_ns=now)
            svc.publish(keys.forecast(svc.ns, job.scene), msg)
            svc.stats.latency("capture_to_forecast", (now - job.input_capture_ns) / 1e6)
            svc.stats.latency("inference", ms)
        svc.stats.count("batches")

    def release() -> None:
        held[0] = False
        flush()

    for scene in scenes:
        svc.subscribe(keys.all_skeletons(svc.ns, scene.id), on_skeleton)
        svc.subscribe(keys.intent(svc.ns, scene.id), on_intent)
    svc.after_drain(flush)
    svc.every(max(sched.grace_s / 2, 0.005), flush)  # scenes waiting out the grace period
    try:
        svc.run(duration_s)
    finally:
        svc.close()
