"""Forecast speed: ECHO (one shot) vs siMLPe and an autoregressive GRU of similar size, same run.

ECHO and siMLPe are timed twice: eager torch, and exported to ONNX Runtime (``*_ort`` rows), the
runtime the forecast service uses on CPU.

Measures, on CPU for each of ``--threads`` (default 1,2):
- latency of one dyad (batch 1): p50 / p99 / mean over ``--iters`` calls;
- throughput for batches of 8 and 32 dyads (dyads per second);
- training time per epoch: ms per optimizer step (batch 64, forward + backward + AdamW)
  times the steps of one epoch of ``--epoch-windows`` windows (SBU train, stride 2, min_future 5 = 2145).

ECHO and siMLPe use the shipped weights when present (speed does not depend on the weights'
values, only on the config); the AR baseline is untrained (same reason) and printed with its
parameter count. Ratios are between models measured in this run, at the same thread count.

    python bench/forecast_bench.py [--threads 1,2] [--iters 300] [--no-train] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
import torch

from echo_model.forecast import checkpoint as ckpt_io
from echo_model.forecast.baselines import ARConfig, AutoregressiveBaseline
from echo_model.forecast.model import EchoConfig, EchoModel, count_parameters
from echo_model.forecast.simlpe import SiMLPe, SiMLPeConfig


def _obs(b: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, 2, 15, 22, 3, generator=g) * 0.2
    x[:, 1, ..., 2] += 1.5
    return x


class OrtCall:
    """A network exported to ONNX Runtime (the forecast service's CPU default), called like the torch one."""

    def __init__(self, model, kind: str, threads: int) -> None:
        from echo_model.forecast.forecaster import OnnxRuntimeModel

        self.runtime = OnnxRuntimeModel(model, kind, 15, 22, threads=threads)

    def __call__(self, obs, emb, has):
        b = obs.shape[0]
        e = emb.numpy() if emb is not None else np.zeros((b, 384), np.float32)
        h = has.numpy() if has is not None else np.zeros(b, bool)
        return self.runtime(obs.numpy(), e, h)


def _infer(model):
    """The inference call: ECHO skips its training-only individual decode, as the Forecaster does."""
    if isinstance(model, OrtCall):
        return model
    if isinstance(model, EchoModel):
        return lambda obs, emb, has: model(obs, emb, has, need_ind=False)
    return model


def latency_ms(model, iters: int, text: bool) -> dict:
    model = _infer(model)
    obs = _obs(1)
    emb, has = (torch.randn(1, 384), torch.tensor([True])) if text else (None, None)
    times = []
    with torch.inference_mode():
        for _ in range(20):
            model(obs, emb, has)
        for _ in range(iters):
            t = time.perf_counter()
            model(obs, emb, has)
            times.append((time.perf_counter() - t) * 1000)
    a = np.asarray(times)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "mean": float(a.mean())}


def throughput(model, batch: int, seconds: float, text: bool) -> float:
    model = _infer(model)
    obs = _obs(batch)
    emb, has = (torch.randn(batch, 384), torch.ones(batch, dtype=torch.bool)) if text else (None, None)
    n = 0
    with torch.inference_mode():
        model(obs, emb, has)
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            model(obs, emb, has)
            n += 1
    return n * batch / (time.perf_counter() - t0)


def train_step_ms(model, steps: int, batch: int, text: bool) -> float:
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    obs, fut = _obs(batch), _obs(batch, 1).repeat(1, 1, 3, 1, 1)
    emb, has = (torch.randn(batch, 384), torch.ones(batch, dtype=torch.bool)) if text else (None, None)
    times = []
    for i in range(steps + 2):
        t = time.perf_counter()
        out = model(obs, emb, has)
        loss = (out["pred"] - fut).pow(2).mean() + (out["ind"] - fut).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i >= 2:
            times.append((time.perf_counter() - t) * 1000)
    model.eval()
    return float(np.median(times))


