"""Deploy profiles: one YAML file says what runs, where, and how the processes meet on zenoh.

A profile is loaded once per process (``load_profile``), validated into dataclasses, and every
problem is reported as a ``ProfileError`` naming the file, the dotted key and what was expected,
so a typo in ``deploy/*.yaml`` fails at start-up with a line a human can act on instead of deep
inside a service.

Shape (see deploy/demo.yaml)::

    namespace: demo
    zenoh: {mode: peer, router: "tcp/127.0.0.1:7447", listen: ["tcp/127.0.0.1:0"], multicast: false}
    scenes: [{id: s0, persons: [p0, p1]}]      # or `scene: {...}` or `scenes: {count: 32, persons: [...]}`
    robot: {name: tiago_dual, stands_in_for: p1, scene: s0, urdf: null}
    services:
      router:   {}
      ingest:   {source: "synthetic?seed=0", rate_hz: 30}
      forecast: {checkpoint: default, device: cpu, scenes: all}
      retarget: {checkpoint: default}
      smooth:   {rate_hz: 200, stale_after_ms: 300}
      recorder: {out: "recordings/{namespace}-{time}.mcap", chunk_ms: 100}
    hosts: {}                                   # {host: [service, ...]} for multi-host

A service entry's name is also its kind, unless it sets ``kind`` (``forecast_b: {kind: forecast,
scenes: "shard 1/2"}``): that is how several forecast workers split the scenes.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import yaml

from protocol.errors import ProtocolError
from protocol.keys import _chunk as _key_chunk

SERVICE_KINDS = ("router", "ingest", "forecast", "retarget", "smooth", "recorder", "monitor")
ZENOH_MODES = ("peer", "client", "router")


class ProfileError(ValueError):
    """A profile is not what the services need; names file, key and expectation."""

    def __init__(self, file: str | Path, key: str, expected: str) -> None:
        super().__init__(f"{file}: {key}: {expected}")
        self.file = str(file)
        self.key = key
        self.expected = expected


# ----------------------------------------------------------------------------- dataclasses


@dataclass
class ZenohSection:
    """How this deployment's processes find each other.

    ``router``: the endpoint the router process (``echo-hri run router``) listens on and every
    other process connects to; with multicast scouting off it is the one place peers meet, after
    which zenoh gossip links peers directly. ``listen`` is where a peer accepts those direct links
    (port 0 = any free port).
    """

    mode: str = "peer"
    router: str | None = None
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    connect: list[str] = field(default_factory=list)
    multicast: bool = False
    timestamping: bool = True
    # Security (docs/security.md): raw zenoh JSON5 settings {"transport/link/tls/...": value}
    # applied after the above; string values expand ${ENV} and {service}. ``router_config`` is
    # for the router process only (ACL, credentials dictionary, listen certificate).
    config: dict[str, Any] = field(default_factory=dict)
    router_config: dict[str, Any] = field(default_factory=dict)
    auth: dict[str, str] = field(default_factory=dict)  # usrpwd {user, password_file}


@dataclass
class Scene:
    id: str
    persons: list[str]


@dataclass
class RobotSection:
    name: str
    stands_in_for: str
    urdf: str | None = None
    scene: str = ""  # the scene the robot is in; default: the first scene that has the person


@dataclass
class ServiceConfig:
    """Options common to every service entry; kind-specific subclasses add theirs."""

    kind: str = ""
    host: str | None = None


@dataclass
class RouterConfig(ServiceConfig):
    pass


@dataclass
class IngestConfig(ServiceConfig):
    source: str = "synthetic?seed=0"
    rate_hz: float = 30.0
    loop: bool = True
    scenes: Any = "all"


@dataclass
class ForecastConfig(ServiceConfig):
    checkpoint: str = "default"
    device: str = "cpu"
    scenes: Any = "all"  # "all" | [ids] | "shard k/n"
    max_batch: int = 256
    threads: int = 1  # torch threads: every stage shares the host's cores
    stale_after_ms: float = 1000.0  # a person without frames this long is out of the scene
    grace_ms: float = 50.0  # how long a due scene waits for the other person's frame
    batch_window_ms: float = 3.0  # how long due scenes wait for the rest of a tick (one batch)


@dataclass
class RetargetConfig(ServiceConfig):
    checkpoint: str = "default"


@dataclass
class SmoothConfig(ServiceConfig):
    rate_hz: float = 200.0
    stale_after_ms: float = 300.0
    latency_ms: float = 0.0
    limits: dict[str, Any] = field(default_factory=dict)


@dataclass
class RecorderConfig(ServiceConfig):
    out: str = "recordings/{namespace}-{time}.mcap"
    chunk_ms: float = 100.0
    compression: str = "lz4"
    queue_size: int = 20_000


@dataclass
class MonitorConfig(ServiceConfig):
    interval_s: float = 1.0


CONFIG_FOR_KIND: dict[str, type[ServiceConfig]] = {
    "router": RouterConfig,
    "ingest": IngestConfig,
    "forecast": ForecastConfig,
    "retarget": RetargetConfig,
    "smooth": SmoothConfig,
    "recorder": RecorderConfig,
    "monitor": MonitorConfig,
}


@dataclass
class Profile:
    path: Path
    namespace: str
    zenoh: ZenohSection
    scenes: list[Scene]
    robot: RobotSection | None
    services: dict[str, ServiceConfig]
    hosts: dict[str, list[str]]
    raw: dict[str, Any] = field(repr=False, default_factory=dict)

    def service(self, name: str) -> ServiceConfig:
        if name not in self.services:
            raise ProfileError(self.path, f"services.{name}", f"a service entry (profile has {sorted(self.services)})")
        return self.services[name]

    def scene_ids(self) -> list[str]:
        return [s.id for s in self.scenes]

    def scene(self, scene_id: str) -> Scene:
        for s in self.scenes:
            if s.id == scene_id:
                return s
        raise ProfileError(self.path, "scenes", f"a scene with id {scene_id!r}")

    def select_scenes(self, selector: Any, key: str = "scenes") -> list[Scene]:
        """Scenes a worker owns: ``all``, a list of ids, or ``shard k/n`` (round-robin by order)."""
        return _select(self.path, key, selector, self.scenes)

    def services_for_host(self, host: str | None) -> list[str]:
        """Service names to start on ``host``; with no ``hosts`` section, all of them."""
        if not self.hosts or host is None:
            return list(self.services)
        if host not in self.hosts:
            raise ProfileError(self.path, "hosts", f"an entry for host {host!r} (have {sorted(self.hosts)})")
        return list(self.hosts[host])

    def service_endpoints(self) -> list[str]:
        """Endpoints a (non-router) process connects to."""
        eps = list(self.zenoh.connect)
        if self.zenoh.router and self.zenoh.router not in eps:
            eps.insert(0, self.zenoh.router)
        return eps


# ----------------------------------------------------------------------------- loading


def load_profile(path: str | Path, overrides: Iterable[str] | dict[str, Any] | None = None) -> Profile:
    """Read, override (``a.b=c``, value parsed as YAML) and validate a profile file."""
    path = Path(path)
    if not path.is_file():
        raise ProfileError(path, "<file>", "an existing YAML profile file")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ProfileError(path, "<yaml>", f"valid YAML ({_yaml_reason(exc)})") from exc
    return profile_from_dict(raw, path, overrides)


def _yaml_reason(exc: yaml.YAMLError) -> str:
    """PyYAML's multi-line message as one line: 'line L, column C: problem'."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return f"{where}{problem}"



