"""``echo-hri train`` and ``echo-hri eval``: the forecaster's commands (torch imported lazily)."""

from __future__ import annotations

import json
import logging
import shlex
from typing import Optional

import typer

log = logging.getLogger("echo_hri.model")


def _parse_kv(items: list[str], what: str) -> dict:
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise typer.BadParameter(f"{what} {item!r}: expected KEY=VALUE")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def _command_line(ctx: typer.Context, name: str) -> str:
    """The current command as a reproducible ``echo-hri ...`` line (non-default options only)."""
    parts = ["echo-hri", name]
    for param in ctx.command.params:
        value = ctx.params.get(param.name)
        if value == param.default or value is None or value == () or value == []:
            continue
        flag = param.opts[0]
        if isinstance(value, bool):
            parts.append(flag if value else (param.secondary_opts or [flag])[0])
        elif isinstance(value, (list, tuple)):
            for v in value:
                parts += [flag, shlex.quote(str(v))]
        else:
            parts += [flag, shlex.quote(str(value))]
    return " ".join(parts)


def register(app: typer.Typer) -> None:
    @app.command()
    def train(
        ctx: typer.Context,
        data: str = typer.Option(..., "--data", help="Data spec(s), ';'-separated, e.g. 'sbu?split=train'."),
        out: str = typer.Option(..., "--out", help="Checkpoint to write (a .resume sidecar is kept while running)."),
        epochs: int = typer.Option(30, "--epochs", min=1),
        device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
        model: str = typer.Option("echo", "--model", help="echo | simlpe | mlp | ar"),
        seed: int = typer.Option(0, "--seed"),
        resume: bool = typer.Option(False, "--resume", help="Continue the run that wrote --out."),
        init: Optional[str] = typer.Option(None, "--init", help="Start from this checkpoint's weights (fine-tuning)."),
        init_path: Optional[str] = typer.Option(None, "--init-path", help="ECHO's siMLPe path starts from this siMLPe checkpoint."),
        simlpe_lr_scale: float = typer.Option(0.3, "--simlpe-lr-scale", help="LR share of ECHO's siMLPe path."),
        train_only: Optional[str] = typer.Option(None, "--train-only", help="Comma-separated parameter-name prefixes to train (the rest frozen)."),
        batch_size: int = typer.Option(64, "--batch-size", min=1),
        lr: float = typer.Option(1e-3, "--lr"),
        decay: float = typer.Option(0.93, "--decay", help="Per-epoch LR decay after the 5 warm-up epochs."),
        warmup: int = typer.Option(5, "--warmup", min=0),
        stride: int = typer.Option(2, "--stride", min=1, help="Window stride in frames at 30 fps."),
        val: Optional[str] = typer.Option(None, "--val", help="Validation spec(s), reported per epoch."),
        set_: list[str] = typer.Option([], "--set", help="Model config override KEY=VALUE (e.g. use_dct=true)."),
        loss: list[str] = typer.Option([], "--loss", help="Loss weight KEY=VALUE (ind, soc, int, bone)."),
        no_augment: bool = typer.Option(False, "--no-augment"),
        half: bool = typer.Option(False, "--half", help="Store fp16 weights (shipped checkpoints)."),
        threads: Optional[int] = typer.Option(None, "--threads", help="torch.set_num_threads."),
        max_minutes: Optional[float] = typer.Option(None, "--max-minutes", help="Stop after the epoch crossing this."),
        keep_state: bool = typer.Option(False, "--keep-state", help="Keep the .resume sidecar after completion."),
        text_dropout: float = typer.Option(0.2, "--text-dropout", help="Share of windows trained without intent."),
        speed: float = typer.Option(0.0, "--speed", help="Speed augmentation: factor in [1-S, 1+S] (half the windows)."),
        root_shift: float = typer.Option(0.0, "--root-shift", help="Std (m) of a random floor shift per person."),
        ema: float = typer.Option(0.0, "--ema", help="EMA decay of the weights per step (0 = off)."),
        weight_decay: float = typer.Option(1e-2, "--weight-decay"),
        no_paraphrases: bool = typer.Option(False, "--no-paraphrases", help="Train on the class sentences only."),
        gate_ramp: bool = typer.Option(False, "--gate-ramp", help="No epochs: set ECHO's path gate to the ramp over the horizon with the lowest --val error (--data is not read)."),
    ) -> None:
        """Train ECHO (or the mlp/ar baseline) on data specs; writes a checkpoint each epoch."""
        from dataclasses import replace

        from echo_model.forecast.train import TrainConfig, default_loss, train as run_train

        specs = [s.strip() for s in data.split(";") if s.strip()]
        if not specs:
            raise typer.BadParameter("--data: empty")
        try:
            loss_weights = replace(default_loss(model), **_parse_kv(loss, "--loss")) if loss else None
        except TypeError as exc:
            raise typer.BadParameter(f"--loss: {exc}; known: ind, soc, int, bone, vel, base, l2, filled, half_life") from None
        cfg = TrainConfig(
            data=specs, out=out, model=model, epochs=epochs, batch_size=batch_size, lr=lr, decay=decay,
            warmup_epochs=warmup, seed=seed, device=device, stride=stride, augment=not no_augment,
            loss=loss_weights, model_config=_parse_kv(set_, "--set"),
            val_data=[s.strip() for s in val.split(";") if s.strip()] if val else [], init=init, resume=resume,
            half=half, keep_state=keep_state, threads=threads, max_minutes=max_minutes,
            text_dropout=text_dropout, speed=speed, root_shift=root_shift, ema=ema, weight_decay=weight_decay,
            paraphrases=not no_paraphrases, gate_ramp=gate_ramp, init_path=init_path, simlpe_lr_scale=simlpe_lr_scale, train_only=train_only,
            command=_command_line(ctx, "train"),
        )
        try:
            summary = run_train(cfg)
        except ValueError as exc:  # SpecError, CheckpointError, bad config: one clear line
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        last = summary["history"][-1]
        extra = f", val JPE {last['val_jpe_mm']:.1f} mm" if "val_jpe_mm" in last else ""
        if "gate_ramp" in last:
            a, b = last["gate_ramp"]
            typer.echo(f"{summary['out']}: path gate = ramp a={a:+.1f} b={b:.0f} over the horizon{extra}")
            return
        typer.echo(f"{summary['out']}: {summary['epochs']} epochs on {summary['windows']} windows in "
                   f"{summary['train_time_s']:.0f} s, final loss {last['loss']:.5f}{extra}")

    @app.command("eval")
    def eval_cmd(
        data: str = typer.Option(..., "--data", help="Data spec, or mcap:FILE for a recording."),
        checkpoint: Optional[str] = typer.Option(None, "--checkpoint", help="Default: shipped echo_default.pt."),
        mlp: Optional[str] = typer.Option(None, "--mlp", help="MLP baseline checkpoint (default: shipped mlp_default.pt)."),
        simlpe: Optional[str] = typer.Option(None, "--simlpe", help="siMLPe baseline checkpoint (default: shipped simlpe_default.pt)."),
        intent: str = typer.Option("label", "--intent", help="label (each clip's own text) | none | heldout:N "
                                   "(N-th held-out paraphrase of the clip's class) | any sentence, used for every window."),
        observe: float = typer.Option(0.5, "--observe", help="Observed seconds."),
        horizons: Optional[str] = typer.Option(None, "--horizons", help="Comma-separated seconds (default 0.2,0.5,1.0,1.5 "
                                               "reduced to what the data holds)."),
        json_out: Optional[str] = typer.Option(None, "--json", help="Write the result JSON here."),
        plot_out: Optional[str] = typer.Option(None, "--plot", help="Write an error-vs-horizon PNG here."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    ) -> None:
        """Evaluate ECHO vs Zero-/Constant-Velocity, siMLPe and the MLP baseline (errors in mm, 95 % CI over clips)."""
        from echo_model.forecast.evaluate import evaluate, format_table, plot, write_json
        from echo_model.progress import Progress

        hs = None
        if horizons:
            try:
                hs = [float(h) for h in horizons.split(",") if h.strip()]
            except ValueError:
                raise typer.BadParameter(f"--horizons {horizons!r}: expected comma-separated seconds") from None
        try:
            res = evaluate(data, checkpoint=checkpoint, observe_s=observe, horizons_s=hs, mlp_checkpoint=mlp,
                           intent=intent, simlpe_checkpoint=simlpe, progress=Progress(quiet=quiet))
        except ValueError as exc:  # SpecError, CheckpointError, bad option: one clear line
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        for w in res.warnings:
            typer.echo(f"warning: {w}", err=True)
        if "methods" in res.result and "horizons_s" in res.result:
            typer.echo(format_table(res.result))
        else:
            typer.echo(json.dumps(res.result, indent=2))
        if json_out:
            write_json(res.result, json_out)
        if plot_out:
            plot(res.result, plot_out)
