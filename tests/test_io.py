"""Calibration files: OpenCV FileStorage (both headers), ROS camera_info, Kalibr, JSON; atomic writes; bad files."""

import json
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from shared_data import CHESSBOARD, needs_chessboard

from stereo_ro import Camera, InputError, relative_orientation
from stereo_ro.geometry import rotation_angle
from stereo_ro.io import (Calibration, detect_format, read_calibration, read_extrinsics, read_filestorage,
                          read_json, read_kalibr, read_opencv_cameras, read_ros_camera_info, read_ros_pair,
                          rectify, write_extrinsics, write_intrinsics, write_json, write_kalibr,
                          write_ros_camera_info)
from stereo_ro.io import _common, opencv_yaml
from stereo_ro.scene import make_scene

SIZE = (640, 512)  # the chessboard rig's images


def _K(f, cx, cy, fy=None):
    return np.array([[f, 0.0, cx], [0.0, f if fy is None else fy, cy], [0.0, 0.0, 1.0]])


CAM_L = Camera(_K(520.0, 318.0, 251.0, 521.0), [-0.06, 0.1, 1e-4, -2e-3, -0.05], SIZE)
CAM_R = Camera(_K(519.0, 326.0, 260.0, 520.5), [-0.07, 0.17, -3e-4, 1e-5, -0.12], SIZE)
CAM_L8 = Camera(_K(700.0, 400.0, 300.0), [-0.2, 0.05, 1e-3, 2e-4, 0.01, 0.1, -0.02, 0.003], (800, 600))
CAM_R8 = Camera(_K(710.0, 405.0, 296.0), [-0.21, 0.04, -1e-3, 1e-4, 0.0, 0.12, -0.01, 0.0], (800, 600))
FISH_L = Camera(_K(300.0, 320.0, 240.0), [0.01, -0.02, 0.003, -0.001], (640, 480), "fisheye")
FISH_R = Camera(_K(302.0, 322.0, 238.0), [0.02, -0.01, 0.001, 0.0], (640, 480), "fisheye")
CAM_L4 = Camera(_K(458.0, 367.0, 248.0, 457.0), [-0.28, 0.07, 2e-4, 1.8e-5], (752, 480))
CAM_R4 = Camera(_K(457.6, 379.9, 255.2, 456.1), [-0.28, 0.07, -1e-4, -5e-5], (752, 480))
# A rig with the right camera 120 mm to the right (+x) of the left, turned by about 2 degrees.
R_RIG = cv2.Rodrigues(np.array([0.01, -0.03, 0.005]))[0]
C_RIGHT_MM = np.array([120.0, 1.5, -2.0])  # right centre in left coordinates
T_RIG_MM = -R_RIG @ C_RIGHT_MM


def _header(path):
    return Path(path).read_text().splitlines()[0]


def _same_camera(a, b, tol=1e-12):
    assert a.model == b.model and a.size == b.size
    np.testing.assert_allclose(a.K, b.K, rtol=0, atol=tol)
    n = max(a.dist.size, b.dist.size)
    np.testing.assert_allclose(np.r_[a.dist, np.zeros(n - a.dist.size)], np.r_[b.dist, np.zeros(n - b.dist.size)],
                               rtol=0, atol=tol)


@pytest.fixture(scope="module")
def solution():
    s = make_scene("sideways", n=80, sigma_px=0.5, rng=4)
    ro = relative_orientation(s.rays_left, s.rays_right, ray_jacobian_left=s.ray_jacobian_left,
                              ray_jacobian_right=s.ray_jacobian_right, sigma_left=0.5, sigma_right=0.5, rng=0)
    cams = (Camera(s.K_left, np.zeros(5), s.size_left), Camera(s.K_right, np.zeros(5), s.size_right))
    return ro, cams


def _robust_like(ro):
    """The attributes of a RobustResult that the writer uses, around a RelativeOrientation."""
    return SimpleNamespace(R=ro.R, t=ro.t, q=ro.q, inliers=np.ones(len(ro.residuals), bool), sigma_px=0.5,
                           rotation_sigma_deg=ro.rotation_sigma_deg, baseline_sigma_deg=ro.baseline_sigma_deg,
                           rms_px=ro.rms_px, solution=ro, status="ok")


# ---------------------------------------------------------------------------
# extrinsics.yml through cv2.FileStorage