def profile_from_dict(
    raw: dict[str, Any], path: str | Path = "<memory>", overrides: Iterable[str] | dict[str, Any] | None = None
) -> Profile:
    path = Path(path)
    if not isinstance(raw, dict):
        raise ProfileError(path, "<root>", f"a mapping, got {type(raw).__name__}")
    raw = _deepcopy(raw)
    for key, value in _parse_overrides(path, overrides):
        _apply(path, raw, key, value)
    return _validate(path, raw)


def _parse_overrides(path: Path, overrides: Iterable[str] | dict[str, Any] | None) -> list[tuple[str, Any]]:
    if not overrides:
        return []
    if isinstance(overrides, dict):
        return list(overrides.items())
    out = []
    for item in overrides:
        if "=" not in item:
            raise ProfileError(path, f"--set {item}", "key=value (dotted key, YAML value)")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key or any(not part for part in key.split(".")):
            raise ProfileError(path, f"--set {item}", "a dotted key like services.ingest.rate_hz")
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError as exc:
            raise ProfileError(path, f"--set {item}", f"a YAML value ({exc})") from exc
        out.append((key, value))
    return out


def _apply(path: Path, raw: dict, key: str, value: Any) -> None:
    node = raw
    parts = key.split(".")
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        if not isinstance(nxt, dict):
            raise ProfileError(path, ".".join(parts[: i + 1]), f"a mapping to set {key!r} in, got {type(nxt).__name__}")
        node = nxt
    node[parts[-1]] = value


