"""Benchmark of ``stereo_ro.robust.estimate_relative_orientation`` on correspondences with outliers.

Everything is synthetic and seeded; the markdown tables go to stdout, progress (and the
tracebacks of any exception) to stderr. Nothing is written unless ``--json`` is given.

Protocol
--------
Scenes ``general``, ``sideways``, ``forward``, ``near_planar``, ``narrow_field`` (fx 4000 px)
and ``unequal_cameras`` (different K and image size per view) from
``stereo_ro.scene.make_scene``; n = 200 and 1000 correspondences in total, of which a
fraction 0, 30, 50 or 70 % are outliers; pixel noise sigma = 1 px; 40 trials per setting.
``object_orbit`` (a small object at ~7.5 baselines, f = 3300 px at 640x480, the camera orbiting
it by 7-8 deg and turning to keep it centred: the object-ring pairs' character) has its own
settings (``KIND_SETTINGS``): n = 60 and 150, 0 and 20 % outliers, sigma = 0.4 px.
A trial's seed comes from ``(kind, n, outlier %, trial)`` (:func:`trial_seed`), so any trial
can be rerun alone (``--kinds K --sizes N --outliers P --trial-ids 19``).

Data: ``make_scene(kind, n, sigma_px=1, rng=seed)``; a seeded random subset of
``n - round(n (1 - fraction))`` pairs has its right pixel replaced by a uniform random pixel
of the right image (the left pixel is kept). Rays and ray Jacobians of every pair come from
``stereo_ro.scene.pinhole_rays``.

Methods, all on the same pairs in the same run, single-threaded
(``OMP/OPENBLAS/MKL_NUM_THREADS=1`` before NumPy is imported, ``cv2.setNumThreads(1)``):

* ``stereo_ro``: ``estimate_relative_orientation(rays_l, rays_r, ray_jacobian_left=...,
  ray_jacobian_right=..., rng=seed)``; its time includes ``pinhole_rays`` of both images
  (OpenCV and PoseLib get pixels). Its ``status`` is counted; a pose that is wrong is a
  gross failure whatever the status says.
* ``RANSAC``, ``LMEDS``, ``USAC_MAGSAC``, ``USAC_ACCURATE``:
  ``stereo_ro.opencv_ref.opencv_relative_pose`` (each view normalised with its own K,
  ``findEssentialMat(cameraMatrix=I, prob=0.999, threshold=1 px * rms(1/f_l, 1/f_r),
  maxIters=1000)`` then ``recoverPose(distanceThresh=1e9)``), ``cv2.setRNGSeed(seed)``.
  Time: ``findEssentialMat`` + ``recoverPose`` as measured inside ``opencv_relative_pose``,
  i.e. without the wrapper's undistortion and validity checks (``call ms`` includes them).
* ``PoseLib``: ``poselib.estimate_relative_pose(pixels_l, pixels_r, PINHOLE camera of each K
  and size, {"max_epipolar_error": 1.0, "seed": seed}, {})`` (LO-RANSAC and its refinement,
  other options at PoseLib's defaults). Its ``CameraPose`` maps camera-1 coordinates to
  camera 2, ``x2 = R x1 + t``, the package's convention (checked at start-up on a noise-free
  scene, :func:`check_poselib_convention`).
* ``pycolmap``: ``pycolmap.estimate_relative_pose(camera1, pixels_l, camera2, pixels_r,
  RANSACOptions(max_error=1 px, random_seed=seed))`` with PINHOLE cameras, then
  ``pycolmap.refine_relative_pose`` on its inliers (the estimate comes back unrefined).
* ``BA``: the accuracy limit, the maximum-likelihood pose: ``stereo_ro.bundle.two_view_bundle_adjustment``
  on the true inliers started from the true pose and points, or the one started from stereo_ro's
  answer (points triangulated) where that ends lower with every point in front of both cameras.

Metrics per method and setting: median rotation error and baseline-direction error
(degrees; a missing pose or an exception counts as an infinite error), the AUC of the pose
error ``max(rotation, baseline)`` at 1, 2 and 5 degrees (area under the recall curve up to
the threshold, divided by it), gross failures (rotation > 5 deg or baseline > 30 deg, or no
pose) and the median time per pair.

Targets, restated (issue 15; the first ones could not tell ties apart), in every setting: the
geometric mean of the per-trial error ratio stereo_ro / limit at most 1.10 (rotation and
baseline); against each reference (USAC_MAGSAC, USAC_ACCURATE, PoseLib, pycolmap) the geometric
mean of the per-trial ratio at most 1, or its 95 % bootstrap interval contains 1 (a tie, counted
as a tie); gross failures (rotation > 5 deg or baseline > 30 deg) only where the limit itself is
gross. The first targets stay in their table: medians at most 1.2x the BA's and no larger than
the best reference's; at most 1 gross failure in 20 trials; median time at most 2x USAC_MAGSAC's.

Diagnostics (not targets): stereo_ro's statuses, estimated sigma, final inlier cut, samples drawn, stage
times and ``stale`` trials (the returned pose was solved on a different number of pairs
than the returned inliers); with ``--decompose``, untimed re-solves that split stereo_ro's
error into inlier selection (accepted outliers) and solver (:func:`decompose`).

Usage
-----
    python scripts/bench_robust.py                       # the full protocol (40 trials), 20-30 min
    python scripts/bench_robust.py --quick               # a smoke run (object_orbit at n = 60), ~30 s
    python scripts/bench_robust.py --trials 5 --kinds general forward --outliers 0 70 --sizes 200
    python scripts/bench_robust.py --methods stereo_ro BA --decompose
    python scripts/bench_robust.py --kinds sideways --sizes 1000 --outliers 70 --trial-ids 19   # one trial
"""

from __future__ import annotations

import os

# Single-threaded BLAS for a fair timing: this has to happen before NumPy is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import collections  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_solver import environment_lines, markdown_table  # noqa: E402

from stereo_ro import relative_orientation  # noqa: E402
from stereo_ro.bundle import two_view_bundle_adjustment  # noqa: E402
from stereo_ro.camera import Camera  # noqa: E402
from stereo_ro.geometry import direction_angle, rotation_angle  # noqa: E402
from stereo_ro.opencv_ref import opencv_relative_pose  # noqa: E402
from stereo_ro.robust import estimate_relative_orientation  # noqa: E402
from stereo_ro.scene import SCENE_KINDS, make_scene, pinhole_rays  # noqa: E402

try:  # PoseLib is an optional reference (the "bench" extra).
    import poselib
except ImportError:  # pragma: no cover - depends on the environment
    poselib = None
try:  # pycolmap too.
    import pycolmap
except ImportError:  # pragma: no cover - depends on the environment
    pycolmap = None
from stereo_ro.geometry import triangulate_midpoint  # noqa: E402

cv2.setNumThreads(1)

DEFAULT_KINDS = SCENE_KINDS
DEFAULT_OUTLIERS = (0, 30, 50, 70)  # percent
DEFAULT_SIZES = (200, 1000)
SIGMA_PX = 1.0
# object_orbit (a small object in a narrow field, the camera orbiting it: the real object-ring
# pairs' character) has its own settings: few matches, SIFT-like noise, few outliers.
KIND_SETTINGS = {"object_orbit": {"sizes": (60, 150), "outliers": (0, 20), "sigma_px": 0.4}}


