"""Benchmark on real photographs (and rendered ones): stereo_ro against OpenCV and PoseLib.

A benchmark, not a test: it asserts nothing, prints markdown tables on stdout and progress
on stderr. Seeded and single-threaded (``OMP/OPENBLAS/MKL_NUM_THREADS=1`` before NumPy is
imported, ``cv2.setNumThreads(1)``); timings are medians over ``--repeats`` runs per pair.

Data
----
* ``kitti``: every pair of ``../shared/data/kitti_forward/pairs_gt.json`` (51 pairs, frame gaps
  1, 3 and 5; one rectified camera, ``x_2 = R_21 @ x_1 + t_21``: img1 is "left", img2 "right").
* ``chessboard``: the 25 pairs of ``../shared/data/chessboard_rig``, each camera with its own
  ``K, D`` from ``reference_calibration.yml`` (the reference: ``X_right = R @ X_left + T``, itself
  uncertain by about 0.3 deg in rotation and 0.5-1 deg in the direction of T). Correspondences:
  the sub-pixel chessboard corners of ``corners.npz`` and SIFT matches, per pair and pooled
  (all pairs' correspondences together: they share one R, t). Pooled sets are solved with
  ``--repeats`` seeds; the statistics are over the seeds.
* ``object_ring``: the three pairs of ``../shared/data/object_ring_matches`` (SIFT matches only, a
  small object in a narrow field, f ~ 3300 px at 640x480; methods only, no front end or pipelines).
* ``rendered``: ``stereo_ro.render.render_scene(seed, noise_sigma=--render-noise)`` (two different
  distorted cameras of :func:`stereo_ro.render.default_cameras`), seeds 0..N-1, written as PNG.

Methods on the same matches (``stereo_ro.features.detect_and_match`` with the front end's
settings, see ``--detector --max-features --ratio --matcher``)
----------------------------------------------------------------------------------------
* ``stereo_ro``: ``stereo_ro.camera.estimate_from_pixels(pl, pr, cam_l, cam_r, rng=seed)`` (defaults).
* ``RANSAC``, ``USAC_MAGSAC``: ``stereo_ro.opencv_ref.opencv_relative_pose`` (each view undistorted to
  normalised coordinates with its own K, D; ``findEssentialMat(cameraMatrix=I, threshold=1 px in
  normalised units, prob=0.999, maxIters=1000)`` + ``recoverPose``), ``cv2.setRNGSeed(seed)``.
* ``PoseLib``: ``poselib.estimate_relative_pose`` on undistorted pixels (``K @ undistort(p)``)
  with a PINHOLE camera of each K, ``max_epipolar_error = 1 px``, ``seed``.
* ``pycolmap``: ``pycolmap.estimate_relative_pose`` (LO-RANSAC on the tangent Sampson error) on the
  same undistorted pixels and PINHOLE cameras, ``RANSACOptions(max_error = 1 px, random_seed = seed)``,
  then ``pycolmap.refine_relative_pose`` on its inliers (the estimate itself is returned unrefined).
Times include each method's undistortion.

Whole pipelines on the same image files
---------------------------------------
* ``OpenCV-only (BF)`` and ``OpenCV-only (FLANN)``: ``cv2.imread``;
  ``cv2.SIFT_create(nfeatures=max_features).detectAndCompute`` (the same detection settings as
  stereo_ro's); ``BFMatcher(NORM_L2)`` or ``FlannBasedMatcher`` (4 kd-trees, 64 checks, as in
  stereo_ro) ``knnMatch(k=2)`` and the ratio test; ``cv2.undistortPoints`` per camera;
  ``findEssentialMat(cameraMatrix=I, RANSAC, 1 px in normalised units)`` + ``recoverPose``.
* ``stereo_ro``: ``stereo_ro.pipeline.solve_pair`` into a temporary folder (reads the images,
  ``detect_and_match``, ``estimate_from_pixels``, the OpenCV comparison it records in
  ``result.json``, writes ``extrinsics.yml`` and ``result.json``). Detection inside it is timed by
  wrapping ``stereo_ro.features._detect``; matching is the rest of ``detect_and_match``.
Peak memory: each pipeline runs alone in a fresh (spawned) process on the first pairs of the
data set: the RSS after imports and a warm-up pair, and the peak RSS over the pairs (Linux ``VmHWM``,
reset after the warm-up through ``/proc/self/clear_refs``); plus the
``tracemalloc`` peak of one pair (Python and NumPy allocations only; OpenCV's own are not traced).

``--sweep`` measures front-end settings (features, matcher, ratio, mutual check) with stereo_ro's
estimator on the chosen data sets: the measurements behind the defaults of ``stereo_ro.features``.

Usage
-----
    .venv/bin/python scripts/bench_real.py                    # everything, ~20 min on a shared 2-core machine
    .venv/bin/python scripts/bench_real.py --quick            # a few pairs of each, ~2 min
    .venv/bin/python scripts/bench_real.py --datasets kitti --repeats 5
    .venv/bin/python scripts/bench_real.py --datasets kitti rendered --sweep --no-pipelines --no-memory
    .venv/bin/python scripts/bench_real.py --datasets kitti --profile --no-methods --no-pipelines
"""

from __future__ import annotations

import os

# Single-threaded BLAS for a fair timing: before NumPy is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

cv2.setNumThreads(1)

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from stereo_ro import features
from stereo_ro.camera import Camera, estimate_from_pixels
from stereo_ro.geometry import direction_angle, rotation_angle
from stereo_ro.opencv_ref import normalized_threshold, opencv_relative_pose

try:
    import poselib
except ImportError:  # PoseLib is optional: its rows are then left out
    poselib = None
try:
    import pycolmap
except ImportError:  # pycolmap is optional too (the "bench" extra)
    pycolmap = None

DATA = Path(os.environ.get("STEREO_RO_SHARED", ROOT.parent / "shared")) / "data"
THRESHOLD_PX = 1.0
PROB = 0.999
MAX_ITERS = 1000
FAIL_DEG = 180.0  # a missing pose counts as this error (both rotation and baseline)
METHODS = ("stereo_ro", "RANSAC", "USAC_MAGSAC", "PoseLib", "pycolmap")
OPTIONAL = {"PoseLib": lambda: poselib, "pycolmap": lambda: pycolmap}  # left out when not installed
OFF_DEG = 5.0  # a pair "off" when its rotation or baseline error exceeds this
DETERMINED_DEG = 5.0  # a baseline "determined" below this 1-sigma (the issue-15 target)
PIPELINES = ("OpenCV-only (BF)", "OpenCV-only (FLANN)", "stereo_ro")


