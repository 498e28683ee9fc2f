"""Rendering recordings to video: frame counts, non-empty content, what is (not) drawn."""

from __future__ import annotations

import numpy as np
import pytest

import cv2  # noqa: E402  (opencv-python-headless is a declared dependency)

from viz_recording_util import FPS, NS, SCENE, T0_NS, person_at, write_demo_recording  # noqa: E402

from echo_model.recording_io import RecordingWriter  # noqa: E402
from echo_model.viz import draw  # noqa: E402
from echo_model.viz.camera import Camera  # noqa: E402
from echo_model.viz.render import Renderer, RenderOptions, render  # noqa: E402
from echo_model.viz.timeline import TimelineError, load_timeline  # noqa: E402
from echo_model.viz.video import VideoError  # noqa: E402
from protocol import keys  # noqa: E402
from protocol.codec import encode, schema  # noqa: E402
from protocol.messages import SkeletonFrame  # noqa: E402


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("viz") / "demo.mcap"
    info = write_demo_recording(path, seconds=2.0)
    return path, info


def _band(img: np.ndarray) -> tuple[int, int]:
    """Rows of the figure area for this frame size (between the captions and the legend)."""
    h, w = img.shape[:2]
    r = _band.cache.get((w, h))
    return r if r is not None else (int(0.25 * h), int(0.8 * h))


_band.cache = {}


def _mask(img: np.ndarray, colours, tol: int = 30, band: tuple[int, int] | None = None) -> np.ndarray:
    """Pixels near any of `colours`, inside the figure band (False elsewhere)."""
    top, bottom = band or _band(img)
    near = np.zeros(img.shape[:2], dtype=bool)
    for c in colours:
        near |= np.abs(img.astype(int) - np.array(c)).max(axis=2) < tol
    near[:top] = False
    near[bottom:] = False
    return near


def _colour_pixels(img: np.ndarray, bgr, tol: int = 40, band: tuple[int, int] | None = None) -> int:
    """Pixels near a colour in the drawing area (not the caption lines on top nor the legend below)."""
    return int(_mask(img, [bgr], tol, band).sum())


def _observed(slot: int) -> list:
    obs = draw.person_colours(slot)[0]
    return [obs, draw.right_side(obs)]


def _read_mp4(path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    return frames


def test_mp4_has_expected_frames_and_content(recording, tmp_path):
    path, info = recording
    out = tmp_path / "out.mp4"
    rep = render(path, out, RenderOptions(fps=30.0, width=480, height=270, robot=""))
    expected = int(np.floor((info["last_ns"] - info["first_ns"]) * 30.0 / 1e9 + 1e-6)) + 1
    assert rep.frames == expected == 60
    frames = _read_mp4(out)
    assert len(frames) == expected
    assert frames[0].shape == (270, 480, 3)
    blue, orange = draw.person_colours(0)[0], draw.person_colours(1)[0]
    for f in (frames[0], frames[-1]):
        assert f.std() > 5, "frame is blank"
        assert _colour_pixels(f, blue) > 50 and _colour_pixels(f, orange) > 50, "both people are drawn"
    assert rep.forecasts_shown == info["forecasts"]
    assert not np.array_equal(frames[0], frames[-1]), "the scene moves"


def test_gif_frames_follow_fps(recording, tmp_path):
    from PIL import Image, ImageSequence

    path, info = recording
    out = tmp_path / "out.gif"
    rep = render(path, out, RenderOptions(fps=10.0, width=320, height=180, robot=""))
    expected = int(np.floor((info["last_ns"] - info["first_ns"]) * 10.0 / 1e9 + 1e-6)) + 1
    assert rep.frames == expected == 20
    with Image.open(out) as im:
        frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]
        assert im.info.get("duration") == 100
    assert len(frames) == expected
    assert all(f.std() > 5 for f in frames)


