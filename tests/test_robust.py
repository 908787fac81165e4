"""The robust estimator: outliers, noise scale, degeneracy statuses, determinism, bad input."""

import numpy as np
import pytest

from stereo_ro import InputError, geometry, robust
from stereo_ro.robust import STATUSES, estimate_relative_orientation, estimate_sigma, sampson_px
from stereo_ro.scene import make_scene, pinhole_rays

from shared_data import SHARED


def contaminate(scene, fraction, seed):
    """Replace a fraction of the right pixels by uniform random pixels; rays and Jacobians for all."""
    n = len(scene.pixels_left)
    rng = np.random.default_rng(seed)
    bad = rng.choice(n, int(round(fraction * n)), replace=False)
    pix = scene.pixels_right.copy()
    pix[bad] = rng.uniform([0, 0], scene.size_right, size=(len(bad), 2))
    rays_r, jac_r = pinhole_rays(scene.K_right, pix)
    truth = np.ones(n, bool)
    truth[bad] = False
    return rays_r, jac_r, truth


def solve(scene, rays_r, jac_r, rng=0):
    return estimate_relative_orientation(scene.rays_left, rays_r, ray_jacobian_left=scene.ray_jacobian_left,
                                         ray_jacobian_right=jac_r, rng=rng)


@pytest.mark.parametrize("fraction", [0.0, 0.3, 0.5, 0.7])
def test_outlier_levels_general(fraction):
    s = make_scene("general", n=400, sigma_px=1.0, rng=11)
    rays_r, jac_r, truth = contaminate(s, fraction, seed=12)
    out = solve(s, rays_r, jac_r)
    assert out.status == "ok", out.message
    # Errors within 5 predicted sigmas (the covariance of the weighted solve on the inliers).
    assert np.rad2deg(geometry.rotation_angle(out.R, s.R_right_from_left)) < 5 * out.rotation_sigma_deg
    assert np.rad2deg(geometry.direction_angle(out.t, s.t_right_from_left)) < 5 * out.baseline_sigma_deg
    # sigma from the data: the relative standard error of a scale from n residuals is
    # about 1 / sqrt(2 n); allow 5 of them.
    n_in = truth.sum()
    assert abs(out.sigma_px - 1.0) < 5 / np.sqrt(2 * n_in)
    # At 3 sigma, 0.27 % of the inliers fall outside; outliers land inside the band by chance
    # (a 6-sigma strip around an epipolar line is under 1 % of the image): allow 1 % + 3.
    missed = np.sum(truth & ~out.inliers)
    wrong = np.sum(~truth & out.inliers)
    assert missed <= 0.01 * n_in + 3
    assert wrong <= 0.01 * (~truth).sum() + 3


def test_sigma_is_estimated_not_assumed():
    # Noise of 2 px: a fixed 1 px threshold would keep a fraction of the inliers only.
    s = make_scene("sideways", n=400, sigma_px=2.0, rng=21)
    rays_r, jac_r, truth = contaminate(s, 0.3, seed=22)
    out = solve(s, rays_r, jac_r)
    assert abs(out.sigma_px - 2.0) < 2.0 * 5 / np.sqrt(2 * truth.sum())
    assert np.sum(truth & out.inliers) >= 0.98 * truth.sum()


def test_near_planar_is_found_and_flagged():
    s = make_scene("near_planar", n=500, sigma_px=1.0, rng=31)
    rays_r, jac_r, truth = contaminate(s, 0.5, seed=32)
    out = solve(s, rays_r, jac_r)
    assert out.status == "near_planar", out.message
    assert out.ok
    assert np.rad2deg(geometry.rotation_angle(out.R, s.R_right_from_left)) < 5 * out.rotation_sigma_deg
    assert np.rad2deg(geometry.direction_angle(out.t, s.t_right_from_left)) < 5 * out.baseline_sigma_deg


def test_pure_rotation_reports_rotation_and_no_baseline():
    s = make_scene("general", n=300, sigma_px=0.5, rng=41)
    # The right camera at the left centre: every right ray is the rotated left ray.
    R = s.R_right_from_left
    X = s.points_left @ R.T
    rng = np.random.default_rng(42)
    pix_r = (X @ s.K_right.T)[:, :2] / (X @ s.K_right.T)[:, 2:] + 0.5 * rng.standard_normal((300, 2))
    rays_r, jac_r = pinhole_rays(s.K_right, pix_r)
    out = solve(s, rays_r, jac_r)
    assert out.status == "pure_rotation", out.message
    # The evidence: the F test of the rotation-only model does not reject it.
    assert out.diagnostics["rotation_only_F"] < out.diagnostics["rotation_only_F_limit"]
    assert np.all(np.isnan(out.t))
    # The rotation of a rotation-only fit: 0.5 px over an 800 px focal length and 300 rays.
    assert np.rad2deg(geometry.rotation_angle(out.R, R)) < 0.05
    assert not out.ok


def test_too_few_inliers():
    s = make_scene("general", n=12, sigma_px=0.5, rng=51)
    out = solve(s, s.rays_right, s.ray_jacobian_right)
    assert out.status == "too_few_inliers"
    assert "12" in out.message


def far_scene(depth, sigma, seed, n, forward=False):
    """Points far away (``depth`` in baselines) seen sideways (f = 800 px) or forward (KITTI-like, f = 720 px)."""
    rng = np.random.default_rng(seed)
    if forward:
        K, size = np.array([[720.0, 0, 620], [0, 720, 188], [0, 0, 1]]), [1241, 376]
        t = np.array([0.02, 0.01, -1.0])
    else:
        K, size = np.array([[800.0, 0, 640], [0, 800, 480], [0, 0, 1]]), [1280, 960]
        t = np.array([-1.0, 0.05, 0.02])
    t /= np.linalg.norm(t)
    R = geometry.exp_so3(np.deg2rad([0.3, -1.0, 0.2]))
    pix_l = rng.uniform([0, 0], size, (4 * n, 2))
    rays_l, _ = pinhole_rays(K, pix_l)
    X = rays_l * (rng.uniform(*depth, 4 * n) / rays_l[:, 2])[:, None]
    Xr = X @ R.T + t
    pix_r = (Xr @ K.T)[:, :2] / (Xr @ K.T)[:, 2:]
    seen = (Xr[:, 2] > 0) & np.all((pix_r >= 0) & (pix_r < size), axis=1)
    pix_l, pix_r = pix_l[seen][:n], pix_r[seen][:n]
    rays_l, jac_l = pinhole_rays(K, pix_l + sigma * rng.standard_normal((n, 2)))
    rays_r, jac_r = pinhole_rays(K, pix_r + sigma * rng.standard_normal((n, 2)))
    return rays_l, jac_l, rays_r, jac_r, R, t


