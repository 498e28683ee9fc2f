"""Time to recover after a network cut, across three netns hosts running the secure profile.

Hosts and profile as in tests/test_multihost.py (hub: router + recorder; sensors: ingest; robot:
forecast + retarget + smooth; TLS + usrpwd + ACL, certificates generated into a temp dir). For
each cut duration and each host link: cut, wait, restore, then measure per stream (skeleton,
forecast, target, command as received by the hub's recorder) the time from restore to the first
new message. Baseline from the same run: each stream's median inter-arrival gap before any cut.

    sudo python bench/multihost_bench.py --cuts 0.5,3,10 --json /tmp/multihost.json

Needs root (ip netns). Recovery depends on the zenoh lease (1 s here) and connect retry
(100-500 ms): a cut shorter than the lease keeps the session and TCP retransmits; a longer
one closes the session and the clients reconnect.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from test_multihost import (  # noqa: E402
    ROUTER_IP, STREAMS, NetnsLab, cut_and_restore, has_restarts, health_events, lab_overrides, launch_lab,
    netns_unavailable, wait_streams)


def interarrival_by_kind(path: Path) -> dict[str, float]:
    """Median gap (s) between consecutive messages of one topic, per stream kind."""
    from echo_model.recording_io import read_all
    from protocol import keys

    per_topic: dict[str, list[int]] = {}
    for m in read_all(path)[0]:
        per_topic.setdefault(m.topic, []).append(m.log_time_ns)
    gaps: dict[str, list[float]] = {}
    for topic, ts in per_topic.items():
        try:
            kind = keys.parse(topic).kind
        except Exception:
            continue
        if len(ts) > 2:
            gaps.setdefault(kind, []).append(float(np.median(np.diff(sorted(ts)))) / 1e9)
    return {k: float(np.median(v)) for k, v in gaps.items() if k in STREAMS}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cuts", default="0.5,3", help="comma-separated cut durations in seconds")
    ap.add_argument("--hosts", default="sensors,robot", help="links to cut, comma-separated")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args()
    why = netns_unavailable()
    if why:
        print(f"multihost bench skipped: {why}", file=sys.stderr)
        return 2
    from helpers import tiny_echo_checkpoint, tiny_retarget_checkpoint, unique_namespace
    from test_security import make_secrets

    cuts = [float(c) for c in args.cuts.split(",") if c]
    hosts = [h for h in args.hosts.split(",") if h]
    rows = []
    with tempfile.TemporaryDirectory(prefix="echo-mh-") as tmp:
        d = Path(tmp)
        secrets_dir = make_secrets(d / "secrets", ips=[ROUTER_IP])
        ckpts = (tiny_echo_checkpoint(d / "echo.pt"), tiny_retarget_checkpoint(d / "rt.pt"))
        out = d / "hub.mcap"
        with NetnsLab() as lab:
            launched = launch_lab(lab, d, lab_overrides(unique_namespace("mhb"), out, *ckpts), secrets_dir)
            try:
                t_ready = time.time_ns()
                wait_streams(out, 0, 120)
                time.sleep(3.0)
                baseline = interarrival_by_kind(out)
                for cut in cuts:
                    for host in hosts:
                        r = cut_and_restore(lab, out, host, cut_s=cut)
                        rows.append(r)
                        time.sleep(2.0)
                restarts = has_restarts(launched)
                health = health_events(launched["hub"].log())
            finally:
                for l in launched.values():
                    l.stop()
    print(f"{'cut link':<9} {'cut s':>6} " + " ".join(f"{k + ' s':>11}" for k in STREAMS) + "   (recovery after restore)")
    print(f"{'baseline':<9} {'':>6} " + " ".join(f"{baseline.get(k, float('nan')):>11.3f}" for k in STREAMS)
          + "   (median inter-arrival before cuts)")
    for r in rows:
        print(f"{r['host']:<9} {r['cut_s']:>6.1f} " + " ".join(f"{r['recovery_s'].get(k, float('nan')):>11.3f}" for k in STREAMS))
    worst = max(max(r["recovery_s"].values()) for r in rows) if rows else float("nan")
    print(f"worst recovery {worst:.3f} s; restarts: {len(restarts)}; hub health events: "
          + ", ".join(f"{k}={'/'.join(v)}" for k, v in sorted(health.items())))
    if args.json:
        args.json.write_text(json.dumps({"baseline_interarrival_s": baseline, "cuts": rows, "restarts": restarts,
                                         "health": health, "started_ns": t_ready}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
