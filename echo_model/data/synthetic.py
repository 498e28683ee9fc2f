"""Procedural two-person interactions for tests, demos and pre-training (never for reported accuracy).

Every pose comes from joint rotations applied by forward kinematics to a parametric rest
skeleton, so bone lengths are exact and constant per person; body sizes and proportions vary
per person. Motion is planned as min-jerk profiles (root paths, turns, leaning, reach
weights); legs follow a phase-driven gait derived from the root speed; arms reach world
targets (a partner's hand, back, chest) with analytic two-link IK; every frame is grounded so
the lowest foot joint touches y = 0 (within a few cm: the grounding is smoothed). Deterministic by seed: sequence i of ``seed`` uses
``numpy.random.default_rng([seed, i])``, so a sequence does not depend on ``n``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from echo_model.data.canonical import canonicalize, rotation_y
from echo_model.data.spec import Params, SpecError
from echo_model.data.types import InteractionSequence
from protocol.layouts import INTERGEN22_BONES, J

log = logging.getLogger("echo_model.data.synthetic")

PARENTS: tuple[int, ...] = tuple([-1] + [dict((c, p) for p, c in INTERGEN22_BONES)[j] for j in range(1, 22)])
_FOOT = [J["l_ankle"], J["r_ankle"], J["l_foot"], J["r_foot"]]
_SIDES = ("l", "r")

# scenario -> intent text (SBU's wording where the class is the same)
SCENARIOS: dict[str, str] = {
    "approach": "two people approach each other",
    "handshake": "two people shake hands",
    "high_five": "two people give each other a high five",
    "hug": "two people hug",
    "wave": "one person waves at the other",
    "handover": "one person hands an object to the other",
    "push": "one person pushes the other",
    "punch": "one person punches the other",
    "kick": "one person kicks the other",
    "walk_together": "two people walk together",
    "depart": "two people walk away from each other",
}

# Rest offsets (joint relative to parent) of a 1.75 m person facing +Z, left = +X, arms down.
_REST_175 = {
    "pelvis": (0.0, 0.95, 0.0),
    "l_hip": (0.09, -0.08, 0.0), "r_hip": (-0.09, -0.08, 0.0),
    "spine1": (0.0, 0.11, -0.02),
    "l_knee": (0.0, -0.40, 0.0), "r_knee": (0.0, -0.40, 0.0),
    "spine2": (0.0, 0.13, 0.0),
    "l_ankle": (0.0, -0.40, -0.02), "r_ankle": (0.0, -0.40, -0.02),
    "spine3": (0.0, 0.06, 0.02),
    "l_foot": (0.0, -0.06, 0.13), "r_foot": (0.0, -0.06, 0.13),
    "neck": (0.0, 0.21, -0.02),
    "l_collar": (0.07, 0.12, -0.01), "r_collar": (-0.07, 0.12, -0.01),
    "head": (0.0, 0.10, 0.04),
    "l_shoulder": (0.11, 0.02, -0.01), "r_shoulder": (-0.11, 0.02, -0.01),
    "l_elbow": (0.0, -0.27, 0.0), "r_elbow": (0.0, -0.27, 0.0),
    "l_wrist": (0.0, -0.25, 0.0), "r_wrist": (0.0, -0.25, 0.0),
}
_LEG = {"l_knee", "r_knee", "l_ankle", "r_ankle", "l_foot", "r_foot"}
_ARM = {"l_elbow", "r_elbow", "l_wrist", "r_wrist"}
_WIDTH = {"l_hip", "r_hip", "l_collar", "r_collar", "l_shoulder", "r_shoulder"}


# ----------------------------------------------------------------------------- geometry
def rot_x(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def forward_axis(yaw: np.ndarray) -> np.ndarray:
    return np.stack([np.sin(yaw), np.zeros_like(yaw), np.cos(yaw)], -1)


def left_axis(yaw: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(yaw), np.zeros_like(yaw), -np.sin(yaw)], -1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def forward_kinematics(offsets: np.ndarray, local: np.ndarray, root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(22,3) rest offsets, (T,22,3,3) local rotations, (T,3) root -> positions (T,22,3), world rotations.

    The rotation of joint p turns the bones to its children: pos[j] = pos[p] + R_world[p] @ offset[j].
    """
    T = local.shape[0]
    pos = np.empty((T, 22, 3))
    world = np.empty((T, 22, 3, 3))
    pos[:, 0] = root
    world[:, 0] = local[:, 0]
    for j in range(1, 22):
        p = PARENTS[j]
        world[:, j] = world[:, p] @ local[:, j]
        pos[:, j] = pos[:, p] + world[:, p] @ offsets[j]
    return pos, world


