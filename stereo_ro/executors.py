"""Where the work of a job runs: the local process pool (the default) or a Dask cluster.

One interface, two executors:

- :class:`LocalExecutor` (``jobs`` processes on this machine; ``jobs=1`` runs in this process)
  is today's ``--jobs``: :func:`stereo_ro.batch.run_pairs` hands it the pairs as before;
- :class:`DaskExecutor` runs the same tasks on a Dask distributed cluster
  (``pip install "stereo_ro[dask]"``): ``tcp://host:8786`` or ``tls://host:8786`` (with the
  user's Dask security configuration, ``distributed.comm.tls.*``), or ``local:N`` for a
  ``LocalCluster`` of ``N`` single-threaded worker processes on 127.0.0.1.

Both offer :meth:`Executor.run_tasks` (many independent tasks, each result handed to a
callback as it finishes: the per-pair work) and :meth:`Executor.map` (a list of tasks whose
results come back in order: the pooled solve's reductions, :mod:`stereo_ro.reduction`).
The per-pair function and its arguments are the same whichever executor runs them, and
every pair has its own seed, so on one machine the results are bit-identical between them.

Workers read the inputs by path (a shared file system) and write each pair's folder
themselves; the parent only commits. A Dask worker lost mid-task is retried by the
scheduler (``distributed.scheduler.allowed-failures`` times); a task lost beyond that ends
the run with :class:`~stereo_ro.errors.RunCutShort` (exit 4; ``--resume`` completes it).
Every worker's stereo_ro version is recorded; workers of another version than the client's
get no task (none of the right version is an input error).

The scheduler is chosen by :func:`resolve_scheduler`: the command line's ``--scheduler``
over the rig configuration's ``run.scheduler`` over the ``STEREO_RO_SCHEDULER`` environment
variable; none of them means the local pool.
"""

from __future__ import annotations

import os
import re
import threading
import warnings
from dataclasses import dataclass

from .errors import InputError, RunCutShort

__all__ = ["SCHEDULER_ENV", "Executor", "LocalExecutor", "DaskExecutor", "make_executor", "resolve_scheduler",
           "parse_scheduler", "batch_size"]

SCHEDULER_ENV = "STEREO_RO_SCHEDULER"
_LOCAL = re.compile(r"local:(\d+)")
_REMOTE = re.compile(r"(tcp|tls)://[^\s/]+(:\d+)?/?")


def parse_scheduler(text, where="--scheduler"):
    """``("local", N)`` or ``("tcp" | "tls", address)`` of a scheduler string; InputError otherwise.

    Parameters
    ----------
    text : str
        ``local:N`` (N >= 1), ``tcp://host:port`` or ``tls://host:port``.
    where : str
        Named in the error line (the option, the configuration key or the variable).
    """
    s = str(text).strip()
    m = _LOCAL.fullmatch(s)
    if m:
        n = int(m.group(1))
        if n < 1:
            raise InputError(f"{where}: local:N needs N >= 1, got {text!r}")
        return "local", n
    m = _REMOTE.fullmatch(s)
    if m:
        return m.group(1), s.rstrip("/")
    raise InputError(f"{where}: expected local:N, tcp://host:port or tls://host:port, got {text!r}")


def resolve_scheduler(cli=None, config=None, environ=None):
    """The scheduler to use and where it came from: the command line over the config over the environment.

    Parameters
    ----------
    cli : str, optional
        ``--scheduler``.
    config : str, optional
        The rig configuration's ``run.scheduler``.
    environ : mapping, optional
        Default ``os.environ`` (``STEREO_RO_SCHEDULER``).

    Returns
    -------
    (str or None, str or None)
        The scheduler string (None: the local pool) and its source (``"--scheduler"``,
        ``"run.scheduler"``, ``"STEREO_RO_SCHEDULER"``), checked by :func:`parse_scheduler`.
    """
    env = os.environ if environ is None else environ
    for value, source in ((cli, "--scheduler"), (config, "run.scheduler"), (env.get(SCHEDULER_ENV), SCHEDULER_ENV)):
        if value is not None and str(value).strip():
            parse_scheduler(value, source)
            return str(value).strip(), source
    return None, None


