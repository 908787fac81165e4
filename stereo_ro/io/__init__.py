"""Calibration files: OpenCV FileStorage (stereo_calib's intrinsics.yml / extrinsics.yml), ROS
camera_info, Kalibr/OpenVINS camchains, EuRoC sensor.yaml, camodocal/VINS-Fusion, ORB-SLAM2/3,
mrcal, COLMAP, Basalt and stereo_ro JSON, read (the kind recognised from the content,
:mod:`.registry`) and written with one convention (docs/FORMATS.md).

``X_right = R @ X_left + T`` everywhere (``cv2.stereoCalibrate``); Horn's baseline
``b = -T / |T|``; quaternions ``(w, x, y, z)``. ``T`` has unit length unless a metric baseline
is known, and every file says which (``T_units``). This is the OpenCV front end: the math core
never imports it.

Examples
--------
>>> import numpy as np, tempfile, os
>>> from stereo_ro import Camera
>>> from stereo_ro.io import write_extrinsics, read_extrinsics
>>> cam = Camera(np.array([[500., 0, 320], [0, 500, 240], [0, 0, 1]]), np.zeros(5), (640, 480))
>>> R, t = np.eye(3), np.array([-1.0, 0.0, 0.0])
>>> with tempfile.TemporaryDirectory() as d:
...     path = os.path.join(d, "extrinsics.yml")
...     _ = write_extrinsics(path, (R, t), cam, cam, baseline_mm=120.0)
...     ext = read_extrinsics(path)
>>> ext.T.tolist(), ext.T_units
([-120.0, 0.0, 0.0], 'mm')
"""

from .formats import (FORMATS, Calibration, RosCameraInfo, detect_format, read_calibration, read_json,
                      read_kalibr, read_ros_camera_info, read_ros_pair, write_json, write_kalibr,
                      write_ros_camera_info)
from .basalt import write_basalt
from .colmap import write_colmap_cameras
from .mrcal import write_mrcal
from .orbslam import write_orbslam3
from .registry import detect_kind, read_calibration_files
from .opencv_yaml import (CONVENTION, HEADERS, Extrinsics, read_extrinsics, read_filestorage,
                          read_opencv_cameras, rectify, write_extrinsics, write_intrinsics)

__all__ = [
    "write_extrinsics", "write_intrinsics", "read_extrinsics", "read_opencv_cameras", "read_filestorage",
    "rectify", "Extrinsics", "HEADERS", "CONVENTION",
    "Calibration", "read_calibration", "detect_format", "read_ros_camera_info", "read_ros_pair",
    "write_ros_camera_info", "RosCameraInfo", "read_kalibr", "write_kalibr", "read_json", "write_json",
    "FORMATS", "write_orbslam3", "write_mrcal", "write_colmap_cameras", "write_basalt", "detect_kind",
    "read_calibration_files",
]
