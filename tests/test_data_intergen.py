"""InterGen loader on fixture files written in the dataset's exact on-disk format."""

from __future__ import annotations

import numpy as np
import pytest

from echo_model.data import intergen
from echo_model.data.canonical import facing_yaw
from echo_model.data.spec import SpecError, load
from echo_model.data.synthetic import Body, forward_kinematics, rot_y
from protocol.layouts import J


def _pose_zup(T: int, x: float, y: float, yaw: float, seed: int) -> np.ndarray:
    """A (T, 22, 3) rest-pose person standing at (x, y) on a Z-up floor at z = 0.3, facing yaw."""
    body = Body.make(1.7 + 0.05 * seed)
    local = np.broadcast_to(np.eye(3), (T, 22, 3, 3)).copy()
    local[:, 0] = rot_y(np.full(T, yaw))
    root = np.tile([0.0, body.offsets[0, 1], 0.0], (T, 1))
    root[:, 0] += np.linspace(0, 0.3, T)  # drifts sideways
    pos, _ = forward_kinematics(body.offsets, local, root)  # Y up
    pos[..., 1] -= pos[..., 1].min() - 0.3
    pos[..., 0] += x
    pos[..., 2] += y
    # Y up -> Z up is the inverse of (x, y, z) -> (x, z, -y): (x, y, z) -> (x, -z, y)
    return np.stack([pos[..., 0], -pos[..., 2], pos[..., 1]], -1)


def write_clip(root, clip_id: str, T: int = 12, texts=("Two people shake hands.", "They greet.", "A handshake."),
               yaw1: float = 0.7, columns: int = 492):
    for k, (x, y, yaw) in enumerate(((1.0, 2.0, yaw1), (1.5, 3.0, yaw1 + np.pi))):
        d = root / "motions_processed" / f"person{k + 1}"
        d.mkdir(parents=True, exist_ok=True)
        arr = np.random.default_rng(k).standard_normal((T, columns)).astype(np.float32)
        arr[:, :66] = _pose_zup(T, x, y, yaw, k).reshape(T, 66)
        np.save(d / f"{clip_id}.npy", arr)
    (root / "annots").mkdir(exist_ok=True)
    (root / "annots" / f"{clip_id}.txt").write_text("\n".join(texts) + "\n")


@pytest.fixture()
def dataset(tmp_path):
    for i in range(1, 6):
        write_clip(tmp_path, str(i), T=10 + i)
    (tmp_path / "split").mkdir()
    (tmp_path / "split" / "train.txt").write_text("1\n2\n3\n")
    (tmp_path / "split" / "val.txt").write_text("4\n")
    (tmp_path / "split" / "test.txt").write_text("5\n3\n")
    (tmp_path / "ignore_list.txt").write_text("3\n")
    return tmp_path


def test_load_split_and_ignore(dataset):
    assert [s.meta["id"] for s in load(f"intergen:{dataset}?split=train")] == ["1", "2"]
    assert [s.meta["id"] for s in load(f"intergen:{dataset}?split=test")] == ["5"]
    assert [s.meta["id"] for s in load(f"intergen:{dataset}")] == ["1", "2", "4", "5"]
    assert len(load(f"intergen:{dataset}?limit=2")) == 2


def test_axes_canonical_frame_and_text(dataset):
    (seq,) = load(f"intergen:{dataset}?split=val")
    assert seq.joints.shape == (2, 14, 22, 3) and seq.fps == 30.0 and seq.valid.all()
    assert seq.text == "Two people shake hands." and len(seq.meta["texts"]) == 3
    # Y is up: the head is above the pelvis, floor at 0
    assert (seq.joints[:, :, J["head"], 1] > seq.joints[:, :, J["pelvis"], 1] + 0.4).all()
    assert seq.joints[..., 1].min() == pytest.approx(0.0, abs=1e-5)
    # person 1 at the origin facing +Z at frame 0; person 2 facing back (-Z)
    assert np.abs(seq.joints[0, 0, J["pelvis"], [0, 2]]).max() < 1e-5
    assert abs(facing_yaw(seq.joints[0, 0])) < 1e-5
    assert abs(abs(facing_yaw(seq.joints[1, 0])) - np.pi) < 1e-4
    # rigid: the distance between the two pelvises is preserved (raw: 1.0->1.5 in x, 2->3 in y)
    raw = load(f"intergen:{dataset}?split=val&canonical=0")[0]
    d_raw = np.linalg.norm(raw.joints[0, :, 0] - raw.joints[1, :, 0], axis=-1)
    d_can = np.linalg.norm(seq.joints[0, :, 0] - seq.joints[1, :, 0], axis=-1)
    np.testing.assert_allclose(d_raw, d_can, atol=1e-5)
    # the raw (uncanonicalised) clip is Y-up already: its floor sits at the fixture's z = 0.3
    assert raw.joints[..., 1].min() == pytest.approx(0.3, abs=1e-5)
    # the fixture put person 2 at Z-up y = -3 and person 1 at -2: after (x, y, z) -> (x, z, -y), +1 m in z
    assert raw.joints[1, 0, 0, 2] - raw.joints[0, 0, 0, 2] == pytest.approx(1.0, abs=1e-5)


def test_axis_conversion_of_one_point(tmp_path):
    arr = np.zeros((1, 492), dtype=np.float32)
    arr[0, :3] = (1.0, 2.0, 3.0)
    np.save(tmp_path / "m.npy", arr)
    np.testing.assert_allclose(intergen.read_motion(tmp_path / "m.npy")[0, 0], (1.0, 3.0, -2.0))
    assert np.linalg.det(intergen.Z_TO_Y) == pytest.approx(1.0)


def test_errors_name_the_file(dataset, tmp_path_factory):
    with pytest.raises(SpecError, match="not an InterGen root"):
        load(f"intergen:{tmp_path_factory.mktemp('empty')}")
    with pytest.raises(SpecError, match="InterGen root folder not found"):
        load(f"intergen:{dataset / 'nope'}")
    (dataset / "annots" / "4.txt").unlink()
    with pytest.raises(SpecError, match=r"4\.txt.*annotation file not found"):
        load(f"intergen:{dataset}?split=val")
    write_clip(dataset, "4", columns=300)
    with pytest.raises(SpecError, match=r"person1/4\.npy.*expected shape \(T, 492\)"):
        load(f"intergen:{dataset}?split=val")
    (dataset / "motions_processed" / "person2" / "5.npy").write_bytes(b"garbage")
    with pytest.raises(SpecError, match=r"person2/5\.npy.*unreadable"):
        load(f"intergen:{dataset}?split=test")
    (dataset / "split" / "val.txt").unlink()
    with pytest.raises(SpecError, match=r"val\.txt.*split file not found"):
        load(f"intergen:{dataset}?split=val")
    with pytest.raises(SpecError, match="needs a root"):
        load("intergen")


def test_frame_count_mismatch(tmp_path):
    write_clip(tmp_path, "7", T=10)
    arr = np.load(tmp_path / "motions_processed" / "person2" / "7.npy")
    np.save(tmp_path / "motions_processed" / "person2" / "7.npy", arr[:8])
    with pytest.raises(SpecError, match="8 frames but person1 has 10"):
        intergen.load_intergen(tmp_path)
