"""Design 1 scenarios for the tests, with the thesis parameters of Sec. 3.2.6 (see CASES.md).

Kept independent of the config layer (formation_jax.cases/config) on purpose: the
tests of the foundation and of Design 1 should not depend on the TOML edge.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from formation_jax import schedules, vessel
from formation_jax.activation import Exponential, One, QuadraticPotential
from formation_jax.designs.group_agreement import GroupAgreement
from formation_jax.graph import check_assumption1, incidence_matrix
from formation_jax.paths import Ellipse
from formation_jax.speed import SpeedAssignment

# Thesis Sec. 3.2.6 (line ~908 of thesis.txt)
K_D = 1e4 * np.diag([6.5, 6.5, 1300.0])
A = np.diag([-0.02, -0.02, -0.03])
P = 1.5e-2 * np.diag([1.0, 1.0, 1e-5])
L0 = np.diag([1.0, 1.0, 2500.0])
POTENTIAL = (3000.0, 6e5)  # a_k, b_k of (3.62)
SIGMA_RATE = 2.5  # sigma_1 = sigma_2 = exp(-2.5 s)
ELLIPSE = dict(R1=800.0, R2=600.0, k=1.0 / 800.0)

# r = 3: vessel 1 the positive end of both links, vessel 3 the acting leader
EDGES3 = [(1, 2), (1, 3)]
FORMATION3 = np.array([[0.0, 80.0, 0.0], [0.0, 0.0, 0.0], [0.0, -80.0, 0.0]])
# D1-1 initial state (line ~916)
ETA0_D11 = np.array(
    [[80.3, 831.0, -7 * np.pi / 30], [27.6, 782.1, -np.pi / 3], [-94.3, 753.3, -np.pi / 2]]
)
THETA0_D11 = 4200.0

# r = 5: a tree that is not a star, leader vessel 5; a transversal line 40 m apart
EDGES5 = [(1, 2), (1, 3), (3, 4), (4, 5)]
FORMATION5 = np.array([[0.0, 80.0, 0.0], [0.0, 40.0, 0.0], [0.0, 0.0, 0.0], [0.0, -40.0, 0.0], [0.0, -80.0, 0.0]])


def design1(
    r: int = 3,
    *,
    edges=None,
    formation=None,
    formation_changes=(),
    U_d=3.0,
    U_d_changes=(),
    beta=None,
    L2=None,
    K_d=None,
    A_mat=None,
    P_mat=None,
    potential=None,
    sigma_rate=SIGMA_RATE,
    leader=None,
    path=None,
    disturbance=None,
) -> GroupAgreement:
    """A Design 1 instance with the thesis parameters, overridable one by one.

    formation_changes: list of (time, new (r, 3) formation, bandwidth), third-order filter (Assumption 2).
    U_d_changes: list of (time, new speed, bandwidth), second-order filter (Assumption 3).
    leader: 1-based vessel number of the acting leader (default: the last vessel, as the thesis's vessel 3).
    """
    if edges is None:
        edges = {3: EDGES3, 5: EDGES5}[r]
    if formation is None:
        formation = {3: FORMATION3, 5: FORMATION5}[r]
    check_assumption1(edges, r)
    p = len(edges)
    K_d = np.broadcast_to(K_D if K_d is None else np.asarray(K_d), (r, 3, 3))
    return GroupAgreement(
        vessels=vessel.stack([vessel.waterfall()] * r),
        B=jnp.asarray(incidence_matrix(edges, r)),
        path=Ellipse(**ELLIPSE) if path is None else path,
        formation=schedules.steps(formation, list(formation_changes), order=3),
        speed=SpeedAssignment(
            path=Ellipse(**ELLIPSE) if path is None else path,
            U_d=schedules.steps(U_d, list(U_d_changes), order=2),
            mu_gain=1.0,
        ),
        K_d=jnp.asarray(K_d),
        A=jnp.asarray(A if A_mat is None else A_mat),
        P=jnp.asarray(P if P_mat is None else P_mat),
        L1=jnp.asarray(np.kron(np.eye(p), L0)),
        L2=jnp.asarray(np.zeros((3, 3)) if L2 is None else L2),
        potential=QuadraticPotential(*POTENTIAL) if potential is None else potential,
        sigma1=Exponential(sigma_rate),
        sigma2=Exponential(sigma_rate),
        beta=One() if beta is None else beta,
        disturbance=jnp.zeros(3) if disturbance is None else jnp.asarray(disturbance, float),
        leader=(r if leader is None else leader) - 1,
    )


def d11_state(design: GroupAgreement):
    """The D1-1 initial state (nu = 0, theta0 = 4200)."""
    return design.initial_state(ETA0_D11, np.zeros((3, 3)), THETA0_D11)


def random_state(rng: np.random.Generator, r: int, *, spread=60.0, speed=2.0, center=(0.0, 700.0)):
    """A random state near the path: positions within `spread` m of `center`,
    headings in [-pi, pi], velocities of order `speed`, theta in [0, 2 pi 800)."""
    eta = np.column_stack(
        [
            center[0] + spread * rng.uniform(-1, 1, r),
            center[1] + spread * rng.uniform(-1, 1, r),
            rng.uniform(-np.pi, np.pi, r),
        ]
    )
    nu = np.column_stack([speed * rng.normal(size=r), 0.5 * speed * rng.normal(size=r), 0.02 * rng.normal(size=r)])
    theta = rng.uniform(0.0, 2 * np.pi * 800.0)
    return {"eta": jnp.asarray(eta), "nu": jnp.asarray(nu), "theta": jnp.asarray(theta)}


def random_spd(rng: np.random.Generator, scale, spread=0.5):
    """A random symmetric positive definite 3x3 matrix of magnitude ~ diag(scale)."""
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    lam = np.exp(spread * rng.normal(size=3))
    s = np.sqrt(np.asarray(scale, float))
    return (s[:, None] * (Q @ np.diag(lam) @ Q.T) * s[None, :])
