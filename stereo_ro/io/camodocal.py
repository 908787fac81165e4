"""camodocal camera files (VINS-Mono / VINS-Fusion) and VINS-Fusion's stereo configuration.

camodocal (``model_type``; OpenCV FileStorage YAML)
    ``PINHOLE``: ``distortion_parameters {k1 k2 p1 p2}``, ``projection_parameters {fx fy cx cy}``;
    ``PINHOLE_FULL``: ``k1..k6 p1 p2`` (OpenCV's 8-coefficient order ``k1 k2 p1 p2 k3 k4 k5 k6``);
    ``KANNALA_BRANDT``: ``projection_parameters {k2 k3 k4 k5 mu mv u0 v0}``: camodocal counts the
    odd powers of theta from ``k1 = 1``, so ``k2..k5`` are OpenCV fisheye's ``k1..k4``, and
    ``mu mv u0 v0`` are ``fx fy cx cy``; ``MEI``: ``mirror_parameters {xi}``, ``distortion_parameters
    {k1 k2 p1 p2}``, ``projection_parameters {gamma1 gamma2 u0 v0}`` (stereo_ro's ``omni``
    ``[xi, k1, k2, p1, p2]``). ``image_width``, ``image_height``.
VINS-Fusion configuration
    ``cam0_calib``, ``cam1_calib`` (camodocal files, relative to the configuration's folder) and
    ``body_T_cam0``, ``body_T_cam1`` (4x4, the camera in the body frame: ``X_body = body_T_cam X_cam``,
    as the configs' comments and VINS-Fusion's ``ric``/``tic`` say), so the pose is
    ``inv(body_T_cam1) body_T_cam0``.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ._common import as_matrix
from .model import CameraSpec, invert_rigid, pose_from_matrix
from .registry import Kind, as_parsed, register, parse_file

__all__ = []


def _group(path, f, key, names):
    node = f.get(key)
    if not isinstance(node, dict):
        raise InputError(f"{path}: camodocal {f.get('model_type')} file without {key}")
    out = []
    for n in names:
        if node.get(n) is None:
            raise InputError(f"{path}: {key} has no {n}")
        try:
            out.append(float(node[n]))
        except (TypeError, ValueError):
            raise InputError(f"{path}: {key}/{n} is not a number") from None
    a = np.array(out)
    if not np.all(np.isfinite(a)):
        raise InputError(f"{path}: {key} contains NaN or inf")
    return a


def _K(fx, fy, cx, cy):
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def camodocal_spec(path, f):
    """The CameraSpec of a camodocal camera file's fields (module notes)."""
    model = str(f.get("model_type", "")).upper()
    w, h = f.get("image_width"), f.get("image_height")
    size = (int(w), int(h)) if w is not None and h is not None else None
    name = str(f.get("camera_name") or "camera")
    if model == "PINHOLE":
        d = _group(path, f, "distortion_parameters", ("k1", "k2", "p1", "p2"))
        return CameraSpec("pinhole", _K(*_group(path, f, "projection_parameters", ("fx", "fy", "cx", "cy"))), d,
                          size, name)
    if model == "PINHOLE_FULL":
        k = _group(path, f, "distortion_parameters", ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2"))
        d = np.r_[k[0], k[1], k[6], k[7], k[2], k[3], k[4], k[5]]
        return CameraSpec("pinhole", _K(*_group(path, f, "projection_parameters", ("fx", "fy", "cx", "cy"))), d,
                          size, name)
    if model == "KANNALA_BRANDT":
        p = _group(path, f, "projection_parameters", ("k2", "k3", "k4", "k5", "mu", "mv", "u0", "v0"))
        return CameraSpec("fisheye", _K(*p[4:]), p[:4], size, name)
    if model == "MEI":
        xi = _group(path, f, "mirror_parameters", ("xi",))
        d = _group(path, f, "distortion_parameters", ("k1", "k2", "p1", "p2"))
        K = _K(*_group(path, f, "projection_parameters", ("gamma1", "gamma2", "u0", "v0")))
        return CameraSpec("omni", K, np.r_[xi, d], size, name)
    raise InputError(f"{path}: camodocal model_type {f.get('model_type')!r} is not supported "
                     "(PINHOLE, PINHOLE_FULL, KANNALA_BRANDT, MEI)")


def _is_camodocal(doc):
    f = doc.fields
    return isinstance(f, dict) and "model_type" in f and "projection_parameters" in f


def _parse_camodocal(doc):
    return as_parsed("camodocal", doc.path, [camodocal_spec(doc.path, doc.fields)])


def _is_vins(doc):
    f = doc.fields
    return isinstance(f, dict) and "cam0_calib" in f


def _parse_vins(doc):
    p, f = doc.path, doc.fields
    n = int(f.get("num_of_cam", 2 if "cam1_calib" in f else 1) or 1)
    specs, ref = [], []
    for i in range(min(n, 2)):
        key = f"cam{i}_calib"
        if not f.get(key):
            raise InputError(f"{p}: num_of_cam is {n} but there is no {key}")
        cam_path = p.parent / str(f[key])
        kind, parsed = parse_file(cam_path)
        if kind.name != "camodocal" or len(parsed.cameras) != 1:
            raise InputError(f"{cam_path}: {key} of {p.name} is not a camodocal camera file (it is {kind.label})")
        spec = parsed.cameras[0]
        if spec.size is None and f.get("image_width") is not None:
            spec.size = (int(f["image_width"]), int(f["image_height"]))
        spec.name = f"{key} {cam_path.name}"
        specs.append(spec)
        M = f.get(f"body_T_cam{i}")
        ref.append(None if M is None else as_matrix(p, f"body_T_cam{i}", M, (4, 4)))
    pose = None
    if len(specs) == 2:
        if ref[0] is None or ref[1] is None:
            raise InputError(f"{p}: two cameras without body_T_cam0 and body_T_cam1")
        pose = pose_from_matrix(p, "inv(body_T_cam1) body_T_cam0", invert_rigid(ref[1]) @ ref[0], "m")
    return as_parsed("vins", p, specs, pose, ref_from_cam=[ref[0]] if len(specs) == 1 else None,
                     extra={"ref_from_cam_key": "body_T_cam0"})


register(Kind("vins", "VINS-Fusion config (cam0_calib, body_T_cam0)", "vins",
              ("cam0_calib", "cam1_calib", "body_T_cam0", "body_T_cam1", "image_width", "image_height"),
              _is_vins, _parse_vins))
register(Kind("camodocal", "camodocal camera (model_type)", "camodocal",
              ("model_type", "camera_name", "image_width", "image_height", "projection_parameters"),
              _is_camodocal, _parse_camodocal))