def minjerk(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Min-jerk 0 -> 1 ramp between t0 and t1 (10 s^3 - 15 s^4 + 6 s^5)."""
    s = np.clip((t - t0) / max(t1 - t0, 1e-6), 0.0, 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def pulse(t: np.ndarray, t0: float, t1: float, t2: float, t3: float) -> np.ndarray:
    """0 -> 1 over [t0, t1], hold, 1 -> 0 over [t2, t3], all min-jerk."""
    return minjerk(t, t0, t1) * (1.0 - minjerk(t, t2, t3))


# ----------------------------------------------------------------------------- bodies
@dataclass(frozen=True)
class Body:
    """A parametric rest skeleton: ``offsets`` (22, 3) joint-from-parent, in metres."""

    offsets: np.ndarray
    height: float

    @classmethod
    def make(cls, height: float = 1.75, legs: float = 1.0, arms: float = 1.0, width: float = 1.0) -> "Body":
        s = height / 1.75
        off = np.zeros((22, 3))
        for name, v in _REST_175.items():
            v = np.array(v) * s
            if name in _LEG:
                v = v * legs
            if name in _ARM:
                v = v * arms
            if name in _WIDTH:
                v[0] *= width
            off[J[name]] = v
        return cls(off, float(height))

    @classmethod
    def sample(cls, rng: np.random.Generator) -> "Body":
        return cls.make(height=float(rng.uniform(1.50, 1.95)), legs=float(rng.uniform(0.95, 1.05)),
                        arms=float(rng.uniform(0.94, 1.06)), width=float(rng.uniform(0.9, 1.12)))

    def arm(self) -> tuple[float, float]:
        """(upper arm, forearm) lengths."""
        return float(-self.offsets[J["l_elbow"], 1]), float(-self.offsets[J["l_wrist"], 1])


# ----------------------------------------------------------------------------- plans
Goal = Callable[["Pose", "Pose"], np.ndarray]  # (self, partner) -> (T, 3) world hand target


@dataclass
class Reach:
    """Blend the hand from its idle position to ``goal`` with ``weight`` (T,) in [0, 1]."""

    weight: np.ndarray
    goal: Goal
    pole: tuple[float, float, float] = (0.35, -0.4, -1.0)  # body frame (outward, up, forward) of the elbow


@dataclass
class Plan:
    """What one person does: root path, facing, lean and optional overrides, all (T,)."""

    body: Body
    xz: np.ndarray
    yaw: np.ndarray
    lean: np.ndarray
    reach: dict[str, Reach] = field(default_factory=dict)  # "l" / "r"
    hip_extra: dict[str, np.ndarray] = field(default_factory=dict)
    knee_extra: dict[str, np.ndarray] = field(default_factory=dict)
    look_at_partner: bool = True


@dataclass
class Pose:
    """Grounded FK result of one person: positions (T,22,3), world rotations, yaw."""

    pos: np.ndarray
    world: np.ndarray
    yaw: np.ndarray

    def point(self, joint: str, forward: float = 0.0, left: float = 0.0, up: float = 0.0) -> np.ndarray:
        """A point offset from a joint along this person's body axes."""
        return (self.pos[:, J[joint]] + forward * forward_axis(self.yaw) + left * left_axis(self.yaw)
                + up * np.array([0.0, 1.0, 0.0]))


STANCE = 0.6  # fraction of a gait cycle a foot is on the ground


def _gait(plan: Plan, fps: float, phase0: float) -> dict[str, np.ndarray]:
    """Leg angles and arm swing from the root speed (stepping also while turning on the spot).

    Each foot's horizontal offset from its hip moves back linearly during stance, at exactly the
    root speed (so a planted foot does not skate), and forward along a min-jerk arc in swing,
    with the knee bending. A cycle is two steps of ``stride``; strides shorten when slow.
    """
    dt = 1.0 / fps
    vel = np.gradient(plan.xz, dt, axis=0) if len(plan.xz) > 1 else np.zeros_like(plan.xz)
    fwd = np.stack([np.sin(plan.yaw), np.cos(plan.yaw)], -1)
    v_fwd = (vel * fwd).sum(-1)
    speed = np.linalg.norm(vel, axis=-1)
    yaw_rate = np.abs(np.gradient(np.unwrap(plan.yaw), dt)) if len(plan.yaw) > 1 else np.zeros_like(plan.yaw)
    eff = speed + 0.25 * yaw_rate
    amp = np.clip(eff / 0.3, 0.0, 1.0)  # legs come together when standing still
    size = plan.body.height / 1.75
    stride = 1.45 * size * (0.55 + 0.45 * np.clip(eff / 1.3, 0.0, 1.0))
    direction = np.where(v_fwd < -0.05, -1.0, 1.0)
    cycle = phase0 / (2 * np.pi) + np.cumsum(eff * direction / stride * dt)
    leg = float(-plan.body.offsets[J["l_knee"], 1] - plan.body.offsets[J["l_ankle"], 1])
    reach = amp * STANCE * stride / 2.0  # foot offset at heel strike / toe off
    out: dict[str, np.ndarray] = {}
    xs = {}
    for side, shift in (("l", 0.0), ("r", 0.5)):
        u = np.mod(cycle + shift, 1.0)
        in_stance = u < STANCE
        sw = np.clip((u - STANCE) / (1.0 - STANCE), 0.0, 1.0)
        x = np.where(in_stance, reach * (1.0 - 2.0 * u / STANCE), reach * (-1.0 + 2.0 * minjerk(sw, 0.0, 1.0)))
        xs[side] = x
        hip = np.arcsin(np.clip(x / leg, -0.95, 0.95)) + plan.hip_extra.get(side, 0.0)
        knee = amp * np.where(in_stance, 0.08, 0.08 + 1.0 * np.sin(np.pi * sw) ** 2) + plan.knee_extra.get(side, 0.0)
        knee = np.clip(knee, 0.0, 2.3)
        out[f"{side}_hip"] = hip
        out[f"{side}_knee"] = knee
        out[f"{side}_ankle"] = hip - knee  # keeps the foot level
    out["l_swing"] = 0.3 * xs["r"]  # arms swing with the opposite leg
    out["r_swing"] = 0.3 * xs["l"]
    return out


def _local_rotations(plan: Plan, gait: dict[str, np.ndarray], neck_yaw: np.ndarray) -> np.ndarray:
    T = len(plan.yaw)
    local = np.broadcast_to(np.eye(3), (T, 22, 3, 3)).copy()
    local[:, J["pelvis"]] = rot_y(plan.yaw)
    for name in ("spine1", "spine2", "spine3"):
        local[:, J[name]] = rot_x(plan.lean / 3.0)
    local[:, J["neck"]] = rot_y(neck_yaw) @ rot_x(-0.4 * plan.lean / 3.0)
    for side, sign in (("l", 1.0), ("r", -1.0)):
        local[:, J[f"{side}_hip"]] = rot_x(-gait[f"{side}_hip"]) @ rot_z(sign * 0.03 * np.ones(T))
        local[:, J[f"{side}_knee"]] = rot_x(gait[f"{side}_knee"])
        local[:, J[f"{side}_ankle"]] = rot_x(gait[f"{side}_ankle"])
    return local


def _arm_ik(shoulder: np.ndarray, parent_world: np.ndarray, target: np.ndarray, lengths: tuple[float, float],
            pole_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two-link IK -> local rotations of the shoulder joint and of the elbow joint, (T,3,3) each.

    The elbow bends about its local X axis, so the elbow local rotation is rot_x(-flex).
    """
    l1, l2 = lengths
    d_vec = target - shoulder
    d = np.clip(np.linalg.norm(d_vec, axis=-1), abs(l1 - l2) + 1e-4, (l1 + l2) * (1.0 - 1e-4))
    u = _unit(d_vec)
    w = pole_world - (pole_world * u).sum(-1, keepdims=True) * u
    w = _unit(w)
    cos_a = np.clip((l1 * l1 + d * d - l2 * l2) / (2.0 * l1 * d), -1.0, 1.0)
    alpha = np.arccos(cos_a)[:, None]
    elbow = shoulder + l1 * (np.cos(alpha) * u + np.sin(alpha) * w)
    wrist = shoulder + d[:, None] * u
    a = _unit(elbow - shoulder)
    b = _unit(wrist - elbow)
    z = b - (b * a).sum(-1, keepdims=True) * a
    z_norm = np.linalg.norm(z, axis=-1, keepdims=True)
    z = np.where(z_norm > 1e-6, z / np.maximum(z_norm, 1e-12), -w)
    y = -a
    x = np.cross(y, z)
    world = np.stack([x, y, z], axis=-1)  # columns
    flex = np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0))
    shoulder_local = np.swapaxes(parent_world, -1, -2) @ world
    return shoulder_local, rot_x(-flex)


def _look_yaw(plan: Plan, partner_xz: np.ndarray) -> np.ndarray:
    to = partner_xz - plan.xz
    target = np.arctan2(to[:, 0], to[:, 1])
    delta = (target - plan.yaw + np.pi) % (2 * np.pi) - np.pi
    return np.clip(delta, -1.0, 1.0) * 0.7


GROUND_SMOOTHING_S = 0.05  # s; Gaussian sigma of the grounding height over time


def _smooth(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian smoothing of a (T,) signal with edge padding."""
    if sigma_frames <= 0 or len(x) < 2:
        return x
    r = int(np.ceil(3 * sigma_frames))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_frames) ** 2)
    return np.convolve(np.pad(x, (r, r), mode="edge"), k / k.sum(), mode="valid")


