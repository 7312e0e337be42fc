"""Design 3: the hand-written feedforward of Table 3.3 and Appendix C.6 as oracles
against the autodiff implementation, block by block, at random states.

Findings recorded here (and in the closing note):

* (C.10) f_zeta3^theta is printed as
      k sigma_2 psi_los^theta + psi_los^{p,theta} f_p + psi_los^{theta,p} f_theta + psi_los^theta f_theta^zeta
  The last two terms are typos: psi_los^{theta,p} is a 1x2 row and f_theta^zeta a 1x3 row,
  so the sum is not even a scalar. Differentiating (3.154) in theta gives
      ... + psi_los^{theta^2} f_theta + psi_los^theta f_theta^theta
  -- exactly the two quantities the appendix defines right after (C.10) and uses nowhere
  else. With this correction the oracle matches autodiff.
* (C.17) alpha_i^eta_bar is printed with eta_di^{zeta,t} (= R(zeta_3) S l_i_dot h_3^T) in front
  of f_zeta^eta_bar; the derivative of (3.158) has eta_di^zeta there. With the printed form
  alpha^eta_bar misses the whole dependence of f_zeta on eta_bar (through sigma_1, sigma_2)
  whenever l_i_dot = 0: the test shows the printed form is wrong and the corrected one matches.
* Harmless notational slips: psi_los^theta(p_zeta, t) in (C.10) for (p_zeta, theta); R(psi_d)
  for R_2D(psi_d) in e^{theta^2}.
* Everything else (Table 3.3: psi_d^theta, e^theta, psi_los^p, psi_los^theta, eta_di^zeta;
  (C.2)-(C.9), (C.11)-(C.16), (C.18)-(C.20), and V_3^zeta (3.167)) agrees with autodiff
  to round-off.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers_design3 import FORMATION_D31, design3

from formation_jax.activation import Exponential
from formation_jax.designs.los_maneuvering import desired_pose
from formation_jax.kinematics import S, angle_error, rotation, rotation2

S2 = jnp.array([[0.0, -1.0], [1.0, 0.0]])
h1, h2, h3 = jnp.eye(3)
I23 = jnp.eye(3)[:2]

# a formation change in progress at t = 30 s and a speed change in progress, so that
# l_dot, l_ddot and U_d_dot are nonzero in the alpha^t / alpha^zeta blocks
T_EVAL = 30.0


def make_design():
    d = design3(
        formation=FORMATION_D31,
        formation_changes=[(20.0, FORMATION_D31 * 0.5 + np.array([[10.0, 0, 0.1], [0, 0, 0], [-5.0, 0, -0.2]]), 0.1)],
    )
    from formation_jax import schedules

    return eqx.tree_at(
        lambda m: (m.sigma1, m.sigma2, m.U_d),
        d,
        (Exponential(0.05), Exponential(0.08, 0.01), schedules.steps(3.0, [(25.0, 5.0, 0.2)], order=2)),
    )


def random_states(d, n, seed):
    rng = np.random.default_rng(seed)
    out = []
    l = np.asarray(d.formation(T_EVAL))
    for _ in range(n):
        zeta = np.array([rng.uniform(-300, 300), rng.uniform(-300, 300), rng.uniform(-np.pi, np.pi)])
        eta = np.stack([np.asarray(desired_pose(jnp.asarray(zeta), jnp.asarray(l[i]))) for i in range(3)])
        eta = eta + rng.normal(size=(3, 3)) * np.array([3.0, 3.0, 0.08])
        nu = rng.normal(size=(3, 3)) * np.array([1.0, 0.3, 0.01])
        theta = rng.uniform(0.0, 800.0)
        out.append(tuple(jnp.asarray(a) for a in (zeta, eta, nu, theta)))
    return out


# ----------------------------------------------------------------- the oracle
class Oracle:
    """Table 3.3 and Appendix C.6 written out by hand for the sine path of Sec. 3.4.6."""

    def __init__(self, d, t):
        self.d = d
        self.t = t
        A, lam = d.path.amplitude, 2 * jnp.pi / d.path.wavelength
        self.x0, self.y0 = d.path.offset
        self.A, self.lam = A, lam
        l_fn = d.formation
        self.l = l_fn(t)
        self.l_dot = l_fn.derivative(t, 1)
        self.l_ddot = l_fn.derivative(t, 2)
        self.U = d.U_d(t)
        self.U_dot = d.U_d.derivative(t, 1)

    # path data in closed form: x_d = x0 + A sin(lam theta), y_d = y0 + theta
    def pd(self, th):
        return jnp.array([self.x0 + self.A * jnp.sin(self.lam * th), self.y0 + th])

    def pd1(self, th):
        return jnp.array([self.A * self.lam * jnp.cos(self.lam * th), 1.0])

    def pd2(self, th):
        return jnp.array([-self.A * self.lam**2 * jnp.sin(self.lam * th), 0.0])

    def pd3(self, th):
        return jnp.array([-self.A * self.lam**3 * jnp.cos(self.lam * th), 0.0])

    def psi_d(self, th):
        x1, y1 = self.pd1(th)
        return jnp.arctan2(y1, x1)

    def psi_d1(self, th):  # Table 3.3
        (x1, y1), (x2, y2) = self.pd1(th), self.pd2(th)
        return (y2 * x1 - x2 * y1) / (x1**2 + y1**2)

    def psi_d2(self, th):  # quotient rule on psi_d^theta (not printed in the thesis)
        (x1, y1), (x2, y2), (x3, y3) = self.pd1(th), self.pd2(th), self.pd3(th)
        N, D = y2 * x1 - x2 * y1, x1**2 + y1**2
        Np, Dp = y3 * x1 - x3 * y1, 2 * (x1 * x2 + y1 * y2)
        return (Np * D - N * Dp) / D**2

    def e(self, p, th):  # Table 3.3
        return jnp.array([0.0, 1.0]) @ rotation2(self.psi_d(th)).T @ (p - self.pd(th))

    def s(self, p, th):
        return jnp.array([1.0, 0.0]) @ rotation2(self.psi_d(th)).T @ (p - self.pd(th))

    def e1(self, p, th):  # e^theta, Table 3.3
        R = rotation2(self.psi_d(th))
        return jnp.array([0.0, 1.0]) @ (S2.T @ R.T @ (p - self.pd(th)) * self.psi_d1(th) - R.T @ self.pd1(th))

    def e2(self, p, th):  # e^{theta^2}, after (C.10)
        R = rotation2(self.psi_d(th))
        q = p - self.pd(th)
        inner = S2.T @ R.T @ q * self.psi_d1(th) - R.T @ self.pd1(th)
        return jnp.array([0.0, 1.0]) @ (
            self.psi_d2(th) * S2.T @ R.T @ q
            + self.psi_d1(th) * S2.T @ inner
            - S2.T @ R.T @ self.pd1(th) * self.psi_d1(th)
            - R.T @ self.pd2(th)
        )

    def sc(self, th):
        psi = self.psi_d(th)
        return jnp.sin(psi), jnp.cos(psi)

    def psi_los(self, p, th):  # (3.128)
        return self.psi_d(th) + jnp.arctan(-self.e(p, th) / self.d.Delta)

    def psi_p(self, p, th):  # Table 3.3
        si, co = self.sc(th)
        e, D = self.e(p, th), self.d.Delta
        return D / (e**2 + D**2) * jnp.array([si, -co])

    def psi_th(self, p, th):  # Table 3.3
        e, D = self.e(p, th), self.d.Delta
        return self.psi_d1(th) - D / (e**2 + D**2) * self.e1(p, th)

    def psi_px(self, p, th):  # C.6, psi_los^{p,x}
        si, co = self.sc(th)
        e, D = self.e(p, th), self.d.Delta
        return 2 * e * si * D / (e**2 + D**2) ** 2 * jnp.array([si, -co])

    def psi_py(self, p, th):  # C.6, psi_los^{p,y}
        si, co = self.sc(th)
        e, D = self.e(p, th), self.d.Delta
        return 2 * e * co * D / (e**2 + D**2) ** 2 * jnp.array([-si, co])

    def psi_thp(self, p, th):  # C.6, psi_los^{theta,p} = psi_los^{p,theta}
        si, co = self.sc(th)
        e, D = self.e(p, th), self.d.Delta
        return 2 * D * e / (e**2 + D**2) ** 2 * self.e1(p, th) * jnp.array([-si, co]) + D / (
            e**2 + D**2
        ) * jnp.array([co, si]) * self.psi_d1(th)

    def psi_thth(self, p, th):  # C.6, psi_los^{theta^2}
        e, D = self.e(p, th), self.d.Delta
        return (
            self.psi_d2(th)
            + 2 * D * e / (e**2 + D**2) ** 2 * self.e1(p, th) ** 2
            - D / (e**2 + D**2) * self.e2(p, th)
        )

    # ---------------------------------------------------------- shared terms
    def setup(self, zeta, eta, th):
        d = self.d
        self.zeta, self.eta, self.th = zeta, eta, th
        self.p = zeta[:2]
        self.Rz = rotation(zeta[2])
        self.eta_d = jnp.stack([zeta + self.Rz @ self.l[i] for i in range(3)])
        z1 = eta - self.eta_d
        self.z1 = z1.at[:, 2].set(angle_error(eta[:, 2], self.eta_d[:, 2]))
        zf = self.z1.reshape(-1)
        self.sL = zf @ d.L @ zf
        s1f, s2f = d.sigma1, d.sigma2
        self.s1, self.s2 = s1f(self.sL), s2f(self.sL)
        self.ds1 = -(1 - s1f.floor) * s1f.rate * jnp.exp(-s1f.rate * self.sL)
        self.ds2 = -(1 - s2f.floor) * s2f.rate * jnp.exp(-s2f.rate * self.sL)
        # eta_di^zeta (Table 3.3), stacked to eta_bar_d^zeta (3r x 3); eta_bar_d^t
        self.Ed = [jnp.eye(3) + jnp.outer(self.Rz @ S @ self.l[i], h3) for i in range(3)]
        self.Ed_bar = jnp.concatenate(self.Ed, axis=0)
        self.Et_bar = jnp.concatenate([self.Rz @ self.l_dot[i] for i in range(3)])
        self.zLEd = zf @ d.L @ self.Ed_bar  # z1^T L eta_bar_d^zeta (1x3)
        self.zLEt = zf @ d.L @ self.Et_bar  # z1^T L eta_bar_d^t (scalar)
        self.zL = zf @ d.L  # z1^T L I_3r (1x3r)
        p, e, D, U = self.p, self.e(self.p, th), d.Delta, self.U
        self.cs = jnp.array([jnp.cos(zeta[2]), jnp.sin(zeta[2])])
        self.nsc = jnp.array([-jnp.sin(zeta[2]), jnp.cos(zeta[2])])
        self.f_p = self.cs * U * self.s1  # (3.153)
        self.norm1 = jnp.linalg.norm(self.pd1(th))
        self.f_th = D / jnp.sqrt(D**2 + e**2) * U * self.s1 / self.norm1 + d.mu_theta * self.pd1(th) @ (
            p - self.pd(th)
        ) / self.norm1  # (3.151)
        self.zt = angle_error(zeta[2], self.psi_los(p, th))
        self.f_z3 = (
            -d.k_zeta3 * self.s2 * self.zt + self.psi_p(p, th) @ self.f_p + self.psi_th(p, th) * self.f_th
        )  # (3.154)
        self.f_zeta = jnp.concatenate([self.f_p, self.f_z3[None]])
        return self

    def alpha(self):  # (3.158)
        d = self.d
        return jnp.stack(
            [
                rotation(self.eta[i, 2]).T
                @ (self.Ed[i] @ self.f_zeta + self.Rz @ self.l_dot[i] + d.A1[i] @ self.z1[i])
                for i in range(3)
            ]
        )

    # ------------------------------------------------------------- alpha^zeta
    def f_p_zeta(self):  # (C.6)
        return jnp.outer(self.nsc, h3) * self.U * self.s1 - 2 * jnp.outer(self.cs, self.zLEd) * self.U * self.ds1

    def f_th_zeta(self):  # f_theta^zeta after (C.7)
        d, p, th = self.d, self.p, self.th
        e, D = self.e(p, th), d.Delta
        si, co = self.sc(th)
        return (
            -D * e * self.U * self.s1 / ((e**2 + D**2) ** 1.5 * self.norm1) * jnp.array([-si, co, 0.0])
            - 2 * D * self.U / (self.norm1 * jnp.sqrt(D**2 + e**2)) * self.ds1 * self.zLEd
            + d.mu_theta * self.pd1(th) / self.norm1 @ I23
        )

    def f_z3_zeta(self):  # (C.7)
        d, p, th = self.d, self.p, self.th
        k = d.k_zeta3
        return (
            2 * k * self.zt * self.ds2 * self.zLEd
            - k * self.s2 * (h3 - self.psi_p(p, th) @ I23)
            + self.psi_p(p, th) @ self.f_p_zeta()
            + (self.psi_px(p, th) @ self.f_p) * h1
            + (self.psi_py(p, th) @ self.f_p) * h2
            + self.psi_thp(p, th) @ I23 * self.f_th
            + self.psi_th(p, th) * self.f_th_zeta()
        )

    def f_zeta_zeta(self):  # (C.5)
        return jnp.concatenate([self.f_p_zeta(), self.f_z3_zeta()[None]], axis=0)

    def alpha_zeta(self):  # (C.2)-(C.4)
        d, Rz = self.d, self.Rz
        Fz = self.f_zeta_zeta()
        out = []
        for i in range(3):
            E_zz3 = jnp.outer(Rz @ S @ S @ self.l[i], h3)  # (C.4)
            E_tz = jnp.outer(Rz @ S @ self.l_dot[i], h3)  # (C.3)
            out.append(
                rotation(self.eta[i, 2]).T
                @ (self.Ed[i] @ Fz + jnp.outer(E_zz3 @ self.f_zeta, h3) + E_tz - d.A1[i] @ self.Ed[i])
            )
        return jnp.stack(out)

    # ------------------------------------------------------------ alpha^theta
    def f_th_th(self):  # f_theta^theta after (C.10)
        d, p, th = self.d, self.p, self.th
        e, D = self.e(p, th), d.Delta
        (x1, y1), (x2, y2) = self.pd1(th), self.pd2(th)
        si, co = self.sc(th)
        return (
            -D * e * self.U * self.s1 / ((e**2 + D**2) ** 1.5 * self.norm1) * self.e1(p, th)
            - D * self.U * self.s1 * (x1 * x2 + y1 * y2) / (jnp.sqrt(D**2 + e**2) * (x1**2 + y1**2) ** 1.5)
            + d.mu_theta * self.psi_d1(th) * jnp.array([-si, co]) @ (p - self.pd(th))
            - d.mu_theta * jnp.array([co, si]) @ self.pd1(th)
        )

    def f_z3_th(self):  # (C.10) with its two typos corrected (see module docstring)
        d, p, th = self.d, self.p, self.th
        return (
            d.k_zeta3 * self.s2 * self.psi_th(p, th)
            + self.psi_thp(p, th) @ self.f_p  # psi_los^{p,theta} = psi_los^{theta,p}
            + self.psi_thth(p, th) * self.f_th  # printed: psi_los^{theta,p} f_theta
            + self.psi_th(p, th) * self.f_th_th()  # printed: psi_los^theta f_theta^zeta
        )

    def alpha_theta(self):  # (C.8), (C.9)
        f = jnp.array([0.0, 0.0, 1.0]) * self.f_z3_th()
        return jnp.stack([rotation(self.eta[i, 2]).T @ self.Ed[i] @ f for i in range(3)])

    # ---------------------------------------------------------------- alpha^t
    def f_p_t(self):  # (C.15)
        return self.cs * self.U_dot * self.s1 - 2 * self.cs * self.U * self.ds1 * self.zLEt

    def f_th_t(self):  # f_theta^t after (C.16)
        e, D = self.e(self.p, self.th), self.d.Delta
        return D / (self.norm1 * jnp.sqrt(e**2 + D**2)) * (
            self.U_dot * self.s1 - 2 * self.U * self.ds1 * self.zLEt
        )

    def f_z3_t(self):  # (C.16)
        p, th = self.p, self.th
        return (
            2 * self.d.k_zeta3 * self.zt * self.ds2 * self.zLEt
            + self.psi_p(p, th) @ self.f_p_t()
            + self.psi_th(p, th) * self.f_th_t()
        )

    def alpha_t(self):  # (C.11)-(C.14)
        d, Rz = self.d, self.Rz
        ft = jnp.concatenate([self.f_p_t(), self.f_z3_t()[None]])
        out = []
        for i in range(3):
            E_zt = jnp.outer(Rz @ S @ self.l_dot[i], h3)  # (C.13) = (C.3)
            out.append(
                rotation(self.eta[i, 2]).T
                @ (E_zt @ self.f_zeta + self.Ed[i] @ ft + Rz @ self.l_ddot[i] - d.A1[i] @ (Rz @ self.l_dot[i]))
            )
        return jnp.stack(out)

    # ------------------------------------------------------------ alpha^eta_bar
    def f_zeta_eta(self):  # (C.18)-(C.20)
        d, p, th = self.d, self.p, self.th
        e, D = self.e(p, th), d.Delta
        fp = 2 * jnp.outer(self.cs, self.zL) * self.U * self.ds1  # (C.19)
        fth = 2 * D * self.U / (self.norm1 * jnp.sqrt(e**2 + D**2)) * self.ds1 * self.zL
        fz3 = -2 * d.k_zeta3 * self.zt * self.ds2 * self.zL + self.psi_p(p, th) @ fp + self.psi_th(p, th) * fth
        return jnp.concatenate([fp, fz3[None]], axis=0)  # (3, 3r)

    def alpha_eta(self, as_printed=False):  # (C.17)
        d = self.d
        Fe = self.f_zeta_eta()
        al = self.alpha()
        out = []
        for i in range(3):
            H = jnp.zeros((3, 9)).at[:, 3 * i : 3 * i + 3].set(jnp.eye(3))
            Ri = rotation(self.eta[i, 2])
            front = jnp.outer(self.Rz @ S @ self.l_dot[i], h3) if as_printed else self.Ed[i]
            out.append(Ri.T @ front @ Fe + (jnp.outer(S.T @ al[i], h3) + Ri.T @ d.A1[i]) @ H)
        return jnp.stack(out)  # (r, 3, 3r)

    # ---------------------------------------------------------------- V_3^zeta
    def V3_zeta(self, nu):  # (3.167)
        d = self.d
        z2 = nu - self.alpha()
        az = self.alpha_zeta()
        g = sum(-2 * self.z1[i] @ d.P1[i] @ self.Ed[i] - 2 * z2[i] @ d.vessels.M[i] @ az[i] for i in range(3))
        return g + d.rho * self.zt * (h3 - self.psi_p(self.p, self.th) @ I23)


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def setup():
    d = make_design()
    states = random_states(d, 6, seed=31)
    xi = jnp.zeros((3, 3))
    t = jnp.asarray(T_EVAL)

    @eqx.filter_jit
    def auto(d, zeta, eta, nu, theta):
        a = lambda zz, ee, th, tt: d.alpha(zz, ee, th, tt, xi)
        fr = d.frame_terms(zeta, eta, theta, t, xi)
        return {
            "alpha": a(zeta, eta, theta, t),
            "alpha_zeta": jax.jacfwd(a, 0)(zeta, eta, theta, t),
            "alpha_eta": jax.jacfwd(a, 1)(zeta, eta, theta, t).reshape(3, 3, 9),
            "alpha_theta": jax.jacfwd(a, 2)(zeta, eta, theta, t),
            "alpha_t": jax.jacfwd(a, 3)(zeta, eta, theta, t),
            "V3_zeta": d.V3_gradient(zeta, eta, nu, theta, t, xi),
            "f_zeta": fr.f_zeta,
            "f_theta": fr.f_theta,
            "psi_los": fr.psi_los,
            "psi_p": jax.grad(d.psi_los, 0)(zeta[:2], theta),
            "psi_th": jax.grad(d.psi_los, 1)(zeta[:2], theta),
            "cross_track": fr.cross_track,
            "along_track": fr.along_track,
            "e_theta": jax.grad(lambda th: d.path_frame(zeta[:2], th)[1])(theta),
            "psi_d_theta": jax.grad(d.path.heading)(theta),
            "psi_pp": jax.hessian(d.psi_los, 0)(zeta[:2], theta),
            "psi_thp": jax.jacfwd(jax.grad(d.psi_los, 1), 0)(zeta[:2], theta),
            "psi_thth": jax.grad(jax.grad(d.psi_los, 1), 1)(zeta[:2], theta),
        }

    autos = [auto(d, zeta, eta, nu, theta) for zeta, eta, nu, theta in states]
    oracles = [Oracle(d, t).setup(zeta, eta, theta) for zeta, eta, nu, theta in states]
    return d, states, autos, oracles


def close(a, b, rtol=1e-8, atol=1e-12):
    a, b = np.asarray(a), np.asarray(b)
    scale = max(np.max(np.abs(b)), 1e-300)
    np.testing.assert_allclose(a, b, rtol=rtol, atol=atol + rtol * scale)


def test_states_exercise_the_activation_functions(setup):
    # the random states are near the formation so that sigma_1, sigma_2 and their
    # derivatives are not negligible: the sigma' terms of C.6 are really tested
    _, _, _, oracles = setup
    s1 = np.array([float(o.s1) for o in oracles])
    assert np.all(s1 > 1e-4) and np.all(s1 < 0.999)
    assert all(abs(float(o.U_dot)) > 1e-3 for o in oracles)
    assert all(np.max(np.abs(np.asarray(o.l_ddot))) > 1e-4 for o in oracles)


def test_table33_path_and_los_terms(setup):
    _, states, autos, oracles = setup
    for (zeta, *_), a, o in zip(states, autos, oracles):
        p, th = zeta[:2], states[0][3] * 0 + o.th
        close(a["psi_d_theta"], o.psi_d1(th))
        close(a["cross_track"], o.e(p, th))
        close(a["along_track"], o.s(p, th))
        close(a["e_theta"], o.e1(p, th))
        close(a["psi_los"], o.psi_los(p, th))
        close(a["psi_p"], o.psi_p(p, th))
        close(a["psi_th"], o.psi_th(p, th))
        close(a["psi_pp"][0], o.psi_px(p, th))  # psi_los^{p,x}
        close(a["psi_pp"][1], o.psi_py(p, th))  # psi_los^{p,y}
        close(a["psi_thp"], o.psi_thp(p, th))
        close(a["psi_thth"], o.psi_thth(p, th))


def test_frame_dynamics_3151_3154(setup):
    _, _, autos, oracles = setup
    for a, o in zip(autos, oracles):
        close(a["f_zeta"], o.f_zeta)
        close(a["f_theta"], o.f_th)
        close(a["alpha"], o.alpha())


def test_alpha_zeta_C2(setup):
    _, _, autos, oracles = setup
    for a, o in zip(autos, oracles):
        close(a["alpha_zeta"], o.alpha_zeta())


def test_alpha_theta_C8_with_C10_corrected(setup):
    _, _, autos, oracles = setup
    for a, o in zip(autos, oracles):
        close(a["alpha_theta"], o.alpha_theta())


def test_C10_as_printed_is_not_a_scalar():
    # psi_los^{theta,p} f_theta is 1x2 and psi_los^theta f_theta^zeta is 1x3: the printed
    # (C.10) cannot be evaluated; the corrected terms psi^{theta^2}, f_theta^theta are scalars.
    d = make_design()
    zeta, eta, nu, theta = random_states(d, 1, seed=5)[0]
    o = Oracle(d, jnp.asarray(T_EVAL)).setup(zeta, eta, theta)
    assert o.psi_thp(o.p, theta).shape == (2,)
    assert o.f_th_zeta().shape == (3,)
    assert np.shape(o.psi_thth(o.p, theta)) == () and np.shape(o.f_th_th()) == ()


def test_alpha_t_C11(setup):
    _, _, autos, oracles = setup
    for a, o in zip(autos, oracles):
        close(a["alpha_t"], o.alpha_t())


def test_alpha_eta_C17_corrected_and_printed_typo(setup):
    _, _, autos, oracles = setup
    for a, o in zip(autos, oracles):
        close(a["alpha_eta"], o.alpha_eta())
        printed = np.asarray(o.alpha_eta(as_printed=True))
        err = np.max(np.abs(printed - np.asarray(a["alpha_eta"])))
        assert err > 1e-6 * np.max(np.abs(np.asarray(a["alpha_eta"])))  # the printed (C.17) is wrong


def test_V3_zeta_3167(setup):
    _, states, autos, oracles = setup
    for (zeta, eta, nu, theta), a, o in zip(states, autos, oracles):
        close(a["V3_zeta"], o.V3_zeta(nu), rtol=1e-7)


def test_delta_3162_from_the_blocks():
    """delta_i (jvp in the closed loop) = alpha^zeta f_zeta + alpha^theta f_theta + alpha^eta R nu + alpha^t."""
    d = make_design()
    zeta, eta, nu, theta = random_states(d, 1, seed=11)[0]
    t = jnp.asarray(T_EVAL)
    o = Oracle(d, t).setup(zeta, eta, theta)
    y = {"eta": eta, "nu": nu, "theta": theta, "zeta": zeta, "omega_zeta": jnp.zeros(3)}
    out = eqx.filter_jit(lambda d, y: d.evaluate(t, y))(d, y)
    Rnu = jnp.concatenate([rotation(eta[i, 2]) @ nu[i] for i in range(3)])
    delta = (
        o.alpha_zeta() @ o.f_zeta
        + o.alpha_theta() * o.f_th
        + jnp.einsum("rij,j->ri", o.alpha_eta(), Rnu)
        + o.alpha_t()
    )
    # recover delta from the control law (3.164): M delta = tau + R^T P z1 + K z2 - (D + C) alpha
    tau, z1, z2, al = out["tau"], out["z1"], out["z2"], out["alpha"]
    md = []
    for i in range(3):
        v = jax.tree_util.tree_map(lambda a, i=i: a[i], d.vessels)
        rhs = tau[i] + rotation(eta[i, 2]).T @ d.P1[i] @ z1[i] + d.K_d[i] @ z2[i]
        rhs = rhs - (v.damping(nu[i]) + v.coriolis(nu[i])) @ al[i]
        md.append(jnp.linalg.solve(v.M, rhs))
    close(jnp.stack(md), delta, rtol=1e-7)


def test_jit_vmap_grad_and_finite_jacobian_with_heading_filter():
    """The design is pure: vmap over states, grad in a gain; and the Jacobian used by the
    implicit solver stays finite with the (3.188) filter where the direction of v_di* is
    undefined (sigma_1 underflows to 0 at the D3-2 initial state, vessel 2 sits at the FRP)."""
    from helpers_design3 import case2
    from jax.flatten_util import ravel_pytree

    d = make_design()
    states = random_states(d, 3, seed=3)
    ys = {
        "eta": jnp.stack([s[1] for s in states]),
        "nu": jnp.stack([s[2] for s in states]),
        "theta": jnp.stack([s[3] for s in states]),
        "zeta": jnp.stack([s[0] for s in states]),
        "omega_zeta": jnp.zeros((3, 3)),
    }
    batched = eqx.filter_jit(jax.vmap(lambda y: d.vector_field(T_EVAL, y)))(ys)
    one = eqx.filter_jit(lambda y: d.vector_field(T_EVAL, y))(jax.tree_util.tree_map(lambda a: a[1], ys))
    for k in one:
        np.testing.assert_allclose(np.asarray(batched[k][1]), np.asarray(one[k]), rtol=1e-12, atol=1e-12)
    y1 = jax.tree_util.tree_map(lambda a: a[0], ys)
    g = eqx.filter_jit(
        jax.grad(lambda Kd: eqx.tree_at(lambda m: m.K_d, d, Kd).evaluate(T_EVAL, y1)["tau"].sum())
    )(d.K_d)
    assert np.all(np.isfinite(np.asarray(g))) and np.any(np.asarray(g) != 0)

    d2, y2 = case2()
    x, unravel = ravel_pytree(y2)
    Jac = eqx.filter_jit(lambda d2, x: jax.jacfwd(lambda z: ravel_pytree(d2.vector_field(0.0, unravel(z)))[0])(x))(
        d2, x
    )
    assert Jac.shape == (34, 34)
    assert np.all(np.isfinite(np.asarray(Jac)))
