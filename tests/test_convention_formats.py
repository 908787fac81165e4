"""Each calibration format's transform directions and parameter orders, pinned on real files' numbers.

Every test names its source. The numbers are those of real files found with the search tools
(EuRoC's sensor.yaml and camchain, ORB-SLAM3's Examples/Stereo/EuRoC.yaml, the Kalibr wiki's
example camchains, VINS-Fusion's EuRoC config); stereo_ro's pose is ``X_right = R @ X_left + T``.
"""

import json

import numpy as np
import pytest

import calib_fixtures as fx
from stereo_ro.io import read_calibration
from stereo_ro.io.registry import parse_file


def _parse(path):
    return parse_file(path)[1]


def _rot(M):
    u, _, vt = np.linalg.svd(np.asarray(M, float)[:3, :3])
    out = np.asarray(M, float).copy()
    out[:3, :3] = u @ vt
    return out


# The Kalibr wiki's "yaml formats" page, example camchain (two double-sphere cameras).
KALIBR_DS_EXAMPLE = """cam0:
  cam_overlaps: [1]
  camera_model: ds
  distortion_coeffs: []
  distortion_model: none
  intrinsics: [-0.19963086018860057, 0.5924590037637837, 317.552559595926, 316.1745713358917,
    724.8551471226007, 546.5708052642561]
  resolution: [1440, 1080]
  rostopic: /tiscamera_ros/fisheye_left/image_rect_raw
cam1:
  T_cn_cnm1:
  - [0.9994397899015358, 0.01583231520610129, 0.029486338477008038, -0.1982100882850154]
  - [-0.014069141538300084, 0.9981545353408604, -0.05907269110882186, -0.003226884424352984]
  - [-0.03036717994712894, 0.05862475052124023, 0.9978181061738522, 0.0003909535695235701]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [0]
  camera_model: ds
  distortion_coeffs: []
  distortion_model: none
  intrinsics: [-0.19567833352036393, 0.5934771139662725, 318.54033139830346, 317.0520130252999,
    712.7496608380312, 557.2224352962965]
  resolution: [1440, 1080]
  rostopic: /tiscamera_ros/fisheye_right/image_rect_raw
"""


def test_convention_kalibr_T_cn_cnm1_maps_cam0_into_cam1_and_ds_intrinsics_are_xi_alpha_first(tmp_path):
    """Kalibr wiki (yaml formats): T_cn_cnm1 takes cam(n-1) coordinates into cam(n), so it is
    [R | T] directly; a right camera 20 cm along +x has T_x = -0.198. Kalibr wiki (supported
    models): ds intrinsics are [xi, alpha, fu, fv, pu, pv] (Usenko et al. 2018's order)."""
    p = tmp_path / "camchain.yaml"
    p.write_text(KALIBR_DS_EXAMPLE)
    parsed = _parse(p)
    left, right = parsed.cameras
    assert left.model == "ds" and left.dist.tolist() == [-0.19963086018860057, 0.5924590037637837]
    assert left.K[0, 0] == 317.552559595926 and left.K[1, 2] == 546.5708052642561 and left.size == (1440, 1080)
    assert right.dist.tolist() == [-0.19567833352036393, 0.5934771139662725]
    assert parsed.pose.T.tolist() == [-0.1982100882850154, -0.003226884424352984, 0.0003909535695235701]
    assert parsed.pose.R[0, 1] == 0.01583231520610129 and parsed.pose.units == "m"


# Kalibr's README example chain.yaml: cam0 T_cam_imu, cam1 (omni) T_cn_cnm1 and T_cam_imu.
T_CAM0_IMU = [[0.01779318, 0.99967549, -0.01822936, 0.07008565], [-0.9998017, 0.01795239, 0.00860714, -0.01771023],
              [0.00893160, 0.01807260, 0.99979678, 0.00399246], [0.0, 0.0, 0.0, 1.0]]
T_CAM1_IMU = [[0.01567142, 0.99978002, -0.01393948, -0.03997419], [-0.99966203, 0.01595569, 0.02052137, -0.01735854],
              [0.02073927, 0.01361317, 0.99969223, 0.00326019], [0.0, 0.0, 0.0, 1.0]]
