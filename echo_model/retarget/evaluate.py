"""Metrics of a retargeter over the whole body, with a per-pose IK reference from the same run.

* ``segments``: mean / p90 angle between each human segment (upper arms, forearms, torso,
  head) and the robot's (FK of the retargeted, clamped pose), in the body frame.
* ``limb_direction_error_deg``: the four arm segments together (mean, p90, per limb).
* ``torso_lean_error_deg``: the robot torso axis vs the human's (pelvis → neck).
* ``ik_reference``: the same fields for the per-pose IK optimiser (:mod:`echo_model.retarget.ik`)
  on the same poses: what the robot's kinematics and limits allow.
* ``joint_mse_rad2``: robot → z → robot on the robot poses retargeted from the held-out
  humans (the poses the robot is commanded to and observed in during HRI, whose past enters
  the shared forecast through the robot encoder), mean over joints and poses (TIAGo's
  prismatic torso contributes m²). The latent is smaller than either robot's joint count, so
  this is not an identity: ``joint_mse_uniform_rad2`` (joint vectors drawn uniformly inside the
  limits) and ``joint_mse_ik_rad2`` (the IK poses below, whose joints that move no segment are
  arbitrary) show what it does not keep.
* ``polish_iters``: the retargeter's Levenberg–Marquardt steps after the network
  (:mod:`echo_model.retarget.polish`). Every field above is of the polished output (what the
  robot is commanded to); with polish on, ``unpolished`` holds the network's own arms summary
  and joint MSE on the same poses, and ``retarget_ms_per_pose_batched`` includes the polish.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from echo_model.retarget.data import human_poses
from echo_model.retarget.ik import ik_directions
from echo_model.retarget.retargeter import Retargeter
from echo_model.retarget.semantics import (LIMBS, SEGMENT_GROUPS, angle_deg, human_segment_directions,
                                           robot_segment_directions)

log = logging.getLogger("echo_model.retarget.evaluate")


def segment_errors(robot, q: np.ndarray, local: np.ndarray) -> np.ndarray:
    """(N, 6) angles in degrees between the human's segments and the robot's for joint vectors q."""
    r = robot_segment_directions(robot, np.asarray(q, np.float32)).detach().numpy()
    return angle_deg(r, human_segment_directions(np.asarray(local, np.float32)))


def direction_errors(robot, q: np.ndarray, local: np.ndarray) -> np.ndarray:
    """(N, 4) angles in degrees of the arm segments (:data:`LIMBS` order)."""
    return segment_errors(robot, q, local)[:, :4]


def _stats(a: np.ndarray) -> dict:
    return {"mean": float(a.mean()), "p90": float(np.percentile(a, 90))}


def summarize(angles: np.ndarray) -> dict:
    """Arm summary of (N, 4) or (N, 6) angles (today's ``limb_direction_error_deg`` fields)."""
    arms = angles[:, :4]
    return {**_stats(arms), "per_limb_mean": {name: float(arms[:, i].mean()) for i, name in enumerate(LIMBS)}}


def whole_body(angles: np.ndarray) -> dict:
    """All fields computed from (N, 6) segment angles."""
    return {"limb_direction_error_deg": summarize(angles),
            "segments": {g: _stats(angles[:, list(idx)]) for g, idx in SEGMENT_GROUPS.items()},
            "torso_lean_error_deg": _stats(angles[:, SEGMENT_GROUPS["torso"][0]])}


def evaluate(retargeter: Retargeter, data: str, robot_poses: int = 5000, seed: int = 12345,
             ik_poses: int | None = None, ik_iters: int = 100) -> dict:
    """All metrics on ``data``; ``ik_poses`` None = IK on every pose (0 = skip the IK reference)."""
    robot = retargeter.robot
    rng = np.random.default_rng(seed)
    q_uni = robot.sample(robot_poses, rng)
    mse_uniform = float(np.mean((retargeter.autoencode_robot(q_uni) - q_uni) ** 2))
    local = human_poses(data)
    t0 = time.perf_counter()
    res = retargeter.retarget_local(local)
    seconds = time.perf_counter() - t0
    ang = segment_errors(robot, res.positions, local)
    rt_err = (retargeter.autoencode_robot(res.positions) - res.positions) ** 2
    mid = np.broadcast_to((robot.lower + robot.upper) / 2, (len(local), robot.num_joints))
    out = {
        "robot": robot.name,
        **whole_body(ang),
        "poses": int(len(local)),
        "data": data,
        "latent_dim": int(retargeter.model.config.latent_dim),
        "human_input": retargeter.model.config.human_input,
        "joint_mse_rad2": float(rt_err.mean()),
        "joint_mse_per_joint": {j: float(v) for j, v in zip(robot.joint_names, rt_err.mean(0))},
        "joint_mse_uniform_rad2": mse_uniform,
        "robot_poses": int(robot_poses),
        "polish_iters": int(retargeter.polish_iters),
        "clamped_values": int(res.clamped),
        "clamped_fraction": float(res.clamped / max(res.positions.size, 1)),
        "retarget_ms_per_pose_batched": 1000.0 * seconds / max(len(local), 1),
        "reference": {"mid_range_pose": summarize(segment_errors(robot, mid, local))},
    }
    if retargeter.polish_iters:
        net = retargeter.retarget_network(local).positions
        net_err = (retargeter.autoencode_robot(net) - net) ** 2
        out["unpolished"] = {**whole_body(segment_errors(robot, net, local)), "joint_mse_rad2": float(net_err.mean())}
    if ik_poses != 0:
        n = len(local) if ik_poses is None else min(ik_poses, len(local))
        idx = np.sort(rng.choice(len(local), n, replace=False)) if n < len(local) else np.arange(len(local))
        t0 = time.perf_counter()
        q_ik = ik_directions(robot, local[idx], iters=ik_iters)
        ik_s = time.perf_counter() - t0
        out["ik_reference"] = {**whole_body(segment_errors(robot, q_ik, local[idx])), "poses": int(n), "iters": ik_iters,
                               "ms_per_pose_batched": 1000.0 * ik_s / max(n, 1)}
        if n < len(local):
            out["ik_reference"]["learned_on_same_poses"] = whole_body(ang[idx])
        out["joint_mse_ik_rad2"] = float(np.mean((retargeter.autoencode_robot(q_ik) - q_ik) ** 2))
        same = out["ik_reference"].get("learned_on_same_poses", out)
        out["arm_error_vs_ik"] = same["limb_direction_error_deg"]["mean"] / max(
            out["ik_reference"]["limb_direction_error_deg"]["mean"], 1e-9)
    return out
