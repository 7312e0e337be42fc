"""Design 2 (Sec. 3.3): the hand-written expressions of Table 3.2 (and of Table 3.1
on the virtual vessels, (3.59)-(3.61) with delta_vi) as oracles for the
autodiff feedforward, at random states; the Lyapunov identity behind (3.96);
jit / vmap / grad."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax.kinematics import S, angle_error, rotation
from formation_jax.vessel import Vessel

from helpers_design1 import random_spd
from helpers_design2 import B_TRUE, design2, random_state

E3 = jnp.array([0.0, 0.0, 1.0])


def _varied_design(rng):
    """Thesis structure with non-diagonal gains, virtual models different from the real ones,
    and a formation whose l_i(t) (including psi_ci) and U_d(t) are changing at the test times."""
    new_formation = np.array([[0.0, 40.0, 0.3], [10.0, 0.0, 0.0], [-20.0, -40.0, -0.4]])
    d = design2(
        K_d=random_spd(rng, [5e4, 5e4, 2e4]),
        Lambda=random_spd(rng, [0.1, 0.1, 0.1]),
        Gamma=random_spd(rng, [3e4, 3e4, 8e5]),
        K_dv=random_spd(rng, [5e4, 5e4, 1e7]),
        formation_changes=[(10.0, new_formation, 0.2)],
        U_d_changes=[(12.0, 6.0, 0.3)],
        sigma_rate=1e-4,  # keep sigma_1, sigma_2 and their derivatives away from 0 at random states
    )
    v = d.guidance.vessels
    virtual = Vessel(M=0.8 * v.M, D_L=1.3 * v.D_L, D_u=0.7 * v.D_u, D_v=1.1 * v.D_v, D_r=0.9 * v.D_r)
    return eqx.tree_at(lambda m: m.guidance.vessels, d, virtual)


def table32_oracle(d, t, y):
    """Table 3.2 / Table 3.1 / (3.59)-(3.61), written out by hand (vessel by vessel, NumPy-style)."""
    g = d.guidance
    eta, nu, eta_v, nu_v, theta, b_hat = (y[k] for k in ("eta", "nu", "eta_v", "nu_v", "theta", "b_hat"))
    r = eta.shape[0]
    B = g.B
    l = g.formation(t)
    l_dot = g.formation.derivative(t, 1)
    l_ddot = g.formation.derivative(t, 2)
    pd = g.path(theta)
    pd1 = g.path.d1(theta)
    pd2 = g.path.d2(theta)
    vs = g.speed.v_s(theta, t)
    vs_theta = jax.grad(g.speed.v_s, 0)(theta, t)
    vs_t = jax.grad(g.speed.v_s, 1)(theta, t)
    mu = g.speed.mu(theta)

    # FRPs of the virtual vessels (3.68) and f_1i_dot (Table 3.1)
    psi_c = l[:, 2]
    psi_c_dot = l_dot[:, 2]
    rv = nu_v[:, 2]
    x0 = jnp.stack([eta_v[i] - rotation(eta_v[i, 2] - psi_c[i]) @ l[i] for i in range(r)])
    f1_dot = jnp.stack(
        [rotation(eta_v[i, 2] - psi_c[i]) @ (S @ l[i] * (rv[i] - psi_c_dot[i]) + l_dot[i]) for i in range(r)]
    )
    x0_dot = jnp.stack([rotation(eta_v[i, 2]) @ nu_v[i] for i in range(r)]) - f1_dot
    z = B.T @ x0
    z = z.at[:, 2].set(angle_error(z[:, 2], 0.0))  # Algorithm 1 (Sec. 3.2.5.1)
    z_dot = B.T @ x0_dot
    j = g.leader
    q = x0[j] - pd
    q = q.at[2].set(angle_error(x0[j, 2], pd[2]))  # Algorithm 1
    L1, L2 = g.L1, g.L2
    sz = z.reshape(-1) @ L1 @ z.reshape(-1)
    sq = q @ L2 @ q
    s1f, s2f, bf = g.sigma1(sz), g.sigma2(sz), g.beta(sq)
    ds1, ds2, dbeta = jax.grad(g.sigma1)(sz), jax.grad(g.sigma2)(sz), jax.grad(g.beta)(sq)
    theta_dot = s2f * bf * vs + 2.0 * mu * q @ g.P @ pd1  # (3.87)
    v_d = s1f * g.A @ q + s2f * bf * pd1 * vs  # (3.86)
    dz_term = 2.0 * (z.reshape(-1) @ L1) @ z_dot.reshape(-1)
    v_d_dot = (  # Table 3.1
        (g.A * s1f + s2f * vs * jnp.outer(pd1, dbeta * 2.0 * q @ L2)) @ (x0_dot[j] - pd1 * theta_dot)
        + (g.A @ q * ds1 + bf * pd1 * vs * ds2) * dz_term
        + s2f * bf * (pd2 * vs + pd1 * vs_theta) * theta_dot
        + s2f * bf * pd1 * vs_t
    )
    a_k, b_k = g.potential.a, g.potential.b
    gam = z * jnp.array([a_k, a_k, b_k])  # gamma_k of (3.62)

    out = {k: [] for k in ("nu_v_dot", "tau_v", "nu_r", "tau", "b_hat_dot", "nu_dot", "zeta", "s1")}
    for i in range(r):
        Mv, Kdv = g.vessels.M[i], g.K_d[i]
        vv = jax.tree_util.tree_map(lambda a: a[i], g.vessels)
        vr = jax.tree_util.tree_map(lambda a: a[i], d.vessels)
        Rv, Ri = rotation(eta_v[i, 2]), rotation(eta[i, 2])
        Rc = rotation(psi_c[i])
        dpsi = rv[i] - psi_c_dot[i]
        f2 = Rv.T @ (f1_dot[i] + v_d)
        zeta = nu_v[i] - f2
        alpha = -Rv.T @ (B[i] @ gam)  # (3.85)
        s1 = Ri.T @ (eta[i] - eta_v[i])  # (3.73)
        delta_v = Rv.T @ Ri @ d.K_p[i] @ s1  # (3.94)
        # (3.59) with the l_dot of Table 3.1's f_1i_ddot in the 2 S l_dot term
        f3 = (
            S.T @ f2 * rv[i]
            + Rv.T @ v_d_dot
            + Rc.T @ (-S @ l[i] * l_ddot[i, 2] + S @ S @ l[i] * dpsi**2 + 2.0 * S @ l_dot[i] * dpsi + l_ddot[i])
        )
        CDv = vv.coriolis(nu_v[i]) + vv.damping(nu_v[i])
        # (3.60), (3.61) with delta_vi (Sec. 3.3.7)
        nu_v_dot = (jnp.eye(3) + Rc.T @ jnp.outer(S @ l[i], E3)) @ jnp.linalg.solve(
            Mv, -CDv @ zeta + Mv @ f3 - Kdv @ zeta + alpha + delta_v
        )
        psi_v_ddot = nu_v_dot[2]
        f1_ddot = rotation(eta_v[i, 2] - psi_c[i]) @ (
            S @ l[i] * (psi_v_ddot - l_ddot[i, 2]) + S @ S @ l[i] * dpsi**2 + 2.0 * S @ l_dot[i] * dpsi + l_ddot[i]
        )
        f2_dot = S.T @ f2 * rv[i] + Rv.T @ (f1_ddot + v_d_dot)  # Table 3.1
        tau_v = CDv @ f2 + Mv @ f2_dot - Kdv @ zeta + alpha + delta_v  # (3.83)
        # real vessel (Table 3.2)
        Lam, Kp, Kd, Gam = d.Lambda[i], d.K_p[i], d.K_d[i], d.Gamma[i]
        eta_v_dot = Rv @ nu_v[i]
        nu_r = -Lam @ s1 + Ri.T @ (f1_dot[i] + v_d)
        ri = nu[i, 2]
        nu_r_dot = (
            -Lam @ (S.T @ s1 * ri + nu[i] - Ri.T @ eta_v_dot)
            + S.T @ Ri.T @ (f1_dot[i] + v_d) * ri
            + Ri.T @ (f1_ddot + v_d_dot)
        )
        CD = vr.coriolis(nu[i]) + vr.damping(nu[i])
        tau = -Kp @ s1 - Ri.T @ b_hat[i] + CD @ nu_r + vr.M @ nu_r_dot - Kd @ (nu[i] - nu_r)
        b_hat_dot = Gam @ Ri @ (nu[i] - nu_r)
        nu_dot = jnp.linalg.solve(vr.M, tau + Ri.T @ d.disturbance - CD @ nu[i])
        for k, v in (
            ("nu_v_dot", nu_v_dot),
            ("tau_v", tau_v),
            ("nu_r", nu_r),
            ("tau", tau),
            ("b_hat_dot", b_hat_dot),
            ("nu_dot", nu_dot),
            ("zeta", zeta),
            ("s1", s1),
        ):
            out[k].append(v)
    out = {k: jnp.stack(v) for k, v in out.items()}
    out.update(v_d=v_d, v_d_dot=v_d_dot, theta_dot=theta_dot, z=z, q=q)
    return out


@pytest.fixture(scope="module")
def varied():
    rng = np.random.default_rng(20110602)
    d = _varied_design(rng)
    states = [random_state(rng) for _ in range(6)]
    times = rng.uniform(10.5, 25.0, size=len(states))  # inside the transients of l_i(t) and U_d(t)
    return d, states, times


_evaluate = eqx.filter_jit(lambda d, t, y: d.evaluate(t, y))


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


def test_table32_oracles_at_random_states(varied):
    d, states, times = varied
    g = d.guidance
    for y, t in zip(states, times):
        t = jnp.asarray(t)
        got = _evaluate(d, t, y)
        ref = table32_oracle(d, t, y)
        eta_v_dot = jnp.einsum("rij,rj->ri", jax.vmap(rotation)(y["eta_v"][:, 2]), y["nu_v"])
        v_d, v_d_dot, theta_dot = g.guidance_rates(y["eta_v"], eta_v_dot, y["theta"], t)
        assert np.abs(np.asarray(ref["v_d_dot"])).max() > 1e-4  # the oracle exercises nonzero feedforward
        assert _rel(v_d, ref["v_d"]) < 1e-12
        assert _rel(v_d_dot, ref["v_d_dot"]) < 1e-10
        assert _rel(theta_dot, ref["theta_dot"]) < 1e-12
        assert _rel(got["z"], ref["z"]) < 1e-12
        assert _rel(got["q"], ref["q"]) < 1e-12
        assert _rel(got["s1"], ref["s1"]) < 1e-12
        assert _rel(got["zeta"], ref["zeta"]) < 1e-10
        assert _rel(got["nu_r"], ref["nu_r"]) < 1e-12
        assert _rel(got["derivative"]["nu_v"], ref["nu_v_dot"]) < 1e-9
        assert _rel(got["tau_v"], ref["tau_v"]) < 1e-9
        assert _rel(got["tau_command"], ref["tau"]) < 1e-9
        assert _rel(got["derivative"]["b_hat"], ref["b_hat_dot"]) < 1e-12
        assert _rel(got["derivative"]["nu"], ref["nu_dot"]) < 1e-9
        # the virtual vessel's resolved acceleration (3.60) is consistent with its plant (3.67b)
        vv = g.vessels
        plant = jax.vmap(lambda v, n, tq: v.acceleration(0.0, n, tq))(vv, y["nu_v"], got["tau_v"])
        assert _rel(plant, got["derivative"]["nu_v"]) < 1e-9


def test_oracle_detects_a_wrong_feedforward(varied):
    """The oracle comparison can fail: dropping the nu_ri_dot feedforward changes tau by far more than the tolerance."""
    d, states, times = varied
    y, t = states[0], jnp.asarray(times[0])
    ref = table32_oracle(d, t, y)
    wrong = eqx.tree_at(lambda m: m.vessels.M, d, 1.01 * d.vessels.M)
    assert _rel(_evaluate(wrong, t, y)["tau_command"], ref["tau"]) > 1e-5


def test_lyapunov_rate_identity(varied):
    """Along the vector field, dV/dt of (3.93) (by jvp) equals
    -zeta^T (D_v + K_dv) zeta - s1^T K_p Lambda s1 - s2^T (D + K_d) s2 <= 0 exactly (the derivation of (3.96)),
    with K_p = diag(k_p, k_p, k_psi) (3.76) and a constant true b; here with varying l_i(t), U_d(t)."""
    d, states, times = varied
    g = d.guidance

    @eqx.filter_jit
    def rate(d, t, y):
        f = d.vector_field(t, y)
        V, dV = jax.jvp(lambda tt, yy: d.lyapunov(tt, yy), (t, y), (jnp.ones_like(t), f))
        sig = d.evaluate(t, y)
        zeta, s1, s2 = sig["zeta"], sig["s1"], sig["s2"]
        Dv = jax.vmap(lambda v, n: v.damping(n))(g.vessels, y["nu_v"])
        Dr = jax.vmap(lambda v, n: v.damping(n))(d.vessels, y["nu"])
        KpL = jnp.einsum("rij,rjk->rik", d.K_p, d.Lambda)
        q = lambda x, M: jnp.sum(jnp.einsum("ri,rij,rj->r", x, M, x))  # noqa: E731
        expected = -(q(zeta, Dv + g.K_d) + q(s1, KpL) + q(s2, Dr + d.K_d))
        return V, dV, expected, sig["lyapunov_rate_bound"]

    for y, t in zip(states, times):
        V, dV, expected, bound = rate(d, jnp.asarray(t), y)
        assert float(expected) < 0
        assert abs(float(dV - expected)) <= 1e-8 * abs(float(expected)) + 1e-9 * float(V)
        assert float(dV) <= float(bound) * (1 - 1e-9)  # D(nu) > 0 adds dissipation to the bound of (3.96)


def test_jit_vmap_grad(varied):
    d, states, times = varied
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states)
    ts = jnp.asarray(times)
    out = eqx.filter_jit(jax.vmap(lambda t, y: d.vector_field(t, y)))(ts, batch)
    for k, (y, t) in enumerate(zip(states, times)):
        single = _evaluate(d, jnp.asarray(t), y)["derivative"]
        for name in single:
            np.testing.assert_allclose(out[name][k], single[name], rtol=1e-12, atol=1e-12)

    # grad of tau_1 wrt a gain (k_p) and wrt the state, against finite differences
    def tau_norm(kp_scale, y):
        dd = eqx.tree_at(lambda m: m.K_p, d, d.K_p * kp_scale)
        return jnp.sum(dd.evaluate(jnp.asarray(times[0]), y)["tau_command"] ** 2) * 1e-10

    y0 = states[0]
    gk, gy = eqx.filter_jit(jax.grad(tau_norm, argnums=(0, 1)))(1.0, y0)
    h = 1e-6
    fd = (tau_norm(1.0 + h, y0) - tau_norm(1.0 - h, y0)) / (2 * h)
    assert abs(float(gk) - float(fd)) <= 1e-5 * abs(float(fd)) + 1e-12
    assert all(bool(jnp.all(jnp.isfinite(leaf))) for leaf in jax.tree_util.tree_leaves(gy))
    e = jnp.zeros_like(y0["eta_v"]).at[1, 0].set(1.0)
    yp = dict(y0, eta_v=y0["eta_v"] + h * e)
    ym = dict(y0, eta_v=y0["eta_v"] - h * e)
    fd_y = (tau_norm(1.0, yp) - tau_norm(1.0, ym)) / (2 * h)
    assert abs(float(gy["eta_v"][1, 0]) - float(fd_y)) <= 1e-4 * abs(float(fd_y)) + 1e-9


def test_controllers_do_not_read_the_true_disturbance(varied):
    """b enters only the plant: the commanded forces, the virtual vessels and the estimator do not change with b."""
    d, states, times = varied
    y, t = states[1], jnp.asarray(times[1])
    a = _evaluate(d, t, y)
    b = _evaluate(eqx.tree_at(lambda m: m.disturbance, d, 3.0 * jnp.asarray(B_TRUE)), t, y)
    for k in ("tau_command", "tau_v", "nu_r"):
        np.testing.assert_array_equal(a[k], b[k])
    for k in ("nu_v", "eta_v", "theta", "b_hat", "eta"):
        np.testing.assert_array_equal(a["derivative"][k], b["derivative"][k])
    assert np.abs(np.asarray(a["derivative"]["nu"] - b["derivative"]["nu"])).max() > 1e-3


def test_estimator_freeze_switches_off_the_update():
    d = design2(freeze_times=[jnp.inf, 50.0, jnp.inf])
    y = random_state(np.random.default_rng(3))
    before = np.asarray(_evaluate(d, jnp.asarray(49.0), y)["derivative"]["b_hat"])
    after = np.asarray(_evaluate(d, jnp.asarray(50.0), y)["derivative"]["b_hat"])
    assert np.all(np.abs(np.asarray(before)) > 0)
    np.testing.assert_array_equal(after[1], 0.0)
    np.testing.assert_array_equal(after[[0, 2]], before[[0, 2]])
    jt = np.asarray(d.jump_times)
    assert 50.0 in jt and np.all(np.isfinite(jt))
