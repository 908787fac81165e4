"""Property tests (hypothesis): the loaders and solvers either answer or raise InputError, nothing else.

Every test is seeded (``derandomize=True``) so that a failure reproduces on every run.
"""

import json
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from stereo_ro import InputError
from stereo_ro.config import SCHEMA, RigConfig, load_rig_config
from stereo_ro.features import Matches, load_matches
from stereo_ro.minimal import five_pair_solutions
from stereo_ro.robust import STATUSES, estimate_relative_orientation
from stereo_ro.solver import relative_orientation

# Degenerate rays make numpy warn (overflow, 0/0) on the way to an InputError or a status, and
# complex arrays in an .npz are cast with a ComplexWarning: expected here, not failures.
pytestmark = [pytest.mark.filterwarnings("ignore::RuntimeWarning"),
              pytest.mark.filterwarnings("ignore::numpy.exceptions.ComplexWarning")]

SETTINGS = {"deadline": None, "derandomize": True, "suppress_health_check": [HealthCheck.too_slow]}

# ---------------------------------------------------------------------------
# Matches files

# Text that survives UTF-8 encoding (no lone surrogates).
TEXT_CHARS = st.characters(blacklist_categories=("Cs",))
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-1e4, 1e4).map(lambda v: f"{v:.6g}"),
    st.integers(-10**30, 10**30).map(str),
    st.sampled_from(["nan", "NaN", "inf", "-inf", "Infinity", "1e400", "-1e400", "1e-400", "0x10", "1_0",
                     "", " ", "abc", "1,5", '"3"', "'4'", "+5", "-0", ".5", "5."]),
)
HEADER_NAMES = ["x_left", "y_left", "x_right", "y_right", "score", "id", "X_LEFT", "x_left "]


@st.composite
def matches_text(draw):
    """Structured matches-ish text: optional header, rows of random width, commas or whitespace."""
    sep = draw(st.sampled_from([",", " ", "\t", ", ", ";"]))
    ncols = draw(st.integers(0, 7))
    lines = []
    header_kind = draw(st.sampled_from(["none", "good", "shuffled", "partial", "comment", "junk"]))
    if header_kind == "good":
        lines.append(sep.join(["x_left", "y_left", "x_right", "y_right"] + ["score"] * (ncols > 4)))
    elif header_kind == "shuffled":
        lines.append(sep.join(draw(st.permutations(HEADER_NAMES[:ncols + 1] or ["x_left"]))))
    elif header_kind == "partial":
        lines.append(sep.join(draw(st.lists(st.sampled_from(HEADER_NAMES), max_size=6))))
    elif header_kind == "comment":
        lines.append("# x_left,y_left,x_right,y_right")
    elif header_kind == "junk":
        lines.append(draw(st.text(TEXT_CHARS, max_size=30)))
    nrows = draw(st.integers(0, 12))
    for _ in range(nrows):
        width = draw(st.one_of(st.just(ncols), st.integers(0, 7)))
        lines.append(sep.join(draw(st.lists(NUMBERS, min_size=width, max_size=width))))
        if draw(st.integers(0, 9)) == 0:
            lines.append(draw(st.sampled_from(["", "#", "# comment", "   ", "\x00", '"', "\ufeff"])))
    return draw(st.sampled_from(["\n", "\r\n", "\r"])).join(lines)


MATCHES_CONTENT = st.one_of(
    st.text(TEXT_CHARS, max_size=200),
    st.text(st.sampled_from("0123456789.,-+e \n#nainfx_lefty_rightscore"), max_size=300),
    matches_text(),
)


def _check_matches_outcome(path, call):
    try:
        m = call()
    except InputError as exc:
        assert path.name in str(exc), str(exc)
        return None
    assert isinstance(m, Matches)
    for pts in (m.points_left, m.points_right):
        assert pts.dtype == np.float64
        assert pts.ndim == 2 and pts.shape[1] == 2
        assert np.all(np.isfinite(pts))
    assert m.points_left.shape == m.points_right.shape
    assert len(m.points_left) >= 5
    return m


