"""MCAP recordings as a data source (``mcap:FILE``) and as an offline evaluation set.

Why: a live run records the skeletons ingest published and the forecasts ECHO made from them.
Turning those skeletons back into :class:`InteractionSequence` clips lets every data-spec
consumer (train, eval, ingest playback) use a recording like any dataset, and matching each
recorded forecast to the skeletons that followed it measures the *deployed* model's accuracy
on the run itself, with the same metrics and JSON as ``echo-hri eval``.

Time base: each person's frames are placed on a grid at the recorded rate by sequence number
(robust to receive-time jitter); persons of a scene are aligned by capture time. Frames a
person is missing are interpolated for continuity but marked invalid, so metrics never score
them. A restart of the sequence numbers (a looped replay, a restarted ingest) or a gap longer
than ``max_gap_s`` starts a new clip.
"""

from __future__ import annotations

import logging
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from echo_model.data.types import InteractionSequence
from echo_model.recording_io import RecordingError, ScanReport, RecordingContents, scan

log = logging.getLogger("echo_model.data.recording")

DEFAULT_FPS = 30.0
SKELETON_KIND = "skeleton"
FORECAST_KIND = "forecast"
INTENT_KIND = "intent"


@dataclass
class SceneClip:
    """One scene's skeletons on a regular grid, plus the capture time of every grid frame."""

    scene: str
    persons: list[str]
    fps: float
    t0_ns: int  # capture time of grid frame 0
    joints: np.ndarray  # (P, T, 22, 3) float32
    valid: np.ndarray  # (P, T, 22) bool
    present: np.ndarray  # (P, T) bool: a frame was recorded for this person here
    capture_ns: np.ndarray  # (P, T) int64, 0 where not present
    segment: int = 0
    # (P, T) SkeletonFrame.source of every grid frame ("" where not present): ingest tags
    # looped playback "<spec>#<clip index>", so futures that cross a clip switch can be told.
    source: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.joints.shape[1])


@dataclass
class RecordingData:
    """What the data source and the evaluation need from one file."""

    path: str
    clips: list[SceneClip]
    forecasts: list[Any]  # protocol.messages.Forecast, in file order
    intents: dict[str, list[tuple[int, str]]]  # scene -> [(issued_time_ns, text)]
    report: ScanReport
    undecodable: dict[str, int] = field(default_factory=dict)


@dataclass
class _Track:
    seq: list[int] = field(default_factory=list)
    cap: list[int] = field(default_factory=list)
    joints: list[np.ndarray] = field(default_factory=list)
    valid: list[np.ndarray] = field(default_factory=list)
    source: list[str] = field(default_factory=list)


def _kind(topic: str) -> tuple[str | None, Any]:
    from protocol.errors import ProtocolError
    from protocol.keys import parse

    try:
        parsed = parse(topic)
    except ProtocolError:
        return None, None
    return parsed.kind, parsed


def read_recording(path: str | Path, max_gap_s: float = 1.0) -> RecordingData:
    """Decode the skeleton, forecast and intent streams of a recording (tolerant of truncation)."""
    from protocol.codec import decode
    from protocol.errors import ProtocolError
    from protocol.layouts import INTERGEN22, get_layout
    from protocol.messages import Forecast, Intent, SkeletonFrame

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    report, contents = ScanReport(path=str(path)), RecordingContents()
    # (scene, person) -> list of tracks; a new track when the person's seq goes backwards.
    tracks: dict[tuple[str, str], list[_Track]] = defaultdict(list)
    forecasts: list[Any] = []
    intents: dict[str, list[tuple[int, str]]] = defaultdict(list)
    undecodable: dict[str, int] = defaultdict(int)
    for msg in scan(path, contents, report):
        kind, _ = _kind(msg.topic)
        if kind not in (SKELETON_KIND, FORECAST_KIND, INTENT_KIND):
            continue
        cls = {SKELETON_KIND: SkeletonFrame, FORECAST_KIND: Forecast, INTENT_KIND: Intent}[kind]
        try:
            m = decode(cls, msg.data)
        except ProtocolError as exc:
            if not undecodable[msg.topic]:
                log.warning("%s: undecodable message on %s: %s (further ones counted)", path, msg.topic, exc)
            undecodable[msg.topic] += 1
            continue
        if kind == FORECAST_KIND:
            forecasts.append(m)
        elif kind == INTENT_KIND:
            intents[m.scene].append((m.issued_time_ns, m.text))
        else:
            joints, valid = m.joints, m.valid
            if m.layout != INTERGEN22.name:
                joints, valid = get_layout(m.layout).convert(joints, valid)
            elif valid is None:
                valid = np.ones(22, dtype=bool)
            person_tracks = tracks[(m.scene, m.person)]
            if not person_tracks or m.seq < person_tracks[-1].seq[-1]:
                person_tracks.append(_Track())
            t = person_tracks[-1]
            if t.seq and m.seq == t.seq[-1]:
                continue  # duplicate (e.g. two recorders on one network)
            t.seq.append(int(m.seq))
            t.cap.append(int(m.capture_time_ns))
            t.joints.append(np.asarray(joints, np.float32))
            t.valid.append(np.asarray(valid, bool))
            t.source.append(m.source)
    if not report.complete:
        log.warning("%s", report.summary())
    clips = _build_clips(tracks, max_gap_s)
    return RecordingData(str(path), clips, forecasts, dict(intents), report, dict(undecodable))