# ---------------------------------------------------------------------------
# Data


@dataclass
class Pair:
    """One image pair with its cameras and the true (or reference) pose ``X_right = R @ X_left + t``."""

    name: str
    left: str
    right: str
    cam_l: Camera
    cam_r: Camera
    R: np.ndarray
    t: np.ndarray  # unit
    group: str = ""
    corners: tuple | None = None  # (pl, pr) target corners, when the data set has them
    info: dict = field(default_factory=dict)
    matches: tuple | None = None  # (pl, pr): a data set of matches only (no images)


def load_kitti(root=DATA / "kitti_forward"):
    pairs = []
    for k, p in enumerate(json.loads((root / "pairs_gt.json").read_text())):
        left, right = root / p["img1"], root / p["img2"]
        h, w = cv2.imread(str(left), cv2.IMREAD_GRAYSCALE).shape
        cam = Camera(np.array(p["K"], float), None, (w, h))
        gap = int(Path(p["img2"]).stem) - int(Path(p["img1"]).stem)
        t = np.array(p["t_21"], float)
        pairs.append(Pair(f"{Path(p['img1']).stem}-{Path(p['img2']).stem}", str(left), str(right), cam, cam,
                          np.array(p["R_21"], float), t / np.linalg.norm(t), f"gap {gap}",
                          info={"true_rotation_deg": p.get("gt_rot_angle_deg")}))
    return pairs


def load_chessboard(root=DATA / "chessboard_rig"):
    from stereo_ro.io import read_calibration

    ref = read_calibration(root / "reference_calibration.yml", size=(640, 512))
    z = np.load(root / "corners.npz")
    pairs = []
    for k, i in enumerate(z["ids"]):
        left, right = root / "images" / f"left{int(i):02d}.jpg", root / "images" / f"right{int(i):02d}.jpg"
        h, w = cv2.imread(str(left), cv2.IMREAD_GRAYSCALE).shape
        if (w, h) != tuple(ref.left.size):
            raise SystemExit(f"{left}: {w}x{h}, expected {ref.left.size}")
        corners = (z["left"][k].reshape(-1, 2).astype(float), z["right"][k].reshape(-1, 2).astype(float))
        pairs.append(Pair(f"{int(i):02d}", str(left), str(right), ref.left, ref.right, np.asarray(ref.R, float),
                          np.asarray(ref.T, float) / np.linalg.norm(ref.T), "chessboard", corners))
    return pairs


def load_object_ring(root=DATA / "object_ring_matches"):
    """The three object-ring pairs: SIFT matches only, pinhole cameras without distortion."""
    z = np.load(root / "matches.npz")
    pairs = []
    for name in ("pair02", "pair21", "pair28"):
        size = tuple(int(v) for v in z[f"{name}/image_size"])
        cam_l = Camera(np.asarray(z[f"{name}/K_left"], float), None, size)
        cam_r = Camera(np.asarray(z[f"{name}/K_right"], float), None, size)
        pairs.append(Pair(name, "", "", cam_l, cam_r, np.asarray(z[f"{name}/R_true"], float),
                          np.asarray(z[f"{name}/t_true_unit"], float), "object ring",
                          matches=(np.asarray(z[f"{name}/points_left"], float),
                                   np.asarray(z[f"{name}/points_right"], float))))
    return pairs


class GivenMatches:
    """The matches of a matches-only data set, in detect_and_match's shape."""

    def __init__(self, pl, pr):
        self.points_left, self.points_right = pl, pr

    def __len__(self):
        return len(self.points_left)


def make_rendered(seeds, folder, noise_sigma):
    from stereo_ro.render import render_scene

    pairs = []
    for s in seeds:
        scene = render_scene(seed=int(s), noise_sigma=noise_sigma)
        left, right = Path(folder) / f"render{s:02d}_left.png", Path(folder) / f"render{s:02d}_right.png"
        cv2.imwrite(str(left), scene.images[0])
        cv2.imwrite(str(right), scene.images[1])
        R, t = scene.relative_pose(0, 1)
        t = np.asarray(t, float).ravel()
        pairs.append(Pair(f"seed {s}", str(left), str(right), scene.cameras[0], scene.cameras[1],
                          np.asarray(R, float), t / np.linalg.norm(t), "rendered"))
    return pairs


# ---------------------------------------------------------------------------
# Front end (timed: detection vs matching)


class DetectTimer:
    """Wraps ``stereo_ro.features._detect`` to add up the detection time inside detect_and_match."""

    def __init__(self):
        self.seconds = 0.0
        self._orig = None

    def __enter__(self):
        self._orig = features._detect
        orig = self._orig

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return orig(*a, **k)
            finally:
                self.seconds += time.perf_counter() - t0

        features._detect = timed
        return self

    def __exit__(self, *exc):
        features._detect = self._orig
        return False


def front_end(pair, settings):
    """stereo_ro's matches of a pair and the time split ``(matches, detect_s, match_s)``."""
    if pair.matches is not None:
        return GivenMatches(*pair.matches), 0.0, 0.0
    with DetectTimer() as dt:
        t0 = time.perf_counter()
        m = features.detect_and_match(pair.left, pair.right, settings["detector"],
                                      max_features=settings["max_features"], ratio=settings["ratio"],
                                      matcher=settings["matcher"], mutual=settings.get("mutual", True))
        total = time.perf_counter() - t0
    return m, dt.seconds, total - dt.seconds


# ---------------------------------------------------------------------------
# Methods on the same matches: each returns (R or None, t or None, seconds)


def undistorted_pixels(cam, pts):
    x, valid = cam.undistort(pts)
    return np.c_[x, np.ones(len(x))] @ cam.K.T[:, :2] if len(x) else np.empty((0, 2)), valid