T_CN_CNM1 = [[0.99998854, 0.00216014, 0.00427195, -0.11003785], [-0.00221074, 0.99992702, 0.01187697, 0.00045792],
             [-0.00424598, -0.01188627, 0.99992034, -0.00064487], [0.0, 0.0, 0.0, 1.0]]


def _chain(key, m0, m1, with_cn=False):
    def rows(M):
        return "\n".join(f"  - {list(map(float, r))}" for r in np.asarray(M))
    omni = ("  camera_model: omni\n  intrinsics: [0.80065662, 833.006, 830.345, 373.850, 253.749]\n"
            "  distortion_model: radtan\n  distortion_coeffs: [-0.33518750, 0.13211436, 0.00055967, 0.00057686]\n"
            "  resolution: [752, 480]\n")
    pin = ("  camera_model: pinhole\n  intrinsics: [461.629, 460.152, 362.680, 246.049]\n  distortion_model: radtan\n"
           "  distortion_coeffs: [-0.27695497, 0.06712482, 0.00087538, 0.00011556]\n  resolution: [752, 480]\n")
    cn = f"  T_cn_cnm1:\n{rows(T_CN_CNM1)}\n" if with_cn else ""
    return f"cam0:\n  {key}:\n{rows(m0)}\n{pin}cam1:\n{cn}  {key}:\n{rows(m1)}\n{omni}"


def test_convention_kalibr_T_cam_imu_gives_the_chain_s_own_T_cn_cnm1(tmp_path):
    """Kalibr wiki (yaml formats): T_cam_imu takes IMU coordinates into the camera, so
    cam1_from_cam0 = T_cam1_imu inv(T_cam0_imu): the README's example chain must reproduce its
    own T_cn_cnm1 (to its 8 printed digits). The omni camera's intrinsics are [xi, fu, fv, pu, pv]."""
    p = tmp_path / "chain.yaml"
    p.write_text(_chain("T_cam_imu", T_CAM0_IMU, T_CAM1_IMU))
    parsed = _parse(p)
    np.testing.assert_allclose(parsed.pose.T, np.asarray(T_CN_CNM1)[:3, 3], atol=2e-4)
    np.testing.assert_allclose(parsed.pose.R, np.asarray(T_CN_CNM1)[:3, :3], atol=2e-4)
    omni = parsed.cameras[1]
    assert omni.model == "omni" and omni.dist.tolist() == [0.80065662, -0.33518750, 0.13211436, 0.00055967,
                                                            0.00057686]
    assert omni.K[0, 0] == 833.006 and omni.K[0, 2] == 373.850
    # T_cn_cnm1 wins where both are given, as Kalibr's own tools use it.
    p.write_text(_chain("T_cam_imu", T_CAM0_IMU, T_CAM1_IMU, with_cn=True))
    assert _parse(p).pose.T.tolist() == [-0.11003785, 0.00045792, -0.00064487]


def test_convention_openvins_T_imu_cam_is_the_inverse_of_T_cam_imu(tmp_path):
    """OpenVINS docs (Sensor calibration, kalibr_imucam_chain.yaml): T_imu_cam takes camera
    coordinates into the IMU frame (OpenVINS prints R_CtoI, p_CinI), the inverse of Kalibr's
    T_cam_imu: the same chain written that way gives the same pose."""
    def inv(M):
        M = _rot(M)
        R, t = M[:3, :3], M[:3, 3]
        return np.r_[np.c_[R.T, -R.T @ t], [[0, 0, 0, 1]]]
    p = tmp_path / "kalibr_imucam_chain.yaml"
    p.write_text("%YAML:1.0\n\n" + _chain("T_imu_cam", inv(T_CAM0_IMU), inv(T_CAM1_IMU)))
    parsed = _parse(p)
    np.testing.assert_allclose(parsed.pose.T, np.asarray(T_CN_CNM1)[:3, 3], atol=2e-4)


