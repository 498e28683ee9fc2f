"""Checkpoints: weights plus everything needed to trust and rebuild them.

A checkpoint is a ``torch.save`` dict with ``kind`` (echo | mlp | simlpe | ar), ``config``, the
skeleton ``layout``, ``fps``, the ``data`` specs it was trained on, the ``code_version``
(``git describe``), ``metrics`` and free ``meta`` (command, training time). Weights can be
stored in fp16 to keep shipped files small; they are loaded back as fp32.
"""

from __future__ import annotations

import logging
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from echo_model.forecast.baselines import ARConfig, AutoregressiveBaseline, MLPBaseline, MLPConfig
from echo_model.forecast.model import EchoConfig, EchoModel
from echo_model.forecast.simlpe import SiMLPe, SiMLPeConfig

log = logging.getLogger("echo_model.forecast.checkpoint")

FORMAT_VERSION = 1
WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
DEFAULT_ECHO = WEIGHTS_DIR / "echo_default.pt"
DEFAULT_MLP = WEIGHTS_DIR / "mlp_default.pt"
DEFAULT_SIMLPE = WEIGHTS_DIR / "simlpe_default.pt"

MODEL_KINDS: dict[str, tuple[type, type]] = {
    "echo": (EchoConfig, EchoModel),
    "mlp": (MLPConfig, MLPBaseline),
    "simlpe": (SiMLPeConfig, SiMLPe),
    "ar": (ARConfig, AutoregressiveBaseline),
}


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable or not one of ours; the message names the file."""


@dataclass
class Checkpoint:
    kind: str
    config: object
    state_dict: dict
    layout: str = "intergen22"
    fps: float = 30.0
    data: list[str] = field(default_factory=list)
    code_version: str = "unknown"
    metrics: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def build(self, device: str = "cpu") -> nn.Module:
        """A model with these weights, in eval mode."""
        _, model_cls = MODEL_KINDS[self.kind]
        model = model_cls(self.config)
        try:
            model.load_state_dict(self.state_dict)
        except RuntimeError as exc:
            raise CheckpointError(f"{self.kind} checkpoint does not match its config: {exc}") from None
        return model.to(device).eval()


def make_config(kind: str, overrides: dict | None = None):
    if kind not in MODEL_KINDS:
        raise ValueError(f"unknown model kind {kind!r}; known: {sorted(MODEL_KINDS)}")
    cfg_cls, _ = MODEL_KINDS[kind]
    return cfg_cls.from_dict(overrides or {})


def build_model(kind: str, config) -> nn.Module:
    return MODEL_KINDS[kind][1](config)


def code_version() -> str:
    """``git describe --always --dirty`` of the checkout, or "unknown" outside git."""
    repo = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--tags"], cwd=repo, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def save(path: str | Path, ckpt: Checkpoint, half: bool = False, extra: dict | None = None) -> Path:
    """Write ``ckpt`` (optionally fp16 weights) plus ``extra`` training state (optimizer...)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {
        k: (v.detach().cpu().half() if half and v.is_floating_point() else v.detach().cpu())
        for k, v in ckpt.state_dict.items()
    }
    payload = {
        "format": FORMAT_VERSION,
        "kind": ckpt.kind,
        "config": ckpt.config.to_dict(),
        "state_dict": state,
        "layout": ckpt.layout,
        "fps": ckpt.fps,
        "data": list(ckpt.data),
        "code_version": ckpt.code_version,
        "metrics": ckpt.metrics,
        "meta": ckpt.meta,
    }
    if extra:
        payload["train_state"] = extra
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)  # never leave a half-written checkpoint behind
    return path


def load(path: str | Path, with_train_state: bool = False):
    """Read a checkpoint; returns Checkpoint (and the train state dict when asked)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt files
        raise CheckpointError(f"checkpoint {path}: unreadable ({exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT_VERSION or payload.get("kind") not in MODEL_KINDS:
        raise CheckpointError(f"checkpoint {path}: not an ECHO-HRI checkpoint (format {FORMAT_VERSION})")
    try:
        config = make_config(payload["kind"], payload["config"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path}: bad config ({exc})") from exc
    state = {k: (v.float() if v.is_floating_point() else v) for k, v in payload["state_dict"].items()}
    ckpt = Checkpoint(
        kind=payload["kind"],
        config=config,
        state_dict=state,
        layout=payload.get("layout", "intergen22"),
        fps=float(payload.get("fps", 30.0)),
        data=list(payload.get("data", [])),
        code_version=payload.get("code_version", "unknown"),
        metrics=payload.get("metrics", {}),
        meta=payload.get("meta", {}),
    )
    if with_train_state:
        return ckpt, payload.get("train_state")
    return ckpt
