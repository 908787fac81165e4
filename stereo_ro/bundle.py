"""Two-view bundle adjustment: the maximum-likelihood relative pose of two pinhole views.

:func:`two_view_bundle_adjustment` minimises the pixel reprojection errors in both
images over the relative pose and the 3-D points. Started from the true pose and points
of a synthetic scene it gives the accuracy limit the benchmarks compare estimators with
(``scripts/bench_solver.py``, ``scripts/bench_robust.py``, ``docs/BENCHMARKS.md``).

Pure NumPy and SciPy (``scipy.optimize.least_squares`` with an analytic sparse
Jacobian); pinhole cameras without distortion.

Conventions
-----------
As in the rest of the package: ``X_right = R @ X_left + t`` with the left camera at the
origin, and the baseline is the unit of length, ``|t| = 1``. Pixels ``(N, 2)`` are
OpenCV's ``(u, v)``; the residuals are in units of ``sigma_px``, so the returned cost is a
chi-square value with ``4 N - (5 + 3 N) = N - 5`` degrees of freedom at the minimum.

Parametrisation
---------------
``5 + 3 N`` parameters for ``4 N`` residuals:

* rotation ``R(omega) = exp([omega]x) R0`` (rotation vector ``omega``, 3 parameters);
* baseline direction ``t(beta) = normalize(t0 + B beta)`` with ``B`` an orthonormal basis
  of the tangent plane of the unit sphere at ``t0`` (2 parameters);
* each point as ``X = (a, b, 1) / rho`` in left-camera coordinates: its normalised left
  image coordinates and inverse depth (3 parameters). The reprojection error is the same
  as with Euclidean ``X``, but the parameters stay finite for a point whose best fit lies
  at or beyond infinity (``rho <= 0``): its right image point is the projection of
  ``R (a, b, 1) + rho t``. With Euclidean points such a point runs away and the
  optimisation crawls along it for hundreds of iterations (seen in near-planar scenes:
  one trial took 75 s and did not converge).

The Jacobian is analytic and sparse (CSR): the two left residuals of a point depend on
that point only, its two right residuals on that point and the five pose parameters.
With this structure the trust-region subproblem is solved by LSMR, whose tolerances are
tightened so that the steps are Gauss-Newton steps to machine precision (with the default
tolerances the pose stops a few tenths of a percent of its error away from the minimum;
checked against a dense solver and a Schur-complement Levenberg-Marquardt: poses agree to
better than 1e-6 deg).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
from scipy.optimize import least_squares

from .errors import InputError

__all__ = ["TwoViewBundleAdjustment", "two_view_bundle_adjustment"]


@dataclass
class TwoViewBundleAdjustment:
    """Result of :func:`two_view_bundle_adjustment`.

    Attributes
    ----------
    R : (3, 3) ndarray
        ``R_right_from_left``: ``X_right = R @ X_left + t``.
    t : (3,) ndarray
        ``t_right_from_left``, unit length.
    points_left : (N, 3) ndarray
        Scene points in left-camera coordinates (units of ``|t|``); infinite for a
        point whose inverse depth came out 0, behind the camera where it is negative.
    cost : float
        Sum of squared reprojection errors in units of ``sigma_px`` (both images): a
        chi-square value with ``N - 5`` degrees of freedom at the minimum.
    nfev : int
        Residual evaluations of ``scipy.optimize.least_squares``.
    status : int
        Its termination status (> 0: converged).
    optimality : float
        Infinity norm of the gradient at the solution.
    """

    R: np.ndarray
    t: np.ndarray
    points_left: np.ndarray
    cost: float
    nfev: int
    status: int
    optimality: float


def _skew(v):
    """Cross-product matrices ``[v]x`` (..., 3, 3) of vectors ``v`` (..., 3)."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def _so3_exp(omega):
    """Rotation matrix ``exp([omega]x)`` and the left Jacobian of SO(3) at ``omega`` (3,).

    The left Jacobian ``J`` gives ``exp([omega + delta]x) = exp([J delta]x) exp([omega]x)``
    to first order in ``delta``.
    """
    theta = float(np.linalg.norm(omega))
    W = _skew(np.asarray(omega, dtype=np.float64))
    if theta < 1e-5:  # Taylor series: the closed forms below lose precision
        a = 1.0 - theta**2 / 6.0
        b = 0.5 - theta**2 / 24.0
        c = 1.0 / 6.0 - theta**2 / 120.0
    else:
        a = np.sin(theta) / theta
        b = (1.0 - np.cos(theta)) / theta**2
        c = (theta - np.sin(theta)) / theta**3
    W2 = W @ W
    return np.eye(3) + a * W + b * W2, np.eye(3) + b * W + c * W2