def test_forecast_is_drawn_in_its_own_colour(recording):
    path, _ = recording
    r = Renderer(load_timeline(path), RenderOptions(width=480, height=270, robot=""))
    band = tuple(int(v) for v in r.band)
    t = int(r.frame_times(30.0)[30])
    img = r.draw(t, 30, 60)
    cyan = [draw.fade(draw.person_colours(0)[1], a) for a in (1.0, 0.65)]
    assert _mask(img, cyan, tol=20, band=band).sum() > 30
    # without forecasts in the timeline no forecast colour appears
    r.scene.forecasts.times.clear()
    r.scene.forecasts.items.clear()
    assert _mask(r.draw(t, 30, 60), cyan, tol=20, band=band).sum() == 0


def _gif_frames(path) -> list[np.ndarray]:
    from PIL import Image, ImageSequence

    with Image.open(path) as im:
        return [np.asarray(f.convert("RGB"))[:, :, ::-1].copy() for f in ImageSequence.Iterator(im)]


def test_figures_fill_the_frame_and_robot_stands_beside(recording, tmp_path):
    """Both people (and the robot, when drawn) are >= 40 % of the frame height in every frame."""
    path, _ = recording
    out = tmp_path / "tall.gif"
    opts = RenderOptions(width=480, height=270, fps=10.0)
    render(path, out, opts)
    r = Renderer(load_timeline(path), opts)
    band = (int(r.band[0]), int(np.ceil(r.band[1])))
    frames = _gif_frames(out)
    assert len(frames) == 20
    for f in frames:
        for slot in (0, 1):
            rows = np.flatnonzero(_mask(f, _observed(slot), band=band).any(axis=1))
            assert len(rows), f"person {slot} not drawn"
            assert rows.max() - rows.min() + 1 >= 0.4 * f.shape[0], f"person {slot}: {rows.max() - rows.min() + 1} px tall"
    if r.robot_fig is not None:  # beside p1, not on top of them: their columns barely overlap
        f = frames[10]
        person = np.flatnonzero(_mask(f, _observed(1), band=band).any(axis=0))
        robot = np.flatnonzero(_mask(f, [draw.ROBOT, draw.right_side(draw.ROBOT)], tol=25, band=band).any(axis=0))
        assert len(robot) > 5
        overlap = len(np.intersect1d(person, robot))
        assert overlap <= 0.2 * min(len(person), len(robot)), (overlap, len(person), len(robot))


def test_forecast_never_hides_the_observed_pose(recording):
    path, _ = recording
    tl = load_timeline(path)
    r = Renderer(tl, RenderOptions(width=480, height=270, robot=""))
    band = (int(r.band[0]), int(np.ceil(r.band[1])))
    times = r.frame_times(30.0)
    with_fc = [r.draw(int(t), i, len(times)) for i, t in enumerate(times[10::10])]
    r.scene.forecasts.times.clear()
    r.scene.forecasts.items.clear()
    without = [r.draw(int(t), i, len(times)) for i, t in enumerate(times[10::10])]
    for a, b in zip(with_fc, without):
        ghosts = 0
        for slot in (0, 1):
            seen_alone = _mask(b, _observed(slot), band=band)
            seen_with = _mask(a, _observed(slot), band=band)
            ghost = _mask(a, [draw.fade(draw.person_colours(slot)[1], x) for x in (1.0, 0.65)], tol=20, band=band)
            assert seen_alone.sum() > 50
            ghosts += ghost.sum()
            # every observed pixel stays observed with the forecast drawn; no ghost pixel lies on one
            assert (seen_with & seen_alone).sum() >= 0.99 * seen_alone.sum()
            assert (ghost & seen_alone).sum() <= 0.01 * seen_alone.sum()
        assert ghosts > 20, "the forecast is drawn"


def test_ten_second_gif_at_480_px_is_small(tmp_path):
    path = tmp_path / "ten.mcap"
    write_demo_recording(path, seconds=10.0)
    out = tmp_path / "ten.gif"
    rep = render(path, out, RenderOptions(width=480, height=270))
    assert rep.frames == 150 and rep.fps == 15.0
    assert out.stat().st_size == rep.size_bytes <= 3_000_000, rep.size_bytes


