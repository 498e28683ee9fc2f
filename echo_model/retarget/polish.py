"""A few Levenberg–Marquardt steps that pull the learned joint angles toward the IK objective.

The shared space maps a pose in one network call, but it lands a few degrees off what the
robot's kinematics allow (docs/robots.md "Figures": arms 2.5–4.9× the per-pose IK). Starting
from the learned angles, damped Gauss–Newton on the same six segment directions as
:func:`echo_model.retarget.ik.ik_directions` closes most of that gap in one to three steps.

Why not pytorch-kinematics' ``PseudoInverseIK``: it solves end-effector *poses* of one serial
chain; our objective is six unit directions over a tree (two arms, torso axis, head axis), and
its per-call cost is dominated by pytorch-kinematics' FK (~2.2 ms for 45 poses on one thread,
more than the whole learned call). So this module carries its own float64 numpy FK restricted
to the paths of the eight semantic links (checked against the robot's pytorch-kinematics FK in
tests/test_retarget_polish.py) and an analytic Jacobian from the joint axes and origins
(revolute: ω × (p − o) for positions, ω × a for link axes; prismatic: ω).

Each step: solve (JᵀJ + λI) δ = −Jᵀr per pose, fix the joints a step would push through a
limit at that limit and re-solve the rest (one active-set pass), clamp into the limits, and keep
the step only where the objective mean(1 − cos) went down (λ shrinks), else keep the pose and
raise λ. So a polished pose is never worse than the learned one, and stays inside the limits.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from echo_model.retarget.semantics import ROBOT_LIMB_LINKS
from echo_model.robots.urdf import RobotModel

log = logging.getLogger("echo_model.retarget.polish")

LAMBDA0 = 1e-2  # initial damping (JᵀJ entries are O(1): unit directions per radian)
LAMBDA_DOWN, LAMBDA_UP = 0.3, 10.0
LAMBDA_MIN, LAMBDA_MAX = 1e-6, 1e6
_EPS = 1e-12


def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


@dataclass(frozen=True)
class _Joint:
    parent: str
    child: str
    kind: str  # revolute | continuous | prismatic | fixed | ...
    rot: np.ndarray  # (3, 3) origin rotation
    pos: np.ndarray  # (3,) origin translation
    axis: np.ndarray  # (3,) unit axis in the joint frame
    mimic: bool


def _parse_joints(urdf_text: str) -> dict[str, _Joint]:
    out = {}
    for j in ET.fromstring(urdf_text).findall("joint"):
        origin, axis = j.find("origin"), j.find("axis")
        xyz = np.array([float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()])
        rpy = np.array([float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()])
        ax = np.array([float(v) for v in (axis.get("xyz", "1 0 0") if axis is not None else "1 0 0").split()])
        out[j.get("name")] = _Joint(j.find("parent").get("link"), j.find("child").get("link"), j.get("type"),
                                    _rpy_matrix(rpy), xyz, ax / max(np.linalg.norm(ax), _EPS), j.find("mimic") is not None)
    return out


def _const_transform(joint: _Joint, value: float) -> tuple[np.ndarray, np.ndarray]:
    """A joint held at ``value`` (or fixed) as a constant (R, t)."""
    if joint.kind in ("revolute", "continuous"):
        return joint.rot @ _axis_rotation(joint.axis, value), joint.pos
    if joint.kind == "prismatic":
        return joint.rot, joint.pos + joint.rot @ (joint.axis * value)
    return joint.rot, joint.pos


@dataclass(frozen=True)
class _Step:
    """One subset joint on a scored path: frame = frames[parent] @ (rot, pos) @ motion(q[col])."""

    parent: int  # index into the frame list (-1 = root)
    col: int  # index into the robot's joint vector
    rot: np.ndarray
    pos: np.ndarray
    axis: np.ndarray
    prismatic: bool


class DirectionKinematics:
    """FK of the eight semantic links and the Jacobian of the six segment directions, batched numpy.

    Built once per robot from its kinematic URDF; joints outside the retargeting subset are held
    at the robot's ``fixed_positions`` (as :meth:`RobotModel.fk_matrices` does).
    """

    def __init__(self, robot: RobotModel) -> None:
        joints = _parse_joints(robot._urdf_text)
        by_child = {j.child: (name, j) for name, j in joints.items()}
        col_of = {n: i for i, n in enumerate(robot.joint_names)}
        frame_of: dict[str, int] = {}  # subset joint name -> frame index
        self.steps: list[_Step] = []

        def frame_above(link: str) -> tuple[int, np.ndarray, np.ndarray]:
            """Nearest subset-joint frame above ``link`` and the constant (R, t) from it to the link."""
            rot, pos = np.eye(3), np.zeros(3)
            while link in by_child:
                name, j = by_child[link]
                if name in col_of:
                    return add(name), rot, pos
                if j.mimic and j.kind != "fixed":
                    raise ValueError(f"robot {robot.name}: mimic joint {name} on a scored path is not supported")
                r, t = _const_transform(j, robot.fixed_positions.get(name, 0.0))
                rot, pos = r @ rot, r @ pos + t
                link = j.parent
            return -1, rot, pos

        def add(name: str) -> int:
            if name not in frame_of:
                j = joints[name]
                parent, rot, pos = frame_above(j.parent)
                if j.kind not in ("revolute", "continuous", "prismatic"):
                    raise ValueError(f"robot {robot.name}: joint {name} ({j.kind}) cannot be retargeted")
                self.steps.append(_Step(parent, col_of[name], rot @ j.rot, rot @ j.pos + pos, j.axis, j.kind == "prismatic"))
                frame_of[name] = len(self.steps) - 1
            return frame_of[name]

        self.links = [frame_above(l) for l in robot.semantic_links]  # (frame, R, t) per semantic link
        self._constants(robot)

    def _constants(self, robot: RobotModel) -> None:
        """Per-frame constants as arrays, frames grouped by tree depth (one batched product per depth)."""
        n = len(self.steps)
        root = n  # a virtual identity frame at index n
        self.parent = np.array([s.parent if s.parent >= 0 else root for s in self.steps], dtype=np.int64)
        depth = np.zeros(n, np.int64)
        for f, s in enumerate(self.steps):  # parents come before children
            depth[f] = 0 if s.parent < 0 else depth[s.parent] + 1
        self.levels = [np.flatnonzero(depth == d) for d in range(int(depth.max()) + 1)] if n else []
        self.cols = np.array([s.col for s in self.steps], dtype=np.int64)
        self.prismatic = np.array([s.prismatic for s in self.steps])
        self.c_rot = np.array([s.rot for s in self.steps]).reshape(n, 3, 3)
        self.c_pos = np.array([s.pos for s in self.steps]).reshape(n, 3)
        self.c_axis = np.einsum("fij,fj->fi", self.c_rot, np.array([s.axis for s in self.steps]).reshape(n, 3))
        kx = np.zeros((n, 3, 3))
        for f, s in enumerate(self.steps):
            k = s.axis
            kx[f] = [[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]]
        kx[self.prismatic] = 0.0
        self.kx, self.kx2 = kx, kx @ kx
        anc = np.zeros((n + 1, n), bool)  # anc[f, k]: frame k's joint moves frame f (row n: the root)
        for f, s in enumerate(self.steps):
            anc[f, f] = True
            if s.parent >= 0:
                anc[f] |= anc[s.parent]
        self.link_frame = np.array([f if f >= 0 else root for f, _, _ in self.links], dtype=np.int64)
        self.link_tf = np.zeros((len(self.links), 4, 4))
        for i, (_, r, t) in enumerate(self.links):
            self.link_tf[i, :3, :3], self.link_tf[i, :3, 3], self.link_tf[i, 3, 3] = r, t, 1.0
        self.b2r = np.asarray(robot.root_to_body, np.float64)
        up_root = self.b2r.T @ np.array([0.0, 1.0, 0.0])
        rz, _ = self.link_poses(np.zeros((1, robot.num_joints)))
        self.axis0 = np.einsum("kji,j->ki", rz[0, :2], up_root)  # torso/head: R0ᵀ up, per link
        # Columns: path joints whose derivative is not zero everywhere (drops a wrist link's own
        # joint, TIAGo's lift: they move no scored direction).
        self.active = np.arange(n)
        self.link_anc = anc[self.link_frame]
        q = np.random.default_rng(0).uniform(robot.lower, robot.upper, size=(16, robot.num_joints))
        _, jac = self.directions(q)
        self.active = np.flatnonzero(np.abs(jac).max(axis=(0, 1, 2)) > 1e-9)
        self.link_anc = anc[self.link_frame][:, self.active]
        self.active_cols = self.cols[self.active]

    # ------------------------------------------------------------------ FK
    def _frames(self, q: np.ndarray):
        """Joint frames as (N, F+1, 4, 4) root-frame transforms (index F = the root) and world
        joint axes (N, F, 3): one batched 4x4 product per tree depth."""
        n, nf = q.shape[0], len(self.steps)
        th = q[:, self.cols]
        local = np.zeros((n, nf, 4, 4))
        m = np.eye(3) + np.sin(th)[..., None, None] * self.kx + (1.0 - np.cos(th))[..., None, None] * self.kx2
        local[..., :3, :3] = self.c_rot @ m  # origin rotation, then the joint's motion
        local[..., :3, 3] = self.c_pos + np.where(self.prismatic[:, None], self.c_axis * th[..., None], 0.0)
        local[..., 3, 3] = 1.0
        tf = np.empty((n, nf + 1, 4, 4))
        tf[:, nf] = np.eye(4)
        for idx in self.levels:
            tf[:, idx] = tf[:, self.parent[idx]] @ local[:, idx]
        axes = (tf[:, self.parent, :3, :3] @ self.c_axis[..., None])[..., 0]
        return tf, axes

    def _links(self, q: np.ndarray):
        tf, axes = self._frames(q)
        lt = tf[:, self.link_frame] @ self.link_tf
        return lt[..., :3, :3], lt[..., :3, 3], tf[:, :-1, :3, 3], axes

    def link_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 8, 3, 3) rotations and (N, 8, 3) origins of the semantic links, URDF root frame."""
        lr, lp, _, _ = self._links(np.asarray(q, np.float64))
        return lr, lp

    # ------------------------------------------------------------------ directions + Jacobian
    def directions(self, q: np.ndarray, jacobian: bool = True):
        """(N, J) → (N, 6, 3) segment directions (root frame) and, with ``jacobian``, (N, 6, 3, C)
        their derivatives by the active joints (column c = joint ``active_cols[c]``)."""
        lr, lp, o, w = self._links(q)
        v = lp[:, _LIMB_B] - lp[:, _LIMB_A]  # (N, 4, 3)
        norm = np.maximum(np.sqrt((v * v).sum(-1, keepdims=True)), 1e-8)
        d = v / norm
        ax = (lr[:, :2] @ self.axis0[..., None])[..., 0]
        dirs = np.concatenate([d, ax], axis=1)
        if not jacobian:
            return dirs, None
        o, w = o[:, self.active], w[:, self.active]
        rev = ~self.prismatic[self.active]
        lever = lp[:, 2:, None] - o[:, None]  # (N, 6, C, 3): arm links only
        dp = np.where(rev[:, None], _cross(w[:, None], lever), w[:, None]) * self.link_anc[None, 2:, :, None]
        dv = dp[:, _LIMB_B - 2] - dp[:, _LIMB_A - 2]  # (N, 4, C, 3)
        dd = (dv - d[:, :, None] * (dv * d[:, :, None]).sum(-1, keepdims=True)) / norm[:, :, None]
        dax = _cross(w[:, None], ax[:, :, None]) * (self.link_anc[:2] & rev)[None, :, :, None]  # (N, 2, C, 3)
        jac = np.concatenate([dd, dax], axis=1).transpose(0, 1, 3, 2)  # (N, 6, 3, C)
        return dirs, jac


