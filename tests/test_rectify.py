"""stereo_ro.rectify: rectified pairs, rectified points, the vertical-disparity figure, previews.

Tolerances
----------
With the true pose, the true correspondences of a rendered pair (exact to 1e-6 px, see
``test_render.py``) have rectified rows that agree to float64 round-off: the points are
undistorted to 1e-10 px (Camera's criteria), then mapped by R1 and P1 (f about 760 px), so
|y_l - y_r| is of order 1e-10 px (measured: median 1.6e-11, p95 8e-11 px). The issue's
bounds (median < 0.05 px, p95 < 0.2 px) are what image-based matches could show after
sub-pixel interpolation; the test also asserts the 1e-6 px bound that exactness gives
(the 1e-6 px of the correspondences themselves times the rectified/original scale of
about 1.5, with margin). A 1-degree rotation about an axis perpendicular to the baseline
moves rows by up to f * 0.0175 = 13 px (measured: median 0.77 / 4.1 px, p95 3.7 / 9.9 px
for the vertical and the forward perpendicular axis), far above either bound.

Sampling the rectified image at rectified points against the original image at the
original points: both are bilinear samples of the same band-limited rendering, the
rectified one twice interpolated (cv2.remap with CV_32FC1 maps, then the sample), so they
differ by interpolation only: measured median 0.13, p95 1.5-1.9 grey levels with no image
noise, against a median of 1.7 grey levels for points 2 px off.
"""


import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from stereo_ro import InputError
from stereo_ro.camera import Camera
from stereo_ro.rectify import (
    DEFAULT_LINE_COLOUR,
    Rectified,
    guide_rows,
    preview,
    rectify_pair,
    rectify_points,
    vertical_disparity,
)
from stereo_ro.render import look_at, render_scene


def _rotation(axis, deg):
    axis = np.asarray(axis, dtype=np.float64)
    return cv2.Rodrigues(axis / np.linalg.norm(axis) * np.deg2rad(deg))[0]


@pytest.fixture(scope="module")
def scene():
    return render_scene(seed=0, noise_sigma=0.0)


@pytest.fixture(scope="module")
def matches(scene):
    pl, pr, X, _ = scene.correspondences(0, 1, n=2000, rng=0)
    return pl, pr, X


@pytest.fixture(scope="module")
def rectified(scene, matches):
    R, t = scene.relative_pose(0, 1)
    pl, pr, _ = matches
    return rectify_pair(*scene.images, *scene.cameras, R, t / np.linalg.norm(t), points_left=pl,
                        points_right=pr)


def _sample(image, points):
    p = np.asarray(points, np.float32)
    return cv2.remap(image.astype(np.float32), p[:, :1], p[:, 1:], cv2.INTER_LINEAR).ravel()


def _inside(points, size, margin=3):
    w, h = size
    return (np.all(np.isfinite(points), axis=1) & (points[:, 0] > margin) & (points[:, 0] < w - 1 - margin)
            & (points[:, 1] > margin) & (points[:, 1] < h - 1 - margin))


# ---------------------------------------------------------------------------
# Vertical disparity


def test_true_pose_has_no_vertical_disparity(rectified, matches):
    q = rectified.quality
    assert q["n"] == len(matches[0]) > 1000
    assert q["axis"] == "y"
    assert q["median_px"] < 0.05 and q["p95_px"] < 0.2  # the bounds
    assert q["max_px"] < 1e-6  # what exact correspondences give (module notes)
    assert rectified.size == (640, 480)
    assert rectified.left.shape == rectified.right.shape == (480, 640)
    # Rectified frames: rows are epipolar, so the baseline is along x in the rectified frame.
    assert abs(rectified.P2[1, 3]) < 1e-9 and rectified.P2[0, 3] < 0


@pytest.mark.parametrize("axis_name", ["vertical", "forward"])
def test_rotated_pose_has_clear_vertical_disparity(scene, matches, rectified, axis_name):
    R, t = scene.relative_pose(0, 1)
    b = t / np.linalg.norm(t)
    up = np.cross(b, [0.0, 0.0, 1.0])
    axis = up if axis_name == "vertical" else np.cross(b, up)
    assert abs(axis @ b) < 1e-12
    pl, pr, _ = matches
    wrong = rectify_pair(*scene.images, *scene.cameras, _rotation(axis, 1.0) @ R, t)
    q = wrong.vertical_disparity(pl, pr)
    good = rectified.quality
    assert q["median_px"] > 0.5 and q["p95_px"] > 2.0
    assert q["median_px"] > 1e4 * max(good["median_px"], 1e-9)


