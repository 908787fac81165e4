"""stereo_ro.camera: validation, pixels <-> rays for every OpenCV model, Jacobians, folds.

Tolerances: round trips are held to 1e-9 px where the model is well inside its fold (the
undistortion stops at 1e-10 px reprojection error, UNDISTORT_CRITERIA); rays to 1e-12 rad
(float64 times the small condition number of the map). Finite-difference Jacobians use a
step of 1e-3 px: the central-difference truncation error is about h^2 / 6 times the third
derivative, below 1e-7 relative for these lenses, and the rounding error about
1e-16 / 1e-3 relative, so they are compared at 1e-6 relative.
"""

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from stereo_ro import InputError
from stereo_ro.camera import ROUND_TRIP_TOLERANCE_PX, Camera, pixel_scale_from_jacobian
from stereo_ro.scene import pinhole_rays

K = np.array([[800.0, 0.0, 640.0], [0.0, 790.0, 480.0], [0.0, 0.0, 1.0]])
SIZE = (1280, 960)
# Moderate coefficients of each count: the first fold lies outside the image (checked below).
COEFFS = {
    0: [],
    4: [-0.12, 0.03, 0.001, -0.0008],
    5: [-0.12, 0.03, 0.001, -0.0008, -0.004],
    8: [0.08, -0.05, -0.0004, 0.0006, 0.01, 0.25, -0.08, 0.02],
    12: [0.08, -0.05, -0.0004, 0.0006, 0.01, 0.25, -0.08, 0.02, 0.001, -0.0005, 0.0008, 0.0002],
    14: [0.08, -0.05, -0.0004, 0.0006, 0.01, 0.25, -0.08, 0.02, 0.001, -0.0005, 0.0008, 0.0002, 0.01, -0.005],
}
FISHEYE = Camera(np.array([[600.0, 0.0, 640.0], [0.0, 601.0, 480.0], [0.0, 0.0, 1.0]]),
                 [0.05, -0.02, 0.003, -0.0005], SIZE, "fisheye")


def cameras():
    out = [pytest.param(Camera(K, c, SIZE), id=f"pinhole{n}") for n, c in COEFFS.items()]
    return out + [pytest.param(FISHEYE, id="fisheye")]


def image_pixels(cam, n=2000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform([-0.5, -0.5], np.array(cam.size) - 0.5, size=(n, 2))


# ---------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize("kwargs, word", [
    (dict(K=np.eye(3) * np.nan, dist=None, size=SIZE), "K: contains NaN"),
    (dict(K=np.diag([-1.0, 1.0, 1.0]), dist=None, size=SIZE), "K: focal lengths must be positive"),
    (dict(K=np.diag([1.0, 0.0, 1.0]), dist=None, size=SIZE), "K: focal lengths must be positive"),
    (dict(K=np.ones((2, 3)), dist=None, size=SIZE), "K: expected shape (3, 3)"),
    (dict(K=np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 2]]), dist=None, size=SIZE), "K: expected rows"),
    (dict(K=np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]), dist=None, size=SIZE), "K: skew"),
    (dict(K=np.array([[1e-9, 0, 0], [0, 1e-9, 0], [0, 0, 1]]), dist=None, size=SIZE), "K: singular"),
    (dict(K=K, dist=[0.1, 0.2, 0.3], size=SIZE), "dist: the pinhole model takes 0, 4, 5, 8, 12 or 14"),
    (dict(K=K, dist=[0.1] * 6, size=SIZE), "got 6"),
    (dict(K=K, dist=[0.1, np.inf, 0, 0], size=SIZE), "dist: contains NaN or inf"),
    (dict(K=K, dist=[0.1] * 5, size=SIZE, model="fisheye"), "dist: the fisheye model takes 4"),
    (dict(K=K, dist=None, size=SIZE, model="fisheye"), "dist: the fisheye model takes 4"),
    (dict(K=K, dist=None, size=(640,)), "size:"),
    (dict(K=K, dist=None, size=(640, 0)), "size:"),
    (dict(K=K, dist=None, size=(640.5, 480)), "size:"),
    (dict(K=K, dist=None, size=SIZE, model="kb8"), "model:"),
    (dict(K="abc", dist=None, size=SIZE), "K:"),
])
def test_bad_cameras_raise_one_clear_input_error(kwargs, word):
    with pytest.raises(InputError) as err:
        Camera(**kwargs)
    assert word in str(err.value)
    assert "\n" not in str(err.value)


