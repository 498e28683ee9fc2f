"""Security of the secure profile (deploy/secure/lab.yaml): TLS + usrpwd + access control.

What is shown, over a real router process started from the profile:

* a session without credentials, with a wrong password, without TLS, or trusting another CA
  cannot open at all;
* authorisation by role: every user puts every kind of message; only each role's own kinds
  (ingest: skeletons, tracker: external, client: intents, forecast: forecasts, retarget: targets,
  smooth: commands; each service: its own stats) arrive, nothing of user ``intruder`` does, and
  fake health tokens (the intruder's, another service's name) never arrive;
* publisher-cache history (the recorder's restart recovery) passes the ACL;
* mutual TLS as an option: without a client certificate the CA signed, no session.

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
USERS = ("router", "ingest", "forecast", "retarget", "smooth", "recorder", "client", "tracker", "intruder")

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


# Which user may put which kind (deploy/secure/lab.yaml's policies); everything else is denied.
ROLE_OF_KIND = {"skeleton": "ingest", "external": "tracker", "intent": "client", "forecast": "forecast",
                "target": "retarget", "command": "smooth"}
ATTEMPTERS = ("intruder", "ingest", "tracker", "client", "forecast", "retarget", "smooth", "recorder")


def _tagged_messages(profile, user: str, rnd: int) -> list[tuple[str, str, bytes]]:
    """(kind, key, payload) of every kind, each payload naming ``user`` and the round."""
    from protocol import keys
    from protocol.codec import encode
    from protocol.messages import Forecast, Intent, JointCommand, JointTarget, ServiceStats, SkeletonFrame

    ns, robot, tag, now = profile.namespace, profile.robot.name, f"{user}#{rnd}", time.time_ns()
    skel = SkeletonFrame(scene="room0", person="p0", layout="intergen22", joints=np.full((22, 3), 9.0, np.float32),
                         capture_time_ns=now, seq=rnd, source=tag, source_id=user)
    z = np.zeros(2, np.float32)
    return [
        ("skeleton", keys.skeleton(ns, "room0", "p0"), encode(skel)),
        ("external", keys.external_skeleton(ns, "room0", "p0"), encode(skel)),
        ("intent", keys.intent(ns, "room0"), encode(Intent(scene="room0", text="wave", issued_time_ns=now, source=tag))),
        ("forecast", keys.forecast(ns, "room0"), encode(Forecast("room0", ["p0"], 30.0, np.zeros((1, 4, 22, 3), np.float32),
                                                                  tag, now, rnd))),
        ("target", keys.robot_target(ns, robot), encode(JointTarget(robot, "room0", "p1", [tag, "b"], 30.0,
                                                                     np.zeros((4, 2), np.float32), now, now))),
        ("command", keys.robot_command(ns, robot), encode(JointCommand(robot, [tag, "b"], z, z, z, now, now, rnd))),
        ("own_stats", keys.stats(ns, user), encode(ServiceStats(service=user, stamp_ns=now, uptime_s=1.0,
                                                                counters={tag: 1}))),
        ("other_stats", keys.stats(ns, "forecast" if user != "forecast" else "smooth"),
         encode(ServiceStats(service="x", stamp_ns=now, uptime_s=1.0, counters={tag: 1}))),
    ]


def _tag_of(key: str, payload: bytes) -> str:
    from protocol import keys
    from protocol.codec import MESSAGE_FOR_KIND, decode

    msg = decode(MESSAGE_FOR_KIND[keys.parse(key).kind], payload)
    for name in ("source", "model_id"):
        if getattr(msg, name, ""):
            return getattr(msg, name)
    if hasattr(msg, "joint_names"):
        return msg.joint_names[0]
    return next(iter(msg.counters))


def test_acl_by_role_intruder_messages_never_arrive(secure_router) -> None:
    """Every user puts every kind, five rounds; only each role's own kinds (and own stats) arrive,
    nothing of user ``intruder`` does. The last round's allowed messages are the barrier: once
    they are in, the denied ones (sent before them) would have been too."""
    profile, _ = secure_router
    got: list[tuple[str, str]] = []
    watcher = _session(profile, "recorder", wait_s=10)
    from protocol import keys

    sub = watcher.declare_subscriber(keys.everything(profile.namespace),
                                     lambda smp: got.append((str(smp.key_expr), _tag_of(str(smp.key_expr),
                                                                                        smp.payload.to_bytes()))))
    sessions = {u: _session(profile, u, wait_s=10) for u in ATTEMPTERS}
    try:
        def allowed(user: str, kind: str) -> bool:
            return ROLE_OF_KIND.get(kind) == user or (kind == "own_stats" and user != "tracker" and user != "client"
                                                      and user != "intruder")

        probe_key = keys.intent(profile.namespace, "room0")  # subscriptions have propagated once one put arrives
        wait_until(lambda: (sessions["client"].put(probe_key, _tagged_messages(profile, "client", 99)[2][2]),
                            any(t == "client#99" for _, t in got))[1], 10, what="subscription through the router")
        rounds = 5
        for rnd in range(rounds):
            for user in ATTEMPTERS:
                for kind, key, payload in _tagged_messages(profile, user, rnd):
                    sessions[user].put(key, payload)
        expected = {(kind, f"{user}#{rounds - 1}") for user in ATTEMPTERS
                    for kind, _, _ in _tagged_messages(profile, user, 0) if allowed(user, kind)}

        def kinds_seen() -> set[tuple[str, str]]:
            out = set()
            for key, tag in list(got):
                kind = keys.parse(key).kind
                if kind == "stats":
                    kind = "own_stats" if key.endswith("/" + tag.split("#")[0]) else "other_stats"
                out.add((kind, tag))
            return out

        wait_until(lambda: expected <= kinds_seen(), 15, what="every role's own last-round messages")
        seen = kinds_seen()
        leaked = sorted((k, t) for k, t in seen if t != "client#99" and not allowed(t.split("#")[0], k))
        assert not leaked, f"denied puts arrived: {leaked[:10]}"
        assert not [t for _, t in seen if t.startswith("intruder")], "the intruder's messages arrived"
    finally:
        sub.undeclare()
        for s in sessions.values():
            s.close()
        watcher.close()


def test_acl_fake_health_tokens_never_arrive(secure_router) -> None:
    profile, _ = secure_router
    from protocol import keys

    ns = profile.namespace
    watcher = _session(profile, "recorder", wait_s=10)
    seen: list[str] = []
    sub = watcher.liveliness().declare_subscriber(keys.all_health(ns), lambda smp: seen.append(str(smp.key_expr)),
                                                  history=True)
    intruder = _session(profile, "intruder", wait_s=10)
    forecast = _session(profile, "forecast", wait_s=10)
    tokens = []
    try:
        # the intruder claims to be a healthy smoother and itself; forecast claims smooth too
        tokens += [intruder.liveliness().declare_token(keys.health(ns, n)) for n in ("smooth", "intruder")]
        tokens.append(forecast.liveliness().declare_token(keys.health(ns, "smooth")))
        tokens.append(forecast.liveliness().declare_token(keys.health(ns, "forecast")))  # the positive control
        wait_until(lambda: keys.health(ns, "forecast") in seen, 10, what="forecast's own health token")
        alive = {str(r.ok.key_expr) for r in watcher.liveliness().get(keys.all_health(ns), timeout=2.0)
                 if r.ok is not None}
        router = keys.health(ns, "router")  # the router process's own token (legitimate)
        assert alive - {router} == {keys.health(ns, "forecast")}, alive
        assert [k for k in seen if k != router] == [keys.health(ns, "forecast")], seen
    finally:
        for t in tokens:
            t.undeclare()
        sub.undeclare()
        for s in (intruder, forecast, watcher):
            s.close()


def test_publisher_cache_history_passes_the_acl(secure_router) -> None:
    """The recorder's restart recovery (advanced pub/sub) works through the role ACL: a
    forecast published before the recorder's session existed reaches it from the cache."""
    from protocol import keys
    from services.recorder import subscribe_with_history
    from services.runtime import declare_publisher

    profile, _ = secure_router
    publisher = _session(profile, "forecast", wait_s=10)
    pub = declare_publisher(publisher, keys.forecast(profile.namespace, "room0"), cache=20)
    for rnd in range(10):
        pub.put(_tagged_messages(profile, "forecast", rnd)[3][2])
    recorder = _session(profile, "recorder", wait_s=10)
    got: list[str] = []
    sub = subscribe_with_history(recorder, keys.everything(profile.namespace),
                                 lambda smp: got.append(_tag_of(str(smp.key_expr), smp.payload.to_bytes())), 10.0)
    try:
        wait_until(lambda: len(got) >= 10, 10, what="the cached forecasts")
        assert got[:10] == [f"forecast#{r}" for r in range(10)]
    finally:
        sub.undeclare()
        pub.undeclare()
        recorder.close()
        publisher.close()


