"""stereo_ro.relative_orientation: recovery, conventions, uncertainty, input checks.

Tolerances: noise-free recovery is held to 1e-8 rad (float precision times the
conditioning of the problem, which is at most ~1e4 for these scenes); noisy results
are held to multiples of the predicted or the injected noise, as commented.
"""

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

import stereo_ro
from stereo_ro import InputError, relative_orientation
from stereo_ro import geometry, horn, solver
from stereo_ro.geometry import direction_angle, rotation_angle
from stereo_ro import quaternion as quat
from stereo_ro.scene import SCENE_KINDS, make_scene, pinhole_rays
from stereo_ro.solver import STEP_IN_SIGMAS, family_members, sampson_residuals

NOISE_FREE_TOL = 1e-8  # rad


def _solve(s, sigma=None, **kw):
    """Solve a scene with its exact ray Jacobians (and the given pixel sigma)."""
    args = dict(rays_left=s.rays_left, rays_right=s.rays_right,
                ray_jacobian_left=s.ray_jacobian_left, ray_jacobian_right=s.ray_jacobian_right)
    if sigma is not None:
        args.update(sigma_left=sigma, sigma_right=sigma)
    args.update(kw)
    return relative_orientation(**args)


def _errors(ro, s):
    return (geometry.rotation_angle(ro.R, s.R_right_from_left),
            geometry.direction_angle(ro.t, s.t_right_from_left))


# ---------------------------------------------------------------------------
# Recovery


