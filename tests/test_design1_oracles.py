"""Design 1 against the hand-written expressions of the thesis (Table 3.1, (3.59)-(3.61)).

The implementation gets every feedforward derivative (f_1i_dot, f_1i_ddot, f_2i_dot, v_d_dot,
p_d^theta, p_d^theta^2) from forward-mode autodiff; here the thesis's closed forms are
written out in NumPy and must agree to ~1e-9 (relative) at random states, with a
time-varying formation (l_dot, l_ddot, psi_ci_dot != 0), a time-varying U_d (v_s^t != 0),
an activation beta with L2 != 0 (the beta' term of v_d_dot matters) and random gains.

Thesis typo noted here: in (3.59) and in the line above it, the term "2 S l_i (psi_i_dot - psi_ci_dot)"
must read "2 S l_i_dot (psi_i_dot - psi_ci_dot)" (it comes from f_1i_ddot of Table 3.1); the oracle
uses the derived form.  Table 3.1 also prints the control law with "C f_2i_dot + M f_2i_ddot";
the derivation (3.9) has C f_2i + M f_2i_dot, which the oracle uses.
"""

import math

import equinox as eqx
import helpers_design1 as h
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax.activation import Exponential
from formation_jax.kinematics import rotation

S = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
E3 = np.array([0.0, 0.0, 1.0])
BETA_RATE = 0.025  # beta(s) = exp(-0.025 s) as in D1-2
T_FORM, T_SPEED = 500.0, 520.0


def R(psi):
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap(a):
    """Algorithm 1 applied against 0: representation of a in [-pi, pi]."""
    return a - 2 * math.pi * math.floor((a + math.pi) / (2 * math.pi))


# ------------------------------------------------------------------ closed-form scenario signals
def schedule_closed_form(sch, t):
    """(v, v_dot, v_ddot) of a reference-filter schedule, from h_n and its derivatives written out."""
    v = np.array(sch.initial, dtype=float).copy()
    v1, v2 = np.zeros_like(v), np.zeros_like(v)
    for tk, dk, wk in zip(np.asarray(sch.times), np.asarray(sch.deltas), np.asarray(sch.bandwidths)):
        x = wk * (t - tk)
        if x <= 0:
            continue
        e = math.exp(-x)
        if sch.order == 3:
            hs = (1 - e * (1 + x + x**2 / 2), e * x**2 / 2, e * (x - x**2 / 2))
        else:
            assert sch.order == 2
            hs = (1 - e * (1 + x), x * e, (1 - x) * e)
        v = v + dk * hs[0]
        v1 = v1 + dk * wk * hs[1]
        v2 = v2 + dk * wk**2 * hs[2]
    return v, v1, v2


def ellipse_closed_form(path, th):
    """p_d, p_d^theta, p_d^theta^2 of the ellipse, psi_d^theta and psi_d^theta^2 as in Table 3.1."""
    R1, R2, k = float(path.R1), float(path.R2), float(path.k)
    s, c = math.sin(k * th), math.cos(k * th)
    x = (R1 * c, -R1 * k * s, -R1 * k**2 * c, R1 * k**3 * s)
    y = (-R2 * s, -R2 * k * c, R2 * k**2 * s, R2 * k**3 * c)
    den = x[1] ** 2 + y[1] ** 2
    num = y[2] * x[1] - x[2] * y[1]
    psi = math.atan2(y[1], x[1])
    psi1 = num / den
    psi2 = ((y[3] * x[1] - x[3] * y[1]) * den - 2 * num * (x[1] * x[2] + y[1] * y[2])) / den**2
    pd = np.array([x[0], y[0], psi])
    pd1 = np.array([x[1], y[1], psi1])
    pd2 = np.array([x[2], y[2], psi2])
    n = math.sqrt(den)
    n_theta = (x[1] * x[2] + y[1] * y[2]) / n
    return pd, pd1, pd2, n, n_theta


