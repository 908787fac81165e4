"""stereo_ro.render: determinism, exact depth and correspondences, occlusion, photometric consistency.

The geometric checks are exact (float64 ray casting and cv2.projectPoints: 1e-9 m and
1e-6 px bounds are float rounding times the scene's scale of 10 m / 1000 px, with
margin). The photometric check compares the rendered grey values at true
correspondences: with no image noise the views differ only by the mip level chosen for
each pixel and by bilinear interpolation in the second image, measured at a median of
0.46 grey levels, against 1.43 one pixel off (the textures are band-limited).
"""


import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from stereo_ro import InputError
from stereo_ro.camera import Camera
from stereo_ro.render import (
    TexturedPlane,
    box_room,
    default_cameras,
    look_at,
    procedural_texture,
    render_scene,
    render_views,
)
from stereo_ro.scene import pinhole_rays, project


@pytest.fixture(scope="module")
def scene():
    return render_scene(seed=3)


@pytest.fixture(scope="module")
def clean_scene():
    return render_scene(seed=3, noise_sigma=0.0)


def test_rendering_is_deterministic_in_the_seed(scene):
    again = render_scene(seed=3)
    for a, b in zip(scene.views, again.views):
        assert np.array_equal(a.image, b.image)
        assert np.array_equal(a.depth, b.depth, equal_nan=True)
    other = render_scene(seed=4)
    assert np.mean(other.views[0].image != scene.views[0].image) > 0.5


def test_views_have_the_cameras_sizes_and_see_the_room_everywhere(scene):
    cams, poses = default_cameras()
    for view, cam, (R, t) in zip(scene.views, cams, poses):
        w, h = cam.size
        assert view.image.shape == (h, w) and view.image.dtype == np.uint8
        assert view.depth.shape == (h, w) and view.plane_index.shape == (h, w)
        assert np.all(np.isfinite(view.depth)) and np.all(view.plane_index >= 0)  # a closed room
        assert 1.0 < np.nanmin(view.depth) and np.nanmax(view.depth) < 10.0
        assert_allclose(view.R, R) and assert_allclose(view.t, t)
        assert view.image.std() > 30  # texture everywhere, not a flat fill
    R, t = scene.relative_pose(0, 1)
    assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert 0.3 < np.linalg.norm(t) < 0.5  # the rig's 0.4 m baseline
    colour = render_scene(seed=3, colour=True)
    assert colour.views[0].image.shape == (480, 640, 3)


def test_depth_of_planes_is_exact():
    """A fronto-parallel wall at z = 5 (distorted camera) and a tilted one (pinhole, checked
    against scene.pinhole_rays, an independent path)."""
    tex = procedural_texture((200, 200), 0)
    wall = TexturedPlane([-20.0, -20.0, 5.0], [1, 0, 0], [0, 1, 0], 40.0, 40.0, tex)
    cam = default_cameras()[0][0]
    s = render_views([wall], [cam], [(np.eye(3), np.zeros(3))], noise_sigma=0.0)
    assert_allclose(s.views[0].depth, 5.0, rtol=0, atol=1e-12)

    K = np.array([[500.0, 0, 160.0], [0, 500.0, 120.0], [0, 0, 1]])
    pin = Camera(K, None, (320, 240))
    a = np.deg2rad(30.0)
    axis_u = np.array([np.cos(a), 0.0, np.sin(a)])
    tilted = TexturedPlane(np.array([-3.0, -3.0, 4.0]) - 3.0 * axis_u, axis_u, [0, 1, 0], 12.0, 6.0, tex)
    s = render_views([tilted], [pin], [(np.eye(3), np.zeros(3))], noise_sigma=0.0)
    uu, vv = np.meshgrid(np.arange(320.0), np.arange(240.0))
    rays, _ = pinhole_rays(K, np.c_[uu.ravel(), vv.ravel()])
    lam = ((tilted.origin @ tilted.normal) / (rays @ tilted.normal))
    z = (lam * rays[:, 2]).reshape(240, 320)
    seen = s.views[0].plane_index == 0
    assert seen.mean() > 0.95
    assert np.abs(s.views[0].depth[seen] - z[seen]).max() < 1e-9


def test_correspondences_are_exact_and_see_the_same_point_from_both_views(scene):
    pl, pr, X, index = scene.correspondences(0, 1, n=3000, rng=1)
    assert 2500 < len(pl) < 3000  # some fall outside the right image or behind the panel
    # Cast from the right view: the same surface point.
    Xr, _, _ = scene.cast(1, pr)
    assert np.abs(Xr - X).max() < 1e-9
    # Depth maps agree with the cast at integer pixels.
    v = scene.views[0]
    pix = np.c_[np.arange(0, 640, 7), np.arange(0, 480, 5)[: len(np.arange(0, 640, 7))]].astype(float)
    _, depth, _ = scene.cast(0, pix)
    assert_allclose(v.depth[pix[:, 1].astype(int), pix[:, 0].astype(int)], depth, rtol=1e-12)
    # Relative pose convention: X_right = R X_left + t maps left-camera points to right ones.
    R, t = scene.relative_pose(0, 1)
    X_left = X @ scene.views[0].R.T + scene.views[0].t
    X_right = X @ scene.views[1].R.T + scene.views[1].t
    assert_allclose(X_left @ R.T + t, X_right, atol=1e-12)


