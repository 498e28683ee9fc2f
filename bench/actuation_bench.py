"""Cost of closing the actuation loop: one simulated control cycle, one ROS 2 bridge encode.

Sim rows per robot (TIAGo++ and JVRC-1 from their URDFs, :mod:`echo_model.robots.mujoco_model`):
one control cycle at ``--rate`` Hz = apply a command + the cycle's physics steps + read the
state + encode the ``JointState``; the ``JointState encode`` row is the wire part alone (the
baseline the ratio is against) and ``physics only`` the MuJoCo steps alone. The share of the
control period the p99 uses says how much room the real-time loop has.

Bridge rows (TIAGo++ joint groups, :mod:`services.ros2.wire`): one ``JointCommand`` turned into
the 4 per-controller ``JointTrajectory`` CDR payloads with their attachments (what ``run ros2``
does per forwarded command), the ``Float64MultiArray`` variant, and a ``/joint_states`` CDR
decode; baseline: protobuf encode of the same ``JointCommand`` (what the smoother pays anyway).

    python bench/actuation_bench.py [--rate 200] [--cycles 2000] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import time
from pathlib import Path
from typing import Callable

import numpy as np


def percentiles(fn: Callable[[int], None], n: int, warmup: int = 50) -> dict[str, float]:
    for k in range(warmup):
        fn(k)
    us = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        fn(k)
        us[k] = (time.perf_counter() - t0) * 1e6
    p50, p90, p99, mx = (float(x) for x in np.percentile(us, [50, 90, 99, 100]))
    return {"p50_us": p50, "p90_us": p90, "p99_us": p99, "max_us": mx}


def sim_rows(robot_name: str, rate: float, cycles: int) -> list[dict]:
    from echo_model.robots.mujoco_model import SimOptions, SimRobot
    from echo_model.robots.registry import get_robot
    from protocol.codec import encode
    from protocol.messages import JointState

    robot = get_robot(robot_name)
    period = 1.0 / rate
    substeps = max(1, int(np.ceil(period / 0.002 - 1e-9)))
    t0 = time.perf_counter()
    sim = SimRobot(robot, SimOptions(timestep_s=period / substeps))
    build_s = time.perf_counter() - t0
    names = list(robot.joint_names)
    mid, half = (robot.lower + robot.upper) / 2, (robot.upper - robot.lower) / 4

    def command(k: int) -> tuple[np.ndarray, np.ndarray]:
        w = 2 * np.pi * 0.5
        return mid + half * np.sin(w * k * period), half * w * np.cos(w * k * period)

    def state_msg(k: int) -> bytes:
        return encode(JointState(robot=robot_name, joint_names=names, positions=sim.positions().astype(np.float32),
                                 stamp_ns=time.time_ns(), seq=k, velocities=sim.velocities().astype(np.float32),
                                 efforts=sim.efforts().astype(np.float32), source="sim", command_seq=k))

    def cycle(k: int) -> None:
        p, v = command(k)
        sim.command(p, v)
        sim.step(substeps)
        state_msg(k)

    rows = []
    base = percentiles(state_msg, cycles)
    for label, fn in [("JointState encode (baseline)", state_msg), ("physics only", lambda k: sim.step(substeps)),
                      ("sim cycle", cycle)]:
        r = base if fn is state_msg else percentiles(fn, cycles)
        rows.append({"part": "sim", "robot": robot_name, "joints": len(names), "dof": int(sim.model.nv),
                     "variant": label, "substeps": substeps, "rate_hz": rate, "build_s": build_s, **r,
                     "p50_vs_baseline": r["p50_us"] / base["p50_us"], "p99_share_of_period": r["p99_us"] * 1e-6 / period})
    return rows


def bridge_rows(cycles: int, distro: str) -> list[dict]:
    from echo_model.robots.registry import default_registry
    from protocol.codec import encode
    from protocol.messages import JointCommand
    from services.ros2 import wire

    rc = default_registry().config("tiago_dual")
    groups = rc.joint_groups()
    names = list(rc.joints)
    index = {j: i for i, j in enumerate(names)}
    rng = np.random.default_rng(0)
    pos = rng.uniform(-1, 1, len(names)).astype(np.float32)
    cmd = JointCommand("tiago_dual", names, pos, pos * 0.1, pos * 0, time.time_ns(), time.time_ns(), 1)
    ents = {c: wire.Entity(0, "0" * 32, 0, i, "MP", "bench", topic=f"/{c}/joint_trajectory",
                           ros_type=wire.JOINT_TRAJECTORY, distro=distro) for i, c in enumerate(groups, 1)}
    gids = {c: e.gid for c, e in ents.items()}

    def trajectories(k: int) -> None:
        now = time.time_ns()
        for c, joints in groups.items():
            cols = [index[j] for j in joints]
            wire.joint_trajectory_cdr(distro, list(joints), cmd.positions[cols], cmd.velocities[cols], now, 0.05)
            wire.attachment(k, now, gids[c])

    def forward(k: int) -> None:
        now = time.time_ns()
        for c, joints in groups.items():
            wire.float64_multi_array_cdr(distro, cmd.positions[[index[j] for j in joints]])
            wire.attachment(k, now, gids[c])

    js = wire.joint_state_cdr(distro, ["wheel_left_joint", "wheel_right_joint", *names], np.zeros(len(names) + 2),
                              np.zeros(len(names) + 2), np.zeros(len(names) + 2), time.time_ns())
    base = percentiles(lambda k: encode(cmd), cycles)
    rows = []
    for label, fn in [("JointCommand protobuf encode (baseline)", None),
                      (f"{len(groups)} x JointTrajectory CDR + attachment", trajectories),
                      (f"{len(groups)} x Float64MultiArray CDR + attachment", forward),
                      ("/joint_states CDR decode", lambda k: wire.decode(distro, wire.JOINT_STATE, js))]:
        r = base if fn is None else percentiles(fn, cycles)
        rows.append({"part": "bridge", "robot": "tiago_dual", "joints": len(names), "variant": label,
                     "distro": distro, **r, "p50_vs_baseline": r["p50_us"] / base["p50_us"]})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rate", type=float, default=200.0, help="control rate of the sim (Hz)")
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--robots", nargs="+", default=["tiago_dual", "jvrc1"])
    ap.add_argument("--distro", default="jazzy")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    rows = []
    for name in args.robots:
        rows += sim_rows(name, args.rate, args.cycles)
    rows += bridge_rows(args.cycles, args.distro)
    print(f"\nactuation costs ({args.cycles} repetitions per row, one thread, {platform.machine()}, "
          f"Python {platform.python_version()})")
    print(f"{'part':<7} {'robot':<11} {'variant':<44} {'p50 µs':>8} {'p90 µs':>8} {'p99 µs':>8} {'max µs':>9} "
          f"{'x base':>7} {'p99/period':>10}")
    for r in rows:
        share = f"{r['p99_share_of_period']:>10.1%}" if "p99_share_of_period" in r else f"{'':>10}"
        print(f"{r['part']:<7} {r['robot']:<11} {r['variant']:<44} {r['p50_us']:>8.1f} {r['p90_us']:>8.1f} "
              f"{r['p99_us']:>8.1f} {r['max_us']:>9.1f} {r['p50_vs_baseline']:>7.1f} {share}")
    for r in rows:
        if r["variant"] == "sim cycle":
            print(f"{r['robot']}: MuJoCo model with {r['dof']} DoF built from the URDF in {r['build_s']:.2f} s; "
                  f"{r['substeps']} physics steps per {1e3 / r['rate_hz']:.1f} ms cycle")
    if args.json:
        args.json.write_text(json.dumps({"bench": "actuation", "rows": rows, "python": platform.python_version()},
                                        indent=2))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
