"""The compiled five-point solver and batch scorer: ``stereo_ro.hypotheses``.

Cross-checked against NumPy's action-matrix solver (:func:`stereo_ro.minimal.essential_candidates`
with ``refine=True``: Newton-polished roots of Horn's equations, each verified to 1e-10) on
1200 seeded five-pair problems: general scenes of five kinds, with and without pixel noise,
random rays, and near-degenerate problems (a nearly repeated pair, a nearly planar scene).

Tolerances, with u = 2^-53 (unit roundoff):

* Matching, normalised Frobenius distance between canonical matrices: ``MATCH_TOL = 1e8 u``
  (1.1e-8). A simple root is found to about ``kappa u`` (``kappa`` its condition number); this
  allows ``kappa`` up to 1e8. Beyond that a root is all but double (two real roots about to
  become a complex pair), where the degree-10 polynomial's roots are determined only to
  ``sqrt(u)``; those may be missed, at most ``MISS_FRACTION`` = 0.5 % of the reference
  matrices (measured: 0 of 8008 on random rays).
* Epipolar residuals ``|r^T E l|`` of unit rays and unit-norm ``E``: ``EPIPOLAR_TOL = 45 u``.
  ``E`` lies in the null space from a Householder QR of the 9x5 constraint matrix, whose
  backward error is a small multiple of ``m n u`` (Higham, Thm 19.4; m n = 45); the
  orthonormal basis keeps it there after the combination and normalisation.
* Essential constraints ``det E``, ``2 E E^T E - tr(E E^T) E`` of unit ``E``: rounding alone
  gives a few u; the error of the root adds about ``kappa u``; the kernel's own contract is
  ``ESSENTIAL_TOL`` (1e-9; it polishes above ``POLISH_TOL`` = 1e-10 and drops what stays
  above ESSENTIAL_TOL). Asserted: all within ESSENTIAL_TOL, 99 % within POLISH_TOL (most
  within 1e-12: ``kappa`` below 1e4).
* Costs: the same formula as :func:`stereo_ro.robust.sampson_px` in another order, each term
  to ~10 u relative, summed over 50 pairs: relative ``1e-12`` leaves a factor 20 of room.
"""

import os
import subprocess
import sys
import warnings
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np
import pytest

from stereo_ro import geometry, hypotheses
from stereo_ro import minimal as mn
from stereo_ro import quaternion as quat
from stereo_ro.robust import _draw_samples, sampson_px
from stereo_ro.scene import make_scene

U = np.finfo(float).eps / 2
MATCH_TOL = 1e8 * U
MISS_FRACTION = 0.005
EPIPOLAR_TOL = 45 * U
KINDS = ("general", "sideways", "forward", "narrow_field", "unequal_cameras")


def _scene_problems(count, sigma_px, seed):
    rng = np.random.default_rng(seed)
    L, R, E = [], [], []
    for p in range(count):
        s = make_scene(KINDS[p % len(KINDS)], n=5, sigma_px=sigma_px, rng=rng)
        L.append(s.rays_left)
        R.append(s.rays_right)
        E.append(geometry.essential_matrix(s.R_right_from_left, s.t_right_from_left))
    return np.array(L), np.array(R), np.array(E)


def _near_degenerate(count, seed):
    """Half with a pair repeated to 1e-5 rad, half from near-planar scenes (points within 1 % of a plane)."""
    rng = np.random.default_rng(seed)
    L, R = [], []
    for p in range(count):
        if p % 2:
            s = make_scene("near_planar", n=5, sigma_px=0.0, rng=rng)
            l, r = s.rays_left, s.rays_right
        else:
            l, r = quat.normalize(rng.standard_normal((2, 5, 3)))
            l[1] = quat.normalize(l[0] + 1e-5 * rng.standard_normal(3))
            r[1] = quat.normalize(r[0] + 1e-5 * rng.standard_normal(3))
        L.append(l)
        R.append(r)
    return np.array(L), np.array(R)