def run_method(method, pl, pr, cam_l, cam_r, seed):
    t0 = time.perf_counter()
    if method == "stereo_ro":
        try:
            res = estimate_from_pixels(pl, pr, cam_l, cam_r, rng=seed)
        except Exception as exc:  # noqa: BLE001  (too few usable points: a failure, not a crash)
            return None, None, time.perf_counter() - t0, {"error": f"{type(exc).__name__}: {exc}"}
        ok = np.all(np.isfinite(res.R)) and np.all(np.isfinite(res.t))
        return (res.R if ok else None), (res.t if ok else None), time.perf_counter() - t0, \
            {"status": res.status, "inliers": int(np.sum(res.inliers)), "sigma_px": float(res.sigma_px),
             "baseline_sigma_deg": float(res.baseline_sigma_deg), "rotation_sigma_deg": float(res.rotation_sigma_deg)}
    if method in ("RANSAC", "USAC_MAGSAC"):
        cv2.setRNGSeed(int(seed))
        out = opencv_relative_pose(pl, pr, cam_l, cam_r, method=method, threshold_px=THRESHOLD_PX, prob=PROB,
                                   max_iters=MAX_ITERS)
        dt = time.perf_counter() - t0
        if not out.ok:
            return None, None, dt, {"error": out.error}
        return out.R, out.t, dt, {"inliers": out.n_inliers}
    if method == "PoseLib":
        ul, vl = undistorted_pixels(cam_l, pl)
        ur, vr = undistorted_pixels(cam_r, pr)
        v = vl & vr
        if v.sum() < 5:
            return None, None, time.perf_counter() - t0, {"error": "fewer than 5 valid points"}

        def pcam(c):
            return {"model": "PINHOLE", "width": int(c.size[0]), "height": int(c.size[1]),
                    "params": [c.fx, c.fy, c.cx, c.cy]}

        pose, info = poselib.estimate_relative_pose(ul[v], ur[v], pcam(cam_l), pcam(cam_r),
                                                    {"max_epipolar_error": THRESHOLD_PX, "seed": int(seed)}, {})
        dt = time.perf_counter() - t0
        R, t = np.asarray(pose.R), np.asarray(pose.t)
        if not np.linalg.norm(t) > 0:
            return None, None, dt, {"error": "no pose"}
        return R, t / np.linalg.norm(t), dt, {"inliers": int(np.sum(info.get("inliers", [])))}
    if method == "pycolmap":
        ul, vl = undistorted_pixels(cam_l, pl)
        ur, vr = undistorted_pixels(cam_r, pr)
        v = vl & vr
        if v.sum() < 5:
            return None, None, time.perf_counter() - t0, {"error": "fewer than 5 valid points"}

        def ccam(c):
            return pycolmap.Camera(model="PINHOLE", width=int(c.size[0]), height=int(c.size[1]),
                                   params=[c.fx, c.fy, c.cx, c.cy])

        c1, c2 = ccam(cam_l), ccam(cam_r)
        options = pycolmap.RANSACOptions()
        options.max_error = THRESHOLD_PX
        options.random_seed = int(seed)
        out = pycolmap.estimate_relative_pose(c1, ul[v], c2, ur[v], options)
        if out is None:
            return None, None, time.perf_counter() - t0, {"error": "no pose"}
        # COLMAP's LO-RANSAC returns its pose without a final refinement on its own inliers
        # (its docstring says so): refine_relative_pose does that, as COLMAP's pipeline does.
        mask = np.asarray(out["inlier_mask"], bool).reshape(-1)
        refined = pycolmap.refine_relative_pose(out["cam2_from_cam1"], c1, ul[v], c2, ur[v], mask)
        pose = refined["cam2_from_cam1"] if refined else out["cam2_from_cam1"]
        dt = time.perf_counter() - t0
        R, t = np.asarray(pose.rotation.matrix()), np.asarray(pose.translation)  # x2 = R x1 + t
        if not np.linalg.norm(t) > 0:
            return None, None, dt, {"error": "no pose"}
        return R, t / np.linalg.norm(t), dt, {"inliers": int(out["num_inliers"])}
    raise ValueError(method)


def errors_deg(R, t, pair):
    if R is None or t is None or not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
        return FAIL_DEG, FAIL_DEG
    return (float(np.rad2deg(rotation_angle(R, pair.R))), float(np.rad2deg(direction_angle(t, pair.t))))


# ---------------------------------------------------------------------------
# Whole pipelines: each returns (R, t, {stage: seconds})


def opencv_pipeline(pair, settings, seed, matcher="bf"):
    tm = {}
    t0 = time.perf_counter()
    imgs = []
    for p in (pair.left, pair.right):
        img = cv2.imread(p, cv2.IMREAD_UNCHANGED)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        imgs.append(img)
    t1 = time.perf_counter()
    sift = cv2.SIFT_create(nfeatures=int(settings["max_features"]))
    ka, da = sift.detectAndCompute(imgs[0], None)
    kb, db = sift.detectAndCompute(imgs[1], None)
    t2 = time.perf_counter()
    if matcher == "flann":
        cv2.setRNGSeed(0)
        matcher = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
    else:
        matcher = cv2.BFMatcher(cv2.NORM_L2)
    knn = matcher.knnMatch(da, db, k=2) if da is not None and db is not None else []
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < settings["ratio"] * m[1].distance]
    pa = np.float64([ka[m.queryIdx].pt for m in good]).reshape(-1, 1, 2)
    pb = np.float64([kb[m.trainIdx].pt for m in good]).reshape(-1, 1, 2)
    t3 = time.perf_counter()
    R = t = None
    try:
        xa = cv2.undistortPoints(pa, pair.cam_l.K, pair.cam_l.dist)
        xb = cv2.undistortPoints(pb, pair.cam_r.K, pair.cam_r.dist)
        thr = normalized_threshold(THRESHOLD_PX, pair.cam_l, pair.cam_r)
        cv2.setRNGSeed(int(seed))
        E, mask = cv2.findEssentialMat(xa, xb, np.eye(3), method=cv2.RANSAC, prob=PROB, threshold=thr)
        if E is not None and E.shape[0] >= 3:
            _, R, t, _ = cv2.recoverPose(E[:3], xa, xb, np.eye(3), mask=mask)
            t = t.ravel() / np.linalg.norm(t)
    except cv2.error:
        R = t = None
    t4 = time.perf_counter()
    tm.update(read=t1 - t0, detection=t2 - t1, matching=t3 - t2, estimation=t4 - t3, comparison=0.0,
              other=t1 - t0, total=t4 - t0)
    return R, t, tm, len(good)


