"""Deploy profiles: one YAML file says what runs, where, and how the processes meet on zenoh.

The schema is declarative: every section is a pydantic dataclass below, so the dataclass *is* the
documentation of what a key accepts. ``load_profile`` validates a whole file and reports **every**
problem at once as one ``ProfileError`` whose lines read ``file: key: expected``, so a typo in
``deploy/*.yaml`` fails at start-up with lines a human can act on instead of deep inside a service.
Duplicate keys in the YAML are an error (PyYAML would silently keep the last one).

Shape (see deploy/demo.yaml)::

    namespace: demo
    zenoh: {mode: peer, router: "tcp/127.0.0.1:7447", listen: ["tcp/127.0.0.1:0"], multicast: false}
    scenes: [{id: s0, persons: [p0, p1]}]      # or `scene: {...}` or `scenes: {count: 32, persons: [...]}`
    robot: {name: tiago_dual, stands_in_for: p1, scene: s0, urdf: null}   # or `robots: [{...}, ...]`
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

**Adding a service kind** (or an option): write a ``@service_kind("name")`` dataclass deriving
from ``ServiceConfig`` with typed, defaulted fields (use ``Num``/``Positive``/``Int``/``Str``/
``Bool`` below for strict YAML typing); the loader, ``--set`` overrides, unknown-key and type
errors follow from the declaration. Checks across sections go in ``_cross_checks``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass as plain_dataclass
from dataclasses import field
from pathlib import Path
from typing import Annotated, Any, Callable, Iterable, TypeVar

import yaml
from pydantic import AfterValidator, BeforeValidator, ConfigDict, Field, Strict, TypeAdapter, ValidationError
from pydantic.dataclasses import dataclass

from protocol.errors import ProtocolError
from protocol.keys import _chunk as _key_chunk

ZENOH_MODES = ("peer", "client", "router")


class ProfileError(ValueError):
    """A profile is not what the services need; one ``file: key: expected`` line per problem.

    ``key``/``expected`` are the first problem's; ``problems`` holds all ``(key, expected)``.
    """

    def __init__(self, file: str | Path, key: str, expected: str,
                 more: Iterable[tuple[str, str]] = ()) -> None:
        self.file = str(file)
        self.key = key
        self.expected = expected
        self.problems = [(key, expected), *more]
        super().__init__("\n".join(f"{self.file}: {k}: {e}" for k, e in self.problems))


# ----------------------------------------------------------------------------- field types


def _name_check(value: str) -> str:
    try:
        return _key_chunk("name", value)
    except ProtocolError as exc:
        raise ValueError(exc.reason) from None


_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|unixsock-stream|ws)/.+$")


def _endpoint_check(value: str) -> str:
    if not _ENDPOINT.match(value):
        raise ValueError(f"a zenoh endpoint like tcp/127.0.0.1:7447, got {value!r}")
    return value


def _one_of(options: Iterable[str]) -> Callable[[str], str]:
    options = list(options)

    def check(value: str) -> str:
        if value not in options:
            raise ValueError(f"one of {options}, got {value!r}")
        return value
    return check


def _one_or_two(persons: list[str]) -> list[str]:
    if not 1 <= len(persons) <= 2:
        raise ValueError(f"1 or 2 persons, got {len(persons)}")
    if len(set(persons)) != len(persons):
        raise ValueError("distinct person ids")
    return persons


def _as_list(value: Any) -> Any:
    """A lone string where a list is expected means a list of one."""
    return [value] if isinstance(value, str) else ([] if value is None else value)


Str = Annotated[str, Strict()]
Bool = Annotated[bool, Strict()]
Int = Annotated[int, Strict()]
Num = Annotated[float, Strict()]  # accepts YAML ints, stores a float
Positive = Annotated[float, Strict(), Field(gt=0)]
NonNegative = Annotated[float, Strict(), Field(ge=0)]
Name = Annotated[str, Strict(), AfterValidator(_name_check)]  # usable as a key chunk
Endpoint = Annotated[str, Strict(), AfterValidator(_endpoint_check)]
StrList = Annotated[list[Str], BeforeValidator(_as_list)]
Mapping = Annotated[dict[Str, Any], BeforeValidator(lambda v: {} if v is None else v)]
SECTION = ConfigDict(extra="forbid")


# ----------------------------------------------------------------------------- sections


@dataclass(config=SECTION)
class ZenohSection:
    """How this deployment's processes find each other.

    ``router``: the endpoint the router process (``echo-hri run router``) listens on and every
    other process connects to; with multicast scouting off it is the one place peers meet, after
    which zenoh gossip links peers directly. ``listen`` is where a peer accepts those direct links
    (port 0 = any free port).
    """

    mode: Annotated[Str, AfterValidator(_one_of(ZENOH_MODES))] = "peer"
    router: Endpoint | None = None
    listen: Annotated[list[Endpoint], BeforeValidator(_as_list)] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    connect: Annotated[list[Endpoint], BeforeValidator(_as_list)] = field(default_factory=list)
    multicast: Bool = False
    timestamping: Bool = True
    # Samples each publisher keeps per key for late joiners (zenoh advanced pub/sub): a restarted
    # recorder fetches what it missed from them. 0 = plain publishers.
    publisher_cache: Annotated[int, Strict(), Field(ge=0)] = 0
    # Security (docs/security.md): raw zenoh JSON5 settings {"transport/link/tls/...": value}
    # applied after the above; string values expand ${ENV} and {service}. ``router_config`` is
    # for the router process only (ACL, credentials dictionary, listen certificate).
    config: Mapping = field(default_factory=dict)
    router_config: Mapping = field(default_factory=dict)
    auth: Mapping = field(default_factory=dict)  # usrpwd {user, password_file}


@dataclass(config=SECTION)
class Scene:
    id: Name
    persons: Annotated[list[Name], BeforeValidator(_as_list), AfterValidator(_one_or_two)] = \
        field(default_factory=lambda: ["p0", "p1"])


@dataclass(config=SECTION)
class SceneCount:
    """``scenes: {count: 32, persons: [a, b], prefix: s}``: N scenes s0..s31 of the same persons."""

    count: Annotated[int, Strict(), Field(ge=1)]
    persons: Annotated[list[Name], BeforeValidator(_as_list)] = field(default_factory=lambda: ["p0", "p1"])
    prefix: Str = "s"


@dataclass(config=SECTION)
class RobotSection:
    name: Name
    stands_in_for: Name
    urdf: Str | None = None
    scene: Name | None = None  # the scene the robot is in; default: the first scene that has the person


# ----------------------------------------------------------------------------- services

CONFIG_FOR_KIND: dict[str, type["ServiceConfig"]] = {}


def service_kind(kind: str) -> Callable[[type], type]:
    """Register a service config class under its kind (the name a profile entry uses)."""
    def register(cls: type) -> type:
        CONFIG_FOR_KIND[kind] = cls
        cls.KIND = kind
        return cls
    return register


@dataclass(config=SECTION)
class ServiceConfig:
    """Options common to every service entry; kind-specific subclasses add theirs."""

    kind: Str = ""
    host: Str | None = None


ServiceConfigT = TypeVar("ServiceConfigT", bound=ServiceConfig)


@service_kind("router")
@dataclass(config=SECTION)
class RouterConfig(ServiceConfig):
    pass


@service_kind("ingest")
@dataclass(config=SECTION)
class IngestConfig(ServiceConfig):
    source: Str = "synthetic?seed=0"
    rate_hz: Positive = 30.0
    loop: Bool = True
    scenes: Any = "all"


@service_kind("forecast")
@dataclass(config=SECTION)
class ForecastConfig(ServiceConfig):
    checkpoint: Str = "default"
    device: Str = "cpu"
    scenes: Any = "all"  # "all" | [ids] | "shard k/n"
    max_batch: Annotated[int, Strict(), Field(ge=1)] = 256
    threads: Annotated[int, Strict(), Field(ge=1)] = 1  # torch threads: every stage shares the host's cores
    stale_after_ms: Positive = 1000.0  # a person without frames this long is out of the scene
    grace_ms: NonNegative = 50.0  # how long a due scene waits for the other person's frame
    # How long due scenes wait for the rest of a tick (one batch). 10 ms, not 3: the 16 frames of 8
    # scenes arrive spread over ~6 ms here, so 3 ms split a tick in two batches (bench/pipeline_bench.py
    # --scales 8, two paired runs: mean batch 5.8 -> 8.0, p99 32.5/37.9 -> 30.9/32.8 ms).
    batch_window_ms: NonNegative = 10.0
    max_future_ms: NonNegative = 200.0  # clock skew allowed: frames stamped further ahead are rejected
    failover_ms: Positive = 500.0  # a person's source silent this long: the next source takes over
    # auto: onnxruntime on cpu (1.1-1.2x faster here, bench/inference_bench.py), torch on a GPU
    runtime: Annotated[Str, AfterValidator(_one_of(("auto", "torch", "onnxruntime")))] = "auto"
    standby: Bool = False  # also run <name>_standby: a loaded worker that takes over when this one dies
    # How the robot's JointTarget is made (services/hri_shared.py): ``retarget`` = a retarget
    # service retargets the forecast of the person the robot stands in for; ``shared`` = this
    # worker forecasts the robot itself as an agent of the shared-space ECHO (no retarget service).
    hri: Annotated[Str, AfterValidator(_one_of(("retarget", "shared")))] = "retarget"
    shared_checkpoint: Str = "default"  # hri: shared: the shared-space ECHO (`echo-hri hri train`)
    space_checkpoint: Str = "default"  # hri: shared: its frozen shared space (`echo-hri retarget train`)


@service_kind("retarget")
@dataclass(config=SECTION)
class RetargetConfig(ServiceConfig):
    checkpoint: Str = "default"


@service_kind("smooth")
@dataclass(config=SECTION)
class SmoothConfig(ServiceConfig):
    rate_hz: Positive = 200.0
    stale_after_ms: Positive = 300.0
    latency_ms: Num = 0.0
    limits: Mapping = field(default_factory=dict)
    state_wait_ms: NonNegative = 1500.0  # how long a (re)started smoother waits for the robot's state
    tracking_error_bound: Positive | Mapping = 0.3  # rad or m; a number, or {joint: bound, default: bound}
    tracking_error_ms: NonNegative = 300.0  # over the bound this long: brake to a stop, report


@service_kind("recorder")
@dataclass(config=SECTION)
class RecorderConfig(ServiceConfig):
    out: Str = "recordings/{namespace}-{time}.mcap"
    chunk_ms: Positive = 100.0
    compression: Str = "lz4"
    queue_size: Int = 20_000
    max_bytes: Annotated[int, Strict(), Field(ge=1)] | None = None  # rotate to a new file past this size
    max_duration_s: Positive | None = None  # rotate to a new file after this long
    min_free_bytes: Annotated[int, Strict(), Field(ge=0)] = 64 << 20  # refuse to start below this free space
    max_topics: Annotated[int, Strict(), Field(ge=1)] = 10_000  # per-topic state kept; more topics counted only
    history_s: NonNegative = 5.0  # how far back a (re)started recorder asks publisher caches


@service_kind("sim")
@dataclass(config=SECTION)
class SimConfig(ServiceConfig):
    """A MuJoCo-simulated robot (services/sim.py)."""

    rate_hz: Positive = 200.0  # control rate: one command applied and one JointState published per cycle
    timestep_ms: Positive = 2.0  # longest physics step (the cycle is split into equal steps)
    bandwidth_hz: Positive = 8.0  # position-loop bandwidth the per-joint gains are set for
    gains: Mapping = field(default_factory=dict)  # {joint: kp} overrides (N m/rad or N/m)
    hold_after_ms: Positive = 50.0  # no command this long: hold the last position
    contacts: Bool = False


@service_kind("ros2")
@dataclass(config=SECTION)
class Ros2Config(ServiceConfig):
    """A ROS 2 robot over rmw_zenoh (services/ros2): our commands out, its /joint_states in."""

    router: Endpoint = "tcp/localhost:7447"  # the robot's rmw_zenohd, joined in client mode
    rate_hz: Positive = 50.0  # newest command forwarded at most this often (per controller)
    domain_id: Annotated[int, Strict(), Field(ge=0, le=232)] = 0
    distro: Annotated[Str, AfterValidator(_one_of(("humble", "jazzy", "kilted", "rolling")))] = "jazzy"
    interface: Annotated[Str, AfterValidator(_one_of(("trajectory", "forward")))] = "trajectory"
    joint_states_topic: Str = "/joint_states"
    lookahead_ms: Positive = 50.0  # time_from_start of each JointTrajectory point
    node_name: Str = "echo_hri_bridge"


@service_kind("monitor")
@dataclass(config=SECTION)
class MonitorConfig(ServiceConfig):
    interval_s: Positive = 1.0


SERVICE_KINDS = tuple(CONFIG_FOR_KIND)


# ----------------------------------------------------------------------------- the profile


@plain_dataclass
class Profile:
    path: Path
    namespace: str
    zenoh: ZenohSection
    scenes: list[Scene]
    robots: list[RobotSection]  # `robot:` is the one-robot form of `robots:`
    services: dict[str, ServiceConfig]
    hosts: dict[str, list[str]]
    raw: dict[str, Any] = field(repr=False, default_factory=dict)

    @property
    def robot(self) -> RobotSection | None:
        """The robot of a one-robot profile (None without one). With several it raises: code that
        drives one robot must say so, not silently take the first."""
        if len(self.robots) > 1:
            raise ProfileError(self.path, "robots", f"one robot for this caller; the profile lists {len(self.robots)}")
        return self.robots[0] if self.robots else None

    def service(self, name: str) -> ServiceConfig:
        if name not in self.services:
            raise ProfileError(self.path, f"services.{name}", f"a service entry (profile has {sorted(self.services)})")
        return self.services[name]

    def robots_service(self, name: str, kind: type[ServiceConfigT]) -> tuple[ServiceConfigT, list[RobotSection]]:
        """The entry ``name`` as a ``kind`` config of a service that drives the profile's robots, and the robots."""
        cfg = self.service(name)
        if not isinstance(cfg, kind):
            raise ProfileError(self.path, f"services.{name}", f"a {kind.__name__.removesuffix('Config').lower()} "
                               f"service (this entry is kind {cfg.kind!r})")
        if not self.robots:
            raise ProfileError(self.path, "robot", f"a robot section (the {cfg.kind} service needs one)")
        return cfg, self.robots

    def robot_service(self, name: str, kind: type[ServiceConfigT]) -> tuple[ServiceConfigT, RobotSection]:
        """As ``robots_service`` for a service that drives exactly one robot."""
        cfg, robots = self.robots_service(name, kind)
        if len(robots) > 1:
            raise ProfileError(self.path, f"services.{name}", _one_robot(len(robots)))
        return cfg, robots[0]

    def scene_ids(self) -> list[str]:
        return [s.id for s in self.scenes]

    def scene(self, scene_id: str) -> Scene:
        for s in self.scenes:
            if s.id == scene_id:
                return s
        raise ProfileError(self.path, "scenes", f"a scene with id {scene_id!r}")

    def select_scenes(self, selector: Any, key: str = "scenes") -> list[Scene]:
        """Scenes a worker owns: ``all``, a list of ids, or ``shard k/n`` (round-robin by order)."""
        scenes, problem = _select(key, selector, self.scenes)
        if problem:
            raise ProfileError(self.path, *problem)
        return scenes

    def services_for_host(self, host: str | None) -> list[str]:
        """Service names to start on ``host``; with no ``hosts`` section, all of them."""
        if not self.hosts or host is None:
            return list(self.services)
        if host not in self.hosts:
            raise ProfileError(self.path, "hosts", f"an entry for host {host!r} (have {sorted(self.hosts)})")
        return list(self.hosts[host])


