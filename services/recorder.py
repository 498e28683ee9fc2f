"""The recorder service: every stream of a namespace into one MCAP file.

Why it is built this way:

* zenoh's callback thread only stamps the receive time and enqueues the raw payload (a queue
  bounded in messages and bytes; a full queue drops and counts, never blocks the network);
* one writer thread decodes each payload with ``protocol.codec`` (undecodable → dropped and
  counted, so a file only holds messages its schemas describe), writes it on the channel of its
  key, and closes a chunk whenever the oldest unflushed message is half of ``chunk_ms`` old, so a
  SIGKILL loses at most ``chunk_ms`` of data (``echo-hri recover`` rebuilds the index);
* ``log_time`` is the receive time, ``publish_time`` the message's own stamp (capture time for
  skeletons, publish time for forecasts, ...), ``sequence`` its seq number;
* liveliness tokens (``health/<service>``) are recorded as JSON events, so a file shows when
  each service came and went;
* per-topic counts (received / written / dropped and why) go to the file's metadata at close
  and, aggregated by kind, to this service's stats every second; per-topic state is bounded
  (``max_topics``: later topics are counted together under ``(other topics)`` and not written);
* it never stops silently: a write error (disk full, ...) drops the health token and exits
  non-zero so the launcher restarts it into a new file; at start it waits (without a health
  token, logging why) until ``min_free_bytes`` are free; ``max_bytes``/``max_duration_s`` rotate
  to a new file;
* a chunk never spans more than ``chunk_ms / 2`` of receive time, however far behind the writer
  is (it is closed before a message that would stretch it);
* a (re)started recorder asks the publishers' caches (zenoh advanced pub/sub, profile key
  ``zenoh.publisher_cache``) for the last ``history_s``, so a restart gap is filled in the new file.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
import shutil
import socket
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

from echo_model.recording_io import JSON_ENCODING, JsonSchema, RecordingError, RecordingWriter, json_payload
from protocol import keys

log = logging.getLogger("echo.recorder")

DEFAULT_QUEUE_SIZE = 20_000
DEFAULT_QUEUE_BYTES = 256 << 20  # a burst of huge (garbage) payloads must not exhaust memory
MAX_STATS_TOPICS = 80
DEFAULT_MAX_TOPICS = 2_000
OTHER_TOPICS = "(other topics)"
TOPICS_METADATA = "echo-hri.topics"
RECORDING_METADATA = "echo-hri.recording"
HEALTH_SCHEMA = JsonSchema(
    name="echo_hri.v1.HealthEvent",
    data=json.dumps({
        "type": "object",
        "title": "liveliness of one service (health/<service> token appeared or vanished)",
        "properties": {"service": {"type": "string"}, "alive": {"type": "boolean"},
                       "time_ns": {"type": "integer"}},
    }).encode(),
)
_STOP = object()


@dataclass
class TopicCounts:
    """Accounting of one topic; ``received == written + dropped_*`` once the queue is drained."""

    received: int = 0
    written: int = 0
    dropped_undecodable: int = 0
    dropped_queue_full: int = 0
    dropped_unknown_key: int = 0
    dropped_topic_limit: int = 0
    bytes: int = 0

    @property
    def dropped(self) -> int:
        return self.dropped_undecodable + self.dropped_queue_full + self.dropped_unknown_key + self.dropped_topic_limit


def output_path(template: str, namespace: str, service: str = "recorder", now: float | None = None) -> Path:
    """Expand ``recorder.out``: ``{namespace}``, ``{time}`` (UTC, sortable), ``{service}``, ``{pid}``."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(time.time() if now is None else now))
    try:
        return Path(template.format(namespace=namespace, time=stamp, service=service, pid=os.getpid()))
    except (KeyError, IndexError, ValueError) as exc:
        raise RecordingError(f"recorder.out {template!r}: unknown placeholder {exc}; "
                             "use {namespace}, {time}, {service}, {pid}") from None


def unique_path(path: Path) -> Path:
    """``path``, or ``<stem>.partN<suffix>`` if it exists: a recorder restarted by the launcher
    (same second, or a fixed ``out``) must never truncate the file its crashed run left behind."""
    if not path.exists():
        return path
    for n in range(1, 10_000):
        candidate = path.with_name(f"{path.stem}.part{n}{path.suffix}")
        if not candidate.exists():
            return candidate
    raise RecordingError(f"{path}: 10000 parts already exist")


