"""Live Foxglove bridge: conversion alone, the WebSocket server as a Foxglove app sees it, and
zenoh → bridge → WebSocket end to end."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

import foxglove_schemas_protobuf  # noqa: E402,F401  (a declared dependency: a failed import is a failure)

from foxglove_ws_client import FoxgloveWsClient  # noqa: E402
from viz_recording_util import person_at  # noqa: E402

from protocol import keys  # noqa: E402
from protocol.codec import encode  # noqa: E402
from protocol.messages import Forecast, Intent, JointCommand, JointTarget, SkeletonFrame  # noqa: E402
from services.foxglove_bridge import BridgeState  # noqa: E402

NS = "bridge"


def needs_sdk(test):
    """foxglove-sdk (the WebSocket server) is a declared dependency: a broken one fails the test."""
    import foxglove

    assert hasattr(foxglove, "start_server"), f"{foxglove.__file__}: not foxglove-sdk (no start_server)"
    return test


def _skeleton(person: str, who: int, t_ns: int, seq: int = 0) -> tuple[str, bytes]:
    msg = SkeletonFrame(scene="s0", person=person, layout="intergen22", joints=person_at(0.0, who),
                        capture_time_ns=t_ns, seq=seq)
    return keys.skeleton(NS, "s0", person), encode(msg)


def _command(t_ns: int, names: list[str], seq: int = 0) -> tuple[str, bytes]:
    pos = np.full(len(names), 0.1, dtype=np.float32)
    msg = JointCommand(robot="tiago_dual", joint_names=names, positions=pos, velocities=np.zeros_like(pos),
                       accelerations=np.zeros_like(pos), stamp_ns=t_ns, input_capture_time_ns=t_ns, seq=seq)
    return keys.robot_command(NS, "tiago_dual"), encode(msg)


def _joint_names() -> list[str]:
    from echo_model.robots.registry import default_registry

    return list(default_registry().config("tiago_dual").joints)


def test_state_converts_each_kind():
    st = BridgeState()
    t = 1_000_000_000
    out = st.feed(*_skeleton("p0", 0, t))
    assert [(o.topic, o.schema_name) for o in out] == [
        (keys.skeleton(NS, "s0", "p0"), "echo_hri.v1.SkeletonFrame"), ("/foxglove/s0/humans", "foxglove.SceneUpdate")]
    assert out[1].log_time_ns == t
    fc = Forecast(scene="s0", persons=["p0", "p1"], fps=30.0, joints=np.zeros((2, 45, 22, 3), np.float32),
                  model_id="m", input_capture_time_ns=t, seq=1)
    assert [o.schema_name for o in st.feed(keys.forecast(NS, "s0"), encode(fc))][-1] == "foxglove.SceneUpdate"
    it = Intent(scene="s0", text="wave", issued_time_ns=t)
    (raw, label) = st.feed(keys.intent(NS, "s0"), encode(it))
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    assert SceneUpdate.FromString(label.data).entities[0].texts[0].text == "wave"
    names = _joint_names()
    tgt = JointTarget(robot="tiago_dual", scene="s0", person="p1", joint_names=names, fps=30.0,
                      positions=np.zeros((45, len(names)), np.float32), start_time_ns=t, input_capture_time_ns=t)
    assert [o.topic for o in st.feed(keys.robot_target(NS, "tiago_dual"), encode(tgt))] == [keys.robot_target(NS, "tiago_dual")]
    assert st.robot_person == {"tiago_dual": "p1"}
    cmd_topics = {o.topic: o.schema_name for o in st.feed(*_command(t, names))}
    assert cmd_topics["/foxglove/robot/tiago_dual/joints"] == "foxglove.JointStates"
    assert cmd_topics["/tf"] == "foxglove.FrameTransforms"  # TIAGo++ ships with example-robot-data
    # thinned to the tf rate: a command 10 ms later brings joint states but no new /tf
    later = {o.topic for o in st.feed(*_command(t + 10_000_000, names, 1))}
    assert "/foxglove/robot/tiago_dual/joints" in later and "/tf" not in later


def test_undecodable_payload_is_dropped_and_counted():
    st = BridgeState()
    assert st.feed(keys.skeleton(NS, "s0", "p0"), b"\x00garbage") == []
    assert st.feed("not/an/echo/key", b"") == []
    assert st.rejected == 2


@needs_sdk
def test_server_as_a_foxglove_app_sees_it():
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    from services.foxglove_bridge import FoxgloveServer

    st, srv = BridgeState(), FoxgloveServer(port=0)
    try:
        for o in st.feed(*_skeleton("p0", 0, 1)):
            srv.send(o)  # creates (advertises) the channels
        client = FoxgloveWsClient("127.0.0.1", srv.port)
        try:
            client.poll(lambda c, _: "/foxglove/s0/humans" in c.channels)
            assert client.channels["/foxglove/s0/humans"]["schemaName"] == "foxglove.SceneUpdate"
            assert client.channels["/foxglove/s0/humans"]["encoding"] == "protobuf"
            client.subscribe(7, "/foxglove/s0/humans")
            time.sleep(0.2)
            for o in st.feed(*_skeleton("p0", 0, 2_000, seq=1)):
                srv.send(o)
            (sub, log_time, payload), *_ = client.poll(lambda _, m: len(m) >= 1)
            assert sub == 7 and log_time == 2_000
            update = SceneUpdate.FromString(payload)
            assert update.entities[0].id == "s0/p0/observed" and len(update.entities[0].spheres) == 22
        finally:
            client.close()
    finally:
        srv.stop()


@needs_sdk
def test_zenoh_to_websocket_end_to_end(zenoh_router, profile_factory, probe):
    from helpers import free_port

    from services.foxglove_bridge import run_bridge
    from services.profile import load_profile

    prof = load_profile(profile_factory())
    port = free_port()
    ready, stop = threading.Event(), threading.Event()
    result: dict = {}

    def serve() -> None:
        result["sent"] = run_bridge(prof, "127.0.0.1", port, duration_s=30.0, ready=ready, stop=stop,
                                    install_signals=False)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    assert ready.wait(15), "bridge did not start"
    client = None
    try:
        deadline = time.monotonic() + 6
        seq = 0
        while client is None or "/foxglove/s0/humans" not in client.channels:
            if time.monotonic() > deadline:
                raise AssertionError(f"no /foxglove/s0/humans advertised; got {sorted(client.channels) if client else None}")
            msg = SkeletonFrame(scene="s0", person="p0", layout="intergen22", joints=person_at(0.0, 0),
                                capture_time_ns=time.time_ns(), seq=seq)
            probe.put(keys.skeleton(prof.namespace, "s0", "p0"), msg)
            seq += 1
            if client is None:
                client = FoxgloveWsClient("127.0.0.1", port)
            try:
                client.poll(lambda c, _: "/foxglove/s0/humans" in c.channels, timeout=0.3)
            except TimeoutError:
                pass
        time.sleep(0.3)  # foxglove-sdk may advertise a new channel a moment before it accepts subscriptions
        client.subscribe(1, "/foxglove/s0/humans")
        got: list = []
        refusals = 0
        while not got:
            if any("Unknown channel" in str(t.get("message", "")) for t in client.text[-3:]) and refusals < 5:
                refusals += 1  # the same race: ask again (bounded)
                client.text.clear()
                time.sleep(0.2)
                client.subscribe(1, "/foxglove/s0/humans")
            if time.monotonic() > deadline + 3:
                ops = [(t.get("op"), [(c["id"], c["topic"]) for c in t.get("channels", [])] or t.get("message"))
                       for t in client.text]
                raise AssertionError(f"subscribed, but no skeleton arrived over the WebSocket; server said {ops}")
            probe.put(keys.skeleton(prof.namespace, "s0", "p0"), SkeletonFrame(
                scene="s0", person="p0", layout="intergen22", joints=person_at(0.0, 0), capture_time_ns=time.time_ns(), seq=seq))
            seq += 1
            try:
                got = client.poll(lambda _, m: len(m) >= 1, timeout=0.3)
            except TimeoutError:
                pass
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        assert SceneUpdate.FromString(got[0][2]).entities[0].id == "s0/p0/observed"
    finally:
        if client is not None:
            client.close()
        stop.set()
        thread.join(15)
    assert result.get("sent", 0) >= 2
