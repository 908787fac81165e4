"""Quaternion algebra of Horn (1991), Appendix A, scalar first ``(w, x, y, z)``.

Tolerances: every identity here is exact in real arithmetic, so the tolerances are
a few multiples of float64 rounding (eps ~ 2.2e-16) on O(1) quantities, unless a
comment says otherwise.
"""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from stereo_ro import quaternion as quat

EPS = np.finfo(float).eps
TOL = 50 * EPS  # a few dozen roundings on O(1) numbers


def _rng(seed=0):
    return np.random.default_rng(seed)


def _product_a5(p, q):
    """Eq. (A5) written with scalar and vector parts, independently of quat.multiply."""
    a, av = p[..., 0], p[..., 1:]
    b, bv = q[..., 0], q[..., 1:]
    scalar = a * b - np.sum(av * bv, axis=-1)
    vector = a[..., None] * bv + b[..., None] * av + np.cross(av, bv)
    return np.concatenate([scalar[..., None], vector], axis=-1)


def _unit(rng, n):
    return quat.normalize(rng.standard_normal((n, 4)))


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


# ---------------------------------------------------------------------------
# Products


def test_multiply_matches_eq_A5():
    rng = _rng(1)
    p, q = rng.standard_normal((2, 50, 4))
    assert_allclose(quat.multiply(p, q), _product_a5(p, q), atol=TOL * 10)


def test_multiply_basis_elements_hamilton_rules():
    one, i, j, k = np.eye(4)
    assert_allclose(quat.multiply(i, j), k)
    assert_allclose(quat.multiply(j, k), i)
    assert_allclose(quat.multiply(k, i), j)
    assert_allclose(quat.multiply(j, i), -k)
    for u in (i, j, k):
        assert_allclose(quat.multiply(u, u), -one)
        assert_allclose(quat.multiply(one, u), u)
        assert_allclose(quat.multiply(u, one), u)


def test_product_equals_left_and_right_matrices():
    rng = _rng(2)
    p, q = rng.standard_normal((2, 30, 4))
    pq = quat.multiply(p, q)
    assert_allclose(np.einsum("nij,nj->ni", quat.left_matrix(p), q), pq, atol=10 * TOL)
    assert_allclose(np.einsum("nij,nj->ni", quat.right_matrix(q), p), pq, atol=10 * TOL)
    # Unit quaternions: both product matrices are orthogonal (A9: multiplication preserves dot products).
    u = _unit(rng, 10)
    for Mat in (quat.left_matrix(u), quat.right_matrix(u)):
        assert_allclose(Mat @ np.swapaxes(Mat, 1, 2), np.broadcast_to(np.eye(4), Mat.shape), atol=TOL)


def test_left_and_right_matrices_commute():
    # L(p) Rbar(q) x = p x q = Rbar(q) L(p) x, by associativity.
    rng = _rng(3)
    p, q = rng.standard_normal((2, 4))
    assert_allclose(quat.left_matrix(p) @ quat.right_matrix(q), quat.right_matrix(q) @ quat.left_matrix(p),
                    atol=10 * TOL)


def test_multiply_broadcasts():
    rng = _rng(4)
    p = rng.standard_normal((5, 1, 4))
    q = rng.standard_normal((1, 7, 4))
    out = quat.multiply(p, q)
    assert out.shape == (5, 7, 4)
    assert_allclose(out[3, 6], quat.multiply(p[3, 0], q[0, 6]))


def test_associativity():
    rng = _rng(5)
    a, b, c = rng.standard_normal((3, 40, 4))
    lhs = quat.multiply(quat.multiply(a, b), c)
    rhs = quat.multiply(a, quat.multiply(b, c))
    assert_allclose(lhs, rhs, atol=100 * TOL)


def test_not_commutative():
    rng = _rng(6)
    a, b = rng.standard_normal((2, 4))
    assert not np.allclose(quat.multiply(a, b), quat.multiply(b, a))


