"""Calibration files of other tools: ROS camera_info, Kalibr camchain, JSON; and one reader for all.

:func:`read_calibration` detects the format from the content (not the name):

============================  ======================================================  ==============
format                        recognised by                                           parsed with
============================  ======================================================  ==============
OpenCV FileStorage            a ``!!opencv-matrix`` tag or a ``%YAML:1.0`` header     ``cv2.FileStorage``
                              with OpenCV keys (``M1 D1 M2 D2``, ``K1 D1 K2 D2``,
                              ``camera_matrix`` ...), see :mod:`.opencv_yaml`
ROS camera_info               ``camera_matrix: {rows, cols, data}``                   ``yaml.safe_load``
Kalibr camchain               ``cam0: {intrinsics, distortion_model, ...}``           ``yaml.safe_load``
stereo_ro JSON                ``"format": "stereo_ro.calibration"``                   ``json``
============================  ======================================================  ==============

Both ``%YAML:1.0`` (classic OpenCV, which PyYAML rejects: the header line is dropped
``%YAML:1.0`` line is dropped before parsing) and ``%YAML 1.2`` headers, or none, are accepted.

Conventions and units
---------------------
Every pose is ``X_right = R @ X_left + T``. ROS and Kalibr are metric in metres by definition:
the readers return ``T_units = "m"``. The writers convert a metric ``T`` to metres, refuse a
``T`` whose units are not known (``T_units`` None: set it first), and write a unit-length ``T``
(no metric scale) only with an extra key ``stereo_ro_T_units: unit`` that the readers honour.

- ROS: one ``camera_info`` file per camera, with the rectification ``R`` (``R1`` / ``R2`` of
  ``cv2.stereoRectify``) and ``P``; the right ``P`` has ``Tx = P[0, 3] = -fx' * B``
  (``B`` in metres: positive for a right camera at ``+x`` of the left one, so ``Tx`` is then
  negative; it is OpenCV's ``P2``). :func:`read_ros_pair` recovers ``R = R2^T R1`` and
  ``T = R2^T K'^-1 P2[:, 3]``.
- Kalibr: ``cam1/T_cn_cnm1`` (4x4) maps ``cam0`` points into ``cam1``: it is ``[R | T]``
  directly. Distortion ``radtan`` is OpenCV's 4-coefficient pinhole model, ``equidistant``
  is OpenCV's fisheye model; only ``camera_model: pinhole`` is supported.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ..camera import Camera
from ..errors import InputError
from . import bounded_yaml
from ._common import T_UNITS, as_matrix, check_rotation, convert_length, write_text_atomic
from .opencv_yaml import CONVENTION, rectify
from .strict import image_size, integer, numeric_array, short

__all__ = ["Calibration", "read_calibration", "detect_format", "read_ros_camera_info", "read_ros_pair",
           "write_ros_camera_info", "RosCameraInfo", "read_kalibr", "write_kalibr", "read_json", "write_json",
           "FORMATS"]

# Format families read (Calibration.format); stereo_ro.io.registry.KINDS has each layout.
FORMATS = ("opencv", "ros", "kalibr", "json", "euroc", "camodocal", "vins", "orbslam", "mrcal", "colmap", "basalt")
JSON_FORMAT = "stereo_ro.calibration"


@dataclass
class Calibration:
    """Two cameras (or one) and, when known, the pose of the right one.

    Attributes
    ----------
    left : Camera
    right : Camera or None
    R : (3, 3) ndarray or None
    T : (3,) ndarray or None
        ``X_right = R @ X_left + T``.
    T_units : str or None
        ``"unit"`` (``|T| = 1``), ``"mm"``, ``"m"``...; None when the file does not say.
    format : str
        One of :data:`FORMATS`.
    path : Path or None
    extra : dict
        Other values of the file (OpenCV keys, rectification, statistics).
    kind : str
        The layout within the format (``stereo_ro.io.registry``), e.g. ``"opencv_stereo_calib"``.
    paths : list of Path
        The file, or the two files (left, right).
    T_source : str or None
        What in which file gave ``R`` and ``T`` (e.g. ``"camchain.yaml: cam1/T_cn_cnm1"``).
    notes : list of str
        What the readers had to assume (reported as warnings).
    """

    left: Camera
    right: Camera | None = None
    R: np.ndarray | None = None
    T: np.ndarray | None = None
    T_units: str | None = None
    format: str = ""
    path: Path | None = None
    extra: dict = field(default_factory=dict)
    kind: str = ""
    paths: list = field(default_factory=list)
    T_source: str | None = None
    notes: list = field(default_factory=list)

    def T_in(self, units):
        """``T`` in ``units`` ("m", "mm", "cm"), converted; InputError when it has no metric scale."""
        if self.T is None:
            raise InputError(f"{self.path}: no translation")
        return convert_length(self.T, self.T_units, units)


# ---------------------------------------------------------------------------
# Detection and the common reader


def _yaml_load(path, text):
    """Safe, bounded load of a YAML mapping (:mod:`.bounded_yaml`), accepting OpenCV's ``%YAML:1.0`` line."""
    return bounded_yaml.load_mapping(path, text)