@pytest.mark.parametrize("header, first_line", [("1.0", "%YAML:1.0"), ("1.2", "%YAML 1.2")])
def test_extrinsics_round_trip_both_headers(tmp_path, solution, header, first_line):
    ro, (cl, cr) = solution
    path = tmp_path / "extrinsics.yml"
    written = write_extrinsics(path, _robust_like(ro), cl, cr, header=header)
    assert _header(path) == first_line
    text = path.read_text()
    assert "# stereo_ro extrinsics. Convention: X_right = R * X_left + T" in text
    # Plain cv2.FileStorage reads every key (no stereo_ro reader involved).
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    for key in ("R", "T", "E", "F", "R1", "R2", "P1", "P2", "Q", "q", "baseline_unit", "covariance"):
        assert fs.getNode(key).mat() is not None, key
    assert fs.getNode("T_units").string() == "unit"
    assert int(fs.getNode("inliers").real()) == len(ro.residuals)
    assert fs.getNode("opencv_version").string() == cv2.__version__
    fs.release()
    ext = read_extrinsics(path)
    np.testing.assert_allclose(ext.R, ro.R, atol=1e-15)
    np.testing.assert_allclose(ext.T, ro.t, atol=1e-15)
    assert ext.T_units == "unit" and abs(np.linalg.norm(ext.T) - 1) < 1e-12
    f = ext.fields
    np.testing.assert_allclose(f["q"].ravel(), ro.q, atol=1e-12)
    assert f["q"][0, 0] >= 0
    np.testing.assert_allclose(f["baseline_unit"].ravel(), ro.baseline, atol=1e-12)
    np.testing.assert_allclose(f["covariance"], ro.covariance, rtol=1e-15)
    assert f["rotation_sigma_deg"] == pytest.approx(ro.rotation_sigma_deg, rel=1e-15)
    assert f["baseline_sigma_deg"] == pytest.approx(ro.baseline_sigma_deg, rel=1e-15)
    assert f["rms_px"] == pytest.approx(ro.rms_px, rel=1e-15)
    assert f["status"] == "ok" and f["stereo_ro_version"] == "0.1.0"
    # E = [T]x R is the essential matrix of the pose; F is E in pixels.
    E = f["E"]
    s = make_scene("sideways", n=80, sigma_px=0.0, rng=4)
    e = np.einsum("ni,ij,nj->n", s.rays_right, E, s.rays_left)
    assert np.abs(e).max() < 5e-3
    x_l = np.c_[s.pixels_left, np.ones(len(e))]
    x_r = np.c_[s.pixels_right, np.ones(len(e))]
    lines = x_l @ f["F"].T  # epipolar lines in the right image
    dist_px = np.einsum("ni,ni->n", x_r, lines) / np.linalg.norm(lines[:, :2], axis=1)
    assert np.abs(dist_px).max() < 2.0
    for key in ("R1", "R2", "P1", "P2", "Q"):
        np.testing.assert_allclose(f[key], written[key], rtol=1e-15)


def test_extrinsics_from_relative_orientation(tmp_path, solution):
    ro, (cl, cr) = solution
    write_extrinsics(tmp_path / "e.yml", ro, cl, cr, baseline_mm=250.0, method="horn test")
    f = read_extrinsics(tmp_path / "e.yml")
    assert f.fields["inliers"] == len(ro.residuals) and f.fields["method"] == "horn test"
    assert "status" not in f.fields and f.T_units == "mm"
    np.testing.assert_allclose(np.linalg.norm(f.T), 250.0, rtol=1e-14)


def test_filestorage_json_is_read_through_filestorage(tmp_path):
    path = tmp_path / "intrinsics.json"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_JSON)
    fs.write("camera_matrix", CAM_L.K)
    fs.write("distortion_coefficients", CAM_L.dist)
    fs.write("image_width", CAM_L.width)
    fs.write("image_height", CAM_L.height)
    fs.release()
    assert detect_format(path) == "opencv"
    _same_camera(read_calibration(path).left, CAM_L)


def test_extrinsics_metric_baseline(tmp_path):
    t = T_RIG_MM / np.linalg.norm(T_RIG_MM)
    path = tmp_path / "extrinsics.yml"
    write_extrinsics(path, (R_RIG, t), CAM_L, CAM_R, baseline_mm=120.0)
    ext = read_extrinsics(path)
    assert ext.T_units == "mm"
    np.testing.assert_allclose(ext.T, 120.0 * t, atol=1e-12)
    # P2 and Q are what cv2.stereoRectify gives for the metric T and the left image size.
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(CAM_L.K, CAM_L.dist, CAM_R.K, CAM_R.dist, SIZE, R_RIG,
                                                120.0 * t.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY)
    for key, ref in (("R1", R1), ("R2", R2), ("P1", P1), ("P2", P2), ("Q", Q)):
        np.testing.assert_allclose(ext.fields[key], ref, rtol=1e-12, atol=1e-12)
    # Right camera at +x: Tx = P2[0, 3] = -fx' * B, B = 120 mm along the rectified x axis.
    assert P2[0, 3] == pytest.approx(-P2[0, 0] * 120.0, rel=1e-12)
    Tx = np.cross(np.eye(3), 120.0 * t)  # rows e_i x T, so Tx @ v = T x v: [T]x
    np.testing.assert_allclose(ext.fields["E"], Tx @ R_RIG, atol=1e-12)  # cv2.stereoCalibrate's E
    assert ext.fields["rectified_width"] == SIZE[0] and ext.fields["rectified_height"] == SIZE[1]


