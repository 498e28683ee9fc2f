"""Runtime forecaster: what the live forecast service calls, batched over scenes.

Loads a checkpoint once, keeps the model in eval mode under ``torch.inference_mode`` and
caches intent embeddings per distinct text (bounded, ``INTENT_CACHE``), so a 30 Hz call costs
one network forward and no sentence encoding. ``warm_up`` loads the sentence encoder (seconds)
before a service declares itself up; ``prepare_intent`` encodes a new text (~15 ms) on whatever
thread calls it, so the thread running ``predict`` never waits for it.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from echo_model import checkpoint as ckpt_io
from echo_model.text import TEXT_DIM, TextEncoder, normalise

log = logging.getLogger("echo_model.forecaster")
INTENT_CACHE = 1024  # distinct intent texts whose embeddings are kept


class Forecaster:
    """``predict(obs (B,P,To,22,3) world, intents) -> (B,P,H,22,3)`` world coordinates."""

    def __init__(self, ckpt: ckpt_io.Checkpoint, device: str = "cpu", source: str = "") -> None:
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError(f"forecaster: device {device!r} requested but CUDA is not available")
        self.device = device
        self.checkpoint = ckpt
        self.model = ckpt.build(device)
        cfg = ckpt.config
        self.fps = float(ckpt.fps)
        self.observe_frames = int(cfg.observe)
        self.horizon_frames = int(cfg.horizon)
        self.num_joints = int(cfg.num_joints)
        name = Path(source).stem if source else ckpt.kind
        self.model_id = f"{ckpt.kind}:{name}@{ckpt.code_version}"
        self._text = TextEncoder(device=device, max_cache=INTENT_CACHE)
        self._uses_text = bool(getattr(cfg, "use_text", False))
        self._zero = torch.zeros(TEXT_DIM, device=device)

    @classmethod
    def load(cls, checkpoint: str | Path | None = None, device: str = "cpu") -> "Forecaster":
        """``checkpoint=None`` (or "default") loads the shipped ``echo_default.pt``."""
        path = ckpt_io.DEFAULT_ECHO if checkpoint in (None, "", "default") else Path(checkpoint)
        ckpt = ckpt_io.load(path)
        log.info("loaded %s (%s, %d+%d frames at %g fps)", path, ckpt.kind, ckpt.config.observe, ckpt.config.horizon, ckpt.fps)
        return cls(ckpt, device=device, source=str(path))

    @property
    def uses_text(self) -> bool:
        """Whether intents change this model's forecasts (else they are ignored, not encoded)."""
        return self._uses_text

    def warm_up(self) -> None:
        """Load the sentence encoder (if the model uses text) and run one forward, so neither the
        first intent nor the first frame pays a load."""
        if self._uses_text:
            self._text.load()
        obs = np.zeros((1, 2, self.observe_frames, self.num_joints, 3), np.float32)
        self.predict(obs, ["warm up"] if self._uses_text else None)

    def prepare_intent(self, text: str | None) -> None:
        """Have the embedding of ``text`` cached (thread-safe; a no-op for text-free models)."""
        key = normalise(text)
        if self._uses_text and key is not None:
            self._text.embed(key)

    def _intent_batch(self, intents: list[str | None]) -> tuple[torch.Tensor, torch.Tensor]:
        keys = [normalise(t) for t in intents]
        if not self._uses_text or not any(keys):
            return torch.zeros(len(keys), TEXT_DIM, device=self.device), torch.zeros(len(keys), dtype=torch.bool, device=self.device)
        emb = torch.stack([self._text.embed(k) if k else self._zero for k in keys])
        has = torch.tensor([k is not None for k in keys], dtype=torch.bool, device=self.device)
        return emb, has

    def predict(self, obs: np.ndarray, intents: list[str | None] | None = None) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 5 or obs.shape[3:] != (self.num_joints, 3) or obs.shape[1] not in (1, 2):
            raise ValueError(f"forecaster: obs must be (B, P in 1..2, To, {self.num_joints}, 3), got {obs.shape}")
        if obs.shape[2] < self.observe_frames:
            raise ValueError(f"forecaster: needs {self.observe_frames} observed frames, got {obs.shape[2]}")
        if not np.isfinite(obs).all():
            raise ValueError("forecaster: obs contains NaN or inf")
        obs = obs[:, :, -self.observe_frames:]
        b = obs.shape[0]
        intents = [None] * b if intents is None else list(intents)
        if len(intents) != b:
            raise ValueError(f"forecaster: {len(intents)} intents for a batch of {b} scenes")
        emb, has = self._intent_batch(intents)
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(obs)).to(self.device)
            kw = {"need_ind": False} if self.checkpoint.kind == "echo" else {}  # inference needs no L_ind branch
            pred = self.model(x, emb, has, **kw)["pred"]
        return pred.cpu().numpy().astype(np.float32, copy=False)
