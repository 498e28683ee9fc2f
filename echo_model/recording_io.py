"""MCAP reading and writing for ECHO-HRI recordings, with no zenoh and no message classes.

Why a module of its own: the recorder (a zenoh service), ``recover``, ``replay`` and the
``mcap:`` data source all need the same two things, a writer whose chunks are bounded in *time*
(so a SIGKILL loses at most one flush interval) and a reader that keeps what is readable from a
truncated or corrupt file instead of failing on it. Both are built on the official ``mcap``
package: the writer is ``mcap.writer.Writer`` plus a periodic ``flush()`` (which finalises the
open chunk and flushes the OS file), the tolerant reader walks ``mcap.stream_reader.StreamReader``
record by record and stops cleanly at the first record it cannot parse or whose CRC fails.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

log = logging.getLogger("echo_model.recording_io")

PROFILE = "echo-hri"
"""MCAP header profile of files this project writes."""

JSON_ENCODING = "json"
_COMPRESSIONS = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD, "none": CompressionType.NONE}
_CHUNK_HEADER = struct.Struct("<BQQQQI")  # opcode, record length, start, end, uncompressed size, crc


class RecordingError(ValueError):
    """A recording cannot be opened or written; the message names the file and the problem."""


class SchemaLike(Protocol):
    """What ``protocol.codec.schema(cls)`` returns (duck-typed so this module needs no protocol)."""

    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class JsonSchema:
    """A JSON-schema channel schema, for streams without a protobuf message (health events)."""

    name: str
    data: bytes
    encoding: str = "jsonschema"


@dataclass(frozen=True)
class RecordedMessage:
    """One message as stored: raw payload plus where and when it was seen."""

    topic: str
    schema_name: str
    message_encoding: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclass
class ScanReport:
    """What a tolerant read found. ``complete`` is True only when the footer was reached."""

    path: str
    messages: int = 0
    complete: bool = False
    error: str | None = None
    error_offset: int | None = None
    file_size: int = 0
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    bad_chunks: int = 0
    orphan_messages: int = 0
    lost_span_ns: tuple[int, int] | None = None  # (start, end) log time of a cut-off chunk, if readable
    per_topic: dict[str, int] = field(default_factory=dict)

    @property
    def unread_bytes(self) -> int:
        return 0 if self.error_offset is None else max(0, self.file_size - self.error_offset)

    def _since_start(self, t_ns: int) -> str:
        """A log time as seconds after the first message (people do not read epoch nanoseconds)."""
        first = self.first_log_time_ns if self.first_log_time_ns is not None else t_ns
        return f"{(t_ns - first) / 1e9:.3f} s"

    def summary(self) -> str:
        """One human line: how much was read and what was lost."""
        if self.complete and not self.bad_chunks:
            return f"{self.path}: complete, {self.messages} messages"
        parts = [f"{self.path}: {self.messages} messages readable"]
        if not self.complete:
            parts.append(f"file ends without a footer ({self.error or 'truncated'}) at byte "
                         f"{self.error_offset} of {self.file_size}, {self.unread_bytes} bytes unreadable")
        if self.bad_chunks:
            parts.append(f"{self.bad_chunks} corrupt chunk(s) skipped")
        if self.orphan_messages:
            parts.append(f"{self.orphan_messages} message(s) on unknown channels dropped")
        if self.lost_span_ns is not None:
            a, b = self.lost_span_ns
            parts.append(f"a cut-off chunk lost the messages from {self._since_start(a)} to {self._since_start(b)} "
                         f"after the first ({(b - a) / 1e6:.1f} ms)")
        elif not self.complete and self.last_log_time_ns is not None:
            parts.append(f"last readable message {self._since_start(self.last_log_time_ns)} after the first; "
                         "lost span unknown")
        return "; ".join(parts)


@dataclass
class RecordingContents:
    """Everything a tolerant read recovered from a file, in file order."""

    header_profile: str = ""
    header_library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)


class RecordingWriter:
    """An MCAP writer whose open chunk is never older than ``chunk_ms``.

    Call :meth:`maybe_flush` regularly (the recorder's writer thread does, even when idle): once
    the oldest unflushed message is ``chunk_ms / 2`` old the chunk is closed and the file flushed
    to the OS, so a crash of this process loses only messages received in the last ``chunk_ms``
    (half the budget is slack for scheduling and for the write itself). A page-cache flush is
    enough for a process crash; ``fsync=True`` also survives a power loss at a cost per flush.
    """

    def __init__(self, path: str | Path, chunk_ms: float = 100.0, compression: str = "lz4",
                 chunk_bytes: int = 4 << 20, fsync: bool = False, library: str = "echo-hri") -> None:
        if compression not in _COMPRESSIONS:
            raise RecordingError(f"compression {compression!r}: expected one of {sorted(_COMPRESSIONS)}")
        if not chunk_ms > 0:
            raise RecordingError(f"chunk_ms must be > 0, got {chunk_ms!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot open for writing: {exc}") from exc
        try:
            self._writer = Writer(self._file, chunk_size=chunk_bytes, compression=_COMPRESSIONS[compression])
        except McapError as exc:
            self._file.close()
            raise RecordingError(f"{self.path}: compression {compression!r} unavailable: {exc}") from exc
        self._writer.start(profile=PROFILE, library=library)
        self._flush_after_ns = int(chunk_ms * 1e6 / 2)
        self._fsync = fsync
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[str, int] = {}
        self._oldest_unflushed_ns: int | None = None
        self.messages = 0
        self.flushes = 0
        self.closed = False

    def channel(self, topic: str, schema: SchemaLike, message_encoding: str = "protobuf",
                metadata: dict[str, str] | None = None) -> int:
        """The channel id for ``topic``, registering it (and its schema, once) on first use."""
        if topic in self._channels:
            return self._channels[topic]
        key = (schema.name, schema.encoding)
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(schema.name, schema.encoding, bytes(schema.data))
        cid = self._writer.register_channel(topic, message_encoding, self._schemas[key], dict(metadata or {}))
        self._channels[topic] = cid
        return cid

    def write(self, channel_id: int, data: bytes, log_time_ns: int, publish_time_ns: int,
              sequence: int = 0, received_monotonic_ns: int | None = None) -> None:
        """Add one message to the open chunk.

        ``received_monotonic_ns``: when the message entered the process (``time.monotonic_ns()``),
        so time spent in a queue counts against the flush deadline; default now.
        """
        self._writer.add_message(channel_id, int(log_time_ns), bytes(data), int(publish_time_ns),
                                 int(sequence) & 0xFFFFFFFF)
        self.messages += 1
        arrived = time.monotonic_ns() if received_monotonic_ns is None else int(received_monotonic_ns)
        if self._oldest_unflushed_ns is None or arrived < self._oldest_unflushed_ns:
            self._oldest_unflushed_ns = arrived

    def seconds_until_flush(self) -> float | None:
        """How long the caller may wait before :meth:`maybe_flush` must run (None: nothing pending)."""
        if self._oldest_unflushed_ns is None:
            return None
        due = self._oldest_unflushed_ns + self._flush_after_ns - time.monotonic_ns()
        return max(0.0, due / 1e9)

    def maybe_flush(self) -> bool:
        """Flush if the oldest unflushed message has reached its deadline; True if it flushed."""
        wait = self.seconds_until_flush()
        if wait is None or wait > 0:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Close the open chunk and push the bytes to the OS (and disk with ``fsync``)."""
        self._writer.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._oldest_unflushed_ns = None
        self.flushes += 1

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int,
                       create_time_ns: int = 0) -> None:
        self._writer.add_attachment(create_time_ns, log_time_ns, name, media_type, data)

    def close(self) -> None:
        """Write the summary (indexes, statistics) and close the file; idempotent."""
        if self.closed:
            return
        self.closed = True
        self._writer.finish()
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._file.close()

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _partial_chunk_span(path: Path, offset: int) -> tuple[int, int] | None:
    """The (start, end) log times in the header of a chunk cut off at ``offset``, if it is one."""
    try:
        with open(path, "rb") as fh:
            fh.seek(offset)
            head = fh.read(_CHUNK_HEADER.size)
    except OSError:
        return None
    if len(head) < _CHUNK_HEADER.size or head[0] != 0x06:  # Opcode.CHUNK
        return None
    _, _, start, end, _, _ = _CHUNK_HEADER.unpack(head)
    if end < start:
        return None
    return start, end


