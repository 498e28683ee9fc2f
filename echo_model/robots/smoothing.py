"""Fixed-rate joint smoothing with Ruckig, hard joint limits, target validation and a stale stop.

Why this module exists: the retargeter publishes a joint *trajectory* at ~30 Hz that may jump,
leave the joint range, contain garbage, or stop arriving. The robot needs a command every
``dt`` (100-1000 Hz) that is continuous and inside position, velocity, acceleration and jerk
limits on every cycle. Community Ruckig enforces velocity/acceleration/jerk but ignores
position limits, so safety is layered:

1. **Target shaping** - the sampled target position is clamped into ``[lower+m, upper-m]``
   (``m`` a margin) and the target velocity is bounded by the distance left to brake before
   that bound (and zeroed towards a bound the target sits on).
2. **Ruckig step** - one online ``update`` towards that (position, velocity) target, each DOF
   time-optimal on its own (``Synchronization.No``: DOFs stay independent, which makes a
   per-DOF fallback exact).
3. **Verified safety filter** - a candidate state is accepted only if it is inside
   velocity/acceleration/jerk limits *and* the time-optimal jerk-limited brake from it (to
   v=0, a=0; closed form below, vectorised) stays inside ``[lower, upper]``. Otherwise that DOF takes one step
   along the brake of the *previous* state, which was verified the same way. By the principle
   of optimality the remainder of a brake is the brake of the state it reaches, so the
   invariant "the current state can always stop inside the limits" holds on every cycle.
   Every replaced DOF-step is counted.

When no fresh target arrives for ``stale_after_s`` the smoother follows the verified brake of
its current state to a stop and holds; a fresh target resumes tracking from the current state
(continuous in position, velocity and acceleration). Targets with NaN/Inf, a wrong shape or
unknown joint names are rejected and counted; the last good one stays in use.

Feedback: a smoother starts from the robot's measured (or last commanded) positions
(``reset``), never from zero, and :meth:`JointSmoother.observe` compares measured with
commanded positions; a joint off by more than its bound for longer than
``tracking_error_after_s`` trips a latched fault that brakes to a stop and holds until the
robot has caught up again (every error under half its bound).

The smoother is pure: output depends only on (limits, config, the sequence of ``update``
calls and the ``now_ns`` passed in). No zenoh, no wall clock, no globals.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

log = logging.getLogger("echo_model.robots.smoothing")

# Relative slack for comparing Ruckig's float64 output against limits.
_REL_TOL = 1e-9


class LimitsError(ValueError):
    """Joint limits (or their overrides) are unusable; the message names the key and joint."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"{key}: {problem}")
        self.key = key
        self.problem = problem


@dataclass(frozen=True)
class DynamicsDefaults:
    """Acceleration/jerk defaults as ramp times, so they scale with each joint's URDF velocity.

    max_acceleration = max_velocity / accel_time_s; max_jerk = max_acceleration / jerk_time_s.
    """

    accel_time_s: float
    jerk_time_s: float


# Sane per-robot defaults (URDFs carry no acceleration/jerk). TIAGo++: PAL's arm controllers
# reach full speed in roughly half a second. JVRC-1's URDF velocities are already high
# (4-9 rad/s), so the same ramp would give extreme accelerations: use a longer ramp.
ROBOT_DYNAMICS: dict[str, DynamicsDefaults] = {
    "tiago_dual": DynamicsDefaults(accel_time_s=0.5, jerk_time_s=0.1),
    "jvrc1": DynamicsDefaults(accel_time_s=1.0, jerk_time_s=0.15),
}
GENERIC_DYNAMICS = DynamicsDefaults(accel_time_s=0.5, jerk_time_s=0.1)

