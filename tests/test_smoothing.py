"""JointSmoother: limits hold on every cycle under adversarial targets, stale stop, rejection.

Limit checks use both the reported velocities/accelerations and finite differences of
successive commanded positions at dt (the robot driver sees only positions at a fixed rate).
"""

from __future__ import annotations

import types

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from echo_model.robots.smoothing import (HOLDING, STOPPING, TRACKING, JointLimits, JointSmoother, LimitsError,
                                         SmootherConfig, TargetTrajectory, brake_at, brake_duration, brake_extent)

REL_TOL = 1e-6


# ----------------------------------------------------------------------------- helpers


def _robot_limits(name: str) -> JointLimits:
    from echo_model.robots.registry import get_robot
    from echo_model.robots.search_path import UrdfNotFoundError

    try:
        robot = get_robot(name)
    except UrdfNotFoundError as exc:
        pytest.skip(f"{name} URDF not found ({exc.tried[:2]}...): put it under ../shared/robots")
    return JointLimits.from_robot(robot)


@pytest.fixture(scope="module", params=["tiago_dual", "jvrc1"])
def limits(request) -> JointLimits:
    return _robot_limits(request.param)


def _toy_limits(n: int = 3) -> JointLimits:
    return JointLimits(tuple(f"j{i}" for i in range(n)), lower=[-1.0] * n, upper=[1.0] * n,
                       max_velocity=[1.0] * n, max_acceleration=[4.0] * n, max_jerk=[40.0] * n)


def check_commands(p0: np.ndarray, cmds: list, lim: JointLimits, dt: float) -> None:
    """Every command inside position/velocity/acceleration/jerk limits (reported + finite diff).

    The smoother starts at rest at ``p0``, so three copies of it precede the first command.
    """
    P = np.vstack([p0, p0, p0] + [c.positions for c in cmds])
    V = np.vstack([np.zeros_like(p0)] + [c.velocities for c in cmds])
    A = np.vstack([np.zeros_like(p0)] + [c.accelerations for c in cmds])
    vmax, amax, jmax = lim.max_velocity, lim.max_acceleration, lim.max_jerk
    scale = max(1.0, float(np.abs(P).max()))
    fp = 8 * np.finfo(float).eps * scale  # rounding of positions, amplified by differencing

    def within(x, bound, extra, what):
        excess = np.abs(x) - (bound * (1 + REL_TOL) + extra)
        if (excess > 0).any():
            k, j = np.unravel_index(int(np.argmax(excess)), excess.shape)
            raise AssertionError(f"{what}: cycle {k} joint {lim.joint_names[j]} |{x[k, j]:.9g}| > {bound[j]:.9g}")

    lo_bad = P < lim.lower - 1e-12
    hi_bad = P > lim.upper + 1e-12
    assert not lo_bad.any() and not hi_bad.any(), "position outside [lower, upper]"
    within(V, vmax, 1e-12, "reported velocity")
    within(A, amax, 1e-12, "reported acceleration")
    within(np.diff(P, axis=0) / dt, vmax, fp / dt, "finite-difference velocity")
    within(np.diff(P, 2, axis=0) / dt ** 2, amax, 4 * fp / dt ** 2, "finite-difference acceleration")
    within(np.diff(P, 3, axis=0) / dt ** 3, jmax, 8 * fp / dt ** 3, "finite-difference jerk")
    within(np.diff(V, axis=0) / dt, amax, 1e-9, "velocity step / dt")
    within(np.diff(A, axis=0) / dt, jmax, 1e-9, "acceleration step / dt")


def _traj(positions, fps: float, start_ns: int, names=None) -> TargetTrajectory:
    return TargetTrajectory(positions=positions, fps=fps, start_time_ns=start_ns, input_capture_time_ns=start_ns,
                            joint_names=names)


def _run(sm: JointSmoother, targets: dict[int, object], cycles: int, t0: int = 0) -> list:
    step = int(round(sm.dt * 1e9))
    return [sm.update(targets.get(k), t0 + k * step) for k in range(cycles)]


# ----------------------------------------------------------------------------- brake math


