"""ASL-family files: Kalibr / OpenVINS camchains and EuRoC (ASL) ``sensor.yaml``.

Kalibr camchain (``camchain.yaml``, ``camchain-imucam.yaml``; OpenVINS' ``kalibr_imucam_chain.yaml``)
------------------------------------------------------------------------------------------------
``camN: {camera_model, intrinsics, distortion_model, distortion_coeffs, resolution, ...}``.
Models (Kalibr wiki, "supported models"), with stereo_ro's parameters:

=================  ==========================  =================  =========================
camera_model       intrinsics                  distortion_model   stereo_ro model, dist
=================  ==========================  =================  =========================
pinhole            fu fv pu pv                 radtan k1 k2 r1 r2  pinhole [k1 k2 p1 p2]
pinhole            fu fv pu pv                 equidistant k1..k4  fisheye [k1 k2 k3 k4]
pinhole            fu fv pu pv                 none                pinhole []
omni (Mei)         xi fu fv pu pv              radtan / none       omni [xi k1 k2 p1 p2]
ds (double sphere) xi alpha fu fv pu pv        none                ds [xi alpha]
eucm               alpha beta fu fv pu pv      none                eucm [alpha beta]
=================  ==========================  =================  =========================

Poses (Kalibr wiki, "yaml formats"): ``cam1/T_cn_cnm1`` maps ``cam0`` coordinates into ``cam1``
(``X_cam1 = T X_cam0``: it is ``[R | T]`` directly); ``T_cam_imu`` maps IMU coordinates into the
camera, so ``cam1_from_cam0 = T_cam1_imu inv(T_cam0_imu)``; OpenVINS writes ``T_imu_cam`` (camera
to IMU, OpenVINS docs "Sensor calibration"), so ``cam1_from_cam0 = inv(T_imu_cam1) T_imu_cam0``.
Metres throughout. The writer adds ``cam_overlaps`` (Kalibr's ``kalibr_camera_validator`` needs it).

EuRoC / ASL ``sensor.yaml`` (Burri et al., "The EuRoC micro aerial vehicle datasets", IJRR 2016)
------------------------------------------------------------------------------------------------
``sensor_type: camera``, ``T_BS`` (sensor to body: ``X_B = T_BS X_S``, a ``{rows, cols, data}``
matrix), ``resolution``, ``camera_model: pinhole``, ``intrinsics: [fu, fv, cu, cv]``,
``distortion_model: radial-tangential`` (or ``equidistant``), ``distortion_coefficients``. One
file per camera; two give the pose ``inv(T_BS_right) T_BS_left``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from ..errors import InputError
from ._common import as_matrix, write_text_atomic
from .model import CameraSpec, invert_rigid, pose_from_matrix
from .registry import Kind, as_parsed, register

__all__ = ["read_kalibr", "write_kalibr", "kalibr_camera_spec", "KALIBR_MODELS"]

# camera_model -> (intrinsic names before fu fv pu pv)
KALIBR_MODELS = {"pinhole": (), "omni": ("xi",), "ds": ("xi", "alpha"), "eucm": ("alpha", "beta")}
_DISTORTIONS = {"radtan": 4, "radial-tangential": 4, "plumb_bob": 4, "equidistant": 4, "fisheye": 4, "none": 0}


def kalibr_camera_spec(path, key, node, intrinsics_key="intrinsics", coeffs_key="distortion_coeffs"):
    """A CameraSpec from a Kalibr camera node (or EuRoC's, with other key names)."""
    if not isinstance(node, dict):
        raise InputError(f"{path}: {key} must be a mapping")
    cm = node.get("camera_model", "pinhole")
    if cm not in KALIBR_MODELS:
        raise InputError(f"{path}: {key}/camera_model {cm!r} is not supported ({', '.join(KALIBR_MODELS)})")
    pre = KALIBR_MODELS[cm]
    vals = as_matrix(path, f"{key}/{intrinsics_key}", node.get(intrinsics_key, []), (len(pre) + 4,))
    extra, (fu, fv, pu, pv) = vals[:len(pre)], vals[len(pre):]
    dm = node.get("distortion_model", "none" if cm in ("ds", "eucm") else "radtan")
    if dm not in _DISTORTIONS:
        raise InputError(f"{path}: {key}/distortion_model {dm!r} is not supported "
                         f"({', '.join(d for d in _DISTORTIONS if d != 'plumb_bob')})")
    raw = node.get(coeffs_key)
    coeffs = as_matrix(path, f"{key}/{coeffs_key}", [] if raw is None else raw,
                       (len(raw) if isinstance(raw, (list, np.ndarray)) else 0,))
    if dm == "none":
        coeffs = np.zeros(0)
    elif coeffs.size != 4:
        raise InputError(f"{path}: {key}/{coeffs_key}: {dm} takes 4 coefficients, got {coeffs.size}")
    if cm == "pinhole":
        model, dist = ("fisheye", coeffs) if dm in ("equidistant", "fisheye") else ("pinhole", coeffs)
    elif cm == "omni":
        if dm not in ("radtan", "radial-tangential", "none"):
            raise InputError(f"{path}: {key}: the omni model takes radtan distortion, not {dm!r}")
        model, dist = "omni", np.r_[extra, coeffs if coeffs.size else np.zeros(4)]
    else:
        if dm != "none":
            raise InputError(f"{path}: {key}: the {cm} model takes distortion_model none, not {dm!r}")
        model, dist = cm, extra
    res = node.get("resolution")
    if isinstance(res, np.ndarray):
        res = [int(v) for v in res.ravel()]
    if not (isinstance(res, list) and len(res) == 2 and all(isinstance(v, int) for v in res)):
        raise InputError(f"{path}: {key}/resolution must be [width, height], got {res!r}")
    K = np.array([[fu, 0.0, pu], [0.0, fv, pv], [0.0, 0.0, 1.0]])
    return CameraSpec(model, K, np.asarray(dist, float), tuple(res), key)


def _matrix4(path, key, value):
    if isinstance(value, dict) and "data" in value:  # EuRoC's {rows, cols, data}
        value = value["data"]
    return as_matrix(path, key, value, (4, 4))


def _is_kalibr(doc):
    f = doc.fields
    return isinstance(f, dict) and isinstance(f.get("cam0"), dict) and "intrinsics" in f["cam0"]


def _parse_kalibr(doc):
    p, f = doc.path, doc.fields
    names = sorted((k for k in f if isinstance(k, str) and k.startswith("cam") and k[3:].isdigit()),
                   key=lambda k: int(k[3:]))
    specs = [kalibr_camera_spec(p, "cam0", f["cam0"])]
    notes = []
    pose = None
    if "cam1" in f:
        c0, c1 = f["cam0"], f["cam1"]
        specs.append(kalibr_camera_spec(p, "cam1", c1))
        units = c1.get("stereo_ro_T_units", "m")
        if "T_cn_cnm1" in c1:
            pose = pose_from_matrix(p, "cam1/T_cn_cnm1", _matrix4(p, "cam1/T_cn_cnm1", c1["T_cn_cnm1"]), units)
        elif "T_cam_imu" in c0 and "T_cam_imu" in c1:
            M = _matrix4(p, "cam1/T_cam_imu", c1["T_cam_imu"]) @ invert_rigid(_matrix4(p, "cam0/T_cam_imu",
                                                                                      c0["T_cam_imu"]))
            pose = pose_from_matrix(p, "cam1/T_cam_imu inv(cam0/T_cam_imu)", M, "m")
        elif "T_imu_cam" in c0 and "T_imu_cam" in c1:
            M = invert_rigid(_matrix4(p, "cam1/T_imu_cam", c1["T_imu_cam"])) @ _matrix4(p, "cam0/T_imu_cam",
                                                                                        c0["T_imu_cam"])
            pose = pose_from_matrix(p, "inv(cam1/T_imu_cam) cam0/T_imu_cam", M, "m")
        else:
            raise InputError(f"{p}: cam1 has no T_cn_cnm1, and cam0 and cam1 have no T_cam_imu (Kalibr) or "
                             "T_imu_cam (OpenVINS) to give the pose")
        if pose.units not in ("m", "mm", "cm", "unit"):
            raise InputError(f"{p}: cam1/stereo_ro_T_units must be one of ('unit', 'm', 'mm', 'cm'), "
                             f"got {pose.units!r}")
    if len(names) > 2:
        notes.append(f"{p.name}: {len(names)} cameras; cam0 and cam1 are used")
    return as_parsed("kalibr", p, specs, pose, notes=notes)


def _is_euroc(doc):
    f = doc.fields
    return isinstance(f, dict) and "T_BS" in f and ("intrinsics" in f or f.get("sensor_type") == "camera")


def _parse_euroc(doc):
    p, f = doc.path, doc.fields
    if f.get("sensor_type", "camera") != "camera":
        raise InputError(f"{p}: sensor_type {f.get('sensor_type')!r}: an ASL sensor.yaml of a camera is needed")
    spec = kalibr_camera_spec(p, "camera", f, "intrinsics", "distortion_coefficients")
    T_BS = _matrix4(p, "T_BS", f["T_BS"])
    pose_from_matrix(p, "T_BS", T_BS)  # a rigid transform
    return as_parsed("euroc", p, [spec], ref_from_cam=[T_BS], extra={"ref_from_cam_key": "T_BS"})


register(Kind("kalibr", "Kalibr/OpenVINS camchain", "kalibr",
              ("cam0", "cam0.camera_model", "cam0.intrinsics", "cam0.distortion_model", "cam0.distortion_coeffs",
               "cam0.resolution"), _is_kalibr, _parse_kalibr))
register(Kind("euroc", "EuRoC/ASL sensor.yaml", "euroc",
              ("sensor_type", "T_BS", "resolution", "camera_model", "intrinsics", "distortion_model",
               "distortion_coefficients"), _is_euroc, _parse_euroc))


def read_kalibr(path):
    """Read a Kalibr / OpenVINS camchain (module notes).

    Returns
    -------
    Calibration
        ``T`` in metres (``T_units="m"``) unless the file says ``stereo_ro_T_units``.
    """
    from .formats import _document_of, read_calibration

    _document_of(path, "kalibr")
    return read_calibration(path)


def _kalibr_node(cam, path):
    d = np.asarray(cam.dist, dtype=float)
    intr = [cam.fx, cam.fy, cam.cx, cam.cy]
    if cam.model == "fisheye":
        return {"camera_model": "pinhole", "intrinsics": intr, "distortion_model": "equidistant",
                "distortion_coeffs": [float(x) for x in d]}
    if cam.model == "omni":
        return {"camera_model": "omni", "intrinsics": [float(d[0])] + intr, "distortion_model": "radtan",
                "distortion_coeffs": [float(x) for x in d[1:5]]}
    if cam.model in ("ds", "eucm"):
        return {"camera_model": cam.model, "intrinsics": [float(x) for x in d[:2]] + intr,
                "distortion_model": "none", "distortion_coeffs": []}
    if cam.model != "pinhole":
        raise InputError(f"{path}: Kalibr has no {cam.model!r} camera model")
    if d.size == 0:
        d = np.zeros(4)
    elif d.size > 4:
        if np.any(d[4:] != 0):
            raise InputError(f"{path}: Kalibr radtan has 4 coefficients (k1 k2 p1 p2); this camera has "
                             f"non-zero k3 or higher ({d.size} coefficients)")
        d = d[:4]
    return {"camera_model": "pinhole", "intrinsics": intr, "distortion_model": "radtan",
            "distortion_coeffs": [float(x) for x in d]}


def write_kalibr(path, calibration, *, topics=("/cam0/image_raw", "/cam1/image_raw")):
    """Write a Kalibr camchain YAML (``T_cn_cnm1 = [R T; 0 1]``, ``T`` in metres, ``cam_overlaps``).

    Parameters
    ----------
    path : str or Path
    calibration : Calibration
        A two-camera calibration needs a metric ``T`` (Kalibr reads ``T`` as metres).
    topics : (str, str)
        ``rostopic`` entries.
    """
    from .formats import _metres_or_unit

    c = calibration
    two = c.right is not None
    node0 = {"cam_overlaps": [1]} if two else {}
    node0.update(_kalibr_node(c.left, path))
    node0.update({"resolution": [int(c.left.width), int(c.left.height)], "rostopic": topics[0]})
    data = {"cam0": node0}
    if two:
        if c.R is None or c.T is None:
            raise InputError(f"{path}: a Kalibr camchain with cam1 needs R and T")
        T, _ = _metres_or_unit(path, c, "a Kalibr camchain")
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = c.R, T
        node = {"T_cn_cnm1": [[float(x) for x in row] for row in M], "cam_overlaps": [0]}
        node.update(_kalibr_node(c.right, path))
        node.update({"resolution": [int(c.right.width), int(c.right.height)], "rostopic": topics[1]})
        data["cam1"] = node
    head = ("# Kalibr camchain written by stereo_ro. cam1/T_cn_cnm1 maps cam0 points into cam1: "
            "X_cam1 = R X_cam0 + T (metres).\n")
    write_text_atomic(Path(path), head + yaml.safe_dump(data, sort_keys=False, default_flow_style=None))
