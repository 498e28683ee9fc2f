"""Live pipeline benchmark: end-to-end latency at 30 Hz and forecast scale-out with batching.

Part 1 — one dyad at 30 Hz, every service its own process (router, ingest, forecast, retarget,
smooth when installed) on this host: latency from a frame's capture to the first message of each
stage that uses it (forecast, target, smoothed command), measured at a bench subscriber with the
host clock. In the same run, right after that window (the services still up, so the two runs never
load the cores at once), a bare zenoh hop (one process publishes a timestamp at 30 Hz, another
receives it, peer-to-peer, its callback on zenoh's receiving thread as the services' are) gives the
floor (``bare_zenoh_hop_handoff``: the same samples at a subscriber with zenoh-python's default
hand-off to a Python thread, what the services used before), then ``relay_floor``: the pipeline's
four process boundaries with stages that do nothing (a 30 Hz sender, three relay processes that put
each sample on again, as many bytes as the real stage sends, and a receiver: what distribution costs
before any stage does work), and then the *in-process chain* runs
the same stages as plain function calls in this process (scheduler → forecaster → retargeter →
smoother → JointCommand, the services' own code and models, no zenoh, no codec) at 30 Hz:
``capture_to_command`` / that is the price of distribution.

Part 2 — N concurrent two-person scenes at 30 Hz into one forecast worker: capture→forecast p99 and
the forecast rate per N. "Keeps up" = every scene forecast at ≥ 95 % of 30 Hz and p99 below one
frame period (33.3 ms); the table says where that stops.

    python bench/pipeline_bench.py [--json OUT] [--checkpoint P] [--retarget-checkpoint P] [--tiny]
        [--seconds S] [--scales 1,8,16,24,32] [--hri retarget|shared]

``--hri shared`` runs part 1 as the ``hri: shared`` profile: the forecast worker publishes the
robot's JointTarget itself from the shared-space ECHO (its robot past from the command stream),
no retarget service; the in-process chain does the same in one process.

``--tiny`` uses small untrained networks (same code path, smaller model) when the shipped weights
are missing; the table says which model ran.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def peer(endpoint: str) -> Any:
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(cfg)


def spawn(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "from services.cli import main; main()", *args], cwd=REPO,
                            stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True)


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()


def direct(callback: Any) -> Any:
    """A callback run on zenoh's receiving thread, as the services' subscribers are
    (``services.runtime.Service.subscribe``): the bench must not add a thread hop of its own."""
    import zenoh

    return zenoh.handlers.Callback(callback, indirect=False)


def summary(ms: list[float]) -> dict[str, float | int | None]:
    if not ms:
        return {"p50": None, "p99": None, "max": None, "count": 0}
    a = np.asarray(ms)
    return {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3),
            "max": round(float(a.max()), 3), "count": int(a.size)}


def wait_health(session: Any, ns: str, names: set[str], timeout: float) -> None:
    from protocol import keys

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        alive = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in session.liveliness().get(keys.all_health(ns), timeout=1.0)
                 if r.ok is not None}
        if names <= alive:
            return
        time.sleep(0.2)
    raise RuntimeError(f"services {sorted(names)} not all up after {timeout:.0f} s")


# ----------------------------------------------------------------------------- bare hop


HOP_KEY = "echo/bench_hop/{}/ping"
# The bytes each process boundary of part 1 carries (SkeletonFrame, Forecast of a dyad, JointTarget,
# JointCommand of TIAGo++), for the relay floor.
RELAY_SIZES = (333, 23838, 3100, 330)


def hop_receiver(endpoint: str, key: str, seconds: float, out: str) -> None:
    """Child process: record receive − send (ns in the payload) for ``seconds``, of the same samples
    at two subscribers: ``direct`` (on zenoh's receiving thread, as the services) and ``handoff``
    (zenoh-python's default: each sample handed to a Python thread of the subscriber's own)."""
    s = peer(endpoint)
    lat: dict[str, list[float]] = {"direct": [], "handoff": []}

    def record(kind: str) -> Any:
        def on(smp: Any) -> None:
            sent = int(smp.payload.to_bytes())  # 0: a sample linking a relay chain, not measured
            if sent:
                lat[kind].append((time.time_ns() - sent) / 1e6)
        return on

    subs = [s.declare_subscriber(key, direct(record("direct"))), s.declare_subscriber(key, record("handoff"))]
    Path(out + ".ready").write_text("1")
    time.sleep(seconds)
    for sub in subs:
        sub.undeclare()
    s.close()
    Path(out).write_text(json.dumps(lat))


def relay(endpoint: str, key_in: str, key_out: str, size: int, seconds: float, ready: str) -> None:
    """Child process: a stage that does nothing: every sample of ``key_in`` is put again on
    ``key_out`` as ``size`` bytes (its send stamp kept in front), from zenoh's receiving thread."""
    s = peer(endpoint)
    pub = s.declare_publisher(key_out)
    sub = s.declare_subscriber(key_in, direct(lambda smp: pub.put(smp.payload.to_bytes().split(None, 1)[0].ljust(size))))
    Path(ready).write_text("1")
    time.sleep(seconds)
    sub.undeclare()
    s.close()


def run_hop(endpoint: str, seconds: float, tmp: Path, sizes: tuple[int, ...] = ()) -> tuple[threading.Thread, Path]:
    """A 30 Hz sender to a ``hop_receiver``; with ``sizes``, the sender puts ``sizes[0]`` bytes and one
    no-op ``relay`` process per further size carries that many on: the floor of a chain of stages."""
    first_size, relays = (sizes[0], sizes[1:]) if sizes else (0, ())
    tag = uuid.uuid4().hex[:8]
    keys = [HOP_KEY.format(f"{tag}_{i}") for i in range(len(relays) + 1)]
    out = tmp / f"hop{len(relays)}.json"
    ready = [Path(f"{out}.ready")] + [tmp / f"relay{tag}_{i}.ready" for i in range(len(relays))]
    procs = [subprocess.Popen([sys.executable, __file__, "--hop-receiver", endpoint, keys[-1], str(seconds + 2), str(out)],
                              cwd=REPO)]
    procs += [subprocess.Popen([sys.executable, __file__, "--relay", endpoint, keys[i], keys[i + 1], str(size),
                                str(seconds + 2), str(ready[i + 1])], cwd=REPO) for i, size in enumerate(relays)]

    def sender() -> None:
        s = peer(endpoint)
        pub = s.declare_publisher(keys[0])
        deadline = time.monotonic() + 30
        while not all(r.exists() for r in ready) and time.monotonic() < deadline:
            time.sleep(0.05)
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        if relays:  # the chain is linked once a sample went all the way (stamp 0: not recorded)
            got = threading.Event()
            probe = s.declare_subscriber(keys[-1], lambda _: got.set())
            while not got.is_set() and time.monotonic() < deadline:
                pub.put(b"0".ljust(first_size))
                got.wait(0.05)
            probe.undeclare()
            for _ in range(30):  # and one second more, so no route is still being set up when measuring
                pub.put(b"0".ljust(first_size))
                time.sleep(1 / 30)
        t_end = time.monotonic() + seconds
        nxt = time.monotonic()
        while time.monotonic() < t_end:
            pub.put(str(time.time_ns()).encode().ljust(first_size))
            nxt += 1 / 30
            time.sleep(max(0.0, nxt - time.monotonic()))
        s.close()
        for p in procs:
            p.wait(30)

    th = threading.Thread(target=sender, daemon=True)
    th.start()
    return th, out


# ----------------------------------------------------------------------------- part 1


def write_profile(tmp: Path, ns: str, port: int, services: dict, scenes: Any) -> Path:
    raw = {"namespace": ns,
           "zenoh": {"mode": "peer", "router": f"tcp/127.0.0.1:{port}", "listen": ["tcp/127.0.0.1:0"], "multicast": False},
           "scenes": scenes, "robot": {"name": "tiago_dual", "stands_in_for": "p1"}, "services": services}
    path = tmp / f"{ns}.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def part1(args: argparse.Namespace, ckpt: str, rt_ckpt: str, tmp: Path) -> dict:
    from protocol import keys
    from protocol.codec import MESSAGE_FOR_KIND, decode

    port, ns = free_port(), f"bench{uuid.uuid4().hex[:8]}"
    services = {"router": {}, "ingest": {"source": "synthetic?n=12&seed=5&duration=6", "rate_hz": 30},
                "forecast": {"checkpoint": ckpt}, "retarget": {"checkpoint": rt_ckpt},
                "smooth": {"rate_hz": 200, "stale_after_ms": 300}}
    if args.hri == "shared":
        services["forecast"]["hri"] = "shared"
        del services["retarget"]
    profile = write_profile(tmp, ns, port, services, [{"id": "s0", "persons": ["p0", "p1"]}])
    procs = [spawn(["run", "router", "--profile", str(profile)], tmp / "router.log")]
    time.sleep(0.5)
    procs += [spawn(["run", n, "--profile", str(profile)], tmp / f"{n}.log") for n in services if n != "router"]
    endpoint = f"tcp/127.0.0.1:{port}"
    session = peer(endpoint)
    first: dict[str, dict[int, int]] = {"skeleton": {}, "forecast": {}, "target": {}, "command": {}}
    timings: dict[int, dict[str, float]] = {}  # the forecast worker's own split of each forecast
    lock = threading.Lock()

    def on(sample: Any) -> None:
        t = time.time_ns()
        k = str(sample.key_expr)
        kind = keys.parse(k).kind
        msg = decode(MESSAGE_FOR_KIND[kind], sample.payload.to_bytes())
        cap = msg.capture_time_ns if kind == "skeleton" else msg.input_capture_time_ns
        with lock:
            if cap not in first[kind] and kind == "forecast":
                timings[cap] = dict(msg.timings_ms)
            first[kind].setdefault(cap, t)

    subs = [session.declare_subscriber(k, direct(on)) for k in
            (keys.all_skeletons(ns), keys.all_forecasts(ns), keys.robot_target(ns, "tiago_dual"),
             keys.robot_command(ns, "tiago_dual"))]
    try:
        wait_health(session, ns, set(services), 120)
        time.sleep(2.0)  # warm-up: first inferences, routes
        with lock:
            for d in (*first.values(), timings):
                d.clear()
        time.sleep(args.seconds)
        with lock:
            snap = {k: dict(v) for k, v in first.items()}
            split = {c: timings[c] for c in snap["forecast"] if c in timings}
        # the floor after the window, the services still running: its two processes must not load the
        # 2 cores the pipeline is measured on (the in-process chain, below, also runs alone)
        hop_thread, hop_out = run_hop(endpoint, args.seconds, tmp)
        hop_thread.join(60)
        # then the same four process boundaries as the pipeline's, with stages that do nothing
        relay_thread, relay_out = run_hop(endpoint, args.seconds, tmp, RELAY_SIZES)
        relay_thread.join(60)
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        stop(procs[1:])
        stop(procs[:1])
    res = {"seconds": args.seconds}
    for kind in ("skeleton", "forecast", "target", "command"):
        res[f"capture_to_{kind}"] = summary([(t - c) / 1e6 for c, t in snap[kind].items()])
    for a, b in (("forecast", "target"), ("target", "command")):  # one service's share, per input
        res[f"{a}_to_{b}"] = summary([(t - snap[a][c]) / 1e6 for c, t in snap[b].items() if c in snap[a]])
    # capture → the worker starts its batch (ingest, hop, the other person's frame) and the model call
    res["forecast_worker"] = {k: summary([t[k] for t in split.values() if k in t]) for k in ("wait", "inference")}
    res["inputs"] = len(snap["skeleton"])
    hops = json.loads(hop_out.read_text()) if hop_out.exists() else {}
    res["bare_zenoh_hop"] = summary(hops.get("direct", []))
    res["bare_zenoh_hop_handoff"] = summary(hops.get("handoff", []))
    relays = json.loads(relay_out.read_text()) if relay_out.exists() else {}
    res["relay_floor"] = summary(relays.get("direct", []))
    res["in_process_chain"] = in_process_chain(profile, args.seconds, args.hri)
    res["hri"] = args.hri
    return res


def in_process_chain(profile_path: Path, seconds: float, hri: str = "retarget") -> dict:
    """Frames → Scheduler → Forecaster → make_target → JointSmoother.update → to_command, as
    plain calls at 30 Hz in this process with the services' own objects; ms from capture, and
    under ``stages`` each stage's own time (``forecast``: capture → forecast ready, the frame's
    scheduling included; ``retarget``: make_target; ``smooth``: offer + plan + command), and
    ``retarget_torch``: make_target of the same forecast on the torch runtime (the reference),
    timed after the chain's own latency is taken. ``hri="shared"``: the target comes from the
    forecast worker's own ``SharedRobotForecaster`` (robot past = the chain's own commands), as
    in that profile; ``retarget`` is then that call and there is no ``retarget_torch``."""
    import torch

    from services.forecast import Scheduler, load_forecaster, run_batches
    from services.ingest import load_clips
    from services.profile import load_profile
    from services.retarget import load_retargeter, make_target
    from services.smooth import build_smoother, float32_bounds, to_command
    from echo_model.retarget import Retargeter
    from protocol.messages import Forecast

    torch.set_num_threads(1)
    profile = load_profile(profile_path)
    fcfg = profile.services["forecast"]
    forecaster = load_forecaster(fcfg)
    shared = None
    if hri == "shared":
        from services.hri_shared import SharedRobotForecaster

        shared = SharedRobotForecaster.load(fcfg, profile, forecaster.fps)
        retargeter = shared.retargeter
    else:
        retargeter = load_retargeter(profile.services["retarget"], profile)
        reference = Retargeter(retargeter.model, retargeter.robot)  # torch
    smoother = build_smoother(profile, "smooth")
    bounds = float32_bounds(smoother.limits.lower, smoother.limits.upper)
    scene = profile.scenes[0]
    sched = Scheduler([scene], forecaster.observe_frames, fcfg.stale_after_ms, fcfg.grace_ms, fcfg.batch_window_ms,
                      fcfg.max_future_ms, fcfg.failover_ms)
    clip = load_clips("synthetic?n=2&seed=5&duration=6", 30.0)[0]
    robot, person = profile.robot.name, profile.robot.stands_in_for
    lat: list[float] = []
    stages: dict[str, list[float]] = {"forecast": [], "retarget": [], "smooth": [], "retarget_torch": []}
    frames = int(seconds * 30) + forecaster.observe_frames + 30  # + the buffer fill and a warm-up second
    nxt = time.monotonic()
    for i in range(frames):
        capture = time.time_ns()
        for k, p in enumerate(scene.persons):
            sched.add(scene.id, p, clip.joints[k, i % clip.num_frames], capture, i, source_id="bench")
        for job, pred, ms, batch in run_batches(forecaster, sched.due(), fcfg.max_batch):
            forecast_ns = time.time_ns()
            fc = Forecast(scene=job.scene, persons=job.persons, fps=forecaster.fps, joints=pred,
                          model_id=forecaster.model_id, input_capture_time_ns=job.input_capture_ns, seq=job.seq,
                          timings_ms={"inference": ms}, published_time_ns=forecast_ns)
            t0 = time.perf_counter()
            if shared is None:
                target = make_target(retargeter, fc, robot, person)
            else:
                target = shared.target(job.scene, job.persons, job.obs, job.input_capture_ns, fc.timings_ms)[0]
            t1 = time.perf_counter()
            cmd = smoother.update(target, time.time_ns())
            msg = to_command(cmd, robot, list(retargeter.joint_names), i, time.time_ns(), bounds)
            t2 = time.perf_counter()
            if shared is not None:  # the worker's robot past: its command stream
                shared.command.add(msg.joint_names, msg.positions, msg.stamp_ns)
            if i >= forecaster.observe_frames + 30:
                lat.append((time.time_ns() - capture) / 1e6)
                stages["forecast"].append((forecast_ns - capture) / 1e6)
                stages["retarget"].append((t1 - t0) * 1e3)
                stages["smooth"].append((t2 - t1) * 1e3)
                if shared is None:
                    t3 = time.perf_counter()
                    make_target(reference, fc, robot, person)
                    stages["retarget_torch"].append((time.perf_counter() - t3) * 1e3)
        nxt += 1 / 30
        time.sleep(max(0.0, nxt - time.monotonic()))
    if shared is not None:
        del stages["retarget_torch"]
    return {**summary(lat), "retarget_runtime": retargeter.runtime if shared is None else shared.runtime,
            "stages": {name: summary(ms) for name, ms in stages.items()}}


# ----------------------------------------------------------------------------- part 2


def part2(args: argparse.Namespace, ckpt: str, tmp: Path) -> list[dict]:
    from protocol import keys
    from protocol.codec import decode
    from protocol.messages import Forecast

    rows = []
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    ns0 = f"benchs{uuid.uuid4().hex[:6]}"
    router_profile = write_profile(tmp, ns0, port, {"router": {}}, [{"id": "s0", "persons": ["p0", "p1"]}])
    router = spawn(["run", "router", "--profile", str(router_profile)], tmp / "router2.log")
    time.sleep(0.5)
    session = peer(endpoint)
    try:
        for n in args.scales:
            ns = f"{ns0}n{n}"
            services = {"ingest": {"source": "synthetic?n=16&seed=2&duration=6", "rate_hz": 30},
                        "forecast": {"checkpoint": ckpt, "max_batch": 256, "threads": args.forecast_threads,
                                     **({} if args.batch_window_ms is None else {"batch_window_ms": args.batch_window_ms})}}
            profile = write_profile(tmp, ns, port, services, {"count": n, "persons": ["p0", "p1"]})
            lat: list[float] = []
            batches: list[float] = []
            waits: list[float] = []
            infers: list[float] = []
            counts: dict[str, int] = {}
            lock = threading.Lock()
            measuring = threading.Event()

            def on(sample: Any) -> None:
                t = time.time_ns()
                if not measuring.is_set():
                    return
                f = decode(Forecast, sample.payload.to_bytes())
                with lock:
                    lat.append((t - f.input_capture_time_ns) / 1e6)
                    batches.append(f.timings_ms.get("batch", 1.0))
                    waits.append(f.timings_ms.get("wait", 0.0))
                    infers.append(f.timings_ms.get("inference", 0.0))
                    counts[f.scene] = counts.get(f.scene, 0) + 1

            sub = session.declare_subscriber(keys.all_forecasts(ns), direct(on))
            procs = [spawn(["run", s, "--profile", str(profile)], tmp / f"{s}{n}.log") for s in services]
            try:
                wait_health(session, ns, set(services), 120)
                time.sleep(3.0)
                measuring.set()
                time.sleep(args.seconds)
                measuring.clear()
            finally:
                stop(procs)
                sub.undeclare()
            rate = sum(counts.values()) / args.seconds / n
            s = summary(lat)
            row = {"scenes": n, "forecast_rate_hz_per_scene": round(rate, 2), "capture_to_forecast": s,
                   "mean_batch": round(float(np.mean(batches)), 2) if batches else None,
                   "scenes_seen": len(counts),
                   # where a forecast's latency goes: capture → batch start, then the model call
                   "wait_ms": summary(waits), "inference_ms": summary(infers)}
            row["keeps_up"] = bool(s["p99"] is not None and s["p99"] < 1000 / 30 and rate >= 0.95 * 30 and len(counts) == n)
            rows.append(row)
            print(f"  scenes {n:>3}: {rate:5.1f} Hz/scene, p50 {s['p50']} ms, p99 {s['p99']} ms, "
                  f"mean batch {row['mean_batch']}, wait p50 {row['wait_ms']['p50']} ms, inference p50 "
                  f"{row['inference_ms']['p50']} ms, keeps up: {row['keeps_up']}", flush=True)
    finally:
        session.close()
        stop([router])
    return rows


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--hop-receiver":
        hop_receiver(sys.argv[2], sys.argv[3], float(sys.argv[4]), sys.argv[5])
        return 0
    if len(sys.argv) > 1 and sys.argv[1] == "--relay":
        relay(sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5]), float(sys.argv[6]), sys.argv[7])
        return 0
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--checkpoint", default="default", help="ECHO checkpoint (default: shipped weights)")
    ap.add_argument("--retarget-checkpoint", default="default")
    ap.add_argument("--tiny", action="store_true", help="small untrained networks (when no shipped weights)")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--scales", default="1,8,16,24,32")
    ap.add_argument("--skip-scale", action="store_true")
    ap.add_argument("--skip-chain", action="store_true", help="only part 2 (the scale table)")
    ap.add_argument("--batch-window-ms", type=float, help="the part-2 worker's `batch_window_ms` (default: profile's)")
    ap.add_argument("--forecast-threads", type=int, default=1, help="the part-2 worker's `threads` (profile key)")
    ap.add_argument("--hri", choices=("retarget", "shared"), default="retarget",
                    help="part 1's robot path: a retarget service (default) or the forecast worker's `hri: shared`")
    args = ap.parse_args()
    args.scales = [int(x) for x in args.scales.split(",") if x]
    tmp = Path(tempfile.mkdtemp(prefix="pipeline_bench_"))
    ckpt, rt_ckpt = args.checkpoint, args.retarget_checkpoint
    if args.tiny:
        sys.path.insert(0, str(REPO / "tests"))
        from helpers import tiny_echo_checkpoint, tiny_retarget_checkpoint

        ckpt = str(tiny_echo_checkpoint(tmp / "echo_tiny.pt"))
        rt_ckpt = str(tiny_retarget_checkpoint(tmp / "rt_tiny.pt"))
    load0 = os.getloadavg()
    print(f"pipeline bench: checkpoint={ckpt} retarget={rt_ckpt} cores={os.cpu_count()} "
          f"load average {load0[0]:.1f} (logs in {tmp})", flush=True)
    p1 = None if args.skip_chain else part1(args, ckpt, rt_ckpt, tmp)
    if p1 is not None:
        print_part1(p1)
    p2: list[dict] = []
    if not args.skip_scale:
        print(f"\nPart 2 — N two-person scenes at 30 Hz into one forecast worker ({args.forecast_threads} thread(s), "
              "batching)", flush=True)
        p2 = part2(args, ckpt, tmp)
        ok = [r["scenes"] for r in p2 if r["keeps_up"]]
        print(f"largest N that keeps up (≥ 95 % of 30 Hz per scene, p99 < 33.3 ms): {max(ok) if ok else 'none'}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        part = p1 or {}
        args.json.write_text(json.dumps({"checkpoint": ckpt, "retarget_checkpoint": rt_ckpt, "tiny": args.tiny,
                                         "cpu_count": os.cpu_count(), "load_average_start": load0[0],
                                         "load_average_end": os.getloadavg()[0],
                                         **{k: part.get(k) for k in ("capture_to_command", "in_process_chain",
                                                                     "bare_zenoh_hop", "bare_zenoh_hop_handoff",
                                                                     "relay_floor")},
                                         "distribution_ratio": distribution_price(p1) if p1 else None,
                                         "relay_floor_ratio": distribution_price(p1, "relay_floor") if p1 else None,
                                         "forecast_threads": args.forecast_threads, "hri": args.hri, "scale": p2,
                                         "part1": p1},
                                        indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def distribution_price(p1: dict, of: str = "capture_to_command") -> dict[str, float | None]:
    """``of`` / in_process_chain per quantile: what running as services costs (``relay_floor``:
    what the four process boundaries alone cost, in the same units)."""
    chain, cmd = p1["in_process_chain"], p1.get(of) or summary([])
    return {q: None if cmd[q] is None or not chain[q] else cmd[q] / chain[q] for q in ("p50", "p99")}


def print_part1(p1: dict) -> None:
    print(f"\nPart 1 — one dyad at 30 Hz, all services, hri: {p1['hri']} "
          "(ms, capture → first message using it, at a subscriber)")
    print(f"{'stage':<22} {'p50':>8} {'p99':>8} {'max':>8} {'count':>6} {'p50/hop':>8} {'p99/hop':>8}")
    hop = p1["bare_zenoh_hop"]
    fmt = lambda v: f"{'-':>8}" if v is None else f"{v:8.2f}"  # noqa: E731
    ratio = lambda a, b: None if a is None or not b else a / b  # noqa: E731
    for k in ("bare_zenoh_hop", "bare_zenoh_hop_handoff", "relay_floor", "in_process_chain", "capture_to_skeleton",
              "capture_to_forecast", "capture_to_target", "capture_to_command"):
        s = p1.get(k) or summary([])
        print(f"{k:<22} {fmt(s['p50'])} {fmt(s['p99'])} {fmt(s['max'])} {s['count']:>6} "
              f"{fmt(ratio(s['p50'], hop['p50']))} {fmt(ratio(s['p99'], hop['p99']))}")
    for k in ("forecast_to_target", "target_to_command"):
        s = p1[k]
        print(f"  {k:<20} {fmt(s['p50'])} {fmt(s['p99'])} {fmt(s['max'])} {s['count']:>6}")
    for name, st in p1["forecast_worker"].items():
        print(f"  forecast worker {name:<6} {fmt(st['p50'])} {fmt(st['p99'])} {fmt(st['max'])} {st['count']:>6}")
    for name, st in p1["in_process_chain"]["stages"].items():
        print(f"  in-process {name:<11} {fmt(st['p50'])} {fmt(st['p99'])} {fmt(st['max'])} {st['count']:>6}")
    for of, what in (("capture_to_command", "price of distribution"), ("relay_floor", "four process boundaries doing nothing")):
        print(f"{what} ({of} / in_process_chain): "
              + ", ".join(f"{q} {'-' if v is None else f'{v:.2f}x'}" for q, v in distribution_price(p1, of).items()))


if __name__ == "__main__":
    raise SystemExit(main())
