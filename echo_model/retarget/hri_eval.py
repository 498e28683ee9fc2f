"""``hri eval``: real dyads with person 1 replaced by a robot, two ways to forecast the robot.

Per window (observe 0.5 s, horizons as the ECHO evaluation): the robot's past is the retargeted
past of person 1 (frozen shared space, clamped), standing where person 1 stood; its true
future is the retargeted true future of person 1.

* ``shared``: the shared-space ECHO (:mod:`echo_model.retarget.shared_forecast`): person 0 in
  through the human encoder, the robot's joint angles through its robot encoder; the robot's
  future comes out of its robot decoder, clamped and polished (the retargeter's last step) toward
  the human decoder's reading of the same forecast; person 0's out of the human decoder.
* ``forecast_then_retarget``: today's pipeline: the robot's past decoded into a pseudo-human
  (robot encoder → human decoder, placed where person 1 stood), ECHO (the shipped xyz model)
  forecasts both, person 1's forecast is retargeted.

Per method and horizon: ``joint_rmse_rad`` (vs the retargeted true future), ``limb_direction_error_deg``
(robot future FK vs person 1's true future, all segments: arms, torso, head), ``human_jpe_mm``
(person 0). References in the same run: ``both_humans_seen`` gives person 0's JPE when person 1
is seen as the human they are, for the shipped ECHO and for the shared-space ECHO.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from echo_model.forecast.metrics import errors_mm, horizon_indices
from echo_model.retarget.retargeter import Retargeter
from echo_model.retarget.semantics import angle_deg, human_segment_directions, robot_segment_directions, to_body_frame
from echo_model.retarget.shared_forecast import SharedForecaster, facing

log = logging.getLogger("echo_model.retarget.hri_eval")
FPS = 30.0
OBSERVE_S = 0.5


def _retarget_frames(rt: Retargeter, world: np.ndarray) -> np.ndarray:
    """(N, T, 22, 3) world → (N, T, J) clamped joint angles."""
    n, t = world.shape[:2]
    return rt.retarget(world.reshape(n * t, 22, 3)).positions.reshape(n, t, -1)


def _segment_error(rt: Retargeter, q: np.ndarray, human_world: np.ndarray) -> np.ndarray:
    """(N, J) robot joints vs (N, 22, 3) world humans → (N,) mean angle over all segments."""
    r = robot_segment_directions(rt.robot, np.asarray(q, np.float32)).numpy()
    return angle_deg(r, human_segment_directions(to_body_frame(human_world))).mean(-1)


def _per_horizon(values: np.ndarray, idx: list[int]) -> list[float]:
    return [round(float(values[:, k].mean()), 4) for k in idx]


def _jpe(pred0: np.ndarray, fut: np.ndarray, valid: np.ndarray, idx: list[int]) -> list[float]:
    e = errors_mm(pred0[:, None], fut[:, :1], valid[:, :1])["JPE"]
    return [round(float(e[k]), 2) for k in idx]


def hri_windows(spec: str, horizons_s: list[float] | None, stride: int = 1):
    from echo_model.data.resample import resample
    from echo_model.data.spec import load
    from echo_model.data.windows import make_windows
    from echo_model.forecast.evaluate import default_horizons

    seqs = [resample(s, FPS) for s in load(spec)]
    if not seqs:
        raise ValueError(f"data spec {spec!r}: no sequences")
    if horizons_s is None:
        horizons_s = default_horizons([s.num_frames / FPS for s in seqs], OBSERVE_S)
    idx = horizon_indices(horizons_s, FPS)
    w = make_windows(seqs, int(round(OBSERVE_S * FPS)), max(idx) + 1, stride=stride, fps=FPS, allow_partial=False)
    if len(w) == 0:
        raise ValueError(f"data spec {spec!r}: no window holds {OBSERVE_S} s + {max(horizons_s)} s")
    return w, list(horizons_s), idx


@dataclass(frozen=True)
class HriData:
    """One robot's evaluation windows of one spec: what every scored model shares (``hri gate``
    scores a grid of gates on the same windows, so they are read and retargeted once)."""

    spec: str
    windows: Any
    horizons_s: list[float]
    idx: list[int]
    q_obs: np.ndarray  # (N, To, J) the retargeted past of person 1: the robot's past
    q_true: np.ndarray  # (N, H, J) the retargeted true future of person 1


def hri_data(retargeter: Retargeter, spec: str, horizons_s: list[float] | None = None, stride: int = 1) -> HriData:
    w, horizons_s, idx = hri_windows(spec, horizons_s, stride)
    return HriData(spec, w, horizons_s, idx, _retarget_frames(retargeter, w.obs[:, 1]),
                   _retarget_frames(retargeter, w.fut[:, 1]))


def evaluate_hri(retargeter: Retargeter, shared: SharedForecaster, data: str | HriData, forecaster=None,
                 horizons_s: list[float] | None = None, stride: int = 1, batch: int = 128) -> dict:
    """The ``hri eval`` JSON for one robot on a spec (or its :func:`hri_data`, built for this
    retargeter; ``horizons_s`` and ``stride`` are then its own). ``forecaster``: an ECHO
    :class:`Forecaster` for ``forecast_then_retarget`` (None: that method and its reference are left out)."""
    robot = retargeter.robot.name
    d = hri_data(retargeter, data, horizons_s, stride) if isinstance(data, str) else data
    w, horizons_s, idx, spec, q_obs, q_true = d.windows, d.horizons_s, d.idx, d.spec, d.q_obs, d.q_true
    h = max(idx) + 1
    obs, fut, fut_valid = w.obs, w.fut, w.fut_valid
    n = len(obs)
    results: dict[str, dict] = {}
    refs: dict[str, dict] = {}

    def robot_metrics(q_pred: np.ndarray) -> dict:
        rmse = np.sqrt(((q_pred - q_true) ** 2).mean(-1))  # (N, H)
        seg = _segment_error(retargeter, q_pred.reshape(n * h, -1), fut[:, 1].reshape(n * h, 22, 3)).reshape(n, h)
        return {"joint_rmse_rad": _per_horizon(rmse, idx), "limb_direction_error_deg": _per_horizon(seg, idx)}

    # --- shared: the robot is an agent of the forecast
    hum, qs, reads, hum_both = [], [], [], []
    with torch.inference_mode():
        for s in range(0, n, batch):
            o = torch.as_tensor(obs[s:s + batch], dtype=torch.float32)
            root = o[:, 1, :, 0]  # pelvis
            fwd, _ = facing(o[:, 1])
            hh, qq, rr = shared.forecast_with_robot(o[:, 0], robot, torch.as_tensor(q_obs[s:s + batch]), root, fwd)
            hum.append(hh[:, :h].numpy())
            qs.append(qq[:, :h].numpy())
            reads.append(rr[:, :h].numpy())
            hum_both.append(shared.forecast_humans(o)[0][:, 0, :h].numpy())
    # clamped, then polished toward what the forecast joints stand for (the retargeter's own last step)
    q_shared = retargeter.polish_toward(np.concatenate(qs).reshape(n * h, -1),
                                        np.concatenate(reads).reshape(n * h, 22, 3)).positions.reshape(n, h, -1)
    results["shared"] = {**robot_metrics(q_shared), "human_jpe_mm": _jpe(np.concatenate(hum), fut, fut_valid, idx)}
    refs["shared_forecaster"] = {"human_jpe_mm": _jpe(np.concatenate(hum_both), fut, fut_valid, idx)}

    # --- forecast_then_retarget: pseudo-human in, xyz ECHO, retarget person 1's forecast
    if forecaster is not None:
        # robot enc → human dec, stood frame by frame where person 1 stood (as the shared method's root)
        o1 = torch.as_tensor(obs[:, 1], dtype=torch.float32)
        fwd, rot = facing(o1)  # (N, To, 3, 3) world→body
        local = torch.as_tensor(retargeter.robot_to_human(q_obs.reshape(-1, q_obs.shape[-1]))).reshape(o1.shape)
        local = local - local[..., :1, :]  # pelvis (joint 0) at the origin
        pseudo = (torch.einsum("ntji,ntkj->ntki", rot, local) + o1[..., :1, :]).numpy()
        mixed = obs.copy()
        mixed[:, 1] = pseudo
        pred = forecaster.predict(mixed, [None] * n)[:, :, :h]
        q_ftr = _retarget_frames(retargeter, pred[:, 1])
        results["forecast_then_retarget"] = {**robot_metrics(q_ftr), "human_jpe_mm": _jpe(pred[:, 0], fut, fut_valid, idx)}
        both = forecaster.predict(obs, [None] * n)[:, :, :h]
        refs["echo"] = {"human_jpe_mm": _jpe(both[:, 0], fut, fut_valid, idx)}
    return {"robot": robot, "data": spec, "windows": int(n), "horizons_s": horizons_s, "methods": results,
            "both_humans_seen": refs}


#: Where the gate keeps none of the trunk's change both methods forecast the same, through two code
#: paths (tokens vs retargeter) that round apart by ~1e-4 deg; a difference below this is a tie.
TIE_DEG = 1e-3
GATE_RULE = ("a gate qualifies when, on every held-out set (val with the trained trunk; each fold's dyads with "
             "the same recipe trained without them), on every robot and at every horizon, `shared`'s limb direction "
             "error is at most `forecast_then_retarget`'s (+0.001 deg: rounding) and its person-0 JPE at most 1.1 x "
             "the shipped ECHO's with both humans seen; of those, the lowest limb direction error at the longest "
             "horizon (mean over sets and robots) wins, ties to the smaller weight, then the smaller K")


def choose_gate(sets: list[tuple[dict[str, dict], dict[tuple[int, float], dict[str, dict]]]]) -> tuple[int, float] | None:
    """The change gate :data:`GATE_RULE` picks, or None where no candidate qualifies.

    Per held-out set, ``(ungated, gated)``: ``ungated``, per robot, the ``hri eval`` result with
    ``forecast_then_retarget`` and the ``both_humans_seen`` ECHO reference; ``gated``, per candidate
    gate, per robot, its ``shared`` method. Why several sets: one val actor pair (SBU's) cannot tell a
    change that transfers to other people from one that fits that pair."""
    def qualifies(ungated: dict[str, dict], per_robot: dict[str, dict]) -> bool:
        for robot, shared in per_robot.items():
            ftr = ungated[robot]["methods"]["forecast_then_retarget"]
            echo = ungated[robot]["both_humans_seen"]["echo"]["human_jpe_mm"]
            if any(s > f + TIE_DEG for s, f in zip(shared["limb_direction_error_deg"], ftr["limb_direction_error_deg"])):
                return False
            if any(s > 1.1 * e for s, e in zip(shared["human_jpe_mm"], echo)):
                return False
        return True

    def score(gate: tuple[int, float]) -> tuple[float, float, int]:
        runs = [r for _, gated in sets for r in gated[gate].values()]
        return sum(r["limb_direction_error_deg"][-1] for r in runs) / len(runs), gate[1], gate[0]

    grid = sets[0][1].keys()
    ok = [g for g in grid if all(qualifies(ungated, gated[g]) for ungated, gated in sets)]
    return min(ok, key=score) if ok else None
