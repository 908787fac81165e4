"""Rectification of pairs with a wide camera (ds, eucm, omni): pinhole targets, maps from the models.

Tolerances: exact correspondences (projected through the models with the true pose) have
vertical disparities at float64 round-off times the pinhole target's magnification, 1e-9 px
within the rectified image; the maps are float32, so a rectified pixel and the source
pixel its map names agree to float32 resolution of coordinates below 1024 px (6e-5 px)
amplified by the map's local scale (a few), i.e. 1e-3 px.
"""

import cv2
import numpy as np
import pytest

from stereo_ro import InputError
from stereo_ro.camera import Camera
from stereo_ro.io import read_extrinsics, write_extrinsics
from stereo_ro.io.opencv_yaml import RECTIFY_MAX_HALF_ANGLE_DEG, rectify
from stereo_ro.rectify import can_rectify, model_maps, rectify_pair, rectify_points

# Basalt's TUM VI cam0 and cam1 (data/tumvi_512_ds_calib.json, data/tumvi_512_eucm_calib.json).
DS_L = Camera([[158.28600034966977, 0, 254.96116578191653], [0, 158.2743455478755, 256.8894394501779], [0, 0, 1]],
              [-0.17213086034353243, 0.5931177593944744], (512, 512), "ds")
DS_R = Camera([[157.91830144176309, 0, 252.56547609702953], [0, 157.8901286125632, 255.02489416194656], [0, 0, 1]],
              [-0.17114780716007858, 0.5925543396658507], (512, 512), "ds")
EUCM_R = Camera([[190.47905769226575, 0, 252.55882115024333], [0, 190.44567561523216, 255.02104780344699],
                 [0, 0, 1]], [0.6281040684983363, 1.041250259119081], (512, 512), "eucm")
OMNI = Camera([[300.0, 0, 320.0], [0, 301.0, 240.0], [0, 0, 1]], [1.4, -0.05, 0.01, 0.0004, -0.0003], (640, 480),
              "omni")
PINHOLE = Camera([[400.0, 0, 256.0], [0, 400.0, 256.0], [0, 0, 1]], [-0.1, 0.02, 0, 0, 0], (512, 512))

R = cv2.Rodrigues(np.array([0.01, 0.08, 0.02]))[0]
T = np.array([-1.0, 0.05, 0.02])