def sigma_of(kind):
    """The pixel noise of a scene kind's trials."""
    return KIND_SETTINGS.get(kind, {}).get("sigma_px", SIGMA_PX)
THRESHOLD_PX = 1.0  # OpenCV and PoseLib inlier threshold
PROB = 0.999  # OpenCV confidence
CV_MAX_ITERS = 1000  # OpenCV's default maxIters
OPENCV_METHODS = ("RANSAC", "LMEDS", "USAC_MAGSAC", "USAC_ACCURATE")
METHODS = ("stereo_ro",) + OPENCV_METHODS + ("PoseLib", "pycolmap", "BA")
REFERENCES = ("USAC_MAGSAC", "USAC_ACCURATE", "PoseLib", "pycolmap")  # each compared trial by trial
# The restated targets: the geometric mean over the trials of stereo_ro's error over the limit
# (the maximum-likelihood pose: BA) at most this, rotation and baseline each.
GEOMEAN_LIMIT_TARGET = 1.10
AUC_THRESHOLDS = (1.0, 2.0, 5.0)  # degrees
GROSS_ROT_DEG, GROSS_TRANS_DEG = 5.0, 30.0
BA_RATIO_TARGET = 1.2
GROSS_TARGET = 1 / 20  # gross failures per trial
BOOTSTRAP_DRAWS = 2000  # resamples of the trials for the interval of a median ratio
BOOTSTRAP_SEED = 20261213
# Reported, not a target: a miss of "no worse than the best reference" whose bootstrap
# interval reaches this ratio is a tie at the resolution of the trials. The best of three
# references is itself biased low (the least of three noisy medians): at equal accuracy
# the point estimate alone is lost more often than won.
TIE_RATIO = 1.01
TIME_TARGET = 2.0  # stereo_ro median time / USAC_MAGSAC median time (goal: 1.0)
USABLE = ("ok", "near_planar")  # statuses whose pose is meant to be used (RobustResult.ok)


# ---------------------------------------------------------------------------
# Data


def trial_seed(kind, n, outlier_pct, trial, base=0):
    """Reproducible 32-bit seed of one trial, independent of which settings are run."""
    key = [base, 1, SCENE_KINDS.index(kind), int(n), int(round(outlier_pct)), int(trial)]
    return int(np.random.SeedSequence(key).generate_state(1)[0])


def point_sigmas(kind, n, noise_ratio, seed):
    """Each point's noise, pixels: the kind's sigma, or with ``noise_ratio > 1`` two scales
    ``noise_ratio`` apart, half the points each, of the same RMS (real matches mix fine and
    coarse keypoints: the object ring's pairs have 0.17-0.22 and 0.6-1.1 px at their truth)."""
    sigma = sigma_of(kind)
    if noise_ratio == 1.0:
        return sigma
    fine = np.random.default_rng([seed, 2]).random(n) < 0.5
    low = sigma * np.sqrt(2.0 / (1.0 + noise_ratio ** 2))
    return np.where(fine, low, noise_ratio * low)


def make_problem(kind, n, outlier_pct, seed, noise_ratio=1.0):
    """A seeded scene of ``n`` pairs of which ``outlier_pct`` % have a random right pixel.

    Returns
    -------
    scene : Scene
        The clean scene (truth, points, cameras).
    pixels_left, pixels_right : (n, 2) ndarray
        The pairs handed to the estimators.
    inliers : (n,) ndarray of bool
        The pairs whose right pixel was kept.
    """
    scene = make_scene(kind, n=n, sigma_px=point_sigmas(kind, n, noise_ratio, seed), rng=seed)
    rng = np.random.default_rng([seed, 1])
    n_out = n - int(round(n * (1.0 - outlier_pct / 100.0)))
    inliers = np.ones(n, bool)
    inliers[rng.choice(n, n_out, replace=False)] = False
    pr = scene.pixels_right.copy()
    pr[~inliers] = rng.uniform([0.0, 0.0], scene.size_right, size=(n_out, 2))
    return scene, np.ascontiguousarray(scene.pixels_left), pr, inliers


# The ratio scores of real matches (stereo_ro's SIFT front end, defaults), as quantiles 0, 0.1, ..., 1 of
# the inliers' and the outliers' scores, labelled by the true epipolar geometry (3 px):
# `scripts/score_quality.py` on ../shared/data. The score ranks an inlier before an outlier with
# probability (AUC) 0.890 on kitti (51 pairs, 34 935 matches) and 0.747 on chessboard_rig (25 pairs, 2 032).
SCORE_QUANTILES = {
    "kitti": ([0.049, 0.212, 0.274, 0.328, 0.383, 0.440, 0.502, 0.567, 0.635, 0.712, 0.800],
              [0.131, 0.595, 0.677, 0.711, 0.733, 0.749, 0.763, 0.773, 0.783, 0.792, 0.800]),
    "chessboard": ([0.086, 0.232, 0.299, 0.357, 0.411, 0.473, 0.527, 0.588, 0.663, 0.731, 0.799],
                   [0.119, 0.424, 0.520, 0.586, 0.635, 0.675, 0.706, 0.733, 0.757, 0.777, 0.800]),
}


def match_scores(model, inliers, seed):
    """Ratio scores for the pairs of a problem: each drawn from the measured distribution of
    real inliers' or outliers' scores (``SCORE_QUANTILES[model]``, linear between quantiles),
    from its own seeded stream (the problem itself is unchanged); None for ``model="none"``."""
    if model == "none":
        return None
    q_in, q_out = (np.asarray(q) for q in SCORE_QUANTILES[model])
    levels = np.linspace(0.0, 1.0, len(q_in))
    u = np.random.default_rng([seed, 2]).uniform(size=len(inliers))
    return np.where(inliers, np.interp(u, levels, q_in), np.interp(u, levels, q_out))


_CAMERAS = {}


def camera(K, size):
    """A distortion-free :class:`Camera`, built once per ``(K, size)`` (its set-up is not timed)."""
    key = (tuple(np.asarray(K, float).ravel()), tuple(size))
    if key not in _CAMERAS:
        cam = Camera(np.asarray(K, float), np.zeros(5), tuple(int(s) for s in size))
        cam.undistort(np.array([[size[0] / 2.0, size[1] / 2.0]]))  # computes the cached fold angles
        _CAMERAS[key] = cam
    return _CAMERAS[key]


def poselib_camera(K, size):
    return {"model": "PINHOLE", "width": int(size[0]), "height": int(size[1]),
            "params": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])]}


# ---------------------------------------------------------------------------
# Methods: each returns (R, t or None, extra dict) and its time in seconds


