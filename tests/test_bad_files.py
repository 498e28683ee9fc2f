"""Bad files through the real CLI: one clear line naming the file and the problem, exit code != 0.

Covered: a corrupt MCAP (replay, recover, render, ingest ``mcap:``), a truncated MCAP (``replay``
plays what is readable and says what was lost; ``recover`` agrees on how much), a malformed BVH
and SBU file (ingest), broken profiles (YAML, unknown key, wrong type, missing file), a broken
URDF (not XML; XML without the robot's joints).
"""

from __future__ import annotations

import re
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import REPO_ROOT, cli_command, wait_until, write_profile

DEMO = REPO_ROOT / "deploy" / "demo.yaml"

pytestmark = pytest.mark.timeout(180)


def cli(*args: str, timeout: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run(cli_command(*args), cwd=REPO_ROOT, capture_output=True, text=True, timeout=timeout)


def assert_clear_error(proc: subprocess.CompletedProcess, *needles: str) -> str:
    """Non-zero exit, no traceback, and exactly one message line (not a log line) on stderr,
    containing every needle (``error: ...`` from the CLI, ``render: ...`` from viz commands)."""
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0, f"exit code 0 for a bad file:\n{out[-2000:]}"
    assert "Traceback" not in out, f"a traceback instead of a clear error:\n{out[-3000:]}"
    lines = [line for line in proc.stderr.splitlines() if line.strip() and not _LOG_LINE.match(line)]
    assert len(lines) == 1, f"expected one error line, got {lines!r}\n{out[-2000:]}"
    for needle in needles:
        assert needle in lines[0], f"{needle!r} not in {lines[0]!r}"
    return lines[0]


_LOG_LINE = re.compile(r"^\d{4}-\d\d-\d\d[ T][\d:,.]+ (DEBUG|INFO|WARNING) ")


def _recording(path: Path, ns: str = "bf", n: int = 240) -> Path:
    from recording_util import pose, skeleton, write_recording

    t0 = time.time_ns()
    items = [skeleton(ns, "s0", p, i, t0, pose(0.01 * i)) for i in range(n // 2) for p in ("p0", "p1")]
    return write_recording(path, items, flush_every=20)


# ----------------------------------------------------------------------------- MCAP


def test_corrupt_mcap_is_one_clear_error_everywhere(tmp_path: Path) -> None:
    bad = tmp_path / "garbage.mcap"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for path in (bad, empty):
        assert_clear_error(cli("replay", str(path), "--profile", str(DEMO), "--wait", "0"), str(path))
        assert_clear_error(cli("recover", str(path), str(tmp_path / "fixed.mcap")), str(path))
        assert_clear_error(cli("render", str(path), "-o", str(tmp_path / "x.mp4")), str(path))
    assert_clear_error(cli("run", "ingest", "--profile", str(DEMO), "--set", f"services.ingest.source=mcap:{bad}"),
                       str(bad))
    missing = tmp_path / "nope.mcap"
    assert_clear_error(cli("replay", str(missing), "--profile", str(DEMO), "--wait", "0"), str(missing))


def test_replay_of_truncated_recording_plays_the_readable_part_and_says_what_was_lost(
        tmp_path: Path, namespace: str, zenoh_router: str, zenoh_port: int, probe) -> None:
    from protocol import keys

    full = _recording(tmp_path / "full.mcap")
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])  # no summary, no footer, a chunk cut in half

    fixed = tmp_path / "fixed.mcap"
    rec = cli("recover", str(cut), str(fixed))
    assert rec.returncode == 0, rec.stdout + rec.stderr
    from echo_model.recording_io import read_all

    messages, _, _ = read_all(fixed)
    readable = len(messages)
    assert 0 < readable < 240

    profile = write_profile(tmp_path, namespace, zenoh_port)
    got = probe.collect(keys.all_skeletons(namespace))
    proc = cli("replay", str(cut), "--profile", str(profile), "--rate", "20", "--wait", "10")
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    wait_until(lambda: len(got) >= readable, 10, what=f"{readable} replayed messages at the probe")
    assert len(got) == readable, f"replayed {len(got)} of {readable} readable messages\n{out}"
    m = re.search(r"replayed (\d+) messages", out)
    assert m and int(m.group(1)) == readable, out
    assert "incomplete" in out and "lost" in out, f"replay did not say what was lost:\n{out}"


# ----------------------------------------------------------------------------- data files


def test_malformed_bvh_and_sbu_files_name_the_file_and_line(tmp_path: Path) -> None:
    bvh = tmp_path / "broken.bvh"
    bvh.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    assert_clear_error(cli("run", "ingest", "--profile", str(DEMO), "--set", f"services.ingest.source=bvh:{bvh}"),
                       str(bvh), "line 4")
    take = tmp_path / "SBU" / "s01s02" / "05" / "001"
    take.mkdir(parents=True)
    (take / "skeleton_pos.txt").write_text("1," + ",".join(["0.5"] * 90) + "\n2,0.5,abc\n")
    assert_clear_error(cli("run", "ingest", "--profile", str(DEMO), "--set", f"services.ingest.source=sbu:{tmp_path}"),
                       str(take / "skeleton_pos.txt"), "line 2")


# ----------------------------------------------------------------------------- profiles


@pytest.mark.parametrize("text, needle", [
    ("namespace: x\nzenoh: {mode: peer\n", "valid YAML"),
    ("namespace: x\nscenes: [{id: s0}]\nservices: {ingest: {rate_hz: fast}}\n", "services.ingest.rate_hz"),
    ("namespace: x\nscenes: [{id: s0}]\nservices: {ingest: {sauce: 1}}\n", "services.ingest.sauce"),
    ("namespace: x\nscenes: [{id: s0}]\nzenoh: {router: 'http://x'}\n", "zenoh.router"),
    ("namespace: x\nscenes: [{id: s0}]\nzenoh: {auth: {user: u}}\n", "zenoh.auth"),
    ("- just\n- a list\n", "<root>"),
])
def test_broken_profile_is_one_line_naming_file_and_key(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text(text)
    assert_clear_error(cli("launch", str(path), "--duration", "1"), str(path), needle)


def test_missing_profile_and_bad_override(tmp_path: Path) -> None:
    missing = tmp_path / "absent.yaml"
    assert_clear_error(cli("run", "ingest", "--profile", str(missing)), str(missing))
    assert_clear_error(cli("run", "ingest", "--profile", str(DEMO), "--set", "services.ingest.rate_hz=-3"),
                       str(DEMO), "services.ingest.rate_hz")


# ----------------------------------------------------------------------------- URDF


def test_broken_urdf_names_the_file_and_the_problem(tmp_path: Path) -> None:
    not_xml = tmp_path / "tiago_dual.urdf"
    not_xml.write_text('<robot name="tiago_dual"><link name="base"><joint ')
    assert_clear_error(cli("retarget", "train", "--robots", "tiago_dual", "--robot-path", str(not_xml), "--steps", "1",
                           "--out", str(tmp_path / "x.pt")), str(not_xml), "not valid XML")
    no_joints = tmp_path / "empty_robot.urdf"
    no_joints.write_text('<robot name="tiago_dual"><link name="base_link"/></robot>')
    assert_clear_error(cli("retarget", "train", "--robots", "tiago_dual", "--robot-path", str(no_joints), "--steps", "1",
                           "--out", str(tmp_path / "x.pt")), str(no_joints), "arm_left_1_joint")


def test_unknown_robot_names_the_robot_and_the_registered_ones() -> None:
    proc = cli("retarget", "eval", "--robot", "nosuchbot", "--data", "synthetic?n=1")
    assert_clear_error(proc, "nosuchbot", "tiago_dual", "jvrc1")
