"""Two forecast workers on two network-namespace hosts split the scenes; one profile, only ``--host`` differs.

Hosts (``ip netns``, wired by ``test_multihost.NetnsLab``):

* ``hub``: the router (``10.77.0.1``) and ingest playing 4 synthetic scenes s0..s3;
* ``w0``: forecast worker ``forecast_a`` (``scenes: "shard 0/2"``), linked by ``10.77.1.0/24``;
* ``w1``: forecast worker ``forecast_b`` (``scenes: "shard 1/2"``), linked by ``10.77.2.0/24``.

Each host runs ``echo-hri launch PROFILE --host <name>`` with the same file and no ``--set``.
A subscriber on the hub (a child process inside the hub's namespace) tells which worker
published each forecast: a Forecast names no publisher, but every sample carries its session's
HLC timestamp (``timestamping`` is on), whose id is the zenoh id of the publishing session; each
worker's own stats (``stats/forecast_a``, ``stats/forecast_b``) are put by that same session, so
they map the id to the worker.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from helpers import REPO_ROOT, unique_namespace, wait_until  # noqa: E402
from test_multihost import _WHY, ROUTER_IP, Launched, NetnsLab, has_restarts, launch_lab  # noqa: E402

WORKER_HOSTS = {"w0": 1, "w1": 2}  # host -> subnet 10.77.<n>.0/24 to the hub
WORKERS = {"forecast_a": "shard 0/2", "forecast_b": "shard 1/2"}
SCENES = ["s0", "s1", "s2", "s3"]
EXPECTED = {"forecast_a": {"s0", "s2"}, "forecast_b": {"s1", "s3"}}  # shard k/n: round-robin by order
ENOUGH = 10  # forecasts per scene before judging who answered it


def shard_profile(path: Path, namespace: str, echo_ckpt: Path) -> Path:
    """The one profile every host launches: router + ingest on the hub, one worker per other host."""
    raw = {
        "namespace": namespace,
        "zenoh": {"mode": "client", "router": f"tcp/{ROUTER_IP}:7447", "multicast": False},
        "scenes": {"count": len(SCENES), "persons": ["p0", "p1"], "prefix": "s"},
        "services": {"router": {}, "ingest": {"source": "synthetic?n=4&seed=2&duration=3", "rate_hz": 30},
                     **{w: {"kind": "forecast", "scenes": sel, "checkpoint": str(echo_ckpt)}
                        for w, sel in WORKERS.items()}},
        "hosts": {"hub": ["router", "ingest"], "w0": ["forecast_a"], "w1": ["forecast_b"]},
    }
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


# ----------------------------------------------------------------------------- the hub's subscriber

def open_when_router_listens(zenoh: Any, cfg: Any, timeout_s: float = 60.0) -> Any:
    """A client session opens only once the router listens; the hub's launcher may still be starting it."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(cfg)
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def subscribe_main(endpoint: str, namespace: str, out: str) -> None:
    """Child process on the hub: one JSON line per forecast/stats sample with its publisher's zenoh id."""
    import threading

    import zenoh

    from protocol import keys

    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("client"))
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    lock = threading.Lock()
    fh = open(out, "a", buffering=1)

    def write(rec: dict) -> None:
        with lock:
            fh.write(json.dumps(rec) + "\n")

    def on_sample(sample: zenoh.Sample) -> None:
        key = keys.parse(str(sample.key_expr))
        zid = str(sample.timestamp.get_id()) if sample.timestamp is not None else None
        write({"kind": key.kind, "scene": key.scene, "service": key.service, "zid": zid})

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with open_when_router_listens(zenoh, cfg) as session:
        subs = [session.declare_subscriber(keys.all_forecasts(namespace), on_sample),
                session.declare_subscriber(keys.all_stats(namespace), on_sample)]
        write({"kind": "ready"})
        stop.wait()
        for s in subs:
            s.undeclare()
    fh.close()


def start_subscriber(lab: NetnsLab, namespace: str, out: Path, log: Path) -> Launched:
    env = dict(os.environ, PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]))
    argv = [sys.executable, __file__, "subscribe", f"tcp/{ROUTER_IP}:7447", namespace, str(out)]
    fh = open(log, "wb")
    proc = subprocess.Popen(lab.wrap("hub", argv), cwd=REPO_ROOT, stdout=fh, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)
    return Launched("hub-subscriber", proc, log, fh)


def records(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().split("\n")[:-1]]  # the last one may be half written


