"""Issue 9, at the command line: real-world mess gives one line and exit 2 or 3, and nothing half-written.

Every failure is checked as a user sees it (click's CliRunner; a real process for Ctrl-C and
for the output of C libraries): exit code 2 (bad input) or 3 (the estimate failed), one line
``stereo-ro: error: <file>: <problem>`` on stderr, no traceback without ``-v``, and no
partial output (no results, no temporary ``.<name>.tmp-*`` folders or files left behind).

The image pairs are small rendered rigs (320x240, :func:`make_rig`), so the whole file runs in
about a minute on two busy cores; the load test (40 pairs, --jobs 2) is the last one.
"""

import errno
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from stereo_ro.camera import Camera
from stereo_ro.cli import main
from stereo_ro.features import Matches, save_matches
from stereo_ro.io import write_extrinsics, write_intrinsics
from stereo_ro.render import box_room, look_at, render_views, rig_poses
from stereo_ro.scene import make_scene

ROOT = Path(__file__).resolve().parents[1]

# ---------------------------------------------------------------------------
# Helpers


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def hidden(folder):
    """Every hidden (temporary) file or folder under ``folder`` and beside it."""
    folder = Path(folder)
    found = [p for p in folder.parent.iterdir() if p.name.startswith(".")] if folder.parent.is_dir() else []
    if folder.is_dir():
        found += [p for p in folder.rglob(".*")]
    return found


def assert_error(result, name, code=2, pattern=None):
    """Exit ``code``, one line on stderr naming ``name`` (and matching ``pattern``), no traceback."""
    assert result.exit_code == code, (result.exit_code, result.output, result.stderr, result.exception)
    assert isinstance(result.exception, SystemExit), result.exception
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    prefix = "stereo-ro: error: " if code == 2 else "stereo-ro: "
    assert lines[0].startswith(prefix), lines[0]
    assert str(name) in lines[0], lines[0]
    if pattern is not None:
        assert pattern in lines[0], lines[0]
    assert "Traceback" not in result.output + result.stderr
    return lines[0]


def assert_nothing_written(out):
    out = Path(out)
    assert not out.exists() or not any(out.iterdir()), sorted(out.iterdir())
    assert not hidden(out), hidden(out)


RIG_YAML = ("version: 1\nrig: {calibration: intrinsics.yml}\nimages: {left: left, right: right}\n"
            "features: {max_features: 1500}\n")
CAMERA = Camera(np.array([[260.0, 0, 159.5], [0, 260.0, 119.5], [0, 0, 1]]), [-0.05, 0.01, 0, 0, 0], (320, 240))
RIG_R = cv2.Rodrigues(np.array([0.0, -0.05, 0.01]))[0]
RIG_T = np.array([-0.4, 0.0, 0.05])


def make_rig(folder, n, seed=3, cameras=(CAMERA, CAMERA)):
    """``n`` rendered 320x240 pairs of one rig at random placements: left/, right/, intrinsics.yml, rig.yaml."""
    d = Path(folder)
    (d / "left").mkdir(parents=True, exist_ok=True)
    (d / "right").mkdir(exist_ok=True)
    rng = np.random.default_rng(seed)
    poses = [look_at(rng.uniform(-0.8, 0.8, 3) * [1, 0.3, 0.5], (rng.uniform(-0.6, 0.6), rng.uniform(-0.2, 0.3), 5.0))
             for _ in range(n)]
    scene = render_views(box_room(seed), list(cameras) * n, rig_poses(poses, RIG_R, RIG_T), seed=seed)
    for k in range(n):
        assert cv2.imwrite(str(d / "left" / f"p{k:02d}.png"), scene.views[2 * k].image)
        assert cv2.imwrite(str(d / "right" / f"p{k:02d}.png"), scene.views[2 * k + 1].image)
    write_intrinsics(d / "intrinsics.yml", *cameras)
    (d / "rig.yaml").write_text(RIG_YAML)
    return d


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """Two rendered pairs (read-only: copy before changing)."""
    return make_rig(tmp_path_factory.mktemp("rig"), 2)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """A general synthetic scene: matches.csv and intrinsics.yml (1280x960 cameras)."""
    d = tmp_path_factory.mktemp("synthetic")
    s = make_scene("general", n=120, sigma_px=1.0, rng=7)
    cl = Camera(s.K_left, np.zeros(5), s.size_left)
    cr = Camera(s.K_right, np.zeros(5), s.size_right)
    write_intrinsics(d / "intrinsics.yml", cl, cr)
    save_matches(d / "matches.csv", Matches(s.pixels_left, s.pixels_right, np.zeros(len(s.pixels_left))))
    return d, s, (cl, cr)


def solve(d, tmp_path, matches=None, intrinsics=None, *extra):
    out = tmp_path / "run"
    r = run("solve", matches or d / "matches.csv", "--intrinsics", intrinsics or d / "intrinsics.yml",
            "--out", out, *extra)
    return r, out


def pair(rig, left, right, out, intrinsics=None):
    return run("pair", left, right, "--intrinsics", intrinsics or rig / "intrinsics.yml", "--out", out,
               "--max-features", 1500)


# ---------------------------------------------------------------------------
# Outputs: a full disk, an unwritable folder


def _enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("where", ["fsync", "savez", "open_result", "rename", "replace"])
def test_full_disk_while_writing_a_run(synthetic, tmp_path, monkeypatch, where):
    """A full disk at each step of writing: exit 4 (cut short), one line, no results and no temporary left."""
    d = synthetic[0]
    import stereo_ro.pipeline as pipeline

    if where == "fsync":  # every writer (result.json, matches.npz, extrinsics.yml) syncs its file
        monkeypatch.setattr(os, "fsync", _enospc)
    elif where == "savez":
        monkeypatch.setattr(pipeline.np, "savez", _enospc)
    elif where == "open_result":
        real = open

        def fake_open(path, mode="r", *args, **kwargs):
            if str(path).endswith("result.json") and "w" in mode:
                _enospc()
            return real(path, mode, *args, **kwargs)

        monkeypatch.setattr("builtins.open", fake_open)
    else:  # the moves into place (rename of a new folder, then the per-file fallback)
        monkeypatch.setattr(os, "rename", _enospc)
        if where == "replace":
            real_replace = os.replace
            calls = []

            def fake_replace(src, dst):
                calls.append(dst)
                if str(dst).endswith(("matches.npz", "result.json")) and Path(dst).parent.name == "run":
                    _enospc()
                return real_replace(src, dst)

            monkeypatch.setattr(os, "replace", fake_replace)
    r, out = solve(d, tmp_path)
    if where == "rename":  # the per-file fallback works: a rename refused is not a full disk
        assert r.exit_code == 0, r.stderr
        assert (out / "result.json").is_file() and not hidden(out)
        return
    assert_error(r, out, code=4, pattern="No space left on device")
    assert not out.exists(), sorted(out.iterdir())
    assert not hidden(out), hidden(out)


