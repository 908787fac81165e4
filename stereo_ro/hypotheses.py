"""Compiled hypothesis generation for the robust estimator: five-point essential matrices and their preemptive scores.

:func:`hypothesise` solves a whole batch of five-pair samples and scores every real
essential matrix on a fixed subset of the pairs in one call; :func:`best_of_batch` also
makes the preemptive selection (the few best on the subset scored on all pairs) and
returns only the batch's winner, so that the robust estimator returns to Python once per
batch; :func:`five_point` is the solver alone. Both are numba kernels (``njit``, no ``parallel``: the benchmarks are
single-threaded), because NumPy's batched five-point solver
(:func:`stereo_ro.minimal.essential_candidates`) is bounded by LAPACK's per-matrix cost
of its 10x10 eigenproblem (20-25 us of its 40-50 us per sample).

The solver per sample (Nister 2004, the route of PoseLib's ``relpose_5pt``):

1. The null space ``E = x X + y Y + z Z + W`` of the 5x9 epipolar constraints
   ``r_i^T E l_i = 0``, from a Householder QR of their transpose with column pivoting
   (an orthonormal basis; a fifth pivot below ``minimal.RANK_TOL`` of the first means
   dependent constraints: repeated pairs, rays in a plane through both centres).
2. The ten cubic constraints ``det E = 0`` and ``2 E E^T E - tr(E E^T) E = 0`` as a 10x20
   matrix over the cubic monomials in ``(x, y, z, 1)``, by polynomial products over
   monomial tables built here in NumPy.
3. Elimination of its first ten columns (forward with partial pivoting, back-substitution
   for the six rows needed); three differences of rows (``<e> - z <f>`` ...) leave a 3x3
   matrix of polynomials in ``z`` acting on ``(x, y, 1)``, whose determinant is of degree
   10 in ``z``.
4. Its real roots, isolated by Sturm-sequence bisection (the chain as a three-term
   recurrence) and found by Ridders' method in each bracket to about 1e-4, then three
   Newton steps;
   ``(x, y)`` from the null vector of the 3x3 matrix at each root. The few matrices that
   are not essential to ``POLISH_TOL`` (clustered roots, large ``|x|, |y|``) are polished
   by Gauss-Newton on the ten constraints, and dropped if that fails.

Cost per sample, scoring on 50 pairs included: about 5.1 us (2-core Xeon, single thread;
the NumPy solver alone takes 40-50 us): null space 0.5, cubic constraints 0.7, elimination
0.7, polynomial 0.2, roots 1.9, matrices 0.5, scoring 0.5.

The first call in a process compiles the kernels (about 15 s on a loaded 2-core machine)
and caches them next to this file, or in numba's user cache directory; later processes
load them in well under a second. With no writable cache location they compile without one.

A degenerate sample (dependent constraints, a singular elimination, no root) gives no
matrices, never NaN, inf or an exception.

References
----------
D. Nister, "An efficient solution to the five-point relative pose problem", IEEE TPAMI
26(6), 2004. doi:10.1109/TPAMI.2004.17
"""

from __future__ import annotations

import itertools

import numpy as np

from ._jit import jit as _jit
from ._jit import jit_reduction as _jit_reduction
from .minimal import RANK_TOL

__all__ = ["five_point", "hypothesise", "best_of_batch", "truncated_costs", "MAX_ROOTS"]

#: The degree of the polynomial in z: at most this many essential matrices per sample.
MAX_ROOTS = 10
# A Gauss-Jordan pivot below this fraction of the largest entry of the 10x20 matrix is
# taken as a singular elimination (the cubic monomials cannot be eliminated).
PIVOT_TOL = 1e-12
# Coefficients of the polynomial in z below this fraction of its largest one do not count
# for its degree (a root at infinity: the true E has no W component).
DEGREE_TOL = 1e-13
# The null vector (x, y, 1) of the 3x3 polynomial matrix: its third component below this
# fraction of its norm is a solution at infinity.
NULL_TOL = 1e-12
# Sturm bisection stops splitting an interval narrower than this (relative to the root
# bound): a cluster of roots that close is one root (a double root of the polynomial).
CLUSTER_TOL = 1e-13
# Ridders' iterations on a root in z: at most this many, ended by a relative step or
# bracket below ROOT_TOL; two Newton steps then settle the last digits (a looser 1e-8 left
# 1 % of the roots short of them on random rays).
ROOT_ITERATIONS = 60
ROOT_TOL = 1e-12
# ... or handed over to NEWTON_STEPS Newton steps once a Ridders step is below
# HANDOVER_STEP and the bracket below HANDOVER_BRACKET (relative): from 1e-4, quadratic
# convergence reaches rounding in three steps; the roots where it does not (a step
# leaving the bracket: 0.13 % of them on 70 %-outlier samples) are polished by Gauss-Newton below.
HANDOVER_STEP = 1e-4
HANDOVER_BRACKET = 1e-2
NEWTON_STEPS = 3
# An E (unit Frobenius norm) whose essential constraints exceed POLISH_TOL is polished by
# Gauss-Newton in (x, y, z), at most GN_ITERATIONS steps, and dropped if they still exceed
# ESSENTIAL_TOL (not an essential matrix: a bad root).
POLISH_TOL = 1e-10
GN_ITERATIONS = 4
ESSENTIAL_TOL = 1e-9


