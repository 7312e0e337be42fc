"""Config composition (`extends`), `--set` overrides, the TOML writer and `formation-jax show`."""

import tomllib
from pathlib import Path

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_jax.cases import build_scenario, load_scenario, resolved_config
from formation_jax.cli import main
from formation_jax.config import ConfigError, dump_toml, load_config
from formation_jax.config.paths import apply_overrides, format_path, parse_override, parse_path

pytestmark = pytest.mark.unit  # no solve (tests/conftest.py)

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
BASE = (CONFIGS / "design1_case1.toml").read_text()


def same_scenario(a, b):
    """Two Scenarios build the same solve: equal pytrees, times, settings and options."""
    la, ta = jax.tree_util.tree_flatten((a.design, a.y0))
    lb, tb = jax.tree_util.tree_flatten((b.design, b.y0))
    assert ta == tb
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(a.ts, b.ts)
    assert (a.design_name, a.case, a.title, a.settings, a.options) == (b.design_name, b.case, b.title, b.settings, b.options)


def one_line_error(capsys, argv, message):
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert message in err, err
    assert "Traceback" not in err and err.count("\n") == 1, err
    return err


# ------------------------------------------------------------------ extends
def test_extends_merges_child_tables_over_parent_three_levels(tmp_path):
    (tmp_path / "base.toml").write_text(BASE)
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "child.toml").write_text(
        'extends = "../base.toml"\ncase = "child"\n[simulation]\nt_final = 50.0\n'
        '[gains]\npotential = { kind = "quadratic", a = 4000, b = 6e5 }\n'
    )
    grand = tmp_path / "grand.toml"
    grand.write_text(
        f'extends = "{sub / "child.toml"}"\n[simulation]\nsolver = "Dopri5"\n'
        "[[speed.steps]]\ntime = 100.0\nU_d = 5.0\n"
    )
    cfg, text = load_config(grand)
    parent = tomllib.loads(BASE)
    assert "extends" not in cfg
    assert cfg["case"] == "child" and cfg["title"] == parent["title"]
    # tables merged key by key at every depth
    assert cfg["simulation"] == {**parent["simulation"], "t_final": 50.0, "solver": "Dopri5"}
    assert cfg["gains"]["potential"] == {"kind": "quadratic", "a": 4000, "b": 6e5}
    assert cfg["gains"]["K_d"] == parent["gains"]["K_d"]
    # an array of tables is replaced whole
    assert cfg["speed"]["steps"] == [{"time": 100.0, "U_d": 5.0}]
    assert cfg["formation"] == parent["formation"]
    # the text names its sources and reads back to the merged config
    assert text.startswith("# written by formation-jax: ") and "child.toml extended by " in text
    assert tomllib.loads(text) == cfg
    sc = build_scenario(cfg, text)
    assert float(sc.design.potential.a) == 4000.0 and sc.settings.solver == "Dopri5" and sc.ts[-1] == 50.0


def test_config_without_extends_keeps_its_own_text():
    cfg, text = load_config(CONFIGS / "design1_case1.toml")
    assert text == BASE and cfg == tomllib.loads(BASE)


def test_extends_cycle_is_an_error(tmp_path, capsys):
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n' + BASE)
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    with pytest.raises(ConfigError, match=r"extends forms a cycle \(.*a\.toml -> .*b\.toml -> .*a\.toml\)"):
        load_config(tmp_path / "a.toml")
    (tmp_path / "self.toml").write_text('extends = "self.toml"\n')
    one_line_error(capsys, ["validate", str(tmp_path / "self.toml")], "extends forms a cycle")


def test_extends_missing_parent_is_an_error(tmp_path, capsys):
    child = tmp_path / "child.toml"
    child.write_text('extends = "nope.toml"\n[simulation]\nt_final = 5.0\n')
    out = tmp_path / "out"
    one_line_error(
        capsys, ["run", str(child), "--out", str(out)],
        f"{child}: extends = 'nope.toml' names no file ({tmp_path / 'nope.toml'} does not exist)",
    )
    assert not out.exists()
    child.write_text("extends = 3\n")
    one_line_error(capsys, ["show", str(child)], "extends = 3 is not a file name")


# ------------------------------------------------------------------ --set
def test_set_scalar_list_nested_and_string(tmp_path):
    sets = [
        "gains.potential.a=4000",
        "initial.eta=[[0,0,0],[10,0,0],[20,0,0]]",
        "simulation.solver=Dopri5",
        "formation.steps[1].time=700",
        "initial.theta=-7pi/30",
    ]
    sc = load_scenario(CONFIGS / "design1_case1.toml", sets)
    assert float(sc.design.potential.a) == 4000.0
    np.testing.assert_array_equal(np.asarray(sc.y0["eta"]), [[0, 0, 0], [10, 0, 0], [20, 0, 0]])
    assert sc.settings.solver == "Dopri5"
    assert float(sc.y0["theta"]) == pytest.approx(-7 * np.pi / 30)
    cfg, _ = load_config(CONFIGS / "design1_case1.toml", sets)
    assert cfg["formation"]["steps"][0]["time"] == 700 and cfg["formation"]["steps"][0]["filter_order"] == 3
    # the unchanged gains are the file's
    np.testing.assert_array_equal(np.asarray(sc.design.K_d[0]), np.diag([6.5e4, 6.5e4, 1.3e7]))


