"""formation_jax.simulate.solve under vmap and grad, and per-scenario failure reporting."""

import equinox as eqx
import helpers_design1 as h
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax import simulate

TS = jnp.linspace(0.0, 60.0, 13)
# at rtol = 1e-10 the three scenarios need 240-380 steps, a stiff one (K_d x 300) more than 1000 (~1600 even at
# rtol = 1e-8, where the step is limited by stability): max_steps = 1000 separates them
SETTINGS = simulate.SolverSettings(rtol=1e-10, atol=1e-10, max_steps=1000)


def initial_states():
    """The D1-1 state and two perturbations of it (positions by up to 30 m, headings by 0.5 rad)."""
    d = h.design1()
    y = h.d11_state(d)
    rng = np.random.default_rng(5)
    out = [y]
    for _ in range(2):
        eta = np.asarray(y["eta"]) + np.column_stack([rng.uniform(-30, 30, 3), rng.uniform(-30, 30, 3),
                                                      rng.uniform(-0.5, 0.5, 3)])
        nu = rng.normal(0, 0.5, (3, 3)) * np.array([1.0, 1.0, 0.01])
        out.append(d.initial_state(eta, nu, float(y["theta"]) + rng.uniform(-100, 100)))
    return d, out


def stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def index(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i] if hasattr(x, "shape") and x.ndim else x, tree)


_solve = eqx.filter_jit(simulate.solve)
# one compiled batched solve serves all batch tests: vmap over designs and initial states
_batched = eqx.filter_jit(eqx.filter_vmap(simulate.solve, in_axes=(0, 0, None, None)))


@pytest.fixture(scope="module")
def runs():
    d, ys = initial_states()
    single = [_solve(d, y, TS, SETTINGS) for y in ys]
    batch = _batched(stack([d, d, d]), stack(ys), TS, SETTINGS)
    return d, ys, single, batch


def assert_traj_equal(a, b, rtol=1e-6):
    """Equal up to the solver's accuracy, not bitwise: vmapped kernels reorder floating-point
    operations, and the closed loop (|u|, |v|, |r| in D(nu), vessels starting from nu = 0) makes the
    accepted step sequence sensitive to 1e-16 changes (measured: perturbing theta0 by 1e-15 changes
    159 steps into 139 at rtol = 1e-8). Batched and unbatched solves are then two solutions within the
    solver tolerance of each other: ~1e-6 relative at rtol = 1e-8, <= 1e-7 (nu) at the rtol = 1e-10 used here
    (measured), while a batching bug (scenarios mixed up, one scenario's failure leaking) gives O(1)."""
    for key in ("eta", "nu", "theta"):
        x, y = np.asarray(a.ys[key]), np.asarray(b.ys[key])
        scale = np.abs(y).max() + 1e-12
        assert np.abs(x - y).max() <= rtol * scale, (key, np.abs(x - y).max(), scale)


def test_vmap_equals_unbatched(runs):
    d, ys, single, batch = runs
    assert np.asarray(batch.success).shape == (3,)
    assert np.all(np.asarray(batch.success))
    for i, s in enumerate(single):
        assert bool(s.success)
        assert_traj_equal(index(batch, i), s)
    # the three scenarios really are different
    assert np.abs(np.asarray(batch.ys["eta"][0, -1] - batch.ys["eta"][1, -1])).max() > 1.0


def test_batch_with_a_failed_scenario(runs):
    """A NaN initial state fails on its own: success False for it, the others as if solved alone."""
    d, ys, single, _ = runs
    bad = dict(ys[1])
    bad["eta"] = bad["eta"].at[0, 0].set(jnp.nan)
    batch = _batched(stack([d, d, d]), stack([ys[0], bad, ys[2]]), TS, SETTINGS)
    np.testing.assert_array_equal(np.asarray(batch.success), [True, False, True])
    assert simulate.failure_reason(index(batch, 1)) != ""
    assert simulate.failure_reason(index(batch, 0)) == ""
    assert_traj_equal(index(batch, 0), single[0])
    assert_traj_equal(index(batch, 2), single[2])


def test_batch_with_max_steps_reached_in_one_scenario(runs):
    """max_steps too small for the one scenario whose gains make it stiff: only that one fails."""
    d, ys, single, _ = runs
    stiff = eqx.tree_at(lambda m: m.K_d, d, d.K_d * 300.0)  # M/K_d ~ 0.01 s: Tsit5 needs > 1000 steps
    assert max(int(s.num_steps) for s in single) < SETTINGS.max_steps // 2
    batch = _batched(stack([d, stiff, d]), stack(ys), TS, SETTINGS)
    np.testing.assert_array_equal(np.asarray(batch.success), [True, False, True])
    assert "max_steps" in simulate.failure_reason(index(batch, 1))
    assert_traj_equal(index(batch, 0), single[0])
    assert_traj_equal(index(batch, 2), single[2])