@pytest.fixture(scope="module")
def problems():
    """1200 problems: 300 noise-free scenes, 300 noisy (1 px) scenes, 400 random rays, 200 near-degenerate."""
    L0, R0, E0 = _scene_problems(300, 0.0, 11)
    L1, R1, _ = _scene_problems(300, 1.0, 12)
    L2, R2 = quat.normalize(np.random.default_rng(13).standard_normal((2, 400, 5, 3)))
    L3, R3 = _near_degenerate(200, 14)
    L = np.concatenate([L0, L1, L2, L3])
    R = np.concatenate([R0, R1, R2, R3])
    pid, E = hypotheses.five_point(L, R)
    ref_pid, ref_E = mn.essential_candidates(L, R, refine=True)
    return dict(L=L, R=R, E_true=E0, pid=pid, E=E, ref_pid=ref_pid, ref_E=ref_E)


def _distances(A, B):
    """(len(B),) distance of each canonical B to its nearest canonical A (inf when A is empty)."""
    if len(A) == 0:
        return np.full(len(B), np.inf)
    A, B = mn.essential_canonical(A), mn.essential_canonical(B)
    return np.linalg.norm(A[:, None] - B[None], axis=(2, 3)).min(axis=0)


def test_every_reference_matrix_is_found(problems):
    pid, E, ref_pid, ref_E = problems["pid"], problems["E"], problems["ref_pid"], problems["ref_E"]
    d = np.concatenate([_distances(E[pid == p], ref_E[ref_pid == p]) for p in range(len(problems["L"]))])
    assert len(d) == len(ref_E) > 2000
    missed = np.sum(d > MATCH_TOL)
    assert missed <= MISS_FRACTION * len(d), (missed, len(d), np.sort(d)[-5:])


def test_no_spurious_matrices(problems):
    """Every kernel matrix is a reference one (the reference keeps only verified roots)."""
    pid, E, ref_pid, ref_E = problems["pid"], problems["E"], problems["ref_pid"], problems["ref_E"]
    d = np.concatenate([_distances(ref_E[ref_pid == p], E[pid == p]) for p in range(len(problems["L"]))])
    assert np.sum(d > MATCH_TOL) <= MISS_FRACTION * len(d), np.sort(d)[-5:]


def test_matrices_satisfy_epipolar_and_essential_constraints(problems):
    L, R, pid, E = problems["L"], problems["R"], problems["pid"], problems["E"]
    assert np.all(np.isfinite(E))
    assert np.allclose(np.linalg.norm(E, axis=(1, 2)), 1.0, atol=10 * U)
    epi = np.abs(np.einsum("nki,nij,nkj->nk", R[pid], E, L[pid]))
    assert epi.max() <= EPIPOLAR_TOL, epi.max()
    det = np.abs(np.linalg.det(E))
    cubic = np.abs(2 * E @ np.swapaxes(E, 1, 2) @ E - np.sum(E * E, axis=(1, 2))[:, None, None] * E).max(axis=(1, 2))
    worst = np.maximum(det, cubic)
    assert worst.max() <= hypotheses.ESSENTIAL_TOL
    assert np.mean(worst <= hypotheses.POLISH_TOL) >= 0.99


def test_true_matrix_is_among_the_candidates(problems):
    pid, E, E_true = problems["pid"], problems["E"], problems["E_true"]
    d = np.array([_distances(E[pid == p], E_true[p:p + 1])[0] for p in range(len(E_true))])
    assert np.all(d <= MATCH_TOL), np.sort(d)[-5:]


