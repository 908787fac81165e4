"""The noise of matched pairs: Gaussian inliers (one or two scales) and uniform outliers.

The robust estimator (:mod:`stereo_ro.robust`) models each pair's Sampson distance in pixels
as an inlier, ``N(0, sigma^2)``, or an outlier, uniform on ``[-L, L]``, and fits the mixture by
EM (:func:`estimate_sigma`). Real feature matches do not share one noise scale: a keypoint
found at a coarse level of the detector's scale space is located several times less
precisely than one at the finest, so their inlier residuals are a *scale mixture*. Fitted
with one Gaussian, the broad pairs set sigma and pull the weighted least-squares pose as
hard as the sharp ones, which in a narrow field of view (the rotation/translation
confusion) is enough to move the pose by several degrees. A second inlier component gives
each pair its expected precision ``E[1 / sigma^2 | residual]``, and the weighted solve is the
maximum-likelihood pose of that model (iteratively reweighted least squares of a Gaussian
scale mixture). The second component is kept only where the data ask for it, by the
Bayesian information criterion: on Gaussian residuals the model stays the single Gaussian
and every result is what it was (:func:`fit_noise`).

The math core: NumPy, and the numba kernel of :mod:`stereo_ro._noise_kernels` on first use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# The outliers' range, in units of the starting sigma (the same for every model compared).
HALF_WIDTH_SIGMAS = 25.0
# A second inlier component is kept when it lowers the deviance by more than
# BIC_PER_PARAMETER * log(n) per added parameter (two: its sigma and its fraction), the
# Bayesian information criterion's penalty; and only with this many pairs' weight in each
# component (a component of a few pairs is the outliers' business).
BIC_PER_PARAMETER = 1.0
MIN_COMPONENT_PAIRS = 5.0
# Each component's variance has a weak conjugate (inverse-gamma) prior at the single Gaussian's
# variance, worth this many pairs: without it a component collapses onto the few pairs that
# the pose (5 parameters) can fit exactly, the classic singularity of Gaussian mixtures.
PRIOR_PAIRS = 1.0
# EM of the two scales: at most this many iterations, until the deviance moves by less than
# SCALE_MIXTURE_TOL (the decisions compare deviances at the scale of units).
SCALE_MIXTURE_ITERATIONS = 60
SCALE_MIXTURE_TOL = 1e-3
_SQRT_2PI = np.sqrt(2.0 * np.pi)


@dataclass(frozen=True)
class NoiseModel:
    """A fitted noise model of Sampson distances (pixels).

    Attributes
    ----------
    sigmas : tuple of float
        The inlier components' standard deviations, pixels, ascending (one or two).
    fractions : tuple of float
        Each component's share of the pairs within ``half_width`` (the rest are outliers).
    half_width : float
        Outliers are uniform on ``[-half_width, half_width]``, pixels.
    """

    sigmas: tuple
    fractions: tuple
    half_width: float

    @property
    def components(self):
        return len(self.sigmas)

    @property
    def inlier_fraction(self):
        return float(sum(self.fractions))

    @property
    def sigma(self):
        """The inliers' RMS noise, pixels: ``sqrt(sum f_k sigma_k^2 / sum f_k)``."""
        if self.components == 1:
            return float(self.sigmas[0])
        f, s = np.asarray(self.fractions), np.asarray(self.sigmas)
        return float(np.sqrt(np.sum(f * s * s) / max(np.sum(f), 1e-300)))

    def _densities(self, residuals):
        r = np.asarray(residuals, dtype=np.float64)
        return np.array([f * np.exp(-0.5 * (r / s) ** 2) / (_SQRT_2PI * s)
                         for s, f in zip(self.sigmas, self.fractions)])

    def _outlier_density(self):
        return (1.0 - self.inlier_fraction) / (2.0 * self.half_width)

    def posterior(self, residuals):
        """Each pair's posterior probability of being an inlier, (N,), in ``[0, 1]``."""
        if self.components == 1:
            return inlier_posterior(residuals, self.sigmas[0], self.fractions[0], self.half_width)
        g = self._densities(residuals).sum(axis=0)
        return g / np.maximum(g + self._outlier_density(), 1e-300)

    def weights(self, residuals):
        """Each pair's weight in the weighted solve, (N,): ``E[(sigma / sigma_k)^2 | residual]``.

        The posterior expectation of its precision relative to :attr:`sigma` (an outlier's
        is 0), so that ``sigma / sqrt(weight)`` is its standard deviation in the solve. With
        one component it is the inlier posterior.
        """
        if self.components == 1:
            return self.posterior(residuals)
        return self.sigma ** 2 * self.precision_moments(residuals)[0]

    def sigma_scale(self, residuals):
        """Each pair's noise, given that it is an inlier, relative to :attr:`sigma`, (N,).

        ``1 / (sigma * sqrt(E[1 / sigma_k^2 | residual, inlier]))``: ``sigma * sigma_scale``
        is the pair's standard deviation (pixels) where it is solved as an inlier (a pooled
        solve); 1 with one scale.
        """
        r = np.asarray(residuals, dtype=np.float64)
        if self.components == 1:
            return np.ones(r.shape)
        g = self._densities(r)
        mass = g.sum(axis=0)
        precision = (g / np.square(np.asarray(self.sigmas))[:, None]).sum(axis=0) / np.maximum(mass, 1e-300)
        # Far in the tails every density underflows: the broad scale's precision.
        precision = np.where(mass > 0, precision, 1.0 / max(self.sigmas) ** 2)
        return 1.0 / (self.sigma * np.sqrt(precision))

    def information_scale(self, residuals):
        """Each pair's share of its weighted-solve information that the mixture keeps, (N,).

        ``(E[1/s^2 | e] - e^2 Var[1/s^2 | e]) / E[1/s^2 | e]`` clipped to ``[0, 1]`` (Louis'
        identity, pair by pair: what not knowing the pair's scale costs); 1 with one scale.
        A pooled solve that weights the pair by ``1 / (sigma_px sigma_scale)^2`` takes this
        share of it into its covariance.
        """
        r = np.asarray(residuals, dtype=np.float64)
        if self.components == 1:
            return np.ones(r.shape)
        mean, spread = self.precision_moments(r)
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.where(mean > 0, (mean - r * r * spread) / mean, 1.0)
        return np.clip(share, 0.0, 1.0)

    def precision_moments(self, residuals):
        """The posterior mean and variance of each pair's precision ``1 / s^2``, (N,) each
        (1/px^2 and 1/px^4; an outlier's precision is 0)."""
        r = np.asarray(residuals, dtype=np.float64)
        g = self._densities(r)
        total = np.maximum(g.sum(axis=0) + self._outlier_density(), 1e-300)
        prec = 1.0 / np.square(np.asarray(self.sigmas))[:, None]
        mean = (g * prec).sum(axis=0) / total
        return mean, np.maximum((g * prec * prec).sum(axis=0) / total - mean * mean, 0.0)

    def cut(self, min_sigmas, max_sigmas):
        """The |residual| (pixels) where :meth:`posterior` is 1/2, kept within
        ``[min_sigmas, max_sigmas]`` times the broadest component's sigma."""
        if self.components == 1:
            return posterior_cut(self.sigmas[0], self.fractions[0], self.half_width, min_sigmas, max_sigmas)
        s_max = max(self.sigmas)
        lo, hi = min_sigmas * s_max, max_sigmas * s_max
        terms = [(f / (_SQRT_2PI * sg), -0.5 / (sg * sg)) for sg, f in zip(self.sigmas, self.fractions)]
        u = self._outlier_density()

        def above_half(x):  # the posterior at |residual| = x exceeds 1/2: g > u
            return sum(c * math.exp(a * x * x) for c, a in terms) > u

        if above_half(hi):
            return float(hi)
        if not above_half(lo):
            return float(lo)
        for _ in range(60):  # the posterior decreases with |residual|: bisection
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if above_half(mid) else (lo, mid)
        return float(0.5 * (lo + hi))

    def describe(self):
        """A JSON-ready record: the components' sigmas and fractions, pixels."""
        return {"components": self.components, "sigmas_px": [float(s) for s in self.sigmas],
                "fractions": [float(f) for f in self.fractions], "half_width_px": float(self.half_width)}


