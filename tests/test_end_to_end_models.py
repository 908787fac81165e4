"""End to end with the wide camera models: pixels of two ds (eucm, omni) cameras -> pose -> files.

A seeded scene surrounds the rig (points up to 20 baselines away, in every direction the two
fisheyes see, beyond 90 degrees off axis included), is projected through the two cameras
with Gaussian pixel noise of sigma = 0.5 px, and goes through the path ``stereo-ro solve``
takes (:func:`stereo_ro.pipeline.solve_matches`, and the CLI on a matches file).

Bounds, from the noise: the estimate's noise level must come out as the injected 0.5 px
(within 15 %: the estimate of a standard deviation from n residuals has a relative spread of
about 1 / sqrt(2 n), 3 % here, plus its robust scale's bias), and the pose errors must lie
within 5 of the result's own first-order standard deviations (which follow from that noise
level and the geometry), which themselves must be small (below 0.3 degree).
"""

import json
import re

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from stereo_ro.camera import Camera
from stereo_ro.cli import main
from stereo_ro.features import Matches, save_matches
from stereo_ro.geometry import direction_angle, rotation_angle
from stereo_ro.io import Calibration, read_extrinsics, write_json
from stereo_ro.pipeline import solve_matches
from stereo_ro.rectify import rectify_pair
from stereo_ro.report import PairView, write_report

SIGMA_PX = 0.5

# Basalt's TUM VI calibrations (VladyslavUsenko/basalt data/tumvi_512_{ds,eucm}_calib.json).
DS = (Camera([[158.28600034966977, 0, 254.96116578191653], [0, 158.2743455478755, 256.8894394501779], [0, 0, 1]],
             [-0.17213086034353243, 0.5931177593944744], (512, 512), "ds"),
      Camera([[157.91830144176309, 0, 252.56547609702953], [0, 157.8901286125632, 255.02489416194656], [0, 0, 1]],
             [-0.17114780716007858, 0.5925543396658507], (512, 512), "ds"))
EUCM = (Camera([[191.14799836282189, 0, 254.9585771534443], [0, 191.13150963902818, 256.88154645599448], [0, 0, 1]],
               [0.6291060881178562, 1.0418067381860868], (512, 512), "eucm"),
        Camera([[190.47905769226575, 0, 252.55882115024333], [0, 190.44567561523216, 255.02104780344699],
                [0, 0, 1]], [0.6281040684983363, 1.041250259119081], (512, 512), "eucm"))
OMNI = (Camera([[300.0, 0, 320.0], [0, 301.0, 240.0], [0, 0, 1]], [1.4, -0.05, 0.01, 0.0004, -0.0003], (640, 480),
               "omni"),
        Camera([[305.0, 0, 318.0], [0, 304.0, 243.0], [0, 0, 1]], [1.35, -0.04, 0.008, -0.0002, 0.0003], (640, 480),
               "omni"))

R_TRUE = cv2.Rodrigues(np.array([0.02, 0.14, -0.03]))[0]
T_TRUE = np.array([-1.0, 0.04, 0.06]) / np.linalg.norm([-1.0, 0.04, 0.06])