def test_convention_euroc_T_BS_body_from_sensor(tmp_path):
    """EuRoC/ASL dataset paper (Burri et al., IJRR 2016) and its sensor.yaml: T_BS takes sensor
    coordinates into the body (IMU) frame; two cameras' files give inv(T_BS1) T_BS0, whose
    translation is the dataset's Kalibr cam1/T_cn_cnm1 (-0.110074, 0.000399, -0.000853) m."""
    files = fx.euroc(tmp_path)
    c = read_calibration(files)
    assert c.kind == "euroc" and "T_BS" in c.T_source
    np.testing.assert_allclose(c.T, fx.EUROC_T_CN_CNM1_T, atol=2e-6)
    np.testing.assert_allclose(c.T, fx.T_TRUE, atol=1e-12)


def test_convention_vins_fusion_body_T_cam_is_the_camera_in_the_body_frame(tmp_path):
    """VINS-Fusion's config/euroc/euroc_stereo_imu_config.yaml: body_T_cam0 is EuRoC's cam0
    T_BS verbatim (X_body = body_T_cam X_cam), so the pose is inv(body_T_cam1) body_T_cam0."""
    (cfg,) = fx.vins_fusion(tmp_path)
    c = read_calibration(cfg)
    assert c.kind == "vins" and "body_T_cam" in c.T_source
    np.testing.assert_allclose(c.T, fx.EUROC_T_CN_CNM1_T, atol=2e-6)
    assert c.left.fx == fx.CAM0.fx and c.right.cx == fx.CAM1.cx


ORBSLAM3_EUROC = """%YAML:1.0
File.version: "1.0"
Camera.type: "PinHole"
Camera1.fx: 458.654
Camera1.fy: 457.296
Camera1.cx: 367.215
Camera1.cy: 248.375
Camera1.k1: -0.28340811
Camera1.k2: 0.07395907
Camera1.p1: 0.00019359
Camera1.p2: 1.76187114e-05
Camera2.fx: 457.587
Camera2.fy: 456.134
Camera2.cx: 379.999
Camera2.cy: 255.238
Camera2.k1: -0.28368365
Camera2.k2: 0.07451284
Camera2.p1: -0.00010473
Camera2.p2: -3.55590700e-05
Camera.width: 752
Camera.height: 480
Camera.fps: 20
Camera.RGB: 1
Stereo.ThDepth: 60.0
Stereo.T_c1_c2: !!opencv-matrix
  rows: 4
  cols: 4
  dt: f
  data: [0.999997256477797,-0.002317135723275,-0.000343393120620,0.110074137800478,
         0.002312067192432,0.999898048507103,-0.014090668452683,-0.000156612054392,
         0.000376008102320,0.014089835846691,0.999900662638081,0.000889382785432,
         0,0,0,1.000000000000000]
"""


def test_convention_orbslam3_stereo_T_c1_c2_is_the_right_camera_in_the_left_frame(tmp_path):
    """ORB-SLAM3 Settings.cc reads Stereo.T_c1_c2 as Tlr (X_c1 = T_c1_c2 X_c2; b = |t|); its
    Examples/Stereo/EuRoC.yaml has t = (+0.110, ...): the right camera 11 cm along the left's +x.
    Our pose is its inverse, the EuRoC pose inv(T_BS1) T_BS0 (to the float32 the file is read in)."""
    p = tmp_path / "EuRoC.yaml"
    p.write_text(ORBSLAM3_EUROC)
    c = read_calibration(p)
    assert c.kind == "orbslam3" and c.T_units == "m"
    np.testing.assert_allclose(c.T, fx.T_TRUE, atol=2e-6)
    np.testing.assert_allclose(c.R, fx.R_TRUE, atol=2e-6)
    assert c.left.dist.tolist() == [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]


def test_convention_orbslam2_camera_bf_is_baseline_times_fx(tmp_path):
    """ORB-SLAM2 (Examples/Stereo/KITTI00-02.yaml: Camera.fx 718.856, Camera.bf 386.1448): rectified
    images, both cameras Camera.*, the baseline bf / fx = 0.5372 m along +x: T = (-0.5372, 0, 0)."""
    p = tmp_path / "KITTI00-02.yaml"
    p.write_text("%YAML:1.0\nCamera.fx: 718.856\nCamera.fy: 718.856\nCamera.cx: 607.1928\nCamera.cy: 185.2157\n"
                 "Camera.k1: 0.0\nCamera.k2: 0.0\nCamera.p1: 0.0\nCamera.p2: 0.0\nCamera.width: 1241\n"
                 "Camera.height: 376\nCamera.fps: 10.0\nCamera.bf: 386.1448\nCamera.RGB: 1\nThDepth: 35\n")
    c = read_calibration(p)
    np.testing.assert_allclose(c.T, [-386.1448 / 718.856, 0, 0], atol=1e-15)
    assert "Camera.bf" in c.T_source and c.left.size == (1241, 376) and c.right.fx == 718.856


