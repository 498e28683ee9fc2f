"""Recorder throughput, latency and loss under N scenes x 30 Hz, against a bare subscriber.

Per scene count the bench publishes, at 30 Hz for ``--duration`` seconds, two skeletons and one
two-person forecast per scene (the live pipeline's heaviest streams), to two processes that
subscribe to ``echo/<ns>/**`` at the same time on loopback zenoh:

* the recorder (``python -m services.recorder``), writing MCAP;
* a bare subscriber (the baseline, same run, same load) that only stamps the receive time.

Reported: messages sent / received / written / dropped per stream kind (and per topic in the
JSON), receive latency (capture → recorder log_time vs capture → bare receive), recorder CPU
(user+sys seconds per second of run, from /proc) vs the bare subscriber's, throughput, file
size and bytes per message.

    python bench/recorder_bench.py [--scenes 1,4,16] [--duration 5] [--crash-trials 5] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from echo_model.recording_io import metadata_dict, read_all  # noqa: E402
from protocol import keys  # noqa: E402
from protocol.codec import encode  # noqa: E402
from protocol.messages import Forecast, SkeletonFrame  # noqa: E402

MS = 1e6


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _session(listen: int | None = None, connect: list[int] | None = None):
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{listen}"] if listen else []))
    cfg.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{p}" for p in connect or []]))
    return zenoh.open(cfg)


def _cpu_s(pid: int) -> float:
    """user + sys CPU seconds of a process (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def bare_subscriber(ns: str, connect: int, out: str) -> None:
    """Baseline process: subscribe echo/<ns>/**, stamp receive time, dump on SIGTERM."""
    from protocol.codec import decode_key

    lat: list[float] = []
    counts: dict[str, int] = {}
    session = _session(connect=[connect])

    def on_sample(sample: Any) -> None:
        now = time.time_ns()
        key = str(sample.key_expr)
        counts[key] = counts.get(key, 0) + 1
        if key.endswith("/skeleton"):
            lat.append((now - decode_key(key, sample.payload.to_bytes()).capture_time_ns) / MS)

    sub = session.declare_subscriber(keys.everything(ns), on_sample)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    while not stop:
        time.sleep(0.05)
    sub.undeclare()
    session.close()
    Path(out).write_text(json.dumps({"latency_ms": lat, "counts": counts}))


def _pct(values: list[float]) -> dict[str, float]:
    if not values:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    a = np.asarray(values)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max()), "n": int(a.size)}


def _recorder_profile(workdir: Path, ns: str, listen: int, chunk_ms: float) -> Path:
    """A recorder-only profile that connects to the bench's own session listening on ``listen``."""
    import yaml

    profile = workdir / f"{ns}.yaml"
    profile.write_text(yaml.safe_dump({
        "namespace": ns,
        "zenoh": {"mode": "peer", "listen": [f"tcp/127.0.0.1:{_free_port()}"], "connect": [f"tcp/127.0.0.1:{listen}"],
                  "multicast": False},
        "scenes": [{"id": "s0", "persons": ["p0", "p1"]}],
        "services": {"recorder": {"chunk_ms": chunk_ms}},
    }))
    return profile