def oracle(d, t, y, nu_dot_probe):
    """Every Table 3.1 signal at (t, y), in NumPy."""
    eta, nu, th = np.asarray(y["eta"]), np.asarray(y["nu"]), float(y["theta"])
    r = eta.shape[0]
    B = np.asarray(d.B)
    M = np.asarray(d.vessels.M)
    K = np.asarray(d.K_d)
    A, P, L1, L2 = (np.asarray(m) for m in (d.A, d.P, d.L1, d.L2))
    a_k, b_k = float(d.potential.a), float(d.potential.b)
    rate1, rate2 = float(d.sigma1.rate), float(d.sigma2.rate)
    j = d.leader

    l, l1, l2 = schedule_closed_form(d.formation, t)
    U, U1, _ = schedule_closed_form(d.speed.U_d, t)
    U, U1 = float(U), float(U1)
    pd, pd1, pd2, n, n_th = ellipse_closed_form(d.path, th)
    v_s, v_s_th, v_s_t, mu = U / n, -U * n_th / n**2, U1 / n, 1.0 / n

    psi, rr = eta[:, 2], nu[:, 2]
    psic, psic1, psic2 = l[:, 2], l1[:, 2], l2[:, 2]
    f1 = np.stack([R(psi[i] - psic[i]) @ l[i] for i in range(r)])  # (3.1)
    f1_dot = np.stack(
        [R(psi[i] - psic[i]) @ (S @ l[i] * (rr[i] - psic1[i]) + l1[i]) for i in range(r)]
    )  # Table 3.1
    x0 = eta - f1
    x0_dot = np.stack([R(psi[i]) @ nu[i] for i in range(r)]) - f1_dot
    z = B.T @ x0
    z[:, 2] = [wrap(a) for a in z[:, 2]]
    z_dot = B.T @ x0_dot
    q = x0[j] - pd
    q[2] = wrap(q[2])

    sz = z.reshape(-1) @ L1 @ z.reshape(-1)
    sq = q @ L2 @ q
    s1, s2 = math.exp(-rate1 * sz), math.exp(-rate2 * sz)
    ds1, ds2 = -rate1 * s1, -rate2 * s2
    be = math.exp(-BETA_RATE * sq)
    dbe = -BETA_RATE * be

    v_d = s1 * A @ q + s2 * be * pd1 * v_s  # (3.19)
    theta_dot = s2 * be * v_s + 2 * mu * q @ P @ pd1  # (3.20), (3.22)
    q_dot = x0_dot[j] - pd1 * theta_dot
    zz, zz_dot = z.reshape(-1), z_dot.reshape(-1)
    v_d_dot = (
        (A * s1 + s2 * v_s * dbe * np.outer(pd1, 2 * q @ L2)) @ q_dot
        + (ds1 * np.outer(A @ q, 2 * zz @ L1) + be * v_s * ds2 * np.outer(pd1, 2 * zz @ L1)) @ zz_dot
        + s2 * be * (pd2 * v_s + pd1 * v_s_th) * theta_dot
        + s2 * be * pd1 * v_s_t
    )  # Table 3.1

    gam = z * np.array([a_k, a_k, b_k])  # (3.62): gamma_k = diag(a, a, b) z_k
    alpha = np.stack([-R(psi[i]).T @ (B[i] @ gam) for i in range(r)])  # (3.11)

    out = dict(l=l, l_dot=l1, l_ddot=l2, pd=pd, pd1=pd1, pd2=pd2, f1=f1, f1_dot=f1_dot, x0=x0, z=z, q=q,
               v_d=v_d, v_d_dot=v_d_dot, theta_dot=theta_dot, alpha=alpha, sigma1=s1, sigma2=s2, beta=be)
    f2, f1_ddot_p, f2_dot_p, f2_dot_split, f3, tau, nu_dot, zeta, J = ([] for _ in range(9))
    for i in range(r):
        Ri, Rc = R(psi[i]), R(psic[i])
        w = rr[i] - psic1[i]
        f2_i = Ri.T @ (f1_dot[i] + v_d)
        # f_1i_ddot and f_2i_dot of Table 3.1 at the probe acceleration
        psi_dd = nu_dot_probe[i, 2]
        f1dd = R(psi[i] - psic[i]) @ (S @ l[i] * (psi_dd - psic2[i]) + S @ S @ l[i] * w**2 + 2 * S @ l1[i] * w + l2[i])
        f2d = S.T @ f2_i * rr[i] + Ri.T @ (f1dd + v_d_dot)
        # the split of (3.59): f_2i_dot = R(psi_ci)^T S l_i e^T nu_dot + f_3i
        J_i = Rc.T @ np.outer(S @ l[i], E3)
        f3_i = S.T @ f2_i * rr[i] + Ri.T @ v_d_dot + Rc.T @ (
            -S @ l[i] * psic2[i] + S @ S @ l[i] * w**2 + 2 * S @ l1[i] * w + l2[i]
        )
        # (3.60) with the closed-form inverse (3.61)
        Mi, Ki = M[i], K[i]
        u, v, r_ = nu[i]
        Di = (np.asarray(d.vessels.D_L[i]) + np.asarray(d.vessels.D_u[i]) * abs(u)
              + np.asarray(d.vessels.D_v[i]) * abs(v) + np.asarray(d.vessels.D_r[i]) * abs(r_))
        a_ = Mi[1, 1] * v + Mi[1, 2] * r_
        Ci = np.array([[0, 0, -a_], [0, 0, Mi[0, 0] * u], [a_, -Mi[0, 0] * u, 0]])  # (B.10)
        zeta_i = nu[i] - f2_i
        nu_dot_i = (np.eye(3) + J_i) @ np.linalg.solve(Mi, -(Ci + Di) @ zeta_i + Mi @ f3_i - Ki @ zeta_i + alpha[i])
        tau_i = (Di + Ci) @ f2_i + Mi @ (J_i @ nu_dot_i + f3_i) - Ki @ zeta_i + alpha[i]  # (3.9)
        for lst, val in zip((f2, f1_ddot_p, f2_dot_p, f2_dot_split, f3, tau, nu_dot, zeta, J),
                            (f2_i, f1dd, f2d, J_i @ nu_dot_probe[i] + f3_i, f3_i, tau_i, nu_dot_i, zeta_i, J_i)):
            lst.append(val)
    out.update(f2=np.stack(f2), f1_ddot=np.stack(f1_ddot_p), f2_dot=np.stack(f2_dot_p),
               f2_dot_split=np.stack(f2_dot_split), f3=np.stack(f3), tau=np.stack(tau), nu_dot=np.stack(nu_dot),
               zeta=np.stack(zeta), J=np.stack(J))
    V = 0.5 * sum(a_k * zk[0] ** 2 + a_k * zk[1] ** 2 + b_k * zk[2] ** 2 for zk in z) + 0.5 * sum(
        zeta[i] @ M[i] @ zeta[i] for i in range(r)
    )
    out["lyapunov"] = V
    out["lyapunov_rate_bound"] = -sum(zeta[i] @ K[i] @ zeta[i] for i in range(r))
    return out


