"""Monte Carlo studies from a config ([montecarlo], `formation-jax montecarlo`) and sweeps.

One small Design 1 study (20 s, 11 output times, 10 scenarios, 4 lanes per solve)
serves every test, so that one compilation serves the in-process tests."""

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from formation_jax.cli import main
from formation_jax.config import load_config
from formation_jax.config import dump_toml as dumps
from formation_jax.config.paths import set_path
from formation_jax.experiments.study_command import montecarlo
from formation_jax.experiments.statistics import wilson_interval
from formation_jax.metrics import table as metric_table

ROOT = Path(__file__).resolve().parent.parent
N = 10


def study_config():
    cfg, _ = load_config(ROOT / "configs" / "design1_case1.toml")
    cfg["title"] = "test study"
    cfg["simulation"].update(t_final=20.0, dt_save=2.0, rtol=1e-6, atol=1e-6, max_steps=3000)
    cfg["formation"].pop("steps")
    cfg["speed"].pop("steps")
    cfg["faults"] = [{"kind": "blackout", "vessels": [1], "start": 5.0}]
    cfg["montecarlo"] = {
        "seed": 7, "width": 4, "chunk": 3, "safety_distance": 20.0, "worst": 1,
        "vary": [
            {"path": "initial.eta", "dist": "normal", "std": [5.0, 5.0, 0.1], "add": True},
            {"path": "faults[1].vessels", "dist": "choice", "values": [[1], [2], [3], []]},
            {"path": "faults[1].start", "dist": "uniform", "low": 2.0, "high": 15.0},
            {"path": "gains.potential.a", "dist": "loguniform", "low": 1000.0, "high": 6000.0},
        ],
    }
    return cfg


AFTER_FAULT = ("fault_start", "min_distance_after_fault", "min_distance_after_fault_time", "min_distance_after_fault_pair_1",
               "collision_after_fault", "peak_formation_error_after_fault", "peak_path_error_after_fault",
               "recoordination_time")


def study_scenario():
    """The scenario of the study's config (its structure: the per-design columns)."""
    from formation_jax.cases import build_scenario

    cfg = study_config()
    cfg.pop("montecarlo")
    return build_scenario(cfg, dumps(cfg))


def assert_row_equals_run(ds, i, m, sc=None):
    """Every metric column of a study or sweep table (row i) equals the single run's
    metrics.json, the per-design and fault-case metrics (metrics.scenario) included, and
    every key of metrics.json is a table column except the few that are not measured."""
    from formation_jax.metrics import scenario as per_design

    sc = sc or study_scenario()
    row = metric_table.from_metrics(m, sc)
    assert set(row) == set(metric_table.columns(scenario=sc))
    assert {"surge_final_1", "surge_final_3", "max_abs_sway_2", "theta_rate_error_final", "U_d_final",
            "z_pos_inf_initial", "path_speed_mean_window", "z_inf_max_after", "failed_drift_5_4",
            "spacing_error_max_after", "failed_inverse_surge_slope"} <= set(per_design.column_names(sc))
    from formation_jax.metrics.convergence import DESIGN_NAMES
    from formation_jax.metrics.report import fault_events

    assert fault_events(sc.design.faults)["blackout"]  # so that the report-only keys below are the blackout's
    # what metrics.json holds besides the table's metrics: the blackout's own description
    # (fault_case.echoes), the report window, the solver's statistics, the thesis names
    report_only = {"failed_vessels", "spacing_pairs", "window_s", "solver", *DESIGN_NAMES["design1"]}
    in_table = set(metric_table.KEYS) | set(per_design.metric_names(sc))
    assert set(m) - in_table <= report_only, set(m) - in_table - report_only
    for c, v in row.items():
        got = float(ds[c].values[i])
        assert got == pytest.approx(v, rel=1e-6, abs=1e-9, nan_ok=True), c
    # the thesis-report names of metrics.json (z_inf_final, coordination_time_s, ...) are the
    # convergence columns under another name
    named = {k: v for names in DESIGN_NAMES.values() for k, v in names.items() if k in m}
    assert "coordination_time_s" in named and ("z_inf_final" in named or "z1_inf_final" in named)
    for k, c in named.items():
        assert float(ds[c].values[i]) == pytest.approx(m[k], rel=1e-6, abs=1e-9, nan_ok=True), k


def write_config(path, cfg):
    path.write_text(dumps(cfg))
    return path


