"""ECHO in the shared human–robot space (paper §III-B/C): a robot is just another agent.

Every agent's frame becomes one token of the frozen shared space: a human pose goes in through
the human encoder (its body-frame pose), a robot's joint angles through that robot's encoder;
where the agent stands (root position, facing) is appended. ECHO's pose encoder is a trainable
projection of that token, its decoder a projection back, and the frozen human or robot decoder
turns the forecast token into a pose or into joint angles (clamped into the limits). Training
sees human–human data only; a robot added to the shared space later forecasts with no
retraining here, because both sides meet in the latent.

The ECHO trunk (:class:`echo_model.forecast.model.EchoModel`) runs unchanged on these tokens (packed as
(K, 3) "joints", its person-frame and centring switched off: the scene frame is applied here,
before the frozen encoders), with its residual to the last observed token.

``human_residual`` (issue 11's human accuracy): the frozen 12-d latent cannot reconstruct a
pose better than ~87 mm, so a human agent whose only way in and out is that latent forecasts
no better. With the switch on, the token also carries the agent's own body-frame xyz pose
(66 numbers): ECHO's encoder adds a trainable encoding of it to the latent's, and a human's
forecast is its last observed pose plus the trunk's xyz change plus the frozen decoder's change
(decoded forecast latent minus decoded last latent). A robot agent has no xyz pose of its own:
its xyz part is the frozen human decoder's reading of its robot latent (robot encoder → human
decoder), so it still enters only through its robot encoder and leaves through its robot
decoder; training shows person 1 that way half the time, as a robot would look.

``scene_prior`` (needs ``human_residual``; issue 11): every agent's forecast starts from the
frozen xyz ECHO's forecast of the scene (the shipped ``echo_default.pt``, copied into the shared
checkpoint by :meth:`SharedForecaster.load_scene_prior`) instead of from its last observed pose. A
robot agent enters that ECHO as its pseudo-human (:meth:`SharedForecaster.pseudo_human`: robot
encoder → human decoder, stood where it stands), exactly as ``forecast_then_retarget`` shows it.
Each agent's forecast is turned into tokens, the trunk's output is a change from them, and a pose
is read back relative to them. With the zero-initialised decoder an untrained model forecasts
exactly that ECHO, for the human and (through its robot decoder) for the robot. ``change_gate``,
chosen after training on val and cross-validation folds (``hri gate``), keeps none of the trunk's
change for the first frames and ramps it in after. (The earlier ``human_prior``, ECHO's per-person path for the
human only, was replaced by it: docs/robots.md.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from echo_model.forecast.model import EchoConfig, EchoModel, WindowConfig, from_frame, person_frame, to_frame
from echo_model.retarget.model import SharedSpace
from echo_model.retarget.semantics import canonical_joints
from protocol.layouts import J

ROOT_DIM = 5  # pelvis xyz + facing (forward x, forward z) in the scene frame
_L_HIP, _R_HIP, _L_SH, _R_SH, _PELVIS = J["l_hip"], J["r_hip"], J["l_shoulder"], J["r_shoulder"], J["pelvis"]


@dataclass(frozen=True)
class SharedForecastConfig(WindowConfig):
    observe: int = 15
    horizon: int = 45
    d_model: int = 96
    n_heads: int = 4
    n_self_layers: int = 2
    n_temporal_mlp: int = 2
    n_refine: int = 2
    dropout: float = 0.1
    human_residual: bool = False  # xyz pose beside the latent (see the module docstring)
    scene_prior: bool = False  # every agent's forecast corrects the frozen xyz ECHO's of the scene (needs human_residual)
    # None: the trunk's change counts fully (training). (K, w): none of it for the first K forecast
    # frames, then a linear ramp up to w at the last frame; chosen after training (``hri gate``)
    change_gate: tuple[int, float] | None = None

    def __post_init__(self) -> None:
        if self.change_gate is not None:  # a list from JSON
            knee, final = self.change_gate
            if not (0 <= int(knee) < self.horizon and float(final) >= 0.0):
                raise ValueError(f"change_gate {self.change_gate}: needs 0 <= K < horizon and w >= 0")
            object.__setattr__(self, "change_gate", (int(knee), float(final)))
        if self.scene_prior and not self.human_residual:
            raise ValueError("scene_prior needs human_residual (the prior's forecast lives in the xyz part)")


def facing(poses: Tensor) -> tuple[Tensor, Tensor]:
    """(..., 22, 3) poses (Y up) → unit forward (..., 2) as (x, z) and rotation rows (..., 3, 3) [left, up, forward]."""
    across = (poses[..., _L_HIP, :] - poses[..., _R_HIP, :]) + (poses[..., _L_SH, :] - poses[..., _R_SH, :])
    lx, lz = across[..., 0], across[..., 2]
    n = torch.sqrt(lx * lx + lz * lz).clamp_min(1e-6)
    lx, lz = lx / n, lz / n
    fwd = torch.stack([-lz, lx], dim=-1)  # forward = left × up
    return fwd, rotation_from_forward(fwd)


def rotation_from_forward(fwd: Tensor) -> Tensor:
    """(..., 2) forward (x, z) → (..., 3, 3) world→body rows [left, up, forward] (left = up × forward)."""
    fwd = fwd / fwd.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    fx, fz = fwd[..., 0], fwd[..., 1]
    zero, one = torch.zeros_like(fx), torch.ones_like(fx)
    return torch.stack([torch.stack([fz, zero, -fx], -1), torch.stack([zero, one, zero], -1),
                        torch.stack([fx, zero, fz], -1)], dim=-2)


POSE_DIM = 22 * 3  # the xyz part of a token with ``human_residual``


class TokenEncoder(nn.Module):
    """ECHO's pose encoder on shared-space tokens: (..., K, 3) packed token → (..., D).

    With ``pose_dim`` > 0 the token's last ``pose_dim`` numbers (body-frame xyz) get their own
    trainable encoding, added to the latent's: the residual the frozen latent cannot carry."""

    def __init__(self, token_dim: int, d_model: int, pose_dim: int = 0) -> None:
        super().__init__()
        self.token_dim, self.pose_dim = token_dim, pose_dim
        core = token_dim - pose_dim
        self.net = nn.Sequential(nn.Linear(core, 2 * d_model), nn.GELU(), nn.Linear(2 * d_model, d_model))
        self.pose_net = (nn.Sequential(nn.Linear(pose_dim, 2 * d_model), nn.GELU(), nn.Linear(2 * d_model, d_model))
                         if pose_dim else None)

    def forward(self, packed: Tensor) -> Tensor:
        flat = packed.flatten(-2)[..., :self.token_dim]
        core = self.token_dim - self.pose_dim
        out = self.net(flat[..., :core])
        if self.pose_net is not None:
            out = out + self.pose_net(flat[..., core:])
        return out


