"""``echo-hri render`` and ``echo-hri export-foxglove``: looking at recordings.

Heavy imports (cv2, torch, foxglove schemas) happen inside the commands so ``--help`` stays instant.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import typer

log = logging.getLogger("echo_hri.viz")


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"{text!r} is not WIDTHxHEIGHT (e.g. 960x540)", param_hint="--size") from None
    if w < 64 or h < 64 or w > 4096 or h > 4096:
        raise typer.BadParameter(f"{w}x{h}: each side must be within 64..4096", param_hint="--size")
    return w, h


def register(app: typer.Typer) -> None:
    @app.command()
    def render(
        file: Path = typer.Argument(..., help="Recording (.mcap) to render; a truncated one renders what is readable."),
        out: Path = typer.Option(..., "-o", "--out", help="Output video: .mp4 (H.264) or .gif."),
        scene: Optional[str] = typer.Option(None, "--scene", help="Scene to show (default: the first with people)."),
        fps: Optional[float] = typer.Option(None, "--fps", min=0.1, help="Output frame rate (default 30 mp4, 15 gif)."),
        size: Optional[str] = typer.Option(None, "--size", help="Frame size WIDTHxHEIGHT (default 960x540 mp4, "
                                           "480x270 gif)."),
        truth: bool = typer.Option(False, "--truth", help="Overlay the recorded future (ground truth) of each "
                                   "forecast and print its error per frame."),
        robot: Optional[str] = typer.Option(None, "--robot", help="Robot to draw (default: the recording's)."),
        no_robot: bool = typer.Option(False, "--no-robot", help="Do not draw the robot."),
        robot_person: Optional[str] = typer.Option(None, "--robot-person", help="Person the robot stands in for "
                                                   "(default: the person of its JointTargets)."),
        robot_path: Optional[Path] = typer.Option(None, "--robot-path", help="Extra URDF search folder."),
        azimuth: float = typer.Option(25.0, "--azimuth", help="Camera turn from square-on to the line between "
                                      "the people, degrees."),
        elevation: float = typer.Option(8.0, "--elevation", help="Camera tilt down, degrees."),
        max_frames: Optional[int] = typer.Option(None, "--max-frames", min=1, help="Stop after N frames."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    ) -> None:
        """Render skeletons, forecasts, robot, time and intent of a recording to a video."""
        import torch

        from echo_model.progress import Progress
        from echo_model.recording_io import RecordingError
        from echo_model.viz.render import RenderOptions, render as render_file
        from echo_model.viz.timeline import TimelineError
        from echo_model.viz.video import VideoError

        torch.set_num_threads(1)
        width, height = _size(size or ("480x270" if out.suffix.lower() == ".gif" else "960x540"))
        opts = RenderOptions(
            fps=fps, width=width, height=height, scene=scene, robot="" if no_robot else robot,
            robot_person=robot_person, robot_search_path=robot_path, azimuth_deg=azimuth,
            elevation_deg=elevation, max_frames=max_frames, truth=truth,
        )
        try:
            report = render_file(file, out, opts, progress=Progress(quiet=quiet))
        except (RecordingError, TimelineError, VideoError) as exc:
            typer.echo(f"render: {exc}", err=True)
            raise typer.Exit(2) from None
        typer.echo(f"{report.path}: {report.frames} frames, {report.duration_s:.2f} s at {report.fps:g} fps, "
                   f"{width}x{height}, {report.size_bytes / 1e6:.1f} MB; scene {report.scene}, persons "
                   f"{', '.join(report.persons) or '-'}, {report.forecasts_shown} forecasts, robot {report.robot or '-'}")
        if report.mean_error_mm:
            typer.echo("forecast error vs the recorded future (mean over frames): " + ", ".join(
                f"+{k:g} s {v:.0f} mm" for k, v in report.mean_error_mm.items()))
        for note in report.notes:
            typer.echo(f"note: {note}")

    @app.command("export-foxglove")
    def export_foxglove(
        src: Path = typer.Argument(..., help="Recording (.mcap) to convert."),
        dst: Path = typer.Argument(..., help="Output .mcap for Foxglove."),
        robot_path: Optional[Path] = typer.Option(None, "--robot-path", help="Extra URDF search folder."),
        no_copy: bool = typer.Option(False, "--no-copy", help="Write only the foxglove.* topics, not the originals."),
        tf_rate: float = typer.Option(30.0, "--tf-rate", min=0.1, help="Robot /tf rate in Hz (commands are thinned)."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    ) -> None:
        """Write skeletons/forecasts as foxglove.SceneUpdate and the robot as /tf + JointStates."""
        import torch

        from echo_model.progress import Progress
        from echo_model.recording_io import RecordingError
        from echo_model.viz.timeline import TimelineError
        from echo_model.viz.foxglove import export_foxglove as export

        torch.set_num_threads(1)
        try:
            report = export(src, dst, robot_search_path=robot_path, copy_original=not no_copy, tf_rate_hz=tf_rate,
                            progress=Progress(quiet=quiet))
        except (RecordingError, TimelineError, ValueError) as exc:
            typer.echo(f"export-foxglove: {exc}", err=True)
            raise typer.Exit(2) from None
        typer.echo(f"{report.path}: {report.copied} original messages copied")
        for topic, n in sorted(report.per_topic.items()):
            typer.echo(f"  {topic}: {n}")
        for note in report.notes:
            typer.echo(f"note: {note}")

    @app.command("foxglove-bridge")
    def foxglove_bridge(
        profile: Path = typer.Option(..., "--profile", "-p", help="Deploy profile whose namespace and zenoh to bridge."),
        set_: list[str] = typer.Option([], "--set", help="Override a profile key: a.b=value."),
        host: str = typer.Option("127.0.0.1", "--host", help="Address the WebSocket server binds to."),
        port: int = typer.Option(8765, "--port", min=0, max=65535, help="WebSocket port (0 = any free port)."),
        duration: Optional[float] = typer.Option(None, "--duration", help="Stop after S seconds."),
        robot_path: Optional[Path] = typer.Option(None, "--robot-path", help="Extra URDF search folder."),
        tf_rate: float = typer.Option(30.0, "--tf-rate", min=0.1, help="Robot /tf rate in Hz."),
    ) -> None:
        """Serve a namespace live to Foxglove over WebSocket (ws://HOST:PORT)."""
        import torch

        from services.foxglove_bridge import run_bridge
        from services.profile import ProfileError, load_profile

        torch.set_num_threads(1)
        try:
            prof = load_profile(profile, set_)
        except ProfileError as exc:
            raise typer.BadParameter(str(exc), param_hint="--profile") from None
        try:
            sent = run_bridge(prof, host, port, duration, robot_search_path=robot_path, tf_rate_hz=tf_rate)
        except RuntimeError as exc:
            typer.echo(f"foxglove-bridge: {exc}", err=True)
            raise typer.Exit(2) from None
        typer.echo(f"foxglove-bridge: sent {sent} messages")
