"""rmw_zenoh's wire format, spoken without a ROS install: key expressions, type hashes, CDR,
attachments and graph liveliness tokens.

What rmw_zenoh_cpp (Jazzy and later) puts on zenoh, and what this module builds:

* data key: ``<domain_id>/<topic without the leading slash>/<DDS type name>/<type hash>``, e.g.
  ``0/arm_left_controller/joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/RIHS01_179b...``;
  Humble's rmw_zenoh has no type hashes and puts ``TypeHashNotSupported`` there;
* payload: the message in CDR (little-endian, 4-byte encapsulation header), serialised by
  ``rosbags`` from the distro's own message definitions, which also yields the RIHS01 hash
  (sha256 of the type description, as ``rosidl`` computes it);
* attachment of every put: int64 sequence number, int64 source timestamp (ns), then the
  16-byte publisher GID as a zenoh-serialised byte array (length 16 as one LEB128 byte);
* liveliness tokens ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/
  <namespace>/<node>[/<topic>/<type>/<hash>/<qos>]`` with ``/`` in names replaced by ``%`` — what
  ``ros2 node list`` / ``ros2 topic list`` read; an entity's GID is the XXH3-128 of its token.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

DISTRO_STORES = {"humble": "ROS2_HUMBLE", "jazzy": "ROS2_JAZZY", "kilted": "ROS2_KILTED", "rolling": "LATEST"}
NO_HASH = "TypeHashNotSupported"  # Humble's rmw_zenoh has no type hashes
ADMIN_SPACE = "@ros2_lv"
DEFAULT_QOS = "::,:,:,:,,"  # reliable, volatile, keep_last 10: every field at rmw's default

JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
JOINT_STATE = "sensor_msgs/msg/JointState"


class Ros2WireError(ValueError):
    """A ROS 2 payload or key that this bridge cannot read; the message says what."""


@functools.cache
def typestore(distro: str) -> Any:
    """rosbags' message definitions of a ROS 2 distro."""
    from rosbags.typesys import Stores, get_typestore

    if distro not in DISTRO_STORES:
        raise Ros2WireError(f"distro {distro!r}: one of {sorted(DISTRO_STORES)}")
    return get_typestore(getattr(Stores, DISTRO_STORES[distro]))


def dds_type_name(ros_type: str) -> str:
    """``trajectory_msgs/msg/JointTrajectory`` -> ``trajectory_msgs::msg::dds_::JointTrajectory_``."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(ros_type: str, distro: str) -> str:
    """The hash segment of keys and tokens: RIHS01_<sha256>, or TypeHashNotSupported on Humble."""
    return NO_HASH if distro == "humble" else typestore(distro).hash_rihs01(ros_type)


def topic_key(domain_id: int, topic: str, ros_type: str, distro: str) -> str:
    return f"{int(domain_id)}/{topic.strip('/')}/{dds_type_name(ros_type)}/{type_hash(ros_type, distro)}"


def topic_key_any_hash(domain_id: int, topic: str, ros_type: str) -> str:
    """Subscription key that accepts the topic from any distro (hash or none)."""
    return f"{int(domain_id)}/{topic.strip('/')}/{dds_type_name(ros_type)}/*"


def mangle(name: str) -> str:
    return name.replace("/", "%")


@dataclass(frozen=True)
class Entity:
    """One node / publisher / subscription of the ROS graph, as its liveliness token names it."""

    domain_id: int
    zid: str
    node_id: int
    entity_id: int
    kind: str  # NN | MP | MS
    node: str
    namespace: str = "/"
    enclave: str = "/"
    topic: str = ""
    ros_type: str = ""
    distro: str = "jazzy"
    qos: str = DEFAULT_QOS

    @property
    def token(self) -> str:
        parts = [ADMIN_SPACE, str(self.domain_id), self.zid, str(self.node_id), str(self.entity_id), self.kind,
                 mangle(self.enclave), mangle(self.namespace), mangle(self.node)]
        if self.kind != "NN":
            parts += [mangle(self.topic), dds_type_name(self.ros_type), type_hash(self.ros_type, self.distro), self.qos]
        return "/".join(parts)

    @property
    def gid(self) -> bytes:
        """16 bytes: XXH3-128 of the token, low 64 bits first (as rmw_zenoh_cpp computes it)."""
        import xxhash

        d = xxhash.xxh3_128_intdigest(self.token.encode())
        return (d & 0xFFFF_FFFF_FFFF_FFFF).to_bytes(8, "little") + (d >> 64).to_bytes(8, "little")


def attachment(seq: int, source_time_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's per-put attachment: int64 seq, int64 source timestamp, 16-byte GID."""
    import zenoh.ext as zx

    if len(gid) != 16:
        raise Ros2WireError(f"GID must be 16 bytes, got {len(gid)}")
    return zx.z_serialize((zx.Int64(int(seq)), zx.Int64(int(source_time_ns)), bytes(gid))).to_bytes()