def realise(plans: tuple[Plan, Plan], fps: float, rng: np.random.Generator) -> np.ndarray:
    """Plans of two persons -> (2, T, 22, 3) positions, grounded per frame."""
    stage1, gaits, grounds, locals_ = [], [], [], []
    for k, plan in enumerate(plans):
        other = plans[1 - k]
        gait = _gait(plan, fps, float(rng.uniform(0, 2 * np.pi)))
        neck = _look_yaw(plan, other.xz) if plan.look_at_partner else np.zeros_like(plan.yaw)
        local = _local_rotations(plan, gait, neck)
        root = np.stack([plan.xz[:, 0], np.full(len(plan.yaw), plan.body.offsets[0, 1]), plan.xz[:, 1]], -1)
        pos, world = forward_kinematics(plan.body.offsets, local, root)
        # Lowest foot joint, smoothed over ~0.05 s: on the hard minimum the pelvis kinks where
        # the stance foot changes (~15-30 m/s^2 vertical); smoothed it stays ~5-10 m/s^2, at the
        # cost of feet hovering up to ~3 cm or sinking up to ~1 cm at those instants.
        ground = _smooth(pos[:, _FOOT, 1].min(axis=1), GROUND_SMOOTHING_S * fps)
        pos[..., 1] -= ground[:, None]
        stage1.append(Pose(pos, world, plan.yaw))
        gaits.append(gait)
        grounds.append(ground)
        locals_.append(local)
    out = []
    for k, plan in enumerate(plans):
        pose, gait, local = stage1[k], gaits[k], locals_[k]
        l1, l2 = plan.body.arm()
        for side, sign in (("l", 1.0), ("r", -1.0)):
            sh, col = J[f"{side}_shoulder"], J[f"{side}_collar"]
            shoulder = pose.pos[:, sh]
            fwd, lft = forward_axis(plan.yaw), left_axis(plan.yaw)
            idle = (shoulder + sign * 0.05 * lft + (0.06 + gait[f"{side}_swing"])[:, None] * fwd
                    - np.array([0.0, 0.95 * (l1 + l2), 0.0]))
            target = idle
            pole_b = (0.35, -0.4, -1.0)
            if side in plan.reach:
                r = plan.reach[side]
                goal = r.goal(pose, stage1[1 - k])
                target = idle + r.weight[:, None] * (goal - idle)
                pole_b = r.pole
            pole = sign * pole_b[0] * lft + pole_b[1] * np.array([0.0, 1.0, 0.0]) + pole_b[2] * fwd
            sh_local, el_local = _arm_ik(shoulder, pose.world[:, col], target, (l1, l2), pole)
            local[:, sh] = sh_local
            local[:, J[f"{side}_elbow"]] = el_local
        root = np.stack([plan.xz[:, 0], np.full(len(plan.yaw), plan.body.offsets[0, 1]), plan.xz[:, 1]], -1)
        pos, _ = forward_kinematics(plan.body.offsets, local, root)
        pos[..., 1] -= grounds[k][:, None]
        out.append(pos)
    return np.stack(out).astype(np.float32)


