"""The per-design metrics (metrics.scenario): one implementation for a run's metrics.json
and a study's or sweep's table. Unit tests of the definitions on hand-made series, and for
Designs 2 (with a blackout) and 3 the row a study computes inside its solve against the
single run's metrics.json (Design 1's is in test_montecarlo_study, through the commands)."""

import json
import types
from pathlib import Path

import equinox as eqx
import jax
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


def _healthy_design(r=2):
    """What design3's metrics read of a design: its formation l_i(t) and its fault chain."""
    from formation_jax.faults import NoFaults

    return types.SimpleNamespace(formation=lambda t: jnp.zeros((r, 3)), faults=NoFaults())


@pytest.mark.unit
def test_design3_definitions_on_hand_made_series():
    ts = jnp.arange(11.0)  # 0, 1, ..., 10 s
    sigma1 = jnp.clip(ts / 4.0, 0.0, 1.0)  # 0.25 per s: first above 0.5 at t = 3
    z1_max = jnp.where(ts < 5.0, 3.0, 0.5)  # coordinated (threshold 1) from t = 5
    s = _design3_series(ts, sigma1, z1_max)
    opts = {"coordination_threshold": 1.0, "settle_margin": 1.0, "end_window": 2.0}
    # one compiled program for the three cases below, as a study's block computes them
    metrics = jax.jit(lambda s, t_c: per_design.design_metrics(
        "design3", _healthy_design(), opts, ts, s, types.SimpleNamespace(coordination_time=t_c)))
    m = metrics(s, jnp.asarray(5.0))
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
    never = metrics(s, jnp.asarray(jnp.inf))
    assert np.isnan(float(never["max_abs_sway_after_coordination"]))
    assert np.isnan(float(never["zeta3_tilde_at_coordination"]))
    assert float(never["frame_travel_before_coordination_m"]) == pytest.approx(4.0 + 2.0 * 6)
    # F never moves: the turns are measured at the last output time
    still = metrics(_design3_series(ts, 0 * ts, z1_max), jnp.asarray(5.0))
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


@pytest.mark.unit
def test_column_shapes_are_traced_once_per_structure_then_read_from_the_cache(tmp_path, monkeypatch):
    """The per-design metrics' shapes are traced once per structure and kept in the cache
    folder: a later Scenario of the same structure with other values (another process: the
    in-memory cache cleared) reads them without a trace; other [report] options are another
    key (traced again), and a damaged file is traced again and rewritten."""
    monkeypatch.setenv("FORMATION_JAX_CACHE", str(tmp_path))
    cfg = ROOT / "configs" / "design1_case1.toml"
    sc = load_scenario(cfg)
    traced = per_design._trace_shapes(sc)
    assert per_design.metric_shapes(sc) == traced and traced["surge_final"] == (3,)
    (stored,) = (tmp_path / "shapes").glob("*.json")

    def refuse(sc):
        raise AssertionError("traced again")

    traced_for = per_design._trace_shapes
    per_design._SHAPES.clear()
    monkeypatch.setattr(per_design, "_trace_shapes", refuse)
    other_values = load_scenario(cfg, ["gains.K_d=[1e5, 1e5, 2e7]", "initial.theta=5.0"])
    assert per_design.metric_shapes(other_values) == traced
    with pytest.raises(AssertionError, match="traced again"):
        per_design.metric_shapes(load_scenario(cfg, ["report.window=[50.0, 200.0]"]))
    monkeypatch.setattr(per_design, "_trace_shapes", traced_for)
    per_design._SHAPES.clear()
    stored.write_text("{not json")
    assert per_design.metric_shapes(other_values) == traced
    assert {k: tuple(v) for k, v in json.loads(stored.read_text()).items()} == traced


def _fleet_series(ts, u2, nan_from=None):
    """Three vessels: 1 and 3 still at (0, 0) and (0, 20); vessel 2 heads east (psi = pi/2)
    at surge speed u2(t) from (0, 10)."""
    T = ts.shape[0]
    eta = jnp.zeros((T, 3, 3)).at[:, 2, 1].set(20.0).at[:, 1, 1].set(10.0 + 5.0 * ts).at[:, 1, 2].set(jnp.pi / 2)
    nu = jnp.zeros((T, 3, 3)).at[:, 1, 0].set(u2)
    if nan_from is not None:
        eta = eta.at[ts >= nan_from].set(jnp.nan)
    return {"eta": eta, "nu": nu, "U_d": 1.5 * jnp.ones(T)}


def _stand_in(*faults):
    from formation_jax.faults import Faults

    M = jnp.broadcast_to(jnp.eye(3) * 2.0, (3, 3, 3))
    return types.SimpleNamespace(faults=Faults(tuple(faults)), vessels=types.SimpleNamespace(M=M, D_u=M / 4.0))


def _compiled_metrics(design, options):
    """fault_case.metrics of a stand-in design as the study block and `run` call it: inside one
    compiled program (evaluated op by op, this test compiled ~200 small programs instead)."""
    from formation_jax.metrics import fault_case

    return jax.jit(lambda *series: fault_case.metrics(design, options, *series))


