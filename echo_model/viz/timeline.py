"""A recording as time-indexed tracks per scene: what the renderer and the Foxglove export read.

Reads MCAP through ``echo_model.recording_io.scan`` (the official ``mcap`` stream reader, tolerant
of a recording cut short by a crash) and decodes each message by its key with
``protocol.codec.decode_key``. Messages that do not decode are counted per topic and skipped, so
one bad message never hides a whole recording.

Times: skeletons are placed at their capture time, forecasts at the capture time of the input
they used (that is the instant they predict from), intents at their issue time, joint commands
at their stamp and joint targets at their start time.
"""

from __future__ import annotations

import bisect
import logging
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, TypeVar

import numpy as np

from echo_model.progress import QUIET, Progress
from echo_model.recording_io import RecordingError, ScanReport, scan
from protocol import keys
from protocol.codec import MESSAGE_ENCODING, decode_key
from protocol.errors import ProtocolError
from protocol.layouts import get_layout
from protocol.messages import Forecast, Intent, JointCommand, JointState, JointTarget, SkeletonFrame

log = logging.getLogger("echo_model.viz.timeline")

T = TypeVar("T")


class TimelineError(ValueError):
    """A recording has nothing to show, or the asked-for scene is not in it."""


@dataclass
class Track(Generic[T]):
    """Messages sorted by time; `at(t)` is the newest one at or before t."""

    times: list[int] = field(default_factory=list)
    items: list[T] = field(default_factory=list)

    def add(self, t: int, item: T) -> None:
        if self.times and t < self.times[-1]:
            i = bisect.bisect_right(self.times, t)
            self.times.insert(i, t)
            self.items.insert(i, item)
        else:
            self.times.append(t)
            self.items.append(item)

    def at(self, t: int) -> tuple[int, T] | None:
        i = bisect.bisect_right(self.times, t) - 1
        return None if i < 0 else (self.times[i], self.items[i])

    def __len__(self) -> int:
        return len(self.times)


@dataclass
class Pose:
    """One person's intergen22 skeleton at one instant (converted from any layout)."""

    joints: np.ndarray  # (22, 3)
    valid: np.ndarray  # (22,) bool
    seq: int
    source: str = ""  # ingest tags looped playback "<spec>#<clip>": a change is a jump, not motion


def skeleton_to_pose(msg: SkeletonFrame) -> Pose:
    layout = get_layout(msg.layout)
    joints, valid = layout.convert(msg.joints, msg.valid)
    return Pose(joints=joints, valid=valid, seq=msg.seq, source=msg.source)


@dataclass
class SceneTimeline:
    scene: str
    skeletons: dict[str, Track[Pose]] = field(default_factory=lambda: defaultdict(Track))
    forecasts: Track[Forecast] = field(default_factory=Track)
    intents: Track[Intent] = field(default_factory=Track)

    @property
    def persons(self) -> list[str]:
        return sorted(self.skeletons)

    def span_ns(self) -> tuple[int, int] | None:
        times = [t for tr in self.skeletons.values() for t in (tr.times[0], tr.times[-1]) if len(tr)]
        times += [self.forecasts.times[0], self.forecasts.times[-1]] if len(self.forecasts) else []
        return (min(times), max(times)) if times else None


@dataclass
class RobotTimeline:
    robot: str
    commands: Track[JointCommand] = field(default_factory=Track)
    targets: Track[JointTarget] = field(default_factory=Track)
    states: Track[JointState] = field(default_factory=Track)  # measured (sim, ROS 2 bridge)

    def joint_names(self) -> list[str] | None:
        if len(self.commands):
            return list(self.commands.items[-1].joint_names)
        if len(self.targets):
            return list(self.targets.items[-1].joint_names)
        return None

    def positions_at(self, t: int) -> np.ndarray | None:
        """Joint positions the robot had at t: the newest command, else the due target frame."""
        hit = self.commands.at(t)
        if hit is not None:
            return hit[1].positions
        hit = self.targets.at(t)
        if hit is None:
            return None
        target = hit[1]
        k = int((t - target.start_time_ns) * target.fps / 1e9)
        return target.positions[min(max(k, 0), target.positions.shape[0] - 1)]

    def person(self) -> str | None:
        """The person the robot stands in for, as its targets say."""
        return self.targets.items[-1].person if len(self.targets) else None


