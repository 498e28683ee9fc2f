"""``echo-hri export-ros2``: recordings for ROS users (``run ros2`` is a service: ``echo-hri run``)."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("export-ros2")
    def export_ros2_cmd(
        src: Path = typer.Argument(..., help="Recording (.mcap) written by the recorder."),
        dst: Path = typer.Argument(..., help="Output .mcap with ros2msg/CDR channels."),
        distro: str = typer.Option("jazzy", "--distro", help="ROS 2 distro whose message definitions to use."),
    ) -> None:
        """/joint_states, per-controller JointTrajectory commands and the retargeted targets as ROS 2 messages,
        for `ros2 bag play` and Foxglove's ROS panels."""
        from services.ros2.export import export_ros2

        report = export_ros2(src, dst, distro)
        for topic, n in sorted(report.per_topic.items()):
            typer.echo(f"{topic:<40} {n:>7}")
        typer.echo(f"wrote {report.path}" + (f" ({report.skipped} messages skipped)" if report.skipped else ""))
