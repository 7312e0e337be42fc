"""Design 3: the Lyapunov function V_4 of Theorem 3 (3.169).

V_4 = sum z_1i^T P_1i z_1i + z_2i^T M_i z_2i + rho/2 zeta3_tilde^2 + 1/(2 mu_zeta) omega^T A_zeta^-1 omega

(constant formation, no faults, no disturbance, no relative-heading filter).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers_design3 import design3

from formation_jax.activation import Exponential
from formation_jax.designs.los_maneuvering import desired_pose


def random_state(d, rng, spread=(2.0, 0.05)):
    zeta = np.array([rng.uniform(-500, 500), rng.uniform(-500, 500), rng.uniform(-np.pi, np.pi)])
    l = np.asarray(d.formation(0.0))
    eta = np.stack([np.asarray(desired_pose(jnp.asarray(zeta), jnp.asarray(l[i]))) for i in range(d.r)])
    eta = eta + rng.normal(size=eta.shape) * np.array([spread[0], spread[0], spread[1]])
    return {
        "eta": jnp.asarray(eta),
        "nu": jnp.asarray(rng.normal(size=(d.r, 3)) * np.array([1.0, 0.3, 0.01])),
        "theta": jnp.asarray(rng.uniform(0, 800)),
        "zeta": jnp.asarray(zeta),
        "omega_zeta": jnp.asarray(rng.normal(size=3) * np.array([0.1, 0.1, 0.01])),
    }


@eqx.filter_jit
def _rates(d, y):
    out = d.evaluate(0.0, y)
    f = out["derivative"]
    _, V_dot = jax.jvp(lambda yy, t: d.evaluate(t, yy)["lyapunov"], (y, jnp.asarray(0.0)), (f, jnp.asarray(1.0)))
    z1, z2, om = out["z1"], out["z2"], y["omega_zeta"]
    Q = -(d.P1 @ d.A1 + jnp.swapaxes(d.A1, 1, 2) @ d.P1)
    D = jax.vmap(lambda v, n: v.damping(n))(d.vessels, y["nu"])
    exact = (
        -jnp.sum(jnp.einsum("ri,rij,rj->r", z1, Q, z1))
        - 2 * jnp.sum(jnp.einsum("ri,rij,rj->r", z2, d.K_d + D, z2))
        - d.rho * d.k_zeta3 * out["sigma2"] * out["zeta3_tilde"] ** 2
        - om @ om / d.mu_zeta
    )
    return V_dot, exact, out["lyapunov_rate_bound"], out["sigma1"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_V4_rate_is_exactly_the_theorem3_expression(seed):
    """dV_4/dt along the closed loop (jvp of V_4 along the vector field) equals
    -sum z1^T Q1 z1 - 2 sum z2^T (K_d + D(nu)) z2 - rho k sigma_2 zeta3_tilde^2 - |omega|^2/mu_zeta:
    every cross term (the omega terms through V_3^zeta, the z1/z2 coupling through
    R^T P1 z1, C(nu) skew) cancels. This checks delta_i, V_3^zeta and (3.164) together."""
    d = design3()
    d = eqx.tree_at(lambda m: (m.sigma1, m.sigma2), d, (Exponential(0.05), Exponential(0.05, 1e-3)))
    rng = np.random.default_rng(seed)
    for _ in range(4):
        y = random_state(d, rng)
        V_dot, exact, bound, s1 = _rates(d, y)
        assert float(s1) > 1e-3  # the activation functions are active at these states
        np.testing.assert_allclose(float(V_dot), float(exact), rtol=1e-9)
        assert float(V_dot) <= float(bound) <= 0.0  # D(nu) >= 0 only adds dissipation here


def test_V4_rate_identity_is_a_real_check():
    """The same check fails when the plant is not the controller's model: an unknown
    constant disturbance b (2.9) leaves the term 2 z2^T R^T b in dV_4/dt."""
    d = design3(disturbance=[1e5, -1e5, 1e6])
    rng = np.random.default_rng(7)
    y = random_state(d, rng)
    V_dot, exact, _, _ = _rates(d, y)
    assert abs(float(V_dot) - float(exact)) > 1e-3 * abs(float(exact))


@pytest.fixture(scope="module")
def runs():
    """Three solves of the D3-1 scenario (constant formation, no faults) from random initial
    states, with the D3-1 config's settings and output times (one compile, shared with
    test_design3_cases.py through the in-memory and persistent jit caches)."""
    from formation_jax.cases import load_scenario
    from formation_jax.simulate import signals, simulate

    sc = load_scenario("configs/design3_case1.toml")
    rng = np.random.default_rng(2024)
    out = []
    for k in range(3):
        y0 = random_state(sc.design, rng, spread=(60.0, 1.0))
        y0["nu"] = y0["nu"] * 0.0
        y0["omega_zeta"] = y0["omega_zeta"] * 0.0
        tr = simulate(sc.design, y0, sc.ts, sc.settings)
        out.append((tr, signals(sc.design, tr)))
    return out


def test_V4_non_increasing_along_trajectories(runs):
    for tr, sig in runs:
        assert bool(tr.success)
        V = np.asarray(sig["lyapunov"])
        assert V[0] > 1e5
        inc = np.diff(V)
        # non-increasing up to the integration error (rtol 1e-6 of the state)
        assert np.all(inc <= 1e-8 * V[0] + 1e-5 * V[:-1]), float(np.max(inc / V[:-1]))
        assert V[-1] < 1e-6 * V[0]  # and it converges (UGES of Theorem 3)
        bound = np.asarray(sig["lyapunov_rate_bound"])
        assert np.all(bound <= 0.0)
