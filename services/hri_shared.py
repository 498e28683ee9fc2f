"""``hri: shared`` on a forecast worker: the robot is an agent of the forecast (issue 11).

The shared-space ECHO (:class:`echo_model.retarget.shared_forecast.SharedForecaster`) sees the
human partner through the human encoder and the robot through its robot encoder (its own past
joint angles), and the robot's future comes out of its robot decoder, clamped into the URDF
limits, as the same ``JointTarget`` the retarget service publishes; so no retarget service runs.

The robot's past joint angles come, in this order, from its state stream (``JointState``), its
command stream (``JointCommand``), or, before the robot reports anything, from the retargeted
observed past of the person it stands in for (the ``hri eval`` setting). Where it stands (root,
facing) is that person's observed place: the profile has no robot base pose.
The robot's forecast is clamped and polished toward what it stands for (the human decoder's
reading of the same forecast), as the retargeter does. It runs in ONNX Runtime (one fixed-size
graph of the robot's part of the model, checked against torch at load,
:data:`RUNTIME_TOLERANCE_RAD` and :data:`RUNTIME_TOLERANCE_M`; torch with a warning if they
disagree): eager torch pays a per-op overhead on this many small ops that the graph does not.
This module is zenoh-free; ``services.forecast`` wires it.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from typing import Any

import numpy as np

from services.profile import ForecastConfig, Profile

log = logging.getLogger("echo.forecast.hri")
HISTORY_S = 3.0  # robot samples kept
STALE_MS = 500.0  # a robot stream silent this long is not the robot's past any more
# onnxruntime vs torch: per forecast joint angle (rad, or m for a prismatic joint), and per joint of the
# robot's human reading (m, the forecaster's RUNTIME_TOLERANCE_M). With a scene prior the robot decoder
# turns the xyz ECHO's float32 reordering (~5e-5 m) into up to ~1.5e-3 rad, so the angle bound is wider.
RUNTIME_TOLERANCE_RAD = 3e-3
RUNTIME_TOLERANCE_M = 1e-4


class RobotHistory:
    """Recent joint positions of one robot from one stream, in the robot model's joint order."""

    def __init__(self, joint_names: tuple[str, ...]) -> None:
        self.names = tuple(joint_names)
        self.samples: deque[tuple[int, np.ndarray]] = deque()

    def add(self, names: list[str], positions: np.ndarray, stamp_ns: int) -> str | None:
        """Keep a sample; returns why it was dropped (or None)."""
        positions = np.asarray(positions, np.float32)
        if positions.shape != (len(names),):
            return "shape"
        index = {n: i for i, n in enumerate(names)}
        missing = [n for n in self.names if n not in index]
        if missing:
            return "joints"
        q = positions[[index[n] for n in self.names]]
        if not np.isfinite(q).all():
            return "nonfinite"
        if self.samples and stamp_ns <= self.samples[-1][0]:
            return "out_of_order"
        self.samples.append((int(stamp_ns), q))
        while self.samples and self.samples[0][0] < stamp_ns - HISTORY_S * 1e9:
            self.samples.popleft()
        return None

    def at(self, times_ns: np.ndarray, now_ns: int) -> np.ndarray | None:
        """(T, J): per time the newest sample at or before it (the oldest one before that);
        None when the stream is silent (newest sample older than ``STALE_MS`` before ``now_ns``)."""
        if not self.samples or self.samples[-1][0] < now_ns - STALE_MS * 1e6:
            return None
        stamps = np.array([s for s, _ in self.samples], np.int64)
        q = np.stack([p for _, p in self.samples])
        idx = np.clip(np.searchsorted(stamps, times_ns, side="right") - 1, 0, len(stamps) - 1)
        return q[idx]


