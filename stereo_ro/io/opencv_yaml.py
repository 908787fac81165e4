"""OpenCV FileStorage files: ``extrinsics.yml`` and ``intrinsics.yml`` as OpenCV's stereo_calib sample writes them.

Keys follow ``samples/cpp/stereo_calib.cpp``: ``intrinsics.yml`` holds ``M1 D1 M2 D2``,
``extrinsics.yml`` holds ``R T R1 R2 P1 P2 Q``. stereo_ro adds ``E F``, the quaternion,
Horn's baseline direction, the uncertainty of the estimate and provenance, all readable by
``cv2.FileStorage`` (and by any tool that reads the sample's files, which ignores extra keys).

Convention: ``X_right = R @ X_left + T`` (``cv2.stereoCalibrate``); the file says so in a
comment. ``T`` has unit length unless a metric baseline is given (``baseline_mm=120``), and
the key ``T_units`` says which (``"unit"`` or ``"mm"``). ``P2`` and ``Q`` carry the units of ``T``.

Rectification
-------------
Pairs with a wide camera (``ds``, ``eucm``, ``omni``; OpenCV's rectification cannot take
them) get the rotations ``R1 R2`` of ``cv2.stereoRectify`` (which depend on ``R, T`` only)
and pinhole targets of their own: square pixels, the principal point at the centre of the
left image size, and the focal length ``f0``, the smaller of the two cameras' pixel scales
on their axes (the centre resolution of the coarser camera) for ``alpha`` 0 (and -1); with
``alpha`` 1 it shrinks to ``f1``, where the rectified width spans
``RECTIFY_MAX_HALF_ANGLE_DEG`` = 60 degrees either side (a pinhole stretches a fisheye's
periphery: 4x radially at 60 degrees, unbounded at 90), linearly between. The file then says
``rectification: "model"``: the maps are the model's own projection of the rectified rays
(:func:`stereo_ro.rectify.rectify_pair`), not ``cv2.initUndistortRectifyMap``'s.

``cv2.stereoRectify`` takes a single ``imageSize``. stereo_ro passes the left camera's size
(and, as ``newImageSize``, the same), and writes it as ``rectified_width`` /
``rectified_height``. When the two cameras' sizes differ, the rectified right image has the
left's size: OpenCV has no other option, and the file records both original sizes. Two fisheye
cameras go through ``cv2.fisheye.stereoRectify``; a pinhole and a fisheye camera cannot be
rectified together by OpenCV, and the file then has no ``R1 R2 P1 P2 Q`` (``rectification: "none"``).

Headers
-------
``header="1.0"`` (default) writes the classic ``%YAML:1.0`` (``cv2.FILE_STORAGE_FORMAT_YAML_1_0``)
that every OpenCV version reads; ``header="1.2"`` writes OpenCV 5's ``%YAML 1.2``. The readers
take either. Writes are atomic: a temporary ``.yml`` file in the same folder, then ``os.replace``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from ._common import T_UNITS, as_matrix, atomic_path, check_readable, check_rotation
from .strict import integer, numeric_array, short

__all__ = ["write_extrinsics", "write_intrinsics", "read_extrinsics", "read_opencv_cameras", "rectify",
           "Extrinsics", "HEADERS", "CONVENTION", "read_filestorage_text"]

# OpenCV 5 added FILE_STORAGE_FORMAT_YAML_1_0 (and made plain YAML mean %YAML 1.2); OpenCV 4
# has only FORMAT_YAML, which writes %YAML:1.0, so there "1.2" also gives %YAML:1.0.
_YAML_1_0 = getattr(cv2, "FILE_STORAGE_FORMAT_YAML_1_0", cv2.FILE_STORAGE_FORMAT_YAML)
HEADERS = {"1.0": cv2.FILE_STORAGE_WRITE | _YAML_1_0, "1.2": cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML}
CONVENTION = "X_right = R * X_left + T (cv2.stereoCalibrate); Horn's baseline b = -T / |T|"
# Pinhole targets of wide cameras: with alpha = 1 the rectified width spans this half-angle.
RECTIFY_MAX_HALF_ANGLE_DEG = 60.0


@dataclass
class Extrinsics:
    """The pose of the right camera as an extrinsics file gives it.

    Attributes
    ----------
    R : (3, 3) ndarray
    T : (3,) ndarray
        ``X_right = R @ X_left + T``.
    T_units : str or None
        ``"unit"``, ``"mm"``, ``"m"``, ... as the file says; None when the file does not say
        (OpenCV's own files: the units of the calibration target).
    fields : dict
        Every other key of the file: arrays, numbers and strings.
    path : pathlib.Path
    """

    R: np.ndarray
    T: np.ndarray
    T_units: str | None
    fields: dict = field(default_factory=dict)
    path: Path | None = None


# ---------------------------------------------------------------------------
# FileStorage primitives


def _fs_write(fs, key, value):
    """One ``fs.write`` (a seam for the tests of atomic writing)."""
    if isinstance(value, np.ndarray):
        fs.write(key, np.ascontiguousarray(value))
    else:
        fs.write(key, value)


def open_filestorage(path):
    """A ``cv2.FileStorage`` open for reading, or InputError naming the file (at most 1 MiB)."""
    from .bounded_yaml import MAX_FILE_BYTES

    p = check_readable(path)
    size = p.stat().st_size
    if size > MAX_FILE_BYTES:
        raise InputError(f"{p}: {size} bytes; a calibration file may have at most {MAX_FILE_BYTES} bytes "
                         "(refused unread)")
    if p.suffix.lower() not in (".yml", ".yaml", ".xml", ".json"):
        raise InputError(f"{p}: cv2.FileStorage needs a .yml, .yaml, .xml or .json name")
    return _open_storage(p, str(p), cv2.FILE_STORAGE_READ)


def _open_storage(path, source, flags):
    """``cv2.FileStorage(source, flags)`` opened for reading; OpenCV's errors as one InputError naming ``path``."""
    try:
        fs = cv2.FileStorage(source, flags)
    except (cv2.error, SystemError) as exc:
        cause = exc.__cause__ if isinstance(exc, SystemError) and exc.__cause__ is not None else exc
        msg = " ".join(str(cause).split())
        msg = msg.split("error: ")[-1] if "error: " in msg else msg
        raise InputError(f"{path}: not a valid OpenCV FileStorage file ({msg[:160]})") from None
    if not fs.isOpened():
        raise InputError(f"{path}: cv2.FileStorage cannot open it")
    return fs


def node_value(node):
    """A FileStorage node as Python: ndarray for matrices, float/int/str, list, dict, None."""
    if node.empty() or node.isNone():
        return None
    if node.isString():
        return node.string()
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return float(node.real())
    if node.isSeq():
        return [node_value(node.at(i)) for i in range(node.size())]
    if node.isMap():
        keys = node.keys()
        if {"dt", "data"} <= set(keys):  # opencv-matrix (rows, cols) or opencv-nd-matrix (sizes)
            try:
                m = node.mat()
                if m is not None:
                    return m
            except cv2.error:
                pass
        out = {k: node_value(node.getNode(k)) for k in keys}
        if isinstance(out.get("data"), list) and isinstance(out.get("sizes"), list):
            try:
                return np.asarray(out["data"], dtype=np.float64).reshape(out["sizes"])
            except (TypeError, ValueError):
                pass
        return out
    return None


_TOP_KEY = re.compile(r"^([A-Za-z_][\w.-]*)[ \t]*:")


def _refuse_repeated_keys(path):
    """InputError for a top-level key written twice in a FileStorage YAML file (it keeps one silently)."""
    p = Path(path)
    if p.suffix.lower() not in (".yml", ".yaml"):
        return
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return  # open_filestorage reports it
    seen = {}
    for number, line in enumerate(text.splitlines(), 1):
        m = _TOP_KEY.match(line)
        if m is None:
            continue
        key = m.group(1)
        if key in seen:
            raise InputError(f"{p}: line {number}: {key}: repeated key (first on line {seen[key]})")
        seen[key] = number


def read_filestorage(path):
    """Every top-level key of a FileStorage file as a dict (``node_value``); a repeated key is an InputError."""
    fs = open_filestorage(path)
    _refuse_repeated_keys(path)
    return _top_level_fields(fs, path)


def _top_level_fields(fs, path):
    """The top-level keys of an open FileStorage as a dict; the storage is released."""
    try:
        root = fs.root()
        keys = root.keys() if root.isMap() else ()
        out = {k: node_value(root.getNode(k)) for k in keys}
    finally:
        fs.release()
    if not out:
        raise InputError(f"{Path(path)}: no keys (an empty or non-mapping FileStorage file)")
    return out


def read_filestorage_text(path, text):
    """Every top-level key of FileStorage text (any file name: ``cv2.FileStorage`` in memory mode).

    The same as :func:`read_filestorage`, for files whose name does not end in .yml, .yaml, .xml
    or .json (the readers recognise a file from its content).
    """
    p = Path(path)
    if p.suffix.lower() in (".yml", ".yaml", ".xml", ".json"):
        return read_filestorage(p)
    return _top_level_fields(_open_storage(p, text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY), p)


def _write_filestorage(path, items, header):
    """Write ``items`` (list of ("#", comment) or (key, value)) atomically with FileStorage."""
    if header not in HEADERS:
        raise InputError(f"header: expected one of {tuple(HEADERS)}, got {short(header)}")
    p = Path(path)
    if p.suffix.lower() not in (".yml", ".yaml"):
        raise InputError(f"{p}: the file name must end in .yml or .yaml")
    # FileStorage composes the text in memory and Python writes it: FileStorage writing to a
    # file ignores write errors (a full disk gave a zero-byte file and no error), open().write
    # and fsync raise OSError (ENOSPC), which the callers report.
    fs = cv2.FileStorage(p.name, HEADERS[header] | cv2.FILE_STORAGE_MEMORY)
    if not fs.isOpened():
        raise InputError(f"{p}: cv2.FileStorage cannot write it")
    try:
        for key, value in items:
            if key == "#":
                fs.writeComment(value)
            else:
                _fs_write(fs, key, value)
    except BaseException:
        fs.release()
        raise
    text = fs.releaseAndGetString()
    with atomic_path(p, suffix=p.suffix) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())