def test_low_parallax_is_a_baseline_the_covariance_does_not_determine():
    # 60 points 150-200 baselines away at 0.5 px: a rotation alone is rejected (the parallax,
    # about 0.25 deg = 3.5 px, is there), but the baseline direction's 1-sigma error exceeds 5 deg.
    rays_l, jac_l, rays_r, jac_r, R, t = far_scene((150, 200), 0.5, seed=2, n=60)
    out = estimate_relative_orientation(rays_l, rays_r, ray_jacobian_left=jac_l, ray_jacobian_right=jac_r, rng=0)
    assert out.status == "low_parallax", out.message
    assert out.baseline_sigma_deg > robust.BASELINE_SIGMA_MAX_DEG
    assert out.diagnostics["rotation_only_F"] > out.diagnostics["rotation_only_F_limit"]
    # The pose is still the estimate, within its own (wide) uncertainty.
    assert np.rad2deg(geometry.rotation_angle(out.R, R)) < 5 * out.rotation_sigma_deg
    assert np.rad2deg(geometry.direction_angle(out.t, t)) < 5 * out.baseline_sigma_deg
    assert not out.ok


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_forward_motion_with_low_parallax_and_a_determined_baseline_is_ok(seed):
    # KITTI-like: a camera driving forward, points 8-100 baselines ahead, 0.5 px. The median
    # parallax is below 0.5 deg (the old parallax rule called this low_parallax and exited 3),
    # yet the baseline is determined to a few tenths of a degree: the status is ok.
    rays_l, jac_l, rays_r, jac_r, R, t = far_scene((8, 100), 0.5, seed=seed, n=400, forward=True)
    out = estimate_relative_orientation(rays_l, rays_r, ray_jacobian_left=jac_l, ray_jacobian_right=jac_r, rng=0)
    assert out.diagnostics["median_parallax_deg"] < 0.5
    assert out.status == "ok", out.message
    assert out.baseline_sigma_deg < 1.0
    assert np.rad2deg(geometry.rotation_angle(out.R, R)) < 5 * out.rotation_sigma_deg
    assert np.rad2deg(geometry.direction_angle(out.t, t)) < 5 * out.baseline_sigma_deg


def test_twisted_pair_ambiguity_is_reported():
    # Half of the pairs turned round (both rays negated): coplanarity is unchanged, but those
    # points triangulate behind both cameras, so cheirality cannot choose between t and -t.
    # The inliers are the half in front of the answer; the status says the family is split.
    s = make_scene("general", n=300, sigma_px=0.5, rng=71)
    l, r = s.rays_left.copy(), s.rays_right.copy()
    flip = np.arange(300) % 2 == 0
    l[flip] *= -1
    r[flip] *= -1
    out = estimate_relative_orientation(l, r, ray_jacobian_left=s.ray_jacobian_left,
                                        ray_jacobian_right=s.ray_jacobian_right, rng=0)
    assert out.status == "ambiguous_twisted_pair", out.message
    counts = np.sort(out.cheirality)[::-1]
    assert counts[0] - counts[1] < 0.1 * out.inliers.sum()


def test_every_status_is_documented():
    assert set(STATUSES) == {"ok", "near_planar", "pure_rotation", "ambiguous", "low_parallax",
                             "ambiguous_twisted_pair", "too_few_inliers"}


def test_deterministic_for_a_seed():
    s = make_scene("forward", n=300, sigma_px=1.0, rng=81)
    rays_r, jac_r, _ = contaminate(s, 0.4, seed=82)
    a = solve(s, rays_r, jac_r, rng=5)
    b = solve(s, rays_r, jac_r, rng=5)
    np.testing.assert_array_equal(a.R, b.R)
    np.testing.assert_array_equal(a.inliers, b.inliers)
    assert a.sigma_px == b.sigma_px


def test_sampson_px_matches_the_classic_pixel_formula():
    # The classic first-order geometric error in pixels, with F = K_r^-T E K_l^-1:
    # (x_r^T F x_l)^2 / ((F x_l)_1^2 + (F x_l)_2^2 + (F^T x_r)_1^2 + (F^T x_r)_2^2).
    # sampson_px uses an isotropic pixel scale per ray, exact on the optical axis; in a
    # narrow field (+-9 deg) the scale varies by under 2.5 %, so allow 5 %.
    s = make_scene("narrow_field", n=200, sigma_px=1.0, rng=91)
    E = geometry.essential_matrix(s.R_right_from_left, s.t_right_from_left)
    F = np.linalg.inv(s.K_right).T @ E @ np.linalg.inv(s.K_left)
    xl = np.c_[s.pixels_left, np.ones(200)]
    xr = np.c_[s.pixels_right, np.ones(200)]
    Fx = xl @ F.T
    Ftx = xr @ F
    classic = np.sum(xr * Fx, 1) / np.sqrt(Fx[:, 0]**2 + Fx[:, 1]**2 + Ftx[:, 0]**2 + Ftx[:, 1]**2)
    inv = lambda J: np.sum(J**2, axis=(1, 2)) / 2.0  # 1 / pixel_scale^2
    res = sampson_px(E[None], s.rays_left.T.copy(), s.rays_right.T.copy(), inv(s.ray_jacobian_left),
                     inv(s.ray_jacobian_right))[0]
    np.testing.assert_allclose(np.abs(res), np.abs(classic), rtol=0.05)


def test_estimate_sigma_on_a_mixture():
    rng = np.random.default_rng(101)
    res = np.r_[1.5 * rng.standard_normal(2000), rng.uniform(-40, 40, 3000)]
    sigma, frac = estimate_sigma(res, sigma0=1.0)
    assert abs(sigma - 1.5) < 1.5 * 5 / np.sqrt(2 * 2000)
    # The fraction is among the residuals it considers, |r| < 25 sigma0: 2000 inliers and
    # 3000 * 25 / 40 outliers; binomial standard error about 0.008, allow 5 of them.
    assert abs(frac - 2000 / (2000 + 3000 * 25 / 40)) < 0.04


def test_estimate_sigma_compiled_equals_the_numpy_form():
    """The compiled EM takes the NumPy form's iterations: sigma and fraction equal to rounding on
    mixtures of every inlier fraction, scale and size, and the degenerate cases alike."""
    rng = np.random.default_rng(102)
    for _ in range(100):
        n = int(rng.integers(3, 1500))
        inl = rng.random(n) < rng.uniform(0.1, 1.0)
        res = np.where(inl, rng.uniform(0.3, 3.0) * rng.standard_normal(n), rng.uniform(-80, 80, n))
        sigma0 = rng.uniform(0.3, 3.0)
        a = estimate_sigma(res, sigma0, compiled=False)
        b = estimate_sigma(res, sigma0)
        assert abs(a[0] - b[0]) <= 1e-12 * a[0] and abs(a[1] - b[1]) <= 1e-12


