"""``echo-hri run ros2``: drive a ROS 2 robot over rmw_zenoh, with no ROS install.

Two zenoh sessions: the deployment's own (``Service``: commands in, states out, health, stats)
and a client session to the robot's ``rmw_zenohd`` (``services.<name>.router``), on which the
bridge is a ROS 2 node (``node_name``) as ``ros2 node list`` shows it:

* every ``JointCommand`` (newest, at most ``rate_hz``) becomes, per joint group of the robot
  config (its ros2_control controllers), a one-point ``trajectory_msgs/msg/JointTrajectory`` on
  ``/<controller>/joint_trajectory`` reaching the commanded positions/velocities
  ``lookahead_ms`` after now (``interface: trajectory``), or a ``std_msgs/msg/Float64MultiArray``
  on ``/<controller>/commands`` for forward position controllers (``interface: forward``);
* ``sensor_msgs/msg/JointState`` on ``joint_states_topic`` becomes our ``JointState`` on
  ``echo/<ns>/robot/<robot>/state`` (the robot's joints picked out by name; one that lacks a
  robot joint, or does not decode, is counted as ``rejected_ros.<reason>``), so the smoother gets
  the real robot's feedback;
* it answers ``get`` on the command key with the last command it forwarded (what the robot
  holds), for a smoother that restarts without a state stream.

Keys, CDR, attachments and liveliness tokens: :mod:`services.ros2.wire`.
"""

from __future__ import annotations

import json
import logging
import time
from typing import Any

import numpy as np

from services.profile import Profile, Ros2Config

log = logging.getLogger("echo.ros2")


