"""Time sanity of message stamps at every input (one rule, shared by every stage).

Why: stages order and expire data by the stamps senders put in messages. One frame stamped a day
ahead would make every later frame "out of order"; one stamped long ago would count as history.
A stamp is accepted only inside ``[now - stale, now + max_future]`` on this host's wall clock
(across hosts a synchronised clock is assumed, see docs/reliability.md); ``max_future`` is the
clock skew tolerated between a sender and us (default 200 ms).
"""

from __future__ import annotations

import time

DEFAULT_MAX_FUTURE_MS = 200.0


def stamp_problem(stamp_ns: int, stale_ms: float, max_future_ms: float = DEFAULT_MAX_FUTURE_MS,
                  now_ns: int | None = None) -> str | None:
    """``"future"``, ``"stale"`` or None (fine) for a message stamp ``stamp_ns``."""
    now = time.time_ns() if now_ns is None else now_ns
    if stamp_ns > now + int(max_future_ms * 1e6):
        return "future"
    if stamp_ns < now - int(stale_ms * 1e6):
        return "stale"
    return None


def describe(problem: str, stamp_ns: int, now_ns: int) -> str:
    """One line for the log: how far off the stamp is."""
    ahead_ms = (stamp_ns - now_ns) / 1e6
    return f"stamp {ahead_ms:+.0f} ms from now ({problem})"
