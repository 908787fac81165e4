"""Strict value checks shared by every loader: numbers are numbers, and the message names the key.

YAML and JSON give strings, booleans and numbers; NumPy turns ``"520"`` into 520.0 and
``true`` into 1.0 without a word. A calibration or configuration that says ``K: [["520", ...]]``
or ``image_width: "640"`` or ``size: [true, 480]`` was written wrong (a quoting tool, a
template), and reading it as numbers would hide that. These checks refuse every non-number
where a number belongs with one line ``<where>: expected a number, got '520' (a string)``.

``where`` is the prefix of the message: the file and the key (``calib.yml: M1``).
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from ..errors import InputError

__all__ = ["is_number", "number", "integer", "numeric_array", "image_size", "short"]


def short(value, limit=60):
    """``repr(value)`` cut to ``limit`` characters for one error line (never the whole value).

    A list or dict is summarised by its length before its repr is formed, so that a huge
    value costs nothing to describe.
    """
    if isinstance(value, (list, tuple, dict, set)) and len(value) > 16:
        return f"<{type(value).__name__} of {len(value)} items>"
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001  (a value that cannot describe itself)
        text = f"<{type(value).__name__}>"
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def is_number(v):
    """A real number of Python or NumPy, not a bool, not a string."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _kind(v):
    if isinstance(v, (bool, np.bool_)):
        return " (a boolean)"
    if isinstance(v, str):
        return " (a string)"
    if v is None:
        return " (empty)"
    return ""


def number(where, v, *, finite=True):
    """``v`` as a float; InputError unless it is a (finite) real number."""
    if not is_number(v):
        raise InputError(f"{where}: expected a number, got {short(v)}{_kind(v)}")
    try:
        f = float(v)
    except OverflowError:
        raise InputError(f"{where}: expected a number, got an integer beyond the float range") from None
    if finite and not math.isfinite(f):
        raise InputError(f"{where}: expected a finite number, got {short(v)}")
    return f


def integer(where, v, *, minimum=None):
    """``v`` as an int; InputError unless it is an integer (``640.0`` is not) of at least ``minimum``."""
    if not (isinstance(v, (numbers.Integral, np.integer)) and not isinstance(v, (bool, np.bool_))):
        raise InputError(f"{where}: expected an integer, got {short(v)}{_kind(v)}")
    i = int(v)
    if minimum is not None and i < minimum:
        raise InputError(f"{where}: expected an integer >= {minimum}, got {i}")
    return i


def _check_elements(where, value, depth=0):
    if depth > 4:
        raise InputError(f"{where}: nested too deeply for a matrix")
    if isinstance(value, (list, tuple)):
        for x in value:
            _check_elements(where, x, depth + 1)
    elif not is_number(value):
        raise InputError(f"{where}: expected numbers, got {short(value)}{_kind(value)}")


def numeric_array(where, value, shape=None, *, finite=True):
    """``value`` (nested lists of numbers, or a numeric ndarray) as float64; InputError otherwise.

    Parameters
    ----------
    where : str
        Message prefix (file and key).
    value : list or ndarray
    shape : tuple of int, optional
        Reshaped to it when the total size matches; InputError when it does not.
    finite : bool
        Refuse NaN and infinity.
    """
    if isinstance(value, np.ndarray):
        if value.dtype == np.bool_ or not (np.issubdtype(value.dtype, np.integer)
                                           or np.issubdtype(value.dtype, np.floating)):
            if value.dtype != object:
                raise InputError(f"{where}: expected numbers, got an array of {value.dtype}")
            _check_elements(where, value.tolist())
    elif isinstance(value, (list, tuple)):
        _check_elements(where, value)
    elif is_number(value):
        pass
    else:
        raise InputError(f"{where}: expected numbers, got {short(value)}{_kind(value)}")
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{where}: expected a matrix of numbers (rows of equal length)") from None
    if shape is not None:
        want = int(np.prod(shape))
        if a.size != want:
            raise InputError(f"{where}: has {a.size} values, expected {want} ({shape})")
        a = a.reshape(shape)
    if finite and not np.all(np.isfinite(a)):
        raise InputError(f"{where}: contains NaN or inf")
    return a


def image_size(where, v):
    """``(width, height)``: two positive integers (a list or tuple); InputError otherwise."""
    if not (isinstance(v, (list, tuple)) and len(v) == 2):
        raise InputError(f"{where}: expected [width, height] (two positive integers), got {short(v)}")
    return tuple(integer(f"{where}[{k}]", x, minimum=1) for k, x in enumerate(v))
