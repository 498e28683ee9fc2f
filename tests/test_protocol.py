"""Messages and codec: round trips, property tests, validation errors and decode fuzzing."""

from __future__ import annotations

import math
import string

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from protocol import codec
from protocol.codec import MESSAGE_FOR_KIND, decode, decode_key, encode
from protocol.errors import ProtocolError
from protocol.layouts import LAYOUTS
from protocol.messages import (
    MAX_ARRAY_BYTES,
    MAX_FRAMES,
    MAX_PERSONS,
    MESSAGES,
    Forecast,
    Intent,
    JointCommand,
    JointState,
    JointTarget,
    LatencySummary,
    ServiceStats,
    SkeletonFrame,
)
from protocol.schemas import echo_hri_pb2 as pb
from protocol import keys

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# --------------------------------------------------------------------------- strategies
names = st.text(string.ascii_letters + string.digits + "_-.", min_size=1, max_size=12)
labels = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), min_size=1, max_size=12)
texts = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=40)
times = st.integers(0, 2**63 - 1)
seqs = st.integers(0, 2**64 - 1)
fpss = st.floats(min_value=1e-3, max_value=10_000.0, allow_nan=False)
nonneg = st.floats(min_value=0.0, max_value=1e12, allow_nan=False, allow_infinity=False)
real_maps = st.dictionaries(labels, nonneg, max_size=4)
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


def f32_arrays(shape):
    return hnp.arrays(np.float32, shape, elements=f32)


def unique_lists(elements, min_size=1, max_size=4):
    return st.lists(elements, min_size=min_size, max_size=max_size, unique=True)


@st.composite
def skeleton_frames(draw):
    layout = draw(st.sampled_from(sorted(LAYOUTS)))
    n = LAYOUTS[layout].num_joints
    return SkeletonFrame(
        scene=draw(names), person=draw(names), layout=layout, joints=draw(f32_arrays((n, 3))),
        capture_time_ns=draw(times), seq=draw(seqs),
        valid=draw(st.none() | hnp.arrays(np.bool_, (n,))),
        confidence=draw(st.none() | hnp.arrays(np.float32, (n,), elements=st.floats(0.0, 1.0, width=32))),
        source=draw(texts),
    )


@st.composite
def forecasts(draw):
    persons = draw(unique_lists(names, 1, 3))
    horizon = draw(st.integers(1, 50))
    return Forecast(
        scene=draw(names), persons=persons, fps=draw(fpss),
        joints=draw(f32_arrays((len(persons), horizon, 22, 3))), model_id=draw(texts),
        input_capture_time_ns=draw(times), seq=draw(seqs), intent=draw(texts),
        timings_ms=draw(real_maps), published_time_ns=draw(times),
    )


@st.composite
def intents(draw):
    return Intent(scene=draw(names), text=draw(texts), issued_time_ns=draw(times), source=draw(texts))


@st.composite
def joint_targets(draw):
    joint_names = draw(unique_lists(labels, 1, 8))
    horizon = draw(st.integers(1, 50))
    return JointTarget(
        robot=draw(names), scene=draw(names), person=draw(names), joint_names=joint_names, fps=draw(fpss),
        positions=draw(f32_arrays((horizon, len(joint_names)))), start_time_ns=draw(times),
        input_capture_time_ns=draw(times), clamped=draw(st.integers(0, 2**32 - 1)), timings_ms=draw(real_maps),
    )


@st.composite
def joint_commands(draw):
    joint_names = draw(unique_lists(labels, 1, 8))
    j = len(joint_names)
    return JointCommand(
        robot=draw(names), joint_names=joint_names, positions=draw(f32_arrays((j,))),
        velocities=draw(f32_arrays((j,))), accelerations=draw(f32_arrays((j,))), stamp_ns=draw(times),
        input_capture_time_ns=draw(times), seq=draw(seqs), stopping=draw(st.booleans()),
    )


