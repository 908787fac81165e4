"""Compiled form of :func:`stereo_ro.horn.iterate` for fixed weights (a numba kernel).

The NumPy iteration of :mod:`stereo_ro.horn` is bounded by NumPy's per-call overhead, not by
arithmetic: a step of 16 starts is about 15 array calls on (16, 6, 6) or (16, 7, 16) arrays,
40-100 us, ten steps per search. The kernel runs the same synchronous iteration (every
running start takes step ``it`` before any takes step ``it + 1``, so the merge decisions see
the same converged set) with the same rules, start by start in loops: the same step on
generators (:func:`stereo_ro.horn.tangent_system`), the same halvings, convergence,
abandonment and merge tests. Only rounding differs (loops instead of BLAS and LAPACK's
``gesv``), by a few units in the last place of each iterate.

Imported only by :func:`stereo_ro.horn.iterate`, on first use: numba and its LLVM are for
the processes that solve.
"""

from __future__ import annotations

import numpy as np

from ._jit import jit as _jit

__all__ = ["iterate_fixed"]

# status codes of the kernel, in the order of :data:`STATUS_NAMES`
MAX_ITERATIONS, CONVERGED, MERGED, ABANDONED = 0, 1, 2, 3
STATUS_NAMES = np.array(["max_iterations", "converged", "merged", "abandoned"], dtype=object)


@_jit
def _cost(L, X, i, z, y):
    """``|L^T z|^2`` with ``z = d (x) q`` of start ``i`` (``X[i, 0] = q``, ``X[i, 1] = d``); ``z, y`` scratch."""
    for a in range(4):
        for b in range(4):
            z[4 * a + b] = X[i, 1, a] * X[i, 0, b]
    s = 0.0
    for j in range(16):
        v = 0.0
        for k in range(16):
            v += z[k] * L[k, j]
        s += v * v
    return s


@_jit
def _orthogonalize(X, i, D, alpha, out, o):
    """``out[o] = orthogonalize(X[i] + alpha D)`` (:func:`stereo_ro.horn._orthogonalize_rows`)."""
    nq = nd = p = 0.0
    for a in range(4):
        qa = X[i, 0, a] + alpha * D[0, a]
        da = X[i, 1, a] + alpha * D[1, a]
        out[o, 0, a] = qa
        out[o, 1, a] = da
        nq += qa * qa
        nd += da * da
        p += qa * da
    S = nq + nd
    k = -2.0 * p / (S + np.sqrt(max(S * S - 4.0 * p * p, 0.0)))
    n0 = n1 = 0.0
    for a in range(4):
        qa, da = out[o, 0, a], out[o, 1, a]
        q2, d2 = qa + k * da, da + k * qa
        out[o, 0, a] = q2
        out[o, 1, a] = d2
        n0 += q2 * q2
        n1 += d2 * d2
    n0, n1 = np.sqrt(n0), np.sqrt(n1)
    for a in range(4):
        out[o, 0, a] /= n0
        out[o, 1, a] /= n1


@_jit
def _solve6(H, g, c):
    """``H c = g`` (6x6) by Gaussian elimination with partial pivoting; False on an exact zero pivot
    (where LAPACK's ``gesv`` raises)."""
    for j in range(6):
        c[j] = g[j]
    for col in range(6):
        p, best = col, abs(H[col, col])
        for r in range(col + 1, 6):
            if abs(H[r, col]) > best:
                p, best = r, abs(H[r, col])
        if best == 0.0:
            return False
        if p != col:
            for j in range(6):
                H[col, j], H[p, j] = H[p, j], H[col, j]
            c[col], c[p] = c[p], c[col]
        inv = 1.0 / H[col, col]
        for r in range(col + 1, 6):
            f = H[r, col] * inv
            if f != 0.0:
                for j in range(col + 1, 6):
                    H[r, j] -= f * H[col, j]
                c[r] -= f * c[col]
    for r in range(5, -1, -1):
        v = c[r]
        for j in range(r + 1, 6):
            v -= H[r, j] * c[j]
        c[r] = v / H[r, r]
    return True


