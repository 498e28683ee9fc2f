"""BVH motion capture (one file per person, e.g. a two-subject CMU trial) -> intergen22.

A small self-contained parser: HIERARCHY (ROOT/JOINT/End Site, OFFSET, CHANNELS) and MOTION
(Frames, Frame Time, one row of channel values per frame), then forward kinematics with each
joint's Euler channels composed in the order the file declares them (``Zrotation Xrotation
Yrotation`` -> R = Rz @ Rx @ Ry, degrees). Positions are scaled to metres with ``scale``
(CMU: 0.056444 m per unit) and are Y up as BVH usually is (``up=z`` converts a Z-up file).

Joint names map into intergen22 with a name map (built-in ``cmu`` and ``mixamo``, or a
JSON/YAML file ``{intergen22_joint: bvh_joint}``). Mapped joints are measured (valid);
intergen22 joints the map does not provide are derived from the others and masked invalid.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from echo_model.data.spec import Params, SpecError
from echo_model.data.types import InteractionSequence
from protocol.layouts import INTERGEN22_JOINTS, J

log = logging.getLogger("echo_model.data.bvh")

CMU_SCALE = 0.056444

# intergen22 joint -> BVH joint name
CMU_MAP: dict[str, str] = {
    "pelvis": "Hips",
    "l_hip": "LeftUpLeg", "r_hip": "RightUpLeg",
    "l_knee": "LeftLeg", "r_knee": "RightLeg",
    "l_ankle": "LeftFoot", "r_ankle": "RightFoot",
    "l_foot": "LeftToeBase", "r_foot": "RightToeBase",
    "spine1": "Spine", "spine3": "Spine1",  # CMU has no joint at SMPL's spine2 height
    "neck": "Neck", "head": "Head",
    "l_collar": "LeftShoulder", "r_collar": "RightShoulder",
    "l_shoulder": "LeftArm", "r_shoulder": "RightArm",
    "l_elbow": "LeftForeArm", "r_elbow": "RightForeArm",
    "l_wrist": "LeftHand", "r_wrist": "RightHand",
}
MIXAMO_MAP: dict[str, str] = {**CMU_MAP, "spine1": "Spine", "spine2": "Spine1", "spine3": "Spine2"}
MAPS: dict[str, dict[str, str]] = {"cmu": CMU_MAP, "mixamo": MIXAMO_MAP}

# How a missing intergen22 joint is derived: alternatives of (joint, weight) mixes, first usable wins.
DERIVE: dict[str, tuple[tuple[tuple[str, float], ...], ...]] = {
    "pelvis": ((("l_hip", 0.5), ("r_hip", 0.5)),),
    "neck": ((("l_shoulder", 0.5), ("r_shoulder", 0.5)),),
    "spine3": ((("pelvis", 0.4), ("neck", 0.6)),),
    "spine1": ((("pelvis", 2 / 3), ("spine3", 1 / 3)), (("pelvis", 0.8), ("neck", 0.2))),
    "spine2": ((("spine1", 0.5), ("spine3", 0.5)), (("pelvis", 0.5), ("neck", 0.5))),
    "head": ((("neck", 1.5), ("spine3", -0.5)),),
    "l_collar": ((("neck", 0.5), ("l_shoulder", 0.5)),),
    "r_collar": ((("neck", 0.5), ("r_shoulder", 0.5)),),
    "l_foot": ((("l_ankle", 1.0),),),
    "r_foot": ((("r_ankle", 1.0),),),
}


@dataclass
class BvhJoint:
    name: str
    parent: int  # -1 for the root
    offset: np.ndarray  # (3,)
    channels: tuple[str, ...]  # e.g. ("Xposition", ..., "Zrotation"); () for an End Site
    end_site: bool = False


@dataclass
class BvhMotion:
    """A parsed BVH file: joints in file order (End Sites named ``<parent>_End``), frames (F, C)."""

    joints: list[BvhJoint]
    frames: np.ndarray
    frame_time: float
    path: str = ""

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


_CHANNELS = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}


class _Tokens:
    def __init__(self, text: str, path: str) -> None:
        self.items: list[tuple[str, int]] = []
        self.lines = text.splitlines()
        for lineno, line in enumerate(self.lines, start=1):
            for tok in line.split():
                self.items.append((tok, lineno))
        self.i = 0
        self.path = path

    def error(self, reason: str, lineno: int | None = None) -> SpecError:
        if lineno is None:
            lineno = self.items[min(self.i, len(self.items) - 1)][1] if self.items else 0
        return SpecError(self.path, f"line {lineno}: {reason}")

    def next(self, what: str) -> tuple[str, int]:
        if self.i >= len(self.items):
            raise self.error(f"unexpected end of file, expected {what}")
        tok = self.items[self.i]
        self.i += 1
        return tok

    def expect(self, word: str) -> int:
        tok, lineno = self.next(repr(word))
        if tok.upper() != word.upper():
            raise self.error(f"expected {word!r}, got {tok!r}", lineno)
        return lineno

    def number(self, what: str) -> float:
        tok, lineno = self.next(what)
        try:
            return float(tok)
        except ValueError:
            raise self.error(f"expected a number ({what}), got {tok!r}", lineno) from None


def _parse_joint(tk: _Tokens, name: str, parent: int, joints: list[BvhJoint]) -> None:
    tk.expect("{")
    tk.expect("OFFSET")
    offset = np.array([tk.number("OFFSET x"), tk.number("OFFSET y"), tk.number("OFFSET z")])
    tk.expect("CHANNELS")
    n_tok, lineno = tk.next("channel count")
    if not n_tok.isdigit():
        raise tk.error(f"bad channel count {n_tok!r}", lineno)
    channels = []
    for _ in range(int(n_tok)):
        ch, ln = tk.next("channel name")
        if ch not in _CHANNELS:
            raise tk.error(f"unknown channel {ch!r} of joint {name!r}", ln)
        channels.append(ch)
    index = len(joints)
    joints.append(BvhJoint(name, parent, offset, tuple(channels)))
    while True:
        tok, lineno = tk.next("JOINT, End Site or '}'")
        if tok == "}":
            return
        if tok.upper() == "JOINT":
            child, _ = tk.next("joint name")
            _parse_joint(tk, child, index, joints)
        elif tok.upper() == "END":
            tk.expect("Site")
            tk.expect("{")
            tk.expect("OFFSET")
            end = np.array([tk.number("OFFSET x"), tk.number("OFFSET y"), tk.number("OFFSET z")])
            tk.expect("}")
            joints.append(BvhJoint(f"{name}_End", index, end, (), end_site=True))
        else:
            raise tk.error(f"unexpected {tok!r} in joint {name!r}", lineno)


def parse_bvh(text: str, path: str = "<bvh>") -> BvhMotion:
    """Parse BVH text. Errors are SpecError naming ``path`` and the line."""
    tk = _Tokens(text, path)
    tk.expect("HIERARCHY")
    tk.expect("ROOT")
    root, _ = tk.next("root name")
    joints: list[BvhJoint] = []
    _parse_joint(tk, root, -1, joints)
    tk.expect("MOTION")
    tk.expect("Frames:")
    n_tok, lineno = tk.next("frame count")
    if not n_tok.isdigit():
        raise tk.error(f"bad frame count {n_tok!r}", lineno)
    n_frames = int(n_tok)
    tk.expect("Frame")
    tk.expect("Time:")
    frame_time = tk.number("frame time")
    if not frame_time > 0:
        raise tk.error(f"frame time must be > 0, got {frame_time}")
    n_ch = sum(len(j.channels) for j in joints)
    rest = tk.items[tk.i:]
    if len(rest) != n_frames * n_ch:
        raise SpecError(path, f"MOTION has {len(rest)} values, expected Frames {n_frames} x {n_ch} channels")
    try:
        values = np.array([float(t) for t, _ in rest], dtype=np.float64).reshape(n_frames, n_ch)
    except ValueError:
        bad = next((t, ln) for t, ln in rest if not _is_float(t))
        raise SpecError(path, f"line {bad[1]}: non-numeric motion value {bad[0]!r}") from None
    if not np.isfinite(values).all():
        raise SpecError(path, "non-finite motion values")
    return BvhMotion(joints, values, frame_time, path)


def _is_float(tok: str) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False


def read_bvh(path: Path | str) -> BvhMotion:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise SpecError(str(path), f"cannot read: {exc.strerror or exc}") from None
    return parse_bvh(text, str(path))


def _axis_rotation(axis: str, deg: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    if axis == "X":
        rows = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "Y":
        rows = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        rows = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.stack([np.stack(r, -1) for r in rows], -2)


def forward_kinematics(motion: BvhMotion) -> np.ndarray:
    """World positions (F, J, 3) of every joint (End Sites included), in file units."""
    F = motion.frames.shape[0]
    n = len(motion.joints)
    pos = np.zeros((F, n, 3))
    world = np.zeros((F, n, 3, 3))
    col = 0
    for j, joint in enumerate(motion.joints):
        trans = np.broadcast_to(joint.offset, (F, 3)).copy()
        rot = np.broadcast_to(np.eye(3), (F, 3, 3)).copy()
        for ch in joint.channels:
            v = motion.frames[:, col]
            col += 1
            if ch.endswith("position"):
                trans[:, "XYZ".index(ch[0])] += v
            else:
                rot = rot @ _axis_rotation(ch[0], v)
        if joint.parent < 0:
            pos[:, j] = trans
            world[:, j] = rot
        else:
            p = joint.parent
            pos[:, j] = pos[:, p] + np.einsum("fij,fj->fi", world[:, p], trans)
            world[:, j] = world[:, p] @ rot
    return pos


def load_joint_map(spec_value: str) -> dict[str, str]:
    """``cmu`` / ``mixamo`` or a JSON/YAML file of ``{intergen22_joint: bvh_joint}``."""
    if spec_value in MAPS:
        return dict(MAPS[spec_value])
    path = Path(spec_value).expanduser()
    try:
        text = path.read_text()
    except OSError as exc:
        raise SpecError(str(path), f"joint map: not a built-in map {sorted(MAPS)} and cannot read file ({exc.strerror or exc})") from None
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as exc:  # json/yaml raise their own types
        raise SpecError(str(path), f"joint map: cannot parse ({exc})") from None
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise SpecError(str(path), "joint map must be a mapping of intergen22 joint -> BVH joint name")
    return data


def to_intergen22(positions: np.ndarray, names: list[str], joint_map: dict[str, str], path: str = "<bvh>") -> tuple[np.ndarray, np.ndarray]:
    """(F, N, 3) BVH joint positions -> (F, 22, 3) intergen22 and (22,) measured mask."""
    unknown = sorted(set(joint_map) - set(INTERGEN22_JOINTS))
    if unknown:
        raise SpecError(path, f"joint map names {unknown}, which are not intergen22 joints")
    index = {n: i for i, n in enumerate(names)}
    # tolerate namespaces such as "mixamorig:Hips"
    for i, n in enumerate(names):
        index.setdefault(n.split(":")[-1], i)
    out = np.zeros(positions.shape[:1] + (22, 3))
    have: set[str] = set()
    for target, source in joint_map.items():
        if source in index:
            out[:, J[target]] = positions[:, index[source]]
            have.add(target)
    measured = np.array([n in have for n in INTERGEN22_JOINTS])
    pending = [n for n in INTERGEN22_JOINTS if n not in have]
    progress = True
    while pending and progress:
        progress = False
        for target in list(pending):
            for terms in DERIVE.get(target, ()):
                if all(src in have for src, _ in terms):
                    out[:, J[target]] = sum(w * out[:, J[src]] for src, w in terms)
                    have.add(target)
                    pending.remove(target)
                    progress = True
                    break
    if pending:
        wanted = {t: joint_map.get(t, "(unmapped)") for t in pending}
        raise SpecError(path, f"cannot place intergen22 joints {wanted}; BVH joints are {names}")
    return out, measured


def load_bvh_pair(paths: list[Path | str], scale: float = 1.0, skip_first: int = 0, joint_map: dict[str, str] | None = None,
                  up: str = "y", text: str = "", name: str | None = None) -> InteractionSequence:
    """One sequence from one BVH file per person, sharing a time base."""
    if not 1 <= len(paths) <= 2:
        raise SpecError(",".join(map(str, paths)), f"expected 1 or 2 BVH files, got {len(paths)}")
    if up not in ("y", "z"):
        raise SpecError(str(paths[0]), f"up={up!r} must be 'y' or 'z'")
    joint_map = dict(CMU_MAP if joint_map is None else joint_map)
    motions = [read_bvh(p) for p in paths]
    if len({round(m.frame_time, 6) for m in motions}) > 1:
        raise SpecError(str(paths[1]), f"frame time {motions[1].frame_time} differs from {paths[0]}'s {motions[0].frame_time}")
    frames = min(m.frames.shape[0] for m in motions)
    if any(m.frames.shape[0] != frames for m in motions):
        log.warning("%s: frame counts differ %s, truncating to %d", paths, [m.frames.shape[0] for m in motions], frames)
    if frames - skip_first < 1:
        raise SpecError(str(paths[0]), f"skip_first={skip_first} leaves no frames (file has {frames})")
    people, masks = [], []
    for m in motions:
        pos = forward_kinematics(m)[skip_first:frames] * scale
        if up == "z":
            pos = np.stack([pos[..., 0], pos[..., 2], -pos[..., 1]], -1)
        joints, measured = to_intergen22(pos, m.names, joint_map, m.path)
        people.append(joints)
        masks.append(np.broadcast_to(measured, joints.shape[:2]))
    joints = np.stack(people)
    height = np.median(joints[:, :, J["head"], 1] - joints[:, :, J["pelvis"], 1])
    if not 0.2 < abs(height) < 1.5:
        log.warning("%s: head is %.2f m above the pelvis; is scale=%g (metres per unit) right?", paths[0], height, scale)
    return InteractionSequence(
        name=name or "bvh/" + "+".join(Path(p).stem for p in paths), joints=joints.astype(np.float32),
        valid=np.stack(masks), fps=motions[0].fps, text=text, source="bvh",
        meta={"paths": [str(p) for p in paths], "scale": scale, "skip_first": skip_first, "up": up,
              "derived": [n for n, v in zip(INTERGEN22_JOINTS, masks[0][0]) if not v]},
    )


def from_spec(target: str, params: Params) -> list[InteractionSequence]:
    """``bvh:A.bvh[,B.bvh][?scale=0.056444&skip_first=1&map=cmu|mixamo|FILE&up=y&text=...]``."""
    paths = [Path(p.strip()).expanduser() for p in target.split(",") if p.strip()]
    if not paths:
        raise SpecError(params.spec, "bvh needs one or two files: bvh:A.bvh,B.bvh")
    scale = params.get_float("scale", 1.0, positive=True)
    skip_first = params.get_int("skip_first", 0, minimum=0)
    map_name = params.get_str("map", "cmu")
    up = params.get_str("up", "y", ("y", "z"))
    text = params.get_str("text", "")
    params.finish()
    for p in paths:
        if not p.is_file():
            raise SpecError(str(p), "BVH file not found")
    return [load_bvh_pair(paths, scale, skip_first, load_joint_map(map_name), up, text)]