def _velocity_safe_states(draw_or_rng, n):
    rng = draw_or_rng
    amax = rng.uniform(0.1, 10, n)
    jmax = amax * rng.uniform(2, 40, n)
    vmax = rng.uniform(0.1, 5, n)
    a = rng.uniform(-1, 1, n) * amax
    v = rng.uniform(-1, 1, n) * vmax
    # keep |v + a|a|/2J| <= vmax (the smoother's invariant), as the smoother guarantees
    v = np.clip(v, -vmax - np.minimum(a, 0) * np.abs(a) / (2 * jmax), vmax - np.maximum(a, 0) * np.abs(a) / (2 * jmax))
    p = rng.uniform(-1, 1, n)
    return p, v, a, vmax, amax, jmax


@pytest.mark.parametrize("seed", [0, 1])
def test_brake_matches_ruckig_velocity_interface(seed):
    """The closed-form brake is the same time-optimal profile Ruckig computes (cross-check)."""
    from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

    n = 64
    p, v, a, vmax, amax, jmax = _velocity_safe_states(np.random.default_rng(seed), n)
    otg = Ruckig(n, 0.001)
    inp = InputParameter(n)
    inp.control_interface = ControlInterface.Velocity
    inp.synchronization = Synchronization.No
    inp.current_position, inp.current_velocity, inp.current_acceleration = p.tolist(), v.tolist(), a.tolist()
    inp.target_velocity, inp.target_acceleration = [0.0] * n, [0.0] * n
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = (vmax * 2).tolist(), amax.tolist(), jmax.tolist()
    traj = Trajectory(n)
    assert otg.calculate(inp, traj) in (Result.Working, Result.Finished)
    np.testing.assert_allclose(brake_duration(v, a, amax, jmax), traj.independent_min_durations, atol=1e-9)
    for t in np.linspace(0, traj.duration * 1.2, 50):
        ours = brake_at(p, v, a, amax, jmax, t)
        theirs = traj.at_time(t)[:3]
        for x, y in zip(ours, theirs):
            np.testing.assert_allclose(x, y, atol=1e-9)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_brake_extent_bounds_the_whole_brake(seed):
    p, v, a, vmax, amax, jmax = _velocity_safe_states(np.random.default_rng(seed), 32)
    lo, hi = brake_extent(p, v, a, amax, jmax)
    ts = np.linspace(0.0, float(brake_duration(v, a, amax, jmax).max()), 2001)
    path = np.array([brake_at(p, v, a, amax, jmax, t)[0] for t in ts])
    assert (path.min(0) >= lo - 1e-12).all() and (path.max(0) <= hi + 1e-12).all()
    # and it is tight (not a loose bound): dense sampling gets close to it
    assert np.abs(path.min(0) - lo).max() < 1e-3 and np.abs(path.max(0) - hi).max() < 1e-3


# ----------------------------------------------------------------------------- limits


def test_limits_validation_names_joint_and_key():
    with pytest.raises(LimitsError, match="max_velocity.*'j1'"):
        JointLimits(("j0", "j1"), [-1, -1], [1, 1], [1.0, 0.0], [1, 1], [1, 1])
    with pytest.raises(LimitsError, match="lower/upper.*'j0'"):
        JointLimits(("j0",), [1.0], [-1.0], [1.0], [1.0], [1.0])
    with pytest.raises(LimitsError, match="max_jerk.*2 values"):
        JointLimits(("j0", "j1"), [-1, -1], [1, 1], [1, 1], [1, 1], [1.0])
    with pytest.raises(LimitsError, match="duplicate"):
        JointLimits(("j0", "j0"), [-1, -1], [1, 1], [1, 1], [1, 1], [1, 1])


def test_limits_from_robot_options():
    robot = types.SimpleNamespace(name="tiago_dual", joint_names=("a", "b"), lower=np.array([-1.0, 0.0]),
                                  upper=np.array([1.0, 0.35]), velocity=np.array([2.0, 0.07]))
    lim = JointLimits.from_robot(robot)
    np.testing.assert_allclose(lim.max_acceleration, [4.0, 0.14])  # velocity / 0.5 s
    np.testing.assert_allclose(lim.max_jerk, [40.0, 1.4])          # acceleration / 0.1 s
    lim = JointLimits.from_robot(robot, {"velocity_scale": 0.5, "max_acceleration": {"b": 0.1}, "max_jerk": 9.0})
    np.testing.assert_allclose(lim.max_velocity, [1.0, 0.035])
    np.testing.assert_allclose(lim.max_acceleration, [2.0, 0.1])
    np.testing.assert_allclose(lim.max_jerk, [9.0, 9.0])
    with pytest.raises(LimitsError, match=r"limits.max_acceleration.nope"):
        JointLimits.from_robot(robot, {"max_acceleration": {"nope": 1.0}})
    with pytest.raises(LimitsError, match=r"limits.max_jerk"):
        JointLimits.from_robot(robot, {"max_jerk": -1})
    with pytest.raises(LimitsError, match=r"limits.typo"):
        JointLimits.from_robot(robot, {"typo": 1})


