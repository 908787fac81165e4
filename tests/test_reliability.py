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
from stereo_ro.errors import ExitCode
from stereo_ro.statuses import STATUS_TABLE, exit_code_for_status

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

    assert set(USABLE_STATUSES) == {"ok", "near_planar"}
    for status in ("too_few_matches", "identical_views", "ambiguous", "low_parallax", "pure_rotation"):
        assert status in STATUS_TABLE
    for status, (usable, _, _) in STATUS_TABLE.items():
        code = exit_code_for_status(status)
        assert code == (ExitCode.OK if usable else ExitCode.ESTIMATE_FAILED), status
        assert (code == ExitCode.OK) == (status in USABLE_STATUSES), status
    assert exit_code_for_status("a status added later") == ExitCode.ESTIMATE_FAILED  # never 0 by accident
    assert [int(c) for c in ExitCode] == [0, 1, 2, 3, 4, 130, 143]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds the workers through /proc")
def test_sigterm_is_a_clean_shutdown_and_workers_die_with_their_parent(tmp_path):
    """SIGTERM to the parent: exit 143, one line, the pool ended, whole pairs kept, --resume completes.
    SIGKILL of the parent: its workers die with it (no orphan waits on the pool's pipe)."""
    d = make_rig(tmp_path / "rig", 5)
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
    children = []
    try:
        for _ in range(12000):  # until both workers and the resource tracker run (polling)
            children = _children(proc.pid)
            if len(children) >= 3 or proc.poll() is not None:
                break
            time.sleep(0.01)
        assert proc.poll() is None and len(children) >= 3, children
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


# ---------------------------------------------------------------------------
# Resources: the bounded YAML loader, the 1 MiB caps

from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from stereo_ro.config import load_rig_config  # noqa: E402
from stereo_ro.errors import InputError  # noqa: E402
from stereo_ro.features import load_matches  # noqa: E402
from stereo_ro.io import read_calibration  # noqa: E402
from stereo_ro.io.bounded_yaml import MAX_FILE_BYTES, MAX_NODES, expanded_size  # noqa: E402

HYPOTHESIS = {"deadline": None, "derandomize": True, "suppress_health_check": [HealthCheck.too_slow]}
GOOD_CAMERA = "{K: [[500, 0, 320], [0, 500, 240], [0, 0, 1]], dist: [0, 0, 0, 0, 0], size: [640, 480]}"


def _bomb(levels=9, width=9, anchor="a"):
    """A "billion laughs" document: ``width ** levels`` values once its aliases are expanded."""
    lines = [f"{anchor}0: &{anchor}0 [x, x, x, x, x, x, x, x, x]"]
    for k in range(1, levels):
        lines.append(f"{anchor}{k}: &{anchor}{k} [" + ", ".join([f"*{anchor}{k - 1}"] * width) + "]")
    return lines


def _one_line_input_error(call, path):
    with pytest.raises(InputError) as info:
        call()
    text = str(info.value)
    assert "\n" not in text and str(path) in text and len(text) < 600, text
    return text


def test_an_alias_bomb_is_refused_fast_in_configs_and_calibrations(tmp_path):
    # in a config value (119 s and 5.9 GB before), under output.formats (a MemoryError traceback)
    bomb = _bomb()
    cfg = tmp_path / "rig.yaml"
    cfg.write_text("version: 1\nrig:\n  calibration: c.yml\nx_anchors:\n" + "".join(f"  {ln}\n" for ln in bomb))
    t0 = time.perf_counter()
    text = _one_line_input_error(lambda: load_rig_config(cfg), cfg)
    assert "expands to more than" in text
    for where in ("  calibration: *a8\n", "output:\n  formats: *a8\n"):
        cfg.write_text("version: 1\n" + "\n".join(bomb) + "\nrig:\n" + ("" if "calibration" not in where else where)
                       + ("  calibration: c.yml\n" + where if "formats" in where else ""))
        text = _one_line_input_error(lambda: load_rig_config(cfg), cfg)
        assert "expands to more than" in text, text
    cal = tmp_path / "left.yaml"  # a ROS camera_info with a bomb in it
    cal.write_text("\n".join(bomb) + "\nimage_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, "
                   "data: [500, 0, 320, 0, 500, 240, 0, 0, 1]}\ndistortion_coefficients: *a8\n")
    assert "expands to more than" in _one_line_input_error(lambda: read_calibration(cal), cal)
    assert time.perf_counter() - t0 < 60  # a sanity bound only (the bomb took minutes): not a benchmark
    r = run("calibrate", cfg)
    assert "expands to more than" in one_error_line(r)


