"""How well a robot followed its commands: tracking error per joint group and capture → state latency.

Each measured ``JointState`` names the command it was measured under (``command_seq``), so the
error is exact pairing, not a guess by time: |measured − commanded| per joint, summarised per
joint group (the robot config's controllers) as p50/p99/max. Latency is capture → joint state:
for each capture time a state carries, its first state's ``stamp_ns`` − ``input_capture_time_ns``.
Pure: works on decoded messages (from a recording or a live stream).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np


def tracking_report(commands: Iterable[Any], states: Iterable[Any],
                    groups: Mapping[str, Iterable[str]] | None = None) -> dict[str, Any]:
    """``{"pairs": n, "groups": {group: {p50, p99, max}}, "capture_to_state_ms": {p50, p99, max, count}}``.

    Errors are in the joints' units (rad or m); a state whose command is unknown (not in
    ``commands``, or seq 0) is left out and counted in ``unpaired``.
    """
    by_seq: dict[tuple[str, int], Any] = {}
    for c in commands:
        by_seq[(c.robot, int(c.seq))] = c
    errors: dict[str, list[float]] = {}
    unpaired = pairs = 0
    first_seen: dict[int, int] = {}
    for s in states:
        if s.input_capture_time_ns and s.input_capture_time_ns not in first_seen:
            first_seen[s.input_capture_time_ns] = s.stamp_ns
        cmd = by_seq.get((s.robot, int(s.command_seq))) if s.command_seq else None
        if cmd is None:
            unpaired += 1
            continue
        pairs += 1
        measured = dict(zip(s.joint_names, np.asarray(s.positions, dtype=np.float64)))
        commanded = dict(zip(cmd.joint_names, np.asarray(cmd.positions, dtype=np.float64)))
        for group, joints in (groups or {"all": list(commanded)}).items():
            errs = [abs(measured[j] - commanded[j]) for j in joints if j in measured and j in commanded]
            if errs:
                errors.setdefault(group, []).append(max(errs))
    out: dict[str, Any] = {"pairs": pairs, "unpaired": unpaired, "groups": {}}
    for group, values in errors.items():
        v = np.asarray(values)
        out["groups"][group] = {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
                                "max": float(v.max())}
    lat = np.array([(stamp - cap) / 1e6 for cap, stamp in first_seen.items()], dtype=np.float64)
    out["capture_to_state_ms"] = ({"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                                   "max": float(lat.max()), "count": int(lat.size)} if lat.size else None)
    return out


def recording_tracking(path: str | Path, groups: Mapping[str, Iterable[str]] | None = None) -> dict[str, Any] | None:
    """:func:`tracking_report` of a recording's commands and states; None when it holds no state."""
    from echo_model.recording_io import scan
    from protocol import keys
    from protocol.codec import MESSAGE_ENCODING, decode_key
    from protocol.errors import ProtocolError

    commands, states = [], []
    for rec in scan(path):
        if rec.message_encoding != MESSAGE_ENCODING:
            continue
        try:
            kind = keys.parse(rec.topic).kind
            if kind not in ("command", "state"):
                continue
            msg = decode_key(rec.topic, rec.data)
        except ProtocolError:
            continue
        (commands if kind == "command" else states).append(msg)
    if not states:
        return None
    return tracking_report(commands, states, groups)
