"""``echo-hri monitor``: live rates, per-stage latency and service health of one namespace.

Why from the streams themselves and not only from the services' stats: each message carries the
capture time of the newest input it used, so the monitor measures capture → forecast → target
→ command latency end to end with one clock (same host; across hosts a synchronised clock is
assumed), independent of what each service thinks of itself. A stage's latency is taken at
the *first* message that uses a new input (a 200 Hz smoother repeats one input many times; its
later commands say nothing about latency):

* capture→skeleton: monitor receive time − SkeletonFrame.capture_time_ns (ingest + one hop);
* capture→forecast: Forecast.published_time_ns (receive time if 0) − input_capture_time_ns;
* capture→target: receive time − JointTarget.input_capture_time_ns;
* capture→command: JointCommand.stamp_ns (receive time if 0) − input_capture_time_ns.

Health comes from the liveliness tokens ``health/<service>``; the services' own 1 Hz stats are
kept as reported. ``MonitorState`` is zenoh-free (fed with payloads); ``run`` wires it.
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

log = logging.getLogger("echo.monitor")

STAGES = ("capture_to_skeleton", "capture_to_forecast", "capture_to_target", "capture_to_command")
WINDOW = 4096  # latency samples kept per stage
RATE_WINDOW_S = 2.0


@dataclass
class _Stream:
    kind: str
    count: int = 0
    first_ns: int = 0
    last_ns: int = 0
    recent: deque = field(default_factory=lambda: deque(maxlen=2048))  # receive times (ns)

    def rate_hz(self, now_ns: int, window_s: float = RATE_WINDOW_S) -> float:
        """Messages per second over the last ``window_s`` (a stream that stopped decays to 0)."""
        lo = now_ns - int(window_s * 1e9)
        n = sum(1 for t in self.recent if t >= lo)
        if now_ns - self.first_ns >= window_s * 1e9:
            return n / window_s
        # Younger than the window: the mean rate so far (one message says nothing yet).
        return self.mean_rate_hz()

    def mean_rate_hz(self) -> float:
        if self.count < 2 or self.last_ns <= self.first_ns:
            return 0.0
        return (self.count - 1) / ((self.last_ns - self.first_ns) / 1e9)


@dataclass
class _Health:
    alive: bool = False
    changes: int = 0
    last_change_ns: int = 0
    down_since_ns: int | None = None
    gaps_s: list[float] = field(default_factory=list)


def _summary(samples: deque | list) -> dict[str, float | int | None]:
    if not samples:
        return {"p50": None, "p99": None, "max": None, "count": 0}
    arr = np.fromiter(samples, float)
    p50, p99 = np.percentile(arr, [50, 99])
    return {"p50": round(float(p50), 3), "p99": round(float(p99), 3), "max": round(float(arr.max()), 3),
            "count": int(arr.size)}


class MonitorState:
    """Thread-safe aggregation of streams, stage latencies and health (zenoh-free)."""

    def __init__(self, namespace: str) -> None:
        self.namespace = namespace
        self.started_ns = time.time_ns()
        self._lock = threading.Lock()
        self.streams: dict[str, _Stream] = {}
        self.latency: dict[str, deque] = {s: deque(maxlen=WINDOW) for s in STAGES}
        self.latency_total: dict[str, int] = {s: 0 for s in STAGES}
        self.health: dict[str, _Health] = {}
        self.stats: dict[str, Any] = {}
        self.undecodable: dict[str, int] = {}
        self._last_input: dict[tuple[str, str], int] = {}

    def _stage(self, stage: str, key: tuple[str, str], input_ns: int, done_ns: int) -> None:
        if not input_ns or self._last_input.get(key) == input_ns:
            return  # same input as the previous message of this producer: not a new latency
        self._last_input[key] = input_ns
        self.latency[stage].append((done_ns - input_ns) / 1e6)
        self.latency_total[stage] += 1

    def on_message(self, key: str, payload: bytes, receive_ns: int | None = None) -> None:
        from protocol.codec import MESSAGE_FOR_KIND, decode
        from protocol.errors import ProtocolError
        from protocol.keys import parse

        receive_ns = time.time_ns() if receive_ns is None else receive_ns
        try:
            parsed = parse(key)
            msg = decode(MESSAGE_FOR_KIND[parsed.kind], payload)
        except (ProtocolError, KeyError) as exc:
            with self._lock:
                self.undecodable[key] = self.undecodable.get(key, 0) + 1
                first = self.undecodable[key] == 1
            if first:
                log.warning("undecodable message on %s: %s (further ones on this key counted)", key, exc)
            return
        kind = parsed.kind
        with self._lock:
            s = self.streams.get(key)
            if s is None:
                s = self.streams[key] = _Stream(kind, first_ns=receive_ns)
            s.count += 1
            s.last_ns = receive_ns
            s.recent.append(receive_ns)
            if kind == "skeleton":
                self._stage("capture_to_skeleton", ("skeleton", key), msg.capture_time_ns, receive_ns)
            elif kind == "forecast":
                self._stage("capture_to_forecast", ("forecast", key), msg.input_capture_time_ns,
                            msg.published_time_ns or receive_ns)
            elif kind == "target":
                self._stage("capture_to_target", ("target", key), msg.input_capture_time_ns, receive_ns)
            elif kind == "command":
                self._stage("capture_to_command", ("command", key), msg.input_capture_time_ns,
                            msg.stamp_ns or receive_ns)
            elif kind == "stats":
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

    def snapshot(self, now_ns: int | None = None) -> dict[str, Any]:
        """The JSON document of ``--json`` (and what the live table shows)."""
        now_ns = time.time_ns() if now_ns is None else now_ns
        with self._lock:
            streams = {
                k: {"kind": s.kind, "count": s.count, "rate_hz": round(s.mean_rate_hz(), 3),
                    "recent_rate_hz": round(s.rate_hz(now_ns), 3)}
                for k, s in sorted(self.streams.items())
            }
            latency = {st: _summary(self.latency[st]) | {"count": self.latency_total[st]} for st in STAGES}
            services = {}
            for name in sorted(set(self.health) | set(self.stats)):
                h = self.health.get(name)
                services[name] = {
                    "alive": bool(h and h.alive),
                    "health_changes": h.changes if h else 0,
                    "gaps_s": list(h.gaps_s) if h else [],
                    "stats": self.stats.get(name),
                }
            return {
                "namespace": self.namespace,
                "duration_s": round((now_ns - self.started_ns) / 1e9, 3),
                "streams": streams,
                "latency_ms": latency,
                "services": services,
                "undecodable": dict(self.undecodable),
            }


def render_table(snap: dict[str, Any]) -> Any:
    """A rich renderable of a snapshot: streams, stage latencies, services."""
    from rich.console import Group
    from rich.table import Table

    def ms(v: Any) -> str:
        return "-" if v is None else f"{v:.2f}"

    streams = Table(title=f"echo/{snap['namespace']}  ({snap['duration_s']:.1f} s)", expand=False)
    for col in ("stream", "kind", "msgs", "rate Hz", "now Hz"):
        streams.add_column(col, justify="right" if col not in ("stream", "kind") else "left")
    prefix = f"echo/{snap['namespace']}/"
    for key, s in snap["streams"].items():
        streams.add_row(key.removeprefix(prefix), s["kind"], str(s["count"]), f"{s['rate_hz']:.1f}",
                        f"{s['recent_rate_hz']:.1f}")
    lat = Table(title="latency from capture (ms)")
    for col in ("stage", "p50", "p99", "max", "n"):
        lat.add_column(col, justify="left" if col == "stage" else "right")
    for stage, v in snap["latency_ms"].items():
        lat.add_row(stage.replace("capture_to_", "→ "), ms(v["p50"]), ms(v["p99"]), ms(v["max"]), str(v["count"]))
    svc = Table(title="services")
    for col in ("service", "health", "uptime s", "gaps s"):
        svc.add_column(col)
    for name, v in snap["services"].items():
        up = v["stats"]["uptime_s"] if v["stats"] else None
        svc.add_row(name, "[green]alive[/]" if v["alive"] else "[red]down[/]", "-" if up is None else f"{up:.0f}",
                    ", ".join(f"{g:.2f}" for g in v["gaps_s"]) or "-")
    return Group(streams, lat, svc)


def run(profile: Any, duration_s: float | None = None, json_out: str | Path | None = None,
        live: bool = True, refresh_hz: float = 2.0) -> dict[str, Any]:
    """Monitor ``profile``'s namespace until Ctrl-C or ``duration_s``; returns the final snapshot."""
    from protocol import keys
    from services.runtime import Service

    state = MonitorState(profile.namespace)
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
    return snap
