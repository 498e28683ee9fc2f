"""Cut sequences into (observed, future) training/evaluation windows.

Sequences are first brought to one fps with :func:`resample.resample`. ``observe`` and
``horizon`` are in frames at that fps. With ``allow_partial`` a window may run past the end
of its clip (SBU clips are 0.7-3 s, shorter than 0.5 s + 1.5 s): the future is padded by
repeating the last real frame and ``fut_valid`` is False there, so a loss or metric that
honours the mask never scores the padding.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from echo_model.data.resample import resample
from echo_model.data.types import InteractionSequence

log = logging.getLogger("echo_model.data.windows")


@dataclass
class Windows:
    """N windows stacked. Shapes: obs (N,P,To,22,3), fut (N,P,Tf,22,3), masks without the 3.

    ``skipped``: sequences that yielded no window at all (too short);
    ``skipped_windows``: window start positions dropped because too little real future
    remained (fewer than ``horizon`` frames, or ``min_future`` with ``allow_partial``).
    ``seq_index``/``starts``: where each window came from (index into the input list, start
    frame of the observation at ``fps``); ``future_frames``: (N,) real (unpadded) future frames.
    """

    obs: np.ndarray
    obs_valid: np.ndarray
    fut: np.ndarray
    fut_valid: np.ndarray
    texts: list[str]
    names: list[str]
    labels: list[str]
    seq_index: np.ndarray
    starts: np.ndarray
    future_frames: np.ndarray
    fps: float
    observe: int
    horizon: int
    skipped: int = 0
    skipped_windows: int = 0
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    def subset(self, index: np.ndarray | list[int]) -> "Windows":
        """Windows picked by index (e.g. a shuffled mini-batch or a class filter)."""
        idx = np.asarray(index, dtype=np.int64)
        return Windows(
            obs=self.obs[idx], obs_valid=self.obs_valid[idx], fut=self.fut[idx], fut_valid=self.fut_valid[idx],
            texts=[self.texts[i] for i in idx], names=[self.names[i] for i in idx],
            labels=[self.labels[i] for i in idx], seq_index=self.seq_index[idx], starts=self.starts[idx],
            future_frames=self.future_frames[idx],
            fps=self.fps, observe=self.observe, horizon=self.horizon, skipped=self.skipped,
            skipped_windows=self.skipped_windows, meta=dict(self.meta),
        )


def _window_starts(num_frames: int, observe: int, horizon: int, stride: int, allow_partial: bool, min_future: int) -> tuple[list[int], int]:
    need = observe + (min_future if allow_partial else horizon)
    candidates = range(0, max(num_frames - observe + 1, 0), stride)  # observation fits
    starts = [s for s in candidates if s + need <= num_frames]
    return starts, len(candidates) - len(starts)


def make_windows(
    seqs: list[InteractionSequence],
    observe: int,
    horizon: int,
    stride: int = 1,
    fps: float | None = 30,
    allow_partial: bool = False,
    min_future: int = 1,
) -> Windows:
    """Stack every (observe, horizon) window of ``seqs`` at ``fps`` (None: keep, must agree).

    All sequences must have the same number of persons. Raises ``ValueError`` naming the
    argument or sequence that is wrong.
    """
    if observe < 1:
        raise ValueError(f"observe must be >= 1 frame, got {observe}")
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1 frame, got {horizon}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if allow_partial and not 1 <= min_future <= horizon:
        raise ValueError(f"min_future must be in [1, horizon={horizon}], got {min_future}")
    seqs = list(seqs)
    if fps is None:
        fps_set = {s.fps for s in seqs}
        if len(fps_set) > 1:
            raise ValueError(f"sequences have different fps {sorted(fps_set)}; pass fps= to resample")
        fps = float(next(iter(fps_set))) if fps_set else 30.0
    persons = {s.num_persons for s in seqs}
    if len(persons) > 1:
        odd = next(s for s in seqs if s.num_persons != seqs[0].num_persons)
        raise ValueError(f"sequences mix person counts {sorted(persons)} (e.g. {odd.name!r} has {odd.num_persons})")
    P = seqs[0].num_persons if seqs else 2

    obs, obs_v, fut, fut_v = [], [], [], []
    texts, names, labels, seq_index, starts_all, fut_len = [], [], [], [], [], []
    skipped = skipped_windows = 0
    for k, seq in enumerate(seqs):
        s = resample(seq, fps)
        T = s.num_frames
        starts, dropped = _window_starts(T, observe, horizon, stride, allow_partial, min_future)
        skipped_windows += dropped
        if not starts:
            skipped += 1
            continue
        # Pad the tail once by repeating the last frame; padded frames are invalid.
        pad = max(0, starts[-1] + observe + horizon - T)
        joints, valid = s.joints, s.valid
        if pad:
            joints = np.concatenate([joints, np.repeat(joints[:, -1:], pad, axis=1)], axis=1)
            valid = np.concatenate([valid, np.zeros((P, pad, 22), dtype=bool)], axis=1)
        for st in starts:
            obs.append(joints[:, st:st + observe])
            obs_v.append(valid[:, st:st + observe])
            fut.append(joints[:, st + observe:st + observe + horizon])
            fut_v.append(valid[:, st + observe:st + observe + horizon])
            texts.append(s.text)
            names.append(s.name)
            labels.append(s.label)
            seq_index.append(k)
            starts_all.append(st)
            fut_len.append(min(horizon, T - st - observe))
    if skipped:
        log.info("%d of %d sequences too short for observe=%d horizon=%d at %g fps%s", skipped, len(seqs),
                 observe, horizon, fps, f" (min_future={min_future})" if allow_partial else "")

    def stack(items: list[np.ndarray], shape: tuple[int, ...], dtype) -> np.ndarray:
        return np.stack(items).astype(dtype, copy=False) if items else np.zeros(shape, dtype=dtype)

    return Windows(
        obs=stack(obs, (0, P, observe, 22, 3), np.float32),
        obs_valid=stack(obs_v, (0, P, observe, 22), bool),
        fut=stack(fut, (0, P, horizon, 22, 3), np.float32),
        fut_valid=stack(fut_v, (0, P, horizon, 22), bool),
        texts=texts, names=names, labels=labels,
        seq_index=np.asarray(seq_index, dtype=np.int64), starts=np.asarray(starts_all, dtype=np.int64),
        future_frames=np.asarray(fut_len, dtype=np.int64),
        fps=float(fps), observe=observe, horizon=horizon, skipped=skipped, skipped_windows=skipped_windows,
        meta={"allow_partial": allow_partial, "min_future": min_future, "stride": stride},
    )
