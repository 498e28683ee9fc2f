"""The messages of the wire contract, as plain dataclasses.

Services build and consume these; `protocol.codec` turns them into bytes and back. Every
message validates itself on construction (and again on encode, since dataclasses are
mutable), so a malformed message is rejected where it is made, with a `ProtocolError` naming
the field, instead of surfacing as a confusing failure in another process.

Arrays are float32 numpy arrays (booleans for validity masks); names that appear in key
expressions (scene, person, robot, service) must be valid key chunks. Caps bound what one
message may carry so that a garbage or hostile payload cannot make a decoder allocate
gigabytes.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Mapping

import numpy as np

from protocol.errors import ProtocolError
from protocol.keys import check_chunk
from protocol.layouts import INTERGEN22, get_layout

#: Wire version of every message in this module; a decoder refuses anything else.
WIRE_VERSION = 1

MAX_PERSONS = 64
MAX_FRAMES = 10_000
MAX_ROBOT_JOINTS = 256
MAX_ARRAY_BYTES = 1 << 20  # per array: 1 MiB, ~45 s of 2-person intergen22 forecast at 30 Hz
MAX_NAME_CHARS = 128  # scene/person/robot/service/joint/map-key names
MAX_TEXT_CHARS = 4096  # intent text, model id, source
MAX_MAP_ENTRIES = 256
MAX_FPS = 10_000.0
_INT64_MAX = (1 << 63) - 1
_UINT32_MAX = (1 << 32) - 1
_UINT64_MAX = (1 << 64) - 1


# --------------------------------------------------------------------------- field checks
def _name(field_name: str, value: Any) -> str:
    """A name that is also a key chunk (non-empty, no key-expression syntax)."""
    check_chunk(field_name, value)
    if len(value) > MAX_NAME_CHARS:
        raise ProtocolError(field_name, f"longer than {MAX_NAME_CHARS} characters")
    if not value.isprintable():
        raise ProtocolError(field_name, f"{value!r} contains non-printable characters")
    return value


def _label(field_name: str, value: Any) -> str:
    """A non-empty label that is not part of a key (joint names, map keys)."""
    if not isinstance(value, str) or not value:
        raise ProtocolError(field_name, f"must be a non-empty string, got {value!r}")
    if len(value) > MAX_NAME_CHARS:
        raise ProtocolError(field_name, f"longer than {MAX_NAME_CHARS} characters")
    return _utf8(field_name, value)


def _utf8(field_name: str, value: str) -> str:
    """Protobuf strings are UTF-8: lone surrogates would fail deep inside the encoder."""
    if not value.isascii():
        try:
            value.encode("utf-8")
        except UnicodeEncodeError as exc:
            raise ProtocolError(field_name, f"not encodable as UTF-8: {exc.reason} at {exc.start}") from None
    return value


def _text(field_name: str, value: Any) -> str:
    """Free text, possibly empty."""
    if not isinstance(value, str):
        raise ProtocolError(field_name, f"must be a string, got {type(value).__name__}")
    if len(value) > MAX_TEXT_CHARS:
        raise ProtocolError(field_name, f"longer than {MAX_TEXT_CHARS} characters")
    return _utf8(field_name, value)


def _uint(field_name: str, value: Any, upper: int) -> int:
    if isinstance(value, bool):
        raise ProtocolError(field_name, "must be an integer, got a bool")
    try:
        value = operator.index(value)
    except TypeError:
        raise ProtocolError(field_name, f"must be an integer, got {type(value).__name__}") from None
    if not 0 <= value <= upper:
        raise ProtocolError(field_name, f"{value} out of range [0, {upper}]")
    return value


def _time_ns(field_name: str, value: Any) -> int:
    return _uint(field_name, value, _INT64_MAX)


def _real(field_name: str, value: Any, low: float = 0.0, high: float = math.inf, low_open: bool = False) -> float:
    if isinstance(value, bool):
        raise ProtocolError(field_name, "must be a number, got a bool")
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ProtocolError(field_name, f"must be a number, got {type(value).__name__}") from None
    if not math.isfinite(value):
        raise ProtocolError(field_name, f"must be finite, got {value}")
    if value < low or (low_open and value == low) or value > high:
        interval = f"{'(' if low_open else '['}{low}, {high}]"
        raise ProtocolError(field_name, f"{value} out of range {interval}")
    return value


def _names(field_name: str, values: Any, check, max_count: int) -> list[str]:
    if not isinstance(values, (list, tuple)):
        raise ProtocolError(field_name, f"must be a list of strings, got {type(values).__name__}")
    out = [check(f"{field_name}[{i}]", v) for i, v in enumerate(values)]
    if not out:
        raise ProtocolError(field_name, "must not be empty")
    if len(out) > max_count:
        raise ProtocolError(field_name, f"{len(out)} entries, at most {max_count} allowed")
    if len(set(out)) != len(out):
        raise ProtocolError(field_name, f"names must be unique, got {out}")
    return out


def _array(field_name: str, value: Any, dtype: type = np.float32) -> np.ndarray:
    """Coerce to a numpy array of `dtype`; float arrays must be finite."""
    if value is None:
        raise ProtocolError(field_name, "is required")
    try:
        with np.errstate(over="ignore", invalid="ignore"):  # overflow to inf is reported below
            arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ProtocolError(field_name, f"not convertible to {np.dtype(dtype).name}: {exc}") from None
    if arr.nbytes > MAX_ARRAY_BYTES:
        raise ProtocolError(field_name, f"{arr.nbytes} bytes, at most {MAX_ARRAY_BYTES} allowed")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise ProtocolError(field_name, "contains NaN or Inf")
    return arr


def _shape(field_name: str, arr: np.ndarray, expected: tuple[int | None, ...], what: str) -> None:
    if arr.ndim != len(expected) or any(e is not None and s != e for s, e in zip(arr.shape, expected)):
        raise ProtocolError(field_name, f"expected shape {what}, got {arr.shape}")


def _extent(field_name: str, size: int, low: int, high: int, what: str) -> None:
    if not low <= size <= high:
        raise ProtocolError(field_name, f"{what} = {size} out of range [{low}, {high}]")


def _real_map(field_name: str, value: Any) -> dict[str, float]:
    if not isinstance(value, Mapping):
        raise ProtocolError(field_name, f"must be a dict, got {type(value).__name__}")
    if len(value) > MAX_MAP_ENTRIES:
        raise ProtocolError(field_name, f"{len(value)} entries, at most {MAX_MAP_ENTRIES} allowed")
    return {_label(f"{field_name} key", k): _real(f"{field_name}[{k}]", v) for k, v in value.items()}


def _count_map(field_name: str, value: Any) -> dict[str, int]:
    if not isinstance(value, Mapping):
        raise ProtocolError(field_name, f"must be a dict, got {type(value).__name__}")
    if len(value) > MAX_MAP_ENTRIES:
        raise ProtocolError(field_name, f"{len(value)} entries, at most {MAX_MAP_ENTRIES} allowed")
    return {_label(f"{field_name} key", k): _uint(f"{field_name}[{k}]", v, _UINT64_MAX) for k, v in value.items()}


# --------------------------------------------------------------------------- base
class Message:
    """Behaviour shared by every message: validation hook and bitwise equality.

    Equality compares arrays bit for bit (shape, dtype and bytes): what was sent is exactly
    what arrived, which is the property the wire tests check.
    """

    SCHEMA: ClassVar[str]  # protobuf full name, e.g. "echo_hri.v1.Forecast"

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:  # pragma: no cover - every subclass overrides
        raise NotImplementedError

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_same(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))  # type: ignore[arg-type]

    __hash__ = None  # type: ignore[assignment]  # mutable


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            return False
        return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()
    return a == b


# --------------------------------------------------------------------------- messages
@dataclass(eq=False)
class SkeletonFrame(Message):
    """One person's skeleton at one capture instant, in a named layout (`protocol.layouts`).

    joints: (N, 3) float32 metres, N = the layout's joint count.
    valid: optional (N,) bool, False where the source did not measure the joint.
    confidence: optional (N,) float32 in [0, 1] (tracker visibility/score).
    """

    SCHEMA: ClassVar[str] = "echo_hri.v1.SkeletonFrame"

    scene: str
    person: str
    layout: str
    joints: np.ndarray
    capture_time_ns: int
    seq: int
    valid: np.ndarray | None = None
    confidence: np.ndarray | None = None
    source: str = ""
    source_id: str = ""  # who publishes this person's frames; the forecaster keeps one per person

    def validate(self) -> None:
        self.scene = _name("scene", self.scene)
        self.person = _name("person", self.person)
        if not isinstance(self.layout, str):
            raise ProtocolError("layout", f"must be a layout name, got {type(self.layout).__name__}")
        n = get_layout(self.layout).num_joints
        self.joints = _array("joints", self.joints)
        _shape("joints", self.joints, (n, 3), f"({n}, 3) for layout {self.layout}")
        self.capture_time_ns = _time_ns("capture_time_ns", self.capture_time_ns)
        self.seq = _uint("seq", self.seq, _UINT64_MAX)
        if self.valid is not None:
            self.valid = _array("valid", self.valid, dtype=np.bool_)
            _shape("valid", self.valid, (n,), f"({n},) for layout {self.layout}")
        if self.confidence is not None:
            self.confidence = _array("confidence", self.confidence)
            _shape("confidence", self.confidence, (n,), f"({n},) for layout {self.layout}")
            if self.confidence.size and (self.confidence.min() < 0.0 or self.confidence.max() > 1.0):
                raise ProtocolError("confidence", "values must lie in [0, 1]")
        self.source = _text("source", self.source)
        self.source_id = _text("source_id", self.source_id)


@dataclass(eq=False)
class Forecast(Message):
    """The forecast of every person of a scene over the horizon, world coordinates.

    joints: (P, H, 22, 3) float32 metres in intergen22, P = len(persons).
    input_capture_time_ns: capture time of the newest frame the forecast used (for latency).
    timings_ms: time each stage spent, e.g. {"inference": 4.2}.
    """

    SCHEMA: ClassVar[str] = "echo_hri.v1.Forecast"

    scene: str
    persons: list[str]
    fps: float
    joints: np.ndarray
    model_id: str
    input_capture_time_ns: int
    seq: int
    intent: str = ""
    timings_ms: dict[str, float] = field(default_factory=dict)
    published_time_ns: int = 0

    @property
    def horizon(self) -> int:
        return int(self.joints.shape[1])

    def validate(self) -> None:
        self.scene = _name("scene", self.scene)
        self.persons = _names("persons", self.persons, _name, MAX_PERSONS)
        self.fps = _real("fps", self.fps, 0.0, MAX_FPS, low_open=True)
        self.joints = _array("joints", self.joints)
        p, j = len(self.persons), INTERGEN22.num_joints
        _shape("joints", self.joints, (p, None, j, 3), f"(P={p}, H, {j}, 3)")
        _extent("joints", self.joints.shape[1], 1, MAX_FRAMES, "horizon H")
        self.model_id = _text("model_id", self.model_id)
        self.input_capture_time_ns = _time_ns("input_capture_time_ns", self.input_capture_time_ns)
        self.seq = _uint("seq", self.seq, _UINT64_MAX)
        self.intent = _text("intent", self.intent)
        self.timings_ms = _real_map("timings_ms", self.timings_ms)
        self.published_time_ns = _time_ns("published_time_ns", self.published_time_ns)


@dataclass(eq=False)
class Intent(Message):
    """A free-text intent for a scene ("shake hands"); empty text clears the intent."""

    SCHEMA: ClassVar[str] = "echo_hri.v1.Intent"

    scene: str
    text: str
    issued_time_ns: int
    source: str = ""

    def validate(self) -> None:
        self.scene = _name("scene", self.scene)
        self.text = _text("text", self.text)
        self.issued_time_ns = _time_ns("issued_time_ns", self.issued_time_ns)
        self.source = _text("source", self.source)


@dataclass(eq=False)
class JointTarget(Message):
    """A robot joint trajectory over the forecast horizon, for the person it stands in for.

    positions: (H, J) float32, J = len(joint_names); frame k is due at
    start_time_ns + k / fps seconds. clamped: how many values were clamped to joint limits.
    """

    SCHEMA: ClassVar[str] = "echo_hri.v1.JointTarget"

    robot: str
    scene: str
    person: str
    joint_names: list[str]
    fps: float
    positions: np.ndarray
    start_time_ns: int
    input_capture_time_ns: int
    clamped: int = 0
    timings_ms: dict[str, float] = field(default_factory=dict)

    def validate(self) -> None:
        self.robot = _name("robot", self.robot)
        self.scene = _name("scene", self.scene)
        self.person = _name("person", self.person)
        self.joint_names = _names("joint_names", self.joint_names, _label, MAX_ROBOT_JOINTS)
        self.fps = _real("fps", self.fps, 0.0, MAX_FPS, low_open=True)
        self.positions = _array("positions", self.positions)
        j = len(self.joint_names)
        _shape("positions", self.positions, (None, j), f"(H, J={j})")
        _extent("positions", self.positions.shape[0], 1, MAX_FRAMES, "horizon H")
        self.start_time_ns = _time_ns("start_time_ns", self.start_time_ns)
        self.input_capture_time_ns = _time_ns("input_capture_time_ns", self.input_capture_time_ns)
        self.clamped = _uint("clamped", self.clamped, _UINT32_MAX)
        self.timings_ms = _real_map("timings_ms", self.timings_ms)


@dataclass(eq=False)
class JointCommand(Message):
    """One control-rate command: positions, velocities, accelerations, each (J,) float32."""

    SCHEMA: ClassVar[str] = "echo_hri.v1.JointCommand"

    robot: str
    joint_names: list[str]
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    stamp_ns: int
    input_capture_time_ns: int
    seq: int
    stopping: bool = False

    def validate(self) -> None:
        self.robot = _name("robot", self.robot)
        self.joint_names = _names("joint_names", self.joint_names, _label, MAX_ROBOT_JOINTS)
        j = len(self.joint_names)
        for name in ("positions", "velocities", "accelerations"):
            arr = _array(name, getattr(self, name))
            _shape(name, arr, (j,), f"(J={j},)")
            setattr(self, name, arr)
        self.stamp_ns = _time_ns("stamp_ns", self.stamp_ns)
        self.input_capture_time_ns = _time_ns("input_capture_time_ns", self.input_capture_time_ns)
        self.seq = _uint("seq", self.seq, _UINT64_MAX)
        if not isinstance(self.stopping, (bool, np.bool_)):
            raise ProtocolError("stopping", f"must be a bool, got {type(self.stopping).__name__}")
        self.stopping = bool(self.stopping)


@dataclass(eq=False)
class JointState(Message):
    """A robot's measured joint state: positions (J,) float32; velocities/efforts (J,) float32
    or None where the source does not measure them.

    command_seq: ``JointCommand.seq`` in effect when the state was measured (0 = none yet), so a
    reader pairs measured with commanded positions (tracking error); input_capture_time_ns is
    that command's capture time (capture -> joint state latency).
    """

    SCHEMA: ClassVar[str] = "echo_hri.v1.JointState"

    robot: str
    joint_names: list[str]
    positions: np.ndarray
    stamp_ns: int
    seq: int
    velocities: np.ndarray | None = None
    efforts: np.ndarray | None = None
    source: str = ""
    command_seq: int = 0
    input_capture_time_ns: int = 0

    def validate(self) -> None:
        self.robot = _name("robot", self.robot)
        self.joint_names = _names("joint_names", self.joint_names, _label, MAX_ROBOT_JOINTS)
        j = len(self.joint_names)
        self.positions = _array("positions", self.positions)
        _shape("positions", self.positions, (j,), f"(J={j},)")
        for name in ("velocities", "efforts"):
            if getattr(self, name) is not None:
                arr = _array(name, getattr(self, name))
                _shape(name, arr, (j,), f"(J={j},)")
                setattr(self, name, arr)
        self.stamp_ns = _time_ns("stamp_ns", self.stamp_ns)
        self.seq = _uint("seq", self.seq, _UINT64_MAX)
        self.source = _text("source", self.source)
        self.command_seq = _uint("command_seq", self.command_seq, _UINT64_MAX)
        self.input_capture_time_ns = _time_ns("input_capture_time_ns", self.input_capture_time_ns)


@dataclass(eq=False)
class LatencySummary(Message):
    """Latency percentiles (ms) over the last reporting window; all zero when count = 0."""

    SCHEMA: ClassVar[str] = "echo_hri.v1.LatencySummary"

    p50: float
    p99: float
    max: float
    count: int

    def validate(self) -> None:
        self.p50 = _real("p50", self.p50)
        self.p99 = _real("p99", self.p99)
        self.max = _real("max", self.max)
        self.count = _uint("count", self.count, _UINT64_MAX)


@dataclass(eq=False)
class ServiceStats(Message):
    """A service's 1 Hz report: message rates, counters (drops, rejections), latencies."""

    SCHEMA: ClassVar[str] = "echo_hri.v1.ServiceStats"

    service: str
    stamp_ns: int
    uptime_s: float
    rates_hz: dict[str, float] = field(default_factory=dict)
    counters: dict[str, int] = field(default_factory=dict)
    latency_ms: dict[str, LatencySummary] = field(default_factory=dict)

    def validate(self) -> None:
        self.service = _name("service", self.service)
        self.stamp_ns = _time_ns("stamp_ns", self.stamp_ns)
        self.uptime_s = _real("uptime_s", self.uptime_s)
        self.rates_hz = _real_map("rates_hz", self.rates_hz)
        self.counters = _count_map("counters", self.counters)
        if not isinstance(self.latency_ms, Mapping):
            raise ProtocolError("latency_ms", f"must be a dict, got {type(self.latency_ms).__name__}")
        if len(self.latency_ms) > MAX_MAP_ENTRIES:
            raise ProtocolError("latency_ms", f"{len(self.latency_ms)} entries, at most {MAX_MAP_ENTRIES} allowed")
        out: dict[str, LatencySummary] = {}
        for key, summary in self.latency_ms.items():
            key = _label("latency_ms key", key)
            if not isinstance(summary, LatencySummary):
                raise ProtocolError(f"latency_ms[{key}]", f"must be a LatencySummary, got {type(summary).__name__}")
            try:
                summary.validate()
            except ProtocolError as exc:
                raise ProtocolError(f"latency_ms[{key}].{exc.field}", exc.reason) from None
            out[key] = summary
        self.latency_ms = out


#: Every top-level message (what travels on a key), in key-table order.
MESSAGES: tuple[type[Message], ...] = (SkeletonFrame, Forecast, Intent, JointTarget, JointCommand, JointState,
                                       ServiceStats)
