"""Shared fixtures: an isolated namespace, a free router port, an in-process router, a probe."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from helpers import Probe, free_port, open_router, unique_namespace, write_profile  # noqa: E402


@pytest.fixture
def namespace() -> str:
    return unique_namespace()


@pytest.fixture
def zenoh_port() -> int:
    return free_port()


@pytest.fixture
def zenoh_endpoint(zenoh_port: int) -> str:
    return f"tcp/127.0.0.1:{zenoh_port}"


@pytest.fixture
def zenoh_router(zenoh_port: int):
    """An in-process router session; yields its endpoint."""
    session = open_router(zenoh_port)
    try:
        yield f"tcp/127.0.0.1:{zenoh_port}"
    finally:
        session.close()


@pytest.fixture
def probe(zenoh_router: str):
    p = Probe(zenoh_router)
    try:
        yield p
    finally:
        p.close()


@pytest.fixture
def profile_factory(tmp_path: Path, namespace: str, zenoh_port: int):
    """``profile_factory(services={...}, **sections) -> Path`` of a loopback test profile."""
    counter = iter(range(1000))

    def make(services=None, **sections) -> Path:
        return write_profile(tmp_path, namespace, zenoh_port, services, name=f"profile{next(counter)}.yaml", **sections)

    return make


@pytest.fixture(scope="session")
def tiny_checkpoints(tmp_path_factory):
    """(echo, retarget) checkpoint paths: real small networks, made once per test session."""
    from helpers import tiny_echo_checkpoint, tiny_retarget_checkpoint

    # TIAGo++ ships with example-robot-data (a declared dependency): if it cannot be built the
    # install is broken, and every test that needs it must fail, not skip.
    d = tmp_path_factory.mktemp("tiny_ckpt")
    return tiny_echo_checkpoint(d / "echo.pt"), tiny_retarget_checkpoint(d / "retarget_tiago.pt", "tiago_dual")
