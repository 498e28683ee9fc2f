"""Hot standby: a second, fully loaded forecast worker that takes over when the active one dies.

A cold restart needs seconds (interpreter, torch, weights, sentence encoder); the robot would brake
to a stop meanwhile. With ``standby: true`` the launcher also starts ``<name>_standby``: the same
worker, subscribed to the same skeletons and intents (its buffers and intents are current) but
publishing nothing while the health token ``health/<name>`` is held. When that token disappears
(the active process died: zenoh drops its token as soon as its link closes) the standby takes the
token over and forecasts at once. A worker that starts while the token is held (the old active one,
restarted by the launcher) becomes the new standby, so the roles swap instead of competing.
"""

from __future__ import annotations

import time
from typing import Any, Callable

from protocol import keys


class HotStandby:
    """Waits for ``health/<active>`` to disappear, then makes ``svc`` the active worker."""

    def __init__(self, svc: Any, active: str, on_promote: Callable[[], None]) -> None:
        self.svc = svc
        self.active_name = active
        self.on_promote = on_promote
        self.active = False
        self.promoted_ns = 0

    def watch(self) -> None:
        import zenoh

        def on_token(sample: Any) -> None:
            if sample.kind == zenoh.SampleKind.DELETE and not self.active:
                self.svc.post(self.promote)

        self.svc._subs.append(self.svc.session.liveliness().declare_subscriber(
            keys.health(self.svc.ns, self.active_name), on_token))

    def promote(self) -> None:
        """Loop thread: take the active token over and forecast from now on."""
        if self.active:
            return
        self.active = True
        self.promoted_ns = time.time_ns()
        self.svc.declare_healthy(self.active_name)
        self.svc.stats.count("standby_takeovers")
        self.svc.log.warning("%s is gone: this standby takes over", self.active_name)
        self.on_promote()
