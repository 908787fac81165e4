"""Benchmark: relative orientation with wide cameras (ds, eucm, omni) against OpenCV and PoseLib.

Everything is synthetic and seeded; the markdown table goes to stdout, progress to stderr.

Protocol
--------
Camera pairs: Basalt's TUM VI calibrations in the ds and the eucm model (512 x 512, 195 deg
lenses; VladyslavUsenko/basalt data/tumvi_512_{ds,eucm}_calib.json) and a Mei pair (xi 1.35-1.4,
640 x 480). Pose: an 8 deg rotation, the baseline mostly along x. Points 3-20 baselines away in
every direction both cameras see (beyond 90 deg off axis included), n = 300 matches per trial,
Gaussian pixel noise sigma = 0.5 px, a fraction 0 or 30 % of outliers (the right pixel of a
random subset replaced by a uniform pixel of the right image's valid region). 10 trials per
setting; trial seeds from (model, outlier %, trial).

Methods, on the same pixels in the same run, single-threaded:

* ``stereo_ro``: ``stereo_ro.camera.estimate_from_pixels`` (rays and ray Jacobians of the
  models; every valid pixel, rays past 90 deg included).
* ``USAC_MAGSAC``: ``stereo_ro.opencv_ref.opencv_relative_pose`` (threshold 1 px), i.e. what a
  user of OpenCV does with these cameras: our model undistorts each pixel to ``x / z``, which
  exists only for rays in front of the camera (the rest is dropped).
* ``PoseLib``: ``poselib.estimate_relative_pose`` on the same ``x / z`` points with identity
  PINHOLE cameras, ``max_epipolar_error`` the same 1 px in normalised units
  (:func:`stereo_ro.opencv_ref.normalized_threshold`). PoseLib 2.0 has no ds, eucm or Mei model.

Metrics: median rotation and baseline-direction errors (deg; no pose counts as infinite),
median share of the matches the method could use, median time per pair (ms; stereo_ro's
includes the rays and Jacobians of both images, OpenCV's and PoseLib's the undistortion).

Usage
-----
    python scripts/bench_wide.py            # 10 trials per setting, about a minute
    python scripts/bench_wide.py --trials 3
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import zlib  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from stereo_ro.camera import Camera, estimate_from_pixels  # noqa: E402
from stereo_ro.geometry import direction_angle, rotation_angle  # noqa: E402
from stereo_ro.opencv_ref import normalized_threshold, opencv_relative_pose  # noqa: E402

try:
    import poselib
except ImportError:  # the [bench] extra
    poselib = None

PAIRS = {
    "ds": (Camera([[158.28600034966977, 0, 254.96116578191653], [0, 158.2743455478755, 256.8894394501779],
                   [0, 0, 1]], [-0.17213086034353243, 0.5931177593944744], (512, 512), "ds"),
           Camera([[157.91830144176309, 0, 252.56547609702953], [0, 157.8901286125632, 255.02489416194656],
                   [0, 0, 1]], [-0.17114780716007858, 0.5925543396658507], (512, 512), "ds")),
    "eucm": (Camera([[191.14799836282189, 0, 254.9585771534443], [0, 191.13150963902818, 256.88154645599448],
                     [0, 0, 1]], [0.6291060881178562, 1.0418067381860868], (512, 512), "eucm"),
             Camera([[190.47905769226575, 0, 252.55882115024333], [0, 190.44567561523216, 255.02104780344699],
                     [0, 0, 1]], [0.6281040684983363, 1.041250259119081], (512, 512), "eucm")),
    "omni": (Camera([[300.0, 0, 320.0], [0, 301.0, 240.0], [0, 0, 1]], [1.4, -0.05, 0.01, 0.0004, -0.0003],
                    (640, 480), "omni"),
             Camera([[305.0, 0, 318.0], [0, 304.0, 243.0], [0, 0, 1]], [1.35, -0.04, 0.008, -0.0002, 0.0003],
                    (640, 480), "omni")),
}
SIGMA_PX = 0.5
N = 300
R_TRUE = cv2.Rodrigues(np.array([0.02, 0.14, -0.03]))[0]
T_TRUE = np.array([-1.0, 0.04, 0.06]) / np.linalg.norm([-1.0, 0.04, 0.06])


def trial_seed(model, outliers, trial):
    return zlib.crc32(f"{model}/{outliers}/{trial}".encode()) % 2**31


def make_trial(cams, outlier_fraction, seed):
    cam_l, cam_r = cams
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((30 * N, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    X = d * rng.uniform(3.0, 20.0, (len(d), 1))
    pl, vl = cam_l.rays_to_pixels(X, return_valid=True)
    pr, vr = cam_r.rays_to_pixels(X @ R_TRUE.T + T_TRUE, return_valid=True)
    ok = vl & vr
    ok[ok] = cam_l.in_image(pl[ok]) & cam_r.in_image(pr[ok])
    idx = np.flatnonzero(ok)[:N]
    pl = pl[idx] + SIGMA_PX * rng.standard_normal((len(idx), 2))
    pr = pr[idx] + SIGMA_PX * rng.standard_normal((len(idx), 2))
    k = int(round(outlier_fraction * len(idx)))
    bad = rng.choice(len(idx), k, replace=False)
    for i in bad:  # a uniform pixel of the right image with a ray
        while True:
            p = rng.uniform(-0.5, np.array(cam_r.size) - 0.5, 2)
            if cam_r.pixels_to_rays(p[None], return_valid=True)[2][0]:
                pr[i] = p
                break
    keep = cam_l.in_image(pl) & cam_r.in_image(pr)
    return pl[keep], pr[keep]


def errors(R, t):
    if R is None or t is None or not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
        return np.inf, np.inf
    return (float(np.rad2deg(rotation_angle(np.asarray(R), R_TRUE))),
            float(np.rad2deg(direction_angle(np.asarray(t), T_TRUE))))


def run_poselib(pl, pr, cam_l, cam_r, seed):
    xl, vl = cam_l.undistort(pl)
    xr, vr = cam_r.undistort(pr)
    v = vl & vr
    if v.sum() < 5:
        return None, None, float(v.mean())
    thr = normalized_threshold(1.0, cam_l, cam_r)
    cam = {"model": "PINHOLE", "width": 2, "height": 2, "params": [1.0, 1.0, 0.0, 0.0]}
    pose, _ = poselib.estimate_relative_pose(xl[v], xr[v], cam, cam, {"max_epipolar_error": thr, "seed": seed}, {})
    return np.asarray(pose.R), np.asarray(pose.t), float(v.mean())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--models", nargs="+", default=list(PAIRS))
    ap.add_argument("--outliers", nargs="+", type=float, default=[0.0, 30.0])
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    warm = make_trial(PAIRS["ds"], 0.0, 0)  # numba compiles the estimator's kernels once
    estimate_from_pixels(*warm, *PAIRS["ds"], rng=0)
    methods = ["stereo_ro", "USAC_MAGSAC"] + (["PoseLib"] if poselib is not None else [])
    print("| model | outliers | method | rotation err (deg) | baseline err (deg) | matches used | time (ms) |")
    print("|---|---|---|---|---|---|---|")
    for model in args.models:
        cams = PAIRS[model]
        for frac in args.outliers:
            rows = {m: [] for m in methods}
            for trial in range(args.trials):
                seed = trial_seed(model, frac, trial)
                pl, pr = make_trial(cams, frac / 100.0, seed)
                t0 = time.perf_counter()
                out = estimate_from_pixels(pl, pr, *cams, rng=seed)
                dt = time.perf_counter() - t0
                used = 1.0 - out.diagnostics["invalid_points"] / len(pl)
                rows["stereo_ro"].append((*errors(out.R, out.t), used, dt))
                cv2.setRNGSeed(seed)
                t0 = time.perf_counter()
                ocv = opencv_relative_pose(pl, pr, *cams, method="USAC_MAGSAC", threshold_px=1.0)
                dt = time.perf_counter() - t0
                rows["USAC_MAGSAC"].append((*errors(ocv.R, ocv.t), ocv.info.get("valid_points", 0) / len(pl), dt))
                if poselib is not None:
                    t0 = time.perf_counter()
                    R, t, used = run_poselib(pl, pr, *cams, seed)
                    rows["PoseLib"].append((*errors(R, t), used, time.perf_counter() - t0))
                print(f"{model} {frac:g}% trial {trial}", file=sys.stderr)
            for m in methods:
                a = np.array(rows[m])
                print(f"| {model} | {frac:g} % | {m} | {np.median(a[:, 0]):.3f} | {np.median(a[:, 1]):.3f} | "
                      f"{100 * np.median(a[:, 2]):.0f} % | {1e3 * np.median(a[:, 3]):.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
