"""``echo-hri replay FILE.mcap``: publish a recording back over zenoh with its original timing.

Why: any service (forecast, retarget, smooth, monitor, another recorder) can then run on
recorded input exactly as it ran live. Messages are sent in file order at
``first_wall + (log_time - first_log_time) / rate``: the receive-time deltas of the recording,
so bursts and gaps are reproduced. Payloads are re-published byte for byte unless
``restamp`` shifts their time fields to now (for stages that judge staleness by stamps).

Selection: by default every protobuf stream except ``stats`` (replayed stats would impersonate
services that are not running) and never the health events (liveliness cannot be replayed as
data). ``topics`` takes key kinds (``skeleton``, ``forecast``, ...) and key-expression globs
(``*`` one chunk, ``**`` any chunks, ``s*`` within a chunk), absolute (``echo/demo/scene/s0/**``)
or relative to the namespace (``scene/*/forecast``).

A truncated recording plays what is readable, then says what was lost. The timing core is
zenoh-free (``play`` takes a publish callable); ``run`` wires it to a zenoh session.
"""

from __future__ import annotations

import fnmatch
from collections import deque
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from echo_model.recording_io import RecordingContents, RecordingError, ScanReport, metadata_dict, scan
from protocol import keys
from protocol.errors import ProtocolError

log = logging.getLogger("echo.replay")

KINDS = ("skeleton", "external", "forecast", "intent", "target", "command", "stats")
DEFAULT_KINDS = ("skeleton", "external", "forecast", "intent", "target", "command")
_TIME_FIELDS = ("capture_time_ns", "input_capture_time_ns", "published_time_ns", "issued_time_ns",
                "start_time_ns", "stamp_ns")


@dataclass
class ReplayOptions:
    rate: float = 1.0
    loop: bool = False
    topics: list[str] | None = None
    namespace: str | None = None
    restamp: bool = False
    max_loops: int | None = None  # with loop: stop after this many passes (None = until stopped)

    def __post_init__(self) -> None:
        if not (isinstance(self.rate, (int, float)) and math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"--rate must be a positive number, got {self.rate!r}")
        if self.namespace is not None:
            from protocol.keys import check_chunk

            check_chunk("namespace", self.namespace)


@dataclass
class ReplayReport:
    """What a replay did: messages per (output) topic, timing error, what the file lacked."""

    path: str
    passes: int = 0
    published: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    lateness_ms: deque = field(default_factory=lambda: deque(maxlen=100_000), repr=False)  # bounded for --loop
    scan: ScanReport | None = None
    stopped: bool = False

    @property
    def total(self) -> int:
        return sum(self.published.values())

    def timing(self) -> dict[str, float]:
        if not self.lateness_ms:
            return {}
        arr = np.asarray(self.lateness_ms)
        return {"p50_ms": float(np.percentile(arr, 50)), "p99_ms": float(np.percentile(arr, 99)),
                "max_ms": float(arr.max())}

    def summary(self) -> str:
        t = self.timing()
        timing = f", send lateness p50 {t['p50_ms']:.2f} ms p99 {t['p99_ms']:.2f} ms" if t else ""
        lines = [f"replayed {self.total} messages on {len(self.published)} topics in {self.passes} pass(es){timing}"]
        if self.skipped:
            lines.append("not replayed: " + ", ".join(f"{k} {v}" for k, v in sorted(self.skipped.items())))
        if self.scan is not None and not self.scan.complete:
            lines.append("recording incomplete: " + self.scan.summary())
        return "\n".join(lines)


# ----------------------------------------------------------------------------- selection


def _chunks_match(pattern: list[str], topic: list[str]) -> bool:
    if not pattern:
        return not topic
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_chunks_match(rest, topic[i:]) for i in range(len(topic) + 1))
    return bool(topic) and fnmatch.fnmatchcase(topic[0], head.replace("$*", "*")) and _chunks_match(rest, topic[1:])


def key_matches(pattern: str, topic: str) -> bool:
    """Zenoh-style key-expression match (``*`` = one chunk, ``**`` = any number of chunks)."""
    return _chunks_match(pattern.strip("/").split("/"), topic.split("/"))


