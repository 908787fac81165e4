"""Five ray pairs (Horn 1991, §3, Appendices B-C): ``stereo_ro.minimal``.

Every claim of the module docstring is checked here numerically: the bilinear system and its
symmetry, the normalisation of its real roots, the counting relations, the twisted pairs, the
three solvers against each other and against OpenCV's five-point solver, and the status of
degenerate input.

Tolerances: residuals of returned solutions are at most 1e-10 by contract (in practice ~1e-16);
a known noise-free solution is found to 1e-9 in rotation angle and baseline direction.
"""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from stereo_ro import geometry, horn
from stereo_ro import minimal as mn
from stereo_ro import quaternion as quat
from stereo_ro.errors import InputError
from stereo_ro.minimal import five_pair_solutions
from stereo_ro.scene import make_scene

METHODS = ("iterate", "continuation", "eigen")
KINDS = ("general", "sideways", "forward", "near_planar", "narrow_field")


def _problem(kind, seed):
    s = make_scene(kind, n=5, sigma_px=0.0, rng=seed)
    return s, s.rays_left, s.rays_right


def _problems(kinds, count, seed):
    """Seeded noise-free problems, (P, 5, 3) each side, and their true poses."""
    rng = np.random.default_rng(seed)
    L, R, truth = [], [], []
    for p in range(count):
        s = make_scene(kinds[p % len(kinds)], n=5, sigma_px=0.0, rng=rng)
        L.append(s.rays_left)
        R.append(s.rays_right)
        truth.append((s.R_right_from_left, s.t_right_from_left))
    return np.array(L), np.array(R), truth


@pytest.fixture(scope="module")
def mixed():
    """50 seeded problems of five scene kinds, solved once by each method."""
    L, R, truth = _problems(KINDS, 50, 12345)
    sols = {m: five_pair_solutions(L, R, method=m, rng=7) for m in METHODS}
    return L, R, truth, sols


def _same_set(A, B, tol=1e-8):
    if len(A) != len(B):
        return False
    if len(A) == 0:
        return True
    D = np.linalg.norm(A[:, None] - B[None], axis=(2, 3))
    return bool(np.all(D.min(axis=1) < tol) and np.all(D.min(axis=0) < tol))


# ---------------------------------------------------------------------------
# The equations (module docstring)


def test_bilinear_system_is_the_coplanarity_error_and_orthogonality():
    rng = np.random.default_rng(0)
    l = quat.normalize(rng.standard_normal((5, 3)))
    r = quat.normalize(rng.standard_normal((5, 3)))
    F = mn.bilinear_system(l, r)
    assert F.shape == (6, 4, 4)
    assert_allclose(F, np.swapaxes(F, -1, -2), atol=0)  # symmetric: e(q, d) = e(d, q)
    q, d = quat.normalize(rng.standard_normal((2, 7, 4)))
    f = np.stack([mn.bilinear_residuals(F, q[k], d[k]) for k in range(7)])
    # eq. 8 from quaternion products, independent of M_i
    assert_allclose(f[:, :5], horn.coplanarity_errors(q, d, l, r), atol=1e-15)
    assert_allclose(f[:, 5], np.sum(q * d, axis=1), atol=1e-15)
    assert_allclose(np.stack([mn.bilinear_residuals(F, d[k], q[k]) for k in range(7)]), f, atol=1e-15)


def test_square_system_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    l, r = quat.normalize(rng.standard_normal((2, 5, 3)))
    F = mn.bilinear_system(l, r)
    x = rng.standard_normal(8)
    res, J = mn._square_system(F, x[:4], x[4:])
    h = 1e-6
    Jfd = np.stack([(mn._square_system(F, *np.split(x + h * e, 2))[0]
                     - mn._square_system(F, *np.split(x - h * e, 2))[0]) / (2 * h) for e in np.eye(8)], axis=1)
    assert_allclose(J, Jfd, atol=1e-8)


def test_twisted_pair_has_the_same_essential_matrix():
    # R(d) = R_b(pi) R(q) and t -> -t leave [t]x R unchanged (up to sign).
    rng = np.random.default_rng(2)
    q = quat.normalize(rng.standard_normal((20, 4)))
    d = rng.standard_normal((20, 4))
    d = quat.normalize(d - np.sum(d * q, 1, keepdims=True) * q)
    assert_allclose(mn._essential_of(q, d), mn._essential_of(d, q), atol=1e-14)
    assert_allclose(mn._essential_of(q, d), mn._essential_of(q, -d), atol=1e-14)
    assert_allclose(mn._essential_of(q, d), mn._essential_of(-q, d), atol=1e-14)


