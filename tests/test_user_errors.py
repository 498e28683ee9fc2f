"""Bad input → one line naming what is wrong and what would fix it, exit 2, no traceback.

The table runs each case through ``services.cli.main`` (the ``echo-hri`` entry point) in this
process, to keep it quick; one case also runs as its own process (``python -m services``), the
way a person meets the message.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from echo_model.robots.registry import default_registry

REPO = Path(__file__).resolve().parents[1]
MCAP_HINT = "check the file name (recordings are .mcap files the recorder writes, e.g. under recordings/)"


def _cases(tmp: Path) -> list[tuple[str, list[str], dict[str, str], str]]:
    (tmp / "notes.mcap").write_text("hello, this is not a recording\n")
    (tmp / "empty.mcap").write_bytes(b"")
    (tmp / "tiny.mcap").write_bytes(b"\x89MCA")
    shared = tmp / "no-shared"
    robots = default_registry().names()
    return [
        ("text file named .mcap", ["render", "notes.mcap", "-o", "out.gif"], {},
         f"render: notes.mcap: not an MCAP recording (it is a text file: it does not start with the MCAP magic "
         f"bytes); {MCAP_HINT}"),
        ("empty .mcap", ["recover", "empty.mcap", "fixed.mcap"], {},
         f"error: empty.mcap: not an MCAP recording (the file is empty); {MCAP_HINT}"),
        ("cut inside the header", ["replay", "tiny.mcap", "--wait", "0"], {},
         f"error: tiny.mcap: not an MCAP recording (the file is only 4 bytes, shorter than an MCAP header); "
         f"{MCAP_HINT}"),
        ("missing recording", ["render", "gone.mcap", "-o", "out.gif"], {}, "render: gone.mcap: no such recording"),
        ("missing data folder", ["eval", "--data", "sbu"], {"ECHO_HRI_SHARED": str(shared)},
         f"error: data spec 'sbu': {shared}/data/sbu_kinect/SBU: SBU folder not found ($ECHO_HRI_SHARED is "
         f"'{shared}'); set $ECHO_HRI_SHARED to the folder that holds data/sbu_kinect, or name the folder: "
         "'sbu:/path/to/SBU'"),
        ("missing named data folder", ["eval", "--data", f"sbu:{tmp / 'nope'}"], {},
         f"error: data spec 'sbu:{tmp / 'nope'}': {tmp / 'nope'}: SBU folder not found (it should hold "
         "sAAsBB/CC/NNN/skeleton_pos.txt); check the path, or write plain 'sbu' to use "
         "$ECHO_HRI_SHARED/data/sbu_kinect/SBU"),
        ("unknown robot", ["retarget", "eval", "--robot", "nosuch", "--data", "synthetic?n=2"], {},
         f"error: unknown robot 'nosuch'; registered: {sorted(robots)}. Add one with --robot-config FILE.yaml "
         "(echo_model.robots.register_file)."),
        ("bad option value", ["render", "notes.mcap", "-o", "out.gif", "--fps", "fast"], {},
         "error: Invalid value for '--fps': Input should be a valid number, unable to parse string as a number "
         "(see 'echo-hri render --help')"),
        ("unknown option", ["render", "notes.mcap", "--fsp", "3"], {},
         "error: No such option: --fsp (Possible options: --fps) (see 'echo-hri render --help')"),
        ("missing argument", ["recover", "empty.mcap"], {},
         "error: Missing argument 'fixed'. (see 'echo-hri recover --help')"),
        ("unknown command", ["rendr"], {}, "error: No such command 'rendr'. Did you mean 'render'? "
         "(see 'echo-hri --help')"),
    ]


@pytest.mark.parametrize("case", range(11))
def test_bad_input_gives_one_line(case, tmp_path, monkeypatch, capsys):
    from services.cli import main

    name, args, env_extra, expected = _cases(tmp_path)[case]
    monkeypatch.chdir(tmp_path)
    for k, v in env_extra.items():
        monkeypatch.setenv(k, v)
    with pytest.raises(SystemExit) as exited:
        main(args)
    out, err = capsys.readouterr()
    assert exited.value.code == 2, (name, out, err)
    assert err.splitlines() == [expected], name
    assert "Traceback" not in out + err


def test_bad_input_in_a_real_process(tmp_path):
    name, args, _, expected = _cases(tmp_path)[0]
    res = subprocess.run([sys.executable, "-m", "services", *args], cwd=tmp_path, text=True, capture_output=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=120)
    lines = [ln for ln in res.stderr.splitlines() if " INFO [" not in ln]
    assert res.returncode == 2 and lines == [expected] and "Traceback" not in res.stderr + res.stdout, res.stderr


@pytest.mark.parametrize("module", ["services", "services.cli"])
def test_python_dash_m_runs_the_cli(module, tmp_path):
    res = subprocess.run([sys.executable, "-m", module, "version"], cwd=tmp_path, text=True, capture_output=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
    assert res.returncode == 0 and res.stdout.strip(), res.stderr


def test_verbose_keeps_the_traceback(tmp_path):
    res = subprocess.run([sys.executable, "-m", "services", "-v", "retarget", "eval", "--robot", "nosuch", "--data",
                          "synthetic?n=2"], cwd=tmp_path, text=True, capture_output=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=120)
    assert res.returncode != 0 and "Traceback" in res.stderr and "UnknownRobotError" in res.stderr
