"""Export a recording for Foxglove: well-known ``foxglove.*`` schemas beside the original streams.

Foxglove's 3D panel draws ``foxglove.SceneUpdate`` entities and ``foxglove.FrameTransforms``;
its plot panel plots any numeric field, and ``foxglove.JointStates`` puts every joint's
position/velocity/acceleration under one name each. The exported file keeps every original
message (so nothing is lost) and adds:

| topic | schema | what |
|---|---|---|
| ``/foxglove/<scene>/humans`` | foxglove.SceneUpdate | observed skeletons: joint spheres + bone lines, per capture |
| ``/foxglove/<scene>/forecast`` | foxglove.SceneUpdate | forecast poses over the horizon, fading, + wrist/head paths |
| ``/foxglove/<scene>/intent`` | foxglove.SceneUpdate | the intent as a text label |
| ``/tf`` | foxglove.FrameTransforms | world → robot root (where it stands) and every URDF joint, from FK |
| ``/foxglove/robot/<robot>/links`` | foxglove.SceneUpdate | the robot's link drawing in its root frame |
| ``/foxglove/robot/<robot>/joints`` | foxglove.JointStates | every JointCommand, plot-friendly |
| ``/foxglove/robot/<robot>/state`` | foxglove.JointStates | every measured JointState (sim, ROS 2 robot) |

Schemas come from the ``foxglove-schemas-protobuf`` package (Foxglove's published .proto
definitions, precompiled); each MCAP schema record holds the full FileDescriptorSet.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger("echo_model.viz.foxglove")

WORLD = "world"
SKELETON_LIFETIME_S = 0.5  # an entity not refreshed for this long disappears (person lost)
FORECAST_STEPS = 4


@dataclass
class ExportReport:
    path: Path
    copied: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


_FDS_CACHE: dict[str, bytes] = {}


def _fds(descriptor) -> bytes:
    """Serialised FileDescriptorSet of a message's file and all its dependencies (cached per type)."""
    if descriptor.full_name in _FDS_CACHE:
        return _FDS_CACHE[descriptor.full_name]
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fds.file.add().CopyFrom(descriptor_pb2.FileDescriptorProto.FromString(fd.serialized_pb))

    add(descriptor.file)
    _FDS_CACHE[descriptor.full_name] = fds.SerializeToString()
    return _FDS_CACHE[descriptor.full_name]


def _stamp(msg, t_ns: int) -> None:
    msg.FromNanoseconds(int(t_ns))


def _colour(c, rgba: tuple[float, float, float, float]) -> None:
    c.r, c.g, c.b, c.a = rgba


