"""The fault machinery (faults.py, closed_loop.py, metrics.py, cases/fault_config.py).

Hand-checked effects of every fault kind on tau, windows and jump times, inert faults,
the composition order of the chain, LinkLoss per design, Design 1's Earth-frame damping,
the physics of a blackout and of the surge limit along solves, a batch that mixes failing
and healthy scenarios, a gradient through a smooth limit against finite differences, bad
[[faults]] configs on the CLI, and the safety metrics against hand-computed values.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import equinox as eqx
import helpers_design1 as h1
import helpers_design2 as h2
import helpers_design3 as h3
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax import faults as F
from formation_jax import metrics, simulate, vessel
from formation_jax.closed_loop import Observation
from formation_jax.kinematics import rotation

R = 3
ETA = jnp.array([[0.0, 0.0, 0.3], [10.0, 5.0, -1.2], [-20.0, 7.0, 2.5]])
TAU = jnp.array([[1e4, -2e4, 3e6], [4e4, 5e4, -6e6], [-7e4, 8e4, 9e6]])


def plant(b=(0.0, 0.0, 0.0)):
    return F.Plant(vessels=vessel.stack([vessel.waterfall()] * R), disturbance=jnp.asarray(b, float))


def nu_of(u):
    return jnp.column_stack([jnp.asarray(u, float), jnp.array([0.2, -0.1, 0.0]), jnp.array([0.001, -0.002, 0.0])])


NU = nu_of([1.0, 2.0, -0.5])


# ------------------------------------------------------------------ each kind on tau
def test_effectiveness_scales_each_dof_of_the_masked_vessel_inside_its_window():
    f = F.Effectiveness(mask=[0, 1, 0], delta=[0.5, 1.0, 0.25], start=10.0, end=20.0)
    expected = np.array(TAU)
    expected[1] = [0.5 * 4e4, 5e4, 0.25 * -6e6]
    np.testing.assert_array_equal(f.actuate(15.0, TAU, ETA, NU, plant()), expected)
    np.testing.assert_array_equal(f.actuate(10.0, TAU, ETA, NU, plant()), expected)  # start is inside
    np.testing.assert_array_equal(f.actuate(9.999, TAU, ETA, NU, plant()), TAU)
    np.testing.assert_array_equal(f.actuate(20.0, TAU, ETA, NU, plant()), TAU)  # end is outside


def test_blackout_zeroes_tau_of_its_vessels_only():
    f = F.blackout([1, 0, 1], start=5.0)
    out = np.asarray(f.actuate(6.0, TAU, ETA, NU, plant()))
    np.testing.assert_array_equal(out[[0, 2]], 0.0)
    np.testing.assert_array_equal(out[1], TAU[1])
    assert isinstance(f, F.Effectiveness) and np.all(np.asarray(f.delta) == 0.0)


def test_force_limit_clips_each_dof_of_the_masked_vessels():
    f = F.ForceLimit(mask=[1, 1, 0], tau_max=[3e4, 6e4, 5e6])
    out = np.asarray(f.actuate(0.0, TAU, ETA, NU, plant()))
    np.testing.assert_array_equal(out[0], [1e4, -2e4, 3e6])  # within the limits
    np.testing.assert_array_equal(out[1], [3e4, 5e4, -5e6])
    np.testing.assert_array_equal(out[2], TAU[2])  # not masked


def test_smooth_force_limit_is_within_log2_over_k_of_the_clip():
    k = 20.0
    tau_max = jnp.array([3e4, 6e4, 5e6])
    hard = F.ForceLimit(mask=[1, 1, 1], tau_max=tau_max)
    soft = F.ForceLimit(mask=[1, 1, 1], tau_max=tau_max, smooth=True, sharpness=k)
    taus = jnp.linspace(-3.0, 3.0, 601)[:, None, None] * tau_max[None, None, :] * jnp.ones((1, R, 1))
    h = jax.vmap(lambda t: hard.actuate(100.0, t, ETA, NU, plant()))(taus)
    s = jax.vmap(lambda t: soft.actuate(100.0, t, ETA, NU, plant()))(taus)  # inside the window
    err = np.abs(np.asarray(s - h)) / np.asarray(tau_max)
    assert err.max() <= math.log(2.0) / k + 1e-12
    assert err.max() > 0.5 * math.log(2.0) / k  # it is not the clip itself
    assert np.all(np.abs(np.asarray(s)) <= np.asarray(tau_max) * (1 + 1e-12))  # never beyond the limit


@pytest.mark.parametrize("b", [(0.0, 0.0, 0.0), (2e4, -1e4, 0.0)])
def test_surge_limit_delivers_g_of_u_times_the_commanded_acceleration(b):
    """u_max = 2, band = 0.1: g(u) = 1 at u = 1.5, 0.5 at u = 1.95, 0 at u = 2.05 (above u_max)."""
    p = plant(b)
    nu = nu_of([1.5, 1.95, 2.05])
    tau = jnp.array([[2e5, 1e4, 1e5], [2e5, -1e4, -1e5], [2e5, 0.0, 1e5]])  # accelerating in surge
    f = F.SurgeLimit(mask=[1, 1, 1], u_max=2.0, band=0.1, start=1.0, end=9.0)
    a_cmd = np.asarray(p.acceleration(ETA, nu, tau))
    a = np.asarray(p.acceleration(ETA, nu, f.actuate(5.0, tau, ETA, nu, p)))
    assert np.all(a_cmd[:, 0] > 0)
    np.testing.assert_allclose(a[:, 0], np.array([1.0, 0.5, 0.0]) * a_cmd[:, 0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a[:, 1:], a_cmd[:, 1:], rtol=1e-12, atol=1e-15)  # Appendix B: surge decoupled
    # decelerating thrust is never cut, not even above u_max
    brake = tau.at[:, 0].set(-2e5)
    assert np.all(np.asarray(p.acceleration(ETA, nu, brake))[:, 0] < 0)
    np.testing.assert_array_equal(f.actuate(5.0, brake, ETA, nu, p), brake)
    # outside the window nothing is cut
    np.testing.assert_array_equal(f.actuate(9.0, tau, ETA, nu, p), tau)


def test_smooth_surge_gate_is_within_log2_over_k_of_the_hard_one():
    k = 50.0
    hard = F.SurgeLimit(mask=[1, 1, 1], u_max=2.0, band=0.1)
    soft = F.SurgeLimit(mask=[1, 1, 1], u_max=2.0, band=0.1, smooth=True, sharpness=k)
    u = jnp.linspace(1.5, 2.5, 2001)
    g, gk = np.asarray(hard.gate(u)), np.asarray(soft.gate(u))
    assert np.abs(gk - g).max() <= math.log(2.0) / k + 1e-12
    assert np.all(np.diff(gk) <= 1e-15) and gk[-1] < 1e-20  # falls monotonically (to roundoff) to ~0 above u_max
    # the smooth variant cuts no decelerating thrust either (no spurious force at a <= 0)
    nu = nu_of([1.95, 2.0, 2.05])
    brake = TAU.at[:, 0].set(-2e5)
    np.testing.assert_array_equal(soft.actuate(100.0, brake, ETA, nu, plant()), brake)


def test_limits_bind_where_the_hard_limit_acts_for_both_variants():
    """at_limit (time-at-limit metric): a force limit binds where |tau_ij| > tau_max_j, a surge limit
    where u > u_max - band while accelerating; the smooth variants, which change tau slightly
    everywhere, bind at the same places."""
    tau = jnp.array([[0.5e4, 0.0, 0.0], [-1.2e4, 0.0, 0.0], [2e5, 0.0, 0.0]])
    nu = nu_of([1.5, 1.95, 1.95])
    for smooth in (False, True):
        force = F.ForceLimit([1, 1, 1], [1e4, 1e9, 1e9], smooth=smooth)
        surge = F.SurgeLimit([1, 1, 1], 2.0, band=0.1, smooth=smooth)
        chain = F.Faults((force,))
        np.testing.assert_array_equal(chain.actuate_and_limits(100.0, tau, ETA, nu, plant())[1], [0.0, 1.0, 1.0])
        # vessel 1 is below the band, vessel 2 in it but decelerating (reverse thrust), vessel 3 in it and accelerating
        a = np.asarray(plant().acceleration(ETA, nu, tau))[:, 0]
        assert a[1] < 0 < a[2]
        np.testing.assert_array_equal(F.Faults((surge,)).actuate_and_limits(100.0, tau, ETA, nu, plant())[1], [0.0, 0.0, 1.0])
    late = F.Faults((F.ForceLimit([1, 1, 1], [1e4, 1e9, 1e9], start=200.0),))
    np.testing.assert_array_equal(late.actuate_and_limits(100.0, tau, ETA, nu, plant())[1], 0.0)


# ------------------------------------------------------------------ windows and jump times
def test_hard_window_edges_and_never():
    f = F.LinkLoss(mask=[1.0], start=3.0, end=7.0)
    w = [float(f.window(t)) for t in (2.999999, 3.0, 6.999999, 7.0)]
    assert w == [0.0, 1.0, 1.0, 0.0]
    never = F.LinkLoss(mask=[1.0], start=math.inf)
    assert float(never.window(1e300)) == 0.0
    forever = F.LinkLoss(mask=[1.0], start=0.0)  # end defaults to inf
    assert float(forever.window(1e300)) == 1.0


def test_smooth_window_edges_and_finite_derivatives_at_infinite_edges():
    k = 4.0
    f = F.EstimatorFreeze(mask=[1, 0, 0], start=10.0, smooth=True, sharpness=k)  # end = inf
    assert float(f.window(10.0)) == pytest.approx(0.5, abs=1e-15)
    assert float(f.window(11.0)) == pytest.approx(1.0 / (1.0 + math.exp(-k)), rel=1e-14)
    assert float(eqx.tree_at(lambda x: x.start, f, jnp.inf).window(1e9)) == 0.0

    def w(p, start=10.0, end=jnp.inf):
        g = eqx.tree_at(lambda x: (x.start, x.end, x.sharpness), f, (jnp.asarray(start) + p[0], jnp.asarray(end) + p[1], p[2]))
        return g.window(11.0)

    p = jnp.array([0.0, 0.0, k])
    s = 1.0 / (1.0 + math.exp(-k))
    expected = np.array([-k * s * (1 - s), 0.0, 1.0 * s * (1 - s)])  # d/dstart, d/dend, d/dk
    np.testing.assert_allclose(jax.jacfwd(w)(p), expected, rtol=1e-12)
    np.testing.assert_allclose(jax.grad(w)(p), expected, rtol=1e-12)
    # a fault that never starts: derivatives exactly 0, not NaN (k * inf)
    np.testing.assert_array_equal(jax.jacfwd(lambda p: w(p, start=jnp.inf))(p), 0.0)


def test_jump_times_are_the_finite_edges():
    d = h1.design1()
    chain = F.Faults((F.blackout([1, 0, 0], start=550.0, end=600.0), F.SurgeLimit([0, 1, 0], 2.0, start=20.0),
                      F.LinkLoss([0, 1], start=math.inf)))
    jt = np.asarray(eqx.tree_at(lambda x: x.faults, d, chain).jump_times)
    assert {550.0, 600.0, 20.0} <= set(jt.tolist())
    assert np.all(np.isfinite(jt))
    assert np.sum(jt > -1e29) == len(np.asarray(d.schedule_times)) + 3  # inf edges map before any solve


_vf = eqx.filter_jit(lambda d, t, y: d.vector_field(t, y))


def test_inert_faults_give_exactly_the_healthy_vector_field():
    d = h1.design1()
    inert = F.Faults((
        F.blackout([0, 0, 0], start=0.0),  # empty mask
        F.Effectiveness([1, 1, 1], [0.3, 0.3, 0.3], start=math.inf),  # never starts
        F.SurgeLimit([1, 1, 1], 0.1, start=math.inf),
        F.ForceLimit([1, 1, 1], [1.0, 1.0, 1.0], start=math.inf, smooth=True),
        F.LinkLoss([1, 1], start=math.inf),
    ))
    df = eqx.tree_at(lambda x: x.faults, d, inert)
    rng = np.random.default_rng(1)
    for _ in range(3):
        y = h1.random_state(rng, 3)
        a, b = _vf(d, 100.0, y), _vf(df, 100.0, y)
        for key in a:
            np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key]), err_msg=key)


def test_composition_order_of_the_chain():
    """Half effectiveness then a 3e4 N surge limit: 4e4 -> 2e4 (the limit does not bind);
    the limit first: 4e4 -> 3e4 -> 1.5e4 (it binds)."""
    half = F.Effectiveness([0, 1, 0], [0.5, 0.5, 0.5])
    clip = F.ForceLimit([0, 1, 0], [3e4, 1e9, 1e9])
    a, lim_a = F.Faults((half, clip)).actuate_and_limits(0.0, TAU, ETA, NU, plant())
    b, lim_b = F.Faults((clip, half)).actuate_and_limits(0.0, TAU, ETA, NU, plant())
    assert float(a[1, 0]) == 2e4 and float(b[1, 0]) == 1.5e4
    np.testing.assert_array_equal(lim_a, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(lim_b, [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(F.NoFaults().actuate(0.0, TAU, ETA, NU, plant()), TAU)


def test_sensed_composes_link_and_estimator_faults():
    chain = F.Faults((F.LinkLoss([0, 1], start=2.0), F.EstimatorFreeze([0, 0, 1], start=1.0, end=3.0),
                      F.EstimatorFreeze([1, 0, 0], start=2.5)))
    s = chain.sensed(2.7, 2, 3)
    np.testing.assert_array_equal(s.links, [1.0, 0.0])
    np.testing.assert_array_equal(s.estimator, [0.0, 1.0, 0.0])
    s = chain.sensed(1.5, 2, 3)
    np.testing.assert_array_equal(s.links, [1.0, 1.0])
    np.testing.assert_array_equal(s.estimator, [1.0, 1.0, 0.0])


# ------------------------------------------------------------------ what the controller sees
_control = eqx.filter_jit(lambda d, t, y, s: d.control(t, y, s))


def test_estimator_freeze_zeroes_b_hat_dot_of_its_vessels_only():
    d = h2.design2()
    y = h2.random_state(np.random.default_rng(3))
    healthy = F.Sensed(links=jnp.ones(2), estimator=jnp.ones(3))
    frozen = F.Faults((F.EstimatorFreeze([0, 1, 0], start=5.0),)).sensed(6.0, d.n_links, 3)
    a = np.asarray(_control(d, 6.0, y, healthy).derivative["b_hat"])
    b = np.asarray(_control(d, 6.0, y, frozen).derivative["b_hat"])
    assert np.all(np.abs(a[1]) > 0)
    np.testing.assert_array_equal(b[1], 0.0)
    np.testing.assert_array_equal(b[[0, 2]], a[[0, 2]])


def test_link_loss_design1_removes_gamma_k_from_both_ends():
    """Link 2 = (1, 3) down: alpha_i = -R_i^T b_i1 gamma_1(z_1) by hand (vessel 3 receives nothing),
    and the closed loop is the one of the graph without that link (B and L1 without its column/block)."""
    d = h1.design1()
    lost = eqx.tree_at(lambda x: x.faults, d, F.Faults((F.LinkLoss([0, 1], start=0.0),)))
    y = h1.random_state(np.random.default_rng(4), 3)
    links = lost.faults.sensed(1.0, 2, 3).links
    eta = y["eta"]
    z = d.sync_errors(d.frp(eta, 1.0))
    a, b = h1.POTENTIAL
    gamma1 = np.array([a * z[0, 0], a * z[0, 1], b * z[0, 2]])
    B = np.asarray(d.B)
    expected = np.stack([-np.asarray(rotation(eta[i, 2])).T @ (B[i, 0] * gamma1) for i in range(3)])
    alpha = np.asarray(d.synchronization_input(eta, z, links))
    np.testing.assert_allclose(alpha, expected, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(alpha[2], 0.0)
    assert np.abs(alpha[0] - np.asarray(d.synchronization_input(eta, z))[0]).max() > 1.0  # vessel 1 lost a term

    # rebuilt (not tree_at): the edge list and L1's structure are static fields derived from B and L1
    tree = dataclasses.replace(d, B=d.B[:, :1], L1=d.L1[:3, :3], links=None, L1_block_diagonal=None)
    va, vb = _vf(lost, 1.0, y), _vf(tree, 1.0, y)
    for key in va:
        np.testing.assert_allclose(np.asarray(va[key]), np.asarray(vb[key]), rtol=1e-11, atol=1e-12, err_msg=key)


def _design3_state(d, rng):
    y = d.initial_state(h3.ETA0_D31 + rng.normal(0, 5, (3, 3)) * [1, 1, 0.05], rng.normal(0, 1, (3, 3)) * [1, 0.3, 0.01],
                        h3.THETA0_D31, h3.ZETA0_D31, omega_zeta0=rng.normal(0, 1e-3, 3))
    return y


@pytest.mark.slow
def test_link_loss_design3_removes_the_vessel_from_the_frame_update():
    """Vessel 3's link to the frame down: the frame update (|z_1|_L^2, V_3^zeta, zeta_dot,
    omega_zeta_dot, theta_dot) is the one of the formation of vessels 1 and 2 alone."""
    full = h3.design3()
    pair = h3.design3(formation=h3.FORMATION_D31[:2])
    lost = eqx.tree_at(lambda x: x.faults, full, F.Faults((F.LinkLoss([0, 0, 1], start=0.0),)))
    y = _design3_state(full, np.random.default_rng(6))
    y2 = {k: (v[:2] if k in ("eta", "nu") else v) for k, v in y.items()}
    t = 3.0
    links = lost.faults.sensed(t, 3, 3).links
    grad = eqx.filter_jit(lambda d, y, links: d.V3_gradient(y["zeta"], y["eta"], y["nu"], y["theta"], t, None, links))
    g_lost = np.asarray(grad(full, y, links))
    g_pair = np.asarray(grad(pair, y2, jnp.ones(2)))
    g_full = np.asarray(grad(full, y, jnp.ones(3)))
    np.testing.assert_allclose(g_lost, g_pair, rtol=1e-10, atol=1e-12 * np.abs(g_pair).max())
    assert np.abs(g_full - g_pair).max() > 1e-3 * np.abs(g_pair).max()  # vessel 3's terms were there
    va, vb = _vf(lost, t, y), _vf(pair, t, y2)
    for key in ("zeta", "omega_zeta", "theta"):
        np.testing.assert_allclose(np.asarray(va[key]), np.asarray(vb[key]), rtol=1e-10, atol=1e-14, err_msg=key)
    np.testing.assert_allclose(np.asarray(va["nu"][:2]), np.asarray(vb["nu"]), rtol=1e-10, atol=1e-14)


# ------------------------------------------------------------------ Design 1 in the Earth frame (Appendix D)
def test_earth_frame_equals_body_frame_for_diagonal_a_a_b():
    body = h1.design1()  # K_d = 1e4 diag(6.5, 6.5, 1300)
    earth = dataclasses.replace(body, damping_frame="earth")
    rng = np.random.default_rng(8)
    for _ in range(3):
        y = h1.random_state(rng, 3)
        a, b = _vf(body, 50.0, y), _vf(earth, 50.0, y)
        for key in a:
            np.testing.assert_allclose(np.asarray(a[key]), np.asarray(b[key]), rtol=1e-12, atol=1e-14, err_msg=key)


def test_earth_frame_for_a_general_K_d_is_R_transpose_K_d_R_on_zeta():
    """With J_i = M_i df_2i/dnu_i, (3.60) gives (M_i - J_i) nu_dot_i = tau0_i - (C + D) nu_i, and the two
    forms differ in tau0_i by -(R_i^T K_di R_i - K_di) zeta_i: so (M - J)(nu_dot_earth - nu_dot_body) equals it."""
    rng = np.random.default_rng(9)
    K = np.stack([h1.random_spd(rng, [6.5e4, 6.5e4, 1.3e7]) for _ in range(3)])
    body = h1.design1(K_d=K)
    earth = dataclasses.replace(body, damping_frame="earth")
    y = h1.random_state(rng, 3)
    t = 50.0
    ev = eqx.filter_jit(lambda d, t, y: d.evaluate(t, y))(body, t, y)
    dn = np.asarray(_vf(earth, t, y)["nu"] - _vf(body, t, y)["nu"])
    eta, nu = y["eta"], y["nu"]
    for i in range(3):
        Ri = np.asarray(rotation(eta[i, 2]))
        M = np.asarray(body.vessels.M[i])
        J = M @ np.asarray(jax.jacfwd(lambda n: body.f2(eta[i], n, ev["v_d"], jnp.asarray(t), i))(nu[i]))
        d_tau0 = -(Ri.T @ K[i] @ Ri - K[i]) @ np.asarray(ev["zeta"][i])
        np.testing.assert_allclose((M - J) @ dn[i], d_tau0, rtol=1e-8, atol=1e-8 * np.abs(d_tau0).max())
        assert np.abs(d_tau0).max() > 1.0  # the forms really differ here
    np.testing.assert_allclose(earth.damping_gains(eta)[1], np.asarray(rotation(eta[1, 2])).T @ K[1] @ np.asarray(rotation(eta[1, 2])), rtol=1e-12)


# ------------------------------------------------------------------ along solves: one batch, and one by one
TS = jnp.linspace(0.0, 60.0, 241)
SETTINGS = simulate.SolverSettings(rtol=1e-9, atol=1e-9)
T_BLACKOUT, U_MAX, BAND = 10.0, 1.0, 0.02  # D1-1's vessels 1 and 3 reach ~1.2 m/s at 10 s when healthy


def two_faults(blackout_mask, blackout_start, surge_mask, surge_start):
    """One fixed chain structure for every scenario of the batch: a blackout and a surge limit."""
    return F.Faults((F.blackout(blackout_mask, start=blackout_start),
                     F.SurgeLimit(surge_mask, U_MAX, band=BAND, start=surge_start)))


SCENARIOS = {
    "healthy": two_faults([0, 0, 0], math.inf, [0, 0, 0], math.inf),
    "blackout": two_faults([1, 0, 0], T_BLACKOUT, [0, 0, 0], math.inf),
    "surge": two_faults([0, 0, 0], math.inf, [1, 1, 1], 0.0),
}
_solve = eqx.filter_jit(simulate.solve)
_solve_batch = eqx.filter_jit(eqx.filter_vmap(simulate.solve, in_axes=(0, None, None, None)))


def stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


@pytest.fixture(scope="module")
def solves():
    base = h1.design1()
    y0 = h1.d11_state(base)
    designs = {k: eqx.tree_at(lambda d: d.faults, base, ch) for k, ch in SCENARIOS.items()}
    single = {k: _solve(d, y0, TS, SETTINGS) for k, d in designs.items()}
    batch = _solve_batch(stack(list(designs.values())), y0, TS, SETTINGS)
    return designs, single, batch


@pytest.mark.slow
def test_batch_mixing_failing_and_healthy_scenarios_equals_one_by_one(solves):
    designs, single, batch = solves
    assert np.asarray(batch.success).tolist() == [True, True, True]
    for i, k in enumerate(designs):
        for key in ("eta", "nu", "theta"):
            a, b = np.asarray(batch.ys[key][i]), np.asarray(single[k].ys[key])
            assert np.abs(a - b).max() <= 1e-6 * (np.abs(b).max() + 1e-12), (k, key)
    # the faults really change the runs (a mixed-up batch would be O(1) off)
    d_blackout = np.abs(np.asarray(single["blackout"].ys["eta"] - single["healthy"].ys["eta"]))[:, 0, :2].max()
    d_surge = np.abs(np.asarray(single["surge"].ys["eta"] - single["healthy"].ys["eta"]))[:, :, :2].max()
    assert d_blackout > 5.0 and d_surge > 1.0


_summary_batch = eqx.filter_jit(eqx.filter_vmap(simulate.solve_summary, in_axes=(0, None, None, None)))


@pytest.mark.slow
def test_batched_safety_summaries_equal_those_of_the_single_solves(solves):
    """One compiled solve_summary over the mixed batch: each scenario's SafetySummary equals
    metrics.summarize of its own single solve's observations."""
    designs, single, _ = solves
    out = _summary_batch(stack(list(designs.values())), h1.d11_state(designs["healthy"]), TS, SETTINGS)
    assert np.asarray(out.success).tolist() == [True, True, True]
    per = {}
    for i, (k, d) in enumerate(designs.items()):
        ref = metrics.summarize(TS, simulate.observations(d, single[k]), d.faults).as_dict()
        got = jax.tree_util.tree_map(lambda x: x[i], out.summary).as_dict()
        for key in ref:
            assert got[key] == pytest.approx(ref[key], rel=1e-6, abs=1e-9, nan_ok=True), (k, key)
        per[k] = got
    assert per["healthy"]["time_at_limit"] == 0.0 and per["blackout"]["time_at_limit"] == 0.0
    assert per["surge"]["time_at_limit"] > 5.0  # the limit binds for a while
    energy = np.asarray(out.outcomes.control_energy)
    assert energy[1] != pytest.approx(energy[0], rel=1e-3)  # the blackout changes the control energy
    # no fault, no after-fault metrics (NaN: "no fault"); the blackout's window starts at its start
    for key in ("fault_start", "min_distance_after_fault", "peak_formation_error_after_fault", "recoordination_time"):
        assert math.isnan(per["healthy"][key]), key
    assert per["blackout"]["fault_start"] == T_BLACKOUT and per["surge"]["fault_start"] == 0.0
    assert per["blackout"]["min_distance_after_fault"] >= per["blackout"]["min_distance"]


