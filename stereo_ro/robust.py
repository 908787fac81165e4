"""Outlier-robust relative orientation: LO-RANSAC around Horn's solver, with the noise scale from the data.

:func:`estimate_relative_orientation` finds the inliers among ray pairs that carry
outliers and unknown noise, then solves Horn's weighted least-squares problem on them
(:func:`stereo_ro.relative_orientation`) and reports the result, its uncertainty, the
noise scale and any degeneracy.

Stages
------
1. Hypotheses: random five-pair samples, all of their essential matrices and their
   preemptive scores in one compiled call per batch (:mod:`stereo_ro.hypotheses`,
   Nister's five-point route), in batches of 64 after a first batch of 8. With a quality
   score per pair (``scores``: the ratio test's), PROSAC's order: the better pairs first.
2. Scoring: MSAC (truncated quadratic) on the Sampson distance in pixels of each
   image, with the per-ray pixel scales: ``e / sqrt(V)`` with ``V`` the variance of the
   epipolar error under 1 px of noise in each image (the solver's error model);
   preemptively, every hypothesis on 50 pairs and the best 4 of a batch on all.
3. Local optimisation: each new best hypothesis is refined on its inliers with the
   solver's image-plane weighted Levenberg-Marquardt and re-scored.
4. Stopping: the usual bound ``log(1 - confidence) / log(1 - w^5)`` on the best inlier
   ratio ``w``, between ``min_samples`` and ``max_samples``; with PROSAC also the same bound
   on the best ``n`` pairs the samples were drawn from (:class:`_Prosac`).
5. Noise scale: a mixture (Gaussian inliers, uniform outliers) fitted by EM to the
   residuals of the best model. A fixed 1 px threshold at sigma = 1 px would drop a
   third of the inliers. Where the data ask for it (:mod:`stereo_ro.noise`: the Bayesian
   information criterion, each model at its own maximum-likelihood pose) the inliers
   have two scales, as real matches of fine and coarse keypoints do.
6. The answer: near planarity (a robust homography of the inliers comes close), the
   RANSAC model and the two motions of a robust homography of the pairs within
   ``3 sigma``, the motions refined on their own inliers, judged on all pairs (the
   minima of Horn's global weighted solve on those pairs lie there:
   ``NEAR_PLANAR_SEARCH``); otherwise the RANSAC model, in the basin of the global
   minimum. From there EM on the mixture: each pair weighted by its posterior inlier
   probability (of its studentised residual; with two scales, its posterior expected
   precision) in a weighted refinement until the weights
   settle, then the weighted Horn solve. The final inliers are the pairs more likely
   inliers than not, in front of both cameras and without a parallax far beyond the
   others' (near-epipolar random matches that triangulate far too near, the outliers
   with the largest pull).
7. Competing minima (:func:`_compete`): where the answer's covariance leaves the pose
   loose, Horn's multi-start search on the pairs near the answer; every minimum refined,
   judged on all pairs by the mixture's deviance (pairs behind a camera cannot be
   inliers), the best re-fitted by EM; the lowest deviance is the answer, the others are
   reported (the rotation/translation confusion of narrow fields puts RANSAC in the wrong
   basin: ``docs/METHOD.md``).
8. Statuses from evidence (:data:`STATUS_TABLE`): pure rotation by an F test of the
   rotation-only model, ``ambiguous`` by the competing minima's chi-square, low parallax
   by the baseline's covariance, near-planar scenes (a homography explains the inliers),
   too few inliers, a close twisted-pair ambiguity (cheirality margin); each with a
   message.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import geometry, noise, solver
from . import quaternion as quat
from .errors import InputError
from .statuses import (ESTIMATOR_STATUSES, POOLABLE_STATUSES, STATUS_TABLE, USABLE_STATUSES,
                       exit_code_for_status)

__all__ = ["estimate_relative_orientation", "RobustResult", "STATUSES", "STATUS_TABLE", "USABLE_STATUSES",
           "POOLABLE_STATUSES", "status_exit_code"]

# The statuses and what they mean: stereo_ro.statuses, the one table.
STATUSES = ESTIMATOR_STATUSES


def status_exit_code(status):
    """The command line's exit status for an estimator ``status`` (:func:`stereo_ro.statuses.exit_code_for_status`)."""
    if status not in STATUS_TABLE:
        raise ValueError(f"unknown status {status!r}")
    return exit_code_for_status(status)


# Samples drawn per batch: one call of the compiled solver with its preemptive scoring
# (:func:`hypotheses.best_of_batch`), which returns only the batch's best model. The
# per-batch Python work (drawing, the call, the comparison) is what a larger batch saves;
# no batch goes past the stopping bound as it stood when the batch began (the bound is
# checked between batches). The first batch is smaller: without outliers the bound is
# met after a handful of samples (4 at 99 % inliers).
BATCH = 256
FIRST_BATCH = 8
# Preemptive scoring: pairs in the subset every hypothesis is scored on, and how many of
# the hypotheses of each PREEMPTIVE_CHUNK samples are then scored on all pairs.
PREEMPTIVE_PAIRS = 50
PREEMPTIVE_KEEP = 4
PREEMPTIVE_CHUNK = 64
# Local optimisation only for a new best model whose inliers (at the threshold) would
# stop the search within this many times max_samples (at 5000: an inlier fraction of
# 0.113): the first batches' models at 50-70 % outliers (2-11 % inliers, measured) are
# not the answer, and their optimisation cost ~1 ms each.
LO_MIN_PROMISE = 100
# PROSAC (Chum & Matas 2005) when each pair has a quality score (``scores``: the ratio test's
# distance ratio, smaller is better): sample t draws the t-th growth set's newest pair and four
# others of the better ones, the set growing as uniform sampling would reach it over
# PROSAC_GROWTH_SAMPLES samples (the paper's and OpenCV's T_N). The search stops at the
# uniform bound on all pairs or, earlier, at the same confidence for one of the best-n sets
# from which enough samples were drawn: ``log(1 - confidence) / log(1 - w_n^5)`` samples
# with ``w_n`` the best model's inlier fraction among the best n pairs, where its inliers
# there are more than a wrong model's would be (at most PROSAC_WRONG_INLIER_RATIO of the
# pairs within the threshold by chance, binomial at PROSAC_RANDOMNESS) and n is at least
# PROSAC_MIN_SET. Measured (scripts/score_quality.py) on stereo_ro's SIFT matches, the score
# ranks an inlier before an outlier with probability 0.89 (kitti) and 0.75 (chessboard_rig).
PROSAC_GROWTH_SAMPLES = 200000
PROSAC_WRONG_INLIER_RATIO = 0.1
PROSAC_RANDOMNESS = 0.05
PROSAC_MIN_SET = 20
# The set of Horn's global search: |Sampson residual| below this many estimated sigmas
# (99.7 % of a Gaussian).
INLIER_SIGMAS = 3.0
# The final inliers: posterior inlier probability above 1/2 under the Gaussian-plus-uniform
# mixture, i.e. |residual| below a cut that depends on the outlier density; the cut is
# kept between these many sigmas (below 2 the noise model itself would be in doubt; above
# 5 a Gaussian has nothing left: 6e-7).
MIN_CUT_SIGMAS, MAX_CUT_SIGMAS = 2.0, 5.0
# Parallax far beyond the inliers' own: a pair whose parallax exceeds this factor times the
# 95th percentile of the inliers' (plus the noise) triangulates much nearer than the scene;
# a random match near the epipolar line does that, and its near depth gives it the largest
# pull on the baseline. Dropped only while they are at most this fraction of the inliers
# (more than that is a real foreground, not outliers).
PARALLAX_TAIL_RATIO = 1.5
PARALLAX_TAIL_MAX_FRACTION = 0.02
# The gate of the fast final path (:func:`_maybe_planar`).
PLANAR_GATE_RAYS = 100
PLANAR_GATE_RATIO = 3.0
# Posterior weights from studentised residuals e / sqrt(1 - h) (h: leverage in the last fit).
# Measured (6 trials per setting, 30-70 % outliers): medians 5-30 % lower at 70 % in
# general, forward and near_planar, within 1 % in most other settings, narrow_field at 50 %
# 3-4 % higher in baseline.
STUDENTISE = True
# Passes of soft re-weighting (EM on the mixture, a weighted Horn refinement each), at most,
# and the largest change of a posterior weight that counts as converged.
SOFT_PASSES = 4
SOFT_WEIGHT_TOL = 0.02
# The inliers' noise by default: one Gaussian scale or, where the data ask for it, two (a scale
# mixture: real matches mix keypoints of fine and coarse scales, stereo_ro.noise); "auto", 1 or
# 2. With two scales the weights move further between passes (each pair's precision, not only
# its inlier probability): up to SCALE_MIXTURE_PASSES passes then.
NOISE_COMPONENTS = "auto"
SCALE_MIXTURE_PASSES = 12
# The depth of a pair in the mixture (:func:`_depth_ratios`): an inlier's inverse depth
# follows the scene's, an outlier's (a random match that happens to lie near its epipolar
# line) that of a random point along the line; the likelihood ratio of the two multiplies
# each pair's posterior odds (every pass, with that pass's residual odds). Kernel estimates
# over DEPTH_NODES weighted quantiles, settled in at most DEPTH_ROUNDS EM rounds at the first
# pass's pose; not used with less than DEPTH_MIN_PAIRS of inlier weight. With less than
# DEPTH_MIN_PAIRS of outlier weight their density cannot be estimated and is taken as uniform
# over the inverse depths the pairs span (a random match near its line lies anywhere along
# it): a narrow field's compact object with a few outliers still has its depth test; below
# DEPTH_MIN_OUTLIER_PAIRS (next to no outliers) the test is not made. Each node's kernel is
# Silverman's bandwidth or, where wider, DEPTH_SPACING_WIDTH times the spacing of its
# neighbours (the standard deviation of its quantile cell: a sparse tail of real structure
# keeps its density). 32 nodes: a cluster
# needs 1/32 of the weight to hold a node of its own at the extremes, so that a few outliers
# at one depth do not vouch for themselves. Ratios that would drop far more pairs than the
# residuals' mixture expects outliers are not used. With DEPTH_DETREND the inverse depths are
# taken relative to the best plane's (:func:`_plane_trend`): a near-planar scene's depths are
# spread over the image but sharp at each point of it. Measured at 30-70 % outliers (20
# trials per setting): accepted outliers per pair 0-4 -> 0-2 (near_planar n = 1000: 75-100 %
# fewer), median baseline error 4-18 % lower in sideways and forward at 70 % and 10-18 % in
# near_planar at n = 1000, within the trial noise elsewhere (60 trials: geometric means of
# the per-trial ratios 0.95-1.02); +0.5-1 ms at n = 1000, +2 ms at n = 4000.
DEPTH_PRIOR = True
DEPTH_MIN_PAIRS = 30
DEPTH_MIN_OUTLIER_PAIRS = 5
DEPTH_NODES = 32
DEPTH_ROUNDS = 4
DEPTH_SPACING_WIDTH = 12 ** -0.5
DEPTH_DETREND = True
PLANE_TREND_PASSES = 3
DEPTH_BOUND = 1e6  # 1 / baselines
# The final stage of a near-planar scene: "local" refines the RANSAC model and the
# homography's motions (:func:`_planar_candidates`); "global" runs Horn's multi-start search
# on the 3-sigma set and judges its minima and the homography's motions (:func:`_best_candidate`).
# Measured with scripts/bench_planar_search.py on the seeded near_planar trials of
# scripts/bench_robust.py (0, 30, 50, 70 % outliers, n = 200 and 1000): trials 0-99 of each
# setting, the same minimum in 798 of 800 and the same gross failures in every setting (the
# two others: neighbouring minima 0.05-0.07 deg apart, one nearer the truth each way);
# trials 100-159, 480 of 480. "local" takes 30-45 % of the time of "global".
NEAR_PLANAR_SEARCH = "local"
# Two poses closer than this (radians, rotation and baseline) are one minimum.
SAME_POSE_RAD = 1e-4
# Fewest inliers for a result that is not flagged.
MIN_INLIERS = 15
# The baseline direction is "determined" when its 1-sigma error (from the covariance of the
# answer) is below this many degrees; above it the status is low_parallax.
BASELINE_SIGMA_MAX_DEG = 5.0
# The rotation-only model (pure rotation) is rejected when its F statistic against the general
# model exceeds this quantile of F(N + 2, N - 5) (see _rotation_only_test).
ROTATION_TEST_LEVEL = 0.999
# Competing minima: two physical minima are told apart when the mixture deviance of the
# worse exceeds the better's by at least the 95 % point of chi-square with 5 degrees of
# freedom (the pose's), 11.07; below it the status is ambiguous.
AMBIGUITY_CHI2 = 11.0705
# Minima this much worse (deviance) than the answer are reported but not re-fitted with EM (the
# refit moves a minimum judged at its isotropic refinement by a few units at most).
COMPETITOR_REFIT_CHI2 = 2.0 * AMBIGUITY_CHI2
# A distinct minimum: outside the answer's own 95 % confidence region (squared Mahalanobis
# distance under its covariance above AMBIGUITY_CHI2: solver.pose_mahalanobis2) and further
# than DISTINCT_SIGMAS of its predicted sigmas (rotation or baseline). Either alone misleads:
# in the curved valley of a narrow field two EM fits with slightly different inliers end
# 0.3 deg apart at a Mahalanobis distance of 5; and a tight covariance does not cover a
# minimum 2 RMS sigmas away in its narrow direction.
DISTINCT_SIGMAS = solver.DISTINCT_SIGMAS
# Horn's global search for competing minima in the final stage (:func:`_compete`): "loose"
# runs it where the answer's covariance leaves the pose loose (either predicted sigma above
# COMPETITOR_SIGMA_DEG: the regime of the rotation/translation confusion, where RANSAC's
# minimal samples scatter over several basins), "always", or "never" (the answer's basin
# taken on trust). The search costs about as much as the rest of the estimator at n = 200;
# with tight sigmas a five-pair sample lands in the global basin (scripts/bench_robust.py).
COMPETITOR_SEARCH = "loose"
COMPETITOR_SIGMA_DEG = 0.5
# The search's starts (solver.search_families): the 60 rotations of the icosahedral group, an
# even cover (in a narrow field the unit-weight basin of the truth's family can be small: 16
# random starts missed it in 2 of 24 object_orbit trials), and COMPETITOR_RANDOM_STARTS random
# ones (the group alone missed it in 1 of 2 other trials), in one batch (a step costs about
# the same for 76 starts as for 16); the COMPETITOR_FAMILIES families of lowest unit-weight
# error refined (a family found on both sets once).
COMPETITOR_MAX_STARTS = 76
COMPETITOR_RANDOM_STARTS = 16
COMPETITOR_FAMILIES = 4
# The chosen member of the family must beat the next by this fraction of the inliers.
CHEIRALITY_MARGIN = 0.1


