"""Speed assignment along the path (Sec. 3.2.6):

    v_s(theta, t) = U_d(t) / |p_d^theta(theta)|,   mu(theta) = mu_0 / |p_d^theta(theta)|

so that U_d is a speed in m/s along the path whatever its parameterization, and
the gradient update of theta (3.22) is normalized likewise.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .fields import array_field
from .paths import Path
from .schedules import Schedule


class SpeedAssignment(eqx.Module):
    path: Path
    U_d: Schedule
    mu_gain: jnp.ndarray = array_field(default=1.0)

    def v_s(self, theta, t):
        return self.U_d(t) / self.path.speed_norm(theta)

    def mu(self, theta):
        return self.mu_gain / self.path.speed_norm(theta)
