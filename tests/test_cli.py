"""The command line and the config edge: outputs, exit codes, one-sentence errors, no partial output."""

from pathlib import Path

import json
import re

import numpy as np
import pytest

from formation_jax.cli import main
from formation_jax.results import read_netcdf

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
BASE = (CONFIGS / "design1_case1.toml").read_text()


def _short(text):
    """A cheap variant of D1-1 (50 s) for CLI tests."""
    return text.replace("t_final = 1000.0", "t_final = 50.0")


def write(tmp_path, text, name="case.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_run_writes_outputs(tmp_path, capsys):
    cfg = write(tmp_path, _short(BASE))
    out = tmp_path / "out"
    assert main(["run", str(cfg), "--out", str(out), "--quiet"]) == 0
    for f in ("trajectory.nc", "metrics.json", "config.toml", "north_east.png", "errors.png", "theta_rate.png", "speeds.png"):
        assert (out / f).is_file(), f
    ds = read_netcdf(out / "trajectory.nc")
    assert ds.eta.shape == (51, 3, 3)
    assert set(["eta", "nu", "tau", "theta", "z", "q"]) <= set(ds.data_vars)
    assert ds.attrs["design"] == "design1"
    assert ds.attrs["config"] == _short(BASE)
    m = json.loads((out / "metrics.json").read_text())
    assert m["solver"]["success"] is True and m["solver"]["steps"] > 0
    assert m["z_inf_max"] == pytest.approx(float(np.max(np.abs(ds.z.values))))
    # re-running replaces the folder atomically
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--no-plots"]) == 0
    assert not (out / "north_east.png").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []


BAD = [
    ("unknown key", ("rtol = 1e-8", "rtol = 1e-8\nrtoll = 3"), "simulation.rtoll is not a known key"),
    ("missing field", ("theta = 4200.0", ""), "initial.theta is missing"),
    ("wrong shape", ("nu = [[0, 0, 0], [0, 0, 0], [0, 0, 0]]", "nu = [[0, 0, 0], [0, 0, 0]]"), "initial.nu has shape (2, 3); expected shape (3, 3)"),
    ("non-finite", ("theta = 4200.0", "theta = nan"), "initial.theta = nan is not finite"),
    ("disconnected graph", ("edges = [[1, 2], [1, 3]]", "edges = [[1, 2]]"), "vessels {3} are not connected to the rest"),
    ("cyclic graph", ("edges = [[1, 2], [1, 3]]", "edges = [[1, 2], [1, 3], [2, 3]]"), "has a cycle"),
    ("leader not a vessel", ("leader = 3", "leader = 4"), "graph.leader = 4 is not a vessel; expected a number from 1 to 3"),
    ("K_d not SPD", ("K_d = [6.5e4, 6.5e4, 1.3e7]", "K_d = [6.5e4, -1, 1.3e7]"), "gains.K_d has eigenvalue -1; expected a symmetric positive definite"),
    ("A not Hurwitz", ("A = [-0.02, -0.02, -0.03]", "A = [-0.02, 0.02, -0.03]"), "gains.A has an eigenvalue with real part 0.02; expected a Hurwitz matrix"),
    ("P not SPD", ("P = [1.5e-2, 1.5e-2, 1.5e-7]", "P = [1.5e-2, 0, 1.5e-7]"), "gains.P has eigenvalue 0; expected a symmetric positive definite"),
    ("L1 not PSD", ("L1 = [1, 1, 2500]", "L1 = [1, -1, 2500]"), "gains.L1 has eigenvalue -1; expected a symmetric positive semidefinite"),
    ("bad solver", ('solver = "Tsit5"', 'solver = "Euler9"'), "simulation.solver = 'Euler9' is not valid; expected one of"),
    ("bad angle", ('"-7pi/30"', '"-7pie/30"'), "is not a number"),
    ("bad activation", ('beta = { kind = "one" }', 'beta = { kind = "exp", rate = -1 }'), "gains.beta.rate = -1 must be positive"),
    ("bad path", ("R2 = 600.0", "R2 = 0.0"), "path.R2 = 0.0 must be positive"),
]


@pytest.mark.unit
@pytest.mark.parametrize("label,edit,message", BAD, ids=[b[0] for b in BAD])
def test_bad_config_exit_2_one_sentence_nothing_written(tmp_path, capsys, label, edit, message):
    old, new = edit
    assert old in BASE
    cfg = write(tmp_path, BASE.replace(old, new, 1))
    out = tmp_path / "out"
    code = main(["run", str(cfg), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err
    assert "Traceback" not in err
    assert err.count("\n") == 1  # one line
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [cfg]


@pytest.mark.unit
def test_missing_file_and_bad_toml(tmp_path, capsys):
    assert main(["validate", str(tmp_path / "nope.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err
    cfg = write(tmp_path, "design = \n")
    assert main(["validate", str(cfg)]) == 2
    assert "is not valid TOML" in capsys.readouterr().err


@pytest.mark.unit
def test_validate_all_repository_configs(capsys):
    configs = sorted(str(p) for p in CONFIGS.glob("design1_*.toml"))
    assert main(["validate", *configs]) == 0
    assert capsys.readouterr().out.count(": ok") == len(configs)


def test_python_api_change_a_field():
    """Load a config, change a field, simulate, get an xarray Dataset."""
    from formation_jax import api

    cfg = api.load_config(CONFIGS / "design1_case1.toml")
    cfg["simulation"]["t_final"] = 20.0
    cfg["gains"]["K_d"] = [1e5, 1e5, 2e7]
    ds = api.simulate_config(cfg)
    assert ds.eta.shape == (21, 3, 3)
    assert ds.attrs["design"] == "design1"
    with pytest.raises(api.ConfigError, match="gains.K_d has shape"):
        cfg["gains"]["K_d"] = [1, 2]
        api.build_scenario(cfg)


def test_failed_solve_reports_and_writes_nothing(tmp_path, capsys):
    cfg = write(tmp_path, _short(BASE).replace("atol = 1e-8", "atol = 1e-8\nmax_steps = 5"))
    out = tmp_path / "out"
    assert main(["run", str(cfg), "--out", str(out), "--quiet"]) == 1
    assert "max_steps" in capsys.readouterr().err
    assert not out.exists()


def test_stiffness_command(tmp_path, capsys):
    """`formation-jax stiffness`: Design 1 is not stiff (all |Re lambda| < 2 1/s)."""
    cfg = write(tmp_path, _short(BASE))
    js = tmp_path / "stiff.json"
    assert main(["stiffness", str(cfg), "--samples", "2", "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "Closed-loop Jacobian eigenvalues" in out
    rep = json.loads(js.read_text())
    assert len(rep["times"]) == 2
    assert len(rep["eigenvalues_real"][0]) == 3 * 3 * 2 + 1  # eta, nu of 3 vessels and theta
    assert max(rep["max_rate"]) < 2.0


COMMANDS = ["run", "reproduce", "validate", "show", "plot", "compare", "stiffness", "montecarlo", "sweep"]


@pytest.mark.unit
@pytest.mark.parametrize("command", [None] + COMMANDS)
def test_help_ends_with_an_example(command, capsys):
    """`formation-jax --help` and every subcommand's help end with an example of that command."""
    with pytest.raises(SystemExit) as e:
        main(["--help"] if command is None else [command, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    if command is None:
        assert all(re.search(rf"\n    {c}\b", out) for c in COMMANDS)  # the overview lists every command
    lines = out.rstrip().splitlines()
    assert lines[-2] == "example:"
    assert lines[-1].startswith(f"  formation-jax {command or 'run'} ")