def test_camera_is_immutable_and_holds_copies():
    k = K.copy()
    d = np.array(COEFFS[5])
    cam = Camera(k, d, SIZE)
    k[0, 0] = 1.0
    d[0] = 9.0
    assert cam.fx == 800.0 and cam.dist[0] == -0.12
    with pytest.raises(ValueError):
        cam.K[0, 0] = 2.0
    with pytest.raises(AttributeError):
        cam.size = (1, 1)
    assert cam.focal == 795.0 and cam.size == SIZE and isinstance(cam.size[0], int)


# ---------------------------------------------------------------------------
# Round trips


@pytest.mark.parametrize("cam", cameras())
def test_pixels_rays_pixels_round_trip_every_model(cam):
    pix = image_pixels(cam)
    rays, J, valid = cam.pixels_to_rays(pix, return_valid=True)
    # These lenses are invertible over the whole image (fisheye: corners within 90 degrees).
    assert valid.all()
    assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-15)
    assert np.all(rays[:, 2] > 0)
    back = cam.rays_to_pixels(rays)
    assert np.abs(back - pix).max() < 1e-9


@pytest.mark.parametrize("cam", cameras())
def test_rays_pixels_rays_round_trip_every_model(cam):
    rng = np.random.default_rng(1)
    # Directions within the image's field of view: unproject pixels, perturb, renormalise.
    rays0, _ = cam.pixels_to_rays(image_pixels(cam, 500, seed=2) * 0.98 + 0.01 * np.array(cam.size))
    rays0 = rays0 + 1e-3 * rng.standard_normal(rays0.shape)
    rays0 /= np.linalg.norm(rays0, axis=1, keepdims=True)
    pix = cam.rays_to_pixels(rays0 * rng.uniform(0.5, 20.0, (len(rays0), 1)))  # any length
    rays, _ = cam.pixels_to_rays(pix)
    assert np.abs(rays - rays0).max() < 1e-12


def test_default_undistort_points_is_not_accurate_enough_and_ours_is():
    """Why Camera.undistort passes criteria: OpenCV's default stops after 5 iterations."""
    cam = Camera(K, [-0.28, 0.09, 0.001, -0.002, -0.01], SIZE)
    pix = image_pixels(cam, 4000, seed=3)
    x_default = cv2.undistortPoints(pix.reshape(-1, 1, 2), cam.K, cam.dist).reshape(-1, 2)
    x_ours, valid = cam.undistort(pix)
    back_default = cam.rays_to_pixels(np.c_[x_default, np.ones(len(pix))][valid])
    back_ours = cam.rays_to_pixels(np.c_[x_ours, np.ones(len(pix))][valid])
    err_default = np.linalg.norm(back_default - pix[valid], axis=1)
    err_ours = np.linalg.norm(back_ours - pix[valid], axis=1)
    assert np.percentile(err_default, 99) > 0.05  # measured 0.2-0.4 px at these corners
    assert err_ours.max() < 1e-9


# ---------------------------------------------------------------------------
# Jacobians and the pixel scale


def test_jacobian_equals_the_analytic_pinhole_jacobian_without_distortion():
    for dist in (None, [0.0, 0.0, 0.0, 0.0, 0.0]):
        cam = Camera(K, dist, SIZE)
        pix = image_pixels(cam, 1000, seed=4)
        rays, J = cam.pixels_to_rays(pix)
        rays0, J0 = pinhole_rays(K, pix)
        assert np.abs(rays - rays0).max() < 1e-15
        assert np.abs(J - J0).max() < 1e-12 * np.abs(J0).max()


