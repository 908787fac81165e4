"""stereo_ro.report: the self-contained HTML report and its OpenCV figures."""

import base64
import copy
import os
import re
from html.parser import HTMLParser

import cv2
import numpy as np
import pytest

from stereo_ro.errors import InputError
from stereo_ro.pipeline import solve_matches
from stereo_ro.camera import Camera
from stereo_ro.render import default_cameras, render_scene
from stereo_ro.report import FIGURES, PairView, epipolar_curves, pair_figures, sampson_residuals_px, write_report

NOISE_PX = 0.5  # injected pixel noise per coordinate
OUTLIERS = 60


@pytest.fixture(scope="module")
def scene_pair(tmp_path_factory):
    """A rendered pair (two different distorted cameras), noisy matches with outliers, and its record.

    The default rig of :func:`render_scene` at half resolution (320x240 and 400x300: the same
    lenses and fields of view, a quarter of the rendering time).
    """
    cameras, poses = default_cameras()
    half = [Camera(np.array([[c.fx / 2, 0, (c.cx + 0.5) / 2 - 0.5], [0, c.fy / 2, (c.cy + 0.5) / 2 - 0.5], [0, 0, 1]]),
                   c.dist, (c.size[0] // 2, c.size[1] // 2)) for c in cameras]
    scene = render_scene(seed=1, cameras=half, poses=poses)
    pl_true, pr_true, _, _ = scene.correspondences(0, 1, n=400, rng=0)
    rng = np.random.default_rng(0)
    pl = pl_true + rng.normal(0.0, NOISE_PX, pl_true.shape)
    pr = pr_true + rng.normal(0.0, NOISE_PX, pr_true.shape)
    bad = rng.choice(len(pl), OUTLIERS, replace=False)
    pr[bad] = rng.uniform([0.0, 0.0], [399.0, 299.0], (OUTLIERS, 2))
    cams = (scene.views[0].camera, scene.views[1].camera)
    record = solve_matches(pl, pr, cams, out_dir=tmp_path_factory.mktemp("run") / "out", rng=0)
    assert record["status"] == "ok"
    return dict(scene=scene, pl=pl, pr=pr, pl_true=pl_true, pr_true=pr_true, bad=bad, cams=cams, record=record)


def view_of(d, name="pair_000", record=None, **kw):
    args = dict(image_left=d["scene"].views[0].image, image_right=d["scene"].views[1].image,
                points_left=d["pl"], points_right=d["pr"], camera_left=d["cams"][0], camera_right=d["cams"][1])
    args.update(kw)
    return PairView(name, d["record"] if record is None else record, **args)


class _Collect(HTMLParser):
    VOID = {"meta", "img", "br", "hr", "link", "input"}

    def __init__(self):
        super().__init__()
        self.imgs, self.stack, self.errors, self.tags = [], [], [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag == "img":
            self.imgs.append(dict(attrs))
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unbalanced </{tag}> (open: {self.stack[-3:]})")
        else:
            self.stack.pop()


def parse(text):
    p = _Collect()
    p.feed(text)
    p.close()
    return p


def decoded_images(page):
    out = []
    for attrs in page.imgs:
        m = re.fullmatch(r"data:image/(png|jpeg);base64,([A-Za-z0-9+/=]+)", attrs["src"])
        assert m, attrs["src"][:60]
        img = cv2.imdecode(np.frombuffer(base64.b64decode(m.group(2)), np.uint8), cv2.IMREAD_COLOR)
        assert img is not None
        assert (img.shape[1], img.shape[0]) == (int(attrs["width"]), int(attrs["height"]))
        out.append(img)
    return out


def test_report_is_one_self_contained_html_file(scene_pair, tmp_path):
    path = write_report(tmp_path / "report.html", [view_of(scene_pair)], warnings=["run-level note"],
                        config="[ransac]\nconfidence = 0.999")
    assert sorted(os.listdir(tmp_path)) == ["report.html"]  # no temporary file left
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")
    page = parse(text)
    assert not page.errors and not page.stack
    for bad in ('src="http', "src='http", "<script", "<link", "url("):
        assert bad not in text
    images = decoded_images(page)
    assert len(images) == len(FIGURES)
    for needle in ("X_right = R @ X_left + t", "stereo_ro vs OpenCV", "pair_000", "run-level note",
                   scene_pair["record"]["versions"]["opencv"], "confidence = 0.999"):
        assert needle in text
    assert "class='verdict warn'" in text  # a run-level warning turns an ok result amber
    assert len(text) < 1_500_000  # one pair: well below a megabyte and a half


def test_figures_exist_with_expected_shapes(scene_pair):
    figs = pair_figures(view_of(scene_pair))
    assert set(figs) == set(FIGURES)
    for name, img in figs.items():
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3, name
        assert img.shape[1] <= 960, name
    # Side-by-side figures: both images at one height (240 rows of the 320x240 left image and
    # the 400x300 right one at 0.8), 320 + 400 * 0.8 = 640 px wide: not scaled up to 960.
    assert figs["matches"].shape == (240, 640, 3)
    assert figs["epipolar"].shape == (240, 640, 3)
    assert figs["rectified"].shape == (240, 640, 3)  # preview of 2 x 320 x 240
    assert figs["residuals"].shape == (360, 640, 3)
    assert figs["inlier_map"].shape == (240, 320 + 70, 3)  # the left image and the colour bar
    small = pair_figures(view_of(scene_pair), max_width=480)
    assert all(img.shape[1] <= 480 for img in small.values())
    assert small["matches"].shape == (180, 480, 3)
    # The match lines: green and red pixels both present.
    m = figs["matches"].astype(int)
    green = (m[..., 1] > 150) & (m[..., 0] < 120) & (m[..., 2] < 120)
    red = (m[..., 2] > 150) & (m[..., 0] < 120) & (m[..., 1] < 120)
    assert green.sum() > 1000 and red.sum() > 100


def _distance_to_polylines(p, curves):
    best = np.inf
    for c in curves:
        a, b = c[:-1], c[1:]
        ab = b - a
        s = np.clip(np.sum((p - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-300), 0.0, 1.0)
        best = min(best, float(np.min(np.linalg.norm(a + s[:, None] * ab - p, axis=1))))
    return best


def test_epipolar_curves_pass_through_the_matches(scene_pair):
    d = scene_pair
    cl, cr = d["cams"]
    # Exact correspondences and the true pose: the curves (through both lens models) pass
    # through the true matches to the polyline's sampling error (0.125 deg steps).
    R_true, t_true = d["scene"].relative_pose(0, 1)
    idx = np.arange(0, len(d["pl_true"]), 25)
    in_l, in_r = epipolar_curves(d["pl_true"][idx], d["pr_true"][idx], cl, cr, R_true, t_true)
    for k, i in enumerate(idx):
        assert _distance_to_polylines(d["pr_true"][i], in_r[k]) < 0.05
        assert _distance_to_polylines(d["pl_true"][i], in_l[k]) < 0.05
    # Noisy inliers and the estimated pose: an inlier's Sampson distance is below 3 sigma;
    # the distance to its line in one image carries the noise of both (sqrt 2), and the two
    # cameras' pixel scales differ by up to 1.2.
    R, t = np.array(d["record"]["R"]), np.array(d["record"]["t"])
    res = sampson_residuals_px(d["pl"], d["pr"], cl, cr, R, t)
    inl = np.abs(res) < d["record"]["threshold_px"]
    tol = 3.0 * np.sqrt(2.0) * NOISE_PX * 1.2 * 1.1
    idx = np.flatnonzero(inl)[::10]
    in_l, in_r = epipolar_curves(d["pl"][idx], d["pr"][idx], cl, cr, R, t)
    for k, i in enumerate(idx):
        assert _distance_to_polylines(d["pr"][i], in_r[k]) < tol
        assert _distance_to_polylines(d["pl"][i], in_l[k]) < tol
    # The lens distorts: some epipolar line is visibly curved (not within 0.5 px of its chord).
    bends = []
    for curves in in_r + in_l:
        for c in curves:
            a, b = c[0], c[-1]
            n = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
            bends.append(np.max(np.abs((c - a) @ n)))
    assert max(bends) > 0.5


def test_epipolar_curves_of_fisheye_cameras():
    from stereo_ro.camera import Camera
    from stereo_ro.geometry import exp_so3

    K = np.array([[260.0, 0, 319.5], [0, 260.0, 239.5], [0, 0, 1]])
    cam_l = Camera(K, [0.05, -0.02, 0.004, -0.001], (640, 480), model="fisheye")
    cam_r = Camera(K, [0.03, -0.01, 0.002, 0.0], (640, 480), model="fisheye")
    R, t = exp_so3([0.02, -0.15, 0.01]), np.array([-0.5, 0.02, 0.05])
    rng = np.random.default_rng(7)
    X = rng.uniform([-4, -3, 1.5], [4, 3, 6], (200, 3))
    pl, vl = cam_l.rays_to_pixels(X, return_valid=True)
    pr, vr = cam_r.rays_to_pixels(X @ R.T + t, return_valid=True)
    keep = vl & vr & cam_l.in_image(np.nan_to_num(pl)) & cam_r.in_image(np.nan_to_num(pr))
    pl, pr = pl[keep][:20], pr[keep][:20]
    assert len(pl) == 20
    in_l, in_r = epipolar_curves(pl, pr, cam_l, cam_r, R, t)
    for k in range(len(pl)):
        assert _distance_to_polylines(pr[k], in_r[k]) < 0.05
        assert _distance_to_polylines(pl[k], in_l[k]) < 0.05


def test_sixteen_bit_images(scene_pair):
    d = scene_pair
    im16 = [v.image.astype(np.uint16) * 257 for v in d["scene"].views]
    figs = pair_figures(view_of(d, image_left=im16[0], image_right=im16[1]))
    assert set(figs) == set(FIGURES)
    assert all(f.dtype == np.uint8 for f in figs.values())


def test_an_image_of_the_wrong_size_skips_the_camera_figures(scene_pair, tmp_path):
    d = scene_pair
    small = cv2.resize(d["scene"].views[0].image, (160, 120))
    view = view_of(d, image_left=small)
    assert set(pair_figures(view)) == {"matches", "residuals"}
    text = write_report(tmp_path / "r.html", [view]).read_text(encoding="utf-8")
    assert "the left image is 160x120 but its camera is 320x240" in text


def test_residuals_reproduce_the_robust_inliers(scene_pair):
    d = scene_pair
    R, t = np.array(d["record"]["R"]), np.array(d["record"]["t"])
    res = sampson_residuals_px(d["pl"], d["pr"], *d["cams"], R, t)
    n_in = int(np.sum(np.abs(res) < d["record"]["threshold_px"]))
    assert abs(n_in - d["record"]["inliers"]) <= 0.02 * d["record"]["inliers"]
    assert np.sum(np.abs(res[d["bad"]]) > d["record"]["threshold_px"]) >= 0.9 * OUTLIERS
    rms = float(np.sqrt(np.mean(res[np.abs(res) < d["record"]["threshold_px"]] ** 2)))
    assert 0.6 * NOISE_PX < rms < 1.3 * NOISE_PX


def test_records_without_a_pose_render_without_pose_figures(scene_pair, tmp_path):
    d = scene_pair
    rotation = copy.deepcopy(d["record"])
    rotation.update(status="pure_rotation", t=[None, None, None], message="a rotation alone explains the inliers",
                    baseline_sigma_deg=None)
    failed = copy.deepcopy(d["record"])
    failed.update(status="too_few_inliers", R=None, t=None, q=None, message="only 7 inliers (at least 15 needed)",
                  inliers=7, rms_px=None, sigma_px=None, threshold_px=None, opencv={"ok": False, "error": "boom"})
    for rec in (rotation, failed):
        figs = pair_figures(view_of(d, record=rec))
        assert set(figs) == {"matches"}  # needs only images and points
        assert pair_figures(view_of(d, record=rec, image_left=None)) == {}
    views = [view_of(d, "rot", rotation), view_of(d, "failed", failed), PairView("bare", failed)]
    text = write_report(tmp_path / "r.html", views).read_text(encoding="utf-8")
    page = parse(text)
    assert not page.errors
    assert len(decoded_images(page)) == 2  # the two match figures
    for needle in ("a rotation alone explains the inliers", "only 7 inliers (at least 15 needed)", "pure_rotation",
                   "too_few_inliers", "class='verdict bad'", "boom"):
        assert needle in text


def test_an_ambiguous_record_lists_its_competing_minima(scene_pair, tmp_path):
    rec = copy.deepcopy(scene_pair["record"])
    rec.update(status="ambiguous", message="1 other physical minimum explain the data as well",
               competing_minima=[{"rotation_diff_deg": 5.52, "baseline_diff_deg": 31.7, "delta_chi2": 3.42,
                                  "inliers": 480, "behind": 0, "physical": True}])
    text = write_report(tmp_path / "r.html", [view_of(scene_pair, record=rec)]).read_text(encoding="utf-8")
    assert not parse(text).errors
    for needle in ("competing minima (1;", "<td>5.52°</td>", "<td>31.7°</td>", "<td>3.42</td>", "<td>480 (0)</td>",
                   "class='verdict bad'"):
        assert needle in text, needle


def test_text_is_escaped(scene_pair, tmp_path):
    rec = copy.deepcopy(scene_pair["record"])
    rec["message"] = "a & b <i>not italic</i>"
    rec["warnings"] = ["<img src=x onerror=alert(1)>"]
    name = "<script>alert('x')</script>"
    pooled = dict(rec, pairs_used=1, pairs_flagged=[{"name": name, "reason": "<b>far</b>", "rotation_deg": 1.0,
                                                    "baseline_deg": 2.0}])
    text = write_report(tmp_path / "r.html", [PairView(name, rec)], pooled=pooled, title="t <x>",
                        warnings=["<u>w</u>"], config="<cfg>").read_text(encoding="utf-8")
    for raw in ("<script", "<i>not", "<img src=x", "<b>far", "<u>w", "<cfg>", "t <x>"):
        assert raw not in text
    for escaped in ("&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt;", "a &amp; b &lt;i&gt;", "&lt;b&gt;far"):
        assert escaped in text
    assert not parse(text).errors


def test_pooled_result_and_flagged_pairs(scene_pair, tmp_path):
    d = scene_pair
    pooled = dict(copy.deepcopy(d["record"]), pairs_used=["pair_a"],
                  pairs_flagged=[{"name": "pair_b", "reason": "rotation 3.2 deg from the pooled pose",
                                  "rotation_deg": 3.2, "baseline_deg": 8.0}])
    views = [view_of(d, "pair_a"), PairView("pair_b", d["record"])]
    text = write_report(tmp_path / "r.html", views, pooled=pooled).read_text(encoding="utf-8")
    assert "Pooled result" in text and "rotation 3.2 deg from the pooled pose" in text
    assert "class='verdict warn'" in text  # ok pooled, but a flagged pair
    assert "id='pair-1'" in text and "href='#pair-1'" in text
    assert "rotation from pooled" in text and "alt='consistency with the pooled pose'" in text
    assert "1 pair(s) pooled, 1 flagged" in text
    assert len(decoded_images(parse(text))) == len(FIGURES) + 1  # pair_a's figures and the consistency plot


def test_consistency_figure_shows_the_flagging_test(scene_pair):
    """With the pooled solve's pair tests the figure gets a third panel, and the flagged pair's
    point lies above the dashed threshold line (red pixels above it in its column)."""
    from stereo_ro.report import _fig_consistency

    d = scene_pair
    pooled = dict(copy.deepcopy(d["record"]), flag_threshold_chi2=20.5,
                  pair_tests=[{"name": "a", "delta_chi2": 3.0}, {"name": "b", "delta_chi2": 900.0}])
    views = [PairView("a", d["record"]), PairView("b", d["record"])]
    two = _fig_consistency(views, dict(d["record"]), {"b"})
    three = _fig_consistency(views, pooled, {"b"})
    assert three.shape[0] > two.shape[0] * 1.4  # a third panel
    bottom = three[two.shape[0] - 30:]
    red = (bottom[:, :, 2] > 200) & (bottom[:, :, 1] < 80) & (bottom[:, :, 0] < 80)
    rows_b = np.flatnonzero(red[:, int(70 + 1.5 / 2 * (three.shape[1] - 90)) - 1:
                                int(70 + 1.5 / 2 * (three.shape[1] - 90)) + 2].any(axis=1))
    dashed = np.flatnonzero(red[:, 75:90].any(axis=1))  # the threshold line at the left edge
    assert len(rows_b) and len(dashed) and rows_b.min() < dashed.min()


def test_figures_for_and_the_size_budget(scene_pair, tmp_path):
    d = scene_pair
    failed = dict(d["record"], status="too_few_inliers", R=None, t=None)
    views = [PairView(f"p{i}", d["record"]) for i in range(40)]
    views[0] = view_of(d, "p0")
    views[33] = view_of(d, "p33", record=failed)
    views[35] = view_of(d, "p35")  # beyond the first 5, neither flagged nor failed: no figures
    text = write_report(tmp_path / "many.html", views).read_text(encoding="utf-8")
    assert len(decoded_images(parse(text))) == len(FIGURES) + 1  # p0 in full, p33 its matches
    assert text.count("Figures omitted for this pair") == 40 - 6  # p0-p4 and p33 get figures
    text = write_report(tmp_path / "some.html", views, figures_for=["p35", 0]).read_text(encoding="utf-8")
    assert len(decoded_images(parse(text))) == 2 * len(FIGURES)
    # A tight size target: figures are re-encoded smaller to fit.
    four = [view_of(d, f"s{i}") for i in range(4)]
    path = write_report(tmp_path / "four.html", four, max_bytes=700_000)
    assert path.stat().st_size < 700_000
    assert len(decoded_images(parse(path.read_text(encoding="utf-8")))) == 4 * len(FIGURES)


def test_atomic_write_and_unwritable_folders(scene_pair, tmp_path):
    target = tmp_path / "report.html"
    target.write_text("old")
    write_report(target, [PairView("p", scene_pair["record"])])
    assert target.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    assert sorted(os.listdir(tmp_path)) == ["report.html"]
    missing = tmp_path / "nope" / "report.html"
    with pytest.raises(InputError, match=re.escape(str(missing))):
        write_report(missing, [PairView("p", scene_pair["record"])])
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(InputError, match=re.escape(str(blocker / "report.html"))):
        write_report(blocker / "report.html", [PairView("p", scene_pair["record"])])


def test_a_folder_that_cannot_be_written_raises_input_error(scene_pair, tmp_path, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    view = PairView("p", scene_pair["record"])
    if os.geteuid() != 0:
        locked.chmod(0o500)
        try:
            with pytest.raises(InputError, match=re.escape(str(locked / "report.html"))):
                write_report(locked / "report.html", [view])
        finally:
            locked.chmod(0o700)
        assert os.listdir(locked) == []
    # Root ignores the folder mode: the same failure, injected where the temporary file is made.
    import stereo_ro.io._common as common

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(common.tempfile, "mkstemp", refuse)
    with pytest.raises(InputError, match=re.escape(str(locked / "report.html")) + ".*Permission denied"):
        write_report(locked / "report.html", [view])
    assert os.listdir(locked) == []


def test_inconsistent_views_raise(scene_pair):
    d = scene_pair
    with pytest.raises(InputError, match="inliers"):
        pair_figures(view_of(d, inliers=np.ones(3, bool)))
    with pytest.raises(InputError, match="differ in length"):
        pair_figures(view_of(d, points_right=d["pr"][:-1]))