def _deepcopy(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _deepcopy(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_deepcopy(v) for v in obj]
    return obj


# ----------------------------------------------------------------------------- validation


def _expect(path: Path, key: str, value: Any, types: type | tuple[type, ...], what: str) -> Any:
    if isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise ProfileError(path, key, f"{what}, got {value!r}")
    if not isinstance(value, types):
        raise ProfileError(path, key, f"{what}, got {value!r} ({type(value).__name__})")
    return value


def _name(path: Path, key: str, value: Any) -> str:
    _expect(path, key, value, str, "a name (string)")
    try:
        return _key_chunk(key, value)
    except ProtocolError as exc:
        raise ProfileError(path, key, exc.reason) from None


def _str_list(path: Path, key: str, value: Any) -> list[str]:
    if isinstance(value, str):
        value = [value]
    _expect(path, key, value, list, "a list of strings")
    for i, v in enumerate(value):
        _expect(path, f"{key}[{i}]", v, str, "a string")
    return list(value)


def _mapping(path: Path, key: str, value: Any) -> dict:
    if value is None:
        return {}
    return _expect(path, key, value, dict, "a mapping")


def _no_unknown(path: Path, key: str, given: dict, allowed: Iterable[str]) -> None:
    allowed = list(allowed)
    for k in given:
        if k not in allowed:
            raise ProfileError(path, f"{key}.{k}" if key else str(k), f"one of {allowed} (unknown key)")


def _validate(path: Path, raw: dict) -> Profile:
    _no_unknown(path, "", raw, ["namespace", "zenoh", "scene", "scenes", "robot", "services", "hosts"])
    if "namespace" not in raw:
        raise ProfileError(path, "namespace", "a namespace name (required)")
    namespace = _name(path, "namespace", raw["namespace"])
    zenoh = _zenoh(path, _mapping(path, "zenoh", raw.get("zenoh")))
    scenes = _scenes(path, raw)
    robot = _robot(path, raw.get("robot"), scenes)
    services = _services(path, _mapping(path, "services", raw.get("services")))
    hosts = _hosts(path, _mapping(path, "hosts", raw.get("hosts")), services)
    profile = Profile(path, namespace, zenoh, scenes, robot, services, hosts, raw)
    for name, cfg in services.items():
        if hasattr(cfg, "scenes"):
            profile.select_scenes(cfg.scenes, f"services.{name}.scenes")
    if "router" in services and not zenoh.router:
        raise ProfileError(path, "zenoh.router", "an endpoint for the router service to listen on (services.router is set)")
    if any(c.kind == "retarget" or c.kind == "smooth" for c in services.values()) and robot is None:
        raise ProfileError(path, "robot", "a robot section (retarget/smooth services need one)")
    return profile


def _zenoh(path: Path, z: dict) -> ZenohSection:
    fields = [f.name for f in dataclasses.fields(ZenohSection)]
    _no_unknown(path, "zenoh", z, fields)
    sec = ZenohSection()
    if "mode" in z:
        mode = _expect(path, "zenoh.mode", z["mode"], str, f"one of {list(ZENOH_MODES)}")
        if mode not in ZENOH_MODES:
            raise ProfileError(path, "zenoh.mode", f"one of {list(ZENOH_MODES)}, got {mode!r}")
        sec.mode = mode
    if z.get("router") is not None:
        sec.router = _endpoint(path, "zenoh.router", z["router"])
    for k in ("listen", "connect"):
        if k in z:
            eps = _str_list(path, f"zenoh.{k}", z[k] or [])
            setattr(sec, k, [_endpoint(path, f"zenoh.{k}[{i}]", e) for i, e in enumerate(eps)])
    for k in ("multicast", "timestamping"):
        if k in z:
            setattr(sec, k, _expect(path, f"zenoh.{k}", z[k], bool, "true or false"))
    for k in ("config", "router_config"):
        m = _mapping(path, f"zenoh.{k}", z.get(k))
        for ck in m:
            _expect(path, f"zenoh.{k}", ck, str, "JSON5 paths like transport/link/tls/root_ca_certificate")
        setattr(sec, k, dict(m))
    auth = _mapping(path, "zenoh.auth", z.get("auth"))
    _no_unknown(path, "zenoh.auth", auth, ["user", "password_file"])
    if auth and set(auth) != {"user", "password_file"}:
        raise ProfileError(path, "zenoh.auth", "both user and password_file (usrpwd authentication)")
    sec.auth = {k: _expect(path, f"zenoh.auth.{k}", v, str, "a string") for k, v in auth.items()}
    if sec.mode == "client" and not (sec.router or sec.connect):
        raise ProfileError(path, "zenoh.connect", "an endpoint to connect to (client mode needs a router)")
    return sec


_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|unixsock-stream|ws)/.+$")


