"""The ``echo-hri`` command line: a frame that mounts each area's commands.

Each area owns one module under ``services/commands/`` with a ``register(app)`` function;
heavy imports (torch, zenoh) happen inside the commands so ``--help`` stays instant.
"""

from __future__ import annotations

import importlib
import logging

import typer

from protocol.keys import KEY_TABLE

app = typer.Typer(
    name="echo-hri",
    help="ECHO-HRI: forecast two interacting people and drive a robot in the role of one of them.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Areas, in the order their commands appear in --help.
COMMAND_MODULES = (
    "services.commands.model",      # train, eval
    "services.commands.retarget",   # retarget train|eval|demo|add-robot, hri train|eval
    "services.commands.live",       # run, launch, demo, intent
    "services.commands.recording",  # replay, recover, monitor
    "services.commands.viz",        # render, export-foxglove
    "services.commands.ros2",       # export-ros2
)


@app.callback()
def _root(verbose: bool = typer.Option(False, "--verbose", "-v", help="Debug logging.")) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)s [%(name)s] %(message)s",
    )


@app.command()
def version() -> None:
    """Print the package version."""
    from importlib.metadata import PackageNotFoundError, version as pkg_version

    try:
        typer.echo(pkg_version("echo-hri"))
    except PackageNotFoundError:
        typer.echo("0.0.0+unknown")


@app.command()
def keys() -> None:
    """Print the key-expression table of the wire contract."""
    width = max(len(k) for k, *_ in KEY_TABLE)
    typer.echo(f"{'key':<{width}}  message / publisher / rate")
    for key, message, publisher, rate in KEY_TABLE:
        typer.echo(f"{key:<{width}}  {message} / {publisher} / {rate}")


def _mount() -> None:
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(app)


_mount()


# Errors that mean "this input is wrong" (they name the file/spec/key and the problem): the CLI
# prints them as one line and exits 2 instead of a traceback; --verbose keeps the traceback.
USER_ERRORS = (
    ("services.profile", "ProfileError"),  # and services.preflight.PreflightError
    ("services.launch", "LaunchError"),
    ("services.runtime", "ZenohConnectError"),
    ("echo_model.data.spec", "SpecError"),
    ("echo_model.forecast.checkpoint", "CheckpointError"),
    ("echo_model.retarget.checkpoint", "CheckpointError"),
    ("echo_model.recording_io", "RecordingError"),
    ("echo_model.robots.urdf", "RobotModelError"),
    ("echo_model.robots.config", "RobotConfigError"),
    ("echo_model.robots.search_path", "UrdfNotFoundError"),
    ("echo_model.robots.registry", "UnknownRobotError"),
    ("protocol.errors", "ProtocolError"),
)


def _user_error(exc: BaseException) -> bool:
    import sys

    classes = [getattr(sys.modules[m], n, None) for m, n in USER_ERRORS if m in sys.modules]
    return any(c is not None and isinstance(exc, c) for c in classes)


def _usage_line(exc) -> str:
    """A bad option/argument as one line (click's own words) plus where the help is."""
    where = f" (see '{exc.ctx.command_path} --help')" if getattr(exc, "ctx", None) is not None else ""
    return f"error: {' '.join(exc.format_message().split())}{where}"


def main(argv: list[str] | None = None) -> None:
    """Run the CLI; user errors (bad input, bad option) print `error: ...` on stderr, exit 2; -v keeps tracebacks."""
    import sys

    try:
        from typer._click import exceptions as cx  # typer >= 0.24 carries its own click
    except ImportError:  # pragma: no cover - older typer on plain click
        from click import exceptions as cx

    args = sys.argv[1:] if argv is None else list(argv)
    try:
        code = app(args=args, prog_name="echo-hri", standalone_mode=False)
    except cx.NoArgsIsHelpError as exc:  # rich has printed the help already; plain click returns it
        if exc.format_message().strip():
            typer.echo(exc.format_message())
        sys.exit(exc.exit_code)
    except cx.UsageError as exc:
        typer.echo(_usage_line(exc), err=True)
        sys.exit(exc.exit_code)
    except cx.ClickException as exc:  # e.g. FileError
        typer.echo(f"error: {' '.join(exc.format_message().split())}", err=True)
        sys.exit(exc.exit_code)
    except typer.Abort:
        typer.echo("aborted", err=True)
        sys.exit(130)
    except Exception as exc:
        if not _user_error(exc) or any(a in ("-v", "--verbose") for a in args):
            raise
        # KeyError's own str() is the quoted key; subclasses with a message define __str__.
        plain_key_error = isinstance(exc, KeyError) and type(exc).__str__ is KeyError.__str__
        text = exc.args[0] if plain_key_error and exc.args else str(exc)
        typer.echo("\n".join(f"error: {line}" for line in str(text).splitlines() or [""]), err=True)
        sys.exit(2)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
