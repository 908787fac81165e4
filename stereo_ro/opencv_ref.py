"""The OpenCV baseline on the same correspondences, and the comparison record.

:func:`opencv_relative_pose` runs ``cv2.findEssentialMat`` + ``cv2.recoverPose`` the way
two different cameras need:

1. each view is undistorted with its own camera (:meth:`Camera.undistort`, i.e.
   ``cv2.undistortPoints`` iterated to convergence) to normalised coordinates;
2. ``findEssentialMat`` runs on those with ``cameraMatrix = I`` and the pixel threshold
   turned into normalised units (below);
3. ``recoverPose(E, x_left, x_right, I, distanceThresh=...)`` by keyword, with a
   distance threshold of 1e9 baselines: the default of 50 throws away the far points
   and picks the twisted pair on small baselines (``../shared/notes/peers.md``).

Threshold. OpenCV scores a correspondence by its Sampson distance in the coordinates it
is given: in normalised coordinates ``d_n = e / sqrt(a_l^2 + a_r^2)``, with ``a_l, a_r``
the lengths of the epipolar-constraint gradients in each view. A pixel displacement
``delta`` in view ``k`` moves that view's point by ``delta / f_k``, so the Sampson
distance in pixels is ``d_px = e / sqrt(a_l^2 / f_l^2 + a_r^2 / f_r^2)``. With
``a_l ~ a_r`` (both are sines of the angles between the rays and the epipolar plane's
normal, similar for a stereo pair) ``d_n = d_px * sqrt((1/f_l^2 + 1/f_r^2) / 2)``: the
threshold in normalised units is ``threshold_px`` times the root-mean-square of the two
inverse focal lengths (``f = (fx + fy) / 2``, over ``1 + xi`` for ds and omni cameras, whose normalised
plane is scaled so on their axis); for one camera, ``threshold_px / f`` as in
OpenCV's own overloads.

The two-camera overload ``findEssentialMat(p1, p2, K1, d1, K2, d2, ...)`` (not used)
undistorts with OpenCV's default of 5 iterations, re-projects both views into the mean of
the two ``K`` and measures the threshold there, fixes ``maxIters = 1000``, and its
``recoverPose`` twin has no ``distanceThresh`` (checked with cv2 5.1.0: default
``undistortPoints`` into ``(K1 + K2) / 2`` followed by the one-camera call reproduces its E
to 1e-6). :func:`opencv_relative_pose_averaged` calls it, for comparison
(``tests/test_opencv_ref.py``).

``findEssentialMat`` raises on ordinary input (a ``solvePoly`` assertion on SIFT matches
of a chessboard, ``../shared/data/chessboard_rig/README.md``) and USAC can return None:
every OpenCV error is caught and recorded (``ok=False``, ``error``), never raised.
Measured on those pairs (RANSAC): the assertion comes with repeated points in a view
(ratio-test matches without the mutual check, many left features on one right one);
the same matches made one-to-one never raised (7 of 7 pairs), so the record names the
repeats when there are any.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from . import geometry
from .camera import Camera
from .errors import InputError
from .solver import sampson_residuals

__all__ = [
    "METHODS",
    "OpenCVPose",
    "Comparison",
    "opencv_relative_pose",
    "opencv_relative_pose_averaged",
    "normalized_threshold",
    "sampson_px",
    "compare",
]

METHODS = {
    "RANSAC": cv2.RANSAC,
    "LMEDS": cv2.LMEDS,
    "USAC_DEFAULT": cv2.USAC_DEFAULT,
    "USAC_FAST": cv2.USAC_FAST,
    "USAC_ACCURATE": cv2.USAC_ACCURATE,
    "USAC_PROSAC": cv2.USAC_PROSAC,
    "USAC_MAGSAC": cv2.USAC_MAGSAC,
}
DEFAULT_METHODS = ("RANSAC", "USAC_MAGSAC")
# recoverPose drops points farther than this many baselines; large keeps every point.
DISTANCE_THRESH = 1e9


@dataclass
class OpenCVPose:
    """One OpenCV estimate (or why there is none).

    Attributes
    ----------
    ok : bool
    method : str
    R, t : (3, 3), (3,) ndarray or None
        ``X_right = R @ X_left + t``, ``|t| = 1`` (``cv2.recoverPose``'s output).
    E : (3, 3) ndarray or None
        The essential matrix in normalised coordinates.
    inliers : (N,) ndarray of bool
        ``findEssentialMat``'s inliers that also pass ``recoverPose``'s cheirality test
        (all False when not ok). Points outside a camera's valid region are never inliers.
    inliers_essential : (N,) ndarray of bool
        ``findEssentialMat``'s mask alone.
    threshold_px : float
    threshold_normalized : float
        The threshold handed to OpenCV (module notes).
    time_s : float
        Wall time of ``findEssentialMat`` + ``recoverPose`` (s).
    error : str or None
        The OpenCV error (first line) or the reason for no result.
    cv_version : str
    info : dict
        ``candidates`` (essential matrices returned), ``valid_points``,
        ``repeated_points`` (left, right: points equal to an earlier one), ``prob``,
        ``max_iters``, ``distance_thresh``, ``time_find_s``, ``time_recover_s``.
    """

    ok: bool
    method: str
    R: np.ndarray | None
    t: np.ndarray | None
    E: np.ndarray | None
    inliers: np.ndarray
    inliers_essential: np.ndarray
    threshold_px: float
    threshold_normalized: float
    time_s: float
    error: str | None = None
    cv_version: str = cv2.__version__
    info: dict = field(default_factory=dict)

    @property
    def n_inliers(self):
        return int(np.sum(self.inliers))

    def __bool__(self):
        return bool(self.ok)


def _check_pixels(name, value):
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: not a numeric array ({exc})") from None
    if a.ndim == 3 and a.shape[1] == 1:
        a = a[:, 0]
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError(f"{name}: expected shape (N, 2), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: contains NaN or inf")
    return a


def _check_inputs(points_left, points_right, camera_left, camera_right):
    pl = _check_pixels("points_left", points_left)
    pr = _check_pixels("points_right", points_right)
    if len(pl) != len(pr):
        raise InputError(f"points_left and points_right differ in length ({len(pl)} != {len(pr)})")
    for name, cam in (("camera_left", camera_left), ("camera_right", camera_right)):
        if not isinstance(cam, Camera):
            raise InputError(f"{name}: expected stereo_ro.camera.Camera, got {type(cam).__name__}")
    return pl, pr


def _method(method):
    key = str(method).upper()
    if key not in METHODS:
        raise InputError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    return key, METHODS[key]


def normalized_threshold(threshold_px, camera_left, camera_right):
    """A pixel threshold in normalised units: ``threshold_px * sqrt((1/f_l^2 + 1/f_r^2) / 2)`` (module notes).

    ``f`` is each camera's scale of the normalised plane on its axis (:attr:`Camera.axis_focal`:
    the mean focal length, over ``1 + xi`` for the ds and omni models).
    """
    return float(threshold_px) * float(np.sqrt(0.5 * (camera_left.axis_focal ** -2 + camera_right.axis_focal ** -2)))


def _repeats(points):
    """How many points (N, 2) repeat an earlier one exactly."""
    return int(len(points) - len(np.unique(points, axis=0))) if len(points) else 0


def _error_text(exc):
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[-1].strip() if text else ''}" if text else type(exc).__name__


def _fail(method, n, thr_px, thr_n, t0, error, info):
    return OpenCVPose(False, method, None, None, None, np.zeros(n, bool), np.zeros(n, bool), float(thr_px),
                      float(thr_n), time.perf_counter() - t0, error, cv2.__version__, info)


def _recover(E_all, xl, xr, mask, distance_thresh):
    """recoverPose on each 3x3 block of ``E_all``; the one with most points in front wins."""
    best = None
    eye = np.eye(3)
    for k in range(E_all.shape[0] // 3):
        E = np.ascontiguousarray(E_all[3 * k:3 * k + 3])
        m = mask.copy()
        count, R, t, m_out, _ = cv2.recoverPose(E, xl, xr, cameraMatrix=eye, distanceThresh=distance_thresh,
                                                mask=m)
        if best is None or count > best[0]:
            best = (int(count), E, R, t.ravel(), m_out.ravel() != 0)
    return best


def opencv_relative_pose(points_left, points_right, camera_left, camera_right, *, method="USAC_MAGSAC",
                         threshold_px=1.0, prob=0.999, max_iters=1000, distance_thresh=DISTANCE_THRESH):
    """``cv2.findEssentialMat`` + ``cv2.recoverPose`` on two (possibly different) cameras.

    Parameters
    ----------
    points_left, points_right : (N, 2) array_like
        Corresponding pixels.
    camera_left, camera_right : Camera
        Each view is undistorted with its own camera.
    method : str
        A key of ``METHODS``: ``"RANSAC"``, ``"LMEDS"``, ``"USAC_MAGSAC"`` (default),
        ``"USAC_ACCURATE"``, ``"USAC_DEFAULT"``, ``"USAC_FAST"``, ``"USAC_PROSAC"``.
    threshold_px : float
        Inlier threshold on the Sampson distance, pixels (turned into normalised units as
        in the module notes).
    prob : float
        Confidence of the robust search.
    max_iters : int
        Iterations of the robust search.
    distance_thresh : float
        ``recoverPose``'s ``distanceThresh`` in baselines.

    Returns
    -------
    OpenCVPose
        ``ok=False`` with ``error`` set when OpenCV raises, returns no model, or fewer
        than 5 points are valid in both cameras.

    Raises
    ------
    InputError
        Only for arguments no estimate could use: shapes, NaN, unknown method, cameras of
        the wrong type, a non-positive threshold.
    """
    pl, pr = _check_inputs(points_left, points_right, camera_left, camera_right)
    name, flag = _method(method)
    if not np.isfinite(threshold_px) or threshold_px <= 0:
        raise InputError(f"threshold_px: expected a positive number, got {threshold_px}")
    if not 0 < prob < 1:
        raise InputError(f"prob: expected 0 < prob < 1, got {prob}")
    t0 = time.perf_counter()
    n = len(pl)
    thr_n = normalized_threshold(threshold_px, camera_left, camera_right)
    info = {"prob": float(prob), "max_iters": int(max_iters), "distance_thresh": float(distance_thresh),
            "repeated_points": (_repeats(pl), _repeats(pr))}
    xl, vl = camera_left.undistort(pl)
    xr, vr = camera_right.undistort(pr)
    valid = vl & vr
    info["valid_points"] = int(valid.sum())
    if valid.sum() < 5:
        return _fail(name, n, threshold_px, thr_n, t0, f"only {int(valid.sum())} points valid in both cameras", info)
    a = np.ascontiguousarray(xl[valid])
    b = np.ascontiguousarray(xr[valid])
    try:
        t1 = time.perf_counter()
        E_all, mask = cv2.findEssentialMat(a, b, np.eye(3), method=flag, prob=float(prob), threshold=thr_n,
                                           maxIters=int(max_iters))
        info["time_find_s"] = time.perf_counter() - t1
        if E_all is None or E_all.size == 0 or E_all.shape[0] % 3 or E_all.shape[1] != 3:
            return _fail(name, n, threshold_px, thr_n, t0,
                         f"findEssentialMat returned no model ({None if E_all is None else E_all.shape})", info)
        info["candidates"] = E_all.shape[0] // 3
        mask = (np.zeros((len(a), 1), np.uint8) + 1) if mask is None else mask.reshape(-1, 1).astype(np.uint8)
        t2 = time.perf_counter()
        count, E, R, t, m_pose = _recover(E_all, a, b, mask, float(distance_thresh))
        info["time_recover_s"] = time.perf_counter() - t2
    except cv2.error as exc:
        text = _error_text(exc)
        if info["repeated_points"] != (0, 0):
            text += (f" [the input repeats {info['repeated_points'][0]} left and {info['repeated_points'][1]} "
                     "right points; OpenCV's five-point solver fails on repeated points]")
        return _fail(name, n, threshold_px, thr_n, t0, text, info)
    if count == 0 or not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
        return _fail(name, n, threshold_px, thr_n, t0, "recoverPose: no point in front of both cameras", info)
    inl_e = np.zeros(n, bool)
    inl_e[np.flatnonzero(valid)] = mask.ravel() != 0
    inl = np.zeros(n, bool)
    inl[np.flatnonzero(valid)] = m_pose
    t = t / np.linalg.norm(t)
    return OpenCVPose(True, name, np.asarray(R, float), np.asarray(t, float), np.asarray(E, float), inl, inl_e,
                      float(threshold_px), thr_n, time.perf_counter() - t0, None, cv2.__version__, info)


def opencv_relative_pose_averaged(points_left, points_right, camera_left, camera_right, *, method="RANSAC",
                                  threshold_px=1.0, prob=0.999):
    """OpenCV's two-camera overloads, as users call them (for comparison only).

    ``findEssentialMat(p1, p2, K1, d1, K2, d2, method, prob, threshold)`` and
    ``recoverPose(p1, p2, K1, d1, K2, d2, E, method=, prob=, threshold=, mask=)``: 5
    undistortion iterations, the threshold measured in the mean of ``K1`` and ``K2``,
    ``maxIters`` 1000 and ``recoverPose``'s default ``distanceThresh`` of 50 baselines.
    In OpenCV 5.1 this ``recoverPose`` overload treats ``E`` as an output: it estimates E
    again with its own ``method`` (default RANSAC), so a USAC estimate passed in is silently
    replaced unless the method is passed too (done here). Pinhole cameras only. Errors are
    caught like :func:`opencv_relative_pose`'s.

    Returns
    -------
    OpenCVPose
    """
    pl, pr = _check_inputs(points_left, points_right, camera_left, camera_right)
    name, flag = _method(method)
    if camera_left.model != "pinhole" or camera_right.model != "pinhole":
        raise InputError(f"camera_left, camera_right: the two-camera overloads take pinhole models only, got "
                         f"{camera_left.model} and {camera_right.model}")
    n = len(pl)
    t0 = time.perf_counter()
    K0 = 0.5 * (camera_left.K + camera_right.K)
    thr_n = float(threshold_px) / (0.5 * (K0[0, 0] + K0[1, 1]))
    info = {"prob": float(prob), "max_iters": 1000, "distance_thresh": 50.0, "valid_points": n}
    try:
        E, mask = cv2.findEssentialMat(pl, pr, camera_left.K, camera_left.dist, camera_right.K, camera_right.dist,
                                       method=flag, prob=float(prob), threshold=float(threshold_px))
        if E is None or E.shape != (3, 3):
            return _fail(name, n, threshold_px, thr_n, t0,
                         f"findEssentialMat returned no single model ({None if E is None else E.shape})", info)
        mask = mask.reshape(-1, 1).astype(np.uint8)
        # This overload re-estimates E with its own method, prob and threshold (the E passed
        # in is an output only; measured with 5.1), so they are passed again.
        count, E, R, t, m_pose = cv2.recoverPose(pl, pr, camera_left.K, camera_left.dist, camera_right.K,
                                                 camera_right.dist, E=E, method=flag, prob=float(prob),
                                                 threshold=float(threshold_px), mask=mask.copy())
    except cv2.error as exc:
        return _fail(name, n, threshold_px, thr_n, t0, _error_text(exc), info)
    inl_e = mask.ravel() != 0
    t = t.ravel() / np.linalg.norm(t)
    return OpenCVPose(True, name + " (averaged K)", np.asarray(R, float), t, np.asarray(E, float),
                      m_pose.ravel() != 0, inl_e, float(threshold_px), thr_n, time.perf_counter() - t0, None,
                      cv2.__version__, info)


# ---------------------------------------------------------------------------
# The comparison


def sampson_px(R, t, points_left, points_right, camera_left, camera_right):
    """First-order (Sampson) distance in pixels of each correspondence to the pose ``R, t``.

    The coplanarity error of the unit rays divided by its standard deviation for 1 px
    of noise in each pixel coordinate of each view, with each camera's full ray Jacobian
    (:func:`stereo_ro.solver.sampson_residuals`): the smallest pixel displacement, in the
    two images together, that makes the pair coplanar. Distortion and unequal cameras
    are accounted for exactly to first order.

    Parameters
    ----------
    R, t : (3, 3), (3,) array_like
        ``X_right = R @ X_left + t``.
    points_left, points_right : (N, 2) array_like
    camera_left, camera_right : Camera

    Returns
    -------
    (N,) ndarray
        Signed distances (px), with the sign of Horn's ``e = [b l' r] = -x_r^T E x_l``
        (opposite to the classic ``x_r^T F x_l``; for pinhole cameras the magnitudes agree
        with the classic pixel Sampson distance to first order, ``tests/test_opencv_ref.py``);
        NaN where a pixel is outside its camera's valid region.
    """
    pl, pr = _check_inputs(points_left, points_right, camera_left, camera_right)
    return _sampson_on(_RayPairs(pl, pr, camera_left, camera_right), R, t)


class _RayPairs:
    """The rays of both views and their pixel covariances, computed once for several poses."""

    def __init__(self, pl, pr, camera_left, camera_right):
        rl, Jl, vl = camera_left.pixels_to_rays(pl, return_valid=True)
        rr, Jr, vr = camera_right.pixels_to_rays(pr, return_valid=True)
        self.n = len(pl)
        self.valid = v = vl & vr
        self.rl, self.rr = rl[v], rr[v]
        self.cov_l = Jl[v] @ np.swapaxes(Jl[v], 1, 2)
        self.cov_r = Jr[v] @ np.swapaxes(Jr[v], 1, 2)


def _sampson_on(rays, R, t):
    out = np.full(rays.n, np.nan)
    if rays.valid.any():
        t = np.asarray(t, float)
        b = -t / np.linalg.norm(t)
        out[rays.valid], _, _ = sampson_residuals(rays.rl, rays.rr, np.asarray(R, float), b, rays.cov_l,
                                                  rays.cov_r)
    return out


@dataclass
class Comparison:
    """stereo_ro against OpenCV on the same correspondences.

    Attributes
    ----------
    ok : bool
        Whether OpenCV produced a pose (the stereo_ro numbers are filled in either way).
    method : str
        The OpenCV method.
    rotation_angle_deg : float
        Angle of ``R_stereo_ro @ R_opencv^T``; NaN when OpenCV failed.
    baseline_angle_deg : float
        Angle between the two unit translations (0-180); NaN when OpenCV failed.
    sampson_rms_px : dict
        ``{"stereo_ro": ..., "opencv": ...}``: RMS Sampson distance (:func:`sampson_px`)
        of each pose on the common inliers; the stereo_ro one on its own inliers when
        OpenCV failed.
    inliers : dict
        ``{"stereo_ro": n, "opencv": n, "common": n}``.
    time_s : dict
        ``{"stereo_ro": s or None, "opencv": s}``.
    error : str or None
        OpenCV's error when it failed.
    cv_version : str
    """

    ok: bool
    method: str
    rotation_angle_deg: float
    baseline_angle_deg: float
    sampson_rms_px: dict
    inliers: dict
    time_s: dict
    error: str | None = None
    cv_version: str = cv2.__version__

    def as_dict(self):
        """Plain types, for JSON or YAML."""
        return {
            "ok": bool(self.ok), "method": self.method, "rotation_angle_deg": float(self.rotation_angle_deg),
            "baseline_angle_deg": float(self.baseline_angle_deg),
            "sampson_rms_px": {k: (None if v is None else float(v)) for k, v in self.sampson_rms_px.items()},
            "inliers": {k: int(v) for k, v in self.inliers.items()},
            "time_s": {k: (None if v is None else float(v)) for k, v in self.time_s.items()},
            "error": self.error, "cv_version": self.cv_version,
        }


def _rms(x):
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2))) if len(x) else float("nan")


def compare(R, t, opencv_pose, points_left, points_right, camera_left, camera_right, *, inliers=None,
            time_s=None):
    """Compare a stereo_ro pose with an :class:`OpenCVPose` on the same correspondences.

    Parameters
    ----------
    R, t : (3, 3), (3,) array_like
        The stereo_ro solution, ``X_right = R @ X_left + t`` (``RelativeOrientation.R, .t``).
    opencv_pose : OpenCVPose
    points_left, points_right : (N, 2) array_like
        The correspondences both were computed from.
    camera_left, camera_right : Camera
    inliers : (N,) array_like of bool, optional
        The stereo_ro inliers (default: all, as for ``relative_orientation``).
    time_s : float, optional
        stereo_ro's wall time (``RelativeOrientation.info["timings"]["total"]``).

    Returns
    -------
    Comparison
    """
    pl, pr = _check_inputs(points_left, points_right, camera_left, camera_right)
    if not isinstance(opencv_pose, OpenCVPose):
        raise InputError(f"opencv_pose: expected OpenCVPose, got {type(opencv_pose).__name__}")
    n = len(pl)
    ours = np.ones(n, bool) if inliers is None else np.asarray(inliers, bool).ravel()
    if ours.shape != (n,):
        raise InputError(f"inliers: expected shape ({n},), got {ours.shape}")
    if opencv_pose.inliers.shape != (n,):
        raise InputError(f"opencv_pose: computed on {opencv_pose.inliers.shape[0]} points, not these {n}")
    R = np.asarray(R, float)
    t = np.asarray(t, float)
    rays = _RayPairs(pl, pr, camera_left, camera_right)  # once for both poses
    d_ours = _sampson_on(rays, R, t)
    times = {"stereo_ro": None if time_s is None else float(time_s), "opencv": float(opencv_pose.time_s)}
    if not opencv_pose.ok:
        return Comparison(False, opencv_pose.method, float("nan"), float("nan"),
                          {"stereo_ro": _rms(d_ours[ours]), "opencv": None},
                          {"stereo_ro": int(ours.sum()), "opencv": 0, "common": 0}, times, opencv_pose.error,
                          opencv_pose.cv_version)
    common = ours & opencv_pose.inliers
    d_cv = _sampson_on(rays, opencv_pose.R, opencv_pose.t)
    return Comparison(
        True, opencv_pose.method,
        float(np.rad2deg(geometry.rotation_angle(R, opencv_pose.R))),
        float(np.rad2deg(geometry.direction_angle(t, opencv_pose.t))),
        {"stereo_ro": _rms(d_ours[common]), "opencv": _rms(d_cv[common])},
        {"stereo_ro": int(ours.sum()), "opencv": opencv_pose.n_inliers, "common": int(common.sum())},
        times, None, opencv_pose.cv_version,
    )