def correspondences(cam_l, cam_r, R, t, n=3000, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    X = d * rng.uniform(3.0, 20.0, (n, 1))
    pl, vl = cam_l.rays_to_pixels(X, return_valid=True)
    pr, vr = cam_r.rays_to_pixels(X @ R.T + t, return_valid=True)
    ok = vl & vr
    ok[ok] = cam_l.in_image(pl[ok]) & cam_r.in_image(pr[ok])
    return pl[ok], pr[ok]


@pytest.mark.parametrize("cam_l, cam_r", [(DS_L, DS_R), (DS_L, EUCM_R), (OMNI, OMNI), (PINHOLE, DS_R)],
                         ids=["ds-ds", "ds-eucm", "omni-omni", "pinhole-ds"])
def test_exact_correspondences_lie_on_rows(cam_l, cam_r):
    pl, pr = correspondences(cam_l, cam_r, R, T)
    img_l = np.zeros(cam_l.size[::-1], np.uint8)
    img_r = np.zeros(cam_r.size[::-1], np.uint8)
    rect = rectify_pair(img_l, img_r, cam_l, cam_r, R, T)
    assert rect.model == "model" and rect.left.shape == img_l.shape and rect.right.shape == img_l.shape
    rl, rr = rect.rectify_points(pl, pr)
    w, h = rect.size
    inside = np.all(np.isfinite(rl) & np.isfinite(rr), axis=1)
    inside[inside] = np.all((rl[inside] > 0) & (rl[inside] < [w, h]) & (rr[inside] > 0) & (rr[inside] < [w, h]),
                            axis=1)
    assert inside.sum() > 300
    assert np.abs(rl[inside, 1] - rr[inside, 1]).max() < 1e-9
    q = rect.vertical_disparity(pl[inside], pr[inside])
    assert q["n"] == inside.sum() and q["max_px"] < 1e-9
    # The same target for both views: a common row grid (CALIB_ZERO_DISPARITY: a common cx).
    assert np.array_equal(rect.P1[:, :3], rect.P2[:, :3])
    assert rect.P2[0, 3] < 0 and rect.P2[1, 3] == 0  # a horizontal rig, right camera to the right


def test_maps_name_the_source_pixel_of_each_rectified_pixel():
    rect = rectify_pair(np.zeros((512, 512), np.uint8), np.zeros((512, 512), np.uint8), DS_L, EUCM_R, R, T)
    rng = np.random.default_rng(1)
    for (mx, my), cam, Ri, Pi in ((rect.maps[0], DS_L, rect.R1, rect.P1), (rect.maps[1], EUCM_R, rect.R2, rect.P2)):
        g = rng.integers(0, 512, size=(500, 2))
        src = np.c_[mx[g[:, 1], g[:, 0]], my[g[:, 1], g[:, 0]]].astype(np.float64)
        on = cam.in_image(src)
        assert on.mean() > 0.9
        back, _ = rectify_points(src[on], src[on], cam, cam, Ri, Ri, Pi, Pi)
        assert np.abs(back - g[on]).max() < 1e-3
    # A rectified image: the remap of an image that encodes its own coordinates.
    u, v = np.meshgrid(np.arange(512, dtype=np.float32), np.arange(512, dtype=np.float32))
    rect = rectify_pair(u, u, DS_L, DS_R, R, T)
    mx = rect.maps[0][0]
    ok = (mx >= 1) & (mx <= 510)
    assert np.abs(rect.left[ok] - mx[ok]).max() < 1e-2  # bilinear interpolation of a linear image


def test_another_rectified_size_keeps_rows():
    pl, pr = correspondences(DS_L, EUCM_R, R, T, seed=3)
    img = np.zeros((512, 512), np.uint8)
    rect = rectify_pair(img, img, DS_L, EUCM_R, R, T, size=(320, 240), alpha=0.5)
    assert rect.size == (320, 240) and rect.left.shape == (240, 320) and rect.maps[1][0].shape == (240, 320)
    rl, rr = rect.rectify_points(pl, pr)
    inside = np.all(np.isfinite(rl) & np.isfinite(rr), axis=1)
    inside[inside] = np.all((rl[inside] > 0) & (rl[inside] < [320, 240]), axis=1)
    assert inside.sum() > 300 and np.abs(rl[inside, 1] - rr[inside, 1]).max() < 1e-9


def test_omni_maps_equal_cv2_omnidir():
    rect = rectify_pair(np.zeros((480, 640), np.uint8), np.zeros((480, 640), np.uint8), OMNI, OMNI, R, T)
    for (mx, my), Ri, Pi in ((rect.maps[0], rect.R1, rect.P1), (rect.maps[1], rect.R2, rect.P2)):
        cx, cy = cv2.omnidir.initUndistortRectifyMap(OMNI.K, OMNI.dist[1:].reshape(1, 4), np.array([[OMNI.dist[0]]]),
                                                     Ri, Pi[:, :3], OMNI.size, cv2.CV_32FC1,
                                                     cv2.omnidir.RECTIFY_PERSPECTIVE)
        valid = mx > -5
        assert valid.mean() > 0.99
        assert np.abs(mx[valid] - cx[valid]).max() < 1e-3 and np.abs(my[valid] - cy[valid]).max() < 1e-3


def test_pinhole_target_and_alpha():
    """alpha 0: the focal length of the coarser camera's centre (ds: f / (1 + xi)); alpha 1: the
    rectified width spans RECTIFY_MAX_HALF_ANGLE_DEG either side of the axis."""
    f0 = min(DS_L.pixel_scale([[DS_L.cx, DS_L.cy]])[0], EUCM_R.pixel_scale([[EUCM_R.cx, EUCM_R.cy]])[0])
    r0 = rectify(DS_L, EUCM_R, R, T, alpha=0.0)
    r1 = rectify(DS_L, EUCM_R, R, T, alpha=1.0)
    assert r0["maps"] == "model" and r0["size"] == (512, 512)
    assert np.isclose(r0["P1"][0, 0], f0, rtol=1e-12) and np.isclose(r0["P1"][1, 1], f0, rtol=1e-12)
    assert np.isclose(rectify(DS_L, EUCM_R, R, T, alpha=-1.0)["P1"][0, 0], f0, rtol=1e-12)
    assert np.isclose(np.rad2deg(np.arctan(256.0 / r1["P1"][0, 0])), RECTIFY_MAX_HALF_ANGLE_DEG, rtol=1e-12)
    # R1, R2 are OpenCV's (they depend on the pose only); Q reprojects disparities to the points.
    ref = cv2.stereoRectify(np.eye(3), np.zeros(5), np.eye(3), np.zeros(5), (512, 512), R, T.reshape(3, 1),
                            flags=cv2.CALIB_ZERO_DISPARITY)
    assert np.allclose(r0["R1"], ref[0], atol=1e-12) and np.allclose(r0["R2"], ref[1], atol=1e-12)
    X = np.array([0.3, -0.2, 5.0])  # left camera frame, units of T
    xl = r0["P1"] @ np.r_[r0["R1"] @ X, 1.0]
    xr = r0["P2"] @ np.r_[r0["R1"] @ X, 1.0]
    xl, xr = xl[:2] / xl[2], xr[:2] / xr[2]
    Xh = r0["Q"] @ np.r_[xl, xl[0] - xr[0], 1.0]
    assert np.allclose(Xh[:3] / Xh[3], r0["R1"] @ X, atol=1e-9)


def test_can_rectify_and_the_refused_pair():
    fisheye = Camera(PINHOLE.K, [0.01, 0.0, 0.0, 0.0], (512, 512), "fisheye")
    assert can_rectify(DS_L, fisheye) and can_rectify(PINHOLE, OMNI) and can_rectify(DS_L, DS_R)
    assert not can_rectify(PINHOLE, fisheye)
    with pytest.raises(InputError, match="cannot rectify a pinhole camera with a fisheye camera"):
        rectify_pair(np.zeros((512, 512)), np.zeros((512, 512)), PINHOLE, fisheye, R, T)


def test_extrinsics_of_a_wide_pair_carry_the_pinhole_targets(tmp_path):
    path = tmp_path / "extrinsics.yml"
    written = write_extrinsics(path, (R, T / np.linalg.norm(T)), DS_L, EUCM_R, baseline_mm=101.0)
    assert written["rectification"] == "model"
    ext = read_extrinsics(path)
    assert np.allclose(ext.R, R, atol=1e-12) and np.isclose(np.linalg.norm(ext.T), 101.0)
    rect = rectify(DS_L, EUCM_R, R, T / np.linalg.norm(T) * 101.0)
    for key in ("R1", "R2", "P1", "P2", "Q"):
        assert np.allclose(np.asarray(ext.fields[key], float), rect[key], atol=1e-9), key
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.getNode("rectification").string() == "model"
    fs.release()


def test_intrinsics_yml_refuses_a_wide_camera(tmp_path):
    from stereo_ro.io import write_intrinsics

    for cam in (DS_L, OMNI):
        with pytest.raises(InputError) as err:
            write_intrinsics(tmp_path / "intrinsics.yml", PINHOLE, cam)
        text = str(err.value)
        assert text.startswith(str(tmp_path / "intrinsics.yml")) and f"cannot hold a {cam.model} camera" in text
        assert "\n" not in text
    assert not (tmp_path / "intrinsics.yml").exists()


@pytest.mark.parametrize("cam_l, cam_r", [(DS_L, DS_R), (DS_L, EUCM_R), (PINHOLE, PINHOLE)],
                         ids=["ds-ds", "ds-eucm", "pinhole-pinhole"])
def test_longlat_target_keeps_rows_over_the_whole_field(cam_l, cam_r):
    """Every row of the longitude-latitude target is one epipolar plane: exact correspondences
    keep their row out to the fisheyes' rays beyond 90 degrees from the rectified axis."""
    pl, pr = correspondences(cam_l, cam_r, R, T, seed=4)
    img_l = np.zeros(cam_l.size[::-1], np.uint8)
    img_r = np.zeros(cam_r.size[::-1], np.uint8)
    rect = rectify_pair(img_l, img_r, cam_l, cam_r, R, T, target="longlat", alpha=1.0, points_left=pl,
                        points_right=pr)
    assert rect.target == "longlat" and rect.Q is None and rect.model == "model"
    w, h = rect.size
    assert np.isclose(rect.P1[0, 0], 0.5 * w / (0.5 * np.pi)) or rect.P1[0, 0] < 0.5 * w / (0.5 * np.pi)
    rl, rr = rect.rectify_points(pl, pr)
    ok = np.all(np.isfinite(rl) & np.isfinite(rr), axis=1)
    assert ok.all()  # every ray has a longitude and a latitude
    assert np.abs(rl[:, 1] - rr[:, 1]).max() < 1e-9
    assert rect.quality["n"] == len(pl) and rect.quality["max_px"] < 1e-9
    # The field: columns at angle (u - cx) / f from the rectified axis, beyond 90 deg for the fisheyes.
    rays, _ = cam_l.pixels_to_rays(pl)
    behind = (rays @ rect.R1.T)[:, 2] < 0
    assert behind.any() == cam_l.wide
    # The maps name source pixels that rectify back to the rectified pixel (float32 maps).
    mx, my = rect.maps[0]
    g = np.random.default_rng(5).integers(0, [w, h], size=(400, 2))
    src = np.c_[mx[g[:, 1], g[:, 0]], my[g[:, 1], g[:, 0]]].astype(np.float64)
    on = cam_l.in_image(src)
    assert on.sum() > 40  # a pinhole camera fills 15 % of a 180-degree view
    back, _ = rectify_points(src[on], src[on], cam_l, cam_l, rect.R1, rect.R1, rect.P1, rect.P1, target="longlat")
    assert np.abs(back - g[on]).max() < 1e-3


def test_bad_target():
    with pytest.raises(InputError, match="target: expected one of"):
        rectify_pair(np.zeros((512, 512)), np.zeros((512, 512)), DS_L, DS_R, R, T, target="cylinder")