def run_stereo_ro(scene, pl, pr, seed, scores=None):
    t0 = time.perf_counter()
    rays_l, jac_l = pinhole_rays(scene.K_left, pl)
    rays_r, jac_r = pinhole_rays(scene.K_right, pr)
    kw = {} if scores is None else {"scores": scores}
    res = estimate_relative_orientation(rays_l, rays_r, ray_jacobian_left=jac_l, ray_jacobian_right=jac_r, rng=seed,
                                        **kw)
    elapsed = time.perf_counter() - t0
    extra = {"status": res.status, "message": res.message, "sigma_px": float(res.sigma_px),
             "threshold_px": float(res.threshold_px),
             "inliers": np.asarray(res.inliers, bool),
             "timings": {k: float(v) for k, v in res.diagnostics.get("timings", {}).items()},
             "samples": res.diagnostics.get("samples")}
    # The returned pose should be the weighted solve on the returned inliers: a solution
    # computed on a different number of pairs means the final re-selection loop stopped
    # after changing the inliers without solving on them again.
    solution = getattr(res, "solution", None)
    depths = getattr(solution, "depths", None)
    extra["stale"] = bool(depths is not None and len(depths) != int(np.sum(res.inliers)))
    return res.R, res.t, extra, elapsed, elapsed


def run_opencv(method, scene, pl, pr, seed, max_iters=CV_MAX_ITERS):
    cv2.setRNGSeed(int(seed) % (2**31))
    cl, cr = camera(scene.K_left, scene.size_left), camera(scene.K_right, scene.size_right)
    t0 = time.perf_counter()
    out = opencv_relative_pose(pl, pr, cl, cr, method=method, threshold_px=THRESHOLD_PX, prob=PROB,
                               max_iters=max_iters)
    call = time.perf_counter() - t0
    core = out.info.get("time_find_s", np.nan) + out.info.get("time_recover_s", 0.0)
    if not np.isfinite(core):
        core = call
    extra = {"error": out.error, "inliers": out.inliers}
    if not out.ok:
        return None, None, extra, core, call
    return out.R, out.t, extra, core, call


def run_poselib(scene, pl, pr, seed):
    cam_l = poselib_camera(scene.K_left, scene.size_left)
    cam_r = poselib_camera(scene.K_right, scene.size_right)
    ransac = {"max_epipolar_error": THRESHOLD_PX, "seed": int(seed) % (2**31)}
    t0 = time.perf_counter()
    pose, info = poselib.estimate_relative_pose(pl, pr, cam_l, cam_r, ransac, {})
    elapsed = time.perf_counter() - t0
    extra = {"inliers": np.asarray(info.get("inliers", []), bool), "iterations": info.get("iterations")}
    return np.asarray(pose.R), np.asarray(pose.t), extra, elapsed, elapsed


def run_ba(scene, pl, pr, inliers, start=None):
    """The accuracy limit: the maximum-likelihood pose on the true inliers.

    The bundle adjustment from the truth; and, with ``start`` (stereo_ro's answer), the one
    from there too, which is the limit instead where it ends lower with every point in front
    of both cameras (the data's own minimum is then elsewhere than the truth's basin).
    """
    sigma = sigma_of(scene.kind)
    t0 = time.perf_counter()
    if not np.all(scene.point_sigma_px == scene.point_sigma_px[0]):
        # Two noise scales: the weighted solve with each true inlier's own sigma, from the truth
        # (the bundle adjustment takes one sigma for all points).
        sig = scene.point_sigma_px[inliers]
        rays_l, jac_l = pinhole_rays(scene.K_left, pl[inliers])
        rays_r, jac_r = pinhole_rays(scene.K_right, pr[inliers])
        ml = relative_orientation(rays_l, rays_r, sigma_left=sig, sigma_right=sig, ray_jacobian_left=jac_l,
                                  ray_jacobian_right=jac_r, initial_pose=(scene.R_right_from_left,
                                                                          scene.t_right_from_left))
        elapsed = time.perf_counter() - t0
        # status 1: converged, as least_squares reports it for the bundle adjustment
        return ml.R, ml.t, {"status": 1, "cost": ml.cost, "dof": int(inliers.sum()) - 5,
                            "source": "truth, weighted solve"}, elapsed, elapsed
    ba = two_view_bundle_adjustment(pl[inliers], pr[inliers], scene.K_left, scene.K_right, scene.R_right_from_left,
                                    scene.t_right_from_left, scene.points_left[inliers], sigma_px=sigma)
    elapsed = time.perf_counter() - t0
    source = "truth"
    if start is not None and start[0] is not None and np.all(np.isfinite(start[0])) and np.all(np.isfinite(start[1])):
        rays_l, _ = pinhole_rays(scene.K_left, pl[inliers])
        rays_r, _ = pinhole_rays(scene.K_right, pr[inliers])
        X, zl, zr = triangulate_midpoint(rays_l, rays_r, *start)
        if np.all(np.isfinite(X)) and np.all(X[:, 2] != 0):
            try:
                alt = two_view_bundle_adjustment(pl[inliers], pr[inliers], scene.K_left, scene.K_right, start[0],
                                                 start[1], X, sigma_px=sigma)
            except Exception:  # noqa: BLE001  (a start the BA refuses: the truth's stands)
                alt = None
            if alt is not None and alt.cost < ba.cost - 1e-6 * ba.cost:
                Xa = alt.points_left
                in_front = np.all(Xa[:, 2] > 0) and np.all((Xa @ alt.R.T + alt.t)[:, 2] > 0)
                if in_front:
                    ba, source = alt, "stereo_ro"
    extra = {"status": ba.status, "cost": ba.cost, "dof": int(inliers.sum()) - 5, "source": source}
    return ba.R, ba.t, extra, elapsed, elapsed


def run_pycolmap(scene, pl, pr, seed):
    """pycolmap's LO-RANSAC (max_error 1 px) and its refinement on its own inliers."""
    def ccam(K, size):
        return pycolmap.Camera(model="PINHOLE", width=int(size[0]), height=int(size[1]),
                               params=[float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])])

    c1, c2 = ccam(scene.K_left, scene.size_left), ccam(scene.K_right, scene.size_right)
    options = pycolmap.RANSACOptions()
    options.max_error = THRESHOLD_PX
    options.random_seed = int(seed) % (2**31)
    t0 = time.perf_counter()
    out = pycolmap.estimate_relative_pose(c1, pl, c2, pr, options)
    if out is None:
        elapsed = time.perf_counter() - t0
        return None, None, {"error": "no pose"}, elapsed, elapsed
    mask = np.asarray(out["inlier_mask"], bool).reshape(-1)
    refined = pycolmap.refine_relative_pose(out["cam2_from_cam1"], c1, pl, c2, pr, mask)
    pose = refined["cam2_from_cam1"] if refined else out["cam2_from_cam1"]
    elapsed = time.perf_counter() - t0
    return np.asarray(pose.rotation.matrix()), np.asarray(pose.translation), {"inliers": mask}, elapsed, elapsed


def check_poselib_convention():
    """PoseLib's relative pose against the truth of a noise-free unequal-camera scene (degrees).

    Returns the rotation and baseline errors of ``(pose.R, pose.t)`` read as
    ``X_right = R @ X_left + t``, and the rotation error of ``pose.R^T`` (large if the
    convention were the inverse).
    """
    s = make_scene("unequal_cameras", n=100, sigma_px=0.0, rng=1)
    pose, _ = poselib.estimate_relative_pose(s.pixels_left, s.pixels_right, poselib_camera(s.K_left, s.size_left),
                                             poselib_camera(s.K_right, s.size_right),
                                             {"max_epipolar_error": THRESHOLD_PX, "seed": 0}, {})
    R, t = np.asarray(pose.R), np.asarray(pose.t)
    return (float(np.rad2deg(rotation_angle(R, s.R_right_from_left))),
            float(np.rad2deg(direction_angle(t, s.t_right_from_left))),
            float(np.rad2deg(rotation_angle(R.T, s.R_right_from_left))))


