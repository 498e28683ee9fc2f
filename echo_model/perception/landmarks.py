"""MediaPipe Pose world landmarks → canonical ``intergen22`` skeletons.

MediaPipe's 33 world landmarks are metres, centred between the hips, in camera-aligned axes
with x right, **y down** and z away from the camera. ECHO-HRI is Y up, right-handed, so the
conversion flips y and z (a 180° turn about x: still right-handed, x right, y up, z towards the
camera). Landmarks whose MediaPipe ``visibility`` is below a threshold are invalid; joints that
``protocol.layouts.MEDIAPIPE33`` derives (pelvis, spine, neck, collars, head) are always
invalid, so nothing downstream can mistake them for measurements.

World landmarks lose where a person stands (every person sits at the origin), so a
``Placement`` puts each person into the shared scene: a lateral offset, a yaw, and a floor
lift that keeps the feet on y = 0 (estimated from the person's own lowest foot joint).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from protocol.layouts import MEDIAPIPE33, MEDIAPIPE33_JOINTS

NUM_LANDMARKS = len(MEDIAPIPE33_JOINTS)  # 33
# MediaPipe camera axes (x right, y down, z forward) -> ours (x right, y up, z towards camera).
MP_TO_Y_UP = np.diag([1.0, -1.0, -1.0]).astype(np.float32)
DEFAULT_MIN_VISIBILITY = 0.5
_FOOT_LANDMARKS = tuple(
    MEDIAPIPE33_JOINTS.index(n)
    for n in ("left_ankle", "right_ankle", "left_heel", "right_heel", "left_foot_index", "right_foot_index")
)


def _check_landmarks(world: np.ndarray, visibility: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    world = np.asarray(world, dtype=np.float32)
    if world.shape[-2:] != (NUM_LANDMARKS, 3):
        raise ValueError(f"mediapipe world landmarks must be (..., {NUM_LANDMARKS}, 3), got {world.shape}")
    if visibility is None:
        vis = np.ones(world.shape[:-1], dtype=np.float32)
    else:
        vis = np.asarray(visibility, dtype=np.float32)
        if vis.shape != world.shape[:-1]:
            raise ValueError(f"mediapipe visibility must be {world.shape[:-1]}, got {vis.shape}")
    return world, vis


def mediapipe_to_y_up(world: np.ndarray) -> np.ndarray:
    """(..., 33, 3) MediaPipe world coordinates (y down) → Y up, right-handed."""
    world, _ = _check_landmarks(world, None)
    return (world @ MP_TO_Y_UP.T).astype(np.float32)


def mediapipe_to_intergen22(
    world: np.ndarray,
    visibility: np.ndarray | None = None,
    min_visibility: float = DEFAULT_MIN_VISIBILITY,
) -> tuple[np.ndarray, np.ndarray]:
    """Map (..., 33, 3) MediaPipe world landmarks (+ (..., 33) visibility) into intergen22.

    Returns (..., 22, 3) float32 positions (Y up, hip-centred like the input) and (..., 22)
    validity: measured copies of landmarks with visibility >= `min_visibility`; derived
    joints are filled but never valid.
    """
    if not 0.0 <= min_visibility <= 1.0:
        raise ValueError(f"min_visibility must be in [0, 1], got {min_visibility}")
    world, vis = _check_landmarks(world, visibility)
    y_up = world @ MP_TO_Y_UP.T
    return MEDIAPIPE33.convert(y_up, vis >= min_visibility)


@dataclass
class Placement:
    """Where one hip-centred person stands in the shared scene (see module docstring).

    offset: (x, z) metres of the pelvis on the floor plane; yaw_deg: rotation about +Y;
    floor: lift the skeleton so its lowest valid foot joint touches y = 0, smoothed over frames
    (`floor_smoothing` is the weight of the old estimate) so the body does not bob on noise.
    `default_height` is the pelvis height used until a foot has been seen.
    """

    offset: tuple[float, float] = (0.0, 0.0)
    yaw_deg: float = 0.0
    floor: bool = True
    floor_smoothing: float = 0.9
    default_height: float = 0.95
    _height: float | None = field(default=None, init=False, repr=False)

    def rotation(self) -> np.ndarray:
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=np.float32)

    def pelvis_height(self, world_y_up: np.ndarray, valid33: np.ndarray) -> float:
        """Update and return the pelvis height from one frame's (33, 3) Y-up landmarks."""
        feet = [i for i in _FOOT_LANDMARKS if valid33[i]]
        if feet:
            measured = float(-world_y_up[feet, 1].min())
            a = self.floor_smoothing
            self._height = measured if self._height is None else a * self._height + (1.0 - a) * measured
        return self.default_height if self._height is None else self._height

    def apply(self, joints22: np.ndarray, world_y_up: np.ndarray, valid33: np.ndarray) -> np.ndarray:
        """Place one frame's (22, 3) hip-centred joints into the scene."""
        lift = self.pelvis_height(world_y_up, valid33) if self.floor else 0.0
        out = joints22 @ self.rotation().T
        out = out + np.array([self.offset[0], lift, self.offset[1]], dtype=np.float32)
        return out.astype(np.float32)


def landmarks_to_person(
    world: np.ndarray,
    visibility: np.ndarray | None,
    placement: Placement | None = None,
    min_visibility: float = DEFAULT_MIN_VISIBILITY,
) -> tuple[np.ndarray, np.ndarray]:
    """One detection (33 world landmarks) → placed (22, 3) joints and (22,) validity."""
    world, vis = _check_landmarks(world, visibility)
    if world.ndim != 2:
        raise ValueError(f"landmarks_to_person takes one person's (33, 3) landmarks, got {world.shape}")
    joints, valid = mediapipe_to_intergen22(world, vis, min_visibility)
    if placement is not None:
        joints = placement.apply(joints, world @ MP_TO_Y_UP.T, vis >= min_visibility)
    return joints, valid
