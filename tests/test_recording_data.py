"""The mcap: data source and evaluate_recording on recordings built by hand (known answers)."""

from __future__ import annotations

import numpy as np
import pytest

from echo_model.data import spec
from echo_model.data.recording import evaluate_recording, load
from echo_model.recording_io import RecordingError
from tests.recording_util import DT_NS, forecast, pose, skeleton, write_recording

NS, SCENE, T0 = "rec", "s0", 1_700_000_000_000_000_000
FRAMES, H = 120, 45


def _dyad_items(p1_seq_base: int = 1000, drop_p1: int = 5):
    """p0 walks +10 mm/frame along x, p1 stands at x = 1 m; p1 counts seq from another base."""
    items = []
    for i in range(FRAMES):
        items.append(skeleton(NS, SCENE, "p0", i, T0, pose(0.01 * i)))
        if i != drop_p1:
            topic, msg, log = skeleton(NS, SCENE, "p1", p1_seq_base + i, T0 - p1_seq_base * DT_NS, pose(1.0))
            items.append((topic, msg, log))
    return items


def test_mcap_spec_turns_skeleton_streams_into_aligned_sequences(tmp_path):
    path = write_recording(tmp_path / "dyad.mcap", _dyad_items())
    seqs = spec.load(f"mcap:{path}")
    assert len(seqs) == 1
    s = seqs[0]
    assert s.meta["persons"] == ["p0", "p1"] and s.fps == 30.0 and s.joints.shape == (2, FRAMES, 22, 3)
    np.testing.assert_allclose(s.joints[0, 37], pose(0.37), atol=1e-6)
    np.testing.assert_allclose(s.joints[1, 37], pose(1.0), atol=1e-6)  # aligned by capture time, not raw seq
    assert not s.valid[1, 5].any() and s.valid[1, 4].all() and s.valid[0, 5].all()
    np.testing.assert_allclose(s.joints[1, 5], pose(1.0), atol=1e-6)  # gap interpolated, but invalid
    assert s.meta["t0_ns"] == T0


def test_seq_restart_starts_a_new_sequence_and_truncated_file_loads_what_is_readable(tmp_path):
    items = [skeleton(NS, SCENE, "p0", i % 30, T0 + (i // 30) * 10**9, pose(0.01 * i)) for i in range(60)]
    path = write_recording(tmp_path / "loop.mcap", items, flush_every=5)
    assert [s.num_frames for s in load(path)] == [30, 30]
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    seqs = load(cut)
    assert 1 <= sum(s.num_frames for s in seqs) < 60


def test_mcap_spec_errors_name_the_file(tmp_path):
    with pytest.raises(spec.SpecError, match="nope.mcap"):
        spec.load(f"mcap:{tmp_path / 'nope.mcap'}")
    bogus = tmp_path / "bogus.mcap"
    bogus.write_bytes(b"definitely not an mcap file")
    with pytest.raises(spec.SpecError, match="bogus.mcap"):
        spec.load(f"mcap:{bogus}")
    with pytest.raises(spec.SpecError, match="max_gap_s"):
        spec.load(f"mcap:{bogus}?max_gap_s=x")


def _with_offset_forecasts(items: list) -> list:
    """Add forecasts anchored at frames 10..119: the true future shifted 0.1 m along y."""
    for i0 in range(10, FRAMES):
        ks = np.arange(1, H + 1)
        fut0 = np.stack([pose(0.01 * (i0 + k), 0.1) for k in ks])
        fut1 = np.stack([pose(1.0, 0.1) for _ in ks])
        items.append(forecast(NS, SCENE, ["p1", "p0"], np.stack([fut1, fut0]), T0 + i0 * DT_NS, i0))
    return sorted(items, key=lambda it: it[2])


def test_evaluate_recording_hand_checkable_numbers(tmp_path):
    items = _with_offset_forecasts(_dyad_items())
    path = write_recording(tmp_path / "eval.mcap", items)
    out = evaluate_recording(path)
    assert out["fps"] == 30 and out["observe_s"] == 0.5 and out["horizons_s"] == [0.2, 0.5, 1.0, 1.5]
    assert out["windows"] == 61  # anchors 14..74 have 0.5 s of history and 1.5 s of recorded future
    assert out["skipped"] == 49 and out["recording"]["skipped"] == {"history_too_short": 4, "future_not_recorded": 45}
    echo = out["methods"]["echo"]
    assert echo["JPE"] == pytest.approx([100.0] * 4, abs=1e-3)
    assert echo["FDE"] == pytest.approx([100.0] * 4, abs=1e-3)
    assert echo["AJPE"] == pytest.approx([0.0] * 4, abs=1e-3)
    # Zero velocity: p0 is off by 10 mm per future frame, p1 by nothing -> mean 5 mm * k.
    assert out["methods"]["zero_velocity"]["JPE"] == pytest.approx([30.0, 75.0, 150.0, 225.0], abs=1e-3)
    assert out["methods"]["constant_velocity"]["JPE"] == pytest.approx([0.0] * 4, abs=1e-3)
    assert evaluate_recording(path, horizons_s=[1 / 30])["methods"]["zero_velocity"]["JPE"] == pytest.approx([5.0], abs=1e-3)


def test_evaluate_recording_without_forecasts_is_a_clear_error(tmp_path):
    path = write_recording(tmp_path / "noforecast.mcap", _dyad_items())
    with pytest.raises(RecordingError, match="no forecast stream"):
        evaluate_recording(path)


def test_evaluate_recording_leaves_out_futures_that_cross_a_clip_switch(tmp_path):
    """Looped playback tags frames '<spec>#<clip>': a window (past or future) spanning two clips is not scored."""
    items = _dyad_items()
    switch = 60  # frames >= 60 come from the next clip
    for _, msg, _ in items:
        frame = (msg.capture_time_ns - T0) // DT_NS
        msg.source = f"synthetic#{0 if frame < switch else 1}"
    out = evaluate_recording(write_recording(tmp_path / "switch.mcap", _with_offset_forecasts(items)))
    # Anchors 14..74 have history and a recorded future; those from 15 to 59 see frame 60 ahead,
    # those from 60 to 73 observe frames before it: only anchors 14 and 74 lie within one clip.
    assert out["recording"]["skipped"]["crosses_clip_switch"] == 45 + 14
    assert out["windows"] == 2