# ---------------------------------------------------------------------------
# Rectification


def rectify(camera_left, camera_right, R, T, alpha=-1.0):
    """``cv2.stereoRectify`` (or ``cv2.fisheye.stereoRectify``) for two cameras.

    Parameters
    ----------
    camera_left, camera_right : stereo_ro.Camera
    R : (3, 3) array_like
    T : (3,) array_like
        ``X_right = R @ X_left + T``, in any length unit (P2 and Q carry it).
    alpha : float
        OpenCV's free scaling (-1 default, 0 only valid pixels, 1 all pixels); for a pair with
        a wide camera, from the coarser camera's centre resolution (0, -1) to a +-60 degree
        field (1), module notes.

    Returns
    -------
    dict or None
        ``R1 R2 P1 P2 Q``, ``size`` (the left image size, module notes) and ``maps``:
        ``"opencv"`` (``cv2.initUndistortRectifyMap`` builds them) or ``"model"`` (a wide
        camera: the maps come from the camera model, :func:`stereo_ro.rectify.rectify_pair`).
        None when one camera is fisheye and the other pinhole.
    """
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    T = np.asarray(T, dtype=np.float64).reshape(3, 1)
    size = tuple(camera_left.size)
    if camera_left.wide or camera_right.wide:
        return _rectify_to_pinhole(camera_left, camera_right, R, T, alpha)
    if camera_left.model == "fisheye" and camera_right.model == "fisheye":
        R1, R2, P1, P2, Q = cv2.fisheye.stereoRectify(
            camera_left.K, camera_left.dist.reshape(4, 1), camera_right.K, camera_right.dist.reshape(4, 1),
            size, R, T, flags=cv2.CALIB_ZERO_DISPARITY, newImageSize=size,
            balance=0.0 if alpha < 0 else float(alpha))
    elif camera_left.model == "fisheye" or camera_right.model == "fisheye":
        return None
    else:
        R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
            camera_left.K, camera_left.dist, camera_right.K, camera_right.dist, size, R, T,
            flags=cv2.CALIB_ZERO_DISPARITY, alpha=float(alpha), newImageSize=size)
    return {"R1": R1, "R2": R2, "P1": P1, "P2": P2, "Q": Q, "size": size, "maps": "opencv"}


