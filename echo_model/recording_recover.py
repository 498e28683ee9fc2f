"""``echo-hri recover BROKEN.mcap FIXED.mcap``: salvage a truncated or corrupt recording.

Why here and in Python: a recorder killed mid-run leaves a file with no summary (indexes,
statistics, footer); indexed readers refuse it and the official ``mcap recover`` CLI is a Go
binary that is not installable from a Python registry. This rewrites every readable record
(schemas, channels, messages, metadata, attachments, in file order) through the official
writer into a valid, indexed file and says what was lost. No zenoh: it is a file-to-file tool.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from echo_model.recording_io import PROFILE, RecordingContents, RecordingError, ScanReport, scan

log = logging.getLogger("echo_model.recording_recover")

RECOVER_METADATA = "echo-hri.recover"


@dataclass
class RecoverResult:
    """Outcome of one recovery; ``report`` is the tolerant read of the source."""

    src: str
    dst: str
    report: ScanReport
    channels: int
    schemas: int
    metadata: int

    def summary(self) -> str:
        rep = self.report
        span = ""
        if rep.first_log_time_ns is not None and rep.last_log_time_ns is not None:
            span = f" spanning {(rep.last_log_time_ns - rep.first_log_time_ns) / 1e9:.3f} s"
        return (f"recovered {rep.messages} messages on {self.channels} channels{span} "
                f"into {self.dst}\n{rep.summary()}")


def recover(src: str | Path, dst: str | Path, progress=None) -> RecoverResult:
    """Rewrite everything readable in ``src`` into a valid indexed MCAP at ``dst``.

    Raises RecordingError when ``src`` is not an MCAP file at all or ``dst`` is ``src``.
    ``progress``: an ``echo_model.progress.Progress`` for a bar over the messages read.
    """
    from echo_model.progress import QUIET

    progress = progress or QUIET
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise RecordingError(f"{dst}: refusing to overwrite the file being recovered")
    contents, report = RecordingContents(), ScanReport(path=str(src))
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".partial")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    topic_ids: dict[str, int] = {}
    try:
        with open(tmp, "wb") as fh:
            writer = Writer(fh, compression=CompressionType.LZ4)
            started = False
            for msg in progress(f"recovering {src.name}", unit="msg", iterable=scan(src, contents, report)):
                if not started:
                    writer.start(profile=contents.header_profile or PROFILE,
                                 library=contents.header_library or "echo-hri recover")
                    started = True
                cid = topic_ids.get(msg.topic)
                if cid is None:
                    cid = topic_ids[msg.topic] = _channel_for(writer, contents, msg.topic, schema_ids, channel_ids)
                writer.add_message(cid, msg.log_time_ns, msg.data, msg.publish_time_ns, msg.sequence)
            if not started:
                writer.start(profile=contents.header_profile or PROFILE, library="echo-hri recover")
            # Channels with no readable message still carry meaning (what was subscribed).
            for old_id in sorted(contents.channels):
                if old_id not in channel_ids:
                    _register(writer, contents, old_id, schema_ids, channel_ids)
            for record in contents.metadata:
                writer.add_metadata(record.name, dict(record.metadata))
            for att in contents.attachments:
                writer.add_attachment(att.create_time, att.log_time, att.name, att.media_type, att.data)
            writer.add_metadata(RECOVER_METADATA, {
                "source": str(src),
                "complete": str(report.complete).lower(),
                "messages": str(report.messages),
                "error": report.error or "",
                "unread_bytes": str(report.unread_bytes),
                "bad_chunks": str(report.bad_chunks),
                "lost_span_ns": "" if report.lost_span_ns is None else f"{report.lost_span_ns[0]}..{report.lost_span_ns[1]}",
            })
            writer.finish()
        tmp.replace(dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    result = RecoverResult(str(src), str(dst), report, len(channel_ids), len(schema_ids), len(contents.metadata))
    log.debug("%s", result.summary())  # the caller (the CLI) prints it; logging it too printed it twice
    return result


def _register(writer: Writer, contents: RecordingContents, old_id: int,
              schema_ids: dict[int, int], channel_ids: dict[int, int]) -> int:
    channel = contents.channels[old_id]
    new_schema = 0
    if channel.schema_id:
        if channel.schema_id not in schema_ids:
            schema = contents.schemas.get(channel.schema_id)
            if schema is not None:
                schema_ids[channel.schema_id] = writer.register_schema(schema.name, schema.encoding, schema.data)
        new_schema = schema_ids.get(channel.schema_id, 0)
    channel_ids[old_id] = writer.register_channel(channel.topic, channel.message_encoding, new_schema,
                                                  dict(channel.metadata))
    return channel_ids[old_id]


def _channel_for(writer: Writer, contents: RecordingContents, topic: str,
                 schema_ids: dict[int, int], channel_ids: dict[int, int]) -> int:
    # scan() only yields messages whose channel it has seen; find it by topic (one channel per topic).
    for old_id, channel in contents.channels.items():
        if channel.topic == topic:
            if old_id in channel_ids:
                return channel_ids[old_id]
            return _register(writer, contents, old_id, schema_ids, channel_ids)
    raise RecordingError(f"internal: message on topic {topic!r} without a channel")