# ------------------------------------------------------------------ the implementation's side
@eqx.filter_jit
def code_side(d, t, y, nu_dot_probe):
    eta, nu, theta = y["eta"], y["nu"], y["theta"]
    r = eta.shape[0]
    idx = jnp.arange(r)
    one = jnp.ones_like(t)
    Rs = jax.vmap(rotation)(eta[:, 2])
    eta_dot = jnp.einsum("rij,rj->ri", Rs, nu)

    f1 = jax.vmap(d.f1, in_axes=(0, None, 0))(eta, t, idx)

    def f1_rates(e, ed, edd, i):
        """(f_1i_dot, f_1i_ddot) along eta(s) = e + s ed + s^2/2 edd, t + s: nested jvp."""
        F = lambda s: d.f1(e + s * ed + 0.5 * s**2 * edd, t + s, i)
        dF = lambda s: jax.jvp(F, (s,), (one,))[1]
        return dF(0.0 * t), jax.jvp(dF, (0.0 * t,), (one,))[1]

    eta_ddot = jnp.einsum("rij,rj->ri", Rs, nu_dot_probe) + jnp.einsum(
        "rij,jk,rk->ri", Rs, jnp.asarray(S), nu
    ) * nu[:, 2:3]
    f1_dot, f1_ddot = jax.vmap(f1_rates)(eta, eta_dot, eta_ddot, idx)
    v_d, v_d_dot, theta_dot = d.guidance_rates(eta, eta_dot, theta, t)
    f2 = jax.vmap(d.f2, in_axes=(0, 0, None, None, 0))(eta, nu, v_d, t, idx)
    f2_dot = jax.vmap(
        lambda e, n, ed, nd, i: jax.jvp(lambda ee, nn, vd, tt: d.f2(ee, nn, vd, tt, i), (e, n, v_d, t), (ed, nd, v_d_dot, one))[1]
    )(eta, nu, eta_dot, nu_dot_probe, idx)
    x0 = d.frp(eta, t)
    z = d.sync_errors(x0)
    alpha = d.synchronization_input(eta, z)
    tau, nu_dot, zeta = jax.vmap(d.vessel_law, in_axes=(0, 0, 0, 0, None, None, 0, None, 0))(
        d.vessels, d.K_d, eta, nu, v_d, v_d_dot, alpha, t, idx
    )
    plant = jax.vmap(lambda v, psi, n_, tq: v.acceleration(psi, n_, tq))(d.vessels, eta[:, 2], nu, tau)
    ev = d.evaluate(t, y)
    return dict(
        l=d.formation(t), l_dot=d.formation.derivative(t, 1), l_ddot=d.formation.derivative(t, 2),
        pd=d.path(theta), pd1=d.path.d1(theta), pd2=d.path.d2(theta),
        f1=f1, f1_dot=f1_dot, f1_ddot=f1_ddot, x0=x0, z=z, q=ev["q"], v_d=v_d, v_d_dot=v_d_dot,
        theta_dot=theta_dot, alpha=alpha, f2=f2, f2_dot=f2_dot, tau=tau, nu_dot=nu_dot, zeta=zeta, plant=plant,
        ev=ev,
    )


