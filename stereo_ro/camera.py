"""Cameras: intrinsics and lens distortion, pixels to unit rays and back.

A :class:`Camera` holds ``K``, the distortion coefficients and the image size of one
camera, in one of five central models (equations, domains and sources: docs/CAMERAS.md):

- ``model="pinhole"``: ``cv2.projectPoints`` / ``cv2.undistortPoints`` with 0, 4, 5, 8,
  12 or 14 coefficients ``(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tx, ty]]]])``.
- ``model="fisheye"``: ``cv2.fisheye.projectPoints`` / ``cv2.fisheye.undistortPoints``
  with 4 coefficients ``(k1, k2, k3, k4)`` (Kannala-Brandt).
- ``model="ds"``: double sphere (Usenko, Demmel, Cremers 2018), ``dist = (xi, alpha)``.
- ``model="eucm"``: enhanced unified model (Khomutenko et al. 2016), ``dist = (alpha, beta)``.
- ``model="omni"``: Mei's unified model with radial-tangential distortion (Kalibr's
  ``omni``, ``cv2.omnidir``), ``dist = (xi, k1, k2, p1, p2)``.

The last three (:data:`WIDE_MODELS`) see rays at and beyond 90 degrees from the axis: their
projection domain is a closed-form cone (:attr:`Camera.domain_angle`) instead of ``z > 0``.
ds and eucm project and unproject in closed form (NumPy), with the analytic projection
Jacobian; omni projects with ``cv2.omnidir.projectPoints`` (its Jacobian's translation
columns are ``d pixel / d X``) and unprojects with ``cv2.undistortPoints`` on ``K`` and
``(k1, k2, p1, p2)`` (Mei's distortion acts on his plane exactly as OpenCV's pinhole model
acts on ``x / z``; to 1e-10 px with :data:`UNDISTORT_CRITERIA`) followed by the closed-form
lift onto the unit sphere. ``cv2.omnidir.undistortPoints`` is as accurate (5e-13 px round
trips, measured on Kalibr's example camera) but returns ``x / z``, which loses the
hemisphere of rays past 90 degrees.

Pixel coordinates are OpenCV's: ``(u, v)`` = (column, row), pixel centres at integers.
Rays are unit vectors ``(N, 3)`` in the camera frame (x right, y down, z forward).

Accuracy of the inverse
-----------------------
``cv2.undistortPoints`` runs exactly 5 fixed-point iterations by default, which leaves
round-trip errors of 0.006 px (median) to 0.17 px (99th percentile) over a 1280x960 image
with ``k1 = -0.3, k2 = 0.1`` (measured), and much more near a fold. :meth:`Camera.undistort`
passes ``TermCriteria(COUNT + EPS, 1000, 1e-10)`` (OpenCV's EPS for this function is the
reprojection error in pixels): measured round trips pixel -> ray -> pixel are below
1e-10 px for every coefficient count and both models, at the same cost (most points stop
after a few iterations). Only within a fraction of a degree of a fold, where the fixed-point
iteration slows down, does the error reach 1e-7 px (below ``ROUND_TRIP_TOLERANCE_PX``).

Where the model is not invertible
---------------------------------
A polynomial distortion model is fitted inside the image; outside it (and for strong
distortion already inside the image corners) the radial map stops being monotonic and
folds back. There ``undistortPoints`` returns points that do not project back, or that
project back from the wrong side of the fold. A point is *valid* when

1. its ray is in front of the camera (``z > 0``; OpenCV's models, the fisheye one included,
   work on ``x / z, y / z`` and cannot represent rays at or beyond 90 degrees from the axis),
   or, for the wide models, inside their closed-form domain;
2. its angle from the optical axis is below the first fold of the projection along its
   azimuth (the first angle where the Jacobian determinant of the projection changes sign,
   found once per camera on a polar grid, :attr:`Camera.fold_angles`; ds and eucm are
   one-to-one on their whole domain, omni's radial-tangential distortion can fold);
3. for pixels, the ray projects back onto the pixel within ``ROUND_TRIP_TOLERANCE_PX``.

Ray Jacobians and the pixel scale
---------------------------------
:meth:`Camera.pixels_to_rays` also returns ``J = d ray / d pixel`` (N, 3, 2) of the full
model, analytically: ``cv2.projectPoints`` returns ``A = d pixel / d X`` (2x3, the
columns for the translation) at ``X = ray``; ``J`` is the inverse of ``A`` on the tangent
plane of the unit sphere, ``J = B (A B)^-1`` with ``B`` an orthonormal tangent basis
(3x2), so that ``A J = I`` and ``ray^T J = 0``. For zero distortion this equals
:func:`stereo_ro.scene.pinhole_rays`'s Jacobian (``tests/test_camera.py``).

:meth:`Camera.pixel_scale` (pixels per radian) is ``sqrt(2 / trace(J^T J))``: the
isotropic direction covariance ``(sigma / s)^2 (I - l l^T)`` with the same total variance
as the exact ``sigma^2 J J^T``. It is the focal length on the axis of an undistorted
camera and smaller towards the corners (where a pixel spans less angle radially:
``cos^2`` and tangentially ``cos`` of the off-axis angle, over ``f``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from .errors import InputError

__all__ = ["Camera", "PINHOLE_COEFFICIENT_COUNTS", "MODELS", "WIDE_MODELS", "COEFFICIENT_NAMES",
           "ROUND_TRIP_TOLERANCE_PX", "pixel_scale_from_jacobian"]

MODELS = ("pinhole", "fisheye", "ds", "eucm", "omni")
PINHOLE_COEFFICIENT_COUNTS = (0, 4, 5, 8, 12, 14)
# The central models beyond OpenCV's two, and the names of their coefficients in ``dist``
# (Kalibr's and Basalt's order; docs/CAMERAS.md).
WIDE_MODELS = ("ds", "eucm", "omni")
COEFFICIENT_NAMES = {"fisheye": ("k1", "k2", "k3", "k4"), "ds": ("xi", "alpha"), "eucm": ("alpha", "beta"),
                     "omni": ("xi", "k1", "k2", "p1", "p2")}
# A pixel whose undistorted ray does not project back within this distance has no
# pre-image in the valid region (the undistortion converges to 1e-10 px where one exists).
ROUND_TRIP_TOLERANCE_PX = 1e-6
# cv2.undistortPoints / cv2.fisheye.undistortPoints stopping rule. For the pinhole model
# EPS is the reprojection error in pixels; for the fisheye model it is the change of the
# off-axis angle in radians. 1000 iterations cost no more than 200 (measured): only
# points next to a fold use them.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 1000, 1e-10)
# Polar grid of the fold search: azimuth bins and off-axis angles up to FOLD_MAX_DEG.
FOLD_AZIMUTHS = 180
FOLD_ANGLES = 256
FOLD_MAX_DEG = 89.9
# Wide models: the fold search (omni) stops this far inside the closed-form domain, where the
# unified projection's denominator vanishes.
DOMAIN_MARGIN_RAD = 1e-6
# cv2.projectPoints' Jacobian is (2N, 10 + coefficients): computed in chunks of points.
_CHUNK = 20000
# The largest focal length or principal point (px) a camera may have (1e12: far beyond any lens).
MAX_PIXELS = 1e12


def pixel_scale_from_jacobian(jacobian):
    """Pixels per radian ``sqrt(2 / trace(J^T J))`` of ray Jacobians.

    Parameters
    ----------
    jacobian : (N, 3, 2) array_like
        ``d ray / d pixel`` (radians per pixel).

    Returns
    -------
    (N,) ndarray
        Pixels per radian: the isotropic approximation with the total direction variance of
        the exact ``J J^T``.
    """
    J = np.asarray(jacobian, dtype=np.float64)
    return np.sqrt(2.0 / np.einsum("nij,nij->n", J, J))


def _tangent_bases(rays):
    """Orthonormal tangent bases (N, 3, 2) of unit rays (N, 3)."""
    helper = np.zeros_like(rays)
    use_x = np.abs(rays[:, 0]) < 0.9
    helper[use_x, 0] = 1.0
    helper[~use_x, 1] = 1.0
    e1 = np.cross(rays, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(rays, e1)
    return np.stack([e1, e2], axis=2)


@dataclass(frozen=True, eq=False)
class Camera:
    """One camera: intrinsics, OpenCV distortion and image size.

    Parameters
    ----------
    K : (3, 3) array_like
        ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in pixels. OpenCV's projection and
        undistortion ignore the skew ``K[0, 1]``, so it must be 0.
    dist : array_like or None
        Distortion coefficients: 0, 4, 5, 8, 12 or 14 for ``"pinhole"`` (OpenCV's order),
        exactly 4 for ``"fisheye"``; ``(xi, alpha)`` for ``"ds"``, ``(alpha, beta)`` for
        ``"eucm"``, ``(xi, k1, k2, p1, p2)`` for ``"omni"`` (:data:`COEFFICIENT_NAMES`,
        docs/CAMERAS.md). None means no distortion (pinhole only).
    size : (2,) tuple of int
        ``(width, height)`` in pixels.
    model : {"pinhole", "fisheye", "ds", "eucm", "omni"}

    Raises
    ------
    InputError
        Non-finite values, ``fx`` or ``fy`` not positive, a singular or malformed ``K``,
        a coefficient count the model does not have, wide-model coefficients outside their
        ranges (ds: ``-1 < xi <= 1``, ``0 <= alpha <= 1``; eucm: ``0 <= alpha <= 1``,
        ``beta > 0``; omni: ``xi >= 0``), a bad size or model name.

    Examples
    --------
    >>> import numpy as np
    >>> cam = Camera(np.array([[500., 0, 320], [0, 500, 240], [0, 0, 1]]), [-0.2, 0.05, 0, 0], (640, 480))
    >>> rays, J = cam.pixels_to_rays([[320., 240.], [600., 400.]])
    >>> rays.shape, J.shape
    ((2, 3), (2, 3, 2))
    >>> bool(np.abs(cam.rays_to_pixels(rays) - [[320, 240], [600, 400]]).max() < 1e-9)
    True
    >>> round(float(cam.pixel_scale([[320., 240.]])[0]), 6)
    500.0
    """

    K: np.ndarray
    dist: np.ndarray
    size: tuple
    model: str = "pinhole"

    def __post_init__(self):
        if self.model not in MODELS:
            raise InputError(f"model: expected one of {MODELS}, got {self.model!r}")
        try:
            K = np.array(self.K, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"K: not a numeric array ({exc})") from None
        if K.shape != (3, 3):
            raise InputError(f"K: expected shape (3, 3), got {K.shape}")
        if not np.all(np.isfinite(K)):
            raise InputError("K: contains NaN or inf")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise InputError(f"K: focal lengths must be positive, got fx={K[0, 0]:g}, fy={K[1, 1]:g}")
        if np.any(K[2] != [0.0, 0.0, 1.0]) or K[1, 0] != 0.0:
            raise InputError(f"K: expected rows [fx, 0, cx], [0, fy, cy], [0, 0, 1], got {K.tolist()}")
        if K[0, 1] != 0.0:
            raise InputError(f"K: skew K[0, 1] = {K[0, 1]:g} is not supported (OpenCV's models ignore it)")
        if np.abs(K).max() > MAX_PIXELS:  # fx * fy would overflow; no lens is that long
            raise InputError(f"K: values beyond {MAX_PIXELS:g} px are not a camera, got {K.tolist()}")
        if abs(np.linalg.det(K)) < 1e-12 * max(1.0, K[0, 0] * K[1, 1]):
            raise InputError("K: singular")
        try:
            d = np.zeros(0) if self.dist is None else np.array(self.dist, dtype=np.float64).ravel()
        except (TypeError, ValueError) as exc:
            raise InputError(f"dist: not a numeric array ({exc})") from None
        if not np.all(np.isfinite(d)):
            raise InputError("dist: contains NaN or inf")
        if self.model == "pinhole" and d.size not in PINHOLE_COEFFICIENT_COUNTS:
            raise InputError(f"dist: the pinhole model takes 0, 4, 5, 8, 12 or 14 coefficients, got {d.size}")
        if self.model == "fisheye" and d.size != 4:
            raise InputError(f"dist: the fisheye model takes 4 coefficients (k1..k4), got {d.size}")
        if self.model in WIDE_MODELS:
            _check_wide(self.model, d)
        try:
            size = tuple(int(s) for s in self.size)
            same = np.allclose(np.asarray(self.size, dtype=float), size)
        except (TypeError, ValueError, OverflowError):
            raise InputError(f"size: expected (width, height), got {self.size!r}") from None
        if len(size) != 2 or not same or min(size) <= 0:
            raise InputError(f"size: expected two positive integers (width, height), got {self.size!r}")
        K.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", d)
        object.__setattr__(self, "size", size)

    # ------------------------------------------------------------------
    # Properties

    @property
    def fx(self):
        return float(self.K[0, 0])

    @property
    def fy(self):
        return float(self.K[1, 1])

    @property
    def cx(self):
        return float(self.K[0, 2])

    @property
    def cy(self):
        return float(self.K[1, 2])

    @property
    def focal(self):
        """Mean focal length ``(fx + fy) / 2`` in pixels (OpenCV's threshold scale)."""
        return 0.5 * (self.fx + self.fy)

    @property
    def axis_focal(self):
        """Pixels per unit of the normalised plane ``x / z`` on the axis: :attr:`focal`, over
        ``1 + xi`` for ds and omni (their projection is ``f x / ((1 + xi) z)`` there)."""
        return self.focal / (1.0 + self.dist[0]) if self.model in ("ds", "omni") else self.focal

    @property
    def width(self):
        return self.size[0]

    @property
    def height(self):
        return self.size[1]

    def __repr__(self):
        if self.model in WIDE_MODELS:
            named = ", ".join(f"{n}={v:.6g}" for n, v in zip(COEFFICIENT_NAMES[self.model], self.dist))
            dist = f"[{named}]"
        else:
            dist = np.round(self.dist, 6).tolist()
        return (f"Camera(model={self.model!r}, fx={self.fx:.6g}, fy={self.fy:.6g}, cx={self.cx:.6g}, "
                f"cy={self.cy:.6g}, dist={dist}, size={self.size})")

    @property
    def wide(self):
        """True for the models whose rays may lie at or beyond 90 degrees (ds, eucm, omni)."""
        return self.model in WIDE_MODELS

    @functools.cached_property
    def domain_angle(self):
        """Largest off-axis angle (radians) of the model's projection domain, in closed form.

        ``pi / 2`` for OpenCV's models (they work on ``x / z``); for the wide models the
        boundary of the domain where the projection is defined and one-to-one
        (docs/CAMERAS.md): ``arccos(-w2)`` (ds), ``pi - atan2(sqrt(1 - w^2), w sqrt(beta))``
        (eucm), ``arccos(-min(xi, 1 / xi))`` (omni, before its distortion's own fold).
        """
        if self.model == "ds":
            return float(np.arccos(-_ds_w2(*self.dist)))
        if self.model == "eucm":
            alpha, beta = self.dist
            w = _eucm_w(alpha)
            return float(np.pi - np.arctan2(np.sqrt(1.0 - w * w), w * np.sqrt(beta)))
        if self.model == "omni":
            xi = self.dist[0]
            return float(np.arccos(-min(xi, 1.0 / xi))) if xi > 0 else 0.5 * np.pi
        return 0.5 * np.pi

    def _in_domain(self, X):
        """Points (N, 3) inside the projection domain (closed form; z > 0 for OpenCV's models)."""
        X = np.asarray(X, dtype=np.float64)
        norm = np.linalg.norm(X, axis=1)
        x, y, z = X.T
        with np.errstate(all="ignore"):
            if self.model == "ds":
                inside = z > -_ds_w2(*self.dist) * norm
            elif self.model == "eucm":
                alpha, beta = self.dist
                inside = z > -_eucm_w(alpha) * np.sqrt(beta * (x * x + y * y) + z * z)
            elif self.model == "omni":
                xi = self.dist[0]
                inside = z > -(min(xi, 1.0 / xi) if xi > 0 else 0.0) * norm
            else:
                inside = z > 1e-12 * norm
        return inside & (norm > 0) & np.isfinite(norm)

    # ------------------------------------------------------------------
    # OpenCV calls

    def _project_normalized(self, X, jacobian=False):
        """Pixels (N, 2) of camera-frame points (N, 3); with ``A = d pixel / d X`` (N, 2, 3)."""
        if self.model in ("ds", "eucm"):
            return _project_closed_form(self.model, np.asarray(X, dtype=np.float64).reshape(-1, 3), self.K,
                                        self.dist, jacobian)
        X = np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 1, 3)
        zero = np.zeros(3)
        if self.model == "omni":
            p, J = cv2.omnidir.projectPoints(X, zero, zero, self.K, float(self.dist[0]),
                                             np.ascontiguousarray(self.dist[1:]).reshape(1, 4))
            cols = slice(3, 6)  # om(3), T(3), fx, fy, s, cx, cy, xi, k1, k2, p1, p2
        elif self.model == "fisheye":
            p, J = cv2.fisheye.projectPoints(X, zero, zero, self.K, self.dist)
            cols = slice(11, 14)  # fisheye order: f(2), c(2), k(4), om(3), T(3), alpha
        else:
            p, J = cv2.projectPoints(X, zero, zero, self.K, self.dist)
            cols = slice(3, 6)  # rvec(3), tvec(3), f(2), c(2), dist
        p = p.reshape(-1, 2)
        if not jacobian:
            return p
        return p, J[:, cols].reshape(-1, 2, 3)

    def _project(self, X, jacobian=False):
        """``_project_normalized`` in chunks (OpenCV's pinhole projection always builds its
        (2N, 10 + coefficients) Jacobian, so chunks bound the memory)."""
        n = len(X)
        p = np.empty((n, 2))
        A = np.empty((n, 2, 3)) if jacobian else None
        for s in range(0, n, _CHUNK):
            if jacobian:
                p[s:s + _CHUNK], A[s:s + _CHUNK] = self._project_normalized(X[s:s + _CHUNK], True)
            else:
                p[s:s + _CHUNK] = self._project_normalized(X[s:s + _CHUNK])
        return (p, A) if jacobian else p

    def _polar_determinants(self, phi, theta, dphi):
        """Jacobian determinants of ``normalized -> pixel`` on a polar grid, by differences.

        ``phi`` (P,) azimuths; ``theta`` (P, T) off-axis angles per azimuth; ``dphi`` the
        azimuth step of the central difference, or None for a full circle of equally spaced
        azimuths (neighbouring rows are then used). Differences are forward in ``theta``
        (column ``c`` to ``c + 1``). Returns ``ok`` (P, T - 1), finite everywhere involved,
        and ``det`` (P, T - 1).
        """
        offsets = [0.0] if dphi is None else [-dphi, 0.0, dphi]
        phis = np.stack([phi[:, None] + o for o in offsets])  # (S, P, 1)
        if self.wide:  # unit rays: the angle may pass 90 degrees
            r, z = np.sin(theta), np.cos(theta)[None]
        else:  # the plane z = 1 (the same directions below 90 degrees)
            r, z = np.tan(theta), np.ones((1, 1, 1))
        X = np.stack(np.broadcast_arrays(r * np.cos(phis), r * np.sin(phis), z), axis=-1)
        with np.errstate(all="ignore"):
            p = self._project(X.reshape(-1, 3)).reshape(len(offsets), *theta.shape, 2)
            if dphi is None:
                p_minus, p_mid, p_plus = np.roll(p[0], 1, axis=0), p[0], np.roll(p[0], -1, axis=0)
            else:
                p_minus, p_mid, p_plus = p
            d_theta = np.diff(p_mid, axis=1)
            d_phi = (p_plus - p_minus)[:, :-1]
            det = d_theta[..., 0] * d_phi[..., 1] - d_theta[..., 1] * d_phi[..., 0]
        finite = np.all(np.isfinite(p_minus) & np.isfinite(p_mid) & np.isfinite(p_plus), axis=-1)
        ok = np.isfinite(det) & finite[:, 1:] & finite[:, :-1]
        return ok, det

    @functools.cached_property
    def fold_angles(self):
        """Off-axis angle (radians) of the first fold of the projection, per azimuth bin.

        (FOLD_AZIMUTHS,) ndarray: for the azimuth ``phi_k = 2 pi k / FOLD_AZIMUTHS`` the
        largest angle below which the Jacobian determinant of ``normalized -> pixel`` keeps
        the sign it has next to the axis (the map is locally invertible there), at most
        ``FOLD_MAX_DEG``. Found once per camera with ``cv2.projectPoints`` on a polar grid
        (FOLD_ANGLES angles, 0.35 deg apart), the first sign change then bracketed again on a
        grid 32 times finer: the limit is at most about 0.03 deg below the fold.
        """
        if self.model in ("ds", "eucm"):  # one-to-one on their whole closed-form domain
            limit = np.full(FOLD_AZIMUTHS, self.domain_angle)
            limit.setflags(write=False)
            return limit
        phi = 2 * np.pi * np.arange(FOLD_AZIMUTHS) / FOLD_AZIMUTHS
        if self.model == "omni":
            theta = np.linspace(0.0, self.domain_angle - DOMAIN_MARGIN_RAD, FOLD_ANGLES)
        else:
            theta = np.deg2rad(np.linspace(0.0, FOLD_MAX_DEG, FOLD_ANGLES))
        ok, det = self._polar_determinants(phi, np.broadcast_to(theta, (len(phi), len(theta))), None)
        ref = np.sign(det[:, 1:2])  # the sign just off the axis
        good = ok & (np.sign(det) == ref)
        good[:, 0] = True  # the step off the axis (its azimuth difference is 0)
        n = good.shape[1]
        first_bad = np.where(good.all(axis=1), n, np.argmin(good, axis=1))
        limit = np.full(len(phi), theta[-1])
        fold = first_bad < n
        if fold.any():
            # Columns j - 1 and j are differences over [theta[j-1], theta[j]] (good) and
            # [theta[j], theta[j+1]] (bad): the fold lies in (theta[j-1], theta[j+1]).
            j = first_bad[fold]
            lo, hi = theta[j - 1], theta[j + 1]
            fine = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, 65)[None, :]
            ok_f, det_f = self._polar_determinants(phi[fold], fine, 0.5 * np.pi / FOLD_AZIMUTHS)
            good_f = ok_f & (np.sign(det_f) == ref[fold])
            k = np.where(good_f.all(axis=1), good_f.shape[1], np.argmin(good_f, axis=1))
            limit[fold] = fine[np.arange(len(j)), np.maximum(k - 1, 0)]
        limit.setflags(write=False)
        return limit

    @property
    def valid_angle_deg(self):
        """Half-angle (degrees) of the cone about the axis inside which the model is invertible."""
        return float(np.rad2deg(self.fold_angles.min()))

    def _within_fold(self, rays):
        """Rays (N, 3) inside the model's domain (in front of the camera for OpenCV's models) and
        inside the first fold of their azimuth."""
        rays = np.asarray(rays, dtype=np.float64)
        front = self._in_domain(rays)
        with np.errstate(all="ignore"):
            theta = np.arctan2(np.hypot(rays[:, 0], rays[:, 1]), rays[:, 2])
            phi = np.mod(np.arctan2(rays[:, 1], rays[:, 0]), 2 * np.pi)
        k = np.floor(np.nan_to_num(phi) / (2 * np.pi) * FOLD_AZIMUTHS).astype(int) % FOLD_AZIMUTHS
        limit = np.minimum(self.fold_angles[k], self.fold_angles[(k + 1) % FOLD_AZIMUTHS])
        return front & np.isfinite(theta) & (theta < limit)

    def _wide_rays(self, pix):
        """Unit rays (N, 3) of pixels of a wide model and their validity (NaN where not valid).

        ds and eucm: the closed-form inverse; omni: ``cv2.undistortPoints`` removes the
        radial-tangential distortion (to 1e-10 px, :data:`UNDISTORT_CRITERIA`) and the point
        is lifted onto the unit sphere in closed form. Valid: finite, inside the domain and
        the first fold, and projecting back within ``ROUND_TRIP_TOLERANCE_PX``.
        """
        if len(pix) == 0:
            return np.empty((0, 3)), np.zeros(0, bool)
        if self.model == "omni":
            m = cv2.undistortPoints(pix.reshape(-1, 1, 2), self.K, np.ascontiguousarray(self.dist[1:]),
                                    criteria=UNDISTORT_CRITERIA).reshape(-1, 2).astype(np.float64)
        else:
            m = (pix - self.K[:2, 2]) / np.array([self.fx, self.fy])
        rays = _unproject_closed_form(self.model, m, self.dist)
        valid = np.all(np.isfinite(rays), axis=1)
        idx = np.flatnonzero(valid)
        if len(idx):
            ok = self._within_fold(rays[idx])
            with np.errstate(all="ignore"):
                back = self._project(rays[idx[ok]])
                ok[ok] = np.linalg.norm(back - pix[idx[ok]], axis=1) < ROUND_TRIP_TOLERANCE_PX
            valid[idx[~ok]] = False
        rays[~valid] = np.nan
        return rays, valid

    # ------------------------------------------------------------------
    # Public mapping

    def undistort(self, pixels, *, criteria=UNDISTORT_CRITERIA):
        """Normalised image coordinates ``(x / z, y / z)`` of pixels, and their validity.

        Parameters
        ----------
        pixels : (N, 2) array_like
            Pixel coordinates ``(u, v)``.
        criteria : tuple
            ``cv2.TermCriteria`` of the iteration (see the module notes).

        Returns
        -------
        normalized : (N, 2) ndarray
            Undistorted coordinates on the plane ``z = 1``; NaN where not valid.
        valid : (N,) ndarray of bool
            The pixel has a pre-image inside the valid region (module notes). For the wide
            models (ds, eucm, omni) only rays in front of the camera (``z > 0``) have
            normalised coordinates; :meth:`pixels_to_rays` gives every ray of the domain.
        """
        pix = _check_points("pixels", pixels)
        if len(pix) == 0:
            return np.empty((0, 2)), np.zeros(0, bool)
        if self.wide:
            rays, valid = self._wide_rays(pix)
            with np.errstate(all="ignore"):
                valid &= rays[:, 2] > 1e-12
                x = rays[:, :2] / rays[:, 2:3]
            x[~valid] = np.nan
            return x, valid
        src = pix.reshape(-1, 1, 2)
        if self.model == "fisheye":
            x = cv2.fisheye.undistortPoints(src, self.K, self.dist, criteria=criteria)
        else:
            x = cv2.undistortPoints(src, self.K, self.dist, criteria=criteria)
        x = x.reshape(-1, 2).astype(np.float64)
        X = np.c_[x, np.ones(len(x))]
        with np.errstate(all="ignore"):
            back = self._project(X)
            err = np.linalg.norm(back - pix, axis=1)
        valid = np.all(np.isfinite(x), axis=1) & (err < ROUND_TRIP_TOLERANCE_PX) & self._within_fold(X)
        x[~valid] = np.nan
        return x, valid

    def unit_rays(self, pixels):
        """Unit rays of pixels and their validity, without the Jacobians.

        Parameters
        ----------
        pixels : (N, 2) array_like

        Returns
        -------
        rays : (N, 3) ndarray
            The rays of :meth:`pixels_to_rays`; NaN where not valid.
        valid : (N,) ndarray of bool
        """
        pixels = _check_points("pixels", pixels)
        if self.wide:
            return self._wide_rays(pixels)
        x, valid = self.undistort(pixels)
        rays = np.full((len(x), 3), np.nan)
        X = np.c_[x[valid], np.ones(int(valid.sum()))]
        rays[valid] = X / np.linalg.norm(X, axis=1, keepdims=True)
        return rays, valid

    def pixels_to_rays(self, pixels, *, return_valid=False):
        """Unit rays of pixels and their Jacobians ``d ray / d pixel``.

        Parameters
        ----------
        pixels : (N, 2) array_like
            Pixel coordinates ``(u, v)``.
        return_valid : bool
            False (default): every pixel must be valid, else InputError. True: also return
            the validity mask; invalid rows of ``rays`` and ``jacobian`` are NaN.

        Returns
        -------
        rays : (N, 3) ndarray
            Unit rays in the camera frame.
        jacobian : (N, 3, 2) ndarray
            ``d ray / d (u, v)`` in radians per pixel, of the full distortion model
            (module notes), orthogonal to the ray.
        valid : (N,) ndarray of bool
            Only with ``return_valid``.

        Raises
        ------
        InputError
            Bad shape or non-finite pixels; without ``return_valid``, any pixel outside the
            region where the model is invertible.
        """
        pixels = _check_points("pixels", pixels)
        if self.wide:
            r_all, valid = self._wide_rays(pixels)
        else:
            x, valid = self.undistort(pixels)
        if not return_valid and not valid.all():
            i = int(np.flatnonzero(~valid)[0])
            p = pixels[i]
            raise InputError(
                f"pixels: {int(np.sum(~valid))} of {len(valid)} points lie where the camera model is not "
                f"invertible (first: index {i}, ({p[0]:.2f}, {p[1]:.2f})); pass return_valid=True for a mask")
        n = len(pixels)
        rays = np.full((n, 3), np.nan)
        jac = np.full((n, 3, 2), np.nan)
        if valid.any():
            if self.wide:
                r = r_all[valid]
            else:
                X = np.c_[x[valid], np.ones(int(valid.sum()))]
                r = X / np.linalg.norm(X, axis=1, keepdims=True)
            _, A = self._project(r, jacobian=True)
            B = _tangent_bases(r)
            AB = A @ B  # (n, 2, 2): d pixel / d (tangent coordinates)
            rays[valid] = r
            jac[valid] = B @ np.linalg.inv(AB)
        if return_valid:
            return rays, jac, valid
        return rays, jac

    def rays_to_pixels(self, rays, *, return_valid=False):
        """Pixels of rays (or points) in the camera frame (``cv2.projectPoints``, ``cv2.fisheye`` or
        ``cv2.omnidir.projectPoints``; ds and eucm in closed form).

        Parameters
        ----------
        rays : (N, 3) array_like
            Directions or points in the camera frame (any length).
        return_valid : bool
            False (default): every ray must be valid, else InputError. True: also return the
            mask; invalid rows are NaN.

        Returns
        -------
        pixels : (N, 2) ndarray
        valid : (N,) ndarray of bool
            In front of the camera (wide models: inside their domain) and inside the first
            fold (module notes); only with ``return_valid``.
        """
        X = _check_points("rays", rays, dim=3)
        valid = self._within_fold(X)
        if not return_valid and not valid.all():
            i = int(np.flatnonzero(~valid)[0])
            where = (f"outside the {self.model} model's domain ({self.valid_angle_deg:.1f} deg off axis)"
                     if self.wide else "behind the camera or beyond the distortion model's fold")
            raise InputError(f"rays: {int(np.sum(~valid))} of {len(valid)} rays are {where} (first: index {i}); "
                             "pass return_valid=True for a mask")
        pix = np.full((len(X), 2), np.nan)
        if valid.any():
            Xv = X[valid] / np.linalg.norm(X[valid], axis=1, keepdims=True)
            pix[valid] = self._project(Xv)
        if return_valid:
            return pix, valid
        return pix

    def pixel_scale(self, pixels):
        """Pixels per radian at each pixel: ``sqrt(2 / trace(J^T J))`` (module notes).

        Parameters
        ----------
        pixels : (N, 2) array_like

        Returns
        -------
        (N,) ndarray
            NaN where the pixel is not valid.
        """
        _, J, _ = self.pixels_to_rays(pixels, return_valid=True)
        return pixel_scale_from_jacobian(J)

    def in_image(self, pixels):
        """Whether pixels lie on the image, ``-0.5 <= u <= width - 0.5`` (and ``v``), (N,) bool."""
        p = _check_points("pixels", pixels)
        return np.all((p >= -0.5) & (p <= np.array(self.size) - 0.5), axis=1)


