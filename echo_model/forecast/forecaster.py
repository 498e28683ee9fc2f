"""Runtime forecaster: what the live forecast service calls, batched over scenes.

Loads a checkpoint once, keeps the model in eval mode under ``torch.inference_mode`` and
caches intent embeddings per distinct text (bounded, ``INTENT_CACHE``), so a 30 Hz call costs
one network forward and no sentence encoding. ``warm_up`` loads the sentence encoder (seconds)
before a service declares itself up; ``prepare_intent`` encodes a new text (~15 ms) on whatever
thread calls it, so the thread running ``predict`` never waits for it.

``runtime="onnxruntime"`` runs the same network exported to ONNX (one graph per person count,
as the forward branches on it) in ONNX Runtime; the export is checked against torch on load
(``RUNTIME_TOLERANCE_M``) and torch is kept if it differs. bench/inference_bench.py compares them.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from echo_model.forecast import checkpoint as ckpt_io
from echo_model.forecast.text import TEXT_DIM, TextEncoder, normalise

log = logging.getLogger("echo_model.forecast.forecaster")
INTENT_CACHE = 1024  # distinct intent texts whose embeddings are kept
RUNTIMES = ("torch", "onnxruntime")
RUNTIME_TOLERANCE_M = 1e-4  # an exported graph must forecast within this of torch


class _Wrapped(torch.nn.Module):
    """The inference call (no individual branch) as a module of tensors, for export."""

    def __init__(self, model: torch.nn.Module, kind: str) -> None:
        super().__init__()
        self.model, self.kw = model, ({"need_ind": False} if kind == "echo" else {})

    def forward(self, x: torch.Tensor, emb: torch.Tensor, has: torch.Tensor) -> torch.Tensor:
        return self.model(x, emb, has, **self.kw)["pred"]


class OnnxRuntimeModel:
    """The network in ONNX Runtime: one exported graph per person count (1, 2), batch dynamic,
    with a fixed-batch session for one scene (the live call)."""

    def __init__(self, model: torch.nn.Module, kind: str, observe: int, joints: int, threads: int = 1) -> None:
        from echo_model.onnx import Graph

        wrapped = _Wrapped(model, kind)
        self.graphs = {}
        for p in (1, 2):  # the trace fixes the branches on person count: one graph each
            args = (torch.zeros(2, p, observe, joints, 3), torch.zeros(2, TEXT_DIM), torch.ones(2, dtype=torch.bool))
            self.graphs[p] = Graph(wrapped, args, ["x", "emb", "has"], ["pred"],
                                   {"x": 0, "emb": 0, "has": 0, "pred": 0}, threads, fixed=(1,))

    def __call__(self, x: np.ndarray, emb: np.ndarray, has: np.ndarray) -> np.ndarray:
        return self.graphs[x.shape[1]].run({"x": x, "emb": emb, "has": has})[0]


class Forecaster:
    """``predict(obs (B,P,To,22,3) world, intents) -> (B,P,H,22,3)`` world coordinates."""

    def __init__(self, ckpt: ckpt_io.Checkpoint, device: str = "cpu", source: str = "", runtime: str = "torch") -> None:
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
        if runtime not in RUNTIMES:
            raise ValueError(f"forecaster: runtime {runtime!r} is not one of {list(RUNTIMES)}")
        if runtime != "torch" and device != "cpu":
            raise ValueError(f"forecaster: runtime {runtime!r} runs on cpu, not {device!r}")
        self.runtime = "torch"
        self._exported: OnnxRuntimeModel | None = None
        if runtime == "onnxruntime":
            self._use_onnxruntime()

    def _use_onnxruntime(self) -> None:
        """Export, check against torch on a moving two-person input, switch if they agree."""
        exported = OnnxRuntimeModel(self.model, self.checkpoint.kind, self.observe_frames, self.num_joints,
                                    torch.get_num_threads())
        rng = np.random.default_rng(0)
        base = rng.normal(0, 0.3, (1, 1, 1, self.num_joints, 3)).astype(np.float32) + np.float32([0, 1, 0])
        drift = np.linspace(0, 0.2, self.observe_frames, dtype=np.float32)[None, None, :, None, None]
        for p, b in ((2, 3), (2, 1), (1, 3), (1, 1)):  # the dynamic and the fixed-batch sessions
            obs = (base + drift * rng.normal(0, 1, (b, p, 1, 1, 3))).astype(np.float32)  # (b, p, To, J, 3)
            want = self.predict(obs)
            self._exported = exported
            self.runtime = "onnxruntime"
            got = self.predict(obs)
            self._exported, self.runtime = None, "torch"
            err = float(np.abs(got - want).max())
            if not err <= RUNTIME_TOLERANCE_M:
                log.warning("onnxruntime forecasts differ from torch by %.2e m (> %.0e): keeping torch", err,
                            RUNTIME_TOLERANCE_M)
                return
        self._exported, self.runtime = exported, "onnxruntime"
        log.info("runtime onnxruntime (matches torch within %.0e m)", RUNTIME_TOLERANCE_M)

    @classmethod
    def load(cls, checkpoint: str | Path | None = None, device: str = "cpu", runtime: str = "torch") -> "Forecaster":
        """``checkpoint=None`` (or "default") loads the shipped ``echo_default.pt``."""
        path = ckpt_io.DEFAULT_ECHO if checkpoint in (None, "", "default") else Path(checkpoint)
        ckpt = ckpt_io.load(path)
        log.info("loaded %s (%s, %d+%d frames at %g fps)", path, ckpt.kind, ckpt.config.observe, ckpt.config.horizon, ckpt.fps)
        return cls(ckpt, device=device, source=str(path), runtime=runtime)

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
        if self._exported is not None:
            return self._exported(np.ascontiguousarray(obs), emb.cpu().numpy(), has.cpu().numpy())
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(obs)).to(self.device)
            kw = {"need_ind": False} if self.checkpoint.kind == "echo" else {}  # inference needs no L_ind branch
            pred = self.model(x, emb, has, **kw)["pred"]
        return pred.cpu().numpy().astype(np.float32, copy=False)
