"""Pose semantics shared by humans and robots: unit limb directions in a common body frame.

Body frame (both humans and robots): origin at the pelvis (robot: URDF root), x = the body's
left, y = up (world +Y for humans, the root's up axis for robots), z = forward. Facing is
taken from the horizontal across-body vector (hips and shoulders), so leaning shows up in the
limb directions instead of being normalised away: the robot cannot lean like a person, but it
can point its arm where the person points theirs.

Limb order (fixed): left upper arm, left forearm, right upper arm, right forearm.
Whole-body segments (:data:`SEGMENTS`) add the torso (human: pelvis → neck; robot: the torso
link's up axis) and the head (human: neck → head; robot: the head link's up axis). A robot
link's up axis is the body's up direction carried along by how the link has rotated from the
robot's zero configuration, so it needs no per-robot axis convention.
"""

from __future__ import annotations

import numpy as np
import torch

from protocol.layouts import J, INTERGEN22_JOINTS

LIMBS: tuple[str, ...] = ("l_upper_arm", "l_forearm", "r_upper_arm", "r_forearm")
SEGMENTS: tuple[str, ...] = LIMBS + ("torso", "head")
# Segment groups reported by the evaluation (indices into SEGMENTS).
SEGMENT_GROUPS: dict[str, tuple[int, ...]] = {"upper_arms": (0, 2), "forearms": (1, 3), "torso": (4,), "head": (5,)}
# (from, to) intergen22 joints per limb.
HUMAN_LIMB_JOINTS: tuple[tuple[int, int], ...] = (
    (J["l_shoulder"], J["l_elbow"]), (J["l_elbow"], J["l_wrist"]),
    (J["r_shoulder"], J["r_elbow"]), (J["r_elbow"], J["r_wrist"]),
)
# Indices into RobotLinks.semantic(): torso, head, l_sh, l_el, l_wr, r_sh, r_el, r_wr.
ROBOT_LIMB_LINKS: tuple[tuple[int, int], ...] = ((2, 3), (3, 4), (5, 6), (6, 7))
# Joints whose validity a pose needs to be used for semantics / training.
REQUIRED_JOINTS: tuple[int, ...] = (J["l_hip"], J["r_hip"], J["l_shoulder"], J["r_shoulder"], J["l_elbow"],
                                    J["r_elbow"], J["l_wrist"], J["r_wrist"])
# Left/right swap of intergen22 (mirror augmentation).
MIRROR_PERM: tuple[int, ...] = tuple(
    J[n.replace("l_", "#").replace("r_", "l_").replace("#", "r_")] if n[:2] in ("l_", "r_") else J[n]
    for n in INTERGEN22_JOINTS
)
_EPS = 1e-8


# Joints every skeleton source measures (hips, spine2 = Kinect torso, neck, head, limbs) and the
# rest rebuilt from them by the SBU/Kinect rules (protocol.layouts.SBU15): target -> ((joint, weight), ...).
DERIVED_JOINTS: dict[int, tuple[tuple[int, float], ...]] = {
    J["pelvis"]: ((J["l_hip"], 0.5), (J["r_hip"], 0.5)),
    J["spine1"]: ((J["l_hip"], 0.25), (J["r_hip"], 0.25), (J["spine2"], 0.5)),
    J["spine3"]: ((J["spine2"], 0.5), (J["neck"], 0.5)),
    J["l_collar"]: ((J["neck"], 0.5), (J["l_shoulder"], 0.5)),
    J["r_collar"]: ((J["neck"], 0.5), (J["r_shoulder"], 0.5)),
    J["l_foot"]: ((J["l_ankle"], 1.0),),
    J["r_foot"]: ((J["r_ankle"], 1.0),),
}


def canonical_joints(poses):
    """(..., 22, 3) → the same with :data:`DERIVED_JOINTS` rebuilt from the measured joints.

    The shared space sees every pose this way, in training and at run time: SBU poses are
    unchanged (their converter uses the same rules), and joints a forecaster was never scored
    on (SBU has no pelvis, spine1/3, collars or toes) cannot steer the retargeting.
    """
    out = poses.clone() if isinstance(poses, torch.Tensor) else np.array(poses, copy=True)
    for target, terms in DERIVED_JOINTS.items():
        out[..., target, :] = sum(w * poses[..., j, :] for j, w in terms)
    return out


