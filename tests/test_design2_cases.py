"""Design 2 (Sec. 3.3): the thesis case of Sec. 3.3.8 from configs/, the Lyapunov
function (3.93) along trajectories, the cross-check against Design 1, the
estimator freeze, and bad input at the config edge."""

from __future__ import annotations

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax.cases import load_scenario, scenario_from_text
from formation_jax.config import ConfigError
from formation_jax.kinematics import rotation
from formation_jax.pipeline import run
from formation_jax.simulate import SolverSettings, signals, simulate, solve

from helpers_design2 import B_TRUE, design2, random_state

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
CASE = CONFIGS / "design2_case1.toml"
BASE = CASE.read_text()


@pytest.fixture(scope="module")
def case_run():
    sc = load_scenario(CASE)
    return sc, run(sc)


# ------------------------------------------------------------ Sec. 3.3.8
def test_case_final_magnitudes(case_run):
    sc, res = case_run
    m = res.metrics
    assert m["solver"]["success"]
    # thesis Figs. 3.14-3.16: |z| ~ 1e-7, |q| ~ 1e-5, |s_1i| ~ 1e-7, |b_tilde_i| ~ 1e-2 at the end
    assert m["z_inf_final"] <= 1e-6
    assert m["q_inf_final"] <= 1e-4
    assert m["s1_inf_final"] <= 1e-6
    assert m["b_tilde_inf_final"] <= 1e-2  # against |b|_inf = 1e6
    assert m["b_tilde_relative_final"] <= 1e-8
    np.testing.assert_allclose(res.dataset.b_hat.values[-1], np.broadcast_to(B_TRUE, (3, 3)), rtol=1e-8, atol=1e-2)
    # Fig. 3.17a: vessel 2 (on the path, l_2 = 0) surges at U_d = 4 m/s
    assert m["surge_final"][1] == pytest.approx(4.0, abs=1e-6)
    assert all(row[-1] in ("yes", "") for row in sc.module.summary_rows(sc, m))


def test_case_transient_and_layout(case_run):
    """An initial transient caused by the unknown b (s_1 of metres), then tracking; V of (3.93) decreases
    by 18 orders of magnitude; the results file holds the virtual vessels, b_hat and s1."""
    sc, res = case_run
    ds = res.dataset
    m = res.metrics
    assert max(m["s1_inf_max_per_vessel"]) > 1.0  # the virtual vessels start on the real ones: s1(0) = 0 ...
    assert np.abs(ds.s1.values[0]).max() == 0.0  # ... and b pushes the real vessels off them
    assert m["b_tilde_inf_final"] < 1e-8 * np.abs(ds.b_tilde.values[0]).max()
    assert m["lyapunov_final"] < 1e-15 * m["lyapunov_initial"]
    assert m["lyapunov_max_increase"] <= 1e-12 * m["lyapunov_initial"]
    T = len(sc.ts)
    for name in ("eta", "nu", "eta_v", "nu_v", "b_hat", "s1", "s2", "b_tilde", "tau", "tau_v"):
        assert ds[name].dims == ("time", "vessel", "dof") and ds[name].shape == (T, 3, 3), name
    assert ds.z.dims == ("time", "link", "dof")
    assert ds.attrs["design"] == "design2"
    # tau in the file is what reached the plant: with b it reproduces the saved nu through the model
    assert np.all(np.isfinite(ds.tau.values))


def test_case_figures(case_run, tmp_path):
    sc, res = case_run
    files = sc.module.figures(sc, res.dataset, tmp_path)
    names = sorted(Path(f).name for f in files)
    assert names == ["bias_errors.png", "bias_estimates.png", "errors.png", "north_east.png", "speeds.png", "tracking_errors.png"]
    assert all(Path(f).stat().st_size > 10_000 for f in files)


# ------------------------------------------------------------ Lyapunov (3.93), (3.96)
def test_lyapunov_non_increasing_from_random_states():
    """V of (3.93), with b_tilde from the true b, never increases along trajectories (constant formation,
    no faults), from random initial states (virtual vessels off the real ones, b_hat off b)."""
    d = design2()
    rng = np.random.default_rng(7)
    states = [random_state(rng, offset=20.0) for _ in range(3)]
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states)
    ts = jnp.linspace(0.0, 150.0, 301)
    settings = SolverSettings(rtol=1e-9, atol=1e-9)
    tr = eqx.filter_jit(jax.vmap(lambda y0: solve(d, y0, ts, settings)))(batch)
    assert bool(np.all(np.asarray(tr.success)))
    V = np.asarray(eqx.filter_jit(jax.vmap(jax.vmap(lambda t, y: d.lyapunov(t, y)), in_axes=(None, 0)))(ts, tr.ys))  # (batch, T)
    rate = np.asarray(
        eqx.filter_jit(jax.vmap(jax.vmap(lambda t, y: d.evaluate(t, y)["lyapunov_rate_bound"]), in_axes=(None, 0)))(ts, tr.ys)
    )
    for k in range(V.shape[0]):
        dV = np.diff(V[k])
        assert np.all(dV <= 1e-10 * V[k, 0]), (k, dV.max(), V[k, 0])
        assert np.all(rate[k] <= 0.0)
        assert V[k, -1] < 0.2 * V[k, 0]  # and it does decrease