def test_batch_kernel_costs_are_sampson_px():
    s = make_scene("general", n=300, sigma_px=0.0, rng=5)
    l, r = s.rays_left, s.rays_right.copy()
    rng = np.random.default_rng(6)
    bad = rng.choice(300, 150, replace=False)
    r[bad] = quat.normalize(rng.standard_normal((150, 3)))
    s_l = np.sqrt(2.0 / np.sum(s.ray_jacobian_left**2, axis=(1, 2)))
    s_r = np.sqrt(2.0 / np.sum(s.ray_jacobian_right**2, axis=(1, 2)))
    inv_l, inv_r = 1 / s_l**2, 1 / s_r**2
    idx = _draw_samples(rng, 300, 64)
    idx[0] = np.setdiff1d(np.arange(300), bad)[:5]  # one sample of inliers
    sub = rng.choice(300, 50, replace=False)
    T = 3.0
    lT, rT = np.ascontiguousarray(l.T), np.ascontiguousarray(r.T)
    E, sample, cost = hypotheses.hypothesise(l, r, idx, lT[:, sub], rT[:, sub], inv_l[sub], inv_r[sub], T)
    assert len(E) > 64  # about four real matrices per sample
    # the same matrices as the solver alone, sample by sample (five_point renormalises the
    # rays, so to the matching tolerance rather than bit for bit)
    pid, E_alone = hypotheses.five_point(l[idx], r[idx])
    assert np.array_equal(pid, sample)
    for b in range(len(idx)):
        d = _distances(E_alone[pid == b], E[sample == b])
        assert np.all(d <= MATCH_TOL), (b, d)
    res = sampson_px(E, lT[:, sub], rT[:, sub], inv_l[sub], inv_r[sub])
    expected = np.sum(np.minimum(res**2, T * T), axis=1)
    assert np.allclose(cost, expected, rtol=1e-12, atol=0)
    # the same on all the pairs (the full scoring of the preemptive winners)
    full = np.sum(np.minimum(sampson_px(E, lT, rT, inv_l, inv_r) ** 2, T * T), axis=1)
    assert np.allclose(hypotheses.truncated_costs(E, lT, rT, inv_l, inv_r, T), full, rtol=1e-12, atol=0)
    # the truncation: no cost above 50 T^2; the noise-free inlier sample has the true E, at
    # zero cost on the subset's inliers (about half of it)
    assert cost.max() <= 50 * T * T
    n_out = np.isin(sub, bad).sum()
    assert cost[sample == 0].min() <= n_out * T * T < np.median(cost)


def test_best_of_batch_is_the_preemptive_selection_chunk_by_chunk():
    """One compiled call = per chunk: hypothesise, the `keep` lowest subset costs, truncated_costs."""
    s = make_scene("general", n=300, sigma_px=1.0, rng=7)
    l, r = s.rays_left, s.rays_right.copy()
    rng = np.random.default_rng(8)
    bad = rng.choice(300, 210, replace=False)  # 70 % outliers
    r[bad] = quat.normalize(rng.standard_normal((210, 3)))
    inv_l = inv_r = np.full(300, 1e-6)
    lT, rT = np.ascontiguousarray(l.T), np.ascontiguousarray(r.T)
    sub = rng.choice(300, 50, replace=False)
    args = (lT[:, sub], rT[:, sub], inv_l[sub], inv_r[sub])
    T, chunk, keep = 3.0, 64, 4
    for size in (1, 8, 64, 200, 256):
        idx = _draw_samples(rng, 300, size)
        E, cost, count = hypotheses.best_of_batch(l, r, idx, *args, lT, rT, inv_l, inv_r, T, chunk=chunk, keep=keep)
        costs, mats, total = [], [], 0
        for start in range(0, size, chunk):
            Ec, _, sub_cost = hypotheses.hypothesise(l, r, idx[start:start + chunk], *args, T)
            total += len(Ec)
            top = np.argsort(sub_cost, kind="stable")[:keep]
            costs += list(hypotheses.truncated_costs(Ec[top], lT, rT, inv_l, inv_r, T))
            mats += list(Ec[top])
        assert count == total
        if total == 0:
            assert E is None and cost == np.inf
            continue
        k = int(np.argmin(costs))
        # the same kernels on the same matrices: equal to the last bit
        assert cost == costs[k] and np.array_equal(E, mats[k])