def test_a_small_alias_stays_legal_and_a_recursive_one_is_refused(tmp_path):
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(f"version: 1\ncams:\n  x: &cam {GOOD_CAMERA}\n"
                   "rig:\n  left: *cam\n  right: *cam\n")
    with pytest.raises(InputError, match="cams: unknown key"):  # the anchor's section is not a known one
        load_rig_config(cfg)
    cfg.write_text(f"version: 1\nrig:\n  left: &cam {GOOD_CAMERA}\n  right: *cam\n")
    c = load_rig_config(cfg)
    assert c.cameras["left"] == c.cameras["right"]
    cfg.write_text("version: 1\nrig: &r\n  calibration: c.yml\n  left: [*r]\n")
    _one_line_input_error(lambda: load_rig_config(cfg), cfg)


def test_expanded_size_counts_aliases_without_expanding_them():
    import yaml

    node = yaml.compose("\n".join(_bomb(levels=20)) + "\n")  # 9^20 values: counted in microseconds
    assert expanded_size(node, MAX_NODES) == MAX_NODES + 1
    # the mapping, its two keys, and the sequence of two counted once per reference
    assert expanded_size(yaml.compose("a: &x [1, 2]\nb: *x\n"), MAX_NODES) == 1 + 2 + 2 * 3


