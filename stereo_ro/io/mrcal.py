"""mrcal ``.cameramodel`` files: one camera each, a Python-literal dict (read with ``ast.literal_eval``).

``lensmodel``, ``intrinsics`` (``fx fy cx cy`` then the lens model's parameters), ``imagersize``
``[width, height]``, ``extrinsics`` ``rt_cam_ref`` (a Rodrigues vector and a translation: a point
``x_ref`` of the reference frame is ``x_cam = R(r) x_ref + t`` in the camera, mrcal's
"rt_fromref"). Lens models read: ``LENSMODEL_PINHOLE`` and ``LENSMODEL_OPENCV4/5/8/12``
(OpenCV's coefficient order ``k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4``). Splined, CAHVOR(E),
stereographic and lon-lat models are refused with a message naming them: they are not central
OpenCV models stereo_ro can evaluate.

Two files give the pose ``rt_right_ref`` composed with the inverse of ``rt_left_ref`` (in the
units of the calibration's reference frame: mrcal has none of its own; metres are assumed, as
mrcal's board sizes are usually given in metres). :func:`write_mrcal` writes a pair as
``left.cameramodel`` (the reference: extrinsics zero) and ``right.cameramodel``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from ._common import as_matrix, write_text_atomic
from .model import CameraSpec, invert_rigid, matrix_from_pose
from .registry import Kind, as_parsed, register

__all__ = ["write_mrcal", "MRCAL_OPENCV_COUNTS"]

MRCAL_OPENCV_COUNTS = {"LENSMODEL_PINHOLE": 0, "LENSMODEL_OPENCV4": 4, "LENSMODEL_OPENCV5": 5,
                       "LENSMODEL_OPENCV8": 8, "LENSMODEL_OPENCV12": 12}


def _is_mrcal(doc):
    f = doc.fields
    return doc.syntax in ("python", "json") and isinstance(f, dict) and "lensmodel" in f and "intrinsics" in f


def _parse_mrcal(doc):
    p, f = doc.path, doc.fields
    lens = f["lensmodel"]
    if not isinstance(lens, str):
        raise InputError(f"{p}: lensmodel must be a string, got {lens!r}")
    base = lens.split("_order")[0]
    if base not in MRCAL_OPENCV_COUNTS:
        kind = "a splined model" if lens.startswith("LENSMODEL_SPLINED") else "not an OpenCV model"
        raise InputError(f"{p}: lensmodel {lens} is {kind}; stereo_ro reads LENSMODEL_PINHOLE and "
                         "LENSMODEL_OPENCV4/5/8/12 (refit the intrinsics with one of them: mrcal-convert-lensmodel)")
    n = MRCAL_OPENCV_COUNTS[base]
    intr = as_matrix(p, "intrinsics", f["intrinsics"], (4 + n,))
    fx, fy, cx, cy = intr[:4]
    size = f.get("imagersize")
    if size is not None:
        s = as_matrix(p, "imagersize", size, (2,))
        size = (int(s[0]), int(s[1]))
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    spec = CameraSpec("pinhole", K, intr[4:].copy(), size, f"{lens} camera")
    ref = None
    if f.get("extrinsics") is not None:
        rt = as_matrix(p, "extrinsics", f["extrinsics"], (6,))
        R = cv2.Rodrigues(rt[:3].reshape(3, 1))[0]
        ref = invert_rigid(matrix_from_pose(R, rt[3:]))
    return as_parsed("mrcal", p, [spec], ref_from_cam=[ref], extra={"ref_from_cam_key": "extrinsics (rt_cam_ref)"})


register(Kind("mrcal", "mrcal .cameramodel", "mrcal", ("lensmodel", "intrinsics", "imagersize", "extrinsics"),
              _is_mrcal, _parse_mrcal))


def _lensmodel(cam, path):
    if cam.model != "pinhole":
        raise InputError(f"{path}: mrcal's OpenCV lens models are pinhole ones; this camera is {cam.model}")
    d = np.asarray(cam.dist, float)
    if d.size == 14 and np.any(d[12:] != 0):
        raise InputError(f"{path}: mrcal has no OpenCV tilt coefficients (tx, ty)")
    for name, n in (("LENSMODEL_PINHOLE", 0), ("LENSMODEL_OPENCV4", 4), ("LENSMODEL_OPENCV5", 5),
                    ("LENSMODEL_OPENCV8", 8), ("LENSMODEL_OPENCV12", 12)):
        if d.size <= n or not np.any(d[n:]):
            return name, np.r_[d, np.zeros(max(0, n - d.size))][:n]
    raise AssertionError("unreachable")


def _text(cam, rt, path, comment):
    lens, d = _lensmodel(cam, path)
    intr = [cam.fx, cam.fy, cam.cx, cam.cy] + [float(x) for x in d]
    return (f"# mrcal camera model written by stereo_ro. {comment}\n"
            "{\n"
            f"    'lensmodel': '{lens}',\n"
            "    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....\n"
            f"    'intrinsics': [ {', '.join(repr(float(x)) for x in intr)} ],\n"
            "    # extrinsics are rt_fromref\n"
            f"    'extrinsics': [ {', '.join(repr(float(x)) for x in rt)} ],\n"
            f"    'imagersize': [ {int(cam.width)}, {int(cam.height)} ],\n"
            "}\n")


def write_mrcal(path_left, path_right, calibration):
    """Write a pair as two ``.cameramodel`` files; the left camera is the reference frame.

    ``T`` is written in metres when metric, else with ``|T| = 1`` (a comment says which).
    """
    from ._common import convert_length

    c = calibration
    if c.right is None or c.R is None or c.T is None:
        raise InputError(f"{path_left}: an mrcal pair needs two cameras, R and T")
    if c.T_units in (None, "unit"):
        T, note = np.asarray(c.T, float) / np.linalg.norm(c.T), "|t| = 1: no metric baseline was given"
    else:
        T, note = convert_length(c.T, c.T_units, "m"), "t in metres"
    r = cv2.Rodrigues(np.asarray(c.R, float))[0].ravel()
    write_text_atomic(Path(path_left), _text(c.left, np.zeros(6), path_left, "The reference camera (left)."))
    write_text_atomic(Path(path_right), _text(c.right, np.r_[r, T], path_right,
                                              f"x_right = R(r) x_left + t; {note}."))
