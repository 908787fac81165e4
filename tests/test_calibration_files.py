"""Every calibration format, read and solved from the command line: ``stereo-ro solve m.csv
--intrinsics F1 [--intrinsics F2] [--image-size WxH]`` must recover the rig's pose.

The files are written by hand in each tool's layout (``tests/calib_fixtures.py``) from EuRoC's
rig; the matches are projected through the file's own cameras with seeded 0.3 px noise, and the
pose must come back within 5 of the result's own predicted standard deviations (which must be
small: below 0.5 degree, as in test_cli.py; the fisheye rig's 190 px focal length gives
0.3 degree for the baseline direction), the metric baseline (``--baseline from-calibration``) within the
files' printed precision.
"""

import json

import numpy as np
import pytest
from click.testing import CliRunner

import calib_fixtures as fx
from stereo_ro.cli import main
from stereo_ro.errors import InputError
from stereo_ro.geometry import direction_angle, rotation_angle
from stereo_ro.io import read_calibration
from stereo_ro.io.registry import parse_file

PIN = (fx.CAM0, fx.CAM1)
FISH = (fx.FISH0, fx.FISH1)

# name, fixture writer, cameras, extra arguments, metric pose in the file
CASES = [
    ("opencv_stereo_calib", fx.opencv_stereo_calib, PIN, ["--image-size", "752x480"], False),
    ("opencv_stereo_calib_two_sizes", fx.opencv_stereo_calib, PIN, ["--image-size", "752x480"] * 2, False),
    ("opencv_single_x2", fx.opencv_single, PIN, [], False),
    ("opencv_tutorial_xml_x2", fx.opencv_tutorial_xml, PIN, [], False),
    ("opencv_json_T_units", fx.opencv_json_with_units, PIN, [], True),
    ("ros_pair", fx.ros_pair, PIN, [], True),
    ("kalibr_camchain", fx.kalibr_camchain, PIN, [], True),
    ("kalibr_imucam", fx.kalibr_imucam, PIN, [], True),
    ("openvins", fx.openvins, PIN, [], True),
    ("euroc_x2", fx.euroc, PIN, [], True),
    ("camodocal_x2", fx.camodocal_pair, PIN, [], False),
    ("vins_fusion", fx.vins_fusion, PIN, [], True),
    ("orbslam2", fx.orbslam2, PIN, [], True),
    ("orbslam3", fx.orbslam3, PIN, [], True),
    ("mrcal_x2", fx.mrcal_pair, PIN, [], True),
    ("colmap_text", fx.colmap_text, PIN, [], False),
    ("colmap_bin", fx.colmap_bin, PIN, [], False),
    ("colmap_rig_config", fx.colmap_rig, PIN, ["--image-size", "752x480"], "pose without unit"),
    ("kalibr_equidistant", fx.kalibr_camchain, FISH, [], True),
    ("ros_equidistant", lambda d, c: fx.ros_pair(d, c, model="equidistant"), FISH, [], True),
    ("camodocal_kannala_brandt_x2", fx.camodocal_pair, FISH, [], False),
    ("orbslam3_kannala_brandt8", fx.orbslam3, FISH, [], True),
    ("colmap_opencv_fisheye", fx.colmap_text, FISH, [], False),
    ("basalt_kb4", fx.basalt, FISH, [], True),
    ("kalibr_ds", fx.kalibr_camchain, (fx.DS0, fx.DS1), [], True),
    ("kalibr_eucm", fx.kalibr_camchain, (fx.EUCM0, fx.EUCM1), [], True),
    ("kalibr_omni_radtan", fx.kalibr_camchain, (fx.OMNI0, fx.OMNI1), [], True),
    ("basalt_ds", fx.basalt, (fx.DS0, fx.DS1), [], True),
    ("basalt_eucm", fx.basalt, (fx.EUCM0, fx.EUCM1), [], True),
    ("camodocal_mei_x2", fx.camodocal_pair, (fx.OMNI0, fx.OMNI1), [], False),
]


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _same(cam, ref, tol=1e-9):
    assert cam.model == ref.model and tuple(cam.size) == tuple(ref.size)
    np.testing.assert_allclose(cam.K, ref.K, atol=tol)
    d = np.r_[cam.dist, np.zeros(max(0, ref.dist.size - cam.dist.size))]
    np.testing.assert_allclose(d[:ref.dist.size], ref.dist, atol=tol)
    assert not np.any(d[ref.dist.size:])


