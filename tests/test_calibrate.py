"""``stereo-ro calibrate`` and ``stereo-ro sequence``: library and command line, end to end."""

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from shared_data import CHESSBOARD, KITTI, needs_chessboard, needs_kitti
from stereo_ro.calibrate import calibrate_rig
from stereo_ro.cli import main
from stereo_ro.demo import sample_data_dir
from stereo_ro.geometry import direction_angle, rotation_angle

SAMPLE = sample_data_dir()


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def truth():
    t = json.loads((SAMPLE / "truth.json").read_text())
    return np.asarray(t["R"]), np.asarray(t["t_m"]), t


def errors_deg(record, R_true, t_true):
    return (np.rad2deg(rotation_angle(np.asarray(record["R"]), R_true)),
            np.rad2deg(direction_angle(np.asarray(record["t"]), t_true)))


@pytest.fixture(scope="module")
def sample_run(tmp_path_factory):
    """The sample rig calibrated once, single process (shared by the tests below)."""
    out = tmp_path_factory.mktemp("cal") / "run"
    r = run("calibrate", SAMPLE / "rig.yaml", "--out", out)
    assert r.exit_code == 0, r.output + r.stderr
    return out, r


def test_calibrate_sample_rig_against_truth(sample_run):
    out, r = sample_run
    record = json.loads((out / "result.json").read_text())
    R_true, t_true, _ = truth()
    assert record["status"] == "ok" and record["pairs_used"] == ["pair_01", "pair_02", "pair_03"]
    rot, base = errors_deg(record, R_true, t_true)
    # Rendered SIFT matches carry a small systematic error (measured: 0.0035 deg / 0.085 deg with
    # predicted sigmas 0.005 / 0.035): within 5 predicted sigmas, which a wrong pose cannot meet.
    assert rot < 5 * record["rotation_sigma_deg"]
    assert base < 5 * record["baseline_sigma_deg"]
    # the pooled pose is better determined than any single pair's
    assert record["rotation_sigma_deg"] < min(p["rotation_sigma_deg"] for p in record["pairs"])
    assert sorted(record["files"]) == ["calibration.json", "extrinsics.yml", "report.html", "result.json"]
    for name in record["files"] + ["pairs/pair_01/result.json", "pairs/pair_01/matches.npz"]:
        assert (out / name).is_file()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary left
    assert record["opencv"]["ok"] and record["opencv"]["rotation_angle_deg"] < 0.5
    assert "pooled 3 of 3 pairs" in r.output and "written:" in r.output


def test_calibrate_writes_metric_extrinsics(sample_run):
    from stereo_ro.config import load_rig_config
    from stereo_ro.io import read_extrinsics

    out, _ = sample_run
    baseline_mm = load_rig_config(SAMPLE / "rig.yaml").baseline_mm
    ext = read_extrinsics(out / "extrinsics.yml")
    assert ext.T_units == "mm"
    assert abs(np.linalg.norm(ext.T) - baseline_mm) < 1e-9 * baseline_mm


def test_jobs_give_identical_results(sample_run, tmp_path):
    out1, _ = sample_run
    out2 = tmp_path / "j2"
    r = run("calibrate", SAMPLE / "rig.yaml", "--out", out2, "--jobs", 2)
    assert r.exit_code == 0, r.output + r.stderr
    a, b = (json.loads((o / "result.json").read_text()) for o in (out1, out2))
    assert a["R"] == b["R"] and a["t"] == b["t"] and a["pairs_used"] == b["pairs_used"]
    assert [p["R"] for p in a["pairs"]] == [p["R"] for p in b["pairs"]]


def test_existing_output_is_refused_then_resumed(sample_run, tmp_path):
    src, _ = sample_run
    out = tmp_path / "again"
    shutil.copytree(src, out)
    before = (out / "result.json").read_text()
    r = run("calibrate", SAMPLE / "rig.yaml", "--out", out)
    assert r.exit_code == 2
    assert r.stderr.strip().count("\n") == 0 and "already holds results" in r.stderr and "--resume" in r.stderr
    assert (out / "result.json").read_text() == before
    # an interrupted run: one pair and the pooled results missing
    shutil.rmtree(out / "pairs" / "pair_02")
    for f in ("result.json", "extrinsics.yml"):
        (out / f).unlink()
    r = run("calibrate", SAMPLE / "rig.yaml", "--out", out, "--resume")
    assert r.exit_code == 0, r.output + r.stderr
    record = json.loads((out / "result.json").read_text())
    assert [p["resumed"] for p in record["pairs"]] == [True, False, True]
    assert record["R"] == json.loads(before)["R"]  # the same results as the uninterrupted run