def _tables():
    """Monomial index tables of the polynomial products, variables ``(x, y, z, w)`` = 0..3.

    Returns
    -------
    lin_lin : (4, 4) ndarray of int
        The quadratic monomial (index into the 10 sorted pairs) of ``v_a v_b``.
    quad_lin : (10, 4) ndarray of int
        The cubic monomial of quadratic monomial ``m`` times ``v_c``, in Nister's order
        ``x^3, y^3, x^2y, xy^2, x^2z, x^2, y^2z, y^2, xyz, xy`` (eliminated) then
        ``xz^2, xz, x, yz^2, yz, y, z^3, z^2, z, 1`` (``w = 1``).
    """
    quads = list(itertools.combinations_with_replacement(range(4), 2))
    cubic = [(0, 0, 0), (1, 1, 1), (0, 0, 1), (0, 1, 1), (0, 0, 2), (0, 0, 3), (1, 1, 2), (1, 1, 3), (0, 1, 2),
             (0, 1, 3), (0, 2, 2), (0, 2, 3), (0, 3, 3), (1, 2, 2), (1, 2, 3), (1, 3, 3), (2, 2, 2), (2, 2, 3),
             (2, 3, 3), (3, 3, 3)]
    assert sorted(cubic) == list(itertools.combinations_with_replacement(range(4), 3))
    lin_lin = np.array([[quads.index(tuple(sorted((a, b)))) for b in range(4)] for a in range(4)], np.int64)
    quad_lin = np.array([[cubic.index(tuple(sorted(m + (c,)))) for c in range(4)] for m in quads], np.int64)
    return lin_lin, quad_lin


_LIN_LIN, _QUAD_LIN = _tables()


# ---------------------------------------------------------------------------
# Polynomials


@_jit
def _zero(a):
    """``a[...] = 0`` for a C-contiguous array (a loop: slice assignment is slow to compile)."""
    flat = a.reshape(a.size)
    for i in range(flat.size):
        flat[i] = 0.0


@_jit
def _copy(src, dst):
    """``dst[...] = src`` for C-contiguous arrays of one shape."""
    s, d = src.reshape(src.size), dst.reshape(dst.size)
    for i in range(s.size):
        d[i] = s[i]


@_jit
def _mul_lin_lin(p, q, c, out):
    """``out += c p q`` for linear ``p, q`` (4,) into quadratic ``out`` (10,)."""
    for a in range(4):
        pa = c * p[a]
        for b in range(4):
            out[_LIN_LIN[a, b]] += pa * q[b]


@_jit
def _mul_quad_lin(p, q, c, out):
    """``out += c p q`` for quadratic ``p`` (10,), linear ``q`` (4,) into cubic ``out`` (20,)."""
    for m in range(10):
        pm = c * p[m]
        for k in range(4):
            out[_QUAD_LIN[m, k]] += pm * q[k]


@_jit
def _mul_quad_lin3(p0, p1, p2, q0, q1, q2, out):
    """``out += p0 q0 + p1 q1 + p2 q2`` (quadratic times linear, cubic ``out``): the sum is
    formed before the scatter into ``out``, a third of the scattered additions."""
    for m in range(10):
        a0, a1, a2 = p0[m], p1[m], p2[m]
        for k in range(4):
            out[_QUAD_LIN[m, k]] += a0 * q0[k] + a1 * q1[k] + a2 * q2[k]


@_jit
def _polymul_add(a, na, b, nb, sign, out):
    """``out += sign a b`` for ascending coefficient arrays ``a[:na]``, ``b[:nb]``."""
    for i in range(na):
        ai = sign * a[i]
        for j in range(nb):
            out[i + j] += ai * b[j]


@_jit
def _horner(c, deg, x):
    """Value of the ascending polynomial ``c[:deg + 1]`` at ``x``."""
    v = c[deg]
    for i in range(deg - 1, -1, -1):
        v = v * x + c[i]
    return v


@_jit
def _estrin10(c, x):
    """Value of the ascending polynomial ``c[:11]`` at ``x`` by Estrin's scheme.

    The root finder's evaluations are a chain of dependent steps: Horner's ten FMAs in a
    row take about twice the latency of Estrin's four levels.
    """
    x2 = x * x
    x4 = x2 * x2
    b0 = (c[0] + c[1] * x) + (c[2] + c[3] * x) * x2
    b1 = (c[4] + c[5] * x) + (c[6] + c[7] * x) * x2
    b2 = (c[8] + c[9] * x) + c[10] * x2
    return (b0 + b1 * x4) + b2 * (x4 * x4)


@_jit
def _rounding_level(c, x):
    """``64 u sum_i |c_i| |x|^i`` for ``c`` (11,): the size of rounding errors in evaluating it at ``x``."""
    ax = abs(x)
    v = 0.0
    for i in range(10, -1, -1):
        v = v * ax + abs(c[i])
    return 64.0 * 1.1102230246251565e-16 * v


@_jit
def _sturm_chain(p, deg, S, q):
    """The Sturm chain of the ascending polynomial ``p[:deg + 1]`` as a three-term recurrence.

    ``s_0 = p / lead``, ``s_1 = s_0' / deg`` and ``s_{k-1} = (a_k x + b_k) s_k - c_k s_{k+1}``
    (``-c_k s_{k+1}`` the remainder of ``s_{k-1} / s_k``, ``c_k > 0`` scaling it to a unit
    leading coefficient): evaluating the whole chain at a point then costs a few flops per
    member (the form of PoseLib's ``sturm.h``). Positive scalings keep Sturm's signs.

    Parameters
    ----------
    S : (deg + 1, deg + 1) ndarray
        Scratch; ``S[k]`` holds ``s_k``, ascending.
    q : (deg + 1, 3) ndarray
        Out: ``a_k, b_k, c_k`` in row ``k``.

    Returns
    -------
    bool
        False when a remainder vanishes (p has a multiple root: the generic chain does not
        exist) or a coefficient is not finite.
    """
    lead = p[deg]
    for i in range(deg + 1):
        S[0, i] = p[i] / lead
    for i in range(deg + 1, S.shape[1]):
        S[0, i] = 0.0  # for _estrin10
    for i in range(deg):
        S[1, i] = (i + 1) * S[0, i + 1] / deg
    for k in range(1, deg):
        d = deg - k  # degree of s_k; s_{k-1} has degree d + 1
        sk, sp = S[k], S[k - 1]
        a = sp[d + 1] / sk[d]
        # tmp = s_{k-1} - a x s_k, then rem = tmp - b s_k
        b = (sp[d] - a * sk[d - 1]) / sk[d]
        nxt = S[k + 1]
        big = 0.0
        for i in range(d):
            t = sp[i] - b * sk[i]
            if i > 0:
                t -= a * sk[i - 1]
            nxt[i] = -t
            big = max(big, abs(t))
        c = abs(nxt[d - 1])
        if not (c > 0.0 and np.isfinite(c) and np.isfinite(a) and np.isfinite(b)):
            return False
        for i in range(d):
            nxt[i] /= c
        q[k, 0], q[k, 1], q[k, 2] = a, b, c
    return True


