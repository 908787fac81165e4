"""COLMAP camera lists: ``cameras.txt`` and ``cameras.bin`` read, ``cameras.txt`` written.

``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`` per line, ``#`` comments.
``cameras.bin`` (little-endian): ``uint64`` count, then per camera ``uint32`` id, ``int32`` model id,
``uint64`` width, ``uint64`` height, ``float64`` parameters (as many as the model has).

Models (COLMAP's ``sensor/models.h``) and their stereo_ro cameras:

=========================  =====  ================================  ============================
model                      id     parameters                        stereo_ro
=========================  =====  ================================  ============================
SIMPLE_PINHOLE             0      f cx cy                           pinhole []
PINHOLE                    1      fx fy cx cy                       pinhole []
SIMPLE_RADIAL              2      f cx cy k                         pinhole [k 0 0 0]
RADIAL                     3      f cx cy k1 k2                     pinhole [k1 k2 0 0]
OPENCV                     4      fx fy cx cy k1 k2 p1 p2           pinhole [k1 k2 p1 p2]
OPENCV_FISHEYE             5      fx fy cx cy k1 k2 k3 k4           fisheye [k1 k2 k3 k4]
FULL_OPENCV                6      fx fy cx cy k1 k2 p1 p2 k3..k6    pinhole (8 coefficients)
SIMPLE_RADIAL_FISHEYE      8      f cx cy k                         fisheye [k 0 0 0]
RADIAL_FISHEYE             9      f cx cy k1 k2                     fisheye [k1 k2 0 0]
=========================  =====  ================================  ============================

FOV (7), THIN_PRISM_FISHEYE (10) and later models are refused by name.

Pixel convention: COLMAP puts the origin at the upper-left *corner* of the image (the first
pixel's centre is (0.5, 0.5); COLMAP's documentation, "Cameras"), OpenCV at the first pixel's
centre: ``cx_opencv = cx_colmap - 0.5`` (and ``cy``). The readers and the writer convert.

A list of one camera is one camera for both views; of two, the left (the smaller id) and the
right. COLMAP camera lists hold no stereo pose; its rig configuration (``rig_config.json`` of
``colmap rig_configurator``: the reference sensor and ``cam_from_rig_rotation`` ``[w, x, y, z]``,
``cam_from_rig_translation`` of the other camera, which are ``R`` and ``T`` directly; no unit) is
read when its cameras carry ``camera_model_name`` and ``camera_params``.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._common import write_text_atomic
from .model import CameraSpec
from .registry import Kind, as_parsed, register

__all__ = ["write_colmap_cameras", "COLMAP_MODELS"]

# name -> (id, parameter count, stereo_ro model)
COLMAP_MODELS = {"SIMPLE_PINHOLE": (0, 3, "pinhole"), "PINHOLE": (1, 4, "pinhole"), "SIMPLE_RADIAL": (2, 4, "pinhole"),
                 "RADIAL": (3, 5, "pinhole"), "OPENCV": (4, 8, "pinhole"), "OPENCV_FISHEYE": (5, 8, "fisheye"),
                 "FULL_OPENCV": (6, 12, "pinhole"), "FOV": (7, 5, None), "SIMPLE_RADIAL_FISHEYE": (8, 4, "fisheye"),
                 "RADIAL_FISHEYE": (9, 5, "fisheye"), "THIN_PRISM_FISHEYE": (10, 12, None),
                 "RAD_TAN_THIN_PRISM_FISHEYE": (11, 16, None)}
_BY_ID = {v[0]: k for k, v in COLMAP_MODELS.items()}
# COLMAP's pixel origin is the image corner, OpenCV's the first pixel's centre.
COLMAP_PIXEL_OFFSET = 0.5


def colmap_spec(path, camera_id, model, width, height, params):
    """A CameraSpec (OpenCV pixels) of one COLMAP camera."""
    if model not in COLMAP_MODELS:
        raise InputError(f"{path}: camera {camera_id}: unknown COLMAP model {model!r}")
    _, n, kind = COLMAP_MODELS[model]
    if kind is None:
        raise InputError(f"{path}: camera {camera_id}: COLMAP model {model} is not supported (supported: "
                         f"{', '.join(k for k, v in COLMAP_MODELS.items() if v[2])})")
    p = np.asarray(params, dtype=np.float64)
    if p.size != n:
        raise InputError(f"{path}: camera {camera_id}: {model} takes {n} parameters, got {p.size}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{path}: camera {camera_id}: parameters contain NaN or inf")
    if model.startswith("SIMPLE") or model in ("RADIAL", "RADIAL_FISHEYE"):
        fx = fy = p[0]
        cx, cy, rest = p[1], p[2], p[3:]
    else:
        fx, fy, cx, cy, rest = p[0], p[1], p[2], p[3], p[4:]
    if model in ("SIMPLE_RADIAL", "RADIAL", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE"):
        dist = np.r_[rest, np.zeros(4 - rest.size)]
    else:
        dist = rest
    if kind == "pinhole" and not np.any(dist):
        dist = np.zeros(0)
    K = np.array([[fx, 0.0, cx - COLMAP_PIXEL_OFFSET], [0.0, fy, cy - COLMAP_PIXEL_OFFSET], [0.0, 0.0, 1.0]])
    return CameraSpec(kind, K, dist, (int(width), int(height)), f"camera {camera_id} ({model})")


def _parsed(path, rows, kind_name):
    if not rows:
        raise InputError(f"{path}: a COLMAP camera list with no camera")
    rows = sorted(rows, key=lambda r: r[0])
    if len(rows) > 2:
        raise InputError(f"{path}: {len(rows)} COLMAP cameras (ids {', '.join(str(r[0]) for r in rows[:6])}); "
                         "stereo_ro takes a list of one camera or two (left, right)")
    return as_parsed(kind_name, path, [colmap_spec(path, *r) for r in rows])


def _is_text(doc):
    return doc.syntax == "colmap_text"


def _parse_text(doc):
    rows = []
    for number, line in enumerate(doc.text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split()
        try:
            rows.append((int(parts[0]), parts[1], int(parts[2]), int(parts[3]), [float(x) for x in parts[4:]]))
        except (ValueError, IndexError):
            raise InputError(f"{doc.path}: line {number}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS...") from None
    return _parsed(doc.path, rows, "colmap_text")


def _binary_rows(path, raw):
    if len(raw) < 8:
        raise ValueError("too short")
    (count,), off, rows = struct.unpack_from("<Q", raw, 0), 8, []
    if not 0 < count <= 10000:
        raise ValueError("count")
    for _ in range(count):
        cid, mid, w, h = struct.unpack_from("<IiQQ", raw, off)
        off += 24
        if mid not in _BY_ID:
            raise ValueError("model id")
        n = COLMAP_MODELS[_BY_ID[mid]][1]
        params = struct.unpack_from(f"<{n}d", raw, off)
        off += 8 * n
        rows.append((cid, _BY_ID[mid], w, h, list(params)))
    if off != len(raw):
        raise ValueError("trailing bytes")
    return rows


def _is_binary(doc):
    if doc.syntax != "binary":
        return False
    try:
        _binary_rows(doc.path, doc.raw)
    except (ValueError, struct.error):
        return False
    return True


def _parse_binary(doc):
    return _parsed(doc.path, _binary_rows(doc.path, doc.raw), "colmap_bin")


def _is_rig(doc):
    d = doc.data
    return (doc.syntax == "json_list" and isinstance(d, list) and bool(d) and isinstance(d[0], dict)
            and isinstance(d[0].get("cameras"), list))


def _quat_wxyz(path, q, where):
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
        raise InputError(f"{path}: {where} must be a quaternion [w, x, y, z]")
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _parse_rig(doc):
    """COLMAP's rig_config.json (``colmap rig_configurator``): the first rig's first two cameras.

    The reference sensor is the rig frame, so the other camera's ``cam_from_rig_rotation``
    (``[w, x, y, z]``) and ``cam_from_rig_translation`` are ``R`` and ``T`` directly; COLMAP gives
    the translation no unit. The cameras need ``camera_model_name`` and ``camera_params`` (COLMAP
    pixels); the file has no image size.
    """
    from .model import PoseSpec

    p, rigs = doc.path, doc.data
    cams = rigs[0]["cameras"]
    notes = [f"{p.name}: {len(rigs)} rigs; the first is used"] if len(rigs) > 1 else []
    if len(cams) < 2:
        raise InputError(f"{p}: the rig has {len(cams)} camera; a stereo pair needs two")
    if len(cams) > 2:
        notes.append(f"{p.name}: {len(cams)} cameras in the rig; the first two are used")
    ref = [i for i, c in enumerate(cams[:2]) if c.get("ref_sensor")]
    if ref not in ([0], []):
        raise InputError(f"{p}: the first camera must be the rig's ref_sensor (the left one)")
    specs = []
    for i, c in enumerate(cams[:2]):
        if not c.get("camera_model_name") or c.get("camera_params") is None:
            raise InputError(f"{p}: camera {i} ({c.get('image_prefix', '?')}) has no camera_model_name and "
                             "camera_params: give the cameras (e.g. cameras.txt) with --intrinsics instead")
        spec = colmap_spec(p, i + 1, c["camera_model_name"], 1, 1, c["camera_params"])
        spec.size, spec.name = None, f"camera {i} ({c.get('image_prefix', '')})"
        specs.append(spec)
    other = cams[1]
    if "cam_from_rig_rotation" not in other or "cam_from_rig_translation" not in other:
        raise InputError(f"{p}: camera 1 has no cam_from_rig_rotation / cam_from_rig_translation")
    R = _quat_wxyz(p, other["cam_from_rig_rotation"], "cam_from_rig_rotation")
    T = np.asarray(other["cam_from_rig_translation"], dtype=np.float64)
    if T.shape != (3,) or not np.all(np.isfinite(T)):
        raise InputError(f"{p}: cam_from_rig_translation must be 3 numbers")
    return as_parsed("colmap_rig", p, specs, PoseSpec(R, T, None, "cameras[1] cam_from_rig (no unit)"), notes=notes)


register(Kind("colmap_rig", "COLMAP rig_config.json", "colmap", (), _is_rig, _parse_rig))
register(Kind("colmap_text", "COLMAP cameras.txt", "colmap", (), _is_text, _parse_text))
register(Kind("colmap_bin", "COLMAP cameras.bin", "colmap", (), _is_binary, _parse_binary))


def _colmap_line(camera_id, cam, path):
    d = np.asarray(cam.dist, float)
    cx, cy = cam.cx + COLMAP_PIXEL_OFFSET, cam.cy + COLMAP_PIXEL_OFFSET
    head = [cam.fx, cam.fy, cx, cy]
    if cam.model == "fisheye":
        model, params = "OPENCV_FISHEYE", head + list(d)
    elif cam.model != "pinhole":
        raise InputError(f"{path}: COLMAP has no {cam.model!r} camera model")
    elif not np.any(d):
        model, params = "PINHOLE", head
    elif d.size <= 4 or not np.any(d[4:]):
        model, params = "OPENCV", head + list(np.r_[d, np.zeros(4)][:4])
    elif d.size <= 8 or not np.any(d[8:]):
        model, params = "FULL_OPENCV", head + list(np.r_[d, np.zeros(8)][:8])
    else:
        raise InputError(f"{path}: COLMAP's FULL_OPENCV has 8 coefficients; this camera has non-zero ones beyond "
                         f"k6 ({d.size} coefficients)")
    return f"{camera_id} {model} {int(cam.width)} {int(cam.height)} " + " ".join(repr(float(x)) for x in params)


def write_colmap_cameras(path, calibration):
    """Write ``cameras.txt`` with the left camera (id 1) and the right one (id 2), COLMAP pixels."""
    c = calibration
    cams = [c.left] + ([c.right] if c.right is not None else [])
    lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
             f"# Number of cameras: {len(cams)}", "# written by stereo_ro: camera 1 left, camera 2 right"]
    lines += [_colmap_line(i + 1, cam, path) for i, cam in enumerate(cams)]
    write_text_atomic(Path(path), "\n".join(lines) + "\n")