@_jit
def _step(L, LK, omega_neg, alphas, X, i, cost, Xn, ws):
    """One step of start ``i`` (:func:`stereo_ro.horn._step`) into ``Xn[0]``.

    Returns ``(ok, cost, found, step)``; ``ok`` False for a singular system.
    """
    z, y, zLK, G, H, g, c, D, Xc = ws
    for a in range(4):
        for b in range(4):
            z[4 * a + b] = X[i, 1, a] * X[i, 0, b]
    for j in range(118):
        v = 0.0
        for k in range(16):
            v += z[k] * LK[k, j]
        zLK[j] = v
    # G = Y Y^T, Y = zLK[:112] as (7, 16): only the rows and columns 1..6 and column 0 are used
    for a in range(1, 7):
        for b in range(a, 7):
            v = 0.0
            for k in range(16):
                v += zLK[16 * a + k] * zLK[16 * b + k]
            G[a, b] = v
            G[b, a] = v
        v = 0.0
        for k in range(16):
            v += zLK[16 * a + k] * zLK[k]
        g[a - 1] = v
    for a in range(6):
        for b in range(6):
            H[a, b] = G[a + 1, b + 1] + zLK[112 + a] * zLK[112 + b]
    if not _solve6(H, g, c):
        return False, cost, False, 0.0
    # delta = (Omega q, Omega d), Omega = (c @ omega_neg).reshape(4, 4)
    length = 0.0
    for r in range(2):
        for a in range(4):
            v = 0.0
            for b in range(4):
                w = 0.0
                for k in range(6):
                    w += c[k] * omega_neg[k, 4 * a + b]
                v += w * X[i, r, b]
            D[r, a] = v
            length += v * v
    length = np.sqrt(length)
    _orthogonalize(X, i, D, 1.0, Xn, 0)
    cn = _cost(L, Xn, 0, z, y)
    if cn < cost:
        return True, cn, True, length
    for j in range(alphas.shape[0]):
        _orthogonalize(X, i, D, alphas[j], Xc, 0)
        cc = _cost(L, Xc, 0, z, y)
        if cc < cost:
            for r in range(2):
                for a in range(4):
                    Xn[0, r, a] = Xc[0, r, a]
            return True, cc, True, alphas[j] * length
    for r in range(2):
        for a in range(4):
            Xn[0, r, a] = X[i, r, a]
    return True, cost, False, 0.0


