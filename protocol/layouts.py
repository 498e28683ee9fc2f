"""Skeleton layouts and their maps into the canonical ``intergen22`` layout.

``intergen22`` is the SMPL joint order used by InterGen, in metres, Y up, right-handed.
Every other layout maps into it with a fixed linear map (a 22 x N weight matrix): a target
joint is either a copy of one source joint (*measured*) or a weighted mix of several
(*derived*, e.g. the pelvis as the mean of both hips). Derived joints are filled so that the
model always sees a full skeleton, but their validity is False: metrics never score them and
nothing downstream can mistake them for measurements.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from protocol.errors import ProtocolError

INTERGEN22_JOINTS: tuple[str, ...] = (
    "pelvis", "l_hip", "r_hip", "spine1", "l_knee", "r_knee", "spine2", "l_ankle", "r_ankle",
    "spine3", "l_foot", "r_foot", "neck", "l_collar", "r_collar", "head", "l_shoulder",
    "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist",
)
INTERGEN22_CHAINS: tuple[tuple[int, ...], ...] = (
    (0, 2, 5, 8, 11), (0, 1, 4, 7, 10), (0, 3, 6, 9, 12, 15), (9, 14, 17, 19, 21), (9, 13, 16, 18, 20),
)
# (parent, child) pairs of the 21 bones, in chain order.
INTERGEN22_BONES: tuple[tuple[int, int], ...] = tuple(
    (chain[i], chain[i + 1]) for chain in INTERGEN22_CHAINS for i in range(len(chain) - 1)
)
J = {name: i for i, name in enumerate(INTERGEN22_JOINTS)}

SBU15_JOINTS: tuple[str, ...] = (
    "head", "neck", "torso", "l_shoulder", "l_elbow", "l_hand", "r_shoulder", "r_elbow", "r_hand",
    "l_hip", "l_knee", "l_foot", "r_hip", "r_knee", "r_foot",
)

MEDIAPIPE33_JOINTS: tuple[str, ...] = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip",
    "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel",
    "right_heel", "left_foot_index", "right_foot_index",
)

# A source term: (source joint name, weight). One term with weight 1 = measured copy.
Terms = tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class Layout:
    """A named joint order plus how each intergen22 joint is obtained from it."""

    name: str
    joints: tuple[str, ...]
    to_intergen22: dict[str, Terms]
    description: str = ""
    # Copies that are not what the target joint means (Kinect has no toe: its foot is the ankle).
    approximations: frozenset[str] = frozenset()
    weights: np.ndarray = field(init=False, repr=False, compare=False)  # (22, N)
    measured: np.ndarray = field(init=False, repr=False, compare=False)  # (22,) bool

    def __post_init__(self) -> None:
        index = {n: i for i, n in enumerate(self.joints)}
        w = np.zeros((len(INTERGEN22_JOINTS), len(self.joints)), dtype=np.float64)
        measured = np.zeros(len(INTERGEN22_JOINTS), dtype=bool)
        for target, terms in self.to_intergen22.items():
            for src, weight in terms:
                w[J[target], index[src]] += weight
            measured[J[target]] = len(terms) == 1 and terms[0][1] == 1.0 and target not in self.approximations
        missing = [INTERGEN22_JOINTS[i] for i in range(len(INTERGEN22_JOINTS)) if not w[i].any()]
        if missing:
            raise ValueError(f"layout {self.name}: no rule for {missing}")
        if not np.allclose(w.sum(axis=1), 1.0):
            raise ValueError(f"layout {self.name}: weights of a joint must sum to 1")
        object.__setattr__(self, "weights", w.astype(np.float32))
        object.__setattr__(self, "measured", measured)

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    def convert(self, joints: np.ndarray, valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Map (..., N, 3) joints and optional (..., N) validity into intergen22.

        Returns (..., 22, 3) float32 positions and (..., 22) validity: a joint is valid only if
        it is measured (a copy) and its source joint is valid.
        """
        joints = np.asarray(joints, dtype=np.float32)
        if joints.shape[-2:] != (self.num_joints, 3):
            raise ProtocolError("joints", f"layout {self.name} expects (..., {self.num_joints}, 3), got {joints.shape}")
        out = np.einsum("kn,...nc->...kc", self.weights, joints).astype(np.float32)
        src_valid = np.ones(joints.shape[:-1], dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
        if src_valid.shape != joints.shape[:-1]:
            raise ProtocolError("valid", f"expected shape {joints.shape[:-1]}, got {src_valid.shape}")
        # A target is valid if it is a measured copy and every contributing source is valid.
        uses = self.weights > 0  # (22, N)
        all_src_valid = ~np.einsum("kn,...n->...k", uses.astype(np.int32), (~src_valid).astype(np.int32)).astype(bool)
        return out, all_src_valid & self.measured


def _copy(src: str) -> Terms:
    return ((src, 1.0),)


def _mix(*terms: tuple[str, float]) -> Terms:
    return tuple(terms)


INTERGEN22 = Layout(
    "intergen22", INTERGEN22_JOINTS, {n: _copy(n) for n in INTERGEN22_JOINTS},
    "SMPL joint order as in InterGen; canonical layout of every stream.",
)

SBU15 = Layout(
    "sbu15",
    SBU15_JOINTS,
    {
        "pelvis": _mix(("l_hip", 0.5), ("r_hip", 0.5)),
        "l_hip": _copy("l_hip"), "r_hip": _copy("r_hip"),
        "spine1": _mix(("l_hip", 0.25), ("r_hip", 0.25), ("torso", 0.5)),
        "l_knee": _copy("l_knee"), "r_knee": _copy("r_knee"),
        "spine2": _copy("torso"),
        "l_ankle": _copy("l_foot"), "r_ankle": _copy("r_foot"),
        "spine3": _mix(("torso", 0.5), ("neck", 0.5)),
        "l_foot": _copy("l_foot"), "r_foot": _copy("r_foot"),
        "neck": _copy("neck"),
        "l_collar": _mix(("neck", 0.5), ("l_shoulder", 0.5)),
        "r_collar": _mix(("neck", 0.5), ("r_shoulder", 0.5)),
        "head": _copy("head"),
        "l_shoulder": _copy("l_shoulder"), "r_shoulder": _copy("r_shoulder"),
        "l_elbow": _copy("l_elbow"), "r_elbow": _copy("r_elbow"),
        "l_wrist": _copy("l_hand"), "r_wrist": _copy("r_hand"),
    },
    "Kinect v1 / OpenNI 15 joints (SBU Kinect Interaction). Hands map to wrists, feet to ankles.",
    approximations=frozenset({"l_foot", "r_foot"}),
)

MEDIAPIPE33 = Layout(
    "mediapipe33",
    MEDIAPIPE33_JOINTS,
    {
        "pelvis": _mix(("left_hip", 0.5), ("right_hip", 0.5)),
        "l_hip": _copy("left_hip"), "r_hip": _copy("right_hip"),
        "spine1": _mix(("left_hip", 0.375), ("right_hip", 0.375), ("left_shoulder", 0.125), ("right_shoulder", 0.125)),
        "l_knee": _copy("left_knee"), "r_knee": _copy("right_knee"),
        "spine2": _mix(("left_hip", 0.25), ("right_hip", 0.25), ("left_shoulder", 0.25), ("right_shoulder", 0.25)),
        "l_ankle": _copy("left_ankle"), "r_ankle": _copy("right_ankle"),
        "spine3": _mix(("left_hip", 0.125), ("right_hip", 0.125), ("left_shoulder", 0.375), ("right_shoulder", 0.375)),
        "l_foot": _copy("left_foot_index"), "r_foot": _copy("right_foot_index"),
        "neck": _mix(("left_shoulder", 0.5), ("right_shoulder", 0.5)),
        "l_collar": _mix(("left_shoulder", 0.75), ("right_shoulder", 0.25)),
        "r_collar": _mix(("left_shoulder", 0.25), ("right_shoulder", 0.75)),
        "head": _mix(("left_ear", 0.5), ("right_ear", 0.5)),
        "l_shoulder": _copy("left_shoulder"), "r_shoulder": _copy("right_shoulder"),
        "l_elbow": _copy("left_elbow"), "r_elbow": _copy("right_elbow"),
        "l_wrist": _copy("left_wrist"), "r_wrist": _copy("right_wrist"),
    },
    "MediaPipe Pose 33 world landmarks. Spine, neck, collars and head are derived.",
)

LAYOUTS: dict[str, Layout] = {l.name: l for l in (INTERGEN22, SBU15, MEDIAPIPE33)}


def get_layout(name: str) -> Layout:
    try:
        return LAYOUTS[name]
    except KeyError:
        raise ProtocolError("layout", f"unknown skeleton layout {name!r}; known: {sorted(LAYOUTS)}") from None


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    """(..., 22, 3) intergen22 positions -> (..., 21) bone lengths."""
    joints = np.asarray(joints)
    parents = [p for p, _ in INTERGEN22_BONES]
    children = [c for _, c in INTERGEN22_BONES]
    return np.linalg.norm(joints[..., children, :] - joints[..., parents, :], axis=-1)