def test_full_disk_on_overwrite_keeps_the_earlier_run_whole(synthetic, tmp_path, monkeypatch):
    d = synthetic[0]
    r, out = solve(d, tmp_path)
    assert r.exit_code == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    monkeypatch.setattr(os, "replace", _enospc)  # the first move into the folder fails
    r, _ = solve(d, tmp_path, None, None, "--overwrite", "--seed", "1")
    assert_error(r, out, code=4, pattern="No space left on device")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not hidden(out)


def test_full_disk_midway_through_an_overwrite_leaves_no_mark_of_a_complete_run(synthetic, tmp_path, monkeypatch):
    d = synthetic[0]
    r, out = solve(d, tmp_path)
    assert r.exit_code == 0
    real = os.replace

    def fake_replace(src, dst):
        if Path(dst).name == "result.json" and Path(dst).parent == out:
            _enospc()
        return real(src, dst)

    monkeypatch.setattr(os, "replace", fake_replace)
    r, _ = solve(d, tmp_path, None, None, "--overwrite", "--seed", "1")
    assert_error(r, out, code=4, pattern="No space left on device")
    # the new files were moved in, then taken out again; the old result.json (the mark) is gone
    assert sorted(p.name for p in out.iterdir()) == []
    assert not hidden(out)


@pytest.fixture
def tiny_disk(tmp_path):
    """A 96 KiB tmpfs (root only; skipped where mounting is not allowed), unmounted afterwards."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root to mount a tmpfs")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(mnt)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {done.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def _fill(disk, keep_kib):
    """Fill the disk but ``keep_kib`` KiB."""
    free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
    (disk / "fill").write_bytes(b"\0" * max(0, free - keep_kib * 1024))


@pytest.mark.parametrize("keep_kib", [0, 4, 8, 16])
def test_a_really_full_disk(synthetic, tiny_disk, keep_kib):
    """On a real full file system (cv2.FileStorage used to write an empty extrinsics.yml there, silently)."""
    d = synthetic[0]
    _fill(tiny_disk, keep_kib)
    out = tiny_disk / "run"
    r = run("solve", d / "matches.csv", "--intrinsics", d / "intrinsics.yml", "--out", out)
    if r.exit_code == 0:  # enough room after all: then every file is whole
        rec = json.loads((out / "result.json").read_text())
        assert (out / "extrinsics.yml").stat().st_size > 500 and rec["status"] == "ok"
    else:
        assert_error(r, out, code=4, pattern="No space left on device")
        assert not out.exists()
    assert not hidden(out)


def test_filestorage_writes_report_a_full_disk(tiny_disk, synthetic):
    _, _, (cl, cr) = synthetic
    _fill(tiny_disk, 0)
    with pytest.raises(OSError) as info:
        write_intrinsics(tiny_disk / "intrinsics.yml", cl, cr)
    assert info.value.errno == errno.ENOSPC
    assert sorted(p.name for p in tiny_disk.iterdir()) == ["fill"]


def test_output_under_a_regular_file(synthetic, rig, tmp_path):
    d = synthetic[0]
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "afile" / "run"
    assert_error(run("solve", d / "matches.csv", "--intrinsics", d / "intrinsics.yml", "--out", out),
                 out, pattern="is not a folder")
    r = run("calibrate", rig / "rig.yaml", "--out", out)
    assert_error(r, out, pattern="is not a folder")
    assert (tmp_path / "afile").read_text() == "x"


def test_unwritable_output_folder(synthetic, rig, tmp_path, monkeypatch):
    """As root chmod does not stop a write: the refusal is simulated where the folders are made."""
    import tempfile

    def refuse(*args, **kwargs):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), kwargs.get("dir"))

    monkeypatch.setattr(tempfile, "mkdtemp", refuse)
    r, out = solve(synthetic[0], tmp_path)
    assert_error(r, out, pattern="Permission denied")
    assert_nothing_written(out)
    real_mkdir = Path.mkdir

    def mkdir(self, *args, **kwargs):
        if self.name in ("cal", "pairs"):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(self))
        return real_mkdir(self, *args, **kwargs)

    monkeypatch.setattr(Path, "mkdir", mkdir)
    r = run("calibrate", rig / "rig.yaml", "--out", tmp_path / "cal")
    assert_error(r, tmp_path / "cal", pattern="Permission denied")
    assert not (tmp_path / "cal").exists() and not hidden(tmp_path / "cal")


def test_a_full_disk_in_calibrate_keeps_the_pairs_for_resume(tmp_path, monkeypatch):
    d = make_rig(tmp_path / "rig", 2)
    out = tmp_path / "cal"
    import stereo_ro.calibrate as calibrate

    real = calibrate._write_json

    def full(path, record):
        if Path(path).name == "result.json" and Path(path).parent.parent == tmp_path:
            _enospc()
        return real(path, record)

    monkeypatch.setattr(calibrate, "_write_json", full)
    r = run("calibrate", d / "rig.yaml", "--out", out)
    assert_error(r, out, code=4, pattern="No space left on device")
    assert sorted(p.name for p in out.iterdir()) == ["pairs"]  # no top-level file, the pairs whole
    for p in (out / "pairs").iterdir():
        assert (p / "result.json").is_file()
    assert not hidden(out)
    monkeypatch.setattr(calibrate, "_write_json", real)
    r = run("calibrate", d / "rig.yaml", "--out", out, "--resume")
    assert r.exit_code == 0, r.stderr
    assert all(p["resumed"] for p in json.loads((out / "result.json").read_text())["pairs"])


# ---------------------------------------------------------------------------
# Outputs: stale temporaries of a killed run


def test_resume_removes_the_temporaries_of_a_killed_run(tmp_path):
    d = make_rig(tmp_path / "rig", 2)
    out = tmp_path / "cal"
    r = run("calibrate", d / "rig.yaml", "--out", out, "-q")
    assert r.exit_code == 0
    reference = json.loads((out / "result.json").read_text())
    # What SIGKILL leaves: a pair folder never moved into place, a half-written top level.
    (out / "result.json").unlink()
    shutil.rmtree(out / "pairs" / "p01")
    (out / "pairs" / ".p01.tmp-killed").mkdir()
    (out / "pairs" / ".p01.tmp-killed" / "matches.npz").write_bytes(b"half")
    (tmp_path / ".cal.tmp-killed").mkdir()
    r = run("calibrate", d / "rig.yaml", "--out", out, "--resume", "-q")
    assert r.exit_code == 0, r.stderr
    assert not hidden(out), hidden(out)
    record = json.loads((out / "result.json").read_text())
    assert [p["resumed"] for p in record["pairs"]] == [True, False]
    np.testing.assert_array_equal(record["R"], reference["R"])
    np.testing.assert_array_equal(record["t"], reference["t"])


def test_existing_output_refused_then_overwritten_or_resumed(tmp_path):
    """Covered in depth by tests/test_cli.py and tests/test_calibrate.py; here the one-line refusal."""
    d = make_rig(tmp_path / "rig", 2)
    out = tmp_path / "cal"
    assert run("calibrate", d / "rig.yaml", "--out", out, "-q").exit_code == 0
    assert_error(run("calibrate", d / "rig.yaml", "--out", out), out, pattern="--overwrite")
    assert run("calibrate", d / "rig.yaml", "--out", out, "--resume", "-q").exit_code == 0
    assert run("calibrate", d / "rig.yaml", "--out", out, "--overwrite", "-q").exit_code == 0


# ---------------------------------------------------------------------------
# Ctrl-C in the middle of a multi-pair job (a real process: signals, a process pool)


def _cli(*args, **kwargs):
    exe = Path(sys.executable).with_name("stereo-ro")
    cmd = [str(exe)] if exe.is_file() else [sys.executable, "-c", "from stereo_ro.cli import main; main()"]
    return subprocess.Popen(cmd + [str(a) for a in args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            **kwargs)


def test_ctrl_c_in_a_multi_pair_job_then_resume(tmp_path):
    d = make_rig(tmp_path / "rig", 6)
    out = tmp_path / "cal"
    # Ctrl-C at a terminal signals the whole process group: the parent and the workers.
    proc = _cli("calibrate", d / "rig.yaml", "--out", out, "--jobs", 2, start_new_session=True)
    try:
        for _ in range(12000):  # until the first pair is done (polling, not a timing assert)
            if list((out / "pairs").glob("*/result.json")) or proc.poll() is not None:
                break
            time.sleep(0.01)
        assert proc.poll() is None, "the job ended before the first pair was seen"
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    stderr = stderr.decode()
    assert proc.returncode == 130, (proc.returncode, stderr)
    assert stderr.strip().splitlines() == [
        "stereo-ro: interrupted; finished pairs are kept (--resume completes the run)"], stderr
    assert not (out / "result.json").exists()
    assert sorted(p.name for p in out.iterdir()) == ["pairs"]
    assert not hidden(out), hidden(out)
    done = sorted(p.name for p in (out / "pairs").iterdir())
    assert done  # the first pair at least (how many more depends on the timing)
    for name in done:  # every pair folder is complete
        files = sorted(p.name for p in (out / "pairs" / name).iterdir())
        assert files == ["extrinsics.yml", "matches.npz", "result.json"], (name, files)
        assert json.loads((out / "pairs" / name / "result.json").read_text())["status"]

    r = run("calibrate", d / "rig.yaml", "--out", out, "--resume", "-q")
    assert r.exit_code == 0, r.stderr
    resumed = json.loads((out / "result.json").read_text())
    assert sorted(p["name"] for p in resumed["pairs"] if p["resumed"]) == done
    assert not hidden(out)
    r = run("calibrate", d / "rig.yaml", "--out", tmp_path / "whole", "--jobs", 2, "-q")
    assert r.exit_code == 0, r.stderr
    whole = json.loads((tmp_path / "whole" / "result.json").read_text())
    assert resumed["status"] == whole["status"] == "ok"
    np.testing.assert_array_equal(resumed["R"], whole["R"])
    np.testing.assert_array_equal(resumed["t"], whole["t"])


def test_ctrl_c_in_a_single_process_job(tmp_path, monkeypatch):
    """--jobs 1: Ctrl-C while the second pair's files are being written (in the temporary folder)."""
    d = make_rig(tmp_path / "rig", 3)
    out = tmp_path / "cal"
    import stereo_ro.pipeline as pipeline

    real, calls = pipeline._write_matches, []

    def interrupted(path, *args):
        calls.append(path)
        real(path, *args)  # half the pair's files exist in its temporary folder
        if len(calls) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "_write_matches", interrupted)
    r = run("calibrate", d / "rig.yaml", "--out", out)
    assert r.exit_code == 130, (r.exit_code, r.stderr)
    assert r.stderr.strip().splitlines() == [
        "stereo-ro: interrupted; finished pairs are kept (--resume completes the run)"]
    assert Path(calls[1]).parent.name.startswith(".p01.tmp-")
    assert sorted(p.name for p in (out / "pairs").iterdir()) == ["p00"] and not hidden(out), hidden(out)
    monkeypatch.setattr(pipeline, "_write_matches", real)
    r = run("calibrate", d / "rig.yaml", "--out", out, "--resume", "-q")
    assert r.exit_code == 0, r.stderr
    assert [p["resumed"] for p in json.loads((out / "result.json").read_text())["pairs"]] == [True, False, False]