def test_convention_basalt_T_imu_cam_and_ds_xi_alpha(tmp_path):
    """Basalt's calibration.h: T_imu_cam is each camera's pose in the IMU frame (X_imu = T X_cam,
    the inverse of Kalibr's T_cam_imu), quaternion (qx, qy, qz, qw); ds intrinsics name xi and
    alpha (Usenko et al. 2018), eucm alpha and beta: stereo_ro's dist = [xi, alpha], [alpha, beta]."""
    (p,) = fx.basalt(tmp_path, (fx.DS0, fx.DS1))
    data = json.loads(p.read_text())
    assert data["value0"]["intrinsics"][0]["intrinsics"]["xi"] == fx.DS0.dist[0]
    parsed = _parse(p)
    assert parsed.cameras[0].model == "ds" and parsed.cameras[0].dist.tolist() == fx.DS0.dist.tolist()
    np.testing.assert_allclose(parsed.pose.T, fx.T_TRUE, atol=1e-12)
    # The same camera through Kalibr's intrinsics order gives the same parameters.
    (k,) = fx.kalibr_camchain(tmp_path, (fx.DS0, fx.DS1))
    kp = _parse(k)
    np.testing.assert_array_equal(kp.cameras[0].dist, parsed.cameras[0].dist)
    np.testing.assert_array_equal(kp.cameras[0].K, parsed.cameras[0].K)


def test_convention_camodocal_kannala_brandt_k2_to_k5_are_opencv_k1_to_k4(tmp_path):
    """camodocal's EquidistantCamera (VINS-Mono config/*/*_camera_calib.yaml, KANNALA_BRANDT):
    theta_d = theta + k2 theta^3 + k3 theta^5 + k4 theta^7 + k5 theta^9 with mu, mv, u0, v0 the
    focal lengths and principal point: OpenCV fisheye's k1..k4 and fx, fy, cx, cy."""
    a, _ = fx.camodocal_pair(tmp_path, (fx.FISH0, fx.FISH1))
    spec = _parse(a).cameras[0]
    assert spec.model == "fisheye" and spec.dist.tolist() == fx.FD0.tolist()
    assert spec.K[0, 0] == fx.FK0[0, 0] and spec.K[1, 2] == fx.FK0[1, 2]


def test_convention_mrcal_extrinsics_are_rt_cam_ref(tmp_path):
    """mrcal's cameramodel: 'extrinsics' is rt_cam_ref (x_cam = R(r) x_ref + t, a Rodrigues vector
    then a translation): with the left camera as the reference, the right file's rt is the pose."""
    files = fx.mrcal_pair(tmp_path)
    c = read_calibration(files)
    np.testing.assert_allclose(c.R, fx.R_TRUE, atol=1e-12)
    np.testing.assert_allclose(c.T, fx.T_TRUE, atol=1e-12)
    assert c.left.dist.size == 5  # LENSMODEL_OPENCV5: k1 k2 p1 p2 k3


def test_convention_colmap_pixel_origin_is_the_image_corner(tmp_path):
    """COLMAP's documentation (Cameras): the image origin is the upper-left corner of the upper-left
    pixel, whose centre is (0.5, 0.5); OpenCV's is that pixel's centre: cx_opencv = cx_colmap - 0.5."""
    p = tmp_path / "cameras.txt"
    p.write_text("1 PINHOLE 752 480 458.654 457.296 367.715 248.875\n")
    spec = _parse(p).cameras[0]
    assert spec.K[0, 2] == 367.215 and spec.K[1, 2] == 248.375


