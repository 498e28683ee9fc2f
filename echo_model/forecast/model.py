"""The ECHO network (Valls Mascaro, Yan, Lee, ICRA 2024) for two interacting people.

One shot, no autoregression: the observed poses are padded to the full window by repeating
the last observed pose, every frame is encoded to a D-dim token, a text-intent token is
prepended, a per-person transformer and temporal MLPs model each person alone (the
"individual" motion), and dual cross-attention refines both persons against each other K
times (the "social" motion). Both are decoded to poses and added to the last observed pose.

Everything runs in a person-centred frame (person 0's last observed pelvis on the floor,
person 0 facing +Z) so the network never has to learn where the scene is; the output is
mapped back to world coordinates. Every ablation of the paper's Table 3 is a switch of
:class:`EchoConfig`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import torch
from torch import Tensor, nn

from protocol.layouts import J as JOINT_INDEX

PELVIS = JOINT_INDEX["pelvis"]
L_HIP, R_HIP = JOINT_INDEX["l_hip"], JOINT_INDEX["r_hip"]
L_SHOULDER, R_SHOULDER = JOINT_INDEX["l_shoulder"], JOINT_INDEX["r_shoulder"]


class WindowConfig:
    """What every forecaster config shares: a window of ``observe + horizon`` frames, and a strict
    dict form (an unknown key in a checkpoint is an error, not silently dropped)."""

    observe: int
    horizon: int

    @property
    def window(self) -> int:
        return self.observe + self.horizon

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict):
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown keys {sorted(unknown)}")
        return cls(**d)


@dataclass(frozen=True)
class EchoConfig(WindowConfig):
    """Hyper-parameters and the Table-3 ablation switches."""

    num_joints: int = 22
    observe: int = 15          # 0.5 s at 30 fps
    horizon: int = 45          # 1.5 s at 30 fps
    d_model: int = 128
    n_heads: int = 4
    ff_mult: int = 2
    n_self_layers: int = 2     # per-person self-attention transformer layers
    n_temporal_mlp: int = 2    # k: temporal MLP layers (mixing along time)
    n_refine: int = 2          # K: social refinement iterations (1 = "no iterative refinement")
    dropout: float = 0.1
    text_dim: int = 384        # all-MiniLM-L6-v2
    # Table-3 ablations (defaults = full ECHO).
    use_dct: bool = False            # "DCT input": DCT over time on input, IDCT on output
    use_temporal_mlp: bool = True    # False = "no temporal MLP"
    use_text: bool = True            # False = "no text" (no intent token at all)
    residual_last_pose: bool = True  # False = "no residual to the last observed pose"
    use_l_ind: bool = True           # False = "no L_ind" (read by the trainer's loss)
    person_frame: bool = True        # work in person 0's frame (invariance to the scene pose)
    center_persons: bool = True      # encode each person's poses about its own last pelvis (+ a root token term)
    # Per-person siMLPe path (not in the paper): a siMLPe network forecasts each person alone,
    # that forecast pads the window the transformer sees and is what the decoder corrects.
    simlpe_path: bool = False
    simlpe_blocks: int = 48
    # With path_gate the transformer works as without the path (padding and residual are the
    # last pose) and the output is blended with the path's forecast by a learned weight per
    # future frame and joint: pred = base + sigmoid(gate) * (echo - base).
    path_gate: bool = False
    # Frames (or DCT coefficients) per token: the transformer sees window / patch tokens, each
    # encoding ``patch`` consecutive poses (a lossless regrouping that cuts the attention cost).
    patch: int = 1
    # With use_dct: the transformer sees only the ``dct_keep`` lowest DCT coefficients (0 = all) as
    # tokens and its output has no higher ones; the per-person path carries the fast motion.
    dct_keep: int = 0

    def __post_init__(self) -> None:
        if self.dct_keep and (not self.use_dct or self.patch > 1 or not 0 < self.dct_keep <= self.window):
            raise ValueError(f"dct_keep={self.dct_keep} needs use_dct, patch=1 and at most {self.window} coefficients")
        if self.patch < 1 or self.window % self.patch or (not self.use_dct and self.observe % self.patch):
            raise ValueError(f"patch={self.patch} must divide the window ({self.window} frames)"
                             + ("" if self.use_dct else f" and observe ({self.observe})"))



# Named ablations of Table 3, as config changes from the full model.
ABLATIONS: dict[str, dict] = {
    "full": {},
    "dct_input": {"use_dct": True},
    "no_temporal_mlp": {"use_temporal_mlp": False},
    "no_text": {"use_text": False},
    "no_residual": {"residual_last_pose": False},
    "no_l_ind": {"use_l_ind": False},
    "no_iterative_refinement": {"n_refine": 1},
}


def ablation(name: str, base: EchoConfig | None = None) -> EchoConfig:
    """The config of a named Table-3 ablation (see ``ABLATIONS``)."""
    if name not in ABLATIONS:
        raise ValueError(f"unknown ablation {name!r}; known: {sorted(ABLATIONS)}")
    return replace(base or EchoConfig(), **ABLATIONS[name])


# --------------------------------------------------------------------------------------------
# Person-centred frame


def person_frame(obs: Tensor) -> tuple[Tensor, Tensor]:
    """Frame of person 0 at the last observed pose: (origin (B,3), rotation (B,3,3)).

    Origin: the pelvis projected on the floor plane (y = 0 kept, so heights stay absolute).
    Rotation about Y only, rows = new axes, so that person 0's facing direction (from hips and
    shoulders, as InterGen canonicalises) maps to +Z. ``p_local = R @ (p - origin)``.
    """
    last = obs[:, 0, -1]  # (B, J, 3)
    origin = last[:, PELVIS].clone()
    origin[:, 1] = 0.0
    across = (last[:, R_HIP] - last[:, L_HIP]) + (last[:, R_SHOULDER] - last[:, L_SHOULDER])
    # forward = up x across = (a_z, 0, -a_x): SMPL/InterGen convention (left hip at +X faces +Z)
    fx, fz = across[:, 2], -across[:, 0]
    norm = torch.sqrt(fx * fx + fz * fz)
    degenerate = norm < 1e-6
    fx = torch.where(degenerate, torch.zeros_like(fx), fx / norm.clamp_min(1e-6))
    fz = torch.where(degenerate, torch.ones_like(fz), fz / norm.clamp_min(1e-6))
    zero, one = torch.zeros_like(fx), torch.ones_like(fx)
    rot = torch.stack(
        [torch.stack([fz, zero, -fx], -1), torch.stack([zero, one, zero], -1), torch.stack([fx, zero, fz], -1)],
        dim=-2,
    )
    return origin, rot


# Broadcasts whose smaller operand varies along a short last axis (a point (.., 1, 3), a gate
# (H, J, 1)) are expanded explicitly: ONNX Runtime runs such an implicit broadcast element by
# element, ~10x slower than the same-shape op after an Expand (bench/forecast_bench.py batches).


def to_frame(x: Tensor, origin: Tensor, rot: Tensor) -> Tensor:
    """World (B, ..., 3) -> person frame."""
    shape = x.shape
    flat = x.reshape(shape[0], -1, 3)
    flat = flat - origin[:, None].expand_as(flat)
    return torch.matmul(flat, rot.transpose(1, 2)).reshape(shape)


def from_frame(x: Tensor, origin: Tensor, rot: Tensor) -> Tensor:
    """Person frame (B, ..., 3) -> world."""
    shape = x.shape
    flat = torch.matmul(x.reshape(shape[0], -1, 3), rot)
    return (flat + origin[:, None].expand_as(flat)).reshape(shape)


# --------------------------------------------------------------------------------------------
# Building blocks


def dct_matrix(n: int) -> Tensor:
    """Orthonormal DCT-II matrix (n, n): coefficients = M @ signal, signal = M.T @ coefficients."""
    k = torch.arange(n, dtype=torch.float64)[:, None]
    t = torch.arange(n, dtype=torch.float64)[None, :]
    m = torch.cos(math.pi / n * (t + 0.5) * k) * math.sqrt(2.0 / n)
    m[0] /= math.sqrt(2.0)
    return m.float()


def sinusoidal_embedding(n: int, d: int) -> Tensor:
    """(n, d) sinusoidal time embedding (Vaswani et al.)."""
    pos = torch.arange(n, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, d, 2, dtype=torch.float32) * (-math.log(10000.0) / d))
    emb = torch.zeros(n, d)
    emb[:, 0::2] = torch.sin(pos * div)
    emb[:, 1::2] = torch.cos(pos * div[: emb[:, 1::2].shape[1]])
    return emb


class PoseEncoder(nn.Module):
    """MLP: (..., J, 3) pose -> (..., D) token. Swappable (e.g. the shared-latent encoder)."""

    def __init__(self, num_joints: int, d_model: int, hidden: int | None = None) -> None:
        super().__init__()
        hidden = hidden or 2 * d_model
        self.net = nn.Sequential(nn.Linear(num_joints * 3, hidden), nn.GELU(), nn.Linear(hidden, d_model))

    def forward(self, pose: Tensor) -> Tensor:
        return self.net(pose.flatten(-2))


class PoseDecoder(nn.Module):
    """MLP: (..., D) token -> (..., J, 3) pose. Swappable (e.g. the shared-latent decoder)."""

    def __init__(self, num_joints: int, d_model: int, hidden: int | None = None, zero_init: bool = False) -> None:
        super().__init__()
        hidden = hidden or 2 * d_model
        self.num_joints = num_joints
        self.net = nn.Sequential(nn.Linear(d_model, hidden), nn.GELU(), nn.Linear(hidden, num_joints * 3))
        if zero_init:  # with the residual, training starts from zero-velocity (as siMLPe)
            nn.init.zeros_(self.net[-1].weight)
            nn.init.zeros_(self.net[-1].bias)

    def forward(self, token: Tensor) -> Tensor:
        return self.net(token).unflatten(-1, (self.num_joints, 3))


class TemporalMLP(nn.Module):
    """siMLPe-style block: a linear layer mixing along time, LayerNorm, residual."""

    def __init__(self, length: int, d_model: int) -> None:
        super().__init__()
        self.fc = nn.Linear(length, length)
        self.norm = nn.LayerNorm(d_model)

    def forward(self, x: Tensor) -> Tensor:  # (N, T, D)
        return x + self.norm(self.fc(x.transpose(1, 2)).transpose(1, 2))


class CrossBlock(nn.Module):
    """Pre-norm cross-attention + feed-forward: queries attend to the other person's tokens."""

    def __init__(self, d_model: int, n_heads: int, ff_mult: int, dropout: float) -> None:
        super().__init__()
        self.norm_q = nn.LayerNorm(d_model)
        self.norm_kv = nn.LayerNorm(d_model)
        self.attn = nn.MultiheadAttention(d_model, n_heads, dropout=dropout, batch_first=True)
        self.norm_ff = nn.LayerNorm(d_model)
        self.ff = nn.Sequential(
            nn.Linear(d_model, ff_mult * d_model), nn.GELU(), nn.Dropout(dropout), nn.Linear(ff_mult * d_model, d_model)
        )
        self.drop = nn.Dropout(dropout)

    def forward(self, q: Tensor, kv: Tensor) -> Tensor:
        kvn = self.norm_kv(kv)
        q = q + self.drop(self.attn(self.norm_q(q), kvn, kvn, need_weights=False)[0])
        return q + self.drop(self.ff(self.norm_ff(q)))


