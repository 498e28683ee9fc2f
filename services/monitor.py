"""``echo-hri monitor``: per-stage latency, stream rates, stalls, intents and health of one namespace.

Why from the streams themselves and not only from the services' stats: each message carries the
capture time of the newest input it used, so the monitor measures every stage with one clock
(same host; across hosts a synchronised clock is assumed), independent of what each service
thinks of itself. A latency is taken at the *first* message that uses a new input (a 200 Hz
smoother repeats one input many times; its later commands say nothing about latency). Rows, in
pipeline order (``STAGES``):

* capture→skeleton: receive − SkeletonFrame.capture_time_ns (ingest + one hop);
* forecast wait / inference: the forecaster's own ``timings_ms`` (frames waiting for the model, the
  model call);
* forecast hop: receive − Forecast.published_time_ns;
* forecast→target: receive of the target − publish of the forecast of the same input (retarget
  queueing, retargeting and one hop); retarget: the retargeter's own ``timings_ms``;
* target→command: JointCommand.stamp_ns − receive of the target of the same input (smoothing);
* capture→forecast / capture→target / capture→command: end to end;
* capture→state: JointState.stamp_ns − the capture time of the command it was measured under
  (the robot, simulated or real, has moved on that input).

Figures cover a rolling ``window_s`` (10 s; the demo summary uses the whole run). A stream heard
in the window but silent for more than ``STALL_S`` is shown STALLED. Health comes from the
liveliness tokens ``health/<service>``; the services' own 1 Hz stats are kept as reported.
``MonitorState`` is zenoh-free (fed with payloads); ``run`` wires it.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from echo_model.robots.tracking import tracking_report
from protocol import keys

log = logging.getLogger("echo.monitor")

E2E = ("capture_to_skeleton", "capture_to_forecast", "capture_to_target", "capture_to_command", "capture_to_state")
STAGES = ("capture_to_skeleton", "forecast_wait", "inference", "forecast_hop", "forecast_to_target", "retarget",
          "target_to_command", "capture_to_forecast", "capture_to_target", "capture_to_command", "capture_to_state")
HISTORY = 60_000  # latency samples kept per stage (for the window and --plot): ~30 min at 30 Hz
WINDOW_S = 10.0
COMMAND_RING = 256  # recent commands per robot kept to pair joint states with (about 1 s at 200 Hz)
STALL_S = 0.5  # silent this long while heard in the window: STALLED
RATE_WINDOW_S = 2.0
PERIODIC = ("stats", "intent", "health", "state")  # streams that are not expected at a steady rate
LINKS = 4096  # recent (scene|robot, input) -> time entries kept to join a stage to the previous one


@dataclass
class _Stream:
    kind: str
    count: int = 0
    first_ns: int = 0
    last_ns: int = 0
    recent: deque = field(default_factory=lambda: deque(maxlen=4096))  # receive times (ns)

    def rate_hz(self, now_ns: int, window_s: float = RATE_WINDOW_S) -> float:
        """Messages per second over the last ``window_s`` (a stream that stopped decays to 0)."""
        lo = now_ns - int(window_s * 1e9)
        n = sum(1 for t in self.recent if lo <= t <= now_ns)
        if now_ns - self.first_ns >= window_s * 1e9:
            return n / window_s
        return self.mean_rate_hz()  # younger than the window: the mean rate so far

    def mean_rate_hz(self) -> float:
        if self.count < 2 or self.last_ns <= self.first_ns:
            return 0.0
        return (self.count - 1) / ((self.last_ns - self.first_ns) / 1e9)

    def status(self, now_ns: int, window_s: float | None) -> str:
        silent_s = (now_ns - self.last_ns) / 1e9
        if self.kind in PERIODIC or silent_s <= STALL_S:
            return "ok"
        return "STALLED" if window_s is None or silent_s <= window_s else "gone"


@dataclass
class _Health:
    alive: bool = False
    changes: int = 0
    last_change_ns: int = 0
    down_since_ns: int | None = None
    gaps_s: list[float] = field(default_factory=list)


@dataclass
class _Intent:
    text: str = ""  # what the forecasts of the scene are conditioned on
    since_ns: int = 0  # when the forecasts switched to it (receive time of the first one)
    requested: str | None = None  # the newest Intent message seen
    requested_ns: int = 0


def _summary(values: list[float]) -> dict[str, float | int | None]:
    if not values:
        return {"p50": None, "p99": None, "max": None, "window_count": 0}
    arr = np.asarray(values, float)
    p50, p99 = np.percentile(arr, [50, 99])
    return {"p50": round(float(p50), 3), "p99": round(float(p99), 3), "max": round(float(arr.max()), 3),
            "window_count": int(arr.size)}


class MonitorState:
    """Thread-safe aggregation of streams, stage latencies, intents and health (zenoh-free).

    ``window_s``: the figures of ``snapshot`` cover the last this many seconds (None: everything).
    """

    def __init__(self, namespace: str, window_s: float | None = WINDOW_S,
                 joint_groups: dict[str, tuple[str, ...]] | None = None) -> None:
        self.namespace = namespace
        self.window_s = window_s
        self.started_ns = time.time_ns()
        self._lock = threading.Lock()
        self.streams: dict[str, _Stream] = {}
        self.samples: dict[str, deque] = {s: deque(maxlen=HISTORY) for s in STAGES}  # (t_ns, ms)
        self.totals: dict[str, int] = {s: 0 for s in STAGES}
        self.health: dict[str, _Health] = {}
        self.stats: dict[str, Any] = {}
        self.intents: dict[str, _Intent] = {}
        self.undecodable: dict[str, int] = {}
        self._last_input: dict[tuple[str, str], int] = {}
        self._forecast_pub: dict[tuple[str, int], int] = {}  # (scene, input) -> forecast publish time
        self._target_rx: dict[tuple[str, int], int] = {}  # (robot, input) -> target receive time
        self._robot_scene: dict[str, str] = {}
        self.joint_groups = joint_groups  # the robot config's controllers; None: one group "all"
        self._commands: dict[str, deque] = {}  # robot -> recent JointCommands, to pair states by seq
        self.tracking: dict[str, deque] = {}  # joint group -> (t_ns, |measured - commanded| max, mrad)

    def _add(self, stage: str, t_ns: int, ms: float) -> None:
        self.samples[stage].append((t_ns, float(ms)))
        self.totals[stage] += 1

    def _first(self, key: tuple[str, str], input_ns: int) -> bool:
        """True for the first message of this producer that uses ``input_ns``."""
        if not input_ns or self._last_input.get(key) == input_ns:
            return False
        self._last_input[key] = input_ns
        return True

    @staticmethod
    def _link(table: dict, key: tuple[str, int], value: int) -> None:
        table[key] = value
        if len(table) > LINKS:
            del table[next(iter(table))]

    def on_message(self, key: str, payload: bytes, receive_ns: int | None = None) -> None:
        from protocol.codec import decode_key
        from protocol.errors import ProtocolError
        from protocol.keys import parse

        receive_ns = time.time_ns() if receive_ns is None else receive_ns
        try:
            msg = decode_key(key, payload)
        except ProtocolError as exc:
            with self._lock:
                self.undecodable[key] = self.undecodable.get(key, 0) + 1
                first = self.undecodable[key] == 1
            if first:
                log.warning("undecodable message on %s: %s (further ones on this key counted)", key, exc)
            return
        kind = parse(key).kind
        with self._lock:
            s = self.streams.get(key)
            if s is None:
                s = self.streams[key] = _Stream(kind, first_ns=receive_ns)
            s.count += 1
            s.last_ns = receive_ns
            s.recent.append(receive_ns)
            handler = getattr(self, f"_on_{kind}", None)
            if handler is not None:
                handler(key, msg, receive_ns)

    def _on_skeleton(self, key: str, msg: Any, rx: int) -> None:
        if self._first(("skeleton", key), msg.capture_time_ns):
            self._add("capture_to_skeleton", rx, (rx - msg.capture_time_ns) / 1e6)

    def _on_forecast(self, key: str, msg: Any, rx: int) -> None:
        intent = self.intents.setdefault(msg.scene, _Intent())
        if msg.intent != intent.text or not intent.since_ns:
            intent.text, intent.since_ns = msg.intent, rx
        if not self._first(("forecast", key), msg.input_capture_time_ns):
            return
        published = msg.published_time_ns or rx
        self._link(self._forecast_pub, (msg.scene, msg.input_capture_time_ns), published)
        self._add("capture_to_forecast", rx, (published - msg.input_capture_time_ns) / 1e6)
        if msg.published_time_ns:
            self._add("forecast_hop", rx, (rx - msg.published_time_ns) / 1e6)
        for stage, name in (("forecast_wait", "wait"), ("inference", "inference")):
            if name in msg.timings_ms:
                self._add(stage, rx, msg.timings_ms[name])

    def _on_target(self, key: str, msg: Any, rx: int) -> None:
        if not self._first(("target", key), msg.input_capture_time_ns):
            return
        self._robot_scene[msg.robot] = msg.scene
        self._link(self._target_rx, (msg.robot, msg.input_capture_time_ns), rx)
        self._add("capture_to_target", rx, (rx - msg.input_capture_time_ns) / 1e6)
        if "retarget" in msg.timings_ms:
            self._add("retarget", rx, msg.timings_ms["retarget"])
        published = self._forecast_pub.get((msg.scene, msg.input_capture_time_ns))
        if published is not None:
            self._add("forecast_to_target", rx, (rx - published) / 1e6)

    def _on_command(self, key: str, msg: Any, rx: int) -> None:
        self._commands.setdefault(msg.robot, deque(maxlen=COMMAND_RING)).append(msg)
        if not self._first(("command", key), msg.input_capture_time_ns):
            return
        stamp = msg.stamp_ns or rx
        self._add("capture_to_command", rx, (stamp - msg.input_capture_time_ns) / 1e6)
        target_rx = self._target_rx.get((msg.robot, msg.input_capture_time_ns))
        if target_rx is not None:
            self._add("target_to_command", rx, (stamp - target_rx) / 1e6)

    def _on_state(self, key: str, msg: Any, rx: int) -> None:
        if self._first(("state", key), msg.input_capture_time_ns):
            self._add("capture_to_state", rx, ((msg.stamp_ns or rx) - msg.input_capture_time_ns) / 1e6)
        # Tracking error, paired exactly: the state names the command it was measured under.
        cmd = next((c for c in reversed(self._commands.get(msg.robot, ())) if c.seq == msg.command_seq), None)
        if cmd is None or not msg.command_seq:
            return
        report = tracking_report([cmd], [msg], self.joint_groups)
        for group, v in report["groups"].items():
            self.tracking.setdefault(group, deque(maxlen=HISTORY)).append((rx, v["max"] * 1e3))

    def _on_intent(self, key: str, msg: Any, rx: int) -> None:
        intent = self.intents.setdefault(msg.scene, _Intent())
        intent.requested, intent.requested_ns = msg.text, rx

    def _on_stats(self, key: str, msg: Any, rx: int) -> None:
        self.stats[msg.service] = {
            "uptime_s": round(msg.uptime_s, 3), "stamp_ns": msg.stamp_ns,
            "rates_hz": {k: round(v, 3) for k, v in msg.rates_hz.items()},
            "counters": dict(msg.counters),
            "latency_ms": {k: {"p50": v.p50, "p99": v.p99, "max": v.max, "count": v.count}
                           for k, v in msg.latency_ms.items()},
        }

    def on_health(self, service: str, alive: bool, t_ns: int | None = None) -> None:
        t_ns = time.time_ns() if t_ns is None else t_ns
        with self._lock:
            h = self.health.setdefault(service, _Health())
            if h.alive == alive and h.changes:
                return
            h.changes += 1
            h.last_change_ns = t_ns
            if alive and h.down_since_ns is not None:
                h.gaps_s.append(round((t_ns - h.down_since_ns) / 1e9, 3))
                h.down_since_ns = None
            if not alive:
                h.down_since_ns = t_ns
            h.alive = alive

    def history(self) -> dict[str, list[tuple[int, float]]]:
        """Every kept (receive ns, ms) sample per stage (for ``--plot``)."""
        with self._lock:
            return {s: list(v) for s, v in self.samples.items() if v}

    def snapshot(self, now_ns: int | None = None) -> dict[str, Any]:
        """The JSON document of ``--json`` (and what the live table shows)."""
        now_ns = time.time_ns() if now_ns is None else now_ns
        lo = -1 if self.window_s is None else now_ns - int(self.window_s * 1e9)
        with self._lock:
            streams = {
                k: {"kind": s.kind, "count": s.count, "rate_hz": round(s.mean_rate_hz(), 3),
                    "recent_rate_hz": round(s.rate_hz(now_ns), 3),
                    "silent_s": round((now_ns - s.last_ns) / 1e9, 3), "status": s.status(now_ns, self.window_s)}
                for k, s in sorted(self.streams.items())
            }
            latency = {st: _summary([ms for t, ms in self.samples[st] if t >= lo]) | {"count": self.totals[st]}
                       for st in STAGES}
            services = {}
            for name in sorted(set(self.health) | set(self.stats)):
                h = self.health.get(name)
                services[name] = {
                    "alive": bool(h and h.alive),
                    "health_changes": h.changes if h else 0,
                    "gaps_s": list(h.gaps_s) if h else [],
                    "stats": self.stats.get(name),
                }
            tracking = {g: _summary([e for t, e in v if t >= lo]) for g, v in sorted(self.tracking.items())}
            intents = {scene: {"intent": i.text, "since_s": round((now_ns - i.since_ns) / 1e9, 3) if i.since_ns else None,
                               "requested": i.requested,
                               "requested_s": round((now_ns - i.requested_ns) / 1e9, 3) if i.requested_ns else None}
                       for scene, i in sorted(self.intents.items())}
            return {
                "namespace": self.namespace,
                "duration_s": round((now_ns - self.started_ns) / 1e9, 3),
                "window_s": self.window_s,
                "streams": streams,
                "stalled": [k for k, s in streams.items() if s["status"] == "STALLED"],
                "latency_ms": latency,
                "tracking_error_mrad": tracking,
                "intents": intents,
                "services": services,
                "undecodable": dict(self.undecodable),
            }


def render_table(snap: dict[str, Any]) -> Any:
    """A rich renderable of a snapshot: stages, streams, intents, services."""
    from rich.console import Group
    from rich.table import Table

    def ms(v: Any) -> str:
        return "-" if v is None else f"{v:.2f}"

    window = "whole run" if snap.get("window_s") is None else f"last {snap['window_s']:g} s"
    lat = Table(title=f"{keys.namespace_root(snap['namespace'])}: stage latency, ms ({window}; run {snap['duration_s']:.0f} s)")
    for col in ("stage", "p50", "p99", "max", "n"):
        lat.add_column(col, justify="left" if col == "stage" else "right")
    for stage, v in snap["latency_ms"].items():
        if v["count"]:
            lat.add_row(stage.replace("capture_to_", "capture → ").replace("_to_", " → ").replace("_", " "),
                        ms(v["p50"]), ms(v["p99"]), ms(v["max"]), str(v["window_count"]))
    streams = Table(title="streams")
    for col in ("stream", "kind", "msgs", "now Hz", "status"):
        streams.add_column(col, justify="right" if col in ("msgs", "now Hz") else "left")
    for key, s in snap["streams"].items():
        status = {"ok": "[green]ok[/]", "STALLED": f"[bold red]STALLED {s['silent_s']:.1f} s[/]"}.get(
            s["status"], f"[dim]{s['status']}[/]")
        streams.add_row(keys.relative(key, snap["namespace"]), s["kind"], str(s["count"]), f"{s['recent_rate_hz']:.1f}",
                        status)
    parts = [lat, streams]
    if snap.get("tracking_error_mrad"):
        track = Table(title=f"robot tracking error |measured - commanded|, mrad or mm ({window})")
        for col in ("joint group", "p50", "p99", "max", "n"):
            track.add_column(col, justify="left" if col == "joint group" else "right")
        for group, v in snap["tracking_error_mrad"].items():
            if v["window_count"]:
                track.add_row(group, ms(v["p50"]), ms(v["p99"]), ms(v["max"]), str(v["window_count"]))
        parts.append(track)
    if snap.get("intents"):
        intents = Table(title="intents")
        for col in ("scene", "forecasts use", "since s", "last requested"):
            intents.add_column(col)
        for scene, i in snap["intents"].items():
            intents.add_row(scene, repr(i["intent"]) if i["intent"] else "(none)",
                            "-" if i["since_s"] is None else f"{i['since_s']:.1f}",
                            "-" if i["requested"] is None else f"{i['requested']!r} ({i['requested_s']:.1f} s ago)")
        parts.append(intents)
    svc = Table(title="services")
    for col in ("service", "health", "uptime s", "gaps s"):
        svc.add_column(col)
    for name, v in snap["services"].items():
        up = v["stats"]["uptime_s"] if v["stats"] else None
        svc.add_row(name, "[green]alive[/]" if v["alive"] else "[red]down[/]", "-" if up is None else f"{up:.0f}",
                    ", ".join(f"{g:.2f}" for g in v["gaps_s"]) or "-")
    parts.append(svc)
    return Group(*parts)


def write_plot(history: dict[str, list[tuple[int, float]]], path: str | Path, started_ns: int) -> Path:
    """Latency over time, one line per stage, as an image (PNG/SVG/PDF by suffix)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 5))
    for stage in STAGES:
        if stage in history:
            t = np.array([s[0] for s in history[stage]], float)
            ax.plot((t - started_ns) / 1e9, [s[1] for s in history[stage]], ".", ms=2, label=stage)
    ax.set_xlabel("time since monitor start (s)")
    ax.set_ylabel("latency (ms)")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.grid(True, alpha=0.3)
    ax.legend(markerscale=5, fontsize=8, loc="upper left", ncol=2)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _joint_groups(profile: Any) -> dict[str, tuple[str, ...]] | None:
    """The profile robot's controller groups (None without one robot or a config that names them:
    one group "all"; several robots have no common groups)."""
    robots = getattr(profile, "robots", [])
    if len(robots) != 1:
        return None
    robot = robots[0]
    from echo_model.robots.registry import default_registry

    try:
        return default_registry().config(robot.name).joint_groups() or None
    except (KeyError, ValueError) as exc:
        log.warning("robot %s: no joint groups for the tracking table (%s); one group 'all'", robot.name, exc)
        return None


