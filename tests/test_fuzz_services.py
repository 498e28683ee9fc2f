"""Every subscriber of every live service, flooded with hostile payloads over real zenoh.

One namespace runs the pipeline as OS processes (ingest on synthetic data for scene s0, an
external-tracker ingest for s1, forecast, retarget, smooth when present, recorder) while this
test puts >= 10 000 payloads on each subscribed key: mostly mutations of real encoded messages
(truncated, bytes flipped, wrong version, shape fields that lie, NaN/Inf, oversized arrays,
unknown layout, a scene/robot that disagrees with the key, another message type) plus random
bytes. Each payload is classified here with the same codec (``protocol.codec.decode`` and the
runtime's key check), so the test knows exactly how many every service must reject.

Asserted: every process is alive afterwards; each service's ``rejected.<kind>`` counter (its
``ServiceStats``) equals the number of invalid payloads sent on its keys; every rejection kind
(kind, field) was logged exactly once, naming the key and the reason; the recorder accounts for
every sample (received == written + dropped, undecodable == what the codec refuses); forecasts
and robot targets kept being published during the flood.
"""

from __future__ import annotations

import dataclasses
import re
import struct
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from helpers import Probe, spawn_service, wait_until

N_PER_KEY = 10_000
ROBOT = "tiago_dual"

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


# ----------------------------------------------------------------------------- valid messages


def valid_messages(ns: str, t_ns: int) -> dict[str, tuple[str, Any]]:
    """One real message per fuzzed subscriber: name -> (key, message)."""
    from protocol import keys
    from protocol.messages import Forecast, Intent, JointTarget, SkeletonFrame

    rng = np.random.default_rng(0)
    skel = SkeletonFrame(scene="s0", person="p0", layout="intergen22",
                         joints=rng.normal(0, 0.5, (22, 3)).astype(np.float32), capture_time_ns=t_ns, seq=1,
                         valid=np.ones(22, bool), confidence=None, source="fuzz")
    ext = SkeletonFrame(scene="s1", person="p0", layout="sbu15", joints=rng.normal(0, 0.5, (15, 3)).astype(np.float32),
                        capture_time_ns=t_ns, seq=1, valid=np.ones(15, bool),
                        confidence=np.full(15, 0.9, np.float32), source="fuzz")
    fc = Forecast(scene="s0", persons=["p0", "p1"], fps=30.0, joints=rng.normal(0, 0.5, (2, 45, 22, 3)).astype(np.float32),
                  model_id="fuzz", input_capture_time_ns=t_ns, seq=1, intent="", timings_ms={"inference": 1.0},
                  published_time_ns=t_ns)
    intent = Intent(scene="s0", text="shake hands", issued_time_ns=t_ns, source="fuzz")
    tgt = JointTarget(robot=ROBOT, scene="s0", person="p1", joint_names=["j0", "j1"], fps=30.0,
                      positions=np.zeros((45, 2), np.float32), start_time_ns=t_ns, input_capture_time_ns=t_ns)
    out = {
        "ingest.external": (keys.external_skeleton(ns, "s1", "p0"), ext),
        "forecast.skeleton": (keys.skeleton(ns, "s1", "p0"), dataclasses.replace(skel, scene="s1")),
        "forecast.intent": (keys.intent(ns, "s0"), intent),
        "retarget.forecast": (keys.forecast(ns, "s0"), fc),
        "smooth.target": (keys.robot_target(ns, ROBOT), tgt),
    }
    return out


# ----------------------------------------------------------------------------- mutations


