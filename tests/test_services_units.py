"""Service logic without zenoh: playback, layout bridge, forecast scheduling/batching, targets."""

from __future__ import annotations

import numpy as np
import pytest

from echo_model.data.types import InteractionSequence
from helpers import tiny_echo_checkpoint, tiny_retarget_checkpoint
from protocol.layouts import SBU15_JOINTS
from protocol.messages import Forecast, SkeletonFrame
from services.forecast import RingBuffer, Scheduler, run_batches
from services.ingest import Playback, load_clips, to_intergen22
from services.profile import Scene

import torch  # noqa: E402,F401  (a declared dependency)
torch.set_num_threads(1)


def _clip(name: str, start: float, frames: int = 4, persons: int = 2) -> InteractionSequence:
    j = np.zeros((persons, frames, 22, 3), np.float32)
    for t in range(frames):
        j[:, t, :, 0] = start + 0.01 * t  # walks along x
    j[1:, :, :, 2] = 1.0
    return InteractionSequence(name, j, np.ones(j.shape[:3], bool), 30.0)


def test_playback_loops_without_teleporting():
    clips = [_clip("a", 0.0), _clip("b", 5.0)]
    pb = Playback(clips, [Scene("s0", ["p0", "p1"]), Scene("s1", ["p0"])])
    xs = {"s0": [], "s1": []}
    for _ in range(12):
        for scene, person, joints, valid in pb.step():
            assert valid.all() and joints.shape == (22, 3)
            if person == "p0":
                xs[scene.id].append(float(joints[0, 0]))
    for scene in ("s0", "s1"):
        steps = np.diff(xs[scene])
        assert len(xs[scene]) == 12
        assert np.abs(steps).max() <= 0.0101  # continues where the last clip ended (no 5 m jump)
    # one-person scene gets only p0 of a two-person clip; s1 starts on the other clip
    frames = pb.step()
    assert [(s.id, p) for s, p, _, _ in frames] == [("s0", "p0"), ("s0", "p1"), ("s1", "p0")]


def test_playback_without_loop_finishes():
    pb = Playback([_clip("a", 0.0, frames=3)], [Scene("s0", ["p0", "p1"])], loop=False)
    counts = [len(pb.step()) for _ in range(4)]
    assert counts == [2, 2, 2, 0] and pb.finished
    with pytest.raises(ValueError, match="no clips"):
        Playback([], [Scene("s0", ["p0"])])


def test_load_clips_resamples_to_the_rate():
    clips = load_clips("synthetic?n=2&seed=0&duration=2&fps=60", 30.0)
    assert len(clips) == 2 and all(c.fps == 30.0 for c in clips)
    assert clips[0].num_frames == 60


def test_external_sbu15_is_converted_with_derived_joints_invalid():
    joints = np.random.default_rng(0).normal(size=(15, 3)).astype(np.float32)
    frame = SkeletonFrame("s0", "p0", "sbu15", joints, 1, 0)
    out, valid = to_intergen22(frame)
    assert out.shape == (22, 3) and valid.shape == (22,)
    # measured copies are exact and valid, the derived pelvis (mean of hips) is not valid
    from protocol.layouts import INTERGEN22_JOINTS

    ig = {n: i for i, n in enumerate(INTERGEN22_JOINTS)}
    sbu = {n: i for i, n in enumerate(SBU15_JOINTS)}
    np.testing.assert_allclose(out[ig["l_elbow"]], joints[sbu["l_elbow"]])
    assert valid[ig["l_elbow"]] and not valid[ig["pelvis"]]
    np.testing.assert_allclose(out[ig["pelvis"]], (joints[sbu["l_hip"]] + joints[sbu["r_hip"]]) / 2, atol=1e-6)
    frame.valid = np.ones(15, bool)
    frame.valid[sbu["l_elbow"]] = False
    assert not to_intergen22(frame)[1][ig["l_elbow"]]


def test_ring_buffer_keeps_the_last_frames_in_order():
    rb = RingBuffer(3)
    for i in range(5):
        rb.push(np.full((22, 3), i, np.float32), 100 + i, i)
    assert rb.full and rb.last_capture_ns == 104 and rb.last_seq == 4
    assert rb.window()[:, 0, 0].tolist() == [2.0, 3.0, 4.0]


def test_ring_buffer_history_starts_again_at_a_cut():
    """Frames before a change of ``source`` (a looped clip's switch) read as the cut's first pose."""
    rb = RingBuffer(4)
    for i, seg in enumerate(["a#0"] * 4 + ["a#1"] * 2):
        rb.push(np.full((22, 3), i, np.float32), 100 + i, i, seg)
    assert rb.window()[:, 0, 0].tolist() == [4.0, 4.0, 4.0, 5.0]
    for i in (6, 7):
        rb.push(np.full((22, 3), i, np.float32), 100 + i, i, "a#1")
    assert rb.window()[:, 0, 0].tolist() == [4.0, 5.0, 6.0, 7.0]
    assert rb.drop_newer(106) == 2 and rb.count == 2  # a resync drops the newest: the cut stays where it was
    for i in (8, 9):
        rb.push(np.full((22, 3), i, np.float32), 100 + i, i, "a#1")
    assert rb.full and rb.window()[:, 0, 0].tolist() == [4.0, 5.0, 8.0, 9.0]


