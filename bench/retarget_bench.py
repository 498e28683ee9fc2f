"""Retargeting speed: learned shared space vs a per-pose IK optimiser and the raw FK cost.

All numbers come from this one run on this machine (torch threads = --threads, default 1):
* learned, batch 1: world pose → body frame → human encoder → robot decoder → clamp;
* learned, batch H (one forecast horizon, default 45 poses) per call;
* raw FK, batch 1 (pytorch-kinematics, the semantic links): the cost of *one* FK evaluation,
  the unit an optimiser pays per iteration;
* IK optimiser, batch 1 (``--ik-iters`` Adam steps with FK + backward): the baseline.
Also reports the limb-direction error of learned vs IK on the IK poses so speed is not read
without accuracy. Usage: python bench/retarget_bench.py [--robots tiago_dual,jvrc1] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch


def _time(fn, repeats: int, warmup: int = 20) -> dict:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    ts.sort()
    return {"median_ms": statistics.median(ts), "p90_ms": ts[int(0.9 * (len(ts) - 1))], "p99_ms": ts[int(0.99 * (len(ts) - 1))],
            "calls": repeats}


def bench_robot(name: str, checkpoint, data: str, repeats: int, horizon: int, ik_iters: int, ik_poses: int) -> dict:
    from echo_model.data.spec import load
    from echo_model.retarget.data import frames_from_sequences
    from echo_model.retarget.evaluate import direction_errors
    from echo_model.retarget.ik import ik_directions
    from echo_model.retarget.retargeter import Retargeter
    from echo_model.retarget.semantics import to_body_frame

    rt = Retargeter.load(checkpoint, robot=name)
    world = frames_from_sequences(load(data))
    if len(world) < horizon:
        raise SystemExit(f"{data}: only {len(world)} usable poses, need at least {horizon}")
    rng = np.random.default_rng(0)
    one = [world[i:i + 1] for i in rng.integers(0, len(world), 64)]
    k = iter(range(10**9))
    learned_1 = _time(lambda: rt.retarget(one[next(k) % 64]), repeats)
    block = world[:horizon]
    learned_h = _time(lambda: rt.retarget(block), max(repeats // 10, 20))
    q1 = torch.as_tensor(rt.robot.sample(1, rng), dtype=torch.float32)
    fk_1 = _time(lambda: rt.robot.fk(q1), max(repeats // 4, 50))
    idx = rng.choice(len(world), ik_poses, replace=False)
    local = to_body_frame(world[idx])
    ik_ts, q_ik = [], []
    for i in range(ik_poses):
        t0 = time.perf_counter()
        q_ik.append(ik_directions(rt.robot, local[i:i + 1], iters=ik_iters)[0])
        ik_ts.append((time.perf_counter() - t0) * 1e3)
    ik_1 = {"median_ms": statistics.median(ik_ts), "p90_ms": sorted(ik_ts)[int(0.9 * (len(ik_ts) - 1))], "calls": ik_poses}
    err_learned = direction_errors(rt.robot, rt.retarget_local(local).positions, local)
    err_ik = direction_errors(rt.robot, np.stack(q_ik), local)
    return {
        "robot": name, "joints": rt.robot.num_joints,
        "learned_batch1": learned_1, f"learned_batch{horizon}": learned_h, "fk_batch1": fk_1, "ik_batch1": ik_1,
        "ik_iters": ik_iters,
        "speedup_vs_ik": ik_1["median_ms"] / learned_1["median_ms"],
        "learned_over_one_fk": learned_1["median_ms"] / fk_1["median_ms"],
        "limb_direction_error_deg_on_ik_poses": {"learned": float(err_learned.mean()), "ik": float(err_ik.mean())},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", default="tiago_dual,jvrc1")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped checkpoint")
    ap.add_argument("--data", default="sbu?split=test")
    ap.add_argument("--repeats", type=int, default=2000)
    ap.add_argument("--horizon", type=int, default=45)
    ap.add_argument("--ik-iters", type=int, default=100)
    ap.add_argument("--ik-poses", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="write all results here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rows = [bench_robot(n.strip(), args.checkpoint, args.data, args.repeats, args.horizon, args.ik_iters, args.ik_poses)
            for n in args.robots.split(",") if n.strip()]
    h = args.horizon
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, data {args.data}")
    head = (f"{'robot':<11} {'learned b1 med/p99 ms':>22} {f'learned b{h} ms':>14} {'FK b1 ms':>9} "
            f"{f'IK({args.ik_iters}) b1 ms':>13} {'IK/learned':>10} {'err learned/IK deg':>19}")
    print(head)
    print("-" * len(head))
    for r in rows:
        lb = r["learned_batch1"]
        e = r["limb_direction_error_deg_on_ik_poses"]
        print(f"{r['robot']:<11} {lb['median_ms']:>12.3f} / {lb['p99_ms']:<7.3f} {r[f'learned_batch{h}']['median_ms']:>14.3f} "
              f"{r['fk_batch1']['median_ms']:>9.3f} {r['ik_batch1']['median_ms']:>13.1f} {r['speedup_vs_ik']:>9.0f}x "
              f"{e['learned']:>9.1f} / {e['ik']:<7.1f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "torch": torch.__version__,
                                         "results": rows}, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