def test_vertical_disparity_inliers_and_free_function(rectified, matches):
    pl, pr, _ = matches
    r = rectified
    mask = np.zeros(len(pl), bool)
    mask[::3] = True
    a = vertical_disparity(pl, pr, r.camera_left, r.camera_right, r.R1, r.R2, r.P1, r.P2, inliers=mask)
    b = vertical_disparity(pl, pr, r.camera_left, r.camera_right, r.R1, r.R2, r.P1, r.P2,
                           inliers=np.flatnonzero(mask))
    assert a["n"] == b["n"] == mask.sum()
    assert a["median_px"] == b["median_px"]
    # Outliers excluded by the mask do not count: corrupt the others.
    pr_bad = pr.copy()
    pr_bad[~mask, 1] += 25.0
    c = vertical_disparity(pl, pr_bad, r.camera_left, r.camera_right, r.R1, r.R2, r.P1, r.P2, inliers=mask)
    assert c["p95_px"] < 1e-6
    d = vertical_disparity(pl, pr_bad, r.camera_left, r.camera_right, r.R1, r.R2, r.P1, r.P2)
    assert d["p95_px"] > 10.0
    empty = vertical_disparity(np.empty((0, 2)), np.empty((0, 2)), r.camera_left, r.camera_right,
                               r.R1, r.R2, r.P1, r.P2)
    assert empty["n"] == 0 and np.isnan(empty["median_px"])


# ---------------------------------------------------------------------------
# Points against images


@pytest.mark.parametrize("side", [0, 1])
def test_rectify_points_agrees_with_remap(scene, matches, rectified, side):
    rl, rr = rectified.rectify_points(matches[0], matches[1])
    rect_pts, orig_pts = (rl, matches[0]) if side == 0 else (rr, matches[1])
    rect_img = rectified.left if side == 0 else rectified.right
    ok = _inside(rect_pts, rectified.size)
    assert ok.sum() > 300
    a = _sample(rect_img, rect_pts[ok])
    b = _sample(scene.images[side], orig_pts[ok])
    diff = np.abs(a - b)
    assert np.median(diff) < 0.5 and np.percentile(diff, 95) < 3.0
    # Teeth: 2 px off is clearly worse.
    off = np.abs(_sample(rect_img, rect_pts[ok] + [2.0, 0.0]) - b)
    assert np.median(off) > 4 * np.median(diff)
    # The maps are the inverse of the point mapping: map(rectified point) = original point.
    mx, my = rectified.maps[side]
    back = np.c_[_sample(mx, rect_pts[ok]), _sample(my, rect_pts[ok])]
    assert np.percentile(np.linalg.norm(back - orig_pts[ok], axis=1), 95) < 0.01


def test_q_reprojects_metric_points_and_size_option(scene, matches):
    R, t = scene.relative_pose(0, 1)  # metres
    pl, pr, X = matches
    v0 = scene.views[0]
    X_left = X @ v0.R.T + v0.t
    for size in (None, (960, 600)):
        r = rectify_pair(*scene.images, *scene.cameras, R, t, size=size)
        assert r.size == (size or (640, 480))
        assert r.left.shape[:2] == r.right.shape[:2] == r.size[::-1]
        assert r.vertical_disparity(pl, pr)["p95_px"] < 1e-6
        rl, rr = r.rectify_points(pl, pr)
        h = np.c_[rl, rl[:, 0] - rr[:, 0], np.ones(len(rl))] @ r.Q.T
        X_rect = h[:, :3] / h[:, 3:]
        assert_allclose(X_rect, X_left @ r.R1.T, atol=1e-6)


def test_fisheye_pair():
    K = np.array([[200.0, 0, 159.5], [0, 200.0, 119.5], [0, 0, 1]])
    cams = [Camera(K, [0.05, -0.01, 0.002, 0.0], (320, 240), "fisheye"),
            Camera(K, [0.03, 0.0, -0.001, 0.0], (320, 240), "fisheye")]
    poses = [look_at([0.0, 0.0, 0.0], [0.0, 0.1, 5.0]), look_at([0.4, 0.02, 0.0], [0.1, 0.1, 5.0])]
    s = render_scene(seed=2, cameras=cams, poses=poses, noise_sigma=0.0)
    R, t = s.relative_pose(0, 1)
    pl, pr, _, _ = s.correspondences(0, 1, n=500, rng=1)
    r = rectify_pair(*s.images, *s.cameras, R, t, points_left=pl, points_right=pr)
    assert r.model == "fisheye"
    assert r.quality["n"] > 200 and r.quality["p95_px"] < 1e-6
    assert r.vertical_disparity(pl, pr)["median_px"] == r.quality["median_px"]
    bad = rectify_pair(*s.images, *s.cameras, _rotation([0, 0, 1], 1.0) @ R, t)
    assert bad.vertical_disparity(pl, pr)["median_px"] > 0.3


# ---------------------------------------------------------------------------
# Preview