def run_case(scenes: int, duration_s: float, workdir: Path, chunk_ms: float) -> dict[str, Any]:
    import zenoh

    ns = f"bench{uuid.uuid4().hex[:6]}"
    listen = _free_port()
    profile = _recorder_profile(workdir, ns, listen, chunk_ms)
    out = workdir / f"{ns}.mcap"
    bare_out = workdir / f"{ns}.bare.json"
    session = _session(listen=listen)
    env = {**os.environ, "RUST_LOG": "warn"}
    rec = subprocess.Popen([sys.executable, "-m", "services.recorder", "--profile", str(profile), "--out", str(out)],
                           cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    bare = subprocess.Popen([sys.executable, __file__, "--_bare", ns, str(listen), str(bare_out)], cwd=REPO, env=env)
    topics = []
    for s in range(scenes):
        topics += [keys.skeleton(ns, f"s{s}", "p0"), keys.skeleton(ns, f"s{s}", "p1"), keys.forecast(ns, f"s{s}")]
    pubs = {t: session.declare_publisher(t, congestion_control=zenoh.CongestionControl.BLOCK) for t in topics}
    deadline = time.monotonic() + 30
    # Both processes must be subscribed (matching alone cannot tell two from one: wait a little more).
    while not all(p.matching_status.matching for p in pubs.values()):
        if time.monotonic() > deadline:
            raise RuntimeError("subscribers never matched")
        time.sleep(0.02)
    time.sleep(1.0)
    rng = np.random.default_rng(0)
    joints = rng.normal(size=(22, 3)).astype(np.float32)
    fjoints = rng.normal(size=(2, 45, 22, 3)).astype(np.float32)
    sent: dict[str, int] = {t: 0 for t in topics}
    cpu0 = {"recorder": _cpu_s(rec.pid), "bare": _cpu_s(bare.pid)}
    t_start = time.monotonic()
    period = 1 / 30
    tick, late = 0, 0
    while time.monotonic() - t_start < duration_s:
        cap = time.time_ns()
        # Fresh values every tick (a slow random walk): repeated payloads would flatter compression.
        joints = joints + rng.normal(scale=0.005, size=joints.shape).astype(np.float32)
        fjoints = fjoints + rng.normal(scale=0.005, size=fjoints.shape).astype(np.float32)
        for s in range(scenes):
            for p in ("p0", "p1"):
                key = keys.skeleton(ns, f"s{s}", p)
                pubs[key].put(encode(SkeletonFrame(f"s{s}", p, "intergen22", joints, cap, tick)))
                sent[key] += 1
            key = keys.forecast(ns, f"s{s}")
            fj = fjoints + rng.normal(scale=0.001, size=fjoints.shape).astype(np.float32)  # per scene
            pubs[key].put(encode(Forecast(f"s{s}", ["p0", "p1"], 30.0, fj, "bench", cap, tick,
                                          published_time_ns=time.time_ns())))
            sent[key] += 1
        tick += 1
        wait = t_start + tick * period - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        else:
            late += 1
    run_s = time.monotonic() - t_start
    time.sleep(0.5)  # let the last samples arrive
    cpu = {"recorder": _cpu_s(rec.pid) - cpu0["recorder"], "bare": _cpu_s(bare.pid) - cpu0["bare"]}
    rec.send_signal(signal.SIGTERM)
    bare.send_signal(signal.SIGTERM)
    rec_rc = rec.wait(timeout=60)
    bare.wait(timeout=30)
    session.close()
    if rec_rc != 0:
        raise RuntimeError(f"recorder exited {rec_rc}: {rec.stderr.read().decode()[-2000:]}")
    messages, contents, report = read_all(out)
    counts = {t: json.loads(v) for t, v in (metadata_dict(contents, "echo-hri.topics") or {}).items()}
    rec_lat = [(m.log_time_ns - m.publish_time_ns) / MS for m in messages if m.topic.endswith("/skeleton")]
    bare_data = json.loads(bare_out.read_text())
    per_kind: dict[str, dict[str, int]] = {}
    for t in topics:
        kind = t.rsplit("/", 1)[-1]
        c = counts.get(t, {})
        k = per_kind.setdefault(kind, {"sent": 0, "received": 0, "written": 0, "dropped": 0, "bare_received": 0})
        k["sent"] += sent[t]
        k["received"] += c.get("received", 0)
        k["written"] += c.get("written", 0)
        k["dropped"] += c.get("dropped_queue_full", 0) + c.get("dropped_undecodable", 0) + c.get("dropped_unknown_key", 0)
        k["bare_received"] += bare_data["counts"].get(t, 0)
    total_written = sum(k["written"] for k in per_kind.values())
    size = out.stat().st_size
    result = {
        "scenes": scenes, "duration_s": round(run_s, 3), "publisher_late_ticks": late,
        "msgs_per_s": round(sum(sent.values()) / run_s, 1),
        "per_kind": per_kind,
        "per_topic": {t: {"sent": sent[t], **counts.get(t, {})} for t in topics},
        "latency_ms": {"recorder": _pct(rec_lat), "bare": _pct(bare_data["latency_ms"])},
        "cpu_s_per_s": {"recorder": round(cpu["recorder"] / run_s, 3), "bare": round(cpu["bare"] / run_s, 3)},
        "file_bytes": size, "bytes_per_msg": round(size / max(total_written, 1), 1),
        "raw_payload_bytes": sum(c.get("bytes", 0) for c in counts.values()),
        "file_complete": report.complete,
    }
    out.unlink(missing_ok=True)
    return result


def crash_trial(scenes: int, run_s: float, workdir: Path, chunk_ms: float, seed: int) -> dict[str, Any]:
    """SIGKILL the recorder after ``run_s`` (+ random jitter), recover, and measure the loss.

    ``oldest_lost_age_ms``: how long before the kill the oldest message missing from the
    recovered file was sent; the recorder's promise is that this stays under ``chunk_ms``.
    """
    import zenoh

    from echo_model.recording_recover import recover

    rng = np.random.default_rng(seed)
    ns = f"crash{uuid.uuid4().hex[:6]}"
    listen = _free_port()
    profile = _recorder_profile(workdir, ns, listen, chunk_ms)
    out = workdir / f"{ns}.mcap"
    session = _session(listen=listen)
    rec = subprocess.Popen([sys.executable, "-m", "services.recorder", "--profile", str(profile), "--out", str(out)],
                           cwd=REPO, env={**os.environ, "RUST_LOG": "warn"}, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    topics = [keys.skeleton(ns, f"s{s}", p) for s in range(scenes) for p in ("p0", "p1")]
    pubs = {t: session.declare_publisher(t, congestion_control=zenoh.CongestionControl.BLOCK) for t in topics}
    while not all(p.matching_status.matching for p in pubs.values()):
        time.sleep(0.02)
    joints = rng.normal(size=(22, 3)).astype(np.float32)
    sent: dict[tuple[str, int], int] = {}
    stop_at = time.monotonic() + run_s + float(rng.uniform(0, 1 / 30))
    tick = 0
    t0 = time.monotonic()
    while time.monotonic() < stop_at:
        cap = time.time_ns()
        for t in topics:
            parts = t.split("/")
            pubs[t].put(encode(SkeletonFrame(parts[3], parts[5], "intergen22", joints, cap, tick)))
            sent[(t, tick)] = time.time_ns()
        tick += 1
        wait = t0 + tick / 30 - time.monotonic()
        if wait > 0:
            time.sleep(min(wait, max(0.0, stop_at - time.monotonic())))
    kill_ns = time.time_ns()
    rec.send_signal(signal.SIGKILL)
    rec.wait(timeout=30)
    session.close()
    fixed = workdir / f"{ns}.fixed.mcap"
    result = recover(out, fixed)
    got = {(m.topic, m.sequence) for m in read_all(fixed)[0] if m.topic in pubs}
    lost = [sent[k] for k in sent if k not in got]
    oldest = (kill_ns - min(lost)) / MS if lost else 0.0
    for f in (out, fixed):
        f.unlink(missing_ok=True)
    return {"scenes": scenes, "sent": len(sent), "recovered": len(got), "lost": len(lost),
            "oldest_lost_age_ms": round(oldest, 2), "recover_summary": result.report.summary()}


def print_table(results: list[dict[str, Any]]) -> None:
    hdr = (f"{'scenes':>6} {'msg/s':>7} {'sent':>7} {'recv':>7} {'written':>7} {'dropped':>7} "
           f"{'rec p50':>8} {'rec p99':>8} {'bare p50':>8} {'bare p99':>8} {'p50 x':>6} "
           f"{'rec cpu':>7} {'bare cpu':>8} {'cpu x':>6} {'B/msg':>7}")
    print(hdr)
    print("-" * len(hdr))
    for r in results:
        sent = sum(k["sent"] for k in r["per_kind"].values())
        recv = sum(k["received"] for k in r["per_kind"].values())
        wr = sum(k["written"] for k in r["per_kind"].values())
        dr = sum(k["dropped"] for k in r["per_kind"].values())
        lr, lb = r["latency_ms"]["recorder"], r["latency_ms"]["bare"]
        cr, cb = r["cpu_s_per_s"]["recorder"], r["cpu_s_per_s"]["bare"]
        print(f"{r['scenes']:>6} {r['msgs_per_s']:>7.0f} {sent:>7} {recv:>7} {wr:>7} {dr:>7} "
              f"{lr['p50']:>8.2f} {lr['p99']:>8.2f} {lb['p50']:>8.2f} {lb['p99']:>8.2f} "
              f"{lr['p50'] / lb['p50'] if lb['p50'] else float('nan'):>6.2f} "
              f"{cr:>7.3f} {cb:>8.3f} {cr / cb if cb else float('nan'):>6.2f} {r['bytes_per_msg']:>7.0f}")
    print("latency: capture -> receive (ms); cpu: CPU seconds per second; x = recorder / bare subscriber (same run)")


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--_bare":
        bare_subscriber(sys.argv[2], int(sys.argv[3]), sys.argv[4])
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="1,4,16", help="comma-separated scene counts")
    ap.add_argument("--duration", type=float, default=5.0, help="seconds of publishing per scene count")
    ap.add_argument("--chunk-ms", type=float, default=100.0)
    ap.add_argument("--json", dest="json_out", default=None)
    ap.add_argument("--crash-trials", type=int, default=0,
                    help="also SIGKILL the recorder this many times (at 16 scenes' skeletons) and measure the loss")
    args = ap.parse_args()
    counts = [int(x) for x in args.scenes.split(",") if x.strip()]
    if not counts or min(counts) < 1:
        ap.error("--scenes: positive integers, e.g. 1,4,16")
    results = []
    with tempfile.TemporaryDirectory(prefix="recorder_bench_") as tmp:
        for n in counts:
            print(f"# {n} scene(s) x 30 Hz for {args.duration:g} s ...", flush=True)
            results.append(run_case(n, args.duration, Path(tmp), args.chunk_ms))
        crashes = [crash_trial(16, 1.5, Path(tmp), args.chunk_ms, seed) for seed in range(args.crash_trials)]
    print_table(results)
    if crashes:
        ages = [c["oldest_lost_age_ms"] for c in crashes]
        print(f"\nSIGKILL trials ({len(crashes)}, 16 scenes x 2 skeletons at 30 Hz, chunk_ms {args.chunk_ms:g}):")
        for c in crashes:
            print(f"  sent {c['sent']:>5}  recovered {c['recovered']:>5}  lost {c['lost']:>4}  "
                  f"oldest lost message sent {c['oldest_lost_age_ms']:>6.1f} ms before the kill")
        print(f"  max oldest-lost age {max(ages):.1f} ms (budget {args.chunk_ms:g} ms)")
    if args.json_out:
        doc = {"bench": "recorder", "host": platform.node(), "cpus": os.cpu_count(), "python": platform.python_version(),
               "chunk_ms": args.chunk_ms, "results": results, "crash_trials": crashes}
        Path(args.json_out).write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {args.json_out}")


if __name__ == "__main__":
    main()
