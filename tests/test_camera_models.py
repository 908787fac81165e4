"""The wide central models of stereo_ro.camera: double sphere, EUCM and Mei's unified model.

Tolerances, as in tests/test_camera.py: round trips pixel -> ray -> pixel to 1e-9 px (ds and
eucm invert in closed form, to float64 round-off times the map's condition; omni's
distortion is removed to 1e-10 px by UNDISTORT_CRITERIA); rays to 1e-12 rad. Jacobians are
compared with central differences of step 1e-3 px at 1e-6 relative (truncation h^2 / 6
times the third derivative, rounding 1e-16 / 1e-3). Identities between models with a shared
special case (pinhole, unified) hold to float64 round-off, 1e-12 relative.
"""

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from stereo_ro import InputError
from stereo_ro.camera import ROUND_TRIP_TOLERANCE_PX, Camera

# Basalt's own calibrations of the TUM VI 512x512 cam0 (VladyslavUsenko/basalt,
# data/tumvi_512_ds_calib.json and data/tumvi_512_eucm_calib.json): the same lens, fitted
# with both models, in the files' "intrinsics" blocks (fx, fy, cx, cy, xi, alpha / alpha, beta).
TUMVI_DS = Camera([[158.28600034966977, 0, 254.96116578191653], [0, 158.2743455478755, 256.8894394501779],
                   [0, 0, 1]], [-0.17213086034353243, 0.5931177593944744], (512, 512), "ds")
TUMVI_EUCM = Camera([[191.14799836282189, 0, 254.9585771534443], [0, 191.13150963902818, 256.88154645599448],
                     [0, 0, 1]], [0.6291060881178562, 1.0418067381860868], (512, 512), "eucm")
# Kalibr's wiki (yaml-formats, the camchain example): cam0 pinhole-radtan and cam1
# omni-radtan of the same 752x480 stereo rig; omni intrinsics [xi fu fv pu pv], radtan [k1 k2 r1 r2].
KALIBR_OMNI = Camera([[833.006, 0, 373.850], [0, 830.345, 253.749], [0, 0, 1]],
                     [0.80065662, -0.33518750, 0.13211436, 0.00055967, 0.00057686], (752, 480), "omni")
KALIBR_PINHOLE = Camera([[461.629, 0, 362.680], [0, 460.152, 246.049], [0, 0, 1]],
                        [-0.27695497, 0.06712482, 0.00087538, 0.00011556], (752, 480))
# A 1.4-xi Mei fisheye (xi > 1: the domain ends at z = -|X| / xi) with moderate distortion.
OMNI_WIDE = Camera([[300.0, 0, 320.0], [0, 301.0, 240.0], [0, 0, 1]], [1.4, -0.05, 0.01, 0.0004, -0.0003],
                   (640, 480), "omni")


def wide_cameras():
    return [pytest.param(TUMVI_DS, id="ds-tumvi"), pytest.param(TUMVI_EUCM, id="eucm-tumvi"),
            pytest.param(KALIBR_OMNI, id="omni-kalibr"), pytest.param(OMNI_WIDE, id="omni-wide")]


def image_pixels(cam, n=3000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform([-0.5, -0.5], np.array(cam.size) - 0.5, size=(n, 2))


def sphere_rays(n, max_deg, seed):
    rng = np.random.default_rng(seed)
    theta = np.arccos(rng.uniform(np.cos(np.deg2rad(max_deg)), 1.0, n))
    phi = rng.uniform(0.0, 2 * np.pi, n)
    return np.c_[np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)]


def valid_pixels(cam, n, seed):
    pix = image_pixels(cam, n, seed)
    return pix[cam.pixels_to_rays(pix, return_valid=True)[2]]


# ---------------------------------------------------------------------------
# Conventions