def test_extrinsics_fisheye_and_mixed_models(tmp_path):
    t = np.array([-1.0, 0.0, 0.0])
    write_extrinsics(tmp_path / "fish.yml", (np.eye(3), t), FISH_L, FISH_R, baseline_mm=80.0)
    f = read_extrinsics(tmp_path / "fish.yml").fields
    assert f["rectification"] == "fisheye" and f["P2"][0, 3] == pytest.approx(-80.0 * f["P2"][0, 0], rel=1e-9)
    write_extrinsics(tmp_path / "mixed.yml", (np.eye(3), t), CAM_L, FISH_R)
    f = read_extrinsics(tmp_path / "mixed.yml").fields
    assert f["rectification"] == "none" and "P2" not in f


def test_extrinsics_different_image_sizes_use_left_size(tmp_path):
    small = Camera(_K(400.0, 200.0, 150.0), np.zeros(5), (400, 300))
    write_extrinsics(tmp_path / "e.yml", (R_RIG, T_RIG_MM), CAM_L, small)
    f = read_extrinsics(tmp_path / "e.yml").fields
    assert (f["rectified_width"], f["rectified_height"]) == SIZE
    assert (f["image_width2"], f["image_height2"]) == (400, 300)


def test_extrinsics_refuses_bad_input(tmp_path):
    with pytest.raises(InputError, match="no baseline direction"):
        write_extrinsics(tmp_path / "e.yml", (np.eye(3), np.full(3, np.nan)), CAM_L, CAM_R)
    with pytest.raises(InputError, match="header"):
        write_extrinsics(tmp_path / "e.yml", (np.eye(3), [1.0, 0, 0]), CAM_L, CAM_R, header="2.0")
    with pytest.raises(InputError, match="baseline_mm"):
        write_extrinsics(tmp_path / "e.yml", (np.eye(3), [1.0, 0, 0]), CAM_L, CAM_R, baseline_mm=-1.0)
    with pytest.raises(InputError, match=r"\.yml"):
        write_extrinsics(tmp_path / "e.txt", (np.eye(3), [1.0, 0, 0]), CAM_L, CAM_R)
    with pytest.raises(InputError, match="does not exist"):
        write_extrinsics(tmp_path / "nowhere" / "e.yml", (np.eye(3), [1.0, 0, 0]), CAM_L, CAM_R)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("header", ["1.0", "1.2"])
@pytest.mark.parametrize("left, right", [(CAM_L, CAM_R), (CAM_L8, CAM_R8), (FISH_L, FISH_R)])
def test_intrinsics_round_trip(tmp_path, header, left, right):
    path = tmp_path / "intrinsics.yml"
    write_intrinsics(path, left, right, header=header)
    assert _header(path) == ("%YAML:1.0" if header == "1.0" else "%YAML 1.2")
    a, b, ext = read_opencv_cameras(path)
    _same_camera(a, left)
    _same_camera(b, right)
    assert ext is None
    c = read_calibration(path)
    assert c.format == "opencv" and c.R is None
    _same_camera(c.right, right)


@pytest.mark.parametrize("header", ["1.0", "1.2"])
@pytest.mark.parametrize("fisheye", [False, True])
def test_opencv_single_camera_calibration_output(tmp_path, header, fisheye):
    """The layout of OpenCV's camera calibration sample (camera_matrix, distortion_coefficients, image_*)."""
    cam = FISH_L if fisheye else CAM_L8
    path = tmp_path / "camera.yml"
    fs = cv2.FileStorage(str(path), opencv_yaml.HEADERS[header])
    fs.write("calibration_time", "Sun Dec 13 07:00:00 2026")
    fs.write("nr_of_frames", 25)
    fs.write("image_width", cam.width)
    fs.write("image_height", cam.height)
    fs.write("board_width", 9)
    fs.write("board_height", 6)
    fs.write("square_size", 24.0)
    fs.write("fisheye_model", int(fisheye))
    fs.write("camera_matrix", cam.K)
    fs.write("distortion_coefficients", cam.dist.reshape(-1, 1))
    fs.write("avg_reprojection_error", 0.15)
    fs.release()
    c = read_calibration(path)
    assert c.format == "opencv" and c.right is None
    _same_camera(c.left, cam)