def assert_same_table(a, b, rtol=0.0):
    """Bit for bit (rtol = 0), or floats within rtol (two devices: the sharded block is a
    separately compiled program whose reductions may round differently in the last bits)."""
    assert list(a.data_vars) == list(b.data_vars)
    np.testing.assert_array_equal(a["scenario"].values, b["scenario"].values)
    for k in a.data_vars:
        x, y = a[k].values, b[k].values
        if x.dtype.kind == "f" and rtol == 0.0:
            assert np.array_equal(x, y, equal_nan=True), k  # bit for bit
        elif x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=rtol, atol=0.0, equal_nan=True, err_msg=k)
        else:
            assert (x == y).all(), k


def env_for_subprocess(**extra):
    cache = os.environ.get("FORMATION_JAX_CACHE", str(ROOT / ".jax_cache"))
    return dict(os.environ, PYTHONPATH=str(ROOT), FORMATION_JAX_CACHE=cache, JAX_PLATFORMS="cpu", **extra)


def cli(*args, env=None, timeout=900):
    return subprocess.run([sys.executable, "-m", "formation_jax.cli", *map(str, args)], env=env or env_for_subprocess(),
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted study: table, the worst run and the report."""
    out = tmp_path_factory.mktemp("mc") / "ref"
    cfg = study_config()
    ds = montecarlo(cfg, N, out, chunk=N)
    return cfg, ds, out


def load_nc(path):
    import xarray as xr

    return xr.load_dataset(path, engine="h5netcdf")


# ----------------------------------------------------------------- the table
def test_table_columns_and_values(reference):
    cfg, ds, out = reference
    assert ds.sizes["scenario"] == N
    for c in ("initial.eta[1,1]", "initial.eta[3,3]", "faults[1].vessels", "faults[1].start",
              "gains.potential.a", "min_distance", "min_distance_time", "min_distance_pair_1", "collision",
              "peak_formation_error_after_fault", "peak_path_error_after_fault", "recoordination_time",
              "control_energy", "time_at_limit", "success", "num_steps", "num_rejected_steps", "reason",
              "surge_final_1", "max_abs_sway_3", *metric_table.columns(scenario=study_scenario())):
        assert c in ds, c
    assert ds["success"].values.all() and (ds["reason"].values == "").all()
    assert set(ds["faults[1].vessels"].values) <= {"[1]", "[2]", "[3]", "[]"}
    st = ds["faults[1].start"].values
    assert np.all((st >= 2.0) & (st <= 15.0))
    a = ds["gains.potential.a"].values
    assert np.all((a >= 1000.0) & (a <= 6000.0))
    # an offset of the config's initial eta (80.3) with std 5
    assert np.all(np.abs(ds["initial.eta[1,1]"].values - 80.3) < 25.0)
    assert np.all(ds["num_steps"].values > 0)
    # the CSV and the NetCDF hold the same table
    import pandas as pd

    df = pd.read_csv(out / "scenarios.csv")
    assert len(df) == N and df["index"].tolist() == list(range(N))
    np.testing.assert_array_equal(df["min_distance"].values, ds["min_distance"].values)
    assert_same_table(load_nc(out / "scenarios.nc"), ds)
    # the worst run folder: the scenario with the smallest min distance, readable by the other commands
    worst = sorted((out / "worst").iterdir())
    i = int(np.argmin(ds["min_distance"].values))
    assert [w.name for w in worst] == [f"01_scenario{i:06d}"]
    m = json.loads((worst[0] / "metrics.json").read_text())
    assert_row_equals_run(ds, i, m)
    assert load_nc(worst[0] / "trajectory.nc")["eta"].shape == (11, 3, 3)
    # its own figures are not drawn by the study (montecarlo.worst_figures = false), but by `plot`
    assert not list(worst[0].glob("*.png"))
    assert main(["plot", str(worst[0]), "--only", "north_east"]) == 0
    assert (worst[0] / "north_east.png").stat().st_size > 1000
    # healthy scenarios (the inert fault, vessels = []): no after-fault metrics, empty CSV cells
    healthy = ds["faults[1].vessels"].values == "[]"
    assert healthy.any() and (~healthy).any()
    for c in AFTER_FAULT:
        assert np.isnan(ds[c].values[healthy]).all(), c
        assert not np.isnan(ds[c].values[~healthy]).any(), c
        assert df[c][healthy].isna().all(), c  # an empty cell
    np.testing.assert_array_equal(ds["fault_start"].values[~healthy], ds["faults[1].start"].values[~healthy])
    rep = (out / "report.md").read_text()
    assert "10 of 10 scenarios solved" in rep and "figures/histograms.png" in rep
    assert f"`formation-jax plot STUDY/worst/{worst[0].name}`" in rep
    for f in ("histograms.png", "collision_rates.png", "scatter.png", "worst_north_east.png"):
        assert (out / "figures" / f).stat().st_size > 1000


def test_same_table_for_chunk_sizes_1_7_and_n(reference, tmp_path):
    cfg, ref, _ = reference
    for chunk in (1, 7):
        ds = montecarlo(cfg, N, tmp_path / f"c{chunk}", chunk=chunk, worst=0, report=False)
        assert_same_table(ds, ref)
        assert len(list((tmp_path / f"c{chunk}" / "chunks").glob("chunk-*.npz"))) == -(-N // chunk)
    assert_same_table(montecarlo(cfg, N, None, worst=0), ref)  # in memory


def test_worst_figures_on_request(reference, tmp_path):
    """montecarlo.worst_figures (--worst-figures): each worst run folder gets its own figures;
    the table is the same."""
    from formation_jax.cli.parser import build_parser

    cfg, ref, _ = reference
    ds = montecarlo(cfg, N, tmp_path / "f", chunk=N, worst=1, report=False, worst_figures=True)
    assert_same_table(ds, ref)
    (w,) = (tmp_path / "f" / "worst").iterdir()
    assert "north_east.png" in {f.name for f in w.glob("*.png")}
    args = build_parser().parse_args(["montecarlo", "c.toml", "--out", "o", "--worst-figures"])
    assert args.worst_figures is True


def test_study_block_is_exported_once_per_structure_and_constants(reference, tmp_path, monkeypatch):
    """A study's block is a jax.export artifact in the cache folder (batch._block_exported): a
    later process loads it instead of tracing, and gets the same table bit for bit; a study
    whose shared constants differ (a gain no scenario varies) gets its own artifact."""
    from formation_jax import aot

    cfg, ref, _ = reference
    monkeypatch.setenv("FORMATION_JAX_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(aot, "_LOADED", {})  # as a fresh process: nothing loaded yet
    artifacts = lambda: sorted((tmp_path / "cache" / "exported").glob("study-block-*.bin"))  # noqa: E731
    ds = montecarlo(cfg, N, None, worst=0)
    assert len(artifacts()) == 1
    assert_same_table(ds, ref)
    monkeypatch.setattr(aot, "_LOADED", {})
    assert_same_table(montecarlo(cfg, N, None, worst=0), ref)  # loaded from the file
    assert len(artifacts()) == 1
    other = study_config()
    other["gains"]["K_d"] = [7.0e4, 7.0e4, 1.3e7]
    ds2 = montecarlo(other, N, None, worst=0)
    assert len(artifacts()) == 2
    assert not np.array_equal(ds2["control_energy"].values, ref["control_energy"].values)


def test_scenario_depends_only_on_seed_and_index(reference):
    """Scenario i's draws and results do not depend on its neighbours or its lane."""
    from formation_jax.experiments.runner import MonteCarloSource, check_study, compute, concat_tables, engine_for
    from formation_jax.experiments.study_spec import draw, parse_study

    cfg, ref, _ = reference
    study = parse_study(cfg, n=N)
    big = parse_study(cfg, n=1000)
    d5 = draw(study, 5)
    assert all(np.array_equal(np.asarray(d5[k]), np.asarray(draw(big, 5)[k])) for k in d5)
    base = check_study(cfg, study)
    tab = concat_tables(list(compute(MonteCarloSource(cfg, study), [9, 5, 2], base, engine_for(base, 4, 20.0))))
    for k in ("min_distance", "peak_formation_error_after_fault", "num_steps", "faults[1].start"):
        np.testing.assert_array_equal(tab[k], ref[k].values[[2, 5, 9]])
    other = parse_study(set_path(cfg, "montecarlo.seed", 8), n=N)
    assert not np.array_equal(draw(other, 5)["initial.eta"], d5["initial.eta"])


@pytest.mark.slow
def test_two_devices_give_the_same_table(reference, tmp_path):
    cfg, ref, _ = reference
    path = write_config(tmp_path / "study.toml", cfg)
    code = textwrap.dedent(f"""
        import jax, json
        assert len(jax.local_devices()) == 2
        from formation_jax.experiments.study_command import montecarlo
        montecarlo({str(path)!r}, {N}, {str(tmp_path / 'out')!r}, worst=0, report=False)
        print(json.load(open({str(tmp_path / 'out' / 'run.json')!r}))["devices"])
    """)
    env = env_for_subprocess(XLA_FLAGS="--xla_force_host_platform_device_count=2")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip().endswith("2")
    # every float column to 1e-11 relative (measured: control_energy differed in its last
    # bits, and since the per-design columns, max_abs_sway_2 of one scenario by 1.2e-12; the
    # sharded block is a separately compiled program)
    assert_same_table(load_nc(tmp_path / "out" / "scenarios.nc"), ref, rtol=1e-11)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_importing_the_package_does_not_start_the_xla_backend():
    """jax.distributed.initialize must run before the backend starts; the CLI builds its
    parser (importing every command's module) before a Monte Carlo study calls it."""
    code = ("import importlib, pkgutil, formation_jax, jax._src.xla_bridge as xb\n"
            "from formation_jax import cli; cli.build_parser()\n"
            "bad = []\n"
            "for m in pkgutil.walk_packages(formation_jax.__path__, 'formation_jax.'):\n"
            "    if m.name.endswith('__main__'):\n"
            "        continue  # running it is the CLI itself\n"
            "    importlib.import_module(m.name)\n"
            "    bad += [m.name] if xb._backends and not bad else []\n"
            "print(bad)\n")
    out = subprocess.run([sys.executable, "-c", code], env=env_for_subprocess(), capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"


@pytest.mark.slow
def test_two_processes_give_the_same_table(reference, tmp_path):
    cfg, ref, _ = reference
    path = write_config(tmp_path / "study.toml", cfg)
    port = free_port()
    procs = []
    for pid in (0, 1):
        env = env_for_subprocess(FORMATION_JAX_COORDINATOR=f"127.0.0.1:{port}", FORMATION_JAX_NUM_PROCESSES="2",
                                 FORMATION_JAX_PROCESS_ID=str(pid))
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "formation_jax.cli", "montecarlo", str(path), "--n", str(N), "--out",
             str(tmp_path / "out"), "--chunk", "3", "--worst", "0", "--no-report", "--quiet"],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    outs = [p.communicate(timeout=900) for p in procs]
    for p, (o, e) in zip(procs, outs):
        assert p.returncode == 0, e[-3000:]
    assert "10 scenarios, 10 solved" in outs[0][0]
    assert json.loads((tmp_path / "out" / "run.json").read_text())["processes"] == 2
    assert_same_table(load_nc(tmp_path / "out" / "scenarios.nc"), ref)


@pytest.mark.slow
def test_kill9_then_rerun_equals_uninterrupted(reference, tmp_path):
    cfg, ref, ref_out = reference
    path = write_config(tmp_path / "study.toml", cfg)
    out = tmp_path / "out"
    args = ("montecarlo", path, "--n", N, "--out", out, "--chunk", 2, "--quiet")
    r = cli(*args, env=env_for_subprocess(FORMATION_JAX_KILL_AFTER_CHUNKS="1"))
    assert r.returncode == -9, r.stderr[-2000:]
    before = {f.name: f.stat().st_mtime_ns for f in (out / "chunks").glob("chunk-*.npz")}
    assert 1 <= len(before) < 5 and not (out / "scenarios.csv").exists()
    r = cli(*args)
    assert r.returncode == 0, r.stderr[-2000:]
    after = {f.name: f.stat().st_mtime_ns for f in (out / "chunks").glob("chunk-*.npz")}
    assert len(after) == 5 and all(after[k] == v for k, v in before.items())  # only the missing chunks computed
    assert (out / "scenarios.csv").read_bytes() == (ref_out / "scenarios.csv").read_bytes()
    # the same report, but for the line naming the base config (a file here, a dict in the reference)
    rep, ref_rep = ((d / "report.md").read_text().splitlines() for d in (out, ref_out))
    assert f"- base config: `{path}`, case D1-1, \"test study\"" in rep
    assert [x for x in rep if not x.startswith("- base config:")] == [x for x in ref_rep if not x.startswith("- base config:")]
    assert_same_table(load_nc(out / "scenarios.nc"), ref)


# ----------------------------------------------------------------- failures
def test_failed_scenario_is_flagged_and_isolated(reference):
    """A stiff scenario (max_steps) and a NaN initial state in one batch: flagged with
    their reasons, the others bit-identical to a batch without them."""
    import equinox as eqx

    from formation_jax.experiments.batch import combine, failure_reasons, stack_designs
    from formation_jax.experiments.runner import base_of, engine_for

    cfg, _, _ = reference
    base = base_of(cfg)
    d0, y0 = base.raw.design, base.raw.y0
    stiff = eqx.tree_at(lambda d: d.K_d, d0, np.asarray(d0.K_d) * 1e9)
    y_nan = dict(y0, eta=np.asarray(y0["eta"]).copy())
    y_nan["eta"][0, 0] = np.nan
    eng = engine_for(base, 4, 20.0)

    def solve(designs, y0s):
        static, arrays = stack_designs(designs)
        _, ys = stack_designs(y0s)
        return eng.solve(static, combine, arrays, ys)

    bad = solve([d0, stiff, d0, d0], [y0, y0, y0, y_nan])
    good = solve([d0, d0, d0, d0], [y0, y0, y0, y0])
    assert bad["success"].tolist() == [True, False, True, False]
    reasons = failure_reasons(bad["success"], bad["result_code"])
    assert reasons[1] == "max_steps_reached" and reasons[0] == reasons[2] == ""
    assert reasons[3] != ""
    assert np.isnan(bad["metrics"]["min_distance"][[1, 3]]).all()
    for k in metric_table.columns():
        np.testing.assert_array_equal(bad["metrics"][k][[0, 2]], good["metrics"][k][[0, 2]])
    assert bad["num_steps"][1] == 3000


def test_invalid_sample_is_flagged_not_solved(reference):
    """A draw the builder rejects (a normal tail making a gain negative) becomes a failed
    row with the builder's sentence."""
    from formation_jax.experiments.runner import MonteCarloSource, base_of, block_table, build_block
    from formation_jax.experiments.study_spec import draw, parse_study

    cfg = set_path(reference[0], "montecarlo.vary[4]", {"path": "gains.potential.a", "dist": "normal", "mean": 3000.0, "std": 1400.0})
    study = parse_study(cfg, n=400)
    i = next(i for i in range(400) if draw(study, i)["gains.potential.a"] < 0)
    base = base_of(cfg)
    _, _, _, rows, errors = build_block(MonteCarloSource(cfg, study), [0, i], base)
    assert errors[0] == "" and errors[1].startswith("invalid_config: gains.potential.a = ")
    out = {"success": np.array([True, True]), "result_code": np.array([0, 0]), "num_steps": np.array([5, 5]),
           "num_rejected_steps": np.array([0, 0]), "metrics": {"min_distance": np.array([1.0, 2.0])}}
    tab = block_table(MonteCarloSource(cfg, study), [0, i], rows, errors, out)
    assert tab["success"].tolist() == [True, False] and np.isnan(tab["min_distance"][1])
    assert tab["reason"][1].startswith("invalid_config") and tab["result_code"][1] == -1


# ------------------------------------------------------------ known answers
def test_wilson_interval_values():
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.27753), abs=1e-5)
    assert wilson_interval(10, 10) == pytest.approx((0.72247, 1.0), abs=1e-5)
    assert wilson_interval(5, 10) == pytest.approx((0.23659, 0.76341), abs=1e-5)


