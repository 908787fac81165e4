"""Writers for the formats users feed onward, read back (and through the consumer's loader where one
installs: pycolmap for COLMAP, cv2.FileStorage for ORB-SLAM3's settings)."""

import json

import cv2
import numpy as np
import pytest

import calib_fixtures as fx
from stereo_ro.errors import InputError
from stereo_ro.io import Calibration, read_calibration, write_kalibr
from stereo_ro.io.basalt import write_basalt
from stereo_ro.io.colmap import write_colmap_cameras
from stereo_ro.io.mrcal import write_mrcal
from stereo_ro.io.orbslam import write_orbslam3

T_MM = fx.T_TRUE * 1000.0


def _calib(cams, units="mm"):
    T = T_MM if units == "mm" else fx.T_TRUE / np.linalg.norm(fx.T_TRUE)
    return Calibration(cams[0], cams[1], fx.R_TRUE, T, units)


def _same(cam, ref, tol):
    assert cam.model == ref.model and tuple(cam.size) == tuple(ref.size)
    np.testing.assert_allclose(cam.K, ref.K, atol=tol)
    d = np.r_[cam.dist, np.zeros(max(0, ref.dist.size - cam.dist.size))]
    np.testing.assert_allclose(d[:ref.dist.size], ref.dist, atol=tol)


PAIRS = {"pinhole": (fx.CAM0, fx.CAM1), "fisheye": (fx.FISH0, fx.FISH1), "ds": (fx.DS0, fx.DS1),
         "eucm": (fx.EUCM0, fx.EUCM1), "omni": (fx.OMNI0, fx.OMNI1)}


@pytest.mark.parametrize("model", ["pinhole", "fisheye", "ds", "eucm", "omni"])
def test_kalibr_writes_cam_overlaps_and_every_model(tmp_path, model):
    cams = PAIRS[model]
    write_kalibr(tmp_path / "camchain.yaml", _calib(cams))
    text = (tmp_path / "camchain.yaml").read_text()
    assert text.count("cam_overlaps") == 2 and "cam_overlaps: [1]" in text and "cam_overlaps: [0]" in text
    c = read_calibration(tmp_path / "camchain.yaml")
    for cam, ref in zip((c.left, c.right), cams):
        _same(cam, ref, 1e-12)
    np.testing.assert_allclose(c.T, fx.T_TRUE, atol=1e-15)


@pytest.mark.parametrize("model", ["pinhole", "fisheye"])
def test_orbslam3_settings_round_trip_and_filestorage_reads_them(tmp_path, model):
    cams = PAIRS[model]
    path = tmp_path / "stereo.yaml"
    write_orbslam3(path, _calib(cams))
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)  # what ORB-SLAM3's Settings.cc opens it with
    T_c1_c2 = fs.getNode("Stereo.T_c1_c2").mat()
    assert fs.getNode("Camera.type").string() == ("PinHole" if model == "pinhole" else "KannalaBrandt8")
    assert fs.getNode("File.version").string() == "1.0" and T_c1_c2.dtype == np.float32
    fs.release()
    # Settings.cc: Tlr, the right camera in the left frame: its translation is +b along x.
    assert T_c1_c2[0, 3] == pytest.approx(np.linalg.norm(fx.T_TRUE), rel=1e-3)
    c = read_calibration(path)
    assert c.kind == "orbslam3"
    for cam, ref in zip((c.left, c.right), cams):
        _same(cam, ref, 1e-12)
    np.testing.assert_allclose(c.T, fx.T_TRUE, atol=2e-7)  # float32, as ORB-SLAM3 reads it


def test_mrcal_pair_round_trip(tmp_path):
    cams = (fx.CAM0, fx.CAM1)
    write_mrcal(tmp_path / "left.cameramodel", tmp_path / "right.cameramodel", _calib(cams))
    text = (tmp_path / "right.cameramodel").read_text()
    assert "'lensmodel': 'LENSMODEL_OPENCV4'" in text
    c = read_calibration([tmp_path / "left.cameramodel", tmp_path / "right.cameramodel"])
    for cam, ref in zip((c.left, c.right), cams):
        _same(cam, ref, 1e-15)
    np.testing.assert_allclose(c.T, fx.T_TRUE, atol=1e-15)
    np.testing.assert_allclose(c.R, fx.R_TRUE, atol=1e-14)
    with pytest.raises(InputError, match="pinhole ones"):
        write_mrcal(tmp_path / "a.cameramodel", tmp_path / "b.cameramodel", _calib((fx.FISH0, fx.FISH1)))


