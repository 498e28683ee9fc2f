"""Runtime primitives: zenoh config, stats, liveliness, decode-and-count, signals, peer links."""

from __future__ import annotations

import json
import logging
import signal
import time

import numpy as np
import pytest

from helpers import Probe, free_port, open_router, profile_dict, spawn_service, wait_until, write_profile
from protocol import keys
from protocol.messages import ServiceStats, SkeletonFrame
from services.profile import ZenohSection, profile_from_dict
from services.runtime import Service, StatsCollector, zenoh_config

pytestmark = pytest.mark.timeout(60)


def _frame(seq: int = 0, scene: str = "s0", person: str = "p0") -> SkeletonFrame:
    joints = np.arange(66, dtype=np.float32).reshape(22, 3) / 100
    return SkeletonFrame(scene, person, "intergen22", joints, time.time_ns(), seq)


def test_stats_collector_counts_rates_percentiles():
    t = [100.0]
    st = StatsCollector("x", clock=lambda: t[0])
    st.count("received.skeleton", 30)
    st.count("rejected.skeleton")
    for v in range(1, 101):
        st.latency("hop", float(v))
    t[0] = 102.0
    snap = st.snapshot()
    assert snap.service == "x" and snap.uptime_s == pytest.approx(2.0)
    assert snap.counters == {"received.skeleton": 30, "rejected.skeleton": 1}
    assert snap.rates_hz["received.skeleton"] == pytest.approx(15.0)
    lat = snap.latency_ms["hop"]
    assert lat.p50 == pytest.approx(50.5) and lat.p99 == pytest.approx(99.01) and lat.max == 100 and lat.count == 100
    st.count("received.skeleton", 10)
    t[0] = 103.0
    assert st.snapshot().rates_hz["received.skeleton"] == pytest.approx(10.0)  # per-window rate
    assert np.isnan(st.percentiles("none")[0])