def test_convention_ds_and_eucm_parameter_orders_are_basalts_and_kalibrs():
    """dist = [xi, alpha] (ds) and [alpha, beta] (eucm).

    Sources: Basalt's headers (basalt-headers, include/basalt/camera/double_sphere_camera.hpp:
    parameters [fx, fy, cx, cy, xi, alpha], xi in [-1, 1], alpha in [0, 1];
    extended_camera.hpp: [fx, fy, cx, cy, alpha, beta]); Kalibr's wiki (Supported-models: ds
    intrinsics [xi alpha fu fv pu pv], eucm [alpha beta fu fv pu pv]). Basalt calibrated the same
    TUM VI lens with both models: read in these orders the two calibrations agree to a tenth of a
    pixel out to 95 deg off axis; swapped, each is refused (alpha out of its range).
    """
    rays = sphere_rays(5000, 95.0, seed=1)
    d = np.linalg.norm(TUMVI_DS.rays_to_pixels(rays) - TUMVI_EUCM.rays_to_pixels(rays), axis=1)
    assert np.median(d) < 0.05 and d.max() < 0.2  # measured 0.010 and 0.107 px
    # A fisheye of more than 180 degrees: the image corners hold rays beyond 90 deg (116 deg).
    edge = np.array([[0.0, 0.0], [511.0, 511.0]])
    for cam in (TUMVI_DS, TUMVI_EUCM):
        r, _ = cam.pixels_to_rays(edge)
        assert np.all(r[:, 2] < 0)
    with pytest.raises(InputError, match=r"order \[xi, alpha\]"):
        Camera(TUMVI_DS.K, TUMVI_DS.dist[::-1], (512, 512), "ds")
    with pytest.raises(InputError, match=r"order \[alpha, beta\]"):
        Camera(TUMVI_EUCM.K, TUMVI_EUCM.dist[::-1], (512, 512), "eucm")


def test_convention_omni_is_cv2_omnidir_and_kalibr_with_xi_first():
    """dist = [xi, k1, k2, p1, p2]: Kalibr's omni intrinsics [xi fu fv pu pv] with radtan [k1 k2 r1 r2]
    (Kalibr wiki, Supported-models and yaml-formats); cv2.omnidir takes the same xi separately and
    D = (k1, k2, p1, p2) (OpenCV's omnidir.hpp).

    Our rays agree with cv2.omnidir.undistortPoints (which returns x / z for rays in front),
    and Kalibr's example omni camera sees the field of its pinhole sibling on the same rig
    (the edge midpoints within 3.1 degrees of each other; with xi read as fu the field would be
    hundreds of times wider, and the 0.8 px focal length is refused by nothing but sense).
    """
    cam = KALIBR_OMNI
    pix = image_pixels(cam, 2000, seed=2)
    rays, _ = cam.pixels_to_rays(pix)
    x = cv2.omnidir.undistortPoints(pix.reshape(-1, 1, 2), cam.K, cam.dist[1:].reshape(1, 4),
                                    np.array([[cam.dist[0]]]), np.eye(3)).reshape(-1, 2)
    assert np.abs(rays[:, :2] / rays[:, 2:3] - x).max() < 1e-9 * np.abs(x).max()
    p, _ = cv2.omnidir.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K,
                                     float(cam.dist[0]), cam.dist[1:].reshape(1, 4))
    assert np.abs(p.reshape(-1, 2) - pix).max() < 1e-9
    mids = np.array([[-0.5, 240.0], [751.5, 240.0], [376.0, -0.5], [376.0, 479.5]])
    angles = [np.rad2deg(np.arccos(c.pixels_to_rays(mids)[0][:, 2])) for c in (cam, KALIBR_PINHOLE)]
    assert np.abs(angles[0] - angles[1]).max() < 3.5  # measured 1.5, 1.2, 1.0, 0.8 deg


# ---------------------------------------------------------------------------
# Validation and repr


@pytest.mark.parametrize("model, dist, word", [
    ("ds", [0.1], "dist: the ds model takes 2 coefficients (xi, alpha), got 1"),
    ("ds", None, "dist: the ds model takes 2 coefficients"),
    ("ds", [-1.0, 0.5], "dist: the ds model needs -1 < xi <= 1 and 0 <= alpha <= 1"),
    ("ds", [0.1, 1.2], "got xi=0.1, alpha=1.2"),
    ("eucm", [0.5, 1.0, 0.0], "dist: the eucm model takes 2 coefficients (alpha, beta), got 3"),
    ("eucm", [0.5, 0.0], "dist: the eucm model needs 0 <= alpha <= 1 and beta > 0"),
    ("eucm", [-0.1, 1.0], "got alpha=-0.1, beta=1"),
    ("omni", [1.0, 0.0, 0.0, 0.0], "dist: the omni model takes 5 coefficients (xi, k1, k2, p1, p2), got 4"),
    ("omni", [-0.5, 0.0, 0.0, 0.0, 0.0], "dist: the omni model needs xi >= 0"),
    ("omni", [0.5, np.nan, 0.0, 0.0, 0.0], "dist: contains NaN or inf"),
])
def test_bad_wide_cameras_raise_one_clear_input_error(model, dist, word):
    with pytest.raises(InputError) as err:
        Camera(np.array([[300.0, 0, 320], [0, 300, 240], [0, 0, 1]]), dist, (640, 480), model)
    assert word in str(err.value)
    assert "\n" not in str(err.value)


