"""Benchmark of ``stereo_ro.relative_orientation``: accuracy against bundle adjustment, global minimum, speed.

Everything is synthetic and seeded (``stereo_ro.scene.make_scene``); nothing is read or
written except the markdown tables printed to stdout (progress goes to stderr).

Sections
--------
accuracy
    For every scene kind, number of rays and pixel noise: median rotation and
    baseline-direction errors of a two-view bundle adjustment started from the truth
    (the accuracy limit), of ``relative_orientation`` with the default ``"exact"``
    weighting and with Horn's ``"paper"`` weighting, their ratios to the bundle
    adjustment (target: <= 1.10), and OpenCV / PoseLib as references. Each trial also
    checks that the default call found the global minimum, by comparing it with a call
    that runs 200 starts, and classifies its answer by a second bundle adjustment
    started from it: the same minimum as the truth's, a lower one (ambiguous data), a
    higher one (a missed global minimum) or a wrong member of the solution family.
speed
    Median time of a full ``relative_orientation`` call on 1000 clean rays against
    ``cv2.findEssentialMat`` (RANSAC) + ``cv2.recoverPose`` on the same points, single
    threaded (target: ratio <= 0.25), and a scaling table over the number of rays.

Usage
-----
    python scripts/bench_solver.py                 # the full protocol (20 trials)
    python scripts/bench_solver.py --quick         # a smoke run of a few seconds
    python scripts/bench_solver.py --trials 5 --kinds general forward --sizes 100 500
"""

from __future__ import annotations

import os

# Single-threaded BLAS for a fair timing: this has to happen before NumPy is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import inspect  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402

import stereo_ro  # noqa: E402
from stereo_ro import relative_orientation  # noqa: E402
from stereo_ro.bundle import two_view_bundle_adjustment  # noqa: E402
from stereo_ro.geometry import direction_angle, rotation_angle  # noqa: E402
from stereo_ro.scene import SCENE_KINDS, make_scene, pinhole_rays  # noqa: E402

try:  # PoseLib is an optional reference (the "bench" extra).
    import poselib
except ImportError:  # pragma: no cover - depends on the environment
    poselib = None

cv2.setNumThreads(1)

DEFAULT_KINDS = ("general", "sideways", "forward", "near_planar", "narrow_field")
DEFAULT_SIZES = (100, 500, 2000)
DEFAULT_SIGMAS = (0.5, 1.0)
SCALING_SIZES = (100, 300, 1000, 3000, 10000)
RATIO_TARGET = 1.10  # stereo_ro median error / bundle-adjustment median error
SPEED_TARGET = 0.25  # stereo_ro time / OpenCV time
_SIGNATURE = inspect.signature(relative_orientation).parameters
DEFAULT_STARTS = _SIGNATURE["starts"].default
DEFAULT_MAX_STARTS = _SIGNATURE["max_starts"].default
GLOBAL_STARTS = 200  # starts of the reference call of the global-minimum check
COST_RTOL = 1e-9  # same minimum: relative cost difference below this ...
POSE_ATOL = 1e-7  # ... or rotation and baseline within this many radians
ML_RTOL = 1e-7  # two bundle-adjustment minima differ when their chi-square values differ by more
RANSAC_THRESHOLD_PX = 1.0
RANSAC_PROB = 0.999


# ---------------------------------------------------------------------------
# The estimators under test and the references


def trial_seed(kind, n, sigma_px, trial, base=0):
    """Reproducible 32-bit seed of one scene, independent of which settings are run."""
    key = [base, SCENE_KINDS.index(kind), int(n), int(round(1000 * sigma_px)), int(trial)]
    return int(np.random.SeedSequence(key).generate_state(1)[0])


def solve(scene, weighting="exact", rng=0, **options):
    """``relative_orientation`` on a scene's rays with its pixel noise and ray Jacobians.

    ``options`` (such as ``starts``) override the library's defaults, which are what is measured.
    """
    return relative_orientation(
        scene.rays_left, scene.rays_right, sigma_left=scene.sigma_px, sigma_right=scene.sigma_px,
        ray_jacobian_left=scene.ray_jacobian_left, ray_jacobian_right=scene.ray_jacobian_right,
        rng=rng, weighting=weighting, **options,
    )


