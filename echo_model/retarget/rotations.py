"""Local joint rotations of intergen22 poses, from positions, and back (the paper's human input).

Each of the 21 bones (parent joint → child joint, :data:`protocol.layouts.INTERGEN22_BONES`) gets
a rotation *relative to its parent bone's frame* (the root bones: relative to the body frame).
Positions only fix a bone's direction, not its twist, so each bone's rotation is the minimal
(swing) rotation that takes its rest direction (:data:`REST_DIRECTIONS`, a standing pose with the
arms down) to where the bone points, expressed in the parent's frame. Forward kinematics with the
same bone lengths gives the positions back exactly; with a fixed skeleton (mean bone lengths) it
gives the pose of a standard-sized person.

Rotations are carried as the continuous 6D representation (Zhou et al. 2019): the first two
columns of the matrix; Gram–Schmidt turns any 6 numbers back into a rotation.
All functions take numpy arrays or torch tensors and return torch tensors (float32 for numpy).
"""

from __future__ import annotations

import numpy as np
import torch

from protocol.layouts import INTERGEN22_BONES, J

NUM_BONES = len(INTERGEN22_BONES)  # 21
ROT6D_DIM = NUM_BONES * 6
BONE_PARENT: tuple[int, ...] = tuple(
    next((k for k, (_, c) in enumerate(INTERGEN22_BONES) if c == p), -1) for p, _ in INTERGEN22_BONES
)  # index of the parent bone, -1 for bones leaving the pelvis


def _rest() -> np.ndarray:
    """Rest direction per bone in the body frame (x left, y up, z forward)."""
    down, up, fwd = (0.0, -1.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
    by_child = {
        "l_hip": (1.0, -0.4, 0.0), "r_hip": (-1.0, -0.4, 0.0), "l_knee": down, "r_knee": down,
        "l_ankle": down, "r_ankle": down, "l_foot": fwd, "r_foot": fwd,
        "spine1": up, "spine2": up, "spine3": up, "neck": up, "head": up,
        "l_collar": (1.0, 0.2, 0.0), "r_collar": (-1.0, 0.2, 0.0), "l_shoulder": (1.0, 0.0, 0.0),
        "r_shoulder": (-1.0, 0.0, 0.0), "l_elbow": down, "r_elbow": down, "l_wrist": down, "r_wrist": down,
    }
    names = {v: k for k, v in J.items()}
    d = np.array([by_child[names[c]] for _, c in INTERGEN22_BONES], dtype=np.float64)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


REST_DIRECTIONS = _rest()  # (21, 3)
_EPS = 1e-8


def _t(x) -> torch.Tensor:
    return x if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x), dtype=torch.float32)