# ----------------------------------------------------------------------------- scenarios
@dataclass
class Ctx:
    """Shared inputs of a scenario: time axis (s), duration scale k (1 at 4 s), rng, bodies."""

    t: np.ndarray
    k: float
    rng: np.random.Generator
    bodies: tuple[Body, Body]

    def u(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))

    def const(self, v: float) -> np.ndarray:
        return np.full(len(self.t), float(v))

    def line(self, x0: float, z0: float, x1: float, z1: float, t0: float, t1: float) -> np.ndarray:
        s = minjerk(self.t, t0 * self.k, t1 * self.k)[:, None]
        return np.array([x0, z0]) + s * np.array([x1 - x0, z1 - z0])

    def sway(self, amp: float = 0.01) -> np.ndarray:
        """Slow idle sway of the root (x, z)."""
        f = self.rng.uniform(0.2, 0.5, size=2)
        ph = self.rng.uniform(0, 2 * np.pi, size=2)
        return amp * np.sin(2 * np.pi * f[None] * self.t[:, None] + ph[None])


def _walk_time(dist: float, speed: float) -> float:
    # a min-jerk profile peaks at 1.875x its mean speed; keep the peak near `speed`
    return max(0.6, 1.875 * abs(dist) / speed)


def _facing_pair(c: Ctx, d0: float, d1: float, start_a: float, start_b: float | None,
                 lat: tuple[float, float] = (-0.08, 0.08), deadline: float = 2.5) -> tuple[Plan, Plan, float]:
    """Two people facing each other d0 apart who walk until d1 apart (B stands if start_b is None).

    Start times and ``deadline`` (walking has ended, speeding up if needed) are in units of the
    4 s timeline; returns when they stop, in seconds. ``lat``: range of B's sideways offset
    (negative brings the two right hands in line).
    """
    lat = c.u(*lat)
    va, vb = c.u(0.9, 1.4), c.u(0.9, 1.4)
    share = c.u(0.35, 0.65) if start_b is not None else 1.0
    da, db = (d0 - d1) * share, (d0 - d1) * (1 - share)
    ta0 = start_a * c.k
    ta1 = ta0 + min(_walk_time(da, va), max(deadline * c.k - ta0, 0.6))
    a = Plan(c.bodies[0], c.line(0, 0, 0, da, ta0 / c.k, ta1 / c.k) + c.sway(), c.const(0.0), c.const(c.u(0.0, 0.06)))
    if start_b is None:
        b_xz, tb1 = np.array([lat, d0]) + c.sway(), 0.0
    else:
        tb0 = start_b * c.k
        tb1 = tb0 + min(_walk_time(db, vb), max(deadline * c.k - tb0, 0.6))
        b_xz = c.line(lat, d0, lat, d0 - db, tb0 / c.k, tb1 / c.k) + c.sway()
    b = Plan(c.bodies[1], b_xz, c.const(np.pi), c.const(c.u(0.0, 0.06)))
    return a, b, max(ta1, tb1)


