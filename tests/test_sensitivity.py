"""Gain sensitivities by autodiff through the solve agree with central finite differences."""

import tempfile
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax.cases import load_scenario
from formation_jax.experiments.sensitivity import cost_and_gradient, integrated_error, log_sensitivity
from formation_jax.simulate import SolverSettings, solve

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
TS = jnp.linspace(0.0, 40.0, 41)
SET = SolverSettings(solver="Tsit5", rtol=1e-10, atol=1e-10, max_steps=20000)


def test_reverse_and_forward_mode_match_finite_differences():
    sc = load_scenario(CONFIGS / "design1_case2.toml")
    d, y0 = sc.design, sc.y0
    cost = integrated_error("z")
    where = lambda des: (des.A, des.potential.a)  # noqa: E731
    J, (gA, ga) = eqx.filter_jit(lambda dd: cost_and_gradient(dd, y0, TS, SET, cost, where))(d)
    Jf, (gA_f, ga_f) = eqx.filter_jit(lambda dd: cost_and_gradient(dd, y0, TS, SET, cost, where, mode="forward"))(d)
    # the same solve, compiled into two programs: rounding may tip one step's accept decision
    # (measured: 272 steps in the reverse-mode program, 274 in the forward one and the plain
    # solve), which moves J by the tolerance's order (3.5e-10 relative at rtol 1e-10), no more
    assert float(J) == pytest.approx(float(Jf), rel=1e-9)

    @eqx.filter_jit
    def Jof(a_k):
        dd = eqx.tree_at(lambda x: x.potential.a, d, a_k)
        return cost(dd, solve(dd, y0, TS, SET))

    h = 1e-4 * 3000.0
    # as arrays: a Python float is a static argument of filter_jit (a compilation per value)
    fd = (float(Jof(jnp.asarray(3000.0 + h))) - float(Jof(jnp.asarray(3000.0 - h)))) / (2 * h)
    # central differences have O(h^2) truncation and ~rtol/h noise: 1e-5 relative is ample
    assert float(ga) == pytest.approx(fd, rel=1e-5)
    # both differentiate the discretized solve; they differ only in how the adaptive
    # step-size choice enters the derivative (measured: 2e-7 relative at rtol 1e-10)
    assert float(ga_f) == pytest.approx(float(ga), rel=1e-6)
    np.testing.assert_allclose(np.asarray(gA_f), np.asarray(gA), rtol=1e-5, atol=1e-9 * abs(float(J)))
    # the synchronization gain a_k speeds up agreement: a larger a_k lowers the integrated |z|^2
    assert float(ga) < 0
    ls = log_sensitivity((d.A, 3000.0), (gA, ga))
    assert float(ls[1]) == pytest.approx(3000.0 * float(ga))


# ---------------------------------------------------------------- sensitivity() by config path
from formation_jax.experiments.sensitivity import metric_value, problem, sensitivity  # noqa: E402

# a gain, an initial-state entry and a scenario parameter (the Earth-frame disturbance b_N)
CASES = {
    "design1": ("design1_case1.toml", 40.0, ["gains.K_d[3]", "initial.eta[1,3]", "disturbance.b[1]"],
                SolverSettings(solver="Tsit5", rtol=1e-10, atol=1e-10, max_steps=100000)),
    "design2": ("design2_case1.toml", 30.0, ["gains.K_dv[3]", "initial.eta[1,3]", "disturbance.b[1]"],
                SolverSettings(solver="Tsit5", rtol=1e-10, atol=1e-10, max_steps=100000)),
    "design3": ("design3_case1.toml", 10.0, ["gains.K_d[3]", "initial.eta[1,3]", "disturbance.b[1]"],
                SolverSettings(solver="Kvaerno5", rtol=1e-8, atol=1e-8, max_steps=100000, newton_rtol=1e-3,
                               newton_atol=1e-3, root_finder="Newton", pcoeff=0.3, icoeff=0.4)),
}
# central-difference steps: relative to the value, or absolute where the value is 0 or an angle
FD_STEP = {"initial.eta[1,3]": 1e-4, "disturbance.b[1]": 100.0}
# Design 2: b_N = -1e5 N; with the kinks of the smooth |nu| resolved (outcomes._solve) its
# metric is smooth to ~1e-12 relative, and h = 1000 N (1 %) has negligible truncation
# (measured over 30 s: h = 1000 N gives 7.0726659e-3, the gradient 7.0726665e-3; h = 5000 N
# is 6e-6 off by truncation).
FD_STEP_DESIGN = {("design2", "disturbance.b[1]"): 1000.0}
# The cheap variants of the default suite: the same cases over a short horizon.
SHORT = {"design1": 10.0, "design2": 10.0, "design3": 2.0}