# ---------------------------------------------------------------------------
# The chessboard rig's real files


@needs_chessboard
def test_reference_calibration_convention():
    """README: the right camera sits at -x of the left one, so T_x > 0 with X_right = R X_left + T."""
    path = CHESSBOARD / "reference_calibration.yml"
    assert _header(path) == "%YAML 1.2" and detect_format(path) == "opencv"
    c = read_calibration(path, size=SIZE)
    assert c.T[0] > 0
    np.testing.assert_allclose(c.T, [91.61, -2.47, 12.97], atol=0.01)
    assert np.rad2deg(rotation_angle(c.R, np.eye(3))) == pytest.approx(3.97, abs=0.01)
    assert c.T_units is None  # the file does not say (the board's millimetres)
    assert c.left.dist.size == 5 and c.right.dist.size == 5
    assert c.left.fx == pytest.approx(519.40, abs=0.01) and c.right.cx == pytest.approx(326.38, abs=0.01)
    assert c.extra["rms"].item() == pytest.approx(0.178, abs=1e-3)
    # The right camera's centre in left coordinates, -R^T T, lies at -x.
    assert (-c.R.T @ c.T)[0] < 0


@needs_chessboard
def test_author_files():
    a, b, ext = read_opencv_cameras(CHESSBOARD / "author_intrinsics.yml", size=SIZE)
    assert _header(CHESSBOARD / "author_intrinsics.yml") == "%YAML:1.0"
    assert a.dist.size == 14 and b.dist.size == 14 and ext is None  # rational model, stored with 14
    assert a.fx == pytest.approx(518.05, abs=0.01) and a.fx == a.fy
    e = read_extrinsics(CHESSBOARD / "author_extrinsics.yml")
    assert e.T[0] > 0 and e.T_units is None
    ref = read_calibration(CHESSBOARD / "reference_calibration.yml", size=SIZE)
    # README: the author's extrinsics differ from the reference by 0.32 deg / 0.45 deg.
    assert np.rad2deg(rotation_angle(e.R, ref.R)) == pytest.approx(0.32, abs=0.02)
    cos = e.T @ ref.T / np.linalg.norm(e.T) / np.linalg.norm(ref.T)
    assert np.rad2deg(np.arccos(cos)) == pytest.approx(0.45, abs=0.03)
    # The author's R1, R2 (stereo_calib, same convention) are what rectify gives for their R, T.
    rect = rectify(a, b, e.R, e.T)
    np.testing.assert_allclose(rect["R1"], e.fields["R1"], atol=1e-9)
    np.testing.assert_allclose(rect["R2"], e.fields["R2"], atol=1e-9)
    P2 = e.fields["P2"]
    assert P2[0, 3] / P2[0, 0] == pytest.approx(rect["P2"][0, 3] / rect["P2"][0, 0], rel=1e-9)


@needs_chessboard
def test_chessboard_files_need_a_size_and_say_so():
    with pytest.raises(InputError, match=r"author_intrinsics\.yml: M1 has no image size.*size="):
        read_calibration(CHESSBOARD / "author_intrinsics.yml")
    with pytest.raises(InputError, match=r"author_intrinsics\.yml: not an extrinsics file"):
        read_extrinsics(CHESSBOARD / "author_intrinsics.yml")
    with pytest.raises(InputError, match=r"author_extrinsics\.yml: no camera"):
        read_calibration(CHESSBOARD / "author_extrinsics.yml", size=SIZE)


@needs_chessboard
def test_chessboard_through_every_format(tmp_path):
    """The reference calibration written as extrinsics.yml, ROS, Kalibr and JSON and read back."""
    ref = read_calibration(CHESSBOARD / "reference_calibration.yml", size=SIZE)
    ref.T_units = "mm"  # README: 24 mm squares
    B = float(np.linalg.norm(ref.T))
    write_extrinsics(tmp_path / "extrinsics.yml", (ref.R, ref.T), ref.left, ref.right, baseline_mm=B)
    e = read_extrinsics(tmp_path / "extrinsics.yml")
    np.testing.assert_allclose(e.T, ref.T, atol=1e-12)
    write_ros_camera_info(tmp_path / "left.yaml", tmp_path / "right.yaml", ref)
    ros = read_ros_pair(tmp_path / "left.yaml", tmp_path / "right.yaml")
    assert ros.T_units == "m"
    np.testing.assert_allclose(ros.T_in("mm"), ref.T, atol=1e-9)
    np.testing.assert_allclose(ros.R, ref.R, atol=1e-12)
    write_json(tmp_path / "rig.json", ref)
    js = read_json(tmp_path / "rig.json")
    np.testing.assert_allclose(js.T, ref.T, atol=0)
    # Kalibr's radtan has no k3: the 5-coefficient reference cannot be written without loss.
    with pytest.raises(InputError, match="k3"):
        write_kalibr(tmp_path / "camchain.yaml", ref)
    assert not (tmp_path / "camchain.yaml").exists()


