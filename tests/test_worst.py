"""The worst-case search (experiments/worst.py, `formation-jax worst`).

The search itself on synthetic metrics with a known worst point (no solve); a real
1-D space of blackout start times against a dense grid through the same engine; bad
input refused with one sentence before anything is solved or written."""

import copy
from pathlib import Path

import numpy as np
import pytest

from formation_jax.cli import main
from formation_jax.config import ConfigError, dump_toml, load_config
from formation_jax.experiments.space import Space
from formation_jax.experiments.study_spec import parse_study
from formation_jax.experiments.worst import CMAES, default_popsize, search, smooth_metric_for
from helpers import one_line_refusal

ROOT = Path(__file__).resolve().parent.parent
D1 = ROOT / "configs" / "design1_blackout.toml"


@pytest.fixture(scope="module")
def space():
    cfg, _ = load_config(D1)
    return Space.of(cfg, parse_study(cfg))  # 11 continuous coordinates, 4 choices of the failing vessel


X_STAR = np.random.default_rng(42).uniform(0.1, 0.9, 11)
OFFSET = {(0,): 0.5, (1,): 0.0, (2,): 0.3}  # the worst (smallest) value is in the second combination


def sphere(X, combos):
    """A synthetic metric: |x - x*|^2 + an offset per failing vessel; NaN without a fault
    (like an after-fault metric), so that combination has no value anywhere."""
    return np.array([np.nan if c == (3,) else np.sum((x - X_STAR) ** 2) + OFFSET[c] for x, c in zip(X, combos)])


class SphereGradient:
    def cost(self, x, combo):
        return 1 + len(x)

    def __call__(self, x, combo):
        return 2 * (x - X_STAR)


def test_finds_the_known_minimum_of_a_synthetic_metric(space):
    r = search(space, sphere, 1000, seed=1, popsize=16)
    assert r.combo == (1,)
    assert r.value < 2e-3 and np.max(np.abs(r.x - X_STAR)) < 0.05
    assert r.solves == 1000 and r.dropped == [(3,)]
    assert r.value == pytest.approx(sphere(r.x[None], [r.combo])[0])  # the value is the metric at the point
    # the best so far never gets worse, and the solves add up
    best = [h["best"] for h in r.history if np.isfinite(h["best"])]
    assert all(b2 <= b1 for b1, b2 in zip(best, best[1:]))
    assert sum(h["batch_size"] for h in r.history) == r.solves


def test_gradient_refinement_reaches_the_minimum_and_counts_its_solves(space):
    r = search(space, sphere, 1000, seed=1, popsize=16, gradient=SphereGradient())
    assert r.combo == (1,) and r.value < 1e-8
    ref = r.refinement
    assert ref["accepted"] >= 1 and ref["end"] < ref["start"]
    n_grad = sum(h["batch_size"] for h in r.history if h["phase"] == "gradient")
    assert n_grad == ref["gradient_solves"] == 12 * sum(1 for h in r.history if h["phase"] == "gradient")
    assert r.solves <= 1000


def test_maximize_and_a_minimum_in_a_corner(space):
    """The largest value of -|x - c|^2 with c outside the box: the worst point is the box's
    corner nearest to c (a worst case that presses against the declared ranges)."""
    c = np.where(np.arange(11) % 2 == 0, 1.3, -0.4)
    corner = np.clip(c, 0, 1)

    def f(X, combos):
        return -np.sum((X - c) ** 2, axis=1) - np.array([k[0] for k in combos], float)

    class Grad:
        def cost(self, x, combo):
            return 12

        def __call__(self, x, combo):
            return -2 * (x - c)

    r = search(space, f, 600, seed=3, maximize=True, popsize=16)
    assert r.maximize and r.combo == (0,)
    assert r.value >= f(corner[None], [(0,)])[0] - 0.15
    np.testing.assert_allclose(r.x, corner, atol=0.1)
    # the projected gradient steps reach the corner itself
    r = search(space, f, 600, seed=3, maximize=True, popsize=16, gradient=Grad())
    np.testing.assert_allclose(r.x, corner, atol=1e-6)
    assert r.value == pytest.approx(f(corner[None], [(0,)])[0], abs=1e-6)


@pytest.mark.parametrize("budget", [1, 7, 37, 250])
def test_never_more_solves_than_the_budget(space, budget):
    r = search(space, sphere, budget, seed=0, popsize=16, gradient=SphereGradient())
    assert r.solves <= budget and sum(h["batch_size"] for h in r.history) == r.solves