def kinetic_energy(M, nu):
    return 0.5 * np.einsum("ti,ij,tj->t", nu, M, nu)


@pytest.mark.slow
def test_blackout_kinetic_energy_never_rises(solves):
    """From the blackout on, tau_1 = 0 and b = 0: d/dt 1/2 nu^T M nu = -nu^T (C + D) nu = -nu^T D(nu) nu <= 0."""
    designs, single, _ = solves
    d, tr = designs["blackout"], single["blackout"]
    ts = np.asarray(tr.ts)
    nu1 = np.asarray(tr.ys["nu"][:, 0])
    M = np.asarray(d.vessels.M[0])
    ke = kinetic_energy(M, nu1)
    after = ts >= T_BLACKOUT
    assert ke[after][0] > 1e5  # ~1.2 m/s of a 2.75e5 kg vessel: the blackout hits a moving vessel
    assert np.all(np.diff(ke[after]) <= 1e-9 * ke[after][0])
    assert ke[-1] < 0.5 * ke[after][0]  # and it dissipates
    assert np.any(np.diff(ke[~after]) > 0)  # before, the controller did add energy
    # the rate itself at a few saved states: nu^T M nu_dot = -nu^T D(nu) nu
    V = vessel.Vessel(*[np.asarray(getattr(d.vessels, f)[0]) for f in ("M", "D_L", "D_u", "D_v", "D_r")])
    for k in np.nonzero(after)[0][::60]:
        y = jax.tree_util.tree_map(lambda x: x[k], tr.ys)
        nu_dot = np.asarray(_vf(d, ts[k], y)["nu"][0])
        rate = nu1[k] @ M @ nu_dot
        dissipation = nu1[k] @ np.asarray(V.damping(nu1[k])) @ nu1[k]
        assert rate == pytest.approx(-dissipation, rel=1e-9)


