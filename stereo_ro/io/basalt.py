"""Basalt calibration JSON (``calibration.json``), read and written.

``{"value0": {"T_imu_cam": [{px py pz qx qy qz qw}, ...], "intrinsics": [{"camera_type": ...,
"intrinsics": {...}}, ...], "resolution": [[w, h], ...], ...}}`` (cereal's ``value0`` wrapper;
a file without it is read as well). ``T_imu_cam`` is each camera's pose in the IMU frame,
``X_imu = T_imu_cam X_cam`` (Basalt's ``calibration.h``; the inverse of Kalibr's ``T_cam_imu``),
metres, quaternion ``(qx, qy, qz, qw)``; the pose of camera 1 from camera 0 is
``inv(T_imu_cam1) T_imu_cam0``.

Camera types and stereo_ro's parameters (Basalt's ``camera/*.hpp``):

====================  ===================================  =====================
camera_type           intrinsics                           stereo_ro model, dist
====================  ===================================  =====================
``pinhole``           fx fy cx cy                          pinhole []
``kb4``               fx fy cx cy k1 k2 k3 k4              fisheye [k1 k2 k3 k4]
``ds``                fx fy cx cy xi alpha                 ds [xi alpha]
``eucm``              fx fy cx cy alpha beta               eucm [alpha beta]
``pinhole-radtan8``   fx fy cx cy k1 k2 p1 p2 k3..k6 rpmax  pinhole (8, OpenCV order)
====================  ===================================  =====================

Double sphere: Usenko, Demmel, Cremers, "The Double Sphere Camera Model", 3DV 2018: ``xi`` then
``alpha``, the order of Basalt and Kalibr.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._common import write_text_atomic
from .model import CameraSpec, invert_rigid, matrix_from_pose, pose_from_matrix
from .registry import Kind, as_parsed, register

__all__ = ["write_basalt", "BASALT_TYPES"]

# camera_type -> (stereo_ro model, parameter names after fx fy cx cy)
BASALT_TYPES = {"pinhole": ("pinhole", ()), "kb4": ("fisheye", ("k1", "k2", "k3", "k4")),
                "ds": ("ds", ("xi", "alpha")), "eucm": ("eucm", ("alpha", "beta")),
                "pinhole-radtan8": ("pinhole", ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"))}


def _root(fields):
    return fields.get("value0", fields) if isinstance(fields, dict) else None


def _is_basalt(doc):
    r = _root(doc.fields) if doc.syntax == "json" else None
    return isinstance(r, dict) and isinstance(r.get("intrinsics"), list) and "T_imu_cam" in r


def _num(path, node, key, where):
    v = node.get(key) if isinstance(node, dict) else None
    if v is None:
        raise InputError(f"{path}: {where} has no {key}")
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{path}: {where}/{key} is not a number") from None
    if not np.isfinite(x):
        raise InputError(f"{path}: {where}/{key} is NaN or inf")
    return x


def _quat_matrix(qx, qy, qz, qw):
    n = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    x, y, z, w = qx / n, qy / n, qz / n, qw / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _transform(path, node, where):
    vals = [_num(path, node, k, where) for k in ("px", "py", "pz", "qx", "qy", "qz", "qw")]
    if np.linalg.norm(vals[3:]) < 1e-9:
        raise InputError(f"{path}: {where} has a zero quaternion")
    return matrix_from_pose(_quat_matrix(*vals[3:]), vals[:3])


def _parse_basalt(doc):
    p, r = doc.path, _root(doc.fields)
    intr, res, T = r["intrinsics"], r.get("resolution") or [], r.get("T_imu_cam") or []
    if not intr:
        raise InputError(f"{p}: intrinsics is empty")
    specs = []
    for i, node in enumerate(intr[:2]):
        where = f"intrinsics[{i}]"
        ctype = node.get("camera_type") if isinstance(node, dict) else None
        if ctype not in BASALT_TYPES:
            raise InputError(f"{p}: {where}/camera_type {ctype!r} is not supported ({', '.join(BASALT_TYPES)})")
        model, names = BASALT_TYPES[ctype]
        q = node.get("intrinsics")
        fx, fy, cx, cy = (_num(p, q, k, f"{where}/intrinsics") for k in ("fx", "fy", "cx", "cy"))
        dist = np.array([_num(p, q, k, f"{where}/intrinsics") for k in names])
        size = None
        if i < len(res):
            try:
                size = (int(res[i][0]), int(res[i][1]))
            except (TypeError, ValueError, IndexError):
                raise InputError(f"{p}: resolution[{i}] must be [width, height], got {res[i]!r}") from None
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        specs.append(CameraSpec(model, K, dist, size, f"camera {i} ({ctype})"))
    pose = None
    if len(specs) == 2:
        if len(T) < 2:
            raise InputError(f"{p}: two cameras but {len(T)} T_imu_cam")
        M = invert_rigid(_transform(p, T[1], "T_imu_cam[1]")) @ _transform(p, T[0], "T_imu_cam[0]")
        pose = pose_from_matrix(p, "inv(T_imu_cam[1]) T_imu_cam[0]", M, "m")
    notes = [f"{p.name}: {len(intr)} cameras; cameras 0 and 1 are used"] if len(intr) > 2 else []
    return as_parsed("basalt", p, specs, pose, notes=notes)


register(Kind("basalt", "Basalt calibration JSON", "basalt",
              ("value0", "value0.T_imu_cam", "value0.intrinsics", "value0.resolution"), _is_basalt, _parse_basalt))


def _intrinsics(cam, path):
    d = np.asarray(cam.dist, float)
    base = {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy}
    if cam.model == "fisheye":
        return {"camera_type": "kb4", "intrinsics": {**base, **dict(zip(("k1", "k2", "k3", "k4"), map(float, d)))}}
    if cam.model in ("ds", "eucm"):
        names = BASALT_TYPES[cam.model][1]
        return {"camera_type": cam.model, "intrinsics": {**base, **dict(zip(names, map(float, d)))}}
    if cam.model == "pinhole" and not np.any(d):
        return {"camera_type": "pinhole", "intrinsics": base}
    if cam.model == "pinhole" and (d.size <= 8 or not np.any(d[8:])):
        d8 = np.r_[d, np.zeros(8)][:8]
        names = BASALT_TYPES["pinhole-radtan8"][1]
        return {"camera_type": "pinhole-radtan8",
                "intrinsics": {**base, **dict(zip(names, map(float, d8))), "rpmax": 0.0}}
    raise InputError(f"{path}: Basalt has no camera type for {cam!r}")


def _pose_json(M):
    from .. import quaternion

    q = quaternion.canonical(quaternion.from_matrix(M[:3, :3]))  # (w, x, y, z)
    return {"px": float(M[0, 3]), "py": float(M[1, 3]), "pz": float(M[2, 3]),
            "qx": float(q[1]), "qy": float(q[2]), "qz": float(q[3]), "qw": float(q[0])}


def write_basalt(path, calibration):
    """Write Basalt calibration JSON; camera 0 (left) is the IMU frame (``T_imu_cam[0]`` identity).

    A metric ``T`` is written in metres; a unit-length one is refused (Basalt reads metres).
    """
    from .formats import _metres_or_unit

    c = calibration
    if c.right is None or c.R is None or c.T is None:
        raise InputError(f"{path}: a Basalt calibration needs two cameras, R and T")
    T, _ = _metres_or_unit(path, c, "a Basalt calibration")
    poses = [np.eye(4), invert_rigid(matrix_from_pose(c.R, T))]  # T_imu_cam1 = cam0_from_cam1
    data = {"value0": {"T_imu_cam": [_pose_json(M) for M in poses],
                       "intrinsics": [_intrinsics(c.left, path), _intrinsics(c.right, path)],
                       "resolution": [[int(c.left.width), int(c.left.height)],
                                      [int(c.right.width), int(c.right.height)]],
                       "vignette": [], "cam_time_offset_ns": 0}}
    write_text_atomic(Path(path), json.dumps(data, indent=4) + "\n")
