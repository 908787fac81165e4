"""Check of the near-planar final stage: local candidates against Horn's global search, same data.

``stereo_ro.robust.estimate_relative_orientation`` chooses among a near-planar scene's
minima with a few local refinements (the RANSAC model and the homography's two motions,
``NEAR_PLANAR_SEARCH = "local"``) instead of Horn's multi-start search on the 3-sigma set
(``"global"``). This script runs both on the same seeded trials of ``scripts/bench_robust.py``
(the same data, seeds and ray Jacobians: :func:`bench_robust.make_problem`) and counts the
trials whose answers differ by more than a tenth of the reported sigma in rotation or in
baseline direction (a different minimum: the same minimum gives the same EM result to far
less), with the gross failures of each (rotation > 5 deg or baseline > 30 deg) and the
median time of the final stage. Tables to stdout, progress to stderr.

Usage
-----
    python scripts/bench_planar_search.py                         # 100 trials per setting, ~15 min
    python scripts/bench_planar_search.py --trials 10 --sizes 200 --outliers 0 50
    python scripts/bench_planar_search.py --first-trial 100 --trials 60   # trials not used before
"""

from __future__ import annotations

import os

# Single-threaded BLAS for a fair timing: this has to happen before NumPy is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_robust import gross, make_problem, pose_errors_deg, trial_seed  # noqa: E402
from bench_solver import environment_lines, markdown_table  # noqa: E402

from stereo_ro import robust  # noqa: E402
from stereo_ro.geometry import direction_angle, rotation_angle  # noqa: E402
from stereo_ro.scene import pinhole_rays  # noqa: E402

SAME_MINIMUM_SIGMAS = 0.1  # answers closer than this many reported sigmas are one minimum
MODES = ("local", "global")


def run_trial(n, outlier_pct, trial):
    """Both final stages on one seeded near_planar problem: dict mode -> (result, errors in degrees)."""
    seed = trial_seed("near_planar", n, outlier_pct, trial)
    scene, pl, pr, _ = make_problem("near_planar", n, outlier_pct, seed)
    rays_l, jac_l = pinhole_rays(scene.K_left, pl)
    rays_r, jac_r = pinhole_rays(scene.K_right, pr)
    out = {"seed": seed}
    default = robust.NEAR_PLANAR_SEARCH
    try:
        for mode in MODES:
            robust.NEAR_PLANAR_SEARCH = mode
            res = robust.estimate_relative_orientation(rays_l, rays_r, ray_jacobian_left=jac_l,
                                                       ray_jacobian_right=jac_r, rng=seed)
            out[mode] = (res, pose_errors_deg(res.R, res.t, scene))
    finally:
        robust.NEAR_PLANAR_SEARCH = default
    return out


def differs(a, b):
    """Whether two results are different minima: apart by more than SAME_MINIMUM_SIGMAS of b's sigmas."""
    if not (np.all(np.isfinite(a.R)) and np.all(np.isfinite(b.R))):
        return bool(np.all(np.isfinite(a.R)) != np.all(np.isfinite(b.R)))
    rot = np.rad2deg(rotation_angle(a.R, b.R))
    base = np.rad2deg(direction_angle(a.t, b.t)) if np.all(np.isfinite(a.t)) and np.all(np.isfinite(b.t)) else 0.0
    return bool(rot > SAME_MINIMUM_SIGMAS * b.rotation_sigma_deg or base > SAME_MINIMUM_SIGMAS * b.baseline_sigma_deg)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100, help="trials per setting (default 100)")
    parser.add_argument("--first-trial", type=int, default=0, help="index of the first trial (default 0)")
    parser.add_argument("--outliers", nargs="+", type=int, default=[0, 30, 50, 70])
    parser.add_argument("--sizes", nargs="+", type=int, default=[200, 1000])
    args = parser.parse_args(argv)

    rows, details = [], []
    for outlier_pct in args.outliers:
        for n in args.sizes:
            trials = range(args.first_trial, args.first_trial + args.trials)
            results = [run_trial(n, outlier_pct, k) for k in trials]
            dis = [(k, r) for k, r in zip(trials, results) if differs(r["local"][0], r["global"][0])]
            g = {m: sum(gross({"rot": r[m][1][0], "trans": r[m][1][1]}) for r in results) for m in MODES}
            t = {m: 1e3 * np.median([r[m][0].diagnostics["timings"].get("final", np.nan) for r in results])
                 for m in MODES}
            rows.append([n, outlier_pct, len(results), len(dis), g["local"], g["global"],
                         f"{t['local']:.1f}", f"{t['global']:.1f}"])
            for k, r in dis:
                (_, el), (_, eg) = r["local"], r["global"]
                details.append(f"- n = {n}, {outlier_pct} %, trial {k} (seed {r['seed']}): local "
                               f"{el[0]:.3f} / {el[1]:.3f} deg, global {eg[0]:.3f} / {eg[1]:.3f} deg from the truth")
            print(f"n={n} outliers={outlier_pct}%: {len(dis)} of {len(results)} differ", file=sys.stderr, flush=True)
    lines = ["# Near-planar final stage: local candidates against the global search", ""]
    lines += environment_lines()
    legend = (f"Trials {args.first_trial} to {args.first_trial + args.trials - 1} of each setting. differ: answers "
              f"apart by more than {SAME_MINIMUM_SIGMAS} of the reported sigma (rotation or baseline). gross: rotation "
              "> 5 deg or baseline > 30 deg. final ms: median time of the final stage.")
    lines += ["", legend, ""]
    lines += markdown_table(["n", "out %", "trials", "differ", "gross local", "gross global", "final ms local",
                             "final ms global"], rows)
    lines += ["", "## Trials that differ (errors rotation / baseline)", ""] + (details or ["None."])
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