@_jit
def _sign_changes(S, q, deg, x):
    """Sign changes of the Sturm chain at ``x`` (zeros skipped), from the last member down."""
    v_next = S[deg, 0]  # s_deg: a constant
    v = S[deg - 1, 1] * x + S[deg - 1, 0]
    count = 0
    last = v_next
    for k in range(deg - 1, 0, -1):
        if v != 0.0:
            if (v > 0.0) != (last > 0.0):
                count += 1
            last = v
        v, v_next = (q[k, 0] * x + q[k, 1]) * v - q[k, 2] * v_next, v
    if v != 0.0 and (v > 0.0) != (last > 0.0):
        count += 1
    return count


@_jit
def _sign_changes_at_infinity(S, deg, negative):
    """Sign changes of the chain at ``-inf`` (``negative``) or ``+inf``: its leading coefficients."""
    count = 0
    last = 0.0
    for k in range(deg + 1):
        v = S[k, deg - k]
        if negative and (deg - k) % 2 == 1:
            v = -v
        if last != 0.0 and (v > 0.0) != (last > 0.0):
            count += 1
        last = v
    return count


@_jit
def _polish(c, deg, lo, hi, f_lo, f_hi):
    """The root of ``c`` in ``(lo, hi)`` where ``f_lo = c(lo)`` and ``f_hi = c(hi)`` differ in sign.

    Ridders' method (as PoseLib's ``sturm.h``): every iterate stays in the bracket and the
    convergence is quadratic, two evaluations of ``c`` (no derivative) per iteration.
    Newton's method from the middle of a wide bracket is slow: far from the roots a
    degree-10 polynomial behaves like ``z^10`` and each step gains only a factor 0.9.
    """
    x = np.inf
    x_new = 0.5 * (lo + hi)
    for _ in range(ROOT_ITERATIONS):
        mid = 0.5 * (lo + hi)
        f_mid = _estrin10(c, mid)
        if f_mid == 0.0:
            return mid
        # (mid - lo) f_mid / sqrt(f_mid^2 - f_lo f_hi), scaled: a degree-10 polynomial at a
        # wide bracket's ends can exceed 1e154 and the product overflow
        big = max(abs(f_mid), abs(f_lo), abs(f_hi))
        a, b, d = f_mid / big, f_lo / big, f_hi / big
        step = (mid - lo) * a / np.sqrt(a * a - b * d)  # |a| < sqrt(.) as f_lo f_hi < 0
        x_new = mid + step if f_lo > f_hi else mid - step
        if not lo < x_new < hi:
            # on an end of the bracket (the exponential fit fails when the ends differ by many
            # orders of magnitude): a bisection step instead
            x_new, f_new = mid, f_mid
        else:
            f_new = _estrin10(c, x_new)
            if f_new == 0.0:
                return x_new
        # the tightest of the sub-brackets of lo, mid, x_new, hi (at most half the old one)
        if x_new < mid:
            p0, f0, p1, f1, p2, f2 = x_new, f_new, mid, f_mid, hi, f_hi
        else:
            p0, f0, p1, f1, p2, f2 = mid, f_mid, x_new, f_new, hi, f_hi
        if (f_lo > 0.0) != (f0 > 0.0):
            hi, f_hi = p0, f0
        elif (f0 > 0.0) != (f1 > 0.0):
            lo, f_lo, hi, f_hi = p0, f0, p1, f1
        else:
            lo, f_lo, hi, f_hi = p1, f1, p2, f2
        # A small step is convergence only at a root: |f| at the rounding level of its
        # evaluation (a fit that keeps landing near one end of a wide bracket also takes
        # small steps, far from the root).
        if abs(x_new - x) <= ROOT_TOL * max(1.0, abs(x_new)) and abs(f_new) <= _rounding_level(c, x_new):
            break
        if hi - lo <= ROOT_TOL * max(1.0, abs(x_new)):
            break
        # Near enough for Newton: a small step inside a narrow bracket (both: a fit stuck
        # at one end of a wide bracket also takes small steps). NEWTON_STEPS then finish.
        scale = max(1.0, abs(x_new))
        if abs(x_new - x) <= HANDOVER_STEP * scale and hi - lo <= HANDOVER_BRACKET * scale:
            break
        x = x_new
    # Newton steps inside the final bracket: the last digits
    x = x_new if lo <= x_new <= hi else 0.5 * (lo + hi)
    for _ in range(NEWTON_STEPS):
        f = c[deg]
        df = 0.0
        for i in range(deg - 1, -1, -1):
            df = df * x + f
            f = f * x + c[i]
        if f == 0.0 or df == 0.0:
            break
        x_new = x - f / df
        if not (lo <= x_new <= hi):
            break
        x = x_new
    return x


