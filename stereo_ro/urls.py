"""Input images given as fsspec URLs (``memory://``, ``file://``, ``s3://``, ...).

A path with a URL scheme (``scheme://...``; a Windows drive such as ``C:\\`` is not one) is read
through `fsspec <https://filesystem-spec.readthedocs.io>`_; every other path stays a local
:class:`pathlib.Path`, read as before. fsspec is imported only when a URL is met, so the base
install (without fsspec) reads local paths unchanged, and a URL without fsspec, or without the
protocol's implementation (``s3fs`` for ``s3://``), is one :class:`~stereo_ro.errors.InputError`
naming the path.

Only inputs: the pairing's listing and globs, the images' bytes, sizes and digests. Outputs
(result folders, locks) stay local paths.

:class:`UrlPath` offers the part of :class:`pathlib.Path`'s interface the pairing and the image
reader use (``name``, ``stem``, ``suffix``, ``/``, ``exists``, ``is_dir``, ``is_file``,
``iterdir``, ``read_bytes``, ``open``), so those read a URL as they read a local path.
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path

from .errors import InputError

__all__ = ["is_url", "as_path", "UrlPath", "glob_files"]

# A scheme of two or more characters: "C://x" and "C:\\x" are Windows drives, not URLs.
_SCHEME = re.compile(r"^(?P<scheme>[A-Za-z][A-Za-z0-9+.\-]+)://")


def is_url(path):
    """True when ``path`` is a string with a URL scheme (``memory://...``); Paths never are."""
    return isinstance(path, (str, UrlPath)) and _SCHEME.match(str(path)) is not None


def as_path(path):
    """A :class:`UrlPath` for a URL, else a :class:`pathlib.Path` (local paths as before)."""
    if isinstance(path, UrlPath):
        return path
    return UrlPath(str(path)) if is_url(path) else Path(path)


def _filesystem(url):
    """``(fs, path)`` of a URL; InputError naming it when fsspec or the protocol is missing."""
    try:
        from fsspec.core import url_to_fs
    except ImportError:
        raise InputError(f"{url}: reading a URL needs fsspec, which is not installed "
                         "(pip install fsspec, or give a local path)") from None
    try:
        return url_to_fs(url)
    except ImportError as exc:  # fsspec knows the protocol, its package is missing (s3fs, gcsfs...)
        raise InputError(f"{url}: no fsspec implementation for this protocol ({exc})") from None
    except ValueError as exc:  # "Protocol not known: foo"
        raise InputError(f"{url}: {exc}") from None


class UrlPath:
    """An input file or folder named by a URL (read with fsspec).

    Parameters
    ----------
    url : str
        ``scheme://...`` as the user wrote it; :func:`str` gives it back unchanged.
    """

    __slots__ = ("url",)

    def __init__(self, url):
        self.url = str(url)

    def __str__(self):
        return self.url

    def __repr__(self):
        return f"UrlPath({self.url!r})"

    def __eq__(self, other):
        return isinstance(other, UrlPath) and other.url == self.url

    def __hash__(self):
        return hash(self.url)

    def __truediv__(self, name):
        return UrlPath(self.url.rstrip("/") + "/" + str(name))

    @property
    def _tail(self):
        return self.url[_SCHEME.match(self.url).end():]

    @property
    def name(self):
        return posixpath.basename(self._tail.rstrip("/"))

    @property
    def suffix(self):
        return posixpath.splitext(self.name)[1]

    @property
    def stem(self):
        return posixpath.splitext(self.name)[0]

    @property
    def parent(self):
        head = self.url[:_SCHEME.match(self.url).end()]
        return UrlPath(head + posixpath.dirname(self._tail.rstrip("/")))

    def _info(self):
        """fsspec's ``info`` of the URL, or None when there is nothing there."""
        fs, path = _filesystem(self.url)
        try:
            return fs.info(path)
        except (FileNotFoundError, OSError):
            return None

    def exists(self):
        return self._info() is not None

    def is_dir(self):
        info = self._info()
        return info is not None and info.get("type") == "directory"

    def is_file(self):
        info = self._info()
        return info is not None and info.get("type") == "file"

    def iterdir(self):
        """The entries of a URL folder, named under this URL (as the user wrote it)."""
        fs, path = _filesystem(self.url)
        return [self / posixpath.basename(str(e).rstrip("/")) for e in fs.ls(path, detail=False)]

    def open(self, mode="rb"):
        if mode != "rb":
            raise ValueError(f"{self.url}: URLs are inputs only (read, mode 'rb')")
        fs, path = _filesystem(self.url)
        return fs.open(path, "rb")

    def read_bytes(self):
        with self.open("rb") as f:
            return f.read()


def glob_files(pattern):
    """The URLs matching a URL glob (``memory://images/left*.png``), as :class:`UrlPath`."""
    fs, path = _filesystem(pattern)
    return [UrlPath(fs.unstrip_protocol(p)) for p in fs.glob(path)]