def test_overwrite_replaces_everything(sample_run, tmp_path):
    src, _ = sample_run
    out = tmp_path / "ow"
    shutil.copytree(src, out)
    (out / "pairs" / "stale_pair").mkdir()
    r = run("calibrate", SAMPLE / "rig.yaml", "--out", out, "--overwrite", "-q")
    assert r.exit_code == 0 and r.output == ""
    assert sorted(p.name for p in (out / "pairs").iterdir()) == ["pair_01", "pair_02", "pair_03"]


def make_rig(tmp_path, pairs=("pair_01", "pair_02"), extra=""):
    """A copy of the sample rig with only some pairs, for the error paths."""
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for p in pairs:
            shutil.copy(SAMPLE / side / f"{p}.png", tmp_path / side / f"{p}.png")
    shutil.copy(SAMPLE / "intrinsics.yml", tmp_path / "intrinsics.yml")
    (tmp_path / "rig.yaml").write_text("version: 1\nrig: {calibration: intrinsics.yml}\n"
                                       "images: {left: left, right: right}\n" + extra)
    return tmp_path / "rig.yaml"


def test_a_corrupt_pair_is_reported_and_left_out(tmp_path):
    cfg = make_rig(tmp_path)
    (tmp_path / "left" / "pair_02.png").write_bytes(b"not a png")
    (tmp_path / "right" / "lonely.png").write_bytes((SAMPLE / "right" / "pair_03.png").read_bytes())
    r = run("calibrate", cfg, "--out", tmp_path / "out")
    assert r.exit_code == 0, r.output + r.stderr
    record = json.loads((tmp_path / "out" / "result.json").read_text())
    assert record["pairs_used"] == ["pair_01"]
    bad = record["pairs"][1]
    assert bad["status"] == "input_error" and "pair_02.png: not an image OpenCV can read" in bad["message"]
    assert any("lonely.png" in w for w in record["warnings"]) and "lonely.png" in r.stderr
    assert "pair pair_02:" in r.stderr


def test_every_pair_bad_is_an_input_error(tmp_path):
    cfg = make_rig(tmp_path, pairs=("pair_01",))
    (tmp_path / "left" / "pair_01.png").write_bytes(b"")
    r = run("calibrate", cfg, "--out", tmp_path / "out")
    assert r.exit_code == 2
    assert r.stderr.startswith("stereo-ro: error: ") and "pair_01.png" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out" / "result.json").exists()


@pytest.mark.parametrize("text, message", [
    ("version: 1\nrig: {calibration: intrinsics.yml}\n", "images: required section missing"),
    ("version: 1\nrig: {calibration: intrinsics.yml}\nimages: {left: nowhere, right: right}\n", "no such folder"),
    ("version: 1\nrig: {calibration: missing.yml}\nimages: {left: left, right: right}\n", "missing.yml"),
    ("version: 1\nrig: {calibration: intrinsics.yml}\nimages: {left: left, right: right, pairing: frame_number}\n"
     "features: {detector: chessboard}\n", "no 9x6 chessboard found"),
])
def test_config_errors_exit_2(tmp_path, text, message):
    make_rig(tmp_path, pairs=("pair_01",))
    (tmp_path / "bad.yaml").write_text(text)
    r = run("calibrate", tmp_path / "bad.yaml", "--out", tmp_path / "out")
    assert r.exit_code == 2, r.output
    assert message in r.stderr and r.stderr.count("\n") == 1


def test_library_call_with_progress(tmp_path):
    cfg = make_rig(tmp_path)
    seen = []
    record = calibrate_rig(cfg, tmp_path / "out", progress=lambda o, done, total: seen.append((o.name, done, total)))
    assert seen == [("pair_01", 1, 2), ("pair_02", 2, 2)]
    assert record["status"] == "ok" and record["out_dir"] == str(tmp_path / "out")


def test_default_output_folder_is_beside_the_config(tmp_path):
    cfg = make_rig(tmp_path, pairs=("pair_01",))
    r = run("calibrate", cfg, "-q")
    assert r.exit_code == 0, r.stderr
    assert (tmp_path / "rig_ro" / "result.json").is_file()