def parse_attachment(raw: bytes) -> tuple[int, int, bytes]:
    """(seq, source timestamp ns, GID) of an rmw_zenoh attachment."""
    import zenoh
    import zenoh.ext as zx

    try:
        seq, ts, gid = zx.z_deserialize(tuple[zx.Int64, zx.Int64, bytes], zenoh.ZBytes(bytes(raw)))
    except Exception as exc:  # ZDeserializeError or a short buffer
        raise Ros2WireError(f"attachment is not (int64, int64, 16 bytes): {exc}") from None
    if len(gid) != 16:
        raise Ros2WireError(f"attachment GID has {len(gid)} bytes, expected 16")
    return int(seq), int(ts), bytes(gid)


# ----------------------------------------------------------------------------- messages


def _duration(store: Any, seconds: float) -> Any:
    Duration = store.types["builtin_interfaces/msg/Duration"]
    ns = int(round(seconds * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(store: Any, stamp_ns: int, frame_id: str = "") -> Any:
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    return Header(stamp=Time(sec=int(stamp_ns) // 1_000_000_000, nanosec=int(stamp_ns) % 1_000_000_000),
                  frame_id=frame_id)


def joint_trajectory_cdr(distro: str, joint_names: list[str], positions: np.ndarray, velocities: np.ndarray,
                         stamp_ns: int, time_from_start_s: float) -> bytes:
    """One-point JointTrajectory: reach (positions, velocities) ``time_from_start_s`` after the
    stamp. A ros2_control JointTrajectoryController replaces its trajectory with each one."""
    store = typestore(distro)
    JT = store.types[JOINT_TRAJECTORY]
    Point = store.types["trajectory_msgs/msg/JointTrajectoryPoint"]
    empty = np.zeros(0, dtype=np.float64)
    point = Point(positions=np.asarray(positions, np.float64), velocities=np.asarray(velocities, np.float64),
                  accelerations=empty, effort=empty, time_from_start=_duration(store, time_from_start_s))
    msg = JT(header=_header(store, stamp_ns), joint_names=list(joint_names), points=[point])
    return bytes(store.serialize_cdr(msg, JOINT_TRAJECTORY))


def float64_multi_array_cdr(distro: str, values: np.ndarray) -> bytes:
    """Float64MultiArray for a forward position controller (joint order = the controller's)."""
    store = typestore(distro)
    Layout = store.types["std_msgs/msg/MultiArrayLayout"]
    msg = store.types[FLOAT64_MULTI_ARRAY](layout=Layout(dim=[], data_offset=0),
                                           data=np.asarray(values, np.float64))
    return bytes(store.serialize_cdr(msg, FLOAT64_MULTI_ARRAY))


def joint_state_cdr(distro: str, names: list[str], positions: np.ndarray, velocities: np.ndarray | None,
                    efforts: np.ndarray | None, stamp_ns: int) -> bytes:
    store = typestore(distro)
    empty = np.zeros(0, dtype=np.float64)
    msg = store.types[JOINT_STATE](
        header=_header(store, stamp_ns), name=list(names), position=np.asarray(positions, np.float64),
        velocity=empty if velocities is None else np.asarray(velocities, np.float64),
        effort=empty if efforts is None else np.asarray(efforts, np.float64))
    return bytes(store.serialize_cdr(msg, JOINT_STATE))


def decode(distro: str, ros_type: str, payload: bytes) -> Any:
    """CDR -> the rosbags message; Ros2WireError on anything that does not decode."""
    try:
        return typestore(distro).deserialize_cdr(bytes(payload), ros_type)
    except Exception as exc:  # rosbags raises assorted types on truncated/garbage CDR
        raise Ros2WireError(f"not a valid {ros_type} in CDR: {exc}") from None


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
