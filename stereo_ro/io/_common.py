"""Shared helpers of the file front end: file checks, atomic writes, unit handling."""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..errors import InputError

# Metres per unit of a length unit name; "unit" means |T| = 1 (no metric scale).
LENGTH_UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}
T_UNITS = ("unit",) + tuple(LENGTH_UNITS)


def check_readable(path):
    """The path as a Path, or InputError when it is missing, not a file or empty."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: file not found")
    if not p.is_file():
        kind = "a folder" if p.is_dir() else "a FIFO, socket or device"
        raise InputError(f"{p}: not a regular file ({kind})")
    if p.stat().st_size == 0:
        raise InputError(f"{p}: file is empty")
    return p


def read_text(path, what="calibration or configuration file"):
    """Text of a readable UTF-8 file of at most 1 MiB (:mod:`.bounded_yaml`), InputError otherwise."""
    from .bounded_yaml import read_bounded_text

    return read_bounded_text(path, what=what)


@contextmanager
def atomic_path(path, suffix=None):
    """Yield a temporary path in the folder of ``path``; on success move it over ``path``.

    The temporary name ends with ``suffix`` (default: the suffix of ``path``), so writers
    that choose the format from the name (``cv2.FileStorage``) see the right one. If the
    body raises, the temporary file is removed and ``path`` is untouched.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"{target}: folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{target.name}.", suffix=suffix or target.suffix)
    os.close(fd)
    try:
        yield tmp
        # mkstemp's 0600 would become the file's mode: give it what open() would (umask).
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_text_atomic(path, text):
    """Write ``text`` to ``path`` through a temporary file and ``os.replace``."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())


def convert_length(T, from_units, to_units):
    """``T`` converted between length units; ``"unit"`` converts only to ``"unit"``."""
    T = np.asarray(T, dtype=np.float64)
    if from_units == to_units:
        return T.copy()
    if from_units not in LENGTH_UNITS or to_units not in LENGTH_UNITS:
        raise InputError(f"cannot convert a translation in {from_units!r} to {to_units!r}")
    return T * (LENGTH_UNITS[from_units] / LENGTH_UNITS[to_units])


def as_matrix(path, key, value, shape):
    """``value`` as a float array of ``shape`` (a total size that matches), or InputError.

    Strict (:func:`.strict.numeric_array`): a string or a boolean where a number belongs is
    refused, naming the key.
    """
    from .strict import numeric_array

    return numeric_array(f"{path}: {key}", value, shape)


def check_rotation(path, key, R):
    """InputError unless ``R`` is a rotation matrix to 1e-5 (files print 6 or more digits)."""
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-5 or np.linalg.det(R) < 0:
        raise InputError(f"{path}: {key} is not a rotation matrix")
    return R
