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
    methods = [x for x in bench.METHODS if x != "PoseLib" or bench.poselib is not None]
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
    assert rows == [["a", 2, 1, "90.050", "162.010", "90.100", "162.020", "15.0"]]
    text = bench.table(["x", "y"], [[1, 2]])
    assert text.splitlines() == ["| x | y |", "|---|---|", "| 1 | 2 |"]


@needs_kitti
def test_kitti_loader_reads_every_pair(bench):
    pairs = bench.load_kitti(SHARED / "data" / "kitti_forward")
    assert len(pairs) == 51
    assert {p.group for p in pairs} == {"gap 1", "gap 3", "gap 5"}
    assert all(abs(np.linalg.norm(p.t) - 1) < 1e-12 and p.t[2] < 0 for p in pairs)  # driving forward: x_2 = R x_1 + t