def minimal_rotation(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations taking unit vectors a to unit vectors b about a × b (180°: about ⊥ a)."""
    c = (a * b).sum(-1, keepdim=True)[..., None]  # (..., 1, 1)
    v = torch.cross(a, b, dim=-1)
    zero = torch.zeros_like(v[..., 0])
    vx = torch.stack([torch.stack([zero, -v[..., 2], v[..., 1]], -1),
                      torch.stack([v[..., 2], zero, -v[..., 0]], -1),
                      torch.stack([-v[..., 1], v[..., 0], zero], -1)], -2)
    eye = torch.eye(3, dtype=a.dtype, device=a.device).expand(vx.shape)
    opposite = c[..., 0, 0] < -1.0 + 1e-6
    r = eye + vx + vx @ vx / (1.0 + c).clamp_min(1e-6)
    if bool(opposite.any()):
        # Half turn about an axis perpendicular to a (a × x, or a × y when a ∥ x).
        ex = torch.tensor([1.0, 0.0, 0.0], dtype=a.dtype, device=a.device).expand(a.shape)
        ey = torch.tensor([0.0, 1.0, 0.0], dtype=a.dtype, device=a.device).expand(a.shape)
        axis = torch.cross(a, ex, dim=-1)
        axis = torch.where(axis.norm(dim=-1, keepdim=True) < 1e-3, torch.cross(a, ey, dim=-1), axis)
        axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(_EPS)
        half = 2.0 * axis[..., :, None] * axis[..., None, :] - eye
        r = torch.where(opposite[..., None, None], half, r)
    return r


def bone_vectors(local) -> torch.Tensor:
    """(..., 22, 3) poses → (..., 21, 3) child − parent per bone."""
    x = _t(local)
    p = [a for a, _ in INTERGEN22_BONES]
    c = [b for _, b in INTERGEN22_BONES]
    return x[..., c, :] - x[..., p, :]


def bone_lengths(local) -> torch.Tensor:
    """(..., 22, 3) poses → (..., 21) bone lengths."""
    return bone_vectors(local).norm(dim=-1)


def _depth_levels() -> tuple[tuple[int, ...], ...]:
    """Bones grouped by depth in the tree (parents always in an earlier group)."""
    depth: list[int] = []
    for b in range(NUM_BONES):
        depth.append(0 if BONE_PARENT[b] < 0 else depth[BONE_PARENT[b]] + 1)
    return tuple(tuple(b for b in range(NUM_BONES) if depth[b] == d) for d in range(max(depth) + 1))


_LEVELS = _depth_levels()


def positions_to_rotations(local) -> torch.Tensor:
    """(..., 22, 3) body-frame poses → (..., 21, 3, 3) bone rotations relative to the parent bone.

    A zero-length bone (e.g. a Kinect foot copied from the ankle) keeps its rest direction.
    Computed in float64 (a bone nearly opposite its rest direction is ill-conditioned), returned
    in the input's dtype; all bones of one tree depth at once.
    """
    vec = bone_vectors(local)
    dtype = vec.dtype
    vec = vec.double()
    rest = torch.as_tensor(REST_DIRECTIONS, dtype=vec.dtype, device=vec.device).expand(vec.shape)
    n = vec.norm(dim=-1, keepdim=True)
    unit = vec / n.clamp_min(_EPS)
    eye = torch.eye(3, dtype=vec.dtype, device=vec.device)
    glob = eye.expand(*vec.shape[:-1], 3, 3).clone()  # (..., 21, 3, 3) filled level by level
    loc = torch.empty_like(glob)
    for level in _LEVELS:
        idx = list(level)
        parents = [BONE_PARENT[b] for b in idx]
        parent = glob[..., parents, :, :] if parents[0] >= 0 else eye.expand(*vec.shape[:-2], len(idx), 3, 3)
        r = rest[..., idx, :]
        d = torch.where(n[..., idx, :] > 1e-6, unit[..., idx, :], (parent @ r[..., None])[..., 0])
        d_in_parent = (parent.transpose(-1, -2) @ d[..., None])[..., 0]
        r_local = minimal_rotation(r, d_in_parent)
        loc[..., idx, :, :] = r_local
        glob[..., idx, :, :] = parent @ r_local
    return loc.to(dtype)


def rotations_to_positions(rot, lengths) -> torch.Tensor:
    """(..., 21, 3, 3) local bone rotations + bone lengths ((21,) or (..., 21)) → (..., 22, 3), pelvis at 0."""
    rot = _t(rot)
    lengths = _t(lengths).to(rot.dtype)
    rest = torch.as_tensor(REST_DIRECTIONS, dtype=rot.dtype, device=rot.device)
    lengths = lengths.expand(*rot.shape[:-3], NUM_BONES)
    joints: list[torch.Tensor | None] = [None] * 22
    joints[J["pelvis"]] = torch.zeros(*rot.shape[:-3], 3, dtype=rot.dtype, device=rot.device)
    glob: list[torch.Tensor] = []
    for b, (p, c) in enumerate(INTERGEN22_BONES):
        pb = BONE_PARENT[b]
        g = rot[..., b, :, :] if pb < 0 else glob[pb] @ rot[..., b, :, :]
        glob.append(g)
        joints[c] = joints[p] + (g @ rest[b])[..., :] * lengths[..., b, None]
    return torch.stack(joints, dim=-2)  # type: ignore[arg-type]


def matrix_to_rot6d(rot) -> torch.Tensor:
    """(..., 3, 3) → (..., 6): the first two columns."""
    rot = _t(rot)
    return torch.cat([rot[..., :, 0], rot[..., :, 1]], dim=-1)


def rot6d_to_matrix(x) -> torch.Tensor:
    """(..., 6) → (..., 3, 3) by Gram–Schmidt (any input gives a rotation)."""
    x = _t(x)
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def pose_to_rot6d(local) -> torch.Tensor:
    """(..., 22, 3) body-frame poses → (..., 126) local bone rotations, 6D."""
    r = positions_to_rotations(local)
    return matrix_to_rot6d(r).flatten(-2)


def rot6d_to_pose(x, lengths) -> torch.Tensor:
    """(..., 126) → (..., 22, 3) body-frame poses with the given bone lengths."""
    x = _t(x)
    return rotations_to_positions(rot6d_to_matrix(x.unflatten(-1, (NUM_BONES, 6))), lengths)