def _endpoint(path: Path, key: str, value: Any) -> str:
    _expect(path, key, value, str, "a zenoh endpoint like tcp/127.0.0.1:7447")
    if not _ENDPOINT.match(value):
        raise ProfileError(path, key, f"a zenoh endpoint like tcp/127.0.0.1:7447, got {value!r}")
    return value


def _scenes(path: Path, raw: dict) -> list[Scene]:
    if "scene" in raw and "scenes" in raw:
        raise ProfileError(path, "scene", "either `scene` or `scenes`, not both")
    if "scene" in raw:
        items, key = [raw["scene"]], "scene"
    else:
        items, key = raw.get("scenes"), "scenes"
        if items is None:
            raise ProfileError(path, "scenes", "a list of {id, persons} (required)")
        if isinstance(items, dict):  # {count: N, persons: [...], prefix: s}
            _no_unknown(path, key, items, ["count", "persons", "prefix"])
            count = _expect(path, "scenes.count", items.get("count"), int, "a scene count (int >= 1)")
            if count < 1:
                raise ProfileError(path, "scenes.count", f"an int >= 1, got {count}")
            prefix = str(items.get("prefix", "s"))
            items = [{"id": f"{prefix}{i}", "persons": items.get("persons", ["p0", "p1"])} for i in range(count)]
        _expect(path, key, items, list, "a list of {id, persons}")
    scenes, seen = [], set()
    for i, item in enumerate(items):
        k = key if key == "scene" else f"scenes[{i}]"
        item = _expect(path, k, item, dict, "a mapping {id, persons}")
        _no_unknown(path, k, item, ["id", "persons"])
        if "id" not in item:
            raise ProfileError(path, f"{k}.id", "a scene id (required)")
        sid = _name(path, f"{k}.id", item["id"])
        if sid in seen:
            raise ProfileError(path, f"{k}.id", f"a unique scene id ({sid!r} repeats)")
        seen.add(sid)
        persons = _str_list(path, f"{k}.persons", item.get("persons", ["p0", "p1"]))
        if not 1 <= len(persons) <= 2:
            raise ProfileError(path, f"{k}.persons", f"1 or 2 persons, got {len(persons)}")
        for j, p in enumerate(persons):
            _name(path, f"{k}.persons[{j}]", p)
        if len(set(persons)) != len(persons):
            raise ProfileError(path, f"{k}.persons", "distinct person ids")
        scenes.append(Scene(sid, persons))
    if not scenes:
        raise ProfileError(path, key, "at least one scene")
    return scenes


def _robot(path: Path, value: Any, scenes: list[Scene]) -> RobotSection | None:
    if value is None:
        return None
    r = _expect(path, "robot", value, dict, "a mapping {name, stands_in_for, urdf}")
    _no_unknown(path, "robot", r, ["name", "stands_in_for", "urdf", "scene"])
    if "name" not in r:
        raise ProfileError(path, "robot.name", "a robot name, e.g. tiago_dual or jvrc1 (required)")
    name = _name(path, "robot.name", r["name"])
    if "stands_in_for" not in r:
        raise ProfileError(path, "robot.stands_in_for", "the person id the robot replaces (required)")
    person = _name(path, "robot.stands_in_for", r["stands_in_for"])
    if r.get("scene") is not None:
        scene_id = _name(path, "robot.scene", r["scene"])
        match = [s for s in scenes if s.id == scene_id]
        if not match:
            raise ProfileError(path, "robot.scene", f"a scene id of this profile ({[s.id for s in scenes][:8]}), got {scene_id!r}")
        if person not in match[0].persons:
            raise ProfileError(path, "robot.stands_in_for", f"a person of scene {scene_id} ({match[0].persons}), got {person!r}")
    else:
        match = [s for s in scenes if person in s.persons]
        if not match:
            raise ProfileError(path, "robot.stands_in_for", f"a person of some scene, got {person!r}")
        scene_id = match[0].id
    urdf = r.get("urdf")
    if urdf is not None:
        _expect(path, "robot.urdf", urdf, str, "a path to a URDF or null")
    return RobotSection(name, person, urdf, scene_id)


