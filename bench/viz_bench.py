"""Cost of looking at results, against baselines measured in the same run. One thread.

Rows:
- render: ms per output frame of ``echo_model.viz.render`` (decode + draw + H.264) vs the
  encoder alone on frames already drawn (same size, same writer); and vs real time (33.3 ms).
- draw: ``Renderer.draw`` per frame (skeletons, forecasts, robot FK, text) vs filling the canvas.
- export-foxglove: the whole export vs a plain MCAP copy of the same messages (scan + write).
- camera: capture → skeletons latency per frame of ``CameraPoseSource`` (worker or in-process)
  vs the MediaPipe time inside it (``estimate_ms``); only where MediaPipe is reachable.

    python bench/viz_bench.py [--seconds 4] [--repeat 3] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the recording builder the render tests use

log = logging.getLogger("bench.viz")


def best_of(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _copy_mcap(src: Path, dst: Path) -> int:
    from mcap.writer import Writer

    from echo_model.recording_io import RecordingContents, scan

    contents = RecordingContents()
    n = 0
    with open(dst, "wb") as fh:
        w = Writer(fh)
        w.start()
        ids: dict[str, int] = {}
        sids: dict[str, int] = {}
        for rec in scan(src, contents):
            if rec.topic not in ids:
                ch = next(c for c in contents.channels.values() if c.topic == rec.topic)
                sch = contents.schemas[ch.schema_id]
                if sch.name not in sids:
                    sids[sch.name] = w.register_schema(sch.name, sch.encoding, sch.data)
                ids[rec.topic] = w.register_channel(rec.topic, rec.message_encoding, sids[sch.name])
            w.add_message(ids[rec.topic], rec.log_time_ns, rec.data, rec.publish_time_ns, rec.sequence)
            n += 1
        w.finish()
    return n


def camera_rows(tmp: Path, frames: int) -> list[dict]:
    import cv2

    from echo_model.perception.camera import CameraPoseSource, resolve_python
    from echo_model.perception.estimator import MediaPipeUnavailable

    try:
        python = resolve_python(None)
    except MediaPipeUnavailable as exc:
        log.warning("camera rows skipped: %s", exc)
        return []
    try:
        from skimage import data
    except ImportError:
        log.warning("camera rows skipped: scikit-image (photographs of people) not installed")
        return []
    both = np.concatenate([data.astronaut()[:, :, ::-1], cv2.cvtColor(data.camera(), cv2.COLOR_GRAY2BGR)], axis=1)
    path = tmp / "people.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (both.shape[1], both.shape[0]))
    for i in range(frames):
        w.write(np.roll(both, 2 * i, axis=0))
    w.release()
    src = CameraPoseSource(f"camera:{path}?split=halves&realtime=0")
    lat, est = [], []
    for k, _ in enumerate(src):
        if k >= 3:  # the first frames include MediaPipe's graph start-up
            lat.append(src.last.latency_ms)
            est.append(src.last.estimate_ms)
    where = f"worker {python}" if python else "in-process"
    return [{
        "row": f"camera 2 people, 1024x512 halves ({where})", "ours_ms": float(np.median(lat)),
        "baseline": "MediaPipe inside it (median)", "baseline_ms": float(np.median(est)),
        "note": f"p99 latency {np.percentile(lat, 99):.1f} ms over {len(lat)} frames",
    }]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=4.0, help="length of the synthetic recording")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--camera-frames", type=int, default=40)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)

    import torch

    torch.set_num_threads(1)
    from viz_recording_util import write_demo_recording

    from echo_model.viz.render import Renderer, RenderOptions, render
    from echo_model.viz.timeline import load_timeline
    from echo_model.viz.video import VideoWriter
    from echo_model.viz.foxglove import export_foxglove

    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        rec = tmp / "demo.mcap"
        write_demo_recording(rec, seconds=args.seconds)
        opts = RenderOptions(width=960, height=540)
        r = Renderer(load_timeline(rec), opts)  # loads the robot once (URDF parse not timed below)
        times = r.frame_times(30.0)
        n = len(times)
        drawn = [r.draw(int(t), i, n) for i, t in enumerate(times)]

        def encode_only() -> None:
            with VideoWriter(tmp / "enc.mp4", 30.0, (960, 540)) as w:
                for f in drawn:
                    w.write(f)

        full = best_of(lambda: render(rec, tmp / "out.mp4", opts), args.repeat)
        enc = best_of(encode_only, args.repeat)
        rows.append({"row": f"render mp4 960x540 ({n} frames, robot incl.)", "ours_ms": 1e3 * full / n,
                     "baseline": "H.264 encode only", "baseline_ms": 1e3 * enc / n,
                     "note": f"{(1e3 / 30.0) / (1e3 * full / n):.1f}x faster than real time (incl. robot URDF load)"})
        draw_s = best_of(lambda: [r.draw(int(t), i, n) for i, t in enumerate(times)], args.repeat)

        def fill() -> None:
            for _ in range(n):
                img = np.empty((540, 960, 3), np.uint8)
                img[:] = (250, 248, 245)

        fill_s = best_of(fill, args.repeat)
        rows.append({"row": "draw one frame", "ours_ms": 1e3 * draw_s / n, "baseline": "canvas fill",
                     "baseline_ms": 1e3 * fill_s / n, "note": ""})
        exp = best_of(lambda: export_foxglove(rec, tmp / "fox.mcap"), args.repeat)
        msgs = _copy_mcap(rec, tmp / "copy.mcap")
        cp = best_of(lambda: _copy_mcap(rec, tmp / "copy.mcap"), args.repeat)
        rows.append({"row": f"export-foxglove ({msgs} messages)", "ours_ms": 1e3 * exp, "baseline": "plain MCAP copy",
                     "baseline_ms": 1e3 * cp, "note": "incl. robot URDF load"})
        rows += camera_rows(tmp, args.camera_frames)

    print(f"{'row':<52} {'ours ms':>10} {'baseline':<30} {'base ms':>9} {'ratio':>7}  note")
    for row in rows:
        ratio = row["ours_ms"] / row["baseline_ms"] if row["baseline_ms"] > 0 else float("nan")
        row["ratio"] = ratio
        print(f"{row['row']:<52} {row['ours_ms']:>10.2f} {row['baseline']:<30} {row['baseline_ms']:>9.2f} {ratio:>7.2f}  {row['note']}")
    if args.json:
        args.json.write_text(json.dumps({"machine": platform.platform(), "python": platform.python_version(),
                                         "threads": 1, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
