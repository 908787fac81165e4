"""The pooled solve as a reduction (stereo_ro.reduction) against the in-memory pooled solve."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from stereo_ro.geometry import direction_angle, exp_so3, rotation_angle, tangent_basis
from stereo_ro.reduction import (
    MemorySource,
    pair_sums,
    pool_by_reduction,
    robust_average_pose,
    solve_by_reduction,
    sum_in_order,
)
from stereo_ro.rig import PairObservations, pool_pairs
from stereo_ro.scene import make_scene
from stereo_ro.solver import relative_orientation, sampson_residuals

SIGMA_PX = 1.0


def rig_pairs(k, m=200, seed=7, sigma_px=SIGMA_PX):
    """``k`` pairs of ``m`` rays of one rig (one scene split), each with its own solved pose."""
    s = make_scene("general", n=k * m, sigma_px=sigma_px, rng=seed)
    obs = []
    for i, c in enumerate(np.split(np.arange(k * m), k)):
        own = relative_orientation(s.rays_left[c], s.rays_right[c], ray_jacobian_left=s.ray_jacobian_left[c],
                                   ray_jacobian_right=s.ray_jacobian_right[c], sigma_left=sigma_px,
                                   sigma_right=sigma_px, rng=i)
        obs.append(PairObservations(f"p{i:04d}", s.rays_left[c], s.rays_right[c], s.ray_jacobian_left[c],
                                    s.ray_jacobian_right[c], sigma_px, own.R, own.t))
    return s, obs


def moved(R, b, B, delta):
    b2 = b + B @ delta[3:]
    return exp_so3(delta[:3]) @ R, b2 / np.linalg.norm(b2)


def stacked_residuals(obs, R, b):
    covs = [o.covariances() for o in obs]
    return np.concatenate([sampson_residuals(o.rays_left, o.rays_right, R, b, cl, cr)[0]
                           for o, (cl, cr) in zip(obs, covs)])


def test_normal_equations_against_finite_differences():
    """2 g is the gradient of the cost and H = J^T J with J the residuals' derivative (central differences)."""
    s, obs = rig_pairs(3, m=80, seed=3)
    R, b = s.R_right_from_left, -s.t_right_from_left / np.linalg.norm(s.t_right_from_left)
    R, b = moved(R, b, tangent_basis(b), np.array([2e-3, -1e-3, 3e-3, 4e-3, -2e-3]))  # off the minimum
    B = tangent_basis(b)
    total = sum_in_order(pair_sums(o, R, b, B) for o in obs)
    h = 1e-6
    grad = np.empty(5)
    J = np.empty((total.n, 5))
    for j in range(5):
        e = np.zeros(5)
        e[j] = h
        rp, rm = stacked_residuals(obs, *moved(R, b, B, e)), stacked_residuals(obs, *moved(R, b, B, -e))
        grad[j] = (rp @ rp - rm @ rm) / (2 * h)
        J[:, j] = (rp - rm) / (2 * h)
    r0 = stacked_residuals(obs, R, b)
    assert total.cost == pytest.approx(r0 @ r0, rel=1e-12)
    # Central differences err by O(h^2) times third derivatives: 1e-6 relative is far above that.
    np.testing.assert_allclose(2 * total.g, grad, rtol=1e-6, atol=1e-6 * np.abs(grad).max())
    np.testing.assert_allclose(total.H, J.T @ J, rtol=1e-6, atol=1e-6 * np.abs(total.H).max())
    assert total.cost_px == pytest.approx(SIGMA_PX ** 2 * total.cost)


def test_robust_average_pose_ignores_a_minority_of_wild_poses():
    rng = np.random.default_rng(0)
    R0, t0 = exp_so3(np.array([0.1, -0.2, 0.05])), np.array([-1.0, 0.1, 0.05]) / np.linalg.norm([-1.0, 0.1, 0.05])
    Rs = [exp_so3(1e-3 * rng.standard_normal(3)) @ R0 for _ in range(20)]
    ts = [t0 + 1e-3 * rng.standard_normal(3) for _ in range(20)]
    Rs += [exp_so3(rng.standard_normal(3)) for _ in range(5)]  # five wrong by tens of degrees
    ts += [rng.standard_normal(3) for _ in range(5)]
    R, t = robust_average_pose(Rs, ts)
    # The median of 20 poses scattered by 1e-3 rad (per axis) is within a few 1e-4 of the centre.
    assert rotation_angle(R, R0) < 1e-3 and direction_angle(t, t0) < 1e-3


