"""Theorem 1 (Sec. 3.2.4): V_{z,zeta} of (3.44) is non-increasing along closed-loop solutions,
with dV/dt = -sum zeta_i^T (K_di + D_i(nu_i)) zeta_i <= -sum zeta_i^T K_di zeta_i  (3.46).

Three levels: (1) the exact time derivative of V along the vector field (one jvp) equals
-sum zeta^T (K_d + D) zeta at random states, also with a time-varying formation and speed and
an activation beta (the identity (3.46) holds for any l_i(t), v_s, beta); (2) along simulated
trajectories (random initial states and random gains, vmapped: one compile) V never increases;
(3) the finite-difference dV/dt of the saved V agrees with the exact jvp and stays below the
"lyapunov_rate_bound" signal up to the integration and differencing error.
"""

import math

import equinox as eqx
import helpers_design1 as h
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax import simulate
from formation_jax.activation import Exponential, QuadraticPotential
from formation_jax.kinematics import rotation


def lyapunov_rate(d, t, y):
    """(V, dV/dt along the closed loop, bound, -sum zeta^T D(nu) zeta) at one (t, y)."""
    V, V_dot = jax.jvp(lambda tt, yy: d.evaluate(tt, yy)["lyapunov"], (t, y), (jnp.ones_like(t), d.vector_field(t, y)))
    ev = d.evaluate(t, y)
    Dz = jax.vmap(lambda v, n, z: z @ v.damping(n) @ z)(d.vessels, y["nu"], ev["zeta"])
    return V, V_dot, ev["lyapunov_rate_bound"], -jnp.sum(Dz)


def random_design(rng, r=3, time_varying=False):
    K_d = np.stack([h.random_spd(rng, np.diag(h.K_D)) for _ in range(r)])
    kw = dict(
        K_d=K_d,
        A_mat=np.diag(-np.exp(rng.uniform(np.log(0.01), np.log(0.05), 3))),
        potential=QuadraticPotential(float(3000 * np.exp(rng.normal(0, 0.5))), float(6e5 * np.exp(rng.normal(0, 0.5)))),
    )
    if time_varying:
        form0 = np.asarray(h.FORMATION3 if r == 3 else h.FORMATION5)
        form1 = form0 + np.column_stack([rng.normal(0, 20, r), rng.normal(0, 20, r), rng.uniform(-0.5, 0.5, r)])
        kw.update(formation_changes=[(10.0, form1, 0.05)], U_d_changes=[(20.0, 8.0, 0.1)],
                  beta=Exponential(0.025), L2=np.eye(3))
    return h.design1(r, **kw)


def near_sync_state(rng, d, t):
    """A random state whose FRPs are close (sigma ~ 0.1-1, so v_d is active) but not synchronized."""
    r = d.r
    theta = rng.uniform(0, 2 * math.pi * 800)
    pd = np.asarray(d.path(theta))
    x0 = pd + np.array([rng.normal(0, 5), rng.normal(0, 5), rng.normal(0, 0.3)])
    x0 = x0 + math.sqrt(2 / (r - 1)) * np.column_stack(
        [rng.normal(0, 0.3, r), rng.normal(0, 0.3, r), rng.normal(0, 0.005, r)]
    )
    l = np.asarray(d.formation(t))
    psi = x0[:, 2] + l[:, 2]
    eta = x0 + np.asarray(jax.vmap(lambda a, li: rotation(a) @ li)(psi - l[:, 2], l))  # inverse of (3.1)
    nu = np.column_stack([rng.normal(3, 1, r), rng.normal(0, 0.5, r), rng.normal(0, 0.02, r)])
    return d.initial_state(eta, nu, theta)


_rate_jit = eqx.filter_jit(lyapunov_rate)