def estimate_sigma(residuals, sigma0, iterations=30, compiled=True):
    """Noise scale from residuals: EM for a Gaussian (inliers) plus a uniform (outliers).

    The inlier residual (a Sampson distance in pixels) is ``N(0, sigma^2)``; outliers are
    uniform on ``[-L, L]`` with ``L`` the largest residual considered (``25 sigma0``).

    Parameters
    ----------
    residuals : (N,) array_like
    sigma0 : float
        Starting scale.
    compiled : bool
        Run the iteration in the numba kernel of :mod:`stereo_ro._robust_kernels` (the
        same rules; NumPy's per-call overhead is most of this loop's time), imported on
        first use; False runs the NumPy form below.

    Returns
    -------
    sigma : float
    inlier_fraction : float
    """
    if compiled:
        from ._robust_kernels import em_sigma

        return em_sigma(np.ravel(np.asarray(residuals, dtype=np.float64)), sigma0, iterations)
    r = np.abs(np.asarray(residuals, dtype=np.float64))
    L = HALF_WIDTH_SIGMAS * sigma0
    r = r[r < L]
    if r.size < 5:
        return float(sigma0), 0.0
    sigma, pi = float(sigma0), 0.5
    r2 = r * r  # the iterations need only the squares: five array operations each
    for _ in range(iterations):
        g = np.exp(r2 * (-0.5 / (sigma * sigma)))
        g *= pi / (_SQRT_2PI * sigma)
        u = (1.0 - pi) / (2.0 * L)
        p = g / (g + u)
        sp = p.sum()
        if sp < 5:
            break
        new_sigma = float(np.sqrt((p @ r2) / sp))
        pi = float(sp / r.size)
        converged = abs(new_sigma - sigma) < 1e-6 * sigma
        sigma = max(new_sigma, 1e-6 * sigma0)
        if converged:
            break
    return sigma, pi


