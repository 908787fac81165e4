"""stereo_ro.features: detectors and matching on rendered pairs, targets, image types, matches files.

Accuracy bounds on rendered pairs are measured fractions of matches within 2 px of the
exact transfer (stereo_ro.render), with a margin: SIFT 0.98, AKAZE 0.94, BRISK 0.88,
ORB 0.87 on seed 2. Target corners are held to 0.1 px of their projected truth
(measured at most 0.055 px for refined chessboard corners and 0.08 px for ChArUco: the
renderer is exact and the corner refiners sub-pixel).
"""


import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from stereo_ro import InputError
from stereo_ro.camera import Camera
from stereo_ro.features import (
    SIFT_OFFSET_PX,
    Matches,
    available_detectors,
    charuco_correspondences,
    chessboard_correspondences,
    detect_and_match,
    load_matches,
    save_matches,
    to_grey8,
)
from stereo_ro.render import TexturedPlane, box_room, default_cameras, render_scene, render_views


from shared_data import CHESSBOARD, needs_chessboard


@pytest.fixture(scope="module")
def scene():
    return render_scene(seed=2)


@pytest.fixture(scope="module")
def small():
    """The default rig at half resolution (320x240 and 400x300): quicker for option tests."""
    cams, poses = default_cameras()
    half = []
    for c in cams:
        K = c.K.copy()
        K[:2] *= 0.5
        K[:2, 2] -= 0.25  # pixel centres at integers: (c + 0.5) / 2 - 0.5
        half.append(Camera(K, c.dist, (c.width // 2, c.height // 2)))
    return render_views(box_room(2), half, poses, seed=2)


def transfer_errors(scene, m):
    """Distance (px) of each matched right point from the exact transfer of its left point."""
    _, pr, _, k = scene.correspondences(0, 1, m.points_left)
    err = np.full(len(m), np.inf)
    err[k] = np.linalg.norm(pr - m.points_right[k], axis=1)
    return err


# ---------------------------------------------------------------------------
# Detectors and matching


def test_the_wheel_offers_the_classic_detectors():
    names = available_detectors()
    assert {"sift", "orb", "akaze", "brisk"} <= set(names)
    assert "surf" not in names or cv2.xfeatures2d.SURF_create() is not None
    with pytest.raises(InputError, match="detector: 'nope' is not available"):
        detect_and_match(np.zeros((64, 64), np.uint8), np.zeros((64, 64), np.uint8), "nope")


@pytest.mark.parametrize("detector, norm, min_fraction, min_matches", [
    ("sift", "L2", 0.95, 800),
    ("akaze", "HAMMING", 0.88, 400),
    ("brisk", "HAMMING", 0.8, 600),
    ("orb", "HAMMING", 0.8, 1500),
])
def test_matches_on_a_rendered_pair_agree_with_the_true_geometry(scene, detector, norm, min_fraction, min_matches):
    m = detect_and_match(*scene.images, detector)
    assert m.info["norm"] == norm
    assert len(m) >= min_matches
    assert m.points_left.dtype == np.float64 and m.points_left.shape == (len(m), 2)
    assert np.mean(transfer_errors(scene, m) < 2.0) >= min_fraction
    assert np.all(np.diff(m.scores) >= 0) and np.all(m.scores < 0.8)  # sorted, ratio test applied


def test_sift_offset_is_measured_and_corrected(small):
    """OpenCV SIFT's +0.25 px (opencv/opencv#23123): match an image with itself turned by
    180 degrees, where x -> w - 1 - x exactly. Unbiased points satisfy x + x' = w - 1."""
    img = small.images[1]
    h, w = img.shape
    turned = np.ascontiguousarray(img[::-1, ::-1])
    for correct, expected in ((False, 2 * SIFT_OFFSET_PX), (True, 0.0)):
        m = detect_and_match(img, turned, correct_sift_offset=correct)
        s = m.points_left + m.points_right - [w - 1, h - 1]
        good = np.all(np.abs(s - np.median(s, axis=0)) < 1.0, axis=1)
        assert good.sum() > 300
        assert_allclose(np.median(s[good], axis=0), [expected, expected], atol=0.03)


def test_matching_is_deterministic_and_flann_agrees_with_brute_force(small):
    a = detect_and_match(*small.images)
    b = detect_and_match(*small.images)
    assert np.array_equal(a.points_left, b.points_left) and np.array_equal(a.points_right, b.points_right)
    f1 = detect_and_match(*small.images, matcher="flann")
    f2 = detect_and_match(*small.images, matcher="flann")
    assert np.array_equal(f1.points_left, f2.points_left)
    exact = set(map(tuple, np.c_[a.points_left, a.points_right]))
    approx = set(map(tuple, np.c_[f1.points_left, f1.points_right]))
    assert len(exact & approx) > 0.95 * len(exact)
    o = detect_and_match(*small.images, "orb", matcher="flann")  # LSH for binary descriptors
    assert np.mean(transfer_errors(small, o) < 2.0) > 0.8


def test_exact_nearest_neighbour_equals_brute_force_with_ties_to_the_first():
    from stereo_ro.features import _nearest

    rng = np.random.default_rng(7)
    # SIFT-like descriptors: integers 0..255 (OpenCV stores them as float32), plus exact
    # duplicates so that ties occur; brute force in float64 keeps the first of a tie.
    b = rng.integers(0, 256, size=(400, 128)).astype(np.float32)
    b[200:210] = b[100:110]
    a = np.concatenate([b[100:110], rng.integers(0, 256, size=(300, 128)).astype(np.float32)])
    d2 = ((a[:, None, :].astype(np.float64) - b[None].astype(np.float64)) ** 2).sum(axis=2)
    expected = np.argmin(d2, axis=1)
    assert np.array_equal(_nearest(a, b, cv2.NORM_L2, "bf"), expected)
    assert np.array_equal(expected[:10], np.arange(100, 110))  # the tie went to the first copy


def test_flann_search_equals_opencvs_flann_matcher(small):
    from stereo_ro.features import FLANN_SEED, _knn, create_detector

    det, _ = create_detector("sift")
    _, da = det.detectAndCompute(to_grey8(small.images[0]), None)
    _, db = det.detectAndCompute(to_grey8(small.images[1]), None)
    idx, dist = _knn(da, db, cv2.NORM_L2, "flann")
    cv2.setRNGSeed(FLANN_SEED)
    knn = cv2.FlannBasedMatcher(dict(algorithm=1, trees=4), dict(checks=64)).knnMatch(da, db, k=2)
    assert np.array_equal(idx, [[m.trainIdx for m in row] for row in knn])
    assert np.array_equal(dist, [[m.distance for m in row] for row in knn])  # bit for bit


def test_ratio_mutual_unique_and_cap(small):
    loose = detect_and_match(*small.images, ratio=1.0, mutual=False, unique_points=False)
    ratio = detect_and_match(*small.images, ratio=0.6, mutual=False, unique_points=False)
    mutual = detect_and_match(*small.images, ratio=0.6, mutual=True, unique_points=False)
    unique = detect_and_match(*small.images, ratio=0.6, mutual=True, unique_points=True)
    assert len(loose) > len(ratio) > len(mutual) >= len(unique) > 300
    assert np.all(ratio.scores < 0.6)
    key = lambda m: set(map(tuple, np.c_[m.points_left, m.points_right]))  # noqa: E731
    assert key(unique) <= key(mutual) <= key(ratio) <= key(loose)
    for pts in (unique.points_left, unique.points_right):
        assert len(np.unique(pts, axis=0)) == len(pts)
    # Without the mutual check SIFT repeats points (one keypoint per orientation, many-to-one).
    assert len(np.unique(ratio.points_right, axis=0)) < len(ratio)
    capped = detect_and_match(*small.images, max_features=300)
    assert max(capped.info["keypoints"]) <= 300 and 0 < len(capped) < len(unique)


def test_masks_restrict_detection(small):
    h, w = small.images[0].shape
    mask = np.zeros((h, w), np.uint8)
    mask[:, w // 2:] = 1
    m = detect_and_match(*small.images, mask_left=mask)
    assert len(m) > 200 and m.points_left[:, 0].min() >= w // 2 - 1
    with pytest.raises(InputError, match="mask_right: shape"):
        detect_and_match(*small.images, mask_right=mask)


def test_colour_16_bit_and_float_images_give_the_grey_result(small):
    grey_l, grey_r = small.images
    grey_l = grey_l.copy()
    grey_l[0, 0], grey_l[0, 1] = 0, 255  # full range: the 16-bit scaling is then exact
    ref = detect_and_match(grey_l, grey_r)
    colour_l = cv2.cvtColor(grey_l, cv2.COLOR_GRAY2BGR)
    assert np.array_equal(to_grey8(colour_l), grey_l)
    wide = grey_l.astype(np.uint16) * 257
    assert np.array_equal(to_grey8(wide), grey_l)
    twelve = (grey_l.astype(np.uint16) * 16)  # a 12-bit sensor in a 16-bit container
    assert np.array_equal(to_grey8(twelve), grey_l)
    assert np.array_equal(to_grey8(grey_l.astype(np.float32) / 255.0), grey_l)
    for left in (colour_l, wide, cv2.cvtColor(colour_l, cv2.COLOR_BGR2BGRA)):
        m = detect_and_match(left, grey_r)
        assert np.array_equal(m.points_left, ref.points_left)
    with pytest.raises(InputError, match="img_left: expected a"):
        detect_and_match(np.zeros((10, 10, 2), np.uint8), grey_r)
    with pytest.raises(InputError, match="unsupported pixel type"):
        to_grey8(np.zeros((10, 10), bool))


def test_image_paths_are_read_and_missing_files_named(scene, tmp_path):
    p = tmp_path / "left.png"
    cv2.imwrite(str(p), scene.images[0])
    assert np.array_equal(to_grey8(p), scene.images[0])
    with pytest.raises(InputError, match="img_right: .*nothing.png: no such file"):
        detect_and_match(p, tmp_path / "nothing.png")


def test_flat_images_give_no_matches_not_an_error():
    flat = np.full((100, 100), 128, np.uint8)
    m = detect_and_match(flat, flat)
    assert len(m) == 0 and m.points_left.shape == (0, 2)


# ---------------------------------------------------------------------------
# Calibration targets


def board_scene(texture, width, height, distance=0.75):
    """A target texture on a plane in front of the default rig, inside a textured room."""
    tex = cv2.GaussianBlur(texture.astype(np.float32), (0, 0), 1.0)
    origin = np.array([-width / 2 + 0.1, -height / 2, distance])
    board = TexturedPlane(origin, [1, 0, 0], [0, 1, 0], width, height, tex)
    cams, poses = default_cameras()
    return render_views(box_room(0, panel=False) + [board], cams, poses, noise_sigma=1.0), origin


def test_chessboard_corners_of_a_rendered_board_match_their_projection():
    cols, rows, square = 9, 6, 0.03
    texels = 100  # per square
    ii, jj = np.meshgrid(np.arange((rows + 1) * texels) // texels, np.arange((cols + 1) * texels) // texels,
                         indexing="ij")
    tex = np.where((ii + jj) % 2 == 0, 0.1, 0.9)
    border = np.full((tex.shape[0] + 2 * texels, tex.shape[1] + 2 * texels), 0.9)
    border[texels:-texels, texels:-texels] = tex  # a white margin, as printed boards have
    W, H = border.shape[1] / texels * square, border.shape[0] / texels * square
    s, origin = board_scene(border, W, H)
    m = chessboard_correspondences(*s.images, (cols, rows))
    assert len(m) == cols * rows and np.array_equal(m.ids, np.arange(cols * rows))
    assert not m.info["reversed_right"]
    # Inner corner (i, j) sits at (i + 2, j + 2) squares from the board's corner.
    i, j = np.meshgrid(np.arange(cols), np.arange(rows))
    P = origin + np.c_[(i.ravel() + 2) * square, (j.ravel() + 2) * square, np.zeros(i.size)]
    for view, pts in zip((0, 1), (m.points_left, m.points_right)):
        truth, ok = s.project(view, P)
        assert ok.all()
        # OpenCV may number the board from either end; the ids agree between the views.
        err = min(np.abs(truth - pts).max(), np.abs(truth[::-1] - pts).max())
        assert err < 0.1, err
    with pytest.raises(InputError, match="img_left: no 9x6 chessboard found"):
        chessboard_correspondences(np.full((100, 100), 90, np.uint8), s.images[1])


def test_charuco_corners_of_a_rendered_board_match_their_projection():
    board = cv2.aruco.CharucoBoard((7, 5), 0.04, 0.03, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100))
    tex = board.generateImage((1400, 1000), marginSize=0).astype(np.float64) / 255.0
    s, origin = board_scene(0.1 + 0.8 * tex, 0.28, 0.20)
    m = charuco_correspondences(*s.images, board)
    assert len(m) == 24 and np.array_equal(m.ids, np.arange(24))
    obj = board.getChessboardCorners()[m.ids]
    P = origin + np.c_[obj[:, 0], obj[:, 1], np.zeros(len(obj))]
    for view, pts in zip((0, 1), (m.points_left, m.points_right)):
        truth, ok = s.project(view, P)
        assert ok.all() and np.abs(truth - pts).max() < 0.1
    with pytest.raises(InputError, match="img_right: no ChArUco corners found"):
        charuco_correspondences(s.images[0], np.full((200, 200), 90, np.uint8), board)
    with pytest.raises(InputError, match="board: expected cv2.aruco.CharucoBoard"):
        charuco_correspondences(*s.images, "board")


@needs_chessboard
def test_chessboard_sb_agrees_with_the_shared_sub_pixel_corners():
    z = np.load(CHESSBOARD / "corners.npz")
    for k in (1, 13):
        m = chessboard_correspondences(CHESSBOARD / f"images/left{k:02d}.jpg",
                                       CHESSBOARD / f"images/right{k:02d}.jpg", (9, 6))
        i = int(np.flatnonzero(z["ids"] == k)[0])
        for pts, ref in ((m.points_left, z["left"][i]), (m.points_right, z["right"][i])):
            ref = ref.reshape(-1, 2)
            # findChessboardCornersSB numbers this board from the other end than the
            # classic detector that made corners.npz; both views alike. Measured over 5
            # pairs: within 0.25 px, median 0.03-0.08 px (the refinement windows differ).
            err = np.linalg.norm(pts - ref[::-1], axis=1)
            assert err.max() < 0.4 and np.median(err) < 0.12, (k, err.max(), np.median(err))


# ---------------------------------------------------------------------------
# Matches files


def write(path, text):
    path.write_text(text)
    return path


ROWS = [[10.5, 20.25, 11.0, 19.0], [30.0, 40.0, 31.5, 41.0], [50.0, 60.0, 52.0, 61.0],
        [70.0, 80.0, 71.0, 79.5], [90.0, 100.0, 91.0, 99.0], [1.0, 2.0, 3.0, 4.0]]


def test_csv_with_header_in_any_order_and_extra_columns(tmp_path):
    lines = ["id,score,y_right,x_right,y_left,x_left,comment"]
    for k, (xl, yl, xr, yr) in enumerate(ROWS):
        lines.append(f"{k},{0.1 * k},{yr},{xr},{yl},{xl},row {k}")
    m = load_matches(write(tmp_path / "m.csv", "# exported\n" + "\n".join(lines) + "\n"))
    assert_allclose(np.c_[m.points_left, m.points_right], ROWS)
    assert_allclose(m.scores, 0.1 * np.arange(6))
    plain = load_matches(write(tmp_path / "plain.txt", "x_left,y_left,x_right,y_right\n"
                               + "\n".join(",".join(map(str, r)) for r in ROWS)))
    assert_allclose(plain.points_right, np.array(ROWS)[:, 2:]) and np.all(np.isnan(plain.scores))


def test_headers_as_comments_or_plain_names(tmp_path):
    body = "\n".join(",".join(map(str, r)) for r in ROWS)
    m = load_matches(write(tmp_path / "c.csv", "# from a tool\n# x_left,y_left,x_right,y_right\n" + body))
    assert_allclose(np.c_[m.points_left, m.points_right], ROWS)
    text = "x_left y_left x_right y_right\n" + "\n".join(" ".join(map(str, r)) for r in ROWS)
    assert_allclose(load_matches(write(tmp_path / "w.txt", text)).points_left, np.array(ROWS)[:, :2])


def test_whitespace_text_and_npz(tmp_path):
    text = "# x_left y_left x_right y_right\n\n" + "\n".join("  ".join(map(str, r)) + "\t" for r in ROWS)
    m = load_matches(write(tmp_path / "m.txt", text))
    assert_allclose(np.c_[m.points_left, m.points_right], ROWS)
    a = np.array(ROWS)
    np.savez(tmp_path / "m.npz", points_left=a[:, :2].reshape(-1, 1, 2), points_right=a[:, 2:])
    z = load_matches(tmp_path / "m.npz")
    assert_allclose(z.points_left, a[:, :2]) and z.points_left.dtype == np.float64


@pytest.mark.parametrize("suffix", [".csv", ".npz", ".txt"])
def test_save_and_load_round_trip(tmp_path, suffix):
    rng = np.random.default_rng(0)
    m = Matches(rng.uniform(0, 640, (20, 2)), rng.uniform(0, 640, (20, 2)), rng.uniform(0, 1, 20))
    back = load_matches(save_matches(tmp_path / f"m{suffix}", m))
    assert np.array_equal(back.points_left, m.points_left) and np.array_equal(back.points_right, m.points_right)
    if suffix != ".txt":
        assert np.array_equal(back.scores, m.scores)


@pytest.mark.parametrize("name, content, message", [
    ("missing.csv", None, r"missing.csv: no such file"),
    ("h.csv", "xl,yl,xr,yr\n1,2,3,4\n", r"h.csv: line 1: header must name x_left,y_left,x_right,y_right"),
    ("c.csv", "x_left,y_left,x_right,y_right\n" + "1,2,3,4\n" * 5 + "1,2,3\n", r"c.csv: line 7: expected 4 columns"),
    ("n.csv", "x_left,y_left,x_right,y_right\n" + "1,2,3,4\n" * 5 + "1,nan,3,4\n",
     r"n.csv: 1 row\(s\) contain NaN or inf \(first: data row 6\)"),
    ("f.csv", "x_left,y_left,x_right,y_right\n" + "1,2,3,4\n" * 4, r"f.csv: 4 correspondence\(s\), need at least 5"),
    ("w.txt", "1 2 3 4\n" * 5 + "1 2 3 4 5\n", r"w.txt: line 6: expected 4 columns"),
    ("a.txt", "1 2 3 4\n" * 5 + "1 2 x 4\n", r"a.txt: line 6: 'x' is not a number"),
    ("e.txt", "# nothing\n\n", r"e.txt: no data"),
])
def test_bad_matches_files_raise_one_line_naming_the_file(tmp_path, name, content, message):
    p = tmp_path / name
    if content is not None:
        p.write_text(content)
    with pytest.raises(InputError, match=message) as err:
        load_matches(p)
    assert "\n" not in str(err.value)


def test_bad_npz_files(tmp_path):
    np.savez(tmp_path / "k.npz", left=np.zeros((6, 2)), points_right=np.zeros((6, 2)))
    with pytest.raises(InputError, match=r"k.npz: missing array\(s\) points_left"):
        load_matches(tmp_path / "k.npz")
    np.savez(tmp_path / "s.npz", points_left=np.zeros((6, 2)), points_right=np.zeros((5, 2)))
    with pytest.raises(InputError, match=r"s.npz: points_left \(6, 2\) and points_right \(5, 2\)"):
        load_matches(tmp_path / "s.npz")
    (tmp_path / "z.npz").write_text("not a zip")
    with pytest.raises(InputError, match=r"z.npz: not an .npz file \(no zip header\)"):
        load_matches(tmp_path / "z.npz")


def test_large_images_are_detected_on_a_reduced_level_and_mapped_back_to_full_resolution():
    """Issue 17: an image above max_detect_pixels is detected on an INTER_AREA level; its points come
    back in full-resolution pixels (OpenCV's centres: x_full = (x + 0.5) / s - 0.5). The right image
    here *is* the left's reduced level, so its keypoints are the left's, and the mapping is exact."""
    from stereo_ro.features import detect_and_match

    rng = np.random.default_rng(3)
    big = cv2.GaussianBlur((rng.random((1200, 1800)) * 255).astype(np.uint8), (0, 0), 2.5)
    m = detect_and_match(big, big, max_features=1500, max_detect_pixels=None)
    assert m.info["detection_scale"] == (1.0, 1.0)
    limit = 400_000
    m = detect_and_match(big, big, max_features=1500, max_detect_pixels=limit)
    sx = m.info["detection_scale"][0]
    w, h = m.info["detection_size"][0]
    assert w * h <= limit * 1.01 and abs(sx - w / 1800) < 1e-12 and sx < 0.5
    small = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
    m = detect_and_match(big, small, max_features=1500, max_detect_pixels=limit, ratio=0.7)
    assert m.info["detection_scale"][1] == 1.0 and len(m) > 100
    s = np.array([w / 1800, h / 1200])
    np.testing.assert_allclose(m.points_left, (m.points_right + 0.5) / s - 0.5, atol=1e-9)
    # A shifted copy: the matches, found at the reduced level, give the shift in full-resolution pixels
    # to the detector's accuracy there (about 0.1 px at the level, 0.1 / s at full resolution).
    shifted = np.zeros_like(big)
    shifted[7:, 12:] = big[:-7, :-12]
    m = detect_and_match(big, shifted, max_features=1500, max_detect_pixels=limit)
    d = m.points_right - m.points_left - [12, 7]
    assert len(m) > 100 and np.median(np.linalg.norm(d, axis=1)) < 3 * 0.1 / s.min()
