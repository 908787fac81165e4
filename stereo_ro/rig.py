"""One relative orientation from many image pairs of a rigid rig.

Every pair of a rig shares one ``R`` and ``t``. :func:`pool_pairs` pools the inlier rays of
all pairs into one weighted Horn solve (each ray weighted by its own pair's noise and its
camera's Jacobian, so the error is in pixels of each image) and flags the pairs that
disagree with the pooled pose.

The test of a pair ``k`` is the increase of its own weighted error when it is held to the
pooled pose instead of its own best pose (near the pooled one)::

    delta_chi2_k = sum_i r_i(pooled)^2 - sum_i r_i(own)^2,     r_i = e_i / sqrt(V_i)

With the noise model right and the pair consistent, ``delta_chi2_k`` is chi-square with 5
degrees of freedom (the pose's), whatever the pair's geometry: a pair that determines the
pose poorly (few, planar points, a short baseline) may differ by degrees without being
flagged, and a strong pair is flagged for a hundredth of a degree. The statistic is divided by the
pooled fit's residual variance (in units of the pairs' sigmas, when above 1), so noise that
every pair shares (an imperfect lens model) does not flag them all. The worst pair beyond
the ``flag_probability`` quantile is left out and the pose solved again, until none is
left or ``max_flagged_fraction`` of the pairs is out; with the worst go the next ones beyond
the quantile while together they are a small part of the rays (:class:`FlagRounds`), so that
the chance flags of a large job take a round, not a round each.

Pure NumPy/SciPy (math core): rays in, no files, no OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import gammaincc, gammainccinv  # scipy.stats costs a second to import

from .errors import InputError
from .geometry import direction_angle, rotation_angle
from .solver import relative_orientation, sampson_residuals, with_information

__all__ = ["PairObservations", "PooledResult", "pool_pairs"]

DOF = 5


@dataclass
class PairObservations:
    """The inlier rays of one pair and their noise.

    Attributes
    ----------
    name : str
    rays_left, rays_right : (N, 3) ndarray
        Unit rays of the pair's inliers.
    jacobian_left, jacobian_right : (N, 3, 2) ndarray
        ``d ray / d pixel`` (radians per pixel).
    sigma_px : float
        The pair's noise estimate, pixels per coordinate.
    R, t : ndarray or None
        The pair's own pose, for the record (``X_right = R @ X_left + t``).
    sigma_scale : (N,) ndarray or None
        Each ray's noise relative to ``sigma_px`` (the pair's noise model gives each inlier
        its own where the inliers have two scales: :mod:`stereo_ro.noise`); None: all 1.
    information_scale : (N,) ndarray or None
        Each ray's share of its weight's information that the noise model keeps (in
        ``[0, 1]``; the pooled covariance takes this share: :mod:`stereo_ro.noise`); None: all 1.
    """

    name: str
    rays_left: np.ndarray
    rays_right: np.ndarray
    jacobian_left: np.ndarray
    jacobian_right: np.ndarray
    sigma_px: float
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    sigma_scale: np.ndarray | None = None
    information_scale: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.rays_left)
        shapes = {"rays_left": (n, 3), "rays_right": (n, 3), "jacobian_left": (n, 3, 2), "jacobian_right": (n, 3, 2)}
        for key, shape in shapes.items():
            a = np.asarray(getattr(self, key), dtype=np.float64)
            if a.shape != shape:
                raise InputError(f"{self.name}: {key}: expected shape {shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise InputError(f"{self.name}: {key}: contains NaN or inf")
            setattr(self, key, a)
        s = float(self.sigma_px)
        if not np.isfinite(s) or s <= 0:
            raise InputError(f"{self.name}: sigma_px: expected a positive number, got {self.sigma_px!r}")
        self.sigma_px = s
        if self.sigma_scale is not None:
            a = np.asarray(self.sigma_scale, dtype=np.float64)
            if a.shape != (n,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
                raise InputError(f"{self.name}: sigma_scale: expected {n} positive finite values")
            self.sigma_scale = a
        if self.information_scale is not None:
            a = np.asarray(self.information_scale, dtype=np.float64)
            if a.shape != (n,) or not np.all((a >= 0) & (a <= 1)):
                raise InputError(f"{self.name}: information_scale: expected {n} values in [0, 1]")
            self.information_scale = a

    @property
    def sigmas_px(self):
        """Each ray's noise, pixels per coordinate, (N,)."""
        sigma = np.full(len(self.rays_left), self.sigma_px)
        return sigma if self.sigma_scale is None else sigma * self.sigma_scale

    def covariances(self):
        """Direction covariances ``sigma^2 J J^T`` of both rays, (N, 3, 3) each."""
        s2 = self.sigma_px ** 2 if self.sigma_scale is None else (self.sigmas_px ** 2)[:, None, None]
        return (s2 * np.einsum("nik,njk->nij", self.jacobian_left, self.jacobian_left),
                s2 * np.einsum("nik,njk->nij", self.jacobian_right, self.jacobian_right))