def _load(path, fallback):
    if path.is_file():
        return ckpt_io.load(path).build(), path.name
    return fallback.eval(), f"{type(fallback).__name__} (untrained: {path.name} absent)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts, each measured in this run")
    ap.add_argument("--iters", type=int, default=300)
    ap.add_argument("--seconds", type=float, default=2.0, help="per throughput measurement")
    ap.add_argument("--train-steps", type=int, default=6)
    ap.add_argument("--epoch-windows", type=int, default=2145)
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--no-train", action="store_true", help="skip the training-step timing")
    ap.add_argument("--json", dest="json_out")
    args = ap.parse_args()
    threads = [int(t) for t in str(args.threads).split(",") if t.strip()]
    torch.manual_seed(0)

    echo, echo_src = _load(ckpt_io.DEFAULT_ECHO, EchoModel(EchoConfig()))
    simlpe, simlpe_src = _load(ckpt_io.DEFAULT_SIMLPE, SiMLPe(SiMLPeConfig()))
    ar = AutoregressiveBaseline(ARConfig()).eval()
    models = {"echo": (echo, True), "simlpe": (simlpe, False), "autoregressive": (ar, False)}
    exported = {"echo": (echo, "echo"), "simlpe": (simlpe, "simlpe")}  # also timed in ONNX Runtime

    rows: dict[str, dict] = {}
    steps_per_epoch = -(-args.epoch_windows // args.batch_size)
    for n_threads in threads:
        torch.set_num_threads(n_threads)
        for name, (m, text) in models.items():
            row = {
                "model": name, "threads": n_threads, "params": count_parameters(m),
                "latency_ms": latency_ms(m, args.iters, text),
                "throughput_dyads_per_s": {"8": throughput(m, 8, args.seconds, text),
                                           "32": throughput(m, 32, args.seconds, text)},
            }
            if not args.no_train:
                step = train_step_ms(m, args.train_steps, args.batch_size, text)
                row.update(train_step_ms=step, train_epoch_s=step * steps_per_epoch / 1000)
            rows[f"{name}@{n_threads}"] = row
        for name, (m, kind) in exported.items():
            ort_call = OrtCall(m, kind, n_threads)
            text = models[name][1]
            rows[f"{name}_ort@{n_threads}"] = {
                "model": f"{name}_ort", "threads": n_threads, "params": count_parameters(m),
                "latency_ms": latency_ms(ort_call, args.iters, text),
                "throughput_dyads_per_s": {"8": throughput(ort_call, 8, args.seconds, text),
                                           "32": throughput(ort_call, 32, args.seconds, text)},
            }
    ratios = {}
    for t in threads:
        e, s_, a = rows[f"echo@{t}"], rows[f"simlpe@{t}"], rows[f"autoregressive@{t}"]
        ratios[f"latency_p50_echo_over_simlpe@{t}"] = e["latency_ms"]["p50"] / s_["latency_ms"]["p50"]
        ratios[f"latency_p50_ar_over_echo@{t}"] = a["latency_ms"]["p50"] / e["latency_ms"]["p50"]
        ratios[f"throughput32_echo_over_ar@{t}"] = e["throughput_dyads_per_s"]["32"] / a["throughput_dyads_per_s"]["32"]
        eo, so = rows[f"echo_ort@{t}"], rows[f"simlpe_ort@{t}"]
        ratios[f"latency_p50_echo_ort_over_simlpe_ort@{t}"] = eo["latency_ms"]["p50"] / so["latency_ms"]["p50"]
        ratios[f"latency_p50_echo_torch_over_ort@{t}"] = e["latency_ms"]["p50"] / eo["latency_ms"]["p50"]
    print(f"CPU {platform.processor() or platform.machine()}, torch {torch.__version__}, load average "
          f"{os.getloadavg()[0]:.1f}; ECHO: {echo_src}; siMLPe: {simlpe_src}; epoch = {args.epoch_windows} windows / "
          f"batch {args.batch_size}")
    head = (f"{'model':<15} {'thr':>3} {'params':>8} {'p50 ms':>8} {'p99 ms':>8} {'b8 dyad/s':>10} {'b32 dyad/s':>11}"
            f" {'step ms':>8} {'epoch s':>8}")
    print(head)
    print("-" * len(head))
    for r in rows.values():
        train_cols = (f" {r['train_step_ms']:>8.0f} {r['train_epoch_s']:>8.1f}" if "train_step_ms" in r else "")
        print(f"{r['model']:<15} {r['threads']:>3} {r['params']:>8} {r['latency_ms']['p50']:>8.2f} "
              f"{r['latency_ms']['p99']:>8.2f} {r['throughput_dyads_per_s']['8']:>10.0f} "
              f"{r['throughput_dyads_per_s']['32']:>11.0f}{train_cols}")
    print("ratios: " + ", ".join(f"{k} {v:.2f}x" for k, v in ratios.items()))
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump({"threads": threads, "echo_weights": echo_src, "simlpe_weights": simlpe_src,
                       "load_average": os.getloadavg()[0], "epoch_windows": args.epoch_windows,
                       "batch_size": args.batch_size, "models": rows, "ratios": ratios}, f, indent=2)


if __name__ == "__main__":
    main()