@pytest.mark.slow
def test_surge_speed_never_exceeds_u_max(solves):
    _, single, _ = solves
    u = np.asarray(single["surge"].ys["nu"][:, :, 0])
    u_healthy = np.asarray(single["healthy"].ys["nu"][:, :, 0])
    assert u_healthy.max() > U_MAX + 0.1  # without the limit the vessels go faster
    assert u.max() <= U_MAX + 1e-6
    assert u.max() >= U_MAX - BAND  # the limit binds: the vessels reach the governor band


# ------------------------------------------------------------------ a gradient through a smooth limit
GRAD_TS = jnp.linspace(0.0, 20.0, 41)
GRAD_SETTINGS = simulate.SolverSettings(rtol=1e-10, atol=1e-10)


def _cost_of(p):
    """J(u_max, start, k) = sum_i |p_i(20 s) - p_i(0)|^2 of D1-1 under a smooth surge limit on vessels 1 and 3."""
    base = h1.design1()
    y0 = h1.d11_state(base)
    f = F.SurgeLimit(jnp.array([1.0, 0.0, 1.0]), p[0], band=0.05, start=p[1], smooth=True, sharpness=p[2])
    d = eqx.tree_at(lambda x: x.faults, base, F.Faults((f,)))
    import diffrax

    tr = simulate.solve(d, y0, GRAD_TS, GRAD_SETTINGS, adjoint=diffrax.ForwardMode())
    travel = tr.ys["eta"][-1, :, :2] - tr.ys["eta"][0, :, :2]
    return jnp.sum(travel**2)