def _rectify_to_pinhole(camera_left, camera_right, R, T, alpha):
    """Rectification of a pair with a wide camera (ds, eucm, omni): pinhole targets (module notes)."""
    size = tuple(camera_left.size)
    zero = np.zeros(5)
    # cv2.stereoRectify's rotations (and its horizontal / vertical choice) depend on R and T only.
    R1, R2, _, P2_cv, _, _, _ = cv2.stereoRectify(camera_left.K, zero, camera_right.K, zero, size, R, T,
                                                  flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1.0, newImageSize=size)
    t_rect = P2_cv[:, 3] / P2_cv[0, 0]  # (Tx, 0, 0) or (0, Ty, 0): the baseline in the rectified frame
    f0 = min(float(c.pixel_scale([[c.cx, c.cy]])[0]) for c in (camera_left, camera_right))
    w, h = size
    f1 = min(f0, 0.5 * w / np.tan(np.deg2rad(RECTIFY_MAX_HALF_ANGLE_DEG)))
    f = f0 + (0.0 if alpha < 0 else float(alpha)) * (f1 - f0)
    cx, cy = 0.5 * (w - 1), 0.5 * (h - 1)
    P1 = np.array([[f, 0.0, cx, 0.0], [0.0, f, cy, 0.0], [0.0, 0.0, 1.0, 0.0]])
    P2 = P1.copy()
    P2[:, 3] = f * t_rect
    k = 0 if abs(t_rect[0]) >= abs(t_rect[1]) else 1
    Q = np.array([[1.0, 0.0, 0.0, -cx], [0.0, 1.0, 0.0, -cy], [0.0, 0.0, 0.0, f], [0.0, 0.0, -1.0 / t_rect[k], 0.0]])
    return {"R1": R1, "R2": R2, "P1": P1, "P2": P2, "Q": Q, "size": size, "maps": "model"}


