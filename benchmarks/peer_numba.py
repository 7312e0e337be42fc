"""The benchmark problem's closed loop (Design 1, Table 3.1, constant formation and U_d,
ellipse path, quadratic P_k, sigma_1 = sigma_2 = exp(-c s), beta = 1) written for a numba
peer: the same equations as benchmarks/baseline_numpy.py (the hand-written feedforward of
Table 3.1 and the acceleration resolution (3.59)-(3.61)), as a numbalsoda right-hand side
with explicit loops, so that LSODA / DOP853 run entirely inside numba.

`make_rhs(design)` returns (cfunc, neq); `check(design, states)` compares the numba
right-hand side with formation_jax's vector field before any timing.
"""

from __future__ import annotations

import numpy as np
from numba import cfunc, njit
from numbalsoda import dop853, lsoda, lsoda_sig


def params_of(d):
    """The parameters of a GroupAgreement `d` (benchmark scope) as plain NumPy arrays."""
    v = d.vessels
    l = np.asarray(d.formation.initial, float)
    if d.formation.times.shape[0] or d.speed.U_d.times.shape[0]:
        raise ValueError("the numba peer covers constant l and U_d only")
    if type(d.beta).__name__ != "One" or float(d.sigma1.rate) != float(d.sigma2.rate):
        raise ValueError("the numba peer covers beta = 1 and sigma_1 = sigma_2")
    if getattr(d, "damping_frame", "body") != "body" or d.faults.items:
        raise ValueError("the numba peer covers the body-frame law without faults")
    mats = {k: np.asarray(getattr(v, k), float) for k in ("M", "D_L", "D_u", "D_v", "D_r")}
    if any(not np.allclose(m, m[:1]) for m in mats.values()):
        raise ValueError("the numba peer covers identical vessels")
    M = mats["M"][0]
    return dict(
        M=M, Minv=np.linalg.inv(M), DL=mats["D_L"][0], Du=mats["D_u"][0], Dv=mats["D_v"][0], Dr=mats["D_r"][0], B=np.asarray(d.B, float), leader=int(d.leader),
        l=l, U=float(d.speed.U_d.initial), mu_gain=float(d.speed.mu_gain), R1=float(d.path.R1), R2=float(d.path.R2),
        k=float(d.path.k), cx=float(d.path.center[0]), cy=float(d.path.center[1]), Kd=np.asarray(d.K_d, float),
        A=np.asarray(d.A, float), P=np.asarray(d.P, float), L1=np.asarray(d.L1, float),
        ak=float(d.potential.a), bk=float(d.potential.b), c=float(d.sigma1.rate),
        b=np.asarray(d.disturbance, float),
    )


