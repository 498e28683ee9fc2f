"""``echo-hri retarget train|eval|demo|add-robot`` and ``echo-hri hri train|eval``: the shared space from the CLI.

Heavy imports (torch, the model) happen inside the commands so ``--help`` stays instant.
"""

from __future__ import annotations

import json
import logging
import shlex
from pathlib import Path
from typing import Optional

import typer

log = logging.getLogger("services.commands.retarget")

DEFAULT_TRAIN_DATA = "sbu?split=train;synthetic?n=100&fps=10"
DEFAULT_EVAL_DATA = "sbu?split=test"
DEFAULT_TRAIN_EVAL_DATA = "sbu?split=val"  # choices are made on val; test is evaluated once, by `retarget eval`


def _register_configs(configs: list[Path] | None) -> None:
    from echo_model.robots import register_file

    for c in configs or []:
        name = register_file(c)
        log.info("registered robot %s from %s", name, c)


def _robot_table(robots) -> dict:
    return {r.name: {"joint_names": list(r.joint_names), "lower": r.lower.tolist(), "upper": r.upper.tolist(),
                     "urdf": str(r.urdf_path)} for r in robots}


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")


def _echo_metrics(res: dict) -> None:
    """One block per robot: whole-body errors, the IK reference beside them, joint MSE."""
    def line(m: dict) -> str:
        seg = "  ".join(f"{k} {v['mean']:.1f}/{v['p90']:.1f}" for k, v in m["segments"].items())
        return f"arms {m['limb_direction_error_deg']['mean']:.2f}  {seg}  (deg mean/p90)"

    typer.echo(f"{res['robot']}: {res['poses']} poses, latent {res['latent_dim']}, human input {res['human_input']}, "
               f"clamped {res['clamped_values']}, polish {res.get('polish_iters', 0)}")
    if "unpolished" in res:
        typer.echo(f"  network only  {line(res['unpolished'])}   joint_mse_rad2 {res['unpolished']['joint_mse_rad2']:.5f}")
    typer.echo(f"  learned       {line(res)}")
    if "ik_reference" in res:
        ik = res["ik_reference"]
        typer.echo(f"  IK reference  {line(ik)}  ({ik['poses']} poses, {ik['iters']} iters)")
        typer.echo(f"  arm error / IK {res['arm_error_vs_ik']:.2f}   joint_mse_ik_rad2 {res['joint_mse_ik_rad2']:.5f}")
    typer.echo(f"  joint_mse_rad2 {res['joint_mse_rad2']:.5f}   joint_mse_uniform_rad2 {res['joint_mse_uniform_rad2']:.5f}"
               f"   mid-range pose arms {res['reference']['mid_range_pose']['mean']:.1f}")


