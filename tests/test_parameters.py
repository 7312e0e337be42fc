"""Config-path parameters: readers, writers and the parameterizations that keep gains valid.

No solve here: these are fast."""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import tomllib
from scipy.linalg import solve_continuous_lyapunov

from formation_jax.cases import load_scenario
from formation_jax.config import ConfigError
from formation_jax.gains import lyapunov_solve
from formation_jax.parameters import apply, from_free, resolve, to_free
from formation_jax.config import dump_toml as dumps

pytestmark = pytest.mark.unit  # no solve (tests/conftest.py)

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.fixture(scope="module")
def d1():
    return load_scenario(CONFIGS / "design1_case1.toml")


@pytest.fixture(scope="module")
def d3():
    return load_scenario(CONFIGS / "design3_case1.toml")


def test_lyapunov_solve_matches_scipy_and_its_own_equation():
    rng = np.random.default_rng(1)
    for _ in range(5):
        A = rng.normal(size=(3, 3)) - 3.0 * np.eye(3)
        assert np.linalg.eigvals(A).real.max() < 0
        Qh = rng.normal(size=(3, 3))
        Q = Qh @ Qh.T + np.eye(3)
        P = np.asarray(lyapunov_solve(jnp.asarray(A), jnp.asarray(Q)))
        np.testing.assert_allclose(P, solve_continuous_lyapunov(A.T, -Q), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(P @ A + A.T @ P, -Q, atol=1e-10 * np.abs(Q).max())


@pytest.mark.parametrize("A0", [np.array([-0.02, -0.02, -0.03]),
                                np.array([[-0.5, 0.3, 0.0], [-0.1, -0.4, 0.2], [0.0, -0.2, -0.3]])])
def test_hurwitz_parameterization_stays_hurwitz_and_P_solves_lyapunov_after_any_step(A0):
    """A = from_free(theta): Hurwitz for every theta (random steps of every size);
    P = lyapunov_solve(A, Q) then satisfies P A + A^T P = -Q with P > 0."""
    theta0 = to_free("hurwitz", A0, "gains.A")
    np.testing.assert_allclose(np.asarray(from_free("hurwitz", jnp.asarray(theta0), A0.shape)), A0, rtol=1e-12, atol=1e-15)
    Q = np.diag([3.0, 2.0, 1e-5])
    rng = np.random.default_rng(0)
    for scale in (0.1, 1.0, 5.0):
        for _ in range(10):
            theta = theta0 + scale * rng.normal(size=theta0.shape)
            v = np.asarray(from_free("hurwitz", jnp.asarray(theta), A0.shape))
            A = np.diag(v) if v.ndim == 1 else v
            assert np.linalg.eigvals(A).real.max() < 0
            P = np.asarray(lyapunov_solve(jnp.asarray(A), jnp.asarray(Q)))
            assert np.linalg.eigvalsh(P).min() > 0
            np.testing.assert_allclose(P @ A + A.T @ P, -Q, atol=1e-9 * np.abs(Q).max())


def test_gradient_step_on_A_keeps_the_design_lyapunov_pair(d1):
    """Writing a stepped A into Design 1 re-solves P from the config's Q = -(P A + A^T P)."""
    P0, A0 = np.asarray(d1.design.P), np.asarray(d1.design.A)
    Q0 = -(P0 @ A0 + A0.T @ P0)
    p = resolve(d1, "gains.A")
    assert p.kind == "hurwitz" and p.shape == (3,)
    theta = to_free(p.kind, p.value, p.path) + np.array([0.7, -1.2, 2.0])  # a large step
    design, _ = apply(d1, {"gains.A": from_free(p.kind, jnp.asarray(theta), p.shape)})
    A, P = np.asarray(design.A), np.asarray(design.P)
    assert np.linalg.eigvals(A).real.max() < 0
    np.testing.assert_allclose(P @ A + A.T @ P, -Q0, atol=1e-12 * np.abs(Q0).max())
    assert not np.allclose(P, P0)  # P moved with A


def test_spd_parameterizations_stay_positive_definite():
    rng = np.random.default_rng(2)
    M0 = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]])
    th0 = to_free("cholesky", M0, "gains.K_d")
    np.testing.assert_allclose(np.asarray(from_free("cholesky", jnp.asarray(th0), (3, 3))), M0, rtol=1e-12)
    for _ in range(20):
        M = np.asarray(from_free("cholesky", jnp.asarray(th0 + 2.0 * rng.normal(size=th0.shape)), (3, 3)))
        np.testing.assert_allclose(M, M.T, atol=1e-12 * np.abs(M).max())
        assert np.linalg.eigvalsh(M).min() > 0
    d = np.asarray(from_free("log-diagonal", jnp.asarray(np.log([1.0, 2.0, 3.0]) - 5.0), (3,)))
    assert np.all(d > 0)


def test_config_shaped_values_are_written_as_the_builder_writes_them(d1, d3):
    p = resolve(d1, "gains.K_d")
    np.testing.assert_array_equal(p.value, [6.5e4, 6.5e4, 1.3e7])
    design, _ = apply(d1, {"gains.K_d": jnp.array([1.0, 2.0, 3.0])})
    assert design.K_d.shape == (3, 3, 3)
    np.testing.assert_array_equal(np.asarray(design.K_d[2]), np.diag([1.0, 2.0, 3.0]))
    # U_d: the initial level moves, the level after the [[speed.steps]] (8 m/s) stays
    design, _ = apply(d1, {"speed.U_d": jnp.asarray(4.0)})
    np.testing.assert_allclose(np.asarray(design.speed.U_d.levels), [4.0, 8.0])
    _, y0 = apply(d1, {"initial.eta": jnp.zeros((3, 3))})
    assert float(jnp.abs(y0["eta"]).max()) == 0.0
    # Design 3: A1 per vessel, P1 from the Lyapunov equation of each vessel
    design, _ = apply(d3, {"gains.A1": jnp.array([-2e-3, -1e-3, -0.05])})
    A, P = np.asarray(design.A1), np.asarray(design.P1)
    A0, P0 = np.asarray(d3.design.A1), np.asarray(d3.design.P1)
    Q0 = -(P0 @ A0 + np.swapaxes(A0, 1, 2) @ P0)
    np.testing.assert_allclose(P @ A + np.swapaxes(A, 1, 2) @ P, -Q0, rtol=1e-10)


def test_unknown_paths_are_named_with_the_valid_ones(d1):
    with pytest.raises(ConfigError, match=r"'simulation.rtol' is not a parameter of design1; valid paths are: .*gains.K_d"):
        resolve(d1, "simulation.rtol")
    # a path the config cannot have: the sentence --set gets from the validator
    with pytest.raises(ConfigError, match=r"^gains.K_x is not a known key; valid keys here are: A, K_d, "):
        resolve(d1, "gains.K_x")
    with pytest.raises(ConfigError, match=r"^faults is not in the config, so it has no element \[1\]"):
        resolve(d1, "faults[1].start")


def test_toml_writer_round_trips_every_config():
    for path in sorted(CONFIGS.glob("*.toml")):
        cfg = tomllib.loads(path.read_text())
        assert tomllib.loads(dumps(cfg)) == cfg, path.name
