"""The scenario space of a [montecarlo] section as coordinates (experiments/space.py): no solve."""

import copy
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from formation_jax.config import ConfigError, load_config
from formation_jax.experiments.runner import MonteCarloSource
from formation_jax.experiments.space import Space
from formation_jax.experiments.study_spec import draw, parse_study

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def d1():
    cfg, _ = load_config(ROOT / "configs" / "design1_blackout.toml")
    study = parse_study(cfg)
    return cfg, study, Space.of(cfg, study)


def test_coordinates_of_the_design1_blackout_space(d1):
    cfg, study, sp = d1
    # faults[1].start, the 3 x 3 offsets of initial.eta, gains.potential.a; one choice of 4
    assert sp.d == 11
    assert sp.columns[0] == "faults[1].start"
    assert sp.columns[1:10] == [f"initial.eta[{i},{j}]" for i in (1, 2, 3) for j in (1, 2, 3)]
    assert sp.columns[10] == "gains.potential.a"
    assert [c.dist for c in sp.coords] == ["uniform"] + ["normal"] * 9 + ["loguniform"]
    assert len(sp.categories) == 1 and sp.categories[0].values == ([1], [2], [3], [])
    assert sp.combos() == [(0,), (1,), (2,), (3,)]


def test_round_trips(d1):
    _, _, sp = d1
    rng = np.random.default_rng(0)
    u = rng.uniform(0.001, 0.999, (50, sp.d))
    np.testing.assert_allclose(sp.unit(sp.values(u)), u, rtol=1e-10, atol=1e-12)
    x = rng.uniform(0, 1, (50, sp.d))
    np.testing.assert_allclose(sp.box_from_unit(sp.unit_from_box(x)), x, atol=1e-9)
    # (|z| <= 5: beyond, Phi(z) of a bounded coordinate rounds to 0 or 1 and z is lost; its draw is at the bound)
    z = np.clip(rng.normal(size=(50, sp.d)) * 2, -5, 5)
    np.testing.assert_allclose(sp.normal(sp.values_from_normal(z)), z, rtol=1e-6, atol=1e-6)
    # z and u give the same draws where both are exact
    np.testing.assert_allclose(sp.values_from_normal(z[:, :]), sp.values(sp.unit_from_normal(z)), rtol=1e-9)
    # a normal coordinate far in the tail: exact through z, not through Phi
    z8 = np.zeros((1, sp.d))
    z8[0, 1] = 9.0
    assert sp.values_from_normal(z8)[0, 1] == pytest.approx(9.0 * 5.0)


def test_bounds_of_the_search_box(d1):
    _, study, sp = d1
    for K in (1.0, 3.0):
        s = Space.of(sp.cfg, study, sigmas=K)
        lo, hi = s.values(s.unit_from_box(np.zeros((1, s.d))))[0], s.values(s.unit_from_box(np.ones((1, s.d))))[0]
        assert lo[0] == pytest.approx(100.0) and hi[0] == pytest.approx(900.0)  # faults[1].start uniform
        assert lo[10] == pytest.approx(1500.0) and hi[10] == pytest.approx(6000.0)  # loguniform
        std = np.array([5.0, 5.0, 0.05] * 3)
        np.testing.assert_allclose(lo[1:10], -K * std, rtol=1e-9)
        np.testing.assert_allclose(hi[1:10], K * std, rtol=1e-9)
        x = np.random.default_rng(1).uniform(-0.5, 1.5, (200, s.d))  # outside the box: clipped
        v = s.values(s.unit_from_box(x))
        assert np.all(v >= lo - 1e-9) and np.all(v <= hi + 1e-9)
    # the middle of the box is the mean of a normal, the log midpoint of a loguniform
    mid = sp.values(sp.unit_from_box(np.full((1, sp.d), 0.5)))[0]
    assert mid[0] == pytest.approx(500.0) and mid[10] == pytest.approx(3000.0)
    np.testing.assert_allclose(mid[1:10], 0.0, atol=1e-12)


