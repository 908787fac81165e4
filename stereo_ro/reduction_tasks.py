"""The pooled solve's tasks on the workers: each pair's inlier rays read from its folder, cached there.

A pair's inlier rays and their Jacobians live in ``pairs/<name>/inlier_rays.npz`` beside
``matches.npz``: made by the first task that needs them (from ``matches.npz`` and the
cameras), written atomically, stamped with the size and modification time of the
``matches.npz`` they came from (a stale file is made again). A worker process keeps the pairs it
reduced in memory (:data:`CACHE_BYTES` at most, least recently used out), and each
evaluation sends a worker the same share of the pairs (:meth:`FolderSource.groups`), so the
iterations of the pooled solve read each pair once; tasks run in the parent itself (one
local job) read the files each time instead. Nothing of the rays goes
back to the parent: a task answers with the sums of :mod:`stereo_ro.reduction`.
"""

from __future__ import annotations

import os
import tempfile
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from .errors import InputError
from .reduction import PairSource, chunks, pair_sums, sum_in_order

__all__ = ["RAYS_FILE", "FolderSource", "load_pair_noise", "load_pair_rays"]

RAYS_FILE = "inlier_rays.npz"
# Per worker process: 144 bytes a ray (two rays and two 3x2 Jacobians), ~5000 pairs of 400 rays.
CACHE_BYTES = 256 * 2 ** 20
# Tasks a worker for a round of the pairs' tests (one for the sums of an evaluation).
TEST_PARTS = 4

_cache = OrderedDict()  # folder -> (stamp, PairObservations, bytes)
_cache_bytes = 0
_lock = threading.Lock()


def _stamp(path):
    st = os.stat(path)
    return np.array([st.st_size, st.st_mtime_ns], dtype=np.int64)


def _make_rays_file(folder, cameras, stamp):
    from .pipeline import load_run_matches

    pl, pr, inl = load_run_matches(folder)
    rl, jl = cameras[0].pixels_to_rays(pl[inl])
    rr, jr = cameras[1].pixels_to_rays(pr[inl])
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{RAYS_FILE}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, rays_left=rl, rays_right=rr, jacobian_left=jl, jacobian_right=jr, matches_stamp=stamp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # as the pair's other files, not mkstemp's 0600
        os.replace(tmp, Path(folder) / RAYS_FILE)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return rl, rr, jl, jr


def load_pair_rays(folder, cameras):
    """``(rays_left, rays_right, jacobian_left, jacobian_right)`` of a pair folder's inliers.

    Read from ``inlier_rays.npz``, or made from ``matches.npz`` (and written) when that is
    missing or stale.
    """
    folder = Path(folder)
    try:
        stamp = _stamp(folder / "matches.npz")
    except OSError as exc:
        raise InputError(f"{folder / 'matches.npz'}: cannot read the matches of the pair ({exc.strerror})") from None
    path = folder / RAYS_FILE
    try:
        with np.load(path) as z:
            if np.array_equal(z["matches_stamp"], stamp):
                return tuple(np.asarray(z[k], float) for k in ("rays_left", "rays_right", "jacobian_left",
                                                                "jacobian_right"))
    except (OSError, KeyError, ValueError):
        pass  # missing, stale or unreadable: made again
    return _make_rays_file(folder, cameras, stamp)


def load_pair_noise(folder):
    """``{"sigma_scale": ..., "information_scale": ...}`` of a pair folder's inliers, (N,) each,
    from ``matches.npz``: each inlier's noise relative to the pair's sigma and the share of its
    information the noise model keeps (:class:`stereo_ro.robust.RobustResult`). A key is None
    where the file has none (written before the two-scale noise model) or all are 1."""
    path = Path(folder) / "matches.npz"
    out = {}
    try:
        with np.load(path) as z:
            inliers = np.asarray(z["inliers"], bool)
            for key in ("sigma_scale", "information_scale"):
                v = np.asarray(z[key], float)[inliers] if key in z.files else None
                out[key] = None if v is None or np.all(v == 1.0) else v
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"{path}: cannot read the matches of the pair ({exc})") from None
    return out


