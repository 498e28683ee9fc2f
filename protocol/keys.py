"""Key expressions of ECHO-HRI: the only place where key strings are built.

Every stream lives under ``echo/<ns>/**`` so that one subscription (the recorder's) sees
everything of a deployment, and distinct namespaces isolate deployments and tests that share
one zenoh network.

| key | message | publisher | rate |
|---|---|---|---|
| ``echo/<ns>/scene/<scene>/human/<person>/skeleton`` | SkeletonFrame | ingest | source rate (30 Hz) |
| ``echo/<ns>/scene/<scene>/human/<person>/external`` | SkeletonFrame (any layout) | external trackers | tracker rate |
| ``echo/<ns>/scene/<scene>/forecast`` | Forecast | forecast | per input frame |
| ``echo/<ns>/scene/<scene>/intent`` | Intent | CLI, apps | on change |
| ``echo/<ns>/robot/<robot>/target`` | JointTarget | retarget | per forecast |
| ``echo/<ns>/robot/<robot>/command`` | JointCommand | smooth | control rate |
| ``echo/<ns>/robot/<robot>/state`` | JointState | sim, ros2 bridge | control rate / robot rate |
| ``echo/<ns>/stats/<service>`` | ServiceStats | every service | 1 Hz |
| ``echo/<ns>/health/<service>`` | liveliness token | every service | while alive |
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.errors import ProtocolError

ROOT = "echo"
_FORBIDDEN = set("/*$?#@ ")


def _chunk(name: str, value: str) -> str:
    if not isinstance(value, str) or not value or any(c in _FORBIDDEN for c in value):
        raise ProtocolError(name, f"invalid key chunk {value!r} (non-empty, no '/', '*', '$', '?', '#', '@', space)")
    return value


def check_chunk(name: str, value: str) -> str:
    """Return `value` if it can be one chunk of a concrete key, else ProtocolError(name, ...).

    Messages use it for names that end up in keys (scene, person, robot, service).
    """
    return _chunk(name, value)


def _chunk_or_any(name: str, value: str) -> str:
    return value if value == "*" else _chunk(name, value)


def namespace_root(ns: str) -> str:
    return f"{ROOT}/{_chunk('namespace', ns)}"


def relative(key: str, ns: str | None = None) -> str:
    """What follows ``echo/<ns>/`` in ``key`` (any namespace when ``ns`` is None): how tables
    name a stream; a key outside it comes back unchanged."""
    parts = str(key).split("/", 2)
    if len(parts) == 3 and parts[0] == ROOT and (ns is None or parts[1] == ns):
        return parts[2]
    return str(key)


def with_namespace(key: str, ns: str) -> str:
    """``echo/<old>/rest`` → ``echo/<ns>/rest`` (replay into another namespace)."""
    parts = str(key).split("/", 2)
    if len(parts) < 3 or parts[0] != ROOT:
        raise ProtocolError("key", f"{key!r} is not under {ROOT}/<ns>/, cannot move it to namespace {ns!r}")
    return f"{namespace_root(ns)}/{parts[2]}"


def everything(ns: str) -> str:
    """All streams of a namespace (what the recorder subscribes to)."""
    return f"{namespace_root(ns)}/**"


def skeleton(ns: str, scene: str, person: str) -> str:
    return f"{namespace_root(ns)}/scene/{_chunk('scene', scene)}/human/{_chunk('person', person)}/skeleton"


def external_skeleton(ns: str, scene: str, person: str) -> str:
    return f"{namespace_root(ns)}/scene/{_chunk('scene', scene)}/human/{_chunk('person', person)}/external"


def forecast(ns: str, scene: str) -> str:
    return f"{namespace_root(ns)}/scene/{_chunk('scene', scene)}/forecast"


def intent(ns: str, scene: str) -> str:
    return f"{namespace_root(ns)}/scene/{_chunk('scene', scene)}/intent"


def robot_target(ns: str, robot: str) -> str:
    return f"{namespace_root(ns)}/robot/{_chunk('robot', robot)}/target"


def robot_command(ns: str, robot: str) -> str:
    return f"{namespace_root(ns)}/robot/{_chunk('robot', robot)}/command"


def robot_state(ns: str, robot: str) -> str:
    return f"{namespace_root(ns)}/robot/{_chunk('robot', robot)}/state"


def stats(ns: str, service: str) -> str:
    return f"{namespace_root(ns)}/stats/{_chunk('service', service)}"


def health(ns: str, service: str) -> str:
    return f"{namespace_root(ns)}/health/{_chunk('service', service)}"


# Wildcard forms used by subscribers.
def all_skeletons(ns: str, scene: str = "*") -> str:
    return f"{namespace_root(ns)}/scene/{_chunk_or_any('scene', scene)}/human/*/skeleton"


def all_external_skeletons(ns: str, scene: str = "*") -> str:
    return f"{namespace_root(ns)}/scene/{_chunk_or_any('scene', scene)}/human/*/external"


def all_forecasts(ns: str) -> str:
    return f"{namespace_root(ns)}/scene/*/forecast"


def all_intents(ns: str) -> str:
    return f"{namespace_root(ns)}/scene/*/intent"


def all_stats(ns: str) -> str:
    return f"{namespace_root(ns)}/stats/*"


def all_health(ns: str) -> str:
    return f"{namespace_root(ns)}/health/*"


@dataclass(frozen=True)
class ParsedKey:
    """What a concrete key names; `kind` is the message kind carried on it."""

    ns: str
    kind: str  # skeleton | external | forecast | intent | target | command | state | stats | health
    scene: str | None = None
    person: str | None = None
    robot: str | None = None
    service: str | None = None


def parse(key: str) -> ParsedKey:
    """Inverse of the builders above; raises ProtocolError for a key outside the contract."""
    parts = str(key).split("/")
    if len(parts) < 4 or parts[0] != ROOT:
        raise ProtocolError("key", f"{key!r} is not under {ROOT}/<ns>/")
    ns, rest = parts[1], parts[2:]

    def chunks(**named: str) -> dict[str, str]:
        # Variable chunks must be concrete: a wildcard or empty chunk names no single stream.
        _chunk("namespace", ns)
        return {k: _chunk(k, v) for k, v in named.items()}

    if rest[0] == "scene" and len(rest) == 5 and rest[2] == "human" and rest[4] in ("skeleton", "external"):
        return ParsedKey(ns, rest[4], **chunks(scene=rest[1], person=rest[3]))
    if rest[0] == "scene" and len(rest) == 3 and rest[2] in ("forecast", "intent"):
        return ParsedKey(ns, rest[2], **chunks(scene=rest[1]))
    if rest[0] == "robot" and len(rest) == 3 and rest[2] in ("target", "command", "state"):
        return ParsedKey(ns, rest[2], **chunks(robot=rest[1]))
    if rest[0] in ("stats", "health") and len(rest) == 2:
        return ParsedKey(ns, rest[0], **chunks(service=rest[1]))
    raise ProtocolError("key", f"{key!r} matches no key of the contract")


KEY_TABLE: list[tuple[str, str, str, str]] = [
    ("echo/<ns>/scene/<scene>/human/<person>/skeleton", "SkeletonFrame (intergen22)", "ingest", "source rate (30 Hz)"),
    ("echo/<ns>/scene/<scene>/human/<person>/external", "SkeletonFrame (any layout)", "external trackers", "tracker rate"),
    ("echo/<ns>/scene/<scene>/forecast", "Forecast", "forecast", "per input frame"),
    ("echo/<ns>/scene/<scene>/intent", "Intent", "CLI, apps", "on change"),
    ("echo/<ns>/robot/<robot>/target", "JointTarget", "retarget", "per forecast"),
    ("echo/<ns>/robot/<robot>/command", "JointCommand", "smooth", "control rate"),
    ("echo/<ns>/robot/<robot>/state", "JointState", "sim, ros2 bridge", "control rate / robot rate"),
    ("echo/<ns>/stats/<service>", "ServiceStats", "every service", "1 Hz"),
    ("echo/<ns>/health/<service>", "liveliness token", "every service", "while alive"),
]