class _Counter:
    """A file wrapper that remembers how many bytes were consumed (the offset of a bad record)."""

    def __init__(self, fh: Any) -> None:
        self._fh = fh
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        data = self._fh.read(n)
        self.pos += len(data)
        return data


MCAP_MAGIC = b"\x89MCAP0\r\n"


def _not_mcap_reason(head: bytes, size: int) -> str:
    """Why a file that should be MCAP is not, in words (never its raw bytes); "" if it may be."""
    if size == 0:
        return "the file is empty"
    if head == MCAP_MAGIC[: len(head)] and len(head) < len(MCAP_MAGIC):
        return f"the file is only {size} bytes, shorter than an MCAP header"
    if head == MCAP_MAGIC:
        return ""
    try:
        text = head.decode("utf-8")
        looks_text = text.isprintable() or all(c.isprintable() or c in "\r\n\t" for c in text)
    except UnicodeDecodeError:
        looks_text = False
    if looks_text:
        return "it is a text file: it does not start with the MCAP magic bytes"
    return "it does not start with the MCAP magic bytes"


def scan(path: str | Path, contents: RecordingContents | None = None,
         report: ScanReport | None = None) -> Iterator[RecordedMessage]:
    """Yield every readable message of an MCAP file in file order, tolerating bad data.

    Raises :class:`RecordingError` only when the file cannot be opened or is not MCAP at all
    (bad magic or no complete header); after that, damage ends the read instead of raising.

    Schemas, channels, metadata and attachments found on the way are collected in ``contents``;
    ``report`` says how far the read got and why it stopped. Chunk CRCs are validated: a chunk
    whose data is corrupt but whose framing is intact is skipped and counted, a record whose
    framing is broken (truncation, garbage) ends the read cleanly.
    """
    path = Path(path)
    contents = contents if contents is not None else RecordingContents()
    report = report if report is not None else ScanReport(path=str(path))
    report.path = str(path)
    try:
        report.file_size = path.stat().st_size
        fh = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open recording: {exc.strerror or exc}") from exc
    not_mcap = _not_mcap_reason(fh.read(len(MCAP_MAGIC)), report.file_size)
    if not_mcap:
        fh.close()
        raise RecordingError(f"{path}: not an MCAP recording ({not_mcap}); check the file name "
                             "(recordings are .mcap files the recorder writes, e.g. under recordings/)")
    fh.seek(0)
    counter = _Counter(fh)
    reader = StreamReader(counter, emit_chunks=True, validate_crcs=False, record_size_limit=1 << 31)
    record_start = 0
    try:
        records = reader.records
        while True:
            record_start = counter.pos
            try:
                record = next(records)
            except StopIteration:
                break
            except EndOfFile:
                report.error = ("truncated: no footer after the last complete record" if counter.pos == record_start
                                else "truncated: file ends inside a record")
                report.error_offset = record_start
                break
            except Exception as exc:  # noqa: BLE001 - any parse failure ends the tolerant read
                if counter.pos >= report.file_size:  # ran off the end: a short read, i.e. truncation
                    report.error = "truncated: file ends inside a record"
                else:
                    report.error = f"unreadable record: {type(exc).__name__}: {exc}"
                report.error_offset = record_start
                break
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as exc:  # noqa: BLE001 - corrupt chunk data, framing intact
                    report.bad_chunks += 1
                    log.warning("%s: skipping corrupt chunk at byte %d: %s", path, record_start, exc)
                    continue
                yield from _handle(inner, contents, report)
            else:
                if isinstance(record, Footer):
                    report.complete = True
                yield from _handle([record], contents, report)
    finally:
        fh.close()
    if report.error is not None and record_start == 0:
        raise RecordingError(f"{path}: not a readable MCAP file ({report.error} before the first record)")
    if report.error is not None and report.error.startswith("truncated") and report.error_offset is not None:
        report.lost_span_ns = _partial_chunk_span(path, report.error_offset)


