"""Seeded synthetic two-view scenes with ground truth, for tests, benchmarks and the demo.

Pure NumPy (no OpenCV), pinhole cameras without distortion. Every scene kind of
the benchmark protocol is here, so tests and benchmarks build scenes the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import geometry

__all__ = ["Scene", "make_scene", "SCENE_KINDS", "pinhole_rays", "project"]

SCENE_KINDS = ("general", "sideways", "forward", "near_planar", "narrow_field", "unequal_cameras", "object_orbit")


@dataclass
class Scene:
    """A synthetic two-view scene.

    Attributes
    ----------
    kind : str
    R_right_from_left : (3, 3) ndarray
    t_right_from_left : (3,) ndarray
        Unit length: the baseline is the unit of length.
    K_left, K_right : (3, 3) ndarray
    size_left, size_right : tuple of int
        ``(width, height)`` in pixels.
    points_left : (N, 3) ndarray
        Scene points in left-camera coordinates.
    pixels_left_true, pixels_right_true : (N, 2) ndarray
    pixels_left, pixels_right : (N, 2) ndarray
        With Gaussian noise of ``sigma_px`` in each coordinate (each point's own where
        ``point_sigma_px`` is given).
    sigma_px : float
        The noise's RMS over the points, pixels.
    rays_left, rays_right : (N, 3) ndarray
        Unit rays of the noisy pixels.
    ray_jacobian_left, ray_jacobian_right : (N, 3, 2) ndarray
        Derivative of each unit ray with respect to its pixel coordinates (1/px).
    point_sigma_px : (N,) ndarray
        Each point's noise, pixels (the same in both images and both coordinates).
    """

    kind: str
    R_right_from_left: np.ndarray
    t_right_from_left: np.ndarray
    K_left: np.ndarray
    K_right: np.ndarray
    size_left: tuple
    size_right: tuple
    points_left: np.ndarray
    pixels_left_true: np.ndarray
    pixels_right_true: np.ndarray
    pixels_left: np.ndarray
    pixels_right: np.ndarray
    sigma_px: float
    rays_left: np.ndarray
    rays_right: np.ndarray
    ray_jacobian_left: np.ndarray
    ray_jacobian_right: np.ndarray
    point_sigma_px: np.ndarray = None

    @property
    def focal_left(self):
        return float(self.K_left[0, 0])

    @property
    def focal_right(self):
        return float(self.K_right[0, 0])


def _K(f, size):
    w, h = size
    return np.array([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])


def pinhole_rays(K, pixels):
    """Unit rays and their pixel Jacobians for a pinhole camera without distortion.

    Parameters
    ----------
    K : (3, 3) array_like
    pixels : (N, 2) array_like

    Returns
    -------
    rays : (N, 3) ndarray
    jacobian : (N, 3, 2) ndarray
        ``d ray / d (u, v)``: ``(I - r r^T) / |x| @ K^-1[:, :2]`` with ``x = K^-1 (u, v, 1)``.
    """
    Kinv = np.linalg.inv(np.asarray(K, float))
    pix = np.asarray(pixels, float)
    x = np.c_[pix, np.ones(len(pix))] @ Kinv.T
    norm = np.linalg.norm(x, axis=1)
    rays = x / norm[:, None]
    # (I - r r^T) K^-1[:, :2] / |x|, without forming the N projectors.
    Kp = Kinv[:, :2]
    jac = (Kp[None] - rays[:, :, None] * (rays @ Kp)[:, None, :]) / norm[:, None, None]
    return rays, jac


def project(K, points):
    """Pixels (N, 2) of points (N, 3) in the camera's frame."""
    x = np.asarray(points, float) @ np.asarray(K, float).T
    return x[:, :2] / x[:, 2:3]


def _look_at(center, target, up_jitter, rng):
    """Rotation R_cam_from_left of a camera at ``center`` looking at ``target`` (left frame)."""
    z = target - center
    z /= np.linalg.norm(z)
    up = np.array([0.0, 1.0, 0.0]) + up_jitter * rng.standard_normal(3)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])  # rows: camera axes in left coordinates


