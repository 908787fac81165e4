"""Parent memory of a streamed ``sequence`` against its length (issue 19).

A folder of N + 1 small seeded frames (64x48 px of noise: each pair's estimate fails fast with
too few matches, so the run measures the parent's bookkeeping of N pair records, not the
estimator), solved by :func:`stereo_ro.calibrate.solve_sequence` with ``SequenceOptions(embed_max=0)``
(streamed from the first pair) on the local pool in a fresh process per N. Printed per N: wall
time, pairs per second, the parent's peak resident memory (``VmHWM``) and that at the start.
Target: the peak flat in N (within 50 MiB from 10^3 to 10^5).

    python scripts/bench_stream.py --frames 1000 10000 100000 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _rss_mib(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _make_frames(folder, count, seed=0):
    import cv2

    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    for k in range(count):
        img = rng.integers(0, 256, size=(48, 64), dtype=np.uint8)
        cv2.imwrite(str(folder / f"frame_{k:07d}.png"), img)


def _camera_file(path):
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML_1_0)
    fs.write("camera_matrix", np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.write("image_width", 64)
    fs.write("image_height", 48)
    fs.release()


def _child(frames, calibration, out, jobs, queue):
    from stereo_ro.calibrate import solve_sequence
    from stereo_ro.stream import SequenceOptions

    start = _rss_mib("VmRSS")
    t0 = time.perf_counter()
    record = solve_sequence(frames, calibration, out, jobs=jobs, options=SequenceOptions(embed_max=0))
    queue.put({"seconds": time.perf_counter() - t0, "start_mib": start, "peak_mib": _rss_mib("VmHWM"),
               "pairs": record["summary"]["pairs"], "by_status": record["summary"]["by_status"],
               "streamed": bool(record.get("streamed"))})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", nargs="+", type=int, default=[1000, 10000, 100000],
                    help="pairs per run (frames - 1)")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="bench_stream_"))
    try:
        calibration = root / "camera.yml"
        _camera_file(calibration)
        rows = []
        ctx = mp.get_context("spawn")
        for n in args.frames:
            frames = root / f"frames_{n}"
            _make_frames(frames, n + 1)
            queue = ctx.Queue()
            proc = ctx.Process(target=_child, args=(str(frames), str(calibration), str(root / f"out_{n}"), args.jobs,
                                                    queue))
            proc.start()
            result = queue.get()
            proc.join()
            rows.append((n, result))
            print(f"N={n:>7}: {result['seconds']:8.1f} s ({n / result['seconds']:6.0f} pairs/s), parent peak "
                  f"{result['peak_mib']:6.1f} MiB (start {result['start_mib']:5.1f}), {result['by_status']}",
                  file=sys.stderr, flush=True)
            shutil.rmtree(frames, ignore_errors=True)
            shutil.rmtree(root / f"out_{n}", ignore_errors=True)
        print("| pairs | wall (s) | pairs/s | parent peak RSS (MiB) | at start (MiB) | streamed | statuses |")
        print("|---|---|---|---|---|---|---|")
        for n, r in rows:
            print(f"| {n} | {r['seconds']:.1f} | {n / r['seconds']:.0f} | {r['peak_mib']:.1f} | {r['start_mib']:.1f} | "
                  f"{r['streamed']} | {json.dumps(r['by_status'])} |")
        peaks = [r["peak_mib"] for _, r in rows]
        print(f"\nPeak growth from the smallest to the largest run: {peaks[-1] - peaks[0]:.1f} MiB (target <= 50).")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
