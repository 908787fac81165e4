"""Calibration files of other tools, written by hand in each tool's layout from one known rig.

The rig is EuRoC's (Burri et al., IJRR 2016): the cameras of ``mav0/cam0`` and ``mav0/cam1``
``sensor.yaml`` and their real ``T_BS`` (body from sensor), so the pose every format must give
is ``inv(T_BS_cam1) T_BS_cam0`` (about 11 cm, the right camera at +x: ``T_x < 0``). The fisheye
rig uses TUM-VI-like Kannala-Brandt cameras with the same pose. The layouts follow real files
found with the search tools (Kalibr camchains, EuRoC sensor.yaml, VINS-Fusion configs, ORB-SLAM
settings, Basalt calibration JSON, COLMAP cameras.txt, mrcal .cameramodel); none is written by
stereo_ro's own writers, so a reader and a writer sharing a misreading cannot pass each other.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

from stereo_ro.camera import Camera

SIZE = (752, 480)
# EuRoC mav0/cam0 and cam1 sensor.yaml
K0 = np.array([[458.654, 0, 367.215], [0, 457.296, 248.375], [0, 0, 1.0]])
D0 = np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05])
K1 = np.array([[457.587, 0, 379.999], [0, 456.134, 255.238], [0, 0, 1.0]])
D1 = np.array([-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05])
T_BS0 = np.array([[0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
                  [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
                  [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
                  [0.0, 0.0, 0.0, 1.0]])
T_BS1 = np.array([[0.0125552670891, -0.999755099723, 0.0182237714554, -0.0198435579556],
                  [0.999598781151, 0.0130119051815, 0.0251588363115, 0.0453689425024],
                  [-0.0253898008918, 0.0179005838253, 0.999517347078, 0.00786212447038],
                  [0.0, 0.0, 0.0, 1.0]])
# EuRoC's Kalibr camchain cam1/T_cn_cnm1 translation (the dataset's camchain.yaml), metres.
EUROC_T_CN_CNM1_T = np.array([-0.110074, 0.000399, -0.000853])


def _inv(M):
    R, t = M[:3, :3], M[:3, 3]
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R.T, -R.T @ t
    return out


def _orthonormal(M):
    """The nearest rotation (the files print 12 digits; the solver wants exact rotations)."""
    u, _, vt = np.linalg.svd(M[:3, :3])
    out = M.copy()
    out[:3, :3] = u @ vt
    return out


T_BS0, T_BS1 = _orthonormal(T_BS0), _orthonormal(T_BS1)
M_10 = _inv(T_BS1) @ T_BS0  # cam1_from_cam0
R_TRUE, T_TRUE = M_10[:3, :3].copy(), M_10[:3, 3].copy()
BASELINE_MM = float(np.linalg.norm(T_TRUE) * 1000)

CAM0 = Camera(K0, D0, SIZE)
CAM1 = Camera(K1, D1, SIZE)
FISH_SIZE = (512, 512)
FK0 = np.array([[190.978, 0, 254.932], [0, 190.973, 256.897], [0, 0, 1.0]])
FD0 = np.array([0.0034823894, 0.0007150348, -0.0020532361, 0.0002029367])
FK1 = np.array([[190.442, 0, 252.597], [0, 190.434, 254.917], [0, 0, 1.0]])
FD1 = np.array([0.0034003916, 0.0010106359, -0.0022050025, 0.0001761082])
FISH0 = Camera(FK0, FD0, FISH_SIZE, "fisheye")
FISH1 = Camera(FK1, FD1, FISH_SIZE, "fisheye")


def _Kf(fx, fy, cx, cy):
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


# Double sphere: the Kalibr wiki's example camchain (ds, distortion none, 1440x1080):
# intrinsics [xi, alpha, fu, fv, pu, pv].
DS_SIZE = (1440, 1080)
DS0 = Camera(_Kf(317.552559595926, 316.1745713358917, 724.8551471226007, 546.5708052642561),
             [-0.19963086018860057, 0.5924590037637837], DS_SIZE, "ds")
DS1 = Camera(_Kf(318.54033139830346, 317.0520130252999, 712.7496608380312, 557.2224352962965),
             [-0.19567833352036393, 0.5934771139662725], DS_SIZE, "ds")
# EUCM: EuRoC-like values of Basalt's eucm calibration, [alpha, beta].
EUCM0 = Camera(_Kf(460.7648, 459.4051, 365.8937, 249.3350), [0.5903, 1.1275], SIZE, "eucm")
EUCM1 = Camera(_Kf(459.5520, 458.0912, 379.4508, 255.9412), [0.5884, 1.1401], SIZE, "eucm")
# Mei (Kalibr omni + radtan): the Kalibr wiki's example cam1, [xi, fu, fv, pu, pv] and [k1, k2, r1, r2].
OMNI0 = Camera(_Kf(833.006, 830.345, 373.850, 253.749), [0.80065662, -0.33518750, 0.13211436, 0.00055967,
                                                           0.00057686], SIZE, "omni")
OMNI1 = Camera(_Kf(829.112, 827.904, 381.127, 249.013), [0.79581432, -0.32904871, 0.12803302, -0.00031562,
                                                           0.00041279], SIZE, "omni")


def project_matches(cam_l, cam_r, R, T, *, n=300, sigma_px=0.3, seed=0, depth=(0.4, 3.0)):
    """Pixel matches of random points seen by both cameras, with Gaussian noise (seeded).

    Points: a random pixel of the left image at a random distance along its ray (metres);
    kept when they project inside the right image.
    """
    rng = np.random.default_rng(seed)
    pl, pr = [], []
    while sum(len(p) for p in pl) < n:
        m = 4 * n
        pix = np.c_[rng.uniform(10, cam_l.width - 10, m), rng.uniform(10, cam_l.height - 10, m)]
        rays, _, valid = cam_l.pixels_to_rays(pix, return_valid=True)
        X = rays[valid] * rng.uniform(*depth, valid.sum())[:, None]  # distance along the ray (wide lenses)
        Xr = X @ np.asarray(R).T + np.asarray(T)
        q, ok = cam_r.rays_to_pixels(Xr, return_valid=True)
        inside = ok & (q[:, 0] > 5) & (q[:, 0] < cam_r.width - 5) & (q[:, 1] > 5) & (q[:, 1] < cam_r.height - 5)
        pl.append(pix[valid][inside])
        pr.append(q[inside])
    pl, pr = np.concatenate(pl)[:n], np.concatenate(pr)[:n]
    return pl + rng.normal(0, sigma_px, pl.shape), pr + rng.normal(0, sigma_px, pr.shape)


def write_matches_csv(path, pl, pr):
    rows = ["x_left,y_left,x_right,y_right"] + [f"{a:.6f},{b:.6f},{c:.6f},{d:.6f}" for (a, b), (c, d) in zip(pl, pr)]
    path.write_text("\n".join(rows) + "\n")


def _flow(values):
    return "[" + ", ".join(repr(float(v)) for v in np.asarray(values).ravel()) + "]"


def _rows(M, indent="  "):
    return "\n".join(f"{indent}- {_flow(row)}" for row in np.asarray(M))


def _fs_matrix(name, M, dt="d"):
    M = np.atleast_2d(np.asarray(M, float))
    return (f"{name}: !!opencv-matrix\n   rows: {M.shape[0]}\n   cols: {M.shape[1]}\n   dt: {dt}\n"
            f"   data: {_flow(M)}\n")


# ---------------------------------------------------------------------------
# Writers of fixtures, one per layout: each returns the list of files to give --intrinsics.


def opencv_stereo_calib(d, cams=(CAM0, CAM1)):
    """OpenCV samples/cpp/stereo_calib.cpp's intrinsics.yml: M1 D1 M2 D2, no image size."""
    text = "%YAML:1.0\n---\n"
    for i, c in ((1, cams[0]), (2, cams[1])):
        text += _fs_matrix(f"M{i}", c.K) + _fs_matrix(f"D{i}", np.r_[c.dist, 0.0].reshape(1, -1))
    (d / "intrinsics.yml").write_text(text)
    return [d / "intrinsics.yml"]


