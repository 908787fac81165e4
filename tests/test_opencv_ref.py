"""stereo_ro.opencv_ref: OpenCV on the same correspondences, two cameras, failures, the comparison;
end to end on rendered and real images.

Bounds on estimates are multiples of the predicted standard deviations (the solver's
covariance, whose noise scale is estimated from the residuals) plus absolute ceilings;
the OpenCV figures are measured in this file's scenes (recorded next to each bound) with
cv2 5.1.0.
"""


import cv2
import numpy as np
import pytest

from stereo_ro import InputError, geometry, relative_orientation
from stereo_ro.camera import Camera
from stereo_ro.features import detect_and_match
from stereo_ro.opencv_ref import (
    Comparison,
    OpenCVPose,
    compare,
    normalized_threshold,
    opencv_relative_pose,
    opencv_relative_pose_averaged,
    sampson_px,
)
from stereo_ro.render import render_scene
from stereo_ro.scene import make_scene


from shared_data import CHESSBOARD, needs_chessboard


def deg(x):
    return float(np.rad2deg(x))


def errors(R, t, R_true, t_true):
    return deg(geometry.rotation_angle(R, R_true)), deg(geometry.direction_angle(t, t_true))


def synthetic(seed, cam_l, cam_r, *, n=300, sigma=0.5, baseline=0.5, depth=(4.0, 12.0)):
    """Points seen by two (distorted) cameras: pixels through Camera.rays_to_pixels plus noise."""
    rng = np.random.default_rng(seed)
    rays, _, ok = cam_l.pixels_to_rays(rng.uniform([0, 0], cam_l.size, (6 * n, 2)), return_valid=True)
    rays = rays[ok]
    X = rays * (rng.uniform(*depth, len(rays)) / rays[:, 2])[:, None]
    R = geometry.exp_so3(np.deg2rad(3.0) * rng.standard_normal(3))
    t = -R @ np.r_[baseline, 0.05 * rng.standard_normal(2)]
    pr, vis = cam_r.rays_to_pixels(X @ R.T + t, return_valid=True)
    vis[vis] &= cam_r.in_image(pr[vis])
    pl = cam_l.rays_to_pixels(X[vis][:n])
    pr = pr[vis][:n]
    return pl + sigma * rng.standard_normal(pl.shape), pr + sigma * rng.standard_normal(pr.shape), R, t


K_SMALL = np.array([[520.0, 0, 319.5], [0, 520.0, 239.5], [0, 0, 1]])
K_LARGE = np.array([[900.0, 0, 640.0], [0, 900.0, 360.0], [0, 0, 1]])


# ---------------------------------------------------------------------------
# The OpenCV baseline


@pytest.mark.parametrize("method, rot_max, t_max", [
    ("RANSAC", 1.0, 4.0),  # measured medians 0.27 / 1.4 deg: best minimal sample, no refit
    ("USAC_MAGSAC", 0.2, 0.8),  # 0.03 / 0.24 deg
    ("USAC_ACCURATE", 0.3, 1.2),
    ("LMEDS", 1.0, 4.0),
])
def test_opencv_recovers_a_known_pose_from_two_different_cameras(method, rot_max, t_max):
    cl = Camera(K_SMALL, [-0.12, 0.03, 0.0, 0.0, 0.0], (640, 480))
    cr = Camera(K_LARGE, [0.08, -0.05, 0, 0, 0.01, 0.25, -0.08, 0.02], (1280, 720))
    pl, pr, R, t = synthetic(1, cl, cr)
    res = opencv_relative_pose(pl, pr, cl, cr, method=method)
    assert res.ok and res.error is None and res.method == method
    rot, base = errors(res.R, res.t, R, t)
    assert rot < rot_max and base < t_max, (rot, base)
    assert res.n_inliers > 0.8 * len(pl) and np.all(res.inliers <= res.inliers_essential)
    assert res.threshold_normalized == pytest.approx(normalized_threshold(1.0, cl, cr))
    assert res.cv_version == cv2.__version__ and res.time_s > 0


