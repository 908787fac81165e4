"""ORB-SLAM2 and ORB-SLAM3 settings files (OpenCV FileStorage YAML), read and written.

ORB-SLAM2 (and ORB-SLAM3 before its ``File.version: "1.0"`` settings)
    ``Camera.fx fy cx cy k1 k2 p1 p2 [k3]``, ``Camera.width``/``height``, ``Camera.bf`` (the
    baseline in metres times ``fx``). A stereo file for raw images adds ``LEFT.K|D|R|P`` and
    ``RIGHT.K|D|R|P`` (``cv2.stereoRectify``'s ``R1 P1 R2 P2``, ``RIGHT.P[0, 3] = -fx' b``): the
    cameras are ``LEFT.K, LEFT.D`` and ``RIGHT.K, RIGHT.D`` and the pose ``R = R2^T R1``,
    ``T = R2^T K'^-1 P2[:, 3]`` (as ROS). Without them the images are rectified: both cameras are
    ``Camera.*`` and ``T = (-bf / fx, 0, 0)``. ORB-SLAM3's fisheye stereo of that time:
    ``Camera.type: "KannalaBrandt8"``, ``Camera.k1..k4``, ``Camera2.*`` and ``Tlr`` (3x4, as
    ``Stereo.T_c1_c2`` below).
ORB-SLAM3 (``File.version: "1.0"``, ``Settings.cc``)
    ``Camera.type`` (``PinHole``, ``KannalaBrandt8``, ``Rectified``), ``Camera1.fx fy cx cy`` and
    ``k1 k2 p1 p2 [k3]`` (PinHole) or ``k1 k2 k3 k4`` (KannalaBrandt8 = OpenCV fisheye),
    ``Camera2.*``, ``Camera.width``/``height``, ``Stereo.T_c1_c2`` (4x4): ``Settings.cc`` reads it
    as ``Tlr``, the right camera's pose in the left frame, ``X_c1 = T_c1_c2 X_c2``; so
    ``[R | T] = inv(T_c1_c2)``. ``Rectified`` has ``Stereo.b`` (metres): ``T = (-b, 0, 0)``.

:func:`write_orbslam3` writes the camera and stereo blocks of an ORB-SLAM3 settings file (to merge
into one's own file with the ORB extractor, viewer and IMU blocks), through ``cv2.FileStorage``.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from ._common import as_matrix, write_text_atomic
from .model import CameraSpec, PoseSpec, invert_rigid, matrix_from_pose, pose_from_matrix
from .registry import Kind, as_parsed, register

__all__ = ["write_orbslam3"]


def _num(path, f, key, default=None):
    v = f.get(key, default)
    if v is None:
        raise InputError(f"{path}: ORB-SLAM settings without {key}")
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{path}: {key} is not a number, got {v!r}") from None
    if not np.isfinite(x):
        raise InputError(f"{path}: {key} is NaN or inf")
    return x


def _size(f, prefix="Camera"):
    w, h = f.get(f"{prefix}.width"), f.get(f"{prefix}.height")
    return (int(w), int(h)) if w is not None and h is not None else None


def _camera(path, f, prefix, model_type, size):
    fx, fy, cx, cy = (_num(path, f, f"{prefix}.{k}") for k in ("fx", "fy", "cx", "cy"))
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if model_type == "KannalaBrandt8":
        return CameraSpec("fisheye", K, np.array([_num(path, f, f"{prefix}.k{i}") for i in range(1, 5)]), size,
                          prefix)
    names = ["k1", "k2", "p1", "p2"] + (["k3"] if f.get(f"{prefix}.k3") is not None else [])
    d = np.array([_num(path, f, f"{prefix}.{k}", 0.0) for k in names])
    return CameraSpec("pinhole", K, d if np.any(d) else np.zeros(0), size, prefix)


def _rectified_pose(path, R1, R2, P2, units, source):
    Kp = np.asarray(P2, float)[:, :3]
    if abs(np.linalg.det(Kp)) < 1e-12:
        raise InputError(f"{path}: RIGHT.P has a singular left 3x3 block")
    T = np.asarray(R2, float).T @ np.linalg.solve(Kp, np.asarray(P2, float)[:, 3])
    return PoseSpec(np.asarray(R2, float).T @ np.asarray(R1, float), T, units, source)


def _is_orbslam(doc):
    f = doc.fields
    return isinstance(f, dict) and ("Camera.fx" in f or "Camera1.fx" in f)


def _parse_orbslam(doc):
    p, f = doc.path, doc.fields
    mtype = str(f.get("Camera.type", "PinHole")).strip('"')
    if mtype not in ("PinHole", "KannalaBrandt8", "Rectified"):
        raise InputError(f"{p}: Camera.type {mtype!r} is not PinHole, KannalaBrandt8 or Rectified")
    size = _size(f)
    if "Camera1.fx" in f:  # ORB-SLAM3, File.version 1.0
        if mtype == "Rectified":
            c1 = _camera(p, f, "Camera1", "PinHole", size)
            if "Stereo.b" not in f:
                return as_parsed("orbslam3", p, [c1])
            b = _num(p, f, "Stereo.b")
            return as_parsed("orbslam3", p, [c1, CameraSpec(c1.model, c1.K, c1.dist, size, "Camera1 (rectified)")],
                             PoseSpec(np.eye(3), np.array([-b, 0.0, 0.0]), "m", "Stereo.b (rectified)"))
        cams = [_camera(p, f, "Camera1", mtype, size)]
        if "Camera2.fx" not in f:
            return as_parsed("orbslam3", p, cams)
        cams.append(_camera(p, f, "Camera2", mtype, size))
        if f.get("Stereo.T_c1_c2") is None:
            raise InputError(f"{p}: Camera2 without Stereo.T_c1_c2")
        M = as_matrix(p, "Stereo.T_c1_c2", f["Stereo.T_c1_c2"], (4, 4))
        pose = pose_from_matrix(p, "inv(Stereo.T_c1_c2)", invert_rigid(M), "m")
        return as_parsed("orbslam3", p, cams, pose)
    # ORB-SLAM2 layout (also ORB-SLAM3 before File.version 1.0)
    if "LEFT.K" in f and "RIGHT.K" in f:
        specs = []
        for side in ("LEFT", "RIGHT"):
            K = as_matrix(p, f"{side}.K", f[side + ".K"], (3, 3))
            D = np.asarray(f.get(side + ".D") if f.get(side + ".D") is not None else [], float).ravel()
            specs.append(CameraSpec("pinhole", K, D, _size(f, side) or size, side))
        for key in ("LEFT.R", "RIGHT.R", "RIGHT.P"):
            if f.get(key) is None:
                raise InputError(f"{p}: LEFT.K/RIGHT.K without {key}")
        R1 = as_matrix(p, "LEFT.R", f["LEFT.R"], (3, 3))
        R2 = as_matrix(p, "RIGHT.R", f["RIGHT.R"], (3, 3))
        P2 = as_matrix(p, "RIGHT.P", f["RIGHT.P"], (3, 4))
        source = "LEFT.R, RIGHT.R, RIGHT.P (RIGHT.P[0, 3] = -fx' b)"
        if f.get("Camera.bf") is not None:
            source += f"; Camera.bf = {_num(p, f, 'Camera.bf'):g}"
        return as_parsed("orbslam2", p, specs, _rectified_pose(p, R1, R2, P2, "m", source))
    c1 = _camera(p, f, "Camera", mtype, size)
    if "Camera2.fx" in f:  # ORB-SLAM3 v0.x fisheye stereo
        c2 = _camera(p, f, "Camera2", mtype, size)
        if f.get("Tlr") is None:
            raise InputError(f"{p}: Camera2 without Tlr")
        M = np.eye(4)
        M[:3] = as_matrix(p, "Tlr", f["Tlr"], (3, 4))
        return as_parsed("orbslam2", p, [c1, c2], pose_from_matrix(p, "inv(Tlr)", invert_rigid(M), "m"))
    if f.get("Camera.bf") is None:
        return as_parsed("orbslam2", p, [c1])
    b = _num(p, f, "Camera.bf") / c1.K[0, 0]
    c2 = CameraSpec(c1.model, c1.K, c1.dist, size, "Camera (rectified)")
    return as_parsed("orbslam2", p, [c1, c2], PoseSpec(np.eye(3), np.array([-b, 0.0, 0.0]), "m",
                                                       f"Camera.bf / Camera.fx = {b:g} m (rectified)"))


register(Kind("orbslam3", "ORB-SLAM3 settings (Camera1.*, Stereo.T_c1_c2)", "orbslam",
              ("Camera.type", "Camera1.fx", "Camera1.fy", "Camera1.cx", "Camera1.cy", "Camera.width",
               "Camera.height"), lambda d: _is_orbslam(d) and "Camera1.fx" in d.fields, _parse_orbslam))
register(Kind("orbslam2", "ORB-SLAM2 settings (Camera.*, LEFT.*, Camera.bf)", "orbslam",
              ("Camera.fx", "Camera.fy", "Camera.cx", "Camera.cy", "Camera.k1", "Camera.k2", "Camera.p1",
               "Camera.p2"), _is_orbslam, _parse_orbslam))


def write_orbslam3(path, calibration, *, th_depth=40.0):
    """Write the camera and stereo blocks of an ORB-SLAM3 settings file (``File.version: "1.0"``).

    Parameters
    ----------
    path : str or Path
        Ends in .yaml or .yml. Written atomically, ``%YAML:1.0``.
    calibration : Calibration
        Two pinhole cameras (at most ``k1 k2 p1 p2 k3``) or two fisheye ones, a metric ``T``.
    th_depth : float
        ``Stereo.ThDepth`` (ORB-SLAM3's close/far threshold, in baselines).
    """
    from .formats import _metres_or_unit
    from .opencv_yaml import HEADERS

    c = calibration
    if c.right is None or c.R is None or c.T is None:
        raise InputError(f"{path}: ORB-SLAM3 stereo settings need two cameras, R and T")
    if c.left.model != c.right.model or c.left.model not in ("pinhole", "fisheye"):
        raise InputError(f"{path}: ORB-SLAM3 takes two PinHole or two KannalaBrandt8 cameras, got "
                         f"{c.left.model} and {c.right.model}")
    if tuple(c.left.size) != tuple(c.right.size):
        raise InputError(f"{path}: ORB-SLAM3 has one Camera.width/height; the cameras are {c.left.size} and "
                         f"{c.right.size}")
    T, _ = _metres_or_unit(path, c, "ORB-SLAM3 settings")
    mtype = "PinHole" if c.left.model == "pinhole" else "KannalaBrandt8"
    items = [("#", "ORB-SLAM3 camera and stereo blocks written by stereo_ro: merge into your settings file."),
             ("#", "Stereo.T_c1_c2 is the right camera's pose in the left one's frame: X_c1 = T_c1_c2 X_c2 (m)."),
             ("File.version", "1.0"), ("Camera.type", mtype)]
    for name, cam in (("Camera1", c.left), ("Camera2", c.right)):
        items += [(f"{name}.fx", cam.fx), (f"{name}.fy", cam.fy), (f"{name}.cx", cam.cx), (f"{name}.cy", cam.cy)]
        d = np.asarray(cam.dist, float)
        if mtype == "KannalaBrandt8":
            items += [(f"{name}.k{i + 1}", float(d[i])) for i in range(4)]
        else:
            d = np.r_[d, np.zeros(max(0, 5 - d.size))]
            if np.any(d[5:] != 0):
                raise InputError(f"{path}: ORB-SLAM3's PinHole takes k1 k2 p1 p2 k3; {name} has {d.size} "
                                 "non-zero coefficients")
            items += [(f"{name}.{k}", float(d[i])) for i, k in enumerate(("k1", "k2", "p1", "p2", "k3"))]
    items += [("Camera.width", int(c.left.width)), ("Camera.height", int(c.left.height)),
              ("Stereo.ThDepth", float(th_depth)),
              ("Stereo.T_c1_c2", invert_rigid(matrix_from_pose(c.R, T)).astype(np.float32))]
    # cv2.FileStorage reads ORB-SLAM's dotted keys but refuses to write them: it writes each key with
    # the dot spelled out, and the text is put back (the values, matrices included, are FileStorage's).
    p = Path(path)
    if p.suffix.lower() not in (".yml", ".yaml"):
        raise InputError(f"{p}: the file name must end in .yml or .yaml")
    fs = cv2.FileStorage(p.name, HEADERS["1.0"] | cv2.FILE_STORAGE_MEMORY)
    for key, value in items:
        if key == "#":
            fs.writeComment(value)
        else:
            fs.write(key.replace(".", _DOT), value)
    text = fs.releaseAndGetString()
    write_text_atomic(p, re.sub(rf"^(\w+){_DOT}(\w+):", r"\1.\2:", text, flags=re.MULTILINE))


_DOT = "_dot_"