def test_real_robot_limits(limits):
    assert limits.num_joints in (17, 20)
    assert (limits.lower < limits.upper).all() and (limits.max_velocity > 0).all()


# ----------------------------------------------------------------------------- property test


EVENTS = ("silence", "jump", "far", "nan", "inf", "bad_shape", "flip", "burst", "smooth")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(data=st.data())
def test_adversarial_targets_never_violate_limits(limits, data):
    """Random jumps, NaN/Inf, far outside limits, per-cycle flips, bursts and silences."""
    dt = data.draw(st.sampled_from([0.001, 0.005, 0.01]), label="dt")
    seed = data.draw(st.integers(0, 2**32 - 1), label="seed")
    script = data.draw(st.lists(st.tuples(st.sampled_from(EVENTS), st.integers(5, 60)), min_size=3, max_size=8),
                       label="script")
    rng = np.random.default_rng(seed)
    n = limits.num_joints
    lo, hi = limits.lower, limits.upper
    span = hi - lo
    cfg = SmootherConfig(stale_after_s=0.05, latency_s=float(rng.uniform(0, 0.1)))
    sm = JointSmoother(limits, dt, cfg, initial_positions=rng.uniform(lo, hi))
    p0 = sm.state[0]
    step = int(round(dt * 1e9))
    cmds, k = [], 0
    flip = [rng.uniform(lo - span, lo), rng.uniform(hi, hi + span)]
    for event, length in script:
        for i in range(length):
            now = k * step
            target = None
            if event == "jump" and i % 3 == 0:
                target = _traj(rng.uniform(lo, hi, (int(rng.integers(1, 46)), n)), 30.0, now)
            elif event == "far" and i % 4 == 0:
                target = _traj(rng.uniform(lo - 10 * span, hi + 10 * span, (45, n)), 30.0, now)
            elif event == "nan":
                bad = rng.uniform(lo, hi, (45, n))
                bad[rng.integers(0, 45), rng.integers(0, n)] = np.nan
                target = _traj(bad, 30.0, now)
            elif event == "inf":
                target = _traj(np.full((45, n), np.inf), 30.0, now)
            elif event == "bad_shape":
                target = _traj(rng.uniform(lo.min(), hi.max(), (45, n + 1)), 30.0, now)
            elif event == "flip":
                target = _traj(flip[k % 2][None, :], 30.0, now)
            elif event == "burst":
                target = _traj(rng.uniform(lo - span, hi + span, (45, n)), float(rng.uniform(1, 240)), now)
            elif event == "smooth" and i % 6 == 0:
                t = (now / 1e9 + np.arange(45) / 30.0)[:, None]
                target = _traj((lo + hi) / 2 + span * 0.45 * np.sin(2 * np.pi * 0.7 * t + np.arange(n)), 30.0, now)
            cmds.append(sm.update(target, now))
            k += 1
    check_commands(p0, cmds, limits, dt)
    c = sm.counters
    assert c["residual_clamps"] == 0
    if any(e in ("nan", "inf", "bad_shape") for e, _ in script):
        assert c["targets_rejected"] > 0


# ----------------------------------------------------------------------------- stale stop


def _feasible_sine(lim: JointLimits, f: float = 0.5, share: float = 0.4):
    """A per-joint sine using ``share`` of every limit: trackable, moving at a fair speed."""
    w = 2 * np.pi * f
    mid = (lim.lower + lim.upper) / 2
    amp = np.minimum.reduce([(lim.upper - lim.lower) * 0.3, share * lim.max_velocity / w,
                             share * lim.max_acceleration / w ** 2, share * lim.max_jerk / w ** 3])
    phase = np.arange(lim.num_joints)
    return (lambda t: mid + amp * np.sin(w * np.asarray(t, dtype=float)[..., None] + phase)), amp


