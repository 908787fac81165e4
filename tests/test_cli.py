"""The ``stereo-ro solve`` and ``stereo-ro pair`` commands, through click's CliRunner.

Exit codes: 0 success, 2 bad input (one line naming the file, nothing written), 3 a
degenerate estimate (result.json written with its status).
"""

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from stereo_ro.camera import Camera
from stereo_ro.cli import main
from stereo_ro.features import Matches, save_matches
from stereo_ro.geometry import direction_angle, exp_so3, rotation_angle
from stereo_ro.io import read_extrinsics, write_intrinsics
from stereo_ro.render import render_scene
from stereo_ro.scene import make_scene


def errors_deg(R, t, R_true, t_true):
    return (float(np.rad2deg(rotation_angle(np.asarray(R), R_true))),
            float(np.rad2deg(direction_angle(np.asarray(t), t_true))))


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def assert_one_line_error(result, name):
    assert result.exit_code == 2, (result.exit_code, result.output, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("stereo-ro: error: "), lines[0]
    assert str(name) in lines[0], lines[0]
    assert "Traceback" not in result.output


# ---------------------------------------------------------------------------
# Data


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """A general synthetic scene (1 px noise, undistorted cameras): matches CSV + intrinsics."""
    d = tmp_path_factory.mktemp("synthetic")
    s = make_scene("general", n=300, sigma_px=1.0, rng=7)
    cl = Camera(s.K_left, np.zeros(5), s.size_left)
    cr = Camera(s.K_right, np.zeros(5), s.size_right)
    write_intrinsics(d / "intrinsics.yml", cl, cr)
    save_matches(d / "matches.csv", Matches(s.pixels_left, s.pixels_right, np.zeros(len(s.pixels_left))))
    return d, s, (cl, cr)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A rendered pair of the default rig (two different distorted cameras) saved as PNGs."""
    d = tmp_path_factory.mktemp("rendered")
    scene = render_scene(seed=2)
    for name, img in zip(("left.png", "right.png"), scene.images):
        assert cv2.imwrite(str(d / name), img)
    write_intrinsics(d / "intrinsics.yml", *scene.cameras)
    return d, scene


# ---------------------------------------------------------------------------
# Success


def test_pair_on_a_rendered_pair(rendered, tmp_path):
    """SIFT on the rendered PNGs (lossless, so the same pixels as tests/test_end_to_end.py).

    Bounds: 5 of the result's own predicted standard deviations (from its noise estimate,
    SIFT is about 0.2-0.3 px here), and those sigmas must themselves be small (below 0.5
    degree), so the bound is a few tenths of a degree at most, not a loose one."""
    d, scene = rendered
    out = tmp_path / "run"
    r = run("pair", d / "left.png", d / "right.png", "--intrinsics", d / "intrinsics.yml", "--out", out,
            "--baseline-mm", 400)
    assert r.exit_code == 0, (r.output, r.stderr)
    assert (out / "extrinsics.yml").is_file() and (out / "result.json").is_file()
    res = json.loads((out / "result.json").read_text())
    assert res["status"] == "ok", res["message"]
    for key in ("message", "R", "t", "q", "inliers", "rms_px", "rotation_sigma_deg", "baseline_sigma_deg",
                "sigma_px", "opencv", "timings", "versions"):
        assert key in res, key
    R_true, t_true = scene.relative_pose(0, 1)
    rot, base = errors_deg(res["R"], res["t"], R_true, t_true)
    assert res["rotation_sigma_deg"] < 0.5 and res["baseline_sigma_deg"] < 0.5
    assert rot < 5 * res["rotation_sigma_deg"], (rot, res["rotation_sigma_deg"])
    assert base < 5 * res["baseline_sigma_deg"], (base, res["baseline_sigma_deg"])
    assert res["inliers"] >= 100 and 0.1 < res["sigma_px"] < 0.5
    assert res["opencv"]["ok"], res["opencv"]
    assert res["opencv"]["rotation_angle_deg"] < 1.0  # the two solvers agree on good matches
    assert res["versions"]["opencv"] == cv2.__version__
    ext = read_extrinsics(out / "extrinsics.yml")
    assert ext.T_units == "mm" and abs(np.linalg.norm(ext.T) - 400) < 1e-6
    np.testing.assert_allclose(ext.R, res["R"], atol=1e-9)
    assert "status: ok" in r.output


def test_solve_on_a_matches_csv(synthetic, tmp_path):
    """Synthetic matches with 1 px noise: the pose within 5 predicted sigmas of the truth
    (the sigmas are the solver's covariance with its own noise estimate, which must find
    the 1 px it was given)."""
    d, s, _ = synthetic
    out = tmp_path / "run"
    r = run("solve", d / "matches.csv", "--intrinsics", d / "intrinsics.yml", "--out", out)
    assert r.exit_code == 0, (r.output, r.stderr)
    res = json.loads((out / "result.json").read_text())
    assert res["status"] == "ok" and res["matches"] == 300 and res["inliers"] >= 290
    assert 0.8 < res["sigma_px"] < 1.2
    rot, base = errors_deg(res["R"], res["t"], s.R_right_from_left, s.t_right_from_left)
    assert rot < 5 * res["rotation_sigma_deg"], (rot, res["rotation_sigma_deg"])
    assert base < 5 * res["baseline_sigma_deg"], (base, res["baseline_sigma_deg"])
    assert abs(np.linalg.norm(res["t"]) - 1) < 1e-9 and res["q"][0] >= 0
    assert read_extrinsics(out / "extrinsics.yml").T_units == "unit"


def test_quiet_prints_nothing_and_help_has_an_example(synthetic, tmp_path):
    d, _, _ = synthetic
    r = run("solve", d / "matches.csv", "--intrinsics", d / "intrinsics.yml", "--out", tmp_path / "q", "-q")
    assert r.exit_code == 0 and r.output == ""
    for cmd in ("solve", "pair"):
        h = run(cmd, "--help")
        assert h.exit_code == 0 and f"stereo-ro {cmd} " in h.output and "Example" in h.output


# ---------------------------------------------------------------------------
# Bad input: exit 2, one line naming the file, no output folder


def test_missing_matches_file(synthetic, tmp_path):
    d, _, _ = synthetic
    out = tmp_path / "run"
    r = run("solve", tmp_path / "nope.csv", "--intrinsics", d / "intrinsics.yml", "--out", out)
    assert_one_line_error(r, tmp_path / "nope.csv")
    assert not out.exists()


def test_missing_intrinsics_file(synthetic, tmp_path):
    d, _, _ = synthetic
    out = tmp_path / "run"
    r = run("solve", d / "matches.csv", "--intrinsics", tmp_path / "none.yml", "--out", out)
    assert_one_line_error(r, tmp_path / "none.yml")
    assert not out.exists()


def test_missing_image(rendered, tmp_path):
    d, _ = rendered
    out = tmp_path / "run"
    r = run("pair", d / "left.png", tmp_path / "gone.png", "--intrinsics", d / "intrinsics.yml", "--out", out)
    assert_one_line_error(r, tmp_path / "gone.png")
    assert not out.exists()


def test_malformed_matches(synthetic, tmp_path):
    d, _, _ = synthetic
    bad = tmp_path / "bad.csv"
    bad.write_text("x_left,y_left,x_right,y_right\n1,2,3,4\n5,6,seven,8\n")
    out = tmp_path / "run"
    r = run("solve", bad, "--intrinsics", d / "intrinsics.yml", "--out", out)
    assert_one_line_error(r, bad)
    assert "line 3" in r.stderr
    assert not out.exists()


def test_fewer_than_five_matches(synthetic, tmp_path):
    d, s, _ = synthetic
    few = tmp_path / "few.csv"
    save_matches(few, Matches(s.pixels_left[:4], s.pixels_right[:4], np.zeros(4)))
    out = tmp_path / "run"
    r = run("solve", few, "--intrinsics", d / "intrinsics.yml", "--out", out)
    assert_one_line_error(r, few)
    assert not out.exists()


def test_verbose_shows_the_traceback(synthetic, tmp_path):
    d, _, _ = synthetic
    r = run("solve", tmp_path / "nope.csv", "--intrinsics", d / "intrinsics.yml", "--out", tmp_path / "o", "-v")
    assert r.exit_code == 2 and "Traceback" in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("stereo-ro: error: ")


def test_existing_output_needs_overwrite(synthetic, tmp_path):
    d, _, _ = synthetic
    out = tmp_path / "run"
    args = ("solve", d / "matches.csv", "--intrinsics", d / "intrinsics.yml", "--out", out)
    assert run(*args).exit_code == 0
    before = (out / "result.json").read_text()
    r = run(*args)
    assert_one_line_error(r, out)
    assert (out / "result.json").read_text() == before  # untouched
    r = run(*args, "--overwrite", "--seed", 1)
    assert r.exit_code == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["extrinsics.yml", "matches.npz", "report.html",
                                                     "result.json"]  # no temporary left


# ---------------------------------------------------------------------------
# Degenerate: exit 3, result.json written


def test_pure_rotation_exits_3_and_writes_the_status(synthetic, tmp_path):
    """Right pixels = K R K^-1 left pixels + 0.5 px noise: no baseline can be determined."""
    d, _, (cl, _) = synthetic
    rng = np.random.default_rng(3)
    pl = rng.uniform([50, 50], [1230, 910], size=(300, 2))
    R = exp_so3(np.deg2rad([2.0, -3.0, 1.0]))
    h = (cl.K @ R @ np.linalg.inv(cl.K) @ np.c_[pl, np.ones(len(pl))].T).T
    pr = h[:, :2] / h[:, 2:] + rng.normal(0, 0.5, size=(300, 2))
    path = tmp_path / "rotation.csv"
    save_matches(path, Matches(pl, pr, np.zeros(len(pl))))
    out = tmp_path / "run"
    # Same camera on both sides: a single-camera calibration (camera_matrix) would do too.
    r = run("solve", path, "--intrinsics", d / "intrinsics.yml", "--out", out)
    assert r.exit_code == 3, (r.exit_code, r.output, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pure_rotation" in lines[0], r.stderr
    res = json.loads((out / "result.json").read_text())
    assert res["status"] == "pure_rotation" and not res["ok"]
    assert res["t"] == [None, None, None]  # no baseline (NaN in the library, null in JSON)
    assert not (out / "extrinsics.yml").exists()
    assert any("extrinsics.yml not written" in w for w in res["warnings"])
    assert errors_deg(res["R"], [1, 0, 0], R, [1, 0, 0])[0] < 0.2


def test_an_opencv_error_is_recorded_not_raised(synthetic, tmp_path, monkeypatch):
    import stereo_ro.opencv_ref

    def boom(*args, **kwargs):
        raise cv2.error("solvePoly: assertion failed")

    monkeypatch.setattr(stereo_ro.opencv_ref, "opencv_relative_pose", boom)
    d, _, _ = synthetic
    out = tmp_path / "run"
    r = run("solve", d / "matches.csv", "--intrinsics", d / "intrinsics.yml", "--out", out)
    assert r.exit_code == 0, r.stderr
    res = json.loads((out / "result.json").read_text())
    assert res["status"] == "ok" and res["opencv"]["ok"] is False and "solvePoly" in res["opencv"]["error"]


def test_demo_synthetic_still_works():
    res = CliRunner().invoke(main, ["demo", "--synthetic", "--n", "100"])
    assert res.exit_code == 0, res.output
    assert "rotation error" in res.output


@pytest.mark.parametrize("text, mm", [("120mm", 120.0), ("12 cm", 120.0), ("0.12m", 120.0), ("1in", 25.4)])
def test_baseline_with_units(synthetic, tmp_path, text, mm):
    d, _, _ = synthetic
    out = tmp_path / "b"
    r = run("solve", d / "matches.csv", "--intrinsics", d / "intrinsics.yml", "--out", out, "--baseline", text, "-q")
    assert r.exit_code == 0, r.stderr
    ext = read_extrinsics(out / "extrinsics.yml")
    assert ext.T_units == "mm" and abs(np.linalg.norm(ext.T) - mm) < 1e-9 * mm


@pytest.mark.parametrize("args, message", [
    (("--baseline", "120"), "expected a length with a unit"),
    (("--baseline", "-3mm"), "expected a positive length"),
    (("--baseline", "3 furlongs"), "expected a length with a unit"),
    (("--baseline", "1m", "--baseline-mm", "1000"), "not both"),
])
def test_bad_baseline_is_a_usage_error(synthetic, tmp_path, args, message):
    d, _, _ = synthetic
    r = run("solve", d / "matches.csv", "--intrinsics", d / "intrinsics.yml", "--out", tmp_path / "b", *args)
    assert r.exit_code == 2 and message in r.stderr
    assert not (tmp_path / "b").exists()


def test_pair_detector_and_feature_options(rendered, tmp_path):
    """--detector and --max-features reach the matcher (recorded in result.json)."""
    d, scene = rendered
    out = tmp_path / "orb"
    r = run("pair", d / "left.png", d / "right.png", "--intrinsics", d / "intrinsics.yml", "--out", out,
            "--detector", "orb", "--max-features", 3000, "-q")
    assert r.exit_code == 0, r.stderr
    res = json.loads((out / "result.json").read_text())
    assert res["features"]["detector"] == "orb"
    assert max(res["features"]["keypoints"]) <= 3000
    R_true, t_true = scene.relative_pose(0, 1)
    rot, _ = errors_deg(res["R"], res["t"], R_true, t_true)
    assert rot < 5 * res["rotation_sigma_deg"]
    assert sorted(p.name for p in out.iterdir()) == ["extrinsics.yml", "matches.npz", "report.html", "result.json"]
    r = run("pair", d / "left.png", d / "right.png", "--intrinsics", d / "intrinsics.yml", "--out", tmp_path / "x",
            "--detector", "nonsense")
    assert r.exit_code == 2 and "nonsense" in r.stderr and r.stderr.count("\n") == 1


def test_every_command_has_help_with_an_example():
    for cmd in ("calibrate", "pair", "sequence", "solve", "demo"):
        h = run(cmd, "--help")
        assert h.exit_code == 0 and "Example" in h.output and f"stereo-ro {cmd}" in h.output, cmd
