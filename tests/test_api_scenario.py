"""A scenario built from a Python dict (api.build_scenario) carries its config: it can be
written, re-plotted and differentiated like one read from a file."""

import tomllib
from pathlib import Path

import numpy as np
import pytest

from formation_jax import api
from formation_jax.experiments.sensitivity import problem, sensitivity
from formation_jax.pipeline import run, write_outputs
from formation_jax.run_folder import read_run, redraw_figures

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def _edited():
    cfg = api.load_config(CONFIGS / "design1_case1.toml")
    cfg["simulation"]["t_final"] = 4.0
    cfg["gains"]["K_d"] = [8e4, 8e4, 1.5e7]
    return cfg


def test_a_scenario_from_a_dict_carries_its_config_as_toml():
    cfg = _edited()
    sc = api.build_scenario(cfg)
    assert sc.config == cfg and sc.config is not cfg
    assert tomllib.loads(sc.config_text) == cfg  # real TOML, not JSON under a comment
    assert sc.config_text.startswith("# config given as a Python dict\n")
    cfg["gains"]["K_d"] = [1.0, 1.0, 1.0]  # editing the caller's dict afterwards changes nothing
    assert sc.config["gains"]["K_d"] == [8e4, 8e4, 1.5e7]
    pb = problem(sc, "sync_energy", ["gains.K_d[1,1]", "gains.potential.a"])  # paths read from sc.config
    assert float(pb.params["gains.K_d[1,1]"].value) == 8e4 and float(pb.params["gains.potential.a"].value) == 3000.0


@pytest.mark.slow
def test_a_scenario_from_a_dict_is_written_replotted_and_differentiated(tmp_path):
    sc = api.build_scenario(_edited())
    result = run(sc)
    write_outputs(sc, result, tmp_path / "run", plots=False)
    folder = read_run(tmp_path / "run")
    np.testing.assert_array_equal(np.asarray(folder.scenario.design.K_d), np.asarray(sc.design.K_d))
    files = redraw_figures(folder, only=["north_east"])
    assert [Path(f).name for f in files] == ["north_east.png"] and (tmp_path / "run" / "north_east.png").stat().st_size > 0
    res = sensitivity(sc, "sync_energy", ["gains.potential.a"], mode="forward")
    assert np.isfinite(res.value) and res.value > 0 and np.isfinite(res.gradient["gains.potential.a"])
    assert float(res.gradient["gains.potential.a"]) != 0.0
