"""Gain sensitivities by autodiff through the solve agree with central finite differences."""

from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax.cases import load_scenario
from formation_jax.experiments.sensitivity import cost_and_gradient, integrated_error, log_sensitivity
from formation_jax.simulate import SolverSettings, solve

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
TS = jnp.linspace(0.0, 40.0, 41)
SET = SolverSettings(solver="Tsit5", rtol=1e-10, atol=1e-10, max_steps=20000)


def test_reverse_and_forward_mode_match_finite_differences():
    sc = load_scenario(CONFIGS / "design1_case2.toml")
    d, y0 = sc.design, sc.y0
    cost = integrated_error("z")
    where = lambda des: (des.A, des.potential.a)  # noqa: E731
    J, (gA, ga) = eqx.filter_jit(lambda dd: cost_and_gradient(dd, y0, TS, SET, cost, where))(d)
    Jf, (gA_f, ga_f) = eqx.filter_jit(lambda dd: cost_and_gradient(dd, y0, TS, SET, cost, where, mode="forward"))(d)
    assert float(J) == pytest.approx(float(Jf), rel=1e-12)

    @eqx.filter_jit
    def Jof(a_k):
        dd = eqx.tree_at(lambda x: x.potential.a, d, a_k)
        return cost(dd, solve(dd, y0, TS, SET))

    h = 1e-4 * 3000.0
    fd = (float(Jof(3000.0 + h)) - float(Jof(3000.0 - h))) / (2 * h)
    # central differences have O(h^2) truncation and ~rtol/h noise: 1e-5 relative is ample
    assert float(ga) == pytest.approx(fd, rel=1e-5)
    # both differentiate the discretized solve; they differ only in how the adaptive
    # step-size choice enters the derivative (measured: 2e-7 relative at rtol 1e-10)
    assert float(ga_f) == pytest.approx(float(ga), rel=1e-6)
    np.testing.assert_allclose(np.asarray(gA_f), np.asarray(gA), rtol=1e-5, atol=1e-9 * abs(float(J)))
    # the synchronization gain a_k speeds up agreement: a larger a_k lowers the integrated |z|^2
    assert float(ga) < 0
    ls = log_sensitivity((d.A, 3000.0), (gA, ga))
    assert float(ls[1]) == pytest.approx(3000.0 * float(ga))