def test_correspondences_of_undistorted_cameras_match_plain_pinhole_projection():
    K1 = np.array([[450.0, 0, 200.0], [0, 450.0, 150.0], [0, 0, 1]])
    K2 = np.array([[520.0, 0, 190.0], [0, 515.0, 160.0], [0, 0, 1]])
    cams = [Camera(K1, None, (400, 300)), Camera(K2, None, (380, 320))]
    poses = [look_at([0, 0, 0], [0, 0, 5]), look_at([0.3, 0.0, 0.1], [0.0, 0.0, 5])]
    s = render_views(box_room(0), cams, poses, noise_sigma=0.0)
    pl, pr, X, _ = s.correspondences(0, 1, n=500, rng=2)
    R2, t2 = poses[1]
    assert np.abs(project(K2, X @ R2.T + t2) - pr).max() < 1e-6


def test_occluded_points_are_not_correspondences(scene):
    rng = np.random.default_rng(5)
    pix = rng.uniform([0, 0], [639, 479], size=(20000, 2))
    X, _, plane = scene.cast(0, pix)
    pr, visible = scene.project(1, X)
    # Points that project into the right image but are hidden there: the right view's ray
    # through that pixel stops at a nearer surface (the panel, index 6, or a wall edge).
    cam = scene.views[1].camera
    Xc = X @ scene.views[1].R.T + scene.views[1].t
    p_all, ok = cam.rays_to_pixels(Xc, return_valid=True)
    ok[ok] &= cam.in_image(p_all[ok])
    hidden = ok & ~visible
    assert hidden.sum() > 20
    X_seen, _, plane_seen = scene.cast(1, p_all[hidden])
    dist_seen = np.linalg.norm(X_seen - scene.views[1].center, axis=1)
    dist_point = np.linalg.norm(X[hidden] - scene.views[1].center, axis=1)
    assert np.all(dist_seen < dist_point - 1e-6)
    assert np.mean(plane_seen == 6) > 0.8 and np.all(plane[hidden] != 6)


def test_images_agree_at_true_correspondences(clean_scene):
    rng = np.random.default_rng(6)
    pix = np.c_[rng.integers(0, 640, 5000), rng.integers(0, 480, 5000)].astype(np.float64)
    pl, pr, _, _ = clean_scene.correspondences(0, 1, pix)
    left = clean_scene.views[0].image[pl[:, 1].astype(int), pl[:, 0].astype(int)].astype(np.float64)
    mx = pr[:, 0].astype(np.float32).reshape(1, -1)
    my = pr[:, 1].astype(np.float32).reshape(1, -1)
    right = cv2.remap(clean_scene.views[1].image.astype(np.float32), mx, my, cv2.INTER_LINEAR).ravel()
    diff = np.abs(left - right)
    assert np.median(diff) < 1.0, np.median(diff)
    assert np.corrcoef(left, right)[0, 1] > 0.98
    # The same check one pixel off gives three times the difference (the test has teeth).
    right_off = cv2.remap(clean_scene.views[1].image.astype(np.float32), mx + 1.0, my, cv2.INTER_LINEAR).ravel()
    assert np.median(np.abs(left - right_off)) > 2.0 * np.median(diff)


def test_textures_are_deterministic_and_rich_in_corners():
    a = procedural_texture((300, 400), 11)
    b = procedural_texture((300, 400), 11)
    c = procedural_texture((300, 400), 12)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.dtype == np.float32 and 0.05 <= a.min() and a.max() <= 0.95
    corners = cv2.goodFeaturesToTrack((a * 255).astype(np.uint8), 1000, 0.01, 5)
    assert len(corners) > 300


def test_bad_inputs_raise():
    cams, poses = default_cameras()
    planes = box_room(0, panel=False)
    with pytest.raises(InputError, match="cameras and poses"):
        render_views(planes, cams, poses[:1])
    with pytest.raises(InputError, match="rotation matrix"):
        render_views(planes, cams[:1], [(2 * np.eye(3), np.zeros(3))])
    with pytest.raises(InputError, match="orthonormal"):
        TexturedPlane([0, 0, 0], [1, 0, 0], [1, 1, 0], 1.0, 1.0, np.zeros((4, 4)))
    with pytest.raises(InputError, match="give both or neither"):
        render_scene(0, cameras=cams)