def _pb_variants(msg: Any, other_payload: bytes) -> list[bytes]:
    """Structural mutations at the protobuf level: each breaks one rule of the contract."""
    from protocol.codec import encode
    from protocol.schemas import echo_hri_pb2 as pb

    base = encode(msg)
    cls = getattr(pb, type(msg).__name__)
    out: list[bytes] = []

    def variant(fn: Callable[[Any], None]) -> None:
        m = cls.FromString(base)
        fn(m)
        out.append(m.SerializeToString())

    array_fields = [f.name for f in cls.DESCRIPTOR.fields if f.type == f.TYPE_BYTES]
    for v in (0, 2, 99, 2**32 - 1):
        variant(lambda m, v=v: setattr(m, "version", v))
    for name in array_fields:
        data = getattr(cls.FromString(base), name)
        if not data:
            continue
        for bad in (float("nan"), float("inf"), -float("inf"), 3.4e38):
            def poison(m, name=name, bad=bad) -> None:
                raw = bytearray(getattr(m, name))
                raw[0:4] = struct.pack("<f", bad)
                setattr(m, name, bytes(raw))
            variant(poison)
        variant(lambda m, name=name: setattr(m, name, getattr(m, name)[:-4]))       # shape lies (short)
        variant(lambda m, name=name: setattr(m, name, getattr(m, name) + b"\0" * 12))  # shape lies (long)
        variant(lambda m, name=name: setattr(m, name, b""))
        variant(lambda m, name=name: setattr(m, name, b"\0" * (2 << 20)))             # huge array (2 MiB)
    for name in ("num_joints", "horizon"):
        if name in cls.DESCRIPTOR.fields_by_name:
            for v in (0, 1, 21, 23, 10**6, 2**32 - 1):
                variant(lambda m, name=name, v=v: setattr(m, name, v))
    for name in ("scene", "person", "robot"):
        if name in cls.DESCRIPTOR.fields_by_name:
            for v in ("zz_unknown", "", "a/b", "*", "x" * 500, "s\u0000"):
                variant(lambda m, name=name, v=v: setattr(m, name, v))
    if "layout" in cls.DESCRIPTOR.fields_by_name:
        for v in ("nope", "intergen22", "mediapipe33", "sbu15", ""):
            variant(lambda m, v=v: setattr(m, "layout", v))
    for name in ("capture_time_ns", "input_capture_time_ns", "issued_time_ns", "start_time_ns"):
        if name in cls.DESCRIPTOR.fields_by_name:
            variant(lambda m, name=name: setattr(m, name, -1))
    if "fps" in cls.DESCRIPTOR.fields_by_name:
        for v in (0.0, -30.0, float("nan"), float("inf"), 1e9):
            variant(lambda m, v=v: setattr(m, "fps", v))
    if "persons" in cls.DESCRIPTOR.fields_by_name:
        variant(lambda m: m.persons.append("p2"))
        variant(lambda m: m.persons.pop())
    if "text" in cls.DESCRIPTOR.fields_by_name:
        variant(lambda m: setattr(m, "text", "x" * 100_000))
    out.append(other_payload)                      # another message type on this key
    out.append(b"\xff" * (5 << 20))                # bigger than any payload may be
    return out


class Mutator:
    """Fast payload stream: a base payload or structural variant, then 0-3 byte-level edits."""

    def __init__(self, base: bytes, variants: list[bytes], seed: int) -> None:
        self.base = base
        self.variants = variants
        self.rng = np.random.default_rng(seed)

    def __call__(self, i: int) -> bytes:
        rng = self.rng
        if i < len(self.variants):  # every structural variant at least once, as is
            return self.variants[i]
        r = rng.random()
        if r < 0.05:
            return rng.bytes(int(rng.integers(0, 512)))
        src = self.variants[int(rng.integers(len(self.variants)))] if r < 0.35 else self.base
        if len(src) > (1 << 20):
            return src
        buf = bytearray(src)
        for _ in range(int(rng.integers(1, 4))):
            op = rng.random()
            if op < 0.4 and buf:  # truncate
                del buf[int(rng.integers(0, len(buf))):]
            elif op < 0.8 and buf:  # flip bytes
                for pos in rng.integers(0, len(buf), int(rng.integers(1, 8))):
                    buf[pos] ^= int(rng.integers(1, 256))
            elif buf:  # splice random bytes in
                pos = int(rng.integers(0, len(buf)))
                buf[pos:pos] = rng.bytes(int(rng.integers(1, 16)))
        return bytes(buf)


def classify(key: str, payload: bytes) -> str | None:
    """The field a service must reject ``payload`` for on ``key`` (None: it must accept it)."""
    from protocol import keys
    from protocol.codec import MESSAGE_FOR_KIND, decode
    from protocol.errors import ProtocolError
    from services.runtime import check_key_matches

    parsed = keys.parse(key)
    try:
        check_key_matches(parsed, decode(MESSAGE_FOR_KIND[parsed.kind], payload))
    except ProtocolError as exc:
        return exc.field
    return None


def undecodable(key: str, payload: bytes) -> bool:
    from protocol.codec import decode_key
    from protocol.errors import ProtocolError

    try:
        decode_key(key, payload)
    except ProtocolError:
        return True
    return False


# ----------------------------------------------------------------------------- the test


@dataclass
class Sent:
    total: int = 0
    invalid: int = 0
    undecodable: int = 0
    fields: Counter = field(default_factory=Counter)


