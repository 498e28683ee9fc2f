"""Forecaster inference runtimes on this machine: which one the forecast service should use.

Compares, in one process and interleaved (so load changes hit all alike), the shipped ECHO network
(two-person scenes, 1 torch thread as the service runs it) at several batch sizes:

* ``torch``: eager under ``torch.inference_mode`` (the reference);
* ``torchscript``: ``torch.jit.trace`` + ``freeze`` of the same call;
* ``onnxruntime``: the ONNX export run by ONNX Runtime (``echo_model.forecast.forecaster.OnnxRuntimeModel``:
  a fixed-batch session for batch 1, the dynamic-batch one otherwise);
* ``ort_dynamic``: the same export, always through its dynamic-batch session (what batch 1 used
  before it had its own; the ratio to ``onnxruntime`` at batch 1 is that session's gain).

Each runtime's forecasts are compared with torch's (max abs difference, metres; must be <= 1e-4).

    python bench/inference_bench.py [--json OUT] [--checkpoint P] [--batches 1,4,16,32] [--reps 60]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--checkpoint", default="default")
    ap.add_argument("--batches", default="1,4,16,32")
    ap.add_argument("--reps", type=int, default=60)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from echo_model.forecast.forecaster import OnnxRuntimeModel, Forecaster, _Wrapped

    f = Forecaster.load(None if args.checkpoint == "default" else args.checkpoint)
    wrapped = _Wrapped(f.model, f.checkpoint.kind).eval()
    T, J = f.observe_frames, f.num_joints
    with torch.inference_mode():
        example = (torch.zeros(2, 2, T, J, 3), torch.zeros(2, 384), torch.ones(2, dtype=torch.bool))
        script = torch.jit.freeze(torch.jit.trace(wrapped, example, check_trace=False).eval())
    t0 = time.perf_counter()
    ort_model = OnnxRuntimeModel(f.model, f.checkpoint.kind, T, J, threads=1)
    export_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    rows = []
    load0 = os.getloadavg()[0]
    print(f"inference bench: {f.model_id}, {T}→{f.horizon_frames} frames, 1 thread, cores {os.cpu_count()}, "
          f"load {load0:.1f}; onnx export {export_s:.1f} s")
    print(f"{'batch':>5} {'runtime':<12} {'p50 ms':>8} {'p99 ms':>8} {'ms/scene':>9} {'vs torch':>9} {'max |Δ| m':>10}")
    for b in [int(x) for x in args.batches.split(",") if x]:
        base = rng.normal(0, 0.3, (b, 1, 1, J, 3)) + np.array([0, 1, 0])
        obs = (base + np.linspace(0, 0.2, T)[None, None, :, None, None] * rng.normal(0, 1, (b, 2, 1, 1, 3)))
        x = torch.from_numpy(obs.astype(np.float32))
        emb = torch.from_numpy(rng.normal(0, 0.05, (b, 384)).astype(np.float32))
        has = torch.ones(b, dtype=torch.bool)
        xn, en, hn = x.numpy(), emb.numpy(), has.numpy()
        fns = {"torch": lambda: wrapped(x, emb, has).numpy(), "torchscript": lambda: script(x, emb, has).numpy(),
               "onnxruntime": lambda: ort_model(xn, en, hn),
               "ort_dynamic": lambda: ort_model.graphs[2].dynamic.run(None, {k: v for k, v in
                                                                         (("x", xn), ("emb", en), ("has", hn))
                                                                         if k in ort_model.graphs[2].inputs})[0]}
        with torch.inference_mode():
            ref = fns["torch"]()
            diffs = {k: float(np.abs(fn() - ref).max()) for k, fn in fns.items()}
            times: dict[str, list[float]] = {k: [] for k in fns}
            for _ in range(3):
                for fn in fns.values():
                    fn()
            for _ in range(args.reps):
                for k, fn in fns.items():
                    t = time.perf_counter()
                    fn()
                    times[k].append((time.perf_counter() - t) * 1e3)
        torch_p50 = float(np.percentile(times["torch"], 50))
        for k, v in times.items():
            p50, p99 = float(np.percentile(v, 50)), float(np.percentile(v, 99))
            row = {"batch": b, "runtime": k, "p50_ms": round(p50, 3), "p99_ms": round(p99, 3),
                   "ms_per_scene": round(p50 / b, 3), "speedup_vs_torch": round(torch_p50 / p50, 3),
                   "max_abs_diff_m": diffs[k]}
            rows.append(row)
            print(f"{b:>5} {k:<12} {p50:8.2f} {p99:8.2f} {p50 / b:9.2f} {torch_p50 / p50:8.2f}x {diffs[k]:10.1e}")
    best = {}
    for b in sorted({r["batch"] for r in rows}):
        r = min((r for r in rows if r["batch"] == b and r["max_abs_diff_m"] <= 1e-4), key=lambda r: r["p50_ms"])
        best[b] = r["runtime"]
    print("fastest within 1e-4 m per batch:", best)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"model": f.model_id, "threads": 1, "cpu_count": os.cpu_count(),
                                         "load_average_start": load0, "load_average_end": os.getloadavg()[0],
                                         "onnx_export_s": round(export_s, 2), "rows": rows,
                                         "fastest": {str(k): v for k, v in best.items()}}, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