@st.composite
def joint_states(draw):
    joint_names = draw(unique_lists(labels, 1, 8))
    j = len(joint_names)
    return JointState(
        robot=draw(names), joint_names=joint_names, positions=draw(f32_arrays((j,))), stamp_ns=draw(times),
        seq=draw(seqs), velocities=draw(st.none() | f32_arrays((j,))), efforts=draw(st.none() | f32_arrays((j,))),
        source=draw(texts), command_seq=draw(seqs), input_capture_time_ns=draw(times),
    )


latency_summaries = st.builds(LatencySummary, nonneg, nonneg, nonneg, seqs)


@st.composite
def service_stats(draw):
    return ServiceStats(
        service=draw(names), stamp_ns=draw(times), uptime_s=draw(nonneg), rates_hz=draw(real_maps),
        counters=draw(st.dictionaries(labels, seqs, max_size=4)),
        latency_ms=draw(st.dictionaries(labels, latency_summaries, max_size=3)),
    )


STRATEGIES = {
    SkeletonFrame: skeleton_frames(), Forecast: forecasts(), Intent: intents(), JointTarget: joint_targets(),
    JointCommand: joint_commands(), JointState: joint_states(), ServiceStats: service_stats(),
}
any_message = st.one_of(*STRATEGIES.values())


def example_forecast(p: int = 2, h: int = 45) -> Forecast:
    rng = np.random.default_rng(0)
    return Forecast("s0", [f"p{i}" for i in range(p)], 30.0, rng.normal(size=(p, h, 22, 3)), "echo-test", 10, 3,
                    timings_ms={"inference": 4.5})


def example_skeleton(layout: str = "intergen22") -> SkeletonFrame:
    n = LAYOUTS[layout].num_joints
    rng = np.random.default_rng(1)
    return SkeletonFrame("s0", "p0", layout, rng.normal(size=(n, 3)), 123, 7, valid=np.ones(n, bool),
                         confidence=np.full(n, 0.5, np.float32), source="test")


def example_target() -> JointTarget:
    return JointTarget("tiago_dual", "s0", "p1", ["a", "b", "c"], 30.0, np.zeros((45, 3), np.float32), 5, 4)


def example_command() -> JointCommand:
    z = np.zeros(3, np.float32)
    return JointCommand("tiago_dual", ["a", "b", "c"], z, z, z, 9, 8, 1)


def example_state() -> JointState:
    z = np.zeros(3, np.float32)
    return JointState("tiago_dual", ["a", "b", "c"], z, 9, 1, velocities=z, source="sim", command_seq=4)


def pb_of(msg) -> object:
    """The protobuf message of a valid dataclass, to tamper with field by field."""
    cls = getattr(pb, type(msg).__name__)
    return cls.FromString(encode(msg))


def assert_rejected(cls, payload: bytes, field: str) -> ProtocolError:
    with pytest.raises(ProtocolError) as info:
        decode(cls, payload)
    assert info.value.field == field, f"expected field {field!r}, got {info.value}"
    return info.value


# --------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("cls", MESSAGES, ids=lambda c: c.__name__)
def test_every_message_round_trips_bit_for_bit(cls):
    @FAST
    @given(STRATEGIES[cls])
    def check(msg):
        payload = encode(msg)
        back = decode(cls, payload)
        assert back == msg
        for name, value in vars(msg).items():  # equality itself compares arrays bitwise; be explicit anyway
            if isinstance(value, np.ndarray):
                got = getattr(back, name)
                assert got.dtype == value.dtype and got.shape == value.shape
                assert got.tobytes() == value.tobytes()
                assert got.flags.writeable

    check()


def test_message_equality_is_bitwise():
    a = example_forecast()
    b = decode(Forecast, encode(a))
    assert a == b
    b.joints[0, 0, 0, 0] = np.nextafter(b.joints[0, 0, 0, 0], np.float32(np.inf))
    assert a != b


