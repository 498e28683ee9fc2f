"""Retargeting speed: learned shared space vs a per-pose IK optimiser and the raw FK cost.

All numbers come from this one run on this machine (torch threads = --threads, default 1):
* learned, batch 1: world pose → body frame → human encoder → robot decoder → clamp, on both
  runtimes (torch, the reference; onnxruntime, what the retarget service runs), calls interleaved
  so both see the same load, with the largest joint-angle difference between them;
* learned, batch H (one forecast horizon, default 45 poses) per call, both runtimes;
* stages of one forecast → JointTarget → JointCommand (the retarget and smooth services' work
  per message, without the network): decode, body frame, features, network, clamp, encode,
  smoother offer + first cycle, command build + encode;
* raw FK, batch 1 (pytorch-kinematics, the semantic links): the cost of *one* FK evaluation,
  the unit an optimiser pays per iteration;
* IK optimiser, batch 1 (``--ik-iters`` Adam steps with FK + backward): the baseline;
* polish (``--polish 0,1,2,3,5``): the onnxruntime retargeter with N Levenberg–Marquardt steps
  after the network (:mod:`echo_model.retarget.polish`), batch 1 and batch H, each call paired
  (interleaved) with the unpolished onnxruntime call so the ratio is under the same load, and
  the arm / torso error of every pose of ``--data`` at each N.
The rows above the polish table are the network alone (polish 0), both runtimes.
Also reports the limb-direction error of learned vs IK on the IK poses so speed is not read
without accuracy. Usage: python bench/retarget_bench.py [--robots tiago_dual,jvrc1] [--json OUT]
"""

from __future__ import annotations

import argparse
import itertools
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
    return _summary(ts)


def _time_pair(fa, fb, repeats: int, warmup: int = 20) -> tuple[dict, dict]:
    """Like :func:`_time` for two functions, calls alternating (a, b, a, b, ...)."""
    ta, tb = {"fn": fa, "ts": []}, {"fn": fb, "ts": []}
    for _ in range(warmup):
        fa(), fb()
    for _ in range(repeats):
        for t in (ta, tb):
            t0 = time.perf_counter()
            t["fn"]()
            t["ts"].append((time.perf_counter() - t0) * 1e3)
    return _summary(ta["ts"]), _summary(tb["ts"])


def _summary(ts: list[float]) -> dict:
    ts = sorted(ts)
    return {"median_ms": statistics.median(ts), "p90_ms": ts[int(0.9 * (len(ts) - 1))],
            "p99_ms": ts[int(0.99 * (len(ts) - 1))], "calls": len(ts)}