class TopicFilter:
    """Decides which recorded topics a replay publishes (see module docstring)."""

    def __init__(self, topics: list[str] | None) -> None:
        items = [t.strip() for entry in (topics or []) for t in entry.split(",") if t.strip()]
        self.kinds = {t for t in items if t in KINDS}
        self.globs = [t for t in items if t not in KINDS]
        for g in self.globs:
            if "/" not in g and "*" not in g:
                raise ValueError(f"--topics {g!r}: neither a key kind ({', '.join(KINDS)}) nor a key glob")
        self.default = not items

    def __call__(self, topic: str, encoding: str) -> str | None:
        """None if ``topic`` is selected, else the reason it is not."""
        from protocol.keys import parse

        if encoding != "protobuf":
            return "health events" if "/health/" in topic else f"{encoding or 'unknown'} encoding"
        try:
            parsed = parse(topic)
        except ProtocolError:
            return "key outside the contract"
        if self.default:
            return None if parsed.kind in DEFAULT_KINDS else f"{parsed.kind} (not replayed by default)"
        if parsed.kind in self.kinds:
            return None
        rel = topic.split("/", 2)[2] if topic.count("/") >= 2 else topic
        if any(key_matches(g, topic) or key_matches(g, rel) for g in self.globs):
            return None
        return "not selected by --topics"


def remap_namespace(topic: str, namespace: str | None) -> str:
    """``echo/<old>/rest`` → ``echo/<namespace>/rest``."""
    if namespace is None:
        return topic
    try:
        return keys.with_namespace(topic, namespace)
    except ProtocolError as exc:
        raise RecordingError(f"topic {topic!r}: {exc.reason}") from None


def _restamp(topic: str, data: bytes, offset_ns: int) -> bytes:
    from protocol.codec import decode_key, encode

    msg = decode_key(topic, data)
    for name in _TIME_FIELDS:
        value = getattr(msg, name, None)
        if value:
            setattr(msg, name, max(0, int(value) + offset_ns))
    return encode(msg)


# ----------------------------------------------------------------------------- timing core


def play(path: str | Path, options: ReplayOptions, publish: Callable[[str, bytes], None],
         stop: threading.Event | None = None, clock: Callable[[], int] = time.monotonic_ns,
         sleep: Callable[[float], None] = time.sleep, progress=None) -> ReplayReport:
    """Publish the selected messages of ``path`` through ``publish(topic, payload)`` on time.

    ``progress``: an ``echo_model.progress.Progress`` for a bar over the recording's messages.
    """
    from echo_model.progress import QUIET

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    progress = progress or QUIET
    stop = stop or threading.Event()
    chooser = TopicFilter(options.topics)
    report = ReplayReport(str(path))
    base_wall: int | None = None  # monotonic ns that corresponds to base_log
    base_log = 0
    loop_offset = 0  # log-time shift of the current pass (loops continue the timeline)
    wall_offset = 0  # wall-clock shift for restamping
    last_log = None
    while not stop.is_set():
        contents, scan_report = RecordingContents(), ScanReport(path=str(path))
        first_of_pass = None
        total = None
        if progress.enabled:
            from echo_model.viz.timeline import message_count

            total = message_count(path)
        desc = f"replaying {path.name}" + (f" (pass {report.passes + 1})" if options.loop else "")
        for msg in progress(desc, total=total, unit="msg", iterable=scan(path, contents, scan_report)):
            if stop.is_set():
                report.stopped = True
                break
            reason = chooser(msg.topic, msg.message_encoding)
            if reason is not None:
                if report.passes == 0:
                    report.skipped[reason] = report.skipped.get(reason, 0) + 1
                continue
            log_t = msg.log_time_ns + loop_offset
            if first_of_pass is None:
                first_of_pass = msg.log_time_ns
            if base_wall is None:
                base_wall, base_log = clock(), log_t
                wall_offset = time.time_ns() - msg.log_time_ns
            due = base_wall + int((log_t - base_log) / options.rate)
            delay = due - clock()
            if delay > 0:
                _sleep_until(due, clock, sleep, stop)
                if stop.is_set():
                    report.stopped = True
                    break
            report.lateness_ms.append(max(0, clock() - due) / 1e6)
            topic = remap_namespace(msg.topic, options.namespace)
            data = msg.data
            if options.restamp:
                try:
                    data = _restamp(msg.topic, data, wall_offset + loop_offset)
                except ValueError as exc:  # ProtocolError: a payload the codec rejects cannot be restamped
                    reason = f"undecodable, not restamped ({exc.__class__.__name__})"
                    report.skipped[reason] = report.skipped.get(reason, 0) + 1
                    continue
            publish(topic, data)
            report.published[topic] = report.published.get(topic, 0) + 1
            last_log = log_t
        report.passes += 1
        report.scan = scan_report
        if report.passes == 1 and not scan_report.complete:
            log.warning("%s", scan_report.summary())
        if report.stopped or not options.loop or first_of_pass is None:
            break
        if options.max_loops is not None and report.passes >= options.max_loops:
            break
        # Next pass starts one mean message gap after this one ended.
        gap = _typical_gap(contents, scan_report)
        loop_offset = last_log + gap - first_of_pass
    return report


