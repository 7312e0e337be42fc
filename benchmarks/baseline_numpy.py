"""Design 1 written the way a user would without formation_jax: NumPy, with the
hand-written feedforward of Table 3.1 and the acceleration resolution (3.59)-(3.61),
integrated by scipy's solve_ivp one scenario at a time.

It serves twice: as the speed baseline of benchmarks/bench_design1.py, and as an
independent oracle for the whole Design 1 vector field (tests/test_numpy_baseline.py).

Scope: ellipse path, constant formation l_i and constant U_d (the benchmark
scenario), quadratic P_k (3.62), sigma_k(s) = exp(-c s), beta = exp(-c_b s) or 1.
"""

from __future__ import annotations

import numpy as np

S = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
E = np.array([0.0, 0.0, 1.0])


def R(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap(a):
    """Algorithm 1 applied to an error a = psi - psi_d."""
    return a - 2 * np.pi * np.floor((a + np.pi) / (2 * np.pi)) if abs(a) > np.pi else a


class NumpyDesign1:
    def __init__(self, M, DL, Du, Dv, Dr, B, leader, l, U_d, R1, R2, k, Kd, A, P, L1, L2, a_k, b_k,
                 sigma_rate, beta_rate=None, mu_gain=1.0):
        self.M, self.DL, self.Du, self.Dv, self.Dr = (np.asarray(x, float) for x in (M, DL, Du, Dv, Dr))
        self.Minv = np.linalg.inv(self.M)
        self.B, self.leader, self.l = np.asarray(B, float), leader, np.asarray(l, float)
        self.U_d, self.R1, self.R2, self.k = U_d, R1, R2, k
        self.Kd, self.A, self.P = np.asarray(Kd, float), np.asarray(A, float), np.asarray(P, float)
        self.L1, self.L2 = np.asarray(L1, float), np.asarray(L2, float)
        self.Ak = np.diag([a_k, a_k, b_k])
        self.c, self.cb, self.mu_gain = sigma_rate, beta_rate, mu_gain
        self.r, self.p = self.B.shape

    # path and its theta-derivatives (Table 3.1, psi_d^theta and psi_d^theta^2)
    def path(self, th):
        R1, R2, k = self.R1, self.R2, self.k
        s, c = np.sin(k * th), np.cos(k * th)
        x, y = R1 * c, -R2 * s
        x1, y1 = -R1 * k * s, -R2 * k * c
        x2, y2 = -R1 * k**2 * c, R2 * k**2 * s
        x3, y3 = R1 * k**3 * s, R2 * k**3 * c
        n2 = x1**2 + y1**2
        psi = np.arctan2(y1, x1)
        a = y2 * x1 - x2 * y1
        psi1 = a / n2
        psi2 = ((y3 * x1 - x3 * y1) * n2 - 2 * a * (x1 * x2 + y1 * y2)) / n2**2
        pd = np.array([x, y, psi])
        pd1 = np.array([x1, y1, psi1])
        pd2 = np.array([x2, y2, psi2])
        return pd, pd1, pd2, np.sqrt(n2), (x1 * x2 + y1 * y2)

    def rhs(self, t, y):
        r = self.r
        eta = y[: 3 * r].reshape(r, 3)
        nu = y[3 * r : 6 * r].reshape(r, 3)
        th = y[6 * r]
        l = self.l  # constant: l_dot = l_ddot = 0, psi_c_dot = 0
        f1 = np.array([R(eta[i, 2] - l[i, 2]) @ l[i] for i in range(r)])
        f1d = np.array([R(eta[i, 2] - l[i, 2]) @ (S @ l[i] * nu[i, 2]) for i in range(r)])
        x0 = eta - f1
        x0d = np.array([R(eta[i, 2]) @ nu[i] for i in range(r)]) - f1d
        z = self.B.T @ x0
        z[:, 2] = [wrap(a) for a in z[:, 2]]
        zd = self.B.T @ x0d
        pd, pd1, pd2, npd, dot12 = self.path(th)
        q = x0[self.leader] - pd
        q[2] = wrap(q[2])
        zf, zdf = z.reshape(-1), zd.reshape(-1)
        sz = zf @ self.L1 @ zf
        s1 = s2 = np.exp(-self.c * sz)
        ds1 = ds2 = -self.c * s1
        if self.cb is None:
            be, dbe = 1.0, 0.0
        else:
            sq = q @ self.L2 @ q
            be = np.exp(-self.cb * sq)
            dbe = -self.cb * be
        vs = self.U_d / npd
        vs_th = -self.U_d * dot12 / npd**3
        vs_t = 0.0
        mu = self.mu_gain / npd
        v_d = s1 * self.A @ q + s2 * be * pd1 * vs
        thd = s2 * be * vs + 2 * mu * q @ self.P @ pd1
        qd = x0d[self.leader] - pd1 * thd
        v_dd = (
            (self.A * s1 + s2 * np.outer(pd1 * vs, dbe * 2 * q @ self.L2)) @ qd
            + (np.outer(self.A @ q, ds1 * 2 * zf @ self.L1) + np.outer(be * pd1 * vs, ds2 * 2 * zf @ self.L1)) @ zdf
            + s2 * be * (pd2 * vs + pd1 * vs_th) * thd
            + s2 * be * pd1 * vs_t
        )
        gam = z @ self.Ak.T
        force = self.B @ gam
        etad = np.zeros((r, 3))
        nud = np.zeros((r, 3))
        for i in range(r):
            Ri = R(eta[i, 2])
            u, v, rr = nu[i]
            D = self.DL + self.Du * abs(u) + self.Dv * abs(v) + self.Dr * abs(rr)
            p_ = self.M @ nu[i]
            Cm = np.array([[0, 0, -p_[1]], [0, 0, p_[0]], [p_[1], -p_[0], 0]])
            f2 = Ri.T @ (f1d[i] + v_d)
            zeta = nu[i] - f2
            alpha = -Ri.T @ force[i]
            psid = nu[i, 2]
            Rc = R(l[i, 2])
            f3 = S.T @ f2 * psid + Ri.T @ v_dd + Rc.T @ (S @ S @ l[i] * psid**2)  # (3.59), l constant
            X = -Cm @ zeta - D @ zeta + self.M @ f3 - self.Kd[i] @ zeta + alpha
            G = np.outer(Rc.T @ S @ l[i], E)
            nud[i] = (np.eye(3) + G) @ self.Minv @ X  # (3.60), (3.61)
            etad[i] = Ri @ nu[i]
        return np.concatenate([etad.reshape(-1), nud.reshape(-1), [thd]])


def from_design(d, l, U_d, beta_rate):
    """The NumPy baseline with the parameters of a GroupAgreement `d` (same scenario)."""
    v = d.vessels
    return NumpyDesign1(
        M=np.asarray(v.M[0]), DL=np.asarray(v.D_L[0]), Du=np.asarray(v.D_u[0]), Dv=np.asarray(v.D_v[0]),
        Dr=np.asarray(v.D_r[0]), B=np.asarray(d.B), leader=d.leader, l=l, U_d=U_d, R1=float(d.path.R1),
        R2=float(d.path.R2), k=float(d.path.k), Kd=np.asarray(d.K_d), A=np.asarray(d.A), P=np.asarray(d.P),
        L1=np.asarray(d.L1), L2=np.asarray(d.L2), a_k=float(d.potential.a), b_k=float(d.potential.b),
        sigma_rate=float(d.sigma1.rate), beta_rate=beta_rate, mu_gain=float(d.speed.mu_gain),
    )
