"""Batched Monte Carlo: chunks + padding, batched == unbatched, failures isolated, several devices."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax.cases import load_scenario
from formation_jax.experiments.batch import default_summary, perturb_initial_states, solve_batch
from formation_jax.simulate import SolverSettings, solve

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
TS = jnp.linspace(0.0, 60.0, 13)
SETTINGS = SolverSettings(solver="Tsit5", rtol=1e-7, atol=1e-7, max_steps=4000)


def vary(base, p):
    """Scenario parameters: a scale of K_d per scenario."""
    import equinox as eqx

    return eqx.tree_at(lambda d: d.K_d, base, base.K_d * p)


@pytest.fixture(scope="module")
def batch():
    sc = load_scenario(CONFIGS / "design1_case1.toml")
    y0s = perturb_initial_states(sc.y0, 5, jax.random.PRNGKey(1), sigma_position=5.0, sigma_heading=0.1)
    # scenario 3 is broken on purpose: a NaN initial heading
    y0s["eta"] = y0s["eta"].at[3, 0, 2].set(jnp.nan)
    params = jnp.array([1.0, 0.7, 1.3, 1.0, 2.0])
    res = solve_batch(sc.design, vary, params, y0s, TS, SETTINGS, chunk_size=2)
    return sc, y0s, params, res


def test_chunks_and_flags(batch):
    sc, y0s, params, res = batch
    assert res.chunks == 3  # 5 scenarios in chunks of 2 (last one padded)
    assert res.success.tolist() == [True, True, True, False, True]
    assert np.isnan(res.summaries["z_inf_final"][3])
    assert np.all(np.isfinite(np.delete(res.summaries["z_inf_final"], 3)))
    assert res.final_state["eta"].shape == (5, 3, 3)


def test_batched_equals_unbatched(batch):
    import equinox as eqx

    sc, y0s, params, res = batch

    @eqx.filter_jit
    def single(d, y0):
        tr = solve(d, y0, TS, SETTINGS)
        return tr, default_summary(d, tr)

    for i in (0, 2, 4):
        y0 = jax.tree_util.tree_map(lambda x: x[i], y0s)
        tr, s = single(vary(sc.design, params[i]), y0)
        np.testing.assert_allclose(res.final_state["eta"][i], np.asarray(tr.ys["eta"][-1]), rtol=1e-9, atol=1e-9)
        for k in ("z_inf_final", "q_inf_max", "min_distance"):
            assert res.summaries[k][i] == pytest.approx(float(s[k]), rel=1e-9)


def test_lanes_one_after_another_equal_side_by_side(batch):
    """The default lane mode on the CPU (lax.map: each scenario's solve compiled whole) and
    vmap agree to the solver's accuracy, and both flag the broken scenario alone."""
    from formation_jax.experiments.batch import default_lanes

    sc, y0s, params, res = batch
    assert default_lanes() == "map"
    side = solve_batch(sc.design, vary, params, y0s, TS, SETTINGS, chunk_size=2, lanes="vmap")
    assert side.success.tolist() == res.success.tolist() == [True, True, True, False, True]
    ok = res.success
    np.testing.assert_allclose(side.final_state["eta"][ok], res.final_state["eta"][ok], rtol=1e-9, atol=1e-9)
    for k in ("z_inf_final", "q_inf_max", "min_distance"):
        np.testing.assert_allclose(side.summaries[k][ok], res.summaries[k][ok], rtol=1e-6, atol=1e-8)
    assert np.isnan(side.summaries["z_inf_final"][3])


def test_unknown_lane_mode_is_an_error(batch):
    sc, y0s, params, _ = batch
    with pytest.raises(ValueError, match="lanes must be one of map, vmap, got 'pmap'"):
        solve_batch(sc.design, vary, params, y0s, TS, SETTINGS, chunk_size=2, lanes="pmap")


def test_perturbation_statistics():
    y0 = {"eta": jnp.zeros((3, 3)), "nu": jnp.zeros((3, 3)), "theta": jnp.asarray(0.0)}
    ys = perturb_initial_states(y0, 4000, jax.random.PRNGKey(0), sigma_position=10.0, sigma_heading=0.2)
    assert ys["eta"].shape == (4000, 3, 3)
    assert np.std(np.asarray(ys["eta"][:, :, 0])) == pytest.approx(10.0, rel=0.05)
    assert np.std(np.asarray(ys["eta"][:, :, 2])) == pytest.approx(0.2, rel=0.05)
    assert np.all(np.asarray(ys["nu"]) == 0)


# Sharding over two devices: tests/test_montecarlo_study.py::test_two_devices_give_the_same_table
# (the study runs this engine; its table equals the one-device table).
