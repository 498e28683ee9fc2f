"""Runtime primitives shared by every ECHO-HRI process: session, health, stats, shutdown.

Every service is one OS process built on ``Service``:

* a zenoh session opened from the profile's ``zenoh`` section (``zenoh_config``);
* a liveliness token on ``echo/<ns>/health/<service>`` so the launcher and monitor see it live;
* ``ServiceStats`` once a second on ``echo/<ns>/stats/<service>`` from a ``StatsCollector``;
* ``subscribe(key, handler)`` that decodes with ``protocol.codec`` and, on a ``ProtocolError``,
  logs once per (kind, field), counts it and keeps going: one bad publisher must not kill a stage;
* a single-threaded event loop (``run``): zenoh callbacks only decode and enqueue, handlers and
  timers run on the loop thread, so service code needs no locks;
* SIGINT/SIGTERM → the loop ends, everything is undeclared and the session closed.
"""

from __future__ import annotations

import heapq
import itertools
import json
import logging
import os
import queue
import re
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import zenoh

from protocol import keys
from protocol.errors import ProtocolError
from services.profile import Profile, ZenohSection

LATENCY_WINDOW = 2048  # samples kept per latency series (≈ 1 min at 30 Hz)
DRAIN_BUDGET_S = 0.005  # longest run of handlers before after-drain hooks and timers get a turn
ERROR_LOG_INTERVAL_S = 10.0  # a failing handler's traceback is logged at most this often
PARENT_ENV = "ECHO_HRI_PARENT_PID"  # set by the launcher: a child stops when its launcher is gone


# ----------------------------------------------------------------------------- zenoh config


def zenoh_config(section: ZenohSection, role: str = "service", connect: list[str] | None = None,
                 service: str = "client") -> Any:
    """Build a ``zenoh.Config`` for a service (``role="service"``) or the router process.

    The router listens on ``section.router``; every other process runs in ``section.mode``
    (peer/client), connects to the router plus ``section.connect``, and as a peer listens on
    ``section.listen`` so gossip can link peers directly.
    """
    cfg = zenoh.Config()
    if role == "router":
        if not section.router:
            raise ValueError("zenoh.router: the router process needs an endpoint to listen on")
        mode, listen, conn = "router", [section.router], list(section.connect)
    else:
        mode = section.mode
        conn = list(connect if connect is not None else section.connect)
        if section.router and section.router not in conn:
            conn.insert(0, section.router)
        listen = [] if mode == "client" else list(section.listen)
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(conn))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(bool(section.multicast)))
    cfg.insert_json5("timestamping/enabled", json.dumps(bool(section.timestamping)))
    _apply_security(cfg, section, role, service)
    return cfg


def _expand(value: Any, service: str, where: str) -> Any:
    """``${ENV}`` and ``{service}`` in string values (recursively), so one profile template
    serves every host: each process finds its own certificate/password files."""
    if isinstance(value, str):
        out = os.path.expandvars(value).replace("{service}", service)
        if re.search(r"\$\{?[A-Za-z_]", out):  # expandvars leaves unset variables as they were
            raise ValueError(f"{where}: environment variable in {value!r} is not set")
        return out
    if isinstance(value, dict):
        return {k: _expand(v, service, where) for k, v in value.items()}
    if isinstance(value, list):
        return [_expand(v, service, where) for v in value]
    return value


def _apply_security(cfg: Any, section: ZenohSection, role: str, service: str) -> None:
    """zenoh.config / router_config passthrough and usrpwd credentials (docs/security.md)."""
    layers = [("zenoh.config", section.config)] + ([("zenoh.router_config", section.router_config)] if role == "router" else [])
    for where, mapping in layers:
        for path, value in mapping.items():
            try:
                cfg.insert_json5(path, json.dumps(_expand(value, service, f"{where}.{path}")))
            except zenoh.ZError as exc:
                raise ValueError(f"{where}.{path}: zenoh does not accept it ({exc})") from None
    if section.auth:
        user = _expand(section.auth["user"], service, "zenoh.auth.user")
        pw_file = _expand(section.auth["password_file"], service, "zenoh.auth.password_file")
        try:
            password = open(pw_file, encoding="utf-8").read().strip()
        except OSError as exc:
            raise ValueError(f"zenoh.auth.password_file: cannot read {pw_file}: {exc.strerror}") from None
        if not password:
            raise ValueError(f"zenoh.auth.password_file: {pw_file} is empty")
        cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password))


