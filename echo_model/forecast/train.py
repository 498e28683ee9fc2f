"""Training loop shared by ECHO and the learned baselines.

AdamW, linear warm-up for ``warmup_epochs`` then exponential decay per epoch (the paper's
schedule), masked losses so partial SBU windows train on their real frames only, and
augmentation (rotation about Y, left/right mirror, person swap, text dropout). Every epoch
writes the checkpoint plus a ``.resume`` sidecar (optimizer, schedule, RNG) so ``--resume``
continues an interrupted run bit-for-bit in data order; the sidecar is removed when the
run completes unless ``keep_state``.

Note: with ``person_frame=True`` ECHO (and the MLP, which uses per-person frames) is invariant
to rotations about Y by construction, so the rotation augmentation only matters for the
``person_frame=False`` variant; it is kept on because it costs nothing and guards that one.
"""

from __future__ import annotations

import copy
import logging
import math
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from echo_model.forecast import checkpoint as ckpt_io
from echo_model.forecast.losses import LossWeights, echo_loss
from protocol.layouts import INTERGEN22_JOINTS

log = logging.getLogger("echo_model.forecast.train")

FPS = 30.0


def _mirror_index() -> list[int]:
    idx = []
    for name in INTERGEN22_JOINTS:
        if name.startswith("l_"):
            name = "r_" + name[2:]
        elif name.startswith("r_"):
            name = "l_" + name[2:]
        idx.append(INTERGEN22_JOINTS.index(name))
    return idx


MIRROR = _mirror_index()


@dataclass
class TrainConfig:
    data: list[str]
    out: str
    model: str = "echo"
    epochs: int = 30
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-2
    warmup_epochs: int = 5
    decay: float = 0.93              # per epoch after warm-up
    grad_clip: float = 1.0
    seed: int = 0
    device: str = "cpu"
    stride: int = 2                  # window stride (frames at 30 fps)
    min_future: int = 5              # partial windows need this many real future frames
    augment: bool = True
    text_dropout: float = 0.2        # train the "no intent" token too (live scenes often have none)
    paraphrases: bool = True         # a class's text is drawn from its training paraphrases (text.TRAIN_PARAPHRASES)
    speed: float = 0.0               # speed augmentation: resample windows by a factor in [1-speed, 1+speed] (half of them)
    root_shift: float = 0.0          # std (m) of a random floor-plane shift of each person (the dyad's spacing varies)
    ema: float = 0.0                 # exponential moving average of the weights (0 = off); val and checkpoint use it
    gate_ramp: bool = False          # no epochs: ECHO's path gate becomes a ramp over the horizon chosen on val
    train_only: str | None = None    # comma-separated parameter-name prefixes to train; the rest is frozen
    simlpe_lr_scale: float = 0.3     # ECHO's siMLPe path learns at this share of lr (it diverges at 1e-3); 0 = frozen
    loss: LossWeights | None = None  # None: default_loss(model)
    model_config: dict = field(default_factory=dict)  # overrides of EchoConfig / MLPConfig
    val_data: list[str] = field(default_factory=list)
    init: str | None = None          # fine-tune from this checkpoint's weights
    init_path: str | None = None     # ECHO's siMLPe path starts from this trained siMLPe checkpoint
    resume: bool = False
    half: bool = False               # store fp16 weights (shipped files)
    keep_state: bool = False
    threads: int | None = None
    max_minutes: float | None = None  # stop after the epoch that crosses this wall time
    progress: bool = True
    command: str = ""


def default_loss(model: str) -> LossWeights:
    """The loss a model kind trains with by default (siMLPe: the paper's L2 + velocity)."""
    if model == "simlpe":
        return LossWeights(int=0.0, bone=0.0, vel=1.0, l2=True)
    return LossWeights()


@dataclass
class Batches:
    """Training windows as tensors plus text-embedding indices (text embedded once)."""

    obs: Tensor
    obs_valid: Tensor
    fut: Tensor
    fut_valid: Tensor
    text_idx: Tensor          # (N,) index into text_table, -1 = no intent
    text_table: Tensor        # (U, 384)
    text_alts: Tensor | None = None  # (N, K) alternative texts per window (paraphrases), column 0 = text_idx

    def __len__(self) -> int:
        return int(self.obs.shape[0])