def inlier_posterior(residuals, sigma, fraction, half_width):
    """Posterior probability of being an inlier under the mixture of :func:`estimate_sigma`.

    Parameters
    ----------
    residuals : (N,) array_like
        Sampson distances, pixels.
    sigma : float
        Inlier noise, pixels.
    fraction : float
        Inlier fraction among the residuals below ``half_width``.
    half_width : float
        Outliers are uniform on ``[-half_width, half_width]``, pixels.

    Returns
    -------
    (N,) ndarray
        In ``[0, 1]``; 1/2 at :func:`posterior_cut`.
    """
    r = np.asarray(residuals, dtype=np.float64)
    g = fraction * np.exp(-0.5 * (r / sigma) ** 2) / (_SQRT_2PI * sigma)
    u = (1.0 - fraction) / (2.0 * half_width)
    return g / np.maximum(g + u, 1e-300)


def posterior_cut(sigma, fraction, half_width, min_sigmas, max_sigmas):
    """The |residual| (pixels) where :func:`inlier_posterior` is 1/2, within
    ``[min_sigmas, max_sigmas]`` sigmas."""
    u = (1.0 - fraction) / (2.0 * half_width)
    ratio = fraction / (_SQRT_2PI * sigma * max(u, 1e-300))
    k = np.sqrt(2.0 * np.log(ratio)) if ratio > 1.0 else 0.0
    return float(np.clip(k, min_sigmas, max_sigmas) * sigma)