def _pool_workers(pid):
    """PIDs of the multiprocessing workers of process ``pid`` (Linux /proc; not the resource tracker)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if int(fields[1]) == pid and "spawn_main" in cmdline and "resource_tracker" not in cmdline:
            found.append(int(stat.parent.name))
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds the workers through /proc")
def test_a_worker_killed_mid_job(tmp_path):
    """SIGKILL of a worker (what the OOM killer does): one line, exit 4 (cut short), no debris, --resume completes."""
    d = make_rig(tmp_path / "rig", 6)
    out = tmp_path / "cal"
    proc = _cli("calibrate", d / "rig.yaml", "--out", out, "--jobs", 2, start_new_session=True)
    try:
        for _ in range(12000):
            if list((out / "pairs").glob("*/result.json")) or proc.poll() is not None:
                break
            time.sleep(0.01)
        workers = _pool_workers(proc.pid)
        assert proc.poll() is None and workers, "the job ended before a worker could be killed"
        os.kill(workers[0], signal.SIGKILL)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    lines = stderr.decode().strip().splitlines()
    assert proc.returncode == 4, (proc.returncode, lines)
    assert len(lines) == 1 and lines[0].startswith(f"stereo-ro: error: {out / 'pairs'}: a worker process ended "
                                                   "abruptly"), lines
    assert not (out / "result.json").exists() and not hidden(out), hidden(out)
    for folder in (out / "pairs").iterdir():
        assert sorted(p.name for p in folder.iterdir()) == ["extrinsics.yml", "matches.npz", "result.json"]
    r = run("calibrate", d / "rig.yaml", "--out", out, "--resume", "-q")
    assert r.exit_code == 0, r.stderr
    assert json.loads((out / "result.json").read_text())["status"] == "ok"


# ---------------------------------------------------------------------------
# Images


def _cut(path, fraction, to):
    data = Path(path).read_bytes()
    Path(to).write_bytes(data[: int(len(data) * fraction)])
    return Path(to)


@pytest.mark.parametrize("kind, pattern", [
    ("zero_byte", "file is empty"),
    ("truncated_png", "truncated PNG"),
    ("truncated_jpg", "truncated JPEG"),
    ("text", "not an image OpenCV can read"),
    ("corrupt_png", "not an image OpenCV can read (libpng error"),
    ("folder", "a folder, not an image file"),
    ("missing", "no such file"),
    ("broken_symlink", "no such file"),
])
def test_bad_image_files(rig, tmp_path, kind, pattern, capfd):
    good = rig / "left" / "p00.png"
    bad = tmp_path / f"bad {kind}.{'jpg' if 'jpg' in kind else 'png'}"
    if kind == "zero_byte":
        bad.write_bytes(b"")
    elif kind == "truncated_png":
        _cut(good, 0.5, bad)
    elif kind == "truncated_jpg":
        # OpenCV reads a JPEG cut in half as an image with a flat grey lower half (a
        # warning on stderr only): refused, not matched.
        full = tmp_path / "full.jpg"
        assert cv2.imwrite(str(full), cv2.imread(str(good)))
        _cut(full, 0.5, bad)
        assert cv2.imread(str(bad)) is not None  # what would have been matched
    elif kind == "text":
        bad.write_text("x_left,y_left,x_right,y_right\n1,2,3,4\n")
    elif kind == "corrupt_png":
        data = bytearray(good.read_bytes())
        data[200:2200] = bytes(2000)
        bad.write_bytes(bytes(data))
    elif kind == "folder":
        bad.mkdir()
    elif kind == "broken_symlink":
        bad.symlink_to(tmp_path / "nowhere.png")
    capfd.readouterr()
    r = pair(rig, good, bad, tmp_path / "out")
    assert_error(r, bad, pattern=pattern)
    assert_nothing_written(tmp_path / "out")
    # nothing from libpng or libjpeg on the real stderr either (only the one line, via click)
    assert capfd.readouterr().err == ""


def test_truncated_image_in_a_rig_is_that_pairs_error(tmp_path):
    d = make_rig(tmp_path / "rig", 2)
    _cut(d / "right" / "p01.png", 0.5, d / "right" / "p01.png")
    r = run("calibrate", d / "rig.yaml", "--out", tmp_path / "cal")
    assert r.exit_code == 0, r.stderr
    record = json.loads((tmp_path / "cal" / "result.json").read_text())
    assert record["pairs"][1]["status"] == "input_error"
    assert "p01.png: truncated PNG file" in record["pairs"][1]["message"]
    assert record["pairs_used"] == ["p00"]


def test_image_size_that_differs_from_the_intrinsics(rig, tmp_path):
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(str(rig / "right" / "p00.png")), (160, 120)))
    r = pair(rig, rig / "left" / "p00.png", small, tmp_path / "out")
    assert_error(r, small, pattern="image is 160x120 but the intrinsics say 320x240")
    assert_nothing_written(tmp_path / "out")


def test_left_and_right_of_different_sizes(tmp_path):
    """Two different cameras (320x240 and 400x300): legitimate, solved."""
    right = Camera(np.array([[330.0, 0, 199.5], [0, 330.0, 149.5], [0, 0, 1]]), [0.02, 0, 0, 0, 0], (400, 300))
    d = make_rig(tmp_path / "rig", 1, cameras=(CAMERA, right))
    out = tmp_path / "out"
    r = pair(d, d / "left" / "p00.png", d / "right" / "p00.png", out)
    assert r.exit_code == 0, r.stderr
    rec = json.loads((out / "result.json").read_text())
    angle = np.rad2deg(np.arccos(np.clip((np.trace(np.asarray(rec["R"]) @ RIG_R.T) - 1) / 2, -1, 1)))
    assert rec["status"] == "ok" and angle < 0.5


@pytest.fixture(scope="module")
def grey_run(rig, tmp_path_factory):
    out = tmp_path_factory.mktemp("grey") / "out"
    r = pair(rig, rig / "left" / "p00.png", rig / "right" / "p00.png", out)
    assert r.exit_code == 0, r.stderr
    return json.loads((out / "result.json").read_text())


@pytest.mark.parametrize("kind", ["colour_right", "bgra_left", "16bit_left", "16bit_jpg_mix"])
def test_grey_colour_and_16_bit_images(rig, grey_run, tmp_path, kind):
    left, right = cv2.imread(str(rig / "left" / "p00.png"), 0), cv2.imread(str(rig / "right" / "p00.png"), 0)
    lp, rp = tmp_path / "l.png", tmp_path / "r.png"
    if kind == "colour_right":
        right = cv2.cvtColor(right, cv2.COLOR_GRAY2BGR)
    elif kind == "bgra_left":
        left = cv2.cvtColor(left, cv2.COLOR_GRAY2BGRA)
    else:
        left = left.astype(np.uint16) * 257  # 16 bit: scaled back to 8 bit by its range
    if kind == "16bit_jpg_mix":
        rp = tmp_path / "r.jpg"
        right = cv2.cvtColor(right, cv2.COLOR_GRAY2BGR)
        assert cv2.imwrite(str(rp), right, [cv2.IMWRITE_JPEG_QUALITY, 98])
    else:
        assert cv2.imwrite(str(rp), right)
    assert cv2.imwrite(str(lp), left)
    assert cv2.imread(str(lp), cv2.IMREAD_UNCHANGED).dtype == (np.uint16 if "16" in kind else np.uint8)
    out = tmp_path / "out"
    r = pair(rig, lp, rp, out)
    assert r.exit_code == 0, r.stderr
    rec = json.loads((out / "result.json").read_text())
    assert rec["status"] == "ok"
    R, R0 = np.asarray(rec["R"]), np.asarray(grey_run["R"])
    angle = np.rad2deg(np.arccos(np.clip((np.trace(R @ R0.T) - 1) / 2, -1, 1)))
    assert angle < 0.2, angle  # the same pose as from the grey pair


def test_names_with_spaces_non_ascii_and_symlinks(tmp_path):
    d = make_rig(tmp_path / "rig", 2)
    weird = tmp_path / "Ordner mit Leerzeichen é ü 日本"
    (weird / "links").mkdir(parents=True)
    shutil.move(str(d / "left"), str(weird / "links" / "gauche ç"))
    (weird / "droite").mkdir()
    for k, name in enumerate(("p00.png", "p01.png")):
        target = weird / "droite" / f"bild {k} ß.png"
        shutil.move(str(d / "right" / name), str(target))
        (weird / "links" / f"r{k}.png").symlink_to(target)  # the right images through links
        os.rename(weird / "links" / "gauche ç" / name, weird / "links" / "gauche ç" / f"l{k}.png")
    shutil.move(str(d / "intrinsics.yml"), str(weird / "intrinsics é.yml"))
    left_dir = weird / "links" / "gauche ç"
    (weird / "rig ü.yaml").write_text(f"version: 1\nrig: {{calibration: intrinsics é.yml}}\n"
                                      f"images: {{left: 'links/gauche ç/l*.png', right: 'links/r*.png', "
                                      f"pairing: frame_number}}\nfeatures: {{max_features: 1500}}\n")
    out = weird / "résultat"
    r = run("calibrate", weird / "rig ü.yaml", "--out", out, "-q")
    assert r.exit_code == 0, r.stderr
    record = json.loads((out / "result.json").read_text(encoding="utf-8"))
    assert [p["status"] for p in record["pairs"]] == ["ok", "ok"]
    assert [p["name"] for p in record["pairs"]] == ["0", "1"]
    r = pair(weird, left_dir / "l0.png", weird / "links" / "r0.png", weird / "paar ø", weird / "intrinsics é.yml")
    assert r.exit_code == 0, r.stderr


@pytest.mark.parametrize("layout", ["empty_left", "empty_both", "only_other_files", "no_pairs"])
def test_empty_folders(tmp_path, layout):
    d = make_rig(tmp_path / "rig", 1)
    if layout in ("empty_left", "empty_both"):
        (d / "left" / "p00.png").unlink()
        if layout == "empty_both":
            (d / "right" / "p00.png").unlink()
        message = "no image files"
    elif layout == "only_other_files":
        os.rename(d / "left" / "p00.png", d / "left" / "p00.txt")
        message = "no image files"
    else:
        os.rename(d / "left" / "p00.png", d / "left" / "q00.png")
        os.rename(d / "right" / "p00.png", d / "right" / "s01.png")
        message = "no image pairs found"
    r = run("calibrate", d / "rig.yaml", "--out", tmp_path / "cal")
    assert_error(r, d / "left", pattern=message)
    assert_nothing_written(tmp_path / "cal")


def test_empty_folder_for_a_sequence(rig, tmp_path):
    (tmp_path / "frames").mkdir()
    r = run("sequence", tmp_path / "frames", "--intrinsics", rig / "intrinsics.yml", "--out", tmp_path / "seq")
    assert_error(r, tmp_path / "frames", pattern="no image files")
    assert_nothing_written(tmp_path / "seq")


@pytest.mark.parametrize("which", ["matches", "intrinsics", "out_is_a_file", "config", "image"])
def test_a_folder_where_a_file_belongs_and_back(synthetic, rig, tmp_path, which):
    """Our one line, not click's four-line usage error."""
    d = synthetic[0]
    folder = tmp_path / "a folder"
    folder.mkdir()
    afile = tmp_path / "a file"
    afile.write_text("x")
    if which == "matches":
        r, out = solve(d, tmp_path, folder)
        assert_error(r, folder, pattern="a folder, not a matches file")
    elif which == "intrinsics":
        r, out = solve(d, tmp_path, None, folder)
        assert_error(r, folder, pattern="not a regular file")
    elif which == "out_is_a_file":
        r = run("solve", d / "matches.csv", "--intrinsics", d / "intrinsics.yml", "--out", afile)
        assert_error(r, afile, pattern="exists and is not a folder")
        assert afile.read_text() == "x"
    elif which == "config":
        assert_error(run("calibrate", folder), folder, pattern="not a regular file")
    else:
        r = pair(rig, folder, rig / "right" / "p00.png", tmp_path / "out")
        assert_error(r, folder, pattern="a folder, not an image file")