def test_essential_canonical_is_invariant_to_scale_and_sign():
    E = geometry.essential_matrix(geometry.exp_so3([0.1, -0.2, 0.3]), [0.3, 0.4, -1.0])
    C = mn.essential_canonical(E)
    assert_allclose(np.linalg.norm(C), 1.0, rtol=1e-15)
    assert_allclose(mn.essential_canonical(-3.7 * E), C, atol=1e-16)


def test_real_roots_with_orthogonal_q_d_normalise_to_valid_solutions():
    # With q . d = 0 among the equations the two scalings are free: the raw continuation
    # endpoints (arbitrary complex scale in the random patches) of the real roots, scaled to
    # unit length separately, already solve the system; b = d q* is then a pure unit quaternion.
    s, l, r = _problem("general", 3)
    lu, ru, _ = mn._check_input(l, r)
    F = mn.bilinear_system(lu, ru)
    pid, q, d, complete, info = mn._solve_continuation(F, np.random.default_rng(0))
    assert complete.all() and len(q) == info[0]["real_endpoints"] > 0
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    assert np.max(np.abs(mn.bilinear_residuals(F[pid], q, d))) < 1e-12
    b = quat.multiply(d, quat.conjugate(q))
    assert np.max(np.abs(b[:, 0])) < 1e-12
    assert_allclose(np.linalg.norm(b, axis=1), 1.0, atol=1e-15)


# ---------------------------------------------------------------------------
# A known solution is found


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kind,seed", [("general", 1), ("sideways", 2), ("forward", 3), ("near_planar", 4),
                                       ("narrow_field", 5), ("unequal_cameras", 6)])
def test_noise_free_solution_is_among_the_results(method, kind, seed):
    s, l, r = _problem(kind, seed)
    sol = five_pair_solutions(l, r, method=method, rng=0)
    assert sol.status == "ok", sol.message
    rot = geometry.rotation_angle(sol.R, s.R_right_from_left)
    base = geometry.direction_angle(sol.t, s.t_right_from_left)
    k = int(np.argmin(rot + base))
    assert rot[k] < 1e-9 and base[k] < 1e-9, (rot[k], base[k])
    # the scene's points are in front of both cameras: the true member is the one returned
    assert sol.cheirality[k] == 5
    q, d = geometry.horn_from_pose(s.R_right_from_left, s.t_right_from_left)
    assert np.linalg.norm(sol.q[k] - q) < 1e-9 and np.linalg.norm(sol.d[k] - d) < 1e-9


def test_solutions_satisfy_equations_and_constraints(mixed):
    L, R, _, sols = mixed
    for m, B in sols.items():
        assert np.all(B.status == "ok"), (m, B.message[B.status != "ok"])
        assert np.max(np.abs(B.residuals)) <= 1e-10
        assert_allclose(np.linalg.norm(B.q, axis=1), 1.0, atol=1e-14)
        assert_allclose(np.linalg.norm(B.d, axis=1), 1.0, atol=1e-14)
        assert np.max(np.abs(np.sum(B.q * B.d, axis=1))) < 1e-14
        assert np.all(B.q[:, 0] >= 0)
        # residuals are eq. 8 from quaternion products, for the (unit) rays of each problem
        l = L[B.problem] / np.linalg.norm(L[B.problem], axis=2, keepdims=True)
        r = R[B.problem] / np.linalg.norm(R[B.problem], axis=2, keepdims=True)
        e = np.stack([horn.coplanarity_errors(B.q[k], B.d[k], l[k], r[k]) for k in range(len(B.q))])
        assert_allclose(B.residuals, e, atol=1e-15)
        # (R, t) is the pose of (q, d); E = [t]x R annihilates the rays
        Rq, tq = geometry.pose_from_horn(B.q, B.d)
        assert_allclose(B.R, Rq, atol=1e-15)
        assert_allclose(B.t, tq, atol=1e-15)
        assert_allclose(B.R @ np.swapaxes(B.R, 1, 2), np.broadcast_to(np.eye(3), B.R.shape), atol=1e-14)
        assert_allclose(np.linalg.det(B.R), 1.0, atol=1e-14)
        assert_allclose(np.linalg.norm(B.t, axis=1), 1.0, atol=1e-14)
        E = geometry.essential_matrix(B.R, B.t)
        assert np.max(np.abs(np.einsum("kni,kij,knj->kn", r, E, l))) < 1e-10
        assert_allclose(mn.essential_canonical(E)[0::2], B.E, atol=1e-12)
        assert np.all(B.sigma_min > mn.SINGULAR_TOL)


