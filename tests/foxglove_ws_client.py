"""Test helper: a minimal Foxglove WebSocket protocol client on the standard library only.

Enough of RFC 6455 (handshake, masked client frames, unfragmented server frames) and of the
Foxglove WebSocket protocol (serverInfo/advertise JSON, subscribe, binary messageData) to
check what a Foxglove app would see, without adding a websocket dependency.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time


class FoxgloveWsClient:
    def __init__(self, host: str, port: int, timeout: float = 5.0, subprotocol: str = "foxglove.sdk.v1") -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        req = (f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {subprotocol}\r\n\r\n")
        self.sock.sendall(req.encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(1)
            if not chunk:
                raise ConnectionError("server closed during the handshake")
            head += chunk
        status = head.split(b"\r\n", 1)[0]
        if b" 101 " not in status:
            raise ConnectionError(f"handshake refused: {head.decode(errors='replace')}")
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self.text: list[dict] = []

    def _recv_exact(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("server closed the connection")
            buf += chunk
        return buf

    def _send(self, opcode: int, payload: bytes) -> None:
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack("!H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack("!Q", n)
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))

    def recv_frame(self) -> tuple[int, bytes]:
        b0, b1 = self._recv_exact(2)
        opcode, n = b0 & 0x0F, b1 & 0x7F
        if n == 126:
            (n,) = struct.unpack("!H", self._recv_exact(2))
        elif n == 127:
            (n,) = struct.unpack("!Q", self._recv_exact(8))
        mask = self._recv_exact(4) if b1 & 0x80 else None
        data = self._recv_exact(n)
        if mask:
            data = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
        if opcode == 9:  # ping
            self._send(10, data)
        return opcode, data

    def send_json(self, obj: dict) -> None:
        self._send(1, json.dumps(obj).encode())

    def poll(self, until, timeout: float = 10.0) -> list[tuple[int, int, bytes]]:
        """Read frames until `until(self, binary_messages)` is true; returns (sub id, log time, payload)."""
        deadline = time.monotonic() + timeout
        messages: list[tuple[int, int, bytes]] = []
        while not until(self, messages):
            if time.monotonic() > deadline:
                raise TimeoutError(f"no expected data within {timeout} s; channels {sorted(self.channels)}")
            try:
                opcode, data = self.recv_frame()
            except socket.timeout:
                continue
            if opcode == 1:
                obj = json.loads(data)
                self.text.append(obj)
                if obj.get("op") == "advertise":
                    for ch in obj["channels"]:
                        self.channels[ch["topic"]] = ch
            elif opcode == 2 and data and data[0] == 0x01:
                sub, log_time = struct.unpack("<IQ", data[1:13])
                messages.append((sub, log_time, data[13:]))
        return messages

    def subscribe(self, sub_id: int, topic: str) -> None:
        self.send_json({"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": self.channels[topic]["id"]}]})

    def close(self) -> None:
        try:
            self._send(8, b"")
        except OSError:
            pass
        self.sock.close()