def test_the_threshold_in_normalised_units_reproduces_the_pixel_threshold():
    """OpenCV's inliers for its own E are the points with pixel Sampson distance below the
    threshold (module notes: exact when both views' gradients are equal, which holds to
    a few per cent here). Measured agreement 99.7 %."""
    cl = Camera(K_SMALL, None, (640, 480))
    cr = Camera(K_LARGE, None, (1280, 720))
    pl, pr, _, _ = synthetic(2, cl, cr, sigma=1.0, n=600)
    res = opencv_relative_pose(pl, pr, cl, cr, method="RANSAC", threshold_px=1.0)
    d = np.abs(sampson_px(res.R, res.t, pl, pr, cl, cr))
    assert np.mean((d < 1.0) == res.inliers_essential) > 0.98
    # The left camera's focal length alone (what the one-camera call would use) does not.
    wrong = opencv_relative_pose(pl, pr, cl, cr, method="RANSAC",
                                 threshold_px=(1.0 / cl.focal) / normalized_threshold(1.0, cl, cr))
    d_wrong = np.abs(sampson_px(wrong.R, wrong.t, pl, pr, cl, cr))
    assert np.mean((d_wrong < 1.0) == wrong.inliers_essential) < np.mean((d < 1.0) == res.inliers_essential)


def test_per_camera_normalisation_beats_the_averaged_overload():
    """Small baseline (1/160 of the depth), unequal cameras: the two-camera overloads keep
    recoverPose's distanceThresh of 50 baselines, drop most points as 'far' and can pick
    the twisted pair. Measured over 10 trials (USAC_MAGSAC): per camera, rotation error
    median 0.03 deg, worst 0.09, inliers median 95 %; averaged, inliers median 3 %, and
    some trials off by 180 degrees."""
    cl = Camera(K_SMALL, None, (640, 480))
    cr = Camera(K_LARGE, None, (1280, 720))
    ours, theirs = [], []
    for seed in range(10):
        pl, pr, R, t = synthetic(seed, cl, cr, baseline=0.05)
        a = opencv_relative_pose(pl, pr, cl, cr, method="USAC_MAGSAC")
        b = opencv_relative_pose_averaged(pl, pr, cl, cr, method="USAC_MAGSAC")
        assert a.ok
        ours.append((errors(a.R, a.t, R, t)[0], a.n_inliers / len(pl)))
        theirs.append((errors(b.R, b.t, R, t)[0] if b.ok else 180.0, b.n_inliers / len(pl)))
    ours, theirs = np.array(ours), np.array(theirs)
    assert ours[:, 0].max() < 0.3 and np.median(ours[:, 1]) > 0.85
    assert np.median(theirs[:, 1]) < 0.3
    assert theirs[:, 0].max() > 90.0  # a twisted pair or worse in at least one trial


def test_per_camera_undistortion_keeps_more_inliers_under_strong_distortion():
    """5 undistortion iterations (the overload) leave up to a pixel in the corners; with
    converged undistortion more of the (all true) correspondences pass 1 px. Measured
    over 20 trials: median 280 against 270 inliers of 300 (USAC_MAGSAC)."""
    cl = Camera(K_SMALL, [-0.32, 0.12, 0, 0, -0.02], (640, 480))
    cr = Camera(K_LARGE, [-0.25, 0.08, 0, 0, 0], (1280, 720))
    diff = []
    for seed in range(8):
        pl, pr, R, t = synthetic(seed, cl, cr)
        a = opencv_relative_pose(pl, pr, cl, cr, method="USAC_MAGSAC")
        b = opencv_relative_pose_averaged(pl, pr, cl, cr, method="USAC_MAGSAC")
        assert a.ok and b.ok
        diff.append(a.n_inliers - b.n_inliers)
    assert np.median(diff) > 3 and np.mean(np.array(diff) > 0) >= 0.75, diff


def test_recover_pose_distance_threshold_is_passed_by_keyword():
    """distanceThresh=1e9 keeps the far points that the default 50 baselines drops."""
    cl = Camera(K_SMALL, None, (640, 480))
    cr = Camera(K_LARGE, None, (1280, 720))
    pl, pr, _, _ = synthetic(3, cl, cr, baseline=0.05)
    far = opencv_relative_pose(pl, pr, cl, cr, method="USAC_MAGSAC")
    near = opencv_relative_pose(pl, pr, cl, cr, method="USAC_MAGSAC", distance_thresh=50.0)
    assert far.n_inliers > 0.85 * len(pl)
    assert near.n_inliers < 0.5 * far.n_inliers
    assert far.info["distance_thresh"] == 1e9


# ---------------------------------------------------------------------------
# Failures are records, not crashes