@_jit
def _real_roots(p, deg, S, q, stack, counts, roots):
    """Real roots of the ascending polynomial ``p[:deg + 1]`` (``deg >= 2``) into ``roots``; returns their number.

    Sturm's theorem counts the distinct real roots in ``(a, b]`` as the drop in sign changes
    of the chain; bisection from Fujiwara's bound isolates them and :func:`_polish` finds
    each. ``S`` (deg + 1, deg + 1), ``q`` (deg + 1, 3), ``stack`` (K, 2), ``counts`` (K, 2):
    scratch.
    """
    if not _sturm_chain(p, deg, S, q):
        return 0
    bound = 0.0  # Fujiwara: |root| <= 2 max_k |a_{deg-k}|^(1/k), the last term halved
    for k in range(1, deg + 1):
        ak = abs(S[0, deg - k])
        if k == deg:
            ak *= 0.5
        if ak > 0.0:
            bound = max(bound, ak ** (1.0 / k))
    bound = min(2.0 * bound, 1e25) + 1e-300
    v_lo = _sign_changes_at_infinity(S, deg, True)
    v_hi = _sign_changes_at_infinity(S, deg, False)
    stack[0, 0], stack[0, 1], counts[0, 0], counts[0, 1] = -bound, bound, v_lo, v_hi
    top = 1
    n = 0
    width = CLUSTER_TOL * bound
    K = stack.shape[0]
    while top > 0 and n < roots.shape[0]:
        top -= 1
        lo, hi, v_lo, v_hi = stack[top, 0], stack[top, 1], counts[top, 0], counts[top, 1]
        count = v_lo - v_hi
        if count <= 0:
            continue
        if count == 1:
            f_lo = _estrin10(S[0], lo)
            f_hi = _estrin10(S[0], hi)
            if f_hi == 0.0:
                roots[n] = hi
                n += 1
                continue
            if (f_lo > 0.0) != (f_hi > 0.0):
                roots[n] = _polish(S[0], deg, lo, hi, f_lo, f_hi)
                n += 1
                continue
        if hi - lo < width:
            roots[n] = 0.5 * (lo + hi)  # a cluster (a double root): one root
            n += 1
            continue
        if top + 2 > K:
            break
        mid = 0.5 * (lo + hi)
        v_mid = _sign_changes(S, q, deg, mid)
        stack[top, 0], stack[top, 1], counts[top, 0], counts[top, 1] = mid, hi, v_mid, v_hi
        stack[top + 1, 0], stack[top + 1, 1], counts[top + 1, 0], counts[top + 1, 1] = lo, mid, v_lo, v_mid
        top += 2
    return n


# ---------------------------------------------------------------------------
# The five-point solver


@_jit
def _workspace():
    """Scratch arrays of :func:`_five_point`, allocated once per batch (allocation would cost
    as much as the elimination)."""
    return (np.empty((9, 5)), np.empty((5, 9)), np.empty((4, 9)), np.empty((3, 3, 4)), np.empty((3, 3, 10)),
            np.empty((3, 10)), np.empty((10, 20)), np.empty((3, 3, 5)), np.empty((3, 8)), np.empty(11),
            np.empty((11, 11)), np.empty((11, 3)), np.empty((64, 2)), np.empty((64, 2), np.int64),
            np.empty(MAX_ROOTS), np.empty((3, 3)))


@_jit
def _null_space(l5, r5, A, V, basis):
    """Orthonormal basis (4, 9) of the null space of the five constraints ``r_i^T E l_i = 0``.

    Householder QR with column pivoting of the 9x5 matrix ``A`` (scratch) whose columns are
    ``kron(r_i, l_i)``; the basis is the last four columns of ``Q``. Returns False when the
    fifth pivot is below ``RANK_TOL`` times the first (dependent constraints).
    """
    for i in range(5):
        for a in range(3):
            for b in range(3):
                A[3 * a + b, i] = r5[i, a] * l5[i, b]
    first = 0.0
    for k in range(5):
        # pivot: the remaining column of largest norm
        best, jbest = -1.0, k
        for j in range(k, 5):
            s = 0.0
            for i in range(k, 9):
                s += A[i, j] * A[i, j]
            if s > best:
                best, jbest = s, j
        if jbest != k:
            for i in range(9):
                A[i, k], A[i, jbest] = A[i, jbest], A[i, k]
        norm = np.sqrt(best)
        if k == 0:
            first = norm
        if not norm > RANK_TOL * first:  # also catches first == 0 and NaN
            return False
        alpha = -norm if A[k, k] >= 0.0 else norm
        for i in range(k):
            V[k, i] = 0.0
        for i in range(k, 9):
            V[k, i] = A[i, k]
        V[k, k] -= alpha
        vn = 0.0
        for i in range(k, 9):
            vn += V[k, i] * V[k, i]
        vn = np.sqrt(vn)
        for i in range(k, 9):
            V[k, i] /= vn
        for j in range(k + 1, 5):
            s = 0.0
            for i in range(k, 9):
                s += V[k, i] * A[i, j]
            for i in range(k, 9):
                A[i, j] -= 2.0 * s * V[k, i]
    # Q e_j = H_0 H_1 ... H_4 e_j for j = 5..8
    for c in range(4):
        for i in range(9):
            basis[c, i] = 0.0
        basis[c, 5 + c] = 1.0
        for k in range(4, -1, -1):
            s = 0.0
            for i in range(k, 9):
                s += V[k, i] * basis[c, i]
            for i in range(k, 9):
                basis[c, i] -= 2.0 * s * V[k, i]
    return True


@_jit
def _cubic_constraints(basis, Ep, EEt, minor, M):
    """The ten cubic constraints on ``E = x X + y Y + z Z + W`` as rows of ``M`` (10, 20).

    Row 0 is ``det E``; rows ``1 + 3 i + j`` are the entries of ``2 E E^T E - tr(E E^T) E``.
    Columns: the cubic monomials of :func:`_tables`. ``Ep, EEt, minor``: scratch.
    """
    for i in range(3):
        for j in range(3):
            for a in range(4):
                Ep[i, j, a] = basis[a, 3 * i + j]
    _zero(M)
    _zero(EEt)
    _zero(minor)
    # Q = 2 E E^T - tr(E E^T) I (symmetric, quadratic; upper triangle), so that the rows are
    # (Q E)_ij: three products per entry instead of four
    for i in range(3):
        for j in range(i, 3):
            out = EEt[i, j]
            for a in range(4):
                for b in range(4):
                    out[_LIN_LIN[a, b]] += (Ep[i, 0, a] * Ep[j, 0, b] + Ep[i, 1, a] * Ep[j, 1, b]
                                            + Ep[i, 2, a] * Ep[j, 2, b])
    for m in range(10):
        tr = EEt[0, 0, m] + EEt[1, 1, m] + EEt[2, 2, m]
        for i in range(3):
            for j in range(i, 3):
                EEt[i, j, m] *= 2.0
            EEt[i, i, m] -= tr
    for i in range(3):
        for j in range(3):
            _mul_quad_lin3(EEt[min(i, 0), max(i, 0)], EEt[min(i, 1), max(i, 1)], EEt[min(i, 2), max(i, 2)],
                           Ep[0, j], Ep[1, j], Ep[2, j], M[1 + 3 * i + j])
    # det E by the first row's cofactors
    _mul_lin_lin(Ep[1, 1], Ep[2, 2], 1.0, minor[0])
    _mul_lin_lin(Ep[1, 2], Ep[2, 1], -1.0, minor[0])
    _mul_lin_lin(Ep[1, 0], Ep[2, 2], 1.0, minor[1])
    _mul_lin_lin(Ep[1, 2], Ep[2, 0], -1.0, minor[1])
    _mul_lin_lin(Ep[1, 0], Ep[2, 1], 1.0, minor[2])
    _mul_lin_lin(Ep[1, 1], Ep[2, 0], -1.0, minor[2])
    _mul_quad_lin(minor[0], Ep[0, 0], 1.0, M[0])
    _mul_quad_lin(minor[1], Ep[0, 1], -1.0, M[0])
    _mul_quad_lin(minor[2], Ep[0, 2], 1.0, M[0])