def test_bad_input():
    s = make_scene("general", n=30, sigma_px=1.0, rng=111)
    kw = dict(ray_jacobian_left=s.ray_jacobian_left, ray_jacobian_right=s.ray_jacobian_right)
    with pytest.raises(InputError, match="differ in length"):
        estimate_relative_orientation(s.rays_left, s.rays_right[:-1],
                                      ray_jacobian_left=s.ray_jacobian_left, ray_jacobian_right=s.ray_jacobian_right[:-1])
    bad = s.rays_left.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        estimate_relative_orientation(bad, s.rays_right, **kw)
    with pytest.raises(InputError, match="at least 5"):
        estimate_relative_orientation(s.rays_left[:4], s.rays_right[:4],
                                      ray_jacobian_left=s.ray_jacobian_left[:4], ray_jacobian_right=s.ray_jacobian_right[:4])
    with pytest.raises(InputError, match="pixel_scale_left"):
        estimate_relative_orientation(s.rays_left, s.rays_right)
    with pytest.raises(InputError, match="confidence"):
        estimate_relative_orientation(s.rays_left, s.rays_right, confidence=1.5, **kw)


def test_mostly_duplicate_pairs_give_a_status_not_an_exception():
    # 4 distinct pairs repeated: no pose can be determined, and that is a status.
    s = make_scene("general", n=4, sigma_px=0.0, rng=121)
    l = np.repeat(s.rays_left, 10, axis=0)
    r = np.repeat(s.rays_right, 10, axis=0)
    J_l = np.repeat(s.ray_jacobian_left, 10, axis=0)
    J_r = np.repeat(s.ray_jacobian_right, 10, axis=0)
    out = estimate_relative_orientation(l, r, ray_jacobian_left=J_l, ray_jacobian_right=J_r, rng=0)
    assert out.status == "too_few_inliers"
    assert not out.ok


# ---------------------------------------------------------------------------
# The final stage: soft (posterior) weights, the parallax tail, the fast path


def test_without_outliers_the_answer_is_least_squares_on_all_pairs():
    # No outliers: the mixture's posterior is about 1 for every pair, so the answer is the
    # weighted Horn solution on all of them (a hard 3-sigma cut would drop the largest
    # true residuals). Same pose as the solver on all pairs to a small fraction of its sigma.
    from stereo_ro import relative_orientation
    s = make_scene("general", n=400, sigma_px=1.0, rng=131)
    out = solve(s, s.rays_right, s.ray_jacobian_right)
    assert out.status == "ok", out.message
    assert out.inliers.sum() >= 399
    assert out.threshold_px >= 4.0 * out.sigma_px
    assert out.diagnostics["depth_outliers"] is None  # no outliers to learn a density from
    ref = relative_orientation(s.rays_left, s.rays_right, ray_jacobian_left=s.ray_jacobian_left,
                               ray_jacobian_right=s.ray_jacobian_right, sigma_left=1.0, sigma_right=1.0, rng=0)
    assert np.rad2deg(geometry.rotation_angle(out.R, ref.R)) < 0.1 * out.rotation_sigma_deg
    assert np.rad2deg(geometry.direction_angle(out.t, ref.t)) < 0.1 * out.baseline_sigma_deg


def test_inlier_posterior_and_its_cut():
    from stereo_ro.robust import MAX_CUT_SIGMAS, MIN_CUT_SIGMAS, _posterior_cut, inlier_posterior
    sigma, frac, half = 1.3, 0.6, 25.0 * 1.3
    cut = _posterior_cut(sigma, frac, half)
    assert MIN_CUT_SIGMAS * sigma <= cut <= MAX_CUT_SIGMAS * sigma
    np.testing.assert_allclose(inlier_posterior([cut], sigma, frac, half), [0.5], rtol=1e-12)
    w = inlier_posterior(np.linspace(0, 10, 50), sigma, frac, half)
    assert np.all(np.diff(w) < 0) and w[0] < 1 and w[-1] > 0
    # Hardly any outliers: the cut goes to its upper bound; overwhelming ones, to the lower.
    assert _posterior_cut(sigma, 1 - 1e-9, half) == MAX_CUT_SIGMAS * sigma
    assert _posterior_cut(sigma, 1e-6, half) == MIN_CUT_SIGMAS * sigma


def test_a_match_on_the_epipolar_line_far_too_near_is_not_an_inlier():
    # One pair's right ray moved along its epipolar line to the image of a point 2.5x nearer
    # than the nearest scene point: no epipolar test can reject it (Sampson distance 0),
    # but its parallax is far beyond every other pair's, and such a match pulls the
    # baseline hardest.
    s = make_scene("general", n=300, sigma_px=1.0, rng=141)
    rays_r, jac_r, truth = contaminate(s, 0.3, seed=142)
    R, t = s.R_right_from_left, s.t_right_from_left
    near = np.linalg.norm(s.points_left, axis=1).min()
    for k in np.flatnonzero(truth):
        X = s.rays_left[k] * (near / 2.5)  # on the (noisy) left ray: exactly epipolar
        x = s.K_right @ (R @ X + t)
        if x[2] > 0 and np.all((x[:2] / x[2] > 0) & (x[:2] / x[2] < s.size_right)):
            break
    r0, j0 = pinhole_rays(s.K_right, (x[:2] / x[2])[None])
    rays_r[k], jac_r[k] = r0[0], j0[0]
    assert abs(float(rays_r[k] @ geometry.essential_matrix(R, t) @ s.rays_left[k])) < 1e-9
    out = solve(s, rays_r, jac_r)
    assert out.status == "ok", out.message
    assert not out.inliers[k]
    assert out.inliers[truth].mean() > 0.99


def test_fast_path_finds_the_global_search_minimum(monkeypatch):
    # Far from planar the final stage refines the RANSAC model instead of running Horn's
    # global search; forcing the search must give the same pose (within 5 % of its sigma).
    import stereo_ro.robust as robust
    s = make_scene("sideways", n=400, sigma_px=1.0, rng=151)
    rays_r, jac_r, truth = contaminate(s, 0.5, seed=152)
    fast = solve(s, rays_r, jac_r)
    monkeypatch.setattr(robust, "_maybe_planar", lambda *a: (True, None))
    monkeypatch.setattr(robust, "NEAR_PLANAR_SEARCH", "global")
    full = solve(s, rays_r, jac_r)
    assert fast.status == full.status == "ok"
    assert (fast.diagnostics["final_path"], full.diagnostics["final_path"]) == ("fast", "planar_global")
    assert np.rad2deg(geometry.rotation_angle(fast.R, full.R)) < 0.05 * full.rotation_sigma_deg
    assert np.rad2deg(geometry.direction_angle(fast.t, full.t)) < 0.05 * full.baseline_sigma_deg
    assert np.sum(fast.inliers != full.inliers) <= 2