def _observations(folder, cameras, sigma_px, cache=True):
    """The pair's PairObservations, from this worker's cache (when ``cache``) or its folder."""
    global _cache_bytes
    from .rig import PairObservations

    if not cache:
        return PairObservations(Path(folder).name, *load_pair_rays(folder, cameras), sigma_px,
                                **load_pair_noise(folder))
    try:
        stamp = tuple(_stamp(Path(folder) / "matches.npz").tolist())  # a pair solved again is read again
    except OSError:
        stamp = None
    key = (str(folder), float(sigma_px), stamp)
    with _lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
            return hit[0]
    obs = PairObservations(Path(folder).name, *load_pair_rays(folder, cameras), sigma_px,
                           **load_pair_noise(folder))
    size = 144 * len(obs.rays_left)
    with _lock:
        if key not in _cache and size <= CACHE_BYTES:
            _cache[key] = (obs, size)
            _cache_bytes += size
            while _cache_bytes > CACHE_BYTES:
                _, (_, dropped) = _cache.popitem(last=False)
                _cache_bytes -= dropped
    return obs


def chunk_sums(entries, cameras, R, b, basis, cache=True):
    """The summed :class:`~stereo_ro.reduction.PairSums` of ``entries`` (``(folder, sigma_px)``), in order."""
    return sum_in_order(pair_sums(_observations(f, cameras, s, cache), R, b, basis) for f, s in entries)


def group_sums(chunk_entries, cameras, R, b, basis, cache=True):
    """:func:`chunk_sums` of each chunk of ``chunk_entries``: one task a worker, one sum a chunk.

    The chunks' sums come back separately: the parent adds them in the chunks' order, so the
    total does not depend on how the chunks were grouped into tasks.
    """
    return [chunk_sums(entries, cameras, R, b, basis, cache) for entries in chunk_entries]


def chunk_tests(entries, cameras, R, t, cache=True):
    """:func:`stereo_ro.rig._pair_test` of each of ``entries`` at ``(R, t)``."""
    from .rig import _pair_test

    return [_pair_test(_observations(f, cameras, s, cache), R, t) for f, s in entries]


class FolderSource(PairSource):
    """Pairs in their folders, reduced by an executor's workers (:mod:`stereo_ro.executors`).

    Each evaluation is one task a worker (:meth:`groups`): worker ``j`` always gets the pairs
    of the ``j``-th contiguous share of ``entries``, whichever pairs are still in the solve,
    so its cache holds its share and the scheduler sees a few tasks per iteration whatever
    the number of pairs.

    Parameters
    ----------
    executor : stereo_ro.executors.Executor
    entries : sequence of (folder, sigma_px)
    cameras : (Camera, Camera)
    """

    def __init__(self, executor, entries, cameras):
        self.executor = executor
        self.entries = [(str(f), float(s)) for f, s in entries]
        self.cameras = tuple(cameras)

    def groups(self, indices, parts=1):
        """The fixed chunks of ``indices`` (:func:`~stereo_ro.reduction.chunks`) grouped by worker.

        A chunk goes to the worker whose share of ``entries`` holds its first pair; each
        worker's chunks are cut into ``parts`` runs. Returns ``[(worker, chunks)]`` in the
        chunks' order, without empty runs.
        """
        workers = max(1, self.executor.workers)
        total = max(1, len(self.entries))
        shares = [[] for _ in range(workers)]
        for c in chunks(indices):
            shares[min(workers - 1, c[0] * workers // total)].append(c)
        out = []
        for j, share in enumerate(shares):
            for part in np.array_split(np.arange(len(share)), min(parts, len(share))) if share else []:
                out.append((j, [share[i] for i in part]))
        return out

    def _cache(self, tasks):
        # Tasks run in this process (one local job, or a single task, which the local pool
        # runs in place) read the pairs' files each time: the parent holds no rays.
        return not (self.executor.kind == "local" and (self.executor.workers == 1 or tasks <= 1))

    def sums(self, indices, R, b, basis):
        groups = self.groups(indices)
        cache = self._cache(len(groups))
        tasks = [([[self.entries[k] for k in c] for c in g], self.cameras, R, b, basis, cache) for _, g in groups]
        parts = self.executor.map(group_sums, tasks, owners=[j for j, _ in groups])
        return sum_in_order(s for part in parts for s in part)

    def tests(self, indices, R, t):
        # A pair's test (its own refit) costs ~10^3 times its sums: several tasks a worker, so
        # that an idle worker can take over a busy one's (Dask's work stealing).
        groups = self.groups(indices, TEST_PARTS)
        cache = self._cache(len(groups))
        tasks = [([self.entries[k] for c in g for k in c], self.cameras, R, t, cache) for _, g in groups]
        parts = self.executor.map(chunk_tests, tasks, owners=[j for j, _ in groups])
        return [x for part in parts for x in part]
