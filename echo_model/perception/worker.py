"""Run capture + MediaPipe in another interpreter and stream detections back as JSON lines.

Why a process: mediapipe 0.10.21 needs numpy < 2 and protobuf < 5, the core environment has
numpy 2 and protobuf 7 (the wire gencode requires it). So the camera environment runs only
this module (``python -m echo_model.perception.worker CONFIG_JSON``) and the core process maps
landmarks and publishes. Capture times are stamped in the worker with the same host clock.

Wire: one JSON object per line on the worker's original stdout — ``{"frame": {...}}`` per
capture, ``{"error": "..."}`` on failure, ``{"end": n}`` at the end. MediaPipe's own chatter
goes to stderr (stdout's file descriptor is moved there before mediapipe loads).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import subprocess
import sys
import threading
from collections import deque
from pathlib import Path
from typing import Iterator

import numpy as np

log = logging.getLogger("echo_model.perception.worker")

REPO_ROOT = Path(__file__).resolve().parents[2]


def _frame_to_json(frame) -> dict:
    dets = {}
    for pid, det in frame.detections.items():
        dets[pid] = None if det is None else {
            "world": np.round(det.world, 5).ravel().tolist(),
            "visibility": np.round(det.visibility, 4).tolist(),
            "image": np.round(det.image, 5).ravel().tolist(),
        }
    return {
        "capture_time_ns": frame.capture_time_ns, "index": frame.index, "media_time_s": frame.media_time_s,
        "estimate_ms": frame.estimate_ms, "skew_ms": frame.skew_ms, "info": frame.info, "detections": dets,
    }


def _frame_from_json(obj: dict):
    from echo_model.perception.capture import RawFrame
    from echo_model.perception.estimator import Detection

    dets = {}
    for pid, d in obj["detections"].items():
        dets[pid] = None if d is None else Detection(
            world=np.asarray(d["world"], dtype=np.float32).reshape(33, 3),
            visibility=np.asarray(d["visibility"], dtype=np.float32),
            image=np.asarray(d["image"], dtype=np.float32).reshape(33, 2),
        )
    return RawFrame(
        capture_time_ns=int(obj["capture_time_ns"]), index=int(obj["index"]), media_time_s=float(obj["media_time_s"]),
        estimate_ms=float(obj["estimate_ms"]), detections=dets, skew_ms=float(obj["skew_ms"]), info=obj.get("info", {}),
    )


def worker_frames(cfg, python: str) -> Iterator:
    """RawFrames from a worker running under `python` (an interpreter that has mediapipe)."""
    from echo_model.perception.capture import CameraError
    from echo_model.perception.estimator import MediaPipeUnavailable

    if not Path(python).exists():
        raise MediaPipeUnavailable(f"camera python {python!r} does not exist (see docs/perception.md)")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH", "")) if p)
    cmd = [python, "-m", "echo_model.perception.worker", json.dumps(dataclasses.asdict(cfg))]
    log.info("starting camera worker under %s", python)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=str(REPO_ROOT), text=True)
    tail: deque[str] = deque(maxlen=40)

    def drain() -> None:  # an unread stderr pipe would fill and stall the worker
        assert proc.stderr is not None
        for err_line in proc.stderr:
            tail.append(err_line)
            log.debug("worker: %s", err_line.rstrip())

    drainer = threading.Thread(target=drain, name="camera-worker-stderr", daemon=True)
    drainer.start()
    ended = False
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            obj = json.loads(line)
            if "frame" in obj:
                yield _frame_from_json(obj["frame"])
            elif "error" in obj:
                kind = obj.get("kind", "")
                exc = MediaPipeUnavailable if kind == "MediaPipeUnavailable" else CameraError
                raise exc(f"camera worker: {obj['error']}")
            elif "end" in obj:
                ended = True
                break
        if not ended:
            rc = proc.wait(timeout=10)
            drainer.join(timeout=2)
            raise CameraError(
                f"camera worker under {python} exited with {rc} before the end of the stream: {''.join(tail)[-2000:]}"
            )
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        drainer.join(timeout=2)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # Keep the data channel clean: whatever mediapipe/absl prints to fd 1 goes to stderr.
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(levelname)s [%(name)s] %(message)s")

    from echo_model.perception.capture import CaptureConfig, capture_frames

    def send(obj: dict) -> None:
        out.write(json.dumps(obj) + "\n")
        out.flush()

    try:
        cfg = CaptureConfig(**json.loads(argv[0]))
        n = 0
        for frame in capture_frames(cfg):
            send({"frame": _frame_to_json(frame)})
            n += 1
        send({"end": n})
        return 0
    except BrokenPipeError:
        return 0
    except Exception as exc:  # reported to the parent, which raises it with the message
        send({"error": str(exc), "kind": type(exc).__name__})
        return 2


if __name__ == "__main__":
    sys.exit(main())