@pytest.mark.parametrize("cam", cameras())
def test_jacobian_matches_central_differences(cam):
    pix = image_pixels(cam, 300, seed=5) * 0.9 + 0.05 * np.array(cam.size)
    rays, J = cam.pixels_to_rays(pix)
    h = 1e-3
    fd = np.empty_like(J)
    for k in range(2):
        step = np.zeros(2)
        step[k] = h
        plus, _ = cam.pixels_to_rays(pix + step)
        minus, _ = cam.pixels_to_rays(pix - step)
        fd[:, :, k] = (plus - minus) / (2 * h)
    rel = np.linalg.norm(fd - J, axis=(1, 2)) / np.linalg.norm(J, axis=(1, 2))
    assert rel.max() < 1e-6
    assert np.abs(np.einsum("ni,nij->nj", rays, J)).max() < 1e-15  # tangent to the unit sphere


def test_pixel_scale_is_the_focal_length_on_axis_and_follows_the_off_axis_law():
    f = 600.0
    cam = Camera(np.array([[f, 0, 320.0], [0, f, 240.0], [0, 0, 1]]), None, (640, 480))
    assert_allclose(cam.pixel_scale([[320.0, 240.0]]), [f], rtol=1e-12)
    # Off axis by theta: a pixel spans cos^2(theta) / f radially and cos(theta) / f across.
    pix = np.array([[320.0 + 300.0, 240.0], [320.0, 240.0 - 200.0], [20.0, 470.0]])
    c = f / np.hypot(f, np.hypot(pix[:, 0] - 320.0, pix[:, 1] - 240.0))
    expected = np.sqrt(2.0 / ((c**4 + c**2) / f**2))
    assert_allclose(cam.pixel_scale(pix), expected, rtol=1e-12)
    # Unequal fx, fy on axis: the root-mean-square rule.
    cam2 = Camera(np.array([[500.0, 0, 320.0], [0, 700.0, 240.0], [0, 0, 1]]), None, (640, 480))
    assert_allclose(cam2.pixel_scale([[320.0, 240.0]]), [np.sqrt(2 / (500.0**-2 + 700.0**-2))], rtol=1e-12)
    _, J = cam2.pixels_to_rays(pix)
    assert_allclose(pixel_scale_from_jacobian(J), cam2.pixel_scale(pix), rtol=1e-15)


# ---------------------------------------------------------------------------
# Where the model is not invertible


def radial_fold_deg(k1, k2, k3):
    """First zero of d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)], as an off-axis angle."""
    r = np.linspace(0.0, 5.0, 2_000_001)
    d = 1 + 3 * k1 * r**2 + 5 * k2 * r**4 + 7 * k3 * r**6
    return float(np.rad2deg(np.arctan(r[np.argmax(d <= 0)])))


def test_fold_of_a_strong_radial_lens_is_found_and_reported():
    k1, k2, k3 = -0.3, 0.1, -0.02
    cam = Camera(K, [k1, k2, 0.0, 0.0, k3], SIZE)
    fold = radial_fold_deg(k1, k2, k3)  # 55.57 deg
    limits = np.rad2deg(cam.fold_angles)
    # Conservative: never beyond the fold, within the refined grid step (0.35 / 32 deg) below it.
    assert np.all(limits <= fold + 1e-9) and np.all(limits > fold - 0.05), (limits.min(), limits.max(), fold)
    assert abs(cam.valid_angle_deg - limits.min()) < 1e-12
    # The image corners lie beyond the image of the fold: those pixels are invalid ...
    pix = image_pixels(cam, 20000, seed=6)
    rays, J, valid = cam.pixels_to_rays(pix, return_valid=True)
    assert 0.9 < valid.mean() < 1.0
    assert np.all(np.isnan(rays[~valid])) and np.all(np.isnan(J[~valid]))
    corner = np.array([[0.0, 0.0], [1279.0, 959.0]])
    assert not cam.pixels_to_rays(corner, return_valid=True)[2].any()
    # ... the valid ones round trip to the validity tolerance and lie inside the fold.
    theta = np.rad2deg(np.arctan2(np.hypot(rays[valid, 0], rays[valid, 1]), rays[valid, 2]))
    assert theta.max() < fold
    assert np.abs(cam.rays_to_pixels(rays[valid]) - pix[valid]).max() < ROUND_TRIP_TOLERANCE_PX
    # Without return_valid: one line naming the count and the first bad point.
    with pytest.raises(InputError, match=r"^pixels: \d+ of 20000 points lie where the camera model is not invertible"):
        cam.pixels_to_rays(pix)
    # Rays beyond the fold do not project (their pixel would be ambiguous).
    a = np.deg2rad(fold + 1.0)
    beyond = np.array([[np.sin(a), 0.0, np.cos(a)], [0.0, -np.sin(a), np.cos(a)]])
    pixels, ok = cam.rays_to_pixels(beyond, return_valid=True)
    assert not ok.any() and np.all(np.isnan(pixels))
    a = np.deg2rad(fold - 1.0)
    assert cam.rays_to_pixels(np.array([[np.sin(a), 0.0, np.cos(a)]]), return_valid=True)[1].all()


