"""The mathematics of Horn (1991), sections 1-2, checked numerically.

Each test verifies a formula of the paper (with the corrections listed in the
docstring of ``stereo_ro.horn``) against an independent computation: quaternion
products, per-ray sums, finite differences or a different algorithm.

Tolerances: the identities are exact in real arithmetic; rays and quaternions are
O(1), so unless a comment says otherwise the tolerances are a few hundred float64
roundings (eps ~ 2.2e-16), scaled by the size of the sums involved.
"""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import null_space

from stereo_ro import geometry, horn
from stereo_ro import quaternion as quat
from stereo_ro.scene import make_scene

EPS = np.finfo(float).eps


# ---------------------------------------------------------------------------
# Helpers


def _orthogonal_pair(rng, count=None):
    """Random orthogonal unit quaternions q, d (shape (4,) or (count, 4))."""
    shape = (4,) if count is None else (count, 4)
    q = quat.normalize(rng.standard_normal(shape))
    d = rng.standard_normal(shape)
    d -= np.sum(d * q, axis=-1, keepdims=True) * q
    return q, quat.normalize(d)


def _random_rays(rng, n, lengths=True):
    l, r = rng.standard_normal((2, n, 3))
    if lengths:  # rays of any length
        l *= rng.uniform(0.1, 10.0, (n, 1))
        r *= rng.uniform(0.1, 10.0, (n, 1))
    return l, r


def _grad_q(q, d, l, r):
    """Gradient of e_i with respect to q from quaternion products: r_i d l_i* (eq. 25, 33)."""
    return quat.multiply(quat.multiply(quat.pure(r), d), quat.conjugate(quat.pure(l)))


def _grad_d(q, d, l, r):
    """Gradient of e_i with respect to d: -(r_i q l_i) (eq. 31 with its sign corrected)."""
    return -quat.multiply(quat.multiply(quat.pure(r), q), quat.pure(l))


def _noise_free_scene(kind="general", n=80, seed=1):
    s = make_scene(kind, n=n, sigma_px=0.0, rng=seed)
    q, d = geometry.horn_from_pose(s.R_right_from_left, s.t_right_from_left)
    return s, q, d


def _noisy_scene(kind="general", n=80, seed=2, sigma_px=0.5):
    s = make_scene(kind, n=n, sigma_px=sigma_px, rng=seed)
    q, d = geometry.horn_from_pose(s.R_right_from_left, s.t_right_from_left)
    return s, q, d


def _perturb(q, d, rng, size):
    """A start near (q, d): a rotation error and a baseline error of about ``size`` rad."""
    b = quat.multiply(d, quat.conjugate(q))[1:]
    q1 = quat.multiply(quat.from_rotation_vector(size * rng.standard_normal(3)), q)
    b1 = b + size * rng.standard_normal(3)
    b1 /= np.linalg.norm(b1)
    return q1, quat.multiply(quat.pure(b1), q1)


# ---------------------------------------------------------------------------
# The coplanarity error (eq. 1-10)


def test_coplanarity_error_three_ways():
    rng = np.random.default_rng(100)
    l, r = _random_rays(rng, 40)
    q, d = _orthogonal_pair(rng)
    e = horn.coplanarity_errors(q, d, l, r)
    # (1) the bilinear form with the matrices M_i
    M = horn.coplanarity_matrices(l, r)
    assert_allclose(np.einsum("a,nab,b->n", d, M, q), e, atol=200 * EPS * 100)
    # (2) the triple product [b l' r] with l' = q l q* and b the vector part of d q* (eq. 1, 10)
    b_quat = quat.multiply(d, quat.conjugate(q))
    assert abs(b_quat[0]) < 10 * EPS  # d . q = 0 makes b pure (eq. 40)
    b = b_quat[1:]
    lp = quat.rotate(q, l)
    triple = np.sum(b * np.cross(lp, r), axis=1)
    assert_allclose(e, triple, atol=200 * EPS * 100)  # |l||r| up to 100
    # (3) eq. 4: (r x b) . l'
    assert_allclose(e, np.sum(np.cross(r, b) * lp, axis=1), atol=200 * EPS * 100)


def test_coplanarity_error_bilinear_for_any_q_d():
    # e = d^T M q holds for arbitrary (non-unit, non-orthogonal) q and d; batched over starts.
    rng = np.random.default_rng(101)
    l, r = _random_rays(rng, 25)
    q, d = rng.standard_normal((2, 6, 4))
    e = horn.coplanarity_errors(q, d, l, r)
    assert e.shape == (6, 25)
    M = horn.coplanarity_matrices(l, r)
    assert_allclose(e, np.einsum("sa,nab,sb->sn", d, M, q), atol=1e-11)
    for k in range(6):
        assert_allclose(e[k], horn.coplanarity_errors(q[k], d[k], l, r), atol=0)


def test_coplanarity_matrices_symmetric_and_product_form():
    rng = np.random.default_rng(102)
    l, r = _random_rays(rng, 30)
    M = horn.coplanarity_matrices(l, r)
    assert M.shape == (30, 4, 4)
    assert_allclose(M, np.swapaxes(M, 1, 2), atol=0)
    # M_i = L(r_i)^T Rbar(l_i): e = (r d) . (q l) = (L(r) d) . (Rbar(l) q)
    Lr = quat.left_matrix(quat.pure(r))
    Rl = quat.right_matrix(quat.pure(l))
    assert_allclose(M, np.swapaxes(Lr, 1, 2) @ Rl, atol=1e-12)


def test_coplanarity_error_zero_at_true_pose():
    s, q, d = _noise_free_scene()
    e = horn.coplanarity_errors(q, d, s.rays_left, s.rays_right)
    # noise-free pixels: coplanar to float precision (unit rays, |e| <= 1)
    assert np.max(np.abs(e)) < 1e-13
    # the inverse pose (the wrong convention) is far from coplanar
    q_inv, d_inv = geometry.horn_from_pose(s.R_right_from_left.T, -s.R_right_from_left.T @ s.t_right_from_left)
    assert np.max(np.abs(horn.coplanarity_errors(q_inv, d_inv, s.rays_left, s.rays_right))) > 1e-3