# ----------------------------------------------------------------------------- loading


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a mapping with the same key twice."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _UniqueKeyLoader.construct_mapping)


DEPLOY_DIR = Path(__file__).resolve().parents[1] / "deploy"


def find_profile(path: str | Path) -> Path:
    """A profile file, or a profile *name* (``demo``) looked up as ``deploy/<name>.yaml``
    (in the working directory, then in this installation's deploy/)."""
    path = Path(path)
    if path.is_file() or path.suffix or len(path.parts) != 1:
        return path
    for folder in (Path("deploy"), DEPLOY_DIR):
        if (folder / f"{path}.yaml").is_file():
            return folder / f"{path}.yaml"
    return path


def profile_names() -> list[str]:
    return sorted(p.stem for p in DEPLOY_DIR.glob("*.yaml"))


def load_profile(path: str | Path, overrides: Iterable[str] | dict[str, Any] | None = None) -> Profile:
    """Read, override (``a.b=c``, value parsed as YAML) and validate a profile file (or name)."""
    path = find_profile(path)
    if not path.is_file():
        raise ProfileError(path, "<file>", f"an existing YAML profile file or a profile name ({', '.join(profile_names())})")
    try:
        raw = yaml.load(path.read_text(), Loader=_UniqueKeyLoader) or {}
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
    return _Validator(path).profile(raw)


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