# ---------------------------------------------------------------------------
# Trials and metrics


def pose_errors_deg(R, t, scene):
    """Rotation and baseline-direction errors in degrees; inf for a missing or non-finite pose."""
    if R is None or not np.all(np.isfinite(R)):
        return np.inf, np.inf
    rot = float(np.rad2deg(rotation_angle(R, scene.R_right_from_left)))
    if t is None or not np.all(np.isfinite(t)) or not np.linalg.norm(t) > 0:
        return rot, np.inf
    return rot, float(np.rad2deg(direction_angle(t, scene.t_right_from_left)))


DECOMPOSITION = ("resolved", "minus_false_positives", "true_inliers")


def decompose(scene, pl, pr, inliers, est, sigma, seed):
    """Where stereo_ro's error comes from (``--decompose``; untimed).

    ``relative_orientation`` (the solver stereo_ro's final stage calls) with stereo_ro's
    estimated sigma, on: ``resolved``, stereo_ro's returned inliers with equal weights
    (stereo_ro weights each by its posterior inlier probability); ``minus_false_positives``, the
    same without the accepted outliers; ``true_inliers``, the true inliers at sigma = 1 px
    (the solver's own accuracy; it equals the BA on clean data, ``bench_solver.py``).

    Returns
    -------
    dict
        name -> (rotation deg, baseline deg), and ``false_positives`` (count).
    """
    rays_l, jac_l = pinhole_rays(scene.K_left, pl)
    rays_r, jac_r = pinhole_rays(scene.K_right, pr)
    est = np.asarray(est, bool)
    sigma = sigma if np.isfinite(sigma) and sigma > 0 else sigma_of(scene.kind)
    out = {"false_positives": int(np.sum(est & ~inliers))}
    for name, mask, sig in (("resolved", est, sigma), ("minus_false_positives", est & inliers, sigma),
                            ("true_inliers", inliers, sigma_of(scene.kind))):
        if mask.sum() < 5:
            out[name] = (np.inf, np.inf)
            continue
        ro = relative_orientation(rays_l[mask], rays_r[mask], ray_jacobian_left=jac_l[mask],
                                  ray_jacobian_right=jac_r[mask], sigma_left=sig, sigma_right=sig, rng=seed)
        out[name] = pose_errors_deg(ro.R, ro.t, scene)
    return out


def run_trial(kind, n, outlier_pct, trial, methods, base_seed=0, cv_max_iters=CV_MAX_ITERS, with_decomposition=False,
              noise_ratio=1.0, score_model="none"):
    """Every method on one seeded problem.

    Returns
    -------
    dict
        ``seed``, ``tag``, ``n_inliers`` and per method a dict with ``rot``, ``trans``
        (degrees, inf when there is no pose), ``time`` and ``call_time`` (s), ``error``
        (exception or failure text, or None) and method-specific extras.
    """
    seed = trial_seed(kind, n, outlier_pct, trial, base_seed)
    tag = f"{kind} n={n} outliers={outlier_pct}% trial={trial} seed={seed}"
    scene, pl, pr, inliers = make_problem(kind, n, outlier_pct, seed, noise_ratio)
    scores = match_scores(score_model, inliers, seed)
    out = {"seed": seed, "tag": tag, "trial": trial, "n_inliers": int(inliers.sum()), "methods": {}}
    for method in methods:
        rec = {"rot": np.inf, "trans": np.inf, "time": np.nan, "call_time": np.nan, "error": None}
        try:
            if method == "stereo_ro":
                R, t, extra, tm, call = run_stereo_ro(scene, pl, pr, seed, scores)
            elif method in OPENCV_METHODS:
                R, t, extra, tm, call = run_opencv(method, scene, pl, pr, seed, cv_max_iters)
            elif method == "PoseLib":
                R, t, extra, tm, call = run_poselib(scene, pl, pr, seed)
            elif method == "pycolmap":
                R, t, extra, tm, call = run_pycolmap(scene, pl, pr, seed)
            elif method == "BA":
                ro = out["methods"].get("stereo_ro", {}).get("pose")
                R, t, extra, tm, call = run_ba(scene, pl, pr, inliers, ro)
            else:  # pragma: no cover - guarded by argparse
                raise ValueError(method)
        except Exception as exc:  # report, never hide: the benchmark goes on
            rec["error"] = f"raised {type(exc).__name__}: {str(exc).strip().splitlines()[-1] if str(exc).strip() else ''}"
            print(f"[{tag}] {method} {rec['error']}", file=sys.stderr, flush=True)
            traceback.print_exc(file=sys.stderr)
            out["methods"][method] = rec
            continue
        rec["rot"], rec["trans"] = pose_errors_deg(R, t, scene)
        rec["time"], rec["call_time"] = tm, call
        if method == "stereo_ro":
            rec["pose"] = (R, t)  # the BA's second start (not kept in --json)
        if extra.get("error"):
            rec["error"] = extra["error"]
        if "inliers" in extra and len(extra["inliers"]) == n:
            est = extra["inliers"]
            rec["recall"] = float(np.sum(est & inliers) / max(inliers.sum(), 1))
            rec["precision"] = float(np.sum(est & inliers) / max(est.sum(), 1))
        for key in ("status", "message", "sigma_px", "threshold_px", "timings", "samples", "iterations", "cost", "dof",
                    "stale", "source"):
            if key in extra:
                rec[key] = extra[key]
        if method == "stereo_ro" and with_decomposition:
            try:
                rec["decomposition"] = decompose(scene, pl, pr, inliers, extra["inliers"], extra["sigma_px"], seed)
            except Exception as exc:
                rec["decomposition_error"] = f"raised {type(exc).__name__}: {exc}"
                print(f"[{tag}] decomposition {rec['decomposition_error']}", file=sys.stderr, flush=True)
                traceback.print_exc(file=sys.stderr)
        out["methods"][method] = rec
    return out


def gross(rec):
    """A gross failure: no pose, rotation > 5 deg or baseline > 30 deg (NaN counts as failure)."""
    return not (rec["rot"] <= GROSS_ROT_DEG and rec["trans"] <= GROSS_TRANS_DEG)


def pose_auc(errors, thresholds=AUC_THRESHOLDS):
    """Area under the recall curve of ``errors`` up to each threshold, divided by it.

    The usual definition (SuperGlue, LoFTR): sort the errors, recall ``k / N`` at the
    ``k``-th error, trapezoidal area from 0 up to the threshold. Infinite or NaN errors
    never count as recalled.
    """
    e = np.asarray(errors, float)
    e = np.sort(np.where(np.isfinite(e), e, np.inf))
    recall = np.arange(1, len(e) + 1) / len(e)
    e = np.r_[0.0, e]
    recall = np.r_[0.0, recall]
    aucs = []
    for thr in thresholds:
        last = int(np.searchsorted(e, thr))
        x = np.r_[e[:last], thr]
        y = np.r_[recall[:last], recall[last - 1]]
        aucs.append(float(np.trapezoid(y, x) / thr))
    return aucs


