"""Train the shared-space ECHO (:mod:`echo_model.retarget.shared_forecast`) on human–human windows.

The shared space stays frozen; only the ECHO trunk and its token projections learn. Loss: the
decoded future poses against the true ones (mean joint distance over valid joints, as JPE) plus
the forecast tokens against the tokens of the true future. Resumable like the retargeter's
training (a state every ``checkpoint_every_s``); stops at ``time_limit_s``.

With ``human_residual`` the token loss covers the latent and root part only (the xyz part is
scored by the pose loss), and a sample's person 1 is shown robot-like (its xyz part read back
from its latent, :meth:`SharedForecaster.robot_like`) with probability ``robot_like_p``: at run
time the robot agent has no xyz pose of its own, and training must have seen that.

With ``scene_prior`` the frozen ECHO's forecast of each window (its tokens) is computed with the
windows' tokens, twice: once with person 1 seen as the human they are and once as a robot would be
(its pseudo-human); a sample shown robot-like uses the second. An agent's forecast tokens are the
prior's plus the trunk's change (:meth:`SharedForecaster.forecast_tokens`) for every loss.
"""

from __future__ import annotations

import hashlib
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from echo_model.forecast.model import to_frame
from echo_model.forecast.train import augment
from echo_model.retarget.model import SharedSpace
from echo_model.retarget.semantics import REQUIRED_JOINTS, canonical_joints, human_segment_directions
from echo_model.retarget.shared_forecast import SharedForecastConfig, SharedForecaster
from protocol.layouts import J

log = logging.getLogger("echo_model.retarget.shared_train")
SEGMENT_JOINTS = REQUIRED_JOINTS + (J["neck"], J["head"])  # the measured joints the six segments are made of
FORMAT = "echo-hri-shared-forecast/1"
DEFAULT_SHARED_FORECAST = Path(__file__).resolve().parents[1] / "weights" / "shared_forecast_default.pt"


@dataclass
class SharedTrainConfig:
    steps: int = 20000
    batch: int = 64
    lr: float = 1e-3
    lr_final: float = 3e-5
    seed: int = 0
    token_weight: float = 1.0
    direction_weight: float = 0.0  # mean (1 - cos) of the decoded poses' segment directions (what hri eval scores)
    robot_like_p: float = 0.5  # human_residual only: person 1 seen as a robot would be
    augment: bool = False  # ECHO's augmentation per batch (echo_model.forecast.train.augment): mirror, swap, speed
    speed: float = 0.0  # with augment: half of the windows played at a speed in [1 - speed, 1 + speed]
    time_limit_s: float | None = None
    checkpoint_every_s: float = 120.0
    log_every: int = 50

    def to_dict(self) -> dict:
        return asdict(self)


def human_fingerprint(space: SharedSpace) -> str:
    """Hash of the human encoder/decoder: a forecaster fits any shared space that shares them."""
    h = hashlib.sha256()
    for k, v in sorted(space.state_dict().items()):
        if k.startswith(("human_", "bone_lengths")):
            h.update(k.encode())
            h.update(v.detach().cpu().numpy().tobytes())
    return h.hexdigest()[:16]


@dataclass
class TokenWindows:
    """A batch of windows as frozen-space tokens, person 0's last observed pose the scene frame."""

    obs: torch.Tensor  # (N, 2, To, F)   [window, agent, frame, token]
    fut: torch.Tensor  # (N, 2, H, F)
    fut_pose: torch.Tensor  # (N, 2, H, 22, 3) scene frame
    fut_valid: torch.Tensor  # (N, 2, H, 22)
    prior: torch.Tensor | None = None  # (N, 2, H, F) tokens of the scene prior's forecast (scene_prior)
    prior_robot_like: torch.Tensor | None = None  # scene_prior: the same with person 1 seen as a robot would be

    def take(self, idx: torch.Tensor) -> "TokenWindows":
        pick = lambda t: None if t is None else t[idx]  # noqa: E731
        return TokenWindows(self.obs[idx], self.fut[idx], self.fut_pose[idx], self.fut_valid[idx], pick(self.prior),
                            pick(self.prior_robot_like))


@torch.no_grad()
def tokenize(model: SharedForecaster, obs: torch.Tensor, fut: torch.Tensor, fut_valid: torch.Tensor,
             chunk: int = 256) -> TokenWindows:
    """(N, 2, To|H, 22, 3) world poses → tokens of both persons in person 0's scene frame (``chunk``
    windows at a time)."""
    parts = []
    for i in range(0, len(obs), chunk):
        o, f = obs[i:i + chunk], fut[i:i + chunk]
        origin, rot = model.scene_frame(o[:, 0])
        xo, xf = to_frame(o, origin, rot), to_frame(f, origin, rot)
        tok = lambda x: torch.stack([model.human_tokens(x[:, 0]), model.human_tokens(x[:, 1])], 1)  # noqa: E731
        tok_o = tok(xo)
        part = (tok_o, tok(xf), xf)
        if model.config.scene_prior:
            part += (torch.stack(model.priors_of(tok_o, o[:, 0], o[:, 1], origin, rot), 1),
                     torch.stack(model.priors_of(tok_o, o[:, 0], None, origin, rot), 1))  # person 1 as a robot
        parts.append(part)
    cat = [torch.cat(x) for x in zip(*parts)]
    return TokenWindows(*cat[:3], fut_valid, *cat[3:])