# ---------------------------------------------------------------------------
# Gradients (eq. 22-26, 31, 33)


def test_gradients_finite_differences():
    rng = np.random.default_rng(103)
    l, r = _random_rays(rng, 20)
    q, d = _orthogonal_pair(rng)
    M = horn.coplanarity_matrices(l, r)
    h = 1e-3  # e is linear in q and in d separately: central differences are exact up to rounding
    gq_fd = np.empty((20, 4))
    gd_fd = np.empty((20, 4))
    for k in range(4):
        dk = np.zeros(4)
        dk[k] = h
        gq_fd[:, k] = (horn.coplanarity_errors(q + dk, d, l, r) - horn.coplanarity_errors(q - dk, d, l, r)) / (2 * h)
        gd_fd[:, k] = (horn.coplanarity_errors(q, d + dk, l, r) - horn.coplanarity_errors(q, d - dk, l, r)) / (2 * h)
    tol = 1e-9  # rounding of e (|e| <= |l||r| <= 100) divided by 2h
    # with M: de/dq = M d and de/dd = M q
    assert_allclose(gq_fd, M @ d, atol=tol)
    assert_allclose(gd_fd, M @ q, atol=tol)
    # with quaternion products (eq. 25, 31 corrected): de/dq = r d l*, de/dd = -(r q l)
    assert_allclose(gq_fd, _grad_q(q, d, l, r), atol=tol)
    assert_allclose(gd_fd, _grad_d(q, d, l, r), atol=tol)
    # the scan's eq. 31 sign, +(r q l), is wrong
    wrong = quat.multiply(quat.multiply(quat.pure(r), q), quat.pure(l))
    assert np.max(np.abs(gd_fd - wrong)) > 1.0


def test_eq33_alternative_forms_of_e():
    # e = (r q l) . d ... with the corrected sign: e = -(r q l) . d = (r d l*) . q
    rng = np.random.default_rng(104)
    l, r = _random_rays(rng, 20)
    q, d = _orthogonal_pair(rng)
    e = horn.coplanarity_errors(q, d, l, r)
    assert_allclose(np.sum(_grad_d(q, d, l, r) * d, axis=1), e, atol=1e-11)
    assert_allclose(np.sum(_grad_q(q, d, l, r) * q, axis=1), e, atol=1e-11)


# ---------------------------------------------------------------------------
# The moment matrix, the cost and the normal equations (eq. 15, 24-26)


def test_moment_matrix_symmetries_and_cost():
    rng = np.random.default_rng(105)
    l, r = _random_rays(rng, 50)
    M = horn.coplanarity_matrices(l, r)
    w = rng.uniform(0.1, 3.0, 50)
    P = horn.moment_matrix(M, w)
    assert P.shape == (4, 4, 4, 4)
    assert_allclose(P, np.swapaxes(P, 0, 1), atol=0)
    assert_allclose(P, np.transpose(P, (2, 3, 0, 1)), rtol=1e-13, atol=1e-13 * np.abs(P).max())
    q, d = _orthogonal_pair(rng, 5)
    e = horn.coplanarity_errors(q, d, l, r)
    expected = np.sum(w * e**2, axis=1)
    assert_allclose(horn.moment_cost(P, q, d), expected, rtol=1e-11)
    # unit weights by default
    P1 = horn.moment_matrix(M)
    assert_allclose(horn.moment_cost(P1, q, d), np.sum(e**2, axis=1), rtol=1e-11)
    assert_allclose(horn.moment_cost(P1, q[0], d[0]), np.sum(e[0] ** 2), rtol=1e-11)


def test_moment_matrix_from_rays_equals_moment_matrix_of_the_M_i():
    rng = np.random.default_rng(133)
    l, r = _random_rays(rng, 50)
    w = rng.uniform(0.5, 2.0, 50)
    for weights in (None, w):
        expected = horn.moment_matrix(horn.coplanarity_matrices(l, r), weights)
        got = horn.moment_matrix_from_rays(l, r, weights)
        assert got.shape == (4, 4, 4, 4)
        assert_allclose(got, expected, atol=1e-13 * np.abs(expected).max())


def test_normal_blocks_equal_per_ray_sums():
    rng = np.random.default_rng(106)
    l, r = _random_rays(rng, 40)
    M = horn.coplanarity_matrices(l, r)
    w = rng.uniform(0.1, 3.0, 40)
    P = horn.moment_matrix(M, w)
    q, d = _orthogonal_pair(rng, 3)
    A, B, C, s, t = horn.normal_blocks(P, q, d)
    for k in range(3):
        gq = _grad_q(q[k], d[k], l, r)  # r d l*
        gd = _grad_d(q[k], d[k], l, r)  # -(r q l)
        e = horn.coplanarity_errors(q[k], d[k], l, r)
        scale = np.sum(w * np.sum(gq**2, 1)) + np.sum(w * np.sum(gd**2, 1))
        tol = 1e-13 * scale
        assert_allclose(A[k], np.einsum("n,na,nb->ab", w, gq, gq), atol=tol)  # eq. 25
        assert_allclose(B[k], np.einsum("n,na,nb->ab", w, gq, gd), atol=tol)
        assert_allclose(C[k], np.einsum("n,na,nb->ab", w, gd, gd), atol=tol)
        assert_allclose(s[k], np.einsum("n,n,na->a", w, e, gq), atol=tol)  # eq. 26
        assert_allclose(t[k], np.einsum("n,n,na->a", w, e, gd), atol=tol)