def test_configs_and_calibrations_are_capped_at_1_mib(tmp_path):
    big = "# " + "x" * 100 + "\n"
    for name, call in (("rig.yaml", load_rig_config), ("left.yaml", read_calibration),
                       ("intrinsics.yml", read_calibration)):
        path = tmp_path / name
        path.write_text("version: 1\n" + big * (MAX_FILE_BYTES // len(big) + 1))
        assert "at most 1048576 bytes" in _one_line_input_error(lambda: call(path), path)


# ---------------------------------------------------------------------------
# Silently wrong: strict numeric types, an incomplete calibration


def _opencv_file(path, *, width="640", d1=True):
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    for i in (1, 2):
        fs.write(f"M{i}", K)
        if d1 or i == 2:
            fs.write(f"D{i}", np.array([[-0.1, 0.01, 0, 0, 0]]))
        fs.write(f"image_width{i}", width if i == 1 else 640)
        fs.write(f"image_height{i}", 480)
    fs.release()
    return path


@pytest.mark.parametrize("name, text, key", [
    ("rig.yaml", "version: 1\nrig:\n  left: {K: [['500', 0, 320], [0, 500, 240], [0, 0, 1]], size: [640, 480]}\n"
                 f"  right: {GOOD_CAMERA}\n", "K"),
    ("rig.yaml", "version: 1\nrig:\n  left: {K: [[500, 0, 320], [0, 500, 240], [0, 0, 1]], size: [true, 480]}\n"
                 f"  right: {GOOD_CAMERA}\n", "size"),
    ("rig.yaml", "version: 1\nrig:\n  calibration: c.yml\n  image_size: ['640', '480']\n", "image_size"),
    ("rig.yaml", "version: 1\nrig:\n  calibration: c.yml\nrobust:\n  max_samples: true\n", "max_samples"),
    ("left.yaml", "image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: ['500', 0, 320, "
                  "0, 500, 240, 0, 0, 1]}\ndistortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n",
     "camera_matrix"),
    ("left.yaml", "image_width: true\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [500, 0, 320, "
                  "0, 500, 240, 0, 0, 1]}\ndistortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n",
     "image_width"),
    ("calib.json", json.dumps({"format": "stereo_ro.calibration", "version": 1, "left": {
        "model": "pinhole", "K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]], "dist": [0, 0, 0, 0, 0],
        "size": ["640", "480"]}}), "size"),
    ("camchain.yaml", "cam0: {camera_model: pinhole, intrinsics: [500, 500, 320, '240'], distortion_model: radtan, "
                      "distortion_coeffs: [0, 0, 0, 0], resolution: [640, 480]}\n", "intrinsics"),
])
def test_strings_and_booleans_where_numbers_belong_are_refused_naming_the_key(tmp_path, name, text, key):
    path = tmp_path / name
    path.write_text(text)
    call = load_rig_config if name == "rig.yaml" else read_calibration
    msg = _one_line_input_error(lambda: call(path), path)
    assert key in msg, msg


def test_opencv_string_image_width_and_missing_d1_through_the_cli(tmp_path):
    matches = tmp_path / "m.csv"
    matches.write_text("x_left,y_left,x_right,y_right\n" + "".join(f"{k},{k % 7},{k + 1},{k % 5}\n"
                                                                    for k in range(20)))
    for path, key in ((_opencv_file(tmp_path / "a.yml", width="640"), "image_width1"),
                      (_opencv_file(tmp_path / "b.yml", width=640, d1=False), "D1")):
        line = one_error_line(run("solve", matches, "--intrinsics", path, "--out", tmp_path / "out"))
        assert str(path) in line and key in line, line
        assert not (tmp_path / "out").exists()


def test_deeply_nested_files_are_one_line(tmp_path):
    for name, text in (("deep.json", '{"a":' * 5000 + "1" + "}" * 5000),
                       ("deep.yaml", "a: " + "[" * 5000 + "]" * 5000 + "\n")):
        path = tmp_path / name
        path.write_text(text)
        assert "nested too deeply" in _one_line_input_error(lambda: read_calibration(path), path)


def test_seed_out_of_range_in_a_config_says_what_is_allowed(tmp_path):
    cfg = tmp_path / "rig.yaml"
    cfg.write_text("version: 1\nrig:\n  calibration: c.yml\nrobust:\n  seed: -1\n")
    assert "expected an integer in [0, 4294967295], got -1" in _one_line_input_error(lambda: load_rig_config(cfg), cfg)


# ---------------------------------------------------------------------------
# Misleading messages: FIFOs, devices, a text file named .npz


@pytest.mark.skipif(not hasattr(os, "mkfifo") or not Path("/dev/zero").exists(), reason="POSIX FIFOs and /dev/zero")
def test_fifos_and_devices_are_named_as_such_and_never_read(tmp_path):
    from stereo_ro.features import load_image

    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)  # reading it would block forever: the checks never open it
    for path in (fifo, Path("/dev/zero")):
        for call in (load_matches, lambda p: load_image(p, name=None), read_calibration, load_rig_config):
            assert "not a regular file" in _one_line_input_error(lambda: call(path), path)


def test_a_text_file_named_npz(tmp_path):
    path = tmp_path / "m.npz"
    path.write_text("x_left,y_left,x_right,y_right\n1,2,3,4\n")
    msg = _one_line_input_error(lambda: load_matches(path), path)
    assert "not an .npz file" in msg and "pickled" not in msg


# ---------------------------------------------------------------------------
# Fuzzing every loader in-process: an InputError of one line, never another exception

YAML_PIECES = st.sampled_from(["version: 1\n", "rig:\n", "  calibration: c.yml\n", f"  left: &c {GOOD_CAMERA}\n",
                               "  right: *c\n", "  image_size: [640, 480]\n", "features:\n", "  ratio: 0.7\n",
                               "  max_features: '8000'\n", "robust:\n", "  seed: -1\n", "  seed: true\n",
                               "output:\n", "  formats: [opencv, json]\n", "  formats: *c\n", "a: &a [x, x, x]\n",
                               "b: &b [*a, *a, *a, *a]\n", "c: [*b, *b, *b, *b, *b]\n", "  K: [['1', 2]]\n",
                               "x: *nothing\n", "\t\n", "- 1\n", "{", "!!python/object:os.system\n", "%YAML:1.0\n",
                               "camera_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}\n",
                               "image_width: 640\n", "image_height: '480'\n", "cam0: {intrinsics: [1, 1, 1, 1]}\n",
                               "distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n"])


@settings(max_examples=150, **HYPOTHESIS)
@given(pieces=st.lists(YAML_PIECES, max_size=12), which=st.sampled_from(["config", "calibration"]))
@example(pieces=["version: 1\n", "rig:\n", "  calibration: c.yml\n", "a: &a [x, x, x]\n", "b: &b [*a, *a, *a, *a]\n"],
         which="config")
def test_fuzzed_yaml_gives_one_input_error_line_or_a_result(tmp_path_factory, pieces, which):
    d = tmp_path_factory.mktemp("fuzz")
    path = d / ("rig.yaml" if which == "config" else "calib.yaml")
    path.write_text("".join(pieces))
    try:
        (load_rig_config if which == "config" else lambda p: read_calibration(p, size=(640, 480)))(path)
    except InputError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc) and len(str(exc)) < 1000, str(exc)


ROW = st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-5, 2000).map(str),
                         st.sampled_from(["", "x", "1e999", "true", "#", '"1"'])), min_size=0, max_size=6)


