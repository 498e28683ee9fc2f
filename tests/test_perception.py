"""MediaPipe landmark mapping and camera-spec parsing (no mediapipe needed)."""

from __future__ import annotations

import numpy as np
import pytest

from echo_model.perception.camera import CameraSpec, CameraSpecError
from echo_model.perception.landmarks import (
    MP_TO_Y_UP,
    Placement,
    landmarks_to_person,
    mediapipe_to_intergen22,
    mediapipe_to_y_up,
)
from protocol.layouts import INTERGEN22_JOINTS, MEDIAPIPE33, MEDIAPIPE33_JOINTS

MP = {n: i for i, n in enumerate(MEDIAPIPE33_JOINTS)}
IG = {n: i for i, n in enumerate(INTERGEN22_JOINTS)}


def standing_person_mp() -> np.ndarray:
    """A person facing the camera in MediaPipe world axes (x right, y DOWN, z away), hip-centred."""
    lm = np.zeros((33, 3), dtype=np.float32)
    side = {"left": 1.0, "right": -1.0}  # the person's left is image-right (+x) when facing the camera
    for s, sx in side.items():
        lm[MP[f"{s}_hip"]] = (0.1 * sx, 0.0, 0.0)
        lm[MP[f"{s}_knee"]] = (0.1 * sx, 0.45, 0.0)
        lm[MP[f"{s}_ankle"]] = (0.1 * sx, 0.85, 0.0)
        lm[MP[f"{s}_heel"]] = (0.1 * sx, 0.9, 0.05)
        lm[MP[f"{s}_foot_index"]] = (0.1 * sx, 0.9, -0.12)
        lm[MP[f"{s}_shoulder"]] = (0.2 * sx, -0.5, 0.0)
        lm[MP[f"{s}_elbow"]] = (0.25 * sx, -0.25, 0.0)
        lm[MP[f"{s}_wrist"]] = (0.25 * sx, 0.0, -0.1)
        lm[MP[f"{s}_ear"]] = (0.07 * sx, -0.65, 0.02)
        for part in ("pinky", "index", "thumb"):
            lm[MP[f"{s}_{part}"]] = (0.26 * sx, 0.05, -0.1)
        for part in ("eye_inner", "eye", "eye_outer"):
            lm[MP[f"{s}_{part}"]] = (0.03 * sx, -0.68, -0.08)
    lm[MP["nose"]] = (0.0, -0.65, -0.1)
    lm[MP["mouth_left"]] = (0.02, -0.62, -0.09)
    lm[MP["mouth_right"]] = (-0.02, -0.62, -0.09)
    return lm


def test_axes_flip_y_and_z_and_stay_right_handed():
    assert np.linalg.det(MP_TO_Y_UP) == pytest.approx(1.0)
    out = mediapipe_to_y_up(standing_person_mp())
    assert out[MP["nose"], 1] > 0.5  # head up
    assert out[MP["left_ankle"], 1] < -0.8  # feet down
    assert out[MP["nose"], 2] > 0  # nose is towards the camera (+z) in our frame


def test_mapping_copies_measured_joints_and_masks_derived():
    lm = standing_person_mp()
    joints, valid = mediapipe_to_intergen22(lm, np.ones(33))
    y_up = mediapipe_to_y_up(lm)
    for ig, mp_name in [("l_shoulder", "left_shoulder"), ("r_wrist", "right_wrist"), ("l_foot", "left_foot_index"), ("r_knee", "right_knee")]:
        np.testing.assert_allclose(joints[IG[ig]], y_up[MP[mp_name]], atol=1e-6)
        assert valid[IG[ig]]
    np.testing.assert_allclose(joints[IG["pelvis"]], (y_up[MP["left_hip"]] + y_up[MP["right_hip"]]) / 2, atol=1e-6)
    derived = [n for n in INTERGEN22_JOINTS if not MEDIAPIPE33.measured[IG[n]]]
    assert set(derived) >= {"pelvis", "spine1", "spine2", "spine3", "neck", "l_collar", "r_collar", "head"}
    assert not valid[[IG[n] for n in derived]].any()
    # the person's left stays left: seen from the camera (+z), left is +x for a person facing it
    assert joints[IG["l_shoulder"], 0] > joints[IG["r_shoulder"], 0]
    assert joints[IG["head"], 1] > joints[IG["neck"], 1] > joints[IG["pelvis"], 1]


def test_visibility_threshold_sets_validity():
    vis = np.ones(33, dtype=np.float32)
    vis[MP["left_wrist"]] = 0.2
    vis[MP["right_knee"]] = 0.5
    _, valid = mediapipe_to_intergen22(standing_person_mp(), vis, min_visibility=0.5)
    assert not valid[IG["l_wrist"]]
    assert valid[IG["r_knee"]]  # threshold is inclusive
    _, valid_hi = mediapipe_to_intergen22(standing_person_mp(), vis, min_visibility=0.9)
    assert not valid_hi[IG["r_knee"]]


def test_batched_mapping_shapes():
    lm = np.stack([standing_person_mp()] * 4)
    joints, valid = mediapipe_to_intergen22(lm, np.ones((4, 33)))
    assert joints.shape == (4, 22, 3) and joints.dtype == np.float32
    assert valid.shape == (4, 22)


@pytest.mark.parametrize(
    "world, vis, match",
    [
        (np.zeros((17, 3)), None, "33, 3"),
        (np.zeros((33, 2)), None, "33, 3"),
        (np.zeros((33, 3)), np.ones(32), "visibility"),
    ],
)
def test_bad_landmarks_name_the_input(world, vis, match):
    with pytest.raises(ValueError, match=match):
        mediapipe_to_intergen22(world, vis)


