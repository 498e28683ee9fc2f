"""Runtime retargeting: world-frame human poses → robot joint positions inside the limits.

Two runtimes give the same joint angles (to :data:`RUNTIME_TOLERANCE_RAD`): ``torch`` (the
reference: the model's own modules) and ``onnxruntime`` (the services' choice, ~2.3x faster for
a 45-frame horizon on one CPU thread, bench/retarget_bench.py). There the rot6d features are
computed in numpy (:func:`rot6d_features`; most of the torch path's time is the per-op cost of
many small tensors) and the two MLPs with their normalisation run as one ONNX Runtime graph.
After the network, :data:`DEFAULT_POLISH_ITERS` Levenberg–Marquardt steps on the IK objective
(:mod:`echo_model.retarget.polish`, numpy, the same on both runtimes) bring the arms from
~2–6× the per-pose IK error to below it (docs/robots.md "Polish").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from echo_model.retarget import checkpoint as ckpt
from echo_model.retarget.model import SharedSpace
from echo_model.retarget.polish import Polisher
from echo_model.retarget.rotations import _LEVELS, BONE_PARENT, REST_DIRECTIONS, rot6d_to_pose
from echo_model.retarget.semantics import canonical_joints, human_segment_directions, to_body_frame
from echo_model.robots.registry import get_robot
from echo_model.robots.urdf import RobotModel
from protocol.layouts import INTERGEN22_BONES

log = logging.getLogger("echo_model.retarget.retargeter")

RUNTIMES = ("torch", "onnxruntime")
RUNTIME_TOLERANCE_RAD = 1e-5  # onnxruntime vs torch, per joint angle (rad, or m for prismatic joints)
# Levenberg–Marquardt steps toward the six-segment IK objective after the network
# (echo_model.retarget.polish); chosen on SBU val, docs/robots.md "Polish".
DEFAULT_POLISH_ITERS = 1


@dataclass
class RetargetResult:
    positions: np.ndarray  # (N, J) float32, rad / m, inside [lower, upper]
    clamped: int  # how many network outputs were moved onto a limit (before any polish)


def _inside_float32(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float32 bounds rounded *inwards*, so clamped float32 outputs satisfy the float64 URDF limits."""
    lo = np.asarray(lower, np.float64).astype(np.float32)
    hi = np.asarray(upper, np.float64).astype(np.float32)
    lo = np.where(lo < lower, np.nextafter(lo, np.float32(np.inf)), lo).astype(np.float32)
    hi = np.where(hi > upper, np.nextafter(hi, np.float32(-np.inf)), hi).astype(np.float32)
    return lo, hi


# ---------------------------------------------------------------------- numpy rot6d features
# Layout: components first, batch last ((3, bones, N) vectors, (3, 3, bones, N) matrices), so a
# 3x3 product is one einsum over contiguous rows instead of one tiny matmul per matrix (einsum: no
# (3, 3, 3, ...) temporary, same summation order as the broadcast-and-sum it replaces).
_BONE_FROM = np.array([p for p, _ in INTERGEN22_BONES])
_BONE_TO = np.array([c for _, c in INTERGEN22_BONES])
_EPS = 1e-8
_LEVI = np.zeros((3, 3, 3))  # [v]x[i, j] = sum_k _LEVI[i, j, k] v_k
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _LEVI[_i, _j, _k], _LEVI[_j, _i, _k] = -1.0, 1.0
_EYE = np.eye(3)[:, :, None, None]


def _half_turns(rest: np.ndarray) -> np.ndarray:
    """(k, 3, 3) half turns about an axis perpendicular to each rest direction (as
    :func:`echo_model.retarget.rotations.minimal_rotation` for opposite vectors)."""
    ax = np.cross(rest, [1.0, 0.0, 0.0])
    ax = np.where(np.linalg.norm(ax, axis=-1, keepdims=True) < 1e-3, np.cross(rest, [0.0, 1.0, 0.0]), ax)
    ax = ax / np.maximum(np.linalg.norm(ax, axis=-1, keepdims=True), _EPS)
    return 2.0 * ax[:, :, None] * ax[:, None, :] - np.eye(3)


