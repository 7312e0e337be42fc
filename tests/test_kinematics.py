"""R(psi), S (Sec. 2.4.1) and the orientation handler, Algorithm 1 (Sec. 3.2.5.1)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from formation_jax import kinematics
from formation_jax.kinematics import S, angle_error, rotation, shortest_angle, wrap_pose_error

pytestmark = pytest.mark.unit  # no solve (tests/conftest.py)

finite = dict(allow_nan=False, allow_infinity=False, allow_subnormal=False)  # XLA flushes subnormals to 0
angles = st.floats(-200.0, 200.0, **finite)


def algorithm1(psi, psi_d):
    """Algorithm 1 of the thesis, line by line (thesis.txt line ~870)."""
    if abs(psi - psi_d) > math.pi:  # line 4
        a = math.floor(abs((psi - psi_d) / math.pi))  # line 5
        n = math.floor(abs((a - 1) / 2))  # line 6
        if psi > psi_d:  # line 7
            return psi - (n + 1) * 2 * math.pi  # line 8
        return psi + (n + 1) * 2 * math.pi  # line 10
    return psi  # line 13


def _impl(psi, psi_d):
    return float(shortest_angle(jnp.float64(psi), jnp.float64(psi_d)))


TIE = 1e-9  # |psi - psi_d| within this of an odd multiple of pi counts as a tie


def _near_tie(psi, psi_d):
    x = abs(psi - psi_d) / math.pi
    k = round((x - 1) / 2)
    return abs(x - (2 * k + 1)) * math.pi < TIE


@settings(max_examples=400, deadline=None)
@given(angles, angles)
@example(3 * math.pi + 0.1, 0.0)
@example(-3 * math.pi - 0.1, 0.0)
@example(0.5, 0.5 + 5 * math.pi + 1e-3)
@example(math.pi, 0.0)  # an exact tie, both leave it unchanged (line 4 is a strict >)
@example(0.0, 2 * math.pi)
def test_matches_literal_algorithm1(psi, psi_d):
    ref = algorithm1(psi, psi_d)
    out = _impl(psi, psi_d)
    if _near_tie(psi, psi_d):
        # at |psi - psi_d| = pi (2k + 1) both representations are equally close
        assert abs(abs(out - psi_d) - math.pi) < 1e-8 and abs(abs(ref - psi_d) - math.pi) < 1e-8
    else:
        assert abs(out - ref) <= 1e-12 * (1 + abs(psi) + abs(psi_d)), (psi, psi_d, out, ref)


@settings(max_examples=300, deadline=None)
@given(angles, angles)
def test_properties_of_shortest_angle(psi, psi_d):
    out = _impl(psi, psi_d)
    # a multiple of 2 pi away from the input
    n = (out - psi) / (2 * math.pi)
    assert abs(n - round(n)) < 1e-9
    # the closest representation
    assert abs(out - psi_d) <= math.pi + 1e-9
    # unchanged when already within pi (line 13)
    if abs(psi - psi_d) <= math.pi:
        assert out == psi
    # angle_error is the wrapped difference
    assert abs(float(angle_error(psi, psi_d)) - (out - psi_d)) < 1e-12 * (1 + abs(psi) + abs(psi_d))


def test_vectorized_and_pose_wrap():
    psi = jnp.array([0.0, 4.0, -4.0, 7.0, 10.0])
    out = shortest_angle(psi, 0.0)
    np.testing.assert_allclose(out, [0.0, 4.0 - 2 * np.pi, -4.0 + 2 * np.pi, 7.0 - 2 * np.pi, 10.0 - 4 * np.pi])
    e = wrap_pose_error(jnp.array([[100.0, -50.0, 5.0], [1.0, 2.0, -0.5]]))
    np.testing.assert_allclose(e, [[100.0, -50.0, 5.0 - 2 * np.pi], [1.0, 2.0, -0.5]])


def test_derivative_passes_through_the_wrap():
    """The shift 2 pi n is piecewise constant: d/dpsi = 1, d/dpsi_d = 0 (away from the ties)."""
    g = jax.grad(lambda a, b: shortest_angle(a, b), argnums=(0, 1))
    for a, b in [(0.3, 0.1), (5.0, 0.0), (-9.0, 1.0)]:
        da, db = g(a, b)
        assert float(da) == 1.0 and float(db) == 0.0
    ge = jax.grad(lambda a, b: angle_error(a, b), argnums=(0, 1))
    da, db = ge(5.0, 0.0)
    assert float(da) == 1.0 and float(db) == -1.0


@settings(max_examples=50, deadline=None)
@given(st.floats(-50, 50, **finite))
def test_rotation_orthogonal_and_derivative(psi):
    R = np.asarray(rotation(psi))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert abs(np.linalg.det(R) - 1) < 1e-14
    np.testing.assert_allclose(R[:2, :2], [[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]], atol=1e-15)
    np.testing.assert_array_equal(R[2], [0, 0, 1])
    np.testing.assert_allclose(kinematics.rotation2(psi), R[:2, :2])
    # R_dot = R(psi) S psi_dot (Sec. 2.4.1), by autodiff in psi along psi_dot = r
    r = 0.37
    _, R_dot = jax.jvp(rotation, (jnp.float64(psi),), (jnp.float64(r),))
    np.testing.assert_allclose(R_dot, R @ np.asarray(S) * r, atol=1e-14)


def test_S_matrix():
    np.testing.assert_array_equal(S, [[0, -1, 0], [1, 0, 0], [0, 0, 0]])
    # S^T = -S, and R(a)^T R(a - c) = R(c)^T, used in (3.59)
    np.testing.assert_array_equal(S.T, -S)
    a, c = 1.1, -0.4
    np.testing.assert_allclose(rotation(a).T @ rotation(a - c), rotation(c).T, atol=1e-15)