# ---------------------------------------------------------------------------
# Conjugate and norm


def test_conjugate():
    q = np.array([0.5, -1.0, 2.0, -3.0])
    assert_allclose(quat.conjugate(q), [0.5, 1.0, -2.0, 3.0])
    rng = _rng(7)
    a, b = rng.standard_normal((2, 20, 4))
    # (a b)* = b* a*
    assert_allclose(quat.conjugate(quat.multiply(a, b)),
                    quat.multiply(quat.conjugate(b), quat.conjugate(a)), atol=10 * TOL)
    # a a* = (a . a) e   (A7)
    aa = quat.multiply(a, quat.conjugate(a))
    expected = np.zeros_like(a)
    expected[:, 0] = np.sum(a * a, axis=1)
    assert_allclose(aa, expected, atol=20 * TOL)
    # Pure quaternions: r* = -r (A12)
    v = quat.pure(rng.standard_normal((5, 3)))
    assert_allclose(quat.conjugate(v), -v)


def test_norm_multiplicative_A10():
    rng = _rng(8)
    a, b = rng.standard_normal((2, 50, 4)) * rng.uniform(0.1, 10, (2, 50, 1))
    lhs = np.sum(quat.multiply(a, b) ** 2, axis=1)
    rhs = np.sum(a * a, axis=1) * np.sum(b * b, axis=1)
    assert_allclose(lhs, rhs, rtol=20 * TOL)


def test_identity_A9():
    # (a q) . (b q) = (a . b)(q . q)
    rng = _rng(9)
    a, b, q = rng.standard_normal((3, 50, 4))
    lhs = np.sum(quat.multiply(a, q) * quat.multiply(b, q), axis=1)
    rhs = np.sum(a * b, axis=1) * np.sum(q * q, axis=1)
    assert_allclose(lhs, rhs, atol=100 * TOL)


def test_identity_A11():
    # (a q) . b = a . (b q*)
    rng = _rng(10)
    a, b, q = rng.standard_normal((3, 50, 4))
    lhs = np.sum(quat.multiply(a, q) * b, axis=1)
    rhs = np.sum(a * quat.multiply(b, quat.conjugate(q)), axis=1)
    assert_allclose(lhs, rhs, atol=100 * TOL)


def test_pure_quaternion_identities_A13_to_A15():
    rng = _rng(11)
    r, s, t = rng.standard_normal((3, 20, 3))
    rq, sq, tq = quat.pure(r), quat.pure(s), quat.pure(t)
    rs = quat.multiply(rq, sq)
    assert_allclose(rs[:, 0], -np.sum(r * s, axis=1), atol=TOL * 10)  # A14 scalar part
    assert_allclose(rs[:, 1:], np.cross(r, s), atol=TOL * 10)  # A14 vector part
    assert_allclose(rs, quat.conjugate(quat.multiply(sq, rq)), atol=TOL * 10)
    triple = np.sum(np.cross(r, s) * t, axis=1)
    assert_allclose(np.sum(rs * tq, axis=1), triple, atol=TOL * 20)  # A15
    assert_allclose(np.sum(rq * quat.multiply(sq, tq), axis=1), triple, atol=TOL * 20)


# ---------------------------------------------------------------------------
# Rotation matrices


def test_to_matrix_is_rotation_and_matches_A18():
    rng = _rng(12)
    q = _unit(rng, 30)
    R = quat.to_matrix(q)
    assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=TOL)
    assert_allclose(np.linalg.det(R), 1.0, atol=TOL)
    # Eq. A18 for a unit quaternion: r' = r + 2 w (q x r) + 2 q x (q x r)
    v = rng.standard_normal((30, 3))
    w, qv = q[:, :1], q[:, 1:]
    expected = v + 2 * w * np.cross(qv, v) + 2 * np.cross(qv, np.cross(qv, v))
    assert_allclose(np.einsum("nij,nj->ni", R, v), expected, atol=20 * TOL)