def test_convention_colmap_pixel_origin_through_pycolmap(tmp_path):
    """The same through COLMAP's own camera model: pycolmap's img_from_cam of a ray is our pixel + 0.5."""
    pycolmap = pytest.importorskip("pycolmap")
    (p,) = fx.colmap_text(tmp_path)
    (tmp_path / "images.txt").write_text("")
    (tmp_path / "points3D.txt").write_text("")
    rec = pycolmap.Reconstruction(str(tmp_path))
    cam = read_calibration(p).left
    rays = np.array([[0.1, -0.05, 1.0], [-0.3, 0.2, 1.0], [0.0, 0.0, 1.0]])
    ours = cam.rays_to_pixels(rays)
    theirs = np.array([rec.cameras[1].img_from_cam(r / r[2]) for r in rays])[:, :2]
    np.testing.assert_allclose(theirs, ours + 0.5, atol=1e-9)


def test_convention_ros_right_P_Tx_is_minus_fx_times_baseline(tmp_path):
    """ROS CameraInfo (sensor_msgs/CameraInfo.msg): the right camera's P[0, 3] = Tx = -fx' * B, B in
    metres; R (rectification_matrix) is cv2.stereoRectify's R1 / R2."""
    left, right = fx.ros_pair(tmp_path)
    c = read_calibration([left, right])
    np.testing.assert_allclose(c.T, fx.T_TRUE, atol=1e-12)
    P2 = np.asarray(c.extra["right_file"]["P"])
    assert P2[0, 3] == pytest.approx(-P2[0, 0] * np.linalg.norm(fx.T_TRUE), rel=1e-9)
    assert "projection_matrix" in c.T_source


def test_convention_mrcal_splined_models_are_refused(tmp_path):
    p = tmp_path / "splined.cameramodel"
    p.write_text("{\n  'lensmodel': 'LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=30_Ny=18_fov_x_deg=150',\n"
                 "  'intrinsics': [1, 2, 3, 4],\n  'imagersize': [640, 480],\n  'extrinsics': [0, 0, 0, 0, 0, 0],\n}\n")
    from stereo_ro.errors import InputError

    with pytest.raises(InputError, match=r"splined\.cameramodel: lensmodel LENSMODEL_SPLINED_STEREOGRAPHIC.* is a "
                                         r"splined model; stereo_ro reads LENSMODEL_PINHOLE and LENSMODEL_OPENCV4/5/8/12"):
        read_calibration(p)


def test_convention_colmap_rig_config_cam_from_rig_is_the_pose(tmp_path):
    """COLMAP's documentation (rig support, rig_config.json): the ref_sensor is the rig frame and
    cam_from_rig_rotation [w, x, y, z], cam_from_rig_translation take rig (left) coordinates into the
    other camera: our R, T directly; COLMAP gives them no unit, and the file no image size."""
    from stereo_ro import quaternion

    q = quaternion.canonical(quaternion.from_matrix(fx.R_TRUE))
    rig = [{"cameras": [
        {"image_prefix": "cam0/data/", "ref_sensor": True, "camera_model_name": "OPENCV",
         "camera_params": fx.colmap_params(fx.CAM0)},
        {"image_prefix": "cam1/data/", "camera_model_name": "OPENCV", "camera_params": fx.colmap_params(fx.CAM1),
         "cam_from_rig_rotation": list(map(float, q)), "cam_from_rig_translation": list(map(float, fx.T_TRUE))}]}]
    p = tmp_path / "rig_config.json"
    p.write_text(json.dumps(rig, indent=2))
    c = read_calibration(p, size=fx.SIZE)
    assert c.kind == "colmap_rig" and c.T_units is None
    np.testing.assert_allclose(c.R, fx.R_TRUE, atol=1e-12)
    np.testing.assert_allclose(c.T, fx.T_TRUE, atol=1e-15)
    np.testing.assert_allclose(c.right.K, fx.CAM1.K, atol=1e-12)
    from stereo_ro.errors import InputError

    with pytest.raises(InputError, match=r"rig_config\.json: camera 0 .* has no image size|no image size"):
        read_calibration(p)


