from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SkeletonFrame(_message.Message):
    __slots__ = ("version", "scene", "person", "layout", "num_joints", "joints", "capture_time_ns", "seq", "valid", "confidence", "source", "source_id")
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SCENE_FIELD_NUMBER: _ClassVar[int]
    PERSON_FIELD_NUMBER: _ClassVar[int]
    LAYOUT_FIELD_NUMBER: _ClassVar[int]
    NUM_JOINTS_FIELD_NUMBER: _ClassVar[int]
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    CAPTURE_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    VALID_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    SOURCE_ID_FIELD_NUMBER: _ClassVar[int]
    version: int
    scene: str
    person: str
    layout: str
    num_joints: int
    joints: bytes
    capture_time_ns: int
    seq: int
    valid: bytes
    confidence: bytes
    source: str
    source_id: str
    def __init__(self, version: _Optional[int] = ..., scene: _Optional[str] = ..., person: _Optional[str] = ..., layout: _Optional[str] = ..., num_joints: _Optional[int] = ..., joints: _Optional[bytes] = ..., capture_time_ns: _Optional[int] = ..., seq: _Optional[int] = ..., valid: _Optional[bytes] = ..., confidence: _Optional[bytes] = ..., source: _Optional[str] = ..., source_id: _Optional[str] = ...) -> None: ...

class Forecast(_message.Message):
    __slots__ = ("version", "scene", "persons", "fps", "horizon", "num_joints", "joints", "model_id", "input_capture_time_ns", "seq", "intent", "timings_ms", "published_time_ns")
    class TimingsMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SCENE_FIELD_NUMBER: _ClassVar[int]
    PERSONS_FIELD_NUMBER: _ClassVar[int]
    FPS_FIELD_NUMBER: _ClassVar[int]
    HORIZON_FIELD_NUMBER: _ClassVar[int]
    NUM_JOINTS_FIELD_NUMBER: _ClassVar[int]
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    INPUT_CAPTURE_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    INTENT_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_MS_FIELD_NUMBER: _ClassVar[int]
    PUBLISHED_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    version: int
    scene: str
    persons: _containers.RepeatedScalarFieldContainer[str]
    fps: float
    horizon: int
    num_joints: int
    joints: bytes
    model_id: str
    input_capture_time_ns: int
    seq: int
    intent: str
    timings_ms: _containers.ScalarMap[str, float]
    published_time_ns: int
    def __init__(self, version: _Optional[int] = ..., scene: _Optional[str] = ..., persons: _Optional[_Iterable[str]] = ..., fps: _Optional[float] = ..., horizon: _Optional[int] = ..., num_joints: _Optional[int] = ..., joints: _Optional[bytes] = ..., model_id: _Optional[str] = ..., input_capture_time_ns: _Optional[int] = ..., seq: _Optional[int] = ..., intent: _Optional[str] = ..., timings_ms: _Optional[_Mapping[str, float]] = ..., published_time_ns: _Optional[int] = ...) -> None: ...

class Intent(_message.Message):
    __slots__ = ("version", "scene", "text", "issued_time_ns", "source")
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SCENE_FIELD_NUMBER: _ClassVar[int]
    TEXT_FIELD_NUMBER: _ClassVar[int]
    ISSUED_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    version: int
    scene: str
    text: str
    issued_time_ns: int
    source: str
    def __init__(self, version: _Optional[int] = ..., scene: _Optional[str] = ..., text: _Optional[str] = ..., issued_time_ns: _Optional[int] = ..., source: _Optional[str] = ...) -> None: ...

class JointTarget(_message.Message):
    __slots__ = ("version", "robot", "scene", "person", "joint_names", "fps", "horizon", "positions", "start_time_ns", "input_capture_time_ns", "clamped", "timings_ms")
    class TimingsMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    VERSION_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    SCENE_FIELD_NUMBER: _ClassVar[int]
    PERSON_FIELD_NUMBER: _ClassVar[int]
    JOINT_NAMES_FIELD_NUMBER: _ClassVar[int]
    FPS_FIELD_NUMBER: _ClassVar[int]
    HORIZON_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_FIELD_NUMBER: _ClassVar[int]
    START_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    INPUT_CAPTURE_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    CLAMPED_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_MS_FIELD_NUMBER: _ClassVar[int]
    version: int
    robot: str
    scene: str
    person: str
    joint_names: _containers.RepeatedScalarFieldContainer[str]
    fps: float
    horizon: int
    positions: bytes
    start_time_ns: int
    input_capture_time_ns: int
    clamped: int
    timings_ms: _containers.ScalarMap[str, float]
    def __init__(self, version: _Optional[int] = ..., robot: _Optional[str] = ..., scene: _Optional[str] = ..., person: _Optional[str] = ..., joint_names: _Optional[_Iterable[str]] = ..., fps: _Optional[float] = ..., horizon: _Optional[int] = ..., positions: _Optional[bytes] = ..., start_time_ns: _Optional[int] = ..., input_capture_time_ns: _Optional[int] = ..., clamped: _Optional[int] = ..., timings_ms: _Optional[_Mapping[str, float]] = ...) -> None: ...