def test_normal_blocks_gradient_and_hessian_of_the_cost():
    # With f = 1/2 sum w e^2: grad f = (s, t) (eq. 26), and since e is bilinear
    # (d^2 e / dq dd = M_i, d^2 e / dq^2 = d^2 e / dd^2 = 0) the exact Hessian is
    # [[A, B + S], [B^T + S, C]] with S = sum w e M_i; [[A, B], [B^T, C]] is its
    # Gauss-Newton part (eq. 24-25).
    rng = np.random.default_rng(107)
    l, r = _random_rays(rng, 30)
    M = horn.coplanarity_matrices(l, r)
    w = rng.uniform(0.5, 2.0, 30)
    P = horn.moment_matrix(M, w)
    q, d = _orthogonal_pair(rng, 1)
    A, B, C, s, t = horn.normal_blocks(P, q, d)
    x0 = np.r_[q[0], d[0]]

    def cost(x):
        return float(horn.moment_cost(P, x[:4], x[4:]))

    def grad(x):
        blocks = horn.normal_blocks(P, x[None, :4], x[None, 4:])
        return np.r_[blocks[3][0], blocks[4][0]]

    h = 1e-4
    fd_grad = np.array([(cost(x0 + h * np.eye(8)[k]) - cost(x0 - h * np.eye(8)[k])) / (2 * h) for k in range(8)])
    # The cost is a polynomial of degree 4; the central-difference error is ~h^2 times its
    # third derivative, ~1e-8 of its scale.
    assert_allclose(0.5 * fd_grad, np.r_[s[0], t[0]], atol=1e-6 * np.abs(fd_grad).max())
    # grad is cubic: central differences of it are exact to O(h^2) as well
    fd_hess = np.stack([(grad(x0 + h * np.eye(8)[k]) - grad(x0 - h * np.eye(8)[k])) / (2 * h) for k in range(8)], 1)
    e = horn.coplanarity_errors(q[0], d[0], l, r)
    S = np.einsum("n,n,nab->ab", w, e, M)
    H = np.block([[A[0], B[0] + S], [B[0].T + S, C[0]]])
    assert_allclose(fd_hess, H, atol=1e-6 * np.abs(H).max())
    assert np.abs(S).max() > 1e-2 * np.abs(H).max()  # the check can tell the two apart


# ---------------------------------------------------------------------------
# The bordered system (eq. 27-28)


def _bordered(P, q, d):
    A, B, C, s, t = horn.normal_blocks(P, q[None], d[None])
    K, rhs = horn.bordered_system(A, B, C, s, t, q[None], d[None])
    return K[0], rhs[0], (A[0], B[0], C[0], s[0], t[0])


def test_bordered_matrix_symmetric_and_multiplier_columns():
    rng = np.random.default_rng(108)
    l, r = _random_rays(rng, 30)
    P = horn.moment_matrix(horn.coplanarity_matrices(l, r))
    q, d = _orthogonal_pair(rng)
    K, rhs, (A, B, C, s, t) = _bordered(P, q, d)
    assert K.shape == (11, 11) and rhs.shape == (11,)
    assert_allclose(K, K.T, atol=0)
    assert_allclose(K[:4, :4], A, atol=0)
    assert_allclose(K[:4, 4:8], B, atol=0)
    assert_allclose(K[4:8, 4:8], C, atol=0)
    # lambda column (q, 0), mu column (0, d), nu column (d, q) -- the scan prints (q, d)
    assert_allclose(K[:8, 8], np.r_[q, np.zeros(4)], atol=0)
    assert_allclose(K[:8, 9], np.r_[np.zeros(4), d], atol=0)
    assert_allclose(K[:8, 10], np.r_[d, q], atol=0)
    assert_allclose(K[8:, 8:], 0.0, atol=0)
    assert_allclose(rhs, np.r_[-s, -t, 0, 0, 0], atol=0)


def test_bordered_system_is_the_gradient_of_the_lagrangian_eq21():
    # K x - rhs must equal the gradient of
    #   L = 1/2 sum w (e + gq . dq + gd . dd)^2 + lam q.dq + mu d.dd + nu (q.dd + d.dq)
    # with respect to x = (dq, dd, lam, mu, nu); this pins the nu column (d, q).
    rng = np.random.default_rng(109)
    l, r = _random_rays(rng, 30)
    w = rng.uniform(0.5, 2.0, 30)
    P = horn.moment_matrix(horn.coplanarity_matrices(l, r), w)
    q, d = _orthogonal_pair(rng)
    K, rhs, _ = _bordered(P, q, d)
    gq, gd = _grad_q(q, d, l, r), _grad_d(q, d, l, r)
    e = horn.coplanarity_errors(q, d, l, r)

    def lagrangian(x):
        dq, dd, lam, mu, nu = x[:4], x[4:8], x[8], x[9], x[10]
        lin = e + gq @ dq + gd @ dd
        return 0.5 * np.sum(w * lin**2) + lam * (q @ dq) + mu * (d @ dd) + nu * (q @ dd + d @ dq)

    x = rng.standard_normal(11) * 0.1
    h = 1e-4  # L is quadratic in x: central differences are exact up to rounding
    grad = np.array([(lagrangian(x + h * np.eye(11)[k]) - lagrangian(x - h * np.eye(11)[k])) / (2 * h)
                     for k in range(11)])
    assert_allclose(K @ x - rhs, grad, atol=1e-7 * max(1.0, np.abs(grad).max()))


def test_bordered_solution_satisfies_linearised_constraints_eq27():
    s, q, d = _noisy_scene()
    P = horn.moment_matrix(horn.coplanarity_matrices(s.rays_left, s.rays_right))
    rng = np.random.default_rng(110)
    q0, d0 = _perturb(q, d, rng, 0.05)
    K, rhs, _ = _bordered(P, q0, d0)
    x = np.linalg.solve(K, rhs)
    dq, dd = x[:4], x[4:8]
    assert abs(q0 @ dq) < 1e-12
    assert abs(d0 @ dd) < 1e-12
    assert abs(q0 @ dd + d0 @ dq) < 1e-12
    assert np.linalg.norm(x[:8]) > 1e-3  # a real step, not a trivial zero