def solve_from_pixels(scene, rng=0):
    """A full default ``relative_orientation`` call from pixels, as timed against OpenCV.

    Includes turning pixels into unit rays and their Jacobians (the work OpenCV does
    when it normalises the points with ``K``).
    """
    rays_l, jac_l = pinhole_rays(scene.K_left, scene.pixels_left)
    rays_r, jac_r = pinhole_rays(scene.K_right, scene.pixels_right)
    return relative_orientation(rays_l, rays_r, sigma_left=scene.sigma_px, sigma_right=scene.sigma_px,
                                ray_jacobian_left=jac_l, ray_jacobian_right=jac_r, rng=rng)


def opencv_pose(scene, threshold_px=RANSAC_THRESHOLD_PX, seed=0):
    """``cv2.findEssentialMat`` (RANSAC) + ``cv2.recoverPose``; ``(R, t)`` or None on failure.

    Scenes with two different cameras are passed as normalised image points with an
    identity camera matrix and the threshold divided by the mean focal length.
    """
    cv2.setRNGSeed(int(seed) % (2**31))
    pl, pr, K = scene.pixels_left, scene.pixels_right, scene.K_left
    if not np.allclose(scene.K_left, scene.K_right):
        pl = project_normalized(scene.K_left, pl)
        pr = project_normalized(scene.K_right, pr)
        threshold_px = threshold_px / (0.5 * (scene.K_left[0, 0] + scene.K_right[0, 0]))
        K = np.eye(3)
    E, mask = cv2.findEssentialMat(pl, pr, K, method=cv2.RANSAC, prob=RANSAC_PROB, threshold=threshold_px)
    if E is None or E.shape[0] < 3:
        return None
    _, R, t, _, _ = cv2.recoverPose(E[:3], pl, pr, K, mask=mask, distanceThresh=1e9)
    return R, t.ravel()


def project_normalized(K, pixels):
    """Normalised image coordinates ``(K^-1 (u, v, 1))[:2]`` of pixels (N, 2)."""
    x = np.c_[pixels, np.ones(len(pixels))] @ np.linalg.inv(K).T
    return np.ascontiguousarray(x[:, :2] / x[:, 2:3])


def _poselib_camera(K, size):
    return {"model": "PINHOLE", "width": int(size[0]), "height": int(size[1]),
            "params": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])]}


def poselib_pose(scene, threshold_px=RANSAC_THRESHOLD_PX, seed=0):
    """``poselib.estimate_relative_pose`` (LO-RANSAC + refinement); ``(R, t)``.

    RANSAC options: ``max_epipolar_error = threshold_px``, ``success_prob = 0.999``,
    the given seed; everything else at PoseLib's defaults.
    """
    ransac = {"max_epipolar_error": float(threshold_px), "success_prob": RANSAC_PROB, "seed": int(seed) % (2**31)}
    pose, _ = poselib.estimate_relative_pose(
        scene.pixels_left, scene.pixels_right, _poselib_camera(scene.K_left, scene.size_left),
        _poselib_camera(scene.K_right, scene.size_right), ransac, {})
    return np.asarray(pose.R), np.asarray(pose.t)


def pose_errors_deg(R, t, scene):
    """Rotation and baseline-direction errors in degrees against the scene's truth."""
    return (float(np.rad2deg(rotation_angle(R, scene.R_right_from_left))),
            float(np.rad2deg(direction_angle(t, scene.t_right_from_left))))


def same_minimum(a, b):
    """Whether two ``relative_orientation`` results are the same minimum (cost or pose)."""
    if abs(a.cost - b.cost) <= COST_RTOL * max(abs(b.cost), 1e-300):
        return True
    return bool(rotation_angle(a.R, b.R) < POSE_ATOL and direction_angle(a.t, b.t) < POSE_ATOL)


# ---------------------------------------------------------------------------
# Accuracy and global minimum


