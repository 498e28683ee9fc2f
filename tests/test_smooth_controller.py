"""The smooth service's controller: a target is planned and published on the thread that delivers
it, a burst of targets never runs the commands ahead of their slots, and ticks keep the rate."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import pytest


@dataclass
class _Publisher:
    sent: list = field(default_factory=list)

    def put(self, payload: bytes) -> None:
        from protocol.codec import decode
        from protocol.messages import JointCommand

        self.sent.append(decode(JointCommand, payload))


@dataclass
class _Svc:
    stats: object
    log: logging.Logger = logging.getLogger("echo.smooth.test")


@pytest.fixture()
def control():
    from echo_model.robots.registry import get_robot
    from echo_model.robots.search_path import UrdfNotFoundError
    from echo_model.robots.smoothing import JointLimits, JointSmoother, SmootherConfig
    from services.runtime import StatsCollector
    from services.smooth import TargetMailbox, _Controller

    try:
        robot = get_robot("tiago_dual")
    except UrdfNotFoundError as exc:
        pytest.skip(str(exc))
    # A 10 Hz control period: the tests place targets half a period before a slot, and that
    # half period (50 ms) must outlast one cycle even on a loaded machine (5 ms did not, 1 in 4).
    smoother = JointSmoother(JointLimits.from_robot(robot), 1 / 10, SmootherConfig(stale_after_s=1.0),
                             log_rejections=False)
    return _Controller(_Svc(StatsCollector("smooth")), smoother, TargetMailbox(), robot.name, _Publisher(),
                       "echo/t/robot/tiago_dual/target")


def _target(control, capture_ns: int):
    from protocol.messages import JointTarget

    lo, hi = control.smoother.target_bounds
    mid = (np.clip(lo, -2, 2) + np.clip(hi, -2, 2)) / 2
    pos = (mid + 0.05 * np.sin(np.linspace(0, 2, 30))[:, None]).astype(np.float32)
    return JointTarget(robot="tiago_dual", scene="s0", person="p1", joint_names=control.joint_names, fps=30.0,
                       positions=pos, start_time_ns=capture_ns, input_capture_time_ns=capture_ns)


def test_a_target_is_commanded_at_once_on_the_delivering_thread(control):
    control.slot = time.perf_counter() + control.period / 2  # between two ticks
    capture = time.time_ns()
    control.on_target(_target(control, capture))
    assert len(control.publisher.sent) == 1  # no tick needed
    cmd = control.publisher.sent[0]
    assert cmd.input_capture_time_ns == capture and not cmd.stopping and cmd.seq == 1
    assert control.svc.stats.percentiles("capture_to_command")[3] == 1


def test_a_burst_of_targets_does_not_run_commands_ahead_of_their_slots(control):
    control.slot = time.perf_counter() + control.period / 2
    for k in range(5):
        control.on_target(_target(control, time.time_ns()))
    assert len(control.publisher.sent) == 1  # the rest are adopted for the next tick
    assert control.slot - time.perf_counter() <= 2 * control.period
    assert control.smoother.counters["targets_accepted"] == 5


def test_ticks_publish_one_command_per_due_slot_and_none_early(control):
    control.slot = time.perf_counter() + 10.0
    control.tick()
    assert control.publisher.sent == []  # not due
    control.slot = time.perf_counter()
    due = control.tick()
    assert len(control.publisher.sent) == 1 and due > time.perf_counter() - control.period
    control.slot = time.perf_counter() - 5 * control.period  # far behind: an overrun, schedule restarts
    control.tick()
    assert control.state.overruns == 1 and control.svc.stats.counters()["overruns"] == 1
    assert control.slot > time.perf_counter() - control.period


def test_after_close_targets_are_ignored(control):
    control.close()
    control.on_target(_target(control, time.time_ns()))
    assert control.publisher.sent == []