@settings(max_examples=150, **HYPOTHESIS)
@given(header=st.sampled_from(["x_left,y_left,x_right,y_right\n", "x_left y_left x_right y_right\n", "", "# c\n"]),
       rows=st.lists(ROW, max_size=12), sep=st.sampled_from([",", " ", "\t"]),
       suffix=st.sampled_from([".csv", ".txt", ".npz", ""]))
def test_fuzzed_matches_files_give_one_input_error_line_or_matches(tmp_path_factory, header, rows, sep, suffix):
    path = tmp_path_factory.mktemp("fuzz") / f"m{suffix}"
    path.write_text(header + "".join(sep.join(r) + "\n" for r in rows))
    try:
        m = load_matches(path)
    except InputError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc), str(exc)
        return
    assert m.points_left.shape == m.points_right.shape and len(m.points_left) >= 5
    assert np.all(np.isfinite(m.points_left)) and np.all(np.isfinite(m.points_right))


# ---------------------------------------------------------------------------
# Valid input, failed estimate: exit 3 with result.json; repeated rows; one view twice


@pytest.fixture(scope="module")
def small_rig(tmp_path_factory):
    return make_rig(tmp_path_factory.mktemp("rig"), 2)


def test_a_uniform_grey_image_is_a_failed_estimate_exit_3(small_rig, tmp_path):
    import cv2

    grey = tmp_path / "grey.png"
    cv2.imwrite(str(grey), np.full((240, 320), 128, np.uint8))
    out = tmp_path / "run"
    r = run("pair", grey, small_rig / "right" / "p00.png", "--intrinsics", small_rig / "intrinsics.yml", "--out", out)
    line = one_error_line(r, ExitCode.ESTIMATE_FAILED)
    assert line.startswith("stereo-ro: too_few_matches: no features found in ") and str(grey) in line, line
    record = json.loads((out / "result.json").read_text())
    assert record["status"] == "too_few_matches" and not record["ok"] and record["features"]["keypoints"][0] == 0
    assert "extrinsics.yml" not in record["files"] and not (out / "extrinsics.yml").exists()


def test_the_same_image_twice_is_identical_views_exit_3(small_rig, tmp_path):
    left = small_rig / "left" / "p00.png"
    out = tmp_path / "run"
    r = run("pair", left, left, "--intrinsics", small_rig / "intrinsics.yml", "--out", out, "--max-features", 1500)
    assert one_error_line(r, ExitCode.ESTIMATE_FAILED).startswith("stereo-ro: identical_views: ")
    record = json.loads((out / "result.json").read_text())
    assert record["status"] == "identical_views" and record["t"] == [None, None, None]
    assert not (out / "extrinsics.yml").exists()


def test_repeated_match_rows_are_dropped_counted_and_change_nothing(tmp_path):
    from stereo_ro.camera import Camera
    from stereo_ro.features import Matches, save_matches
    from stereo_ro.io import write_intrinsics
    from stereo_ro.scene import make_scene

    s = make_scene("general", n=80, sigma_px=1.0, rng=5)
    cam_l, cam_r = Camera(s.K_left, np.zeros(5), s.size_left), Camera(s.K_right, np.zeros(5), s.size_right)
    write_intrinsics(tmp_path / "i.yml", cam_l, cam_r)
    save_matches(tmp_path / "once.csv", Matches(s.pixels_left, s.pixels_right, np.zeros(80)))
    rep = np.repeat(np.arange(80), 10)  # every row ten times (sigmas would shrink by sqrt(10))
    save_matches(tmp_path / "ten.csv", Matches(s.pixels_left[rep], s.pixels_right[rep], np.zeros(800)))
    records = []
    for name in ("once", "ten"):
        r = run("solve", tmp_path / f"{name}.csv", "--intrinsics", tmp_path / "i.yml", "--out", tmp_path / name, "-q")
        assert r.exit_code == 0, r.stderr
        records.append(json.loads((tmp_path / name / "result.json").read_text()))
    once, ten = records
    assert once["repeated_matches_dropped"] == 0 and ten["repeated_matches_dropped"] == 720
    assert ten["matches"] == once["matches"] == 80 and any("720 repeated match rows dropped" in w for w in ten["warnings"])
    assert ten["rotation_sigma_deg"] == once["rotation_sigma_deg"] and ten["R"] == once["R"]


# ---------------------------------------------------------------------------
# Never lose or mix results: the output lock, the resume fingerprint, nothing empty left

