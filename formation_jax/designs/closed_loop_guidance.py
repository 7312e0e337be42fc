"""Design 2: closed-loop guidance with virtual vessels, adaptive tracking and
bias estimation (thesis Sec. 3.3, Table 3.2).

State: the real vessels' eta (r, 3), nu (r, 3); the virtual vessels' eta_v (r, 3),
nu_v (r, 3); the path variable theta (); the bias estimates b_hat (r, 3).

Guidance system (virtual vessels, (3.67)): Design 1's synchronization and
maneuvering laws run on the virtual vessels, extended by the attraction term
delta_vi. They are computed by a `GroupAgreement` instance (`self.guidance`)
whose vessels are the virtual models and whose K_d is K_dv:

    x_0i = eta_vi - R(psi_vi - psi_ci(t)) l_i(t)                          (3.68)
    zeta_i = nu_vi - f_2i = R(psi_vi)^T (x_0i_dot - v_d)                  (3.82)
    tau_vi = D_vi f_2i + C_vi f_2i + M_vi f_2i_dot - K_dvi zeta_i
             + alpha_i + delta_vi                                         (3.83)
    alpha_i (3.85), v_d (3.86), theta_dot (3.87): as Design 1
    delta_vi = R(psi_vi)^T R(psi_i) K_pi s_1i                             (3.94)

delta_vi does not depend on the virtual vessel's acceleration, so it enters
Design 1's `vessel_law` as an additive term beside alpha_i, and the
acceleration of the virtual vessel is resolved as in (3.60) with delta_vi
(Sec. 3.3.7) by the same code (`resolve_yaw_acceleration`).

Tracking controllers (real vessels):

    s_1i = R(psi_i)^T (eta_i - eta_vi)   (orientation by Algorithm 1)     (3.73)
    s_2i = nu_i - nu_ri                                                   (3.74)
    nu_ri = -Lambda_i s_1i + delta_i,  delta_i = R(psi_i)^T (f_1i_dot + v_d)   (3.77), (3.95)
    tau_i = -K_pi s_1i - R(psi_i)^T b_hat_i + D_i(nu_i) nu_ri + C_i(nu_i) nu_ri
            + M_i nu_ri_dot - K_di s_2i                                   (3.80)
    b_hat_i_dot = Gamma_i R(psi_i) s_2i                                   (3.81)

f_1i_dot is the derivative of f_1i(eta_vi, t) along the virtual vessel, so
delta_i = R(psi_i)^T R(psi_vi) f_2i. nu_ri depends on (eta_i, eta_vi, nu_vi,
v_d, t) but not on nu_i, so nu_ri_dot is one forward-mode jvp along
(R(psi_i) nu_i, R(psi_vi) nu_vi, nu_vi_dot, v_d_dot, 1), with nu_vi_dot the
virtual vessel's resolved acceleration: no algebraic loop (the real vessel
needs no acceleration measurement, the motivation of Sec. 3.3).

The real vessels are subject to the constant Earth-frame disturbance b (2.9),
(3.66), a field of the scenario that the controllers never read; it appears
only in the plant and in the diagnostic b_tilde_i = b_hat_i - b (3.79) and
the Lyapunov function V of (3.93).

The bias estimator of vessel i is switched off (b_hat_i_dot = 0) by an
`faults.EstimatorFreeze` fault, the remedy of Sec. 4.2.2 for estimator
wind-up under surge saturation. A `faults.LinkLoss` on a link of the graph
acts on the guidance system (the virtual vessels exchange z_k over the links).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from .. import checks
from ..fields import array_field
from ..closed_loop import Control
from ..faults import Faults, NoFaults
from .. import linalg3
from ..kinematics import angle_error, rotate, with_heading
from ..vessel import Vessel
from .common import Design, quadratic_sum
from .group_agreement import GroupAgreement


class ClosedLoopGuidance(Design):
    """Design 2 (Sec. 3.3, Table 3.2).

    `guidance` is Design 1 run on the virtual vessels: its `vessels` are the
    virtual models M_vi, D_vi (default: the real ones, as in Sec. 3.3.8), its
    `K_d` is K_dvi, its leader is the acting leader. Its `disturbance` and
    `faults` are not used (virtual vessels are software).
    """

    guidance: GroupAgreement
    vessels: Vessel  # real vessels, stacked (leading axis r)
    K_d: jnp.ndarray = array_field()  # (r, 3, 3) K_di = K_di^T > 0           (3.80)
    K_p: jnp.ndarray = array_field()  # (r, 3, 3) K_pi = diag(k_p, k_p, k_psi) (3.76)
    Lambda: jnp.ndarray = array_field()  # (r, 3, 3) K_pi Lambda_i > 0         (3.77)
    Gamma: jnp.ndarray = array_field()  # (r, 3, 3) Gamma_i = Gamma_i^T > 0     (3.81)
    disturbance: jnp.ndarray = array_field(kw_only=True, default_factory=lambda: jnp.zeros(3))  # b (2.9), Earth frame
    faults: Faults = eqx.field(kw_only=True, default_factory=NoFaults)

    def __check_init__(self):
        r = self.guidance.r
        for name in ("K_d", "K_p", "Lambda", "Gamma"):
            checks.shape("ClosedLoopGuidance", name, getattr(self, name), (r, 3, 3))
        checks.shape("ClosedLoopGuidance", "vessels.M", self.vessels.M, (r, 3, 3))
        checks.shape("ClosedLoopGuidance", "disturbance", self.disturbance, (3,))
        checks.spd("ClosedLoopGuidance", "K_d", self.K_d)
        checks.spd("ClosedLoopGuidance", "Gamma", self.Gamma)

    name: ClassVar[str] = "design2"
    # Sec. 3.3.8 measured (benchmarks/RESULTS.md): Tsit5 is cheaper than Kvaerno5 at rtol = atol = 1e-8.
    default_solver: ClassVar[str] = "Tsit5"
    error_signals: ClassVar[tuple[str, ...]] = ("z", "q", "s1", "b_tilde")  # summarized by Monte Carlo runs
    dims: ClassVar[dict[str, tuple[str, ...]]] = {
        **GroupAgreement.dims, "eta_v": ("vessel", "dof"), "nu_v": ("vessel", "dof"), "b_hat": ("vessel", "dof"), "tau_v": ("vessel", "dof"), "s1": ("vessel", "dof"),
        "s2": ("vessel", "dof"), "nu_r": ("vessel", "dof"), "delta_v": ("vessel", "dof"), "b_tilde": ("vessel", "dof"), "estimating": ("vessel",),
    }

    def reference_path(self):
        return self.guidance.path  # the virtual vessels' (Design 1's guidance)

    # ---------------------------------------------------------------- helpers
    @property
    def r(self):
        return self.guidance.r

    @property
    def leader(self):
        return self.guidance.leader

    @property
    def B(self):
        """Incidence matrix of the guidance graph (2.10)."""
        return self.guidance.B

    @property
    def path(self):
        return self.guidance.path

    @staticmethod
    def tracking_error(eta_i, eta_vi):
        """s_1i = R(psi_i)^T (eta_i - eta_vi) (3.73); the heading error by Algorithm 1."""
        e = with_heading(eta_i - eta_vi, angle_error(eta_i[..., 2], eta_vi[..., 2]))
        return rotate(eta_i[..., 2], e, transpose=True)

    @staticmethod
    def attraction(eta_i, eta_vi, K_p, s1):
        """delta_vi = R(psi_vi)^T R(psi_i) K_pi s_1i (3.94)."""
        return rotate(eta_vi[..., 2], rotate(eta_i[..., 2], linalg3.matvec(K_p, s1)), transpose=True)

    def reference_velocity_given(self, Lam, eta_i, eta_vi, nu_vi, v_d, l_i, l_dot_i):
        """nu_ri = -Lambda_i s_1i + R(psi_i)^T (f_1i_dot + v_d) (3.77), (3.95), with the
        formation's l_i, l_i_dot given: f_1i_dot + v_d = R(psi_vi) f_2i with Design 1's f_2i
        on the virtual vessel."""
        s1 = self.tracking_error(eta_i, eta_vi)
        f2 = self.guidance.f2_given(eta_vi, nu_vi, v_d, l_i, l_dot_i)
        return -linalg3.matvec(Lam, s1) + rotate(eta_i[..., 2], rotate(eta_vi[..., 2], f2), transpose=True)

    def tracking_law_given(self, vessel, K_d, K_p, Lam, eta_i, nu_i, b_hat_i, eta_vi, nu_vi, nu_vi_dot, v_d, v_d_dot,
                           jet_i):
        """Adaptive backstepping law (3.80) for real vessel i, with the vessel's formation jet
        (l_i, l_i_dot, l_i_ddot) given; also for all vessels at once (stacked arguments, v_d
        and v_d_dot shared: no vmap over vessels). nu_ri_dot by a jvp along (eta_i_dot,
        eta_vi_dot, nu_vi_dot, v_d_dot, l_i_dot, l_i_ddot). Returns (tau_i, s_1i, s_2i, nu_ri)."""
        l_i, l_dot_i, l_ddot_i = jet_i
        nu_r, nu_r_dot = jax.jvp(
            lambda e, ev, nv, vd, l, ld: self.reference_velocity_given(Lam, e, ev, nv, vd, l, ld),
            (eta_i, eta_vi, nu_vi, v_d, l_i, l_dot_i),
            (rotate(eta_i[..., 2], nu_i), rotate(eta_vi[..., 2], nu_vi), nu_vi_dot, jnp.broadcast_to(v_d_dot, v_d.shape),
             l_dot_i, l_ddot_i),
        )
        return self._tracking_tau(vessel, K_d, K_p, eta_i, nu_i, b_hat_i, eta_vi, nu_r, nu_r_dot)

    def tracking_law_from(self, vessel, K_d, K_p, Lam, eta_i, nu_i, b_hat_i, eta_vi, nu_vi, f2_v, f2_v_dot):
        """`tracking_law_given` with the virtual vessel's f_2i and its time derivative given (the
        guidance system has both, `GroupAgreement.vessel_law_terms`): nu_ri = -Lambda_i s_1i +
        R(psi_i)^T R(psi_vi) f_2i (3.77), (3.95) and nu_ri_dot by one jvp along
        (eta_i_dot, eta_vi_dot, f_2i_dot), with no second linearization of f_2i.
        Returns (tau_i, s_1i, s_2i, nu_ri)."""
        def reference(e, ev, f2):
            return -linalg3.matvec(Lam, self.tracking_error(e, ev)) + rotate(
                e[..., 2], rotate(ev[..., 2], f2), transpose=True)

        nu_r, nu_r_dot = jax.jvp(reference, (eta_i, eta_vi, f2_v),
                                 (rotate(eta_i[..., 2], nu_i), rotate(eta_vi[..., 2], nu_vi), f2_v_dot))
        return self._tracking_tau(vessel, K_d, K_p, eta_i, nu_i, b_hat_i, eta_vi, nu_r, nu_r_dot)

    def _tracking_tau(self, vessel, K_d, K_p, eta_i, nu_i, b_hat_i, eta_vi, nu_r, nu_r_dot):
        """tau_i of (3.80) from nu_ri and nu_ri_dot. Returns (tau_i, s_1i, s_2i, nu_ri)."""
        s1 = self.tracking_error(eta_i, eta_vi)
        s2 = nu_i - nu_r
        tau = (
            -linalg3.matvec(K_p, s1)
            - rotate(eta_i[..., 2], b_hat_i, transpose=True)
            + vessel.damping_force(nu_i, nu_r)
            + vessel.coriolis_force(nu_i, nu_r)
            + linalg3.matvec(vessel.M, nu_r_dot)
            - linalg3.matvec(K_d, s2)
        )
        return tau, s1, s2, nu_r

    # ------------------------------------------------------------- closed loop
    def control(self, t, y, sensed):
        """Design 2's controller: the guidance system on the virtual vessels and the
        tracking laws (3.80), (3.81) of the real vessels."""
        g = self.guidance
        eta, nu, eta_v, nu_v, theta, b_hat = y["eta"], y["nu"], y["eta_v"], y["nu_v"], y["theta"], y["b_hat"]

        # guidance system: Design 1 on the virtual vessels (3.83)-(3.87), delta_vi (3.94) added to alpha_i
        s1 = self.tracking_error(eta, eta_v)
        delta_v = self.attraction(eta, eta_v, self.K_p, s1)
        c = g.coordination(t, eta_v, nu_v, theta, extra_input=delta_v, links=sensed.links)
        tau_v, nu_v_dot, zeta, v_d, v_d_dot = c["tau_command"], c["nu_dot"], c["zeta"], c["v_d"], c["v_d_dot"]
        z = c["z"]

        # tracking controllers (3.80), (3.81), with the virtual vessels' f_2i and its rate
        tau_cmd, s1, s2, nu_r = self.tracking_law_from(
            self.vessels, self.K_d, self.K_p, self.Lambda, eta, nu, b_hat, eta_v, nu_v, c["f2"], c["f2_dot"])
        b_hat_rate = linalg3.matvec(self.Gamma, rotate(eta[:, 2], s2))
        estimating = sensed.estimator
        b_hat_dot = estimating[:, None] * b_hat_rate

        b_tilde = b_hat - self.disturbance[None, :]
        # V of (3.93), with b_tilde from the true b (a diagnostic only)
        V = (
            g.sync_lyapunov(z, zeta)
            + 0.5 * quadratic_sum(s1, self.K_p)
            + 0.5 * quadratic_sum(s2, self.vessels.M)
            + 0.5 * quadratic_sum(b_tilde, jnp.linalg.inv(self.Gamma))
        )
        # (3.96): V_dot <= -sum(zeta^T K_dv zeta + s1^T K_p Lambda s1 + s2^T K_d s2)
        V_dot_bound = -(
            quadratic_sum(zeta, g.K_d)
            + quadratic_sum(s1, jnp.einsum("rij,rjk->rik", self.K_p, self.Lambda))
            + quadratic_sum(s2, self.K_d)
        )
        signals = {
            "tau_v": tau_v,
            **c["signals"],
            "s1": s1,
            "s2": s2,
            "nu_r": nu_r,
            "delta_v": delta_v,
            "b_tilde": b_tilde,
            "estimating": estimating,
        }
        return Control(
            tau=tau_cmd,
            derivative={"eta_v": c["eta_dot"], "nu_v": nu_v_dot, "theta": c["theta_dot"], "b_hat": b_hat_dot},
            signals=signals,
            lyapunov=V,
            lyapunov_rate_bound=V_dot_bound,
            formation_error=jnp.max(jnp.abs(z)),
            path_error=jnp.max(jnp.abs(c["q"])),
            path_following=c["signals"]["sigma2"] * c["signals"]["beta"],
        )

    def quadratic_errors(self, signals):
        """The guidance system's (virtual vessels') z^T L1 z and q^T P q."""
        return self.guidance.quadratic_errors(signals)

    @property
    def n_links(self):
        return self.guidance.n_links

    @property
    def schedule_times(self):
        return self.guidance.schedule_times

    def initial_state(self, eta0, nu0, theta0, eta_v0=None, nu_v0=None, b_hat0=None):
        """Initial state; by default the virtual vessels start on the real ones and b_hat = 0 (Sec. 3.3.8)."""
        eta0 = jnp.asarray(eta0, float)
        nu0 = jnp.asarray(nu0, float)
        return {
            "eta": eta0,
            "nu": nu0,
            "eta_v": eta0 if eta_v0 is None else jnp.asarray(eta_v0, float),
            "nu_v": nu0 if nu_v0 is None else jnp.asarray(nu_v0, float),
            "theta": jnp.asarray(theta0, float),
            "b_hat": jnp.zeros_like(eta0) if b_hat0 is None else jnp.asarray(b_hat0, float),
        }
