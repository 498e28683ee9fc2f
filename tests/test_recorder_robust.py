"""A recorder that never stops silently (issue 14, findings 4-6).

* a write error (a full tmpfs; a file-size limit) makes the recorder exit non-zero, and under
  ``launch`` it is restarted into a new file once there is space again;
* rotation by ``max_bytes`` / ``max_duration_s``;
* bounded memory under 100k junk keys (RSS growth < 20 MB);
* a chunk never spans more than ``chunk_ms / 2`` of receive time even when the writer is behind;
* with publisher caches, a SIGKILLed recorder under ``launch`` loses 0 skeletons.
"""

from __future__ import annotations

import io
import os
import resource
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import cli_command, free_port, wait_until, write_profile
from protocol.codec import encode
from services.recorder import OTHER_TOPICS, Recorder
from tests.recording_util import pose, skeleton


def _chunk_spans_ms(path: Path) -> list[float]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return [(c.message_end_time - c.message_start_time) / 1e6 for c in summary.chunk_indexes]


def test_chunks_never_span_more_than_half_chunk_ms_when_the_writer_is_behind(tmp_path: Path) -> None:
    """2 s of 1 kHz messages queued before the writer runs (a writer that fell far behind)."""
    rec = Recorder(tmp_path / "c.mcap", "c", chunk_ms=100, queue_size=5000)
    t0 = time.time_ns()
    for i in range(2000):
        topic, msg, _ = skeleton("c", "s0", "p0", i, t0 + i * 1_000_000, pose(0.0))
        assert rec.offer(topic, encode(msg), t0 + i * 1_000_000)
    rec.start()
    counts = rec.close()
    assert sum(c.written for c in counts.values()) == 2000
    spans = _chunk_spans_ms(tmp_path / "c.mcap")
    assert len(spans) >= 20 and max(spans) <= 50.0, max(spans)


def test_a_late_stamped_message_does_not_stretch_a_chunk(tmp_path: Path) -> None:
    """Under load a zenoh callback thread can stamp a sample, lose the CPU, and enqueue it 120 ms
    later, among samples stamped since: its chunk must still span <= chunk_ms / 2 of log time
    (before: every such chunk spanned 120 ms, beyond the 100 ms loss budget)."""
    rec = Recorder(tmp_path / "l.mcap", "l", chunk_ms=100)
    rec.start()
    for i in range(600):
        now = time.time_ns()
        late = i % 50 == 25
        topic, msg, _ = skeleton("l", "s0", "p0", i, now, pose(0.0))
        rec.offer(topic, encode(msg), now - 120_000_000 if late else now)
    rec.close()
    spans = _chunk_spans_ms(tmp_path / "l.mcap")
    assert max(spans) <= 50.0, max(spans)


def test_rotation_by_size_and_by_duration(tmp_path: Path) -> None:
    from echo_model.recording_io import read_all

    names = iter(range(100))
    rec = Recorder(tmp_path / "r0.mcap", "r", max_bytes=20_000, next_path=lambda: tmp_path / f"r{next(names) + 1}.mcap")
    rec.start()
    t0 = time.time_ns()
    for i in range(300):
        topic, msg, _ = skeleton("r", "s0", "p0", i, t0 + i, pose(0.0))
        rec.offer(topic, encode(msg), t0 + i)
    rec.close()
    files = sorted(tmp_path.glob("r*.mcap"), key=lambda p: int(p.stem[1:]))
    seqs = []
    for f in files:
        messages, _, report = read_all(f)
        assert report.complete, f
        seqs += [m.sequence for m in messages]
    assert len(files) >= 4 and seqs == list(range(300))  # nothing lost or repeated at a rotation

    d = tmp_path / "dur"
    d.mkdir()
    n2 = iter(range(100))
    rec = Recorder(d / "d0.mcap", "d", max_duration_s=0.2, next_path=lambda: d / f"d{next(n2) + 1}.mcap")
    rec.start()
    wait_until(lambda: len(list(d.glob("*.mcap"))) >= 3, 10, what="two rotations by duration")
    rec.close()
    assert all(read_all(f)[2].complete for f in d.glob("*.mcap"))


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="RSS is read from /proc (Linux)")
def test_memory_flat_under_100k_junk_keys(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "m.mcap", "m", chunk_ms=100)
    rec.start()
    rng = np.random.default_rng(0)
    good = encode(skeleton("m", "s0", "p0", 0, time.time_ns(), pose(0.0))[1])

    def feed(start: int, n: int) -> None:
        for i in range(start, start + n):
            if i % 2:  # a valid key shape with a fresh scene name, and a payload that decodes
                rec.offer(f"echo/m/scene/j{i}/human/p0/skeleton", good, time.time_ns())
            else:  # a key no service knows, random bytes
                rec.offer(f"echo/m/junk/{i}/{rng.integers(1 << 30)}", rng.bytes(64), time.time_ns())
            if i % 5000 == 4999:
                wait_until(lambda: rec._queue.qsize() == 0, 30, interval=0.01, what="writer drained")

    feed(0, 10_000)  # warm-up: allocator pools, the topic table up to max_topics
    before = _rss_bytes()
    feed(10_000, 100_000)
    growth = _rss_bytes() - before
    counts = rec.close()
    print(f"RSS growth over 100k junk keys: {growth / 2**20:.1f} MB; topics tracked {len(counts)}")
    assert len(counts) <= rec.max_topics + 1 and counts[OTHER_TOPICS].received > 90_000
    assert growth < 20 * 2**20, f"RSS grew {growth / 2**20:.1f} MB"