def test_unreadable_image(rig, tmp_path, monkeypatch):
    """As root a chmod is no obstacle: the read itself is made to fail."""
    real = Path.read_bytes

    def read_bytes(self):
        if self.name == "p00.png" and self.parent.name == "right":
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(self))
        return real(self)

    monkeypatch.setattr(Path, "read_bytes", read_bytes)
    r = pair(rig, rig / "left" / "p00.png", rig / "right" / "p00.png", tmp_path / "out")
    assert_error(r, rig / "right" / "p00.png", pattern="cannot read the file (Permission denied)")


# ---------------------------------------------------------------------------
# Numbers


def test_all_matches_identical(synthetic, tmp_path):
    path = tmp_path / "same.csv"
    path.write_text("x_left,y_left,x_right,y_right\n" + "100,100,110,101\n" * 20)
    r, out = solve(synthetic[0], tmp_path, path)
    assert_error(r, path, pattern="only 1 distinct matches among 20 (need 5)")
    assert_nothing_written(out)


def test_fewer_than_five_distinct_matches(synthetic, tmp_path):
    path = tmp_path / "four.csv"
    s = synthetic[1]
    idx = np.arange(40) % 4
    save_matches(path, Matches(s.pixels_left[idx], s.pixels_right[idx], np.zeros(40)))
    r, out = solve(synthetic[0], tmp_path, path)
    assert_error(r, path, pattern="only 4 distinct matches")