def _null_space_step(l, r, w, q, d):
    """Constrained Gauss-Newton step computed independently of eq. 28.

    Minimise sum w (e + gq . dq + gd . dd)^2 over the null space of the constraint
    Jacobian G = [[q^T, 0], [0, d^T], [d^T, q^T]] (eq. 19).
    """
    e = horn.coplanarity_errors(q, d, l, r)
    J = np.c_[_grad_q(q, d, l, r), _grad_d(q, d, l, r)]
    G = np.array([np.r_[q, np.zeros(4)], np.r_[np.zeros(4), d], np.r_[d, q]])
    N = null_space(G)
    assert N.shape == (8, 5)
    sw = np.sqrt(w)
    y, *_ = np.linalg.lstsq(sw[:, None] * (J @ N), -sw * e, rcond=None)
    return N @ y


def test_bordered_step_equals_null_space_gauss_newton_step():
    s, q, d = _noisy_scene(n=100)
    l, r = s.rays_left, s.rays_right
    rng = np.random.default_rng(111)
    w = rng.uniform(0.5, 2.0, len(l))
    P = horn.moment_matrix(horn.coplanarity_matrices(l, r), w)
    for size in (0.02, 0.2):
        q0, d0 = _perturb(q, d, rng, size)
        K, rhs, _ = _bordered(P, q0, d0)
        x = np.linalg.solve(K, rhs)[:8]
        x_ns = _null_space_step(l, r, w, q0, d0)
        # Both solve the same well-conditioned least-squares problem; agreement to
        # cond * eps relative to the step.
        assert_allclose(x, x_ns, atol=1e-8 * np.linalg.norm(x_ns))


def test_iterate_first_step_is_the_constrained_gauss_newton_step():
    s, q, d = _noisy_scene(n=100)
    l, r = s.rays_left, s.rays_right
    P = horn.moment_matrix(horn.coplanarity_matrices(l, r))
    rng = np.random.default_rng(112)
    q0, d0 = _perturb(q, d, rng, 0.02)
    x_ns = _null_space_step(l, r, np.ones(len(l)), q0, d0)
    q_exp, d_exp = horn.orthogonalize(q0 + x_ns[:4], d0 + x_ns[4:])
    assert horn.moment_cost(P, q_exp, d_exp) < horn.moment_cost(P, q0, d0)  # so the full step is taken
    out = horn.iterate(P, q0[None], d0[None], max_iterations=1)
    assert_allclose(out.q[0], q_exp, atol=1e-10)
    assert_allclose(out.d[0], d_exp, atol=1e-10)
    assert out.iterations[0] == 1


# ---------------------------------------------------------------------------
# The step on generators (tangent_system), as the iteration solves eq. 28


def test_iterate_merged_starts_lie_within_tolerance_of_a_converged_one():
    s, _, _ = _noisy_scene(n=200, seed=3)
    P = horn.moment_matrix(horn.coplanarity_matrices(s.rays_left, s.rays_right))
    P = P / np.trace(P.reshape(16, 16))
    rng = np.random.default_rng(134)
    q0 = horn.random_quaternions(32, rng)
    d0 = horn.best_fit_d(P, q0)
    tol = 1e-6
    out = horn.iterate(P, q0, d0, step_tolerance=1e-5, min_progress=0.05, patience=2, merge_tolerance=tol)
    merged = np.flatnonzero(out.status == "merged")
    assert merged.size > 0 and np.all(out.merged_into[out.status != "merged"] == -1)
    for i in merged:
        j = out.merged_into[i]
        assert out.status[j] == "converged" and out.iterations[j] <= out.iterations[i]
        same = 1 - abs(out.q[i] @ out.q[j]) < tol and 1 - abs(out.d[i] @ out.d[j]) < tol
        twisted = 1 - abs(out.q[i] @ out.d[j]) < tol and 1 - abs(out.d[i] @ out.q[j]) < tol
        assert same or twisted
    # without merging, the same starts reach the same minima (to the search's accuracy)
    full = horn.iterate(P, q0, d0, step_tolerance=1e-5, min_progress=0.05, patience=2)
    for i in merged:
        if full.status[i] == "converged":
            j = out.merged_into[i]
            c = np.abs([full.q[i] @ out.q[j], full.q[i] @ out.d[j]]).max()
            assert 1 - c < 1e-6


@pytest.mark.parametrize("kind, seed", [("general", 3), ("near_planar", 5), ("narrow_field", 7)])
def test_iterate_compiled_equals_the_numpy_form(kind, seed):
    """The compiled loop (fixed weights) takes the NumPy form's decisions: every start's status,
    merge target and iteration count equal, its solution equal to rounding."""
    s = make_scene(kind, n=300, sigma_px=1.0, rng=seed)
    P = horn.moment_matrix(horn.coplanarity_matrices(s.rays_left, s.rays_right))
    P = P / np.trace(P.reshape(16, 16))
    rng = np.random.default_rng(seed)
    q0 = horn.random_quaternions(32, rng)
    d0 = horn.best_fit_d(P, q0)
    for merge in (1e-6, None):
        kw = dict(step_tolerance=1e-5, min_progress=0.05, patience=2, merge_tolerance=merge)
        a = horn.iterate(P, q0, d0, compiled=False, **kw)
        b = horn.iterate(P, q0, d0, **kw)
        assert np.array_equal(a.status, b.status) and np.array_equal(a.merged_into, b.merged_into)
        assert np.array_equal(a.iterations, b.iterations)
        # the same iterates up to rounding carried through the steps (the costs are ~1e-6 of the trace)
        assert np.all(1 - np.abs(np.sum(a.q * b.q, 1)) < 1e-12) and np.all(1 - np.abs(np.sum(a.d * b.d, 1)) < 1e-12)
        assert_allclose(b.cost, a.cost, rtol=1e-8, atol=1e-15)


