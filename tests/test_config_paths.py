"""One config-path grammar, 1-based, for --set, --grid, --wrt and [montecarlo] vary (no solves)."""

import copy
from pathlib import Path

import numpy as np
import pytest

from formation_jax.cases import build_scenario, load_scenario
from formation_jax.config import ConfigError, load_config
from formation_jax.config.paths import element_path, format_path, get_path, parse_path, set_path
from formation_jax.experiments.study_spec import apply as apply_draws
from formation_jax.experiments.study_spec import draw, parse_study
from formation_jax.experiments.runner import GridSource
from formation_jax.experiments.sweep import parse_axis, sweep
from formation_jax.parameters import resolve

pytestmark = pytest.mark.unit  # no solve (tests/conftest.py)

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
BLACKOUT = CONFIGS / "design1_blackout.toml"  # faults and a [montecarlo] section
CASE1 = CONFIGS / "design1_case1.toml"  # [[formation.steps]]

# (config, path, new value, the number in the built scenario, its value in the file)
ELEMENTS = [
    (BLACKOUT, "gains.K_d[1,1]", 2.0e4, lambda d, y: d.K_d[:, 0, 0], 6.5e4),  # first diagonal entry of a diagonal
    (BLACKOUT, "gains.K_d[3][3]", 2.0e7, lambda d, y: d.K_d[:, 2, 2], 1.3e7),  # the same grammar as [3,3]
    (BLACKOUT, "gains.K_d[2]", 3.0e4, lambda d, y: d.K_d[:, 1, 1], 6.5e4),  # second entry of the list in the file
    (BLACKOUT, "gains.A[2]", -0.05, lambda d, y: d.A[1, 1], -0.02),
    (BLACKOUT, "initial.eta[2,1]", 40.0, lambda d, y: y["eta"][1, 0], -50.0),  # vessel 2's north position
    (BLACKOUT, "faults[1].start", 300.0, lambda d, y: d.faults.items[0].start, 550.0),
    (BLACKOUT, "gains.potential.a", 4000.0, lambda d, y: d.potential.a, 3000.0),
    (CASE1, "formation.steps[1].time", 650.0, lambda d, y: d.formation.times[0], 600.0),
]
NOT_DIFFERENTIABLE = {"formation.steps[1].time"}


def _number(x):
    return np.unique(np.asarray(x, float))


def _by_set(config, path, value):
    sc = load_scenario(config, [f"{path}={value!r}"])
    return sc.design, sc.y0


def _by_grid(config, path, value):
    cfg, _ = load_config(config)
    axis = parse_axis(f"{path}={value!r},{value!r}")
    assert axis[0] == format_path(parse_path(path))
    conf, row = GridSource(cfg, [axis]).config_for(1)
    assert row == {axis[0]: value}
    sc = build_scenario(conf)
    return sc.design, sc.y0


def _vary(cfg, path, **dist):
    out = copy.deepcopy(cfg)
    out["montecarlo"] = {"n": 2, "vary": [{"path": path, **dist}]}
    return out


def _by_vary(config, path, value):
    cfg, _ = load_config(config)
    study = parse_study(_vary(cfg, path, dist="uniform", low=value, high=value))
    conf, applied = apply_draws(study, cfg, draw(study, 0))
    assert study.columns == [format_path(parse_path(path))] and applied[study.items[0].path] == value
    sc = build_scenario(conf)
    return sc.design, sc.y0


def _by_wrt(config, path, value):
    sc = load_scenario(config)
    p = resolve(sc, path)
    return p.write(sc.design, sc.y0, np.asarray(value))


