"""Two-view geometry shared by the solver, the front end and the benchmarks.

Conventions
-----------
A relative pose is ``R_right_from_left, t_right_from_left`` with
``X_right = R @ X_left + t`` (the convention of ``cv2.stereoCalibrate`` and
``cv2.recoverPose``). Horn's baseline ``b`` runs from the left projection centre to
the right one, expressed in right-camera coordinates, so ``b = -t / |t|``.
Horn's ``(q, d)`` parametrisation (eq. 8-10: ``d = b q``, ``b = d q*``) is
converted to and from ``(R, t)`` only by :func:`pose_from_horn` and
:func:`horn_from_pose`.
"""

from __future__ import annotations

import numpy as np

from . import quaternion as quat

__all__ = [
    "pose_from_horn",
    "horn_from_pose",
    "cross",
    "skew",
    "essential_matrix",
    "rotation_angle",
    "direction_angle",
    "exp_so3",
    "triangulate_midpoint",
    "cheirality_counts",
    "inverse_depths",
    "behind_beyond_noise",
    "baseline_from_known_distance",
    "homography_from_rays",
    "robust_homography_from_rays",
    "decompose_homography",
    "tangent_basis",
]


def pose_from_horn(q, d):
    """Horn's ``(q, d)`` to ``(R_right_from_left, t_right_from_left)`` with unit ``t``.

    Parameters
    ----------
    q : (..., 4) array_like
        Unit quaternion of the rotation, left ray to right frame (``l' = q l q*``, eq. 2).
    d : (..., 4) array_like
        Unit quaternion ``d = b q`` orthogonal to ``q`` (eq. 9).

    Returns
    -------
    R : (..., 3, 3) ndarray
    t : (..., 3) ndarray
        ``t = -b`` with ``b`` the vector part of ``d q*`` (eq. 10).
    """
    q = np.asarray(q, dtype=np.float64)
    b = quat.multiply(d, quat.conjugate(q))[..., 1:]
    return quat.to_matrix(q), -b


def horn_from_pose(R, t):
    """``(R_right_from_left, t_right_from_left)`` to Horn's ``(q, d)`` (``w >= 0``).

    ``t`` is normalised: Horn's baseline is a unit vector.

    Returns
    -------
    q, d : (..., 4) ndarray
    """
    q = quat.from_matrix(R)
    t = np.asarray(t, dtype=np.float64)
    b = -t / np.linalg.norm(t, axis=-1, keepdims=True)
    return q, quat.multiply(quat.pure(b), q)


def cross(a, b):
    """Cross product of vectors on the last axis (..., 3); a faster ``np.cross`` for small arrays."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def skew(v):
    """Cross-product matrix ``[v]x`` with ``skew(v) @ u == cross(v, u)``; ``v`` is (..., 3)."""
    v = np.asarray(v, dtype=np.float64)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], axis=-2
    )


def essential_matrix(R, t):
    """``E = [t]x R``, so that ``x_right^T E x_left = 0`` (OpenCV's convention)."""
    return skew(t) @ np.asarray(R, dtype=np.float64)


def rotation_angle(R_a, R_b):
    """Angle in radians of the rotation ``R_a @ R_b^T`` (..., 3, 3)."""
    R = np.asarray(R_a) @ np.swapaxes(np.asarray(R_b), -1, -2)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    # arccos is ill-conditioned near 0; use the skew part for the sine.
    s = 0.5 * np.linalg.norm(
        np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1),
        axis=-1,
    )
    return np.arctan2(s, c)