@pytest.mark.unit
def test_blackout_metrics_on_hand_made_series():
    from formation_jax.faults import blackout
    from formation_jax.metrics import fault_case

    ts = jnp.arange(0.0, 601.0, 10.0)
    u2 = jnp.where(ts >= 100.0, 1.0 / (1.0 + 0.02 * (ts - 100.0)), 1.0)  # 1/u rises at 0.02 per s
    s = _fleet_series(ts, u2)
    design = _stand_in(blackout(jnp.array([0.0, 1.0, 0.0]), start=100.0))
    pw = 1.0 - ts / 1000.0
    l = jnp.zeros((ts.shape[0], 3, 3))
    metrics = _compiled_metrics(design, {"after": None})
    m = metrics(ts, s, {"e": ts / 2.0}, 2.0 * jnp.ones_like(ts), pw, l)
    assert float(m["after_s"]) == 100.0 and float(m["solved_to_end"]) == 1.0 and float(m["solved_until_s"]) == 600.0
    assert float(m["e_max_after"]) == 300.0 and float(m["e_max_after_time_s"]) == 600.0 and float(m["e_end"]) == 300.0
    assert float(m["failed_at_s"]) == 100.0
    np.testing.assert_allclose(m["failed_position_at_fault"], [0.0, 510.0])
    # rows at 100, 250, 450, 550 s and the end; course east (90 deg), speed u2
    np.testing.assert_allclose(np.asarray(m["failed_drift"])[:, 0], [100.0, 250.0, 450.0, 550.0, 600.0])
    np.testing.assert_allclose(np.asarray(m["failed_drift"])[:, 3], 1.0 / (1.0 + 0.02 * np.array([0, 150, 350, 450, 500])))
    np.testing.assert_allclose(np.asarray(m["failed_drift"])[:, 4], 90.0)
    np.testing.assert_allclose(m["failed_course_range_deg"], [90.0, 90.0])
    assert float(m["failed_inverse_surge_slope"]) == pytest.approx(0.02, rel=1e-9)
    assert float(m["failed_inverse_surge_slope_model"]) == pytest.approx(0.25)  # d_u / m_11 of the stand-in
    # l = 0: the spacing error is the distance of each pair; the largest is 1-2 at the end (3010 m)
    assert float(m["spacing_error_max_after"]) == pytest.approx(3010.0) == float(m["spacing_error_end"])
    assert float(m["relative_heading_error_max_after"]) == pytest.approx(np.pi / 2)
    assert float(m["path_following_at_fault"]) == pytest.approx(0.9) and float(m["path_following_min_after"]) == pytest.approx(0.4)
    # a solve that stopped at 500 s: the metrics over the solved part, the missing drift row NaN
    cut = metrics(ts, _fleet_series(ts, u2, nan_from=500.0), {"e": ts / 2.0}, 2.0 * jnp.ones_like(ts), pw, l)
    assert float(cut["solved_to_end"]) == 0.0 and float(cut["solved_until_s"]) == 490.0
    assert float(cut["e_end"]) == 245.0
    drift = np.asarray(cut["failed_drift"])
    np.testing.assert_allclose(drift[[0, 1, 2, 4], 0], [100.0, 250.0, 450.0, 490.0])
    assert np.isnan(drift[3]).all()
    js = fault_case.for_json(cut, fault_case.echoes(design.faults, {}))
    assert [row[0] for row in js["failed_drift"] if np.isfinite(row[0])] == [100.0, 250.0, 450.0, 490.0]
    assert js["failed_vessels"] == [2] and js["spacing_pairs"] == [[1, 2], [1, 3], [2, 3]] and js["solved_to_end"] is False
    # the vessel list of the mask empty: no fault, every value NaN, nothing for metrics.json
    none = _compiled_metrics(_stand_in(blackout(jnp.zeros(3), start=100.0)), {"after": None})(
        ts, s, {"e": ts}, jnp.ones_like(ts), pw, l)
    assert all(np.isnan(np.asarray(v, float)).all() for k, v in none.items() if k not in ("solved_until_s", "solved_to_end",
                                                                                         "e_end", "U_d_end"))
    assert fault_case.for_json(none, {}) == {}


@pytest.mark.unit
def test_surge_limit_metrics_on_hand_made_series():
    from formation_jax.faults import SurgeLimit
    from formation_jax.metrics import fault_case

    ts = jnp.arange(0.0, 601.0, 10.0)
    u1 = jnp.where(ts >= 300.0, 5.0, 4.0)  # at the limit (within band 0.1 of u_max = 5) from 300 s
    s = _fleet_series(ts, 2.0)
    s["nu"] = s["nu"].at[:, 0, 0].set(u1)
    speed = jnp.where(ts >= 300.0, 1.0, 3.0)
    design = _stand_in(SurgeLimit(jnp.array([1.0, 0.0, 0.0]), 5.0, start=0.0, band=0.1))
    m = _compiled_metrics(design, {"after": 200.0})(ts, s, {}, speed, jnp.ones_like(ts), jnp.zeros((ts.shape[0], 3, 3)))
    assert float(m["after_s"]) == 200.0 and float(m["u_max"]) == 5.0
    np.testing.assert_array_equal(np.isnan(np.asarray(m["surge_max_limited"])), [False, True, True])
    assert float(m["surge_max_limited"][0]) == 5.0 and float(m["surge_excess_max"]) == 0.0
    assert float(m["limited_fraction_after"]) == pytest.approx(31 / 41)  # 300..600 of 200..600 s
    assert float(m["formation_speed_while_limited"]) == 1.0 and float(m["formation_speed_while_free"]) == 3.0
    np.testing.assert_allclose(m["surge_max_per_vessel_after"], [5.0, 2.0, 0.0])
    js = fault_case.for_json(m, fault_case.echoes(design.faults, {}))
    assert js["limited_vessels"] == [1] and js["surge_max_limited"][0] == 5.0 and np.isnan(js["surge_max_limited"][1:]).all()
    assert "failed_drift" not in js
