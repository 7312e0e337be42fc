"""Design 2 scenarios for the tests, with the thesis parameters of Sec. 3.3.8 (see CASES.md).

Independent of the config layer, like helpers_design1: the virtual vessels'
guidance is built by helpers_design1.design1 (Design 1 with K_d = K_dv).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from formation_jax.faults import EstimatorFreeze, Faults

from formation_jax import vessel
from formation_jax.designs.closed_loop_guidance import ClosedLoopGuidance
from formation_jax.paths import Circle

from helpers_design1 import design1

# Sec. 3.3.8 (line ~1400 of thesis.txt)
K_DV = 1e4 * np.diag([5.0, 5.0, 1000.0])
K_D = 1e4 * np.diag([5.0, 5.0, 2.0])
K_P = 1e3 * np.diag([3.0, 3.0, 60.0])
GAMMA = 1e4 * np.diag([3.0, 3.0, 80.0])
LAMBDA = 0.1 * np.eye(3)
B_TRUE = np.array([-1e5, 1e5, 1e6])
SIGMA_RATE = 0.25
FORMATION3 = np.array([[0.0, 90.0, 0.0], [0.0, 0.0, 0.0], [0.0, -90.0, 0.0]])
ETA0 = np.array([[-106.1, 627.8, 5 * np.pi / 12], [-45.3, 561.3, np.pi / 4], [49.5, 472.2, np.pi / 2]])
THETA0 = 3300.0
U_D = 4.0


def circle():
    return Circle(R=800.0, k=1.0 / 800.0)


def design2(
    r: int = 3,
    *,
    disturbance=B_TRUE,
    K_d=K_D,
    K_p=K_P,
    Lambda=LAMBDA,
    Gamma=GAMMA,
    K_dv=K_DV,
    freeze_times=None,
    formation=FORMATION3,
    formation_changes=(),
    U_d=U_D,
    U_d_changes=(),
    path=None,
    sigma_rate=SIGMA_RATE,
    faults=None,
    **guidance_kw,
) -> ClosedLoopGuidance:
    """A Design 2 instance with the Sec. 3.3.8 parameters, overridable one by one."""
    path = circle() if path is None else path
    g = design1(
        r,
        formation=formation if r == 3 else None,
        formation_changes=formation_changes,
        U_d=U_d,
        U_d_changes=U_d_changes,
        K_d=K_dv,
        sigma_rate=sigma_rate,
        path=path,
        **guidance_kw,
    )

    def per_vessel(M):
        return jnp.asarray(np.broadcast_to(np.asarray(M, float), (r, 3, 3)))

    if freeze_times is not None:  # estimator freeze per vessel (inf = never), as EstimatorFreeze faults
        ft = np.asarray(freeze_times, float)
        items = tuple(EstimatorFreeze(mask=np.eye(r)[i], start=ft[i]) for i in range(r) if np.isfinite(ft[i]))
        faults = Faults(items + (() if faults is None else tuple(faults.items)))
    kw = {} if faults is None else {"faults": faults}
    return ClosedLoopGuidance(
        guidance=g,
        vessels=vessel.stack([vessel.waterfall()] * r),
        K_d=per_vessel(K_d),
        K_p=per_vessel(K_p),
        Lambda=per_vessel(Lambda),
        Gamma=per_vessel(Gamma),
        disturbance=jnp.asarray(disturbance, float),
        **kw,
    )


def case_state(design: ClosedLoopGuidance):
    """The Sec. 3.3.8 initial state: nu = 0, b_hat = 0, virtual vessels on the real ones, theta0 = 3300."""
    return design.initial_state(ETA0, np.zeros((3, 3)), THETA0)


def random_state(rng: np.random.Generator, r: int = 3, *, spread=60.0, speed=2.0, center=(0.0, 700.0), offset=5.0):
    """A random Design 2 state: real vessels near `center`, virtual vessels within `offset` m of them,
    random velocities, bias estimates of the order of the true b."""
    eta = np.column_stack(
        [
            center[0] + spread * rng.uniform(-1, 1, r),
            center[1] + spread * rng.uniform(-1, 1, r),
            rng.uniform(-np.pi, np.pi, r),
        ]
    )
    nu = np.column_stack([speed * rng.normal(size=r), 0.5 * speed * rng.normal(size=r), 0.02 * rng.normal(size=r)])
    eta_v = eta + np.column_stack([offset * rng.normal(size=(r, 2)), 0.1 * rng.normal(size=r)])
    nu_v = nu + np.column_stack([0.5 * rng.normal(size=(r, 2)), 0.01 * rng.normal(size=r)])
    b_hat = B_TRUE[None, :] * (1.0 + 0.3 * rng.normal(size=(r, 3)))
    theta = rng.uniform(0.0, 2 * np.pi * 800.0)
    return {
        "eta": jnp.asarray(eta),
        "nu": jnp.asarray(nu),
        "eta_v": jnp.asarray(eta_v),
        "nu_v": jnp.asarray(nu_v),
        "theta": jnp.asarray(theta),
        "b_hat": jnp.asarray(b_hat),
    }
