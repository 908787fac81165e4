"""The whole front end: pixels or images -> rays -> robust Horn solve -> the OpenCV comparison."""

import json

import cv2
import numpy as np
import pytest

from shared_data import CHESSBOARD, KITTI, needs_chessboard, needs_kitti
from stereo_ro import geometry
from stereo_ro.camera import Camera, estimate_from_pixels
from stereo_ro.features import detect_and_match
from stereo_ro.opencv_ref import compare, opencv_relative_pose
from stereo_ro.render import render_scene
from stereo_ro.scene import make_scene


def errors_deg(R, t, R_true, t_true):
    t_true = np.asarray(t_true, float).ravel()
    return (float(np.rad2deg(geometry.rotation_angle(R, R_true))),
            float(np.rad2deg(geometry.direction_angle(t, t_true / np.linalg.norm(t_true)))))


def cameras_of(scene):
    return (Camera(scene.K_left, np.zeros(5), scene.size_left), Camera(scene.K_right, np.zeros(5), scene.size_right))


def test_noise_free_agreement_with_opencv():
    # Both are exact on exact correspondences: they agree to float rounding (1e-6 deg is
    # 1.7e-8 rad, far above the ~1e-12 rad both reach).
    s = make_scene("unequal_cameras", n=200, sigma_px=0.0, rng=1)
    cl, cr = cameras_of(s)
    ours = estimate_from_pixels(s.pixels_left_true, s.pixels_right_true, cl, cr, rng=0)
    cv = opencv_relative_pose(s.pixels_left_true, s.pixels_right_true, cl, cr, method="RANSAC")
    assert cv.ok, cv.error
    rot, base = errors_deg(ours.R, ours.t, cv.R, cv.t)
    assert rot < 1e-6 and base < 1e-6, (rot, base)


def test_noisy_median_error_no_worse_than_opencv():
    ours_err, cv_err = [], []
    for seed in range(8):
        s = make_scene("general", n=300, sigma_px=1.0, rng=100 + seed)
        cl, cr = cameras_of(s)
        ours = estimate_from_pixels(s.pixels_left, s.pixels_right, cl, cr, rng=seed)
        cv = opencv_relative_pose(s.pixels_left, s.pixels_right, cl, cr, method="RANSAC")
        ours_err.append(max(errors_deg(ours.R, ours.t, s.R_right_from_left, s.t_right_from_left)))
        cv_err.append(max(errors_deg(cv.R, cv.t, s.R_right_from_left, s.t_right_from_left)))
    assert np.median(ours_err) <= np.median(cv_err), (ours_err, cv_err)


@pytest.fixture(scope="module")
def rendered():
    scene = render_scene(seed=2)
    return scene, detect_and_match(*scene.images)


def test_rendered_pair_through_the_whole_front_end(rendered):
    """SIFT matches (with their real mismatches) -> estimate_from_pixels -> comparison.

    The bounds: 5 predicted standard deviations of the robust result, which come from its
    own noise estimate; SIFT on rendered images is about 0.2-0.3 px per coordinate."""
    scene, m = rendered
    cl, cr = scene.cameras
    R_true, t_true = scene.relative_pose(0, 1)
    out = estimate_from_pixels(m.points_left, m.points_right, cl, cr, rng=0)
    assert out.ok, out.message
    rot, base = errors_deg(out.R, out.t, R_true, t_true)
    assert rot < 5 * out.rotation_sigma_deg, (rot, out.rotation_sigma_deg)
    assert base < 5 * out.baseline_sigma_deg, (base, out.baseline_sigma_deg)
    assert 0.1 < out.sigma_px < 0.5
    cv = opencv_relative_pose(m.points_left, m.points_right, cl, cr, method="USAC_MAGSAC")
    assert cv.ok, cv.error
    c = compare(out.R, out.t, cv, m.points_left, m.points_right, cl, cr, inliers=out.inliers)
    assert c.ok
    # On the common inliers stereo_ro's pose fits at least as well as OpenCV's.
    assert c.sampson_rms_px["stereo_ro"] <= c.sampson_rms_px["opencv"] * (1 + 1e-3)


@needs_chessboard
def test_chessboard_rig_pooled_through_the_robust_path():
    """All 25 pairs' corners, undistorted with the reference intrinsics, pooled: the README's
    reference is itself uncertain by about 0.3 deg (rotation) and 0.5-1 deg (T direction)."""
    z = np.load(CHESSBOARD / "corners.npz")
    fs = cv2.FileStorage(str(CHESSBOARD / "reference_calibration.yml"), cv2.FILE_STORAGE_READ)
    ref = {k: fs.getNode(k).mat() for k in ("K1", "D1", "K2", "D2", "R", "T")}
    fs.release()
    cl = Camera(ref["K1"], ref["D1"].ravel(), (640, 512))
    cr = Camera(ref["K2"], ref["D2"].ravel(), (640, 512))
    pl = z["left"].reshape(-1, 2)
    pr = z["right"].reshape(-1, 2)
    out = estimate_from_pixels(pl, pr, cl, cr, rng=0)
    rot, base = errors_deg(out.R, out.t, ref["R"], ref["T"])
    assert rot < 0.3 and base < 1.0, (rot, base, out.status, out.message)
    assert out.ok, out.message


@needs_kitti
def test_kitti_forward_no_worse_than_opencv_ransac():
    """SIFT matches of a spread of KITTI pairs (frame gaps 1, 3, 5): stereo_ro's median
    rotation and translation-direction errors against the ground truth are no worse than
    cv2.findEssentialMat (RANSAC, 1 px) + recoverPose on the same matches."""
    pairs = json.loads((KITTI / "pairs_gt.json").read_text())
    chosen = pairs[::6]  # every sixth pair: all three gaps, a spread of the sequence
    ours, cvs = [], []
    for p in chosen:
        K = np.asarray(p["K"], float)
        cam = Camera(K, np.zeros(5), (1226, 370))
        img1 = cv2.imread(str(KITTI / p["img1"]), cv2.IMREAD_GRAYSCALE)
        img2 = cv2.imread(str(KITTI / p["img2"]), cv2.IMREAD_GRAYSCALE)
        m = detect_and_match(img1, img2, max_features=4000)
        out = estimate_from_pixels(m.points_left, m.points_right, cam, cam, rng=0)
        cv = opencv_relative_pose(m.points_left, m.points_right, cam, cam, method="RANSAC")
        assert cv.ok, cv.error
        ours.append(errors_deg(out.R, out.t, np.asarray(p["R_21"]), p["t_21"]))
        cvs.append(errors_deg(cv.R, cv.t, np.asarray(p["R_21"]), p["t_21"]))
    ours, cvs = np.array(ours), np.array(cvs)
    assert np.median(ours[:, 0]) <= np.median(cvs[:, 0]), (ours, cvs)
    assert np.median(ours[:, 1]) <= np.median(cvs[:, 1]), (ours, cvs)