@pytest.mark.parametrize("n", [0, 1, 4])
def test_fewer_than_five_matches(synthetic, tmp_path, n):
    path = tmp_path / "few.csv"
    s = synthetic[1]
    save_matches(path, Matches(s.pixels_left[:n], s.pixels_right[:n], np.zeros(n)))
    r, out = solve(synthetic[0], tmp_path, path)
    assert_error(r, path)
    assert_nothing_written(out)


def test_matches_outside_the_image(synthetic, tmp_path):
    """Matches of another resolution (here: twice the size) are refused; a few outside are a warning."""
    d, s, _ = synthetic
    path = tmp_path / "double.csv"
    save_matches(path, Matches(2 * s.pixels_left, 2 * s.pixels_right, np.zeros(len(s.pixels_left))))
    r, out = solve(d, tmp_path, path)
    line = assert_error(r, path, pattern="left points lie outside the 1280x960 image of the left camera")
    assert "same size?" in line
    assert_nothing_written(out)
    few = tmp_path / "few_outside.csv"
    pl = s.pixels_left.copy()
    pl[:3] = [[-40.0, 10.0], [1400.0, 20.0], [30.0, 2000.0]]
    save_matches(few, Matches(pl, s.pixels_right, np.zeros(len(pl))))
    r, out = solve(d, tmp_path, few)
    assert r.exit_code == 0, r.stderr
    rec = json.loads((out / "result.json").read_text())
    assert any("3 of 120 left points lie outside" in w for w in rec["warnings"])


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e400"])
def test_nan_and_inf_in_a_matches_file(synthetic, tmp_path, value):
    lines = (synthetic[0] / "matches.csv").read_text().splitlines()
    cells = lines[7].split(",")
    cells[2] = value
    lines[7] = ",".join(cells)
    path = tmp_path / "nan.csv"
    path.write_text("\n".join(lines) + "\n")
    r, out = solve(synthetic[0], tmp_path, path)
    assert_error(r, path)
    assert_nothing_written(out)