class ZenohConnectError(zenoh.ZError):
    """A session could not open: names the endpoints and the likely cause, in one line."""


def open_session(section: ZenohSection, role: str = "service", wait_s: float = 10.0, service: str = "client") -> Any:
    """Open the session; a client retries for ``wait_s`` because the router may start later.

    (A peer opens at once and zenoh keeps retrying its connect endpoints in the background.)
    """
    deadline = time.monotonic() + wait_s
    delay = 0.05
    while True:
        try:
            return zenoh.open(zenoh_config(section, role, service=service))
        except zenoh.ZError as exc:
            if role != "router" and section.mode == "client" and time.monotonic() < deadline:
                time.sleep(delay)
                delay = min(delay * 2, 1.0)
                continue
            raise ZenohConnectError(_connect_problem(section, role, exc)) from exc


def _connect_problem(section: ZenohSection, role: str, exc: Exception) -> str:
    """Which endpoint refused and what usually causes it."""
    detail = str(exc).split(" at /")[0].strip()
    if role == "router":
        return (f"zenoh router: cannot listen on {section.router} ({detail}): the port is taken (another "
                f"router?) or its TLS certificate/key cannot be read")
    eps = ([section.router] if section.router else []) + [e for e in section.connect if e != section.router]
    causes = ["no router is listening there (start `echo-hri launch` on the router's host, or `echo-hri run router`)"]
    if any(e.startswith(("tls/", "quic/")) for e in eps):
        causes.append("TLS mismatch: the router's certificate is not signed by zenoh.config "
                      "transport/link/tls/root_ca_certificate, or its name differs from the endpoint's host")
    if section.auth:
        causes.append(f"the router refused user {section.auth.get('user')!r} (zenoh.auth)")
    return f"zenoh: cannot connect to {', '.join(eps) or '(no endpoint)'} ({detail}); likely: " + "; or ".join(causes)


# ----------------------------------------------------------------------------- stats


@dataclass
class _Series:
    samples: deque = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))
    count: int = 0


class StatsCollector:
    """Counters, rates and latency percentiles of one process; thread-safe.

    Rates are counter deltas over the time since the previous ``snapshot`` (so the 1 Hz stats
    publisher reports per-second rates); latency percentiles cover the last ``LATENCY_WINDOW``
    samples of each series.
    """

    def __init__(self, service: str, clock: Callable[[], float] = time.monotonic) -> None:
        self.service = service
        self._clock = clock
        self._lock = threading.Lock()
        self._counters: dict[str, int] = {}
        self._latency: dict[str, _Series] = {}
        self._started = clock()
        self._last_t = self._started
        self._last_counts: dict[str, int] = {}

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counters[name] = self._counters.get(name, 0) + n

    def latency(self, name: str, ms: float) -> None:
        with self._lock:
            s = self._latency.setdefault(name, _Series())
            s.samples.append(float(ms))
            s.count += 1

    def counters(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counters)

    def percentiles(self, name: str) -> tuple[float, float, float, int]:
        """(p50, p99, max, total count) of a latency series; NaNs when empty."""
        with self._lock:
            s = self._latency.get(name)
            values = np.fromiter(s.samples, float) if s else np.empty(0)
            count = s.count if s else 0
        if values.size == 0:
            return float("nan"), float("nan"), float("nan"), count
        p50, p99 = np.percentile(values, [50, 99])
        return float(p50), float(p99), float(values.max()), count

    def snapshot(self) -> Any:
        """A ``protocol.messages.ServiceStats`` of now; advances the rate window."""
        from protocol.messages import LatencySummary, ServiceStats

        now = self._clock()
        with self._lock:
            dt = max(now - self._last_t, 1e-9)
            counters = dict(self._counters)
            rates = {k: (v - self._last_counts.get(k, 0)) / dt for k, v in counters.items()}
            self._last_t, self._last_counts = now, counters
            names = list(self._latency)
        latency = {}
        for name in names:
            p50, p99, mx, count = self.percentiles(name)
            if count:
                latency[name] = LatencySummary(p50=p50, p99=p99, max=mx, count=count)
        return ServiceStats(
            service=self.service,
            stamp_ns=time.time_ns(),
            uptime_s=now - self._started,
            rates_hz=rates,
            counters=counters,
            latency_ms=latency,
        )