def _unit_tangent_basis(v):
    """Orthonormal basis (3, 2) of the plane orthogonal to the unit vector ``v``."""
    helper = np.eye(3)[np.argmin(np.abs(v))]
    e1 = np.cross(v, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(v, e1)], axis=1)


def _project(K, points):
    """Pinhole pixels (N, 2) and homogeneous image points ``K X`` (N, 3) of points (N, 3)."""
    p = points @ K.T
    return p[:, :2] / p[:, 2:3], p


def _projection_jacobian(K, pixels, homogeneous):
    """``d pixel / d X`` (N, 2, 3) of the pinhole projection at the given points."""
    return (K[None, :2, :] - pixels[:, :, None] * K[None, 2:3, :]) / homogeneous[:, 2, None, None]


class _TwoViewProblem:
    """Residuals and analytic sparse Jacobian of the two-view reprojection error.

    Parameters are ``x = (omega (3), beta (2), (a, b, rho) per point (3 N))`` around
    the reference pose ``R0, t0`` (module notes); residuals are ordered as the left
    pixels ``(u, v)`` of every point, then the right pixels, divided by ``sigma_px``.

    Parameters
    ----------
    pixels_left, pixels_right : (N, 2) ndarray
    K_left, K_right : (3, 3) ndarray
    R0 : (3, 3) ndarray
    t0 : (3,) ndarray
        Unit length.
    sigma_px : float
    """

    def __init__(self, pixels_left, pixels_right, K_left, K_right, R0, t0, sigma_px):
        self.obs = np.concatenate([pixels_left.ravel(), pixels_right.ravel()])
        self.K_l, self.K_r, self.R0, self.t0 = K_left, K_right, R0, t0
        self.sigma_px = float(sigma_px)
        self.n = n = len(pixels_left)
        self.B = _unit_tangent_basis(t0)
        # Fixed CSR pattern. Rows 0 .. 2N-1 (left residuals): the point's (a, b) columns.
        # Rows 2N .. 4N-1 (right residuals): the 5 pose columns, then the point's 3 columns.
        first = 5 + 3 * np.arange(n)[:, None]
        left_cols = np.repeat(first + np.arange(2), 2, axis=0)  # (2N, 2)
        point_cols = np.repeat(first + np.arange(3), 2, axis=0)  # (2N, 3)
        pose_cols = np.broadcast_to(np.arange(5), (2 * n, 5))
        self.indices = np.concatenate([left_cols.ravel(),
                                       np.concatenate([pose_cols, point_cols], axis=1).ravel()])
        self.indptr = np.concatenate([np.arange(0, 4 * n + 1, 2), 4 * n + 8 * np.arange(1, 2 * n + 1)])

    def x0(self, points_left):
        """Parameters of the reference pose and the points (N, 3) (``z != 0``)."""
        X0 = points_left
        return np.concatenate([np.zeros(5), np.c_[X0[:, :2] / X0[:, 2:3], 1.0 / X0[:, 2]].ravel()])

    def unpack(self, x):
        """``R, t, J_left, |t0 + B beta|, m = (a, b, 1) (N, 3), rho (N,)`` of parameters ``x``."""
        n = self.n
        R_w, J_left = _so3_exp(x[:3])
        v = self.t0 + self.B @ x[3:5]
        norm_v = np.linalg.norm(v)
        abr = x[5:].reshape(n, 3)
        m = np.c_[abr[:, :2], np.ones(n)]  # left rays (a, b, 1)
        return R_w @ self.R0, v / norm_v, J_left, norm_v, m, abr[:, 2]

    def residuals(self, x):
        """Reprojection errors (4 N,) in units of ``sigma_px``."""
        Rx, tx, _, _, m, rho = self.unpack(x)
        u_l, _ = _project(self.K_l, m)
        u_r, _ = _project(self.K_r, m @ Rx.T + rho[:, None] * tx)  # rho * X_right
        return (np.concatenate([u_l.ravel(), u_r.ravel()]) - self.obs) / self.sigma_px

    def jacobian(self, x):
        """``d residuals / d x``, (4 N, 5 + 3 N) CSR matrix."""
        n = self.n
        Rx, tx, J_left, norm_v, m, rho = self.unpack(x)
        u_l, p_l = _project(self.K_l, m)
        D_l = _projection_jacobian(self.K_l, u_l, p_l)[:, :, :2]  # d u_l / d (a, b), (N, 2, 2)
        Rm = m @ Rx.T
        u_r, p_r = _project(self.K_r, Rm + rho[:, None] * tx)
        D_r = _projection_jacobian(self.K_r, u_r, p_r)  # (N, 2, 3)
        d_omega = -_skew(Rm) @ J_left  # (N, 3, 3)
        d_beta = rho[:, None, None] * ((np.eye(3) - np.outer(tx, tx)) @ self.B / norm_v)  # (N, 3, 2)
        d_point = np.concatenate([np.broadcast_to(Rx[:, :2], (n, 3, 2)), np.broadcast_to(tx[:, None], (n, 3, 1))],
                                 axis=2)  # d / d (a, b, rho), (N, 3, 3)
        right = D_r @ np.concatenate([d_omega, d_beta, d_point], axis=2)  # (N, 2, 8)
        data = np.concatenate([D_l.ravel(), right.ravel()]) / self.sigma_px
        return scipy.sparse.csr_matrix((data, self.indices, self.indptr), shape=(4 * n, 5 + 3 * n))


