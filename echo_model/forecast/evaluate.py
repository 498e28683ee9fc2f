"""Evaluate ECHO against the baselines on a data spec (``echo-hri eval``).

Windows of observe + the largest horizon are cut at stride 1 without padding; windows that
cannot hold the largest horizon are skipped and counted (``skipped``). Every method sees the
same windows. Default horizons are 0.2/0.5/1.0/1.5 s, reduced to those that at least half
of the sequences can hold after the observation (SBU clips are mostly < 2 s, so SBU gets
0.2/0.5/1.0): a horizon only a few long clips reach would be a statistic of those few.

The JSON result holds ``{"fps", "observe_s", "horizons_s", "windows", "skipped",
"methods": {name: {"JPE": [...], "AJPE": [...], "FDE": [...]}}}`` in millimetres, and for an
honest reading: ``intent`` (the text protocol: ``label`` = each clip's own text, ``none``, a
fixed sentence, or ``heldout:K`` = the K-th held-out paraphrase of each clip's class),
``clips`` (distinct clips the windows come from), ``ci95`` (per method and metric, one
``[lo, hi]`` per horizon: a percentile bootstrap over clips, since windows of one clip are not
independent), ``per_label`` (JPE per horizon per class label, per method) and
``label_windows``. The ``mlp``/``simlpe`` rows appear only when their checkpoints exist;
otherwise a warning says which was left out.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from echo_model.progress import QUIET, Progress

from echo_model.forecast.baselines import constant_velocity, zero_velocity
from echo_model.forecast.metrics import error_sums, horizon_indices

log = logging.getLogger("echo_model.forecast.evaluate")

DEFAULT_HORIZONS_S = (0.2, 0.5, 1.0, 1.5)
FPS = 30.0
METRICS = ("JPE", "AJPE", "FDE")
INTENT_MODES = ("label", "none")
BOOTSTRAP = 1000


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


def _predict(model, obs: np.ndarray, texts: list[str | None], horizon: int, text_encoder, batch_size: int = 256) -> np.ndarray:
    import torch

    from echo_model.forecast.model import EchoModel

    out = []
    with torch.inference_mode():
        for s in range(0, len(obs), batch_size):
            emb, has = text_encoder.batch([t or None for t in texts[s:s + batch_size]])
            kw = {"need_ind": False} if isinstance(model, EchoModel) else {}
            pred = model(torch.from_numpy(obs[s:s + batch_size]), emb, has, **kw)["pred"]
            out.append(pred[:, :, :horizon].numpy())
    return np.concatenate(out) if out else np.zeros((0, *obs.shape[1:2], horizon, 22, 3), np.float32)


def _mm(values) -> list:
    return [None if not math.isfinite(v) else round(float(v), 2) for v in values]


def _ratio(total: np.ndarray, count: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


@dataclass
class Scores:
    """One method's per-window error sums at the evaluated horizons: {metric: (sum (N,K), count (N,K))}."""

    sums: dict[str, tuple[np.ndarray, np.ndarray]]

    @classmethod
    def of(cls, pred: np.ndarray, fut: np.ndarray, valid: np.ndarray, idx: list[int]) -> "Scores":
        return cls({m: (t[:, idx], c[:, idx]) for m, (t, c) in error_sums(pred, fut, valid).items()})

    def means(self) -> dict[str, list]:
        return {m: _mm(_ratio(t.sum(0), c.sum(0))) for m, (t, c) in self.sums.items()}

    def ci95(self, clip: np.ndarray, draws: np.ndarray) -> dict[str, list]:
        """Percentile bootstrap over clips. ``clip`` (N,) clip index per window, ``draws`` (B, C) clip weights."""
        out = {}
        n_clips = draws.shape[1]
        for m, (t, c) in self.sums.items():
            per_t = np.zeros((n_clips, t.shape[1]))
            per_c = np.zeros((n_clips, t.shape[1]))
            np.add.at(per_t, clip, t)
            np.add.at(per_c, clip, c)
            boot = _ratio(draws @ per_t, draws @ per_c)  # (B, K)
            lo, hi = np.nanpercentile(boot, 2.5, axis=0), np.nanpercentile(boot, 97.5, axis=0)
            out[m] = [[a, b] for a, b in zip(_mm(lo), _mm(hi))]
        return out

    def per_label(self, labels: list[str]) -> dict[str, list]:
        t, c = self.sums["JPE"]
        lab = np.asarray([lbl or "(none)" for lbl in labels])
        return {name: _mm(_ratio(t[lab == name].sum(0), c[lab == name].sum(0))) for name in sorted(set(lab))}


def window_texts(w, intent: str) -> list[str | None]:
    """The intent text each window is given under ``intent`` (see the module docstring)."""
    from echo_model.forecast.text import HELDOUT_PARAPHRASES

    if intent == "label":
        return [t or None for t in w.texts]
    if intent == "none":
        return [None] * len(w)
    if intent.startswith("heldout:"):
        try:
            k = int(intent.split(":", 1)[1])
        except ValueError:
            raise ValueError(f"--intent {intent!r}: expected heldout:N with N an integer") from None
        out = []
        for lbl in w.labels:
            options = HELDOUT_PARAPHRASES.get(lbl)
            if not options or not 0 <= k < len(options):
                raise ValueError(f"--intent {intent!r}: no held-out paraphrase {k} for class label {lbl!r}")
            out.append(options[k])
        return out
    if not intent.strip():
        raise ValueError("--intent: empty text (use 'none' for no intent)")
    return [intent] * len(w)