def _fd(pb, f, path):
    v0 = pb.values()
    x = float(v0[path])
    h = FD_STEP_DESIGN.get((pb.scenario.design_name, path), FD_STEP.get(path, 1e-4 * abs(x)))
    hi = float(f({**v0, path: jnp.asarray(x + h)}))
    lo = float(f({**v0, path: jnp.asarray(x - h)}))
    return (hi - lo) / (2 * h)


def _config_with_disturbance(cfg: str) -> Path:
    """The case's config, with the default disturbance b = 0 written out where the file has no
    [disturbance] table (a path names an element only of an array the config holds)."""
    path = CONFIGS / cfg
    if "[disturbance]" in path.read_text():
        return path
    out = Path(tempfile.mkdtemp()) / cfg
    out.write_text(f'extends = "{path}"\n\n[disturbance]\nb = [0.0, 0.0, 0.0]\n')
    return out


def _solve_case(name, t1):
    cfg, _, wrt, st = CASES[name]
    path = _config_with_disturbance(cfg)
    res = {m: sensitivity(path, "sync_energy", wrt, mode=m, t_final=t1, settings=st) for m in ("forward", "reverse")}
    pb = problem(path, "sync_energy", wrt, t_final=t1, settings=st)
    f = metric_value(pb)
    fd = {p: _fd(pb, f, p) for p in wrt}
    return name, res, fd


@pytest.fixture(scope="module", params=sorted(CASES))
def solved(request):
    return _solve_case(request.param, CASES[request.param][1])


def _check(name, res, fd, rel_fd=1e-4, rel_modes=1e-6):
    for mode, r in res.items():
        assert r.mode == mode and r.differentiable and not r.warnings
        for path, g in r.gradient.items():
            assert np.shape(g) == ()
            assert abs(float(g) - fd[path]) <= rel_fd * abs(fd[path]), (name, mode, path, float(g), fd[path])
    f, r = res["forward"], res["reverse"]
    # the two modes differentiate the same discretization (the same steps: outcomes._solve)
    assert f.value == pytest.approx(r.value, rel=1e-10)
    for path in f.gradient:
        assert float(f.gradient[path]) == pytest.approx(float(r.gradient[path]), rel=rel_modes), (name, path)


# In the default suite: Design 2 (the design whose gradients needed the kink states).
# Designs 1 and 3 cost 107 s and 199 s here with a cold cache (tracing and compiling three
# solves each), so they run with the heavy tests (bash scripts/test.sh -m heavy).
@pytest.mark.parametrize("name", [n if n == "design2" else pytest.param(n, marks=[pytest.mark.slow, pytest.mark.heavy])
                                  for n in sorted(CASES)])
def test_short_horizon_gradients_forward_reverse_and_differences_agree(name):
    """The cheap variant of the two heavy tests below: each design over a few seconds."""
    _check(*_solve_case(name, SHORT[name]))


@pytest.mark.slow
@pytest.mark.heavy
def test_sync_energy_gradients_match_central_differences_in_both_modes(solved):
    name, res, fd = solved
    for mode, r in res.items():
        assert r.mode == mode and r.differentiable and not r.warnings
        for path, g in r.gradient.items():
            assert np.shape(g) == ()
            assert abs(float(g) - fd[path]) <= 1e-4 * abs(fd[path]), (name, mode, path, float(g), fd[path])


@pytest.mark.slow
@pytest.mark.heavy
def test_forward_mode_equals_reverse_mode(solved):
    name, res, _ = solved
    f, r = res["forward"], res["reverse"]
    # two compiled programs on the same steps (the kinks of the smooth |nu| resolved by the error
    # control, outcomes._solve): before, Design 2's two modes took 288 and 276 steps over 30 s
    assert f.value == pytest.approx(r.value, rel=1e-10)
    for path in f.gradient:
        assert float(f.gradient[path]) == pytest.approx(float(r.gradient[path]), rel=1e-6), (name, path)
        # elasticity = x dJ/dx / J by definition
        assert float(f.elasticity[path]) == pytest.approx(float(f.params[path]) * float(f.gradient[path]) / f.value)