def test_demo_runs_calibrate_on_the_sample_rig(tmp_path):
    out = tmp_path / "demo"
    r = CliRunner().invoke(main, ["demo", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "pooled: ok" in r.output and "report.html" in r.output
    record = json.loads((out / "result.json").read_text())
    R_true, t_true, _ = truth()
    rot, base = errors_deg(record, R_true, t_true)
    assert rot < 5 * record["rotation_sigma_deg"] and base < 5 * record["baseline_sigma_deg"]


# ---------------------------------------------------------------------------
# sequence


def test_sequence_on_the_sample_left_camera(tmp_path):
    """left/ of the sample rig is one camera at three placements: a sequence with known motion."""
    out = tmp_path / "seq"
    r = run("sequence", SAMPLE / "left", "--intrinsics", SAMPLE / "intrinsics.yml", "--out", out)
    assert r.exit_code == 0, r.output + r.stderr
    _, _, t = truth()
    poses = [(np.asarray(R), np.asarray(tt)) for R, tt in zip(t["left_poses"]["R"], t["left_poses"]["t_m"])]
    rows = json.loads((out / "sequence.json").read_text())["rows"]
    assert [(x["frame_a"], x["frame_b"]) for x in rows] == [("pair_01.png", "pair_02.png"),
                                                            ("pair_02.png", "pair_03.png")]
    for row, (a, b) in zip(rows, zip(poses, poses[1:])):
        R_ba = b[0] @ a[0].T
        t_ba = b[1] - R_ba @ a[1]
        R = _quat_to_matrix([row["qw"], row["qx"], row["qy"], row["qz"]])
        assert row["status"] in ("ok", "near_planar")
        assert np.rad2deg(rotation_angle(R, R_ba)) < 5 * row["rotation_sigma_deg"] + 0.02
        assert np.rad2deg(direction_angle(np.array([row["tx"], row["ty"], row["tz"]]), t_ba)) < \
            5 * row["baseline_sigma_deg"] + 0.2
        assert abs(row["rotation_deg"] - np.rad2deg(rotation_angle(R_ba, np.eye(3)))) < 0.1
    csv_lines = (out / "sequence.csv").read_text().splitlines()
    assert csv_lines[0].startswith("pair,frame_a,frame_b,status,rotation_deg,qw") and len(csv_lines) == 3
    assert (out / "report.html").is_file()


def _quat_to_matrix(q):
    from stereo_ro.quaternion import to_matrix

    return to_matrix(np.asarray(q, float))


def test_sequence_errors(tmp_path):
    (tmp_path / "one").mkdir()
    shutil.copy(SAMPLE / "left" / "pair_01.png", tmp_path / "one" / "a.png")
    r = run("sequence", tmp_path / "one", "--intrinsics", SAMPLE / "intrinsics.yml", "--out", tmp_path / "o")
    assert r.exit_code == 2 and "1 frame, need at least 2 for step 1" in r.stderr
    r = run("sequence", tmp_path / "none", "--intrinsics", SAMPLE / "intrinsics.yml", "--out", tmp_path / "o")
    assert r.exit_code == 2 and "no such folder" in r.stderr


# ---------------------------------------------------------------------------
# real data (skipped without ../shared)


@needs_chessboard
def test_calibrate_chessboard_rig_pooled_against_reference(tmp_path):
    from stereo_ro.io import read_calibration

    data = CHESSBOARD
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(f"""version: 1
rig: {{calibration: {data / 'reference_calibration.yml'}, image_size: [640, 512]}}
images: {{left: '{data / 'images' / 'left*.jpg'}', right: '{data / 'images' / 'right*.jpg'}', pairing: frame_number}}
features: {{detector: chessboard, pattern_size: [9, 6]}}
""")
    r = run("calibrate", cfg, "--out", tmp_path / "out", "--jobs", 2)
    assert r.exit_code == 0, r.output + r.stderr
    record = json.loads((tmp_path / "out" / "result.json").read_text())
    ref = read_calibration(data / "reference_calibration.yml", size=(640, 512))
    rot, base = errors_deg(record, ref.R, ref.T)
    # The README: the reference itself is uncertain by about 0.3 deg (rotation) and
    # 0.5-1 deg (baseline direction); measured 0.074 / 0.038 deg.
    assert rot < 0.3 and base < 0.5
    assert len(record["pairs"]) == 25 and len(record["pairs_used"]) >= 13


@needs_kitti
def test_sequence_on_kitti_against_ground_truth(tmp_path):
    from stereo_ro import Camera
    from stereo_ro.io import write_intrinsics

    data = KITTI
    gt = json.loads((data / "pairs_gt.json").read_text())
    frames = tmp_path / "frames"
    frames.mkdir()
    # frames 30..40, step 5: two pairs with ground truth (the first frames are harder for
    # everyone: OpenCV 0.58 deg and stereo_ro 0.58 deg on 0 -> 5, so they make a poor check)
    for k in range(30, 41):
        (frames / f"{k:06d}.png").symlink_to(data / "image_l" / f"{k:06d}.png")
    K = np.asarray(gt[0]["K"])
    write_intrinsics(tmp_path / "cam.yml", Camera(K, np.zeros(5), (1226, 370)), Camera(K, np.zeros(5), (1226, 370)))
    r = run("sequence", frames, "--intrinsics", tmp_path / "cam.yml", "--step", 5, "--out", tmp_path / "o",
            "--jobs", 2)
    assert r.exit_code == 0, r.output + r.stderr
    rows = json.loads((tmp_path / "o" / "sequence.json").read_text())["rows"]
    truth_by_pair = {(g["img1"].split("/")[-1], g["img2"].split("/")[-1]): g for g in gt}
    checked = 0
    for row in rows:
        g = truth_by_pair.get((row["frame_a"], row["frame_b"]))
        if g is None:
            continue
        R = _quat_to_matrix([row["qw"], row["qx"], row["qy"], row["qz"]])
        # README: OpenCV reaches 0.05-0.08 deg / 0.27-0.57 deg here; allow twice the worst.
        assert np.rad2deg(rotation_angle(R, np.asarray(g["R_21"]))) < 0.16
        assert np.rad2deg(direction_angle(np.array([row["tx"], row["ty"], row["tz"]]), np.asarray(g["t_21"]))) < 1.2
        checked += 1
    assert checked >= 1


def test_sequence_options_step_jobs_resume(tmp_path):
    out = tmp_path / "seq2"
    args = ("sequence", SAMPLE / "left", "--intrinsics", SAMPLE / "intrinsics.yml", "--out", out, "--step", 2,
            "--max-features", 3000, "-q")
    r = run(*args)
    assert r.exit_code == 0 and r.output == "", r.stderr
    rows = json.loads((out / "sequence.json").read_text())["rows"]
    assert [(x["frame_a"], x["frame_b"]) for x in rows] == [("pair_01.png", "pair_03.png")]
    assert run(*args).exit_code == 2  # existing results are refused
    r = run(*args, "--resume")
    assert r.exit_code == 0, r.stderr
    record = json.loads((out / "result.json").read_text())
    assert record["step"] == 2 and record["rows"] == rows  # resumed: the same table
    tables = []
    for jobs in (1, 2):
        r = run("sequence", SAMPLE / "left", "--intrinsics", SAMPLE / "intrinsics.yml", "--out", tmp_path / f"j{jobs}",
                "--jobs", jobs, "-q")
        assert r.exit_code == 0, r.stderr
        tables.append(json.loads((tmp_path / f"j{jobs}" / "sequence.json").read_text())["rows"])
    assert len(tables[0]) == 2 and tables[0] == tables[1]  # --jobs 2 gives the same table


def test_an_interrupted_overwrite_is_not_mistaken_for_a_complete_run(sample_run, tmp_path, monkeypatch):
    import stereo_ro.calibrate as calibrate_module

    src, _ = sample_run
    out = tmp_path / "ow2"
    shutil.copytree(src, out)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(calibrate_module, "run_pairs", interrupted)
    with pytest.raises(KeyboardInterrupt):
        calibrate_rig(SAMPLE / "rig.yaml", out, overwrite=True)
    assert not (out / "result.json").exists()  # the earlier run's marker is gone first
    assert (out / "pairs" / "pair_01" / "result.json").is_file()  # its pairs stay for --resume
    monkeypatch.undo()
    record = calibrate_rig(SAMPLE / "rig.yaml", out, resume=True)
    assert record["R"] == json.loads((src / "result.json").read_text())["R"]


def test_pooling_options_from_the_config(tmp_path):
    """pooling.flag_probability sets the test's threshold (chi-square(5) quantile) and
    pooling.max_flagged_fraction its cap: at p = 0.01 (threshold 0.55) consistent pairs fail
    it too, and the cap of one half keeps one of the two."""
    from scipy.stats import chi2

    cfg = make_rig(tmp_path, extra="pooling: {flag_probability: 0.01, max_flagged_fraction: 0.5}\n")
    record = calibrate_rig(cfg, tmp_path / "out")
    assert abs(record["flag_threshold_chi2"] - chi2.ppf(0.01, 5)) < 1e-9
    assert len(record["pairs_flagged"]) == 1 and len(record["pairs_used"]) == 1
    (tmp_path / "bad.yaml").write_text(cfg.read_text().replace("0.01", "1.5"))
    r = run("calibrate", tmp_path / "bad.yaml", "--out", tmp_path / "o2")
    assert r.exit_code == 2 and "pooling.flag_probability: expected a number in (0.0, 1.0)" in r.stderr
