"""recover: truncated and corrupt files become valid indexed MCAPs; bad input is a clear error."""

from __future__ import annotations

import subprocess
import sys

import pytest
from mcap.reader import make_reader

from echo_model.recording_io import RecordingError, read_all
from protocol.codec import decode_key
from echo_model.recording_recover import recover
from tests.recording_util import REPO, pose, skeleton, write_recording

NS, T0 = "rc", 1_700_000_000_000_000_000


def _recording(tmp_path, n=60):
    items = [skeleton(NS, "s0", p, i, T0, pose(0.01 * i)) for i in range(n) for p in ("p0", "p1")]
    return write_recording(tmp_path / "full.mcap", items, flush_every=10)


def _indexed_seqs(path):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is not None
        return [decode_key(c.topic, m.data).seq for _, c, m in reader.iter_messages()], \
            {m.name: m.metadata for m in reader.iter_metadata()}, reader.get_summary()


@pytest.mark.parametrize("fraction", [0.25, 0.5, 0.8, 0.97])
def test_truncated_file_recovers_every_complete_chunk(tmp_path, fraction):
    full = _recording(tmp_path)
    data = full.read_bytes()
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(data[: int(len(data) * fraction)])
    result = recover(broken, tmp_path / "fixed.mcap")
    seqs, meta, summary = _indexed_seqs(tmp_path / "fixed.mcap")
    assert len(seqs) == result.report.messages > 0 and len(seqs) % 10 == 0  # whole chunks of 10
    assert seqs == _indexed_seqs(full)[0][: len(seqs)]  # a prefix of the original, in order
    assert {s.name for s in summary.schemas.values()} == {"echo_hri.v1.SkeletonFrame"}
    assert meta["echo-hri.recover"]["complete"] == "false" and int(meta["echo-hri.recover"]["messages"]) == len(seqs)
    assert not result.report.complete


def test_complete_file_round_trips_and_corrupt_chunk_is_skipped(tmp_path):
    full = _recording(tmp_path)
    result = recover(full, tmp_path / "same.mcap")
    assert result.report.complete and result.report.messages == 120
    assert _indexed_seqs(tmp_path / "same.mcap")[0] == _indexed_seqs(full)[0]
    # Flip bytes in the middle of the data section: that chunk's CRC fails, the rest survives.
    data = bytearray(full.read_bytes())
    mid = len(data) // 3
    data[mid:mid + 16] = bytes(b ^ 0xFF for b in data[mid:mid + 16])
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(bytes(data))
    _, _, rep = read_all(corrupt)
    assert rep.bad_chunks == 1 and rep.complete and rep.messages == 110  # one chunk of 10 lost, framing intact
    assert "1 corrupt chunk(s) skipped" in rep.summary()
    fixed = recover(corrupt, tmp_path / "fixed.mcap")
    seqs = _indexed_seqs(tmp_path / "fixed.mcap")[0]
    assert len(seqs) == fixed.report.messages == 110
    assert max(seqs) == 59  # chunks after the corrupt one were kept


def test_bad_input_is_a_clear_error_and_the_cli_reports(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(RecordingError, match="junk.mcap"):
        recover(junk, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()
    with pytest.raises(RecordingError, match="refusing to overwrite"):
        recover(junk, junk)
    full = _recording(tmp_path)
    data = full.read_bytes()
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(data[: len(data) // 2])
    cli = [sys.executable, "-c", "from services.cli import main; main()", "recover"]
    proc = subprocess.run(cli + [str(broken), str(tmp_path / "fixed.mcap")], cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "recovered" in proc.stdout and "file ends without a footer" in proc.stdout
    proc = subprocess.run(cli + [str(junk), str(tmp_path / "x.mcap")], cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and "junk.mcap" in proc.stderr