@pytest.mark.unit
def test_spearman_equals_scipys_with_ties_and_nans():
    """The report's rank correlation (statistics.spearman, NumPy only) against
    scipy.stats.spearmanr on the finite pairs: ties (a rounded column), NaNs left out, a
    perfectly monotone pair, and the nan cases (fewer than 3 pairs, a constant column)."""
    from scipy.stats import spearmanr

    from formation_jax.experiments.statistics import ranks, spearman

    rng = np.random.default_rng(3)
    x = np.round(rng.normal(size=200), 1)  # many ties
    y = x ** 3 + rng.normal(scale=0.5, size=200)
    y[[5, 17]] = np.nan
    x[40] = np.inf
    ok = np.isfinite(x) & np.isfinite(y)
    assert spearman(x, y) == pytest.approx(spearmanr(x[ok], y[ok]).statistic, rel=1e-12)
    assert 0.5 < spearman(x, y) < 1.0
    assert ranks([3.0, 1.0, 3.0, 2.0]).tolist() == [3.5, 1.0, 3.5, 2.0]
    assert spearman(np.arange(10.0), np.exp(np.arange(10.0))) == pytest.approx(1.0, abs=1e-15)
    assert np.isnan(spearman([1.0, 2.0], [2.0, 1.0])) and np.isnan(spearman(np.ones(5), np.arange(5.0)))