@dataclass
class PooledResult:
    """The pooled pose of a rig and the verdict on each pair.

    Attributes
    ----------
    solution : stereo_ro.RelativeOrientation
        The weighted Horn solution on the rays of the pairs used.
    used : list of str
        Names of the pairs in the pooled solve.
    flagged : list of dict
        Pairs left out: ``name``, ``reason``, ``delta_chi2``, ``rotation_deg`` and
        ``baseline_deg`` (their own pose against the pooled one, when they have one).
    pairs : list of dict
        Every pair: ``name``, ``rays``, ``used``, ``delta_chi2`` (against the final pose),
        ``p_value``, ``rms_px`` (pooled pose), ``rotation_deg``, ``baseline_deg``.
    noise_scale2 : float
        The divisor of ``delta_chi2`` (at least 1).
    threshold : float
        The ``delta_chi2`` beyond which a pair is flagged.
    rays : int
        Rays in the pooled solve.
    """

    solution: object
    used: list
    flagged: list
    pairs: list
    threshold: float
    rays: int
    noise_scale2: float = 1.0
    info: dict = field(default_factory=dict)


def _stack(obs):
    rl = np.concatenate([o.rays_left for o in obs])
    rr = np.concatenate([o.rays_right for o in obs])
    jl = np.concatenate([o.jacobian_left for o in obs])
    jr = np.concatenate([o.jacobian_right for o in obs])
    sigma = np.concatenate([o.sigmas_px for o in obs])
    return rl, rr, jl, jr, sigma


def _solve(obs, initial_pose, rng, solver_options):
    rl, rr, jl, jr, sigma = _stack(obs)
    solution = relative_orientation(rl, rr, sigma_left=sigma, sigma_right=sigma, ray_jacobian_left=jl,
                                    ray_jacobian_right=jr, initial_pose=initial_pose, rng=rng, **solver_options)
    if all(o.information_scale is None for o in obs):
        return solution
    return _kept_information_covariance(solution, obs)


def _kept_information_covariance(solution, obs):
    """``solution`` with the covariance of the information the rays' noise models keep.

    ``noise^2 (J^T diag(eta) J)^-1`` (``eta``: each ray's ``information_scale``) instead of
    the solver's ``noise^2 (J^T J)^-1``, as :func:`stereo_ro.reduction.pool_by_reduction` does.
    """
    cov_l = np.concatenate([o.covariances()[0] for o in obs])
    cov_r = np.concatenate([o.covariances()[1] for o in obs])
    rl, rr = np.concatenate([o.rays_left for o in obs]), np.concatenate([o.rays_right for o in obs])
    eta = np.concatenate([np.ones(len(o.rays_left)) if o.information_scale is None else o.information_scale
                          for o in obs])
    J = sampson_residuals(rl, rr, solution.R, -solution.t, cov_l, cov_r, jacobian=True,
                          basis=solution.covariance_basis)[3]
    return with_information(solution, J.T @ (J * eta[:, None]), float(solution.noise_scale) ** 2)


def _noise_scale2(solution):
    """The pooled fit's residual variance in units of the given sigmas, at least 1.

    The pairs' own noise estimates miss what every pair shares (an imperfect lens model
    shows as a little extra noise in all of them); dividing by this keeps the test about
    disagreement between pairs, not about the noise model.
    """
    return max(1.0, float(solution.noise_scale) ** 2)


