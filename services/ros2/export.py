"""``echo-hri export-ros2 IN.mcap OUT.mcap``: a recording's robot streams as ROS 2 messages.

The output is an MCAP file with profile ``ros2``: ``ros2msg`` schemas (the message definition text
with its dependencies, as rosbag2 stores it) and ``cdr`` messages, which ``ros2 bag play`` and
Foxglove's ROS panels read:

| topic | type | from |
|---|---|---|
| ``/joint_states`` | sensor_msgs/msg/JointState | every recorded ``JointState`` (sim or robot) |
| ``/<controller>/joint_trajectory`` | trajectory_msgs/msg/JointTrajectory | every ``JointCommand``, one point per controller (as the bridge sends it) |
| ``/echo/<robot>/target`` | trajectory_msgs/msg/JointTrajectory | every ``JointTarget``: the retargeted horizon, one point per frame |

Log times are the recorded ones; message stamps are the messages' own.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger("services.ros2.export")

DEFAULT_LOOKAHEAD_S = 0.05


@dataclass
class Ros2ExportReport:
    path: Path
    per_topic: dict[str, int] = field(default_factory=dict)
    skipped: int = 0


def export_ros2(src: str | Path, dst: str | Path, distro: str = "jazzy",
                lookahead_s: float = DEFAULT_LOOKAHEAD_S) -> Ros2ExportReport:
    from mcap.writer import Writer

    from echo_model.recording_io import RecordingError, scan
    from echo_model.robots.registry import UnknownRobotError, default_registry
    from protocol import keys
    from protocol.codec import MESSAGE_ENCODING, decode_key
    from protocol.errors import ProtocolError
    from services.ros2 import wire

    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise RecordingError(f"{src}: no such recording")
    if dst.resolve() == src.resolve():
        raise RecordingError(f"{dst}: the output would overwrite the input")
    store = wire.typestore(distro)
    report = Ros2ExportReport(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(dst, "wb") as fh:
        writer = Writer(fh)
        writer.start(profile="ros2", library="echo-hri export-ros2")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}

        def put(topic: str, ros_type: str, payload: bytes, log_ns: int, stamp: int) -> None:
            if ros_type not in schemas:
                text, _ = store.generate_msgdef(ros_type, ros_version=2)
                schemas[ros_type] = writer.register_schema(name=ros_type, encoding="ros2msg", data=text.encode())
            if topic not in channels:
                channels[topic] = writer.register_channel(topic=topic, message_encoding="cdr",
                                                          schema_id=schemas[ros_type])
            writer.add_message(channels[topic], log_time=int(log_ns), data=payload, publish_time=int(stamp))
            report.per_topic[topic] = report.per_topic.get(topic, 0) + 1

        groups_cache: dict[str, dict[str, tuple[str, ...]]] = {}

        def groups(robot: str, names: list[str]) -> dict[str, tuple[str, ...]]:
            if robot not in groups_cache:
                try:
                    g = default_registry().config(robot).joint_groups()
                except UnknownRobotError:
                    g = {f"{robot}_controller": tuple(names)}
                groups_cache[robot] = g
            return groups_cache[robot]

        for rec in scan(src):
            if rec.message_encoding != MESSAGE_ENCODING:
                continue
            try:
                kind = keys.parse(rec.topic).kind
                if kind not in ("state", "command", "target"):
                    continue
                msg = decode_key(rec.topic, rec.data)
            except ProtocolError:
                report.skipped += 1
                continue
            if kind == "state":
                put("/joint_states", wire.JOINT_STATE,
                    wire.joint_state_cdr(distro, msg.joint_names, msg.positions, msg.velocities, msg.efforts,
                                         msg.stamp_ns), rec.log_time_ns, msg.stamp_ns)
            elif kind == "command":
                index = {j: i for i, j in enumerate(msg.joint_names)}
                for controller, joints in groups(msg.robot, msg.joint_names).items():
                    if not all(j in index for j in joints):
                        report.skipped += 1
                        continue
                    cols = [index[j] for j in joints]
                    put(f"/{controller}/joint_trajectory", wire.JOINT_TRAJECTORY,
                        wire.joint_trajectory_cdr(distro, list(joints), msg.positions[cols], msg.velocities[cols],
                                                  msg.stamp_ns, lookahead_s), rec.log_time_ns, msg.stamp_ns)
            else:
                put(f"/echo/{msg.robot}/target", wire.JOINT_TRAJECTORY,
                    _target_cdr(store, msg), rec.log_time_ns, msg.start_time_ns)
        writer.finish()
    log.info("export-ros2 %s -> %s: %s", src, dst, report.per_topic)
    return report


def _target_cdr(store, target) -> bytes:
    """A JointTarget as a JointTrajectory: frame k at k / fps after start_time_ns."""
    from services.ros2 import wire

    JT = store.types[wire.JOINT_TRAJECTORY]
    Point = store.types["trajectory_msgs/msg/JointTrajectoryPoint"]
    empty = np.zeros(0, dtype=np.float64)
    points = [Point(positions=np.asarray(row, np.float64), velocities=empty, accelerations=empty, effort=empty,
                    time_from_start=wire._duration(store, k / target.fps))
              for k, row in enumerate(target.positions)]
    msg = JT(header=wire._header(store, target.start_time_ns), joint_names=list(target.joint_names), points=points)
    return bytes(store.serialize_cdr(msg, wire.JOINT_TRAJECTORY))