from stereo_ro.runstate import OutputLock  # noqa: E402


def test_a_second_run_on_a_locked_folder_refuses_at_once_naming_the_holder(small_rig, tmp_path):
    out = tmp_path / "cal"
    with OutputLock(out, what="the test's holder"):
        r = run("calibrate", small_rig / "rig.yaml", "--out", out)
        line = one_error_line(r)
        assert f"in use by another run (pid {os.getpid()} on " in line and "the test's holder" in line, line
        assert not out.exists()
        proc = _cli("sequence", small_rig / "left", "--intrinsics", small_rig / "intrinsics.yml", "--out", out)
        _, stderr = proc.communicate(timeout=120)  # another process: the same refusal
        assert proc.returncode == 2 and "in use by another run" in stderr.decode(), stderr
    assert not hidden(out)  # the lock file goes with its holder
    # The OS releases the lock of a holder that dies: no stale lock to clear by hand.
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from stereo_ro.runstate import OutputLock; "
                               f"OutputLock({str(out)!r}).acquire(); print('held', flush=True); time.sleep(600)"],
                              stdout=subprocess.PIPE)
    try:
        assert holder.stdout.readline().strip() == b"held"
        with pytest.raises(InputError, match="in use by another run"):
            OutputLock(out).acquire()
    finally:
        holder.kill()
        holder.communicate()
    assert run("calibrate", small_rig / "rig.yaml", "--out", out, "-q").exit_code == 0
    assert not hidden(out)


def test_resume_refuses_other_options_inputs_and_commands(tmp_path):
    import shutil

    d = make_rig(tmp_path / "rig", 2)
    out = tmp_path / "cal"
    assert run("calibrate", d / "rig.yaml", "--out", out, "-q").exit_code == 0
    first = json.loads((out / "result.json").read_text())
    assert first["fingerprint"]["options"]["features"]["max_features"] == 1500
    assert "jobs" not in json.dumps(first["fingerprint"])
    pair_fp = json.loads((out / "pairs" / "p00" / "result.json").read_text())["fingerprint"]
    assert pair_fp["command"] == "calibrate" and len(pair_fp["inputs"]["left"]) == 64

    other = d / "rig_other.yaml"  # another option: the finished run and its pairs are not this run's
    other.write_text((d / "rig.yaml").read_text().replace("1500", "1400"))
    line = one_error_line(run("calibrate", other, "--out", out, "--resume"))
    assert "--resume refused" in line and "options.features" in line, line
    (out / "result.json").unlink()  # an interrupted run: the pairs are checked one by one
    line = one_error_line(run("calibrate", other, "--out", out, "--resume"))
    assert "2 finished pair(s)" in line and "p00: options.features" in line, line

    right = d / "right" / "p01.png"  # another image content under the same name
    data = right.read_bytes()
    shutil.copy(d / "right" / "p00.png", right)
    line = one_error_line(run("calibrate", d / "rig.yaml", "--out", out, "--resume"))
    assert "1 finished pair(s)" in line and "p01: inputs.right" in line, line
    r = run("calibrate", d / "rig.yaml", "--out", out, "--resume", "--overwrite", "-q")
    assert r.exit_code in (0, 3), r.stderr
    assert [p["resumed"] for p in json.loads((out / "result.json").read_text())["pairs"]] == [True, False]
    right.write_bytes(data)

    seq = tmp_path / "seq"  # another command's folder
    assert run("sequence", d / "left", "--intrinsics", d / "intrinsics.yml", "--out", seq, "-q").exit_code == 0
    line = one_error_line(run("calibrate", d / "rig.yaml", "--out", seq, "--resume"))
    assert "another command" in line, line
    (seq / "result.json").unlink()  # its pairs are not this run's: never mixed in
    line = one_error_line(run("calibrate", d / "rig.yaml", "--out", seq, "--resume"))
    assert "not pairs of this run" in line and "p00_p01" in line, line


def test_a_run_that_fails_everywhere_leaves_no_empty_folder(tmp_path):
    d = make_rig(tmp_path / "rig", 2)
    for p in (d / "left").iterdir():
        p.write_bytes(b"not an image")
    out = tmp_path / "cal"
    line = one_error_line(run("calibrate", d / "rig.yaml", "--out", out))
    assert "not an image OpenCV can read" in line, line
    assert not out.exists() and not hidden(out), hidden(out)


