"""Paths p_d(theta) (3.2), (3.3) with autodiff derivatives, Assumption 7, and the
reference-filter schedules l_i(t), U_d(t) (Assumptions 2, 3)."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_jax import schedules
from formation_jax.paths import Circle, Ellipse, PathError, SineWave, StraightLine, UserPath, check_regular
from formation_jax.speed import SpeedAssignment

pytestmark = pytest.mark.unit  # no solve (tests/conftest.py)

finite = dict(allow_nan=False, allow_infinity=False, allow_subnormal=False)


# ----------------------------------------------------------------------------- oracles
def heading_oracle(x1, y1, x2, y2, x3, y3):
    """psi_d, psi_d^theta, psi_d^theta^2 of (3.3) and Table 3.1."""
    den = x1**2 + y1**2
    num = y2 * x1 - x2 * y1
    psi = math.atan2(y1, x1)
    psi1 = num / den
    psi2 = ((y3 * x1 - x3 * y1) * den - 2 * num * (x1 * x2 + y1 * y2)) / den**2
    return psi, psi1, psi2


def ellipse_derivs(R1, R2, k, th):
    s, c = math.sin(k * th), math.cos(k * th)
    x = (R1 * c, -R1 * k * s, -R1 * k**2 * c, R1 * k**3 * s)
    y = (-R2 * s, -R2 * k * c, R2 * k**2 * s, R2 * k**3 * c)
    return x, y


def sine_derivs(A, lam, th, off=(0.0, 0.0)):
    w = 2 * math.pi / lam
    s, c = math.sin(w * th), math.cos(w * th)
    x = (off[0] + A * s, A * w * c, -A * w**2 * s, -A * w**3 * c)
    y = (off[1] + th, 1.0, 0.0, 0.0)
    return x, y


def user_fn(th):
    return jnp.stack([3.0 * th + 0.01 * th**2, 50.0 * jnp.sin(th / 50.0)])


def user_derivs(th):
    x = (3 * th + 0.01 * th**2, 3 + 0.02 * th, 0.02, 0.0)
    y = (50 * math.sin(th / 50), math.cos(th / 50), -math.sin(th / 50) / 50, -math.cos(th / 50) / 2500)
    return x, y


@eqx.filter_jit
def _path_values(path, th):
    return path(th), path.d1(th), path.d2(th), path.speed_norm(th)


def arrays(path):
    """The path with its float parameters as arrays, so that one compiled _path_values serves all examples."""
    return jax.tree_util.tree_map(jnp.asarray, path)


def check_against(path, x, y, th, rtol=1e-11):
    psi, psi1, psi2 = heading_oracle(x[1], y[1], x[2], y[2], x[3], y[3])
    p, d1, d2, n = (np.asarray(v) for v in _path_values(arrays(path), jnp.float64(th)))
    scale = rtol * (1 + np.abs(np.array([x[0], y[0], psi]))).max()
    np.testing.assert_allclose(p, [x[0], y[0], psi], rtol=0, atol=scale)
    np.testing.assert_allclose(d1, [x[1], y[1], psi1], rtol=rtol, atol=1e-14)
    np.testing.assert_allclose(d2, [x[2], y[2], psi2], rtol=rtol, atol=1e-14)
    np.testing.assert_allclose(n, math.hypot(x[1], y[1]), rtol=1e-13)
    return psi2


# ----------------------------------------------------------------------------- paths
@settings(max_examples=40, deadline=None)
@given(st.floats(-20000, 20000, **finite))
def test_thesis_ellipse_derivatives(th):
    path = Ellipse(R1=800.0, R2=600.0, k=1 / 800)
    x, y = ellipse_derivs(800.0, 600.0, 1 / 800, th)
    check_against(path, x, y, th)


@settings(max_examples=30, deadline=None)
@given(
    st.floats(10, 2000, **finite), st.floats(10, 2000, **finite), st.floats(1e-3, 0.1, **finite),
    st.floats(-5000, 5000, **finite),
)
def test_ellipse_and_circle_derivatives(R1, R2, k, th):
    x, y = ellipse_derivs(R1, R2, k, th)
    check_against(Ellipse(R1=R1, R2=R2, k=k), x, y, th, rtol=1e-10)
    x, y = ellipse_derivs(R1, R1, k, th)
    circ = Circle(R1, k)
    check_against(circ, x, y, th, rtol=1e-10)
    # a circle traversed at constant rate: psi_d^theta = -k (clockwise in the north-east plane), |p^theta| = R k
    _, d1, _, n = _path_values(arrays(circ), jnp.float64(th))
    np.testing.assert_allclose(d1[2], -k, rtol=1e-12)
    np.testing.assert_allclose(n, R1 * k, rtol=1e-12)


def test_ellipse_center_offsets_position_only():
    a = Ellipse(R1=800.0, R2=600.0, k=1 / 800)
    b = Ellipse(R1=800.0, R2=600.0, k=1 / 800, center=(100.0, -50.0))
    np.testing.assert_allclose(b(3.0) - a(3.0), [100.0, -50.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(b.d2(3.0), a.d2(3.0), atol=1e-15)


@settings(max_examples=40, deadline=None)
@given(st.floats(-3000, 3000, **finite))
def test_sine_derivatives(th):
    path = SineWave(amplitude=100.0, wavelength=800.0, offset=(100.0, 100.0))  # Design 3's path
    x, y = sine_derivs(100.0, 800.0, th, (100.0, 100.0))
    check_against(path, x, y, th)


@settings(max_examples=30, deadline=None)
@given(st.floats(-1000, 1000, **finite), st.floats(-5, 5, **finite), st.floats(-5, 5, **finite))
def test_line_derivatives(th, dx, dy):
    if math.hypot(dx, dy) < 1e-2:
        dx, dy = 1.0, 0.0
    path = StraightLine(start=(10.0, -20.0), direction=(dx, dy))
    n = math.hypot(dx, dy)
    x = (10 + th * dx / n, dx / n, 0.0, 0.0)
    y = (-20 + th * dy / n, dy / n, 0.0, 0.0)
    check_against(path, x, y, th)
    np.testing.assert_allclose(path.speed_norm(th), 1.0, rtol=1e-14)  # unit speed in theta


@settings(max_examples=30, deadline=None)
@given(st.floats(-140, 1000, **finite))
def test_user_path_derivatives(th):
    path = UserPath(fn=user_fn)
    x, y = user_derivs(th)
    check_against(path, x, y, th)


def test_d3_against_finite_differences_of_the_closed_form():
    path = Ellipse(R1=800.0, R2=600.0, k=1 / 800)
    h = 1e-2
    for th in [0.0, 333.0, 1000.0, 2500.0, 4200.0]:
        x_p, y_p = ellipse_derivs(800.0, 600.0, 1 / 800, th + h)
        x_m, y_m = ellipse_derivs(800.0, 600.0, 1 / 800, th - h)
        psi2_p = heading_oracle(x_p[1], y_p[1], x_p[2], y_p[2], x_p[3], y_p[3])[2]
        psi2_m = heading_oracle(x_m[1], y_m[1], x_m[2], y_m[2], x_m[3], y_m[3])[2]
        d3 = np.asarray(path.d3(th))
        x, y = ellipse_derivs(800.0, 600.0, 1 / 800, th)
        np.testing.assert_allclose(d3[:2], [x[3], y[3]], rtol=1e-12)
        np.testing.assert_allclose(d3[2], (psi2_p - psi2_m) / (2 * h), rtol=1e-6, atol=1e-16)


def test_heading_derivative_continuous_through_atan2_branch_cut():
    """On the thesis ellipse psi_d = atan2(y^theta, x^theta) jumps from -pi to pi at k theta = pi/2
    (tangent pointing south); psi_d^theta and psi_d^theta^2 must not see the jump."""
    path = Ellipse(R1=800.0, R2=600.0, k=1 / 800)
    th_cut = 400 * math.pi
    eps = 1e-6
    before, after = float(path(th_cut - eps)[2]), float(path(th_cut + eps)[2])
    assert before == pytest.approx(-math.pi, abs=1e-6) and after == pytest.approx(math.pi, abs=1e-6)
    d1b, d1a = np.asarray(path.d1(th_cut - eps)), np.asarray(path.d1(th_cut + eps))
    d2b, d2a = np.asarray(path.d2(th_cut - eps)), np.asarray(path.d2(th_cut + eps))
    np.testing.assert_allclose(d1b, d1a, rtol=1e-7, atol=1e-8)  # y^theta itself changes sign (~1e-9)
    np.testing.assert_allclose(d2b, d2a, rtol=1e-6, atol=1e-11)
    # psi_d^theta ~ -1e-3 and psi_d^theta^2 ~ 0 here (psi_d^theta^2 ~ 1e-6 elsewhere on this ellipse)
    assert abs(d1b[2] - d1a[2]) < 1e-9 * abs(d1a[2]) and abs(d2b[2] - d2a[2]) < 1e-14
    # and they equal the closed form at the cut itself
    x, y = ellipse_derivs(800.0, 600.0, 1 / 800, th_cut)
    _, psi1, psi2 = heading_oracle(x[1], y[1], x[2], y[2], x[3], y[3])
    np.testing.assert_allclose(path.d1(th_cut)[2], psi1, rtol=1e-12)
    np.testing.assert_allclose(path.d2(th_cut)[2], psi2, rtol=1e-10, atol=1e-14)
    # psi_d^theta = 600 * 800 k / 800^2 at the cut (curvature of the ellipse at its end of the minor axis)
    np.testing.assert_allclose(psi1, -800 * 600 / 800 / 800**2, rtol=1e-12)


def test_check_regular_accepts_the_thesis_paths():
    for path in [
        Ellipse(R1=800.0, R2=600.0, k=1 / 800),
        Circle(800.0, 1 / 800),
        SineWave(amplitude=100.0, wavelength=800.0, offset=(100.0, 100.0)),
        StraightLine(start=(0.0, 0.0), direction=(1.0, 1.0)),
        UserPath(fn=user_fn, theta_range=(-100.0, 100.0)),
    ]:
        check_regular(path)


def test_check_regular_rejects_vanishing_derivative():
    cusp = UserPath(fn=lambda th: jnp.stack([th**3, th**3]))  # tangent (3 th^2, 3 th^2) = 0 at th = 0
    with pytest.raises(PathError, match=r"formation\.path: the path tangent \|p_d\^theta\| vanishes or is not finite "
                                        r"at theta = 0; a path must have a nonzero"):
        check_regular(cusp, name="formation.path")
    flat = Ellipse(R1=800.0, R2=0.0, k=1 / 800)  # degenerate ellipse: a segment, tangent 0 at its ends
    with pytest.raises(PathError, match="vanishes or is not finite at theta = 0;"):
        check_regular(flat)
    point = Ellipse(R1=0.0, R2=0.0, k=1 / 800)
    with pytest.raises(PathError, match="Assumption 7"):
        check_regular(point)
    nan_path = UserPath(fn=lambda th: jnp.stack([th, jnp.sqrt(th)]), theta_range=(-1.0, 1.0))
    with pytest.raises(PathError, match="vanishes or is not finite at theta = -1"):
        check_regular(nan_path)


def test_speed_assignment():
    """v_s = U_d / |p_d^theta|, mu = 1 / |p_d^theta| (Sec. 3.2.6): p_d moves at U_d m/s along the path."""
    path = Ellipse(R1=800.0, R2=600.0, k=1 / 800)
    sp = SpeedAssignment(path=path, U_d=schedules.constant(3.0))
    for th in [0.0, 1000.0, 4200.0]:
        x, y = ellipse_derivs(800.0, 600.0, 1 / 800, th)
        n = math.hypot(x[1], y[1])
        np.testing.assert_allclose(sp.v_s(th, 12.0), 3.0 / n, rtol=1e-13)
        np.testing.assert_allclose(sp.mu(th), 1.0 / n, rtol=1e-13)
        np.testing.assert_allclose(sp.v_s(th, 0.0) * np.linalg.norm(np.asarray(path.d1(th))[:2]), 3.0, rtol=1e-13)


# ----------------------------------------------------------------------------- schedules
def h_closed(x, order, n):
    """n-th derivative (n = 0..3) of the critically damped step response h_order(x), x >= 0."""
    e = math.exp(-x)
    if order == 2:
        return [1 - e * (1 + x), x * e, (1 - x) * e, (x - 2) * e][n]
    return [1 - e * (1 + x + x**2 / 2), e * x**2 / 2, e * (x - x**2 / 2), e * (1 - 2 * x + x**2 / 2)][n]


@pytest.mark.parametrize("order", [2, 3])
def test_schedule_value_before_and_after(order):
    sch = schedules.steps([1.0, -2.0], [(500.0, [4.0, 0.0], 0.05), (600.0, [2.0, 1.0], 0.1)], order=order)
    np.testing.assert_array_equal(sch(0.0), [1.0, -2.0])
    np.testing.assert_array_equal(sch(500.0), [1.0, -2.0])  # the response starts at the step
    np.testing.assert_array_equal(sch(499.999), [1.0, -2.0])
    np.testing.assert_allclose(sch(3000.0), [2.0, 1.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(sch(1e6), [2.0, 1.0], rtol=0, atol=1e-15)  # no overflow far after
    for n in (1, 2):
        np.testing.assert_array_equal(sch.derivative(100.0, n), [0.0, 0.0])
        np.testing.assert_allclose(sch.derivative(1e5, n), [0.0, 0.0], atol=1e-15)
    np.testing.assert_array_equal(sch.jump_times, [500.0, 600.0])
    # the order of the changes as given does not matter
    sch2 = schedules.steps([1.0, -2.0], [(600.0, [2.0, 1.0], 0.1), (500.0, [4.0, 0.0], 0.05)], order=order)
    np.testing.assert_allclose(sch2(650.0), sch(650.0), rtol=1e-15)


@pytest.mark.parametrize("order", [2, 3])
def test_schedule_closed_form_and_superposition(order):
    w1, w2, t1, t2 = 0.05, 0.2, 500.0, 600.0
    sch = schedules.steps(3.0, [(t1, 8.0, w1), (t2, 5.0, w2)], order=order)
    for t in [510.0, 550.0, 601.0, 640.0, 900.0]:
        x1, x2 = w1 * (t - t1), max(w2 * (t - t2), 0.0)
        for n in range(3):
            expected = 5.0 * w1**n * h_closed(x1, order, n) + (-3.0) * w2**n * (h_closed(x2, order, n) if t > t2 else 0)
            if n == 0:
                expected += 3.0
            np.testing.assert_allclose(sch.derivative(t, n) if n else sch(t), expected, rtol=1e-12, atol=1e-15)


def _compiled_schedule(order):
    """A formation schedule of one step and its value and first two derivatives in t, each
    one compiled program (evaluated op by op for every example, this test took 2 s)."""
    sch = schedules.steps(np.array([[0.0, 80.0, 0.0], [0.0, -80.0, 0.3]]),
                          [(100.0, np.array([[0.0, 40.0, 0.2], [5.0, -40.0, 0.0]]), 0.04)], order=order)
    return jax.jit(lambda t: sch(t)), jax.jit(lambda t: sch.derivative(t, 1)), jax.jit(lambda t: sch.derivative(t, 2))


_SCHEDULES = {order: _compiled_schedule(order) for order in (2, 3)}


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 400.0, **finite), st.sampled_from([2, 3]))
def test_schedule_derivative_against_finite_differences(dt, order):
    value, rate, acceleration = _SCHEDULES[order]
    t = 100.0 + dt + 0.5  # stay 0.5 s away from the step (h below)
    h = 1e-3
    fd1 = (np.asarray(value(t + h)) - np.asarray(value(t - h))) / (2 * h)
    np.testing.assert_allclose(rate(t), fd1, rtol=1e-6, atol=1e-10)
    fd2 = (np.asarray(rate(t + h)) - np.asarray(rate(t - h))) / (2 * h)
    np.testing.assert_allclose(acceleration(t), fd2, rtol=1e-5, atol=1e-10)


@pytest.mark.parametrize("order", [2, 3])
def test_schedule_smoothness_at_the_step(order):
    """Order 3 (formation, Assumption 2): value, 1st and 2nd derivative continuous, 3rd jumps.
    Order 2 (U_d, Assumption 3): value and 1st derivative continuous, 2nd jumps."""
    w, tk, delta = 0.1, 500.0, 5.0
    sch = schedules.steps(3.0, [(tk, 3.0 + delta, w)], order=order)
    eps = 1e-9
    for n in range(order):
        left = float(sch.derivative(tk - eps, n) if n else sch(tk - eps))
        right = float(sch.derivative(tk + eps, n) if n else sch(tk + eps))
        at = float(sch.derivative(tk, n) if n else sch(tk))
        assert abs(right - left) < 1e-6 * delta * w**n, (n, left, right)
        assert abs(at - left) < 1e-6 * delta * w**n
    # the first discontinuous derivative jumps by delta w^order: the filter order is what it says
    jump = float(sch.derivative(tk + eps, order)) - float(sch.derivative(tk - eps, order))
    np.testing.assert_allclose(jump, delta * w**order, rtol=1e-6)


def test_constant_schedule_and_bad_order():
    c = schedules.constant(np.array([[0.0, 80.0, 0.0], [0.0, 0.0, 0.0]]))
    assert c.times.shape == (0,)
    np.testing.assert_array_equal(c(123.0), [[0.0, 80.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(c.derivative(123.0, 2), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="order must be"):
        schedules.filter_step_response(jnp.float64(1.0), 5)


def test_schedule_under_jit_vmap_grad():
    sch = schedules.steps(3.0, [(500.0, 8.0, 0.05)], order=2)
    ts = jnp.linspace(0.0, 1000.0, 11)
    vals = jax.jit(jax.vmap(sch))(ts)
    np.testing.assert_allclose(vals[5:], [sch(t) for t in ts[5:]], rtol=1e-15)
    # differentiable in the schedule's data (the step height), e.g. for sensitivity studies
    g = jax.grad(lambda s: s(600.0))(sch)
    np.testing.assert_allclose(g.deltas[0], h_closed(0.05 * 100.0, 2, 0), rtol=1e-12)
