"""Rectified image pairs, guide-line previews and the rectification quality figure (issue 6).

:func:`rectify_pair` warps a pair so that epipolar lines are image rows:
``R1 R2 P1 P2 Q`` come from :func:`stereo_ro.io.opencv_yaml.rectify` (the same
``cv2.stereoRectify`` / ``cv2.fisheye.stereoRectify`` call, with ``CALIB_ZERO_DISPARITY``,
that :func:`~stereo_ro.io.write_extrinsics` writes to ``extrinsics.yml``), the maps from
``cv2.initUndistortRectifyMap`` (``cv2.fisheye.initUndistortRectifyMap``) and the images
from ``cv2.remap``. :func:`rectify_points` maps pixels the same way
(``cv2.undistortPoints(..., R=R1, P=P1)``), and :func:`vertical_disparity` is the quality
figure: ``|y_left - y_right|`` of the (inlier) matches after rectification, median and 95th
percentile in rectified pixels, to be reported with every result
(:attr:`Rectified.quality` when :func:`rectify_pair` is given the matches).

Wide cameras (ds, eucm, omni; docs/CAMERAS.md), which OpenCV's rectification does not take,
alone or paired with any other model: the rotations are ``cv2.stereoRectify``'s, the targets
pinhole cameras (:func:`stereo_ro.io.opencv_yaml.rectify`'s notes: the focal length of the
coarser camera's centre, or wider with ``alpha``), and :func:`model_maps` builds the maps
from the camera model's own projection, ``Camera.rays_to_pixels`` of the rectified rays. For
Mei's model these maps equal ``cv2.omnidir.initUndistortRectifyMap(..., RECTIFY_PERSPECTIVE)``
(tests/test_rectify_models.py). :func:`rectify_points` then rotates the model's rays and
projects them with the target (NaN behind it).

Targets
-------
``target="pinhole"`` (default) is OpenCV's rectified pinhole camera. A pinhole cannot show
rays at 90 degrees or more from its axis and stretches the periphery by ``1 / cos^2``, so for
fisheye fields ``target="longlat"`` gives the epipolar longitude-latitude projection: in the
rectified frame (baseline along ``x``) a pixel ``(u, v)`` is the ray
``(sin a, cos a sin b, cos a cos b)`` with ``a = (u - cx) / f`` (the angle within the
epipolar plane) and ``b = (v - cy) / f`` (the plane's angle about the baseline), so that
every row is one epipolar plane of both views over the whole sphere; a vertical rig swaps
the roles of rows and columns. ``f`` is in pixels per radian: the pinhole target's focal
length for ``alpha`` 0 (the same centre resolution), shrinking with ``alpha`` to the width
spanning 180 degrees at ``alpha`` 1. Disparities are then angles, so ``Q`` is None; the maps
come from the camera models for every pair (:func:`model_maps`), and ``extrinsics.yml``
keeps the pinhole targets.

Convention: ``X_right = R @ X_left + t``; ``t`` may have unit length (only ``P2`` and
``Q`` carry its length). Pixels are OpenCV's ``(u, v)`` = (column, row), centres at integers.

Sizes
-----
``cv2.stereoRectify`` takes one image size; stereo_ro passes the left camera's (see
:mod:`stereo_ro.io.opencv_yaml`), so both rectified images have the left size by default.
``size=(w, h)`` asks for another output size: the rectified cameras are then scaled by
``s = min(w / w_left, h / h_left)`` about the image centres (``P1``, ``P2`` by the same
``s`` and offset, ``Q`` accordingly), which keeps rows epipolar (both images get the same
row map) and pixels square (``Q`` stays valid).

Accuracy
--------
Points are undistorted with the camera's iteration (:data:`stereo_ro.camera.UNDISTORT_CRITERIA`,
1e-10 px round trips) instead of OpenCV's default 5 fixed-point iterations (up to 0.17 px
off for strong distortion), so with the true pose exact correspondences have vertical
disparities at the 1e-9 px level (float64 round-off), far inside any tolerance. The maps
are ``CV_32FC1`` (not the fixed-point ``CV_16SC2``, which quantises to 1/32 px): a float32
coordinate below 1024 px is within 6e-5 px, and ``cv2.remap``'s bilinear interpolation
only low-passes the intensities.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .camera import UNDISTORT_CRITERIA, Camera
from .errors import InputError
from .io._common import atomic_path
# The rectification helper of the extrinsics writer (public in stereo_ro.io): reused so
# that the rectified images match the R1 R2 P1 P2 Q written to extrinsics.yml.
from .io.opencv_yaml import rectify as _stereo_rectify

__all__ = ["Rectified", "rectify_pair", "rectify_points", "vertical_disparity", "preview", "guide_rows",
           "model_maps", "can_rectify", "TARGETS", "DEFAULT_LINE_COLOUR"]

DEFAULT_LINE_COLOUR = (0, 255, 0)  # BGR green
# Rectified projections: a pinhole camera, or epipolar longitude-latitude (module notes).
TARGETS = ("pinhole", "longlat")


@dataclass(eq=False)
class Rectified:
    """A rectified image pair and its rectification.

    Attributes
    ----------
    left, right : (h, w) or (h, w, 3) ndarray
        The rectified images (the input dtype), ``(w, h) = size``.
    R1, R2 : (3, 3) ndarray
        Rotations from the original to the rectified camera frames.
    P1, P2 : (3, 4) ndarray
        Projection matrices of the rectified cameras (rectified left frame; pixels, and the
        length unit of ``t`` in ``P2[:, 3]``).
    Q : (4, 4) ndarray or None
        Disparity-to-depth matrix (``cv2.reprojectImageTo3D``), units of ``t``; None for the
        ``"longlat"`` target (its disparities are angles, not pixels of a pinhole camera).
    maps : tuple of two (map_x, map_y)
        ``(h, w)`` float32 ``cv2.remap`` maps of the left and the right image.
    size : (2,) tuple of int
        Rectified ``(width, height)`` in pixels.
    model : {"pinhole", "fisheye", "model"}
        Which maps: OpenCV's two models, or ``"model"`` (:func:`model_maps`, a pair with a
        wide camera).
    camera_left, camera_right : Camera
    quality : dict or None
        :func:`vertical_disparity` of the matches given to :func:`rectify_pair`.
    target : {"pinhole", "longlat"}
        The rectified projection (module notes).
    """

    left: np.ndarray
    right: np.ndarray
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    maps: tuple
    size: tuple
    model: str
    camera_left: Camera = field(repr=False, default=None)
    camera_right: Camera = field(repr=False, default=None)
    quality: dict | None = None
    target: str = "pinhole"

    def rectify_points(self, points_left, points_right):
        """:func:`rectify_points` with this rectification."""
        return rectify_points(points_left, points_right, self.camera_left, self.camera_right,
                              self.R1, self.R2, self.P1, self.P2, target=self.target)

    def vertical_disparity(self, points_left, points_right, inliers=None):
        """:func:`vertical_disparity` with this rectification."""
        return vertical_disparity(points_left, points_right, self.camera_left, self.camera_right,
                                  self.R1, self.R2, self.P1, self.P2, inliers=inliers, target=self.target)


def can_rectify(camera_left, camera_right):
    """Whether :func:`rectify_pair` takes this pair: every pair but a pinhole with a fisheye camera.

    Two pinhole or two fisheye cameras go through OpenCV's rectification; a pair with a wide
    camera (ds, eucm, omni) through maps of the camera models. OpenCV rectifies no mixed
    pinhole-fisheye pair.
    """
    if camera_left.wide or camera_right.wide:
        return True
    return camera_left.model == camera_right.model


# ---------------------------------------------------------------------------
# Checks


def _check_camera(name, camera):
    if not isinstance(camera, Camera):
        raise InputError(f"{name}: expected a stereo_ro.Camera, got {type(camera).__name__}")
    return camera


def _check_image(name, image, camera):
    if not isinstance(image, np.ndarray):
        raise InputError(f"{name}: expected a numpy image array, got {type(image).__name__}")
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3, 4)):
        raise InputError(f"{name}: expected an (h, w) or (h, w, 1|3|4) image, got shape {image.shape}")
    if image.dtype not in (np.uint8, np.uint16, np.int16, np.float32, np.float64):
        raise InputError(f"{name}: cv2.remap does not take dtype {image.dtype}")
    w, h = camera.size
    if image.shape[:2] != (h, w):
        raise InputError(f"{name}: image is {image.shape[1]}x{image.shape[0]} but its camera is {w}x{h}")
    return image


def _check_matrix(name, value, shape):
    try:
        m = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: not a numeric array") from None
    if m.size != int(np.prod(shape)):
        raise InputError(f"{name}: expected shape {shape}, got {m.shape}")
    m = m.reshape(shape)
    if not np.all(np.isfinite(m)):
        raise InputError(f"{name}: contains NaN or inf")
    return m


def _check_pose(R, t):
    R = _check_matrix("R", R, (3, 3))
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) <= 0:
        raise InputError("R: not a rotation matrix (R R^T != I or det(R) <= 0)")
    t = _check_matrix("t", t, (3,))
    if np.linalg.norm(t) < 1e-12:
        raise InputError("t: zero baseline; a pair without translation cannot be rectified")
    return R, t


def _check_points(name, value):
    try:
        p = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: not a numeric array") from None
    if p.ndim == 3 and p.shape[1] == 1:
        p = p[:, 0]
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"{name}: expected shape (N, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{name}: contains NaN or inf")
    return p


def _check_pair(points_left, points_right):
    pl = _check_points("points_left", points_left)
    pr = _check_points("points_right", points_right)
    if len(pl) != len(pr):
        raise InputError(f"points_left and points_right: different counts ({len(pl)} and {len(pr)})")
    return pl, pr


# ---------------------------------------------------------------------------
# Rectification


def _rescale(P1, P2, Q, old_size, new_size):
    """Scale the rectified cameras uniformly about the image centres to ``new_size``."""
    (w0, h0), (w1, h1) = old_size, new_size
    s = min(w1 / w0, h1 / h0)
    ox = 0.5 * (w1 - 1) - s * 0.5 * (w0 - 1)
    oy = 0.5 * (h1 - 1) - s * 0.5 * (h0 - 1)
    A = np.array([[s, 0.0, ox], [0.0, s, oy], [0.0, 0.0, 1.0]])
    # Q maps (x, y, d, 1) -> X; pixels become s x + o and disparities s d.
    B_inv = np.array([[1 / s, 0, 0, -ox / s], [0, 1 / s, 0, -oy / s], [0, 0, 1 / s, 0], [0, 0, 0, 1.0]])
    return A @ P1, A @ P2, Q @ B_inv


def rectify_pair(image_left, image_right, camera_left, camera_right, R, t, *, alpha=0.0, size=None,
                 interpolation=cv2.INTER_LINEAR, points_left=None, points_right=None, inliers=None,
                 target="pinhole"):
    """Rectify an image pair: epipolar lines become image rows.

    Parameters
    ----------
    image_left, image_right : (h, w) or (h, w, c) ndarray
        Images of ``camera_left`` and ``camera_right`` (each of its camera's size).
    camera_left, camera_right : Camera
        Both ``"pinhole"``, both ``"fisheye"``, or a pair with a wide camera (``"ds"``,
        ``"eucm"``, ``"omni"``: maps from the models, module notes); OpenCV cannot rectify
        a pinhole with a fisheye camera (:func:`can_rectify`).
    R : (3, 3) array_like
    t : (3,) array_like
        ``X_right = R @ X_left + t``; any length (a unit vector is fine: only ``P2`` and
        ``Q`` carry the length).
    alpha : float
        ``cv2.stereoRectify``'s free scaling in [0, 1] (0: only valid pixels, 1: every
        source pixel kept), or -1 for OpenCV's default. Fisheye: the ``balance`` (-1 means 0).
        A pair with a wide camera: 0 (and -1) keeps the coarser camera's centre resolution, 1
        widens the pinhole target to +-60 degrees (longlat: to 180 degrees across).
    size : (2,) tuple of int, optional
        Rectified ``(width, height)``; default the left camera's size (module notes).
    interpolation : int
        ``cv2.remap`` interpolation flag.
    points_left, points_right : (N, 2) array_like, optional
        Matches (pixels of the original images); then :attr:`Rectified.quality` holds their
        :func:`vertical_disparity`.
    inliers : (N,) array_like of bool or int, optional
        Which matches count (a mask or indices).
    target : {"pinhole", "longlat"}
        The rectified projection: OpenCV's pinhole cameras (default), or the epipolar
        longitude-latitude projection for fields too wide for a pinhole (module notes; maps
        from the camera models for every pair, ``Q`` None).

    Returns
    -------
    Rectified

    Raises
    ------
    InputError
        An image that is not an array or not its camera's size; not a Camera; mixed camera
        models; ``R`` not a rotation; zero or non-finite ``t``; bad ``alpha`` or ``size``.
    """
    _check_camera("camera_left", camera_left)
    _check_camera("camera_right", camera_right)
    _check_image("image_left", image_left, camera_left)
    _check_image("image_right", image_right, camera_right)
    R, t = _check_pose(R, t)
    try:
        alpha = float(alpha)
    except (TypeError, ValueError):
        raise InputError(f"alpha: expected a number in [0, 1] or -1, got {alpha!r}") from None
    if not (alpha == -1.0 or 0.0 <= alpha <= 1.0):
        raise InputError(f"alpha: expected a number in [0, 1] or -1, got {alpha!r}")
    if size is not None:
        try:
            new_size = tuple(int(s) for s in size)
            ok = len(new_size) == 2 and min(new_size) > 0 and np.allclose(np.asarray(size, float), new_size)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise InputError(f"size: expected two positive integers (width, height), got {size!r}")
    if target not in TARGETS:
        raise InputError(f"target: expected one of {TARGETS}, got {target!r}")
    rect = _stereo_rectify(camera_left, camera_right, R, t, alpha=alpha)
    if rect is None:
        raise InputError(f"camera_left, camera_right: cannot rectify a {camera_left.model} camera with a "
                         f"{camera_right.model} camera (OpenCV rectifies two pinhole or two fisheye cameras; "
                         "stereo_ro any pair with a ds, eucm or omni camera)")
    R1, R2, P1, P2, Q = (np.asarray(rect[k], dtype=np.float64) for k in ("R1", "R2", "P1", "P2", "Q"))
    out_size = tuple(int(s) for s in rect["size"])
    if target == "longlat":
        P1, P2 = _longlat_targets(P1, P2, _stereo_rectify(camera_left, camera_right, R, t, alpha=0.0)["P1"],
                                  out_size, alpha)
    if size is not None and new_size != out_size:
        P1, P2, Q = _rescale(P1, P2, Q, out_size, new_size)
        out_size = new_size
    model = "model" if rect["maps"] == "model" or target != "pinhole" else camera_left.model
    if target != "pinhole":
        Q = None
    maps, images = [], []
    for cam, Ri, Pi, img in ((camera_left, R1, P1, image_left), (camera_right, R2, P2, image_right)):
        if model == "model":
            mx, my = model_maps(cam, Ri, Pi, out_size, target=target, vertical=_vertical(P2))
        elif model == "fisheye":
            mx, my = cv2.fisheye.initUndistortRectifyMap(cam.K, cam.dist.reshape(4, 1), Ri, Pi, out_size,
                                                         cv2.CV_32FC1)
        else:
            mx, my = cv2.initUndistortRectifyMap(cam.K, cam.dist, Ri, Pi, out_size, cv2.CV_32FC1)
        maps.append((mx, my))
        images.append(cv2.remap(img, mx, my, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0))
    result = Rectified(images[0], images[1], R1, R2, P1, P2, Q, tuple(maps), out_size, model,
                       camera_left, camera_right, target=target)
    if points_left is not None or points_right is not None:
        if points_left is None or points_right is None:
            raise InputError("points_left and points_right: give both or neither")
        result.quality = result.vertical_disparity(points_left, points_right, inliers)
    return result


def _longlat_targets(P1, P2, P1_alpha0, size, alpha):
    """The longlat targets' pixels per radian: the pinhole target's focal length for alpha 0,
    shrinking with alpha to the one where the rectified width spans 180 degrees."""
    f0 = float(P1_alpha0[0, 0])
    f1 = min(f0, 0.5 * size[0] / (0.5 * np.pi))
    f = f0 + (0.0 if alpha < 0 else float(alpha)) * (f1 - f0)
    out = []
    for P in (P1, P2):
        P = P.copy()
        P[:, 3] *= f / P[0, 0]
        P[0, 0] = P[1, 1] = f
        out.append(P)
    return out


def _vertical(P2):
    """A vertical rig (OpenCV makes its epipolar lines columns): ``|P2[1, 3]| > |P2[0, 3]|``."""
    P2 = np.asarray(P2, dtype=np.float64)
    return P2.shape == (3, 4) and abs(P2[1, 3]) > abs(P2[0, 3])


def _target_rays(u, v, Kn, target, vertical):
    """Rays (N, 3) of the rectified frame at target pixels ``u, v`` (N,)."""
    if target == "pinhole":
        return np.linalg.solve(Kn, np.stack([u, v, np.ones_like(u)])).T
    a = (u - Kn[0, 2]) / Kn[0, 0]  # column angle
    b = (v - Kn[1, 2]) / Kn[1, 1]  # row angle
    if vertical:  # columns are the epipolar planes about the y axis
        return np.c_[np.cos(b) * np.sin(a), np.sin(b), np.cos(b) * np.cos(a)]
    return np.c_[np.sin(a), np.cos(a) * np.sin(b), np.cos(a) * np.cos(b)]


def _target_pixels(X, Kn, target, vertical):
    """Target pixels (N, 2) of rectified-frame rays (N, 3); NaN where the target has none."""
    if target == "pinhole":
        p = X @ Kn.T
        out = np.full((len(X), 2), np.nan)
        front = p[:, 2] > 1e-12 * np.abs(p).max(axis=1)
        out[front] = p[front, :2] / p[front, 2:3]
        return out
    x, y, z = X.T
    if vertical:
        a, b = np.arctan2(x, z), np.arctan2(y, np.hypot(x, z))
    else:
        a, b = np.arctan2(x, np.hypot(y, z)), np.arctan2(y, z)
    return np.c_[Kn[0, 2] + Kn[0, 0] * a, Kn[1, 2] + Kn[1, 1] * b]


def model_maps(camera, Ri, Pi, size, *, target="pinhole", vertical=False):
    """``cv2.remap`` maps of a rectified view from a camera's own projection.

    Each rectified pixel ``(u, v)`` is a ray of the rectified frame (pinhole: ``K^-1 (u, v, 1)``
    with ``K = Pi[:, :3]``; longlat: module notes), rotated into the camera by ``Ri^T`` and
    projected with :meth:`Camera.rays_to_pixels`; rays outside the model's domain map to
    ``-10`` (``cv2.remap``'s constant border).

    Parameters
    ----------
    camera : Camera
    Ri : (3, 3) array_like
        Rotation from the camera frame to the rectified frame (``R1`` or ``R2``).
    Pi : (3, 4) or (3, 3) array_like
        The rectified camera's projection (only its 3x3 intrinsic part is used).
    size : (2,) tuple of int
        Rectified ``(width, height)``.
    target : {"pinhole", "longlat"}
    vertical : bool
        A vertical rig (longlat: its epipolar planes are columns).

    Returns
    -------
    map_x, map_y : (h, w) float32 ndarray
    """
    Ri = np.asarray(Ri, dtype=np.float64)
    Kn = np.asarray(Pi, dtype=np.float64)[:, :3]
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = _target_rays(u.ravel(), v.ravel(), Kn, target, vertical) @ Ri  # rows: Ri^T ray
    p, valid = camera.rays_to_pixels(rays, return_valid=True)
    p[~valid] = -10.0
    p = p.astype(np.float32).reshape(h, w, 2)
    return np.ascontiguousarray(p[..., 0]), np.ascontiguousarray(p[..., 1])


def _rectify_one(points, camera, Ri, Pi, target="pinhole", vertical=False):
    Ri = _check_matrix("R1/R2", Ri, (3, 3))
    Pi = np.asarray(Pi, dtype=np.float64)
    if Pi.shape not in ((3, 3), (3, 4)) or not np.all(np.isfinite(Pi)):
        raise InputError(f"P1/P2: expected a finite (3, 4) or (3, 3) matrix, got shape {Pi.shape}")
    out = np.full((len(points), 2), np.nan)
    if len(points) == 0:
        return out
    if camera.wide or target != "pinhole":  # the model's rays, rotated and projected by the target
        rays, valid = camera.unit_rays(points)
        out[valid] = _target_pixels(rays[valid] @ Ri.T, Pi[:, :3], target, vertical)
        return out
    src = points.reshape(-1, 1, 2)
    if camera.model == "fisheye":
        x = cv2.fisheye.undistortPoints(src, camera.K, camera.dist.reshape(4, 1), R=Ri, P=Pi,
                                        criteria=UNDISTORT_CRITERIA)
    else:
        x = cv2.undistortPoints(src, camera.K, camera.dist, R=Ri, P=Pi, criteria=UNDISTORT_CRITERIA)
    _, valid = camera.undistort(points)  # the round-trip and fold checks of the camera model
    x = x.reshape(-1, 2).astype(np.float64)
    out[valid] = x[valid]
    return out


def rectify_points(points_left, points_right, camera_left, camera_right, R1, R2, P1, P2, *, target="pinhole"):
    """Pixels of the original images in the rectified images.

    Parameters
    ----------
    points_left, points_right : (N, 2) array_like
        Pixels ``(u, v)`` of the original left and right images (N may differ between them).
    camera_left, camera_right : Camera
    R1, R2 : (3, 3) array_like
    P1, P2 : (3, 4) array_like
        From :func:`rectify_pair` (or :func:`stereo_ro.io.rectify`).
    target : {"pinhole", "longlat"}
        :attr:`Rectified.target`.

    Returns
    -------
    rectified_left, rectified_right : (N, 2) ndarray
        Rectified pixels; NaN where the camera model has no valid pre-image
        (:meth:`Camera.undistort`). ``cv2.undistortPoints(..., R, P)`` (fisheye:
        ``cv2.fisheye.undistortPoints``) iterated to 1e-10 px; wide models: their rays
        rotated by ``R`` and projected by ``P`` (NaN behind the rectified camera).

    Raises
    ------
    InputError
        Points not (N, 2) or not finite; not a Camera; malformed matrices.
    """
    pl = _check_points("points_left", points_left)
    pr = _check_points("points_right", points_right)
    _check_camera("camera_left", camera_left)
    _check_camera("camera_right", camera_right)
    if target not in TARGETS:
        raise InputError(f"target: expected one of {TARGETS}, got {target!r}")
    vertical = _vertical(P2)
    return (_rectify_one(pl, camera_left, R1, P1, target, vertical),
            _rectify_one(pr, camera_right, R2, P2, target, vertical))


def vertical_disparity(points_left, points_right, camera_left, camera_right, R1, R2, P1, P2, *, inliers=None,
                       target="pinhole"):
    """The rectification quality figure: ``|y_left - y_right|`` of matches after rectification.

    Parameters
    ----------
    points_left, points_right : (N, 2) array_like
        Matched pixels of the original images.
    camera_left, camera_right : Camera
    R1, R2, P1, P2 : array_like
        The rectification (:class:`Rectified`).
    inliers : (N,) array_like of bool or int, optional
        A mask or indices of the matches to use (e.g. ``RobustResult.inliers``); default all.
    target : {"pinhole", "longlat"}
        :attr:`Rectified.target`.

    Returns
    -------
    dict
        ``median_px``, ``p95_px`` (rectified pixels; NaN when ``n == 0``), ``max_px``, ``n``
        (matches used: inliers valid in both cameras) and ``axis`` (``"y"``; ``"x"`` for a
        vertical rig, whose epipolar lines OpenCV makes columns).

    Raises
    ------
    InputError
        Points of different counts or shapes; a bad inlier mask or index.
    """
    pl, pr = _check_pair(points_left, points_right)
    n = len(pl)
    if inliers is not None:
        idx = np.asarray(inliers)
        if idx.dtype == bool:
            if idx.shape != (n,):
                raise InputError(f"inliers: a mask of {idx.shape} for {n} matches")
        elif idx.size == 0 or np.issubdtype(idx.dtype, np.integer):
            idx = idx.astype(int).ravel()
            if idx.size and (idx.min() < -n or idx.max() >= n):
                raise InputError(f"inliers: indices out of range for {n} matches")
        else:
            raise InputError(f"inliers: expected a boolean mask or integer indices, got dtype {idx.dtype}")
        pl, pr = pl[idx], pr[idx]
    rl, rr = rectify_points(pl, pr, camera_left, camera_right, R1, R2, P1, P2, target=target)
    P2 = np.asarray(P2, dtype=np.float64)
    vertical_rig = P2.shape == (3, 4) and abs(P2[1, 3]) > abs(P2[0, 3])
    k = 0 if vertical_rig else 1
    d = np.abs(rl[:, k] - rr[:, k])
    d = d[np.isfinite(d)]
    if len(d) == 0:
        return {"median_px": float("nan"), "p95_px": float("nan"), "max_px": float("nan"), "n": 0,
                "axis": "x" if vertical_rig else "y"}
    return {"median_px": float(np.median(d)), "p95_px": float(np.percentile(d, 95)), "max_px": float(d.max()),
            "n": int(len(d)), "axis": "x" if vertical_rig else "y"}


# ---------------------------------------------------------------------------
# Preview


def guide_rows(height, lines=16):
    """Rows of the guide lines of :func:`preview`: ``lines`` rows ``height / lines`` apart.

    Parameters
    ----------
    height : int
        Image height in pixels.
    lines : int

    Returns
    -------
    (lines,) ndarray of int
        ``floor((k + 0.5) * height / lines)``, k = 0 .. lines - 1 (centred in each band).
    """
    return ((np.arange(int(lines)) + 0.5) * height / int(lines)).astype(int)


def to_bgr8(image):
    """A BGR uint8 copy of a grey, BGR or BGRA image of any depth (min-max scaled if not 8-bit)."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = cv2.normalize(img.astype(np.float64), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    if img.ndim == 2 or img.shape[2] == 1:
        return cv2.cvtColor(img.reshape(img.shape[:2]), cv2.COLOR_GRAY2BGR)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return img.copy()


def preview(rectified, lines=16, colour=DEFAULT_LINE_COLOUR, *, path=None, thickness=1):
    """Side-by-side BGR image of a rectified pair with horizontal guide lines.

    Parameters
    ----------
    rectified : Rectified
    lines : int
        Number of guide lines, ``H / lines`` pixels apart (:func:`guide_rows`); 0 for none.
    colour : (3,) tuple of int
        BGR colour of the lines.
    path : str or Path, optional
        Also write the preview as PNG (atomically: a temporary file, then ``os.replace``).
    thickness : int
        Line thickness in pixels (``cv2.line``).

    Returns
    -------
    (H, 2 W, 3) uint8 ndarray
        Left image in columns ``0 .. W - 1``, right in ``W .. 2 W - 1``; ``(W, H) = rectified.size``.
        Grey (and non-uint8) images are converted to BGR uint8.

    Raises
    ------
    InputError
        Not a Rectified; a bad line count or colour; a path not ending in ``.png`` or in a
        missing folder; a failed write.
    """
    if not isinstance(rectified, Rectified):
        raise InputError(f"rectified: expected a Rectified, got {type(rectified).__name__}")
    if not isinstance(lines, (int, np.integer)) or isinstance(lines, bool) or lines < 0:
        raise InputError(f"lines: expected a non-negative integer, got {lines!r}")
    try:
        colour = tuple(int(c) for c in colour)
    except (TypeError, ValueError):
        raise InputError(f"colour: expected a BGR triple, got {colour!r}") from None
    if len(colour) != 3 or min(colour) < 0 or max(colour) > 255:
        raise InputError(f"colour: expected three integers 0-255 (BGR), got {colour!r}")
    left, right = to_bgr8(rectified.left), to_bgr8(rectified.right)
    if left.shape != right.shape:
        raise InputError(f"rectified: the images differ in shape ({left.shape} and {right.shape})")
    h, w = left.shape[:2]
    out = np.concatenate([left, right], axis=1)
    if lines:
        for y in guide_rows(h, lines):
            cv2.line(out, (0, int(y)), (2 * w - 1, int(y)), colour, int(thickness), cv2.LINE_8)
    if path is not None:
        p = Path(path)
        if p.suffix.lower() != ".png":
            raise InputError(f"{p}: the file name must end in .png")
        with atomic_path(p, suffix=".png") as tmp:
            if not cv2.imwrite(str(tmp), out):
                raise InputError(f"{p}: cv2.imwrite could not write {tmp}")
    return out