def test_placement_puts_feet_on_floor_and_applies_offset_and_yaw():
    lm = standing_person_mp()
    place = Placement(offset=(0.6, -1.0), yaw_deg=90.0, floor_smoothing=0.0)
    joints, valid = landmarks_to_person(lm, np.ones(33), place)
    feet = [IG["l_ankle"], IG["r_ankle"], IG["l_foot"], IG["r_foot"]]
    assert joints[feet, 1].min() == pytest.approx(0.0, abs=1e-5)  # heels/toes at 0.9 below the hips
    assert joints[IG["pelvis"], 1] == pytest.approx(0.9, abs=1e-5)
    np.testing.assert_allclose(joints[IG["pelvis"], [0, 2]], [0.6, -1.0], atol=1e-5)
    # yaw +90: the forearm, reaching towards the camera (+z) before, now reaches along +x
    forearm = joints[IG["l_wrist"]] - joints[IG["l_elbow"]]
    np.testing.assert_allclose(forearm, [0.1, -0.25, 0.0], atol=1e-5)


def test_placement_without_visible_feet_uses_default_height():
    vis = np.ones(33, dtype=np.float32)
    for n in ("left_ankle", "right_ankle", "left_heel", "right_heel", "left_foot_index", "right_foot_index"):
        vis[MP[n]] = 0.0
    place = Placement(default_height=1.0)
    joints, valid = landmarks_to_person(standing_person_mp(), vis, place)
    assert joints[IG["pelvis"], 1] == pytest.approx(1.0)
    assert not valid[IG["l_ankle"]] and not valid[IG["l_foot"]]


def test_floor_estimate_is_smoothed_over_frames():
    place = Placement(floor_smoothing=0.5)
    lm = standing_person_mp()
    landmarks_to_person(lm, np.ones(33), place)  # height 0.9
    higher = lm.copy()
    higher[:, 1] *= 2.0  # a jump in the estimate: feet at 1.8
    joints, _ = landmarks_to_person(higher, np.ones(33), place)
    assert joints[IG["pelvis"], 1] == pytest.approx(0.5 * 0.9 + 0.5 * 1.8, abs=1e-5)


def test_spec_defaults_and_halves(tmp_path):
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"not parsed here")
    spec = CameraSpec.parse(f"camera:{video}?split=halves&realtime=0&spacing=2")
    assert spec.capture.sources == [str(video)] and spec.capture.persons == ["p0", "p1"]
    assert not spec.capture.realtime
    places = spec.placements()
    assert places["p0"].offset == (-1.0, 0.0) and places["p1"].offset == (1.0, 0.0)
    two = CameraSpec.parse("camera:0,2?persons=alice,bob&facing=each_other")
    assert two.capture.persons == ["alice", "bob"]
    assert two.placements()["alice"].yaw_deg == 90.0 and two.placements()["bob"].yaw_deg == -90.0
    assert CameraSpec.parse("camera:/dev/video0").capture.persons == ["p0"]


@pytest.mark.parametrize(
    "spec, match",
    [
        ("camera:", "no device"),
        ("camera:/nonexistent/clip.mp4", "neither a camera index"),
        ("camera:0?colour=1", "unknown key"),
        ("camera:0?split=thirds", "split must be"),
        ("camera:0,1?split=halves", "split=halves takes one"),
        ("camera:0?persons=a,b", "2 person|1 person"),
        ("camera:0?max_frames=ten", "max_frames"),
        ("camera:0?min_visibility=3", "min_visibility"),
        ("camera:0?realtime=maybe", "realtime"),
        ("camera:0,1?persons=a,a", "distinct"),
    ],
)
def test_bad_specs_name_the_problem(spec, match):
    with pytest.raises(CameraSpecError, match=match):
        CameraSpec.parse(spec)


def test_source_module_imports_without_mediapipe_or_opencv():
    import subprocess
    import sys

    code = ("import sys, echo_model.perception.camera, echo_model.perception.landmarks; "
            "print(sorted(m for m in ('mediapipe', 'cv2', 'zenoh', 'torch') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_missing_mediapipe_is_a_clear_error(monkeypatch, tmp_path):
    from echo_model.perception import camera
    from echo_model.perception.estimator import MediaPipeUnavailable

    monkeypatch.delenv(camera.PYTHON_ENV, raising=False)
    monkeypatch.setattr(camera, "mediapipe_available", lambda: False)
    monkeypatch.setattr(camera, "DEFAULT_CAMERA_PYTHON", tmp_path / "no-venv" / "bin" / "python")
    with pytest.raises(MediaPipeUnavailable, match="mediapipe==0.10.21"):
        camera.CameraPoseSource("camera:0")
    with pytest.raises(MediaPipeUnavailable, match="does not exist"):
        camera.CameraPoseSource(f"camera:0?python={tmp_path / 'nope'}")
    monkeypatch.setenv(camera.PYTHON_ENV, str(tmp_path / "nope2"))
    with pytest.raises(MediaPipeUnavailable, match="ECHO_HRI_CAMERA_PYTHON"):
        camera.CameraPoseSource("camera:0")


def test_interpreter_without_mediapipe_reports_it(tmp_path):
    """The worker run by an interpreter that lacks mediapipe says so (as MediaPipeUnavailable)."""
    import sys

    from echo_model.perception.camera import CameraPoseSource
    from echo_model.perception.estimator import MediaPipeUnavailable, mediapipe_available

    import cv2
    if mediapipe_available():
        pytest.skip("this interpreter has mediapipe")
    video = tmp_path / "grey.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    w.write(np.full((48, 64, 3), 120, np.uint8))
    w.release()
    src = CameraPoseSource(f"camera:{video}?realtime=0&python={sys.executable}")
    with pytest.raises(MediaPipeUnavailable, match="mediapipe"):
        list(src)
