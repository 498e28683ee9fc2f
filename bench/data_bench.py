"""Cost of the data sources, against baselines measured in the same run.

Rows: SBU full load (parse + tilt + layout map + floor) vs the raw-parse floor
(`np.loadtxt` of every skeleton_pos.txt, no geometry); resample + windows of SBU at 30 fps
(0.5 s + 1.5 s, partial, min_future 5) vs a plain slicing loop over clips already at 30 fps
(20-frame slices, no padding or masks); synthetic generation of N 4 s clips vs its kinematic
floor (the 4 FK passes of 120 frames a clip needs, without planning, gait and IK). One thread.

    python bench/data_bench.py [--n 200] [--repeat 3] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import time
from pathlib import Path
from typing import Callable

import numpy as np

log = logging.getLogger("bench.data")


def best_of(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=200, help="synthetic clips")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)

    import torch

    torch.set_num_threads(1)
    from echo_model.data import sbu, synthetic
    from echo_model.data.windows import make_windows

    rows = []
    sbu_dir = sbu.default_dir()
    if sbu_dir.is_dir():
        files = sorted(sbu_dir.glob("*/*/*/skeleton_pos.txt"))
        raw = best_of(lambda: [np.loadtxt(f, delimiter=",", ndmin=2) for f in files], args.repeat)
        ours = best_of(lambda: sbu.load_sbu(sbu_dir), args.repeat)
        rows.append(("sbu load (229 clips)", ours, "np.loadtxt only", raw))
        seqs = sbu.load_sbu(sbu_dir)
        from echo_model.data.resample import resample

        seqs30 = [resample(s, 30) for s in seqs]

        def naive() -> None:
            out = []
            for s in seqs30:
                for st in range(0, s.num_frames - 20 + 1):
                    out.append(s.joints[:, st:st + 20])
            np.stack(out)

        win = best_of(lambda: make_windows(seqs, 15, 45, fps=30, allow_partial=True, min_future=5), args.repeat)
        rows.append(("sbu resample+windows 15+45 @30", win, "slice loop, clips at 30 fps", best_of(naive, args.repeat)))
    else:
        log.warning("SBU not found at %s: skipping SBU rows", sbu_dir)

    gen = best_of(lambda: synthetic.generate(args.n, seed=0), args.repeat)
    body = synthetic.Body.make()
    T = 120
    local = np.broadcast_to(np.eye(3), (T, 22, 3, 3)).copy()
    root = np.zeros((T, 3))
    fk = best_of(lambda: [synthetic.forward_kinematics(body.offsets, local, root) for _ in range(4 * args.n)], args.repeat)
    rows.append((f"synthetic generate n={args.n} (4 s)", gen, "4 FK passes/clip only", fk))

    print(f"{'case':38s} {'time s':>9s} {'baseline':30s} {'base s':>9s} {'ratio':>7s}")
    for name, t, bname, bt in rows:
        print(f"{name:38s} {t:9.3f} {bname:30s} {bt:9.3f} {t / bt:7.2f}")
    if args.json:
        args.json.write_text(json.dumps({
            "machine": platform.platform(), "threads": 1, "repeat": args.repeat,
            "rows": [{"case": n, "seconds": t, "baseline": b, "baseline_seconds": bt, "ratio": t / bt} for n, t, b, bt in rows],
        }, indent=2))


if __name__ == "__main__":
    main()