def load_windows(specs: list[str], observe: int, horizon: int, stride: int, min_future: int):
    """Windows of every spec at 30 fps (partial futures allowed, masked)."""
    from echo_model.data.spec import load
    from echo_model.data.windows import make_windows

    parts = []
    for spec in specs:
        seqs = load(spec)
        if not seqs:
            raise ValueError(f"data spec {spec!r}: no sequences")
        w = make_windows(seqs, observe, horizon, stride=stride, fps=FPS, allow_partial=True, min_future=min_future)
        if len(w) == 0:
            raise ValueError(f"data spec {spec!r}: no window of {observe}+{min_future} frames at {FPS:g} fps")
        log.info("%s: %d windows (%d sequences too short)", spec, len(w), w.skipped)
        parts.append(w)
    persons = {w.obs.shape[1] for w in parts}
    if len(persons) > 1:
        raise ValueError(f"data specs {specs} mix person counts {sorted(persons)}")
    return parts


def _check_windows(parts, model_cfg) -> None:
    for w in parts:
        if w.obs.shape[2] != model_cfg.observe or w.fut.shape[2] != model_cfg.horizon:
            raise ValueError(f"windows of {w.obs.shape[2]}+{w.fut.shape[2]} frames do not match the model's "
                             f"{model_cfg.observe}+{model_cfg.horizon}")
        if len(w) == 0:
            raise ValueError("no training windows")


def to_batches(parts, text_encoder, paraphrases: bool = False) -> Batches:
    """Stack windows; with ``paraphrases`` a window of a known class may use any of its training paraphrases."""
    from echo_model.forecast.text import TRAIN_PARAPHRASES, normalise

    obs = np.concatenate([w.obs for w in parts])
    texts = [normalise(t) for w in parts for t in w.texts]
    labels = [lab for w in parts for lab in w.labels]
    alts = [([t, *TRAIN_PARAPHRASES.get(lab, ())] if (t and paraphrases) else [t]) for t, lab in zip(texts, labels)]
    keys = sorted({normalise(a) for row in alts for a in row if a})
    if keys:
        text_encoder.prefetch(keys)
    table = torch.stack([text_encoder.embed(k) for k in keys]) if keys else torch.zeros(0, 384)
    pos = {k: i for i, k in enumerate(keys)}
    width = max(len(r) for r in alts) if alts else 1
    alt_idx = torch.tensor([[pos.get(normalise(r[j % len(r)]) or "", -1) for j in range(width)] for r in alts],
                           dtype=torch.long).reshape(len(alts), width)
    idx = alt_idx[:, 0].clone()
    return Batches(
        obs=torch.from_numpy(obs),
        obs_valid=torch.from_numpy(np.concatenate([w.obs_valid for w in parts])),
        fut=torch.from_numpy(np.concatenate([w.fut for w in parts])),
        fut_valid=torch.from_numpy(np.concatenate([w.fut_valid for w in parts])),
        text_idx=idx,
        text_table=table,
        text_alts=alt_idx if width > 1 else None,
    )


def speed_resample(obs: Tensor, obs_valid: Tensor, fut: Tensor, fut_valid: Tensor, factor: Tensor):
    """Play each window ``factor`` (B,) times as fast by linear interpolation in time.

    Frame k of the new window is the old window at time k * factor (from its first frame);
    frames past the end of the old window, or between invalid frames, become invalid.
    """
    b, p, to = obs.shape[:3]
    seq = torch.cat([obs, fut], dim=2).transpose(1, 2)  # (B, T, P, J, 3)
    val = torch.cat([obs_valid, fut_valid], dim=2).transpose(1, 2)  # (B, T, P, J)
    t_len = seq.shape[1]
    t = torch.arange(t_len, dtype=seq.dtype)[None] * factor[:, None]  # (B, T)
    inside = t <= t_len - 1
    t = t.clamp(max=t_len - 1)
    i0 = t.floor().long()
    i1 = (i0 + 1).clamp(max=t_len - 1)
    a = (t - i0.to(t.dtype)).view(b, t_len, 1, 1, 1)
    bi = torch.arange(b)[:, None]
    new = (1 - a) * seq[bi, i0] + a * seq[bi, i1]
    new_v = val[bi, i0] & val[bi, i1] & inside[:, :, None, None]
    new, new_v = new.transpose(1, 2), new_v.transpose(1, 2)
    return new[:, :, :to], new_v[:, :, :to], new[:, :, to:], new_v[:, :, to:]


