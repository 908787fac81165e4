"""Many image pairs, one at a time or in a process pool, each into its own result folder.

:func:`run_pairs` runs :func:`stereo_ro.pipeline.solve_pair` for every pair into
``<out>/pairs/<name>/``. Each pair's folder appears atomically (the pipeline writes into a
temporary folder and renames it), so an interrupted job leaves whole pair folders or none,
and ``resume=True`` skips the pairs whose ``result.json`` exists. Results do not depend on
``jobs``: every pair gets the same seed, and the outcomes come back in the order of the pairs.

An input error of one pair (a corrupt image, too few matches) is that pair's outcome, not
the end of the job: the caller decides what a run with failed pairs means.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import signal
import threading
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError, RunCutShort

__all__ = ["PAIRS_FOLDER", "PairOutcome", "run_pairs"]

PAIRS_FOLDER = "pairs"


@dataclass
class PairOutcome:
    """What became of one pair.

    Attributes
    ----------
    name : str
    out_dir : Path
        The pair's result folder.
    record : dict or None
        Its ``result.json`` (None when the pair failed with an input error).
    error : str or None
        The one-line input error.
    resumed : bool
        The result existed and was read, not computed.
    """

    name: str
    out_dir: Path
    record: dict | None = None
    error: str | None = None
    resumed: bool = False
    left: str = ""
    right: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def status(self):
        return "input_error" if self.record is None else self.record["status"]


def _solve_one(name, left, right, cameras, out_dir, features, robust, baseline_mm, seed, overwrite, fingerprint=None):
    """One pair in a worker: the record, or the error as one line of text (never raises an Exception).

    Any other exception than InputError is a bug of stereo_ro met by this pair; it becomes the
    pair's error (the job goes on, the pooled result leaves the pair out, the warning names it).
    """
    from .pipeline import solve_pair

    if fingerprint is not None:
        from .runstate import differences

        existing = _read_existing(out_dir)
        if existing is not None and not differences(existing.get("fingerprint"), fingerprint):
            # Tasks run at least once: an executor retries a pair whose worker died after it
            # had committed the pair's folder. That committed result is this pair's answer.
            return name, existing, None
    try:
        # The batch removed its pair folders' stale temporaries at once (run_pairs, the stream).
        record = solve_pair(left, right, cameras, out_dir=out_dir, features=features, robust=robust,
                            baseline_mm=baseline_mm, rng=seed, overwrite=overwrite, report=False, name=name,
                            fingerprint=fingerprint, clean_stale=False)
        return name, record, None
    except InputError as exc:
        return name, None, " ".join(str(exc).split())
    except MemoryError:
        return name, None, f"{left}: out of memory on this pair (--resume tries it again)"
    except Exception as exc:  # noqa: BLE001  (a bug met by one pair must not end a long job)
        text = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
        return name, None, f"{left}: internal error of stereo_ro on this pair ({text}); please report it"


def _read_existing(out_dir):
    path = Path(out_dir) / "result.json"
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # unreadable: computed again
    if not isinstance(record, dict) or record.get("format") != "stereo_ro.result" or "status" not in record:
        return None
    record["out_dir"] = str(out_dir)
    return record


def die_with_parent(parent_pid):
    """Ask Linux to SIGKILL this process when its parent dies (``PR_SET_PDEATHSIG``).

    A worker whose parent was killed (SIGKILL, the OOM killer) would otherwise wait forever
    on the pool's pipe, holding its memory and the resource tracker's pipe. Elsewhere (no
    prctl) this does nothing. If the parent is already gone, exit now.
    """
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover  (not Linux)
        return
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)  # the parent died before the request was made


def pair_fingerprint(p, cameras, features, robust, baseline_mm, seed, command):
    """The fingerprint (:func:`stereo_ro.runstate.fingerprint`) of one pair's result.

    An image that cannot be read has no digest (None): the pair fails on its own, as before.
    """
    from .runstate import file_digest, fingerprint

    inputs = {}
    for side, path in (("left", p.left), ("right", p.right)):
        try:
            inputs[side] = file_digest(path)
        except InputError:
            inputs[side] = None
    return fingerprint(command, inputs, cameras, {"features": dict(features or {}), "robust": dict(robust or {}),
                                                  "baseline_mm": baseline_mm, "seed": seed})


def foreign_pairs(root, names):
    """Pair folders under ``root`` that are not among ``names`` (another run's, another command's)."""
    try:
        return sorted(d.name for d in Path(root).iterdir()
                      if d.is_dir() and not d.name.startswith(".") and d.name not in names)
    except OSError:
        return []


def check_resumable(root, mismatched, foreign=()):
    """InputError naming the finished pairs whose fingerprint differs from this run's, or foreign ones."""
    if foreign:
        shown = ", ".join(foreign[:4]) + (f" and {len(foreign) - 4} more" if len(foreign) > 4 else "")
        raise InputError(f"{root}: --resume refused: {len(foreign)} pair folder(s) are not pairs of this run "
                         f"({shown}: another run's or another command's); --resume --overwrite or --overwrite "
                         "removes them")
    if not mismatched:
        return
    shown = "; ".join(f"{name}: {', '.join(diff[:4])}" for name, diff in mismatched[:3])
    more = f" and {len(mismatched) - 3} more" if len(mismatched) > 3 else ""
    raise InputError(f"{root}: --resume refused: {len(mismatched)} finished pair(s) were made from other inputs, "
                     f"options or by another command ({shown}{more}); --resume --overwrite redoes those pairs, "
                     "--overwrite starts over")


