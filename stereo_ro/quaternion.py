"""Unit-quaternion algebra, scalar first: ``q = (w, x, y, z)``.

Horn (1991), Appendix A. Every function accepts arrays of quaternions with the
quaternion on the last axis, shape ``(..., 4)``, and broadcasts over the rest.

The rotation represented by a unit quaternion ``q`` acts on a vector ``v`` as
``v' = q v q*`` (eq. A16); :func:`to_matrix` returns the matrix ``R`` with
``v' = R @ v``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "multiply",
    "conjugate",
    "left_matrix",
    "right_matrix",
    "to_matrix",
    "from_matrix",
    "canonical",
    "normalize",
    "pure",
    "rotate",
    "angle",
    "from_rotation_vector",
]


def _split(q):
    q = np.asarray(q, dtype=np.float64)
    return q[..., 0], q[..., 1], q[..., 2], q[..., 3]


def multiply(p, q):
    """Quaternion product ``p q`` (eq. A5).

    Parameters
    ----------
    p, q : (..., 4) array_like
        Quaternions ``(w, x, y, z)``; broadcast against each other.

    Returns
    -------
    (..., 4) ndarray
    """
    pw, px, py, pz = _split(p)
    qw, qx, qy, qz = _split(q)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def conjugate(q):
    """Conjugate ``q* = (w, -x, -y, -z)`` (eq. A2)."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def left_matrix(p):
    """4x4 matrix ``L(p)`` with ``p q = L(p) @ q``.

    Parameters
    ----------
    p : (..., 4) array_like

    Returns
    -------
    (..., 4, 4) ndarray
    """
    w, x, y, z = _split(p)
    return np.stack(
        [
            np.stack([w, -x, -y, -z], -1),
            np.stack([x, w, -z, y], -1),
            np.stack([y, z, w, -x], -1),
            np.stack([z, -y, x, w], -1),
        ],
        axis=-2,
    )


def right_matrix(q):
    """4x4 matrix ``Rbar(q)`` with ``p q = Rbar(q) @ p``.

    Parameters
    ----------
    q : (..., 4) array_like

    Returns
    -------
    (..., 4, 4) ndarray
    """
    w, x, y, z = _split(q)
    return np.stack(
        [
            np.stack([w, -x, -y, -z], -1),
            np.stack([x, w, z, -y], -1),
            np.stack([y, -z, w, x], -1),
            np.stack([z, y, -x, w], -1),
        ],
        axis=-2,
    )


def pure(v):
    """The quaternion ``(0, v)`` of a vector ``v`` of shape ``(..., 3)`` (eq. 3)."""
    v = np.asarray(v, dtype=np.float64)
    return np.concatenate([np.zeros(v.shape[:-1] + (1,)), v], axis=-1)


def normalize(q):
    """Scale quaternions to unit norm (eq. A4)."""
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def canonical(q):
    """The sign representative with ``w >= 0`` of the rotation ``q`` (eq. A28).

    Ties at ``w == 0`` are broken by the first non-zero component being positive,
    so the representative is unique.
    """
    q = np.asarray(q, dtype=np.float64)
    significant = np.abs(q) > 1e-15
    first = np.argmax(significant, axis=-1)[..., None]
    sign = np.where(np.take_along_axis(q, first, axis=-1) < 0, -1.0, 1.0)
    return q * sign


def to_matrix(q):
    """Rotation matrix of a unit quaternion (eq. A18 with ``q . q = 1``).

    Parameters
    ----------
    q : (..., 4) array_like
        Unit quaternions; they are normalised first.

    Returns
    -------
    (..., 3, 3) ndarray
        ``R`` with ``R @ v`` equal to the vector part of ``q (0, v) q*``.
    """
    w, x, y, z = _split(normalize(q))
    return np.stack(
        [
            np.stack([w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z], -1),
        ],
        axis=-2,
    )


def from_matrix(R):
    """Unit quaternion (``w >= 0``) of a rotation matrix, numerically stable.

    Horn (1987) shows that ``q`` is the eigenvector of the largest eigenvalue of a
    symmetric 4x4 matrix built from ``R``; taking that eigenvector is stable for
    every rotation (no division by a small diagonal element) and returns the
    nearest rotation's quaternion when ``R`` is slightly non-orthogonal.

    Parameters
    ----------
    R : (..., 3, 3) array_like

    Returns
    -------
    (..., 4) ndarray
    """
    R = np.asarray(R, dtype=np.float64)
    m = R
    k = np.empty(R.shape[:-2] + (4, 4))
    k[..., 0, 0] = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    k[..., 1, 1] = m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2]
    k[..., 2, 2] = -m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2]
    k[..., 3, 3] = -m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]
    k[..., 0, 1] = k[..., 1, 0] = m[..., 2, 1] - m[..., 1, 2]
    k[..., 0, 2] = k[..., 2, 0] = m[..., 0, 2] - m[..., 2, 0]
    k[..., 0, 3] = k[..., 3, 0] = m[..., 1, 0] - m[..., 0, 1]
    k[..., 1, 2] = k[..., 2, 1] = m[..., 0, 1] + m[..., 1, 0]
    k[..., 1, 3] = k[..., 3, 1] = m[..., 0, 2] + m[..., 2, 0]
    k[..., 2, 3] = k[..., 3, 2] = m[..., 1, 2] + m[..., 2, 1]
    _, vecs = np.linalg.eigh(k)
    return canonical(vecs[..., :, -1])


def rotate(q, v):
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (eq. A16)."""
    return np.einsum("...ij,...j->...i", to_matrix(q), v)


def angle(q):
    """Rotation angle in radians, in ``[0, pi]``, of unit quaternions ``q`` (eq. A26)."""
    q = normalize(q)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def from_rotation_vector(omega):
    """Unit quaternion of the rotation vector ``omega`` (axis times angle in radians) (eq. A27)."""
    omega = np.asarray(omega, dtype=np.float64)
    theta = np.linalg.norm(omega, axis=-1, keepdims=True)
    half = 0.5 * theta
    # sin(x/2)/x -> 1/2 as x -> 0, written so that it stays accurate there.
    scale = np.where(theta > 1e-8, np.sin(half) / np.where(theta > 0, theta, 1.0), 0.5 - theta**2 / 48.0)
    return np.concatenate([np.cos(half), scale * omega], axis=-1)