def _robot_forecast_module(shared: Any, robot: str) -> Any:
    """The robot's part of ``shared.forecast_with_robot`` (its joints and what they stand for) as
    a module of tensors, for export (the human's forecast is not an output, so the export leaves
    out what only it needs)."""
    import torch

    class RobotForecast(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.shared = shared

        def forward(self, human: torch.Tensor, q: torch.Tensor, root: torch.Tensor,
                    fwd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            return self.shared.forecast_with_robot(human, robot, q, root, fwd)[1:]

    return RobotForecast().eval()


class SharedRobotForecaster:
    """The robot's JointTarget of one scene's forecast job, from the shared-space ECHO."""

    def __init__(self, shared: Any, retargeter: Any, robot: str, person: str, human: str, fps: float,
                 runtime: str = "onnxruntime") -> None:
        self.shared = shared
        self.retargeter = retargeter
        self.robot, self.person, self.human, self.fps = robot, person, human, fps
        self.observe = shared.config.observe
        self.state = RobotHistory(retargeter.joint_names)
        self.command = RobotHistory(retargeter.joint_names)
        self._module = _robot_forecast_module(shared, robot)  # torch: the reference, and what is exported
        self.runtime = "torch"
        self._graph: Any = None
        if runtime == "onnxruntime":
            self._use_onnxruntime()

    def _use_onnxruntime(self) -> None:
        """Export the robot's forecast (batch of one scene), switch if it matches torch on a
        moving input."""
        import torch

        from echo_model.onnx import Graph

        args = self._moving_input(self.observe, len(self.retargeter.joint_names))
        graph = Graph(self._module, tuple(torch.as_tensor(a) for a in args), ["human", "q", "root", "fwd"],
                      ["future", "reading"], {"human": 0, "q": 0, "root": 0, "fwd": 0, "future": 0, "reading": 0},
                      fixed=(1,))
        with torch.inference_mode():
            want = [t.numpy() for t in self._module(*(torch.as_tensor(a) for a in args))]
        got = graph.run(dict(zip(("human", "q", "root", "fwd"), args)))
        err = [float(np.abs(g - w).max()) for g, w in zip(got, want)]
        if not (err[0] <= RUNTIME_TOLERANCE_RAD and err[1] <= RUNTIME_TOLERANCE_M):
            log.warning("robot %s: onnxruntime shared forecast differs from torch by %.2e rad, %.2e m (> %.0e, %.0e): "
                        "keeping torch", self.robot, *err, RUNTIME_TOLERANCE_RAD, RUNTIME_TOLERANCE_M)
            return
        self._graph, self.runtime = graph, "onnxruntime"

    def _moving_input(self, t: int, j: int) -> tuple[np.ndarray, ...]:
        """One scene's model input with motion in it (a check on a still pose would pass anything)."""
        rng = np.random.default_rng(0)
        pose = self.retargeter.check_poses(2)[0]  # a body the shared space decodes: no degenerate bones
        human = (pose + np.linspace(0, 0.2, t, dtype=np.float32)[:, None, None]
                 * rng.normal(0, 1, (1, 1, 3)).astype(np.float32))[None]
        lo, hi = (np.clip(b, -3.0, 3.0) for b in (self.retargeter.lower, self.retargeter.upper))  # continuous joints
        q = (lo + (hi - lo) * np.linspace(0.3, 0.6, t)[:, None]).astype(np.float32)[None]
        root = np.stack([np.linspace(1.0, 1.1, t), np.zeros(t), np.full(t, 1.5)], -1).astype(np.float32)[None]
        fwd = np.tile(np.float32([0.0, -1.0]), (1, t, 1))
        return human.astype(np.float32), q, root, fwd

    def forecast(self, human: np.ndarray, q_past: np.ndarray, root: np.ndarray,
                 fwd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One scene: human (To, 22, 3), robot past (To, J), its root (To, 3) and forward (To, 2),
        world → ((H, J) joint angles (unclamped), (H, 22, 3) world poses they stand for)."""
        import torch

        feeds = [np.ascontiguousarray(a[None], dtype=np.float32) for a in (human, q_past, root, fwd)]
        if self._graph is not None:
            q, reading = self._graph.run(dict(zip(("human", "q", "root", "fwd"), feeds)))
        else:
            with torch.inference_mode():
                q, reading = (t.numpy() for t in self._module(*(torch.as_tensor(f) for f in feeds)))
        return q[0], reading[0]

    @classmethod
    def load(cls, cfg: ForecastConfig, profile: Profile, fps: float) -> "SharedRobotForecaster":
        from echo_model.retarget import shared_train
        from echo_model.retarget.retargeter import Retargeter

        robot = profile.robot
        if robot is None:
            raise ValueError(f"{profile.path}: robot: hri: shared needs a robot section")
        space = None if cfg.space_checkpoint in ("", "default") else cfg.space_checkpoint
        runtime = "onnxruntime" if cfg.device == "cpu" and cfg.runtime in ("auto", "onnxruntime") else "torch"
        retargeter = Retargeter.load(space, robot=robot.name, robot_path=robot.urdf, runtime=runtime)
        shared, _ = shared_train.load(None if cfg.shared_checkpoint in ("", "default") else cfg.shared_checkpoint,
                                      retargeter.model)
        scene = profile.scene(robot.scene)
        human = next(p for p in scene.persons if p != robot.stands_in_for)
        out = cls(shared, retargeter, robot.name, robot.stands_in_for, human, fps, runtime=runtime)
        out.warm_up()
        log.info("hri: shared: robot forecast on %s", out.runtime)
        return out

    def warm_up(self) -> None:
        """One forward pass now, so the first live target does not pay a first-call cost."""
        human, q, root, fwd = self._moving_input(self.observe, len(self.retargeter.joint_names))
        self.retargeter.retarget(human[0])  # the fallback robot past's path
        self.forecast(human[0], q[0], root[0], fwd[0])

    def robot_past(self, person_obs: np.ndarray, times_ns: np.ndarray, now_ns: int) -> tuple[np.ndarray, str]:
        """(T, J) past joint angles and where they came from (state | command | retargeted)."""
        for source, hist in (("state", self.state), ("command", self.command)):
            q = hist.at(times_ns, now_ns)
            if q is not None:
                return q, source
        return self.retargeter.retarget(person_obs).positions, "retargeted"

    def target(self, scene: str, persons: list[str], obs: np.ndarray, input_capture_ns: int,
               timings_ms: dict[str, float], now_ns: int | None = None) -> tuple[Any | None, str]:
        """(JointTarget or None, robot past source or why none): ``obs`` (P, To, 22, 3) of the job."""
        import torch

        from echo_model.retarget.shared_forecast import facing
        from services.retarget import build_target

        if self.human not in persons or self.person not in persons:
            return None, "person_absent"  # the robot's place is its person's observed place
        if obs.shape[1] < self.observe:
            return None, "short_window"
        now_ns = time.time_ns() if now_ns is None else now_ns
        t0 = time.perf_counter()
        human = obs[persons.index(self.human), -self.observe:]
        place = obs[persons.index(self.person), -self.observe:]
        times = input_capture_ns - np.round((self.observe - 1 - np.arange(self.observe)) * 1e9 / self.fps).astype(np.int64)
        q_past, source = self.robot_past(place, times, now_ns)
        with torch.inference_mode():
            fwd = facing(torch.as_tensor(place, dtype=torch.float32))[0].numpy()
        res = self.retargeter.polish_toward(*self.forecast(human, q_past, place[:, 0], fwd))
        timings = dict(timings_ms)
        timings["hri"] = (time.perf_counter() - t0) * 1e3
        return build_target(self.robot, scene, self.person, self.retargeter.joint_names, self.fps, res.positions,
                            res.clamped, input_capture_ns, timings), source