def _moving_targets(lim: JointLimits, dt: float, until_s: float, every: int = 6, t0: int = 0) -> dict[int, object]:
    ref, _ = _feasible_sine(lim)
    step = int(round(dt * 1e9))
    out = {}
    for k in range(0, int(until_s / dt), every):
        now = t0 + k * step
        out[k] = _traj(ref(now / 1e9 + np.arange(45) / 30.0), 30.0, now)
    return out


def test_stale_targets_stop_within_limits_hold_and_resume_smoothly(limits):
    dt = 0.005
    cfg = SmootherConfig(stale_after_s=0.1)
    sm = JointSmoother(limits, dt, cfg, initial_positions=(limits.lower + limits.upper) / 2)
    p0 = sm.state[0]
    targets = _moving_targets(limits, dt, until_s=1.0)             # data for 1 s ...
    last_rx = max(targets)
    resume = int(3.0 / dt)                                          # ... silence until 3 s ...
    later = _moving_targets(limits, dt, until_s=1.0, t0=resume * int(dt * 1e9))
    targets.update({resume + k: v for k, v in later.items()})       # ... then data again
    cmds = _run(sm, targets, int(4.0 / dt))
    check_commands(p0, cmds, limits, dt)
    modes = [c.mode for c in cmds]
    stale_k = last_rx + int(round(cfg.stale_after_s / dt)) + 1
    assert all(m == TRACKING for m in modes[1:stale_k])
    assert modes[stale_k] == STOPPING and cmds[stale_k].stopping
    # moving when the data stopped, so the stop takes a while, then holds still, exactly
    speed_at_stop = np.abs(cmds[stale_k - 1].velocities / limits.max_velocity).max()
    assert speed_at_stop > 0.1
    hold = [k for k in range(stale_k, resume) if modes[k] == HOLDING]
    assert hold, "never came to a stop"
    assert hold[0] * dt < stale_k * dt + 2.0
    for k in hold:
        assert modes[k] == HOLDING and cmds[k].stopping
        np.testing.assert_array_equal(cmds[k].positions, cmds[hold[0]].positions)
        assert not cmds[k].velocities.any() and not cmds[k].accelerations.any()
    assert set(modes[hold[0]:resume]) == {HOLDING}
    assert modes[resume] == TRACKING and not cmds[resume].stopping and cmds[resume].new_target
    c = sm.counters
    assert c["stale_stops"] == 1 and c["resumes"] == 1
    # resumed tracking converges back onto the moving target
    ref, amp = _feasible_sine(limits)
    err = (cmds[-1].positions - ref((len(cmds) - 1) * dt)) / amp
    assert np.abs(err).max() < 0.05


def test_idle_until_first_target_and_stop_when_targets_are_only_old():
    lim = _toy_limits()
    sm = JointSmoother(lim, 0.01, SmootherConfig(stale_after_s=0.05))
    first = sm.update(None, 0)
    assert first.mode == "idle" and first.stopping and not first.velocities.any()
    cmds = _run(sm, {1: _traj(np.full((1, 3), 0.5), 30.0, 0)}, 40)
    assert cmds[1].mode == TRACKING and cmds[6].mode == TRACKING  # within stale_after of receipt
    assert cmds[7].mode in (STOPPING, HOLDING)


def test_wall_clock_stepping_back_does_not_keep_a_dead_stream_alive():
    lim = _toy_limits()
    dt = 0.01
    sm = JointSmoother(lim, dt, SmootherConfig(stale_after_s=0.05))
    t0 = 10_000_000_000
    cmds = [sm.update(_traj(np.full((1, 3), 0.5), 30.0, t0), t0)]
    # the clock jumps back 5 s and stays there: by cycles the data is stale after 50 ms
    cmds += [sm.update(None, t0 - 5_000_000_000 + k * 10_000_000) for k in range(1, 20)]
    assert [c.mode for c in cmds[:6]] == [TRACKING] * 6
    assert cmds[6].mode in (STOPPING, HOLDING) and sm.counters["stale_stops"] == 1


# ----------------------------------------------------------------------------- rejection