@pytest.mark.slow
def test_gradient_through_a_smooth_surge_limit_matches_central_differences():
    p0 = jnp.array([1.0, 2.0, 20.0])  # u_max [m/s], start [s], sharpness
    jac = np.asarray(eqx.filter_jit(jax.jacfwd(_cost_of))(p0))
    J = eqx.filter_jit(_cost_of)
    # FD steps: for `start` the solver's ~1e-8 relative error in J, divided by 2h, is the noise
    # (measured: h = 1e-3 s gives 0.9722, 3e-3 s 0.9758, 1e-2 s 0.9786, h^2-extrapolated 0.9755;
    # forward mode 0.9751), hence h = 3e-3 s and 2e-3 relative there.
    steps = np.array([1e-4, 3e-3, 1e-2])
    fd = np.array([(float(J(p0.at[i].add(h))) - float(J(p0.at[i].add(-h)))) / (2 * h) for i, h in enumerate(steps)])
    assert np.all(np.isfinite(jac))
    for i, rtol in enumerate((1e-4, 2e-3, 1e-3)):
        assert jac[i] == pytest.approx(fd[i], rel=rtol), (i, jac, fd)
    assert jac[0] > 0  # a higher speed limit lets the vessels travel further
    assert jac[1] > 0.5  # a later onset lets them travel further; before the jump-time fix AD gave 9.37


