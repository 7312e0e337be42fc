"""Sensitivity through faults, non-differentiable points, tuning and the two commands."""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import tomllib

from formation_jax.cases import build_scenario, scenario_from_text
from formation_jax.cli import main
from formation_jax.config import ConfigError
from formation_jax.experiments.sensitivity import choose_mode, metric_value, problem, sensitivity, tuned_config
from formation_jax.simulate import SolverSettings
from formation_jax.config import dump_toml as dumps

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
BASE = (CONFIGS / "design1_case1.toml").read_text()
SET = SolverSettings(solver="Tsit5", rtol=1e-10, atol=1e-10, max_steps=100000)


def with_fault(table: str):
    return scenario_from_text(BASE + "\n" + table)


SMOOTH_BLACKOUT = """
[[faults]]
kind = "blackout"
vessels = [1]
start = 10.0
end = 25.0
smooth = true
sharpness = 2.0
"""


@pytest.mark.slow
@pytest.mark.heavy
def test_post_blackout_peak_gradient_matches_central_differences():
    """d peak_formation_error_smooth / d a_k and d / d start through a smooth blackout of vessel 1."""
    sc = with_fault(SMOOTH_BLACKOUT)
    wrt = ["gains.potential.a", "faults[1].start"]
    res = sensitivity(sc, "peak_formation_error_smooth", wrt, mode="reverse", t_final=40.0, settings=SET)
    assert res.differentiable and res.warnings == []
    pb = problem(sc, "peak_formation_error_smooth", wrt, t_final=40.0, settings=SET)
    f = metric_value(pb)
    v0 = pb.values()
    # a smooth fault's edges are no jump times (faults.AbstractFault.jump_times), so d/d start
    # is the derivative of the metric. Measured (40 s, rtol 1e-10): d/d start -2.7941842 (reverse
    # and forward) vs -2.7941841 by differences with h = 1e-3 s (6e-8; h = 1e-2 s: 4e-6 by
    # truncation); before, with the edges as jump times, -2.8299 (1.3 % off). d/d a_k: 1.1e-7.
    for path, h, rel in (("gains.potential.a", 0.3, 1e-6), ("faults[1].start", 1e-3, 1e-6)):
        x = float(v0[path])
        fd = (float(f({**v0, path: jnp.asarray(x + h)})) - float(f({**v0, path: jnp.asarray(x - h)}))) / (2 * h)
        assert float(res.gradient[path]) == pytest.approx(fd, rel=rel), path
    assert float(res.gradient["gains.potential.a"]) != 0.0


@pytest.mark.slow
@pytest.mark.heavy
def test_active_hard_limit_is_reported_not_differentiable():
    """A hard surge limit that binds: the result says so instead of a silent number."""
    sc = with_fault('\n[[faults]]\nkind = "surge_limit"\nvessels = [1, 2, 3]\nu_max = 0.2\n')
    res = sensitivity(sc, "sync_energy", ["gains.potential.a"], t_final=30.0)
    assert not res.differentiable
    assert any("hard limit faults[1] binds" in w and "smooth = true" in w for w in res.warnings)
    assert res.to_json()["differentiable"] is False


def test_bad_metric_and_path_are_one_sentence_and_write_nothing(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["sensitivity", str(CONFIGS / "design1_case1.toml"), "--metric", "nope", "--wrt", "gains.K_d",
                 "--out", str(out)]) == 2
    assert "--metric 'nope' is not an outcome metric; valid metrics are: sync_energy" in capsys.readouterr().err
    assert main(["tune", str(CONFIGS / "design1_case1.toml"), "--metric", "sync_energy", "--wrt", "gains.Kd",
                 "--out", str(out)]) == 2
    assert "gains.Kd is not a known key; valid keys here are:" in capsys.readouterr().err  # as --set says
    assert main(["sensitivity", str(CONFIGS / "design1_case1.toml"), "--metric", "sync_energy", "--wrt", "gains.K_d",
                 "--mode", "sideways", "--out", str(out)]) == 2
    assert "--mode 'sideways' is not valid" in capsys.readouterr().err
    assert not out.exists()


SHORT = 30.0


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """`formation-jax tune` on a small problem: the synchronization gain a_k over 30 s."""
    out = tmp_path_factory.mktemp("tune") / "t"
    code = main(["tune", str(CONFIGS / "design1_case1.toml"), "--metric", "sync_energy", "--wrt", "gains.potential.a",
                 "--n", "2", "--steps", "4", "--lr", "0.3", "--t-final", str(SHORT), "--out", str(out)])
    assert code == 0
    return out


