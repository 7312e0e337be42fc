"""Design 3 scenarios for the tests, with the thesis parameters of Sec. 3.4.6 (see CASES.md).

Independent of the TOML edge on purpose (as helpers_design1.py).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from formation_jax import schedules, vessel
from formation_jax.activation import Exponential
from formation_jax.designs.los_maneuvering import LosManeuvering
from formation_jax.paths import SineWave

# Thesis Sec. 3.4.6 (line ~1898 of thesis.txt)
A1 = -1e-3 * np.diag([1.0, 1.0, 25.0])
P1 = 1e3 * np.diag([2.0, 2.0, 150.0])
K_D = 1e4 * np.diag([5.0, 5.0, 60.0])
A_ZETA = 1e3 * np.eye(3)
L0 = np.diag([1.0, 1.0, 1000.0])
GAINS = dict(mu_theta=1e-2, mu_zeta=2.1021e-5, rho=1e-4, k_zeta3=0.015, Delta=50.0)
SIGMA_RATE = 0.2
SINE = dict(amplitude=100.0, wavelength=800.0, offset=(100.0, 100.0))

FORMATION_D31 = np.array([[0.0, 80.0, 0.0], [0.0, 0.0, 0.0], [0.0, -80.0, 0.0]])
ETA0_D31 = np.array([[-760.0, 85.0, -3 * np.pi / 4], [-780.0, 200.0, -9 * np.pi / 10], [-745.0, 300.0, -7 * np.pi / 6]])
ZETA0_D31 = np.array([-700.0, 180.0, -np.pi])
THETA0_D31 = 10.0

FORMATION_D32 = np.array([[-130.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-65.0, 0.0, 0.0]])
FORMATION_D32_NEW = np.array([[-40.0, 80.0, 0.0], [0.0, 0.0, 0.0], [-40.0, -80.0, 0.0]])
ETA0_D32 = np.array([[-967.4, 95.3, 11 * np.pi / 60], [-825.7, 107.4, np.pi / 12], [-900.4, 77.0, -np.pi / 12]])
ZETA0_D32 = np.array([-780.0, 130.0, np.pi / 12])
THETA0_D32 = -100.0


def design3(
    *,
    formation=FORMATION_D31,
    formation_changes=(),
    U_d=3.0,
    relative_heading=False,
    omega_l=100.0,
    sigma2_floor=0.0,
    disturbance=None,
    **overrides,
) -> LosManeuvering:
    r = formation.shape[0]
    stack = lambda m: jnp.asarray(np.broadcast_to(m, (r, 3, 3)).copy())
    kw = dict(
        vessels=vessel.stack([vessel.waterfall()] * r),
        path=SineWave(**SINE),
        formation=schedules.steps(formation, list(formation_changes), order=3),
        U_d=schedules.constant(U_d),
        A1=stack(A1),
        P1=stack(P1),
        K_d=stack(K_D),
        A_zeta=jnp.asarray(A_ZETA),
        L=jnp.asarray(np.kron(np.eye(r), L0)),
        sigma1=Exponential(SIGMA_RATE),
        sigma2=Exponential(SIGMA_RATE, sigma2_floor),
        sigma3=Exponential(SIGMA_RATE),
        omega_l=omega_l,
        relative_heading=relative_heading,
        disturbance=jnp.zeros(3) if disturbance is None else jnp.asarray(disturbance, float),
        **GAINS,
    )
    kw.update(overrides)
    return LosManeuvering(**kw)


def case1():
    d = design3()
    y0 = d.initial_state(ETA0_D31, np.zeros((3, 3)), THETA0_D31, ZETA0_D31)
    return d, y0


def case2(change_time=500.0, bandwidth=0.05):
    d = design3(
        formation=FORMATION_D32,
        formation_changes=[(change_time, FORMATION_D32_NEW, bandwidth)],
        U_d=4.0,
        relative_heading=True,
    )
    y0 = d.initial_state(ETA0_D32, np.zeros((3, 3)), THETA0_D32, ZETA0_D32)
    return d, y0