def test_cheirality_matches_geometry(mixed):
    L, R, _, sols = mixed
    B = sols["eigen"]
    for p in range(5):
        sol = B[p]
        l = L[p] / np.linalg.norm(L[p], axis=1, keepdims=True)
        r = R[p] / np.linalg.norm(R[p], axis=1, keepdims=True)
        assert_allclose(sol.cheirality, geometry.cheirality_counts(l, r, sol.R, sol.t))
        assert_allclose(sol.cheirality, sol.in_front.sum(axis=1))


# ---------------------------------------------------------------------------
# Counting relations


def test_counting_relations(mixed):
    _, _, _, sols = mixed
    for m, B in sols.items():
        for sol in B:
            n_e = sol.n_essential
            # at most 20 solutions (q, d) up to sign, in twisted pairs: at most 10 essential matrices
            assert sol.n_solutions == 2 * n_e <= mn.MAX_SOLUTIONS
            # complex roots pair up: an even number of real essential matrices, (q, d) in groups of 4
            assert n_e % 2 == 0 and sol.n_solutions % 4 == 0
            # solutions 2j, 2j+1 are (q, d) and (d, +-q): the same lines exchanged
            q0, d0, q1, d1 = sol.q[0::2], sol.d[0::2], sol.q[1::2], sol.d[1::2]
            assert_allclose(np.abs(np.sum(q0 * d1, axis=1)), 1.0, atol=1e-12)
            assert_allclose(np.abs(np.sum(d0 * q1, axis=1)), 1.0, atol=1e-12)
            # each ray is in front for exactly one of the four members of an essential matrix
            assert np.all(sol.member_cheirality.sum(axis=1) == 5)
            assert_allclose(sol.member_cheirality[:, 0], sol.cheirality[0::2])
            assert np.all(sol.cheirality[0::2] >= sol.cheirality[1::2])
            assert np.all(np.diff(sol.member_cheirality.max(axis=1)) <= 0)  # most in front first


def test_continuation_tracks_twenty_roots(mixed):
    _, _, _, sols = mixed
    B = sols["continuation"]
    for sol in B:
        assert sol.info["paths_tracked"] == 10  # the q/d symmetry halves the 20 paths (§3)
        assert sol.info["endpoints"] == mn.MAX_SOLUTIONS
        assert sol.info["singular_endpoints"] == 0
        assert sol.info["real_endpoints"] == sol.n_solutions


def test_start_system_roots_one_per_partition():
    # Appendix B: the start system has one root per split of the six equations into 3 + 3.
    rng = np.random.default_rng(3)
    for symmetric, count in ((False, 20), (True, 10)):
        s = mn._start_system(rng, symmetric)
        assert len(s.x0) == count
        q, d = s.x0[:, :4], s.x0[:, 4:]
        g = (q @ s.alpha.T) * (d @ s.beta.T)
        assert np.max(np.abs(g)) < 1e-13
        assert_allclose(q @ s.a, 1.0, atol=1e-13)
        assert_allclose(d @ s.b, 1.0, atol=1e-13)
    s = mn._start_system(rng, False)
    assert len({tuple(p) for p in s.partitions}) == 20
    # symmetric: the exchange (d, q) of a root is the root of the complementary partition, so the
    # 10 tracked roots and their exchanges are the 20 distinct roots
    s = mn._start_system(rng, True)
    assert all(0 in p for p in s.partitions)
    x = np.concatenate([s.x0, np.concatenate([s.x0[:, 4:], s.x0[:, :4]], axis=1)])
    q, d = x[:, :4], x[:, 4:]
    assert np.max(np.abs((q @ s.alpha.T) * (d @ s.alpha.T))) < 1e-13
    assert_allclose(d @ s.a, 1.0, atol=1e-13)
    dist = np.linalg.norm(x[:, None] - x[None], axis=2) + np.eye(20)
    assert dist.min() > 1e-3


