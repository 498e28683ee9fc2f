"""HRI generation: ECHO forecasts the interaction, the frozen shared space plays the robot's part.

Two ways in:
* two observed humans → ECHO → the forecast of person ``robot_person`` is encoded by the
  human encoder and decoded by the robot decoder into a joint trajectory (H, J);
* one observed human + the robot's own observed joint states → robot encoder → latent →
  human decoder gives a pseudo-human (body frame), placed at the robot's base pose in the
  world, and fed to ECHO in the robot's slot; then as above.
The shared space is used frozen (inference only), as in the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.layouts import J
from echo_model.retarget.retargeter import Retargeter

_FEET = [J["l_ankle"], J["r_ankle"], J["l_foot"], J["r_foot"]]


@dataclass(frozen=True)
class RobotBase:
    """Where the robot stands: the floor point under its pelvis (world, Y up) and its heading.

    ``yaw`` is the angle about world +Y from world +Z to the robot's forward direction.
    """

    position: tuple[float, float, float]
    yaw: float

    @classmethod
    def facing(cls, position, target) -> "RobotBase":
        """A base at ``position`` whose forward points horizontally at ``target`` (e.g. the human's pelvis)."""
        p, t = np.asarray(position, float), np.asarray(target, float)
        d = t - p
        if math.hypot(d[0], d[2]) < 1e-6:
            raise ValueError(f"RobotBase.facing: target {t.tolist()} is straight above/below {p.tolist()}")
        return cls((float(p[0]), float(p[1]), float(p[2])), math.atan2(d[0], d[2]))

    def rotation(self) -> np.ndarray:
        """World→body rotation (rows: left, up, forward in world coordinates)."""
        s, c = math.sin(self.yaw), math.cos(self.yaw)
        return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])

    def place(self, local: np.ndarray) -> np.ndarray:
        """(T, 22, 3) body-frame poses → world, feet on the base's floor height, pelvis above position."""
        local = np.array(local, dtype=np.float64)
        local[..., [0, 2]] -= local[:, J["pelvis"], None][..., [0, 2]]  # decoded pelvis exactly above the base
        world = local @ self.rotation()  # row vector form of R^T x
        lift = float(np.median(local[:, _FEET, 1].min(axis=1)))
        world[..., 0] += self.position[0]
        world[..., 1] += self.position[1] - lift
        world[..., 2] += self.position[2]
        return world.astype(np.float32)


@dataclass
class HRIStep:
    forecast: np.ndarray  # (P, H, 22, 3) world, everyone (robot slot = the robot's role)
    human_forecast: np.ndarray  # (H, 22, 3) world, the human partner
    robot_trajectory: np.ndarray  # (H, J) joint positions inside the limits
    clamped: int
    pseudo_human: np.ndarray | None = None  # (To, 22, 3) world, when the robot state was the input


class HRIGenerator:
    """Forecaster (ECHO) + frozen shared space for one robot standing in for ``robot_person``."""

    def __init__(self, forecaster, retargeter: Retargeter, robot_person: int = 1) -> None:
        if robot_person not in (0, 1):
            raise ValueError(f"robot_person must be 0 or 1 (two-person scenes), got {robot_person}")
        self.forecaster = forecaster
        self.retargeter = retargeter
        self.robot_person = robot_person
        self.human_person = 1 - robot_person

    def step(self, obs: np.ndarray, intent: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """obs (2, To, 22, 3) world → (human forecast (H, 22, 3), robot joint trajectory (H, J))."""
        s = self.step_full(obs, intent)
        return s.human_forecast, s.robot_trajectory

    def step_full(self, obs: np.ndarray, intent: str | None = None) -> HRIStep:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 4 or obs.shape[0] != 2 or obs.shape[2:] != (22, 3):
            raise ValueError(f"HRI obs must be (2, To, 22, 3) world poses of two persons, got {obs.shape}")
        pred = self.forecaster.predict(obs[None], [intent])[0]
        res = self.retargeter.retarget(pred[self.robot_person])
        return HRIStep(pred, pred[self.human_person], res.positions, res.clamped)

    def pseudo_human(self, robot_q: np.ndarray, base: RobotBase) -> np.ndarray:
        """(To, J) robot joint states → (To, 22, 3) world pseudo-human standing at ``base``."""
        return base.place(self.retargeter.robot_to_human(robot_q))

    def step_with_robot_state(self, human_obs: np.ndarray, robot_q: np.ndarray, base: RobotBase,
                              intent: str | None = None) -> HRIStep:
        """One observed human (To, 22, 3) + the robot's observed joint states (To, J) at ``base``."""
        human_obs = np.asarray(human_obs, dtype=np.float32)
        robot_q = np.asarray(robot_q, dtype=np.float32)
        if human_obs.ndim != 3 or human_obs.shape[1:] != (22, 3):
            raise ValueError(f"human_obs must be (To, 22, 3), got {human_obs.shape}")
        if robot_q.ndim != 2 or robot_q.shape[0] != human_obs.shape[0]:
            raise ValueError(f"robot_q must be (To={human_obs.shape[0]}, J), got {robot_q.shape}")
        pseudo = self.pseudo_human(robot_q, base)
        obs = np.empty((2, *human_obs.shape), dtype=np.float32)
        obs[self.human_person] = human_obs
        obs[self.robot_person] = pseudo
        s = self.step_full(obs, intent)
        s.pseudo_human = pseudo
        return s