def test_set_element_of_a_matrix_written_as_its_diagonal():
    sc = load_scenario(CONFIGS / "design1_case1.toml", ["gains.K_d[1,1]=2e4", "gains.A[2]=-0.05"])
    np.testing.assert_array_equal(np.asarray(sc.design.K_d), np.stack([np.diag([2e4, 6.5e4, 1.3e7])] * 3))
    np.testing.assert_array_equal(np.asarray(sc.design.A), np.diag([-0.02, -0.05, -0.03]))


def test_config_path_parser():
    assert parse_path("gains.K_d[1,1]") == ("gains", "K_d", 0, 0)
    assert parse_path("gains.K_d[2][3]") == ("gains", "K_d", 1, 2)
    assert parse_path("formation.steps[1].time") == ("formation", "steps", 0, "time")
    for text in ("gains.K_d[1,1]", "formation.steps[1].time", "gains.potential.a"):
        assert format_path(parse_path(text)) == text
    assert parse_override("gains.potential.a=4e3") == (("gains", "potential", "a"), 4000.0)
    assert parse_override("title=a=b") == (("title",), "a=b")
    with pytest.raises(ConfigError, match="is not a config path"):
        parse_path("gains..a")


def test_set_unknown_key_is_an_error(tmp_path, capsys):
    out = tmp_path / "out"
    cfg = str(CONFIGS / "design1_case1.toml")
    one_line_error(capsys, ["run", cfg, "--set", "gains.K_dd=1", "--out", str(out)], "gains.K_dd is not a known key; valid keys here are:")
    one_line_error(capsys, ["validate", cfg, "--set", "colour.hull=1"], "colour is not a known key")
    assert not out.exists()


def test_set_bad_value_gives_the_files_error(tmp_path, capsys):
    """--set is validated exactly like the file: the same sentence."""
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE.replace("K_d = [6.5e4, 6.5e4, 1.3e7]", "K_d = [1, 2]"))
    from_file = one_line_error(capsys, ["validate", str(bad)], "gains.K_d has shape (2); expected a diagonal (3 numbers)")
    from_set = one_line_error(capsys, ["validate", str(CONFIGS / "design1_case1.toml"), "--set", "gains.K_d=[1, 2]"], "gains.K_d has shape (2); expected a diagonal (3 numbers)")
    assert from_set == from_file
    one_line_error(capsys, ["validate", str(CONFIGS / "design1_case1.toml"), "--set", "simulation.solver=Euler9"],
                   "simulation.solver = 'Euler9' is not valid; expected one of")


MALFORMED = [
    ("gains.potential.a", "--set 'gains.potential.a' is not of the form key.path=value"),
    ("gains.potential.a=", "gains.potential.a has no value after '='"),
    ("gains.K_d=[1, 2", "gains.K_d = [1, 2 is not a valid TOML value"),
    ("gains.K_d[8]=1", "gains.K_d[8] does not exist; gains.K_d has 3 entries (indices 1 to 3)"),
    ("gains.potential.a.x=1", "gains.potential.a is a number, not a table, so it has no key 'x'"),
    ("gains.Q[1]=1", "gains.Q is not in the config, so it has no element [1]"),
    ("gains.K_d[0]=1", "gains.K_d[0]: indices are 1-based, so [0] does not exist; write [1] for the first entry"),
    ("extends=other.toml", "--set extends=... is not allowed"),
]


@pytest.mark.parametrize("override,message", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_set_is_one_sentence(capsys, override, message):
    one_line_error(capsys, ["validate", str(CONFIGS / "design1_case1.toml"), "--set", override], message)


def test_overrides_do_not_change_the_input():
    cfg = tomllib.loads(BASE)
    out = apply_overrides(cfg, ["gains.K_d[1,1]=1", "speed.U_d=5"])
    assert cfg == tomllib.loads(BASE) and out["speed"]["U_d"] == 5


# ------------------------------------------------------------------ show
@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.stem)
def test_show_output_validates_to_the_same_scenario(path, capsys):
    assert main(["show", str(path)]) == 0
    shown = capsys.readouterr().out
    cfg = tomllib.loads(shown)
    same_scenario(build_scenario(cfg, shown), load_scenario(path))
    # defaults are written in (every design reads simulation.max_steps, default 200000) ...
    assert cfg["simulation"]["max_steps"] == tomllib.loads(path.read_text())["simulation"].get("max_steps", 200000)
    # ... and showing the shown config changes nothing
    assert dump_toml(resolved_config(cfg)) == shown


def test_show_fills_defaults_and_applies_set(capsys):
    assert main(["show", str(CONFIGS / "design1_case1.toml"), "--set", "gains.potential.a=4000"]) == 0
    cfg = tomllib.loads(capsys.readouterr().out)
    assert cfg["gains"]["potential"]["a"] == 4000
    assert cfg["gains"]["L2"] == [[0.0] * 3] * 3  # default of (3.22)
    assert cfg["path"]["center"] == [0.0, 0.0] and cfg["simulation"]["t_start"] == 0.0
    assert cfg["gains"]["sigma1"] == {"kind": "exp", "rate": 2.5, "floor": 0.0}


# ------------------------------------------------------------ TOML writer
_scalars = (
    st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**63 - 1)
    | st.floats(allow_nan=False)
    | st.text(st.characters(exclude_categories=("Cs",)), max_size=8)
)
_keys = st.text(st.characters(exclude_categories=("Cs",)), max_size=6)
_values = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=3) | st.dictionaries(_keys, inner, max_size=3), max_leaves=12)


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(_keys, _values, max_size=5))
def test_dump_toml_round_trips_through_tomllib(d):
    assert tomllib.loads(dump_toml(d)) == d