def _ds_w2(xi, alpha):
    """The double sphere's domain bound ``w2``: valid points have ``z > -w2 |X|`` (Usenko et al. 2018; Basalt)."""
    w1 = (1.0 - alpha) / alpha if alpha > 0.5 else alpha / (1.0 - alpha)
    return float(np.clip((w1 + xi) / np.sqrt(2.0 * w1 * xi + xi * xi + 1.0), -1.0, 1.0))  # |w2| <= 1 (w1 <= 1)


def _eucm_w(alpha):
    """EUCM's domain bound ``w``: valid points have ``z > -w sqrt(beta (x^2 + y^2) + z^2)``."""
    return (1.0 - alpha) / alpha if alpha > 0.5 else alpha / (1.0 - alpha)


def _check_wide(model, d):
    """InputError unless ``d`` holds a wide model's coefficients in their ranges."""
    names = COEFFICIENT_NAMES[model]
    if d.size != len(names):
        raise InputError(f"dist: the {model} model takes {len(names)} coefficients ({', '.join(names)}), "
                         f"got {d.size}")
    if model == "ds":
        xi, alpha = d
        if not (-1.0 < xi <= 1.0 and 0.0 <= alpha <= 1.0):
            raise InputError(f"dist: the ds model needs -1 < xi <= 1 and 0 <= alpha <= 1 (order [xi, alpha], as "
                             f"Kalibr and Basalt), got xi={xi:g}, alpha={alpha:g}")
    elif model == "eucm":
        alpha, beta = d
        if not (0.0 <= alpha <= 1.0 and beta > 0.0):
            raise InputError(f"dist: the eucm model needs 0 <= alpha <= 1 and beta > 0 (order [alpha, beta], as "
                             f"Kalibr and Basalt), got alpha={alpha:g}, beta={beta:g}")
    elif d[0] < 0.0:
        raise InputError(f"dist: the omni model needs xi >= 0 (order [xi, k1, k2, p1, p2], xi first), "
                         f"got xi={d[0]:g}")