@pytest.mark.parametrize("r,time_varying", [(3, True), (5, True)])  # the constant case runs below
def test_exact_lyapunov_derivative_3_46(r, time_varying):
    rng = np.random.default_rng(7 + r + 10 * time_varying)
    for _ in range(4):
        # float gains as arrays: eqx.filter_jit would treat Python floats as static and recompile per design
        d = jax.tree_util.tree_map(jnp.asarray, random_design(rng, r, time_varying))
        t = jnp.float64(rng.uniform(12.0, 60.0) if time_varying else rng.uniform(0, 100))
        for y in (near_sync_state(rng, d, t), h.random_state(rng, r)):
            V, V_dot, bound, minus_D = (float(v) for v in _rate_jit(d, t, y))
            assert bound < 0 and minus_D < 0
            # (3.46) holds with equality once D is kept: C is skew, and the feedforward is exact
            assert abs(V_dot - (bound + minus_D)) <= 1e-8 * abs(bound + minus_D), (V_dot, bound, minus_D)
            assert V_dot <= bound


# ------------------------------------------------------------------ simulated trajectories
N_SCEN = 4
TS = jnp.linspace(0.0, 150.0, 601)  # 0.25 s: the initial zeta transient has a time constant of a few s
SETTINGS = simulate.SolverSettings(rtol=1e-8, atol=1e-8, max_steps=20_000)


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


@pytest.fixture(scope="module")
def batch():
    rng = np.random.default_rng(2011)
    designs, states = [], []
    for _ in range(N_SCEN):
        d = random_design(rng)
        y0 = h.random_state(rng, 3, spread=40.0, speed=1.0)
        y0["nu"] = y0["nu"] * 0.5
        designs.append(d)
        states.append(y0)
    D, Y0 = _stack(designs), _stack(states)

    @eqx.filter_jit
    def run(D, Y0):
        traj = eqx.filter_vmap(lambda d, y0: simulate.solve(d, y0, TS, SETTINGS))(D, Y0)
        per_t = jax.vmap(lambda d, ys: jax.vmap(lambda t, y: lyapunov_rate(d, t, y))(TS, ys))
        return traj, per_t(D, traj.ys)

    traj, (V, V_dot, bound, minus_D) = run(D, Y0)
    return traj, np.asarray(V), np.asarray(V_dot), np.asarray(bound), np.asarray(minus_D)


def test_solves_succeeded(batch):
    traj = batch[0]
    assert np.all(np.asarray(traj.success)), np.asarray(traj.result_code)


def test_V_non_increasing_along_trajectories(batch):
    _, V, _, _, _ = batch
    dV = np.diff(V, axis=1)
    # integration error of a 1e-8 tolerance solve, relative to the initial value
    assert np.all(dV <= 1e-8 * V[:, :1]), dV.max(axis=1)
    # and it is informative: V falls a lot over the horizon (coordination happens)
    assert np.all(V[:, -1] < 0.2 * V[:, 0]), V[:, [0, -1]]


def test_V_rate_below_bound_along_trajectories(batch):
    _, V, V_dot, bound, minus_D = batch
    dt = float(TS[1] - TS[0])
    # exact rate at every saved state: (3.46) with equality, so below the bound by -zeta^T D zeta
    np.testing.assert_allclose(V_dot, bound + minus_D, rtol=1e-7, atol=1e-9 * np.abs(bound).max())
    assert np.all(V_dot <= bound + 1e-9 * np.abs(bound).max())
    # the finite-difference rate of the saved V (a central difference over 0.5 s) against the exact one,
    # and against the bound signal. The differencing error is O(dt^2 V'''); measured: at most 0.97 % of
    # max|dV/dt|, in the first second where the zeta transient (time constants M/K_d of a few s) is
    # fastest; 2 % bounds it. A wrong closed loop (e.g. K_d halved in the law) fails the exact checks above.
    fd = (V[:, 2:] - V[:, :-2]) / (2 * dt)
    exact = V_dot[:, 1:-1]
    scale = np.abs(V_dot).max(axis=1, keepdims=True)
    fd_err = np.abs(fd - exact)
    print("max fd error / max|dV/dt|:", (fd_err / scale).max())
    assert np.all(fd_err <= 0.02 * scale), (fd_err / scale).max()
    margin = np.maximum(fd_err, 1e-6 * scale)
    assert np.all(fd <= bound[:, 1:-1] + margin)
