"""The launcher refuses a profile that can never work before it spawns anything, with one line
per problem and a non-zero exit; a service that dies at start N times in a row ends the launch."""

from __future__ import annotations

import socket
import subprocess
import time

import pytest

from helpers import cli_command, write_profile

pytestmark = pytest.mark.timeout(120)


def _launch(profile, *extra: str, timeout: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run(cli_command("launch", str(profile), *extra), capture_output=True, text=True, timeout=timeout)


def _error_lines(res: subprocess.CompletedProcess) -> list[str]:
    return [line for line in res.stderr.splitlines() if line.startswith("error: ")]


def _cuda() -> bool:
    import torch

    return torch.cuda.is_available()


@pytest.mark.parametrize("case", ["unknown_robot", "missing_source", "cuda_without_gpu", "broken_checkpoint",
                                  "missing_secret", "negative_duration", "unknown_profile_name"])
def test_a_profile_that_cannot_work_is_refused_in_one_line(tmp_path, namespace, zenoh_port, case):
    services: dict = {"router": {}}
    sections: dict = {}
    extra: list[str] = []
    if case == "unknown_robot":
        services["smooth"] = {}
        sections["robot"] = {"name": "nosuchbot", "stands_in_for": "p1"}
        key, words = "robot.name", "unknown robot 'nosuchbot'"
    elif case == "missing_source":
        services["ingest"] = {"source": f"mcap:{tmp_path}/gone.mcap"}
        key, words = "services.ingest.source", "gone.mcap does not exist"
    elif case == "cuda_without_gpu":
        if _cuda():
            pytest.skip("this host has a CUDA GPU: `device: cuda` is valid here")
        services["forecast"] = {"device": "cuda"}
        key, words = "services.forecast.device", "no usable CUDA GPU"
    elif case == "broken_checkpoint":
        bad = tmp_path / "broken.pt"
        bad.write_bytes(b"not a torch file")
        services["forecast"] = {"checkpoint": str(bad)}
        key, words = "services.forecast.checkpoint", "broken.pt"
    elif case == "missing_secret":
        sections["zenoh"] = {"mode": "peer", "router": f"tcp/127.0.0.1:{zenoh_port}", "multicast": False,
                             "auth": {"user": "u", "password_file": str(tmp_path / "u.pw")}}
        key, words = "zenoh.auth.password_file", "cannot read"
    elif case == "negative_duration":
        extra = ["--duration", "-1"]
        key, words = "--duration", "a positive number of seconds, got -1"
    else:
        key, words = "<file>", "a profile name (demo"
    profile = write_profile(tmp_path, namespace, zenoh_port, services, name="p.yaml", **sections)
    t0 = time.monotonic()
    res = _launch("no-such-profile" if case == "unknown_profile_name" else profile, *extra)
    assert res.returncode != 0, res.stdout + res.stderr
    lines = _error_lines(res)
    assert len(lines) == 1, res.stderr
    assert f"{key}: " in lines[0] and words in lines[0], lines[0]
    assert "Traceback" not in res.stderr and "started " not in res.stdout + res.stderr  # nothing was spawned
    print(f"{case}: refused in {time.monotonic() - t0:.1f} s: {lines[0]}")


def test_a_busy_router_port_is_refused(tmp_path, namespace):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        profile = write_profile(tmp_path, namespace, port, {"router": {}}, name="p.yaml")
        res = _launch(profile)
    lines = _error_lines(res)
    assert res.returncode != 0 and len(lines) == 1, res.stderr
    assert f"zenoh.router: tcp/127.0.0.1:{port} cannot be listened on here" in lines[0]


def test_every_problem_is_listed_at_once(tmp_path, namespace, zenoh_port):
    profile = write_profile(tmp_path, namespace, zenoh_port,
                            {"router": {}, "ingest": {"source": "mcap:gone.mcap"}, "smooth": {}},
                            name="p.yaml", robot={"name": "nosuchbot", "stands_in_for": "p1"})
    res = _launch(profile)
    lines = _error_lines(res)
    assert res.returncode != 0 and len(lines) == 2, res.stderr
    assert "robot.name" in lines[0] + lines[1] and "services.ingest.source" in lines[0] + lines[1]


def test_a_service_that_dies_at_start_stops_the_launch(tmp_path, namespace, zenoh_port):
    # Passes preflight (the spec parses) but the source refuses to load: the child exits 2 at once.
    profile = write_profile(tmp_path, namespace, zenoh_port,
                            {"router": {}, "ingest": {"source": "synthetic?bogus=1"}}, name="p.yaml")
    res = _launch(profile)
    assert res.returncode != 0, res.stdout + res.stderr
    lines = _error_lines(res)
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ingest exited 3 times in a row within 5 s of starting"), lines[0]
    assert "last error: error: data spec 'synthetic?bogus=1': unknown parameter(s) ['bogus']" in lines[0], lines[0]
    assert "all services stopped" in res.stderr + res.stdout  # the router was stopped too


def test_a_refused_connection_names_the_endpoint_and_cause(zenoh_port):
    from services.profile import ZenohSection
    from services.runtime import ZenohConnectError, open_session

    section = ZenohSection(mode="client", router=f"tcp/127.0.0.1:{zenoh_port}")
    with pytest.raises(ZenohConnectError) as info:
        open_session(section, wait_s=0.0)
    text = str(info.value)
    assert f"cannot connect to tcp/127.0.0.1:{zenoh_port}" in text and "no router is listening" in text
    assert "\n" not in text
    tls = ZenohSection(mode="client", router=f"tls/localhost:{zenoh_port}")
    with pytest.raises(ZenohConnectError, match="TLS mismatch"):
        open_session(tls, wait_s=0.0)


def test_profiles_are_found_by_name():
    from services.profile import DEPLOY_DIR, load_profile

    p = load_profile("demo")
    assert p.path.resolve() == (DEPLOY_DIR / "demo.yaml").resolve() and p.namespace == "demo"


def test_a_port_held_only_by_closing_connections_is_free():
    """As zenoh binds (SO_REUSEADDR): a router just stopped leaves TIME_WAIT, not a busy port."""
    from services.preflight import endpoint_busy

    with socket.socket() as listener:
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        port = listener.getsockname()[1]
        assert endpoint_busy(f"tcp/127.0.0.1:{port}") == "Address already in use"
        client = socket.create_connection(("127.0.0.1", port))
        accepted, _ = listener.accept()
        accepted.close()  # the server side closes first: its end goes to TIME_WAIT
        client.close()
    assert endpoint_busy(f"tcp/127.0.0.1:{port}") is None
