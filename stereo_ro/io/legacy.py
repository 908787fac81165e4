"""The registry's kinds for OpenCV FileStorage layouts, ROS camera_info and stereo_ro JSON.

The parsing itself lives where it did (:mod:`.opencv_yaml`, :mod:`.formats`); this module only
tells the registry how to recognise each layout and turns the result into a ``Parsed``.
"""

from __future__ import annotations

from .model import CameraSpec
from .registry import Kind, as_parsed, register


def _fs_fields(doc):
    return doc.fields if doc.syntax in ("filestorage", "yaml") and isinstance(doc.fields, dict) else None


def _opencv_match(*keys):
    def match(doc):
        f = _fs_fields(doc)
        return f is not None and all(k in f for k in keys) and not isinstance(f.get(keys[0]), dict)
    return match


def _opencv_parse(name):
    def parse(doc):
        from .opencv_yaml import opencv_camera_specs

        specs, pose = opencv_camera_specs(doc.path, doc.fields)
        return as_parsed(name, doc.path, specs, pose, extra=dict(doc.fields))
    return parse


def _is_ros(doc):
    f = doc.fields
    cm = f.get("camera_matrix") if isinstance(f, dict) else None
    return isinstance(cm, dict) and "data" in cm


def _parse_ros(doc):
    from .formats import _ros_from_data

    info = _ros_from_data(doc.path, doc.fields)
    cam = info.camera
    spec = CameraSpec(cam.model, cam.K, cam.dist, cam.size, "the camera")
    return as_parsed("ros", doc.path, [spec], extra={"R_rect": info.R_rect, "P": info.P, "camera_name": info.name,
                                                     "T_units": info.T_units})


def _is_json(doc):
    from .formats import JSON_FORMAT

    return doc.syntax == "json" and doc.fields.get("format") == JSON_FORMAT


def _parse_json(doc):
    from .formats import _json_from_data
    from .model import PoseSpec

    c = _json_from_data(doc.path, doc.fields)
    specs = [CameraSpec(cam.model, cam.K, cam.dist, cam.size, side)
             for cam, side in ((c.left, "left"), (c.right, "right")) if cam is not None]
    pose = None if c.R is None or c.T is None else PoseSpec(c.R, c.T, c.T_units, f"R, T (T_units: {c.T_units})")
    return as_parsed("json", doc.path, specs, pose, extra=c.extra)


register(Kind("json", "stereo_ro JSON", "json", ("format", "left", "right", "R", "T"), _is_json, _parse_json))
register(Kind("opencv_stereo_calib", "OpenCV stereo_calib intrinsics (M1 D1 M2 D2)", "opencv",
              ("M1", "D1", "M2", "D2"), _opencv_match("M1", "M2"), _opencv_parse("opencv_stereo_calib")))
register(Kind("opencv_k1k2", "OpenCV K1 D1 K2 D2", "opencv", ("K1", "D1", "K2", "D2"), _opencv_match("K1", "K2"),
              _opencv_parse("opencv_k1k2")))
register(Kind("opencv_camera", "OpenCV calibration output (camera_matrix)", "opencv",
              ("camera_matrix", "distortion_coefficients", "image_width", "image_height"),
              _opencv_match("camera_matrix"), _opencv_parse("opencv_camera")))
register(Kind("opencv_tutorial", "OpenCV 2.4 tutorial output (Camera_Matrix)", "opencv",
              ("Camera_Matrix", "Distortion_Coefficients", "image_Width", "image_Height"),
              _opencv_match("Camera_Matrix"), _opencv_parse("opencv_tutorial")))
register(Kind("opencv_extrinsics", "OpenCV extrinsics (R T, no camera)", "opencv", (),
              lambda d: d.syntax == "filestorage" and "R" in d.fields and "T" in d.fields,
              _opencv_parse("opencv_extrinsics")))
register(Kind("ros", "ROS camera_info", "ros",
              ("image_width", "image_height", "camera_matrix", "camera_matrix.data", "distortion_model",
               "distortion_coefficients"), _is_ros, _parse_ros))
