"""Render a recording to a video: observed skeletons, fading forecasts, the robot, time and intent.

One output frame per 1/fps of recording time, from the first to the last skeleton (or
forecast) of the scene. At each frame time t every stream shows its newest message at or
before t; a person whose newest skeleton is older than `stale_s` is not drawn (it left the
scene, or the tracker lost them), so the video never shows a pose that was not there.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from echo_model.viz import draw
from echo_model.viz.camera import Camera
from echo_model.viz.timeline import SceneTimeline, Timeline, TimelineError, load_timeline
from echo_model.viz.video import VideoWriter
from protocol.layouts import J

log = logging.getLogger("echo_model.viz.render")

FORECAST_SAMPLES = 4  # forecast poses drawn per person, evenly over the horizon
TRACK_JOINTS = (J["l_wrist"], J["r_wrist"], J["head"])  # joints whose forecast path is drawn


@dataclass
class RenderOptions:
    fps: float | None = None  # None: 30 for mp4, 15 for gif
    width: int = 960
    height: int = 540
    scene: str | None = None
    robot: str | None = None  # None: the (only) robot in the recording; "" = draw no robot
    robot_person: str | None = None  # None: the person of the robot's JointTargets
    robot_search_path: object = None
    azimuth_deg: float = 25.0
    elevation_deg: float = 18.0
    stale_s: float = 0.5
    max_frames: int | None = None


@dataclass
class RenderReport:
    path: Path
    frames: int
    fps: float
    scene: str
    persons: list[str]
    forecasts_shown: int
    robot: str | None
    duration_s: float
    notes: list[str] = field(default_factory=list)


def _pick_robot(tl: Timeline, opts: RenderOptions, notes: list[str]):
    """(RobotTimeline, RobotFigure) or (None, None), with a note saying why not."""
    if opts.robot == "":
        return None, None
    name = opts.robot
    if name is None:
        if not tl.robots:
            return None, None
        name = sorted(tl.robots)[0]
        if len(tl.robots) > 1:
            notes.append(f"robots {sorted(tl.robots)} in the recording; drawing {name} (choose with --robot)")
    rt = tl.robots.get(name)
    if rt is None:
        raise TimelineError(f"{tl.path}: robot {name!r} has no joint commands or targets; it has {sorted(tl.robots) or 'none'}")
    from echo_model.viz.robot import RobotFigure

    try:
        fig = RobotFigure.load(name, opts.robot_search_path)
    except Exception as exc:  # URDF missing on this machine, unknown robot: render the humans anyway
        notes.append(f"robot {name} not drawn: {exc}")
        log.warning("robot %s not drawn: %s", name, exc)
        return None, None
    names = rt.joint_names()
    if names is not None and list(names) != list(fig.joint_names):
        notes.append(f"robot {name} not drawn: recorded joints {names} differ from the model's {list(fig.joint_names)}")
        log.warning("%s", notes[-1])
        return None, None
    return rt, fig


def _scene_points(st: SceneTimeline) -> np.ndarray:
    pts = [p.joints for tr in st.skeletons.values() for p in tr.items[:: max(1, len(tr.items) // 50)]]
    for fc in st.forecasts.items[:: max(1, len(st.forecasts.items) // 20)]:
        pts.append(fc.joints.reshape(-1, 3))
    return np.concatenate(pts, axis=0) if pts else np.zeros((1, 3))


class Renderer:
    """Draws frames of one scene of a timeline (usable without writing a file, e.g. tests)."""

    def __init__(self, tl: Timeline, opts: RenderOptions) -> None:
        self.tl, self.opts = tl, opts
        self.notes: list[str] = []
        self.scene = tl.scene(opts.scene)
        span = self.scene.span_ns()
        if span is None:
            raise TimelineError(f"{tl.path}: scene {self.scene.scene!r} has no skeletons or forecasts to render")
        self.t0, self.t1 = span
        self.robot_tl, self.robot_fig = _pick_robot(tl, opts, self.notes)
        self.robot_person = opts.robot_person or (self.robot_tl.person() if self.robot_tl else None)
        self.persons = sorted(set(self.scene.persons) | {p for f in self.scene.forecasts.items for p in f.persons})
        self.slot = {p: i for i, p in enumerate(self.persons)}
        pts = _scene_points(self.scene)
        self.floor_centre = np.median(pts, axis=0)
        self.floor_half = float(np.clip(np.abs(pts[:, [0, 2]] - self.floor_centre[[0, 2]]).max() + 0.8, 1.5, 6.0))
        frame_pts = pts if self.robot_fig is None else np.concatenate([pts, pts + [0, 0.7, 0]])
        self.cam = Camera.framing(frame_pts, opts.width, opts.height, opts.azimuth_deg, opts.elevation_deg)
        self.forecasts_shown: set[int] = set()
        self._base: np.ndarray | None = None

    def frame_times(self, fps: float) -> np.ndarray:
        n = int(np.floor((self.t1 - self.t0) * fps / 1e9 + 1e-6)) + 1
        if self.opts.max_frames is not None:
            n = min(n, self.opts.max_frames)
        return self.t0 + np.round(np.arange(n) * 1e9 / fps).astype(np.int64)

    def _robot_pose(self, t: int, world_poses: dict[str, np.ndarray]):
        from echo_model.viz.robot import base_pose, place

        q = self.robot_tl.positions_at(t) if self.robot_tl else None
        if q is None:
            return None
        pos, rot = base_pose(world_poses, self.robot_person, self.floor_centre)
        return place(self.robot_fig.body_points(q)[0], pos, rot, self.robot_fig.floor_lift)

    def draw(self, t: int, index: int, total: int) -> np.ndarray:
        opts, st, cam = self.opts, self.scene, self.cam
        if self._base is None:  # background and floor do not move: draw them once
            self._base = np.empty((opts.height, opts.width, 3), dtype=np.uint8)
            self._base[:] = draw.BACKGROUND
            draw.floor_grid(self._base, cam, self.floor_centre, self.floor_half)
        img = self._base.copy()
        stale_ns = int(opts.stale_s * 1e9)

        observed: dict[str, np.ndarray] = {}
        for pid, track in st.skeletons.items():
            hit = track.at(t)
            if hit is None or t - hit[0] > stale_ns:
                continue
            observed[pid] = hit[1].joints
            draw.skeleton(img, cam, hit[1].joints, hit[1].valid, draw.person_colours(self.slot[pid])[0])

        fc_hit = st.forecasts.at(t)
        fc = fc_hit[1] if fc_hit is not None and t - fc_hit[0] <= stale_ns else None
        if fc is not None:
            self.forecasts_shown.add(fc.seq)
            h = fc.joints.shape[1]
            steps = sorted({int(round(k)) for k in np.linspace(h / FORECAST_SAMPLES, h, FORECAST_SAMPLES)} - {0})
            for pi, pid in enumerate(fc.persons):
                colour = draw.person_colours(self.slot[pid])[1]
                for k in reversed(steps):  # far future first, so the near future is drawn on top
                    alpha = 1.0 - 0.75 * (k - 1) / max(h - 1, 1)
                    draw.skeleton(img, cam, fc.joints[pi, k - 1], None, draw.fade(colour, alpha), thickness=2, joint_radius=0)
                for j in TRACK_JOINTS:
                    draw.polyline(img, cam, fc.joints[pi, :, j], colour, 1, fade_to=0.25)

        robot_drawn = False
        if self.robot_fig is not None:
            pts = self._robot_pose(t, observed)
            if pts is not None:
                # every URDF joint as a thin link, the human-like parts (torso, head, arms) bold
                draw.segments(img, cam, pts, self.robot_fig.edges, draw.fade(draw.ROBOT, 0.55), 1)
                sem = self.robot_fig.semantic
                body = [(0, sem[0]), (sem[0], sem[1]), (sem[0], sem[2]), (sem[2], sem[3]), (sem[3], sem[4]),
                        (sem[0], sem[5]), (sem[5], sem[6]), (sem[6], sem[7])]
                draw.segments(img, cam, pts, body, draw.ROBOT, 3)
                robot_drawn = True

        intent_hit = st.intents.at(t)
        intent = intent_hit[1].text if intent_hit is not None else (fc.intent if fc is not None else "")
        lines = [
            f"t = {(t - self.t0) / 1e9:6.2f} s   frame {index + 1}/{total}   scene {st.scene}",
            f"intent: {intent or '(none)'}",
        ]
        if fc is not None:
            horizon_s = fc.joints.shape[1] / fc.fps
            timing = ", ".join(f"{k} {v:.1f} ms" for k, v in sorted(fc.timings_ms.items())[:3])
            lines.append(f"forecast {fc.model_id} #{fc.seq}: {horizon_s:.1f} s ahead" + (f" ({timing})" if timing else ""))
        missing = [p for p in st.skeletons if p not in observed]
        if missing:
            lines.append("not seen: " + ", ".join(sorted(missing)))
        draw.text_lines(img, lines)
        items = []
        for pid in self.persons:
            obs, fut = draw.person_colours(self.slot[pid])
            if pid in st.skeletons:
                items.append(draw.LegendItem(f"{pid} observed", obs))
            if any(pid in f.persons for f in st.forecasts.items[-1:]):
                items.append(draw.LegendItem(f"{pid} forecast", fut))
        if robot_drawn:
            items.append(draw.LegendItem(f"{self.robot_fig.name}" + (f" (as {self.robot_person})" if self.robot_person else ""), draw.ROBOT))
        draw.legend(img, items)
        return img


def render(recording: str | Path, out: str | Path, opts: RenderOptions | None = None) -> RenderReport:
    """Render one scene of `recording` into `out` (.mp4 or .gif)."""
    opts = opts or RenderOptions()
    out = Path(out)
    fps = opts.fps or (15.0 if out.suffix.lower() == ".gif" else 30.0)
    tl = load_timeline(recording)
    r = Renderer(tl, opts)
    times = r.frame_times(fps)
    with VideoWriter(out, fps, (opts.width, opts.height)) as writer:
        for i, t in enumerate(times):
            writer.write(r.draw(int(t), i, len(times)))
    for note in r.notes:
        log.info("%s", note)
    report = RenderReport(
        path=out, frames=len(times), fps=fps, scene=r.scene.scene, persons=r.persons,
        forecasts_shown=len(r.forecasts_shown), robot=r.robot_fig.name if r.robot_fig else None,
        duration_s=len(times) / fps, notes=r.notes,
    )
    log.info("wrote %s: %d frames at %.1f fps, scene %s, persons %s, %d forecasts, robot %s",
             out, report.frames, fps, report.scene, report.persons, report.forecasts_shown, report.robot)
    return report
