"""The executors: the local pool and Dask (a LocalCluster on 127.0.0.1) give the same results.

Only loopback addresses are used. The Dask tests start small clusters of one-threaded workers.
"""

import json
import os
import signal
import socket

import pytest
from click.testing import CliRunner

from stereo_ro.calibrate import calibrate_rig
from stereo_ro.cli import main
from stereo_ro.demo import sample_data_dir
from stereo_ro.errors import InputError, RunCutShort
from stereo_ro.executors import (
    SCHEDULER_ENV,
    DaskExecutor,
    DaskOptions,
    LocalExecutor,
    parse_scheduler,
    resolve_scheduler,
)

distributed = pytest.importorskip("distributed")  # in [test]; skipped only outside the project's venv

SAMPLE = sample_data_dir()
# Fields that say how and when a run went, not what it found.
RUN_FIELDS = {"timings", "time_s", "executor", "out_dir", "config", "folder", "left", "right", "resumed"}


def results(out):
    """result.json of the rig and of every pair, without the run's own fields."""
    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if k not in RUN_FIELDS}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v

    pairs = {p.name: strip(json.loads((p / "result.json").read_text())) for p in sorted((out / "pairs").iterdir())}
    return strip(json.loads((out / "result.json").read_text())), pairs


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "run"
    calibrate_rig(SAMPLE / "rig.yaml", out)
    return out


def test_scheduler_choice_command_line_over_config_over_environment():
    env = {SCHEDULER_ENV: "local:3"}
    assert resolve_scheduler("tcp://127.0.0.1:8786", "local:2", env) == ("tcp://127.0.0.1:8786", "--scheduler")
    assert resolve_scheduler(None, "local:2", env) == ("local:2", "run.scheduler")
    assert resolve_scheduler(None, None, env) == ("local:3", SCHEDULER_ENV)
    assert resolve_scheduler(None, None, {}) == (None, None)
    assert parse_scheduler("tls://127.0.0.1:8786") == ("tls", "tls://127.0.0.1:8786")
    assert parse_scheduler("local:4") == ("local", 4)
    for bad in ("local:0", "http://127.0.0.1:8786", "127.0.0.1", "local:x"):
        with pytest.raises(InputError, match="expected local:N|N >= 1"):
            parse_scheduler(bad)
    with pytest.raises(InputError, match=SCHEDULER_ENV):
        resolve_scheduler(None, None, {SCHEDULER_ENV: "nonsense"})


def test_config_run_scheduler_is_validated(tmp_path):
    from stereo_ro.config import load_rig_config

    text = (SAMPLE / "rig.yaml").read_text()
    good = tmp_path / "good.yaml"
    good.write_text(text.replace("version: 1", "version: 1\nrun:\n  scheduler: local:2", 1))
    assert load_rig_config(good).run == {"scheduler": "local:2"}
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("version: 1", "version: 1\nrun:\n  scheduler: tcp:/nowhere", 1))
    with pytest.raises(InputError, match=r"bad.yaml:\d+: run.scheduler: expected local:N"):
        load_rig_config(bad)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_scheduler_is_one_line_and_exit_2(tmp_path):
    import dask

    address = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        r = CliRunner().invoke(main, ["calibrate", str(SAMPLE / "rig.yaml"), "--out", str(tmp_path / "o"),
                                      "--scheduler", address])
    assert r.exit_code == 2, r.output + r.stderr
    assert r.stderr.count("\n") == 1 and "cannot reach the Dask scheduler" in r.stderr and address in r.stderr
    assert not (tmp_path / "o" / "result.json").exists()


