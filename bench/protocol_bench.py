"""Encode/decode cost of every wire message, against baselines measured in the same run.

Baselines: `frombuffer` is the floor for array-carrying messages (np.frombuffer(...).reshape
of the very array bytes, no parsing or validation); `json` is a naive JSON codec of the same
content (arrays as nested lists), i.e. what we would pay without a binary schema.

    python bench/protocol_bench.py [--iterations 2000] [--json OUT]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import platform
import statistics
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from protocol.codec import decode, encode
from protocol.layouts import LAYOUTS
from protocol.messages import (
    Forecast,
    Intent,
    JointCommand,
    JointTarget,
    LatencySummary,
    Message,
    ServiceStats,
    SkeletonFrame,
)

log = logging.getLogger("bench.protocol")


def sample_messages() -> dict[str, tuple[Message, np.ndarray | None]]:
    """Representative messages (name -> (message, its main array or None))."""
    rng = np.random.default_rng(0)
    t = 1_700_000_000_000_000_000
    names = [f"joint_{i}" for i in range(28)]  # about tiago_dual's actuated joints
    sk = SkeletonFrame("s0", "p0", "intergen22", rng.normal(size=(22, 3)), t, 1, valid=np.ones(22, bool), source="sbu")
    n = LAYOUTS["mediapipe33"].num_joints
    mp = SkeletonFrame("s0", "p0", "mediapipe33", rng.normal(size=(n, 3)), t, 1, confidence=rng.random(n).astype(np.float32))
    f2 = Forecast("s0", ["p0", "p1"], 30.0, rng.normal(size=(2, 45, 22, 3)), "echo-sbu-v1", t, 9, "shake hands",
                  {"inference": 4.1, "queue": 0.2}, t + 5)
    f1 = Forecast("s0", ["p0"], 30.0, rng.normal(size=(1, 45, 22, 3)), "echo-sbu-v1", t, 9)
    tg = JointTarget("tiago_dual", "s0", "p1", names, 30.0, rng.normal(size=(45, 28)), t, t, 3, {"retarget": 1.0})
    z = rng.normal(size=28)
    cmd = JointCommand("tiago_dual", names, z, z, z, t, t, 5)
    it = Intent("s0", "shake hands", t, "cli")
    st = ServiceStats("forecast", t, 12.5, {"in": 30.0, "out": 30.0}, {"drops": 0, "rejected": 2},
                      {k: LatencySummary(1.0, 3.0, 5.0, 300) for k in ("e2e", "inference", "queue", "decode", "encode")})
    return {
        "SkeletonFrame intergen22": (sk, sk.joints),
        "SkeletonFrame mediapipe33": (mp, mp.joints),
        "Forecast 2x45x22x3": (f2, f2.joints),
        "Forecast 1x45x22x3": (f1, f1.joints),
        "JointTarget 45x28": (tg, tg.positions),
        "JointCommand 28": (cmd, cmd.positions),
        "Intent": (it, None),
        "ServiceStats 5 latencies": (st, None),
    }


# ------------------------------------------------------------------ JSON baseline
def _to_json(msg: Message) -> str:
    def conv(v: Any) -> Any:
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, Message):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        return v

    return json.dumps(conv(msg))


def _from_json(cls: type[Message], text: str, array_fields: dict[str, bool]) -> Message:
    data = json.loads(text)
    for name, is_bool in array_fields.items():
        if data.get(name) is not None:
            data[name] = np.asarray(data[name], dtype=np.bool_ if is_bool else np.float32)
    if cls is ServiceStats:
        data["latency_ms"] = {k: LatencySummary(**v) for k, v in data["latency_ms"].items()}
    return cls(**data)


# ------------------------------------------------------------------ timing
def _time_us(fn: Callable[[], Any], iterations: int, warmup: int) -> dict[str, float]:
    for _ in range(warmup):
        fn()
    samples = []
    clock = time.perf_counter_ns
    for _ in range(iterations):
        t0 = clock()
        fn()
        samples.append(clock() - t0)
    samples.sort()
    return {
        "p50_us": statistics.median(samples) / 1e3,
        "p99_us": samples[min(len(samples) - 1, int(0.99 * len(samples)))] / 1e3,
    }


def run(iterations: int, warmup: int) -> list[dict[str, Any]]:
    rows = []
    for name, (msg, array) in sample_messages().items():
        cls = type(msg)
        payload = encode(msg)
        assert decode(cls, payload) == msg
        array_fields = {f.name: getattr(msg, f.name).dtype == np.bool_ for f in dataclasses.fields(msg)
                        if isinstance(getattr(msg, f.name), np.ndarray)}
        text = _to_json(msg)
        assert _from_json(cls, text, array_fields) == msg
        row: dict[str, Any] = {"message": name, "bytes": len(payload), "json_bytes": len(text)}
        row["encode"] = _time_us(lambda: encode(msg), iterations, warmup)
        row["decode"] = _time_us(lambda: decode(cls, payload), iterations, warmup)
        row["json_encode"] = _time_us(lambda: _to_json(msg), iterations, warmup)
        row["json_decode"] = _time_us(lambda: _from_json(cls, text, array_fields), iterations, warmup)
        if array is not None:
            raw, shape = array.astype("<f4").tobytes(), array.shape
            row["frombuffer"] = _time_us(lambda: np.frombuffer(raw, "<f4").reshape(shape), iterations, warmup)
        rows.append(row)
    return rows


def print_table(rows: list[dict[str, Any]]) -> None:
    head = (f"{'message':<27}{'bytes':>7}{'enc p50':>9}{'enc p99':>9}{'dec p50':>9}{'dec p99':>9}"
            f"{'raw fb':>8}{'json enc':>10}{'json dec':>10}{'json/pb dec':>13}")
    print(head)
    print("-" * len(head))
    for r in rows:
        fb = f"{r['frombuffer']['p50_us']:8.2f}" if "frombuffer" in r else f"{'-':>8}"
        ratio = r["json_decode"]["p50_us"] / r["decode"]["p50_us"]
        print(f"{r['message']:<27}{r['bytes']:>7}{r['encode']['p50_us']:9.2f}{r['encode']['p99_us']:9.2f}"
              f"{r['decode']['p50_us']:9.2f}{r['decode']['p99_us']:9.2f}{fb}{r['json_encode']['p50_us']:10.1f}"
              f"{r['json_decode']['p50_us']:10.1f}{ratio:12.1f}x")
    print("times in microseconds; raw fb = np.frombuffer(...).reshape of the same array bytes (floor);"
          " json = naive JSON codec of the same content")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=2000, help="timed calls per measurement")
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--json", type=Path, default=None, metavar="OUT", help="also write results as JSON")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s [%(name)s] %(message)s")
    rows = run(args.iterations, args.warmup)
    print_table(rows)
    if args.json:
        result = {"iterations": args.iterations, "python": platform.python_version(), "numpy": np.__version__,
                  "machine": platform.machine(), "rows": rows}
        args.json.write_text(json.dumps(result, indent=2))
        log.info("wrote %s", args.json)


if __name__ == "__main__":
    main()
