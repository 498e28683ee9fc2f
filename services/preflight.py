"""Checks a profile against this host before anything is spawned.

Why: a profile that can never work (unknown robot, busy router port, ``device: cuda`` without a
GPU, a missing replay file or secret, a broken checkpoint) would otherwise restart-loop with
tracebacks. ``preflight`` finds every such problem of the services this host starts and raises
them together as one ``PreflightError`` (``file: key: problem`` per line).
"""

from __future__ import annotations

import glob
import os
import socket
from pathlib import Path
from typing import Callable, Iterable

from services.profile import (
    ForecastConfig,
    IngestConfig,
    Profile,
    ProfileError,
    RetargetConfig,
    RobotSection,
)


class PreflightError(ProfileError):
    """The profile is valid but cannot run on this host; one line per problem."""


def preflight(profile: Profile, names: Iterable[str]) -> None:
    """Raise ``PreflightError`` listing every problem of the services ``names`` on this host."""
    names = list(names)
    problems: list[tuple[str, str]] = []
    checks: list[Callable[[Profile, list[str]], Iterable[tuple[str, str]]]] = [
        _ports, _secrets, _robot, _devices, _sources, _checkpoints]
    for check in checks:
        problems.extend(check(profile, names))
    if problems:
        raise PreflightError(profile.path, *problems[0], more=problems[1:])


def _kinds(profile: Profile, names: list[str]) -> set[str]:
    return {profile.services[n].kind for n in names if n in profile.services}


def endpoint_busy(endpoint: str) -> str | None:
    """Why ``tcp/host:port`` (or udp) cannot be listened on here, or None when it can."""
    proto, _, addr = endpoint.partition("/")
    if proto not in ("tcp", "udp", "tls", "quic"):
        return None
    host, _, port = addr.rpartition(":")
    try:
        port_n = int(port.split("#")[0])
    except ValueError:
        return None
    if port_n == 0:
        return None
    kind = socket.SOCK_DGRAM if proto in ("udp", "quic") else socket.SOCK_STREAM
    family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
    with socket.socket(family, kind) as s:
        # As zenoh binds (SO_REUSEADDR): a port held only by closing connections (TIME_WAIT) is
        # free for it; one with a listener on it is not.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host.strip("[]"), port_n))
        except OSError as exc:
            return exc.strerror or str(exc)
    return None


def _ports(profile: Profile, names: list[str]) -> Iterable[tuple[str, str]]:
    if "router" in _kinds(profile, names) and profile.zenoh.router:
        why = endpoint_busy(profile.zenoh.router)
        if why:
            yield "zenoh.router", (f"{profile.zenoh.router} cannot be listened on here ({why}): another router "
                                   f"or deployment owns the port")
    fixed = [e for e in profile.zenoh.listen if not e.rstrip("/").endswith(":0")]
    for i, ep in enumerate(fixed):
        why = endpoint_busy(ep)
        if why:
            yield f"zenoh.listen[{i}]", f"{ep} cannot be listened on here ({why})"
        elif len([n for n in names if profile.services[n].kind != "router"]) > 1:
            yield f"zenoh.listen[{i}]", f"{ep} is a fixed port but {len(names)} processes start here (use port 0)"


_FILE_KEYS = ("certificate", "private_key", "_file", "_path")


def _secrets(profile: Profile, names: list[str]) -> Iterable[tuple[str, str]]:
    """Passwords and TLS files every process of this host will read, after ${ENV}/{service}."""
    from services.runtime import _expand, zenoh_config

    seen: set[str] = set()
    for name in names:
        role = "router" if profile.services[name].kind == "router" else "service"
        try:
            zenoh_config(profile.zenoh, role, service=name)
        except ValueError as exc:
            key, _, why = str(exc).partition(": ")
            if str(exc) not in seen:
                seen.add(str(exc))
                yield key, why or str(exc)
            continue
        layers = [("zenoh.config", profile.zenoh.config)]
        if role == "router":
            layers.append(("zenoh.router_config", profile.zenoh.router_config))
        for where, mapping in layers:
            for path, value in mapping.items():
                if isinstance(value, str) and any(path.endswith(k) or k in path.rsplit("/", 1)[-1] for k in _FILE_KEYS):
                    file = _expand(value, name, f"{where}.{path}")
                    if not Path(file).is_file() and file not in seen:
                        seen.add(file)
                        yield f"{where}.{path}", f"{file}: no such file (service {name})"


def _robot(profile: Profile, names: list[str]) -> Iterable[tuple[str, str]]:
    shared = any(isinstance(profile.services[n], ForecastConfig) and profile.services[n].hri == "shared"
                 for n in names if n in profile.services)
    if not (shared or _kinds(profile, names) & {"retarget", "smooth", "sim", "ros2"}):
        return
    from echo_model.robots import get_robot

    for where, robot in _robot_keys(profile):
        try:
            get_robot(robot.name, robot.urdf)
        except Exception as exc:  # unknown name, URDF not found or broken: each says what
            yield f"{where}.urdf" if robot.urdf and "unknown robot" not in str(exc) else f"{where}.name", _one_line(exc)