@dataclass
class RobustResult:
    """A robust relative orientation.

    Attributes
    ----------
    status : str
        One of :data:`STATUSES` (:data:`STATUS_TABLE` says when). ``"ok"`` and
        ``"near_planar"`` carry a usable pose (near-planar is flagged because the solution
        then rests on the scene's relief); ``"pure_rotation"`` carries a rotation and
        ``t`` = NaN (the baseline cannot be determined); the others carry the best pose
        found, not to be trusted.
    message : str
        One line saying what was found, and why the status is what it is.
    R, t : (3, 3), (3,) ndarray
        ``X_right = R @ X_left + t``, ``|t| = 1``.
    q : (4,) ndarray
        ``(w, x, y, z)``.
    inliers : (N,) ndarray of bool
        Pairs with posterior inlier probability above 1/2 (``|Sampson| < threshold_px``),
        in front of both cameras, without an outlying parallax.
    sigma_px : float
        Estimated noise, pixels per coordinate (from the mixture fit; with two inlier
        scales their RMS, the scales in ``diagnostics["noise_model"]``).
    threshold_px : float
        The final inlier cut on the Sampson distance, pixels: where the posterior is 1/2,
        between ``MIN_CUT_SIGMAS`` and ``MAX_CUT_SIGMAS`` times ``sigma_px`` (about 3.5
        sigma at 50 % outliers, 5 without outliers).
    solution : stereo_ro.RelativeOrientation or None
        The weighted Horn solution on the final inliers, each weighted by its posterior
        probability (its ``sigma`` is ``sigma_px / sqrt(weight)``): covariance, minima,
        depths (one per inlier)...
    rotation_sigma_deg, baseline_sigma_deg : float
    rms_px : float
        Sampson RMS of the final inliers, pixels.
    cheirality : (4,) ndarray of int
        Pairs within the epipolar threshold (whether in front or not) that are in front of
        both cameras, for the four members ``(q, d), (q, -d), (d, q), (d, -q)`` of the
        chosen family (the first is the answer). ``inliers`` are those of the first.
    diagnostics : dict
        ``samples``, ``hypotheses``, ``local_optimisations``, ``inlier_ratio``,
        ``homography_median_px``, ``rotation_only_rms_px``, ``median_parallax_deg``,
        ``final_path`` (``"fast"``: the RANSAC model refined, far from planar;
        ``"planar_local"`` or ``"planar_global"``: the near-planar candidates, see
        ``NEAR_PLANAR_SEARCH``), ``depth_outliers`` (pairs dropped for their depth although
        their epipolar residual passed; None where the depth test was not made, see
        ``DEPTH_PRIOR``), ``rotation_only_F`` and ``rotation_only_F_limit`` (the pure-rotation
        test, :func:`_rotation_only_test`), ``timings`` (seconds per stage).
    competing_minima : list of dict
        Every other distinct minimum Horn's global search found on the inliers
        (``COMPETITOR_SEARCH``), each judged on all pairs like the answer: ``R``, ``t``,
        ``q``; ``delta_chi2``, its mixture deviance above the answer's (:func:`_mixture_deviance`:
        ``-2 log`` likelihood, a chi-square difference); ``inliers`` (pairs within its
        cut), ``behind`` (of them, pairs behind a camera beyond their noise:
        :func:`geometry.behind_beyond_noise`) and ``in_front``; ``physical`` (no more pairs
        behind than the answer has); ``rotation_diff_deg``, ``baseline_diff_deg`` (from the
        answer); ``mahalanobis2`` (its squared distance under the answer's covariance,
        :func:`solver.pose_mahalanobis2`) and ``distinct`` (that above ``AMBIGUITY_CHI2``: outside
        the answer's 95 % confidence region, and further than ``DISTINCT_SIGMAS`` of its
        predicted sigmas); ``refitted`` (EM re-fitted from it, or judged as found). A physical, distinct
        one with ``delta_chi2 < AMBIGUITY_CHI2`` makes the status ``"ambiguous"``.
    sigma_scale : (N,) ndarray or None
        Each pair's noise as an inlier relative to ``sigma_px`` (all 1 with one noise scale;
        with two, :meth:`stereo_ro.noise.NoiseModel.sigma_scale`): a pooled solve weights each
        inlier by ``sigma_px * sigma_scale``. None where the estimate failed.
    information_scale : (N,) ndarray or None
        Each pair's share of that weight's information that the noise model keeps
        (:meth:`stereo_ro.noise.NoiseModel.information_scale`; all 1 with one scale): the
        pooled solve's covariance takes this share. None where the estimate failed.
    """

    status: str
    message: str
    R: np.ndarray
    t: np.ndarray
    q: np.ndarray
    inliers: np.ndarray
    sigma_px: float
    threshold_px: float
    solution: object
    rotation_sigma_deg: float
    baseline_sigma_deg: float
    rms_px: float
    cheirality: np.ndarray
    diagnostics: dict = field(default_factory=dict)
    competing_minima: list = field(default_factory=list)
    sigma_scale: np.ndarray = None
    information_scale: np.ndarray = None

    @property
    def ok(self):
        """Whether the pose can be used as it is (a status of :data:`USABLE_STATUSES`)."""
        return self.status in USABLE_STATUSES


# ---------------------------------------------------------------------------
# Residuals of essential-matrix hypotheses


def _pixel_scale(name, rays, pixel_scale, jacobian):
    """Pixels per radian at each ray, (N,), from a Jacobian or a scale."""
    n = len(rays)
    if jacobian is not None:
        J = np.asarray(jacobian, dtype=np.float64)
        if J.shape != (n, 3, 2) or not np.all(np.isfinite(J)):
            raise InputError(f"ray_jacobian_{name}: expected finite shape ({n}, 3, 2), got {J.shape}")
        # Root-mean-square over the two pixel directions of |d ray / d pixel|^-1.
        return np.sqrt(2.0 / np.sum(J * J, axis=(1, 2)))
    if pixel_scale is None:
        raise InputError(f"pixel_scale_{name} or ray_jacobian_{name} is needed: thresholds are in pixels")
    s = np.asarray(pixel_scale, dtype=np.float64)
    s = np.full(n, float(s)) if s.ndim == 0 else s
    if s.shape != (n,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise InputError(f"pixel_scale_{name}: expected a positive scalar or shape ({n},)")
    return s


def sampson_px(E, lT, rT, inv_s2_l, inv_s2_r):
    """Sampson distances in pixels of ray pairs for a batch of essential matrices.

    ``e = r^T E l`` with unit rays, normalised by its first-order standard deviation
    under isotropic 1 px noise in each image: ``V = (|E l|^2 - e^2) / s_r^2 +
    (|E^T r|^2 - e^2) / s_l^2`` (the gradients projected on each ray's tangent plane).

    Parameters
    ----------
    E : (H, 3, 3) ndarray
    lT, rT : (3, N) ndarray
        Unit rays, one row per component.
    inv_s2_l, inv_s2_r : (N,) ndarray
        ``1 / pixel_scale^2`` of each ray.

    Returns
    -------
    (H, N) ndarray
    """
    El = E @ lT  # (H, 3, N)
    Er = np.swapaxes(E, 1, 2) @ rT
    e = np.sum(El * rT, axis=1)
    e2 = e * e
    V = (np.sum(El * El, axis=1) - e2) * inv_s2_r + (np.sum(Er * Er, axis=1) - e2) * inv_s2_l
    return e / np.sqrt(np.maximum(V, 1e-300))


def _sampson_pose_px(R, t, lT, rT, inv_s2_l, inv_s2_r):
    """:func:`sampson_px` of the one essential matrix ``[t]x R``, (N,): 2-D products and row sums.

    The final stage evaluates single poses; the batched form's (1, 3, N) products and axis
    sums cost twice as much there. Equal to it up to rounding.
    """
    x, y, z = t.tolist()
    E = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]) @ R
    El = E @ lT
    Er = E.T @ rT
    e = np.einsum("in,in->n", El, rT)
    e2 = e * e
    V = (np.einsum("in,in->n", El, El) - e2) * inv_s2_r + (np.einsum("in,in->n", Er, Er) - e2) * inv_s2_l
    return e / np.sqrt(np.maximum(V, 1e-300))


