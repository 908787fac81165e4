"""The noise model of the robust estimator: one Gaussian scale, or two where the data ask."""

import numpy as np
import pytest

from stereo_ro import geometry, noise, solver
from stereo_ro.errors import InputError
from stereo_ro.robust import MAX_CUT_SIGMAS, MIN_CUT_SIGMAS, estimate_relative_orientation
from stereo_ro.scene import make_scene


def mixture_residuals(n, sigmas, fractions, outliers, half_width, seed):
    """Residuals (pixels): Gaussian components of the given sigmas and shares, plus uniform outliers."""
    rng = np.random.default_rng(seed)
    n_out = int(round(outliers * n))
    counts = np.round(np.asarray(fractions) * (n - n_out)).astype(int)
    parts = [s * rng.standard_normal(c) for s, c in zip(sigmas, counts)]
    parts.append(rng.uniform(-half_width, half_width, n_out))
    return rng.permutation(np.concatenate(parts))


def test_one_scale_model_is_the_single_gaussian_mixture():
    res = mixture_residuals(400, [0.7], [1.0], 0.2, 15.0, seed=1)
    model = noise.fit_noise(res, 0.6, components=1)
    sigma, fraction = noise.estimate_sigma(res, 0.6)
    assert model.sigmas == (sigma,) and model.fractions == (fraction,) and model.half_width == 25 * 0.6
    np.testing.assert_array_equal(model.posterior(res), noise.inlier_posterior(res, sigma, fraction, 15.0))
    np.testing.assert_array_equal(model.weights(res), model.posterior(res))
    assert model.cut(MIN_CUT_SIGMAS, MAX_CUT_SIGMAS) == noise.posterior_cut(sigma, fraction, 15.0, MIN_CUT_SIGMAS,
                                                                            MAX_CUT_SIGMAS)


def test_gaussian_residuals_keep_one_scale():
    # The Bayesian information criterion's penalty (2 log n) against the likelihood gain of a
    # second scale that the data do not have: 200 seeded sets, n = 100 and 500, 10 % outliers.
    chosen = 0
    for seed in range(100):
        for n in (100, 500):
            res = mixture_residuals(n, [1.0], [1.0], 0.1, 25.0, seed=seed)
            chosen += noise.fit_noise(res, 1.0).components == 2
    assert chosen <= 4  # a false second scale in at most 2 % of the sets


@pytest.mark.parametrize("seed", range(5))
def test_two_scales_are_found_and_estimated(seed):
    # Half the inliers at 0.2 px, half at 1 px (the object ring's pair21 has 0.18 and 1.07), 5 % outliers.
    n = 600
    res = mixture_residuals(n, [0.2, 1.0], [0.5, 0.5], 0.05, 12.0, seed=seed)
    model = noise.fit_noise(res, 0.5)
    assert model.components == 2
    # Each sigma within 4 of its standard errors (sigma / sqrt(2 n_k) with n_k ~ 285), widened
    # by 2 for the mixture's own uncertainty of which pair belongs where.
    for s, truth in zip(model.sigmas, (0.2, 1.0)):
        assert abs(s - truth) < 2 * 4 * truth / np.sqrt(2 * 285)
    assert abs(model.inlier_fraction - 0.95) < 4 * np.sqrt(0.95 * 0.05 / n) + 0.02
    # The RMS sigma and the weights: sigma / sqrt(weight) is each pair's posterior standard deviation.
    assert model.sigma == pytest.approx(np.sqrt(np.dot(model.fractions, np.square(model.sigmas)) /
                                                model.inlier_fraction))
    w = model.weights(res)
    g = np.array([f * np.exp(-0.5 * (res / s) ** 2) / s for s, f in zip(model.sigmas, model.fractions)])
    g /= np.sqrt(2 * np.pi)
    total = g.sum(0) + (1 - model.inlier_fraction) / (2 * model.half_width)
    precision = (g / np.square(np.array(model.sigmas))[:, None]).sum(0) / total
    np.testing.assert_allclose(model.sigma / np.sqrt(w), 1 / np.sqrt(precision), rtol=1e-12)
    # The cut: the posterior is 1/2 there, and inside the bounds of the broad scale.
    cut = model.cut(MIN_CUT_SIGMAS, MAX_CUT_SIGMAS)
    assert MIN_CUT_SIGMAS * model.sigmas[1] <= cut <= MAX_CUT_SIGMAS * model.sigmas[1]
    if MIN_CUT_SIGMAS * model.sigmas[1] < cut < MAX_CUT_SIGMAS * model.sigmas[1]:
        assert model.posterior([cut])[0] == pytest.approx(0.5, abs=1e-9)


def test_a_component_does_not_collapse_onto_a_few_exact_pairs():
    # Twelve pairs with (nearly) zero residual, as a pose fits five-odd pairs exactly: without
    # the variance prior the sharp component's sigma would go to 0 and its weights to infinity.
    rng = np.random.default_rng(3)
    res = np.concatenate([1e-6 * rng.standard_normal(12), 0.8 * rng.standard_normal(90)])
    model = noise.fit_noise(res, 0.8, components=2)
    assert model.components == 1 or model.sigmas[0] > 0.05


