"""The closed loop is traced once per solve structure (closed_loop.step is jitted), a design's
concrete arrays stay concrete inside that trace (their structural zeros are skipped,
linalg3.entries), a study's constants too, and eager calls share one compilation per design
structure with the same result as the jitted ones."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax import closed_loop, linalg3
from formation_jax.cases import scenario_from_text
from formation_jax.simulate import solve

ROOT = Path(__file__).resolve().parent.parent


def _scenario():
    text = (ROOT / "configs" / "design1_case1.toml").read_text().replace("t_final = 1000.0", "t_final = 5.0")
    return scenario_from_text(text)


def _count_step_traces(monkeypatch):
    calls = {"n": 0}
    inner = closed_loop._step

    def counted(design, t, y):
        calls["n"] += 1
        return inner(design, t, y)

    monkeypatch.setattr(closed_loop, "_step", counted)
    jax.clear_caches()  # a trace cached by an earlier test would hide the count
    return calls


def test_a_solve_traces_the_closed_loop_once(monkeypatch):
    sc = _scenario()
    calls = _count_step_traces(monkeypatch)
    # lowering builds the whole solve: diffrax evaluates the vector field ~13 times while tracing
    jax.jit(lambda d, y0: solve(d, y0, sc.ts, sc.settings)).lower(sc.design, sc.y0)
    assert calls["n"] == 1


def test_concrete_design_arrays_stay_known_inside_the_trace(monkeypatch):
    sc = _scenario()
    seen = {"known": 0, "unknown": 0}
    known = linalg3.known

    def probe(A):
        out = known(A)
        seen["known" if out is not None else "unknown"] += 1
        return out

    monkeypatch.setattr(linalg3, "known", probe)
    jax.clear_caches()
    # the design closed over (concrete), the state traced: every matrix the loop inspects is known
    jax.jit(lambda y: sc.design.vector_field(jnp.asarray(1.0), y)).lower(sc.y0)
    assert seen["known"] > 0 and seen["unknown"] == 0
    # the design traced: none is
    seen.update(known=0, unknown=0)
    jax.clear_caches()
    jax.jit(lambda d, y: d.vector_field(jnp.asarray(1.0), y)).lower(sc.design, sc.y0)
    assert seen["unknown"] > 0 and seen["known"] == 0


def test_eager_calls_share_one_compilation_and_equal_the_traced_ones(monkeypatch):
    """Eager calls pass the design's arrays as arguments: two designs that differ only in
    values (a gain) share one trace, and each result equals the jitted evaluation's."""
    import equinox as eqx

    sc = _scenario()
    calls = _count_step_traces(monkeypatch)
    t = jnp.asarray(2.0)
    other = eqx.tree_at(lambda d: d.potential.a, sc.design, 2.0 * sc.design.potential.a)
    for design in (sc.design, other):
        eager = design.vector_field(t, sc.y0)
        traced = jax.jit(lambda d, y: d.vector_field(t, y))(design, sc.y0)
        for k in eager:
            np.testing.assert_allclose(np.asarray(traced[k]), np.asarray(eager[k]), rtol=1e-13, atol=1e-13)
    assert calls["n"] == 1  # eager and jitted calls alike: the same arguments' shapes, one trace
    a, b = sc.design.vector_field(t, sc.y0), other.vector_field(t, sc.y0)
    assert any(not np.allclose(np.asarray(a[k]), np.asarray(b[k])) for k in a)  # the gain did act


@pytest.mark.unit
def test_a_studys_constants_are_known_inside_its_traced_block():
    """batch.Constants.merge runs inside the vmapped, jitted block: the shared leaves must reach
    the design as concrete arrays (jnp.asarray there would give a tracer), the varied ones traced."""
    from formation_jax.experiments.batch import Constants

    params = {"M": np.diag([1.0, 2.0, 3.0]), "v": np.ones(3)}
    leaves, treedef = jax.tree_util.tree_flatten(params)
    constants = Constants(treedef, [leaves[0], None])
    seen = []

    def lane(v):
        p = constants.merge([None, v])
        seen.append((linalg3.known(p["M"]), linalg3.known(p["v"])))
        return p["M"] @ p["v"]

    out = jax.jit(jax.vmap(lane))(jnp.ones((4, 3)))
    (m, v), = seen
    np.testing.assert_array_equal(m, np.diag([1.0, 2.0, 3.0]))
    assert v is None
    np.testing.assert_allclose(np.asarray(out), np.tile([1.0, 2.0, 3.0], (4, 1)))


def _step_calls_over_times(jaxpr, T):
    """The calls of closed_loop._step_jit outside any loop whose results carry a leading axis
    of length T (an evaluation vmapped over the output times)."""
    n = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name in ("while", "scan", "cond"):
            continue
        if eqn.params.get("name") == "_step_jit":
            n += any(v.aval.shape[:1] == (T,) for v in eqn.outvars)
            continue
        for p in eqn.params.values():
            for sub in p if isinstance(p, (tuple, list)) else (p,):
                if isinstance(sub, jax.extend.core.ClosedJaxpr):
                    n += _step_calls_over_times(sub.jaxpr, T)
                elif isinstance(sub, jax.extend.core.Jaxpr):
                    n += _step_calls_over_times(sub, T)
    return n


def test_a_run_and_a_study_scenario_evaluate_the_loop_once_per_output_time():
    """`run`'s exported computation (outcomes.observed_run) and a study scenario's summary with
    its per-design metrics (simulate.solve_summary) take the signals, the Observations and the
    outcome samples at the output times from one evaluation of the loop per time (before: two
    for a study scenario, two after the solve and one inside it for a run)."""
    from formation_jax import outcomes, simulate

    sc = _scenario()
    T = len(sc.ts)
    run = jax.make_jaxpr(lambda d, y: outcomes.observed_run(d, y, sc.ts, sc.settings))(sc.design, sc.y0)
    study = jax.make_jaxpr(lambda d, y: simulate.solve_summary(d, y, sc.ts, sc.settings,
                                                               report=(sc.design_name, dict(sc.options))))(sc.design, sc.y0)
    assert _step_calls_over_times(run.jaxpr, T) == 1
    assert _step_calls_over_times(study.jaxpr, T) == 1
    # the count sees the separate evaluations the run had before this change
    two = jax.make_jaxpr(lambda d, y: (closed_loop.evaluate_at(d, sc.ts, y), closed_loop.observe_at(d, sc.ts, y)))(
        sc.design, jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (T,) + jnp.shape(x)), sc.y0))
    assert _step_calls_over_times(two.jaxpr, T) == 2


def test_the_controller_is_traced_once_per_program(monkeypatch):
    """A run's computation traces the closed loop once: the solve's stages (the scenario axis
    innermost when batched) and the evaluations at the output times (vmap's layout) share one
    jitted call (closed_loop._step_once) instead of tracing the controller once per layout."""
    from formation_jax import outcomes

    sc = _scenario()
    traced = []
    real = closed_loop._step

    def counting(design, t, y):
        traced.append(1)
        return real(design, t, y)

    monkeypatch.setattr(closed_loop, "_step", counting)
    jax.clear_caches()  # no trace of an earlier test reused
    jax.make_jaxpr(lambda d, y: outcomes.observed_run(d, y, sc.ts, sc.settings))(sc.design, sc.y0)
    assert len(traced) == 1
