"""Design 1: formation control using group agreement protocols (thesis Sec. 3.2, Table 3.1).

State: eta (r, 3), nu (r, 3) of the vessels and the path variable theta ().

    x_0i = eta_i - f_1i,  f_1i = R(psi_i - psi_ci(t)) l_i(t)                     (3.1)
    z = (B^T (x) I_3) x_0  (orientation part through Algorithm 1)             (3.12), (3.33)
    q = x_0j* - p_d(theta)  (orientation part through Algorithm 1)            (3.15)
    v_d = sigma_1 A q + sigma_2 beta p_d^theta v_s                            (3.19)
    theta_dot = sigma_2 beta v_s + 2 mu q^T P p_d^theta                       (3.20), (3.22)
    f_2i = R(psi_i)^T (f_1i_dot + v_d),  zeta_i = nu_i - f_2i                  (3.8)
    alpha_i = -R(psi_i)^T sum_k b_ik gamma_k(z_k)                            (3.11), (3.13)
    tau_i = D_i f_2i + C_i f_2i + M_i f_2i_dot - K_di zeta_i + alpha_i          (3.9)

Table 3.1 prints the control law as "C f_2i_dot + M f_2i_ddot"; the derivation
(3.9) has C f_2i + M f_2i_dot, which is what is implemented.

f_1i_dot, f_2i_dot and v_d_dot come from forward-mode autodiff along the
trajectory; the dependence of f_2i_dot on the vessel's own yaw acceleration
is resolved as in (3.59)-(3.61) by `resolve_yaw_acceleration`.

For speed under vmap over thousands of scenarios (benchmarks/RESULTS.md), the
guidance layer is linearized once (`guidance_along`) instead of being evaluated
again inside each jvp, the formation's (l, l_dot, l_ddot) are computed once for
all vessels (`formation_jet`), and the small matrix algebra is elementwise
(`linalg3`, `kinematics.rotate`): no scatters or LAPACK calls in the loop, and dot ops
only where a value is deliberately computed once (`kinematics.cos_sin`,
`linalg3.materialize`: the guidance layer's outputs, read by every vessel law).

The pieces (`guidance`, `vessel_law`, ...) are methods with explicit
arguments so that Design 2 can run them on its virtual vessels.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

import numpy as np

from .. import checks, graph
from ..fields import array_field
from ..activation import Exponential, One, QuadraticPotential, QuarticPotential
from ..closed_loop import Control
from ..faults import Faults, NoFaults
from .. import linalg3
from ..kinematics import angle_error, rotate, rotation, with_heading
from ..paths import Path
from ..schedules import Schedule
from ..speed import SpeedAssignment
from ..vessel import Vessel
from .common import Design, quadratic_sum, resolve_yaw_acceleration, unit_rate


class GroupAgreement(Design):
    """Design 1 (Sec. 3.2). All fields are gains/scenario data (pytree leaves),
    except `leader` (0-based index of the acting leader j*)."""

    vessels: Vessel  # stacked, leading axis r
    B: jnp.ndarray = array_field()  # (r, p) incidence matrix (2.10)
    path: Path
    formation: Schedule  # l_i(t), shape (r, 3)
    speed: SpeedAssignment  # v_s(theta, t), mu(theta)
    K_d: jnp.ndarray = array_field()  # (r, 3, 3)
    A: jnp.ndarray = array_field()  # (3, 3) Hurwitz
    P: jnp.ndarray = array_field()  # (3, 3), P A + A^T P = -Q < 0
    L1: jnp.ndarray = array_field()  # (3p, 3p)
    L2: jnp.ndarray = array_field()  # (3, 3)
    potential: QuadraticPotential | QuarticPotential = QuadraticPotential(3000.0, 6e5)
    sigma1: Exponential | One = Exponential(2.5)
    sigma2: Exponential | One = Exponential(2.5)
    beta: Exponential | One = One()
    disturbance: jnp.ndarray = array_field(kw_only=True, default_factory=lambda: jnp.zeros(3))  # b of (2.9), Earth frame
    faults: Faults = eqx.field(kw_only=True, default_factory=NoFaults)
    leader: int = eqx.field(static=True, default=0)
    # Frame of the damping gain: "body" (thesis (3.9): -K_d zeta_i) or "earth" (the
    # conference paper of Appendix D, its (19): -R(psi_i)^T K_d (x0_i_dot - v_d)).
    damping_frame: str = eqx.field(static=True, default="body")
    # Trace-time structure of the graph and of L1 (derived from B and L1 when they are
    # concrete at construction): the edge list (graph.Links) that replaces the dense B in
    # every evaluation, and whether L1 is block diagonal (then |z|_L1^2 = sum_k z_k^T L1_k z_k).
    # None (B or L1 were tracers): the dense forms are used.
    links: graph.Links | None = eqx.field(static=True, kw_only=True, default=None)
    L1_block_diagonal: bool | None = eqx.field(static=True, kw_only=True, default=None)

    def __post_init__(self):
        if self.links is None:
            self.links = graph.links_of(self.B)
        if self.L1_block_diagonal is None:
            self.L1_block_diagonal = graph.is_block_diagonal(self.L1, 3)

    def __check_init__(self):
        if self.damping_frame not in ("body", "earth"):
            raise ValueError(f"GroupAgreement.damping_frame = {self.damping_frame!r}; expected 'body' or 'earth'")
        r, p = np.shape(self.B)
        if not 0 <= self.leader < r:
            raise ValueError(f"GroupAgreement.leader = {self.leader} (0-based); expected 0 to {r - 1}")
        for name, shp in (("K_d", (r, 3, 3)), ("A", (3, 3)), ("P", (3, 3)), ("L1", (3 * p, 3 * p)), ("L2", (3, 3)),
                          ("disturbance", (3,))):
            checks.shape("GroupAgreement", name, getattr(self, name), shp)
        checks.shape("GroupAgreement", "vessels.M", self.vessels.M, (r, 3, 3))
        checks.spd("GroupAgreement", "K_d", self.K_d)
        checks.hurwitz("GroupAgreement", "A", self.A)
        checks.spd("GroupAgreement", "P", self.P)

    name: ClassVar[str] = "design1"
    default_solver: ClassVar[str] = "Tsit5"
    error_signals: ClassVar[tuple[str, ...]] = ("z", "q")  # summarized by Monte Carlo runs
    dims: ClassVar[dict[str, tuple[str, ...]]] = {
        "eta": ("vessel", "dof"), "nu": ("vessel", "dof"), "theta": (), "tau": ("vessel", "dof"), "tau_command": ("vessel", "dof"), "x0": ("vessel", "dof"),
        "z": ("link", "dof"), "q": ("dof",), "zeta": ("vessel", "dof"), "v_d": ("dof",), "theta_dot": (), "v_s": (),
        "path_speed": (), "p_d": ("dof",), "U_d": (), "sigma1": (), "sigma2": (), "beta": (),
        "at_limit": ("vessel",), "lyapunov": (), "lyapunov_rate_bound": (),
    }

    def reference_path(self):
        return self.path

    # ------------------------------------------------------------------ signals
    @property
    def r(self):
        return self.B.shape[0]

    def link_differences(self, x):
        """(B^T (x) I) x: x_heads[k] - x_tails[k] for every link k, shape (p, n)."""
        links = self.graph_links()
        if links is None:
            return linalg3.matmul(self.B.T, x)
        return graph.link_differences(links, x)

    def link_sums(self, g):
        """(B (x) I) g: sum_k b_ik g_k for every vessel i, shape (r, n)."""
        links = self.graph_links()
        if links is None:
            return linalg3.matmul(self.B, g)
        return graph.link_sums(links, g)

    def graph_links(self):
        """The edge list that evaluates B: the static `links` while they describe B, re-derived
        from B when B is known at trace time and they do not (a B replaced by eqx.tree_at keeps
        the old static field), None (the dense form) for a traced B of another shape."""
        Bn = linalg3.known(self.B)
        if Bn is not None:
            if self.links is not None and graph.describes(self.links, Bn):
                return self.links
            return graph.links_of(Bn)
        if self.links is not None and (self.links.r, self.links.p) == tuple(np.shape(self.B)):
            return self.links
        return None

    def l1_block_diagonal(self):
        """Whether L1 is block diagonal: from its values when known at trace time, else the static
        field while its shape matches (3p x 3p)."""
        known = graph.is_block_diagonal(self.L1, 3)
        if known is not None:
            return known
        return self.L1_block_diagonal and np.shape(self.L1)[-1] == 3 * np.shape(self.B)[1]

    def formation_jet(self, t):
        """(l, l_dot, l_ddot) of the formation at t, each (r, 3), by nested jvps of the schedule."""
        first = lambda tt: jax.jvp(self.formation, (tt,), (unit_rate(tt),))  # noqa: E731
        (l, l_dot), (_, l_ddot) = jax.jvp(first, (t,), (unit_rate(t),))
        return l, l_dot, l_ddot

    @staticmethod
    def frame_offset(eta_i, l_i):
        """f_1i = R(psi_i - psi_ci) l_i (3.1) for a given l_i (any leading axes), written
        R(psi_i) R(psi_ci)^T l_i so that the only trigonometry of the vessel's own state is
        that of psi_i, shared with every other rotation of the loop."""
        return rotate(eta_i[..., 2], rotate(l_i[..., 2], l_i, transpose=True))

    def f1(self, eta_i, t, i):
        """f_1i(eta_i, t) = R(psi_i - psi_ci(t)) l_i(t)  (3.1)."""
        return self.frame_offset(eta_i, self.formation(t)[i])

    def frp(self, eta, t):
        """x_0i = eta_i - f_1i for all vessels (3.1), shape (r, 3)."""
        return eta - self.frame_offset(eta, self.formation(t))

    def sync_errors(self, x0):
        """z_k = sum_i b_ik x_0i (3.12), orientation by Algorithm 1; shape (p, 3)."""
        z = self.link_differences(x0)
        return with_heading(z, angle_error(z[:, 2], 0.0))

    def path_error(self, x0_leader, theta):
        """q = x_0j* - p_d(theta) (3.15), orientation by Algorithm 1."""
        pd = self.path(theta)
        return with_heading(x0_leader - pd, angle_error(x0_leader[2], pd[2]))

    def activations(self, z, q, links=None):
        """(sigma_1, sigma_2, beta) of |z|_L1^2 and |q|_L2^2 (3.17)-(3.19).

        `links` (p,) in [0, 1]: availability of each link; a lost link's z_k is not
        received, so it drops out of |z|_L1^2 (faults.LinkLoss)."""
        if links is not None:
            z = z * links[:, None]
        sz = self.link_energy(z)
        sq = linalg3.quadratic(q, self.L2)
        return self.sigma1(sz), self.sigma2(sz), self.beta(sq)

    def link_energy(self, z):
        """|z|_L1^2 = z^T L1 z (3.17) of the stacked z (p, 3): O(p) with a block-diagonal L1
        (sum_k z_k^T L1_k z_k), the full quadratic form otherwise."""
        return graph.stacked_quadratic(z, self.L1, self.l1_block_diagonal())

    def guidance_terms(self, eta, theta, t, links=None):
        """The guidance layer at once: x0, z, q, the activations, v_s, v_d (3.19) and
        theta_dot (3.20), (3.22), from the vessels' poses (a dict)."""
        x0 = self.frp(eta, t)
        z = self.sync_errors(x0)
        q = self.path_error(x0[self.leader], theta)
        s1, s2, b = self.activations(z, q, links)
        pd1 = self.path.d1(theta)
        vs = self.speed.v_s(theta, t)
        v_d = s1 * linalg3.matvec(self.A, q) + s2 * b * pd1 * vs
        omega = -2.0 * self.speed.mu(theta) * linalg3.quadratic(q, self.P, pd1)
        theta_dot = s2 * b * vs - omega
        return {"x0": x0, "z": z, "q": q, "sigma1": s1, "sigma2": s2, "beta": b, "v_s": vs, "v_d": v_d,
                "theta_dot": theta_dot}

    def guidance(self, eta, theta, t, links=None):
        """Common velocity input v_d (3.19) and theta_dot (3.20), (3.22) from the vessels' poses."""
        g = self.guidance_terms(eta, theta, t, links)
        return g["v_d"], g["theta_dot"]

    def guidance_along(self, eta, eta_dot, theta, t, links=None):
        """(guidance_terms, their time derivatives along (eta_dot, theta_dot, 1)): one
        linearization, so the guidance layer is evaluated once."""
        g, rate = jax.linearize(lambda e, th, tt: self.guidance_terms(e, th, tt, links), eta, theta, t)
        return g, rate(eta_dot, g["theta_dot"], unit_rate(t))

    def guidance_rates(self, eta, eta_dot, theta, t, links=None):
        """(v_d, v_d_dot, theta_dot): v_d_dot along (eta_dot, theta_dot, 1)."""
        g, rate = self.guidance_along(eta, eta_dot, theta, t, links)
        return g["v_d"], rate["v_d"], g["theta_dot"]

    def synchronization_input(self, eta, z, links=None):
        """alpha_i = -R(psi_i)^T sum_k b_ik gamma_k(z_k) (3.11), shape (r, 3).

        A lost link (availability 0 in `links`) contributes nothing to either end."""
        gam = self.potential.gradient(z)  # (p, 3)
        if links is not None:
            gam = gam * links[:, None]
        force = self.link_sums(gam)  # (r, 3), Earth frame
        return -rotate(eta[:, 2], force, transpose=True)

    def f2_given(self, eta_i, nu_i, v_d, l_i, l_dot_i):
        """f_2i = R(psi_i)^T (f_1i_dot + v_d) (Sec. 3.2.3.1) for given l_i, l_i_dot;
        f_1i_dot by a jvp along (R(psi_i) nu_i, l_i_dot)."""
        _, f1_dot = jax.jvp(self.frame_offset, (eta_i, l_i), (rotate(eta_i[..., 2], nu_i), l_dot_i))
        return rotate(eta_i[..., 2], f1_dot + v_d, transpose=True)

    def f2(self, eta_i, nu_i, v_d, t, i):
        """f_2i = R(psi_i)^T (f_1i_dot + v_d) (Sec. 3.2.3.1) with l_i(t) of the schedule."""
        l, l_dot = jax.jvp(self.formation, (t,), (unit_rate(t),))
        return self.f2_given(eta_i, nu_i, v_d, l[i], l_dot[i])

    def vessel_law(self, vessel, K_d, eta_i, nu_i, v_d, v_d_dot, alpha_i, t, i):
        """Control law (3.9) for one vessel, acceleration resolved as (3.60).

        Returns (tau_i, nu_dot_i (model), zeta_i).
        """
        jet = jax.tree_util.tree_map(lambda x: x[i], self.formation_jet(t))
        return self.vessel_law_given(vessel, K_d, eta_i, nu_i, v_d, v_d_dot, alpha_i, jet)

    def vessel_law_given(self, vessel, K_d, eta_i, nu_i, v_d, v_d_dot, alpha_i, jet_i):
        """`vessel_law` with the vessel's formation jet (l_i, l_i_dot, l_i_ddot) given:
        (tau_i, nu_dot_i, zeta_i) of `vessel_law_terms`."""
        c = self.vessel_law_terms(vessel, K_d, eta_i, nu_i, v_d, v_d_dot, alpha_i, jet_i)
        return c["tau"], c["nu_dot"], c["zeta"]

    def vessel_law_terms(self, vessel, K_d, eta_i, nu_i, v_d, v_d_dot, alpha_i, jet_i):
        """The control law (3.9) with its acceleration resolved (3.60), as a dict: tau, nu_dot,
        zeta and f_2i with its time derivative f2_dot along the resolved motion (Design 2's
        tracking laws read both, (3.95)).
        Also for all vessels at once: stacked `vessel`, K_d (r, 3, 3), eta_i, nu_i,
        alpha_i and the jet (r, 3), v_d and v_d_dot (3,) shared (no vmap over vessels).

        f_2i_dot = df_2i/dt along (R nu_i, nu_dot_i, v_d_dot, l_i_dot, l_i_ddot) is affine
        in nu_dot_i, and f_2i depends on nu_i only through the yaw rate r_i = psi_dot_i
        (f_1i of (3.1) depends on eta_i only through psi_i): f_2i_dot = f_2i_dot|_0 + d_i r_dot_i
        with d_i = df_2i/dr_i, each by one jvp of the linearization. (3.60) then reads
        (M_i - (M_i d_i) e_3^T) nu_dot_i = tau_0i - C_i nu_i - D_i nu_i, solved in closed form
        (`resolve_yaw_acceleration`).
        """
        l_i, l_dot_i, l_ddot_i = jet_i
        psi = eta_i[..., 2]
        eta_dot = rotate(psi, nu_i)
        f2, f2_lin = jax.linearize(self.f2_given, eta_i, nu_i, v_d, l_i, l_dot_i)
        zero, no_v = jnp.zeros_like(nu_i), jnp.zeros_like(v_d)
        f2_dot0 = f2_lin(eta_dot, zero, v_d_dot, l_dot_i, l_ddot_i)
        yaw = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], dtype=nu_i.dtype), nu_i.shape)
        d = f2_lin(zero, yaw, no_v, zero, zero)
        f2, f2_dot0, d = linalg3.materialize((f2, f2_dot0, d))
        zeta = nu_i - f2
        # Earth frame (Appendix D, (19)): K_d acts on x0_dot - v_d = R zeta, i.e. R^T K_d R on zeta;
        # for K_d = diag(a, a, b) the two forms coincide.
        if self.damping_frame == "earth":
            damp = rotate(psi, linalg3.matvec(K_d, rotate(psi, zeta)), transpose=True)
        else:
            damp = linalg3.matvec(K_d, zeta)
        base = vessel.damping_force(nu_i, f2) + vessel.coriolis_force(nu_i, f2) - damp + alpha_i
        tau0 = base + linalg3.matvec(vessel.M, f2_dot0)
        tau, nu_dot = resolve_yaw_acceleration(tau0, linalg3.matvec(vessel.M, d), vessel, nu_i)
        return {"tau": tau, "nu_dot": nu_dot, "zeta": zeta, "f2": f2, "f2_dot": f2_dot0 + d * nu_dot[..., 2:3]}

    # ------------------------------------------------------------- closed loop
    def coordination(self, t, eta, nu, theta, extra_input=None, links=None):
        """Design 1's guidance (3.19)-(3.22) and vessel laws (3.9) for vessels at (eta, nu).

        `extra_input` (r, 3) is added to alpha_i in every vessel law: Design 2 passes
        its attraction term delta_vi (3.83) here. `links` (p,): availability of each
        link (faults.LinkLoss). Returns a dict with the kinematics
        (eta_dot), the guidance (x0, z, q, v_d, v_d_dot, theta_dot), the commanded tau,
        the model acceleration nu_dot of (3.60), zeta, and the diagnostic `signals`.
        """
        eta_dot = rotate(eta[:, 2], nu)
        g, rate = self.guidance_along(eta, eta_dot, theta, t, links)
        g, rate = linalg3.materialize((g, rate))  # read by every vessel law: computed once
        z, q, v_d, v_d_dot, theta_dot = g["z"], g["q"], g["v_d"], rate["v_d"], g["theta_dot"]
        alpha = self.synchronization_input(eta, z, links)
        inputs = alpha if extra_input is None else alpha + extra_input
        law = self.vessel_law_terms(self.vessels, self.K_d, eta, nu, v_d, v_d_dot, inputs, self.formation_jet(t))
        tau, nu_dot, zeta = law["tau"], law["nu_dot"], law["zeta"]
        signals = {
            "x0": g["x0"],
            "z": z,
            "q": q,
            "zeta": zeta,
            "v_d": v_d,
            "theta_dot": theta_dot,
            "v_s": g["v_s"],
            "path_speed": theta_dot * self.path.speed_norm(theta),  # speed of p_d(theta) [m/s]
            "p_d": self.path(theta),
            "U_d": self.speed.U_d(t),
            "sigma1": g["sigma1"],
            "sigma2": g["sigma2"],
            "beta": g["beta"],
        }
        return {"eta_dot": eta_dot, "theta_dot": theta_dot, "tau_command": tau, "nu_dot": nu_dot, "zeta": zeta,
                "z": z, "q": q, "v_d": v_d, "v_d_dot": v_d_dot, "f2": law["f2"], "f2_dot": law["f2_dot"],
                "signals": signals}

    def sync_lyapunov(self, z, zeta):
        """V_{z,zeta} of (3.44): sum_k P_k(z_k) + sum_i 1/2 zeta_i^T M_i zeta_i."""
        return jnp.sum(jax.vmap(self.potential)(z)) + 0.5 * quadratic_sum(zeta, self.vessels.M)

    def control(self, t, y, sensed):
        """Design 1's controller: (3.9) for every vessel, theta_dot (3.20)."""
        eta, nu, theta = y["eta"], y["nu"], y["theta"]
        c = self.coordination(t, eta, nu, theta, links=sensed.links)
        sig = c["signals"]
        return Control(
            tau=c["tau_command"],
            derivative={"theta": c["theta_dot"]},
            signals=sig,
            lyapunov=self.sync_lyapunov(c["z"], c["zeta"]),
            lyapunov_rate_bound=-quadratic_sum(c["zeta"], self.damping_gains(eta)),  # (3.46)
            formation_error=jnp.max(jnp.abs(c["z"])),
            path_error=jnp.max(jnp.abs(c["q"])),
            path_following=sig["sigma2"] * sig["beta"],
        )

    def quadratic_errors(self, signals):
        """(z^T L1 z, q^T P q) of z (3.12), all links stacked, and q (3.15)."""
        z = signals["z"].reshape(-1)
        return z @ self.L1 @ z, signals["q"] @ self.P @ signals["q"]

    def damping_gains(self, eta):
        """K_d as it acts on zeta_i: K_di (body frame) or R(psi_i)^T K_di R(psi_i) (Earth frame)."""
        if self.damping_frame == "earth":
            Rs = jax.vmap(rotation)(eta[:, 2])
            return jnp.einsum("rji,rjk,rkl->ril", Rs, self.K_d, Rs)
        return self.K_d

    @property
    def n_links(self):
        return self.B.shape[1]

    @property
    def schedule_times(self):
        return jnp.concatenate([self.formation.times, self.speed.U_d.times])

    def initial_state(self, eta0, nu0, theta0):
        return {"eta": jnp.asarray(eta0, float), "nu": jnp.asarray(nu0, float), "theta": jnp.asarray(theta0, float)}