def _estimate_dt(tracks: list[_Track]) -> float:
    """Nanoseconds per sequence step: the median over every consecutive frame pair."""
    steps = []
    for t in tracks:
        seq, cap = np.asarray(t.seq, np.int64), np.asarray(t.cap, np.int64)
        dseq, dcap = np.diff(seq), np.diff(cap)
        ok = dseq > 0
        steps.extend((dcap[ok] / dseq[ok]).tolist())
    if not steps:
        return 1e9 / DEFAULT_FPS
    dt = float(np.median(steps))
    if not dt > 0:
        return 1e9 / DEFAULT_FPS
    fps = 1e9 / dt
    # Timer jitter makes 30 Hz read as 29.98 Hz; a rate within 2% of an integer is that integer.
    if abs(fps - round(fps)) < 0.02 * fps and round(fps) > 0:
        fps = float(round(fps))
    return 1e9 / fps


def _build_clips(tracks: dict[tuple[str, str], list[_Track]], max_gap_s: float) -> list[SceneClip]:
    by_scene: dict[tuple[str, int], dict[str, _Track]] = defaultdict(dict)
    for (scene, person), person_tracks in tracks.items():
        for segment, t in enumerate(person_tracks):
            by_scene[(scene, segment)][person] = t
    clips: list[SceneClip] = []
    for (scene, segment), members in sorted(by_scene.items()):
        persons = sorted(members)
        dt = _estimate_dt([members[p] for p in persons])
        fps = 1e9 / dt
        t0 = min(members[p].cap[0] for p in persons)
        index: dict[str, np.ndarray] = {}
        for p in persons:
            t = members[p]
            k = np.asarray(t.seq, np.int64) - t.seq[0]
            resid = (np.asarray(t.cap, np.float64) - t0) / dt - k
            index[p] = k + int(round(float(np.median(resid))))
        lo = min(int(ix.min()) for ix in index.values())
        for p in persons:
            index[p] = index[p] - lo
        t0 = int(round(t0 + lo * dt))
        length = max(int(ix.max()) for ix in index.values()) + 1
        total = sum(len(members[p].seq) for p in persons)
        if length > 20 * total + 10 * fps:
            raise RecordingError(f"scene {scene!r}: sequence numbers span {length} frames for {total} recorded "
                                 "frames; the seq field does not count frames")
        P = len(persons)
        joints = np.zeros((P, length, 22, 3), np.float32)
        valid = np.zeros((P, length, 22), bool)
        present = np.zeros((P, length), bool)
        capture = np.zeros((P, length), np.int64)
        source = np.full((P, length), "", dtype=object)
        for i, p in enumerate(persons):
            t, ix = members[p], index[p]
            joints[i, ix] = np.stack(t.joints)
            valid[i, ix] = np.stack(t.valid)
            present[i, ix] = True
            capture[i, ix] = np.asarray(t.cap, np.int64)
            source[i, ix] = t.source
            _fill_gaps(joints[i], present[i])
        # Split where no person was recorded for longer than max_gap_s.
        any_present = present.any(axis=0)
        frames = np.flatnonzero(any_present)
        max_gap = max(1, int(round(max_gap_s * fps)))
        cuts = np.flatnonzero(np.diff(frames) > max_gap)
        starts = [frames[0]] + [frames[c + 1] for c in cuts]
        ends = [frames[c] for c in cuts] + [frames[-1]]
        for part, (a, b) in enumerate(zip(starts, ends)):
            sl = slice(int(a), int(b) + 1)
            keep = [i for i in range(P) if present[i, sl].any()]
            clips.append(SceneClip(
                scene=scene, persons=[persons[i] for i in keep], fps=fps, t0_ns=int(round(t0 + a * dt)),
                joints=joints[keep, sl].copy(), valid=valid[keep, sl].copy(), present=present[keep, sl].copy(),
                capture_ns=capture[keep, sl].copy(), segment=segment * 1000 + part,
                source=source[keep, sl].copy(),
            ))
    return clips


