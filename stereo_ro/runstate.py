"""What keeps the results of a run from being lost or mixed: the output lock and the fingerprint.

**The lock.** :class:`OutputLock` holds ``flock(LOCK_EX)`` on ``.<name>.lock`` beside the output
folder for the whole run. The OS releases it when its holder dies (SIGKILL, a power loss leaves
only an unlocked file, which the next run reuses), so there is no stale PID to guess about. A
second run on the same folder refuses at once, naming the holder (pid, host, command, start);
before the results are committed the holder checks that the lock file is still its own.

**The fingerprint.** A result depends on its inputs' content (the images' bytes, the cameras),
its options (features, robust search, baseline, seed; for a rig the pooling and output options
too), the command and the version of stereo_ro; not on ``--jobs``, the executor, or where the
files are. :func:`fingerprint` records all of it with a digest; ``result.json`` carries it as
``fingerprint`` (its ``options`` are the options of the run), and ``--resume`` refuses a folder
whose fingerprint differs, saying what differs (:func:`differences`).
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import socket
import sys
import time
from pathlib import Path

import numpy as np

from .errors import InputError, RunCutShort

__all__ = ["OutputLock", "file_digest", "camera_description", "fingerprint", "differences"]


class OutputLock:
    """An exclusive, non-blocking ``flock`` on ``<parent>/.<name>.lock`` (a context manager).

    Parameters
    ----------
    out : path
        The output folder (it need not exist; its parent must).
    what : str
        Who holds it, for the message of a second run (default: this command line).
    """

    def __init__(self, out, what=None):
        self.out = Path(out)
        parent = self.out.parent if str(self.out.parent) else Path(".")
        self.path = parent / f".{self.out.name}.lock"
        self.what = what or " ".join(Path(a).name if i == 0 else a for i, a in enumerate(sys.argv))
        self.fd = None

    def acquire(self):
        for _ in range(10):  # the file may be replaced between open and flock: try again
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as exc:
                raise InputError(f"{self.out}: cannot create its lock file {self.path.name} "
                                 f"({exc.strerror or exc})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = _read_holder(fd)
                os.close(fd)
                if exc.errno in (errno.EAGAIN, errno.EACCES):
                    raise InputError(f"{self.out}: in use by another run ({holder}); wait for it to end or "
                                     "give another --out") from None
                raise InputError(f"{self.out}: cannot lock the folder ({exc.strerror or exc})") from None
            if self._same_file(fd):
                break
            os.close(fd)  # unlinked by its previous holder meanwhile
        else:  # pragma: no cover
            raise InputError(f"{self.out}: cannot lock the folder (its lock file keeps changing)")
        self.fd = fd
        text = (f"pid {os.getpid()} on {socket.gethostname()}: {self.what[:200]} "
                f"(since {time.strftime('%Y-%m-%d %H:%M:%S')})\n")
        os.ftruncate(fd, 0)
        os.pwrite(fd, text.encode("utf-8", "replace"), 0)
        return self

    def _same_file(self, fd):
        try:
            return os.fstat(fd).st_ino == os.stat(self.path).st_ino
        except OSError:
            return False

    def check(self):
        """RunCutShort unless the lock is still held on the file at :attr:`path` (before a commit)."""
        if self.fd is None or not self._same_file(self.fd):
            raise RunCutShort(f"{self.out}: the folder's lock file {self.path.name} was removed or replaced "
                              "during the run; nothing was committed (finished pairs are kept)")

    def release(self):
        if self.fd is None:
            return
        try:
            if self._same_file(self.fd):
                os.unlink(self.path)  # removed while still held: a waiting run opens a new file
        except OSError:
            pass
        os.close(self.fd)
        self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


def _read_holder(fd):
    try:
        text = os.pread(fd, 400, 0).decode("utf-8", "replace").strip()
    except OSError:
        text = ""
    return " ".join(text.split()) or "holder unknown"


def file_digest(path, chunk=1 << 20):
    """SHA-256 of a file's bytes (hex), read in chunks; an fsspec URL (:mod:`stereo_ro.urls`) too."""
    from .urls import UrlPath, as_path

    h = hashlib.sha256()
    p = as_path(path)
    try:
        with (p.open("rb") if isinstance(p, UrlPath) else open(path, "rb")) as f:
            while True:
                block = f.read(chunk)
                if not block:
                    break
                h.update(block)
    except OSError as exc:
        raise InputError(f"{path}: cannot read the file ({exc.strerror or exc})") from None
    return h.hexdigest()


def camera_description(cam):
    """The values of a camera a result depends on (model, K, dist, size), JSON-ready."""
    return {"model": cam.model, "K": np.asarray(cam.K, float).tolist(), "dist": np.asarray(cam.dist, float).tolist(),
            "size": [int(v) for v in cam.size]}


def _plain(v):
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in sorted(v.items(), key=lambda kv: str(kv[0]))}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, Path):
        return str(v)
    return v


def fingerprint(command, inputs, cameras, options):
    """What a result depends on, and its digest.

    Parameters
    ----------
    command : str
        ``"calibrate"``, ``"sequence"``, ...
    inputs : dict
        Name -> content digest (:func:`file_digest`) of each input file.
    cameras : sequence of Camera
    options : dict
        Every option the result depends on (not ``jobs``).

    Returns
    -------
    dict
        ``version``, ``command``, ``inputs``, ``cameras``, ``options`` and ``digest`` (SHA-256
        of the rest, as canonical JSON).
    """
    from . import __version__

    body = _plain({"version": __version__, "command": command, "inputs": dict(inputs),
                   "cameras": [camera_description(c) for c in cameras], "options": dict(options)})
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return {**body, "digest": hashlib.sha256(text.encode()).hexdigest()}


def differences(recorded, expected):
    """What differs between two fingerprints, as short names (``inputs.left``, ``options.ratio``)."""
    if not isinstance(recorded, dict) or "digest" not in recorded:
        return ["no fingerprint (written by an older stereo_ro)"]
    if recorded.get("digest") == expected.get("digest"):
        return []
    out = []
    for key in ("version", "command", "cameras"):
        if recorded.get(key) != _plain(expected.get(key)):
            out.append(key)
    for key in ("inputs", "options"):
        a, b = recorded.get(key) or {}, _plain(expected.get(key) or {})
        out += [f"{key}.{k}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return out or ["digest"]
