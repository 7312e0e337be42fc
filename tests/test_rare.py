"""Rare-event probabilities by subset simulation (experiments.rare, experiments.rare_study,
`formation-jax montecarlo --rare`).

The algorithm is checked on synthetic responses with known probabilities (a linear limit
state in standard-normal space: P = Phi(-beta)); the study on a short Design 1 case
against a plain Monte Carlo large enough to see the event >= 50 times (slow)."""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm

from formation_jax.cli import main
from formation_jax.config import ConfigError, load_config
from formation_jax.config import dump_toml as dumps
from formation_jax.experiments.rare import RareError, gamma_factor, subset_simulation
from formation_jax.experiments.statistics import Z95
from formation_jax.experiments.study_spec import parse_rare
from formation_jax.metrics import table as metric_table

ROOT = Path(__file__).resolve().parent.parent
BETA, DIM = 3.7, 10


def linear(beta=BETA, dim=DIM):
    """Y = beta - a.z, |a| = 1: P(Y < 0) = Phi(-beta) exactly."""
    a = np.linspace(1.0, 2.0, dim)
    a /= np.linalg.norm(a)
    return lambda name, z: beta - z @ a


def test_linear_limit_state_within_interval_and_cov_as_observed():
    """P = Phi(-3.7) = 1.08e-4: one run's interval holds it; over 40 seeds the intervals
    hold it in >= 80 % of the runs over 100 seeds, the mean is unbiased within 3 standard
    errors, and the reported coefficient of variation (Au & Beck's, levels taken as
    uncorrelated: a lower bound) is within [0.6, 1.1] of the observed spread (measured: 0.85),
    the fully-correlated bound above it."""
    p_true = norm.cdf(-BETA)
    f = linear()
    runs = [subset_simulation(f, DIM, 1000, s, 0.0) for s in range(100)]
    est = runs[0]
    assert est.lo <= p_true <= est.hi
    assert len(est.levels) == 4 and est.reached  # 1.08e-4 = p0^3 * 0.108: three intermediate levels
    assert est.solves == 1000 + 3 * 900
    p = np.array([r.p for r in runs])
    cov = np.array([r.cov for r in runs])
    observed = p.std(ddof=1) / p_true
    assert abs(p.mean() - p_true) < 3 * p.std(ddof=1) / math.sqrt(len(p))
    assert np.mean([r.lo <= p_true <= r.hi for r in runs]) >= 0.8
    assert 0.6 * observed <= cov.mean() <= 1.1 * observed
    assert np.mean([r.cov_upper for r in runs]) >= observed
    # the chains are correlated (gamma > 0) and the adaptive scale keeps acceptance near 0.44
    lv = est.levels[1]
    assert lv.gamma > 0.5 and 0.25 < lv.acceptance < 0.65


def test_nonlinear_distance_limit_state_noncentral_chi2():
    """The collision geometry of the Design 1 blackout space at t = 0: two vessels 49.2 m apart,
    each position offset by N(0, 5^2 I), 8 more coordinates that do not matter. P(distance <
    20 m) = P(chi'^2_2(lambda = 49.2^2 / 50) < 400 / 50) = 1.09e-5: the mean of 30 runs is
    within 3 standard errors, and the intervals hold it in >= 75 % of them."""
    from scipy.stats import ncx2

    d = np.array([20.0, 45.0])
    p_true = ncx2.cdf(400 / 50, 2, d @ d / 50)

    def f(name, z):
        return np.hypot(*(d[:, None] + 5.0 * (z[:, 0:2] - z[:, 2:4]).T))

    runs = [subset_simulation(f, 12, 1000, s, 20.0) for s in range(30)]
    p = np.array([r.p for r in runs])
    assert abs(p.mean() - p_true) < 3 * p.std(ddof=1) / math.sqrt(len(p))
    assert np.mean([r.lo <= p_true <= r.hi for r in runs]) >= 0.75


def test_level_one_alone_is_plain_monte_carlo():
    """P >= p0: level 1 only, P = k/n, CoV sqrt((1-p)/(n p)) (no chains)."""
    f = linear(beta=1.0, dim=3)
    est = subset_simulation(f, 3, 500, 3, 0.0)
    assert len(est.levels) == 1
    z = np.random.default_rng(np.random.SeedSequence(3, spawn_key=(0x5355, 1, 0))).standard_normal((500, 3))
    k = int(np.sum(f("", z) < 0))
    assert est.p == k / 500
    assert est.cov == pytest.approx(math.sqrt((1 - k / 500) / k))
    assert est.hi - est.p == pytest.approx(Z95 * est.cov * est.p)


