"""``echo-hri intent``: publish an intent and wait until a forecast carries it.

Why wait: publishing alone says nothing about whether it took effect (no forecast worker, a
worker for another scene, a sentence encoder still loading). The first forecast of the scene
that carries the text and was published after the intent is the proof; the time from issuing
the intent to receiving that forecast is what a person feels as "the robot got it". Both
stamps come from this host's clock, so the figure needs no clock synchronisation.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol import keys
from protocol.codec import decode, encode
from protocol.errors import ProtocolError
from protocol.messages import Forecast, Intent

log = logging.getLogger("echo.intent")


@dataclass
class IntentResult:
    scene: str
    text: str
    issued_time_ns: int
    subscribed: bool  # someone (router or forecast worker) matched the publisher before it was sent
    applied_seq: int | None = None  # the first forecast carrying the intent
    latency_s: float | None = None  # issued → that forecast received here

    @property
    def applied(self) -> bool:
        return self.latency_s is not None

    def line(self, timeout_s: float) -> str:
        head = f"intent {self.text!r} → scene {self.scene}"
        if self.applied:
            return f"{head}: applied after {self.latency_s * 1e3:.0f} ms (forecast #{self.applied_seq} carries it)"
        if timeout_s <= 0:
            return f"{head}: published (not waiting for a forecast)"
        if not self.subscribed:
            return (f"{head}: nobody subscribes to {self.scene}'s intents (no router or forecast worker on this "
                    "profile's zenoh); start the pipeline (`echo-hri demo` or `echo-hri launch PROFILE`)")
        return (f"{head}: published (the router keeps it for the next forecast worker), but no forecast carried "
                f"it within {timeout_s:g} s; is a forecast worker running for scene {self.scene}? "
                "(`echo-hri monitor` shows health)")


def apply_intent(profile: Any, scene: str, text: str, timeout_s: float = 5.0, wait_s: float = 2.0,
                 source: str = "cli") -> IntentResult:
    """Publish ``text`` as the intent of ``scene``; wait up to ``timeout_s`` for a forecast carrying it.

    ``wait_s`` bounds the wait before publishing, until the publisher has a match and, when
    waiting for the result, a forecast of the scene has reached this session. Why the forecast:
    the router's latch matches first, and a peer session may not yet have met the forecast worker
    itself; a sample sent then reaches only the latch, and the worker never sees it.
    """
    from services.runtime import open_session

    applied = threading.Event()
    linked = threading.Event()  # a forecast of the scene reached us: the worker and we have met
    found: dict[str, Any] = {}
    issued = {"ns": None}

    def on_forecast(sample: Any) -> None:
        linked.set()
        if applied.is_set() or issued["ns"] is None:
            return
        now = time.time_ns()
        try:
            fc = decode(Forecast, sample.payload.to_bytes())
        except ProtocolError:
            return
        # the text alone is not enough: the same intent may have been set before
        if fc.intent == text and fc.published_time_ns >= issued["ns"]:
            found.update(seq=fc.seq, received=now)
            applied.set()

    session = open_session(profile.zenoh)
    try:
        sub = session.declare_subscriber(keys.forecast(profile.namespace, scene), on_forecast) if timeout_s > 0 else None
        pub = session.declare_publisher(keys.intent(profile.namespace, scene))
        deadline = time.monotonic() + wait_s
        while not (pub.matching_status.matching and (sub is None or linked.is_set())) and time.monotonic() < deadline:
            time.sleep(0.02)
        subscribed = bool(pub.matching_status.matching)
        issued["ns"] = time.time_ns()
        pub.put(encode(Intent(scene=scene, text=text, issued_time_ns=issued["ns"], source=source)))
        result = IntentResult(scene, text, issued["ns"], subscribed)
        if timeout_s > 0:
            applied.wait(timeout_s)
        else:
            time.sleep(0.1)  # let the sample leave before the session closes
        if applied.is_set():
            result.applied_seq = found["seq"]
            result.latency_s = (found["received"] - issued["ns"]) / 1e9
        pub.undeclare()
        if sub is not None:
            sub.undeclare()
        return result
    finally:
        session.close()


@dataclass
class AppliedIntent:
    """One intent of a recording and the first forecast that carried it (None: none did)."""

    scene: str
    text: str
    source: str
    at_s: float  # issued, seconds after the recording's first message
    latency_ms: float | None = None  # issued → published_time of that forecast (the publishers' clocks)
    forecast_seq: int | None = None

    def line(self) -> str:
        head = f"  {self.text or '(cleared)'!r} scene {self.scene} from {self.source or '?'} at {self.at_s:.1f} s"
        if self.latency_ms is None:
            return head + ": no forecast carried it"
        return head + f": applied {self.latency_ms:.0f} ms later (forecast #{self.forecast_seq})"


def intents_applied(recording: str | Path) -> list[AppliedIntent]:
    """Every Intent in a recording, each with the first later forecast of its scene that carries it."""
    from echo_model.recording_io import scan

    intents: list[Intent] = []
    forecasts: dict[str, list[Forecast]] = {}
    first_ns = None
    for rec in scan(recording):
        first_ns = rec.log_time_ns if first_ns is None else min(first_ns, rec.log_time_ns)
        try:
            kind = keys.parse(rec.topic).kind
            if kind == "intent":
                intents.append(decode(Intent, rec.data))
            elif kind == "forecast":
                fc = decode(Forecast, rec.data)
                forecasts.setdefault(fc.scene, []).append(fc)
        except ProtocolError:
            continue  # counted and reported by the recording's other readers
    out = []
    for it in sorted(intents, key=lambda i: i.issued_time_ns):
        row = AppliedIntent(it.scene, it.text, it.source, (it.issued_time_ns - (first_ns or it.issued_time_ns)) / 1e9)
        later = [f for f in forecasts.get(it.scene, []) if f.intent == it.text and f.published_time_ns >= it.issued_time_ns]
        if later:
            first = min(later, key=lambda f: f.published_time_ns)
            row.latency_ms, row.forecast_seq = (first.published_time_ns - it.issued_time_ns) / 1e6, first.seq
        out.append(row)
    return out


def format_applied(rows: list[AppliedIntent]) -> list[str]:
    """Summary lines: which intents were given during the run and when forecasts took them up."""
    if not rows:
        return ["intents applied: none given (try `echo-hri intent \"shake hands\"` while it runs)"]
    return [f"intents applied ({sum(r.latency_ms is not None for r in rows)} of {len(rows)}):"] + [r.line() for r in rows]