def test_moderate_lenses_fold_outside_their_image():
    for n, c in COEFFS.items():
        cam = Camera(K, c, SIZE)
        corners = np.array([[-0.5, -0.5], [1279.5, -0.5], [-0.5, 959.5], [1279.5, 959.5]])
        rays, _ = cam.pixels_to_rays(corners)
        theta = np.rad2deg(np.arccos(rays[:, 2]))
        assert theta.max() < cam.valid_angle_deg, n


def test_rays_behind_the_camera_and_beyond_90_degrees():
    cam = Camera(K, COEFFS[5], SIZE)
    rays = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.1, 0.2, 1.0]])
    pix, ok = cam.rays_to_pixels(rays, return_valid=True)
    assert ok.tolist() == [False, False, True] and np.all(np.isnan(pix[:2]))
    with pytest.raises(InputError, match=r"^rays: 2 of 3 rays are behind the camera"):
        cam.rays_to_pixels(rays)
    # A wide fisheye sees past 90 degrees in the image corners; OpenCV's model cannot.
    wide = Camera(np.array([[250.0, 0, 640.0], [0, 250.0, 480.0], [0, 0, 1]]), [0.0, 0.0, 0.0, 0.0], SIZE, "fisheye")
    corner_theta = np.hypot(640.0, 480.0) / 250.0  # equidistant: theta = r / f, 3.2 rad
    assert corner_theta > np.pi / 2
    rays, _, valid = wide.pixels_to_rays(np.array([[640.0, 480.0], [0.0, 0.0], [640.0 + 250.0, 480.0]]),
                                          return_valid=True)
    assert valid.tolist() == [True, False, True]
    assert_allclose(np.arccos(rays[2, 2]), 1.0, atol=1e-12)  # 250 px off axis = 1 rad


def test_bad_pixels_and_rays_raise():
    cam = Camera(K, None, SIZE)
    with pytest.raises(InputError, match="^pixels: expected shape"):
        cam.pixels_to_rays(np.zeros((3, 3)))
    with pytest.raises(InputError, match="^pixels: 1 row"):
        cam.pixels_to_rays([[1.0, np.nan], [2.0, 3.0]])
    with pytest.raises(InputError, match="^rays: expected shape"):
        cam.rays_to_pixels(np.zeros((3, 2)))
    rays, J = cam.pixels_to_rays(np.zeros((0, 2)))
    assert rays.shape == (0, 3) and J.shape == (0, 3, 2)
    assert cam.pixels_to_rays(np.zeros((4, 1, 2)))[0].shape == (4, 3)  # OpenCV's (N, 1, 2)


def test_in_image_uses_pixel_centres_at_integers():
    cam = Camera(K, None, (4, 3))
    pts = [[-0.5, -0.5], [3.5, 2.5], [-0.51, 0.0], [0.0, 2.51]]
    assert cam.in_image(pts).tolist() == [True, True, False, False]
