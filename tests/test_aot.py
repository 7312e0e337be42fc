"""The exported-solve cache (formation_jax.aot): a second process reuses the first's
artifact (no tracing) and gets bit-identical results; a different structure is a
different artifact; numbers are inputs, not compiled in."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = r"""
import json, sys
from pathlib import Path
from formation_jax.cases import scenario_from_text
from formation_jax import aot
text = Path(sys.argv[1]).read_text().replace("t_final = 1000.0", "t_final = 20.0")
text = text.replace("a = 3000,", "a = " + sys.argv[2] + ",")
sc = scenario_from_text(text)
solved = aot.solve_and_signals(sc.design, sc.y0, sc.ts, sc.settings)
traj, sig, hit = solved.trajectory, solved.signals, solved.from_cache
print(json.dumps({"hit": hit, "eta": traj.ys["eta"][-1].tolist(), "z": sig["z"][-1].tolist(),
                  "steps": int(traj.num_steps), "files": sorted(p.name for p in (aot.cache_root() / "exported").iterdir())}))
"""


def _run(cache, theta):
    env = {**os.environ, "FORMATION_JAX_CACHE": str(cache)}
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(ROOT / "configs" / "design1_case1.toml"), theta],
                         env=env, capture_output=True, text=True, timeout=600, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    first = _run(cache, "3000")
    second = _run(cache, "3000")
    other_number = _run(cache, "9000")
    return first, second, other_number


def test_second_process_reuses_the_exported_solve(runs):
    first, second, _ = runs
    assert first["hit"] is False and second["hit"] is True
    assert len(first["files"]) == 1 and second["files"] == first["files"]
    assert second["eta"] == first["eta"] and second["z"] == first["z"] and second["steps"] == first["steps"]


def test_numbers_are_inputs_not_compiled_in(runs):
    """Another potential gain a reuses the same artifact (same structure) and gives another result."""
    first, _, other = runs
    assert other["hit"] is True and other["files"] == first["files"]
    assert np.abs(np.asarray(other["eta"]) - np.asarray(first["eta"])).max() > 1.0


def test_solution_equals_the_jit_path():
    """The exported solve + signals equal simulate.solve + simulate.signals: on the same steps,
    and to rounding (two compiled programs; XLA may fuse and contract their arithmetic
    differently: measured 1.5e-15 relative)."""
    from formation_jax import aot
    from formation_jax.cases import scenario_from_text
    from formation_jax.simulate import observations, signals, simulate

    text = (ROOT / "configs" / "design1_case1.toml").read_text().replace("t_final = 1000.0", "t_final = 20.0")
    sc = scenario_from_text(text)
    solved = aot.solve_and_signals(sc.design, sc.y0, sc.ts, sc.settings)
    traj, sig = solved.trajectory, solved.signals
    ref = simulate(sc.design, sc.y0, sc.ts, sc.settings)
    np.testing.assert_allclose(np.asarray(traj.ys["eta"]), np.asarray(ref.ys["eta"]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(sig["q"]), np.asarray(signals(sc.design, ref)["q"]), rtol=1e-12, atol=1e-12)
    assert int(traj.num_steps) == int(ref.num_steps)
    obs = observations(sc.design, ref)
    np.testing.assert_allclose(np.asarray(solved.observations.min_distance), np.asarray(obs.min_distance), rtol=1e-12)


@pytest.mark.parametrize("first", ["equinox", "diffrax"])
def test_error_checks_return_nan_even_if_equinox_was_imported_first(first):
    """An exported solve must hold no host callback (jax.export refuses them): equinox's
    runtime errors are NaN under formation_jax unless EQX_ON_ERROR is set by the user,
    also when equinox (or diffrax) was imported before formation_jax."""
    env = {k: v for k, v in os.environ.items() if k != "EQX_ON_ERROR"}
    code = f"import {first}; import formation_jax; import equinox._errors as e; print(e.EQX_ON_ERROR)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300, check=True)
    assert out.stdout.strip() == "nan"
    out = subprocess.run([sys.executable, "-c", code], env={**env, "EQX_ON_ERROR": "raise"}, capture_output=True,
                         text=True, timeout=300, check=True)
    assert out.stdout.strip() == "raise"
