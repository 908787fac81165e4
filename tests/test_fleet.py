"""Many rigs at once (stereo_ro.fleet): one folder per rig, one summary table, the worst rig's exit."""

import csv
import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

from stereo_ro.calibrate import calibrate_rig
from stereo_ro.cli import main
from stereo_ro.demo import sample_data_dir
from stereo_ro.errors import InputError
from stereo_ro.fleet import drift, load_fleet
from stereo_ro.geometry import exp_so3
from stereo_ro.io import read_extrinsics, write_extrinsics

SAMPLE = sample_data_dir()


def rig_yaml(folder, name):
    """A rig configuration of the sample rig with absolute paths."""
    text = (f"version: 1\nrig: {{calibration: {SAMPLE / 'intrinsics.yml'}, baseline_mm: 403.6}}\n"
            f"images: {{left: {SAMPLE / 'left'}, right: {SAMPLE / 'right'}, pairing: same_names}}\n")
    path = folder / f"{name}.yaml"
    path.write_text(text)
    return path


def test_drift_and_its_significance_against_a_previous_file(tmp_path):
    """A known rotation offset under known covariances: chi-square |omega|^2 / (s_new^2 + s_prev^2)."""
    from stereo_ro.camera import Camera

    cam = Camera(np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), [], (640, 480))
    R0, t0 = exp_so3(np.array([0.02, -0.01, 0.03])), np.array([-1.0, 0.05, 0.02])
    s_prev, s_new = 2e-4, 1e-4
    write_extrinsics(tmp_path / "prev.yml", SimpleNamespace(R=R0, t=t0 / np.linalg.norm(t0),
                                                            covariance=np.eye(5) * s_prev ** 2), cam, cam)
    prev = read_extrinsics(tmp_path / "prev.yml")
    omega = np.array([3e-4, -2e-4, 1e-4])
    d = drift(exp_so3(omega) @ R0, t0, np.eye(5) * s_new ** 2, prev)
    assert d["rotation_deg"] == pytest.approx(np.rad2deg(np.linalg.norm(omega)), rel=1e-9)
    assert d["baseline_deg"] < 1e-9
    assert d["chi2"] == pytest.approx(omega @ omega / (s_prev ** 2 + s_new ** 2), rel=1e-6)
    assert 0 < d["p_value"] < 1
    # A previous file without a covariance: the drift, no significance.
    write_extrinsics(tmp_path / "plain.yml", (R0, t0), cam, cam)
    d = drift(R0, t0, np.eye(5) * s_new ** 2, read_extrinsics(tmp_path / "plain.yml"))
    assert d["rotation_deg"] < 1e-6 and d["chi2"] is None and d["p_value"] is None


def test_fleet_file_entries_and_errors(tmp_path):
    f = tmp_path / "fleet.yaml"
    f.write_text("version: 1\nfleet:\n  - rigs/a.yaml\n  - {config: rigs/b.yaml, previous: prev/b.yml}\n")
    assert load_fleet(f) == [(tmp_path / "rigs/a.yaml", None), (tmp_path / "rigs/b.yaml", tmp_path / "prev/b.yml")]
    f.write_text("version: 1\nfleet:\n  - {conf: a.yaml}\n")
    with pytest.raises(InputError, match=r"fleet.yaml: fleet\[0\]: expected"):
        load_fleet(f)
    f.write_text("version: 2\nfleet: [a.yaml]\n")
    with pytest.raises(InputError, match="expected a fleet file"):
        load_fleet(f)


@pytest.fixture(scope="module")
def one_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("fleet")
    out = root / "single"
    calibrate_rig(rig_yaml(root, "base"), out)
    return out


def test_two_rigs_one_table_drift_and_the_worst_exit(one_run, tmp_path):
    rigs = tmp_path / "rigs"
    rigs.mkdir()
    good, other = rig_yaml(rigs, "car01"), rig_yaml(rigs, "car02")
    bad = rigs / "car03.yaml"
    bad.write_text("version: 1\nrig: {calibration: missing.yml}\nimages: {left: nowhere}\n")
    out = tmp_path / "today"
    for name in ("car01", "car02"):  # their pairs already solved (--resume reads them)
        shutil.copytree(one_run, out / name)
    previous = tmp_path / "yesterday" / "car01"
    previous.mkdir(parents=True)
    shutil.copy(one_run / "extrinsics.yml", previous / "extrinsics.yml")

    r = CliRunner().invoke(main, ["calibrate", str(good), str(other), str(bad), "--out", str(out), "--previous",
                                  str(tmp_path / "yesterday"), "--resume"])
    assert r.exit_code == 2, r.output + r.stderr  # the worst rig: bad input
    assert "car03" in r.stderr and r.stderr.count("\n") == 1
    rows = list(csv.DictReader((out / "fleet.csv").open()))
    assert [x["rig"] for x in rows] == ["car01", "car02", "car03"]
    assert [x["status"] for x in rows] == ["ok", "ok", "input_error"]
    assert [x["exit"] for x in rows] == ["0", "0", "2"]
    # car01 against its own earlier result: no drift, and no significance beyond chance
    assert float(rows[0]["drift_rotation_deg"]) < 1e-9 and float(rows[0]["drift_baseline_deg"]) < 1e-9
    assert float(rows[0]["drift_chi2"]) < 1e-12
    assert rows[1]["drift_rotation_deg"] == ""  # no previous calibration for car02
    assert "missing.yml" in rows[2]["message"]
    fleet = json.loads((out / "fleet.json").read_text())
    assert fleet["exit"] == 2 and fleet["executor"]["kind"] == "local"
    assert (out / "car01" / "result.json").is_file() and not (out / "car03").exists()
    assert "car01" in r.output and "fleet: 2 of 3 rigs calibrated" in r.output


def test_several_rigs_need_an_output_folder(tmp_path):
    a, b = rig_yaml(tmp_path, "a"), rig_yaml(tmp_path, "b")
    r = CliRunner().invoke(main, ["calibrate", str(a), str(b)])
    assert r.exit_code == 2 and "--out is required" in r.output + r.stderr