@_jit
def _eliminate(M):
    """Rows 4-9 of the Gauss-Jordan form ``[I | B]`` of ``M`` (10, 20), into ``M[4:, 10:]``.

    Forward elimination with partial pivoting, then back-substitution for the six rows the
    polynomial in z needs (rows 0-3 of ``B`` are never used). Returns False for a pivot below
    ``PIVOT_TOL`` of the largest entry (the cubic monomials cannot be eliminated).
    """
    big = 0.0
    for i in range(10):
        for j in range(20):
            big = max(big, abs(M[i, j]))
    if not big > 0.0:  # also NaN
        return False
    for c in range(10):
        p, best = c, abs(M[c, c])
        for i in range(c + 1, 10):
            if abs(M[i, c]) > best:
                p, best = i, abs(M[i, c])
        if not best > PIVOT_TOL * big:
            return False
        if p != c:
            for j in range(c, 20):
                M[c, j], M[p, j] = M[p, j], M[c, j]
        inv = 1.0 / M[c, c]
        for i in range(c + 1, 10):
            f = M[i, c] * inv
            if f != 0.0:
                for j in range(c + 1, 20):
                    M[i, j] -= f * M[c, j]
    for r in range(9, 3, -1):
        for j in range(10, 20):
            v = M[r, j]
            for k in range(r + 1, 10):
                v -= M[r, k] * M[k, j]
            M[r, j] = v / M[r, r]
    return True


@_jit
def _z_polynomial(M, P, t, poly):
    """The 3x3 polynomial matrix ``P`` acting on ``(x, y, 1)`` and its determinant ``poly`` (11,), degree 10 in z.

    ``<k> = <e> - z <f>``, ``<l> = <g> - z <h>``, ``<m> = <i> - z <j>`` from rows 4-9 of the
    eliminated system (leading monomials x^2z, x^2, y^2z, y^2, xyz, xy): each is
    ``x (cubic in z) + y (cubic in z) + (quartic in z)``. ``P[row, column]`` ascending in z.
    """
    _zero(P)
    for r in range(3):
        e, f = M[4 + 2 * r, 10:], M[5 + 2 * r, 10:]
        for c in range(2):  # x: xz^2, xz, x (columns 0-2 of B); y: yz^2, yz, y (3-5)
            o = 3 * c
            P[r, c, 0] = e[o + 2]
            P[r, c, 1] = e[o + 1] - f[o + 2]
            P[r, c, 2] = e[o] - f[o + 1]
            P[r, c, 3] = -f[o]
        P[r, 2, 0] = e[9]  # 1: z^3, z^2, z, 1 (columns 6-9)
        P[r, 2, 1] = e[8] - f[9]
        P[r, 2, 2] = e[7] - f[8]
        P[r, 2, 3] = e[6] - f[7]
        P[r, 2, 4] = -f[6]
    _zero(t)
    # the 2x2 minors of rows l, m, then the expansion along row k (explicit calls: constant
    # lengths let the compiler unroll them)
    _polymul_add(P[1, 1], 4, P[2, 2], 5, 1.0, t[0])
    _polymul_add(P[1, 2], 5, P[2, 1], 4, -1.0, t[0])
    _polymul_add(P[1, 0], 4, P[2, 2], 5, 1.0, t[1])
    _polymul_add(P[1, 2], 5, P[2, 0], 4, -1.0, t[1])
    _polymul_add(P[1, 0], 4, P[2, 1], 4, 1.0, t[2])
    _polymul_add(P[1, 1], 4, P[2, 0], 4, -1.0, t[2])
    _zero(poly)
    _polymul_add(P[0, 0], 4, t[0], 8, 1.0, poly)
    _polymul_add(P[0, 1], 4, t[1], 8, -1.0, poly)
    _polymul_add(P[0, 2], 5, t[2], 7, 1.0, poly)


@_jit
def _det3(N):
    """Determinant of a 3x3 array."""
    return (N[0, 0] * (N[1, 1] * N[2, 2] - N[1, 2] * N[2, 1]) - N[0, 1] * (N[1, 0] * N[2, 2] - N[1, 2] * N[2, 0])
            + N[0, 2] * (N[1, 0] * N[2, 1] - N[1, 1] * N[2, 0]))


@_jit
def _constraint_vector(E, g):
    """``det E`` and the nine entries of ``2 E E^T E - tr(E E^T) E`` of ``E`` (3, 3) into ``g`` (10,)."""
    G00 = E[0, 0] * E[0, 0] + E[0, 1] * E[0, 1] + E[0, 2] * E[0, 2]
    G01 = E[0, 0] * E[1, 0] + E[0, 1] * E[1, 1] + E[0, 2] * E[1, 2]
    G02 = E[0, 0] * E[2, 0] + E[0, 1] * E[2, 1] + E[0, 2] * E[2, 2]
    G11 = E[1, 0] * E[1, 0] + E[1, 1] * E[1, 1] + E[1, 2] * E[1, 2]
    G12 = E[1, 0] * E[2, 0] + E[1, 1] * E[2, 1] + E[1, 2] * E[2, 2]
    G22 = E[2, 0] * E[2, 0] + E[2, 1] * E[2, 1] + E[2, 2] * E[2, 2]
    tr = G00 + G11 + G22
    g[0] = _det3(E)
    for j in range(3):
        g[1 + j] = 2.0 * (G00 * E[0, j] + G01 * E[1, j] + G02 * E[2, j]) - tr * E[0, j]
        g[4 + j] = 2.0 * (G01 * E[0, j] + G11 * E[1, j] + G12 * E[2, j]) - tr * E[1, j]
        g[7 + j] = 2.0 * (G02 * E[0, j] + G12 * E[1, j] + G22 * E[2, j]) - tr * E[2, j]


