"""The secure profile across three test hosts made of network namespaces; links cut and restored.

Hosts (``ip netns``, veth pairs; nothing but loopback and these namespaces is touched):

* ``hub``: the router (on ``10.77.0.1``, an address on the hub's loopback so it stays reachable
  over either link) and the recorder;
* ``sensors``: ingest, linked to the hub by ``10.77.1.0/24``;
* ``robot``: forecast, retarget and smooth, linked to the hub by ``10.77.2.0/24``.

Each host runs ``echo-hri launch deploy/secure/lab.yaml --host <name>`` inside its namespace
(TLS, user/password, ACL; certificates made in tmp_path). A link is cut (``ip link set down``)
for longer than the zenoh lease, then restored: the sessions must reconnect and every stream
resume with no process restarted. What the hub's recorder wrote (receive times) tells when each
stream stopped and came back; ``bench/multihost_bench.py`` reports those recovery times.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from helpers import REPO_ROOT, unique_namespace  # noqa: E402

SECURE_PROFILE = REPO_ROOT / "deploy" / "secure" / "lab.yaml"
ROUTER_IP = "10.77.0.1"
LINKED = {"sensors": 1, "robot": 2}  # host -> subnet 10.77.<n>.0/24 to the hub
# Short lease and retry so a cut is detected (and healed) in about a second, not ~10 s.
FAST_RECOVERY = {
    "transport/link/tx/lease": 1000,
    "transport/link/tx/keep_alive": 4,
    "connect/retry": {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5},
}


def netns_unavailable() -> str | None:
    if os.geteuid() != 0:
        return "needs root for ip netns"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    probe = f"echoprobe{uuid.uuid4().hex[:6]}"
    res = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if res.returncode != 0:
        return f"ip netns add failed: {res.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str) -> None:
    res = subprocess.run(["ip", *args], capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {res.stderr.strip()}")


class NetnsLab:
    """Namespaces wired as a star around ``hub`` (``linked``: host -> its subnet number; default
    the secure lab's three hosts); ``close()`` removes everything."""

    def __init__(self, linked: dict[str, int] = LINKED) -> None:
        tag = uuid.uuid4().hex[:6]
        self.linked = dict(linked)
        self.hosts = ("hub", *self.linked)
        self.ns = {h: f"echo{tag}{h[:3]}" for h in self.hosts}
        self.veth = {h: (f"eh{tag}{n}", f"ex{tag}{n}") for h, n in self.linked.items()}  # (hub side, host side)
        self._made: list[str] = []

    def __enter__(self) -> "NetnsLab":
        try:
            self.up()
        except Exception:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def up(self) -> None:
        for h in self.hosts:
            _ip("netns", "add", self.ns[h])
            self._made.append(self.ns[h])
            _ip("-n", self.ns[h], "link", "set", "lo", "up")
        _ip("-n", self.ns["hub"], "addr", "add", f"{ROUTER_IP}/32", "dev", "lo")
        for h, n in self.linked.items():
            hub_side, host_side = self.veth[h]
            _ip("link", "add", hub_side, "type", "veth", "peer", "name", host_side)
            _ip("link", "set", hub_side, "netns", self.ns["hub"])
            _ip("link", "set", host_side, "netns", self.ns[h])
            _ip("-n", self.ns["hub"], "addr", "add", f"10.77.{n}.1/24", "dev", hub_side)
            _ip("-n", self.ns[h], "addr", "add", f"10.77.{n}.2/24", "dev", host_side)
            _ip("-n", self.ns["hub"], "link", "set", hub_side, "up")
            _ip("-n", self.ns[h], "link", "set", host_side, "up")
            _ip("-n", self.ns[h], "route", "add", "default", "via", f"10.77.{n}.1")

    def set_link(self, host: str, up: bool) -> None:
        """Cut (or restore) ``host``'s only link at the hub's end of the veth.

        The host's end only loses carrier, so its default route survives (an admin-down on the
        host's end would delete it and nothing would bring it back); it is re-asserted anyway.
        """
        _ip("-n", self.ns["hub"], "link", "set", self.veth[host][0], "up" if up else "down")
        if up:
            _ip("-n", self.ns[host], "route", "replace", "default", "via", f"10.77.{self.linked[host]}.1")

    def wrap(self, host: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns[host], *argv]

    def close(self) -> None:
        for ns in self._made:  # deleting a namespace deletes the veth ends inside it
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        for hub_side, _ in self.veth.values():  # a veth created before its move would be left in root
            subprocess.run(["ip", "link", "del", hub_side], capture_output=True)
        self._made.clear()


@dataclass
class Launched:
    host: str
    proc: subprocess.Popen
    log_path: Path
    _log: Any = field(repr=False, default=None)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout: float = 20.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        if self._log is not None:
            self._log.close()


def lab_overrides(namespace: str, out: Path, echo_ckpt: Path, retarget_ckpt: Path) -> list[str]:
    sets = [f"namespace={namespace}", f"zenoh.router=tls/{ROUTER_IP}:7447",
            f"services.recorder.out={out}", f"services.forecast.checkpoint={echo_ckpt}",
            f"services.retarget.checkpoint={retarget_ckpt}"]
    sets += [f"zenoh.config.{k}={json.dumps(v)}" for k, v in FAST_RECOVERY.items()]  # JSON is YAML
    return sets


def launch_lab(lab: NetnsLab, directory: Path, overrides: list[str], secrets_dir: Path,
               profile: Path = SECURE_PROFILE) -> dict[str, Launched]:
    env = dict(os.environ, PYTHONUNBUFFERED="1", ECHO_HRI_SECRETS=str(secrets_dir),
               PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]))
    out: dict[str, Launched] = {}
    for host in lab.hosts:  # the hub (router) first; clients retry until it listens
        argv = [sys.executable, "-c", "from services.cli import main; main()", "launch", str(profile),
                "--host", host]
        for o in overrides:
            argv += ["--set", o]
        log_path = directory / f"launch-{host}.log"
        fh = open(log_path, "wb")
        proc = subprocess.Popen(lab.wrap(host, argv), cwd=REPO_ROOT, stdout=fh, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
        out[host] = Launched(host, proc, log_path, fh)
        if host == "hub":
            time.sleep(1.0)
    return out


def topic_times(path: Path) -> dict[str, list[int]]:
    """Receive times (ns) per key suffix kind, from the (possibly still open) recording."""
    from echo_model.recording_io import read_all
    from protocol import keys

    if not path.exists():
        return {}
    messages, _, _ = read_all(path)
    out: dict[str, list[int]] = {}
    for m in messages:
        try:
            kind = keys.parse(m.topic).kind
        except Exception:
            continue
        out.setdefault(kind, []).append(m.log_time_ns)
    return out


STREAMS = ("skeleton", "forecast", "target", "command")


def wait_streams(path: Path, after_ns: int, timeout: float, kinds: tuple[str, ...] = STREAMS) -> dict[str, int]:
    """First receive time > ``after_ns`` of every stream kind; raises with what is missing."""
    deadline = time.monotonic() + timeout
    first: dict[str, int] = {}
    while time.monotonic() < deadline:
        times = topic_times(path)
        first = {k: min(t for t in times.get(k, []) if t > after_ns) for k in kinds
                 if any(t > after_ns for t in times.get(k, []))}
        if len(first) == len(kinds):
            return first
        time.sleep(0.3)
    raise AssertionError(f"streams did not (re)appear within {timeout:.0f} s: have {sorted(first)}, want {list(kinds)}")


def cut_and_restore(lab: NetnsLab, path: Path, host: str, cut_s: float, timeout: float = 60.0) -> dict[str, Any]:
    """Cut ``host``'s link for ``cut_s``; returns the gap and per-stream recovery after restore."""
    t_cut = time.time_ns()
    lab.set_link(host, up=False)
    time.sleep(cut_s)
    t_up = time.time_ns()
    lab.set_link(host, up=True)
    first = wait_streams(path, t_up, timeout)
    times = topic_times(path)
    during = {k: sum(1 for t in times.get(k, []) if t_cut + 0.5e9 < t < t_up) for k in STREAMS}
    return {"host": host, "cut_s": cut_s, "recovery_s": {k: (v - t_up) / 1e9 for k, v in first.items()},
            "received_during_cut": during}


def health_events(launcher_log: str) -> dict[str, list[str]]:
    """Per service, the launcher's 'health: <svc> up|DOWN' sequence (liveliness as seen there)."""
    out: dict[str, list[str]] = {}
    for m in re.finditer(r"health: (\S+) (up|DOWN)", launcher_log):
        out.setdefault(m.group(1), []).append(m.group(2))
    return out


def has_restarts(launched: dict[str, Launched]) -> list[str]:
    return [f"{h}: {line}" for h, l in launched.items() for line in l.log().splitlines() if "restart #" in line]


# ----------------------------------------------------------------------------- the test

_WHY = netns_unavailable() if sys.platform.startswith("linux") else "network namespaces are Linux-only"


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.skipif(_WHY is not None, reason=f"multi-host test skipped: {_WHY}")
def test_links_cut_and_restored_streams_resume_without_restart(tmp_path: Path, tiny_checkpoints) -> None:
    from test_security import make_secrets

    secrets_dir = make_secrets(tmp_path / "secrets", ips=[ROUTER_IP])
    out = tmp_path / "hub.mcap"
    overrides = lab_overrides(unique_namespace("mh"), out, *tiny_checkpoints)
    with NetnsLab() as lab:
        launched = launch_lab(lab, tmp_path, overrides, secrets_dir)
        try:
            wait_streams(out, 0, 120)
            results = [cut_and_restore(lab, out, host, cut_s=3.0) for host in ("sensors", "robot")]
            for r in results:
                print(f"cut {r['host']} {r['cut_s']} s: recovery {r['recovery_s']}, during cut {r['received_during_cut']}")
            dead = [h for h, l in launched.items() if l.proc.poll() is not None]
            assert not dead, f"launchers exited: {dead}\n" + "\n".join(launched[h].log()[-2000:] for h in dead)
            assert not has_restarts(launched), f"a service was restarted: {has_restarts(launched)}"
            # The cuts outlasted the lease: the hub saw the sessions go and come back (reconnect).
            health = health_events(launched["hub"].log())
            for svc in ("ingest", "forecast", "smooth"):
                assert ("DOWN", "up") in zip(health[svc], health[svc][1:]), f"{svc}: no reconnect in {health[svc]}"
            # While the sensors were cut off, no skeleton reached the hub: the cut was real.
            assert results[0]["received_during_cut"]["skeleton"] == 0, results[0]
            assert results[1]["received_during_cut"]["command"] == 0, results[1]
        finally:
            for l in launched.values():
                l.stop()