def test_unequal_cameras_residuals_in_pixels_of_each_image():
    # f = 800 px on the left and 520 px on the right, 1 px of noise in each: sigma comes out
    # at 1 px only if each ray is scaled by its own camera (an averaged focal length would
    # bias it by about 20 %), and the pose is within its predicted uncertainty.
    s = make_scene("unequal_cameras", n=600, sigma_px=1.0, rng=161)
    assert s.K_left[0, 0] != s.K_right[0, 0]
    rays_r, jac_r, truth = contaminate(s, 0.5, seed=162)
    out = solve(s, rays_r, jac_r)
    assert out.status == "ok", out.message
    assert abs(out.sigma_px - 1.0) < 5 / np.sqrt(2 * truth.sum())
    assert np.rad2deg(geometry.rotation_angle(out.R, s.R_right_from_left)) < 5 * out.rotation_sigma_deg
    assert np.rad2deg(geometry.direction_angle(out.t, s.t_right_from_left)) < 5 * out.baseline_sigma_deg
    assert np.sum(truth & ~out.inliers) <= 0.01 * truth.sum() + 3


# ---------------------------------------------------------------------------
# The near-planar final stage: local refinements instead of Horn's global search


def _rows(s, rays_r=None):
    """Rays by component and the 1 / pixel_scale^2 of each (the focal lengths), for the helpers."""
    r = s.rays_right if rays_r is None else rays_r
    inv_l = np.full(len(r), 1.0 / s.focal_left**2)
    inv_r = np.full(len(r), 1.0 / s.focal_right**2)
    return s.rays_left, r, np.ascontiguousarray(s.rays_left.T), np.ascontiguousarray(r.T), inv_l, inv_r


def test_front_and_parallax_equal_triangulation_and_parallax_deg():
    from stereo_ro.robust import _front_and_parallax, _parallax_deg
    s = make_scene("general", n=200, sigma_px=1.0, rng=171)
    R, t = s.R_right_from_left, s.t_right_from_left
    l = np.r_[s.rays_left, s.rays_left[:3]]
    r = np.r_[s.rays_right, s.rays_left[:3] @ R.T]  # no parallax: far points, in front for either sign
    front, front_reversed, parallax = _front_and_parallax(np.ascontiguousarray(l.T), np.ascontiguousarray(r.T), R, t)
    for sign, got in ((1.0, front), (-1.0, front_reversed)):
        _, zl, zr = geometry.triangulate_midpoint(l, r, R, sign * t)
        np.testing.assert_array_equal(got, (zl > 0) & (zr > 0))
    assert front[-3:].all() and front_reversed[-3:].all()
    np.testing.assert_allclose(parallax, _parallax_deg(l, r, R), rtol=1e-12, atol=1e-12)


def test_msac_judge_picks_the_sign_of_t_in_front():
    from stereo_ro.robust import _msac_judge
    s = make_scene("general", n=200, sigma_px=1.0, rng=172)
    R, t = s.R_right_from_left, s.t_right_from_left
    args = _rows(s) + (3.0,)
    score, good, t_plus = _msac_judge(R, t, *args)
    score_m, good_m, t_minus = _msac_judge(R, -t, *args)
    np.testing.assert_array_equal(t_plus, t)
    np.testing.assert_array_equal(t_minus, t)  # -t puts the scene behind: the judge turns it round
    assert score == score_m and np.array_equal(good, good_m)
    # 1 px noise in each image: all 200 pairs within 3 px but for a Gaussian tail (0.3 %).
    assert good.sum() >= 195


def test_planar_candidates_recover_the_true_pose_of_a_noise_free_near_planar_scene():
    # Started from the planar ambiguity's other motion (what RANSAC can return on a plane),
    # the homography's motions refined on their own inliers give back the true pose.
    from stereo_ro.robust import _planar_candidates
    s = make_scene("near_planar", n=200, sigma_px=0.0, rng=173)
    R_true, t_true = s.R_right_from_left, s.t_right_from_left
    H, _ = geometry.homography_from_rays(s.rays_left, s.rays_right)
    motions = [(Rh, th / np.linalg.norm(th)) for Rh, th, _ in geometry.decompose_homography(H)]
    wrong = max(motions, key=lambda m: geometry.rotation_angle(m[0], R_true))
    assert np.rad2deg(geometry.rotation_angle(wrong[0], R_true)) > 1.0  # a genuinely different start
    (R, t), _ = _planar_candidates(wrong, *_rows(s), 1.0, np.ones(200, bool))
    # Noise-free: the refinement converges to the exact pose (the solver's noise-free tolerance).
    assert geometry.rotation_angle(R, R_true) < 1e-8
    assert geometry.direction_angle(t, t_true) < 1e-8


@pytest.mark.parametrize("fraction,seed", [(0.0, 181), (0.3, 182), (0.5, 183), (0.7, 184)])
def test_near_planar_local_search_finds_the_global_search_minimum(monkeypatch, fraction, seed):
    # The near-planar final stage refines the RANSAC model and the homography's motions
    # instead of running Horn's global search; forcing the search must give the same pose,
    # to a small fraction of its sigma (the two end in the same EM on the same minimum).
    from stereo_ro import robust
    s = make_scene("near_planar", n=300, sigma_px=1.0, rng=seed)
    rays_r, jac_r, _ = contaminate(s, fraction, seed=seed + 100)
    local = solve(s, rays_r, jac_r)
    monkeypatch.setattr(robust, "NEAR_PLANAR_SEARCH", "global")
    full = solve(s, rays_r, jac_r)
    assert local.status == full.status == "near_planar", (local.message, full.message)
    assert (local.diagnostics["final_path"], full.diagnostics["final_path"]) == ("planar_local", "planar_global")
    assert np.rad2deg(geometry.rotation_angle(local.R, full.R)) < 0.1 * full.rotation_sigma_deg
    assert np.rad2deg(geometry.direction_angle(local.t, full.t)) < 0.1 * full.baseline_sigma_deg
    assert np.sum(local.inliers != full.inliers) <= 2


def test_inverse_depths_are_baselines_over_depth_and_ignore_the_off_line_component():
    from stereo_ro.robust import inverse_depths
    s = make_scene("general", n=50, sigma_px=0.0, rng=181)
    R, t = s.R_right_from_left, s.t_right_from_left
    lT, rT = s.rays_left.T.copy(), s.rays_right.T.copy()
    ones = np.ones(50)
    rho, _ = inverse_depths(lT, rT, R, 3.0 * t, ones, ones)  # the length of t does not matter
    np.testing.assert_allclose(rho, np.linalg.norm(t) / np.linalg.norm(s.points_left, axis=1), rtol=1e-9)
    # Off the epipolar line (along the plane's normal): the same position along the line.
    normal = np.cross(t, (R @ lT).T)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    off = s.rays_right + 0.01 * normal
    off /= np.linalg.norm(off, axis=1, keepdims=True)
    np.testing.assert_allclose(inverse_depths(lT, off.T.copy(), R, t, ones, ones)[0], rho, rtol=1e-9)
    # Behind both cameras: the same rays reversed on the right and the left.
    behind, _ = inverse_depths(-lT, -rT, R, t, ones, ones)
    assert np.all(behind < 0)