def _init_worker(filters=None, parent_pid=None):
    die_with_parent(parent_pid)
    # SIGTERM keeps its default in the workers: the pool breaks, and the parent, which got
    # the same SIGTERM (a process group, a service stop), reports it as such.
    # Ctrl-C is the parent's: it stops handing out pairs and waits for the running ones (each
    # finishes whole). A worker interrupted as well would print a traceback, break the pool
    # and leave its pair half done. (The parent also spawns the workers with SIGINT ignored,
    # which covers their start-up before this runs.)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if filters is not None:  # the parent's warning filters (the CLI ignores RuntimeWarnings without -v)
        warnings.filters[:] = filters
        getattr(warnings, "_filters_mutated", lambda: None)()
    # One thread per worker: the pool is the parallelism (and results stay bit-identical).
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover
        pass


def run_pairs(pairs, cameras, out_dir, *, features=None, robust=None, baseline_mm=None, seed=0, jobs=1,
              resume=False, overwrite=False, progress=None, command="pairs", executor=None):
    """Solve every pair into ``out_dir/pairs/<name>/``.

    Parameters
    ----------
    pairs : sequence of stereo_ro.pairing.ImagePair
    cameras : (Camera, Camera)
    out_dir : Path
        The job's folder (created if needed).
    features, robust : dict, optional
        Options of :func:`stereo_ro.pipeline.solve_pair`.
    baseline_mm : float, optional
    seed : int
        The seed of every pair.
    jobs : int
        Worker processes; 1 runs in this process.
    resume : bool
        Keep pairs whose ``result.json`` exists and whose fingerprint (inputs' content,
        cameras, options, command, version: :func:`pair_fingerprint`) is this run's; a
        finished pair with another fingerprint is an InputError naming it (with
        ``overwrite`` too: that pair is solved again).
    overwrite : bool
        Replace pairs whose results exist (without it and without ``resume``, an existing
        pair result is an input error of that pair).
    command : str
        Recorded in the fingerprints (a folder of another command is not resumed).
    progress : callable, optional
        ``progress(outcome, done, total)`` after each pair, in completion order (resumed
        pairs first).
    executor : stereo_ro.executors.Executor, optional
        Where the pairs run (default: the local pool of ``jobs`` processes).

    Returns
    -------
    list of PairOutcome
        In the order of ``pairs``.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise InputError(f"jobs: expected a positive integer, got {jobs!r}")
    root = Path(out_dir) / PAIRS_FOLDER
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        from .pipeline import write_error

        raise write_error(root, exc) from None
    outcomes = {}
    todo, mismatched = [], []
    prints = {p.name: pair_fingerprint(p, cameras, features, robust, baseline_mm, seed, command) for p in pairs}
    for p in pairs:
        folder = root / p.name
        existing = _read_existing(folder) if resume else None
        if existing is not None:
            from .runstate import differences

            diff = differences(existing.get("fingerprint"), prints[p.name])
            if diff and not overwrite:
                mismatched.append((p.name, diff))
                continue
            if diff:
                existing = None  # --resume --overwrite: this pair is solved again
        if existing is not None:
            outcomes[p.name] = PairOutcome(p.name, folder, existing, resumed=True, left=str(p.left),
                                           right=str(p.right))
            if progress is not None:
                progress(outcomes[p.name], len(outcomes), len(pairs))
        else:
            todo.append(p)
    foreign = foreign_pairs(root, set(prints)) if resume and not overwrite else ()
    check_resumable(root, mismatched, foreign)
    args = {p.name: (p.name, str(p.left), str(p.right), tuple(cameras), str(root / p.name), features, robust,
                     baseline_mm, seed, overwrite or resume, prints[p.name]) for p in todo}
    by_name = {p.name: p for p in todo}

    def finish(name, record, error):
        p = by_name[name]
        outcomes[name] = PairOutcome(name, root / name, record, error, left=str(p.left), right=str(p.right))
        if progress is not None:
            progress(outcomes[name], len(outcomes), len(pairs))

    from .pipeline import remove_temporaries_within

    remove_temporaries_within(root)  # of a killed run: --resume starts its pairs afresh
    try:
        if executor is None:
            from .executors import LocalExecutor

            executor = LocalExecutor(jobs)
        executor.run_tasks(_solve_one, [args[p.name] for p in todo], lambda result: finish(*result))
    except BaseException as exc:
        # Interrupted: the finished pairs stay (whole), the others leave nothing behind.
        remove_temporaries_within(root)  # a finished pair's folder is committed: only the others' remain
        if isinstance(exc, BrokenProcessPool):
            raise RunCutShort(f"{root}: a worker process ended abruptly (killed, e.g. out of memory) with "
                              f"{len(pairs) - len(outcomes)} of {len(pairs)} pairs unfinished; the finished "
                              "pairs are kept (--resume completes the run)") from None
        raise
    return [outcomes[p.name] for p in pairs]


def _solve_all(tasks, fn, jobs, finish):
    """``finish(*fn(*args))`` for every ``args`` of ``tasks``, in ``jobs`` processes (or this one)."""
    if jobs == 1 or len(tasks) <= 1:
        for a in tasks:
            finish(*fn(*a))
    else:
        # spawn, not fork: OpenCV's and BLAS's threads do not survive a fork safely.
        context = multiprocessing.get_context("spawn")
        with _single_threaded_environment():
            _run_pool(tasks, fn, jobs, context, finish)


@contextlib.contextmanager
def _single_threaded_environment():
    """One BLAS/OpenMP thread in the processes spawned meanwhile (set before NumPy loads in them)."""
    env = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    for k in env:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k, v in env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _stop_pool(pool):
    """Cancel the pairs not started and wait for the running ones; a second Ctrl-C (or SIGTERM) kills them."""
    try:
        pool.shutdown(wait=True, cancel_futures=True)
    except KeyboardInterrupt:
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.kill()
        pool.shutdown(wait=True, cancel_futures=True)
        raise


def _run_pool(tasks, fn, jobs, context, finish):
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=context, initializer=_init_worker,
                               initargs=(list(warnings.filters), os.getpid()))
    futures = []
    try:
        # The workers start with SIGINT ignored (inherited through spawn's exec); submit()
        # starts them, so only that moment is shielded from Ctrl-C.
        main_thread = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main_thread else None
        try:
            futures = [pool.submit(fn, *a) for a in tasks]
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
        for f in as_completed(futures):
            finish(*f.result())
    except BrokenProcessPool:
        # A worker died (SIGKILL, the OOM killer): the pool has failed every pending pair itself.
        pool.shutdown(wait=True)
        raise
    except BaseException:
        for f in futures:
            f.cancel()
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)