def loss_terms(model: SharedForecaster, obs_tok: torch.Tensor, fut_tok: torch.Tensor, fut_pose: torch.Tensor,
               fut_valid: torch.Tensor, frames: torch.Tensor, token_weight: float, prior: torch.Tensor | None = None,
               direction_weight: float = 0.0) -> dict[str, torch.Tensor]:
    """Token loss on every future frame; pose loss (decoded, scene frame) on the sampled ``frames``,
    and with ``direction_weight`` a segment-direction term there (upper arms, forearms, torso, head:
    the directions ``hri eval`` scores a robot on, which a position loss weighs little).
    ``prior`` (B, 2, H, F): the scene prior's tokens, if any."""
    priors = (None, None) if prior is None else (prior[:, 0], prior[:, 1])
    pred, ref = model.forecast_tokens(obs_tok, priors)  # (B, 2, H, F) each
    fm = fut_valid.any(dim=-1).float()[..., None]  # frames with any real joint (not padding)
    core = model.core_dim
    tok = (((pred[..., :core] - fut_tok[..., :core]) ** 2) * fm).sum() / (fm.sum() * core).clamp_min(1.0)
    sub = pred[:, :, frames]  # (B, 2, k, F)
    b = sub.shape[0]
    ref = ref[:, :, frames].reshape(b * 2, len(frames), -1)
    poses = model.human_pose(sub.reshape(b * 2, len(frames), -1), ref).reshape(b, 2, len(frames), 22, 3)
    err = (poses - fut_pose[:, :, frames]).norm(dim=-1)
    m = fut_valid[:, :, frames].float()
    pose = (err * m).sum() / m.sum().clamp_min(1.0)
    terms = {"pose_m": pose, "token": tok, "total": pose + token_weight * tok}
    if direction_weight:
        dirs = lambda x: human_segment_directions(canonical_joints(x))  # noqa: E731  (pelvis from the hips, as eval)
        cos = (dirs(poses) * dirs(fut_pose[:, :, frames])).sum(-1)
        whole = (m[..., list(SEGMENT_JOINTS)].min(dim=-1).values > 0).float()  # frames whose scored joints are real
        terms["direction"] = ((1.0 - cos).mean(-1) * whole).sum() / whole.sum().clamp_min(1.0)
        terms["total"] = terms["total"] + direction_weight * terms["direction"]
    return terms


def train_shared(model: SharedForecaster, windows, cfg: SharedTrainConfig, resume: dict | None = None,
                 on_checkpoint: Callable[[dict], None] | None = None, pose_frames: int = 8) -> dict:
    """Train on ``windows`` (:class:`echo_model.data.windows.Windows`, two persons). Returns a summary."""
    if len(windows) == 0:
        raise ValueError("no training windows")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed + (resume["step"] if resume else 0))
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=1e-4)
    first, prior_s, history = 1, 0.0, []
    if resume is not None:
        model.echo.load_state_dict(resume["model"])
        opt.load_state_dict(resume["optimizer"])
        first, prior_s, history = resume["step"] + 1, resume["seconds"], list(resume["history"])
    obs_all, fut_all = torch.as_tensor(windows.obs, dtype=torch.float32), torch.as_tensor(windows.fut, dtype=torch.float32)
    obs_v_all, fut_v_all = torch.as_tensor(windows.obs_valid), torch.as_tensor(windows.fut_valid)
    n, horizon = len(obs_all), fut_all.shape[2]
    gen = torch.Generator().manual_seed(cfg.seed + (resume["step"] if resume else 0))
    # Without augmentation the windows never change: tokenise them once, in both role assignments.
    fixed = None if cfg.augment else [tokenize(model, obs_all, fut_all, fut_v_all),
                                      tokenize(model, obs_all.flip(1), fut_all.flip(1), fut_v_all.flip(1))]
    decay = math.log(cfg.lr_final / cfg.lr)
    model.train()
    t0 = last = time.perf_counter()
    step = first - 1
    running: dict[str, float] = {}

    def state() -> dict:
        return {"model": model.echo.state_dict(), "optimizer": opt.state_dict(), "step": step,
                "seconds": prior_s + time.perf_counter() - t0, "history": history}

    stopped = False
    for step in range(first, cfg.steps + 1):
        progress = (step - 1) / cfg.steps
        if cfg.time_limit_s:
            progress = max(progress, (prior_s + time.perf_counter() - t0) / cfg.time_limit_s)
        for g in opt.param_groups:
            g["lr"] = cfg.lr * math.exp(decay * min(progress, 1.0))
        idx = torch.as_tensor(rng.integers(0, n, cfg.batch))
        if fixed is not None:  # the two persons are interchangeable: swap roles half the time
            tw = fixed[int(rng.random() < 0.5)].take(idx)
        else:  # mirror, speed, person swap, then the frozen space (rotation is moot in the scene frame)
            obs, _, fut, fut_v = augment(obs_all[idx], obs_v_all[idx], fut_all[idx], fut_v_all[idx], gen, cfg.speed)
            tw = tokenize(model, obs, fut, fut_v)
        frames = torch.as_tensor(np.sort(rng.choice(horizon, min(pose_frames, horizon), replace=False)))
        obs_tok = tw.obs
        robot_like = model.config.human_residual and rng.random() < cfg.robot_like_p
        if robot_like:
            with torch.no_grad():
                obs_tok = torch.stack([obs_tok[:, 0], model.robot_like(obs_tok[:, 1])], dim=1)
        prior = tw.prior_robot_like if robot_like else tw.prior
        terms = loss_terms(model, obs_tok, tw.fut, tw.fut_pose, tw.fut_valid, frames, cfg.token_weight, prior,
                           cfg.direction_weight)
        opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        for k, t in terms.items():
            running[k] = running.get(k, 0.0) + float(t.detach())
        if step % cfg.log_every == 0:
            row = {"step": step, "seconds": round(prior_s + time.perf_counter() - t0, 1),
                   **{k: val / cfg.log_every for k, val in running.items()}}
            history.append(row)
            running = {}
            log.info("step %d %.0fs pose %.1f mm token %.4f", step, row["seconds"], 1000 * row["pose_m"], row["token"])
        if on_checkpoint is not None and time.perf_counter() - last > cfg.checkpoint_every_s:
            on_checkpoint(state())
            last = time.perf_counter()
        if cfg.time_limit_s is not None and prior_s + time.perf_counter() - t0 > cfg.time_limit_s:
            stopped = step < cfg.steps
            break
    if on_checkpoint is not None:
        on_checkpoint(state())
    model.eval()
    return {"steps_done": step, "train_seconds": round(prior_s + time.perf_counter() - t0, 1), "stopped_early": stopped,
            "history": history}