def _object_orbit(n, rng):
    """A small object at a distance, seen by a camera that orbits it by 7-8 deg and turns to keep it centred.

    f = 3300 px at 640x480 (a field of view of 11 deg); the object a blob (a sphere of
    radius ``a`` with +-15 % of relief) spanning 60-90 % of the image height, its points on
    the part of the surface both cameras see. Units: the baseline is 1, so the object is at
    ``1 / (2 sin(theta / 2))`` (about 7.5) baselines. Returns ``R, t, points_left, K, size``.
    """
    size = (640, 480)
    f = 3300.0
    K = _K(f, size)
    theta = np.deg2rad(rng.uniform(7.0, 8.0))
    distance = 1.0 / (2.0 * np.sin(theta / 2.0))
    # The object near the optical axis of the left camera (the photographer centres it).
    centre = np.array([0.0, 0.0, distance]) + distance * np.r_[rng.normal(0.0, 0.01, 2), 0.0]
    # Orbit about an axis through the object, near the vertical (a turntable, a walk round).
    axis = np.array([0.0, 1.0, 0.0]) + 0.15 * rng.standard_normal(3)
    axis -= (axis @ centre) / (centre @ centre) * centre  # perpendicular to the line of sight
    axis /= np.linalg.norm(axis)
    turn = geometry.exp_so3(theta * axis * rng.choice([-1.0, 1.0]))
    center_right = centre + turn @ (-centre)  # the left centre (the origin) turned about the object
    target = centre + distance * np.r_[rng.normal(0.0, 0.01, 2), 0.0]
    R = _look_at(center_right, target, 0.02, rng)
    t = -R @ center_right
    scale = 1.0 / np.linalg.norm(t)
    t, centre, center_right = t * scale, centre * scale, center_right * scale
    radius = rng.uniform(0.3, 0.45) * size[1] / f * np.linalg.norm(centre)
    points = np.empty((0, 3))
    while len(points) < n:
        m = 8 * n
        normal = rng.standard_normal((m, 3))
        normal /= np.linalg.norm(normal, axis=1)[:, None]
        X = centre + radius * (1.0 + 0.15 * rng.uniform(-1, 1, m))[:, None] * normal
        # Seen by both: the surface faces both centres.
        facing = (np.einsum("ij,ij->i", normal, -X) > 0.2 * np.linalg.norm(X, axis=1)) & (
            np.einsum("ij,ij->i", normal, center_right - X) > 0.2 * np.linalg.norm(center_right - X, axis=1))
        X = X[facing]
        inside = np.all((project(K, X) >= 0) & (project(K, X) < size), axis=1)
        Xr = X @ R.T + t
        inside &= (Xr[:, 2] > 0) & np.all((project(K, Xr) >= 0) & (project(K, Xr) < size), axis=1)
        points = np.vstack([points, X[inside]])
    return R, t, points[:n], K, size