def _standing_shoulder_y(body: Body) -> float:
    """Right-shoulder height of the upright rest pose once grounded (lowest foot joint at 0)."""
    off = body.offsets[:, 1]
    pelvis = off[J["pelvis"]]
    toe = pelvis + off[J["r_hip"]] + off[J["r_knee"]] + off[J["r_ankle"]] + off[J["r_foot"]]
    shoulder = pelvis + sum(off[J[n]] for n in ("spine1", "spine2", "spine3", "r_collar", "r_shoulder"))
    return float(shoulder - min(toe, pelvis + off[J["r_hip"]] + off[J["r_knee"]] + off[J["r_ankle"]]))


def _reach_apart(c: Ctx, height_frac: float, extension: float, lateral: float = 0.2) -> tuple[float, float, float]:
    """(pelvis distance, hand height, person 0's share of the distance) where right hands meet.

    The height starts at ``height_frac`` x the mean body height and is moved, if needed, to
    where both can reach it with the hand at least ~0.6 x ``extension`` x arm length in front
    of the shoulder. ``extension``: hand-to-shoulder distance as a fraction of the arm length
    (< 1: the elbow stays bent). ``lateral``: sideways distance between the right shoulders.
    """
    h_goal = height_frac * float(np.mean([b.height for b in c.bodies]))
    lo, hi = -np.inf, np.inf
    for body in c.bodies:
        span = 0.8 * extension * sum(body.arm())
        sy = _standing_shoulder_y(body)
        lo, hi = max(lo, sy - span), min(hi, sy + span)
    h_goal = float(np.clip(h_goal, lo, hi)) if lo <= hi else float(0.5 * (lo + hi))
    reach = []
    for body in c.bodies:
        v = _standing_shoulder_y(body) - h_goal
        reach2 = (extension * sum(body.arm())) ** 2 - v * v - (lateral / 2) ** 2
        reach.append(math.sqrt(max(reach2, 0.01)))
    d = sum(reach)
    return max(d, 0.45), h_goal, reach[0] / d


def _meet_point(height: float, lateral_frac: float = 0.5) -> Goal:
    """Between the two right shoulders (``lateral_frac`` of the way to the partner's), at ``height`` m."""
    def goal(me: Pose, other: Pose) -> np.ndarray:
        mid = (1 - lateral_frac) * me.pos[:, J["r_shoulder"]] + lateral_frac * other.pos[:, J["r_shoulder"]]
        mid = mid.copy()
        mid[:, 1] = height
        return mid
    return goal


def _approach(c: Ctx) -> tuple[Plan, Plan]:
    a, b, _ = _facing_pair(c, c.u(2.8, 4.0), c.u(0.9, 1.3), c.u(0.0, 0.5), c.u(0.0, 0.6), deadline=3.6)
    return a, b


def _handshake(c: Ctx) -> tuple[Plan, Plan]:
    hf = c.u(0.58, 0.64)
    apart, h_meet, share = _reach_apart(c, hf, c.u(0.8, 0.9))
    a, b, stop = _facing_pair(c, c.u(2.2, 3.0), apart, c.u(0.0, 0.3), c.u(0.0, 0.3), lat=(-0.2, -0.12), deadline=2.4)
    t0 = stop - c.u(0.3, 0.5)
    hold = c.u(0.8, 1.2)
    w = pulse(c.t, t0, t0 + 0.5, t0 + 0.5 + hold, t0 + 1.0 + hold)
    freq, ph = c.u(1.8, 2.6), c.u(0, np.pi)

    pump = 0.03 * np.sin(2 * np.pi * freq * c.t + ph) * pulse(c.t, t0 + 0.4, t0 + 0.6, t0 + 0.4 + hold, t0 + 0.6 + hold)

    def shake(frac: float) -> Goal:
        def goal(me: Pose, other: Pose) -> np.ndarray:
            g = _meet_point(h_meet, frac)(me, other)
            g[:, 1] += pump
            return g
        return goal

    a.reach["r"] = Reach(w, shake(share))
    b.reach["r"] = Reach(w, shake(1.0 - share))
    return a, b


