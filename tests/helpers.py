"""Test helpers for the live system: isolated namespaces, free ports, profiles, processes.

Every integration test gets its own namespace and its own router port, so tests (and the
engineers running them at once on one machine) never see each other's traffic: multicast
scouting is off and the only meeting point is the test's router endpoint on loopback.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Callable

import yaml

REPO_ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now (bind to 0, read, release)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def unique_namespace(prefix: str = "t") -> str:
    return f"{prefix}{uuid.uuid4().hex[:10]}"


def profile_dict(namespace: str, port: int, services: dict[str, Any] | None = None, **sections: Any) -> dict[str, Any]:
    """A loopback test profile: peer mode, multicast off, router at tcp/127.0.0.1:<port>."""
    raw: dict[str, Any] = {
        "namespace": namespace,
        "zenoh": {"mode": "peer", "router": f"tcp/127.0.0.1:{port}", "listen": ["tcp/127.0.0.1:0"], "multicast": False},
        "scenes": [{"id": "s0", "persons": ["p0", "p1"]}],
        "robot": {"name": "tiago_dual", "stands_in_for": "p1"},
        "services": services if services is not None else {"router": {}},
    }
    raw.update(sections)
    return raw


def write_profile(directory: Path, namespace: str, port: int, services: dict[str, Any] | None = None,
                  name: str = "profile.yaml", **sections: Any) -> Path:
    path = Path(directory) / name
    path.write_text(yaml.safe_dump(profile_dict(namespace, port, services, **sections), sort_keys=False))
    return path


def cli_command(*args: str) -> list[str]:
    """The ``echo-hri`` CLI run by this interpreter (works without the console script on PATH)."""
    return [sys.executable, "-c", "from services.cli import main; main()", *args]


class ServiceProcess:
    """A spawned ``echo-hri ...`` process whose output goes to a log file for post-mortems."""

    def __init__(self, args: list[str], log_path: Path, env: dict[str, str] | None = None) -> None:
        self.args = args
        self.log_path = Path(log_path)
        self._log = open(self.log_path, "wb")
        full_env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        self.proc = subprocess.Popen(cli_command(*args), cwd=REPO_ROOT, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=full_env, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def signal(self, sig: int) -> None:
        if self.alive():
            os.kill(self.proc.pid, sig)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM, wait, then SIGKILL; returns the exit code."""
        if self.alive():
            self.signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.proc.wait(5)
        self._log.close()
        return self.proc.returncode


def spawn_service(service: str, profile: Path, log_dir: Path, *extra: str) -> ServiceProcess:
    return ServiceProcess(["run", service, "--profile", str(profile), *extra], Path(log_dir) / f"{service}.log")


def wait_until(pred: Callable[[], Any], timeout: float, interval: float = 0.05, what: str = "condition") -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:.1f}s waiting for {what}")


