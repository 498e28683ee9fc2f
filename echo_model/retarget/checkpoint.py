"""Shared-space checkpoints: weights + config + the robots' joint names/limits they were trained on."""

from __future__ import annotations

from pathlib import Path

import torch

from echo_model.retarget.model import SharedSpace, SharedSpaceConfig

FORMAT = "echo-hri-retarget/1"
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "weights" / "retarget_default.pt"


class CheckpointError(ValueError):
    """A retarget checkpoint is missing, of another format, or does not match a robot."""


def save(path: str | Path, model: SharedSpace, robots: dict[str, dict], meta: dict | None = None) -> Path:
    """robots: name -> {"joint_names": [...], "lower": [...], "upper": [...]}."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": FORMAT, "config": model.config.to_dict(), "state_dict": model.state_dict(),
                "robots": robots, "meta": meta or {}}, path)
    return path


def load(path: str | Path | None = None, device: str = "cpu") -> tuple[SharedSpace, dict, dict]:
    """(model in eval mode, robots table, meta); ``None``/"default" → the shipped default."""
    path = DEFAULT_CHECKPOINT if path in (None, "", "default") else Path(path)
    if not path.is_file():
        raise CheckpointError(f"retarget checkpoint {path}: no such file"
                              + (" (the default is made by `echo-hri retarget train`)" if path == DEFAULT_CHECKPOINT else ""))
    try:
        blob = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"retarget checkpoint {path}: cannot read ({exc})") from exc
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"retarget checkpoint {path}: format {blob.get('format') if isinstance(blob, dict) else type(blob)!r}, expected {FORMAT!r}")
    config = dict(blob["config"])
    config.setdefault("human_input", "positions")  # checkpoints from before rot6d inputs
    model = SharedSpace(SharedSpaceConfig(**config))
    state = dict(blob["state_dict"])
    state.setdefault("bone_lengths", model.bone_lengths.clone())  # positions-input checkpoints never use it
    model.load_state_dict(state)
    model.to(device).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model, blob["robots"], blob.get("meta", {})