def stages(rt, world: np.ndarray, horizon: int, repeats: int) -> dict:
    """Per-stage cost of one forecast (2 persons x ``horizon`` frames) through the retarget and
    smooth services' code, the retargeter on its own runtime."""
    from echo_model.retarget.semantics import canonical_joints, to_body_frame
    from echo_model.robots.smoothing import JointLimits, JointSmoother, SmootherConfig
    from protocol import keys
    from protocol.codec import decode_key, encode
    from protocol.messages import Forecast
    from services.retarget import make_target
    from services.smooth import float32_bounds, to_command

    block = world[:horizon]
    now = time.time_ns()
    fc = Forecast(scene="s0", persons=["p0", "p1"], fps=30.0, joints=np.stack([world[horizon:2 * horizon], block]),
                  model_id="bench", input_capture_time_ns=now, seq=1, timings_ms={"inference": 1.0}, published_time_ns=now)
    fkey, payload = keys.forecast("bench", "s0"), encode(fc)
    local = canonical_joints(to_body_frame(canonical_joints(block)))
    if rt.runtime == "onnxruntime":
        features, net = rt._features, rt._head
    else:
        def features(x: np.ndarray) -> torch.Tensor:
            with torch.inference_mode():
                return rt.model.human_features(torch.as_tensor(x))

        def net(f: torch.Tensor) -> torch.Tensor:
            with torch.inference_mode():
                return rt.model.decode_robot(rt.robot.name, rt.model.encode_human_features(f))
    feats = features(local)
    target = make_target(rt, fc, rt.robot.name, "p1")
    tkey, tpayload = keys.robot_target("bench", rt.robot.name), encode(target)
    limits = JointLimits.from_robot(rt.robot)
    smoother = JointSmoother(limits, 1 / 200, SmootherConfig(), log_rejections=False)
    bounds, names = float32_bounds(limits.lower, limits.upper), list(limits.joint_names)
    clock = [now]

    def react() -> None:  # a target arrives: offer it, plan the first cycle with it
        clock[0] += 5_000_000
        target.start_time_ns = clock[0]
        smoother.offer(target, clock[0])
        smoother.update(None, clock[0])

    react()
    cmd = smoother.update(None, clock[0])
    n = max(repeats // 4, 50)
    return {
        "decode_forecast": _time(lambda: decode_key(fkey, payload), n),
        "canonical_and_body_frame": _time(lambda: canonical_joints(to_body_frame(canonical_joints(block))), n),
        "human_features": _time(lambda: features(local), n),
        "network": _time(lambda: net(feats), n),
        "make_target": _time(lambda: make_target(rt, fc, rt.robot.name, "p1"), n),
        "encode_target": _time(lambda: encode(target), n),
        "decode_target": _time(lambda: decode_key(tkey, tpayload), n),
        "smoother_offer_and_cycle": _time(react, n),
        "command_build_and_encode": _time(lambda: encode(to_command(cmd, rt.robot.name, names, 1, now, bounds)), n),
    }


def polish_rows(name: str, checkpoint, world: np.ndarray, steps: list[int], horizon: int, repeats: int) -> list[dict]:
    """Per N: batch-1 and batch-H time of the onnxruntime retargeter with N polish steps, each
    paired with the N = 0 call; arm and torso error over all of ``world``."""
    from echo_model.retarget.evaluate import segment_errors
    from echo_model.retarget.retargeter import Retargeter
    from echo_model.retarget.semantics import canonical_joints, to_body_frame

    base = Retargeter.load(checkpoint, robot=name, runtime="onnxruntime", polish=0)
    local = canonical_joints(to_body_frame(canonical_joints(world)))
    rng = np.random.default_rng(1)
    one = [world[i:i + 1] for i in rng.integers(0, len(world), 64)]
    block = world[:horizon]
    rows = []
    for n in steps:
        rt = Retargeter.load(checkpoint, robot=name, runtime="onnxruntime", polish=n)
        k = itertools.count()
        b0_1, t_1 = _time_pair(lambda: base.retarget(one[next(k) % 64]), lambda: rt.retarget(one[next(k) % 64]),
                               max(repeats // 4, 50))
        b0_h, t_h = _time_pair(lambda: base.retarget(block), lambda: rt.retarget(block), max(repeats // 10, 20))
        ang = segment_errors(rt.robot, rt.retarget_local(local).positions, local)
        rows.append({"polish": n, "runtime": rt.runtime, "batch1": t_1, "batch1_unpolished": b0_1,
                     "ratio_batch1": t_1["median_ms"] / b0_1["median_ms"], f"batch{horizon}": t_h,
                     f"batch{horizon}_unpolished": b0_h, f"ratio_batch{horizon}": t_h["median_ms"] / b0_h["median_ms"],
                     "arms_deg_mean": float(ang[:, :4].mean()), "torso_deg_mean": float(ang[:, 4].mean()),
                     "poses": int(len(world))})
    return rows


def bench_robot(name: str, checkpoint, data: str, repeats: int, horizon: int, ik_iters: int, ik_poses: int,
                polish: list[int]) -> dict:
    from echo_model.data.spec import load
    from echo_model.retarget.data import frames_from_sequences
    from echo_model.retarget.evaluate import direction_errors
    from echo_model.retarget.ik import ik_directions
    from echo_model.retarget.retargeter import Retargeter
    from echo_model.retarget.semantics import to_body_frame

    rt = Retargeter.load(checkpoint, robot=name, polish=0)
    ort = Retargeter.load(checkpoint, robot=name, runtime="onnxruntime", polish=0)
    world = frames_from_sequences(load(data))
    if len(world) < 2 * horizon:
        raise SystemExit(f"{data}: only {len(world)} usable poses, need at least {2 * horizon}")
    rng = np.random.default_rng(0)
    one = [world[i:i + 1] for i in rng.integers(0, len(world), 64)]
    k = iter(range(10**9))
    learned_1, ort_1 = _time_pair(lambda: rt.retarget(one[next(k) % 64]), lambda: ort.retarget(one[next(k) % 64]),
                                  repeats)
    block = world[:horizon]
    learned_h, ort_h = _time_pair(lambda: rt.retarget(block), lambda: ort.retarget(block), max(repeats // 10, 20))
    max_diff = float(np.abs(rt.retarget(world).positions - ort.retarget(world).positions).max())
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
        "robot": name, "joints": rt.robot.num_joints, "ort_runtime": ort.runtime,
        "learned_batch1": learned_1, f"learned_batch{horizon}": learned_h,
        "ort_batch1": ort_1, f"ort_batch{horizon}": ort_h, "ort_max_abs_diff_rad": max_diff,
        f"ort_speedup_batch{horizon}": learned_h["median_ms"] / ort_h["median_ms"],
        "stages_torch": stages(rt, world, horizon, repeats), "stages_onnxruntime": stages(ort, world, horizon, repeats),
        "fk_batch1": fk_1, "ik_batch1": ik_1,
        "ik_iters": ik_iters,
        "speedup_vs_ik": ik_1["median_ms"] / learned_1["median_ms"],
        "learned_over_one_fk": learned_1["median_ms"] / fk_1["median_ms"],
        "limb_direction_error_deg_on_ik_poses": {"learned": float(err_learned.mean()), "ik": float(err_ik.mean())},
        "polish": polish_rows(name, checkpoint, world, polish, horizon, repeats),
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
    ap.add_argument("--polish", default="0,1,2,3,5", help="polish step counts to time (comma-separated)")
    ap.add_argument("--json", type=Path, default=None, help="write all results here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    steps = [int(x) for x in args.polish.split(",") if x.strip()]
    rows = [bench_robot(n.strip(), args.checkpoint, args.data, args.repeats, args.horizon, args.ik_iters, args.ik_poses,
                        steps) for n in args.robots.split(",") if n.strip()]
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
    print(f"\nruntimes, same run, calls interleaved (ms median / p99; max |q_ort - q_torch| over all {args.data} poses)")
    head = f"{'robot':<11} {'torch b1':>16} {'ort b1':>16} {f'torch b{h}':>16} {f'ort b{h}':>16} {'speedup':>8} {'max diff rad':>13}"
    print(head)
    print("-" * len(head))
    mp = lambda t: f"{t['median_ms']:6.3f} / {t['p99_ms']:<7.3f}"  # noqa: E731
    for r in rows:
        print(f"{r['robot']:<11} {mp(r['learned_batch1']):>16} {mp(r['ort_batch1']):>16} {mp(r[f'learned_batch{h}']):>16} "
              f"{mp(r[f'ort_batch{h}']):>16} {r[f'ort_speedup_batch{h}']:>7.2f}x {r['ort_max_abs_diff_rad']:>13.1e}")
    for r in rows:
        print(f"\nstages of one 2-person {h}-frame forecast, robot {r['robot']} (ms median / p99)")
        print(f"{'stage':<26} {'torch':>16} {'onnxruntime':>16}")
        for stage, t in r["stages_torch"].items():
            print(f"{stage:<26} {mp(t):>16} {mp(r['stages_onnxruntime'][stage]):>16}")
    print(f"\npolish: onnxruntime retargeter with N LM steps, each call interleaved with the N=0 call "
          f"(ms median / p99; ratio = median / median of N=0 in the same pairs); errors over all {args.data} poses")
    head = (f"{'robot':<11} {'N':>2} {'b1':>16} {'b1 / N=0':>9} {f'b{h}':>16} {f'b{h} / N=0':>10} "
            f"{'arms deg':>9} {'torso deg':>10}")
    print(head)
    print("-" * len(head))
    for r in rows:
        for p in r["polish"]:
            print(f"{r['robot']:<11} {p['polish']:>2} {mp(p['batch1']):>16} {p['ratio_batch1']:>8.2f}x "
                  f"{mp(p[f'batch{h}']):>16} {p[f'ratio_batch{h}']:>9.2f}x {p['arms_deg_mean']:>9.2f} "
                  f"{p['torso_deg_mean']:>10.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "torch": torch.__version__,
                                         "results": rows}, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