def _fill_gaps(joints: np.ndarray, present: np.ndarray) -> None:
    """Linear interpolation over frames a person is missing (edges hold the nearest frame)."""
    if present.all() or not present.any():
        return
    t = np.arange(len(present))
    have = np.flatnonzero(present)
    flat = joints.reshape(len(present), -1)
    for c in range(flat.shape[1]):
        flat[:, c] = np.interp(t, have, flat[have, c])


def load(target: str | Path, params: Any = None) -> list[InteractionSequence]:
    """The ``mcap:FILE`` data source: one clip per scene (and per restart/gap), persons by name.

    ``params`` (from the data spec) may set ``max_gap_s`` (default 1.0) and ``min_frames``
    (default 2, shorter clips are dropped).
    """
    if not str(target):
        raise RecordingError("mcap: needs a file, e.g. mcap:recordings/demo.mcap")
    max_gap_s = params.get_float("max_gap_s", 1.0, positive=True) if params is not None else 1.0
    min_frames = params.get_int("min_frames", 2, minimum=1) if params is not None else 2
    data = read_recording(target, max_gap_s=max_gap_s)
    if not data.clips:
        raise RecordingError(f"{target}: no skeleton streams (echo/<ns>/scene/<scene>/human/<person>/skeleton) "
                             f"among {sorted(data.report.per_topic)}")
    stem = Path(target).stem
    out = []
    for clip in data.clips:
        if clip.num_frames < min_frames:
            continue
        texts = [text for stamp, text in sorted(data.intents.get(clip.scene, [])) if text]
        name = f"{stem}/{clip.scene}" + (f"#{clip.segment}" if clip.segment else "")
        out.append(InteractionSequence(
            name=name, joints=clip.joints, valid=clip.valid, fps=clip.fps, text=texts[0] if texts else "",
            source=f"mcap:{target}",
            meta={"scene": clip.scene, "persons": clip.persons, "t0_ns": clip.t0_ns,
                  "complete_file": data.report.complete},
        ))
    return out


# ----------------------------------------------------------------------------- evaluation