class _KillOnceMidTask:
    """A worker plugin that SIGKILLs its own worker as a pair task starts executing, once per run.

    The kill comes from inside the worker at the task's transition to "executing", so the task
    is certainly running (a kill chosen from the client's view of the cluster can land after the
    task has finished, and a finished result that is lost is recomputed, not failed). "Once" is a
    marker file created with O_EXCL: the first worker to create it dies, no other. With
    ``task_index`` only the task of that pair index (the key's last field) triggers it.
    """

    name = "stereo_ro-test-kill-once"

    def __init__(self, marker, task_index=None):
        self.marker = str(marker)
        self.task_index = task_index

    def setup(self, worker):
        pass

    def teardown(self, worker):
        pass

    def transition(self, key, start, finish, **kwargs):
        if finish != "executing" or not str(key).startswith("stereo_ro-"):
            return
        if self.task_index is not None and not str(key).endswith(f"-{self.task_index}"):
            return
        try:
            os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return
        os.kill(os.getpid(), signal.SIGKILL)


def _kill_one_worker_mid_task(executor, marker, task_index=None):
    from distributed.diagnostics.plugin import WorkerPlugin

    plugin = type("KillOnceMidTask", (_KillOnceMidTask, WorkerPlugin), {})(marker, task_index)
    executor.client.register_plugin(plugin, name=_KillOnceMidTask.name)


@pytest.mark.parametrize("processes", [True, False], ids=["processes", "threads"])
def test_local_cluster_gives_the_local_pools_results(local_run, tmp_path, processes):
    """With processes, one is killed mid-task: its pair is retried elsewhere, the results are the same."""
    out = tmp_path / "dask"
    marker = tmp_path / "killed"
    with DaskExecutor("local:2", DaskOptions(processes=processes)) as ex:
        if processes:
            _kill_one_worker_mid_task(ex, marker)
        record = calibrate_rig(SAMPLE / "rig.yaml", out, executor=ex)
    assert marker.exists() == processes
    assert record["executor"]["kind"] == "dask" and record["executor"]["workers"] == 2
    assert set(record["executor"]["worker_versions"].values()) == {record["versions"]["stereo_ro"]}
    assert not [p for p in (out / "pairs").iterdir() if p.name.startswith(".")]
    assert results(out) == results(local_run)


def test_a_worker_killed_mid_run_leaves_whole_pairs_and_resume_completes(local_run, tmp_path):
    import dask

    out = tmp_path / "killed"
    marker = tmp_path / "killed-marker"
    # No retry: the pair whose worker is killed ends the run (RunCutShort, exit 4).
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        with DaskExecutor("local:2") as ex:
            # The last pair starts only after one of the first two (two one-thread workers) ended.
            _kill_one_worker_mid_task(ex, marker, task_index=2)
            with pytest.raises(RunCutShort, match="--resume"):
                calibrate_rig(SAMPLE / "rig.yaml", out, executor=ex)
    assert marker.exists()
    assert not (out / "result.json").exists()
    for folder in (out / "pairs").iterdir():  # whole pair folders, or none
        assert folder.name.startswith(".") or (folder / "result.json").is_file()
    calibrate_rig(SAMPLE / "rig.yaml", out, resume=True)
    assert not [p for p in (out / "pairs").iterdir() if p.name.startswith(".")]
    assert results(out) == results(local_run)


def test_local_executor_map_keeps_order_and_matches_inline():
    with LocalExecutor(2) as ex:
        assert ex.map(pow, [(2, k) for k in range(7)]) == [2 ** k for k in range(7)]
        assert ex.describe()["kind"] == "local"
    with LocalExecutor(1) as ex:
        assert ex.map(pow, [(3, 2)]) == [9]
    with pytest.raises(InputError, match="jobs"):
        LocalExecutor(0)


def test_workers_of_another_version_get_no_task(monkeypatch):
    import stereo_ro

    with DaskExecutor("local:1", DaskOptions(processes=False)) as ex:
        assert ex.refused == {}
    # A client of another version than its (threaded, same-process) workers would be: the
    # workers report the running version, so the client of "0.0.0" refuses them all.
    monkeypatch.setattr(stereo_ro, "__version__", "0.0.0")
    with pytest.raises(InputError, match=r"workers run stereo_ro .*this client runs stereo_ro 0.0.0"):
        DaskExecutor("local:1", DaskOptions(processes=True))


