"""Large images: peak memory and time of ``stereo-ro pair`` on a 50 Mpx pair, and its pose against
the same scene at a smaller scale.

A rendered box room (:mod:`stereo_ro.render`) is seen by one rig at two scales: ``--width`` (8660 x
5773 = 50 Mpx by default) and a quarter of it (2165 x 1443, 3.1 Mpx). Both scales have the same
field of view (f scaled with the width), distortion and pose. The large images are rendered in
tiles (a tile is the same camera with its principal point shifted, so the tiles join exactly)
and cached in ``--cache``. Each run is a separate ``stereo-ro pair`` process (with its report,
whose rectified preview maps the full-size images); its peak memory is the child's
``ru_maxrss`` (``os.wait4``), its time the wall clock. The table prints the median over
``--repeats``, the errors against the truth, the predicted sigmas, OpenCV's difference on the same
matches (from result.json), and the difference of the large pose from the small one in units of
their combined predicted sigma.

    .venv/bin/python scripts/bench_large.py                    # 50 Mpx, one repeat
    .venv/bin/python scripts/bench_large.py --width 6000 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from stereo_ro.camera import Camera
from stereo_ro.geometry import direction_angle, rotation_angle
from stereo_ro.io import write_intrinsics
from stereo_ro.render import box_room, look_at, render_views, rig_poses

RIG_R = cv2.Rodrigues(np.array([0.0, -0.06, 0.01]))[0]
RIG_T = np.array([-0.45, 0.01, 0.04])  # metres; X_right = R X_left + t
DIST = [-0.08, 0.02, 0.0, 0.0, 0.0]
TILE_PIXELS = 2_000_000


def camera(width):
    """The rig's camera at ``width`` pixels (3:2), f = 0.81 width (a 63 degree horizontal view)."""
    height = int(round(width * 2 / 3))
    f = 0.81 * width
    return Camera(np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]]), DIST, (width, height))


def render_tiled(planes, cam, pose, seed):
    """The view of ``cam`` at ``pose``, rendered in horizontal bands of about TILE_PIXELS."""
    w, h = cam.size
    rows = max(1, TILE_PIXELS // w)
    image = np.empty((h, w), np.uint8)
    for y0 in range(0, h, rows):
        hh = min(rows, h - y0)
        K = cam.K.copy()
        K[1, 2] -= y0
        band = Camera(K, cam.dist, (w, hh))
        view = render_views(planes, [band], [pose], seed=seed * 1000 + y0).views[0]
        image[y0:y0 + hh] = view.image
    return image


def make_pair(folder, width, seed=5):
    """``left.png``, ``right.png``, ``intrinsics.yml`` of the scene at ``width`` (cached)."""
    folder = Path(folder) / f"w{width}"
    done = folder / "intrinsics.yml"
    if done.is_file():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    cam = camera(width)
    planes = box_room(seed)
    left_pose = look_at([0.1, -0.1, 0.0], [0.3, 0.2, 5.0])
    poses = rig_poses([left_pose], RIG_R, RIG_T)
    for name, pose in zip(("left", "right"), poses):
        t0 = time.perf_counter()
        img = render_tiled(planes, cam, pose, seed)
        cv2.imwrite(str(folder / f"{name}.png"), img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        print(f"  rendered {name} {width}x{img.shape[0]} in {time.perf_counter() - t0:.1f} s", flush=True)
    write_intrinsics(done, cam, cam)
    return folder


def run_pair(folder, out):
    """One ``stereo-ro pair`` process: (wall s, peak RSS MiB, result.json)."""
    exe = Path(sys.executable).with_name("stereo-ro")
    cmd = [str(exe), "pair", str(folder / "left.png"), str(folder / "right.png"), "--intrinsics",
           str(folder / "intrinsics.yml"), "--out", str(out), "--overwrite", "-q"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    stderr = proc.stderr.read().decode()
    proc.stderr.close()
    code = os.waitstatus_to_exitcode(status)
    record = json.loads((Path(out) / "result.json").read_text()) if (Path(out) / "result.json").is_file() else None
    if record is None:
        raise SystemExit(f"stereo-ro pair failed (exit {code}): {stderr.strip()}")
    return wall, usage.ru_maxrss / 1024.0, record


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=8660, help="width of the large images (8660: 50 Mpx)")
    ap.add_argument("--small", type=int, default=4, help="the smaller scale is width / SMALL")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--cache", default="/tmp/stereo_ro_bench_large")
    args = ap.parse_args(argv)
    cache = Path(args.cache)
    rows = {}
    for width in (args.width // args.small, args.width):
        folder = make_pair(cache, width)
        runs = [run_pair(folder, cache / f"run_w{width}") for _ in range(args.repeats)]
        rows[width] = (float(np.median([r[0] for r in runs])), float(np.median([r[1] for r in runs])), runs[-1][2])
    print(f"\nstereo-ro pair, median of {args.repeats}; truth: rotation {np.rad2deg(rotation_angle(RIG_R, np.eye(3))):.3f} "
          "deg; errors in deg")
    head = ("size", "Mpx", "wall_s", "peak_MiB", "status", "detect_scale", "inliers", "rot_err", "rot_sigma",
            "base_err", "base_sigma", "opencv_rot", "opencv_base")
    print(" | ".join(head))
    for width, (wall, rss, rec) in rows.items():
        R, t = np.asarray(rec["R"], float), np.asarray(rec["t"], float)
        cv = rec.get("opencv") or {}
        scale = rec.get("features", {}).get("detection_scale", [1.0, 1.0])[0]
        w, h = camera(width).size
        print(" | ".join(str(v) for v in (
            f"{w}x{h}", f"{w * h / 1e6:.1f}", f"{wall:.1f}", f"{rss:.0f}", rec["status"], f"{scale:.3f}",
            rec["inliers"], f"{np.rad2deg(rotation_angle(R, RIG_R)):.4f}", f"{rec['rotation_sigma_deg']:.4f}",
            f"{np.rad2deg(direction_angle(t, RIG_T / np.linalg.norm(RIG_T))):.4f}", f"{rec['baseline_sigma_deg']:.4f}",
            f"{cv.get('rotation_angle_deg', float('nan')):.4f}", f"{cv.get('baseline_angle_deg', float('nan')):.4f}")))
    (w1, (_, _, small)), (w2, (_, _, large)) = rows.items()
    dr = np.rad2deg(rotation_angle(np.asarray(large["R"], float), np.asarray(small["R"], float)))
    db = np.rad2deg(direction_angle(np.asarray(large["t"], float), np.asarray(small["t"], float)))
    sr = np.hypot(large["rotation_sigma_deg"], small["rotation_sigma_deg"])
    sb = np.hypot(large["baseline_sigma_deg"], small["baseline_sigma_deg"])
    print(f"\nlarge vs small: rotation {dr:.4f} deg = {dr / sr:.2f} combined sigmas, baseline {db:.4f} deg = "
          f"{db / sb:.2f} combined sigmas")


if __name__ == "__main__":
    main()