def _sample(clip: SceneClip, person_rows: list[int], frac_index: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Joints/validity of ``person_rows`` at fractional grid indices (linear interpolation)."""
    if frac_index.min() < -1e-6 or frac_index.max() > clip.num_frames - 1 + 1e-6:
        return None
    fi = np.clip(frac_index, 0, clip.num_frames - 1)
    lo = np.floor(fi + 1e-9).astype(np.int64)
    hi = np.minimum(lo + 1, clip.num_frames - 1)
    w = (fi - lo)[None, :, None, None].astype(np.float32)
    j = clip.joints[person_rows]
    pos = j[:, lo] * (1 - w) + j[:, hi] * w
    v = clip.valid[person_rows]
    exact = np.abs(fi - lo) < 1e-6
    val = v[:, lo] & np.where(exact[None, :, None], True, v[:, hi])
    return pos, val


def _crosses_source_switch(clip: SceneClip, person_rows: list[int], start: float, end: float) -> bool:
    """True when the recorded frames from ``start`` to ``end`` come from more than one source
    clip: a looped dataset jumps to a new pose there, which is no motion to forecast."""
    if clip.source is None:
        return False
    a = max(0, int(np.floor(start + 1e-9)))
    b = min(clip.num_frames - 1, int(np.ceil(end - 1e-9)))
    tags = clip.source[person_rows, a:b + 1][clip.present[person_rows, a:b + 1]]
    return len(set(tags.tolist())) > 1


def _nan_to_none(values: np.ndarray) -> list[float | None]:
    return [None if not math.isfinite(float(x)) else round(float(x), 2) for x in values]


def evaluate_recording(path: str | Path, horizons_s: list[float] | None = None, observe_s: float = 0.5) -> dict:
    """Score the forecasts recorded in ``path`` against the skeletons recorded after them.

    Each forecast is anchored at the skeleton frame whose capture time equals its
    ``input_capture_time_ns`` (nearest within half a frame otherwise); the truth for future
    frame k is the scene at that time + k / forecast fps. Zero- and constant-velocity baselines
    see the ``observe_s`` seconds of recorded skeletons up to the anchor. Forecasts whose
    horizon runs past the end of the recording (or whose history is shorter than observe_s), or
    whose observed past or future crosses a switch between source clips (``SkeletonFrame.source``
    changes: offline windows never hold such a jump, and the forecaster restarts its history
    there), are skipped: ``skipped`` counts them, ``recording.skipped`` says why. Errors are in mm, per
    ``echo_model.forecast.metrics``; the JSON is ``echo-hri eval``'s plus a ``recording`` section.
    """
    from echo_model.forecast.baselines import constant_velocity, zero_velocity
    from echo_model.forecast.evaluate import DEFAULT_HORIZONS_S
    from echo_model.forecast.metrics import errors_mm, horizon_indices

    if not observe_s > 0:
        raise ValueError(f"observe_s must be > 0, got {observe_s}")
    data = read_recording(path)
    if not data.forecasts:
        raise RecordingError(f"{path}: no forecast stream (echo/<ns>/scene/<scene>/forecast) to evaluate")
    if not data.clips:
        raise RecordingError(f"{path}: no skeleton streams to evaluate the forecasts against")
    # Anchor lookup: scene -> capture time -> (clip, grid index).
    anchors: dict[str, dict[int, tuple[SceneClip, int]]] = defaultdict(dict)
    for clip in data.clips:
        rows, cols = np.nonzero(clip.present)
        for r, c in zip(rows.tolist(), cols.tolist()):
            anchors[clip.scene].setdefault(int(clip.capture_ns[r, c]), (clip, c))
    fps_counts: dict[float, int] = defaultdict(int)
    for f in data.forecasts:
        fps_counts[float(f.fps)] += 1
    fps = max(fps_counts, key=fps_counts.get)
    horizon = min(f.horizon for f in data.forecasts if float(f.fps) == fps)
    observe = max(2, int(round(observe_s * fps)))
    skipped: dict[str, int] = defaultdict(int)
    preds, trues, valids, obs_all, windows = [], [], [], [], 0
    for f in data.forecasts:
        if float(f.fps) != fps:
            skipped["other_fps"] += 1
            continue
        hit = anchors.get(f.scene, {}).get(int(f.input_capture_time_ns))
        if hit is None:
            hit = _nearest_anchor(data.clips, f.scene, int(f.input_capture_time_ns))
        if hit is None:
            skipped["no_matching_skeleton"] += 1
            continue
        clip, i0 = hit
        rows = [clip.persons.index(p) if p in clip.persons else -1 for p in f.persons]
        if min(rows) < 0:
            skipped["person_not_recorded"] += 1
            continue
        step = clip.fps / fps  # grid frames per forecast frame
        fut = _sample(clip, rows, i0 + step * np.arange(1, horizon + 1))
        if fut is None:
            skipped["future_not_recorded"] += 1
            continue
        if _crosses_source_switch(clip, rows, i0 - step * (observe - 1), i0 + step * horizon):
            skipped["crosses_clip_switch"] += 1
            continue
        past = _sample(clip, rows, i0 - step * np.arange(observe - 1, -1, -1))
        if past is None:
            skipped["history_too_short"] += 1
            continue
        preds.append(f.joints[:, :horizon])
        trues.append(fut[0])
        valids.append(fut[1])
        obs_all.append(past[0])
        windows += 1
    if not windows:
        raise RecordingError(f"{path}: none of {len(data.forecasts)} forecasts could be matched to recorded "
                             f"skeletons with a full future ({dict(skipped)})")
    # Persons are flattened into the window axis: errors_mm averages over both alike.
    pred = np.concatenate(preds)[:, None]
    true = np.concatenate(trues)[:, None]
    valid = np.concatenate(valids)[:, None]
    obs = np.concatenate(obs_all)[:, None]
    if horizons_s is None:
        horizons_s = [h for h in DEFAULT_HORIZONS_S if int(round(h * fps)) <= horizon] or [horizon / fps]
    idx = horizon_indices(list(horizons_s), fps)
    if max(idx) >= horizon:
        raise ValueError(f"horizon {max(horizons_s)} s is beyond the recorded forecasts' {horizon / fps:.3f} s")
    methods = {}
    for name, p in (("echo", pred), ("zero_velocity", zero_velocity(obs, horizon)),
                    ("constant_velocity", constant_velocity(obs, horizon))):
        errs = errors_mm(p, true, valid)
        methods[name] = {k: _nan_to_none(np.asarray(v)[idx]) for k, v in errs.items()}
    return {
        "fps": fps if fps != int(fps) else int(fps),
        "observe_s": observe_s,
        "horizons_s": [float(h) for h in horizons_s],
        "windows": windows,
        "skipped": int(sum(skipped.values())),
        "methods": methods,
        "recording": {
            "path": str(path),
            "forecasts": len(data.forecasts),
            "skipped": dict(skipped),
            "complete_file": data.report.complete,
            "model_ids": sorted({f.model_id for f in data.forecasts}),
        },
    }


def _nearest_anchor(clips: list[SceneClip], scene: str, t_ns: int) -> tuple[SceneClip, int] | None:
    best = None
    for clip in clips:
        if clip.scene != scene:
            continue
        dt = 1e9 / clip.fps
        i = int(round((t_ns - clip.t0_ns) / dt))
        if 0 <= i < clip.num_frames:
            err = abs(clip.t0_ns + i * dt - t_ns)
            if err <= dt / 2 and (best is None or err < best[0]):
                best = (err, clip, i)
    return None if best is None else (best[1], best[2])
