"""The whole Design 1 vector field (autodiff feedforward) against the independent
NumPy implementation with the hand-written Table 3.1 / (3.59)-(3.61) formulas."""

import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax.cases import load_scenario

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
from baseline_numpy import from_design  # noqa: E402

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.mark.parametrize("case", ["design1_case2.toml", "design1_case3.toml"])
def test_vector_field_matches_handwritten(case):
    sc = load_scenario(CONFIGS / case)
    d = sc.design
    beta_rate = getattr(d.beta, "rate", None)
    ref = from_design(d, l=np.asarray(d.formation.initial), U_d=float(d.speed.U_d.initial), beta_rate=beta_rate)
    rng = np.random.default_rng(0)
    for _ in range(5):
        eta = np.asarray(sc.y0["eta"]) + rng.normal(scale=[20, 20, 0.8], size=(3, 3))
        nu = rng.normal(scale=[2, 0.5, 0.02], size=(3, 3))
        theta = float(sc.y0["theta"]) + rng.normal(scale=200)
        y = {"eta": jnp.asarray(eta), "nu": jnp.asarray(nu), "theta": jnp.asarray(theta)}
        dy = d.vector_field(3.0, y, None)
        got = np.concatenate([np.asarray(dy["eta"]).ravel(), np.asarray(dy["nu"]).ravel(), [float(dy["theta"])]])
        want = ref.rhs(3.0, np.concatenate([eta.ravel(), nu.ravel(), [theta]]))
        scale = np.abs(want) + 1e-6 * np.abs(want).max()
        assert np.max(np.abs(got - want) / scale) < 1e-8
