"""Robot config files: which URDF, which joints to retarget, which links play which body part.

A config is a small YAML file (see ``configs/tiago_dual.yaml``); adding a robot needs no code.
Parsing is strict: every problem names the file and the key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


class RobotConfigError(ValueError):
    """A robot config file is malformed; the message names the file and the key."""

    def __init__(self, source: str, key: str, problem: str) -> None:
        super().__init__(f"robot config {source}: {key}: {problem}")
        self.source = source
        self.key = key


@dataclass(frozen=True)
class SideLinks:
    shoulder: str
    elbow: str
    wrist: str


@dataclass(frozen=True)
class RobotLinks:
    """Links standing in for human body parts (for pose semantics and drawing)."""

    torso: str
    head: str
    left: SideLinks
    right: SideLinks

    def semantic(self) -> tuple[str, ...]:
        """Fixed order used by FK-based semantics: torso, head, L sh/el/wr, R sh/el/wr."""
        return (self.torso, self.head, self.left.shoulder, self.left.elbow, self.left.wrist,
                self.right.shoulder, self.right.elbow, self.right.wrist)


@dataclass(frozen=True)
class RobotConfig:
    name: str
    urdf: tuple[str, ...]
    joints: tuple[str, ...]
    links: RobotLinks
    root_to_body: np.ndarray  # (3, 3): body (x=left, y=up, z=forward) = R @ root vector
    description: str = ""
    source: str = "<memory>"
    # Joint groups: ros2_control controller name -> its joints (a partition of ``joints``); the
    # ROS 2 bridge commands one group per controller, summaries report per group.
    controllers: dict[str, tuple[str, ...]] | None = None

    def joint_groups(self) -> dict[str, tuple[str, ...]]:
        """The controllers, or one group ``all`` of every joint where the config names none."""
        return dict(self.controllers) if self.controllers else {"all": self.joints}


def _need(d: dict, key: str, source: str, kind: type | tuple[type, ...], where: str = "") -> Any:
    full = f"{where}{key}"
    if key not in d:
        raise RobotConfigError(source, full, "missing")
    val = d[key]
    if not isinstance(val, kind):
        raise RobotConfigError(source, full, f"expected {kind}, got {type(val).__name__} {val!r}")
    return val


def _frame(raw: dict | None, source: str) -> np.ndarray:
    raw = raw or {"forward": "+x", "left": "+y", "up": "+z"}
    rows = []
    for key in ("left", "up", "forward"):
        axis = str(_need(raw, key, source, str, "frame.")).strip().lower()
        if axis not in AXES:
            raise RobotConfigError(source, f"frame.{key}", f"{axis!r} is not one of {sorted(AXES)}")
        rows.append(AXES[axis])
    r = np.array(rows, dtype=np.float64)
    if abs(np.linalg.det(r) - 1.0) > 1e-9:
        raise RobotConfigError(source, "frame", f"axes {raw} do not form a right-handed frame")
    return r


def parse_config(data: Any, source: str = "<memory>") -> RobotConfig:
    """Validate a loaded YAML mapping into a :class:`RobotConfig`."""
    if not isinstance(data, dict):
        raise RobotConfigError(source, "<top>", f"expected a mapping, got {type(data).__name__}")
    name = _need(data, "name", source, str)
    urdf = data.get("urdf")
    if isinstance(urdf, str):
        urdf = [urdf]
    if not isinstance(urdf, list) or not urdf or not all(isinstance(u, str) for u in urdf):
        raise RobotConfigError(source, "urdf", "expected a path or a non-empty list of paths")
    joints = _need(data, "joints", source, list)
    if not joints or not all(isinstance(j, str) for j in joints):
        raise RobotConfigError(source, "joints", "expected a non-empty list of joint names")
    if len(set(joints)) != len(joints):
        dup = sorted({j for j in joints if joints.count(j) > 1})
        raise RobotConfigError(source, "joints", f"duplicate joint names {dup}")
    links_raw = _need(data, "links", source, dict)
    sides = {}
    for side in ("left", "right"):
        s = _need(links_raw, side, source, dict, "links.")
        sides[side] = SideLinks(*(_need(s, k, source, str, f"links.{side}.") for k in ("shoulder", "elbow", "wrist")))
    links = RobotLinks(_need(links_raw, "torso", source, str, "links."), _need(links_raw, "head", source, str, "links."),
                       sides["left"], sides["right"])
    return RobotConfig(name=name, urdf=tuple(urdf), joints=tuple(joints), links=links,
                       root_to_body=_frame(data.get("frame"), source),
                       description=str(data.get("description", "")), source=source,
                       controllers=_controllers(data.get("controllers"), joints, source))


def _controllers(raw: Any, joints: list[str], source: str) -> dict[str, tuple[str, ...]] | None:
    """``controllers: {name: [joint, ...]}``: every retargeted joint in exactly one group."""
    if raw is None:
        return None
    if not isinstance(raw, dict) or not raw:
        raise RobotConfigError(source, "controllers", "expected a mapping {controller: [joint, ...]}")
    out: dict[str, tuple[str, ...]] = {}
    seen: list[str] = []
    for name, group in raw.items():
        if not isinstance(group, list) or not group or not all(isinstance(j, str) for j in group):
            raise RobotConfigError(source, f"controllers.{name}", "expected a non-empty list of joint names")
        unknown = [j for j in group if j not in joints]
        if unknown:
            raise RobotConfigError(source, f"controllers.{name}", f"{unknown} are not in joints")
        out[str(name)] = tuple(group)
        seen += group
    dup = sorted({j for j in seen if seen.count(j) > 1})
    missing = [j for j in joints if j not in seen]
    if dup or missing:
        raise RobotConfigError(source, "controllers", f"each joint in exactly one group (twice: {dup}, none: {missing})")
    return out


def load_config_file(path: str | Path) -> RobotConfig:
    """Read and validate one YAML robot config; a relative ``urdf`` entry that exists beside the
    file is made absolute so a config can ship next to its URDF."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise RobotConfigError(str(path), "<file>", "no such file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise RobotConfigError(str(path), "<yaml>", str(exc)) from None
    cfg = parse_config(data, str(path))
    urdf = tuple(str((path.parent / u).resolve()) if (path.parent / u).is_file() else u for u in cfg.urdf)
    return RobotConfig(cfg.name, urdf, cfg.joints, cfg.links, cfg.root_to_body, cfg.description, cfg.source,
                       cfg.controllers)
