"""Time sanity and one source per person at the forecaster's input (issue 14, findings 2 and 3).

Unit tests drive ``Scheduler`` on its own clocks; the live tests run ingest + forecast as
processes and attack them from a third session, comparing the forecast rate during the attack
with the rate just before it in the same run.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from helpers import spawn_service, wait_until, write_profile
from services.forecast import RESYNC_AFTER, Scheduler
from services.profile import Scene
from protocol.timecheck import stamp_problem

MS = 1_000_000
DAY_NS = 86_400 * 10**9


def _sched(**kw) -> Scheduler:
    return Scheduler([Scene("s0", ["p0", "p1"])], observe_frames=2, grace_ms=50, **kw)


def _add(sched, person, capture, now, wall=None, source="a", value=0.0):
    return sched.add("s0", person, np.full((22, 3), value, np.float32), capture, 0, now=now, source_id=source,
                     wall_ns=capture if wall is None else wall)


def test_stamp_problem_bounds() -> None:
    now = 10**12
    assert stamp_problem(now + 199 * MS, 1000, 200, now) is None
    assert stamp_problem(now + 201 * MS, 1000, 200, now) == "future"
    assert stamp_problem(now - 1001 * MS, 1000, 200, now) == "stale"
    assert stamp_problem(now - 999 * MS, 1000, 200, now) is None


def test_future_and_stale_frames_are_rejected_and_do_not_poison_order() -> None:
    s = _sched()
    wall = 1000 * MS
    assert _add(s, "p0", wall, 0.0) is None
    assert _add(s, "p0", wall + DAY_NS, 0.01, wall=wall) == "future"  # finding 2: +1 day
    assert _add(s, "p0", wall - 2000 * MS, 0.02, wall=wall) == "stale"
    assert _add(s, "p0", wall + 33 * MS, 0.03) is None  # the next real frame is still in order
    # A frame within the skew allowance but ahead of the source's clock: the next few real
    # frames are out of order, then the outlier is dropped and the stream goes on.
    assert _add(s, "p0", wall + 33 * MS + 190 * MS, 0.04, wall=wall + 66 * MS) is None
    results = [_add(s, "p0", wall + (66 + 33 * k) * MS, 0.05 + k * 0.03) for k in range(RESYNC_AFTER + 2)]
    assert results == ["out_of_order"] * (RESYNC_AFTER - 1) + [None] * 3
    assert s.resyncs == 1
    buf = s.scenes["s0"].buffers["p0"]
    assert buf.last_capture_ns == wall + (66 + 33 * (RESYNC_AFTER + 1)) * MS
    assert list(buf.captures[[(buf.head - 2) % buf.size, (buf.head - 1) % buf.size]]) == [
        wall + (66 + 33 * RESYNC_AFTER) * MS, wall + (66 + 33 * (RESYNC_AFTER + 1)) * MS]


def test_second_source_is_dropped_until_the_first_goes_silent() -> None:
    s = _sched(failover_ms=300)
    t = 1000 * MS
    assert _add(s, "p0", t, 0.0, source="tracker-a") is None
    assert _add(s, "p0", t + 300 * MS, 0.01, wall=t + 100 * MS, source="intruder", value=9.0) == "other_source"
    assert _add(s, "p0", t + 33 * MS, 0.033, source="tracker-a") is None
    assert s.owner("s0", "p0") == "tracker-a"
    assert len(s.due(now=0.05)) == 1 and "p0" in s.scenes["s0"].used_ns  # p0 alone, forecast once
    # tracker-a silent for longer than failover_ms: the next source takes over (its own clock)
    assert _add(s, "p0", t + 10 * MS, 0.4, wall=t + 400 * MS, source="tracker-b", value=2.0) is None
    assert s.owner("s0", "p0") == "tracker-b" and s.failovers == 1
    assert s.scenes["s0"].buffers["p0"].count == 1  # the old source's poses are not mixed in
    assert "p0" not in s.scenes["s0"].used_ns  # its stamps (an older clock) still count as new frames


def test_grace_wait_is_not_restarted_by_newer_frames() -> None:
    """Finding 3: p0's frames keep coming with ever newer stamps, p1 is behind; the scene is
    still forecast ``grace_ms`` after its first new frame, not never."""
    s = _sched()
    t = 1000 * MS
    for k in range(2):
        _add(s, "p0", t + k * 33 * MS, 0.0), _add(s, "p1", t + k * 33 * MS, 0.0)
    assert len(s.due(now=0.0)) == 1
    now = 1.0
    _add(s, "p0", t + 66 * MS, now)
    for k in range(1, 4):  # a second, faster stream of newer frames every 20 ms (same source here)
        _add(s, "p0", t + (66 + 10 * k) * MS, now + 0.02 * k)
        if k < 2:
            assert s.due(now=now + 0.02 * k) == []
    assert len(s.due(now=now + 0.051)) == 1  # 50 ms after the first new frame


def test_a_tracker_with_its_clock_ahead_is_forecast_every_tick() -> None:
    """p0's tracker clock runs 100 ms ahead of p1's: one forecast per tick, no grace waits."""
    s = _sched()
    t = 1000 * MS
    per_tick = []
    for k in range(30):
        now = k / 30
        _add(s, "p0", t + k * 33 * MS + 100 * MS, now, wall=t + k * 33 * MS, source="a")
        jobs = len(s.due(now=now + 0.001))
        _add(s, "p1", t + k * 33 * MS, now + 0.002, source="b")
        per_tick.append(jobs + len(s.due(now=now + 0.003)))
    first = per_tick.index(1)
    assert first <= 3 and per_tick[first:] == [1] * (30 - first), per_tick  # one forecast every tick


# ----------------------------------------------------------------------------- live


def _skeleton(person: str, capture_ns: int, seq: int, source_id: str):
    from protocol.messages import SkeletonFrame

    return SkeletonFrame(scene="s0", person=person, layout="intergen22", joints=np.full((22, 3), 50.0, np.float32),
                         capture_time_ns=capture_ns, seq=seq, source="attacker", source_id=source_id)


@pytest.fixture(scope="module")
def live_forecast(tmp_path_factory, tiny_checkpoints):
    """ingest (synthetic, 30 Hz) + forecast processes behind an in-process router, shared by the
    live attack tests (each measures its own before/during window)."""
    from helpers import Probe, free_port, open_router, unique_namespace
    from protocol import keys

    echo, _ = tiny_checkpoints
    tmp_path, namespace, port = tmp_path_factory.mktemp("live"), unique_namespace("ins"), free_port()
    router = open_router(port)
    probe = Probe(f"tcp/127.0.0.1:{port}")
    profile = write_profile(tmp_path, namespace, port, {
        "ingest": {"source": "synthetic?seed=0&n=2", "rate_hz": 30},
        "forecast": {"checkpoint": str(echo)},
    })
    forecasts = probe.collect(keys.forecast(namespace, "s0"))
    procs = [spawn_service("forecast", profile, tmp_path), spawn_service("ingest", profile, tmp_path)]
    try:
        wait_until(lambda: len(forecasts) >= 30, 60, what="forecasts flowing")
        yield namespace, probe, forecasts, procs
    finally:
        for p in procs:
            p.stop()
        probe.close()
        router.close()


def _rate(forecasts, t0: int, t1: int) -> float:
    return sum(1 for _, _, t in forecasts if t0 <= t < t1) / ((t1 - t0) / 1e9)


def _attack(probe, namespace, forecasts, attack, seconds: float = 3.0) -> tuple[float, float]:
    """Forecast rate over ``seconds`` before and while ``attack(k)`` runs at 30 Hz."""
    t0 = time.time_ns()
    wait_until(lambda: time.time_ns() - t0 >= seconds * 1e9, seconds + 5, interval=0.02, what="baseline window")
    t1 = time.time_ns()
    k = 0
    while time.time_ns() - t1 < seconds * 1e9:
        attack(k)
        k += 1
        wait_until(lambda: time.time_ns() >= t1 + k * 1e9 / 30, 2, interval=0.005, what="attack tick")
    t2 = time.time_ns()
    return _rate(forecasts, t0, t1), _rate(forecasts, t1, t2)


def test_live_future_stamped_frame_does_not_stall_the_scene(live_forecast) -> None:
    from protocol import keys

    namespace, probe, forecasts, _ = live_forecast

    def attack(k: int) -> None:  # finding 2, repeated: +1 day and +0.3 s frames for both persons
        for person in ("p0", "p1"):
            probe.put(keys.skeleton(namespace, "s0", person),
                      _skeleton(person, time.time_ns() + (DAY_NS if k % 2 else 300 * MS), 10**6 + k, "attacker"))

    base, during = _attack(probe, namespace, forecasts, attack)
    print(f"forecast rate before {base:.1f} Hz, during future-stamped frames {during:.1f} Hz")
    assert base > 5 and during >= 0.9 * base, (base, during)
    assert all(np.abs(f.joints).max() < 20.0 for _, f, t in forecasts[-20:]), "the attacker's poses reached a forecast"


def test_live_second_publisher_does_not_starve_the_forecaster(live_forecast) -> None:
    from protocol import keys

    namespace, probe, forecasts, _ = live_forecast

    def attack(k: int) -> None:  # finding 3: a second source on p0, 0.1 s ahead, at twice the rate
        for dt in (100, 116):
            probe.put(keys.skeleton(namespace, "s0", "p0"), _skeleton("p0", time.time_ns() + dt * MS, 10**6 + k,
                                                                       "second-tracker"))

    base, during = _attack(probe, namespace, forecasts, attack)
    print(f"forecast rate before {base:.1f} Hz, during a second publisher {during:.1f} Hz")
    assert base > 5 and during >= 0.9 * base, (base, during)
    assert all(np.abs(f.joints).max() < 20.0 for _, f, t in forecasts[-20:]), "the second source's poses reached a forecast"


def test_live_retarget_drops_forecasts_of_future_or_stale_input(tmp_path, namespace, zenoh_port, zenoh_router, probe,
                                                                tiny_checkpoints):
    from protocol import keys
    from protocol.messages import Forecast

    _, rt = tiny_checkpoints
    profile = write_profile(tmp_path, namespace, zenoh_port, {"retarget": {"checkpoint": str(rt)}})
    targets = probe.collect(keys.robot_target(namespace, "tiago_dual"))
    stats = probe.collect(keys.stats(namespace, "retarget"))
    proc = spawn_service("retarget", profile, tmp_path)
    try:
        wait_until(lambda: keys.health(namespace, "retarget") in probe.alive_tokens(keys.all_health(namespace))
                   or not proc.alive(), 60, what="retarget up")
        assert proc.alive(), proc.log()
        pub = probe.session.declare_publisher(keys.forecast(namespace, "s0"))
        wait_until(lambda: pub.matching_status.matching, 10, what="route")
        from protocol.codec import encode

        from echo_model.data.synthetic import generate

        joints = generate(1, seed=0, duration=2.0)[0].joints[:, :45]  # real poses (zeros have no body frame)
        now = time.time_ns()
        for seq, capture in enumerate((now + DAY_NS, now - 5 * 10**9, now)):  # future, stale, fine
            pub.put(encode(Forecast("s0", ["p0", "p1"], 30.0, joints, "m", capture, seq)))
        wait_until(lambda: targets, 20, what="the target of the good forecast")
        wait_until(lambda: any(m.counters.get("dropped.future") == 1 and m.counters.get("dropped.stale") == 1
                               for _, m, _ in stats), 10, what="future/stale forecasts counted")
        assert len(targets) == 1 and targets[0][1].input_capture_time_ns == now
    finally:
        proc.stop()