# ---------------------------------------------------------------------------
# The methods agree with each other and with OpenCV


def test_methods_agree(mixed):
    _, _, _, sols = mixed
    ref = sols["eigen"]
    for m in ("iterate", "continuation"):
        B = sols[m]
        for p in range(len(B)):
            assert _same_set(B[p].E, ref[p].E), (m, p, B[p].n_essential, ref[p].n_essential)


def test_continuation_without_symmetry_and_with_reverse_check_agree():
    L, R, _ = _problems(("general", "near_planar"), 8, 99)
    a = five_pair_solutions(L, R, method="continuation", rng=1)
    b = five_pair_solutions(L, R, method="continuation", rng=2, symmetric=False)
    c = five_pair_solutions(L, R, method="continuation", rng=3, reverse_check=True)
    assert b[0].info["paths_tracked"] == 20
    assert c.stats["reverse_mismatches"] == 0
    for p in range(8):
        assert _same_set(a[p].E, b[p].E) and _same_set(a[p].E, c[p].E)


def _opencv_essentials(l, r):
    xl = l[:, :2] / l[:, 2:]
    xr = r[:, :2] / r[:, 2:]
    E, _ = cv2.findEssentialMat(xl, xr, focal=1.0, pp=(0.0, 0.0), method=cv2.RANSAC, prob=0.999, threshold=1e-3)
    return np.zeros((0, 3, 3)) if E is None else mn.essential_canonical(E.reshape(-1, 3, 3))


def test_agreement_with_opencv_on_a_seeded_set(mixed):
    # cv2.findEssentialMat on exactly five points returns every solution of its kernel, stacked.
    # OpenCV does not polish its roots: where they differ from ours by more than 1e-6, Newton's
    # method from OpenCV's matrix lands on ours (the same root, less accurate).
    L, R, _, sols = mixed
    cv2.setNumThreads(1)
    exact = 0
    for p in range(len(L)):
        theirs = _opencv_essentials(L[p], R[p])
        lu, ru, _ = mn._check_input(L[p], R[p])
        F = mn.bilinear_system(lu, ru)[0]
        q, d = mn._horn_from_essential(theirs)
        q, d, res, _, conv = mn.polish(np.broadcast_to(F, (len(q), 6, 4, 4)), q, d, iterations=8)
        assert np.all(conv & (res < 1e-10))
        polished = mn._essential_of(q, d)
        for m in METHODS:
            ours = sols[m][p].E
            assert _same_set(ours, polished), (m, p)
        exact += _same_set(sols["eigen"][p].E, theirs, tol=1e-6)
    # measured: 50 of 50; on 1000-problem sets 1-4 % of OpenCV's sets differ by more than 1e-6
    # (unpolished, ill-conditioned roots; docs/MINIMAL.md), so allow a few
    assert exact >= 47


# ---------------------------------------------------------------------------
# Iteration options (§2C, §2D)


@pytest.mark.parametrize("strategy,start_d", [("group", "best_fit"), ("hemisphere", "best_fit"), ("random", "random")])
def test_iteration_start_strategies(strategy, start_d):
    L, R, truth = _problems(("general", "narrow_field"), 6, 5)
    ref = five_pair_solutions(L, R, method="eigen")
    B = five_pair_solutions(L, R, method="iterate", start_strategy=strategy, start_d=start_d, rng=4)
    for p in range(6):
        assert B[p].info["start_strategy"] == strategy and B[p].info["start_d"] == start_d
        assert B[p].info["batches"] >= 2
        assert _same_set(B[p].E, ref[p].E), (p, B[p].n_essential, ref[p].n_essential)
    if strategy == "group":
        assert B[0].info["starts"] % 60 == 0


def test_batched_equals_single_and_is_reproducible():
    L, R, _ = _problems(("general", "near_planar", "forward"), 6, 31)
    for m in METHODS:
        B = five_pair_solutions(L, R, method=m, rng=11)
        B2 = five_pair_solutions(L, R, method=m, rng=11)
        assert_allclose(B.q, B2.q, atol=0)
        for p in range(6):
            one = five_pair_solutions(L[p], R[p], method=m, rng=11)
            assert isinstance(one, mn.FivePairSolutions)
            assert _same_set(one.E, B[p].E)
            assert one.status == B.status[p]