def test_bad_targets_are_rejected_counted_and_last_good_one_kept():
    lim = _toy_limits()
    dt = 0.01
    good = {0: _traj(np.linspace([0.0] * 3, [0.6, -0.6, 0.3], 10), 30.0, 0)}
    bad = [
        ("nonfinite", _traj(np.full((10, 3), np.nan), 30.0, 0)),
        ("nonfinite", _traj(np.full((10, 3), np.inf), 30.0, 0)),
        ("shape", _traj(np.zeros((10, 4)), 30.0, 0)),
        ("shape", _traj(np.zeros((0, 3)), 30.0, 0)),
        ("shape", _traj("garbage", 30.0, 0)),
        ("joint_names", _traj(np.zeros((10, 3)), 30.0, 0, names=["j0", "j1", "x"])),
        ("fps", _traj(np.zeros((10, 3)), 0.0, 0)),
        ("fps", _traj(np.zeros((10, 3)), float("nan"), 0)),
        ("start_time", _traj(np.zeros((10, 3)), 30.0, -5)),
        ("type", object()),
    ]
    reference = _run(JointSmoother(lim, dt), good, 30)
    sm = JointSmoother(lim, dt)
    targets = dict(good)
    targets.update({k + 1: t for k, (_, t) in enumerate(bad)})
    got = _run(sm, targets, 30)
    for a, b in zip(reference, got):  # bad targets change nothing at all
        np.testing.assert_array_equal(a.positions, b.positions)
    c = sm.counters
    assert c["targets_rejected"] == len(bad) and c["targets_accepted"] == 1
    for reason in {r for r, _ in bad}:
        assert c[f"rejected.{reason}"] == sum(r == reason for r, _ in bad)


def test_out_of_order_target_rejected():
    lim = _toy_limits()
    sm = JointSmoother(lim, 0.01)
    assert sm.offer(_traj(np.zeros((5, 3)), 30.0, 1_000_000), 0)
    assert not sm.offer(_traj(np.ones((5, 3)), 30.0, 500_000), 0)
    assert sm.counters["rejected.out_of_order"] == 1


def test_future_start_time_rejected_and_cannot_poison_order():
    """A target starting a day ahead (bad clock, attacker) is refused; honest targets keep flowing."""
    lim = _toy_limits()
    sm = JointSmoother(lim, 0.01)
    now = 10 * 86_400 * 10**9
    assert not sm.offer(_traj(np.ones((5, 3)), 30.0, now + 86_400 * 10**9), now)
    assert sm.counters["rejected.future"] == 1
    assert "ms from now" in str(sm.last_rejection)
    assert sm.offer(_traj(np.zeros((5, 3)), 30.0, now + 33_000_000), now)  # one frame ahead: fine
    assert sm.offer(_traj(np.zeros((5, 3)), 30.0, now + 66_000_000), now + 33_000_000)


def test_joint_names_in_another_order_are_remapped():
    lim = _toy_limits()
    pos = np.linspace([0.0, 0.0, 0.0], [0.5, -0.4, 0.2], 20)
    a = _run(JointSmoother(lim, 0.01), {0: _traj(pos, 30.0, 0, names=["j0", "j1", "j2"])}, 50)
    perm = [2, 0, 1]
    b = _run(JointSmoother(lim, 0.01), {0: _traj(pos[:, perm], 30.0, 0, names=["j2", "j0", "j1"])}, 50)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.positions, y.positions)


def test_accepts_protocol_joint_target():
    from protocol.messages import JointTarget

    lim = _toy_limits()
    msg = JointTarget(robot="toy", scene="s0", person="p1", joint_names=["j0", "j1", "j2"], fps=30.0,
                      positions=np.full((5, 3), 0.25, np.float32), start_time_ns=0, input_capture_time_ns=123)
    cmds = _run(JointSmoother(lim, 0.01), {0: msg}, 100)
    assert cmds[0].input_capture_time_ns == 123 and cmds[0].new_target and not cmds[1].new_target
    np.testing.assert_allclose(cmds[-1].positions, 0.25, atol=1e-6)


# ----------------------------------------------------------------------------- behaviour