def _services(path: Path, s: dict) -> dict[str, ServiceConfig]:
    out: dict[str, ServiceConfig] = {}
    for name, body in s.items():
        key = f"services.{name}"
        _name(path, key, str(name))
        body = _mapping(path, key, body)
        kind = body.get("kind", name)
        if kind not in CONFIG_FOR_KIND:
            raise ProfileError(path, f"{key}.kind" if "kind" in body else key,
                               f"a service kind, one of {list(CONFIG_FOR_KIND)} (got {kind!r})")
        cls = CONFIG_FOR_KIND[kind]
        flds = {f.name: f for f in dataclasses.fields(cls)}
        _no_unknown(path, key, body, flds)
        cfg = cls(kind=kind)
        for k, v in body.items():
            if k == "kind":
                continue
            setattr(cfg, k, _typed(path, f"{key}.{k}", v, getattr(cls(), k)))
        for k in ("rate_hz", "stale_after_ms", "chunk_ms", "interval_s"):
            if hasattr(cfg, k) and getattr(cfg, k) <= 0:
                raise ProfileError(path, f"{key}.{k}", f"a positive number, got {getattr(cfg, k)}")
        if isinstance(cfg, ForecastConfig):
            for k in ("max_batch", "threads"):
                if getattr(cfg, k) < 1:
                    raise ProfileError(path, f"{key}.{k}", f"an int >= 1, got {getattr(cfg, k)}")
            for k in ("grace_ms", "batch_window_ms"):
                if getattr(cfg, k) < 0:
                    raise ProfileError(path, f"{key}.{k}", f"a number >= 0, got {getattr(cfg, k)}")
        out[str(name)] = cfg
    if list(k.kind for k in out.values()).count("router") > 1:
        raise ProfileError(path, "services", "at most one router service")
    return out


def _typed(path: Path, key: str, value: Any, default: Any) -> Any:
    """Check a service option against the type of its default."""
    if key.endswith(".scenes"):
        return value
    if isinstance(default, bool):
        return _expect(path, key, value, bool, "true or false")
    if isinstance(default, float):
        return float(_expect(path, key, value, (int, float), "a number"))
    if isinstance(default, int):
        return _expect(path, key, value, int, "an integer")
    if isinstance(default, dict):
        return _expect(path, key, value, dict, "a mapping")
    if default is None or isinstance(default, str):
        if value is None and default is None:
            return None
        return _expect(path, key, value, str, "a string")
    return value


def _hosts(path: Path, h: dict, services: dict[str, ServiceConfig]) -> dict[str, list[str]]:
    out = {}
    for host, names in h.items():
        names = _str_list(path, f"hosts.{host}", names)
        for i, n in enumerate(names):
            if n not in services:
                raise ProfileError(path, f"hosts.{host}[{i}]", f"a service of this profile ({sorted(services)}), got {n!r}")
        out[str(host)] = names
    return out


_SHARD = re.compile(r"^shard\s+(\d+)\s*/\s*(\d+)$")


def _select(path: Path, key: str, selector: Any, scenes: list[Scene]) -> list[Scene]:
    if selector in (None, "all", "*"):
        return list(scenes)
    if isinstance(selector, str):
        m = _SHARD.match(selector.strip())
        if not m:
            raise ProfileError(path, key, f"'all', a list of scene ids or 'shard k/n', got {selector!r}")
        k, n = int(m.group(1)), int(m.group(2))
        if n < 1 or not 0 <= k < n:
            raise ProfileError(path, key, f"'shard k/n' with 0 <= k < n, got {selector!r}")
        return [s for i, s in enumerate(scenes) if i % n == k]
    if isinstance(selector, list):
        ids = {s.id: s for s in scenes}
        for i, sid in enumerate(selector):
            if sid not in ids:
                raise ProfileError(path, f"{key}[{i}]", f"a scene id of this profile ({sorted(ids)}), got {sid!r}")
        return [ids[sid] for sid in selector]
    raise ProfileError(path, key, f"'all', a list of scene ids or 'shard k/n', got {selector!r}")
