"""Where robot URDFs are looked for, in one documented order.

Order (first hit wins):
1. explicit entries (deploy profile ``robot.path`` or ``--robot-path``): a URDF file or a folder;
2. ``$ECHO_ROBOT_PATH`` (folders separated by ``os.pathsep``);
3. ``<repo>/../shared/robots`` (or ``$ECHO_HRI_SHARED/robots``) when present;
4. the ``example-robot-data`` package's ``robots`` share folder when installed (TIAGo++ only).

Every config names its URDF by one or more paths *relative* to such a folder, so one folder
layout serves the shared checkout, a ROS-style install and the PyPI package alike.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

log = logging.getLogger("echo_model.robots.search_path")

ROBOT_PATH_ENV = "ECHO_ROBOT_PATH"
SHARED_ENV = "ECHO_HRI_SHARED"

PathLike = str | os.PathLike


class UrdfNotFoundError(FileNotFoundError):
    """No URDF for a robot on the search path; ``tried`` lists every file checked, in order."""

    def __init__(self, robot: str, tried: Sequence[Path]) -> None:
        lines = "\n  ".join(str(p) for p in tried) or "(search path is empty)"
        super().__init__(
            f"robot {robot!r}: no URDF found. Looked in, in order:\n  {lines}\n"
            f"Pass --robot-path DIR_OR_URDF, set ${ROBOT_PATH_ENV}, or put the robot under ../shared/robots."
        )
        self.robot = robot
        self.tried = list(tried)


def shared_robots_dir() -> Path:
    """``<repo>/../shared/robots`` (``$ECHO_HRI_SHARED/robots`` overrides the shared root)."""
    env = os.environ.get(SHARED_ENV)
    root = Path(env).expanduser() if env else Path(__file__).resolve().parents[2] / ".." / "shared"
    return (root / "robots").resolve()


def example_robot_data_dir() -> Path | None:
    """The ``robots`` folder installed by the ``example-robot-data`` wheel (cmeel layout), if any."""
    try:
        from importlib.metadata import PackageNotFoundError, distribution
    except ImportError:  # pragma: no cover - stdlib since 3.8
        return None
    try:
        dist = distribution("example-robot-data")
    except PackageNotFoundError:
        return None
    for rel in ("cmeel.prefix/share/example-robot-data/robots", "share/example-robot-data/robots"):
        p = Path(str(dist.locate_file(rel)))
        if p.is_dir():
            return p.resolve()
    return None


def _as_list(explicit: PathLike | Iterable[PathLike] | None) -> list[Path]:
    if explicit is None:
        return []
    if isinstance(explicit, (str, os.PathLike)):
        text = os.fspath(explicit)
        return [Path(p).expanduser() for p in text.split(os.pathsep) if p]
    return [Path(os.fspath(p)).expanduser() for p in explicit]


def search_dirs(explicit: PathLike | Iterable[PathLike] | None = None) -> list[Path]:
    """The search path in order: explicit entries, $ECHO_ROBOT_PATH, shared robots, example-robot-data.

    Explicit entries may be URDF files; the others are folders. Absent folders are kept in the
    list (so the error message shows them) but cost nothing.
    """
    entries = _as_list(explicit)
    entries += [Path(p).expanduser() for p in os.environ.get(ROBOT_PATH_ENV, "").split(os.pathsep) if p]
    entries.append(shared_robots_dir())
    erd = example_robot_data_dir()
    if erd is not None:
        entries.append(erd)
    return entries


def find_urdf(
    robot: str,
    candidates: Sequence[str],
    explicit: PathLike | Iterable[PathLike] | None = None,
) -> Path:
    """First existing ``dir/candidate`` on the search path; an explicit ``.urdf`` file wins outright.

    Raises :class:`UrdfNotFoundError` listing every path that was checked.
    """
    if not candidates:
        raise ValueError(f"robot {robot!r}: config lists no URDF candidates")
    tried: list[Path] = []
    for entry in search_dirs(explicit):
        if entry.suffix.lower() == ".urdf":
            tried.append(entry)
            if entry.is_file():
                return entry.resolve()
            continue
        for rel in candidates:
            p = entry / rel
            tried.append(p)
            if p.is_file():
                log.debug("robot %s: URDF %s", robot, p)
                return p.resolve()
    raise UrdfNotFoundError(robot, tried)