@_jit
def _essential_residual(E):
    """Largest |entry| of :func:`_constraint_vector` for ``E`` (3, 3) of unit norm (no scratch:
    it runs once per matrix)."""
    G00 = E[0, 0] * E[0, 0] + E[0, 1] * E[0, 1] + E[0, 2] * E[0, 2]
    G01 = E[0, 0] * E[1, 0] + E[0, 1] * E[1, 1] + E[0, 2] * E[1, 2]
    G02 = E[0, 0] * E[2, 0] + E[0, 1] * E[2, 1] + E[0, 2] * E[2, 2]
    G11 = E[1, 0] * E[1, 0] + E[1, 1] * E[1, 1] + E[1, 2] * E[1, 2]
    G12 = E[1, 0] * E[2, 0] + E[1, 1] * E[2, 1] + E[1, 2] * E[2, 2]
    G22 = E[2, 0] * E[2, 0] + E[2, 1] * E[2, 1] + E[2, 2] * E[2, 2]
    tr = G00 + G11 + G22
    worst = abs(_det3(E))
    for j in range(3):
        c0 = 2.0 * (G00 * E[0, j] + G01 * E[1, j] + G02 * E[2, j]) - tr * E[0, j]
        c1 = 2.0 * (G01 * E[0, j] + G11 * E[1, j] + G12 * E[2, j]) - tr * E[1, j]
        c2 = 2.0 * (G02 * E[0, j] + G12 * E[1, j] + G22 * E[2, j]) - tr * E[2, j]
        worst = max(worst, abs(c0), abs(c1), abs(c2))
    return worst


@_jit
def _compose(basis, x, y, z, E):
    """``E = (x X + y Y + z Z + W) / |.|_F``; returns False when that is zero or not finite."""
    s = 0.0
    for i in range(3):
        for j in range(3):
            k = 3 * i + j
            v = x * basis[0, k] + y * basis[1, k] + z * basis[2, k] + basis[3, k]
            E[i, j] = v
            s += v * v
    if not (s > 0.0 and np.isfinite(s)):
        return False
    inv = 1.0 / np.sqrt(s)
    for i in range(3):
        for j in range(3):
            E[i, j] *= inv
    return True


@_jit
def _gauss_newton(basis, xyz, E):
    """Polish ``(x, y, z)`` on the ten essential constraints of the normalised ``E`` (Gauss-Newton,
    forward-difference Jacobian); returns the final residual, ``xyz`` and ``E`` updated.

    Rare (about 1 % of the matrices), so written for brevity, not speed.
    """
    J = np.empty((10, 3))
    g = np.empty(10)
    g1 = np.empty(10)
    Eh = np.empty((3, 3))
    N = np.empty((3, 3))
    Na = np.empty((3, 3))
    rhs = np.empty(3)
    new = np.empty(3)
    res = _essential_residual(E)
    for _ in range(GN_ITERATIONS):
        _constraint_vector(E, g)
        for a in range(3):
            h = 1e-7 * max(1.0, abs(xyz[a]))
            _copy(xyz, new)
            new[a] += h
            _compose(basis, new[0], new[1], new[2], Eh)
            _constraint_vector(Eh, g1)
            for i in range(10):
                J[i, a] = (g1[i] - g[i]) / h
        # normal equations J^T J step = J^T g, by Cramer's rule
        for a in range(3):
            rhs[a] = 0.0
            for i in range(10):
                rhs[a] += J[i, a] * g[i]
            for b in range(3):
                v = 0.0
                for i in range(10):
                    v += J[i, a] * J[i, b]
                N[a, b] = v
        det = _det3(N)
        if not abs(det) > 0.0:
            break
        for a in range(3):
            _copy(N, Na)
            for b in range(3):
                Na[b, a] = rhs[b]
            new[a] = xyz[a] - _det3(Na) / det
        if not _compose(basis, new[0], new[1], new[2], Eh):
            break
        new_res = _essential_residual(Eh)
        if not new_res < res:
            break
        res = new_res
        _copy(new, xyz)
        _copy(Eh, E)
        if res <= POLISH_TOL:
            break
    return res


@_jit
def _five_point(l5, r5, ws, E_out, start):
    """Real essential matrices of one five-pair sample into ``E_out[start:]`` (unit Frobenius norm).

    Returns their number (0 for a degenerate sample). ``ws``: :func:`_workspace`.
    """
    A, V, basis, Ep, EEt, minor, M, P, t, poly, S, q, stack, counts, roots, row = ws
    if not _null_space(l5, r5, A, V, basis):
        return 0
    _cubic_constraints(basis, Ep, EEt, minor, M)
    if not _eliminate(M):
        return 0
    _z_polynomial(M, P, t, poly)
    big = 0.0
    for i in range(11):
        big = max(big, abs(poly[i]))
    if not (big > 0.0 and np.isfinite(big)):
        return 0
    deg = 10
    while deg > 0 and abs(poly[deg]) <= DEGREE_TOL * big:
        deg -= 1
    if deg < 2:  # a polynomial this degenerate means a degenerate sample
        return 0
    n_roots = _real_roots(poly, deg, S, q, stack, counts, roots)
    n = 0
    xyz = np.empty(3)
    for k in range(n_roots):
        z = roots[k]
        for r in range(3):
            for c in range(3):
                row[r, c] = _horner(P[r, c], 4, z)
        # null vector of the 3x3 matrix: the largest cross product of two of its rows
        best, v0, v1, v2 = -1.0, 0.0, 0.0, 0.0
        for a, b in ((0, 1), (0, 2), (1, 2)):
            c0 = row[a, 1] * row[b, 2] - row[a, 2] * row[b, 1]
            c1 = row[a, 2] * row[b, 0] - row[a, 0] * row[b, 2]
            c2 = row[a, 0] * row[b, 1] - row[a, 1] * row[b, 0]
            s = c0 * c0 + c1 * c1 + c2 * c2
            if s > best:
                best, v0, v1, v2 = s, c0, c1, c2
        if not abs(v2) > NULL_TOL * np.sqrt(best):
            continue
        En = E_out[start + n]
        xyz[0], xyz[1], xyz[2] = v0 / v2, v1 / v2, z
        if not _compose(basis, xyz[0], xyz[1], xyz[2], En):
            continue
        # Nister's route loses accuracy near clustered roots and at large |x|, |y|: polish
        # the few matrices that are not essential to rounding, drop what stays far from it.
        if _essential_residual(En) > POLISH_TOL and _gauss_newton(basis, xyz, En) > ESSENTIAL_TOL:
            continue
        n += 1
    return n


