"""Design 3: generic maneuvering design using a LOS approach (thesis Sec. 3.4, Table 3.3).

State (a dict of arrays):

    eta (r, 3), nu (r, 3)    the vessels
    theta ()                 path variable, (3.150)-(3.151)
    zeta (3,)                explicit formation reference point (FRP) of F, (3.132)
    omega_zeta (3,)          filtered gradient, (3.168)
    psi_c (r, 3)             only with `relative_heading`: the third-order reference
                             filter of (3.188), (psi_ci, psi_ci_dot, psi_ci_ddot)

The closed loop (Table 3.3):

    eta_di(zeta, t) = zeta + R(zeta_3) l_i(t)                                  (3.134)
    z_1i = eta_i - eta_di,  orientation by Algorithm 1                          (3.155), Sec. 3.4.5.1
    |z_1|_L^2 = z_1^T L z_1                                                     (3.148)
    s, e = R_2D(psi_d)^T (p_zeta - p_d(theta))                                  (3.125)
    psi_los = psi_d(theta) + atan(-e / Delta)                                   (3.128)
    f_theta = Delta / sqrt(Delta^2 + e^2) U_d sigma_1 / |p_d^theta| + mu_theta s  (3.151)
    f_p = (cos zeta_3, sin zeta_3) U_d sigma_1                                  (3.153)
    f_zeta3 = -k sigma_2 (zeta_3 - psi_los) + psi_los^p f_p + psi_los^theta f_theta  (3.154)
    zeta_dot = f_zeta - omega_zeta,  theta_dot = f_theta                        (3.149), (3.150)
    alpha_i = R(psi_i)^T (eta_di^zeta f_zeta + eta_di^t + A_1i z_1i)            (3.158)
    delta_i = alpha_i^zeta f_zeta + alpha_i^theta f_theta + alpha_i^eta R nu + alpha_i^t  (3.162)
    z_2i = nu_i - alpha_i                                                       (3.156)
    tau_i = -R(psi_i)^T P_1i z_1i - K_di z_2i + (D_i + C_i) alpha_i + M_i delta_i  (3.164)
    V_3 = sum z_1i^T P_1i z_1i + z_2i^T M_i z_2i + rho/2 zeta3_tilde^2           (3.157), (3.163), (3.166)
    omega_zeta_dot = -A_zeta omega_zeta + A_zeta mu_zeta V_3^zeta^T              (3.167), (3.168)

Every partial derivative of Appendix C.6 (alpha^zeta, alpha^theta, alpha^t,
alpha^eta_bar), psi_los^p, psi_los^theta and the gradient V_3^zeta come from
autodiff (forward mode; V_3^zeta by reverse mode): eta_di^zeta f_zeta + eta_di^t is one jvp of (3.134);
psi_los^p f_p + psi_los^theta f_theta is one jvp of (3.128); delta_i is the rate
of alpha along (f_zeta, R nu, f_theta, 1) -- note f_zeta, not zeta_dot: the
omega_zeta part of alpha_dot (3.161) is what the gradient law cancels; V_3^zeta
is the gradient of V_3 in zeta. alpha is linearized once: delta is that linearization
applied to the trajectory's direction, V_3^zeta its transpose applied to V_3's gradient
in (alpha, z_1, zeta3_tilde) (`backstepping`).
The hand-written Appendix C.6 formulas are test oracles
(tests/test_design3_oracles.py), where two typos of the appendix are recorded.

For speed (benchmarks/RESULTS.md, "Design 3's closed loop written elementwise") the
small algebra is elementwise as in Design 1 (`kinematics.rotate`, `linalg3`: no 3x3
rotation matrices, the law (3.164) for all vessels at once, zeros of gains known at
trace time skipped, |z_1|_L^2 of a block-diagonal L without a dot op).

Nothing in alpha depends on nu, so unlike Design 1 there is no algebraic loop.

Relative headings (Sec. 3.4.5.2, (3.184)-(3.188)), optional (`relative_heading`):

    w_i = R_2D(zeta_3)^T v_di* = U_d sigma_1 e_1 + S_2D l_pi f_zeta3 + l_pi_dot
    psi_ri = sigma_3(|z_1|_L^2) atan2(w_i,y, w_i,x)
    psi_ci = omega_l^3 / (s + omega_l)^3 psi_ri

atan2 of w_i (the velocity v_di* in F's axes) *is* psi_di - zeta_3 of (3.186),
(3.187) already wrapped by Algorithm 1 into (-pi, pi]. Where |w_i| < 1e-6 m/s
(e.g. during coordination, when sigma_1 underflows to 0 and the vessel is at the
FRP) the direction is undefined; psi_ri is then set to 0 (the vessel takes F's
heading) and the derivative is kept finite for the implicit solver's Jacobian.
With this option the psi-component of the `formation` schedule is ignored and
psi_ci, psi_ci_dot, psi_ci_ddot are the filter states: alpha needs psi_ci_dot,
delta needs psi_ci_ddot. (As the thesis notes, Theorem 3 no longer applies.)
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..fields import array_field
from ..activation import Exponential, One
from .. import checks, graph, linalg3
from ..closed_loop import Control
from ..faults import Faults, NoFaults
from ..kinematics import angle_error, rotate, with_heading
from ..paths import Path
from ..schedules import Schedule
from ..vessel import Vessel
from .common import Design, quadratic_sum

S2D = np.array([[0.0, -1.0], [1.0, 0.0]])  # NumPy: importing must not start the XLA backend


def desired_pose(zeta, l_i):
    """eta_di = zeta + R(zeta_3) l_i (3.134), for one l_i (3,) or all vessels' l (r, 3) at once."""
    return zeta + rotate(zeta[2], l_i)


