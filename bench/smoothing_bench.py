"""Cost of one smoother control cycle per robot, against baselines measured in the same run.

Rows per robot (TIAGo++ 17 joints, JVRC-1 20 joints), all fed the same stream: 30 Hz
trajectories (45 frames) of a per-joint sine reaching past the joint limits with noise and a
random jump every 2 s, stepped at ``--rate`` Hz:

* ``JointSmoother``: the full cycle (validation, sampling, shaping, Ruckig in the target's
  frame, verified brake filter, stale watchdog);
* ``ruckig step only``: a bare ``Ruckig.update`` towards the clamped sampled target (no
  shaping, no safety filter): what the safety layers cost on top of Ruckig;
* ``linear interp + clip`` baseline: linear interpolation of the trajectory clipped to the
  position limits (no velocity/acceleration/jerk limits at all).

Per-cycle wall time (µs) p50 / p90 / p99 / max over ``--seconds`` of simulated time, ratio of
p50 against the baseline, and the share of a control period the p99 uses. One thread. On a
shared, oversubscribed machine the p99 of the longer rows includes OS preemption (a cycle
that straddles a descheduling); the p50/p90 are the cost of the code.

    python bench/smoothing_bench.py [--rate 1000] [--seconds 10] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

log = logging.getLogger("bench.smoothing")


def make_stream(lim: Any, rate: float, seconds: float, seed: int = 0) -> dict[int, Any]:
    """cycle index -> TargetTrajectory arriving in that cycle (30 Hz)."""
    from echo_model.robots.smoothing import TargetTrajectory

    rng = np.random.default_rng(seed)
    n = lim.num_joints
    mid, half = (lim.lower + lim.upper) / 2, (lim.upper - lim.lower) / 2
    step_ns = int(round(1e9 / rate))
    every = max(1, int(round(rate / 30)))
    out = {}
    jump = np.zeros(n)
    for k in range(0, int(seconds * rate), every):
        now = k * step_ns
        if k % int(2 * rate) == 0:
            jump = rng.uniform(-1, 1, n) * half
        t = (now / 1e9 + np.arange(45) / 30.0)[:, None]
        pos = mid + jump + 1.1 * half * np.sin(2 * np.pi * 0.4 * t + np.arange(n)) + rng.normal(0, 0.01, (45, n))
        out[k] = TargetTrajectory(pos, 30.0, now, now)
    return out


def time_cycles(step: Callable[[Any, int], Any], stream: dict[int, Any], cycles: int, rate: float) -> np.ndarray:
    step_ns = int(round(1e9 / rate))
    times = np.empty(cycles)
    for k in range(cycles):
        tgt = stream.get(k)
        t0 = time.perf_counter()
        step(tgt, k * step_ns)
        times[k] = time.perf_counter() - t0
    return times * 1e6


def linear_baseline(lim: Any) -> Callable[[Any, int], Any]:
    state = {"tgt": None}

    def step(tgt: Any, now: int) -> np.ndarray:
        if tgt is not None:
            state["tgt"] = tgt
        t = state["tgt"]
        if t is None:
            return lim.lower.copy()
        pos = np.asarray(t.positions)
        u = min(max((now - t.start_time_ns) * 1e-9 * t.fps, 0.0), pos.shape[0] - 1.0)
        i = min(int(u), pos.shape[0] - 2)
        f = u - i
        return np.clip(pos[i] + f * (pos[i + 1] - pos[i]), lim.lower, lim.upper)

    return step


def ruckig_only(lim: Any, dt: float) -> Callable[[Any, int], Any]:
    from ruckig import InputParameter, OutputParameter, Ruckig, Synchronization

    n = lim.num_joints
    otg, inp, out = Ruckig(n, dt), InputParameter(n), OutputParameter(n)
    inp.synchronization = Synchronization.No
    inp.max_velocity, inp.max_acceleration = lim.max_velocity.tolist(), lim.max_acceleration.tolist()
    inp.max_jerk = lim.max_jerk.tolist()
    inp.current_position = np.clip(np.zeros(n), lim.lower, lim.upper).tolist()
    inp.current_velocity = inp.current_acceleration = [0.0] * n
    inp.target_velocity = inp.target_acceleration = [0.0] * n
    interp = linear_baseline(lim)

    def step(tgt: Any, now: int) -> Any:
        inp.target_position = interp(tgt, now).tolist()
        otg.update(inp, out)
        out.pass_to_input(inp)
        return out.new_position

    return step


def _step(subject: Any) -> Callable[[Any, int], Any]:
    return subject.update if hasattr(subject, "update") else subject


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rate", type=float, default=1000.0, help="control rate (Hz)")
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated time per row")
    ap.add_argument("--robots", nargs="+", default=["tiago_dual", "jvrc1"])
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    from echo_model.robots.registry import get_robot
    from echo_model.robots.smoothing import JointLimits, JointSmoother

    dt = 1.0 / args.rate
    cycles = int(args.seconds * args.rate)
    rows = []
    for name in args.robots:
        try:
            lim = JointLimits.from_robot(get_robot(name))
        except FileNotFoundError as exc:
            print(f"skip {name}: {exc}")
            continue
        stream = make_stream(lim, args.rate, args.seconds)
        candidates = [
            ("linear interp + clip (baseline)", lambda: linear_baseline(lim)),
            ("ruckig step only", lambda: ruckig_only(lim, dt)),
            ("JointSmoother", lambda: JointSmoother(lim, dt)),
        ]
        base_p50 = None
        for label, make in candidates:
            time_cycles(_step(make()), stream, min(cycles, 500), args.rate)  # warm-up (caches, allocator)
            subject = make()  # a fresh one for the timed run
            us = time_cycles(_step(subject), stream, cycles, args.rate)
            p50, p90, p99, mx = (float(x) for x in np.percentile(us, [50, 90, 99, 100]))
            base_p50 = p50 if base_p50 is None else base_p50
            row = {"robot": name, "joints": lim.num_joints, "variant": label, "rate_hz": args.rate, "cycles": cycles,
                   "p50_us": p50, "p90_us": p90, "p99_us": p99, "max_us": mx, "p50_vs_baseline": p50 / base_p50,
                   "p99_share_of_period": p99 * 1e-6 / dt}
            if isinstance(subject, JointSmoother):
                row["counters"] = {k: v for k, v in subject.counters.items() if v}
            rows.append(row)

    print(f"\nsmoothing cycle cost at {args.rate:.0f} Hz ({args.seconds:.0f} s simulated per row, one thread, "
          f"{platform.processor() or platform.machine()})")
    print(f"{'robot':<11} {'J':>3} {'variant':<32} {'p50 µs':>8} {'p90 µs':>8} {'p99 µs':>8} {'max µs':>8} "
          f"{'x base':>7} {'p99/period':>10}")
    for r in rows:
        print(f"{r['robot']:<11} {r['joints']:>3} {r['variant']:<32} {r['p50_us']:>8.1f} {r['p90_us']:>8.1f} "
              f"{r['p99_us']:>8.1f} {r['max_us']:>8.1f} {r['p50_vs_baseline']:>7.1f} {r['p99_share_of_period']:>10.1%}")
    for r in rows:
        if "counters" in r:
            print(f"{r['robot']}: smoother counters {r['counters']}")
    if args.json:
        args.json.write_text(json.dumps({"bench": "smoothing", "rows": rows, "python": platform.python_version()},
                                        indent=2))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