def test_generators_keep_the_constraints_and_the_kernel_fixes_q_and_d():
    rng = np.random.default_rng(130)
    q, d = _orthogonal_pair(rng, 20)
    E = horn._OMEGA.reshape(6, 4, 4)
    assert_allclose(np.einsum("kij,lij->kl", E, E), np.eye(6), atol=1e-15)  # orthonormal basis of so(4)
    assert_allclose(E, -np.swapaxes(E, 1, 2), atol=0)
    for qi, di in zip(q, d):
        z = np.outer(di, qi).ravel()
        # (Omega q, Omega d) satisfies the linearised constraints of eq. 27 for every generator ...
        for Ek in E:
            dq, dd = Ek @ qi, Ek @ di
            assert abs(qi @ dq) < 1e-15 and abs(di @ dd) < 1e-15 and abs(qi @ dd + di @ dq) < 1e-15
        # ... the six A_k z are d (x) (E_k q) + (E_k d) (x) q ...
        W = (z @ horn._LIFT).reshape(7, 16)
        assert_allclose(W[0], z, atol=0)
        assert_allclose(W[1:], [np.outer(Ek @ di, qi).ravel() + np.outer(di, Ek @ qi).ravel() for Ek in E],
                        atol=1e-15)
        # ... and the kernel coordinates n (unit) give the one Omega that moves neither q nor d
        n = z @ horn._KERNEL
        assert abs(np.linalg.norm(n) - 1.0) < 1e-14
        Om = (n @ horn._OMEGA).reshape(4, 4)
        assert np.abs(Om @ qi).max() < 1e-15 and np.abs(Om @ di).max() < 1e-15
        # the six (E_k q, E_k d) span the 5-D tangent space of the constraints
        assert np.linalg.matrix_rank(np.c_[E @ qi, E @ di], tol=1e-12) == 5


def test_tangent_system_step_equals_the_bordered_step_eq28():
    s, q, d = _noisy_scene(n=100)
    l, r = s.rays_left, s.rays_right
    rng = np.random.default_rng(131)
    w = rng.uniform(0.5, 2.0, len(l))
    P = horn.moment_matrix(horn.coplanarity_matrices(l, r), w)
    starts = [_perturb(q, d, rng, size) for size in (0.02, 0.2, 1.0, 3.0)]
    q0, d0 = horn.orthogonalize(np.array([a for a, _ in starts]), np.array([b for _, b in starts]))
    H, g, cost = horn.tangent_system(P, q0, d0)
    assert_allclose(cost, horn.moment_cost(P, q0, d0), rtol=1e-12)
    assert_allclose(H, np.swapaxes(H, 1, 2), atol=1e-15 * np.abs(H).max())
    c = np.linalg.solve(H, -g[..., None])[..., 0]
    Om = (c @ horn._OMEGA).reshape(-1, 4, 4)
    step = np.concatenate([Om @ q0[..., None], Om @ d0[..., None]], axis=1)[..., 0]
    for k in range(len(q0)):
        K, rhs, _ = _bordered(P, q0[k], d0[k])
        x = np.linalg.solve(K, rhs)[:8]
        assert_allclose(step[k], x, atol=1e-8 * np.linalg.norm(x))


def test_root_of_the_moment_matrix_and_the_cost_as_a_sum_of_squares():
    s, q, d = _noise_free_scene(n=60)
    P = horn.moment_matrix(horn.coplanarity_matrices(s.rays_left, s.rays_right))
    L = horn._root(P)[0]
    P16 = P.reshape(16, 16)
    assert_allclose(L @ L.T, P16, atol=100 * EPS * np.trace(P16))
    rng = np.random.default_rng(132)
    qs, ds = _orthogonal_pair(rng, 10)
    X = np.stack([qs, ds], axis=1)
    assert_allclose(horn._cost_rows((L,), X), horn.moment_cost(P, qs, ds), rtol=1e-10)
    # At the noise-free truth the sum of squares stays far below the eps * trace(Phi) that
    # z^T Phi z resolves, and is never negative.
    c_true = horn._cost_rows((L,), np.stack([q, d])[None])[0]
    assert 0.0 <= c_true < 100 * EPS * np.trace(P16)


# ---------------------------------------------------------------------------
# Orthogonalisation (eq. 35-36)


def _recover_k(qp, dp, q2):
    """k with q2 parallel to q' + k d' (least squares, from the normalised output)."""
    # q2 * n = q' + k d'  ->  solve [q2, -d'] [n, k]^T = q'
    sol, *_ = np.linalg.lstsq(np.c_[q2, -dp], qp, rcond=None)
    return sol[1]


def test_orthogonalize_exactly_orthogonal_unit():
    rng = np.random.default_rng(113)
    qp = rng.standard_normal((200, 4)) * rng.uniform(0.5, 2.0, (200, 1))
    dp = rng.standard_normal((200, 4)) * rng.uniform(0.5, 2.0, (200, 1))
    q2, d2 = horn.orthogonalize(qp, dp)
    assert np.all(np.abs(np.sum(q2 * d2, axis=1)) < 10 * EPS)
    assert_allclose(np.linalg.norm(q2, axis=1), 1.0, atol=4 * EPS)
    assert_allclose(np.linalg.norm(d2, axis=1), 1.0, atol=4 * EPS)
    # q'' is in the plane of q' and d' (eq. 35), with the same k for both
    for k in range(5):
        kq = _recover_k(qp[k], dp[k], q2[k])
        kd = _recover_k(dp[k], qp[k], d2[k])
        assert_allclose(kq, kd, rtol=1e-9)
        p, S = qp[k] @ dp[k], qp[k] @ qp[k] + dp[k] @ dp[k]
        # the root of p k^2 + S k + p = 0 of smaller magnitude
        assert abs(p * kq**2 + S * kq + p) < 1e-12 * S
        assert abs(kq) <= 1.0 + 1e-12