def _quat(r: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix → (x, y, z, w) unit quaternion."""
    m = np.asarray(r, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return x / n, y / n, z / n, w / n


# Foxglove's 3D panel is Z up; our world is Y up. One fixed transform (x, y, z) -> (x, -z, y)
# re-expresses every point so people stand upright in the panel without a custom frame.
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _z_up(points: np.ndarray) -> np.ndarray:
    return np.asarray(points, dtype=np.float64) @ Y_UP_TO_Z_UP.T


_PERSON_RGBA = ((0.1, 0.35, 0.7, 1.0), (0.9, 0.45, 0.1, 1.0), (0.35, 0.35, 0.35, 1.0), (0.6, 0.15, 0.5, 1.0))
_FORECAST_RGBA = ((0.15, 0.75, 0.9, 1.0), (0.85, 0.25, 0.75, 1.0), (0.6, 0.6, 0.6, 1.0), (0.9, 0.5, 0.8, 1.0))


def _slots(persons) -> dict[str, int]:
    return {p: i for i, p in enumerate(sorted(persons))}


class FoxgloveMessages:
    """Builds foxglove.* messages from ECHO-HRI messages, one at a time (export and live bridge)."""

    def __init__(self) -> None:
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
        from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        self.SceneUpdate, self.FrameTransforms, self.JointStates = SceneUpdate, FrameTransforms, JointStates

    # ------------------------------------------------------------------ humans
    def _skeleton_entity(self, update, entity_id: str, t_ns: int, joints: np.ndarray, valid, rgba, lifetime_s: float,
                         spheres: bool = True) -> None:
        from protocol.layouts import INTERGEN22_BONES

        e = update.entities.add()
        _stamp(e.timestamp, t_ns)
        e.frame_id, e.id = WORLD, entity_id
        if lifetime_s > 0:
            e.lifetime.FromNanoseconds(int(lifetime_s * 1e9))
        pts = _z_up(joints)
        if spheres:
            for i, p in enumerate(pts):
                s = e.spheres.add()
                s.pose.position.x, s.pose.position.y, s.pose.position.z = map(float, p)
                s.pose.orientation.w = 1.0
                size = 0.05 if valid is None or valid[i] else 0.025  # unmeasured joints smaller
                s.size.x = s.size.y = s.size.z = size
                _colour(s.color, rgba)
        line = e.lines.add()
        line.type = 2  # LINE_LIST
        line.thickness = 0.02
        line.pose.orientation.w = 1.0
        for a, b in INTERGEN22_BONES:
            for k in (a, b):
                q = line.points.add()
                q.x, q.y, q.z = map(float, pts[k])
        _colour(line.color, rgba)

    def skeleton(self, scene: str, person: str, t_ns: int, joints: np.ndarray, valid, slot: int) -> tuple[str, Any]:
        u = self.SceneUpdate()
        self._skeleton_entity(u, f"{scene}/{person}/observed", t_ns, joints, valid,
                              _PERSON_RGBA[slot % len(_PERSON_RGBA)], SKELETON_LIFETIME_S)
        return f"/foxglove/{scene}/humans", u

    def forecast(self, fc, t_ns: int, slots: dict[str, int]) -> tuple[str, Any]:
        from protocol.layouts import J

        u = self.SceneUpdate()
        h = fc.joints.shape[1]
        steps = sorted({int(round(k)) for k in np.linspace(h / FORECAST_STEPS, h, FORECAST_STEPS)} - {0})
        for pi, pid in enumerate(fc.persons):
            r, g, b, _ = _FORECAST_RGBA[slots.get(pid, pi) % len(_FORECAST_RGBA)]
            for k in steps:
                alpha = 1.0 - 0.75 * (k - 1) / max(h - 1, 1)
                self._skeleton_entity(u, f"{fc.scene}/{pid}/forecast/{k}", t_ns, fc.joints[pi, k - 1], None,
                                      (r, g, b, alpha), SKELETON_LIFETIME_S, spheres=False)
            e = u.entities.add()
            _stamp(e.timestamp, t_ns)
            e.frame_id, e.id = WORLD, f"{fc.scene}/{pid}/forecast/paths"
            e.lifetime.FromNanoseconds(int(SKELETON_LIFETIME_S * 1e9))
            for j in (J["l_wrist"], J["r_wrist"], J["head"]):
                line = e.lines.add()
                line.type = 0  # LINE_STRIP
                line.thickness = 0.01
                line.pose.orientation.w = 1.0
                for k, p in enumerate(_z_up(fc.joints[pi, :, j])):
                    q = line.points.add()
                    q.x, q.y, q.z = map(float, p)
                    c = line.colors.add()
                    _colour(c, (r, g, b, 1.0 - 0.75 * k / max(h - 1, 1)))
        return f"/foxglove/{fc.scene}/forecast", u

    def intent(self, intent, t_ns: int) -> tuple[str, Any]:
        u = self.SceneUpdate()
        e = u.entities.add()
        _stamp(e.timestamp, t_ns)
        e.frame_id, e.id = WORLD, f"{intent.scene}/intent"
        txt = e.texts.add()
        txt.pose.position.z = 2.1
        txt.pose.orientation.w = 1.0
        txt.billboard, txt.scale_invariant, txt.font_size = True, True, 18.0
        txt.text = intent.text or "(no intent)"
        _colour(txt.color, (0.1, 0.1, 0.1, 1.0))
        return f"/foxglove/{intent.scene}/intent", u

    # ------------------------------------------------------------------ robots
    def joint_states(self, cmd, t_ns: int) -> tuple[str, Any]:
        js = self.JointStates()
        _stamp(js.timestamp, t_ns)
        for n, p, v, a in zip(cmd.joint_names, cmd.positions, cmd.velocities, cmd.accelerations):
            j = js.joints.add()
            j.name, j.position, j.velocity, j.acceleration = n, float(p), float(v), float(a)
        return f"/foxglove/robot/{cmd.robot}/joints", js

    def measured_joint_states(self, state, t_ns: int) -> tuple[str, Any]:
        """A measured JointState; velocity/effort only where the source measured them."""
        js = self.JointStates()
        _stamp(js.timestamp, t_ns)
        for i, (n, p) in enumerate(zip(state.joint_names, state.positions)):
            j = js.joints.add()
            j.name, j.position = n, float(p)
            if state.velocities is not None:
                j.velocity = float(state.velocities[i])
            if state.efforts is not None:
                j.effort = float(state.efforts[i])
        return f"/foxglove/robot/{state.robot}/state", js

    def robot_frames(self, fig, times: list[int], q: np.ndarray, bases: list[tuple[np.ndarray, np.ndarray]]
                     ) -> list[tuple[str, int, Any]]:
        """/tf and the link drawing for joint vectors q (B, J) at `times`, standing at `bases`."""
        name = fig.name
        mats = fig.link_matrices(q)  # (B, L, 4, 4) in the root frame
        index = {l: i for i, l in enumerate(fig.links)}
        rel_pairs = [(p, c) for c, (p, _) in fig.parent_of.items() if p in index and c in index]
        pts_root = mats[:, :, :3, 3]
        par = [index[p] for p, _ in rel_pairs]
        chi = [index[c] for _, c in rel_pairs]
        rels = np.linalg.inv(mats[:, par]) @ mats[:, chi]  # (B, E, 4, 4) parent → child
        out = []
        for b, t in enumerate(times):
            pos, rot = bases[b]
            world_from_root = Y_UP_TO_Z_UP @ rot @ fig.root_to_body
            origin = Y_UP_TO_Z_UP @ (pos + np.array([0.0, fig.floor_lift, 0.0]))
            ft = self.FrameTransforms()
            tr0 = ft.transforms.add()
            _stamp(tr0.timestamp, t)
            tr0.parent_frame_id, tr0.child_frame_id = WORLD, f"{name}/{fig.links[0]}"
            tr0.translation.x, tr0.translation.y, tr0.translation.z = map(float, origin)
            tr0.rotation.x, tr0.rotation.y, tr0.rotation.z, tr0.rotation.w = _quat(world_from_root)
            for e_i, (parent, child) in enumerate(rel_pairs):
                rel = rels[b, e_i]
                tr = ft.transforms.add()
                _stamp(tr.timestamp, t)
                tr.parent_frame_id, tr.child_frame_id = f"{name}/{parent}", f"{name}/{child}"
                tr.translation.x, tr.translation.y, tr.translation.z = map(float, rel[:3, 3])
                tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w = _quat(rel[:3, :3])
            out.append(("/tf", t, ft))
            u = self.SceneUpdate()
            e = u.entities.add()
            _stamp(e.timestamp, t)
            e.frame_id, e.id = f"{name}/{fig.links[0]}", f"robot/{name}"
            e.frame_locked = True
            line = e.lines.add()
            line.type = 2
            line.thickness = 0.015
            line.pose.orientation.w = 1.0
            for a, c in fig.edges:
                for k in (a, c):
                    p = line.points.add()
                    p.x, p.y, p.z = map(float, pts_root[b, k])
            _colour(line.color, (0.2, 0.6, 0.15, 1.0))
            out.append((f"/foxglove/robot/{name}/links", t, u))
        return out


def load_figure(name: str, search_path, notes: list[str]):
    """The robot's FK link drawing, or None (with a note) where its URDF cannot be had."""
    from echo_model.viz.robot import RobotFigure

    try:
        return RobotFigure.load(name, search_path)
    except Exception as exc:  # no URDF here: joint states still exported, no tf/links
        notes.append(f"robot {name}: no /tf or link drawing ({exc})")
        log.warning("%s", notes[-1])
        return None


class FoxgloveExporter:
    """All foxglove messages of one timeline (see module docstring for the topics)."""

    def __init__(self, timeline, robot_search_path=None, tf_rate_hz: float = 30.0) -> None:
        self.fm = FoxgloveMessages()
        self.tl = timeline
        self.robot_search_path = robot_search_path
        self.tf_rate_hz = tf_rate_hz
        self.notes: list[str] = []

    def humans(self, scene) -> list[tuple[str, int, Any]]:
        out = []
        slots = _slots(set(scene.persons) | {p for f in scene.forecasts.items for p in f.persons})
        for pid, track in scene.skeletons.items():
            for t, pose in zip(track.times, track.items):
                topic, u = self.fm.skeleton(scene.scene, pid, t, pose.joints, pose.valid, slots[pid])
                out.append((topic, t, u))
        for t, fc in zip(scene.forecasts.times, scene.forecasts.items):
            topic, u = self.fm.forecast(fc, t, slots)
            out.append((topic, t, u))
        for t, intent in zip(scene.intents.times, scene.intents.items):
            topic, u = self.fm.intent(intent, t)
            out.append((topic, t, u))
        return out

    def robots(self, scene) -> list[tuple[str, int, Any]]:
        from echo_model.viz.robot import base_pose

        out = []
        for name, rt in sorted(self.tl.robots.items()):
            for t, cmd in zip(rt.commands.times, rt.commands.items):
                topic, js = self.fm.joint_states(cmd, t)
                out.append((topic, t, js))
            for t, state in zip(rt.states.times, rt.states.items):
                topic, js = self.fm.measured_joint_states(state, t)
                out.append((topic, t, js))
            fig = load_figure(name, self.robot_search_path, self.notes)
            times = rt.commands.times or rt.targets.times
            if fig is None or not times:
                continue
            if list(rt.joint_names() or []) != list(fig.joint_names):
                self.notes.append(f"robot {name}: recorded joints differ from the model's; no /tf")
                log.warning("%s", self.notes[-1])
                continue
            chosen, last = [], None
            for t in times:  # thin the control rate down to tf_rate_hz
                if last is None or (t - last) >= 1e9 / self.tf_rate_hz:
                    chosen.append(t)
                    last = t
            q = np.stack([rt.positions_at(t) for t in chosen])
            bases = []
            for t in chosen:
                observed = {}
                for pid, tr in scene.skeletons.items():
                    hit = tr.at(t)
                    if hit is not None and t - hit[0] <= SKELETON_LIFETIME_S * 1e9:
                        observed[pid] = hit[1].joints
                bases.append(base_pose(observed, rt.person(), np.zeros(3)))
            out += self.fm.robot_frames(fig, chosen, q, bases)
        return out


def export_foxglove(src: str | Path, dst: str | Path, robot_search_path=None, copy_original: bool = True,
                    tf_rate_hz: float = 30.0, progress=None) -> ExportReport:
    """Write `dst`: the original messages of `src` plus the foxglove.* topics above.

    `progress`: an ``echo_model.progress.Progress`` (bars for reading, copying, writing); None: none.
    """
    from mcap.writer import CompressionType, Writer

    from echo_model.progress import QUIET
    from echo_model.recording_io import scan
    from echo_model.viz.timeline import load_timeline

    progress = progress or QUIET

    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError(f"export-foxglove: output {dst} would overwrite the input")
    tl = load_timeline(src, progress)
    exp = FoxgloveExporter(tl, robot_search_path, tf_rate_hz)
    generated: list[tuple[str, int, Any]] = []
    for name in sorted(tl.scenes):
        generated += exp.humans(tl.scenes[name])
    first_scene = tl.scenes[sorted(tl.scenes)[0]] if tl.scenes else None
    if first_scene is not None or tl.robots:
        from echo_model.viz.timeline import SceneTimeline

        generated += exp.robots(first_scene or SceneTimeline("none"))
    generated.sort(key=lambda item: item[1])

    report = ExportReport(path=dst, notes=exp.notes)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(dst, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library="echo-hri export-foxglove")
        schema_ids: dict[tuple[str, str], int] = {}
        channel_ids: dict[str, int] = {}

        def channel(topic: str, schema_name: str, encoding: str, data: bytes, message_encoding: str) -> int:
            if topic not in channel_ids:
                key = (schema_name, encoding)
                if key not in schema_ids:
                    schema_ids[key] = w.register_schema(schema_name, encoding, data)
                channel_ids[topic] = w.register_channel(topic, message_encoding, schema_ids[key])
            return channel_ids[topic]

        if copy_original:
            from echo_model.recording_io import RecordingContents

            contents = RecordingContents()
            total = tl.report.messages if tl.report else None
            for rec in progress(f"copying {src.name}", total=total, unit="msg", iterable=scan(src, contents)):
                ch = next((c for c in contents.channels.values() if c.topic == rec.topic), None)
                sch = contents.schemas.get(ch.schema_id) if ch is not None else None
                cid = channel(rec.topic, sch.name if sch else "", sch.encoding if sch else "",
                              sch.data if sch else b"", rec.message_encoding)
                w.add_message(cid, rec.log_time_ns, rec.data, rec.publish_time_ns, rec.sequence)
                report.copied += 1
        for topic, t, msg in progress("writing foxglove topics", unit="msg", iterable=generated):
            d = msg.DESCRIPTOR
            cid = channel(topic, d.full_name, "protobuf", _fds(d), "protobuf")
            w.add_message(cid, int(t), msg.SerializeToString(), int(t))
            report.per_topic[topic] = report.per_topic.get(topic, 0) + 1
        w.finish()
    log.info("wrote %s: %d original messages, %s", dst, report.copied,
             ", ".join(f"{k} {v}" for k, v in sorted(report.per_topic.items())))
    return report
