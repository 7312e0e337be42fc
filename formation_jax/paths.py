"""Parameterized paths p_d(theta) = (x_d, y_d, psi_d) (eq. 3.2, 3.3).

A path is an equinox module whose `position(theta)` returns (x_d, y_d); the
heading psi_d (3.3) is the four-quadrant arctangent of the tangent, and every
theta-derivative (p_d^theta, p_d^theta^2, p_d^theta^3) comes from forward-mode
autodiff, so a user-defined path needs nothing but its position function.
"""

from __future__ import annotations

import abc
from typing import Callable, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .fields import array_field
from .kinematics import cos_sin


class Path(eqx.Module):
    """Base class: subclasses implement `position(theta) -> array (2,)` and
    `sample_range`, and say whether they are `periodic` in theta."""

    # One period of a periodic path is its whole curve (plotting.path_xy draws that).
    periodic: eqx.AbstractClassVar[bool]

    @abc.abstractmethod
    def position(self, theta):
        """(x_d, y_d) at theta (3.2)."""

    def tangent(self, theta):
        """(x_d^theta, y_d^theta)."""
        return jax.jvp(self.position, (theta,), (jnp.ones_like(theta),))[1]

    def heading(self, theta):
        """psi_d(theta) = atan2(y_d^theta, x_d^theta) (3.3)."""
        d = self.tangent(theta)
        return jnp.arctan2(d[1], d[0])

    def __call__(self, theta):
        """p_d(theta) = col(x_d, y_d, psi_d) (3.2)."""
        p = self.position(theta)
        return jnp.concatenate([p, self.heading(theta)[None]])

    def d1(self, theta):
        """p_d^theta(theta) (3-vector), by autodiff."""
        return jax.jvp(self.__call__, (theta,), (jnp.ones_like(theta),))[1]

    def d2(self, theta):
        """p_d^theta^2(theta)."""
        return jax.jvp(self.d1, (theta,), (jnp.ones_like(theta),))[1]

    def d3(self, theta):
        """p_d^theta^3(theta)."""
        return jax.jvp(self.d2, (theta,), (jnp.ones_like(theta),))[1]

    def speed_norm(self, theta):
        """|(x_d^theta, y_d^theta)|: the metric that normalizes v_s and mu."""
        d = self.tangent(theta)
        return jnp.sqrt(d[0] ** 2 + d[1] ** 2)

    @abc.abstractmethod
    def sample_range(self):
        """theta interval over which Assumption 7 (tangent never zero) is checked."""


class Ellipse(Path):
    """x_d = x0 + R1 cos(k theta), y_d = y0 - R2 sin(k theta) (Sec. 3.2.6)."""

    R1: jnp.ndarray = array_field()
    R2: jnp.ndarray = array_field()
    k: jnp.ndarray = array_field()
    center: jnp.ndarray = array_field(default=(0.0, 0.0))  # (x0, y0)

    periodic: ClassVar[bool] = True

    def position(self, theta):
        c, s = cos_sin(self.k * theta)  # once per evaluation (kinematics.cos_sin)
        return jnp.stack([self.center[0] + self.R1 * c, self.center[1] - self.R2 * s])

    def sample_range(self):
        return (0.0, 2 * np.pi / abs(self.k))


def Circle(R: float, k: float, center=(0.0, 0.0)) -> Ellipse:
    """x_d = R cos(k theta), y_d = -R sin(k theta) (Sec. 3.3.8)."""
    return Ellipse(R1=R, R2=R, k=k, center=center)


class SineWave(Path):
    """x_d = x0 + amplitude sin(2 pi theta / wavelength), y_d = y0 + theta (Sec. 3.4.6)."""

    amplitude: jnp.ndarray = array_field()
    wavelength: jnp.ndarray = array_field()
    offset: jnp.ndarray = array_field(default=(0.0, 0.0))  # (x0, y0)

    periodic: ClassVar[bool] = True

    def position(self, theta):
        return jnp.stack(
            [
                self.offset[0] + self.amplitude * cos_sin(2 * jnp.pi * theta / self.wavelength)[1],
                self.offset[1] + theta * jnp.ones_like(theta),
            ]
        )

    def sample_range(self):
        return (0.0, abs(self.wavelength))


class StraightLine(Path):
    """p(theta) = start + theta * direction / |direction| (unit speed in theta)."""

    start: jnp.ndarray = array_field()  # (2,)
    direction: jnp.ndarray = array_field()  # (2,)

    periodic: ClassVar[bool] = False

    def position(self, theta):
        d = jnp.asarray(self.direction, dtype=float)
        d = d / jnp.linalg.norm(d)
        return jnp.asarray(self.start, dtype=float) + theta * d

    def sample_range(self):
        return (0.0, 1.0)


class UserPath(Path):
    """A path given as a JAX function theta -> (x_d, y_d)."""

    fn: Callable = eqx.field(static=True)
    theta_range: tuple = (-1000.0, 1000.0)

    periodic: ClassVar[bool] = False

    def position(self, theta):
        return jnp.asarray(self.fn(theta))

    def sample_range(self):
        return self.theta_range


class PathError(ValueError):
    """Raised for a path that violates the thesis's assumptions."""


@eqx.filter_jit
def _sample(path, method, thetas):
    return jax.vmap(getattr(path, method))(thetas)


def sample(path: Path, method: str, thetas):
    """path.<method>(theta) on a grid of thetas: one compiled evaluation (the config
    edge's checks would otherwise dispatch dozens of small eager operations)."""
    return _sample(path, method, jnp.asarray(thetas, dtype=float))


def check_regular(path: Path, theta_range=None, n: int = 2001, tol: float = 1e-9, name: str = "path"):
    """Assumption 7 / (3.3): the tangent (x_d^theta, y_d^theta) must never vanish.

    Samples the tangent norm on a grid over `theta_range` (default: the path's
    own range, one period for periodic paths) and raises PathError with the
    theta where it vanishes or is not finite.
    """
    lo, hi = theta_range if theta_range is not None else path.sample_range()
    thetas = np.linspace(float(lo), float(hi), n)
    norms = np.asarray(sample(path, "speed_norm", thetas))
    bad = ~np.isfinite(norms) | (norms <= tol)
    if bad.any():
        th = float(thetas[int(np.argmax(bad))])
        raise PathError(
            f"{name}: the path tangent |p_d^theta| vanishes or is not finite at theta = {th:g}; "
            "a path must have a nonzero, finite derivative everywhere (Assumption 7)"
        )
