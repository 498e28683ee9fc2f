"""``echo-hri launch PROFILE``: every service of a profile as its own process, supervised.

* start order: the router first (its endpoint must accept connections before peers arrive),
  then the services in profile order;
* each child is ``echo-hri run <name> --profile P [--set ...]`` in its own process group, its
  output prefixed with ``[name]`` on our stdout;
* before anything is spawned, ``services.preflight`` checks what this host starts (robot and
  URDF, device, listen ports, sources, secrets, checkpoints) and refuses with every problem;
* a child that crashes (non-zero exit or a signal) is restarted after a backoff (``0.2 s``,
  doubling to ``5 s``; back to 0.2 s once it has stayed up ``10 s``); one that exits 0 by itself
  (a finished source) is left finished; one that dies within ``FAST_EXIT_S`` of starting
  ``CRASH_LOOP_N`` times in a row stops the launch (``LaunchError`` naming it and its last error
  line): it will not get better by restarting;
* health comes from the liveliness tokens ``echo/<ns>/health/<service>``: changes are logged and
  ``Launcher.health()`` says which services are alive now;
* SIGINT/SIGTERM or ``duration_s`` → SIGTERM to every child (router last), SIGKILL after a grace.

Children get ``ECHO_HRI_PARENT_PID`` so they stop by themselves if the launcher is killed.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

from services.profile import Profile, load_profile

log = logging.getLogger("echo.launch")

BACKOFF_START_S = 0.2
BACKOFF_MAX_S = 5.0
STABLE_AFTER_S = 10.0
STOP_GRACE_S = 8.0
HEALTHY_WAIT_S = 60.0
FAST_EXIT_S = 5.0  # a child dying this soon after start has a problem a restart will not fix...
CRASH_LOOP_N = 3  # ...once it happened this many times in a row
ROUTER_WAIT_S = 30.0  # how long a host without the router waits for the router's endpoint


class LaunchError(RuntimeError):
    """The launch cannot go on (a service crash-loops, the router is unreachable); one line."""


@dataclass
class Child:
    name: str
    kind: str
    args: list[str]
    proc: subprocess.Popen | None = None
    started_at: float = 0.0
    restarts: int = 0
    backoff_s: float = BACKOFF_START_S
    restart_at: float | None = None
    exits: list[int] = field(default_factory=list)
    finished: bool = False  # exited 0 on its own: not restarted
    reader: threading.Thread | None = None
    fast_exits: int = 0  # consecutive exits within FAST_EXIT_S of starting
    tail: deque = field(default_factory=lambda: deque(maxlen=40))  # its last output lines

    def last_error(self) -> str:
        """The line that most likely says why it died: the last ``error:``/``...Error:`` line."""
        lines = [line.strip() for line in self.tail if line.strip()]
        for line in reversed(lines):
            if line.startswith("error:") or ("Error" in line.split(":")[0] and ":" in line):
                return line
        return lines[-1] if lines else "(no output)"


def child_command(name: str, profile_path: Path, overrides: list[str]) -> list[str]:
    cmd = [sys.executable, "-c", "from services.cli import main; main()", "run", name, "--profile", str(profile_path)]
    for o in overrides:
        cmd += ["--set", o]
    return cmd


def _wait_tcp(endpoint: str, timeout_s: float, alive: Callable[[], bool] = lambda: True) -> bool:
    """True once ``tcp/host:port`` (or tls/) accepts a connection (the router is listening);
    False after ``timeout_s`` or as soon as ``alive()`` says the process that should listen died."""
    proto, _, addr = endpoint.partition("/")
    if proto not in ("tcp", "tls"):
        return True
    host, _, port = addr.split("#")[0].rpartition(":")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and alive():
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


class Launcher:
    def __init__(self, profile_path: str | Path, overrides: list[str] | None = None, host: str | None = None,
                 out: TextIO | None = None, extra_overrides: dict[str, list[str]] | None = None) -> None:
        self.overrides = list(overrides or [])
        self.profile: Profile = load_profile(profile_path, self.overrides)
        self.profile_path = self.profile.path  # a profile name (`demo`) resolved to deploy/demo.yaml
        self.out = out or sys.stdout
        self._out_lock = threading.Lock()
        names = self.profile.services_for_host(host)
        extra = extra_overrides or {}
        ordered = sorted(names, key=lambda n: 0 if self.profile.services[n].kind == "router" else 1)
        # A forecast entry with `standby: true` also runs its hot standby, <name>_standby.
        ordered = [m for n in ordered for m in ([n, f"{n}_standby"] if getattr(self.profile.services[n], "standby", False)
                                                else [n])]
        self.children = [Child(n, self.profile.services[n.removesuffix("_standby")].kind,
                               child_command(n, self.profile_path, self.overrides + extra.get(n, [])))
                         for n in ordered]
        self._stop = threading.Event()
        self._alive: dict[str, bool] = {}
        self._health_lock = threading.Lock()
        self._session: Any = None
        self._live_sub: Any = None
        self.failure: str | None = None  # why the launch stopped on its own (crash loop, no router)
        self.on_health: list[Callable[[str, bool], None]] = []
        self.on_session: list[Callable[[Any], None]] = []  # called with the launcher's zenoh session

    # -- children --------------------------------------------------------------------------

    def _spawn(self, child: Child) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1", ECHO_HRI_PARENT_PID=str(os.getpid()))
        child.proc = subprocess.Popen(child.args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                                      start_new_session=True)
        child.started_at = time.monotonic()
        child.restart_at = None
        child.reader = threading.Thread(target=self._pump, args=(child, child.proc), daemon=True,
                                        name=f"log-{child.name}")
        child.reader.start()
        log.info("started %s (pid %d)%s", child.name, child.proc.pid,
                 f", restart #{child.restarts}" if child.restarts else "")

    def _pump(self, child: Child, proc: subprocess.Popen) -> None:
        width = max(len(c.name) for c in self.children)
        assert proc.stdout is not None
        for raw in proc.stdout:
            line = raw.decode(errors="replace").rstrip("\n")
            child.tail.append(line)
            with self._out_lock:
                self.out.write(f"[{child.name:<{width}}] {line}\n")
                self.out.flush()

    def preflight(self) -> None:
        """Every reason this host's services cannot start, raised together (PreflightError)."""
        from services.preflight import preflight

        preflight(self.profile, [c.name for c in self.children if c.name in self.profile.services])

    def start(self) -> None:
        # The router first, then our own health session: in client mode that session can only
        # open once a router listens (on a hub host, the one we are about to start).
        router = self.profile.zenoh.router
        routers = [c for c in self.children if c.kind == "router"]
        for child in routers:
            self._spawn(child)
            if router and not _wait_tcp(router, 15.0, alive=lambda: child.proc.poll() is None):
                if child.reader is not None:
                    child.reader.join(2.0)  # its last lines say why
                raise LaunchError(f"router: {router} is not accepting connections: the router process "
                                  f"{'exited: ' + child.last_error() if child.proc.poll() is not None else 'did not listen in 15 s'}")
        if router and not routers:
            log.info("waiting for the router at %s", router)
            if not _wait_tcp(router, ROUTER_WAIT_S):
                raise LaunchError(f"zenoh.router: nothing accepts connections on {router} after {ROUTER_WAIT_S:.0f} s: "
                                  f"the router is not started (launch the host that runs it) or a firewall blocks it")
        self._open_health()
        for child in (c for c in self.children if c.kind != "router"):
            self._spawn(child)

    def supervise_once(self) -> None:
        """Reap crashed children and restart those whose backoff has passed."""
        now = time.monotonic()
        for child in self.children:
            if child.finished:
                continue
            if child.proc is not None and child.proc.poll() is not None and child.restart_at is None:
                code = child.proc.returncode
                child.exits.append(code)
                if code == 0:  # stopped by itself (e.g. a source with loop: false): done, not a crash
                    child.finished = True
                    log.info("%s finished (exit 0 after %.1f s); not restarting", child.name, now - child.started_at)
                    continue
                child.fast_exits = child.fast_exits + 1 if now - child.started_at < FAST_EXIT_S else 0
                if child.fast_exits >= CRASH_LOOP_N and not self._stop.is_set():
                    self.failure = (f"{child.name} exited {child.fast_exits} times in a row within {FAST_EXIT_S:.0f} s "
                                    f"of starting (exit {code}); last error: {child.last_error()}")
                    log.error("%s: stopping the launch", self.failure)
                    self._stop.set()
                    continue
                if now - child.started_at >= STABLE_AFTER_S:
                    child.backoff_s = BACKOFF_START_S
                child.restart_at = now + child.backoff_s
                log.warning("%s exited with %s after %.1f s; restarting in %.1f s", child.name, code,
                            now - child.started_at, child.backoff_s)
                child.backoff_s = min(child.backoff_s * 2, BACKOFF_MAX_S)
            if child.restart_at is not None and now >= child.restart_at and not self._stop.is_set():
                child.restarts += 1
                self._spawn(child)

    def run(self, duration_s: float | None = None, from_healthy: bool = False) -> None:
        """Supervise until a signal, ``stop()`` or ``duration_s``; then stop everything.

        ``from_healthy``: the duration starts once every service's token is up (at most
        ``HEALTHY_WAIT_S`` after launch), so a short demo is not spent importing torch.
        """
        old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                old[sig] = signal.signal(sig, lambda s, f: self._on_signal(s))
        if duration_s is not None and not duration_s > 0:
            raise LaunchError(f"--duration: a positive number of seconds, got {duration_s}")
        self.preflight()
        started = time.monotonic()
        deadline = None if duration_s is None or from_healthy else started + duration_s
        try:
            self.start()
            while not self._stop.is_set():
                now = time.monotonic()
                if deadline is None and duration_s is not None:
                    names = {c.name for c in self.children}
                    if names <= {n for n, up in self.health().items() if up}:
                        log.info("all %d services healthy after %.1f s; running %.1f s", len(names), now - started,
                                 duration_s)
                        deadline = now + duration_s
                    elif now - started >= HEALTHY_WAIT_S:
                        log.warning("not all services healthy after %.0f s; running %.1f s anyway", HEALTHY_WAIT_S,
                                    duration_s)
                        deadline = now + duration_s
                if deadline is not None and now >= deadline:
                    log.info("duration %.1f s reached", duration_s)
                    break
                self.supervise_once()
                self._stop.wait(0.05)
        finally:
            self.shutdown()
            for sig, h in old.items():
                signal.signal(sig, h)
        if self.failure:
            raise LaunchError(self.failure)

    def _on_signal(self, signum: int) -> None:
        log.info("signal %s: stopping all services", signal.Signals(signum).name)
        self._stop.set()

    def stop(self) -> None:
        self._stop.set()

    def shutdown(self) -> None:
        self._stop.set()
        procs = [c for c in reversed(self.children) if c.proc is not None and c.proc.poll() is None]
        routers = [c for c in procs if c.kind == "router"]
        others = [c for c in procs if c.kind != "router"]
        for group in (others, routers):  # the router last, so the others can say goodbye
            for c in group:
                try:
                    os.kill(c.proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + STOP_GRACE_S
            for c in group:
                try:
                    c.proc.wait(max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop in %.0f s: killing", c.name, STOP_GRACE_S)
                    c.proc.kill()
                    c.proc.wait(5)
        for c in self.children:
            if c.reader is not None:
                c.reader.join(timeout=2.0)
        self._close_health()
        log.info("all services stopped (%s)", ", ".join(f"{c.name}: {c.restarts} restart(s)" for c in self.children))

    # -- health ----------------------------------------------------------------------------

    def _open_health(self) -> None:
        import zenoh

        from protocol import keys
        from services.runtime import open_session

        self._session = open_session(self.profile.zenoh)

        def on_token(sample: Any) -> None:
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            alive = sample.kind == zenoh.SampleKind.PUT
            with self._health_lock:
                changed = self._alive.get(name) != alive
                self._alive[name] = alive
            if changed:
                log.info("health: %s %s", name, "up" if alive else "DOWN")
                for fn in self.on_health:
                    fn(name, alive)

        self._live_sub = self._session.liveliness().declare_subscriber(
            keys.all_health(self.profile.namespace), on_token, history=True)
        for fn in self.on_session:
            fn(self._session)

    def _close_health(self) -> None:
        for fn in (getattr(self._live_sub, "undeclare", None), getattr(self._session, "close", None)):
            if fn is not None:
                try:
                    fn()
                except Exception:  # session may already be gone
                    pass
        self._live_sub = self._session = None

    def health(self) -> dict[str, bool]:
        """Service name → alive, from the liveliness tokens seen so far."""
        with self._health_lock:
            return dict(self._alive)

    @property
    def session(self) -> Any:
        return self._session


# ----------------------------------------------------------------------------- demo summary


def watch_streams(session: Any, state: Any) -> list[Any]:
    """Feed a ``services.monitor.MonitorState`` from the streams of its namespace."""
    from protocol import keys

    def on_sample(sample: Any) -> None:
        state.on_message(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())

    return [session.declare_subscriber(keys.everything(state.namespace), on_sample)]


def run_with_summary(profile_path: str | Path, overrides: list[str] | None, duration_s: float | None,
                     host: str | None = None, summary: bool = True, out: TextIO | None = None) -> dict[str, Any]:
    """Launch; with ``summary``, measure stage latencies on the live streams and score the
    recording's forecasts at the end (``echo_model.data.recording.evaluate_recording``)."""
    out = out or sys.stdout
    profile = load_profile(profile_path, overrides)
    extra: dict[str, list[str]] = {}
    recording: Path | None = None
    names = profile.services_for_host(host)
    rec_names = [n for n in names if profile.services[n].kind == "recorder"]
    if summary and rec_names:
        from services.recorder import output_path, unique_path

        name = rec_names[0]
        # A concrete, not yet existing file, so the summary scores this run's recording.
        recording = unique_path(output_path(profile.services[name].out, profile.namespace, name).resolve())
        recording.parent.mkdir(parents=True, exist_ok=True)
        extra[name] = [f"services.{name}.out='{recording}'"]
    launcher = Launcher(profile_path, overrides, host, out=out, extra_overrides=extra)
    state = None
    subs: list[Any] = []
    if summary:
        from services.monitor import MonitorState

        state = MonitorState(profile.namespace, window_s=None)  # the summary covers the whole run
        launcher.on_session.append(lambda session: subs.extend(watch_streams(session, state)))
    launcher.run(duration_s, from_healthy=summary)
    if not summary:
        return {}
    report: dict[str, Any] = {"latency_ms": {}, "streams": {}, "restarts": {c.name: c.restarts for c in launcher.children}}
    if state is not None:
        snap = state.snapshot()
        report["latency_ms"], report["streams"] = snap["latency_ms"], snap["streams"]
    report["recording"] = str(recording) if recording else None
    if recording is not None and recording.is_file():
        _link_latest(recording, profile.namespace)
    report["accuracy"] = _accuracy(recording)
    report["tracking"] = _tracking(recording, profile)
    report["intents"] = _intents(recording)
    out.write(format_summary(report) + "\n")
    out.flush()
    return report


def _link_latest(recording: Path, namespace: str) -> None:
    """``<dir>/<ns>-latest.mcap`` → the newest recording (what deploy/replay.yaml plays)."""
    link = recording.parent / f"{namespace}-latest.mcap"
    try:
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(recording.name)
    except OSError as exc:
        log.warning("could not link %s: %s", link, exc)


def _intents(recording: Path | None) -> list[dict[str, Any]] | None:
    """Intents given during the run and how soon a forecast carried each (services.intent)."""
    if recording is None or not recording.is_file():
        return None
    import dataclasses

    from services.intent import intents_applied

    return [dataclasses.asdict(r) for r in intents_applied(recording)]


def _accuracy(recording: Path | None) -> dict[str, Any] | str:
    if recording is None:
        return "no recorder in this profile: accuracy not measured"
    if not recording.is_file():
        return f"recording {recording} was not written: accuracy not measured"
    from echo_model.data.recording import evaluate_recording

    try:
        return evaluate_recording(recording)
    except Exception as exc:  # a short run may have no full horizon to score: say so
        return f"accuracy not measured: {exc}"


def _tracking(recording: Path | None, profile: Profile) -> dict[str, Any] | None:
    """Tracking error per joint group and capture -> joint state latency from the recorded
    ``.../state`` (echo_model.robots.tracking); None without a recorded robot state."""
    if recording is None or not recording.is_file() or not profile.robots:
        return None
    from echo_model.robots.registry import default_registry
    from echo_model.robots.tracking import recording_tracking

    try:  # several robots have no common joint groups: one group "all"
        groups = default_registry().config(profile.robot.name).joint_groups() if len(profile.robots) == 1 else None
        return recording_tracking(recording, groups)
    except Exception as exc:  # a broken recording must not hide the rest of the summary
        log.warning("tracking error not measured: %s", exc)
        return None


def format_tracking(tr: dict[str, Any]) -> list[str]:
    lines = [f"robot tracking ({tr['pairs']} measured states paired with their command), |measured - commanded| "
             "max over each group's joints, mrad (mm for prismatic):"]
    for group, s in tr["groups"].items():
        lines.append(f"  {group:<22} p50 {s['p50'] * 1e3:7.2f}  p99 {s['p99'] * 1e3:7.2f}  max {s['max'] * 1e3:7.2f}")
    return lines  # capture -> joint state is the monitor's capture_to_state row


def format_summary(report: dict[str, Any]) -> str:
    def ms(v: Any) -> str:
        return f"{'-':>8}" if v is None else f"{v:8.2f}"

    lines = ["", "== summary ==", f"{'stage':<22} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'count':>7}"]
    for stage, s in report.get("latency_ms", {}).items():
        if not s.get("count"):
            continue
        lines.append(f"{stage:<22} {ms(s.get('p50'))} {ms(s.get('p99'))} {ms(s.get('max'))} {s.get('count', 0):>7}")
    kinds: dict[str, int] = {}
    for st in report.get("streams", {}).values():
        kinds[st["kind"]] = kinds.get(st["kind"], 0) + st["count"]
    lines.append("messages: " + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items())))
    restarts = {k: v for k, v in report.get("restarts", {}).items() if v}
    lines.append("restarts: " + (", ".join(f"{k} {v}" for k, v in restarts.items()) if restarts else "none"))
    if report.get("recording"):
        lines.append(f"recording: {report['recording']}")
    acc = report.get("accuracy")
    if isinstance(acc, dict):
        lines.append(f"forecast accuracy on this run ({acc['windows']} forecasts scored, {acc['skipped']} skipped), "
                     f"mm at {', '.join(f'{h:g}s' for h in acc['horizons_s'])} (AJPE: each person's pelvis removed):")
        for metric in ("JPE", "AJPE"):
            for method, errs in acc["methods"].items():
                lines.append(f"  {method:<18} {metric:<5}" + " ".join("-" if v is None else f"{v:7.1f}" for v in errs[metric]))
    elif acc:
        lines.append(str(acc))
    if report.get("tracking"):
        lines += format_tracking(report["tracking"])
    if report.get("intents") is not None:
        from services.intent import AppliedIntent, format_applied

        lines += format_applied([AppliedIntent(**r) for r in report["intents"]])
    return "\n".join(lines)