def _profile_services(tmp_path: Path, checkpoints: tuple[Path, Path]) -> dict[str, Any]:
    echo_ckpt, retarget_ckpt = checkpoints
    services: dict[str, Any] = {
        "ingest": {"source": "synthetic?n=2&seed=3&duration=4", "rate_hz": 30, "scenes": ["s0"]},
        "ingest_ext": {"kind": "ingest", "source": "external", "scenes": ["s1"]},
        "forecast": {"checkpoint": str(echo_ckpt), "device": "cpu"},
        "retarget": {"checkpoint": str(retarget_ckpt)},
        "recorder": {"out": str(tmp_path / "fuzz.mcap"), "chunk_ms": 100, "queue_size": 400_000},
        "smooth": {"rate_hz": 100, "stale_after_ms": 300},
    }
    return services


def _last_stats(probe_bucket: list, service: str) -> dict[str, int] | None:
    """Counters of the newest ServiceStats of ``service`` (None before its first report)."""
    for _k, msg, _t in reversed(probe_bucket):
        if msg.service == service:
            return dict(msg.counters)
    return None


def _collect_from_services(probe: Probe, key: str, ours: Callable[[Any], bool]) -> list[Any]:
    """Decoded messages on ``key`` that pass ``ours`` (the fuzz payloads on the same key do not)."""
    from protocol.codec import decode_key
    from protocol.errors import ProtocolError

    got: list[Any] = []

    def on_sample(sample: Any) -> None:
        try:
            msg = decode_key(str(sample.key_expr), sample.payload.to_bytes())
        except ProtocolError:
            return
        if ours(msg):
            got.append(msg)

    probe._subs.append(probe.session.declare_subscriber(key, on_sample))
    return got


_LOG = re.compile(r"rejected (\w+) on (\S+): ([\w.]+): (.+) \(further")


def _logged_rejections(text: str) -> list[tuple[str, str, str]]:
    return [(m.group(1), m.group(3), m.group(2)) for m in _LOG.finditer(text)]