def test_inverse_depth_noise_is_its_first_order_change_along_the_epipolar_lines():
    from stereo_ro.robust import inverse_depths
    s = make_scene("forward", n=40, sigma_px=0.0, rng=182)
    R, t = s.R_right_from_left, s.t_right_from_left / np.linalg.norm(s.t_right_from_left)
    lT, rT = s.rays_left.T.copy(), s.rays_right.T.copy()
    zero, one = np.zeros(40), np.ones(40)
    rho, sig_r = inverse_depths(lT, rT, R, t, zero, one)
    _, sig_l = inverse_depths(lT, rT, R, t, one, zero)
    d = 1e-7  # radians
    normal = np.cross(t, (R @ lT).T)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)

    def turn(v, axis):  # rotate each row of v by d about its axis (within the epipolar plane)
        return v * np.cos(d) + np.cross(axis, v) * np.sin(d)

    rho_r = inverse_depths(lT, turn(s.rays_right, normal).T.copy(), R, t, zero, zero)[0]
    left_axis = normal @ R  # the same plane, in left coordinates
    rho_l = inverse_depths(turn(s.rays_left, left_axis).T.copy(), rT, R, t, zero, zero)[0]
    # Central differences would be exact to O(d^2); one-sided, to O(d) relative: 1e-5.
    np.testing.assert_allclose(np.abs(rho_r - rho) / d, sig_r, rtol=1e-5)
    np.testing.assert_allclose(np.abs(rho_l - rho) / d, sig_l, rtol=1e-5)


def test_depth_likelihood_ratio_favours_the_scene_depths():
    from stereo_ro.robust import DEPTH_MIN_PAIRS, depth_likelihood_ratio, inverse_depths
    rng = np.random.default_rng(183)
    s = make_scene("general", n=400, sigma_px=0.0, rng=184)
    R, t = s.R_right_from_left, s.t_right_from_left
    lT = s.rays_left.T.copy()
    # The first 200 pairs are the scene; the others random right rays (outliers).
    r = s.rays_right.copy()
    r[200:] = rng.normal(size=(200, 3)) + [0, 0, 3]
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    rT = r.T.copy()
    w = np.r_[np.full(200, 0.99), np.full(200, 0.01)]
    noise = np.full(400, 1e-3)
    every = np.ones(400, bool)
    ratio = depth_likelihood_ratio(lT, rT, R, t, w, noise, noise, every)
    rho = inverse_depths(lT, rT, R, t, noise, noise)[0]
    lo, hi = rho[:200].min(), rho[:200].max()
    assert np.median(ratio[:200]) > 1
    far_off = (rho < lo - 0.5 * (hi - lo)) | (rho > hi + 0.5 * (hi - lo))
    assert far_off.sum() > 20 and np.all(ratio[far_off] < 1)
    # Too few outliers (by weight) to estimate their density: uniform over the inverse depths
    # the pairs span. The scene's 200 pairs and 10 of the far-off outliers (outlier weight 12):
    # the scene's depths still favoured, the far-off ones not; with outlier weight below
    # DEPTH_MIN_OUTLIER_PAIRS no ratio at all.
    from stereo_ro.robust import DEPTH_MIN_OUTLIER_PAIRS

    some = np.r_[np.arange(200), np.flatnonzero(far_off)[:10]]
    lT_s, rT_s = lT[:, some].copy(), rT[:, some].copy()
    w_some = np.r_[np.full(200, 0.99), np.zeros(10)]
    few = depth_likelihood_ratio(lT_s, rT_s, R, t, w_some, noise[some], noise[some], every[some])
    assert np.median(few[:200]) > 1 and np.all(few[200:] < 1)
    w_none = np.r_[np.ones(200), np.zeros(DEPTH_MIN_OUTLIER_PAIRS - 1)]
    some = some[:200 + DEPTH_MIN_OUTLIER_PAIRS - 1]
    assert depth_likelihood_ratio(lT[:, some].copy(), rT[:, some].copy(), R, t, w_none, noise[some], noise[some],
                                  every[some]) is None


def _plant_on_epipolar_lines(s, rays_r, jac_r, which, count, inverse_depth_ratio, rng, noise_px=0.0):
    """Move the right rays of the first ``count`` pairs of ``which`` that stay in the image to the
    image of the point on the left ray at ``inverse_depth_ratio`` (a range) times the scene's
    largest inverse depth, plus pixel noise; the pairs moved."""
    R, t = s.R_right_from_left, s.t_right_from_left
    nearest = np.linalg.norm(s.points_left, axis=1).min()
    moved = []
    for k in which:
        X = s.rays_left[k] * nearest / rng.uniform(*inverse_depth_ratio)
        x = s.K_right @ (R @ X + t)
        px = x[:2] / x[2] + rng.normal(0.0, noise_px, 2)
        if x[2] > 0 and np.all((px > 0) & (px < s.size_right)):
            r0, j0 = pinhole_rays(s.K_right, px[None])
            rays_r[k], jac_r[k] = r0[0], j0[0]
            moved.append(k)
        if len(moved) == count:
            break
    return moved


@pytest.mark.parametrize("depth_prior", [True, False])
def test_matches_on_their_epipolar_lines_nearer_than_the_scene(monkeypatch, depth_prior):
    # Three outliers moved onto their epipolar lines (Sampson distance 0) at inverse depths
    # 1.1-1.2x the scene's largest: beyond the parallax-tail rule's reach (1.5x the 95th
    # percentile of the parallax), within the depth prior's. The nearest pairs pull the
    # baseline hardest. Without the prior the epipolar test keeps them all.
    import stereo_ro.robust as robust
    monkeypatch.setattr(robust, "DEPTH_PRIOR", depth_prior)
    s = make_scene("general", n=600, sigma_px=1.0, rng=185)
    rays_r, jac_r, truth = contaminate(s, 0.5, seed=186)
    planted = _plant_on_epipolar_lines(s, rays_r, jac_r, np.flatnonzero(~truth), 3, (1.1, 1.2),
                                       np.random.default_rng(187))
    assert len(planted) == 3
    out = solve(s, rays_r, jac_r)
    assert out.status == "ok", out.message
    kept = int(out.inliers[planted].sum())
    assert kept == (0 if depth_prior else 3)
    assert out.inliers[truth].mean() > 0.99
    # Reported: the planted three and the random outliers that happened to lie near their lines.
    if depth_prior:
        assert out.diagnostics["depth_outliers"] >= 3
    else:
        assert out.diagnostics["depth_outliers"] is None