def test_greater_than_event_and_nan_counts_as_no_event():
    """P(X > 3), X = z.a, as P(-X < -3) (the response rare_study builds for '>'); NaN
    responses (no value) are never events: a NaN region away from the event leaves P."""
    a = np.ones(4) / 2.0

    def f(name, z):
        y = -(z @ a)
        y[z @ a < -1.0] = np.nan  # 16 % of the space without a value
        return y

    runs = [subset_simulation(f, 4, 1000, s, -3.0) for s in range(10)]
    assert all(len(r.levels) == 3 for r in runs)
    p = np.mean([r.p for r in runs])
    assert abs(p - norm.cdf(-3.0)) < 3 * np.std([r.p for r in runs], ddof=1) / math.sqrt(10)


def test_gamma_oracles():
    """gamma = 0 for independent indicators in expectation; = Ns - 1 for chains that never move."""
    ns, nc = 10, 200
    frozen = np.repeat((np.arange(nc) % 10 == 0)[None, :], ns, axis=0)
    assert gamma_factor(frozen) == pytest.approx(ns - 1)
    rng = np.random.default_rng(0)
    indep = rng.uniform(size=(ns, 5000)) < 0.1
    assert abs(gamma_factor(indep)) < 0.1


def test_deterministic_by_seed_and_resumable_by_batch_name():
    """The same seed gives the same estimate bit for bit; an evaluation interrupted after
    some batches and resumed from the batches stored under their names gives the same
    estimate and evaluates only the missing batches."""
    f = linear()
    a = subset_simulation(f, DIM, 500, 11, 0.0)
    b = subset_simulation(f, DIM, 500, 11, 0.0)
    same = lambda x, y: json.dumps(x.to_dict()) == json.dumps(y.to_dict())  # noqa: E731 (NaN == NaN in JSON text)
    assert same(a, b)
    assert subset_simulation(f, DIM, 500, 12, 0.0).p != a.p
    stored, calls = {}, []

    class Interrupted(Exception):
        pass

    def storing(limit):
        def ev(name, z):
            if name in stored:
                np.testing.assert_array_equal(stored[name][0], z)  # the same draws on the rerun
                return stored[name][1]
            if len(stored) >= limit:
                raise Interrupted
            calls.append(name)
            stored[name] = (z.copy(), f(name, z))
            return stored[name][1]
        return ev

    with pytest.raises(Interrupted):
        subset_simulation(storing(14), DIM, 500, 11, 0.0)
    first = list(calls)
    c = subset_simulation(storing(10 ** 6), DIM, 500, 11, 0.0)
    assert same(c, a)
    assert set(calls[len(first):]).isdisjoint(first) and len(calls) == 1 + 9 * (len(a.levels) - 1)


def test_bad_sizes_and_stalled_levels():
    with pytest.raises(RareError, match="n = 55 samples per level"):
        subset_simulation(linear(), DIM, 55, 0, 0.0)
    with pytest.raises(RareError, match="no value of the metric"):
        subset_simulation(lambda name, z: np.full(len(z), np.nan), 2, 100, 0, 0.0)
    with pytest.raises(RareError, match="does not decrease further"):
        subset_simulation(lambda name, z: np.maximum(z[:, 0], 1.0), 2, 100, 0, 0.0)


@pytest.mark.parametrize("text, message", [
    ("min_distance<<10", "cannot be read; expected METRIC < NUMBER or METRIC > NUMBER"),
    ("min_distance <= 10", "cannot be read"),
    ("min_distanc < 10", "'min_distanc' is not a metric; expected one of min_distance"),
    ("min_distance < ten", "the threshold 'ten' is not a finite number"),
    ("min_distance < inf", "is not a finite number"),
])
def test_parse_rare_errors(text, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("<", "<")):
        parse_rare(text, "--rare", metric_table.columns())


def test_parse_rare():
    r = parse_rare(" min_distance_after_fault>12.5 ", "--rare", metric_table.columns())
    assert (r.metric, r.op, r.threshold, r.sign, r.text) == ("min_distance_after_fault", ">", 12.5, -1.0,
                                                             "min_distance_after_fault > 12.5")


