"""BVH parser + FK (hand-checked rotations, declared channel order), maps, masks, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from echo_model.data import bvh
from echo_model.data.spec import SpecError, load
from protocol.layouts import J

ZXY = "Zrotation Xrotation Yrotation"
# (name, parent, offset, channels); End Sites as (name, parent, offset, None)
SKELETON = [
    ("Hips", None, (0, 0, 0), "Xposition Yposition Zposition " + ZXY),
    ("LeftUpLeg", "Hips", (1.5, -1.5, 0), ZXY), ("LeftLeg", "LeftUpLeg", (0, -7.5, 0), ZXY),
    ("LeftFoot", "LeftLeg", (0, -7.5, 0), ZXY), ("LeftToeBase", "LeftFoot", (0, -0.5, 2.0), ZXY),
    ("RightUpLeg", "Hips", (-1.5, -1.5, 0), ZXY), ("RightLeg", "RightUpLeg", (0, -7.5, 0), ZXY),
    ("RightFoot", "RightLeg", (0, -7.5, 0), ZXY), ("RightToeBase", "RightFoot", (0, -0.5, 2.0), ZXY),
    ("Spine", "Hips", (0, 2.0, 0), ZXY), ("Spine1", "Spine", (0, 3.0, 0), ZXY),
    ("Neck", "Spine1", (0, 3.0, 0), ZXY), ("Head", "Neck", (0, 1.8, 0), ZXY),
    ("LeftShoulder", "Spine1", (1.0, 2.5, 0), ZXY), ("LeftArm", "LeftShoulder", (2.0, 0, 0), ZXY),
    ("LeftForeArm", "LeftArm", (5.0, 0, 0), ZXY), ("LeftHand", "LeftForeArm", (4.5, 0, 0), ZXY),
    ("RightShoulder", "Spine1", (-1.0, 2.5, 0), ZXY), ("RightArm", "RightShoulder", (-2.0, 0, 0), "Xrotation Yrotation Zrotation"),
    ("RightForeArm", "RightArm", (-5.0, 0, 0), ZXY), ("RightHand", "RightForeArm", (-4.5, 0, 0), ZXY),
]


def bvh_text(frames: list[dict[str, dict[str, float]]], skeleton=SKELETON, frame_time: float = 1 / 30) -> str:
    children: dict[str, list] = {}
    for entry in skeleton:
        children.setdefault(entry[1], []).append(entry)
    lines = ["HIERARCHY"]

    def emit(entry, depth, root=False):
        name, _, off, ch = entry
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {off[0]} {off[1]} {off[2]}")
        lines.append(f"{pad}  CHANNELS {len(ch.split())} {ch}")
        kids = children.get(name, [])
        for kid in kids:
            emit(kid, depth + 1)
        if not kids:
            lines.append(f"{pad}  End Site")
            lines.append(pad + "  {")
            lines.append(f"{pad}    OFFSET 0 0 1")
            lines.append(pad + "  }")
        lines.append(pad + "}")

    emit(children[None][0], 0, root=True)
    lines += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {frame_time}"]
    for fr in frames:
        vals = []
        for name, _, _, ch in skeleton:
            for c in ch.split():
                vals.append(fr.get(name, {}).get(c, 0.0))
        lines.append(" ".join(f"{v:g}" for v in vals))
    return "\n".join(lines) + "\n"


def test_fk_hand_checked_and_channel_order(tmp_path):
    fr = {
        "Hips": {"Xposition": 10.0, "Yposition": 20.0, "Zposition": 5.0},
        "LeftUpLeg": {"Xrotation": 90.0},
        "LeftArm": {"Zrotation": 90.0, "Xrotation": 90.0},   # declared Z X Y: R = Rz Rx
        "RightArm": {"Zrotation": 90.0, "Xrotation": 90.0},  # declared X Y Z: R = Rx Rz
    }
    motion = bvh.parse_bvh(bvh_text([fr]), "t.bvh")
    pos = bvh.forward_kinematics(motion)[0]
    ix = {n: i for i, n in enumerate(motion.names)}
    hip = np.array([11.5, 18.5, 5.0])
    np.testing.assert_allclose(pos[ix["LeftUpLeg"]], hip, atol=1e-9)
    np.testing.assert_allclose(pos[ix["LeftLeg"]], hip + [0, 0, -7.5], atol=1e-9)  # Rx(90) (0,-7.5,0)
    l_sh = pos[ix["LeftArm"]]
    np.testing.assert_allclose(pos[ix["LeftForeArm"]] - l_sh, [0, 5, 0], atol=1e-9)  # Rz Rx (5,0,0)
    r_sh = pos[ix["RightArm"]]
    np.testing.assert_allclose(pos[ix["RightForeArm"]] - r_sh, [0, 0, -5], atol=1e-9)  # Rx Rz (-5,0,0)
    assert "Head_End" in ix and motion.joints[ix["Head_End"]].end_site


def test_spec_scale_skip_first_and_masks(tmp_path):
    tpose = {"Hips": {"Yposition": 17.0}}
    walk = [{"Hips": {"Yposition": 17.0, "Zposition": 2.0 * i}, "LeftLeg": {"Xrotation": 10.0 * i}} for i in range(4)]
    a, b = tmp_path / "a.bvh", tmp_path / "b.bvh"
    a.write_text(bvh_text([tpose] + walk))
    b.write_text(bvh_text([tpose] + [{"Hips": {"Xposition": 20.0, "Yposition": 17.0, "Yrotation": 180.0}}] * 4))
    (seq,) = load(f"bvh:{a},{b}?scale=0.056444&skip_first=1&text=two+people+walk")
    assert seq.joints.shape == (2, 4, 22, 3) and seq.fps == pytest.approx(30.0)
    assert seq.text == "two people walk"
    np.testing.assert_allclose(seq.joints[0, :, J["pelvis"], 2], 0.056444 * 2.0 * np.arange(4), atol=1e-6)
    np.testing.assert_allclose(seq.joints[1, 0, J["pelvis"]], [20 * 0.056444, 17 * 0.056444, 0], atol=1e-6)
    # spine2 is not in the CMU map: derived from spine1/spine3 and masked
    assert not seq.valid[:, :, J["spine2"]].any() and seq.valid[:, :, J["l_knee"]].all()
    np.testing.assert_allclose(seq.joints[0, :, J["spine2"]],
                               0.5 * (seq.joints[0, :, J["spine1"]] + seq.joints[0, :, J["spine3"]]), atol=1e-6)
    assert seq.meta["derived"] == ["spine2"]
    # person 2 is turned around: its left hip is on -X
    assert seq.joints[1, 0, J["l_hip"], 0] < seq.joints[1, 0, J["r_hip"], 0]
    # Y up: head above the pelvis by ~ (3+3+1.8-ish) units
    assert (seq.joints[:, :, J["head"], 1] > seq.joints[:, :, J["pelvis"], 1] + 0.4).all()


def test_custom_map_and_derivation(tmp_path):
    skel = [e for e in SKELETON if e[0] not in ("LeftToeBase", "RightToeBase", "LeftShoulder", "RightShoulder", "Spine")]
    skel = [(n, "Spine1" if p in ("LeftShoulder", "RightShoulder") else ("Hips" if n == "Spine1" else p), o, c) for n, p, o, c in skel]
    skel = [(n, p, o, c) for n, p, o, c in skel]
    path = tmp_path / "x.bvh"
    path.write_text(bvh_text([{}], skeleton=skel))
    mapping = {k: v for k, v in bvh.CMU_MAP.items() if v not in ("LeftToeBase", "RightToeBase", "LeftShoulder", "RightShoulder", "Spine")}
    mapping["spine3"] = "Spine1"
    mfile = tmp_path / "map.json"
    mfile.write_text(json.dumps(mapping))
    (seq,) = load(f"bvh:{path}?map={mfile}")
    assert seq.num_persons == 1
    derived = set(seq.meta["derived"])
    assert derived == {"spine1", "spine2", "l_collar", "r_collar", "l_foot", "r_foot"}
    np.testing.assert_allclose(seq.joints[0, 0, J["l_foot"]], seq.joints[0, 0, J["l_ankle"]])
    for name in derived:
        assert not seq.valid[0, :, J[name]].any()


def test_errors(tmp_path):
    good = bvh_text([{}, {}])
    p = tmp_path / "bad.bvh"
    p.write_text(good.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation", 1))
    with pytest.raises(SpecError, match=r"bad\.bvh.*line \d+: unknown channel 'Wrotation'"):
        load(f"bvh:{p}")
    lines = good.splitlines()
    lines[-1] = lines[-1].replace("0", "zz", 1)
    p.write_text("\n".join(lines))
    with pytest.raises(SpecError, match=rf"line {len(lines)}: non-numeric motion value 'zz'"):
        load(f"bvh:{p}")
    p.write_text("\n".join(good.splitlines()[:-1]))
    with pytest.raises(SpecError, match="MOTION has .* values, expected Frames 2"):
        load(f"bvh:{p}")
    p.write_text(good)
    q = tmp_path / "q.bvh"
    q.write_text(bvh_text([{}, {}], frame_time=1 / 120))
    with pytest.raises(SpecError, match="frame time"):
        load(f"bvh:{p},{q}")
    with pytest.raises(SpecError, match="BVH file not found"):
        load(f"bvh:{tmp_path / 'none.bvh'}")
    with pytest.raises(SpecError, match="skip_first=2 leaves no frames"):
        load(f"bvh:{p}?skip_first=2")
    with pytest.raises(SpecError, match="not a built-in map"):
        load(f"bvh:{p}?map=nope")
    skel = [e for e in SKELETON if not e[0].startswith("Left")]
    p.write_text(bvh_text([{}], skeleton=skel))
    with pytest.raises(SpecError, match="cannot place intergen22 joints.*l_hip"):
        load(f"bvh:{p}")
