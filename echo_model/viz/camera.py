"""A look-at pinhole camera that frames a scene (Y up, metres) for OpenCV drawing."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

NEAR = 0.05  # metres: points closer to (or behind) the camera are not drawn


@dataclass(frozen=True)
class Camera:
    eye: np.ndarray  # (3,)
    right: np.ndarray  # (3,) unit
    up: np.ndarray  # (3,) unit
    forward: np.ndarray  # (3,) unit
    focal_px: float
    width: int
    height: int

    @classmethod
    def look_at(cls, eye, target, width: int, height: int, fov_deg: float = 50.0) -> "Camera":
        eye = np.asarray(eye, dtype=np.float64)
        f = np.asarray(target, dtype=np.float64) - eye
        if np.linalg.norm(f) < 1e-9:
            raise ValueError("camera eye and target coincide")
        f /= np.linalg.norm(f)
        world_up = np.array([0.0, 1.0, 0.0])
        r = np.cross(f, world_up)
        if np.linalg.norm(r) < 1e-6:  # looking straight down/up
            r = np.array([1.0, 0.0, 0.0])
        r /= np.linalg.norm(r)
        u = np.cross(r, f)
        focal = 0.5 * width / math.tan(math.radians(fov_deg) / 2.0)
        return cls(eye, r, u, f, focal, int(width), int(height))

    @classmethod
    def framing(
        cls, points: np.ndarray, width: int, height: int, azimuth_deg: float = 25.0, elevation_deg: float = 18.0,
        fov_deg: float = 50.0, margin: float = 1.15,
    ) -> "Camera":
        """Orbit camera that keeps every point in view: azimuth 0 looks from +z towards -z."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts) == 0:
            pts = np.zeros((1, 3))
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        target = np.array([(lo[0] + hi[0]) / 2, max((lo[1] + hi[1]) / 2, 0.5), (lo[2] + hi[2]) / 2])
        radius = max(float(np.linalg.norm(pts - target, axis=1).max()), 0.5)
        # the smaller of the two fields of view must hold the bounding sphere
        half_fov = math.atan(math.tan(math.radians(fov_deg) / 2) * min(1.0, height / width))
        dist = margin * radius / math.sin(half_fov)
        az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
        direction = np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])
        return cls.look_at(target + dist * direction, target, width, height, fov_deg)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) world points → (..., 2) float pixels and (...) bool 'in front of the camera'."""
        p = np.asarray(points, dtype=np.float64) - self.eye
        x, y, z = p @ self.right, p @ self.up, p @ self.forward
        ok = z > NEAR
        zs = np.where(ok, z, 1.0)
        uv = np.stack([self.width / 2 + self.focal_px * x / zs, self.height / 2 - self.focal_px * y / zs], axis=-1)
        return uv, ok
