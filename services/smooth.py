"""``echo-hri run smooth``: JointTarget trajectories → fixed-rate, limit-safe JointCommands.

A thin process around :class:`echo_model.robots.smoothing.JointSmoother`. Why it does not use
the runtime's event loop for the control cycle: that loop multiplexes handlers and timers and
would add their latency to the command stream. Instead targets are decoded on zenoh's thread
into a one-slot mailbox (only the newest target matters), and the main thread runs a
deadline-scheduled loop on ``time.perf_counter``: each cycle takes the mailbox, advances the
smoother by one ``dt`` and publishes one command. A cycle that starts after its deadline plus
one period is an overrun (counted); the schedule then restarts from now instead of bursting
to catch up, because a burst of commands would compress motion in time.

Stats (``echo/<ns>/stats/smooth``): rate of ``cycles``, ``overruns``, the smoother's counters
(``interventions``, ``stale_stops``, ``target_rejected.<reason>``, ...), and latencies
``capture_to_command`` (capture of the newest input → first command using it), ``cycle``
(compute time of one cycle) and ``wake_late`` (how late the loop woke).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.profile import Profile, ProfileError, SmoothConfig

log = logging.getLogger("echo.smooth")

STATS_SYNC_S = 0.25  # how often the smoother's counters are copied into the service stats


class TargetMailbox:
    """Newest-wins slot between zenoh's callback thread and the control loop."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._msg: Any = None
        self.coalesced = 0  # targets replaced before the loop took them

    def put(self, msg: Any) -> None:
        with self._lock:
            if self._msg is not None:
                self.coalesced += 1
            self._msg = msg

    def take(self) -> Any:
        with self._lock:
            msg, self._msg = self._msg, None
        return msg


def build_smoother(profile: Profile, name: str = "smooth") -> Any:
    """The JointSmoother a profile's smooth entry describes; ProfileError names the bad key."""
    from echo_model.robots.registry import get_robot
    from echo_model.robots.smoothing import JointLimits, JointSmoother, LimitsError, SmootherConfig

    cfg = profile.service(name)
    if not isinstance(cfg, SmoothConfig):
        raise ProfileError(profile.path, f"services.{name}", f"a smooth service (this entry is kind {cfg.kind!r})")
    if profile.robot is None:
        raise ProfileError(profile.path, "robot", "a robot section (the smooth service needs one)")
    robot = get_robot(profile.robot.name, profile.robot.urdf)
    options = dict(cfg.limits)
    margin = options.pop("position_margin", None)
    key = f"services.{name}"
    try:
        limits = JointLimits.from_robot(robot, options)
        sm_cfg = SmootherConfig(latency_s=cfg.latency_ms / 1e3, stale_after_s=cfg.stale_after_ms / 1e3,
                                **({} if margin is None else {"position_margin": float(margin)}))
        return JointSmoother(limits, 1.0 / cfg.rate_hz, sm_cfg, log_rejections=False)
    except LimitsError as exc:
        sub = {"dt": "rate_hz", "latency_s": "latency_ms", "stale_after_s": "stale_after_ms",
               "position_margin": "limits.position_margin"}.get(exc.key, exc.key)
        raise ProfileError(profile.path, f"{key}.{sub}", exc.problem) from None
    except (TypeError, ValueError) as exc:
        raise ProfileError(profile.path, f"{key}.limits", str(exc)) from None


@dataclass
class _Loop:
    """Per-process state of the control loop (kept out of module globals)."""

    seq: int = 0
    overruns: int = 0
    synced: dict | None = None
    last_sync: float = 0.0