def make_scene(kind="general", n=200, sigma_px=1.0, rng=None):
    """Build a seeded synthetic scene.

    Parameters
    ----------
    kind : {"general", "sideways", "forward", "near_planar", "narrow_field", "unequal_cameras"}
        ``general``: baseline in a random direction, cameras verging on the scene, depth
        3-8 baselines, fx = 800 px. ``sideways``: a stereo rig, baseline along x,
        rotation of a few degrees. ``forward``: motion along the optical axis (epipole
        in the image). ``near_planar``: points within 1 % of a tilted plane.
        ``narrow_field``: fx = 4000 px (a field of view of about 18 degrees), depth
        8-12 baselines. ``unequal_cameras``: different K and image size per view.
        ``object_orbit``: a small object at about 7.5 baselines in a narrow field (f = 3300
        px at 640x480), the camera orbiting it by 7-8 deg and turning to keep it centred
        (the rotation/translation confusion of narrow fields: :func:`_object_orbit`).
    n : int
        Number of points, all visible in both images.
    sigma_px : float or (n,) array_like
        Standard deviation of the pixel noise in each coordinate, pixels: one for every
        point, or each point's own (real matches mix keypoints of fine and coarse scales).
    rng : int or numpy.random.Generator, optional

    Returns
    -------
    Scene
    """
    if kind not in SCENE_KINDS:
        raise ValueError(f"unknown scene kind {kind!r}; expected one of {SCENE_KINDS}")
    rng = np.random.default_rng(rng)
    if kind == "object_orbit":
        R, t, points, K_l, size_l = _object_orbit(n, rng)
        return _observe(kind, R, t, K_l, K_l, size_l, size_l, points, sigma_px, rng)
    size_l = size_r = (1280, 960)
    f_l = f_r = 800.0
    depth = (3.0, 8.0)
    if kind == "narrow_field":
        f_l = f_r = 4000.0
        depth = (8.0, 12.0)
    if kind == "unequal_cameras":
        size_r = (640, 480)
        f_r = 520.0
    K_l, K_r = _K(f_l, size_l), _K(f_r, size_r)
    mid = np.mean(depth)

    if kind == "sideways":
        center = np.array([1.0, 0.0, 0.0]) + 0.05 * rng.standard_normal(3)
        omega = np.deg2rad(3.0) * rng.standard_normal(3)
        R = geometry.exp_so3(omega)
    elif kind == "forward":
        center = np.array([0.0, 0.0, 1.0]) + 0.05 * rng.standard_normal(3)
        R = geometry.exp_so3(np.deg2rad(1.0) * rng.standard_normal(3))
    else:
        direction = rng.standard_normal(3)
        direction[2] *= 0.5
        center = direction / np.linalg.norm(direction)
        target = np.array([0.0, 0.0, mid]) + 0.3 * rng.standard_normal(3)
        R = _look_at(center, target, 0.2, rng)
    center = center / np.linalg.norm(center)
    t = -R @ center  # X_right = R (X_left - center)

    plane_normal = geometry.exp_so3(np.deg2rad(20.0) * rng.standard_normal(3)) @ np.array([0, 0, 1.0])
    points = np.empty((0, 3))
    while len(points) < n:
        m = 4 * n
        pix = rng.uniform([0, 0], size_l, size=(m, 2))
        rays, _ = pinhole_rays(K_l, pix)
        if kind == "near_planar":
            # Intersect with the plane n . X = n . (0, 0, mid), then add 1 % relief.
            lam = (plane_normal @ np.array([0, 0, mid])) / (rays @ plane_normal)
            lam = lam * (1.0 + 0.01 * rng.uniform(-1, 1, m))
        else:
            z = rng.uniform(*depth, m)
            lam = z / rays[:, 2]
        X = rays * lam[:, None]
        Xr = X @ R.T + t
        ok = (lam > 0) & (Xr[:, 2] > 0.1)
        pr = project(K_r, Xr[ok]) if ok.any() else np.empty((0, 2))
        inside = np.zeros(m, bool)
        inside[np.flatnonzero(ok)] = np.all((pr >= 0) & (pr < np.array(size_r)), axis=1)
        points = np.vstack([points, X[inside]])
    points = points[:n]
    return _observe(kind, R, t, K_l, K_r, size_l, size_r, points, sigma_px, rng)


def _observe(kind, R, t, K_l, K_r, size_l, size_r, points, sigma_px, rng):
    """The :class:`Scene` of ``points`` (left coordinates) seen by both cameras with pixel noise."""
    pl_true = project(K_l, points)
    pr_true = project(K_r, points @ R.T + t)
    sigma = np.asarray(sigma_px, dtype=np.float64)
    if sigma.ndim == 0:
        point_sigma = np.full(len(points), float(sigma))
        rms = float(sigma)
    elif sigma.shape == (len(points),) and np.all(np.isfinite(sigma)) and np.all(sigma >= 0):
        point_sigma = sigma.copy()
        rms = float(np.sqrt(np.mean(sigma * sigma)))
    else:
        raise ValueError(f"sigma_px: expected a scalar or {len(points)} non-negative values, got shape {sigma.shape}")
    pl = pl_true + sigma[..., None] * rng.standard_normal(pl_true.shape)
    pr = pr_true + sigma[..., None] * rng.standard_normal(pr_true.shape)
    rl, jl = pinhole_rays(K_l, pl)
    rr, jr = pinhole_rays(K_r, pr)
    return Scene(kind, R, t, K_l, K_r, size_l, size_r, points, pl_true, pr_true, pl, pr,
                 rms, rl, rr, jl, jr, point_sigma)