def _typical_gap(contents: RecordingContents, rep: ScanReport) -> int:
    if rep.messages > 1 and rep.first_log_time_ns is not None and rep.last_log_time_ns is not None:
        return max(1, (rep.last_log_time_ns - rep.first_log_time_ns) // (rep.messages - 1))
    return 33_333_333


def _sleep_until(due_ns: int, clock: Callable[[], int], sleep: Callable[[float], None],
                 stop: threading.Event) -> None:
    while not stop.is_set():
        left = (due_ns - clock()) / 1e9
        if left <= 0:
            return
        sleep(min(left, 0.1))


# ----------------------------------------------------------------------------- zenoh wiring


def recorded_namespace(path: str | Path) -> str | None:
    """The namespace the recorder wrote in the file's metadata (None if it has none)."""
    contents = RecordingContents()
    for _ in scan(path, contents):
        break
    info = metadata_dict(contents, "echo-hri.recording")
    return info.get("namespace") if info else None


def recorded_channels(path: str | Path) -> list[tuple[str, str]]:
    """(topic, message encoding) of every channel: from the summary if there is one, else a scan."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
        if summary is not None:
            return [(c.topic, c.message_encoding) for c in summary.channels.values()]
    except Exception:  # no footer / corrupt summary: fall back to the tolerant scan
        pass
    contents = RecordingContents()
    for _ in scan(path, contents):
        pass
    return [(c.topic, c.message_encoding) for c in contents.channels.values()]


def run(path: str | Path, profile: Any, options: ReplayOptions, wait_s: float = 2.0, progress=None) -> ReplayReport:
    """Replay ``path`` on the zenoh network of ``profile`` as service ``replay``.

    Keys go out under ``options.namespace`` or else the profile's namespace: the replay feeds
    the services of that profile, whatever namespace the recording was made in.

    Waits up to ``wait_s`` for subscribers of the selected topics before the first message, so
    the head of the recording is not published into the void.
    """
    import dataclasses

    from services.runtime import Service

    ns = options.namespace or profile.namespace
    options = dataclasses.replace(options, namespace=ns)  # where this profile's services listen
    recorded = recorded_namespace(path)
    if recorded is not None and recorded != ns:
        log.info("remapping the recorded echo/%s/ to echo/%s/", recorded, ns)
    svc = Service("replay", dataclasses.replace(profile, namespace=ns))
    svc.start()
    stop = threading.Event()
    try:
        _await_subscribers(svc, path, options, wait_s)
        pubs: dict[str, Any] = {}

        def publish(topic: str, data: bytes) -> None:
            pub = pubs.get(topic)
            if pub is None:
                pub = pubs[topic] = svc.publisher(topic)
            pub.put(data)
            svc.stats.count(f"published.{topic.rsplit('/', 1)[-1]}")

        def watch() -> None:  # SIGINT/SIGTERM reach the Service; end the replay with it
            while not stop.wait(0.05):
                if svc.stopping:
                    stop.set()

        threading.Thread(target=watch, name="replay-stop", daemon=True).start()
        report = play(path, options, publish, stop=stop, progress=progress)
    finally:
        stop.set()
        svc.close()
    log.debug("%s", report.summary())  # the CLI prints it; logging it too printed it twice
    return report


def _await_subscribers(svc: Any, path: str | Path, options: ReplayOptions, wait_s: float) -> None:
    if wait_s <= 0:
        return
    chooser = TopicFilter(options.topics)
    topics = sorted({remap_namespace(topic, options.namespace) for topic, enc in recorded_channels(path)
                     if chooser(topic, enc) is None})
    if not topics:
        return
    pubs = [svc.publisher(t) for t in topics]
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline and not svc.stopping:
        if all(p.matching_status.matching for p in pubs):
            return
        time.sleep(0.02)
    lonely = [t for t, p in zip(topics, pubs) if not p.matching_status.matching]
    if lonely:
        log.info("no subscriber yet for %d of %d topics (e.g. %s); replaying anyway", len(lonely), len(topics), lonely[0])