def classify_against_ba(scene, ro, ba, rtol=ML_RTOL):
    """Which minimum of the reprojection error ``ro`` sits in, relative to the BA from the truth.

    A second bundle adjustment starts from ``ro``'s pose and points; comparing its
    chi-square with that of the bundle adjustment started from the truth tells whether
    ``ro`` is in the same basin, in a lower one (the maximum-likelihood estimate itself
    is away from the truth: the data are ambiguous, and the BA from the truth is an
    optimistic limit) or in a higher one (``relative_orientation`` returned a local
    minimum, which the 200-start check cannot see when the search never reaches the
    better basin).

    Parameters
    ----------
    scene : Scene
    ro : RelativeOrientation
    ba : TwoViewBundleAdjustment
        Started from the truth.
    rtol : float
        Relative chi-square difference that separates two minima.

    Returns
    -------
    label : {"same", "ambiguous", "missed", "cheirality"}
        ``"cheirality"``: fewer than half the points lie in front of both cameras (a
        wrong member of the 8-fold family, with the same cost as the right one).
    ba_from_ro : TwoViewBundleAdjustment or None
        None for ``"cheirality"``.
    """
    if np.mean(np.all(ro.depths > 0, axis=1)) < 0.5:
        return "cheirality", None
    X = np.array(ro.points, dtype=np.float64)
    far = ~np.all(np.isfinite(X), axis=1) | (X[:, 2] <= 1e-9)
    X[far] = scene.rays_left[far] * 1e6  # no parallax: start at (nearly) infinity
    ba_ro = two_view_bundle_adjustment(scene.pixels_left, scene.pixels_right, scene.K_left, scene.K_right,
                                       ro.R, ro.t, X, sigma_px=scene.sigma_px)
    if ba_ro.cost < ba.cost * (1.0 - rtol):
        return "ambiguous", ba_ro
    if ba_ro.cost > ba.cost * (1.0 + rtol):
        return "missed", ba_ro
    return "same", ba_ro