def test_plane_trend_is_the_inverse_depth_of_a_plane():
    # Points exactly on a plane n.X = d: 1/depth along the unit left ray is n.l/d, linear in l.
    from stereo_ro.robust import _plane_trend, inverse_depths
    s = make_scene("general", n=80, sigma_px=0.0, rng=192)
    R, t = s.R_right_from_left, s.t_right_from_left
    normal, d = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0]), 6.0
    lam = d / (s.rays_left @ normal)
    X = s.rays_left * lam[:, None]
    r = X @ R.T + t
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    lT, rT = s.rays_left.T.copy(), r.T.copy()
    rho, sig = inverse_depths(lT, rT, R, t, np.full(80, 1e-3), np.full(80, 1e-3))
    np.testing.assert_allclose(rho, 1.0 / lam, rtol=1e-9)
    np.testing.assert_allclose(_plane_trend(lT, rho, sig, np.ones(80)), rho, rtol=1e-9)


@pytest.mark.parametrize("detrend", [True, False])
def test_matches_off_the_plane_of_a_near_planar_scene(monkeypatch, detrend):
    # Near-planar scene (relief 1 %): three outliers moved onto their epipolar lines at the
    # depth of the plane's far or near edge where the plane itself is the other way, i.e.
    # within the scene's range of depths (the plain depth prior cannot see them) but far
    # off the plane at that point in the image. The inverse depth relative to the best
    # plane can.
    import stereo_ro.robust as robust
    monkeypatch.setattr(robust, "DEPTH_DETREND", detrend)
    s = make_scene("near_planar", n=800, sigma_px=1.0, rng=193)
    rays_r, jac_r, truth = contaminate(s, 0.5, seed=194)
    R, t = s.R_right_from_left, s.t_right_from_left
    depth = np.linalg.norm(s.points_left, axis=1)
    lo, hi = np.percentile(depth, [10, 90])
    planted = []
    for k in np.flatnonzero(~truth):
        # The plane's depth along this ray (from the nearest true point's direction), and
        # the opposite end of the scene's range.
        j = np.argmax(s.rays_left[truth] @ s.rays_left[k])
        own = depth[truth][j]
        X = s.rays_left[k] * (hi if own < np.median(depth) else lo)
        x = s.K_right @ (R @ X + t)
        px = x[:2] / x[2]
        if x[2] > 0 and np.all((px > 0) & (px < s.size_right)) and abs(own - np.median(depth)) > 0.3 * (hi - lo):
            r0, j0 = pinhole_rays(s.K_right, px[None])
            rays_r[k], jac_r[k] = r0[0], j0[0]
            planted.append(k)
        if len(planted) == 3:
            break
    assert len(planted) == 3
    out = solve(s, rays_r, jac_r)
    kept = int(out.inliers[planted].sum())
    assert kept == (0 if detrend else 3)
    assert out.inliers[truth].mean() > 0.99


@pytest.mark.parametrize("count, inverse_depth_ratio, allowed_lost, seed", [
    # 20 true matches (6 % of the inliers) nearer than the rest of the scene: a foreground
    # object. Each true inlier falls outside the cut (2.5-3 sigma here) with probability ~1 %.
    (20, (1.15, 1.45), 1, 188),
    # 40 (13 %) spread over inverse depths 1.1-3x the scene's largest: a sparse tail of real
    # structure (the rendered sample's foreground is like this), which fixed-width kernels on
    # a few nodes would call empty (they dropped 55 of the sample's first pair's 1010 inliers).
    # As sparse as the outliers there, the tail's density cannot vouch for a pair whose own
    # residual is in doubt: beyond 2 sigma (4.6 %) plus the cut's 1 %, 2.2 of 40 expected.
    (40, (1.1, 3.0), 4, 195),
])
def test_the_depth_prior_keeps_a_real_foreground(count, inverse_depth_ratio, allowed_lost, seed):
    s = make_scene("general", n=600, sigma_px=1.0, rng=seed)
    rays_r, jac_r, truth = contaminate(s, 0.5, seed=seed + 1)
    fg = _plant_on_epipolar_lines(s, rays_r, jac_r, np.flatnonzero(truth), count, inverse_depth_ratio,
                                  np.random.default_rng(seed + 2), noise_px=1.0)
    assert len(fg) == count
    out = solve(s, rays_r, jac_r)
    assert out.status == "ok", out.message
    assert out.inliers[fg].sum() >= count - allowed_lost
    assert np.rad2deg(geometry.direction_angle(out.t, s.t_right_from_left)) < 5 * out.baseline_sigma_deg


def test_depth_flags_far_beyond_the_residuals_expectation_are_not_used(monkeypatch):
    # A depth model that would drop many more of the pairs the residuals keep than the
    # residuals' mixture expects outliers among them misdescribes the scene: no ratios at all.
    import stereo_ro.robust as robust
    s = make_scene("general", n=600, sigma_px=1.0, rng=198)
    rays_r, jac_r, truth = contaminate(s, 0.5, seed=199)
    lT, rT = s.rays_left.T.copy(), rays_r.T.copy()
    R, t = s.R_right_from_left, s.t_right_from_left
    sl = robust._pixel_scale("left", s.rays_left, None, s.ray_jacobian_left)
    sr = robust._pixel_scale("right", rays_r, None, jac_r)
    inv_l, inv_r = 1 / sl**2, 1 / sr**2
    res = robust._sampson_pose_px(R, t, lT, rT, inv_l, inv_r)
    sigma, fraction = robust.estimate_sigma(res, 1.0)
    w = robust.inlier_posterior(res, sigma, fraction, 25.0)
    honest = robust._depth_ratios(lT, rT, (R, t), res, sigma, w, inv_l, inv_r)
    assert honest is not None and honest.shape == (600,)
    assert np.sum(robust._dropped_for_depth(honest, w) & (w >= 0.5)) <= 5
    # Every pair has its ratio, also those far from their lines at this pose (a refined pose
    # may bring one near): far beyond the scene's inverse depths, below 1.
    rho, _ = robust.inverse_depths(lT, rT, R, t, sigma / sl, sigma / sr)
    far_off = (np.abs(res) > robust.MAX_CUT_SIGMAS * sigma) & (np.abs(rho) > 3 * rho[truth].max())
    assert far_off.sum() > 20 and np.all(honest[far_off] < 1)
    # The same call with a ratio that rejects every other pair.
    monkeypatch.setattr(robust, "_depth_ratio",
                        lambda rho, sig, order, weights, at: np.where(np.arange(at.sum()) % 2 == 0, 1e-6, 2.0))
    assert np.sum(np.abs(res) < robust.MAX_CUT_SIGMAS * sigma) > 100
    assert robust._depth_ratios(lT, rT, (R, t), res, sigma, w, inv_l, inv_r) is None