def test_zenoh_config_from_profile_section():
    sec = ZenohSection(mode="peer", router="tcp/127.0.0.1:7000", listen=["tcp/127.0.0.1:0"],
                       connect=["tcp/10.0.0.2:7447"], multicast=False, timestamping=True)
    cfg = zenoh_config(sec)
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7000", "tcp/10.0.0.2:7447"]
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("timestamping/enabled")) is True
    router = zenoh_config(sec, role="router")
    assert json.loads(router.get_json("mode")) == "router"
    assert json.loads(router.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7000"]
    client = zenoh_config(ZenohSection(mode="client", router="tcp/127.0.0.1:7000"))
    assert json.loads(client.get_json("mode")) == "client"
    assert json.loads(client.get_json("listen/endpoints")) == []
    with pytest.raises(ValueError, match="zenoh.router"):
        zenoh_config(ZenohSection(), role="router")


def test_service_health_stats_subscribe_and_rejections(zenoh_router, zenoh_port, namespace, probe, caplog):
    profile = profile_from_dict(profile_dict(namespace, zenoh_port, {"router": {}, "ingest": {}}))
    stats = probe.collect(keys.stats(namespace, "ingest"))
    got = []
    svc = Service("ingest", profile, stats_period_s=0.2, install_signals=False).start()
    try:
        svc.subscribe(keys.all_skeletons(namespace, "s0"), got.append)
        svc.subscribe(keys.all_skeletons(namespace, "boom"), lambda m: 1 / 0)
        wait_until(lambda: keys.health(namespace, "ingest") in probe.alive_tokens(keys.all_health(namespace)), 5,
                   what="liveliness token")
        pub_key = keys.skeleton(namespace, "s0", "p0")
        wait_until(lambda: probe.session.declare_publisher(pub_key).matching_status.matching, 5, what="route")
        sent = _frame(7)
        with caplog.at_level(logging.WARNING, logger="echo.ingest"):  # noqa: SIM117
            probe.put(pub_key, sent)
            for payload in (b"garbage", b"\x00\x01", b"more garbage"):
                probe.session.put(pub_key, payload)
            probe.put(keys.skeleton(namespace, "boom", "p0"), _frame(1, scene="boom"))
            probe.put(keys.skeleton(namespace, "boom", "p0"), _frame(2, scene="boom"))
            svc.run(duration_s=1.0)
        assert len(got) == 1
        assert np.array_equal(got[0].joints, sent.joints) and got[0].seq == 7
        counters = svc.stats.counters()
        assert counters["received.skeleton"] == 3 and counters["rejected.skeleton"] == 3
        assert counters["handler_errors"] == 2
        assert sum("handler <lambda> failed" in r.getMessage() for r in caplog.records) == 1  # not flooded
        rejected_logs = [r for r in caplog.records if "rejected skeleton" in r.getMessage()]
        assert len(rejected_logs) == 1 and pub_key in rejected_logs[0].getMessage()  # once per (kind, field)
        wait_until(lambda: any(m.counters.get("rejected.skeleton") == 3 for _, m, _ in stats), 3, what="stats")
        assert all(isinstance(m, ServiceStats) and m.service == "ingest" for _, m, _ in stats)
    finally:
        svc.close()
    wait_until(lambda: keys.health(namespace, "ingest") not in probe.alive_tokens(keys.all_health(namespace)), 5,
               what="token gone after close")
    svc.close()  # idempotent


def test_timers_and_post_run_on_the_loop_thread(zenoh_router, zenoh_port, namespace):
    import threading

    profile = profile_from_dict(profile_dict(namespace, zenoh_port, {"router": {}}))
    with Service("t", profile, install_signals=False) as svc:
        ticks, threads = [], set()
        svc.every(0.05, lambda: (ticks.append(time.monotonic()), threads.add(threading.get_ident())))
        svc.post(lambda: threads.add(threading.get_ident()))
        once = []
        svc.after(0.2, lambda: once.append(time.monotonic()))
        t0 = time.monotonic()
        svc.run(duration_s=0.6)
    assert 9 <= len(ticks) <= 13
    assert len(once) == 1 and 0.19 <= once[0] - t0 < 0.35
    assert threads == {threading.get_ident()}
    with pytest.raises(ValueError, match="period"):
        svc.every(0, lambda: None)


def test_sigterm_stops_a_process_cleanly(tmp_path, namespace, zenoh_port):
    profile = write_profile(tmp_path, namespace, zenoh_port, {"router": {}})
    router = spawn_service("router", profile, tmp_path)
    try:
        p = Probe(f"tcp/127.0.0.1:{zenoh_port}")
        try:
            wait_until(lambda: keys.health(namespace, "router") in p.alive_tokens(keys.all_health(namespace)), 30,
                       what="router token")
            router.signal(signal.SIGTERM)
            assert router.proc.wait(10) == 0, router.log()
        finally:
            p.close()
        assert "signal SIGTERM: stopping" in router.log() and "stopped" in router.log()
    finally:
        router.stop()


def test_peers_link_directly_after_meeting_at_the_router(namespace):
    """Peers meet at the router, then gossip gives them a direct link: data keeps flowing with
    the router gone."""
    port = free_port()
    router = open_router(port)
    a = Probe(f"tcp/127.0.0.1:{port}")
    b = Probe(f"tcp/127.0.0.1:{port}")
    try:
        key = keys.skeleton(namespace, "s0", "p0")
        got = b.collect(key)
        wait_until(lambda: b.session.info.zid() in set(a.session.info.peers_zid()), 5, what="direct peer link")
        pub = a.session.declare_publisher(key)
        wait_until(lambda: pub.matching_status.matching, 5, what="route")
        router_zid = router.zid()
        router.close()
        router = None
        wait_until(lambda: router_zid not in set(a.session.info.routers_zid()), 10, what="the router gone")
        from protocol.codec import encode

        for i in range(5):
            pub.put(encode(_frame(i)))
        wait_until(lambda: len(got) == 5, 5, what="5 frames without the router")
        assert [m.seq for _, m, _ in got] == [0, 1, 2, 3, 4]
    finally:
        a.close()
        b.close()
        if router is not None:
            router.close()


def test_client_mode_routes_through_the_router(zenoh_router, zenoh_port, namespace, probe):
    raw = profile_dict(namespace, zenoh_port, {"router": {}})
    raw["zenoh"] = {"mode": "client", "router": f"tcp/127.0.0.1:{zenoh_port}", "multicast": False}
    profile = profile_from_dict(raw)
    got = probe.collect(keys.skeleton(namespace, "s0", "p0"))
    with Service("client", profile, install_signals=False) as svc:
        assert list(svc.session.info.routers_zid()) and not list(svc.session.info.peers_zid())
        key = keys.skeleton(namespace, "s0", "p0")
        wait_until(lambda: svc.publisher(key).matching_status.matching, 5, what="route via router")
        svc.publish(key, _frame(3))
        wait_until(lambda: got, 5, what="frame through the router")
    assert got[0][1].seq == 3