class JointCommand(_message.Message):
    __slots__ = ("version", "robot", "joint_names", "positions", "velocities", "accelerations", "stamp_ns", "input_capture_time_ns", "seq", "stopping")
    VERSION_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    JOINT_NAMES_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_FIELD_NUMBER: _ClassVar[int]
    VELOCITIES_FIELD_NUMBER: _ClassVar[int]
    ACCELERATIONS_FIELD_NUMBER: _ClassVar[int]
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    INPUT_CAPTURE_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    STOPPING_FIELD_NUMBER: _ClassVar[int]
    version: int
    robot: str
    joint_names: _containers.RepeatedScalarFieldContainer[str]
    positions: bytes
    velocities: bytes
    accelerations: bytes
    stamp_ns: int
    input_capture_time_ns: int
    seq: int
    stopping: bool
    def __init__(self, version: _Optional[int] = ..., robot: _Optional[str] = ..., joint_names: _Optional[_Iterable[str]] = ..., positions: _Optional[bytes] = ..., velocities: _Optional[bytes] = ..., accelerations: _Optional[bytes] = ..., stamp_ns: _Optional[int] = ..., input_capture_time_ns: _Optional[int] = ..., seq: _Optional[int] = ..., stopping: _Optional[bool] = ...) -> None: ...

class JointState(_message.Message):
    __slots__ = ("version", "robot", "joint_names", "positions", "velocities", "efforts", "stamp_ns", "seq", "source", "command_seq", "input_capture_time_ns")
    VERSION_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    JOINT_NAMES_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_FIELD_NUMBER: _ClassVar[int]
    VELOCITIES_FIELD_NUMBER: _ClassVar[int]
    EFFORTS_FIELD_NUMBER: _ClassVar[int]
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    COMMAND_SEQ_FIELD_NUMBER: _ClassVar[int]
    INPUT_CAPTURE_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    version: int
    robot: str
    joint_names: _containers.RepeatedScalarFieldContainer[str]
    positions: bytes
    velocities: bytes
    efforts: bytes
    stamp_ns: int
    seq: int
    source: str
    command_seq: int
    input_capture_time_ns: int
    def __init__(self, version: _Optional[int] = ..., robot: _Optional[str] = ..., joint_names: _Optional[_Iterable[str]] = ..., positions: _Optional[bytes] = ..., velocities: _Optional[bytes] = ..., efforts: _Optional[bytes] = ..., stamp_ns: _Optional[int] = ..., seq: _Optional[int] = ..., source: _Optional[str] = ..., command_seq: _Optional[int] = ..., input_capture_time_ns: _Optional[int] = ...) -> None: ...

class LatencySummary(_message.Message):
    __slots__ = ("p50", "p99", "max", "count")
    P50_FIELD_NUMBER: _ClassVar[int]
    P99_FIELD_NUMBER: _ClassVar[int]
    MAX_FIELD_NUMBER: _ClassVar[int]
    COUNT_FIELD_NUMBER: _ClassVar[int]
    p50: float
    p99: float
    max: float
    count: int
    def __init__(self, p50: _Optional[float] = ..., p99: _Optional[float] = ..., max: _Optional[float] = ..., count: _Optional[int] = ...) -> None: ...

class ServiceStats(_message.Message):
    __slots__ = ("version", "service", "stamp_ns", "uptime_s", "rates_hz", "counters", "latency_ms")
    class RatesHzEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    class CountersEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    class LatencyMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: LatencySummary
        def __init__(self, key: _Optional[str] = ..., value: _Optional[_Union[LatencySummary, _Mapping]] = ...) -> None: ...
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SERVICE_FIELD_NUMBER: _ClassVar[int]
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    UPTIME_S_FIELD_NUMBER: _ClassVar[int]
    RATES_HZ_FIELD_NUMBER: _ClassVar[int]
    COUNTERS_FIELD_NUMBER: _ClassVar[int]
    LATENCY_MS_FIELD_NUMBER: _ClassVar[int]
    version: int
    service: str
    stamp_ns: int
    uptime_s: float
    rates_hz: _containers.ScalarMap[str, float]
    counters: _containers.ScalarMap[str, int]
    latency_ms: _containers.MessageMap[str, LatencySummary]
    def __init__(self, version: _Optional[int] = ..., service: _Optional[str] = ..., stamp_ns: _Optional[int] = ..., uptime_s: _Optional[float] = ..., rates_hz: _Optional[_Mapping[str, float]] = ..., counters: _Optional[_Mapping[str, int]] = ..., latency_ms: _Optional[_Mapping[str, LatencySummary]] = ...) -> None: ...