def test_depth_ratio_stays_finite_where_a_pair_has_no_depth(monkeypatch):
    # A pair exactly at the epipole has no epipolar plane: rounding can give it an inverse
    # depth of 1e283 or NaN. Its ratio, and every other pair's, must stay finite.
    import stereo_ro.robust as robust
    s = make_scene("general", n=300, sigma_px=1.0, rng=200)
    rays_r, _, truth = contaminate(s, 0.4, seed=201)
    R, t = s.R_right_from_left, s.t_right_from_left
    exact = robust.inverse_depths

    def degenerate(*args):
        rho, sig = exact(*args)
        rho[:3], sig[:3] = (1e283, np.inf, np.nan), (1e283, np.inf, np.nan)
        return rho, sig

    monkeypatch.setattr(robust, "inverse_depths", degenerate)
    w = np.where(truth, 0.99, 0.01)
    noise = np.full(300, 1e-3)
    ratio = robust.depth_likelihood_ratio(s.rays_left.T.copy(), rays_r.T.copy(), R, t, w, noise, noise,
                                          np.ones(300, bool))
    assert np.all(np.isfinite(ratio)) and np.all(ratio >= 0)


# ---------------------------------------------------------------------------
# Narrow fields: the rotation/translation confusion (issue 15)

OBJECT_RING = SHARED / "data" / "object_ring_matches" / "matches.npz"
needs_object_ring = pytest.mark.skipif(not OBJECT_RING.is_file(), reason="shared object_ring_matches not available")


def errors_deg(out, R_true, t_true):
    return (np.rad2deg(geometry.rotation_angle(out.R, R_true)), np.rad2deg(geometry.direction_angle(out.t, t_true)))


@needs_object_ring
@pytest.mark.parametrize("pair", ["pair02", "pair21", "pair28"])
@pytest.mark.parametrize("seed", [0, 1])
def test_object_ring_pairs_are_not_taken_for_a_rotation(pair, seed):
    # Real SIFT matches of a small object in a narrow field (f ~ 3300 px), the camera orbiting it
    # by 7.7 deg. Before the search for competing minima, RANSAC's basin won on these seeds:
    # R ~ I (7.4-7.8 deg off, the truth's own angle) with a tiny parallax. With one noise scale,
    # pair21's broad matches (1-2 px, half of them) pulled its pose 6 deg off and left the
    # baseline undetermined (low_parallax); with two scales each pair has its precision.
    data = np.load(OBJECT_RING)
    rays_l, jac_l = pinhole_rays(data[f"{pair}/K_left"], data[f"{pair}/points_left"])
    rays_r, jac_r = pinhole_rays(data[f"{pair}/K_right"], data[f"{pair}/points_right"])
    out = estimate_relative_orientation(rays_l, rays_r, ray_jacobian_left=jac_l, ray_jacobian_right=jac_r, rng=seed)
    assert out.status == "ok", out.message
    assert out.diagnostics["noise_model"]["components"] == 2
    rot, base = errors_deg(out, data[f"{pair}/R_true"], data[f"{pair}/t_true_unit"])
    # Within 3 predicted sigmas of a truth that is itself measured (the data set's calibration).
    assert rot < 3 * out.rotation_sigma_deg and base < 3 * out.baseline_sigma_deg, (rot, base)
    assert out.diagnostics["competitor_search"]
    # Every distinct competing minimum (R ~ I among them where the search finds it) is far worse.
    distinct = [c for c in out.competing_minima if c["distinct"]]
    assert distinct and min(c["delta_chi2"] for c in distinct) > robust.AMBIGUITY_CHI2


@pytest.mark.parametrize("n, seed", [(60, 1), (60, 6), (60, 7), (150, 4), (150, 9)])
def test_object_orbit_finds_the_minimum_the_ransac_basin_misses(n, seed):
    # The synthetic twin of the object ring (scene kind object_orbit, sigma 0.4 px): on these
    # seeds the RANSAC model's basin is R ~ I (7.7-8.3 deg off, with COMPETITOR_SEARCH = "never").
    s = make_scene("object_orbit", n=n, sigma_px=0.4, rng=seed)
    out = solve(s, s.rays_right, s.ray_jacobian_right)
    assert out.status == "ok", out.message
    rot, base = errors_deg(out, s.R_right_from_left, s.t_right_from_left)
    assert rot < 5 * out.rotation_sigma_deg and base < 5 * out.baseline_sigma_deg, (rot, base)
    # sigma from the data: relative standard error 1 / sqrt(2 n), allow 5.
    assert abs(out.sigma_px - 0.4) < 0.4 * 5 / np.sqrt(2 * n)
    for c in out.competing_minima:
        assert c["delta_chi2"] > 0 and c["inliers"] == c["behind"] + c["in_front"]


def test_object_orbit_with_outliers():
    s = make_scene("object_orbit", n=150, sigma_px=0.4, rng=3)
    rays_r, jac_r, truth = contaminate(s, 0.2, seed=4)
    out = solve(s, rays_r, jac_r)
    assert out.status == "ok", out.message
    rot, base = errors_deg(out, s.R_right_from_left, s.t_right_from_left)
    assert rot < 5 * out.rotation_sigma_deg and base < 5 * out.baseline_sigma_deg, (rot, base)
    assert np.sum(truth & ~out.inliers) <= 0.01 * truth.sum() + 3


def test_the_status_table_is_the_one_place():
    assert robust.USABLE_STATUSES == ("ok", "near_planar")
    assert set(robust.POOLABLE_STATUSES) == {"ok", "near_planar", "ambiguous", "low_parallax"}
    for status in STATUSES:
        assert robust.status_exit_code(status) == (0 if status in robust.USABLE_STATUSES else 3)
    with pytest.raises(ValueError):
        robust.status_exit_code("fine")


def test_result_json_carries_the_competing_minima(tmp_path):
    # The pipeline writes every competing minimum (pose, chi-square difference, cheirality) into result.json.
    import json

    from stereo_ro.camera import Camera
    from stereo_ro.pipeline import solve_matches

    s = make_scene("object_orbit", n=60, sigma_px=0.4, rng=1)
    cam = Camera(s.K_left, np.zeros(5), s.size_left)
    record = solve_matches(s.pixels_left, s.pixels_right, cam, out_dir=tmp_path / "run", rng=0)
    saved = json.loads((tmp_path / "run" / "result.json").read_text())
    assert saved["status"] == record["status"] == "ok"
    assert saved["diagnostics"]["competitor_search"] is True
    assert saved["competing_minima"], "the R ~ I minimum of this seed at least"
    for c in saved["competing_minima"]:
        assert np.asarray(c["R"]).shape == (3, 3) and len(c["t"]) == 3 and len(c["q"]) == 4
        assert c["delta_chi2"] > 0 and c["inliers"] == c["behind"] + c["in_front"]
        assert isinstance(c["physical"], bool) and isinstance(c["distinct"], bool)


