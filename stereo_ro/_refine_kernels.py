"""Compiled form of :func:`stereo_ro.solver._refine_exact`: Levenberg-Marquardt on the Sampson error (numba).

The NumPy refinement on a few hundred pairs is bounded by NumPy's per-call overhead (an
evaluation with its Jacobian is about 25 array calls). The kernel runs the same iteration,
the same damping, acceptance and convergence rules, the residuals and the Jacobian of
:func:`stereo_ro.solver._sampson` (general direction covariances) and
:func:`stereo_ro.solver._sampson_isotropic` (isotropic ones, given by their scales) pair by
pair in loops. Only rounding differs.

Imported only by :func:`stereo_ro.solver._refine_exact`, on first use.
"""

from __future__ import annotations

import numpy as np

from ._jit import jit as _jit

__all__ = ["refine"]


@_jit
def _tangent_basis(b, B):
    """:func:`stereo_ro.geometry.tangent_basis` of the unit ``b`` (3,) into ``B`` (3, 2)."""
    x, y, z = b[0], b[1], b[2]
    ax, ay, az = abs(x), abs(y), abs(z)
    if ax <= ay and ax <= az:
        e0, e1, e2 = 0.0, z, -y
    elif ay <= az:
        e0, e1, e2 = -z, 0.0, x
    else:
        e0, e1, e2 = y, -x, 0.0
    s = 1.0 / np.sqrt(e0 ** 2 + e1 ** 2 + e2 ** 2)
    e0, e1, e2 = e0 * s, e1 * s, e2 * s
    B[0, 0], B[1, 0], B[2, 0] = e0, e1, e2
    B[0, 1], B[1, 1], B[2, 1] = y * e2 - z * e1, z * e0 - x * e2, x * e1 - y * e0


