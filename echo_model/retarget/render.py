"""Side-by-side stick figures of a human sequence and its retargeted robot (matplotlib, Agg).

Both are drawn in the body frame (x = left, y = up, z = forward): a front view (as seen by
someone facing the person: their left on the image right) and a side view.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from protocol.layouts import INTERGEN22_BONES
from echo_model.robots.urdf import RobotModel

# Robot stick: indices into [root(0,0,0)] + semantic links (torso, head, l sh/el/wr, r sh/el/wr).
_ROBOT_BONES = ((0, 1), (1, 2), (1, 3), (3, 4), (4, 5), (1, 6), (6, 7), (7, 8))
_LEFT_COLOR, _RIGHT_COLOR, _MID_COLOR = "tab:blue", "tab:red", "0.3"


def _human_color(a: int, b: int) -> str:
    from protocol.layouts import INTERGEN22_JOINTS as N

    name = N[b]
    return _LEFT_COLOR if name.startswith("l_") else _RIGHT_COLOR if name.startswith("r_") else _MID_COLOR


def robot_stick(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """(N, 9, 3) body-frame points: root + the robot's semantic links, for drawing."""
    links = robot.fk_body(np.asarray(q, np.float32)).detach().numpy()
    return np.concatenate([np.zeros((links.shape[0], 1, 3), links.dtype), links], axis=1)


def render_strip(human_local: np.ndarray, robot: RobotModel, q: np.ndarray, out: str | Path,
                 frames: int = 6, title: str = "") -> Path:
    """Write a PNG: columns = evenly spaced frames; rows = human/robot front, human/robot side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(human_local)
    if n == 0 or len(q) != n:
        raise ValueError(f"render_strip: {n} human poses but {len(q)} robot poses")
    idx = np.unique(np.linspace(0, n - 1, min(frames, n)).round().astype(int))
    stick = robot_stick(robot, q[idx])
    fig, axes = plt.subplots(4, len(idx), figsize=(2.2 * len(idx), 8.8), squeeze=False)
    rows = (("human front", 0), ("robot front", 0), ("human side", 2), ("robot side", 2))
    for c, i in enumerate(idx):
        for r, (label, hz) in enumerate(rows):
            ax = axes[r, c]
            if label.startswith("human"):
                pts = human_local[i]
                for a, b in INTERGEN22_BONES:
                    ax.plot(pts[[a, b], hz], pts[[a, b], 1], color=_human_color(a, b), lw=2)
            else:
                pts = stick[c]
                for k, (a, b) in enumerate(_ROBOT_BONES):
                    color = _LEFT_COLOR if 3 <= b <= 5 else _RIGHT_COLOR if b >= 6 else _MID_COLOR
                    ax.plot(pts[[a, b], hz], pts[[a, b], 1], color=color, lw=3)
                ax.plot(pts[:, hz], pts[:, 1], "k.", ms=4)
            ax.set_aspect("equal")
            ax.set_xlim(-1.1, 1.1)
            ax.set_ylim(-1.1, 1.3) if label.startswith("human") else ax.set_ylim(-0.3, 1.3)
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                ax.set_ylabel(label)
            if r == 0:
                ax.set_title(f"frame {i}")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out