@settings(max_examples=300, **SETTINGS)
@given(content=MATCHES_CONTENT, suffix=st.sampled_from([".csv", ".txt", ".dat", ""]))
@example(content="x_left,y_left,x_right,y_right\n" + "1,2,3,4\n" * 5, suffix=".csv")
@example(content="1 2 3 4\n" * 5, suffix=".txt")
def test_load_matches_text_answers_or_names_the_file(content, suffix):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"matches_prop{suffix}"
        path.write_bytes(content.encode("utf-8"))
        _check_matches_outcome(path, lambda: load_matches(path))


ARRAY = st.one_of(
    st.integers(0, 12).flatmap(lambda n: st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True),
                                                            min_size=2, max_size=2), min_size=n, max_size=n)
                               .map(lambda v: np.array(v, dtype=np.float64).reshape(-1, 2))),
    st.lists(st.floats(-1e6, 1e6), max_size=30).map(np.array),
    st.sampled_from([np.zeros((6, 3)), np.zeros((6, 1, 2)), np.array(["a"] * 12).reshape(6, 2),
                     np.array(3.0), np.ones((6, 2), dtype=complex), np.ones((6, 2), dtype=np.int8),
                     np.ones((0, 2))]),
)


@settings(max_examples=120, **SETTINGS)
@given(left=ARRAY, right=ARRAY, scores=st.one_of(st.none(), ARRAY),
       garbage=st.one_of(st.none(), st.binary(max_size=200)))
def test_load_matches_npz_answers_or_names_the_file(left, right, scores, garbage):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "matches_prop.npz"
        if garbage is not None:
            path.write_bytes(garbage)
        else:
            arrays = {"points_left": left, "points_right": right}
            if scores is not None:
                arrays["scores"] = scores
            np.savez(path, **arrays)
        _check_matches_outcome(path, lambda: load_matches(path))


# ---------------------------------------------------------------------------
# Rig configuration files

KEYS = sorted({"version", *SCHEMA} | {k for s in SCHEMA.values() for k in s} | {"K", "dist", "size", "model"})
SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
    st.text(TEXT_CHARS, max_size=12),
    st.sampled_from(["sift", "orb", "bf", "flann", "1.0", "1.2", "opencv", "a.yml", "pinhole", "fisheye",
                     "same_names", "random", "exact"]),
    st.sampled_from([1, 0, 3, 640, 480, 0.5, 1.5, -1]),
)
VALUES = st.recursive(
    SCALARS,
    lambda children: st.one_of(st.lists(children, max_size=4),
                               st.dictionaries(st.one_of(st.sampled_from(KEYS), st.text(TEXT_CHARS, max_size=6)),
                                               children, max_size=5)),
    max_leaves=20,
)
CAMERA = st.fixed_dictionaries(
    {"K": st.one_of(st.just([[500, 0, 320], [0, 500, 240], [0, 0, 1]]), VALUES),
     "size": st.one_of(st.just([640, 480]), st.lists(st.one_of(st.integers(-5, 5000), st.floats()),
                                                     min_size=0, max_size=3), VALUES)},
    optional={"dist": st.one_of(st.just([0.1, 0, 0, 0]), st.lists(st.floats(), max_size=6), VALUES),
              "model": st.one_of(st.sampled_from(["pinhole", "fisheye"]), VALUES)},
)
SECTION = st.dictionaries(st.sampled_from(KEYS), st.one_of(VALUES, CAMERA), max_size=6)
DOCUMENT = st.one_of(
    VALUES,
    st.fixed_dictionaries({"version": st.one_of(st.just(1), SCALARS)},
                          optional={s: SECTION for s in SCHEMA}),
    st.fixed_dictionaries({"version": st.just(1),
                           "rig": st.fixed_dictionaries({"calibration": st.one_of(st.just("c.yml"), SCALARS)},
                                                        optional={"image_size": VALUES,
                                                                  "baseline_mm": SCALARS})},
                          optional={s: SECTION for s in SCHEMA if s != "rig"}),
    st.fixed_dictionaries({"version": st.just(1),
                           "rig": st.fixed_dictionaries({"left": CAMERA, "right": CAMERA})}),
)
RAW_YAML = st.one_of(
    st.text(TEXT_CHARS, max_size=200),
    st.text(st.sampled_from("version: 1\nrig:\n  calibration: a.yml\t-[]{}&*!|>'\"%@`#,?"), max_size=200),
)


