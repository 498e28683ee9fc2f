"""Two real OS processes exchange SkeletonFrames over zenoh on loopback, checked bit for bit.

Peer mode, multicast scouting off, explicit tcp/127.0.0.1 endpoints and a unique namespace,
so concurrent test runs on the same machine cannot see each other. Synchronisation is by
handshake (READY line, liveliness token appearing and disappearing), not by sleeps.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

import zenoh  # noqa: E402,F401  (a declared dependency)

from protocol import keys  # noqa: E402
from protocol.codec import decode, encode  # noqa: E402
from protocol.layouts import LAYOUTS  # noqa: E402
from protocol.messages import SkeletonFrame  # noqa: E402
from tests.helpers import free_port  # noqa: E402

PEER = Path(__file__).resolve().parent / "zenoh_skeleton_peer.py"
_spec = importlib.util.spec_from_file_location("zenoh_skeleton_peer", PEER)
_peer = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_peer)
read_records, write_records = _peer.read_records, _peer.write_records
REPO = Path(__file__).resolve().parents[1]
TIMEOUT_S = 60


def _frames(ns: str) -> list[tuple[str, SkeletonFrame]]:
    """Two persons on the skeleton key plus an external sbu15 tracker, with awkward values."""
    rng = np.random.default_rng(42)
    out = []
    extremes = np.array([np.finfo(np.float32).max, -0.0, np.finfo(np.float32).smallest_subnormal], np.float32)
    for seq in range(20):
        for person in ("p0", "p1"):
            joints = rng.normal(size=(22, 3)).astype(np.float32)
            if seq == 0:
                joints[0] = extremes
            valid = rng.random(22) > 0.2
            frame = SkeletonFrame("s0", person, "intergen22", joints, 1_700_000_000_000_000_000 + seq * 33_333_333,
                                  seq, valid=valid, source="test")
            out.append((keys.skeleton(ns, "s0", person), frame))
        n = LAYOUTS["sbu15"].num_joints
        ext = SkeletonFrame("s0", "p1", "sbu15", rng.normal(size=(n, 3)), 5 + seq, seq,
                            confidence=rng.random(n).astype(np.float32), source="kinect")
        out.append((keys.external_skeleton(ns, "s0", "p1"), ext))
    return out


@pytest.mark.timeout(150)
def test_two_processes_exchange_skeleton_frames_bit_for_bit(tmp_path: Path):
    ns = f"test{uuid.uuid4().hex[:10]}"
    port = free_port()
    sent = _frames(ns)
    frames_file, out_file = tmp_path / "frames.bin", tmp_path / "received.bin"
    write_records(frames_file, [(key, encode(frame)) for key, frame in sent])

    cmd = [sys.executable, str(PEER)]
    # The peers import this checkout's `protocol`, installed or not.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    sub = subprocess.Popen(
        [*cmd, "sub", "--port", str(port), "--ns", ns, "--count", str(len(sent)), "--out", str(out_file)],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    pub = None
    try:
        ready = sub.stdout.readline().strip()  # blocks until the subscriber is declared (or it died)
        assert ready == "READY", f"subscriber did not start: {ready!r} {sub.stderr.read() if sub.poll() is not None else ''}"
        pub = subprocess.Popen(
            [*cmd, "pub", "--port", str(port), "--ns", ns, "--frames", str(frames_file)],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        sub_out, sub_err = sub.communicate(timeout=TIMEOUT_S)
        pub_out, pub_err = pub.communicate(timeout=TIMEOUT_S)
    finally:
        for proc in (sub, pub):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    assert sub.returncode == 0, f"subscriber failed ({sub.returncode}): {sub_err}"
    assert pub.returncode == 0, f"publisher failed ({pub.returncode}): {pub_err}"

    received = read_records(out_file)
    assert len(received) == len(sent)
    # Per key, zenoh keeps publication order; across keys the interleaving may differ.
    for key in {k for k, _ in sent}:
        want = [f for k, f in sent if k == key]
        got = [p for k, p in received if k == key]
        assert [encode(f) for f in want] == got, f"payload bytes differ on {key}"
        for frame, payload in zip(want, got):
            back = decode(SkeletonFrame, payload)
            assert back == frame
            assert back.joints.tobytes() == frame.joints.tobytes()
            if frame.valid is not None:
                assert back.valid.tobytes() == frame.valid.tobytes()
            if frame.confidence is not None:
                assert back.confidence.tobytes() == frame.confidence.tobytes()