def _recorder_profile(tmp_path: Path, namespace: str, port: int, out: str, **recorder) -> Path:
    return write_profile(tmp_path, namespace, port, {
        "router": {},
        "ingest": {"source": "synthetic?n=2&seed=3", "rate_hz": 30},
        "recorder": {"out": out, "chunk_ms": 100, **recorder},
    }, name=f"rec-{len(list(tmp_path.glob('rec-*.yaml')))}.yaml")


def test_write_error_exits_non_zero_with_one_line(tmp_path: Path, namespace: str, zenoh_port: int,
                                                   zenoh_router: str) -> None:
    """A file-size limit (RLIMIT_FSIZE, EFBIG) stands in for a full disk without root."""
    profile = _recorder_profile(tmp_path, namespace, zenoh_port, str(tmp_path / "out" / "r.mcap"), min_free_bytes=0)
    ingest = subprocess.Popen(cli_command("run", "ingest", "--profile", str(profile)), stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (64_000, 64_000))

    try:
        rec = subprocess.run(cli_command("run", "recorder", "--profile", str(profile)), capture_output=True,
                             text=True, timeout=120, preexec_fn=limit)
    finally:
        ingest.terminate()
        ingest.wait(10)
    assert rec.returncode != 0, rec.stderr[-2000:]
    last = [line for line in rec.stderr.splitlines() if line.startswith("error:")]
    assert last and "cannot write" in last[-1] and "r.mcap" in last[-1], rec.stderr[-2000:]


