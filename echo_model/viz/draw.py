"""OpenCV drawing of skeletons, forecasts, robot links, floor and captions on a BGR canvas.

Fading is done by mixing a colour towards the background rather than alpha-blending whole
images: the same look for a fraction of the cost, so rendering stays far faster than real time.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from echo_model.viz.camera import Camera
from protocol.layouts import INTERGEN22_BONES, INTERGEN22_JOINTS

Colour = tuple[int, int, int]  # BGR

BACKGROUND: Colour = (250, 248, 245)
FLOOR: Colour = (215, 210, 205)
TEXT: Colour = (40, 40, 40)
HALO: Colour = (255, 255, 255)
TRUTH: Colour = (70, 70, 70)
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


def right_side(colour: Colour) -> Colour:
    """The shade a person's right limbs are drawn in (left limbs: the colour itself)."""
    return tuple(int(round(c * 0.5)) for c in colour)  # type: ignore[return-value]


_SIDE = {i: n[:2] for i, n in enumerate(INTERGEN22_JOINTS) if n[:2] in ("l_", "r_")}
LEFT_BONES = tuple(b for b in INTERGEN22_BONES if _SIDE.get(b[1]) == "l_")
RIGHT_BONES = tuple(b for b in INTERGEN22_BONES if _SIDE.get(b[1]) == "r_")
MIDDLE_BONES = tuple(b for b in INTERGEN22_BONES if b[1] not in _SIDE)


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
             thickness: int = 3, joint_radius: int = 3, right: Colour | None = None, halo: int = 0) -> int:
    """Bones of an intergen22 pose; bones touching joints that were not measured are thinner.

    `right`: colour of the right-side limbs (default: `colour`); `halo`: a background-coloured
    outline this many pixels wide under the bones, so the pose stays readable over anything
    drawn before it (forecast ghosts, the other person).
    """
    invalid = set() if valid is None else {int(i) for i in np.flatnonzero(~np.asarray(valid, dtype=bool))}
    if halo > 0:
        segments(img, cam, joints, INTERGEN22_BONES, HALO, thickness + 2 * halo, invalid)
    if right is None:
        drawn = segments(img, cam, joints, INTERGEN22_BONES, colour, thickness, invalid)
    else:
        drawn = segments(img, cam, joints, MIDDLE_BONES + LEFT_BONES, colour, thickness, invalid)
        drawn += segments(img, cam, joints, RIGHT_BONES, right, thickness, invalid)
    if joint_radius > 0:
        uv, ok = cam.project(joints)
        for i in range(len(joints)):
            if ok[i] and i not in invalid and _on_canvas(uv[i], cam):
                c = right if right is not None and _SIDE.get(i) == "r_" else colour
                cv2.circle(img, _pt(uv[i]), joint_radius, c, -1, cv2.LINE_AA)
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


@dataclass(frozen=True)
class TextStyle:
    """Font size and spacing for a frame width: legible at 480 px, not shouting at 1920."""

    scale: float
    line_height: int
    pad: int

    @classmethod
    def for_width(cls, width: int) -> "TextStyle":
        scale = float(np.clip(width / 1300.0, 0.36, 0.7))
        return cls(scale, int(round(34 * scale)) + 2, max(4, width // 120))


def text_lines(img: np.ndarray, lines: list[str], style: TextStyle, colour: Colour = TEXT) -> int:
    """Caption lines at the top left; returns the row below the last one."""
    x, y = style.pad, style.pad + style.line_height - 4
    for i, line in enumerate(lines):
        cv2.putText(img, line, (x, y + i * style.line_height), cv2.FONT_HERSHEY_SIMPLEX, style.scale, colour, 1,
                    cv2.LINE_AA)
    return style.pad + len(lines) * style.line_height


@dataclass(frozen=True)
class LegendItem:
    """A label after one or more line swatches ((colour, thickness) each)."""

    label: str
    swatches: tuple[tuple[Colour, int], ...]


def _legend_width(item: LegendItem, style: TextStyle, swatch: int) -> int:
    (w, _), _ = cv2.getTextSize(item.label, cv2.FONT_HERSHEY_SIMPLEX, style.scale, 1)
    return swatch * len(item.swatches) + 6 + w + 3 * style.pad


def legend_rows(items: list[LegendItem], width: int, style: TextStyle) -> list[list[LegendItem]]:
    """Items packed into as few rows as fit the frame width."""
    swatch = int(round(36 * style.scale))
    rows: list[list[LegendItem]] = [[]]
    x = style.pad
    for item in items:
        w = _legend_width(item, style, swatch)
        if rows[-1] and x + w > width:
            rows.append([])
            x = style.pad
        rows[-1].append(item)
        x += w
    return rows


def legend_height(items: list[LegendItem], width: int, style: TextStyle) -> int:
    return len(legend_rows(items, width, style)) * style.line_height + style.pad if items else 0


def legend(img: np.ndarray, items: list[LegendItem], style: TextStyle) -> None:
    """Colour swatches in rows along the bottom edge."""
    swatch = int(round(36 * style.scale))
    rows = legend_rows(items, img.shape[1], style)
    y = img.shape[0] - style.pad - (len(rows) - 1) * style.line_height
    for row in rows:
        x = style.pad
        for item in row:
            mid = y - int(style.line_height * 0.3)
            sx = x
            for colour, thickness in item.swatches:
                cv2.line(img, (sx, mid), (sx + swatch - 4, mid), colour, thickness, cv2.LINE_AA)
                sx += swatch
            cv2.putText(img, item.label, (sx + 2, y), cv2.FONT_HERSHEY_SIMPLEX, style.scale, TEXT, 1, cv2.LINE_AA)
            x += _legend_width(item, style, swatch)
        y += style.line_height
