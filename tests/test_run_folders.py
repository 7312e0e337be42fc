"""Run folders after the run: the config.toml that made them, `show` runs to the same
result, `plot` redraws the figures, `compare` overlays runs, and the reproduction report."""

import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from formation_jax.cli import main
from formation_jax.config import load_config
from formation_jax.results import read_netcdf

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
BASE = (CONFIGS / "design1_case1.toml").read_text()
SHORT = BASE.replace("t_final = 1000.0", "t_final = 50.0")
FIGS = ["north_east.png", "errors.png", "theta_rate.png", "speeds.png"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A one-case reproduction (D1-1 for 50 s), the same case with --set gains.potential.a=6000,
    and a 5 s Design 2 run."""
    root = tmp_path_factory.mktemp("runs")
    cdir = root / "configs"
    cdir.mkdir()
    (cdir / "d1.toml").write_text(SHORT)
    assert main(["reproduce", "--configs", str(cdir), "--out", str(root / "repro"), "--quiet"]) == 0
    assert main(["run", str(cdir / "d1.toml"), "--set", "gains.potential.a=6000", "--out", str(root / "a6000"), "--quiet"]) == 0
    d2 = ["run", str(CONFIGS / "design2_case1.toml"), "--set", "simulation.t_final=5", "--no-plots", "--quiet"]
    assert main(d2 + ["--out", str(root / "d2")]) == 0
    return root


def test_run_folder_holds_the_config_that_made_it(runs):
    text = (runs / "a6000" / "config.toml").read_text()
    assert "# --set gains.potential.a=6000" in text
    cfg, _ = load_config(runs / "configs" / "d1.toml", ["gains.potential.a=6000"])
    assert tomllib.loads(text) == cfg
    assert read_netcdf(runs / "a6000" / "trajectory.nc").attrs["config"] == text
    # a folder made without overrides keeps the file's text, comments and all
    assert (runs / "repro" / "d1" / "config.toml").read_text() == SHORT


def test_show_output_runs_to_the_same_result(runs, capsys, tmp_path):
    assert main(["show", str(runs / "configs" / "d1.toml")]) == 0
    shown = tmp_path / "shown.toml"
    shown.write_text(capsys.readouterr().out)
    assert main(["run", str(shown), "--out", str(tmp_path / "out"), "--quiet", "--no-plots"]) == 0
    a = read_netcdf(runs / "repro" / "d1" / "trajectory.nc")
    b = read_netcdf(tmp_path / "out" / "trajectory.nc")
    for var in ("eta", "nu", "theta", "z", "q", "tau"):
        np.testing.assert_array_equal(a[var].values, b[var].values)
    ma = json.loads((runs / "repro" / "d1" / "metrics.json").read_text())
    mb = json.loads((tmp_path / "out" / "metrics.json").read_text())
    ma.pop("solver"), mb.pop("solver")
    assert ma == mb


def test_plot_reproduces_the_runs_figure_files(runs, tmp_path):
    run = runs / "repro" / "d1"
    assert main(["plot", str(run), "--out", str(tmp_path / "again")]) == 0
    assert sorted(p.name for p in (tmp_path / "again").iterdir()) == sorted([".formation-jax", *FIGS])
    for f in FIGS:
        assert (tmp_path / "again" / f).read_bytes() == (run / f).read_bytes(), f


def test_plot_only_one_figure_into_the_run_folder(runs, tmp_path):
    import shutil

    run = tmp_path / "d1"
    shutil.copytree(runs / "repro" / "d1", run)
    for f in FIGS:
        (run / f).unlink()
    assert main(["plot", str(run), "--only", "errors"]) == 0
    assert sorted(p.name for p in run.iterdir()) == [".formation-jax", "config.toml", "errors.png", "metrics.json", "trajectory.nc"]
    assert (run / "errors.png").read_bytes() == (runs / "repro" / "d1" / "errors.png").read_bytes()


def test_plot_bad_input_is_one_sentence_and_writes_nothing(runs, tmp_path, capsys):
    run = runs / "repro" / "d1"
    before = sorted(p.name for p in run.iterdir())
    assert main(["plot", str(run), "--only", "nope"]) == 2
    err = capsys.readouterr().err
    assert "--only 'nope' is not a figure of" in err and "expected one of north_east, errors, theta_rate, speeds" in err
    assert err.count("\n") == 1
    assert sorted(p.name for p in run.iterdir()) == before
    assert main(["plot", str(tmp_path)]) == 2
    assert f"{tmp_path} has no config.toml; expected a folder written by formation-jax run" in capsys.readouterr().err


def test_compare_two_runs_of_one_design(runs, tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", str(runs / "repro" / "d1"), str(runs / "a6000"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == [".formation-jax", "compare.md", "errors.png", "north_east.png", "speeds.png"]
    md = (out / "compare.md").read_text()
    # the only config difference is the override
    diff = md.split("## Where the configs differ")[1].split("## Metrics")[0]
    assert re.findall(r"^\| (?!config path|---).*$", diff, re.M) == ["| gains.potential.a | 3000 | 6000 |"]
    ma = json.loads((runs / "repro" / "d1" / "metrics.json").read_text())
    mb = json.loads((runs / "a6000" / "metrics.json").read_text())
    assert f"| z_inf_final | {ma['z_inf_final']:.4g} | {mb['z_inf_final']:.4g} |" in md
    assert f"| solver.steps | {ma['solver']['steps']} | {mb['solver']['steps']} |" in md
    assert "| gains.potential.a | 3000 | 6000 |" in printed and "![" not in printed
    assert "![errors](errors.png)" in md


def test_compare_runs_of_different_designs_fails_with_one_sentence(runs, tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", str(runs / "repro" / "d1"), str(runs / "d2"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert (
        f"{runs / 'd2'} is a design2 run but {runs / 'repro' / 'd1'} is a design1 run; "
        "compare overlays design-specific error norms and metrics, so give runs of one design"
    ) in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []
    assert main(["compare", str(runs / "d2"), "--out", str(out)]) == 2
    assert "compare needs at least two run folders; got 1" in capsys.readouterr().err


def test_summary_shows_each_cases_figures_and_links_its_folder(runs):
    root = runs / "repro"
    md = (root / "summary.md").read_text()
    section = md.split("## D1-1: ")[1].split("\n## ")[0]
    assert "Folder [d1/](d1/) ([config.toml](d1/config.toml), [metrics.json](d1/metrics.json))" in section
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", section)
    assert images == [f"d1/{f}" for f in FIGS]
    assert all((root / i).is_file() for i in images)
    # the case's rows sit in its section, before its figures
    assert section.index("| z_inf_final (<= 1e-05) |") < section.index("![")
    links = re.findall(r"\]\(([^)!]+)\)", md)
    assert links and all((root / link).exists() for link in links)


def test_config_differences_compare_effective_values():
    """Defaults are filled in first: writing out a default is no difference; a changed gain is."""
    from formation_jax.cases import resolved_config
    from formation_jax.compare import config_differences

    def cfg(*sets):
        return resolved_config(load_config(CONFIGS / "design1_case1.toml", sets)[0])

    assert config_differences([cfg(), cfg("simulation.max_steps=200000", "path.center=[0.0, 0.0]")]) == []
    assert config_differences([cfg(), cfg("gains.potential.a=6000"), cfg("speed.U_d=4")]) == [
        ["speed.U_d", "3.0", "3.0", "4"],  # in the order of the config
        ["gains.potential.a", "3000", "6000", "3000"],
    ]