@pytest.mark.parametrize("p_target", [1e-2, 1e-3, 1e-4, 1e-6])
def test_orthogonalize_k_tends_to_eq36(p_target):
    rng = np.random.default_rng(114)
    q, d = _orthogonal_pair(rng)
    # q' and d' with q'.d' = p_target and |q'|, |d'| a little off 1, as after a step (eq. 34)
    qp = 1.01 * q
    dp = 0.98 * d + p_target / 1.01 * q
    p = qp @ dp
    S = qp @ qp + dp @ dp
    q2, d2 = horn.orthogonalize(qp, dp)
    k = _recover_k(qp, dp, q2)
    k36 = -p / S
    # exact root: k = -(p/S)(1 + (p/S)^2 + O((p/S)^4)), so the relative gap to eq. 36 is ~(p/S)^2;
    # the recovery of k from normalised vectors costs ~1e-16 / |k| relative.
    assert abs(k / k36 - 1.0) <= 2 * (p / S) ** 2 + 1e-15 / abs(k36)
    assert abs(q2 @ d2) < 10 * EPS


def test_orthogonalize_stable_when_already_orthogonal():
    rng = np.random.default_rng(115)
    q, d = _orthogonal_pair(rng, 50)
    # exactly orthogonal in float: output equals input to rounding, no NaN
    q2, d2 = horn.orthogonalize(q, d)
    assert np.all(np.isfinite(q2)) and np.all(np.isfinite(d2))
    assert_allclose(q2, q, atol=10 * EPS)
    assert_allclose(d2, d, atol=10 * EPS)
    # q'.d' ~ 1e-17 exactly representable: e = (1, 0, 0, 0), d' = (1e-17, 1, 0, 0)
    qp = np.array([1.0, 0.0, 0.0, 0.0])
    dp = np.array([1e-17, 1.0, 0.0, 0.0])
    q2, d2 = horn.orthogonalize(qp, dp)
    assert np.all(np.isfinite(q2)) and np.all(np.isfinite(d2))
    # the input's 1e-17 is removed down to the rounding of 1e-17-sized terms (~eps * 1e-17)
    assert abs(q2 @ d2) < 1e-31
    assert_allclose(q2, qp, atol=1e-16)
    assert_allclose(d2, [0.0, 1.0, 0.0, 0.0], atol=1e-16)
    # k = -p / S = -5e-18: q'' picks up k in its second component
    assert_allclose(q2[1], -5e-18, rtol=1e-12)
    # the exact zero
    q2, d2 = horn.orthogonalize(qp, np.array([0.0, 1.0, 0.0, 0.0]))
    assert_allclose(q2, qp, atol=0)


# ---------------------------------------------------------------------------
# Symmetries (§1B)


def test_symmetries_of_the_error_section_1B():
    rng = np.random.default_rng(116)
    l, r = _random_rays(rng, 30)
    q, d = _orthogonal_pair(rng)
    e = horn.coplanarity_errors(q, d, l, r)
    tol = 1e-12
    assert_allclose(horn.coplanarity_errors(-q, d, l, r), -e, atol=tol)  # (1) same rotation
    assert_allclose(horn.coplanarity_errors(q, -d, l, r), -e, atol=tol)  # (2) reversed baseline
    assert_allclose(horn.coplanarity_errors(d, q, l, r), e, atol=tol)  # (3) the twisted pair {d, q}
    assert_allclose(horn.coplanarity_errors(-d, -q, l, r), e, atol=tol)
    # all eight members have the same squared error
    P = horn.moment_matrix(horn.coplanarity_matrices(l, r))
    members_q = np.array([q, -q, q, -q, d, -d, d, -d])
    members_d = np.array([d, d, -d, -d, q, q, -q, -q])
    assert_allclose(horn.moment_cost(P, members_q, members_d), np.sum(e**2), rtol=1e-11)
    # (2) really is the reversed baseline
    assert_allclose(geometry.pose_from_horn(q, -d)[1], -geometry.pose_from_horn(q, d)[1], atol=tol)


def test_twisted_pair_is_a_half_turn_about_the_baseline():
    rng = np.random.default_rng(117)
    q, d = _orthogonal_pair(rng)
    b = quat.multiply(d, quat.conjugate(q))[1:]
    half_turn = 2 * np.outer(b, b) - np.eye(3)  # rotation by pi about b
    assert_allclose(quat.to_matrix(d), half_turn @ quat.to_matrix(q), atol=1e-14)
    # and its baseline is the vector part of q d* = -b
    assert_allclose(quat.multiply(q, quat.conjugate(d))[1:], -b, atol=1e-15)


# ---------------------------------------------------------------------------
# The iteration (§2A-B)