def _skew(v):
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _result_fields(result):
    """R, t and the optional statistics of a RobustResult, RelativeOrientation or (R, t)."""
    if isinstance(result, (tuple, list)) and len(result) == 2:
        R, t = result
        stats = {}
        return np.asarray(R, float), np.asarray(t, float).ravel(), stats
    R = np.asarray(result.R, dtype=np.float64)
    t = np.asarray(result.t, dtype=np.float64).ravel()
    stats = {}
    cov = getattr(result, "covariance", None)
    solution = getattr(result, "solution", None)
    if cov is None and solution is not None:
        cov = getattr(solution, "covariance", None)
    if cov is not None:
        stats["covariance"] = np.asarray(cov, dtype=np.float64).reshape(5, 5)
    for key in ("rotation_sigma_deg", "baseline_sigma_deg", "rms_px", "sigma_px"):
        v = getattr(result, key, None)
        if v is not None and np.isfinite(v):
            stats[key] = float(v)
    inl = getattr(result, "inliers", None)
    if inl is not None:
        stats["inliers"] = int(np.sum(inl))
    elif getattr(result, "residuals", None) is not None:
        stats["inliers"] = int(len(result.residuals))
    status = getattr(result, "status", None)
    if status is not None:
        stats["status"] = str(status)
    return R, t, stats