def _stamp(msg: Any) -> int:
    """The message's own time: what MCAP calls publish_time."""
    for name in ("capture_time_ns", "published_time_ns", "issued_time_ns", "stamp_ns", "start_time_ns",
                 "input_capture_time_ns"):
        value = getattr(msg, name, 0)
        if value:
            return int(value)
    return 0


class Recorder:
    """Queue + writer thread around a :class:`RecordingWriter`; zenoh-agnostic (feed it samples).

    ``offer(key, payload, receive_ns)`` is what a zenoh callback calls; ``stats`` (a
    ``services.runtime.StatsCollector`` or None) receives ``received.<kind>`` etc.
    """

    def __init__(self, path: str | Path, namespace: str, chunk_ms: float = 100.0, compression: str = "lz4",
                 queue_size: int = DEFAULT_QUEUE_SIZE, stats: Any = None, info: dict[str, str] | None = None,
                 max_queue_bytes: int = DEFAULT_QUEUE_BYTES, max_topics: int = DEFAULT_MAX_TOPICS,
                 max_bytes: int | None = None, max_duration_s: float | None = None,
                 next_path: Callable[[], Path] | None = None) -> None:
        if compression == "zstd":
            try:
                import zstandard  # noqa: F401
            except ImportError:
                log.warning("recorder.compression 'zstd' needs the zstandard package, not installed: using lz4")
                compression = "lz4"
        self.path = Path(path)
        self.namespace = namespace
        self.max_topics = max_topics
        self.max_bytes = max_bytes
        self.max_duration_s = max_duration_s
        self._next_path = next_path or (lambda: unique_path(self.path))
        self.files: list[Path] = []
        self.chunk_ms = chunk_ms
        self.compression = compression
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self.max_queue_bytes = max_queue_bytes
        self._queued_bytes = 0
        self._stats = stats
        self._lock = threading.Lock()
        self.counts: dict[str, TopicCounts] = {}
        self._stats_topics: set[str] = set()
        self._stats_overflow: set[str] = set()
        self._thread = threading.Thread(target=self._loop, name="recorder-writer", daemon=True)
        self._closed = False
        self.started_ns = time.time_ns()
        self.info = {
            "namespace": namespace, "started_ns": str(self.started_ns), "chunk_ms": str(chunk_ms),
            "compression": compression, "host": socket.gethostname(), "pid": str(os.getpid()),
            **(info or {}),
        }
        self.error: BaseException | None = None
        self.failed = threading.Event()  # set when the writer thread died (the service then exits non-zero)
        self._channels: dict[str, int] = {}
        self._open(self.path)

    def _open(self, path: Path) -> None:
        """Start a file; its metadata is written first, so even a recovered file says what it is."""
        self.path = path
        self.writer = RecordingWriter(path, chunk_ms=self.chunk_ms, compression=self.compression)
        self.files.append(path)
        self._channels = {}
        self._file_started = time.monotonic()
        self._file_bytes = 0
        self._chunk_span: tuple[int, int] | None = None  # (min, max) receive time in the open chunk
        self.writer.add_metadata(RECORDING_METADATA, {**self.info, "file_index": str(len(self.files) - 1)})
        self.writer.flush()

    # -- producer side (any thread) ---------------------------------------------------------

    def _count(self, topic: str, field_name: str, kind: str, n: int = 1) -> None:
        with self._lock:
            c = self.counts.get(topic)
            if c is None:
                if len(self.counts) >= self.max_topics:  # junk keys must not grow memory
                    topic = OTHER_TOPICS
                    c = self.counts.get(topic)
                if c is None:
                    c = self.counts[topic] = TopicCounts()
            setattr(c, field_name, getattr(c, field_name) + n)
            if self._stats is not None:
                self._stats.count(f"{field_name}.{kind}", n)
                if field_name == "received" or field_name.startswith("dropped"):
                    self._topic_stat(topic, "received" if field_name == "received" else "dropped", n)

    def _topic_stat(self, topic: str, what: str, n: int) -> None:
        """Per-topic counters in the stats message, for the first MAX_STATS_TOPICS topics (lock held).

        ServiceStats caps a map at 256 entries; past the cap a topic is only in the per-kind
        counters and in the file's metadata (``topics_not_in_stats`` says how many).
        """
        if topic not in self._stats_topics:
            if len(self._stats_topics) >= MAX_STATS_TOPICS:
                if topic not in self._stats_overflow:
                    self._stats_overflow.add(topic)
                    self._stats.count("topics_not_in_stats")
                return
            self._stats_topics.add(topic)
        self._stats.count(f"topic:{keys.relative(topic, self.namespace)}:{what}"[:128], n)

    def _tracked(self, topic: str) -> bool:
        """Whether ``topic`` has its own state (the first ``max_topics`` topics seen)."""
        with self._lock:
            return topic in self.counts and topic != OTHER_TOPICS

    def offer(self, key: str, payload: bytes, receive_ns: int | None = None) -> bool:
        """Enqueue one sample; False (and counted) when the queue is full. Never blocks."""
        receive_ns = time.time_ns() if receive_ns is None else receive_ns
        kind = _kind_or_unknown(key)
        self._count(key, "received", kind)
        with self._lock:
            fits = self._queued_bytes + len(payload) <= self.max_queue_bytes
            if fits:
                self._queued_bytes += len(payload)
        if fits:
            try:
                self._queue.put_nowait((key, payload, receive_ns, None, time.monotonic_ns()))
                return True
            except queue.Full:
                with self._lock:
                    self._queued_bytes -= len(payload)
        self._count(key, "dropped_queue_full", kind)
        return False

    def offer_health(self, service_key: str, alive: bool, receive_ns: int | None = None) -> None:
        receive_ns = time.time_ns() if receive_ns is None else receive_ns
        self._count(service_key, "received", "health")
        try:
            self._queue.put_nowait((service_key, None, receive_ns, alive, time.monotonic_ns()))
        except queue.Full:
            self._count(service_key, "dropped_queue_full", "health")

    # -- zenoh adapters ----------------------------------------------------------------------

    def on_sample(self, sample: Any) -> None:
        """zenoh subscriber callback: stamp, copy bytes, enqueue."""
        self.offer(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())

    # -- writer thread -----------------------------------------------------------------------

    def start(self) -> "Recorder":
        self._thread.start()
        return self

    def _loop(self) -> None:
        from protocol.codec import MESSAGE_ENCODING, MESSAGE_FOR_KIND, decode, schema
        from protocol.errors import ProtocolError
        from protocol.keys import parse

        try:
            while True:
                wait = self.writer.seconds_until_flush()
                try:
                    item = self._queue.get(timeout=0.5 if wait is None else max(wait, 0.0005))
                except queue.Empty:
                    self._maybe_flush()
                    self._maybe_rotate()
                    continue
                if item is _STOP:
                    break
                key, payload, receive_ns, alive, arrived = item
                if payload is not None:
                    with self._lock:
                        self._queued_bytes -= len(payload)
                if payload is None:  # health event
                    cid = self._channels.get(key)
                    if cid is None:
                        cid = self._channels[key] = self.writer.channel(key, HEALTH_SCHEMA, JSON_ENCODING)
                    service = key.rsplit("/", 1)[-1]
                    data = json_payload({"service": service, "alive": bool(alive), "time_ns": receive_ns})
                    self._write(cid, data, receive_ns, receive_ns, 0, arrived)
                    self._count(key, "written", "health")
                    self._count(key, "bytes", "health", len(data))
                    continue
                try:
                    kind = parse(key).kind
                    cls = MESSAGE_FOR_KIND[kind]
                except (ProtocolError, KeyError):
                    self._count(key, "dropped_unknown_key", "unknown")
                    continue
                try:
                    msg = decode(cls, payload)
                except ProtocolError as exc:
                    self._count(key, "dropped_undecodable", kind)
                    if self.counts[key].dropped_undecodable == 1:
                        log.warning("undecodable %s on %s: %s (further ones on this topic counted)", kind, key, exc)
                    continue
                cid = self._channels.get(key)
                if cid is None:
                    if not self._tracked(key):  # past max_topics: counted, not given a channel
                        self._count(key, "dropped_topic_limit", kind)
                        continue
                    cid = self._channels[key] = self.writer.channel(key, schema(cls), MESSAGE_ENCODING)
                self._write(cid, payload, receive_ns, _stamp(msg) or receive_ns, getattr(msg, "seq", 0), arrived)
                self._count(key, "written", kind)
                self._count(key, "bytes", kind, len(payload))
        except BaseException as exc:  # disk full, ...: the service sees ``failed`` and exits non-zero
            self.error = exc
            log.error("recorder cannot write %s: %s: stopping (the launcher restarts it into a new file)",
                      self.path, exc)
            self.failed.set()

    def _write(self, cid: int, data: bytes, receive_ns: int, publish_ns: int, seq: int, arrived: int) -> None:
        """One message; the open chunk is closed first if this message would stretch it past
        ``chunk_ms / 2`` of receive time (a writer that fell behind must not build long chunks)."""
        span = self._chunk_span
        if span is not None:
            lo, hi = min(span[0], receive_ns), max(span[1], receive_ns)
            if hi - lo > self.chunk_ms * 1e6 / 2:
                self.writer.flush()
                span = None
        self._chunk_span = (receive_ns, receive_ns) if span is None else (min(span[0], receive_ns),
                                                                           max(span[1], receive_ns))
        self.writer.write(cid, data, receive_ns, publish_ns, seq, arrived)
        self._file_bytes += len(data)
        self._maybe_flush()
        self._maybe_rotate()

    def _maybe_flush(self) -> None:
        if self.writer.maybe_flush():
            self._chunk_span = None

    def _maybe_rotate(self) -> None:
        too_big = self.max_bytes is not None and self._file_bytes >= self.max_bytes
        too_long = self.max_duration_s is not None and time.monotonic() - self._file_started >= self.max_duration_s
        if not (too_big or too_long):
            return
        old = self.path
        self._finish_file()
        self._open(self._next_path())
        log.info("rotated %s -> %s (%s)", old, self.path, "max_bytes" if too_big else "max_duration_s")
        if self._stats is not None:
            self._stats.count("rotations")

    def _finish_file(self) -> None:
        counts = self.snapshot()
        self.writer.add_metadata(TOPICS_METADATA, {t: json.dumps(asdict(c), sort_keys=True)
                                                   for t, c in sorted(counts.items())})
        self.writer.add_metadata(RECORDING_METADATA + ".end", {
            "stopped_ns": str(time.time_ns()),
            "messages": str(self.writer.messages),
            "dropped": str(sum(c.dropped for c in counts.values())),
        })
        self.writer.close()

    # -- shutdown ----------------------------------------------------------------------------

    def snapshot(self) -> dict[str, TopicCounts]:
        with self._lock:
            return {k: TopicCounts(**asdict(v)) for k, v in self.counts.items()}

    def close(self, timeout_s: float = 10.0) -> dict[str, TopicCounts]:
        """Drain the queue, write the per-topic metadata and the summary; returns the counts."""
        if self._closed:
            return self.snapshot()
        self._closed = True
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join(timeout=timeout_s)
            if self._thread.is_alive():
                log.error("writer thread did not finish within %.1f s; file left without summary", timeout_s)
                return self.snapshot()
        counts = self.snapshot()
        if self.error is None:
            self._finish_file()
        total = sum(c.written for c in counts.values())
        dropped = sum(c.dropped for c in counts.values())
        log.info("wrote %d messages on %d topics to %s (%d dropped)", total, len(counts), self.path, dropped)
        return counts