@pytest.mark.parametrize("model", ["pinhole", "fisheye", "ds", "eucm"])
def test_basalt_round_trip(tmp_path, model):
    cams = PAIRS[model]
    write_basalt(tmp_path / "calibration.json", _calib(cams))
    data = json.loads((tmp_path / "calibration.json").read_text())
    assert data["value0"]["T_imu_cam"][0] == {"px": 0.0, "py": 0.0, "pz": 0.0, "qx": 0.0, "qy": 0.0, "qz": 0.0,
                                              "qw": 1.0}
    c = read_calibration(tmp_path / "calibration.json")
    for cam, ref in zip((c.left, c.right), cams):
        _same(cam, ref, 1e-12)
    np.testing.assert_allclose(c.T, fx.T_TRUE, atol=1e-12)
    np.testing.assert_allclose(c.R, fx.R_TRUE, atol=1e-12)


@pytest.mark.parametrize("model", ["pinhole", "fisheye"])
def test_colmap_cameras_round_trip(tmp_path, model):
    cams = PAIRS[model]
    write_colmap_cameras(tmp_path / "cameras.txt", _calib(cams))
    c = read_calibration(tmp_path / "cameras.txt")
    for cam, ref in zip((c.left, c.right), cams):
        _same(cam, ref, 1e-12)
    assert c.R is None  # COLMAP's camera list holds no pose


@pytest.mark.parametrize("model", ["pinhole", "fisheye"])
def test_colmap_cameras_through_pycolmap(tmp_path, model):
    """pycolmap reads our cameras.txt (its parameters are ours + 0.5 on the principal point) and
    writes cameras.bin, which our binary reader reads back."""
    pycolmap = pytest.importorskip("pycolmap")
    cams = PAIRS[model]
    write_colmap_cameras(tmp_path / "cameras.txt", _calib(cams))
    (tmp_path / "images.txt").write_text("")
    (tmp_path / "points3D.txt").write_text("")
    rec = pycolmap.Reconstruction(str(tmp_path))
    for cid, ref in ((1, cams[0]), (2, cams[1])):
        cam = rec.cameras[cid]
        assert cam.model.name == ("OPENCV" if model == "pinhole" else "OPENCV_FISHEYE")
        np.testing.assert_allclose(list(cam.params), fx.colmap_params(ref), atol=1e-12)
    out = tmp_path / "bin"
    out.mkdir()
    rec.write_binary(str(out))
    c = read_calibration(out / "cameras.bin")
    assert c.kind == "colmap_bin"
    for cam, ref in zip((c.left, c.right), cams):
        _same(cam, ref, 1e-12)


def test_metric_writers_refuse_a_unit_baseline_in_one_line(tmp_path):
    c = _calib((fx.CAM0, fx.CAM1), units="unit")
    for write, name in ((write_orbslam3, "s.yaml"), (write_basalt, "b.json"), (write_kalibr, "k.yaml")):
        with pytest.raises(InputError) as info:
            write(tmp_path / name, c)
        msg = str(info.value)
        assert "\n" not in msg and name in msg and "needs a metric baseline" in msg and "--baseline" in msg
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("model", ["ds", "eucm", "omni"])
def test_ros_refuses_a_camera_its_distortion_models_cannot_hold(tmp_path, model):
    """ROS readers take plumb_bob / rational_polynomial as OpenCV's: a wide model written there
    would be read as another lens. Refused in one line, nothing written."""
    from stereo_ro.io import write_ros_camera_info

    with pytest.raises(InputError) as info:
        write_ros_camera_info(tmp_path / "left.yaml", tmp_path / "right.yaml", _calib(PAIRS[model]))
    msg = str(info.value)
    assert "\n" not in msg and f"cannot hold a {model} camera" in msg
    assert list(tmp_path.iterdir()) == []