_LIMB_A = np.array([i for i, _ in ROBOT_LIMB_LINKS])
_LIMB_B = np.array([k for _, k in ROBOT_LIMB_LINKS])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross over the last axis without its axis bookkeeping (small arrays, hot loop)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


@dataclass
class PolishResult:
    positions: np.ndarray  # (N, J) float32, inside the limits
    objective_before: np.ndarray  # (N,) mean(1 - cos) over the six segments
    objective_after: np.ndarray
    accepted_steps: np.ndarray  # (N,) int


class Polisher:
    """Damped Gauss–Newton on the six segment directions, batched over poses, inside the limits.

    ``lower``/``upper`` are the bounds the outputs must satisfy (the retargeter's float32 bounds
    rounded inwards). Only joints that move a scored segment are optimised; the rest keep the
    learned values.
    """

    def __init__(self, robot: RobotModel, lower: np.ndarray, upper: np.ndarray) -> None:
        self.kin = DirectionKinematics(robot)
        self.lower = np.asarray(lower, np.float32)
        self.upper = np.asarray(upper, np.float32)
        self.cols = self.kin.active_cols

    def objective(self, dirs: np.ndarray, target_root: np.ndarray) -> np.ndarray:
        return (1.0 - (dirs * target_root).sum(-1)).mean(-1)

    def _state(self, q: np.ndarray, target: np.ndarray, jacobian: bool = True):
        """Objective (N,), Jacobian (N, 18, C) or None, residuals (N, 18) at q."""
        dirs, jac = self.kin.directions(q, jacobian)
        n = q.shape[0]
        r = (dirs - target).reshape(n, -1)
        return self.objective(dirs, target), None if jac is None else jac.reshape(n, -1, len(self.cols)), r

    def _step(self, q: np.ndarray, jac: np.ndarray, r: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """LM step on the columns, joints that would cross a limit fixed there and the rest re-solved."""
        eye = np.eye(len(self.cols))
        h = np.einsum("nri,nrj->nij", jac, jac)
        g = np.einsum("nri,nr->ni", jac, r)
        a = h + lam[:, None, None] * eye
        delta = np.linalg.solve(a, -g[..., None])[..., 0]
        lo, hi = self.lower[self.cols].astype(np.float64), self.upper[self.cols].astype(np.float64)
        qc = q[:, self.cols]
        new = qc + delta
        fixed = (new < lo) | (new > hi)
        if fixed.any():
            dfix = np.where(fixed, np.clip(new, lo, hi) - qc, 0.0)
            free = ~fixed
            pair = free[:, :, None] & free[:, None, :]
            a2 = np.where(pair, a, 0.0) + fixed[:, :, None] * eye
            rhs = np.where(free, -(g + np.einsum("nij,nj->ni", h, dfix)), dfix)
            delta = np.linalg.solve(a2, rhs[..., None])[..., 0]
        out = q.copy()
        out[:, self.cols] = np.clip(qc + delta, lo, hi)
        return out.astype(np.float32).astype(np.float64)  # evaluate exactly what is returned

    def polish(self, q0: np.ndarray, target_body: np.ndarray, iters: int) -> PolishResult:
        """(N, J) learned joint angles (inside the limits) and (N, 6, 3) human segment directions
        (body frame) → ``iters`` accepted-or-rejected LM steps per pose."""
        q = np.asarray(q0, np.float32).astype(np.float64)
        target = np.asarray(target_body, np.float64) @ self.kin.b2r  # body → URDF root frame
        f, jac, r = self._state(q, target, jacobian=iters > 0)
        f0 = f.copy()
        lam = np.full(len(q), LAMBDA0)
        accepted = np.zeros(len(q), np.int64)
        for i in range(iters):
            cand = self._step(q, jac, r, lam)
            last = i == iters - 1  # the last candidate's Jacobian is never used
            fc, jc, rc = self._state(cand, target, jacobian=not last)
            ok = fc < f
            q = np.where(ok[:, None], cand, q)
            f = np.where(ok, fc, f)
            if not last:
                jac = np.where(ok[:, None, None], jc, jac)
            r = np.where(ok[:, None], rc, r)
            lam = np.clip(np.where(ok, lam * LAMBDA_DOWN, lam * LAMBDA_UP), LAMBDA_MIN, LAMBDA_MAX)
            accepted += ok
        return PolishResult(q.astype(np.float32), f0, f, accepted)