@pytest.mark.slow
@pytest.mark.heavy
def test_tune_lowers_the_heldout_metric_and_the_tuned_config_validates(tuned):
    rep = json.loads((tuned / "tune.json").read_text())
    assert rep["heldout_after"] < rep["heldout_before"]
    assert rep["train_after"] <= rep["history"][0]
    text = (tuned / "tuned.toml").read_text()
    sc = build_scenario(tomllib.loads(text), text)  # validates
    a = float(np.asarray(sc.design.potential.a))
    assert a == pytest.approx(rep["tuned"]["gains.potential.a"], rel=1e-12) and a != 3000.0
    # `run` on the tuned config reproduces the improvement on the config's own scenario
    from formation_jax.pipeline import run

    def short(cfg):
        cfg["simulation"]["t_final"] = SHORT
        t = dumps(cfg)
        return build_scenario(tomllib.loads(t), t)

    before = run(short(tomllib.loads(BASE))).metrics["sync_energy"]
    after = run(short(tomllib.loads(text))).metrics["sync_energy"]
    assert after < before


def test_tuned_config_rewrites_P_from_the_lyapunov_equation():
    """Tuning A writes a P that passes validation: P A + A^T P = -Q with the config's Q."""
    sc = scenario_from_text(BASE)
    cfg = tuned_config(sc, {"gains.A": np.array([-0.05, -0.01, -0.03])})
    P = np.asarray(cfg["gains"]["P"], float)
    assert P.shape == (3,)
    A0, P0 = np.array([-0.02, -0.02, -0.03]), np.array([1.5e-2, 1.5e-2, 1.5e-7])
    Q = -2 * A0 * P0  # diagonal case: Q = -(PA + A^T P)
    np.testing.assert_allclose(-2 * np.array([-0.05, -0.01, -0.03]) * P, Q, rtol=1e-12)
    build_scenario(cfg, dumps(cfg))
    cfg = tuned_config(sc, {"initial.eta[1,3]": np.asarray(0.5), "disturbance.b": np.array([1.0, 2.0, 3.0])})
    assert cfg["initial"]["eta"][0][2] == 0.5 and cfg["initial"]["eta"][1][2] == "-pi/3"
    assert cfg["disturbance"]["b"] == [1.0, 2.0, 3.0]
    build_scenario(cfg, dumps(cfg))
    with pytest.raises(ConfigError, match="gains.A has an eigenvalue with real part"):
        bad = tomllib.loads(BASE)
        bad["gains"]["A"] = [0.01, -0.02, -0.03]
        build_scenario(bad, "")


@pytest.mark.slow
@pytest.mark.heavy
def test_sensitivity_command_writes_json_csv_and_tornado(tmp_path, capsys):
    out = tmp_path / "s"
    code = main(["sensitivity", str(CONFIGS / "design1_case1.toml"), "--metric", "control_energy",
                 "--wrt", "gains.K_d", "gains.potential.a", "--n", "2", "--t-final", "20", "--out", str(out)])
    assert code == 0
    rep = json.loads((out / "sensitivity.json").read_text())
    assert rep["metric"] == "control_energy" and rep["mode"] == choose_mode("auto", 4)
    assert np.shape(rep["gradient"]["gains.K_d"]) == (3,) and np.shape(rep["gradient"]["gains.potential.a"]) == ()
    assert len(rep["values"]) == 2 and rep["value"] == pytest.approx(np.mean(rep["values"]))
    dist = rep["distribution"]["gains.K_d"]
    assert np.all(np.asarray(dist["q05"]) <= np.asarray(dist["q95"]))
    np.testing.assert_allclose(rep["elasticity"]["gains.K_d"],
                               np.asarray([6.5e4, 6.5e4, 1.3e7]) * np.asarray(rep["gradient"]["gains.K_d"]) / rep["value"])
    rows = (out / "sensitivity.csv").read_text().splitlines()
    assert rows[0].startswith("path,index,value,gradient,elasticity") and len(rows) == 1 + 4
    assert (out / "tornado.png").stat().st_size > 1000
    assert "gains.K_d[3]" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.heavy