def test_to_matrix_normalises_its_input():
    rng = _rng(13)
    q = rng.standard_normal(4)
    assert_allclose(quat.to_matrix(3.7 * q), quat.to_matrix(q / np.linalg.norm(q)), atol=TOL)


def test_rotate_equals_q_v_qconj():
    rng = _rng(14)
    q = _unit(rng, 25)
    v = rng.standard_normal((25, 3))
    sandwich = quat.multiply(quat.multiply(q, quat.pure(v)), quat.conjugate(q))
    assert_allclose(sandwich[:, 0], 0.0, atol=20 * TOL)  # A17: the scalar part stays zero
    assert_allclose(quat.rotate(q, v), sandwich[:, 1:], atol=20 * TOL)
    # -q is the same rotation (A28)
    assert_allclose(quat.rotate(-q, v), quat.rotate(q, v), atol=TOL)


def test_to_matrix_composition_matches_product():
    # The rotation of p q is "first q, then p".
    rng = _rng(15)
    p, q = _unit(rng, 2)
    assert_allclose(quat.to_matrix(quat.multiply(p, q)), quat.to_matrix(p) @ quat.to_matrix(q), atol=10 * TOL)


def test_from_matrix_round_trip_random():
    rng = _rng(16)
    q = _unit(rng, 200)
    q_back = quat.from_matrix(quat.to_matrix(q))
    # Canonical sign w >= 0 means q_back = +-q.
    assert_allclose(q_back, quat.canonical(q), atol=20 * TOL)
    assert_allclose(quat.to_matrix(q_back), quat.to_matrix(q), atol=20 * TOL)


