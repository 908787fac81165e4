"""Rendered test scenes: textured planes seen by cameras with known K, distortion and pose.

A small ray caster of the project's own (NumPy and OpenCV): every pixel centre is
undistorted with its :class:`~stereo_ro.camera.Camera` (``cv2.undistortPoints``), its
ray is intersected with a few textured rectangles (by default a box room with a free-
standing panel in it), and the nearest hit is shaded by sampling the rectangle's texture
with ``cv2.remap`` from a mipmap pyramid (trilinear: the level follows the pixel's
footprint on the texture, so far and oblique surfaces are low-pass filtered instead of
aliased). The depth of every pixel is exact, and :meth:`RenderedScene.correspondences`
gives exact correspondences for any pixels (3-D point by the same ray cast, projected
into the other view with ``cv2.projectPoints``, with an occlusion test).

Procedural textures (:func:`procedural_texture`) are deterministic in the seed: multi-
scale value noise, filled discs and ellipses, rectangles, polygons and lines (corners
for detectors), band-limited by a Gaussian of 1 texel.

Frames
------
World coordinates are the room's: x right, y down, z forward (OpenCV's camera axes for
a camera at the origin looking along +z). A view's pose ``(R, t)`` maps world to camera,
``X_cam = R @ X_world + t``; :meth:`RenderedScene.relative_pose` gives
``X_j = R_ji @ X_i + t_ji`` (the project's ``X_right = R @ X_left + t``). Lengths are in
metres. Depth maps hold ``z`` in the camera frame (OpenCV's depth), NaN where the pixel
sees nothing or lies outside the camera model's valid region.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from .camera import Camera
from .errors import InputError

__all__ = [
    "TexturedPlane",
    "RenderedView",
    "RenderedScene",
    "procedural_texture",
    "box_room",
    "default_cameras",
    "render_scene",
    "render_views",
    "look_at",
]

# Texels per metre of the default textures (8 mm texels: about one pixel at 4 m for f = 520 px).
TEXELS_PER_METRE = 128.0
MIP_LEVELS = 6


@dataclass(eq=False)
class TexturedPlane:
    """A textured rectangle ``origin + s * axis_u + t * axis_v``, ``0 <= s <= width``, ``0 <= t <= height``.

    Attributes
    ----------
    origin : (3,) ndarray
        A corner, world coordinates (m).
    axis_u, axis_v : (3,) ndarray
        Orthonormal edge directions; texture columns run along ``axis_u``, rows along ``axis_v``.
    width, height : float
        Extent along ``axis_u`` and ``axis_v`` (m).
    texture : (H, W) ndarray of float32
        Reflectance in [0, 1]; texel ``(col, row)`` covers ``s`` in ``[col, col + 1] * width / W``.
    tint : (3,) tuple of float
        BGR gains for colour renderings.
    """

    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    width: float
    height: float
    texture: np.ndarray
    tint: tuple = (1.0, 1.0, 1.0)
    _pyramid: list = field(default=None, repr=False)

    def __post_init__(self):
        self.origin = np.asarray(self.origin, dtype=np.float64)
        self.axis_u = np.asarray(self.axis_u, dtype=np.float64)
        self.axis_v = np.asarray(self.axis_v, dtype=np.float64)
        if abs(np.linalg.norm(self.axis_u) - 1) > 1e-9 or abs(np.linalg.norm(self.axis_v) - 1) > 1e-9 \
                or abs(self.axis_u @ self.axis_v) > 1e-9:
            raise InputError("TexturedPlane: axis_u and axis_v must be orthonormal")
        self.texture = np.ascontiguousarray(self.texture, dtype=np.float32)
        if self.texture.ndim != 2 or min(self.texture.shape) < 2:
            raise InputError(f"TexturedPlane: texture must be a 2-D array, got shape {self.texture.shape}")

    @property
    def normal(self):
        return np.cross(self.axis_u, self.axis_v)

    @property
    def texels_per_metre(self):
        """(along u, along v)."""
        h, w = self.texture.shape
        return w / self.width, h / self.height

    @property
    def pyramid(self):
        """Mipmap levels: the texture and its successive ``cv2.pyrDown`` halvings."""
        if self._pyramid is None:
            levels = [self.texture]
            while len(levels) < MIP_LEVELS and min(levels[-1].shape) >= 8:
                levels.append(cv2.pyrDown(levels[-1]))
            self._pyramid = levels
        return self._pyramid


@dataclass(eq=False)
class RenderedView:
    """One rendered image with its camera, pose and depth.

    Attributes
    ----------
    image : (h, w) uint8 ndarray, or (h, w, 3) for colour renderings (BGR)
    depth : (h, w) float64 ndarray
        ``z`` of the surface in the camera frame (m); NaN where nothing is seen.
    camera : Camera
    R, t : (3, 3), (3,) ndarray
        World to camera: ``X_cam = R @ X_world + t``.
    plane_index : (h, w) int ndarray
        Which plane each pixel sees; -1 for none.
    """

    image: np.ndarray
    depth: np.ndarray
    camera: Camera
    R: np.ndarray
    t: np.ndarray
    plane_index: np.ndarray

    @property
    def center(self):
        """Projection centre in world coordinates (m)."""
        return -self.R.T @ self.t


@dataclass(eq=False)
class RenderedScene:
    """Textured planes and the views rendered of them.

    Attributes
    ----------
    planes : list of TexturedPlane
    views : list of RenderedView
    seed : int or None
    info : dict
        ``time_s`` (rendering time in seconds).
    """

    planes: list
    views: list
    seed: int | None = None
    info: dict = field(default_factory=dict)

    @property
    def images(self):
        return [v.image for v in self.views]

    @property
    def cameras(self):
        return [v.camera for v in self.views]

    def relative_pose(self, i=0, j=1):
        """``R_ji, t_ji`` with ``X_j = R_ji @ X_i + t_ji`` (metres)."""
        a, b = self.views[i], self.views[j]
        R = b.R @ a.R.T
        return R, b.t - R @ a.t

    def cast(self, i, pixels):
        """The surface seen through pixels of view ``i``.

        Parameters
        ----------
        i : int
        pixels : (N, 2) array_like

        Returns
        -------
        points : (N, 3) ndarray
            World coordinates of the nearest hit (m); NaN for no hit or invalid pixels.
        depth : (N,) ndarray
            ``z`` in view ``i``'s camera frame (m).
        plane_index : (N,) ndarray of int
            -1 for no hit.
        """
        v = self.views[i]
        rays, valid = v.camera.unit_rays(pixels)  # past 90 degrees too for the wide models
        rng_, idx = _cast(self.planes, v.center, rays[valid] @ v.R)
        n = len(rays)
        points = np.full((n, 3), np.nan)
        depth = np.full(n, np.nan)
        index = np.full(n, -1)
        hit = np.isfinite(rng_)
        vi = np.flatnonzero(valid)[hit]
        points[vi] = v.center + rng_[hit, None] * (rays[vi] @ v.R)
        depth[vi] = rng_[hit] * rays[vi, 2]
        index[vi] = idx[hit]
        return points, depth, index

    def project(self, j, points):
        """Pixels of world points in view ``j`` and whether each is seen there.

        Parameters
        ----------
        j : int
        points : (N, 3) array_like
            World coordinates (m); NaN rows are not seen.

        Returns
        -------
        pixels : (N, 2) ndarray
            NaN where not seen.
        visible : (N,) ndarray of bool
            In front, inside the camera model's valid region and the image, and not
            occluded (the ray cast from view ``j`` hits the point within 1e-6 of its range).
        """
        v = self.views[j]
        P = np.asarray(points, dtype=np.float64)
        finite = np.all(np.isfinite(P), axis=1)
        X = np.where(finite[:, None], P, 0.0) @ v.R.T + v.t
        X[~finite] = [0.0, 0.0, -1.0]
        pix, valid = v.camera.rays_to_pixels(X, return_valid=True)
        valid &= finite
        valid[valid] &= v.camera.in_image(pix[valid])
        if valid.any():
            dist = np.linalg.norm(X[valid], axis=1)
            rng_, _ = _cast(self.planes, v.center, (X[valid] / dist[:, None]) @ v.R)
            valid[np.flatnonzero(valid)] = np.isfinite(rng_) & (np.abs(rng_ - dist) <= 1e-6 * dist)
        pix[~valid] = np.nan
        return pix, valid

    def correspondences(self, i=0, j=1, pixels=None, *, n=500, rng=None):
        """Exact correspondences between views ``i`` and ``j``.

        Parameters
        ----------
        i, j : int
        pixels : (N, 2) array_like, optional
            Pixels of view ``i``; by default ``n`` uniform random pixels of its image.
        n : int
        rng : int or numpy.random.Generator, optional
            Seeds the random pixels.

        Returns
        -------
        pixels_i, pixels_j : (M, 2) ndarray
            Only the pairs seen in both views (``M <= N``).
        points : (M, 3) ndarray
            World points (m).
        index : (M,) ndarray of int
            Rows of ``pixels`` they came from.
        """
        if pixels is None:
            rng = np.random.default_rng(rng)
            w, h = self.views[i].camera.size
            pixels = rng.uniform([0.0, 0.0], [w - 1.0, h - 1.0], size=(int(n), 2))
        pixels = np.asarray(pixels, dtype=np.float64)
        points, _, _ = self.cast(i, pixels)
        pj, visible = self.project(j, points)
        k = np.flatnonzero(visible)
        return pixels[k], pj[k], points[k], k


# ---------------------------------------------------------------------------
# Textures and scenes


def procedural_texture(shape, rng, *, blobs=None, lines=None, rects=None):
    """A feature-rich reflectance texture in [0.05, 0.95], deterministic in ``rng``.

    Parameters
    ----------
    shape : (2,) tuple of int
        ``(rows, cols)``.
    rng : int or numpy.random.Generator
    blobs, lines, rects : int, optional
        Counts of discs/ellipses, lines and rectangles/polygons (default: by area, about
        one of each per 40x40 texels).

    Returns
    -------
    (rows, cols) float32 ndarray
    """
    rng = np.random.default_rng(rng)
    h, w = int(shape[0]), int(shape[1])
    area = h * w
    blobs = int(area / 1600) if blobs is None else int(blobs)
    lines = int(area / 3200) if lines is None else int(lines)
    rects = int(area / 2400) if rects is None else int(rects)
    img = np.zeros((h, w), np.float32)
    # Multi-scale value noise: random grids upsampled smoothly, octaves 2x apart.
    cell = 256
    amp = 0.35
    while cell >= 4:
        grid = rng.standard_normal((h // cell + 2, w // cell + 2)).astype(np.float32)
        up = cv2.resize(grid, ((w // cell + 2) * cell, (h // cell + 2) * cell), interpolation=cv2.INTER_CUBIC)
        img += amp * up[:h, :w]
        cell //= 2
        amp *= 0.7
    img = 0.5 + 0.12 * img
    canvas = (np.clip(img, 0, 1) * 255).astype(np.uint8)

    def grey():
        return int(rng.integers(0, 256))

    def point():
        return int(rng.integers(0, w)), int(rng.integers(0, h))

    for _ in range(blobs):
        c = point()
        a = int(rng.integers(3, 40))
        b = int(max(2, a * rng.uniform(0.3, 1.0)))
        cv2.ellipse(canvas, c, (a, b), float(rng.uniform(0, 180)), 0, 360, grey(), -1, cv2.LINE_AA)
    for _ in range(rects):
        c = np.array(point())
        if rng.random() < 0.5:
            half = rng.integers(4, 30, size=2)
            cv2.rectangle(canvas, tuple(int(x) for x in c - half), tuple(int(x) for x in c + half), grey(), -1)
        else:
            k = int(rng.integers(3, 7))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            rad = rng.uniform(5, 35, k)
            pts = (c + np.c_[rad * np.cos(ang), rad * np.sin(ang)]).astype(np.int32)
            cv2.fillPoly(canvas, [pts], grey(), cv2.LINE_AA)
    for _ in range(lines):
        a = np.array(point())
        ang = rng.uniform(0, 2 * np.pi)
        b = a + rng.uniform(8, 60) * np.array([np.cos(ang), np.sin(ang)])
        width = int(rng.integers(1, 4))
        cv2.line(canvas, tuple(int(v) for v in a), tuple(int(v) for v in b), grey(), width, cv2.LINE_AA)
    tex = canvas.astype(np.float32) / 255.0
    tex = cv2.GaussianBlur(tex, (0, 0), 1.0)
    return 0.05 + 0.9 * tex


def box_room(seed=0, *, size=(8.0, 5.0, 10.0), center=(0.0, -0.5, 3.0), panel=True,
             texels_per_metre=TEXELS_PER_METRE):
    """A closed box room with procedurally textured walls, and a tilted free-standing panel.

    Parameters
    ----------
    seed : int
        Seeds every texture.
    size : (3,) tuple of float
        Room extent along x, y, z (m).
    center : (3,) tuple of float
        Room centre (m); the default puts the origin 2 m from the back wall, 2 m above
        the floor.
    panel : bool
        Add a 2 m x 1.5 m panel at about 3.5 m depth, turned 35 degrees, which occludes
        part of the far wall (depth discontinuities for the tests).
    texels_per_metre : float

    Returns
    -------
    list of TexturedPlane
    """
    rng = np.random.default_rng(seed)
    sx, sy, sz = size
    c = np.asarray(center, dtype=np.float64)
    lo = c - np.array(size) / 2
    hi = c + np.array(size) / 2
    ex, ey, ez = np.eye(3)
    walls = [  # origin, axis_u, axis_v, width, height
        (np.array([lo[0], lo[1], hi[2]]), ex, ey, sx, sy),  # far wall (z = hi)
        (np.array([hi[0], lo[1], lo[2]]), -ex, ey, sx, sy),  # back wall (z = lo)
        (np.array([lo[0], lo[1], lo[2]]), ez, ey, sz, sy),  # left wall (x = lo)
        (np.array([hi[0], lo[1], hi[2]]), -ez, ey, sz, sy),  # right wall (x = hi)
        (np.array([lo[0], hi[1], hi[2]]), ex, -ez, sx, sz),  # floor (y = hi)
        (np.array([lo[0], lo[1], lo[2]]), ex, ez, sx, sz),  # ceiling (y = lo)
    ]
    tints = [(1.0, 0.9, 0.8), (0.8, 0.9, 1.0), (0.9, 1.0, 0.9), (1.0, 1.0, 0.8), (0.85, 0.85, 0.85), (1.0, 0.95, 1.0)]
    planes = []
    for (o, u, v, w, h), tint in zip(walls, tints):
        shape = (int(round(h * texels_per_metre)), int(round(w * texels_per_metre)))
        planes.append(TexturedPlane(o, u, v, w, h, procedural_texture(shape, rng), tint))
    if panel:
        a = np.deg2rad(35.0)
        u = np.array([np.cos(a), 0.0, -np.sin(a)])
        o = np.array([-1.6, -1.0, 3.8])
        w, h = 2.0, 1.5
        shape = (int(round(h * texels_per_metre)), int(round(w * texels_per_metre)))
        planes.append(TexturedPlane(o, u, ey, w, h, procedural_texture(shape, rng), (0.9, 0.8, 1.0)))
    return planes


def look_at(center, target, up=(0.0, -1.0, 0.0)):
    """World-to-camera ``(R, t)`` of a camera at ``center`` looking at ``target`` (y down in the image).

    Parameters
    ----------
    center, target : (3,) array_like
        World coordinates.
    up : (3,) array_like
        World direction that appears up in the image (default -y, the room's ceiling).

    Returns
    -------
    R : (3, 3) ndarray
    t : (3,) ndarray
        ``X_cam = R @ X_world + t``.
    """
    c = np.asarray(center, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ c


def default_cameras():
    """Two different cameras and their poses: the default rig of :func:`render_scene`.

    Left: 640x480, f = 520 px, ``k1 = -0.12, k2 = 0.03`` (5 coefficients). Right: 800x600,
    fx = 610 px, rational model (8 coefficients), at 0.4 m to the right and 0.05 m
    forward, turned 4 degrees towards the left camera's axis. Depths 2-8 m.

    Returns
    -------
    cameras : list of Camera
    poses : list of (R, t)
        World to camera.
    """
    left = Camera(np.array([[520.0, 0, 319.5], [0, 520.0, 239.5], [0, 0, 1]]),
                  [-0.12, 0.03, 0.0005, -0.0003, 0.0], (640, 480))
    right = Camera(np.array([[610.0, 0, 402.0], [0, 608.0, 296.0], [0, 0, 1]]),
                   [0.08, -0.05, -0.0004, 0.0006, 0.01, 0.25, -0.08, 0.02], (800, 600))
    pose_l = look_at([0.0, 0.0, 0.0], [0.0, 0.1, 5.0])
    pose_r = look_at([0.4, 0.02, 0.05], [0.05, 0.12, 5.0])
    return [left, right], [pose_l, pose_r]


def rig_poses(left_poses, R_right_from_left, t_right_from_left):
    """World-to-camera poses of a rigid rig placed at each left pose: ``[L0, R0, L1, R1, ...]``.

    Parameters
    ----------
    left_poses : list of (R, t)
        World to left camera, ``X_left = R @ X_world + t``.
    R_right_from_left, t_right_from_left : (3, 3), (3,) array_like
        The rig: ``X_right = R @ X_left + t`` (m).

    Returns
    -------
    list of (R, t)
        Left and right pose of each placement, interleaved (views ``2k`` and ``2k + 1``).
    """
    Rr = np.asarray(R_right_from_left, dtype=np.float64)
    tr = np.asarray(t_right_from_left, dtype=np.float64).reshape(3)
    out = []
    for R, t in left_poses:
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64).reshape(3)
        out += [(R, t), (Rr @ R, Rr @ t + tr)]
    return out


def _dot(v, dT):
    """``v @ dT`` for a 3-vector and (3, N) rows, without BLAS (whose threads stall on a
    busy machine: measured 40x slower for these thin products)."""
    return v[0] * dT[0] + v[1] * dT[1] + v[2] * dT[2]


def _cast(planes, center, directions, coordinates=False, rows=False):
    """Nearest hit along unit world directions (N, 3) (or (3, N) with ``rows``) from ``center``.

    Returns the range (inf: no hit) and the plane index (-1), and with ``coordinates``
    also the plane coordinates ``s, t`` (m) of the hit.
    """
    dT = np.asarray(directions, dtype=np.float64)
    dT = dT if rows else np.ascontiguousarray(dT.T)
    n = dT.shape[1]
    best = np.full(n, np.inf)
    index = np.full(n, -1)
    if coordinates:
        s_best = np.zeros(n)
        t_best = np.zeros(n)
    for k, p in enumerate(planes):
        lam, s, t = _intersect(p, center, dT)
        hit = lam > 1e-9
        hit &= lam < best
        hit &= s >= 0
        hit &= s <= p.width
        hit &= t >= 0
        hit &= t <= p.height
        best[hit] = lam[hit]
        index[hit] = k
        if coordinates:
            s_best[hit] = s[hit]
            t_best[hit] = t[hit]
    if coordinates:
        return best, index, s_best, t_best
    return best, index


def _intersect(plane, center, dT):
    """Range along each direction (3, N) to the plane's infinite extension, and the plane coordinates there."""
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = float((plane.origin - center) @ plane.normal) / _dot(plane.normal, dT)
    lam[~np.isfinite(lam)] = -np.inf
    rel = center - plane.origin
    with np.errstate(invalid="ignore"):  # 0 * -inf for directions parallel to the plane: NaN, no hit
        s = _dot(plane.axis_u, dT)
        s *= lam
        s += rel @ plane.axis_u
        t = _dot(plane.axis_v, dT)
        t *= lam
        t += rel @ plane.axis_v
    return lam, s, t


def _as_map(values, width=1024):
    """A float32 remap map (rows, width) holding ``values`` (M,) row by row, zero padded
    (``cv2.remap`` takes maps narrower than 32767)."""
    rows = -(-len(values) // width)
    out = np.zeros(rows * width, np.float32)
    out[: len(values)] = values
    return out.reshape(rows, width)


def _sample(plane, s, t, footprint):
    """Trilinear mipmap samples (M,) of a plane's texture at plane coordinates ``s, t`` (M,) in metres.

    ``footprint`` (M,) is the pixel's extent on the texture in texels: level ``log2``
    of it, blended linearly between the two nearest levels of the pyramid.
    """
    tu, tv = plane.texels_per_metre
    levels = plane.pyramid
    level = np.clip(np.log2(np.maximum(footprint, 1.0)), 0, len(levels) - 1)
    lo = np.floor(level).astype(int)
    frac = level - lo
    out = np.zeros(len(s))
    for k in range(int(lo.min()), min(int(lo.max()) + 2, len(levels))):
        weight = np.where(lo == k, 1.0 - frac, 0.0) + np.where(lo + 1 == k, frac, 0.0)
        use = weight > 0
        if not use.any():
            continue
        scale = 2.0 ** k
        # Level-0 texel i covers [i, i + 1] texels of the plane (centre i + 0.5). cv2.pyrDown
        # centres level-k texel j on level-0 texel 2^k j, so level-k index = level-0 index / 2^k
        # (not the (x + 0.5) / 2^k - 0.5 of cv2.resize, which would shift the texture by
        # (2^k - 1) / 2 texels between levels and break the geometry between views).
        mx = _as_map((s[use] * tu - 0.5) / scale)
        my = _as_map((t[use] * tv - 0.5) / scale)
        val = cv2.remap(levels[k], mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        out[use] += weight[use] * val.ravel()[: int(use.sum())]
    return out


_GRID_CACHE = {}


def _grid_rays(camera):
    """Unit rays (h*w, 3) of every pixel centre and their validity, cached per camera model."""
    key = (camera.model, camera.K.tobytes(), camera.dist.tobytes(), camera.size)
    if key not in _GRID_CACHE:
        w, h = camera.size
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pix = np.stack([uu.ravel(), vv.ravel()], axis=1)
        rays, valid = camera.unit_rays(pix)  # to 1e-10 px: depth maps agree with cast()
        rays[~valid] = [0.0, 0.0, 1.0]
        if len(_GRID_CACHE) >= 8:
            _GRID_CACHE.pop(next(iter(_GRID_CACHE)))
        _GRID_CACHE[key] = (rays, valid)
    return _GRID_CACHE[key]


def _render_view(planes, camera, R, t, *, colour, noise_sigma, rng):
    w, h = camera.size
    rays, valid = _grid_rays(camera)
    center = -R.T @ t
    raysT = rays.T
    dT = np.stack([_dot(R[:, i], raysT) for i in range(3)])  # world directions R^T ray, (3, N)
    rng_hit, index, s, tt = _cast(planes, center, dT, coordinates=True, rows=True)
    index[~valid] = -1
    rng_hit[~valid] = np.inf
    n = dT.shape[1]
    value = np.zeros(n)
    tint = np.zeros((n, 3)) if colour else None
    for k, p in enumerate(planes):
        m = np.flatnonzero(index == k)
        if len(m) == 0:
            continue
        # A pixel's footprint on the plane, in texels, along its most stretched direction:
        # range / (f cos(incidence)) metres (f: the mean focal length, ignoring the
        # distortion's change of scale, which moves the mip level by a fraction).
        cos_i = np.abs(_dot(p.normal, dT[:, m]))
        foot = rng_hit[m] / (camera.focal * np.maximum(cos_i, 1e-3)) * max(p.texels_per_metre)
        value[m] = _sample(p, s[m], tt[m], foot)
        if colour:
            tint[m] = p.tint
    img = (value[:, None] * tint if colour else value) * 255.0
    if noise_sigma > 0:
        img += rng.normal(0.0, noise_sigma, img.shape)
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8).reshape((h, w, 3) if colour else (h, w))
    depth = np.where(np.isfinite(rng_hit), rng_hit * raysT[2], np.nan).reshape(h, w)
    return RenderedView(img, depth, camera, np.asarray(R, float), np.asarray(t, float), index.reshape(h, w))


def render_views(planes, cameras, poses, *, colour=False, noise_sigma=1.0, seed=0):
    """Render textured planes from cameras at given poses.

    Parameters
    ----------
    planes : list of TexturedPlane
    cameras : list of Camera
    poses : list of (R, t)
        World to camera, ``X_cam = R @ X_world + t`` (m).
    colour : bool
        BGR images (the planes' tints) instead of grey.
    noise_sigma : float
        Gaussian image noise, grey levels (0-255).
    seed : int
        Seeds the noise.

    Returns
    -------
    RenderedScene
    """
    if len(cameras) != len(poses) or len(cameras) < 1:
        raise InputError(f"cameras and poses: need equal, non-zero counts, got {len(cameras)} and {len(poses)}")
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    views = []
    for cam, (R, t) in zip(cameras, poses):
        if not isinstance(cam, Camera):
            raise InputError(f"cameras: expected stereo_ro.camera.Camera, got {type(cam).__name__}")
        R = np.asarray(R, dtype=np.float64)
        if R.shape != (3, 3) or np.abs(R @ R.T - np.eye(3)).max() > 1e-9 or np.linalg.det(R) <= 0:
            raise InputError("poses: R must be a 3x3 rotation matrix")
        views.append(_render_view(planes, cam, R, np.asarray(t, dtype=np.float64).reshape(3),
                                  colour=colour, noise_sigma=float(noise_sigma), rng=rng))
    return RenderedScene(list(planes), views, seed, {"time_s": time.perf_counter() - t0})


def render_scene(seed=0, cameras=None, poses=None, *, colour=False, noise_sigma=1.0, panel=True):
    """A box room (:func:`box_room`) rendered from the default rig or given cameras.

    Parameters
    ----------
    seed : int
        Seeds the textures and the image noise.
    cameras : list of Camera, optional
        Default: :func:`default_cameras` (two different cameras).
    poses : list of (R, t), optional
        World to camera; default the rig of :func:`default_cameras`.
    colour : bool
    noise_sigma : float
        Image noise, grey levels.
    panel : bool
        The free-standing panel of :func:`box_room`.

    Returns
    -------
    RenderedScene

    Examples
    --------
    >>> scene = render_scene(seed=1)
    >>> [v.image.shape for v in scene.views]
    [(480, 640), (600, 800)]
    >>> pl, pr, X, _ = scene.correspondences(0, 1, n=200, rng=0)
    >>> R, t = scene.relative_pose(0, 1)
    >>> bool(np.abs(scene.views[1].camera.rays_to_pixels((X @ scene.views[0].R.T + scene.views[0].t) @ R.T + t)
    ...             - pr).max() < 1e-6)
    True
    """
    if (cameras is None) != (poses is None):
        raise InputError("cameras and poses: give both or neither")
    if cameras is None:
        cameras, poses = default_cameras()
    planes = box_room(seed, panel=panel)
    return render_views(planes, cameras, poses, colour=colour, noise_sigma=noise_sigma, seed=seed)
