"""3-DOF vessel model (thesis eq. 2.5 / 2.9, Appendix B).

    eta_dot = R(psi) nu                                   (2.5a)
    M nu_dot + D(nu) nu + C(nu) nu = tau + R(psi)^T b      (2.5b), (2.9b)

with D(nu) = D_L + D_u|u| + D_v|v| + D_r|r| (B.3) and C(nu) computed from the
mass matrix as in (B.10).

`abs_eps` > 0 replaces |x| in (B.3) by sqrt(x^2 + abs_eps^2), a C-infinity
damping for gradients through the solve (docs/sensitivity.md, "The gradient
remedy"); the default 0 is the thesis's model.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from . import linalg3
from .fields import array_field
from .kinematics import rotate


class Vessel(eqx.Module):
    """Model matrices of one fully actuated surface vessel (all 3x3)."""

    M: jnp.ndarray = array_field()
    D_L: jnp.ndarray = array_field()
    D_u: jnp.ndarray = array_field()
    D_v: jnp.ndarray = array_field()
    D_r: jnp.ndarray = array_field()
    abs_eps: float = eqx.field(static=True, default=0.0)  # smooth |x| of (B.3) when > 0

    def speed_magnitudes(self, nu):
        """(|u|, |v|, |r|), the weights of D_u, D_v, D_r in (B.3); shape of nu. With
        abs_eps > 0 each |x| is sqrt(x^2 + abs_eps^2) (smooth, for gradients)."""
        if self.abs_eps > 0:
            return jnp.sqrt(nu * nu + self.abs_eps**2)
        return jnp.abs(nu)

    def damping(self, nu):
        """D(nu) of (B.3); with abs_eps > 0 each |x| is sqrt(x^2 + abs_eps^2)."""
        return self.damping_matrices(nu)

    def coriolis(self, nu):
        """C(nu), skew-symmetric (2.8), from the mass matrix (B.10).

        With p = M nu, C = [[0, 0, -p_2], [0, 0, p_1], [p_2, -p_1, 0]]; for the
        mass matrix structure of Appendix B (M_12 = M_13 = 0) this is exactly (B.10).
        """
        p = self.M @ nu
        z = jnp.zeros_like(p[0])
        return jnp.array([[z, z, -p[1]], [z, z, p[0]], [p[1], -p[0], z]])

    def coriolis_force(self, nu, w=None):
        """C(nu) w (default w = nu), elementwise: with p = M nu,
        C w = (-p_2 w_3, p_1 w_3, p_2 w_1 - p_1 w_2) (B.10)."""
        w = nu if w is None else w
        p = linalg3.matvec(self.M, nu)
        return jnp.stack([-p[..., 1] * w[..., 2], p[..., 0] * w[..., 2], p[..., 1] * w[..., 0] - p[..., 0] * w[..., 1]],
                         axis=-1)

    def damping_force(self, nu, w=None):
        """D(nu) w (default w = nu) of (B.3), elementwise:
        D_L w + |u| D_u w + |v| D_v w + |r| D_r w (each product skips the matrix's zero
        entries when they are known at trace time, linalg3)."""
        w = nu if w is None else w
        a = self.speed_magnitudes(nu)
        force = linalg3.matvec(self.D_L, w)
        for k, D in enumerate((self.D_u, self.D_v, self.D_r)):
            Dn = linalg3.known(D)
            if Dn is not None and not np.any(Dn):
                continue
            force = force + a[..., k:k + 1] * linalg3.matvec(D, w)
        return force

    def damping_matrices(self, nu):
        """D(nu) (..., 3, 3) for nu (..., 3): `damping` for any leading axes."""
        a = self.speed_magnitudes(nu)[..., None, None]
        return self.D_L + self.D_u * a[..., 0, :, :] + self.D_v * a[..., 1, :, :] + self.D_r * a[..., 2, :, :]

    def acceleration(self, psi, nu, tau, b=None):
        """nu_dot from (2.9b): M^-1 (tau + R(psi)^T b - C(nu) nu - D(nu) nu)."""
        force = tau - self.coriolis_force(nu) - self.damping_force(nu)
        if b is not None:
            force = force + rotate(psi, jnp.broadcast_to(b, force.shape), transpose=True)
        return linalg3.solve(self.M, force)


def kinematics(eta, nu):
    """eta_dot = R(psi) nu (2.5a)."""
    return rotate(eta[..., 2], nu)


# "MS The Waterfall", Breivik et al. (2010), thesis Appendix B (B.4)-(B.9).
_M_R = 1e7 * np.array(
    [
        [0.026267070914126, 0.0, 0.0],
        [0.0, 0.026267070914126, -0.127532446870796],
        [0.0, -0.127532446870796, 3.632552946785921],
    ]
)
_M_A = 1e7 * np.array(
    [
        [0.001254155924657, 0.0, 0.0],
        [0.0, 0.050080510599731, 0.053729323885923],
        [0.0, 0.053729323885923, 3.058410000661727],
    ]
)
_D_L = 1e6 * np.array(
    [
        [0.000024881864101, 0.0, 0.0],
        [0.0, 0.009865273373387, 0.001374903311471],
        [0.0, 0.000710605692916, 2.813354837263425],
    ]
)
_D_U = 1e6 * np.array(
    [
        [0.002375323545585, 0.0, 0.0],
        [0.0, 0.008842970679035, 0.0],
        [0.0, 0.111773504851143, 6.047977827568305],
    ]
)
_D_V = 1e7 * np.array(
    [
        [0.0, 0.0, 0.0],
        [0.0, 0.000282988598239, 0.013494819354102],
        [0.0, 0.0, 1.188650447871845],
    ]
)
_D_R = 1e8 * np.array(
    [
        [0.0, 0.0, 0.0],
        [0.0, 0.009537450243184, 0.0],
        [0.0, 0.0, 1.562879800522891],
    ]
)

WATERFALL_MATRICES = {
    "M": _M_R + _M_A,
    "D_L": _D_L,
    "D_u": _D_U,
    "D_v": _D_V,
    "D_r": _D_R,
}


def waterfall() -> Vessel:
    """The "MS The Waterfall" model of Appendix B: M = M_R + M_A (B.2)."""
    return Vessel(**{k: np.asarray(v) for k, v in WATERFALL_MATRICES.items()})


PRESETS = {"waterfall": waterfall}


def stack(vessels: list[Vessel]) -> Vessel:
    """Stack r vessel models into one Vessel whose fields have a leading axis r."""
    return Vessel(*[np.stack([np.asarray(getattr(v, f)) for v in vessels]) for f in ("M", "D_L", "D_u", "D_v", "D_r")])
