"""``echo-hri replay``, ``recover``, ``recordings``, ``monitor``: the recordings area's commands.

zenoh and the services are imported inside the commands so ``--help`` stays instant.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import typer

log = logging.getLogger("echo_hri.recording")

DEFAULT_PROFILE = "deploy/demo.yaml"


def _profile(path: Optional[str], overrides: list[str]):
    from services.profile import ProfileError, load_profile

    chosen = path
    if chosen is None:
        repo_default = Path(__file__).resolve().parents[2] / DEFAULT_PROFILE
        chosen = DEFAULT_PROFILE if Path(DEFAULT_PROFILE).is_file() else str(repo_default)
        if not Path(chosen).is_file():
            raise typer.BadParameter(f"no --profile given and {DEFAULT_PROFILE} not found: name the profile whose "
                                     "zenoh section reaches your network", param_hint="--profile")
    try:
        return load_profile(chosen, overrides)
    except ProfileError as exc:
        raise typer.BadParameter(str(exc), param_hint="--profile") from None


def register(app: typer.Typer) -> None:
    @app.command()
    def recordings(
        paths: list[Path] = typer.Argument(None, help="Recording files or directories (default: recordings/)."),
        gap: float = typer.Option(0.5, "--gap", min=0.0, help="Report receive-time gaps longer than this (s)."),
        json_out: Optional[Path] = typer.Option(None, "--json", help="Also write the summaries as JSON here."),
    ) -> None:
        """List recordings: duration, topics, message counts, missing messages and gaps."""
        import json

        from echo_model.recording_summary import find_recordings, format_table, summarize

        files = find_recordings(list(paths or [Path("recordings")]))
        if not files:
            typer.echo("no recordings found")
            return
        summaries = [summarize(f, gap) for f in files]
        typer.echo(format_table(summaries))
        if json_out is not None:
            json_out.write_text(json.dumps([s.to_json() for s in summaries], indent=1))

    @app.command()
    def replay(
        file: Path = typer.Argument(..., help="Recording to publish (a truncated one plays what is readable)."),
        rate: float = typer.Option(1.0, "--rate", help="Speed multiplier on the recorded timing (2 = twice as fast)."),
        loop: bool = typer.Option(False, "--loop", help="Start again at the end, until Ctrl-C."),
        topics: list[str] = typer.Option([], "--topics", help="Key kinds (skeleton, forecast, intent, target, "
                                         "command, stats) or key globs ('scene/s0/**'); repeat or comma-separate. "
                                         "Default: every stream but stats."),
        namespace: Optional[str] = typer.Option(None, "--namespace", help="Publish under echo/NS/ (remaps the "
                                                "recorded echo/<ns>/ prefix; default: the profile's namespace)."),
        profile: Optional[str] = typer.Option(None, "--profile", help=f"Deploy profile (default {DEFAULT_PROFILE})."),
        set_: list[str] = typer.Option([], "--set", help="Profile override KEY=VALUE."),
        restamp: bool = typer.Option(False, "--restamp", help="Shift every time stamp in the payloads to now."),
        wait: float = typer.Option(2.0, "--wait", help="Seconds to wait for subscribers before the first message."),
        max_loops: Optional[int] = typer.Option(None, "--max-loops", min=1, help="With --loop: stop after N passes."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    ) -> None:
        """Publish a recording back over zenoh with its original timing."""
        from echo_model.progress import Progress
        from echo_model.recording_io import RecordingError
        from services import replay as replay_mod

        try:
            options = replay_mod.ReplayOptions(rate=rate, loop=loop, topics=topics or None, namespace=namespace,
                                               restamp=restamp, max_loops=max_loops)
            replay_mod.TopicFilter(options.topics)
        except ValueError as exc:
            raise typer.BadParameter(str(exc)) from None
        prof = _profile(profile, set_)
        try:
            report = replay_mod.run(file, prof, options, wait_s=wait, progress=Progress(quiet=quiet))
        except RecordingError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        typer.echo(report.summary())

    @app.command()
    def recover(
        broken: Path = typer.Argument(..., help="Truncated or corrupt recording."),
        fixed: Path = typer.Argument(..., help="Valid, indexed MCAP to write."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    ) -> None:
        """Rewrite everything readable from a broken MCAP into a valid indexed file; say what was lost."""
        from echo_model.progress import Progress
        from echo_model.recording_io import RecordingError
        from echo_model.recording_recover import recover as do_recover

        try:
            result = do_recover(broken, fixed, progress=Progress(quiet=quiet))
        except RecordingError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        typer.echo(result.summary())

    @app.command()
    def monitor(
        duration: Optional[float] = typer.Option(None, "--duration", help="Seconds, then exit (default: Ctrl-C)."),
        json_out: Optional[Path] = typer.Option(None, "--json", help="Write the final snapshot as JSON."),
        profile: Optional[str] = typer.Option(None, "--profile", help=f"Deploy profile (default {DEFAULT_PROFILE})."),
        set_: list[str] = typer.Option([], "--set", help="Profile override KEY=VALUE."),
        no_live: bool = typer.Option(False, "--no-live", help="No live table; print the final one only."),
        plot: Optional[Path] = typer.Option(None, "--plot", help="At the end, write latency over time (PNG/SVG)."),
    ) -> None:
        """Live table: per-stage latency over the last 10 s, stream rates (STALLED when silent), intents, health."""
        from rich.console import Console

        from services.monitor import render_table, run as run_monitor

        if duration is not None and duration <= 0:
            raise typer.BadParameter(f"must be > 0 s, got {duration}", param_hint="--duration")
        prof = _profile(profile, set_)
        snap = run_monitor(prof, duration, json_out, live=not no_live, plot=plot)
        if no_live:
            Console().print(render_table(snap))