def run_trial(kind, n, sigma_px, trial, base_seed=0):
    """One seeded scene: errors of every estimator and the global-minimum checks.

    Returns
    -------
    dict
        ``errors``: method -> (rotation deg, baseline deg) or None, for ``ba`` (from the
        truth), ``ml`` (the lower of the BA from the truth and the BA from stereo_ro's
        answer), ``exact``, ``paper``, ``opencv``, ``poselib``; ``global``: weighting ->
        dict with ``found`` (bool), ``cost``, ``best_cost``; ``basin``: label of
        :func:`classify_against_ba`; ``time_ms``: wall time of the default exact call;
        ``families``; ``ba``; ``problems``: list of strings.
    """
    seed = trial_seed(kind, n, sigma_px, trial, base_seed)
    scene = make_scene(kind, n=n, sigma_px=sigma_px, rng=seed)
    tag = f"{kind} n={n} sigma={sigma_px} trial={trial} scene seed={seed}"
    out = {"errors": {}, "global": {}, "basin": None, "time_ms": np.nan, "families": np.nan, "problems": [],
           "seed": seed}

    ba = two_view_bundle_adjustment(scene.pixels_left, scene.pixels_right, scene.K_left, scene.K_right,
                                    scene.R_right_from_left, scene.t_right_from_left, scene.points_left,
                                    sigma_px=sigma_px)
    out["errors"]["ba"] = out["errors"]["ml"] = pose_errors_deg(ba.R, ba.t, scene)
    out["ba"] = ba
    if ba.status <= 0:
        out["problems"].append(f"{tag}: bundle adjustment did not converge (status {ba.status})")

    for weighting in ("exact", "paper"):
        try:
            t0 = time.perf_counter()
            default = solve(scene, weighting, rng=seed)
            elapsed = time.perf_counter() - t0
            best = solve(scene, weighting, rng=seed + 1, starts=GLOBAL_STARTS, max_starts=GLOBAL_STARTS)
        except Exception as exc:  # report, never hide: the benchmark goes on
            out["errors"][weighting] = None
            out["problems"].append(f"{tag}: relative_orientation(weighting={weighting!r}) raised "
                                   f"{type(exc).__name__}: {exc}")
            traceback.print_exc(file=sys.stderr)
            continue
        err = out["errors"][weighting] = pose_errors_deg(default.R, default.t, scene)
        found = default.cost <= best.cost or same_minimum(default, best)
        out["global"][weighting] = {"found": found, "cost": default.cost, "best_cost": best.cost}
        if not found:
            best_err = pose_errors_deg(best.R, best.t, scene)
            out["problems"].append(
                f"{tag}: weighting={weighting!r}, rng={seed}: default cost {default.cost:.10g} > "
                f"{GLOBAL_STARTS}-start cost {best.cost:.10g} (rng={seed + 1}); errors (rot / base deg) "
                f"{err[0]:.4f} / {err[1]:.4f} vs {best_err[0]:.4f} / {best_err[1]:.4f}")
        if weighting != "exact":
            continue
        out["time_ms"] = 1e3 * elapsed
        out["families"] = len(default.minima)
        basin, ba_ro = classify_against_ba(scene, default, ba)
        out["basin"] = basin
        if basin == "ambiguous":
            out["errors"]["ml"] = pose_errors_deg(ba_ro.R, ba_ro.t, scene)
        elif basin == "missed":
            out["problems"].append(
                f"{tag}: rng={seed}: stereo_ro (exact) is in a higher minimum of the reprojection error than "
                f"the truth's (BA chi2 {ba_ro.cost:.6g} from its answer vs {ba.cost:.6g} from the truth); "
                f"errors (rot / base deg) {err[0]:.4f} / {err[1]:.4f} vs BA {out['errors']['ba'][0]:.4f} / "
                f"{out['errors']['ba'][1]:.4f}")
        elif basin == "cheirality":
            out["problems"].append(
                f"{tag}: rng={seed}: stereo_ro (exact) returned a pose with fewer than half the points in front "
                f"of both cameras ({int(np.sum(np.all(default.depths > 0, axis=1)))} of {n}); errors "
                f"(rot / base deg) {err[0]:.4f} / {err[1]:.4f}, cost {default.cost:.10g}")

    for name, estimator in (("opencv", opencv_pose), ("poselib", poselib_pose if poselib else None)):
        if estimator is None:
            continue
        try:
            pose = estimator(scene, seed=seed)
        except Exception as exc:
            pose = None
            out["problems"].append(f"{tag}: {name} raised {type(exc).__name__}: {exc}")
        out["errors"][name] = None if pose is None else pose_errors_deg(*pose, scene)
    return out


def _median_errors(trials, method):
    errs = np.array([t["errors"][method] for t in trials if t["errors"].get(method) is not None])
    if len(errs) == 0:
        return np.nan, np.nan
    return float(np.median(errs[:, 0])), float(np.median(errs[:, 1]))


def accuracy_benchmark(kinds, sizes, sigmas, trials, base_seed=0):
    """Run every setting; return one summary row (dict) per setting and the problems found."""
    rows, problems = [], []
    for kind in kinds:
        for n in sizes:
            for sigma_px in sigmas:
                t0 = time.perf_counter()
                results = [run_trial(kind, n, sigma_px, k, base_seed) for k in range(trials)]
                row = {"kind": kind, "n": n, "sigma": sigma_px, "trials": trials}
                for method in ("ba", "ml", "exact", "paper", "opencv", "poselib"):
                    row[method] = _median_errors(results, method)
                for weighting in ("exact", "paper"):
                    checks = [r["global"][weighting] for r in results if weighting in r["global"]]
                    row[f"global_{weighting}"] = (sum(c["found"] for c in checks), len(checks))
                for label in ("same", "ambiguous", "missed", "cheirality"):
                    row[label] = sum(r["basin"] == label for r in results)
                times = np.array([r["time_ms"] for r in results])
                row["time_ms"] = (float(np.nanmedian(times)), float(np.nanmax(times)))
                row["slowest_seed"] = results[int(np.nanargmax(times))]["seed"]
                row["families"] = float(np.nanmedian([r["families"] for r in results]))
                row["ba_converged"] = sum(r["ba"].status > 0 for r in results)
                for r in results:
                    problems.extend(r["problems"])
                rows.append(row)
                print(f"[accuracy] {kind:>12s} n={n:<5d} sigma={sigma_px:<4} {trials} trials "
                      f"in {time.perf_counter() - t0:6.1f} s", file=sys.stderr, flush=True)
    return rows, problems