def _scale_mixture_em(r2, sigma, fraction, L, valid_count, total_count, iterations=SCALE_MIXTURE_ITERATIONS,
                      start=None, compiled=True):
    """EM of two zero-mean Gaussians plus a uniform on ``[-L, L]`` over squared residuals.

    ``r2`` holds the valid pairs' squares; ``valid_count`` of ``total_count`` pairs can be
    inliers (the others count as outliers). Each variance is the posterior mode under a prior
    of ``PRIOR_PAIRS`` pairs at ``sigma^2`` (the single Gaussian's). ``start``: a two-scale
    :class:`NoiseModel` to start from (the previous pass's), else a split of ``sigma``.
    ``compiled``: the iteration in :mod:`stereo_ro._noise_kernels` (the same rules), else
    NumPy. Returns ``(sigmas, fractions)`` of the pairs in ``total_count``, or None where a
    component empties.
    """
    if start is not None and start.components == 2:
        s, f = np.array(start.sigmas, dtype=np.float64), np.array(start.fractions, dtype=np.float64)
    else:
        s = np.array([0.6 * sigma, 1.6 * sigma])
        f = np.array([0.5, 0.5]) * fraction * valid_count / total_count
    if compiled:
        from ._noise_kernels import scale_mixture_em

        return scale_mixture_em(r2, sigma, s, f, L, total_count, iterations, SCALE_MIXTURE_TOL, PRIOR_PAIRS)
    u0 = 1.0 / (2.0 * L)
    previous = np.inf
    for _ in range(iterations):
        g = f[:, None] * np.exp(-0.5 * r2[None, :] / (s * s)[:, None]) / (_SQRT_2PI * s)[:, None]
        total = g.sum(axis=0) + (1.0 - f.sum()) * u0
        p = g / np.maximum(total, 1e-300)
        mass = p.sum(axis=1)
        if np.any(mass < 1.0):
            return None
        s = np.sqrt((p @ r2 + PRIOR_PAIRS * sigma * sigma) / (mass + PRIOR_PAIRS))
        f = mass / total_count
        f *= min(1.0, (1.0 - 1e-9) / f.sum())  # the outliers keep a density: a pair beyond L is one
        deviance = -2.0 * np.sum(np.log(np.maximum(total, 1e-300)))
        if abs(previous - deviance) < SCALE_MIXTURE_TOL:
            break
        previous = deviance
    order = np.argsort(s)
    return s[order], f[order]


def fit_noise(residuals, sigma0, components="auto", start=None):
    """The noise model of :func:`estimate_sigma`, with a second inlier scale where the data ask.

    The single Gaussian (:func:`estimate_sigma`, outliers uniform on ``25 sigma0``) and the
    two-scale mixture (EM from it) are both fitted to the residuals within that range; the
    second is kept when its deviance is lower by more than the Bayesian information
    criterion's penalty for its two extra parameters (``2 log n``) and each of its
    components holds at least ``MIN_COMPONENT_PAIRS`` pairs.

    Parameters
    ----------
    residuals : (N,) array_like
        Sampson distances, pixels.
    sigma0 : float
        Starting scale, pixels.
    components : {"auto", 1, 2}
    start : NoiseModel, optional
        A two-scale fit to start the EM from (the previous pass's, at a nearby pose).

    Returns
    -------
    NoiseModel
    """
    sigma, fraction = estimate_sigma(residuals, sigma0)
    L = HALF_WIDTH_SIGMAS * sigma0
    single = NoiseModel((float(sigma),), (float(fraction),), float(L))
    if components == 1:
        return single
    r = np.abs(np.asarray(residuals, dtype=np.float64))
    r = r[r < L]
    n = r.size
    if n < 2 * MIN_COMPONENT_PAIRS or fraction <= 0.0:
        return single
    r2 = r * r
    mixture = _scale_mixture_em(r2, sigma, fraction, L, n, n, start=start)
    if mixture is None:
        return single
    s, f = mixture
    double = NoiseModel(tuple(float(v) for v in s), tuple(float(v) for v in f), float(L))
    if components == 2:
        return double
    if np.min(f) * n < MIN_COMPONENT_PAIRS:
        return single
    gain = _deviance(single, r2, np.ones(n, bool)) - _deviance(double, r2, np.ones(n, bool))
    return double if gain > 2.0 * BIC_PER_PARAMETER * np.log(n) else single


def _deviance(model, r2, valid):
    g = np.zeros_like(r2)
    for s, f in zip(model.sigmas, model.fractions):
        g += f * np.exp(-0.5 * r2 / (s * s)) / (_SQRT_2PI * s)
    g = np.where(valid, g, 0.0)
    return float(-2.0 * np.sum(np.log(np.maximum(g + (1.0 - model.inlier_fraction) / (2.0 * model.half_width),
                                                 1e-300))))