def _handle(records: list[Any], contents: RecordingContents, report: ScanReport) -> Iterator[RecordedMessage]:
    for record in records:
        if isinstance(record, Message):
            channel = contents.channels.get(record.channel_id)
            if channel is None:
                report.orphan_messages += 1
                continue
            schema = contents.schemas.get(channel.schema_id)
            report.messages += 1
            report.per_topic[channel.topic] = report.per_topic.get(channel.topic, 0) + 1
            if report.first_log_time_ns is None or record.log_time < report.first_log_time_ns:
                report.first_log_time_ns = record.log_time
            if report.last_log_time_ns is None or record.log_time > report.last_log_time_ns:
                report.last_log_time_ns = record.log_time
            yield RecordedMessage(channel.topic, schema.name if schema else "", channel.message_encoding,
                                  record.log_time, record.publish_time, record.sequence, record.data)
        elif isinstance(record, Schema):
            contents.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            contents.channels.setdefault(record.id, record)
        elif isinstance(record, Metadata):
            contents.metadata.append(record)
        elif isinstance(record, Attachment):
            contents.attachments.append(record)
        elif isinstance(record, Header):
            contents.header_profile, contents.header_library = record.profile, record.library
        elif isinstance(record, DataEnd):
            pass


def read_all(path: str | Path) -> tuple[list[RecordedMessage], RecordingContents, ScanReport]:
    """Convenience: the whole tolerant read in memory."""
    contents, report = RecordingContents(), ScanReport(path=str(path))
    messages = list(scan(path, contents, report))
    return messages, contents, report


def metadata_dict(contents: RecordingContents, name: str) -> dict[str, str] | None:
    """The last metadata record called ``name`` (later records supersede earlier ones)."""
    found = None
    for record in contents.metadata:
        if record.name == name:
            found = dict(record.metadata)
    return found


def json_payload(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), sort_keys=True).encode()
