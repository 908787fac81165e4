"""The cameras of a run: one or two calibration files, image sizes, warnings, the metric baseline.

:func:`load_cameras` turns what the user gave (``--intrinsics`` once or twice, ``rig.calibration``
as one path or ``[left, right]``, a :class:`stereo_ro.io.Calibration`, cameras) into the two
cameras of a run, with

- the image sizes from the images (``pair``, ``calibrate``, ``sequence``) or ``--image-size``
  (``solve``) for files that have none, checked against the file where it has one;
- a warning whenever one camera is used for both views (never silently);
- where the pose in the input came from, for ``--baseline from-calibration``
  (:func:`resolve_baseline`): ROS ``P2``, Kalibr ``T_cn_cnm1``, ORB-SLAM ``Camera.bf``, an OpenCV
  ``T`` with ``T_units``...
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera
from .errors import InputError

__all__ = ["CameraInputs", "load_cameras", "resolve_baseline", "BASELINE_FROM_CALIBRATION", "image_size"]

BASELINE_FROM_CALIBRATION = "from-calibration"


@dataclass
class CameraInputs:
    """The two cameras of a run and what the user should know about them.

    Attributes
    ----------
    left, right : Camera
    source : str or None
        The calibration file(s), for messages and ``result.json``.
    calibration : stereo_ro.io.Calibration or None
        As read (None when cameras were given directly).
    shared : bool
        One camera used for both views.
    warnings : list of str
    """

    left: Camera
    right: Camera
    source: str | None = None
    calibration: object = None
    shared: bool = False
    warnings: list = field(default_factory=list)

    def record(self):
        """The ``calibration`` entry of ``result.json``."""
        c = self.calibration
        return {"files": [str(p) for p in (getattr(c, "paths", None) or ([c.path] if c is not None and c.path
                                                                          else []))],
                "format": getattr(c, "format", None), "kind": getattr(c, "kind", None) or None,
                "shared_camera": self.shared,
                "pose_source": getattr(c, "T_source", None), "T_units": getattr(c, "T_units", None),
                "warnings": list(self.warnings)}


def _is_path(v):
    return isinstance(v, (str, Path))


def image_size(path):
    """``(width, height)`` of an image file (read with OpenCV), InputError when unreadable."""
    from .features import load_image

    img = load_image(path, name=None)
    return int(img.shape[1]), int(img.shape[0])


def load_cameras(calibration, sizes=None, *, two_views=True):
    """The cameras of a run.

    Parameters
    ----------
    calibration : path, sequence of one or two paths, Calibration, Camera or (Camera, Camera)
    sizes : (width, height), or a pair of them (left, right), optional
        The images' sizes (or ``--image-size``): used where the file has none, checked where
        it has one.
    two_views : bool
        False for ``sequence`` (one moving camera): the left camera is used, no warning.

    Returns
    -------
    CameraInputs
    """
    from .io import Calibration, read_calibration

    if isinstance(calibration, Camera):
        calibration = (calibration,)
    if isinstance(calibration, (tuple, list)) and calibration and all(isinstance(c, Camera) for c in calibration):
        cams = list(calibration)
        if len(cams) > 2:
            raise InputError(f"expected one or two cameras, got {len(cams)}")
        shared = len(cams) == 1
        right = cams[-1]
        return CameraInputs(cams[0], right, None, None, shared and two_views,
                            ["one camera is used for both views"] if shared and two_views else [])
    if _is_path(calibration):
        calibration = [calibration]
    if isinstance(calibration, (tuple, list)):
        paths = list(calibration)
        if not 1 <= len(paths) <= 2 or not all(_is_path(p) for p in paths):
            raise InputError(f"expected one or two calibration files (left, right), got {calibration!r}")
        calibration = read_calibration(paths, size=sizes)
    if not isinstance(calibration, Calibration):
        raise InputError(f"not a calibration: {calibration!r}")
    c = calibration
    paths = getattr(c, "paths", None) or ([c.path] if c.path is not None else [])
    source = " + ".join(str(p) for p in paths) or None
    warnings = list(getattr(c, "notes", []) or [])
    shared = c.right is None
    right = c.left if shared else c.right
    if shared and two_views:
        where = paths[0] if paths else "the calibration"
        want = _right_size(sizes)
        if want is not None and tuple(want) != tuple(c.left.size):
            from .io.model import ImageSizeMismatch

            raise ImageSizeMismatch(f"{where}: one camera ({c.left.size[0]}x{c.left.size[1]}) for both views, but "
                                    f"the right images are {want[0]}x{want[1]}: give the right camera's calibration "
                                    "too (--intrinsics LEFT --intrinsics RIGHT)", c.left.size, want, 1)
        warnings.append(f"{where}: one camera ({c.kind or c.format or 'calibration'} file) is used for both views; "
                        "give --intrinsics LEFT --intrinsics RIGHT (rig.calibration: [left, right]) if the two "
                        "cameras differ")
    from .pipeline import check_no_fold_inside

    for side, cam in (("left", c.left), ("right", right)):
        check_no_fold_inside(cam, f"{source or 'calibration'}: the {side} camera")
    return CameraInputs(c.left, right, source, c, shared and two_views, warnings)


def _right_size(sizes):
    if sizes is None:
        return None
    if len(sizes) == 2 and all(isinstance(v, (int, np.integer)) for v in sizes):
        return tuple(sizes)
    return None if sizes[-1] is None else tuple(sizes[-1])


def resolve_baseline(baseline_mm, inputs):
    """``(baseline_mm, source)``: a number as given, or the metric ``|T|`` of the input.

    Parameters
    ----------
    baseline_mm : float, None or ``"from-calibration"``
    inputs : CameraInputs

    Returns
    -------
    baseline_mm : float or None
    source : str or None
        Where the length came from (``"camchain.yaml: cam1/T_cn_cnm1: |T| = 110.07 mm"``).

    Raises
    ------
    InputError
        ``from-calibration`` when the input has no pose, or a pose without a metric unit.
    """
    if baseline_mm != BASELINE_FROM_CALIBRATION:
        return baseline_mm, None if baseline_mm is None else "given (--baseline)"
    c = inputs.calibration
    where = inputs.source or "the calibration"
    how = "give the length with its unit instead, e.g. --baseline 120mm"
    if c is None or c.T is None:
        raise InputError(f"{where}: --baseline from-calibration: the calibration has no stereo pose, so no metric "
                         f"baseline; {how}")
    if c.T_units is None:
        raise InputError(f"{where}: --baseline from-calibration: T ({c.T_source}) has no unit (OpenCV's "
                         f"stereoCalibrate T is in the units of the target's squares; add T_units); {how}")
    if c.T_units == "unit":
        raise InputError(f"{where}: --baseline from-calibration: T ({c.T_source}) has unit length, no metric "
                         f"scale; {how}")
    mm = float(np.linalg.norm(c.T_in("mm")))
    if not np.isfinite(mm) or mm <= 0:
        raise InputError(f"{where}: --baseline from-calibration: |T| = {mm} is not a positive length; {how}")
    return mm, f"{c.T_source}: |T| = {mm:.6g} mm"
