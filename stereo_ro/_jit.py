"""The numba decorators of the compiled kernels (one place for their options)."""

from __future__ import annotations

import numba

__all__ = ["jit", "jit_reduction"]


def jit(fn):
    """``numba.njit(cache=True, nogil=True)``, without the on-disk cache when there is nowhere to write it.

    numba caches next to the kernel's file, else in a user cache directory; with neither
    writable it raises at decoration. Then every process compiles once (a few seconds) instead.
    """
    try:
        return numba.njit(cache=True, nogil=True)(fn)
    except RuntimeError:
        return numba.njit(cache=False, nogil=True)(fn)


def jit_reduction(fn):
    """:func:`jit` that may reassociate sums and contract to FMAs (a vectorised reduction;
    the result moves by a few units of rounding). Finite inputs only: no ``nnan``/``ninf``."""
    flags = {"reassoc", "contract"}
    try:
        return numba.njit(cache=True, nogil=True, fastmath=flags)(fn)
    except RuntimeError:
        return numba.njit(cache=False, nogil=True, fastmath=flags)(fn)
