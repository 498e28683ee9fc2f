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

import io
import logging
import math
from dataclasses import dataclass

import numpy as np

from echo_model.retarget.semantics import ROBOT_LIMB_LINKS
from echo_model.robots.urdf import RobotModel

log = logging.getLogger("echo_model.retarget.polish")

LAMBDA0 = 1e-2  # initial damping (JᵀJ entries are O(1): unit directions per radian)
LAMBDA_DOWN, LAMBDA_UP = 0.3, 10.0
LAMBDA_MIN, LAMBDA_MAX = 1e-6, 1e6
_EPS = 1e-12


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
    """Every joint of the kinematic URDF, parsed by yourdfpy (origins as 4x4, axes, mimic tags)."""
    import yourdfpy

    urdf = yourdfpy.URDF.load(io.StringIO(urdf_text), load_meshes=False, build_scene_graph=False,
                              load_collision_meshes=False)
    out = {}
    for j in urdf.robot.joints:
        origin = np.eye(4) if j.origin is None else np.asarray(j.origin, np.float64)
        ax = np.array([1.0, 0.0, 0.0]) if j.axis is None else np.asarray(j.axis, np.float64)
        out[j.name] = _Joint(j.parent, j.child, j.type, origin[:3, :3], origin[:3, 3].copy(),
                             ax / max(np.linalg.norm(ax), _EPS), j.mimic is not None)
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
        """Per-frame constants as arrays. Frames are stored by tree depth (``order``), so each
        depth is one contiguous slice and one batched product (an einsum) whose parents are a
        slice too where the tree allows (arm chains, a shared torso)."""
        n = len(self.steps)
        depth = np.zeros(n, np.int64)
        for f, s in enumerate(self.steps):  # parents come before children
            depth[f] = 0 if s.parent < 0 else depth[s.parent] + 1
        order = np.argsort(depth, kind="stable")  # stored slot -> step index
        self._order = order
        slot = np.empty(n + 1, np.int64)  # step index (n = the root) -> stored slot
        slot[order], slot[n] = np.arange(n), n
        parent = np.array([s.parent if s.parent >= 0 else n for s in self.steps], dtype=np.int64)
        bounds = np.searchsorted(depth[order], np.arange(int(depth.max()) + 2)) if n else np.zeros(1, np.int64)
        self._levels = [(int(a), int(b), _as_slice(slot[parent[order[a:b]]])) for a, b in zip(bounds[1:-1], bounds[2:])]
        prismatic = np.array([s.prismatic for s in self.steps], bool)
        axis = np.array([s.axis for s in self.steps]).reshape(n, 3)
        rot = np.array([s.rot for s in self.steps]).reshape(n, 3, 3)
        kx = np.zeros((n, 3, 3))
        for f, k in enumerate(axis):
            kx[f] = [[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]]
        kx[prismatic] = 0.0
        # local(θ) = C0 + sin θ · A + (1 - cos θ) · B + θ · P, as 4x4 (slot n: the root, identity)
        c0, a, b = (np.zeros((n + 1, 4, 4)) for _ in range(3))
        c0[:n, :3, :3], c0[:n, :3, 3], c0[:, 3, 3] = rot, np.array([s.pos for s in self.steps]).reshape(n, 3), 1.0
        a[:n, :3, :3], b[:n, :3, :3] = rot @ kx, rot @ kx @ kx
        keep = np.append(order, n)
        self._c0, self._a, self._b = (np.ascontiguousarray(m[keep].transpose(1, 2, 0)) for m in (c0, a, b))  # (4, 4, F+1)
        ps = np.flatnonzero(prismatic[order])  # slots of prismatic joints: translation θ · R ω
        self._p = (ps.tolist(), np.einsum("fij,fj->fi", rot, axis)[order[ps]]) if len(ps) else None
        self._cols = np.append(np.array([s.col for s in self.steps], dtype=np.int64)[order], 0)  # root: any column
        self.cols = np.array([s.col for s in self.steps], dtype=np.int64)
        self.prismatic = prismatic
        anc = np.zeros((n + 1, n), bool)  # anc[f, k]: frame k's joint moves frame f (row n: the root)
        for f, s in enumerate(self.steps):
            anc[f, f] = True
            if s.parent >= 0:
                anc[f] |= anc[s.parent]
        self._link_slots = slot[[f if f >= 0 else n for f, _, _ in self.links]]
        self.link_tf = np.zeros((len(self.links), 4, 4))
        for i, (_, r, t) in enumerate(self.links):
            self.link_tf[i, :3, :3], self.link_tf[i, :3, 3], self.link_tf[i, 3, 3] = r, t, 1.0
        self.b2r = np.asarray(robot.root_to_body, np.float64)
        up_root = self.b2r.T @ np.array([0.0, 1.0, 0.0])
        rz, _ = self.link_poses(np.zeros((1, robot.num_joints)))
        self.axis0 = np.einsum("kji,j->ki", rz[0, :2], up_root)  # torso/head: R0ᵀ up, per link
        # One column per semantic link: torso/head (R_link axis0, 0) gives the link's up axis,
        # arm links (t_link, 1) their origin.
        self._link_vec = np.zeros((len(self.links), 4))
        self._link_vec[:2, :3] = np.einsum("kij,kj->ki", self.link_tf[:2, :3, :3], self.axis0)
        self._link_vec[2:, :3], self._link_vec[2:, 3] = self.link_tf[2:, :3, 3], 1.0
        # Columns: path joints whose derivative is not zero everywhere (drops a wrist link's own
        # joint, TIAGo's lift: they move no scored direction).
        self._set_active(np.arange(n), anc, axis)
        q = np.random.default_rng(0).uniform(robot.lower, robot.upper, size=(16, robot.num_joints))
        _, jac = self.directions(q)
        self._set_active(np.flatnonzero(np.abs(jac).max(axis=(0, 1, 2)) > 1e-9), anc, axis)

    def _set_active(self, active: np.ndarray, anc: np.ndarray, axis: np.ndarray) -> None:
        """Jacobian constants for the columns ``active`` (step indices)."""
        self.active, self.active_cols = active, self.cols[active]
        link_anc = anc[np.array([f if f >= 0 else len(self.steps) for f, _, _ in self.links])][:, active]  # (8, C)
        rev = ~self.prismatic[active]
        # Links and active frames gathered at once: a link's vector, then each active joint's (axis, 0).
        self._jac_slots = np.concatenate([self._link_slots, self._slot_of(active)])
        self._jac_vec = np.concatenate([self._link_vec, np.pad(axis[active], ((0, 0), (0, 1)))])  # (axis, 0) → ω
        a_anc, b_anc = link_anc[_LIMB_A], link_anc[_LIMB_B]  # (4, C)
        self._lever_from_v = a_anc[:, :, None]  # (4, C, 1): the joint moves both ends: lever = v
        mask = np.concatenate([b_anc, link_anc[:2] & rev], axis=0)  # (6, C): column moves segment
        self._jac_mask = mask[..., None].astype(np.float64)
        only_b = np.concatenate([b_anc & ~a_anc, np.zeros((2, len(active)), bool)])  # prismatic: dv = ω, axes fixed
        self._prism = None if rev.all() else (~rev[:, None], only_b[..., None].astype(np.float64))

    def _slot_of(self, frames: np.ndarray) -> np.ndarray:
        """Step indices → stored (depth-order) slots."""
        inv = np.empty(len(self.steps), np.int64)
        inv[self._order] = np.arange(len(self.steps))
        return inv[frames]

    # ------------------------------------------------------------------ FK
    def _frames(self, q: np.ndarray) -> np.ndarray:
        """(4, 4, F+1, N) root-frame joint frames, batch last, in stored (depth) order, slot F =
        the root: local transforms from constants, then one einsum per tree depth."""
        th = np.ascontiguousarray(q[:, self._cols].T)  # (F+1, N)
        tf = np.einsum("fn,ijf->ijfn", np.sin(th), self._a)
        tf += self._c0[..., None]
        tf += np.einsum("fn,ijf->ijfn", 1.0 - np.cos(th), self._b)
        if self._p is not None:
            for f, t in zip(*self._p):  # TIAGo's lift: one
                tf[:3, 3, f] += t[:, None] * th[f]
        for a, b, par in self._levels:  # the last row stays (0, 0, 0, 1): only the top three are products
            tf[:3, :, a:b] = np.einsum("imkn,mjkn->ijkn", tf[:3, :, par], tf[:, :, a:b])
        return tf

    def link_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 8, 3, 3) rotations and (N, 8, 3) origins of the semantic links, URDF root frame."""
        lt = np.einsum("imln,lmj->nlij", self._frames(np.asarray(q, np.float64))[:, :, self._link_slots], self.link_tf)
        return lt[..., :3, :3], lt[..., :3, 3]

    # ------------------------------------------------------------------ directions + Jacobian
    def directions(self, q: np.ndarray, jacobian: bool = True):
        """(N, J) → (N, 6, 3) segment directions (root frame) and, with ``jacobian``, (N, 6, 3, C)
        their derivatives by the active joints (column c = joint ``active_cols[c]``)."""
        dirs, jt = self.directions_jt(q, jacobian)
        return dirs, None if jt is None else jt.reshape(len(q), -1, 6, 3).transpose(0, 2, 3, 1)

    def directions_jt(self, q: np.ndarray, jacobian: bool = True):
        """As :meth:`directions` with the Jacobian transposed and flat, (N, C, 18): the layout
        the normal equations want (JᵀJ as one batched matmul). Inside, vectors are batch-last
        ((3, ..., N)): each component op runs over the poses contiguously instead of many
        length-3 inner loops."""
        tf = self._frames(q)
        if not jacobian:
            lv = np.einsum("ijln,lj->iln", tf[:3, :, self._link_slots], self._link_vec)  # (3, 8, N)
            return self._dirs(lv)[0].transpose(2, 1, 0), None
        top = tf[:3, :, self._jac_slots]  # (3, 4, S, N)
        nl = len(self.links)
        lw = np.einsum("ijsn,sj->isn", top, self._jac_vec)  # links' vectors, then the joints' ω
        lv, w, o = lw[:, :nl], lw[:, nl:], top[:, 3, nl:]  # (3, 8, N), (3, C, N), (3, C, N)
        dirs, d, norm = self._dirs(lv)
        arm = lv[:, 2:]
        y = np.empty((3, 6, w.shape[1], len(q)))  # lever per (segment, column); torso/head: the axis
        np.subtract(arm[:, _LIMB_B - 2, None], o[:, None], out=y[:, :4])
        np.copyto(y[:, :4], (arm[:, _LIMB_B - 2] - arm[:, _LIMB_A - 2])[:, :, None], where=self._lever_from_v)
        y[:, 4:] = lv[:, :2, None]
        w = w[:, None]
        dp = np.empty_like(y)  # ω × lever
        for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
            np.multiply(w[j], y[k], out=dp[i])
            dp[i] -= w[k] * y[j]
        dp *= self._jac_mask
        if self._prism is not None:
            dp = np.where(self._prism[0], w * self._prism[1], dp)
        # limbs, d/dθ of v/|v|: (dv - d (dv·d)) / |v|, in place (torso/head rows are ω × axis as they are)
        dv, d, norm = dp[:, :4], d[:, :, None], norm[:, None]
        dot = dv[0] * d[0]
        dot += dv[1] * d[1]
        dot += dv[2] * d[2]
        dv -= d * dot
        dv /= norm
        return dirs.transpose(2, 1, 0), dp.transpose(3, 2, 1, 0).reshape(len(q), -1, 18)

    @staticmethod
    def _dirs(lv: np.ndarray):
        """Batch-last link vectors (3, 8, N) → directions (3, 6, N), limb units (3, 4, N), limb
        lengths (4, N)."""
        arm = lv[:, 2:]
        v = arm[:, _LIMB_B - 2] - arm[:, _LIMB_A - 2]  # (3, 4, N)
        sq = v * v
        norm = np.maximum(np.sqrt(sq[0] + sq[1] + sq[2]), 1e-8)
        d = v / norm
        return np.concatenate([d, lv[:, :2]], axis=1), d, norm


def _as_slice(idx: np.ndarray):
    """Parent slots of one depth as a slice where they are one repeated slot or a run (a view,
    not a gather), else the index array."""
    if (idx == idx[0]).all():
        return slice(int(idx[0]), int(idx[0]) + 1)
    if (np.diff(idx) == 1).all():
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


_LIMB_A = np.array([i for i, _ in ROBOT_LIMB_LINKS])
_LIMB_B = np.array([k for _, k in ROBOT_LIMB_LINKS])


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
        self._lo = self.lower[self.cols].astype(np.float64)
        self._hi = self.upper[self.cols].astype(np.float64)
        self._eye = np.eye(len(self.cols))

    def objective(self, dirs: np.ndarray, target_root: np.ndarray) -> np.ndarray:
        return (1.0 - (dirs * target_root).sum(-1)).mean(-1)

    def _state(self, q: np.ndarray, target: np.ndarray, jacobian: bool = True):
        """Objective (N,), transposed Jacobian (N, C, 18) or None, residuals (N, 18) at q."""
        dirs, jt = self.kin.directions_jt(q, jacobian)
        return self.objective(dirs, target), jt, (dirs - target).reshape(len(q), -1)

    def _step(self, q: np.ndarray, jt: np.ndarray, r: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """LM step on the columns, joints that would cross a limit fixed there and the rest re-solved."""
        eye, lo, hi = self._eye, self._lo, self._hi
        h = jt @ jt.transpose(0, 2, 1)
        g = (jt @ r[..., None])[..., 0]
        a = h + lam[:, None, None] * eye
        delta = np.linalg.solve(a, -g[..., None])[..., 0]
        qc = q[:, self.cols]
        new = qc + delta
        fixed = (new < lo) | (new > hi)
        if fixed.any():
            dfix = np.where(fixed, np.clip(new, lo, hi) - qc, 0.0)
            free = ~fixed
            pair = free[:, :, None] & free[:, None, :]
            a2 = np.where(pair, a, 0.0) + fixed[:, :, None] * eye
            rhs = np.where(free, -(g + (h @ dfix[..., None])[..., 0]), dfix)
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