def test_run_writes_the_outcome_metrics_from_the_same_solve():
    """`run` accumulates the outcome metrics in its one solve; the trajectory is the plain
    solve's (the accumulators stay out of the step-size control)."""
    import jax

    from formation_jax.outcomes import NAMES
    from formation_jax.pipeline import run
    from formation_jax.simulate import simulate

    sc = scenario_from_text(BASE.replace("t_final = 1000.0", "t_final = 50.0"))
    res = run(sc)
    m = res.metrics
    assert set(NAMES) <= set(m)
    plain = simulate(sc.design, sc.y0, sc.ts, sc.settings)
    assert int(plain.num_steps) == int(res.trajectory.num_steps)
    # two compiled programs (the run's also carries the accumulators) on the same steps: equal to
    # rounding, which the dynamics carry along (measured 2.7e-11 absolute over 50 s)
    for a, b in zip(jax.tree_util.tree_leaves(plain.ys), jax.tree_util.tree_leaves(res.trajectory.ys)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-9)
    ds, t = res.dataset, res.dataset.time.values
    z = ds.z.values.reshape(len(t), -1)
    zLz = np.einsum("ti,ij,tj->t", z, np.asarray(sc.design.L1), z)
    q = ds.q.values
    qPq = np.einsum("ti,ij,tj->t", q, np.asarray(sc.design.P), q)
    # quadratures on the solver's steps vs trapezoids: on the 1 s output grid path_energy's
    # trapezoid is 2.5e-4 off (q moves fast early on); on a 0.01 s grid the trapezoids agree
    # to 2.5e-8 (path) and 2.3e-10 (sync), converging like h^2 (measured: 2.5e-4, 2.5e-6,
    # 2.5e-8 for h = 1, 0.1, 0.01 s)
    from formation_jax.simulate import signals

    fine = np.arange(0.0, 50.0 + 0.005, 0.01)
    sig = signals(sc.design, simulate(sc.design, sc.y0, fine, sc.settings))
    zf = np.asarray(sig["z"]).reshape(len(fine), -1)
    qf = np.asarray(sig["q"])
    assert m["sync_energy"] == pytest.approx(np.trapezoid(np.einsum("ti,ij,tj->t", zf, np.asarray(sc.design.L1), zf), fine),
                                             rel=1e-6)
    assert m["path_energy"] == pytest.approx(np.trapezoid(np.einsum("ti,ij,tj->t", qf, np.asarray(sc.design.P), qf), fine),
                                             rel=1e-6)
    # control_energy is the project's one control-effort metric; the trapezoid of its integrand
    # on the 0.01 s grid agrees:
    tau = np.asarray(sig["tau"]).reshape(len(fine), -1)
    assert m["control_energy"] == pytest.approx(np.trapezoid(np.sum(tau**2, axis=1), fine), rel=1e-6)
    assert m["terminal_sync_error"] == pytest.approx(zLz[-1], rel=1e-10)
    assert m["terminal_path_error"] == pytest.approx(qPq[-1], rel=1e-10)
    # the smooth peak never exceeds the max, the smooth minimum never undercuts the min
    assert 0.5 * np.sqrt(zLz.max()) < m["peak_formation_error_smooth"] <= np.sqrt(zLz.max())
    assert m["min_distance"] <= m["min_distance_smooth"] < 1.5 * m["min_distance"]


@pytest.mark.slow
def test_implicit_run_writes_the_outcome_metrics_on_the_plain_steps(tmp_path):
    """D3-1 (its config's Rodas5P): `run` accumulates the outcome metrics in its one solve, and
    they leave the steps and the trajectory as they are: the Jacobian and the LU are the closed
    loop's alone (solvers.Rosenbrock, active="x"; with Kvaerno5 the Newton iteration, outcomes.
    StatesApart: 436 steps either way; in one Newton iteration the accumulators made it 33811
    steps over the first 100 s)."""
    import jax

    from formation_jax.cases import load_scenario
    from formation_jax.outcomes import NAMES
    from formation_jax.simulate import simulate

    out = tmp_path / "d3"
    assert main(["run", str(CONFIGS / "design3_case1.toml"), "--no-plots", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert set(NAMES) <= set(m)
    assert all(np.isfinite(m[k]) for k in NAMES)
    sc = load_scenario(CONFIGS / "design3_case1.toml")
    plain = simulate(sc.design, sc.y0, sc.ts, sc.settings)
    assert m["solver"]["steps"] == int(plain.num_steps)
    assert m["solver"]["rejected_steps"] == int(plain.num_rejected_steps)
    from formation_jax.outcomes import simulate_outcomes

    traj, outc = simulate_outcomes(sc.design, sc.y0, sc.ts, sc.settings)
    assert int(traj.num_steps) == int(plain.num_steps) and int(traj.num_rejected_steps) == int(plain.num_rejected_steps)
    # the same steps (counted exactly above); the states agree to rounding of the stages' LU
    # solves on the augmented state (measured: at most 1.5e-6 in any state over 1200 s, 1e-9 relative,
    # against the rtol = 1e-5 the config integrates at)
    for a, b in zip(jax.tree_util.tree_leaves(plain.ys), jax.tree_util.tree_leaves(traj.ys)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-8, atol=1e-5)
    # `run`'s exported program (the solve and the signals) and simulate_outcomes' are two compiled
    # programs of the same solve: the same steps, the integral equal to rounding (measured 5.4e-11
    # relative since Design 3's closed loop was written elementwise; < 1e-12 before)
    assert outc.as_dict()["sync_energy"] == pytest.approx(m["sync_energy"], rel=1e-9)
    # the thesis's end state (|z1| ~ 1e-5..1e-4 at 1200 s, configs/design3_case1.toml): z_1(T)^T L z_1(T) small
    assert 0.0 < m["terminal_sync_error"] < 1e-6 and m["sync_energy"] > 0.0