@dataclass
class Timeline:
    path: str
    scenes: dict[str, SceneTimeline] = field(default_factory=dict)
    robots: dict[str, RobotTimeline] = field(default_factory=dict)
    rejected: Counter = field(default_factory=Counter)  # topic -> messages that did not decode
    ignored: Counter = field(default_factory=Counter)  # topic -> messages of kinds not shown
    report: ScanReport | None = None

    def scene(self, name: str | None) -> SceneTimeline:
        """The named scene, or the only/first one with skeletons when `name` is None."""
        if not self.scenes:
            raise TimelineError(f"{self.path}: no scene (skeleton, forecast or intent) in the recording")
        if name is None:
            with_people = [s for s in sorted(self.scenes) if self.scenes[s].skeletons]
            chosen = (with_people or sorted(self.scenes))[0]
            if len(self.scenes) > 1:
                log.info("%s: %d scenes %s, showing %r (choose with --scene)", self.path, len(self.scenes), sorted(self.scenes), chosen)
            return self.scenes[chosen]
        if name not in self.scenes:
            raise TimelineError(f"{self.path}: scene {name!r} is not in the recording; it has {sorted(self.scenes)}")
        return self.scenes[name]


def message_count(path: str | Path) -> int | None:
    """Messages in a complete recording, from its summary statistics (None when it has none)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
        return int(summary.statistics.message_count) if summary and summary.statistics else None
    except Exception:  # noqa: BLE001 - truncated/odd files have no usable summary: no total, that is all
        return None


def load_timeline(path: str | Path, progress: Progress = QUIET) -> Timeline:
    """Decode every ECHO-HRI message of a recording into per-scene and per-robot tracks."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    tl = Timeline(path=str(path))
    report = ScanReport(path=str(path))
    with progress(f"reading {path.name}", total=message_count(path) if progress.enabled else None, unit="msg") as bar:
        _decode_into(tl, path, report, bar)
    tl.report = report
    if not report.complete:
        log.warning("%s", report.summary())
    return tl


def _decode_into(tl: Timeline, path: Path, report: ScanReport, bar) -> None:
    for rec in scan(path, report=report):
        bar.update()
        if rec.message_encoding != MESSAGE_ENCODING:
            tl.ignored[rec.topic] += 1
            continue
        try:
            kind = keys.parse(rec.topic).kind
            msg = decode_key(rec.topic, rec.data)
        except ProtocolError as exc:
            if not tl.rejected[rec.topic]:
                log.warning("%s: %s: message does not decode (%s); skipping such messages", path, rec.topic, exc)
            tl.rejected[rec.topic] += 1
            continue
        if isinstance(msg, SkeletonFrame) and kind == "skeleton":
            st = tl.scenes.setdefault(msg.scene, SceneTimeline(msg.scene))
            st.skeletons[msg.person].add(msg.capture_time_ns, skeleton_to_pose(msg))
        elif isinstance(msg, Forecast):
            st = tl.scenes.setdefault(msg.scene, SceneTimeline(msg.scene))
            st.forecasts.add(msg.input_capture_time_ns, msg)
        elif isinstance(msg, Intent):
            st = tl.scenes.setdefault(msg.scene, SceneTimeline(msg.scene))
            st.intents.add(msg.issued_time_ns, msg)
        elif isinstance(msg, JointCommand):
            tl.robots.setdefault(msg.robot, RobotTimeline(msg.robot)).commands.add(msg.stamp_ns, msg)
        elif isinstance(msg, JointTarget):
            tl.robots.setdefault(msg.robot, RobotTimeline(msg.robot)).targets.add(msg.start_time_ns, msg)
        elif isinstance(msg, JointState):
            tl.robots.setdefault(msg.robot, RobotTimeline(msg.robot)).states.add(msg.stamp_ns, msg)
        else:
            tl.ignored[rec.topic] += 1