def test_ground_truth_overlay_and_error(recording):
    path, _ = recording
    r = Renderer(load_timeline(path), RenderOptions(width=480, height=270, robot="", truth=True))
    band = (int(r.band[0]), int(np.ceil(r.band[1])))
    times = r.frame_times(30.0)
    early = r.draw(int(times[5]), 5, len(times))
    assert _mask(early, [draw.TRUTH, draw.fade(draw.TRUTH, 0.65)], tol=15, band=band).sum() > 20, "ground truth drawn"
    # constant-velocity forecasts of a walk with a rising hand: small but not zero error
    errs = {k: np.mean(v) for k, v in r.errors.items()}
    assert set(errs) <= {0.5, 1.0, 1.5} and 0.5 in errs
    assert all(0.0 <= e < 0.2 for e in errs.values()) and errs[1.5] > errs[0.5]
    r.errors.clear()
    r.draw(int(times[-1]), len(times) - 1, len(times))  # its future is past the end of the recording
    assert not r.errors


def test_stale_person_is_not_drawn(tmp_path):
    path = tmp_path / "leaves.mcap"
    dt = int(1e9 / FPS)
    with RecordingWriter(path) as w:
        for f in range(45):
            for i, pid in enumerate(("p0", "p1")):
                if pid == "p1" and f >= 15:  # p1 leaves after 0.5 s
                    continue
                msg = SkeletonFrame(scene=SCENE, person=pid, layout="intergen22", joints=person_at(0.0, i),
                                    capture_time_ns=T0_NS + f * dt, seq=f)
                cid = w.channel(keys.skeleton(NS, SCENE, pid), schema(SkeletonFrame))
                w.write(cid, encode(msg), T0_NS + f * dt, T0_NS + f * dt, f)
    r = Renderer(load_timeline(path), RenderOptions(width=480, height=270, robot="", stale_s=0.3))
    orange = draw.person_colours(1)[0]
    assert _colour_pixels(r.draw(T0_NS + 10 * dt, 10, 45), orange) > 50
    assert _colour_pixels(r.draw(T0_NS + 44 * dt, 44, 45), orange) == 0


def test_robot_is_drawn_from_fk(recording):
    path, _ = recording
    tl = load_timeline(path)
    with_robot = Renderer(tl, RenderOptions(width=480, height=270))
    assert with_robot.robot_fig is not None and with_robot.robot_person == "p1"
    without = Renderer(tl, RenderOptions(width=480, height=270, robot=""))
    t = int(with_robot.frame_times(30.0)[20])
    assert _colour_pixels(with_robot.draw(t, 20, 60), draw.ROBOT, tol=25) > 40
    assert _colour_pixels(without.draw(t, 20, 60), draw.ROBOT, tol=25) == 0


def test_unknown_scene_names_the_scenes(recording, tmp_path):
    path, _ = recording
    with pytest.raises(TimelineError, match=r"scene 'nope'.*\['s0'\]"):
        render(path, tmp_path / "x.mp4", RenderOptions(scene="nope", robot=""))


def test_bad_output_extension(recording, tmp_path):
    path, _ = recording
    with pytest.raises(VideoError, match=r"\.avi"):
        render(path, tmp_path / "x.avi", RenderOptions(robot=""))


def test_camera_projection():
    cam = Camera.look_at([0, 1, 5], [0, 1, 0], 640, 480)
    uv, ok = cam.project(np.array([[0, 1, 0], [1, 1, 0], [0, 2, 0], [0, 1, 10]]))
    np.testing.assert_allclose(uv[0], [320, 240])
    assert uv[1, 0] > 320 and uv[2, 1] < 240  # +x is right, +y is up on screen
    assert ok[:3].all() and not ok[3]  # behind the camera


def test_cli_render(recording, tmp_path):
    from typer.testing import CliRunner

    from services.cli import app

    path, _ = recording
    out = tmp_path / "cli.gif"
    res = CliRunner().invoke(app, ["render", str(path), "-o", str(out), "--no-robot", "--max-frames", "5",
                                   "--size", "320x180"])
    assert res.exit_code == 0, res.output
    assert "5 frames" in res.output and out.is_file()
    bad = CliRunner().invoke(app, ["render", str(path), "-o", str(tmp_path / "y.mp4"), "--scene", "zz"])
    assert bad.exit_code == 2 and "zz" in bad.output
