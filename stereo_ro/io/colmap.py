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
right. COLMAP files hold no stereo pose.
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