# ------------------------------------------------------------------ the command
def small_config(seed=7):
    cfg, _ = load_config(ROOT / "configs" / "design1_case1.toml")
    cfg["title"] = "rare-event test"
    cfg["simulation"].update(t_final=20.0, dt_save=2.0, rtol=1e-6, atol=1e-6, max_steps=3000)
    cfg["formation"].pop("steps")
    cfg["speed"].pop("steps")
    cfg["faults"] = [{"kind": "blackout", "vessels": [1], "start": 5.0}]
    cfg["montecarlo"] = {
        "seed": seed, "width": 10, "chunk": 50, "safety_distance": 20.0, "worst": 0,
        "vary": [
            {"path": "initial.eta", "dist": "normal", "std": [5.0, 5.0, 0.1], "add": True},
            {"path": "faults[1].vessels", "dist": "choice", "values": [[1], [2], [3], []]},
            {"path": "faults[1].start", "dist": "uniform", "low": 2.0, "high": 15.0},
        ],
    }
    return cfg


@pytest.mark.parametrize("args, message", [
    (["--rare", "min_distance<<10"], "--rare = 'min_distance<<10' cannot be read"),
    (["--rare", "closest < 10"], "'closest' is not a metric"),
    (["--rare", "min_distance < 10", "--rare-n", "25"], "--rare-n = 25 samples per subset level must be a whole multiple of 10"),
    (["--rare", "min_distance < 10", "--rare-n", "200"], "--rare-n 200 is more than the study's n = 100"),
    (["--rare-n", "100"], "--rare-n = 100 is given without a rare event"),
])
def test_bad_rare_input_one_sentence_exit_2_nothing_written(tmp_path, capsys, args, message):
    path = tmp_path / "study.toml"
    path.write_text(dumps(small_config()))
    out = tmp_path / "out"
    assert main(["montecarlo", str(path), "--n", "100", "--out", str(out), "--quiet", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_bad_rare_entry_in_the_file(tmp_path, capsys):
    cfg = small_config()
    cfg["montecarlo"]["rare"] = "min_distance ~ 10"
    path = tmp_path / "study.toml"
    path.write_text(dumps(cfg))
    assert main(["montecarlo", str(path), "--n", "100", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "montecarlo.rare = 'min_distance ~ 10' cannot be read" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


THRESHOLD = 60.5  # m: P(min_distance < 60.5) about 5 % in this space (plain sampling: >= 50 of 1200)
N_PLAIN, N_LEVEL = 1200, 200


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    from formation_jax.experiments.study_command import montecarlo

    tmp = tmp_path_factory.mktemp("rare")
    plain = montecarlo(small_config(seed=8), N_PLAIN)  # another seed: independent of the subset run
    out = tmp / "sus"
    ds = montecarlo(small_config(), N_LEVEL, out, rare=f"min_distance < {THRESHOLD}")
    return plain, ds, out


@pytest.mark.slow
def test_subset_agrees_with_a_large_plain_study(real):
    plain, ds, out = real
    k = int(np.sum(plain["min_distance"].values < THRESHOLD))
    assert k >= 50
    r = json.loads(ds.attrs["rare"])
    assert len(r["levels"]) >= 2  # at least one level of chains
    assert r["lo"] <= k / N_PLAIN <= r["hi"]
    assert r["solves"] == N_LEVEL + (len(r["levels"]) - 1) * (N_LEVEL - N_LEVEL // 10)
    assert r["plain"]["n"] == N_LEVEL  # the study's own plain count, beside the estimate
    doc = json.loads((out / "rare.json").read_text())
    assert doc["p"] == r["p"] and doc["event"] == f"min_distance < {THRESHOLD:g}"
    report = (out / "report.md").read_text()
    assert f"## Rare event: P(`min_distance < {THRESHOLD:g}`)" in report and "| subset simulation |" in report
    assert json.loads((out / "run.json").read_text())["rare"]["solves"] == r["solves"]


@pytest.mark.slow
def test_rare_study_is_deterministic_and_resumes(real):
    """A rerun into the same folder computes nothing and gives the same estimate; after
    chunks of later levels are deleted (an interruption), the rerun computes them again
    and the estimate, rare.json and report.md are the same bit for bit."""
    from formation_jax.experiments.study_command import montecarlo

    _, ds, out = real
    report = (out / "report.md").read_text()
    rare_json = (out / "rare.json").read_text()
    batches = sorted((out / "rare").glob("*/level-*"))
    assert batches[0].name.startswith("level-02-step-01-") and len(batches) == 9 * (len(json.loads(rare_json)["levels"]) - 1)
    for b in batches[4:]:
        shutil.rmtree(b)
    ds2 = montecarlo(small_config(), N_LEVEL, out, rare=f"min_distance < {THRESHOLD}")
    assert ds2.attrs["rare"] == ds.attrs["rare"]
    assert (out / "rare.json").read_text() == rare_json and (out / "report.md").read_text() == report
    assert len(sorted((out / "rare").glob("*/level-*"))) == len(batches)
    other = montecarlo(small_config(seed=9), N_LEVEL, rare=f"min_distance < {THRESHOLD}")
    assert other.attrs["rare"] != ds.attrs["rare"]


@pytest.mark.slow
def test_kill9_during_the_levels_then_rerun_equals_uninterrupted(real, tmp_path):
    """The CLI killed (kill -9) after the plain study's 4 chunks and 5 subset batches; the same
    command again finishes it, and rare.json equals the uninterrupted run's."""
    import os
    import subprocess
    import sys

    _, _, ref = real
    path = tmp_path / "study.toml"
    path.write_text(dumps(small_config()))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "formation_jax.cli.main", "montecarlo", str(path), "--n", str(N_LEVEL), "--out", str(out),
           "--quiet", "--rare", f"min_distance < {THRESHOLD}"]
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", FORMATION_JAX_KILL_AFTER_CHUNKS="9")
    killed = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert killed.returncode == -9
    assert len(list((out / "rare").glob("*/level-*/chunk-*.npz"))) == 5 and not (out / "rare.json").exists()
    env.pop("FORMATION_JAX_KILL_AFTER_CHUNKS")
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert f"P(min_distance < {THRESHOLD:g}) = " in done.stdout
    assert (out / "rare.json").read_text() == (ref / "rare.json").read_text()


def _study_space(seed=2011, n=1000):
    from formation_jax.experiments.runner import MonteCarloSource
    from formation_jax.experiments.space import Space
    from formation_jax.experiments.study_command import load
    from formation_jax.experiments.study_spec import parse_study

    cfg, _ = load(ROOT / "configs" / "studies" / "design1_blackout.toml")
    study = parse_study(cfg, n=n, seed=seed)
    return Space.of(cfg, study), MonteCarloSource(cfg, study)


def _d12(rows):
    """The distance of vessels 1 and 2 at t = 0 from a scenario's initial positions."""
    return np.array([np.hypot(r["initial.eta[1,1]"] - r["initial.eta[2,1]"], r["initial.eta[1,2]"] - r["initial.eta[2,2]"])
                     for r in rows])


def test_level_one_points_are_the_study_scenarios():
    """The plain scenarios as points z of the space (the choice's z within its value's
    interval) map back to the same scenarios: every sampled value, the failing vessel."""
    from formation_jax.experiments.rare_study import dimension, normal_of_scenarios, points

    space, source = _study_space()
    z = normal_of_scenarios(space, 40, 2011)
    assert z.shape == (40, dimension(space)) == (40, 12)
    u, combos = points(space, z)
    for i in range(40):
        _, row = space.config_for(u[i], combos[i])
        ref = source.config_for(i)[1]
        assert set(row) == set(ref)
        for k, v in row.items():
            assert v == ref[k] if isinstance(v, str) else v == pytest.approx(ref[k], rel=1e-12, abs=1e-9), (i, k)


@pytest.mark.slow
def test_subset_through_the_space_with_an_analytic_metric():
    """The whole wiring (level 1 = the study's scenarios, the chains' points through
    space.config_for) with the distance of vessels 1 and 2 at t = 0 as the metric instead of a
    solve: P(d12(0) < 20 m) is the noncentral chi-square value 1.09e-5 (within 3 delta)."""
    from scipy.stats import ncx2

    from formation_jax.experiments.rare_study import dimension, normal_of_scenarios, points

    p_true = ncx2.cdf(400 / 50, 2, (20 ** 2 + 45 ** 2) / 50)
    space, source = _study_space(seed=100)
    rows = [source.config_for(i)[1] for i in range(1000)]

    def ev(name, z):
        u, combos = points(space, z)
        return _d12([space.config_for(u[i], combos[i])[1] for i in range(len(z))])

    est = subset_simulation(ev, dimension(space), 1000, 100, 20.0, first=(normal_of_scenarios(space, 1000, 100), _d12(rows)))
    assert abs(est.p - p_true) < 3 * est.cov * p_true
