"""The ROS 2 bridge without ROS: rmw_zenoh keys, RIHS01 hashes, CDR, attachments and graph tokens,
checked by a plain zenoh subscriber on ``0/**``; /joint_states in becomes our JointState."""

from __future__ import annotations

import time

import numpy as np
import pytest

from helpers import Probe, spawn_service, wait_until, write_profile
from protocol import keys
from protocol.codec import encode
from protocol.messages import JointCommand
from services.ros2 import wire

pytestmark = pytest.mark.timeout(120)

# The hashes ROS 2 itself prints (`ros2 topic info -v`, Jazzy), as found in public material:
# * JointTrajectory and JointState: `ros2 topic info /arm_joints_controller/joint_trajectory --verbose`
#   and `ros2 topic info /joint_states --verbose` on a Jazzy ros2_control setup print
#   "Topic type hash: RIHS01_179b33eb..." and "Topic type hash: RIHS01_a13ee3a3...";
# * String: `ros2 topic info /qos_lab --verbose` prints "Topic type hash: RIHS01_df668c74..." and
#   rmw_zenoh's own docs/design.md shows the same hash in its example key for /chatter;
# * Float64MultiArray: no printed `ros2 topic info` output was found; the value is the one
#   projects list from Jazzy's generated type-description files (std_msgs/msg/Float64MultiArray.json).
ROS_PRINTED = {
    "trajectory_msgs/msg/JointTrajectory": "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e",
    "sensor_msgs/msg/JointState": "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "std_msgs/msg/Float64MultiArray": "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f",
}


@pytest.mark.parametrize("ros_type", sorted(ROS_PRINTED))
def test_rihs01_hashes_equal_what_ros2_prints(ros_type):
    assert wire.type_hash(ros_type, "jazzy") == ROS_PRINTED[ros_type]
    assert wire.type_hash(ros_type, "humble") == "TypeHashNotSupported"


def test_keys_and_tokens_in_rmw_zenoh_form():
    assert wire.topic_key(0, "/arm_left_controller/joint_trajectory", wire.JOINT_TRAJECTORY, "jazzy") == (
        "0/arm_left_controller/joint_trajectory/trajectory_msgs::msg::dds_::JointTrajectory_/"
        + ROS_PRINTED[wire.JOINT_TRAJECTORY])
    assert wire.topic_key(3, "/joint_states", wire.JOINT_STATE, "humble") == \
        "3/joint_states/sensor_msgs::msg::dds_::JointState_/TypeHashNotSupported"
    # A publisher token as rmw_zenoh_cpp 0.2.x declares it for the talker demo (depth 7), and the
    # GID rmw_zenoh derives from it (XXH3-128 of the token, low half first).
    talker = wire.Entity(0, "abcdef0123456789abcdef0123456789", 0, 10, "MP", "talker", topic="/chatter",
                         ros_type="std_msgs/msg/String", qos="::,7:,:,:,,")
    assert talker.token == ("@ros2_lv/0/abcdef0123456789abcdef0123456789/0/10/MP/%/%/talker/%chatter/"
                            "std_msgs::msg::dds_::String_/" + ROS_PRINTED["std_msgs/msg/String"] + "/::,7:,:,:,,")
    assert talker.gid[:10] == bytes([0x5D, 0x93, 0xEB, 0x0A, 0xA1, 0xFE, 0xD6, 0x74, 0x1F, 0xD0])
    node = wire.Entity(0, "abc", 0, 0, "NN", "echo_hri_bridge")
    assert node.token == "@ros2_lv/0/abc/0/0/NN/%/%/echo_hri_bridge"


def test_cdr_round_trips_through_rosbags():
    pos, vel = np.array([0.1, -0.2, 0.3]), np.array([0.0, 0.5, -0.5])
    raw = wire.joint_trajectory_cdr("jazzy", ["a", "b", "c"], pos, vel, 1_700_000_000_123_456_789, 0.05)
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation
    msg = wire.decode("jazzy", wire.JOINT_TRAJECTORY, raw)
    assert msg.joint_names == ["a", "b", "c"] and wire.stamp_ns(msg.header) == 1_700_000_000_123_456_789
    np.testing.assert_array_equal(msg.points[0].positions, pos)
    np.testing.assert_array_equal(msg.points[0].velocities, vel)
    assert (msg.points[0].time_from_start.sec, msg.points[0].time_from_start.nanosec) == (0, 50_000_000)
    store = wire.typestore("jazzy")
    assert bytes(store.serialize_cdr(msg, wire.JOINT_TRAJECTORY)) == raw  # bytes -> message -> same bytes
    arr = wire.decode("jazzy", wire.FLOAT64_MULTI_ARRAY, wire.float64_multi_array_cdr("jazzy", pos))
    np.testing.assert_array_equal(arr.data, pos)
    js = wire.decode("humble", wire.JOINT_STATE, wire.joint_state_cdr("humble", ["a"], [1.0], None, None, 5))
    assert js.name == ["a"] and list(js.position) == [1.0] and len(js.velocity) == 0
    with pytest.raises(wire.Ros2WireError):
        wire.decode("jazzy", wire.JOINT_STATE, raw[:7])