def write_extrinsics(path, result, camera_left, camera_right, *, baseline_mm=None, header="1.0",
                     method="stereo_ro Horn relative orientation", alpha=-1.0, rectification_quality=None):
    """Write ``extrinsics.yml`` (OpenCV stereo_calib keys plus the estimate's uncertainty).

    Parameters
    ----------
    path : str or Path
        Ends in ``.yml`` or ``.yaml``. Written atomically.
    result : RobustResult, RelativeOrientation or (R, t)
        The pose ``X_right = R @ X_left + t``; the statistics (covariance, sigmas, RMS,
        inliers, status) are written when the object has them.
    camera_left, camera_right : stereo_ro.Camera
        For ``F`` and the rectification.
    baseline_mm : float, optional
        The metric length of the baseline. Then ``T``, ``E``, ``P2`` and ``Q`` are in
        millimetres and ``T_units: "mm"``; otherwise ``|T| = 1`` and ``T_units: "unit"``.
    header : {"1.0", "1.2"}
        ``%YAML:1.0`` (default, every OpenCV) or ``%YAML 1.2`` (OpenCV 5's default).
    method : str
        Free text written as ``method``.
    alpha : float
        ``cv2.stereoRectify``'s free scaling parameter.
    rectification_quality : dict, optional
        :func:`stereo_ro.rectify.vertical_disparity` of the inliers (``median_px``,
        ``p95_px``, ``n``), written as ``vertical_disparity_*``.

    Returns
    -------
    dict
        The values written (arrays as written).

    Raises
    ------
    InputError
        No usable translation (e.g. a ``pure_rotation`` result), a bad ``baseline_mm``,
        header or file name, an unwritable folder.
    """
    from .. import __version__

    R, t, stats = _result_fields(result)
    check_rotation("result", "R", R)
    norm = float(np.linalg.norm(t))
    if not np.all(np.isfinite(t)) or norm < 1e-12:
        raise InputError(f"{Path(path)}: the result has no baseline direction (t = {t.tolist()}); "
                         "nothing to write as extrinsics")
    t_unit = t / norm
    if baseline_mm is None:
        T, units = t_unit, "unit"
    else:
        if not np.isfinite(baseline_mm) or baseline_mm <= 0:
            raise InputError(f"baseline_mm: expected a positive length, got {short(baseline_mm)}")
        T, units = t_unit * float(baseline_mm), "mm"
    from .. import quaternion

    q = quaternion.canonical(quaternion.from_matrix(R))
    E = _skew(T) @ R
    F = np.linalg.inv(camera_right.K).T @ E @ np.linalg.inv(camera_left.K)
    if abs(F[2, 2]) > 1e-12 * np.abs(F).max():
        F = F / F[2, 2]
    rect = rectify(camera_left, camera_right, R, T, alpha=alpha)

    items = [("#", f"stereo_ro extrinsics. Convention: {CONVENTION}."),
             ("#", "T_units: 'unit' means |T| = 1 (no metric scale); P2 and Q carry the units of T."),
             ("R", R), ("T", T.reshape(3, 1)), ("T_units", units), ("E", E), ("F", F)]
    if camera_left.wide or camera_right.wide:
        items.insert(-1, ("#", "F = K_right^-T E K_left^-1 of the cameras' K only: ds, eucm and omni images do "
                               "not follow it (their epipolar lines are curves); use E with the camera models."))
    if rect is None:
        items += [("#", "No rectification: OpenCV cannot rectify a pinhole and a fisheye camera together."),
                  ("rectification", "none")]
    else:
        if rect["maps"] == "model":
            items += [("#", f"A {camera_left.model} and a {camera_right.model} camera: R1 R2 from cv2.stereoRectify "
                            "(CALIB_ZERO_DISPARITY); P1 P2 Q are pinhole targets; rectification maps come from the "
                            "camera models (stereo_ro.rectify), not cv2.initUndistortRectifyMap.")]
        else:
            items += [("#", "R1 R2 P1 P2 Q from cv2.stereoRectify (CALIB_ZERO_DISPARITY), imageSize = the left size.")]
        kind = "model" if rect["maps"] == "model" else "fisheye" if camera_left.model == "fisheye" else "pinhole"
        items += [("R1", rect["R1"]), ("R2", rect["R2"]), ("P1", rect["P1"]), ("P2", rect["P2"]), ("Q", rect["Q"]),
                  ("rectification", kind),
                  ("rectified_width", int(rect["size"][0])), ("rectified_height", int(rect["size"][1]))]
    items += [("image_width1", int(camera_left.width)), ("image_height1", int(camera_left.height)),
              ("image_width2", int(camera_right.width)), ("image_height2", int(camera_right.height)),
              ("#", "q: rotation quaternion (w, x, y, z) of R; baseline_unit: Horn's b = -T/|T| (left centre "
                    "to right centre, right-camera coordinates)."),
              ("q", q.reshape(4, 1)), ("baseline_unit", (-t_unit).reshape(3, 1))]
    if "covariance" in stats:
        items += [("#", "covariance: 5x5 of (omega, beta), radians^2: R_true = exp([omega]x) R, "
                        "b_true = normalize(b + basis @ beta)."),
                  ("covariance", stats["covariance"])]
    for key in ("rotation_sigma_deg", "baseline_sigma_deg", "rms_px", "sigma_px", "inliers", "status"):
        if key in stats:
            items.append((key, stats[key]))
    if rectification_quality is not None:
        items += [("#", "Rectification quality: |y_left - y_right| of the inlier matches after rectification, px."),
                  ("vertical_disparity_median_px", float(rectification_quality["median_px"])),
                  ("vertical_disparity_p95_px", float(rectification_quality["p95_px"])),
                  ("vertical_disparity_matches", int(rectification_quality["n"]))]
    items += [("method", str(method)), ("stereo_ro_version", str(__version__)),
              ("opencv_version", str(cv2.__version__))]
    _write_filestorage(path, items, header)
    return {k: v for k, v in items if k != "#"}


