"""Issue 9: bad input gives one clear InputError naming the file (and line), never a crash.

As far as the library goes today (there is no CLI for most of it yet): matches files, cameras,
rig configuration and calibration YAML, images for detect_and_match. Bugs found are kept as
strict xfails so that fixing them shows up (all six found so far are fixed).
"""

import os
import re
import zipfile

import cv2
import numpy as np
import pytest

from stereo_ro import InputError
from stereo_ro.camera import Camera
from stereo_ro.config import load_rig_config
from stereo_ro.features import Matches, detect_and_match, load_matches, save_matches
from stereo_ro.io import (
    read_calibration,
    read_extrinsics,
    write_extrinsics,
    write_intrinsics,
)
from stereo_ro.solver import relative_orientation

K = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
SIZE = (640, 480)
CAM = Camera(K, [-0.1, 0.01, 0.0, 0.0], SIZE)


def _pixels(n=12, seed=0):
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(20, 620, n), rng.uniform(20, 460, n)]


def _good_matches(n=12):
    pl = _pixels(n, 0)
    return Matches(pl, pl + [5.0, 1.0], np.zeros(n))


def _raises_naming(path, call, pattern=None):
    with pytest.raises(InputError) as info:
        call()
    msg = str(info.value)
    assert str(path) in msg, msg
    assert "\n" not in msg, msg
    if pattern:
        assert re.search(pattern, msg), msg
    return msg


# ---------------------------------------------------------------------------
# Matches files


@pytest.mark.parametrize("name", ["matches.csv", "matches.txt", "matches.npz"])
def test_matches_missing(tmp_path, name):
    path = tmp_path / name
    _raises_naming(path, lambda: load_matches(path), "no such file")


def test_matches_folder_is_not_a_file(tmp_path):
    path = tmp_path / "matches.csv"
    path.mkdir()
    _raises_naming(path, lambda: load_matches(path))


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root can read a chmod 000 file")
@pytest.mark.parametrize("name", ["matches.csv", "matches.npz"])
def test_matches_unreadable(tmp_path, name):
    path = tmp_path / name
    save_matches(path, _good_matches())
    path.chmod(0)
    try:
        _raises_naming(path, lambda: load_matches(path))
    finally:
        path.chmod(0o644)


