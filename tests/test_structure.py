"""Declared structure, no solve: diffrax result codes by public name, the designs' declared
Dataset dims, the faults' abstract/final pattern, numeric fields as array leaves."""

from __future__ import annotations

from typing import ClassVar

import diffrax
import equinox as eqx
import helpers_design1 as h1
import helpers_design2 as h2
import helpers_design3 as h3
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax import faults as F
from formation_jax import results
from formation_jax.experiments.batch import failure_reasons
from formation_jax.simulate import RESULT_NAMES, reason_for, result_code

pytestmark = pytest.mark.unit


def test_result_codes_are_the_public_items_in_order():
    for i, name in enumerate(RESULT_NAMES):
        assert int(result_code(getattr(diffrax.RESULTS, name))) == i, name
    # traced and batched results pass through (a study's vmap)
    items = jnp.stack([jnp.asarray(0), jnp.asarray(1)])
    codes = jax.vmap(lambda k: result_code(diffrax.RESULTS.where(k == 0, diffrax.RESULTS.successful,
                                                                   diffrax.RESULTS.max_steps_reached)))(items)
    assert codes.tolist() == [0, 1]
    assert failure_reasons([True, False, False, False], [0, 0, 1, 7]) == [
        "", "nonfinite_state", "max_steps_reached", "nonlinear_max_steps_reached"]
    assert "raise simulation.max_steps" in reason_for(False, RESULT_NAMES.index("max_steps_reached"))


def _design1():
    d = h1.design1()
    return d, h1.d11_state(d)


def _design2():
    d = h2.design2()
    return d, h2.case_state(d)


@pytest.mark.parametrize("case", [_design1, _design2, h3.case2], ids=["design1", "design2", "design3_relative_heading"])
def test_every_state_and_signal_has_declared_dims_that_fit(case):
    """Shapes never name a dimension: at_limit, a vector over the 3 vessels, is not on "dof"
    (the shape rule's (T, 3) -> dof made it so), and a link signal is on "link" whatever
    its length (3 links, as many as the dofs, stay links)."""
    design, y0 = case()
    sig = jax.eval_shape(design.evaluate, 0.0, y0)
    sig.pop("derivative")
    for name, leaf in list(y0.items()) + list(sig.items()):
        dims = results._dims(design, name, (7,) + tuple(np.shape(leaf)))
        assert name in design.dims and all(not d.startswith(name) for d in dims), (name, dims)  # declared
    assert results._dims(design, "at_limit", (7, 3)) == ("time", "vessel")
    if design.name != "design3":
        assert results._dims(design, "z", (7, 3, 3)) == ("time", "link", "dof")
    with pytest.raises(ValueError, match="does not fit its shape"):
        results._dims(design, "eta", (7, 3))
    assert results._dims(design, "not_a_signal", (7, 2)) == ("time", "not_a_signal_dim1")


def test_a_fault_kind_must_implement_what_it_alters():
    class Half(F.AbstractActuation):  # actuate and binds left abstract
        mask: jnp.ndarray
        start: jnp.ndarray = eqx.field(default=0.0, converter=jnp.asarray)
        end: jnp.ndarray = eqx.field(default=F.NEVER, converter=jnp.asarray)
        smooth: bool = eqx.field(static=True, default=False)
        sharpness: jnp.ndarray = eqx.field(default=10.0, converter=jnp.asarray)
        is_limit: ClassVar[bool] = False

    with pytest.raises(TypeError, match="abstract"):
        Half(jnp.ones(3))
    # every kind implements all four and declares whether it is a limit
    for kind in (F.Effectiveness, F.SurgeLimit, F.ForceLimit, F.EstimatorFreeze, F.LinkLoss):
        assert not getattr(kind, "__abstractmethods__", frozenset()), kind
        assert isinstance(kind.is_limit, bool)
    assert [k.is_limit for k in (F.Effectiveness, F.SurgeLimit, F.ForceLimit, F.EstimatorFreeze, F.LinkLoss)] == [
        False, True, True, False, False]


def test_numeric_fields_are_array_leaves_however_given():
    """Python floats in a hand-built design (Design 3's scalar gains, activation rates, path
    sizes) are arrays: filter_jit traces them, so two designs that differ only there share
    one compilation."""
    d = h3.design3()
    assert isinstance(d.mu_theta, np.ndarray) and isinstance(d.sigma1.rate, np.ndarray)
    assert isinstance(d.path.amplitude, np.ndarray) and d.path.offset.shape == (2,)
    assert all(eqx.is_array(x) for x in jax.tree_util.tree_leaves(d))
    traces = []

    @eqx.filter_jit
    def gain(design):
        traces.append(1)
        return design.mu_theta * design.sigma1.rate

    gain(d)
    gain(eqx.tree_at(lambda x: x.mu_theta, d, np.asarray(0.5)))
    assert len(traces) == 1


def test_a_field_given_tracers_is_built_under_jit():
    from formation_jax.paths import SineWave

    @jax.jit
    def position(x0):
        return SineWave(amplitude=100.0, wavelength=800.0, offset=(x0, 100.0)).position(jnp.asarray(0.0))

    np.testing.assert_allclose(np.asarray(position(5.0)), [5.0, 100.0])