def _pair_test(o, R, t):
    """``(delta_chi2, rms_px)`` of one pair held to ``(R, t)`` against its own nearby best pose."""
    cov_l, cov_r = o.covariances()
    b = -np.asarray(t, float)
    res_pooled = sampson_residuals(o.rays_left, o.rays_right, R, b, cov_l, cov_r)[0]
    chi_pooled = float(res_pooled @ res_pooled)
    rms_px = float(np.sqrt(np.mean(res_pooled ** 2)) * o.sigma_px)
    if len(o.rays_left) <= DOF:
        return 0.0, rms_px  # the pair fits any pose: no evidence against the pooled one
    sigma = o.sigma_px if o.sigma_scale is None else o.sigmas_px
    own = relative_orientation(o.rays_left, o.rays_right, sigma_left=sigma, sigma_right=sigma,
                               ray_jacobian_left=o.jacobian_left, ray_jacobian_right=o.jacobian_right,
                               initial_pose=(R, t))
    return max(0.0, chi_pooled - float(own.cost)), rms_px


# Pairs left out together in one flagging round hold at most this fraction of the rays in use
# (the round's worst pair is always left out): leaving them out moves the pooled pose by about
# that fraction of their disagreement, too little to make a good pair fail (swamping), while the
# ~0.1% of consistent pairs beyond the 0.999 quantile by chance go in one round at any size.
ROUND_RAYS_FRACTION = 0.01


@dataclass
class FlagRounds:
    """The rounds of the flagging of :func:`pool_pairs` (and of its reduction): who is in use next.

    Each round leaves out the worst pair in use beyond ``threshold`` (the one-at-a-time rule)
    and with it the next ones beyond it, worst first, while together they hold at most
    :data:`ROUND_RAYS_FRACTION` of the rays in use; a pair left out alongside another's that
    passes at the next pose comes back. Below ~100 pairs of equal size no pair is small enough
    to go along, and the rounds are exactly one pair each; at 10^4 pairs the ~10 chance flags
    take one round instead of ten, each round a refit of every pair.

    Why not every pair beyond the threshold at once: a bad pair pulls the pose, and at a few
    pairs the good ones then fail too (swamping); let back when they pass without it, a good
    pair can still stay out, because it is tested against a pose it is no longer part of
    (a larger statistic than in use): the one-at-a-time verdicts would change.

    Attributes
    ----------
    threshold : float
    max_flagged : int
    rays : list of int
        Rays of every pair (a round that would leave fewer than 5 is not taken).
    seen : set
        The sets of pairs in use so far: a round back to one of them is not taken.
    along : set
        The pairs left out alongside a round's worst (they may come back).
    """

    threshold: float
    max_flagged: int
    rays: list
    seen: set = field(default_factory=set)
    along: set = field(default_factory=set)

    def next(self, tests, used, flagged):
        """``(used, flagged)`` of the next round, or None once the verdicts are settled.

        Parameters
        ----------
        tests : dict
            ``k -> (delta_chi2, rms_px)`` at the current pose, of every pair in use and left
            out (``delta_chi2`` divided by the noise scale).
        used : list of int
        flagged : dict
            ``k -> delta_chi2`` when the pair was left out.
        """
        self.seen.add(frozenset(used))
        back = [k for k in flagged if k in self.along and tests[k][0] <= self.threshold]
        budget = min(self.max_flagged - (len(flagged) - len(back)), len(used) + len(back) - 1)
        beyond = sorted((k for k in used if tests[k][0] > self.threshold), key=lambda k: (-tests[k][0], k))
        out, out_rays = [], 0
        room = ROUND_RAYS_FRACTION * sum(self.rays[k] for k in used)
        for k in beyond[:max(0, budget)]:
            if out and out_rays + self.rays[k] > room:
                break
            out.append(k)
            out_rays += self.rays[k]
        if not out and not back:
            return None
        new_used = sorted([k for k in used if k not in set(out)] + back)
        if frozenset(new_used) in self.seen or sum(self.rays[k] for k in new_used) < 5:
            return None
        self.along = (self.along - set(back)) | set(out[1:])
        new_flagged = {k: d for k, d in flagged.items() if k not in set(back)}
        new_flagged.update({k: tests[k][0] for k in out})
        return new_used, new_flagged


def check_pooling_options(names, flag_probability, max_flagged_fraction):
    """InputError unless the pair names are unique and the flagging options in their ranges."""
    if len(set(names)) != len(names):
        raise InputError("pairs: pair names must be unique")
    if not 0.0 < flag_probability < 1.0:
        raise InputError(f"flag_probability: expected a number in (0, 1), got {flag_probability!r}")
    if not 0.0 <= max_flagged_fraction < 1.0:
        raise InputError(f"max_flagged_fraction: expected a number in [0, 1), got {max_flagged_fraction!r}")


