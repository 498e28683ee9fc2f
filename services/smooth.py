"""``echo-hri run smooth``: JointTarget trajectories → fixed-rate, limit-safe JointCommands.

A thin process around :class:`echo_model.robots.smoothing.JointSmoother`, one ``_Controller``
(smoother, lock, state mailbox) per robot of the profile (``robots:``). Why it does not use the
runtime's event loop for the control cycle: that loop multiplexes handlers and timers and would
add their latency to the command stream. One control loop thread ticks every controller at its
``time.perf_counter`` slots (a heap of next slots), no thread per robot; each controller runs
its cycles one at a time under its own lock, one period apart:

* a cycle runs at its slot on the main thread's tick loop, or **as soon as a target arrives**, on
  zenoh's callback thread that decoded it (planned for the next slot and published at once,
  ``stamp_ns`` = when sent): the capture → command latency carries no wait for the tick and no
  hand-off to another thread, and the smoother still advances exactly one ``dt`` per slot (one
  command per slot);
* a cycle that starts more than one period after its slot is an overrun (counted); the
  schedule restarts from now instead of bursting to catch up.

Feedback (``echo/<ns>/robot/<robot>/state``): at start the smoother begins at the robot's
measured positions; without a state stream it asks the command key (``session.get``) for the
command the robot holds (the simulator and the ROS 2 bridge answer it), so a smoother restarted
after a crash continues where the robot is, never from zero. Every measured state feeds the
tracking-error watchdog (``JointSmoother.observe``).

Stats (``echo/<ns>/stats/smooth``): rate of ``cycles``, ``overruns``, the smoother's counters
(``interventions``, ``stale_stops``, ``tracking_faults``, ``target_rejected.<reason>``,
``state_rejected``), and latencies ``capture_to_command`` (capture of the newest input → first
command using it), ``cycle`` (compute time), ``wake_late`` and ``tracking_error_mrad`` (max
|measured − commanded| over the joints, milliradians or mm).
"""

from __future__ import annotations

import heapq
import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.profile import Profile, ProfileError, RobotSection, SmoothConfig

log = logging.getLogger("echo.smooth")

STATS_SYNC_S = 0.25  # how often the smoother's counters are copied into the service stats