@pytest.mark.parametrize("name, write, cams, extra, metric", CASES, ids=[c[0] for c in CASES])
def test_every_format_is_read_with_its_cameras_and_pose(tmp_path, name, write, cams, extra, metric):
    files = write(tmp_path, cams)
    size = fx.SIZE if "--image-size" in extra else None
    c = read_calibration(files, size=size)
    _same(c.left, cams[0])
    _same(c.right, cams[1])
    if metric == "pose without unit":  # COLMAP's rig: R and T, no unit
        assert c.T_units is None and c.T_source
        np.testing.assert_allclose(c.R, fx.R_TRUE, atol=1e-12)
        np.testing.assert_allclose(c.T, fx.T_TRUE, atol=1e-15)
    elif metric:
        assert c.T_units == "m" and c.T_source
        # float32 in ORB-SLAM3's Stereo.T_c1_c2, 12 digits elsewhere
        tol = 2e-7 if "orbslam3" in name else 1e-9
        np.testing.assert_allclose(c.R, fx.R_TRUE, atol=tol)
        np.testing.assert_allclose(c.T, fx.T_TRUE, atol=tol)
    else:
        assert c.R is None and c.T_source is None


@pytest.mark.parametrize("name, write, cams, extra, metric", CASES, ids=[c[0] for c in CASES])
def test_solve_recovers_the_pose_from_every_format(tmp_path, name, write, cams, extra, metric):
    files = write(tmp_path, cams)
    pl, pr = fx.project_matches(cams[0], cams[1], fx.R_TRUE, fx.T_TRUE, n=300, sigma_px=0.3,
                                seed=sum(map(ord, name)))
    fx.write_matches_csv(tmp_path / "m.csv", pl, pr)
    args = ["solve", tmp_path / "m.csv", "--out", tmp_path / "run", *extra]
    for f in files:
        args += ["--intrinsics", f]
    if metric is True:
        args += ["--baseline", "from-calibration"]
    r = run(*args)
    assert r.exit_code == 0, (r.output, r.stderr)
    res = json.loads((tmp_path / "run" / "result.json").read_text())
    assert res["status"] == "ok", res["message"]
    assert not res["calibration"]["shared_camera"] and not res["calibration"]["warnings"]
    rot = np.rad2deg(rotation_angle(np.asarray(res["R"]), fx.R_TRUE))
    base = np.rad2deg(direction_angle(np.asarray(res["t"]), fx.T_TRUE))
    assert res["rotation_sigma_deg"] < 0.5 and res["baseline_sigma_deg"] < 0.5, res
    assert rot < 5 * res["rotation_sigma_deg"], (rot, res["rotation_sigma_deg"])
    assert base < 5 * res["baseline_sigma_deg"], (base, res["baseline_sigma_deg"])
    if metric is True:
        assert res["baseline_mm"] == pytest.approx(fx.BASELINE_MM, rel=1e-5)
        assert res["baseline_source"] and "mm" in res["baseline_source"]
        assert f"baseline: {res['baseline_mm']:.6g} mm (" in r.output


def test_convention_euroc_T_BS_pair_gives_the_kalibr_camchain_pose():
    """EuRoC/ASL dataset paper (Burri et al. 2016), sensor.yaml: T_BS maps sensor coordinates into
    the body frame. inv(T_BS_cam1) T_BS_cam0 must be the dataset's own Kalibr camchain
    cam1/T_cn_cnm1 (Kalibr wiki: X_cn = T_cn_cnm1 X_cnm1): translation (-0.110074, 0.000399,
    -0.000853) m, the right camera 11 cm along +x of the left."""
    np.testing.assert_allclose(fx.T_TRUE, fx.EUROC_T_CN_CNM1_T, atol=2e-6)
    assert fx.T_TRUE[0] < 0


def test_convention_ros_pair_single_camera_is_used_for_both_views_with_a_warning(tmp_path):
    """One ROS camera_info file given once to solve: both views use it, and the warning is on
    stdout, in result.json and in the report."""
    left, _ = fx.ros_pair(tmp_path, PIN)
    pl, pr = fx.project_matches(fx.CAM0, fx.CAM0, fx.R_TRUE, fx.T_TRUE, n=200, seed=3)
    fx.write_matches_csv(tmp_path / "m.csv", pl, pr)
    r = run("solve", tmp_path / "m.csv", "--intrinsics", left, "--out", tmp_path / "run")
    assert r.exit_code == 0, (r.output, r.stderr)
    res = json.loads((tmp_path / "run" / "result.json").read_text())
    assert res["calibration"]["shared_camera"]
    (warning,) = res["calibration"]["warnings"]
    assert "used for both views" in warning and str(left) in warning
    assert warning in res["warnings"]
    assert f"warning: {warning}" in r.output
    assert "used for both views" in (tmp_path / "run" / "report.html").read_text()


