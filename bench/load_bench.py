"""Load: N concurrent scenes at 30 Hz through the whole pipeline, recorded; sweep N for the knee.

For each scene count the full pipeline (router, ingest, forecast, retarget, smooth, recorder) runs
under ``services.launch.Launcher`` for ``--duration`` seconds on this machine. Afterwards the
recording alone tells:

* loss per stream: every skeleton (per scene/person) and forecast (per scene) carries a
  consecutive ``seq``, so ``missing = (last - first + 1) - recorded`` inside the measured window
  counts what was published but never reached the recorder; the recorder's own per-topic
  accounting (``echo-hri.topics`` metadata) adds what it received but dropped, and why;
* forecast latency: recorder receive time - ``input_capture_time_ns`` (p50/p99), and the
  forecast rate delivered vs the skeleton rate offered;
* the knee: the first scene count whose delivered forecast rate falls under 90 % of the
  offered frame rate or whose p99 exceeds 3x the single-scene baseline of the same run.

The forecaster is an untrained network of the default ECHO size (same compute as a trained one)
unless ``--checkpoint`` names one. torch runs with one thread per process.

    python bench/load_bench.py --scenes 1,4,8,16,24 --duration 15 --json /tmp/load.json
    python bench/load_bench.py --scenes 16 --duration 60
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

WARMUP_S = 3.0  # after every service is healthy; excluded from the figures


def default_size_checkpoint(path: Path) -> Path:
    """An untrained ECHO of the default configuration: what a trained model costs to run."""
    import torch

    from echo_model.forecast import checkpoint as ckpt_io

    torch.manual_seed(0)
    cfg = ckpt_io.make_config("echo", {})
    model = ckpt_io.build_model("echo", cfg)
    return ckpt_io.save(path, ckpt_io.Checkpoint(kind="echo", config=cfg, state_dict=model.state_dict(),
                                                 data=["untrained: load bench"], metrics={}))


def profile_for(directory: Path, n_scenes: int, port: int, echo_ckpt: Path, rt_ckpt: Path) -> Path:
    from helpers import profile_dict, unique_namespace

    raw = profile_dict(unique_namespace("ld"), port, {
        "router": {},
        "ingest": {"source": "synthetic?n=16&seed=4&duration=8", "rate_hz": 30},
        "forecast": {"checkpoint": str(echo_ckpt), "threads": 1},
        "retarget": {"checkpoint": str(rt_ckpt)},
        "smooth": {"rate_hz": 100, "stale_after_ms": 300},
        "recorder": {"out": str(directory / f"load{n_scenes}.mcap"), "chunk_ms": 100},
    }, scenes={"count": n_scenes, "persons": ["p0", "p1"]})
    raw["robot"] = {"name": "tiago_dual", "stands_in_for": "p1", "scene": "s0"}
    path = directory / f"load{n_scenes}.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def run_point(directory: Path, n_scenes: int, duration_s: float, echo_ckpt: Path, rt_ckpt: Path) -> dict[str, Any]:
    from helpers import free_port
    from services.launch import Launcher

    profile = profile_for(directory, n_scenes, free_port(), echo_ckpt, rt_ckpt)
    launcher = Launcher(profile, out=io.StringIO())
    runner = threading.Thread(target=launcher.run, daemon=True)
    runner.start()
    t_ready = None
    try:
        names = [c.name for c in launcher.children]
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and not all(launcher.health().get(n) for n in names):
            time.sleep(0.2)
        if not all(launcher.health().get(n) for n in names):
            raise RuntimeError(f"{n_scenes} scenes: services not healthy: {launcher.health()}")
        time.sleep(WARMUP_S)
        t_ready = time.time_ns()
        time.sleep(duration_s)
        t_end = time.time_ns()
    finally:
        launcher.stop()
        runner.join(90)
    return analyse(directory / f"load{n_scenes}.mcap", n_scenes, t_ready, t_end,
                   {c.name: c.restarts for c in launcher.children})


def analyse(path: Path, n_scenes: int, t0: int, t1: int, restarts: dict[str, int]) -> dict[str, Any]:
    from echo_model.recording_io import metadata_dict, read_all
    from protocol import keys
    from protocol.codec import decode_key

    messages, contents, scan = read_all(path)
    seqs: dict[str, list[int]] = defaultdict(list)
    latency_ms: list[float] = []
    per_kind: dict[str, int] = defaultdict(int)
    for m in messages:
        if not t0 <= m.log_time_ns <= t1:
            continue
        try:
            kind = keys.parse(m.topic).kind
        except Exception:
            continue
        per_kind[kind] += 1
        if kind in ("skeleton", "forecast"):
            msg = decode_key(m.topic, m.data)
            seqs[m.topic].append(int(msg.seq))
            if kind == "forecast":
                latency_ms.append((m.log_time_ns - msg.input_capture_time_ns) / 1e6)
    missing = {"skeleton": 0, "forecast": 0}
    for topic, s in seqs.items():
        u = np.unique(s)
        missing[keys.parse(topic).kind] += int(u[-1] - u[0] + 1 - len(u))
    topics = metadata_dict(contents, "echo-hri.topics") or {}
    counts = [json.loads(v) for v in topics.values()]
    dropped = {k: sum(c.get(k, 0) for c in counts) for k in ("dropped_undecodable", "dropped_queue_full", "dropped_unknown_key")}
    window = (t1 - t0) / 1e9
    lat = np.asarray(latency_ms) if latency_ms else np.asarray([np.nan])
    offered = n_scenes * 30.0
    return {
        "scenes": n_scenes, "window_s": window,
        "skeleton_hz": per_kind["skeleton"] / window, "forecast_hz": per_kind["forecast"] / window,
        "offered_frame_hz": offered, "forecast_ratio": per_kind["forecast"] / window / offered,
        "target_hz": per_kind["target"] / window, "command_hz": per_kind["command"] / window,
        "latency_p50_ms": float(np.percentile(lat, 50)), "latency_p99_ms": float(np.percentile(lat, 99)),
        "missing_seq": missing, "recorder_dropped": dropped, "recording_complete": bool(scan.complete),
        "restarts": restarts,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default="1,4,8,16", help="comma-separated scene counts (the first is the baseline)")
    ap.add_argument("--duration", type=float, default=60.0, help="measured seconds per point (after warm-up)")
    ap.add_argument("--checkpoint", type=Path, default=None, help="ECHO checkpoint (default: untrained default size)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    from helpers import tiny_retarget_checkpoint

    counts = [int(c) for c in args.scenes.split(",") if c]
    rows = []
    with tempfile.TemporaryDirectory(prefix="echo-load-") as tmp:
        d = Path(tmp)
        echo_ckpt = args.checkpoint or default_size_checkpoint(d / "echo_default_size.pt")
        rt_ckpt = tiny_retarget_checkpoint(d / "retarget.pt")
        for n in counts:
            rows.append(run_point(d, n, args.duration, echo_ckpt, rt_ckpt))
            r = rows[-1]
            print(f"  {n} scenes done: forecast {r['forecast_hz']:.0f}/{r['offered_frame_hz']:.0f} Hz, "
                  f"p99 {r['latency_p99_ms']:.1f} ms", file=sys.stderr)
    base = rows[0]
    knee = next((r["scenes"] for r in rows if r["forecast_ratio"] < 0.9
                 or r["latency_p99_ms"] > 3 * base["latency_p99_ms"]), None)
    hdr = (f"{'scenes':>6} {'skel Hz':>8} {'fcst Hz':>8} {'fcst/offered':>12} {'p50 ms':>7} {'p99 ms':>7} "
           f"{'p99/base':>8} {'miss skel':>9} {'miss fcst':>9} {'rec drop':>8} {'tgt Hz':>6} {'cmd Hz':>6}")
    print(f"load bench: {args.duration:.0f} s per point, {'untrained default-size ECHO' if not args.checkpoint else args.checkpoint}")
    print(hdr)
    for r in rows:
        print(f"{r['scenes']:>6} {r['skeleton_hz']:>8.1f} {r['forecast_hz']:>8.1f} {r['forecast_ratio']:>12.2f} "
              f"{r['latency_p50_ms']:>7.1f} {r['latency_p99_ms']:>7.1f} {r['latency_p99_ms'] / base['latency_p99_ms']:>8.2f} "
              f"{r['missing_seq']['skeleton']:>9} {r['missing_seq']['forecast']:>9} "
              f"{sum(r['recorder_dropped'].values()):>8} {r['target_hz']:>6.1f} {r['command_hz']:>6.1f}")
    print(f"knee: {knee if knee is not None else 'not reached'} scenes "
          "(first count with forecast < 90 % of offered frames or p99 > 3x baseline)")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "knee_scenes": knee, "duration_s": args.duration}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