LIMIT_OPTION_KEYS = ("velocity_scale", "max_acceleration", "max_jerk", "position_margin")


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, all (J,) float64 in ``joint_names`` order.

    lower/upper may be -inf/+inf (continuous joints); velocity, acceleration and jerk limits
    must be finite and > 0.
    """

    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    max_jerk: np.ndarray

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.joint_names)
        if not names:
            raise LimitsError("joint_names", "at least one joint")
        if len(set(names)) != len(names):
            raise LimitsError("joint_names", f"duplicate names {sorted({n for n in names if names.count(n) > 1})}")
        object.__setattr__(self, "joint_names", names)
        n = len(names)
        for key in ("lower", "upper", "max_velocity", "max_acceleration", "max_jerk"):
            arr = np.array(getattr(self, key), dtype=np.float64).reshape(-1)
            if arr.shape != (n,):
                raise LimitsError(key, f"expected {n} values (one per joint), got {arr.size}")
            arr.setflags(write=False)
            object.__setattr__(self, key, arr)
        for key in ("max_velocity", "max_acceleration", "max_jerk"):
            arr = getattr(self, key)
            bad = ~(np.isfinite(arr) & (arr > 0))
            if bad.any():
                i = int(np.argmax(bad))
                raise LimitsError(key, f"joint {names[i]!r}: must be finite and > 0, got {arr[i]}")
        bad = np.isnan(self.lower) | np.isnan(self.upper) | (self.lower > self.upper) | (self.lower == np.inf) \
            | (self.upper == -np.inf)
        if bad.any():
            i = int(np.argmax(bad))
            raise LimitsError("lower/upper", f"joint {names[i]!r}: need lower <= upper, got [{self.lower[i]}, {self.upper[i]}]")

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @classmethod
    def from_robot(cls, robot: Any, options: Mapping[str, Any] | None = None) -> "JointLimits":
        """Limits of a :class:`echo_model.robots.urdf.RobotModel` plus profile options.

        ``options`` (the profile's ``services.smooth.limits``): ``velocity_scale`` (fraction of
        the URDF velocity, default 1), ``max_acceleration`` / ``max_jerk`` (a number for every
        joint or ``{joint: number}``, missing joints use the robot's ramp-time defaults).
        ``position_margin`` is a smoother option and is ignored here.
        """
        options = dict(options or {})
        unknown = sorted(set(options) - set(LIMIT_OPTION_KEYS))
        if unknown:
            raise LimitsError(f"limits.{unknown[0]}", f"unknown option; expected one of {list(LIMIT_OPTION_KEYS)}")
        names = tuple(robot.joint_names)
        scale = _positive("limits.velocity_scale", options.get("velocity_scale", 1.0))
        velocity = np.asarray(robot.velocity, dtype=np.float64) * scale
        dyn = ROBOT_DYNAMICS.get(getattr(robot, "name", ""), GENERIC_DYNAMICS)
        acc = _per_joint("limits.max_acceleration", options.get("max_acceleration"), names,
                         velocity / dyn.accel_time_s)
        jerk = _per_joint("limits.max_jerk", options.get("max_jerk"), names, acc / dyn.jerk_time_s)
        return cls(names, np.asarray(robot.lower, dtype=np.float64), np.asarray(robot.upper, dtype=np.float64),
                   velocity, acc, jerk)


def _positive(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise LimitsError(key, f"expected a finite number > 0, got {value!r}")
    return float(value)


def _per_joint(key: str, value: Any, names: Sequence[str], default: np.ndarray) -> np.ndarray:
    out = np.array(default, dtype=np.float64)
    if value is None:
        return out
    if isinstance(value, Mapping):
        index = {n: i for i, n in enumerate(names)}
        for joint, v in value.items():
            if joint not in index:
                raise LimitsError(f"{key}.{joint}", f"not a joint of this robot (joints: {list(names)})")
            out[index[joint]] = _positive(f"{key}.{joint}", v)
        return out
    out[:] = _positive(key, value)
    return out


@dataclass
class TargetTrajectory:
    """A joint trajectory to track, in-process form of ``protocol.messages.JointTarget``.

    Deliberately unvalidated: the smoother validates (and counts) whatever it is given, so this
    container - or a JointTarget, or any object with these attributes - can carry bad data.
    Frame k of ``positions`` (H, J) is due at ``start_time_ns + k / fps``.
    """

    positions: Any
    fps: float
    start_time_ns: int
    input_capture_time_ns: int = 0
    joint_names: Sequence[str] | None = None


@dataclass(frozen=True)
class SmootherConfig:
    """Behaviour knobs of :class:`JointSmoother` (profile ``services.smooth``).

    latency_s: track the trajectory at ``now + latency_s`` (actuation delay compensation).
    stale_after_s: with no accepted target for this long, stop and hold.
    position_margin: fraction of each joint's range kept free at both ends for *targets*
    (the hard limit is the full range); at most ``max_margin`` (rad or m).
    feedforward_horizon_s: the target's velocity/acceleration are fed forward in full only
    while the plan to catch up with it is shorter than this; a longer plan (a jump, or a
    target faster than the limits allow) scales them down by horizon / plan duration, so an
    infeasible target degrades into lag instead of a growing oscillation.
    """

    latency_s: float = 0.0
    stale_after_s: float = 0.3
    position_margin: float = 0.01
    max_margin: float = 0.05
    feedforward_horizon_s: float = 0.3
    tracking_error_bound: float = 0.3  # rad or m, every joint (per-joint: JointSmoother(tracking_bounds=))
    tracking_error_after_s: float = 0.3
    # A target may start at most this far after now: the sender's clock skew (200 ms, as at every
    # input, docs/reliability.md) plus one forecast frame. A start further ahead is a bad clock or
    # an attack: adopting it would pin the robot to the target's first pose and make every honest
    # target after it look out of order.
    max_future_start_s: float = 0.25

    def __post_init__(self) -> None:
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0):
            raise LimitsError("latency_s", f"expected a finite number >= 0, got {self.latency_s}")
        if not (math.isfinite(self.stale_after_s) and self.stale_after_s > 0):
            raise LimitsError("stale_after_s", f"expected a finite number > 0, got {self.stale_after_s}")
        if not (math.isfinite(self.position_margin) and 0 <= self.position_margin < 0.5):
            raise LimitsError("position_margin", f"expected a fraction in [0, 0.5), got {self.position_margin}")
        if not (math.isfinite(self.max_margin) and self.max_margin >= 0):
            raise LimitsError("max_margin", f"expected a finite number >= 0, got {self.max_margin}")
        if not (math.isfinite(self.feedforward_horizon_s) and self.feedforward_horizon_s > 0):
            raise LimitsError("feedforward_horizon_s", f"expected a finite number > 0, got {self.feedforward_horizon_s}")
        if not (math.isfinite(self.tracking_error_bound) and self.tracking_error_bound > 0):
            raise LimitsError("tracking_error_bound", f"expected a finite number > 0, got {self.tracking_error_bound}")
        if not (math.isfinite(self.tracking_error_after_s) and self.tracking_error_after_s >= 0):
            raise LimitsError("tracking_error_after_s", f"expected a finite number >= 0, got {self.tracking_error_after_s}")


@dataclass
class SmoothedCommand:
    """One control-cycle output (float64). ``stopping`` is True whenever the smoother is not
    tracking a fresh target (idle before the first one, braking after stale data, holding)."""

    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    mode: str
    stopping: bool
    input_capture_time_ns: int
    cycle: int
    interventions: int = 0  # DOF-steps replaced by the safety filter this cycle
    new_target: bool = False  # first cycle using a newly accepted target
    fault: bool = False  # the tracking-error watchdog holds the robot (see JointSmoother.observe)


@dataclass
class _Accepted:
    positions: np.ndarray  # (H, J) float64, smoother joint order
    fps: float
    start_time_ns: int
    input_capture_time_ns: int
    received_ns: int
    coef: np.ndarray | None = None  # (H-1, 7, J) per-segment cubic, see _hermite
    received_cycle: int = 0


def _hermite(pos: np.ndarray, fps: float) -> np.ndarray | None:
    """Per-segment cubic (in seconds from the segment's first frame) of the Catmull-Rom spline
    through the frames: rows c0, c1, c2, c3 and the derivative factors 2c2, 3c3, 6c3.

    Tangents: central differences, second-order one-sided at both ends. Computed once per
    accepted target so that each control cycle only evaluates a polynomial.
    """
    h = pos.shape[0]
    if h < 2:
        return None
    m = np.empty_like(pos)
    if h == 2:
        m[:] = pos[1] - pos[0]
    else:
        m[1:-1] = (pos[2:] - pos[:-2]) / 2.0
        m[0] = (4.0 * pos[1] - 3.0 * pos[0] - pos[2]) / 2.0
        m[-1] = (3.0 * pos[-1] - 4.0 * pos[-2] + pos[-3]) / 2.0
    p0, p1, m0, m1 = pos[:-1], pos[1:], m[:-1], m[1:]
    c2 = (3.0 * (p1 - p0) - 2.0 * m0 - m1) * fps ** 2
    c3 = (2.0 * (p0 - p1) + m0 + m1) * fps ** 3
    return np.stack([p0, m0 * fps, c2, c3, 2.0 * c2, 3.0 * c3, 6.0 * c3], axis=1)


class TargetRejected(ValueError):
    """Why a target was not adopted; ``reason`` is the short counter key (``rejected.<reason>``)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


# Modes
IDLE, TRACKING, STOPPING, HOLDING = "idle", "tracking", "stopping", "holding"

COUNTER_NAMES = (
    "cycles", "targets_accepted", "targets_rejected", "target_clamped_cycles", "target_velocity_limited_cycles",
    "interventions", "intervention_dofs", "ruckig_errors", "residual_clamps", "stale_stops", "resumes",
    "tracking_faults", "tracking_recoveries",
)


class JointSmoother:
    """Tracks the latest target trajectory at a fixed ``dt`` inside all joint limits.

    Call :meth:`update` exactly once per control cycle with the newly arrived target (or None)
    and the cycle's time ``now_ns`` (the clock the targets' ``start_time_ns`` use).
    """

    def __init__(self, limits: JointLimits, dt: float, config: SmootherConfig | None = None,
                 initial_positions: Sequence[float] | np.ndarray | None = None, log_rejections: bool = True,
                 tracking_bounds: Mapping[str, float] | None = None) -> None:
        from ruckig import InputParameter, OutputParameter, Ruckig, Synchronization

        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 1e-4 <= dt <= 0.1):
            raise LimitsError("dt", f"control period must be in [0.0001, 0.1] s (10 Hz-10 kHz), got {dt!r}")
        self.limits = limits
        self.dt = float(dt)
        self.config = config or SmootherConfig()
        n = limits.num_joints
        self._n = n
        lo, hi = limits.lower, limits.upper
        span = hi - lo
        finite = np.isfinite(span)
        margin = np.where(finite, np.minimum(self.config.position_margin * np.where(finite, span, 0.0),
                                             self.config.max_margin), 0.0)
        self._lo_t = lo + margin  # target bounds
        self._hi_t = hi - margin
        # Safety bounds for brake extrema: a hair inside the hard limits absorbs float drift
        # along chains of brake steps.
        eps = np.where(finite, 1e-9 * np.maximum(np.where(finite, span, 0.0), 1.0), 0.0)
        self._lo_s = lo + np.minimum(eps, span / 2)
        self._hi_s = hi - np.minimum(eps, span / 2)
        self._vmax = limits.max_velocity
        self._vt_max = limits.max_velocity * (1.0 - 1e-3)  # target velocity strictly inside the limit
        # Acceleration feed-forward bound: half the limit (room to correct), and small enough
        # that its one-step velocity slack (|at| dt) stays below a quarter of the velocity limit.
        self._at_max = np.minimum(limits.max_acceleration * 0.5, 0.25 * limits.max_velocity / self.dt)
        self._brake_c = limits.max_acceleration / (2.0 * limits.max_jerk)
        self._brake_c2 = self._brake_c ** 2
        self._two_over_a = 2.0 / limits.max_acceleration
        # Beyond this distance from both safety bounds a DOF cannot reach them while braking
        # (|v| <= vmax for at most 3A/J + vmax/A s), so the exact brake check can be skipped.
        self._far = limits.max_velocity * (3.0 * limits.max_acceleration / limits.max_jerk
                                           + limits.max_velocity / limits.max_acceleration)
        self._amax = limits.max_acceleration
        self._jmax = limits.max_jerk
        self._index = {name: i for i, name in enumerate(limits.joint_names)}
        self._stale_ns = int(round(self.config.stale_after_s * 1e9))
        self._latency_ns = int(round(self.config.latency_s * 1e9))

        self._otg = Ruckig(n, self.dt)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        self._inp.synchronization = Synchronization.No
        self._inp.max_velocity = self._vmax.tolist()
        self._inp.max_acceleration = self._amax.tolist()
        self._inp.max_jerk = self._jmax.tolist()
        self._inp.target_position = [0.0] * n
        self._inp.target_velocity = [0.0] * n
        self._inp.target_acceleration = [0.0] * n

        self.tracking_bound = _per_joint("tracking_error_bound", dict(tracking_bounds or {}), limits.joint_names,
                                         np.full(n, self.config.tracking_error_bound))
        self._fault = False
        self._over_since: int | None = None
        self.last_fault: dict[str, float] = {}  # joint -> |error| when the watchdog last tripped
        self._counters = dict.fromkeys(COUNTER_NAMES, 0)
        self._rejected: dict[str, int] = {}
        self._logged: set[str] = set()
        self._log_rejections = log_rejections  # a service logs them itself, with the key
        self.last_rejection: TargetRejected | None = None
        self.reset(initial_positions)

    # ------------------------------------------------------------------ public state
    def reset(self, positions: Sequence[float] | np.ndarray | None = None) -> None:
        """Start at rest at ``positions`` (the robot's measured or last commanded pose, clipped
        into the hard limits only: any further clipping would be a jump), forgetting targets.

        Default (no pose known): 0 per joint, clipped into the target bounds.
        """
        if positions is None:
            self._p = np.clip(np.zeros(self._n), self._lo_t, self._hi_t)
        else:
            p = np.asarray(positions, dtype=np.float64).reshape(-1)
            if p.shape != (self._n,) or not np.isfinite(p).all():
                raise LimitsError("initial_positions", f"expected {self._n} finite values, got {np.asarray(positions).shape}")
            self._p = np.clip(p, self.limits.lower, self.limits.upper)
        self._v = np.zeros(self._n)
        self._a = np.zeros(self._n)
        self._stop_from = (self._p, self._v, self._a)
        self._stop_duration = 0.0
        self._plan_s = np.zeros(self._n)  # last plan's per-DOF duration (feed-forward scaling)
        self._zero = np.zeros(self._n)
        self._zero.setflags(write=False)
        self._target: _Accepted | None = None
        self._fresh_target = False
        self._mode = IDLE
        self._stop_k = 0
        self._cycle = 0
        self._fault = False
        self._over_since = None

    @property
    def mode(self) -> str:
        return self._mode

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the current (positions, velocities, accelerations)."""
        return self._p.copy(), self._v.copy(), self._a.copy()

    @property
    def counters(self) -> dict[str, int]:
        """Cumulative counters, plus ``rejected.<reason>`` per rejection reason."""
        out = dict(self._counters)
        out.update({f"rejected.{k}": v for k, v in self._rejected.items()})
        return out

    @property
    def target_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._lo_t.copy(), self._hi_t.copy()

    @property
    def fault(self) -> bool:
        """True while the tracking-error watchdog holds the robot."""
        return self._fault

    def observe(self, measured: np.ndarray, commanded: np.ndarray, now_ns: int) -> np.ndarray:
        """Feed one measured joint state; returns |measured - commanded| per joint.

        ``commanded``: the command in effect when ``measured`` was taken (the caller pairs them,
        e.g. by ``JointState.command_seq``). An error over its bound on any joint for longer
        than ``tracking_error_after_s`` trips the fault (counted as ``tracking_faults``, joints in
        ``last_fault``): the smoother brakes to a stop and holds. Once stopped with every error
        under half its bound, the fault clears (``tracking_recoveries``) and tracking resumes
        from the commanded state, continuous as after a stale stop.
        """
        err = np.abs(np.asarray(measured, dtype=np.float64) - np.asarray(commanded, dtype=np.float64))
        now_ns = int(now_ns)
        over = err > self.tracking_bound
        if over.any():
            if self._over_since is None:
                self._over_since = now_ns
            if (not self._fault and now_ns - self._over_since >= self.config.tracking_error_after_s * 1e9):
                self._fault = True
                self._counters["tracking_faults"] += 1
                self.last_fault = {self.limits.joint_names[i]: float(err[i]) for i in np.flatnonzero(over)}
                log.warning("tracking error over the bound for %.0f ms on %s: braking to a stop",
                            self.config.tracking_error_after_s * 1e3,
                            ", ".join(f"{k} {v:.3f}" for k, v in self.last_fault.items()))
        else:
            self._over_since = None
        if self._fault and self._mode in (HOLDING, IDLE) and (err <= 0.5 * self.tracking_bound).all():
            self._fault = False
            self._counters["tracking_recoveries"] += 1
            log.info("robot caught up again (max error %.4f): tracking resumes", float(err.max()))
        return err

    # ------------------------------------------------------------------ one cycle
    def update(self, target_trajectory: Any | None, now_ns: int) -> SmoothedCommand:
        """Advance one control cycle of ``dt`` and return the command for it.

        ``target_trajectory``: a newly arrived target (JointTarget, TargetTrajectory or alike),
        or None when nothing arrived this cycle. It is validated; a bad one is counted under
        ``rejected.<reason>`` and the previous target stays in use.
        """
        now_ns = int(now_ns)
        if target_trajectory is not None:
            self.offer(target_trajectory, now_ns)
        self._cycle += 1
        self._counters["cycles"] += 1
        tgt = self._target
        fresh = tgt is not None and self._is_fresh(tgt, now_ns) and not self._fault
        interventions = 0
        if fresh:
            if self._mode in (STOPPING, HOLDING):
                self._counters["resumes"] += 1
            self._mode = TRACKING
            interventions = self._track(tgt, now_ns)
        else:
            if self._mode == TRACKING:
                if not self._fault:
                    self._counters["stale_stops"] += 1
                self._begin_stop()
            if self._mode == STOPPING:
                self._stop_step()
            # IDLE / HOLDING: state unchanged, at rest.
        first_use = self._fresh_target and fresh
        if first_use:
            self._fresh_target = False
        return SmoothedCommand(
            positions=self._p.copy(), velocities=self._v.copy(), accelerations=self._a.copy(),
            mode=self._mode, stopping=self._mode != TRACKING,
            input_capture_time_ns=tgt.input_capture_time_ns if tgt is not None else 0,
            cycle=self._cycle, interventions=interventions, new_target=first_use, fault=self._fault,
        )

    def offer(self, target: Any, now_ns: int) -> bool:
        """Validate and adopt ``target`` as the trajectory to track; False (counted) if rejected."""
        try:
            acc = self._validate(target, int(now_ns))
        except TargetRejected as exc:
            self.last_rejection = exc
            self._counters["targets_rejected"] += 1
            self._rejected[exc.reason] = self._rejected.get(exc.reason, 0) + 1
            if self._log_rejections and exc.reason not in self._logged:
                self._logged.add(exc.reason)
                log.warning("rejected target (%s): %s; keeping the last good one "
                            "(further '%s' rejections are counted, not logged)", exc.reason, exc.detail, exc.reason)
            return False
        acc.received_cycle = self._cycle + 1  # the cycle that will first use it
        self._target = acc
        self._fresh_target = True
        self._counters["targets_accepted"] += 1
        return True

    def _is_fresh(self, tgt: _Accepted, now_ns: int) -> bool:
        """Younger than stale_after by the caller's clock *and* by the count of control cycles:
        a wall clock stepped backwards must not keep a dead stream alive, and cycles skipped
        by an overloaded loop must not either."""
        return (now_ns - tgt.received_ns <= self._stale_ns
                and (self._cycle - tgt.received_cycle) * self.dt <= self.config.stale_after_s + 1e-12)

    # ------------------------------------------------------------------ validation
    def _validate(self, target: Any, now_ns: int) -> _Accepted:
        try:
            raw_pos = getattr(target, "positions")
            fps = getattr(target, "fps")
            start = getattr(target, "start_time_ns")
        except AttributeError as exc:
            raise TargetRejected("type", f"{type(target).__name__} lacks {exc.name or 'a target field'}") from None
        capture = getattr(target, "input_capture_time_ns", 0)
        names = getattr(target, "joint_names", None)
        try:
            pos = np.array(raw_pos, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TargetRejected("shape", f"positions not numeric: {exc}") from None
        if pos.ndim == 1 and pos.size == self._n:
            pos = pos.reshape(1, self._n)  # a single pose
        if pos.ndim != 2 or pos.shape[0] < 1:
            raise TargetRejected("shape", f"positions must be (H, J={self._n}), got {pos.shape}")
        if names is not None and len(names) > 0:
            names = [str(n) for n in names]
            if len(names) != pos.shape[1]:
                raise TargetRejected("shape", f"{len(names)} joint names for {pos.shape[1]} position columns")
            if tuple(names) != self.limits.joint_names:
                if sorted(names) != sorted(self.limits.joint_names):
                    extra = sorted(set(names) - set(self._index))
                    missing = sorted(set(self._index) - set(names))
                    raise TargetRejected("joint_names", f"joints differ from the robot's: unknown {extra}, missing {missing}")
                order = [names.index(j) for j in self.limits.joint_names]
                pos = pos[:, order]
        if pos.shape[1] != self._n:
            raise TargetRejected("shape", f"positions must be (H, J={self._n}), got {pos.shape}")
        if not np.isfinite(pos).all():
            raise TargetRejected("nonfinite", f"positions contain {int(np.count_nonzero(~np.isfinite(pos)))} NaN/Inf values")
        if isinstance(fps, bool) or not isinstance(fps, (int, float, np.number)) or not math.isfinite(fps) or fps <= 0:
            raise TargetRejected("fps", f"fps must be a finite number > 0, got {fps!r}")
        if isinstance(start, bool) or not isinstance(start, (int, np.integer)) or start < 0:
            raise TargetRejected("start_time", f"start_time_ns must be an int >= 0, got {start!r}")
        try:
            capture = int(capture)
        except (TypeError, ValueError):
            capture = 0
        if start > now_ns + int(self.config.max_future_start_s * 1e9):
            raise TargetRejected("future", f"start_time_ns is {(start - now_ns) / 1e6:+.0f} ms from now "
                                 f"(more than {self.config.max_future_start_s * 1e3:.0f} ms ahead)")
        cur = self._target
        if cur is not None and int(start) < cur.start_time_ns and self._is_fresh(cur, now_ns):
            raise TargetRejected("out_of_order", f"start_time_ns {start} older than the trajectory in use ({cur.start_time_ns})")
        return _Accepted(pos, float(fps), int(start), capture, now_ns, _hermite(pos, float(fps)))

    # ------------------------------------------------------------------ tracking
    def _sample(self, tgt: _Accepted, t_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) of the trajectory at ``t_ns``.

        Catmull-Rom (C1 cubic Hermite through the frames): unlike linear interpolation its
        velocity does not jump at every frame, and it has an acceleration to feed forward.
        Before the first / after the last frame: that frame, at rest.
        """
        pos = tgt.positions
        h = pos.shape[0]
        u = (t_ns - tgt.start_time_ns) * 1e-9 * tgt.fps
        if h == 1 or u < 0:
            return pos[0].copy(), self._zero, self._zero
        if u >= h - 1:
            return pos[-1].copy(), self._zero, self._zero
        i = int(u)
        tau = (u - i) / tgt.fps
        c = tgt.coef[i]
        p = c[0] + tau * (c[1] + tau * (c[2] + tau * c[3]))
        v = c[1] + tau * (c[4] + tau * c[5])
        a = c[4] + tau * c[6]
        return p, v, a

    def _shape(self, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Make the sampled target safe to aim at.

        Position clamped into the target bounds (limits minus margin). Acceleration
        feed-forward within ``_at_max``. Velocity inside the limit less the room the
        feed-forward needs for one step, zero towards a bound the target sits on, and small
        enough that (p, v) can still stop before the bound (conservative jerk-limited stopping
        distance v^2/2A + vA/2J <= d). The feed-forward is dropped wherever position or
        velocity had to be changed.
        """
        lo_t, hi_t = self._lo_t, self._hi_t
        pt = np.minimum(np.maximum(p, lo_t), hi_t)
        clamped = pt != p
        if clamped.any():
            self._counters["target_clamped_cycles"] += 1
        at = np.minimum(np.maximum(a, -self._at_max), self._at_max)
        vlim = self._vt_max - np.abs(at) * self.dt
        # towards a bound the target sits on: no velocity; otherwise what can still stop
        # before it: v <= A (sqrt(c^2 + 2 d / A) - c), c = A / 2J
        c, c2, two_over_a, amax = self._brake_c, self._brake_c2, self._two_over_a, self._amax
        up = np.minimum(vlim, amax * (np.sqrt(c2 + (hi_t - pt) * two_over_a) - c))
        down = np.minimum(vlim, amax * (np.sqrt(c2 + (pt - lo_t) * two_over_a) - c))
        vt = np.minimum(np.maximum(v, -down), up)
        changed = vt != v
        if changed.any():
            self._counters["target_velocity_limited_cycles"] += 1
        at = np.where(clamped | changed, 0.0, at)
        return pt, vt, at

    def _track(self, tgt: _Accepted, now_ns: int) -> int:
        from ruckig import Result

        pt, vt, at = self._shape(*self._sample(tgt, now_ns + self._latency_ns))
        # Scaling towards 0 keeps every bound _shape enforced.
        k = np.minimum(self.config.feedforward_horizon_s / np.maximum(self._plan_s, 1e-9), 1.0)
        vt, at = vt * k, at * k
        # Plan in the frame moving with the target (x_f(t) = pt + vt t + at t^2/2): Ruckig drives
        # the relative state to rest at 0, so it converges onto the moving target instead of
        # braking towards a point that keeps running away. Absolute limits become shifted
        # relative limits (velocity shrunk by |at| dt so the first step stays inside); jerk is
        # unchanged. Whatever this approximation gets wrong, the safety filter below catches.
        inp, out = self._inp, self._out
        dt = self.dt
        slack = np.abs(at) * dt
        inp.current_position = (self._p - pt).tolist()
        inp.current_velocity = (self._v - vt).tolist()
        inp.current_acceleration = (self._a - at).tolist()
        inp.max_velocity = (self._vmax - vt - slack).tolist()
        inp.min_velocity = (-self._vmax - vt + slack).tolist()
        inp.max_acceleration = (self._amax - at).tolist()
        inp.min_acceleration = (-self._amax - at).tolist()
        try:
            res = self._otg.update(inp, out)
            ok_result = res in (Result.Working, Result.Finished)
        except Exception as exc:  # RuckigError on invalid input: treat like an error result
            res, ok_result = exc, False
        if ok_result:
            self._plan_s = np.array(out.trajectory.independent_min_durations)
            cp = pt + dt * (vt + dt * at / 2.0) + np.array(out.new_position)
            cv = vt + dt * at + np.array(out.new_velocity)
            ca = at + np.array(out.new_acceleration)
            ok = self._within_dynamics(cp, cv, ca)
            if not ((cp - self._lo_s > self._far) & (self._hi_s - cp > self._far)).all():
                lo_ext, hi_ext = brake_extent(cp, cv, ca, self._amax, self._jmax)
                ok &= (lo_ext >= self._lo_s) & (hi_ext <= self._hi_s)
        else:
            self._counters["ruckig_errors"] += 1
            if "ruckig" not in self._logged:
                self._logged.add("ruckig")
                log.warning("ruckig update failed (%s); braking (further failures counted, not logged)",
                            str(res).strip().splitlines()[0] if str(res).strip() else type(res).__name__)
            cp, cv, ca = self._p, self._v, self._a
            ok = np.zeros(self._n, dtype=bool)

        bad = ~ok
        n_bad = int(np.count_nonzero(bad))
        if n_bad == 0:
            self._p, self._v, self._a = cp, cv, ca
            return 0
        # Safety filter: failing DOFs take one step along the (verified) brake of the current state.
        bp, bv, ba = brake_at(self._p, self._v, self._a, self._amax, self._jmax, self.dt)
        self._p = np.where(bad, bp, cp)
        self._v = np.where(bad, bv, cv)
        self._a = np.where(bad, ba, ca)
        self._counters["interventions"] += 1
        self._counters["intervention_dofs"] += n_bad
        self._final_clamp()
        return n_bad

    def _within_dynamics(self, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Per DOF: finite, |v|, |a|, jerk over the step, and 'velocity-safe' (ramping a to 0
        at max jerk does not push |v| past its limit)."""
        slack = 1.0 + _REL_TOL
        ok = np.isfinite(p) & np.isfinite(v) & np.isfinite(a)
        ok &= np.abs(v) <= self._vmax * slack
        ok &= np.abs(a) <= self._amax * slack
        ok &= np.abs(a - self._a) <= self._jmax * self.dt * slack
        ok &= np.abs(v + a * np.abs(a) / (2.0 * self._jmax)) <= self._vmax * slack
        return ok

    def _final_clamp(self) -> None:
        clipped = np.clip(self._p, self.limits.lower, self.limits.upper)
        if np.any(clipped != self._p):
            self._counters["residual_clamps"] += 1
            self._p = clipped

    # ------------------------------------------------------------------ stale stop
    def _begin_stop(self) -> None:
        self._stop_from = (self._p.copy(), self._v.copy(), self._a.copy())
        self._stop_duration = float(np.max(brake_duration(self._v, self._a, self._amax, self._jmax)))
        self._mode = STOPPING
        self._stop_k = 0
        if not self._fault:
            log.info("no fresh target for %.0f ms: braking to a stop (%.3f s)", self.config.stale_after_s * 1e3,
                     self._stop_duration)

    def _stop_step(self) -> None:
        """Follow the brake of the state at the stop's start, evaluated at k*dt (no drift)."""
        self._stop_k += 1
        t = self._stop_k * self.dt
        p0, v0, a0 = self._stop_from
        self._p, self._v, self._a = brake_at(p0, v0, a0, self._amax, self._jmax, t)
        if t >= self._stop_duration:
            self._mode = HOLDING
        self._final_clamp()


# ---------------------------------------------------------------------- jerk-limited brake
# Time-optimal stop from (v, a) to (0, 0) under |a| <= A, |j| <= J, per DOF (vectorised).
# In the frame where the velocity left after ramping a to 0 (v_r = v + a|a|/2J) is >= 0, the
# profile is: jerk -J until a = -A', hold -A' for t2, jerk +J until a = 0, where A' <= A is
# what makes v end at exactly 0. Its velocity is >= 0 from its first zero crossing on, so the
# position extrema are among: the start, that crossing (only when v starts < 0), the end.


def _brake_profile(v: np.ndarray, a: np.ndarray, amax: np.ndarray, jmax: np.ndarray):
    """Sign of the frame and the three phase durations (t1, t2, t3) of the brake."""
    v_r = v + a * np.abs(a) / (2.0 * jmax)
    s = np.where(v_r >= 0.0, 1.0, -1.0)
    vs, as_ = s * v, s * a
    need = vs + as_ * as_ / (2.0 * jmax)  # >= 0 in this frame; peak^2 / J of an untruncated profile
    peak = np.minimum(np.sqrt(np.maximum(jmax * need, 0.0)), amax)  # A'
    t1 = np.maximum((as_ + peak) / jmax, 0.0)
    t2 = np.maximum(need - peak * peak / jmax, 0.0) / np.maximum(peak, 1e-300)
    t3 = peak / jmax
    return s, vs, as_, t1, t2, t3


def _integrate(p, v, a, j, t):
    return (p + t * (v + t * (a / 2.0 + t * j / 6.0)), v + t * (a + t * j / 2.0), a + t * j)


def brake_duration(v: np.ndarray, a: np.ndarray, amax: np.ndarray, jmax: np.ndarray) -> np.ndarray:
    """Per-DOF time (s) the jerk-limited brake from (v, a) takes to reach v = a = 0."""
    _, _, _, t1, t2, t3 = _brake_profile(np.asarray(v, float), np.asarray(a, float), amax, jmax)
    return t1 + t2 + t3


def brake_at(p: np.ndarray, v: np.ndarray, a: np.ndarray, amax: np.ndarray, jmax: np.ndarray,
             t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State ``t`` seconds along the time-optimal jerk-limited brake from (p, v, a); at rest
    (exactly v = a = 0) once each DOF's brake is over."""
    s, vs, as_, t1, t2, t3 = _brake_profile(v, a, amax, jmax)
    ps = s * p
    q = _integrate(ps, vs, as_, -jmax, np.minimum(t, t1))
    q = _integrate(*q, 0.0, np.minimum(np.maximum(t - t1, 0.0), t2))
    q = _integrate(*q, jmax, np.minimum(np.maximum(t - t1 - t2, 0.0), t3))
    done = t >= t1 + t2 + t3
    return s * q[0], np.where(done, 0.0, s * q[1]), np.where(done, 0.0, s * q[2])


def brake_extent(p: np.ndarray, v: np.ndarray, a: np.ndarray, amax: np.ndarray,
                 jmax: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-DOF (min, max) position reached while braking from (p, v, a) to a stop."""
    s, vs, as_, t1, t2, t3 = _brake_profile(v, a, amax, jmax)
    ps = s * p
    j6 = jmax / 6.0
    p1 = ps + t1 * (vs + t1 * (0.5 * as_ - t1 * j6))  # end of phase 1
    v1 = vs + t1 * (as_ - 0.5 * jmax * t1)
    peak = jmax * t3
    # phase 2 at -peak; phase 3 (jerk +J from -peak to 0, ending at v = 0) adds peak^3 / 6J^2
    end = np.maximum(p1 + t2 * (v1 - 0.5 * peak * t2) + peak * t3 * t3 / 6.0, ps)  # start is a max if v < 0
    neg = vs < 0.0
    if neg.any():  # then v crosses 0 in phase 1 (a > 0 there): the minimum
        disc = np.sqrt(np.maximum(as_ * as_ + 2.0 * jmax * vs, 0.0))
        tz = np.minimum(np.maximum((as_ - disc) / jmax, 0.0), t1)
        low = np.where(neg, np.minimum(ps + tz * (vs + tz * (0.5 * as_ - tz * j6)), ps), ps)
    else:
        low = ps
    return np.where(s > 0, low, -end), np.where(s > 0, end, -low)