def summarize(results, methods):
    """Per-method statistics of one setting."""
    stats = {}
    for m in methods:
        recs = [r["methods"][m] for r in results if m in r["methods"]]
        rot = np.array([x["rot"] for x in recs], float)
        trans = np.array([x["trans"] for x in recs], float)
        rot = np.where(np.isnan(rot), np.inf, rot)
        trans = np.where(np.isnan(trans), np.inf, trans)
        times = np.array([x["time"] for x in recs], float)
        calls = np.array([x["call_time"] for x in recs], float)
        st = {"rot": float(np.median(rot)), "trans": float(np.median(trans)), "rot_all": rot, "trans_all": trans,
              "auc": pose_auc(np.maximum(rot, trans)),
              "gross": int(sum(gross(x) for x in recs)), "trials": len(recs),
              "gross_all": np.array([gross(x) for x in recs], bool),
              "errors": int(sum(x["error"] is not None for x in recs)),
              "time": float(np.nanmedian(times)) if np.isfinite(times).any() else np.nan,
              "call_time": float(np.nanmedian(calls)) if np.isfinite(calls).any() else np.nan,
              "max_time": float(np.nanmax(times)) if np.isfinite(times).any() else np.nan}
        if np.isfinite(times).any():
            st["slowest_seed"] = results[int(np.nanargmax(times))]["seed"]
        for key in ("recall", "precision", "sigma_px", "threshold_px"):
            vals = [x[key] for x in recs if key in x]
            st[key] = float(np.median(vals)) if vals else np.nan
        if m == "stereo_ro":
            st["statuses"] = collections.Counter(x.get("status", "exception") for x in recs)
            stages = [x["timings"] for x in recs if x.get("timings")]
            keys = sorted({k for s in stages for k in s}, key=lambda k: (k == "total", k))
            st["stages"] = {k: float(np.median([s.get(k, 0.0) for s in stages])) for k in keys}
            st["samples"] = float(np.median([x["samples"] for x in recs if x.get("samples") is not None] or [np.nan]))
            st["stale"] = [r["seed"] for r in results if r["methods"].get(m, {}).get("stale")]
            dec = [x["decomposition"] for x in recs if "decomposition" in x]
            if dec:
                st["decomposition"] = {k: tuple(float(v) for v in np.median(np.array([d[k] for d in dec], float), axis=0))
                                       for k in DECOMPOSITION}
                st["decomposition"]["false_positives"] = float(np.median([d["false_positives"] for d in dec]))
                st["decomposition"]["trials"] = len(dec)
        if m == "BA":
            st["ba_converged"] = int(sum(x.get("status", 0) > 0 for x in recs))
            chi = [x["cost"] / x["dof"] for x in recs if x.get("dof", 0) > 0]
            st["chi2_dof"] = float(np.median(chi)) if chi else np.nan
        stats[m] = st
    return stats


def targets(stats):
    """The protocol's targets for one setting: dict of (value, holds) pairs (None when not measurable)."""
    ro = stats.get("stereo_ro")
    out = {}
    if ro is None:
        return out
    ba = stats.get("BA")
    if ba is not None:
        r = (_ratio(ro["rot"], ba["rot"]), _ratio(ro["trans"], ba["trans"]))
        out["ba"] = (r, bool(max(r) <= BA_RATIO_TARGET))
    refs = [m for m in REFERENCES if m in stats]
    if refs:
        best_rot = min(stats[m]["rot"] for m in refs)
        best_trans = min(stats[m]["trans"] for m in refs)
        r = (_ratio(ro["rot"], best_rot), _ratio(ro["trans"], best_trans))
        out["refs"] = (r, bool(ro["rot"] <= best_rot and ro["trans"] <= best_trans))
    out["gross"] = ((ro["gross"], ro["trials"]), bool(ro["gross"] <= GROSS_TARGET * ro["trials"]))
    if "USAC_MAGSAC" in stats:
        r = _ratio(ro["time"], stats["USAC_MAGSAC"]["time"])
        out["time"] = (r, bool(r <= TIME_TARGET))
    return out


def geomean_ratio(ours, theirs, draws=BOOTSTRAP_DRAWS, level=0.95):
    """Geometric mean over the trials of ``ours / theirs`` and its 95 % bootstrap interval.

    Per-trial ratios of errors on the same data (paired); a trial where either error is not
    finite is left out of the mean (it is counted as gross elsewhere), errors floored at
    1e-9 deg. Returns ``(geomean, lo, hi, trials used)``; seeded.
    """
    ours, theirs = np.asarray(ours, float), np.asarray(theirs, float)
    ok = np.isfinite(ours) & np.isfinite(theirs)
    if not ok.any():
        return np.nan, np.nan, np.nan, 0
    logs = np.log(np.maximum(ours[ok], 1e-9)) - np.log(np.maximum(theirs[ok], 1e-9))
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = logs[rng.integers(0, len(logs), size=(draws, len(logs)))].mean(axis=1)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return float(np.exp(logs.mean())), float(np.exp(lo)), float(np.exp(hi)), int(ok.sum())


def restated_targets(stats):
    """The restated protocol's targets for one setting (issue 15).

    ``limit``: the geometric mean of the per-trial ratio stereo_ro / limit (the ML pose, BA) at
    most ``GEOMEAN_LIMIT_TARGET``, rotation and baseline. Per reference: the geometric mean of
    the per-trial ratio stereo_ro / reference at most 1, or a tie (its 95 % bootstrap interval
    contains 1). ``gross``: stereo_ro's gross failures only in trials where the limit is gross.
    Returns {name: (values, verdict)} with verdict True, False or "tie".
    """
    ro = stats.get("stereo_ro")
    out = {}
    if ro is None:
        return out
    ba = stats.get("BA")
    if ba is not None:
        g = [geomean_ratio(ro[k], ba[k]) for k in ("rot_all", "trans_all")]
        out["limit"] = (g, bool(all(x[0] <= GEOMEAN_LIMIT_TARGET for x in g)))
        out["gross"] = (int(np.sum(ro["gross_all"] & ~ba["gross_all"])), bool(not np.any(ro["gross_all"] & ~ba["gross_all"])))
    for m in REFERENCES:
        if m not in stats:
            continue
        g = [geomean_ratio(ro[k], stats[m][k]) for k in ("rot_all", "trans_all")]
        if all(x[0] <= 1.0 for x in g):
            verdict = True
        elif all(x[0] <= 1.0 or x[1] <= 1.0 <= x[2] for x in g):
            verdict = "tie"
        else:
            verdict = False
        out[m] = (g, verdict)
    return out