def test_a_pair_task_run_again_after_its_commit_returns_the_committed_result(tmp_path):
    """At-least-once executors (Dask retries the task of a worker that died after committing):
    a second run of the same pair task returns the committed record; another fingerprint does not."""
    from stereo_ro.batch import _solve_one, pair_fingerprint
    from stereo_ro.pairing import pair_images
    from stereo_ro.pipeline import load_calibration

    cam_l, cam_r, _ = load_calibration(SAMPLE / "intrinsics.yml")
    p = pair_images(SAMPLE / "left", SAMPLE / "right").pairs[0]
    fp = pair_fingerprint(p, (cam_l, cam_r), None, None, None, 0, "calibrate")
    folder = tmp_path / p.name
    args = (p.name, str(p.left), str(p.right), (cam_l, cam_r), str(folder), None, None, None, 0, False)
    name, first, error = _solve_one(*args, fp)
    assert error is None and first["status"] == "ok"
    again_name, again, again_error = _solve_one(*args, fp)
    assert again_error is None and again_name == name
    assert again["R"] == first["R"] and again["fingerprint"]["digest"] == fp["digest"]
    other = pair_fingerprint(p, (cam_l, cam_r), None, None, None, 1, "calibrate")  # another seed
    _, none, refused = _solve_one(*args[:-2], 1, False, other)
    assert none is None and "already holds results" in refused


def test_batch_size_makes_scheduler_tasks_few_and_bounded():
    from stereo_ro.executors import batch_size

    assert batch_size(None, 2) == 1 and batch_size(0, 2) == 1
    assert batch_size(3, 2) == 1  # the sample rig: one pair a task
    assert batch_size(100, 2) == 2 and batch_size(10_000, 2) == 157
    assert batch_size(10 ** 6, 100) == 256  # bounded: the work lost with a worker


def _task_key(k):
    return k, distributed.get_worker().get_current_task()


def test_dask_run_tasks_batches_every_task_once_in_few_scheduler_tasks():
    got = []
    with DaskExecutor("local:2", DaskOptions(processes=False)) as ex:
        ex.run_tasks(_task_key, ((k,) for k in range(100)), got.append, total=100)
    assert sorted(k for k, _ in got) == list(range(100))
    keys = {key for _, key in got}
    assert len(keys) == 50 and all(key.startswith("stereo_ro-") for key in keys)  # batches of 2 (batch_size)
    assert all(len([k for k, key in got if key == kk]) == 2 for kk in keys)


def _slow_marker(folder, k):
    import time

    (folder / f"{k}").touch()
    time.sleep(0.3)
    return k


def test_a_cancelled_batch_stops_between_its_tasks(tmp_path):
    import time

    from stereo_ro.executors import _dask_task, _run_batch

    with DaskExecutor("local:1", DaskOptions(processes=False)) as ex:
        f = ex.client.submit(_dask_task, _run_batch, (_slow_marker, [(tmp_path, k) for k in range(10)]), ex.version,
                             key="stereo_ro-cancel-0", pure=False)
        deadline = time.monotonic() + 30
        while not (tmp_path / "1").exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        ex.client.cancel([f])
        time.sleep(1.5)  # five more tasks' time, had the batch gone on
    started = len(list(tmp_path.iterdir()))
    assert 2 <= started <= 3  # the running task finishes; none starts after the cancel


def _pid(_):
    return os.getpid()


def test_local_executor_map_sends_a_position_to_the_same_process():
    with LocalExecutor(2) as ex:
        first = ex.map(_pid, [(k,) for k in range(4)])
        assert ex.map(_pid, [(k,) for k in range(4)]) == first
        assert first[0] == first[2] != first[1] == first[3] and os.getpid() not in first