def make_rhs(d):
    P_ = params_of(d)
    M, Minv, DL, Du, Dv, Dr = (P_[k] for k in ("M", "Minv", "DL", "Du", "Dv", "Dr"))
    B, leader, L = P_["B"], P_["leader"], P_["l"]
    U, mu_gain, R1, R2, kk, cx, cy = (P_[k] for k in ("U", "mu_gain", "R1", "R2", "k", "cx", "cy"))
    Kd, A, Pm, L1, ak, bk, c, bdist = (P_[k] for k in ("Kd", "A", "P", "L1", "ak", "bk", "c", "b"))
    r, p = B.shape
    neq = 6 * r + 1
    TWO_PI = 2.0 * np.pi

    @njit(inline="always")
    def wrap(a):
        if abs(a) > np.pi:
            return a - TWO_PI * np.floor((a + np.pi) / TWO_PI)
        return a

    @njit
    def field(t, u, du):
        x0 = np.empty((r, 3))
        x0d = np.empty((r, 3))
        f1d = np.empty((r, 3))
        cs = np.empty(r)
        sn = np.empty(r)
        for i in range(r):
            psi, rr = u[3 * i + 2], u[3 * r + 3 * i + 2]
            cs[i], sn[i] = np.cos(psi), np.sin(psi)
            a = psi - L[i, 2]
            ca, sa = np.cos(a), np.sin(a)
            lx, ly, lz = L[i, 0], L[i, 1], L[i, 2]
            f1x, f1y = ca * lx - sa * ly, sa * lx + ca * ly
            # R(a) S l r = R(a) (-l_y, l_x, 0) r
            f1d[i, 0] = (-ca * ly - sa * lx) * rr
            f1d[i, 1] = (-sa * ly + ca * lx) * rr
            f1d[i, 2] = 0.0
            x0[i, 0], x0[i, 1], x0[i, 2] = u[3 * i] - f1x, u[3 * i + 1] - f1y, psi - lz
            nx, ny, nr = u[3 * r + 3 * i], u[3 * r + 3 * i + 1], rr
            x0d[i, 0] = cs[i] * nx - sn[i] * ny - f1d[i, 0]
            x0d[i, 1] = sn[i] * nx + cs[i] * ny - f1d[i, 1]
            x0d[i, 2] = nr
        z = np.zeros((p, 3))
        zd = np.zeros((p, 3))
        for kq in range(p):
            for i in range(r):
                for j in range(3):
                    z[kq, j] += B[i, kq] * x0[i, j]
                    zd[kq, j] += B[i, kq] * x0d[i, j]
            z[kq, 2] = wrap(z[kq, 2])
        th = u[6 * r]
        s, co = np.sin(kk * th), np.cos(kk * th)
        x1, y1 = -R1 * kk * s, -R2 * kk * co
        x2, y2 = -R1 * kk * kk * co, R2 * kk * kk * s
        x3, y3 = R1 * kk**3 * s, R2 * kk**3 * co
        n2 = x1 * x1 + y1 * y1
        aa = y2 * x1 - x2 * y1
        pd0, pd1_, pd2_ = cx + R1 * co, cy - R2 * s, np.arctan2(y1, x1)
        d1 = (x1, y1, aa / n2)
        d2 = (x2, y2, ((y3 * x1 - x3 * y1) * n2 - 2 * aa * (x1 * x2 + y1 * y2)) / (n2 * n2))
        npd = np.sqrt(n2)
        dot12 = x1 * x2 + y1 * y2
        q = np.empty(3)
        q[0] = x0[leader, 0] - pd0
        q[1] = x0[leader, 1] - pd1_
        q[2] = wrap(x0[leader, 2] - pd2_)
        sz = 0.0
        gz = 0.0  # zf^T L1 zdf
        for a_ in range(3 * p):
            for b_ in range(3 * p):
                w = L1[a_, b_]
                if w != 0.0:
                    sz += z[a_ // 3, a_ % 3] * w * z[b_ // 3, b_ % 3]
                    gz += z[a_ // 3, a_ % 3] * w * zd[b_ // 3, b_ % 3]
        s1 = np.exp(-c * sz)
        ds1 = -c * s1
        vs = U / npd
        vs_th = -U * dot12 / (npd * npd * npd)
        mu = mu_gain / npd
        qPp = 0.0
        for a_ in range(3):
            for b_ in range(3):
                qPp += q[a_] * Pm[a_, b_] * d1[b_]
        thd = s1 * vs + 2.0 * mu * qPp
        qd = np.empty(3)
        for j in range(3):
            qd[j] = x0d[leader, j] - d1[j] * thd
        v_d = np.empty(3)
        v_dd = np.empty(3)
        for j in range(3):
            Aq = A[j, 0] * q[0] + A[j, 1] * q[1] + A[j, 2] * q[2]
            Aqd = A[j, 0] * qd[0] + A[j, 1] * qd[1] + A[j, 2] * qd[2]
            v_d[j] = s1 * Aq + s1 * d1[j] * vs
            v_dd[j] = (s1 * Aqd + (Aq + d1[j] * vs) * ds1 * 2.0 * gz
                       + s1 * (d2[j] * vs + d1[j] * vs_th) * thd)
        force = np.zeros((r, 3))
        for i in range(r):
            for kq in range(p):
                force[i, 0] += B[i, kq] * ak * z[kq, 0]
                force[i, 1] += B[i, kq] * ak * z[kq, 1]
                force[i, 2] += B[i, kq] * bk * z[kq, 2]
        for i in range(r):
            ci, si = cs[i], sn[i]
            nu0, nu1, nu2 = u[3 * r + 3 * i], u[3 * r + 3 * i + 1], u[3 * r + 3 * i + 2]
            au, av, ar = abs(nu0), abs(nu1), abs(nu2)
            # f2 = R^T (f1d + v_d); alpha = -R^T force; R^T v_dd
            gx, gy = f1d[i, 0] + v_d[0], f1d[i, 1] + v_d[1]
            f2 = (ci * gx + si * gy, -si * gx + ci * gy, f1d[i, 2] + v_d[2])
            zeta = (nu0 - f2[0], nu1 - f2[1], nu2 - f2[2])
            al = (-(ci * force[i, 0] + si * force[i, 1]), -(-si * force[i, 0] + ci * force[i, 1]), -force[i, 2])
            Rv = (ci * v_dd[0] + si * v_dd[1], -si * v_dd[0] + ci * v_dd[1], v_dd[2])
            # Rc^T S S l r^2 with S S l = (-l_x, -l_y, 0); Rc = R(l_psi)
            cl, sl = np.cos(L[i, 2]), np.sin(L[i, 2])
            ssx, ssy = -L[i, 0], -L[i, 1]
            f3 = (f2[1] * nu2 + Rv[0] + (cl * ssx + sl * ssy) * nu2 * nu2,
                  -f2[0] * nu2 + Rv[1] + (-sl * ssx + cl * ssy) * nu2 * nu2,
                  Rv[2])
            p0 = M[0, 0] * nu0 + M[0, 1] * nu1 + M[0, 2] * nu2
            p1 = M[1, 0] * nu0 + M[1, 1] * nu1 + M[1, 2] * nu2
            Cz = (-p1 * zeta[2], p0 * zeta[2], p1 * zeta[0] - p0 * zeta[1])
            X = np.empty(3)
            for j in range(3):
                Dz = 0.0
                Mf = 0.0
                Kz = 0.0
                for m in range(3):
                    Dz += (DL[j, m] + Du[j, m] * au + Dv[j, m] * av + Dr[j, m] * ar) * zeta[m]
                    Mf += M[j, m] * f3[m]
                    Kz += Kd[i, j, m] * zeta[m]
                X[j] = -Cz[j] - Dz + Mf - Kz + al[j]
            # (I + G) Minv X with G = outer(Rc^T S l, e_3), Rc^T S l = R(-l_psi) (-l_y, l_x, 0)
            gx_ = cl * (-L[i, 1]) + sl * L[i, 0]
            gy_ = -sl * (-L[i, 1]) + cl * L[i, 0]
            w0 = Minv[0, 0] * X[0] + Minv[0, 1] * X[1] + Minv[0, 2] * X[2]
            w1 = Minv[1, 0] * X[0] + Minv[1, 1] * X[1] + Minv[1, 2] * X[2]
            w2 = Minv[2, 0] * X[0] + Minv[2, 1] * X[1] + Minv[2, 2] * X[2]
            du[3 * r + 3 * i] = w0 + gx_ * w2
            du[3 * r + 3 * i + 1] = w1 + gy_ * w2
            du[3 * r + 3 * i + 2] = w2
            du[3 * i] = ci * nu0 - si * nu1
            du[3 * i + 1] = si * nu0 + ci * nu1
            du[3 * i + 2] = nu2
        du[6 * r] = thd

    @cfunc(lsoda_sig)
    def rhs(t, u, du, data):
        uu = np.empty(neq)
        for j in range(neq):
            uu[j] = u[j]
        dd = np.empty(neq)
        field(t, uu, dd)
        for j in range(neq):
            du[j] = dd[j]
        data[0] += 1.0  # evaluation counter

    if np.any(bdist != 0):
        raise ValueError("the numba peer covers b = 0")
    return rhs, field, neq


def flat(y):
    """formation_jax state dict (eta, nu, theta), any leading batch axis -> (..., 6r+1)."""
    eta, nu, th = np.asarray(y["eta"]), np.asarray(y["nu"]), np.asarray(y["theta"])
    lead = eta.shape[:-2]
    return np.concatenate([eta.reshape(lead + (-1,)), nu.reshape(lead + (-1,)), th.reshape(lead + (1,))], axis=-1)


def make_batch_runner(method):
    """A numba loop over starts calling numbalsoda's `method` (lsoda or dop853) per start."""
    solver = {"lsoda": lsoda, "dop853": dop853}[method]

    @njit
    def run(funcptr, U0, t_eval, rtol, atol, data):
        n, neq = U0.shape
        out = np.empty((n, neq))
        ok = np.empty(n, dtype=np.bool_)
        for i in range(n):
            usol, success = solver(funcptr, U0[i], t_eval, data=data, rtol=rtol, atol=atol, mxstep=1_000_000)
            out[i] = usol[-1]
            ok[i] = success
        return out, ok

    return run
