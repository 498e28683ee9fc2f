"""Many robots per process: one retarget and one smooth process serve two robots in two scenes
(TIAGo++ for p1 of s0, JVRC-1 for p1 of s1), each robot's targets and commands on its own keys,
and the smoother ticks both on one control loop thread (real processes, real zenoh on loopback)."""

from __future__ import annotations

import ast
import re

import pytest
import yaml

from helpers import Probe, profile_dict, spawn_service, wait_until
from protocol import keys

pytestmark = pytest.mark.timeout(120)

ROBOTS = {"tiago_dual": "s0", "jvrc1": "s1"}  # robot -> the scene where it stands in for p1


def _two_robot_checkpoint(path):
    """A real (untrained, small) shared-space checkpoint covering both robots."""
    import torch

    from echo_model.retarget import checkpoint as rck
    from echo_model.retarget.model import SharedSpace, SharedSpaceConfig
    from echo_model.robots.registry import get_robot

    models = [get_robot(name) for name in ROBOTS]
    torch.manual_seed(0)
    m = SharedSpace(SharedSpaceConfig(latent_dim=8, hidden=16, layers=1, robots={r.name: r.num_joints for r in models}))
    for r in models:
        m.set_robot_limits(r.name, r.lower, r.upper)
    table = {r.name: {"joint_names": list(r.joint_names), "lower": r.lower.tolist(), "upper": r.upper.tolist()}
             for r in models}
    return rck.save(path, m.eval(), table, {"command": "tests.test_multi_robot._two_robot_checkpoint"})


def _threads(log: str, line: str) -> list[str]:
    """The python thread names a service logged on its ``line``."""
    m = re.search(re.escape(line) + r".*python threads: (\[.*\])", log)
    assert m, f"no {line!r} line with python threads in:\n{log}"
    return ast.literal_eval(m.group(1))


def test_one_retarget_and_one_smooth_process_serve_two_robots(tmp_path, namespace, zenoh_port, tiny_checkpoints):
    echo, _ = tiny_checkpoints
    raw = profile_dict(namespace, zenoh_port, {
        "router": {}, "ingest": {"source": "synthetic?n=2&seed=3&duration=3"}, "forecast": {"checkpoint": str(echo)},
        "retarget": {"checkpoint": str(_two_robot_checkpoint(tmp_path / "rt.pt"))},
        "smooth": {"rate_hz": 100, "state_wait_ms": 100}},
        scenes=[{"id": s, "persons": ["p0", "p1"]} for s in ("s0", "s1")])
    del raw["robot"]
    raw["robots"] = [{"name": r, "stands_in_for": "p1", "scene": s} for r, s in ROBOTS.items()]
    profile = tmp_path / "p.yaml"
    profile.write_text(yaml.safe_dump(raw, sort_keys=False))
    procs = {name: spawn_service(name, profile, tmp_path) for name in ("router", "ingest", "forecast", "retarget",
                                                                        "smooth")}
    probe = Probe(f"tcp/127.0.0.1:{zenoh_port}")
    try:
        targets = {r: probe.collect(keys.robot_target(namespace, r)) for r in ROBOTS}
        commands = {r: probe.collect(keys.robot_command(namespace, r)) for r in ROBOTS}

        def tracking(r: str) -> bool:
            captures = {m.input_capture_time_ns for _, m, _ in targets[r]}
            return sum(1 for _, m, _ in commands[r] if m.input_capture_time_ns in captures) >= 5

        wait_until(lambda: all(tracking(r) for r in ROBOTS) or not all(p.alive() for p in procs.values()), 90,
                   what="both robots commanded from their own targets")
        dead = [n for n, p in procs.items() if not p.alive()]
        assert not dead, "\n".join(procs[n].log() for n in dead)
        for r, scene in ROBOTS.items():
            _, t, _ = targets[r][-1]
            assert (t.robot, t.scene, t.person) == (r, scene, "p1")
            _, c, _ = commands[r][-1]
            assert c.robot == r and c.joint_names == t.joint_names
        assert targets["tiago_dual"][-1][1].joint_names != targets["jvrc1"][-1][1].joint_names
        probe.wait_alive(keys.all_health(namespace), {"retarget", "smooth"})
    finally:
        probe.close()
        codes = {name: p.stop() for name, p in reversed(procs.items())}
    assert codes["smooth"] == 0 and codes["retarget"] == 0, procs["smooth"].log() + procs["retarget"].log()
    smooth_log = procs["smooth"].log_path.read_text()
    assert "2 robot(s) (tiago_dual, jvrc1) at 100 Hz on one control loop thread" in smooth_log
    # Independent of the robot count: main (the control loop) and stats; subscriptions add none
    # (their callbacks run on zenoh's receiving thread). A thread per robot would make 4 here.
    for line in ("on one control loop thread", "control loop of 2 robot(s) ended"):
        threads = _threads(smooth_log, line)
        assert len(threads) <= 2, threads
    threads = _threads(procs["retarget"].log_path.read_text(), "2 robot(s) on one loop thread")
    assert len(threads) <= 2, threads  # main (the loop) and stats


def test_preflight_checks_every_robot_and_the_checkpoint_covers_them(tmp_path, tiny_checkpoints):
    from services.preflight import PreflightError, preflight
    from services.profile import profile_from_dict

    _, tiago_only = tiny_checkpoints
    raw = profile_dict("ns", 7447, {"retarget": {"checkpoint": str(tiago_only)}, "smooth": {}},
                       scenes=[{"id": s, "persons": ["p0", "p1"]} for s in ("s0", "s1")])
    del raw["robot"]
    raw["robots"] = [{"name": "jvrc1", "stands_in_for": "p1", "scene": "s1"},
                     {"name": "nosuchbot", "stands_in_for": "p1", "scene": "s0"}]
    with pytest.raises(PreflightError) as info:
        preflight(profile_from_dict(raw, tmp_path / "p.yaml"), ["retarget", "smooth"])
    problems = dict(info.value.problems)
    assert "unknown robot 'nosuchbot'" in problems["robots[1].name"], str(info.value)
    assert "a checkpoint trained for jvrc1, nosuchbot" in problems["services.retarget.checkpoint"], str(info.value)
