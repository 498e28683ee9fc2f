"""``echo-hri recordings [DIR|FILE ...]``: what each recording holds and where it has holes.

Per file: start, duration, messages, topics, whether it is complete (a killed recorder leaves
it without a summary: ``echo-hri recover`` indexes it). Per topic: count, rate, sequence
numbers missing between the first and last one seen (lost messages), and receive-time gaps
longer than ``gap_s`` (a stream that stopped). Files are read tolerantly, streaming, so a
broken or huge file is summarised, not loaded.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from echo_model.recording_io import RecordingError, ScanReport, scan
from protocol import keys

DEFAULT_GAP_S = 0.5


@dataclass
class TopicSummary:
    topic: str
    count: int = 0
    first_ns: int = 0
    last_ns: int = 0
    seq_missing: int = 0  # sequence numbers absent between first and last (health events have none)
    gaps: int = 0  # receive-time gaps longer than gap_s
    longest_gap_s: float = 0.0
    _prev_ns: int = field(default=0, repr=False)
    _seqs: set[int] = field(default_factory=set, repr=False)

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if span > 0 and self.count > 1 else 0.0


@dataclass
class FileSummary:
    path: str
    complete: bool
    messages: int
    start_ns: int | None
    duration_s: float
    topics: list[TopicSummary]
    error: str | None = None

    def to_json(self) -> dict:
        out = {k: v for k, v in asdict(self).items() if k != "topics"}
        out["topics"] = [{k: v for k, v in asdict(t).items() if not k.startswith("_")} | {"rate_hz": t.rate_hz}
                         for t in self.topics]
        return out


def summarize(path: str | Path, gap_s: float = DEFAULT_GAP_S) -> FileSummary:
    """One file's summary (RecordingError if it is not MCAP at all)."""
    report = ScanReport(path=str(path))
    topics: dict[str, TopicSummary] = {}
    gap_ns = int(gap_s * 1e9)
    for m in scan(path, report=report):
        t = topics.get(m.topic)
        if t is None:
            t = topics[m.topic] = TopicSummary(m.topic, first_ns=m.log_time_ns)
        t.count += 1
        if t._prev_ns and m.log_time_ns - t._prev_ns > gap_ns:
            t.gaps += 1
            t.longest_gap_s = max(t.longest_gap_s, (m.log_time_ns - t._prev_ns) / 1e9)
        t._prev_ns = max(t._prev_ns, m.log_time_ns)
        t.first_ns, t.last_ns = min(t.first_ns, m.log_time_ns), max(t.last_ns, m.log_time_ns)
        if m.sequence and "/health/" not in m.topic:
            t._seqs.add(m.sequence)
    for t in topics.values():
        if t._seqs:
            t.seq_missing = max(t._seqs) - min(t._seqs) + 1 - len(t._seqs)
        t._seqs = set()
    start, end = report.first_log_time_ns, report.last_log_time_ns
    return FileSummary(str(path), report.complete, report.messages, start,
                       (end - start) / 1e9 if start is not None and end is not None else 0.0,
                       sorted(topics.values(), key=lambda t: t.topic), report.error)


def find_recordings(paths: list[Path]) -> list[Path]:
    """MCAP files named, or inside the named directories (sorted); a missing path is an error."""
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            out += sorted(f for f in p.glob("*.mcap") if f.is_file())
        elif p.is_file():
            out.append(p)
        else:
            raise RecordingError(f"{p}: no such file or directory")
    return out


def format_table(summaries: list[FileSummary], namespace_prefix: bool = True) -> str:
    lines = []
    for s in summaries:
        start = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(s.start_ns / 1e9)) if s.start_ns else "-"
        state = "complete" if s.complete else f"INCOMPLETE ({s.error or 'no summary'}; echo-hri recover indexes it)"
        lines.append(f"{s.path}: {start} UTC, {s.duration_s:.1f} s, {s.messages} messages, {len(s.topics)} topics, "
                     f"{state}")
        lines.append(f"  {'topic':<48} {'count':>7} {'Hz':>7} {'missing':>8} {'gaps':>5} {'longest s':>9}")
        for t in s.topics:
            name = keys.relative(t.topic) if namespace_prefix else t.topic
            lines.append(f"  {name[:48]:<48} {t.count:>7} {t.rate_hz:>7.1f} {t.seq_missing:>8} {t.gaps:>5} "
                         f"{t.longest_gap_s:>9.2f}")
    return "\n".join(lines)