def _check_config_outcome(path, text_bytes):
    try:
        cfg = load_rig_config(path)
    except InputError as exc:
        msg = str(exc)
        # (Whether the message is one line is tested in test_bad_input.py.)
        if re.match(re.escape(str(path)) + r":\d+: ", msg):
            return None
        # read_text's checks name the file but no line (pinned by tests/test_config.py).
        assert msg.startswith(f"{path}: ") and ("file is empty" in msg or "not a UTF-8" in msg), msg
        return None
    assert isinstance(cfg, RigConfig)
    return cfg


@settings(max_examples=250, **SETTINGS)
@given(doc=DOCUMENT, flow=st.booleans())
def test_load_rig_config_dumped_yaml(doc, flow):
    text = yaml.safe_dump(doc, default_flow_style=flow, allow_unicode=True)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "rig_prop.yaml"
        path.write_bytes(text.encode("utf-8"))
        _check_config_outcome(path, text)


@settings(max_examples=250, **SETTINGS)
@given(text=RAW_YAML)
def test_load_rig_config_raw_text(text):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "rig_prop.yaml"
        path.write_bytes(text.encode("utf-8"))
        _check_config_outcome(path, text)


# ---------------------------------------------------------------------------
# Solvers on random rays

# Magnitudes up to 1e300: the rays are scaled by their largest component before the norm, which
# would otherwise overflow beyond about 1.3e154 (the two regression tests at the end of this file).
HUGE = 1e300
COMPONENT = st.one_of(
    st.floats(-10, 10, allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, 1.0, -1.0, 1e-300, -1e-300, 1e-150, HUGE, -HUGE]),
    st.floats(-HUGE, HUGE, allow_nan=False, allow_infinity=False),
)
VECTOR = st.tuples(COMPONENT, COMPONENT, COMPONENT)


@st.composite
def ray_pairs(draw, min_n=5, max_n=40):
    """Two (N, 3) arrays: random, duplicated, zero, colinear, planar, tiny or huge rays."""
    n = draw(st.integers(min_n, max_n))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    kind = draw(st.sampled_from(["drawn", "gaussian", "forward", "duplicates", "colinear", "planar",
                                 "zero", "scaled", "rotation", "few_distinct", "scene", "scene", "scene"]))
    if kind == "drawn":
        l = np.array(draw(st.lists(VECTOR, min_size=n, max_size=n)), dtype=np.float64)
        r = np.array(draw(st.lists(VECTOR, min_size=n, max_size=n)), dtype=np.float64)
        return l, r
    l = rng.normal(size=(n, 3))
    r = rng.normal(size=(n, 3))
    if kind == "scene":  # a real two-view geometry, some pairs replaced by outliers
        from stereo_ro.scene import make_scene

        sc = make_scene(draw(st.sampled_from(["general", "sideways", "forward", "near_planar"])), n=n,
                        sigma_px=draw(st.sampled_from([0.0, 0.5, 2.0])), rng=seed % 1000)
        l, r = sc.rays_left.copy(), sc.rays_right.copy()
        bad = rng.random(n) < draw(st.sampled_from([0.0, 0.2, 0.5]))
        r[bad] = rng.normal(size=(int(bad.sum()), 3))
        return l, r
    if kind == "forward":
        l[:, 2] = np.abs(l[:, 2]) + 2
        r = l + rng.normal(scale=0.05, size=(n, 3))
    elif kind == "duplicates":
        k = draw(st.integers(1, n))
        l[k:] = l[0]
        r[k:] = r[0]
    elif kind == "colinear":
        l[:] = l[0] * rng.uniform(0.5, 2, size=(n, 1))
        r[:] = r[0] * rng.uniform(0.5, 2, size=(n, 1))
    elif kind == "planar":
        l[:, 2] = 0.0
        r[:, 2] = 0.0
    elif kind == "zero":
        l[rng.integers(n)] = 0.0
    elif kind == "scaled":
        l *= 10.0 ** draw(st.integers(-300, 149))
        r *= 10.0 ** draw(st.integers(-300, 149))
    elif kind == "rotation":
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        r = l @ R.T
    elif kind == "few_distinct":
        k = draw(st.integers(1, 5))
        idx = rng.integers(k, size=n)
        l, r = l[:k][idx], r[:k][idx]
    return l, r


