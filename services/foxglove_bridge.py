"""``echo-hri foxglove-bridge``: a live Foxglove WebSocket view of one namespace.

Subscribes to every stream of ``echo/<ns>/**`` and serves, on a Foxglove WebSocket server
(``foxglove-sdk``), the same topics the export writes (``echo_model.viz.foxglove``): skeletons and
forecasts as ``foxglove.SceneUpdate``, the robot as ``/tf`` (FK) + link drawing, joint commands
as ``foxglove.JointStates``, plus every original message on its own key with its protobuf
schema. Open Foxglove → "Open connection" → ``ws://HOST:8765``.

``BridgeState`` does the conversion and needs no zenoh or server (tested alone);
``run_bridge`` wires zenoh → state → server.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol import keys
from protocol.codec import MESSAGE_FOR_KIND, decode, schema
from protocol.errors import ProtocolError
from protocol.messages import Forecast, Intent, JointCommand, JointTarget, SkeletonFrame
from echo_model.viz.foxglove import SKELETON_LIFETIME_S, FoxgloveMessages, _fds, _slots, load_figure

log = logging.getLogger("echo.foxglove-bridge")


@dataclass(frozen=True)
class Outgoing:
    """One message for the server: topic, schema (name + FileDescriptorSet) and payload."""

    topic: str
    schema_name: str
    schema_data: bytes
    data: bytes
    log_time_ns: int


class BridgeState:
    """ECHO-HRI payloads in, foxglove messages out; keeps the newest poses to place the robot."""

    def __init__(self, robot_search_path=None, tf_rate_hz: float = 30.0, forward_raw: bool = True) -> None:
        self.fm = FoxgloveMessages()
        self.robot_search_path = robot_search_path
        self.tf_period_ns = int(1e9 / tf_rate_hz)
        self.forward_raw = forward_raw
        self.persons: dict[str, set[str]] = {}  # scene -> persons seen
        self.poses: dict[str, tuple[int, np.ndarray]] = {}  # person -> (capture ns, joints), newest
        self.robot_person: dict[str, str] = {}  # robot -> person it stands in for (from targets)
        self.figures: dict[str, Any] = {}
        self.last_tf_ns: dict[str, int] = {}
        self.rejected = 0
        self.notes: list[str] = []

    def _out(self, topic: str, msg: Any, t: int) -> Outgoing:
        d = msg.DESCRIPTOR
        return Outgoing(topic, d.full_name, _fds(d), msg.SerializeToString(), int(t))

    def _figure(self, robot: str):
        if robot not in self.figures:
            self.figures[robot] = load_figure(robot, self.robot_search_path, self.notes)
        return self.figures[robot]

    def feed(self, key: str, payload: bytes, now_ns: int | None = None) -> list[Outgoing]:
        """Convert one sample; a payload that does not decode is counted and yields nothing."""
        now_ns = time.time_ns() if now_ns is None else now_ns
        try:
            parsed = keys.parse(key)
            cls = MESSAGE_FOR_KIND.get(parsed.kind)
            if cls is None:
                return []
            msg = decode(cls, payload)
        except ProtocolError as exc:
            self.rejected += 1
            if self.rejected == 1:
                log.warning("dropping undecodable message on %s: %s (further drops counted)", key, exc)
            return []
        out: list[Outgoing] = []
        if self.forward_raw:
            sch = schema(cls)
            out.append(Outgoing(key, sch.name, sch.data, bytes(payload), now_ns))
        if isinstance(msg, SkeletonFrame) and parsed.kind == "skeleton":
            from protocol.layouts import get_layout

            joints, valid = get_layout(msg.layout).convert(msg.joints, msg.valid)
            seen = self.persons.setdefault(msg.scene, set())
            seen.add(msg.person)
            self.poses[msg.person] = (msg.capture_time_ns, joints)
            topic, u = self.fm.skeleton(msg.scene, msg.person, msg.capture_time_ns, joints, valid,
                                        _slots(seen)[msg.person])
            out.append(self._out(topic, u, msg.capture_time_ns))
        elif isinstance(msg, Forecast):
            seen = self.persons.setdefault(msg.scene, set()) | set(msg.persons)
            topic, u = self.fm.forecast(msg, msg.input_capture_time_ns, _slots(seen))
            out.append(self._out(topic, u, msg.input_capture_time_ns))
        elif isinstance(msg, Intent):
            topic, u = self.fm.intent(msg, msg.issued_time_ns)
            out.append(self._out(topic, u, msg.issued_time_ns))
        elif isinstance(msg, JointTarget):
            self.robot_person[msg.robot] = msg.person
        elif isinstance(msg, JointCommand):
            t = msg.stamp_ns or now_ns
            topic, js = self.fm.joint_states(msg, t)
            out.append(self._out(topic, js, t))
            out += self._robot(msg, t)
        return out

    def _robot(self, cmd: JointCommand, t: int) -> list[Outgoing]:
        from echo_model.viz.robot import base_pose

        if t - self.last_tf_ns.get(cmd.robot, -(1 << 62)) < self.tf_period_ns:
            return []
        fig = self._figure(cmd.robot)
        if fig is None or list(cmd.joint_names) != list(fig.joint_names):
            return []
        self.last_tf_ns[cmd.robot] = t
        fresh = {p: j for p, (ts, j) in self.poses.items() if t - ts <= SKELETON_LIFETIME_S * 1e9}
        base = base_pose(fresh, self.robot_person.get(cmd.robot), np.zeros(3))
        return [self._out(topic, m, tt) for topic, tt, m in self.fm.robot_frames(fig, [t], cmd.positions[None], [base])]


class FoxgloveServer:
    """A foxglove-sdk WebSocket server in its own context, with one channel per topic."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "echo-hri") -> None:
        try:
            import foxglove
        except ImportError as exc:
            raise RuntimeError("foxglove-bridge needs the foxglove-sdk package (pip install foxglove-sdk)") from exc
        self._fg = foxglove
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self.channels: dict[str, Any] = {}
        self.sent = 0

    @property
    def port(self) -> int:
        return int(self.server.port)

    def send(self, item: Outgoing) -> None:
        ch = self.channels.get(item.topic)
        if ch is None:
            ch = self._fg.Channel(item.topic, schema=self._fg.Schema(name=item.schema_name, encoding="protobuf",
                                                                      data=item.schema_data),
                                  message_encoding="protobuf", context=self.context)
            self.channels[item.topic] = ch
        ch.log(item.data, log_time=item.log_time_ns)
        self.sent += 1

    def stop(self) -> None:
        for ch in self.channels.values():
            ch.close()
        self.server.stop()