def _ratio(a, b):
    return a / b if b > 0 else np.nan


def ratio_ok(row, method="exact"):
    """Whether both median-error ratios of ``method`` to the bundle adjustment meet the target."""
    return all(_ratio(row[method][k], row["ba"][k]) <= RATIO_TARGET for k in (0, 1))


# ---------------------------------------------------------------------------
# Speed


def time_methods(n, repeats, kind="general", sigma_px=1.0, base_seed=12345):
    """Wall times (s) and errors of stereo_ro, OpenCV and PoseLib on ``repeats`` seeded scenes.

    Each repeat is a new scene (seed ``base_seed + k``); the methods run one after the
    other on it, after one untimed warm-up round.

    Returns
    -------
    dict
        method -> {"time": (repeats,) seconds, "errors": (repeats, 2) degrees};
        ``"stages"``: median ``info["timings"]`` of stereo_ro.
    """
    methods = {"stereo_ro": None, "opencv": None}
    if poselib is not None:
        methods["poselib"] = None
    result = {m: {"time": [], "errors": []} for m in methods}
    stages = []
    for k in range(-1, repeats):
        scene = make_scene(kind, n=n, sigma_px=sigma_px, rng=base_seed + max(k, 0))
        seed = base_seed + max(k, 0)
        for method in methods:
            t0 = time.perf_counter()
            if method == "stereo_ro":
                ro = solve_from_pixels(scene, rng=seed)
            elif method == "opencv":
                pose = opencv_pose(scene, seed=seed)
            else:
                pose = poselib_pose(scene, seed=seed)
            elapsed = time.perf_counter() - t0
            if k < 0:
                continue  # warm-up
            if method == "stereo_ro":
                pose = ro.R, ro.t
            result[method]["time"].append(elapsed)
            result[method]["errors"].append((np.nan, np.nan) if pose is None else pose_errors_deg(*pose, scene))
            if method == "stereo_ro":
                stages.append(ro.info["timings"])
    for m in methods:
        result[m] = {key: np.asarray(v) for key, v in result[m].items()}
    result["stages"] = {key: float(np.median([s[key] for s in stages])) for key in stages[0]}
    return result


# ---------------------------------------------------------------------------
# Output