def test_forecast_values_survive_exactly():
    f = example_forecast(p=2, h=45)
    back = decode(Forecast, encode(f))
    assert back.joints.shape == (2, 45, 22, 3) and back.joints.dtype == np.float32
    np.testing.assert_array_equal(back.joints, f.joints)
    assert back.persons == ["p0", "p1"] and back.horizon == 45 and back.timings_ms == {"inference": 4.5}


def test_optional_skeleton_fields_stay_absent():
    n = LAYOUTS["sbu15"].num_joints
    frame = SkeletonFrame("s0", "p0", "sbu15", np.zeros((n, 3)), 1, 2)
    back = decode(SkeletonFrame, encode(frame))
    assert back.valid is None and back.confidence is None and back.source == ""


def test_construction_coerces_float64_to_float32():
    f = example_forecast()
    assert f.joints.dtype == np.float32


# --------------------------------------------------------------------------- validation
def test_wrong_version_is_rejected():
    for version in (0, 2, 99):
        p = pb_of(example_forecast())
        p.version = version
        err = assert_rejected(Forecast, p.SerializeToString(), "version")
        assert str(version) in err.reason


def test_message_of_another_type_is_rejected():
    # An Intent payload read as a Forecast parses (shared field numbers) but fails validation.
    with pytest.raises(ProtocolError):
        decode(Forecast, encode(Intent("s0", "wave", 1)))