# ------------------------------------------------------------------ scenarios
def scenario(r, seed):
    """A random Design 1 instance and a random, nearly synchronized state at a time when the
    formation and the speed are both changing (so that sigma, beta and their derivatives matter)."""
    rng = np.random.default_rng(seed)
    form0 = np.asarray(h.FORMATION3 if r == 3 else h.FORMATION5).copy()
    form0[:, 2] = rng.uniform(-0.3, 0.3, r)
    form1 = form0 + np.column_stack([rng.normal(0, 20, r), rng.normal(0, 20, r), rng.uniform(-0.5, 0.5, r)])
    K_d = np.stack([h.random_spd(rng, np.diag(h.K_D)) for _ in range(r)])
    A = np.diag([-0.02, -0.02, -0.03]) + 0.005 * rng.normal(size=(3, 3))
    P = h.random_spd(rng, [1.5e-2, 1.5e-2, 1.5e-7])
    L2 = h.random_spd(rng, [1.0, 1.0, 10.0])
    d = h.design1(
        r,
        formation=form0,
        formation_changes=[(T_FORM, form1, 0.05)],
        U_d=3.0,
        U_d_changes=[(T_SPEED, 8.0, 0.1)],
        beta=Exponential(BETA_RATE),
        L2=L2,
        K_d=K_d,
        A_mat=A,
        P_mat=P,
    )
    t = rng.uniform(T_SPEED + 5.0, T_SPEED + 80.0)
    theta = rng.uniform(0.0, 2 * math.pi * 800)
    l, _, _ = schedule_closed_form(d.formation, t)
    pd = ellipse_closed_form(d.path, theta)[0]
    x0_lead = pd + np.array([rng.normal(0, 4), rng.normal(0, 4), rng.normal(0, 0.3)])
    c = math.sqrt(2.0 / (r - 1))  # keep |z|_L1^2 of order 0.1-1 whatever the number of links
    x0 = x0_lead + c * np.column_stack([rng.normal(0, 0.3, r), rng.normal(0, 0.3, r), rng.normal(0, 0.005, r)])
    x0[d.leader] = x0_lead
    psi = x0[:, 2] + l[:, 2]
    eta = x0 + np.stack([R(psi[i] - l[i, 2]) @ l[i] for i in range(r)])
    nu = np.column_stack([rng.normal(3, 1, r), rng.normal(0, 0.5, r), rng.normal(0, 0.02, r)])
    y = d.initial_state(eta, nu, theta)
    probe = np.column_stack([rng.normal(0, 0.05, r), rng.normal(0, 0.05, r), rng.normal(0, 0.002, r)])
    return d, jnp.float64(t), y, probe


CASES = [(3, s) for s in range(6)] + [(5, s) for s in range(100, 103)]


@pytest.fixture(scope="module", params=CASES, ids=[f"r{r}-seed{s}" for r, s in CASES])
def case(request):
    r, seed = request.param
    d, t, y, probe = scenario(r, seed)
    code = jax.tree_util.tree_map(np.asarray, code_side(d, t, y, jnp.asarray(probe)))
    ref = oracle(d, float(t), y, probe)
    return d, code, ref