def test_deterministic():
    lim = _toy_limits()
    rng = np.random.default_rng(3)
    targets = {k: _traj(rng.uniform(-2, 2, (30, 3)), 30.0, k * 10_000_000) for k in range(0, 200, 7)}
    a = _run(JointSmoother(lim, 0.01), targets, 200)
    b = _run(JointSmoother(lim, 0.01), targets, 200)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.positions, y.positions)
        np.testing.assert_array_equal(x.accelerations, y.accelerations)


def test_tracks_a_feasible_moving_target_closely(limits):
    """Within the limits (40% of velocity/acceleration/jerk), tracking error stays small."""
    dt = 0.005
    ref, amp = _feasible_sine(limits)
    sm = JointSmoother(limits, dt, initial_positions=ref(0.0))
    step = int(dt * 1e9)
    targets = {k: _traj(ref(k * dt + np.arange(45) / 30.0), 30.0, k * step) for k in range(0, int(6 / dt), 7)}
    cmds = _run(sm, targets, int(6 / dt))
    err = np.array([(c.positions - ref(k * dt)) / amp for k, c in enumerate(cmds)])[int(1 / dt):]
    assert np.sqrt((err ** 2).mean()) < 0.05
    assert sm.counters["interventions"] == 0


def test_latency_leads_the_target():
    lim = _toy_limits(1)
    dt = 0.005
    ramp = np.linspace(0.0, 0.5, 31)[:, None]  # 0.5 rad/s for 1 s
    plain = _run(JointSmoother(lim, dt), {0: _traj(ramp, 30.0, 0)}, 120)
    ahead = _run(JointSmoother(lim, dt, SmootherConfig(latency_s=0.1)), {0: _traj(ramp, 30.0, 0)}, 120)
    assert ahead[100].positions[0] > plain[100].positions[0] + 0.04


def test_targets_beyond_limits_are_clamped_with_margin():
    lim = _toy_limits(2)
    sm = JointSmoother(lim, 0.01, SmootherConfig(position_margin=0.05, max_margin=1.0))
    cmds = _run(sm, {k: _traj(np.array([[5.0, -5.0]]), 30.0, k * 10_000_000) for k in range(0, 300, 10)}, 300)
    np.testing.assert_allclose(cmds[-1].positions, [0.9, -0.9], atol=1e-9)  # 1 - 0.05 * 2
    assert sm.counters["target_clamped_cycles"] == 300


# ----------------------------------------------------------------------------- safety filter


def test_filter_engages_with_the_real_planner_and_limits_hold(limits):
    """A fast noisy stream past the limits with jumps makes Ruckig's step unsafe at times:
    the filter must replace those steps (counted) and every command still holds."""
    rng = np.random.default_rng(5)
    dt, n = 0.001, limits.num_joints
    mid, half = (limits.lower + limits.upper) / 2, (limits.upper - limits.lower) / 2
    sm = JointSmoother(limits, dt)
    p0 = sm.state[0]
    targets, jump = {}, np.zeros(n)
    for k in range(0, 1500, 33):
        if k % 1000 == 0:
            jump = rng.uniform(-1, 1, n) * half
        t = (k * dt + np.arange(45) / 30.0)[:, None]
        pos = mid + jump + 1.1 * half * np.sin(2 * np.pi * 0.4 * t + np.arange(n)) + rng.normal(0, 0.01, (45, n))
        targets[k] = _traj(pos, 30.0, k * 1_000_000)
    cmds = _run(sm, targets, 1500)
    check_commands(p0, cmds, limits, dt)
    assert sm.counters["interventions"] > 0 and sm.counters["residual_clamps"] == 0


class _RoguePlanner:
    """Stands in for Ruckig and proposes steps that break the limits (fault injection)."""

    def __init__(self, n: int, mode: str) -> None:
        self.mode = mode
        self.out = types.SimpleNamespace(new_position=[0.0] * n, new_velocity=[0.0] * n, new_acceleration=[0.0] * n,
                                         trajectory=types.SimpleNamespace(independent_min_durations=[0.0] * n))

    def update(self, inp, out):
        from ruckig import Result

        if self.mode == "raise":
            raise RuntimeError("planner crashed")
        if self.mode == "error":
            return Result.Error
        n = len(inp.current_position)
        # relative coordinates: jump 3 rad past the target, at full speed, instantly
        self.out.new_position = [c + 3.0 for c in inp.current_position]
        self.out.new_velocity = list(inp.max_velocity)
        self.out.new_acceleration = list(inp.max_acceleration)
        return Result.Working