def _assert_rotation(R):
    assert R.shape == (3, 3) and np.all(np.isfinite(R))
    assert np.abs(R @ R.T - np.eye(3)).max() <= 1e-9
    assert abs(np.linalg.det(R) - 1.0) <= 1e-9


@settings(max_examples=60, **SETTINGS)
@given(rays=ray_pairs())
def test_relative_orientation_answers_or_raises_input_error(rays):
    l, r = rays
    try:
        ro = relative_orientation(l, r, rng=0)
    except InputError as exc:
        event(f"InputError: {re.sub(r'[0-9]+', 'N', str(exc))}")
        return
    event("result")
    _assert_rotation(ro.R)
    assert ro.t.shape == (3,) and np.all(np.isfinite(ro.t))
    assert abs(np.linalg.norm(ro.t) - 1.0) <= 1e-9


@settings(max_examples=40, **SETTINGS)
@given(rays=ray_pairs())
def test_estimate_relative_orientation_has_a_status_or_raises_input_error(rays):
    l, r = rays
    try:
        out = estimate_relative_orientation(l, r, pixel_scale_left=800.0, pixel_scale_right=800.0, rng=0,
                                            max_samples=200)
    except InputError as exc:
        event(f"InputError: {re.sub(r'[0-9]+', 'N', str(exc))}")
        return
    event(out.status)
    assert out.status in STATUSES
    if out.status in ("ok", "near_planar", "low_parallax", "ambiguous", "ambiguous_twisted_pair"):
        _assert_rotation(out.R)
        assert np.all(np.isfinite(out.t)) and abs(np.linalg.norm(out.t) - 1.0) <= 1e-9
    elif out.status == "pure_rotation":
        _assert_rotation(out.R)  # the rotation is known, the baseline is not
    else:
        assert out.status == "too_few_inliers"


@settings(max_examples=120, **SETTINGS)
@given(rays=ray_pairs(min_n=5, max_n=5))
def test_five_pair_eigen_has_a_status_and_exact_solutions(rays):
    l, r = rays
    try:
        sol = five_pair_solutions(l, r, method="eigen")
    except InputError:
        # Only for rays the input check refuses (zero-length), not for degenerate geometry.
        assert np.any(np.linalg.norm(l, axis=1) <= 1e-300) or np.any(np.linalg.norm(r, axis=1) <= 1e-300)
        event("InputError")
        return
    event(f"{sol.status}, {sol.n_solutions} solutions" if sol.status == "ok" else sol.status)
    assert sol.status in ("ok", "no_real_solution", "degenerate", "incomplete")
    if sol.status == "degenerate":
        assert sol.n_solutions == 0 and sol.message
    if sol.n_solutions:
        assert np.all(np.isfinite(sol.residuals))
        assert np.abs(sol.residuals).max() <= 1e-8
        for R in sol.R:
            _assert_rotation(R)


# ---------------------------------------------------------------------------
# Recorded bugs: rays of finite but huge magnitude


def _general_rays(n=20):
    from stereo_ro.scene import make_scene

    return make_scene("general", n=n, sigma_px=0.0, rng=1)


def test_relative_orientation_is_scale_invariant_for_huge_rays():
    from stereo_ro.geometry import rotation_angle

    s = _general_rays()
    try:
        ro = relative_orientation(s.rays_left * 1e200, s.rays_right, rng=0)
    except InputError:
        return  # refusing the input would be acceptable too
    assert rotation_angle(ro.R, s.R_right_from_left) < 1e-8