def _robot_keys(profile: Profile) -> list[tuple[str, RobotSection]]:
    """(profile key, robot) of each robot: ``robot`` for the one-robot form, else ``robots[i]``."""
    many = "robots" in profile.raw
    return [(f"robots[{i}]" if many else "robot", r) for i, r in enumerate(profile.robots)]


def _devices(profile: Profile, names: list[str]) -> Iterable[tuple[str, str]]:
    for name in names:
        cfg = profile.services[name]
        if isinstance(cfg, ForecastConfig):
            why = device_problem(cfg.device)
            if why:
                yield f"services.{name}.device", why


def device_problem(device: str) -> str | None:
    """Why torch cannot use ``device`` on this host (None when it can)."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError):
        return f"a torch device like cpu or cuda:0, got {device!r}"
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            return f"{device!r} requested but this host has no usable CUDA GPU (torch.cuda.is_available() is False)"
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            return f"{device!r} requested but this host has {torch.cuda.device_count()} CUDA device(s)"
    elif dev.type == "mps" and not torch.backends.mps.is_available():
        return f"{device!r} requested but MPS is not available here"
    elif dev.type not in ("cpu", "cuda", "mps"):
        return f"cpu or cuda[:N], got {device!r}"
    return None


def _sources(profile: Profile, names: list[str]) -> Iterable[tuple[str, str]]:
    from echo_model.data.spec import SpecError, parse, shared_dir

    for name in names:
        cfg = profile.services[name]
        if not isinstance(cfg, IngestConfig):
            continue
        key = f"services.{name}.source"
        source = cfg.source.strip()
        if source == "external":
            continue
        if source.startswith("camera:"):
            target = source[len("camera:"):].split("?")[0]
            dev = f"/dev/video{target}" if target.isdigit() else target
            if not Path(dev).exists():
                yield key, f"{source!r}: {dev} does not exist"
            continue
        for spec in (s for s in source.split(";") if s.strip()):
            try:
                parsed = parse(spec)
            except SpecError as exc:
                yield key, f"{exc.spec}: {exc.reason}"
                continue
            for target in (t for t in parsed.target.split(",") if t.strip()):
                if not _exists(target.strip(), shared_dir()):
                    yield key, f"{spec!r}: {target.strip()} does not exist"


def _exists(target: str, shared: Path) -> bool:
    for base in (Path.cwd(), shared):
        path = Path(os.path.expanduser(target))
        path = path if path.is_absolute() else base / path
        if path.exists() or glob.glob(str(path)):
            return True
    return False


def _checkpoints(profile: Profile, names: list[str]) -> Iterable[tuple[str, str]]:
    for name in names:
        cfg = profile.services[name]
        key = f"services.{name}.checkpoint"
        try:
            if isinstance(cfg, ForecastConfig):
                from echo_model.forecast import checkpoint as ckpt_io

                ckpt_io.load(ckpt_io.DEFAULT_ECHO if cfg.checkpoint in ("", "default") else cfg.checkpoint)
                if cfg.hri == "shared" and profile.robot is not None:
                    yield from _shared_checkpoints(profile, name, cfg)
            elif isinstance(cfg, RetargetConfig):
                from echo_model.retarget import checkpoint as rt_ckpt

                _, robots, _ = rt_ckpt.load(None if cfg.checkpoint in ("", "default") else cfg.checkpoint)
                missing = [r.name for r in profile.robots if r.name not in robots]
                if missing:
                    yield key, f"a checkpoint trained for {', '.join(missing)} (it has {sorted(robots)})"
        except Exception as exc:  # CheckpointError or whatever torch raised for the file
            yield key, _one_line(exc)


def _shared_checkpoints(profile: Profile, name: str, cfg: ForecastConfig) -> Iterable[tuple[str, str]]:
    """``hri: shared``: the shared space has the robot, the shared-space ECHO fits its human side."""
    from echo_model.retarget import shared_train
    from echo_model.retarget.retargeter import Retargeter

    try:
        rt = Retargeter.load(None if cfg.space_checkpoint in ("", "default") else cfg.space_checkpoint,
                             robot=profile.robot.name, robot_path=profile.robot.urdf)
    except Exception as exc:
        yield f"services.{name}.space_checkpoint", _one_line(exc)
        return
    try:
        shared_train.load(None if cfg.shared_checkpoint in ("", "default") else cfg.shared_checkpoint, rt.model)
    except Exception as exc:
        yield f"services.{name}.shared_checkpoint", _one_line(exc)


def _one_line(exc: BaseException) -> str:
    text = exc.args[0] if isinstance(exc, KeyError) and type(exc).__str__ is KeyError.__str__ and exc.args else str(exc)
    return " ".join(str(text).split())
