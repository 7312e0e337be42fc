"""An explicit solver steps the closed loop's state as one vector (simulate.FlatState): the
round trip is exact, a vector field that returns another structure is refused, and the
solve equals the one over the structured state to rounding, on the same steps."""

from __future__ import annotations

from pathlib import Path

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax.cases import scenario_from_text
from formation_jax.simulate import FlatState, SolverSettings, integrate

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.unit
def test_ravel_and_unravel_are_exact_inverses():
    rng = np.random.default_rng(0)
    tree = {"eta": jnp.asarray(rng.normal(size=(3, 3))), "theta": jnp.asarray(0.25),
            "acc": jnp.asarray(rng.normal(size=(2,))), "x": {"nu": jnp.asarray(rng.normal(size=(3, 3)))}}
    flat = FlatState(tree)
    v = flat.ravel(tree)
    assert v.shape == (9 + 1 + 2 + 9,)
    back = flat.unravel(v)
    for k in ("eta", "theta", "acc"):
        assert back[k].shape == tree[k].shape
        np.testing.assert_array_equal(back[k], tree[k])
    np.testing.assert_array_equal(back["x"]["nu"], tree["x"]["nu"])


@pytest.mark.unit
def test_a_derivative_of_another_structure_is_refused():
    flat = FlatState({"eta": jnp.zeros((2, 3)), "theta": jnp.zeros(())})
    with pytest.raises(ValueError, match="the vector field returned a state of structure"):
        flat.ravel({"eta": jnp.zeros((2, 3))})


def test_flat_solve_equals_the_structured_one():
    text = (ROOT / "configs" / "design1_case1.toml").read_text().replace("t_final = 1000.0", "t_final = 60.0")
    sc = scenario_from_text(text)
    d, y0 = sc.design, sc.y0
    ts = jnp.linspace(0.0, 60.0, 13)
    st = SolverSettings(solver="Tsit5", rtol=1e-8, atol=1e-8)

    def run(flatten):
        return integrate(d.vector_field, y0, ts, st, d.jump_times, diffrax.SaveAt(ts=ts), flatten=flatten)

    a, b = run(True), run(False)
    assert int(a.stats["num_steps"]) == int(b.stats["num_steps"]) > 10
    assert set(a.ys) == set(b.ys) == set(y0)
    for k in y0:
        assert a.ys[k].shape == b.ys[k].shape == (13, *np.shape(y0[k]))
        np.testing.assert_allclose(a.ys[k], b.ys[k], rtol=1e-9, atol=1e-9, err_msg=k)
    # the vessels moved: the comparison is not between two copies of the initial state
    assert float(jnp.max(jnp.abs(a.ys["eta"][-1] - a.ys["eta"][0]))) > 10.0
