"""``echo-hri recordings``: duration, topics, counts, missing sequence numbers and gaps per file."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from helpers import cli_command
from protocol.codec import encode
from services.recorder import Recorder
from tests.recording_util import pose, skeleton

T0 = 1_700_000_000 * 10**9


def _record(path: Path, seqs: list[int], gap_after: int | None = None) -> None:
    rec = Recorder(path, "r", chunk_ms=100)
    rec.start()
    for i, seq in enumerate(seqs):
        t = T0 + i * 33_333_333 + (2 * 10**9 if gap_after is not None and i > gap_after else 0)
        topic, msg, _ = skeleton("r", "s0", "p0", seq, T0, pose(0.0))
        rec.offer(topic, encode(msg), t)
    rec.close()


def test_recordings_lists_counts_missing_and_gaps(tmp_path: Path) -> None:
    seqs = [s for s in range(1, 61) if s not in (10, 11, 12)]  # 3 lost messages
    _record(tmp_path / "a.mcap", seqs, gap_after=30)  # and a 2 s hole in the stream
    _record(tmp_path / "b.mcap", list(range(1, 31)))
    broken = tmp_path / "c.mcap"
    broken.write_bytes((tmp_path / "b.mcap").read_bytes()[:-200])  # a recorder killed before its summary
    out = tmp_path / "s.json"
    res = subprocess.run(cli_command("recordings", str(tmp_path), "--json", str(out)), capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    by_name = {Path(s["path"]).name: s for s in json.loads(out.read_text())}
    a = by_name["a.mcap"]["topics"][0]
    assert (a["count"], a["seq_missing"], a["gaps"]) == (57, 3, 1) and 2.0 < a["longest_gap_s"] < 2.1
    assert by_name["a.mcap"]["complete"] and not by_name["c.mcap"]["complete"]
    assert by_name["b.mcap"]["topics"][0]["seq_missing"] == 0 and 0.9 < by_name["b.mcap"]["duration_s"] < 1.0
    assert "INCOMPLETE" in res.stdout and "scene/s0/human/p0/skeleton" in res.stdout
    missing = subprocess.run(cli_command("recordings", str(tmp_path / "nope")), capture_output=True, text=True)
    assert missing.returncode == 2 and "nope: no such file or directory" in missing.stderr