def _safe_direction(w, tiny=1e-12):
    """atan2(w_y, w_x), 0 where |w|^2 <= tiny, with a finite derivative everywhere."""
    n2 = w[..., 0] ** 2 + w[..., 1] ** 2
    ok = n2 > tiny
    wx = jnp.where(ok, w[..., 0], 1.0)
    wy = jnp.where(ok, w[..., 1], 0.0)
    return jnp.where(ok, jnp.arctan2(wy, wx), 0.0)


class FrameTerms(eqx.Module):
    """The signals of the frame/path dynamics (3.149)-(3.154) at one point."""

    f_zeta: jnp.ndarray  # (3,)
    f_theta: jnp.ndarray  # ()
    z1: jnp.ndarray  # (r, 3)
    eta_d: jnp.ndarray  # (r, 3)
    l: jnp.ndarray  # (r, 3)
    l_dot: jnp.ndarray  # (r, 3)
    z1_L: jnp.ndarray  # |z_1|_L^2
    sigma1: jnp.ndarray
    sigma2: jnp.ndarray
    psi_los: jnp.ndarray
    zeta3_tilde: jnp.ndarray
    along_track: jnp.ndarray  # s
    cross_track: jnp.ndarray  # e


class LosManeuvering(Design):
    """Design 3 (Sec. 3.4, Table 3.3). Fields are gains and scenario data (pytree
    leaves) except the static flag `relative_heading` (algorithm (3.188) on/off)."""

    vessels: Vessel  # stacked, leading axis r
    path: Path
    formation: Schedule  # l_i(t), shape (r, 3)
    U_d: Schedule  # desired surge speed of F, scalar
    A1: jnp.ndarray = array_field()  # (r, 3, 3) Hurwitz
    P1: jnp.ndarray = array_field()  # (r, 3, 3), P A + A^T P = -Q < 0
    K_d: jnp.ndarray = array_field()  # (r, 3, 3) SPD
    A_zeta: jnp.ndarray = array_field()  # (3, 3) SPD
    L: jnp.ndarray = array_field()  # (3r, 3r) symmetric PSD
    mu_theta: jnp.ndarray = array_field(default=1e-2)
    mu_zeta: jnp.ndarray = array_field(default=2.1021e-5)
    rho: jnp.ndarray = array_field(default=1e-4)
    k_zeta3: jnp.ndarray = array_field(default=0.015)
    Delta: jnp.ndarray = array_field(default=50.0)
    sigma1: Exponential = Exponential(0.2)
    sigma2: Exponential | One = Exponential(0.2)
    sigma3: Exponential = Exponential(0.2)
    omega_l: jnp.ndarray = array_field(default=100.0)
    disturbance: jnp.ndarray = array_field(kw_only=True, default_factory=lambda: jnp.zeros(3))  # b of (2.9), Earth frame
    faults: Faults = eqx.field(kw_only=True, default_factory=NoFaults)
    relative_heading: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        r = self.A1.shape[0]
        for name in ("A1", "P1", "K_d"):
            checks.shape("LosManeuvering", name, getattr(self, name), (r, 3, 3))
        checks.shape("LosManeuvering", "A_zeta", self.A_zeta, (3, 3))
        checks.shape("LosManeuvering", "L", self.L, (3 * r, 3 * r))
        checks.shape("LosManeuvering", "vessels.M", self.vessels.M, (r, 3, 3))
        checks.hurwitz("LosManeuvering", "A1", self.A1)
        checks.spd("LosManeuvering", "P1", self.P1)
        checks.spd("LosManeuvering", "K_d", self.K_d)
        checks.spd("LosManeuvering", "A_zeta", self.A_zeta)

    name: ClassVar[str] = "design3"
    default_solver: ClassVar[str] = "Kvaerno5"
    error_signals: ClassVar[tuple[str, ...]] = ("z1", "zeta3_tilde", "cross_track", "along_track")  # Monte Carlo summaries
    dims: ClassVar[dict[str, tuple[str, ...]]] = {
        "eta": ("vessel", "dof"), "nu": ("vessel", "dof"), "theta": (), "zeta": ("dof",), "omega_zeta": ("dof",), "tau": ("vessel", "dof"),
        "tau_command": ("vessel", "dof"), "eta_d": ("vessel", "dof"), "z1": ("vessel", "dof"), "z2": ("vessel", "dof"), "alpha": ("vessel", "dof"), "z1_norm_inf": (),
        "z1_L": (), "zeta3_tilde": (), "psi_los": (), "cross_track": (), "along_track": (),
        "path_point": ("dof",), "f_zeta": ("dof",), "frame_velocity": ("dof",), "theta_dot": (),
        "V3_gradient": ("dof",), "U_d": (), "sigma1": (), "sigma2": (), "at_limit": ("vessel",), "lyapunov": (),
        "lyapunov_rate_bound": (),
        # relative_heading only: the filter (3.188) per vessel, (psi_ci, psi_ci_dot, psi_ci_ddot)
        "psi_c": ("vessel", "filter_state"), "psi_r": ("vessel",), "sigma3": (),
    }

    def reference_path(self):
        return self.path

    @property
    def r(self):
        return self.A1.shape[0]

    # ------------------------------------------------------------ path / LOS
    def path_frame(self, p, theta):
        """(s, e, psi_d): along- and cross-track errors (3.125), (s, e) = R_2D(psi_d)^T (p - p_d)
        written elementwise, and the path heading (3.124)."""
        pd = self.path.position(theta)
        psi_d = self.path.heading(theta)
        c, sn = jnp.cos(psi_d), jnp.sin(psi_d)
        dx, dy = p[0] - pd[0], p[1] - pd[1]
        return c * dx + sn * dy, -sn * dx + c * dy, psi_d

    def psi_los(self, p, theta):
        """psi_los(p, theta) = psi_d(theta) + atan(-e / Delta) (3.128)."""
        _, e, psi_d = self.path_frame(p, theta)
        return psi_d + jnp.arctan(-e / self.Delta)

    # --------------------------------------------------------- configuration
    def configuration(self, t, xi):
        """(l_i(t), l_i_dot(t)), shape (r, 3) each; with `relative_heading` the heading
        components are the filter states psi_ci, psi_ci_dot of (3.188)."""
        l = self.formation(t)
        l_dot = self.formation.derivative(t, 1)
        if self.relative_heading:
            l = l.at[:, 2].set(xi[:, 0])
            l_dot = l_dot.at[:, 2].set(xi[:, 1])
        return l, l_dot

    def frame_terms(self, zeta, eta, theta, t, xi, links=None) -> FrameTerms:
        """f_zeta (3.152)-(3.154), f_theta (3.151) and the errors they are built from.

        `links` (r,) in [0, 1]: availability of each vessel's link to the frame update
        (faults.LinkLoss); a lost vessel's z_1i drops out of |z_1|_L^2."""
        l, l_dot = self.configuration(t, xi)
        eta_d = desired_pose(zeta, l)
        z1 = with_heading(eta - eta_d, angle_error(eta[:, 2], eta_d[:, 2]))  # Sec. 3.4.5.1
        z1_L = self.formation_energy(z1 if links is None else z1 * links[:, None])
        s1, s2 = self.sigma1(z1_L), self.sigma2(z1_L)
        U = self.U_d(t)
        p = zeta[:2]
        s, e, _ = self.path_frame(p, theta)
        f_p = jnp.stack([jnp.cos(zeta[2]), jnp.sin(zeta[2])]) * U * s1  # (3.153)
        f_theta = (
            self.Delta / jnp.sqrt(self.Delta**2 + e**2) * U * s1 / self.path.speed_norm(theta) + self.mu_theta * s
        )  # (3.151): mu_theta p_d^theta^T / |p_d^theta| (p - p_d) = mu_theta s
        psi_los, psi_los_rate = jax.jvp(self.psi_los, (p, theta), (f_p, f_theta))
        zt = angle_error(zeta[2], psi_los)  # (3.165), Algorithm 1
        f_z3 = -self.k_zeta3 * s2 * zt + psi_los_rate  # (3.154)
        return FrameTerms(
            f_zeta=jnp.concatenate([f_p, f_z3[None]]),
            f_theta=f_theta,
            z1=z1,
            eta_d=eta_d,
            l=l,
            l_dot=l_dot,
            z1_L=z1_L,
            sigma1=s1,
            sigma2=s2,
            psi_los=psi_los,
            zeta3_tilde=zt,
            along_track=s,
            cross_track=e,
        )

    def formation_energy(self, z1):
        """|z_1|_L^2 = z_1^T L z_1 (3.148) of the stacked z_1 (r, 3): with an L known to be block
        diagonal at trace time, sum_i z_1i^T L_ii z_1i (its zeros skipped, linalg3), else the full
        quadratic form."""
        return graph.stacked_quadratic(z1, self.L)

    # ------------------------------------------------------------ backstepping
    def virtual_control(self, zeta, eta, theta, t, xi, links=None):
        """alpha_i (3.158) for all vessels, shape (r, 3), and the FrameTerms."""
        fr = self.frame_terms(zeta, eta, theta, t, xi, links)
        # eta_di^zeta f_zeta + eta_di^t = d/dt eta_di along (zeta_dot = f_zeta, l_dot), all vessels at once
        _, eta_d_rate = jax.jvp(desired_pose, (zeta, fr.l), (fr.f_zeta, fr.l_dot))
        alpha = rotate(eta[:, 2], eta_d_rate + linalg3.matvec(self.A1, fr.z1), transpose=True)
        return alpha, fr

    def alpha(self, zeta, eta, theta, t, xi=None):
        """alpha(zeta, eta_bar, theta, t) (3.158), shape (r, 3)."""
        xi = self._xi(xi)
        return self.virtual_control(zeta, eta, theta, t, xi)[0]

    def V3(self, zeta, eta, nu, theta, t, xi=None, links=None):
        """V_3 = sum z_1i^T P_1i z_1i + z_2i^T M_i z_2i + rho/2 zeta3_tilde^2 (3.166).

        With `links`, the frame update's view: a vessel whose link is lost is left out."""
        xi = self._xi(xi)
        alpha, fr = self.virtual_control(zeta, eta, theta, t, xi, links)
        return self._V3(fr.z1, nu - alpha, fr.zeta3_tilde, links)

    def _V3(self, z1, z2, zeta3_tilde, links=None):
        if links is not None:
            z1, z2 = z1 * links[:, None], z2 * links[:, None]
        return quadratic_sum(z1, self.P1) + quadratic_sum(z2, self.vessels.M) + 0.5 * self.rho * zeta3_tilde**2

    def V3_gradient(self, zeta, eta, nu, theta, t, xi=None, links=None):
        """V_3^zeta (3.167), a 3-vector, by autodiff (`backstepping`)."""
        return self.backstepping(zeta, eta, nu, theta, t, self._xi(xi), links)[2]

    def backstepping(self, zeta, eta, nu, theta, t, xi, links=None):
        """(alpha (3.158), FrameTerms, V_3^zeta (3.167), rate) from one linearization of alpha
        in (zeta, eta_bar, theta, t, xi); `rate` is that linearization (a linear function of
        the five directions, returning those of (alpha, FrameTerms)): delta (3.162) is
        rate(f_zeta, R nu, f_theta, 1, xi_dot)[0] -- note f_zeta, not zeta_dot: the omega_zeta
        part of alpha_dot (3.161) is what the gradient law cancels.

        V_3^zeta: the gradient of V_3 (3.166) through alpha, z_1 and zeta3_tilde, by the
        transpose of the same linearization (reverse mode: one pass for the three
        components). Forward mode for the three made the closed loop's Jacobian 2.4x dearer
        under vmap (benchmarks/RESULTS.md, "Design 3's closed loop written elementwise")."""
        theta, t = jnp.asarray(theta, dtype=zeta.dtype), jnp.asarray(t, dtype=zeta.dtype)
        primals = (zeta, eta, theta, t, xi)
        (alpha, fr), rate = jax.linearize(
            lambda zz, ee, th, tt, xx: self.virtual_control(zz, ee, th, tt, xx, links), *primals)

        def v3(a, z1, zt):
            return self._V3(z1, nu - a, zt, links)

        _, v3_vjp = jax.vjp(v3, alpha, fr.z1, fr.zeta3_tilde)
        d_alpha, d_z1, d_zt = v3_vjp(jnp.ones((), zeta.dtype))
        d_fr = eqx.tree_at(lambda f: (f.z1, f.zeta3_tilde), jax.tree_util.tree_map(jnp.zeros_like, fr), (d_z1, d_zt))
        V3_zeta = jax.linear_transpose(rate, *primals)((d_alpha, d_fr))[0]
        return alpha, fr, V3_zeta, rate

    def heading_filter(self, xi, fr, U):
        """(xi_dot, psi_r) of algorithm (3.188); xi = (psi_c, psi_c_dot, psi_c_ddot) per vessel."""
        lp, lp_dot = fr.l[:, :2], fr.l_dot[:, :2]
        w = (
            jnp.array([1.0, 0.0]) * (U * fr.sigma1)
            + (lp @ S2D.T) * fr.f_zeta[2]
            + lp_dot
        )  # R_2D(zeta_3)^T v_di*, (3.188) first line
        psi_r = self.sigma3(fr.z1_L) * _safe_direction(w)  # (3.186)-(3.188)
        om = self.omega_l
        x1, x2, x3 = xi[:, 0], xi[:, 1], xi[:, 2]
        x3_dot = om**3 * (psi_r - x1) - 3 * om**2 * x2 - 3 * om * x3
        return jnp.stack([x2, x3, x3_dot], axis=1), psi_r

    def _xi(self, xi):
        return jnp.zeros((self.r, 3)) if xi is None else xi

    # ------------------------------------------------------------- closed loop
    def control(self, t, y, sensed):
        """Design 3's controller: the frame and path dynamics (3.149)-(3.154), the
        filtered gradient (3.168) and the law (3.164) for every vessel.

        A lost vessel link (faults.LinkLoss over the vessels) means the frame update no
        longer receives that vessel's state: its z_1i leaves |z_1|_L^2 (the activations)
        and its terms leave the gradient V_3^zeta; the vessel still receives zeta
        (broadcast) and tracks its slot eta_di with its own law."""
        links = sensed.links
        eta, nu, theta, zeta, om = y["eta"], y["nu"], y["theta"], y["zeta"], y["omega_zeta"]
        xi = y["psi_c"] if self.relative_heading else jnp.zeros((self.r, 3))
        t = jnp.asarray(t, dtype=eta.dtype)
        psi = eta[:, 2]
        eta_dot = rotate(psi, nu)

        # alpha (3.158), V_3^zeta (3.167) and delta_i (3.162), the rate of alpha along
        # (f_zeta, R nu, f_theta, 1, xi_dot), from one linearization
        alpha, fr, V3_zeta, rate = self.backstepping(zeta, eta, nu, theta, t, xi, links)
        if self.relative_heading:
            xi_dot, psi_r = self.heading_filter(xi, fr, self.U_d(t))
        else:
            xi_dot, psi_r = jnp.zeros_like(xi), jnp.zeros((self.r,))
        delta = rate(fr.f_zeta, eta_dot, fr.f_theta, jnp.ones_like(t), xi_dot)[0]
        z2 = nu - alpha
        vs = self.vessels
        tau_cmd = (
            -rotate(psi, linalg3.matvec(self.P1, fr.z1), transpose=True)
            - linalg3.matvec(self.K_d, z2)
            + vs.damping_force(nu, alpha)
            + vs.coriolis_force(nu, alpha)
            + linalg3.matvec(vs.M, delta)
        )  # (3.164), all vessels at once
        zeta_dot = fr.f_zeta - om  # (3.149)
        om_dot = self.A_zeta @ (-om + self.mu_zeta * V3_zeta)  # (3.168)

        derivative = {"theta": fr.f_theta, "zeta": zeta_dot, "omega_zeta": om_dot}
        if self.relative_heading:
            derivative["psi_c"] = xi_dot

        # Lyapunov function V_4 (3.169) and its rate bound (proof of Theorem 3)
        V4 = self._V3(fr.z1, z2, fr.zeta3_tilde) + 0.5 / self.mu_zeta * om @ jnp.linalg.solve(self.A_zeta, om)
        Q1 = -(self.P1 @ self.A1 + jnp.swapaxes(self.A1, 1, 2) @ self.P1)
        V4_bound = (
            -quadratic_sum(fr.z1, Q1)
            - 2.0 * quadratic_sum(z2, self.K_d)
            - self.rho * self.k_zeta3 * fr.sigma2 * fr.zeta3_tilde**2
            - om @ om / self.mu_zeta
        )
        # velocity of F in its own axes: (surge, sway, yaw rate)
        frame_velocity = rotate(zeta[2], zeta_dot, transpose=True)
        out = {
            "eta_d": fr.eta_d,
            "z1": fr.z1,
            "z2": z2,
            "alpha": alpha,
            "z1_norm_inf": jnp.max(jnp.abs(fr.z1)),
            "z1_L": fr.z1_L,
            "zeta3_tilde": fr.zeta3_tilde,
            "psi_los": fr.psi_los,
            "cross_track": fr.cross_track,
            "along_track": fr.along_track,
            "path_point": self.path(theta),
            "f_zeta": fr.f_zeta,
            "frame_velocity": frame_velocity,
            "theta_dot": fr.f_theta,
            "V3_gradient": V3_zeta,
            "U_d": self.U_d(t),
            "sigma1": fr.sigma1,
            "sigma2": fr.sigma2,
        }
        if self.relative_heading:
            out["psi_r"] = psi_r
            out["sigma3"] = self.sigma3(fr.z1_L)
        return Control(
            tau=tau_cmd,
            derivative=derivative,
            signals=out,
            lyapunov=V4,
            lyapunov_rate_bound=V4_bound,
            formation_error=jnp.max(jnp.abs(fr.z1)),
            path_error=jnp.maximum(jnp.abs(fr.cross_track), jnp.abs(fr.along_track)),
            path_following=fr.sigma1,
        )

    def quadratic_errors(self, signals):
        """(z_1^T L z_1 of (3.148), e^2 + s^2 of (3.125))."""
        return self.formation_energy(signals["z1"]), signals["cross_track"] ** 2 + signals["along_track"] ** 2

    @property
    def n_links(self):
        return self.r

    @property
    def schedule_times(self):
        return jnp.concatenate([self.formation.times, self.U_d.times])

    def initial_state(self, eta0, nu0, theta0, zeta0, omega_zeta0=None, psi_c0=None):
        y = {
            "eta": jnp.asarray(eta0, float),
            "nu": jnp.asarray(nu0, float),
            "theta": jnp.asarray(theta0, float),
            "zeta": jnp.asarray(zeta0, float),
            "omega_zeta": jnp.zeros(3) if omega_zeta0 is None else jnp.asarray(omega_zeta0, float),
        }
        if self.relative_heading:
            y["psi_c"] = jnp.zeros((self.r, 3)) if psi_c0 is None else jnp.asarray(psi_c0, float)
        return y