# ---------------------------------------------------------------------------
# PROSAC: samples ordered by each pair's score


def ratio_scores(truth, seed, informative=True):
    """Scores like the ratio test's: inliers mostly lower (better) than outliers, or no information."""
    rng = np.random.default_rng(seed)
    if not informative:
        return rng.uniform(0.0, 0.8, len(truth))
    return np.where(truth, rng.uniform(0.0, 0.6, len(truth)), rng.uniform(0.3, 0.8, len(truth)))


@pytest.mark.parametrize("fraction", [0.5, 0.7])
def test_prosac_with_informative_scores_draws_fewer_samples_for_the_same_answer(fraction):
    s = make_scene("general", n=400, sigma_px=1.0, rng=21)
    rays_r, jac_r, truth = contaminate(s, fraction, seed=22)
    kw = dict(ray_jacobian_left=s.ray_jacobian_left, ray_jacobian_right=jac_r, rng=0)
    plain = estimate_relative_orientation(s.rays_left, rays_r, **kw)
    out = estimate_relative_orientation(s.rays_left, rays_r, scores=ratio_scores(truth, 23), **kw)
    assert plain.diagnostics["sampling"] == "uniform" and out.diagnostics["sampling"] == "prosac"
    assert out.status == plain.status == "ok", out.message
    # the uniform bound at these inlier ratios: 0.9999 confidence needs hundreds to thousands of samples
    assert out.diagnostics["samples"] < plain.diagnostics["samples"] / 4
    # the same final inliers up to a few borderline pairs, the error within the predicted sigmas
    assert np.sum(out.inliers != plain.inliers) <= 0.01 * len(truth) + 2
    assert np.rad2deg(geometry.rotation_angle(out.R, s.R_right_from_left)) < 5 * out.rotation_sigma_deg
    assert np.rad2deg(geometry.direction_angle(out.t, s.t_right_from_left)) < 5 * out.baseline_sigma_deg


def test_prosac_with_uninformative_scores_still_finds_the_answer():
    s = make_scene("general", n=400, sigma_px=1.0, rng=31)
    rays_r, jac_r, truth = contaminate(s, 0.7, seed=32)
    out = estimate_relative_orientation(s.rays_left, rays_r, ray_jacobian_left=s.ray_jacobian_left,
                                        ray_jacobian_right=jac_r, rng=0,
                                        scores=ratio_scores(truth, 33, informative=False))
    assert out.status == "ok", out.message
    assert np.rad2deg(geometry.rotation_angle(out.R, s.R_right_from_left)) < 5 * out.rotation_sigma_deg
    assert np.rad2deg(geometry.direction_angle(out.t, s.t_right_from_left)) < 5 * out.baseline_sigma_deg


def test_prosac_draws_the_first_samples_from_the_best_pairs():
    n = 300
    scores = np.random.default_rng(0).uniform(size=n)
    p = robust._Prosac(scores, 0.9999)
    rng = np.random.default_rng(1)
    idx = np.concatenate([p.draw(rng, done, 256) for done in range(0, 2048, 256)])
    rank = np.empty(n, int)
    rank[p.order] = np.arange(n)
    r = rank[idx]
    assert np.all(np.sort(r, axis=1)[:, 1:] != np.sort(r, axis=1)[:, :-1])  # five distinct pairs each
    # sample t lies within the best n(t) pairs and holds the n(t)-th of them
    t = np.arange(1, len(idx) + 1)
    n_t = p.sizes[np.searchsorted(p.T_prime, t)]
    assert np.all(r.max(axis=1) == n_t - 1) and np.all(r[:, 0] == n_t - 1)
    assert np.all(np.diff(n_t) >= 0) and n_t[0] == 5 and n_t[-1] < n
    # with every pair an inlier the bound is met at once (one sample), on the smallest allowed set
    assert p.needed(np.ones(n, bool)) == 1
    # no inlier among the best pairs: no PROSAC bound
    assert p.needed(np.zeros(n, bool)) == np.inf


def test_scores_must_be_one_finite_value_per_pair():
    s = make_scene("general", n=50, sigma_px=1.0, rng=0)
    kw = dict(pixel_scale_left=s.focal_left, pixel_scale_right=s.focal_right)
    with pytest.raises(InputError, match="one value per pair"):
        estimate_relative_orientation(s.rays_left, s.rays_right, scores=np.zeros(49), **kw)
    bad = np.zeros(50)
    bad[3] = np.nan
    with pytest.raises(InputError, match="finite"):
        estimate_relative_orientation(s.rays_left, s.rays_right, scores=bad, **kw)


def test_estimate_from_pixels_passes_each_valid_pairs_score():
    from stereo_ro.camera import Camera, estimate_from_pixels

    s = make_scene("general", n=200, sigma_px=0.5, rng=3)
    cam_l = Camera(s.K_left, np.zeros(5), s.size_left)
    cam_r = Camera(s.K_right, np.zeros(5), s.size_right)
    scores = np.linspace(0.1, 0.8, 200)
    out = estimate_from_pixels(s.pixels_left, s.pixels_right, cam_l, cam_r, rng=0, scores=scores)
    assert out.diagnostics["sampling"] == "prosac" and out.status == "ok"
    assert estimate_from_pixels(s.pixels_left, s.pixels_right, cam_l, cam_r, rng=0).diagnostics["sampling"] == "uniform"
    with pytest.raises(InputError, match="one value per match"):
        estimate_from_pixels(s.pixels_left, s.pixels_right, cam_l, cam_r, scores=scores[:-1])


def test_few_outliers_still_meet_the_depth_test():
    # A compact object in a narrow field (object_orbit) with 20 % outliers at n = 150: about 30
    # outliers, most far from their epipolar lines, so less than DEPTH_MIN_PAIRS of outlier
    # weight to estimate the outliers' depth density from. An outlier that happens to lie near
    # its epipolar line triangulates off the object (there: 1 in 6 seeds) and pulls the
    # baseline by degrees; the outliers' density is then taken as uniform along the line.
    far, lost = 0, 0
    for seed in range(30):
        s = make_scene("object_orbit", n=150, sigma_px=0.4, rng=seed)
        rays_r, jac_r, truth = contaminate(s, 0.2, seed=1000 + seed)
        out = solve(s, rays_r, jac_r, rng=seed)
        _, depth, _ = geometry.triangulate_midpoint(s.rays_left, rays_r, out.R, out.t)
        lo, hi = depth[truth].min(), depth[truth].max()
        accepted = out.inliers & ~truth
        far += int(np.sum(accepted & ((depth < lo - 0.5) | (depth > hi + 0.5))))
        lost += int(np.sum(truth & ~out.inliers))
    assert far == 0
    assert lost <= 0.01 * 30 * 120  # the depth test costs (almost) no true inlier
