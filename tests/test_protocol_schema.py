"""The protobuf schema: generated code is current, loads on this runtime, and MCAP can use it."""

from __future__ import annotations

import ast
import io
import re
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2

from protocol.codec import MESSAGE_ENCODING, McapSchema, decode, encode, schema
from protocol.errors import ProtocolError
from protocol.messages import MESSAGES, WIRE_VERSION, Forecast, Intent, ServiceStats, LatencySummary
from protocol.schemas import echo_hri_pb2 as pb
from protocol.schemas.generate import SCHEMA_DIR

COMMITTED = SCHEMA_DIR / "echo_hri_pb2.py"


def _serialized_descriptor(source: str) -> descriptor_pb2.FileDescriptorProto:
    """The FileDescriptorProto embedded in generated code (independent of protoc's version banner)."""
    match = re.search(r"AddSerializedFile\((b'.*?')\)\n", source, re.S)
    assert match, "generated code has no AddSerializedFile(...) call"
    return descriptor_pb2.FileDescriptorProto.FromString(ast.literal_eval(match.group(1)))


def test_generated_code_matches_the_proto(tmp_path: Path):
    import grpc_tools  # noqa: F401  (the test extra)
    from protocol.schemas.generate import generate

    generate(tmp_path)
    fresh = _serialized_descriptor((tmp_path / "echo_hri_pb2.py").read_text())
    committed = _serialized_descriptor(COMMITTED.read_text())
    assert fresh == committed, "protocol/schemas/echo_hri_pb2.py is stale: run python -m protocol.schemas.generate"
    banner = re.compile(r"^# Protobuf Python Version: (\S+)$", re.M)
    fresh_version = banner.search((tmp_path / "echo_hri_pb2.py").read_text())
    committed_version = banner.search(COMMITTED.read_text())
    if fresh_version and committed_version and fresh_version.group(1) == committed_version.group(1):
        # Same protoc: the stubs must be byte-identical (another protoc may format them differently).
        assert (tmp_path / "echo_hri_pb2.pyi").read_text() == (SCHEMA_DIR / "echo_hri_pb2.pyi").read_text()


def test_generated_code_passes_the_runtime_version_check():
    from google.protobuf import runtime_version

    source = COMMITTED.read_text()
    m = re.search(r"ValidateProtobufRuntimeVersion\(\s*_runtime_version\.Domain\.PUBLIC,\s*(\d+),\s*(\d+),\s*(\d+),", source)
    assert m, "generated code lacks the runtime version check"
    gen = tuple(int(x) for x in m.groups())
    # The very call the generated module makes at import; raises VersionError if incompatible.
    runtime_version.ValidateProtobufRuntimeVersion(runtime_version.Domain.PUBLIC, *gen, "", "echo_hri.proto")
    assert gen <= (runtime_version.MAJOR, runtime_version.MINOR, runtime_version.PATCH)
    assert pb.DESCRIPTOR.name == "echo_hri.proto" and pb.DESCRIPTOR.package == "echo_hri.v1"


def test_every_message_has_a_versioned_schema():
    for cls in MESSAGES:
        desc = getattr(pb, cls.__name__).DESCRIPTOR
        assert desc.full_name == cls.SCHEMA == f"echo_hri.v1.{cls.__name__}"
        assert desc.fields_by_name["version"].number == 1
        assert WIRE_VERSION == 1


@pytest.mark.parametrize("cls", MESSAGES, ids=lambda c: c.__name__)
def test_schema_is_a_self_contained_file_descriptor_set(cls):
    s = schema(cls)
    assert isinstance(s, McapSchema)
    assert s.name == f"echo_hri.v1.{cls.__name__}" and s.encoding == "protobuf"
    fds = descriptor_pb2.FileDescriptorSet.FromString(s.data)
    files = {f.name: f for f in fds.file}
    assert "echo_hri.proto" in files
    assert cls.__name__ in {m.name for m in files["echo_hri.proto"].message_type}


def test_schema_rejects_non_messages():
    with pytest.raises(ProtocolError) as info:
        schema(dict)  # type: ignore[arg-type]
    assert info.value.field == "message"


def test_mcap_round_trip_with_a_generic_protobuf_reader():
    """Write with our schema, read back with mcap_protobuf's generic decoder (what Foxglove does)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer
    from mcap_protobuf.decoder import DecoderFactory

    rng = np.random.default_rng(0)
    forecast = Forecast("s0", ["p0", "p1"], 30.0, rng.normal(size=(2, 45, 22, 3)), "m", 11, 2, "wave", {"inf": 3.0})
    stats = ServiceStats("forecast", 5, 1.5, {"in": 30.0}, {"drops": 2}, {"e2e": LatencySummary(1.0, 2.0, 3.0, 9)})
    intent = Intent("s0", "shake hands", 7, "cli")
    buf = io.BytesIO()
    writer = Writer(buf)
    writer.start()
    for i, msg in enumerate((forecast, stats, intent)):
        s = schema(type(msg))
        sid = writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        cid = writer.register_channel(topic=f"echo/t/{i}", message_encoding=MESSAGE_ENCODING, schema_id=sid)
        writer.add_message(channel_id=cid, log_time=i, data=encode(msg), publish_time=i)
    writer.finish()

    buf.seek(0)
    decoded = list(make_reader(buf, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert [s.name for s, *_ in decoded] == [Forecast.SCHEMA, ServiceStats.SCHEMA, Intent.SCHEMA]
    generic_forecast = decoded[0][3]
    assert list(generic_forecast.persons) == ["p0", "p1"] and generic_forecast.horizon == 45
    assert generic_forecast.intent == "wave" and generic_forecast.version == 1
    assert decoded[1][3].latency_ms["e2e"].count == 9
    assert decoded[2][3].text == "shake hands"
    # And the raw record decodes back into our dataclass bit for bit.
    assert decode(Forecast, decoded[0][2].data) == forecast