def test_essential_candidates_fast_path(mixed):
    L, R, _, sols = mixed
    ref = sols["eigen"]
    pid, E = mn.essential_candidates(L, R)
    pid_r, E_r = mn.essential_candidates(L, R, refine=True)
    for p in range(len(L)):
        assert _same_set(E_r[pid_r == p], ref[p].E)
        # unpolished: the same roots, to the accuracy of the eigenvectors
        assert _same_set(E[pid == p], ref[p].E, tol=1e-3)
    p1, E1 = mn.essential_candidates(L[0], R[0])
    assert np.all(p1 == 0) and _same_set(E1, E[pid == 0])


def test_ray_length_does_not_matter():
    s, l, r = _problem("general", 8)
    scale = np.random.default_rng(0).uniform(0.1, 10.0, (2, 5, 1))
    a = five_pair_solutions(l, r, method="eigen")
    b = five_pair_solutions(l * scale[0], r * scale[1], method="eigen")
    assert _same_set(a.E, b.E)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_random_rays_property(seed):
    # Rays without an underlying scene: any even number of real essential matrices, 0 included.
    rng = np.random.default_rng(seed)
    l, r = quat.normalize(rng.standard_normal((2, 5, 3)))
    sol = five_pair_solutions(l, r, method="eigen")
    assert sol.status in ("ok", "no_real_solution", "incomplete")
    if sol.status != "incomplete":
        assert sol.n_essential % 2 == 0 and sol.n_essential <= 10
    assert sol.n_solutions == 2 * sol.n_essential
    if sol.n_solutions:
        assert np.max(np.abs(sol.residuals)) <= 1e-10
    if sol.status == "no_real_solution":
        assert sol.n_solutions == 0 and sol.message


def test_no_real_solution_status():
    # A seeded random-ray problem whose 20 roots are all complex.
    rng = np.random.default_rng(0)
    for _ in range(200):
        l, r = quat.normalize(rng.standard_normal((2, 5, 3)))
        sol = five_pair_solutions(l, r, method="eigen")
        if sol.n_solutions == 0:
            break
    else:
        pytest.fail("no problem without real solutions in 200 random ones")
    assert sol.status == "no_real_solution"
    for m in ("iterate", "continuation"):
        other = five_pair_solutions(l, r, method=m, rng=0)
        assert other.status == "no_real_solution" and other.n_solutions == 0
    cont = five_pair_solutions(l, r, method="continuation", rng=0)
    assert cont.info["endpoints"] == 20 and cont.info["real_endpoints"] == 0


# ---------------------------------------------------------------------------
# Path jumping


def test_path_jumping_is_detected_and_repaired():
    # Deliberately sloppy tracking (long steps, loose predictor test) makes paths jump; jumps show
    # as two paths at one non-singular root, and retracking restores every root.
    L, R, _ = _problems(("general",), 12, 7000)
    lu, ru, _ = mn._check_input(L, R)
    F = mn.bilinear_system(lu, ru)
    ref = five_pair_solutions(L, R, method="eigen")
    sloppy = mn._TrackOptions(h0=0.5, h_max=1.0, predict_tol=0.5, end_zone=0.0, corrector_iterations=6,
                              correct_tol=1e-6)
    _, _, _, complete0, info0 = mn._solve_continuation(F, np.random.default_rng(1), options=sloppy, max_retracks=0)
    assert sum(i["path_jumps"] for i in info0) > 0 and not complete0.all()
    pid, q, d, complete, info = mn._solve_continuation(F, np.random.default_rng(1), options=sloppy, max_retracks=2)
    assert complete.all() and sum(i["retracks"] for i in info) > 0
    q, d, res, _, conv = mn.polish(F[pid], q, d)
    keep = mn._unique(pid[conv], q[conv], d[conv], len(F))
    counts = np.bincount(pid[conv][keep], minlength=len(F))
    assert np.array_equal(counts, ref.n_essential)
    # reverse tracking (Appendix C) also flags them
    _, _, _, _, info_r = mn._solve_continuation(F, np.random.default_rng(1), options=sloppy, max_retracks=0,
                                                reverse_check=True)
    assert sum(i["reverse_mismatches"] for i in info_r) > 0


# ---------------------------------------------------------------------------
# Degenerate and invalid input