def test_quantiles_of_the_study_draws_are_uniform_and_map_back(d1):
    """u = the draws' quantiles: uniform on (0, 1) in every coordinate (so that u uniform
    reproduces study_spec's distributions), and the space maps them back to the same draws."""
    _, study, sp = d1
    n = 2000
    us, combos = [], []
    for i in range(n):
        d = draw(study, i)
        u, combo = sp.point_of_draws(d)
        back = sp.draws(u, combo)
        for path, v in d.items():
            if isinstance(v, list):
                assert back[path] == v
            else:
                np.testing.assert_allclose(back[path], v, rtol=1e-9, atol=1e-12)
        us.append(u)
        combos.append(combo[0])
    us = np.array(us)
    for k in range(sp.d):
        assert stats.kstest(us[:, k], "uniform").pvalue > 1e-3, sp.columns[k]
    # and the other way: u uniform -> the study's distributions
    u = np.random.default_rng(3).uniform(size=(n, sp.d))
    v = sp.values(u)
    ref = np.array([[np.asarray(draw(study, i)[sp.study.items[c.item].path], float)[c.index] for c in sp.coords]
                    for i in range(n)])
    for k in range(sp.d):
        assert stats.ks_2samp(v[:, k], ref[:, k]).pvalue > 1e-3, sp.columns[k]
    counts = np.bincount(combos, minlength=4) / n
    np.testing.assert_allclose(counts, 0.25, atol=0.04)


def test_a_point_is_the_montecarlo_scenario(d1):
    """The point of Monte Carlo scenario i gives scenario i's config and table row (the same
    apply of the draws as `montecarlo`)."""
    cfg, study, sp = d1
    mc = MonteCarloSource(cfg, study)
    for i in (0, 5, 17):
        u, combo = sp.point_of_scenario(i)
        conf, row = sp.source(u[None], [combo]).config_for(0)
        conf_mc, row_mc = mc.config_for(i)
        assert row.keys() == row_mc.keys()
        for k, v in row_mc.items():
            assert row[k] == (v if isinstance(v, str) else pytest.approx(v, rel=1e-9, abs=1e-12)), k
        assert conf["faults"][0]["vessels"] == conf_mc["faults"][0]["vessels"]
        np.testing.assert_allclose(conf["initial"]["eta"], conf_mc["initial"]["eta"], rtol=1e-9, atol=1e-12)
        assert "montecarlo" not in conf


def test_categories_from_quantiles_follow_the_weights(d1):
    cfg, _, _ = d1
    cfg = copy.deepcopy(cfg)
    cfg["montecarlo"]["vary"][0]["weights"] = [1, 0, 3, 4]
    study = parse_study(cfg)
    sp = Space.of(cfg, study)
    assert sp.combos() == [(0,), (2,), (3,)]  # the zero-weight choice is not searched
    u = np.random.default_rng(5).uniform(size=(8000, 1))
    k = sp.categories_from_unit(u)[:, 0]
    np.testing.assert_allclose(np.bincount(k, minlength=4) / len(k), [0.125, 0, 0.375, 0.5], atol=0.02)
    assert sp.categories_from_unit([[0.0], [0.9999999]]).ravel().tolist() == [0, 3]


def test_elements_that_cannot_vary_are_held(d1):
    cfg, _, _ = d1
    cfg = copy.deepcopy(cfg)
    cfg["montecarlo"]["vary"][2]["std"] = [5.0, 0.0, 0.05]  # the east offsets do not vary
    study = parse_study(cfg)
    sp = Space.of(cfg, study)
    assert sp.d == 1 + 6 + 1
    assert "initial.eta[1,2]" not in sp.columns
    d = sp.draws(np.full(sp.d, 0.9), (0,))
    eta = np.asarray(d["initial.eta"])
    np.testing.assert_allclose(eta[:, 1], 0.0)
    assert eta[0, 0] == pytest.approx(5.0 * stats.norm.ppf(0.9))


def test_bad_sigmas(d1):
    cfg, study, _ = d1
    for bad in (0, -1.0, float("nan")):
        with pytest.raises(ConfigError, match="--sigmas"):
            Space.of(cfg, study, sigmas=bad)
