"""Verner's pairs (formation_jax/solvers/verner.py): order of the solution and of the dense
output over fixed steps on problems with a known solution, the embedded error estimate's
order, a perturbed coefficient caught, and the config/--set edge."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import ClassVar

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax.solvers.verner import VERNER, Vern6

ROOT = Path(__file__).resolve().parents[1]
NOMINAL = {"Vern6": 6, "Vern7": 7}
T1 = 10.0


def field(t, y, args=None):
    """Non-autonomous and nonlinear: a' = a cos t (a = exp(sin t)); b' = |b|^2 J b (b = (cos t, sin t))."""
    r2 = y["b"][0] ** 2 + y["b"][1] ** 2
    return {"a": y["a"] * jnp.cos(t), "b": jnp.stack([-r2 * y["b"][1], r2 * y["b"][0]])}


def exact(t):
    t = jnp.asarray(t)
    return {"a": jnp.exp(jnp.sin(t)), "b": jnp.stack([jnp.cos(t), jnp.sin(t)], axis=-1)}


def _fixed(solver, h, ts):
    return diffrax.diffeqsolve(diffrax.ODETerm(field), solver, 0.0, T1, jnp.asarray(h), exact(0.0),
                               stepsize_controller=diffrax.ConstantStepSize(), saveat=diffrax.SaveAt(ts=ts),
                               max_steps=10_000)


def _err(ys, ts):
    ex = exact(ts)
    return max(float(jnp.max(jnp.abs(ys[k] - ex[k]))) for k in ys)


def _order(solver, hs, offset=0.0):
    """Slope of log(max error) against log(h) at the step ends (offset 0) or at points a
    fraction `offset` into steps (the dense output)."""
    errs = []
    for h in hs:
        ts = jnp.asarray((np.arange(int(round(T1 / h))) + (offset or 1.0)) * h)
        errs.append(_err(_fixed(solver, h, ts).ys, ts))
    return np.polyfit(np.log(hs), np.log(errs), 1)[0], errs


HS = T1 / np.array([40, 57, 80, 113])  # errors 1e-8 .. 1e-11, above the float64 floor


@pytest.mark.parametrize("name", sorted(VERNER))
def test_order_of_convergence_over_fixed_steps(name):
    """Measured order: Vern7 7.1 (within 0.3 of 7). Vern6 reads 6.35 here (6.9-7.2 on scalar
    problems), above its nominal 6: Verner's "efficient" pairs make the principal (order p + 1) error coefficients tiny
    (Vern6: b.c^6 - 1/7 = -8e-7), so the order-6 term stays below the order-7 one down to the
    float64 floor. A wrong coefficient drops the
    order to 1-5 (test_a_perturbed_weight_is_caught)."""
    p, errs = _order(VERNER[name](), HS)
    lo, hi = NOMINAL[name] - 0.3, NOMINAL[name] + (1.3 if name == "Vern6" else 0.3)
    assert lo < p < hi, (name, p, errs)


@pytest.mark.parametrize("name", sorted(VERNER))
def test_dense_output_is_the_hermite_cubic(name):
    """SaveAt(ts) 0.4 into each step: the cubic Hermite interpolation through y0, y1, k_1 and
    k_s has local error O(h^4), so the measured order is within 0.3 of 4, and it is far more
    accurate than a linear interpolation (order 2) would be."""
    p, errs = _order(VERNER[name](), T1 / np.array([25, 50, 100, 200]), offset=0.4)
    assert abs(p - 4.0) < 0.3, (name, p, errs)


@pytest.mark.parametrize("name", sorted(VERNER))
def test_embedded_estimate_has_the_lower_order(name):
    """The one-step error estimate (b_sol - b_embedded) . k shrinks like h^p (the embedded
    method's local error, p = nominal order): within 0.5 of it over h = 0.4 .. 0.1."""
    solver = VERNER[name]()
    term = diffrax.ODETerm(field)
    y0 = exact(0.3)
    ests = []
    hs = np.array([0.4, 0.2, 0.1])
    for h in hs:
        state = solver.init(term, 0.3, 0.3 + h, y0, None)
        _, y_err, *_ = solver.step(term, 0.3, 0.3 + h, y0, None, state, made_jump=False)
        ests.append(max(float(jnp.max(jnp.abs(v))) for v in jax.tree_util.tree_leaves(y_err)))
    p = np.polyfit(np.log(hs), np.log(ests), 1)[0]
    assert abs(p - NOMINAL[name]) < 0.5, (name, p, ests)


def test_a_perturbed_weight_is_caught():
    """A weight moved by 1e-4 (the first weight compensating, so the weights still sum to 1)
    breaks b.c = 1/2: the measured order falls below 3."""
    tab = Vern6.tableau
    b = tab.b_sol.copy()
    b[3] += 1e-4
    b[0] -= 1e-4
    bad = dataclasses.replace(tab, b_sol=b, b_error=b - (tab.b_sol - tab.b_error),
                              a_lower=tab.a_lower[:-1] + (b[:-1].copy(),))

    class Broken(Vern6):
        tableau: ClassVar[diffrax.ButcherTableau] = bad

    p, errs = _order(Broken(), HS)
    assert p < 3.0, (p, errs)


def test_adaptive_vern6_matches_the_exact_solution_with_fewer_steps_than_tsit5():
    """PID-controlled at rtol = atol = 1e-8: Vern6 and Vern7 reach the known solution to 1e-6
    and take fewer steps than Tsit5."""
    steps = {}
    for name, solver in (("Tsit5", diffrax.Tsit5()), ("Vern6", VERNER["Vern6"]()), ("Vern7", VERNER["Vern7"]())):
        sol = diffrax.diffeqsolve(diffrax.ODETerm(field), solver, 0.0, T1, None, exact(0.0),
                                  stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-8, dtmin=None),
                                  saveat=diffrax.SaveAt(t1=True), max_steps=10_000)
        assert _err(jax.tree_util.tree_map(lambda x: x[-1], sol.ys), jnp.asarray(T1)) < 1e-6, name
        steps[name] = int(sol.stats["num_steps"])
    assert steps["Vern6"] < steps["Tsit5"] and steps["Vern7"] < steps["Tsit5"], steps


@pytest.mark.parametrize("name", sorted(VERNER))
def test_the_config_and_set_accept_the_verner_solvers(name, tmp_path):
    from formation_jax.cases import load_scenario, scenario_from_text

    sc = load_scenario(ROOT / "configs" / "design1_case1.toml", [f"simulation.solver={name}"])
    assert sc.settings.solver == name and type(sc.settings.make_solver()).__name__ == name
    text = (ROOT / "configs" / "design2_case1.toml").read_text().replace('solver = "Tsit5"', f'solver = "{name}"')
    assert scenario_from_text(text).settings.solver == name
