"""The camera source on recorded frames: real people (scikit-image photographs) and empty frames.

Runs where MediaPipe is reachable — in this interpreter or in the camera environment the
source finds (docs/perception.md) — and skips otherwise, saying why.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

import cv2  # noqa: E402  (a declared dependency)

from echo_model.perception.camera import CameraPoseSource, resolve_python  # noqa: E402
from echo_model.perception.capture import CameraError  # noqa: E402
from echo_model.perception.estimator import MediaPipeUnavailable  # noqa: E402
from protocol.layouts import INTERGEN22_JOINTS  # noqa: E402

IG = {n: i for i, n in enumerate(INTERGEN22_JOINTS)}

try:
    resolve_python(None)
    _MP_REASON = ""
except MediaPipeUnavailable as exc:
    _MP_REASON = f"MediaPipe not reachable: {exc}"
needs_mediapipe = pytest.mark.skipif(bool(_MP_REASON), reason=_MP_REASON or "-")

FPS = 10.0


def _people_images() -> tuple[np.ndarray, np.ndarray]:
    from skimage import data  # the test extra: its photographs of real people
    astronaut = np.ascontiguousarray(data.astronaut()[:, :, ::-1])  # RGB -> BGR
    cameraman = cv2.cvtColor(data.camera(), cv2.COLOR_GRAY2BGR)
    return astronaut, cameraman


def _write_video(path, frames: list[np.ndarray], fps: float = FPS) -> None:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert writer.isOpened(), "OpenCV cannot write an MJPG .avi here"
    for f in frames:
        writer.write(f)
    writer.release()


@pytest.fixture(scope="module")
def two_people_video(tmp_path_factory):
    """Astronaut (left) and cameraman (right) side by side, drifting a little, then empty frames."""
    astronaut, cameraman = _people_images()
    both = np.concatenate([astronaut, cameraman], axis=1)
    frames = [np.roll(both, 3 * i, axis=0) for i in range(6)]
    path = tmp_path_factory.mktemp("cam") / "two_people.avi"
    _write_video(path, frames)
    return path, len(frames)


@needs_mediapipe
def test_two_people_from_image_halves(two_people_video):
    path, n = two_people_video
    src = CameraPoseSource(f"camera:{path}?split=halves&realtime=0&spacing=1.5")
    t_start = time.time_ns()
    frames = list(src)
    t_end = time.time_ns()
    assert len(frames) == n and src.frames == n
    stamps = [f.capture_time_ns for f in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), "capture times must increase"
    assert t_start <= stamps[0] and stamps[-1] <= t_end, "capture time is the host clock at grab"
    assert src.fps == pytest.approx(FPS, rel=0.01)
    assert src.last is not None and src.last.latency_ms >= src.last.estimate_ms > 0
    for f in frames:
        assert set(f.persons) == {"p0", "p1"}, f"a real person went undetected: {sorted(f.persons)}"
        for pid, (joints, valid) in f.persons.items():
            assert joints.shape == (22, 3) and valid.shape == (22,) and np.isfinite(joints).all()
            # both photographs show a head and shoulders: measured, valid, and the right way up
            assert valid[IG["l_shoulder"]] and valid[IG["r_shoulder"]], pid
            assert not valid[IG["pelvis"]] and not valid[IG["head"]], "derived joints are never valid"
            assert joints[IG["head"], 1] > joints[IG["neck"], 1] > joints[IG["pelvis"], 1], f"{pid} is not Y up"
            shoulder = np.linalg.norm(joints[IG["l_shoulder"]] - joints[IG["r_shoulder"]])
            assert 0.15 < shoulder < 0.6, f"{pid} shoulder width {shoulder:.2f} m is not human"
        # placed side by side, 1.5 m apart, p0 on the left
        gap = f.persons["p1"][0][IG["pelvis"], 0] - f.persons["p0"][0][IG["pelvis"], 0]
        assert gap == pytest.approx(1.5, abs=0.05)  # MediaPipe centres the hips only roughly
    assert sum(src.missing.values()) == 0


@needs_mediapipe
def test_frames_without_a_person_are_reported_not_invented(tmp_path):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (360, 480, 3), dtype=np.uint8) for _ in range(3)]
    frames += [np.full((360, 480, 3), v, np.uint8) for v in (40, 128, 220)]
    path = tmp_path / "empty.avi"
    _write_video(path, frames)
    src = CameraPoseSource(f"camera:{path}?realtime=0")
    out = list(src)
    assert len(out) == len(frames)
    assert all(f.persons == {} for f in out)
    assert src.missing["p0"] == len(frames)
    assert src.last is not None and src.last.missing == ("p0",)


@needs_mediapipe
def test_person_lost_in_one_half_only(tmp_path):
    astronaut, _ = _people_images()
    blank = np.full_like(astronaut, 90)
    path = tmp_path / "one.avi"
    _write_video(path, [np.concatenate([astronaut, blank], axis=1)] * 3)
    src = CameraPoseSource(f"camera:{path}?split=halves&realtime=0&persons=human,robot_side")
    out = list(src)
    assert [sorted(f.persons) for f in out] == [["human"]] * 3
    assert src.missing == {"robot_side": 3}


@needs_mediapipe
def test_unreadable_video_is_a_camera_error(tmp_path):
    path = tmp_path / "broken.avi"
    path.write_bytes(b"this is not a video")
    with pytest.raises(CameraError, match="broken.avi"):
        list(CameraPoseSource(f"camera:{path}?realtime=0"))


@needs_mediapipe
def test_video_is_paced_at_its_frame_rate_when_realtime(tmp_path):
    astronaut, _ = _people_images()
    path = tmp_path / "paced.avi"
    _write_video(path, [astronaut] * 4, fps=20.0)
    stamps = [f.capture_time_ns for f in CameraPoseSource(f"camera:{path}?max_frames=4")]
    assert len(stamps) == 4
    # 4 frames at 20 fps span >= 3 intervals of 50 ms (pacing sleeps, it never runs ahead)
    assert (stamps[-1] - stamps[0]) / 1e6 >= 3 * 50 - 5


@needs_mediapipe
def test_two_videos_as_two_cameras(tmp_path):
    astronaut, cameraman = _people_images()
    a, b = tmp_path / "cam_a.avi", tmp_path / "cam_b.avi"
    _write_video(a, [astronaut] * 3)
    _write_video(b, [cameraman] * 3)
    src = CameraPoseSource(f"camera:{a},{b}?realtime=0&facing=each_other&spacing=2")
    out = list(src)
    assert len(out) == 3
    for f in out:
        assert set(f.persons) == {"p0", "p1"}
        p0, p1 = f.persons["p0"][0], f.persons["p1"][0]
        assert p1[IG["pelvis"], 0] - p0[IG["pelvis"], 0] == pytest.approx(2.0, abs=0.05)
        # turned towards each other (p0 faces +x, p1 faces -x): p0's left is -z, p1's left is +z
        left0 = p0[IG["l_shoulder"]] - p0[IG["r_shoulder"]]
        left1 = p1[IG["l_shoulder"]] - p1[IG["r_shoulder"]]
        assert left0[2] < -0.1 and left1[2] > 0.1
    assert src.last.skew_ms >= 0.0