def test_iterate_converges_to_noise_free_truth():
    s, q, d = _noise_free_scene(n=80)
    P = horn.moment_matrix(horn.coplanarity_matrices(s.rays_left, s.rays_right))
    rng = np.random.default_rng(118)
    starts = [_perturb(q, d, rng, 0.05) for _ in range(4)]
    q0 = np.array([a for a, _ in starts])
    d0 = np.array([b for _, b in starts])
    out = horn.iterate(P, q0, d0)
    assert list(out.status) == ["converged"] * 4
    assert np.all(out.iterations < 20)
    # The cost z^T Phi z on the moment matrix is only resolved to ~eps * trace(Phi) (it can
    # even come out slightly negative), so that is where the iteration stops (§2B, "limitations
    # of computer arithmetic"); the directly computed sum of e^2 is then below that too.
    floor = 100 * EPS * np.trace(P.reshape(16, 16))
    assert np.all(np.abs(out.cost) < floor)
    for k in range(4):
        assert np.sum(horn.coplanarity_errors(out.q[k], out.d[k], s.rays_left, s.rays_right) ** 2) < floor
    # 1 - |cos| is second order in the angle error (< 1e-9 rad below)
    assert_allclose(np.abs(out.q @ q), 1.0, atol=1e-14)
    assert_allclose(np.abs(out.d @ d), 1.0, atol=1e-14)
    R, t = geometry.pose_from_horn(out.q, out.d)
    assert np.all(geometry.rotation_angle(R, s.R_right_from_left) < 1e-9)
    assert np.all(geometry.direction_angle(t, s.t_right_from_left) < 1e-9)
    # orthogonal unit output
    assert np.all(np.abs(np.sum(out.q * out.d, axis=1)) < 1e-14)
    assert_allclose(np.linalg.norm(out.q, axis=1), 1.0, atol=1e-14)


def test_iterate_cost_non_increasing_with_step_halving():
    s, q, d = _noisy_scene(n=100, seed=1)
    P = horn.moment_matrix(horn.coplanarity_matrices(s.rays_left, s.rays_right))
    P = P / np.trace(P.reshape(16, 16))
    rng = np.random.default_rng(3)
    q0 = horn.random_quaternions(20, rng)
    d0 = horn.random_d(q0, rng)
    costs = np.array([horn.iterate(P, q0, d0, max_iterations=k).cost for k in range(0, 25)])
    assert np.all(np.diff(costs, axis=0) <= 0.0)
    assert np.all(costs[-1] < costs[0])
    # Step halving is exercised: for some starts the full step of eq. 28 raises the error,
    # yet the first accepted iterate lowers it.
    qo, do = horn.orthogonalize(q0, d0)
    A, B, C, s_, t_ = horn.normal_blocks(P, qo, do)
    K, rhs = horn.bordered_system(A, B, C, s_, t_, qo, do)
    x = np.linalg.solve(K, rhs[..., None])[..., 0]
    qn, dn = horn.orthogonalize(qo + x[:, :4], do + x[:, 4:8])
    full_worse = horn.moment_cost(P, qn, dn) > horn.moment_cost(P, qo, do)
    assert full_worse.any()
    assert np.all(costs[1][full_worse] < costs[0][full_worse])


# ---------------------------------------------------------------------------
# Starting values (§2C-D)


EXPECTED_ANGLES_DEG = {
    "tetrahedral": {0, 120, 180},
    "octahedral": {0, 90, 120, 180},
    "icosahedral": {0, 72, 120, 144, 180},
}


@pytest.mark.parametrize("name,size", [("tetrahedral", 12), ("octahedral", 24), ("icosahedral", 60)])
def test_rotation_group(name, size):
    g = horn.rotation_group(name)
    assert g.shape == (size, 4)
    assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-12)
    # distinct rotations
    G = np.abs(g @ g.T)
    np.fill_diagonal(G, 0)
    assert G.max() < 1 - 1e-6
    # closed under multiplication up to sign
    prod = quat.multiply(g[:, None], g[None, :]).reshape(-1, 4)
    best = np.max(np.abs(prod @ g.T), axis=1)
    assert_allclose(best, 1.0, atol=1e-12)
    # contains the identity; the rotation angles are those of the named group
    assert np.max(np.abs(g @ np.array([1.0, 0, 0, 0]))) == pytest.approx(1.0)
    angles = set(np.round(np.rad2deg(quat.angle(g))).astype(int).tolist())
    assert angles == EXPECTED_ANGLES_DEG[name]


def test_rotation_group_unknown_name():
    with pytest.raises(ValueError, match="unknown rotation group"):
        horn.rotation_group("dodecahedral")


@pytest.mark.parametrize("count", [30, 60, 100, 200, 500])
def test_hemisphere_quaternions(count):
    h = horn.hemisphere_quaternions(count)
    m = len(h)
    assert abs(m - count) <= 0.1 * count  # the lattice is discrete: close, not exact
    assert_allclose(np.linalg.norm(h, axis=1), 1.0, atol=1e-12)
    assert np.all(h[:, 3] >= 0)  # the hemisphere sin(alpha) >= 0
    # roughly even spacing: nearest-neighbour angles (as rotations, q ~ -q) within a factor 3
    G = np.abs(h @ h.T)
    np.fill_diagonal(G, -1)
    nn = np.arccos(np.clip(G.max(axis=1), -1, 1))
    assert nn.min() > 0
    assert nn.max() / nn.min() < 3
    # and no holes: every rotation is within the nominal spacing h = (pi^2 / m)^(1/3) of a sample
    # (a lattice of spacing h has covering radius <= sqrt(3)/2 h)
    probes = horn.random_quaternions(3000, np.random.default_rng(count))
    gap = np.arccos(np.clip(np.max(np.abs(probes @ h.T), axis=1), -1, 1)).max()
    assert gap < (np.pi**2 / m) ** (1 / 3)


def test_random_quaternions_unit_and_canonical():
    rng = np.random.default_rng(119)
    q = horn.random_quaternions(500, rng)
    assert q.shape == (500, 4)
    assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    assert np.all(q[:, 0] >= 0)
    # seeded: reproducible
    assert_allclose(horn.random_quaternions(5, np.random.default_rng(7)),
                    horn.random_quaternions(5, np.random.default_rng(7)), atol=0)


def test_random_d_orthogonal_unit():
    rng = np.random.default_rng(120)
    q = horn.random_quaternions(300, rng)
    d = horn.random_d(q, rng)
    assert d.shape == q.shape
    assert np.all(np.abs(np.sum(q * d, axis=1)) < 1e-15)
    assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-14)
    # not a fixed function of q
    d2 = horn.random_d(q, rng)
    assert np.max(np.abs(np.abs(np.sum(d * d2, axis=1)) - 1)) > 0.1