def evaluate(
    spec: str,
    checkpoint: str | Path | None = None,
    observe_s: float = 0.5,
    horizons_s: list[float] | None = None,
    mlp_checkpoint: str | Path | None = None,
    stride: int = 1,
    intent: str = "label",
    simlpe_checkpoint: str | Path | None = None,
    bootstrap: int = BOOTSTRAP,
    seed: int = 0,
    text_encoder=None,
    progress: Progress = QUIET,
) -> EvalResult:
    """Errors of ECHO, Zero-/Constant-Velocity and (if present) siMLPe and the MLP on ``spec``.

    ``intent`` only changes the text the text-conditioned model is given (see the module
    docstring); every method sees the same windows.
    """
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

    from echo_model.forecast import checkpoint as ckpt_io
    from echo_model.data.resample import resample
    from echo_model.data.spec import load
    from echo_model.data.windows import make_windows
    from echo_model.forecast.text import TextEncoder

    warnings: list[str] = []
    # One step per stage: the data, then each method (the model runs dominate on a CPU).
    bar = progress("eval", total=6, unit="step")
    bar.set_postfix_str("loading data")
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

    bar.update()
    texts = window_texts(w, intent)
    scores: dict[str, Scores] = {}
    encoder = text_encoder or TextEncoder()  # callers evaluating many times pass one (the model loads once)
    echo_path = Path(checkpoint) if checkpoint else ckpt_io.DEFAULT_ECHO
    echo = ckpt_io.load(echo_path)
    echo_name = "echo" if echo.kind == "echo" else echo.kind  # an mlp/simlpe checkpoint is reported as such
    bar.set_postfix_str(f"{echo_name} on {len(w)} windows")
    scores[echo_name] = Scores.of(_model_pred(echo, w, texts, observe, max_h, encoder, echo_path), w.fut, w.fut_valid, idx)
    bar.update()
    scores["zero_velocity"] = Scores.of(zero_velocity(w.obs, max_h), w.fut, w.fut_valid, idx)
    scores["constant_velocity"] = Scores.of(constant_velocity(w.obs, max_h), w.fut, w.fut_valid, idx)
    bar.update(2)
    for name, given, default in (("simlpe", simlpe_checkpoint, ckpt_io.DEFAULT_SIMLPE), ("mlp", mlp_checkpoint, ckpt_io.DEFAULT_MLP)):
        bar.update()
        if name in scores:
            continue
        bar.set_postfix_str(name)
        path = Path(given) if given else default
        if path.is_file():
            ck = ckpt_io.load(path)
            scores[name] = Scores.of(_model_pred(ck, w, texts, observe, max_h, encoder, path), w.fut, w.fut_valid, idx)
        else:
            msg = f"{'MLP' if name == 'mlp' else 'siMLPe'} baseline checkpoint {path} not found: the {name} row is omitted"
            log.warning(msg)
            warnings.append(msg)
    bar.close()
    clip_ids, clip = np.unique(w.seq_index, return_inverse=True)
    rng = np.random.default_rng(seed)
    n_clips = len(clip_ids)
    picks = rng.integers(0, n_clips, size=(bootstrap, n_clips))
    draws = np.zeros((bootstrap, n_clips))
    np.add.at(draws, (np.arange(bootstrap)[:, None], picks), 1.0)
    labels = [lbl or "(none)" for lbl in w.labels]
    result = {
        "fps": int(FPS) if float(FPS).is_integer() else FPS,
        "observe_s": observe_s,
        "horizons_s": list(horizons_s),
        "windows": len(w),
        "skipped": int(w.skipped_windows),
        "methods": {name: sc.means() for name, sc in scores.items()},
        "intent": intent,
        "clips": int(n_clips),
        "ci95": {name: sc.ci95(clip, draws) for name, sc in scores.items()},
        "per_label": {name: sc.per_label(w.labels) for name, sc in scores.items()},
        "label_windows": {name: labels.count(name) for name in sorted(set(labels))},
    }
    return EvalResult(result, warnings)


def _model_pred(ck, w, texts: list[str | None], observe: int, max_h: int, encoder, path: Path) -> np.ndarray:
    cfg = ck.config
    if cfg.observe != observe:
        raise ValueError(f"checkpoint {path}: observes {cfg.observe} frames ({cfg.observe / FPS:g} s), "
                         f"--observe asks for {observe} frames")
    if cfg.horizon < max_h:
        raise ValueError(f"checkpoint {path}: forecasts {cfg.horizon / FPS:g} s, shorter than horizon {max_h / FPS:g} s")
    return _predict(ck.build(), w.obs, texts, max_h, encoder)


def format_table(result: dict) -> str:
    """Plain-text table: one row per method and metric, one column per horizon."""
    hs = result["horizons_s"]
    head = f"{'method':<18} {'metric':<5} " + " ".join(f"{f'{h:g}s':>8}" for h in hs)
    clips = f" from {result['clips']} clips" if "clips" in result else ""
    intent = f", intent {result['intent']}" if "intent" in result else ""
    lines = [f"windows: {result['windows']}{clips} (skipped {result.get('skipped', 0)}), observe {result['observe_s']} s, "
             f"{result['fps']} fps{intent}, errors in mm" + (" [95 % CI over clips]" if "ci95" in result else ""),
             head, "-" * len(head)]
    for name, row in result["methods"].items():
        for m in METRICS:
            vals = " ".join(f"{'n/a' if v is None else f'{v:.1f}':>8}" for v in row[m])
            ci = result.get("ci95", {}).get(name, {}).get(m)
            if ci:
                vals += "   " + " ".join("[n/a]" if lo is None else f"[{lo:.0f},{hi:.0f}]" for lo, hi in ci)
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