def test_truncated_payloads_are_rejected_naming_a_field():
    payload = encode(example_forecast())
    for cut in (1, 10, 100, len(payload) // 2, len(payload) - 1):
        with pytest.raises(ProtocolError) as info:
            decode(Forecast, payload[:cut])
        assert info.value.field in {"payload", "version", "joints", "persons", "horizon", "num_joints", "scene"}


def test_forecast_shape_fields_are_checked():
    p = pb_of(example_forecast())
    p.num_joints = 21
    assert_rejected(Forecast, p.SerializeToString(), "num_joints")

    p = pb_of(example_forecast())
    p.horizon = 44  # bytes hold 45 frames
    assert_rejected(Forecast, p.SerializeToString(), "joints")

    p = pb_of(example_forecast())
    p.persons.append("p2")  # P=3 but bytes hold 2 persons
    assert_rejected(Forecast, p.SerializeToString(), "joints")

    p = pb_of(example_forecast())
    p.joints = p.joints[:-4]
    assert_rejected(Forecast, p.SerializeToString(), "joints")

    p = pb_of(example_forecast())
    del p.persons[:]
    assert_rejected(Forecast, p.SerializeToString(), "persons")

    p = pb_of(example_forecast())
    p.persons[1] = "p0"
    assert_rejected(Forecast, p.SerializeToString(), "persons")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_values_are_rejected(bad):
    p = pb_of(example_forecast())
    arr = np.frombuffer(p.joints, "<f4").copy()
    arr[17] = bad
    p.joints = arr.tobytes()
    assert_rejected(Forecast, p.SerializeToString(), "joints")

    c = pb_of(example_command())
    c.velocities = np.array([0, bad, 0], "<f4").tobytes()
    assert_rejected(JointCommand, c.SerializeToString(), "velocities")

    s = pb_of(ServiceStats("svc", 1, 1.0, latency_ms={"e2e": LatencySummary(1, 2, 3, 4)}))
    s.latency_ms["e2e"].p99 = bad
    assert_rejected(ServiceStats, s.SerializeToString(), "latency_ms[e2e].p99")

    f = pb_of(example_forecast())
    f.fps = bad
    assert_rejected(Forecast, f.SerializeToString(), "fps")

    with pytest.raises(ProtocolError) as info:
        Forecast("s0", ["p0"], 30.0, np.full((1, 2, 22, 3), bad), "m", 0, 0)
    assert info.value.field == "joints"


def test_skeleton_layout_and_joint_count_are_checked():
    p = pb_of(example_skeleton())
    p.layout = "openpose25"
    err = assert_rejected(SkeletonFrame, p.SerializeToString(), "layout")
    assert "openpose25" in err.reason

    p = pb_of(example_skeleton())
    p.layout = "sbu15"  # 22 joints of data, layout wants 15
    assert_rejected(SkeletonFrame, p.SerializeToString(), "num_joints")

    p = pb_of(example_skeleton("sbu15"))
    p.joints = p.joints + b"\0" * 12
    assert_rejected(SkeletonFrame, p.SerializeToString(), "joints")

    p = pb_of(example_skeleton())
    p.valid = b"\x01" * 21
    assert_rejected(SkeletonFrame, p.SerializeToString(), "valid")

    p = pb_of(example_skeleton())
    p.valid = b"\x02" * 22
    assert_rejected(SkeletonFrame, p.SerializeToString(), "valid")

    p = pb_of(example_skeleton())
    p.confidence = np.full(22, 1.5, "<f4").tobytes()
    assert_rejected(SkeletonFrame, p.SerializeToString(), "confidence")

    with pytest.raises(ProtocolError) as info:
        SkeletonFrame("s0", "p0", "mediapipe33", np.zeros((22, 3)), 0, 0)
    assert info.value.field == "joints" and "mediapipe33" in info.value.reason


@pytest.mark.parametrize(
    "cls, msg, field",
    [
        (SkeletonFrame, example_skeleton(), "scene"),
        (SkeletonFrame, example_skeleton(), "person"),
        (Forecast, example_forecast(), "scene"),
        (Intent, Intent("s0", "hi", 0), "scene"),
        (JointTarget, example_target(), "robot"),
        (JointTarget, example_target(), "person"),
        (JointCommand, example_command(), "robot"),
        (JointState, example_state(), "robot"),
        (ServiceStats, ServiceStats("svc", 0, 0.0), "service"),
    ],
)
def test_empty_or_key_breaking_names_are_rejected(cls, msg, field):
    for bad in ("", "a/b", "p*", "x y"):
        p = pb_of(msg)
        setattr(p, field, bad)
        assert_rejected(cls, p.SerializeToString(), field)


def test_joint_names_must_match_positions():
    p = pb_of(example_target())
    p.joint_names.append("d")
    assert_rejected(JointTarget, p.SerializeToString(), "positions")

    p = pb_of(example_target())
    p.joint_names[2] = "a"
    assert_rejected(JointTarget, p.SerializeToString(), "joint_names")

    c = pb_of(example_command())
    del c.joint_names[-1]
    assert_rejected(JointCommand, c.SerializeToString(), "positions")

    c = pb_of(example_command())
    c.joint_names[0] = ""
    assert_rejected(JointCommand, c.SerializeToString(), "joint_names[0]")


def test_size_caps_are_enforced_before_allocation():
    p = pb_of(example_forecast(p=1, h=1))
    p.horizon = MAX_FRAMES + 1
    assert_rejected(Forecast, p.SerializeToString(), "horizon")

    p = pb_of(example_forecast(p=1, h=1))
    p.persons.extend(f"q{i}" for i in range(MAX_PERSONS))
    assert_rejected(Forecast, p.SerializeToString(), "persons")

    p = pb_of(example_forecast(p=1, h=1))
    p.persons.extend(f"q{i}" for i in range(40))
    p.horizon = MAX_FRAMES  # 41 * 10000 * 22 * 3 * 4 bytes >> 1 MiB: refused from the shape alone
    assert_rejected(Forecast, p.SerializeToString(), "joints")

    t = pb_of(example_target())
    t.joint_names.extend(f"j{i}" for i in range(300))
    assert_rejected(JointTarget, t.SerializeToString(), "joint_names")

    with pytest.raises(ProtocolError) as info:
        decode(Intent, b"\0" * (codec.MAX_PAYLOAD_BYTES + 1))
    assert info.value.field == "payload"

    with pytest.raises(ProtocolError) as info:
        JointTarget("r", "s", "p", ["a"], 30.0, np.zeros((MAX_ARRAY_BYTES // 4 + 1, 1)), 0, 0)
    assert info.value.field == "positions"


def test_scalar_fields_are_checked():
    p = pb_of(example_forecast())
    p.fps = 0.0
    assert_rejected(Forecast, p.SerializeToString(), "fps")

    p = pb_of(example_forecast())
    p.input_capture_time_ns = -5
    assert_rejected(Forecast, p.SerializeToString(), "input_capture_time_ns")

    s = pb_of(ServiceStats("svc", 1, 1.0, rates_hz={"in": 30.0}))
    s.rates_hz["in"] = -1.0
    assert_rejected(ServiceStats, s.SerializeToString(), "rates_hz[in]")

    with pytest.raises(ProtocolError) as info:
        Intent("s0", "x" * 5000, 0)
    assert info.value.field == "text"
    with pytest.raises(ProtocolError) as info:
        Forecast("s0", ["p0"], 30.0, np.zeros((1, 1, 22, 3)), "m", 1.5, 0)  # float time
    assert info.value.field == "input_capture_time_ns"
    with pytest.raises(ProtocolError) as info:
        JointCommand("r", ["a"], [0], [0], [0], 0, 0, 0, stopping="yes")
    assert info.value.field == "stopping"


def test_encode_revalidates_mutated_messages():
    f = example_forecast()
    f.joints[0, 0, 0, 0] = np.nan
    with pytest.raises(ProtocolError) as info:
        encode(f)
    assert info.value.field == "joints"
    t = example_target()
    t.joint_names = ["a", "b"]
    with pytest.raises(ProtocolError) as info:
        encode(t)
    assert info.value.field == "positions"


def test_bad_arguments_to_the_codec():
    with pytest.raises(ProtocolError) as info:
        decode(dict, b"")
    assert info.value.field == "message"
    with pytest.raises(ProtocolError) as info:
        encode({"scene": "s0"})
    assert info.value.field == "message"
    with pytest.raises(ProtocolError) as info:
        decode(Intent, "not bytes")
    assert info.value.field == "payload"
    assert decode(Intent, bytearray(encode(Intent("s0", "wave", 3)))).text == "wave"
    assert decode(Intent, memoryview(encode(Intent("s0", "wave", 3)))).text == "wave"


def test_invalid_utf8_in_strings_is_rejected():
    p = pb_of(Intent("s0", "hi", 0))
    raw = p.SerializeToString().replace(b"hi", b"\xff\xfe")
    assert_rejected(Intent, raw, "payload")


# --------------------------------------------------------------------------- kinds and keys
def test_message_for_kind_covers_every_data_key():
    ns = "t"
    built = {
        keys.skeleton(ns, "s", "p"): SkeletonFrame, keys.external_skeleton(ns, "s", "p"): SkeletonFrame,
        keys.forecast(ns, "s"): Forecast, keys.intent(ns, "s"): Intent, keys.robot_target(ns, "r"): JointTarget,
        keys.robot_command(ns, "r"): JointCommand, keys.robot_state(ns, "r"): JointState,
        keys.stats(ns, "svc"): ServiceStats,
    }
    for key, cls in built.items():
        assert MESSAGE_FOR_KIND[keys.parse(key).kind] is cls
    assert set(MESSAGE_FOR_KIND.values()) == set(MESSAGES)
    assert "health" not in MESSAGE_FOR_KIND  # liveliness tokens carry no message


def test_decode_key_dispatches_on_the_key_kind():
    f = example_forecast()
    assert decode_key(keys.forecast("t", "s0"), encode(f)) == f
    with pytest.raises(ProtocolError) as info:
        decode_key(keys.health("t", "svc"), b"")
    assert info.value.field == "key"
    with pytest.raises(ProtocolError) as info:
        decode_key("not/a/key", b"")
    assert info.value.field == "key"


# --------------------------------------------------------------------------- fuzzing
def _assert_only_protocol_errors(cls, payload: bytes) -> None:
    try:
        msg = decode(cls, payload)
    except ProtocolError as exc:
        assert exc.field, "ProtocolError must name a field"
        assert not exc.reason.startswith("internal"), f"decoder bug surfaced: {exc}"
    else:  # rare: the bytes happen to form a valid message; it must then be a fully valid one
        assert isinstance(msg, cls)
        decode(cls, encode(msg))


@pytest.mark.parametrize("cls", MESSAGES, ids=lambda c: c.__name__)
def test_random_bytes_raise_only_protocol_error(cls):
    @settings(max_examples=150, deadline=None)
    @given(st.binary(max_size=300))
    def check(payload):
        _assert_only_protocol_errors(cls, payload)

    check()


@st.composite
def protobuf_looking(draw) -> bytes:
    """Random well-formed protobuf fields with version=1 (gets past the version check)."""
    out = bytearray(b"\x08\x01")
    for _ in range(draw(st.integers(0, 8))):
        number = draw(st.integers(1, 16))
        wire = draw(st.sampled_from([0, 2, 1, 5]))
        out += bytes([number << 3 | wire]) if number < 16 else bytes([(number << 3 | wire) | 0x80, 0x01])
        if wire == 0:
            out += bytes([draw(st.integers(0, 127))])
        elif wire == 2:
            body = draw(st.binary(max_size=40))
            out += bytes([len(body)]) + body
        else:
            out += draw(st.binary(min_size=8 if wire == 1 else 4, max_size=8 if wire == 1 else 4))
    return bytes(out)


@pytest.mark.parametrize("cls", MESSAGES, ids=lambda c: c.__name__)
def test_protobuf_shaped_garbage_raises_only_protocol_error(cls):
    @settings(max_examples=150, deadline=None)
    @given(protobuf_looking())
    def check(payload):
        _assert_only_protocol_errors(cls, payload)

    check()


@st.composite
def mutated(draw):
    msg = draw(any_message)
    payload = bytearray(encode(msg))
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "truncate", "insert", "delete", "overwrite"]))
        pos = draw(st.integers(0, max(len(payload) - 1, 0)))
        if op == "flip" and payload:
            payload[pos] ^= 1 << draw(st.integers(0, 7))
        elif op == "truncate":
            del payload[pos:]
        elif op == "insert":
            payload[pos:pos] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete":
            del payload[pos:pos + draw(st.integers(1, 8))]
        elif op == "overwrite" and payload:
            payload[pos] = draw(st.integers(0, 255))
    return type(msg), bytes(payload)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_mutated_valid_payloads_raise_only_protocol_error(case):
    cls, payload = case
    _assert_only_protocol_errors(cls, payload)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(any_message, st.sampled_from(MESSAGES))
def test_valid_payload_read_as_any_type_raises_only_protocol_error(msg, cls):
    _assert_only_protocol_errors(cls, encode(msg))


def test_finite_float32_extremes_round_trip():
    big = np.finfo(np.float32).max
    tiny = np.finfo(np.float32).smallest_subnormal
    arr = np.array([big, -big, tiny, -0.0, 0.0], np.float32)
    c = JointCommand("r", list("abcde"), arr, arr, arr, 0, 0, 0)
    back = decode(JointCommand, encode(c))
    assert back.positions.tobytes() == arr.tobytes()
    assert math.copysign(1.0, float(back.positions[3])) == -1.0


def test_errors_quoting_hostile_input_stay_short():
    p = pb_of(example_skeleton())
    p.layout = "x" * 100_000
    err = assert_rejected(SkeletonFrame, p.SerializeToString(), "layout")
    assert len(str(err)) < 400 and err.reason.endswith("…")
    with pytest.raises(ProtocolError) as info:
        keys.parse("echo/n/" + "y" * 100_000)
    assert len(str(info.value)) < 400


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=8), st.text(max_size=8), st.text(max_size=8))
def test_any_python_string_is_either_refused_at_construction_or_encodable(scene, text, label):
    """Including lone surrogates, which UTF-8 cannot carry."""
    builders = [
        lambda: Intent(scene, text, 0, source=text),
        lambda: JointCommand("r", [label], [0.0], [0.0], [0.0], 0, 0, 0),
        lambda: ServiceStats("svc", 0, 0.0, rates_hz={label: 1.0}),
    ]
    for build in builders:
        try:
            msg = build()
        except ProtocolError:
            continue
        assert decode(type(msg), encode(msg)) == msg


