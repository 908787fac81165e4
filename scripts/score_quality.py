"""How well a match's ratio score predicts that it is an inlier, on the real pairs of ``../shared/data``.

A measurement, not a test: markdown on stdout. Each pair is matched by stereo_ro's front end
(:func:`stereo_ro.features.detect_and_match`, its defaults) and each match labelled by the
ground truth: an inlier when its Sampson distance to the true epipolar geometry is below
``--threshold`` px (kitti: the KITTI poses; chessboard_rig: the reference calibration, itself
uncertain by about 0.3 deg, so a few true matches may fall outside). Printed per data set:
the inlier fraction, the AUC (the probability that a random inlier scores lower, i.e. better,
than a random outlier; 0.5 is no information), the inlier fraction per score decile, and
quantiles of the score of inliers and of outliers (the model of ``bench_robust.py --scores``).

Usage: ``.venv/bin/python scripts/score_quality.py [--pairs N] [--threshold 3]``
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_real  # noqa: E402
from stereo_ro import features  # noqa: E402

QUANTILES = np.linspace(0.0, 1.0, 11)


def sampson_px(pair, pl, pr):
    """Sampson distance (px, the mean focal length of the two cameras) to the true epipolar geometry."""
    xl, vl = pair.cam_l.undistort(pl)
    xr, vr = pair.cam_r.undistort(pr)
    R, t = pair.R, pair.t
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = tx @ R
    a = np.c_[xl, np.ones(len(xl))]
    b = np.c_[xr, np.ones(len(xr))]
    Ea, Eb = a @ E.T, b @ E
    e = np.sum(b * Ea, axis=1)
    f = 0.5 * (pair.cam_l.K[0, 0] + pair.cam_r.K[0, 0])
    d = np.abs(e) / np.sqrt(Ea[:, 0] ** 2 + Ea[:, 1] ** 2 + Eb[:, 0] ** 2 + Eb[:, 1] ** 2) * f
    return np.where(vl & vr, d, np.inf)


def auc(s_in, s_out):
    """P(inlier score < outlier score) + half the ties (Mann-Whitney)."""
    if len(s_in) == 0 or len(s_out) == 0:
        return float("nan")
    allv = np.r_[s_in, s_out]
    ranks = np.argsort(np.argsort(allv, kind="stable"), kind="stable").astype(float) + 1
    # average ranks of ties
    order = np.argsort(allv, kind="stable")
    sv = allv[order]
    start = 0
    for k in range(1, len(sv) + 1):
        if k == len(sv) or sv[k] != sv[start]:
            ranks[order[start:k]] = 0.5 * (start + 1 + k)
            start = k
    r_in = ranks[: len(s_in)].sum()
    u = r_in - len(s_in) * (len(s_in) + 1) / 2
    return 1.0 - u / (len(s_in) * len(s_out))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=None, help="only the first N pairs of each data set")
    ap.add_argument("--threshold", type=float, default=3.0, help="inlier threshold on the true Sampson distance, px")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    print(f"`scripts/score_quality.py --threshold {args.threshold:g}`: stereo_ro's front end (defaults), "
          "inliers by the true epipolar geometry.\n")
    rows, qrows = [], []
    for name, loader in (("kitti", bench_real.load_kitti), ("chessboard", bench_real.load_chessboard)):
        pairs = loader()[: args.pairs]
        s_in, s_out, per_pair = [], [], []
        deciles = np.zeros((10, 2))
        for pair in pairs:
            m = features.detect_and_match(pair.left, pair.right)
            if len(m) < 5:
                continue
            inl = sampson_px(pair, m.points_left, m.points_right) < args.threshold
            s = np.asarray(m.scores, float)
            s_in.append(s[inl])
            s_out.append(s[~inl])
            per_pair.append(auc(s[inl], s[~inl]))
            # deciles of this pair's matches by score (its own ranking: what PROSAC sees)
            for d, part in enumerate(np.array_split(np.argsort(s, kind="stable"), 10)):
                deciles[d] += (inl[part].sum(), len(part))
        s_in, s_out = np.concatenate(s_in), np.concatenate(s_out)
        frac = len(s_in) / (len(s_in) + len(s_out))
        rows.append(f"| {name} | {len(per_pair)} | {len(s_in) + len(s_out)} | {frac:.3f} | {auc(s_in, s_out):.3f} | "
                    f"{np.nanmedian(per_pair):.3f} | " + " / ".join(f"{a / b:.2f}" for a, b in deciles) + " |")
        for label, v in (("inliers", s_in), ("outliers", s_out)):
            qrows.append(f"| {name} | {label} | {len(v)} | " + " | ".join(f"{x:.3f}" for x in np.quantile(v, QUANTILES))
                         + " |")
    print("| data | pairs | matches | inlier fraction | AUC (pooled) | AUC (median per pair) | "
          "inlier fraction per score decile, best first |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print()
    print("| data | matches | n | " + " | ".join(f"q{q:.1f}" for q in QUANTILES) + " |")
    print("|---|---|---|" + "---|" * len(QUANTILES))
    print("\n".join(qrows))


if __name__ == "__main__":
    main()
