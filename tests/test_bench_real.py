"""Smoke test of scripts/bench_real.py's helpers (the benchmark itself is not a test: no timings here).

The methods and both whole pipelines run on a small rendered pair, so the script's plumbing
(conventions of each method, error measures, tables) is checked without ../shared. Bounds are
loose on purpose: they catch a flipped convention or a broken call, not accuracy changes.
"""

import importlib.util
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from shared_data import SHARED, needs_kitti

from stereo_ro.camera import Camera
from stereo_ro.render import box_room, look_at, render_views

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_real.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_real", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_real"] = module
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop("bench_real", None)


@pytest.fixture(scope="module")
def pair(bench, tmp_path_factory):
    """A 320x240 / 400x300 rendered pair with different, distorted cameras, written as PNG."""
    left = Camera(np.array([[260.0, 0, 159.5], [0, 260.0, 119.5], [0, 0, 1]]), [-0.1, 0.02, 0, 0, 0], (320, 240))
    right = Camera(np.array([[305.0, 0, 201.0], [0, 304.0, 148.0], [0, 0, 1]]), [0.05, -0.02, 0, 0, 0], (400, 300))
    poses = [look_at([0.0, 0.0, 0.0], [0.0, 0.1, 5.0]), look_at([0.4, 0.02, 0.05], [0.05, 0.12, 5.0])]
    scene = render_views(box_room(3), [left, right], poses, noise_sigma=2.0, seed=3)
    folder = tmp_path_factory.mktemp("bench_real")
    paths = [folder / "left.png", folder / "right.png"]
    for p, img in zip(paths, scene.images):
        cv2.imwrite(str(p), img)
    R, t = scene.relative_pose(0, 1)
    t = np.asarray(t, float).ravel()
    return bench.Pair("render", str(paths[0]), str(paths[1]), left, right, R, t / np.linalg.norm(t), "rendered")


def test_every_method_recovers_the_rendered_pose(bench, pair):
    settings = bench.default_settings(bench.parse([]))
    m, detect_s, match_s = bench.front_end(pair, settings)
    assert len(m) > 50 and detect_s > 0 and match_s > 0
    methods = [x for x in bench.METHODS if x not in bench.OPTIONAL or bench.OPTIONAL[x]() is not None]
    for name in methods:
        R, t, _, extra = bench.run_method(name, m.points_left, m.points_right, pair.cam_l, pair.cam_r, 0)
        rot, base = bench.errors_deg(R, t, pair)
        assert rot < 1.0 and base < 5.0, (name, rot, base, extra)  # a flipped convention gives ~180 deg
    assert bench.errors_deg(None, None, pair) == (bench.FAIL_DEG, bench.FAIL_DEG)


def test_both_pipelines_run_and_split_their_time(bench, pair, tmp_path):
    settings = bench.default_settings(bench.parse([]))
    for kind in bench.PIPELINES:
        R, t, tm, n = bench.run_pipeline(kind, pair, settings, 0, tmp_path)
        rot, base = bench.errors_deg(R, t, pair)
        assert rot < 3.0 and base < 15.0, (kind, rot, base)  # OpenCV RANSAC on ~150 matches: ~1 deg
        assert n > 50
        stages = ("detection", "matching", "estimation", "comparison", "other")
        assert all(tm[s] >= 0 for s in stages), tm
        assert sum(tm[s] for s in stages) == pytest.approx(tm["total"], rel=0.05, abs=0.02)


def test_tables(bench):
    rows = bench.method_rows({"a": [(0.1, 0.2, 0.01), (bench.FAIL_DEG, bench.FAIL_DEG, 0.02)]}, ["a", "b"])
    assert rows == [["a", 2, 1, "90.0500", "162.0100", "90.1000", "162.0200", "15.0"]]
    text = bench.table(["x", "y"], [[1, 2]])
    assert text.splitlines() == ["| x | y |", "|---|---|", "| 1 | 2 |"]


@needs_kitti
def test_kitti_loader_reads_every_pair(bench):
    pairs = bench.load_kitti(SHARED / "data" / "kitti_forward")
    assert len(pairs) == 51
    assert {p.group for p in pairs} == {"gap 1", "gap 3", "gap 5"}
    assert all(abs(np.linalg.norm(p.t) - 1) < 1e-12 and p.t[2] < 0 for p in pairs)  # driving forward: x_2 = R x_1 + t


def test_leave_one_out_correction_removes_a_constant_epipole_offset_only(bench):
    """Estimates whose epipole is the truth's shifted by one constant (a fixed misalignment of the
    ground truth) are exact after the correction; a pair's own error is not learnt from itself."""
    rng = np.random.default_rng(11)
    cam = Camera(np.array([[700.0, 0, 600.0], [0, 700.0, 180.0], [0, 0, 1]]), np.zeros(5), (1200, 360))
    f, shift = 700.0, np.array([-1.6, 2.4])  # px
    pairs, constant, noisy = [], [], []
    for k in range(12):
        t = np.array([*rng.normal(0.0, 0.02, 2), 1.0])
        t /= np.linalg.norm(t)
        pairs.append(bench.Pair(f"p{k}", "", "", cam, cam, np.eye(3), t, "gap1"))
        e = f * t[:2] / t[2] + shift
        constant.append({"t": np.array([e[0] / f, e[1] / f, 1.0])})
        e_noisy = e + rng.normal(0.0, 2.0, 2)  # 2 px of noise on top: 0.16 deg at f = 700 px
        noisy.append({"t": np.array([e_noisy[0] / f, e_noisy[1] / f, 1.0])})
    raw = [bench.errors_deg(np.eye(3), x["t"], p)[1] for x, p in zip(constant, pairs)]
    assert min(raw) > 0.2  # 2.9 px at 700 px: 0.24 deg before the correction
    rows = bench.corrected_baseline_errors({"constant": constant, "noisy": noisy}, pairs)
    assert rows[0][0] == "constant" and float(rows[0][2]) < 1e-3
    # With noise the correction leaves the noise (median ~ 1.18 sigma = 0.19 deg for a 2-D
    # Gaussian of 0.164 deg per axis, a little more for the offset learnt from 11 pairs).
    assert 0.05 < float(rows[1][2]) < 0.4
