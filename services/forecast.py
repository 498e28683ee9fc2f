"""``echo-hri run forecast``: ring buffers per person per scene → ECHO → Forecast per scene.

A scene is *due* when every active person of it has a frame newer than the last forecast
(or, if one of them lags, ``grace_ms`` after the newest frame arrived); all due scenes are batched
into one ``Forecaster.predict`` call per person count (waiting up to ``batch_window_ms`` for the
other live scenes' frames of the same tick) (two-person scenes together, single-person
scenes together). A person is active while their latest frame is within ``stale_after_ms`` of the
scene's newest; with only one active person the scene is forecast in single-person mode.
The latest Intent of a scene conditions every following forecast of that scene once its text is
encoded (``services.intents``: off the loop thread, so forecasting never pauses for it); the
sentence encoder is loaded and the latched intents fetched before the worker declares itself up.

Several forecast workers split the scenes with their ``scenes`` selector (``shard k/n``, a list),
so adding a worker (or a host) adds capacity.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

from protocol.timecheck import DEFAULT_MAX_FUTURE_MS, describe, stamp_problem
from services.profile import ForecastConfig, Profile, Scene

log = logging.getLogger("echo.forecast")
MAX_WARNED = 256  # distinct (scene, person, reason, source) warnings logged; later ones only counted


RESYNC_AFTER = 3  # this many frames in a row older than the newest: the newest was the outlier


class RingBuffer:
    """The last ``size`` frames of one person, oldest first on read.

    Also who feeds it: ``owner`` (the frames' ``source_id``) and when that source was last heard
    (``owner_seen``, monotonic arrival), for one-source-per-person arbitration; and each frame's
    segment (its ``source``, e.g. ``<spec>#<clip>``), whose change marks a cut.
    """

    def __init__(self, size: int, joints: int = 22) -> None:
        self.data = np.zeros((size, joints, 3), np.float32)
        self.captures = np.zeros(size, np.int64)
        self.size = size
        self.count = 0
        self.head = 0  # next write index
        self.last_capture_ns = 0
        self.last_seq = -1
        self.owner: str | None = None
        self.owner_seen = 0.0
        self.late = 0  # consecutive out-of-order frames of the owner
        self.segments = [""] * size  # per slot, like ``data``

    def push(self, joints: np.ndarray, capture_ns: int, seq: int, segment: str = "") -> None:
        self.data[self.head] = joints
        self.segments[self.head] = segment
        self.captures[self.head] = capture_ns
        self.head = (self.head + 1) % self.size
        self.count += 1
        self.last_capture_ns = capture_ns
        self.last_seq = seq
        self.late = 0

    def drop_newer(self, capture_ns: int) -> int:
        """Remove the newest frames stamped at or after ``capture_ns``; returns how many.

        Why: a single frame stamped ahead (within the skew allowance) would otherwise make the
        source's next frames "out of order" until its clock caught up with that stamp.
        """
        n = 0
        while min(self.count, self.size) - n > 0 and self.captures[(self.head - 1 - n) % self.size] >= capture_ns:
            n += 1
        if n:
            self.head = (self.head - n) % self.size
            self.count = min(self.count, self.size) - n  # not full until refilled: no stale slot is read
            prev = (self.head - 1) % self.size
            self.last_capture_ns = int(self.captures[prev]) if self.count else 0
        return n

    def reset(self) -> None:
        """Forget the frames (a new source takes over: two trackers' poses never mix in one window)."""
        self.count = self.head = 0
        self.last_capture_ns = 0
        self.last_seq = -1
        self.late = 0

    @property
    def full(self) -> bool:
        return self.count >= self.size

    def window(self) -> np.ndarray:
        """The frames oldest first; those before the latest cut are the cut's first frame.

        Why: across a cut (a looped clip ends, a tracker re-acquires) the pose jumps, and a model
        reading that jump as motion extrapolates it; ECHO's own convention for a missing pose
        is to repeat the nearest one, so the new segment's first pose stands in for the older.
        """
        out = np.concatenate([self.data[self.head:], self.data[: self.head]]) if self.head else self.data.copy()
        segments = self.segments[self.head:] + self.segments[: self.head]
        first = self.size - 1
        while first > 0 and segments[first - 1] == segments[-1]:
            first -= 1
        out[:first] = out[first]
        return out


@dataclass
class SceneState:
    scene: Scene
    buffers: dict[str, RingBuffer]
    used_ns: dict[str, int] = field(default_factory=dict)  # capture time used by the last forecast
    pending_since: float | None = None  # arrival (monotonic) of the first frame since the last forecast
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
                 grace_ms: float = 50.0, batch_window_ms: float = 0.0, max_future_ms: float = DEFAULT_MAX_FUTURE_MS,
                 failover_ms: float = 500.0) -> None:
        self.observe = observe_frames
        self.stale_ms = stale_after_ms
        self.stale_ns = int(stale_after_ms * 1e6)
        self.max_future_ms = max_future_ms
        self.failover_s = failover_ms / 1e3
        self.grace_s = grace_ms / 1e3
        self.window_s = batch_window_ms / 1e3
        self.hold_until: float | None = None
        self.failovers = 0
        self.resyncs = 0
        self.scenes = {s.id: SceneState(s, {p: RingBuffer(observe_frames) for p in s.persons}) for s in scenes}

    def add(self, scene: str, person: str, joints: np.ndarray, capture_ns: int, seq: int,
            now: float | None = None, source_id: str = "", wall_ns: int | None = None,
            segment: str = "") -> str | None:
        """Buffer a frame; returns why it was dropped (or None). ``segment`` is the frame's
        ``source``: where it changes the person's history starts again (``RingBuffer.window``).

        In order: a capture time beyond ``wall_ns + max_future_ms`` or older than the stale
        window is ``future``/``stale``; a frame from another source than the person's live one is
        ``other_source`` (the first source keeps the person until silent ``failover_ms``, then
        the next one takes over: ``failovers``); an older frame than the newest is
        ``out_of_order``, unless ``RESYNC_AFTER`` in a row say the newest was the outlier.
        """
        now = time.monotonic() if now is None else now
        st = self.scenes.get(scene)
        if st is None:
            return "other_scene"
        buf = st.buffers.get(person)
        if buf is None:
            return "unknown_person"
        problem = stamp_problem(capture_ns, self.stale_ms, self.max_future_ms, wall_ns)
        if problem is not None:
            return problem
        if buf.owner != source_id:
            if buf.owner is not None and now - buf.owner_seen < self.failover_s:
                return "other_source"
            if buf.owner is not None:
                log.warning("scene %s person %s: source %r silent %.1f s, %r takes over", scene, person,
                            buf.owner, now - buf.owner_seen, source_id)
                self.failovers += 1
                buf.reset()
                st.used_ns.pop(person, None)  # the new source's clock: its frames are new, whatever their stamps
            buf.owner = source_id
        buf.owner_seen = now
        if capture_ns <= buf.last_capture_ns:
            buf.late += 1
            if buf.late < RESYNC_AFTER:
                return "out_of_order"
            dropped = buf.drop_newer(capture_ns)
            self.resyncs += 1
            log.warning("scene %s person %s: %d frame(s) stamped ahead of the source's clock dropped", scene,
                        person, dropped)
            st.newest_ns = max(b.last_capture_ns for b in st.buffers.values())
        buf.push(joints, capture_ns, seq, segment)
        st.newest_ns = max(st.newest_ns, capture_ns)
        if st.pending_since is None:
            # The grace runs from the first frame after a forecast; later frames never restart it,
            # so a steady stream of newer frames (a clock ahead, a second source) cannot stall a scene.
            st.pending_since = now
        return None

    def owner(self, scene: str, person: str) -> str | None:
        """The source id feeding ``person`` of ``scene`` now (None before its first frame)."""
        st = self.scenes.get(scene)
        buf = st.buffers.get(person) if st is not None else None
        return None if buf is None else buf.owner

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
            fresh = [p for p in active if st.buffers[p].last_capture_ns > st.used_ns.get(p, 0)]
            if not fresh:
                # Nothing to forecast yet (history still filling, or no new frame of a full
                # person): the grace starts with the frame that makes the scene forecastable.
                st.pending_since = None
                continue
            # Wait a moment (from the first new frame, never restarted) for every present
            # person's next frame, so both persons' frames of one instant go in together.
            # (A person not forecast yet has no "next" frame: it lags while behind the newest.)
            lagging = any(st.buffers[p].last_capture_ns <= st.used_ns[p] if p in st.used_ns
                          else st.buffers[p].last_capture_ns < newest for p in present)
            if lagging and now - st.pending_since < self.grace_s:
                continue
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
    from echo_model.forecast.forecaster import Forecaster

    runtime = cfg.runtime if cfg.runtime != "auto" else ("onnxruntime" if cfg.device == "cpu" else "torch")
    return Forecaster.load(None if cfg.checkpoint in ("", "default") else cfg.checkpoint, device=cfg.device,
                           runtime=runtime)


def run(profile: Profile, name: str = "forecast", duration_s: float | None = None, standby: bool = False) -> None:
    """Run forecast worker ``name``; ``standby``: as its hot standby (``services.standby``)."""
    import torch

    from protocol import keys
    from protocol.messages import Forecast
    from services.intents import IntentConditioner
    from services.runtime import Service
    from services.standby import HotStandby

    cfg = profile.service(name)
    if not isinstance(cfg, ForecastConfig):
        raise ValueError(f"{profile.path}: services.{name}: not a forecast service (kind {cfg.kind})")
    torch.set_num_threads(cfg.threads)
    scenes = profile.select_scenes(cfg.scenes, f"services.{name}.scenes")
    forecaster = load_forecaster(cfg)  # before the session: a bad checkpoint fails fast
    sched = Scheduler(scenes, forecaster.observe_frames, cfg.stale_after_ms, cfg.grace_ms, cfg.batch_window_ms,
                      cfg.max_future_ms, cfg.failover_ms)
    forecaster.warm_up()  # the sentence encoder loads now, not at the first intent
    hri = None
    if cfg.hri == "shared":  # the robot's targets from this worker (services.hri_shared)
        from services.hri_shared import SharedRobotForecaster

        hri = SharedRobotForecaster.load(cfg, profile, forecaster.fps)
        if hri.observe > forecaster.observe_frames:
            raise ValueError(f"{profile.path}: services.{name}.shared_checkpoint: observes {hri.observe} frames, "
                             f"the forecast checkpoint only {forecaster.observe_frames}")
    svc = Service(f"{name}_standby" if standby else name, profile)
    svc.start(healthy=False)
    # A worker of a standby pair starting while the other holds the active token is the standby.
    hot = HotStandby(svc, name, lambda: flush()) if standby or (cfg.standby and svc.alive(name)) else None
    svc.log.info("forecasting %d scene(s) %s with %s (%d→%d frames at %g fps)", len(scenes),
                 [s.id for s in scenes][:8], forecaster.model_id, forecaster.observe_frames,
                 forecaster.horizon_frames, forecaster.fps)

    def on_skeleton(frame: Any) -> None:
        if frame.layout != "intergen22":
            svc.stats.count("dropped.layout")
            return
        failovers, resyncs = sched.failovers, sched.resyncs
        wall = time.time_ns()
        why = sched.add(frame.scene, frame.person, frame.joints, frame.capture_time_ns, frame.seq,
                        source_id=frame.source_id, wall_ns=wall, segment=frame.source)
        if sched.failovers != failovers:
            svc.stats.count("source_failovers")
        if sched.resyncs != resyncs:
            svc.stats.count("resyncs")
        if why is not None:
            svc.stats.count(f"dropped.{why}")
            tag = (frame.scene, frame.person, why, frame.source_id if why == "other_source" else "")
            if tag not in warned and len(warned) < MAX_WARNED:
                warned.add(tag)
                detail = (describe(why, frame.capture_time_ns, wall) if why in ("future", "stale")
                          else f"source {frame.source_id!r} (kept: {sched.owner(frame.scene, frame.person)!r})"
                          if why == "other_source" else why)
                svc.log.warning("skeleton %s/%s dropped: %s (further ones counted in dropped.%s)", frame.scene,
                                frame.person, detail, why)

    held = [False]
    warned: set[tuple[str, str, str, str]] = set()

    def flush() -> None:
        jobs = sched.due()
        if hot is not None and not hot.active:
            return  # standby: buffers and intents kept current, nothing forecast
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
            if hri is not None and job.scene == profile.robot.scene:
                robot_target(job, msg)
        svc.stats.count("batches")

    def release() -> None:
        held[0] = False
        flush()

    def robot_target(job: Job, forecast: Any) -> None:
        target, source = hri.target(job.scene, job.persons, job.obs, job.input_capture_ns, forecast.timings_ms)
        if target is None:
            svc.stats.count(f"hri.skipped.{source}")
            return
        svc.publish(keys.robot_target(svc.ns, hri.robot), target)
        svc.stats.count(f"hri.robot_past.{source}")
        svc.stats.latency("capture_to_target", (time.time_ns() - target.input_capture_time_ns) / 1e6)
        svc.stats.latency("hri", target.timings_ms["hri"])
        if target.clamped:
            svc.stats.count("clamped", target.clamped)

    def robot_stream(hist: Any, stream: str) -> Any:
        def on_sample(msg: Any) -> None:
            why = hist.add(msg.joint_names, msg.positions, msg.stamp_ns)
            if why is not None:
                svc.stats.count(f"hri.dropped_{stream}.{why}")
                if (stream, why) not in warned_hri:
                    warned_hri.add((stream, why))
                    svc.log.warning("robot %s %s dropped: %s (further ones counted in hri.dropped_%s.%s)",
                                    hri.robot, stream, why, stream, why)
        return on_sample

    warned_hri: set[tuple[str, str]] = set()
    if hri is not None:
        svc.subscribe(keys.robot_state(svc.ns, hri.robot), robot_stream(hri.state, "state"))
        svc.subscribe(keys.robot_command(svc.ns, hri.robot), robot_stream(hri.command, "command"))
        svc.log.info("hri: shared: forecasting robot %s as %s of scene %s (partner %s)", hri.robot, hri.person,
                     profile.robot.scene, hri.human)

    intents = IntentConditioner(svc, forecaster, sched.set_intent)
    for scene in scenes:
        svc.subscribe(keys.all_skeletons(svc.ns, scene.id), on_skeleton)
        svc.subscribe(keys.intent(svc.ns, scene.id), intents.on_intent)
    svc.latch(keys.all_intents(svc.ns))
    intents.restore([s.id for s in scenes])
    if hot is not None:
        hot.watch()
        svc.log.info("hot standby for %s", name)
    svc.declare_healthy(f"{name}_standby" if hot is not None else name)
    svc.after_drain(flush)
    svc.every(max(sched.grace_s / 2, 0.005), flush)  # scenes waiting out the grace period
    try:
        svc.run(duration_s)
    finally:
        intents.close()
        svc.close()