def test_opencv_exceptions_and_empty_results_are_recorded(monkeypatch):
    s = make_scene("general", n=50, sigma_px=0.5, rng=0)
    cl = Camera(s.K_left, None, s.size_left)
    cr = Camera(s.K_right, None, s.size_right)

    def boom(*args, **kwargs):
        raise cv2.error("OpenCV(5.1.0) mathfuncs.cpp: error: (-215:Assertion failed) ... in function 'solvePoly'")

    monkeypatch.setattr(cv2, "findEssentialMat", boom)
    res = opencv_relative_pose(s.pixels_left, s.pixels_right, cl, cr)
    assert isinstance(res, OpenCVPose) and not res.ok and not res and "solvePoly" in res.error and res.R is None
    assert res.inliers.shape == (50,) and not res.inliers.any()
    c = compare(np.eye(3), np.array([1.0, 0, 0]), res, s.pixels_left, s.pixels_right, cl, cr, time_s=0.01)
    assert not c.ok and "solvePoly" in c.error and np.isnan(c.rotation_angle_deg)
    assert c.sampson_rms_px["opencv"] is None and c.sampson_rms_px["stereo_ro"] > 0
    assert c.inliers == {"stereo_ro": 50, "opencv": 0, "common": 0}
    monkeypatch.setattr(cv2, "findEssentialMat", lambda *a, **k: (None, None))
    res = opencv_relative_pose(s.pixels_left, s.pixels_right, cl, cr)
    assert not res.ok and "returned no model" in res.error


def test_too_few_valid_points_and_bad_arguments():
    cam = Camera(K_SMALL, [-0.3, 0.1, 0, 0, -0.02], (640, 480))
    # Far outside the image: beyond the image of the lens's fold, no ray projects there.
    pts = np.array([[-4000.0, -3000.0], [4000.0, 3000.0], [-4000.0, 3000.0], [4000.0, -3000.0],
                    [320.0, 240.0], [330.0, 250.0]])
    res = opencv_relative_pose(pts, pts, cam, cam)
    assert not res.ok and "only 2 points valid in both cameras" in res.error and res.info["valid_points"] == 2
    pts = np.zeros((10, 2))
    with pytest.raises(InputError, match="method: expected one of"):
        opencv_relative_pose(pts, pts, cam, cam, method="RANSACK")
    with pytest.raises(InputError, match="points_left and points_right differ in length"):
        opencv_relative_pose(pts, pts[:5], cam, cam)
    with pytest.raises(InputError, match="camera_right: expected stereo_ro.camera.Camera"):
        opencv_relative_pose(pts, pts, cam, K_SMALL)
    with pytest.raises(InputError, match="threshold_px"):
        opencv_relative_pose(pts, pts, cam, cam, threshold_px=0)


# ---------------------------------------------------------------------------
# The comparison


def test_sampson_px_is_the_classic_pixel_sampson_distance_for_pinhole_cameras():
    s = make_scene("unequal_cameras", n=300, sigma_px=1.0, rng=4)
    cl, cr = Camera(s.K_left, None, s.size_left), Camera(s.K_right, None, s.size_right)
    d = sampson_px(s.R_right_from_left, s.t_right_from_left, s.pixels_left, s.pixels_right, cl, cr)
    F = np.linalg.inv(s.K_right).T @ geometry.essential_matrix(s.R_right_from_left, s.t_right_from_left) \
        @ np.linalg.inv(s.K_left)
    x1 = np.c_[s.pixels_left, np.ones(300)]
    x2 = np.c_[s.pixels_right, np.ones(300)]
    Fx1, Ftx2 = x1 @ F.T, x2 @ F
    classic = np.sum(x2 * Fx1, 1) / np.sqrt(Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)
    # Same first-order distance, Horn's sign (e = -x_r^T E x_l); measured to 2.4e-3 px.
    assert np.abs(d + classic).max() < 0.01
    assert 0.7 < np.sqrt(np.mean(d**2)) < 1.3  # unit noise per coordinate and view


