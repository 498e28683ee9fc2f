"""OpenCV drawing of skeletons, forecasts, robot links, floor and captions on a BGR canvas.

Fading is done by mixing a colour towards the background rather than alpha-blending whole
images: the same look for a fraction of the cost, so rendering stays far faster than real time.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from echo_model.viz.camera import Camera
from protocol.layouts import INTERGEN22_BONES

Colour = tuple[int, int, int]  # BGR

BACKGROUND: Colour = (250, 248, 245)
FLOOR: Colour = (215, 210, 205)
TEXT: Colour = (40, 40, 40)
ROBOT: Colour = (60, 150, 40)
ROBOT_SEMANTIC: Colour = (20, 100, 10)
# observed / forecast colour per person slot: blue + cyan, orange + magenta, then more
PERSON_COLOURS: tuple[tuple[Colour, Colour], ...] = (
    ((180, 90, 20), (230, 190, 40)),
    ((30, 110, 230), (190, 60, 220)),
    ((90, 90, 90), (160, 160, 160)),
    ((120, 40, 150), (200, 130, 230)),
)


def person_colours(slot: int) -> tuple[Colour, Colour]:
    return PERSON_COLOURS[slot % len(PERSON_COLOURS)]


def fade(colour: Colour, alpha: float, background: Colour = BACKGROUND) -> Colour:
    """`alpha` = 1 → the colour itself, 0 → the background."""
    a = float(np.clip(alpha, 0.0, 1.0))
    return tuple(int(round(b + (c - b) * a)) for c, b in zip(colour, background))  # type: ignore[return-value]


def _pt(uv: np.ndarray) -> tuple[int, int]:
    return int(round(float(uv[0]))), int(round(float(uv[1])))


def _on_canvas(uv: np.ndarray, cam: Camera, slack: float = 4.0) -> bool:
    return -slack * cam.width < uv[0] < (1 + slack) * cam.width and -slack * cam.height < uv[1] < (1 + slack) * cam.height


def segments(img: np.ndarray, cam: Camera, points: np.ndarray, pairs, colour: Colour, thickness: int,
             thin: set[int] | None = None) -> int:
    """Draw 3D segments between `points[a]`, `points[b]`; those touching `thin` indices at half width."""
    uv, ok = cam.project(points)
    drawn = 0
    for a, b in pairs:
        if not (ok[a] and ok[b]) or not (_on_canvas(uv[a], cam) and _on_canvas(uv[b], cam)):
            continue
        t = max(1, thickness // 2) if thin and (a in thin or b in thin) else thickness
        cv2.line(img, _pt(uv[a]), _pt(uv[b]), colour, t, cv2.LINE_AA)
        drawn += 1
    return drawn


def skeleton(img: np.ndarray, cam: Camera, joints: np.ndarray, valid: np.ndarray | None, colour: Colour,
             thickness: int = 3, joint_radius: int = 3) -> int:
    """Bones of an intergen22 pose; bones touching joints that were not measured are thinner."""
    invalid = set() if valid is None else {int(i) for i in np.flatnonzero(~np.asarray(valid, dtype=bool))}
    drawn = segments(img, cam, joints, INTERGEN22_BONES, colour, thickness, invalid)
    if joint_radius > 0:
        uv, ok = cam.project(joints)
        for i in range(len(joints)):
            if ok[i] and i not in invalid and _on_canvas(uv[i], cam):
                cv2.circle(img, _pt(uv[i]), joint_radius, colour, -1, cv2.LINE_AA)
    return drawn


def polyline(img: np.ndarray, cam: Camera, points: np.ndarray, colour: Colour, thickness: int = 1,
             fade_to: float | None = None) -> None:
    """A 3D polyline; with `fade_to`, its colour fades from full to `fade_to` along its length."""
    uv, ok = cam.project(points)  # one projection for the whole line
    n = len(points)
    if n < 2:
        return
    alphas = np.ones(n - 1) if fade_to is None else 1.0 - (1.0 - fade_to) * np.arange(n - 1) / max(n - 2, 1)
    c, b = np.array(colour, dtype=np.float64), np.array(BACKGROUND, dtype=np.float64)
    colours = np.rint(b + (c - b) * alphas[:, None]).astype(int).tolist()
    pix = np.rint(uv).astype(int).tolist()
    for i in range(n - 1):
        if ok[i] and ok[i + 1] and _on_canvas(uv[i], cam) and _on_canvas(uv[i + 1], cam):
            cv2.line(img, tuple(pix[i]), tuple(pix[i + 1]), tuple(colours[i]), thickness, cv2.LINE_AA)


def floor_grid(img: np.ndarray, cam: Camera, centre: np.ndarray, half: float, step: float = 0.5) -> None:
    cx, cz = float(centre[0]), float(centre[2])
    n = int(np.ceil(half / step))
    ticks = np.arange(-n, n + 1) * step
    ends = []
    for t in ticks:
        ends += [[cx + t, 0, cz - n * step], [cx + t, 0, cz + n * step], [cx - n * step, 0, cz + t], [cx + n * step, 0, cz + t]]
    segments(img, cam, np.array(ends), [(i, i + 1) for i in range(0, len(ends), 2)], FLOOR, 1)


def text_lines(img: np.ndarray, lines: list[str], origin: tuple[int, int] = (10, 22), scale: float = 0.55,
               colour: Colour = TEXT, line_height: int = 22) -> None:
    x, y = origin
    for i, line in enumerate(lines):
        cv2.putText(img, line, (x, y + i * line_height), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


@dataclass(frozen=True)
class LegendItem:
    label: str
    colour: Colour


def legend(img: np.ndarray, items: list[LegendItem], scale: float = 0.45) -> None:
    """Colour swatches along the bottom edge."""
    x, y = 10, img.shape[0] - 12
    for item in items:
        cv2.line(img, (x, y - 4), (x + 18, y - 4), item.colour, 3, cv2.LINE_AA)
        cv2.putText(img, item.label, (x + 24, y), cv2.FONT_HERSHEY_SIMPLEX, scale, TEXT, 1, cv2.LINE_AA)
        (w, _), _ = cv2.getTextSize(item.label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        x += 24 + w + 16