def test_repr_names_the_coefficients():
    assert repr(TUMVI_DS) == ("Camera(model='ds', fx=158.286, fy=158.274, cx=254.961, cy=256.889, "
                              "dist=[xi=-0.172131, alpha=0.593118], size=(512, 512))")
    assert "dist=[alpha=0.629106, beta=1.04181]" in repr(TUMVI_EUCM)
    assert "dist=[xi=0.800657, k1=-0.335188, k2=0.132114, p1=0.00055967, p2=0.00057686]" in repr(KALIBR_OMNI)


# ---------------------------------------------------------------------------
# Round trips and Jacobians


@pytest.mark.parametrize("cam", wide_cameras())
def test_pixels_rays_pixels_round_trip(cam):
    pix = image_pixels(cam)
    rays, J, valid = cam.pixels_to_rays(pix, return_valid=True)
    # The TUM VI and Kalibr lenses are invertible over their whole image; the 1.4-xi lens's
    # corners map beyond its domain (z < -|X| / xi), measured 78 % valid.
    assert valid.all() if cam is not OMNI_WIDE else 0.7 < valid.mean() < 0.9
    assert np.all(np.isnan(rays[~valid])) and np.all(np.isnan(J[~valid]))
    assert_allclose(np.linalg.norm(rays[valid], axis=1), 1.0, atol=1e-15)
    back = cam.rays_to_pixels(rays[valid])
    assert np.abs(back - pix[valid]).max() < 1e-9


@pytest.mark.parametrize("cam", wide_cameras())
def test_rays_pixels_rays_round_trip_past_90_degrees(cam):
    rng = np.random.default_rng(3)
    rays0 = sphere_rays(4000, np.rad2deg(cam.domain_angle), seed=4)
    pix, ok = cam.rays_to_pixels(rays0 * rng.uniform(0.5, 20.0, (len(rays0), 1)), return_valid=True)
    assert ok.mean() > 0.95  # every ray of the domain (inside omni's distortion fold)
    # Away from the rim, where the unified models' pixels run off to infinity.
    keep = ok & (np.arccos(rays0[:, 2]) < cam.domain_angle - np.deg2rad(2.0))
    keep[keep] = np.linalg.norm(pix[keep] - cam.K[:2, 2], axis=1) < 2 * np.hypot(*cam.size)
    assert np.any(rays0[keep, 2] < -0.15)  # the domain reaches past 90 degrees (99+ deg)
    rays, J, valid = cam.pixels_to_rays(pix[keep], return_valid=True)
    assert valid.all()
    # The inverse is exact to 1e-10 px (omni: UNDISTORT_CRITERIA), i.e. to 1e-10 |J| rad.
    err = np.linalg.norm(rays - rays0[keep], axis=1)
    assert np.all(err < 2e-10 * np.linalg.norm(J, axis=(1, 2)) + 1e-13)


@pytest.mark.parametrize("cam", wide_cameras())
def test_jacobian_matches_central_differences(cam):
    pix = valid_pixels(cam, 400, seed=5)
    rays, J = cam.pixels_to_rays(pix)
    h = 1e-3
    fd = np.empty_like(J)
    for k in range(2):
        step = np.zeros(2)
        step[k] = h
        fd[:, :, k] = (cam.pixels_to_rays(pix + step)[0] - cam.pixels_to_rays(pix - step)[0]) / (2 * h)
    rel = np.linalg.norm(fd - J, axis=(1, 2)) / np.linalg.norm(J, axis=(1, 2))
    assert rel.max() < 1e-6
    assert np.abs(np.einsum("ni,nij->nj", rays, J)).max() < 1e-15
    # A J = I with A = d pixel / d ray, by central differences of the projection.
    A = np.empty((len(rays), 2, 3))
    for k in range(3):
        step = np.zeros(3)
        step[k] = 1e-6
        A[:, :, k] = (cam.rays_to_pixels(rays + step) - cam.rays_to_pixels(rays - step)) / 2e-6
    assert np.abs(A @ J - np.eye(2)).max() < 1e-5


@pytest.mark.parametrize("cam", wide_cameras())
def test_undistort_gives_normalised_coordinates_of_rays_in_front_only(cam):
    pix = image_pixels(cam, 2000, seed=6)
    rays, _, valid = cam.pixels_to_rays(pix, return_valid=True)
    x, front = cam.undistort(pix)
    assert np.array_equal(front, valid & (rays[:, 2] > 0))
    assert_allclose(x[front], rays[front, :2] / rays[front, 2:3], rtol=1e-14)
    assert np.all(np.isnan(x[~front]))


