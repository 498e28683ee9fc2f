"""Bytes <-> messages for the wire and for MCAP, through the protobuf schema ``echo_hri.v1``.

`decode` is the trust boundary of every service: whatever arrives (a peer on another version,
a truncated packet, random bytes) it either returns a fully validated message or raises
`ProtocolError` naming the field -- never anything else -- so a service can count and drop bad
input without a try/except per exception type.

Arrays are little-endian float32 bytes plus shape fields; decoding one is a length check, an
``np.frombuffer(...).reshape(...)`` and a finiteness check. Decoded arrays are copied once
so they are writable (torch.from_numpy and in-place edits work); the copy costs ~1 us for a
2-person 45-frame forecast.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Callable, TypeVar

import numpy as np
from google.protobuf import descriptor_pb2
from google.protobuf.message import Message as PbMessage

from protocol.errors import ProtocolError
from protocol.keys import parse as parse_key
from protocol.layouts import INTERGEN22, get_layout
from protocol.messages import (
    MAX_ARRAY_BYTES,
    MAX_FRAMES,
    MAX_PERSONS,
    MAX_ROBOT_JOINTS,
    WIRE_VERSION,
    Forecast,
    Intent,
    JointCommand,
    JointState,
    JointTarget,
    LatencySummary,
    Message,
    ServiceStats,
    SkeletonFrame,
)
from protocol.schemas import echo_hri_pb2 as pb

M = TypeVar("M", bound=Message)

#: Message encoding name for MCAP channels and zenoh payloads.
MESSAGE_ENCODING = "protobuf"
#: Largest payload `decode` accepts at all (checked before parsing).
MAX_PAYLOAD_BYTES = 4 * MAX_ARRAY_BYTES

_F32 = np.dtype("<f4")
_U8 = np.dtype("u1")

#: Key kind (`protocol.keys.parse(key).kind`) -> message class carried on that key.
MESSAGE_FOR_KIND: dict[str, type[Message]] = {
    "skeleton": SkeletonFrame,
    "external": SkeletonFrame,
    "forecast": Forecast,
    "intent": Intent,
    "target": JointTarget,
    "command": JointCommand,
    "state": JointState,
    "stats": ServiceStats,
}


@dataclass(frozen=True)
class McapSchema:
    """What `mcap.writer.Writer.register_schema(name=, encoding=, data=)` needs."""

    name: str
    encoding: str
    data: bytes


# --------------------------------------------------------------------------- arrays
def _f32_bytes(arr: np.ndarray) -> bytes:
    return np.ascontiguousarray(arr, dtype=_F32).tobytes()


def _f32_array(field_name: str, data: bytes, shape: tuple[int, ...]) -> np.ndarray:
    """Wire bytes -> writable float32 array of `shape`, after checking the byte count."""
    count = 1
    for s in shape:
        count *= s
    if count * 4 > MAX_ARRAY_BYTES:
        raise ProtocolError(field_name, f"shape {shape} exceeds {MAX_ARRAY_BYTES} bytes")
    if len(data) != count * 4:
        raise ProtocolError(field_name, f"{len(data)} bytes do not hold float32 shape {shape} ({count * 4} bytes)")
    arr = np.frombuffer(data, dtype=_F32).reshape(shape)
    if not np.isfinite(arr).all():
        raise ProtocolError(field_name, "contains NaN or Inf")
    return arr.astype(np.float32)  # native, writable copy


def _bool_array(field_name: str, data: bytes, n: int) -> np.ndarray:
    if len(data) != n:
        raise ProtocolError(field_name, f"{len(data)} bytes, expected {n} (one 0/1 byte per joint)")
    raw = np.frombuffer(data, dtype=_U8)
    if (raw > 1).any():
        raise ProtocolError(field_name, "bytes must be 0 or 1")
    return raw.astype(np.bool_)


def _count(field_name: str, value: int, low: int, high: int, what: str) -> int:
    if not low <= value <= high:
        raise ProtocolError(field_name, f"{what} = {value} out of range [{low}, {high}]")
    return value


# --------------------------------------------------------------------------- per message
def _enc_skeleton(m: SkeletonFrame) -> pb.SkeletonFrame:
    return pb.SkeletonFrame(
        version=WIRE_VERSION, scene=m.scene, person=m.person, layout=m.layout,
        num_joints=m.joints.shape[0], joints=_f32_bytes(m.joints), capture_time_ns=m.capture_time_ns,
        seq=m.seq, valid=b"" if m.valid is None else np.ascontiguousarray(m.valid, dtype=_U8).tobytes(),
        confidence=b"" if m.confidence is None else _f32_bytes(m.confidence), source=m.source,
        source_id=m.source_id,
    )


def _dec_skeleton(p: pb.SkeletonFrame) -> SkeletonFrame:
    n = get_layout(p.layout).num_joints
    if p.num_joints != n:
        raise ProtocolError("num_joints", f"{p.num_joints} joints, layout {p.layout} has {n}")
    return SkeletonFrame(
        scene=p.scene, person=p.person, layout=p.layout, joints=_f32_array("joints", p.joints, (n, 3)),
        capture_time_ns=p.capture_time_ns, seq=p.seq,
        valid=_bool_array("valid", p.valid, n) if p.valid else None,
        confidence=_f32_array("confidence", p.confidence, (n,)) if p.confidence else None,
        source=p.source, source_id=p.source_id,
    )


def _enc_forecast(m: Forecast) -> pb.Forecast:
    return pb.Forecast(
        version=WIRE_VERSION, scene=m.scene, persons=m.persons, fps=m.fps, horizon=m.joints.shape[1],
        num_joints=m.joints.shape[2], joints=_f32_bytes(m.joints), model_id=m.model_id,
        input_capture_time_ns=m.input_capture_time_ns, seq=m.seq, intent=m.intent,
        timings_ms=m.timings_ms, published_time_ns=m.published_time_ns,
    )


def _dec_forecast(p: pb.Forecast) -> Forecast:
    persons = _count("persons", len(p.persons), 1, MAX_PERSONS, "number of persons P")
    horizon = _count("horizon", p.horizon, 1, MAX_FRAMES, "horizon H")
    j = INTERGEN22.num_joints
    if p.num_joints != j:
        raise ProtocolError("num_joints", f"{p.num_joints} joints, forecasts are intergen22 ({j})")
    return Forecast(
        scene=p.scene, persons=list(p.persons), fps=p.fps,
        joints=_f32_array("joints", p.joints, (persons, horizon, j, 3)), model_id=p.model_id,
        input_capture_time_ns=p.input_capture_time_ns, seq=p.seq, intent=p.intent,
        timings_ms=dict(p.timings_ms), published_time_ns=p.published_time_ns,
    )


def _enc_intent(m: Intent) -> pb.Intent:
    return pb.Intent(version=WIRE_VERSION, scene=m.scene, text=m.text, issued_time_ns=m.issued_time_ns, source=m.source)


def _dec_intent(p: pb.Intent) -> Intent:
    return Intent(scene=p.scene, text=p.text, issued_time_ns=p.issued_time_ns, source=p.source)


def _enc_target(m: JointTarget) -> pb.JointTarget:
    return pb.JointTarget(
        version=WIRE_VERSION, robot=m.robot, scene=m.scene, person=m.person, joint_names=m.joint_names,
        fps=m.fps, horizon=m.positions.shape[0], positions=_f32_bytes(m.positions), start_time_ns=m.start_time_ns,
        input_capture_time_ns=m.input_capture_time_ns, clamped=m.clamped, timings_ms=m.timings_ms,
    )


def _dec_target(p: pb.JointTarget) -> JointTarget:
    j = _count("joint_names", len(p.joint_names), 1, MAX_ROBOT_JOINTS, "number of joints J")
    horizon = _count("horizon", p.horizon, 1, MAX_FRAMES, "horizon H")
    return JointTarget(
        robot=p.robot, scene=p.scene, person=p.person, joint_names=list(p.joint_names), fps=p.fps,
        positions=_f32_array("positions", p.positions, (horizon, j)), start_time_ns=p.start_time_ns,
        input_capture_time_ns=p.input_capture_time_ns, clamped=p.clamped, timings_ms=dict(p.timings_ms),
    )


def _enc_command(m: JointCommand) -> pb.JointCommand:
    return pb.JointCommand(
        version=WIRE_VERSION, robot=m.robot, joint_names=m.joint_names, positions=_f32_bytes(m.positions),
        velocities=_f32_bytes(m.velocities), accelerations=_f32_bytes(m.accelerations), stamp_ns=m.stamp_ns,
        input_capture_time_ns=m.input_capture_time_ns, seq=m.seq, stopping=m.stopping,
    )


def _dec_command(p: pb.JointCommand) -> JointCommand:
    j = _count("joint_names", len(p.joint_names), 1, MAX_ROBOT_JOINTS, "number of joints J")
    return JointCommand(
        robot=p.robot, joint_names=list(p.joint_names), positions=_f32_array("positions", p.positions, (j,)),
        velocities=_f32_array("velocities", p.velocities, (j,)),
        accelerations=_f32_array("accelerations", p.accelerations, (j,)), stamp_ns=p.stamp_ns,
        input_capture_time_ns=p.input_capture_time_ns, seq=p.seq, stopping=p.stopping,
    )


def _enc_state(m: JointState) -> pb.JointState:
    return pb.JointState(
        version=WIRE_VERSION, robot=m.robot, joint_names=m.joint_names, positions=_f32_bytes(m.positions),
        velocities=b"" if m.velocities is None else _f32_bytes(m.velocities),
        efforts=b"" if m.efforts is None else _f32_bytes(m.efforts), stamp_ns=m.stamp_ns, seq=m.seq,
        source=m.source, command_seq=m.command_seq, input_capture_time_ns=m.input_capture_time_ns,
    )


def _dec_state(p: pb.JointState) -> JointState:
    j = _count("joint_names", len(p.joint_names), 1, MAX_ROBOT_JOINTS, "number of joints J")
    return JointState(
        robot=p.robot, joint_names=list(p.joint_names), positions=_f32_array("positions", p.positions, (j,)),
        velocities=_f32_array("velocities", p.velocities, (j,)) if p.velocities else None,
        efforts=_f32_array("efforts", p.efforts, (j,)) if p.efforts else None, stamp_ns=p.stamp_ns, seq=p.seq,
        source=p.source, command_seq=p.command_seq, input_capture_time_ns=p.input_capture_time_ns,
    )


def _enc_stats(m: ServiceStats) -> pb.ServiceStats:
    out = pb.ServiceStats(
        version=WIRE_VERSION, service=m.service, stamp_ns=m.stamp_ns, uptime_s=m.uptime_s,
        rates_hz=m.rates_hz, counters=m.counters,
    )
    for key, s in m.latency_ms.items():
        out.latency_ms[key].CopyFrom(pb.LatencySummary(p50=s.p50, p99=s.p99, max=s.max, count=s.count))
    return out


def _dec_stats(p: pb.ServiceStats) -> ServiceStats:
    latency: dict[str, LatencySummary] = {}
    for key, s in p.latency_ms.items():
        try:
            latency[key] = LatencySummary(p50=s.p50, p99=s.p99, max=s.max, count=s.count)
        except ProtocolError as exc:
            raise ProtocolError(f"latency_ms[{key}].{exc.field}", exc.reason) from None
    return ServiceStats(
        service=p.service, stamp_ns=p.stamp_ns, uptime_s=p.uptime_s, rates_hz=dict(p.rates_hz),
        counters=dict(p.counters), latency_ms=latency,
    )


_Codec = tuple[type[PbMessage], Callable[[Any], PbMessage], Callable[[Any], Message]]
_CODECS: dict[type[Message], _Codec] = {
    SkeletonFrame: (pb.SkeletonFrame, _enc_skeleton, _dec_skeleton),
    Forecast: (pb.Forecast, _enc_forecast, _dec_forecast),
    Intent: (pb.Intent, _enc_intent, _dec_intent),
    JointTarget: (pb.JointTarget, _enc_target, _dec_target),
    JointCommand: (pb.JointCommand, _enc_command, _dec_command),
    JointState: (pb.JointState, _enc_state, _dec_state),
    ServiceStats: (pb.ServiceStats, _enc_stats, _dec_stats),
}


def _codec(cls: Any) -> _Codec:
    try:
        return _CODECS[cls]
    except (KeyError, TypeError):
        known = ", ".join(c.__name__ for c in _CODECS)
        raise ProtocolError("message", f"{cls!r} is not a wire message; known: {known}") from None


# --------------------------------------------------------------------------- public API
def encode(msg: Message) -> bytes:
    """Validate `msg` (it may have been mutated since construction) and serialise it."""
    _, enc, _ = _codec(type(msg))
    msg.validate()
    return enc(msg).SerializeToString()


def decode(cls: type[M], payload: bytes | bytearray | memoryview) -> M:
    """Parse and validate `payload` as a `cls`; raises only `ProtocolError`."""
    pb_cls, _, dec = _codec(cls)
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise ProtocolError("payload", f"expected bytes, got {type(payload).__name__}")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError("payload", f"{len(payload)} bytes, at most {MAX_PAYLOAD_BYTES} allowed")
    parsed = pb_cls()
    try:
        parsed.ParseFromString(bytes(payload))
    except Exception as exc:  # DecodeError, or anything the parser raises on hostile input
        raise ProtocolError("payload", f"not a valid {pb_cls.DESCRIPTOR.full_name}: {exc}") from None
    if parsed.version != WIRE_VERSION:
        raise ProtocolError(
            "version", f"{pb_cls.DESCRIPTOR.full_name} version {parsed.version}, this decoder reads {WIRE_VERSION}"
        )
    try:
        return dec(parsed)  # type: ignore[return-value]
    except ProtocolError:
        raise
    except Exception as exc:  # a decoder bug must not escape as another type; tests look for this reason
        raise ProtocolError("payload", f"internal decode error on {cls.__name__}: {exc!r}") from exc


def decode_key(key: str, payload: bytes | bytearray | memoryview) -> Message:
    """Decode a payload by the kind of the key it arrived on (recorder, replay, monitor)."""
    kind = parse_key(key).kind
    if kind not in MESSAGE_FOR_KIND:
        raise ProtocolError("key", f"{key!r} ({kind}) carries no message")
    return decode(MESSAGE_FOR_KIND[kind], payload)


@functools.cache
def _file_descriptor_set() -> bytes:
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(file_desc: Any) -> None:  # dependencies first, as protoc emits them
        if file_desc.name in seen:
            return
        seen.add(file_desc.name)
        for dep in file_desc.dependencies:
            add(dep)
        proto = fds.file.add()
        file_desc.CopyToProto(proto)

    add(pb.DESCRIPTOR)
    return fds.SerializeToString()


def schema(cls: type[Message]) -> McapSchema:
    """The MCAP schema record of `cls`: protobuf full name + serialised FileDescriptorSet."""
    pb_cls, _, _ = _codec(cls)
    return McapSchema(name=pb_cls.DESCRIPTOR.full_name, encoding="protobuf", data=_file_descriptor_set())