def _project_closed_form(model, X, K, dist, jacobian):
    """Pixels (N, 2) of points (N, 3) through the ds or eucm projection; with ``d pixel / d X`` (N, 2, 3).

    ``m = (x, y) / n`` with ``n = alpha d2 + (1 - alpha) (xi d1 + z)`` (ds) or
    ``n = alpha rho + (1 - alpha) z`` (eucm); the Jacobian is the chain rule of these.
    """
    x, y, z = X.T
    with np.errstate(all="ignore"):
        if model == "ds":
            xi, alpha = dist
            d1 = np.sqrt(x * x + y * y + z * z)
            k = xi * d1 + z
            d2 = np.sqrt(x * x + y * y + k * k)
            n = alpha * d2 + (1.0 - alpha) * k
        else:
            alpha, beta = dist
            rho = np.sqrt(beta * (x * x + y * y) + z * z)
            n = alpha * rho + (1.0 - alpha) * z
        m = np.c_[x / n, y / n]
        f = np.array([K[0, 0], K[1, 1]])
        p = m * f + K[:2, 2]
        if not jacobian:
            return p
        ez = np.array([0.0, 0.0, 1.0])
        if model == "ds":
            dk = xi * X / d1[:, None] + ez
            dd2 = (np.c_[x, y, np.zeros_like(z)] + k[:, None] * dk) / d2[:, None]
            dn = alpha * dd2 + (1.0 - alpha) * dk
        else:
            dn = alpha * np.c_[beta * x, beta * y, z] / rho[:, None] + (1.0 - alpha) * ez
        dm = (np.eye(2, 3)[None] - m[:, :, None] * dn[:, None, :]) / n[:, None, None]
    return p, dm * f[None, :, None]