@_jit_reduction
def _truncated_cost(E, lT, rT, inv_l, inv_r, T2):
    """``sum_i min(d_i^2, T2)`` of the Sampson distances in pixels (as ``robust.sampson_px``).

    ``lT, rT`` (3, N): one row per component, so the loop over pairs vectorises.
    """
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = (E[0, 0], E[0, 1], E[0, 2], E[1, 0], E[1, 1], E[1, 2],
                                                   E[2, 0], E[2, 1], E[2, 2])
    total = 0.0
    for i in range(lT.shape[1]):
        l0, l1, l2 = lT[0, i], lT[1, i], lT[2, i]
        r0, r1, r2 = rT[0, i], rT[1, i], rT[2, i]
        a0 = e00 * l0 + e01 * l1 + e02 * l2
        a1 = e10 * l0 + e11 * l1 + e12 * l2
        a2 = e20 * l0 + e21 * l1 + e22 * l2
        b0 = e00 * r0 + e10 * r1 + e20 * r2
        b1 = e01 * r0 + e11 * r1 + e21 * r2
        b2 = e02 * r0 + e12 * r1 + e22 * r2
        e = a0 * r0 + a1 * r1 + a2 * r2
        e2 = e * e
        V = (a0 * a0 + a1 * a1 + a2 * a2 - e2) * inv_r[i] + (b0 * b0 + b1 * b1 + b2 * b2 - e2) * inv_l[i]
        total += min(e2 / max(V, 1e-300), T2)
    return total


@_jit
def _solve_batch(L, R):
    """Every sample of ``L, R`` (P, 5, 3): (problem (M,), E (M, 3, 3))."""
    P = L.shape[0]
    E = np.empty((MAX_ROOTS * P, 3, 3))
    pid = np.empty(MAX_ROOTS * P, np.int64)
    ws = _workspace()
    m = 0
    for p in range(P):
        k = _five_point(L[p], R[p], ws, E, m)
        for j in range(m, m + k):
            pid[j] = p
        m += k
    return pid[:m], E[:m]


@_jit
def _hypothesise(l, r, idx, lT_sub, rT_sub, inv_l_sub, inv_r_sub, T2):
    """The kernel of :func:`hypothesise`: each sample solved, each matrix scored as it comes."""
    B = idx.shape[0]
    E = np.empty((MAX_ROOTS * B, 3, 3))
    sample = np.empty(MAX_ROOTS * B, np.int64)
    cost = np.empty(MAX_ROOTS * B)
    ws = _workspace()
    l5, r5 = np.empty((5, 3)), np.empty((5, 3))
    m = 0
    for b in range(B):
        for i in range(5):
            for c in range(3):
                l5[i, c] = l[idx[b, i], c]
                r5[i, c] = r[idx[b, i], c]
        k = _five_point(l5, r5, ws, E, m)
        for j in range(m, m + k):
            sample[j] = b
            cost[j] = _truncated_cost(E[j], lT_sub, rT_sub, inv_l_sub, inv_r_sub, T2)
        m += k
    return E[:m], sample[:m], cost[:m]


@_jit
def _best_of_batch(l, r, idx, lT_sub, rT_sub, inv_l_sub, inv_r_sub, lT, rT, inv_l, inv_r, T2, chunk, keep, E_best):
    """The kernel of :func:`best_of_batch`: per chunk of samples, preemptive selection and full scoring."""
    B = idx.shape[0]
    E = np.empty((MAX_ROOTS * chunk, 3, 3))
    sub_cost = np.empty(MAX_ROOTS * chunk)
    taken = np.zeros(MAX_ROOTS * chunk, np.bool_)
    ws = _workspace()
    l5, r5 = np.empty((5, 3)), np.empty((5, 3))
    best = np.inf
    hypotheses = 0
    for start in range(0, B, chunk):
        m = 0
        for b in range(start, min(B, start + chunk)):
            for i in range(5):
                for c in range(3):
                    l5[i, c] = l[idx[b, i], c]
                    r5[i, c] = r[idx[b, i], c]
            k = _five_point(l5, r5, ws, E, m)
            for j in range(m, m + k):
                sub_cost[j] = _truncated_cost(E[j], lT_sub, rT_sub, inv_l_sub, inv_r_sub, T2)
                taken[j] = False
            m += k
        hypotheses += m
        # the `keep` lowest subset costs (the first of equal ones), each scored on all pairs
        for _ in range(min(keep, m)):
            j_min, c_min = -1, np.inf
            for j in range(m):
                if not taken[j] and (j_min < 0 or sub_cost[j] < c_min):
                    j_min, c_min = j, sub_cost[j]
            taken[j_min] = True
            cost = _truncated_cost(E[j_min], lT, rT, inv_l, inv_r, T2)
            if cost < best:
                best = cost
                _copy(E[j_min], E_best)
    return best, hypotheses


@_jit
def _truncated_costs(E, lT, rT, inv_l, inv_r, T2):
    out = np.empty(E.shape[0])
    for h in range(E.shape[0]):
        out[h] = _truncated_cost(E[h], lT, rT, inv_l, inv_r, T2)
    return out