def test_preview_shape_lines_and_png(rectified, tmp_path):
    img = preview(rectified, lines=16, colour=(0, 0, 255), path=tmp_path / "pair.png")
    w, h = rectified.size
    assert img.shape == (h, 2 * w, 3) and img.dtype == np.uint8
    rows = guide_rows(h, 16)
    assert len(rows) == 16 and np.all(np.diff(rows) == h // 16)
    assert np.all(img[rows] == (0, 0, 255))
    others = np.setdiff1d(np.arange(h), rows)
    plain = np.concatenate([cv2.cvtColor(rectified.left, cv2.COLOR_GRAY2BGR),
                            cv2.cvtColor(rectified.right, cv2.COLOR_GRAY2BGR)], axis=1)
    assert np.array_equal(img[others], plain[others])
    written = cv2.imread(str(tmp_path / "pair.png"), cv2.IMREAD_COLOR)
    assert np.array_equal(written, img)
    assert [p.name for p in tmp_path.iterdir()] == ["pair.png"]  # no temporary file left
    assert np.array_equal(preview(rectified, lines=0), plain)
    assert np.all(preview(rectified)[rows[0]] == DEFAULT_LINE_COLOUR)


def test_preview_failed_write_leaves_nothing(rectified, tmp_path):
    with pytest.raises(InputError, match=r"\.png"):
        preview(rectified, path=tmp_path / "pair.jpg")
    with pytest.raises(InputError, match="does not exist"):
        preview(rectified, path=tmp_path / "missing" / "pair.png")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------
# Bad input


def test_bad_input_raises_input_error(scene, rectified, matches):
    R, t = scene.relative_pose(0, 1)
    il, ir = scene.images
    cl, cr = scene.cameras
    with pytest.raises(InputError, match="image_left: image is 800x600 but its camera is 640x480"):
        rectify_pair(ir, ir, cl, cr, R, t)
    with pytest.raises(InputError, match="image_right: expected a numpy image"):
        rectify_pair(il, [[0]], cl, cr, R, t)
    with pytest.raises(InputError, match="camera_left: expected a stereo_ro.Camera"):
        rectify_pair(il, ir, "cam", cr, R, t)
    with pytest.raises(InputError, match="R: not a rotation"):
        rectify_pair(il, ir, cl, cr, 2 * R, t)
    with pytest.raises(InputError, match="R: expected shape"):
        rectify_pair(il, ir, cl, cr, R[:2], t)
    with pytest.raises(InputError, match="t: zero baseline"):
        rectify_pair(il, ir, cl, cr, R, np.zeros(3))
    with pytest.raises(InputError, match="t: contains NaN"):
        rectify_pair(il, ir, cl, cr, R, [np.nan, 0, 0])
    with pytest.raises(InputError, match="alpha"):
        rectify_pair(il, ir, cl, cr, R, t, alpha=2.0)
    with pytest.raises(InputError, match="size"):
        rectify_pair(il, ir, cl, cr, R, t, size=(640, 0))
    fish = Camera(cr.K, [0.0, 0.0, 0.0, 0.0], cr.size, "fisheye")
    with pytest.raises(InputError, match="cannot rectify a pinhole camera with a fisheye camera"):
        rectify_pair(il, ir, cl, fish, R, t)
    pl, pr, _ = matches
    r = rectified
    with pytest.raises(InputError, match=r"different counts \(\d+ and 3\)"):
        vertical_disparity(pl, pr[:3], cl, cr, r.R1, r.R2, r.P1, r.P2)
    with pytest.raises(InputError, match=r"points_left: expected shape \(N, 2\)"):
        rectify_points(pl[:, :1], pr, cl, cr, r.R1, r.R2, r.P1, r.P2)
    with pytest.raises(InputError, match="points_right: contains NaN"):
        rectify_points(pl, np.full((2, 2), np.nan), cl, cr, r.R1, r.R2, r.P1, r.P2)
    with pytest.raises(InputError, match="inliers: a mask"):
        vertical_disparity(pl, pr, cl, cr, r.R1, r.R2, r.P1, r.P2, inliers=np.ones(3, bool))
    with pytest.raises(InputError, match="inliers: indices out of range"):
        vertical_disparity(pl, pr, cl, cr, r.R1, r.R2, r.P1, r.P2, inliers=[len(pl)])
    with pytest.raises(InputError, match="give both or neither"):
        rectify_pair(il, ir, cl, cr, R, t, points_left=pl)
    with pytest.raises(InputError, match="rectified: expected a Rectified"):
        preview(il)
    with pytest.raises(InputError, match="lines"):
        preview(r, lines=-1)
    with pytest.raises(InputError, match="colour"):
        preview(r, colour=(0, 0))
    assert isinstance(r, Rectified)