@pytest.mark.parametrize("angle", [np.pi, np.pi - 1e-12, np.pi - 1e-7, np.pi - 1e-3])
def test_from_matrix_round_trip_near_180_degrees(angle):
    rng = _rng(17)
    axes = rng.standard_normal((20, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    axes = np.vstack([axes, np.eye(3), -np.eye(3)])  # include coordinate axes
    q = np.c_[np.full(len(axes), np.cos(angle / 2)), np.sin(angle / 2) * axes]
    R = quat.to_matrix(q)
    q_back = quat.from_matrix(R)
    # w >= 0, except that |w| below canonical()'s tie threshold (1e-15) counts as zero
    # and the sign is then set by the first significant component.
    assert np.all(q_back[:, 0] >= -1e-15)
    assert_allclose(q_back, quat.canonical(q_back), atol=0)
    # The eigenvector method is well conditioned everywhere: the rotation comes back
    # to float precision, even where w = cos(angle / 2) ~ 0.
    assert_allclose(quat.to_matrix(q_back), R, atol=20 * TOL)
    assert np.all(np.abs(np.abs(np.sum(q_back * q, axis=1)) - 1.0) <= 20 * TOL)


def test_from_matrix_exact_half_turns():
    for i in range(3):
        R = -np.eye(3)
        R[i, i] = 1.0  # half turn about axis i
        expected = np.zeros(4)
        expected[i + 1] = 1.0
        assert_allclose(quat.from_matrix(R), expected, atol=TOL)


@pytest.mark.parametrize("angle", [0.0, 1e-14, 1e-10, 1e-6])
def test_from_matrix_round_trip_near_identity(angle):
    rng = _rng(18)
    axes = rng.standard_normal((20, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    q = np.c_[np.full(20, np.cos(angle / 2)), np.sin(angle / 2) * axes]
    q_back = quat.from_matrix(quat.to_matrix(q))
    # The vector part, ~angle/2, comes back with an absolute error of a few eps.
    assert_allclose(q_back, q, atol=20 * TOL)
    assert np.all(q_back[:, 0] > 0)


def test_from_matrix_slightly_non_orthogonal_gives_nearest_rotation():
    rng = _rng(19)
    q = _unit(rng, 20)
    R = quat.to_matrix(q)
    noise = 1e-6
    R_noisy = R + noise * rng.standard_normal(R.shape)
    q_back = quat.from_matrix(R_noisy)
    assert_allclose(np.linalg.norm(q_back, axis=1), 1.0, atol=TOL)
    # Reference: the nearest rotation in the Frobenius norm (polar decomposition by SVD).
    U, _, Vt = np.linalg.svd(R_noisy)
    R_near = U @ Vt
    # The eigenvector method maximises trace(R_q^T R_noisy), which is exactly the
    # orthogonal Procrustes criterion, so it finds R_near up to float precision
    # (eigenvector accuracy ~ eps / eigen-gap, the gap being ~2).
    assert_allclose(quat.to_matrix(q_back), R_near, atol=1e3 * EPS)
    # and it is within the injected perturbation of the original rotation
    assert np.all(np.abs(quat.to_matrix(q_back) - R) < 10 * noise)


def test_from_matrix_matches_scipy():
    rng = _rng(20)
    R = Rotation.random(50, random_state=rng)
    xyzw = R.as_quat()
    wxyz = quat.canonical(np.c_[xyzw[:, 3], xyzw[:, :3]])
    assert_allclose(quat.from_matrix(R.as_matrix()), wxyz, atol=50 * TOL)


# ---------------------------------------------------------------------------
# Canonical sign


def test_canonical_w_nonnegative_and_sign_invariant():
    rng = _rng(21)
    q = _unit(rng, 500)
    c = quat.canonical(q)
    assert np.all(c[:, 0] >= 0)
    assert_allclose(np.abs(c), np.abs(q))
    assert_allclose(quat.canonical(-q), c)
    assert_allclose(quat.to_matrix(c), quat.to_matrix(q), atol=TOL)


def test_canonical_tie_breaking_at_w_zero():
    cases = {
        (0.0, -1.0, 0.0, 0.0): (0.0, 1.0, 0.0, 0.0),
        (0.0, 1.0, 0.0, 0.0): (0.0, 1.0, 0.0, 0.0),
        (0.0, 0.0, -0.6, 0.8): (0.0, 0.0, 0.6, -0.8),
        (0.0, 0.0, 0.0, -1.0): (0.0, 0.0, 0.0, 1.0),
        (-0.0, -0.6, 0.0, 0.8): (0.0, 0.6, 0.0, -0.8),
        # w within float noise of zero counts as zero: the first significant component decides.
        (-1e-17, -0.6, 0.8, 0.0): (1e-17, 0.6, -0.8, 0.0),
    }
    for q, expected in cases.items():
        assert_allclose(quat.canonical(np.array(q)), expected, atol=0)
        # unique representative: q and -q map to the same quaternion
        assert_allclose(quat.canonical(-np.array(q)), expected, atol=0)


def test_canonical_ties_batched():
    q = np.array([[0.0, -1.0, 0.0, 0.0], [-0.5, 0.5, 0.5, 0.5], [0.0, 0.0, -1.0, 0.0]])
    expected = np.array([[0.0, 1.0, 0.0, 0.0], [0.5, -0.5, -0.5, -0.5], [0.0, 0.0, 1.0, 0.0]])
    assert_allclose(quat.canonical(q), expected, atol=0)


# ---------------------------------------------------------------------------
# Rotation vectors and angles


def test_from_rotation_vector_matches_A27_and_scipy():
    rng = _rng(22)
    omega = rng.standard_normal((50, 3))
    theta = np.linalg.norm(omega, axis=1, keepdims=True)
    expected = np.c_[np.cos(theta / 2), np.sin(theta / 2) * omega / theta]
    q = quat.from_rotation_vector(omega)
    assert_allclose(q, expected, atol=10 * TOL)
    R_scipy = Rotation.from_rotvec(omega).as_matrix()
    assert_allclose(quat.to_matrix(q), R_scipy, atol=20 * TOL)


@pytest.mark.parametrize("theta", [0.0, 1e-300, 1e-20, 1e-12, 1e-9, 1e-8, 2e-8, 1e-7, 1e-5, 1e-3])
def test_from_rotation_vector_small_angle_accuracy(theta):
    rng = _rng(23)
    axes = rng.standard_normal((10, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    omega = theta * axes
    q = quat.from_rotation_vector(omega)
    # Reference without any small-angle switch: sin(theta/2) is computed to full relative
    # precision for tiny arguments, so sin(theta/2)/theta is accurate whenever theta > 0.
    half = np.sin(theta / 2) / theta if theta > 0 else 0.5
    assert_allclose(q[:, 0], np.cos(theta / 2), rtol=2 * EPS, atol=0)
    # The vector part must have a small *relative* error even when it is ~1e-300.
    assert_allclose(q[:, 1:], half * omega, rtol=4 * EPS, atol=0)
    assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=2 * EPS)
    # First order: R = I + [omega]x + O(theta^2)
    R = quat.to_matrix(q)
    for k in range(len(omega)):
        assert np.all(np.abs(R[k] - np.eye(3) - _skew(omega[k])) <= theta**2 + 4 * EPS)


def test_from_rotation_vector_mixed_batch_and_zero():
    omega = np.array([[0.0, 0.0, 0.0], [1e-10, 0.0, 0.0], [0.0, np.pi / 2, 0.0]])
    q = quat.from_rotation_vector(omega)
    assert np.all(np.isfinite(q))
    assert_allclose(q[0], [1, 0, 0, 0], atol=0)
    assert_allclose(q[1], [1, 5e-11, 0, 0], rtol=4 * EPS, atol=0)
    assert_allclose(q[2], [np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0], atol=TOL)


def test_angle():
    rng = _rng(24)
    axes = rng.standard_normal((30, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    theta = rng.uniform(0, np.pi, 30)
    q = quat.from_rotation_vector(axes * theta[:, None])
    assert_allclose(quat.angle(q), theta, atol=10 * TOL)
    assert_allclose(quat.angle(-q), theta, atol=10 * TOL)  # -q is the same rotation
    assert_allclose(quat.angle(np.array([1.0, 0, 0, 0])), 0.0, atol=0)
    assert_allclose(quat.angle(np.array([0.0, 0, 0, 1.0])), np.pi, atol=TOL)
    assert_allclose(quat.angle(np.array([1.0, 1e-12, 0, 0])), 2e-12, rtol=1e-12)


# ---------------------------------------------------------------------------
# Convention


def test_convention_quaternion_order_wxyz():
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    Rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    q = quat.from_rotation_vector(np.array([0.0, 0.0, np.pi / 2]))
    assert_allclose(q, [c, 0.0, 0.0, s], atol=TOL)
    assert_allclose(quat.from_matrix(Rz90), [c, 0.0, 0.0, s], atol=TOL)
    assert_allclose(quat.to_matrix(np.array([c, 0.0, 0.0, s])), Rz90, atol=TOL)
    assert_allclose(quat.rotate(np.array([c, 0.0, 0.0, s]), np.array([1.0, 0.0, 0.0])), [0.0, 1.0, 0.0], atol=TOL)
    # The scalar-last order (x, y, z, w) read as (w, x, y, z) is a different rotation.
    wrong = quat.to_matrix(np.array([0.0, 0.0, s, c]))
    assert not np.allclose(wrong, Rz90, atol=1e-3)
    assert np.max(np.abs(wrong - Rz90)) > 0.5


def test_log_so3_inverts_exp_so3_near_and_far_from_the_identity():
    from stereo_ro.geometry import exp_so3, log_so3

    rng = np.random.default_rng(11)
    for scale in (1e-12, 1e-6, 1e-2, 1.0, 3.0):
        for _ in range(5):
            omega = rng.standard_normal(3)
            omega *= scale / np.linalg.norm(omega)
            np.testing.assert_allclose(log_so3(exp_so3(omega)), omega, rtol=1e-9, atol=1e-15)
    np.testing.assert_array_equal(log_so3(np.eye(3)), np.zeros(3))