def _kind_or_unknown(key: str) -> str:
    from protocol.errors import ProtocolError
    from protocol.keys import parse

    try:
        return parse(key).kind
    except ProtocolError:
        return "unknown"


def run(profile: Any, name: str = "recorder", duration_s: float | None = None, out: str | None = None) -> Path:
    """Run the recorder service of ``profile`` until a signal (or ``duration_s``); returns the file."""
    from services.runtime import Service

    cfg = profile.services.get(name)
    template = out or (cfg.out if cfg is not None else "recordings/{namespace}-{time}.mcap")
    chunk_ms = float(getattr(cfg, "chunk_ms", 100.0))
    compression = str(getattr(cfg, "compression", "lz4"))
    queue_size = int(getattr(cfg, "queue_size", DEFAULT_QUEUE_SIZE))
    if compression not in ("lz4", "zstd", "none") or queue_size < 1:
        from services.profile import ProfileError

        if queue_size < 1:
            raise ProfileError(profile.path, f"services.{name}.queue_size", f"an integer >= 1, got {queue_size}")
        raise ProfileError(profile.path, f"services.{name}.compression", f"lz4, zstd or none, got {compression!r}")
    def next_path() -> Path:
        return unique_path(output_path(template, profile.namespace, name))

    path = next_path()
    min_free = int(getattr(cfg, "min_free_bytes", 0))
    if not wait_for_space(path.parent, min_free, duration_s):
        return path
    svc = Service(name, profile)
    svc.start()
    recorder: Recorder | None = None
    history: Any = None
    try:
        recorder = Recorder(path, profile.namespace, chunk_ms, compression, queue_size, stats=svc.stats,
                            info={"profile": str(profile.path), "service": name},
                            max_topics=int(getattr(cfg, "max_topics", DEFAULT_MAX_TOPICS)),
                            max_bytes=getattr(cfg, "max_bytes", None), max_duration_s=getattr(cfg, "max_duration_s", None),
                            next_path=next_path)
        recorder.start()
        history = subscribe_with_history(svc.session, keys.everything(profile.namespace), recorder.on_sample,
                                         float(getattr(cfg, "history_s", 0.0)))
        svc.watch_health(lambda key, alive: recorder.offer_health(key, alive, time.time_ns()))
        log.info("recording echo/%s/** to %s (chunk %.0f ms, %s)", profile.namespace, path, chunk_ms,
                 recorder.compression)
        svc.every(0.1, lambda: recorder.failed.is_set() and svc.stop())
        svc.run(duration_s)
    finally:
        if history is not None:
            try:
                history.undeclare()
            except Exception:  # the session may already be gone
                pass
        svc.close()  # the health token goes first: nobody takes a failed recorder for a working one
        if recorder is not None:
            recorder.close()
    if recorder is not None and recorder.error is not None:
        raise RecordingError(f"recorder: cannot write {recorder.path}: {recorder.error}")
    return path