def test_shared_step_batch_equals_unbatched_and_isolates_a_failure(runs):
    """simulate.solve_many (one shared step, scenario axis innermost) with a NaN scenario in the
    middle: the NaN one fails alone; the others end where their own solves end, within the
    solver tolerance (the shared step is at most each scenario's own, so no looser); the
    step count is that of the batch, at least the largest single solve's."""
    d, ys, single, _ = runs
    bad = dict(ys[1])
    bad["eta"] = bad["eta"].at[0, 0].set(jnp.nan)
    sol = eqx.filter_jit(simulate.solve_many)(lambda p: d, jnp.zeros(3), stack([ys[0], bad, ys[2]]), TS, SETTINGS,
                                              save="ts")
    np.testing.assert_array_equal(np.asarray(sol.success), [True, False, True])
    assert sol.ys["eta"].shape == (3, TS.shape[0], 3, 3)
    assert sol.final_state["nu"].shape == (3, 3, 3)
    for i in (0, 2):
        for key in ("eta", "nu", "theta"):
            x, y = np.asarray(sol.ys[key][i]), np.asarray(single[i].ys[key])
            assert np.abs(x - y).max() <= 1e-6 * (np.abs(y).max() + 1e-12), (i, key, np.abs(x - y).max())
        # the final state (SaveAt t1) is the state saved at ts[-1] (up to rounding of the interpolation)
        np.testing.assert_allclose(np.asarray(sol.final_state["eta"][i]), np.asarray(sol.ys["eta"][i, -1]), rtol=1e-13)
    assert len(set(np.asarray(sol.num_steps).tolist())) == 1
    assert int(sol.num_steps[0]) >= max(int(single[i].num_steps) for i in (0, 2))


# ------------------------------------------------------------------ gradients
T_GRAD = jnp.array([0.0, 20.0])
GRAD_SETTINGS = simulate.SolverSettings(rtol=1e-11, atol=1e-11, max_steps=4096)


def metric(d, y0, kd_scale, a_k):
    """A scalar of the final state: squared synchronization errors plus squared velocities at t = 20 s,
    as a function of a scale of K_d and of the potential gain a_k of (3.62).
    (The A entries would give a zero gradient from the D1-1 state: sigma_1 underflows to 0 far from sync.)"""
    d = eqx.tree_at(lambda m: (m.K_d, m.potential.a), d, (d.K_d * kd_scale, a_k))
    traj = simulate.solve(d, y0, T_GRAD, GRAD_SETTINGS)
    eta, nu = traj.ys["eta"][-1], traj.ys["nu"][-1]
    z = d.sync_errors(d.frp(eta, T_GRAD[-1]))
    return jnp.sum(z[:, :2] ** 2) + 1e4 * jnp.sum(z[:, 2] ** 2) + jnp.sum(nu[:, :2] ** 2)


def test_grad_matches_central_finite_differences(runs):
    """Reverse-mode gradient through diffeqsolve (discretize-then-optimize) against central differences.

    Tolerance: the solve runs at rtol = atol = 1e-11, so the solution (and the metric) carries a
    relative error of ~1e-9 that changes non-smoothly with the step-size sequence; with steps
    h = 1e-4 (relative) the differencing noise is ~1e-9 / 1e-4 = 1e-5 and the truncation error
    O(h^2) ~ 1e-8; measured: 1.4e-5 (K_d scale) and 4.7e-6 (a_k), so 1e-4 leaves a factor ~7 of margin.
    """
    d, ys, _, _ = runs
    y0 = ys[1]
    kd, a = jnp.float64(1.0), jnp.float64(d.potential.a)  # arrays, not floats: filter_jit makes floats static
    f = eqx.filter_jit(metric)
    g_kd, g_a = eqx.filter_jit(jax.grad(metric, argnums=(2, 3)))(d, y0, kd, a)
    hk, ha = 1e-4 * kd, 1e-4 * a
    fd_kd = (f(d, y0, kd + hk, a) - f(d, y0, kd - hk, a)) / (2 * hk)
    fd_a = (f(d, y0, kd, a + ha) - f(d, y0, kd, a - ha)) / (2 * ha)
    print(f"metric {float(f(d, y0, kd, a)):.6e}  dJ/dK_d-scale {float(g_kd):.8e} (fd {float(fd_kd):.8e})  "
          f"dJ/da_k {float(g_a):.8e} (fd {float(fd_a):.8e})")
    assert abs(float(g_kd)) > 0 and abs(float(g_a)) > 0
    np.testing.assert_allclose(float(g_kd), float(fd_kd), rtol=1e-4)
    np.testing.assert_allclose(float(g_a), float(fd_a), rtol=1e-4)