def in_memory_converged(obs, R, t):
    """The in-memory pooled solve polished to convergence: every ray stacked, SciPy's LM, tight tolerances.

    The Jacobian is the solver's at the moved pose (checked above): it differs from d r / d x by
    a non-singular factor that is the identity at x = 0, so the fixed point, where J^T r = 0, is
    the minimum itself.
    """
    b = -t / np.linalg.norm(t)
    B = tangent_basis(b)

    def jac(x):
        R2, b2 = moved(R, b, B, x)
        return np.concatenate([sampson_residuals(o.rays_left, o.rays_right, R2, b2, *o.covariances(), jacobian=True,
                                                 basis=B)[3] for o in obs])

    fit = least_squares(lambda x: stacked_residuals(obs, *moved(R, b, B, x)), np.zeros(5), jac=jac, method="lm",
                        x_scale=1e-5, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    R2, b2 = moved(R, b, B, fit.x)
    return R2, -b2


def test_reduction_equals_the_in_memory_pooled_solve_at_100_pairs():
    s, obs = rig_pairs(100)
    ref = pool_pairs(obs, rng=0)
    red = pool_by_reduction(MemorySource(obs), [o.name for o in obs], [len(o.rays_left) for o in obs],
                            [o.sigma_px for o in obs], [(o.R, o.t) for o in obs])
    assert red.used == ref.used and red.flagged == ref.flagged and red.rays == ref.rays == 20000
    R_ref, t_ref = in_memory_converged(obs, ref.solution.R, ref.solution.t)
    assert rotation_angle(red.solution.R, R_ref) < 1e-9
    assert direction_angle(red.solution.t, t_ref) < 1e-9
    # pool_pairs stops once its next step is below 1e-2 of a standard deviation (solver.STEP_IN_SIGMAS):
    sigma = np.deg2rad(ref.solution.rotation_sigma_deg)
    assert rotation_angle(ref.solution.R, red.solution.R) < 1e-2 * sigma
    # The statistics agree to their first order in that difference.
    assert red.solution.rotation_sigma_deg == pytest.approx(ref.solution.rotation_sigma_deg, rel=1e-4)
    assert red.solution.baseline_sigma_deg == pytest.approx(ref.solution.baseline_sigma_deg, rel=1e-4)
    assert red.solution.rms_px == pytest.approx(ref.solution.rms_px, rel=1e-6)
    for a, b in zip(red.pairs, ref.pairs):
        assert a["name"] == b["name"] and a["used"] == b["used"] and a["rays"] == b["rays"]
        assert a["delta_chi2"] == pytest.approx(b["delta_chi2"], abs=0.05)
    # and the pose is the truth's within the predicted uncertainty (5 sigma)
    assert rotation_angle(red.solution.R, s.R_right_from_left) < 5 * sigma


def test_reduction_flags_what_pool_pairs_flags():
    """Two pairs whose rays belong to another pose: both solves leave out the same two."""
    s, obs = rig_pairs(12, m=100, seed=11)
    bad = make_scene("general", n=200, sigma_px=SIGMA_PX, rng=99)
    for k, c in ((3, slice(0, 100)), (8, slice(100, 200))):
        o = obs[k]
        obs[k] = PairObservations(o.name, bad.rays_left[c], bad.rays_right[c], bad.ray_jacobian_left[c],
                                  bad.ray_jacobian_right[c], SIGMA_PX, bad.R_right_from_left, bad.t_right_from_left)
    ref = pool_pairs(obs, rng=0)
    red = pool_by_reduction(MemorySource(obs), [o.name for o in obs], [len(o.rays_left) for o in obs],
                            [o.sigma_px for o in obs], [(o.R, o.t) for o in obs])
    assert sorted(f["name"] for f in ref.flagged) == ["p0003", "p0008"]
    assert [f["name"] for f in red.flagged] == [f["name"] for f in ref.flagged] and red.used == ref.used
    sigma = np.deg2rad(ref.solution.rotation_sigma_deg)
    assert rotation_angle(ref.solution.R, red.solution.R) < 1e-2 * sigma


def test_solve_by_reduction_needs_five_rays():
    from stereo_ro.errors import InputError

    s = make_scene("general", n=4, sigma_px=0.0, rng=1)
    o = PairObservations("tiny", s.rays_left, s.rays_right, s.ray_jacobian_left, s.ray_jacobian_right, 1.0)
    with pytest.raises(InputError, match="at least 5"):
        solve_by_reduction(MemorySource([o]), [0], s.R_right_from_left, s.t_right_from_left)


def test_per_ray_noise_and_kept_information_in_both_pooled_solves():
    """Rays of two noise scales (PairObservations.sigma_scale) and a kept share of their
    information below 1 (information_scale): the reduction and the in-memory solve agree, and
    the covariance grows as the share of information falls."""
    rng = np.random.default_rng(5)
    s = make_scene("general", n=1200, sigma_px=np.where(rng.random(1200) < 0.5, 0.3, 1.2), rng=5)
    scale = s.point_sigma_px / 0.75
    eta = np.clip(rng.uniform(0.4, 1.0, 1200), 0, 1)
    obs, plain = [], []
    for i, c in enumerate(np.split(np.arange(1200), 6)):
        own = relative_orientation(s.rays_left[c], s.rays_right[c], ray_jacobian_left=s.ray_jacobian_left[c],
                                   ray_jacobian_right=s.ray_jacobian_right[c], sigma_left=s.point_sigma_px[c],
                                   sigma_right=s.point_sigma_px[c], rng=i)
        args = (f"p{i}", s.rays_left[c], s.rays_right[c], s.ray_jacobian_left[c], s.ray_jacobian_right[c], 0.75,
                own.R, own.t)
        obs.append(PairObservations(*args, sigma_scale=scale[c], information_scale=eta[c]))
        plain.append(PairObservations(*args, sigma_scale=scale[c]))
    ref = pool_pairs(obs, rng=0)
    red = pool_by_reduction(MemorySource(obs), [o.name for o in obs], [200] * 6, [0.75] * 6,
                            [(o.R, o.t) for o in obs])
    assert rotation_angle(red.solution.R, ref.solution.R) < 1e-2 * np.deg2rad(ref.solution.rotation_sigma_deg)
    assert red.solution.rotation_sigma_deg == pytest.approx(ref.solution.rotation_sigma_deg, rel=1e-3)
    assert red.solution.baseline_sigma_deg == pytest.approx(ref.solution.baseline_sigma_deg, rel=1e-3)
    full = pool_pairs(plain, rng=0)
    # The same weights (the pose is the same), less information: every sigma larger, by at
    # most 1 / sqrt(min eta) and at least 1 / sqrt(max eta).
    assert rotation_angle(full.solution.R, ref.solution.R) < 1e-9
    for key in ("rotation_sigma_deg", "baseline_sigma_deg"):
        ratio = getattr(ref.solution, key) / getattr(full.solution, key)
        assert 1 / np.sqrt(eta.max()) <= ratio <= 1 / np.sqrt(eta.min())


def _pair_folders(root, k=150, m=24, bad=(7, 90)):
    """``k`` pair folders of ``m`` pixel matches each (``matches.npz``) of one pinhole rig, the
    pairs ``bad`` of another pose; their cameras, sigma (0.5 px) and the rig's pose."""
    from stereo_ro.camera import Camera
    from stereo_ro.pipeline import _write_matches
    from stereo_ro.scene import project

    K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
    cam = Camera(K, [], (640, 480))
    rng = np.random.default_rng(3)
    pose = (exp_so3(np.array([0.02, -0.03, 0.01])), np.array([-1.0, 0.02, 0.04]) / np.linalg.norm([-1.0, 0.02, 0.04]))
    other = (exp_so3(np.array([0.05, 0.04, -0.02])), np.array([-1.0, 0.2, 0.0]) / np.linalg.norm([-1.0, 0.2, 0.0]))
    entries = []
    for i in range(k):
        R, t = other if i in bad else pose
        pl = rng.uniform([40, 40], [600, 440], size=(m, 2))
        X = rng.uniform(3.0, 8.0, size=m)[:, None] * (np.c_[pl, np.ones(m)] @ np.linalg.inv(K).T)
        pr = project(K, X @ R.T + t)
        folder = root / f"p{i:04d}"
        folder.mkdir()
        _write_matches(folder / "matches.npz", pl + 0.5 * rng.standard_normal(pl.shape),
                       pr + 0.5 * rng.standard_normal(pr.shape), np.ones(m, bool), None)
        entries.append((str(folder), 0.5))
    return entries, (cam, cam), pose


@pytest.mark.parametrize("executor", ["local", "dask"])
def test_the_reduction_over_folders_is_bit_identical_to_the_in_memory_sums(tmp_path, executor):
    """150 pair folders (3 chunks of 64, two of another pose) on two workers, one task a worker
    an evaluation: the same pose to the last bit, the same rounds and flags as MemorySource."""
    from stereo_ro.executors import DaskExecutor, DaskOptions, LocalExecutor
    from stereo_ro.reduction_tasks import FolderSource, load_pair_rays

    entries, cameras, (R, t) = _pair_folders(tmp_path)
    names = [f"p{i:04d}" for i in range(len(entries))]
    obs = [PairObservations(n, *load_pair_rays(f, cameras), s) for n, (f, s) in zip(names, entries)]
    args = (names, [24] * len(names), [0.5] * len(names), [(R, t)] * len(names))
    ref = pool_by_reduction(MemorySource(obs), *args)
    assert [f["name"] for f in ref.flagged] == ["p0007", "p0090"]
    if executor == "dask":
        pytest.importorskip("distributed")
        ex = DaskExecutor("local:2", DaskOptions(processes=False))
    else:
        ex = LocalExecutor(2)
    with ex:
        source = FolderSource(ex, entries, cameras)
        assert [j for j, _ in source.groups(range(len(entries)))] == [0, 1]
        got = pool_by_reduction(source, *args)
    assert np.array_equal(got.solution.R, ref.solution.R) and np.array_equal(got.solution.t, ref.solution.t)
    assert got.used == ref.used and got.info["rounds"] == ref.info["rounds"]
    assert [p["delta_chi2"] for p in got.pairs] == [p["delta_chi2"] for p in ref.pairs]
