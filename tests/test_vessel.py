"""Vessel model (thesis Sec. 2.4, eq. 2.5-2.9, Appendix B)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_jax import vessel
from formation_jax.kinematics import rotation

pytestmark = pytest.mark.unit  # no solve (tests/conftest.py)

# Appendix B, typed again from the thesis (B.4)-(B.9), independently of vessel.py
M_R = 1e7 * np.array(
    [[0.026267070914126, 0, 0], [0, 0.026267070914126, -0.127532446870796], [0, -0.127532446870796, 3.632552946785921]]
)
M_A = 1e7 * np.array(
    [[0.001254155924657, 0, 0], [0, 0.050080510599731, 0.053729323885923], [0, 0.053729323885923, 3.058410000661727]]
)
D_L = 1e6 * np.array(
    [[0.000024881864101, 0, 0], [0, 0.009865273373387, 0.001374903311471], [0, 0.000710605692916, 2.813354837263425]]
)
D_U = 1e6 * np.array([[0.002375323545585, 0, 0], [0, 0.008842970679035, 0], [0, 0.111773504851143, 6.047977827568305]])
D_V = 1e7 * np.array([[0, 0, 0], [0, 0.000282988598239, 0.013494819354102], [0, 0, 1.188650447871845]])
D_R = 1e8 * np.array([[0, 0, 0], [0, 0.009537450243184, 0], [0, 0, 1.562879800522891]])

V = vessel.waterfall()
_ACCELERATION = jax.jit(lambda psi, nu, tau, b=None: V.acceleration(psi, nu, tau, b))  # compiled once per signature

finite = dict(allow_nan=False, allow_infinity=False)
speeds = st.tuples(
    st.floats(-15, 15, **finite), st.floats(-5, 5, **finite), st.floats(-0.5, 0.5, **finite)
)  # (u, v, r): beyond what the Waterfall does
unit3 = st.tuples(*[st.floats(-1, 1, **finite)] * 3).filter(lambda q: np.linalg.norm(q) > 1e-3)


def test_waterfall_matrices_equal_appendix_b():
    np.testing.assert_allclose(V.M, M_R + M_A, rtol=1e-15, atol=0)
    np.testing.assert_allclose(V.D_L, D_L, rtol=1e-15, atol=0)
    np.testing.assert_allclose(V.D_u, D_U, rtol=1e-15, atol=0)
    np.testing.assert_allclose(V.D_v, D_V, rtol=1e-15, atol=0)
    np.testing.assert_allclose(V.D_r, D_R, rtol=1e-15, atol=0)
    assert V.M.dtype == jnp.float64
    # a few entries written out: M_11 = 0.026267070914126e7 + 0.001254155924657e7
    assert float(V.M[0, 0]) == pytest.approx(275212.26838783, rel=1e-13)
    assert float(V.M[1, 2]) == pytest.approx(-738031.22984873, rel=1e-13)
    assert float(V.M[2, 2]) == pytest.approx(66909629.47447648, rel=1e-13)


def test_mass_matrix_symmetric_positive_definite():
    M = np.asarray(V.M)
    np.testing.assert_array_equal(M, M.T)  # (2.6), (B.2)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    # the structure (B.10) relies on: M_12 = M_13 = 0
    assert M[0, 1] == 0 and M[0, 2] == 0


def c_b10(M, nu):
    """(B.10) literally."""
    u, v, r = nu
    a = M[1, 1] * v + M[1, 2] * r
    return np.array([[0, 0, -a], [0, 0, M[0, 0] * u], [a, -M[0, 0] * u, 0]])


@settings(max_examples=60, deadline=None)
@given(speeds)
def test_coriolis_skew_and_equal_b10(nu):
    nu = np.array(nu)
    C = np.asarray(V.coriolis(jnp.asarray(nu)))
    np.testing.assert_array_equal(C, -C.T)  # (2.8)
    np.testing.assert_allclose(C, c_b10(np.asarray(V.M), nu), rtol=1e-14, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(speeds, unit3)
def test_damping_positive_definite(nu, q):
    """(2.7): q^T D(nu) q > 0 for all q != 0, all nu, although D is not symmetric."""
    D = np.asarray(V.damping(jnp.asarray(nu)))
    q = np.asarray(q)
    assert q @ D @ q > 0
    # and with margin: the symmetric part is positive definite
    assert np.linalg.eigvalsh(0.5 * (D + D.T)).min() > 0


@settings(max_examples=50, deadline=None)
@given(speeds)
def test_damping_equals_b3(nu):
    u, v, r = nu
    expected = D_L + D_U * abs(u) + D_V * abs(v) + D_R * abs(r)
    np.testing.assert_allclose(np.asarray(V.damping(jnp.asarray(nu))), expected, rtol=1e-13, atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(
    speeds,
    st.floats(-10, 10, **finite),
    st.tuples(*[st.floats(-1e6, 1e6, **finite)] * 3),
    st.tuples(*[st.floats(-1e6, 1e6, **finite)] * 3),
)
def test_acceleration_solves_2_9b(nu, psi, tau, b):
    """M nu_dot + D(nu) nu + C(nu) nu = tau + R(psi)^T b (2.9b), and without b (2.5b)."""
    nu, tau, b = np.array(nu), np.array(tau), np.array(b)
    M = M_R + M_A
    lhs_terms = (D_L + D_U * abs(nu[0]) + D_V * abs(nu[1]) + D_R * abs(nu[2])) @ nu + c_b10(M, nu) @ nu
    R = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
    nu_dot = np.asarray(_ACCELERATION(psi, jnp.asarray(nu), jnp.asarray(tau), jnp.asarray(b)))
    scale = np.abs(tau).sum() + np.abs(b).sum() + np.abs(lhs_terms).sum() + 1.0
    np.testing.assert_allclose(M @ nu_dot + lhs_terms, tau + R.T @ b, rtol=0, atol=1e-12 * scale)
    nu_dot0 = np.asarray(_ACCELERATION(psi, jnp.asarray(nu), jnp.asarray(tau)))
    np.testing.assert_allclose(M @ nu_dot0 + lhs_terms, tau, rtol=0, atol=1e-12 * scale)
    # the disturbance is in the Earth frame: a pure north force on a vessel heading east pushes it to port (-sway)
    if abs(b[0]) > 1.0:
        d = np.asarray(_ACCELERATION(np.pi / 2, jnp.asarray(nu), jnp.asarray(tau), jnp.asarray([b[0], 0.0, 0.0])))
        np.testing.assert_allclose(M @ (d - np.asarray(_ACCELERATION(np.pi / 2, jnp.asarray(nu), jnp.asarray(tau)))),
                                   [0.0, -b[0], 0.0], rtol=0, atol=1e-12 * scale)


def test_kinematics_and_stack():
    eta = jnp.array([1.0, 2.0, 0.7])
    nu = jnp.array([3.0, -1.0, 0.1])
    np.testing.assert_allclose(vessel.kinematics(eta, nu), rotation(0.7) @ nu)  # (2.5a)
    s = vessel.stack([V, V, V])
    assert s.M.shape == (3, 3, 3) and s.D_r.shape == (3, 3, 3)
    out = jax.vmap(lambda v, n: v.damping(n))(s, jnp.stack([nu, 2 * nu, -nu]))
    np.testing.assert_allclose(out[1], V.damping(2 * nu))


def test_elementwise_forms_equal_the_matrix_forms():
    """linalg3 and the elementwise force methods (the closed loop's hot path) against the
    matrix forms: C(nu) w, D(nu) w, M^-1 b, A x, stacked over vessels."""
    from formation_jax import linalg3
    from formation_jax.kinematics import cos_sin, rotate

    rng = np.random.default_rng(3)
    nu, w = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    s = vessel.stack([V] * 4)
    for i in range(4):
        np.testing.assert_allclose(s.coriolis_force(jnp.asarray(nu))[i], np.asarray(V.coriolis(jnp.asarray(nu[i]))) @ nu[i],
                                   rtol=1e-13, atol=1e-6)
        np.testing.assert_allclose(s.coriolis_force(jnp.asarray(nu), jnp.asarray(w))[i],
                                   np.asarray(V.coriolis(jnp.asarray(nu[i]))) @ w[i], rtol=1e-13, atol=1e-6)
        np.testing.assert_allclose(s.damping_force(jnp.asarray(nu), jnp.asarray(w))[i],
                                   np.asarray(V.damping(jnp.asarray(nu[i]))) @ w[i], rtol=1e-13, atol=1e-6)
    A = rng.normal(size=(5, 3, 3)) + 3 * np.eye(3)
    b = rng.normal(size=(5, 3))
    np.testing.assert_allclose(linalg3.solve(jnp.asarray(A), jnp.asarray(b)), np.linalg.solve(A, b[..., None])[..., 0],
                               rtol=1e-12)
    np.testing.assert_allclose(linalg3.matvec(jnp.asarray(A), jnp.asarray(b)), np.einsum("kij,kj->ki", A, b), rtol=1e-13)
    X = rng.normal(size=(3, 4))
    np.testing.assert_allclose(linalg3.matmul(jnp.asarray(A[0]), jnp.asarray(X)), A[0] @ X, rtol=1e-13)
    np.testing.assert_allclose(linalg3.materialize(jnp.asarray(b)), b, rtol=0, atol=0)
    psi = 0.7
    np.testing.assert_allclose(rotate(psi, jnp.asarray(b)), b @ np.asarray(rotation(psi)).T, rtol=1e-14)
    np.testing.assert_allclose(rotate(psi, jnp.asarray(b), transpose=True), b @ np.asarray(rotation(psi)), rtol=1e-14)
    # cos_sin is differentiable to second order: d^2/dpsi^2 (cos, sin) = -(cos, sin)
    d2 = jax.jacfwd(jax.jacfwd(lambda p: jnp.stack(cos_sin(p))))(psi)
    np.testing.assert_allclose(d2, [-np.cos(psi), -np.sin(psi)], rtol=1e-14)


def test_structural_zeros_are_skipped_only_when_known():
    """A matrix known at trace time contributes only its nonzero entries (fewer operations in the
    lowered program); a traced one is used in full, so a gain varied across a vmapped batch (here
    an entry that is zero in the first matrix and not in the second) is never dropped."""
    from formation_jax import linalg3

    rng = np.random.default_rng(5)
    K = np.diag([2.0, 3.0, 4.0])
    x = jnp.asarray(rng.normal(size=(4, 3)))
    n_ops = lambda f: jax.jit(f).lower(x).as_text().count(" = stablehlo.multiply")  # noqa: E731
    assert n_ops(lambda x: linalg3.matvec(K, x)) == 3
    assert n_ops(lambda x: linalg3.matvec(jnp.asarray(rng.normal(size=(3, 3))), x)) == 9
    Ks = np.stack([K, K + np.eye(3)[[1]].T @ np.eye(3)[[0]] * 5.0])  # second: K[1, 0] = 5
    got = jax.vmap(lambda k: linalg3.matvec(k, x[0]))(jnp.asarray(Ks))
    np.testing.assert_allclose(got, np.einsum("kij,j->ki", Ks, np.asarray(x[0])), rtol=1e-14)
    assert float(got[1, 1]) != float(got[0, 1])
    # a known matrix is inverted at trace time; a traced one by the adjugate: the same values
    M = np.asarray(V.M)
    want = np.linalg.solve(M, np.asarray(x).T).T
    np.testing.assert_allclose(linalg3.solve(M, x), want, rtol=1e-12)
    np.testing.assert_allclose(jax.jit(linalg3.solve)(jnp.asarray(M), x), want, rtol=1e-12)


def test_potential_gradients_are_the_derivatives_of_the_potentials():
    """gamma_k = (dP_k/dz)^T (3.13) in closed form for (3.62) and (3.63), against autodiff."""
    from formation_jax.activation import QuadraticPotential, QuarticPotential

    z = jnp.asarray(np.random.default_rng(6).normal(size=(5, 3)))
    for P in (QuadraticPotential(3000.0, 6e5), QuarticPotential(3000.0, 6e5, 20.0, 4e3)):
        np.testing.assert_allclose(P.gradient(z), jax.vmap(jax.grad(P))(z), rtol=1e-13)