def test_collision_rate_known_answers(reference, tmp_path):
    cfg = reference[0]
    # safety distance above the formation spacing (80 m): every scenario collides
    ds = montecarlo(cfg, N, tmp_path / "all", overrides=["montecarlo.safety_distance=1000.0"], worst=0)
    assert ds["collision"].values.tolist() == [1.0] * N
    assert "10/10 = 100.0 % (95 % Wilson interval 72.2 to 100.0 %)" in (tmp_path / "all" / "report.md").read_text()
    # no vessel fails (the inert fault): none comes within 20 m
    cfg0 = set_path(cfg, "montecarlo.vary[2].values", [[]])
    ds = montecarlo(cfg0, N, tmp_path / "none", worst=0)
    assert ds["collision"].values.tolist() == [0.0] * N and np.all(ds["min_distance"].values > 20.0)
    rep = (tmp_path / "none" / "report.md").read_text()
    assert "0/10 = 0.0 % (95 % Wilson interval 0.0 to 27.8 %)" in rep
    assert "| [] | 10 | 0 | 0.0 % | 0.0 - 27.8 % |" in rep


# --------------------------------------------------------------- bad inputs
BAD = [
    ("vary[1].dist", "gauss", None, "montecarlo.vary[1].dist = 'gauss' is not valid; expected one of"),
    ("n", -3, None, "n = -3 must be a positive whole number"),
    (None, None, ["--n", "0"], "n = 0 must be a positive whole number"),
    (None, None, ["--n", "4", "--set", "montecarlo.vary[3].dist=beta"], "montecarlo.vary[3].dist = 'beta' is not valid"),
    ("vary[3].low", 30.0, None, "low = 30 is above high = 15; expected low <= high"),
    ("vary[2].values", [[1], [4]], None, "faults[1].vessels = [4]: vessel 4 does not exist; expected numbers from 1 to 3"),
    ("vary[4].path", "gains.Kd", None, "gains.Kd is not a known key"),
    ("vary[1].path", "initial.eta[6]", None, "initial.eta[6] does not exist; initial.eta has 3 entries (indices 1 to 3)"),
    ("vary[4].low", 0.0, None, "dist = 'loguniform' needs low > 0"),
    ("worst_metric", "speed", None, "montecarlo.worst_metric = 'speed' is not a metric"),
    ("worst_figures", "yes", None, "montecarlo.worst_figures = 'yes' is not true or false"),
    ("vary[3].path", "simulation.t_final", None, "the output times (simulation.t_start, t_final, dt_save) differ"),
]


