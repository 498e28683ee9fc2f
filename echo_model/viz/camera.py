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
    cy: float | None = None  # principal point row (None: the middle); lets captions sit above the figures

    @classmethod
    def look_at(cls, eye, target, width: int, height: int, fov_deg: float = 50.0, cy: float | None = None) -> "Camera":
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
        return cls(eye, r, u, f, focal, int(width), int(height), cy)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) world points → (..., 2) float pixels and (...) bool 'in front of the camera'."""
        p = np.asarray(points, dtype=np.float64) - self.eye
        x, y, z = p @ self.right, p @ self.up, p @ self.forward
        ok = z > NEAR
        zs = np.where(ok, z, 1.0)
        cy = self.height / 2 if self.cy is None else self.cy
        uv = np.stack([self.width / 2 + self.focal_px * x / zs, cy - self.focal_px * y / zs], axis=-1)
        return uv, ok


def view_direction(across: np.ndarray, azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit forward vector of a camera that sees the horizontal `across` axis running left → right.

    `azimuth_deg` turns the view about +Y away from square-on (some depth, people still side by
    side); `elevation_deg` tilts it down.
    """
    a = np.array([across[0], 0.0, across[2]], dtype=np.float64)
    if np.linalg.norm(a) < 1e-6:
        a = np.array([1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    fwd = np.array([a[2], 0.0, -a[0]])  # right = forward x up = across
    az = math.radians(azimuth_deg)
    c, s = math.cos(az), math.sin(az)
    fwd = np.array([c * fwd[0] + s * fwd[2], 0.0, -s * fwd[0] + c * fwd[2]])
    el = math.radians(elevation_deg)
    return np.array([math.cos(el) * fwd[0], -math.sin(el), math.cos(el) * fwd[2]])


@dataclass(frozen=True)
class Shot:
    """Where a fitted camera looks from: target point and distance along a fixed direction."""

    target: np.ndarray  # (3,)
    distance: float


def fit_shot(points: np.ndarray, forward: np.ndarray, width: int, band: tuple[float, float],
             fov_deg: float = 50.0, margin_px: float = 8.0) -> Shot | None:
    """The closest shot along `forward` that keeps every point inside the rows `band` = (top, bottom).

    Exact for a pinhole: a point at (x, y) across/up and depth z from the target needs a
    distance d with focal * |x| / (d + z) <= half the usable width (and the same for y).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        return None
    probe = Camera.look_at(np.zeros(3), forward, width, 2, fov_deg)
    r, u, f = probe.right, probe.up, probe.forward
    top, bottom = band
    half_w = max(width / 2 - margin_px, 8.0)
    half_h = max((bottom - top) / 2 - margin_px, 8.0)
    target = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    for _ in range(2):  # fit, then re-centre on where the points actually project, and fit again
        rel = pts - target
        x, y, z = rel @ r, rel @ u, rel @ f
        need = np.maximum(probe.focal_px * np.abs(x) / half_w, probe.focal_px * np.abs(y) / half_h) - z
        dist = float(max(need.max(), (NEAR + 0.3) - z.min(), 0.5))
        zs = z + dist
        px, py = probe.focal_px * x / zs, probe.focal_px * y / zs
        shift_x = 0.5 * (px.min() + px.max()) * dist / probe.focal_px
        shift_y = 0.5 * (py.min() + py.max()) * dist / probe.focal_px
        target = target + shift_x * r + shift_y * u
    rel = pts - target
    x, y, z = rel @ r, rel @ u, rel @ f
    need = np.maximum(probe.focal_px * np.abs(x) / half_w, probe.focal_px * np.abs(y) / half_h) - z
    return Shot(target, float(max(need.max(), (NEAR + 0.3) - z.min(), 0.5)))


def shot_camera(shot: Shot, forward: np.ndarray, width: int, height: int, band: tuple[float, float],
                fov_deg: float = 50.0) -> Camera:
    """The camera of a shot, its principal point in the middle of the figure band."""
    return Camera.look_at(shot.target - shot.distance * np.asarray(forward), shot.target, width, height, fov_deg,
                          cy=0.5 * (band[0] + band[1]))