@pytest.mark.parametrize("method", METHODS)
def test_repeated_ray_pair_is_degenerate(method):
    s, l, r = _problem("general", 9)
    l, r = l.copy(), r.copy()
    l[4], r[4] = l[1], r[1]
    sol = five_pair_solutions(l, r, method=method, rng=0)
    assert sol.status == "degenerate" and "same" in sol.message
    assert sol.n_solutions == 0


@pytest.mark.parametrize("method", METHODS)
def test_rays_in_one_plane_through_both_centres_are_degenerate(method):
    # Points in a plane that contains the baseline: every ray lies in that one epipolar plane.
    rng = np.random.default_rng(4)
    R = geometry.exp_so3([0.05, -0.1, 0.02])
    c = np.array([1.0, 0.1, 0.0])  # right centre in left coordinates
    n = np.cross(c, [0.0, 0.3, 1.0])  # plane through both centres
    u, v = geometry.tangent_basis(n / np.linalg.norm(n)).T
    X = (rng.uniform(-2, 2, (5, 1)) * u + rng.uniform(3, 6, (5, 1)) * v) * np.sign(v[2])
    l = X / np.linalg.norm(X, axis=1, keepdims=True)
    Xr = (X - c) @ R.T
    r = Xr / np.linalg.norm(Xr, axis=1, keepdims=True)
    sol = five_pair_solutions(l, r, method=method, rng=0)
    assert sol.status == "degenerate" and "dependent" in sol.message
    assert sol.n_solutions == 0


def test_exactly_planar_scene_is_not_degenerate():
    # Points on one plane (not through a centre) still give isolated solutions, the truth among them.
    rng = np.random.default_rng(3)
    R = geometry.exp_so3([0.05, -0.1, 0.02])
    t = -R @ np.array([1.0, 0.2, 0.1])
    X = np.c_[rng.uniform(-2, 2, (5, 2)), np.zeros(5)] @ geometry.exp_so3([0.3, 0.2, 0.0]).T + [0, 0, 5]
    l = X / np.linalg.norm(X, axis=1, keepdims=True)
    Xr = X @ R.T + t
    r = Xr / np.linalg.norm(Xr, axis=1, keepdims=True)
    sets = []
    for m in METHODS:
        sol = five_pair_solutions(l, r, method=m, rng=0)
        assert sol.status == "ok"
        err = geometry.rotation_angle(sol.R, R) + geometry.direction_angle(sol.t, t)
        assert err.min() < 1e-9
        sets.append(sol.E)
    assert _same_set(sets[0], sets[1]) and _same_set(sets[0], sets[2])


def test_pure_rotation_is_degenerate():
    rng = np.random.default_rng(5)
    l = quat.normalize(rng.standard_normal((5, 3)))
    r = l @ geometry.exp_so3([0.2, 0.1, -0.3]).T
    sol = five_pair_solutions(l, r, method="eigen")
    assert sol.status == "degenerate" and "parallax" in sol.message


def test_degenerate_problems_in_a_batch_leave_the_others_alone():
    L, R, truth = _problems(("general",), 4, 77)
    L, R = L.copy(), R.copy()
    L[2, 3], R[2, 3] = L[2, 0], R[2, 0]
    for m in METHODS:
        B = five_pair_solutions(L, R, method=m, rng=0)
        assert list(B.status) == ["ok", "ok", "degenerate", "ok"]
        assert B[2].n_solutions == 0 and np.all(B.n_essential[[0, 1, 3]] >= 2)


@pytest.mark.parametrize("bad", [np.zeros((4, 3)), np.zeros((5, 2)), np.zeros((2, 3, 5, 3)), "rays"])
def test_wrong_shapes_raise(bad):
    good = np.ones((5, 3))
    with pytest.raises(InputError):
        five_pair_solutions(bad, good)


def test_nan_zero_and_mismatch_raise():
    s, l, r = _problem("general", 10)
    bad = l.copy()
    bad[2, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        five_pair_solutions(bad, r)
    bad = l.copy()
    bad[0] = 0.0
    with pytest.raises(InputError, match="zero-length"):
        five_pair_solutions(bad, r)
    with pytest.raises(InputError, match="differ"):
        five_pair_solutions(np.stack([l, l]), r)
    with pytest.raises(InputError, match="method"):
        five_pair_solutions(l, r, method="newton")
    with pytest.raises(InputError, match="start_strategy"):
        five_pair_solutions(l, r, start_strategy="grid")
