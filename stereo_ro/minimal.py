"""Five ray pairs: every real solution of the coplanarity equations (Horn 1991, §3, Appendices B-C).

With exactly five ray pairs the coplanarity conditions can be met exactly. In Horn's
parameters they are, with the orthogonality of ``q`` and ``d`` (eq. 9),

    f_k(q, d) = d^T F_k q = 0,   k = 1..6,   F_k = M_k (k <= 5, eq. 8),  F_6 = I  (q . d = 0)

six *bilinear* equations in two sets of four homogeneous variables: each is linear in ``q``
for fixed ``d`` and linear in ``d`` for fixed ``q``. Their solutions are points of
``P^3 x P^3`` (the two scalings are free), and the 2-homogeneous Bezout number (Appendix B,
eq. B6 with n = m = 4) bounds them:

    C(6, 3) = 20   solutions (q, d), up to the two scalings (so up to the signs of q and d).

Facts used throughout (each checked numerically in ``tests/test_minimal.py``):

* Normalisation. A real solution with ``q . d = 0`` normalises to a valid one: scale ``q`` and
  ``d`` to unit length separately. Then ``b = d q*`` is a unit quaternion (``|b| = |d||q|``)
  whose scalar part is ``d . q = 0`` (eq. 40), i.e. a unit baseline (eq. 42). ``|q| = |d|`` is
  not an extra condition: it is the choice of the two free scalings.
* The q/d symmetry. Every ``F_k`` is symmetric, so ``f_k(q, d) = f_k(d, q)`` (§1B): solutions
  come as twisted pairs ``(q, d), (d, q)``. Both give the same essential matrix up to sign:
  ``R(d) = R_b(pi) R(q)`` and ``t -> -t``, and ``[-t]x R_b(pi) = [t]x`` for ``t = -b``. Hence
  at most 10 essential matrices, the classical bound.
* Counting. The bilinear system has real coefficients, so non-real solutions come in
  complex-conjugate pairs. For generic rays all 20 are isolated and non-singular: the number of
  real essential matrices is even (0, 2, ..., 10), the number of real solutions ``(q, d)`` up to
  sign is twice that, a multiple of 4 (§3: "these solutions generally come in groups of 4"),
  and each essential matrix has four physically distinct members ``(q, d), (q, -d), (d, q),
  (d, -q)`` (§1B). For every ray pair exactly one of the four puts the triangulated point in
  front of both cameras, so the four cheirality counts of an essential matrix sum to 5.

Three solvers return the same set (``docs/MINIMAL.md``: on 4000 seeded problems the
continuation and the closed form missed no root; the iteration, whose stopping rule is a
heuristic, missed a nearly double pair in one problem):

``method="iterate"``
    §2's iteration (eq. 28, unit weights) on ``sum e_i^2`` from many starts, all starts of all
    problems iterated together; every start that ends with ``sum e_i^2 < NEAR_COST`` is polished
    by Newton's method on the square system and kept if it solves it. The search is extended
    batch by batch (§2C) while a batch still finds a new essential matrix or their number is odd
    (it cannot be, for isolated roots).
``method="continuation"``
    Appendix C: the roots of a start system of products of random linear forms (Appendix B, one
    root per partition of the six equations into two sets of three) are tracked to the target
    along ``lambda f + c (1 - lambda) g``, with random linear patches for the two scalings,
    RK4 predictor, Newton corrector, adaptive steps and an end game at ``lambda = 1``. Path
    jumping shows as two paths ending at one non-singular root; those paths are tracked again
    with tighter tolerances (and a fresh start system if needed), optionally every path is
    tracked back to ``lambda = 0`` as a check. With ``symmetric=True`` (the default) the start
    system and patches are symmetric in ``q`` and ``d``, so the path from a partition and the
    path from its complement are exchanges of each other: 10 paths give all 20 roots (§3).
``method="eigen"``
    A closed-form hypothesis generator (not in the paper): the essential matrix is sought in the
    4-dimensional null space of the five epipolar constraints, and the ten cubic constraints
    ``det E = 0``, ``2 E E^T E - tr(E E^T) E = 0`` are solved as the eigenvalue problem of a
    10x10 action matrix (Stewenius, Engels and Nister 2006). Each root is converted to Horn's
    ``(q, d)`` and polished by the same Newton step, so the output is the same as above.

All three are batched over problems: ``rays_left, rays_right`` of shape ``(P, 5, 3)`` are solved
in one call (the robust estimator uses this as a hypothesis generator).

The math core: NumPy only (no OpenCV). Conversions between ``(q, d)`` and ``(R, t)`` go
through :func:`stereo_ro.geometry.pose_from_horn` and :func:`stereo_ro.geometry.horn_from_pose`.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np

from . import geometry, horn
from . import quaternion as quat
from .errors import InputError

__all__ = [
    "five_pair_solutions",
    "essential_candidates",
    "FivePairSolutions",
    "FivePairBatch",
    "bilinear_system",
    "bilinear_residuals",
    "polish",
    "essential_canonical",
    "METHODS",
    "MAX_SOLUTIONS",
]

METHODS = ("iterate", "continuation", "eigen")
#: The 2-homogeneous Bezout number of the five coplanarity equations and q . d = 0 (§3, eq. B6).
MAX_SOLUTIONS = 20
START_STRATEGIES = ("random", "group", "hemisphere")

# A returned solution satisfies every equation to this (the 1e-10).
RESIDUAL_TOL = 1e-10
# The five epipolar constraints are dependent when the fifth singular value of their 5x9
# matrix (unit rays) is below this fraction of the first: the solutions form a continuum.
RANK_TOL = 1e-9
# Two unit rays closer than this count as the same ray (repeated ray pairs).
SAME_RAY_TOL = 1e-9
# Rays related by one rotation to this (sum of squared distances) have no parallax.
NO_PARALLAX_TOL = 1e-18
# "iterate": a start that ended with sum e^2 below this is polished by Newton (whatever its status).
NEAR_COST = 1e-12
# Two solutions are the same when both their quaternion lines agree to this (sine of the angle).
SAME_ROOT_TOL = 1e-7
# A solution is non-singular when the smallest singular value of its 8x8 Jacobian
# (unit rays, unit quaternions) is above this.
SINGULAR_TOL = 1e-9


# ---------------------------------------------------------------------------
# Results


@dataclass
class FivePairSolutions:
    """Every real solution of one five-pair problem.

    ``K = 2 n_E`` solutions ``(q, d)`` up to sign, ordered in twisted pairs: solutions ``2j``
    and ``2j + 1`` are ``(q, d)`` and ``(d, q)`` (up to the sign of the second quaternion) and
    share the essential matrix ``E[j]``. Essential matrices with a member that puts more rays in
    front of both cameras come first.

    Attributes
    ----------
    status : str
        ``"ok"``: the method's completeness test passed (continuation: all 20 end points reached
        and distinct, twice as many real ones as essential matrices; eigen: one distinct root per
        real eigenvalue; iterate: §2C's stopping rule, a heuristic);
        ``"no_real_solution"``: the same, and no real root (the 20 roots are all complex);
        ``"degenerate"``: the input does not determine isolated solutions (repeated ray pairs,
        all rays in one plane through both centres, no parallax), nothing is returned;
        ``"incomplete"``: the solver could not establish that it found every solution (an
        odd number after the iteration's last start, unresolved path failures or jumps);
        the solutions returned are still valid.
    message : str
        One line saying why, for any status but ``"ok"``.
    q, d : (K, 4) ndarray
        Unit quaternions, ``q . d = 0``, ``q`` with ``w >= 0``; of the two signs of ``d`` (the
        baseline and its reverse) the one with more rays in front of both cameras.
    R : (K, 3, 3) ndarray
        ``R_right_from_left`` (``X_right = R @ X_left + t``).
    t : (K, 3) ndarray
        Unit ``t_right_from_left`` (Horn's ``b = -t``).
    residuals : (K, 5) ndarray
        Coplanarity errors ``e_i = d^T M_i q`` of the unit rays (eq. 8), at most ``1e-10``.
    in_front : (K, 5) ndarray of bool
        Ray pairs whose midpoint triangulation lies in front of both cameras.
    cheirality : (K,) ndarray of int
        ``in_front.sum(1)``.
    E : (n_E, 3, 3) ndarray
        Essential matrices ``[t]x R`` of unit Frobenius norm, sign fixed by
        :func:`essential_canonical`.
    member_cheirality : (n_E, 4) ndarray of int
        Cheirality counts of the four members ``(q, d), (q, -d), (d, q), (d, -q)`` of each
        essential matrix, with ``(q, d)`` solution ``2j``; each row sums to 5 for rays with
        parallax.
    sigma_min : (K,) ndarray
        Smallest singular value of the 8x8 Jacobian of the equations and the two
        normalisations at the solution (0 for a multiple or non-isolated root).
    info : dict
        Method-specific counts (paths, steps, jumps, retracks, starts, batches ...).
    """

    status: str
    message: str
    q: np.ndarray
    d: np.ndarray
    R: np.ndarray
    t: np.ndarray
    residuals: np.ndarray
    in_front: np.ndarray
    cheirality: np.ndarray
    E: np.ndarray
    member_cheirality: np.ndarray
    sigma_min: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def n_solutions(self):
        """Number of real solutions ``(q, d)`` up to sign (twice :attr:`n_essential`)."""
        return len(self.q)

    @property
    def n_essential(self):
        """Number of distinct real essential matrices."""
        return len(self.E)


@dataclass
class FivePairBatch:
    """Solutions of P five-pair problems, flattened over problems.

    Solution arrays have a leading axis over all solutions of all problems, and
    ``problem[k]`` says whose; essential-matrix arrays likewise with ``problem_E``.
    ``batch[p]`` is the :class:`FivePairSolutions` of problem ``p``.

    Attributes
    ----------
    problem : (K,) ndarray of int
    q, d, R, t, residuals, in_front, cheirality, sigma_min
        As in :class:`FivePairSolutions`, concatenated.
    problem_E : (n_E,) ndarray of int
    E, member_cheirality
        As in :class:`FivePairSolutions`, concatenated.
    status, message : (P,) ndarray of str
    info : list of dict
        Per problem.
    stats : dict
        ``method``, ``problems``, ``seconds`` and totals over the batch of the per-problem counts
        (continuation: paths tracked, steps, jumps, retracks ...; iterate: starts, iterations ...).
    """

    problem: np.ndarray
    q: np.ndarray
    d: np.ndarray
    R: np.ndarray
    t: np.ndarray
    residuals: np.ndarray
    in_front: np.ndarray
    cheirality: np.ndarray
    sigma_min: np.ndarray
    problem_E: np.ndarray
    E: np.ndarray
    member_cheirality: np.ndarray
    status: np.ndarray
    message: np.ndarray
    info: list
    stats: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.status)

    def __getitem__(self, p):
        p = int(p)
        if not -len(self) <= p < len(self):
            raise IndexError(p)
        p %= len(self)
        s = self.problem == p
        e = self.problem_E == p
        return FivePairSolutions(
            status=str(self.status[p]), message=str(self.message[p]), q=self.q[s], d=self.d[s],
            R=self.R[s], t=self.t[s], residuals=self.residuals[s], in_front=self.in_front[s],
            cheirality=self.cheirality[s], E=self.E[e], member_cheirality=self.member_cheirality[e],
            sigma_min=self.sigma_min[s], info=self.info[p],
        )

    def __iter__(self):
        return (self[p] for p in range(len(self)))

    @property
    def n_essential(self):
        """(P,) number of real essential matrices per problem."""
        return np.bincount(self.problem_E, minlength=len(self))


# ---------------------------------------------------------------------------
# The equations


def bilinear_system(rays_left, rays_right):
    """The six symmetric matrices ``F_k`` of ``f_k = d^T F_k q`` (eq. 8 and eq. 9).

    Parameters
    ----------
    rays_left, rays_right : (..., 5, 3) array_like
        Unit rays.

    Returns
    -------
    (..., 6, 4, 4) ndarray
        ``F[..., :5]`` are the coplanarity matrices ``M_i`` of :func:`stereo_ro.horn.coplanarity_matrices`,
        ``F[..., 5]`` is the identity (``q . d = 0``).
    """
    l = np.asarray(rays_left, dtype=np.float64)
    r = np.asarray(rays_right, dtype=np.float64)
    lead = l.shape[:-2]
    n = l.shape[-2]
    M = horn.coplanarity_matrices(l.reshape(-1, 3), r.reshape(-1, 3)).reshape(lead + (n, 4, 4))
    eye = np.broadcast_to(np.eye(4), lead + (1, 4, 4))
    return np.concatenate([M, eye], axis=-3)


def bilinear_residuals(F, q, d):
    """``f_k = d^T F_k q`` for ``F`` (..., 6, 4, 4) and ``q, d`` (..., 4); returns (..., 6)."""
    Fq = np.einsum("...kab,...b->...ka", F, q)
    return np.einsum("...ka,...a->...k", Fq, d)


def _square_system(F, q, d):
    """Residual (..., 8) and Jacobian (..., 8, 8) of the six equations and ``(|q|^2 - 1) / 2``,
    ``(|d|^2 - 1) / 2`` in the unknowns ``(q, d)``. ``F_k`` symmetric: the gradients of ``f_k``
    are ``F_k d`` in ``q`` and ``F_k q`` in ``d`` (eq. 31 as corrected in ``stereo_ro.horn``)."""
    Fq = np.einsum("...kab,...b->...ka", F, q)
    Fd = np.einsum("...kab,...b->...ka", F, d)
    shape = q.shape[:-1]
    res = np.empty(shape + (8,))
    res[..., :6] = np.einsum("...ka,...a->...k", Fq, d)
    res[..., 6] = 0.5 * (np.einsum("...a,...a->...", q, q) - 1.0)
    res[..., 7] = 0.5 * (np.einsum("...a,...a->...", d, d) - 1.0)
    J = np.zeros(shape + (8, 8))
    J[..., :6, :4] = Fd
    J[..., :6, 4:] = Fq
    J[..., 6, :4] = q
    J[..., 7, 4:] = d
    return res, J


def polish(F, q, d, iterations=4, conditioning=True):
    """Newton's method on the square real system: the six equations and ``|q| = |d| = 1``.

    Parameters
    ----------
    F : (K, 6, 4, 4) ndarray
        :func:`bilinear_system` of each solution's problem.
    q, d : (K, 4) ndarray
        Approximate solutions.
    iterations : int
    conditioning : bool
        Compute ``sigma_min`` (an SVD per solution); NaN otherwise.

    Returns
    -------
    q, d : (K, 4) ndarray
        Unit, orthogonal to rounding.
    residual : (K,) ndarray
        Largest ``|f_k|`` at the result.
    sigma_min : (K,) ndarray
        Smallest singular value of the Jacobian at the result.
    converged : (K,) ndarray of bool
        The last Newton step was below 1e-9 (at a root to about ``1e-16 / sigma_min``).
    """
    q = np.array(q, dtype=np.float64)
    d = np.array(d, dtype=np.float64)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    step = np.full(len(q), np.inf)
    for _ in range(iterations):
        res, J = _square_system(F, q, d)
        dx = _solve_or_lstsq(J, res)
        step = np.linalg.norm(dx, axis=-1)
        q = q - dx[:, :4]
        d = d - dx[:, 4:]
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
    res, J = _square_system(F, q, d)
    if conditioning and len(q):
        sigma = np.linalg.svd(J, compute_uv=False)[:, -1]
    else:
        sigma = np.full(len(q), np.nan)
    residual = np.max(np.abs(res[:, :6]), axis=1) if len(q) else np.zeros(0)
    return q, d, residual, sigma, step < 1e-9


def _solve_or_lstsq(A, b):
    """Batched ``A x = b`` (``b`` is (K, n)); least squares (pseudo-inverse) when any ``A`` is singular."""
    if len(A) == 0:
        return np.zeros(b.shape, dtype=np.result_type(A, b))
    try:
        return np.linalg.solve(A, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return np.einsum("kij,kj->ki", np.linalg.pinv(A), b)


def essential_canonical(E):
    """Essential matrices scaled to unit Frobenius norm, with the entry of largest magnitude positive.

    Parameters
    ----------
    E : (..., 3, 3) array_like

    Returns
    -------
    (..., 3, 3) ndarray
        Equal for ``E`` and ``-c E`` (any ``c > 0``), so sets of them can be compared directly.
    """
    E = np.asarray(E, dtype=np.float64)
    flat = E.reshape(E.shape[:-2] + (9,))
    flat = flat / np.linalg.norm(flat, axis=-1, keepdims=True)
    big = np.take_along_axis(flat, np.argmax(np.abs(flat), axis=-1)[..., None], axis=-1)
    return (flat * np.sign(big)).reshape(E.shape)


# ---------------------------------------------------------------------------
# Input and degeneracy


def _check_input(rays_left, rays_right):
    """Unit rays (P, 5, 3) and whether the input was a single problem."""
    arrays = []
    for name, rays in (("rays_left", rays_left), ("rays_right", rays_right)):
        try:
            a = np.asarray(rays, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{name}: not a numeric array ({exc})") from None
        if a.ndim not in (2, 3) or a.shape[-2:] != (5, 3):
            raise InputError(f"{name}: expected shape (5, 3) or (P, 5, 3), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise InputError(f"{name}: contains NaN or inf")
        norm = np.linalg.norm(a, axis=-1, keepdims=True)
        if np.any(norm <= 1e-300):
            raise InputError(f"{name}: zero-length ray(s)")
        arrays.append(a / norm)
    l, r = arrays
    if l.shape != r.shape:
        raise InputError(f"rays_left and rays_right differ in shape ({l.shape} != {r.shape})")
    single = l.ndim == 2
    if single:
        l, r = l[None], r[None]
    return l, r, single


def _degeneracy(l, r):
    """Per problem: None, or a one-line reason why the five pairs have no isolated solutions.

    * A repeated ray pair leaves four constraints: a one-parameter family of solutions.
    * Rank below 5 of the five epipolar constraints ``r_i^T E l_i = 0`` on the 9 entries of
      ``E`` (all rays in one plane through both centres makes it rank 4 or less): the
      solutions are not isolated either.
    * No parallax: ``r_i = R l_i`` for one rotation, every baseline fits the rotation.
    """
    P = len(l)
    reasons = [None] * P
    # repeated pairs
    dl = np.linalg.norm(l[:, :, None] - l[:, None], axis=-1)
    dr = np.linalg.norm(r[:, :, None] - r[:, None], axis=-1)
    same = (dl < SAME_RAY_TOL) & (dr < SAME_RAY_TOL)
    same &= ~np.eye(5, dtype=bool)
    # rank of the epipolar constraints
    A = (r[:, :, :, None] * l[:, :, None, :]).reshape(P, 5, 9)
    sv = np.linalg.svd(A, compute_uv=False)
    rank_ratio = sv[:, 4] / np.maximum(sv[:, 0], 1e-300)
    # no parallax: the best rotation (Kabsch) maps every left ray onto its right ray
    H = np.einsum("pni,pnj->pij", r, l)
    U, _, Vt = np.linalg.svd(H)
    D = np.ones((P, 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    Rk = U @ (D[:, :, None] * Vt)
    misfit = np.sum((r - np.einsum("pij,pnj->pni", Rk, l)) ** 2, axis=(1, 2))
    for p in range(P):
        if same[p].any():
            i, j = np.argwhere(np.triu(same[p]))[0]
            reasons[p] = (f"ray pairs {i} and {j} are the same: four constraints leave a "
                          "one-parameter family of solutions")
        elif misfit[p] < NO_PARALLAX_TOL:
            reasons[p] = ("no parallax: r_i = R l_i for one rotation R (pure rotation), "
                          "the baseline is undetermined")
        elif rank_ratio[p] < RANK_TOL:
            reasons[p] = (f"the five epipolar constraints are dependent (rank < 5, "
                          f"sigma_5/sigma_1 = {rank_ratio[p]:.1e}): e.g. all rays in one plane "
                          "through both centres; the solutions are not isolated")
    return reasons


# ---------------------------------------------------------------------------
# Continuation (Appendix B, Appendix C)


@dataclass
class _StartSystem:
    """``g_k(q, d) = (alpha_k . q)(beta_k . d)``, patches ``a . q = 1``, ``b . d = 1`` (Appendix C).

    ``partitions[j]`` is the set ``S`` of three equations whose ``q`` factor vanishes at start
    root ``j`` (the other three vanish through their ``d`` factor, eq. B5); ``x0[j]`` is that
    root. Symmetric systems have ``beta = alpha`` and ``b = a``.
    """

    alpha: np.ndarray
    beta: np.ndarray
    a: np.ndarray
    b: np.ndarray
    gamma: complex
    partitions: np.ndarray
    x0: np.ndarray
    symmetric: bool


def _crandn(rng, *shape):
    return (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) / np.sqrt(2.0)


def _start_system(rng, symmetric):
    """Random start system and its roots, one per partition of the six equations (eq. B6)."""
    alpha = _crandn(rng, 6, 4)
    a = _crandn(rng, 4)
    if symmetric:
        beta, b = alpha, a
    else:
        beta, b = _crandn(rng, 6, 4), _crandn(rng, 4)
    gamma = np.exp(2j * np.pi * rng.uniform())
    parts = [S for S in itertools.combinations(range(6), 3) if not symmetric or 0 in S]
    e4 = np.array([0, 0, 0, 1.0])
    x0 = []
    for S in parts:
        Sc = [k for k in range(6) if k not in S]
        q = np.linalg.solve(np.vstack([alpha[list(S)], a]), e4)   # alpha_k . q = 0 (k in S), a . q = 1
        d = np.linalg.solve(np.vstack([beta[Sc], b]), e4)         # beta_k . d = 0 (k not in S), b . d = 1
        x0.append(np.concatenate([q, d]))
    return _StartSystem(alpha, beta, a, b, complex(gamma), np.array(parts), np.array(x0), symmetric)


def _homotopy(Fp, st, x, t, gamma, want_t=False):
    """``h = t f + (1 - t) gamma g`` and the two patches (Appendix C), batched over paths.

    Parameters
    ----------
    Fp : (K, 6, 4, 4) complex ndarray
        Target matrices of each path's problem.
    x : (K, 8) complex ndarray
        ``(q, d)``.
    t : (K,) float ndarray
    gamma : (K,) complex ndarray

    Returns
    -------
    H : (K, 8), J : (K, 8, 8) = dH/dx, and dH/dt (K, 8) when ``want_t``.
    """
    q, d = x[:, :4], x[:, 4:]
    K = len(x)
    Y = Fp.reshape(K, 24, 4) @ np.stack([q, d], axis=-1)  # F_k q and F_k d in one product
    Fq = Y[:, :, 0].reshape(K, 6, 4)
    Fd = Y[:, :, 1].reshape(K, 6, 4)
    f = np.sum(Fq * d[:, None, :], axis=2)
    aq = q @ st.alpha.T
    bd = d @ st.beta.T
    g = aq * bd
    tt = t[:, None]
    cg = (1.0 - tt) * gamma[:, None]
    H = np.empty((K, 8), dtype=complex)
    H[:, :6] = tt * f + cg * g
    H[:, 6] = q @ st.a - 1.0
    H[:, 7] = d @ st.b - 1.0
    J = np.zeros((K, 8, 8), dtype=complex)
    J[:, :6, :4] = tt[:, :, None] * Fd + (cg * bd)[:, :, None] * st.alpha
    J[:, :6, 4:] = tt[:, :, None] * Fq + (cg * aq)[:, :, None] * st.beta
    J[:, 6, :4] = st.a
    J[:, 7, 4:] = st.b
    if not want_t:
        return H, J
    Ht = np.zeros((K, 8), dtype=complex)
    Ht[:, :6] = f - gamma[:, None] * g
    return H, J, Ht


def _tangent(Fp, st, x, t, gamma):
    """``dx/dt = -J^-1 dh/dt`` (eq. C1)."""
    _, J, Ht = _homotopy(Fp, st, x, t, gamma, want_t=True)
    return -_solve_or_lstsq(J, Ht)


@dataclass
class _TrackOptions:
    h0: float = 0.05          # first step in lambda
    h_max: float = 0.25       # longest step
    h_min: float = 1e-9       # a path whose step falls below this has failed
    predict_tol: float = 1e-2  # largest first Newton correction (relative to |x|) of an accepted step
    correct_tol: float = 1e-9  # the corrector has converged (relative; the end point is refined later)
    corrector_iterations: int = 3
    end_zone: float = 0.05    # end game: within this of the end, the step is at most ...
    end_h_max: float = 0.01   # ... this, and the corrector has converged at ...
    end_correct_tol: float = 1e-7  # ... this (roots close together are ill-conditioned: eps cond(J))
    end_stall: float = 1e-6   # a path stalled this close to the end is finished by Newton there
    max_steps: int = 2000

    def tighter(self, factor):
        return _TrackOptions(self.h0 / factor, self.h_max / factor, self.h_min, self.predict_tol / factor**2,
                             self.correct_tol, self.corrector_iterations, self.end_zone,
                             self.end_h_max / factor, self.end_correct_tol, self.end_stall,
                             self.max_steps * int(factor))


def _track(Fp, st, x0, gamma, t_from, t_to, opts):
    """Track paths of ``h(x, t) = 0`` from ``t_from`` to ``t_to`` (0 -> 1, or 1 -> 0 to check).

    Predictor: classical Runge-Kutta on eq. C1. Corrector: Newton at the new ``t`` (eq. C2).
    A step is accepted when the first correction is below ``predict_tol |x|`` (the prediction
    stayed close to its own path: the main guard against jumping to a nearby one), the
    corrections contract, and the last is below ``correct_tol |x|``; the step then grows
    (doubling when the first correction was tiny), otherwise it is halved.

    End game: within ``end_zone`` of the end the step is capped by ``end_h_max`` (roots of the
    target can lie close together, and paths converge there) and the corrector only has to reach
    ``end_correct_tol`` (next to a nearly double root the attainable accuracy is about
    ``eps cond(J)``); a path that stalls within ``end_stall`` of the end is finished by Newton's
    method at the end itself (:func:`_endpoint_newton`), and its end point is then judged like any
    other (conditioning, duplicates, residual of the polished real root).

    Returns
    -------
    x : (K, 8) complex ndarray
        At ``t`` (for a path finished by the end game, the last point before ``t_to``).
    ok : (K,) bool
        Reached ``t_to`` (or stalled within ``end_stall`` of it).
    t : (K,) float
        Where each path stopped.
    steps : (K,) int
    """
    K = len(x0)
    x = np.array(x0, dtype=complex)
    sgn = 1.0 if t_to > t_from else -1.0
    t = np.full(K, float(t_from))
    h = np.full(K, opts.h0)
    steps = np.zeros(K, int)
    ok = np.zeros(K, bool)
    tangent = np.zeros((K, 8), dtype=complex)  # dx/dt at the current point, kept across rejected steps
    known = np.zeros(K, bool)
    active = np.arange(K)
    while active.size:
        ia = active
        xa, ta = x[ia], t[ia]
        remaining = np.abs(t_to - ta)
        hmax = np.where(remaining <= opts.end_zone, opts.end_h_max, opts.h_max)
        ha = np.minimum(np.minimum(h[ia], hmax), remaining)
        dt = sgn * ha
        tn = np.where(ha >= remaining, t_to, ta + dt)
        Fa, ga = Fp[ia], gamma[ia]
        # RK4 predictor on dx/dt = -J^-1 dh/dt
        need = ~known[ia]
        if need.any():
            tangent[ia[need]] = _tangent(Fa[need], st, xa[need], ta[need], ga[need])
            known[ia[need]] = True
        k1 = tangent[ia]
        k2 = _tangent(Fa, st, xa + (0.5 * dt)[:, None] * k1, ta + 0.5 * dt, ga)
        k3 = _tangent(Fa, st, xa + (0.5 * dt)[:, None] * k2, ta + 0.5 * dt, ga)
        k4 = _tangent(Fa, st, xa + dt[:, None] * k3, tn, ga)
        xp = xa + (dt / 6.0)[:, None] * (k1 + 2 * k2 + 2 * k3 + k4)
        # Newton corrector at tn
        scale = np.linalg.norm(xp, axis=1)
        first = last = None
        good = np.isfinite(xp).all(axis=1)
        xc = np.where(good[:, None], xp, 0)
        contract = np.ones(len(ia), bool)
        for it in range(opts.corrector_iterations):
            H, J = _homotopy(Fa, st, xc, tn, ga)
            dx = _solve_or_lstsq(J, H)
            xc = xc - dx
            n = np.linalg.norm(dx, axis=1) / np.maximum(scale, 1e-300)
            if it == 0:
                first = n
            else:
                contract &= (n <= 0.5 * last) | (n < 1e-12)
            last = n
        tol = np.where(remaining <= opts.end_zone, opts.end_correct_tol, opts.correct_tol)
        good &= np.isfinite(xc).all(axis=1) & (first < opts.predict_tol) & contract & (last < tol)
        steps[ia] += 1
        # accept
        acc = ia[good]
        x[acc] = xc[good]
        t[acc] = tn[good]
        known[acc] = False
        grow = np.where(first[good] < 0.01 * opts.predict_tol, 2.0, 1.25)
        h[acc] = np.minimum(ha[good] * grow, opts.h_max)
        # reject
        rej = ia[~good]
        h[rej] = ha[~good] * 0.5
        arrived = good & (tn == t_to)
        failed = (~good & (h[ia] < opts.h_min)) | (steps[ia] >= opts.max_steps)
        # End game: a path that stalls within end_stall of the end (Newton cannot reach the
        # tolerance next to a nearly double root) is finished by Newton at the end itself; the
        # end point is then checked like any other (conditioning, duplicates, residual).
        stalled = failed & (np.abs(t_to - t[ia]) < opts.end_stall)
        arrived |= stalled
        failed &= ~stalled
        ok[ia[arrived]] = True
        active = ia[~(arrived | failed)]
    return x, ok, t, steps


def _unit_lines(v):
    """Complex vectors (..., 4) scaled to unit Hermitian norm."""
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _same_lines(u, v):
    """``sin`` of the angle between the complex lines of unit ``u`` (..., n, 4) and ``v`` (..., m, 4): (..., n, m)."""
    c = np.abs(np.einsum("...ia,...ja->...ij", u.conj(), v))
    return np.sqrt(np.maximum(1.0 - np.minimum(c, 1.0) ** 2, 0.0))


def _real_part(u):
    """Rotate the phase of the complex unit vectors ``u`` (K, 4) so their largest entry is real
    positive; return the real vectors and the norm of the imaginary part that remains."""
    j = np.argmax(np.abs(u), axis=1)
    ph = u[np.arange(len(u)), j]
    w = u * (np.abs(ph) / ph)[:, None]
    return w.real, np.linalg.norm(w.imag, axis=1)


def _duplicates(endpoints, valid):
    """Per problem, endpoints that coincide with another endpoint of the same problem.

    Parameters
    ----------
    endpoints : (P, n, 8) complex ndarray
    valid : (P, n) bool

    Returns
    -------
    (P, n) bool
    """
    uq = _unit_lines(endpoints[..., :4])
    ud = _unit_lines(endpoints[..., 4:])
    same = (_same_lines(uq, uq) < SAME_ROOT_TOL) & (_same_lines(ud, ud) < SAME_ROOT_TOL)
    n = endpoints.shape[1]
    same &= ~np.eye(n, dtype=bool)
    same &= valid[:, :, None] & valid[:, None, :]
    return same.any(axis=2)


def _endpoint_newton(Fp, st, x, iterations=20):
    """Newton at ``lambda = 1`` on the target in patch coordinates, per path until the step is at
    rounding level (next to a nearly double root Newton needs several steps before it converges
    quadratically); and the reciprocal condition number of the Jacobian there."""
    K = len(x)
    x = np.array(x, dtype=complex)
    if K == 0:
        return x, np.zeros(0)
    gamma = np.ones(K, dtype=complex)
    ia = np.arange(K)
    for _ in range(iterations):
        H, J = _homotopy(Fp[ia], st, x[ia], np.ones(len(ia)), gamma[ia])
        dx = _solve_or_lstsq(J, H)
        n = np.linalg.norm(dx, axis=1) / np.linalg.norm(x[ia], axis=1)
        move = np.isfinite(n) & (n < 1e-2)  # a Newton step from a tracked end point is small
        x[ia[move]] -= dx[move]
        ia = ia[move & (n > 1e-14)]  # converged to rounding level
        if ia.size == 0:
            break
    H, J = _homotopy(Fp, st, x, np.ones(K), gamma)
    sv = np.linalg.svd(J, compute_uv=False)
    return x, sv[:, -1] / sv[:, 0]


def _solve_continuation(F, rng, *, symmetric=True, reverse_check=False, max_retracks=2, options=None):
    """All 20 roots of every problem by continuation; the real ones as candidates.

    Returns
    -------
    cand_pid, cand_q, cand_d : candidate real solutions (unpolished) with their problem
    complete : (P,) bool
        All 20 endpoints reached, distinct or multiple roots, no unresolved jump.
    info : list of dict
    """
    P = len(F)
    opts = options or _TrackOptions()
    Fc = F.astype(complex)
    st = _start_system(rng, symmetric)
    n_track = len(st.x0)
    pid = np.repeat(np.arange(P), n_track)
    sidx = np.tile(np.arange(n_track), P)
    gamma = np.full(P * n_track, st.gamma)
    x, ok, _, steps = _track(Fc[pid], st, st.x0[sidx], gamma, 0.0, 1.0, opts)
    x, cond = _endpoint_newton(Fc[pid], st, x)
    X = x.reshape(P, n_track, 8)
    OK = ok.reshape(P, n_track)
    COND = cond.reshape(P, n_track)
    STEPS = steps.reshape(P, n_track).copy()
    info = [dict(method="continuation", symmetric=symmetric, paths_tracked=n_track, steps=0,
                 failed_paths=0, path_jumps=0, reverse_mismatches=0, retracks=0, restarts=0,
                 singular_endpoints=0, real_endpoints=0) for _ in range(P)]
    for p in range(P):
        info[p]["failed_paths"] = int(np.sum(~OK[p]))

    def all_endpoints(X, OK, COND):
        if symmetric:  # the path from the complement of a partition is the exchange (d, q)
            Xs = np.concatenate([X[..., 4:], X[..., :4]], axis=-1)
            return (np.concatenate([X, Xs], axis=1), np.concatenate([OK, OK], axis=1),
                    np.concatenate([COND, COND], axis=1))
        return X, OK, COND

    def trouble(X, OK, COND):
        Xa, OKa, Ca = all_endpoints(X, OK, COND)
        regular = OKa & (Ca > SINGULAR_TOL)
        dup = _duplicates(Xa, OKa) & regular  # two paths at one non-singular root: a jump
        bad = dup | ~OKa
        if symmetric:
            bad = bad[:, :n_track] | bad[:, n_track:]
        return bad, dup

    if reverse_check:
        # Appendix C: track every endpoint back to lambda = 0; it must return to its start root.
        idx = np.flatnonzero(OK.ravel())
        xb, okb, _, sb = _track(Fc[pid[idx]], st, X.reshape(-1, 8)[idx], gamma[idx], 1.0, 0.0, opts)
        home = st.x0[sidx[idx]]
        miss = ~okb | (np.linalg.norm(xb - home, axis=1) > 1e-6 * np.linalg.norm(home, axis=1))
        flat_bad = np.zeros(P * n_track, bool)
        flat_bad[idx[miss]] = True
        STEPS.ravel()[idx] += sb
        for p in np.unique(pid[idx[miss]]):
            info[p]["reverse_mismatches"] += int(np.sum(flat_bad.reshape(P, n_track)[p]))
        OK = OK & ~flat_bad.reshape(P, n_track)  # retrack those

    for round_ in range(max_retracks + 1):
        bad, dup = trouble(X, OK, COND)
        for p in np.flatnonzero(dup.any(axis=1)):
            info[p]["path_jumps"] += int(np.sum(dup[p])) // 2 or 1
        if not bad.any() or round_ == max_retracks:
            break
        # Retrack the paths involved with tighter tolerances; in the last round every path
        # of a troubled problem, from a fresh random start system.
        factor = 2.0 ** (round_ + 1)
        o = opts.tighter(factor)
        if round_ < max_retracks - 1:
            pp, jj = np.nonzero(bad)
            x2, ok2, _, s2 = _track(Fc[pp], st, st.x0[jj], np.full(len(pp), st.gamma), 0.0, 1.0, o)
            x2, c2 = _endpoint_newton(Fc[pp], st, x2)
            X[pp, jj], OK[pp, jj], COND[pp, jj] = x2, ok2, c2
            STEPS[pp, jj] += s2
            for p in np.unique(pp):
                info[p]["retracks"] += int(np.sum(pp == p))
        else:
            probs = np.flatnonzero(bad.any(axis=1))
            st2 = _start_system(rng, symmetric)
            pp = np.repeat(probs, n_track)
            jj = np.tile(np.arange(n_track), len(probs))
            x2, ok2, _, s2 = _track(Fc[pp], st2, st2.x0[jj], np.full(len(pp), st2.gamma), 0.0, 1.0, o)
            # Endpoints are roots of the target: the patch of st2 only rescales them.
            x2, c2 = _endpoint_newton(Fc[pp], st2, x2)
            X[pp, jj], OK[pp, jj], COND[pp, jj] = x2, ok2, c2
            STEPS[pp, jj] += s2
            for p in probs:
                info[p]["restarts"] += 1
                info[p]["retracks"] += n_track

    Xa, OKa, Ca = all_endpoints(X, OK, COND)
    bad, _ = trouble(X, OK, COND)
    complete = ~bad.any(axis=1)
    # Real endpoints: both lines real up to a complex factor.
    flat = Xa.reshape(-1, 8)
    qr, iq = _real_part(_unit_lines(flat[:, :4]))
    dr, idd = _real_part(_unit_lines(flat[:, 4:]))
    real = OKa.ravel() & (iq < 1e-6) & (idd < 1e-6)
    cand = np.flatnonzero(real)
    cpid = cand // Xa.shape[1]
    for p in range(P):
        info[p]["steps"] = int(STEPS[p].sum())
        info[p]["singular_endpoints"] = int(np.sum(OKa[p] & (Ca[p] <= SINGULAR_TOL)))
        info[p]["real_endpoints"] = int(np.sum(cpid == p))
        info[p]["endpoints"] = int(np.sum(OKa[p]))
    return cpid, qr[cand], dr[cand], complete, info


# ---------------------------------------------------------------------------
# The iteration of §2 (unit weights), batched over problems and starts


def _cost(Mp, q, d):
    """``sum_i e_i^2`` (eq. 15, unit weights) for per-path ``Mp`` (K, 5, 4, 4) and ``q, d`` (K, H, 4)."""
    K, H = q.shape[:2]
    Mq = (Mp.reshape(K, 20, 4) @ np.swapaxes(q, 1, 2)).reshape(K, 5, 4, H)
    e = np.einsum("kha,knah->khn", d, Mq)
    return np.sum(e * e, axis=-1)


HALVINGS = 8


def _iterate_paths(Mp, q, d, *, max_iterations=60, step_tolerance=1e-12, zero_cost=1e-28,
                   min_progress=0.05, patience=2, abandon_step=1e-3):
    """Horn's iteration (eq. 28, §2A-B) for K paths, each with its own problem's ``M_i``.

    The same scheme as :func:`stereo_ro.horn.iterate` (bordered system, eq. 35-36
    re-orthogonalisation by :func:`stereo_ro.horn.orthogonalize`, step halving, abandonment),
    with the normal blocks of eq. 25-26 summed over the five rays of each path's problem
    instead of contracted from one moment matrix. With five rays the minima of zero error are
    the solutions, and there the Gauss-Newton step is Newton's: convergence is quadratic.

    Returns
    -------
    q, d : (K, 4) ndarray
    cost : (K,) ndarray
    status : (K,) ndarray of int
        1 converged, 2 abandoned, 3 out of iterations.
    iterations : (K,) ndarray of int
    """
    q, d = horn.orthogonalize(np.asarray(q, float), np.asarray(d, float))
    K = len(q)
    cost = _cost(Mp, q[:, None], d[:, None])[:, 0]
    status = np.full(K, 3)
    slow = np.zeros(K, int)
    iterations = np.zeros(K, int)
    alpha = 0.5 ** np.arange(HALVINGS)
    ia = np.flatnonzero(cost >= zero_cost)
    status[cost < zero_cost] = 1
    for _ in range(max_iterations):
        if ia.size == 0:
            break
        qa, da, ca, Ma = q[ia], d[ia], cost[ia], Mp[ia]
        n = len(ia)
        Y = Ma.reshape(n, 20, 4) @ np.stack([da, qa], axis=2)
        gq = Y[:, :, 0].reshape(n, 5, 4)  # gradient of e_i in q: M_i d (eq. 31)
        gd = Y[:, :, 1].reshape(n, 5, 4)  # gradient of e_i in d: M_i q
        e = np.sum(gd * da[:, None, :], axis=2)
        G = np.concatenate([gq, gd], axis=2)
        N = np.swapaxes(G, 1, 2) @ G  # [[A, B], [B^T, C]] of eq. 25
        A, B, C = N[:, :4, :4], N[:, :4, 4:], N[:, 4:, 4:]
        st = (np.swapaxes(G, 1, 2) @ e[:, :, None])[:, :, 0]  # s, t of eq. 26
        s, t = st[:, :4], st[:, 4:]
        Kb, rhs = horn.bordered_system(A, B, C, s, t, qa, da)  # eq. 28
        sol = _solve_or_lstsq(Kb, rhs)
        dq, dd = sol[:, :4], sol[:, 4:8]
        length = np.linalg.norm(sol[:, :8], axis=1)
        # Full step and its halvings, all evaluated at once (§2B).
        qc, dc = horn.orthogonalize(qa[:, None] + alpha[:, None] * dq[:, None],
                                    da[:, None] + alpha[:, None] * dd[:, None])
        cc = _cost(Ma, qc, dc)
        better = cc < ca[:, None]
        found = better.any(axis=1)
        k = np.argmax(better, axis=1)
        rows = np.arange(len(ia))
        qn = np.where(found[:, None], qc[rows, k], qa)
        dn = np.where(found[:, None], dc[rows, k], da)
        cn = np.where(found, cc[rows, k], ca)
        step = np.where(found, alpha[k] * length, 0.0)
        iterations[ia] += 1
        progress = (ca - cn) / np.maximum(ca, np.finfo(float).tiny)
        q[ia], d[ia], cost[ia] = qn, dn, cn
        done = ~found | (step < step_tolerance) | (cn < zero_cost)
        slow[ia] = np.where((progress < min_progress) & (step > abandon_step), slow[ia] + 1, 0)
        gave_up = ~done & (slow[ia] >= patience)
        status[ia[done]] = 1
        status[ia[gave_up]] = 2
        ia = ia[~(done | gave_up)]
    return q, d, cost, status, iterations


def _start_quaternions(strategy, count, batch, rng):
    """Starting rotations of one batch (§2C): random, a rotation group, or the hemisphere sampling;
    later batches of the systematic strategies are the same pattern turned at random."""
    if strategy == "random":
        return horn.random_quaternions(count, rng)
    base = horn.rotation_group("icosahedral") if strategy == "group" else horn.hemisphere_quaternions(count)
    if batch == 0:
        return base
    return quat.canonical(quat.multiply(base, horn.random_quaternions(1, rng)[0]))


def _best_fit_d(Mp, q):
    """§2D: the unit ``d`` orthogonal to ``q`` minimising ``sum e^2`` (``d^T C(q) d``), per path."""
    g = np.einsum("knab,kb->kna", Mp, q)
    C = np.einsum("kna,knb->kab", g, g)
    qq = q[:, :, None] * q[:, None, :]
    proj = np.eye(4) - qq
    shift = np.trace(C, axis1=1, axis2=2)[:, None, None] + 1.0
    _, vecs = np.linalg.eigh(proj @ C @ proj + shift * qq)
    d = vecs[:, :, 0]
    d -= np.sum(d * q, 1, keepdims=True) * q
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _solve_iterate(F, rng, *, starts, start_strategy, start_d, max_starts, min_batches):
    """Multi-start iteration for every problem, extended batch by batch (§2C).

    A problem gets another batch while fewer than ``min_batches`` batches have run, or the last
    batch (after the first) found a new essential matrix, or their number is odd (real solutions
    come in groups of four, module docstring), up to ``max_starts`` starts.

    Returns
    -------
    cand_pid, cand_q, cand_d : polished, unique solutions (one member per essential matrix)
    complete : (P,) bool
        The stopping rule was met before ``max_starts``.
    info : list of dict
    """
    P = len(F)
    M = F[:, :5]
    sol_pid = np.zeros(0, int)
    sol_q = np.zeros((0, 4))
    sol_d = np.zeros((0, 4))
    info = [dict(method="iterate", start_strategy=start_strategy, start_d=start_d, starts=0, batches=0,
                 converged=0, abandoned=0, solved_starts=0, local_minima=0, iterations=0) for _ in range(P)]
    active = np.arange(P)
    complete = np.zeros(P, bool)
    batch = 0
    while active.size:
        q0 = _start_quaternions(start_strategy, starts, batch, rng)
        S = len(q0)
        pid = np.repeat(active, S)
        qs = np.tile(q0, (len(active), 1))
        Mp = M[pid]
        ds = _best_fit_d(Mp, qs) if start_d == "best_fit" else horn.random_d(qs, rng)
        q, d, cost, status, its = _iterate_paths(Mp, qs, ds)
        near = cost < NEAR_COST
        qp, dp, res, _, conv = polish(F[pid[near]], q[near], d[near], conditioning=False)
        good = conv & (res < RESIDUAL_TOL)
        n_before = np.bincount(sol_pid, minlength=P)  # already distinct
        sol_pid = np.concatenate([sol_pid, pid[near][good]])
        sol_q = np.concatenate([sol_q, qp[good]])
        sol_d = np.concatenate([sol_d, dp[good]])
        keep = _unique(sol_pid, sol_q, sol_d, P)
        sol_pid, sol_q, sol_d = sol_pid[keep], sol_q[keep], sol_d[keep]
        n_after = np.bincount(sol_pid, minlength=P)
        for j, p in enumerate(active):
            sl = slice(j * S, (j + 1) * S)
            inf = info[p]
            inf["starts"] += S
            inf["batches"] += 1
            inf["converged"] += int(np.sum(status[sl] == 1))
            inf["abandoned"] += int(np.sum(status[sl] == 2))
            inf["iterations"] += int(np.sum(its[sl]))
            inf["local_minima"] += int(np.sum((status[sl] == 1) & (cost[sl] >= NEAR_COST)))
        solved = np.bincount(pid[near][good], minlength=P)
        for p in active:
            info[p]["solved_starts"] += int(solved[p])
        batch += 1
        # a new essential matrix in a batch after the first: the search has not settled (§2C)
        new = (n_after[active] > n_before[active]) & (batch > 1)
        more = (batch < min_batches) | new | (n_after[active] % 2 == 1)
        room = np.array([info[p]["starts"] + S <= max_starts for p in active], bool)
        complete[active[~more]] = True
        active = active[more & room]
    return sol_pid, sol_q, sol_d, complete, info


# ---------------------------------------------------------------------------
# Unique solutions and the result arrays


def _essential_of(q, d):
    R, t = geometry.pose_from_horn(q, d)
    return essential_canonical(geometry.essential_matrix(R, t))


def _unique(pid, q, d, P):
    """Indices of the first solution of each distinct essential matrix, per problem (a twisted
    pair and sign changes are one).

    Sorted by problem and a random projection of the canonical ``E``, copies of one root are
    adjacent (distinct roots would need projections equal to ~1e-12); each is compared with its
    predecessor.
    """
    if len(pid) == 0:
        return np.zeros(0, int)
    E = _essential_of(q, d).reshape(-1, 9)
    key = E @ np.array([0.5773, 0.3141, 0.2718, 0.1414, 0.1732, 0.2236, 0.4142, 0.6180, 0.1618])
    order = np.lexsort((np.arange(len(pid)), key, pid))
    Es, ps = E[order], pid[order]
    dup = np.zeros(len(order), bool)
    dup[1:] = (ps[1:] == ps[:-1]) & (np.linalg.norm(Es[1:] - Es[:-1], axis=1) < SAME_ROOT_TOL)
    # a run of copies keeps its earliest member (the order of the input)
    run = np.cumsum(~dup) - 1
    first = np.full(run[-1] + 1, len(pid))
    np.minimum.at(first, run, order)
    return np.sort(first)


def _in_front(l, r, R, t):
    """Rays in front of both cameras (midpoint triangulation), batched over solutions.

    The same rule as :func:`stereo_ro.geometry.cheirality_counts`, with each solution's own rays.

    Parameters
    ----------
    l, r : (K, N, 3) unit rays
    R : (K, 3, 3), t : (K, 3)

    Returns
    -------
    (K, N) bool
    """
    l_rot = np.einsum("kij,knj->kni", R, l)
    lr = np.einsum("kni,kni->kn", l_rot, r)
    lt = np.einsum("kni,ki->kn", l_rot, t)
    rt = np.einsum("kni,ki->kn", r, t)
    det = 1.0 - lr * lr
    lam_l = -lt + rt * lr
    lam_r = rt - lr * lt
    return np.where(det <= 1e-14, lr > 0, (lam_l > 0) & (lam_r > 0))


def _assemble(l, r, F, pid, q, d, status, message, info, stats):
    """Result arrays from one solution per essential matrix (polished, unique)."""
    n = len(pid)
    members_q = np.stack([q, q, d, d], axis=1)  # (q, d), (q, -d), (d, q), (d, -q) (§1B)
    members_d = np.stack([d, -d, q, -q], axis=1)
    Rm, tm = geometry.pose_from_horn(members_q, members_d)
    ll = np.repeat(l[pid], 4, axis=0).reshape(n, 4, 5, 3)
    rr = np.repeat(r[pid], 4, axis=0).reshape(n, 4, 5, 3)
    front = _in_front(ll.reshape(-1, 5, 3), rr.reshape(-1, 5, 3), Rm.reshape(-1, 3, 3),
                      tm.reshape(-1, 3)).reshape(n, 4, 5)
    counts = front.sum(axis=2)
    rows = np.arange(n)
    a = np.where(counts[:, 1] > counts[:, 0], 1, 0)   # better sign of d for (q, +-d)
    b = np.where(counts[:, 3] > counts[:, 2], 3, 2)   # and of q for (d, +-q)
    first_is_b = counts[rows, b] > counts[rows, a]
    i0 = np.where(first_is_b, b, a)
    i1 = np.where(first_is_b, a, b)
    perm = {0: [0, 1, 2, 3], 1: [1, 0, 3, 2], 2: [2, 3, 0, 1], 3: [3, 2, 1, 0]}
    # member counts relative to the first solution: (q0, d0), (q0, -d0), (d0, q0), (d0, -q0)
    mc = np.stack([counts[j, perm[int(i)]] for j, i in enumerate(i0)]) if n else np.zeros((0, 4), int)
    best = counts.max(axis=1)
    # order: problem, then most rays in front first
    order = np.lexsort((-best, pid))
    sel = np.stack([i0, i1], axis=1)[order]  # (n, 2)
    o2 = np.repeat(order, 2)
    s2 = sel.ravel()
    Q = members_q[o2, s2]
    D = members_d[o2, s2]
    flip = Q[:, 0] < 0  # q -> -q with d -> -d is the same member (b = d q*)
    Q[flip] *= -1
    D[flip] *= -1
    Rs = Rm[o2, s2]
    ts = tm[o2, s2]
    fr = front[o2, s2]
    pid2 = pid[o2]
    F2 = F[pid2]
    res = bilinear_residuals(F2, Q, D)[:, :5]
    # (d, q) has the Jacobian of (q, d) with rows and columns permuted and signs changed: one SVD per E
    _, J = _square_system(F2[0::2], Q[0::2], D[0::2])
    sig = np.repeat(np.linalg.svd(J, compute_uv=False)[:, -1], 2) if len(Q) else np.zeros(0)
    E = essential_canonical(geometry.essential_matrix(Rs[0::2], ts[0::2])) if n else np.zeros((0, 3, 3))
    return FivePairBatch(problem=pid2, q=Q, d=D, R=Rs, t=ts, residuals=res, in_front=fr,
                         cheirality=fr.sum(axis=1), sigma_min=sig, problem_E=pid[order], E=E,
                         member_cheirality=mc[order], status=np.asarray(status, dtype=object),
                         message=np.asarray(message, dtype=object), info=info, stats=stats)


# ---------------------------------------------------------------------------
# The public function


def five_pair_solutions(rays_left, rays_right, *, method="iterate", rng=None, starts=32,
                        start_strategy="random", start_d="best_fit", max_starts=512, min_batches=2,
                        symmetric=True, reverse_check=False, max_retracks=2):
    """Every real solution of the coplanarity equations of five ray pairs (Horn 1991, §3).

    Parameters
    ----------
    rays_left, rays_right : (5, 3) or (P, 5, 3) array_like
        Corresponding rays, any length (normalised here); a leading axis solves P problems at
        once.
    method : {"iterate", "continuation", "eigen"}
        §2's multi-start iteration, Appendix C's continuation, or the closed-form action-matrix
        solver (module docstring).
    rng : int or numpy.random.Generator, optional
        Seed of the random starts (iterate) or the random start system, patches and ``c``
        (continuation); not used by "eigen".
    starts : int
        "iterate": starts per batch (the icosahedral group's 60 for ``start_strategy="group"``;
        about this many for "hemisphere").
    start_strategy : {"random", "group", "hemisphere"}
        §2C's three ways of choosing the starting rotations.
    start_d : {"best_fit", "random"}
        §2D: the best ``d`` for each starting ``q``, or a random one.
    max_starts : int
        "iterate": most starts per problem.
    min_batches : int
        "iterate": batches run at least. After them the search goes on while a batch finds a new
        essential matrix or their number is odd; with 1, a first batch that finds an even number
        ends the search.
    symmetric : bool
        "continuation": exploit the q/d symmetry, 10 paths instead of 20 (§3).
    reverse_check : bool
        "continuation": also track every path back from ``lambda = 1`` to 0 and retrack the paths
        that do not return to their start root (Appendix C); roughly doubles the time.
    max_retracks : int
        "continuation": rounds of retracking for failed or jumped paths (the last round uses a
        fresh start system).

    Returns
    -------
    FivePairSolutions
        For a single problem (rays of shape (5, 3)).
    FivePairBatch
        For rays of shape (P, 5, 3); ``batch[p]`` is problem ``p``'s :class:`FivePairSolutions`.

    Raises
    ------
    InputError
        Shapes other than (5, 3) / (P, 5, 3), NaN or inf, zero-length rays, unknown options.
        Degenerate configurations are not errors: they get ``status="degenerate"``.

    Examples
    --------
    >>> from stereo_ro.scene import make_scene
    >>> s = make_scene("general", n=5, sigma_px=0.0, rng=3)
    >>> sol = five_pair_solutions(s.rays_left, s.rays_right, method="continuation", rng=0)
    >>> sol.status, sol.n_solutions, sol.n_essential
    ('ok', 12, 6)
    >>> bool(np.max(np.abs(sol.residuals)) <= 1e-10)
    True
    >>> bool(sol.cheirality[0] == 5) and bool(np.all(sol.member_cheirality.sum(axis=1) == 5))
    True
    """
    t_start = time.perf_counter()
    if method not in METHODS:
        raise InputError(f"method must be one of {METHODS}, got {method!r}")
    if start_strategy not in START_STRATEGIES:
        raise InputError(f"start_strategy must be one of {START_STRATEGIES}, got {start_strategy!r}")
    if start_d not in ("best_fit", "random"):
        raise InputError(f"start_d must be 'best_fit' or 'random', got {start_d!r}")
    if int(starts) < 1 or int(max_starts) < int(starts) or int(min_batches) < 1:
        raise InputError(f"need starts >= 1, max_starts >= starts, min_batches >= 1; got {starts}, "
                         f"{max_starts}, {min_batches}")
    if int(max_retracks) < 0:
        raise InputError(f"max_retracks must be >= 0, got {max_retracks}")
    l, r, single = _check_input(rays_left, rays_right)
    rng = np.random.default_rng(rng)
    P = len(l)
    reasons = _degeneracy(l, r)
    ok = np.array([x is None for x in reasons], bool)
    idx = np.flatnonzero(ok)
    F = bilinear_system(l, r)
    status = np.array(["degenerate"] * P, dtype=object)
    message = np.array([x or "" for x in reasons], dtype=object)
    info = [dict(method=method) for _ in range(P)]

    Fi = F[idx]
    if method == "continuation":
        cpid, cq, cd, complete, inf = _solve_continuation(Fi, rng, symmetric=symmetric, reverse_check=reverse_check,
                                                          max_retracks=int(max_retracks))
        cq, cd, res, _, conv = polish(Fi[cpid], cq, cd, conditioning=False)
        good = conv & (res < RESIDUAL_TOL)
        cpid, cq, cd = cpid[good], cq[good], cd[good]
        keep = _unique(cpid, cq, cd, len(idx))
        cpid, cq, cd = cpid[keep], cq[keep], cd[keep]
        # every real root and its exchange are two real end points of one essential matrix
        n_e = np.bincount(cpid, minlength=len(idx))
        for j in range(len(idx)):
            if complete[j] and 2 * n_e[j] != inf[j]["real_endpoints"]:
                complete[j] = False
                inf[j]["message"] = (f"{inf[j]['real_endpoints']} real end points but {n_e[j]} distinct "
                                     "polished essential matrices")
    elif method == "iterate":
        cpid, cq, cd, complete, inf = _solve_iterate(Fi, rng, starts=int(starts), start_strategy=start_strategy,
                                                     start_d=start_d, max_starts=int(max_starts),
                                                     min_batches=int(min_batches))
    else:
        cpid, cq, cd, complete, inf = _solve_eigen(Fi, l[idx], r[idx])
    n_e = np.bincount(cpid, minlength=len(idx))
    for j, p in enumerate(idx):
        info[p] = inf[j]
        info[p]["essential_matrices"] = int(n_e[j])
        if not complete[j]:
            status[p] = "incomplete"
            message[p] = _incomplete_message(method, inf[j], n_e[j])
        elif n_e[j] == 0:
            status[p] = "no_real_solution"
            message[p] = "all 20 solutions (q, d) are complex"
        else:
            status[p] = "ok"
    out = _assemble(l, r, F, idx[cpid], cq, cd, status, message, info,
                    stats=dict(method=method, problems=P, seconds=time.perf_counter() - t_start))
    keys = {"continuation": ("paths_tracked", "steps", "failed_paths", "path_jumps", "reverse_mismatches",
                             "retracks", "restarts", "singular_endpoints"),
            "iterate": ("starts", "iterations", "converged", "abandoned", "local_minima"),
            "eigen": ("real_eigenvalues",)}[method]
    for key in keys:
        out.stats[key] = int(sum(i.get(key, 0) for i in info))
    out.stats["seconds"] = time.perf_counter() - t_start
    return out[0] if single else out


def _incomplete_message(method, inf, n_e):
    if method == "iterate":
        return (f"{inf['starts']} starts found {n_e} essential matrices and the last batch still changed "
                "the count (or it is odd): some may be missing")
    if method == "continuation":
        return inf.get("message", "path(s) failed or jumped and could not be retracked: "
                                  "some solutions may be missing")
    return inf.get("message", "some solutions may be missing")


# ---------------------------------------------------------------------------
# Closed form: the action matrix of the ten cubic constraints (a hypothesis generator)


def _monomials():
    """Degree-3 monomials in (x, y, z, w), cubic in (x, y, z) first, and the map from index
    triples (a, b, c) to them, so that ``coeffs = C.reshape(64) @ MAP``."""
    cubic = [m for m in itertools.combinations_with_replacement(range(3), 3)]
    rest = [m + (3,) * (3 - len(m)) for k in (2, 1, 0) for m in itertools.combinations_with_replacement(range(3), k)]
    mons = cubic + rest
    index = {m: i for i, m in enumerate(mons)}
    MAP = np.zeros((64, 20))
    for a, b, c in itertools.product(range(4), repeat=3):
        MAP[16 * a + 4 * b + c, index[tuple(sorted((a, b, c)))]] = 1.0
    return mons, MAP


_MONOMIALS, _MONOMIAL_MAP = _monomials()
_BASIS = _MONOMIALS[10:]  # x^2, xy, xz, y^2, yz, z^2, x, y, z, 1 (w = 1)


def _action_rows():
    """For each basis monomial b_j: ('basis', k) when x b_j is basis monomial k, else ('cubic', i)."""
    rows = []
    for m in _BASIS:
        prod = tuple(sorted((0,) + tuple(v for v in m if v != 3)))
        prod = prod + (3,) * (3 - len(prod))
        i = _MONOMIALS.index(prod)
        rows.append(("cubic", i) if i < 10 else ("basis", i - 10))
    return rows


_ACTION_ROWS = _action_rows()


def _essential_candidates(l, r):
    """Real essential matrices from the five epipolar constraints, by the action matrix of ``x``.

    ``E = x X + y Y + z Z + W`` spans the null space of the 5x9 constraint matrix. ``det E = 0``
    and ``2 E E^T E - tr(E E^T) E = 0`` are 10 cubics in (x, y, z); eliminating the 10 cubic
    monomials leaves them as linear combinations of the 10 monomials of degree <= 2, on which
    multiplication by ``x`` acts as a 10x10 matrix whose eigenvectors are those monomials at the
    10 (complex) solutions.

    Returns
    -------
    pid : (n,) int, E : (n, 3, 3), n_real : (P,) int, ok : (P,) bool
    """
    P = len(l)
    A = (r[:, :, :, None] * l[:, :, None, :]).reshape(P, 5, 9)
    _, _, Vt = np.linalg.svd(A)
    Bm = Vt[:, 5:].reshape(P, 4, 3, 3)  # X, Y, Z, W
    # det E = sum_abc v_a v_b v_c  B_a[0] . (B_b[1] x B_c[2])
    D = np.einsum("pai,pbci->pabc", Bm[:, :, 0], np.cross(Bm[:, :, None, 1], Bm[:, None, :, 2]))
    G = Bm[:, :, None] @ np.swapaxes(Bm, -1, -2)[:, None]  # B_a B_b^T
    T = G[:, :, :, None] @ Bm[:, None, None]  # B_a B_b^T B_c
    tr = np.einsum("paij,pbij->pab", Bm, Bm)
    S = tr[:, :, :, None, None, None] * Bm[:, None, None]  # tr(B_a B_b^T) B_c
    C = np.concatenate([D.reshape(P, 1, 64), (2 * T - S).reshape(P, 64, 9).transpose(0, 2, 1)], axis=1)
    coef = C @ _MONOMIAL_MAP  # (P, 10, 20)
    C1, C2 = coef[:, :, :10], coef[:, :, 10:]
    try:
        G = np.linalg.solve(C1, C2)
        ok = np.ones(P, bool)
    except np.linalg.LinAlgError:
        G = np.einsum("pij,pjk->pik", np.linalg.pinv(C1), C2)
        ok = np.linalg.matrix_rank(C1) == 10
    Act = np.zeros((P, 10, 10))
    for j, (kind, i) in enumerate(_ACTION_ROWS):
        if kind == "basis":
            Act[:, j, i] = 1.0
        else:
            Act[:, j] = -G[:, i]
    ok &= np.isfinite(Act).all(axis=(1, 2))
    Act[~ok] = 0.0
    lam, vec = np.linalg.eig(Act)
    v = vec / vec[:, 9:10, :]  # the monomial 1
    xyz = np.transpose(v[:, 6:9, :], (0, 2, 1))  # (P, 10, 3)
    scale = np.maximum(np.abs(lam), 1.0)
    real = (np.abs(lam.imag) < 1e-6 * scale) & np.all(np.abs(xyz.imag) < 1e-6 * np.maximum(np.abs(xyz), 1.0), axis=2)
    real &= ok[:, None] & np.isfinite(xyz).all(axis=2)
    pp, kk = np.nonzero(real)
    coeffs = np.concatenate([xyz[pp, kk].real, np.ones((len(pp), 1))], axis=1)
    E = np.einsum("na,naij->nij", coeffs, Bm[pp])
    return pp, E, real.sum(axis=1), ok


def essential_candidates(rays_left, rays_right, *, refine=False):
    """Real essential matrices of five-pair problems by the action matrix: the fast path for
    hypothesis generation.

    Skips what :func:`five_pair_solutions` adds (degeneracy checks, Newton polish, the q/d
    members, cheirality); the matrices are as accurate as the eigenvectors (about 1e-10 for
    well-conditioned roots, like OpenCV's). Degenerate samples give garbage or nothing, as in any
    minimal solver.

    Parameters
    ----------
    rays_left, rays_right : (P, 5, 3) or (5, 3) array_like
        Finite rays of any length (checked as in :func:`five_pair_solutions`).
    refine : bool
        Polish each root by Newton on Horn's equations and drop those that do not converge
        (about twice the time).

    Returns
    -------
    problem : (n,) ndarray of int
        The problem of each matrix (0 for a single problem).
    E : (n, 3, 3) ndarray
        Unit Frobenius norm, sign fixed by :func:`essential_canonical`.
    """
    l, r, _ = _check_input(rays_left, rays_right)
    pid, E, _, _ = _essential_candidates(l, r)
    if refine and len(pid):
        F = bilinear_system(l, r)
        q, d = _horn_from_essential(E)
        q, d, res, _, conv = polish(F[pid], q, d, conditioning=False)
        good = conv & (res < RESIDUAL_TOL)
        pid, q, d = pid[good], q[good], d[good]
        keep = _unique(pid, q, d, len(l))
        return pid[keep], _essential_of(q[keep], d[keep])
    return pid, essential_canonical(E)


def _horn_from_essential(E):
    """One member ``(q, d)`` of the twisted pair of each essential matrix (K, 3, 3) (the other is ``(d, q)``)."""
    U, _, Vt = np.linalg.svd(E)
    U[:, :, 2] *= np.sign(np.linalg.det(U))[:, None]
    Vt[:, 2, :] *= np.sign(np.linalg.det(Vt))[:, None]
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    R = U @ W @ Vt
    t = U[:, :, 2]
    return geometry.horn_from_pose(R, t)


def _solve_eigen(F, l, r):
    """Closed-form candidates, converted to Horn's parameters and polished (module docstring)."""
    P = len(F)
    pid, E, n_real, ok = _essential_candidates(l, r)
    if len(pid):
        q, d = _horn_from_essential(E)
        q, d, res, _, conv = polish(F[pid], q, d, conditioning=False)
        good = conv & (res < RESIDUAL_TOL)
    else:
        q = d = np.zeros((0, 4))
        good = np.zeros(0, bool)
    pid, q, d = pid[good], q[good], d[good]
    keep = _unique(pid, q, d, P)
    pid, q, d = pid[keep], q[keep], d[keep]
    n_e = np.bincount(pid, minlength=P)
    complete = ok & (n_e == n_real)
    info = [dict(method="eigen", real_eigenvalues=int(n_real[p])) for p in range(P)]
    for p in np.flatnonzero(~complete):
        info[p]["message"] = ("the cubic monomials could not be eliminated (singular 10x10 block)" if not ok[p] else
                              f"{int(n_real[p])} real eigenvalues but {int(n_e[p])} distinct polished solutions")
    return pid, q, d, complete, info