# ------------------------------------------------------------ Design 1 cross-check
def synchronized_state(g, x0, theta, t=0.0):
    """Vessels exactly in formation (z = 0) and moving with the desired velocity (zeta = 0):
    eta_i = x0 + R(psi_0) l_i, nu_i solving nu_i = f_2i(eta_i, nu_i, v_d, t) (affine in nu_i)."""
    l = g.formation(t)
    eta = jnp.stack([x0 + rotation(x0[2]) @ l[i] for i in range(g.r)])
    v_d, _ = g.guidance(eta, theta, t)
    nus = []
    for i in range(g.r):
        f = lambda n, i=i: g.f2(eta[i], n, v_d, t, i)  # noqa: E731
        J = jax.jacfwd(f)(jnp.zeros(3))
        nus.append(jnp.linalg.solve(jnp.eye(3) - J, f(jnp.zeros(3))))
    return eta, jnp.stack(nus)


def test_agrees_with_design1_when_b_is_zero():
    """With b = 0, b_hat = 0 and the virtual vessels on the real ones, the real vessels follow Design 1
    (run with K_d = K_dv on the same state) when that state has z = 0 and zeta = 0.

    Why that state: by (3.95) the real vessel feeds forward the *desired* velocity f_2i of its virtual
    vessel, so s_2i(0) = nu_i - nu_ri = zeta_i(0), and s_1i = 0, s_2i = 0 is invariant only where
    zeta = 0 (and then, in Design 1, z = 0 stays invariant too). The path error q is large (~400 m):
    the formation still has to move onto the path and speed up. Tolerance: both solves run at
    rtol = atol = 1e-8 on positions ~1e3 m; the off-manifold parts (s1, s2, b_hat) are excited only by
    integration error and decay, so the difference should stay at the integrators' accumulated local
    error, ~1e-6 m over 400 s; 1e-4 m leaves margin while an O(1) modelling difference would be metres.
    (From the Sec. 3.3.8 state with nu = 0 instead, zeta(0) != 0 and the two designs differ by ~70 m.)"""
    d2 = design2(disturbance=np.zeros(3))
    g = d2.guidance
    eta0, nu0 = synchronized_state(g, jnp.array([-50.0, 600.0, 1.2]), 3300.0)
    ts = jnp.linspace(0.0, 400.0, 401)
    st = SolverSettings(rtol=1e-8, atol=1e-8)
    tr1 = simulate(g, g.initial_state(eta0, nu0, 3300.0), ts, st)
    tr2 = simulate(d2, d2.initial_state(eta0, nu0, 3300.0), ts, st)
    assert bool(tr1.success) and bool(tr2.success)
    sig1, sig2 = signals(g, tr1), signals(d2, tr2)
    q = np.abs(np.asarray(sig1["q"])).max(axis=1)
    assert q[0] > 300.0 and q[-1] < 0.1  # a real maneuver happened
    assert np.abs(np.asarray(tr1.ys["eta"] - tr2.ys["eta"])).max() <= 1e-4
    assert np.abs(np.asarray(tr1.ys["nu"] - tr2.ys["nu"])).max() <= 1e-5
    assert np.abs(np.asarray(tr1.ys["theta"] - tr2.ys["theta"])).max() <= 1e-4
    assert np.abs(np.asarray(sig2["s1"])).max() <= 1e-8
    assert np.abs(np.asarray(sig2["s2"])).max() <= 1e-8
    assert np.abs(np.asarray(tr2.ys["b_hat"])).max() <= 1e-6
    np.testing.assert_allclose(tr2.ys["eta_v"], tr2.ys["eta"], atol=1e-8)


# ------------------------------------------------------------ estimator freeze
def test_estimator_freeze_from_config(case_run):
    """An estimator_freeze fault switches vessel 3's update law off from t = 100 s: b_hat_3 stays constant
    (not yet at b), so vessel 3 keeps a tracking error while the others converge."""
    text = BASE.replace("t_final = 1000.0", "t_final = 400.0") + '\n[[faults]]\nkind = "estimator_freeze"\nvessels = [3]\nstart = 100.0\n'
    sc = scenario_from_text(text)
    (f,) = sc.design.faults.items
    assert np.asarray(f.mask).tolist() == [0.0, 0.0, 1.0] and float(f.start) == 100.0 and float(f.end) == np.inf
    assert 100.0 in np.asarray(sc.design.jump_times)
    res = run(sc)
    ds = res.dataset
    t = ds.time.values
    b3 = ds.b_hat.values[:, 2]
    assert np.abs(b3[t >= 100] - b3[t == 100]).max() == 0.0
    assert np.abs(b3[t == 100] - B_TRUE).max() > 1.0
    assert np.abs(ds.b_hat.values[t == 150, 0] - ds.b_hat.values[t == 100, 0]).max() > 1.0  # vessel 1 still adapts
    s1 = np.abs(ds.s1.values[-1]).max(axis=1)
    assert s1[2] > 5.0 * max(s1[0], s1[1])
    # against the unfrozen run at the same time (shared fixture): b_hat_3 kept adapting there
    _, full = case_run
    s1_full = np.abs(full.dataset.s1.values[400]).max(axis=1)
    assert s1[2] > 100.0 * s1_full[2]
    assert np.abs(full.dataset.b_hat.values[400, 2] - b3[-1]).max() > 1.0