@pytest.mark.parametrize("kind", SCENE_KINDS)
def test_noise_free_recovery_every_scene_kind(kind):
    s = make_scene(kind, n=100, sigma_px=0.0, rng=11)
    ro = _solve(s, rng=0)
    rot, base = _errors(ro, s)
    assert rot < NOISE_FREE_TOL, rot
    assert base < NOISE_FREE_TOL, base
    assert_allclose(np.linalg.norm(ro.t), 1.0, atol=1e-14)
    assert_allclose(ro.R @ ro.R.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(ro.R) > 0
    assert ro.rms_px < 1e-6  # noise-free pixels: Sampson distances at float level (px)
    assert np.all(ro.depths > 0)


@pytest.mark.parametrize("start_d", ["best_fit", "random"])
@pytest.mark.parametrize("strategy", ["random", "group", "hemisphere"])
def test_noise_free_recovery_every_start_option(strategy, start_d):
    s = make_scene("general", n=100, sigma_px=0.0, rng=12)
    ro = _solve(s, start_strategy=strategy, start_d=start_d, rng=1)
    rot, base = _errors(ro, s)
    assert rot < NOISE_FREE_TOL and base < NOISE_FREE_TOL, (rot, base)
    assert ro.info["start_strategy"] == strategy
    if strategy == "group":
        assert ro.info["starts"] >= 60  # the icosahedral group is the first batch


@pytest.mark.parametrize("weighting", ["exact", "paper", "none"])
def test_noise_free_recovery_every_weighting(weighting):
    s = make_scene("sideways", n=80, sigma_px=0.0, rng=13)
    ro = _solve(s, weighting=weighting, rng=2)
    rot, base = _errors(ro, s)
    assert rot < NOISE_FREE_TOL and base < NOISE_FREE_TOL, (rot, base)
    assert ro.info["weighting"] == weighting


def test_seeded_solver_is_reproducible():
    s = make_scene("general", n=60, sigma_px=1.0, rng=14)
    a = _solve(s, sigma=1.0, rng=5)
    b = _solve(s, sigma=1.0, rng=5)
    assert_allclose(a.R, b.R, atol=0)
    assert_allclose(a.t, b.t, atol=0)
    assert a.info["starts"] == b.info["starts"]


@pytest.mark.parametrize("kind,seed", [("general", 21), ("sideways", 22), ("narrow_field", 23),
                                       ("unequal_cameras", 24), ("forward", 25)])
def test_recovery_under_noise(kind, seed):
    n, sigma = 200, 0.7
    s = make_scene(kind, n=n, sigma_px=sigma, rng=seed)
    ro = _solve(s, sigma=sigma, rng=0)
    rot, base = _errors(ro, s)
    # The answer is the physical member of its family: (nearly) every point in front of
    # both cameras (the scene's points all are; 0.7 px noise can flip only far, low-parallax ones).
    assert np.sum(np.all(ro.depths > 0, axis=1)) >= 0.9 * n
    # sigma_deg is the RMS angle error (sqrt of the trace): 5 of them is far in the tail.
    assert np.rad2deg(rot) < 5 * ro.rotation_sigma_deg, (np.rad2deg(rot), ro.rotation_sigma_deg)
    assert np.rad2deg(base) < 5 * ro.baseline_sigma_deg, (np.rad2deg(base), ro.baseline_sigma_deg)
    # The Sampson distances with 1 px covariances estimate the injected noise: their mean
    # square is sigma^2 (N - 5) / N, and the RMS of N residuals has relative std ~1/sqrt(2N).
    tol = 3.5 / np.sqrt(2 * n)  # ~17.5 % for N = 200
    expected = sigma * np.sqrt((n - 5) / n)
    assert abs(ro.rms_px / expected - 1) < tol, ro.rms_px
    # with the right sigma, the residual-based noise scale is 1
    assert abs(ro.noise_scale - 1) < tol, ro.noise_scale
    assert_allclose(ro.cost, np.sum(ro.residuals**2), rtol=1e-12)
    assert_allclose(ro.noise_scale, np.sqrt(ro.cost / (n - 5)), rtol=1e-12)


def test_pixel_scale_input_close_to_jacobian_input():
    # A pixels-per-radian scale is the isotropic approximation of the Jacobian (exact on
    # the optical axis); in a field of +-40 degrees the two estimates differ by a fraction
    # of their standard deviation.
    s = make_scene("general", n=200, sigma_px=1.0, rng=26)
    ro_j = _solve(s, sigma=1.0, rng=0)
    ro_s = relative_orientation(s.rays_left, s.rays_right, sigma_left=1.0, sigma_right=1.0,
                                pixel_scale_left=s.focal_left, pixel_scale_right=s.focal_right, rng=0)
    assert np.rad2deg(geometry.rotation_angle(ro_j.R, ro_s.R)) < ro_j.rotation_sigma_deg
    assert np.rad2deg(geometry.direction_angle(ro_j.t, ro_s.t)) < ro_j.baseline_sigma_deg
    assert ro_s.rms_px is not None
    # no pixel information at all: no pixel RMS
    ro_u = relative_orientation(s.rays_left, s.rays_right, rng=0)
    assert ro_u.rms_px is None


# ---------------------------------------------------------------------------
# The normalised residuals and their Jacobian


def _fd_jacobian(l, r, R, b, cov_l, cov_r, basis, h=1e-6):
    def res(x):
        Rx = geometry.exp_so3(x[:3]) @ R
        bx = b + basis @ x[3:]
        bx = bx / np.linalg.norm(bx)
        return sampson_residuals(l, r, Rx, bx, cov_l, cov_r)[0]

    cols = []
    for k in range(5):
        dx = np.zeros(5)
        dx[k] = h
        cols.append((res(dx) - res(-dx)) / (2 * h))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("cov_kind", ["jacobian", "isotropic"])
def test_sampson_jacobian_matches_finite_differences(cov_kind):
    s = make_scene("general", n=50, sigma_px=1.0, rng=31)
    l, r = s.rays_left, s.rays_right
    sigma = 0.8
    if cov_kind == "jacobian":
        Jl, Jr = s.ray_jacobian_left, s.ray_jacobian_right
        cov_l = sigma**2 * Jl @ np.swapaxes(Jl, 1, 2)
        cov_r = sigma**2 * Jr @ np.swapaxes(Jr, 1, 2)
    else:
        cov_l = (sigma / s.focal_left) ** 2 * (np.eye(3) - l[:, :, None] * l[:, None, :])
        cov_r = (sigma / s.focal_right) ** 2 * (np.eye(3) - r[:, :, None] * r[:, None, :])
    # away from the truth, so that residuals and their derivatives are all sizeable
    rng = np.random.default_rng(32)
    R = geometry.exp_so3(0.01 * rng.standard_normal(3)) @ s.R_right_from_left
    b = -s.t_right_from_left + 0.02 * rng.standard_normal(3)
    b /= np.linalg.norm(b)
    basis = geometry.tangent_basis(b)
    res, e, V, J = sampson_residuals(l, r, R, b, cov_l, cov_r, jacobian=True)
    assert J.shape == (50, 5)
    assert_allclose(res, e / np.sqrt(V), rtol=1e-14)
    J_fd = _fd_jacobian(l, r, R, b, cov_l, cov_r, basis)
    # central differences, h = 1e-6: truncation ~h^2 * third derivative and rounding
    # ~eps |res| / h, both ~1e-8 of the Jacobian's scale
    assert_allclose(J, J_fd, atol=1e-6 * np.abs(J_fd).max())
    # an explicit basis is honoured
    other = basis @ np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    J2 = sampson_residuals(l, r, R, b, cov_l, cov_r, jacobian=True, basis=other)[3]
    assert_allclose(J2, _fd_jacobian(l, r, R, b, cov_l, cov_r, other), atol=1e-6 * np.abs(J_fd).max())
    assert_allclose(J2[:, :3], J[:, :3], atol=0)


def test_sampson_residuals_are_pixel_distances():
    # With 1 px covariances, e / sqrt(V) is to first order the smallest pixel displacement
    # that makes the pair coplanar: moving the right pixel along the gradient by that much
    # (in the metric of the pixel Jacobian) zeroes e.
    s = make_scene("general", n=30, sigma_px=2.0, rng=33)
    l, r = s.rays_left, s.rays_right
    R, b = s.R_right_from_left, -s.t_right_from_left
    Jl, Jr = s.ray_jacobian_left, s.ray_jacobian_right
    cov_l = Jl @ np.swapaxes(Jl, 1, 2)
    cov_r = Jr @ np.swapaxes(Jr, 1, 2)
    res, e, V = sampson_residuals(l, r, R, b, cov_l, cov_r)
    # gradient of e with respect to both pixels (4 numbers per pair)
    lp = l @ R.T
    g_left = np.einsum("ni,nij->nj", np.cross(r, b) @ R, Jl)  # d e / d pixel_left
    g_right = np.einsum("ni,nij->nj", np.cross(b, lp), Jr)
    g = np.c_[g_left, g_right]
    assert_allclose(V, np.sum(g * g, axis=1), rtol=1e-12)
    # the minimal displacement -e g / |g|^2 has length |e| / |g| = |res|
    step = -(e / np.sum(g * g, axis=1))[:, None] * g
    assert_allclose(np.linalg.norm(step, axis=1), np.abs(res), rtol=1e-12)
    rl2, _ = pinhole_rays(s.K_left, s.pixels_left + step[:, :2])
    rr2, _ = pinhole_rays(s.K_right, s.pixels_right + step[:, 2:])
    e2 = sampson_residuals(rl2, rr2, R, b, cov_l, cov_r)[1]
    # first order: what is left is second order in the ~2 px displacement (~(2/800)^2 relative)
    assert np.max(np.abs(e2)) < 1e-2 * np.max(np.abs(e))


# ---------------------------------------------------------------------------
# Conventions


def test_convention_pose_matches_cv2_recoverPose():
    s = make_scene("general", n=100, sigma_px=0.0, rng=41)
    ro = _solve(s, rng=0)
    cv2.setRNGSeed(0)
    pl = np.ascontiguousarray(s.pixels_left, dtype=np.float64)
    pr = np.ascontiguousarray(s.pixels_right, dtype=np.float64)
    E, mask = cv2.findEssentialMat(pl, pr, s.K_left, method=cv2.RANSAC, prob=0.999999, threshold=1e-3)
    assert E.shape == (3, 3)
    out = cv2.recoverPose(E, pl, pr, s.K_left, distanceThresh=1e9)
    assert len(out) == 5  # retval, R, t, mask, triangulatedPoints
    n_good, R_cv, t_cv = out[0], out[1], out[2].ravel()
    assert n_good == len(pl)
    # OpenCV's pose maps the first camera's coordinates into the second's: X2 = R X1 + t.
    # On exact pixels its 5-point solution is exact to ~1e-10, so 1e-6 has a wide margin.
    assert_allclose(ro.R, R_cv, atol=1e-6)
    assert_allclose(ro.t, t_cv / np.linalg.norm(t_cv), atol=1e-6)
    assert_allclose(ro.R, s.R_right_from_left, atol=1e-8)
    assert_allclose(ro.t, s.t_right_from_left, atol=1e-8)
    # and E = [t]x R in OpenCV's sense: x_right^T E x_left = 0 for the solver's pose
    E_ro = geometry.essential_matrix(ro.R, ro.t)
    assert np.max(np.abs(np.einsum("ni,ij,nj->n", s.rays_right, E_ro, s.rays_left))) < 1e-12


def test_convention_baseline_is_minus_t():
    s = make_scene("general", n=100, sigma_px=0.5, rng=42)
    ro = _solve(s, sigma=0.5, rng=0)
    assert_allclose(ro.baseline, -ro.t, atol=0)
    # b is the vector part of d q* (eq. 10), a pure quaternion
    b_quat = quat.multiply(ro.d, quat.conjugate(ro.q))
    assert abs(b_quat[0]) < 1e-14
    assert_allclose(b_quat[1:], ro.baseline, atol=1e-14)
    assert_allclose(np.linalg.norm(ro.baseline), 1.0, atol=1e-14)
    # Geometry: in right coordinates the right centre is 0 and the left centre is R 0 + t = t,
    # so the vector from the left centre to the right centre is -t.
    R, t = s.R_right_from_left, s.t_right_from_left
    left_centre_in_right = R @ np.zeros(3) + t
    right_centre_in_left = -R.T @ t  # X_left of the point whose X_right is 0
    assert_allclose(R @ right_centre_in_left + t, 0.0, atol=1e-15)
    b_true = np.zeros(3) - left_centre_in_right
    assert_allclose(b_true, R @ (right_centre_in_left - np.zeros(3)), atol=1e-15)
    assert np.rad2deg(geometry.direction_angle(ro.baseline, b_true)) < 5 * ro.baseline_sigma_deg
    assert np.rad2deg(geometry.direction_angle(ro.baseline, t)) > 90  # not +t


def test_convention_pose_from_horn_round_trip():
    rng = np.random.default_rng(43)
    for _ in range(20):
        R = Rotation.random(random_state=rng).as_matrix()
        t = rng.standard_normal(3) * rng.uniform(0.1, 10)
        q, d = geometry.horn_from_pose(R, t)
        assert q[0] >= 0
        assert abs(q @ d) < 1e-15
        assert_allclose(np.linalg.norm(d), 1.0, atol=1e-15)
        R2, t2 = geometry.pose_from_horn(q, d)
        assert_allclose(R2, R, atol=1e-14)
        assert_allclose(t2, t / np.linalg.norm(t), atol=1e-14)  # Horn's baseline is a unit vector
    # (q, d) -> (R, t) -> (q, d): back up to a common sign (horn_from_pose returns w >= 0)
    for _ in range(20):
        q = quat.normalize(rng.standard_normal(4))
        d = rng.standard_normal(4)
        d = quat.normalize(d - (d @ q) * q)
        q2, d2 = geometry.horn_from_pose(*geometry.pose_from_horn(q, d))
        sign = np.sign(q2 @ q)
        assert_allclose(q2, sign * q, atol=1e-14)
        assert_allclose(d2, sign * d, atol=1e-14)
    # batched
    qs = quat.normalize(rng.standard_normal((5, 4)))
    ds = horn.random_d(qs, rng)
    Rs, ts = geometry.pose_from_horn(qs, ds)
    assert Rs.shape == (5, 3, 3) and ts.shape == (5, 3)
    # the pose of the truth makes the true rays coplanar; X_right = R X_left + t on the scene points
    s = make_scene("general", n=50, sigma_px=0.0, rng=44)
    q, d = geometry.horn_from_pose(s.R_right_from_left, s.t_right_from_left)
    assert np.max(np.abs(horn.coplanarity_errors(q, d, s.rays_left, s.rays_right))) < 1e-13
    R, t = geometry.pose_from_horn(q, d)
    Xr = s.points_left @ R.T + t
    assert np.max(np.linalg.norm(np.cross(Xr / np.linalg.norm(Xr, axis=1, keepdims=True), s.rays_right),
                                 axis=1)) < 1e-12


def test_depths_positive_and_points_reproject():
    s = make_scene("general", n=100, sigma_px=0.0, rng=45)
    ro = _solve(s, rng=0)
    assert ro.depths.shape == (100, 2) and ro.points.shape == (100, 3)
    assert np.all(ro.depths > 0)
    # |t| = 1 in the scene too, so the triangulated points are the scene's points
    assert_allclose(ro.points, s.points_left, rtol=1e-7, atol=1e-7)
    Xr = ro.points @ ro.R.T + ro.t
    dir_r = Xr / np.linalg.norm(Xr, axis=1, keepdims=True)
    dir_l = ro.points / np.linalg.norm(ro.points, axis=1, keepdims=True)
    assert np.max(np.linalg.norm(np.cross(dir_r, s.rays_right), axis=1)) < 1e-9
    assert np.max(np.linalg.norm(np.cross(dir_l, s.rays_left), axis=1)) < 1e-9
    assert np.all(np.sum(dir_r * s.rays_right, axis=1) > 0)  # in front, not behind
    # depths are distances along the unit rays
    assert_allclose(ro.depths[:, 0], np.linalg.norm(ro.points, axis=1), rtol=1e-9)
    assert_allclose(ro.depths[:, 1], np.linalg.norm(Xr, axis=1), rtol=1e-9)


def test_triangulate_midpoint_exact_rays():
    # Right centre at x = +1 in left coordinates (t = -R c = (-1, 0, 0)), a point at (0, 0, 5).
    R, t = np.eye(3), np.array([-1.0, 0.0, 0.0])
    X = np.array([[0.0, 0.0, 5.0], [1.0, 2.0, 6.0]])
    Xr = X @ R.T + t
    l = X / np.linalg.norm(X, axis=1, keepdims=True)
    r = Xr / np.linalg.norm(Xr, axis=1, keepdims=True)
    points, zl, zr = geometry.triangulate_midpoint(l, r, R, t)
    assert_allclose(zl, np.linalg.norm(X, axis=1), rtol=1e-14)
    assert_allclose(zr, np.linalg.norm(Xr, axis=1), rtol=1e-14)
    # the rays meet at X, so the midpoint of their closest approach is X itself
    assert_allclose(points, X, atol=1e-14)
    # a general pose
    s = make_scene("general", n=30, sigma_px=0.0, rng=46)
    points, zl, zr = geometry.triangulate_midpoint(s.rays_left, s.rays_right, s.R_right_from_left, s.t_right_from_left)
    assert_allclose(points, s.points_left, atol=1e-9)


def test_triangulate_midpoint_is_midpoint_of_closest_approach():
    s = make_scene("general", n=30, sigma_px=2.0, rng=47)
    l, r = s.rays_left, s.rays_right
    R, t = s.R_right_from_left, s.t_right_from_left
    points, zl, zr = geometry.triangulate_midpoint(l, r, R, t)
    # the closest points on the two rays, in left coordinates
    on_left = zl[:, None] * l
    on_right = (zr[:, None] * r - t) @ R  # R^T (lambda_r r - t)
    gap = on_right - on_left
    # the common perpendicular: orthogonal to both rays
    assert np.max(np.abs(np.sum(gap * l, axis=1))) < 1e-9
    assert np.max(np.abs(np.sum(gap * (r @ R), axis=1))) < 1e-9
    assert_allclose(points, 0.5 * (on_left + on_right), atol=1e-9)


def test_weighted_error_invariant_under_twisted_pair():
    # The twisted pair R' = H R, H = 2 b b^T - I (a half turn about b) leaves e unchanged
    # (§1B) and, because H (r x b) = -(r x b) and b x (H l') = -(b x l'), V too: the weighted
    # error cannot tell the twisted pair from the physical solution; only cheirality can.
    s = make_scene("narrow_field", n=50, sigma_px=1.0, rng=48)
    l, r = s.rays_left, s.rays_right
    Jl, Jr = s.ray_jacobian_left, s.ray_jacobian_right
    cov_l = Jl @ np.swapaxes(Jl, 1, 2)
    cov_r = 2.0 * Jr @ np.swapaxes(Jr, 1, 2)
    R, b = s.R_right_from_left, -s.t_right_from_left
    H = 2 * np.outer(b, b) - np.eye(3)
    # Horn's twisted pair (d, q): rotation H R, baseline vector part of q d* = -b
    q, d = geometry.horn_from_pose(R, -b)
    R2, t2 = geometry.pose_from_horn(d, q)
    assert_allclose(R2, H @ R, atol=1e-14)
    assert_allclose(t2, b, atol=1e-14)
    res, e, V = sampson_residuals(l, r, R, b, cov_l, cov_r)
    res2, e2, V2 = sampson_residuals(l, r, R2, -t2, cov_l, cov_r)
    assert_allclose(e2, e, rtol=1e-10, atol=1e-16)
    assert_allclose(V2, V, rtol=1e-10)
    assert_allclose(res2, res, rtol=1e-9)
    # ... while the twisted pair puts the points behind one of the cameras
    assert geometry.cheirality_counts(l, r, np.stack([R, R2]), np.stack([-b, t2])).tolist() == [50, 0]


# ---------------------------------------------------------------------------
# Interchanging left and right (end of §1B)


def test_interchange_error_function_identity():
    rng = np.random.default_rng(51)
    l, r = rng.standard_normal((2, 30, 3))
    q = quat.normalize(rng.standard_normal(4))
    d = horn.random_d(q[None], rng)[0]
    e = horn.coplanarity_errors(q, d, l, r)
    e_swapped = horn.coplanarity_errors(quat.conjugate(q), quat.conjugate(d), r, l)
    assert_allclose(e_swapped, e, atol=1e-13)
    # (q*, d*) is the inverse pose: R' = R^T, t' = -R^T t
    R, t = geometry.pose_from_horn(q, d)
    R2, t2 = geometry.pose_from_horn(quat.conjugate(q), quat.conjugate(d))
    assert_allclose(R2, R.T, atol=1e-14)
    assert_allclose(t2, -R.T @ t, atol=1e-14)


def test_interchange_sampson_residual_identity():
    s = make_scene("unequal_cameras", n=40, sigma_px=1.0, rng=52)
    l, r = s.rays_left, s.rays_right
    Jl, Jr = s.ray_jacobian_left, s.ray_jacobian_right
    cov_l = 0.5**2 * Jl @ np.swapaxes(Jl, 1, 2)
    cov_r = 1.5**2 * Jr @ np.swapaxes(Jr, 1, 2)
    R, b = s.R_right_from_left, -s.t_right_from_left
    res = sampson_residuals(l, r, R, b, cov_l, cov_r)[0]
    # swapped: R' = R^T, b' = -t' = R^T t = -R^T b
    res_sw = sampson_residuals(r, l, R.T, -R.T @ b, cov_r, cov_l)[0]
    assert_allclose(res_sw, res, rtol=1e-10, atol=1e-12)


def test_interchange_of_left_and_right_rays():
    s = make_scene("unequal_cameras", n=150, sigma_px=1.0, rng=53)
    sig_l, sig_r = 0.7, 1.3
    ro = relative_orientation(s.rays_left, s.rays_right, sigma_left=sig_l, sigma_right=sig_r,
                              ray_jacobian_left=s.ray_jacobian_left, ray_jacobian_right=s.ray_jacobian_right, rng=0)
    sw = relative_orientation(s.rays_right, s.rays_left, sigma_left=sig_r, sigma_right=sig_l,
                              ray_jacobian_left=s.ray_jacobian_right, ray_jacobian_right=s.ray_jacobian_left, rng=0)
    # Both minimise the same function (in swapped coordinates) to the refinement's tolerance,
    # which is far below the noise: 1e-3 of a standard deviation.
    rot_tol = 1e-3 * np.deg2rad(ro.rotation_sigma_deg)
    base_tol = 1e-3 * np.deg2rad(ro.baseline_sigma_deg)
    assert geometry.rotation_angle(sw.R, ro.R.T) < rot_tol
    t_expected = -ro.R.T @ ro.t
    assert geometry.direction_angle(sw.t, t_expected / np.linalg.norm(t_expected)) < base_tol
    # (q', d') = (q*, d*) up to a common sign
    sign = np.sign(sw.q @ quat.conjugate(ro.q))
    assert_allclose(sw.q, sign * quat.conjugate(ro.q), atol=rot_tol)
    assert_allclose(sw.d, sign * quat.conjugate(ro.d), atol=rot_tol + base_tol)
    # the same minimum of the same weighted error
    assert_allclose(sw.cost, ro.cost, rtol=1e-8)
    # The covariances correspond too. With R_true = exp([w]x) R and b_true = b + B beta, the
    # swapped parameters are w' = -R^T w and b'_true = -R_true^T b_true = b' - R^T (B beta + b x w),
    # so beta' = -B'^T R^T ([b]x w + B beta).
    R, b, B, B2 = ro.R, ro.baseline, ro.covariance_basis, sw.covariance_basis
    T = np.zeros((5, 5))
    T[:3, :3] = -R.T
    T[3:, :3] = -B2.T @ R.T @ geometry.skew(b)
    T[3:, 3:] = -B2.T @ R.T @ B
    expected = T @ ro.covariance @ T.T
    # Each solve stops once its next step is below STEP_IN_SIGMAS standard deviations, so the
    # two poses where the covariances are evaluated differ by up to 2 * STEP_IN_SIGMAS sigma
    # (sigma ~ 1e-3 rad here). The covariance changes with the pose on the scale of the field
    # of view (~1 rad): relative differences up to ~2 * STEP_IN_SIGMAS * 1e-3 = 2e-5; allow 5x.
    cov_rtol = 5 * 2 * STEP_IN_SIGMAS * 1e-3
    assert_allclose(sw.covariance, expected, atol=cov_rtol * np.abs(expected).max())
    assert_allclose(sw.rotation_sigma_deg, ro.rotation_sigma_deg, rtol=cov_rtol)
    base_sigma = np.rad2deg(np.sqrt(np.trace(expected[3:, 3:])))
    assert_allclose(sw.baseline_sigma_deg, base_sigma, rtol=1e-5)


# ---------------------------------------------------------------------------
# The minima and cheirality


def _front_counts(l, r, q, d):
    qs, ds = family_members(q, d)
    counts = []
    for qk, dk in zip(qs, ds):
        R, t = geometry.pose_from_horn(qk, dk)
        _, zl, zr = geometry.triangulate_midpoint(l, r, R, t)
        counts.append(int(np.sum((zl > 0) & (zr > 0))))
    return np.array(counts)


def test_family_cheirality_equals_four_triangulations():
    # _family_cheirality counts the four members from three numbers per ray (reversing t
    # flips both depths); it must agree with geometry.cheirality_counts on the members'
    # poses from quaternions, including far points without parallax.
    from stereo_ro.solver import _cheirality_counts, _family_cheirality

    rng = np.random.default_rng(65)
    for kind in SCENE_KINDS:
        s = make_scene(kind, n=150, sigma_px=1.0, rng=66)
        l, r = s.rays_left, s.rays_right
        R_true = s.R_right_from_left
        l = np.r_[l, l[:5]]
        r = np.r_[r, l[:5] @ R_true.T]  # points at infinity for the true rotation
        q, d = geometry.horn_from_pose(R_true, s.t_right_from_left)
        poses = [(q, d)] + [(qr, horn.random_d(qr[None], rng)[0]) for qr in horn.random_quaternions(3, rng)]
        for qk, dk in poses:
            counts, Rs, ts = _family_cheirality(l.T.copy(), r.T.copy(), *geometry.pose_from_horn(qk, dk))
            assert_allclose(counts, _cheirality_counts(l, r, *family_members(qk, dk)), atol=0)
            R4, t4 = geometry.pose_from_horn(*family_members(qk, dk))
            assert_allclose(Rs, R4, atol=1e-14)
            assert_allclose(ts, t4, atol=1e-14)


def test_group_families_by_lines_up_to_order_and_sign():
    from stereo_ro.solver import _group_families

    rng = np.random.default_rng(68)
    q3 = horn.random_quaternions(3, rng)
    d3 = horn.random_d(q3, rng)
    fam = np.array([0, 1, 0, 2, 1, 0, 2, 2])
    twisted = np.array([False, False, True, False, True, False, False, True])
    sign = rng.choice([-1.0, 1.0], (len(fam), 2))
    q = np.where(twisted[:, None], d3[fam], q3[fam]) * sign[:, :1]
    d = np.where(twisted[:, None], q3[fam], d3[fam]) * sign[:, 1:]
    member_same = np.array([True, True, True, False, True, True, True, True])
    labels, reps, seen = _group_families(q, d, member_same)
    assert labels.tolist() == [0, 1, 0, 2, 1, 0, 2, 2]  # numbered in order of first appearance
    for k, j in enumerate([0, 1, 3]):
        assert np.array_equal(reps[k][0], q[j]) and np.array_equal(reps[k][1], d[j])
    # which of (q, d) and (d, q) was reached: as itself when not twisted relative to the
    # representative, unless the solution stands for its twisted pair (member_same False)
    assert seen == [{True, False}, {True, False}, {False, True}]


def test_median_equals_numpy_median():
    from stereo_ro.solver import _median

    rng = np.random.default_rng(69)
    for n in [1, 2, 3, 4, 199, 200, 1000]:
        x = np.round(rng.standard_normal(n), 1)  # ties too
        assert _median(x) == np.median(x)
        x[n // 2] = np.nan
        assert np.isnan(_median(x))


def test_solver_pose_conversions_equal_geometry():
    from stereo_ro.solver import _horn_from_pose, _pose_from_horn

    rng = np.random.default_rng(70)
    qs = list(horn.random_quaternions(300, rng))
    # half turns and the axes: Shepperd's method has to switch branches
    qs += [np.array(v, float) for v in ([1e-9, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 1, 1, 0],
                                        [1, 0, 0, 0], [0, 0, 0.6, 0.8], [0.5, 0.5, 0.5, 0.5])]
    for q in qs:
        q = quat.normalize(q)
        d = horn.random_d(q[None], rng)[0]
        R, t = _pose_from_horn(q, d)
        R0, t0 = geometry.pose_from_horn(q, d)
        assert np.array_equal(R, R0) and np.array_equal(t, t0)  # the same operations
        t = 3.0 * t  # any length
        qh, dh = _horn_from_pose(R, t)
        qh0, dh0 = geometry.horn_from_pose(R, t)
        assert_allclose(qh, qh0, atol=1e-14)
        assert_allclose(dh, dh0, atol=1e-14)


@pytest.mark.parametrize("kind", ["near_planar", "general"])
def test_solver_homography_equals_geometry_homography_from_rays(kind):
    from stereo_ro.solver import _homography_rows, _robust_homography_rows

    s = make_scene(kind, n=300, sigma_px=1.0, rng=71)
    l, r = s.rays_left, s.rays_right
    lT, rT = np.ascontiguousarray(l.T), np.ascontiguousarray(r.T)
    weights = np.random.default_rng(72).uniform(0.1, 1.0, 300)
    # The same normal matrix summed in another order: equal to rounding (|H| ~ 1, sines <= 1).
    for w in (None, weights):
        H0, res0 = geometry.homography_from_rays(l, r, weights=w)
        H, res = _homography_rows(lT, rT, weights=w)
        assert_allclose(H, H0, atol=1e-12)
        assert_allclose(res, res0, atol=1e-12)
    H0, res0 = geometry.robust_homography_from_rays(l, r, iterations=3)
    H, res = _robust_homography_rows(lT, rT, iterations=3)
    assert_allclose(H, H0, atol=1e-12)
    assert_allclose(res, res0, atol=1e-12)


def test_sampson_isotropic_equals_the_general_form():
    from stereo_ro.solver import _RayData, _sampson

    s = make_scene("unequal_cameras", n=200, sigma_px=1.0, rng=73)
    lT, rT = np.ascontiguousarray(s.rays_left.T), np.ascontiguousarray(s.rays_right.T)
    rng = np.random.default_rng(74)
    inv_l = rng.uniform(0.5, 2.0, 200) / s.focal_left**2  # per-ray scales, as the robust passes weight them
    inv_r = rng.uniform(0.5, 2.0, 200) / s.focal_right**2
    eye = np.eye(3)[:, :, None]
    general = _RayData(lT, rT, (eye - lT[:, None] * lT[None]) * inv_l, (eye - rT[:, None] * rT[None]) * inv_r)
    isotropic = _RayData(lT, rT, None, None, inv_l, inv_r)
    R = geometry.exp_so3(0.02 * rng.standard_normal(3)) @ s.R_right_from_left
    b = -s.t_right_from_left + 0.05 * rng.standard_normal(3)
    b /= np.linalg.norm(b)
    expected = _sampson(general, R, b, jacobian=True)
    got = _sampson(isotropic, R, b, jacobian=True)
    for a, e in zip(got, expected):  # res, e, V, J: the same quantities by other products
        assert_allclose(a, e, rtol=1e-12, atol=1e-12 * np.abs(e).max())


def test_solver_triangulation_equals_geometry_triangulate_midpoint():
    from stereo_ro.solver import _triangulate

    s = make_scene("general", n=200, sigma_px=1.0, rng=67)
    l, r = s.rays_left, s.rays_right
    R, t = s.R_right_from_left, s.t_right_from_left
    l = np.r_[l, l[:4], l[4:6]]
    r = np.r_[r, l[:4] @ R.T, -(l[4:6] @ R.T)]  # parallel rays: far points in front, and behind
    expected = geometry.triangulate_midpoint(l, r, R, t)
    got = _triangulate(np.ascontiguousarray(l.T), np.ascontiguousarray(r.T), R, t)
    for a, b in zip(got, expected):
        assert a.shape == b.shape
        assert np.array_equal(np.isfinite(a), np.isfinite(b))
        assert np.array_equal(np.sign(a), np.sign(b), equal_nan=True)
        fin = np.isfinite(b)
        assert_allclose(a[fin], b[fin], rtol=1e-12, atol=1e-12 * np.abs(b[fin]).max())


@pytest.mark.parametrize("kind,n,sigma,seed", [("near_planar", 100, 0.0, 61), ("narrow_field", 100, 0.5, 62),
                                               ("general", 100, 1.0, 63), ("narrow_field", 200, 0.7, 23)])
def test_minima_cheirality(kind, n, sigma, seed):
    s = make_scene(kind, n=n, sigma_px=sigma, rng=seed)
    ro = _solve(s, sigma=sigma or None, rng=0)
    assert len(ro.minima) >= 1
    assert len(ro.minima) == ro.info["families"]
    costs = [m.cost_unit for m in ro.minima]
    assert costs == sorted(costs)  # lowest unit-weight error first
    for m in ro.minima:
        assert np.asarray(m.cheirality).shape == (4,)
        assert np.issubdtype(np.asarray(m.cheirality).dtype, np.integer)
        assert np.all((0 <= m.cheirality) & (m.cheirality <= n))
        assert m.starts >= 1
        # the member chosen, (m.q, m.d), has the most points in front among its family's four
        counts = _front_counts(s.rays_left, s.rays_right, m.q, m.d)
        assert counts[0] == counts.max(), (counts, m.cheirality)
        assert_allclose(geometry.pose_from_horn(m.q, m.d)[0], m.R, atol=1e-12)
        assert_allclose(geometry.pose_from_horn(m.q, m.d)[1], m.t, atol=1e-12)
    # the answer is one of the minima, and at the truth it has all points in front
    assert any(geometry.rotation_angle(m.R, ro.R) < 1e-12 and geometry.direction_angle(m.t, ro.t) < 1e-12
               for m in ro.minima)
    assert np.sum(np.all(ro.depths > 0, axis=1)) >= n - 2  # noise may push a far point behind


def test_minima_cheirality_of_the_true_family_noise_free():
    # Of the four members of the true family, exactly one has the points in front of both
    # cameras: reversing the baseline puts them behind both, the twisted pair behind one.
    s = make_scene("general", n=80, sigma_px=0.0, rng=64)
    ro = _solve(s, rng=0)
    true_min = [m for m in ro.minima if geometry.rotation_angle(m.R, s.R_right_from_left) < 1e-8]
    assert len(true_min) == 1
    assert sorted(true_min[0].cheirality.tolist()) == [0, 0, 0, 80]


# ---------------------------------------------------------------------------
# The covariance against a Monte-Carlo estimate


def test_covariance_matches_monte_carlo():
    n, sigma, trials = 100, 1.0, 300
    s = make_scene("general", n=n, sigma_px=0.0, rng=71)  # fixed points and pose
    R_true, b_true = s.R_right_from_left, -s.t_right_from_left
    rng = np.random.default_rng(72)
    rot_err, base_err, pred_rot, pred_base, maha = [], [], [], [], []
    for k in range(trials):
        pl = s.pixels_left_true + sigma * rng.standard_normal((n, 2))
        pr = s.pixels_right_true + sigma * rng.standard_normal((n, 2))
        rl, jl = pinhole_rays(s.K_left, pl)
        rr, jr = pinhole_rays(s.K_right, pr)
        ro = relative_orientation(rl, rr, sigma_left=sigma, sigma_right=sigma,
                                  ray_jacobian_left=jl, ray_jacobian_right=jr, rng=k)
        # the covariance's parameters: R_true = exp([omega]x) R, b_true = normalize(b + B beta)
        omega = Rotation.from_matrix(R_true @ ro.R.T).as_rotvec()
        B = ro.covariance_basis
        assert_allclose(B.T @ B, np.eye(2), atol=1e-14)
        assert_allclose(B.T @ ro.baseline, 0.0, atol=1e-14)
        beta = B.T @ b_true / (ro.baseline @ b_true)
        rot_err.append(omega)
        base_err.append(beta)
        pred_rot.append(np.deg2rad(ro.rotation_sigma_deg))
        pred_base.append(np.deg2rad(ro.baseline_sigma_deg))
        x = np.r_[omega, beta]
        maha.append(x @ np.linalg.solve(ro.covariance, x))
    rot_err, base_err = np.array(rot_err), np.array(base_err)
    # errors about the truth (RMS, not about the sample mean): what the sigmas claim to be
    emp_rot = np.sqrt(np.trace(rot_err.T @ rot_err / trials))
    emp_base = np.sqrt(np.trace(base_err.T @ base_err / trials))
    # With 300 trials the empirical sqrt(trace) has a relative std of at most
    # 1/sqrt(2 * 300) ~ 4 % (one effective degree of freedom), so 20 % is ~5 std.
    assert abs(emp_rot / np.mean(pred_rot) - 1) < 0.2, (emp_rot, np.mean(pred_rot))
    assert abs(emp_base / np.mean(pred_base) - 1) < 0.2, (emp_base, np.mean(pred_base))
    # The full 5x5 covariance: the squared Mahalanobis distance has mean 5 (chi-square, 5 dof;
    # the std of the mean over 300 trials is sqrt(10 / 300) ~ 0.18).
    assert abs(np.mean(maha) / 5 - 1) < 0.2, np.mean(maha)
    # the predicted sigmas are stable from trial to trial (same geometry, same noise level)
    assert np.std(pred_rot) / np.mean(pred_rot) < 0.2


# ---------------------------------------------------------------------------
# Input errors


@pytest.fixture(scope="module")
def good():
    s = make_scene("general", n=20, sigma_px=0.5, rng=81)
    return s.rays_left, s.rays_right, s.ray_jacobian_left


def test_input_error_is_value_error():
    assert issubclass(InputError, ValueError)
    assert stereo_ro.InputError is InputError


def test_input_fewer_than_five_rays(good):
    l, r, _ = good
    with pytest.raises(InputError, match=r"at least 5 ray pairs, got 4"):
        relative_orientation(l[:4], r[:4])


def test_input_mismatched_lengths(good):
    l, r, _ = good
    with pytest.raises(InputError, match=r"rays_left and rays_right differ in length \(20 != 19\)"):
        relative_orientation(l, r[:19])


@pytest.mark.parametrize("which", ["left", "right"])
def test_input_wrong_shape(good, which):
    l, r, _ = good
    args = {"rays_left": l, "rays_right": r}
    args[f"rays_{which}"] = args[f"rays_{which}"][:, :2]
    with pytest.raises(InputError, match=rf"rays_{which}: expected shape \(N, 3\), got \(20, 2\)"):
        relative_orientation(**args)
    with pytest.raises(InputError, match=r"expected shape \(N, 3\)"):
        relative_orientation(l.ravel(), r)


def test_input_not_numeric(good):
    l, r, _ = good
    with pytest.raises(InputError, match="rays_left: not a numeric array"):
        relative_orientation([["a", "b", "c"]] * 6, r[:6])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_input_nan_and_inf(good, bad):
    l, r, _ = good
    r2 = r.copy()
    r2[3, 1] = bad
    r2[7, 0] = bad
    with pytest.raises(InputError, match=r"rays_right: 2 ray\(s\) contain NaN or inf"):
        relative_orientation(l, r2)


def test_input_zero_length_ray(good):
    l, r, _ = good
    l2 = l.copy()
    l2[5] = 0.0
    with pytest.raises(InputError, match=r"rays_left: 1 zero-length ray"):
        relative_orientation(l2, r)


def test_input_identical_rays(good):
    l, r, _ = good
    with pytest.raises(InputError, match=r"at least 5 distinct ray pairs, got 1"):
        relative_orientation(np.repeat(l[:1], 10, axis=0), np.repeat(r[:1], 10, axis=0))
    # four distinct pairs, repeated, and equal up to ray length
    l4 = np.tile(l[:4], (3, 1)) * np.repeat([1.0, 2.0, 3.0], 4)[:, None]
    r4 = np.tile(r[:4], (3, 1))
    with pytest.raises(InputError, match=r"at least 5 distinct ray pairs, got 4"):
        relative_orientation(l4, r4)


def test_input_sigma_without_pixel_scale(good):
    l, r, _ = good
    with pytest.raises(InputError, match=r"sigma_left is in pixels: give pixel_scale_left or ray_jacobian_left"):
        relative_orientation(l, r, sigma_left=1.0)
    with pytest.raises(InputError, match=r"sigma_right is in pixels"):
        relative_orientation(l, r, sigma_left=1.0, sigma_right=1.0, pixel_scale_left=800.0)


@pytest.mark.parametrize("value", [-1.0, 0.0, np.nan])
def test_input_bad_sigma(good, value):
    l, r, _ = good
    with pytest.raises(InputError, match=r"sigma_left: values must be finite and positive"):
        relative_orientation(l, r, sigma_left=value, pixel_scale_left=800.0, pixel_scale_right=800.0)
    sig = np.ones(len(l))
    sig[2] = value
    with pytest.raises(InputError, match=r"sigma_right: values must be finite and positive"):
        relative_orientation(l, r, sigma_right=sig, pixel_scale_left=800.0, pixel_scale_right=800.0)


def test_input_bad_sigma_shape(good):
    l, r, _ = good
    with pytest.raises(InputError, match=r"sigma_left: expected a scalar or shape \(20,\), got \(3,\)"):
        relative_orientation(l, r, sigma_left=[1.0, 1.0, 1.0], pixel_scale_left=800.0)


def test_input_bad_pixel_scale(good):
    l, r, _ = good
    with pytest.raises(InputError, match=r"pixel_scale_right: values must be finite and positive"):
        relative_orientation(l, r, pixel_scale_right=-800.0)


def test_input_bad_start_strategy(good):
    l, r, _ = good
    with pytest.raises(InputError, match=r"start_strategy must be one of .*got 'grid'"):
        relative_orientation(l, r, start_strategy="grid")
    with pytest.raises(InputError, match=r"start_d must be 'best_fit' or 'random', got 'zero'"):
        relative_orientation(l, r, start_d="zero")


def test_input_bad_weighting(good):
    l, r, _ = good
    with pytest.raises(InputError, match=r"weighting must be one of .*got 'horn'"):
        relative_orientation(l, r, weighting="horn")


def test_input_bad_starts(good):
    l, r, _ = good
    with pytest.raises(InputError, match=r"1 <= starts <= max_starts"):
        relative_orientation(l, r, starts=0)
    with pytest.raises(InputError, match=r"1 <= starts <= max_starts"):
        relative_orientation(l, r, starts=64, max_starts=32)


def test_input_ray_jacobian_wrong_shape(good):
    l, r, J = good
    with pytest.raises(InputError, match=r"ray_jacobian_left: expected finite shape \(20, 3, 2\), got \(20, 2, 3\)"):
        relative_orientation(l, r, ray_jacobian_left=np.swapaxes(J, 1, 2))
    with pytest.raises(InputError, match=r"ray_jacobian_right: expected finite shape \(20, 3, 2\), got \(19, 3, 2\)"):
        relative_orientation(l, r, ray_jacobian_right=J[:19])
    J_nan = J.copy()
    J_nan[0, 0, 0] = np.nan
    with pytest.raises(InputError, match=r"ray_jacobian_left: expected finite"):
        relative_orientation(l, r, ray_jacobian_left=J_nan)


def test_baseline_from_known_distance_recovers_the_metric_scale():
    # A scene with a 120 mm baseline; two points whose distance is known fix the scale.
    s = make_scene("general", n=50, sigma_px=0.0, rng=131)
    baseline_mm = 120.0
    X = s.points_left * baseline_mm  # the scene in millimetres (make_scene's baseline is 1)
    d = float(np.linalg.norm(X[3] - X[17]))
    got = geometry.baseline_from_known_distance(s.rays_left, s.rays_right, s.R_right_from_left,
                                                s.t_right_from_left, 3, 17, d)
    # Noise-free rays: exact up to rounding.
    assert abs(got - baseline_mm) < 1e-9 * baseline_mm
    with pytest.raises(ValueError, match="different"):
        geometry.baseline_from_known_distance(s.rays_left, s.rays_right, s.R_right_from_left,
                                              s.t_right_from_left, 3, 3, d)
    with pytest.raises(ValueError, match="in front"):
        geometry.baseline_from_known_distance(s.rays_left, s.rays_right, s.R_right_from_left,
                                              -s.t_right_from_left, 3, 17, d)


@pytest.mark.parametrize("kind", ["near_planar", "general"])
def test_a_given_homography_replaces_the_planar_tests_own_fit(kind):
    # With initial_pose, a homography fitted elsewhere (here: robustly on all the rays) is
    # evaluated instead of fitted: the same pose, the same verdict, a median within the
    # difference of the two fits.
    s = make_scene(kind, n=300, sigma_px=1.0, rng=191)
    kw = dict(ray_jacobian_left=s.ray_jacobian_left, ray_jacobian_right=s.ray_jacobian_right,
              initial_pose=(s.R_right_from_left, s.t_right_from_left), rng=0)
    H, _ = geometry.robust_homography_from_rays(s.rays_left, s.rays_right)
    own = relative_orientation(s.rays_left, s.rays_right, **kw)
    given = relative_orientation(s.rays_left, s.rays_right, homography=H, **kw)
    assert_allclose(given.R, own.R, atol=1e-12)
    assert_allclose(given.t, own.t, atol=1e-12)
    assert given.info["near_planar"] == own.info["near_planar"] == (kind == "near_planar")
    assert_allclose(given.info["homography_median"], own.info["homography_median"], rtol=0.2)
    # A homography that explains nothing (the identity, for a scene with a baseline) is far
    # from planar whatever the scene.
    ident = relative_orientation(s.rays_left, s.rays_right, homography=np.eye(3), **kw)
    assert not ident.info["near_planar"]
    # Without initial_pose the solver runs its own planar search, which needs its own fit.
    with pytest.raises(InputError, match="only with initial_pose"):
        relative_orientation(s.rays_left, s.rays_right, homography=H)
    with pytest.raises(InputError, match="finite"):
        relative_orientation(s.rays_left, s.rays_right, homography=np.full((3, 3), np.nan), **kw)


# ---------------------------------------------------------------------------
# Distinct minima: cheirality in the choice, every minimum reported (issue 15)


def test_the_lower_cost_minimum_that_needs_points_behind_a_camera_is_not_the_answer():
    # A near-planar scene (500 rays, 1 px, exact Jacobians) whose two refined minima are the
    # planar pair: the one of lower weighted cost puts pairs behind a camera beyond their noise,
    # the other (the truth's) has every pair in front.
    s = make_scene("near_planar", n=500, sigma_px=1.0, rng=164)
    ro = relative_orientation(s.rays_left, s.rays_right, ray_jacobian_left=s.ray_jacobian_left,
                              ray_jacobian_right=s.ray_jacobian_right, sigma_left=1.0, sigma_right=1.0, rng=0)
    refined = [m for m in ro.minima if m.chi2 is not None]
    assert len(refined) >= 2
    lower = min(refined, key=lambda m: m.cost)
    assert lower.cost < ro.cost and lower.behind > 0 and lower.delta_chi2 > solver.AMBIGUITY_CHI2
    answer = [m for m in refined if m.delta_chi2 == 0.0]
    assert len(answer) == 1 and answer[0].behind == 0
    assert np.rad2deg(rotation_angle(ro.R, s.R_right_from_left)) < 5 * ro.rotation_sigma_deg
    assert np.rad2deg(direction_angle(ro.t, s.t_right_from_left)) < 5 * ro.baseline_sigma_deg
    assert not ro.ambiguous and ro.ambiguity == ""


def test_two_physical_minima_the_data_cannot_tell_apart_are_ambiguous():
    # A near-planar scene whose planar twin has every pair in front and a chi-square only 7.8
    # above the answer's (below 11.07, the 95 % point for 5 dof): both are reported, the flag set.
    s = make_scene("near_planar", n=500, sigma_px=1.0, rng=156)
    ro = relative_orientation(s.rays_left, s.rays_right, ray_jacobian_left=s.ray_jacobian_left,
                              ray_jacobian_right=s.ray_jacobian_right, sigma_left=1.0, sigma_right=1.0, rng=0)
    assert ro.ambiguous and "chi-square" in ro.ambiguity
    others = [m for m in ro.minima if m.delta_chi2 is not None and m.delta_chi2 > 0]
    close = [m for m in others if m.delta_chi2 < solver.AMBIGUITY_CHI2 and m.behind == 0]
    assert close
    # ... and outside the answer's own 95 % confidence region, and 2 of its sigmas.
    assert all(solver.pose_mahalanobis2(ro.R, ro.t, ro.covariance, ro.covariance_basis, m.R, m.t)
               > solver.AMBIGUITY_CHI2 for m in close)


def test_pose_mahalanobis2_inverts_the_covariance_coordinates():
    # A pose built from tangent coordinates (omega, beta) has exactly delta^T C^-1 delta.
    s = make_scene("general", n=200, sigma_px=1.0, rng=3)
    ro = relative_orientation(s.rays_left, s.rays_right, ray_jacobian_left=s.ray_jacobian_left,
                              ray_jacobian_right=s.ray_jacobian_right, sigma_left=1.0, sigma_right=1.0, rng=0)
    rng = np.random.default_rng(4)
    C = ro.covariance
    for delta in rng.multivariate_normal(np.zeros(5), C, size=5):
        R2 = geometry.exp_so3(delta[:3]) @ ro.R
        b2 = ro.baseline + ro.covariance_basis @ delta[3:]
        d2 = solver.pose_mahalanobis2(ro.R, ro.t, C, ro.covariance_basis, R2, -b2 / np.linalg.norm(b2))
        assert d2 == pytest.approx(float(delta @ np.linalg.solve(C, delta)), rel=1e-6)
    assert solver.pose_mahalanobis2(ro.R, ro.t, C, ro.covariance_basis, ro.R, -ro.t) == np.inf


@pytest.mark.parametrize("kind, seed", [("general", 1), ("near_planar", 2), ("unequal_cameras", 3)])
@pytest.mark.parametrize("isotropic", [True, False])
def test_refine_exact_compiled_equals_the_numpy_form(kind, seed, isotropic):
    """The compiled Levenberg-Marquardt takes the NumPy form's steps: the same iteration count, the
    pose, cost, residuals and Jacobian equal to rounding, from a start a few degrees off."""
    s = make_scene(kind, n=300, sigma_px=1.0, rng=seed)
    l, r = s.rays_left, s.rays_right
    rng = np.random.default_rng(seed)
    R0 = geometry.exp_so3(rng.normal(size=3) * 0.03) @ s.R_right_from_left
    b0 = -(s.t_right_from_left + rng.normal(size=3) * 0.05)
    b0 /= np.linalg.norm(b0)
    lT, rT = np.ascontiguousarray(l.T), np.ascontiguousarray(r.T)
    if isotropic:
        inv_l = np.full(len(l), 1.0 / s.K_left[0, 0] ** 2)
        data = solver._RayData(lT, rT, None, None, inv_l, 1.3 * inv_l)
    else:
        cl = solver._direction_covariances("left", l, 1.0, None, s.ray_jacobian_left)[0]
        cr = solver._direction_covariances("right", r, 1.0, None, s.ray_jacobian_right)[0]
        data = solver._RayData(lT, rT, cl, cr)
    a = solver._refine_exact(data, R0, b0, compiled=False)
    c = solver._refine_exact(data, R0, b0)
    assert a[3] == c[3] and a[3] > 1
    assert rotation_angle(a[0], c[0]) < 1e-12 and direction_angle(a[1], c[1]) < 1e-12
    assert_allclose(c[2], a[2], rtol=1e-12)
    assert_allclose(c[4][0], a[4][0], rtol=1e-9, atol=1e-12 * np.abs(a[4][0]).max())
    assert_allclose(c[4][1], a[4][1], rtol=1e-9, atol=1e-12 * np.abs(a[4][1]).max())
