"""Compiled loop of :mod:`stereo_ro.noise` (numba): the EM of the two-scale mixture.

Its NumPy form is bounded by per-call overhead (a dozen array operations per iteration, up
to 60 iterations, a few calls per soft pass). The kernel runs the same iteration, prior and
stopping rule; only rounding differs (sequential sums, libm's exp).

Imported only by :func:`stereo_ro.noise._scale_mixture_em`, on first use.
"""

from __future__ import annotations

import numpy as np

from ._jit import jit as _jit

__all__ = ["scale_mixture_em"]


@_jit
def _em(r2, sigma, s1, s2, f1, f2, L, total_count, iterations, tol, prior_pairs):
    """(ok, s1, s2, f1, f2) after the EM; ok False where a component's mass fell below 1."""
    root_2pi = np.sqrt(2.0 * np.pi)
    u0 = 1.0 / (2.0 * L)
    prior = prior_pairs * sigma * sigma
    previous = np.inf
    n = r2.shape[0]
    for _ in range(iterations):
        a1, a2 = -0.5 / (s1 * s1), -0.5 / (s2 * s2)
        c1, c2 = f1 / (root_2pi * s1), f2 / (root_2pi * s2)
        u = (1.0 - f1 - f2) * u0
        m1 = m2 = q1 = q2 = 0.0
        deviance = 0.0
        for i in range(n):
            g1 = c1 * np.exp(r2[i] * a1)
            g2 = c2 * np.exp(r2[i] * a2)
            total = g1 + g2 + u
            if total < 1e-300:
                total = 1e-300
            p1, p2 = g1 / total, g2 / total
            m1 += p1
            m2 += p2
            q1 += p1 * r2[i]
            q2 += p2 * r2[i]
            deviance -= 2.0 * np.log(total)
        if m1 < 1.0 or m2 < 1.0:
            return False, s1, s2, f1, f2
        s1 = np.sqrt((q1 + prior) / (m1 + prior_pairs))
        s2 = np.sqrt((q2 + prior) / (m2 + prior_pairs))
        f1, f2 = m1 / total_count, m2 / total_count
        cap = (1.0 - 1e-9) / (f1 + f2)
        if cap < 1.0:  # the outliers keep a density: a pair beyond L is one
            f1 *= cap
            f2 *= cap
        if abs(previous - deviance) < tol:
            break
        previous = deviance
    return True, s1, s2, f1, f2


def scale_mixture_em(r2, sigma, s, f, L, total_count, iterations, tol, prior_pairs):
    """The EM of :func:`stereo_ro.noise._scale_mixture_em`: ``(sigmas, fractions)`` ascending, or None."""
    ok, s1, s2, f1, f2 = _em(np.ascontiguousarray(r2, dtype=np.float64), float(sigma), float(s[0]), float(s[1]),
                             float(f[0]), float(f[1]), float(L), float(total_count), int(iterations), float(tol),
                             float(prior_pairs))
    if not ok:
        return None
    sig, frac = np.array([s1, s2]), np.array([f1, f2])
    order = np.argsort(sig)
    return sig[order], frac[order]
