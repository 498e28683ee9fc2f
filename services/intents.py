"""The current intent of each scene, for a forecast worker, without ever pausing forecasting.

A new intent text must be encoded by the sentence model (~15 ms) before it can condition a
forecast. Doing that on the loop thread would hold every scene's next forecast, so the text is
encoded on one worker thread and the scene switches to it (on the loop thread, via ``post``)
only once its embedding is cached. Intents are latched (``Service.latch``: the router and every
forecast worker keep the newest per scene), so a worker started later asks for them (``restore``)
before it declares itself up.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

from protocol import keys


class IntentConditioner:
    """Feeds ``apply(scene, text)`` the newest intent of each scene, once it is encoded."""

    def __init__(self, svc: Any, forecaster: Any, apply: Callable[[str, str], bool]) -> None:
        self.svc = svc
        self.forecaster = forecaster
        self.apply = apply
        self.newest: dict[str, int] = {}  # scene -> arrival number of its newest intent
        self._arrivals = 0
        self._pool = ThreadPoolExecutor(1, thread_name_prefix=f"{svc.name}-intent")

    def on_intent(self, intent: Any) -> None:
        """Loop thread: it is the scene's newest (by arrival: a stamp from a skewed or hostile
        clock cannot pin an old intent); encode it off the loop, apply when ready."""
        self._arrivals += 1
        self.newest[intent.scene] = self._arrivals
        self._pool.submit(self._encode, intent, self._arrivals)

    def _encode(self, intent: Any, arrival: int) -> None:
        t0 = time.perf_counter()
        try:
            self.forecaster.prepare_intent(intent.text)
        except Exception:
            self.svc.stats.count("intent_errors")
            self.svc.log.exception("scene %s: intent %r could not be encoded", intent.scene, intent.text)
            return
        self.svc.stats.latency("intent_encode", (time.perf_counter() - t0) * 1e3)
        self.svc.post(lambda: self._switch(intent, arrival))

    def _switch(self, intent: Any, arrival: int) -> None:
        if arrival != self.newest.get(intent.scene):
            self.svc.stats.count("dropped.intent_superseded")
            return  # a newer one arrived while this one was encoded
        if self.apply(intent.scene, intent.text):
            self.svc.log.info("scene %s: intent %r (ready %.1f ms after it was issued)", intent.scene, intent.text,
                              (time.time_ns() - intent.issued_time_ns) / 1e6)

    def restore(self, scenes: list[str], timeout_s: float = 1.0) -> int:
        """Before going live: the latched intents of our scenes, encoded and applied now."""
        wanted = set(scenes)
        newest: dict[str, Any] = {}
        for msg in self.svc.fetch(keys.all_intents(self.svc.ns), timeout_s):
            if msg.scene in wanted and msg.issued_time_ns > getattr(newest.get(msg.scene), "issued_time_ns", -1):
                newest[msg.scene] = msg
        for intent in newest.values():
            self.forecaster.prepare_intent(intent.text)
            self.apply(intent.scene, intent.text)
            self.svc.log.info("scene %s: latched intent %r", intent.scene, intent.text)
        return len(newest)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