class TargetMailbox:
    """Newest-wins slot between zenoh's callback thread and the control loop; ``wait`` wakes the
    loop the moment something is put."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._msg: Any = None
        self.coalesced = 0  # messages replaced before the loop took them

    def put(self, msg: Any) -> None:
        with self._cond:
            if self._msg is not None:
                self.coalesced += 1
            self._msg = msg
            self._cond.notify()

    def take(self) -> Any:
        with self._cond:
            msg, self._msg = self._msg, None
        return msg

    def wait(self, timeout_s: float) -> Any:
        """The newest message, waiting up to ``timeout_s`` for one; None if none came."""
        with self._cond:
            if self._msg is None and timeout_s > 0:
                self._cond.wait(timeout_s)
            msg, self._msg = self._msg, None
        return msg


def build_smoother(profile: Profile, name: str = "smooth", robot: RobotSection | None = None) -> Any:
    """The JointSmoother a profile's smooth entry describes for ``robot`` (default: the profile's
    one robot); ProfileError names the bad key."""
    from echo_model.robots.registry import get_robot
    from echo_model.robots.smoothing import JointLimits, JointSmoother, LimitsError, SmootherConfig

    cfg, _ = profile.robots_service(name, SmoothConfig)
    section = robot or profile.robot
    robot = get_robot(section.name, section.urdf)
    options = dict(cfg.limits)
    margin = options.pop("position_margin", None)
    key = f"services.{name}"
    if isinstance(cfg.tracking_error_bound, dict):  # {joint: bound, default: bound}
        per_joint = dict(cfg.tracking_error_bound)
        default_bound = per_joint.pop("default", SmootherConfig.tracking_error_bound)
    else:
        per_joint, default_bound = {}, cfg.tracking_error_bound
    try:
        limits = JointLimits.from_robot(robot, options)
        if isinstance(default_bound, bool) or not isinstance(default_bound, (int, float)):
            raise LimitsError("tracking_error_bound.default", f"expected a number > 0, got {default_bound!r}")
        sm_cfg = SmootherConfig(latency_s=cfg.latency_ms / 1e3, stale_after_s=cfg.stale_after_ms / 1e3,
                                tracking_error_bound=float(default_bound),
                                tracking_error_after_s=cfg.tracking_error_ms / 1e3,
                                **({} if margin is None else {"position_margin": float(margin)}))
        return JointSmoother(limits, 1.0 / cfg.rate_hz, sm_cfg, log_rejections=False, tracking_bounds=per_joint)
    except LimitsError as exc:
        sub = {"dt": "rate_hz", "latency_s": "latency_ms", "stale_after_s": "stale_after_ms",
               "position_margin": "limits.position_margin",
               "tracking_error_after_s": "tracking_error_ms"}.get(exc.key, exc.key)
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

    cfg, robots = profile.robots_service(name, SmoothConfig)
    smoothers = [build_smoother(profile, name, r) for r in robots]  # before the session: a bad profile fails fast
    svc = Service(name, profile)
    svc.start()
    # States from the start: the waits below overlap. (A subscription costs no thread: its
    # callback runs on zenoh's receiving thread.)
    states = {r.name: TargetMailbox() for r in robots}
    for r in robots:
        svc.subscribe(keys.robot_state(svc.ns, r.name), states[r.name].put, inline=True)
    deadline = time.monotonic() + cfg.state_wait_ms / 1e3
    seqs = [start_from_robot(svc, sm, states[r.name], r.name, max(0.0, deadline - time.monotonic()))
            for r, sm in zip(robots, smoothers)]
    controllers = [_Controller(svc, sm, states[r.name], r.name, svc.publisher(keys.robot_command(svc.ns, r.name)),
                               keys.robot_target(svc.ns, r.name), seq) for r, sm, seq in zip(robots, smoothers, seqs)]
    for c in controllers:  # targets are planned as they arrive, on zenoh's thread, under their controller's lock
        svc.subscribe(c.target_key, c.on_target, inline=True)
    svc.log.info("%d robot(s) (%s) at %.0f Hz on one control loop thread, stale after %.0f ms, latency %.0f ms; "
                 "python threads: %s", len(robots), ", ".join(r.name for r in robots), cfg.rate_hz,
                 cfg.stale_after_ms, cfg.latency_ms, svc.python_threads())
    try:
        _control_loop(svc, controllers, duration_s)
    finally:
        svc.close()


def state_positions(state: Any, joint_names: list[str]) -> np.ndarray:
    """A JointState's positions in the smoother's joint order; ProtocolError("joint_names") when
    the state lacks one of the joints (a ROS robot's /joint_states may carry more)."""
    from protocol.errors import ProtocolError

    index = {n: i for i, n in enumerate(state.joint_names)}
    missing = [j for j in joint_names if j not in index]
    if missing:
        raise ProtocolError("joint_names", f"state of robot {state.robot} lacks joints {missing[:4]}")
    return state.positions[[index[j] for j in joint_names]].astype(np.float64)


def last_command(session: Any, command_key: str, timeout_s: float) -> Any:
    """The command the robot holds, from whoever answers ``get`` on the command key (the
    simulator, the ROS 2 bridge); None when nobody does."""
    from protocol.codec import decode
    from protocol.errors import ProtocolError
    from protocol.messages import JointCommand

    newest = None
    for reply in session.get(command_key, timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            cmd = decode(JointCommand, reply.ok.payload.to_bytes())
        except ProtocolError:
            continue
        if newest is None or cmd.stamp_ns > newest.stamp_ns:
            newest = cmd
    return newest


def start_from_robot(svc: Any, smoother: Any, states: TargetMailbox, robot: str, wait_s: float) -> int:
    """Reset the smoother to where the robot is; returns the command seq to continue from.

    Order: a measured state (waits up to ``wait_s``); else the last command the robot holds;
    else the neutral pose, with a warning (nothing is known about the robot).
    """
    from protocol import keys
    from protocol.errors import ProtocolError

    names = list(smoother.limits.joint_names)
    state = states.wait(wait_s)
    if state is not None:
        try:
            smoother.reset(state_positions(state, names))
            svc.log.info("robot %s: starting from the measured state (%s, command seq %d)", robot,
                         state.source or "robot", state.command_seq)
            return int(state.command_seq)
        except ProtocolError as exc:
            svc.log.warning("robot %s: state unusable (%s): asking for the last command instead", robot, exc)
    cmd = last_command(svc.session, keys.robot_command(svc.ns, robot), max(wait_s, 0.5))
    if cmd is not None:
        try:
            smoother.reset(state_positions(cmd, names))
            svc.log.info("robot %s: no state: starting from the last command the robot holds (seq %d)", robot, cmd.seq)
            return int(cmd.seq)
        except ProtocolError as exc:
            svc.log.warning("robot %s: last command unusable (%s)", robot, exc)
    svc.log.warning("robot %s: no state and no last command within %.1f s: starting from the neutral pose", robot,
                    wait_s)
    return 0


class _CommandRing:
    """The last commands by seq, to pair a measured state with the command it was measured under."""

    def __init__(self, size: int = 512) -> None:
        self._by_seq: dict[int, np.ndarray] = {}
        self._order: list[int] = []
        self._size = size
        self.last: np.ndarray | None = None

    def add(self, seq: int, positions: np.ndarray) -> None:
        self._by_seq[seq] = positions
        self._order.append(seq)
        self.last = positions
        if len(self._order) > self._size:
            self._by_seq.pop(self._order.pop(0), None)

    def get(self, seq: int) -> np.ndarray | None:
        return self._by_seq.get(seq, self.last)


class _Controller:
    """One robot's control cycles, one at a time under a lock: the tick loop runs each slot's
    cycle, and zenoh's callback thread runs one the moment a target arrives. Why not hand the
    target to the loop thread: on a loaded machine that second wake-up shows in the p99 (target
    over zenoh → command done, 30 Hz, load 3-4: p99 6.0-6.7 ms with a hand-off, 5.2-6.0 inline;
    bench/pipeline_bench.py target_to_command p99 6.7/7.5 ms before, 6.2/5.9 after)."""

    def __init__(self, svc: Any, smoother: Any, states: TargetMailbox, robot: str, publisher: Any,
                 target_key: str, seq: int = 0) -> None:
        self.svc, self.smoother, self.states, self.robot = svc, smoother, states, robot
        self.publisher, self.target_key = publisher, target_key
        self.joint_names = list(smoother.limits.joint_names)
        self.period = smoother.dt
        self.state = _Loop(seq=seq, synced=dict.fromkeys(smoother.counters, 0), last_sync=time.perf_counter())
        self.bounds32 = float32_bounds(smoother.limits.lower, smoother.limits.upper)
        self.ring = _CommandRing()
        self.logged: set[str] = set()
        self.faulted = False
        self.closed = False
        self.slot = time.perf_counter()  # when the next cycle is due
        self._lock = threading.Lock()

    def on_target(self, target: Any) -> None:
        """zenoh's thread: plan the next slot's cycle with this target and publish it now. When
        that slot's command is out already (targets faster than the control rate), the target is
        only adopted and the next tick uses it: commands never run ahead of their slots."""
        with self._lock:
            if self.closed:
                return
            woke = time.perf_counter()
            if self.slot - woke > self.period:
                self._offer(target, time.time_ns())
            else:
                self._cycle(target, woke)

    def tick(self) -> float:
        """The loop thread: run the due slot's cycle (unless a target already took it); returns
        when the next one is due. A cycle more than one period late is an overrun: the schedule
        restarts from now instead of bursting to catch up."""
        with self._lock:
            woke = time.perf_counter()
            if woke >= self.slot:
                late = woke - self.slot
                self.svc.stats.latency("wake_late", late * 1e3)
                if late > self.period:
                    self.state.overruns += 1
                    self.svc.stats.count("overruns")
                    self.slot = woke
                self._cycle(None, woke)
            return self.slot

    def close(self) -> None:
        with self._lock:
            self.closed = True
            _sync_counters(self.svc, self.smoother, self.state)
        self.svc.log.info("robot %s: control loop ended at seq %d (%d overruns); counters %s", self.robot,
                          self.state.seq, self.state.overruns, {k: v for k, v in self.smoother.counters.items() if v})

    def _cycle(self, target: Any | None, woke: float) -> None:
        """One smoother step for ``self.slot`` (now, or up to one period ahead when a target
        came early) and its JointCommand; the lock is held."""
        from protocol.codec import encode

        svc, smoother = self.svc, self.smoother
        now_ns = time.time_ns()
        slot_ns = now_ns + max(0, int((self.slot - woke) * 1e9))
        if target is not None:
            self._offer(target, now_ns)
        self._observe(now_ns)
        cmd = smoother.update(None, slot_ns)
        if cmd.fault and not self.faulted:
            svc.stats.count("tracking_faults")
            svc.log.warning("tracking-error watchdog: braking to a stop; joints over the bound: %s",
                            ", ".join(f"{k} {v:.3f}" for k, v in smoother.last_fault.items()))
        self.faulted = cmd.fault
        self.state.seq += 1
        # Stamped when sent, not with its slot: the robot applies a command on arrival, so the send
        # time is what capture -> command latency is about.
        msg = to_command(cmd, self.robot, self.joint_names, self.state.seq, time.time_ns(), self.bounds32)
        self.publisher.put(encode(msg))
        self.ring.add(self.state.seq, msg.positions)
        sent_ns = time.time_ns()
        svc.stats.count("published.command")
        svc.stats.count("cycles")
        if cmd.new_target and cmd.input_capture_time_ns:
            svc.stats.latency("capture_to_command", (sent_ns - cmd.input_capture_time_ns) / 1e6)
        done = time.perf_counter()
        svc.stats.latency("cycle", (done - woke) * 1e3)
        if done - self.state.last_sync >= STATS_SYNC_S:
            _sync_counters(svc, smoother, self.state)
            self.state.last_sync = done
        self.slot += self.period

    def _offer(self, target: Any, now_ns: int) -> None:
        if not self.smoother.offer(target, now_ns):
            _log_rejection(self.svc, self.smoother, self.target_key, self.logged)

    def _observe(self, now_ns: int) -> None:
        """The newest measured state, if any, into the tracking-error watchdog."""
        from protocol.errors import ProtocolError

        measured = self.states.take()
        if measured is None:
            return
        try:
            err = self.smoother.observe(state_positions(measured, self.joint_names),
                                        self.ring.get(measured.command_seq), now_ns)
            self.svc.stats.latency("tracking_error_mrad", float(err.max()) * 1e3)
        except ProtocolError as exc:
            self.svc.stats.count("state_rejected")
            if "state" not in self.logged:
                self.logged.add("state")
                self.svc.log.warning("robot state not usable: %s (further ones counted as state_rejected)", exc)


def _control_loop(svc: Any, controllers: list[_Controller], duration_s: float | None) -> None:
    """Tick every controller at its slots on this one thread, earliest first (a heap of next
    slots), until stopped or ``duration_s``. A slot that zenoh's thread moved on (a target ran
    that cycle) costs one no-op tick."""
    end = math.inf if duration_s is None else time.perf_counter() + duration_s
    due = [(c.slot, i) for i, c in enumerate(controllers)]
    heapq.heapify(due)
    try:
        while not svc.stopping and time.perf_counter() < end:
            slot, i = due[0]
            wait = min(slot, end) - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            else:
                heapq.heapreplace(due, (controllers[i].tick(), i))
    finally:
        svc.log.info("control loop of %d robot(s) ended; python threads: %s", len(controllers), svc.python_threads())
        for c in controllers:
            c.close()


def _log_rejection(svc: Any, smoother: Any, key: str, logged: set[str]) -> None:
    exc = smoother.last_rejection
    if exc is None or exc.reason in logged:
        return
    logged.add(exc.reason)
    # Worded unlike the runtime's decode rejections: this payload was valid on the wire and is
    # unusable only for this robot's smoother (e.g. another robot's joint names).
    svc.log.warning("target on %s not usable by the smoother (%s): %s; keeping the last good one, counting "
                    "target_rejected.%s (not logged again)", key, exc.reason, exc.detail, exc.reason)


def _sync_counters(svc: Any, smoother: Any, state: _Loop) -> None:
    """Add the smoother's counter increments since the last sync to the service stats."""
    current = smoother.counters
    for name, value in current.items():
        delta = value - state.synced.get(name, 0)
        if delta and name not in ("cycles", "tracking_faults"):
            stat = f"target_{name}" if name.startswith("rejected.") else name
            svc.stats.count(stat, delta)
    state.synced = current