# ---------------------------------------------------------------------------
# ROS camera_info


@pytest.mark.parametrize("left, right, model", [(CAM_L, CAM_R, "plumb_bob"), (CAM_L8, CAM_R8, "rational_polynomial"),
                                                (FISH_L, FISH_R, "equidistant")])
def test_ros_round_trip(tmp_path, left, right, model):
    c = Calibration(left, right, R_RIG, T_RIG_MM, "mm")
    pl, pr = tmp_path / "left.yaml", tmp_path / "right.yaml"
    write_ros_camera_info(pl, pr, c)
    assert detect_format(pl) == "ros" and detect_format(pr) == "ros"
    info = read_ros_camera_info(pr)
    assert info.name == "right" and info.T_units == "m"
    _same_camera(info.camera, right)
    assert f"distortion_model: {model}" in pr.read_text()
    # Right camera at +x: Tx = -fx' * B with B in metres.
    B_rect_m = -(info.R_rect @ T_RIG_MM)[0] / 1000.0
    assert info.P[0, 3] == pytest.approx(-info.P[0, 0] * B_rect_m, rel=1e-9)
    assert info.P[0, 3] < 0
    pair = read_ros_pair(pl, pr)
    _same_camera(pair.left, left)
    _same_camera(pair.right, right)
    np.testing.assert_allclose(pair.R, R_RIG, atol=1e-12)
    np.testing.assert_allclose(pair.T_in("mm"), T_RIG_MM, atol=1e-9)
    single = read_calibration(pl)
    assert single.format == "ros" and single.right is None
    _same_camera(single.left, left)


def test_metric_formats_need_known_units(tmp_path):
    c = Calibration(CAM_L4, CAM_R4, R_RIG, T_RIG_MM, None)  # e.g. an OpenCV file that does not say
    with pytest.raises(InputError, match=r"l\.yaml: the units of T are not known"):
        write_ros_camera_info(tmp_path / "l.yaml", tmp_path / "r.yaml", c)
    with pytest.raises(InputError, match=r"k\.yaml: the units of T are not known"):
        write_kalibr(tmp_path / "k.yaml", c)
    assert list(tmp_path.iterdir()) == []


def test_ros_and_kalibr_refuse_a_unit_baseline(tmp_path):
    """Their readers take T as metres (and ignore stereo_ro_T_units): |T| = 1 would be read as 1 m."""
    t = T_RIG_MM / np.linalg.norm(T_RIG_MM)
    c = Calibration(CAM_L4, CAM_R4, R_RIG, t, "unit")
    for write, paths in ((write_ros_camera_info, ("l.yaml", "r.yaml")), (write_kalibr, ("k.yaml",))):
        with pytest.raises(InputError, match=r"needs a metric baseline .*--baseline 120mm"):
            write(*[tmp_path / p for p in paths], c)
    assert list(tmp_path.iterdir()) == []


def test_ros_unit_baseline_files_of_earlier_versions_are_read(tmp_path):
    """Files written before the refusal carry stereo_ro_T_units: unit, which the reader honours."""
    t = T_RIG_MM / np.linalg.norm(T_RIG_MM)
    write_ros_camera_info(tmp_path / "l.yaml", tmp_path / "r.yaml", Calibration(CAM_L, CAM_R, R_RIG, T_RIG_MM, "mm"))
    for name in ("l.yaml", "r.yaml"):  # as stereo_ro 0.x wrote a unit baseline
        text = (tmp_path / name).read_text()
        (tmp_path / name).write_text(text + "stereo_ro_T_units: unit\n")
    pair = read_ros_pair(tmp_path / "l.yaml", tmp_path / "r.yaml")
    assert pair.T_units == "unit"
    np.testing.assert_allclose(pair.T / np.linalg.norm(pair.T), t, atol=1e-12)
    with pytest.raises(InputError, match="'unit' to 'mm'"):
        pair.T_in("mm")


ROS_TEXT = """image_width: 752
image_height: 480
camera_name: narrow_stereo/left
camera_matrix:
  rows: 3
  cols: 3
  data: [458.654, 0, 367.215, 0, 457.296, 248.375, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [458.654, 0, 367.215, 0, 0, 457.296, 248.375, 0, 0, 0, 1, 0]
"""