def _opencv_intrinsics(path, K, dist=(0, 0, 0, 0, 0), size=(1280, 960)):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for i in "12":
        fs.write(f"M{i}", np.array(K, float))
        fs.write(f"D{i}", np.array([dist], float))
        fs.write(f"image_width{i}", size[0])
        fs.write(f"image_height{i}", size[1])
    fs.release()
    return path


@pytest.mark.parametrize("K, dist, pattern", [
    ([[np.nan, 0, 640], [0, 800, 480], [0, 0, 1]], None, "M1: contains NaN or inf"),
    ([[800, 0, np.inf], [0, 800, 480], [0, 0, 1]], None, "M1: contains NaN or inf"),
    (None, [np.nan, 0, 0, 0, 0], "D1: contains NaN or inf"),
    ([[-800, 0, 640], [0, 800, 480], [0, 0, 1]], None, "focal lengths must be positive"),
    ([[0, 0, 640], [0, 800, 480], [0, 0, 1]], None, "focal lengths must be positive"),
    ([[800, 0, 640], [0, -1e-3, 480], [0, 0, 1]], None, "focal lengths must be positive"),
    ([[800, 800, 640], [800, 800, 480], [0, 0, 1]], None, "K: expected rows"),
    ([[800, 0, 640], [0, 800, 480], [0, 0, 0]], None, "K: expected rows"),
    ([[1e-300, 0, 640], [0, 1e-300, 480], [0, 0, 1]], None, "K: singular"),
    ([[1e300, 0, 640], [0, 1e300, 480], [0, 0, 1]], None, "are not a camera"),
])
def test_bad_numbers_in_intrinsics(synthetic, tmp_path, K, dist, pattern):
    K = K if K is not None else [[800, 0, 640], [0, 800, 480], [0, 0, 1]]
    path = _opencv_intrinsics(tmp_path / "bad.yml", K, dist if dist is not None else (0, 0, 0, 0, 0))
    r, out = solve(synthetic[0], tmp_path, None, path)
    assert_error(r, path, pattern=pattern)
    assert_nothing_written(out)
    assert "RuntimeWarning" not in r.stderr


def test_distortion_that_folds_the_image(synthetic, tmp_path):
    """k1 = -1 folds 0.58 focal lengths off axis, well inside the 1280x960 image (f = 800 px). The
    pixels beyond have no ray; the 28 of 120 matches left gave status ok, 10 degrees off. Refused."""
    d, s, _ = synthetic
    path = _opencv_intrinsics(tmp_path / "fold.yml", s.K_left, (-1.0, 0, 0, 0, 0))
    r, out = solve(d, tmp_path, None, path)
    assert_error(r, path, pattern="the left camera: its distortion [-1.0, 0.0, 0.0, 0.0, 0.0] folds inside the "
                                  "1280x960 image")
    assert_nothing_written(out)
    cfg = tmp_path / "rig.yaml"
    cfg.write_text("version: 1\nrig:\n  left: {K: [[260, 0, 160], [0, 260, 120], [0, 0, 1]], size: [320, 240], "
                   "dist: [0, -2, 0, 0, 0]}\n  right: {K: [[260, 0, 160], [0, 260, 120], [0, 0, 1]], size: [320, 240]}\n"
                   f"images: {{left: {tmp_path}, right: {tmp_path}}}\n")
    r = run("calibrate", cfg, "--out", tmp_path / "cal")
    assert_error(r, cfg, pattern="folds inside the 320x240 image")


def test_distortion_that_folds_only_at_the_corners_is_accepted(synthetic, tmp_path):
    """k1 = -0.19: distorted radii reach 0.88 focal lengths at most, beyond the edge midpoints (0.8),
    short of the corners (1.0). Matches in the corners have no ray (Camera.pixels_to_rays); the
    file is not refused."""
    d, s, _ = synthetic
    path = _opencv_intrinsics(tmp_path / "corners.yml", s.K_left, (-0.19, 0, 0, 0, 0))
    from stereo_ro.io import read_calibration

    _, _, valid = read_calibration(path).left.pixels_to_rays([[1279.5, 479.5], [1279.5, 959.5]], return_valid=True)
    assert valid.tolist() == [True, False]
    r, out = solve(d, tmp_path, None, path)
    assert r.exit_code in (0, 3), (r.exit_code, r.stderr)
    assert len(r.stderr.strip().splitlines()) <= 1 and "Traceback" not in r.stderr
    assert json.loads((out / "result.json").read_text())["status"]