@pytest.mark.parametrize("name", ["matches.csv", "matches.txt", "matches.npz", "matches"])
def test_matches_zero_byte(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(b"")
    _raises_naming(path, lambda: load_matches(path))


@pytest.mark.parametrize("keep", [0.1, 0.5, 0.9])
def test_matches_truncated_npz(tmp_path, keep):
    good = tmp_path / "good.npz"
    save_matches(good, _good_matches())
    data = good.read_bytes()
    path = tmp_path / "truncated.npz"
    path.write_bytes(data[: int(len(data) * keep)])
    _raises_naming(path, lambda: load_matches(path), "not a readable .npz")


def test_matches_npz_with_wrong_arrays(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, a=np.zeros((6, 2)))
    _raises_naming(path, lambda: load_matches(path), "missing array")
    path = tmp_path / "shapes.npz"
    np.savez(path, points_left=np.zeros((6, 2)), points_right=np.zeros((5, 2)))
    _raises_naming(path, lambda: load_matches(path), r"must both be \(N, 2\)")
    path = tmp_path / "pickle.npz"
    np.savez(path, points_left=np.array([object()] * 12).reshape(6, 2), points_right=np.zeros((6, 2)))
    _raises_naming(path, lambda: load_matches(path), "not a readable .npz")
    path = tmp_path / "zip.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("points_left.npy", b"not an npy")
        z.writestr("points_right.npy", b"not an npy")
    _raises_naming(path, lambda: load_matches(path), "not a readable .npz")


@pytest.mark.parametrize("name", ["matches.csv", "matches.txt", "matches.npz", "matches.png"])
def test_matches_file_that_is_an_image(tmp_path, name):
    img = (np.random.default_rng(0).random((64, 80)) * 255).astype(np.uint8)
    path = tmp_path / name
    path.write_bytes(cv2.imencode(".png", img)[1].tobytes())
    _raises_naming(path, lambda: load_matches(path))


@pytest.mark.parametrize("value", ["nan", "NaN", "inf", "-inf", "1e400"])
@pytest.mark.parametrize("fmt", ["csv", "txt"])
def test_matches_nan_and_inf(tmp_path, value, fmt):
    rows = [[10 + i, 20 + i, 15 + i, 21 + i] for i in range(8)]
    rows[3][2] = value
    path = tmp_path / f"matches.{fmt}"
    if fmt == "csv":
        path.write_text("x_left,y_left,x_right,y_right\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    else:
        path.write_text("\n".join(" ".join(map(str, r)) for r in rows) + "\n")
    _raises_naming(path, lambda: load_matches(path), r"NaN or inf \(first: data row 4\)")


def test_matches_nan_in_npz(tmp_path):
    m = _good_matches()
    m.points_right[2, 1] = np.inf
    path = tmp_path / "matches.npz"
    save_matches(path, m)
    _raises_naming(path, lambda: load_matches(path), "NaN or inf")


def test_matches_non_numeric_and_wrong_columns(tmp_path):
    path = tmp_path / "matches.csv"
    path.write_text("x_left,y_left,x_right,y_right\n1,2,3,four\n")
    _raises_naming(path, lambda: load_matches(path), r"line 2: 'four' is not a number")
    path.write_text("x_left,y_left,x_right,y_right\n1,2,3\n")
    _raises_naming(path, lambda: load_matches(path), r"line 2: expected 4 columns")
    path.write_text("a,b,c,d\n1,2,3,4\n")
    _raises_naming(path, lambda: load_matches(path), r"line 1: header must name")
    path = tmp_path / "matches.txt"
    path.write_text("1 2 3 4\n1 2 3\n")
    _raises_naming(path, lambda: load_matches(path), r"line 2: expected 4 columns")


@pytest.mark.parametrize("n", [0, 1, 4])
@pytest.mark.parametrize("name", ["matches.csv", "matches.txt", "matches.npz"])
def test_matches_fewer_than_five(tmp_path, name, n):
    path = tmp_path / name
    save_matches(path, _good_matches(n))
    _raises_naming(path, lambda: load_matches(path))


def test_matches_all_identical_are_refused_by_the_solver(tmp_path):
    # The loader cannot know the rays are degenerate; the solver refuses them clearly.
    n = 10
    path = tmp_path / "matches.csv"
    save_matches(path, Matches(np.tile([[100.0, 120.0]], (n, 1)), np.tile([[110.0, 121.0]], (n, 1)), np.zeros(n)))
    m = load_matches(path)
    assert len(m) == n
    rays_l, _ = CAM.pixels_to_rays(m.points_left)
    rays_r, _ = CAM.pixels_to_rays(m.points_right)
    with pytest.raises(InputError, match="distinct"):
        relative_orientation(rays_l, rays_r, rng=0)
    # Four distinct pairs (and copies) are still too few.
    idx = np.arange(n) % 4
    pl, pr = _pixels(4)[idx], _pixels(4, 1)[idx]
    with pytest.raises(InputError, match="5 distinct"):
        relative_orientation(CAM.pixels_to_rays(pl)[0], CAM.pixels_to_rays(pr)[0], rng=0)


def test_matches_outside_the_image_are_accepted_where_the_model_is_defined(tmp_path):
    """Current behaviour, documented: neither load_matches (which knows no image size) nor
    Camera.pixels_to_rays checks the image bounds. Pixels outside the image are accepted wherever
    the camera model is invertible (an undistorted pinhole camera: everywhere in front), and their
    rays project back onto them; only where the distortion folds is there an InputError. Sensible:
    the rays are exact for the model, and a fold is where they would stop being so."""
    outside = np.array([[-50.0, -40.0], [700.0, 500.0], [-1.0, 240.0], [320.0, 10000.0], [5000.0, -3000.0]])
    path = tmp_path / "matches.csv"
    save_matches(path, Matches(outside, outside + 1.0, np.zeros(len(outside))))
    m = load_matches(path)
    np.testing.assert_array_equal(m.points_left, outside)
    cam = Camera(K, [], SIZE)
    rays, _ = cam.pixels_to_rays(m.points_left)
    np.testing.assert_allclose(cam.rays_to_pixels(rays), outside, atol=1e-6)
    # A distorted camera accepts pixels just outside the image (no fold there)...
    rays, _ = CAM.pixels_to_rays([[-5.0, -5.0], [650.0, 490.0]])
    assert np.all(np.isfinite(rays))
    # ...and one whose distortion folds refuses those past the fold, inside the image or not.
    folding = Camera([[300.0, 0, 320], [0, 300.0, 240], [0, 0, 1]], [-1.0, 0.0, 0.0, 0.0], SIZE)
    with pytest.raises(InputError, match="not invertible"):
        folding.pixels_to_rays([[5000.0, -3000.0]])


# ---------------------------------------------------------------------------
# Cameras


@pytest.mark.parametrize("fx, fy", [(-500.0, 500.0), (500.0, -500.0), (0.0, 500.0), (500.0, 0.0)])
def test_camera_non_positive_focal(fx, fy):
    with pytest.raises(InputError, match="focal lengths must be positive"):
        Camera([[fx, 0, 320], [0, fy, 240], [0, 0, 1]], [], SIZE)


def test_camera_singular_and_malformed_K():
    with pytest.raises(InputError, match="singular"):
        Camera([[1e-13, 0, 320], [0, 1.0, 240], [0, 0, 1]], [], SIZE)
    with pytest.raises(InputError, match=r"K: expected rows"):
        Camera([[500, 0, 320], [0, 500, 240], [0, 0, 0]], [], SIZE)
    with pytest.raises(InputError, match=r"K: expected shape \(3, 3\)"):
        Camera(np.eye(2), [], SIZE)
    with pytest.raises(InputError, match="K: not a numeric array"):
        Camera([["a", 0, 0], [0, 1, 0], [0, 0, 1]], [], SIZE)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", [(0, 0), (0, 2), (1, 2)])
def test_camera_nan_in_K(bad, where):
    k = np.array(K)
    k[where] = bad
    with pytest.raises(InputError, match="K: contains NaN or inf"):
        Camera(k, [], SIZE)


def test_camera_bad_distortion_and_size():
    with pytest.raises(InputError, match="dist: contains NaN or inf"):
        Camera(K, [np.nan, 0, 0, 0], SIZE)
    with pytest.raises(InputError, match="dist: the pinhole model takes"):
        Camera(K, [0.1, 0.2, 0.3], SIZE)
    with pytest.raises(InputError, match="dist: the fisheye model takes 4"):
        Camera(K, [0.1, 0.2, 0.3, 0.4, 0.5], SIZE, "fisheye")
    with pytest.raises(InputError, match="model: expected one of"):
        Camera(K, [], SIZE, "kb8")
    with pytest.raises(InputError, match=r"dist: the omni model takes 5 coefficients \(xi, k1, k2, p1, p2\), got 0"):
        Camera(K, [], SIZE, "omni")
    for size in [(0, 480), (-640, 480), (640.5, 480), (640,), (np.nan, 480), "640x480"]:
        with pytest.raises(InputError, match="size"):
            Camera(K, [], size)


def test_camera_infinite_size():
    with pytest.raises(InputError, match="size"):
        Camera(K, [], (float("inf"), 480))


@pytest.mark.parametrize("dist", [[-1.0, 0.0, 0.0, 0.0], [0.0, -2.0, 0.0, 0.0, 0.0], [-0.6, 0.1, 0.0, 0.0, -0.5]])
def test_distortion_that_folds_the_image(dist):
    cam = Camera([[300.0, 0, 320], [0, 300.0, 240], [0, 0, 1]], dist, SIZE)
    assert cam.valid_angle_deg < 60
    corners = np.array([[0.0, 0.0], [639.0, 0.0], [639.0, 479.0], [0.0, 479.0], [320.0, 240.0]])
    with pytest.raises(InputError, match="not invertible") as info:
        cam.pixels_to_rays(corners)
    assert "return_valid=True" in str(info.value)
    rays, _, valid = cam.pixels_to_rays(corners, return_valid=True)
    assert valid[-1] and not valid[:4].all()
    assert np.all(np.isnan(rays[~valid])) and np.all(np.isfinite(rays[valid]))


def test_pixels_with_nan_or_bad_shape():
    with pytest.raises(InputError):
        CAM.pixels_to_rays([[np.nan, 1.0]])
    with pytest.raises(InputError):
        CAM.pixels_to_rays([[1.0, 2.0, 3.0]])


# ---------------------------------------------------------------------------
# Rig configuration YAML

GOOD = "version: 1\nrig:\n  calibration: calib/intrinsics.yml\n  image_size: [640, 480]\n"


def _config(tmp_path, text):
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    return path


def _config_error(path, line, pattern):
    with pytest.raises(InputError) as info:
        load_rig_config(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}:{line}: "), msg
    assert "\n" not in msg, msg
    assert re.search(pattern, msg), msg


def test_config_good_loads(tmp_path):
    assert load_rig_config(_config(tmp_path, GOOD)).image_size == (640, 480)


@pytest.mark.parametrize("text, line, pattern", [
    ("version: 1\nrig:\n\tcalibration: a.yml\n", 3, r"malformed YAML .*'\\t'"),
    ("version: 1\nrig:\n  calibration: a.yml\n\t\n  image_size: [640, 480]\n", 4, "malformed YAML"),
    ("version: 1\nversion: 1\nrig:\n  calibration: a.yml\n", 2, r"version: repeated key \(first on line 1\)"),
    (GOOD + "  image_size: [320, 240]\n", 5, r"rig\.image_size: repeated key \(first on line 4\)"),
    (GOOD + "rig:\n  calibration: b.yml\n", 5, r"rig: repeated key"),
    (GOOD + "featurs:\n  ratio: 0.5\n", 5, r"featurs: unknown key \(did you mean 'features'\?\)"),
    (GOOD + "features:\n  ration: 0.5\n", 6, r"features\.ration: unknown key \(did you mean 'ratio'\?\)"),
    (GOOD + "features:\n  ratio: high\n", 6, r"features\.ratio: expected a number"),
    (GOOD + "features:\n  ratio: 1.5\n", 6, r"features\.ratio: expected a number in \(0\.0, 1\.0\]"),
    (GOOD + "features:\n  mutual: yes please\n", 6, r"features\.mutual: expected true or false"),
    (GOOD + "features:\n  max_features: 100.5\n", 6, r"features\.max_features: expected an integer"),
    (GOOD + "robust:\n  seed: true\n", 6, r"robust\.seed: expected an integer"),
    (GOOD + "robust:\n  threshold_px: .nan\n", 6, r"robust\.threshold_px: expected a number"),
    (GOOD + "output:\n  header: 1.2\n", 6, r"output\.header: expected one of '1\.0', '1\.2', got 1\.2"),
    (GOOD + "output:\n  formats: opencv\n", 6, r"output\.formats: expected a list"),
    (GOOD + "features: [sift]\n", 5, r"features: expected a mapping"),
    ("version: 1\nrig:\n  calibration: a.yml\n  image_size: 640x480\n", 4, r"rig\.image_size: expected \[width"),
    ("version: 2\nrig:\n  calibration: a.yml\n", 1, r"version: expected 1, got 2"),
    ("version: '1'\nrig:\n  calibration: a.yml\n", 1, r"version: expected 1, got '1'"),
    ("1: 2\n", 1, "keys must be plain strings"),
    ("version: 1\nrig:\n  calibration: [a.yml\n", 4, "malformed YAML"),
    ("- version: 1\n", 1, "expected a mapping of sections"),
    ("# only a comment\n", 1, "file is empty"),
    ("%YAML:1.0\nversion: 1\nrig:\n  calibration: a.yml\n", 1, "malformed YAML"),
])
def test_config_errors_name_file_and_line(tmp_path, text, line, pattern):
    _config_error(_config(tmp_path, text), line, pattern)


def test_config_yaml_1_2_header_is_accepted(tmp_path):
    # OpenCV 5's "%YAML 1.2" directive is valid YAML; OpenCV 4's "%YAML:1.0" is not (above).
    assert load_rig_config(_config(tmp_path, "%YAML 1.2\n---\n" + GOOD)).image_size == (640, 480)


@pytest.mark.parametrize("text", ["", "   \n\n"])
def test_config_empty_file(tmp_path, text):
    # Current behaviour (pinned by tests/test_config.py): a zero-byte or blank file is named,
    # without a line number ("rig.yaml: file is empty").
    path = _config(tmp_path, text)
    _raises_naming(path, lambda: load_rig_config(path), "file is empty")


def test_config_missing_and_binary(tmp_path):
    path = tmp_path / "nothere.yaml"
    _raises_naming(path, lambda: load_rig_config(path), "file not found")
    path = tmp_path / "rig.yaml"
    path.write_bytes(b"\xff\xfe\x00\x81garbage")
    _raises_naming(path, lambda: load_rig_config(path), "not a UTF-8")


def test_config_control_character_message_is_one_line(tmp_path):
    _config_error(_config(tmp_path, "\x1b"), 1, "malformed YAML")


def test_config_huge_integer(tmp_path):
    _config_error(_config(tmp_path, GOOD + "robust:\n  threshold_px: 1" + "0" * 400 + "\n"), 6,
                  r"robust\.threshold_px: expected")


def test_config_inline_camera_infinite_size(tmp_path):
    cam = "{K: [[500, 0, 320], [0, 500, 240], [0, 0, 1]], size: [%s, 480]}"
    text = f"version: 1\nrig:\n  left: {cam % '.inf'}\n  right: {cam % '640'}\n"
    _config_error(_config(tmp_path, text), 3, r"rig\.left: .*size")


@pytest.mark.parametrize("camera, pattern", [
    ("{K: [[-500, 0, 320], [0, 500, 240], [0, 0, 1]], size: [640, 480]}", "focal lengths must be positive"),
    ("{K: [[500, 0, 320], [0, 500, 240], [0, 0, 1]], size: [640, 480], dist: [.nan, 0, 0, 0]}", "NaN or inf"),
    ("{K: [[.nan, 0, 320], [0, 500, 240], [0, 0, 1]], size: [640, 480]}", "K: contains NaN or inf"),
    ("{K: [[500, 0, 320], [0, 500, 240]], size: [640, 480]}", r"K: expected shape"),
    ("{K: [[500, 0, 320], [0, 500, 240], [0, 0, 1]], size: [640, 480], lens: wide}", r"expected \{K"),
])
def test_config_inline_camera_errors(tmp_path, camera, pattern):
    good = "{K: [[500, 0, 320], [0, 500, 240], [0, 0, 1]], size: [640, 480]}"
    text = f"version: 1\nrig:\n  left: {camera}\n  right: {good}\n"
    _config_error(_config(tmp_path, text), 3, r"rig\.left: .*" + pattern)


# ---------------------------------------------------------------------------
# Calibration files: both OpenCV headers, files of the wrong kind


@pytest.mark.parametrize("header", ["1.0", "1.2"])
def test_calibration_both_headers_read_and_wrong_kind_refused(tmp_path, header):
    intr = tmp_path / f"intrinsics_{header}.yml"
    write_intrinsics(intr, CAM, CAM, header=header)
    cal = read_calibration(intr)
    np.testing.assert_allclose(cal.left.K, CAM.K)
    # An intrinsics file where an extrinsics file is expected: named, and says what is missing.
    _raises_naming(intr, lambda: read_extrinsics(intr), r"not an extrinsics file \(no R or T\)")
    # An extrinsics-only file where cameras are expected.
    ext = tmp_path / f"extrinsics_{header}.yml"
    write_extrinsics(ext, (np.eye(3), np.array([-1.0, 0.0, 0.0])), CAM, CAM, header=header)
    assert read_extrinsics(ext).T.shape == (3,)
    _raises_naming(ext, lambda: read_calibration(ext), "no camera in the file")


def test_calibration_wrong_kind_through_the_rig_config(tmp_path):
    ext = tmp_path / "extrinsics.yml"
    write_extrinsics(ext, (np.eye(3), np.array([-1.0, 0.0, 0.0])), CAM, CAM)
    cfg = load_rig_config(_config(tmp_path, "version: 1\nrig:\n  calibration: extrinsics.yml\n"))
    _raises_naming(ext, cfg.load_calibration, "no camera in the file")
    missing = tmp_path / "none.yml"
    cfg = load_rig_config(_config(tmp_path, "version: 1\nrig:\n  calibration: none.yml\n"))
    _raises_naming(missing, cfg.load_calibration, "file not found")


@pytest.mark.parametrize("text", ["", "%YAML:1.0\n", "%YAML:1.0\n---\nM1: [1, 2\n", "%YAML 1.2\n---\nfoo: 1\n",
                                  "\tM1: 1\n", "M1: 1\nM1: 2\n"])
def test_calibration_bad_yaml(tmp_path, text):
    path = tmp_path / "calib.yml"
    path.write_text(text)
    _raises_naming(path, lambda: read_calibration(path, size=SIZE))


# ---------------------------------------------------------------------------
# Images for detect_and_match


@pytest.fixture
def good_image(tmp_path):
    img = (np.random.default_rng(0).random((120, 160)) * 255).astype(np.uint8)
    path = tmp_path / "good.png"
    cv2.imwrite(str(path), img)
    return path


@pytest.mark.parametrize("kind", ["missing", "zero_byte", "text", "truncated_png", "truncated_jpg", "folder"])
@pytest.mark.parametrize("side", ["left", "right"])
def test_detect_and_match_bad_image_files(tmp_path, good_image, kind, side):
    img = cv2.imread(str(good_image), cv2.IMREAD_UNCHANGED)
    path = tmp_path / f"bad_{kind}.{'jpg' if kind.endswith('jpg') else 'png'}"
    if kind == "zero_byte":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("x_left,y_left,x_right,y_right\n1,2,3,4\n")
    elif kind == "truncated_png":
        path.write_bytes(good_image.read_bytes()[:200])
    elif kind == "truncated_jpg":
        path.write_bytes(cv2.imencode(".jpg", img)[1].tobytes()[:300])
    elif kind == "folder":
        path.mkdir()
    args = (path, good_image) if side == "left" else (good_image, path)
    msg = _raises_naming(path, lambda: detect_and_match(*args))
    assert msg.startswith(f"img_{side}: ")


def test_detect_and_match_tiny_image(tmp_path, good_image):
    path = tmp_path / "tiny.png"
    cv2.imwrite(str(path), np.zeros((4, 4), np.uint8))
    with pytest.raises(InputError, match=r"img_left: expected a \(h, w\)"):
        detect_and_match(path, good_image)