@pytest.mark.parametrize("header", ["", "%YAML:1.0\n", "%YAML 1.2\n---\n", "%YAML:1.0\n---\n"])
def test_ros_file_headers(tmp_path, header):
    """A hand-written ROS file (camera_calibration_parsers' layout) without a header or with either."""
    path = tmp_path / "left.yaml"
    path.write_text(header + ROS_TEXT)
    info = read_ros_camera_info(path)
    assert info.camera.size == (752, 480) and info.camera.fx == 458.654 and info.camera.dist.size == 5
    assert info.name == "narrow_stereo/left"


# ---------------------------------------------------------------------------
# Kalibr camchain


@pytest.mark.parametrize("left, right", [(CAM_L4, CAM_R4), (FISH_L, FISH_R)])
def test_kalibr_round_trip(tmp_path, left, right):
    path = tmp_path / "camchain.yaml"
    write_kalibr(path, Calibration(left, right, R_RIG, T_RIG_MM, "mm"))
    assert detect_format(path) == "kalibr"
    c = read_kalibr(path)
    assert c.format == "kalibr" and c.T_units == "m"
    _same_camera(c.left, left)
    _same_camera(c.right, right)
    np.testing.assert_allclose(c.R, R_RIG, atol=1e-15)
    np.testing.assert_allclose(c.T, T_RIG_MM / 1000.0, atol=1e-15)
    assert "distortion_model: " + ("equidistant" if left.model == "fisheye" else "radtan") in path.read_text()


def test_kalibr_single_camera(tmp_path):
    write_kalibr(tmp_path / "b.yaml", Calibration(CAM_L4))
    assert "cam_overlaps" not in (tmp_path / "b.yaml").read_text()
    c = read_calibration(tmp_path / "b.yaml")
    assert c.right is None and c.R is None


KALIBR_TEXT = """cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
  distortion_model: radtan
  intrinsics: [458.654, 457.296, 367.215, 248.375]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
cam1:
  T_cn_cnm1:
  - [0.9999972564778, 0.0023153057240, 0.0003439979882, -0.1100741012]
  - [-0.0023160293, 0.9999804, 0.0059077, 0.0003996]
  - [-0.0003303, -0.0059085, 0.9999825, -0.0008537]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [0]
  camera_model: pinhole
  distortion_coeffs: [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05]
  distortion_model: radtan
  intrinsics: [457.587, 456.134, 379.999, 255.238]
  resolution: [752, 480]
  rostopic: /cam1/image_raw
"""


def test_kalibr_hand_written(tmp_path):
    """EuRoC-like camchain: cam1 is 11 cm to the right of cam0, so T_x < 0."""
    path = tmp_path / "camchain-imucam.yaml"
    path.write_text(KALIBR_TEXT)
    c = read_calibration(path)
    assert c.format == "kalibr" and c.T[0] == pytest.approx(-0.1100741012)
    assert c.right.cx == 379.999 and c.right.dist.size == 4
    assert np.abs(c.R @ c.R.T - np.eye(3)).max() < 1e-5


# ---------------------------------------------------------------------------
# JSON


def test_json_round_trip(tmp_path, solution):
    ro, (cl, cr) = solution
    c = Calibration(cl, cr, ro.R, ro.t, "unit")
    write_json(tmp_path / "rig.json", c, extra={"covariance": ro.covariance, "rms_px": ro.rms_px,
                                                   "nan": float("nan")})
    data = json.loads((tmp_path / "rig.json").read_text())
    assert data["convention"].startswith("X_right = R * X_left + T") and data["extra"]["nan"] is None
    back = read_calibration(tmp_path / "rig.json")
    assert back.format == "json" and back.T_units == "unit"
    np.testing.assert_array_equal(back.R, ro.R)
    np.testing.assert_array_equal(back.T, ro.t)
    np.testing.assert_array_equal(np.array(back.extra["covariance"]), ro.covariance)
    _same_camera(back.left, cl, tol=0)
    _same_camera(back.right, cr, tol=0)
    write_json(tmp_path / "fish.json", Calibration(FISH_L))
    assert read_json(tmp_path / "fish.json").left.model == "fisheye"


# ---------------------------------------------------------------------------
# Atomic writes


