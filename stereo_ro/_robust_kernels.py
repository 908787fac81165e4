"""Compiled loops of :mod:`stereo_ro.robust` (numba): the EM of :func:`stereo_ro.robust.estimate_sigma`.

Its NumPy form is bounded by per-call overhead on a few hundred residuals (six array
operations per iteration, up to 30 iterations, several calls per estimate). The kernel runs
the same iteration and stopping rules; only rounding differs (a sequential sum, libm's exp).

Imported only by :func:`stereo_ro.robust.estimate_sigma`, on first use.
"""

from __future__ import annotations

import numpy as np

from ._jit import jit as _jit

__all__ = ["em_sigma"]


@_jit
def _em_sigma(residuals, sigma0, iterations):
    L = 25.0 * sigma0
    n = 0
    for x in residuals:
        if abs(x) < L:
            n += 1
    if n < 5:
        return sigma0, 0.0
    r2 = np.empty(n)
    k = 0
    for x in residuals:
        if abs(x) < L:
            r2[k] = x * x
            k += 1
    sigma, pi = sigma0, 0.5
    root_2pi = np.sqrt(2 * np.pi)
    for _ in range(iterations):
        a = -0.5 / (sigma * sigma)
        c = pi / (root_2pi * sigma)
        u = (1.0 - pi) / (2.0 * L)
        sp = 0.0
        spr = 0.0
        for i in range(n):
            g = np.exp(r2[i] * a) * c
            p = g / (g + u)
            sp += p
            spr += p * r2[i]
        if sp < 5:
            break
        new_sigma = np.sqrt(spr / sp)
        pi = sp / n
        converged = abs(new_sigma - sigma) < 1e-6 * sigma
        sigma = max(new_sigma, 1e-6 * sigma0)
        if converged:
            break
    return sigma, pi


def em_sigma(residuals, sigma0, iterations):
    """:func:`stereo_ro.robust.estimate_sigma`, compiled: ``(sigma, inlier_fraction)``."""
    s, pi = _em_sigma(np.ascontiguousarray(residuals, dtype=np.float64), float(sigma0), int(iterations))
    return float(s), float(pi)