def test_pixel_scale_on_axis():
    """On the axis the unified models have focal length f / (1 + xi); EUCM and ds:
    d m / d theta = 1 / (alpha + (1 - alpha)) = 1 and 1 / (1 + xi)."""
    K = np.array([[400.0, 0, 320], [0, 400.0, 240], [0, 0, 1]])
    centre = [[320.0, 240.0]]
    assert_allclose(Camera(K, [0.3, 0.6], (640, 480), "ds").pixel_scale(centre), [400 / 1.3], rtol=1e-12)
    assert_allclose(Camera(K, [0.6, 1.2], (640, 480), "eucm").pixel_scale(centre), [400.0], rtol=1e-12)
    assert_allclose(Camera(K, [0.9, 0.1, 0, 0, 0], (640, 480), "omni").pixel_scale(centre), [400 / 1.9], rtol=1e-12)
    # axis_focal (the OpenCV comparison's threshold scale) is that on-axis scale.
    for model, dist in (("ds", [0.3, 0.6]), ("eucm", [0.6, 1.2]), ("omni", [0.9, 0.1, 0, 0, 0])):
        cam = Camera(K, dist, (640, 480), model)
        assert_allclose(cam.axis_focal, cam.pixel_scale(centre)[0], rtol=1e-12)


# ---------------------------------------------------------------------------
# Special cases shared between models


def test_special_cases_agree_with_the_models_they_reduce_to():
    K = np.array([[420.0, 0, 330], [0, 415.0, 250], [0, 0, 1]])
    size = (640, 480)
    pix = image_pixels(Camera(K, None, size), 1000, seed=7) * 0.8 + 0.1 * np.array(size)
    pinhole = Camera(K, None, size)
    # ds with xi = alpha = 0, eucm with alpha = 0, omni with xi = 0: the pinhole camera (radtan for omni).
    for cam in (Camera(K, [0.0, 0.0], size, "ds"), Camera(K, [0.0, 0.7], size, "eucm"),
                Camera(K, [0.0, 0.0, 0.0, 0.0, 0.0], size, "omni")):
        r, J = cam.pixels_to_rays(pix)
        r0, J0 = pinhole.pixels_to_rays(pix)
        assert_allclose(r, r0, atol=1e-13)
        assert_allclose(J, J0, atol=1e-12 * np.abs(J0).max())
    radtan = [-0.1, 0.02, 0.001, -0.0005]
    r, _ = Camera(K, [0.0] + radtan, size, "omni").pixels_to_rays(pix)
    assert_allclose(r, Camera(K, radtan, size).pixels_to_rays(pix)[0], atol=1e-12)
    # ds with alpha = 0 is the unified model with its xi; eucm with beta = 1 is the unified
    # model with xi = alpha / (1 - alpha) and focal lengths f / (1 - alpha) (Khomutenko et al.).
    xi, alpha = 0.7, 0.35
    ucm = Camera(K, [xi, 0, 0, 0, 0], size, "omni")
    assert_allclose(Camera(K, [xi, 0.0], size, "ds").pixels_to_rays(pix)[0], ucm.pixels_to_rays(pix)[0], atol=1e-13)
    K_u = K.copy()
    K_u[0, 0] /= 1 - alpha
    K_u[1, 1] /= 1 - alpha
    ucm = Camera(K_u, [alpha / (1 - alpha), 0, 0, 0, 0], size, "omni")
    r, J = Camera(K, [alpha, 1.0], size, "eucm").pixels_to_rays(pix)
    r0, J0 = ucm.pixels_to_rays(pix)
    assert_allclose(r, r0, atol=1e-13)
    assert_allclose(J, J0, atol=1e-12 * np.abs(J0).max())


# ---------------------------------------------------------------------------
# Domains


