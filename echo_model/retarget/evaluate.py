"""Metrics of a retargeter: robot auto-encoding error and human→robot limb-direction error.

* ``joint_mse_rad2``: robot → z → robot on held-out joint vectors sampled uniformly inside
  the limits (mean over joints and poses; the prismatic TIAGo torso contributes m²).
* ``limb_direction_error_deg``: angle between each human upper-arm / forearm direction and the
  matching robot link direction (FK of the retargeted, clamped pose), in the body frame.
References in the same run: the robot held at mid-range (no retargeting), and optionally the
per-pose IK optimiser (:mod:`echo_model.retarget.ik`) on a subset.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from echo_model.retarget.data import human_poses
from echo_model.retarget.ik import ik_directions
from echo_model.retarget.retargeter import Retargeter
from echo_model.retarget.semantics import LIMBS, angle_deg, human_limb_directions, robot_limb_directions

log = logging.getLogger("echo_model.retarget.evaluate")


def direction_errors(robot, q: np.ndarray, local: np.ndarray) -> np.ndarray:
    """(N, 4) angles in degrees between human limbs and the robot's links for joint vectors q."""
    r = robot_limb_directions(robot.fk_body(np.asarray(q, np.float32))).numpy()
    return angle_deg(r, human_limb_directions(local))


def summarize(angles: np.ndarray) -> dict:
    return {"mean": float(angles.mean()), "p90": float(np.percentile(angles, 90)),
            "per_limb_mean": {name: float(angles[:, i].mean()) for i, name in enumerate(LIMBS)}}


def evaluate(retargeter: Retargeter, data: str, robot_poses: int = 5000, seed: int = 12345,
             ik_poses: int = 0, ik_iters: int = 100) -> dict:
    robot = retargeter.robot
    q = robot.sample(robot_poses, np.random.default_rng(seed))
    q_hat = retargeter.autoencode_robot(q)
    joint_mse = float(np.mean((q_hat - q) ** 2))
    per_joint = np.mean((q_hat - q) ** 2, axis=0)
    local = human_poses(data)
    t0 = time.perf_counter()
    res = retargeter.retarget_local(local)
    seconds = time.perf_counter() - t0
    ang = direction_errors(robot, res.positions, local)
    mid = np.broadcast_to((robot.lower + robot.upper) / 2, (len(local), robot.num_joints))
    out = {
        "robot": robot.name,
        "joint_mse_rad2": joint_mse,
        "limb_direction_error_deg": summarize(ang),
        "poses": int(len(local)),
        "data": data,
        "robot_poses": int(robot_poses),
        "joint_mse_per_joint": {n: float(v) for n, v in zip(robot.joint_names, per_joint)},
        "clamped_values": int(res.clamped),
        "clamped_fraction": float(res.clamped / max(res.positions.size, 1)),
        "retarget_ms_per_pose_batched": 1000.0 * seconds / max(len(local), 1),
        "reference": {"mid_range_pose": summarize(direction_errors(robot, mid, local))},
    }
    if ik_poses > 0:
        idx = np.random.default_rng(seed).choice(len(local), min(ik_poses, len(local)), replace=False)
        q_ik = ik_directions(robot, local[idx], iters=ik_iters)
        out["reference"]["ik_optimiser"] = {**summarize(direction_errors(robot, q_ik, local[idx])),
                                            "poses": int(len(idx)), "iters": ik_iters,
                                            "learned_on_same_poses": summarize(ang[idx])}
    return out