def float32_bounds(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The widest float32 interval inside [lower, upper]: the wire carries float32 positions, and
    rounding a command that sits on a limit must not put it a hair outside."""
    lo = lower.astype(np.float32)
    hi = upper.astype(np.float32)
    lo = np.where(lo.astype(np.float64) < lower, np.nextafter(lo, np.float32(np.inf)), lo)
    hi = np.where(hi.astype(np.float64) > upper, np.nextafter(hi, np.float32(-np.inf)), hi)
    return lo.astype(np.float32), hi.astype(np.float32)


def to_command(cmd: Any, robot: str, joint_names: list[str], seq: int, stamp_ns: int,
               bounds32: tuple[np.ndarray, np.ndarray] | None = None) -> Any:
    from protocol.messages import JointCommand

    pos = cmd.positions.astype(np.float32)
    if bounds32 is not None:
        pos = np.minimum(np.maximum(pos, bounds32[0]), bounds32[1])
    return JointCommand(robot=robot, joint_names=joint_names, positions=pos,
                        velocities=cmd.velocities.astype("float32"), accelerations=cmd.accelerations.astype("float32"),
                        stamp_ns=stamp_ns, input_capture_time_ns=int(cmd.input_capture_time_ns), seq=seq,
                        stopping=bool(cmd.stopping))


def run(profile: Profile, name: str = "smooth", duration_s: float | None = None) -> None:
    from protocol import keys
    from services.runtime import Service

    smoother = build_smoother(profile, name)  # before the session: a bad profile fails fast
    cfg: SmoothConfig = profile.service(name)  # type: ignore[assignment]
    robot = profile.robot.name
    joint_names = list(smoother.limits.joint_names)
    svc = Service(name, profile)
    svc.start()
    svc.log.info("robot %s: %d joints at %.0f Hz, stale after %.0f ms, latency %.0f ms", robot, len(joint_names),
                 cfg.rate_hz, cfg.stale_after_ms, cfg.latency_ms)
    mailbox = TargetMailbox()
    target_key = keys.robot_target(svc.ns, robot)
    command_key = keys.robot_command(svc.ns, robot)
    svc.subscribe(target_key, mailbox.put, inline=True)
    publisher = svc.publisher(command_key)
    try:
        _control_loop(svc, smoother, mailbox, robot, joint_names, publisher, target_key, duration_s)
    finally:
        svc.close()


def _control_loop(svc: Any, smoother: Any, mailbox: TargetMailbox, robot: str, joint_names: list[str],
                  publisher: Any, target_key: str, duration_s: float | None) -> None:
    from protocol.codec import encode

    period = smoother.dt
    state = _Loop(synced=dict.fromkeys(smoother.counters, 0), last_sync=time.perf_counter())
    logged: set[str] = set()
    bounds32 = float32_bounds(smoother.limits.lower, smoother.limits.upper)
    start = time.perf_counter()
    end = None if duration_s is None else start + duration_s
    deadline = start
    while not svc.stopping:
        woke = time.perf_counter()
        if end is not None and woke >= end:
            break
        late = woke - deadline
        svc.stats.latency("wake_late", late * 1e3)
        if late > period:  # missed at least one slot: count, restart the schedule from now
            state.overruns += 1
            svc.stats.count("overruns")
            deadline = woke
        now_ns = time.time_ns()
        target = mailbox.take()
        if target is not None and not smoother.offer(target, now_ns):
            _log_rejection(svc, smoother, target_key, logged)
        cmd = smoother.update(None, now_ns)
        state.seq += 1
        publisher.put(encode(to_command(cmd, robot, joint_names, state.seq, now_ns, bounds32)))
        svc.stats.count("published.command")
        svc.stats.count("cycles")
        if cmd.new_target and cmd.input_capture_time_ns:
            svc.stats.latency("capture_to_command", (now_ns - cmd.input_capture_time_ns) / 1e6)
        done = time.perf_counter()
        svc.stats.latency("cycle", (done - woke) * 1e3)
        if done - state.last_sync >= STATS_SYNC_S:
            _sync_counters(svc, smoother, mailbox, state)
            state.last_sync = done
        deadline += period
        pause = deadline - time.perf_counter()
        if pause > 0:
            time.sleep(pause)
    _sync_counters(svc, smoother, mailbox, state)
    svc.log.info("control loop ended after %d cycles (%d overruns); counters %s", state.seq, state.overruns,
                 {k: v for k, v in smoother.counters.items() if v})


def _log_rejection(svc: Any, smoother: Any, key: str, logged: set[str]) -> None:
    exc = smoother.last_rejection
    if exc is None or exc.reason in logged:
        return
    logged.add(exc.reason)
    # Worded unlike the runtime's decode rejections: this payload was valid on the wire and is
    # unusable only for this robot's smoother (e.g. another robot's joint names).
    svc.log.warning("target on %s not usable by the smoother (%s): %s; keeping the last good one, counting "
                    "target_rejected.%s (not logged again)", key, exc.reason, exc.detail, exc.reason)


def _sync_counters(svc: Any, smoother: Any, mailbox: TargetMailbox, state: _Loop) -> None:
    """Add the smoother's counter increments since the last sync to the service stats."""
    current = smoother.counters
    current["coalesced"] = mailbox.coalesced
    for name, value in current.items():
        delta = value - state.synced.get(name, 0)
        if delta and name != "cycles":
            stat = f"target_{name}" if name.startswith("rejected.") else name
            svc.stats.count(stat, delta)
    state.synced = current