def direction_angle(a, b):
    """Angle in radians between vectors ``a`` and ``b`` (..., 3), in ``[0, pi]``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return np.arctan2(np.linalg.norm(cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def exp_so3(omega):
    """Rotation matrix of the rotation vector ``omega`` (..., 3), radians."""
    omega = np.asarray(omega, dtype=np.float64)
    if omega.shape == (3,):
        # Rodrigues' formula; a single vector is the refinement's hot path.
        theta2 = float(omega @ omega)
        if theta2 < 1e-16:
            a, b = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
        else:
            theta = np.sqrt(theta2)
            a, b = np.sin(theta) / theta, (1.0 - np.cos(theta)) / theta2
        K = skew(omega)
        return np.eye(3) + a * K + b * (K @ K)
    return quat.to_matrix(quat.from_rotation_vector(omega))


def log_so3(R):
    """Rotation vector ``omega`` (3,), radians, of the rotation matrix ``R``: ``exp_so3(omega) = R``.

    Through the unit quaternion (``omega = 2 atan2(|v|, w) v / |v|``), accurate to rounding
    near the identity, where the trace formula's arccos is not.
    """
    q = quat.canonical(quat.from_matrix(np.asarray(R, dtype=np.float64)))
    v = q[1:]
    s = float(np.linalg.norm(v))
    return 2.0 * v if s == 0.0 else (2.0 * np.arctan2(s, q[0]) / s) * v


def tangent_basis(v):
    """Two unit vectors (3, 2) spanning the plane orthogonal to the unit vector ``v`` (3,).

    A right-handed frame ``(e1, e2, v)``; ``e1`` is orthogonal to the coordinate axis
    least aligned with ``v``, so the basis is continuous in ``v`` away from ties.
    """
    x, y, z = (float(c) for c in v)
    ax, ay, az = abs(x), abs(y), abs(z)
    if ax <= ay and ax <= az:  # e1 = v x e_x
        e1 = (0.0, z, -y)
    elif ay <= az:  # v x e_y
        e1 = (-z, 0.0, x)
    else:  # v x e_z
        e1 = (y, -x, 0.0)
    s = 1.0 / np.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
    e1 = (e1[0] * s, e1[1] * s, e1[2] * s)
    e2 = (y * e1[2] - z * e1[1], z * e1[0] - x * e1[2], x * e1[1] - y * e1[0])
    return np.array([[e1[0], e2[0]], [e1[1], e2[1]], [e1[2], e2[2]]])


def triangulate_midpoint(rays_left, rays_right, R, t):
    """Midpoint triangulation and per-ray depths along each ray.

    Solves ``lambda_r r = lambda_l R l + t`` in the least-squares sense.

    Parameters
    ----------
    rays_left, rays_right : (N, 3) array_like
        Unit rays in each camera's frame.
    R, t : (3, 3), (3,) array_like
        ``X_right = R @ X_left + t``.

    Returns
    -------
    points_left : (N, 3) ndarray
        Midpoints of the closest approach, in left-camera coordinates (units of ``|t|``).
    depth_left, depth_right : (N,) ndarray
        Distances along the left and right rays; negative means behind that camera.
        Rays parallel to each other (no parallax) get ``inf`` with the sign of the
        far-field cheirality, ``+inf`` when consistent with a point in front.
    """
    l_rot = np.asarray(rays_left, dtype=np.float64) @ np.asarray(R, dtype=np.float64).T
    r = np.asarray(rays_right, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    # Normal equations of [l', -r] [lam_l, lam_r]^T = -t, solved in closed form per ray.
    ll = np.sum(l_rot * l_rot, -1)
    rr = np.sum(r * r, -1)
    lr = np.sum(l_rot * r, -1)
    lt = np.sum(l_rot * t, -1)
    rt = np.sum(r * t, -1)
    det = ll * rr - lr * lr
    with np.errstate(divide="ignore", invalid="ignore"):
        lam_l = (-lt * rr + rt * lr) / det
        lam_r = (ll * rt - lr * lt) / det
    parallel = det <= 1e-14 * ll * rr
    if np.any(parallel):
        # A point at infinity is in front of both cameras when the rays agree in direction.
        sign = np.where(lr[parallel] > 0, np.inf, -np.inf)
        lam_l[parallel] = sign
        lam_r[parallel] = sign
    x_right_left = lam_l[:, None] * l_rot + t  # the left ray's point, in right coordinates
    x_right_right = lam_r[:, None] * r
    with np.errstate(invalid="ignore"):
        mid_right = 0.5 * (x_right_left + x_right_right)
        points_left = (mid_right - t) @ np.asarray(R, dtype=np.float64)
    return points_left, lam_l, lam_r


def cheirality_counts(rays_left, rays_right, R, t):
    """Rays in front of both cameras for each of K candidate poses.

    Parameters
    ----------
    rays_left, rays_right : (N, 3) array_like
        Unit rays.
    R : (K, 3, 3) array_like
    t : (K, 3) array_like

    Returns
    -------
    (K,) ndarray of int
        Pairs whose midpoint triangulation has positive depth along both rays;
        rays without parallax count when they point the same way (a far point).
    """
    l = np.asarray(rays_left, dtype=np.float64)
    r = np.asarray(rays_right, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    l_rot = np.asarray(R, dtype=np.float64) @ l.T  # (K, 3, N)
    lr = np.einsum("kin,in->kn", l_rot, r.T)
    lt = np.einsum("kin,ki->kn", l_rot, t)
    rt = t @ r.T  # (K, N)
    det = 1.0 - lr * lr  # unit rays
    # Depths times det (det >= 0): the signs are what matter.
    lam_l = -lt + rt * lr
    lam_r = rt - lr * lt
    far = det <= 1e-14
    front = np.where(far, lr > 0, (lam_l > 0) & (lam_r > 0))
    return front.sum(axis=1)


def _cross_cols(a, b):
    """Cross product of (3, N) arrays (or a (3, 1) column with one), by rows."""
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def inverse_depths(lT, rT, R, t, noise_left, noise_right):
    """Each pair's inverse depth along the left ray, in baselines, and its noise.

    In the triangle of the two centres and the point, with ``alpha`` and ``beta`` the
    angles of the left and right rays to the baseline and ``gamma = beta - alpha`` the
    parallax, the law of sines gives ``rho = 1 / depth = sin(gamma) / sin(beta)``, signed
    (negative behind the cameras). Only the right ray's component in the epipolar plane of
    the left one counts: a pair off its epipolar line gets the inverse depth of its position
    along the line. To first order, moving the right ray along the line by ``d`` changes
    ``rho`` by ``sin(alpha) / sin(beta)^2 d``, the left one by ``cos(gamma) / sin(beta) d``.

    Parameters
    ----------
    lT, rT : (3, N) ndarray
        Unit rays, by component.
    R, t : (3, 3), (3,) ndarray
        ``X_right = R @ X_left + t``; only the direction of ``t`` matters.
    noise_left, noise_right : (N,) ndarray
        One sigma of each ray's noise as an angle, radians.

    Returns
    -------
    rho, sigma_rho : (N,) ndarray
        Inverse depth (1 / baselines) and its standard deviation from the noise.
    """
    t = t / np.linalg.norm(t)
    lp = R @ lT
    tcol = np.broadcast_to(t[:, None], lp.shape)
    c = _cross_cols(tcol, lp)  # t x l': the normal of the epipolar plane, |.| = sin(alpha)
    sin_alpha = np.maximum(np.sqrt(np.einsum("in,in->n", c, c)), 1e-300)
    normal = c / sin_alpha
    r_in = rT - np.einsum("in,in->n", rT, normal) * normal  # the right ray's in-plane component
    r_in /= np.maximum(np.sqrt(np.einsum("in,in->n", r_in, r_in)), 1e-300)
    lr = np.einsum("in,in->n", lp, r_in)
    sin_gamma = (t @ r_in - (t @ lp) * lr) / sin_alpha  # -(l' x r).normal: positive in front
    rc = _cross_cols(r_in, tcol)
    sin_beta = np.maximum(np.sqrt(np.einsum("in,in->n", rc, rc)), 1e-12)
    sigma = np.hypot(sin_alpha / sin_beta**2 * noise_right, lr / sin_beta * noise_left)  # lr = cos(gamma)
    return sin_gamma / sin_beta, sigma


BEHIND_SIGMAS = 3.0


def behind_beyond_noise(lT, rT, R, t, noise_left, noise_right, k=BEHIND_SIGMAS):
    """Pairs that triangulate behind the cameras by more than their noise, (N,) bool.

    Noise-aware cheirality: a pair counts as behind only where its inverse depth
    (:func:`inverse_depths`) is below ``-k`` of its own standard deviations. A far point,
    whose inverse depth is within its noise of 0 (of infinity), counts as neither: its
    sign says nothing about the pose.

    Parameters
    ----------
    lT, rT : (3, N) ndarray
        Unit rays, by component.
    R, t : (3, 3), (3,) ndarray
    noise_left, noise_right : (N,) ndarray
        One sigma of each ray's direction noise, radians.
    k : float
        Standard deviations (3: one false count in 740 far pairs).
    """
    rho, sigma_rho = inverse_depths(lT, rT, R, t, noise_left, noise_right)
    return rho < -k * sigma_rho


def robust_homography_from_rays(rays_left, rays_right, iterations=4):
    """:func:`homography_from_rays` re-weighted with a Cauchy loss, so a few outliers do not bend it.

    The scale of the loss is 2.5 times the median transfer sine of the previous fit.

    Returns
    -------
    H : (3, 3) ndarray
    sin_residual : (N,) ndarray
    """
    H, res = homography_from_rays(rays_left, rays_right)
    for _ in range(iterations):
        c = 2.5 * max(float(np.median(res)), 1e-12)
        H, res = homography_from_rays(rays_left, rays_right, weights=1.0 / (1.0 + (res / c) ** 2))
    return H, res


def homography_from_rays(rays_left, rays_right, weights=None):
    """Least-squares homography ``r ~ H l`` between rays (the DLT on unit rays).

    Minimises ``sum_i w_i |r_i x (H l_i)|^2`` over ``|H|_F = 1``: the smallest
    eigenvector of the 9x9 matrix ``sum_i w_i A_i^T A_i`` with
    ``A_i = [r_i]x (l_i^T (x) I_3)`` (``vec`` by columns). Unit rays need no
    Hartley normalisation.

    Parameters
    ----------
    rays_left, rays_right : (N, 3) array_like
        Unit rays.
    weights : (N,) array_like, optional

    Returns
    -------
    H : (3, 3) ndarray
        Scaled so that its middle singular value is 1, with the sign that makes
        ``r_i . (H l_i) > 0`` for most pairs (points in front).
    sin_residual : (N,) ndarray
        ``|r_i x H l_i| / |H l_i|``: the sine of each pair's transfer angle.
    """
    l = np.asarray(rays_left, dtype=np.float64)
    r = np.asarray(rays_right, dtype=np.float64)
    # A_i vec(H) = r x (H l) with vec by columns: (H l)_j = sum_k l_k H[j, k].
    A = (skew(r)[:, :, None, :] * l[:, None, :, None]).reshape(len(l), 3, 9)
    if weights is not None:
        A = A * np.sqrt(np.asarray(weights, dtype=np.float64))[:, None, None]
    A = A.reshape(-1, 9)
    normal = A.T @ A
    _, vecs = np.linalg.eigh(normal)
    H = vecs[:, 0].reshape(3, 3, order="F")
    H = H / np.linalg.svd(H, compute_uv=False)[1]
    Hl = l @ H.T
    if np.sum(np.einsum("ij,ij->i", r, Hl) > 0) < len(l) / 2:
        H, Hl = -H, -Hl
    sin_residual = np.linalg.norm(cross(r, Hl), axis=1) / np.linalg.norm(Hl, axis=1)
    return H, sin_residual


def decompose_homography(H):
    """The four motions ``(R, t, n)`` of a calibrated homography ``H = R + t n^T``.

    The analytic decomposition of Ma, Soatto, Kosecka and Sastry, "An Invitation to
    3-D Vision", §5.3.3: ``X_right = R X_left + t`` for points on the plane
    ``n . X_left = 1`` (so ``t`` is scaled by the inverse distance of the plane). Two of
    the four put the plane in front of the left camera.

    Parameters
    ----------
    H : (3, 3) array_like
        Normalised so that its middle singular value is 1 (as :func:`homography_from_rays`
        returns it), with the sign of points in front.

    Returns
    -------
    list of (R, t, n)
        Empty when ``H`` is (numerically) a rotation: no translation is observable.
    """
    H = np.asarray(H, dtype=np.float64)
    s2, V = np.linalg.eigh(H.T @ H)  # ascending: sigma3^2 <= sigma2^2 = 1 <= sigma1^2
    s2 = s2[::-1]
    V = V[:, ::-1]
    if np.linalg.det(V) < 0:
        V = -V
    v1, v2, v3 = V.T
    spread = s2[0] - s2[2]
    if spread < 1e-12:
        return []
    a = np.sqrt(max(1.0 - s2[2], 0.0))
    c = np.sqrt(max(s2[0] - 1.0, 0.0))
    out = []
    for u in ((a * v1 + c * v3) / np.sqrt(spread), (a * v1 - c * v3) / np.sqrt(spread)):
        U = np.stack([v2, u, cross(v2, u)], axis=1)
        Hv2, Hu = H @ v2, H @ u
        W = np.stack([Hv2, Hu, cross(Hv2, Hu)], axis=1)
        R = W @ U.T
        n = cross(v2, u)
        t = (H - R) @ n
        out.append((R, t, n))
        out.append((R, -t, -n))
    return out


def baseline_from_known_distance(rays_left, rays_right, R, t, pair_a, pair_b, distance):
    """The baseline length that makes two triangulated scene points ``distance`` apart.

    With a unit baseline the scene is known up to scale; a known distance between two
    scene points (two ray pairs) fixes it: ``|T| = distance / |X_a - X_b|`` with the
    points triangulated at ``|t| = 1``.

    Parameters
    ----------
    rays_left, rays_right : (N, 3) array_like
        Unit rays.
    R, t : (3, 3), (3,) array_like
        ``X_right = R @ X_left + t``; ``t`` is normalised first.
    pair_a, pair_b : int
        Indices of the two ray pairs that see the two points.
    distance : float
        Their distance, in the unit wanted for the baseline (for example millimetres).

    Returns
    -------
    float
        The baseline length in the unit of ``distance``.

    Raises
    ------
    ValueError
        The same pair twice, a non-positive distance, or points that do not triangulate
        in front of both cameras (then they fix no scale).
    """
    a, b = int(pair_a), int(pair_b)
    if a == b:
        raise ValueError("pair_a and pair_b must be two different ray pairs")
    if not (np.isfinite(distance) and distance > 0):
        raise ValueError(f"distance must be positive, got {distance}")
    t = np.asarray(t, dtype=np.float64)
    t = t / np.linalg.norm(t)
    idx = [a, b]
    points, zl, zr = triangulate_midpoint(np.asarray(rays_left, float)[idx], np.asarray(rays_right, float)[idx], R, t)
    if not (np.all(np.isfinite(points)) and np.all(zl > 0) and np.all(zr > 0)):
        raise ValueError("the two points do not triangulate in front of both cameras")
    separation = float(np.linalg.norm(points[0] - points[1]))
    if separation <= 0:
        raise ValueError("the two points coincide")
    return float(distance) / separation
