"""What a calibration reader parses, before it becomes :class:`stereo_ro.Camera` objects.

Every format family (``stereo_ro.io.kalibr``, ``.colmap``, ...) parses a file into a
:class:`Parsed`: the cameras as :class:`CameraSpec` (model name, ``K``, coefficients, image size
when the file has one) and, when the file determines it, the pose as :class:`PoseSpec`
(``X_right = R @ X_left + T``) or each camera's pose in a common reference frame
(``ref_from_cam``, 4x4, ``X_ref = M @ X_cam``: EuRoC's ``T_BS``, VINS-Fusion's ``body_T_cam``,
the inverse of mrcal's ``rt_cam_ref``), from which two files give the pose. Keeping this step
apart from the construction of the cameras lets the tests pin each format's parameter order
and directions, and lets the image size come from the images when the file has none.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import InputError
from ._common import check_rotation

__all__ = ["CameraSpec", "PoseSpec", "Parsed", "pose_from_matrix", "matrix_from_pose", "invert_rigid",
           "relative_pose", "size_text", "ImageSizeMismatch", "MissingImageSize"]


class ImageSizeMismatch(InputError):
    """The file's image size is not the images' (``file_size``, ``image_size``; ``side`` 0 left, 1 right)."""

    def __init__(self, text, file_size, image_size, side=0):
        super().__init__(text)
        self.file_size, self.image_size, self.side = tuple(file_size), tuple(image_size), side


class MissingImageSize(InputError):
    """A camera without an image size in its file, and none given."""


def size_text(size):
    """``"752x480"``."""
    return f"{int(size[0])}x{int(size[1])}"


@dataclass
class CameraSpec:
    """One camera as a file states it.

    Attributes
    ----------
    model : str
        The :class:`stereo_ro.Camera` model name ("pinhole", "fisheye", "ds", "eucm", "omni").
    K : (3, 3) ndarray
        ``fx, fy, cx, cy`` in pixels, in every model.
    dist : (M,) ndarray
        The model's parameters in stereo_ro's order (``stereo_ro.camera``).
    size : (width, height) or None
        None when the file has no image size.
    name : str
        Where in the file it is (``cam1``, ``Camera2``, ``camera 2``), for messages.
    """

    model: str
    K: np.ndarray
    dist: np.ndarray
    size: tuple | None
    name: str = ""

    def camera(self, path, size=None, what=None, side=0):
        """The :class:`Camera`, its size from the file or ``size`` (checked against each other).

        Raises
        ------
        InputError
            No size anywhere; the file's size differs from ``size`` (naming both); the camera
            is not valid (naming the file and the camera).
        """
        label = what or self.name or "camera"
        if self.size is not None and size is not None and tuple(map(int, size)) != tuple(map(int, self.size)):
            raise ImageSizeMismatch(f"{path}: {label} is calibrated for {size_text(self.size)} images, but the "
                                    f"images are {size_text(size)}", self.size, size, side)
        chosen = self.size if self.size is not None else size
        if chosen is None:
            raise MissingImageSize(f"{path}: {label} has no image size in the file; give it (size=(width, height) "
                             "in Python, --image-size WxH for solve, rig.image_size in a rig config; pair, "
                             "calibrate and sequence take it from the images)")
        try:
            return Camera(self.K, self.dist, tuple(int(v) for v in chosen), self.model)
        except InputError as exc:
            raise InputError(f"{path}: {label}: {exc}") from None


@dataclass
class PoseSpec:
    """The pose of the right camera, ``X_right = R @ X_left + T``, and where it came from.

    Attributes
    ----------
    R : (3, 3) ndarray
    T : (3,) ndarray
    units : str or None
        ``"m"``, ``"mm"``, ``"unit"``...; None when unknown (OpenCV's target units).
    source : str
        What in the file gave it (``"cam1/T_cn_cnm1"``, ``"Camera.bf"``...).
    """

    R: np.ndarray
    T: np.ndarray
    units: str | None
    source: str


@dataclass
class Parsed:
    """A calibration file parsed.

    Attributes
    ----------
    kind : str
        The registry's kind name (``stereo_ro.io.registry.KINDS``).
    path : Path
    cameras : list of CameraSpec
        One or two.
    pose : PoseSpec or None
        The right camera's pose when the file has both cameras and says it.
    ref_from_cam : list of (4, 4) ndarray or None
        Each camera's pose in a frame common to several files (``X_ref = M @ X_cam``, metres).
    extra : dict
        Other values (rectification, statistics, the file's own fields).
    notes : list of str
        Things the reader had to assume, reported as warnings.
    """

    kind: str
    path: Path
    cameras: list
    pose: PoseSpec | None = None
    ref_from_cam: list | None = None
    extra: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def matrix_from_pose(R, T):
    """4x4 ``[[R, T], [0, 0, 0, 1]]``."""
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, np.asarray(T, float).ravel()
    return M


def invert_rigid(M):
    """Inverse of a 4x4 rigid transform."""
    M = np.asarray(M, float)
    R, t = M[:3, :3], M[:3, 3]
    return matrix_from_pose(R.T, -R.T @ t)


def pose_from_matrix(path, key, M, units="m"):
    """A :class:`PoseSpec` from a 4x4 ``cam1_from_cam0`` (checked rigid)."""
    M = np.asarray(M, dtype=np.float64)
    if M.shape != (4, 4):
        raise InputError(f"{path}: {key} must be 4x4, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise InputError(f"{path}: {key} contains NaN or inf")
    if np.abs(M[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise InputError(f"{path}: {key}: last row must be [0, 0, 0, 1], got {M[3].tolist()}")
    R = check_rotation(path, f"{key} rotation", M[:3, :3])
    return PoseSpec(R.copy(), M[:3, 3].copy(), units, key)


def relative_pose(path, ref_left, ref_right, source):
    """``cam_right_from_cam_left`` of two ``ref_from_cam`` transforms (metres)."""
    M = invert_rigid(ref_right) @ np.asarray(ref_left, float)
    return pose_from_matrix(Path(path), source, M, "m")