@pytest.mark.parametrize("text, pattern", [
    ("rig: {calibration: intrinsics.yml, baseline_mm: .nan}\n", "rig.baseline_mm: expected a number, got nan"),
    ("rig: {calibration: intrinsics.yml, baseline_mm: -.inf}\n", "rig.baseline_mm: expected a number"),
    ("rig: {calibration: intrinsics.yml}\nrobust: {threshold_px: .inf}\n", "robust.threshold_px: expected a number"),
    ("rig: {calibration: intrinsics.yml}\nfeatures: {ratio: .nan}\n", "features.ratio: expected a number"),
    ("rig:\n  left: {K: [[.nan, 0, 160], [0, 260, 120], [0, 0, 1]], size: [320, 240]}\n"
     "  right: {K: [[260, 0, 160], [0, 260, 120], [0, 0, 1]], size: [320, 240]}\n", "K: contains NaN or inf"),
    ("rig:\n  left: {K: [[0, 0, 160], [0, 260, 120], [0, 0, 1]], size: [320, 240]}\n"
     "  right: {K: [[260, 0, 160], [0, 260, 120], [0, 0, 1]], size: [320, 240]}\n", "focal lengths must be positive"),
])
def test_nan_inf_and_bad_focal_lengths_in_a_config(rig, tmp_path, text, pattern):
    cfg = tmp_path / "rig.yaml"
    cfg.write_text("version: 1\n" + text + f"images: {{left: {rig / 'left'}, right: {rig / 'right'}}}\n")
    shutil.copy(rig / "intrinsics.yml", tmp_path / "intrinsics.yml")
    r = run("calibrate", cfg, "--out", tmp_path / "cal")
    assert_error(r, cfg, pattern=pattern)
    assert_nothing_written(tmp_path / "cal")


# ---------------------------------------------------------------------------
# YAML


@pytest.mark.parametrize("text, line, pattern", [
    ("rig: {calibration: intrinsics.yml, lens: wide}\n", 2, "rig.lens: unknown key"),
    ("rig: {calibration: intrinsics.yml}\nfeatures: {detecter: sift}\n", 3, "did you mean 'detector'?"),
    ("rig: {calibration: intrinsics.yml}\nrobust: {max_samples: many}\n", 3, "robust.max_samples: expected an integer"),
    ("rig: {calibration: [a.yml, b.yml, c.yml]}\n", 2, "rig.calibration: expected a path or a list of one or two"),
    ("rig: {calibration: intrinsics.yml}\nimages: left\n", 3, "images: expected a mapping"),
    ("rig:\n\tcalibration: intrinsics.yml\n", 3, "malformed YAML (found character '\\t'"),
    ("rig: {calibration: intrinsics.yml}\nrig: {calibration: other.yml}\n", 3, "rig: repeated key (first on line 2)"),
    ("rig: {calibration: intrinsics.yml, calibration: other.yml}\n", 2, "rig.calibration: repeated key"),
    ("rig: !!python/object/apply:os.system ['touch SENTINEL']\n", 2,
     "rig: tag !!python/object/apply:os.system refused"),
    ("rig: {calibration: !!python/object/apply:os.system ['touch SENTINEL']}\n", 2,
     "rig.calibration: could not determine a constructor for the tag 'tag:yaml.org,2002:python/object/apply"),
    ("rig: {calibration: intrinsics.yml}\nfeatures: {ratio: !!python/name:os.system }\n", 3,
     "features.ratio: could not determine a constructor"),
])
def test_config_yaml_mistakes(rig, tmp_path, text, line, pattern):
    cfg = tmp_path / "rig.yaml"
    cfg.write_text("version: 1\n" + text)
    r = run("calibrate", cfg, "--out", tmp_path / "cal")
    assert_error(r, f"{cfg}:{line}: ", pattern=pattern)
    assert_nothing_written(tmp_path / "cal")
    assert not list(tmp_path.glob("SENTINEL")) and not (Path.cwd() / "SENTINEL").exists()


@pytest.mark.parametrize("text", ["!!python/object/apply:os.system ['touch SENTINEL']\n",
                                  "--- !!python/object:os.system\nversion: 1\n"])