def _unproject_closed_form(model, m, dist):
    """Unit rays (N, 3) of points ``m`` (N, 2) of a wide model's normalised plane; NaN outside its domain.

    ds, eucm: ``m = ((u - cx) / fx, (v - cy) / fy)``, Usenko et al.'s and Khomutenko et al.'s
    closed-form inverses; omni: ``m`` the undistorted point of Mei's plane, lifted onto the
    sphere as ``lambda (mx, my, 1) - (0, 0, xi)``.
    """
    mx, my = m.T
    r2 = mx * mx + my * my
    with np.errstate(all="ignore"):
        if model == "ds":
            xi, alpha = dist
            if alpha > 0.5:
                r2 = np.where(r2 < 1.0 / (2.0 * alpha - 1.0), r2, np.nan)
            mz = (1.0 - alpha * alpha * r2) / (alpha * np.sqrt(1.0 - (2.0 * alpha - 1.0) * r2) + 1.0 - alpha)
            k = (mz * xi + np.sqrt(mz * mz + (1.0 - xi * xi) * r2)) / (mz * mz + r2)
            X = np.c_[k * mx, k * my, k * mz - xi]
        elif model == "eucm":
            alpha, beta = dist
            if alpha > 0.5:
                r2 = np.where(r2 < 1.0 / ((2.0 * alpha - 1.0) * beta), r2, np.nan)
            mz = (1.0 - beta * alpha * alpha * r2) / (alpha * np.sqrt(1.0 - (2.0 * alpha - 1.0) * beta * r2)
                                                      + 1.0 - alpha)
            X = np.c_[mx, my, mz]
        else:
            xi = dist[0]
            lam = (xi + np.sqrt(1.0 + (1.0 - xi * xi) * r2)) / (1.0 + r2)
            X = np.c_[lam * mx, lam * my, lam - xi]
        X = X / np.linalg.norm(X, axis=1, keepdims=True)
    X[~np.all(np.isfinite(X), axis=1)] = np.nan
    return X