_ROOT_KEYS = ["namespace", "zenoh", "scene", "scenes", "robot", "robots", "services", "hosts"]
ONE_ROBOT_KINDS = ("sim", "ros2")  # services that drive one robot (also forecast with hri: shared)
_REQUIRED = {  # what a missing key should have been, by its last name
    "namespace": "a namespace name", "id": "a scene id", "count": "a scene count (int >= 1)",
    "name": "a robot name, e.g. tiago_dual or jvrc1", "stands_in_for": "the person id the robot replaces",
}
_TYPE_WORDS = {
    "bool_type": "true or false", "float_type": "a number", "int_type": "an integer", "string_type": "a string",
    "dict_type": "a mapping", "list_type": "a list", "int_from_float": "an integer",
}


def _one_robot(n: int) -> str:
    return f"drives one robot; the profile lists {n} (robots:)"


def _key(prefix: str, loc: tuple) -> str:
    out = prefix
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _got(value: Any) -> str:
    return f"got {value!r}" if isinstance(value, (bool, type(None))) else f"got {value!r} ({type(value).__name__})"


def _expected(err: dict, fields: list[str]) -> str:
    """One pydantic error in the profile's own words."""
    kind, value, ctx = err["type"], err.get("input"), err.get("ctx") or {}
    if kind == "missing" or kind == "missing_argument":
        return f"{_REQUIRED.get(str(err['loc'][-1]), 'a value')} (required)"
    if kind in ("unexpected_keyword_argument", "extra_forbidden"):
        return f"one of {fields} (unknown key)"
    if kind == "value_error":
        return str(ctx.get("error", err["msg"]))
    if kind in _TYPE_WORDS:
        return f"{_TYPE_WORDS[kind]}, {_got(value)}"
    if kind == "greater_than" and ctx.get("gt") == 0:
        return f"a positive number, got {value!r}"
    if kind == "greater_than_equal":
        return f"a number >= {ctx['ge']}, got {value!r}"
    if kind == "dataclass_type":
        return f"a mapping, {_got(value)}"
    return f"{err['msg'][0].lower()}{err['msg'][1:]}, {_got(value)}"