def test_deterministic_by_seed(space):
    a = search(space, sphere, 300, seed=5, popsize=16, gradient=SphereGradient())
    b = search(space, sphere, 300, seed=5, popsize=16, gradient=SphereGradient())
    c = search(space, sphere, 300, seed=6, popsize=16, gradient=SphereGradient())
    import json

    assert json.dumps(a.history) == json.dumps(b.history)  # (NaN batch bests compare equal as text)
    np.testing.assert_array_equal(a.x, b.x)
    for (_, _, Xa, _, _), (_, _, Xb, _, _) in zip(a.evaluations, b.evaluations):
        np.testing.assert_array_equal(Xa, Xb)
    assert not np.array_equal(a.evaluations[0][2], c.evaluations[0][2])


def test_cmaes_converges_on_a_rotated_ellipsoid():
    rng = np.random.default_rng(0)
    d = 6
    Q, _ = np.linalg.qr(rng.normal(size=(d, d)))
    H = Q @ np.diag(np.logspace(0, 3, d)) @ Q.T
    xs = np.full(d, 0.4)
    es = CMAES(d, 12, rng, np.full(d, 0.8))
    for _ in range(250):
        X = es.ask()
        es.tell(X, np.einsum("ni,ij,nj->n", X - xs, H, X - xs))
    np.testing.assert_allclose(es.m, xs, atol=1e-4)


def test_smooth_metric_and_popsize():
    assert smooth_metric_for("min_distance_after_fault") == "min_distance_after_fault_smooth"
    assert smooth_metric_for("min_distance_after_fault_time") == "min_distance_after_fault_smooth"
    assert smooth_metric_for("min_distance") == "min_distance_smooth"
    assert smooth_metric_for("peak_formation_error_after_fault") == "peak_formation_error_smooth"
    assert smooth_metric_for("min_distance_vs_healthy") is None and smooth_metric_for("control_energy") is None
    assert default_popsize(11) == 11 and default_popsize(11, 16) == 16 and default_popsize(40, 16) == 16


def test_nothing_continuous_is_refused(space):
    cfg = copy.deepcopy(space.cfg)
    cfg["montecarlo"]["vary"] = [cfg["montecarlo"]["vary"][0]]  # the choice alone
    sp = Space.of(cfg, parse_study(cfg))
    with pytest.raises(ConfigError, match="varies nothing continuous"):
        search(sp, sphere, 10)


# ------------------------------------------------------------------ bad input on the CLI
def _config_with_vary(tmp_path, vary):
    cfg, _ = load_config(D1)
    cfg["montecarlo"]["vary"] = vary
    if not vary:
        del cfg["montecarlo"]["vary"]
    p = tmp_path / "space.toml"
    p.write_text(dump_toml(cfg))
    return p


@pytest.mark.parametrize("case", ["metric", "budget0", "budget-", "choices-only", "nothing", "sigmas"])
def test_bad_input_one_sentence_exit_2_nothing_written(tmp_path, capsys, case):
    out = tmp_path / "out"
    config, metric, budget, extra = D1, "min_distance_after_fault", "10", []
    words = []
    if case == "metric":
        metric, words = "closest_approach", ["--metric 'closest_approach' is not a metric", "min_distance_after_fault"]
    elif case == "budget0":
        budget, words = "0", ["--budget 0 must be a positive whole number"]
    elif case == "budget-":
        budget, words = "-5", ["--budget -5 must be a positive whole number"]
    elif case == "choices-only":
        cfg, _ = load_config(D1)
        config = _config_with_vary(tmp_path, [cfg["montecarlo"]["vary"][0]])
        words = ["varies nothing continuous"]
    elif case == "nothing":
        config, words = _config_with_vary(tmp_path, []), ["montecarlo.vary is empty"]
    else:
        extra, words = ["--sigmas", "-1"], ["--sigmas -1.0 must be a positive number"]
    code = main(["worst", str(config), "--metric", metric, "--budget", budget, "--out", str(out), "--quiet", *extra])
    one_line_refusal(capsys, code, *words)
    assert not out.exists()