def opencv_single(d, cams=(CAM0, CAM1)):
    """Two outputs of OpenCV's calibration sample (camera_matrix ...), one per camera."""
    out = []
    for name, c in (("left_calib.yml", cams[0]), ("right_calib.yml", cams[1])):
        text = (f"%YAML:1.0\n---\ncalibration_time: \"x\"\nnr_of_frames: 20\nimage_width: {c.width}\n"
                f"image_height: {c.height}\nboard_width: 9\nboard_height: 6\nsquare_size: 25.\nflags: 0\n"
                f"fisheye_model: 0\n" + _fs_matrix("camera_matrix", c.K)
                + _fs_matrix("distortion_coefficients", np.r_[c.dist, 0.0].reshape(-1, 1))
                + "avg_reprojection_error: 0.2\n")
        (d / name).write_text(text)
        out.append(d / name)
    return out


def opencv_tutorial_xml(d, cams=(CAM0, CAM1)):
    """OpenCV 2.4's calibration tutorial output (out_camera_data.xml), one per camera, no .xml name."""
    out = []
    for name, c in (("cam_left.calib", cams[0]), ("cam_right.calib", cams[1])):
        def mat(key, M):
            M = np.atleast_2d(M)
            return (f"<{key} type_id=\"opencv-matrix\"><rows>{M.shape[0]}</rows><cols>{M.shape[1]}</cols>"
                    f"<dt>d</dt><data>{' '.join(repr(float(v)) for v in M.ravel())}</data></{key}>\n")
        text = ("<?xml version=\"1.0\"?>\n<opencv_storage>\n<Calibrate_Accuracy>0.3</Calibrate_Accuracy>\n"
                f"<image_Width>{c.width}</image_Width>\n<image_Height>{c.height}</image_Height>\n"
                + mat("Camera_Matrix", c.K) + mat("Distortion_Coefficients", np.r_[c.dist, 0.0].reshape(-1, 1))
                + "<Avg_Reprojection_Error>0.25</Avg_Reprojection_Error>\n</opencv_storage>\n")
        (d / name).write_text(text)
        out.append(d / name)
    return out