class _Validator:
    """Collects every problem of one profile, then raises them together."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.problems: list[tuple[str, str]] = []

    def fail(self, key: str, expected: str) -> None:
        self.problems.append((key, expected))

    def section(self, cls: type, key: str, value: Any) -> Any:
        """``value`` validated as ``cls``, or None after recording its problems."""
        if not isinstance(value, dict):
            self.fail(key, f"a mapping, {_got(value)}")
            return None
        try:
            return TypeAdapter(cls).validate_python(value)
        except ValidationError as exc:
            fields = list(cls.__dataclass_fields__)
            for err in exc.errors():
                self.fail(_key(key, err["loc"]), _expected(err, fields))
            return None

    def profile(self, raw: dict) -> Profile:
        for k in raw:
            if k not in _ROOT_KEYS:
                self.fail(str(k), f"one of {_ROOT_KEYS} (unknown key)")
        namespace = None
        if "namespace" not in raw:
            self.fail("namespace", "a namespace name (required)")
        elif not isinstance(raw["namespace"], str):
            self.fail("namespace", f"a name (string), {_got(raw['namespace'])}")
        else:
            try:
                namespace = _key_chunk("namespace", raw["namespace"])
            except ProtocolError as exc:
                self.fail("namespace", exc.reason)
        zenoh = self.section(ZenohSection, "zenoh", raw.get("zenoh") or {})
        if zenoh is not None:
            self.zenoh_checks(zenoh)
        scenes = self.scenes(raw)
        robots = self.robots(raw)
        services = self.services(raw.get("services") or {})
        hosts = self.hosts(raw.get("hosts") or {}, services)
        if not self.problems:
            profile = Profile(self.path, namespace, zenoh, scenes, [r for _, r in robots], services, hosts, raw)
            self.cross_checks(profile, robots)
        if self.problems:
            raise ProfileError(self.path, *self.problems[0], more=self.problems[1:])
        return profile

    def zenoh_checks(self, z: ZenohSection) -> None:
        auth = z.auth
        for k in auth:
            if k not in ("user", "password_file"):
                self.fail(f"zenoh.auth.{k}", "one of ['user', 'password_file'] (unknown key)")
        if auth and set(auth) != {"user", "password_file"}:
            self.fail("zenoh.auth", "both user and password_file (usrpwd authentication)")
        for k, v in auth.items():
            if not isinstance(v, str):
                self.fail(f"zenoh.auth.{k}", f"a string, {_got(v)}")
        if z.mode == "client" and not (z.router or z.connect):
            self.fail("zenoh.connect", "an endpoint to connect to (client mode needs a router)")

    def scenes(self, raw: dict) -> list[Scene]:
        if "scene" in raw and "scenes" in raw:
            self.fail("scene", "either `scene` or `scenes`, not both")
            return []
        if "scene" in raw:
            items, key = [raw["scene"]], "scene"
        else:
            items, key = raw.get("scenes"), "scenes"
            if items is None:
                self.fail("scenes", "a list of {id, persons} (required)")
                return []
            if isinstance(items, dict):
                spec = self.section(SceneCount, "scenes", items)
                if spec is None:
                    return []
                items = [{"id": f"{spec.prefix}{i}", "persons": list(spec.persons)} for i in range(spec.count)]
            if not isinstance(items, list):
                self.fail(key, f"a list of {{id, persons}}, {_got(items)}")
                return []
        scenes, seen = [], set()
        for i, item in enumerate(items):
            k = key if key == "scene" else f"scenes[{i}]"
            scene = self.section(Scene, k, item)
            if scene is None:
                continue
            if scene.id in seen:
                self.fail(f"{k}.id", f"a unique scene id ({scene.id!r} repeats)")
            seen.add(scene.id)
            scenes.append(scene)
        if not items:
            self.fail(key, "at least one scene")
        return scenes

    def robots(self, raw: dict) -> list[tuple[str, RobotSection]]:
        """(key, robot) of ``robot:`` (one) or ``robots:`` (a list)."""
        if "robot" in raw and "robots" in raw:
            self.fail("robots", "either `robot` or `robots`, not both")
            return []
        if raw.get("robots") is None:
            items = [] if raw.get("robot") is None else [("robot", raw["robot"])]
        elif not isinstance(raw["robots"], list) or not raw["robots"]:
            self.fail("robots", f"a list of {{name, stands_in_for, scene, urdf}}, {_got(raw['robots'])}")
            return []
        else:
            items = [(f"robots[{i}]", item) for i, item in enumerate(raw["robots"])]
        out, names = [], set()
        for key, item in items:
            robot = self.section(RobotSection, key, item)
            if robot is None:
                continue
            if robot.name in names:  # its keys are echo/<ns>/robot/<name>/...
                self.fail(f"{key}.name", f"a unique robot name ({robot.name!r} repeats)")
            names.add(robot.name)
            out.append((key, robot))
        return out

    def services(self, s: Any) -> dict[str, ServiceConfig]:
        if not isinstance(s, dict):
            self.fail("services", f"a mapping, {_got(s)}")
            return {}
        out: dict[str, ServiceConfig] = {}
        for name, body in s.items():
            key = f"services.{name}"
            try:
                _key_chunk(key, str(name))
            except ProtocolError as exc:
                self.fail(key, exc.reason)
                continue
            body = {} if body is None else body
            kind = body.get("kind", name) if isinstance(body, dict) else name
            if kind not in CONFIG_FOR_KIND:
                self.fail(f"{key}.kind" if "kind" in body else key,
                          f"a service kind, one of {list(CONFIG_FOR_KIND)} (got {kind!r})")
                continue
            cfg = self.section(CONFIG_FOR_KIND[kind], key, {**body, "kind": kind} if isinstance(body, dict) else body)
            if cfg is not None:
                out[str(name)] = cfg
        if [c.kind for c in out.values()].count("router") > 1:
            self.fail("services", "at most one router service")
        return out

    def hosts(self, h: Any, services: dict[str, ServiceConfig]) -> dict[str, list[str]]:
        if not isinstance(h, dict):
            self.fail("hosts", f"a mapping, {_got(h)}")
            return {}
        out = {}
        for host, names in h.items():
            names = _as_list(names)
            if not isinstance(names, list):
                self.fail(f"hosts.{host}", f"a list of service names, {_got(names)}")
                continue
            for i, n in enumerate(names):
                if n not in services:
                    self.fail(f"hosts.{host}[{i}]", f"a service of this profile ({sorted(services)}), got {n!r}")
            out[str(host)] = list(names)
        return out

    def cross_checks(self, profile: Profile, robots: list[tuple[str, RobotSection]]) -> None:
        """What one section alone cannot say: references between sections."""
        for name, cfg in profile.services.items():
            if hasattr(cfg, "scenes"):
                _, problem = _select(f"services.{name}.scenes", cfg.scenes, profile.scenes)
                if problem:
                    self.fail(*problem)
        kinds = {c.kind for c in profile.services.values()}
        if "router" in kinds and not profile.zenoh.router:
            self.fail("zenoh.router", "an endpoint for the router service to listen on (services.router is set)")
        if kinds & {"retarget", "smooth", "sim", "ros2"} and not profile.robots:
            self.fail("robot", "a robot section (retarget/smooth/sim/ros2 services need one)")
        if len(profile.robots) > 1:
            for name, cfg in profile.services.items():
                if cfg.kind in ONE_ROBOT_KINDS:
                    self.fail(f"services.{name}", _one_robot(len(profile.robots)))
        taken: dict[tuple[str, str], str] = {}
        for key, robot in robots:
            if not self.robot_scene(profile, key, robot):
                continue
            role = (robot.scene, robot.stands_in_for)
            if role in taken:
                self.fail(f"{key}.stands_in_for", f"a person no other robot stands in for ({robot.stands_in_for} "
                                                  f"of scene {robot.scene} is {taken[role]}'s)")
            taken.setdefault(role, robot.name)
        self.hri_checks(profile, kinds)

    def robot_scene(self, profile: Profile, key: str, robot: RobotSection) -> bool:
        """Whether the robot's person is in its scene; without ``scene`` it gets the first scene
        that has the person."""
        scenes = [s for s in profile.scenes if robot.scene in (None, s.id)]
        match = [s for s in scenes if robot.stands_in_for in s.persons]
        if match:
            robot.scene = match[0].id
        elif robot.scene is None:
            self.fail(f"{key}.stands_in_for", f"a person of some scene, got {robot.stands_in_for!r}")
        elif not scenes:
            self.fail(f"{key}.scene", f"a scene id of this profile ({profile.scene_ids()[:8]}), got {robot.scene!r}")
        else:
            self.fail(f"{key}.stands_in_for",
                      f"a person of scene {robot.scene} ({scenes[0].persons}), got {robot.stands_in_for!r}")
        return bool(match)

    def hri_checks(self, profile: Profile, kinds: set[str]) -> None:
        """``hri: shared``: the worker publishes the robot's targets, so it owns the robot's
        two-person scene and no retarget service publishes on the same key."""
        for name, cfg in profile.services.items():
            if not isinstance(cfg, ForecastConfig) or cfg.hri != "shared":
                continue
            key = f"services.{name}.hri"
            if len(profile.robots) > 1:
                self.fail(key, _one_robot(len(profile.robots)))
                continue
            robot = profile.robots[0] if profile.robots else None
            if robot is None or robot.scene is None:
                self.fail(key, "a robot section (hri: shared forecasts the robot)")
                continue
            if "retarget" in kinds:
                self.fail(key, "no retarget service in the profile (hri: shared publishes the robot's targets "
                               "itself; two publishers would fight over one key)")
            scenes, _ = _select(f"services.{name}.scenes", cfg.scenes, profile.scenes)
            scene = next((s for s in scenes if s.id == robot.scene), None)
            if scene is None:
                self.fail(key, f"the robot's scene {robot.scene!r} among services.{name}.scenes")
            elif len(scene.persons) != 2:
                self.fail(key, f"a two-person robot scene (the robot and its human partner), {robot.scene!r} "
                               f"has {scene.persons}")


_SHARD = re.compile(r"^shard\s+(\d+)\s*/\s*(\d+)$")


def _select(key: str, selector: Any, scenes: list[Scene]) -> tuple[list[Scene], tuple[str, str] | None]:
    """Scenes a selector picks, or the (key, expected) problem with it."""
    if selector in (None, "all", "*"):
        return list(scenes), None
    if isinstance(selector, str):
        m = _SHARD.match(selector.strip())
        if not m:
            return [], (key, f"'all', a list of scene ids or 'shard k/n', got {selector!r}")
        k, n = int(m.group(1)), int(m.group(2))
        if n < 1 or not 0 <= k < n:
            return [], (key, f"'shard k/n' with 0 <= k < n, got {selector!r}")
        return [s for i, s in enumerate(scenes) if i % n == k], None
    if isinstance(selector, list):
        ids = {s.id: s for s in scenes}
        for i, sid in enumerate(selector):
            if sid not in ids:
                return [], (f"{key}[{i}]", f"a scene id of this profile ({sorted(ids)}), got {sid!r}")
        return [ids[sid] for sid in selector], None
    return [], (key, f"'all', a list of scene ids or 'shard k/n', got {selector!r}")