def _feed(sched, scene, person, t, now=0.0):
    # wall_ns = capture: the frame arrives as it is captured (the tests run on their own clock)
    return sched.add(scene, person, np.full((22, 3), t, np.float32), 1_000_000 * (t + 1), t, now=now,
                     wall_ns=1_000_000 * (t + 1))


def test_scheduler_waits_for_history_and_both_persons():
    sched = Scheduler([Scene("s0", ["p0", "p1"]), Scene("s1", ["p0", "p1"])], observe_frames=3, grace_ms=50)
    for t in range(2):
        _feed(sched, "s0", "p0", t), _feed(sched, "s0", "p1", t)
    assert sched.due(now=0.0) == []  # 2 of 3 frames of history
    _feed(sched, "s0", "p0", 2)
    assert sched.due(now=0.01) == []  # p1's frame of this instant is still on its way
    _feed(sched, "s0", "p1", 2)
    jobs = sched.due(now=0.02)
    assert len(jobs) == 1 and jobs[0].persons == ["p0", "p1"] and jobs[0].obs.shape == (2, 3, 22, 3)
    assert jobs[0].obs[0, :, 0, 0].tolist() == [0.0, 1.0, 2.0] and jobs[0].input_capture_ns == 3_000_000
    assert sched.due(now=0.03) == []  # nothing new
    # p1 lags: after the grace period the scene is forecast with p1's older frames
    _feed(sched, "s0", "p0", 3, now=1.0)
    assert sched.due(now=1.01) == []
    late = sched.due(now=1.06)
    assert len(late) == 1 and late[0].persons == ["p0", "p1"] and late[0].seq == 1
    assert late[0].obs[1, -1, 0, 0] == 2.0 and late[0].obs[0, -1, 0, 0] == 3.0
    assert _feed(sched, "s0", "p0", 1) == "out_of_order"
    assert _feed(sched, "s9", "p0", 9) == "other_scene" and _feed(sched, "s0", "p7", 9) == "unknown_person"


def test_scheduler_single_person_mode_and_intents():
    sched = Scheduler([Scene("s0", ["p0", "p1"])], observe_frames=2, stale_after_ms=100)
    for t in range(2):
        _feed(sched, "s0", "p0", t)
    jobs = sched.due()
    assert [j.persons for j in jobs] == [["p0"]] and jobs[0].obs.shape == (1, 2, 22, 3)
    assert sched.set_intent("s0", "  shake hands ") and not sched.set_intent("s9", "x")
    for t in range(2, 4):
        _feed(sched, "s0", "p1", t)
    _feed(sched, "s0", "p0", 4)
    jobs = sched.due()
    assert jobs[0].persons == ["p0", "p1"] and jobs[0].intent == "shake hands"
    # p0 stops; once its last frame is stale, the scene goes on with p1 alone
    for t in range(200, 203):
        _feed(sched, "s0", "p1", t)
    assert [j.persons for j in sched.due()] == [["p1"]]


@pytest.fixture(scope="module")
def tiny_forecaster(tmp_path_factory):
    from echo_model.forecast.forecaster import Forecaster

    return Forecaster.load(tiny_echo_checkpoint(tmp_path_factory.mktemp("ck") / "echo.pt"))


def test_run_batches_one_call_per_person_count(tiny_forecaster):
    f = tiny_forecaster
    sched = Scheduler([Scene(f"s{i}", ["p0", "p1"] if i < 3 else ["p0"]) for i in range(5)], f.observe_frames)
    rng = np.random.default_rng(0)
    for t in range(f.observe_frames):
        for s in sched.scenes.values():
            for p in s.scene.persons:
                sched.add(s.scene.id, p, rng.normal(size=(22, 3)).astype(np.float32), (t + 1) * 1000, t,
                          wall_ns=(t + 1) * 1000)
    jobs = sched.due()
    calls = []
    real = f.predict
    f.predict = lambda obs, intents: (calls.append(obs.shape), real(obs, intents))[1]
    try:
        out = list(run_batches(f, jobs, max_batch=2))
    finally:
        f.predict = real
    assert calls == [(2, 2, f.observe_frames, 22, 3), (1, 2, f.observe_frames, 22, 3), (2, 1, f.observe_frames, 22, 3)]
    assert sorted(j.scene for j, *_ in out) == [f"s{i}" for i in range(5)]
    for job, pred, ms, batch in out:
        assert pred.shape == (len(job.persons), f.horizon_frames, 22, 3) and ms > 0 and batch in (1, 2)
        np.testing.assert_allclose(pred, f.predict(job.obs[None], [None])[0], atol=1e-5)  # batching changes nothing