def augment(obs: Tensor, obs_valid: Tensor, fut: Tensor, fut_valid: Tensor, gen: torch.Generator,
            speed: float = 0.0, root_shift: float = 0.0):
    """Random rotation about Y, mirror (x -> -x with left/right swapped), person swap; optionally
    speed resampling (half of the windows, factor in [1 - speed, 1 + speed]) and a random
    floor-plane shift of each person (std ``root_shift`` m)."""
    b = obs.shape[0]
    if speed > 0:
        factor = 1.0 + (torch.rand(b, generator=gen) * 2 - 1) * speed
        factor = torch.where(torch.rand(b, generator=gen) < 0.5, factor, torch.ones_like(factor))
        obs, obs_valid, fut, fut_valid = speed_resample(obs, obs_valid, fut, fut_valid, factor)
    if root_shift > 0:
        shift = torch.randn(b, obs.shape[1], 1, 1, 3, generator=gen) * root_shift
        shift[..., 1] = 0.0
        obs, fut = obs + shift, fut + shift
    angle = torch.rand(b, generator=gen) * 2 * math.pi
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    rot = torch.stack([torch.stack([c, zero, s], -1), torch.stack([zero, one, zero], -1), torch.stack([-s, zero, c], -1)], -2)
    obs = torch.einsum("bij,b...j->b...i", rot, obs)
    fut = torch.einsum("bij,b...j->b...i", rot, fut)
    mirror = torch.rand(b, generator=gen) < 0.5
    if mirror.any():
        flip = torch.tensor([-1.0, 1.0, 1.0])
        m = mirror.view(b, 1, 1, 1, 1)
        obs = torch.where(m, obs[..., MIRROR, :] * flip, obs)
        fut = torch.where(m, fut[..., MIRROR, :] * flip, fut)
        mv = mirror.view(b, 1, 1, 1)
        obs_valid = torch.where(mv, obs_valid[..., MIRROR], obs_valid)
        fut_valid = torch.where(mv, fut_valid[..., MIRROR], fut_valid)
    if obs.shape[1] == 2:
        swap = (torch.rand(b, generator=gen) < 0.5).view(b, 1, 1, 1, 1)
        obs, fut = torch.where(swap, obs.flip(1), obs), torch.where(swap, fut.flip(1), fut)
        obs_valid = torch.where(swap[..., 0], obs_valid.flip(1), obs_valid)
        fut_valid = torch.where(swap[..., 0], fut_valid.flip(1), fut_valid)
    return obs, obs_valid, fut, fut_valid


def lr_lambda(warmup: int, decay: float):
    def f(epoch: int) -> float:
        if epoch < warmup:
            return (epoch + 1) / warmup
        return decay ** (epoch - warmup)

    return f


def _texts_for(batch_idx: Tensor, data: Batches, drop: float, gen: torch.Generator | None):
    idx = data.text_idx[batch_idx]
    if data.text_alts is not None and gen is not None:  # training: any paraphrase of the class
        col = torch.randint(0, data.text_alts.shape[1], (len(batch_idx),), generator=gen)
        idx = data.text_alts[batch_idx, col]
    if drop > 0 and gen is not None:
        idx = torch.where(torch.rand(idx.shape, generator=gen) < drop, torch.full_like(idx, -1), idx)
    has = idx >= 0
    if data.text_table.shape[0] == 0:
        return torch.zeros(len(idx), 384), has
    return data.text_table[idx.clamp_min(0)] * has[:, None], has


@torch.no_grad()
def masked_jpe_mm(model, data: Batches, device: str, batch_size: int = 256) -> float:
    """Mean per-joint error (mm) over all valid future joints: the validation number."""
    return _masked_jpe_mm(_val_predictions(model, data, device, batch_size), data)


def _masked_jpe_mm(pred: Tensor, data: Batches) -> float:
    err = (pred - data.fut).norm(dim=-1)
    v = data.fut_valid
    return 1000.0 * float(err[v].sum()) / max(int(v.sum()), 1)


def _val_predictions(model, data: Batches, device: str, batch_size: int = 256) -> Tensor:
    """The model's forecasts of every window of ``data`` (no text dropout); leaves it in train mode."""
    from echo_model.forecast.model import EchoModel

    kw = {"need_ind": False} if isinstance(model, EchoModel) else {}
    model.eval()
    out = []
    with torch.no_grad():
        for start in range(0, len(data), batch_size):
            sl = torch.arange(start, min(start + batch_size, len(data)))
            emb, has = _texts_for(sl, data, 0.0, None)
            out.append(model(data.obs[sl].to(device), emb.to(device), has.to(device), **kw)["pred"].cpu())
    model.train()
    return torch.cat(out)