def test_closed_form_domains():
    """ds: z > -w2 |X| (Usenko et al. 2018, Basalt's double_sphere_camera.hpp); eucm: z > -w rho
    (Khomutenko et al. 2016, Basalt's extended_camera.hpp); omni: z > -min(xi, 1 / xi) |X| (Mei and
    Rives 2007), then its distortion's first fold."""
    xi, alpha = TUMVI_DS.dist
    w1 = (1 - alpha) / alpha
    w2 = (w1 + xi) / np.sqrt(2 * w1 * xi + xi ** 2 + 1)
    assert_allclose(TUMVI_DS.domain_angle, np.arccos(-w2), rtol=1e-15)
    assert_allclose(TUMVI_DS.valid_angle_deg, np.rad2deg(np.arccos(-w2)), rtol=1e-15)  # 125.3 deg
    for cam in (TUMVI_DS, TUMVI_EUCM, OMNI_WIDE):
        a = cam.domain_angle
        inside = np.array([[np.sin(a - 1e-3), 0.0, np.cos(a - 1e-3)], [0.0, np.sin(a - 1e-3), np.cos(a - 1e-3)]])
        outside = np.array([[np.sin(a + 1e-3), 0.0, np.cos(a + 1e-3)], [0.0, 0.0, -1.0]])
        assert cam.rays_to_pixels(inside, return_valid=True)[1].all()
        pix, ok = cam.rays_to_pixels(outside, return_valid=True)
        assert not ok.any() and np.all(np.isnan(pix))
        with pytest.raises(InputError, match=rf"^rays: 2 of 2 rays are outside the {cam.model} model's domain"):
            cam.rays_to_pixels(outside)
    # Inside the domain the projection keeps the orientation of the axis (one-to-one): the
    # Jacobian determinant of (theta, phi) -> pixel has one sign up to the boundary.
    for cam in (TUMVI_DS, TUMVI_EUCM):
        theta = np.linspace(1e-3, cam.domain_angle - 1e-3, 2000)
        for phi in (0.0, 1.0, 2.5):
            def px(t, p):
                return cam.rays_to_pixels(np.c_[np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])
            dt = (px(theta + 1e-6, phi) - px(theta - 1e-6, phi)) / 2e-6
            dp = (px(theta, phi + 1e-6) - px(theta, phi - 1e-6)) / 2e-6
            det = dt[:, 0] * dp[:, 1] - dt[:, 1] * dp[:, 0]
            assert np.all(det > 0)
    # ds and eucm with alpha > 0.5: pixels beyond the image of the boundary have no ray.
    r2_max = 1 / (2 * alpha - 1)
    far = np.array([[TUMVI_DS.cx + TUMVI_DS.fx * np.sqrt(r2_max) * 1.01, TUMVI_DS.cy]])
    assert not TUMVI_DS.pixels_to_rays(far, return_valid=True)[2].any()
    with pytest.raises(InputError, match="^pixels: 1 of 1 points lie where the camera model is not invertible"):
        TUMVI_DS.pixels_to_rays(far)


def test_omni_fold_of_strong_distortion_is_found():
    """A strongly barrel radtan (k1 = -0.6) folds where d/dr [r (1 + k1 r^2)] = 0, r = 1 / sqrt(-3 k1);
    in Mei's plane r = sin(theta) / (cos(theta) + xi)."""
    xi, k1 = 0.9, -0.6
    cam = Camera(np.array([[300.0, 0, 320], [0, 300.0, 240], [0, 0, 1]]), [xi, k1, 0, 0, 0], (640, 480), "omni")
    r_fold = 1 / np.sqrt(-3 * k1)
    theta = np.linspace(0, cam.domain_angle - 1e-9, 2_000_001)
    fold = theta[np.argmax(np.sin(theta) / (np.cos(theta) + xi) >= r_fold)]
    limits = cam.fold_angles
    assert np.all(limits <= fold + 1e-9) and np.all(limits > fold - np.deg2rad(0.05))
    pix = image_pixels(cam, 4000, seed=8)
    rays, _, valid = cam.pixels_to_rays(pix, return_valid=True)
    assert 0.1 < valid.mean() < 1.0
    assert np.arccos(rays[valid, 2]).max() < fold
    assert np.abs(cam.rays_to_pixels(rays[valid]) - pix[valid]).max() < ROUND_TRIP_TOLERANCE_PX


def test_in_image_and_empty_inputs():
    cam = TUMVI_DS
    assert cam.in_image([[-0.5, -0.5], [511.5, 511.5], [511.6, 0.0]]).tolist() == [True, True, False]
    rays, J = cam.pixels_to_rays(np.zeros((0, 2)))
    assert rays.shape == (0, 3) and J.shape == (0, 3, 2)
    x, valid = cam.undistort(np.zeros((0, 2)))
    assert x.shape == (0, 2) and valid.shape == (0,)


@pytest.mark.parametrize("cam", wide_cameras() + [pytest.param(KALIBR_PINHOLE, id="pinhole")])
def test_unit_rays_are_pixels_to_rays_without_jacobians(cam):
    pix = image_pixels(cam, 1000, seed=9)
    rays, valid = cam.unit_rays(pix)
    rays0, _, valid0 = cam.pixels_to_rays(pix, return_valid=True)
    assert np.array_equal(valid, valid0)
    assert np.array_equal(rays[valid], rays0[valid]) and np.all(np.isnan(rays[~valid]))