def write_intrinsics(path, camera_left, camera_right, *, header="1.0"):
    """Write ``intrinsics.yml`` with OpenCV stereo_calib's keys ``M1 D1 M2 D2``.

    The sample has no image sizes or model names; stereo_ro adds ``image_width1``,
    ``image_height1``, ``model1`` (and ``2``), which :func:`read_opencv_cameras` reads.

    Parameters
    ----------
    path : str or Path
    camera_left, camera_right : stereo_ro.Camera
    header : {"1.0", "1.2"}

    Raises
    ------
    InputError
        A ds, eucm or omni camera: OpenCV's readers of ``M1 D1`` would take its coefficients
        for a pinhole camera's (omni's five as ``k1 k2 p1 p2 k3``, silently wrong).
    """
    for i, cam in ((1, camera_left), (2, camera_right)):
        if cam.wide:
            raise InputError(f"{Path(path)}: intrinsics.yml (OpenCV's M{i} D{i}) cannot hold a {cam.model} camera: "
                             "OpenCV would read its coefficients as a pinhole camera's; write stereo_ro JSON "
                             "(stereo_ro.io.write_json) or a Kalibr or Basalt file")
    items = [("#", "stereo_ro intrinsics (OpenCV stereo_calib keys): M1 D1 left camera, M2 D2 right camera.")]
    for i, cam in ((1, camera_left), (2, camera_right)):
        items += [(f"M{i}", np.array(cam.K)), (f"D{i}", np.array(cam.dist).reshape(1, -1)),
                  (f"image_width{i}", int(cam.width)), (f"image_height{i}", int(cam.height)),
                  (f"model{i}", cam.model)]
    _write_filestorage(path, items, header)


# ---------------------------------------------------------------------------
# Readers


def _pose_from_fields(path, fields):
    if "R" not in fields or "T" not in fields:
        missing = [k for k in ("R", "T") if k not in fields]
        raise InputError(f"{path}: not an extrinsics file (no {' or '.join(missing)})")
    R = check_rotation(path, "R", as_matrix(path, "R", fields["R"], (3, 3)))
    T = as_matrix(path, "T", fields["T"], (3,))
    return R, T


def read_extrinsics(path):
    """Read an extrinsics file: OpenCV stereo_calib's ``R T ...`` or stereo_ro's.

    Parameters
    ----------
    path : str or Path
        A FileStorage YAML (either header), XML or JSON file with ``R`` and ``T``.

    Returns
    -------
    Extrinsics

    Raises
    ------
    InputError
        Missing, empty or malformed file; no ``R`` or ``T``; ``R`` not a rotation.
    """
    p = Path(path)
    fields = read_filestorage(p)
    R, T = _pose_from_fields(p, fields)
    units = fields.get("T_units")
    if units is not None and units not in T_UNITS:
        raise InputError(f"{p}: T_units must be one of {T_UNITS}, got {short(units)}")
    rest = {k: v for k, v in fields.items() if k not in ("R", "T", "T_units")}
    return Extrinsics(R=R, T=T, T_units=units, fields=rest, path=p)


# OpenCV 2.4's calibration tutorial (out_camera_data.xml) capitalises its keys.
TUTORIAL_KEYS = {"Camera_Matrix": "camera_matrix", "Distortion_Coefficients": "distortion_coefficients",
                 "image_Width": "image_width", "image_Height": "image_height"}