@dataclass(frozen=True)
class _Level:
    """The bones of one tree depth and their constants, in the batch-last layout."""

    bones: np.ndarray  # (k,)
    parents: np.ndarray | None  # (k,) parent bones; None at the root
    rest: np.ndarray  # (3, k, 1)
    rest_cross: np.ndarray  # (3, 3, k, 1): [rest]x
    half: np.ndarray  # (3, 3, k, 1)
    bone_list: tuple[int, ...]
    leaves: bool  # no bone of the level is a parent: its global rotations are never read

    @classmethod
    def of(cls, level: tuple[int, ...]) -> "_Level":
        r = REST_DIRECTIONS[list(level)]
        parents = None if BONE_PARENT[level[0]] < 0 else np.array([BONE_PARENT[b] for b in level])
        return cls(np.array(level), parents, r.T[:, :, None].copy(),
                   np.einsum("ijm,mk->ijk", _LEVI, r.T)[..., None].copy(),
                   _half_turns(r).transpose(1, 2, 0)[..., None].copy(), tuple(level),
                   not set(level) & {int(p) for p in BONE_PARENT})


_LEVEL_CONSTS = tuple(_Level.of(level) for level in _LEVELS)


def _minimal_rotations(level: _Level, b: np.ndarray) -> np.ndarray:
    """(3, 3, k, N) rotations taking the level's rest directions onto the unit vectors b (3, k, N)."""
    c = np.einsum("ikn,ik->kn", b, level.rest[..., 0])
    v = np.einsum("ijk,jkn->ikn", level.rest_cross[..., 0], b)  # rest x b
    vx = np.einsum("ijm,mkn->ijkn", _LEVI, v)
    r = np.einsum("imkn,mjkn->ijkn", vx, vx)
    r *= 1.0 / np.maximum(1.0 + c, 1e-6)
    r += vx
    r += _EYE
    opposite = c < -1.0 + 1e-6
    return np.where(opposite, level.half, r) if opposite.any() else r


def rot6d_features(local: np.ndarray) -> np.ndarray:
    """(N, 22, 3) body-frame poses → (N, 126) float32: the numpy twin of
    :func:`echo_model.retarget.rotations.pose_to_rot6d` (float64 inside, same rules for
    zero-length and opposite bones)."""
    local = np.asarray(local, np.float32)
    n_poses = local.shape[0]
    vec = (local[:, _BONE_TO] - local[:, _BONE_FROM]).astype(np.float64).transpose(2, 1, 0)  # (3, 21, N)
    norm = np.sqrt((vec * vec).sum(0))
    unit = vec / np.maximum(norm, _EPS)
    short = norm <= 1e-6
    short_bones = set(np.flatnonzero(short.any(1)).tolist())  # SBU: the zero-length foot bones
    glob = np.empty((3, 3, len(_BONE_TO), n_poses))
    loc = np.empty_like(glob)
    for level in _LEVEL_CONSTS:
        d = unit[:, level.bones]
        level_short = short[level.bones] if short_bones.intersection(level.bone_list) else None
        if level.parents is None:
            if level_short is not None:
                d = np.where(level_short, level.rest, d)
            r = _minimal_rotations(level, d)
            glob[:, :, level.bones] = r
        else:
            parent = glob[:, :, level.parents]
            if level_short is not None:
                d = np.where(level_short, np.einsum("ijkn,jk->ikn", parent, level.rest[..., 0]), d)
            r = _minimal_rotations(level, np.einsum("ijkn,ikn->jkn", parent, d))  # d in the parent's frame
            if not level.leaves:
                glob[:, :, level.bones] = np.einsum("imkn,mjkn->ijkn", parent, r)
        loc[:, :, level.bones] = r
    return loc[:, :2].astype(np.float32).transpose(3, 2, 1, 0).reshape(n_poses, 6 * len(_BONE_TO))