COLMAP_MODELS_CASES = [
    ("SIMPLE_PINHOLE", [460.0, 376.5, 240.5], "pinhole"),
    ("PINHOLE", [458.6, 457.3, 367.7, 248.9], "pinhole"),
    ("SIMPLE_RADIAL", [460.0, 376.5, 240.5, -0.12], "pinhole"),
    ("RADIAL", [460.0, 376.5, 240.5, -0.12, 0.03], "pinhole"),
    ("OPENCV", [458.6, 457.3, 367.7, 248.9, -0.28, 0.07, 0.0002, 0.00002], "pinhole"),
    ("FULL_OPENCV", [458.6, 457.3, 367.7, 248.9, -0.28, 0.07, 0.0002, 0.00002, 0.01, 0.002, -0.001, 0.0005], "pinhole"),
    ("OPENCV_FISHEYE", [190.9, 190.9, 254.9, 256.9, 0.0035, 0.0007, -0.002, 0.0002], "fisheye"),
    ("SIMPLE_RADIAL_FISHEYE", [190.9, 254.9, 256.9, 0.0035], "fisheye"),
    ("RADIAL_FISHEYE", [190.9, 254.9, 256.9, 0.0035, 0.0007], "fisheye"),
]


@pytest.mark.parametrize("model, params, kind", COLMAP_MODELS_CASES, ids=[c[0] for c in COLMAP_MODELS_CASES])
def test_convention_colmap_models_project_as_colmap_s_own(tmp_path, model, params, kind):
    """COLMAP's sensor/models.h parameter orders: our camera of each model projects rays where
    pycolmap's img_from_cam does (COLMAP pixels = ours + 0.5), to 1e-9 px."""
    p = tmp_path / "cameras.txt"
    p.write_text(f"1 {model} 752 480 " + " ".join(map(str, params)) + "\n")
    cam = read_calibration(p).left
    assert cam.model == kind
    pycolmap = pytest.importorskip("pycolmap")
    (tmp_path / "images.txt").write_text("")
    (tmp_path / "points3D.txt").write_text("")
    theirs_cam = pycolmap.Reconstruction(str(tmp_path)).cameras[1]
    rays = np.array([[0.1, -0.05, 1.0], [-0.3, 0.2, 1.0], [0.25, 0.3, 1.0], [0.0, 0.0, 1.0]])
    theirs = np.array([theirs_cam.img_from_cam(r / r[2]) for r in rays])[:, :2]
    np.testing.assert_allclose(cam.rays_to_pixels(rays) + 0.5, theirs, atol=1e-9)


def test_colmap_unsupported_models_are_refused_by_name(tmp_path):
    from stereo_ro.errors import InputError

    p = tmp_path / "cameras.txt"
    p.write_text("1 FOV 752 480 460 460 376 240 0.9\n")
    with pytest.raises(InputError, match=r"cameras\.txt: camera 1: COLMAP model FOV is not supported"):
        read_calibration(p)


@pytest.mark.parametrize("lens, n", [("LENSMODEL_PINHOLE", 0), ("LENSMODEL_OPENCV4", 4), ("LENSMODEL_OPENCV5", 5),
                                     ("LENSMODEL_OPENCV8", 8), ("LENSMODEL_OPENCV12", 12)])
def test_convention_mrcal_opencv_models_are_opencv_s_coefficient_order(tmp_path, lens, n):
    """mrcal's lens models (mrcal docs, "lens models"): LENSMODEL_OPENCVn is OpenCV's model with its
    first n coefficients in OpenCV's order, after fx fy cx cy."""
    coeffs = [-0.28, 0.07, 0.0002, 0.00002, 0.01, 0.002, -0.001, 0.0005, 1e-4, -1e-4, 2e-4, -2e-4][:n]
    p = tmp_path / "cam.cameramodel"
    p.write_text("{\n  'lensmodel': '" + lens + "',\n  'intrinsics': [458.6, 457.3, 367.2, 248.4"
                 + "".join(f", {c}" for c in coeffs) + "],\n  'imagersize': [752, 480],\n}\n")
    cam = read_calibration(p).left
    assert cam.model == "pinhole" and cam.fx == 458.6 and cam.cy == 248.4
    np.testing.assert_array_equal(cam.dist, coeffs if any(coeffs) else np.zeros(n))
