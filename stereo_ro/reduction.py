"""The pooled solve of a rig as a reduction: each pair sums its own normal equations at a pose.

:func:`stereo_ro.rig.pool_pairs` (the reference) stacks the inlier rays of every pair into
one weighted solve: its memory grows with the job. Here the parent holds only each pair's
name, ray count, noise and own pose; the rays stay with the pairs (:class:`PairSource`:
in memory for tests, in the pair folders on the workers for a run) and each pair answers,
at the pose the parent sends, with a handful of numbers.

Derivation
----------
The pooled cost at a pose ``(R, b)`` (``b = -t``, unit) is ``C = sum_k sum_i r_ki^2`` with
``r = e / sqrt(V)`` the Sampson residual of :mod:`stereo_ro.solver` (its pair's sigma and ray
Jacobians in ``V``). On the pose manifold, ``R <- exp([omega]x) R`` and
``b <- normalize(b + B beta)`` with ``B = tangent_basis(b)`` (3, 2), so a step is
``delta = (omega, beta)`` in R^5 and ``r(delta) = r + J delta + O(|delta|^2)``, ``J = dr/ddelta``
(:func:`stereo_ro.solver.sampson_residuals`). Gauss-Newton minimises ``sum |r + J delta|^2``:

    (sum_k H_k) delta = -sum_k g_k,    H_k = J_k^T J_k (5, 5),    g_k = J_k^T r_k (5,),

and the gradient of the cost is ``dC/ddelta = 2 sum_k g_k``. Every term is a sum over pairs,
so pair ``k`` reduces to ``(H_k, g_k, c_k = r_k^T r_k, n_k)`` (plus ``sum (sigma_k r)^2`` for the
RMS in pixels): 32 numbers, whatever its number of rays. ``B`` is the parent's, so that all
pairs use one parametrisation. Levenberg-Marquardt damping, the acceptance of a step and the
covariance ``sigma^2 H^-1`` (``sigma^2 = C / (n - 5)``) need nothing more; the sums are taken in
a fixed order of fixed chunks, so the result does not depend on the executor or its workers.
``tests/test_reduction.py`` checks ``2 g`` against central differences of ``C`` and ``H``
against the differences of ``2 g``, and the pooled pose against :func:`~stereo_ro.rig.pool_pairs`.

The start is a robust average of the pairs' own poses (the geometric median on SO(3) and on
the sphere, by Weiszfeld's iteration), which lies in the pooled minimum's basin whenever most
pairs are right; the per-pair consistency test and the flagging rounds are those of
:func:`~stereo_ro.rig.pool_pairs` (each pair refit from the pooled pose, where its rays are;
:class:`~stereo_ro.rig.FlagRounds`).

Pure NumPy/SciPy (math core): no files, no OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import gammaincc, gammainccinv

from .errors import InputError
from .geometry import direction_angle, exp_so3, rotation_angle, tangent_basis
from .rig import DOF, FlagRounds, PooledResult, _pair_test, check_pooling_options

__all__ = ["PairSums", "PooledSolution", "PairSource", "MemorySource", "pair_sums", "robust_average_pose",
           "solve_by_reduction", "pool_by_reduction", "LMOptions"]

# Pairs per reduction task: fixed (never from the number of workers), so that the order of
# the floating-point sums, hence the result, is the same on every executor.
CHUNK = 64


@dataclass
class PairSums:
    """What one pair (or a sum of pairs) contributes to the pooled normal equations at a pose.

    Attributes
    ----------
    H : (5, 5) ndarray
        ``J^T J``.
    g : (5,) ndarray
        ``J^T r``.
    cost : float
        ``r^T r`` (residuals in units of each pair's sigma).
    cost_px : float
        ``sum (sigma_k r)^2``: the same in pixels (1 px covariances).
    n : int
        Rays.
    H_info : (5, 5) ndarray
        ``J^T diag(eta) J`` with each ray's ``information_scale`` ``eta``
        (:class:`stereo_ro.rig.PairObservations`): the information the covariance takes
        (``H`` where every eta is 1).
    """

    H: np.ndarray
    g: np.ndarray
    cost: float
    cost_px: float
    n: int
    H_info: np.ndarray = None

    def __post_init__(self):
        if self.H_info is None:
            self.H_info = self.H

    @classmethod
    def zero(cls):
        return cls(np.zeros((5, 5)), np.zeros(5), 0.0, 0.0, 0)

    def __add__(self, other):
        return PairSums(self.H + other.H, self.g + other.g, self.cost + other.cost, self.cost_px + other.cost_px,
                        self.n + other.n, self.H_info + other.H_info)


def pair_sums(obs, R, b, basis):
    """:class:`PairSums` of one pair's rays at the pose ``(R, b)``.

    Parameters
    ----------
    obs : stereo_ro.rig.PairObservations
    R : (3, 3) ndarray
        ``R_right_from_left``.
    b : (3,) ndarray
        Unit baseline, Horn's ``b = -t``.
    basis : (3, 2) ndarray
        The tangent basis of ``b`` the step ``beta`` is expressed in (the parent's).
    """
    from .solver import sampson_residuals

    cov_l, cov_r = obs.covariances()
    res, _, _, J = sampson_residuals(obs.rays_left, obs.rays_right, R, b, cov_l, cov_r, jacobian=True, basis=basis)
    c = float(res @ res)
    eta = obs.information_scale
    H = J.T @ J
    c_px = c * obs.sigma_px ** 2 if obs.sigma_scale is None else float(np.sum(res * res * obs.sigmas_px ** 2))
    return PairSums(H, J.T @ res, c, c_px, len(res), H if eta is None else J.T @ (J * eta[:, None]))


def sum_in_order(parts):
    """The sum of :class:`PairSums` in the order given (a fixed order: a reproducible sum)."""
    total = PairSums.zero()
    for p in parts:
        total = total + p
    return total


class PairSource:
    """Where the pairs' rays are: answers for chosen pairs at a pose, holds no rays in the parent.

    Subclasses implement :meth:`sums` and :meth:`tests`; pairs are named by their index.
    """

    def sums(self, indices, R, b, basis):
        """The :class:`PairSums` of the pairs ``indices`` at ``(R, b)``, summed in chunks of :data:`CHUNK`."""
        raise NotImplementedError

    def tests(self, indices, R, t):
        """``[(delta_chi2, rms_px)]`` of :func:`stereo_ro.rig._pair_test` for the pairs ``indices``."""
        raise NotImplementedError


def chunks(indices):
    indices = list(indices)
    return [indices[i:i + CHUNK] for i in range(0, len(indices), CHUNK)]


class MemorySource(PairSource):
    """Pairs held in this process (:class:`~stereo_ro.rig.PairObservations`): tests and small jobs."""

    def __init__(self, observations):
        self.obs = list(observations)

    def sums(self, indices, R, b, basis):
        return sum_in_order(sum_in_order(pair_sums(self.obs[k], R, b, basis) for k in c) for c in chunks(indices))

    def tests(self, indices, R, t):
        return [_pair_test(self.obs[k], R, t) for k in indices]


@dataclass
class PooledSolution:
    """The pooled pose of :func:`solve_by_reduction`: the fields of a RelativeOrientation the records use.

    Attributes
    ----------
    R, t, q, d, baseline : ndarray
        As :class:`stereo_ro.RelativeOrientation` (``X_right = R @ X_left + t``, ``|t| = 1``).
    cost : float
        ``sum r^2`` at the pose.
    rms_px : float
    covariance : (5, 5) ndarray
        Of ``(omega, beta)`` in ``covariance_basis``.
    covariance_basis : (3, 2) ndarray
    rotation_sigma_deg, baseline_sigma_deg, noise_scale : float
    inliers : int
        Rays in the solve.
    iterations : int
        Gauss-Newton/LM iterations (reductions of all pairs: ``info["evaluations"]``).
    """

    R: np.ndarray
    t: np.ndarray
    q: np.ndarray
    d: np.ndarray
    baseline: np.ndarray
    cost: float
    rms_px: float
    covariance: np.ndarray
    covariance_basis: np.ndarray
    rotation_sigma_deg: float
    baseline_sigma_deg: float
    noise_scale: float
    inliers: int
    iterations: int
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class LMOptions:
    """Stopping rules of :func:`solve_by_reduction`.

    Attributes
    ----------
    step_in_sigmas : float
        Converged when the proposed step is below this many standard deviations of the
        estimate (in the metric of the normal matrix). Far below the per-pair solver's 1e-2:
        an iteration costs one reduction, and the answer must not depend on where it started.
    max_iterations : int
    """

    step_in_sigmas: float = 1e-6
    max_iterations: int = 100


def _weiszfeld_rotation(Rs, weights, iterations=100):
    """Geometric median of rotations (3, 3) by Weiszfeld's iteration on the tangent space."""
    from .quaternion import from_matrix, to_matrix

    qs = np.array([from_matrix(R) for R in Rs])
    # Start: the chordal L2 mean (principal eigenvector of sum w q q^T; sign-free).
    M = np.einsum("k,ki,kj->ij", weights, qs, qs)
    R = to_matrix(np.linalg.eigh(M)[1][:, -1])
    for _ in range(iterations):
        v = np.array([_log_so3(Rk @ R.T) for Rk in Rs])
        dist = np.maximum(np.linalg.norm(v, axis=1), 1e-12)
        w = weights / dist
        step = (w[:, None] * v).sum(axis=0) / w.sum()
        R = exp_so3(step) @ R
        if np.linalg.norm(step) < 1e-14:
            break
    return R


def _log_so3(R):
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-8:
        return 0.5 * w
    return theta / (2.0 * np.sin(theta)) * w


def _weiszfeld_direction(ts, weights, iterations=100):
    """Geometric median of unit vectors on the sphere (their spherical distances)."""
    u = (weights[:, None] * ts).sum(axis=0)
    u /= np.linalg.norm(u)
    for _ in range(iterations):
        B = tangent_basis(u)
        cos = np.clip(ts @ u, -1.0, 1.0)
        ang = np.arccos(cos)
        proj = ts - cos[:, None] * u
        norm = np.maximum(np.linalg.norm(proj, axis=1), 1e-15)
        v = (proj / norm[:, None]) * ang[:, None] @ B  # log map, (K, 2)
        dist = np.maximum(ang, 1e-12)
        w = weights / dist
        step = (w[:, None] * v).sum(axis=0) / w.sum()
        u = u + B @ step
        u /= np.linalg.norm(u)
        if np.linalg.norm(step) < 1e-14:
            break
    return u


def robust_average_pose(Rs, ts, weights=None):
    """The geometric median of the pairs' poses: a rotation and a unit translation.

    Parameters
    ----------
    Rs : (K, 3, 3) array_like
    ts : (K, 3) array_like
        Their translations (any length; directions are averaged).
    weights : (K,) array_like, optional
        E.g. the pairs' ray counts.

    Returns
    -------
    R : (3, 3) ndarray
    t : (3,) ndarray
        Unit length.
    """
    Rs = np.asarray(Rs, float)
    ts = np.asarray(ts, float)
    if Rs.ndim != 3 or Rs.shape[1:] != (3, 3) or ts.shape != (len(Rs), 3) or len(Rs) == 0:
        raise InputError(f"poses: expected (K, 3, 3) rotations and (K, 3) translations, got {Rs.shape}, {ts.shape}")
    ts = ts / np.linalg.norm(ts, axis=1, keepdims=True)
    w = np.ones(len(Rs)) if weights is None else np.asarray(weights, float)
    return _weiszfeld_rotation(Rs, w), _weiszfeld_direction(ts, w)


def solve_by_reduction(source, indices, R0, t0, options=None):
    """Levenberg-Marquardt on the pooled cost, one reduction of the pairs per evaluated pose.

    The same damping and acceptance as the per-pair refinement (:func:`stereo_ro.solver._refine_exact`),
    with the stopping rule of :class:`LMOptions`.

    Parameters
    ----------
    source : PairSource
    indices : sequence of int
        The pairs in the solve.
    R0, t0 : ndarray
        The start (``t0`` any length).
    options : LMOptions, optional

    Returns
    -------
    PooledSolution
    """
    from .solver import _exp_so3, _horn_from_pose

    opts = options or LMOptions()
    R = np.asarray(R0, float)
    b = -np.asarray(t0, float) / np.linalg.norm(t0)
    B = tangent_basis(b)
    s = source.sums(indices, R, b, B)
    if s.n < 5:
        raise InputError(f"pairs: {s.n} inlier rays in all, need at least 5")
    evaluations = 1
    mu = 1e-4
    it = 0
    converged = False
    for it in range(1, opts.max_iterations + 1):
        H, g, cost = s.H, s.g, s.cost
        diag = np.diag(np.diag(H) + 1e-12)
        noise2 = cost / max(s.n - 5, 1)
        for trial in range(12):
            try:
                step = -np.linalg.solve(H + mu * diag, g)
            except np.linalg.LinAlgError:
                mu *= 10.0
                continue
            if trial == 0 and step @ H @ step < (opts.step_in_sigmas ** 2) * noise2:
                converged = True
                break
            R_new = _exp_so3(step[:3]) @ R
            b_new = b + B @ step[3:]
            b_new /= np.linalg.norm(b_new)
            B_new = tangent_basis(b_new)
            s_new = source.sums(indices, R_new, b_new, B_new)
            evaluations += 1
            if s_new.cost <= cost:
                break
            mu *= 10.0
        else:
            converged = True  # no damping lowers the cost: converged to the arithmetic's limit
            break
        if converged:
            break
        R, b, B, s = R_new, b_new, B_new, s_new
        mu = max(mu / 10.0, 1e-12)
    # The covariance at the returned pose, as relative_orientation's (of the information the
    # rays' noise models keep: PairSums.H_info).
    dof = max(s.n - 5, 1)
    noise2 = s.cost / dof
    eigval, eigvec = np.linalg.eigh(s.H_info)
    floor = eigval[-1] * 1e-15
    covariance = noise2 * ((eigvec / np.where(eigval > floor, eigval, np.inf)) @ eigvec.T)
    t = -b
    q, d = _horn_from_pose(R, t)
    from .solver import covariance_sigmas_deg

    sigmas_deg = covariance_sigmas_deg(covariance)
    return PooledSolution(
        R=R, t=t, q=q, d=d, baseline=b, cost=float(s.cost), rms_px=float(np.sqrt(s.cost_px / s.n)),
        covariance=covariance, covariance_basis=B,
        rotation_sigma_deg=sigmas_deg[0], baseline_sigma_deg=sigmas_deg[1],
        noise_scale=float(np.sqrt(noise2)), inliers=int(s.n), iterations=it,
        info={"evaluations": evaluations, "converged": converged,
              "condition": float(eigval[-1] / eigval[0]) if eigval[0] > 0 else float("inf")})


def pool_by_reduction(source, names, rays, sigmas, poses, *, flag_probability=0.999, max_flagged_fraction=0.5,
                      lm=None):
    """:func:`stereo_ro.rig.pool_pairs` by reduction: the pooled pose and the verdict on each pair.

    Parameters
    ----------
    source : PairSource
        The pairs' rays (index ``k`` is ``names[k]``).
    names : sequence of str
        Unique.
    rays : sequence of int
        Inlier rays of each pair.
    sigmas : sequence of float
        Each pair's noise, pixels.
    poses : sequence of (R, t)
        Each pair's own pose (the start is their robust average; ``rotation_deg`` and
        ``baseline_deg`` of the verdicts are against them).
    flag_probability, max_flagged_fraction
        As :func:`~stereo_ro.rig.pool_pairs`.
    lm : LMOptions, optional

    Returns
    -------
    PooledResult
        ``solution`` is a :class:`PooledSolution`; the rest as :func:`~stereo_ro.rig.pool_pairs`'.
    """
    names = list(names)
    if not names:
        raise InputError("pairs: no pairs to pool")
    check_pooling_options(names, flag_probability, max_flagged_fraction)
    rays = [int(n) for n in rays]
    if sum(rays) < 5:
        raise InputError(f"pairs: {sum(rays)} inlier rays in all, need at least 5")
    Rs = np.array([np.asarray(p[0], float) for p in poses])
    ts = np.array([np.asarray(p[1], float) for p in poses])
    threshold = float(2.0 * gammainccinv(DOF / 2, 1.0 - flag_probability))
    max_flagged = int(np.floor(max_flagged_fraction * len(names)))

    R0, t0 = robust_average_pose(Rs, ts, weights=np.asarray(rays, float))
    used = list(range(len(names)))
    flagged = {}
    flagging = FlagRounds(threshold, max_flagged, rays)
    solution = solve_by_reduction(source, used, R0, t0, lm)
    rounds = 1
    while True:
        scale2 = max(1.0, solution.noise_scale ** 2)
        tested = sorted(used + list(flagged))  # one request for all: each worker its share
        tests = {k: (d / scale2, rms) for k, (d, rms) in zip(tested, source.tests(tested, solution.R, solution.t))}
        step = flagging.next(tests, used, flagged)
        if step is None:
            break
        used, flagged = step
        solution = solve_by_reduction(source, used, solution.R, solution.t, lm)
        rounds += 1

    pairs, flagged_list = [], []
    for k, name in enumerate(names):
        d, rms = tests[k]
        entry = {"name": name, "rays": rays[k], "used": k not in flagged, "delta_chi2": d,
                 "p_value": float(gammaincc(DOF / 2, d / 2)), "rms_px": rms, "sigma_px": float(sigmas[k]),
                 "rotation_deg": None, "baseline_deg": None}
        if np.all(np.isfinite(Rs[k])) and np.all(np.isfinite(ts[k])):
            entry["rotation_deg"] = float(np.rad2deg(rotation_angle(Rs[k], solution.R)))
            entry["baseline_deg"] = float(np.rad2deg(direction_angle(ts[k], solution.t)))
        pairs.append(entry)
        if k in flagged:
            flagged_list.append({
                "name": name, "delta_chi2": flagged[k], "rotation_deg": entry["rotation_deg"],
                "baseline_deg": entry["baseline_deg"],
                "reason": (f"disagrees with the pooled pose: delta chi-square {flagged[k]:.1f} > {threshold:.1f} "
                           f"(p < {1 - flag_probability:.3g}, 5 dof)")})
    return PooledResult(solution=solution, used=[names[k] for k in used], flagged=flagged_list, pairs=pairs,
                        threshold=threshold, rays=sum(rays[k] for k in used), noise_scale2=scale2,
                        info={"rounds": rounds, "flag_probability": flag_probability, "method": "reduction",
                              "evaluations": solution.info["evaluations"]})