@pytest.fixture
def small_tmpfs(tmp_path: Path):
    mnt = tmp_path / "tmpfs"
    mnt.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {res.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


@pytest.mark.timeout(180)
def test_full_disk_recorder_exits_and_launcher_rolls_to_a_new_file(tmp_path: Path, namespace: str, zenoh_port: int,
                                                                    small_tmpfs: Path) -> None:
    from echo_model.recording_io import read_all
    from protocol import keys
    from services.launch import Launcher
    from tests.helpers import Probe

    profile = _recorder_profile(tmp_path, namespace, zenoh_port, str(small_tmpfs / "rec-{time}.mcap"),
                                min_free_bytes=200_000)
    launcher = Launcher(profile, out=io.StringIO())
    health: list[tuple[str, bool]] = []
    launcher.on_health.append(lambda n, a: health.append((n, a)))
    runner = threading.Thread(target=launcher.run, daemon=True)
    runner.start()
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    try:
        rec = next(c for c in launcher.children if c.name == "recorder")
        wait_until(lambda: launcher.health().get("recorder"), 60, what="recorder healthy")
        big = skeleton(namespace, "s1", "p0", 0, time.time_ns(), pose(0.0))[1]
        k = 0
        while not rec.exits:  # fill the 1 MB disk with a heavy (valid) stream
            big.seq, big.capture_time_ns = k, time.time_ns()
            probe.put(keys.skeleton(namespace, "s1", "p0"), big)
            k += 1
            assert k < 2_000_000, "the recorder never hit the full disk"
        assert rec.exits[0] != 0
        assert ("recorder", False) in health  # its health token went away
        first = sorted(small_tmpfs.glob("*.mcap"))
        assert first, "no file written"
        # The disk is still full: the restarted recorder waits for space (no token), then an
        # operator moves the old files away and it records into a new file.
        wait_until(lambda: rec.restarts >= 1 and "waiting for space" in launcher.out.getvalue(), 30,
                   what="restarted recorder waiting for space")
        keep = tmp_path / "moved"
        keep.mkdir()
        for f in first:
            shutil.move(f, keep / f.name)
        wait_until(lambda: [f for f in small_tmpfs.glob("*.mcap") if f.stat().st_size > 0], 30, what="a new file")
        wait_until(lambda: health.count(("recorder", True)) >= 2, 30, what="recorder healthy again")
        assert launcher.failure is None
        # The stream goes on: keep publishing until the new file has grown by a written chunk.
        new_file = max((f for f in small_tmpfs.glob("*.mcap") if f.stat().st_size > 0), key=lambda f: f.stat().st_mtime)
        size_healthy = new_file.stat().st_size

        def publish_and_check() -> bool:
            nonlocal k
            big.seq, big.capture_time_ns = k, time.time_ns()
            probe.put(keys.skeleton(namespace, "s1", "p0"), big)
            k += 1
            return new_file.stat().st_size > size_healthy

        wait_until(publish_and_check, 30, what="skeletons recorded into the new file")
    finally:
        probe.close()
        launcher.stop()
        runner.join(60)
    new = sorted(small_tmpfs.glob("*.mcap"))
    assert new and not {f.name for f in new} & {f.name for f in first}
    messages, _, report = read_all(new[-1])
    assert report.complete and any(m.topic.endswith("/skeleton") for m in messages)
    _, _, old_report = read_all(keep / first[-1].name)  # the full-disk file: readable up to the failure
    assert old_report is not None


def _skeleton_seqs(directory: Path) -> dict[str, set[int]]:
    from echo_model.recording_io import read_all

    seqs: dict[str, set[int]] = {}
    for path in directory.glob("*.mcap"):
        if path.stat().st_size == 0:  # polled the instant the recorder created it, before its header
            continue
        messages, _, _ = read_all(path)
        for m in messages:
            if m.topic.endswith("/skeleton"):
                seqs.setdefault(m.topic, set()).add(m.sequence)
    return seqs


def _kill_recorder_under_launch(tmp_path: Path, namespace: str, port: int, cache: int) -> tuple[int, int]:
    """(skeletons missing from the union of files, skeletons published) around one SIGKILL."""
    from services.launch import Launcher

    out_dir = tmp_path / f"cache{cache}"
    out_dir.mkdir()
    profile = _recorder_profile(tmp_path, namespace + str(cache), port, str(out_dir / "rec-{time}.mcap"),
                                history_s=10.0)
    launcher = Launcher(profile, [f"zenoh.publisher_cache={cache}"], out=io.StringIO())
    ups: list[str] = []
    launcher.on_health.append(lambda n, a: a and ups.append(n))
    runner = threading.Thread(target=launcher.run, daemon=True)
    runner.start()
    try:
        rec = next(c for c in launcher.children if c.name == "recorder")
        wait_until(lambda: ups.count("recorder") >= 1 and ups.count("ingest") >= 1, 60, what="recorder + ingest up")
        wait_until(lambda: sum(len(s) for s in _skeleton_seqs(out_dir).values()) > 60, 30, what="skeletons recorded")
        os.kill(rec.proc.pid, signal.SIGKILL)
        wait_until(lambda: ups.count("recorder") >= 2, 60, what="recorder restarted and healthy")
        before = sum(len(s) for s in _skeleton_seqs(out_dir).values())
        wait_until(lambda: sum(len(s) for s in _skeleton_seqs(out_dir).values()) > before + 60, 30,
                   what="the new recorder writing")
    finally:
        launcher.stop()
        runner.join(60)
    missing = published = 0
    for seqs in _skeleton_seqs(out_dir).values():
        span = range(min(seqs), max(seqs) + 1)
        missing += len(set(span) - seqs)
        published += len(span)
    return missing, published


@pytest.mark.timeout(240)
def test_sigkilled_recorder_recovers_its_gap_from_publisher_caches(tmp_path: Path, namespace: str,
                                                                   zenoh_port: int) -> None:
    missing_plain, total_plain = _kill_recorder_under_launch(tmp_path, namespace, zenoh_port, cache=0)
    # a fresh port: the first router's may still be held by its closing connections
    missing_cached, total_cached = _kill_recorder_under_launch(tmp_path, namespace, free_port(), cache=300)
    print(f"SIGKILL of the recorder under launch: skeletons lost without publisher caches "
          f"{missing_plain}/{total_plain}, with caches (300 samples, history_s 10) {missing_cached}/{total_cached}")
    assert missing_plain > 0  # the restart gap is real: the cached run's 0 is not vacuous
    assert missing_cached == 0