def test_compare_on_synthetic_unequal_cameras():
    s = make_scene("unequal_cameras", n=400, sigma_px=0.5, rng=7)
    cl, cr = Camera(s.K_left, None, s.size_left), Camera(s.K_right, None, s.size_right)
    ro = relative_orientation(s.rays_left, s.rays_right, ray_jacobian_left=s.ray_jacobian_left,
                              ray_jacobian_right=s.ray_jacobian_right, sigma_left=0.5, sigma_right=0.5, rng=0)
    cv = opencv_relative_pose(s.pixels_left, s.pixels_right, cl, cr, method="USAC_MAGSAC")
    c = compare(ro.R, ro.t, cv, s.pixels_left, s.pixels_right, cl, cr, time_s=ro.info["timings"]["total"])
    assert isinstance(c, Comparison) and c.ok and c.error is None
    # Both estimate the same pose: they differ by about their own uncertainties.
    assert c.rotation_angle_deg < 5 * ro.rotation_sigma_deg + 0.01
    assert c.baseline_angle_deg < 5 * ro.baseline_sigma_deg + 0.05
    # stereo_ro minimises the summed squared Sampson distances (over all points, to steps
    # below 1 % of a sigma): not above OpenCV's on the common inliers, to 0.1 %.
    assert c.sampson_rms_px["stereo_ro"] <= c.sampson_rms_px["opencv"] * (1 + 1e-3)
    # sampson_px is the solver's own definition: its RMS over all points is ro.rms_px.
    d_all = sampson_px(ro.R, ro.t, s.pixels_left, s.pixels_right, cl, cr)
    assert np.sqrt(np.mean(d_all**2)) == pytest.approx(ro.rms_px, rel=1e-9)
    assert c.inliers["stereo_ro"] == 400 and c.inliers["common"] == c.inliers["opencv"] > 350
    assert c.time_s["stereo_ro"] > 0 and c.time_s["opencv"] > 0
    d = c.as_dict()
    assert d["ok"] is True and isinstance(d["rotation_angle_deg"], float)
    # Against itself: zero angles and equal residuals.
    same = compare(cv.R, cv.t, cv, s.pixels_left, s.pixels_right, cl, cr)
    assert same.rotation_angle_deg < 1e-6 and same.baseline_angle_deg < 1e-6
    assert same.sampson_rms_px["stereo_ro"] == pytest.approx(same.sampson_rms_px["opencv"], rel=1e-12)
    with pytest.raises(InputError, match="opencv_pose: computed on 400 points, not these 10"):
        compare(ro.R, ro.t, cv, s.pixels_left[:10], s.pixels_right[:10], cl, cr)


# ---------------------------------------------------------------------------
# End to end on a rendered pair


@pytest.fixture(scope="module")
def rendered():
    scene = render_scene(seed=1)
    m = detect_and_match(*scene.images)
    return scene, m


def test_rendered_pair_end_to_end(rendered):
    """SIFT -> Camera.pixels_to_rays -> relative_orientation on the matches that agree with
    the true geometry (Sampson distance to the true pose below 2 px: no robust estimator
    yet), then OpenCV on the same matches and the comparison. Measured on seeds 0-5:
    rotation error 0.003-0.016 deg (0.3-1.4 sigma), baseline 0.02-0.11 deg (0.2-1.4
    sigma), Sampson RMS 0.20-0.23 px; OpenCV RANSAC 0.06-0.44 / 0.2-2.7 deg, USAC_MAGSAC
    within 0.001 / 0.005 deg of stereo_ro."""
    scene, m = rendered
    cl, cr = scene.cameras
    R_true, t_true = scene.relative_pose(0, 1)
    rl, Jl = cl.pixels_to_rays(m.points_left)
    rr, Jr = cr.pixels_to_rays(m.points_right)
    true_d = sampson_px(R_true, t_true, m.points_left, m.points_right, cl, cr)
    keep = np.abs(true_d) < 2.0
    assert keep.mean() > 0.95 and keep.sum() > 800
    ro = relative_orientation(rl[keep], rr[keep], ray_jacobian_left=Jl[keep], ray_jacobian_right=Jr[keep],
                              sigma_left=0.3, sigma_right=0.3, rng=0)
    rot, base = errors(ro.R, ro.t, R_true, t_true)
    assert rot < 4 * ro.rotation_sigma_deg and rot < 0.05, (rot, ro.rotation_sigma_deg)
    assert base < 4 * ro.baseline_sigma_deg and base < 0.5, (base, ro.baseline_sigma_deg)
    assert 0.1 < ro.rms_px < 0.4  # SIFT on rendered images: about 0.2 px per coordinate
    pl, pr = m.points_left[keep], m.points_right[keep]
    for method in ("RANSAC", "USAC_MAGSAC"):
        cv = opencv_relative_pose(pl, pr, cl, cr, method=method)
        assert cv.ok, cv.error
        c = compare(ro.R, ro.t, cv, pl, pr, cl, cr, time_s=ro.info["timings"]["total"])
        assert c.ok and c.rotation_angle_deg < 0.5 and c.baseline_angle_deg < 3.0
        assert c.sampson_rms_px["stereo_ro"] <= c.sampson_rms_px["opencv"] * (1 + 1e-3)
        assert c.sampson_rms_px["opencv"] < 0.5
        assert c.inliers["common"] > 0.8 * keep.sum()
        cv_rot, cv_base = errors(cv.R, cv.t, R_true, t_true)
        assert cv_rot < 0.5 and cv_base < 3.0


