"""resample() and make_windows(): hand-checked values, masks, padding, skip counts."""

from __future__ import annotations

import numpy as np
import pytest

from echo_model.data.resample import resample
from echo_model.data.types import InteractionSequence
from echo_model.data.windows import make_windows


def _ramp(T: int, fps: float = 15.0, P: int = 2, name: str = "ramp") -> InteractionSequence:
    """joints[p, t, j, c] = t + 100 p + j / 100 + c / 1000, all valid."""
    t = np.arange(T, dtype=np.float32)[None, :, None, None]
    j = np.arange(22, dtype=np.float32)[None, None, :, None] / 100
    c = np.arange(3, dtype=np.float32)[None, None, None, :] / 1000
    p = 100 * np.arange(P, dtype=np.float32)[:, None, None, None]
    joints = np.broadcast_to(t + j + c + p, (P, T, 22, 3)).copy()
    return InteractionSequence(name, joints, np.ones((P, T, 22), bool), fps, text=f"text of {name}", label="lab")


def test_resample_doubles_with_midpoints():
    seq = _ramp(5)
    out = resample(seq, 30)
    assert out.fps == 30 and out.num_frames == 9
    np.testing.assert_allclose(out.joints[0, :, 0, 0], np.arange(9) / 2, atol=1e-6)
    assert out.meta["resampled_from_fps"] == 15
    assert out.text == seq.text and out.name == seq.name


def test_resample_validity_needs_both_neighbours():
    seq = _ramp(5)
    seq.valid[1, 2, 7] = False
    out = resample(seq, 30)
    # source frame 2 -> output 4 (exact), and the midpoints 3 and 5 that use it
    bad = np.where(~out.valid[1, :, 7])[0]
    assert bad.tolist() == [3, 4, 5]
    assert out.valid[0].all() and out.valid[1, :, 6].all()


def test_resample_down_and_same_fps():
    seq = _ramp(31, fps=30)
    down = resample(seq, 10)
    assert down.num_frames == 11
    np.testing.assert_allclose(down.joints[0, :, 0, 0], np.arange(0, 31, 3), atol=1e-5)
    assert resample(seq, 30) is seq
    odd = resample(_ramp(4, fps=25), 30)  # 3 s/25 -> 0.12 s span -> 4 frames at 30
    assert odd.num_frames == 4
    np.testing.assert_allclose(odd.joints[0, :, 0, 0], np.arange(4) * 25 / 30, atol=1e-5)
    with pytest.raises(ValueError, match="fps"):
        resample(seq, 0)


def test_windows_full_only():
    seqs = [_ramp(10, fps=30, name="a"), _ramp(4, fps=30, name="short")]
    w = make_windows(seqs, observe=3, horizon=4, stride=2, fps=30)
    # starts 0, 2 (0+7<=10; 2+7<=10; 4+7>10)
    assert len(w) == 2 and w.starts.tolist() == [0, 2] and w.skipped == 1
    assert w.obs.shape == (2, 2, 3, 22, 3) and w.fut.shape == (2, 2, 4, 22, 3)
    np.testing.assert_allclose(w.obs[1, 0, :, 0, 0], [2, 3, 4])
    np.testing.assert_allclose(w.fut[1, 1, :, 0, 0], [105, 106, 107, 108])
    assert w.fut_valid.all() and w.obs_valid.all()
    assert w.texts == ["text of a"] * 2 and w.names == ["a", "a"] and w.future_frames.tolist() == [4, 4]
    # candidate starts with a full observation that were dropped: a: 4, 6 ; short: 0
    assert w.skipped_windows == 3


def test_windows_partial_pads_and_masks():
    seq = _ramp(8, fps=30)
    w = make_windows([seq], observe=3, horizon=4, allow_partial=True, min_future=2)
    # starts 0..3 (need 3+2 <= 8); start 4 (1 real future) and 5 dropped
    assert w.starts.tolist() == [0, 1, 2, 3] and w.skipped == 0 and w.skipped_windows == 2
    last = w.fut[3, 0, :, 0, 0]
    np.testing.assert_allclose(last, [6, 7, 7, 7])  # padded by repeating the last real frame
    assert w.fut_valid[3, :, :2].all() and not w.fut_valid[3, :, 2:].any()
    assert w.future_frames.tolist() == [4, 4, 3, 2]
    sub = w.subset([3, 0])
    assert sub.starts.tolist() == [3, 0] and sub.future_frames.tolist() == [2, 4]


def test_windows_resample_to_target_fps():
    w = make_windows([_ramp(10, fps=15)], observe=5, horizon=5, fps=30)
    assert w.fps == 30 and len(w) == 19 - 10 + 1
    np.testing.assert_allclose(w.obs[0, 0, :, 0, 0], [0, 0.5, 1, 1.5, 2], atol=1e-6)


def test_windows_bad_arguments():
    with pytest.raises(ValueError, match="observe"):
        make_windows([_ramp(10)], 0, 4)
    with pytest.raises(ValueError, match="min_future"):
        make_windows([_ramp(10)], 3, 4, allow_partial=True, min_future=5)
    with pytest.raises(ValueError, match="person counts.*'solo'"):
        make_windows([_ramp(10), _ramp(10, P=1, name="solo")], 3, 4)
    empty = make_windows([], 3, 4)
    assert len(empty) == 0 and empty.obs.shape == (0, 2, 3, 22, 3)