def stereo_ro_pipeline(pair, settings, seed, folder):
    from stereo_ro.errors import InputError
    from stereo_ro.pipeline import solve_pair

    out = Path(folder) / "out"
    R = t = None
    import inspect

    params = inspect.signature(solve_pair).parameters
    kw = {"detector": settings["detector"], "max_features": settings["max_features"], "ratio": settings["ratio"]}
    if "features" in params:  # all the matching options (matcher, mutual too)
        kw = {"features": {k: settings[k] for k in ("detector", "max_features", "ratio", "matcher", "mutual")}}
    if "report" in params:
        kw["report"] = bool(settings.get("report", False))
    with DetectTimer() as dt:
        t0 = time.perf_counter()
        try:
            rec = solve_pair(pair.left, pair.right, (pair.cam_l, pair.cam_r), out_dir=out, rng=seed,
                             overwrite=True, **kw)
        except InputError:
            rec = None
        wall = time.perf_counter() - t0
    tm = {"detection": dt.seconds, "total": wall}
    n = 0
    if rec is not None:
        r = rec["timings"]
        tm["matching"] = r["matching_s"] - dt.seconds
        tm["estimation"] = r["estimate_s"]
        tm["comparison"] = r["opencv_s"]
        tm["other"] = wall - r["matching_s"] - r["estimate_s"] - r["opencv_s"]
        n = rec["matches"]
        if rec["R"] is not None and rec["t"] is not None and None not in np.ravel(rec["R"]).tolist() + list(rec["t"]):
            R, t = np.array(rec["R"], float), np.array(rec["t"], float)
    else:
        tm.update(matching=wall - dt.seconds, estimation=0.0, comparison=0.0, other=0.0)
    return R, t, tm, n


def run_pipeline(kind, pair, settings, seed, folder):
    if kind.startswith("OpenCV-only"):
        return opencv_pipeline(pair, settings, seed, "flann" if "FLANN" in kind else "bf")
    return stereo_ro_pipeline(pair, settings, seed, folder)


def _memory_child(kind, pairs, settings):
    """Run in a spawned process: RSS (kB) after a warm-up pair, the peak RSS (``VmHWM``, reset after the
    warm-up) over the pairs, and the tracemalloc peak (bytes) of one more pair."""
    import tracemalloc

    def status(key):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
        return 0

    with tempfile.TemporaryDirectory() as d:
        run_pipeline(kind, pairs[0], settings, 0, d)  # warm-up: lazy imports, OpenCV's first allocations
        base = status("VmRSS")
        Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM (the peak RSS) to the current RSS
        for k, p in enumerate(pairs):
            run_pipeline(kind, p, settings, k, d)
        peak = status("VmHWM")
        tracemalloc.start()
        run_pipeline(kind, pairs[-1], settings, 0, d)
        _, traced = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return base, peak, traced


def measure_memory(kind, pairs, settings):
    import concurrent.futures
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        return ex.submit(_memory_child, kind, pairs, settings).result()


# ---------------------------------------------------------------------------
# Statistics and tables


def stats(values):
    v = np.asarray(values, float)
    if not len(v):
        return float("nan"), float("nan")
    return float(np.median(v)), float(np.percentile(v, 90))


def fmt(x, digits=3):
    if x is None or not np.isfinite(x):
        return "-"
    return f"{x:.{digits}f}"


def table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def method_rows(results, methods):
    """results[method] = list of (rot, base, seconds); rows of the methods table."""
    rows = []
    for m in methods:
        r = results.get(m, [])
        if not r:
            continue
        rot = [x[0] for x in r]
        base = [x[1] for x in r]
        fails = sum(1 for x in r if x[0] >= FAIL_DEG)
        (rm, r90), (bm, b90) = stats(rot), stats(base)
        # Four decimals: kitti's rotation errors are a few hundredths of a degree.
        rows.append([m, len(r), fails, fmt(rm, 4), fmt(r90, 4), fmt(bm, 4), fmt(b90, 4),
                     fmt(1e3 * np.median([x[2] for x in r]), 1)])
    return rows


def summary_rows(results, extras, methods):
    """Per method: pairs, pairs off by more than OFF_DEG, and for stereo_ro its statuses and the
    pairs whose baseline is determined and whose pose is within 3 of its own predicted sigmas
    but whose status is a failure (the issue-15 target: none)."""
    from stereo_ro.statuses import USABLE_STATUSES

    rows = []
    for m in methods:
        r = results.get(m, [])
        if not r:
            continue
        off = sum(1 for x in r if x[0] > OFF_DEG or x[1] > OFF_DEG)
        statuses, wrongly_failed = "", ""
        if m == "stereo_ro":
            counts = {}
            bad = 0
            for x, e in zip(r, extras.get(m, [])):
                st = e.get("status", "error")
                counts[st] = counts.get(st, 0) + 1
                sr, sb = e.get("rotation_sigma_deg", np.nan), e.get("baseline_sigma_deg", np.nan)
                if st not in USABLE_STATUSES and sb < DETERMINED_DEG and x[0] < 3 * sr and x[1] < 3 * sb:
                    bad += 1
            statuses = ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))
            wrongly_failed = str(bad)
        rows.append([m, len(r), off, statuses, wrongly_failed])
    return rows


BOOTSTRAP_DRAWS = 4000
BOOTSTRAP_SEED = 12345