# ------------------------------------------------------------------ a real space against a dense grid
def blackout_start_config():
    """Design 1, vessel 1 blacks out at a time in [5, 45] s of a 60 s run: the one coordinate."""
    cfg, _ = load_config(D1)
    cfg["simulation"].update(t_final=60.0, dt_save=0.5, rtol=1e-6, atol=1e-6)
    cfg["montecarlo"] = {"seed": 3, "width": 8, "safety_distance": 20.0, "vary": [
        {"path": "faults[1].start", "dist": "uniform", "low": 5.0, "high": 45.0}]}
    return cfg


def test_finds_the_worst_blackout_time_of_a_dense_grid():
    from formation_jax.experiments.runner import check_study, engine_for
    from formation_jax.experiments.worst import EngineObjective

    cfg = blackout_start_config()
    study = parse_study(cfg)
    sp = Space.of(cfg, study)
    assert sp.d == 1 and sp.combos() == [()]
    base = check_study(cfg, study)
    engine = engine_for(base, study.width, study.safety_distance)
    obj = EngineObjective(sp, base, engine, "min_distance_after_fault")
    grid = np.linspace(0, 1, 200)[:, None]
    obj(grid, [()] * 200)
    table = obj.tables[0]
    times = 5.0 + 40.0 * grid[:, 0]
    # the closest approach after the fault (smallest is worst: the earliest blackout, at the bound)
    # and the terminal formation error (largest is worst: a blackout at about 12 s, inside the range)
    for metric, maximize in (("min_distance_after_fault", False), ("terminal_sync_error", True)):
        g = np.asarray(table[metric], float)
        assert np.all(np.isfinite(g))
        k = int(np.argmax(g) if maximize else np.argmin(g))
        obj.metric = metric
        r = search(sp, obj, 48, seed=0, popsize=8, maximize=maximize)
        s = -1.0 if maximize else 1.0
        # at least as bad as the grid's worst (to 1e-3 of it: what the spacing of 0.2 s can hide)
        assert s * r.value <= s * g[k] + 1e-3 * abs(g[k]), (metric, r.value, g[k])
        t_found = 5.0 + 40.0 * r.x[0]
        assert abs(t_found - times[k]) <= 3 * 40.0 / 199, (metric, t_found, times[k])
        assert obj(r.x[None], [()])[0] == pytest.approx(r.value, rel=1e-12)  # the engine's hard metric there
    assert 0 < int(np.argmax(table["terminal_sync_error"])) < 199  # an interior worst case


@pytest.mark.slow
def test_worst_command_writes_a_runnable_worst_case(tmp_path):
    """The command end to end on the 1-D space: worst.toml runs to the same metric."""
    import json

    cfg = blackout_start_config()
    p = tmp_path / "space.toml"
    p.write_text(dump_toml(cfg))
    out = tmp_path / "w"
    assert main(["worst", str(p), "--metric", "min_distance_after_fault", "--budget", "24", "--out", str(out),
                 "--quiet"]) == 0
    for f in ("worst.toml", "run/metrics.json", "run/north_east.png", "run/animation.gif", "search.csv", "points.csv",
              "montecarlo.csv", "convergence.png", "report.md", "search.json"):
        assert (out / f).is_file(), f
    s = json.loads((out / "search.json").read_text())
    assert s["solves"] <= 24 and s["plain"]["n"] == 24
    rep = (out / "report.md").read_text()
    assert "## What was searched" in rep and "- metric: `min_distance_after_fault`, its smallest value" in rep
    assert "- output times: " in rep and "; safety distance " in rep and "- faults of the base config:" in rep
    m = json.loads((out / "run" / "metrics.json").read_text())
    assert m["min_distance_after_fault"] == pytest.approx(s["value"], rel=1e-6)
    assert main(["run", str(out / "worst.toml"), "--out", str(tmp_path / "again"), "--no-plots"]) == 0
    m2 = json.loads((tmp_path / "again" / "metrics.json").read_text())
    assert m2["min_distance_after_fault"] == pytest.approx(s["value"], rel=1e-6)


def test_a_failing_gradient_leaves_the_search_standing(space):
    class Broken:
        def cost(self, x, combo):
            return 12

        def __call__(self, x, combo):
            raise RuntimeError("no tangent today")

    r = search(space, sphere, 300, seed=1, popsize=16, gradient=Broken())
    assert r.refinement["error"] == "RuntimeError: no tangent today"
    assert r.solves == 300 and r.combo == (1,)