def scene(cams, n=500, seed=0):
    """Noisy matched pixels of points all around the rig that both cameras see."""
    cam_l, cam_r = cams
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((20 * n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    X = d * rng.uniform(3.0, 20.0, (len(d), 1))
    pl, vl = cam_l.rays_to_pixels(X, return_valid=True)
    pr, vr = cam_r.rays_to_pixels(X @ R_TRUE.T + T_TRUE, return_valid=True)
    ok = vl & vr
    ok[ok] = cam_l.in_image(pl[ok]) & cam_r.in_image(pr[ok])
    idx = np.flatnonzero(ok)[:n]
    assert len(idx) == n
    pl = pl[idx] + SIGMA_PX * rng.standard_normal((n, 2))
    pr = pr[idx] + SIGMA_PX * rng.standard_normal((n, 2))
    # Keep the noisy pixels on the images (a detector would).
    keep = cam_l.in_image(pl) & cam_r.in_image(pr)
    return pl[keep], pr[keep], X[idx][keep]


def check_pose(record):
    assert record["status"] == "ok", record["message"]
    assert abs(record["sigma_px"] / SIGMA_PX - 1.0) < 0.15, record["sigma_px"]
    rot = np.rad2deg(rotation_angle(np.asarray(record["R"]), R_TRUE))
    base = np.rad2deg(direction_angle(np.asarray(record["t"]), T_TRUE))
    assert record["rotation_sigma_deg"] < 0.3 and record["baseline_sigma_deg"] < 0.3
    assert rot < 5 * record["rotation_sigma_deg"], (rot, record["rotation_sigma_deg"])
    assert base < 5 * record["baseline_sigma_deg"], (base, record["baseline_sigma_deg"])
    return rot, base


@pytest.mark.parametrize("cams", [DS, EUCM, OMNI], ids=["ds", "eucm", "omni"])
def test_pipeline_recovers_the_pose_and_writes_its_files(cams, tmp_path):
    pl, pr, X = scene(cams)
    # Past 90 degrees: rays OpenCV's models cannot hold are used.
    assert np.sum(X[:, 2] < 0) > 10
    record = solve_matches(pl, pr, cams, out_dir=tmp_path / "out", baseline_mm=110.0)
    check_pose(record)
    assert record["inliers"] > 0.95 * len(pl)
    out = tmp_path / "out"
    assert {"extrinsics.yml", "report.html", "result.json", "matches.npz"} <= set(record["files"])
    ext = read_extrinsics(out / "extrinsics.yml")
    assert np.allclose(ext.R, record["R"], atol=1e-12) and np.isclose(np.linalg.norm(ext.T), 110.0)
    assert ext.fields["rectification"] == "model" and ext.T_units == "mm"
    saved = json.loads((out / "result.json").read_text())
    assert f"model='{cams[0].model}'" in saved["cameras"]["left"]
    # The report's rectified preview (maps from the models) and its quality figure, with images.
    rng = np.random.default_rng(2)
    images = [rng.integers(0, 255, (c.height, c.width), dtype=np.uint8) for c in cams]
    view = PairView("pair", record, images[0], images[1], pl, pr, None, cams[0], cams[1])
    html = write_report(tmp_path / "report.html", [view]).read_text()
    assert "pinhole targets, maps from the camera models" in html and "no rectified preview" not in html
    m = re.search(r"Vertical disparity of (\d+) inliers after rectification: median ([0-9.e+-]+) px", html)
    assert m and int(m.group(1)) > 0.5 * len(pl)
    # Rectified with the estimate, the noisy matches lie on rows as well as with the true pose
    # (whose vertical disparities are the pixel noise, magnified by the pinhole target).
    q = {}
    for key, (R, t) in (("estimate", (record["R"], record["t"])), ("truth", (R_TRUE, T_TRUE))):
        q[key] = rectify_pair(images[0], images[1], cams[0], cams[1], R, t, points_left=pl, points_right=pr).quality
    assert q["estimate"]["n"] > 0.5 * len(pl)
    assert q["estimate"]["median_px"] < 1.2 * q["truth"]["median_px"], q


def test_cli_solve_with_a_ds_calibration_file(tmp_path):
    pl, pr, _ = scene(DS, seed=1)
    save_matches(tmp_path / "m.csv", Matches(pl, pr, np.zeros(len(pl))))
    write_json(tmp_path / "calibration.json", Calibration(left=DS[0], right=DS[1], format="json"))
    r = CliRunner().invoke(main, ["solve", str(tmp_path / "m.csv"), "--intrinsics", str(tmp_path / "calibration.json"),
                                  "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, (r.output, r.stderr)
    record = json.loads((tmp_path / "o" / "result.json").read_text())
    check_pose(record)
    assert record["diagnostics"]["sampling"] == "uniform"  # a matches file's scores are not used


def test_report_epipolar_curves_of_a_wide_camera_reach_past_90_degrees():
    """The report draws an epipolar plane as the camera's image of its great circle: for a ds
    camera the part past 90 degrees is drawn too (steps of 360 / 2880 deg, 0.3 px here)."""
    from stereo_ro.report import _plane_curve

    cam = DS[0]
    a, c = np.deg2rad(110.0), np.sqrt(0.5)
    ray = np.array([c * np.sin(a), c * np.sin(a), np.cos(a)])  # towards the lower right corner
    target = cam.rays_to_pixels(ray[None])[0]
    assert cam.in_image(target[None])[0]
    runs = _plane_curve(cam, np.cross(ray, [-c, c, 0.0]))
    points = np.concatenate(runs)
    assert np.linalg.norm(points - target, axis=1).min() < 1.0


def test_cli_pair_on_rendered_fisheye_images(tmp_path):
    """`stereo-ro pair` on a box room rendered through Basalt's two TUM VI ds cameras (SIFT
    matches, their mismatches included; rays behind the image plane among them).

    Bounds: 5 of the result's own predicted standard deviations (from its noise estimate; SIFT
    on these renders is 0.05-0.3 px), which must themselves be small (below 0.1 deg)."""
    from stereo_ro.render import look_at, render_scene

    poses = [look_at([0.0, 0.0, 0.0], [0.0, 0.1, 5.0]), look_at([0.3, 0.02, 0.05], [0.1, 0.12, 5.0])]
    scene = render_scene(seed=3, cameras=list(DS), poses=poses)
    for name, img in zip(("left.png", "right.png"), scene.images):
        assert cv2.imwrite(str(tmp_path / name), img)
    write_json(tmp_path / "calibration.json", Calibration(left=DS[0], right=DS[1], format="json"))
    r = CliRunner().invoke(main, ["pair", str(tmp_path / "left.png"), str(tmp_path / "right.png"),
                                  "--intrinsics", str(tmp_path / "calibration.json"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, (r.output, r.stderr)
    record = json.loads((tmp_path / "o" / "result.json").read_text())
    assert record["status"] == "ok", record["message"]
    assert record["diagnostics"]["sampling"] == "prosac"  # the front end's ratio scores order the samples
    R_true, t_true = scene.relative_pose(0, 1)
    rot = np.rad2deg(rotation_angle(np.asarray(record["R"]), R_true))
    base = np.rad2deg(direction_angle(np.asarray(record["t"]), t_true))
    assert record["rotation_sigma_deg"] < 0.1 and record["baseline_sigma_deg"] < 0.1
    assert rot < 5 * record["rotation_sigma_deg"] and base < 5 * record["baseline_sigma_deg"], (rot, base)
    assert 0.02 < record["sigma_px"] < 0.5
    # Matches past 90 degrees were used, and the report shows the pair rectified from the models.
    m = np.load(tmp_path / "o" / "matches.npz")
    keys = list(m.keys())
    pl = m[[k for k in keys if "left" in k][0]]
    rays, _, valid = DS[0].pixels_to_rays(pl, return_valid=True)
    assert np.sum(rays[valid, 2] < 0) > 10
    html = (tmp_path / "o" / "report.html").read_text()
    assert "pinhole targets, maps from the camera models" in html