@_jit
def _evaluate(lT, rT, cov_l, cov_r, inv_l, inv_r, iso, R, b, B, res, J):
    """Residuals ``e / sqrt V`` (N,) and Jacobian (5, N) in the basis ``B``; returns the cost ``sum res^2``."""
    tiny = np.finfo(np.float64).tiny
    b0, b1, b2 = b[0], b[1], b[2]
    cost = 0.0
    for n in range(lT.shape[1]):
        l0, l1, l2 = lT[0, n], lT[1, n], lT[2, n]
        r0, r1, r2 = rT[0, n], rT[1, n], rT[2, n]
        p0 = R[0, 0] * l0 + R[0, 1] * l1 + R[0, 2] * l2  # l' = R l
        p1 = R[1, 0] * l0 + R[1, 1] * l1 + R[1, 2] * l2
        p2 = R[2, 0] * l0 + R[2, 1] * l1 + R[2, 2] * l2
        u0, u1, u2 = r1 * b2 - r2 * b1, r2 * b0 - r0 * b2, r0 * b1 - r1 * b0  # r x b
        v0, v1, v2 = b1 * p2 - b2 * p1, b2 * p0 - b0 * p2, b0 * p1 - b1 * p0  # b x l'
        e = u0 * p0 + u1 * p1 + u2 * p2
        e2 = e * e
        bl = b0 * p0 + b1 * p1 + b2 * p2
        lr = p0 * r0 + p1 * r1 + p2 * r2
        c0, c1, c2 = p1 * r2 - p2 * r1, p2 * r0 - p0 * r2, p0 * r1 - p1 * r0  # l' x r
        if iso:
            il, ir = inv_l[n], inv_r[n]
            V = (u0 * u0 + u1 * u1 + u2 * u2 - e2) * il + (v0 * v0 + v1 * v1 + v2 * v2 - e2) * ir
            V = max(V, tiny)
            sq = np.sqrt(V)
            res[n] = e / sq
            br = b0 * r0 + b1 * r1 + b2 * r2
            gain = 1.0 + e2 * (il + ir) / V
            k = e / V
            kr = k * ir * bl
            J[0, n] = ((r0 * bl - b0 * lr) * gain - v0 * kr) / sq
            J[1, n] = ((r1 * bl - b1 * lr) * gain - v1 * kr) / sq
            J[2, n] = ((r2 * bl - b2 * lr) * gain - v2 * kr) / sq
            kl = k * il * br
            w0 = c0 * gain + r0 * kl + p0 * kr
            w1 = c1 * gain + r1 * kl + p1 * kr
            w2 = c2 * gain + r2 * kl + p2 * kr
            J[3, n] = (B[0, 0] * w0 + B[1, 0] * w1 + B[2, 0] * w2) / sq
            J[4, n] = (B[0, 1] * w0 + B[1, 1] * w1 + B[2, 1] * w2) / sq
        else:
            # u in the left frame, where cov_l lives
            a0 = R[0, 0] * u0 + R[1, 0] * u1 + R[2, 0] * u2
            a1 = R[0, 1] * u0 + R[1, 1] * u1 + R[2, 1] * u2
            a2 = R[0, 2] * u0 + R[1, 2] * u1 + R[2, 2] * u2
            gl0 = cov_l[0, 0, n] * a0 + cov_l[0, 1, n] * a1 + cov_l[0, 2, n] * a2
            gl1 = cov_l[1, 0, n] * a0 + cov_l[1, 1, n] * a1 + cov_l[1, 2, n] * a2
            gl2 = cov_l[2, 0, n] * a0 + cov_l[2, 1, n] * a1 + cov_l[2, 2, n] * a2
            gr0 = cov_r[0, 0, n] * v0 + cov_r[0, 1, n] * v1 + cov_r[0, 2, n] * v2
            gr1 = cov_r[1, 0, n] * v0 + cov_r[1, 1, n] * v1 + cov_r[1, 2, n] * v2
            gr2 = cov_r[2, 0, n] * v0 + cov_r[2, 1, n] * v1 + cov_r[2, 2, n] * v2
            V = a0 * gl0 + a1 * gl1 + a2 * gl2 + v0 * gr0 + v1 * gr1 + v2 * gr2
            V = max(V, tiny)
            sq = np.sqrt(V)
            res[n] = e / sq
            h0 = R[0, 0] * gl0 + R[0, 1] * gl1 + R[0, 2] * gl2  # R g_l
            h1 = R[1, 0] * gl0 + R[1, 1] * gl1 + R[1, 2] * gl2
            h2 = R[2, 0] * gl0 + R[2, 1] * gl1 + R[2, 2] * gl2
            bh = b0 * h0 + b1 * h1 + b2 * h2
            s = h0 * r0 + h1 * r1 + h2 * r2 + gr0 * p0 + gr1 * p1 + gr2 * p2
            k = e / V
            J[0, n] = ((r0 * bl - b0 * lr) - k * (r0 * bh + bl * gr0 - b0 * s)) / sq
            J[1, n] = ((r1 * bl - b1 * lr) - k * (r1 * bh + bl * gr1 - b1 * s)) / sq
            J[2, n] = ((r2 * bl - b2 * lr) - k * (r2 * bh + bl * gr2 - b2 * s)) / sq
            # (R g_l) x r + l' x g_r
            d0 = (h1 * r2 - h2 * r1) + (p1 * gr2 - p2 * gr1)
            d1 = (h2 * r0 - h0 * r2) + (p2 * gr0 - p0 * gr2)
            d2 = (h0 * r1 - h1 * r0) + (p0 * gr1 - p1 * gr0)
            w0, w1, w2 = c0 - k * d0, c1 - k * d1, c2 - k * d2
            J[3, n] = (B[0, 0] * w0 + B[1, 0] * w1 + B[2, 0] * w2) / sq
            J[4, n] = (B[0, 1] * w0 + B[1, 1] * w1 + B[2, 1] * w2) / sq
        cost += res[n] * res[n]
    return cost


@_jit
def _exp_so3(w, out):
    """:func:`stereo_ro.solver._exp_so3` of ``w`` (3,) into ``out`` (3, 3)."""
    x, y, z = w[0], w[1], w[2]
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-16:
        a, c = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = np.sqrt(theta2)
        a, c = np.sin(theta) / theta, (1.0 - np.cos(theta)) / theta2
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    KK = K @ K
    for i in range(3):
        for j in range(3):
            out[i, j] = (1.0 if i == j else 0.0) + a * K[i, j] + c * KK[i, j]


@_jit
def _solve5(A, g, x):
    """``A x = -g`` (5x5, ``A`` overwritten) with partial pivoting; False on an exact zero pivot (LAPACK raises)."""
    for j in range(5):
        x[j] = -g[j]
    for col in range(5):
        p, best = col, abs(A[col, col])
        for r in range(col + 1, 5):
            if abs(A[r, col]) > best:
                p, best = r, abs(A[r, col])
        if best == 0.0:
            return False
        if p != col:
            for j in range(5):
                A[col, j], A[p, j] = A[p, j], A[col, j]
            x[col], x[p] = x[p], x[col]
        inv = 1.0 / A[col, col]
        for r in range(col + 1, 5):
            f = A[r, col] * inv
            if f != 0.0:
                for j in range(col + 1, 5):
                    A[r, j] -= f * A[col, j]
                x[r] -= f * x[col]
    for r in range(4, -1, -1):
        v = x[r]
        for j in range(r + 1, 5):
            v -= A[r, j] * x[j]
        x[r] = v / A[r, r]
    return np.isfinite(x[0]) and np.isfinite(x[1]) and np.isfinite(x[2]) and np.isfinite(x[3]) \
        and np.isfinite(x[4])