# ---------------------------------------------------------------------------
# Python entry points


def _rays(name, rays, shape):
    a = np.asarray(rays, dtype=np.float64)
    if a.shape[-len(shape):] != shape or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite shape (..., {', '.join(map(str, shape))}), got {a.shape}")
    norm = np.linalg.norm(a, axis=-1, keepdims=True)
    return np.ascontiguousarray(a / np.maximum(norm, 1e-300))


def five_point(rays_left, rays_right):
    """Real essential matrices of five-pair problems (compiled; :mod:`stereo_ro.minimal`'s route differs).

    Parameters
    ----------
    rays_left, rays_right : (P, 5, 3) or (5, 3) array_like
        Finite rays, any length (normalised here).

    Returns
    -------
    problem : (M,) ndarray of int
        The problem of each matrix.
    E : (M, 3, 3) ndarray
        Unit Frobenius norm, sign arbitrary; ``r^T E l = 0`` for the five pairs of its problem.
    """
    L = _rays("rays_left", rays_left, (5, 3)).reshape(-1, 5, 3)
    R = _rays("rays_right", rays_right, (5, 3)).reshape(-1, 5, 3)
    if L.shape != R.shape:
        raise ValueError(f"rays_left and rays_right differ in shape ({L.shape} != {R.shape})")
    return _solve_batch(L, R)


def hypothesise(l, r, idx, lT_sub, rT_sub, inv_l_sub, inv_r_sub, threshold_px):
    """Essential matrices of a batch of five-pair samples and their truncated cost on a pair subset.

    Parameters
    ----------
    l, r : (N, 3) ndarray
        Unit rays.
    idx : (B, 5) ndarray of int
        The pairs of each sample.
    lT_sub, rT_sub : (3, S) ndarray
        Unit rays of the scoring subset, one row per component (as
        :func:`stereo_ro.robust.sampson_px`).
    inv_l_sub, inv_r_sub : (S,) ndarray
        ``1 / pixel_scale^2`` of each subset ray (rad^2 / px^2).
    threshold_px : float
        The truncation of the Sampson distance, pixels.

    Returns
    -------
    E : (M, 3, 3) ndarray
        Every real essential matrix of every sample, unit Frobenius norm.
    sample : (M,) ndarray of int
        The row of ``idx`` it came from.
    cost : (M,) ndarray
        ``sum min(d^2, threshold_px^2)`` over the subset, ``d`` the Sampson distance in pixels
        (:func:`stereo_ro.robust.sampson_px`), px^2.
    """
    f = np.float64
    return _hypothesise(np.ascontiguousarray(l, f), np.ascontiguousarray(r, f), np.ascontiguousarray(idx, np.int64),
                        np.ascontiguousarray(lT_sub, f), np.ascontiguousarray(rT_sub, f),
                        np.ascontiguousarray(inv_l_sub, f), np.ascontiguousarray(inv_r_sub, f),
                        float(threshold_px) ** 2)


def best_of_batch(l, r, idx, lT_sub, rT_sub, inv_l_sub, inv_r_sub, lT, rT, inv_l, inv_r, threshold_px, *,
                  chunk=64, keep=4):
    """The best essential matrix of a batch of samples under preemptive scoring, in one compiled call.

    The samples are taken ``chunk`` at a time: every real essential matrix of a chunk is
    scored on the pair subset (as :func:`hypothesise`), its ``keep`` lowest there on all
    pairs (as :func:`truncated_costs`); the lowest full cost of the batch wins. The same
    selection as :func:`hypothesise`, ``argsort`` and :func:`truncated_costs` per chunk,
    without a return to Python between chunks.

    Parameters
    ----------
    l, r, idx, lT_sub, rT_sub, inv_l_sub, inv_r_sub
        As :func:`hypothesise`.
    lT, rT : (3, N) ndarray
        All unit rays, one row per component.
    inv_l, inv_r : (N,) ndarray
        ``1 / pixel_scale^2`` of each ray (rad^2 / px^2).
    threshold_px : float
    chunk, keep : int
        Samples per preemptive selection, and the matrices of each scored on all pairs.

    Returns
    -------
    E : (3, 3) ndarray or None
        The winner (unit Frobenius norm); None when no sample gave a matrix.
    cost : float
        Its truncated cost on all pairs, px^2 (inf with no matrix).
    hypotheses : int
        Real essential matrices of the whole batch.
    """
    f = np.float64
    E = np.empty((3, 3))
    cost, count = _best_of_batch(
        np.ascontiguousarray(l, f), np.ascontiguousarray(r, f), np.ascontiguousarray(idx, np.int64),
        np.ascontiguousarray(lT_sub, f), np.ascontiguousarray(rT_sub, f), np.ascontiguousarray(inv_l_sub, f),
        np.ascontiguousarray(inv_r_sub, f), np.ascontiguousarray(lT, f), np.ascontiguousarray(rT, f),
        np.ascontiguousarray(inv_l, f), np.ascontiguousarray(inv_r, f), float(threshold_px) ** 2, int(chunk),
        int(keep), E)
    return (E if np.isfinite(cost) else None), float(cost), int(count)


def truncated_costs(E, lT, rT, inv_l, inv_r, threshold_px):
    """MSAC costs of essential matrices on ray pairs: ``sum min(d^2, threshold_px^2)``, px^2.

    Parameters
    ----------
    E : (H, 3, 3) ndarray
    lT, rT : (3, N) ndarray
        Unit rays, one row per component.
    inv_l, inv_r : (N,) ndarray
        ``1 / pixel_scale^2`` of each ray (rad^2 / px^2).
    threshold_px : float

    Returns
    -------
    (H,) ndarray
        With ``d`` the Sampson distance in pixels of :func:`stereo_ro.robust.sampson_px`.
    """
    f = np.float64
    return _truncated_costs(np.ascontiguousarray(E, f), np.ascontiguousarray(lT, f), np.ascontiguousarray(rT, f),
                            np.ascontiguousarray(inv_l, f), np.ascontiguousarray(inv_r, f), float(threshold_px) ** 2)