# --------------------------------------------------------------------------------------------
# ECHO


class EchoModel(nn.Module):
    """ECHO forecaster. ``forward(obs, text_emb, has_text) -> {"pred", "ind"}`` in world coords.

    obs: (B, P, To, J, 3) world coordinates, P = 1 (single-person mode) or 2.
    text_emb: (B, text_dim) sentence embeddings or None; has_text: (B,) bool (False -> the
    learned "no intent" token). Outputs (B, P, H, J, 3): "pred" is the final (socially refined
    when P = 2) forecast, "ind" the individual forecast before refinement (for L_ind).
    """

    def __init__(self, config: EchoConfig, encoder: nn.Module | None = None, decoder: nn.Module | None = None) -> None:
        super().__init__()
        c = self.config = config
        d = c.d_model
        if c.patch > 1 and (encoder is not None or decoder is not None):
            raise ValueError("patch > 1 needs ECHO's own pose encoder/decoder (a token holds several poses)")
        self.tokens = c.dct_keep or c.window // c.patch
        self.encoder = encoder if encoder is not None else PoseEncoder(c.num_joints * c.patch, d)
        self.decoder = decoder if decoder is not None else PoseDecoder(c.num_joints * c.patch, d, zero_init=c.residual_last_pose)
        self.register_buffer("time_emb", sinusoidal_embedding(self.tokens, d), persistent=False)
        self.person_emb = nn.Parameter(torch.zeros(2, d))
        if c.use_text:
            self.text_proj = nn.Linear(c.text_dim, d)
            self.no_intent = nn.Parameter(torch.randn(d) * 0.02)
        if c.use_dct:
            self.register_buffer("dct", dct_matrix(c.window)[: c.dct_keep or c.window], persistent=False)
        if c.center_persons:
            self.root_emb = nn.Linear(3, d)
        layer = nn.TransformerEncoderLayer(
            d, c.n_heads, c.ff_mult * d, c.dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.self_attn = nn.TransformerEncoder(layer, c.n_self_layers, enable_nested_tensor=False)
        self.temporal = (
            nn.ModuleList(TemporalMLP(self.tokens, d) for _ in range(c.n_temporal_mlp)) if c.use_temporal_mlp else None
        )
        self.refine_0 = nn.ModuleList(CrossBlock(d, c.n_heads, c.ff_mult, c.dropout) for _ in range(c.n_refine))
        self.refine_1 = nn.ModuleList(CrossBlock(d, c.n_heads, c.ff_mult, c.dropout) for _ in range(c.n_refine))
        self.out_norm = nn.LayerNorm(d)
        if c.simlpe_path:
            from echo_model.forecast.simlpe import SiMLPeCore

            self.simlpe = SiMLPeCore(c.num_joints, c.observe, c.horizon, c.simlpe_blocks)
            if c.path_gate:
                self.path_gate = nn.Parameter(torch.zeros(c.horizon, c.num_joints, 1))

    def forward(
        self, obs: Tensor, text_emb: Tensor | None = None, has_text: Tensor | None = None, need_ind: bool = True
    ) -> dict[str, Tensor]:
        """``need_ind=False`` (inference) skips decoding the individual forecast (~7 % of the work)."""
        c = self.config
        if obs.ndim != 5 or obs.shape[2] != c.observe or obs.shape[3:] != (c.num_joints, 3):
            raise ValueError(f"obs must be (B, P, {c.observe}, {c.num_joints}, 3), got {tuple(obs.shape)}")
        b, p = obs.shape[:2]
        if p not in (1, 2):
            raise ValueError(f"obs: 1 or 2 persons supported, got {p}")
        if c.person_frame:
            origin, rot = person_frame(obs)
            x = to_frame(obs, origin, rot)
        else:
            x = obs
        last = x[:, :, -1:]  # (B, P, 1, J, 3)
        base = None
        if c.simlpe_path:
            from echo_model.forecast.simlpe import residual_forecast

            base = residual_forecast(self.simlpe, obs)  # (B, P, H, J, 3) world, each person alone
            if c.person_frame:
                base = to_frame(base, origin, rot)
            ref = base if not c.path_gate else last.expand(-1, -1, c.horizon, -1, -1)
        else:
            ref = last.expand(-1, -1, c.horizon, -1, -1)
        padded = torch.cat([x, ref], dim=2)  # (B, P, T, J, 3)
        extra = self.person_emb[:p, None]
        if c.center_persons:
            # Both persons' poses look alike to the encoder; where each stands (in person 0's
            # frame) enters as one embedding per person, so the social module still knows it.
            root = last[:, :, :, PELVIS]  # (B, P, 1, 3)
            padded = padded - root[:, :, :, None].expand_as(padded)
            extra = extra + self.root_emb(root)
        if c.use_dct:
            padded = torch.matmul(self.dct, padded.flatten(-2)).unflatten(-1, padded.shape[-2:])
        if c.patch > 1:  # (B, P, T, J, 3) -> (B, P, T / patch, patch * J, 3)
            padded = padded.unflatten(2, (self.tokens, c.patch)).flatten(3, 4)
        tokens = self.encoder(padded) + self.time_emb + extra  # (B, P, T / patch, D)
        tokens = tokens.reshape(b * p, self.tokens, -1)
        if c.use_text:
            tokens = torch.cat([self._text_token(b, p, text_emb, has_text, tokens), tokens], dim=1)
        h = self.self_attn(tokens)
        if c.use_text:
            h = h[:, 1:]
        if self.temporal is not None:
            for block in self.temporal:
                h = block(h)
        h = h.reshape(b, p, self.tokens, -1)
        ind = self._decode(h, ref) if (need_ind or p == 1) else None
        if p == 1:
            pred = ind
        else:
            h0, h1 = h[:, 0], h[:, 1]
            for blk0, blk1 in zip(self.refine_0, self.refine_1):
                h0 = blk0(h0, h1)  # person 0 queries person 1
                h1 = blk1(h1, h0)  # person 1 queries the refined person 0
            pred = self._decode(torch.stack([h0, h1], dim=1), ref)
        if base is not None and c.path_gate:
            w = torch.sigmoid(self.path_gate).expand_as(pred)  # (H, J, 1) per frame and joint
            pred = base + w * (pred - base)
            ind = None if ind is None else (pred if p == 1 else base + w * (ind - base))
        if c.person_frame:
            pred = from_frame(pred, origin, rot)
            ind = pred if p == 1 else (from_frame(ind, origin, rot) if ind is not None else None)
            if base is not None and need_ind:
                base = from_frame(base, origin, rot)
        elif p == 1:
            ind = pred
        out = {"pred": pred}
        if ind is not None:
            out["ind"] = ind
        if base is not None and need_ind:
            out["base"] = base  # the siMLPe path's own forecast (its auxiliary loss)
        return out

    def _text_token(self, b: int, p: int, text_emb: Tensor | None, has_text: Tensor | None, like: Tensor) -> Tensor:
        token = self.no_intent.expand(b, -1)
        if text_emb is not None:
            if text_emb.shape != (b, self.config.text_dim):
                raise ValueError(f"text_emb must be ({b}, {self.config.text_dim}), got {tuple(text_emb.shape)}")
            mask = torch.ones(b, dtype=torch.bool, device=like.device) if has_text is None else has_text.bool()
            token = torch.where(mask[:, None], self.text_proj(text_emb), token)
        return token.repeat_interleave(p, dim=0)[:, None]  # (B*P, 1, D)

    def _decode(self, h: Tensor, ref: Tensor) -> Tensor:
        """Decoded poses plus ``ref`` (B, P, H, J, 3): the last pose repeated, or the siMLPe path's forecast."""
        c = self.config
        if c.use_dct:  # every coefficient shapes every frame: decode all, then IDCT
            out = self._unpatch(self.decoder(self.out_norm(h)))  # (B, P, T, J, 3)
            out = torch.matmul(self.dct.t(), out.flatten(-2)).unflatten(-1, (c.num_joints, 3))[:, :, c.observe:]
        else:  # the decoder is per token: decode only the future ones
            out = self._unpatch(self.decoder(self.out_norm(h[:, :, c.observe // c.patch:])))
        if c.residual_last_pose:
            out = out + ref
        return out

    def _unpatch(self, x: Tensor) -> Tensor:
        """(B, P, n, patch * J, 3) decoded tokens -> (B, P, n * patch, J, 3) poses."""
        return x.unflatten(3, (self.config.patch, self.config.num_joints)).flatten(2, 3)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
