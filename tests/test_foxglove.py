"""Foxglove export: channel schema names, and the exported file decoded with the official readers."""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np
import pytest

import foxglove_schemas_protobuf  # noqa: E402,F401  (declared dependencies: a failed import is a failure)
import mcap.reader as mcap_reader  # noqa: E402
import mcap_protobuf.decoder as mcap_protobuf_decoder  # noqa: E402

from viz_recording_util import SCENE, write_demo_recording  # noqa: E402

from protocol.codec import decode_key  # noqa: E402
from protocol.layouts import INTERGEN22_BONES, J  # noqa: E402
from echo_model.viz.foxglove import Y_UP_TO_Z_UP, _quat, export_foxglove  # noqa: E402


def _read(path):
    """Every message decoded by mcap-protobuf-support's DecoderFactory, grouped by topic."""
    out = defaultdict(list)
    schemas = {}
    with open(path, "rb") as fh:
        reader = mcap_reader.make_reader(fh, decoder_factories=[mcap_protobuf_decoder.DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            out[channel.topic].append((message, decoded))
            schemas[channel.topic] = schema.name
    return out, schemas


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("fox")
    src = d / "demo.mcap"
    info = write_demo_recording(src, seconds=1.0)
    dst = d / "demo.foxglove.mcap"
    report = export_foxglove(src, dst)
    messages, schemas = _read(dst)
    return info, report, messages, schemas


def test_channel_schema_names(exported):
    info, report, messages, schemas = exported
    assert schemas[f"/foxglove/{SCENE}/humans"] == "foxglove.SceneUpdate"
    assert schemas[f"/foxglove/{SCENE}/forecast"] == "foxglove.SceneUpdate"
    assert schemas[f"/foxglove/{SCENE}/intent"] == "foxglove.SceneUpdate"
    assert schemas["/foxglove/robot/tiago_dual/joints"] == "foxglove.JointStates"
    assert schemas["/foxglove/robot/tiago_dual/state"] == "foxglove.JointStates"
    originals = {t: s for t, s in schemas.items() if t.startswith("echo/")}
    assert set(originals.values()) == {"echo_hri.v1.SkeletonFrame", "echo_hri.v1.Forecast", "echo_hri.v1.Intent",
                                       "echo_hri.v1.JointTarget", "echo_hri.v1.JointCommand",
                                       "echo_hri.v1.JointState"}
    # TIAGo++ ships with example-robot-data (a declared dependency): its links are always drawn
    assert schemas["/tf"] == "foxglove.FrameTransforms"
    assert schemas["/foxglove/robot/tiago_dual/links"] == "foxglove.SceneUpdate"


def test_skeletons_as_scene_entities(exported):
    info, _, messages, _ = exported
    humans = messages[f"/foxglove/{SCENE}/humans"]
    assert len(humans) == info["frames"] * len(info["persons"])
    decoded = [decode_key(f"echo/test/scene/{SCENE}/human/p0/skeleton", m.data)
               for m, _ in messages[f"echo/test/scene/{SCENE}/human/p0/skeleton"]]
    originals = {s.capture_time_ns: s for s in decoded}
    seen = Counter()
    for msg, update in humans:
        (entity,) = update.entities
        seen[entity.id] += 1
        assert entity.frame_id == "world"
        assert len(entity.spheres) == 22 and len(entity.lines[0].points) == 2 * len(INTERGEN22_BONES)
        head, pelvis = entity.spheres[J["head"]].pose.position, entity.spheres[J["pelvis"]].pose.position
        assert head.z > pelvis.z + 0.5, "exported Z up for Foxglove"
        if entity.id.endswith("/p0/observed"):
            src = originals[entity.timestamp.ToNanoseconds()]
            want = Y_UP_TO_Z_UP @ src.joints[J["l_wrist"]]
            got = entity.spheres[J["l_wrist"]].pose.position
            np.testing.assert_allclose([got.x, got.y, got.z], want, atol=1e-5)
    assert seen == {f"{SCENE}/p0/observed": info["frames"], f"{SCENE}/p1/observed": info["frames"]}


def test_forecasts_fade_over_the_horizon(exported):
    info, _, messages, _ = exported
    forecasts = messages[f"/foxglove/{SCENE}/forecast"]
    assert len(forecasts) == info["forecasts"]
    _, update = forecasts[0]
    poses = [e for e in update.entities if "/forecast/" in e.id and not e.id.endswith("paths")]
    assert len(poses) == 4 * len(info["persons"])
    alphas = [e.lines[0].color.a for e in poses if e.id.startswith(f"{SCENE}/p0/")]
    assert alphas == sorted(alphas, reverse=True) and alphas[0] > alphas[-1]


def test_joint_states_match_commands(exported):
    info, _, messages, _ = exported
    states = messages["/foxglove/robot/tiago_dual/joints"]
    commands = messages["echo/test/robot/tiago_dual/command"]
    assert len(states) == len(commands) == info["commands"]
    for (_, js), (raw, _) in zip(states, commands):
        cmd = decode_key("echo/test/robot/tiago_dual/command", raw.data)
        assert [j.name for j in js.joints] == cmd.joint_names
        np.testing.assert_allclose([j.position for j in js.joints], cmd.positions, atol=1e-6)
        assert js.timestamp.ToNanoseconds() == cmd.stamp_ns


def test_frame_transforms_compose_to_fk(exported):
    """world → root → … → wrist from /tf equals the FK wrist placed where the robot stands."""
    from echo_model.viz.robot import RobotFigure, base_pose, place

    info, _, messages, _ = exported
    tfs = messages["/tf"]
    assert tfs
    fig = RobotFigure.load("tiago_dual")
    msg, ft = tfs[len(tfs) // 2]
    assert len(ft.transforms) == 1 + sum(1 for c, (p, _) in fig.parent_of.items() if p in fig.links and c in fig.links)
    parent = {t.child_frame_id: t for t in ft.transforms}

    def matrix(t):
        x, y, z, w = t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = r, [t.translation.x, t.translation.y, t.translation.z]
        return m

    frame = "tiago_dual/arm_left_6_link"
    m = np.eye(4)
    while frame != "world":
        t = parent[frame]
        m = matrix(t) @ m
        frame = t.parent_frame_id
    # expected: the FK of the command in force, placed on p1 (the person the robot stands in for)
    from echo_model.viz.timeline import load_timeline

    stamp = ft.transforms[0].timestamp.ToNanoseconds()
    tl = load_timeline(_source_of(exported))
    q = tl.robots["tiago_dual"].positions_at(stamp)
    observed = {pid: tr.at(stamp)[1].joints for pid, tr in tl.scenes[SCENE].skeletons.items()}
    pos, rot = base_pose(observed, "p1", np.zeros(3))
    body = fig.body_points(q)[0][fig.links.index("arm_left_6_link")]
    want = Y_UP_TO_Z_UP @ place(body, pos, rot, fig.floor_lift)
    np.testing.assert_allclose(m[:3, 3], want, atol=1e-4)


def _source_of(exported):
    return exported[1].path.parent / "demo.mcap"


def test_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        a *= np.sign(np.linalg.det(a))
        x, y, z, w = _quat(a)
        back = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(back, a, atol=1e-9)


def test_no_copy_and_cli(exported, tmp_path):
    from typer.testing import CliRunner

    from services.cli import app

    src = _source_of(exported)
    dst = tmp_path / "only_fox.mcap"
    res = CliRunner().invoke(app, ["export-foxglove", str(src), str(dst), "--no-copy"])
    assert res.exit_code == 0, res.output
    _, schemas = _read(dst)
    assert schemas and all(name.startswith("foxglove.") for name in schemas.values())
    same = CliRunner().invoke(app, ["export-foxglove", str(src), str(src)])
    assert same.exit_code == 2 and "overwrite" in same.output


def test_measured_joint_states_exported(exported):
    info, _, messages, _ = exported
    states = messages["/foxglove/robot/tiago_dual/state"]
    assert len(states) == info["states"]
    originals = [decode_key("echo/test/robot/tiago_dual/state", m.data)
                 for m, _ in messages["echo/test/robot/tiago_dual/state"]]
    for (_, js), orig in zip(states, originals):
        assert [j.name for j in js.joints] == list(orig.joint_names)
        np.testing.assert_allclose([j.position for j in js.joints], orig.positions, atol=1e-6)
        assert js.timestamp.ToNanoseconds() == orig.stamp_ns
