"""Security of the secure profile (deploy/secure/lab.yaml): TLS + usrpwd + access control.

What is shown, over a real router process started from the profile:

* a session without credentials, with a wrong password, without TLS, or trusting another CA
  cannot open at all;
* an authenticated but unauthorised session (user ``intruder``) can publish scene data (so the
  negative below is not vacuous) but its puts on ``robot/*/command`` and ``robot/*/target``
  never reach a subscriber;
* ``retarget`` may put targets (not commands), ``smooth`` may put commands.

Certificates and passwords are generated here with the openssl CLI into ``tmp_path``: nothing
secret is in the repository (the last test checks that too).
"""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import REPO_ROOT, ServiceProcess, free_port, unique_namespace, wait_until

SECURE_PROFILE = REPO_ROOT / "deploy" / "secure" / "lab.yaml"
OPENSSL = shutil.which("openssl") or "/usr/bin/openssl"
USERS = ("router", "ingest", "forecast", "retarget", "smooth", "recorder", "client", "intruder")

pytestmark = pytest.mark.skipif(not Path(OPENSSL).exists(), reason="openssl CLI not available to generate test certificates")


# ----------------------------------------------------------------------------- secrets


def _openssl(*args: str, cwd: Path) -> None:
    res = subprocess.run([OPENSSL, *args], cwd=cwd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"openssl {' '.join(args[:2])} failed: {res.stderr.strip()[-300:]}")


def make_ca(directory: Path, name: str = "ca") -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.pem",
             "-days", "1", "-subj", f"/CN=echo-hri test {name}", cwd=directory)
    return directory / f"{name}.pem"


def make_server_cert(directory: Path, ips: list[str], name: str = "router", ca: str = "ca") -> None:
    """``<name>.pem``/``<name>.key`` signed by ``<ca>``, valid for localhost and ``ips``."""
    san = ",".join(["DNS:localhost"] + [f"IP:{ip}" for ip in ips])
    (directory / f"{name}.ext").write_text(f"subjectAltName={san}\n")
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
             "-subj", "/CN=localhost", cwd=directory)
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key", "-CAcreateserial",
             "-out", f"{name}.pem", "-days", "1", "-extfile", f"{name}.ext", cwd=directory)


def make_secrets(directory: Path, ips: list[str] = ("127.0.0.1",), users: tuple[str, ...] = USERS) -> Path:
    """Everything deploy/secure/lab.yaml reads from ``$ECHO_HRI_SECRETS``, freshly generated."""
    make_ca(directory)
    make_server_cert(directory, list(ips))
    lines = []
    for user in users:
        pw = secrets.token_hex(16)
        (directory / f"{user}.pw").write_text(pw + "\n")
        lines.append(f"{user}:{pw}")
    (directory / "credentials.txt").write_text("\n".join(lines) + "\n")
    for p in directory.iterdir():
        p.chmod(0o600)
    return directory


