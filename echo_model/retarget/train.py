"""Train the shared human–robot latent space without paired data.

Each step: a batch of human poses (body frame, random left/right mirror) and, per robot, a
fresh batch of joint vectors drawn uniformly inside the limits and passed through FK. Segment
directions (arms, torso, head) from both sides feed the semantic triplet term; the other terms
are per body. Resumable: :func:`train` hands out and takes back its full state.

Polish distillation (``TrainConfig.distill_polish``, fine-tuning a trained space): the
retargeter's Levenberg–Marquardt polish moves the network's output off the robot decoder's
manifold, so the robot encoder → decoder round trip of the poses the robot is actually commanded
to (``joint_mse_rad2``) gets worse (docs/robots.md "Polish"). :func:`polish_targets` precomputes,
once, the starting model's polished outputs on the training poses; two terms then pull the
robot side onto them: ``distill`` (human encoder → robot decoder lands on the polished pose) and
``distill_cycle`` (robot encoder → robot decoder reproduces it).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np
import torch

from echo_model.progress import QUIET, Progress
from echo_model.retarget import losses as L
from echo_model.retarget.model import SharedSpace, SharedSpaceConfig
from echo_model.retarget.rotations import bone_lengths
from echo_model.retarget.semantics import human_segment_directions, mirror_body, robot_segment_directions
from echo_model.robots.urdf import RobotModel

log = logging.getLogger("echo_model.retarget.train")


@dataclass
class LossWeights:
    triplet: float = 1.0
    robot_rec: float = 10.0
    human_rec: float = 1.0
    cycle: float = 1.0
    direction: float = 5.0  # extension beyond ImitationNet; 0 switches it off
    limit: float = 1.0
    distill: float = 100.0  # with TrainConfig.distill_polish: human z -> robot decoder vs the polished target
    distill_cycle: float = 100.0  # with TrainConfig.distill_polish: polished target -> robot enc -> dec


@dataclass
class TrainConfig:
    steps: int = 3000
    batch: int = 256
    lr: float = 1e-3
    lr_final: float = 3e-5
    seed: int = 0
    latent_dim: int = 12
    hidden: int = 256
    layers: int = 3
    human_input: str = "rot6d"  # "rot6d" | "positions" (see SharedSpaceConfig)
    negatives: int = 4
    min_gap: float = 0.05
    margin_scale: float = 1.0
    weights: LossWeights = field(default_factory=LossWeights)
    log_every: int = 100
    time_limit_s: float | None = None  # stop early (and say so) past this wall time
    checkpoint_every_s: float = 120.0  # how often ``on_checkpoint`` gets a resumable state
    # > 0: distil the polish (module docstring): targets are the starting model's retargeter
    # outputs with this many Levenberg–Marquardt steps, on every training pose and its mirror.
    distill_polish: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class TrainResult:
    model: SharedSpace
    history: list[dict]
    steps_done: int
    seconds: float
    stopped_early: bool


def build_model(robots: list[RobotModel], human_local: np.ndarray, cfg: TrainConfig) -> SharedSpace:
    model = SharedSpace(SharedSpaceConfig(cfg.latent_dim, cfg.hidden, cfg.layers, {r.name: r.num_joints for r in robots},
                                          cfg.human_input))
    both = torch.as_tensor(np.concatenate([human_local, mirror_body(human_local)]), dtype=torch.float32)
    feats = model.human_features(both).numpy()
    model.set_human_stats(feats.mean(0), feats.std(0), bone_lengths(both).mean(0).numpy())
    for r in robots:
        model.set_robot_limits(r.name, r.lower, r.upper)
    return model


def polish_targets(model: SharedSpace, robots: list[RobotModel], human_local: np.ndarray,
                   iters: int) -> dict[str, np.ndarray]:
    """Per robot, (N, J) float32: what the retargeter of ``model`` outputs for each body-frame pose
    (human encoder → robot decoder → clamp → ``iters`` polish steps), the distillation targets.

    The polish moves only the joints that turn a scored segment; the others keep the network's
    (clamped) values, so their target anchors them where they are.
    """
    from echo_model.retarget.retargeter import Retargeter

    if iters < 1:
        raise ValueError(f"polish_targets: need >= 1 polish step, got {iters}")
    was_training = model.training
    out = {r.name: Retargeter(model, r, polish=iters).retarget_local(human_local).positions for r in robots}
    model.train(was_training)
    return out


def loss_terms(model: SharedSpace, robots: list[RobotModel], humans: torch.Tensor, rng: np.random.Generator,
               gen: torch.Generator, cfg: TrainConfig, feats: torch.Tensor | None = None,
               targets: dict[str, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
    """All loss terms for one batch of body-frame humans (B, 22, 3); robots sampled inside.

    ``feats``: the humans' encoder features if already computed (training precomputes them).
    ``targets``: per robot, (B, J) polished joint angles for these humans (:func:`polish_targets`);
    adds the ``distill`` and ``distill_cycle`` terms (normalised-joint MSE).
    """
    b = humans.shape[0]
    h_dirs = human_segment_directions(humans)
    if feats is None:
        feats = model.human_features(humans)
    z_h = model.encode_human_features(feats)
    f_rec = model.decode_human_features(z_h)
    terms = {"human_rec": L.reconstruction_loss((f_rec - model.human_mean) / model.human_std,
                                                (feats - model.human_mean) / model.human_std)}
    pool_z, pool_d, pool_dom = [z_h], [h_dirs], [torch.zeros(b, dtype=torch.long)]
    rrec = cyc = dirl = lim = dist = dcyc = humans.new_zeros(())
    for k, r in enumerate(robots, start=1):
        q = torch.as_tensor(r.sample(b, rng), dtype=torch.float32)
        with torch.no_grad():
            r_dirs = robot_segment_directions(r, q)
        z_r = model.encode_robot(r.name, q)
        qn_rec = model.decode_robot_normalized(r.name, z_r)
        rrec = rrec + L.reconstruction_loss(qn_rec, model.normalize_q(r.name, q))
        z_r2 = model.encode_robot(r.name, model.denormalize_q(r.name, qn_rec))
        qn_h = model.decode_robot_normalized(r.name, z_h)
        q_h = model.denormalize_q(r.name, qn_h)
        z_h2 = model.encode_robot(r.name, q_h)
        cyc = cyc + L.latent_cycle_loss(z_r, z_r2) + L.latent_cycle_loss(z_h, z_h2)
        lim = lim + L.limit_penalty(qn_h)
        if cfg.weights.direction > 0:
            q_safe = model.denormalize_q(r.name, qn_h.clamp(-1.0, 1.0))
            dirl = dirl + L.direction_loss(robot_segment_directions(r, q_safe), h_dirs)
        if targets is not None:
            tn = model.normalize_q(r.name, targets[r.name])
            dist = dist + L.reconstruction_loss(qn_h, tn)
            dcyc = dcyc + L.reconstruction_loss(model.decode_robot_normalized(r.name, model.encode_robot(r.name, targets[r.name])), tn)
        pool_z.append(z_r)
        pool_d.append(r_dirs)
        pool_dom.append(torch.full((b,), k, dtype=torch.long))
    n = len(robots)
    terms.update(robot_rec=rrec / n, cycle=cyc / n, direction=dirl / n, limit=lim / n)
    if targets is not None:
        terms.update(distill=dist / n, distill_cycle=dcyc / n)
    terms["triplet"] = L.triplet_loss(torch.cat(pool_z), torch.cat(pool_d), torch.cat(pool_dom), gen,
                                      cfg.negatives, cfg.min_gap, cfg.margin_scale)
    return terms


def total_loss(terms: dict[str, torch.Tensor], w: LossWeights) -> torch.Tensor:
    return sum(getattr(w, k) * v for k, v in terms.items())


def train(robots: list[RobotModel], human_local: np.ndarray, cfg: TrainConfig,
          model: SharedSpace | None = None, resume: dict | None = None,
          on_checkpoint: Callable[[dict], None] | None = None, only_robots: bool = False,
          progress: Progress = QUIET) -> TrainResult:
    """Train (or continue) for ``cfg.steps`` steps in all, or until ``cfg.time_limit_s`` (this run).

    ``only_robots``: train just ``robots``' encoders/decoders inside the existing latent of
    ``model`` (human side and other robots frozen): how a robot joins a trained shared space.

    ``resume``: a state given earlier to ``on_checkpoint`` (model, optimiser, step, seconds,
    history); training continues from its step, the LR schedule from its elapsed time.
    ``on_checkpoint`` gets such a state every ``cfg.checkpoint_every_s`` and at the end.

    ``cfg.distill_polish``: needs ``model`` (the trained space to fine-tune); the targets are
    computed from it as given, before ``resume`` is loaded, so a resumed run distils the same ones.
    """
    if len(human_local) < 2:
        raise ValueError(f"need at least 2 human poses to train, got {len(human_local)}")
    if not robots:
        raise ValueError("need at least one robot to train")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed + (resume["step"] if resume else 0))
    gen = torch.Generator().manual_seed(cfg.seed)
    if only_robots and model is None:
        raise ValueError("only_robots needs the trained shared space to add the robots to")
    if cfg.distill_polish and model is None:
        raise ValueError("distill_polish needs the trained shared space whose polished outputs are the targets")
    model = model or build_model(robots, human_local, cfg)
    humans_all = torch.as_tensor(human_local, dtype=torch.float32)
    mirrored_all = mirror_body(humans_all)
    targets_all = None
    if cfg.distill_polish:
        t_start = time.perf_counter()
        both = np.concatenate([humans_all.numpy(), mirrored_all.numpy()])
        targets_all = {k: torch.as_tensor(v) for k, v in polish_targets(model, robots, both, cfg.distill_polish).items()}
        log.info("distillation targets: %d poses x %d robots, %d polish steps, %.1f s", len(both), len(robots),
                 cfg.distill_polish, time.perf_counter() - t_start)
    if only_robots:
        for p in model.parameters():
            p.requires_grad_(False)
        for r in robots:
            for p in model.robot_parameters(r.name):
                p.requires_grad_(True)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.lr)
    history: list[dict] = []
    first, prior_s = 1, 0.0
    if resume is not None:
        model.load_state_dict(resume["model"])
        opt.load_state_dict(resume["optimizer"])
        first, prior_s, history = resume["step"] + 1, resume["seconds"], list(resume["history"])
        log.info("resuming at step %d (%.0f s trained)", first, prior_s)
    model.train()
    decay = math.log(cfg.lr_final / cfg.lr)
    with torch.no_grad():
        feats_all, feats_mirror = model.human_features(humans_all), model.human_features(mirrored_all)
    t0 = time.perf_counter()
    last_ckpt = t0
    step, stopped = first - 1, False
    running: dict[str, float] = {}

    def state() -> dict:
        return {"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                "seconds": prior_s + time.perf_counter() - t0, "history": history}

    bar = progress("retarget train", total=cfg.steps, initial=first - 1, unit="step")
    for step in range(first, cfg.steps + 1):
        bar.update()
        # Exponential decay over whichever budget (steps or wall time) runs out first.
        progress = (step - 1) / max(cfg.steps, 1)
        if cfg.time_limit_s:
            progress = max(progress, (prior_s + time.perf_counter() - t0) / cfg.time_limit_s)
        for group in opt.param_groups:
            group["lr"] = cfg.lr * math.exp(decay * min(progress, 1.0))
        idx = torch.as_tensor(rng.integers(0, len(humans_all), cfg.batch))
        flip = torch.as_tensor(rng.random(cfg.batch) < 0.5)
        h = torch.where(flip[:, None, None], mirrored_all[idx], humans_all[idx])
        f = torch.where(flip[:, None], feats_mirror[idx], feats_all[idx])
        tgt = None
        if targets_all is not None:
            tidx = idx + flip.long() * len(humans_all)  # the mirrored poses' targets follow the originals'
            tgt = {k: v[tidx] for k, v in targets_all.items()}
        terms = loss_terms(model, robots, h, rng, gen, cfg, f, tgt)
        loss = total_loss(terms, cfg.weights)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        for k, v in terms.items():
            running[k] = running.get(k, 0.0) + float(v.detach())
        running["total"] = running.get("total", 0.0) + float(loss.detach())
        if step % cfg.log_every == 0 or step == cfg.steps:
            n = cfg.log_every if step % cfg.log_every == 0 else step % cfg.log_every
            row = {"step": step, "seconds": round(prior_s + time.perf_counter() - t0, 1),
                   **{k: v / n for k, v in running.items()}}
            history.append(row)
            running = {}
            log.info("step %d %.0fs total %.4f tri %.4f rrec %.4f hrec %.4f cyc %.4f dir %.4f lim %.5f", step,
                     row["seconds"], row["total"], row["triplet"], row["robot_rec"], row["human_rec"], row["cycle"],
                     row["direction"], row["limit"])
            if "distill" in row:
                log.info("step %d distill %.5f distill_cycle %.5f", step, row["distill"], row["distill_cycle"])
        if on_checkpoint is not None and time.perf_counter() - last_ckpt > cfg.checkpoint_every_s:
            on_checkpoint(state())
            last_ckpt = time.perf_counter()
        if cfg.time_limit_s is not None and prior_s + time.perf_counter() - t0 > cfg.time_limit_s:
            stopped = step < cfg.steps
            if stopped:
                log.warning("time limit %.0fs reached at step %d of %d", cfg.time_limit_s, step, cfg.steps)
            break
    bar.close()
    if on_checkpoint is not None:
        on_checkpoint(state())
    model.eval()
    return TrainResult(model, history, step, prior_s + time.perf_counter() - t0, stopped)