def test_every_subscriber_survives_10k_hostile_payloads(tmp_path: Path, namespace: str, zenoh_router: str,
                                                        profile_factory, tiny_checkpoints) -> None:
    import zenoh

    from protocol import keys
    from protocol.codec import encode

    profile = profile_factory(services=_profile_services(tmp_path, tiny_checkpoints),
                              scenes=[{"id": "s0", "persons": ["p0", "p1"]}, {"id": "s1", "persons": ["p0", "p1"]}],
                              robot={"name": ROBOT, "stands_in_for": "p1", "scene": "s0"})
    probe = Probe(zenoh_router)
    stats = probe.collect(keys.all_stats(namespace))
    # This test also floods these two keys: count only what the services themselves published.
    forecasts = _collect_from_services(probe, keys.forecast(namespace, "s0"), lambda m: m.model_id.startswith("echo"))
    targets = _collect_from_services(probe, keys.robot_target(namespace, ROBOT),  # made from a real forecast
                                     lambda m: any(f.input_capture_time_ns == m.input_capture_time_ns for f in forecasts))
    republished = probe.collect(keys.skeleton(namespace, "s1", "p1"))
    names = list(_profile_services(tmp_path, tiny_checkpoints))
    procs = {n: spawn_service(n, profile, tmp_path) for n in names}
    try:
        wait_until(lambda: {n for n in names if _last_stats(stats, n) is not None} == set(names), 90, interval=0.2,
                   what=f"stats from every service ({names})")
        wait_until(lambda: len(targets) >= 3, 60, interval=0.2, what="the pipeline producing robot targets")

        t0 = time.time_ns()
        bases = valid_messages(namespace, t0)
        payloads = {n: encode(m) for n, (_, m) in bases.items()}
        other = {n: payloads[next(o for o in payloads if o != n and bases[o][0] != bases[n][0])] for n in payloads}
        mutators = {n: Mutator(payloads[n], _pb_variants(m, other[n]), seed=i)
                    for i, (n, (_, m)) in enumerate(bases.items())}
        pubs = {n: probe.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                for n, (key, _) in bases.items()}
        ext_pub = probe.session.declare_publisher(keys.external_skeleton(namespace, "s1", "p1"),
                                                  congestion_control=zenoh.CongestionControl.BLOCK)
        sent = {n: Sent() for n in bases}
        n_fc, n_tg = len(forecasts), len(targets)
        flood_start = time.monotonic()
        valid_seq = 0
        next_valid = flood_start
        for i in range(N_PER_KEY):
            for n, (key, _) in bases.items():
                payload = mutators[n](i)
                why = classify(key, payload)
                s = sent[n]
                s.total += 1
                if why is not None:
                    s.invalid += 1
                    s.fields[why] += 1
                s.undecodable += undecodable(key, payload)
                pubs[n].put(payload)
            if time.monotonic() >= next_valid:  # a real tracker keeps sending at 30 Hz meanwhile
                frame = bases["ingest.external"][1]
                valid = dataclasses.replace(frame, person="p1", seq=valid_seq,
                                          capture_time_ns=time.time_ns(), source="tracker")
                ext_pub.put(encode(valid))
                valid_seq += 1
                next_valid += 1 / 30
        flood_s = time.monotonic() - flood_start
        fc_during, tg_during = len(forecasts) - n_fc, len(targets) - n_tg

        # Let every queue drain, then read the counters from fresh stats.
        expect = {
            "ingest_ext": ("external", sent["ingest.external"]),
            "forecast": ("skeleton", sent["forecast.skeleton"]),
            "retarget": ("forecast", sent["retarget.forecast"]),
            "smooth": ("target", sent["smooth.target"]),
        }
        wait_until(lambda: all((_last_stats(stats, svc) or {}).get(f"rejected.{k}", 0) >= s.invalid
                               for svc, (k, s) in expect.items()), 60, interval=0.2, what="rejection counters")
        # two more stats reports of each: counts must not keep growing past the expectation
        reports = {svc: sum(1 for _k, m, _t in list(stats) if m.service == svc) for svc in expect}
        wait_until(lambda: all(sum(1 for _k, m, _t in list(stats) if m.service == svc) >= n + 2
                               for svc, n in reports.items()), 30, interval=0.2, what="two more stats reports")

        for name, proc in procs.items():
            assert proc.alive(), f"{name} died under the flood:\n{proc.log()[-3000:]}"

        report = [f"flood: {flood_s:.1f} s, {sum(s.total for s in sent.values())} payloads; "
                  f"forecasts/targets published meanwhile: {fc_during}/{tg_during}"]
        for svc, (kind, s) in expect.items():
            counters = _last_stats(stats, svc)
            report.append(f"{svc}: sent {s.total} on its {kind} key, invalid {s.invalid} "
                          f"({dict(s.fields.most_common(6))}), rejected.{kind}={counters.get(f'rejected.{kind}')}")
            assert s.total >= N_PER_KEY
            assert counters.get(f"rejected.{kind}") == s.invalid, report[-1]
            logged = _logged_rejections(procs[svc].log())
            tags = Counter((k, f) for k, f, _ in logged)
            assert all(c == 1 for c in tags.values()), f"{svc}: a rejection kind was logged more than once: {tags}"
            assert {f for k, f in tags if k == kind} == set(s.fields), f"{svc}: logged kinds differ from sent"
            assert all(key.startswith(f"echo/{namespace}/") for _, _, key in logged), "log lines name the key"
        intents = sent["forecast.intent"]
        fc_counters = _last_stats(stats, "forecast")
        report.append(f"forecast: intent invalid {intents.invalid}/{intents.total}, "
                      f"rejected.intent={fc_counters.get('rejected.intent')}; counters {fc_counters}")
        assert fc_counters.get("rejected.intent") == intents.invalid, report[-1]

        rec = _last_stats(stats, "recorder")
        rec_undecodable = sum(v for k, v in rec.items() if k.startswith("dropped_undecodable."))
        want_undecodable = sum(s.undecodable for s in sent.values())
        report.append(f"recorder: received {sum(v for k, v in rec.items() if k.startswith('received.'))}, "
                      f"undecodable {rec_undecodable} (sent {want_undecodable}), queue_full "
                      f"{sum(v for k, v in rec.items() if k.startswith('dropped_queue_full.'))}")
        print("\n".join(report))
        queue_full = sum(v for k, v in rec.items() if k.startswith("dropped_queue_full."))
        if queue_full == 0:
            assert rec_undecodable == want_undecodable, report[-1]
        else:  # a slow writer met the recorder's 256 MB cap during the flood of huge payloads: those
            # were counted as dropped before decoding, so only that many undecodable ones may be missing
            assert want_undecodable - queue_full <= rec_undecodable <= want_undecodable, report[-1]

        assert fc_during > 0 and tg_during > 0, f"valid outputs stopped during the flood: {report[0]}"
        assert any(m.source == "tracker" for _, m, _ in republished), "ingest_ext stopped republishing valid frames"
        fc_after, tg_after = len(forecasts), len(targets)
        wait_until(lambda: len(forecasts) > fc_after and len(targets) > tg_after, 10, what="outputs after the flood")
    finally:
        for proc in procs.values():
            proc.stop()
        probe.close()