class TokenDecoder(nn.Module):
    """ECHO's pose decoder on shared-space tokens: (..., D) → (..., K, 3) packed token change."""

    def __init__(self, token_dim: int, packed_joints: int, d_model: int) -> None:
        super().__init__()
        self.token_dim, self.packed_joints = token_dim, packed_joints
        self.net = nn.Sequential(nn.Linear(d_model, 2 * d_model), nn.GELU(), nn.Linear(2 * d_model, token_dim))
        nn.init.zeros_(self.net[-1].weight)  # with the residual: training starts at "nothing moves"
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, h: Tensor) -> Tensor:
        out = self.net(h)
        pad = self.packed_joints * 3 - self.token_dim
        return nn.functional.pad(out, (0, pad)).unflatten(-1, (self.packed_joints, 3))


class SharedForecaster(nn.Module):
    """Frozen shared space + an ECHO trunk over its tokens, for two agents (human or robot)."""

    def __init__(self, space: SharedSpace, config: SharedForecastConfig | None = None) -> None:
        super().__init__()
        self.config = c = config or SharedForecastConfig()
        self.space = space.eval()
        for p in self.space.parameters():
            p.requires_grad_(False)
        self.core_dim = space.config.latent_dim + ROOT_DIM  # latent + where the agent stands
        pose_dim = POSE_DIM if c.human_residual else 0
        self.token_dim = self.core_dim + pose_dim
        self.packed_joints = math.ceil(self.token_dim / 3)
        ecfg = EchoConfig(num_joints=self.packed_joints, observe=c.observe, horizon=c.horizon, d_model=c.d_model,
                          n_heads=c.n_heads, n_self_layers=c.n_self_layers, n_temporal_mlp=c.n_temporal_mlp,
                          n_refine=c.n_refine, dropout=c.dropout, use_text=False, use_dct=False,
                          residual_last_pose=True, person_frame=False, center_persons=False)
        self.echo = EchoModel(ecfg, TokenEncoder(self.token_dim, c.d_model, pose_dim),
                              TokenDecoder(self.token_dim, self.packed_joints, c.d_model))
        self.prior_source: dict = {}
        self.scene: nn.Module | None = None  # scene_prior: the frozen xyz ECHO (load_scene_prior or a checkpoint)
        self.scene_kind = "echo"

    def train(self, mode: bool = True) -> "SharedForecaster":
        super().train(mode)
        self.space.eval()  # frozen, always
        if self.scene is not None:
            self.scene.eval()
        return self

    # ------------------------------------------------------------------ the frozen scene forecast (scene_prior)
    def load_scene_prior(self, checkpoint=None) -> dict:
        """Make an xyz ECHO checkpoint (default: the shipped ``echo_default.pt``) the frozen scene
        prior. Returns where it came from (path, sha256)."""
        import hashlib
        from pathlib import Path

        from echo_model.forecast import checkpoint as ckpt_io

        if not self.config.scene_prior:
            raise ValueError("load_scene_prior: this model has no scene_prior")
        path = ckpt_io.DEFAULT_ECHO if checkpoint in (None, "", "default") else Path(checkpoint)
        ck = ckpt_io.load(path)
        cfg = ck.config
        want = (22, self.config.observe, self.config.horizon)
        if ck.kind != "echo" or (cfg.num_joints, cfg.observe, cfg.horizon) != want:
            raise ckpt_io.CheckpointError(f"checkpoint {path}: not an xyz ECHO of (joints, observe, horizon) {want}")
        self.set_scene_prior("echo", cfg.to_dict(), ck.state_dict)
        self.prior_source = {"checkpoint": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest()[:16],
                             "code_version": ck.code_version}
        return self.prior_source

    def set_scene_prior(self, kind: str, config: dict, state_dict: dict) -> None:
        """Install the frozen scene prior from its kind, config and weights (a checkpoint's copy)."""
        from echo_model.forecast import checkpoint as ckpt_io

        scene = ckpt_io.build_model(kind, ckpt_io.make_config(kind, config))
        scene.load_state_dict(state_dict)
        for p in scene.parameters():
            p.requires_grad_(False)
        self.scene = scene.eval()
        self.scene_kind = kind

    def scene_prior_tokens(self, world: Tensor, origin: Tensor, rot: Tensor) -> tuple[Tensor, Tensor]:
        """(B, 2, To, 22, 3) world poses of both agents (a robot as :meth:`pseudo_human`) → per agent
        (B, H, token_dim) tokens, in the scene frame, of the frozen ECHO's forecast (no intent)."""
        from echo_model.forecast.text import TEXT_DIM

        if self.scene is None:
            raise ValueError("scene_prior: no scene prior loaded (load_scene_prior, or a checkpoint with one)")
        b = world.shape[0]
        with torch.no_grad():
            pred = self.scene(world, world.new_zeros(b, TEXT_DIM), torch.zeros(b, dtype=torch.bool, device=world.device),
                              need_ind=False)["pred"]
            x = to_frame(pred, origin, rot)
            return self.human_tokens(x[:, 0]), self.human_tokens(x[:, 1])

    def pseudo_human(self, tokens: Tensor) -> Tensor:
        """(B, T, token_dim) tokens → (B, T, 22, 3) poses in the tokens' frame: the frozen human
        decoder's reading of the latent stood where the token stands (how ECHO sees a robot)."""
        lat = self.space.config.latent_dim
        rot = rotation_from_forward(tokens[..., lat + 3:lat + 5])
        return torch.einsum("btji,btkj->btki", rot, self._decoded_local(tokens[..., :lat])) + tokens[..., None, lat:lat + 3]

    # ------------------------------------------------------------------ tokens
    def human_tokens(self, poses: Tensor) -> Tensor:
        """(B, T, 22, 3) scene-frame poses → (B, T, token_dim) (derived joints rebuilt first for the
        latent; the xyz part, with ``human_residual``, is the measured pose in that body frame)."""
        canon = canonical_joints(poses)
        fwd, rot = facing(canon)
        pelvis = canon[..., _PELVIS, :]
        local = torch.einsum("btij,btkj->btki", rot, canon - pelvis[..., None, :])
        b, t = poses.shape[:2]
        z = self.space.encode_human(local.reshape(b * t, 22, 3)).reshape(b, t, -1)
        parts = [z, pelvis, fwd]
        if self.config.human_residual:
            own = torch.einsum("btij,btkj->btki", rot, poses - pelvis[..., None, :])
            parts.append(own.reshape(b, t, POSE_DIM))
        return torch.cat(parts, dim=-1)

    def robot_like(self, tokens: Tensor) -> Tensor:
        """Tokens with the xyz part replaced by the frozen human decoder's reading of the latent:
        what an agent seen only through the shared space looks like (a robot; training's person 1)."""
        if not self.config.human_residual:
            return tokens
        lat = self.space.config.latent_dim
        return torch.cat([tokens[..., :self.core_dim], self._decoded_local(tokens[..., :lat]).flatten(-2)], dim=-1)

    def _decoded_local(self, z: Tensor) -> Tensor:
        """(B, T, latent) → (B, T, 22, 3) body-frame pose, pelvis at the origin (frozen human decoder)."""
        b, t = z.shape[:2]
        local = self.space.decode_human(z.reshape(b * t, -1)).reshape(b, t, 22, 3)
        return local - local[..., _PELVIS:_PELVIS + 1, :]

    def robot_tokens(self, robot: str, q: Tensor, root: Tensor, fwd: Tensor) -> Tensor:
        """(B, T, J) joint angles + scene-frame root (B, T, 3) and forward (B, T, 2) → (B, T, token_dim)."""
        b, t = q.shape[:2]
        z = self.space.encode_robot(robot, q.reshape(b * t, -1)).reshape(b, t, -1)
        tok = torch.cat([z, root, fwd / fwd.norm(dim=-1, keepdim=True).clamp_min(1e-6)], dim=-1)
        if self.config.human_residual:
            tok = self.robot_like(torch.cat([tok, tok.new_zeros(b, t, POSE_DIM)], dim=-1))
        return tok

    def human_pose(self, tokens: Tensor, last: Tensor | None = None) -> Tensor:
        """(B, T, token_dim) → (B, T, 22, 3) scene-frame poses through the frozen human decoder.

        With ``human_residual``: the token's xyz part (last observed pose + the trunk's change) plus
        the frozen decoder's change from ``last`` (B, 1, token_dim), the last observed token (with
        ``scene_prior``: (B, T, token_dim), the prior's tokens, :meth:`forecast_tokens`)."""
        lat = self.space.config.latent_dim
        local = self._decoded_local(tokens[..., :lat])
        if self.config.human_residual:
            if last is None:
                raise ValueError("human_residual: human_pose needs the last observed token")
            own = tokens[..., self.core_dim:].unflatten(-1, (22, 3))
            local = own + local - self._decoded_local(last[..., :lat])
        rot = rotation_from_forward(tokens[..., lat + 3:lat + 5])
        return torch.einsum("btji,btkj->btki", rot, local) + tokens[..., None, lat:lat + 3]

    def robot_joints(self, robot: str, tokens: Tensor) -> Tensor:
        """(B, T, token_dim) → (B, T, J) joint angles (unclamped) through the frozen robot decoder."""
        b, t = tokens.shape[:2]
        lat = self.space.config.latent_dim
        return self.space.decode_robot(robot, tokens[..., :lat].reshape(b * t, lat)).reshape(b, t, -1)

    # ------------------------------------------------------------------ forecast
    def forward_tokens(self, tokens: Tensor) -> Tensor:
        """(B, 2, To, token_dim) → (B, 2, H, token_dim) forecast tokens (the trunk's, residual to the
        last observed token; :meth:`forecast_tokens` adds the prior of ``scene_prior``)."""
        packed = nn.functional.pad(tokens, (0, self.packed_joints * 3 - self.token_dim)).unflatten(-1, (self.packed_joints, 3))
        out = self.echo(packed, need_ind=False)["pred"]
        return out.flatten(-2)[..., :self.token_dim]

    def forecast_tokens(self, tokens: Tensor, priors: tuple[Tensor | None, Tensor | None] = (None, None)
                        ) -> tuple[Tensor, Tensor]:
        """(B, 2, To, F) observed tokens and, per agent, its scene prior's tokens (B, H, F) or None
        (without ``scene_prior``) → (forecast tokens (B, 2, H, F), the tokens they are a change from
        (B, 2, H, F), for :meth:`human_pose`): the last observed token, or the prior's."""
        last = tokens[:, :, -1:]
        h = self.config.horizon
        ref = torch.stack([last[:, i].expand(-1, h, -1) if priors[i] is None else priors[i] for i in (0, 1)], dim=1)
        change = self.forward_tokens(tokens) - last
        if self.config.change_gate is not None:
            change = change * self.gate_weights().to(change)[:, None]
        return ref + change, ref

    def gate_weights(self) -> Tensor:
        """(H,) weight of the trunk's change per forecast frame (:attr:`SharedForecastConfig.change_gate`)."""
        h = self.config.horizon
        if self.config.change_gate is None:
            return torch.ones(h)
        knee, final = self.config.change_gate
        return final * ((torch.arange(1, h + 1) - knee) / (h - knee)).clamp(0.0, 1.0)

    @staticmethod
    def scene_frame(human_obs: Tensor) -> tuple[Tensor, Tensor]:
        """Frame of the human (person 0) at its last observed pose: (origin (B, 3), rotation (B, 3, 3))."""
        return person_frame(human_obs[:, None])

    def priors_of(self, tok: Tensor, world0: Tensor, world1: Tensor | None, origin: Tensor,
                  rot: Tensor) -> tuple[Tensor | None, Tensor | None]:
        """Per agent, the scene prior's forecast tokens (B, H, F), or None without ``scene_prior``:
        ``tok`` (B, 2, To, F) the observed tokens, ``world0``/``world1`` (B, To, 22, 3) the agents'
        observed world poses; ``world1`` None: agent 1 is a robot (or shown as one), which the prior
        sees as its pseudo-human."""
        if not self.config.scene_prior:
            return None, None
        if world1 is None:
            world1 = from_frame(self.pseudo_human(tok[:, 1]), origin, rot)
        return self.scene_prior_tokens(torch.stack([world0, world1], dim=1), origin, rot)

    def forecast_humans(self, obs: Tensor) -> Tensor:
        """Two humans (B, 2, To, 22, 3) world → (B, 2, H, 22, 3) world (the training task)."""
        origin, rot = self.scene_frame(obs[:, 0])
        x = to_frame(obs, origin, rot)
        tok = torch.stack([self.human_tokens(x[:, 0]), self.human_tokens(x[:, 1])], dim=1)
        pred, ref = self.forecast_tokens(tok, self.priors_of(tok, obs[:, 0], obs[:, 1], origin, rot))
        poses = torch.stack([self.human_pose(pred[:, i], ref[:, i]) for i in (0, 1)], dim=1)
        return from_frame(poses, origin, rot), pred

    def forecast_with_robot(self, human_obs: Tensor, robot: str, robot_q: Tensor, robot_root: Tensor,
                            robot_forward: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Human (B, To, 22, 3) world + robot past joints (B, To, J) with its root (B, To, 3) and
        forward (B, To, 2), world → (human forecast (B, H, 22, 3) world, robot joints (B, H, J)
        unclamped, the robot's forecast as the human decoder reads it (B, H, 22, 3) world: what its
        joints stand for, the target of the retargeter's polish)."""
        origin, rot = self.scene_frame(human_obs)
        x = to_frame(human_obs, origin, rot)
        root = to_frame(robot_root, origin, rot)
        f3 = torch.stack([robot_forward[..., 0], torch.zeros_like(robot_forward[..., 0]), robot_forward[..., 1]], -1)
        f3 = torch.einsum("bij,btj->bti", rot, f3)
        tok = torch.stack([self.human_tokens(x), self.robot_tokens(robot, robot_q, root, f3[..., [0, 2]])], dim=1)
        pred, ref = self.forecast_tokens(tok, self.priors_of(tok, human_obs, None, origin, rot))
        human = from_frame(self.human_pose(pred[:, 0], ref[:, 0]), origin, rot)
        reading = from_frame(self.human_pose(pred[:, 1], ref[:, 1]), origin, rot)
        return human, self.robot_joints(robot, pred[:, 1]), reading