def opencv_json_with_units(d, cams=(CAM0, CAM1)):
    """cv2.FileStorage JSON with K1 D1 K2 D2 R T and T_units (metres)."""
    fs = cv2.FileStorage(str(d / "stereo.json"), cv2.FILE_STORAGE_WRITE)
    for i, c in ((1, cams[0]), (2, cams[1])):
        fs.write(f"K{i}", c.K)
        fs.write(f"D{i}", c.dist.reshape(1, -1))
        fs.write(f"image_width{i}", c.width)
        fs.write(f"image_height{i}", c.height)
    fs.write("R", R_TRUE)
    fs.write("T", T_TRUE.reshape(3, 1))
    fs.write("T_units", "m")
    fs.release()
    return [d / "stereo.json"]


def ros_pair(d, cams=(CAM0, CAM1), model="plumb_bob"):
    """ROS camera_calibration's left.yaml and right.yaml (R1 P1 / R2 P2 of cv2.stereoRectify)."""
    if cams[0].model == "fisheye":
        R1, R2, P1, P2, _ = cv2.fisheye.stereoRectify(cams[0].K, cams[0].dist.reshape(4, 1), cams[1].K, cams[1].dist.reshape(4, 1),
                                                      cams[0].size, R_TRUE, T_TRUE.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY)
    else:
        R1, R2, P1, P2, *_ = cv2.stereoRectify(cams[0].K, cams[0].dist, cams[1].K, cams[1].dist, cams[0].size,
                                               R_TRUE, T_TRUE.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    out = []
    for name, c, R, P in (("left.yaml", cams[0], R1, P1), ("right.yaml", cams[1], R2, P2)):
        dist = c.dist if (c.model == "fisheye" or model != "plumb_bob") else np.r_[c.dist, 0.0]
        text = (f"image_width: {c.width}\nimage_height: {c.height}\ncamera_name: narrow_stereo/{name[:-5]}\n"
                f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: {_flow(c.K)}\n"
                f"distortion_model: {model}\ndistortion_coefficients:\n  rows: 1\n  cols: {dist.size}\n"
                f"  data: {_flow(dist)}\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: {_flow(R)}\n"
                f"projection_matrix:\n  rows: 3\n  cols: 4\n  data: {_flow(P)}\n")
        (d / name).write_text(text)
        out.append(d / name)
    return out


def _kalibr_cam(c, indent="  "):
    """A Kalibr camera node (Kalibr wiki, supported models: intrinsics [xi, alpha | alpha, beta | xi,] fu fv pu pv)."""
    pin = [c.fx, c.fy, c.cx, c.cy]
    if c.model in ("ds", "eucm"):
        cm, intr, dm, coeffs = c.model, list(c.dist) + pin, "none", []
    elif c.model == "omni":
        cm, intr, dm, coeffs = "omni", [c.dist[0]] + pin, "radtan", c.dist[1:]
    else:
        cm, intr = "pinhole", pin
        dm, coeffs = ("equidistant" if c.model == "fisheye" else "radtan"), c.dist
    return (f"{indent}camera_model: {cm}\n{indent}intrinsics: {_flow(intr)}\n"
            f"{indent}distortion_model: {dm}\n{indent}distortion_coeffs: {_flow(coeffs)}\n"
            f"{indent}resolution: [{c.width}, {c.height}]\n")


def kalibr_camchain(d, cams=(CAM0, CAM1)):
    """Kalibr's camchain.yaml: cam1/T_cn_cnm1."""
    text = ("cam0:\n  cam_overlaps: [1]\n" + _kalibr_cam(cams[0]) + "  rostopic: /cam0/image_raw\n"
            "cam1:\n  T_cn_cnm1:\n" + _rows(M_10) + "\n  cam_overlaps: [0]\n" + _kalibr_cam(cams[1])
            + "  rostopic: /cam1/image_raw\n")
    (d / "camchain.yaml").write_text(text)
    return [d / "camchain.yaml"]


def kalibr_imucam(d, cams=(CAM0, CAM1)):
    """Kalibr's camchain-imucam.yaml without T_cn_cnm1: T_cam_imu of each camera (IMU = EuRoC's body)."""
    text = ("cam0:\n  T_cam_imu:\n" + _rows(_inv(T_BS0)) + "\n" + _kalibr_cam(cams[0])
            + "  timeshift_cam_imu: 0.0\ncam1:\n  T_cam_imu:\n" + _rows(_inv(T_BS1)) + "\n" + _kalibr_cam(cams[1])
            + "  timeshift_cam_imu: 0.0\n")
    (d / "camchain-imucam.yaml").write_text(text)
    return [d / "camchain-imucam.yaml"]


def openvins(d, cams=(CAM0, CAM1)):
    """OpenVINS' kalibr_imucam_chain.yaml: %YAML:1.0, T_imu_cam of each camera."""
    text = ("%YAML:1.0\n\ncam0:\n  T_imu_cam:\n" + _rows(T_BS0, "    ") + "\n" + _kalibr_cam(cams[0], "  ")
            + "  timeshift_cam_imu: 0.0\ncam1:\n  T_imu_cam:\n" + _rows(T_BS1, "    ") + "\n"
            + _kalibr_cam(cams[1], "  ") + "  timeshift_cam_imu: 0.0\n")
    (d / "kalibr_imucam_chain.yaml").write_text(text)
    return [d / "kalibr_imucam_chain.yaml"]


def euroc(d, cams=(CAM0, CAM1)):
    """EuRoC's mav0/cam0/sensor.yaml and mav0/cam1/sensor.yaml."""
    out = []
    for i, (c, T) in enumerate(((cams[0], T_BS0), (cams[1], T_BS1))):
        (d / f"cam{i}").mkdir(exist_ok=True)
        text = (f"%YAML:1.0\n# General sensor definitions.\nsensor_type: camera\ncomment: VI-Sensor cam{i} (MT9M034)\n\n"
                f"# Sensor extrinsics wrt. the body-frame.\nT_BS:\n  cols: 4\n  rows: 4\n  data: {_flow(T)}\n\n"
                f"# Camera specific definitions.\nrate_hz: 20\nresolution: [{c.width}, {c.height}]\n"
                f"camera_model: pinhole\nintrinsics: {_flow([c.fx, c.fy, c.cx, c.cy])} #fu, fv, cu, cv\n"
                f"distortion_model: radial-tangential\ndistortion_coefficients: {_flow(c.dist)}\n")
        (d / f"cam{i}" / "sensor.yaml").write_text(text)
        out.append(d / f"cam{i}" / "sensor.yaml")
    return out


def _camodocal(c, name):
    k = [float(v) for v in c.dist]
    if c.model == "omni":
        return (f"%YAML:1.0\n---\nmodel_type: MEI\ncamera_name: {name}\nimage_width: {c.width}\n"
                f"image_height: {c.height}\nmirror_parameters:\n   xi: {k[0]!r}\ndistortion_parameters:\n"
                f"   k1: {k[1]!r}\n   k2: {k[2]!r}\n   p1: {k[3]!r}\n   p2: {k[4]!r}\nprojection_parameters:\n"
                f"   gamma1: {c.fx!r}\n   gamma2: {c.fy!r}\n   u0: {c.cx!r}\n   v0: {c.cy!r}\n")
    if c.model == "fisheye":
        return (f"%YAML:1.0\n---\nmodel_type: KANNALA_BRANDT\ncamera_name: {name}\nimage_width: {c.width}\n"
                f"image_height: {c.height}\nprojection_parameters:\n   k2: {k[0]!r}\n   k3: {k[1]!r}\n"
                f"   k4: {k[2]!r}\n   k5: {k[3]!r}\n   mu: {c.fx!r}\n   mv: {c.fy!r}\n   u0: {c.cx!r}\n"
                f"   v0: {c.cy!r}\n")
    return (f"%YAML:1.0\n---\nmodel_type: PINHOLE\ncamera_name: {name}\nimage_width: {c.width}\n"
            f"image_height: {c.height}\ndistortion_parameters:\n   k1: {k[0]!r}\n   k2: {k[1]!r}\n"
            f"   p1: {k[2]!r}\n   p2: {k[3]!r}\nprojection_parameters:\n   fx: {c.fx!r}\n   fy: {c.fy!r}\n"
            f"   cx: {c.cx!r}\n   cy: {c.cy!r}\n")


def camodocal_pair(d, cams=(CAM0, CAM1)):
    """Two camodocal camera files (VINS-Fusion's cam0_pinhole.yaml, cam1_pinhole.yaml)."""
    out = []
    for i, c in enumerate(cams):
        (d / f"cam{i}_camodocal.yaml").write_text(_camodocal(c, f"cam{i}"))
        out.append(d / f"cam{i}_camodocal.yaml")
    return out


def vins_fusion(d, cams=(CAM0, CAM1)):
    """VINS-Fusion's euroc_stereo_imu_config.yaml: cam0_calib, cam1_calib, body_T_cam0/1 (= EuRoC T_BS)."""
    camodocal_pair(d, cams)
    text = ("%YAML:1.0\n\n#common parameters\nimu: 1\nnum_of_cam: 2\n\nimu_topic: \"/imu0\"\n"
            "image0_topic: \"/cam0/image_raw\"\nimage1_topic: \"/cam1/image_raw\"\noutput_path: \"~/output/\"\n\n"
            "cam0_calib: \"cam0_camodocal.yaml\"\ncam1_calib: \"cam1_camodocal.yaml\"\n"
            f"image_width: {cams[0].width}\nimage_height: {cams[0].height}\n\n"
            "estimate_extrinsic: 0\n\n" + _fs_matrix("body_T_cam0", T_BS0) + "\n" + _fs_matrix("body_T_cam1", T_BS1))
    (d / "euroc_stereo_imu_config.yaml").write_text(text)
    return [d / "euroc_stereo_imu_config.yaml"]


def orbslam2(d, cams=(CAM0, CAM1)):
    """ORB-SLAM2's Examples/Stereo/EuRoC.yaml: Camera.* (rectified), Camera.bf, LEFT.* and RIGHT.*."""
    R1, R2, P1, P2, *_ = cv2.stereoRectify(cams[0].K, cams[0].dist, cams[1].K, cams[1].dist, cams[0].size,
                                           R_TRUE, T_TRUE.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    P1, P2 = P1.tolist(), np.asarray(P2)
    text = (f"%YAML:1.0\n\nCamera.fx: {P1[0][0]!r}\nCamera.fy: {P1[1][1]!r}\nCamera.cx: {P1[0][2]!r}\n"
            f"Camera.cy: {P1[1][2]!r}\n\nCamera.k1: 0.0\nCamera.k2: 0.0\nCamera.p1: 0.0\nCamera.p2: 0.0\n\n"
            f"Camera.width: {cams[0].width}\nCamera.height: {cams[0].height}\nCamera.fps: 20.0\n"
            f"Camera.bf: {-float(P2[0, 3])!r}\nCamera.RGB: 1\nThDepth: 35\n\n"
            f"LEFT.height: {cams[0].height}\nLEFT.width: {cams[0].width}\n"
            + _fs_matrix("LEFT.D", np.r_[cams[0].dist, 0.0].reshape(1, -1)) + _fs_matrix("LEFT.K", cams[0].K)
            + _fs_matrix("LEFT.R", R1) + _fs_matrix("LEFT.P", np.array(P1))
            + f"\nRIGHT.height: {cams[1].height}\nRIGHT.width: {cams[1].width}\n"
            + _fs_matrix("RIGHT.D", np.r_[cams[1].dist, 0.0].reshape(1, -1)) + _fs_matrix("RIGHT.K", cams[1].K)
            + _fs_matrix("RIGHT.R", R2) + _fs_matrix("RIGHT.P", P2)
            + "\nORBextractor.nFeatures: 1200\nORBextractor.scaleFactor: 1.2\n")
    (d / "EuRoC.yaml").write_text(text)
    return [d / "EuRoC.yaml"]


def orbslam3(d, cams=(CAM0, CAM1)):
    """ORB-SLAM3's File.version 1.0 settings: Camera1.*, Camera2.*, Stereo.T_c1_c2 (= inv(cam1_from_cam0))."""
    fisheye = cams[0].model == "fisheye"
    text = "%YAML:1.0\n\nFile.version: \"1.0\"\n\n" + f"Camera.type: \"{'KannalaBrandt8' if fisheye else 'PinHole'}\"\n\n"
    for name, c in (("Camera1", cams[0]), ("Camera2", cams[1])):
        text += "".join(f"{name}.{k}: {v!r}\n" for k, v in (("fx", c.fx), ("fy", c.fy), ("cx", c.cx), ("cy", c.cy)))
        keys = ("k1", "k2", "k3", "k4") if fisheye else ("k1", "k2", "p1", "p2")
        text += "".join(f"{name}.{k}: {float(v)!r}\n" for k, v in zip(keys, c.dist)) + "\n"
    text += (f"Camera.width: {cams[0].width}\nCamera.height: {cams[0].height}\nCamera.fps: 20\nCamera.RGB: 1\n\n"
             "Stereo.ThDepth: 60.0\n" + _fs_matrix("Stereo.T_c1_c2", _inv(M_10), dt="f"))
    (d / "EuRoC_orbslam3.yaml").write_text(text)
    return [d / "EuRoC_orbslam3.yaml"]


def mrcal_pair(d, cams=(CAM0, CAM1)):
    """Two mrcal .cameramodel files (LENSMODEL_OPENCV5), the left one the reference (rt_cam_ref zero)."""
    out = []
    r = cv2.Rodrigues(R_TRUE)[0].ravel()
    for name, c, rt in (("left.cameramodel", cams[0], np.zeros(6)), ("right.cameramodel", cams[1], np.r_[r, T_TRUE])):
        intr = [c.fx, c.fy, c.cx, c.cy] + list(c.dist) + [0.0]
        text = ("# generated on 2024-01-01 with mrcal-calibrate-cameras\n{\n"
                "    'lensmodel':  'LENSMODEL_OPENCV5',\n"
                "    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....\n"
                f"    'intrinsics': {_flow(intr)},\n"
                "    # extrinsics are rt_fromref\n"
                f"    'extrinsics': {_flow(rt)},\n"
                f"    'imagersize': [ {c.width}, {c.height} ],\n"
                "    'icam_intrinsics': 0,\n}\n")
        (d / name).write_text(text)
        out.append(d / name)
    return out


def colmap_params(c):
    """COLMAP's OPENCV / OPENCV_FISHEYE parameters of a camera (COLMAP pixels: + 0.5)."""
    return [c.fx, c.fy, c.cx + 0.5, c.cy + 0.5] + list(c.dist)


def colmap_text(d, cams=(CAM0, CAM1)):
    model = "OPENCV_FISHEYE" if cams[0].model == "fisheye" else "OPENCV"
    lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
             "# Number of cameras: 2"]
    lines += [f"{i + 1} {model} {c.width} {c.height} " + " ".join(repr(float(v)) for v in colmap_params(c))
              for i, c in enumerate(cams)]
    (d / "cameras.txt").write_text("\n".join(lines) + "\n")
    return [d / "cameras.txt"]


def colmap_bin(d, cams=(CAM0, CAM1)):
    mid = 5 if cams[0].model == "fisheye" else 4
    raw = struct.pack("<Q", len(cams))
    for i, c in enumerate(cams):
        raw += struct.pack("<IiQQ", i + 1, mid, c.width, c.height) + struct.pack("<8d", *colmap_params(c))
    (d / "cameras.bin").write_bytes(raw)
    return [d / "cameras.bin"]


def _quat_xyzw(R):
    from stereo_ro import quaternion

    q = quaternion.canonical(quaternion.from_matrix(R))
    return q[1], q[2], q[3], q[0]


def basalt(d, cams=(FISH0, FISH1)):
    """Basalt's calibration.json (kb4 cameras, T_imu_cam = EuRoC's T_BS)."""
    import json

    def pose(M):
        qx, qy, qz, qw = _quat_xyzw(M[:3, :3])
        return {"px": M[0, 3], "py": M[1, 3], "pz": M[2, 3], "qx": qx, "qy": qy, "qz": qz, "qw": qw}

    def intr(c):
        if c.model in ("ds", "eucm"):
            names = ("xi", "alpha") if c.model == "ds" else ("alpha", "beta")
            return {"camera_type": c.model, "intrinsics": dict(fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy,
                                                               **dict(zip(names, map(float, c.dist))))}
        if c.model == "fisheye":
            return {"camera_type": "kb4", "intrinsics": dict(fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy,
                                                             **dict(zip(("k1", "k2", "k3", "k4"), c.dist)))}
        return {"camera_type": "pinhole", "intrinsics": dict(fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy)}

    data = {"value0": {"T_imu_cam": [pose(T_BS0), pose(T_BS1)], "intrinsics": [intr(c) for c in cams],
                       "resolution": [[c.width, c.height] for c in cams], "vignette": [],
                       "calib_accel_bias": [0.0] * 9, "calib_gyro_bias": [0.0] * 12, "imu_update_rate": 200.0,
                       "cam_time_offset_ns": 0}}
    (d / "calibration.json").write_text(json.dumps(data, indent=4, default=float))
    return [d / "calibration.json"]


def colmap_rig(d, cams=(CAM0, CAM1)):
    """COLMAP's rig_config.json (colmap rig_configurator) with the cameras' models and parameters."""
    import json

    from stereo_ro import quaternion

    model = "OPENCV_FISHEYE" if cams[0].model == "fisheye" else "OPENCV"
    q = quaternion.canonical(quaternion.from_matrix(R_TRUE))
    rig = [{"cameras": [
        {"image_prefix": "cam0/data/", "ref_sensor": True, "camera_model_name": model,
         "camera_params": [float(v) for v in colmap_params(cams[0])]},
        {"image_prefix": "cam1/data/", "camera_model_name": model,
         "camera_params": [float(v) for v in colmap_params(cams[1])],
         "cam_from_rig_rotation": [float(v) for v in q], "cam_from_rig_translation": [float(v) for v in T_TRUE]}]}]
    (d / "rig_config.json").write_text(json.dumps(rig, indent=2))
    return [d / "rig_config.json"]