def _check_points(name, value, dim=2):
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: not a numeric array ({exc})") from None
    if a.ndim == 3 and a.shape[1] == 1:  # OpenCV's (N, 1, dim)
        a = a[:, 0]
    if a.ndim != 2 or a.shape[1] != dim:
        raise InputError(f"{name}: expected shape (N, {dim}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: {int(np.sum(~np.all(np.isfinite(a), axis=1)))} row(s) contain NaN or inf")
    return a


def estimate_from_pixels(points_left, points_right, camera_left, camera_right, *, scores=None, **options):
    """Robust relative orientation from matched pixels and the two cameras.

    Each view is undistorted with its own camera; thresholds and residuals are in the
    pixels of each image (:func:`stereo_ro.robust.estimate_relative_orientation`, whose
    keyword options pass through: ``threshold_px``, ``confidence``, ``rng``, ...).

    Parameters
    ----------
    points_left, points_right : (N, 2) array_like
        Matched pixel coordinates.
    camera_left, camera_right : Camera
    scores : (N,) array_like, optional
        Each match's quality, smaller is better (``Matches.scores``): PROSAC's order of the
        samples (:func:`stereo_ro.robust.estimate_relative_orientation`).

    Returns
    -------
    stereo_ro.robust.RobustResult
        ``inliers`` has length N; pixels where a camera model is not invertible (behind the
        camera, past a fold of the lens) are never inliers, and their number is in
        ``diagnostics["invalid_points"]``.

    Raises
    ------
    InputError
        Bad shapes, mismatched lengths, non-finite values, fewer than 5 usable pairs.

    Examples
    --------
    >>> import numpy as np
    >>> from stereo_ro.scene import make_scene
    >>> s = make_scene("general", n=200, sigma_px=0.5, rng=3)
    >>> cam_l = Camera(s.K_left, np.zeros(5), s.size_left)
    >>> cam_r = Camera(s.K_right, np.zeros(5), s.size_right)
    >>> out = estimate_from_pixels(s.pixels_left, s.pixels_right, cam_l, cam_r, rng=0)
    >>> out.status, int(out.inliers.sum()) >= 195
    ('ok', True)
    """
    from .robust import estimate_relative_orientation  # the core stays importable without the front end

    pl = _check_points("points_left", points_left)
    pr = _check_points("points_right", points_right)
    if len(pl) != len(pr):
        raise InputError(f"points_left and points_right differ in length ({len(pl)} != {len(pr)})")
    rays_l, jac_l, valid_l = camera_left.pixels_to_rays(pl, return_valid=True)
    rays_r, jac_r, valid_r = camera_right.pixels_to_rays(pr, return_valid=True)
    valid = valid_l & valid_r
    if valid.sum() < 5:
        raise InputError(f"only {int(valid.sum())} of {len(pl)} pairs can be turned into rays (need 5)")
    if scores is not None:
        scores = np.asarray(scores, dtype=np.float64)
        if scores.shape != (len(pl),):
            raise InputError(f"scores must have one value per match ({len(pl)}), got shape {scores.shape}")
        options["scores"] = scores[valid]
    out = estimate_relative_orientation(rays_l[valid], rays_r[valid], ray_jacobian_left=jac_l[valid],
                                        ray_jacobian_right=jac_r[valid], **options)
    inliers = np.zeros(len(pl), bool)
    inliers[np.flatnonzero(valid)] = out.inliers
    out.inliers = inliers
    out.diagnostics["invalid_points"] = int(np.sum(~valid))
    return out