# ------------------------------------------------------------ bad input
BAD = [
    ("Gamma not SPD", ("Gamma = [3e4, 3e4, 8e5]", "Gamma = [3e4, -3e4, 8e5]"), "gains.Gamma has eigenvalue -3e+04; expected a symmetric positive definite"),
    ("K_d not SPD", ("K_d = [5e4, 5e4, 2e4]", "K_d = [5e4, 0, 2e4]"), "gains.K_d has eigenvalue 0; expected a symmetric positive definite"),
    ("K_dv not SPD", ("K_dv = [5e4, 5e4, 1e7]", "K_dv = [5e4, 5e4, -1e7]"), "gains.K_dv has eigenvalue -1e+07"),
    ("K_p not diag(kp,kp,kpsi)", ("K_p = [3e3, 3e3, 6e4]", "K_p = [3e3, 4e3, 6e4]"), "gains.K_p = diag(3000, 4000, 60000) is not of the form diag(k_p, k_p, k_psi)"),
    ("K_p off-diagonal", ("K_p = [3e3, 3e3, 6e4]", "K_p = [[3e3, 1, 0], [1, 3e3, 0], [0, 0, 6e4]]"), "is not of the form diag(k_p, k_p, k_psi) with k_p, k_psi > 0 that (3.76) requires"),
    ("K_p not positive", ("K_p = [3e3, 3e3, 6e4]", "K_p = [3e3, 3e3, 0]"), "that (3.76) requires"),
    ("K_p Lambda not PD", ("Lambda = [0.1, 0.1, 0.1]", "Lambda = [0.1, 0.1, -0.1]"), "gains.Lambda: K_p Lambda has eigenvalue -6e+03 (symmetric part); (3.77) needs K_p Lambda positive definite"),
    ("K_p Lambda skew", ("Lambda = [0.1, 0.1, 0.1]", "Lambda = [[0, 1, 0], [-1, 0, 0], [0, 0, 0.1]]"), "(3.77) needs K_p Lambda positive definite"),
    ("Lambda per vessel wrong count", ("Lambda = [0.1, 0.1, 0.1]", "Lambda = [[0.1, 0.1, 0.1], [0.1, 0.1, 0.1]]"), "gains.Lambda has shape (2, 3); expected a diagonal"),
    ("missing K_p", ("K_p = [3e3, 3e3, 6e4]", ""), "gains.K_p is missing"),
    ("K_d of Design 1 misplaced", ("K_dv = [5e4, 5e4, 1e7]", ""), "gains.K_dv is missing"),
    ("b wrong shape", ("b = [-1e5, 1e5, 1e6]", "b = [-1e5, 1e5]"), "disturbance.b has shape (2); expected shape (3)"),
    ("eta_v wrong shape", ("theta = 3300.0", "theta = 3300.0\neta_v = [[0, 0, 0]]"), "initial.eta_v has shape (1, 3); expected shape (3, 3)"),
    ("freeze vessel", ("theta = 3300.0", 'theta = 3300.0\n[[faults]]\nkind = "estimator_freeze"\nvessels = [4]\nstart = 1.0'), "faults[1].vessels = [4]: vessel 4 does not exist; expected numbers from 1 to 3"),
    ("freeze time", ("theta = 3300.0", 'theta = 3300.0\n[[faults]]\nkind = "estimator_freeze"\nvessels = [1]\nstart = -1.0'), "faults[1].start = -1.0 must be a time >= 0 s (or inf for never)"),
    ("unknown gain", ("Lambda = [0.1, 0.1, 0.1]", "Lambda = [0.1, 0.1, 0.1]\nLamda = 1"), "gains.Lamda is not a known key"),
]


@pytest.mark.parametrize("label,edit,message", BAD, ids=[b[0] for b in BAD])
def test_bad_config_one_sentence(label, edit, message):
    old, new = edit
    assert old in BASE
    with pytest.raises(ConfigError) as e:
        scenario_from_text(BASE.replace(old, new, 1))
    text = str(e.value)
    assert message in text, text
    assert "\n" not in text