# ----------------------------------------------------------------------------- service


class Service:
    """One ECHO-HRI process: session + health token + stats + event loop + clean shutdown.

    Use as a context manager or call ``start()``/``close()``::

        with Service("forecast", profile) as svc:
            svc.subscribe(keys.all_skeletons(svc.ns), on_frame)
            svc.every(1 / 30, tick)
            svc.run()
    """

    def __init__(self, name: str, profile: Profile, stats_period_s: float = 1.0, install_signals: bool = True) -> None:
        self.name = keys._chunk("service", name)
        self.health_name = self.name  # the liveliness token's name (a standby takes over another's)
        self.profile = profile
        self.ns = profile.namespace
        self.log = logging.getLogger(f"echo.{name}")
        self.stats = StatsCollector(name)
        self.session: Any = None
        self._stats_period = stats_period_s
        self._install_signals = install_signals
        self._token: Any = None
        self._subs: list[Any] = []
        self._pubs: dict[str, Any] = {}
        self._pub_lock = threading.Lock()
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._timers: list[tuple[float, int, float, Callable[[], None]]] = []
        self._tick = itertools.count()
        self._stop = threading.Event()
        self._stats_thread: threading.Thread | None = None
        self._rejected_logged: set[tuple[str, str]] = set()
        self._closed = False
        self._old_handlers: dict[int, Any] = {}
        self._after_drain: list[Callable[[], None]] = []
        self._error_logged: dict[str, float] = {}
        parent = os.environ.get(PARENT_ENV)
        self._parent_pid = int(parent) if parent and parent.isdigit() else None

    # -- lifecycle -------------------------------------------------------------------------

    def __enter__(self) -> "Service":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self, healthy: bool = True) -> "Service":
        """Open the session; ``healthy=False`` leaves the health token to ``declare_healthy``
        (a service that must fetch state first is not up until it has it)."""
        entry = self.profile.services.get(self.name)
        kind = entry.kind if entry is not None else self.name
        role = "router" if kind == "router" else "service"
        self.session = open_session(self.profile.zenoh, role, service=self.name)
        if healthy:
            self.declare_healthy()
        if self._install_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
        self._stats_thread = threading.Thread(target=self._stats_loop, name=f"{self.name}-stats", daemon=True)
        self._stats_thread.start()
        self.log.info("started (ns=%s, zid=%s, mode=%s)", self.ns, self.session.zid(), role if role == "router" else self.profile.zenoh.mode)
        return self

    def declare_healthy(self, name: str | None = None) -> None:
        """The liveliness token ``echo/<ns>/health/<name>`` (default: ours): launcher and monitor
        see us up. A new name replaces the token held so far (a standby taking over)."""
        if name is not None and name != self.health_name:
            if self._token is not None:
                _quiet(self._token.undeclare)
                self._token = None
            self.health_name = keys._chunk("service", name)
        if self._token is None:
            self._token = self.session.liveliness().declare_token(keys.health(self.ns, self.health_name))

    def alive(self, name: str, timeout_s: float = 1.0, link_wait_s: float = 5.0) -> bool:
        """Whether some process holds the health token of service ``name`` now.

        A peer's session opens before its links do; asked before it has one, zenoh would answer
        "nobody" for a token that exists, so this first waits (up to ``link_wait_s``) for a link."""
        deadline = time.monotonic() + link_wait_s
        info = self.session.info
        while not (list(info.routers_zid()) or list(info.peers_zid())) and time.monotonic() < deadline:
            time.sleep(0.02)
        # Right after the link is up the router's declarations may still be on their way, and a query
        # can come back empty for a token that exists: ask again before answering "nobody".
        for _ in range(3):
            replies = self.session.liveliness().get(keys.health(self.ns, name), timeout=timeout_s)
            if any(r.ok is not None for r in replies):
                return True
            time.sleep(0.2)
        return False

    @staticmethod
    def python_threads() -> list[str]:
        """Names of this process's Python threads (zenoh's Rust threads not included): a process
        serving many robots or scenes must not grow one per robot."""
        return sorted(t.name for t in threading.enumerate() if not isinstance(t, threading._DummyThread))

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.log.info("signal %s: stopping", signal.Signals(signum).name)
        self.stop()

    def stop(self) -> None:
        """Ask the loop to end (thread-safe, idempotent)."""
        self._stop.set()
        self._queue.put(None)

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.stop()
        if self._stats_thread is not None:
            self._stats_thread.join(timeout=2.0)
        for sub in self._subs:
            _quiet(sub.undeclare)
        for pub in self._pubs.values():
            _quiet(pub.undeclare)
        if self._token is not None:
            _quiet(self._token.undeclare)
        if self.session is not None:
            _quiet(self.session.close)
        for sig, old in self._old_handlers.items():
            _quiet(lambda: signal.signal(sig, old))
        self.log.info("stopped")

    # -- publish / subscribe ---------------------------------------------------------------

    def publisher(self, key: str) -> Any:
        pub = self._pubs.get(key)
        if pub is None:
            with self._pub_lock:  # publish may come from zenoh callback threads too
                pub = self._pubs.get(key)
                if pub is None:
                    pub = self._pubs[key] = declare_publisher(self.session, key, self.profile.zenoh.publisher_cache)
        return pub

    def publish(self, key: str, msg: Any) -> None:
        """Encode and put ``msg`` on ``key``; counts ``published.<kind>``."""
        from protocol.codec import encode

        self.publisher(key).put(encode(msg))
        self.stats.count(f"published.{_kind_of(key)}")

    def subscribe(self, key: str, handler: Callable[[Any], None], *, inline: bool = False, cls: type | None = None) -> None:
        """Decode every sample on ``key`` and hand the message to ``handler``.

        The message class comes from the concrete key's kind (``protocol.codec.decode_key``)
        unless ``cls`` is given. Handlers run on the loop thread (``run``) unless ``inline``, in
        which case they run on zenoh's callback thread (for latency-critical, lock-aware code).
        """
        from protocol.codec import decode, decode_key

        def on_sample(sample: Any) -> None:
            k = str(sample.key_expr)
            try:
                parsed = keys.parse(k)
                payload = sample.payload.to_bytes()
                msg = decode(cls, payload) if cls is not None else decode_key(k, payload)
                check_key_matches(parsed, msg)
            except ProtocolError as exc:
                self._reject(k, exc)
                return
            self.stats.count(f"received.{parsed.kind}")
            if inline:
                self._call(handler, msg)
            else:
                self._queue.put((handler, msg))

        # indirect=False: run on zenoh's receiving thread instead of handing each sample to a
        # Python thread of the subscriber's own first: no thread per subscription, and no second
        # wake-up per sample (one hop at 30 Hz, both kinds side by side, 5 runs: p99 0.43-3.0 ms
        # with the hand-off, 0.41-0.55 ms without; p50 equal).
        self._subs.append(self.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False)))

    def subscribe_raw(self, key: str, handler: Callable[[Any], None]) -> None:
        """Samples without decoding (recorder); handler runs on zenoh's thread."""
        self._subs.append(self.session.declare_subscriber(key, handler))

    def latch(self, key: str) -> None:
        """Keep the newest sample of every concrete key under ``key`` and answer queries for them,
        so a process started later gets state published before it (``fetch``): zenoh's
        publisher cache would not do, the publisher (``echo-hri intent``) is gone by then."""
        latest: dict[str, bytes] = {}
        lock = threading.Lock()

        def on_sample(sample: Any) -> None:
            with lock:
                latest[str(sample.key_expr)] = sample.payload.to_bytes()

        def on_query(query: Any) -> None:
            with lock:
                items = list(latest.items())
            for k, payload in items:
                if zenoh.KeyExpr(k).intersects(query.key_expr):
                    query.reply(k, payload)

        self._subs.append(self.session.declare_subscriber(key, on_sample))
        self._subs.append(self.session.declare_queryable(key, on_query))

    def fetch(self, key: str, timeout_s: float = 1.0) -> list[Any]:
        """Decoded replies of every latch (``latch``) holding samples under ``key``; bad ones
        are rejected and counted like bad samples."""
        from protocol.codec import decode_key

        out = []
        replies = self.session.get(key, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE,
                                   timeout=timeout_s)
        for reply in replies:
            if reply.ok is None:
                continue
            k = str(reply.ok.key_expr)
            try:
                msg = decode_key(k, reply.ok.payload.to_bytes())
                check_key_matches(keys.parse(k), msg)
            except ProtocolError as exc:
                self._reject(k, exc)
                continue
            out.append(msg)
        return out

    def watch_health(self, handler: Callable[[str, bool], None]) -> None:
        """``handler(health_key, alive)`` for every liveliness token of the namespace, the ones
        alive now first (history); runs on zenoh's thread. Undeclared by ``close``."""
        def on_token(sample: Any) -> None:
            handler(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._subs.append(self.session.liveliness().declare_subscriber(keys.all_health(self.ns), on_token,
                                                                      history=True))

    def _reject(self, key: str, exc: ProtocolError) -> None:
        try:
            kind = keys.parse(key).kind
        except ProtocolError:
            kind = "unknown"
        self.stats.count(f"rejected.{kind}")
        tag = (kind, exc.field)
        if tag not in self._rejected_logged:
            self._rejected_logged.add(tag)
            self.log.warning("rejected %s on %s: %s (further %s/%s rejections counted, not logged)",
                             kind, key, exc, kind, exc.field)

    # -- loop ------------------------------------------------------------------------------

    def every(self, period_s: float, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the loop thread every ``period_s`` (fixed rate, no drift)."""
        if period_s <= 0:
            raise ValueError(f"timer period must be > 0, got {period_s}")
        heapq.heappush(self._timers, (time.monotonic() + period_s, next(self._tick), period_s, fn))

    def after(self, delay_s: float, fn: Callable[[], None]) -> None:
        """Run ``fn`` once on the loop thread after ``delay_s`` (loop thread only)."""
        heapq.heappush(self._timers, (time.monotonic() + max(0.0, delay_s), next(self._tick), None, fn))

    def post(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the loop thread soon (thread-safe)."""
        self._queue.put((lambda _: fn(), None))

    def run(self, duration_s: float | None = None) -> None:
        """Process handlers and timers until ``stop()``, a signal, or ``duration_s``."""
        deadline = None if duration_s is None else time.monotonic() + duration_s
        while not self._stop.is_set():
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            while self._timers and self._timers[0][0] <= now:
                due, tid, period, fn = heapq.heappop(self._timers)
                if period is not None:
                    nxt = due + period
                    if nxt < now:  # fell behind (long model call): skip, don't burst
                        nxt = now + period - ((now - due) % period)
                    heapq.heappush(self._timers, (nxt, tid, period, fn))
                self._call(fn)
                now = time.monotonic()
            wake = min([t[0] for t in self._timers[:1]] + ([deadline] if deadline else []), default=now + 0.5)
            timeout = max(0.0, min(wake - time.monotonic(), 0.5))
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                continue
            self._drain(item)

    def after_drain(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the loop thread after each burst of handled messages.

        Why: a stage that batches (forecast) or coalesces (retarget keeps only the newest
        forecast) handles the messages that arrived together first, then acts once.
        """
        self._after_drain.append(fn)

    def _drain(self, item: Any) -> None:
        deadline = time.monotonic() + DRAIN_BUDGET_S
        handled = 0
        while item is not None:
            handler, msg = item
            self._call(handler, msg)
            handled += 1
            if time.monotonic() >= deadline:  # a flood must not starve timers and batches
                break
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
        if handled:
            for fn in self._after_drain:
                self._call(fn)

    def _call(self, fn: Callable, *args: Any) -> None:
        try:
            fn(*args)
        except Exception:  # a bad message/handler bug must not end the service
            self.stats.count("handler_errors")
            name = getattr(fn, "__name__", repr(fn))
            now = time.monotonic()
            last = self._error_logged.get(name)
            if last is None or now - last >= ERROR_LOG_INTERVAL_S:  # a 30 Hz failure must not flood the log
                self._error_logged[name] = now
                self.log.exception("handler %s failed (repeats counted in handler_errors, logged every %.0f s)",
                                   name, ERROR_LOG_INTERVAL_S)

    def _stats_loop(self) -> None:
        key = keys.stats(self.ns, self.name)
        from protocol.codec import encode

        pub = declare_publisher(self.session, key, self.profile.zenoh.publisher_cache)
        try:
            while not self._stop.wait(self._stats_period):
                if self._parent_pid is not None and os.getppid() != self._parent_pid:
                    self.log.warning("launcher (pid %d) is gone: stopping", self._parent_pid)
                    self.stop()
                    break
                try:
                    pub.put(encode(self.stats.snapshot()))
                except Exception:
                    self.log.exception("stats publish failed")
        finally:
            _quiet(pub.undeclare)


def declare_publisher(session: Any, key: str, cache: int = 0) -> Any:
    """A publisher on ``key``; with ``cache > 0`` an advanced one keeping its last ``cache``
    samples for late joiners (a restarted recorder recovers its gap from them)."""
    if cache <= 0:
        return session.declare_publisher(key)
    import zenoh.ext as zext

    return zext.declare_advanced_publisher(session, key, cache=zext.CacheConfig(max_samples=cache),
                                           publisher_detection=True)


def check_key_matches(parsed: keys.ParsedKey, msg: Any) -> None:
    """ProtocolError("key.<name>") when a message names another scene/person/robot/service than
    the key it arrived on. Why: stages route by key but act on the payload's names, so a forecast
    of scene B put on scene A's key would otherwise drive scene A's robot."""
    for name in ("scene", "person", "robot", "service"):
        want = getattr(parsed, name)
        have = getattr(msg, name, want)
        if want is not None and have != want:
            raise ProtocolError(f"key.{name}", f"payload {name} {have!r} does not match the key's {want!r}")


def _kind_of(key: str) -> str:
    try:
        return keys.parse(key).kind
    except ProtocolError:
        return "other"


def _quiet(fn: Callable[[], Any]) -> None:
    try:
        fn()
    except Exception:  # shutdown best effort: the session may already be gone
        pass


def configure_logging(service: str, level: int = logging.INFO) -> None:
    """Log lines carry the service name, so the launcher's prefixed stream stays readable."""
    root = logging.getLogger()
    if not root.handlers:
        logging.basicConfig(level=level, format=f"%(asctime)s %(levelname)s [{service}:%(name)s] %(message)s")
    os.environ.setdefault("RUST_LOG", "warn")