@pytest.mark.parametrize("key,value,extra,message", BAD, ids=[b[3][:30] for b in BAD])
def test_bad_montecarlo_section(tmp_path, capsys, key, value, extra, message):
    cfg = study_config()
    if key is not None:
        cfg = set_path(cfg, f"montecarlo.{key}", value)
    path = write_config(tmp_path / "bad.toml", cfg)
    args = ["montecarlo", str(path), "--out", str(tmp_path / "out"), "--quiet"] + (extra or ["--n", "4"])
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert err.count("\n") == 1 and "Traceback" not in err  # one sentence
    assert not (tmp_path / "out").exists()  # nothing computed, nothing written


def test_folder_of_another_study_is_refused(reference, capsys):
    cfg, _, out = reference
    path = write_config(out.parent / "other.toml", cfg)
    before = sorted(p.name for p in (out / "chunks").iterdir())
    assert main(["montecarlo", str(path), "--n", str(N), "--out", str(out), "--seed", "8", "--quiet"]) == 2
    assert "made from another config, seed, n or width; use a new --out folder" in capsys.readouterr().err
    assert sorted(p.name for p in (out / "chunks").iterdir()) == before


# --------------------------------------------------------------------- sweep
def test_sweep_grid_point_equals_the_single_run(reference, tmp_path, capsys):
    from formation_jax.cases import build_scenario
    from formation_jax.pipeline import run

    cfg = reference[0]
    path = write_config(tmp_path / "study.toml", cfg)
    out = tmp_path / "sweep"
    rc = main(["sweep", str(path), "--grid", "gains.potential.a=2000:4000:2", "--grid", "gains.K_d[1]=5e4:8e4:2",
               "--out", str(out), "--metric", "peak_formation_error_after_fault", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    import pandas as pd

    df = pd.read_csv(out / "sweep.csv")
    assert df[["gains.potential.a", "gains.K_d[1]"]].values.tolist() == [[2000, 5e4], [2000, 8e4], [4000, 5e4], [4000, 8e4]]
    assert (out / "sweep_peak_formation_error_after_fault.png").stat().st_size > 1000
    row = df.iloc[2]
    single = set_path(set_path(cfg, "gains.potential.a", 4000.0), "gains.K_d[1]", 5e4)
    single.pop("montecarlo")
    m = run(build_scenario(single, dumps(single))).metrics
    assert_row_equals_run(load_nc(out / "sweep.nc"), 2, m)
    for k in metric_table.columns(scenario=study_scenario()):  # the CSV holds the same numbers (NaN: an empty cell)
        assert row[k] == pytest.approx(float(load_nc(out / "sweep.nc")[k].values[2]), rel=1e-15, nan_ok=True), k
    # the neighbouring grid points differ by much more than that
    assert abs(df.iloc[0]["peak_formation_error_after_fault"] - m["peak_formation_error_after_fault"]) > 1e-2 * m["peak_formation_error_after_fault"]


def test_sweep_bad_grid(tmp_path, capsys):
    path = write_config(tmp_path / "study.toml", study_config())
    assert main(["sweep", str(path), "--grid", "gains.potential.aa=1:2:2", "--out", str(tmp_path / "o")]) == 2
    assert "gains.potential.aa is not a known key" in capsys.readouterr().err
    assert main(["sweep", str(path), "--grid", "gains.potential.a=5:2:2", "--out", str(tmp_path / "o")]) == 2
    assert "low = 5 is above high = 2" in capsys.readouterr().err


# ------------------------------------------------------- after the fault, against healthy
@pytest.mark.slow
def test_after_fault_metrics_and_the_healthy_twin(tmp_path):
    """Faults at 30-40 s of 60 s, after the closest approach of the start-up: the after-fault
    metrics of the faulty scenarios differ from the whole-run ones and from their healthy
    twins (measured over the same window); a healthy scenario's after-fault cells are empty;
    the report names the faults and the varied entries."""
    cfg = study_config()
    cfg["simulation"].update(t_final=60.0, dt_save=2.0)
    cfg["montecarlo"] = {
        "seed": 3, "width": 6, "chunk": 6, "safety_distance": 20.0, "worst": 0, "compare_healthy": True,
        "worst_metric": "peak_formation_error_after_fault_vs_healthy",
        "vary": [
            {"path": "faults[1].vessels", "dist": "choice", "values": [[1], [2], []]},
            {"path": "faults[1].start", "dist": "uniform", "low": 30.0, "high": 40.0},
            {"path": "initial.eta", "dist": "normal", "std": [2.0, 2.0, 0.02], "add": True},
        ],
    }
    out = tmp_path / "mc"
    ds = montecarlo(cfg, 6, out)
    assert ds["success"].values.all()
    healthy = ds["faults[1].vessels"].values == "[]"
    assert healthy.any() and (~healthy).any(), ds["faults[1].vessels"].values
    f = ~healthy
    # the window starts at the sampled fault time
    np.testing.assert_array_equal(ds["fault_start"].values[f], ds["faults[1].start"].values[f])
    # the whole run's closest approach is the start-up transient, before any fault
    assert np.all(ds["min_distance_time"].values < 30.0)
    assert np.all(ds["min_distance_after_fault"].values[f] > ds["min_distance"].values[f])
    # its smooth counterpart has the same (hard) window: never below the hard minimum after the
    # fault, within the power mean's bound min N^(1/p) (N <= 31 times x 3 pairs), so above the
    # start-up's closest approach; without a fault it is the whole run's min_distance_smooth
    hard, smooth = ds["min_distance_after_fault"].values, ds["min_distance_after_fault_smooth"].values
    assert np.all(hard[f] <= smooth[f]) and np.all(smooth[f] <= hard[f] * 93 ** (1 / 50)), (hard[f], smooth[f])
    np.testing.assert_allclose(smooth[healthy], ds["min_distance_smooth"].values[healthy], rtol=1e-12)
    # a blackout never makes the formation error smaller than the same scenario's healthy twin over
    # the same window; at 30-40 s the start-up transient still decays, so the hard peak after the
    # fault is its value at the fault's start in both (measured: 8.8974 against 8.8973), and the
    # blackout shows at the end: the terminal error above the twin's (measured: 12.50 against
    # 10.29 and 12.50 against 11.72)
    peak, twin = ds["peak_formation_error_after_fault"].values, ds["peak_formation_error_after_fault_healthy"].values
    assert np.all(np.isfinite(twin[f])) and np.all(peak[f] >= twin[f]), (peak[f], twin[f])
    np.testing.assert_allclose(ds["peak_formation_error_after_fault_vs_healthy"].values[f], peak[f] - twin[f])
    end, end_twin = ds["terminal_sync_error"].values, ds["terminal_sync_error_healthy"].values
    assert np.all(end[f] > 1.03 * end_twin[f]), (end[f], end_twin[f])
    # a scenario without a fault is its own healthy twin: the whole-run metrics agree, the differences are 0
    np.testing.assert_allclose(ds["sync_energy_vs_healthy"].values[healthy], 0.0, atol=1e-9)
    np.testing.assert_allclose(ds["max_abs_sway_2_vs_healthy"].values[healthy], 0.0, atol=1e-9)
    # the per-design metrics have a twin, the fault-case metrics (a twin has no fault) do not
    assert "surge_final_1_healthy" in ds and "z_inf_max_after" in ds and "z_inf_max_after_healthy" not in ds
    assert np.isfinite(ds["z_inf_max_after"].values[f]).all() and np.isnan(ds["z_inf_max_after"].values[healthy]).all()
    for c in AFTER_FAULT + ("peak_formation_error_after_fault_healthy", "peak_formation_error_after_fault_vs_healthy"):
        assert np.isnan(ds[c].values[healthy]).all(), c
    # the report says what was studied
    rep = (out / "report.md").read_text()
    assert "## What was studied" in rep and "n = 6, seed 3" in rep and '"test study"' in rep
    assert '`faults[1]`: blackout, vessels = [1] (varied, below), start = 5 (varied, below)' in rep
    for it in cfg["montecarlo"]["vary"]:
        assert f"`{it['path']}`" in rep, it["path"]
    assert "uniform from 30 to 40" in rep and 'one of [1], [2], []' in rep
    assert "the closest approach of the whole run came before the fault" in rep
    assert "healthy twin" in rep


def test_report_names_ties_and_degenerate_columns():
    """No solve: the report's helpers on hand-made columns."""
    from formation_jax.experiments.study_report import column_state, tie_note

    assert column_state([np.nan, np.nan]) == ("empty", pytest.approx(np.nan, nan_ok=True))
    assert column_state([80.55, np.nan, 80.55]) == ("constant", 80.55)
    assert column_state([1.0, 2.0])[0] == "varies"
    # the study: min_distance 80.55 m in all 32 scenarios, the "3 worst" by index
    assert tie_note(np.full(32, 80.55), np.full(3, 80.55), "min_distance") == (
        "All 3 tie at `min_distance` = 80.55 (32 scenarios share that value): their order is by scenario index, "
        "not by severity.")
    assert tie_note([1.0, 2.0, 2.0, 3.0], [1.0, 2.0], "m").startswith("The last of them ties with 1 scenario(s) not listed")
    assert tie_note([1.0, 2.0, 3.0], [1.0, 2.0], "m") == ""


def test_feedback_phase_line_bars_and_quiet(capsys):
    """No solve: the compile phase line, then a bar that starts after the first block (its
    rate excludes the compilation), a writing bar; nothing when not on a terminal."""
    from formation_jax.feedback import Solving, Writing

    s = Solving("always", 32, 0, "montecarlo", "design2")
    err = capsys.readouterr().err
    assert err == "compiling the Design 2 solve (about 65 s the first time, less from the JAX cache) ...\n"
    s.update(16)
    assert s.bar is not None and s.bar.n == 16 and s.bar.initial == 16  # the first block is not in the rate
    s.update(16)
    s.close()
    err = capsys.readouterr().err
    assert "compiled and solved the first 16 scenarios in" in err and "32/32" in err
    w = Writing("always", 3)
    for what in ("scenarios.csv", "worst/01_scenario000004", "report.md"):
        w.step(what)
    w.close()
    assert "writing the outputs" in capsys.readouterr().err
    # --quiet, or stderr not a terminal (as under pytest): silent
    for progress in (False, True):
        s = Solving(progress, 32, 0, "montecarlo", "design1")
        s.update(16)
        s.close()
        w = Writing(progress, 2)
        w.step()
        w.close()
    assert capsys.readouterr().err == ""