def _as_array(name, value, shape):
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise InputError(f"{name}: expected shape {tuple('N' if s is None else s for s in shape)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: contains NaN or inf")
    return a


def two_view_bundle_adjustment(pixels_left, pixels_right, K_left, K_right, R, t, points_left,
                               *, sigma_px=1.0, tol=1e-10, max_nfev=200):
    """Maximum-likelihood relative pose and points from two pinhole views.

    Minimises the sum of squared pixel reprojection errors in both images over the
    relative pose (5 parameters: rotation and baseline direction, ``|t| = 1``) and the
    3-D points (3 parameters each) with ``scipy.optimize.least_squares`` (``"trf"``,
    ``x_scale="jac"``, analytic sparse Jacobian, LSMR with tight tolerances); see the
    module notes for the parametrisation.

    Parameters
    ----------
    pixels_left, pixels_right : (N, 2) array_like
        Observed pixels in each image.
    K_left, K_right : (3, 3) array_like
        Pinhole camera matrices (no distortion).
    R, t : (3, 3), (3,) array_like
        Starting pose, ``X_right = R @ X_left + t``; ``t`` is normalised.
    points_left : (N, 3) array_like
        Starting points in left-camera coordinates, in units of ``|t|``, normally in front
        of the left camera (``z > 0``; ``z = 0`` has no inverse depth and is refused).
    sigma_px : float
        Pixel noise; residuals are divided by it, so ``cost`` is a chi-square value.
    tol : float
        ``ftol``, ``xtol`` and ``gtol`` of ``least_squares``.
    max_nfev : int
        Maximum number of residual evaluations.

    Returns
    -------
    TwoViewBundleAdjustment

    Raises
    ------
    InputError
        Shapes that do not match, NaN or inf, ``t = 0``, a starting point with ``z = 0``,
        a non-positive ``sigma_px``.

    Examples
    --------
    >>> import numpy as np
    >>> from stereo_ro.scene import make_scene
    >>> from stereo_ro.geometry import rotation_angle
    >>> s = make_scene("general", n=100, sigma_px=1.0, rng=0)
    >>> ba = two_view_bundle_adjustment(s.pixels_left, s.pixels_right, s.K_left, s.K_right,
    ...                                 s.R_right_from_left, s.t_right_from_left, s.points_left)
    >>> ba.status > 0, bool(abs(np.linalg.norm(ba.t) - 1.0) < 1e-12)
    (True, True)
    >>> bool(60 < ba.cost < 140)      # chi-square with N - 5 = 95 degrees of freedom
    True
    >>> bool(np.rad2deg(rotation_angle(ba.R, s.R_right_from_left)) < 0.5)
    True
    """
    pl = _as_array("pixels_left", pixels_left, (None, 2))
    n = len(pl)
    pr = _as_array("pixels_right", pixels_right, (n, 2))
    K_l = _as_array("K_left", K_left, (3, 3))
    K_r = _as_array("K_right", K_right, (3, 3))
    R0 = _as_array("R", R, (3, 3))
    t = _as_array("t", t, (3,))
    X0 = _as_array("points_left", points_left, (n, 3))
    if not np.linalg.norm(t) > 0:
        raise InputError("t: must not be zero")
    if not np.all(X0[:, 2] != 0):
        raise InputError("points_left: a starting point has z = 0 (no inverse depth)")
    if not (np.isfinite(sigma_px) and sigma_px > 0):
        raise InputError(f"sigma_px: expected a positive number, got {sigma_px}")
    t0 = t / np.linalg.norm(t)
    problem = _TwoViewProblem(pl, pr, K_l, K_r, R0, t0, sigma_px)
    out = least_squares(problem.residuals, problem.x0(X0), jac=problem.jacobian, method="trf", x_scale="jac",
                        ftol=tol, xtol=tol, gtol=tol, max_nfev=max_nfev, tr_solver="lsmr",
                        tr_options={"atol": 1e-12, "btol": 1e-12})
    R_hat, t_hat, _, _, m, rho = problem.unpack(out.x)
    with np.errstate(divide="ignore", invalid="ignore"):
        points = m / rho[:, None]
    return TwoViewBundleAdjustment(R=R_hat, t=t_hat, points_left=points, cost=float(out.fun @ out.fun),
                                   nfev=int(out.nfev), status=int(out.status), optimality=float(out.optimality))