def paired_median_ratio(ours, theirs, draws=BOOTSTRAP_DRAWS, level=0.95):
    """stereo_ro's median error over a reference's on the same pairs, and its 95 % interval.

    The pairs are resampled with replacement, the same pairs for both methods (paired), and
    the ratio of the two medians taken in each resample (seeded). Returns ``(ratio, lo, hi)``.
    """
    ours, theirs = np.asarray(ours, float), np.asarray(theirs, float)
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    idx = rng.integers(0, len(ours), size=(draws, len(ours)))
    a, b = np.median(ours[idx], axis=1), np.median(theirs[idx], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(b > 0, a / b, np.inf)
    q = (1.0 - level) / 2.0
    lo, hi = np.quantile(ratio, [q, 1.0 - q])
    med = np.median(theirs)
    return (float(np.median(ours) / med) if med > 0 else np.inf), float(lo), float(hi)


def comparison_rows(results, methods):
    """stereo_ro against each reference on the same pairs: the ratio of median errors (rotation,
    baseline) with its paired-bootstrap interval, the verdict (better: ratio <= 1; tie: the
    interval contains 1; worse), and the pairs off by more than OFF_DEG of each."""
    ours = results.get("stereo_ro", [])
    rows = []
    for m in methods:
        theirs = results.get(m, [])
        if m == "stereo_ro" or not theirs or len(theirs) != len(ours):
            continue
        cells, verdicts = [], []
        for k in (0, 1):
            r, lo, hi = paired_median_ratio([x[k] for x in ours], [x[k] for x in theirs])
            cells.append(f"{fmt(r)} [{fmt(lo)}, {fmt(hi)}]")
            verdicts.append("better" if r <= 1.0 else "tie" if lo <= 1.0 <= hi else "worse")
        verdict = "worse" if "worse" in verdicts else "tie" if "tie" in verdicts else "better"
        off = [sum(1 for x in r if x[0] > OFF_DEG or x[1] > OFF_DEG) for r in (ours, theirs)]
        rows.append([m, len(ours), *cells, verdict, f"{off[0]} / {off[1]}"])
    return rows


METHOD_HEADER = ["method", "estimates", "failed", "rot median (deg)", "rot p90 (deg)", "baseline median (deg)",
                 "baseline p90 (deg)", "time median (ms)"]


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------
# Sections


def evaluate_methods(pl, pr, pair, methods, seed, repeats):
    """{method: (rot, base, median seconds, extra)} on one correspondence set."""
    out = {}
    for m in methods:
        times = []
        for r in range(max(1, repeats)):
            R, t, dt, extra = run_method(m, pl, pr, pair.cam_l, pair.cam_r, seed)
            times.append(dt)
        rot, base = errors_deg(R, t, pair)
        extra = dict(extra, t=None if t is None else np.asarray(t, float))
        out[m] = (rot, base, float(np.median(times)), extra)
    return out


def epipole_offsets(records, pairs):
    """Rows of the systematic-error table: the epipole (the image of the direction of motion) of each
    method against the ground truth's, ``f * (t_x, t_y) / t_z`` in pixels; one camera (kitti)."""
    rows = []
    for m, recs in records.items():
        d = []
        for (extra, pair) in zip(recs, pairs):
            t = extra.get("t")
            if t is None or abs(t[2]) < 1e-9:
                continue
            f = pair.cam_l.fx
            d.append(f * t[:2] / t[2] - f * pair.t[:2] / pair.t[2])
        d = np.array(d).reshape(-1, 2)
        sig = [e["baseline_sigma_deg"] for e in recs if "baseline_sigma_deg" in e]
        rows.append([m, len(d), fmt(d[:, 0].mean(), 2), fmt(d[:, 1].mean(), 2), fmt(d[:, 0].std(), 2),
                     fmt(d[:, 1].std(), 2), fmt(np.median(sig)) if sig else "-"])
    return rows


def corrected_baseline_errors(records, pairs):
    """Rows of the leave-one-out table: each method's baseline-direction error against the ground truth
    shifted by the mean epipole offset of *that method's* estimates on the *other* pairs (one camera, kitti).

    A constant offset of the epipole is what a fixed rotation between the ground truth's frame and the
    camera's (a calibration of the GPS/INS to the camera, or of the principal point) does to every pair; it
    is learnt without the pair it corrects, from each method's own estimates, so no method is given
    anything another is not. A failed estimate counts as FAIL_DEG, as elsewhere."""
    rows = []
    for m, recs in records.items():
        f = pairs[0].cam_l.fx
        offsets = np.full((len(pairs), 2), np.nan)
        for i, (extra, pair) in enumerate(zip(recs, pairs)):
            t = extra.get("t")
            if t is not None and abs(t[2]) > 1e-9 and abs(pair.t[2]) > 1e-9:
                offsets[i] = f * t[:2] / t[2] - f * pair.t[:2] / pair.t[2]
        errs = []
        for i, (extra, pair) in enumerate(zip(recs, pairs)):
            t = extra.get("t")
            others = np.delete(offsets, i, axis=0)
            others = others[np.isfinite(others).all(axis=1)]
            if t is None or not len(others):
                errs.append(FAIL_DEG)
                continue
            e = pair.t[:2] / pair.t[2] + others.mean(axis=0) / f
            t_corr = np.sign(pair.t[2]) * np.array([e[0], e[1], 1.0])
            errs.append(float(np.rad2deg(np.arccos(np.clip(
                np.dot(t, t_corr) / (np.linalg.norm(t) * np.linalg.norm(t_corr)), -1.0, 1.0)))))
        med, p90 = stats(errs)
        rows.append([m, len(errs), fmt(med), fmt(p90)])
    return rows


def section_methods(name, pairs, settings, methods, args, front):
    """Per-pair methods on stereo_ro's matches (and on corners when the data set has them)."""
    lines = []
    res_feat = {m: [] for m in methods}
    res_corner = {m: [] for m in methods}
    by_group = {}
    pooled_feat, pooled_corner = ([], []), ([], [])
    counts = []
    extras = {}
    for k, pair in enumerate(pairs):
        m, _, _ = front[pair.name]
        counts.append(len(m))
        ev = evaluate_methods(m.points_left, m.points_right, pair, methods, k, args.repeats) if len(m) >= 5 else \
            {x: (FAIL_DEG, FAIL_DEG, 0.0, {"error": "fewer than 5 matches"}) for x in methods}
        for x, v in ev.items():
            res_feat[x].append(v[:3])
            by_group.setdefault(pair.group, {}).setdefault(x, []).append(v[:3])
            extras.setdefault(x, []).append(v[3])
        pooled_feat[0].append(m.points_left)
        pooled_feat[1].append(m.points_right)
        msg = " ".join(f"{x} {v[0]:.3f}/{v[1]:.3f}" for x, v in ev.items())
        if pair.corners is not None:
            evc = evaluate_methods(pair.corners[0], pair.corners[1], pair, methods, k, args.repeats)
            for x, v in evc.items():
                res_corner[x].append(v[:3])
            pooled_corner[0].append(pair.corners[0])
            pooled_corner[1].append(pair.corners[1])
            msg += " | corners " + " ".join(f"{x} {v[0]:.2f}/{v[1]:.2f}" for x, v in evc.items())
        log(f"  {name} {pair.name}: {len(m)} matches; {msg}")
    feat_label = f"{settings['detector'].upper()} matches (stereo_ro front end, median {int(np.median(counts))} per pair)"
    if pairs[0].corners is not None:
        lines.append(f"#### {name}: per pair, chessboard corners ({len(pairs)} pairs, 54 corners each)\n")
        lines.append(table(METHOD_HEADER, method_rows(res_corner, methods)) + "\n")
        rows = comparison_rows(res_corner, methods)
        if rows:
            lines.append(table(["reference (corners)", "pairs", "rotation ratio", "baseline ratio", "verdict",
                                f"off > {OFF_DEG:g} deg: stereo_ro / reference"], rows) + "\n")
    lines.append(f"#### {name}: per pair, {feat_label}\n")
    lines.append(table(METHOD_HEADER, method_rows(res_feat, methods)) + "\n")
    lines.append(f"#### {name}: pairs off by more than {OFF_DEG:g} deg, and stereo_ro's statuses\n")
    lines.append(table(["method", "pairs", f"off > {OFF_DEG:g} deg", "statuses",
                        "determined (baseline sigma < 5 deg), within 3 sigma, failure status"],
                       summary_rows(res_feat, extras, methods)) + "\n")
    rows = comparison_rows(res_feat, methods)
    if rows:
        lines.append(f"#### {name}: stereo_ro against each reference on the same matches (ratio of median errors, "
                     "95 % paired-bootstrap interval)\n")
        lines.append(table(["reference", "pairs", "rotation ratio", "baseline ratio", "verdict",
                            f"off > {OFF_DEG:g} deg: stereo_ro / reference"], rows) + "\n")
    if pairs[0].group.startswith("gap"):  # kitti: one camera, forward motion
        lines.append(f"#### {name}: the epipole against the ground truth's (px; systematic part of the baseline "
                     "error)\n")
        lines.append(table(["method", "pairs", "mean dx", "mean dy", "std dx", "std dy",
                            "median reported baseline sigma (deg)"], epipole_offsets(extras, pairs)) + "\n")
        lines.append(f"#### {name}: baseline-direction error against the ground truth corrected by the constant "
                     "epipole offset (leave-one-out, each method's own offset from the other pairs; deg)\n")
        lines.append(table(["method", "pairs", "baseline median", "baseline p90"],
                           corrected_baseline_errors(extras, pairs)) + "\n")
    if len(by_group) > 1:
        rows = []
        for g in sorted(by_group, key=lambda s: (len(s), s)):
            for x in methods:
                r = by_group[g][x]
                (rm, _), (bm, b90) = stats([v[0] for v in r]), stats([v[1] for v in r])
                rows.append([g, x, len(r), fmt(rm), fmt(bm), fmt(b90)])
        lines.append(f"#### {name}: by group\n")
        lines.append(table(["group", "method", "pairs", "rot median", "baseline median", "baseline p90"], rows) + "\n")
    if args.pooled and len(pairs) > 1 and pairs[0].group == "chessboard":
        for label, (L, Rr) in (("chessboard corners", pooled_corner), (feat_label, pooled_feat)):
            if not L:
                continue
            pl, pr = np.concatenate(L), np.concatenate(Rr)
            res = {x: [] for x in methods}
            for s in range(max(1, args.repeats)):
                ev = evaluate_methods(pl, pr, pairs[0], methods, s, 1)
                for x, v in ev.items():
                    res[x].append(v[:3])
            log(f"  {name} pooled {label}: " + " ".join(f"{x} {np.median([v[0] for v in r]):.3f}/"
                                                       f"{np.median([v[1] for v in r]):.3f}" for x, r in res.items()))
            lines.append(f"#### {name}: pooled, {label} ({len(pl)} correspondences of {len(pairs)} pairs; "
                         f"{max(1, args.repeats)} seeds)\n")
            lines.append(table(METHOD_HEADER, method_rows(res, methods)) + "\n")
    return lines, res_feat


def section_pipelines(name, pairs, settings, args, folder):
    lines = []
    acc = {k: [] for k in PIPELINES}
    stages = ("detection", "matching", "estimation", "comparison", "other", "total")
    times = {k: {s: [] for s in stages} for k in PIPELINES}
    ratio = {}
    for k, pair in enumerate(pairs):
        per = {p: {s: [] for s in stages} for p in PIPELINES}
        first = {}
        for r in range(max(1, args.repeats)):
            order = PIPELINES if r % 2 == 0 else PIPELINES[::-1]  # alternate to share the machine's noise
            for p in order:
                R, t, tm, n = run_pipeline(p, pair, settings, k, folder)
                first.setdefault(p, (R, t, n))
                for s in stages:
                    per[p][s].append(tm.get(s, 0.0))
        for p in PIPELINES:
            R, t, n = first[p]
            rot, base = errors_deg(R, t, pair)
            acc[p].append((rot, base, n))
            for s in stages:
                times[p][s].append(float(np.median(per[p][s])))
        for p in PIPELINES[:-1]:
            ratio.setdefault(p, []).append(times["stereo_ro"]["total"][-1] / times[p]["total"][-1])
        log(f"  {name} {pair.name}: " + "; ".join(
            f"{p} {acc[p][-1][0]:.3f}/{acc[p][-1][1]:.3f} deg {1e3 * times[p]['total'][-1]:.0f} ms" for p in PIPELINES))
    rows = []
    for p in PIPELINES:
        (rm, r90), (bm, b90) = stats([a[0] for a in acc[p]]), stats([a[1] for a in acc[p]])
        fails = sum(1 for a in acc[p] if a[0] >= FAIL_DEG)
        rows.append([p, len(pairs), fails, int(np.median([a[2] for a in acc[p]])), fmt(rm), fmt(r90), fmt(bm), fmt(b90)]
                    + [fmt(1e3 * np.median(times[p][s]), 1) for s in stages])
    header = ["pipeline", "pairs", "failed", "matches", "rot median", "rot p90", "baseline median", "baseline p90"] + \
             [f"{s} (ms)" for s in stages]
    lines.append(f"#### {name}: whole pipelines on the same images (median over pairs of the median of "
                 f"{max(1, args.repeats)} runs)\n")
    lines.append(table(header, rows) + "\n")
    tot = {p: float(np.sum(times[p]["total"])) for p in PIPELINES}
    no_cmp = tot["stereo_ro"] - float(np.sum(times["stereo_ro"]["comparison"]))
    for p in PIPELINES[:-1]:
        lines.append(f"Time ratio stereo_ro / {p}: median per pair {np.median(ratio[p]):.2f}, "
                     f"p90 {np.percentile(ratio[p], 90):.2f}, of the summed totals {tot['stereo_ro'] / tot[p]:.2f}; "
                     f"without stereo_ro's recorded OpenCV comparison {no_cmp / tot[p]:.2f}.\n")
    return lines, times


def section_memory(name, pairs, settings, n):
    rows = []
    for p in PIPELINES:
        try:
            base, peak, traced = measure_memory(p, pairs[:n], settings)
        except Exception as exc:  # noqa: BLE001
            log(f"  memory {p}: {type(exc).__name__}: {exc}")
            continue
        rows.append([p, n, f"{base / 1024:.0f}", f"{peak / 1024:.0f}", f"{(peak - base) / 1024:.0f}",
                     f"{traced / 2**20:.1f}"])
    return [f"#### {name}: peak memory (fresh process per pipeline, {n} pairs)\n",
            table(["pipeline", "pairs", "RSS after warm-up (MiB)", "peak RSS (MiB)", "growth (MiB)",
                   "tracemalloc peak, one pair (MiB)"], rows) + "\n"]


SWEEP = [
    {"max_features": 8000, "matcher": "bf", "ratio": 0.8, "mutual": True},
    {"max_features": 8000, "matcher": "flann", "ratio": 0.8, "mutual": True},
    {"max_features": 8000, "matcher": "flann", "ratio": 0.8, "mutual": False},
    {"max_features": 8000, "matcher": "bf", "ratio": 0.8, "mutual": False},
    {"max_features": 4000, "matcher": "flann", "ratio": 0.8, "mutual": True},
    {"max_features": 2000, "matcher": "flann", "ratio": 0.8, "mutual": True},
    {"max_features": 8000, "matcher": "flann", "ratio": 0.7, "mutual": True},
    {"max_features": 8000, "matcher": "flann", "ratio": 0.9, "mutual": True},
    # binary descriptors: FLANN means LSH there
    {"detector": "orb", "max_features": 8000, "matcher": "bf", "ratio": 0.8, "mutual": True},
    {"detector": "orb", "max_features": 8000, "matcher": "flann", "ratio": 0.8, "mutual": True},
    {"detector": "akaze", "max_features": 8000, "matcher": "bf", "ratio": 0.8, "mutual": True},
    {"detector": "akaze", "max_features": 8000, "matcher": "flann", "ratio": 0.8, "mutual": True},
]


def section_detection_profile(name, pairs, settings, args):
    """SIFT detection as stereo_ro does it (detect, sort, cap, compute) against one detectAndCompute call."""
    rows = {"detect": [], "compute": [], "front end _detect": [], "detectAndCompute": [], "same": []}
    for pair in pairs:
        img = features.to_grey8(pair.left)
        det, ext = features.create_detector(settings["detector"], settings["max_features"])
        for _ in range(max(1, args.repeats)):
            t0 = time.perf_counter()
            kps = det.detect(img, None)
            t1 = time.perf_counter()
            kps = sorted(kps, key=lambda k: (-k.response, k.pt[1], k.pt[0], -k.size, k.angle, k.octave))
            kps = kps[: int(settings["max_features"])]
            t2 = time.perf_counter()
            kc, dc = ext.compute(img, kps)
            t3 = time.perf_counter()
            kd, dd = det.detectAndCompute(img, None)
            order = sorted(range(len(kd)), key=lambda i: (-kd[i].response, kd[i].pt[1], kd[i].pt[0], -kd[i].size,
                                                          kd[i].angle, kd[i].octave))[: int(settings["max_features"])]
            dd = dd[order]
            t4 = time.perf_counter()
            rows["detect"].append(t1 - t0)
            rows["compute"].append(t3 - t2)
            rows["front end _detect"].append(t3 - t0)
            rows["detectAndCompute"].append(t4 - t3)
        same = len(kc) == len(order) and np.array_equal(dc, dd)
        rows["same"].append(bool(same))
    return [f"#### {name}: SIFT detection per image ({len(pairs)} left images; median ms)\n",
            table(["detect", "compute (sorted, capped keypoints)", "stereo_ro _detect (detect+sort+compute)",
                   "detectAndCompute + sort + cap", "identical descriptors"],
                  [[fmt(1e3 * np.median(rows["detect"]), 1), fmt(1e3 * np.median(rows["compute"]), 1),
                    fmt(1e3 * np.median(rows["front end _detect"]), 1),
                    fmt(1e3 * np.median(rows["detectAndCompute"]), 1),
                    f"{sum(rows['same'])}/{len(rows['same'])} images"]]) + "\n"]


def section_matcher_profile(name, pair, settings, args):
    """Brute force against FLANN, both directions (the mutual check), on the first n SIFT descriptors of a pair."""
    det, ext = features.create_detector("sift", settings["max_features"])
    (_, da), (_, db) = features._detect((features.to_grey8(pair.left), features.to_grey8(pair.right)), (None, None),
                                        det, ext, settings["max_features"])
    rows = []
    for n in (250, 500, 1000, 1500, 2000, 3000):
        if n > min(len(da), len(db)):
            break
        a, b = da[:n], db[:n]
        t = {}
        for m in ("bf", "flann"):
            ts = []
            for _ in range(max(3, args.repeats)):
                t0 = time.perf_counter()
                features._knn(a, b, cv2.NORM_L2, m)
                features._knn(b, a, cv2.NORM_L2, m)
                ts.append(time.perf_counter() - t0)
            t[m] = float(np.median(ts))
        rows.append([n, fmt(1e3 * t["bf"], 1), fmt(1e3 * t["flann"], 1), fmt(t["bf"] / t["flann"], 2)])
    return [f"#### {name}: kNN matching both ways, SIFT descriptors of pair {pair.name} (median ms)\n",
            table(["descriptors per image", "brute force", "FLANN", "bf / FLANN"], rows) + "\n"]


def section_sweep(name, pairs, settings, args):
    rows = []
    pool = pairs[0].group == "chessboard" and len(pairs) > 1
    for cfg in SWEEP:
        s = dict(settings, **cfg)
        det, mat, est, rot, base, n = [], [], [], [], [], []
        pooled = ([], [])
        for k, pair in enumerate(pairs):
            ds, ms = [], []
            for r in range(max(1, args.repeats)):
                m, d_s, m_s = front_end(pair, s)
                ds.append(d_s)
                ms.append(m_s)
            det.append(np.median(ds))
            mat.append(np.median(ms))
            n.append(len(m))
            pooled[0].append(m.points_left)
            pooled[1].append(m.points_right)
            R, t, dt, _ = run_method("stereo_ro", m.points_left, m.points_right, pair.cam_l, pair.cam_r, k) \
                if len(m) >= 5 else (None, None, 0.0, {})
            a, b = errors_deg(R, t, pair)
            rot.append(a)
            base.append(b)
            est.append(dt)
        row = [s["detector"], cfg["max_features"], cfg["matcher"], cfg["ratio"], "yes" if cfg["mutual"] else "no",
               int(np.median(n)), fmt(np.median(rot)), fmt(np.median(base)), fmt(np.percentile(base, 90))]
        if pool:  # the chessboard pairs share one pose: all matches together, stereo_ro with 3 seeds
            pl, pr = np.concatenate(pooled[0]), np.concatenate(pooled[1])
            e = [errors_deg(*run_method("stereo_ro", pl, pr, pairs[0].cam_l, pairs[0].cam_r, sd)[:2], pairs[0])
                 for sd in range(3)]
            row += [fmt(np.median([x[0] for x in e])), fmt(np.median([x[1] for x in e]))]
        row += [fmt(1e3 * np.median(det), 1), fmt(1e3 * np.median(mat), 1), fmt(1e3 * np.median(est), 1)]
        log(f"  sweep {name} {cfg}: " + " ".join(map(str, row)))
        rows.append(row)
    header = ["detector", "max_features", "matcher", "ratio", "mutual", "matches", "rot median", "baseline median",
              "baseline p90"] + (["pooled rot", "pooled baseline"] if pool else []) + \
        ["detection (ms)", "matching (ms)", "estimation (ms)"]
    title = (f"#### {name}: front-end settings with stereo_ro's estimator ({len(pairs)} pairs; per pair; median of "
             f"{max(1, args.repeats)} timing runs)\n")
    return [title, table(header, rows) + "\n"]


# ---------------------------------------------------------------------------


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--datasets", nargs="+", default=["kitti", "object_ring", "chessboard", "rendered"],
                    choices=["kitti", "object_ring", "chessboard", "rendered"])
    ap.add_argument("--quick", action="store_true", help="a few pairs of each data set, 1 repeat")
    ap.add_argument("--repeats", type=int, default=3, help="timing runs per pair (median); seeds of pooled sets")
    ap.add_argument("--pairs", type=int, default=None, help="only the first N pairs of each data set")
    ap.add_argument("--render-seeds", type=int, default=8)
    ap.add_argument("--render-noise", type=float, default=2.0, help="image noise of rendered scenes, grey levels")
    ap.add_argument("--detector", default="sift")
    ap.add_argument("--max-features", type=int, default=None, help="default: detect_and_match's")
    ap.add_argument("--ratio", type=float, default=None, help="default: detect_and_match's")
    ap.add_argument("--matcher", choices=["bf", "flann"], default=None, help="default: detect_and_match's")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--no-pooled", dest="pooled", action="store_false")
    ap.add_argument("--no-methods", dest="methods_section", action="store_false")
    ap.add_argument("--no-pipelines", dest="pipelines", action="store_false")
    ap.add_argument("--no-memory", dest="memory", action="store_false")
    ap.add_argument("--memory-pairs", type=int, default=5)
    ap.add_argument("--report", action="store_true", help="let solve_pair write report.html too (timed as other)")
    ap.add_argument("--profile", action="store_true", help="SIFT detection: detect + compute against detectAndCompute")
    ap.add_argument("--sweep", action="store_true", help="front-end settings sweep (features, matcher, ratio)")
    args = ap.parse_args(argv)
    if args.quick:
        args.repeats = 1
        args.pairs = args.pairs or 4
        args.render_seeds = min(args.render_seeds, 2)
        args.memory_pairs = 2
    return args


