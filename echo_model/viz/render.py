"""Render a recording to a video: observed skeletons, fading forecasts, the robot, time and intent.

One output frame per 1/fps of recording time, from the first to the last skeleton (or
forecast) of the scene. At each frame time t every stream shows its newest message at or
before t; a person whose newest skeleton is older than `stale_s` is not drawn (it left the
scene, or the tracker lost them), so the video never shows a pose that was not there.

Legibility rules (each one is checked by tests/test_render.py):

- the camera looks square-on to the line between the two people (plus a small azimuth), so
  they stand side by side, and it follows them: every frame is fitted to the people and the
  robot seen around that instant (a short window, so it moves smoothly), between the caption
  rows at the top and the legend at the bottom;
- the robot is drawn beside the person it replaces, turned the same way, not on top of them;
- forecast ghosts (and the optional ground truth) are drawn first, observed poses last with a
  white outline, so a forecast never hides what was seen;
- left limbs in the person's colour, right limbs in a darker shade; the legend says so.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from echo_model.progress import QUIET, Progress
from echo_model.viz import draw
from echo_model.viz.camera import Camera, Shot, fit_shot, shot_camera, view_direction
from echo_model.viz.timeline import SceneTimeline, Timeline, TimelineError, load_timeline
from echo_model.viz.video import VideoWriter
from protocol.layouts import J

log = logging.getLogger("echo_model.viz.render")

FORECAST_SAMPLES = 3  # forecast poses drawn per person, evenly over the horizon (0.5, 1.0, 1.5 s)
TRACK_JOINTS = (J["l_wrist"], J["r_wrist"], J["head"])  # joints whose forecast path is drawn
FOLLOW_WINDOW_S = (-0.6, 0.5)  # the camera frames what is seen in this window around each frame
FOLLOW_SAMPLES = 8
TURN_WINDOW_S = 1.5  # the camera turns with the line between the people, averaged over +-this
TRUTH_TOLERANCE_NS = 25_000_000  # a recorded skeleton this close to a forecast step is its truth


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
    elevation_deg: float = 8.0
    stale_s: float = 0.5
    max_frames: int | None = None
    truth: bool = False  # overlay the recorded future (ground truth) and print the forecast's error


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
    size_bytes: int = 0
    mean_error_mm: dict[float, float] = field(default_factory=dict)  # horizon s -> mean JPE over frames (--truth)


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
        raise TimelineError(f"{tl.path}: robot {name!r} has no joint commands or targets; "
                            f"the recording has {sorted(tl.robots) or 'no robot'} (or use --no-robot)")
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


def _across(st: SceneTimeline, persons: list[str]) -> np.ndarray:
    """Median horizontal direction first person → last person (the camera's left → right)."""
    if len(persons) < 2 or persons[0] not in st.skeletons or persons[-1] not in st.skeletons:
        return np.array([1.0, 0.0, 0.0])
    a, b = st.skeletons[persons[0]], st.skeletons[persons[-1]]
    step = max(1, len(a.items) // 100)
    diffs = []
    for t, pose in zip(a.times[::step], a.items[::step]):
        hit = b.at(t)
        if hit is not None:
            diffs.append(hit[1].joints[J["pelvis"]] - pose.joints[J["pelvis"]])
    if not diffs:
        return np.array([1.0, 0.0, 0.0])
    d = np.median(np.asarray(diffs, dtype=np.float64), axis=0)
    d[1] = 0.0
    return d if np.linalg.norm(d) > 1e-6 else np.array([1.0, 0.0, 0.0])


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
        self.style = draw.TextStyle.for_width(opts.width)
        self.across = _across(self.scene, self.persons)  # overall left → right; the camera keeps its sign
        self._robot_rest = None
        if self.robot_fig is not None:
            self._robot_rest = self.robot_fig.body_points(np.zeros((1, len(self.robot_fig.joint_names)),
                                                                   dtype=np.float32))[0]
        self.legend_items = self._legend_items()
        top = self.style.pad + self._caption_rows() * self.style.line_height + self.style.pad
        bottom = opts.height - draw.legend_height(self.legend_items, opts.width, self.style) - self.style.pad
        self.band = (float(top), float(max(bottom, top + 32)))
        self.forecasts_shown: set[int] = set()
        self.errors: dict[float, list[float]] = {}  # horizon s -> per-frame mean JPE (m), with truth
        self._last_shot: Shot | None = None
        self._last_across: np.ndarray | None = None  # frames are drawn in order: the camera keeps turning one way

    # ------------------------------------------------------------------ what is where at t
    def frame_times(self, fps: float) -> np.ndarray:
        n = int(np.floor((self.t1 - self.t0) * fps / 1e9 + 1e-6)) + 1
        if self.opts.max_frames is not None:
            n = min(n, self.opts.max_frames)
        return self.t0 + np.round(np.arange(n) * 1e9 / fps).astype(np.int64)

    def observed_at(self, t: int) -> dict[str, tuple]:
        """person → (joints, valid, source) of the newest skeleton at or before t that is not stale."""
        stale_ns = int(self.opts.stale_s * 1e9)
        out = {}
        for pid, track in self.scene.skeletons.items():
            hit = track.at(t)
            if hit is not None and t - hit[0] <= stale_ns:
                out[pid] = (hit[1].joints, hit[1].valid, hit[1].source)
        return out

    def _robot_base(self, poses: dict[str, np.ndarray]):
        from echo_model.viz.robot import beside_pose

        centre = np.mean([p[J["pelvis"]] for p in poses.values()], axis=0) if poses else np.zeros(3)
        return beside_pose(poses, self.robot_person, centre)

    def _robot_points(self, t: int, poses: dict[str, np.ndarray]) -> np.ndarray | None:
        from echo_model.viz.robot import place

        q = self.robot_tl.positions_at(t) if self.robot_tl else None
        if q is None:
            return None
        pos, rot = self._robot_base(poses)
        return place(self.robot_fig.body_points(q)[0], pos, rot, self.robot_fig.floor_lift)

    def forward_at(self, t: int) -> np.ndarray:
        """View direction at t: square-on (plus azimuth) to the line between the first and last person.

        The line is averaged over a window as an axis (doubled angles weighted by distance), so
        the camera turns smoothly as the people move round each other, and does not swing round
        when they swap sides.
        """
        c = s = 0.0
        if len(self.persons) >= 2:
            for dt in np.linspace(-TURN_WINDOW_S, TURN_WINDOW_S, 25):
                seen = self.observed_at(min(max(int(t + dt * 1e9), self.t0), self.t1))
                if self.persons[0] in seen and self.persons[-1] in seen:
                    d = seen[self.persons[-1]][0][J["pelvis"]] - seen[self.persons[0]][0][J["pelvis"]]
                    # triangular weights: a jump (a looped source switching clips) fades in, not snaps
                    w = float(np.hypot(d[0], d[2])) * (1.0 - abs(dt) / (TURN_WINDOW_S * 1.04))
                    theta = float(np.arctan2(d[2], d[0]))
                    c, s = c + w * np.cos(2 * theta), s + w * np.sin(2 * theta)
        ref = self._last_across if self._last_across is not None else self.across
        across = ref
        if np.hypot(c, s) > 0.05:
            theta = 0.5 * np.arctan2(s, c)
            axis = np.array([np.cos(theta), 0.0, np.sin(theta)])
            across = axis if axis @ ref >= 0 else -axis  # an axis has two signs: keep turning the same way
        self._last_across = across
        return view_direction(across, self.opts.azimuth_deg, self.opts.elevation_deg)

    def shot_at(self, t: int, forward: np.ndarray | None = None) -> Shot:
        """The camera follows: one fit over what is seen in a window around t (target mean, widest zoom)."""
        forward = self.forward_at(t) if forward is None else forward
        lo, hi = FOLLOW_WINDOW_S
        shots = []
        for dt in np.linspace(lo, hi, FOLLOW_SAMPLES):
            ts = int(t + dt * 1e9)
            poses = {pid: v[0] for pid, v in self.observed_at(min(max(ts, self.t0), self.t1)).items()}
            pts = list(poses.values())
            if self._robot_rest is not None and self.robot_tl is not None and poses:
                from echo_model.viz.robot import place

                pos, rot = self._robot_base(poses)
                pts.append(place(self._robot_rest, pos, rot, self.robot_fig.floor_lift))
            if not pts:
                continue
            shot = fit_shot(np.concatenate(pts, axis=0), forward, self.opts.width, self.band)
            if shot is not None:
                shots.append(shot)
        if not shots:
            if self._last_shot is not None:
                return self._last_shot
            fc = self.scene.forecasts.at(t) or (self.scene.forecasts.items and (0, self.scene.forecasts.items[0]))
            pts = fc[1].joints[:, 0].reshape(-1, 3) if fc else np.array([[0.0, 0.9, 0.0]])
            shots = [fit_shot(pts, forward, self.opts.width, self.band)]
        shot = Shot(np.mean([s.target for s in shots], axis=0), max(s.distance for s in shots))
        self._last_shot = shot
        return shot

    def camera_at(self, t: int) -> Camera:
        forward = self.forward_at(t)
        return shot_camera(self.shot_at(t, forward), forward, self.opts.width, self.opts.height, self.band)

    def truth(self, fc, pid: str, step: int, source: str | None) -> np.ndarray | None:
        """The recorded pose of `pid` at forecast step `step` (1-based), if the recording has it."""
        track = self.scene.skeletons.get(pid)
        if track is None:
            return None
        t = fc.input_capture_time_ns + int(round(step * 1e9 / fc.fps))
        hit = track.at(t + TRUTH_TOLERANCE_NS)
        if hit is None or abs(hit[0] - t) > TRUTH_TOLERANCE_NS:
            return None
        if source is not None and hit[1].source != source:  # a looped source jumped to another clip
            return None
        return hit[1].joints

    # ------------------------------------------------------------------ captions and legend
    def _caption_rows(self) -> int:
        return 3 + (1 if self.opts.truth else 0)

    def _legend_items(self) -> list[draw.LegendItem]:
        st = self.scene
        thick = max(2, int(round(self.opts.height / 130)))
        horizon = st.forecasts.items[-1].joints.shape[1] / st.forecasts.items[-1].fps if len(st.forecasts) else None
        forecast_persons = {p for f in st.forecasts.items[-1:] for p in f.persons}
        items = []
        for pid in self.persons:
            obs, fut = draw.person_colours(self.slot[pid])
            if pid in st.skeletons:
                items.append(draw.LegendItem(f"{pid} left/right", ((obs, thick), (draw.right_side(obs), thick))))
            if horizon is not None and pid in forecast_persons:
                items.append(draw.LegendItem(f"{pid} forecast to +{horizon:.1f} s", ((fut, 1), (draw.fade(fut, 0.4), 1))))
        if self.robot_fig is not None:
            who = f" as {self.robot_person}" if self.robot_person else ""
            items.append(draw.LegendItem(f"{self.robot_fig.name}{who}", ((draw.ROBOT, thick),)))
        if self.opts.truth and horizon is not None:
            items.append(draw.LegendItem("ground truth", ((draw.TRUTH, 1),)))
        return items

    # ------------------------------------------------------------------ one frame
    def draw(self, t: int, index: int, total: int) -> np.ndarray:
        opts, st = self.opts, self.scene
        cam = self.camera_at(t)
        img = np.empty((opts.height, opts.width, 3), dtype=np.uint8)
        img[:] = draw.BACKGROUND
        shot = self._last_shot
        draw.floor_grid(img, cam, shot.target, 2.5)
        thick = max(2, int(round(opts.height / 130)))

        seen = self.observed_at(t)
        stale_ns = int(opts.stale_s * 1e9)
        fc_hit = st.forecasts.at(t)
        fc = fc_hit[1] if fc_hit is not None and t - fc_hit[0] <= stale_ns else None
        errors: dict[float, list[float]] = {}
        if fc is not None:  # forecast ghosts (and the truth) first: the observed poses go on top
            self.forecasts_shown.add(fc.seq)
            h = fc.joints.shape[1]
            steps = sorted({int(round(k)) for k in np.linspace(h / FORECAST_SAMPLES, h, FORECAST_SAMPLES)} - {0})
            for pi, pid in enumerate(fc.persons):
                colour = draw.person_colours(self.slot[pid])[1]
                source = self._source_at(pid, fc.input_capture_time_ns)
                for k in reversed(steps):  # far future first, so the near future is drawn on top
                    alpha = 1.0 - 0.7 * (k - 1) / max(h - 1, 1)
                    draw.skeleton(img, cam, fc.joints[pi, k - 1], None, draw.fade(colour, alpha),
                                  thickness=max(1, thick // 2), joint_radius=0)
                    if opts.truth:
                        true = self.truth(fc, pid, k, source)
                        if true is not None:
                            draw.skeleton(img, cam, true, None, draw.fade(draw.TRUTH, alpha), thickness=1, joint_radius=0)
                            err = float(np.linalg.norm(fc.joints[pi, k - 1] - true, axis=-1).mean())
                            errors.setdefault(round(k / fc.fps, 2), []).append(err)
                for j in TRACK_JOINTS:
                    draw.polyline(img, cam, fc.joints[pi, :, j], colour, 1, fade_to=0.25)
        for horizon, errs in errors.items():
            self.errors.setdefault(horizon, []).append(float(np.mean(errs)))

        robot_drawn = False
        if self.robot_fig is not None:
            pts = self._robot_points(t, {pid: v[0] for pid, v in seen.items()})
            if pts is not None:
                # every URDF joint as a thin link, the human-like parts (torso, head, arms) bold
                draw.segments(img, cam, pts, self.robot_fig.edges, draw.fade(draw.ROBOT, 0.55), 1)
                sem = self.robot_fig.semantic
                body = [(0, sem[0]), (sem[0], sem[1]), (sem[0], sem[2]), (sem[2], sem[3]), (sem[3], sem[4]),
                        (sem[0], sem[5]), (sem[5], sem[6]), (sem[6], sem[7])]
                draw.segments(img, cam, pts, [b for b in body if b[1] not in sem[5:]], draw.ROBOT, thick)
                draw.segments(img, cam, pts, [b for b in body if b[1] in sem[5:]], draw.right_side(draw.ROBOT), thick)
                robot_drawn = True

        for pid, (joints, valid, _) in sorted(seen.items()):
            obs = draw.person_colours(self.slot[pid])[0]
            draw.skeleton(img, cam, joints, valid, obs, thickness=thick, joint_radius=thick,
                          right=draw.right_side(obs), halo=max(1, thick // 2))

        intent_hit = st.intents.at(t)
        if intent_hit is not None:
            since = (intent_hit[0] - self.t0) / 1e9
            intent = f"{intent_hit[1].text or '(cleared)'}  (set at {since:.1f} s)"
        else:
            intent = (fc.intent if fc is not None else "") or "(none)"
        missing = sorted(p for p in st.skeletons if p not in seen)
        lines = [
            f"t = {(t - self.t0) / 1e9:.2f} s   frame {index + 1}/{total}   scene {st.scene}"
            + (f"   not seen: {', '.join(missing)}" if missing else ""),
            f"intent: {intent}",
        ]
        if fc is not None:
            horizon_s = fc.joints.shape[1] / fc.fps
            timing = ""
            if opts.width >= 720 and fc.timings_ms:
                timing = " (" + ", ".join(f"{k} {v:.1f} ms" for k, v in sorted(fc.timings_ms.items())[:3]) + ")"
            lines.append(f"forecast {fc.model_id.split('@')[0]} #{fc.seq}, {horizon_s:.1f} s ahead{timing}")
        else:
            lines.append("forecast: none yet")
        if opts.truth:
            if errors:
                lines.append("error vs truth: " + "   ".join(f"+{k:.1f} s {1000 * np.mean(v):.0f} mm"
                                                          for k, v in sorted(errors.items())))
            else:
                lines.append("error vs truth: future not in the recording")
        draw.text_lines(img, lines, self.style)
        legend = [i for i in self.legend_items if robot_drawn or i.swatches[0][0] != draw.ROBOT]
        draw.legend(img, legend, self.style)
        return img

    def palette(self) -> np.ndarray:
        """(N, 3) BGR colours this renderer draws with (a GIF palette must hold them all)."""
        cols = [draw.BACKGROUND, draw.FLOOR, draw.TEXT, draw.HALO, draw.ROBOT, draw.right_side(draw.ROBOT),
                draw.fade(draw.ROBOT, 0.55)]
        for pid in self.persons:
            obs, fut = draw.person_colours(self.slot[pid])
            cols += [obs, draw.right_side(obs)] + [draw.fade(fut, a) for a in (1.0, 0.65, 0.3)]
        if self.opts.truth:
            cols += [draw.fade(draw.TRUTH, a) for a in (1.0, 0.65, 0.3)]
        return np.array(cols, dtype=np.uint8)

    def _source_at(self, pid: str, t: int) -> str | None:
        track = self.scene.skeletons.get(pid)
        hit = track.at(t) if track is not None else None
        return hit[1].source if hit is not None else None


def render(recording: str | Path, out: str | Path, opts: RenderOptions | None = None,
           progress: Progress = QUIET) -> RenderReport:
    """Render one scene of `recording` into `out` (.mp4 or .gif)."""
    opts = opts or RenderOptions()
    out = Path(out)
    fps = opts.fps or (15.0 if out.suffix.lower() == ".gif" else 30.0)
    tl = load_timeline(recording, progress)
    r = Renderer(tl, opts)
    times = r.frame_times(fps)
    with VideoWriter(out, fps, (opts.width, opts.height), palette_hint=r.palette()) as writer, \
            progress(f"rendering {out.name}", total=len(times), unit="frame") as bar:
        for i, t in enumerate(times):
            writer.write(r.draw(int(t), i, len(times)))
            bar.update()
    for note in r.notes:
        log.info("%s", note)
    report = RenderReport(
        path=out, frames=len(times), fps=fps, scene=r.scene.scene, persons=r.persons,
        forecasts_shown=len(r.forecasts_shown), robot=r.robot_fig.name if r.robot_fig else None,
        duration_s=len(times) / fps, notes=r.notes, size_bytes=out.stat().st_size,
        mean_error_mm={k: 1000 * float(np.mean(v)) for k, v in sorted(r.errors.items())},
    )
    log.info("wrote %s: %d frames at %.1f fps, scene %s, persons %s, %d forecasts, robot %s",
             out, report.frames, fps, report.scene, report.persons, report.forecasts_shown, report.robot)
    return report