def worker_zids(recs: list[dict]) -> dict[str, set[str]]:
    """Worker -> zenoh ids its stats came from (one each, or the mapping below is meaningless)."""
    out: dict[str, set[str]] = {}
    for r in recs:
        if r["kind"] == "stats" and r["service"] in WORKERS:
            out.setdefault(r["service"], set()).add(r["zid"])
    return out


def publishers_per_scene(recs: list[dict]) -> dict[str, dict[str | None, int]]:
    """Scene -> {publisher zid: forecasts}."""
    out: dict[str, dict[str | None, int]] = {}
    for r in recs:
        if r["kind"] == "forecast":
            per = out.setdefault(r["scene"], {})
            per[r["zid"]] = per.get(r["zid"], 0) + 1
    return out


def enough_seen(path: Path) -> bool:
    recs = records(path)
    counts = publishers_per_scene(recs)
    return (len(worker_zids(recs)) == len(WORKERS)
            and all(sum(counts.get(s, {}).values()) >= ENOUGH for s in SCENES))


def stop_all(group: list[Launched]) -> None:
    """SIGTERM the group at once, then reap: a worker's interpreter takes seconds to exit under load."""
    for l in group:
        if l.proc.poll() is None:
            l.proc.send_signal(signal.SIGTERM)
    for l in group:
        l.stop()


# ----------------------------------------------------------------------------- the test

@pytest.mark.slow
@pytest.mark.timeout(180)
@pytest.mark.skipif(_WHY is not None, reason=f"multi-host test skipped: {_WHY}")
def test_two_hosts_each_forecast_their_shard_of_the_scenes(tmp_path: Path, tiny_checkpoints) -> None:
    namespace = unique_namespace("sh")
    profile = shard_profile(tmp_path / "shards.yaml", namespace, tiny_checkpoints[0])
    seen = tmp_path / "hub-forecasts.jsonl"
    with NetnsLab(WORKER_HOSTS) as lab:
        everyone: dict[str, Launched] = {}
        try:
            launched = launch_lab(lab, tmp_path, [], tmp_path, profile=profile)
            everyone.update(launched)
            everyone["hub-subscriber"] = start_subscriber(lab, namespace, seen, tmp_path / "subscriber.log")

            def progress() -> bool:
                dead = [h for h, l in everyone.items() if l.proc.poll() is not None]
                assert not dead, f"exited: {dead}\n" + "\n".join(everyone[h].log()[-3000:] for h in dead)
                return enough_seen(seen)

            wait_until(progress, 120, interval=0.3, what=f">= {ENOUGH} forecasts of each of {SCENES} on the hub")
            recs = records(seen)
            zids = worker_zids(recs)
            assert all(len(z) == 1 for z in zids.values()), f"a worker's stats came from several sessions: {zids}"
            worker_of = {next(iter(z)): w for w, z in zids.items()}
            assert len(worker_of) == len(WORKERS), f"the two workers share one zenoh id: {zids}"
            per_scene = publishers_per_scene(recs)
            assert sorted(per_scene) == SCENES, per_scene
            owner: dict[str, str] = {}
            for scene, pubs in per_scene.items():
                unknown = [z for z in pubs if z not in worker_of]
                assert not unknown, f"{scene}: forecasts from a session that is no worker: {unknown} ({worker_of})"
                assert len(pubs) == 1, f"{scene} forecast by several workers: " \
                                       f"{ {worker_of[z]: n for z, n in pubs.items()} }"
                owner[scene] = worker_of[next(iter(pubs))]
            taken = {w: {s for s, o in owner.items() if o == w} for w in WORKERS}
            print(f"scenes per worker: { {w: sorted(s) for w, s in taken.items()} }, "
                  f"forecasts per scene: { {s: sum(p.values()) for s, p in sorted(per_scene.items())} }")
            assert all(taken.values()), f"a worker took no scene: {taken}"
            assert set().union(*taken.values()) == set(SCENES)
            assert taken == EXPECTED, f"split differs from the shards: {taken}"
            assert not has_restarts(launched), f"a service was restarted: {has_restarts(launched)}"
        finally:
            stop_all([l for h, l in everyone.items() if h != "hub"])
            stop_all([l for h, l in everyone.items() if h == "hub"])  # the router last: the others close cleanly


if __name__ == "__main__" and sys.argv[1:2] == ["subscribe"]:
    subscribe_main(*sys.argv[2:5])
