"""Evaluate ECHO against the baselines on a data spec (``echo-hri eval``).

Windows of observe + the largest horizon are cut at stride 1 without padding; windows that
cannot hold the largest horizon are skipped and counted (``skipped``). Every method sees the
same windows. Default horizons are 0.2/0.5/1.0/1.5 s, reduced to those that at least half
of the sequences can hold after the observation (SBU clips are mostly < 2 s, so SBU gets
0.2/0.5/1.0): a horizon only a few long clips reach would be a statistic of those few.

The JSON result is exactly ``{"fps", "observe_s", "horizons_s", "windows", "skipped",
"methods": {name: {"JPE": [...], "AJPE": [...], "FDE": [...]}}}`` in millimetres. The MLP row
appears only when its checkpoint exists; otherwise a warning says it was left out.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from echo_model.baselines import constant_velocity, zero_velocity
from echo_model.metrics import errors_mm, horizon_indices

log = logging.getLogger("echo_model.evaluate")

DEFAULT_HORIZONS_S = (0.2, 0.5, 1.0, 1.5)
FPS = 30.0
METRICS = ("JPE", "AJPE", "FDE")


@dataclass
class EvalResult:
    result: dict
    warnings: list[str]


def default_horizons(durations_s: list[float], observe_s: float) -> list[float]:
    """The default horizons that at least half of the sequences hold after ``observe_s``."""
    if not durations_s:
        return list(DEFAULT_HORIZONS_S)
    median = float(np.median(durations_s))
    # A clip of T frames at 30 fps spans (T - 1)/30 s but holds T frames: count frames.
    keep = [h for h in DEFAULT_HORIZONS_S if round((observe_s + h) * FPS) <= round(median * FPS)]
    return keep or [DEFAULT_HORIZONS_S[0]]


def _predict(model, obs: np.ndarray, texts: list[str], horizon: int, text_encoder, batch_size: int = 256) -> np.ndarray:
    import torch

    from echo_model.model import EchoModel

    out = []
    with torch.inference_mode():
        for s in range(0, len(obs), batch_size):
            emb, has = text_encoder.batch([t or None for t in texts[s:s + batch_size]])
            kw = {"need_ind": False} if isinstance(model, EchoModel) else {}
            pred = model(torch.from_numpy(obs[s:s + batch_size]), emb, has, **kw)["pred"]
            out.append(pred[:, :, :horizon].numpy())
    return np.concatenate(out) if out else np.zeros((0, *obs.shape[1:2], horizon, 22, 3), np.float32)


def _summarise(pred: np.ndarray, fut: np.ndarray, valid: np.ndarray, idx: list[int]) -> dict[str, list]:
    errs = errors_mm(pred, fut, valid)
    return {m: [None if not math.isfinite(v) else round(float(v), 2) for v in errs[m][idx]] for m in METRICS}


def evaluate(
    spec: str,
    checkpoint: str | Path | None = None,
    observe_s: float = 0.5,
    horizons_s: list[float] | None = None,
    mlp_checkpoint: str | Path | None = None,
    stride: int = 1,
) -> EvalResult:
    """Errors of ECHO, Zero-/Constant-Velocity and (if present) the MLP on ``spec``."""
    if observe_s <= 0:
        raise ValueError(f"--observe must be > 0 s, got {observe_s}")
    if horizons_s is not None:
        if not horizons_s or any(h <= 0 for h in horizons_s):
            raise ValueError(f"--horizons must be positive seconds, got {horizons_s}")
        horizons_s = sorted(set(float(h) for h in horizons_s))
    if spec.strip().lower().startswith("mcap:"):
        from echo_model.data.recording import evaluate_recording

        path = spec.strip()[len("mcap:"):]
        return EvalResult(evaluate_recording(path, horizons_s=horizons_s, observe_s=observe_s), [])

    from echo_model import checkpoint as ckpt_io
    from echo_model.data.resample import resample
    from echo_model.data.spec import load
    from echo_model.data.windows import make_windows
    from echo_model.text import TextEncoder

    warnings: list[str] = []
    seqs = [resample(s, FPS) for s in load(spec)]
    if not seqs:
        raise ValueError(f"data spec {spec!r}: no sequences")
    if horizons_s is None:
        horizons_s = default_horizons([s.num_frames / FPS for s in seqs], observe_s)
    observe = int(round(observe_s * FPS))
    idx = horizon_indices(horizons_s, FPS)
    max_h = max(idx) + 1
    w = make_windows(seqs, observe, max_h, stride=stride, fps=FPS, allow_partial=False)
    if len(w) == 0:
        raise ValueError(f"data spec {spec!r}: no window holds {observe_s} s + {max(horizons_s)} s")

    methods: dict[str, dict] = {}
    encoder = TextEncoder()
    echo_path = Path(checkpoint) if checkpoint else ckpt_io.DEFAULT_ECHO
    echo = ckpt_io.load(echo_path)
    echo_name = "echo" if echo.kind == "echo" else echo.kind  # an mlp checkpoint is reported as mlp
    methods[echo_name] = _summarise(_model_pred(echo, w, observe, max_h, encoder, echo_path), w.fut, w.fut_valid, idx)
    methods["zero_velocity"] = _summarise(zero_velocity(w.obs, max_h), w.fut, w.fut_valid, idx)
    methods["constant_velocity"] = _summarise(constant_velocity(w.obs, max_h), w.fut, w.fut_valid, idx)
    if "mlp" not in methods:
        mlp_path = Path(mlp_checkpoint) if mlp_checkpoint else ckpt_io.DEFAULT_MLP
        if mlp_path.is_file():
            mlp = ckpt_io.load(mlp_path)
            methods["mlp"] = _summarise(_model_pred(mlp, w, observe, max_h, encoder, mlp_path), w.fut, w.fut_valid, idx)
        else:
            msg = f"MLP baseline checkpoint {mlp_path} not found: the mlp row is omitted"
            log.warning(msg)
            warnings.append(msg)
    result = {
        "fps": int(FPS) if float(FPS).is_integer() else FPS,
        "observe_s": observe_s,
        "horizons_s": list(horizons_s),
        "windows": len(w),
        "skipped": int(w.skipped_windows),
        "methods": methods,
    }
    return EvalResult(result, warnings)


def _model_pred(ck, w, observe: int, max_h: int, encoder, path: Path) -> np.ndarray:
    cfg = ck.config
    if cfg.observe != observe:
        raise ValueError(f"checkpoint {path}: observes {cfg.observe} frames ({cfg.observe / FPS:g} s), "
                         f"--observe asks for {observe} frames")
    if cfg.horizon < max_h:
        raise ValueError(f"checkpoint {path}: forecasts {cfg.horizon / FPS:g} s, shorter than horizon {max_h / FPS:g} s")
    return _predict(ck.build(), w.obs, w.texts, max_h, encoder)


def format_table(result: dict) -> str:
    """Plain-text table: one row per method and metric, one column per horizon."""
    hs = result["horizons_s"]
    head = f"{'method':<18} {'metric':<5} " + " ".join(f"{f'{h:g}s':>8}" for h in hs)
    lines = [f"windows: {result['windows']} (skipped {result.get('skipped', 0)}), observe {result['observe_s']} s, "
             f"{result['fps']} fps, errors in mm", head, "-" * len(head)]
    for name, row in result["methods"].items():
        for m in METRICS:
            vals = " ".join(f"{'n/a' if v is None else f'{v:.1f}':>8}" for v in row[m])
            lines.append(f"{name:<18} {m:<5} {vals}")
    return "\n".join(lines)


def write_json(result: dict, path: str | Path) -> None:
    Path(path).write_text(json.dumps(result, indent=2) + "\n")


def plot(result: dict, path: str | Path) -> None:
    """Error-vs-horizon figure (one panel per metric) for every method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hs = result["horizons_s"]
    fig, axes = plt.subplots(1, len(METRICS), figsize=(4 * len(METRICS), 3.2))
    for ax, m in zip(axes, METRICS):
        for name, row in result["methods"].items():
            ys = [np.nan if v is None else v for v in row[m]]
            ax.plot(hs, ys, marker="o", label=name)
        ax.set_title(m)
        ax.set_xlabel("horizon (s)")
        ax.set_ylabel("mm")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{result['windows']} windows, observe {result['observe_s']} s")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