def test_best_fit_d_orthogonal_unit_and_beats_random_d():
    s, q_true, _ = _noisy_scene(n=60)
    l, r = s.rays_left, s.rays_right
    rng = np.random.default_rng(121)
    w = rng.uniform(0.5, 2.0, len(l))
    P = horn.moment_matrix(horn.coplanarity_matrices(l, r), w)
    q = horn.random_quaternions(8, rng)
    d = horn.best_fit_d(P, q)
    assert np.all(np.abs(np.sum(q * d, axis=1)) < 1e-14)
    assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-14)
    best = horn.moment_cost(P, q, d)
    for k in range(len(q)):
        qk = np.repeat(q[k : k + 1], 2000, axis=0)
        trial = horn.random_d(qk, rng)
        assert best[k] <= horn.moment_cost(P, qk, trial).min()


def test_best_fit_d_is_the_exact_constrained_minimiser():
    s, _, _ = _noisy_scene(n=60)
    l, r = s.rays_left, s.rays_right
    rng = np.random.default_rng(121)
    w = rng.uniform(0.5, 2.0, len(l))
    P = horn.moment_matrix(horn.coplanarity_matrices(l, r), w)
    q = horn.random_quaternions(8, rng)
    d = horn.best_fit_d(P, q)
    best = horn.moment_cost(P, q, d)
    for k in range(len(q)):
        # The exact constrained minimiser, two independent ways:
        # (a) the paper's route (eq. 43): b is the smallest eigenvector of sum w c c^T,
        #     c = l' x r, and d = b q;
        c = np.cross(quat.rotate(q[k], l), r)
        _, vecs = np.linalg.eigh(np.einsum("n,ni,nj->ij", w, c, c))
        d43 = quat.multiply(quat.pure(vecs[:, 0]), q[k])
        # (b) the smallest eigenvector of C(q) = sum w (M q)(M q)^T restricted to q's complement.
        Mq = horn.coplanarity_matrices(l, r) @ q[k]
        C = np.einsum("n,na,nb->ab", w, Mq, Mq)
        N = null_space(q[k][None])  # (4, 3) orthonormal basis of the complement of q
        _, v = np.linalg.eigh(N.T @ C @ N)
        d_proj = N @ v[:, 0]
        assert_allclose(abs(d43 @ d_proj), 1.0, atol=1e-12)  # (a) and (b) agree
        exact = float(horn.moment_cost(P, q[k], d43))
        # best_fit_d must reach that minimum, up to the rounding of the costs (~1e-12 relative)
        assert best[k] <= exact * (1 + 1e-9), (k, best[k], exact)
        assert_allclose(abs(d43 @ d[k]), 1.0, atol=1e-9)


def test_best_fit_d_at_true_rotation_recovers_true_d():
    s, q, d = _noise_free_scene(n=60)
    P = horn.moment_matrix(horn.coplanarity_matrices(s.rays_left, s.rays_right))
    d_fit = horn.best_fit_d(P, q[None])[0]
    # noise-free: the smallest eigenvalue is ~0, well separated, so d to ~1e-12
    assert_allclose(abs(d_fit @ d), 1.0, atol=1e-12)
    assert_allclose(d_fit, np.sign(d_fit @ d) * d, atol=1e-7)


# ---------------------------------------------------------------------------
# Weights (eq. 17)


def test_horn_weights_eq17_agree_with_solver_variance_when_coplanar():
    from stereo_ro.solver import sampson_residuals

    s = make_scene("general", n=60, sigma_px=0.0, rng=5)
    l, r = s.rays_left, s.rays_right
    R, t = s.R_right_from_left, s.t_right_from_left
    b = -t
    rng = np.random.default_rng(122)
    sig_l = rng.uniform(1e-4, 3e-3, len(l))  # radians, per ray
    sig_r = rng.uniform(1e-4, 3e-3, len(l))
    cov_l = sig_l[:, None, None] ** 2 * (np.eye(3) - l[:, :, None] * l[:, None, :])
    cov_r = sig_r[:, None, None] ** 2 * (np.eye(3) - r[:, :, None] * r[:, None, :])
    _, e, V = sampson_residuals(l, r, R, b, cov_l, cov_r)
    assert np.max(np.abs(e)) < 1e-13  # the rays are coplanar
    w = horn.horn_weights_eq17(l @ R.T, r, b, sig_l, sig_r)
    # The two differ at second order in e / |c| (~1e-13): agreement to float precision.
    assert_allclose(w, 1.0 / V, rtol=1e-9)
    # sigma0 scales the weights by sigma0^2
    assert_allclose(horn.horn_weights_eq17(l @ R.T, r, b, sig_l, sig_r, sigma0=3.0), 9.0 * w, rtol=1e-14)


def test_horn_weights_eq17_make_weighted_error_independent_of_ray_length():
    # w e^2 is the same for rays of any length (e scales with |l||r|, w with 1/(|l||r|)^2).
    s, q, d = _noisy_scene(n=40)
    l, r = s.rays_left, s.rays_right
    R, t = geometry.pose_from_horn(q, d)
    b = -t
    rng = np.random.default_rng(123)
    a_l = rng.uniform(0.2, 5.0, (len(l), 1))
    a_r = rng.uniform(0.2, 5.0, (len(l), 1))
    we2 = horn.horn_weights_eq17(l @ R.T, r, b, 1e-3, 2e-3) * horn.coplanarity_errors(q, d, l, r) ** 2
    we2_scaled = (horn.horn_weights_eq17((a_l * l) @ R.T, a_r * r, b, 1e-3, 2e-3)
                  * horn.coplanarity_errors(q, d, a_l * l, a_r * r) ** 2)
    assert_allclose(we2_scaled, we2, rtol=1e-10)