def detect_format(path):
    """The format family of a calibration file (``Calibration.format``), from its content."""
    from .registry import detect_kind

    return detect_kind(path)[0].family


def read_calibration(path, *, size=None):
    """Read cameras (and the pose, when present) from any supported calibration file.

    Parameters
    ----------
    path : str or Path, or a list of one or two of them
        Two files are the left and the right camera (:func:`stereo_ro.io.registry.read_calibration_files`).
    size : (width, height) or a pair of them, optional
        Image size for files that have none (stereo_calib's ``intrinsics.yml``); checked
        against the file's where it has one.

    Returns
    -------
    Calibration
        A single-camera file has ``right`` None (a ROS camera_info file keeps its
        rectification in ``extra``; :func:`read_ros_pair` reads a stereo pair).

    Raises
    ------
    InputError
        Missing, empty, malformed, unknown or incomplete file, naming it.
    """
    from .registry import read_calibration_files

    return read_calibration_files(path if isinstance(path, (list, tuple)) else [path], size)


def _document_of(path, family):
    from .registry import detect_kind

    kind, doc = detect_kind(path)
    if kind.family != family:
        label = {"ros": "ROS camera_info", "kalibr": "Kalibr camchain", "json": "stereo_ro JSON calibration"}[family]
        raise InputError(f"{doc.path}: not a {label} file (it looks like {kind.label})")
    return kind, doc


# ---------------------------------------------------------------------------
# ROS camera_info


@dataclass
class RosCameraInfo:
    """One ROS camera_info file: the camera, its rectification rotation and projection."""

    camera: Camera
    R_rect: np.ndarray
    P: np.ndarray
    name: str
    T_units: str = "m"


_ROS_MODELS = {"plumb_bob": ("pinhole", (5,)), "rational_polynomial": ("pinhole", (8,)),
               "equidistant": ("fisheye", (4,)), "fisheye": ("fisheye", (4,))}


def _ros_matrix(path, data, key, shape, required=True):
    node = data.get(key)
    if node is None:
        if required:
            raise InputError(f"{path}: ROS camera_info without {key}")
        return None
    if not isinstance(node, dict) or "data" not in node:
        raise InputError(f"{path}: {key} must be a mapping with rows, cols, data")
    if shape is None:
        return np.asarray(as_matrix(path, f"{key}/data", node["data"], (len(node["data"] or []),)))
    return as_matrix(path, f"{key}/data", node["data"], shape)


def _ros_from_data(path, data):
    for key in ("image_width", "image_height"):
        if key not in data:
            raise InputError(f"{path}: ROS camera_info needs an integer {key}")
        integer(f"{path}: {key}", data[key], minimum=1)
    K = _ros_matrix(path, data, "camera_matrix", (3, 3))
    model_name = data.get("distortion_model", "plumb_bob")
    if not isinstance(model_name, str) or model_name not in _ROS_MODELS:
        raise InputError(f"{path}: distortion_model {short(model_name)} is not one of {tuple(_ROS_MODELS)}")
    model, counts = _ROS_MODELS[model_name]
    D = _ros_matrix(path, data, "distortion_coefficients", None)
    if model_name == "plumb_bob" and D.size == 4:
        # ROS's camera_calibration writes plumb_bob with 5 coefficients (k1 k2 p1 p2 k3); 4 are
        # a fisheye calibration's k1..k4 under the wrong label (a hard-coded or edited model name).
        raise InputError(f"{path}: distortion_model plumb_bob with 4 coefficients {np.round(D, 6).tolist()}: "
                         "ROS writes plumb_bob with 5 (k1 k2 p1 p2 k3); 4 are a fisheye calibration's k1..k4 "
                         "mislabelled. Set distortion_model: equidistant if it is a fisheye calibration, "
                         "or add k3 = 0 if it is a pinhole one")
    if D.size not in counts and not (D.size == 0):
        raise InputError(f"{path}: distortion_model {model_name} takes {counts} coefficients, got {D.size}")
    try:
        cam = Camera(K, D, (data["image_width"], data["image_height"]), model)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    R_rect = _ros_matrix(path, data, "rectification_matrix", (3, 3), required=False)
    P = _ros_matrix(path, data, "projection_matrix", (3, 4), required=False)
    R_rect = np.eye(3) if R_rect is None else check_rotation(path, "rectification_matrix", R_rect)
    P = np.c_[K, np.zeros(3)] if P is None else P
    units = data.get("stereo_ro_T_units", "m")
    if units not in T_UNITS:
        raise InputError(f"{path}: stereo_ro_T_units must be one of {T_UNITS}, got {short(units)}")
    return RosCameraInfo(cam, R_rect, P, str(data.get("camera_name", "")), units)