def _high_five(c: Ctx) -> tuple[Plan, Plan]:
    hf = c.u(0.95, 1.02)
    apart, h_meet, share = _reach_apart(c, hf, c.u(0.82, 0.9))
    a, b, stop = _facing_pair(c, c.u(2.2, 3.0), apart, c.u(0.0, 0.3), c.u(0.0, 0.3), lat=(-0.2, -0.12), deadline=2.8)
    t0 = stop - c.u(0.0, 0.3)
    up = c.u(0.3, 0.45)
    w = pulse(c.t, t0, t0 + up, t0 + up + 0.12, t0 + up + 0.6)
    a.reach["r"] = Reach(w, _meet_point(h_meet, share), pole=(1.0, -0.5, -0.3))
    b.reach["r"] = Reach(w, _meet_point(h_meet, 1.0 - share), pole=(1.0, -0.5, -0.3))
    return a, b


def _hug(c: Ctx) -> tuple[Plan, Plan]:
    a, b, stop = _facing_pair(c, c.u(1.8, 2.6), c.u(0.38, 0.48), c.u(0.0, 0.3), c.u(0.0, 0.3), deadline=2.2)
    t0 = stop - c.u(0.6, 0.9)
    hold = c.u(1.0, 1.6)
    w = pulse(c.t, t0, t0 + 0.7, t0 + 0.7 + hold, t0 + 1.4 + hold)
    for p in (a, b):
        p.lean = p.lean + c.u(0.15, 0.3) * w

    def around(joint: str, side: float) -> Goal:
        def goal(me: Pose, other: Pose) -> np.ndarray:
            return other.point(joint, forward=-0.13, left=side * 0.11)
        return goal

    # my right hand goes to the partner's left side (facing each other) and vice versa
    for p in (a, b):
        p.reach["r"] = Reach(w, around("spine3", 1.0), pole=(1.0, 0.0, -0.3))
        p.reach["l"] = Reach(w, around("spine2", -1.0), pole=(1.0, -0.2, -0.3))
    return a, b


def _wave(c: Ctx) -> tuple[Plan, Plan]:
    d = c.u(2.5, 4.0)
    a = Plan(c.bodies[0], np.zeros((len(c.t), 2)) + c.sway(), c.const(0.0), c.const(0.02))
    turn0 = c.u(0.6, 1.4)
    away = c.u(0.8, 1.8) * (1 if c.rng.random() < 0.5 else -1)
    yaw_b = np.pi + away * (1.0 - minjerk(c.t, turn0 * c.k, (turn0 + 0.8) * c.k))
    b = Plan(c.bodies[1], np.array([c.u(-0.5, 0.5), d]) + c.sway(), yaw_b, c.const(0.02))
    t0, t1 = c.u(0.2, 0.6), c.u(2.4, 3.0)
    freq = c.u(1.8, 2.6)

    def waving(me: Pose, other: Pose) -> np.ndarray:
        osc = 0.10 * np.sin(2 * np.pi * freq * c.t)[:, None] * left_axis(me.yaw)
        return me.point("r_shoulder", forward=0.12, left=-0.2, up=0.32) + osc

    a.reach["r"] = Reach(pulse(c.t, t0 * c.k, (t0 + 0.5) * c.k, t1 * c.k, (t1 + 0.5) * c.k), waving, pole=(1.0, -0.6, -0.3))
    if c.rng.random() < 0.6:  # the other waves back once they have turned
        s0 = turn0 + 0.9
        b.reach["r"] = Reach(pulse(c.t, s0 * c.k, (s0 + 0.5) * c.k, (s0 + 1.3) * c.k, (s0 + 1.8) * c.k), waving,
                             pole=(1.0, -0.6, -0.3))
    return a, b


def _handover(c: Ctx) -> tuple[Plan, Plan]:
    hf = c.u(0.55, 0.62)
    apart, h_meet, share = _reach_apart(c, hf, c.u(0.75, 0.88))
    a, b, stop = _facing_pair(c, c.u(1.5, 2.2), apart, c.u(0.0, 0.3), c.u(0.0, 0.5), lat=(-0.2, -0.12), deadline=2.4)
    t0 = stop - c.u(0.4, 0.7)
    lag = c.u(0.3, 0.6)
    a.reach["r"] = Reach(pulse(c.t, t0, t0 + 0.7, t0 + 0.7 + lag + 0.4, t0 + 1.5 + lag + 0.4), _meet_point(h_meet, share))
    b.reach["r"] = Reach(pulse(c.t, t0 + lag, t0 + lag + 0.7, t0 + 0.9 + lag + 0.4, t0 + 1.6 + lag + 0.4),
                         _meet_point(h_meet, 1.0 - share))
    return a, b