@_jit
def _lm(lT, rT, cov_l, cov_r, inv_l, inv_r, iso, R, b, max_iterations, step_sigmas2):
    """The loop of :func:`refine`: returns ``R, b, cost, iterations, res, J``."""
    N = lT.shape[1]
    R = R.copy()
    b = b.copy()
    B = np.empty((3, 2))
    _tangent_basis(b, B)
    res, J = np.empty(N), np.empty((5, N))
    res_new, J_new = np.empty(N), np.empty((5, N))
    R_new, b_new, B_new = np.empty((3, 3)), np.empty(3), np.empty((3, 2))
    H, A, g, step, dR = np.empty((5, 5)), np.empty((5, 5)), np.empty(5), np.empty(5), np.empty((3, 3))
    cost = _evaluate(lT, rT, cov_l, cov_r, inv_l, inv_r, iso, R, b, B, res, J)
    mu = 1e-4
    it = 0
    for it in range(1, max_iterations + 1):
        for a in range(5):
            s = 0.0
            for n in range(N):
                s += J[a, n] * res[n]
            g[a] = s
            for c in range(a, 5):
                s = 0.0
                for n in range(N):
                    s += J[a, n] * J[c, n]
                H[a, c] = s
                H[c, a] = s
        noise2 = cost / max(N - 5, 1)
        accepted = False
        cost_new = cost
        for trial in range(12):
            for a in range(5):
                for c in range(5):
                    A[a, c] = H[a, c]
                A[a, a] += mu * (H[a, a] + 1e-12)
            if not _solve5(A, g, step):
                mu *= 10.0
                continue
            if trial == 0:
                q = 0.0
                for a in range(5):
                    for c in range(5):
                        q += step[a] * H[a, c] * step[c]
                if q < step_sigmas2 * noise2:
                    return R, b, cost, it, res, J
            _exp_so3(step[:3], dR)
            for i in range(3):
                for j in range(3):
                    R_new[i, j] = dR[i, 0] * R[0, j] + dR[i, 1] * R[1, j] + dR[i, 2] * R[2, j]
            nb = 0.0
            for i in range(3):
                b_new[i] = b[i] + B[i, 0] * step[3] + B[i, 1] * step[4]
                nb += b_new[i] * b_new[i]
            nb = np.sqrt(nb)
            for i in range(3):
                b_new[i] /= nb
            _tangent_basis(b_new, B_new)
            cost_new = _evaluate(lT, rT, cov_l, cov_r, inv_l, inv_r, iso, R_new, b_new, B_new, res_new, J_new)
            if cost_new <= cost:
                accepted = True
                break
            mu *= 10.0
        if not accepted:
            break  # no damping lowers the error: converged to the arithmetic's limit
        step_norm = np.sqrt(step[0] ** 2 + step[1] ** 2 + step[2] ** 2 + step[3] ** 2 + step[4] ** 2)
        done = (cost - cost_new) <= 1e-10 * cost or step_norm < 1e-10
        R, R_new = R_new, R
        b, b_new = b_new, b
        B, B_new = B_new, B
        res, res_new = res_new, res
        J, J_new = J_new, J
        cost = cost_new
        mu = max(mu / 10.0, 1e-12)
        if done:
            break
    return R, b, cost, it, res, J


_EMPTY_COV = np.empty((3, 3, 0))
_EMPTY = np.empty(0)


def refine(data, R, b, max_iterations, step_sigmas):
    """:func:`stereo_ro.solver._refine_exact` on its ``_RayData``, compiled; the same return values."""
    f = np.float64
    iso = data.cov_l is None
    args = (np.ascontiguousarray(data.l, f), np.ascontiguousarray(data.r, f),
            _EMPTY_COV if iso else np.ascontiguousarray(data.cov_l, f),
            _EMPTY_COV if iso else np.ascontiguousarray(data.cov_r, f),
            np.ascontiguousarray(data.inv_l, f) if iso else _EMPTY,
            np.ascontiguousarray(data.inv_r, f) if iso else _EMPTY, iso)
    R1, b1, cost, it, res, J = _lm(*args, np.ascontiguousarray(R, f), np.ascontiguousarray(b, f),
                                   int(max_iterations), float(step_sigmas) ** 2)
    return R1, b1, float(cost), int(it), (res, J)
