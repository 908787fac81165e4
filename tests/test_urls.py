"""Input images as fsspec URLs (stereo_ro.urls): memory:// and file:// against the local run."""

import json
import sys
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from stereo_ro.calibrate import calibrate_rig
from stereo_ro.cli import main
from stereo_ro.demo import sample_data_dir
from stereo_ro.errors import InputError
from stereo_ro.features import load_image
from stereo_ro.inputs import image_size
from stereo_ro.pairing import pair_images
from stereo_ro.runstate import file_digest
from stereo_ro.urls import UrlPath, as_path, is_url

fsspec = pytest.importorskip("fsspec")

SAMPLE = sample_data_dir()


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def assert_one_line_error(result, *words):
    assert result.exit_code == 2, (result.exit_code, result.output, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("stereo-ro: error: "), lines[0]
    for w in words:
        assert str(w) in lines[0], lines[0]


@pytest.fixture
def memory():
    """A fresh folder of fsspec's in-process memory file system, removed afterwards."""
    fs = fsspec.filesystem("memory")
    root = "/stereo_ro_test"
    if fs.exists(root):
        fs.rm(root, recursive=True)
    yield fs, root
    if fs.exists(root):
        fs.rm(root, recursive=True)


def copy_sample_images(fs, root):
    for side in ("left", "right"):
        for f in sorted((SAMPLE / side).iterdir()):
            fs.pipe(f"{root}/{side}/{f.name}", f.read_bytes())


def rig_config(folder, left, right):
    """The sample rig.yaml with its images at ``left``/``right``, its calibration beside it."""
    cfg = yaml.safe_load((SAMPLE / "rig.yaml").read_text())
    cfg["rig"]["calibration"] = str(SAMPLE / "intrinsics.yml")
    cfg["images"]["left"], cfg["images"]["right"] = left, right
    path = folder / "rig.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "run"
    calibrate_rig(SAMPLE / "rig.yaml", out)
    return json.loads((out / "result.json").read_text())


def same_poses(a, b):
    assert a["status"] == b["status"] == "ok"
    assert a["R"] == b["R"] and a["t"] == b["t"] and a["pairs_used"] == b["pairs_used"]
    assert [p["R"] for p in a["pairs"]] == [p["R"] for p in b["pairs"]]
    assert [p["t"] for p in a["pairs"]] == [p["t"] for p in b["pairs"]]
    # The fingerprint is of the images' bytes, not of where they are.
    assert a["fingerprint"]["inputs"] == b["fingerprint"]["inputs"]


def test_what_is_a_url():
    for url in ("memory://a/b.png", "file:///tmp/x", "s3://bucket/k", "gcs+x://y"):
        assert is_url(url) and isinstance(as_path(url), UrlPath), url
    for local in ("/tmp/x.png", "rel/x.png", "C:\\images\\x.png", "C://images/x.png", "memory:/x",
                  Path("memory://x")):
        assert not is_url(local) and isinstance(as_path(local), Path), local
    p = UrlPath("memory://rig/left/pair_01.png")
    assert (p.name, p.stem, p.suffix) == ("pair_01.png", "pair_01", ".png")
    assert str(p.parent) == "memory://rig/left" and str(p.parent / "x.png") == "memory://rig/left/x.png"


def test_memory_rig_gives_the_local_poses(memory, local_run, tmp_path):
    fs, root = memory
    copy_sample_images(fs, root)
    cfg = rig_config(tmp_path, f"memory:/{root}/left", f"memory:/{root}/right")
    calibrate_rig(cfg, tmp_path / "run")  # one process: the memory file system is this process's
    res = json.loads((tmp_path / "run" / "result.json").read_text())
    same_poses(res, local_run)
    assert res["pairs"][0]["left"].startswith("memory://")


def test_file_url_rig_on_worker_processes_gives_the_local_poses(local_run, tmp_path):
    cfg = rig_config(tmp_path, (SAMPLE / "left").as_uri(), (SAMPLE / "right").as_uri())
    r = run("calibrate", cfg, "--out", tmp_path / "run", "--jobs", 2)
    assert r.exit_code == 0, r.output + r.stderr
    same_poses(json.loads((tmp_path / "run" / "result.json").read_text()), local_run)


def test_reading_pairing_and_digests_match_the_local_files(memory):
    fs, root = memory
    copy_sample_images(fs, root)
    local = SAMPLE / "left" / "pair_01.png"
    for url in (f"memory:/{root}/left/pair_01.png", local.as_uri()):
        assert file_digest(url) == file_digest(local)
        assert image_size(url) == image_size(local)
        assert (load_image(url) == load_image(local)).all()
    by_glob = pair_images(f"memory:/{root}/left/*.png", f"memory:/{root}/right/pair_0[1-3].png", "frame_number")
    assert [p.name for p in by_glob.pairs] == ["01", "02", "03"]
    assert all(str(p.left).startswith("memory://") for p in by_glob.pairs)
    fs.pipe(f"{root}/one/a_left.png", b"x")
    fs.pipe(f"{root}/one/a_right.png", b"x")
    fs.pipe(f"{root}/one/notes.txt", b"x")
    assert [p.name for p in pair_images(f"memory:/{root}/one").pairs] == ["a"]  # auto: suffix
    fs.pipe(f"{root}/sub/left/1.png", b"x")
    fs.pipe(f"{root}/sub/right/1.png", b"x")
    assert pair_images(f"memory:/{root}/sub").rule == "subfolders"


def test_missing_url_folder_and_file_are_input_errors(memory):
    _, root = memory
    with pytest.raises(InputError, match=f"memory:/{root}/nope: no such folder"):
        pair_images(f"memory:/{root}/nope", f"memory:/{root}/nope2")
    with pytest.raises(InputError, match="no such file"):
        load_image(f"memory:/{root}/gone.png")
    with pytest.raises(InputError, match="cannot read the file"):
        file_digest(f"memory:/{root}/gone.png")


def test_missing_url_image_is_one_line_exit_2(memory, tmp_path):
    _, root = memory
    gone = f"memory:/{root}/gone_left.png"
    r = run("pair", gone, f"memory:/{root}/gone_right.png", "--intrinsics", SAMPLE / "intrinsics.yml",
            "--out", tmp_path / "run")
    assert_one_line_error(r, gone, "no such file")
    assert not (tmp_path / "run").exists()


def test_unknown_protocol_is_one_line_exit_2(tmp_path):
    cfg = rig_config(tmp_path, "nosuchproto://rig/left", "nosuchproto://rig/right")
    assert_one_line_error(run("calibrate", cfg, "--out", tmp_path / "run"), "nosuchproto://rig/left")


def test_a_url_without_fsspec_is_one_line_exit_2(monkeypatch, memory, tmp_path):
    fs, root = memory
    copy_sample_images(fs, root)
    for name in [m for m in sys.modules if m == "fsspec" or m.startswith("fsspec.")]:
        monkeypatch.setitem(sys.modules, name, None)  # None in sys.modules: the import fails
    cfg = rig_config(tmp_path, f"memory:/{root}/left", f"memory:/{root}/right")
    assert_one_line_error(run("calibrate", cfg, "--out", tmp_path / "run"), f"memory:/{root}/left", "fsspec")
    # Local paths need no fsspec.
    assert len(pair_images(SAMPLE / "left", SAMPLE / "right")) == len(list((SAMPLE / "left").iterdir()))


def test_url_inputs_write_their_default_output_in_the_current_folder(memory, tmp_path, monkeypatch):
    """Outputs are local: ``pair``/``sequence`` on URLs default to ``<name>_ro`` here, never to a
    folder named after the URL's scheme."""
    fs, root = memory
    copy_sample_images(fs, root)
    monkeypatch.chdir(tmp_path)
    r = run("sequence", f"memory:/{root}/left", "--intrinsics", SAMPLE / "intrinsics.yml")
    assert r.exit_code == 0, r.output + r.stderr
    rows = json.loads((tmp_path / "left_ro" / "sequence.json").read_text())["rows"]
    assert [(x["frame_a"], x["frame_b"]) for x in rows] == [("pair_01.png", "pair_02.png"),
                                                            ("pair_02.png", "pair_03.png")]
    r = run("pair", f"memory:/{root}/left/pair_01.png", f"memory:/{root}/right/pair_01.png",
            "--intrinsics", SAMPLE / "intrinsics.yml")
    assert r.exit_code in (0, 3), r.output + r.stderr  # the pose may be degenerate; the folder is the point
    assert (tmp_path / "pair_01_ro" / "result.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["left_ro", "pair_01_ro"]