def register(app: typer.Typer) -> None:
    rt = typer.Typer(help="Shared human–robot latent space: train, evaluate, demo.", no_args_is_help=True)

    @rt.command("train")
    def train_cmd(
        out: Path = typer.Option(..., "--out", help="Checkpoint to write (.pt); a .json with command and metrics goes beside it."),
        robots: str = typer.Option("tiago_dual,jvrc1", "--robots", help="Comma-separated robot names (or config YAML paths)."),
        data: str = typer.Option(DEFAULT_TRAIN_DATA, "--data", help="Human pose data spec (see echo_model.data.spec)."),
        steps: int = typer.Option(3000, "--steps", min=1, help="Optimiser steps."),
        batch: int = typer.Option(256, "--batch", min=2, help="Human poses per step (and robot samples per robot)."),
        seed: int = typer.Option(0, "--seed", help="Random seed."),
        lr: float = typer.Option(1e-3, "--lr", help="Peak learning rate (AdamW)."),
        direction_weight: float = typer.Option(5.0, "--direction-weight", help="FK segment-direction term (0 = pure ImitationNet-style losses)."),
        latent_dim: int = typer.Option(12, "--latent-dim", min=1, help="Shared latent size (below the smallest robot's joint count: it compresses)."),
        human_input: str = typer.Option("rot6d", "--human-input", help="Human side: rot6d (local bone rotations) | positions."),
        time_limit: Optional[float] = typer.Option(None, "--time-limit", help="Wall-time budget in seconds over all resumed runs: the LR schedule follows it and training stops there (reported)."),
        resume: bool = typer.Option(False, "--resume", help="Continue from OUT's .partial.pt (written every 2 min while training)."),
        init: Optional[Path] = typer.Option(None, "--init", help="Start from this shared-space checkpoint's weights (new optimiser)."),
        only_robots: bool = typer.Option(False, "--only-robots", help="With --init: train only the robots' encoders/decoders (the human side, hence a shared-space ECHO trained on it, stays valid)."),
        cycle_weight: float = typer.Option(1.0, "--cycle-weight", help="Latent cycle term (keeps robot -> z -> robot exact on retargeted poses)."),
        distill_polish: int = typer.Option(0, "--distill-polish", min=0, help=(
            "With --init --only-robots: distil the polish into the robot side. Targets are the --init retargeter's outputs "
            "with this many polish steps on every training pose; the robot decoder learns to land on them from the human "
            "latent and the robot encoder -> decoder to reproduce them, so the polished poses the robot is commanded to "
            "survive the round trip (joint_mse_rad2) and the polish has less left to do. 0 = off.")),
        distill_weight: float = typer.Option(100.0, "--distill-weight", help="With --distill-polish: human z -> robot decoder vs the target (normalised-joint MSE)."),
        distill_cycle_weight: float = typer.Option(100.0, "--distill-cycle-weight", help="With --distill-polish: target -> robot encoder -> decoder vs the target."),
        eval_data: str = typer.Option(DEFAULT_TRAIN_EVAL_DATA, "--eval-data", help="Held-out human data to evaluate on after training ('' skips)."),
        ik_poses: Optional[int] = typer.Option(None, "--ik-poses", min=0, help="IK reference poses in that evaluation (default all, 0 skips)."),
        threads: int = typer.Option(1, "--threads", min=1, help="torch CPU threads (shared machines: 1)."),
        robot_path: Optional[str] = typer.Option(None, "--robot-path", help="URDF file or folder searched first."),
        robot_config: Optional[list[Path]] = typer.Option(None, "--robot-config", help="Extra robot config YAML (repeatable)."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    ) -> None:
        """Train the shared space on human poses + robot poses sampled inside the joint limits."""
        import torch

        from echo_model.progress import Progress
        from echo_model.retarget import checkpoint as ck
        from echo_model.retarget.data import human_poses
        from echo_model.retarget.evaluate import evaluate
        from echo_model.retarget.retargeter import Retargeter
        from echo_model.retarget.train import LossWeights, TrainConfig, train
        from echo_model.robots import get_robot

        torch.set_num_threads(threads)
        _register_configs(robot_config)
        names = [n.strip() for n in robots.split(",") if n.strip()]
        if not names:
            raise typer.BadParameter("no robot named", param_hint="--robots")
        models = [get_robot(n, robot_path) for n in names]
        humans = human_poses(data)
        cfg = TrainConfig(steps=steps, batch=batch, seed=seed, lr=lr, time_limit_s=time_limit, latent_dim=latent_dim,
                          human_input=human_input, distill_polish=distill_polish,
                          weights=LossWeights(direction=direction_weight, cycle=cycle_weight, distill=distill_weight,
                                              distill_cycle=distill_cycle_weight))
        if only_robots and init is None:
            raise typer.BadParameter("--only-robots needs --init (the shared space whose human side stays)", param_hint="--only-robots")
        if distill_polish and not (init is not None and only_robots):
            raise typer.BadParameter("--distill-polish needs --init (whose polished outputs are the targets) and --only-robots "
                                     "(the human side, hence a shared-space ECHO trained on it, stays)", param_hint="--distill-polish")
        start = None
        if init is not None:
            start, _, _ = ck.load(init)
            for p in start.parameters():
                p.requires_grad_(True)
            if start.config.latent_dim != latent_dim or start.config.human_input != human_input:
                raise typer.BadParameter(f"{init}: latent {start.config.latent_dim}, human input {start.config.human_input}; "
                                         "pass the same --latent-dim/--human-input", param_hint="--init")
            if sorted(start.config.robots) != sorted(m.name for m in models):
                raise typer.BadParameter(f"{init} covers {sorted(start.config.robots)}, not {names}", param_hint="--init")
        command = ["echo-hri", "retarget", "train", "--robots", robots, "--out", str(out), "--data", data,
                   "--steps", str(steps), "--batch", str(batch), "--seed", str(seed), "--lr", str(lr),
                   "--direction-weight", str(direction_weight), "--latent-dim", str(latent_dim),
                   "--human-input", human_input, "--cycle-weight", str(cycle_weight), "--eval-data", eval_data,
                   "--threads", str(threads)]
        if init is not None:
            command += ["--init", str(init)] + (["--only-robots"] if only_robots else [])
        if distill_polish:
            command += ["--distill-polish", str(distill_polish), "--distill-weight", str(distill_weight),
                        "--distill-cycle-weight", str(distill_cycle_weight)]
        if resume:
            command += ["--resume"]
        if time_limit is not None:
            command += ["--time-limit", str(time_limit)]
        if robot_path:
            command += ["--robot-path", robot_path]
        for c in robot_config or []:
            command += ["--robot-config", str(c)]
        partial = out.with_suffix(".partial.pt")
        state = None
        if resume:
            if not partial.is_file():
                raise typer.BadParameter(f"{partial}: no such file to resume from", param_hint="--resume")
            state = torch.load(partial, map_location="cpu", weights_only=True)
            if (state.get("train_config", {}).get("latent_dim") != latent_dim or state["train_config"].get("human_input") != human_input
                    or state["train_config"].get("distill_polish", 0) != distill_polish):
                raise typer.BadParameter(f"{partial} was trained with {state.get('train_config')}; pass the same options",
                                         param_hint="--resume")

        stages = list(state.get("stages", [])) if state else []

        def save_partial(st: dict) -> None:
            partial.parent.mkdir(parents=True, exist_ok=True)
            torch.save({**st, "train_config": cfg.to_dict(), "stages": [*stages, " ".join(shlex.quote(a) for a in command)]},
                       partial)

        res = train(models, humans, cfg, model=start, resume=state, on_checkpoint=save_partial, only_robots=only_robots,
                    progress=Progress(quiet=quiet))
        meta = {"command": " ".join(shlex.quote(a) for a in command), "stages": [*stages, " ".join(shlex.quote(a) for a in command)],
                "data": data, "human_poses": int(len(humans)), "train_config": cfg.to_dict(),
                "steps_done": res.steps_done, "train_seconds": round(res.seconds, 1), "stopped_early": res.stopped_early,
                "torch_threads": threads, "final_losses": res.history[-1] if res.history else {}}
        ck.save(out, res.model, _robot_table(models), meta)
        metrics = {}
        if eval_data:
            for m in models:
                metrics[m.name] = evaluate(Retargeter(res.model, m), eval_data, ik_poses=ik_poses)
        _write_json(out.with_suffix(".json"), {**meta, "metrics": metrics, "history": res.history})
        typer.echo(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) after {res.steps_done} steps in {res.seconds:.0f} s")
        for m in metrics.values():
            _echo_metrics(m)

    @rt.command("eval")
    def eval_cmd(
        robot: str = typer.Option(..., "--robot", help="Robot name (or config YAML)."),
        data: str = typer.Option(..., "--data", help="Held-out human data spec, e.g. 'sbu?split=test'."),
        checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Default: the shipped checkpoint."),
        json_out: Optional[Path] = typer.Option(None, "--json", help="Write the metrics here."),
        robot_poses: int = typer.Option(5000, "--robot-poses", min=1, help="Held-out sampled robot poses for joint MSE."),
        ik_poses: Optional[int] = typer.Option(None, "--ik-poses", min=0, help="Per-pose IK reference on this many poses (default all; 0 skips it)."),
        ik_iters: int = typer.Option(100, "--ik-iters", min=1, help="Adam iterations of the IK reference."),
        seed: int = typer.Option(12345, "--seed", help="Random seed."),
        polish: Optional[int] = typer.Option(None, "--polish", min=0, help="Levenberg–Marquardt steps after the network (default: the retargeter's; 0 = network only)."),
        robot_path: Optional[str] = typer.Option(None, "--robot-path", help="URDF file or folder searched first."),
        robot_config: Optional[list[Path]] = typer.Option(None, "--robot-config", help="Extra robot config YAML (repeatable)."),
    ) -> None:
        """Whole-body segment errors (human → robot) beside a per-pose IK reference, and joint MSE."""
        import torch

        from echo_model.retarget.evaluate import evaluate
        from echo_model.retarget.retargeter import DEFAULT_POLISH_ITERS, Retargeter

        torch.set_num_threads(1)
        _register_configs(robot_config)
        rt_ = Retargeter.load(checkpoint, robot=robot, robot_path=robot_path,
                              polish=DEFAULT_POLISH_ITERS if polish is None else polish)
        res = evaluate(rt_, data, robot_poses=robot_poses, seed=seed, ik_poses=ik_poses, ik_iters=ik_iters)
        res["checkpoint"] = str(checkpoint) if checkpoint else "default"
        if json_out:
            _write_json(json_out, res)
        _echo_metrics(res)

    @rt.command("demo")
    def demo_cmd(
        robot: str = typer.Option(..., "--robot", help="Robot name (or config YAML)."),
        data: str = typer.Option(..., "--data", help="Data spec; one sequence of it is retargeted."),
        out: Path = typer.Option(..., "--out", help="Folder for trajectory.json, trajectory.npz, strip.png."),
        checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Default: the shipped checkpoint."),
        sequence: int = typer.Option(0, "--sequence", min=0, help="Index of the sequence in the spec."),
        person: int = typer.Option(0, "--person", min=0, help="Which person of the sequence the robot imitates."),
        frames: int = typer.Option(6, "--frames", min=1, help="Frames drawn in the strip."),
        robot_path: Optional[str] = typer.Option(None, "--robot-path", help="URDF file or folder searched first."),
        robot_config: Optional[list[Path]] = typer.Option(None, "--robot-config", help="Extra robot config YAML (repeatable)."),
    ) -> None:
        """Retarget one sequence; write the robot trajectory (JSON + NPZ) and a stick-figure strip."""
        import numpy as np
        import torch

        from echo_model.data.spec import load
        from echo_model.retarget.evaluate import direction_errors
        from echo_model.retarget.render import render_strip
        from echo_model.retarget.retargeter import Retargeter
        from echo_model.retarget.semantics import to_body_frame

        torch.set_num_threads(1)
        _register_configs(robot_config)
        seqs = load(data)
        if sequence >= len(seqs):
            raise typer.BadParameter(f"{data!r} has {len(seqs)} sequences", param_hint="--sequence")
        seq = seqs[sequence]
        if person >= seq.num_persons:
            raise typer.BadParameter(f"sequence {seq.name} has {seq.num_persons} persons", param_hint="--person")
        rt_ = Retargeter.load(checkpoint, robot=robot, robot_path=robot_path)
        world = seq.joints[person]
        res = rt_.retarget(world)
        local = to_body_frame(world)
        err = direction_errors(rt_.robot, res.positions, local)
        out.mkdir(parents=True, exist_ok=True)
        doc = {"robot": rt_.robot.name, "joint_names": list(rt_.joint_names), "fps": seq.fps, "sequence": seq.name,
               "person": person, "data": data, "text": seq.text, "clamped": res.clamped,
               "limb_direction_error_deg_mean": float(err.mean()), "positions": res.positions.round(5).tolist()}
        _write_json(out / "trajectory.json", doc)
        np.savez(out / "trajectory.npz", positions=res.positions, joint_names=np.array(rt_.joint_names),
                 human_world=world, human_body=local, fps=seq.fps, limb_direction_error_deg=err)
        strip = render_strip(local, rt_.robot, res.positions, out / "strip.png", frames,
                             title=f"{seq.name} person {person} -> {rt_.robot.name} (limb dir err {err.mean():.1f} deg)")
        typer.echo(f"wrote {out / 'trajectory.json'}, {out / 'trajectory.npz'}, {strip} "
                   f"({len(res.positions)} frames, {res.clamped} values clamped, mean limb direction error {err.mean():.1f} deg)")

    @rt.command("add-robot")
    def add_robot_cmd(
        robot: str = typer.Option(..., "--robot", help="The new robot's name (registered by --robot-config)."),
        out: Path = typer.Option(..., "--out", help="Shared-space checkpoint to write: the old one plus this robot."),
        checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Trained shared space to join (default: shipped)."),
        data: str = typer.Option(DEFAULT_TRAIN_DATA, "--data", help="Human poses for the semantic terms."),
        steps: int = typer.Option(3000, "--steps", min=1, help="Optimiser steps."),
        batch: int = typer.Option(256, "--batch", min=2, help="Samples per step."),
        time_limit: Optional[float] = typer.Option(None, "--time-limit", help="Wall-time budget in seconds (the LR schedule follows it)."),
        seed: int = typer.Option(0, "--seed", help="Random seed."),
        threads: int = typer.Option(1, "--threads", min=1, help="torch CPU threads (shared machines: 1)."),
        robot_path: Optional[str] = typer.Option(None, "--robot-path", help="URDF file or folder searched first."),
        robot_config: Optional[list[Path]] = typer.Option(None, "--robot-config", help="Extra robot config YAML (repeatable)."),
    ) -> None:
        """Train a new robot's encoder/decoder into an existing latent (human side, other robots and ECHO untouched)."""
        import torch

        from echo_model.retarget import checkpoint as ck
        from echo_model.retarget.data import human_poses
        from echo_model.retarget.train import LossWeights, TrainConfig, train
        from echo_model.robots import get_robot

        torch.set_num_threads(threads)
        _register_configs(robot_config)
        space, table, meta = ck.load(checkpoint)
        new = get_robot(robot, robot_path)
        space.add_robot(new.name, new.num_joints)
        space.set_robot_limits(new.name, new.lower, new.upper)
        base = meta.get("train_config", {})
        cfg = TrainConfig(steps=steps, batch=batch, seed=seed, time_limit_s=time_limit, latent_dim=space.config.latent_dim,
                          hidden=space.config.hidden, layers=space.config.layers, human_input=space.config.human_input,
                          weights=LossWeights(**base["weights"]) if "weights" in base else LossWeights())
        res = train([new], human_poses(data), cfg, model=space, only_robots=True)
        meta = {**meta, "added_robots": [*meta.get("added_robots", []), {
            "robot": new.name, "steps_done": res.steps_done, "train_seconds": round(res.seconds, 1),
            "from": str(checkpoint or "default"), "data": data}]}
        ck.save(out, res.model, {**table, **_robot_table([new])}, meta)
        typer.echo(f"wrote {out}: {sorted(res.model.config.robots)} after {res.steps_done} steps in {res.seconds:.0f} s")

    app.add_typer(rt, name="retarget")

    hri = typer.Typer(help="The robot as an agent of the forecast, in the shared space.", no_args_is_help=True)

    @hri.command("train")
    def hri_train_cmd(
        out: Path = typer.Option(..., "--out", help="Shared-space ECHO checkpoint (.pt); a .json beside it."),
        data: str = typer.Option("sbu?split=train", "--data", help="Human–human data (no robot is ever seen)."),
        checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Frozen shared space (default: shipped)."),
        steps: int = typer.Option(20000, "--steps", min=1, help="Optimiser steps."),
        batch: int = typer.Option(64, "--batch", min=1, help="Samples per step."),
        d_model: int = typer.Option(64, "--d-model", min=8),
        layers: int = typer.Option(1, "--layers", min=1, help="Self-attention layers and refinement iterations."),
        human_residual: bool = typer.Option(False, "--human-residual/--latent-only",
                                            help="A human's own xyz pose beside the frozen latent (in and out)."),
        scene_prior: bool = typer.Option(False, "--scene-prior/--no-scene-prior",
                                         help="With --human-residual: every agent's forecast (the robot's too) corrects "
                                              "the frozen xyz ECHO's forecast of the scene (--prior-echo)."),
        prior_echo: Optional[Path] = typer.Option(None, "--prior-echo",
                                                  help="xyz ECHO checkpoint of the prior (default: shipped)."),
        lr: float = typer.Option(1e-3, "--lr", help="Peak learning rate (AdamW)."),
        direction_weight: float = typer.Option(0.0, "--direction-weight", min=0.0,
                                               help="Weight of the segment-direction term (what hri eval scores)."),
        augment: bool = typer.Option(False, "--augment/--no-augment",
                                     help="ECHO's augmentation per batch: mirror, person swap (and --speed)."),
        speed: float = typer.Option(0.0, "--speed", min=0.0, max=0.5, help="With --augment: speed ±this (half the windows)."),
        time_limit: Optional[float] = typer.Option(None, "--time-limit", help="Wall-time budget over all resumed runs."),
        resume: bool = typer.Option(False, "--resume", help="Continue from OUT's .partial.pt."),
        seed: int = typer.Option(0, "--seed", help="Random seed."),
        threads: int = typer.Option(1, "--threads", min=1, help="torch CPU threads (shared machines: 1)."),
    ) -> None:
        """Train ECHO on frozen shared-space tokens of two humans."""
        import torch

        from echo_model.data.spec import load
        from echo_model.data.windows import make_windows
        from echo_model.retarget import checkpoint as ck
        from echo_model.retarget import shared_train as st
        from echo_model.retarget.shared_forecast import SharedForecastConfig, SharedForecaster

        if speed and not augment:
            raise typer.BadParameter("--speed needs --augment (it is part of the augmentation)", param_hint="--speed")
        if scene_prior and not human_residual:
            raise typer.BadParameter("--scene-prior needs --human-residual (the prior's forecast is xyz)",
                                     param_hint="--scene-prior")
        if prior_echo and not scene_prior:
            raise typer.BadParameter("--prior-echo needs --scene-prior", param_hint="--prior-echo")
        torch.set_num_threads(threads)
        space, _, _ = ck.load(checkpoint)
        fcfg = SharedForecastConfig(d_model=d_model, n_self_layers=layers, n_refine=layers, human_residual=human_residual,
                                    scene_prior=scene_prior)
        torch.manual_seed(seed)  # the trunk's initial weights too: --seed fixes the whole run
        model = SharedForecaster(space, fcfg)
        if scene_prior:
            model.load_scene_prior(prior_echo)
        w = make_windows(load(data), fcfg.observe, fcfg.horizon, stride=2, fps=30, allow_partial=True, min_future=15)
        cfg = st.SharedTrainConfig(steps=steps, batch=batch, lr=lr, seed=seed, time_limit_s=time_limit, augment=augment,
                                   speed=speed, direction_weight=direction_weight)
        partial = out.with_suffix(".partial.pt")
        state = torch.load(partial, map_location="cpu", weights_only=True) if resume and partial.is_file() else None
        if resume and state is None:
            raise typer.BadParameter(f"{partial}: no such file to resume from", param_hint="--resume")

        def save_partial(stt: dict) -> None:
            partial.parent.mkdir(parents=True, exist_ok=True)
            torch.save(stt, partial)

        summary = st.train_shared(model, w, cfg, resume=state, on_checkpoint=save_partial)
        command = ["echo-hri", "hri", "train", "--out", str(out), "--data", data, "--steps", str(steps), "--batch", str(batch),
                   "--d-model", str(d_model), "--layers", str(layers)] + (["--human-residual"] if human_residual else []) + (
                   ["--scene-prior"] if scene_prior else []) + (
                   ["--prior-echo", str(prior_echo)] if prior_echo else []) + (
                   ["--augment", "--speed", str(speed)] if augment else []) + [
                   "--lr", str(lr)] + (["--direction-weight", str(direction_weight)] if direction_weight else []) + [
                   "--seed", str(seed),
                   "--threads", str(threads)] + (["--time-limit", str(time_limit)] if time_limit else []) + (
                   ["--checkpoint", str(checkpoint)] if checkpoint else []) + (["--resume"] if resume else [])
        meta = {"command": " ".join(shlex.quote(a) for a in command), "data": data, "windows": len(w),
                "train_config": cfg.to_dict(), "torch_threads": threads,
                **({"prior": model.prior_source} if scene_prior else {}),
                **{k: v for k, v in summary.items() if k != "history"}}
        st.save(out, model, meta)
        _write_json(out.with_suffix(".json"), {**meta, "history": summary["history"]})
        typer.echo(f"wrote {out} after {summary['steps_done']} steps in {summary['train_seconds']:.0f} s")

    @hri.command("eval")
    def hri_eval_cmd(
        robot: str = typer.Option(..., "--robot", help="Robot standing in for person 1."),
        data: str = typer.Option(..., "--data", help="Two-person data spec, e.g. 'sbu?split=test'."),
        json_out: Optional[Path] = typer.Option(None, "--json", help="Write the metrics here."),
        checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Shared space (default: shipped)."),
        shared: Optional[Path] = typer.Option(None, "--shared", help="Shared-space ECHO (default: shipped)."),
        echo: Optional[str] = typer.Option(None, "--echo", help="xyz ECHO for forecast_then_retarget (default: shipped; 'none' skips)."),
        stride: int = typer.Option(1, "--stride", min=1),
        robot_path: Optional[str] = typer.Option(None, "--robot-path", help="URDF file or folder searched first."),
        robot_config: Optional[list[Path]] = typer.Option(None, "--robot-config", help="Extra robot config YAML (repeatable)."),
    ) -> None:
        """shared vs forecast_then_retarget on real dyads with person 1 replaced by the robot."""
        import torch

        from echo_model.retarget import shared_train as st
        from echo_model.retarget.hri_eval import evaluate_hri
        from echo_model.retarget.retargeter import Retargeter

        torch.set_num_threads(1)
        _register_configs(robot_config)
        rt_ = Retargeter.load(checkpoint, robot=robot, robot_path=robot_path)
        model, _ = st.load(shared, rt_.model)
        fc = None
        if (echo or "").lower() != "none":
            from echo_model.forecast.forecaster import Forecaster

            fc = Forecaster.load(echo)
        res = evaluate_hri(rt_, model, data, fc, stride=stride)
        res["checkpoint"] = str(checkpoint or "default")
        res["shared_checkpoint"] = str(shared or "default")
        if json_out:
            _write_json(json_out, res)
        typer.echo(f"{res['robot']}: {res['windows']} windows, horizons {res['horizons_s']} s")
        for name, m in res["methods"].items():
            typer.echo(f"  {name:<24} limb_dir_deg {m['limb_direction_error_deg']}  joint_rmse_rad {m['joint_rmse_rad']}"
                       f"  human_jpe_mm {m['human_jpe_mm']}")
        for name, m in res["both_humans_seen"].items():
            typer.echo(f"  both humans seen, {name:<10} human_jpe_mm {m['human_jpe_mm']}")

    @hri.command("gate")
    def hri_gate_cmd(
        shared: Path = typer.Option(..., "--shared", help="Trained shared-space ECHO (from `hri train`)."),
        out: Path = typer.Option(..., "--out", help="The same weights with the chosen gate (.pt); a .json beside it."),
        data: str = typer.Option("sbu?split=val", "--data", help="Held-out dyads the gate is chosen on (never test)."),
        fold: list[str] = typer.Option([], "--fold", help="CKPT=SPEC: the same recipe trained without the dyads of "
                                       "SPEC, scored on them too (repeat; the rule must hold on every set)."),
        robots: str = typer.Option("tiago_dual,jvrc1", "--robots", help="Robots the rule must hold for, comma-separated."),
        knees: str = typer.Option("0,6,15", "--knees", help="Candidate K: forecast frames with none of the trunk's change."),
        weights: str = typer.Option("0.1,0.25,0.5,0.75,1", "--weights", help="Candidate w: the change's weight at the last frame."),
        checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Shared space (default: shipped)."),
        echo: Optional[str] = typer.Option(None, "--echo", help="xyz ECHO for forecast_then_retarget (default: shipped)."),
        stride: int = typer.Option(1, "--stride", min=1),
        robot_path: Optional[str] = typer.Option(None, "--robot-path", help="URDF file or folder searched first."),
    ) -> None:
        """Choose how much of the trained trunk's change to keep per forecast frame, on val and on cross-validation
        folds (a scene-prior model starts from the frozen ECHO's forecast; the change is what training added to it)."""
        import dataclasses

        import torch

        from echo_model.data.spec import load as load_spec
        from echo_model.forecast.forecaster import Forecaster
        from echo_model.retarget import shared_train as st
        from echo_model.retarget.hri_eval import GATE_RULE, choose_gate, evaluate_hri, hri_data
        from echo_model.retarget.retargeter import Retargeter

        torch.set_num_threads(1)
        try:
            grid = [(int(k), float(w)) for k in knees.split(",") for w in weights.split(",")]
        except ValueError as exc:
            raise typer.BadParameter(f"--knees/--weights: comma-separated numbers ({exc})") from None
        sets_spec = [(shared, data)]
        for f in fold:
            ckpt, sep, spec = f.partition("=")
            if not sep or not ckpt or not spec:
                raise typer.BadParameter(f"{f!r}: expected CKPT=SPEC", param_hint="--fold")
            sets_spec.append((Path(ckpt), spec))
        names = [r.strip() for r in robots.split(",") if r.strip()]
        if not names:
            raise typer.BadParameter("no robot named", param_hint="--robots")
        for _, spec in sets_spec:  # a gate chosen on test would make the test figures a choice
            test = sorted({s.meta.get("pair", s.name) for s in load_spec(spec) if s.meta.get("split") == "test"})
            if test:
                raise typer.BadParameter(f"{spec!r} holds test dyads ({', '.join(test)}); choose on val and "
                                         "cross-validation folds of the train pairs", param_hint="--data/--fold")
        fc = Forecaster.load(echo)
        retargeters = {r: Retargeter.load(checkpoint, robot=r, robot_path=robot_path) for r in names}
        space = next(iter(retargeters.values())).model  # one shared space holds every robot
        loaded = [st.load(path, space) for path, _ in sets_spec]  # every checkpoint before minutes of scoring
        sets, records = [], []
        for i, ((path, spec), (model, meta_)) in enumerate(zip(sets_spec, loaded)):
            ungated: dict[str, dict] = {}
            gated: dict[tuple[int, float], dict[str, dict]] = {g: {} for g in grid}
            for robot, rt_ in retargeters.items():
                windows = hri_data(rt_, spec, stride=stride)  # read and retargeted once for the whole grid
                model.config = dataclasses.replace(model.config, change_gate=None)
                ungated[robot] = evaluate_hri(rt_, model, windows, fc)
                for g in grid:
                    model.config = dataclasses.replace(model.config, change_gate=g)
                    gated[g][robot] = evaluate_hri(rt_, model, windows, None)["methods"]["shared"]
            sets.append((ungated, gated))
            rows = [{"gate": list(g), **{r: {k: m[k] for k in ("limb_direction_error_deg", "human_jpe_mm")}
                                         for r, m in per.items()}} for g, per in gated.items()]
            typer.echo(f"{spec} ({path}):")
            for row in rows:
                typer.echo(f"  K={row['gate'][0]:<3} w={row['gate'][1]:<5} " + "  ".join(
                    f"{r} limb {row[r]['limb_direction_error_deg']} jpe {row[r]['human_jpe_mm']}" for r in ungated))
            for r, res in ungated.items():
                f_ = res["methods"]["forecast_then_retarget"]
                typer.echo(f"  {r} forecast_then_retarget limb {f_['limb_direction_error_deg']}  ungated shared limb "
                           f"{res['methods']['shared']['limb_direction_error_deg']}  echo jpe "
                           f"{res['both_humans_seen']['echo']['human_jpe_mm']}")
            first = next(iter(ungated.values()))
            records.append({"data": spec, "shared": str(path), "windows": first["windows"],
                            "horizons_s": first["horizons_s"], "candidates": rows,
                            "reference": {r: {"forecast_then_retarget": res["methods"]["forecast_then_retarget"],
                                              "ungated_shared": res["methods"]["shared"],
                                              "both_humans_seen": res["both_humans_seen"]} for r, res in ungated.items()}})
            if i == 0:
                main_model, meta = model, meta_
        chosen = choose_gate(sets)
        if chosen is None:
            typer.echo(f"error: no gate meets the rule on {', '.join(s for _, s in sets_spec)} ({GATE_RULE}); "
                       "nothing written", err=True)
            raise typer.Exit(1)
        main_model.config = dataclasses.replace(main_model.config, change_gate=chosen)
        argv = ["echo-hri", "hri", "gate", "--shared", str(shared), "--out", str(out), "--data", data]
        for f in fold:
            argv += ["--fold", f]
        argv += ["--robots", robots, "--knees", knees, "--weights", weights]
        record = {"rule": GATE_RULE, "data": data, "chosen": list(chosen), **records[0], "folds": records[1:],
                  "command": " ".join(shlex.quote(a) for a in argv)}
        st.save(out, main_model, {**meta, "gate": record})
        _write_json(out.with_suffix(".json"), {**meta, "gate": record})
        typer.echo(f"wrote {out}: change gate K={chosen[0]} w={chosen[1]}")

    app.add_typer(hri, name="hri")
