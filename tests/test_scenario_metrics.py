"""The per-design metrics (metrics.scenario): one implementation for a run's metrics.json
and a study's or sweep's table. Unit tests of the definitions on hand-made series, and for
Designs 2 (with a blackout) and 3 the row a study computes inside its solve against the
single run's metrics.json (Design 1's is in test_montecarlo_study, through the commands)."""

import types
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax.cases import load_scenario
from formation_jax.config import load_config
from formation_jax.metrics import scenario as per_design
from formation_jax.metrics import table as metric_table

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.unit
def test_columns_name_vectors_and_matrices_one_based():
    cols = per_design.columns({"a": jnp.asarray(1.0), "v": jnp.asarray([2.0, 3.0]), "m": jnp.asarray([[4.0, 5.0], [6.0, 7.0]])})
    assert list(cols) == ["a", "v_1", "v_2", "m_1_1", "m_1_2", "m_2_1", "m_2_2"]
    assert [float(x) for x in cols.values()] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]


def _design3_series(ts, sigma1, z1_max):
    T = ts.shape[0]
    eta = jnp.zeros((T, 2, 3)).at[:, 0, 2].set(0.01 * ts).at[:, 1, 2].set(-0.02 * ts)
    nu = jnp.zeros((T, 2, 3)).at[:, :, 1].set(jnp.where(ts[:, None] >= 6.0, 0.5, 2.0) * jnp.array([1.0, -3.0]))
    return {
        "z1": jnp.zeros((T, 2, 3)).at[:, 1, 0].set(z1_max),
        "zeta3_tilde": -0.1 * ts, "cross_track": 0.2 * ts, "along_track": -ts,
        "sigma1": sigma1, "U_d": 2.0 * jnp.ones(T),
        "frame_velocity": jnp.stack([ts, -0.5 * ts, 0 * ts], axis=1),
        "zeta": jnp.zeros((T, 3)).at[:, 2].set(0.3 * ts), "eta": eta, "nu": nu,
    }


@pytest.mark.unit
def test_design3_definitions_on_hand_made_series():
    ts = jnp.arange(11.0)  # 0, 1, ..., 10 s
    sigma1 = jnp.clip(ts / 4.0, 0.0, 1.0)  # 0.25 per s: first above 0.5 at t = 3
    z1_max = jnp.where(ts < 5.0, 3.0, 0.5)  # coordinated (threshold 1) from t = 5
    s = _design3_series(ts, sigma1, z1_max)
    conv = types.SimpleNamespace(coordination_time=jnp.asarray(5.0))
    opts = {"coordination_threshold": 1.0, "settle_margin": 1.0, "end_window": 2.0}
    m = per_design.design_metrics("design3", None, opts, ts, s, conv)
    assert float(m["frame_start_time_s"]) == 3.0
    assert float(m["frame_turn_rad"]) == pytest.approx(0.9)  # 0.3 rad/s for 3 s
    np.testing.assert_allclose(m["vessel_turn_rad"], [0.03, -0.06])
    # trapezoid of U_d sigma_1 = 0.5 t (t <= 4) over 0..5 s: 4 + 1.75 (4..5: 2 -> 2)
    assert float(m["frame_travel_before_coordination_m"]) == pytest.approx(0.25 * 16 + 2.0)
    assert float(m["sigma1_max_while_uncoordinated"]) == 1.0  # t = 4: sigma_1 = 1 while |z1| = 3
    assert float(m["z1_inf_end_max"]) == 0.5
    assert float(m["along_track_end_max"]) == 10.0 and float(m["cross_track_final"]) == pytest.approx(2.0)
    assert float(m["zeta3_tilde_at_coordination"]) == pytest.approx(0.5)
    # after coordination: t >= 6, where |v| = 0.5 and 1.5
    assert float(m["max_abs_sway_after_coordination"]) == 1.5
    np.testing.assert_allclose(m["max_abs_sway"], [2.0, 6.0])
    assert float(m["frame_sway_max_abs_after_coordination"]) == 5.0  # |fv_2| = 0.5 t at t = 10
    # never coordinated: no window after it, the whole run for the travel, the nearest-time rules
    never = per_design.design_metrics("design3", None, opts, ts, s, types.SimpleNamespace(coordination_time=jnp.inf))
    assert np.isnan(float(never["max_abs_sway_after_coordination"]))
    assert np.isnan(float(never["zeta3_tilde_at_coordination"]))
    assert float(never["frame_travel_before_coordination_m"]) == pytest.approx(4.0 + 2.0 * 6)
    # F never moves: the turns are measured at the last output time
    still = per_design.design_metrics("design3", None, opts, ts, _design3_series(ts, 0 * ts, z1_max), conv)
    assert np.isnan(float(still["frame_start_time_s"])) and float(still["frame_turn_rad"]) == pytest.approx(3.0)
    assert float(still["sigma1_max_while_uncoordinated"]) == 0.0