def _loss_weights(cfg: TrainConfig, model_cfg) -> LossWeights:
    w = cfg.loss if cfg.loss is not None else default_loss(cfg.model)
    if not getattr(model_cfg, "use_l_ind", True):
        w = replace(w, ind=0.0)
    return w


def train(cfg: TrainConfig, text_encoder=None, windows=None, val_windows=None) -> dict:
    """Train; returns a summary (epochs, losses, time, val error). Writes ``cfg.out``.

    ``windows``/``val_windows`` (lists of ``data.windows.Windows``) replace loading
    ``cfg.data``/``cfg.val_data`` (used by tests and scripts that build windows themselves).
    """
    from echo_model.forecast.text import TextEncoder

    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError("--device cuda: CUDA is not available on this machine")
    out = Path(cfg.out)
    state_path = out.with_name(out.name + ".resume")
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)

    model_cfg = ckpt_io.make_config(cfg.model, cfg.model_config)
    model = ckpt_io.build_model(cfg.model, model_cfg)
    if cfg.init:
        src = ckpt_io.load(cfg.init)
        if src.kind != cfg.model:
            raise ValueError(f"--init {cfg.init}: is a {src.kind!r} checkpoint, training {cfg.model!r}")
        missing, unexpected = model.load_state_dict(src.state_dict, strict=False)
        if unexpected or missing:
            log.warning("--init %s: %d missing, %d unexpected keys", cfg.init, len(missing), len(unexpected))
        log.info("initialised from %s", cfg.init)
    if cfg.init_path:
        _init_simlpe_path(model, cfg.init_path)
    model.to(cfg.device).train()

    text_encoder = text_encoder or TextEncoder()
    val = None
    if val_windows is not None or cfg.val_data:
        vparts = val_windows if val_windows is not None else load_windows(cfg.val_data, model_cfg.observe, model_cfg.horizon, 1, 1)
        _check_windows(vparts, model_cfg)
        val = to_batches(vparts, text_encoder)
    if cfg.gate_ramp:  # chosen on val alone: the training windows are not loaded
        return _gate_ramp(cfg, model, model_cfg, val)
    parts = windows if windows is not None else load_windows(cfg.data, model_cfg.observe, model_cfg.horizon, cfg.stride, cfg.min_future)
    _check_windows(parts, model_cfg)
    data = to_batches(parts, text_encoder, paraphrases=cfg.paraphrases)
    weights = _loss_weights(cfg, model_cfg)

    ema = copy.deepcopy(model).eval() if cfg.ema > 0 else None
    opt = torch.optim.AdamW(_param_groups(model, cfg), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(cfg.warmup_epochs, cfg.decay))
    start_epoch, history, elapsed_before = 0, [], 0.0
    if cfg.resume:
        if not out.is_file() or not state_path.is_file():
            raise ValueError(f"--resume: {out} or its state {state_path} does not exist")
        prev = ckpt_io.load(out)
        state = torch.load(state_path, map_location="cpu", weights_only=True)
        model.load_state_dict(state["model"])  # full precision even when the checkpoint is fp16
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        gen.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        if ema is not None:
            ema.load_state_dict(state["ema"])
        start_epoch, history = int(state["epoch"]), list(prev.metrics.get("history", []))
        elapsed_before = float(prev.meta.get("train_time_s", 0.0))
        log.info("resuming %s at epoch %d", out, start_epoch)

    from tqdm import tqdm

    n = len(data)
    t0 = time.perf_counter()
    epoch = start_epoch
    for epoch in range(start_epoch, cfg.epochs):
        perm = torch.randperm(n, generator=gen)
        bar = tqdm(range(0, n, cfg.batch_size), desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not cfg.progress,
                   leave=False, file=sys.stderr)
        sums: dict[str, float] = {}
        steps = 0
        for start in bar:
            idx = perm[start:start + cfg.batch_size]
            obs, obs_v, fut, fut_v = data.obs[idx], data.obs_valid[idx], data.fut[idx], data.fut_valid[idx]
            if cfg.augment:
                obs, obs_v, fut, fut_v = augment(obs, obs_v, fut, fut_v, gen, cfg.speed, cfg.root_shift)
            emb, has = _texts_for(idx, data, cfg.text_dropout, gen)
            dev = cfg.device
            out_t = model(obs.to(dev), emb.to(dev), has.to(dev))
            loss, terms = echo_loss(out_t, fut.to(dev), fut_v.to(dev), obs.to(dev), obs_v.to(dev), weights)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            if ema is not None:
                _ema_update(ema, model, cfg.ema)
            steps += 1
            sums["loss"] = sums.get("loss", 0.0) + float(loss.detach())
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
            bar.set_postfix(loss=f"{sums['loss'] / steps:.4f}")
        sched.step()
        row = {"epoch": epoch + 1, "lr": opt.param_groups[0]["lr"], **{k: v / max(steps, 1) for k, v in sums.items()}}
        kept = ema if ema is not None else model  # what is validated and saved
        if val is not None:
            row["val_jpe_mm"] = masked_jpe_mm(kept, val, cfg.device)
        history.append(row)
        elapsed = elapsed_before + time.perf_counter() - t0
        log.info("epoch %d/%d loss %.5f%s (%.0f s)", epoch + 1, cfg.epochs, row["loss"],
                 f" val JPE {row['val_jpe_mm']:.1f} mm" if "val_jpe_mm" in row else "", elapsed)
        _save(cfg, kept, model_cfg, history, elapsed)
        state = {"model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                 "generator": gen.get_state(), "torch_rng": torch.get_rng_state(), "epoch": epoch + 1}
        if ema is not None:
            state["ema"] = ema.state_dict()
        torch.save(state, state_path)
        if cfg.max_minutes is not None and elapsed > 60 * cfg.max_minutes:
            log.warning("stopping after epoch %d: %.1f min > max_minutes=%g", epoch + 1, elapsed / 60, cfg.max_minutes)
            break
    elapsed = elapsed_before + time.perf_counter() - t0
    if not history:
        raise ValueError(f"nothing to train: start epoch {start_epoch} >= epochs {cfg.epochs}")
    completed = history[-1]["epoch"] >= cfg.epochs
    if completed and not cfg.keep_state and state_path.exists():
        state_path.unlink()
    return {"epochs": history[-1]["epoch"], "history": history, "train_time_s": elapsed, "windows": n,
            "completed": completed, "out": str(out)}


RAMP_OFFSETS = tuple(x / 2 for x in range(-12, 3))   # a: gate logit before the first future frame
RAMP_SLOPES = tuple(float(x) for x in range(0, 15))  # b: logit rise over the whole horizon


def choose_gate_ramp(model, val: Batches, device: str = "cpu") -> tuple[float, float, float]:
    """The gate ``logit(h) = a + b * (h + 1) / H`` (same for every joint) with the lowest val JPE.

    A gate fitted on the training split trusts whichever part fits that split best (both parts
    have seen it); two numbers chosen on held-out windows do not. Returns (a, b, val JPE mm).
    """
    gate = model.path_gate
    saved = gate.detach().clone()
    with torch.no_grad():
        gate.fill_(30.0)
        net = _val_predictions(model, val, device)
        gate.fill_(-30.0)
        base = _val_predictions(model, val, device)
        gate.copy_(saved)
    h = net.shape[2]
    best = (float("inf"), 0.0, 0.0)
    for a in RAMP_OFFSETS:
        for b in RAMP_SLOPES:
            w = torch.sigmoid(ramp_logits(a, b, h)).view(1, 1, h, 1, 1)
            best = min(best, (_masked_jpe_mm(base + w * (net - base), val), a, b))
    return best[1], best[2], best[0]


def ramp_logits(a: float, b: float, horizon: int) -> Tensor:
    """(horizon,) gate logits ``a + b * (h + 1) / horizon``."""
    return a + b * torch.arange(1, horizon + 1, dtype=torch.float32) / horizon


def _gate_ramp(cfg: TrainConfig, model, model_cfg, val: Batches | None) -> dict:
    if val is None or getattr(model, "path_gate", None) is None:
        raise ValueError("--gate-ramp needs --val and a model with a path and its gate (--set path_gate=true)")
    t0 = time.perf_counter()
    a, b, jpe = choose_gate_ramp(model, val, cfg.device)
    h = model_cfg.horizon
    with torch.no_grad():
        model.path_gate.copy_(ramp_logits(a, b, h).view(h, 1, 1).expand_as(model.path_gate))
    elapsed = time.perf_counter() - t0
    log.info("gate ramp a=%+.1f b=%.0f: val JPE %.1f mm (%d x %d grid)", a, b, jpe, len(RAMP_OFFSETS), len(RAMP_SLOPES))
    history = [{"epoch": 0, "gate_ramp": [a, b], "val_jpe_mm": jpe}]
    _save(cfg, model, model_cfg, history, elapsed)
    return {"epochs": 0, "history": history, "train_time_s": elapsed, "windows": 0, "completed": True, "out": cfg.out}


def _init_simlpe_path(model, path: str) -> None:
    """Load a trained siMLPe into ECHO's per-person path and zero the decoder's output layer.

    ECHO then starts as exactly that siMLPe forecast, and training learns what the transformer,
    the text and the other person add to it.
    """
    src = ckpt_io.load(path)
    if src.kind != "simlpe":
        raise ValueError(f"--init-path {path}: is a {src.kind!r} checkpoint, needs a 'simlpe' one")
    if getattr(model, "simlpe", None) is None:
        raise ValueError(f"--init-path {path}: the model has no siMLPe path (--set simlpe_path=true)")
    core = {k[len("core."):]: v for k, v in src.state_dict.items() if k.startswith("core.")}
    try:
        model.simlpe.load_state_dict(core)
    except RuntimeError as exc:
        raise ValueError(f"--init-path {path}: does not fit the path (simlpe_blocks must equal its n_blocks): "
                         f"{str(exc).splitlines()[0]}") from None
    if not model.config.path_gate:  # the decoder now corrects the path's forecast: start from it
        out = model.decoder.net[-1]
        torch.nn.init.zeros_(out.weight)
        torch.nn.init.zeros_(out.bias)
    log.info("siMLPe path initialised from %s", path)


def _param_groups(model, cfg: TrainConfig) -> list[dict]:
    """One group, or two for ECHO with a siMLPe path (that path at ``simlpe_lr_scale`` x lr).

    ``simlpe_lr_scale=0`` freezes the path (no gradient at all: a 48-block path's backward
    pass is most of a training step).
    """
    if cfg.train_only:
        prefixes = tuple(x.strip() for x in cfg.train_only.split(",") if x.strip())
        chosen = []
        for n, p in model.named_parameters():
            p.requires_grad_(n.startswith(prefixes))
            if p.requires_grad:
                chosen.append(p)
        if not chosen:
            raise ValueError(f"--train-only {cfg.train_only!r}: matches no parameter")
        return [{"params": chosen}]
    path = [p for n, p in model.named_parameters() if n.startswith("simlpe.")]
    rest = [p for n, p in model.named_parameters() if not n.startswith("simlpe.")]
    if not path or cfg.simlpe_lr_scale == 1.0:
        return [{"params": list(model.parameters())}]
    if cfg.simlpe_lr_scale == 0.0:
        for p in path:
            p.requires_grad_(False)
        return [{"params": rest}]
    return [{"params": rest}, {"params": path, "lr": cfg.lr * cfg.simlpe_lr_scale}]


@torch.no_grad()
def _ema_update(ema, model, decay: float) -> None:
    for e, p in zip(ema.parameters(), model.parameters()):
        e.mul_(decay).add_(p.detach(), alpha=1.0 - decay)
    for e, b in zip(ema.buffers(), model.buffers()):
        e.copy_(b)


def _save(cfg: TrainConfig, model, model_cfg, history: list[dict], elapsed: float) -> None:
    meta = {
        "train_time_s": round(elapsed, 1),
        "command": cfg.command or " ".join(shlex.quote(a) for a in sys.argv),
        "train_config": {**{k: v for k, v in asdict(cfg).items() if k not in ("command",)},
                         "loss": asdict(_loss_weights(cfg, model_cfg))},
        "torch": str(torch.__version__),
        "threads": torch.get_num_threads(),
    }
    metrics = {"history": history, "final_loss": history[-1].get("loss")}
    if "val_jpe_mm" in history[-1]:
        metrics["val_jpe_mm"] = history[-1]["val_jpe_mm"]
    ckpt = ckpt_io.Checkpoint(
        kind=cfg.model, config=model_cfg, state_dict=model.state_dict(), fps=FPS, data=list(cfg.data),
        code_version=ckpt_io.code_version(), metrics=metrics, meta=meta,
    )
    ckpt_io.save(cfg.out, ckpt, half=cfg.half)


__all__ = ["TrainConfig", "train", "augment", "default_loss", "lr_lambda", "masked_jpe_mm", "speed_resample"]
