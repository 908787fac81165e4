"""Issue 17: the exit-status promise everywhere, bounded resources, no result lost or mixed.

Each class of the issue has its test here: usage errors as one line, the status -> exit code map,
SIGTERM and a killed parent with real processes, the bounded YAML loader, strict numeric types,
hypothesis fuzzing of every loader (seeded, no deadline), the output lock and the resume
fingerprint. docs/RELIABILITY.md lists the cases and where each is tested.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from stereo_ro.cli import main
from stereo_ro.errors import STATUS_EXIT, ExitCode, exit_code_for_status

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_hardening import hidden, make_rig  # noqa: E402  (the rendered rigs of issue 9)


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def one_error_line(result, code=2):
    """Exit ``code``, exactly one stderr line ``stereo-ro: ...``, no traceback; returns the line."""
    assert result.exit_code == code, (result.exit_code, result.stderr, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("stereo-ro: "), lines[0]
    assert "Traceback" not in result.output + result.stderr
    return lines[0]


def _cli(*args, **kwargs):
    exe = Path(sys.executable).with_name("stereo-ro")
    cmd = [str(exe)] if exe.is_file() else [sys.executable, "-c", "from stereo_ro.cli import main; main()"]
    return subprocess.Popen(cmd + [str(a) for a in args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            **kwargs)


def _children(pid):
    """PIDs whose parent is ``pid`` (Linux /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_for_a_pair(proc, out):
    for _ in range(12000):  # until the first pair is done (polling, not a timing assert)
        if list((out / "pairs").glob("*/result.json")) or proc.poll() is not None:
            return
        time.sleep(0.01)


# ---------------------------------------------------------------------------
# Exit codes and one line


@pytest.mark.parametrize("args, pattern", [
    (["solve", "m.csv", "--intrinsics", "i.yml", "--baseline", "12furlongs"], "--baseline"),
    (["calibrate", "rig.yaml", "--jobs", "0"], "--jobs"),
    (["solve", "m.csv", "--intrinsics", "i.yml", "--seed", "1.5"], "--seed"),
    (["solve", "m.csv", "--intrinsics", "i.yml", "--seed", "-1"], "--seed"),
    (["pair", "a.png", "b.png", "--intrinsics", "i.yml", "--seed", "-1"], "--seed"),
    (["sequence", "frames", "--intrinsics", "i.yml", "--seed", "-1"], "--seed"),
    (["demo", "--seed", "-1"], "--seed"),
    (["demo", "--synthetic", "--seed", "-1"], "--seed"),
    (["demo", "--synthetic", "--sigma-px", "nan"], "--sigma-px"),
    (["solve", "m.csv", "--intrinsics", "i.yml", "--baseline", "1mm", "--baseline-mm", "3"], "not both"),
    (["solve"], "MATCHES"),
    (["no-such-command"], "no-such-command"),
])
def test_usage_errors_are_one_line_exit_2(args, pattern):
    line = one_error_line(run(*args), ExitCode.BAD_INPUT)
    assert line.startswith("stereo-ro: error: ") and pattern in line, line


def test_every_status_maps_to_one_exit_code():
    from stereo_ro.pipeline import USABLE_STATUSES

    for status, code in STATUS_EXIT.items():
        assert exit_code_for_status(status) == code
        assert (code == ExitCode.OK) == (status in USABLE_STATUSES), status
    assert exit_code_for_status("a status added later") == ExitCode.ESTIMATE_FAILED  # never 0 by accident
    assert [int(c) for c in ExitCode] == [0, 1, 2, 3, 4, 130, 143]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds the workers through /proc")
def test_sigterm_is_a_clean_shutdown_and_workers_die_with_their_parent(tmp_path):
    """SIGTERM to the parent: exit 143, one line, the pool ended, whole pairs kept, --resume completes.
    SIGKILL of the parent: its workers die with it (no orphan waits on the pool's pipe)."""
    d = make_rig(tmp_path / "rig", 6)
    out = tmp_path / "cal"
    proc = _cli("calibrate", d / "rig.yaml", "--out", out, "--jobs", 2, start_new_session=True)
    try:
        _wait_for_a_pair(proc, out)
        children = _children(proc.pid)
        assert proc.poll() is None and children, "the job ended before it could be signalled"
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == ExitCode.SIGTERM, (proc.returncode, stderr)
    assert stderr.decode().strip().splitlines() == [
        "stereo-ro: terminated (SIGTERM); finished pairs are kept (--resume completes the run)"]
    for _ in range(3000):  # the pool's workers and its resource tracker end with the run
        if not any(_alive(c) for c in children):
            break
        time.sleep(0.01)
    assert not any(_alive(c) for c in children)
    assert not (out / "result.json").exists() and not hidden(out), hidden(out)
    for folder in (out / "pairs").iterdir():
        assert sorted(p.name for p in folder.iterdir()) == ["extrinsics.yml", "matches.npz", "result.json"]

    out2 = tmp_path / "cal2"
    proc = _cli("calibrate", d / "rig.yaml", "--out", out2, "--jobs", 2, start_new_session=True)
    try:
        _wait_for_a_pair(proc, out2)
        children = _children(proc.pid)
        assert proc.poll() is None and children
        proc.kill()
        proc.communicate(timeout=60)
        for _ in range(3000):
            if not any(_alive(c) for c in children):
                break
            time.sleep(0.01)
        assert not any(_alive(c) for c in children), [c for c in children if _alive(c)]
    finally:
        for c in children:
            try:
                os.kill(c, signal.SIGKILL)
            except OSError:
                pass
    r = run("calibrate", d / "rig.yaml", "--out", out, "--resume", "-q")
    assert r.exit_code == 0, r.stderr
    assert json.loads((out / "result.json").read_text())["status"] == "ok"