def run(profile: Any, duration_s: float | None = None, json_out: str | Path | None = None,
        live: bool = True, refresh_hz: float = 2.0, plot: str | Path | None = None) -> dict[str, Any]:
    """Monitor ``profile``'s namespace until Ctrl-C or ``duration_s``; returns the final snapshot."""
    from services.runtime import Service

    state = MonitorState(profile.namespace, joint_groups=_joint_groups(profile))
    svc = Service("monitor", profile)
    svc.start()
    try:
        def on_sample(sample: Any) -> None:
            state.on_message(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())

        svc.subscribe_raw(keys.everything(profile.namespace), on_sample)  # every stream (intents, external too) + stats
        svc.watch_health(lambda key, alive: state.on_health(key.rsplit("/", 1)[-1], alive))
        if live:
            from rich.live import Live

            with Live(render_table(state.snapshot()), refresh_per_second=refresh_hz) as view:
                svc.every(1.0 / refresh_hz, lambda: view.update(render_table(state.snapshot())))
                svc.run(duration_s)
        else:
            svc.run(duration_s)
    finally:
        svc.close()
    snap = state.snapshot()
    if json_out is not None:
        Path(json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(json_out).write_text(json.dumps(snap, indent=2) + "\n")
        log.info("wrote %s", json_out)
    if plot is not None:
        log.info("wrote %s", write_plot(state.history(), plot, state.started_ns))
    return snap
