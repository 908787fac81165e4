"""Horn (1991), "Relative orientation revisited", sections 1-2: the paper's mathematics.

Everything here is pure NumPy and batched: quaternions ``q, d`` may carry a leading
axis of starts, shape ``(S, 4)``, and are iterated together.

Notation (the paper's): ``l_i, r_i`` are the left and right rays, ``q`` the unit
quaternion of the rotation that takes left rays into the right frame
(``l' = q l q*``, eq. 2), ``b`` the unit baseline in right coordinates and
``d = b q`` (eq. 8). The coplanarity error of ray pair ``i`` is

    e_i = (r_i d) . (q l_i) = [b l'_i r_i]            (eq. 8, eq. 1)

It is bilinear: ``e_i = d^T M_i q`` with the symmetric 4x4 matrix ``M_i`` of
:func:`coplanarity_matrices`. With weights ``w_i`` held fixed,
``sum_i w_i e_i^2 = (d (x) q)^T Phi (d (x) q)`` for the 16x16 moment matrix
``Phi = sum_i w_i vec(M_i) vec(M_i)^T``, so an iteration step costs the same for
any number of rays (:func:`moment_matrix`).

Corrections to the scanned text, each checked numerically in ``tests/test_horn.py``:

* eq. 28: the column of the multiplier ``nu`` is ``(d, q)``, mirroring its row
  ``(d^T, q^T)``; the scan prints ``(q, d)``.
* eq. 31: the gradient of ``e`` with respect to ``d`` is ``-(r q l)``, not
  ``+(r q l)``; with ``M_i`` both gradients are ``M_i q`` and ``M_i d``.
* §1B, symmetry (3): the twisted pair is ``{d, q}`` (``q`` and ``d`` exchanged).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from . import quaternion as quat

__all__ = [
    "coplanarity_matrices",
    "coplanarity_errors",
    "moment_matrix",
    "moment_matrix_from_rays",
    "moment_cost",
    "normal_blocks",
    "bordered_system",
    "tangent_system",
    "orthogonalize",
    "iterate",
    "IterationResult",
    "rotation_group",
    "hemisphere_quaternions",
    "random_quaternions",
    "best_fit_d",
    "random_d",
    "horn_weights_eq17",
]


def coplanarity_matrices(rays_left, rays_right):
    """Symmetric matrices ``M_i`` with ``e_i = d^T M_i q`` (eq. 8).

    ``M_i = L(r_i)^T Rbar(l_i)``, where ``L`` and ``Rbar`` are the left and right
    quaternion product matrices; for pure quaternions this is

        [[ r.l,        -(r x l)^T             ],
         [ -(r x l),   r l^T + l r^T - (r.l) I ]]

    Parameters
    ----------
    rays_left, rays_right : (N, 3) array_like
        Rays of any length in each camera's frame.

    Returns
    -------
    (N, 4, 4) ndarray
    """
    l = np.asarray(rays_left, dtype=np.float64)
    r = np.asarray(rays_right, dtype=np.float64)
    n = l.shape[0]
    lx, ly, lz = l[:, 0], l[:, 1], l[:, 2]
    rx, ry, rz = r[:, 0], r[:, 1], r[:, 2]
    rl = rx * lx + ry * ly + rz * lz
    cx = ry * lz - rz * ly  # r x l
    cy = rz * lx - rx * lz
    cz = rx * ly - ry * lx
    xy = rx * ly + lx * ry
    xz = rx * lz + lx * rz
    yz = ry * lz + ly * rz
    M = np.empty((n, 4, 4))
    M[:, 0, 0] = rl
    M[:, 0, 1] = M[:, 1, 0] = -cx
    M[:, 0, 2] = M[:, 2, 0] = -cy
    M[:, 0, 3] = M[:, 3, 0] = -cz
    M[:, 1, 1] = 2 * rx * lx - rl
    M[:, 2, 2] = 2 * ry * ly - rl
    M[:, 3, 3] = 2 * rz * lz - rl
    M[:, 1, 2] = M[:, 2, 1] = xy
    M[:, 1, 3] = M[:, 3, 1] = xz
    M[:, 2, 3] = M[:, 3, 2] = yz
    return M


def coplanarity_errors(q, d, rays_left, rays_right):
    """Coplanarity errors ``e_i = (r_i d) . (q l_i)`` from quaternion products (eq. 8).

    Written from the paper's definition rather than from ``M_i``, so that tests can
    compare the two.

    Parameters
    ----------
    q, d : (4,) or (S, 4) array_like
    rays_left, rays_right : (N, 3) array_like

    Returns
    -------
    (N,) or (S, N) ndarray
    """
    q = np.asarray(q, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    lq = quat.pure(rays_left)
    rq = quat.pure(rays_right)
    rd = quat.multiply(rq, d[..., None, :])
    ql = quat.multiply(q[..., None, :], lq)
    return np.sum(rd * ql, axis=-1)


def moment_matrix(M, weights=None):
    """``P[a, b, c, e] = sum_i w_i M_i[a, b] M_i[c, e]`` (the 16x16 moment matrix, as 4x4x4x4).

    Parameters
    ----------
    M : (N, 4, 4) ndarray
        From :func:`coplanarity_matrices`.
    weights : (N,) array_like, optional
        ``w_i`` of eq. 15; unit weights when omitted.

    Returns
    -------
    (4, 4, 4, 4) ndarray
    """
    flat = M.reshape(M.shape[0], 16)
    if weights is None:
        phi = flat.T @ flat
    else:
        phi = (flat * np.asarray(weights, dtype=np.float64)[:, None]).T @ flat
    return phi.reshape(4, 4, 4, 4)


def _ray_product_map():
    """``T`` (9, 16) with ``vec(M_i) = (l_i (x) r_i) @ T``: every entry of ``M_i`` is linear in the ``l_a r_b``."""
    T = np.zeros((9, 16))
    for k in range(9):
        l, r = np.zeros((1, 3)), np.zeros((1, 3))
        l[0, k // 3] = r[0, k % 3] = 1.0
        T[k] = coplanarity_matrices(l, r).reshape(16)
    return T


def moment_matrix_from_rays(rays_left, rays_right, weights=None):
    """:func:`moment_matrix` of :func:`coplanarity_matrices`, from the 9x9 moments of ``l_i (x) r_i``.

    Every entry of ``M_i`` (eq. 8) is linear in the products ``l_a r_b``: ``vec(M_i) = k_i T``
    with ``k_i = l_i (x) r_i`` and a constant ``T`` (9 x 16), so ``Phi = T^T (sum_i w_i
    k_i^T k_i) T``: one (N, 9) product and a 9x9 Gram matrix instead of the (N, 4, 4)
    matrices. Equal to it up to rounding.

    Parameters
    ----------
    rays_left, rays_right : (N, 3) array_like
    weights : (N,) array_like, optional

    Returns
    -------
    (4, 4, 4, 4) ndarray
    """
    lT = np.ascontiguousarray(np.asarray(rays_left, dtype=np.float64).T)
    rT = np.ascontiguousarray(np.asarray(rays_right, dtype=np.float64).T)
    return _moment_matrix_rows(lT, rT, weights)


def _moment_matrix_rows(lT, rT, weights=None):
    """:func:`moment_matrix_from_rays` of rays laid out (3, N): the products as contiguous rows."""
    k = (lT[:, None, :] * rT[None, :, :]).reshape(9, -1)
    kw = k if weights is None else k * np.asarray(weights, dtype=np.float64)
    return (_RAY_PRODUCTS.T @ (kw @ k.T) @ _RAY_PRODUCTS).reshape(4, 4, 4, 4)


def moment_cost(P, q, d):
    """``sum_i w_i e_i^2`` (eq. 15) for quaternions ``q, d`` of shape (..., 4)."""
    z = (d[..., :, None] * q[..., None, :]).reshape(d.shape[:-1] + (16,))
    return np.sum((z @ P.reshape(16, 16)) * z, axis=-1)


def _contract(P, x):
    """``T[s, a, c, e] = sum_b P[a, b, c, e] x[s, b]`` as one matrix product."""
    Pb = np.ascontiguousarray(np.swapaxes(P, 0, 1)).reshape(4, 64)
    return (x @ Pb).reshape(x.shape[0], 4, 4, 4)


def normal_blocks(P, q, d):
    """Blocks of eq. 24-26 from the moment matrix, batched over starts.

    ``P`` has the symmetries of ``M_i`` (``P[a,b,c,e] = P[b,a,c,e] = P[c,e,a,b]``), so
    ``A`` and ``C`` are the same contraction of ``P`` with ``d`` and with ``q``.

    Returns
    -------
    A, B, C : (S, 4, 4) ndarray
        ``A = sum w (M d)(M d)^T``, ``B = sum w (M d)(M q)^T``, ``C = sum w (M q)(M q)^T``
        (eq. 25, with ``M d`` the gradient of ``e`` in ``q`` and ``M q`` in ``d``).
    s, t : (S, 4) ndarray
        ``s = sum w e M d = A q`` and ``t = sum w e M q = C d`` (eq. 26).
    """
    Tq = _contract(P, q)
    Td = _contract(P, d)
    A = (Td @ d[:, None, :, None])[..., 0]
    B = (Td @ q[:, None, :, None])[..., 0]
    C = (Tq @ q[:, None, :, None])[..., 0]
    s = (A @ q[..., None])[..., 0]
    t = (C @ d[..., None])[..., 0]
    return A, B, C, s, t


def bordered_system(A, B, C, s, t, q, d):
    """The 11x11 bordered system of eq. 28 and its right-hand side.

    Unknowns ``(dq, dd, lambda, mu, nu)``; the ``nu`` column is ``(d, q)`` so that
    the matrix is symmetric (the scan prints ``(q, d)``).

    Returns
    -------
    K : (S, 11, 11) ndarray
    rhs : (S, 11) ndarray
    """
    S = q.shape[0]
    K = np.zeros((S, 11, 11))
    K[:, :4, :4] = A
    K[:, :4, 4:8] = B
    K[:, 4:8, :4] = np.swapaxes(B, 1, 2)
    K[:, 4:8, 4:8] = C
    K[:, :4, 8] = q
    K[:, 8, :4] = q
    K[:, 4:8, 9] = d
    K[:, 9, 4:8] = d
    K[:, :4, 10] = d
    K[:, 4:8, 10] = q
    K[:, 10, :4] = d
    K[:, 10, 4:8] = q
    rhs = np.zeros((S, 11))
    rhs[:, :4] = -s
    rhs[:, 4:8] = -t
    return K, rhs


def orthogonalize(q, d):
    """Make ``q`` and ``d`` orthogonal unit quaternions (eq. 35-36).

    ``q'' = q' + k d'`` and ``d'' = d' + k q'`` with ``k`` the exact root of
    ``(q'.d') k^2 + (|q'|^2 + |d'|^2) k + q'.d' = 0`` of smaller magnitude. The
    paper's closed form divides by ``q'.d'`` and is unstable when the two are
    nearly orthogonal; the equivalent form ``k = -2p / (S + sqrt(S^2 - 4p^2))``
    (``p = q'.d'``, ``S = |q'|^2 + |d'|^2 >= 2|p|``) has no cancellation, is always
    real, and tends to eq. 36's ``-p / S`` as ``p -> 0``. Both are then normalised.
    """
    p = np.einsum("...i,...i->...", q, d)[..., None]
    S = np.einsum("...i,...i->...", q, q)[..., None] + np.einsum("...i,...i->...", d, d)[..., None]
    k = -2.0 * p / (S + np.sqrt(np.maximum(S * S - 4.0 * p * p, 0.0)))
    q2 = q + k * d
    d2 = d + k * q
    q2 /= np.sqrt(np.einsum("...i,...i->...", q2, q2))[..., None]
    d2 /= np.sqrt(np.einsum("...i,...i->...", d2, d2))[..., None]
    return q2, d2


@dataclass
class IterationResult:
    """Outcome of :func:`iterate` for a batch of S starts.

    Attributes
    ----------
    q, d : (S, 4) ndarray
        Final quaternions (orthogonal, unit).
    cost : (S,) ndarray
        ``sum w e^2`` at the final quaternions, with the weights of the last step.
    iterations : (S,) ndarray of int
    merged_into : (S,) ndarray of int
        For a ``"merged"`` start, the index of the converged start it joined; -1 otherwise.
    status : (S,) ndarray of str
        ``"converged"``: the step fell below tolerance or no halved step lowered the
        error (the limit of the arithmetic, §2B); ``"abandoned"``: progress stayed
        below ``min_progress`` of the error while the step was still large (a
        saddle, §2B); ``"merged"``: it joined a minimum another start had reached
        (see ``merge_tolerance``); ``"max_iterations"``.
    """

    q: np.ndarray
    d: np.ndarray
    cost: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    merged_into: np.ndarray


HALVINGS = 8
# The halvings 1/2 ... 1/128 of a step that raised the error (§2B), tried together.
_ALPHAS = 0.5 ** np.arange(1, HALVINGS)


def _generator_tables():
    """Constant tables of :func:`tangent_system`, from the antisymmetric 4x4 matrices ``E_k``.

    ``E_k = (e_a e_b^T - e_b e_a^T) / sqrt 2`` for the six pairs ``a < b``: an
    orthonormal basis of so(4). ``(dq, dd) = (Omega q, Omega d)`` with ``Omega = sum c_k
    E_k`` moves along the constraint surface, and ``z = d (x) q`` changes by ``A_k z``,
    ``A_k = I (x) E_k + E_k (x) I``.

    Returns
    -------
    lift : (16, 112) ndarray
        ``(z @ lift).reshape(7, 16)`` stacks ``z`` and the six ``A_k z``.
    omega : (6, 16) ndarray
        ``(c @ omega).reshape(4, 4)`` is ``Omega``.
    kernel : (16, 6) ndarray
        ``z @ kernel`` are the coordinates of ``*(q ^ d)``, the one ``Omega`` that fixes
        both ``q`` and ``d`` (a turn of the complementary plane), unit for orthonormal ``q, d``.
    """
    pairs = list(itertools.combinations(range(4), 2))
    E = np.zeros((6, 4, 4))
    for k, (a, b) in enumerate(pairs):
        E[k, a, b], E[k, b, a] = np.sqrt(0.5), -np.sqrt(0.5)
    eye = np.eye(4)
    A = np.stack([np.kron(eye, e) + np.kron(e, eye) for e in E])
    lift = np.concatenate([np.eye(16)[None], np.swapaxes(A, 1, 2)]).transpose(1, 0, 2).reshape(16, 112)
    eps = np.zeros((4, 4, 4, 4))
    for p in itertools.permutations(range(4)):
        eps[p] = 1.0 - 2.0 * _parity(p)
    # (*(q ^ d))_ab = sum_kl eps_abkl q_k d_l, and z[4 l + k] = d_l q_k
    kernel = np.stack([eps[a, b].T.reshape(16) for a, b in pairs], axis=1)
    return lift, E.reshape(6, 16), kernel


def tangent_system(P, q, d):
    """The step of eq. 28 as a 6 x 6 system ``H c = -g`` on generators, instead of the 11 x 11 bordered one.

    At orthonormal ``(q, d)`` every step that keeps the constraints to first order
    (the null space of the constraint rows of eq. 28) is ``(dq, dd) = (Omega q, Omega d)``
    for an antisymmetric ``Omega = sum c_k E_k`` (:func:`_generator_tables`), and
    ``z = d (x) q`` then changes by ``sum c_k A_k z``. With ``W`` the rows ``A_k z``, the
    Gauss-Newton step of eq. 28 minimises ``c^T (W Phi W^T) c + 2 c^T W Phi z``. One
    ``Omega``, ``*(q ^ d)``, moves neither ``q`` nor ``d``; its unit coordinates ``n``
    are added as ``n n^T`` to ``H``, so that the system is regular and its solution has
    no part along ``n`` (``g`` has none either). The step ``(Omega q, Omega d)`` is then
    the solution of the bordered system.

    Parameters
    ----------
    P : (4, 4, 4, 4) ndarray
    q, d : (S, 4) ndarray
        Orthonormal.

    Returns
    -------
    H : (S, 6, 6) ndarray
    g : (S, 6) ndarray
    cost : (S,) ndarray
        ``z^T Phi z``.
    """
    H, g, cost, _ = _tangent(_root(P), np.stack([q, d], axis=1))
    return H, g[:, :, 0], cost


def _root(P):
    """``L`` with ``L L^T = Phi`` (eigendecomposition, negative rounding clipped), and ``[lift L, kernel]``.

    The iteration evaluates ``z^T Phi z`` as ``|L^T z|^2``: a sum of squares, accurate
    relative to itself, where ``z^T Phi z`` computed directly is only resolved to about
    ``eps * trace(Phi)``. Near an exact fit that is what lets step halving still see
    the error go down (§2B, "limitations of computer arithmetic").

    Returns
    -------
    L : (16, 16) ndarray
    LK : (16, 118) ndarray
        ``z @ LK`` gives the rows ``(A_k z) L`` (7 x 16, :func:`_generator_tables`) and the
        kernel coordinates ``n`` (6) in one product.
    """
    w, U = np.linalg.eigh(P.reshape(16, 16))
    L = U * np.sqrt(np.maximum(w, 0.0))
    return L, np.concatenate([(_LIFT.reshape(16, 7, 16) @ L).reshape(16, 112), _KERNEL], axis=1)


def _tangent(root, X):
    """:func:`tangent_system` for pairs stacked as rows, ``X = (q, d)`` (S, 2, 4), with ``root`` of :func:`_root`.

    Returns ``H, g, cost, z`` with ``g`` as (S, 6, 1).
    """
    S = X.shape[0]
    z = (X[:, 1, :, None] * X[:, 0, None, :]).reshape(S, 16)
    zLK = z @ root[1]
    Y = zLK[:, :112].reshape(S, 7, 16)  # (z and the six A_k z) times L
    n = zLK[:, 112:]
    G = Y @ Y.transpose(0, 2, 1)  # W Phi W^T
    H = G[:, 1:, 1:] + n[:, :, None] * n[:, None, :]
    return H, G[:, 1:, :1], G[:, 0, 0], z


def _orthogonalize_rows(X):
    """:func:`orthogonalize` (eq. 35-36) for pairs stacked as rows, ``X[..., 0, :] = q'``, ``X[..., 1, :] = d'``."""
    nn = np.vecdot(X, X)
    p = np.vecdot(X[..., 0, :], X[..., 1, :])
    S = nn[..., 0] + nn[..., 1]
    k = -2.0 * p / (S + np.sqrt(np.maximum(S * S - 4.0 * p * p, 0.0)))
    X2 = X + k[..., None, None] * X[..., ::-1, :]  # (q' + k d', d' + k q')
    return X2 / np.sqrt(np.vecdot(X2, X2))[..., None]


def _cost_rows(root, X):
    """:func:`moment_cost` for pairs stacked as rows, as ``|L^T z|^2`` (:func:`_root`)."""
    y = (X[..., 1, :, None] * X[..., 0, None, :]).reshape(X.shape[:-2] + (16,)) @ root[0]
    return np.vecdot(y, y)


def _step(root, X, cost):
    """One Gauss-Newton step of eq. 28 with step halving (§2B), for a batch of starts.

    The step is solved on generators (:func:`tangent_system`, the same step as the
    bordered system). The full step is tried for every start; the starts where it
    raises the error then try 1/2, 1/4, ... at once, keeping the first that lowers it.

    Parameters
    ----------
    root : tuple
        :func:`_root` of the moment matrix.
    X : (S, 2, 4) ndarray
        Orthonormal ``(q, d)`` as rows.
    cost : (S,) ndarray

    Returns
    -------
    X, cost : the accepted values (unchanged where nothing helped)
    found : (S,) bool, whether some step lowered the error
    step : (S,) float, the length of the accepted step
    """
    S = X.shape[0]
    H, g, _, _ = _tangent(root, X)
    try:
        c = np.linalg.solve(H, g)[:, :, 0]
    except np.linalg.LinAlgError:
        c = np.stack([np.linalg.lstsq(h, x[:, 0], rcond=None)[0] for h, x in zip(H, g)])
    delta = X @ (c @ _OMEGA_NEG).reshape(S, 4, 4).transpose(0, 2, 1)  # rows Omega q, Omega d
    flat = delta.reshape(S, 8)
    length = np.sqrt(np.vecdot(flat, flat))
    Xn = _orthogonalize_rows(X + delta)
    cn = _cost_rows(root, Xn)
    found = cn < cost
    step = length
    if not found.all():
        retry = np.flatnonzero(~found)
        Xc = _orthogonalize_rows(X[retry, None] + _ALPHAS[:, None, None] * delta[retry, None])
        cc = _cost_rows(root, Xc)
        better = cc < cost[retry, None]
        ok = better.any(axis=1)
        k = np.argmax(better, axis=1)
        rows = np.arange(retry.size)
        Xn[retry] = np.where(ok[:, None, None], Xc[rows, k], X[retry])
        cn[retry] = np.where(ok, cc[rows, k], cost[retry])
        step[retry] = np.where(ok, _ALPHAS[k] * length[retry], 0.0)
        found[retry] = ok
    return Xn, cn, found, step


def iterate(
    P,
    q0,
    d0,
    *,
    max_iterations=50,
    step_tolerance=1e-10,
    min_progress=0.01,
    patience=3,
    abandon_step=1e-3,
    merge_tolerance=None,
    weights_update=None,
    compiled=True,
):
    """Horn's iteration (§2A-B) from a batch of starts.

    Parameters
    ----------
    P : (4, 4, 4, 4) ndarray
        Moment matrix of the (fixed) weights, :func:`moment_matrix`.
    q0, d0 : (S, 4) array_like
        Starting quaternions; made orthogonal and unit first.
    max_iterations : int
    step_tolerance : float
        Converged when the accepted step (in quaternion components) is below this.
    min_progress : float
        §2B: an iteration that lowers the error by less than this fraction, while
        the step is still longer than ``abandon_step``, counts against the start;
        after ``patience`` such iterations in a row the start is abandoned (it is
        crawling past a saddle; another start will reach its minimum).
    merge_tolerance : float, optional
        Stop a start, with status ``"merged"``, once both its quaternion lines lie
        within this of a solution that another start has converged to (``1 - |q.q'|``
        and ``1 - |d.d'|``, or with ``q`` and ``d`` exchanged: the same family). A
        multi-start search needs each minimum once; the later arrivals only add
        iterations.
    weights_update : callable, optional
        ``weights_update(q, d) -> P``: recompute the moment matrix from the current
        estimate before each step (the paper's scheme of weights held constant
        within a step).
    compiled : bool
        Without ``weights_update``, run the compiled loop of
        :mod:`stereo_ro._horn_kernels` (the same iteration, about 8x faster for 16
        starts: NumPy's per-call overhead is most of this loop's time); False runs
        the NumPy form.

    Returns
    -------
    IterationResult
        ``q, d`` of a merged start are its own last iterate (near the minimum it joined).
    """
    q, d = orthogonalize(np.atleast_2d(np.asarray(q0, float)), np.atleast_2d(np.asarray(d0, float)))
    S = q.shape[0]
    if weights_update is not None:
        P = weights_update(q, d)
    X = np.stack([q, d], axis=1)  # the output, (q, d) as rows
    root = _root(P)
    cost = _cost_rows(root, X)
    if weights_update is None and compiled:
        # Fixed weights: the compiled loop, the same rules (imported here: numba is for
        # the processes that solve, not for every one that imports this module).
        from ._horn_kernels import iterate_fixed

        out = iterate_fixed(root, X, cost, _ALPHAS, _OMEGA_NEG, max_iterations=max_iterations,
                            step_tolerance=step_tolerance, min_progress=min_progress, patience=patience,
                            abandon_step=abandon_step, merge_tolerance=merge_tolerance)
        if out is not None:  # None: a singular step, which the NumPy form below solves by least squares
            Xk, ck, its, st, into = out
            return IterationResult(q=Xk[:, 0].copy(), d=Xk[:, 1].copy(), cost=ck, iterations=its, status=st,
                                   merged_into=into)
    converged = np.zeros(S, bool)  # the merge targets, kept beside the status strings
    iterations = np.zeros(S, int)
    status = np.full(S, "max_iterations", dtype=object)
    merged_into = np.full(S, -1)
    # The running starts are kept compact (Xa, ca, slow; ia their rows in the output) and
    # written out when they stop: the step is NumPy call overhead, not arithmetic, so
    # every call saved in the loop counts.
    ia = np.arange(S)
    Xa, ca = X.copy(), cost.copy()
    slow = np.zeros(S, int)
    tol = None if merge_tolerance is None else 1.0 - merge_tolerance
    tiny = np.finfo(float).tiny
    conv = targets = None  # converged starts, updated when one converges
    it = 0
    for it in range(1, max_iterations + 1):
        if weights_update is not None:
            root = _root(weights_update(Xa[:, 0], Xa[:, 1]))
            ca = _cost_rows(root, Xa)
        Xn, cn, found, step = _step(root, Xa, ca)
        progress = (ca - cn) / np.maximum(ca, tiny)
        Xa, ca = Xn, cn
        # No halved step helps (the limit of the arithmetic, §2B) or the step is negligible.
        done = ~found | (step < step_tolerance)
        slow = np.where((progress < min_progress) & (step > abandon_step), slow + 1, 0)
        stop = done | (slow >= patience)
        any_done = done.any()
        if any_done:
            fin = ia[done]
            converged[fin] = True
            X[fin] = Xa[done]
            conv = np.flatnonzero(converged)
            targets = X[conv].reshape(2 * conv.size, 4).T  # rows q, d of each merge target
        any_stop = any_done or stop.any()
        if tol is not None and conv is not None and not (any_stop and stop.all()):
            run = np.flatnonzero(~stop) if any_stop else slice(None)
            Xr = Xa[run]
            m, k = Xr.shape[0], conv.size
            # |cosines| of the q and d of each running start with those of each converged one
            near = (np.abs(Xr.reshape(2 * m, 4) @ targets) > tol).reshape(m, 2, k, 2)
            near = (near[:, 0, :, 0] & near[:, 1, :, 1]) | (near[:, 0, :, 1] & near[:, 1, :, 0])  # same or twisted
            joined = near.any(axis=1)
            if joined.any():
                run = np.arange(ia.size)[run]
                fin = ia[run[joined]]
                status[fin] = "merged"
                merged_into[fin] = conv[np.argmax(near[joined], axis=1)]
                stop[run[joined]] = True
                any_stop = True
        if any_stop:
            if any_done:
                status[ia[done]] = "converged"
            abandoned = stop & ~done & (slow >= patience)
            if abandoned.any():
                status[ia[abandoned]] = "abandoned"
            fin = ia[stop]
            X[fin], cost[fin], iterations[fin] = Xa[stop], ca[stop], it
            keep = ~stop
            ia, Xa, ca, slow = ia[keep], Xa[keep], ca[keep], slow[keep]
            if ia.size == 0:
                break
    X[ia], cost[ia], iterations[ia] = Xa, ca, it
    return IterationResult(q=X[:, 0].copy(), d=X[:, 1].copy(), cost=cost, iterations=iterations, status=status,
                           merged_into=merged_into)


# ---------------------------------------------------------------------------
# Starting values (§2C, §2D)


def rotation_group(name="icosahedral"):
    """Unit quaternions (``w >= 0`` half) of a finite rotation group (§2C, strategy 1).

    Parameters
    ----------
    name : {"tetrahedral", "octahedral", "icosahedral"}
        12, 24 or 60 rotations.

    Returns
    -------
    (G, 4) ndarray
    """
    elems = [np.eye(4)[i] * s for i in range(4) for s in (1, -1)]
    elems += [np.array(signs) / 2.0 for signs in itertools.product((1, -1), repeat=4)]
    if name == "octahedral":
        for i, j in itertools.combinations(range(4), 2):
            for si, sj in itertools.product((1, -1), repeat=2):
                v = np.zeros(4)
                v[i], v[j] = si, sj
                elems.append(v / np.sqrt(2.0))
    elif name == "icosahedral":
        phi = (1 + np.sqrt(5.0)) / 2
        base = np.array([0.0, 1.0, phi, 1 / phi]) / 2
        even = [p for p in itertools.permutations(range(4)) if _parity(p) == 0]
        for p in even:
            for signs in itertools.product((1, -1), repeat=3):
                v = base.copy()
                v[1:] *= signs
                elems.append(v[list(p)])
    elif name != "tetrahedral":
        raise ValueError(f"unknown rotation group {name!r}")
    g = quat.canonical(np.array(elems))
    return np.unique(np.round(g, 12), axis=0)


def _parity(perm):
    perm = list(perm)
    parity = 0
    for i in range(len(perm)):
        while perm[i] != i:
            j = perm[i]
            perm[i], perm[j] = perm[j], perm[i]
            parity ^= 1
    return parity


_LIFT, _OMEGA, _KERNEL = _generator_tables()
_RAY_PRODUCTS = _ray_product_map()
_OMEGA_NEG = -_OMEGA  # the step solves H c = g for -c


def hemisphere_quaternions(count):
    """Roughly even systematic samples of the unit hemisphere in 4-D (§2C, strategy 2).

    ``q = (cos a cos b cos g, cos a cos b sin g, cos a sin b, sin a)`` with ``a``
    sampled evenly in ``[0, pi/2]``, ``b`` at a rate proportional to ``cos a`` in
    ``[-pi/2, pi/2]``, and ``g`` at a rate proportional to ``cos a cos b`` in
    ``[-pi, pi)``, so that the samples have about equal spacing ``h`` (the
    metric is ``da^2 + cos^2 a db^2 + cos^2 a cos^2 b dg^2``). ``h`` is chosen so that
    about ``count`` samples result.

    Returns
    -------
    (M, 4) ndarray
        ``M`` is close to ``count`` (not exactly: the lattice is discrete).
    """
    def sample(h):
        out = []
        na = max(1, int(round((np.pi / 2) / h)))
        for a in (np.arange(na) + 0.5) * (np.pi / 2) / na:
            nb = max(1, int(round(np.pi * np.cos(a) / h)))
            for b in (np.arange(nb) + 0.5) * np.pi / nb - np.pi / 2:
                ng = max(1, int(round(2 * np.pi * np.cos(a) * np.cos(b) / h)))
                g = (np.arange(ng) + 0.5) * 2 * np.pi / ng - np.pi
                ca, cb = np.cos(a), np.cos(b)
                out.append(np.stack([ca * cb * np.cos(g), ca * cb * np.sin(g),
                                     np.full_like(g, ca * np.sin(b)), np.full_like(g, np.sin(a))], 1))
        return np.concatenate(out)

    # The hemisphere of S^3 has volume pi^2, so spacing h gives about pi^2 / h^3 samples.
    h = (np.pi**2 / max(count, 1)) ** (1 / 3)
    best = sample(h)
    for _ in range(20):
        if abs(len(best) - count) <= max(1, count // 20):
            break
        h *= (len(best) / count) ** (1 / 3)
        best = sample(h)
    return best


def random_quaternions(count, rng):
    """Uniformly distributed random unit quaternions with ``w >= 0`` (§2C, strategy 3)."""
    q = quat.normalize(rng.standard_normal((count, 4)))
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def best_fit_d(P, q):
    """The ``d`` that minimises ``sum w e^2`` for given ``q`` (§2D).

    The minimiser of ``d^T C(q) d`` subject to ``|d| = 1`` and ``q . d = 0``, with
    ``C(q) = sum w (M q)(M q)^T``: the eigenvector of the smallest eigenvalue of
    ``C`` on the complement of ``q``. The paper phrases it with the 3x3 matrix
    ``sum w c_i c_i^T`` of eq. 43 for ``b``; the two are the same problem under
    ``d = b q``.

    Parameters
    ----------
    P : (4, 4, 4, 4) ndarray
    q : (S, 4) ndarray

    Returns
    -------
    (S, 4) ndarray
    """
    C = (_contract(P, q) @ q[:, None, :, None])[..., 0]
    qq = q[:, :, None] * q[:, None, :]
    proj = np.eye(4) - qq
    shift = np.trace(C, axis1=1, axis2=2)[:, None, None] + 1.0
    # C restricted to the complement of q, with q's own direction pushed to the top
    # of the spectrum; the smallest eigenvector is then the constrained minimiser.
    C = proj @ C @ proj + shift * qq
    _, vecs = np.linalg.eigh(C)
    d = vecs[:, :, 0]
    d -= np.sum(d * q, 1, keepdims=True) * q
    return quat.normalize(d)


def random_d(q, rng):
    """A random unit quaternion orthogonal to each ``q`` (S, 4) (§2D, last paragraph)."""
    d = rng.standard_normal(q.shape)
    d -= np.sum(d * q, 1, keepdims=True) * q
    return quat.normalize(d)


def horn_weights_eq17(rays_left_rotated, rays_right, b, sigma_left, sigma_right, sigma0=1.0):
    """Weights of eq. 17, literally: ``w = |c|^2 s0^2 / ([c.(b x r)]^2 |l|^2 sl^2 + [c.(b x l')]^2 |r|^2 sr^2)``.

    ``c = l' x r``; ``sigma_left, sigma_right`` are the standard deviations of the
    ray directions (radians). Kept to check that the variance model used by the
    solver (``stereo_ro.solver``) agrees with the paper where the rays are coplanar;
    it is undefined (0/0) for rays without parallax, which the solver's model is not.
    """
    l = np.asarray(rays_left_rotated, float)
    r = np.asarray(rays_right, float)
    c = np.cross(l, r)
    num = np.sum(c * c, 1) * sigma0**2
    den = (np.sum(c * np.cross(b, r), 1) ** 2 * np.sum(l * l, 1) * np.asarray(sigma_left) ** 2
           + np.sum(c * np.cross(b, l), 1) ** 2 * np.sum(r * r, 1) * np.asarray(sigma_right) ** 2)
    return num / den