def test_relative_orientation_huge_ray_in_degenerate_set_raises_input_error():
    l = np.array([[0, 0, 1]] * 6 + [[0, 0, -1], [0, 0, 1e300], [0, 1, 0]], float)
    r = np.array([[0, 0, 1]] * 5 + [[0, 0, -1]] + [[0, 0, 1]] * 3, float)
    try:
        ro = relative_orientation(l, r, rng=0)
    except InputError:
        return
    _assert_rotation(ro.R)


# ---------------------------------------------------------------------------
# Issue 9, the front end: calibration files, images, and the whole solve of a matches list


CALIBRATION_KEYS = ["M1", "M2", "D1", "D2", "K1", "K2", "camera_matrix", "distortion_coefficients", "image_width",
                    "image_height", "image_width1", "image_height1", "image_width2", "image_height2", "R", "T",
                    "cam0", "cam1", "intrinsics", "distortion_coeffs", "resolution", "rows", "cols", "data", "dt",
                    "format", "model1", "T_units"]
MATRIX_VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6),
                          st.sampled_from([0, 1, 800, -800, 640, 480]))


@st.composite
def calibration_text(draw):
    """FileStorage-, ROS- or Kalibr-like YAML with random keys and (often malformed) values."""
    header = draw(st.sampled_from(["", "%YAML:1.0\n---\n", "%YAML 1.2\n---\n", "%YAML:1.0\n"]))
    lines = []
    for _ in range(draw(st.integers(0, 8))):
        key = draw(st.one_of(st.sampled_from(CALIBRATION_KEYS), st.text(TEXT_CHARS, min_size=1, max_size=6)))
        kind = draw(st.sampled_from(["matrix", "scalar", "list", "mapping", "junk"]))
        if kind == "matrix":
            rows, cols = draw(st.integers(0, 4)), draw(st.integers(0, 4))
            data = draw(st.lists(MATRIX_VALUES, min_size=0, max_size=12))
            lines.append(f"{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: "
                         f"{draw(st.sampled_from(['d', 'f', 'i', 'u', 'x']))}\n   data: {data!r}")
        elif kind == "scalar":
            lines.append(f"{key}: {draw(MATRIX_VALUES)!r}")
        elif kind == "list":
            lines.append(f"{key}: {draw(st.lists(MATRIX_VALUES, max_size=9))!r}")
        elif kind == "mapping":
            lines.append(f"{key}:\n  rows: 3\n  cols: 3\n  data: {draw(st.lists(MATRIX_VALUES, max_size=9))!r}")
        else:
            lines.append(draw(st.text(TEXT_CHARS, max_size=20)))
    return header + "\n".join(lines) + "\n"


@settings(max_examples=150, **SETTINGS)
@given(text=st.one_of(calibration_text(), RAW_YAML), suffix=st.sampled_from([".yml", ".yaml", ".json", ".txt"]))
@example(text="%YAML:1.0\n---\nM1: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [800, 0, 640, 0, 800, "
              "480, 0, 0, 1]\nD1: [0, 0, 0, 0, 0]\nM2: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: "
              "[800, 0, 640, 0, 800, 480, 0, 0, 1]\nD2: [0, 0, 0, 0, 0]\nM1: 3\n", suffix=".yml")
@example(text="%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [800, 0, "
              "640, 0, 800, 480, 0, 0, 1]\ndistortion_coefficients: [0.1, 0, 0, 0, 0]\n", suffix=".yml")
def test_read_calibration_answers_or_names_the_file(text, suffix):
    from stereo_ro.io import Calibration, read_calibration

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"calib_prop{suffix}"
        path.write_bytes(text.encode("utf-8"))
        try:
            cal = read_calibration(path, size=(1280, 960))
        except InputError as exc:
            assert str(path) in str(exc), str(exc)
            event("InputError")
            return
        event("read")
        assert isinstance(cal, Calibration)
        assert np.all(np.isfinite(cal.left.K)) and cal.left.fx > 0 and cal.left.fy > 0


