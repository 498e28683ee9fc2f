"""Ingest as a process: external skeletons in another layout come out as intergen22 with their
capture time, sequence and a validity mask; garbage is counted, not fatal."""

from __future__ import annotations

import time

import numpy as np
import pytest

from helpers import Probe, spawn_service, wait_until, write_profile
from protocol import keys
from protocol.layouts import INTERGEN22_JOINTS, SBU15_JOINTS
from protocol.messages import SkeletonFrame

pytestmark = pytest.mark.timeout(90)


def test_external_skeletons_are_normalised_and_republished(tmp_path, namespace, zenoh_port):
    profile = write_profile(tmp_path, namespace, zenoh_port, {"router": {}, "ingest": {"source": "external"}},
                            name="p.yaml")
    router = spawn_service("router", profile, tmp_path)
    ingest = spawn_service("ingest", profile, tmp_path)
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    try:
        out = probe.collect(keys.skeleton(namespace, "s0", "p1"))
        stats = probe.collect(keys.stats(namespace, "ingest"))
        wait_until(lambda: keys.health(namespace, "ingest") in probe.alive_tokens(keys.all_health(namespace))
                   or not ingest.alive(), 60, what="ingest up")
        assert ingest.alive(), ingest.log()
        pub = probe.session.declare_publisher(keys.external_skeleton(namespace, "s0", "p1"))
        wait_until(lambda: pub.matching_status.matching, 10, what="route")
        from protocol.codec import encode

        rng = np.random.default_rng(1)
        joints = rng.normal(size=(15, 3)).astype(np.float32)
        valid = np.ones(15, bool)
        valid[SBU15_JOINTS.index("r_hand")] = False
        capture = time.time_ns() - 5_000_000
        # time sanity first (issue 14): a frame a day ahead and one 5 s old are rejected, counted
        pub.put(encode(SkeletonFrame("s0", "p1", "sbu15", joints, capture + 86_400 * 10**9, 40, source="kinect")))
        pub.put(encode(SkeletonFrame("s0", "p1", "sbu15", joints, capture - 5 * 10**9, 39, source="kinect")))
        pub.put(encode(SkeletonFrame("s0", "p1", "sbu15", joints, capture, 41, valid=valid, source="kinect")))
        pub.put(b"not a frame")
        wait_until(lambda: len(out) == 1, 10, what="republished frame")
        _, frame, _ = out[0]
        assert frame.layout == "intergen22" and frame.joints.shape == (22, 3)
        assert frame.capture_time_ns == capture and frame.seq == 41 and frame.source == "kinect"
        assert frame.source_id.startswith("ingest@") and frame.source_id.endswith("/kinect")  # one id per tracker
        ig = INTERGEN22_JOINTS.index
        np.testing.assert_allclose(frame.joints[ig("head")], joints[SBU15_JOINTS.index("head")])
        assert frame.valid[ig("head")] and not frame.valid[ig("r_wrist")] and not frame.valid[ig("pelvis")]
        wait_until(lambda: any(m.counters.get("rejected.external", 0) >= 1 and m.counters.get(
            "rejected.external_future", 0) == 1 and m.counters.get("rejected.external_stale", 0) == 1
            for _, m, _ in stats), 5, what="rejections counted in stats")
        assert len(out) == 1  # the future/stale frames were sent first and never republished
        assert ingest.alive()
    finally:
        probe.close()
        ingest.stop()
        router.stop()