def run_bridge(profile, host: str = "127.0.0.1", port: int = 8765, duration_s: float | None = None,
               robot_search_path=None, tf_rate_hz: float = 30.0, ready: threading.Event | None = None,
               stop: threading.Event | None = None, install_signals: bool = True) -> int:
    """Serve `profile`'s namespace until a signal, `stop` is set, or `duration_s`; returns messages sent."""
    from services.runtime import Service

    state = BridgeState(robot_search_path, tf_rate_hz)
    server = FoxgloveServer(host, port)
    log.info("Foxglove WebSocket server on ws://%s:%d", host, server.port)
    try:
        with Service("foxglove-bridge", profile, install_signals=install_signals) as svc:
            def on_sample(sample: Any) -> None:
                key, data = str(sample.key_expr), sample.payload.to_bytes()
                svc.post(lambda: [server.send(o) for o in state.feed(key, data)])

            svc.subscribe_raw(keys.everything(svc.ns), on_sample)
            if stop is not None:
                svc.every(0.1, lambda: svc.stop() if stop.is_set() else None)
            if ready is not None:
                ready.set()
            svc.run(duration_s)
    finally:
        server.stop()
    log.info("sent %d messages on %d topics (%d undecodable dropped)", server.sent, len(server.channels), state.rejected)
    return server.sent