def _stagger(c: Ctx, victim: Plan, t_hit: float, dist: float, lean: float) -> None:
    """Displace the victim backwards from t_hit with a lean back and recovery."""
    back = -forward_axis(victim.yaw[:1])[0, [0, 2]]
    victim.xz = victim.xz + minjerk(c.t, t_hit, t_hit + 0.7)[:, None] * dist * back
    victim.lean = victim.lean - lean * pulse(c.t, t_hit, t_hit + 0.25, t_hit + 0.5, t_hit + 1.2)


def _push(c: Ctx) -> tuple[Plan, Plan]:
    d0 = c.u(1.4, 1.9)
    a, b, stop = _facing_pair(c, d0, c.u(0.55, 0.7), c.u(0.0, 0.4), None)
    t_hit = stop - c.u(0.0, 0.15)
    _stagger(c, b, t_hit + 0.1, c.u(0.4, 0.7), c.u(0.2, 0.35))
    w = pulse(c.t, t_hit - 0.45, t_hit + 0.1, t_hit + 0.3, t_hit + 0.9)
    a.lean = a.lean + c.u(0.15, 0.3) * w
    for side, s in (("l", 1.0), ("r", -1.0)):
        a.reach[side] = Reach(w, lambda me, other, s=s: other.point("spine3", forward=0.12, left=-s * 0.12),
                              pole=(1.0, -1.0, -0.3))
    guard = pulse(c.t, t_hit + 0.1, t_hit + 0.4, t_hit + 0.7, t_hit + 1.3)
    b.reach["l"] = Reach(guard * 0.4, lambda me, other: me.point("l_shoulder", forward=0.35, up=-0.15))
    b.reach["r"] = Reach(guard * 0.4, lambda me, other: me.point("r_shoulder", forward=0.35, up=-0.15))
    return a, b


def _punch(c: Ctx) -> tuple[Plan, Plan]:
    d0 = c.u(1.5, 2.0)
    a, b, stop = _facing_pair(c, d0, c.u(0.58, 0.7), c.u(0.0, 0.4), None)
    t_hit = stop + c.u(0.0, 0.2)
    out = c.u(0.18, 0.28)
    w = pulse(c.t, t_hit - out, t_hit, t_hit + 0.05, t_hit + 0.45)
    aim = "neck" if c.rng.random() < 0.6 else "spine3"
    a.reach["r"] = Reach(w, lambda me, other: other.point(aim, forward=0.08),
                         pole=(1.0, -0.3, -0.2))
    a.reach["l"] = Reach(pulse(c.t, t_hit - 0.8, t_hit - 0.4, t_hit + 0.3, t_hit + 0.8) * 0.5,
                         lambda me, other: me.point("l_shoulder", forward=0.3, up=0.05))
    a.lean = a.lean + 0.15 * w
    _stagger(c, b, t_hit + 0.03, c.u(0.15, 0.35), c.u(0.15, 0.3))
    return a, b


def _kick(c: Ctx) -> tuple[Plan, Plan]:
    d0 = c.u(1.6, 2.1)
    a, b, stop = _facing_pair(c, d0, c.u(0.85, 1.0), c.u(0.0, 0.4), None)
    t0 = stop + c.u(0.0, 0.2)
    up = c.u(0.25, 0.35)
    chamber = pulse(c.t, t0, t0 + up, t0 + up + 0.1, t0 + 2 * up + 0.4)
    snap = pulse(c.t, t0 + 0.6 * up, t0 + up + 0.05, t0 + up + 0.1, t0 + up + 0.35)
    a.hip_extra["r"] = c.u(1.0, 1.35) * chamber
    a.knee_extra["r"] = 1.3 * chamber - 1.1 * snap
    a.lean = a.lean - 0.15 * chamber
    _stagger(c, b, t0 + up, c.u(0.2, 0.4), c.u(-0.3, -0.15))  # doubles over (leans forward)
    return a, b


def _walk_together(c: Ctx) -> tuple[Plan, Plan]:
    v = c.u(0.9, 1.3)
    turn = c.u(0.3, 1.0) * (1 if c.rng.random() < 0.5 else -1)
    t1 = c.u(0.8, 1.6) * c.k
    head = turn * minjerk(c.t, t1, t1 + c.u(1.2, 2.0) * c.k)
    start_ramp = minjerk(c.t, 0.0, 0.5 * c.k) if c.rng.random() < 0.5 else np.ones(len(c.t))
    dt = np.diff(c.t, prepend=c.t[0])
    step = v * start_ramp * dt
    centre = np.cumsum(np.stack([np.sin(head) * step, np.cos(head) * step], -1), axis=0)
    lat = c.u(0.55, 0.85) / 2
    side = np.stack([np.cos(head), -np.sin(head)], -1)
    a = Plan(c.bodies[0], centre + lat * side, head.copy(), c.const(0.03))
    b = Plan(c.bodies[1], centre - lat * side, head.copy(), c.const(0.03))
    a.look_at_partner = b.look_at_partner = False
    return a, b