def test_make_target_from_a_forecast(tmp_path):
    from echo_model.retarget import Retargeter
    from services.retarget import make_target

    rt = Retargeter.load(tiny_retarget_checkpoint(tmp_path / "rt.pt", "tiago_dual"), robot="tiago_dual")
    from echo_model.data.synthetic import generate

    seq = generate(1, seed=0, duration=2.0)[0]
    joints = seq.joints[:, :45]
    fc = Forecast("s0", ["p0", "p1"], 30.0, joints, "m", 1_000_000_000, 3, timings_ms={"inference": 2.0})
    target = make_target(rt, fc, "tiago_dual", "p1")
    assert target.positions.shape == (45, len(rt.joint_names)) and target.person == "p1"
    np.testing.assert_allclose(target.positions, rt.retarget(joints[1]).positions)
    assert target.start_time_ns == 1_000_000_000 + 33_333_333 and target.input_capture_time_ns == 1_000_000_000
    assert target.timings_ms["inference"] == 2.0 and target.timings_ms["retarget"] > 0
    assert np.all(target.positions >= rt.lower - 1e-6) and np.all(target.positions <= rt.upper + 1e-6)
    assert make_target(rt, Forecast("s0", ["p0"], 30.0, joints[:1], "m", 1, 0), "tiago_dual", "p1") is None


def test_batch_window_gathers_a_tick_of_several_scenes():
    scenes = [Scene(f"s{i}", ["p0"]) for i in range(3)]
    sched = Scheduler(scenes, observe_frames=1, batch_window_ms=5)
    for i in range(3):  # all three scenes live
        sched.add(f"s{i}", "p0", np.zeros((22, 3), np.float32), 1000, 0, now=0.0, wall_ns=1000)
    assert len(sched.due(now=0.0)) == 3
    sched.add("s0", "p0", np.zeros((22, 3), np.float32), 2000, 1, now=0.010, wall_ns=2000)
    sched.add("s1", "p0", np.zeros((22, 3), np.float32), 2000, 1, now=0.010, wall_ns=2000)
    assert sched.due(now=0.011) == [] and sched.hold_until == pytest.approx(0.015)  # s2's frame is due soon
    sched.add("s2", "p0", np.zeros((22, 3), np.float32), 2000, 1, now=0.012, wall_ns=2000)
    assert sorted(j.scene for j in sched.due(now=0.012)) == ["s0", "s1", "s2"]  # one batch
    # a scene that stays silent costs at most the window
    sched.add("s0", "p0", np.zeros((22, 3), np.float32), 3000, 2, now=0.020, wall_ns=3000)
    assert sched.due(now=0.021) == []
    assert [j.scene for j in sched.due(now=0.0251)] == ["s0"]  # window from its arrival at 0.020
    # one scene alone never waits
    solo = Scheduler([Scene("s0", ["p0"])], observe_frames=1, batch_window_ms=5)
    solo.add("s0", "p0", np.zeros((22, 3), np.float32), 1, 0, now=0.0, wall_ns=1)
    assert len(solo.due(now=0.0)) == 1


def test_playback_clip_tag_counts_every_switch():
    pb = Playback([_clip("a", 0.0, frames=2), _clip("b", 1.0, frames=2)], [Scene("s0", ["p0", "p1"])])
    tags = []
    for _ in range(6):
        pb.step()
        tags.append(pb.clip_tag("s0"))
    assert tags == [0, 0, 1, 1, 2, 2]  # a, a, b, b, a again (a new play, a new tag)


def test_intent_conditioner_applies_the_newest_arrival_off_the_loop():
    import logging
    import queue
    import threading

    from protocol.messages import Intent
    from services.intents import IntentConditioner
    from services.runtime import StatsCollector

    loop: queue.SimpleQueue = queue.SimpleQueue()
    release = threading.Event()

    class Svc:
        name, ns = "forecast", "t"
        stats, log = StatsCollector("forecast"), logging.getLogger("test")

        def post(self, fn):
            loop.put(fn)

    class SlowEncoder:
        def prepare_intent(self, text):
            if text == "slow":
                release.wait(5)

    applied: list[tuple[str, str]] = []
    cond = IntentConditioner(Svc(), SlowEncoder(), lambda scene, text: applied.append((scene, text)) or True)
    far_future = 4_000_000_000_000_000_000  # a hostile or skewed stamp must not pin this intent
    cond.on_intent(Intent(scene="s0", text="slow", issued_time_ns=far_future))
    cond.on_intent(Intent(scene="s0", text="wave", issued_time_ns=1))
    assert applied == []  # on_intent never encodes on the calling (loop) thread
    release.set()
    for _ in range(2):
        loop.get(timeout=5)()
    assert applied == [("s0", "wave")]  # "slow" was superseded while it was encoded
    assert cond.svc.stats.counters()["dropped.intent_superseded"] == 1
    cond.close()