def test_attachment_layout():
    gid = bytes(range(16))
    raw = wire.attachment(5, 7, gid)
    assert raw == (5).to_bytes(8, "little") + (7).to_bytes(8, "little") + b"\x10" + gid
    assert wire.parse_attachment(raw) == (5, 7, gid)


def _robot_config():
    from echo_model.robots.registry import default_registry

    return default_registry().config("tiago_dual")


def test_bridge_publishes_keyed_hashed_cdr_with_attachments_and_tokens(tmp_path, namespace, zenoh_port):
    """A plain zenoh router plays the robot's rmw_zenohd; a plain subscriber on 0/** checks everything."""
    import zenoh

    rc = _robot_config()
    groups = rc.joint_groups()
    names = list(rc.joints)
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    profile = write_profile(tmp_path, namespace, zenoh_port, {
        "router": {}, "ros2": {"router": endpoint, "rate_hz": 100, "node_name": "echo_test_bridge"}})
    router = spawn_service("router", profile, tmp_path)
    bridge = spawn_service("ros2", profile, tmp_path)
    probe = Probe(endpoint)
    got: list[tuple[str, bytes, bytes | None]] = []
    sub = probe.session.declare_subscriber("0/**", lambda s: got.append(
        (str(s.key_expr), s.payload.to_bytes(), s.attachment.to_bytes() if s.attachment is not None else None)))
    try:
        states = probe.collect(keys.robot_state(namespace, "tiago_dual"))
        stats = probe.collect(keys.stats(namespace, "ros2"))

        def tokens() -> set[str]:
            return {str(r.ok.key_expr) for r in probe.session.liveliness().get("@ros2_lv/0/**", timeout=1.0) if r.ok}

        wait_until(lambda: len(tokens()) >= 6 or not bridge.alive(), 60, what="graph tokens")
        assert bridge.alive(), bridge.log_path.read_text()
        toks = tokens()
        assert any(t.endswith("/NN/%/%/echo_test_bridge") for t in toks)
        for controller in groups:
            assert any(f"/MP/%/%/echo_test_bridge/%{controller}%joint_trajectory/trajectory_msgs::msg::dds_::"
                       f"JointTrajectory_/{ROS_PRINTED[wire.JOINT_TRAJECTORY]}/" in t for t in toks), controller
        assert any(f"/MS/%/%/echo_test_bridge/%joint_states/sensor_msgs::msg::dds_::JointState_/" in t for t in toks)

        pos = np.linspace(-0.1, 0.1, len(names)).astype(np.float32)
        vel = np.full(len(names), 0.01, np.float32)
        command_key = keys.robot_command(namespace, "tiago_dual")
        command_pub = probe.session.declare_publisher(command_key)
        # The graph tokens can be up before the bridge's command subscription has a route: wait for it.
        wait_until(lambda: command_pub.matching_status.matching, 10, what="route to the bridge's command subscriber")
        for seq in (1, 2, 3):
            command_pub.put(encode(JointCommand("tiago_dual", names, pos * seq, vel, np.zeros_like(pos),
                                                time.time_ns(), time.time_ns() - 20_000_000, seq)))
            wait_until(lambda: len(got) >= seq * len(groups), 10, what=f"trajectories for command {seq}")
        by_key: dict[str, list] = {}
        for key, payload, att in got:
            by_key.setdefault(key, []).append((payload, att))
        assert set(by_key) == {wire.topic_key(0, f"/{c}/joint_trajectory", wire.JOINT_TRAJECTORY, "jazzy")
                               for c in groups}
        for controller, joints in groups.items():
            items = by_key[wire.topic_key(0, f"/{controller}/joint_trajectory", wire.JOINT_TRAJECTORY, "jazzy")]
            seqs = []
            for k, (payload, att) in enumerate(items, start=1):
                msg = wire.decode("jazzy", wire.JOINT_TRAJECTORY, payload)
                assert msg.joint_names == list(joints)
                cols = [names.index(j) for j in joints]
                np.testing.assert_allclose(msg.points[0].positions, pos[cols] * k, rtol=1e-6)
                np.testing.assert_allclose(msg.points[0].velocities, vel[cols], rtol=1e-6)
                assert att is not None
                seq, ts, gid = wire.parse_attachment(att)
                assert abs(ts - time.time_ns()) < 30e9 and len(gid) == 16
                seqs.append(seq)
            assert seqs == [1, 2, 3]
        # /joint_states from the robot -> our JointState (robot joints picked by name, extras ignored)
        ros_names = ["wheel_left_joint", *reversed(names)]
        ros_pos = np.arange(len(ros_names), dtype=np.float64) / 10
        key = wire.topic_key(0, "/joint_states", wire.JOINT_STATE, "jazzy")
        probe.session.put(key, wire.joint_state_cdr("jazzy", ros_names, ros_pos, ros_pos * 0, None, time.time_ns()),
                          attachment=wire.attachment(1, time.time_ns(), bytes(16)))
        wait_until(lambda: states, 10, what="JointState from /joint_states")
        st = states[-1][1]
        assert st.joint_names == names and st.command_seq == 3 and st.source == "ros2:/joint_states"
        np.testing.assert_allclose(st.positions, [ros_pos[ros_names.index(j)] for j in names], rtol=1e-6)
        assert st.velocities is not None and st.efforts is None
        # a JointState without the robot's joints, and garbage CDR: counted, not forwarded
        probe.session.put(key, wire.joint_state_cdr("jazzy", ["x"], [0.0], None, None, time.time_ns()))
        probe.session.put(key, b"\x00\x01\x00\x00garbage")
        wait_until(lambda: stats and stats[-1][1].counters.get("rejected_ros.joint_names") == 1
                   and stats[-1][1].counters.get("rejected_ros.cdr") == 1, 10, what="rejections counted")
        assert len(states) == 1
        # the command the robot holds, for a restarted smoother
        from services.smooth import last_command

        assert last_command(probe.session, command_key, 2.0).seq == 3
    finally:
        sub.undeclare()
        probe.close()
        rc_bridge = bridge.stop()
        router.stop()
    assert rc_bridge == 0, bridge.log_path.read_text()


