"""Test helper: a small but complete ECHO-HRI recording, written with the mcap writer + protocol.codec.

Two people 1.6 m apart walk towards each other while p0 raises a hand; forecasts (constant
velocity over the horizon) every third frame; an intent; JointTargets and 100 Hz JointCommands
for a robot standing in for p1. Everything is built from the wire dataclasses, so the files
are exactly what the recorder writes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from echo_model.recording_io import RecordingWriter
from protocol import keys
from protocol.codec import MESSAGE_FOR_KIND, encode, schema
from protocol.layouts import INTERGEN22_JOINTS
from protocol.messages import Forecast, Intent, JointCommand, JointState, JointTarget, SkeletonFrame

NS, SCENE = "test", "s0"
FPS = 30.0
T0_NS = 1_700_000_000_000_000_000

# A standing person facing +z (their left is +x), pelvis 0.95 m above the floor.
_STAND = {
    "pelvis": (0, 0.95, 0), "l_hip": (0.09, 0.9, 0), "r_hip": (-0.09, 0.9, 0), "spine1": (0, 1.05, 0),
    "l_knee": (0.1, 0.5, 0.02), "r_knee": (-0.1, 0.5, 0.02), "spine2": (0, 1.18, 0), "l_ankle": (0.1, 0.08, 0),
    "r_ankle": (-0.1, 0.08, 0), "spine3": (0, 1.3, 0), "l_foot": (0.1, 0.0, 0.12), "r_foot": (-0.1, 0.0, 0.12),
    "neck": (0, 1.5, 0), "l_collar": (0.07, 1.45, 0), "r_collar": (-0.07, 1.45, 0), "head": (0, 1.65, 0.03),
    "l_shoulder": (0.18, 1.42, 0), "r_shoulder": (-0.18, 1.42, 0), "l_elbow": (0.22, 1.15, 0),
    "r_elbow": (-0.22, 1.15, 0), "l_wrist": (0.24, 0.9, 0.05), "r_wrist": (-0.24, 0.9, 0.05),
}
STAND = np.array([_STAND[n] for n in INTERGEN22_JOINTS], dtype=np.float32)


def _yaw(points: np.ndarray, deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    r = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float32)
    return points @ r.T


def person_at(t_s: float, who: int) -> np.ndarray:
    """(22, 3) pose of person `who` at time t: facing the other one, closing in, p0 reaching out."""
    pose = STAND.copy()
    if who == 0:
        lift = min(1.0, t_s / 1.5)
        pose[INTERGEN22_JOINTS.index("r_elbow")] += np.array([0, 0.15, 0.2]) * lift
        pose[INTERGEN22_JOINTS.index("r_wrist")] += np.array([0, 0.35, 0.45]) * lift
    x = -0.8 + 0.15 * t_s if who == 0 else 0.8 - 0.15 * t_s
    yaw = 90.0 if who == 0 else -90.0
    return (_yaw(pose, yaw) + np.array([x, 0, 0], dtype=np.float32)).astype(np.float32)


def write_demo_recording(
    path: Path, seconds: float = 2.0, horizon: int = 45, robot: str = "tiago_dual",
    robot_joints: list[str] | None = None, persons: tuple[str, str] = ("p0", "p1"),
) -> dict:
    """Write the recording; returns what was written (counts, times) for the assertions."""
    if robot_joints is None:
        from echo_model.robots.registry import default_registry

        robot_joints = list(default_registry().config(robot).joints)
    n_frames = int(round(seconds * FPS))
    dt = int(round(1e9 / FPS))
    items: list[tuple[str, object, int]] = []
    for f in range(n_frames):
        t_ns = T0_NS + f * dt
        for i, pid in enumerate(persons):
            msg = SkeletonFrame(scene=SCENE, person=pid, layout="intergen22", joints=person_at(f / FPS, i),
                                capture_time_ns=t_ns, seq=f, source="viz-test")
            items.append((keys.skeleton(NS, SCENE, pid), msg, t_ns + 1_000_000))
        if f % 3 == 2:
            now = np.stack([person_at(f / FPS, i) for i in range(2)])
            prev = np.stack([person_at((f - 1) / FPS, i) for i in range(2)])
            steps = np.arange(1, horizon + 1, dtype=np.float32)[None, :, None, None]
            fut = (now[:, None] + (now - prev)[:, None] * steps).astype(np.float32)
            fc = Forecast(scene=SCENE, persons=list(persons), fps=FPS, joints=fut, model_id="cv-test",
                          input_capture_time_ns=t_ns, seq=f // 3, intent="shake hands",
                          timings_ms={"inference": 3.0}, published_time_ns=t_ns + 8_000_000)
            items.append((keys.forecast(NS, SCENE), fc, t_ns + 8_000_000))
            q = np.zeros((horizon, len(robot_joints)), dtype=np.float32)
            q[:, 3:] = 0.3 * np.sin(f / FPS + np.arange(horizon)[:, None] / FPS)
            tgt = JointTarget(robot=robot, scene=SCENE, person=persons[1], joint_names=robot_joints, fps=FPS,
                              positions=q, start_time_ns=t_ns, input_capture_time_ns=t_ns)
            items.append((keys.robot_target(NS, robot), tgt, t_ns + 12_000_000))
    items.append((keys.intent(NS, SCENE), Intent(scene=SCENE, text="shake hands", issued_time_ns=T0_NS + 500_000_000,
                                                  source="cli"), T0_NS + 500_000_000))
    n_cmd = int(seconds * 100)
    for k in range(n_cmd):
        stamp = T0_NS + k * 10_000_000
        pos = np.zeros(len(robot_joints), dtype=np.float32)
        pos[3:] = 0.3 * np.sin(k / 100.0)
        cmd = JointCommand(robot=robot, joint_names=robot_joints, positions=pos,
                           velocities=np.zeros_like(pos), accelerations=np.zeros_like(pos), stamp_ns=stamp,
                           input_capture_time_ns=stamp - 20_000_000, seq=k)
        items.append((keys.robot_command(NS, robot), cmd, stamp))
        if k % 2 == 1:  # a simulated robot's measured state, one command behind, at 50 Hz
            state = JointState(robot=robot, joint_names=robot_joints, positions=pos * 0.98, stamp_ns=stamp + 1_000_000,
                               seq=k // 2, velocities=np.zeros_like(pos), source="sim", command_seq=k,
                               input_capture_time_ns=stamp - 20_000_000)
            items.append((keys.robot_state(NS, robot), state, stamp + 1_000_000))
    items.sort(key=lambda it: it[2])
    with RecordingWriter(path) as w:
        for topic, msg, log_time in items:
            cid = w.channel(topic, schema(MESSAGE_FOR_KIND[keys.parse(topic).kind]))
            w.write(cid, encode(msg), log_time, log_time, getattr(msg, "seq", 0))
    return {
        "frames": n_frames, "first_ns": T0_NS, "last_ns": T0_NS + (n_frames - 1) * dt, "forecasts": n_frames // 3,
        "commands": n_cmd, "states": n_cmd // 2, "robot": robot, "joints": robot_joints, "persons": list(persons),
    }