def mixture_deviance(res, behind, sigma0, half_width, components=1, iterations=30):
    """``-2 log`` likelihood of residuals under the fitted mixture, for comparing poses.

    The model of :func:`fit_noise` with ``components`` inlier scales and a fixed outlier
    range ``[-half_width, half_width]`` (the same for every pose compared, so the deviances
    are comparable), fitted by EM over all pairs; a pair behind a camera (``behind``) or
    beyond the range cannot be an inlier. For two poses of the same pairs the difference of
    deviances is the likelihood-ratio statistic: without outliers and with one component it
    is ``N log(cost_1 / cost_0)``, about the chi-square difference.

    Parameters
    ----------
    res : (N,) ndarray
        Sampson distances, pixels.
    behind : (N,) ndarray of bool
    sigma0 : float
        Starting noise scale, pixels.
    half_width : float
        Pixels.
    components : {1, 2}
        The inlier scales of the model (two: EM from the one-scale fit; where a component
        empties, the one-scale deviance).

    Returns
    -------
    float
    """
    r2 = res * res
    valid = ~behind & (np.abs(res) < half_width)
    u0 = 1.0 / (2.0 * half_width)
    sigma, pi = float(sigma0), 0.9
    for _ in range(iterations):
        g = np.where(valid, np.exp(r2 * (-0.5 / (sigma * sigma))), 0.0) * (pi / (_SQRT_2PI * sigma))
        p = g / (g + (1.0 - pi) * u0)
        sp = float(p.sum())
        if sp < 1.0:
            break
        new_sigma = max(float(np.sqrt((p @ r2) / sp)), 1e-6 * sigma0)
        pi = min(max(sp / len(res), 1e-9), 1.0 - 1e-9)
        converged = abs(new_sigma - sigma) < 1e-5 * sigma  # the deviance to ~1e-4 of a unit
        sigma = new_sigma
        if converged:
            break
    g = np.where(valid, np.exp(r2 * (-0.5 / (sigma * sigma))), 0.0) * (pi / (_SQRT_2PI * sigma))
    deviance = float(-2.0 * np.sum(np.log(g + (1.0 - pi) * u0)))
    if components == 1:
        return deviance
    mixture = _scale_mixture_em(r2[valid], sigma, pi * len(res) / max(int(valid.sum()), 1), half_width,
                                int(valid.sum()), len(res))
    if mixture is None:
        return deviance
    double = NoiseModel(tuple(mixture[0]), tuple(mixture[1]), float(half_width))
    return _deviance(double, r2, valid)


def two_scale_penalty(res, sigma0):
    """The Bayesian information criterion's penalty of the second inlier scale: its two
    parameters times ``log n`` (``n``: the pairs within the outliers' range)."""
    n = int(np.sum(np.abs(np.asarray(res)) < HALF_WIDTH_SIGMAS * sigma0))
    return 2.0 * BIC_PER_PARAMETER * np.log(max(n, 2))


def _deviance_of(res, sigma0, components):
    r = np.asarray(res, dtype=np.float64)
    return mixture_deviance(r, np.zeros(r.shape, bool), sigma0, HALF_WIDTH_SIGMAS * sigma0, components)


def may_have_two_scales(res, sigma0):
    """The screen before a two-scale solve: two inlier scales fit these residuals better
    than one by at least half the penalty (:func:`two_scale_penalty`).

    First the cheap necessary sign: the kurtosis of the residuals weighted by their inlier
    posterior under the one-scale fit exceeds a Gaussian's, 3 (a scale mixture's is larger).
    """
    r = np.asarray(res, dtype=np.float64)
    model = fit_noise(r, sigma0, 1)
    p = model.posterior(r) * (np.abs(r) < model.half_width)
    r2 = r * r
    m2, m4 = float(p @ r2), float(p @ (r2 * r2))
    if m4 * float(p.sum()) <= 3.0 * m2 * m2:
        return False
    return _deviance_of(r, sigma0, 1) - _deviance_of(r, sigma0, 2) > 0.5 * two_scale_penalty(r, sigma0)


def two_scale_gain(res_one, res_two, sigma0):
    """Deviance of the one-scale model at its pose minus the two-scale model's at its own.

    Each model fitted by :func:`mixture_deviance` (over every pair, the outliers' range
    ``25 sigma0`` for both) to the residuals of the pose solved under it: the
    likelihood-ratio statistic of the two models, each maximised over the pose too.
    """
    return _deviance_of(res_one, sigma0, 1) - _deviance_of(res_two, sigma0, 2)