def opencv_camera_specs(path, f):
    """``(specs, pose)`` of an OpenCV FileStorage file's fields: one or two CameraSpec, PoseSpec or None.

    The layouts are those of :func:`read_opencv_cameras`; a spec's size is None where the file
    has none.
    """
    from .model import CameraSpec, PoseSpec

    p = Path(path)
    f = {TUTORIAL_KEYS.get(k, k): v for k, v in f.items()}

    def spec(key, K, D, suffix, model, d_key):
        K = as_matrix(p, key, K, (3, 3))
        if D is None:
            # FORMATS.md: an incomplete file is an error. A camera without its distortion would be
            # solved as distortion-free, silently (far off on a real lens).
            raise InputError(f"{p}: {key} has no distortion coefficients ({d_key} missing); an incomplete "
                             f"calibration (write {d_key}: [0, 0, 0, 0, 0] for a lens without distortion)")
        D = numeric_array(f"{p}: {d_key}", D).ravel()
        if not isinstance(model, str):
            raise InputError(f"{p}: the model of {key} must be a string, got {short(model)}")
        keys = (f"image_width{suffix}", f"image_height{suffix}")
        if f.get(keys[0]) is None and suffix:
            keys = ("image_width", "image_height")
        w, h = f.get(keys[0]), f.get(keys[1])
        size = None
        if w is not None and h is not None:
            size = (integer(f"{p}: {keys[0]}", w, minimum=1), integer(f"{p}: {keys[1]}", h, minimum=1))
        return CameraSpec(model, K, D, size, key)

    specs = None
    for kl, kr in (("M1", "M2"), ("K1", "K2")):
        if kl in f and kr in f:
            specs = [spec(k, f[k], f.get(f"D{i}"), str(i), f.get(f"model{i}", "pinhole"), f"D{i}")
                     for i, k in ((1, kl), (2, kr))]
            break
    if specs is None and "camera_matrix" in f:
        fisheye = f.get("fisheye_model", 0)
        model = "fisheye" if integer(f"{p}: fisheye_model", 0 if fisheye is None else fisheye) else "pinhole"
        specs = [spec("camera_matrix", f["camera_matrix"], f.get("distortion_coefficients"), "", model,
                      "distortion_coefficients")]
    if specs is None:
        raise InputError(f"{p}: no camera in the file (expected M1/M2, K1/K2 or camera_matrix; "
                         f"found {', '.join(sorted(f)) or 'no keys'})")
    pose = None
    if "R" in f and "T" in f:
        R, T = _pose_from_fields(p, f)
        units = f.get("T_units")
        if units is not None and units not in T_UNITS:
            raise InputError(f"{p}: T_units must be one of {T_UNITS}, got {short(units)}")
        pose = PoseSpec(R, T, units, "R, T" + (f" (T_units: {units})" if units else ""))
    return specs, pose


def read_opencv_cameras(path, *, size=None, fields=None):
    """Cameras of an OpenCV FileStorage file, and the pose when the file has one.

    Recognised layouts (detected from the keys):

    - OpenCV stereo_calib ``intrinsics.yml``: ``M1 D1 M2 D2``;
    - ``K1 D1 K2 D2`` (with ``R T`` in the same file, e.g. the chessboard reference);
    - OpenCV's single-camera calibration output: ``camera_matrix``,
      ``distortion_coefficients``, ``image_width``, ``image_height`` (``fisheye_model: 1``
      for a fisheye lens).

    Parameters
    ----------
    path : str or Path
    size : (width, height), optional
        The image size when the file has none (stereo_calib's files do not).
    fields : dict, optional
        The file already read by :func:`read_filestorage`.

    Returns
    -------
    left : Camera
    right : Camera or None
        None for a single-camera file.
    extrinsics : Extrinsics or None
        ``R``, ``T`` when the file has them (``T_units`` as the file says, else None).
    """
    p = Path(path)
    f = read_filestorage(p) if fields is None else fields
    specs, pose = opencv_camera_specs(p, f)
    names = ("the left camera", "the right camera")
    cams = [sp.camera(p, size, sp.name if len(specs) == 1 else f"{sp.name} ({names[i]})")
            for i, sp in enumerate(specs)]
    ext = None
    if pose is not None:
        ext = Extrinsics(R=pose.R, T=pose.T, T_units=f.get("T_units"),
                         fields={k: v for k, v in f.items() if k not in ("R", "T", "T_units")}, path=p)
    return cams[0], (cams[1] if len(cams) > 1 else None), ext