def _degenerate_samples():
    rng = np.random.default_rng(21)
    l, r = quat.normalize(rng.standard_normal((2, 5, 3)))
    out = {}
    a, b = l.copy(), r.copy()
    a[3], b[3] = a[0], b[0]
    out["repeated pair"] = (a, b)
    # all points on a plane that holds both centres: every ray pair in one epipolar plane
    X = np.c_[rng.uniform(-1, 1, 5), np.zeros(5), rng.uniform(3, 5, 5)]
    out["rays in a plane through both centres"] = (X, X + [1.0, 0.0, 0.0])
    out["pure rotation"] = (l, l @ quat.to_matrix(quat.normalize(rng.standard_normal(4))).T)
    out["one ray five times"] = (np.tile(l[0], (5, 1)), np.tile(r[0], (5, 1)))
    out["zero rays"] = (np.zeros((5, 3)), np.zeros((5, 3)))
    return out


@pytest.mark.parametrize("name", list(_degenerate_samples()))
def test_degenerate_sample_gives_nothing(name):
    l, r = _degenerate_samples()[name]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pid, E = hypotheses.five_point(l, r)
        Eb, sample, cost = hypotheses.hypothesise(l, r, np.arange(5)[None], l.T, r.T, np.ones(5), np.ones(5), 3.0)
    assert len(E) == len(Eb) == len(sample) == len(cost) == 0


def test_degenerate_samples_leave_the_others_alone():
    L, R, _ = _scene_problems(3, 0.0, 31)
    a, b = _degenerate_samples()["repeated pair"]
    pid, E = hypotheses.five_point(np.stack([L[0], a, L[1], L[2]]), np.stack([R[0], b, R[1], R[2]]))
    pid_ok, E_ok = hypotheses.five_point(L, R)
    assert not np.any(pid == 1)
    assert np.array_equal(E, E_ok) and np.array_equal(pid[pid != 0] - 1, pid_ok[pid_ok != 0])


def _solve_one(seed):
    L, R, _ = _scene_problems(4, 1.0, seed)
    return hypotheses.five_point(L, R)


def test_spawned_worker_gives_the_same_matrices():
    """``stereo_ro.batch`` runs pairs in a spawn pool: the kernel loads (or compiles) there too."""
    with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
        pid, E = pool.submit(_solve_one, 41).result(timeout=300)
    pid0, E0 = _solve_one(41)
    assert np.array_equal(pid, pid0) and np.array_equal(E, E0)


_SOLVE_SCRIPT = ("import warnings; warnings.simplefilter('error'); import numpy as np; "
                 "from stereo_ro import hypotheses; "
                 "print(len(hypotheses.five_point(*np.random.default_rng(0).standard_normal((2, 5, 3)))[1]))")


def _run_solve(**env):
    out = subprocess.run([sys.executable, "-c", _SOLVE_SCRIPT], capture_output=True, text=True, timeout=600,
                         env=dict(os.environ, **env))
    assert out.returncode == 0, out.stderr
    assert out.stderr == ""  # warnings are errors in the script: none reaches a user
    assert int(out.stdout) == len(hypotheses.five_point(*np.random.default_rng(0).standard_normal((2, 5, 3)))[1])


def test_works_without_a_writable_cache():
    """A read-only install whose only cache location (NUMBA_CACHE_DIR, under /proc) cannot be
    written: numba finds no locator, the kernels compile without a cache, silently."""
    _run_solve(NUMBA_CACHE_DIR="/proc/stereo_ro_no_cache", NUMBA_CACHE_LOCATOR_CLASSES="UserProvidedCacheLocator")


def test_unwritable_cache_dir_is_silent():
    """NUMBA_CACHE_DIR where nothing can be written: numba falls back to the package's own cache."""
    _run_solve(NUMBA_CACHE_DIR="/proc/stereo_ro_no_cache")


def test_command_line_does_not_load_numba():
    code = "import sys, stereo_ro.cli; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_hypotheses_is_math_core():
    from tests.test_architecture import FORBIDDEN, imported_modules

    assert not FORBIDDEN & set(imported_modules(hypotheses.__file__))
