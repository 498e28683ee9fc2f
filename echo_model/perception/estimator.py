"""MediaPipe's legacy Pose solution behind a small interface (imported lazily).

mediapipe==0.10.21 is the last release that bundles its pose model in the wheel, and only
``model_complexity=1`` works offline. It needs numpy < 2 and protobuf < 5, which the core
environment cannot have, so it normally lives in its own virtual environment and runs in
a worker process (see ``echo_model.perception.worker`` and docs/perception.md).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger("echo_model.perception.estimator")

INSTALL_HINT = (
    "mediapipe is not importable in this interpreter. It cannot share the core environment "
    "(it needs numpy<2 and protobuf<5): create a separate one with "
    "`python3 -m venv ../venv-camera && ../venv-camera/bin/pip install mediapipe==0.10.21` "
    "and point the camera source at it with `python=` or ECHO_HRI_CAMERA_PYTHON "
    "(docs/perception.md)."
)


class MediaPipeUnavailable(RuntimeError):
    """mediapipe cannot be imported (or no interpreter that has it is configured)."""


@dataclass(frozen=True)
class Detection:
    """One person found in one image (region).

    world: (33, 3) MediaPipe world landmarks, metres, hip-centred, y DOWN (MediaPipe's axes);
    visibility: (33,) in [0, 1]; image: (33, 2) normalised (u, v) in the region that was searched.
    """

    world: np.ndarray
    visibility: np.ndarray
    image: np.ndarray


def mediapipe_available() -> bool:
    try:
        import mediapipe  # noqa: F401
    except ImportError:
        return False
    return True


class MediaPipePose:
    """One MediaPipe Pose graph = one tracked person; call `process` per RGB frame.

    The legacy solution tracks a single person and keeps state between frames, so two people
    (two regions or two cameras) need two instances.
    """

    def __init__(
        self,
        static_image_mode: bool = False,
        model_complexity: int = 1,
        min_detection_confidence: float = 0.5,
        min_tracking_confidence: float = 0.5,
    ) -> None:
        try:
            import mediapipe as mp
        except ImportError as exc:
            raise MediaPipeUnavailable(INSTALL_HINT) from exc
        if model_complexity != 1:
            log.warning("model_complexity=%d needs a model download; only 1 is bundled in mediapipe 0.10.21", model_complexity)
        self._pose = mp.solutions.pose.Pose(
            static_image_mode=static_image_mode,
            model_complexity=model_complexity,
            min_detection_confidence=min_detection_confidence,
            min_tracking_confidence=min_tracking_confidence,
        )

    def process(self, rgb: np.ndarray) -> Detection | None:
        """Pose of the (one) person in an (H, W, 3) uint8 RGB image, or None if none is found."""
        rgb = np.ascontiguousarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"MediaPipePose.process wants an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        result = self._pose.process(rgb)
        if result.pose_world_landmarks is None or result.pose_landmarks is None:
            return None
        world = np.array([[p.x, p.y, p.z] for p in result.pose_world_landmarks.landmark], dtype=np.float32)
        vis = np.array([p.visibility for p in result.pose_world_landmarks.landmark], dtype=np.float32)
        image = np.array([[p.x, p.y] for p in result.pose_landmarks.landmark], dtype=np.float32)
        return Detection(world=world, visibility=vis, image=image)

    def close(self) -> None:
        self._pose.close()

    def __enter__(self) -> "MediaPipePose":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