def _depart(c: Ctx) -> tuple[Plan, Plan]:
    d0 = c.u(0.9, 1.3)
    plans = []
    for k, (z, yaw) in enumerate(((0.0, 0.0), (d0, np.pi))):
        t_turn = c.u(0.2, 0.9)
        dirn = 1 if c.rng.random() < 0.5 else -1
        y = yaw + dirn * np.pi * minjerk(c.t, t_turn * c.k, (t_turn + 0.7) * c.k)
        dist = c.u(1.2, 2.2)
        away = -1.0 if k == 0 else 1.0
        t_walk = t_turn + 0.45
        xz = c.line(0.0, z, c.u(-0.3, 0.3), z + away * dist, t_walk, t_walk + _walk_time(dist, c.u(1.0, 1.4)) / c.k)
        p = Plan(c.bodies[k], xz + c.sway(), y, c.const(0.03))
        p.look_at_partner = False
        plans.append(p)
    return plans[0], plans[1]


_BUILDERS: dict[str, Callable[[Ctx], tuple[Plan, Plan]]] = {
    "approach": _approach, "handshake": _handshake, "high_five": _high_five, "hug": _hug, "wave": _wave,
    "handover": _handover, "push": _push, "punch": _punch, "kick": _kick, "walk_together": _walk_together,
    "depart": _depart,
}
assert set(_BUILDERS) == set(SCENARIOS)


# ----------------------------------------------------------------------------- public API
def make_sequence(scenario: str, rng: np.random.Generator, fps: float = 30.0, duration: float = 4.0,
                  name: str | None = None, place: bool = True) -> InteractionSequence:
    """One procedural interaction. ``place`` puts the pair at a random spot and heading."""
    if scenario not in _BUILDERS:
        raise ValueError(f"unknown synthetic scenario {scenario!r}; known: {sorted(_BUILDERS)}")
    T = max(2, int(round(duration * fps)))
    t = np.arange(T) / fps
    bodies = (Body.sample(rng), Body.sample(rng))
    ctx = Ctx(t=t, k=duration / 4.0, rng=rng, bodies=bodies)
    plans = _BUILDERS[scenario](ctx)
    joints = realise(plans, fps, rng).astype(np.float64)
    if place:
        tf = rotation_y(float(rng.uniform(-np.pi, np.pi)))
        joints = joints @ tf.T + np.array([rng.uniform(-2, 2), 0.0, rng.uniform(-2, 2)])
    return InteractionSequence(
        name=name or f"synthetic/{scenario}", joints=joints.astype(np.float32),
        valid=np.ones(joints.shape[:3], dtype=bool), fps=float(fps), text=SCENARIOS[scenario], label=scenario,
        source="synthetic",
        meta={"scenario": scenario, "heights_m": [b.height for b in bodies]},
    )


def generate(n: int = 200, seed: int = 0, fps: float = 30.0, duration: float = 4.0,
             scenarios: list[str] | None = None, canonical: bool = False) -> list[InteractionSequence]:
    """``n`` sequences cycling through ``scenarios`` (all by default), deterministic by ``seed``."""
    names = list(scenarios) if scenarios else list(SCENARIOS)
    unknown = [s for s in names if s not in SCENARIOS]
    if unknown:
        raise ValueError(f"unknown synthetic scenario(s) {unknown}; known: {sorted(SCENARIOS)}")
    if n < 0 or fps <= 0 or duration <= 0:
        raise ValueError(f"need n >= 0, fps > 0, duration > 0 (got n={n}, fps={fps}, duration={duration})")
    out = []
    for i in range(n):
        scenario = names[i % len(names)]
        rng = np.random.default_rng([seed, i])
        seq = make_sequence(scenario, rng, fps, duration, name=f"synthetic/s{seed}/{i:05d}_{scenario}")
        seq.meta["seed"], seq.meta["index"] = seed, i
        out.append(canonicalize(seq) if canonical else seq)
    return out


def from_spec(target: str, params: Params) -> list[InteractionSequence]:
    """``synthetic[?n=200&seed=0&fps=30&duration=4&scenarios=hug,wave&canonical=0]``."""
    if target:
        raise SpecError(params.spec, f"synthetic takes no target (got {target!r}); use synthetic?n=...")
    n = params.get_int("n", 200, minimum=1)
    seed = params.get_int("seed", 0, minimum=0)
    fps = params.get_float("fps", 30.0, positive=True)
    duration = params.get_float("duration", 4.0, positive=True)
    scenarios = params.get_list("scenarios")
    canonical = params.get_bool("canonical", False)
    params.finish()
    if scenarios:
        unknown = [s for s in scenarios if s not in SCENARIOS]
        if unknown:
            raise SpecError(params.spec, f"scenarios: unknown {unknown}; known: {sorted(SCENARIOS)}")
    if duration * fps < 2:
        raise SpecError(params.spec, f"duration={duration} at fps={fps} gives fewer than 2 frames")
    return generate(n, seed, fps, duration, scenarios, canonical)