def human_body_frame(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World→body rotation (N, 3, 3) and pelvis origin (N, 3) for (N, 22, 3) world poses (Y up).

    Raises ValueError for a pose whose across-body vector is vertical or zero (no facing).
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (22, 3):
        raise ValueError(f"human poses must be (N, 22, 3) intergen22, got {poses.shape}")
    across = (poses[:, J["l_hip"]] - poses[:, J["r_hip"]]) + (poses[:, J["l_shoulder"]] - poses[:, J["r_shoulder"]])
    across[:, 1] = 0.0
    norm = np.linalg.norm(across, axis=-1, keepdims=True)
    if np.any(norm[:, 0] < 1e-6):
        bad = np.flatnonzero(norm[:, 0] < 1e-6).tolist()[:5]
        raise ValueError(f"human poses {bad}: hips/shoulders give no horizontal left-right direction")
    left = across / norm
    up = np.broadcast_to(np.array([0.0, 1.0, 0.0]), left.shape)
    forward = np.cross(left, up)
    rot = np.stack([left, up, forward], axis=1)  # rows = body axes in world coordinates
    return rot, poses[:, J["pelvis"]].copy()


def to_body_frame(poses: np.ndarray) -> np.ndarray:
    """(N, 22, 3) world poses → (N, 22, 3) float32 pelvis-centred, facing +Z, left +X."""
    rot, origin = human_body_frame(poses)
    local = np.einsum("nij,nkj->nki", rot, np.asarray(poses, dtype=np.float64) - origin[:, None])
    return local.astype(np.float32)


def from_body_frame(local: np.ndarray, rot: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_body_frame` given its rotation (N,3,3) and origin (N,3)."""
    return (np.einsum("nji,nkj->nki", rot, np.asarray(local, dtype=np.float64)) + origin[:, None]).astype(np.float32)


def mirror_body(local: np.ndarray | torch.Tensor):
    """Left/right mirror of body-frame poses (..., 22, 3): swap sides and negate x."""
    out = local[..., list(MIRROR_PERM), :]
    sign = np.array([-1.0, 1.0, 1.0], dtype=np.float32)
    if isinstance(out, torch.Tensor):
        return out * torch.as_tensor(sign, device=out.device, dtype=out.dtype)
    return out * sign


def _unit(v):
    if isinstance(v, torch.Tensor):
        return v / v.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), _EPS)


def human_limb_directions(local):
    """(..., 22, 3) body-frame human poses → (..., 4, 3) unit limb directions (numpy or torch)."""
    a = [i for i, _ in HUMAN_LIMB_JOINTS]
    b = [k for _, k in HUMAN_LIMB_JOINTS]
    return _unit(local[..., b, :] - local[..., a, :])


def robot_limb_directions(link_positions_body):
    """(..., 8, 3) robot semantic link positions in the body frame → (..., 4, 3) unit directions."""
    a = [i for i, _ in ROBOT_LIMB_LINKS]
    b = [k for _, k in ROBOT_LIMB_LINKS]
    return _unit(link_positions_body[..., b, :] - link_positions_body[..., a, :])


def direction_distance(d1: torch.Tensor, d2: torch.Tensor) -> torch.Tensor:
    """Pairwise semantic distance (N, M): mean over limbs of (1 - cos), in [0, 2]."""
    cos = torch.einsum("nlc,mlc->nml", d1, d2)
    return (1.0 - cos).mean(dim=-1)


def angle_deg(d1, d2) -> np.ndarray:
    """Angle in degrees between matching unit vectors (..., 3)."""
    d1 = np.asarray(d1, dtype=np.float64)
    d2 = np.asarray(d2, dtype=np.float64)
    cos = np.clip((d1 * d2).sum(-1), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def human_segment_directions(local):
    """(..., 22, 3) body-frame human poses → (..., 6, 3) unit directions of :data:`SEGMENTS`."""
    limbs = human_limb_directions(local)
    torso = _unit(local[..., J["neck"], :] - local[..., J["pelvis"], :])
    head = _unit(local[..., J["head"], :] - local[..., J["neck"], :])
    if isinstance(limbs, torch.Tensor):
        return torch.cat([limbs, torso[..., None, :], head[..., None, :]], dim=-2)
    return np.concatenate([limbs, torso[..., None, :], head[..., None, :]], axis=-2)


def _zero_rotations(robot) -> torch.Tensor:
    """Root-frame rotations (2, 3, 3) of the torso and head links at q = 0 (cached on the robot)."""
    cache = robot._chains.setdefault("_semantic_zero_rot", None)
    if cache is None:
        m = robot.fk_matrices(torch.zeros(1, robot.num_joints, dtype=torch.float64), robot.semantic_links[:2])
        cache = robot._chains["_semantic_zero_rot"] = m[0, :, :3, :3]
    return cache


def robot_segment_directions(robot, q):
    """(B, J) joint positions → (B, 6, 3) unit directions of :data:`SEGMENTS` in the body frame.

    Differentiable in ``q`` (a tensor); numpy input gives a float32 tensor.
    """
    if not isinstance(q, torch.Tensor):
        q = torch.as_tensor(np.asarray(q), dtype=torch.float32)
    m = robot.fk_matrices(q)  # (B, 8, 4, 4) root frame
    b2r = torch.as_tensor(robot.root_to_body, dtype=q.dtype, device=q.device)  # body = b2r @ root
    pos = m[..., :3, 3] @ b2r.T
    limbs = robot_limb_directions(pos)
    up_root = b2r.T @ torch.tensor([0.0, 1.0, 0.0], dtype=q.dtype, device=q.device)
    r0 = _zero_rotations(robot).to(dtype=q.dtype, device=q.device)  # (2, 3, 3)
    axes = m[:, :2, :3, :3] @ (r0.transpose(-1, -2) @ up_root)[..., None]  # (B, 2, 3, 1) root frame
    axes = _unit(axes[..., 0] @ b2r.T)
    return torch.cat([limbs, axes], dim=1)