def markdown_table(header, rows):
    """A plain markdown table (list of lines)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def _f(x, digits=4):
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def stereo_ro_revision():
    """``git describe`` of the checkout that holds the imported ``stereo_ro``, with local changes marked."""
    package_dir = os.path.dirname(os.path.abspath(stereo_ro.__file__))
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=package_dir, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "."], cwd=package_dir,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return f"{stereo_ro.__version__} (not a git checkout)"
    return f"{stereo_ro.__version__}, commit {head}" + (" with uncommitted changes" if dirty else "")


def environment_lines():
    """Machine and library versions, for the record."""
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    rows = [
        ("date (UTC)", datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M")),
        ("command", "`python " + " ".join(sys.argv) + "`"),
        ("machine", f"{platform.system()} {platform.machine()}, {cpu}"),
        ("cores", f"{os.cpu_count()} (usable: {affinity}); load average at start: {load}"),
        ("threads", "OMP/OPENBLAS/MKL_NUM_THREADS="
                    f"{os.environ['OMP_NUM_THREADS']}/{os.environ['OPENBLAS_NUM_THREADS']}/"
                    f"{os.environ['MKL_NUM_THREADS']}, cv2.setNumThreads(1)"),
        ("stereo_ro", stereo_ro_revision()),
        ("python", platform.python_version()),
        ("numpy / scipy", f"{np.__version__} / {scipy.__version__}"),
        ("opencv", cv2.__version__),
        ("poselib", getattr(poselib, "__version__", "installed") if poselib else "not installed"),
    ]
    return markdown_table(["", ""], rows)


def accuracy_lines(rows, problems, trials):
    """Markdown for the accuracy and global-minimum section."""
    lines = [f"## Accuracy against bundle adjustment ({trials} trials per setting)", "",
             "Median errors in degrees. BA: two-view bundle adjustment over pose and points, "
             "started from the truth (the accuracy limit). exact: `relative_orientation` defaults "
             "(`weighting=\"exact\"`); paper: `weighting=\"paper\"`. Ratios are median error / BA "
             f"median error; target for exact: <= {RATIO_TARGET:.2f} for rotation and baseline.", ""]
    table = []
    for r in rows:
        ok = ratio_ok(r)
        table.append([r["kind"], r["n"], r["sigma"],
                      _f(r["ba"][0]), _f(r["exact"][0]), _f(r["paper"][0]),
                      _f(_ratio(r["exact"][0], r["ba"][0]), 3), _f(_ratio(r["paper"][0], r["ba"][0]), 3),
                      _f(r["ba"][1]), _f(r["exact"][1]), _f(r["paper"][1]),
                      _f(_ratio(r["exact"][1], r["ba"][1]), 3), _f(_ratio(r["paper"][1], r["ba"][1]), 3),
                      "yes" if ok else "**NO**"])
    lines += markdown_table(["scene", "n", "σ px", "rot BA", "rot exact", "rot paper", "ratio exact",
                             "ratio paper", "base BA", "base exact", "base paper", "ratio exact",
                             "ratio paper", f"exact <= {RATIO_TARGET:.2f}"], table)
    held = sum(ratio_ok(r) for r in rows)
    held_paper = sum(ratio_ok(r, "paper") for r in rows)
    lines += ["", f"**Target ratio <= {RATIO_TARGET:.2f} (exact weighting): holds in {held} of {len(rows)} "
                  f"settings.** (paper weighting: {held_paper} of {len(rows)})", ""]

    lines += ["## Global minimum", "",
              f"found: trials where the default call ({DEFAULT_STARTS} starts per batch, at most {DEFAULT_MAX_STARTS}) reached the "
              f"lowest cost found by a call with {GLOBAL_STARTS} starts and another seed (relative cost "
              f"difference < {COST_RTOL:g}, or the same pose within {POSE_ATOL:g} rad, or a lower cost). "
              "That check cannot see a basin the search never reaches, so each exact answer is also "
              "refined by a second bundle adjustment and compared with the BA from the truth "
              f"(chi-square relative tolerance {ML_RTOL:g}): same: the same minimum; ambiguous: a lower "
              "minimum than the truth's (the maximum-likelihood estimate itself is away from the truth, "
              "and BA-from-truth is an optimistic limit); missed: a higher minimum (stereo_ro did not "
              "return the global minimum); cheirality: fewer than half the points in front of both "
              "cameras (a wrong member of the solution family, same cost). ML: median error of the "
              "lower of the two BA minima, and the exact/ML ratio. time: median / max wall time (ms) of "
              "the default exact call, with the scene seed of the slowest.", ""]
    table = []
    for r in rows:
        ge, gp = r["global_exact"], r["global_paper"]
        table.append([r["kind"], r["n"], r["sigma"], f"{ge[0]}/{ge[1]}", f"{gp[0]}/{gp[1]}", _f(r["families"], 0),
                      r["same"], r["ambiguous"], r["missed"], r["cheirality"],
                      f"{_f(r['ml'][0])} / {_f(r['ml'][1])}",
                      f"{_f(_ratio(r['exact'][0], r['ml'][0]), 3)} / {_f(_ratio(r['exact'][1], r['ml'][1]), 3)}",
                      f"{r['time_ms'][0]:.1f} / {r['time_ms'][1]:.1f} ({r['slowest_seed']})",
                      f"{r['ba_converged']}/{r['trials']}"])
    lines += markdown_table(["scene", "n", "σ px", "found (exact)", "found (paper)", "minima", "same",
                             "ambiguous", "missed", "cheirality", "ML rot / base", "exact / ML",
                             "time ms (seed)", "BA converged"], table)
    found = [sum(r[f"global_{w}"][0] for r in rows) for w in ("exact", "paper")]
    total = [sum(r[f"global_{w}"][1] for r in rows) for w in ("exact", "paper")]
    counts = {k: sum(r[k] for r in rows) for k in ("same", "ambiguous", "missed", "cheirality")}
    lines += ["", f"**Global minimum found by the default call (vs {GLOBAL_STARTS} starts): exact "
                  f"{found[0]}/{total[0]}, paper {found[1]}/{total[1]} trials. Against the bundle "
                  f"adjustment: same {counts['same']}, ambiguous {counts['ambiguous']}, missed "
                  f"{counts['missed']}, cheirality {counts['cheirality']}.**", ""]

    lines += ["## References: OpenCV and PoseLib", "",
              f"Median errors in degrees (rotation / baseline) and their ratio to BA. OpenCV: findEssentialMat "
              f"(RANSAC, prob {RANSAC_PROB}, threshold {RANSAC_THRESHOLD_PX} px) + recoverPose, no refinement; "
              f"PoseLib: estimate_relative_pose (LO-RANSAC, max_epipolar_error {RANSAC_THRESHOLD_PX} px, "
              "success_prob 0.999, then its default refinement on the inliers).", ""]
    table = []
    for r in rows:
        line = [r["kind"], r["n"], r["sigma"], f"{_f(r['opencv'][0])} / {_f(r['opencv'][1])}",
                f"{_f(_ratio(r['opencv'][0], r['ba'][0]), 2)} / {_f(_ratio(r['opencv'][1], r['ba'][1]), 2)}"]
        if poselib is not None:
            line += [f"{_f(r['poselib'][0])} / {_f(r['poselib'][1])}",
                     f"{_f(_ratio(r['poselib'][0], r['ba'][0]), 2)} / "
                     f"{_f(_ratio(r['poselib'][1], r['ba'][1]), 2)}"]
        table.append(line)
    header = ["scene", "n", "σ px", "OpenCV", "OpenCV / BA"]
    if poselib is not None:
        header += ["PoseLib", "PoseLib / BA"]
    lines += markdown_table(header, table)
    if poselib is None:
        lines += ["", "PoseLib is not installed: its columns are left out."]
    lines += ["", "### Problems", ""]
    lines += [f"- {p}" for p in problems] if problems else ["None: no exceptions, no missed global minima, "
                                                            "no cheirality failures, every bundle adjustment "
                                                            "converged."]
    lines += [""]
    return lines


def speed_lines(n_speed, repeats, scaling_sizes):
    """Run the speed and scaling measurements; markdown lines."""
    lines = [f"## Speed (single-threaded, median of {repeats} seeded scenes)", ""]
    res = time_methods(n_speed, repeats)
    t_ro = float(np.median(res["stereo_ro"]["time"]))
    t_cv = float(np.median(res["opencv"]["time"]))
    ratio = t_ro / t_cv
    lines += [f"`general` scene, {n_speed} clean rays (no outliers), σ = 1 px. stereo_ro: a full default "
              "`relative_orientation` call including `pinhole_rays` for both images; OpenCV: "
              f"`findEssentialMat(RANSAC, prob={RANSAC_PROB}, threshold={RANSAC_THRESHOLD_PX})` + "
              "`recoverPose(distanceThresh=1e9)`; PoseLib: `estimate_relative_pose` "
              f"(max_epipolar_error {RANSAC_THRESHOLD_PX} px, success_prob {RANSAC_PROB}, other options at "
              "its defaults). Errors are medians in degrees.", ""]
    table = []
    for method in res:
        if method == "stages":
            continue
        tm = res[method]["time"] * 1e3
        err = np.median(res[method]["errors"], axis=0)
        table.append([method, f"{np.median(tm):.2f}", f"{tm.min():.2f}", f"{tm.max():.2f}",
                      f"{np.median(tm) / t_cv / 1e3:.3f}", _f(err[0]), _f(err[1])])
    lines += markdown_table(["method", "median ms", "min ms", "max ms", "time / OpenCV", "rot err",
                             "base err"], table)
    verdict = "holds" if ratio <= SPEED_TARGET else "does NOT hold"
    lines += ["", f"**stereo_ro / OpenCV time: {ratio:.3f} (target <= {SPEED_TARGET}): {verdict}.**", "",
              "stereo_ro stages (median ms): "
              + ", ".join(f"{k} {1e3 * v:.2f}" for k, v in res["stages"].items()), ""]
    print(f"[speed] n={n_speed} done", file=sys.stderr, flush=True)

    lines += ["### Scaling with the number of rays", "",
              "Same setup; slope: exponent of time ~ n^slope from the previous size "
              "(<= 1: no faster than linear).", ""]
    table, prev = [], None
    for n in scaling_sizes:
        r = res if n == n_speed else time_methods(n, repeats)
        t_ro, t_cv = (float(np.median(r[m]["time"])) for m in ("stereo_ro", "opencv"))
        slope = "" if prev is None else f"{np.log(t_ro / prev[1]) / np.log(n / prev[0]):.2f}"
        line = [n, f"{1e3 * t_ro:.2f}", f"{1e6 * t_ro / n:.2f}", slope, f"{1e3 * t_cv:.2f}",
                f"{1e6 * t_cv / n:.2f}", f"{t_ro / t_cv:.3f}"]
        if poselib is not None:
            line.append(f"{1e3 * float(np.median(r['poselib']['time'])):.2f}")
        line.append(", ".join(f"{k} {1e3 * v:.1f}" for k, v in r["stages"].items() if k != "total"))
        table.append(line)
        prev = (n, t_ro)
        print(f"[scaling] n={n} done", file=sys.stderr, flush=True)
    header = ["n", "stereo_ro ms", "µs / ray", "slope", "OpenCV ms", "µs / ray", "ratio"]
    if poselib is not None:
        header.append("PoseLib ms")
    header.append("stereo_ro stages ms")
    lines += markdown_table(header, table)
    lines += [""]
    return lines


def main(argv=None):
    """Command line: run the selected sections and print markdown to stdout."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20, help="trials per accuracy setting (default 20)")
    parser.add_argument("--kinds", nargs="+", choices=SCENE_KINDS, default=list(DEFAULT_KINDS))
    parser.add_argument("--sizes", nargs="+", type=int, default=list(DEFAULT_SIZES), help="rays per scene")
    parser.add_argument("--sigmas", nargs="+", type=float, default=list(DEFAULT_SIGMAS), help="pixel noise")
    parser.add_argument("--repeats", type=int, default=15, help="timed scenes per speed measurement")
    parser.add_argument("--scaling-sizes", nargs="+", type=int, default=list(SCALING_SIZES))
    parser.add_argument("--speed-n", type=int, default=1000, help="rays of the headline speed comparison")
    parser.add_argument("--sections", nargs="+", choices=("accuracy", "speed"), default=["accuracy", "speed"])
    parser.add_argument("--seed", type=int, default=0, help="base seed of the accuracy scenes")
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: 2 trials, n = 100 and 500, sigma 1, 3 repeats, scaling 100 and 1000")
    args = parser.parse_args(argv)
    if args.quick:
        args.trials, args.sizes, args.sigmas = 2, [100, 500], [1.0]
        args.repeats, args.scaling_sizes = 3, [100, 1000]

    t0 = time.perf_counter()
    lines = ["# stereo_ro solver benchmark", ""] + environment_lines() + [""]
    if "accuracy" in args.sections:
        rows, problems = accuracy_benchmark(args.kinds, args.sizes, args.sigmas, args.trials, args.seed)
        lines += accuracy_lines(rows, problems, args.trials)
    if "speed" in args.sections:
        lines += speed_lines(args.speed_n, args.repeats, args.scaling_sizes)
    lines += [f"Total benchmark time: {time.perf_counter() - t0:.0f} s."]
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