# ---------------------------------------------------------------------------
# Real data: the chessboard rig


def reference():
    fs = cv2.FileStorage(str(CHESSBOARD / "reference_calibration.yml"), cv2.FILE_STORAGE_READ)
    ref = {k: fs.getNode(k).mat() for k in ("K1", "D1", "K2", "D2", "R", "T")}
    fs.release()
    size = (640, 512)
    return Camera(ref["K1"], ref["D1"], size), Camera(ref["K2"], ref["D2"], size), ref["R"], ref["T"].ravel()


@needs_chessboard
def test_chessboard_pooled_matches_the_reference_calibration():
    """All 25 pairs' corners (1350) with the reference intrinsics, solved directly (all
    inliers). Measured: 0.11 deg / 0.08 deg from the reference (the reference itself is
    uncertain by about 0.3 / 0.5-1 deg, README), OpenCV USAC_MAGSAC the same to 0.001 deg."""
    cl, cr, R_ref, T_ref = reference()
    z = np.load(CHESSBOARD / "corners.npz")
    pl = z["left"].reshape(-1, 2).astype(np.float64)
    pr = z["right"].reshape(-1, 2).astype(np.float64)
    assert len(pl) == 1350
    rl, Jl = cl.pixels_to_rays(pl)
    rr, Jr = cr.pixels_to_rays(pr)
    ro = relative_orientation(rl, rr, ray_jacobian_left=Jl, ray_jacobian_right=Jr,
                              sigma_left=0.2, sigma_right=0.2, rng=0)
    rot, base = errors(ro.R, ro.t, R_ref, T_ref)
    assert rot < 0.3 and base < 1.0, (rot, base)
    assert ro.t[0] > 0  # the right camera sits at -x of the left one: T_x > 0
    assert ro.rms_px < 0.2  # sub-pixel corners (stereoCalibrate's RMS is 0.18 px)
    cv = opencv_relative_pose(pl, pr, cl, cr, method="USAC_MAGSAC")
    c = compare(ro.R, ro.t, cv, pl, pr, cl, cr)
    assert c.ok and c.rotation_angle_deg < 0.1 and c.baseline_angle_deg < 0.3
    assert c.sampson_rms_px["stereo_ro"] <= c.sampson_rms_px["opencv"] * (1 + 1e-3)


@needs_chessboard
def test_sift_on_a_chessboard_pair_survives_opencv_exceptions():
    """Ratio-test SIFT matches without the mutual check repeat points, and RANSAC's
    five-point solver then raises a solvePoly assertion (24 of 25 pairs with cv2 5.1.0).
    The run goes on: the comparison records the error; the one-to-one matches work."""
    cl, cr, _, _ = reference()
    recorded = []
    for k in (1, 2):
        left, right = CHESSBOARD / f"images/left{k:02d}.jpg", CHESSBOARD / f"images/right{k:02d}.jpg"
        m = detect_and_match(left, right, mutual=False, unique_points=False)
        rl, Jl = cl.pixels_to_rays(m.points_left)
        rr, Jr = cr.pixels_to_rays(m.points_right)
        ro = relative_orientation(rl, rr, ray_jacobian_left=Jl, ray_jacobian_right=Jr, rng=0)
        cv = opencv_relative_pose(m.points_left, m.points_right, cl, cr, method="RANSAC")
        c = compare(ro.R, ro.t, cv, m.points_left, m.points_right, cl, cr)
        assert c.ok == cv.ok and c.inliers["stereo_ro"] == len(m)
        if not cv.ok:
            assert "solvePoly" in c.error and "repeats" in c.error
            recorded.append(k)
        clean = detect_and_match(left, right)  # mutual check, unique points
        assert opencv_relative_pose(clean.points_left, clean.points_right, cl, cr, method="RANSAC").ok
    assert recorded, "cv2.findEssentialMat no longer raises here: update this test and the notes"