def test_shipped_tiago_ros2_profile_loads_and_names_the_robot_router():
    from pathlib import Path

    from services.profile import load_profile

    path = Path(__file__).resolve().parents[1] / "deploy" / "tiago_ros2.yaml"
    prof = load_profile(path, ["services.ros2.router=tcp/127.0.0.1:7999"])
    assert prof.services["ros2"].kind == "ros2" and prof.services["ros2"].router == "tcp/127.0.0.1:7999"
    assert prof.robot.name == "tiago_dual" and "sim" not in prof.services and "smooth" in prof.services


def test_export_ros2_writes_ros2msg_cdr_channels_readable_by_the_mcap_reader(tmp_path):
    from mcap.reader import make_reader
    from viz_recording_util import write_demo_recording

    from helpers import cli_command

    info = write_demo_recording(tmp_path / "in.mcap", seconds=1.0)
    import subprocess

    res = subprocess.run(cli_command("export-ros2", str(tmp_path / "in.mcap"), str(tmp_path / "out.mcap")),
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    groups = _robot_config().joint_groups()
    seen: dict[str, list] = {}
    with open(tmp_path / "out.mcap", "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            seen.setdefault(channel.topic, []).append((schema.name, message))
    assert len(seen["/joint_states"]) == info["states"]
    assert len(seen["/echo/tiago_dual/target"]) == info["forecasts"]
    for controller, joints in groups.items():
        items = seen[f"/{controller}/joint_trajectory"]
        assert len(items) == info["commands"]
        name, first = items[0]
        msg = wire.decode("jazzy", name, first.data)
        assert msg.joint_names == list(joints)
    name, m = seen["/joint_states"][-1]
    js = wire.decode("jazzy", name, m.data)
    assert name == wire.JOINT_STATE and js.name == info["joints"] and wire.stamp_ns(js.header) == m.publish_time
    name, m = seen["/echo/tiago_dual/target"][0]
    tgt = wire.decode("jazzy", name, m.data)
    assert len(tgt.points) == 45 and tgt.points[1].time_from_start.nanosec == pytest.approx(1e9 / 30, abs=1)
    assert "/joint_states" in res.stdout
