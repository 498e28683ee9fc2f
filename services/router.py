"""``echo-hri run router``: a zenoh router in a Python process (zenohd is not installable here).

With multicast scouting off, peers need one endpoint to meet; this process listens on the
profile's ``zenoh.router`` endpoint. Peers then learn each other through gossip and link
directly (they listen on ``tcp/127.0.0.1:0``), so data does not have to pass through the router;
clients (``zenoh.mode: client``) do route through it. It also latches the newest intent of
every scene (``Service.latch``), as the one process of a deployment that outlives the others.
"""

from __future__ import annotations

import logging
from typing import Any

from services.profile import Profile

log = logging.getLogger("echo.router")


def run(profile: Profile, name: str = "router", duration_s: float | None = None) -> None:
    from protocol import keys
    from services.runtime import Service

    if not profile.zenoh.router:
        raise ValueError(f"{profile.path}: zenoh.router: the router service needs an endpoint to listen on")
    svc = Service(name, profile)
    svc.start()
    svc.latch(keys.all_intents(profile.namespace))  # a forecaster started later asks for them
    try:
        log.info("routing echo/%s on %s", profile.namespace, profile.zenoh.router)
        svc.every(10.0, lambda: _log_links(svc))
        svc.run(duration_s)
    finally:
        svc.close()


def _log_links(svc: Any) -> None:
    info = svc.session.info
    svc.log.debug("links: %d peers, %d routers", len(list(info.peers_zid())), len(list(info.routers_zid())))