def _pose_from_essential(E, l, r):
    """The member of E's four poses with most pairs in front of both cameras."""
    U, _, Vt = np.linalg.svd(E)
    U = U * np.sign(np.linalg.det(U))
    Vt = Vt * np.sign(np.linalg.det(Vt))
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    Rs = np.stack([U @ W @ Vt, U @ W @ Vt, U @ W.T @ Vt, U @ W.T @ Vt])
    ts = np.stack([U[:, 2], -U[:, 2], U[:, 2], -U[:, 2]])
    counts = geometry.cheirality_counts(l, r, Rs, ts)
    k = int(np.argmax(counts))
    return Rs[k], ts[k]


# ---------------------------------------------------------------------------
# Noise scale


estimate_sigma = noise.estimate_sigma  # (their home is noise; robust's names kept)
inlier_posterior = noise.inlier_posterior


inverse_depths = geometry.inverse_depths  # (its home is geometry; robust's name kept)


def _plane_trend(lT, rho, sigma_rho, weights):
    """The inverse depth of the best plane along each left ray, (N,): ``a . l``.

    A plane ``n . X = d`` at depth ``lambda`` along the unit ray ``l`` has ``1 / lambda =
    n . l / d``: linear in ``l``. Weighted least squares of ``rho ~ a . l`` over the pairs,
    each weighted by its posterior over its inverse depth's variance, re-weighted against
    the pairs far off the plane (``PLANE_TREND_PASSES`` fits in all).
    """
    w = weights / np.maximum(sigma_rho, 1e-12) ** 2
    ok = np.isfinite(rho) & (w > 0)
    L, x, w = lT[:, ok], rho[ok], w[ok]
    likely = weights[ok] >= 0.5
    robust_w = np.ones(len(x))
    for fit in range(PLANE_TREND_PASSES):
        A = L * (w * robust_w)
        a, *_ = np.linalg.lstsq(A @ L.T, A @ x, rcond=None)  # the 3x3 normal equations
        if fit == PLANE_TREND_PASSES - 1:
            break
        # Cauchy re-weighting: an outlier near its epipolar line has any inverse depth, and
        # a handful far off the plane would tilt a least-squares one.
        e = x - a @ L
        c = 2.5 * max(_percentile(np.abs(e[likely]), 50.0) if likely.any() else 0.0, 1e-12)
        robust_w = 1.0 / (1.0 + (e / c) ** 2)
    return a @ lT


def _weighted_nodes(x, order, w, k):
    """``k`` equally weighted quantiles of the sample ``x`` (sorted by ``order``) with weights ``w``."""
    cw = np.cumsum(w[order])
    targets = (np.arange(k) + 0.5) / k * cw[-1]
    return x[order][np.minimum(np.searchsorted(cw, targets), len(x) - 1)]


def _kde(x, noise, nodes, h):
    """Gaussian KDE over ``nodes`` at ``x``, node ``k``'s kernel ``h[k]`` wide and widened by each ``noise``.

    In single precision (the ratios are compared with 1 and 1/2; the cost is the exponentials).
    """
    s2 = (h.astype(np.float32) ** 2)[None, :] + (noise.astype(np.float32) ** 2)[:, None]
    d = x.astype(np.float32)[:, None] - nodes.astype(np.float32)[None, :]
    d *= d
    d *= -0.5 / s2
    np.exp(d, out=d)
    d /= np.sqrt(s2)
    return np.mean(d, axis=1, dtype=np.float64) / np.sqrt(2.0 * np.pi)


def _kde_peak(nodes, h):
    """The largest value of the KDE over ``nodes`` with the widths ``h`` (on a grid four times as fine).

    A kernel widened by a pair's noise only smooths the density further: it never exceeds this.
    """
    grid = np.linspace(nodes[0], nodes[-1], 4 * len(nodes))
    return float(_kde(grid, np.zeros(len(grid)), nodes, h).max()) * 1.01


def _node_widths(nodes, count):
    """Kernel widths of equally weighted sorted nodes: Silverman's bandwidth, or the spacing of
    the neighbouring nodes where that is wider (a sparse tail, such as a foreground spread over a
    range of depths, keeps the density its nodes stand for instead of a spike at each)."""
    k = len(nodes)
    spacing = np.empty(k)
    spacing[1:-1] = 0.5 * (nodes[2:] - nodes[:-2])
    spacing[0], spacing[-1] = nodes[1] - nodes[0], nodes[-1] - nodes[-2]
    return np.maximum(_bandwidth(nodes, count), DEPTH_SPACING_WIDTH * spacing)