def median_ratio_interval(ro, refs, draws=BOOTSTRAP_DRAWS, level=0.95):
    """95 % paired-bootstrap interval of stereo_ro's median error over the best of ``refs`` (or the BA's).

    The trials are resampled with replacement (the same trials for every method: the
    comparison is paired), and in each resample the ratio is taken against whichever
    reference has the lowest median there, as the target does. Returns
    ``((rot_lo, rot_hi), (trans_lo, trans_hi))``. An interval that contains 1 means that
    20 trials cannot tell the two apart (seeded: the same interval on every run).
    """
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    n = len(ro["rot_all"])
    if n == 0 or any(len(r["rot_all"]) != n for r in refs):
        return (np.nan, np.nan), (np.nan, np.nan)
    idx = rng.integers(0, n, size=(draws, n))
    out = []
    for key in ("rot_all", "trans_all"):
        ours = np.median(ro[key][idx], axis=1)
        best = np.min([np.median(r[key][idx], axis=1) for r in refs], axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(best > 0, ours / best, np.inf)
        a = (1.0 - level) / 2.0
        out.append(tuple(float(v) for v in np.quantile(ratio, [a, 1.0 - a])))
    return tuple(out)


def _paired_median_ratio(ours, ba):
    """Median over the trials of stereo_ro's error over the BA's on the same data (finite pairs only)."""
    ours, ba = np.asarray(ours, float), np.asarray(ba, float)
    ok = np.isfinite(ours) & np.isfinite(ba) & (ba > 0)
    return float(np.median(ours[ok] / ba[ok])) if ok.any() else np.nan


def _ratio(a, b):
    if not np.isfinite(a) and not np.isfinite(b):
        return np.nan
    return a / b if b > 0 else np.inf


# ---------------------------------------------------------------------------
# Output


def _f(x, digits=3):
    if x is None or (isinstance(x, float) and np.isnan(x)):
        return "n/a"
    if not np.isfinite(x):
        return "inf"
    return f"{x:.{digits}f}"


def _yes(ok):
    return "yes" if ok else "**NO**"


def setting_rows(kind, n, outlier_pct, stats, methods):
    rows = []
    for m in methods:
        st = stats[m]
        rows.append([kind, n, outlier_pct, m, _f(st["rot"], 4), _f(st["trans"], 4)]
                    + [_f(a, 3) for a in st["auc"]]
                    + [f"{st['gross']}/{st['trials']}", st["errors"], _f(1e3 * st["time"], 1),
                       _f(1e3 * st["call_time"], 1), _f(st["recall"], 3), _f(st["precision"], 3)])
    return rows


METHOD_HEADER = ["scene", "n", "out %", "method", "rot", "base", "AUC@1", "AUC@2", "AUC@5", "gross", "no pose",
                 "ms", "call ms", "inlier recall", "inlier precision"]


def report(settings, methods, args, elapsed, problems, convention, environment):
    lines = ["# stereo_ro robust estimation benchmark", ""] + environment + [""]
    lines += [f"Settings: kinds {' '.join(args.kinds)}; n {' '.join(map(str, args.sizes))}; outliers "
              f"{' '.join(map(str, args.outliers))} %; sigma {SIGMA_PX} px (object_orbit: its own n, outliers "
              f"and sigma, {KIND_SETTINGS['object_orbit']}); {args.trials} trials each"
              f"{' (trial ids ' + ' '.join(map(str, args.trial_ids)) + ')' if args.trial_ids else ''}; base seed "
              f"{args.seed}; OpenCV maxIters {args.cv_max_iters}"
              f"{'' if args.noise_ratio == 1.0 else f'; two noise scales {args.noise_ratio:g}x apart, half the points each (same RMS); the limit (BA column) is the weighted solve with the true sigmas'}"
              f"{'' if args.scores == 'none' else f'; stereo_ro gets ratio scores of the {args.scores} model (SCORE_QUANTILES: PROSAC sampling), the other methods none'}.",
              ""]
    if convention is not None:
        lines += [f"PoseLib convention check (noise-free unequal_cameras scene, seed 1): reading `pose.R, pose.t` as "
                  f"`X_right = R @ X_left + t` gives errors {convention[0]:.2e} / {convention[1]:.2e} deg (rotation / "
                  f"baseline); `pose.R^T` would be {convention[2]:.2f} deg off.", ""]
    lines += ["## Per setting", "",
              "rot, base: median rotation and baseline-direction errors (degrees; a missing pose counts as "
              "infinite). AUC@k: area under the recall curve of max(rot, base) up to k degrees, normalised. "
              f"gross: rotation > {GROSS_ROT_DEG:g} deg or baseline > {GROSS_TRANS_DEG:g} deg or no pose. no pose: "
              "trials where the method raised or returned no pose (also counted as gross). ms: median time per "
              "pair (stereo_ro: pinhole_rays + estimate_relative_orientation; OpenCV: findEssentialMat + "
              "recoverPose; PoseLib: estimate_relative_pose; BA: on the true inliers from the truth); call ms: "
              "the whole call, for OpenCV with opencv_ref's per-camera undistortion and validity checks. inlier "
              "recall / precision: medians against the true inliers.", ""]
    by_kind = collections.defaultdict(list)
    for s in settings:
        by_kind[s["kind"]].append(s)
    for kind, group in by_kind.items():
        lines += [f"### {kind}", ""]
        rows = []
        for s in group:
            rows += setting_rows(kind, s["n"], s["outliers"], s["stats"], methods)
        lines += markdown_table(METHOD_HEADER, rows) + [""]

    if "stereo_ro" in methods:
        lines += ["## stereo_ro diagnostics", "",
                  "statuses: counts of `RobustResult.status`; sigma: median estimated noise (true 1 px); samples: "
                  "median five-pair samples drawn; stages: median ms of `diagnostics['timings']`; max ms with the "
                  "seed of the slowest trial; cut px: median final inlier cut on the Sampson distance "
                  "(`threshold_px`, where the posterior inlier probability is 1/2); stale: trials whose returned pose "
                  "was solved on a different number of pairs than the returned inliers "
                  "(`len(solution.depths) != inliers.sum()`, a consistency check), with up to 3 seeds.", ""]
        rows = []
        for s in settings:
            st = s["stats"]["stereo_ro"]
            statuses = ", ".join(f"{k} {v}" for k, v in sorted(st["statuses"].items(), key=lambda kv: -kv[1]))
            stages = ", ".join(f"{k} {1e3 * v:.1f}" for k, v in st["stages"].items())
            stale = st["stale"]
            stale_txt = f"{len(stale)}" + (f" ({', '.join(map(str, stale[:3]))}{', ...' if len(stale) > 3 else ''})"
                                           if stale else "")
            rows.append([s["kind"], s["n"], s["outliers"], statuses, _f(st["sigma_px"], 3),
                         _f(st.get("threshold_px", np.nan), 2), _f(st["samples"], 0), stages, f"{_f(1e3 * st['max_time'], 1)} ({st.get('slowest_seed', '')})", stale_txt])
        lines += markdown_table(["scene", "n", "out %", "statuses", "sigma px", "cut px", "samples", "stages ms",
                                 "max ms (seed)", "stale"], rows) + [""]

    if any("decomposition" in s["stats"].get("stereo_ro", {}) for s in settings):
        lines += ["## Where stereo_ro's error comes from (--decompose)", "",
                  "Median errors (rotation / baseline, degrees) and their ratio to the BA's. stereo_ro: as above. "
                  "Then `relative_orientation` (the solver of stereo_ro's final stage) at stereo_ro's sigma on: "
                  "re-solved, stereo_ro's returned inliers; minus FP, those without the accepted outliers; "
                  "true inliers, the true inliers at sigma = 1 px. FP: median accepted outliers per pair.", ""]
        rows = []
        for s in settings:
            st, ba = s["stats"]["stereo_ro"], s["stats"].get("BA")
            d = st.get("decomposition")
            if d is None:
                continue

            def cell(rot, trans):
                if ba is None:
                    return f"{_f(rot, 4)} / {_f(trans, 4)}"
                return (f"{_f(rot, 4)} / {_f(trans, 4)} ({_f(_ratio(rot, ba['rot']), 2)} / "
                        f"{_f(_ratio(trans, ba['trans']), 2)})")
            rows.append([s["kind"], s["n"], s["outliers"], cell(st["rot"], st["trans"])]
                        + [cell(*d[k]) for k in DECOMPOSITION]
                        + [f"{_f(ba['rot'], 4)} / {_f(ba['trans'], 4)}" if ba else "n/a", _f(d["false_positives"], 0),
                           len(st["stale"])])
        lines += markdown_table(["scene", "n", "out %", "stereo_ro", "re-solved", "minus FP", "true inliers", "BA",
                                 "FP", "stale"], rows) + [""]

    if "stereo_ro" in methods:
        lines += ["## Targets", "",
                  f"BA: stereo_ro median error / BA median error, rotation / baseline (target <= {BA_RATIO_TARGET}). "
                  "refs: stereo_ro median error / the best median error of "
                  f"{', '.join(m for m in REFERENCES if m in methods)} (each error separately; target <= 1). "
                  f"gross: stereo_ro gross failures (target <= {GROSS_TARGET * 20:g} in 20). time: stereo_ro median "
                  f"time / USAC_MAGSAC median time (target <= {TIME_TARGET:g}; goal 1). The intervals: seeded "
                  "paired bootstrap over the trials (95 %); per-trial median: the median over the trials of "
                  "stereo_ro's error over the BA's on the same data.", ""]
        rows, held = [], collections.Counter()
        for s in settings:
            tg = s["targets"]
            row = [s["kind"], s["n"], s["outliers"]]
            for key in ("ba", "refs"):
                if key in tg:
                    (a, b), ok = tg[key]
                    row += [f"{_f(a, 2)} / {_f(b, 2)}", _yes(ok)]
                    held[key] += ok
                else:
                    row += ["n/a", "n/a"]
                if key == "ba":
                    if "ba" not in tg:
                        row.append("n/a")
                    else:
                        ro_st, ba_st = s["stats"]["stereo_ro"], s["stats"]["BA"]
                        (rl, rh), (tl, th) = median_ratio_interval(ro_st, [ba_st])
                        paired = [_paired_median_ratio(ro_st[k], ba_st[k]) for k in ("rot_all", "trans_all")]
                        row.append(f"{_f(rl, 2)}-{_f(rh, 2)} / {_f(tl, 2)}-{_f(th, 2)}; "
                                   f"{_f(paired[0], 2)} / {_f(paired[1], 2)}")
                        held["ba_reach"] += bool(not tg["ba"][1] and rl <= BA_RATIO_TARGET and tl <= BA_RATIO_TARGET)
                if key == "refs":
                    if "refs" not in tg:
                        row.append("n/a")
                    else:
                        refs = [s["stats"][m] for m in REFERENCES if m in s["stats"]]
                        (rl, rh), (tl, th) = median_ratio_interval(s["stats"]["stereo_ro"], refs)
                        row.append(f"{_f(rl, 3)}-{_f(rh, 3)} / {_f(tl, 3)}-{_f(th, 3)}")
                        # A miss whose interval reaches TIE_RATIO in both errors: the trials
                        # cannot tell stereo_ro from the best reference to 1 %.
                        held["refs_tie"] += bool(not tg["refs"][1] and rl <= TIE_RATIO and tl <= TIE_RATIO)
            (g, tr), ok = tg["gross"]
            row += [f"{g}/{tr}", _yes(ok)]
            held["gross"] += ok
            if "time" in tg:
                r, ok = tg["time"]
                row += [_f(r, 2), _yes(ok)]
                held["time"] += ok
                held["time1"] += bool(r <= 1.0)
            else:
                row += ["n/a", "n/a"]
            allok = all(v[1] for v in tg.values())
            held["all"] += allok
            row.append(_yes(allok))
            rows.append(row)
        lines += markdown_table(["scene", "n", "out %", "BA ratio", "<= 1.2",
                                 "BA ratio 95 % interval; per-trial median", "refs ratio", "<= best",
                                 "refs ratio 95 % interval", "gross",
                                 "<= 1/20", "time / MAGSAC", "<= 2", "all"], rows)
        k = len(settings)
        lines += ["", f"**Targets held in {k} settings: BA ratio {held['ba']}/{k} (of the misses {held['ba_reach']} "
                      f"with a 95 % interval reaching {BA_RATIO_TARGET}), no worse than the best reference "
                      f"{held['refs']}/{k} (of the misses {held['refs_tie']} with a 95 % interval reaching {TIE_RATIO}: a tie), "
                      f"gross failures {held['gross']}/{k}, time <= 2x USAC_MAGSAC "
                      f"{held['time']}/{k} (<= 1x: {held['time1']}/{k}); all four {held['all']}/{k}.**", ""]

    if "stereo_ro" in methods and "BA" in methods:
        refs = [m for m in REFERENCES if m in methods]
        lines += ["## Targets, restated (issue 15)", "",
                  "limit: the geometric mean over the trials of stereo_ro's error over the limit's on the same data "
                  "(the limit: the maximum-likelihood pose, the BA on the true inliers from the truth, or from "
                  "stereo_ro's answer where that ends lower with every point in front), rotation / baseline, with "
                  f"the 95 % bootstrap intervals (target <= {GEOMEAN_LIMIT_TARGET}). Per reference: the geometric "
                  "mean of stereo_ro's error over the reference's, trial by trial (target <= 1, or a tie: the "
                  "interval contains 1). gross: stereo_ro's gross failures in trials where the limit is not gross "
                  "(target 0).", ""]
        rows, held = [], collections.Counter()
        for s_ in settings:
            tg = restated_targets(s_["stats"])
            if "limit" not in tg:
                continue
            g, ok = tg["limit"]
            row = [s_["kind"], s_["n"], s_["outliers"],
                   f"{_f(g[0][0], 2)} ({_f(g[0][1], 2)}-{_f(g[0][2], 2)}) / {_f(g[1][0], 2)} ({_f(g[1][1], 2)}-"
                   f"{_f(g[1][2], 2)})", _yes(ok)]
            held["limit"] += ok
            for m in refs:
                if m not in tg:
                    row.append("n/a")
                    continue
                g, verdict = tg[m]
                word = {True: "yes", "tie": "tie", False: "**NO**"}[verdict]
                row.append(f"{_f(g[0][0], 2)} / {_f(g[1][0], 2)} {word}")
                held[m] += verdict is not False
            row += [str(tg["gross"][0]), _yes(tg["gross"][1])]
            held["gross"] += tg["gross"][1]
            rows.append(row)
        lines += markdown_table(["scene", "n", "out %", "limit: geomean (95 %) rot / base", f"<= {GEOMEAN_LIMIT_TARGET}"]
                                + [f"vs {m}" for m in refs] + ["gross where the limit is not", "0"], rows)
        k = len(rows)
        lines += ["", f"**Restated targets held in {k} settings: limit {held['limit']}/{k}; "
                  + "; ".join(f"no worse than {m} (or a tie) {held[m]}/{k}" for m in refs)
                  + f"; gross {held['gross']}/{k}.**", ""]

    lines += ["## Problems", "",
              "Exceptions and missing poses of every method, and every stereo_ro gross failure or status other "
              f"than {' / '.join(USABLE)} (counted in the diagnostics table), with the seed of the trial.", ""]
    lines += [f"- {p}" for p in problems] if problems else ["None."]
    lines += ["", f"Total benchmark time: {elapsed:.0f} s."]
    return lines


def problems_of(results, methods):
    out = []
    for r in results:
        for m in methods:
            rec = r["methods"].get(m)
            if rec is None:
                continue
            if rec["error"] is not None:
                out.append(f"{r['tag']}: {m}: {rec['error']}")
            if m == "stereo_ro" and (gross(rec) or rec.get("status", "ok") not in USABLE) and rec["error"] is None:
                out.append(f"{r['tag']}: stereo_ro status {rec.get('status')!r}"
                           f"{' GROSS' if gross(rec) else ''}: errors {_f(rec['rot'], 3)} / {_f(rec['trans'], 3)} deg, "
                           f"{1e3 * rec['time']:.1f} ms; {rec.get('message', '')}")
    return out


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return None  # inlier masks: not kept
    if isinstance(obj, (np.floating, float)):
        return float(obj) if np.isfinite(obj) else str(float(obj))
    if isinstance(obj, (np.integer,)):
        return int(obj)
    return obj


def warm_up(methods):
    """One untimed run of every method (imports, caches, first-call costs)."""
    run_trial("general", 200, 30, 0, methods, base_seed=987654)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=40, help="trials per setting (default 40)")
    parser.add_argument("--trial-ids", nargs="+", type=int,
                        help="run only these trial indices (0-based; overrides --trials)")
    parser.add_argument("--kinds", nargs="+", choices=SCENE_KINDS, default=list(DEFAULT_KINDS))
    parser.add_argument("--outliers", nargs="+", type=int, default=None,
                        help="outlier percentages (default 0 30 50 70; object_orbit: 0 20)")
    parser.add_argument("--sizes", nargs="+", type=int, default=None,
                        help="correspondences per pair, outliers included (default 200 1000; object_orbit: 60 150)")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    parser.add_argument("--cv-max-iters", type=int, default=CV_MAX_ITERS,
                        help="OpenCV maxIters (default 1000, OpenCV's default)")
    parser.add_argument("--json", help="also write the per-trial records to this file")
    parser.add_argument("--decompose", action="store_true",
                        help="also solve (untimed) on stereo_ro's inliers, without its false positives and on the "
                             "true inliers, to split its error into inlier selection and solver")
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: every kind, n = 200, outliers 0 and 70 %%, 2 trials")
    parser.add_argument("--noise-ratio", type=float, default=1.0,
                        help="two noise scales this far apart, half the points each, of the kind's RMS "
                             "(default 1: one Gaussian scale); the limit is then the weighted solve with "
                             "each inlier's true sigma")
    parser.add_argument("--scores", choices=["none", *SCORE_QUANTILES], default="none",
                        help="give stereo_ro each pair's ratio score, drawn from the real matches' measured "
                             "distribution for inliers and outliers (SCORE_QUANTILES): PROSAC sampling; the "
                             "other methods get none (default: none, uniform sampling)")
    args = parser.parse_args(argv)
    explicit = {"sizes": args.sizes is not None, "outliers": args.outliers is not None}
    args.sizes = list(DEFAULT_SIZES) if args.sizes is None else args.sizes
    args.outliers = list(DEFAULT_OUTLIERS) if args.outliers is None else args.outliers
    if args.quick:
        args.trials = 2
        args.sizes = args.sizes if explicit["sizes"] else [200]
        args.outliers = args.outliers if explicit["outliers"] else [0, 70]
    trial_ids = list(args.trial_ids) if args.trial_ids else list(range(args.trials))
    args.trials = len(trial_ids)
    methods = [m for m in METHODS if m in args.methods]
    if poselib is None and "PoseLib" in methods:
        print("PoseLib is not installed: its rows are left out", file=sys.stderr)
        methods.remove("PoseLib")
    if pycolmap is None and "pycolmap" in methods:
        print("pycolmap is not installed: its rows are left out", file=sys.stderr)
        methods.remove("pycolmap")

    # Date, commit and load at the start: the code under test is the one imported now.
    environment = environment_lines()
    t_start = time.perf_counter()
    convention = check_poselib_convention() if "PoseLib" in methods else None
    warm_up(methods)
    settings, problems, records = [], [], []
    def grid(kind):
        """The (n, outlier %) settings of a kind: its own unless --sizes / --outliers were given."""
        own = KIND_SETTINGS.get(kind, {})
        sizes = args.sizes if explicit["sizes"] or "sizes" not in own else list(own["sizes"])
        outliers = args.outliers if explicit["outliers"] or "outliers" not in own else list(own["outliers"])
        if args.quick and "sizes" in own and not explicit["sizes"]:
            sizes = sizes[:1]
        return [(n, o) for n in sizes for o in outliers]

    total = sum(len(grid(kind)) for kind in args.kinds)
    for kind in args.kinds:
        for n, outlier_pct in grid(kind):
            if True:
                t0 = time.perf_counter()
                results = [run_trial(kind, n, outlier_pct, k, methods, args.seed, args.cv_max_iters, args.decompose,
                                     args.noise_ratio, args.scores) for k in trial_ids]
                stats = summarize(results, methods)
                settings.append({"kind": kind, "n": n, "outliers": outlier_pct, "stats": stats,
                                 "targets": targets(stats)})
                problems += problems_of(results, methods)
                records += results
                done = len(settings)
                spent = time.perf_counter() - t_start
                msg = ""
                if "stereo_ro" in stats:
                    ro = stats["stereo_ro"]
                    msg = (f" stereo_ro {ro['rot']:.3f}/{ro['trans']:.3f} deg gross {ro['gross']} "
                           f"{1e3 * ro['time']:.0f} ms")
                print(f"[{done}/{total}] {kind:>15s} n={n:<5d} out={outlier_pct:>2d}% {args.trials} trials in "
                      f"{time.perf_counter() - t0:6.1f} s{msg}; ETA {spent / done * (total - done):5.0f} s",
                      file=sys.stderr, flush=True)
    elapsed = time.perf_counter() - t_start
    print("\n".join(report(settings, methods, args, elapsed, problems, convention, environment)))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(_jsonable({"args": vars(args), "settings": [{k: v for k, v in s.items()} for s in settings],
                                 "trials": records}), fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
