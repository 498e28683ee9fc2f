"""``echo-hri run sim``: a physics-simulated robot that closes the actuation loop.

The robot's MuJoCo model comes from its real URDF (:mod:`echo_model.robots.mujoco_model`). The
process steps physics in real time, one control period per cycle (the period split into equal
physics steps), applies the newest ``JointCommand`` at the start of each cycle and publishes the
measured ``JointState`` (positions, velocities, actuator efforts) at the control rate on
``echo/<ns>/robot/<robot>/state``.

* A command that names other joints than the robot's is rejected and counted
  (``rejected_command.joint_names``); one that does not decode (NaN, garbage) is counted by the
  runtime (``rejected.command``). The robot keeps its last good command.
* With no command for ``hold_after_ms`` the robot holds its last commanded position (velocity
  feed-forward off), as a real controller does when its command stream stops.
* The robot answers ``get`` on its command key with the command it holds, so a restarted
  smoother can continue from it even where no state is published.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from services.profile import Profile, ProfileError, SimConfig

log = logging.getLogger("echo.sim")


def build_sim(profile: Profile, name: str = "sim") -> Any:
    """The SimRobot a profile's sim entry describes; ProfileError names the bad key."""
    from echo_model.robots.mujoco_model import SimModelError, SimOptions, SimRobot
    from echo_model.robots.registry import get_robot

    cfg, section = profile.robot_service(name, SimConfig)
    robot = get_robot(section.name, section.urdf)
    period = 1.0 / cfg.rate_hz
    substeps = max(1, int(np.ceil(period / (cfg.timestep_ms / 1e3) - 1e-9)))
    try:
        return SimRobot(robot, SimOptions(timestep_s=period / substeps, bandwidth_hz=cfg.bandwidth_hz,
                                          gains=dict(cfg.gains), contacts=cfg.contacts)), substeps
    except SimModelError as exc:
        raise ProfileError(profile.path, f"services.{name}", str(exc)) from None


def command_positions(cmd: Any, joint_names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(positions, velocities) of a JointCommand in the robot's joint order; ProtocolError
    ("joint_names") when it names other joints than the robot's."""
    from protocol.errors import ProtocolError

    if sorted(cmd.joint_names) != sorted(joint_names):
        unknown = sorted(set(cmd.joint_names) - set(joint_names))
        missing = sorted(set(joint_names) - set(cmd.joint_names))
        raise ProtocolError("joint_names", f"unknown {unknown[:4]}, missing {missing[:4]}")
    order = [cmd.joint_names.index(j) for j in joint_names]
    return cmd.positions[order].astype(np.float64), cmd.velocities[order].astype(np.float64)


def run(profile: Profile, name: str = "sim", duration_s: float | None = None) -> None:
    from protocol import keys
    from protocol.codec import encode
    from protocol.errors import ProtocolError
    from protocol.messages import JointState
    from services.runtime import Service
    from services.smooth import TargetMailbox

    sim, substeps = build_sim(profile, name)  # before the session: a bad profile fails fast
    cfg: SimConfig = profile.service(name)  # type: ignore[assignment]
    robot = profile.robot.name
    names = list(sim.joint_names)
    svc = Service(name, profile)
    svc.start()
    period = 1.0 / cfg.rate_hz
    svc.log.info("robot %s in MuJoCo: %d commanded of %d joints, %d x %.2f ms physics steps per %.1f ms cycle",
                 robot, len(names), len(sim.all_joints), substeps, sim.timestep_s * 1e3, period * 1e3)
    commands = TargetMailbox()
    command_key = keys.robot_command(svc.ns, robot)
    svc.subscribe(command_key, commands.put, inline=True)
    held: dict[str, Any] = {"cmd": None}

    def on_query(query: Any) -> None:
        cmd = held["cmd"]
        if cmd is not None:
            query.reply(command_key, encode(cmd))

    queryable = svc.session.declare_queryable(command_key, on_query)
    publisher = svc.publisher(keys.robot_state(svc.ns, robot))
    logged = False
    seq = 0
    last_cmd_t = None
    slot = time.perf_counter()
    end = None if duration_s is None else slot + duration_s
    try:
        while not svc.stopping:
            now = time.perf_counter()
            if end is not None and now >= end:
                break
            cmd = commands.take()
            if cmd is not None:
                try:
                    pos, vel = command_positions(cmd, sim.joint_names)
                    sim.command(pos, vel)
                    held["cmd"], last_cmd_t = cmd, now
                    svc.stats.count("applied.command")
                except ProtocolError as exc:
                    svc.stats.count(f"rejected_command.{exc.field}")
                    if not logged:
                        logged = True
                        svc.log.warning("command on %s rejected: %s; holding the last good one (further ones "
                                        "counted as rejected_command.%s)", command_key, exc, exc.field)
            elif last_cmd_t is not None and now - last_cmd_t > cfg.hold_after_ms / 1e3:
                sim.hold()
                last_cmd_t = None
                svc.stats.count("holds")
            t0 = time.perf_counter()
            sim.step(substeps)
            svc.stats.latency("physics", (time.perf_counter() - t0) * 1e3)
            seq += 1
            last = held["cmd"]
            publisher.put(encode(JointState(
                robot=robot, joint_names=names, positions=sim.positions().astype(np.float32), stamp_ns=time.time_ns(),
                seq=seq, velocities=sim.velocities().astype(np.float32), efforts=sim.efforts().astype(np.float32),
                source="sim", command_seq=last.seq if last is not None else 0,
                input_capture_time_ns=last.input_capture_time_ns if last is not None else 0)))
            svc.stats.count("published.state")
            slot += period
            pause = slot - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
            elif -pause > period:  # fell behind by a whole cycle: count, restart the schedule
                svc.stats.count("overruns")
                slot = time.perf_counter()
    finally:
        try:
            queryable.undeclare()
        except Exception:  # session may be gone
            pass
        svc.close()