def _bandwidth(nodes, count):
    """Silverman's rule for ``count`` samples summarised by sorted equally weighted ``nodes``.

    The spread is the smaller of the standard deviation and IQR / 1.34 (robust to a long tail).
    """
    k = len(nodes)
    spread = min(np.std(nodes), (nodes[(3 * k) // 4] - nodes[k // 4]) / 1.34)
    return max(0.9 * spread * count ** -0.2, 1e-12)


def depth_likelihood_ratio(lT, rT, R, t, weights, noise_left, noise_right, at):
    """Likelihood ratio, inlier against outlier, of each pair's inverse depth.

    The inliers' inverse depths follow the scene's depths; an outlier that lies near its
    epipolar line lies anywhere along it. Both densities are kernel estimates over the
    pairs weighted by their posterior (``weights`` for the inliers, ``1 - weights`` for the
    outliers), each kernel widened by the pair's own noise (a pair near the epipole has an
    ill-determined depth and gets a ratio near 1).

    Parameters
    ----------
    lT, rT : (3, N) ndarray
    R, t : (3, 3), (3,) ndarray
    weights : (N,) ndarray
        Posterior inlier probabilities from the residuals alone.
    noise_left, noise_right : (N,) ndarray
        One sigma of each ray's noise as an angle, radians.
    at : (N,) ndarray of bool
        The pairs to evaluate the ratio at.

    Returns
    -------
    (M,) ndarray or None
        The ratio at the ``M`` pairs of ``at`` (where it exceeds 1, a lower bound of it);
        None with less than ``DEPTH_MIN_PAIRS`` of inlier weight or ``DEPTH_MIN_OUTLIER_PAIRS``
        of outlier weight (between that and ``DEPTH_MIN_PAIRS`` of outlier weight, their
        density is uniform over the span of the inverse depths).
    """
    rho, sigma_rho = _scene_inverse_depths(lT, rT, R, t, weights, noise_left, noise_right)
    return _depth_ratio(rho, sigma_rho, np.argsort(rho), weights, at)


def _scene_inverse_depths(lT, rT, R, t, weights, noise_left, noise_right):
    """:func:`inverse_depths`, relative to the best plane's with ``DEPTH_DETREND``.

    Bounded by ``DEPTH_BOUND`` (a pair at the epipole has no depth to speak of: its inverse
    depth and noise are both huge, and so stay in the single-precision kernels' range).
    """
    rho, sigma_rho = inverse_depths(lT, rT, R, t, noise_left, noise_right)
    rho = np.clip(np.nan_to_num(rho, nan=0.0), -DEPTH_BOUND, DEPTH_BOUND)
    sigma_rho = np.minimum(np.nan_to_num(sigma_rho, nan=DEPTH_BOUND), DEPTH_BOUND)
    if DEPTH_DETREND:
        rho = rho - _plane_trend(lT, rho, sigma_rho, weights)
    return rho, sigma_rho


def _depth_ratio(rho, sigma_rho, order, weights, at):
    """:func:`depth_likelihood_ratio` from the inverse depths and their sorting ``order``."""
    w_out = 1.0 - weights
    if weights.sum() < DEPTH_MIN_PAIRS or w_out.sum() < DEPTH_MIN_OUTLIER_PAIRS:
        return None
    nodes_in = _weighted_nodes(rho, order, weights, DEPTH_NODES)
    x, sx = rho[at], sigma_rho[at]
    f_in = _kde(x, sx, nodes_in, _node_widths(nodes_in, weights.sum()))
    if w_out.sum() < DEPTH_MIN_PAIRS:
        # Too few outliers to estimate their density: a random match near its epipolar line
        # lies anywhere along it, uniform over the inverse depths the pairs span.
        span = float(rho[order[-1]] - rho[order[0]])
        return f_in * span if span > 0 else None
    nodes_out = _weighted_nodes(rho, order, w_out, DEPTH_NODES)
    h_out = _node_widths(nodes_out, w_out.sum())
    peak_out = _kde_peak(nodes_out, h_out)
    # Where the inliers' density exceeds the outliers' peak the ratio is above 1 and the pair
    # is not in doubt: f_in / peak_out bounds it from below, and the outliers' density is
    # evaluated only at the others (with hundreds of inliers, a few percent of the pairs).
    ratio = f_in / max(peak_out, 1e-300)
    doubt = f_in < peak_out
    if doubt.any():
        # The outliers' density has heavier tails than its nodes show: floored at a thousandth
        # of its peak, so that an inverse depth far from every pair's counts against the inlier.
        f_out = _kde(x[doubt], sx[doubt], nodes_out, h_out)
        ratio[doubt] = f_in[doubt] / np.maximum(f_out, 1e-3 * peak_out + 1e-300)
    return ratio


def _depth_ratios(lT, rT, pose, res, sigma, weights, inv_l, inv_r):
    """The likelihood ratio of each pair's inverse depth, inlier against outlier, at ``pose``.

    EM on the depths at a fixed pose: the residual's posterior odds times
    :func:`depth_likelihood_ratio` give each pair within ``MAX_CUT_SIGMAS`` (the widest cut)
    a combined posterior, which weighs the two densities in the next round; a few matches
    at one depth the scene lacks support their own density in the first round and lose it
    as they lose their weight. The settled densities then give the ratio of every pair: one
    far from its line at this pose may come near it as the pose is refined, and the caller
    combines the ratio with each pass's residual odds (:func:`_dropped_for_depth`).

    Returns
    -------
    (N,) ndarray or None
        None when the depths' densities cannot be estimated, or when they would drop far
        more of the pairs the residuals keep than the residuals' mixture expects outliers
        among them (beyond a Poisson fluctuation): the densities then misdescribe the scene
        (a structure their kernels miss) and would cost true inliers.
    """
    if weights.sum() < DEPTH_MIN_PAIRS or len(weights) - weights.sum() < DEPTH_MIN_OUTLIER_PAIRS:
        return None  # (without outliers: not even the inverse depths)
    near = np.abs(res) < MAX_CUT_SIGMAS * sigma
    noise_l, noise_r = sigma * np.sqrt(inv_l), sigma * np.sqrt(inv_r)
    w_res = weights[near]
    odds_res = w_res / np.maximum(1.0 - w_res, 1e-300)
    w = weights.copy()
    flagged = None
    # The pose is fixed: the inverse depths (and the plane, from the residuals' posteriors) once.
    rho, sigma_rho = _scene_inverse_depths(lT, rT, *pose, weights, noise_l, noise_r)
    order = np.argsort(rho)
    for _ in range(DEPTH_ROUNDS):
        ratio = _depth_ratio(rho, sigma_rho, order, w, near)
        if ratio is None:
            return None
        odds = odds_res * ratio
        new = (ratio < 1.0) & (odds < 1.0)
        if flagged is not None and np.array_equal(new, flagged):
            break
        flagged = new
        w[near] = odds / (1.0 + odds)
    kept = w_res >= 0.5
    expected = float(np.sum(1.0 - w_res[kept]))
    if np.sum(flagged & kept) > expected + 3.0 * np.sqrt(expected) + 3.0:
        return None
    return _depth_ratio(rho, sigma_rho, order, w, np.ones(len(res), bool))


def _dropped_for_depth(ratio, weights):
    """Pairs more likely outliers than inliers once their depth counts (:func:`_depth_ratios`).

    The residual's posterior odds times the depth's likelihood ratio below 1, and the ratio
    itself below 1 (the depth never admits a pair the residual rejects).
    """
    odds = weights / np.maximum(1.0 - weights, 1e-300) * ratio
    return (ratio < 1.0) & (odds < 1.0)


def _posterior_cut(sigma, fraction, half_width):
    """The |residual| (pixels) where :func:`inlier_posterior` is 1/2, within the cut bounds."""
    return noise.posterior_cut(sigma, fraction, half_width, MIN_CUT_SIGMAS, MAX_CUT_SIGMAS)


# ---------------------------------------------------------------------------
# Degeneracy tests


def _rotation_only_rms_px(lT, rT, s_r):
    """RMS transfer error (pixels of the right image) of the best rotation-only model r = R l.

    ``lT, rT``: unit rays laid out (3, N); ``s_r``: (N,) pixels per radian. Returns the RMS and ``R``.
    """
    U, _, Vt = np.linalg.svd(rT @ lT.T)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    c = solver._cross_rows(rT, R @ lT)
    return float(np.sqrt(np.mean(np.einsum("in,in->n", c, c) * s_r**2))), R


def _parallax_deg(l, r, R):
    """Angle between each pair's rays after rotating the left one into the right frame, degrees."""
    return np.rad2deg(geometry.direction_angle(l @ R.T, r))


# ---------------------------------------------------------------------------
# The estimator


def estimate_relative_orientation(
    rays_left,
    rays_right,
    *,
    pixel_scale_left=None,
    pixel_scale_right=None,
    ray_jacobian_left=None,
    ray_jacobian_right=None,
    threshold_px=None,
    confidence=0.9999,
    min_samples=FIRST_BATCH,
    max_samples=5000,
    noise_components=NOISE_COMPONENTS,
    scores=None,
    rng=None,
):
    """Relative orientation from ray pairs with outliers and unknown noise.

    Parameters
    ----------
    rays_left, rays_right : (N, 3) array_like
        Corresponding rays (any length), ``N >= 5``.
    pixel_scale_left, pixel_scale_right : float or (N,) array_like, optional
        Pixels per radian at each ray of each camera. Thresholds and residuals are in
        pixels of each image, never an averaged focal length.
    ray_jacobian_left, ray_jacobian_right : (N, 3, 2) array_like, optional
        ``d ray / d pixel`` of each ray (from the camera model); preferred over the scales.
    threshold_px : float, optional
        The RANSAC threshold on the Sampson distance, pixels. Default: 3 px during the
        search; the final inliers always come from the estimated sigma.
    confidence : float
        Probability of drawing at least one all-inlier sample, for the stopping bound.
    min_samples, max_samples : int
        Bounds on the number of five-pair samples.
    noise_components : {"auto", 1, 2}
        Inlier noise scales (:mod:`stereo_ro.noise`): one Gaussian, a mixture of two (real
        matches of fine and coarse keypoints), or ``"auto"``: two where their maximum
        likelihood beats one's by the Bayesian information criterion's penalty.
    scores : (N,) array_like, optional
        A quality of each pair, smaller is better (the ratio test's distance ratio of
        :func:`stereo_ro.features.detect_and_match`): the samples are then drawn by PROSAC,
        the better pairs first (``PROSAC_GROWTH_SAMPLES``), at the same ``confidence`` for
        the set of the better pairs they were drawn from. Without it, uniform samples.
    rng : int or numpy.random.Generator, optional

    Returns
    -------
    RobustResult

    Raises
    ------
    InputError
        Mismatched lengths, NaN/inf, fewer than 5 pairs, missing pixel scales.

    Examples
    --------
    >>> import numpy as np
    >>> from stereo_ro.scene import make_scene
    >>> from stereo_ro.robust import estimate_relative_orientation
    >>> s = make_scene("general", n=300, sigma_px=1.0, rng=0)
    >>> rays_r = s.rays_right.copy()
    >>> bad = np.random.default_rng(1).choice(300, 120, replace=False)   # 40 % outliers
    >>> rays_r[bad] = np.random.default_rng(2).normal(size=(120, 3))
    >>> out = estimate_relative_orientation(s.rays_left, rays_r, pixel_scale_left=s.focal_left,
    ...                                     pixel_scale_right=s.focal_right, rng=0)
    >>> out.status, 0.7 < out.sigma_px < 1.3
    ('ok', True)
    """
    # Imported here, not with the module: numba and its LLVM (~0.3 s, ~60 MiB) are for the
    # processes that estimate, not for every one that imports this module (the report's
    # Sampson distances, a --jobs parent).
    from .hypotheses import best_of_batch

    t0 = time.perf_counter()
    timings = {}
    l = solver._check_rays("rays_left", rays_left)
    r = solver._check_rays("rays_right", rays_right)
    if len(l) != len(r):
        raise InputError(f"rays_left and rays_right differ in length ({len(l)} != {len(r)})")
    n = len(l)
    if n < 5:
        raise InputError(f"need at least 5 ray pairs, got {n}")
    if not 0.0 < confidence < 1.0:
        raise InputError(f"confidence must be in (0, 1), got {confidence}")
    if noise_components not in ("auto", 1, 2):
        raise InputError(f"noise_components must be 'auto', 1 or 2, got {noise_components!r}")
    if threshold_px is not None and not (np.isfinite(threshold_px) and threshold_px > 0):
        raise InputError(f"threshold_px must be positive, got {threshold_px}")
    s_l = _pixel_scale("left", l, pixel_scale_left, ray_jacobian_left)
    s_r = _pixel_scale("right", r, pixel_scale_right, ray_jacobian_right)
    inv_l, inv_r = 1.0 / s_l**2, 1.0 / s_r**2
    lT, rT = np.ascontiguousarray(l.T), np.ascontiguousarray(r.T)
    rng = np.random.default_rng(rng)
    T = 3.0 if threshold_px is None else float(threshold_px)
    T2 = T * T
    prosac = None if scores is None else _Prosac(_check_scores(scores, n), confidence)

    subset = rng.choice(n, min(n, PREEMPTIVE_PAIRS), replace=False)
    lT_sub, rT_sub = np.ascontiguousarray(lT[:, subset]), np.ascontiguousarray(rT[:, subset])
    inv_l_sub, inv_r_sub = inv_l[subset], inv_r[subset]

    def score(res):
        return np.sum(np.minimum(res * res, T2), axis=-1)

    # --- hypothesise, score, optimise locally ---
    best_cost, best_E = np.inf, None
    samples = hypotheses = lo_runs = 0
    needed = max_samples
    t_lo = 0.0
    while samples < min(needed, max_samples) or samples < min_samples:
        # A batch stops at the bound (it is checked between batches): no samples past it.
        target = max(min(needed, max_samples), min_samples)
        size = FIRST_BATCH if samples == 0 else int(min(BATCH, target - samples))
        idx = _draw_samples(rng, n, size) if prosac is None else prosac.draw(rng, samples, size)
        samples += size
        # Preemptive scoring, in the compiled call: every hypothesis of each PREEMPTIVE_CHUNK
        # samples on a fixed random subset of the pairs, the few best of the chunk on all of
        # them (a good model stands out on 50 pairs); the batch's best comes back.
        E_k, cost_k, count = best_of_batch(l, r, idx, lT_sub, rT_sub, inv_l_sub, inv_r_sub, lT, rT, inv_l, inv_r,
                                           T, chunk=PREEMPTIVE_CHUNK, keep=PREEMPTIVE_KEEP)
        hypotheses += count
        if E_k is None or cost_k >= best_cost:
            continue
        best_cost, best_E = cost_k, E_k
        res = sampson_px(E_k[None], lT, rT, inv_l, inv_r)[0]
        inl = np.abs(res) < T
        needed = _samples_needed(np.mean(inl), confidence)
        if prosac is not None:
            needed = min(needed, prosac.needed(inl))
        if needed > LO_MIN_PROMISE * max_samples:
            continue  # a model this poor is not worth its local optimisation
        # Local optimisation: the weighted least-squares pose on this model's inliers.
        t_start_lo = time.perf_counter()
        lo_runs += 1
        R0, t0_ = _pose_from_essential(E_k, l, r)
        if inl.sum() >= 6:
            R1, b1 = _refine_on(l[inl], r[inl], inv_l[inl], inv_r[inl], R0, -t0_)
            E1 = geometry.essential_matrix(R1, -b1)
            cost1 = float(score(sampson_px(E1[None], lT, rT, inv_l, inv_r))[0])
            if cost1 < best_cost:
                best_cost, best_E = cost1, E1
        t_lo += time.perf_counter() - t_start_lo
        inl = np.abs(sampson_px(best_E[None], lT, rT, inv_l, inv_r)[0]) < T
        needed = _samples_needed(np.mean(inl), confidence)
        if prosac is not None:
            needed = min(needed, prosac.needed(inl))
    timings["ransac"] = time.perf_counter() - t0 - t_lo
    timings["local_optimisation"] = t_lo

    if best_E is None:
        return _failure(l, "too_few_inliers", "no sample gave an essential matrix: the rays are degenerate",
                        samples, hypotheses, timings, t0)

    # --- noise scale, then Horn's weighted solve from the RANSAC model (near-planar: the candidates) ---
    t_fin = time.perf_counter()
    res = sampson_px(best_E[None], lT, rT, inv_l, inv_r)[0]
    sigma0 = max(float(np.median(np.abs(res[np.abs(res) < T]))) / 0.6745, 1e-3) if np.any(np.abs(res) < T) else T / 3
    sigma, _ = estimate_sigma(res, sigma0)
    inliers = np.abs(res) < INLIER_SIGMAS * sigma
    jac_l = None if ray_jacobian_left is None else np.asarray(ray_jacobian_left, dtype=np.float64)
    jac_r = None if ray_jacobian_right is None else np.asarray(ray_jacobian_right, dtype=np.float64)

    def solve_on(mask, start, sigma_pairs, homography=None):
        camera_model = (dict(ray_jacobian_left=jac_l[mask], ray_jacobian_right=jac_r[mask])
                        if jac_l is not None and jac_r is not None else
                        dict(pixel_scale_left=s_l[mask], pixel_scale_right=s_r[mask]))
        return solver.relative_orientation(l[mask], r[mask], sigma_left=sigma_pairs, sigma_right=sigma_pairs,
                                           rng=rng, initial_pose=start, homography=homography, **camera_model)

    if inliers.sum() < 5:
        timings["final"] = time.perf_counter() - t_fin
        return _failure(l, "too_few_inliers", f"only {int(inliers.sum())} inliers", samples, hypotheses, timings, t0)
    depth_dropped = [None]  # of the last soft(): its count goes into the diagnostics
    noise_fit = [None]  # of the last soft(): the noise model of its inliers

    def soft(pose, inliers, sigma, solution, homography=None, components=1):
        """The maximum-likelihood pose of the noise mixture (EM), from ``pose``.

        Each pair weighted by its posterior expected precision (:mod:`stereo_ro.noise`: its
        posterior probability of being an inlier, times its inlier scale's precision where
        the inliers have two scales) in a weighted refinement, until the weights settle;
        then the weighted Horn solve on the pairs more likely inliers than not. Without
        outliers that is least squares on all the pairs (a hard 3-sigma cut drops the
        largest true residuals and loses 4-13 %); with them, the outliers that happen to lie
        near the epipolar geometry count for less. Returns ``solution, inliers, sigma,
        cut``; the noise model in ``noise_fit[0]``.
        """
        weights = precision = depth_ratio = depth_dropped[0] = noise_fit[0] = None
        cut = INLIER_SIGMAS * sigma
        leverage = np.zeros(n)
        for soft_pass in range(SCALE_MIXTURE_PASSES):
            if soft_pass >= SOFT_PASSES and (noise_fit[0] is None or noise_fit[0].components == 1):
                break
            res = _sampson_pose_px(*pose, lT, rT, inv_l, inv_r)
            if STUDENTISE:
                # Studentised residuals: a pair that drags the fit towards itself (high
                # leverage) shows a small residual; e / sqrt(1 - h) has the noise's variance.
                res = res / np.sqrt(1.0 - leverage)
            model = noise.fit_noise(res, sigma, components, start=noise_fit[0])
            new_sigma, new_cut = model.sigma, model.cut(MIN_CUT_SIGMAS, MAX_CUT_SIGMAS)
            new_weights = model.posterior(res)
            noise_angle = new_cut * np.sqrt(inv_r)
            front, _, parallax = _front_and_parallax(lT, rT, *pose)
            new = (np.abs(res) < new_cut) & (front | (parallax < np.rad2deg(noise_angle)))
            if soft_pass == 0 and DEPTH_PRIOR:
                # The densities once, at the first pass's pose: the depths hardly move with the refinement.
                depth_ratio = _depth_ratios(lT, rT, pose, res, new_sigma, new_weights, inv_l, inv_r)
            dropped = None
            if depth_ratio is not None:
                by_depth = new & _dropped_for_depth(depth_ratio, new_weights)
                new &= ~by_depth
                dropped = int(by_depth.sum())
            new &= ~_parallax_outliers(parallax, new, noise_angle)
            if new.sum() < 6:
                break
            new_precision = new_weights if model.components == 1 else model.weights(res)
            # Settled: the same inliers, and each weight within SOFT_WEIGHT_TOL (of the largest,
            # where the weights are precisions rather than probabilities).
            converged = (weights is not None and np.array_equal(new, inliers)
                         and np.max(np.abs(new_weights - weights)) < SOFT_WEIGHT_TOL
                         and (model.components == 1 or np.max(np.abs(new_precision - precision)[new])
                              < SOFT_WEIGHT_TOL * np.max(new_precision[new])))
            inliers, weights, precision, sigma, cut = new, new_weights, new_precision, new_sigma, new_cut
            depth_dropped[0], noise_fit[0] = dropped, model  # of the inliers this soft() returns
            if converged:
                break
            # The passes use the cheap isotropic-scale refinement; the final solve below
            # is the full weighted Horn solution with the camera model's Jacobians.
            w = np.maximum(precision[inliers], 1e-12)
            R1, b1, h = _refine_on(l[inliers], r[inliers], inv_l[inliers] / w, inv_r[inliers] / w, pose[0], -pose[1],
                                   leverage=True)
            pose = (R1, -b1)
            leverage = np.zeros(n)
            leverage[inliers] = h
        if weights is not None:
            sigma_pairs = sigma / np.sqrt(np.maximum(precision[inliers], 1e-12))
            solution = solve_on(inliers, pose, sigma_pairs, homography)
            if noise_fit[0].components == 2:
                solution = _mixture_covariance(solution, noise_fit[0], l[inliers], r[inliers],
                                               None if jac_l is None else jac_l[inliers],
                                               None if jac_r is None else jac_r[inliers], s_l[inliers], s_r[inliers])
            return solution, inliers, sigma, cut
        if solution is None or pose[0] is not solution.R:  # no soft pass: the pose on its 3-sigma set
            res = _sampson_pose_px(*pose, lT, rT, inv_l, inv_r)
            inliers = (np.abs(res) < cut) & _in_front(lT, rT, *pose, cut * np.sqrt(inv_r))
            solution = solve_on(inliers, pose, sigma, homography)
        return solution, inliers, sigma, cut

    def soft_selected(pose, inliers, sigma, solution, homography=None):
        """soft() with the noise model chosen by the data (``noise_components``).

        One inlier scale first; where two scales fit its residuals better, soft() again with
        two from its answer, and the two-scale answer is kept when its maximum likelihood
        beats the one-scale answer's by the Bayesian information criterion's penalty
        (:func:`stereo_ro.noise.two_scale_gain`: each model at its own pose).
        """
        if noise_components != "auto":
            return soft(pose, inliers, sigma, solution, homography, noise_components)
        one = soft(pose, inliers, sigma, solution, homography, 1)
        kept = depth_dropped[0], noise_fit[0]
        res_one = _sampson_pose_px(one[0].R, one[0].t, lT, rT, inv_l, inv_r)
        if not noise.may_have_two_scales(res_one, sigma):
            return one
        try:
            two = soft((one[0].R, one[0].t), one[1], sigma, None, homography, 2)
        except InputError:  # two scales leave too few pairs to solve on: one scale stands
            two = None
        if two is not None:
            res_two = _sampson_pose_px(two[0].R, two[0].t, lT, rT, inv_l, inv_r)
            if noise.two_scale_gain(res_one, res_two, sigma) > noise.two_scale_penalty(res_one, sigma):
                return two
        depth_dropped[0], noise_fit[0] = kept
        return one

    try:
        solution = None
        # Fast path, far from planar: the RANSAC model is in the basin of the global minimum
        # and refining it is the weighted Horn solution (Horn's global search and the
        # candidates' judgement cost 40 % of the time without outliers). Near planarity has
        # several minima close together: the full path below.
        final_path = "fast"
        maybe_planar, H_gate = _maybe_planar(l, r, inliers, res, s_r)
        if not maybe_planar:
            R0, t0_ = _pose_from_essential(best_E, l, r)
            # The final solve's near-planar test (the safety net of the gate) evaluates the
            # gate's robust homography instead of fitting its own.
            solution, inl_fast, sigma_fast, cut = soft_selected((R0, t0_), inliers, sigma, None, homography=H_gate)
            if not solution.info.get("near_planar"):
                inliers, sigma = inl_fast, sigma_fast
            else:
                solution = None
        if solution is None:
            final_path = f"planar_{NEAR_PLANAR_SEARCH}"
        if solution is None and NEAR_PLANAR_SEARCH == "local":
            # The competing minima of a near-planar scene lie near the RANSAC model and the
            # decompositions of the inliers' homography: a few local refinements, judged on
            # all the pairs, stand in for Horn's global search (see NEAR_PLANAR_SEARCH).
            R0, t0_ = _pose_from_essential(best_E, l, r)
            pose, H = _planar_candidates((R0, t0_), l, r, lT, rT, inv_l, inv_r, INLIER_SIGMAS * sigma, inliers,
                                         H_gate)
            # The final solve's near-planar test evaluates this robust homography of the
            # 3-sigma set instead of fitting its own to nearly the same pairs.
            solution, inliers, sigma, cut = soft_selected(pose, inliers, sigma, None, homography=H)
        elif solution is None:
            # Horn's global search once, on the hard 3-sigma set: every minimum (the planar
            # alternatives among them) is then judged on all the pairs, where a model that
            # gathers outliers loses the pairs it puts behind a camera.
            solution = solve_on(inliers, None, sigma)
            pose = _best_candidate(solution, l, r, lT, rT, inv_l, inv_r, INLIER_SIGMAS * sigma, inliers, s_r)
            solution, inliers, sigma, cut = soft_selected(pose, inliers, sigma, solution)
    except InputError as exc:  # e.g. fewer than 5 distinct pairs among the inliers
        return _failure(l, "too_few_inliers", f"the inliers do not determine a pose: {exc}",
                        samples, hypotheses, timings, t0)
    timings["final"] = time.perf_counter() - t_fin

    # --- competing minima: Horn's global search on the inliers, each minimum judged on all pairs ---
    t_comp = time.perf_counter()
    competitors = []
    loose = max(solution.rotation_sigma_deg, solution.baseline_sigma_deg) > COMPETITOR_SIGMA_DEG
    searched = COMPETITOR_SEARCH == "always" or (COMPETITOR_SEARCH == "loose" and loose)
    if searched:
        try:
            kept = (depth_dropped[0], noise_fit[0])

            def refit(pose):
                out = soft(pose, inliers_in, sigma_in, None, components=components)
                return (*out, (depth_dropped[0], noise_fit[0]))

            inliers_in, sigma_in = inliers, sigma
            components = 1 if kept[1] is None else kept[1].components
            solution, inliers, sigma, cut, extra, competitors = _compete(
                solution, inliers, sigma, cut, refit, rng, lT, rT, inv_l, inv_r, max(T, cut), components)
            depth_dropped[0], noise_fit[0] = kept if extra is None else extra
        except InputError:  # the inliers do not support a search: the answer stands, unchallenged
            competitors = []
    timings["competitors"] = time.perf_counter() - t_comp

    # --- degeneracy ---
    lT_in, rT_in = lT[:, inliers], rT[:, inliers]
    n_in = int(inliers.sum())
    rot_rms, R_rot = _rotation_only_rms_px(lT_in, rT_in, s_r[inliers])
    parallax = solver._median(_front_and_parallax(lT_in, rT_in, solution.R, solution.t)[2])
    # Cheirality of the four members over every pair the epipolar geometry explains (the
    # inlier mask has already dropped the pairs behind a camera for the chosen member).
    res_final = _sampson_pose_px(solution.R, solution.t, lT, rT, inv_l, inv_r)
    epipolar = np.abs(res_final) < cut
    counts = solver._family_cheirality(lT[:, epipolar], rT[:, epipolar], solution.R, solution.t)[0]
    best_count, second = int(counts[0]), int(np.max(counts[1:]))
    model = noise_fit[0]
    # With two inlier scales, each pair's squares weighted by its expected precision (the
    # statistic is then the weighted least-squares one; one scale: unweighted, as before).
    precision_in = None if model is None or model.components == 1 else model.weights(res_final[inliers])
    rotation_F, rotation_F_limit = _rotation_only_test(lT_in, rT_in, R_rot, res_final[inliers], inv_l[inliers],
                                                       inv_r[inliers], precision_in)
    close = [c for c in competitors if c["physical"] and c["distinct"] and c["delta_chi2"] < AMBIGUITY_CHI2]
    status, message = "ok", f"{n_in} of {len(l)} pairs are inliers (within {cut:.3g} px, sigma = {sigma:.3g} px)"
    R, t = solution.R, solution.t
    if n_in < MIN_INLIERS:
        status, message = "too_few_inliers", f"only {n_in} inliers (at least {MIN_INLIERS} needed)"
    elif rotation_F < rotation_F_limit:
        status = "pure_rotation"
        message = (f"a rotation alone explains the inliers (F = {rotation_F:.3g} against the general model, below "
                   f"its {100 * ROTATION_TEST_LEVEL:g} % point {rotation_F_limit:.3g}; transfer RMS {rot_rms:.3g} px): "
                   f"the baseline cannot be determined")
        R, t = R_rot, np.full(3, np.nan)
    elif close:
        c = min(close, key=lambda c: c["delta_chi2"])
        status = "ambiguous"
        message = (f"{len(close)} other physical {'minima' if len(close) > 1 else 'minimum'} explain the data as well: "
                   f"the nearest in cost differs by chi-square {c['delta_chi2']:.3g} (below {AMBIGUITY_CHI2:.4g}, the "
                   f"95 % point for 5 dof), {c['rotation_diff_deg']:.3g} deg in rotation and "
                   f"{c['baseline_diff_deg']:.3g} deg in baseline")
    elif solution.baseline_sigma_deg > BASELINE_SIGMA_MAX_DEG:
        status = "low_parallax"
        message = (f"the baseline direction is not determined: 1-sigma {solution.baseline_sigma_deg:.3g} deg "
                   f"(above {BASELINE_SIGMA_MAX_DEG:g} deg) at a median parallax of {parallax:.3g} deg")
    elif best_count - second < CHEIRALITY_MARGIN * epipolar.sum():
        status = "ambiguous_twisted_pair"
        message = (f"cheirality hardly separates the solution family: {best_count} against {second} of "
                   f"{int(epipolar.sum())} epipolar inliers in front of both cameras")
    elif solution.info.get("near_planar"):
        status = "near_planar"
        message += (f"; a homography explains the inliers almost as well (median transfer error "
                    f"{solution.info['homography_median']:.3g} px): the pose rests on the scene's relief")
    q = quat.from_matrix(R)
    timings["total"] = time.perf_counter() - t0
    return RobustResult(
        status=status, message=message, R=R, t=t, q=q, inliers=inliers, sigma_px=float(sigma),
        threshold_px=float(cut), solution=solution,
        rotation_sigma_deg=solution.rotation_sigma_deg, baseline_sigma_deg=solution.baseline_sigma_deg,
        rms_px=float(solution.rms_px), cheirality=counts, competing_minima=competitors,
        sigma_scale=np.ones(len(l)) if model is None else model.sigma_scale(res_final),
        information_scale=np.ones(len(l)) if model is None else model.information_scale(res_final),
        diagnostics={
            "samples": samples, "hypotheses": hypotheses, "local_optimisations": lo_runs,
            "sampling": "uniform" if prosac is None else "prosac",
            "inlier_ratio": n_in / len(l), "epipolar_inliers": int(epipolar.sum()), "homography_median_px": solution.info.get("homography_median"),
            "rotation_only_rms_px": rot_rms, "rotation_only_F": rotation_F, "rotation_only_F_limit": rotation_F_limit,
            "median_parallax_deg": parallax, "final_path": final_path, "competitor_search": searched,
            "depth_outliers": depth_dropped[0],
            "noise_model": None if model is None else model.describe(),
            "timings": timings,
        },
    )


_mixture_deviance = noise.mixture_deviance


def _mixture_covariance(solution, model, l, r, jac_l, jac_r, s_l, s_r):
    """``solution`` with the covariance of the two-scale mixture's own likelihood.

    The weighted solve's covariance treats each pair's weight as known; under the mixture
    each pair's scale is only inferred from its residual, and the observed information of
    the mixture likelihood (Louis' identity) subtracts what that inference costs: with the
    pixel residual ``e``, its gradient ``g`` in the pose parameters and the posterior over the
    components (outliers: precision 0),
    ``I = sum_i g g^T (E[1/s^2 | e] - e^2 Var[1/s^2 | e])``. The weights are then not
    trusted beyond what the residuals tell, and the predicted sigmas cover the errors
    (``tests/test_noise.py``); no rescaling by the fit's residual variance (the mixture
    has fitted its own scales). Where that information is not positive definite the
    solution is returned as it is.

    Parameters
    ----------
    solution : stereo_ro.RelativeOrientation
    model : stereo_ro.noise.NoiseModel
        Two scales.
    l, r : (M, 3) ndarray
        The inliers' rays.
    jac_l, jac_r : (M, 3, 2) ndarray or None
    s_l, s_r : (M,) ndarray
        Pixels per radian (used without Jacobians).
    """
    cov_l = solver._direction_covariances("left", l, None, s_l, jac_l)[0]
    cov_r = solver._direction_covariances("right", r, None, s_r, jac_r)[0]
    res, _, _, J = solver.sampson_residuals(l, r, solution.R, -solution.t, np.transpose(cov_l, (2, 0, 1)),
                                            np.transpose(cov_r, (2, 0, 1)), jacobian=True,
                                            basis=solution.covariance_basis)
    precision, spread = model.precision_moments(res)
    information = (J * (precision - res * res * spread)[:, None]).T @ J
    return solver.with_information(solution, information, floor=1e-12)


def _rotation_only_test(lT, rT, R_rot, res_px, inv_l, inv_r, weights=None):
    """F test of the rotation-only model (``r = R l``) against the general one on the inliers.

    Rotation only: each pair's 2-D discrepancy ``r x R l`` (radians) with the noise of both
    images, ``chi2_rot = sum |r x R l|^2 / (1/s_l^2 + 1/s_r^2)`` in px^2 (2 dof a pair, 3
    parameters: ``2N - 3``). General: ``chi2_gen = sum e^2`` of the Sampson distances (1 dof
    a pair once its depth is fitted, 5 parameters: ``N - 5``). Rotation only is the general
    model with every point at infinity, so the excess ``chi2_rot - chi2_gen`` has ``N + 2``
    degrees of freedom under pure rotation, and ``F = (excess / (N + 2)) / (chi2_gen / (N - 5))``
    follows ``F(N + 2, N - 5)`` whatever the noise scale. ``weights`` (N,), optional: each
    pair's relative precision where the noise scale varies from pair to pair.

    Returns
    -------
    F, limit : float
        The statistic and its ``ROTATION_TEST_LEVEL`` quantile (pure rotation is not rejected
        below it); ``inf, 0`` with fewer than 7 pairs.
    """
    from scipy.special import fdtri

    n = lT.shape[1]
    if n < 7:
        return np.inf, 0.0
    c = solver._cross_rows(rT, R_rot @ lT)
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    chi2_rot = float(np.sum(w * np.einsum("in,in->n", c, c) / (inv_l + inv_r)))
    chi2_gen = float((w * res_px) @ res_px)
    excess = max(chi2_rot - chi2_gen, 0.0) / (n + 2)
    F = excess / max(chi2_gen / (n - 5), 1e-300) if chi2_gen > 0 else (np.inf if excess > 0 else 0.0)
    return float(F), float(fdtri(n + 2, n - 5, ROTATION_TEST_LEVEL))


def _compete(solution, inliers, sigma, cut, refit, rng, lT, rT, inv_l, inv_r, search_cut, components=1):
    """The answer among every minimum of Horn's global search, and the competing minima.

    The final stage starts from one basin (the RANSAC model's, or the near-planar
    candidates'). Where the minimal samples are ill-conditioned (a narrow field of view, a
    small object: the rotation/translation confusion) every all-inlier sample can land in
    the basin of a wrong minimum, and the stopping bound of RANSAC, which promises an
    all-inlier sample and not the global basin, stops there. Horn's multi-start search (its
    cost does not grow with the number of rays) on the pairs within ``search_cut`` of the
    answer (the RANSAC threshold: a wrong minimum's EM keeps only the pairs near it, while
    the search needs those of the others too) finds the other minima; each is judged
    on all pairs by :func:`_mixture_deviance` with pairs behind a camera beyond their noise
    counted as outliers (cheirality is part of the criterion), those within
    ``COMPETITOR_REFIT_CHI2`` of the answer are re-fitted by EM (``refit``) from there, and
    the lowest deviance is the answer, provided the MSAC judgement with cheirality on all
    pairs (:func:`_msac_judge`) agrees that it beats the answer it replaces.

    Parameters
    ----------
    solution, inliers, sigma, cut
        The answer so far (:func:`estimate_relative_orientation`'s soft()).
    refit : callable
        ``refit(pose) -> (solution, inliers, sigma, cut, extra)``: EM from a pose.
    rng : numpy.random.Generator
        For the search's starts.
    lT, rT : (3, N) ndarray
    inv_l, inv_r : (N,) ndarray
    search_cut : float
        Pixels: the search runs on the inliers, and on them with the pairs within this of the
        answer.
    components : {1, 2}
        The inlier scales of the answer's noise model: every minimum is judged with as many.

    Returns
    -------
    solution, inliers, sigma, cut, extra
        The answer (``extra`` is None when it is the one given).
    competitors : list of dict
        See :attr:`RobustResult.competing_minima`.
    """
    noise_l, noise_r = sigma * np.sqrt(inv_l), sigma * np.sqrt(inv_r)
    half_width = 25.0 * sigma  # one outlier range for every deviance compared

    def judge(R, t):
        res = _sampson_pose_px(R, t, lT, rT, inv_l, inv_r)
        behind = geometry.behind_beyond_noise(lT, rT, R, t, noise_l, noise_r)
        return _mixture_deviance(res, behind, sigma, half_width, components), res, behind

    def same(a, b, ref):
        rot = np.rad2deg(geometry.rotation_angle(a[0], b[0]))
        base = np.rad2deg(geometry.direction_angle(a[1], b[1]))
        return (rot < max(0.1 * ref.rotation_sigma_deg, np.rad2deg(SAME_POSE_RAD))
                and base < max(0.1 * ref.baseline_sigma_deg, np.rad2deg(SAME_POSE_RAD)))

    res0 = _sampson_pose_px(solution.R, solution.t, lT, rT, inv_l, inv_r)
    wide = inliers | (np.abs(res0) < search_cut)
    found, seen = [], []
    # The search on the inliers, and on the wider set where it differs: a wrong minimum's EM
    # keeps only the pairs near it (the object ring's pair21: 43 of 94), while a few outliers
    # in the wider set can hide a narrow unit-weight basin (object_orbit n = 60 at 20 %).
    for mask in (inliers, wide) if wide.sum() > inliers.sum() else (inliers,):
        lT_s, rT_s = np.ascontiguousarray(lT[:, mask]), np.ascontiguousarray(rT[:, mask])
        # The group's rotations and a random cover in one batch: the unit-weight basin of the
        # truth's family can be narrow enough to fall between the group's rotations
        # (object_orbit n = 60: 1 of 2 misses).
        families = solver.search_families(lT_s, rT_s, rng, starts=COMPETITOR_RANDOM_STARTS,
                                          max_starts=COMPETITOR_MAX_STARTS, start_strategy="group+random")
        for m in families[:COMPETITOR_FAMILIES]:
            # The same family found on the other set needs no second refinement.
            if any(solver._same_family(m.q, m.d, q0, d0, 1e-5) for q0, d0 in seen):
                continue
            seen.append((m.q, m.d))
            # The unit-weight minima of a narrow field are far from the weighted ones (the
            # unit-weight error favours a baseline along the line of sight): each is refined.
            R1, b1 = _refine_on(lT_s.T, rT_s.T, inv_l[mask], inv_r[mask], m.R, -m.t)
            found.append((R1, -b1))
    current = {"solution": solution, "inliers": inliers, "sigma": sigma, "cut": cut, "extra": None,
               "pose": (solution.R, solution.t), "refitted": True}
    current["deviance"] = judge(*current["pose"])[0]
    entries = [current]
    for pose in found:
        if any(same(pose, e["pose"], solution) for e in entries):
            continue
        entries.append({"pose": pose, "deviance": judge(*pose)[0], "refitted": False, "cut": INLIER_SIGMAS * sigma})
    for e in entries[1:]:
        if e["deviance"] > current["deviance"] + COMPETITOR_REFIT_CHI2:
            continue
        try:
            sol_k, inl_k, sig_k, cut_k, extra = refit(e["pose"])
        except InputError:  # EM from there keeps too few pairs to solve on: reported as judged
            continue
        e.update(solution=sol_k, inliers=inl_k, sigma=sig_k, cut=cut_k, extra=extra, pose=(sol_k.R, sol_k.t),
                 refitted=True, deviance=judge(sol_k.R, sol_k.t)[0])
    # Refits that came back to a pose already listed are that minimum.
    unique = []
    for e in sorted(entries, key=lambda e: e["deviance"]):
        if not any(same(e["pose"], u["pose"], u.get("solution") or solution) for u in unique):
            unique.append(e)
    best = next(e for e in unique if e["refitted"])
    if best is not current:
        # Leaving the answer takes the MSAC judgement with cheirality on all pairs too (the
        # near-planar stage's criterion): where the two disagree the answer stays, and the
        # competitor (a negative delta_chi2) makes it ambiguous.
        l_all, r_all = lT.T, rT.T
        cut3 = INLIER_SIGMAS * sigma
        stay = _msac_judge(*current["pose"], l_all, r_all, lT, rT, inv_l, inv_r, cut3)[0]
        move = _msac_judge(*best["pose"], l_all, r_all, lT, rT, inv_l, inv_r, cut3)[0]
        if move >= stay:
            best = current
    answer = best["solution"]
    d_best, res_best, behind_best = judge(*best["pose"])
    behind_answer = int(np.sum(behind_best & (np.abs(res_best) < best["cut"])))
    competitors = []
    for e in unique:
        if e is best:
            continue
        R, t = e["pose"]
        _, res, behind = judge(R, t)
        within = np.abs(res) < e["cut"]
        n_behind = int(np.sum(behind & within))
        rot = float(np.rad2deg(geometry.rotation_angle(R, answer.R)))
        base = float(np.rad2deg(geometry.direction_angle(t, answer.t)))
        mahalanobis2 = solver.pose_mahalanobis2(answer.R, answer.t, answer.covariance, answer.covariance_basis, R, t)
        competitors.append({
            "R": R, "t": t, "q": quat.from_matrix(R), "delta_chi2": float(e["deviance"] - d_best),
            "inliers": int(within.sum()), "behind": n_behind, "in_front": int(within.sum()) - n_behind,
            "physical": n_behind <= behind_answer,
            "rotation_diff_deg": rot, "baseline_diff_deg": base,
            "mahalanobis2": mahalanobis2,
            "distinct": bool(mahalanobis2 > AMBIGUITY_CHI2 and (rot > DISTINCT_SIGMAS * answer.rotation_sigma_deg
                                                                or base > DISTINCT_SIGMAS * answer.baseline_sigma_deg)),
            "refitted": bool(e["refitted"]),
        })
    return answer, best["inliers"], best["sigma"], best["cut"], best["extra"], competitors


def _front_and_parallax(lT, rT, R, t):
    """Which pairs triangulate in front of both cameras, for ``(R, t)`` and for ``(R, -t)``, and their parallax.

    The signs of the midpoint depths of :func:`geometry.triangulate_midpoint` (times its
    determinant ``1 - (l'.r)^2 >= 0`` for unit rays): ``(t.r)(l'.r) - t.l'`` along the
    left ray and ``t.r - (l'.r)(t.l')`` along the right one; reversing ``t`` flips both,
    so one evaluation serves both signs. Rays without parallax are in front for either
    sign when they point the same way (a far point).

    Parameters
    ----------
    lT, rT : (3, N) ndarray
        Unit rays, by component.
    R, t : (3, 3), (3,) ndarray

    Returns
    -------
    front, front_reversed : (N,) ndarray of bool
    parallax_deg : (N,) ndarray
        :func:`_parallax_deg`: the angle between ``R l`` and ``r``, degrees.
    """
    lp = R @ lT
    lr = np.einsum("in,in->n", lp, rT)
    lt = t @ lp
    rt = t @ rT
    depth_l = rt * lr - lt
    depth_r = rt - lr * lt
    front = (depth_l > 0) & (depth_r > 0)
    front_reversed = (depth_l < 0) & (depth_r < 0)
    c = solver._cross_rows(lp, rT)
    sin = np.sqrt(np.einsum("in,in->n", c, c))
    far = 1.0 - lr * lr <= 1e-14
    if far.any():
        front |= far & (lr > 0)
        front_reversed |= far & (lr > 0)
    return front, front_reversed, np.rad2deg(np.arctan2(sin, lr))


def _in_front(lT, rT, R, t, noise_angle):
    """Pairs that triangulate in front of both cameras, or whose parallax is within the noise.

    Parameters
    ----------
    lT, rT : (3, N) ndarray
        Unit rays, by component.
    R, t : (3, 3), (3,) ndarray
    noise_angle : (N,) ndarray
        Radians: below this parallax the sign of a depth means nothing (a far point).

    Returns
    -------
    (N,) ndarray of bool
    """
    front, _, parallax = _front_and_parallax(lT, rT, R, t)
    return front | (parallax < np.rad2deg(noise_angle))


def _maybe_planar(l, r, inliers, res, s_r):
    """Whether a homography might explain the inliers: the gate of the fast final path.

    A Cauchy-reweighted homography (two passes) on an even subset of at most
    ``PLANAR_GATE_RAYS`` inliers, against ``PLANAR_GATE_RATIO`` times the solver's planarity
    threshold (``PLANAR_MEDIAN_RATIO`` times the median |Sampson distance|): generous, since
    a wrong "far from planar" costs a minimum and a wrong "maybe" only time.

    Returns
    -------
    maybe : bool
    H : (3, 3) ndarray
        The homography (a start for :func:`_planar_candidates`).
    """
    idx = np.flatnonzero(inliers)
    sub = idx[np.linspace(0, len(idx) - 1, min(len(idx), PLANAR_GATE_RAYS)).astype(int)]
    H, sin_res = solver._robust_homography_rows(np.ascontiguousarray(l[sub].T), np.ascontiguousarray(r[sub].T),
                                                iterations=2)
    limit = solver.PLANAR_MEDIAN_RATIO * float(np.median(np.abs(res[sub])))
    return float(np.median(sin_res * s_r[sub])) < PLANAR_GATE_RATIO * limit, H


def _parallax_outliers(parallax_deg, inliers, noise_angle):
    """Inliers whose parallax is far beyond the inliers' own (see ``PARALLAX_TAIL_RATIO``).

    Parameters
    ----------
    parallax_deg : (N,) ndarray
        :func:`_parallax_deg` of every pair at the pose, degrees.
    inliers : (N,) ndarray of bool
    noise_angle : (N,) ndarray
        Radians: the epipolar cut as an angle in the right image.

    Returns
    -------
    (N,) ndarray of bool
        All False when none, or too many to be outliers.
    """
    out = np.zeros(len(parallax_deg), bool)
    if inliers.sum() < 20:  # a percentile of a handful says nothing
        return out
    par = parallax_deg
    limit = PARALLAX_TAIL_RATIO * _percentile(par[inliers], 95.0) + np.rad2deg(noise_angle)
    tail = inliers & (par > limit)
    if tail.sum() <= max(2, PARALLAX_TAIL_MAX_FRACTION * inliers.sum()):
        out = tail
    return out


def _percentile(x, q):
    """``np.percentile(x, q)`` (linear interpolation) of a 1-D array by one partition: a fifth of the time."""
    pos = (x.size - 1) * q / 100.0
    lo = int(np.floor(pos))
    hi = min(lo + 1, x.size - 1)
    p = np.partition(x, [lo, hi])
    return float(p[lo] + (p[hi] - p[lo]) * (pos - lo))


def _msac_judge(R, t, l, r, lT, rT, inv_l, inv_r, threshold):
    """MSAC score on all pairs of the better of ``(R, t)`` and ``(R, -t)``, pairs behind a camera counted as outliers.

    The two signs have the same Sampson distances and opposite depths
    (:func:`_front_and_parallax`): one evaluation judges both.

    Returns
    -------
    score : float
        ``sum e^2`` over the pairs within ``threshold`` (pixels) and in front, plus
        ``threshold^2`` for each of the others.
    good : (N,) ndarray of bool
        Those pairs.
    t : (3,) ndarray
        ``t`` or ``-t``, whichever scores lower (``t`` on a tie).
    """
    res = _sampson_pose_px(R, t, lT, rT, inv_l, inv_r)
    front, front_reversed, parallax = _front_and_parallax(lT, rT, R, t)
    within = np.abs(res) < threshold
    far = parallax < np.rad2deg(threshold * np.sqrt(inv_r))  # depth signs mean nothing there
    best = None
    for sign, ahead in ((1.0, front), (-1.0, front_reversed)):
        good = within & (ahead | far)
        score = float(np.sum(res[good] ** 2) + (len(res) - good.sum()) * threshold**2)
        if best is None or score < best[0]:
            best = (score, good, sign * t)
    return best


def _planar_candidates(pose, l, r, lT, rT, inv_l, inv_r, threshold, inliers, H_start=None):
    """The near-planar scene's best pose among the RANSAC model and the homography's motions.

    In a near-planar scene the minima of the coplanarity error that compete with the true
    one sit near the motions of the homography that explains the inliers (the planar
    ambiguity: two motions, each with ``t`` and ``-t``). Candidates: ``pose`` (the RANSAC
    model) and, for each motion of :func:`geometry.decompose_homography` of a robust
    homography of the inliers, the sign of ``t`` that puts more pairs in front. Each is
    refined on its own inliers among all the pairs (the planar alternative of a model that
    has gathered outliers is not a minimum on that model's inliers) and judged by
    :func:`_msac_judge` on all of them: a model that gathers outliers loses the pairs it
    puts behind a camera.

    Parameters
    ----------
    pose : tuple of (3, 3) and (3,) ndarray
        ``(R, t)``.
    l, r : (N, 3) ndarray
        Unit rays; ``lT, rT`` the same laid out (3, N).
    inv_l, inv_r : (N,) ndarray
        ``1 / pixel_scale^2``.
    threshold : float
        Inlier cut on the Sampson distance, pixels.
    inliers : (N,) ndarray of bool
        The pairs the homography is fitted to.
    H_start : (3, 3) ndarray, optional
        A robust homography of a subset of them (the gate's, :func:`_maybe_planar`): two
        Cauchy re-weightings on all of them from there instead of four from the plain fit.

    Returns
    -------
    (R, t) : tuple of (3, 3) and (3,) ndarray
    H : (3, 3) ndarray
        The robust homography of the inliers.
    """
    lT_in, rT_in = lT[:, inliers], rT[:, inliers]
    if H_start is None:
        H, _ = solver._robust_homography_rows(lT_in, rT_in)
    else:
        start = (H_start, solver._transfer_sines(H_start @ lT_in, rT_in))
        H, _ = solver._robust_homography_rows(lT_in, rT_in, iterations=2, plain=start)
    motions = [(Rh, th / np.linalg.norm(th)) for Rh, th, _ in geometry.decompose_homography(H)
               if np.linalg.norm(th) > 1e-12]
    # The RANSAC model is judged as it is, already refined on its own inliers: refined again
    # on its judged inliers it would fit the outliers it gathered, and win near-ties it
    # should lose (measured: 4 gross failures in 800 near_planar trials, all of them so).
    best_score, _, t = _msac_judge(*pose, l, r, lT, rT, inv_l, inv_r, threshold)
    best = (pose[0], t)
    # decompose_homography lists each motion as (R, t), (R, -t): one judgement picks the sign.
    for R, t in motions[::2]:
        score, good, t = _msac_judge(R, t, l, r, lT, rT, inv_l, inv_r, threshold)
        if good.sum() >= 6:
            R, b = _refine_on(l[good], r[good], inv_l[good], inv_r[good], R, -t)
            score, _, t = _msac_judge(R, -b, l, r, lT, rT, inv_l, inv_r, threshold)
        if score < best_score:
            best, best_score = (R, t), score
    return best, H


def _best_candidate(solution, l, r, lT, rT, inv_l, inv_r, threshold, inliers, s_r):
    """The pose with the best MSAC score on all pairs, pairs behind a camera counted as outliers.

    Candidates: the refined minima of ``solution`` and, for a near-planar scene, the
    decompositions of a robust homography of the inliers, each refined on its own
    inliers among all pairs (the planar alternative of a model that has gathered
    outliers is not a minimum on that model's inliers).
    """
    poses = [(m.R, m.t) for m in solution.minima if m.cost is not None and m.R is not solution.R]
    # Outliers are known to be among these pairs: the homography is always fitted robustly,
    # on an even subset for the test and on all the inliers for the decomposition.
    idx = np.flatnonzero(inliers)
    sub = idx[np.linspace(0, len(idx) - 1, min(len(idx), solver.PLANAR_TEST_RAYS)).astype(int)]
    _, sin_res = geometry.robust_homography_from_rays(l[sub], r[sub])
    sigma = threshold / INLIER_SIGMAS  # the solution's residuals are in units of sigma
    # Always the robust fit: a plain one, gated as in the solver, misses planes here (the
    # set of a wrong minimum holds outliers; measured: 2 of 10 near-planar trials at 50 %).
    planar = float(np.median(sin_res * s_r[sub])) < solver.PLANAR_MEDIAN_RATIO * sigma * float(
        np.median(np.abs(solution.residuals)))
    if solution.info.get("near_planar") or planar:
        H, _ = geometry.robust_homography_from_rays(l[idx], r[idx])
        poses += [(Rh, th / np.linalg.norm(th)) for Rh, th, _ in geometry.decompose_homography(H)
                  if np.linalg.norm(th) > 1e-12]

    def judge(R, t):
        res = _sampson_pose_px(R, t, lT, rT, inv_l, inv_r)
        good = (np.abs(res) < threshold) & _in_front(lT, rT, R, t, threshold * np.sqrt(inv_r))
        return float(np.sum(res[good] ** 2) + (len(res) - good.sum()) * threshold**2), good

    best, best_score = (solution.R, solution.t), judge(solution.R, solution.t)[0]
    for R, t in poses:
        score, good = judge(R, t)
        if good.sum() >= 6 and not any(R is m.R for m in solution.minima):
            R, b = _refine_on(l[good], r[good], inv_l[good], inv_r[good], R, -t)
            t = -b
            score, _ = judge(R, t)
        # The solution's own minimum reached again (to within the refinements' different
        # weights) is not a different candidate.
        same = (geometry.rotation_angle(R, solution.R) < SAME_POSE_RAD
                and geometry.direction_angle(t, solution.t) < SAME_POSE_RAD)
        if score < best_score and not same:
            best, best_score = (R, t), score
    return best


def _draw_samples(rng, n, count, m=5):
    """``count`` samples of ``m`` distinct indices in ``[0, n)``, uniformly, as (count, m).

    Rejection: rows of ``m`` uniform indices, those with a repeat dropped. An eighth more
    rows than still needed (a repeat among 5 of 200 pairs: 5 %), not twice as many: half
    the drawing and sorting.
    """
    parts, got = [], 0
    while got < count:
        need = count - got
        cand = rng.integers(0, n, size=(need + need // 8 + 8, m))
        s = np.sort(cand, axis=1)
        parts.append(cand[np.all(s[:, 1:] != s[:, :-1], axis=1)])
        got += len(parts[-1])
    out = parts[0] if len(parts) == 1 else np.concatenate(parts)
    return out[:count]


def _check_scores(scores, n):
    """``scores`` as a finite (n,) float array, or InputError."""
    try:
        q = np.asarray(scores, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("scores must be numbers, one per pair") from None
    if q.shape != (n,):
        raise InputError(f"scores must have one value per pair ({n}), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InputError(f"scores must be finite ({int(np.sum(~np.isfinite(q)))} are not)")
    return q


class _Prosac:
    """PROSAC's progressive sampling and its stopping bound (Chum & Matas, CVPR 2005).

    The pairs in order of their scores (stable: ties keep their order). Sample ``t`` (from
    1) is drawn from the best ``n(t)`` pairs, the smallest ``n >= m`` with ``T'_n >= t``:
    their ``n(t)``-th and ``m - 1`` others of the ``n(t) - 1`` before it, uniformly. ``T'_n``
    grows as the number of uniform samples of ``PROSAC_GROWTH_SAMPLES`` that fall within the
    best ``n`` (``T_n = T_N C(n, m) / C(N, m)``, ``T'_{n+1} = T'_n + ceil(T_{n+1} - T_n)``).
    The first ``T'_n`` samples lie within the best ``n`` pairs.
    """

    def __init__(self, scores, confidence, m=5):
        N = len(scores)
        self.order = np.argsort(scores, kind="stable")
        self.m, self.confidence = m, confidence
        sizes = np.arange(m, N + 1)
        # T_n / T_N = prod_i (n - i) / (N - i), in logarithms (no overflow at large N)
        log_frac = np.zeros(len(sizes))
        for i in range(m):
            log_frac += np.log(np.maximum(sizes - i, 1)) - np.log(N - i)
        T_n = PROSAC_GROWTH_SAMPLES * np.exp(log_frac)
        T_prime = np.ones(len(sizes))
        T_prime[1:] = 1 + np.cumsum(np.maximum(np.ceil(np.diff(T_n)), 0))
        self.sizes, self.T_prime = sizes, T_prime

    def draw(self, rng, done, count):
        """Samples ``done + 1 .. done + count`` as (count, m) indices into the pairs."""
        m = self.m
        t = np.arange(done + 1, done + count + 1)
        n_t = self.sizes[np.minimum(np.searchsorted(self.T_prime, t, side="left"), len(self.sizes) - 1)]
        pos = np.empty((count, m), np.int64)
        pos[:, 0] = n_t - 1
        todo = np.arange(count)
        while len(todo):
            k = n_t[todo] - 1  # the others come from the best n(t) - 1
            cand = (rng.random((len(todo), m - 1)) * k[:, None]).astype(np.int64)
            s = np.sort(cand, axis=1)
            ok = np.all(s[:, 1:] != s[:, :-1], axis=1)
            pos[todo[ok], 1:] = cand[ok]
            todo = todo[~ok]
        return self.order[pos]

    def needed(self, inliers):
        """Samples after which the best ``n`` pairs of some size hold an all-inlier sample at
        ``confidence`` (inf if none can): the least ``k_n`` over the sizes whose inliers pass the
        non-randomness test and from which ``k_n`` samples will have been drawn (``T'_n >= k_n``)."""
        from scipy.special import bdtrc  # the binomial tail, a ufunc

        m = self.m
        counts = np.cumsum(inliers[self.order])[self.sizes - 1]
        w = counts / self.sizes
        with np.errstate(divide="ignore"):
            p = w**m
            k = np.where(p >= 1, 1.0, np.ceil(np.log(1.0 - self.confidence) / np.log1p(-np.minimum(p, 1 - 1e-16))))
        k = np.where(p > 0, k, np.inf)
        # Non-random: a wrong model has the best n's inliers beyond its sample's m pairs
        # (at least counts - m of the other n - m) with probability at most PROSAC_RANDOMNESS.
        chance = bdtrc(np.maximum(counts - m - 1, 0), self.sizes - m, PROSAC_WRONG_INLIER_RATIO)
        ok = (counts > m) & (chance <= PROSAC_RANDOMNESS) & (self.sizes >= PROSAC_MIN_SET) & (self.T_prime >= k)
        return float(np.min(k[ok])) if np.any(ok) else np.inf


def _samples_needed(inlier_ratio, confidence, m=5):
    """Samples for ``confidence`` of one all-inlier sample at this inlier ratio."""
    p = inlier_ratio**m
    if p <= 0:
        return np.inf
    if p >= 1:
        return 1
    return int(np.ceil(np.log(1.0 - confidence) / np.log(1.0 - p)))


def _refine_on(l, r, inv_l, inv_r, R, b, leverage=False):
    """The solver's weighted LM on a subset, with isotropic 1 px covariances.

    With ``leverage``, also the leverage of each pair at the result, (M,): the diagonal
    of the hat matrix ``J^T (J J^T)^-1 J`` of the 5 pose parameters (sums to 5).
    """
    # Isotropic covariances (I - l l^T) inv_l: the solver's closed form needs only the scales.
    data = solver._RayData(np.ascontiguousarray(l.T), np.ascontiguousarray(r.T), None, None, inv_l, inv_r)
    R1, b1, _, _, (_, J) = solver._refine_exact(data, R, b, max_iterations=10)
    if not leverage:
        return R1, b1
    try:
        h = np.einsum("in,ij,jn->n", J, np.linalg.inv(J @ J.T), J)
    except np.linalg.LinAlgError:
        h = np.zeros(J.shape[1])
    return R1, b1, np.clip(h, 0.0, 1.0 - 1e-6)


def _failure(l, status, message, samples, hypotheses, timings, t0):
    timings["total"] = time.perf_counter() - t0
    nan3 = np.full(3, np.nan)
    return RobustResult(status=status, message=message, R=np.full((3, 3), np.nan), t=nan3,
                        q=np.full(4, np.nan), inliers=np.zeros(len(l), bool), sigma_px=np.nan,
                        threshold_px=np.nan, solution=None, rotation_sigma_deg=np.nan,
                        baseline_sigma_deg=np.nan, rms_px=np.nan, cheirality=np.zeros(4, int),
                        diagnostics={"samples": samples, "hypotheses": hypotheses, "timings": timings})