class Executor:
    """The interface: independent tasks, results as they finish or in order.

    Subclasses implement :meth:`run_tasks`, :meth:`map`, :meth:`describe` and :meth:`close`;
    an executor is a context manager (closed on exit).
    """

    kind = "abstract"

    def run_tasks(self, fn, tasks, finish, total=None):
        """Run ``fn(*args)`` for every ``args`` of ``tasks``; ``finish(result)`` in completion order.

        ``fn`` must be a module-level function (it is pickled) that never raises for a
        problem of its own input (it returns it). An interrupt stops handing out tasks.
        ``total`` is the number of tasks when ``tasks`` is an iterable without a length
        (it sizes the batches of :class:`DaskExecutor`).
        """
        raise NotImplementedError

    def stream_tasks(self, fn, tasks, finish, window=512, total=None):
        """:meth:`run_tasks` on an iterable read as tasks finish, at most ``window`` out at once.

        For jobs whose task list must not be held at once (:mod:`stereo_ro.stream`).
        """
        raise NotImplementedError

    def map(self, fn, tasks, *, affinity=True, owners=None):
        """``[fn(*args) for args in tasks]``, run by the workers, in the order of ``tasks``.

        With ``affinity``, task ``i`` goes to worker ``owners[i] % workers`` (default ``i``) on
        every call while that worker lives (its caches stay useful: the pooled solve's
        iterations); on Dask a preference, not a restriction (a lost or busy worker's share
        goes elsewhere).
        """
        raise NotImplementedError

    def describe(self):
        """A JSON-safe dict for the record: ``kind``, ``workers``, versions."""
        raise NotImplementedError

    @property
    def workers(self):
        """How many tasks run at once."""
        raise NotImplementedError

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _init_process(parent_pid=None):
    """Start of a reduction worker process: the same settings as the pair pool's workers
    (it dies with its parent, ignores Ctrl-C, uses one BLAS thread)."""
    from .batch import _init_worker

    _init_worker(None, parent_pid)


class LocalExecutor(Executor):
    """``jobs`` processes of this machine (spawned), or this process for ``jobs=1``.

    :meth:`run_tasks` is :func:`stereo_ro.batch.run_pairs`'s pool (a pool per call, Ctrl-C
    finishes the running pairs whole); :meth:`map` keeps one pool for the executor's life,
    so the workers' caches serve the pooled solve's iterations.
    """

    kind = "local"

    def __init__(self, jobs=1):
        if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
            raise InputError(f"jobs: expected a positive integer, got {jobs!r}")
        self.jobs = jobs
        self._pool = None
        self._pinned = None

    @property
    def workers(self):
        return self.jobs

    def run_tasks(self, fn, tasks, finish, total=None):
        from .batch import _solve_all

        _solve_all(list(tasks), fn, self.jobs, lambda *result: finish(result))

    def stream_tasks(self, fn, tasks, finish, window=512, total=None):
        import itertools
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        if self.jobs == 1:
            for a in tasks:
                finish(fn(*a))
            return
        pool = self._get_pool()
        source = iter(tasks)
        out = {pool.submit(fn, *a) for a in itertools.islice(source, window)}
        try:
            while out:
                ready, out = wait(out, return_when=FIRST_COMPLETED)
                for f in ready:
                    finish(f.result())
                out |= {pool.submit(fn, *a) for a in itertools.islice(source, len(ready))}
        except BrokenProcessPool:
            self.close()
            raise RunCutShort("a worker process ended abruptly (killed, e.g. out of memory); the finished pairs "
                              "are kept (--resume completes the run)") from None
        except BaseException:
            for f in out:
                f.cancel()
            raise

    def _get_pool(self):
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            from .batch import _single_threaded_environment

            with _single_threaded_environment():
                self._pool = ProcessPoolExecutor(max_workers=self.jobs,
                                                 mp_context=multiprocessing.get_context("spawn"),
                                                 initializer=_init_process, initargs=(os.getpid(),))
                # Start the workers now, while the environment says one thread each.
                list(self._pool.map(_noop, range(self.jobs)))
        return self._pool

    def _get_pinned(self):
        """``jobs`` pools of one process each: a task's position picks its process (:meth:`map`'s affinity)."""
        if self._pinned is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            from .batch import _single_threaded_environment

            with _single_threaded_environment():
                self._pinned = [ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                                    initializer=_init_process, initargs=(os.getpid(),))
                                for _ in range(self.jobs)]
                for f in [p.submit(_noop, 0) for p in self._pinned]:
                    f.result()
        return self._pinned

    def map(self, fn, tasks, *, affinity=True, owners=None):
        tasks = list(tasks)
        if self.jobs == 1 or len(tasks) <= 1:
            return [fn(*a) for a in tasks]
        from concurrent.futures.process import BrokenProcessPool

        owners = range(len(tasks)) if owners is None else owners
        try:
            if affinity:
                pools = self._get_pinned()
                futures = [pools[j % len(pools)].submit(fn, *a) for j, a in zip(owners, tasks)]
            else:
                pool = self._get_pool()
                futures = [pool.submit(fn, *a) for a in tasks]
            return [f.result() for f in futures]
        except BrokenProcessPool:
            self.close()
            raise RunCutShort("a worker process of the pooled solve ended abruptly (killed, e.g. out of "
                              "memory); the pairs are kept (--resume completes the run)") from None

    def describe(self):
        from . import __version__

        return {"kind": "local", "workers": self.jobs, "client_version": __version__}

    def close(self):
        pools = ([self._pool] if self._pool is not None else []) + (self._pinned or [])
        self._pool = self._pinned = None
        for pool in pools:
            pool.shutdown(wait=True, cancel_futures=True)


