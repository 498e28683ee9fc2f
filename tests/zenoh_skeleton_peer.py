"""One side of the two-process SkeletonFrame exchange test (tests/test_two_process_exchange.py).

Run as its own OS process so the test crosses a real process boundary and a real TCP link:

  sub: listen on tcp/127.0.0.1:<port>, subscribe to echo/<ns>/**, declare the liveliness
       token echo/<ns>/health/peer-sub, print READY, receive --count samples, decode each,
       write them (key + payload, length-prefixed) to --out, then drop the token.
  pub: connect to the port, wait for the subscriber's token (it is declared after the
       subscriber, so its arrival means the subscription is known), publish the payloads of
       --frames on the keys stored with them, then wait until the token disappears (the
       subscriber has everything) before closing. No sleeps are used for synchronisation.

File format (both --frames and --out): repeated [u32 key_len][key][u32 payload_len][payload].
"""

from __future__ import annotations

import argparse
import logging
import queue
import struct
import sys
from pathlib import Path

import zenoh

from protocol import keys
from protocol.codec import decode, decode_key, encode
from protocol.messages import SkeletonFrame

log = logging.getLogger("tests.zenoh_skeleton_peer")
TOKEN_SERVICE = "peer-sub"
WAIT_S = 30.0


def write_records(path: Path, records: list[tuple[str, bytes]]) -> None:
    with open(path, "wb") as f:
        for key, payload in records:
            raw_key = key.encode()
            f.write(struct.pack("<I", len(raw_key)) + raw_key + struct.pack("<I", len(payload)) + payload)


def read_records(path: Path) -> list[tuple[str, bytes]]:
    data, out, pos = Path(path).read_bytes(), [], 0
    while pos < len(data):
        (n,) = struct.unpack_from("<I", data, pos)
        key = data[pos + 4:pos + 4 + n].decode()
        pos += 4 + n
        (m,) = struct.unpack_from("<I", data, pos)
        out.append((key, data[pos + 4:pos + 4 + m]))
        pos += 4 + m
    return out


def config(listen: list[str], connect: list[str]) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("listen/endpoints", str(listen).replace("'", '"'))
    cfg.insert_json5("connect/endpoints", str(connect).replace("'", '"'))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("timestamping/enabled", "true")
    return cfg


def run_sub(port: int, ns: str, count: int, out: Path) -> int:
    samples: queue.Queue[tuple[str, bytes]] = queue.Queue()
    with zenoh.open(config([f"tcp/127.0.0.1:{port}"], [])) as session:
        subscriber = session.declare_subscriber(  # noqa: F841 - kept alive for the session
            keys.everything(ns), lambda s: samples.put((str(s.key_expr), s.payload.to_bytes()))
        )
        token = session.liveliness().declare_token(keys.health(ns, TOKEN_SERVICE))
        print("READY", flush=True)
        received = []
        for _ in range(count):
            try:
                key, payload = samples.get(timeout=WAIT_S)
            except queue.Empty:
                print(f"timeout after {len(received)}/{count} samples", file=sys.stderr, flush=True)
                return 2
            msg = decode_key(key, payload)  # validates in this process, too
            assert isinstance(msg, SkeletonFrame)
            received.append((key, payload))
        write_records(out, received)
        token.undeclare()
        subscriber.undeclare()
    return 0


def run_pub(port: int, ns: str, frames: Path) -> int:
    events: queue.Queue[zenoh.SampleKind] = queue.Queue()
    token_key = keys.health(ns, TOKEN_SERVICE)
    records = read_records(frames)
    with zenoh.open(config(["tcp/127.0.0.1:0"], [f"tcp/127.0.0.1:{port}"])) as session:
        watcher = session.liveliness().declare_subscriber(token_key, lambda s: events.put(s.kind), history=True)
        if not _wait_for(events, zenoh.SampleKind.PUT):
            print("subscriber token never appeared", file=sys.stderr, flush=True)
            return 2
        publishers: dict[str, zenoh.Publisher] = {}
        for key, payload in records:
            frame = decode(SkeletonFrame, payload)
            wire = encode(frame)  # re-encode: the codec, not the file, produces what travels
            assert wire == payload
            if key not in publishers:
                publishers[key] = session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
                )
            publishers[key].put(wire)
        if not _wait_for(events, zenoh.SampleKind.DELETE):
            print("subscriber token never went away", file=sys.stderr, flush=True)
            return 3
        watcher.undeclare()
    return 0


def _wait_for(events: queue.Queue, kind: zenoh.SampleKind) -> bool:
    while True:
        try:
            if events.get(timeout=WAIT_S) == kind:
                return True
        except queue.Empty:
            return False


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("mode", choices=["sub", "pub"])
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--ns", required=True)
    parser.add_argument("--count", type=int, default=0)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--frames", type=Path)
    a = parser.parse_args()
    zenoh.init_log_from_env_or("error")
    if a.mode == "sub":
        return run_sub(a.port, a.ns, a.count, a.out)
    return run_pub(a.port, a.ns, a.frames)


if __name__ == "__main__":
    sys.exit(main())