@pytest.mark.parametrize("config,path,value,where,in_file", ELEMENTS, ids=[e[1] for e in ELEMENTS])
def test_one_spelling_addresses_one_number_in_every_command(config, path, value, where, in_file):
    cfg, _ = load_config(config)
    assert float(get_path(cfg, path)) == in_file
    base = load_scenario(config)
    np.testing.assert_allclose(_number(where(base.design, base.y0)), [in_file])
    ways = [_by_set, _by_grid, _by_vary] + ([] if path in NOT_DIFFERENTIABLE else [_by_wrt])
    for way in ways:
        d, y = way(config, path, value)
        np.testing.assert_allclose(_number(where(d, y)), [value], rtol=1e-12, err_msg=way.__name__)
    if path not in NOT_DIFFERENTIABLE:
        p = resolve(base, path)
        assert p.path == format_path(parse_path(path)) and float(p.value) == in_file


UNKNOWN = [
    ("gains.Kd", "gains.Kd is not a known key; valid keys here are: A, K_d, L1, L2, P, beta"),
    ("initial.eta[4,1]", "initial.eta[4] does not exist; initial.eta has 3 entries (indices 1 to 3)"),
    ("faults[2].start", "faults[2] does not exist; faults has 1 entries (indices 1 to 1)"),
    ("gains.K_d[0]", "gains.K_d[0]: indices are 1-based, so [0] does not exist; write [1] for the first entry"),
    ("initial.eta[0,1]", "initial.eta[0,1]: indices are 1-based, so [0] does not exist; write [1] for the first entry"),
]


def _message(fn):
    with pytest.raises(ConfigError) as e:
        fn()
    return str(e.value)


@pytest.mark.parametrize("path,sentence", UNKNOWN, ids=[u[0] for u in UNKNOWN])
def test_an_unknown_path_gets_the_same_sentence_from_every_command(path, sentence):
    cfg, _ = load_config(BLACKOUT)
    sc = load_scenario(BLACKOUT)
    messages = {
        "--set": _message(lambda: load_scenario(BLACKOUT, [f"{path}=1.0"])),
        "--grid": _message(lambda: sweep(BLACKOUT, [f"{path}=1:2:2"], out=None)),
        "--wrt": _message(lambda: resolve(sc, path)),
        "vary": _message(lambda: parse_study(_vary(cfg, path, dist="uniform", low=1.0, high=2.0))),
    }
    assert set(messages.values()) == {messages["--set"]}, messages
    assert messages["--set"].startswith(sentence)


def test_a_dash_range_in_grid_is_one_sentence_not_a_negative_number():
    with pytest.raises(ConfigError) as e:
        parse_axis("gains.potential.a=1000-6000")
    assert str(e.value) == ("--grid 'gains.potential.a=1000-6000': '1000-6000' is a difference of two numbers, "
                            "not a range; write low:high:count, e.g. gains.potential.a=1000:6000:6")
    assert parse_axis("gains.potential.a=-1000,2e3")[1].tolist() == [-1000.0, 2000.0]  # a negative value is fine


def test_paths_round_trip_and_columns_are_1_based():
    assert parse_path("initial.eta[2,1]") == ("initial", "eta", 1, 0) == parse_path("initial.eta[2][1]")
    assert format_path(("faults", 0, "start")) == "faults[1].start"
    assert element_path("initial.eta", (1, 0)) == "initial.eta[2,1]"
    # [i, j] on a diagonal reads and writes the matrix element; the list becomes the full matrix
    cfg = {"gains": {"K_d": [1.0, 2.0, 3.0]}}
    assert get_path(cfg, "gains.K_d[2,2]") == 2.0 and get_path(cfg, "gains.K_d[1,2]") == 0.0
    assert set_path(cfg, "gains.K_d[1,2]", 5.0)["gains"]["K_d"] == [[1.0, 5.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]]
    assert cfg == {"gains": {"K_d": [1.0, 2.0, 3.0]}}


def test_compare_names_differences_in_arrays_of_tables_1_based():
    from formation_jax.cases import resolved_config
    from formation_jax.compare import config_differences

    def cfg(*sets):
        return resolved_config(load_config(CASE1, sets)[0])

    diff = config_differences([cfg(), cfg("formation.steps[1].time=700")])
    assert diff == [["formation.steps[1].time", "600.0", "700"]]