def assert_close(a, b, rtol=1e-9, floor=0.0, what=""):
    a, b = np.asarray(a, float), np.asarray(b, float)
    err = np.max(np.abs(a - b))
    scale = max(np.max(np.abs(b)), floor)
    assert err <= rtol * scale, f"{what}: max error {err:.3e} vs scale {scale:.3e}\n{a}\n{b}"


def test_scenario_is_informative(case):
    """The random state exercises the terms under test (not all multiplied by ~0)."""
    _, code, ref = case
    assert 0.01 < ref["sigma1"] < 0.99 and 0.01 < ref["sigma2"] < 0.99
    assert 0.01 < ref["beta"] < 0.99
    assert np.abs(ref["l_dot"]).max() > 1e-2 and np.abs(ref["l_ddot"][:, 2]).max() > 1e-5
    assert np.abs(ref["l_dot"][:, 2]).max() > 1e-3  # psi_ci_dot != 0


@pytest.mark.parametrize(
    "key", ["l", "l_dot", "l_ddot", "pd", "pd1", "pd2", "f1", "f1_dot", "f1_ddot", "x0", "z", "q", "alpha", "f2"]
)
def test_signals(case, key):
    _, code, ref = case
    assert_close(code[key], ref[key], floor=1e-12, what=key)


def test_guidance_rates(case):
    _, code, ref = case
    assert_close(code["v_d"], ref["v_d"], what="v_d (3.19)")
    assert_close(code["theta_dot"], ref["theta_dot"], what="theta_dot (3.20)")
    assert_close(code["v_d_dot"], ref["v_d_dot"], what="v_d_dot (Table 3.1)")


def test_f2_dot_and_its_split(case):
    """f_2i_dot of Table 3.1 and the split R(psi_ci)^T S l_i e^T nu_dot + f_3i of (3.59)."""
    _, code, ref = case
    assert_close(ref["f2_dot_split"], ref["f2_dot"], rtol=1e-12, what="oracle self-check (3.59)")
    assert_close(code["f2_dot"], ref["f2_dot"], what="f2_dot")


def test_acceleration_resolution_3_60(case):
    """vessel_law's nu_dot equals the closed form (3.60)/(3.61); the commanded tau reproduces it
    in the plant (no algebraic loop left), and (3.9) holds at that acceleration."""
    d, code, ref = case
    assert_close(code["zeta"], ref["zeta"], floor=1e-12, what="zeta")
    assert_close(code["nu_dot"], ref["nu_dot"], what="nu_dot (3.60)")
    assert_close(code["tau"], ref["tau"], what="tau (3.9)")
    assert_close(code["plant"], code["nu_dot"], rtol=1e-11, what="plant(tau) vs resolved nu_dot")
    assert_close(code["ev"]["derivative"]["nu"], ref["nu_dot"], what="closed loop nu_dot")
    # the inverse (3.61): (I - J)^{-1} = I + J because J^2 = 0
    for J in ref["J"]:
        np.testing.assert_allclose(np.linalg.inv(np.eye(3) - J), np.eye(3) + J, atol=1e-12)


def test_evaluate_signals(case):
    d, code, ref = case
    ev = code["ev"]
    assert_close(ev["z"], ref["z"], floor=1e-12, what="z")
    assert_close(ev["x0"], ref["x0"], what="x0")
    assert_close(ev["theta_dot"], ref["theta_dot"], what="theta_dot")
    assert_close(ev["derivative"]["theta"], ref["theta_dot"], what="theta_dot")
    assert_close(ev["tau"], ref["tau"], what="tau")
    assert_close(ev["tau_command"], ref["tau"], what="tau_command")
    assert_close(ev["sigma1"], ref["sigma1"], what="sigma1")
    assert_close(ev["beta"], ref["beta"], what="beta")
    assert_close(ev["lyapunov"], ref["lyapunov"], what="V (3.44)")
    assert_close(ev["lyapunov_rate_bound"], ref["lyapunov_rate_bound"], what="-sum zeta^T K_d zeta")
    eta = ref["x0"] + ref["f1"]
    nu = ref["zeta"] + ref["f2"]
    eta_dot = np.stack([R(e[2]) @ n for e, n in zip(eta, nu)])  # (2.5a)
    assert_close(ev["derivative"]["eta"], eta_dot, what="eta_dot")