# ------------------------------------------------------------------ bad [[faults]] configs on the CLI
CONFIGS = Path(__file__).resolve().parent.parent / "configs"
D1 = (CONFIGS / "design1_case1.toml").read_text()

BAD_FAULTS = [
    ("unknown kind", 'kind = "explosion"\nvessels = [1]', "faults[1].kind = 'explosion' is not valid; expected one of 'blackout'"),
    ("no such vessel", 'kind = "blackout"\nvessels = [4]', "faults[1].vessels = [4]: vessel 4 does not exist; expected numbers from 1 to 3"),
    ("end before start", 'kind = "blackout"\nvessels = [1]\nstart = 600.0\nend = 500.0',
     "faults[1].end = 500 is not after start = 600; a fault window needs end > start"),
    ("delta above 1", 'kind = "effectiveness"\nvessels = [1]\ndelta = [1.0, 1.5, 1.0]',
     "faults[1].delta = [1.0, 1.5, 1.0] must lie in [0, 1]"),
    ("delta below 0", 'kind = "effectiveness"\nvessels = [1]\ndelta = -0.1', "faults[1].delta = [-0.1, -0.1, -0.1] must lie in [0, 1]"),
    ("u_max zero", 'kind = "surge_limit"\nvessels = [1]\nu_max = 0.0', "faults[1].u_max = 0.0 must be positive (> 0)"),
    ("u_max negative", 'kind = "surge_limit"\nvessels = [1]\nu_max = -2.0', "faults[1].u_max = -2.0 must be positive (> 0)"),
    ("link not in graph", 'kind = "link_loss"\nlinks = [[2, 3]]', "faults[1].links: [2, 3] is not a link of the graph; its links are [[1, 2], [1, 3]]"),
    ("freeze on design 1", 'kind = "estimator_freeze"\nvessels = [1]', "faults[1].kind = 'estimator_freeze' needs Design 2"),
    ("tau_max zero", 'kind = "force_limit"\nvessels = [1]\ntau_max = [1e5, 0, 1e7]', "faults[1].tau_max = [100000.0, 0.0, 10000000.0] must be positive"),
    ("key of another kind", 'kind = "blackout"\nvessels = [1]\nu_max = 2.0', "faults[1].u_max is not a known key"),
]