def test_lone_surrogates_are_refused_by_name():
    with pytest.raises(ProtocolError) as info:
        Intent("s0", "\ud800", 0)
    assert info.value.field == "text"
    with pytest.raises(ProtocolError) as info:
        JointCommand("r", ["a", "\udcff"], [0, 0], [0, 0], [0, 0], 0, 0, 0)
    assert info.value.field == "joint_names[1]"


wild_values = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(), st.text(max_size=6),
    st.binary(max_size=6), st.lists(st.text(max_size=4), max_size=3),
    st.dictionaries(st.text(max_size=4), st.one_of(st.floats(), st.integers(-5, 5), st.text(max_size=2)), max_size=2),
    hnp.arrays(st.sampled_from([np.float32, np.float64, np.int64, np.bool_]),
               hnp.array_shapes(min_dims=0, max_dims=4, max_side=4)),
)


@pytest.mark.parametrize("cls", [*MESSAGES, LatencySummary], ids=lambda c: c.__name__)
def test_construction_from_wild_values_raises_only_protocol_error(cls):
    """Bad input to a constructor yields ProtocolError naming a field, nothing else."""
    import dataclasses

    field_names = [f.name for f in dataclasses.fields(cls)]
    valid_example = {
        SkeletonFrame: example_skeleton(), Forecast: example_forecast(), Intent: Intent("s0", "t", 0),
        JointTarget: example_target(), JointCommand: example_command(), JointState: example_state(),
        ServiceStats: ServiceStats("svc", 0, 0.0, latency_ms={"e": LatencySummary(1, 2, 3, 4)}),
        LatencySummary: LatencySummary(1, 2, 3, 4),
    }[cls]

    @settings(max_examples=150, deadline=None)
    @given(st.sets(st.sampled_from(field_names), min_size=1, max_size=3), st.data())
    def check(replaced, data):
        kwargs = {name: getattr(valid_example, name) for name in field_names}
        for name in replaced:
            kwargs[name] = data.draw(wild_values, label=name)
        try:
            msg = cls(**kwargs)
        except ProtocolError as exc:
            assert exc.field.split("[")[0].split(".")[0].split(" ")[0] in field_names, exc
            return
        if cls is not LatencySummary:
            assert decode(cls, encode(msg)) == msg

    check()


def test_joint_state_rejects_wrong_lengths_and_nan():
    p = pb_of(example_state())
    p.velocities = np.zeros(2, np.float32).tobytes()
    assert_rejected(JointState, p.SerializeToString(), "velocities")
    p = pb_of(example_state())
    p.positions = np.array([0, np.nan, 0], np.float32).tobytes()
    assert_rejected(JointState, p.SerializeToString(), "positions")
    p = pb_of(example_state())
    p.efforts = np.zeros(4, np.float32).tobytes()
    assert_rejected(JointState, p.SerializeToString(), "efforts")
    back = decode(JointState, encode(JointState("r", ["a"], [0.5], 1, 2)))
    assert back.velocities is None and back.efforts is None  # "not measured" survives the wire