def pool_pairs(observations, *, flag_probability=0.999, max_flagged_fraction=0.5, rng=0, **solver_options):
    """Pool the inliers of all pairs of a rig into one weighted solve; flag disagreeing pairs.

    Parameters
    ----------
    observations : sequence of PairObservations
        At least one pair; together at least 5 rays.
    flag_probability : float
        A pair is flagged when its ``delta_chi2`` exceeds this quantile of chi-square with
        5 degrees of freedom (0.999: 20.5).
    max_flagged_fraction : float
        At most this fraction of the pairs is left out (the rest always decides).
    rng : int or numpy.random.Generator
        Seed of the solver's starts (first solve; later ones start from the pooled pose).
    **solver_options
        Passed to :func:`stereo_ro.relative_orientation` (``starts``, ``weighting``, ...).

    Returns
    -------
    PooledResult

    Raises
    ------
    InputError
        No pairs, fewer than 5 rays in all, bad options (and the solver's own checks).

    Examples
    --------
    >>> from stereo_ro.scene import make_scene
    >>> s = make_scene("general", n=180, sigma_px=0.5, rng=0)  # three pairs of one rig, 60 rays each
    >>> obs = [PairObservations(f"p{k}", s.rays_left[c], s.rays_right[c], s.ray_jacobian_left[c],
    ...                         s.ray_jacobian_right[c], 0.5) for k, c in enumerate(np.split(np.arange(180), 3))]
    >>> pooled = pool_pairs(obs)
    >>> pooled.rays, pooled.used, pooled.flagged
    (180, ['p0', 'p1', 'p2'], [])
    """
    obs = list(observations)
    if not obs:
        raise InputError("pairs: no pairs to pool")
    if not all(isinstance(o, PairObservations) for o in obs):
        raise InputError("pairs: expected PairObservations")
    check_pooling_options([o.name for o in obs], flag_probability, max_flagged_fraction)
    total = sum(len(o.rays_left) for o in obs)
    if total < 5:
        raise InputError(f"pairs: {total} inlier rays in all, need at least 5")
    threshold = float(2.0 * gammainccinv(DOF / 2, 1.0 - flag_probability))  # chi-square quantile
    max_flagged = int(np.floor(max_flagged_fraction * len(obs)))

    used = list(range(len(obs)))
    flagged = {}
    flagging = FlagRounds(threshold, max_flagged, [len(o.rays_left) for o in obs])
    solution = _solve(obs, None, rng, solver_options)
    rounds = 1
    while True:
        scale2 = _noise_scale2(solution)
        tests = {k: (lambda d, rms: (d / scale2, rms))(*_pair_test(obs[k], solution.R, solution.t))
                 for k in used + sorted(flagged)}
        step = flagging.next(tests, used, flagged)
        if step is None:
            break
        used, flagged = step
        solution = _solve([obs[k] for k in used], (solution.R, solution.t), None, solver_options)
        rounds += 1

    pairs, flagged_list = [], []
    for k, o in enumerate(obs):
        d, rms = tests[k]
        entry = {"name": o.name, "rays": len(o.rays_left), "used": k in used, "delta_chi2": d,
                 "p_value": float(gammaincc(DOF / 2, d / 2)), "rms_px": rms, "sigma_px": o.sigma_px,
                 "rotation_deg": None, "baseline_deg": None}
        if o.R is not None and o.t is not None and np.all(np.isfinite(o.R)) and np.all(np.isfinite(o.t)):
            entry["rotation_deg"] = float(np.rad2deg(rotation_angle(np.asarray(o.R, float), solution.R)))
            entry["baseline_deg"] = float(np.rad2deg(direction_angle(np.asarray(o.t, float), solution.t)))
        pairs.append(entry)
        if k in flagged:
            flagged_list.append({
                "name": o.name, "delta_chi2": flagged[k], "rotation_deg": entry["rotation_deg"],
                "baseline_deg": entry["baseline_deg"],
                "reason": (f"disagrees with the pooled pose: delta chi-square {flagged[k]:.1f} > {threshold:.1f} "
                           f"(p < {1 - flag_probability:.3g}, 5 dof)")})
    return PooledResult(solution=solution, used=[obs[k].name for k in used], flagged=flagged_list, pairs=pairs,
                        threshold=threshold, rays=sum(len(obs[k].rays_left) for k in used), noise_scale2=scale2,
                        info={"rounds": rounds, "flag_probability": flag_probability})