@pytest.fixture(scope="module")
def png_and_jpeg():
    import cv2

    img = (np.random.default_rng(0).random((40, 48)) * 255).astype(np.uint8)
    return cv2.imencode(".png", img)[1].tobytes(), cv2.imencode(".jpg", img)[1].tobytes()


@settings(max_examples=120, **{**SETTINGS, "suppress_health_check": [HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture]})
@given(which=st.sampled_from([0, 1]), cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0, 1),
                                                                                         st.integers(0, 255)),
                                                                               max_size=4),
       suffix=st.sampled_from([".png", ".jpg", ".tif", ""]))
def test_load_image_answers_or_names_the_file(png_and_jpeg, which, cut, flips, suffix, capfd):
    """Cut or damaged PNG/JPEG bytes: an image of the right size, or one InputError line; the
    decoders' messages never reach the real stderr."""
    from stereo_ro.features import load_image

    data = bytearray(png_and_jpeg[which][: int(len(png_and_jpeg[which]) * cut)])
    for where, value in flips:
        if data:
            data[min(len(data) - 1, int(where * len(data)))] = value
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"img_prop{suffix}"
        path.write_bytes(bytes(data))
        capfd.readouterr()
        try:
            img = load_image(path, name=None)
        except InputError as exc:
            assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc), str(exc)
            event("InputError")
        else:
            event("image")
            assert img.shape[:2] == (40, 48)
        assert capfd.readouterr().err == ""


@st.composite
def pixel_matches(draw):
    from stereo_ro.scene import make_scene

    s = make_scene("general", n=draw(st.integers(5, 40)), sigma_px=draw(st.sampled_from([0.0, 1.0, 30.0])),
                   rng=draw(st.integers(0, 3)))
    pl, pr = s.pixels_left.copy(), s.pixels_right.copy()
    kind = draw(st.sampled_from(["clean", "shuffled", "repeated", "outside", "nan", "huge", "same_point"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    if kind == "shuffled":
        pr = pr[rng.permutation(len(pr))]
    elif kind == "repeated":
        idx = rng.integers(draw(st.integers(1, 6)), size=len(pl))
        pl, pr = pl[idx], pr[idx]
    elif kind == "outside":
        k = draw(st.integers(1, len(pl)))
        pl[:k] *= draw(st.sampled_from([-1.0, 2.0, 1e6]))
    elif kind == "nan":
        pl[draw(st.integers(0, len(pl) - 1)), draw(st.integers(0, 1))] = draw(st.sampled_from([np.nan, np.inf]))
    elif kind == "huge":
        pr[0] = 1e300
    elif kind == "same_point":
        pl[:] = pl[0]
    return pl, pr, s


@settings(max_examples=25, **SETTINGS)
@given(m=pixel_matches(), dist=st.sampled_from([[], [-0.1, 0.01, 0, 0], [-1.0, 0, 0, 0]]))
def test_solve_matches_writes_a_status_or_raises_input_error_and_writes_nothing(m, dist):
    """The front end of `stereo-ro solve`: a result with a status in result.json, or an InputError
    with nothing written (no folder, no temporary)."""
    from stereo_ro.camera import Camera
    from stereo_ro.pipeline import solve_matches

    pl, pr, s = m
    try:
        cams = (Camera(s.K_left, dist, s.size_left), Camera(s.K_right, np.zeros(5), s.size_right))
    except InputError:
        return
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "run"
        try:
            record = solve_matches(pl, pr, cams, out_dir=out, rng=0)
        except InputError as exc:
            event(f"InputError: {re.sub(r'[0-9.e+-]+', 'N', str(exc))[:60]}")
            assert not out.exists()
        else:
            event(record["status"])
            assert record["status"] in STATUSES
            assert json.loads((out / "result.json").read_text())["status"] == record["status"]
        assert not [p for p in Path(d).iterdir() if p.name.startswith(".")]
