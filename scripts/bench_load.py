"""Load: a long multi-pair ``stereo-ro calibrate`` job, its wall time and peak memory per process.

Renders ``--pairs`` small image pairs of one rig (320x240, ``stereo_ro.render``), runs
``stereo-ro calibrate --jobs J`` on them in a fresh process and reads the peak resident memory
of that process (the parent: pairing, pooling, the report) and of its largest child (a pool
worker: one pair at a time) from ``resource.getrusage`` (``ru_maxrss``). Prints one row per
``(pairs, jobs)``:

    python scripts/bench_load.py --pairs 2 40 200 --jobs 1 2

"per pair" is the parent's and the workers' peak divided by the number of pairs: it falls as
the job grows when the memory is bounded (a worker's peak is one pair's, whatever the count).
tests/test_hardening.py runs :func:`measure` on 2 and 40 pairs.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from stereo_ro.camera import Camera  # noqa: E402
from stereo_ro.io import write_intrinsics  # noqa: E402
from stereo_ro.render import box_room, look_at, render_views, rig_poses  # noqa: E402

CAMERA = Camera(np.array([[260.0, 0, 159.5], [0, 260.0, 119.5], [0, 0, 1]]), [-0.05, 0.01, 0, 0, 0], (320, 240))
RIG_R = cv2.Rodrigues(np.array([0.0, -0.05, 0.01]))[0]
RIG_T = np.array([-0.4, 0.0, 0.05])
RIG_YAML = ("version: 1\nrig: {calibration: intrinsics.yml}\nimages: {left: left, right: right}\n"
            "features: {max_features: 1500}\n")

# Runs the command line in the measured process and reports its peak memory and its children's.
_CHILD = """
import json, resource, sys
from stereo_ro.cli import main
code = 0
try:
    main(sys.argv[1:], standalone_mode=False)
except SystemExit as exc:
    code = exc.code or 0
self, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"code": code, "self_kib": self.ru_maxrss, "children_kib": kids.ru_maxrss}))
"""


def make_rig(folder, n, seed=3):
    """``n`` rendered 320x240 pairs of one rig: left/, right/, intrinsics.yml, rig.yaml."""
    d = Path(folder)
    (d / "left").mkdir(parents=True, exist_ok=True)
    (d / "right").mkdir(exist_ok=True)
    rng = np.random.default_rng(seed)
    poses = [look_at(rng.uniform(-0.8, 0.8, 3) * [1, 0.3, 0.5], (rng.uniform(-0.6, 0.6), rng.uniform(-0.2, 0.3), 5.0))
             for _ in range(n)]
    planes = box_room(seed)
    for k in range(n):  # one placement at a time: the renderer's memory does not grow with n
        scene = render_views(planes, [CAMERA, CAMERA], rig_poses(poses[k:k + 1], RIG_R, RIG_T), seed=seed + k)
        cv2.imwrite(str(d / "left" / f"p{k:03d}.png"), scene.views[0].image)
        cv2.imwrite(str(d / "right" / f"p{k:03d}.png"), scene.views[1].image)
    write_intrinsics(d / "intrinsics.yml", CAMERA, CAMERA)
    (d / "rig.yaml").write_text(RIG_YAML)
    return d


def measure(folder, *, pairs, jobs):
    """Render ``pairs`` pairs into ``folder`` and calibrate them with ``jobs`` workers in a new process.

    Returns
    -------
    dict
        ``pairs``, ``jobs``, ``wall_s``, ``parent_peak_mib``, ``children_peak_mib`` (the largest
        child, 0 with one job), ``status`` and ``pairs_ok`` of the pooled result.
    """
    d = make_rig(Path(folder), pairs)
    out = d / "out"
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _CHILD, "calibrate", str(d / "rig.yaml"), "--out", str(out),
                           "--jobs", str(jobs), "-q"], capture_output=True, text=True, cwd=str(ROOT))
    wall = time.perf_counter() - t0
    if done.returncode != 0 or not done.stdout.strip():
        raise RuntimeError(f"calibrate failed ({done.returncode}): {done.stderr[-2000:]}")
    usage = json.loads(done.stdout.strip().splitlines()[-1])
    record = json.loads((out / "result.json").read_text()) if (out / "result.json").is_file() else {}
    statuses = [p["status"] for p in record.get("pairs", [])]
    return {"pairs": pairs, "jobs": jobs, "wall_s": wall, "code": usage["code"],
            "parent_peak_mib": usage["self_kib"] / 1024.0, "children_peak_mib": usage["children_kib"] / 1024.0,
            "status": record.get("status"), "pairs_ok": statuses.count("ok"),
            "pairs_solved": sum(s != "input_error" for s in statuses),
            "statuses": {s: statuses.count(s) for s in sorted(set(statuses))}}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, nargs="+", default=[2, 40])
    parser.add_argument("--jobs", type=int, nargs="+", default=[2])
    parser.add_argument("--keep", type=Path, default=None, help="Keep the rendered pairs and results here.")
    args = parser.parse_args(argv)
    base = Path(tempfile.mkdtemp(prefix="bench_load_")) if args.keep is None else args.keep
    print(f"{'pairs':>6} {'jobs':>4} {'wall s':>8} {'parent MiB':>11} {'worker MiB':>11} "
          f"{'parent/pair':>12} {'worker/pair':>12}  status")
    try:
        for n in args.pairs:
            for j in args.jobs:
                r = measure(base / f"p{n}_j{j}", pairs=n, jobs=j)
                print(f"{n:6d} {j:4d} {r['wall_s']:8.1f} {r['parent_peak_mib']:11.1f} {r['children_peak_mib']:11.1f} "
                      f"{r['parent_peak_mib'] / n:12.2f} {r['children_peak_mib'] / n:12.2f}  "
                      f"{r['status']} ({r['pairs_ok']}/{n} pairs ok)", flush=True)
    finally:
        if args.keep is None:
            shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