@pytest.mark.parametrize("mode", ["jump", "error", "raise"])
def test_safety_filter_overrides_a_faulty_planner(mode):
    lim = _toy_limits()
    dt = 0.01
    sm = JointSmoother(lim, dt)
    p0 = sm.state[0]
    # first move at speed with the real planner, then the planner goes rogue
    targets = {k: _traj(np.array([[0.9, -0.9, 0.5]]), 30.0, k * 10_000_000) for k in range(0, 200, 5)}
    cmds = _run(sm, {k: t for k, t in targets.items() if k < 30}, 30)
    assert np.abs(cmds[-1].velocities).max() > 0.3
    rogue = _RoguePlanner(lim.num_joints, mode)
    sm._otg, sm._out = rogue, rogue.out
    cmds += [sm.update(targets.get(k), k * 10_000_000) for k in range(30, 200)]
    check_commands(p0, cmds, lim, dt)
    c = sm.counters
    assert c["interventions"] == 170 and c["intervention_dofs"] == 170 * 3
    if mode != "jump":
        assert c["ruckig_errors"] == 170
    # braking every cycle brings it to rest inside the limits
    assert np.abs(cmds[-1].velocities).max() < 1e-9


# ----------------------------------------------------------------------------- feedback


def test_reset_to_a_measured_pose_keeps_it_even_inside_the_margin():
    lim = _toy_limits(2)
    sm = JointSmoother(lim, 0.01, SmootherConfig(position_margin=0.1))
    sm.reset([0.99, -0.5])  # inside the 10 % target margin, but where the robot is
    np.testing.assert_array_equal(sm.state[0], [0.99, -0.5])  # no jump to the margin
    sm.reset([1.5, -0.5])  # outside the hard limit: clipped there only
    np.testing.assert_array_equal(sm.state[0], [1.0, -0.5])
    sm.reset(None)
    np.testing.assert_array_equal(sm.state[0], [0.0, 0.0])


def test_tracking_error_watchdog_brakes_holds_reports_and_recovers():
    lim = _toy_limits(2)
    dt = 0.01
    sm = JointSmoother(lim, dt, SmootherConfig(tracking_error_bound=0.1, tracking_error_after_s=0.05),
                       tracking_bounds={"j1": 0.5})
    goal = np.tile([0.8, 0.0], (60, 1))
    t = 0
    cmds = []
    for k in range(40):  # track towards the goal with a robot that follows exactly
        t += int(dt * 1e9)
        c = sm.update(TargetTrajectory(goal, 30.0, t, t) if k % 3 == 0 else None, t)
        sm.observe(c.positions, c.positions, t)
        cmds.append(c)
    assert c.mode == TRACKING and not c.fault
    stuck = c.positions.copy()  # the robot stops moving (blocked): measured stays here
    # j1's error would need 0.5 (its own bound); j0 drifts past 0.1 and stays there
    for k in range(200):
        t += int(dt * 1e9)
        c = sm.update(TargetTrajectory(goal, 30.0, t, t) if k % 3 == 0 else None, t)
        err = sm.observe(stuck, c.positions, t)
        cmds.append(c)
        if c.mode == HOLDING:
            break
    assert sm.counters["tracking_faults"] == 1 and set(sm.last_fault) == {"j0"}
    assert c.fault and c.stopping and c.mode == HOLDING  # braked to a stop and holds, targets or not
    assert err[0] > 0.1
    check_commands(np.zeros(2), cmds, lim, dt)  # the brake stayed inside every limit
    held = c.positions.copy()
    for k in range(5):  # still blocked: still holding, still faulted
        t += int(dt * 1e9)
        c = sm.update(TargetTrajectory(goal, 30.0, t, t), t)
        sm.observe(stuck, c.positions, t)
    np.testing.assert_array_equal(c.positions, held)
    assert c.fault
    # the robot catches up with the held command: the fault clears, tracking resumes
    t += int(dt * 1e9)
    sm.observe(held, held, t)
    assert not sm.fault and sm.counters["tracking_recoveries"] == 1
    c = sm.update(TargetTrajectory(goal, 30.0, t, t), t)
    assert c.mode == TRACKING and not c.fault
