"""``echo-hri retarget train|eval|demo``: the shared human–robot latent space from the CLI.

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


def register(app: typer.Typer) -> None:
    rt = typer.Typer(help="Shared human–robot latent space: train, evaluate, demo.", no_args_is_help=True)

    @rt.command("train")
    def train_cmd(
        out: Path = typer.Option(..., "--out", help="Checkpoint to write (.pt); a .json with command and metrics goes beside it."),
        robots: str = typer.Option("tiago_dual,jvrc1", "--robots", help="Comma-separated robot names (or config YAML paths)."),
        data: str = typer.Option(DEFAULT_TRAIN_DATA, "--data", help="Human pose data spec (see echo_model.data.spec)."),
        steps: int = typer.Option(3000, "--steps", min=1, help="Optimiser steps."),
        batch: int = typer.Option(256, "--batch", min=2, help="Human poses per step (and robot samples per robot)."),
        seed: int = typer.Option(0, "--seed"),
        lr: float = typer.Option(1e-3, "--lr"),
        direction_weight: float = typer.Option(1.0, "--direction-weight", help="FK limb-direction term (0 = pure ImitationNet-style losses)."),
        time_limit: Optional[float] = typer.Option(None, "--time-limit", help="Wall-time budget in seconds: the LR schedule follows it and training stops there (reported)."),
        eval_data: str = typer.Option(DEFAULT_EVAL_DATA, "--eval-data", help="Held-out human data to evaluate on after training ('' skips)."),
        threads: int = typer.Option(1, "--threads", min=1, help="torch CPU threads (shared machines: 1)."),
        robot_path: Optional[str] = typer.Option(None, "--robot-path", help="URDF file or folder searched first."),
        robot_config: Optional[list[Path]] = typer.Option(None, "--robot-config", help="Extra robot config YAML (repeatable)."),
    ) -> None:
        """Train the shared space on human poses + robot poses sampled inside the joint limits."""
        import torch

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
        cfg = TrainConfig(steps=steps, batch=batch, seed=seed, lr=lr, time_limit_s=time_limit,
                          weights=LossWeights(direction=direction_weight))
        res = train(models, humans, cfg)
        command = ["echo-hri", "retarget", "train", "--robots", robots, "--out", str(out), "--data", data,
                   "--steps", str(steps), "--batch", str(batch), "--seed", str(seed), "--lr", str(lr),
                   "--direction-weight", str(direction_weight), "--eval-data", eval_data, "--threads", str(threads)]
        if time_limit is not None:
            command += ["--time-limit", str(time_limit)]
        if robot_path:
            command += ["--robot-path", robot_path]
        for c in robot_config or []:
            command += ["--robot-config", str(c)]
        meta = {"command": " ".join(shlex.quote(a) for a in command),
                "data": data, "human_poses": int(len(humans)), "train_config": cfg.to_dict(),
                "steps_done": res.steps_done, "train_seconds": round(res.seconds, 1), "stopped_early": res.stopped_early,
                "torch_threads": threads, "final_losses": res.history[-1] if res.history else {}}
        ck.save(out, res.model, _robot_table(models), meta)
        metrics = {}
        if eval_data:
            for m in models:
                metrics[m.name] = evaluate(Retargeter(res.model, m), eval_data)
        _write_json(out.with_suffix(".json"), {**meta, "metrics": metrics, "history": res.history})
        typer.echo(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) after {res.steps_done} steps in {res.seconds:.0f} s")
        for name, m in metrics.items():
            d = m["limb_direction_error_deg"]
            typer.echo(f"{name}: joint_mse {m['joint_mse_rad2']:.4f} rad^2, limb direction error mean {d['mean']:.1f} deg, p90 {d['p90']:.1f} deg ({m['poses']} poses)")

    @rt.command("eval")
    def eval_cmd(
        robot: str = typer.Option(..., "--robot", help="Robot name (or config YAML)."),
        data: str = typer.Option(..., "--data", help="Held-out human data spec, e.g. 'sbu?split=test'."),
        checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="Default: the shipped checkpoint."),
        json_out: Optional[Path] = typer.Option(None, "--json", help="Write the metrics here."),
        robot_poses: int = typer.Option(5000, "--robot-poses", min=1, help="Held-out sampled robot poses for joint MSE."),
        ik_poses: int = typer.Option(0, "--ik-poses", min=0, help="Also run the per-pose IK optimiser on this many poses."),
        seed: int = typer.Option(12345, "--seed"),
        robot_path: Optional[str] = typer.Option(None, "--robot-path"),
        robot_config: Optional[list[Path]] = typer.Option(None, "--robot-config"),
    ) -> None:
        """Joint MSE (robot auto-encoding) and limb-direction error (human → robot) of a checkpoint."""
        import torch

        from echo_model.retarget.evaluate import evaluate
        from echo_model.retarget.retargeter import Retargeter

        torch.set_num_threads(1)
        _register_configs(robot_config)
        rt_ = Retargeter.load(checkpoint, robot=robot, robot_path=robot_path)
        res = evaluate(rt_, data, robot_poses=robot_poses, seed=seed, ik_poses=ik_poses)
        res["checkpoint"] = str(checkpoint) if checkpoint else "default"
        if json_out:
            _write_json(json_out, res)
        d = res["limb_direction_error_deg"]
        typer.echo(f"{res['robot']}: joint_mse_rad2 {res['joint_mse_rad2']:.5f}  limb_direction_error_deg "
                   f"mean {d['mean']:.2f} p90 {d['p90']:.2f}  poses {res['poses']}  clamped {res['clamped_values']}")
        ref = res["reference"]
        typer.echo(f"  reference mid-range pose: mean {ref['mid_range_pose']['mean']:.2f} p90 {ref['mid_range_pose']['p90']:.2f}")
        if "ik_optimiser" in ref:
            ik = ref["ik_optimiser"]
            typer.echo(f"  reference IK optimiser ({ik['poses']} poses, {ik['iters']} iters): mean {ik['mean']:.2f} p90 {ik['p90']:.2f}"
                       f" (learned on the same poses: {ik['learned_on_same_poses']['mean']:.2f})")

    @rt.command("demo")
    def demo_cmd(
        robot: str = typer.Option(..., "--robot"),
        data: str = typer.Option(..., "--data", help="Data spec; one sequence of it is retargeted."),
        out: Path = typer.Option(..., "--out", help="Folder for trajectory.json, trajectory.npz, strip.png."),
        checkpoint: Optional[Path] = typer.Option(None, "--checkpoint"),
        sequence: int = typer.Option(0, "--sequence", min=0, help="Index of the sequence in the spec."),
        person: int = typer.Option(0, "--person", min=0, help="Which person of the sequence the robot imitates."),
        frames: int = typer.Option(6, "--frames", min=1, help="Frames drawn in the strip."),
        robot_path: Optional[str] = typer.Option(None, "--robot-path"),
        robot_config: Optional[list[Path]] = typer.Option(None, "--robot-config"),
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

    app.add_typer(rt, name="retarget")