class Probe:
    """A test-side zenoh peer that records decoded messages per key expression."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps("peer"))
        cfg.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("timestamping/enabled", "true")
        self.session = zenoh.open(cfg)
        self._lock = threading.Lock()
        self._subs: list[Any] = []
        self.messages: dict[str, list[tuple[str, Any, int]]] = {}

    def collect(self, key: str, cls: type | None = None) -> list[tuple[str, Any, int]]:
        """Start recording (key, message, receive_time_ns) for ``key``; returns the live list."""
        from protocol import keys
        from protocol.codec import MESSAGE_FOR_KIND, decode

        bucket = self.messages.setdefault(key, [])

        def on_sample(sample: Any) -> None:
            t = time.time_ns()
            k = str(sample.key_expr)
            msg = decode(cls or MESSAGE_FOR_KIND[keys.parse(k).kind], sample.payload.to_bytes())
            with self._lock:
                bucket.append((k, msg, t))

        self._subs.append(self.session.declare_subscriber(key, on_sample))
        return bucket

    def alive_tokens(self, key: str) -> set[str]:
        """Key expressions of liveliness tokens alive now under ``key``."""
        replies = self.session.liveliness().get(key, timeout=1.0)
        return {str(r.ok.key_expr) for r in replies if r.ok is not None}

    def wait_alive(self, key: str, names: set[str], timeout: float = 30.0) -> set[str]:
        """Last key chunks of the tokens under ``key`` once they include ``names`` (a reply can
        miss the 1 s query on a loaded machine: ask again rather than fail)."""
        def alive() -> set[str] | None:
            got = {k.rsplit("/", 1)[-1] for k in self.alive_tokens(key)}
            return got if names <= got else None

        return wait_until(alive, timeout, what=f"liveliness tokens {sorted(names)} under {key}")

    def put(self, key: str, msg: Any) -> None:
        from protocol.codec import encode

        self.session.put(key, encode(msg))

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self.session.close()


def open_router(port: int) -> Any:
    """An in-process zenoh router on tcp/127.0.0.1:<port> (cheaper than a process in unit tests)."""
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("router"))
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("timestamping/enabled", "true")
    return zenoh.open(cfg)


TINY_ECHO = {"d_model": 32, "n_heads": 2, "n_self_layers": 1, "n_temporal_mlp": 1, "n_refine": 1}


def tiny_echo_checkpoint(path: Path, seed: int = 0) -> Path:
    """A real (untrained, small) ECHO checkpoint with text conditioning on.

    The decoder's zero-initialised output layer gets small random weights so the network's
    output depends on its inputs (observed motion and intent), as a trained one does.
    """
    import torch

    from echo_model.forecast import checkpoint as ckpt_io

    cfg = ckpt_io.make_config("echo", dict(TINY_ECHO))
    torch.manual_seed(seed)
    model = ckpt_io.build_model("echo", cfg)
    torch.nn.init.normal_(model.decoder.net[-1].weight, std=0.05)
    ck = ckpt_io.Checkpoint(kind="echo", config=cfg, state_dict=model.state_dict(), data=["synthetic"], metrics={})
    return ckpt_io.save(Path(path), ck)


def tiny_retarget_checkpoint(path: Path, robot: str = "tiago_dual", seed: int = 0) -> Path:
    """A real (untrained, small) shared-space checkpoint for ``robot``."""
    import torch

    from echo_model.retarget import checkpoint as rck
    from echo_model.retarget.model import SharedSpace, SharedSpaceConfig
    from echo_model.robots.registry import get_robot

    rm = get_robot(robot)
    torch.manual_seed(seed)
    m = SharedSpace(SharedSpaceConfig(latent_dim=8, hidden=16, layers=1, robots={rm.name: rm.num_joints}))
    m.set_robot_limits(rm.name, rm.lower, rm.upper)
    table = {rm.name: {"joint_names": list(rm.joint_names), "lower": rm.lower.tolist(), "upper": rm.upper.tolist()}}
    return rck.save(Path(path), m.eval(), table, {"command": "tests.helpers.tiny_retarget_checkpoint"})


TOY_ROBOT = "toy"  # a five-joint robot of the toy shared space below


def toy_shared_space() -> Any:
    """A small untrained shared space with one five-joint robot, limits ±1 (shared-forecaster tests)."""
    import numpy as np
    import torch

    from echo_model.retarget.model import SharedSpace, SharedSpaceConfig

    torch.manual_seed(0)
    m = SharedSpace(SharedSpaceConfig(latent_dim=6, hidden=16, layers=1, robots={TOY_ROBOT: 5}))
    m.set_robot_limits(TOY_ROBOT, -np.ones(5, np.float32), np.ones(5, np.float32))
    return m.eval()


def two_people_facing(to: int, b: int = 2, wave: bool = False) -> Any:
    """(B, 2, To, 22, 3): two people facing each other (left is +x, so each has a facing), random
    limbs, drifting; ``wave`` adds a per-joint sine so the motion is not linear."""
    import torch

    g = torch.Generator().manual_seed(1)
    x = 0.3 * torch.randn(b, 2, 1, 22, 3, generator=g).expand(-1, -1, to, -1, -1).clone()
    x[..., 1] += torch.linspace(0, 1.6, 22)
    x[..., 1, 0], x[..., 2, 0], x[..., 16, 0], x[..., 17, 0] = 0.15, -0.15, 0.2, -0.2
    x[:, 1, ..., 0] *= -1
    x[:, 1, ..., 2] += 1.5
    t = torch.arange(to, dtype=torch.float32)[:, None, None]
    out = x + 0.01 * t
    if wave:
        out = out + 0.05 * torch.sin(0.3 * t + torch.arange(22, dtype=torch.float32)[:, None])
    return out


class ToyWindows:
    """The four fields of :class:`echo_model.data.windows.Windows` that shared training reads,
    from (B, 2, 15 + H, 22, 3) poses: the first 15 frames observed, every joint valid."""

    def __init__(self, poses: Any) -> None:
        import numpy as np

        self.obs, self.fut = poses[:, :, :15].numpy(), poses[:, :, 15:].numpy()
        self.obs_valid, self.fut_valid = np.ones(self.obs.shape[:-1], bool), np.ones(self.fut.shape[:-1], bool)

    def __len__(self) -> int:
        return len(self.obs)
