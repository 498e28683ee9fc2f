"""``echo-hri run | launch | demo | intent``: the live system from the command line."""

from __future__ import annotations

import importlib
import logging
from pathlib import Path
from typing import Optional

import typer

log = logging.getLogger("echo.cli")

REPO_ROOT = Path(__file__).resolve().parents[2]
DEMO_PROFILE = REPO_ROOT / "deploy" / "demo.yaml"

# kind -> module exposing run(profile, name, duration_s=None)
SERVICE_MODULES = {
    "router": "services.router",
    "ingest": "services.ingest",
    "forecast": "services.forecast",
    "retarget": "services.retarget",
    "smooth": "services.smooth",
    "recorder": "services.recorder",
    "sim": "services.sim",
    "ros2": "services.ros2.bridge",
}


def _fail(msg: str) -> None:
    typer.echo("\n".join(f"error: {line}" for line in msg.splitlines()), err=True)
    raise typer.Exit(2)


def _load(profile: Path, overrides: list[str]):
    from services.profile import ProfileError, load_profile

    try:
        return load_profile(profile, overrides)
    except ProfileError as exc:
        _fail(str(exc))


def _positive(duration: float | None) -> None:
    if duration is not None and not duration > 0:
        _fail(f"--duration: a positive number of seconds, got {duration:g}")


def run_service(service: str, profile_path: Path, overrides: list[str], duration: float | None) -> None:
    """Resolve a profile entry to its kind's module and run it in this process."""
    from services.runtime import configure_logging

    configure_logging(service)
    _positive(duration)
    profile = _load(profile_path, overrides)
    base = service.removesuffix("_standby")
    if service not in profile.services and getattr(profile.services.get(base), "standby", False):
        from services import forecast  # <name>_standby: the hot standby of forecast entry <name>

        forecast.run(profile, base, duration, standby=True)
        return
    if service not in profile.services:
        if service == "router" and profile.zenoh.router:
            kind = "router"  # a router needs no options: its endpoint is zenoh.router
        else:
            _fail(f"{profile_path}: services.{service}: no such service (profile has {sorted(profile.services)})")
    else:
        kind = profile.services[service].kind
    if kind == "monitor":
        from services import monitor

        monitor.run(profile, duration_s=duration, live=False)
        return
    module_name = SERVICE_MODULES.get(kind)
    if module_name is None:
        _fail(f"{profile_path}: services.{service}: unknown service kind {kind!r} (known: {sorted(SERVICE_MODULES)})")
    importlib.import_module(module_name).run(profile, service, duration)


def _exit_now() -> None:
    """Exit 0 without the interpreter's teardown. Why: a service has closed its session and its
    files when ``run`` returns, but the native teardown of the sentence encoder and ONNX Runtime
    then takes another 1-3.5 s (measured on the forecast worker), which every stop, restart and
    standby handover would wait for."""
    import os
    import sys

    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _busy_tcp_endpoint(endpoint: str | None) -> bool:
    """True when ``tcp/host:port`` cannot be bound here (someone listens on it)."""
    import socket

    if not endpoint or not endpoint.startswith("tcp/"):
        return False
    host, _, port = endpoint[4:].rpartition(":")
    with socket.socket() as s:
        try:
            s.bind((host.strip("[]"), int(port)))
        except OSError:
            return True
    return False


def register(app: typer.Typer) -> None:
    @app.command("run")
    def run_cmd(
        service: str = typer.Argument(..., help="Service entry of the profile (router, ingest, forecast, ...)."),
        profile: Path = typer.Option(..., "--profile", "-p", help="Deploy profile YAML."),
        set_: list[str] = typer.Option([], "--set", help="Override a profile key: a.b=value (YAML-typed)."),
        duration: Optional[float] = typer.Option(None, "--duration", help="Stop after S seconds."),
    ) -> None:
        """Run one service of a profile in this process (what the launcher starts)."""
        run_service(service, profile, set_, duration)
        _exit_now()

    @app.command("launch")
    def launch_cmd(
        profile: Path = typer.Argument(..., help="Deploy profile YAML, or a name in deploy/ (demo, jvrc1, ...)."),
        set_: list[str] = typer.Option([], "--set", help="Override a profile key: a.b=value (YAML-typed)."),
        duration: Optional[float] = typer.Option(None, "--duration", help="Stop everything after S seconds (with --summary: S seconds after all services are up)."),
        host: Optional[str] = typer.Option(None, "--host", help="Start only the services `hosts.<HOST>` lists."),
        summary: bool = typer.Option(False, "--summary", help="End with stage latencies and forecast accuracy."),
    ) -> None:
        """Start every service of a profile as its own process; restart crashes; stop on Ctrl-C."""
        from services.launch import run_with_summary

        _positive(duration)
        _load(profile, set_)  # a bad profile fails here with file/key/expectation
        run_with_summary(profile, set_, duration, host, summary=summary)

    @app.command("demo")
    def demo_cmd(
        duration: float = typer.Option(20.0, "--duration", help="Seconds to run once every service is up."),
        set_: list[str] = typer.Option([], "--set", help="Override a key of deploy/demo.yaml."),
    ) -> None:
        """Synthetic two-person scene → forecast → retarget TIAGo++ → smooth, recorded; then a summary."""
        from services.launch import run_with_summary

        _positive(duration)
        if not DEMO_PROFILE.is_file():
            _fail(f"{DEMO_PROFILE}: the demo profile is missing from this installation")
        prof = _load(DEMO_PROFILE, set_)
        busy = _busy_tcp_endpoint(prof.zenoh.router)
        if busy:
            # Another deployment owns the port: a private router port keeps this demo apart
            # (multicast is off, so processes only meet through their own router).
            port = _free_port()
            log.warning("%s is in use (another demo?): using tcp/127.0.0.1:%d for this one", prof.zenoh.router, port)
            set_ = [*set_, f"zenoh.router=tcp/127.0.0.1:{port}"]
        run_with_summary(DEMO_PROFILE, set_, duration, None, summary=True)

    @app.command("intent")
    def intent_cmd(
        text: str = typer.Argument(..., help='What the people are about to do, e.g. "shake hands" ("" clears).'),
        scene: Optional[str] = typer.Option(None, "--scene", help="Scene id (default: the profile's first)."),
        profile: Path = typer.Option(DEMO_PROFILE, "--profile", "-p", help="Deploy profile YAML."),
        set_: list[str] = typer.Option([], "--set", help="Override a profile key: a.b=value."),
        wait: float = typer.Option(2.0, "--wait", help="Seconds to wait, before publishing, for the forecast worker (its forecasts reaching us)."),
        timeout: float = typer.Option(5.0, "--timeout", min=0.0, help="Seconds to wait for a forecast that carries "
                                      "the intent (0: publish and return)."),
    ) -> None:
        """Publish a text intent for a scene and wait until a forecast carries it; print how long that took."""
        from services.intent import apply_intent

        prof = _load(profile, set_)
        scene_id = scene or prof.scenes[0].id
        if scene_id not in prof.scene_ids():
            _fail(f"--scene {scene_id!r}: not a scene of {profile} ({prof.scene_ids()[:8]})")
        result = apply_intent(prof, scene_id, text, timeout_s=timeout, wait_s=wait)
        typer.echo(result.line(timeout))
        if timeout > 0 and not result.applied:
            raise typer.Exit(1)