class _RobotHead(torch.nn.Module):
    """Human features → standardised → human encoder → one robot's decoder → joint angles (unclamped)."""

    def __init__(self, model: SharedSpace, robot: str) -> None:
        super().__init__()
        self.model, self.robot = model, robot

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.model.decode_robot(self.robot, self.model.encode_human_features(feats))


class OnnxRuntimeHead:
    """:class:`_RobotHead` as one ONNX Runtime graph (batch dynamic), on one thread by default."""

    def __init__(self, model: SharedSpace, robot: str, threads: int = 1) -> None:
        from echo_model.onnx import Graph

        self.graph = Graph(_RobotHead(model, robot), (torch.zeros(2, model.config.human_dim),), ["feats"], ["q"],
                           {"feats": 0, "q": 0}, threads)

    def __call__(self, feats: np.ndarray) -> np.ndarray:
        return self.graph.run({"feats": feats})[0]


class Retargeter:
    """Human encoder + one robot's decoder of a trained shared space, plus limit clamping.

    ``runtime="onnxruntime"`` (CPU only) runs :meth:`retarget`/:meth:`retarget_local` through
    numpy features and :class:`OnnxRuntimeHead` after checking it against torch (within
    :data:`RUNTIME_TOLERANCE_RAD`, else it stays on torch with a warning); the latent-level
    methods (HRI) always use torch.

    ``polish`` Levenberg–Marquardt steps (:class:`echo_model.retarget.polish.Polisher`, numpy)
    then move the clamped network output toward the per-pose IK objective, inside the limits;
    0 returns the network's output unchanged. The latent-level methods are never polished.
    """

    def __init__(self, model: SharedSpace, robot: RobotModel, device: str = "cpu", meta: dict | None = None,
                 runtime: str = "torch", polish: int = DEFAULT_POLISH_ITERS) -> None:
        if polish < 0:
            raise ValueError(f"retargeter: polish must be >= 0 iterations, got {polish}")
        if runtime not in RUNTIMES:
            raise ValueError(f"retargeter: runtime {runtime!r} is not one of {list(RUNTIMES)}")
        if runtime != "torch" and device != "cpu":
            raise ValueError(f"retargeter: runtime {runtime!r} runs on cpu, not {device!r}")
        self.model = model.to(device).eval()
        self.robot = robot
        self.device = torch.device(device)
        self.meta = meta or {}
        lo, hi = _inside_float32(robot.lower, robot.upper)
        self._lower = torch.as_tensor(lo, device=self.device)
        self._upper = torch.as_tensor(hi, device=self.device)
        self._lower_np, self._upper_np = lo, hi
        self.runtime = "torch"
        self._head: OnnxRuntimeHead | None = None
        self.polish_iters = int(polish)
        self._polisher = self._make_polisher(lo, hi) if polish else None
        if runtime == "onnxruntime":
            self._use_onnxruntime()

    def _make_polisher(self, lo: np.ndarray, hi: np.ndarray) -> Polisher | None:
        """The polish for this robot, or None (with a warning) where its URDF paths are unsupported."""
        try:
            return Polisher(self.robot, lo, hi)
        except ValueError as exc:
            log.warning("robot %s: no polish (%s); retargeting with the network alone", self.robot.name, exc)
            self.polish_iters = 0
            return None

    def _use_onnxruntime(self) -> None:
        """Export, check against torch on poses the shared space itself decodes, switch if they agree."""
        head = OnnxRuntimeHead(self.model, self.robot.name, torch.get_num_threads())
        local = canonical_joints(self.check_poses())
        want = self._network(local).positions
        self._head, self.runtime = head, "onnxruntime"
        err = float(np.abs(self._network(local).positions - want).max())
        if not err <= RUNTIME_TOLERANCE_RAD:
            self._head, self.runtime = None, "torch"
            log.warning("robot %s: onnxruntime joint angles differ from torch by %.2e (> %.0e): keeping torch",
                        self.robot.name, err, RUNTIME_TOLERANCE_RAD)
            return
        log.info("robot %s: runtime onnxruntime (matches torch within %.1e, max %.1e)", self.robot.name,
                 RUNTIME_TOLERANCE_RAD, err)

    def check_poses(self, n: int = 64, seed: int = 0) -> np.ndarray:
        """(n, 22, 3) body-frame poses for comparing runtimes: the human decoder's poses of random
        latents (in the space's own range), one with every bone opposite its rest direction."""
        g = torch.Generator().manual_seed(seed)
        with torch.inference_mode():
            z = torch.randn(n - 1, self.model.config.latent_dim, generator=g).to(self.device)
            poses = self.model.decode_human(z).cpu().numpy()
            half = _half_turns(REST_DIRECTIONS)
            flip = np.concatenate([half[..., 0], half[..., 1]], -1)  # rot6d: the first two columns
            opposite = rot6d_to_pose(torch.as_tensor(flip.reshape(1, -1)), self.model.bone_lengths.cpu()).numpy()
        return np.concatenate([poses, opposite]).astype(np.float32)

    @classmethod
    def load(cls, checkpoint: str | Path | None = None, robot: str = "tiago_dual",
             robot_path=None, device: str = "cpu", runtime: str = "torch",
             polish: int = DEFAULT_POLISH_ITERS) -> "Retargeter":
        """Load ``checkpoint`` (None → shipped default) for ``robot`` (URDF via ``robot_path``/search path)."""
        model, robots, meta = ckpt.load(checkpoint, device)
        rm = get_robot(robot, robot_path)
        where = ckpt.DEFAULT_CHECKPOINT if checkpoint in (None, "", "default") else checkpoint
        if rm.name not in robots or rm.name not in model.config.robots:
            raise ckpt.CheckpointError(f"retarget checkpoint {where}: has no robot {rm.name!r}; it covers {sorted(robots)}")
        trained = robots[rm.name]
        if tuple(trained["joint_names"]) != rm.joint_names:
            raise ckpt.CheckpointError(
                f"retarget checkpoint {where}: robot {rm.name} was trained on joints {trained['joint_names']}, "
                f"the loaded config has {list(rm.joint_names)}")
        if not (np.allclose(trained["lower"], rm.lower, atol=1e-6) and np.allclose(trained["upper"], rm.upper, atol=1e-6)):
            log.warning("robot %s: URDF %s limits differ from the checkpoint's; clamping uses the URDF", rm.name, rm.urdf_path)
        return cls(model, rm, device, meta, runtime, polish)

    # ------------------------------------------------------------------ contract
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.robot.joint_names

    @property
    def lower(self) -> np.ndarray:
        return self.robot.lower

    @property
    def upper(self) -> np.ndarray:
        return self.robot.upper

    def retarget(self, poses: np.ndarray) -> RetargetResult:
        """(N, 22, 3) world intergen22 poses (Y up) → RetargetResult((N, J), clamped count)."""
        poses = np.asarray(poses, dtype=np.float32)
        if poses.ndim == 2:
            raise ValueError(f"poses must be (N, 22, 3); got {poses.shape} (add a batch axis for one pose)")
        if not np.isfinite(poses).all():
            raise ValueError("poses contain NaN/inf; fill or drop invalid joints before retargeting")
        return self.retarget_local(to_body_frame(canonical_joints(poses)))

    def retarget_local(self, local: np.ndarray) -> RetargetResult:
        """As :meth:`retarget` for poses already in the body frame (derived joints are rebuilt
        from the measured ones first, :func:`canonical_joints`)."""
        local = canonical_joints(np.asarray(local, dtype=np.float32))
        return self._polish(self._network(local), local)

    def polish_toward(self, q: np.ndarray, poses: np.ndarray) -> RetargetResult:
        """(N, J) joint angles from a robot decoder (e.g. the shared forecast's) → clamped, then
        polished toward the segment directions of (N, 22, 3) world poses: the poses they stand for."""
        return self._polish(self.clamp(q), canonical_joints(to_body_frame(canonical_joints(poses))))

    def _polish(self, res: RetargetResult, local: np.ndarray) -> RetargetResult:
        """The polish of clamped network angles toward canonical body-frame poses (none without a polisher)."""
        if self._polisher is None or not len(local):
            return res
        q = self._polisher.polish(res.positions, human_segment_directions(local), self.polish_iters).positions
        return RetargetResult(q, res.clamped)

    def retarget_network(self, local: np.ndarray) -> RetargetResult:
        """As :meth:`retarget_local` without the polish: what the network alone gives."""
        return self._network(canonical_joints(np.asarray(local, dtype=np.float32)))

    def _network(self, local: np.ndarray) -> RetargetResult:
        """Canonical body-frame poses → the network's joint angles, clamped (no polish)."""
        if self._head is not None:
            return self._clamp_np(self._head(self._features(local)))
        with torch.inference_mode():
            z = self.model.encode_human(torch.as_tensor(local, dtype=torch.float32, device=self.device))
            q, n = self._clamp(self.model.decode_robot(self.robot.name, z))
        return RetargetResult(q.cpu().numpy(), n)

    def _features(self, local: np.ndarray) -> np.ndarray:
        """numpy :meth:`SharedSpace.human_features`."""
        if self.model.config.human_input == "rot6d":
            return rot6d_features(local)
        return local.reshape(local.shape[0], local.shape[1] * local.shape[2])

    def _clamp_np(self, q: np.ndarray) -> RetargetResult:
        out = np.minimum(np.maximum(q, self._lower_np), self._upper_np)
        return RetargetResult(out, int(np.count_nonzero(out != q)))

    def clamp(self, q: np.ndarray) -> RetargetResult:
        """(N, J) joint angles (e.g. a robot decoder's forecast) → clamped into the URDF limits."""
        out, n = self._clamp(torch.as_tensor(np.asarray(q, np.float32), device=self.device))
        return RetargetResult(out.cpu().numpy(), n)

    # ------------------------------------------------------------------ latent access (HRI)
    def _clamp(self, q: torch.Tensor) -> tuple[torch.Tensor, int]:
        out = torch.minimum(torch.maximum(q, self._lower), self._upper)
        return out, int((out != q).sum())

    def encode_human(self, local: np.ndarray) -> torch.Tensor:
        local = canonical_joints(np.asarray(local, dtype=np.float32))
        with torch.inference_mode():
            return self.model.encode_human(torch.as_tensor(local, dtype=torch.float32, device=self.device))

    def decode_robot(self, z: torch.Tensor) -> RetargetResult:
        with torch.inference_mode():
            q, n = self._clamp(self.model.decode_robot(self.robot.name, z))
        return RetargetResult(q.cpu().numpy(), n)

    def robot_to_human(self, q: np.ndarray) -> np.ndarray:
        """(N, J) robot joint positions → (N, 22, 3) body-frame pseudo-human poses (robot enc → human dec)."""
        q = np.asarray(q, dtype=np.float32)
        if q.ndim != 2 or q.shape[1] != self.robot.num_joints:
            raise ValueError(f"robot {self.robot.name}: joint states must be (N, {self.robot.num_joints}), got {q.shape}")
        with torch.inference_mode():
            z = self.model.encode_robot(self.robot.name, torch.as_tensor(q, device=self.device))
            return self.model.decode_human(z).cpu().numpy()

    def autoencode_robot(self, q: np.ndarray) -> np.ndarray:
        """(N, J) → robot enc → robot dec (unclamped), for the joint-MSE metric."""
        with torch.inference_mode():
            z = self.model.encode_robot(self.robot.name, torch.as_tensor(np.asarray(q, np.float32), device=self.device))
            return self.model.decode_robot(self.robot.name, z).cpu().numpy()