MTLS = ["zenoh.config.transport/link/tls/enable_mtls=true",
        "zenoh.config.transport/link/tls/connect_certificate=${ECHO_HRI_SECRETS}/{service}.pem",
        "zenoh.config.transport/link/tls/connect_private_key=${ECHO_HRI_SECRETS}/{service}.key"]


def test_mutual_tls_option(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With the three MTLS overrides (docs/security.md) the router also checks the client's
    certificate: a client whose certificate the CA signed connects; one with a certificate of
    another CA, or with the right password but no certificate, does not."""
    import dataclasses

    import zenoh

    from services.profile import load_profile
    from services.runtime import open_session

    secrets_dir = make_secrets(tmp_path / "secrets")
    for user in ("smooth", "recorder"):
        make_server_cert(secrets_dir, [], name=user)
    other = tmp_path / "other"
    make_ca(other)
    make_server_cert(other, [], name="smooth")
    monkeypatch.setenv("ECHO_HRI_SECRETS", str(secrets_dir))
    ns, port = unique_namespace("mtls"), free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    sets = [f"namespace={ns}", f"zenoh.router={endpoint}", *MTLS]
    args = ["run", "router", "--profile", str(SECURE_PROFILE)]
    for o in sets:
        args += ["--set", o]
    make_server_cert(secrets_dir, ["127.0.0.1"], name="router")  # the router's client side, too
    proc = ServiceProcess(args, tmp_path / "router.log", env={"ECHO_HRI_SECRETS": str(secrets_dir)})
    try:
        wait_until(lambda: "started" in proc.log() or not proc.alive(), 20, what="mTLS router start")
        assert proc.alive(), proc.log()[-2000:]
        profile = load_profile(SECURE_PROFILE, sets)
        ok = open_session(profile.zenoh, "service", wait_s=10, service="smooth")
        ok.close()
        no_cert = {k: v for k, v in profile.zenoh.config.items() if "connect_" not in k and "mtls" not in k}
        foreign = {**profile.zenoh.config, "transport/link/tls/connect_certificate": str(other / "smooth.pem"),
                   "transport/link/tls/connect_private_key": str(other / "smooth.key")}
        for what, config in [("no client certificate", no_cert), ("certificate of another CA", foreign)]:
            section = dataclasses.replace(profile.zenoh, config=config)
            with pytest.raises(zenoh.ZError):
                s = open_session(section, "service", wait_s=0.0, service="smooth")
                s.close()
                pytest.fail(f"{what}: session opened")
    finally:
        proc.stop()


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
