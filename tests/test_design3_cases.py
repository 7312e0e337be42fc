"""Design 3: the thesis cases D3-1 and D3-2 (Sec. 3.4.6) from their configs, the
agreement of the configs' solver (Rodas5P) with an independent stiff reference, and the stiffness report."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from formation_jax.cases import load_scenario
from formation_jax.pipeline import run


@pytest.fixture(scope="module")
def d31():
    sc = load_scenario("configs/design3_case1.toml")
    res = run(sc)
    return sc, res


@pytest.fixture(scope="module")
def d32():
    sc = load_scenario("configs/design3_case2.toml")
    res = run(sc)
    return sc, res


def test_d31_final_errors(d31):
    sc, res = d31
    m = res.metrics
    assert m["solver"]["success"]
    # thesis (Figs. 3.20, 3.21): ~1e-4, ~1e-5, ~1e-3, ~1e-2 at the end
    # over the last 100 s (the floor oscillates with the path), and at the final time
    assert m["z1_inf_end_max"] <= 1e-3 and m["z1_inf_final"] <= 1e-3
    assert m["zeta3_tilde_end_max"] <= 1e-4 and m["zeta3_tilde_final"] <= 1e-4
    assert m["cross_track_end_max"] <= 1e-2 and m["cross_track_final"] <= 1e-2
    assert m["along_track_end_max"] <= 1e-1 and m["along_track_final"] <= 1e-1
    # and F moves at U_d along its x-axis
    assert abs(m["frame_surge_final"] - 3.0) < 1e-2


def test_d31_frame_moves_only_after_coordination(d31):
    sc, res = d31
    ds = res.dataset
    t = ds.time.values
    z1 = np.max(np.abs(ds.z1.values), axis=(1, 2))
    s1 = ds.sigma1.values
    zt = np.abs(ds.zeta3_tilde.values)
    m = res.metrics
    # while the vessels are out of formation the nominal motion U_d sigma_1 of F is off:
    # F is driven less than 10 m before |z1|_inf < 1 m, and ~2800 m after ...
    assert m["frame_travel_before_coordination_m"] < 10.0
    after = (t > m["coordination_time_s"])
    travel_after = np.sum(3.0 * s1[after][1:] * np.diff(t[after]))
    assert travel_after > 2000.0
    # ... the LOS turn of F has not started (zeta3_tilde still about its initial value) ...
    t_c = m["coordination_time_s"]
    assert 20.0 < t_c < 400.0
    assert np.interp(t_c, t, zt) > 0.5 * zt[0]
    # ... and F starts moving (sigma_1 >= 0.5) only after |z1|_inf < 1 m
    t_move = m["frame_start_time_s"]
    assert np.interp(t_move, t, z1) < 1.0
    assert t_move >= t_c - 1.0
    # the initial convergence of |z1| is faster than the vessels move (gradient optimization):
    # F itself jumps to a least-squares placement within the first seconds
    assert z1[10] < 0.5 * z1[0]


def test_d31_solver_effort(d31):
    """Few rejected steps with the chosen settings (numbers in docs/design3_stiffness.md)."""
    sc, res = d31
    st = res.metrics["solver"]
    assert st["solver"] == "Rodas5P"
    assert st["steps"] < 5000
    assert st["rejected_steps"] <= 0.2 * st["steps"]


def test_d31_config_solver_agrees_with_radau_reference(d31):
    """Rodas5P (rtol = atol = 1e-5, the config's settings) against scipy's Radau IIA (order 5,
    a different implicit method) at rtol = atol = 1e-10 with the JAX Jacobian, over the stiff
    coordination phase and the start of the LOS turn (0-200 s). Stated accuracy: positions
    within 5e-3 m (5e-6 of the ~1 km scale of the positions, i.e. the rtol), headings
    within 1e-4 rad, theta within 5e-3."""
    from scipy.integrate import solve_ivp

    sc, res = d31
    d = sc.design
    y0 = sc.y0
    x0, unravel = ravel_pytree(jax.tree_util.tree_map(jnp.asarray, y0))
    f = jax.jit(lambda t, x: ravel_pytree(d.vector_field(t, unravel(x)))[0])
    J = jax.jit(lambda t, x: jax.jacfwd(lambda z: ravel_pytree(d.vector_field(t, unravel(z)))[0])(x))
    T = 200.0
    k = int(np.searchsorted(sc.ts, T)) + 1
    # float(t): scipy passes Python floats and NumPy scalars, each its own jit signature otherwise
    sol = solve_ivp(
        lambda t, x: np.asarray(f(float(t), x)), (0.0, T), np.asarray(x0), method="Radau",
        t_eval=sc.ts[:k], rtol=1e-10, atol=1e-10, jac=lambda t, x: np.asarray(J(float(t), x)),
    )
    assert sol.status == 0
    ref = jax.vmap(unravel)(jnp.asarray(sol.y.T))
    ys = res.trajectory.ys
    dpos = np.max(np.abs(np.asarray(ys["eta"][:k, :, :2]) - np.asarray(ref["eta"][:, :, :2])))
    dpsi = np.max(np.abs(np.asarray(ys["eta"][:k, :, 2]) - np.asarray(ref["eta"][:, :, 2])))
    dzeta = np.max(np.abs(np.asarray(ys["zeta"][:k, :2]) - np.asarray(ref["zeta"][:, :2])))
    dz3 = np.max(np.abs(np.asarray(ys["zeta"][:k, 2]) - np.asarray(ref["zeta"][:, 2])))
    dth = np.max(np.abs(np.asarray(ys["theta"][:k]) - np.asarray(ref["theta"])))
    print(f"{sc.settings.solver} vs Radau(1e-10), 0-200 s: positions {dpos:.2e} m, F {dzeta:.2e} m, "
          f"headings {dpsi:.2e} rad, zeta_3 {dz3:.2e} rad, theta {dth:.2e}")
    assert dpos < 5e-3 and dzeta < 5e-3, (dpos, dzeta)
    assert dpsi < 1e-4 and dz3 < 1e-4, (dpsi, dz3)
    assert dth < 5e-3, dth


def test_d31_stiffness_report(d31):
    from formation_jax.experiments.stiffness import eigenvalues, format_report, stiffness_report

    sc, res = d31
    rep = stiffness_report(sc.design, res.trajectory, n_samples=4)
    lam = eigenvalues(rep)
    assert lam.shape == (4, 25)
    # the filtered gradient (3.168): A_zeta = 1e3 I gives eigenvalues near -1e3 ...
    assert np.all(np.array(rep["max_rate"]) > 500.0)
    assert np.all(np.array(rep["ratio"]) > 1e4)
    top = [lab for mode in rep["dominant"][0][:2] for lab, _ in mode["states"][:1]]
    assert all(lab.startswith(("omega_zeta", "zeta")) for lab in top), top
    # ... while the vessels' own modes are slower than 1 1/s
    slow = np.sort(np.abs(lam.real), axis=1)[:, :-4]
    assert np.all(slow < 1.0)
    text = format_report(rep)
    assert "omega_zeta" in text and "ratio" in text


def test_d32_no_sway_after_coordination(d32):
    sc, res = d32
    m = res.metrics
    ds = res.dataset
    t = ds.time.values
    assert m["solver"]["success"]
    t_c = m["coordination_time_s"]
    assert np.isfinite(t_c) and t_c < 450.0
    sway = np.abs(ds.nu.values[:, :, 1])
    after = t >= t_c + sc.options["settle_margin"]
    # "the vessels move in formation without utilizing sway motion shortly after group
    # coordination has been achieved" -- also while the formation reconfigures (t > 500 s)
    assert np.max(sway[after]) < 0.05, np.max(sway[after])
    assert np.max(sway[:, :]) > 0.1  # there is sway during coordination
    recon = (t > 500) & (t < 800)
    assert np.max(sway[recon]) < 0.05
    # the relative headings change dynamically with the reconfiguration
    psi_c = ds.psi_c.values[:, :, 0]
    assert np.max(np.abs(psi_c[recon, 0])) > 0.05
    assert m["z1_inf_final"] < 1e-2


def test_summary_rows_cover_design3(d31):
    from formation_jax.cases import design3 as case3

    sc, res = d31
    rows = case3.summary_rows(sc, res.metrics)
    keys = [r[1] for r in rows]
    assert any(k.startswith("z1_inf_end_max") for k in keys)
    assert all(r[4] in ("", "yes") for r in rows), rows