def test_config_that_is_one_python_object(tmp_path, text, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(text)
    r = run("calibrate", cfg, "--out", tmp_path / "cal")
    assert_error(r, f"{cfg}:1: ", pattern="refused: nothing in a configuration is evaluated")
    assert not (tmp_path / "SENTINEL").exists()


@pytest.mark.parametrize("header", ["", "%YAML:1.0\n", "%YAML 1.2\n---\n"])
def test_config_headers(rig, tmp_path, header):
    """A configuration is plain YAML (with or without %YAML 1.2); OpenCV's %YAML:1.0 line is refused clearly."""
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(header + "version: 1\nrig: {calibration: " + str(rig / "intrinsics.yml") + "}\n"
                   "images: {left: " + str(tmp_path / "none") + "}\n")
    r = run("calibrate", cfg, "--out", tmp_path / "cal")
    if header == "%YAML:1.0\n":
        assert_error(r, f"{cfg}:1: ", pattern="malformed YAML")
    else:  # read: the next problem is the missing image folder
        assert_error(r, tmp_path / "none", pattern="no such folder")


@pytest.mark.parametrize("header", ["1.0", "1.2"])
def test_intrinsics_with_both_opencv_headers(synthetic, tmp_path, header):
    d, _, (cl, cr) = synthetic
    path = tmp_path / f"intrinsics_{header}.yml"
    write_intrinsics(path, cl, cr, header=header)
    assert path.read_text().startswith({"1.0": "%YAML:1.0", "1.2": "%YAML 1.2"}[header])
    r, out = solve(d, tmp_path, None, path)
    assert r.exit_code == 0, r.stderr
    assert json.loads((out / "result.json").read_text())["status"] == "ok"


@pytest.mark.parametrize("kind, pattern", [
    ("extrinsics", "no camera in the file"),
    ("rig_config", ""),
    ("matches", ""),
    ("empty", "file is empty"),
    ("blank", "file is empty"),
    ("tabs", "Tabs are prohibited"),
    ("duplicate", "repeated key"),
    ("python_tag_ros", "python/object/apply:os.system"),
    ("python_tag_opencv", ""),
    ("image", ""),
])
def test_intrinsics_of_the_wrong_kind_or_broken(synthetic, rig, tmp_path, kind, pattern):
    d, _, (cl, cr) = synthetic
    path = tmp_path / f"intrinsics_{kind}.yml"
    if kind == "extrinsics":
        write_extrinsics(path, (np.eye(3), np.array([-1.0, 0, 0])), cl, cr)
    elif kind == "rig_config":
        path.write_text(RIG_YAML)
    elif kind == "matches":
        path.write_text((d / "matches.csv").read_text())
    elif kind == "empty":
        path.write_text("")
    elif kind == "blank":
        path.write_text("\n  \n")
    elif kind == "tabs":
        path.write_text("%YAML:1.0\n---\nM1:\t!!opencv-matrix\n\trows: 3\n")
    elif kind == "duplicate":
        text = (d / "intrinsics.yml").read_text()
        path.write_text(text + text[text.index("M1:"):])
    elif kind == "python_tag_ros":
        path.write_text("camera_matrix: !!python/object/apply:os.system ['touch SENTINEL']\n")
    elif kind == "python_tag_opencv":
        path.write_text("%YAML:1.0\n---\nM1: !!python/object/apply:os.system ['touch SENTINEL']\n")
    elif kind == "image":
        path = tmp_path / "intrinsics.png"
        shutil.copy(rig / "left" / "p00.png", path)
    r, out = solve(d, tmp_path, None, path)
    assert_error(r, path, pattern=pattern)
    assert_nothing_written(out)
    assert not (tmp_path / "SENTINEL").exists() and not (Path.cwd() / "SENTINEL").exists()


def test_a_calibration_file_given_as_the_config(rig, tmp_path):
    r = run("calibrate", rig / "intrinsics.yml", "--out", tmp_path / "cal")
    assert_error(r, rig / "intrinsics.yml")
    r = run("calibrate", tmp_path / "nothere.yaml", "--out", tmp_path / "cal")
    assert_error(r, tmp_path / "nothere.yaml", pattern="file not found")
    (tmp_path / "empty.yaml").write_text("")
    assert_error(run("calibrate", tmp_path / "empty.yaml"), tmp_path / "empty.yaml", pattern="file is empty")


# ---------------------------------------------------------------------------
# Tracebacks only with -v


def test_verbose_gives_the_traceback_and_quiet_errors_still_say_one_line(synthetic, tmp_path):
    path = tmp_path / "same.csv"
    path.write_text("x_left,y_left,x_right,y_right\n" + "1,2,3,4\n" * 9)
    r, _ = solve(synthetic[0], tmp_path, path, None, "-v")
    assert r.exit_code == 2 and "Traceback" in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith(f"stereo-ro: error: {path}")
    r, _ = solve(synthetic[0], tmp_path, path, None, "-q")
    assert_error(r, path)


def _solver_bug(*args, **kwargs):
    raise RecursionError("maximum recursion depth exceeded (a stand-in for a solver bug)")


def test_a_bug_in_the_solver_is_one_line_and_the_traceback_only_with_v(synthetic, tmp_path, monkeypatch):
    import stereo_ro.pipeline as pipeline

    monkeypatch.setattr(pipeline, "estimate_from_pixels", _solver_bug)
    r, out = solve(synthetic[0], tmp_path)
    assert r.exit_code == 1, (r.exit_code, r.stderr)
    assert r.stderr.strip().splitlines() == [
        "stereo-ro: internal error: RecursionError: maximum recursion depth exceeded (a stand-in for a solver "
        "bug) (run with -v for the traceback; please report it)"]
    assert_nothing_written(out)
    r, _ = solve(synthetic[0], tmp_path, None, None, "-v")
    assert r.exit_code == 1 and "Traceback" in r.stderr and "_solver_bug" in r.stderr


def test_a_bug_met_by_one_pair_does_not_end_the_job(tmp_path, monkeypatch):
    d = make_rig(tmp_path / "rig", 3)
    import stereo_ro.pipeline as pipeline

    real = pipeline.estimate_from_pixels
    calls = []

    def second_fails(*args, **kwargs):
        calls.append(1)
        return _solver_bug() if len(calls) == 2 else real(*args, **kwargs)

    monkeypatch.setattr(pipeline, "estimate_from_pixels", second_fails)
    r = run("calibrate", d / "rig.yaml", "--out", tmp_path / "cal")
    assert r.exit_code == 0, r.stderr
    record = json.loads((tmp_path / "cal" / "result.json").read_text())
    bad = record["pairs"][1]
    assert bad["status"] == "input_error" and "internal error of stereo_ro on this pair (RecursionError" in bad["message"]
    assert record["pairs_used"] == ["p00", "p02"]
    assert "stereo-ro: warning: pair p01: " in r.stderr and "Traceback" not in r.stderr
    assert not hidden(tmp_path / "cal")


# ---------------------------------------------------------------------------
# Load: a long multi-pair job, scaled down (scripts/bench_load.py runs the same at any size)


def test_a_long_job_with_two_workers_has_bounded_memory(tmp_path):
    """40 rendered pairs with --jobs 2 complete, and memory does not grow with the number of pairs.

    The slowest test here (about 30 s on two busy cores; scripts/bench_load.py runs it at any
    size). Peak resident memory (ru_maxrss) of the calibrate process and of its largest child
    (a pool worker), against the same job on 2 pairs in one process (one pair's footprint,
    measured here): a worker holds one pair at a time, the parent the pooled inliers (a few kB
    per pair) and the report, which reads the images only of the pairs that get figures."""
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import bench_load
    finally:
        sys.path.pop(0)
    one = bench_load.measure(tmp_path / "one", pairs=2, jobs=1)
    many = bench_load.measure(tmp_path / "many", pairs=40, jobs=2)
    assert one["status"] == many["status"] == "ok", (one, many)
    assert many["pairs_solved"] == 40 and many["pairs_ok"] >= 30, many
    assert 0 < many["children_peak_mib"] <= 1.25 * one["parent_peak_mib"] + 30, (one, many)
    assert many["parent_peak_mib"] <= 1.25 * one["parent_peak_mib"] + 30, (one, many)