def test_a_reduced_rectified_preview_keeps_the_full_size_vertical_disparities():
    """The report rectifies a large pair straight into a small preview (rectify_pair(size=...)); the
    rescale is uniform, so its vertical disparities over the scale are the full-size ones."""
    from stereo_ro.camera import Camera
    from stereo_ro.rectify import rectify_pair
    from stereo_ro.scene import make_scene

    s = make_scene("general", n=200, sigma_px=1.0, rng=2)
    cl, cr = Camera(s.K_left, np.zeros(5), s.size_left), Camera(s.K_right, np.zeros(5), s.size_right)
    images = [np.zeros(c.size[::-1], np.uint8) for c in (cl, cr)]
    args = (images[0], images[1], cl, cr, s.R_right_from_left, s.t_right_from_left)
    full = rectify_pair(*args, points_left=s.pixels_left, points_right=s.pixels_right).quality
    w0, h0 = cl.size
    size = (w0 // 4, int(round(h0 / 4)))
    shrink = min(size[0] / w0, size[1] / h0)
    small = rectify_pair(*args, points_left=s.pixels_left, points_right=s.pixels_right, size=size).quality
    assert full["n"] == small["n"] == 200 and full["median_px"] > 0.1  # the image noise shows
    for k in ("median_px", "p95_px", "max_px"):
        assert small[k] / shrink == pytest.approx(full[k], rel=1e-9)


@pytest.fixture(scope="module")
def synthetic_intrinsics(tmp_path_factory):
    from stereo_ro.camera import Camera
    from stereo_ro.io import write_intrinsics
    from stereo_ro.scene import make_scene

    d = tmp_path_factory.mktemp("intrinsics")
    s = make_scene("general", n=40, sigma_px=1.0, rng=11)
    write_intrinsics(d / "i.yml", Camera(s.K_left, np.zeros(5), s.size_left), Camera(s.K_right, np.zeros(5),
                                                                                         s.size_right))
    return d / "i.yml", s


@settings(max_examples=25, **HYPOTHESIS)
@given(rows=st.lists(ROW, max_size=10), keep=st.integers(0, 40), config=st.lists(YAML_PIECES, max_size=8))
def test_fuzzed_files_through_the_cli_never_exit_1_nor_print_a_traceback(synthetic_intrinsics, tmp_path_factory,
                                                                          rows, keep, config):
    intrinsics, s = synthetic_intrinsics
    d = tmp_path_factory.mktemp("cli")
    good = [f"{a:.6f},{b:.6f},{c:.6f},{e:.6f}" for (a, b), (c, e) in zip(s.pixels_left[:keep], s.pixels_right[:keep])]
    (d / "m.csv").write_text("x_left,y_left,x_right,y_right\n" + "".join(ln + "\n" for ln in good)
                             + "".join(",".join(r) + "\n" for r in rows))
    (d / "rig.yaml").write_text("".join(config))
    for args in (["solve", d / "m.csv", "--intrinsics", intrinsics, "--out", d / "out"],
                 ["calibrate", d / "rig.yaml", "--out", d / "cal"]):
        r = run(*args)
        assert r.exit_code in (0, 2, 3), (args, r.exit_code, r.stderr)
        assert "Traceback" not in r.stderr + r.output
        if r.exit_code:
            assert len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.parametrize("raised, code, text", [
    (KeyboardInterrupt, ExitCode.SIGINT, "stereo-ro: interrupted; nothing was written"),
    ("terminated", ExitCode.SIGTERM, "stereo-ro: terminated (SIGTERM); nothing was written"),
    (MemoryError, ExitCode.CUT_SHORT, "stereo-ro: error: out of memory"),
])
def test_pair_and_solve_interrupted_or_out_of_memory_say_so_without_resume(synthetic_intrinsics, tmp_path,
                                                                           monkeypatch, raised, code, text):
    import stereo_ro.pipeline as pipeline
    from stereo_ro.errors import Terminated

    intrinsics, s = synthetic_intrinsics
    matches = tmp_path / "m.csv"
    matches.write_text("x_left,y_left,x_right,y_right\n" + "".join(
        f"{a},{b},{c},{e}\n" for (a, b), (c, e) in zip(s.pixels_left, s.pixels_right)))
    exc = Terminated if raised == "terminated" else raised

    def stop(*args, **kwargs):
        raise exc()

    monkeypatch.setattr(pipeline, "estimate_from_pixels", stop)
    r = run("solve", matches, "--intrinsics", intrinsics, "--out", tmp_path / "out")
    assert one_error_line(r, code) == text and "--resume" not in r.stderr
    assert not (tmp_path / "out").exists()