def test_deviance_with_two_scales_is_at_most_one_scales():
    res = mixture_residuals(300, [0.2, 1.0], [0.5, 0.5], 0.05, 12.0, seed=7)
    behind = np.zeros(len(res), bool)
    behind[:5] = True
    one = noise.mixture_deviance(res, behind, 0.5, 12.5, components=1)
    two = noise.mixture_deviance(res, behind, 0.5, 12.5, components=2)
    assert two < one - 2 * np.log(len(res))  # the scale mixture explains these residuals far better


def solve(scene, components, seed):
    return estimate_relative_orientation(scene.rays_left, scene.rays_right, ray_jacobian_left=scene.ray_jacobian_left,
                                         ray_jacobian_right=scene.ray_jacobian_right, noise_components=components,
                                         rng=seed)


def errors(R, t, scene):
    return (geometry.rotation_angle(R, scene.R_right_from_left),
            geometry.direction_angle(t, scene.t_right_from_left))


def test_gaussian_scenes_are_solved_as_before():
    for seed, kind in enumerate(["general", "forward", "near_planar", "object_orbit"]):
        s = make_scene(kind, n=200, sigma_px=0.5, rng=seed)
        auto, one = solve(s, "auto", seed), solve(s, 1, seed)
        assert auto.diagnostics["noise_model"]["components"] == 1
        np.testing.assert_array_equal(auto.R, one.R)
        np.testing.assert_array_equal(auto.t, one.t)
        assert auto.status == one.status


def test_scale_mixture_noise_in_a_narrow_field():
    # The object ring's character (object_orbit: f = 3300 px, the rotation/translation confusion)
    # with the noise of real matches: half the points at 0.2 px, half at 1 px. The weighted
    # solve with each pair's true sigma is the limit; one scale weights the broad pairs as much as
    # the sharp ones, two scales come nearer the limit.
    ratio_auto, ratio_one = [], []
    for seed in range(12):
        rng = np.random.default_rng(1000 + seed)
        sigma = np.where(rng.random(100) < 0.5, 0.2, 1.0)
        s = make_scene("object_orbit", n=100, sigma_px=sigma, rng=seed)
        limit = solver.relative_orientation(s.rays_left, s.rays_right, sigma_left=sigma, sigma_right=sigma,
                                            ray_jacobian_left=s.ray_jacobian_left,
                                            ray_jacobian_right=s.ray_jacobian_right,
                                            initial_pose=(s.R_right_from_left, s.t_right_from_left))
        auto, one = solve(s, "auto", seed), solve(s, 1, seed)
        assert auto.diagnostics["noise_model"]["components"] == 2
        e_limit = np.array(errors(limit.R, limit.t, s))
        ratio_auto.append(np.array(errors(auto.R, auto.t, s)) / e_limit)
        ratio_one.append(np.array(errors(one.R, one.t, s)) / e_limit)
    geo_auto = np.exp(np.mean(np.log(ratio_auto), axis=0))
    geo_one = np.exp(np.mean(np.log(ratio_one), axis=0))
    assert np.all(geo_auto < 0.85 * geo_one), (geo_auto, geo_one)


def test_noise_components_is_checked():
    s = make_scene("general", n=50, sigma_px=0.5, rng=0)
    with pytest.raises(InputError, match="noise_components"):
        solve(s, 3, 0)


def test_two_scale_sigmas_cover_the_errors():
    # Each pair's scale is only inferred from its residual: the covariance of the mixture's own
    # likelihood (Louis' identity) must cover the errors. Rotation: E|error|^2 = trace(C), so
    # the RMS of error / sigma is 1 up to its sampling error (20 trials: about 0.1 for the
    # rotation's 3 dof, 0.16 for the baseline's 2; allow 3.5 of it), where the weighted solve's
    # covariance with the weights taken as known gives 1.5 / 1.3.
    z = []
    for seed in range(20):
        rng = np.random.default_rng(1000 + seed)
        sigma = np.where(rng.random(300) < 0.5, 0.2, 1.0)
        s = make_scene("general", n=300, sigma_px=sigma, rng=seed)
        out = solve(s, "auto", seed)
        assert out.diagnostics["noise_model"]["components"] == 2
        rot, base = np.rad2deg(errors(out.R, out.t, s))
        z.append((rot / out.rotation_sigma_deg, base / out.baseline_sigma_deg))
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    assert 1 - 3.5 * 0.1 < rms[0] < 1 + 3.5 * 0.1 and 1 - 3.5 * 0.16 < rms[1] < 1 + 3.5 * 0.16, rms


def test_compiled_scale_mixture_em_matches_numpy():
    res = mixture_residuals(500, [0.2, 1.0], [0.5, 0.5], 0.05, 12.0, seed=3)
    r2 = res[np.abs(res) < 12.5] ** 2
    a = noise._scale_mixture_em(r2, 0.6, 0.9, 12.5, len(r2), len(res), compiled=True)
    b = noise._scale_mixture_em(r2, 0.6, 0.9, 12.5, len(r2), len(res), compiled=False)
    np.testing.assert_allclose(a[0], b[0], rtol=1e-12)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-12)
    # A component that empties (its posterior mass below one pair) ends the fit in both forms.
    lone = np.array([0.01, 0.02, 0.015, 0.012, 9.0]) ** 2
    for compiled in (True, False):
        assert noise._scale_mixture_em(lone, 0.05, 1.0, 25.0, 5, 5, compiled=compiled) is None