def default_settings(args):
    import inspect

    sig = inspect.signature(features.detect_and_match).parameters
    return {"detector": args.detector,
            "max_features": args.max_features or sig["max_features"].default,
            "ratio": args.ratio or sig["ratio"].default,
            "matcher": args.matcher or sig["matcher"].default,
            "mutual": sig["mutual"].default, "report": args.report}


def main(argv=None):
    args = parse(argv)
    args.methods = [m for m in args.methods if m not in OPTIONAL or OPTIONAL[m]() is not None]
    settings = default_settings(args)
    t_start = time.perf_counter()
    out = [f"### Run of {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}\n",
           f"`{' '.join(['scripts/bench_real.py'] + (sys.argv[1:] if argv is None else list(argv)))}`; "
           f"OpenCV {cv2.__version__}, NumPy {np.__version__}"
           + (f", PoseLib {getattr(poselib, '__version__', '?')}" if poselib else "")
           + (f", pycolmap {getattr(pycolmap, '__version__', '?')}" if pycolmap else "")
           + f"; front end: {settings['detector']} max_features={settings['max_features']} ratio={settings['ratio']} "
             f"matcher={settings['matcher']} mutual={settings['mutual']}; repeats {args.repeats}; "
             f"errors in degrees against the ground truth (a failed estimate counts as {FAIL_DEG:.0f} deg).\n"]
    with tempfile.TemporaryDirectory(prefix="bench_real_") as tmp:
        for name in args.datasets:
            log(f"{name}: loading")
            if name == "kitti":
                if not (DATA / "kitti_forward").is_dir():
                    log(f"  {DATA / 'kitti_forward'} missing: skipped")
                    continue
                pairs = load_kitti()
            elif name == "object_ring":
                if not (DATA / "object_ring_matches").is_dir():
                    log(f"  {DATA / 'object_ring_matches'} missing: skipped")
                    continue
                pairs = load_object_ring()
            elif name == "chessboard":
                if not (DATA / "chessboard_rig").is_dir():
                    log(f"  {DATA / 'chessboard_rig'} missing: skipped")
                    continue
                pairs = load_chessboard()
            else:
                pairs = make_rendered(range(args.render_seeds), tmp, args.render_noise)
            if args.pairs:
                pairs = pairs[: args.pairs]
            out.append(f"### {name}\n")
            # Warm-up (first SIFT call, imports) so the first timed pair is not an outlier.
            if pairs[0].matches is None:
                front_end(pairs[0], settings)
            if args.methods_section:
                front = {}
                for pair in pairs:
                    front[pair.name] = front_end(pair, settings)
                lines, _ = section_methods(name, pairs, settings, args.methods, args, front)
                out += lines
                if pairs[0].matches is None:
                    out.append(f"{name} front end: detection {1e3 * np.median([v[1] for v in front.values()]):.0f} ms, "
                               f"matching {1e3 * np.median([v[2] for v in front.values()]):.0f} ms per pair (median).\n")
            if pairs[0].matches is not None:  # matches only: no images for the pipelines and the front end
                print("\n".join(out), flush=True)
                out = []
                continue
            if args.pipelines:
                lines, _ = section_pipelines(name, pairs, settings, args, tmp)
                out += lines
            if args.memory and args.pipelines:
                out += section_memory(name, pairs, settings, min(args.memory_pairs, len(pairs)))
            if args.sweep or args.profile:
                out += section_detection_profile(name, pairs, settings, args)
                out += section_matcher_profile(name, pairs[0], settings, args)
            if args.sweep:
                out += section_sweep(name, pairs, settings, args)
            print("\n".join(out), flush=True)
            out = []
    log(f"done in {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