def read_ros_camera_info(path):
    """Read one ROS camera_info YAML file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    RosCameraInfo
    """
    _, doc = _document_of(path, "ros")
    return _ros_from_data(doc.path, doc.fields)


def _ros_pair_pose(a, b):
    """The pose of two parsed ROS camera_info files (``registry.Parsed`` with ``extra`` R_rect, P)."""
    from .model import PoseSpec

    if a.extra["T_units"] != b.extra["T_units"]:
        raise InputError(f"{b.path}: stereo_ro_T_units {b.extra['T_units']!r} differs from {a.path}'s "
                         f"{a.extra['T_units']!r}")
    Kp = b.extra["P"][:, :3]
    if abs(np.linalg.det(Kp)) < 1e-12:
        raise InputError(f"{b.path}: projection_matrix has a singular left 3x3 block")
    T_rect = np.linalg.solve(Kp, b.extra["P"][:, 3])
    R = b.extra["R_rect"].T @ a.extra["R_rect"]
    T = b.extra["R_rect"].T @ T_rect
    if np.linalg.norm(T) == 0:
        return None  # two monocular files: no stereo pose
    return PoseSpec(R, T, a.extra["T_units"], f"{b.path.name}: projection_matrix (P2, Tx = -fx' * B) and "
                                             "rectification_matrix of both files")


def read_ros_pair(path_left, path_right):
    """Two ROS camera_info files of a rectified stereo pair: both cameras and the pose.

    ``R = R2^T R1``, ``T = R2^T K'^-1 P2[:, 3]`` (module notes), in metres.

    Returns
    -------
    Calibration
    """
    from .registry import read_calibration_files

    _document_of(path_left, "ros")
    _document_of(path_right, "ros")
    c = read_calibration_files([path_left, path_right])
    if c.R is None:
        raise InputError(f"{path_right}: projection_matrix has no baseline (P[0, 3] = 0): not the right camera "
                         "of a stereo pair")
    c.extra = {"R1": c.extra["R_rect"], "R2": c.extra["right_file"]["R_rect"], "P1": c.extra["P"],
               "P2": c.extra["right_file"]["P"]}
    return c


def _metres_or_unit(path, c, what="this format"):
    """``T`` in metres for the metric formats, and its units; InputError without a metric baseline.

    ROS and Kalibr readers take ``T`` as metres: a unit-length ``T`` would be read as a 1 m
    baseline (they ignore ``stereo_ro_T_units``), so it is refused.
    """
    if c.T_units is None:
        raise InputError(f"{path}: the units of T are not known (T_units is None); set them ('mm' or 'm') "
                         "before writing a metric format")
    if c.T_units == "unit":
        raise InputError(f"{path}: {what} needs a metric baseline (its readers take |T| = 1 as 1 metre); give "
                         "one with --baseline 120mm, --baseline from-calibration or rig.baseline_mm")
    return convert_length(c.T, c.T_units, "m"), "m"


def _ros_distortion(cam, path):
    d = np.asarray(cam.dist, dtype=float)
    if cam.model == "fisheye":
        return "equidistant", d
    if cam.model != "pinhole":
        # ROS's distortion models are OpenCV's: a ds, eucm or omni camera written as plumb_bob
        # would be read as a different lens by every ROS node.
        raise InputError(f"{path}: ROS camera_info cannot hold a {cam.model} camera (plumb_bob, "
                         "rational_polynomial and equidistant only); write kalibr or basalt instead")
    if d.size == 0:
        return "plumb_bob", np.zeros(5)
    if d.size == 4:
        return "plumb_bob", np.r_[d, 0.0]
    if d.size == 5:
        return "plumb_bob", d
    if d.size > 8 and np.any(d[8:] != 0):
        raise InputError(f"{path}: ROS camera_info cannot hold {d.size} non-zero distortion coefficients "
                         "(thin prism / tilt); rational_polynomial has 8")
    return "rational_polynomial", d[:8]


