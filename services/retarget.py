"""``echo-hri run retarget``: the forecast of the person each robot stands in for → JointTarget.

One process serves every robot of the profile (``robots:``), each with its own
``echo_model.retarget.Retargeter``, all on the service's one loop thread. The whole horizon of
the person goes through the shared latent space in one call, giving a joint trajectory the
smoother can sample at "now + latency". Frame k of the horizon is the pose ``(k+1)/fps`` after
the newest observed frame, so ``start_time_ns = input_capture_time_ns + 1/fps``. When forecasts
arrive faster than they are retargeted only each robot's newest one is used (older ones are
counted as ``coalesced``): a robot must follow the latest prediction, not a backlog. A forecast
whose ``input_capture_time_ns`` lies beyond now + 200 ms or more than ``STALE_MS`` back is
rejected (``dropped.future``/``dropped.stale``): its target's start time would be as wrong.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from protocol.timecheck import describe, stamp_problem
from services.profile import Profile, RetargetConfig, RobotSection

log = logging.getLogger("echo.retarget")
STALE_MS = 1000.0  # a forecast of input older than this is no plan for the robot now


def load_retargeter(cfg: RetargetConfig, profile: Profile, robot: RobotSection | None = None) -> Any:
    """``robot``'s retargeter (default: the profile's one robot) on ONNX Runtime (~2.3x faster than
    torch here, bench/retarget_bench.py; it stays on torch, with a warning, if the two disagree)."""
    from echo_model.retarget import Retargeter

    robot = robot or profile.robot
    checkpoint = None if cfg.checkpoint in ("", "default") else cfg.checkpoint
    return Retargeter.load(checkpoint, robot=robot.name, robot_path=robot.urdf, runtime="onnxruntime")


def make_target(retargeter: Any, forecast: Any, robot: str, person: str) -> Any | None:
    """JointTarget for ``person`` of ``forecast`` (None when the person is not in it)."""
    if person not in forecast.persons:
        return None
    t0 = time.perf_counter()
    poses = forecast.joints[forecast.persons.index(person)]  # (H, 22, 3)
    res = retargeter.retarget(poses)
    ms = (time.perf_counter() - t0) * 1e3
    timings = dict(forecast.timings_ms)
    timings["retarget"] = ms
    return build_target(robot, forecast.scene, person, retargeter.joint_names, forecast.fps, res.positions,
                        res.clamped, forecast.input_capture_time_ns, timings)


def build_target(robot: str, scene: str, person: str, joint_names: Any, fps: float, positions: np.ndarray,
                 clamped: int, input_capture_ns: int, timings_ms: dict[str, float]) -> Any:
    """The JointTarget of a (H, J) horizon: frame k is the pose (k+1)/fps after the input's newest
    frame (also used by the forecast service's ``hri: shared``)."""
    from protocol.messages import JointTarget

    return JointTarget(robot=robot, scene=scene, person=person, joint_names=list(joint_names), fps=fps,
                       positions=np.asarray(positions, np.float32),
                       start_time_ns=input_capture_ns + int(round(1e9 / fps)),
                       input_capture_time_ns=input_capture_ns, clamped=int(clamped), timings_ms=timings_ms)


def run(profile: Profile, name: str = "retarget", duration_s: float | None = None) -> None:
    import torch

    from protocol import keys
    from services.runtime import Service

    cfg, robots = profile.robots_service(name, RetargetConfig)
    torch.set_num_threads(1)
    retargeters = {r.name: load_retargeter(cfg, profile, r) for r in robots}  # before the session: fail fast
    svc = Service(name, profile)
    svc.start()
    for r in robots:
        svc.log.info("robot %s (%d joints) stands in for %s in scene %s", r.name, len(retargeters[r.name].joint_names),
                     r.stands_in_for, r.scene)
    robots_in = {s: [r for r in robots if r.scene == s] for s in dict.fromkeys(r.scene for r in robots)}
    latest: dict[str, Any] = {}  # robot name -> its newest forecast not yet retargeted
    warned: set[str] = set()

    def on_forecast(forecast: Any) -> None:
        wall = time.time_ns()
        problem = stamp_problem(forecast.input_capture_time_ns, STALE_MS, now_ns=wall)
        if problem is not None:
            svc.stats.count(f"dropped.{problem}")
            if problem not in warned:
                warned.add(problem)
                svc.log.warning("forecast of scene %s dropped: input capture %s (further ones counted in dropped.%s)",
                                forecast.scene, describe(problem, forecast.input_capture_time_ns, wall), problem)
            return
        for r in robots_in[forecast.scene]:  # the key check guarantees a scene we subscribed to
            if r.name in latest:
                svc.stats.count("coalesced")
            latest[r.name] = forecast

    def flush() -> None:
        for r in robots:
            forecast = latest.pop(r.name, None)
            if forecast is not None:
                publish_target(svc, keys.robot_target(svc.ns, r.name),
                               make_target(retargeters[r.name], forecast, r.name, r.stands_in_for))

    for scene in robots_in:  # only the scenes with a robot (a subscription costs no thread)
        svc.subscribe(keys.forecast(svc.ns, scene), on_forecast)
    svc.after_drain(flush)
    svc.log.info("%d robot(s) on one loop thread; python threads: %s", len(robots), svc.python_threads())
    try:
        svc.run(duration_s)
    finally:
        svc.close()


def publish_target(svc: Any, key: str, target: Any | None) -> None:
    if target is None:
        svc.stats.count("skipped.person_absent")
        return
    svc.publish(key, target)
    svc.stats.latency("capture_to_target", (time.time_ns() - target.input_capture_time_ns) / 1e6)
    svc.stats.latency("retarget", target.timings_ms["retarget"])
    if target.clamped:
        svc.stats.count("clamped", target.clamped)