def _noop(x):
    return x


def _worker_version():
    from . import __version__

    return __version__


def _dask_task(fn, args, expected_version):
    """A task on a Dask worker: refuse to run another stereo_ro's code; one OpenCV thread."""
    from . import __version__

    if __version__ != expected_version:  # a worker (re)started with another install
        raise RuntimeError(f"stereo_ro {__version__} on this worker, the client runs {expected_version}")
    _one_opencv_thread()
    return fn(*args)


_cv_lock = threading.Lock()
_cv_done = False


def _one_opencv_thread():
    global _cv_done  # once per worker process (a process-wide OpenCV setting)
    if _cv_done:
        return
    with _cv_lock:
        if not _cv_done:
            try:
                import cv2

                cv2.setNumThreads(1)
            except ImportError:  # pragma: no cover
                pass
            _cv_done = True


def batch_size(total, workers, per_worker=32, most=256):
    """Tasks of :meth:`DaskExecutor.run_tasks` run as one Dask task: ``ceil(total / (per_worker * workers))``.

    The scheduler costs about a millisecond a task on an idle node and 10-20 ms on a loaded one,
    as much as a light pair's work: batching makes that cost a batch's, not a pair's. About
    ``per_worker`` batches a worker keep the load balanced (the last wave is at most that
    fraction of a worker's share) and the progress regular; ``most`` bounds the work lost with
    a worker (its batch runs again, its committed pairs are read back, not solved again) and
    the tasks' arguments held by the client. An unknown ``total`` gives batches of one.

    Parameters
    ----------
    total : int or None
        Tasks of the job.
    workers : int
    per_worker, most : int

    Returns
    -------
    int
        At least 1.
    """
    if not total:
        return 1
    return max(1, min(most, -(-int(total) // (per_worker * max(1, int(workers))))))


def _current_task_cancelled():
    """True when the Dask task running in this thread has been cancelled by its client (an interrupt)."""
    try:
        import distributed

        worker = distributed.get_worker()
        key = worker.get_current_task()
        if key is None:  # not in a task's thread
            return False
        ts = worker.state.tasks.get(key)
        return ts is None or ts.state in ("cancelled", "released", "forgotten")
    except Exception:  # noqa: BLE001  (not on a worker, or another distributed: run on)
        return False


def _run_batch(fn, batch):
    """``[fn(*args) for args in batch]`` on a worker; stops early once its client cancelled it.

    Each task of a batch is whole on its own (a pair commits its folder): stopping between
    two of them after an interrupt leaves nothing partial, and the client has gone.
    """
    results = []
    for args in batch:
        if results and _current_task_cancelled():
            break
        results.append(fn(*args))
    return results


@dataclass(frozen=True)
class DaskOptions:
    """How the Dask executor connects.

    Attributes
    ----------
    timeout_s : float, optional
        Seconds to reach the scheduler before the run is refused (exit 2); default Dask's
        ``distributed.comm.timeouts.connect``.
    processes : bool
        ``local:N``: worker processes (True) or threads of this process.
    log_level : int
        Of the ``distributed`` loggers in this process (default WARNING: Dask's start-up
        and shutdown messages are not the run's; ``-v`` keeps them).
    window : int
        Tasks submitted and not yet finished, at most (in batches, :func:`batch_size`; at
        least two batches a worker): enough to keep many workers busy, few enough that the
        client's (and the scheduler's) memory is bounded.
    batch : int, optional
        Tasks of :meth:`DaskExecutor.run_tasks` a Dask task; default :func:`batch_size`'s rule.
    """

    timeout_s: float | None = None
    processes: bool = True
    log_level: int = 30
    window: int = 2000
    batch: int | None = None


class DaskExecutor(Executor):
    """A Dask distributed cluster: an address (tcp://, tls://) or ``local:N``.

    Parameters
    ----------
    scheduler : str
        ``tcp://host:port`` (unauthenticated, unencrypted: a trusted network only),
        ``tls://host:port`` (the security of the user's Dask configuration) or ``local:N``.
    options : DaskOptions, optional
    """

    kind = "dask"

    def __init__(self, scheduler, options=None):
        self.options = options or DaskOptions()
        kind, value = parse_scheduler(scheduler)
        try:
            import distributed
        except ImportError:
            raise InputError(f"--scheduler {scheduler}: the Dask executor needs distributed "
                             '(pip install "stereo_ro[dask]")') from None
        from . import __version__

        self.scheduler = str(scheduler)
        self.version = __version__
        self.resource = f"stereo_ro-{__version__}"  # each worker's, from ._dask_plugin
        self._cluster = self.client = None
        import logging

        if logging.getLogger().getEffectiveLevel() > logging.INFO:
            logging.getLogger("distributed").setLevel(self.options.log_level)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Dask's start-up chatter (ports, dashboards)
            if kind == "local":
                # Loopback only, no dashboard; the scheduler's HTTP routes (health, metrics) on
                # a free port rather than 8787, which another cluster may hold.
                self._cluster = distributed.LocalCluster(
                    n_workers=value, threads_per_worker=1, processes=self.options.processes, host="127.0.0.1",
                    protocol="tcp", dashboard_address=None, silence_logs=self.options.log_level,
                    scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
                self.client = distributed.Client(self._cluster)
            else:
                try:
                    timeout = self.options.timeout_s
                    self.client = distributed.Client(value, **({} if timeout is None else {"timeout": timeout}))
                except (OSError, TimeoutError) as exc:
                    text = " ".join(str(exc).split())[:200]
                    raise InputError(f"--scheduler {value}: cannot reach the Dask scheduler ({text})") from None
        try:
            from ._dask_plugin import VersionPlugin

            self.client.register_plugin(VersionPlugin(), name=VersionPlugin.name)
            self._check_workers()
        except BaseException:
            self.close()
            raise

    def _check_workers(self):
        found = self.client.run(_worker_version, on_error="return")  # an exception: no stereo_ro there
        self.worker_versions = {w: (v if isinstance(v, str) else "unavailable") for w, v in sorted(found.items())}
        self.refused = {w: v for w, v in self.worker_versions.items() if v != self.version}
        self.good = [w for w, v in self.worker_versions.items() if v == self.version]
        if not self.good:
            what = (f"its workers run stereo_ro {', '.join(sorted(set(self.refused.values())))}" if self.refused
                    else "it has no workers")
            raise InputError(f"--scheduler {self.scheduler}: {what}; this client runs stereo_ro {self.version}")
        if self.refused:
            warnings.warn(f"--scheduler {self.scheduler}: {len(self.refused)} worker(s) of another stereo_ro "
                          f"version get no task: {', '.join(sorted(self.refused))}", stacklevel=2)

    @property
    def workers(self):
        return len(self.good)

    def _submit(self, fn, args, key, workers=None):
        return self.client.submit(_dask_task, fn, args, self.version, key=key, pure=False,
                                  resources={self.resource: 1}, workers=workers,
                                  allow_other_workers=workers is not None)

    def _lost(self, done, total):
        return RunCutShort(f"--scheduler {self.scheduler}: a task was lost with its worker more often than the "
                           f"scheduler retries it (distributed.scheduler.allowed-failures), with {done} tasks "
                           f"finished; the finished pairs are kept (--resume completes the run)")

    def run_tasks(self, fn, tasks, finish, total=None):
        """As :meth:`Executor.run_tasks`, in batches of :func:`batch_size` tasks a Dask task.

        ``tasks`` may be any iterable (a generator: it is read as batches finish), so the
        client's memory does not grow with the job; at most :attr:`DaskOptions.window` tasks
        (and at least two batches a worker) are out at once. ``finish`` is called for each
        task of a batch as the batch returns. A batch lost with its worker is run again
        whole: ``fn`` must give a task run twice its first answer (the pairs' committed-result
        check, :func:`stereo_ro.batch._solve_one`).
        """
        import itertools
        import uuid

        import distributed

        if total is None and hasattr(tasks, "__len__"):
            total = len(tasks)
        size = self.options.batch or batch_size(total, self.workers)
        token = uuid.uuid4().hex[:8]
        source = iter(tasks)
        out_at_once = max(2 * self.workers, -(-max(1, self.options.window) // size))
        pending = distributed.as_completed()
        futures = set()
        index = itertools.count()

        def submit(count):
            for _ in range(count):
                batch = list(itertools.islice(source, size))
                if not batch:
                    return
                f = self._submit(_run_batch, (fn, batch), f"stereo_ro-{token}-{next(index)}")
                futures.add(f)
                pending.add(f)

        done = 0
        try:
            submit(out_at_once)
            for f in pending:
                try:
                    results = f.result()
                except distributed.KilledWorker:
                    raise self._lost(done, done + len(futures) * size) from None
                futures.discard(f)
                f.release()  # the results live in the caller's records, not on the cluster
                submit(1)  # before the callbacks: the workers are not kept waiting on them
                for result in results:
                    done += 1
                    finish(result)
        except BaseException:
            self.client.cancel(list(futures))
            raise

    def stream_tasks(self, fn, tasks, finish, window=512, total=None):
        self.run_tasks(fn, tasks, finish, total)  # already lazy and windowed (DaskOptions.window)

    def map(self, fn, tasks, *, affinity=True, owners=None):
        import uuid

        import distributed

        tasks = list(tasks)
        owners = range(len(tasks)) if owners is None else owners
        token = uuid.uuid4().hex[:8]
        workers = self.good
        futures = []
        for i, (j, a) in enumerate(zip(owners, tasks)):
            # A preference, not a restriction: a lost worker's share goes elsewhere (and a busy
            # one's may be stolen by an idle worker).
            pin = [workers[j % len(workers)]] if affinity and workers else None
            futures.append(self._submit(fn, a, f"stereo_ro-map-{token}-{i}", workers=pin))
        try:
            return self.client.gather(futures)
        except distributed.KilledWorker:
            raise self._lost(0, len(tasks)) from None
        finally:
            self.client.cancel(futures)

    def describe(self):
        return {"kind": "dask", "scheduler": self.scheduler, "client_version": self.version,
                "workers": len(self.good), "worker_versions": self.worker_versions,
                "refused_workers": self.refused}

    def close(self):
        client, cluster = self.client, self._cluster
        self.client = self._cluster = None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()


def make_executor(scheduler=None, jobs=1, options=None):
    """The executor of a run: :class:`DaskExecutor` for a scheduler, else :class:`LocalExecutor`."""
    if scheduler is None:
        return LocalExecutor(jobs)
    return DaskExecutor(scheduler, options)