def _short(name, t_final=40.0, dt_save=2.0):
    cfg, _ = load_config(ROOT / "configs" / f"{name}.toml")
    cfg["simulation"].update(t_final=t_final, dt_save=dt_save)
    return cfg


@pytest.mark.parametrize("name", ["design2_blackout", "design3_case2"])
def test_the_study_row_equals_the_run_for_every_per_design_metric(name, tmp_path):
    """The row a study or sweep computes inside its solve (batch.StudySummary) holds the
    single run's per-design metrics, the same numbers."""
    from formation_jax.cases import build_scenario
    from formation_jax.config import dump_toml
    from formation_jax.experiments.batch import StudySummary
    from formation_jax.pipeline import run

    cfg = _short(name)
    cfg.pop("montecarlo", None)
    if name == "design2_blackout":
        cfg["faults"][0]["start"] = 10.0  # within the short run
    sc = build_scenario(cfg, dump_toml(cfg))
    m = run(sc).metrics
    summary = StudySummary.of(sc)
    out = eqx.filter_jit(summary)(sc.design, sc.y0, jnp.asarray(sc.ts), sc.settings, 10.0)
    assert bool(out["success"])
    row = metric_table.from_metrics(m, sc)
    cols = per_design.column_names(sc)
    assert set(cols) <= set(out["metrics"]) and set(cols) <= set(row)
    r = sc.design.vessels.M.shape[0]
    assert {f"max_abs_sway_{r}"} <= set(cols)
    if name.startswith("design2"):
        assert {"b_hat_final_3_3", "max_abs_tau_3", "s1_inf_max_after_per_vessel_1", "tracking_time_s"} <= set(cols)
        # a blackout at 10 s: the after-fault maxima are finite
        assert np.isfinite(m["b_tilde_inf_max_after_per_vessel"]).all()
    # two compiled programs of the same solve: the study's keeps its states for the metrics,
    # the run's its signals; their rounding differs, and with it a step decision now and then
    # (155 against 156 steps on Design 2), within the solve's tolerance (1e-8); the
    # tolerance of the table-against-run tests (test_montecarlo_study)
    for c in cols:
        assert float(out["metrics"][c]) == pytest.approx(row[c], rel=1e-6, abs=1e-9, nan_ok=True), c
    assert set(m) >= set(per_design.metric_names(sc))


def test_design1_study_config_has_its_columns():
    """The columns of a Design 1 scenario, traced without a solve, name each vessel."""
    sc = load_scenario(ROOT / "configs" / "design1_case1.toml")
    cols = per_design.column_names(sc)
    assert cols == ["U_d_final", "max_abs_sway_1", "max_abs_sway_2", "max_abs_sway_3", "path_speed_mean_window",
                    "surge_final_1", "surge_final_2", "surge_final_3", "theta_rate_error_final", "z_pos_inf_initial"]