def ros_session(cfg: Ros2Config, wait_s: float = 10.0) -> Any:
    """A client session to the robot's rmw_zenohd (retried while it starts)."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([cfg.router]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                raise ConnectionError(f"cannot reach the robot's rmw_zenohd at {cfg.router}: {exc} (is the robot "
                                      f"on and `ros2 run rmw_zenoh_cpp rmw_zenohd` running?)") from None
            time.sleep(0.2)


class Ros2Robot:
    """The ROS side: publishers per controller, the joint-state subscriber, graph tokens."""

    def __init__(self, session: Any, cfg: Ros2Config, groups: dict[str, tuple[str, ...]]) -> None:
        from services.ros2 import wire

        self.cfg, self.session, self.groups = cfg, session, groups
        self.wire = wire
        zid = str(session.zid())
        self.ros_type = wire.JOINT_TRAJECTORY if cfg.interface == "trajectory" else wire.FLOAT64_MULTI_ARRAY
        suffix = "joint_trajectory" if cfg.interface == "trajectory" else "commands"
        node = wire.Entity(cfg.domain_id, zid, 0, 0, "NN", cfg.node_name, distro=cfg.distro)
        self.entities = [node]
        self.publishers: dict[str, tuple[Any, wire.Entity]] = {}
        for i, controller in enumerate(groups, start=1):
            topic = f"/{controller}/{suffix}"
            ent = wire.Entity(cfg.domain_id, zid, 0, i, "MP", cfg.node_name, topic=topic, ros_type=self.ros_type,
                              distro=cfg.distro)
            pub = session.declare_publisher(wire.topic_key(cfg.domain_id, topic, self.ros_type, cfg.distro))
            self.publishers[controller] = (pub, ent)
            self.entities.append(ent)
        self.entities.append(wire.Entity(cfg.domain_id, zid, 0, len(groups) + 1, "MS", cfg.node_name,
                                         topic=cfg.joint_states_topic, ros_type=wire.JOINT_STATE, distro=cfg.distro))
        self.tokens = [session.liveliness().declare_token(e.token) for e in self.entities]
        self._subs: list[Any] = []
        self.seq = 0

    def publish(self, cmd: Any, index: dict[str, int], now_ns: int) -> int:
        """One message per controller from a JointCommand; returns how many were put."""
        w = self.wire
        self.seq += 1
        for controller, joints in self.groups.items():
            cols = [index[j] for j in joints]
            if self.cfg.interface == "trajectory":
                payload = w.joint_trajectory_cdr(self.cfg.distro, list(joints), cmd.positions[cols],
                                                 cmd.velocities[cols], now_ns, self.cfg.lookahead_ms / 1e3)
            else:
                payload = w.float64_multi_array_cdr(self.cfg.distro, cmd.positions[cols])
            pub, ent = self.publishers[controller]
            pub.put(payload, attachment=w.attachment(self.seq, now_ns, ent.gid))
        return len(self.groups)

    def subscribe_joint_states(self, handler: Any) -> None:
        key = self.wire.topic_key_any_hash(self.cfg.domain_id, self.cfg.joint_states_topic, self.wire.JOINT_STATE)
        self._subs.append(self.session.declare_subscriber(key, handler))

    def close(self) -> None:
        for obj in [*self._subs, *self.tokens, *(p for p, _ in self.publishers.values())]:
            try:
                obj.undeclare()
            except Exception:  # session may be gone
                pass
        try:
            self.session.close()
        except Exception:
            pass


def joint_state_from_ros(msg: Any, robot: str, joint_names: list[str], seq: int, command: Any,
                         source: str = "ros2:/joint_states") -> Any:
    """Our JointState from a rosbags sensor_msgs/JointState; ProtocolError("joint_names") when
    a robot joint is missing."""
    from protocol.errors import ProtocolError
    from protocol.messages import JointState
    from services.ros2.wire import stamp_ns

    index = {n: i for i, n in enumerate(msg.name)}
    missing = [j for j in joint_names if j not in index]
    if missing:
        raise ProtocolError("joint_names", f"/joint_states lacks {missing[:4]}")
    cols = [index[j] for j in joint_names]
    pos = np.asarray(msg.position, dtype=np.float64)
    if len(pos) != len(msg.name):
        raise ProtocolError("positions", f"{len(pos)} positions for {len(msg.name)} names")
    vel = np.asarray(msg.velocity, dtype=np.float64)
    eff = np.asarray(msg.effort, dtype=np.float64)
    stamp = stamp_ns(msg.header) or time.time_ns()
    return JointState(robot=robot, joint_names=joint_names, positions=pos[cols].astype(np.float32), stamp_ns=stamp,
                      seq=seq, velocities=vel[cols].astype(np.float32) if len(vel) == len(pos) else None,
                      efforts=eff[cols].astype(np.float32) if len(eff) == len(pos) else None,
                      source=source, command_seq=command.seq if command is not None else 0,
                      input_capture_time_ns=command.input_capture_time_ns if command is not None else 0)


def run(profile: Profile, name: str = "ros2", duration_s: float | None = None) -> None:
    from echo_model.robots.registry import default_registry
    from protocol import keys
    from protocol.codec import encode
    from protocol.errors import ProtocolError
    from services.ros2.wire import JOINT_STATE, Ros2WireError, decode
    from services.runtime import Service
    from services.sim import command_positions
    from services.smooth import TargetMailbox

    cfg, section = profile.robot_service(name, Ros2Config)
    robot = section.name
    rc = default_registry().config(robot)
    groups = rc.joint_groups()
    joint_names = list(rc.joints)
    index = {j: i for i, j in enumerate(joint_names)}
    svc = Service(name, profile)
    svc.start()
    ros = Ros2Robot(ros_session(cfg), cfg, groups)
    svc.log.info("ROS 2 %s node /%s at %s (domain %d): %s to %s", cfg.distro, cfg.node_name, cfg.router,
                 cfg.domain_id, ros.ros_type, ", ".join(groups))
    commands = TargetMailbox()
    command_key = keys.robot_command(svc.ns, robot)
    svc.subscribe(command_key, commands.put, inline=True)
    held: dict[str, Any] = {"cmd": None, "state_seq": 0}
    state_pub = svc.publisher(keys.robot_state(svc.ns, robot))
    logged: set[str] = set()

    def reject(reason: str, detail: str) -> None:
        svc.stats.count(f"rejected_ros.{reason}")
        if reason not in logged:
            logged.add(reason)
            svc.log.warning("ROS message rejected (%s): %s (further ones counted as rejected_ros.%s)",
                            reason, detail, reason)

    def on_joint_states(sample: Any) -> None:
        try:
            msg = decode(cfg.distro, JOINT_STATE, sample.payload.to_bytes())
            held["state_seq"] += 1
            state = joint_state_from_ros(msg, robot, joint_names, held["state_seq"], held["cmd"],
                                         f"ros2:{cfg.joint_states_topic}")
        except Ros2WireError as exc:
            reject("cdr", str(exc))
            return
        except ProtocolError as exc:
            reject(exc.field, str(exc))
            return
        state_pub.put(encode(state))
        svc.stats.count("published.state")

    def on_query(query: Any) -> None:
        if held["cmd"] is not None:
            query.reply(command_key, encode(held["cmd"]))

    ros.subscribe_joint_states(on_joint_states)
    queryable = svc.session.declare_queryable(command_key, on_query)
    period = 1.0 / cfg.rate_hz
    end = None if duration_s is None else time.monotonic() + duration_s
    last_sent = 0.0
    try:
        while not svc.stopping and (end is None or time.monotonic() < end):
            wait = max(0.0, last_sent + period - time.monotonic())
            if wait > 0:
                time.sleep(min(wait, 0.05))
                continue
            cmd = commands.wait(0.05)
            if cmd is None:
                continue
            try:
                pos, vel = command_positions(cmd, tuple(joint_names))
            except ProtocolError as exc:
                svc.stats.count(f"rejected_command.{exc.field}")
                if "command" not in logged:
                    logged.add("command")
                    svc.log.warning("command rejected: %s (further ones counted)", exc)
                continue
            t0 = time.perf_counter()
            ordered = type(cmd)(robot=cmd.robot, joint_names=joint_names, positions=pos.astype(np.float32),
                                velocities=vel.astype(np.float32), accelerations=np.zeros(len(pos), np.float32),
                                stamp_ns=cmd.stamp_ns, input_capture_time_ns=cmd.input_capture_time_ns, seq=cmd.seq,
                                stopping=cmd.stopping)
            n = ros.publish(ordered, index, time.time_ns())
            svc.stats.latency("encode", (time.perf_counter() - t0) * 1e3)
            held["cmd"] = cmd
            last_sent = time.monotonic()
            svc.stats.count("published.ros", n)
    finally:
        try:
            queryable.undeclare()
        except Exception:
            pass
        ros.close()
        svc.close()
