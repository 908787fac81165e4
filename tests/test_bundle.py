"""stereo_ro.bundle: the two-view bundle adjustment (the accuracy limit of the benchmarks).

Tolerances: noise-free recovery from a perturbed truth is held to 1e-8 (rad for the
pose, relative for the points; the minimum is exact there and Gauss-Newton converges
quadratically); the noisy cost is a chi-square value with N - 5 degrees of freedom, held
to its central 99.9 % interval; the analytic Jacobian agrees with central differences to
1e-6 of its largest entry.
"""

import numpy as np
import pytest
from scipy.stats import chi2

from stereo_ro import InputError
from stereo_ro.bundle import _TwoViewProblem, two_view_bundle_adjustment
from stereo_ro.geometry import direction_angle, exp_so3, rotation_angle
from stereo_ro.scene import make_scene

NOISE_FREE_TOL = 1e-8  # rad
KINDS = ("general", "forward", "near_planar", "narrow_field", "unequal_cameras")


def _perturbed_truth(s, rng, rot_rad=0.02, t_step=0.05, point_rel=0.02):
    """The scene's true pose and points, each moved by a seeded random amount."""
    R = exp_so3(rot_rad * rng.standard_normal(3)) @ s.R_right_from_left
    t = s.t_right_from_left + t_step * rng.standard_normal(3)
    X = s.points_left * (1.0 + point_rel * rng.standard_normal(s.points_left.shape))
    return R, t / np.linalg.norm(t), X


def _ba(s, R, t, X, **kw):
    return two_view_bundle_adjustment(s.pixels_left, s.pixels_right, s.K_left, s.K_right, R, t, X, **kw)


@pytest.mark.parametrize("kind", KINDS)
def test_noise_free_returns_the_truth_from_a_perturbed_start(kind):
    s = make_scene(kind, n=60, sigma_px=0.0, rng=11)
    R0, t0, X0 = _perturbed_truth(s, np.random.default_rng(12))
    assert rotation_angle(R0, s.R_right_from_left) > 1e-3  # the start is really away from the truth
    ba = _ba(s, R0, t0, X0)
    assert ba.status > 0
    assert rotation_angle(ba.R, s.R_right_from_left) < NOISE_FREE_TOL
    assert direction_angle(ba.t, s.t_right_from_left) < NOISE_FREE_TOL
    assert abs(np.linalg.norm(ba.t) - 1.0) < 1e-14
    rel = np.linalg.norm(ba.points_left - s.points_left, axis=1) / np.linalg.norm(s.points_left, axis=1)
    assert rel.max() < NOISE_FREE_TOL  # relative 3-D error of every point (measured: < 1e-13)
    assert ba.cost < 1e-12


@pytest.mark.parametrize("kind, sigma", [("general", 1.0), ("sideways", 0.5), ("near_planar", 1.0),
                                         ("narrow_field", 1.0), ("unequal_cameras", 2.0)])
def test_noisy_chi_square_per_degree_of_freedom(kind, sigma):
    """At the minimum the cost is chi-square with 4 N - (5 + 3 N) = N - 5 degrees of freedom."""
    n, trials, alpha = 200, 4, 1e-3
    dof = n - 5
    lo, hi = chi2.ppf(alpha / 2, dof), chi2.ppf(1 - alpha / 2, dof)
    costs = []
    for k in range(trials):
        s = make_scene(kind, n=n, sigma_px=sigma, rng=100 + k)
        ba = _ba(s, s.R_right_from_left, s.t_right_from_left, s.points_left, sigma_px=sigma)
        assert ba.status > 0
        assert lo < ba.cost < hi, (k, ba.cost / dof)  # per dof within about [0.69, 1.35]
        costs.append(ba.cost)
    # All trials together: chi-square with trials * dof degrees of freedom, a tighter interval.
    total_lo, total_hi = chi2.ppf(alpha / 2, trials * dof), chi2.ppf(1 - alpha / 2, trials * dof)
    assert total_lo < sum(costs) < total_hi, sum(costs) / (trials * dof)
    # The minimum is below the cost at the truth (the noise itself: chi-square with 4 N dof).
    s = make_scene(kind, n=n, sigma_px=sigma, rng=100)
    at_truth = _ba(s, s.R_right_from_left, s.t_right_from_left, s.points_left, sigma_px=sigma, max_nfev=1)
    assert costs[0] < at_truth.cost


def test_analytic_jacobian_matches_central_differences():
    s = make_scene("unequal_cameras", n=25, sigma_px=1.0, rng=3)
    rng = np.random.default_rng(4)
    R0, t0, X0 = _perturbed_truth(s, rng)
    problem = _TwoViewProblem(s.pixels_left, s.pixels_right, s.K_left, s.K_right, R0, t0, 0.7)
    # Away from the reference (omega, beta != 0) so that the left Jacobian of SO(3) and the
    # sphere tangent normalisation are exercised, one point with negative inverse depth.
    x = problem.x0(X0) + np.r_[0.05 * rng.standard_normal(5), 1e-3 * rng.standard_normal(3 * len(X0))]
    x[5 + 2] = -0.01
    J = problem.jacobian(x).toarray()
    assert J.shape == (4 * 25, 5 + 3 * 25)
    fd = np.empty_like(J)
    for j in range(len(x)):
        h = 1e-6 * max(1.0, abs(x[j]))
        e = np.zeros_like(x)
        e[j] = h
        fd[:, j] = (problem.residuals(x + e) - problem.residuals(x - e)) / (2 * h)
    scale = np.abs(J).max()
    assert np.abs(J - fd).max() < 1e-6 * scale
    # The sparsity pattern holds every non-zero derivative.
    pattern = problem.jacobian(x).copy()
    pattern.data[:] = 1.0
    assert np.all(np.abs(fd[pattern.toarray() == 0]) < 1e-9 * scale)


def test_input_errors():
    s = make_scene("general", n=10, sigma_px=1.0, rng=0)
    args = [s.pixels_left, s.pixels_right, s.K_left, s.K_right, s.R_right_from_left, s.t_right_from_left,
            s.points_left]
    bad = list(args)
    bad[1] = s.pixels_right[:-1]
    with pytest.raises(InputError, match="pixels_right"):
        two_view_bundle_adjustment(*bad)
    bad = list(args)
    bad[5] = np.zeros(3)
    with pytest.raises(InputError, match="t: must not be zero"):
        two_view_bundle_adjustment(*bad)
    bad = list(args)
    bad[6] = np.where(np.arange(10)[:, None] == 0, np.nan, s.points_left)
    with pytest.raises(InputError, match="NaN"):
        two_view_bundle_adjustment(*bad)
    with pytest.raises(InputError, match="sigma_px"):
        two_view_bundle_adjustment(*args, sigma_px=0.0)