def test_filestorage_write_failing_midway_leaves_no_partial_file(tmp_path, monkeypatch):
    path = tmp_path / "extrinsics.yml"
    write_extrinsics(path, (R_RIG, T_RIG_MM), CAM_L, CAM_R)
    before = path.read_bytes()
    calls = []
    real = opencv_yaml._fs_write

    def failing(fs, key, value):
        calls.append(key)
        if len(calls) >= 6:
            raise RuntimeError("disk full")
        real(fs, key, value)

    monkeypatch.setattr(opencv_yaml, "_fs_write", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        write_extrinsics(path, (np.eye(3), [1.0, 0, 0]), CAM_L, CAM_R, header="1.2")
    assert len(calls) == 6
    del calls[:]
    assert path.read_bytes() == before  # the old file, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["extrinsics.yml"]
    with pytest.raises(RuntimeError):
        write_intrinsics(tmp_path / "intrinsics.yml", CAM_L, CAM_R)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["extrinsics.yml"]


def test_text_write_failing_midway_leaves_no_partial_file(tmp_path, monkeypatch):
    c = Calibration(CAM_L4, CAM_R4, R_RIG, T_RIG_MM, "mm")
    write_kalibr(tmp_path / "camchain.yaml", c)
    before = (tmp_path / "camchain.yaml").read_bytes()

    def failing_fsync(fd):
        raise OSError("I/O error")

    monkeypatch.setattr(_common.os, "fsync", failing_fsync)
    with pytest.raises(OSError, match="I/O error"):
        write_kalibr(tmp_path / "camchain.yaml", Calibration(CAM_L4, CAM_R4, np.eye(3), [1.0, 0, 0], "m"))
    with pytest.raises(OSError):
        write_json(tmp_path / "rig.json", c)
    with pytest.raises(OSError):
        write_ros_camera_info(tmp_path / "l.yaml", tmp_path / "r.yaml", c)
    assert (tmp_path / "camchain.yaml").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["camchain.yaml"]


# ---------------------------------------------------------------------------
# Bad files: one line, naming the file


BAD_FILES = {
    "empty.yml": "",
    "blank.yml": "\n   \n",
    "broken_opencv.yml": "%YAML:1.0\n---\nR: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0.\n",
    "broken.yaml": "camera_matrix: {rows: 3, cols: 3, data: [1, 2\n",
    "list.yaml": "- 1\n- 2\n",
    "unrelated.yaml": "name: something\nvalues: [1, 2, 3]\n",
    "unrelated.json": '{"a": 1}\n',
    "broken.json": '{"format": "stereo_ro.calibration",\n',
    "ros_bad_model.yaml": ROS_TEXT.replace("plumb_bob", "kannala_brandt"),
    "ros_short_K.yaml": ROS_TEXT.replace("data: [458.654, 0, 367.215, 0, 457.296, 248.375, 0, 0, 1]",
                                         "data: [458.654, 0, 367.215]"),
    "ros_no_size.yaml": ROS_TEXT.replace("image_width: 752\n", ""),
    "kalibr_no_T.yaml": KALIBR_TEXT.replace("  T_cn_cnm1:\n", "  T_unused:\n"),
    "kalibr_omni.yaml": KALIBR_TEXT.replace("camera_model: pinhole", "camera_model: omni", 1),
    "opencv_no_camera.yml": "%YAML:1.0\n---\nrms: 0.5\n",
    "binary.yml": None,
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_files_raise_input_error_naming_the_file(tmp_path, name):
    path = tmp_path / name
    if BAD_FILES[name] is None:
        path.write_bytes(b"\xff\xfe\x00\x81garbage")
    else:
        path.write_text(BAD_FILES[name])
    with pytest.raises(InputError) as info:
        read_calibration(path, size=SIZE)
    msg = str(info.value)
    assert str(path) in msg and "\n" not in msg


def test_missing_and_wrong_kind(tmp_path):
    with pytest.raises(InputError, match=r"nothere\.yml: file not found"):
        read_calibration(tmp_path / "nothere.yml")
    with pytest.raises(InputError, match="not a regular file"):
        read_extrinsics(tmp_path)
    with pytest.raises(InputError, match="file not found"):
        read_extrinsics(tmp_path / "nothere.yml")
    (tmp_path / "ros.yaml").write_text(ROS_TEXT)
    (tmp_path / "kalibr.yaml").write_text(KALIBR_TEXT)
    with pytest.raises(InputError, match=r"kalibr\.yaml: not a ROS camera_info file \(it looks like Kalibr/OpenVINS camchain\)"):
        read_ros_camera_info(tmp_path / "kalibr.yaml")
    with pytest.raises(InputError, match=r"ros\.yaml: not a Kalibr camchain file"):
        read_kalibr(tmp_path / "ros.yaml")
    with pytest.raises(InputError, match="not a stereo_ro JSON"):
        read_json(tmp_path / "ros.yaml")
    write_intrinsics(tmp_path / "intrinsics.yml", CAM_L, CAM_R)
    with pytest.raises(InputError, match=r"intrinsics\.yml: not an extrinsics file \(no R or T\)"):
        read_extrinsics(tmp_path / "intrinsics.yml")
    # Not a rotation.
    fs = cv2.FileStorage(str(tmp_path / "skewed.yml"), opencv_yaml.HEADERS["1.0"])
    fs.write("R", 2 * np.eye(3))
    fs.write("T", np.ones((3, 1)))
    fs.release()
    with pytest.raises(InputError, match=r"skewed\.yml: R is not a rotation matrix"):
        read_extrinsics(tmp_path / "skewed.yml")
    assert read_filestorage(tmp_path / "intrinsics.yml")["model1"] == "pinhole"


def test_extrinsics_from_a_robust_result(tmp_path):
    from stereo_ro.camera import estimate_from_pixels

    s = make_scene("sideways", n=60, sigma_px=0.5, rng=7)
    cl, cr = Camera(s.K_left, np.zeros(5), s.size_left), Camera(s.K_right, np.zeros(5), s.size_right)
    out = estimate_from_pixels(s.pixels_left, s.pixels_right, cl, cr, rng=0, max_samples=200)
    write_extrinsics(tmp_path / "extrinsics.yml", out, cl, cr, baseline_mm=100.0)
    f = read_extrinsics(tmp_path / "extrinsics.yml")
    assert f.fields["status"] == out.status and f.fields["inliers"] == int(out.inliers.sum())
    assert f.fields["sigma_px"] == pytest.approx(out.sigma_px, rel=1e-15)
    np.testing.assert_allclose(f.fields["covariance"], out.solution.covariance, rtol=1e-15)
    np.testing.assert_allclose(f.T, 100.0 * out.t, rtol=1e-14)


def test_extrinsics_carry_the_rectification_quality(tmp_path):
    t = T_RIG_MM / np.linalg.norm(T_RIG_MM)
    path = tmp_path / "extrinsics.yml"
    quality = {"median_px": 0.042, "p95_px": 0.17, "n": 812}
    write_extrinsics(path, (R_RIG, t), CAM_L, CAM_R, rectification_quality=quality)
    ext = read_extrinsics(path)
    assert ext.fields["vertical_disparity_median_px"] == pytest.approx(0.042)
    assert ext.fields["vertical_disparity_p95_px"] == pytest.approx(0.17)
    assert ext.fields["vertical_disparity_matches"] == 812
    # Without it, no such keys.
    write_extrinsics(tmp_path / "plain.yml", (R_RIG, t), CAM_L, CAM_R)
    assert "vertical_disparity_median_px" not in read_extrinsics(tmp_path / "plain.yml").fields


@needs_chessboard
def test_convention_written_extrinsics_agree_with_stereo_calibrate(tmp_path):
    """stereo_ro's answer on the chessboard rig, written and read back, has the rotation and the
    direction and sign of T of the reference (cv2.stereoCalibrate with fixed intrinsics)."""
    from stereo_ro import estimate_from_pixels
    from stereo_ro.geometry import direction_angle

    ref = read_calibration(CHESSBOARD / "reference_calibration.yml", size=(640, 512))
    z = np.load(CHESSBOARD / "corners.npz")
    out = estimate_from_pixels(z["left"].reshape(-1, 2), z["right"].reshape(-1, 2), ref.left, ref.right, rng=0)
    path = tmp_path / "extrinsics.yml"
    write_extrinsics(path, out, ref.left, ref.right, baseline_mm=float(np.linalg.norm(ref.T)))
    ext = read_extrinsics(path)
    # The reference itself is uncertain by about 0.3 deg (rotation) and 0.5-1 deg (T direction).
    assert np.rad2deg(rotation_angle(ext.R, ref.R)) < 0.3
    assert np.rad2deg(direction_angle(ext.T, ref.T)) < 1.0
    assert np.array_equal(np.sign(ext.T), np.sign(ref.T))  # T_x > 0: the right camera at -x
    assert ext.T_units == "mm"


def test_atomic_writes_get_the_usual_file_mode(tmp_path):
    # mkstemp creates 0600 files; an atomically written file must look like one open() made.
    import os

    t = T_RIG_MM / np.linalg.norm(T_RIG_MM)
    path = tmp_path / "extrinsics.yml"
    write_extrinsics(path, (R_RIG, t), CAM_L, CAM_R)
    umask = os.umask(0)
    os.umask(umask)
    assert (path.stat().st_mode & 0o777) == (0o666 & ~umask)