def _ros_text(cam, name, R_rect, P, units):
    model, d = _ros_distortion(cam, name)

    def mat(a, rows, cols):
        return {"rows": rows, "cols": cols, "data": [float(x) for x in np.asarray(a, float).ravel()]}

    data = {"image_width": int(cam.width), "image_height": int(cam.height), "camera_name": name,
            "camera_matrix": mat(cam.K, 3, 3), "distortion_model": model,
            "distortion_coefficients": mat(d, 1, d.size), "rectification_matrix": mat(R_rect, 3, 3),
            "projection_matrix": mat(P, 3, 4)}
    if units != "m":
        data["stereo_ro_T_units"] = units
    head = (f"# ROS camera_info written by stereo_ro. Stereo convention: {CONVENTION}.\n"
            "# rectification_matrix / projection_matrix: cv2.stereoRectify's R1, P1 (left) or R2, P2 (right);\n"
            f"# the right P[0, 3] = Tx = -fx' * B, B in {'metres' if units == 'm' else units}.\n")
    return head + yaml.safe_dump(data, sort_keys=False, default_flow_style=None)


def write_ros_camera_info(path_left, path_right, calibration, *, names=("left", "right"), alpha=-1.0):
    """Write a stereo pair as two ROS camera_info YAML files (real R and P from the rectification).

    Parameters
    ----------
    path_left, path_right : str or Path
    calibration : Calibration
        Both cameras, ``R`` and ``T``. A metric ``T`` is written in metres; a unit-length
        one as is, with ``stereo_ro_T_units: unit``.
    names : (str, str)
        ``camera_name`` of each file.
    alpha : float
        ``cv2.stereoRectify``'s free scaling.
    """
    c = calibration
    if c.right is None or c.R is None or c.T is None:
        raise InputError(f"{path_left}: a ROS stereo pair needs two cameras, R and T")
    T, units = _metres_or_unit(path_left, c, "ROS camera_info")
    rect = rectify(c.left, c.right, c.R, T, alpha=alpha)
    if rect is None:
        raise InputError(f"{path_left}: OpenCV cannot rectify a pinhole and a fisheye camera together")
    write_text_atomic(path_left, _ros_text(c.left, names[0], rect["R1"], rect["P1"], units))
    write_text_atomic(path_right, _ros_text(c.right, names[1], rect["R2"], rect["P2"], units))


# ---------------------------------------------------------------------------
# JSON


def _cam_json(cam):
    return {"model": cam.model, "K": np.asarray(cam.K).tolist(), "dist": np.asarray(cam.dist).tolist(),
            "size": [int(cam.width), int(cam.height)]}


def _json_number(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_json(path, calibration, *, extra=None):
    """Write a calibration (cameras, pose, units) as stereo_ro JSON.

    Parameters
    ----------
    path : str or Path
    calibration : Calibration
    extra : dict, optional
        More JSON-serialisable values (arrays allowed) stored under ``"extra"``.
    """
    c = calibration
    data = {"format": JSON_FORMAT, "version": 1, "convention": CONVENTION,
            "left": _cam_json(c.left), "right": None if c.right is None else _cam_json(c.right),
            "R": None if c.R is None else np.asarray(c.R).tolist(),
            "T": None if c.T is None else np.asarray(c.T).ravel().tolist(), "T_units": c.T_units,
            "extra": {k: _json_number(v) for k, v in (extra or {}).items()}}
    write_text_atomic(path, json.dumps(data, indent=2) + "\n")


def _json_camera(path, key, node):
    if not isinstance(node, dict):
        raise InputError(f"{path}: {key} must be an object with model, K, dist, size")
    K = numeric_array(f"{path}: {key}.K", node.get("K"), (3, 3))
    dist = None if node.get("dist") is None else numeric_array(f"{path}: {key}.dist", node["dist"]).ravel()
    size = image_size(f"{path}: {key}.size", node.get("size"))
    try:
        return Camera(K, dist, size, node.get("model", "pinhole"))
    except InputError as exc:
        raise InputError(f"{path}: {key}: {exc}") from None


def _json_from_data(path, data):
    left = _json_camera(path, "left", data.get("left"))
    right = None if data.get("right") is None else _json_camera(path, "right", data["right"])
    R = T = None
    if data.get("R") is not None:
        R = check_rotation(path, "R", as_matrix(path, "R", data["R"], (3, 3)))
    if data.get("T") is not None:
        T = as_matrix(path, "T", data["T"], (3,))
    units = data.get("T_units")
    if units is not None and units not in T_UNITS:
        raise InputError(f"{path}: T_units must be one of {T_UNITS}, got {short(units)}")
    return Calibration(left, right, R, T, units, "json", path, dict(data.get("extra") or {}))


def read_json(path):
    """Read stereo_ro JSON written by :func:`write_json`.

    Returns
    -------
    Calibration
    """
    _, doc = _document_of(path, "json")
    return _json_from_data(doc.path, doc.fields)


from .kalibr import read_kalibr, write_kalibr  # noqa: E402  (kalibr.py uses this module's Calibration)