def secure_profile(namespace: str, endpoint: str):
    from services.profile import load_profile

    # Paths stay ``${ECHO_HRI_SECRETS}/...`` until a session is configured: the caller sets the
    # variable (monkeypatch in tests, the process environment in deployments).
    return load_profile(SECURE_PROFILE, [f"namespace={namespace}", f"zenoh.router={endpoint}"])


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture
def secure_router(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A router process from the secure profile on tls/127.0.0.1:<free port>; yields (profile, secrets)."""
    secrets_dir = make_secrets(tmp_path / "secrets")
    monkeypatch.setenv("ECHO_HRI_SECRETS", str(secrets_dir))
    ns, port = unique_namespace("sec"), free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    proc = ServiceProcess(["run", "router", "--profile", str(SECURE_PROFILE), "--set", f"namespace={ns}",
                           "--set", f"zenoh.router={endpoint}"], tmp_path / "router.log",
                          env={"ECHO_HRI_SECRETS": str(secrets_dir)})
    try:
        profile = secure_profile(ns, endpoint)
        wait_until(lambda: "started" in proc.log() or not proc.alive(), 20, what="secure router start")
        assert proc.alive(), f"router died:\n{proc.log()[-2000:]}"
        yield profile, secrets_dir
    finally:
        proc.stop()


def _session(profile, user: str, wait_s: float = 0.0):
    from services.runtime import open_session

    return open_session(profile.zenoh, "service", wait_s=wait_s, service=user)


def _command(robot: str = "tiago_dual"):
    from protocol.messages import JointCommand

    z = np.zeros(3, np.float32)
    return JointCommand(robot=robot, joint_names=["a", "b", "c"], positions=z, velocities=z, accelerations=z,
                        stamp_ns=time.time_ns(), input_capture_time_ns=time.time_ns(), seq=0)


def _target(robot: str = "tiago_dual"):
    from protocol.messages import JointTarget

    return JointTarget(robot=robot, scene="room0", person="p1", joint_names=["a", "b"], fps=30.0,
                       positions=np.zeros((4, 2), np.float32), start_time_ns=time.time_ns(),
                       input_capture_time_ns=time.time_ns())


def _intent():
    from protocol.messages import Intent

    return Intent(scene="room0", text="wave", issued_time_ns=time.time_ns(), source="test")


class _Watcher:
    """The recorder's identity subscribed to everything of the namespace."""

    def __init__(self, profile) -> None:
        from protocol import keys

        self.got: list[str] = []
        self.session = _session(profile, "recorder", wait_s=10)
        self.sub = self.session.declare_subscriber(keys.everything(profile.namespace),
                                                   lambda s: self.got.append(str(s.key_expr)))

    def keys_seen(self, suffix: str) -> list[str]:
        return [k for k in self.got if k.endswith(suffix)]

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def _put_all(session, profile, n: int = 5) -> None:
    """Puts on command, target and intent keys, repeated (a lost first put must not decide)."""
    from protocol import keys
    from protocol.codec import encode

    ns, robot = profile.namespace, profile.robot.name
    for _ in range(n):
        session.put(keys.robot_command(ns, robot), encode(_command(robot)))
        session.put(keys.robot_target(ns, robot), encode(_target(robot)))
        session.put(keys.intent(ns, "room0"), encode(_intent()))
        time.sleep(0.05)


# ----------------------------------------------------------------------------- tests


def test_unauthenticated_sessions_cannot_connect(secure_router, tmp_path: Path) -> None:
    import dataclasses

    import zenoh

    profile, secrets_dir = secure_router
    ok = _session(profile, "recorder", wait_s=10)  # the positive control: valid credentials connect
    ok.close()

    no_auth = dataclasses.replace(profile.zenoh, auth={})
    wrong_pw = tmp_path / "wrong.pw"
    wrong_pw.write_text("not-the-password\n")
    bad_pw = dataclasses.replace(profile.zenoh, auth={"user": "smooth", "password_file": str(wrong_pw)})
    unknown = dataclasses.replace(profile.zenoh, auth={"user": "mallory", "password_file": str(wrong_pw)})
    plain_tcp = dataclasses.replace(profile.zenoh, router=profile.zenoh.router.replace("tls/", "tcp/"))
    other_ca = make_ca(tmp_path / "other", "ca")
    wrong_ca = dataclasses.replace(profile.zenoh, config={**profile.zenoh.config,
                                                          "transport/link/tls/root_ca_certificate": str(other_ca)})
    from services.runtime import open_session

    for what, section in [("no credentials", no_auth), ("wrong password", bad_pw), ("unknown user", unknown),
                          ("plain tcp", plain_tcp), ("untrusted CA", wrong_ca)]:
        with pytest.raises(zenoh.ZError):
            s = open_session(section, "service", wait_s=0.0, service="smooth")
            s.close()
            pytest.fail(f"{what}: session opened")


def test_acl_only_listed_services_publish_robot_keys(secure_router) -> None:
    profile, _ = secure_router
    watcher = _Watcher(profile)
    sessions = {}
    try:
        for user in ("intruder", "retarget", "smooth"):
            sessions[user] = _session(profile, user, wait_s=10)
        time.sleep(0.5)  # subscriptions propagate through the router

        _put_all(sessions["intruder"], profile)
        wait_until(lambda: len(watcher.keys_seen("/intent")) >= 3, 5, what="intruder's intents (control)")
        time.sleep(0.5)
        assert watcher.keys_seen("/command") == [], "an unauthorised session published a robot command"
        assert watcher.keys_seen("/target") == [], "an unauthorised session published a robot target"

        watcher.got.clear()
        _put_all(sessions["retarget"], profile)
        wait_until(lambda: watcher.keys_seen("/target"), 5, what="retarget's targets")
        time.sleep(0.5)
        assert watcher.keys_seen("/command") == [], "retarget may publish targets only, not commands"

        watcher.got.clear()
        _put_all(sessions["smooth"], profile)
        wait_until(lambda: len(watcher.keys_seen("/command")) >= 3, 5, what="the smoother's commands")
        time.sleep(0.5)
        assert watcher.keys_seen("/target") == [], "smooth may publish commands only, not targets"
    finally:
        for s in sessions.values():
            s.close()
        watcher.close()


def test_no_secret_material_committed() -> None:
    """The secure profile references secrets by path only; the repo holds no keys/certs."""
    res = subprocess.run(["git", "ls-files"], cwd=REPO_ROOT, capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"not a git checkout: {res.stderr.strip()}")
    tracked = res.stdout.split()
    assert not [p for p in tracked if p.endswith((".pem", ".key", ".crt", ".p12", ".pw"))]
    for p in tracked:
        if p.startswith("deploy/"):
            text = (REPO_ROOT / p).read_text(errors="replace")
            assert "PRIVATE KEY" not in text and "BEGIN CERTIFICATE" not in text, p
    text = SECURE_PROFILE.read_text()
    assert "password:" not in text, "passwords belong in $ECHO_HRI_SECRETS/<service>.pw, not the profile"


def test_missing_secret_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from services.profile import load_profile
    from services.runtime import zenoh_config

    monkeypatch.delenv("ECHO_HRI_SECRETS", raising=False)
    profile = load_profile(SECURE_PROFILE)
    with pytest.raises(ValueError, match=r"ECHO_HRI_SECRETS.*not set"):
        zenoh_config(profile.zenoh, service="smooth")
    monkeypatch.setenv("ECHO_HRI_SECRETS", str(tmp_path))
    with pytest.raises(ValueError, match=r"zenoh.auth.password_file: cannot read .*smooth.pw"):
        zenoh_config(profile.zenoh, service="smooth")