def test_intrinsics_at_most_twice_and_image_size_at_most_twice(tmp_path):
    files = fx.opencv_single(tmp_path)
    pl, pr = fx.project_matches(fx.CAM0, fx.CAM1, fx.R_TRUE, fx.T_TRUE, n=50, seed=4)
    fx.write_matches_csv(tmp_path / "m.csv", pl, pr)
    r = run("solve", tmp_path / "m.csv", "--intrinsics", files[0], "--intrinsics", files[1], "--intrinsics", files[0])
    assert r.exit_code == 2 and "at most 2" in r.output + r.stderr
    r = run("solve", tmp_path / "m.csv", "--intrinsics", files[0], *["--image-size", "752x480"] * 3)
    assert r.exit_code == 2 and "at most 2" in r.output + r.stderr
    r = run("solve", tmp_path / "m.csv", "--intrinsics", files[0], "--image-size", "752by480")
    assert r.exit_code == 2 and "WIDTHxHEIGHT" in r.output + r.stderr


def _one_line(r):
    assert r.exit_code == 2, (r.exit_code, r.output, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("stereo-ro: error: "), r.stderr
    return lines[0]


def test_stereo_calib_intrinsics_without_a_size_need_one_and_a_wrong_size_names_both(tmp_path):
    (f,) = fx.opencv_stereo_calib(tmp_path)
    pl, pr = fx.project_matches(fx.CAM0, fx.CAM1, fx.R_TRUE, fx.T_TRUE, n=50, seed=5)
    fx.write_matches_csv(tmp_path / "m.csv", pl, pr)
    line = _one_line(run("solve", tmp_path / "m.csv", "--intrinsics", f, "--out", tmp_path / "a"))
    assert str(f) in line and "no image size" in line and "--image-size" in line
    files = fx.opencv_single(tmp_path)
    line = _one_line(run("solve", tmp_path / "m.csv", "--intrinsics", files[0], "--image-size", "640x480",
                         "--out", tmp_path / "b"))
    assert str(files[0]) in line and "752x480" in line and "640x480" in line
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_baseline_from_calibration_refused_without_a_metric_pose(tmp_path):
    files = fx.opencv_single(tmp_path)
    pl, pr = fx.project_matches(fx.CAM0, fx.CAM1, fx.R_TRUE, fx.T_TRUE, n=50, seed=6)
    fx.write_matches_csv(tmp_path / "m.csv", pl, pr)
    line = _one_line(run("solve", tmp_path / "m.csv", "--intrinsics", files[0], "--intrinsics", files[1],
                         "--baseline", "from-calibration", "--out", tmp_path / "run"))
    assert "no stereo pose" in line and "--baseline 120mm" in line
    # OpenCV's own T is in the target's units: no unit, refused.
    import cv2

    fs = cv2.FileStorage(str(tmp_path / "stereo.yml"), cv2.FILE_STORAGE_WRITE)
    for i, c in ((1, fx.CAM0), (2, fx.CAM1)):
        fs.write(f"K{i}", c.K)
        fs.write(f"D{i}", c.dist.reshape(1, -1))
        fs.write(f"image_width{i}", c.width)
        fs.write(f"image_height{i}", c.height)
    fs.write("R", fx.R_TRUE)
    fs.write("T", fx.T_TRUE.reshape(3, 1) * 40)
    fs.release()
    line = _one_line(run("solve", tmp_path / "m.csv", "--intrinsics", tmp_path / "stereo.yml",
                         "--baseline", "from-calibration", "--out", tmp_path / "run"))
    assert "no unit" in line and "T_units" in line


def test_ros_fisheye_calibration_mislabelled_plumb_bob_is_refused(tmp_path):
    """A fisheye calibration (k1..k4) in ROS files that say plumb_bob: refused with one line that says
    what the 4 coefficients are and how to label them, not solved as a pinhole lens."""
    left, right = fx.ros_pair(tmp_path, FISH, model="equidistant")
    for p in (left, right):
        p.write_text(p.read_text().replace("distortion_model: equidistant", "distortion_model: plumb_bob"))
    pl, pr = fx.project_matches(fx.FISH0, fx.FISH1, fx.R_TRUE, fx.T_TRUE, n=100, seed=7)
    fx.write_matches_csv(tmp_path / "m.csv", pl, pr)
    line = _one_line(run("solve", tmp_path / "m.csv", "--intrinsics", left, "--intrinsics", right,
                         "--out", tmp_path / "run"))
    assert str(left) in line and "plumb_bob with 4 coefficients" in line and "equidistant" in line


def test_an_unknown_file_names_the_kinds_tried_and_the_nearest_miss(tmp_path):
    (f,) = fx.kalibr_camchain(tmp_path)
    bad = tmp_path / "chain.txt"
    bad.write_text(f.read_text().replace("intrinsics:", "intrinsic:"))
    with pytest.raises(InputError) as info:
        read_calibration(bad)
    msg = str(info.value)
    assert "\n" not in msg and str(bad) in msg and "tried: " in msg and "ROS camera_info" in msg
    assert "nearest: Kalibr/OpenVINS camchain (cam0.intrinsic instead of cam0.intrinsics" in msg
    ros = fx.ros_pair(tmp_path, PIN)[0]
    bad.write_text(ros.read_text().replace("camera_matrix:", "camera_matrx:"))
    with pytest.raises(InputError, match=r"nearest: ROS camera_info \(camera_matrx instead of camera_matrix"):
        read_calibration(bad)


def test_a_two_camera_file_is_not_one_of_two(tmp_path):
    (f,) = fx.kalibr_camchain(tmp_path)
    other = fx.opencv_single(tmp_path)[1]
    with pytest.raises(InputError, match=r"camchain\.yaml: holds 2 cameras .*give it once"):
        read_calibration([f, other])


def test_kind_is_recognised_whatever_the_name(tmp_path):
    """The same content under misleading names is read the same."""
    for write, kind in ((fx.kalibr_camchain, "kalibr"), (fx.orbslam3, "orbslam3"), (fx.basalt, "basalt"),
                        (fx.colmap_text, "colmap_text"), (fx.mrcal_pair, "mrcal")):
        src = write(tmp_path, FISH if write is fx.basalt else PIN)[0]
        renamed = tmp_path / f"calibration_{kind}.dat"
        renamed.write_bytes(src.read_bytes())
        assert parse_file(renamed)[0].name == kind


# ---------------------------------------------------------------------------
# Image sizes from the images (pair, calibrate) on the shipped sample rig

from pathlib import Path  # noqa: E402

SAMPLE = Path(__file__).resolve().parents[1] / "stereo_ro" / "sample_data"


def _sample_cameras():
    return read_calibration(SAMPLE / "intrinsics.yml")


def _stereo_calib_without_sizes(path, c):
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for i, cam in ((1, c.left), (2, c.right)):
        fs.write(f"M{i}", cam.K)
        fs.write(f"D{i}", cam.dist.reshape(1, -1))
    fs.release()


def _single(path, cam):
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", cam.width)
    fs.write("image_height", cam.height)
    fs.write("camera_matrix", cam.K)
    fs.write("distortion_coefficients", cam.dist.reshape(-1, 1))
    fs.release()


def test_pair_takes_each_camera_s_size_from_its_image(tmp_path):
    """stereo_calib's intrinsics.yml (no size) on the sample pair: 640x480 left, 800x600 right."""
    c = _sample_cameras()
    _stereo_calib_without_sizes(tmp_path / "intrinsics.yml", c)
    r = run("pair", SAMPLE / "left" / "pair_01.png", SAMPLE / "right" / "pair_01.png", "--intrinsics",
            tmp_path / "intrinsics.yml", "--out", tmp_path / "run")
    assert r.exit_code == 0, (r.output, r.stderr)
    res = json.loads((tmp_path / "run" / "result.json").read_text())
    assert res["status"] == "ok"
    assert "size=(640, 480)" in res["cameras"]["left"] and "size=(800, 600)" in res["cameras"]["right"]


def test_pair_with_one_camera_whose_size_is_not_the_right_image_s_names_both_sizes(tmp_path):
    c = _sample_cameras()
    _single(tmp_path / "left_only.yml", c.left)
    r = run("pair", SAMPLE / "left" / "pair_01.png", SAMPLE / "right" / "pair_01.png", "--intrinsics",
            tmp_path / "left_only.yml", "--out", tmp_path / "run")
    line = _one_line(r)
    assert "left_only.yml" in line and "640x480" in line and "800x600" in line
    assert not (tmp_path / "run").exists()


def test_calibrate_with_two_calibration_files_in_the_rig_config(tmp_path):
    """rig.calibration: [left.yml, right.yml], two single-camera files: the sample rig's pose."""
    c = _sample_cameras()
    _single(tmp_path / "left.yml", c.left)
    _single(tmp_path / "right.yml", c.right)
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(f"version: 1\nrig:\n  calibration: [left.yml, right.yml]\nimages:\n  left: {SAMPLE / 'left'}\n"
                   f"  right: {SAMPLE / 'right'}\n  pairing: same_names\noutput:\n  formats: [opencv]\n")
    r = run("calibrate", cfg, "--out", tmp_path / "out")
    assert r.exit_code == 0, (r.output, r.stderr)
    res = json.loads((tmp_path / "out" / "result.json").read_text())
    truth = json.loads((SAMPLE / "truth.json").read_text())
    assert res["status"] == "ok" and not res["calibration"]["shared_camera"]
    assert [Path(p).name for p in res["calibration"]["files"]] == ["left.yml", "right.yml"]
    R_true = np.asarray(truth["R"])
    rot = np.rad2deg(rotation_angle(np.asarray(res["R"]), R_true))
    assert rot < 5 * res["rotation_sigma_deg"], (rot, res["rotation_sigma_deg"])


def test_calibrate_writes_every_onward_format_and_they_read_back(tmp_path):
    """output.formats with the new writers: each file read back gives the pooled pose and the metric
    baseline; a format the cameras cannot be written in (Kalibr: the right camera's 8 coefficients)
    is refused before any pair is solved."""
    cfg = tmp_path / "rig.yaml"
    base = (f"version: 1\nrig:\n  calibration: {SAMPLE / 'intrinsics.yml'}\n  baseline_mm: 403.6\nimages:\n"
            f"  left: {SAMPLE / 'left'}\n  right: {SAMPLE / 'right'}\n  pairing: same_names\n")
    cfg.write_text(base + "output:\n  formats: [opencv, kalibr]\n")
    line = _one_line(run("calibrate", cfg, "--out", tmp_path / "refused"))
    assert "output.formats" in line and "camchain.yaml" in line and "k3" in line
    assert not (tmp_path / "refused").exists()
    cfg.write_text(base + "output:\n  formats: [opencv, json, ros, mrcal, colmap, basalt]\n")
    r = run("calibrate", cfg, "--out", tmp_path / "out")
    assert r.exit_code == 0, (r.output, r.stderr)
    out = tmp_path / "out"
    res = json.loads((out / "result.json").read_text())
    for name in ("left.cameramodel", "right.cameramodel", "cameras.txt", "basalt_calibration.json", "left.yaml"):
        assert name in res["files"], name
    ref = _sample_cameras()
    R = np.asarray(res["R"])
    for files in ([out / "left.yaml", out / "right.yaml"], [out / "left.cameramodel", out / "right.cameramodel"],
                  [out / "basalt_calibration.json"], [out / "calibration.json"]):
        c = read_calibration(files)
        np.testing.assert_allclose(c.R, R, atol=1e-9)
        assert np.linalg.norm(c.T_in("mm")) == pytest.approx(403.6, rel=1e-9)
        np.testing.assert_allclose(c.right.K, ref.right.K, atol=1e-12)
    colmap = read_calibration(out / "cameras.txt")
    np.testing.assert_allclose(colmap.left.K, ref.left.K, atol=1e-12)
    np.testing.assert_allclose(colmap.right.dist, ref.right.dist, atol=1e-15)


def test_calibrate_with_one_single_camera_file_warns_on_stdout(tmp_path):
    """The sample's left images paired with themselves (no baseline: the estimate fails, exit 3):
    the warning is still on stdout, in result.json and in the report."""
    c = _sample_cameras()
    _single(tmp_path / "left.yml", c.left)
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(f"version: 1\nrig:\n  calibration: left.yml\nimages:\n  left: {SAMPLE / 'left'}\n"
                   f"  right: {SAMPLE / 'left'}\n  pairing: same_names\noutput:\n  formats: [opencv]\n")
    r = run("calibrate", cfg, "--out", tmp_path / "out")
    assert r.exit_code == 3, (r.output, r.stderr)
    res = json.loads((tmp_path / "out" / "result.json").read_text())
    (warning,) = res["calibration"]["warnings"]
    assert "used for both views" in warning and warning in res["warnings"]
    assert f"warning: {warning}" in r.output
    assert "used for both views" in (tmp_path / "out" / "report.html").read_text()


def test_sequence_takes_one_calibration_file(tmp_path):
    files = fx.opencv_single(tmp_path)
    r = run("sequence", SAMPLE / "left", "--intrinsics", files[0], "--intrinsics", files[1], "--out", tmp_path / "s")
    assert r.exit_code == 2 and "at most 1 (one camera)" in r.output + r.stderr
