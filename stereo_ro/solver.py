"""Least-squares relative orientation without an initial guess (Horn 1991, §1-2).

:func:`relative_orientation` runs Horn's iteration from many starting rotations at
once, groups the minima into the 8-fold families of §1B, picks the physical member
of each family by cheirality, refines the candidates with image-plane weights and
returns the best, with its uncertainty.

The error model
---------------
Each unit ray ``l`` carries a direction covariance ``S_l`` (3x3, radians^2, in its
camera's frame): ``sigma_px^2 J J^T`` from the pixel Jacobian ``J = d ray / d pixel``,
or ``(sigma_px / s)^2 (I - l l^T)`` from a pixels-per-radian scale ``s``. The
first-order variance of the coplanarity error ``e = b . (l' x r)`` is

    V = (r x b)^T R S_l R^T (r x b) + (b x l')^T S_r (b x l')

and ``w = 1 / V`` is eq. 17's weight: where the rays are coplanar the two agree
(``tests/test_solver.py`` checks it), and ``V`` stays finite for rays without
parallax where eq. 17 is 0/0. ``e / sqrt(V)`` is then the Sampson distance: with
1 px covariances it is the smallest image displacement, in pixels, that makes the
pair coplanar. The default refinement minimises ``sum e^2 / V(q, d)`` itself
(Levenberg-Marquardt on the 5-dimensional manifold); ``weighting="paper"`` keeps
the paper's scheme of weights held constant within each step of eq. 28, whose fixed
point is not a minimum of that sum (``docs/METHOD.md``).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import numpy as np

from . import geometry, horn
from . import quaternion as quat
from .errors import InputError

__all__ = ["relative_orientation", "RelativeOrientation", "Minimum", "sampson_residuals"]

START_STRATEGIES = ("random", "group", "hemisphere")
# A family more than this multiple of the best unit-weight error does not extend the search.
COMPETITIVE_COST_RATIO = 10.0
# Candidates whose weighted error before refinement exceeds this multiple of the best
# refined one are not refined (a chi-square excess far beyond chance).
HOPELESS_COST_RATIO = 2.0
# Near-planar when the homography's median transfer error is below this multiple of the
# pose's median |Sampson distance|. Pure noise gives about 2.5: the transfer error is 2-D
# with noise from both images (Rayleigh median 1.18 * sqrt(2) sigma against 0.67 sigma).
PLANAR_MEDIAN_RATIO = 5.0
PLANAR_TEST_RAYS = 200
# The robust homography is fitted only when the plain fit is within this factor of the
# planarity threshold (a few outliers among the rays inflated it 5x in the tests).
PLANAR_ROBUST_GATE = 6.0
# The refinement stops once a step is below this many standard deviations of the estimate.
STEP_IN_SIGMAS = 1e-2
# The search only has to tell the minima apart; the weighted refinement polishes them.
SEARCH_STEP_TOLERANCE = 1e-5
# 1 - |cos| of 1e-6 is about 1.4e-3 rad: well inside the basin of the minimum joined.
SEARCH_MERGE_TOLERANCE = 1e-6
# §2B's abandonment rule: "smaller by a reasonable fraction, say 1%". Measured on
# 1000-ray scenes, 5% on two steps in a row cuts the search's longest path from 15 to
# 10 steps; a start abandoned below the best converged error is finished anyway.
SEARCH_MIN_PROGRESS = 0.05
SEARCH_PATIENCE = 2
WEIGHTINGS = ("exact", "paper", "none")
# Competing minima: a chi-square difference below the 95 % point for 5 dof (the pose's)
# cannot tell two minima apart; a minimum inside the answer's own 95 % confidence region (its
# squared Mahalanobis distance under the answer's covariance below the same point) is not a
# distinct answer (pose_mahalanobis2), nor is one within DISTINCT_SIGMAS of its predicted
# sigmas (rotation and baseline): both are required.
AMBIGUITY_CHI2 = 11.0705
DISTINCT_SIGMAS = 2.0
# Refined candidates closer than this (radians, rotation and baseline) are one minimum (the
# refinement stops at 1/100 of a sigma, so two routes into one minimum differ by about that).
SAME_MINIMUM_RAD = 1e-4
# The floor of a variance; np.finfo's lookup costs more than the rest of a row operation.
_TINY = np.finfo(float).tiny


@dataclass
class Minimum:
    """One distinct minimum (an 8-fold family of §1B) of the unit-weight error.

    Attributes
    ----------
    q, d : (4,) ndarray
        The member chosen by cheirality, after refinement when it was refined.
    R, t : (3, 3), (3,) ndarray
        Its pose, ``X_right = R @ X_left + t``, ``|t| = 1``.
    cost_unit : float
        ``sum e^2`` with unit weights (eq. 15, ``w = 1``), unit rays.
    cost : float or None
        ``sum e^2 / V`` after weighted refinement; None when not refined.
    cheirality : (4,) ndarray of int
        Rays in front of both cameras for the members ``(q, d), (q, -d), (d, q), (d, -q)``
        of the family at the unit-weight minimum (``q, d`` as found by the search).
    starts : int
        Starts that converged to this family.
    cheirality_refined : (4,) ndarray of int or None
        The same counts after refinement, for the members of the refined ``(q, d)``
        (the first is the chosen one); None when not refined.
    source : str
        ``"search"`` (Horn's multi-start iteration), ``"homography"`` (a decomposition
        of the best-fit homography, added for near-planar scenes) or ``"initial"`` (the
        ``initial_pose`` given).
    chi2 : float or None
        The criterion the answer is chosen by (refined minima only): ``cost / s^2`` plus,
        for every pair that triangulates behind a camera, ``(rho / sigma_rho)^2`` (its inverse
        depth over its noise: the chi-square of moving it to infinity, the nearest physical
        point), ``s^2`` the best minimum's ``cost / (N - 5)`` (:func:`_cheirality_chi2`).
    delta_chi2 : float or None
        ``chi2`` above the answer's (0 for the answer).
    behind : int or None
        Pairs behind a camera beyond their noise (:func:`geometry.behind_beyond_noise`).
    """

    q: np.ndarray
    d: np.ndarray
    R: np.ndarray
    t: np.ndarray
    cost_unit: float
    cost: float | None
    cheirality: np.ndarray
    starts: int
    cheirality_refined: np.ndarray | None = None
    source: str = "search"
    chi2: float | None = None
    delta_chi2: float | None = None
    behind: int | None = None


@dataclass
class RelativeOrientation:
    """The least-squares relative orientation of two cameras.

    Attributes
    ----------
    R : (3, 3) ndarray
        ``R_right_from_left``: ``X_right = R @ X_left + t``.
    t : (3,) ndarray
        ``t_right_from_left``, unit length (the baseline is the unit of length).
    q : (4,) ndarray
        Unit quaternion of ``R``, ``(w, x, y, z)`` with ``w >= 0``.
    d : (4,) ndarray
        Horn's ``d = b q`` (eq. 8), with the sign of ``q``.
    baseline : (3,) ndarray
        Horn's ``b = -t``: left centre to right centre, right coordinates.
    cost : float
        ``sum e_i^2 / V_i`` at the solution: the sum of squared normalised residuals.
    rms_px : float or None
        Root-mean-square Sampson distance in pixels (1 px covariances); None when no
        pixel scale or ray Jacobian was given.
    residuals : (N,) ndarray
        Normalised residuals ``e_i / sqrt(V_i)`` (units of the given sigma).
    iterations : int
        Refinement iterations of the chosen solution.
    minima : list of Minimum
        The distinct minima found, lowest unit-weight cost first.
    depths : (N, 2) ndarray
        Distance along the left and the right ray to each triangulated point (units of |t|).
    points : (N, 3) ndarray
        Midpoint-triangulated points in left-camera coordinates.
    covariance : (5, 5) ndarray
        Covariance of ``(omega, beta)``: ``R_true = exp([omega]x) R`` (omega in radians,
        right-camera frame) and ``b_true = normalize(b + covariance_basis @ beta)``.
    covariance_basis : (3, 2) ndarray
        Orthonormal basis of the tangent plane of ``b``.
    rotation_sigma_deg, baseline_sigma_deg : float
        Root-mean-square angle errors, ``sqrt(trace)`` of the rotation and the baseline
        blocks of ``covariance``, in degrees.
    noise_scale : float
        ``sqrt(cost / (N - 5))``: the residual-based estimate of the noise relative to
        the given sigma (1 when the sigma is right).
    info : dict
        ``starts`` run, ``converged``, ``abandoned``, ``families``, ``batches``,
        ``weighting``, ``start_strategy``, ``timings`` (seconds per stage).
    ambiguous : bool
        Another refined minimum, physical (no pair behind a camera beyond its noise) and
        outside the answer's own 95 % confidence region (:func:`pose_mahalanobis2` above
        ``AMBIGUITY_CHI2``) and further than ``DISTINCT_SIGMAS`` of its predicted sigmas, has a ``chi2`` within ``AMBIGUITY_CHI2`` (the 95 % point of
        chi-square with 5 dof) of the answer's: the data cannot tell the two apart.
    ambiguity : str
        One line about it ("" when not ambiguous).
    """

    R: np.ndarray
    t: np.ndarray
    q: np.ndarray
    d: np.ndarray
    baseline: np.ndarray
    cost: float
    rms_px: float | None
    residuals: np.ndarray
    iterations: int
    minima: list
    depths: np.ndarray
    points: np.ndarray
    covariance: np.ndarray
    covariance_basis: np.ndarray
    rotation_sigma_deg: float
    baseline_sigma_deg: float
    noise_scale: float
    info: dict = field(default_factory=dict)
    ambiguous: bool = False
    ambiguity: str = ""


# ---------------------------------------------------------------------------
# Input checks


def _check_rays(name, rays):
    try:
        a = np.asarray(rays, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: not a numeric array ({exc})") from None
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name}: expected shape (N, 3), got {a.shape}")
    if not np.isfinite(a).all():
        bad = int(np.sum(~np.all(np.isfinite(a), axis=1)))
        raise InputError(f"{name}: {bad} ray(s) contain NaN or inf")
    # Scale each ray by its largest component first: the norm of a finite ray can overflow
    # (components above ~1e154) or underflow (below ~1e-154).
    m = np.abs(a)
    peak = np.maximum(np.maximum(m[:, 0], m[:, 1]), m[:, 2])  # a third of the time of max(axis=1)
    if not peak.all():
        raise InputError(f"{name}: {int(np.sum(peak == 0))} zero-length ray(s)")
    a = a / peak[:, None]
    return a / np.sqrt(np.einsum("ij,ij->i", a, a))[:, None]


def _count_distinct_pairs(l, r, enough=None):
    """Number of distinct ray pairs (unit rays equal to 1e-9 count as one).

    With ``enough``, a count of at least ``enough`` may be that of a prefix of the rays:
    the check needs five distinct pairs, which the first few rays almost always have.
    """
    if enough is not None and len(l) > 4 * enough:
        head = _count_distinct_pairs(l[: 4 * enough], r[: 4 * enough])
        if head >= enough:
            return head
    # A generic projection of the rounded 6-vectors: distinct rows give distinct keys
    # except on a set of measure zero.
    key = np.round(np.c_[l, r], 9) @ np.array([0.5773, 0.3141, 0.2718, 0.1414, 0.1732, 0.2236])
    key.sort()
    return int(1 + np.count_nonzero(np.diff(key)))


def _check_per_ray(name, value, n, *, positive=True):
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise InputError(f"{name}: expected a scalar or shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)) or (positive and np.any(a <= 0)):
        raise InputError(f"{name}: values must be finite and positive")
    return a


def _direction_covariances(name, rays, sigma, pixel_scale, jacobian):
    """Per-ray direction covariances, laid out (3, 3, N), for sigma and for 1 px.

    Returns
    -------
    cov_sigma, cov_unit : (3, 3, N) ndarray
    in_pixels : bool
        Whether a pixel scale or Jacobian was given (else the unit is the radian).
    """
    n = len(rays)
    rT = rays.T
    if jacobian is not None:
        J = np.asarray(jacobian, dtype=np.float64)
        if J.shape != (n, 3, 2) or not np.all(np.isfinite(J)):
            raise InputError(f"ray_jacobian_{name}: expected finite shape ({n}, 3, 2), got {J.shape}")
        JT = np.ascontiguousarray(np.transpose(J, (2, 1, 0)))  # (2, 3, N): contiguous rows are cheaper
        unit = JT[0][:, None] * JT[0][None] + JT[1][:, None] * JT[1][None]
        pixels = True
    else:
        unit = np.eye(3)[:, :, None] - rT[:, None, :] * rT[None, :, :]
        pixels = pixel_scale is not None
        if pixels:
            unit = unit / _check_per_ray(f"pixel_scale_{name}", pixel_scale, n) ** 2
        elif sigma is not None:
            raise InputError(f"sigma_{name} is in pixels: give pixel_scale_{name} or ray_jacobian_{name} too")
    if sigma is None:
        return unit, unit, pixels
    if np.ndim(sigma) == 0:  # one sigma for all rays: a scalar factor (the common case)
        s = float(_check_per_ray(f"sigma_{name}", sigma, 1)[0])
        return (unit if s == 1.0 else unit * (s * s)), unit, pixels
    return unit * _check_per_ray(f"sigma_{name}", sigma, n) ** 2, unit, pixels


# ---------------------------------------------------------------------------
# The weighted error and its refinement


def sampson_residuals(rays_left, rays_right, R, b, cov_left, cov_right, *, jacobian=False, basis=None):
    """Normalised coplanarity residuals ``e / sqrt(V)`` and, optionally, their Jacobian.

    Parameters
    ----------
    rays_left, rays_right : (N, 3) ndarray
        Unit rays.
    R : (3, 3) ndarray
        ``R_right_from_left``.
    b : (3,) ndarray
        Unit baseline (Horn's ``b = -t``).
    cov_left, cov_right : (N, 3, 3) ndarray
        Direction covariances in each camera's frame.
    jacobian : bool
        Also return ``d residual / d (omega, beta)`` (N, 5) for
        ``R <- exp([omega]x) R`` and ``b <- normalize(b + basis @ beta)``.
    basis : (3, 2) ndarray, optional
        Tangent basis of ``b``; :func:`geometry.tangent_basis` when omitted.

    Returns
    -------
    residuals : (N,) ndarray
    e : (N,) ndarray
        Coplanarity errors ``[b l' r]`` of the unit rays.
    V : (N,) ndarray
        Their first-order variances.
    J : (N, 5) ndarray
        Only when ``jacobian`` is true.
    """
    out = _sampson(_RayData.build(rays_left, rays_right, cov_left, cov_right), R, b,
                   jacobian=jacobian, basis=basis)
    return out if not jacobian else out[:3] + (out[3].T,)


@dataclass
class _RayData:
    """Rays and direction covariances laid out by component, ``(3, N)`` and ``(3, 3, N)``.

    Rows of contiguous per-ray values keep NumPy's per-call overhead low in the
    refinement's inner loop.
    """

    l: np.ndarray
    r: np.ndarray
    cov_l: np.ndarray | None
    cov_r: np.ndarray | None
    # Isotropic covariances ``(I - l l^T) inv_l`` and ``(I - r r^T) inv_r`` given by their
    # (N,) scales instead (``cov_l = cov_r = None``): :func:`_sampson_isotropic`.
    inv_l: np.ndarray | None = None
    inv_r: np.ndarray | None = None

    @classmethod
    def build(cls, rays_left, rays_right, cov_left, cov_right):
        """From rays (N, 3) and covariances (N, 3, 3)."""
        return cls(np.ascontiguousarray(np.asarray(rays_left, float).T),
                   np.ascontiguousarray(np.asarray(rays_right, float).T),
                   np.ascontiguousarray(np.transpose(cov_left, (1, 2, 0))),
                   np.ascontiguousarray(np.transpose(cov_right, (1, 2, 0))))


def _cross_rows(a, b):
    """Cross product of (3, N) arrays, or of a (3, 1) column with a (3, N) array.

    Written into one preallocated array: the same products as ``np.stack`` of the three
    rows, at less than half its cost on a few hundred rays (the refinement's inner loop).
    """
    a0, a1, a2 = a
    b0, b1, b2 = b
    out = np.empty((3, max(a.shape[1], b.shape[1])))
    np.multiply(a1, b2, out=out[0])
    out[0] -= a2 * b1
    np.multiply(a2, b0, out=out[1])
    out[1] -= a0 * b2
    np.multiply(a0, b1, out=out[2])
    out[2] -= a1 * b0
    return out


def _sampson_isotropic(data, R, b, *, jacobian=False, basis=None):
    """:func:`_sampson` for isotropic covariances ``S_l = (I - l l^T) inv_l``, ``S_r = (I - r r^T) inv_r``.

    For unit rays and a unit ``b`` the quadratic forms reduce to norms: with ``u = r x b``,
    ``v = b x l'`` and ``e = u . l' = v . r``, ``V = (|u|^2 - e^2) inv_l + (|v|^2 - e^2) inv_r``
    (the variance of :func:`stereo_ro.robust.sampson_px`). Under the updates of :func:`_sampson`,
    ``d|v|^2/domega = 2 (b.l') v``, ``d|u|^2/db = -2 (b.r) r`` and ``d|v|^2/db = -2 (b.l') l'``
    (along the tangent plane of ``b``), so
    ``J_omega = (de/domega (1 + e^2 (inv_l + inv_r) / V) - e (b.l') inv_r v / V) / sqrt V`` and
    ``J_beta = B^T ((l' x r) (1 + e^2 (inv_l + inv_r) / V) + e (inv_l (b.r) r + inv_r (b.l') l') / V) / sqrt V``.
    No (3, 3, N) products: about half the time of the general form, equal to it up to rounding
    (``tests/test_solver.py``).
    """
    x, y, z = b.tolist()
    Kb = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])  # [b]x
    lp = R @ data.l
    u = Kb.T @ data.r  # r x b
    v = Kb @ lp  # b x l'
    e = np.einsum("in,in->n", u, lp)
    e2 = e * e
    inv_l, inv_r = data.inv_l, data.inv_r
    V = (np.einsum("in,in->n", u, u) - e2) * inv_l + (np.einsum("in,in->n", v, v) - e2) * inv_r
    V = np.maximum(V, _TINY)
    sq = np.sqrt(V)
    res = e / sq
    if not jacobian:
        return res, e, V
    B = geometry.tangent_basis(b) if basis is None else basis
    r = data.r
    bl = b @ lp
    br = b @ r
    gain = 1.0 + e2 * (inv_l + inv_r) / V
    k = e / V
    Jt = np.empty((5, e.size))
    # de/domega = l' x (r x b) = r (b.l') - b (l'.r)
    Jt[:3] = (r * bl - b[:, None] * np.einsum("in,in->n", lp, r)) * gain - v * (k * inv_r * bl)
    Jt[3:] = B.T @ (_cross_rows(lp, r) * gain + r * (k * inv_l * br) + lp * (k * inv_r * bl))
    Jt /= sq
    return res, e, V, Jt


def _sampson(data, R, b, *, jacobian=False, basis=None):
    """:func:`sampson_residuals` on :class:`_RayData`; the Jacobian comes as (5, N).

    With ``u = r x b`` and ``v = b x l'``: ``e = u . l'``, ``V = (R^T u)^T S_l (R^T u) + v^T S_r v``.
    Under ``R <- exp([omega]x) R``, ``d l' = omega x l'``, so ``de/domega = l' x u``;
    under ``b <- b + B beta``, ``de/dbeta = B^T (l' x r)``; ``dV`` follows from the same
    rules (``tests/test_solver.py`` checks it by finite differences).
    """
    if data.cov_l is None:
        return _sampson_isotropic(data, R, b, jacobian=jacobian, basis=basis)
    x, y, z = b.tolist()
    Kb = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])  # [b]x, without geometry.skew's stacking
    lp = R @ data.l
    # Crosses with the one vector b as 3x3 products: far cheaper than row arithmetic.
    u = Kb.T @ data.r  # r x b
    v = (Kb @ R) @ data.l  # b x l'
    e = np.einsum("in,in->n", u, lp)
    u_left = R.T @ u  # in the left frame, where cov_l lives
    g_l = np.einsum("ijn,jn->in", data.cov_l, u_left)
    g_r = np.einsum("ijn,jn->in", data.cov_r, v)
    V = np.einsum("in,in->n", u_left, g_l) + np.einsum("in,in->n", v, g_r)
    V = np.maximum(V, _TINY)
    sq = np.sqrt(V)
    res = e / sq
    if not jacobian:
        return res, e, V
    B = geometry.tangent_basis(b) if basis is None else basis
    r = data.r
    bc = b[:, None]
    bl = b @ lp
    g_l_right = R @ g_l
    # l' x u = l' x (r x b) = r (b.l') - b (l'.r), and the same for (R g_l) x u
    de_omega = r * bl - bc * np.einsum("in,in->n", lp, r)
    dV_omega = (r * (b @ g_l_right) + bl * g_r
                - bc * (np.einsum("in,in->n", g_l_right, r) + np.einsum("in,in->n", g_r, lp)))
    dV_beta = B.T @ (_cross_rows(g_l_right, r) + _cross_rows(lp, g_r))
    # J = de / sqrt V - (e / 2 V^1.5) dV, with dV twice the terms above
    k = e / V
    Jt = np.empty((5, e.size))
    Jt[:3] = de_omega - k * dV_omega
    Jt[3:] = B.T @ _cross_rows(lp, r) - k * dV_beta
    Jt /= sq
    return res, e, V, Jt


def _exp_so3(omega):
    """:func:`geometry.exp_so3` of one rotation vector (3,), Rodrigues' formula on Python floats.

    The refinement's hot path: the same formula without building the skew matrix by stacking.
    """
    x, y, z = omega.tolist()
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-16:
        a, c = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = np.sqrt(theta2)
        a, c = np.sin(theta) / theta, (1.0 - np.cos(theta)) / theta2
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + a * K + c * (K @ K)


def _refine_exact(data, R, b, max_iterations=50, compiled=True):
    """Levenberg-Marquardt on ``sum e^2 / V(R, b)`` over rotation and baseline direction.

    Each trial point is evaluated with its Jacobian, so an accepted step (the usual
    case) costs one evaluation. ``compiled``: the same iteration in the numba kernel of
    :mod:`stereo_ro._refine_kernels` (imported on first use; NumPy's per-call overhead
    is most of this loop's time on a few hundred pairs), else the NumPy form below.

    Returns
    -------
    R, b, cost, iterations, (residuals, jacobian)
        The last two at the returned ``R, b``; the Jacobian (5, N) in the basis
        ``tangent_basis(b)``.
    """
    if compiled:
        from ._refine_kernels import refine

        return refine(data, R, b, max_iterations, STEP_IN_SIGMAS)
    B = geometry.tangent_basis(b)  # of the current b, passed on so each is computed once
    res, _, _, J = _sampson(data, R, b, jacobian=True, basis=B)
    cost = float(res @ res)
    mu = 1e-4
    it = 0
    for it in range(1, max_iterations + 1):
        H = J @ J.T
        g = J @ res
        diag = np.diag(np.diag(H) + 1e-12)
        noise2 = cost / max(res.size - 5, 1)
        for trial in range(12):
            try:
                step = -np.linalg.solve(H + mu * diag, g)
            except np.linalg.LinAlgError:
                mu *= 10.0
                continue
            # Converged when the step is a negligible fraction of the estimate's own
            # standard deviation (its length in the metric of the normal matrix):
            # the current point stands, and no evaluation is spent on the step.
            if trial == 0 and step @ H @ step < (STEP_IN_SIGMAS**2) * noise2:
                return R, b, cost, it, (res, J)
            R_new = _exp_so3(step[:3]) @ R
            b_new = b + B @ step[3:]
            b_new /= np.linalg.norm(b_new)
            B_new = geometry.tangent_basis(b_new)
            res_new, _, _, J_new = _sampson(data, R_new, b_new, jacobian=True, basis=B_new)
            cost_new = float(res_new @ res_new)
            if cost_new <= cost:
                break
            mu *= 10.0
        else:
            break  # no damping lowers the error: converged to the arithmetic's limit
        done = (cost - cost_new) <= 1e-10 * cost or np.linalg.norm(step) < 1e-10
        R, b, B, cost, res, J = R_new, b_new, B_new, cost_new, res_new, J_new
        mu = max(mu / 10.0, 1e-12)
        if done:
            break
    return R, b, cost, it, (res, J)


def _refine_paper(M, data, q, d, max_iterations=50):
    """Horn's scheme: weights from the current estimate, held constant within each step (§2)."""

    def weights_update(qs, ds):
        Rs, ts = geometry.pose_from_horn(qs[0], ds[0])
        _, _, V = _sampson(data, Rs, -ts)
        return horn.moment_matrix(M, 1.0 / V)

    out = horn.iterate(None, q[None], d[None], weights_update=weights_update,
                       max_iterations=max_iterations, abandon_step=np.inf)
    return out.q[0], out.d[0], int(out.iterations[0])


# ---------------------------------------------------------------------------
# Families of solutions (§1B)


def family_members(q, d):
    """The four physically distinct members ``(q, d), (q, -d), (d, q), (d, -q)`` of a family.

    The other four of §1B's eight differ only by the sign of the first quaternion,
    which is the same rotation. ``(q, -d)`` reverses the baseline, ``(d, q)`` is the
    twisted pair (a further rotation by pi about the baseline).

    Returns
    -------
    qs, ds : (4, 4) ndarray
    """
    return np.stack([q, q, d, d]), np.stack([d, -d, q, -q])


def _common_sigma(sigma_left, sigma_right):
    """The one scalar pixel sigma of both images (1 when none is given), or None."""
    if sigma_left is None and sigma_right is None:
        return 1.0
    if sigma_left is None or sigma_right is None or np.ndim(sigma_left) or np.ndim(sigma_right):
        return None
    return float(sigma_left) if float(sigma_left) == float(sigma_right) else None


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def _median(x):
    """``np.median`` of a 1-D array, by one partition (a third of the time); NaN if any is NaN."""
    n = x.size
    lo, hi = (n - 1) // 2, n // 2
    p = np.partition(x, [lo, hi, n - 1])
    if np.isnan(p[-1]):  # the largest place holds a NaN if there is one
        return np.nan
    return float(p[hi]) if lo == hi else float(0.5 * (p[lo] + p[hi]))


_EYE3 = np.eye(3)


def _homography_rows(lT, rT, weights=None, normalise=True):
    """:func:`geometry.homography_from_rays` of unit rays laid out (3, N), from 3x3 and 9x9 moments.

    With ``A_i = [r_i]x (l_i^T (x) I)`` and a unit ``r_i``, ``A_i^T A_i = (l_i l_i^T) (x)
    (I - r_i r_i^T)``: the normal matrix ``sum_i w_i A_i^T A_i`` is ``(sum_i w_i l_i l_i^T)
    (x) I`` minus the moments of ``l_i (x) r_i`` (whose entry ``3a + b`` is ``l_a r_b``, the
    index of ``H[b, a]`` in ``vec(H)``). Two products of (9, N) rows instead of the (N, 3, 9)
    stack of ``A_i``: the same matrix up to rounding, a fifth of the time.

    Parameters
    ----------
    lT, rT : (3, N) ndarray
        Unit rays, by component.
    weights : (N,) ndarray, optional
    normalise : bool
        Scale and sign ``H`` as below; the residuals do not depend on them, so the inner
        fits of :func:`_robust_homography_rows` skip it.

    Returns
    -------
    H : (3, 3) ndarray
        Middle singular value 1, the sign of points in front (as :func:`geometry.homography_from_rays`).
    sin_residual : (N,) ndarray
        ``|r_i x H l_i| / |H l_i|``.
    """
    k = (lT[:, None, :] * rT[None, :, :]).reshape(9, -1)
    kw, lw = (k, lT) if weights is None else (k * weights, lT * weights)
    normal = (lw @ lT.T)[:, None, :, None] * _EYE3[None, :, None, :]  # the Kronecker product with I
    normal = normal.reshape(9, 9) - kw @ k.T
    _, vecs = np.linalg.eigh(normal)
    H = vecs[:, 0].reshape(3, 3, order="F")
    if normalise:
        H = H / np.linalg.svd(H, compute_uv=False)[1]
    Hl = H @ lT
    if normalise and np.count_nonzero(np.einsum("in,in->n", rT, Hl) > 0) < lT.shape[1] / 2:
        H, Hl = -H, -Hl
    return H, _transfer_sines(Hl, rT)


def _transfer_sines(Hl, rT):
    """``|r x H l| / |H l|`` of each pair, (N,), from ``H l`` and unit ``r`` laid out (3, N)."""
    c = _cross_rows(rT, Hl)
    return np.sqrt(np.einsum("in,in->n", c, c) / np.einsum("in,in->n", Hl, Hl))


def _robust_homography_rows(lT, rT, iterations=4, plain=None):
    """:func:`geometry.robust_homography_from_rays` of unit rays laid out (3, N) (:func:`_homography_rows`).

    Parameters
    ----------
    plain : tuple of (3, 3) and (N,) ndarray, optional
        The fit the re-weighting starts from and its sines on these rays: the unweighted
        fit ``_homography_rows(lT, rT)`` (its first step) when already at hand, or another
        fit of the same plane.

    Returns
    -------
    H : (3, 3) ndarray
    sin_residual : (N,) ndarray
    """
    H, res = _homography_rows(lT, rT, normalise=iterations == 0) if plain is None else plain
    for k in range(iterations):
        c = 2.5 * max(_median(res), 1e-12)
        H, res = _homography_rows(lT, rT, weights=1.0 / (1.0 + (res / c) ** 2), normalise=k == iterations - 1)
    return H, res


@functools.lru_cache(maxsize=16)
def _planar_subset(n):
    """The ``PLANAR_TEST_RAYS`` evenly spread indices of the near-planar test (read-only, cached per ``n``)."""
    subset = np.linspace(0, n - 1, min(n, PLANAR_TEST_RAYS)).astype(int)
    subset.flags.writeable = False
    return subset


def _minimum(lT, rT, q, d, cost_unit, starts, source):
    """A :class:`Minimum` for the family of ``(q, d)``, represented by its member with most points in front.

    ``lT, rT`` are the unit rays laid out (3, N).
    """
    qs, ds = family_members(q, d)
    counts, Rs, ts = _family_cheirality(lT, rT, *_pose_from_horn(q, d))
    j = int(np.argmax(counts))
    return Minimum(q=qs[j], d=ds[j], R=Rs[j], t=ts[j], cost_unit=cost_unit, cost=None, cheirality=counts,
                   starts=starts, source=source)


def _cheirality_counts(l, r, qs, ds):
    Rs, ts = geometry.pose_from_horn(qs, ds)
    return geometry.cheirality_counts(l, r, Rs, ts)


def _pose_from_horn(q, d):
    """:func:`geometry.pose_from_horn` of one ``(q, d)``, the same operations on Python floats.

    The hot path of every candidate: NumPy's per-call overhead is most of the cost on 4-vectors.
    """
    w, x, y, z = q.tolist()
    dw, dx, dy, dz = d.tolist()
    # b = vector part of d q* (eq. 10), t = -b
    bx = dw * -x + dx * w + dy * -z - dz * -y
    by = dw * -y - dx * -z + dy * w + dz * -x
    bz = dw * -z + dx * -y - dy * -x + dz * w
    s = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / s, x / s, y / s, z / s
    R = np.array([[w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])
    return R, np.array([-bx, -by, -bz])


def _horn_from_pose(R, t):
    """:func:`geometry.horn_from_pose` of one pose on Python floats: Shepperd's method, then canonical.

    The largest of ``4 w^2, 4 x^2, 4 y^2, 4 z^2`` (from the trace and the diagonal) is
    taken first, so nothing is divided by a small number; ``d = b q`` with
    ``b = -t / |t|`` (eq. 8). Equal to it up to rounding for a rotation matrix.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R.tolist()
    trace = m00 + m11 + m22
    if trace >= m00 and trace >= m11 and trace >= m22:
        w = 0.5 * np.sqrt(1.0 + trace)
        f = 0.25 / w
        q = (w, (m21 - m12) * f, (m02 - m20) * f, (m10 - m01) * f)
    elif m00 >= m11 and m00 >= m22:
        x = 0.5 * np.sqrt(1.0 + m00 - m11 - m22)
        f = 0.25 / x
        q = ((m21 - m12) * f, x, (m01 + m10) * f, (m02 + m20) * f)
    elif m11 >= m22:
        y = 0.5 * np.sqrt(1.0 - m00 + m11 - m22)
        f = 0.25 / y
        q = ((m02 - m20) * f, (m01 + m10) * f, y, (m12 + m21) * f)
    else:
        z = 0.5 * np.sqrt(1.0 - m00 - m11 + m22)
        f = 0.25 / z
        q = ((m10 - m01) * f, (m02 + m20) * f, (m12 + m21) * f, z)
    q = np.array(q)
    q = quat.canonical(q / np.sqrt(q @ q))
    w, x, y, z = q.tolist()
    bx, by, bz = (-t / np.sqrt(t @ t)).tolist()
    # d = (0, b) q = (-b . v, w b + b x v)
    return q, np.array([-(bx * x + by * y + bz * z), w * bx + by * z - bz * y, w * by + bz * x - bx * z,
                        w * bz + bx * y - by * x])


def _family_cheirality(lT, rT, R, t):
    """Cheirality counts and poses of the four :func:`family_members` of the pose ``(R, t)``.

    With ``b = -t / |t|`` the members ``(q, d), (q, -d), (d, q), (d, -q)`` are the poses
    ``(R, t), (R, -t), (R_b R, -t), (R_b R, t)``, ``R_b = 2 b b^T - I`` being the half
    turn about the baseline (§1B). Reversing ``t`` flips both depths, so the pairs in
    front for ``(R, -t)`` are those behind both cameras for ``(R, t)``; and since
    ``b . R_b l' = b . l'``, the depths of all four come from ``b . l'``, ``b . r`` and
    ``l' . r`` of each ray. The counts are those of :func:`geometry.cheirality_counts`
    (up to rays at zero depth, which rounding may put on either side).

    Parameters
    ----------
    lT, rT : (3, N) ndarray
        Unit rays, by component.
    R, t : (3, 3), (3,) ndarray

    Returns
    -------
    counts : (4,) ndarray of int
    R, t : (4, 3, 3), (4, 3) ndarray
        The members' poses.
    """
    b = -t / np.sqrt(t @ t)
    Rb = 2.0 * np.outer(b, b) - np.eye(3)
    lp = R @ lT
    bl = b @ lp
    br = b @ rT
    # l'.r for R and for R_b R (R_b l' = 2 b (b.l') - l'); t.l' and t.r are -b.l' and -b.r for both
    # (up to the sign of t), so all four members' depths come from three numbers per ray.
    lr = np.einsum("in,in->n", lp, rT)
    LR = np.stack([lr, 2.0 * bl * br - lr])
    # Depths times det = 1 - (l'.r)^2 >= 0 (unit rays), as in geometry.cheirality_counts:
    # lam_l = -t.l' + (t.r)(l'.r), lam_r = t.r - (l'.r)(t.l'); with t = -b (row 0, (R, t)) and
    # t = +b (row 1, (R_b R, -t)) they are the rows of A_l, A_r and of -A_l, -A_r.
    A_l = bl - br * LR
    A_r = LR * bl - br
    pos = ((A_l > 0) & (A_r > 0)).sum(axis=1)
    neg = ((A_l < 0) & (A_r < 0)).sum(axis=1)
    far = 1.0 - LR * LR <= 1e-14
    if far.any():  # no parallax: in front (for both signs of t) when the rays point the same way
        ahead = ((LR > 0) & far).sum(axis=1)
        pos += ahead - (far & (A_l > 0) & (A_r > 0)).sum(axis=1)
        neg += ahead - (far & (A_l < 0) & (A_r < 0)).sum(axis=1)
    counts = np.array([pos[0], neg[0], neg[1], pos[1]])
    R_twisted = Rb @ R
    return counts, np.stack([R, R, R_twisted, R_twisted]), np.stack([t, -t, -t, t])


def covariance_sigmas_deg(covariance):
    """``(rotation, baseline)`` 1-sigma of a (5, 5) pose covariance, degrees: the square roots of
    the traces of its rotation and baseline blocks (as :class:`RelativeOrientation` states them)."""
    return (float(np.rad2deg(np.sqrt(max(np.trace(covariance[:3, :3]), 0.0)))),
            float(np.rad2deg(np.sqrt(max(np.trace(covariance[3:, 3:]), 0.0)))))


def with_information(solution, information, noise2=1.0, floor=1e-15):
    """``solution`` with the covariance ``noise2 * information^-1`` and the sigmas it gives.

    ``information`` (5, 5) is in the coordinates of ``solution.covariance``; where it is not
    positive definite (its smallest eigenvalue at most ``floor`` times the largest) the
    solution is returned as it is.
    """
    import dataclasses

    eigval, eigvec = np.linalg.eigh(information)
    if eigval[0] <= eigval[-1] * floor:
        return solution
    covariance = noise2 * ((eigvec / eigval) @ eigvec.T)
    rotation_deg, baseline_deg = covariance_sigmas_deg(covariance)
    return dataclasses.replace(solution, covariance=covariance, rotation_sigma_deg=rotation_deg,
                               baseline_sigma_deg=baseline_deg)


def pose_mahalanobis2(R, t, covariance, basis, R_other, t_other):
    """Squared Mahalanobis distance of the pose ``(R_other, t_other)`` from ``(R, t)`` under ``covariance``.

    In the coordinates of :attr:`RelativeOrientation.covariance`: ``R_other = exp([omega]x) R`` and
    ``b_other = normalize(b + basis @ beta)`` with ``b = -t / |t|``; ``inf`` when the baselines are
    90 deg or more apart or the covariance is singular in that direction. Below the 95 % point of
    chi-square with 5 dof (11.07) the other pose lies inside the answer's own confidence region.
    """
    W = R_other @ R.T
    cos = np.clip((np.trace(W) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    axis = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])
    sin = np.sin(angle)
    omega = axis * (0.5 if sin < 1e-12 else angle / (2.0 * sin))
    b, b_other = -t / np.linalg.norm(t), -t_other / np.linalg.norm(t_other)
    along = float(b @ b_other)
    if along <= 1e-12:
        return np.inf
    beta = basis.T @ b_other / along
    delta = np.r_[omega, beta]
    try:
        return float(delta @ np.linalg.solve(covariance, delta))
    except np.linalg.LinAlgError:
        return np.inf


def _cheirality_chi2(lT, rT, R, t, cost, noise2, noise_l, noise_r):
    """The chi-square of a minimum with cheirality: ``cost / noise2`` plus the pairs behind a camera.

    A pair whose inverse depth ``rho`` (:func:`geometry.inverse_depths`) is negative is
    explained only by a point behind a camera; the nearest physical explanation moves it
    along its epipolar line to infinity (``rho = 0``), which costs ``(rho / sigma_rho)^2`` in
    chi-square (``sigma_rho`` its inverse depth's noise). A far point within its noise of
    infinity costs next to nothing, one well behind a camera a great deal.

    Returns
    -------
    chi2 : float
    behind : int
        Pairs behind by more than ``geometry.BEHIND_SIGMAS`` of their noise.
    """
    rho, sigma_rho = geometry.inverse_depths(lT, rT, R, t, noise_l, noise_r)
    z = np.minimum(rho, 0.0) / np.maximum(sigma_rho, 1e-300)
    return float(cost / max(noise2, 1e-300) + z @ z), int(np.sum(z < -geometry.BEHIND_SIGMAS))


def _triangulate(lT, rT, R, t):
    """:func:`geometry.triangulate_midpoint` on rays laid out (3, N): a third of the time.

    Same formulas in the same order (its docstring has them); the sums over the three
    components run along contiguous rows instead of the short last axis.
    """
    l_rot = R @ lT
    ll = np.einsum("in,in->n", l_rot, l_rot)
    rr = np.einsum("in,in->n", rT, rT)
    lr = np.einsum("in,in->n", l_rot, rT)
    lt = t @ l_rot
    rt = t @ rT
    det = ll * rr - lr * lr
    with np.errstate(divide="ignore", invalid="ignore"):
        lam_l = (-lt * rr + rt * lr) / det
        lam_r = (ll * rt - lr * lt) / det
    parallel = det <= 1e-14 * ll * rr
    if parallel.any():
        # A point at infinity is in front of both cameras when the rays agree in direction.
        sign = np.where(lr[parallel] > 0, np.inf, -np.inf)
        lam_l[parallel] = sign
        lam_r[parallel] = sign
    with np.errstate(invalid="ignore"):
        mid_right = 0.5 * (lam_l * l_rot + t[:, None] + lam_r * rT)
        points_left = R.T @ (mid_right - t[:, None])
    return np.ascontiguousarray(points_left.T), lam_l, lam_r


def _baseline_sign(l, r, R, b):
    """+1 or -1: the sign of ``b`` that puts more triangulated points in front of both cameras."""
    front, behind = geometry.cheirality_counts(l, r, np.stack([R, R]), np.stack([-b, b]))
    return -1.0 if behind > front else 1.0


def _same_family(q1, d1, q2, d2, tol):
    """Whether ``(q1, d1)`` and ``(q2, d2)`` span the same lines ``{[q], [d]}`` (within ``1 - |cos| < tol``)."""
    same = (1 - abs(q1 @ q2) < tol) and (1 - abs(d1 @ d2) < tol)
    swapped = (1 - abs(q1 @ d2) < tol) and (1 - abs(d1 @ q2) < tol)
    return same or swapped


def _group_families(q, d, member_same, tol=1e-7):
    """Cluster solutions whose lines ``{[q], [d]}`` coincide (up to order and sign).

    Parameters
    ----------
    q, d : (K, 4) ndarray
    member_same : (K,) bool
        Whether solution ``i`` was reached as itself (True) or as its twisted pair.

    Returns
    -------
    labels : (K,) ndarray of int
    reps : list of (q, d)
    seen : list of set
        For each family, which of its two members ``(q, d)`` and ``(d, q)`` were reached.
    """
    K = len(q)
    # All the cosines in one product; the greedy assignment then runs on Python booleans.
    X = np.concatenate([q, d])
    close = 1.0 - np.abs(X @ X.T) < tol
    same = (close[:K, :K] & close[K:, K:]).tolist()
    swapped = (close[:K, K:] & close[K:, :K]).tolist()
    member = np.asarray(member_same, bool).tolist()
    labels = [-1] * K
    first = []  # the representative of each family: its first solution
    seen = []
    for i in range(K):
        for k, j in enumerate(first):
            if same[i][j] or swapped[i][j]:
                labels[i] = k
                seen[k].add(same[i][j] == member[i])
                break
        else:
            labels[i] = len(first)
            first.append(i)
            seen.append({member[i]})
    return np.array(labels, int), [(q[j], d[j]) for j in first], seen


def _starts(strategy, count, batch, rng):
    if strategy == "group+random":  # (search_families) the group's 60 rotations and `count` random ones
        group = horn.rotation_group("icosahedral") if batch == 0 else np.empty((0, 4))
        return np.concatenate([group, horn.random_quaternions(count, rng)])
    if strategy == "random" or (batch > 0 and strategy not in START_STRATEGIES):
        return horn.random_quaternions(count, rng)
    if strategy == "group":
        base = horn.rotation_group("icosahedral")
    else:
        base = horn.hemisphere_quaternions(count)
    if batch == 0:
        return base
    # Later batches: the same pattern turned by a random rotation, to fill its gaps.
    return quat.canonical(quat.multiply(base, horn.random_quaternions(1, rng)[0]))


# ---------------------------------------------------------------------------
# The public solver


def _search(P_scaled, scale, starts, start_strategy, start_d, max_starts, rng):
    """Horn's multi-start iteration on the unit-weight moment matrix (§2B-C), extended batch by batch.

    Returns
    -------
    q_all, d_all, c_all : (K, 4), (K, 4), (K,) ndarray
        Converged solutions (merged starts stand for the solution they joined) and their costs.
    labels : (K,) ndarray of int
        Family of each solution.
    reps : list of (q, d)
        One representative per family.
    stats : dict
        ``starts``, ``batches``, ``converged``, ``abandoned``.
    """
    all_q, all_d, all_cost, all_member = [], [], [], []
    left_q, left_d, left_cost = [], [], []
    run = converged = abandoned = 0
    batch = 0
    reps = seen = None
    while True:
        q0 = _starts(start_strategy, int(starts), batch, rng)
        d0 = horn.best_fit_d(P_scaled, q0) if start_d == "best_fit" else horn.random_d(q0, rng)
        out = horn.iterate(P_scaled, q0, d0, step_tolerance=SEARCH_STEP_TOLERANCE,
                           min_progress=SEARCH_MIN_PROGRESS, patience=SEARCH_PATIENCE,
                           merge_tolerance=SEARCH_MERGE_TOLERANCE)
        run += len(q0)
        conv = out.status == "converged"
        merged = out.status == "merged"
        gave_up = ~(conv | merged)
        abandoned += int(np.sum(gave_up))
        converged += int(np.sum(conv | merged))
        left_q.append(out.q[gave_up])
        left_d.append(out.d[gave_up])
        left_cost.append(out.cost[gave_up] * scale)
        # A merged start stands for the converged one it joined, reached from its own side.
        into = out.merged_into[merged]
        same = (np.abs(np.sum(out.q[merged] * out.q[into], 1)) > np.abs(np.sum(out.q[merged] * out.d[into], 1)))
        all_q.append(out.q[conv])
        all_d.append(out.d[conv])
        all_cost.append(out.cost[conv] * scale)
        all_member.append(np.ones(int(conv.sum()), bool))
        all_q.append(out.q[into])
        all_d.append(out.d[into])
        all_cost.append(out.cost[into] * scale)
        all_member.append(same)
        n_before = None if reps is None else len(reps)
        labels, reps, seen = _group_families(np.concatenate(all_q), np.concatenate(all_d),
                                             np.concatenate(all_member))
        batch += 1
        # Only families that could win count towards extending the search: one far
        # above the best cannot become the answer however often it is reached.
        costs = np.concatenate(all_cost)
        fam = np.array([costs[labels == k].min() for k in range(len(reps))])
        competitive = fam <= COMPETITIVE_COST_RATIO * fam.min() if len(fam) else fam.astype(bool)
        new_family = n_before is not None and bool(competitive[n_before:].any())
        half_seen = any(len(s) < 2 for s, c in zip(seen, competitive) if c)
        if run + int(starts) > max_starts or not (new_family or half_seen):
            break
    q_all, d_all, c_all = np.concatenate(all_q), np.concatenate(all_d), np.concatenate(all_cost)
    # Abandoning a start loses nothing only if its minimum is reached from elsewhere
    # (§2B). Those that stopped below the best converged error are finished here.
    lq, ld, lc = np.concatenate(left_q), np.concatenate(left_d), np.concatenate(left_cost)
    best_conv = c_all.min() if len(c_all) else np.inf
    unfinished = lc < best_conv
    if unfinished.any():
        out = horn.iterate(P_scaled, lq[unfinished], ld[unfinished], step_tolerance=SEARCH_STEP_TOLERANCE,
                           min_progress=0.0, max_iterations=500)
        q_all = np.concatenate([q_all, out.q])
        d_all = np.concatenate([d_all, out.d])
        c_all = np.concatenate([c_all, out.cost * scale])
        labels, reps, seen = _group_families(q_all, d_all, np.ones(len(q_all), bool))
    stats = {"starts": run, "batches": batch, "converged": converged, "abandoned": abandoned}
    return q_all, d_all, c_all, labels, reps, stats


def search_families(lT, rT, rng, starts=16, max_starts=64, start_strategy="random"):
    """Every family Horn's unit-weight multi-start search finds, without the weighted refinement.

    The search of :func:`relative_orientation` (§2B-C) on rays laid out (3, N); each family
    represented by its member with most pairs in front (:func:`_minimum`), lowest unit-weight
    error first. For callers that refine and judge the minima their own way (the robust
    estimator's competing minima).

    ``start_strategy`` may also be ``"group+random"``: the 60 rotations of the icosahedral
    group and ``starts`` random ones in one batch (one iteration of all of them at once).

    Returns
    -------
    list of Minimum
        ``cost`` None (not refined).
    """
    P = horn._moment_matrix_rows(lT, rT)
    scale = np.trace(P.reshape(16, 16)) or 1.0
    q_all, d_all, c_all, labels, reps, _ = _search(P / scale, scale, starts, start_strategy, "best_fit", max_starts,
                                                   np.random.default_rng(rng))
    if len(reps) == 0:
        return []
    fam_cost = np.array([c_all[labels == k].min() for k in range(len(reps))])
    minima = []
    for k in np.argsort(fam_cost):
        i = np.flatnonzero(labels == k)[np.argmin(c_all[labels == k])]
        minima.append(_minimum(lT, rT, q_all[i], d_all[i], float(fam_cost[k]), int(np.sum(labels == k)), "search"))
    return minima


def relative_orientation(
    rays_left,
    rays_right,
    *,
    sigma_left=None,
    sigma_right=None,
    pixel_scale_left=None,
    pixel_scale_right=None,
    ray_jacobian_left=None,
    ray_jacobian_right=None,
    starts=16,
    start_strategy="random",
    start_d="best_fit",
    max_starts=256,
    weighting="exact",
    max_candidates=8,
    initial_pose=None,
    homography=None,
    rng=None,
):
    """Relative orientation of two cameras from five or more ray pairs, without a guess.

    Minimises the weighted sum of squared coplanarity errors (Horn 1991, eq. 15-17)
    over the rotation and the baseline direction.

    Parameters
    ----------
    rays_left, rays_right : (N, 3) array_like
        Corresponding rays in each camera's frame, any length, ``N >= 5``.
    sigma_left, sigma_right : float or (N,) array_like, optional
        Standard deviation of each image point, in pixels (default 1 px). Needs
        ``pixel_scale_*`` or ``ray_jacobian_*`` to turn pixels into directions.
    pixel_scale_left, pixel_scale_right : float or (N,) array_like, optional
        Pixels per radian at each ray (the focal length in pixels for a pinhole
        camera near its axis).
    ray_jacobian_left, ray_jacobian_right : (N, 3, 2) array_like, optional
        Derivative of each unit ray with respect to its pixel coordinates; exact for
        any camera model, and preferred over ``pixel_scale_*``.
    starts : int
        Starting rotations per batch (§2C). With ``start_strategy="group"`` the first
        batch is the 60 rotations of the icosahedral group. 16 random starts plus the
        extension rule found the global minimum in every trial of
        ``scripts/bench_solver.py`` (docs/BENCHMARKS.md); the search costs about the
        same per step for any number of starts, and its longest path grows with them.
    start_strategy : {"random", "group", "hemisphere"}
        §2C's three strategies; later batches are random (turned copies of the
        pattern for "group" and "hemisphere").
    start_d : {"best_fit", "random"}
        §2D: the best ``d`` for each starting ``q``, or a random one.
    max_starts : int
        The search is extended batch by batch while a batch finds a new family or a
        family has been reached through only one of its two members ``(q, d)`` and
        ``(d, q)`` (§2C), up to this many starts.
    weighting : {"exact", "paper", "none"}
        "exact" minimises ``sum e^2 / V(q, d)``; "paper" iterates eq. 28 with weights
        from the previous estimate; "none" keeps unit weights.
    max_candidates : int
        Families refined with weights, lowest unit-weight error first.
    initial_pose : tuple of (3, 3) and (3,) array_like, optional
        ``(R, t)`` to refine instead of searching: no starts, no planar candidates, the
        weighted refinement and the covariance only (for a pose known to lie in the right
        basin, such as a re-solve on a slightly different set of rays).
    homography : (3, 3) array_like, optional
        With ``initial_pose``: a homography of these rays fitted elsewhere (robustly, on a
        superset), which the near-planar test evaluates instead of fitting its own.
    rng : int or numpy.random.Generator, optional
        Seed for the starts.

    Returns
    -------
    RelativeOrientation

    Raises
    ------
    InputError
        Fewer than 5 rays, shapes that do not match, NaN or inf, zero-length rays,
        fewer than 5 distinct ray pairs, or invalid options.

    Examples
    --------
    >>> from stereo_ro.scene import make_scene
    >>> from stereo_ro import relative_orientation
    >>> from stereo_ro.geometry import rotation_angle, direction_angle
    >>> s = make_scene("general", n=100, sigma_px=0.0, rng=1)
    >>> ro = relative_orientation(s.rays_left, s.rays_right, rng=0)
    >>> bool(rotation_angle(ro.R, s.R_right_from_left) < 1e-8)
    True
    >>> bool(direction_angle(ro.t, s.t_right_from_left) < 1e-8)
    True
    """
    t_start = time.perf_counter()
    timings = {}
    l = _check_rays("rays_left", rays_left)
    r = _check_rays("rays_right", rays_right)
    if len(l) != len(r):
        raise InputError(f"rays_left and rays_right differ in length ({len(l)} != {len(r)})")
    n = len(l)
    if n < 5:
        raise InputError(f"need at least 5 ray pairs, got {n}")
    distinct = _count_distinct_pairs(l, r, enough=5)
    if distinct < 5:
        raise InputError(f"need at least 5 distinct ray pairs, got {distinct}")
    if homography is not None:
        homography = np.asarray(homography, dtype=np.float64)
        if initial_pose is None or homography.shape != (3, 3) or not np.all(np.isfinite(homography)):
            raise InputError("homography: expected a finite (3, 3) array, and only with initial_pose")
    if start_strategy not in START_STRATEGIES:
        raise InputError(f"start_strategy must be one of {START_STRATEGIES}, got {start_strategy!r}")
    if start_d not in ("best_fit", "random"):
        raise InputError(f"start_d must be 'best_fit' or 'random', got {start_d!r}")
    if weighting not in WEIGHTINGS:
        raise InputError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}")
    if int(starts) < 1 or int(max_starts) < int(starts):
        raise InputError(f"need 1 <= starts <= max_starts, got {starts} and {max_starts}")
    cov_l, cov_l1, px_l = _direction_covariances("left", l, sigma_left, pixel_scale_left, ray_jacobian_left)
    cov_r, cov_r1, px_r = _direction_covariances("right", r, sigma_right, pixel_scale_right, ray_jacobian_right)
    lT, rT = np.ascontiguousarray(l.T), np.ascontiguousarray(r.T)
    data = _RayData(lT, rT, cov_l, cov_r)
    data1 = _RayData(lT, rT, cov_l1, cov_r1)  # 1 px covariances: residuals in pixels
    common_sigma = _common_sigma(sigma_left, sigma_right)
    rng = np.random.default_rng(rng)

    # Global search with unit weights: every start iterates on the 16x16 moment matrix.
    P = horn._moment_matrix_rows(lT, rT)  # horn.moment_matrix_from_rays on the (3, N) rays
    M = horn.coplanarity_matrices(l, r) if weighting == "paper" else None  # for its weight updates
    scale = np.trace(P.reshape(16, 16)) or 1.0
    P_scaled = P / scale  # keeps the tolerances of the iteration independent of N
    if initial_pose is None:
        q_all, d_all, c_all, labels, reps, stats = _search(P_scaled, scale, starts, start_strategy, start_d,
                                                           max_starts, rng)
        if len(reps) == 0:
            raise InputError("degenerate input: every start was abandoned; the rays do not determine a pose")
    else:
        R0, t0 = (np.asarray(a, dtype=np.float64) for a in initial_pose)
        if R0.shape != (3, 3) or t0.shape != (3,) or not (np.all(np.isfinite(R0)) and np.all(np.isfinite(t0))) \
                or np.linalg.norm(t0) == 0 or abs(np.linalg.det(R0) - 1) > 1e-6:
            raise InputError("initial_pose: expected a finite rotation (3, 3) and a non-zero t (3,)")
        q0, d0 = _horn_from_pose(R0, t0)
        q_all, d_all = q0[None], d0[None]
        c_all = np.array([horn.moment_cost(P, q0, d0)])
        labels, reps = np.zeros(1, int), [(q0, d0)]
        stats = {"starts": 0, "batches": 0, "converged": 0, "abandoned": 0}
    timings["search"] = time.perf_counter() - t_start

    # One representative per family, lowest unit cost first; physical member by cheirality.
    t_fam = time.perf_counter()
    fam_cost = np.array([c_all[labels == k].min() for k in range(len(reps))])
    minima = []
    for k in np.argsort(fam_cost):
        i = np.flatnonzero(labels == k)[np.argmin(c_all[labels == k])]
        minima.append(_minimum(lT, rT, q_all[i], d_all[i], float(fam_cost[k]), int(np.sum(labels == k)),
                               "search" if initial_pose is None else "initial"))
    timings["families"] = time.perf_counter() - t_fam

    # Weighted refinement of the candidates; the answer is the lowest weighted error.
    t_ref = time.perf_counter()

    def refine(m):
        """Refine candidate m in place; return (cost, R, b, iterations, (res, J))."""
        if weighting == "exact":
            Rk, bk, _, its, res_jac = _refine_exact(data, m.R, -m.t)
        elif weighting == "paper":
            res_jac = None
            qk, dk, its = _refine_paper(M, data, m.q, m.d)
            Rk, tk = geometry.pose_from_horn(qk, dk)
            bk = -tk
        else:
            its, Rk, bk, res_jac = 0, m.R, -m.t, None
        # The weighted error is the same for all four members of a family (e -> -e and
        # V unchanged, for b -> -b and for the twisted pair alike), so refinement can
        # cross to any of them: cheirality decides again.
        counts, Rs, ts = _family_cheirality(lT, rT, Rk, -bk)
        j = int(np.argmax(counts))
        if j != 0:
            Rk, tk = Rs[j], ts[j]
            bk, res_jac = -tk, None
            counts = _family_cheirality(lT, rT, Rk, tk)[0]
        qk, dk = _horn_from_pose(Rk, -bk)
        if res_jac is None:
            res_jac = _sampson(data, Rk, bk, jacobian=True)[::3]
        m.cost = float(res_jac[0] @ res_jac[0])
        m.R, m.t, m.q, m.d = Rk, -bk, qk, dk
        m.cheirality_refined = counts
        return m.cost, Rk, bk, its, res_jac, qk, dk

    best = None
    refined = []
    outs = []  # (minimum, refine's output) of every distinct refined candidate

    def consider(m):
        nonlocal best
        # Only minima of the unit-weight error can be judged before refinement; a
        # homography's decomposition is a rough pose that refinement has to bring home.
        if best is not None and m.source == "search":
            # A candidate whose weighted error before refinement is already twice the
            # best refined one is far outside chi-square fluctuations: not refined.
            res0, _, _ = _sampson(data, m.R, -m.t)
            if float(res0 @ res0) > HOPELESS_COST_RATIO * best[0]:
                return
        out = refine(m)
        # Candidates refined into the same minimum count once.
        duplicate = any(_same_family(m.q, m.d, qo, do, 1e-12) for qo, do in refined) or any(
            geometry.rotation_angle(out[1], o[1]) < SAME_MINIMUM_RAD and geometry.direction_angle(out[2], o[2]) < SAME_MINIMUM_RAD
            for _, o in outs)
        refined.append((m.q, m.d))
        if not duplicate:
            outs.append((m, out))
        if not duplicate and (best is None or out[0] < best[0]):
            best = out

    for m in minima[: max(1, int(max_candidates))]:
        consider(m)

    # Near-planar scenes: the planar ambiguity leaves minima whose basins the
    # unit-weight search can miss. When a homography explains the rays nearly as well
    # as the best pose, its decompositions are candidates too.
    # Medians, not RMS: a few outliers among the rays must not hide a plane.
    scale_r = np.sqrt(2.0 / (cov_r1[0, 0] + cov_r1[1, 1] + cov_r1[2, 2]))  # pixels (or 1) per radian
    best_pose = best[1:3]
    # With one scalar sigma for both images the pixel residuals are the normalised ones
    # times sigma; otherwise they are evaluated with the 1 px covariances.
    best_res1 = best[4][0] * common_sigma if common_sigma else _sampson(data1, *best_pose)[0]
    best_rms = _rms(best_res1)
    best_median = _median(np.abs(best_res1))
    # A homography on an even subset first: far from planar, that settles it cheaply; a
    # least-squares fit that is not far off is re-weighted against outliers.
    subset = _planar_subset(n)
    lT_sub, rT_sub = lT[:, subset], rT[:, subset]
    if homography is not None:
        H_fit = homography
        homography_median = _median(_transfer_sines(H_fit @ lT_sub, rT_sub) * scale_r[subset])
    else:
        H_fit, sin_res = _homography_rows(lT_sub, rT_sub)
        homography_median = _median(sin_res * scale_r[subset])
    if homography is None and homography_median < PLANAR_ROBUST_GATE * PLANAR_MEDIAN_RATIO * best_median:
        H_fit, sin_res = _robust_homography_rows(lT_sub, rT_sub, plain=(H_fit, sin_res))
        homography_median = _median(sin_res * scale_r[subset])
    near_planar = homography_median < PLANAR_MEDIAN_RATIO * best_median
    if near_planar and len(subset) < n and initial_pose is None:
        H_fit, sin_res = _robust_homography_rows(lT, rT)
        homography_median = _median(sin_res * scale_r)
        near_planar = homography_median < PLANAR_MEDIAN_RATIO * best_median
    if near_planar and initial_pose is None:
        planar = []
        for Rh, th, _ in geometry.decompose_homography(H_fit):
            if np.linalg.norm(th) < 1e-12:
                continue
            qh, dh = geometry.horn_from_pose(Rh, th)
            m = _minimum(lT, rT, qh, dh, float(horn.moment_cost(P, qh, dh)), 0, "homography")
            # (R, t) and (R, -t) are one family; one already refined to (within about
            # 0.3 degrees) needs no second refinement.
            if (m.cheirality.max() < n / 2
                    or any(_same_family(m.q, m.d, mo.q, mo.d, 1e-12) for mo in planar)
                    or any(_same_family(m.q, m.d, mo.q, mo.d, 1e-5) for mo in minima)):
                continue
            planar.append(m)
        for m in planar:
            minima.append(m)
            consider(m)
    # The answer: the lowest cost once the pairs a minimum puts behind a camera are paid for
    # (cheirality is part of the criterion; a far point within its noise of infinity costs
    # next to nothing).
    noise2_best = best[0] / max(n - 5, 1)
    noise_l = np.sqrt(noise2_best * 0.5 * (cov_l[0, 0] + cov_l[1, 1] + cov_l[2, 2]))
    noise_r = np.sqrt(noise2_best * 0.5 * (cov_r[0, 0] + cov_r[1, 1] + cov_r[2, 2]))
    for m, out in outs:
        m.chi2, m.behind = _cheirality_chi2(lT, rT, out[1], -out[2], out[0], noise2_best, noise_l, noise_r)
    chosen_m, best = min(outs, key=lambda mo: mo[0].chi2)
    for m, _ in outs:
        m.delta_chi2 = m.chi2 - chosen_m.chi2
    cost, R, b, iterations, (res, J), q, d = best
    timings["refine"] = time.perf_counter() - t_ref

    # Uncertainty from the normal matrix of the refined problem and the residual noise estimate.
    t_cov = time.perf_counter()
    basis = geometry.tangent_basis(b)  # the basis J was computed in
    dof = max(n - 5, 1)
    noise2 = float(res @ res) / dof
    H = J @ J.T
    # One eigendecomposition of the symmetric normal matrix for the inverse and the condition.
    eigval, eigvec = np.linalg.eigh(H)
    floor = eigval[-1] * 1e-15
    inverse = (eigvec / np.where(eigval > floor, eigval, np.inf)) @ eigvec.T
    covariance = noise2 * inverse
    condition = float(eigval[-1] / eigval[0]) if eigval[0] > 0 else np.inf
    rot_sigma = float(np.sqrt(max(np.trace(covariance[:3, :3]), 0.0)))
    base_sigma = float(np.sqrt(max(np.trace(covariance[3:, 3:]), 0.0)))
    rms_px = None
    if px_l and px_r:
        same = best_pose[0] is R and best_pose[1] is b
        rms_px = best_rms if same else _rms(_sampson(data1, R, b)[0])
    t = -b  # q, d: horn_from_pose(R, t), from the refinement
    ambiguity = ""
    close = []
    for m, _ in outs:
        if m is chosen_m or m.behind > 0 or m.delta_chi2 >= AMBIGUITY_CHI2:
            continue
        rot = np.rad2deg(geometry.rotation_angle(m.R, R))
        base = np.rad2deg(geometry.direction_angle(m.t, t))
        # Inside the answer's own 95 % confidence region, a second minimum adds no doubt the
        # covariance does not already state.
        far = rot > DISTINCT_SIGMAS * np.rad2deg(rot_sigma) or base > DISTINCT_SIGMAS * np.rad2deg(base_sigma)
        if far and pose_mahalanobis2(R, t, covariance, basis, m.R, m.t) > AMBIGUITY_CHI2:
            close.append((m.delta_chi2, rot, base))
    if close:
        dc, rot, base = min(close)
        ambiguity = (f"{len(close)} other physical {'minima' if len(close) > 1 else 'minimum'} within chi-square "
                     f"{AMBIGUITY_CHI2:.4g} (95 %, 5 dof): the nearest in cost differs by {dc:.3g}, "
                     f"{rot:.3g} deg in rotation and {base:.3g} deg in baseline")
    points, zl, zr = _triangulate(lT, rT, R, t)
    timings["covariance"] = time.perf_counter() - t_cov
    timings["total"] = time.perf_counter() - t_start
    info = {
        **stats,
        "families": len(reps),
        "weighting": weighting,
        "start_strategy": start_strategy,
        "condition": condition,
        "homography_median": homography_median,
        "near_planar": bool(near_planar),
        "timings": timings,
    }
    return RelativeOrientation(
        R=R, t=t, q=q, d=d, baseline=b, cost=float(cost), rms_px=rms_px, residuals=res,
        iterations=int(iterations), minima=minima, depths=np.stack([zl, zr], axis=1), points=points,
        covariance=covariance, covariance_basis=basis, rotation_sigma_deg=float(np.rad2deg(rot_sigma)),
        baseline_sigma_deg=float(np.rad2deg(base_sigma)), noise_scale=float(np.sqrt(noise2)), info=info,
        ambiguous=bool(close), ambiguity=ambiguity,
    )