@pytest.mark.parametrize("name,table,message", BAD_FAULTS, ids=[b[0] for b in BAD_FAULTS])
def test_bad_fault_config_gets_one_sentence_and_exit_code_2(tmp_path, capsys, name, table, message):
    from formation_jax.cli import main

    cfg = tmp_path / "bad.toml"
    cfg.write_text(D1 + "\n[[faults]]\n" + table + "\n")
    assert main(["validate", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("formation-jax: error: ") and message in err, err
    assert len(err.splitlines()) == 1
    if name == "end before start":  # `run` too, and nothing is written
        out = tmp_path / "out"
        assert main(["run", str(cfg), "--out", str(out), "--quiet"]) == 2
        assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_fault_config_builds_the_chain_in_order_and_accepts_never(tmp_path, capsys):
    from formation_jax.cases import scenario_from_text

    text = D1 + """
[[faults]]
kind = "effectiveness"
vessels = [2]
delta = [0.5, 1.0, 1.0]
start = 100.0
end = 200.0
[[faults]]
kind = "surge_limit"
vessels = [1, 3]
u_max = 2.5
smooth = true
[[faults]]
kind = "link_loss"
links = [[3, 1]]
start = inf
[[faults]]
kind = "blackout"
vessels = []
start = "never"
"""
    chain = scenario_from_text(text).design.faults.items
    assert [type(f).__name__ for f in chain] == ["Effectiveness", "SurgeLimit", "LinkLoss", "Effectiveness"]
    np.testing.assert_array_equal(chain[0].mask, [0, 1, 0])
    np.testing.assert_array_equal(chain[0].delta, [0.5, 1.0, 1.0])
    assert (float(chain[0].start), float(chain[0].end)) == (100.0, 200.0)
    assert chain[1].smooth and float(chain[1].u_max) == 2.5 and float(chain[1].band) == 0.02
    np.testing.assert_array_equal(chain[1].mask, [1, 0, 1])
    np.testing.assert_array_equal(chain[2].mask, [0, 1])  # [3, 1] is link 2 = (1, 3), either order
    assert math.isinf(float(chain[2].start)) and math.isinf(float(chain[3].start))
    np.testing.assert_array_equal(chain[3].delta, 0.0)


# ------------------------------------------------------------------ safety metrics by hand
def synthetic():
    """8 output times, 1 s apart, of a 3-vessel run."""
    ts = jnp.arange(8.0)
    obs = Observation(
        min_distance=jnp.array([50.0, 40.0, 30.0, 12.0, 8.0, 9.0, 20.0, 30.0]),
        pair=jnp.array([[0, 1], [0, 1], [1, 2], [1, 2], [0, 2], [0, 2], [0, 1], [0, 1]], dtype=float),
        formation_error=jnp.array([9.0, 4.0, 3.0, 6.0, 2.0, 0.2, 0.05, 0.01]),
        path_error=jnp.array([7.0, 1.0, 0.5, 2.5, 1.0, 1.0, 1.0, 1.0]),
        path_following=jnp.array([0.0, 0.1, 0.3, 0.6, 0.2, 0.1, 0.1, 0.1]),
        at_limit=jnp.array([0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0]),
    )
    return ts, obs


def test_safety_summary_by_hand():
    """A blackout on vessel 2 in [2, 4) s: t_fault = 2, t_ref = 4."""
    ts, obs = synthetic()
    faults = F.Faults((F.blackout([0, 1, 0], start=2.0, end=4.0),))
    s = metrics.summarize(ts, obs, faults, safety_distance=10.0, coordination_threshold=0.1).as_dict()
    assert s["min_distance"] == 8.0 and s["min_distance_time"] == 4.0 and s["min_distance_pair"] == [1, 3]
    assert s["collision"] is True
    assert s["peak_formation_error_after_fault"] == 6.0  # the 9 at t = 0 is before the fault
    assert s["peak_path_error_after_fault"] == 2.5  # the 7 at t = 0 too
    # from t_ref = 4 s: |z| = 2, 0.2 (>= 0.1), then 0.05, 0.01: settled from t = 6 s, 2 s after the fault's end
    assert s["recoordination_time"] == 2.0
    assert s["path_following_entered"] is True  # 0.6 at t = 3
    assert s["time_at_limit"] == 3.0  # on at 2, 3, 4 s: 0.5 + 1 + 1 + 0.5
    assert s["fault_start"] == 2.0
    assert s["min_distance_after_fault"] == 8.0 and s["min_distance_after_fault_time"] == 4.0
    assert s["min_distance_after_fault_pair"] == [1, 3] and s["collision_after_fault"] is True
    assert metrics.summarize(ts, obs, faults, safety_distance=5.0).as_dict()["collision"] is False
    # a fault from 5 s: the whole run's closest approach (8 m at 4 s) came before it
    s = metrics.summarize(ts, obs, F.Faults((F.blackout([0, 1, 0], start=5.0),)), safety_distance=8.5).as_dict()
    assert s["min_distance"] == 8.0 and s["collision"] is True
    assert s["min_distance_after_fault"] == 9.0 and s["min_distance_after_fault_time"] == 5.0
    assert s["min_distance_after_fault_pair"] == [1, 3] and s["collision_after_fault"] is False
    assert s["peak_formation_error_after_fault"] == 0.2


AFTER_FAULT = ("fault_start", "min_distance_after_fault", "min_distance_after_fault_time", "collision_after_fault",
               "peak_formation_error_after_fault", "peak_path_error_after_fault", "recoordination_time")


def same(a: dict, b: dict) -> bool:
    """Equal metric dicts, NaN equal to NaN."""
    return a.keys() == b.keys() and all(np.array_equal(np.asarray(a[k], float), np.asarray(b[k], float), equal_nan=True)
                                        for k in a)


def test_safety_summary_edge_cases_by_hand():
    ts, obs = synthetic()
    # no fault: no after-fault metrics (NaN, "no fault"), not the whole run's values
    s = metrics.summarize(ts, obs, F.NoFaults()).as_dict()
    for key in AFTER_FAULT:
        assert math.isnan(s[key]), key
    assert all(math.isnan(x) for x in s["min_distance_after_fault_pair"])
    assert s["min_distance"] == 8.0 and s["collision"] is True  # the whole-run metrics are there
    # a healthy twin measured over its faulty scenario's window (from 3 s; recovery counted from 3 s)
    s = metrics.summarize(ts, obs, F.NoFaults(), window=metrics.FaultWindow(jnp.asarray(3.0), jnp.asarray(3.0))).as_dict()
    assert s["peak_formation_error_after_fault"] == 6.0 and s["peak_path_error_after_fault"] == 2.5
    assert s["recoordination_time"] == 3.0 and s["min_distance_after_fault"] == 8.0
    # a permanent fault from 4.5 s: t_ref = t_fault = 4.5; already 0.2 >= 0.1 at 5 s -> settled from 6 s
    s = metrics.summarize(ts, obs, F.Faults((F.blackout([0, 1, 0], start=4.5),))).as_dict()
    assert s["recoordination_time"] == 1.5 and s["peak_formation_error_after_fault"] == 0.2
    # never settles: above the threshold at the last output time
    never = eqx.tree_at(lambda o: o.formation_error, obs, obs.formation_error.at[-1].set(0.5))
    blackout = F.Faults((F.blackout([0, 1, 0], start=2.0, end=4.0),))
    assert math.isinf(metrics.summarize(ts, never, blackout).as_dict()["recoordination_time"])
    # a fault that has not ended by the end of the run: not re-coordinated within it
    late = F.Faults((F.blackout([0, 1, 0], start=2.0, end=50.0),))
    assert math.isinf(metrics.summarize(ts, obs, late).as_dict()["recoordination_time"])
    # settled already at the end of the fault: 0
    early = F.Faults((F.blackout([0, 1, 0], start=1.0, end=6.0),))
    assert metrics.summarize(ts, obs, early).as_dict()["recoordination_time"] == 0.0
    # an inert fault (empty mask) counts as none
    inert = F.Faults((F.blackout([0, 0, 0], start=2.0, end=4.0),))
    assert same(metrics.summarize(ts, obs, inert).as_dict(), metrics.summarize(ts, obs, F.NoFaults()).as_dict())
    # below 0.5 everywhere: the path-following phase was not entered
    pf = eqx.tree_at(lambda o: o.path_following, obs, jnp.full(8, 0.49))
    assert metrics.summarize(ts, pf, F.NoFaults()).as_dict()["path_following_entered"] is False


def test_safety_summary_is_pure_jax_and_batches():
    ts, obs = synthetic()
    obs2 = eqx.tree_at(lambda o: o.min_distance, obs, obs.min_distance.at[1].set(3.0))
    batch = stack([obs, obs2])
    chains = stack([F.Faults((F.blackout([0, 1, 0], start=2.0, end=4.0),)), F.Faults((F.blackout([0, 0, 0], start=2.0, end=4.0),))])
    s = eqx.filter_jit(jax.vmap(lambda o, f: metrics.summarize(ts, o, f)))(batch, chains)
    np.testing.assert_array_equal(s.min_distance, [8.0, 3.0])
    np.testing.assert_array_equal(s.min_distance_time, [4.0, 1.0])
    np.testing.assert_array_equal(s.min_distance_pair, [[1, 3], [1, 2]])
    np.testing.assert_array_equal(s.recoordination_time, [2.0, np.nan])  # the second chain is inert: no fault
    np.testing.assert_array_equal(s.min_distance_after_fault, [8.0, np.nan])


# ------------------------------------------------------------------ one implementation of the safety metrics
FAULTY_D1 = D1.replace("t_final = 1000.0", "t_final = 40.0").replace("dt_save = 1.0", "dt_save = 0.5") + """
[[faults]]
kind = "surge_limit"
vessels = [1, 2, 3]
u_max = 1.0
[[faults]]
kind = "blackout"
vessels = [1]
start = 10.0
end = 25.0
"""


@pytest.mark.slow
@pytest.mark.filterwarnings("error::RuntimeWarning")  # no inf cast into an integer SaveAt buffer
def test_pipeline_safety_metrics_equal_the_reduction_inside_solve_summary():
    from formation_jax import pipeline
    from formation_jax.cases import scenario_from_text

    sc = scenario_from_text(FAULTY_D1)
    traj = simulate.simulate(sc.design, sc.y0, sc.ts, sc.settings)
    report = pipeline.safety_metrics(sc, traj.ts, simulate.observations(sc.design, traj))
    opts = sc.options
    rs = eqx.filter_jit(simulate.solve_summary)(sc.design, sc.y0, sc.ts, sc.settings, opts["safety_distance"],
                                                opts["coordination_threshold"])
    batch = rs.summary.as_dict()
    assert bool(rs.success) and set(report) == set(metrics.SUMMARY_FIELDS)
    for key, value in report.items():
        assert batch[key] == pytest.approx(value, rel=1e-9, abs=1e-12, nan_ok=True), key
    # and the numbers are those of the saved trajectory: an independent NumPy minimum distance
    p = np.asarray(traj.ys["eta"])[:, :, :2]
    d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1) + np.where(np.eye(3, dtype=bool), np.inf, 0.0)
    k = np.argmin(d.min(axis=(1, 2)))
    assert report["min_distance"] == pytest.approx(d.min(), rel=1e-12)
    assert report["min_distance_time"] == float(np.asarray(traj.ts)[k])
    assert sorted(report["min_distance_pair"]) == sorted((np.array(np.unravel_index(np.argmin(d[k]), (3, 3))) + 1).tolist())
    assert report["time_at_limit"] > 1.0 and float(rs.outcomes.control_energy) > 0.0  # the surge limit bound for a while
    assert report["peak_formation_error_after_fault"] > 0.0