def free_bytes(directory: Path) -> int:
    """Free bytes on the file system of ``directory`` (its nearest existing parent)."""
    d = Path(directory).resolve()
    while not d.exists() and d != d.parent:
        d = d.parent
    return shutil.disk_usage(d).free


def wait_for_space(directory: Path, min_free: int, duration_s: float | None = None) -> bool:
    """Block (no health token yet, one log line) until ``min_free`` bytes are free; False if
    ``duration_s`` ran out first. Why wait, not exit: a restart loop would not free the disk, and
    the launcher must not give up the rest of the pipeline because recordings cannot be written."""
    deadline = None if duration_s is None else time.monotonic() + duration_s
    logged = False
    while True:
        free = free_bytes(directory)
        if free >= min_free:
            if logged:
                log.info("%s: %d bytes free: recording", directory, free)
            return True
        if not logged:
            log.error("%s: only %d bytes free, need recorder.min_free_bytes = %d: waiting for space (not recording)",
                      directory, free, min_free)
            logged = True
        if deadline is not None and time.monotonic() >= deadline:
            return False
        time.sleep(0.5)


def subscribe_with_history(session: Any, key: str, callback: Callable[[Any], None], history_s: float) -> Any:
    """A subscriber that, with ``history_s > 0``, also fetches what the publishers' caches hold
    of the last ``history_s`` (zenoh advanced pub/sub; late-joining publishers included)."""
    if history_s <= 0:
        return session.declare_subscriber(key, callback)
    import zenoh.ext as zext

    return zext.declare_advanced_subscriber(
        session, key, callback, history=zext.HistoryConfig(detect_late_publishers=True, max_age=history_s))


def main(argv: list[str] | None = None) -> int:
    """``python -m services.recorder --profile P [--set k=v] [--duration S] [--out F]``."""
    from services.profile import load_profile
    from services.runtime import configure_logging

    ap = argparse.ArgumentParser(prog="services.recorder", description=__doc__.splitlines()[0])
    ap.add_argument("--profile", required=True)
    ap.add_argument("--set", action="append", default=[], dest="overrides")
    ap.add_argument("--name", default="recorder")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    configure_logging(args.name)
    run(load_profile(args.profile, args.overrides), args.name, args.duration, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