def save(path: str | Path, model: SharedForecaster, meta: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": FORMAT, "config": model.config.to_dict(), "latent_dim": model.space.config.latent_dim,
                "human_fingerprint": human_fingerprint(model.space), "echo_config": model.echo.config.to_dict(),
                "state_dict": model.echo.state_dict(),
                **({"scene_prior": {"kind": model.scene_kind, "config": model.scene.config.to_dict(),
                                    "state_dict": {k: v.half() if v.is_floating_point() else v
                                                   for k, v in model.scene.state_dict().items()}},
                    "prior_source": model.prior_source} if model.scene is not None else {}),
                "meta": meta}, path)
    return path


def load(path: str | Path | None, space: SharedSpace) -> tuple[SharedForecaster, dict]:
    """A shared-space ECHO on top of ``space`` (any shared space with the same human side)."""
    from echo_model.retarget.checkpoint import CheckpointError

    path = DEFAULT_SHARED_FORECAST if path in (None, "", "default") else Path(path)
    if not path.is_file():
        raise CheckpointError(f"shared forecast checkpoint {path}: no such file (made by `echo-hri hri train`)")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"shared forecast checkpoint {path}: cannot read ({exc})") from exc
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"shared forecast checkpoint {path}: not {FORMAT!r}")
    if blob["human_fingerprint"] != human_fingerprint(space):
        raise CheckpointError(f"shared forecast checkpoint {path}: trained on another shared space's human side "
                              f"({blob['human_fingerprint']} vs {human_fingerprint(space)})")
    model = SharedForecaster(space, SharedForecastConfig.from_dict(blob["config"]))
    built = model.echo.config.to_dict()
    changed = {k: (v, built.get(k)) for k, v in blob.get("echo_config", {}).items() if built.get(k) != v}
    if changed:  # the ECHO trunk's code moved on (e.g. new default switches): say so rather than mis-load
        raise CheckpointError(f"shared forecast checkpoint {path}: ECHO trunk config differs (saved, now): {changed}")
    try:
        model.echo.load_state_dict(blob["state_dict"])
    except RuntimeError as exc:
        raise CheckpointError(f"shared forecast checkpoint {path}: weights do not fit this ECHO trunk ({exc})") from exc
    if model.config.scene_prior:  # the frozen xyz ECHO travels with the checkpoint (fp16, as it ships)
        scene = blob.get("scene_prior")
        if not isinstance(scene, dict):
            raise CheckpointError(f"shared forecast checkpoint {path}: scene_prior but no scene_prior weights")
        try:
            model.set_scene_prior(scene["kind"], scene["config"], {k: v.float() if v.is_floating_point() else v
                                                                    for k, v in scene["state_dict"].items()})
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"shared forecast checkpoint {path}: scene prior does not load ({exc})") from exc
        model.prior_source = dict(blob.get("prior_source", {}))
    return model.eval(), blob.get("meta", {})