@_jit
def _iterate(L, LK, omega_neg, alphas, X, cost, max_iterations, step_tolerance, min_progress, patience,
             abandon_step, merge, tol):
    """The loop of :func:`iterate_fixed`; ``X`` (S, 2, 4) and ``cost`` (S,) updated in place.

    Returns ``ok, iterations, status, merged_into``.
    """
    S = X.shape[0]
    tiny = np.finfo(np.float64).tiny
    iterations = np.zeros(S, np.int64)
    status = np.zeros(S, np.int64)
    merged_into = np.full(S, -1, np.int64)
    converged = np.zeros(S, np.bool_)
    running = np.ones(S, np.bool_)
    slow = np.zeros(S, np.int64)
    Xa = X.copy()  # the running iterates (X holds the stopped ones and the merge targets)
    ca = cost.copy()
    stop = np.zeros(S, np.bool_)
    done = np.zeros(S, np.bool_)
    Xn = np.empty((1, 2, 4))
    ws = (np.empty(16), np.empty(16), np.empty(118), np.empty((7, 7)), np.empty((6, 6)), np.empty(6),
          np.empty(6), np.empty((2, 4)), np.empty((1, 2, 4)))
    n_running = S
    any_conv = False
    it = 0
    for it in range(1, max_iterations + 1):
        any_stop = False
        any_done = False
        for i in range(S):
            if not running[i]:
                continue
            ok, cn, found, step = _step(L, LK, omega_neg, alphas, Xa, i, ca[i], Xn, ws)
            if not ok:
                return False, iterations, status, merged_into
            progress = (ca[i] - cn) / max(ca[i], tiny)
            for r in range(2):
                for a in range(4):
                    Xa[i, r, a] = Xn[0, r, a]
            ca[i] = cn
            done[i] = (not found) or step < step_tolerance
            if progress < min_progress and step > abandon_step:
                slow[i] += 1
            else:
                slow[i] = 0
            stop[i] = done[i] or slow[i] >= patience
            any_done = any_done or done[i]
            any_stop = any_stop or stop[i]
        if any_done:
            for i in range(S):
                if running[i] and done[i]:
                    converged[i] = True
                    any_conv = True
                    for r in range(2):
                        for a in range(4):
                            X[i, r, a] = Xa[i, r, a]
        all_stop = True
        for i in range(S):
            if running[i] and not stop[i]:
                all_stop = False
        if merge and any_conv and not all_stop:
            for i in range(S):
                if not running[i] or stop[i]:
                    continue
                for k in range(S):  # the converged starts in index order (np.flatnonzero)
                    if not converged[k]:
                        continue
                    qq = qd = dq = dd = 0.0
                    for a in range(4):
                        qq += Xa[i, 0, a] * X[k, 0, a]
                        qd += Xa[i, 0, a] * X[k, 1, a]
                        dq += Xa[i, 1, a] * X[k, 0, a]
                        dd += Xa[i, 1, a] * X[k, 1, a]
                    if ((abs(qq) > tol and abs(dd) > tol)) or (abs(qd) > tol and abs(dq) > tol):
                        status[i] = MERGED
                        merged_into[i] = k
                        stop[i] = True
                        any_stop = True
                        break
        if any_stop:
            for i in range(S):
                if not running[i] or not stop[i]:
                    continue
                if done[i]:
                    status[i] = CONVERGED
                elif slow[i] >= patience:
                    status[i] = ABANDONED  # also over a merge in the same step, as the NumPy form
                for r in range(2):
                    for a in range(4):
                        X[i, r, a] = Xa[i, r, a]
                cost[i] = ca[i]
                iterations[i] = it
                running[i] = False
                n_running -= 1
            if n_running == 0:
                break
    for i in range(S):
        if running[i]:
            for r in range(2):
                for a in range(4):
                    X[i, r, a] = Xa[i, r, a]
            cost[i] = ca[i]
            iterations[i] = it
    return True, iterations, status, merged_into


def iterate_fixed(root, X, cost, alphas, omega_neg, *, max_iterations, step_tolerance, min_progress, patience,
                  abandon_step, merge_tolerance):
    """:func:`stereo_ro.horn.iterate` without ``weights_update``, compiled.

    Parameters
    ----------
    root : tuple
        :func:`stereo_ro.horn._root` of the moment matrix.
    X : (S, 2, 4) ndarray
        Orthonormal starts ``(q, d)`` as rows.
    cost : (S,) ndarray
        Their costs (:func:`stereo_ro.horn._cost_rows`).
    alphas : (K,) ndarray
        The step halvings.
    omega_neg : (6, 16) ndarray
        Minus the generator table.

    Returns
    -------
    tuple or None
        ``X, cost, iterations, status (str), merged_into``; None when a step's system is
        singular (the caller then runs the NumPy form, with its least-squares fallback).
    """
    Xk = np.array(X, dtype=np.float64, order="C")
    ck = np.array(cost, dtype=np.float64)
    merge = merge_tolerance is not None
    tol = 1.0 - merge_tolerance if merge else 0.0
    ok, iterations, status, merged_into = _iterate(
        np.ascontiguousarray(root[0]), np.ascontiguousarray(root[1]), np.ascontiguousarray(omega_neg),
        np.ascontiguousarray(alphas, dtype=np.float64), Xk, ck, int(max_iterations), float(step_tolerance),
        float(min_progress), int(patience), float(abandon_step), merge, float(tol))
    if not ok:
        return None
    return Xk, ck, iterations, STATUS_NAMES[status], merged_into
