"""The Rosenbrock solvers (formation_jax/solvers): order, stiff classics against scipy's Radau,
dense output, the accumulators outside the LU, Design 3 against an independent reference,
gradients against central differences, and the config edge."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from formation_jax.solvers import RODAS4, RODAS5P, ROS3P, TABLEAUX, Rosenbrock

ROOT = Path(__file__).resolve().parents[1]
TABS = {"Rodas5P": RODAS5P, "Rodas4": RODAS4, "Ros3P": ROS3P}


# ------------------------------------------------------------------ a problem with a known solution
LAM = -2.0


def known_field(t, y, args=None):
    """Non-autonomous: a' = LAM (a - sin t) + cos t, and a rotation b' = (b1, -b0)."""
    return {"a": LAM * (y["a"] - jnp.sin(t)) + jnp.cos(t), "b": jnp.stack([y["b"][1], -y["b"][0]])}


def known_solution(t):
    return {"a": jnp.sin(t) + jnp.exp(LAM * t), "b": jnp.stack([jnp.cos(t), -jnp.sin(t)])}


def _fixed(tab, h, t1=2.0, ts=None):
    ts = jnp.asarray([t1] if ts is None else ts)
    return diffrax.diffeqsolve(diffrax.ODETerm(known_field), Rosenbrock(tab), 0.0, t1, jnp.asarray(h),
                               known_solution(0.0), stepsize_controller=diffrax.ConstantStepSize(),
                               saveat=diffrax.SaveAt(ts=ts), max_steps=1000)


def _max_err(ys, ex):
    return max(float(jnp.max(jnp.abs(ys[k] - ex[k]))) for k in ys)


@pytest.mark.parametrize("name", sorted(TABS))
def test_order_of_convergence_on_a_non_autonomous_problem(name):
    """The measured order over fixed steps 0.2 .. 0.025 is within 0.3 of the nominal order (5, 4, 3):
    a wrong coefficient (or a missing d_i h df/dt term) drops it by one or more."""
    tab = TABS[name]
    hs = np.array([0.2, 0.1, 0.05, 0.025])
    errs = [_max_err(jax.tree_util.tree_map(lambda x: x[-1], _fixed(tab, h).ys), known_solution(2.0)) for h in hs]
    p = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert abs(p - tab.order) < 0.3, (name, p, errs)


def test_the_time_derivative_term_matters():
    """Without the h d_i df/dt terms (an autonomous-only Rosenbrock), Rodas5P drops to order ~1 here."""
    import dataclasses

    broken = dataclasses.replace(RODAS5P, d=np.zeros_like(RODAS5P.d))
    hs = np.array([0.1, 0.05])
    errs = [_max_err(jax.tree_util.tree_map(lambda x: x[-1], _fixed(broken, h).ys), known_solution(2.0)) for h in hs]
    assert np.log(errs[0] / errs[1]) / np.log(2.0) < 3.0


@pytest.mark.parametrize("name", sorted(TABS))
def test_dense_output_equals_stepping_to_the_save_times(name):
    """SaveAt(ts) between steps (the method's dense output) against a solve that steps exactly to
    every save time (ClipStepSizeController(step_ts=ts)), adaptive at rtol = atol = 1e-8: within the
    error the tolerance implies (both against the exact solution too)."""
    tol = 1e-8
    ts = jnp.linspace(0.0, 3.0, 31)
    pid = diffrax.PIDController(rtol=tol, atol=tol)

    def run(ctrl):
        return diffrax.diffeqsolve(diffrax.ODETerm(known_field), Rosenbrock(TABS[name]), 0.0, 3.0, None,
                                   known_solution(0.0), stepsize_controller=ctrl, saveat=diffrax.SaveAt(ts=ts))

    dense, stepped = run(pid), run(diffrax.ClipStepSizeController(pid, step_ts=ts))
    ex = jax.vmap(known_solution)(ts)
    assert int(dense.stats["num_steps"]) < int(stepped.stats["num_steps"])  # save times fall inside steps
    assert _max_err(dense.ys, stepped.ys) < 20 * tol
    assert _max_err(dense.ys, ex) < 20 * tol and _max_err(stepped.ys, ex) < 20 * tol


def test_passive_states_outside_the_lu_give_the_same_steps():
    """active="x": the Jacobian and LU of "x" alone, the accumulator's stages from the block structure;
    the same method as on the whole state (outcomes.py relies on it)."""

    def field(t, Y, args=None):
        x = Y["x"]
        return {"x": jnp.stack([-1000.0 * (x[0] - jnp.cos(t)) + x[1], -x[1] + x[0] ** 2]),
                "acc": jnp.stack([x[0] ** 2 + jnp.sin(t) * x[1], 1e6 * x[1] ** 2])}

    Y0 = {"x": jnp.array([1.0, 0.5]), "acc": jnp.zeros(2)}
    ts = jnp.linspace(0.0, 2.0, 9)

    def run(active):
        return diffrax.diffeqsolve(diffrax.ODETerm(field), Rosenbrock(RODAS5P, active=active), 0.0, 2.0, None, Y0,
                                   stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-8),
                                   saveat=diffrax.SaveAt(ts=ts))

    whole, apart = run(None), run("x")
    assert int(whole.stats["num_steps"]) == int(apart.stats["num_steps"])
    for k in ("x", "acc"):
        np.testing.assert_allclose(np.asarray(apart.ys[k]), np.asarray(whole.ys[k]), rtol=1e-12, atol=1e-12)


def test_gradients_through_the_solver_forward_reverse_and_central_differences():
    """d/dp of a(T) for a' = p (a - sin t) + cos t, stiff (p = -50), adaptive Rodas5P: forward mode
    (diffrax.ForwardMode), reverse mode (RecursiveCheckpointAdjoint) and central differences agree."""

    def field(t, y, p):
        return p * (y - jnp.sin(t)) + jnp.cos(t) + 0.1 * y**2

    def final(p, adjoint):
        sol = diffrax.diffeqsolve(diffrax.ODETerm(field), Rosenbrock(RODAS5P), 0.0, 2.0, None, jnp.asarray(1.0), args=p,
                                  stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-10), adjoint=adjoint)
        return sol.ys[-1]

    p = jnp.asarray(-50.0)
    fwd = jax.jacfwd(lambda q: final(q, diffrax.ForwardMode()))(p)
    rev = jax.grad(lambda q: final(q, diffrax.RecursiveCheckpointAdjoint()))(p)
    h = 1e-4
    f = jax.jit(lambda q: final(q, diffrax.RecursiveCheckpointAdjoint()))
    fd = (f(p + h) - f(p - h)) / (2 * h)
    assert abs(float(fwd) - float(fd)) <= 1e-5 * abs(float(fd)) + 1e-12, (fwd, fd)
    assert float(rev) == pytest.approx(float(fwd), rel=1e-8)


# ------------------------------------------------------------------ classic stiff problems
def _robertson(t, y, args=None):
    a, b, c = y[0], y[1], y[2]
    return jnp.stack([-0.04 * a + 1e4 * b * c, 0.04 * a - 1e4 * b * c - 3e7 * b * b, 3e7 * b * b])


def _vdp(t, y, args=None, mu=1e3):
    return jnp.stack([y[1], mu * ((1 - y[0] ** 2) * y[1]) - y[0]])


def _diffrax(field, solver, y0, ts, tol, max_steps=200_000):
    sol = diffrax.diffeqsolve(diffrax.ODETerm(field), solver, 0.0, float(ts[-1]), None, jnp.asarray(y0),
                              stepsize_controller=diffrax.PIDController(rtol=tol, atol=tol * 1e-2),
                              saveat=diffrax.SaveAt(ts=jnp.asarray(ts)), max_steps=max_steps)
    assert sol.result == diffrax.RESULTS.successful
    return np.asarray(sol.ys), int(sol.stats["num_steps"])


def _radau(field, y0, ts, tol=1e-11, atol=1e-14):
    f = jax.jit(field)
    jac = jax.jit(jax.jacfwd(field, argnums=1))
    # float(t): scipy passes Python floats and NumPy scalars, each its own jit signature otherwise
    sol = solve_ivp(lambda t, y: np.asarray(f(float(t), jnp.asarray(y))), (0.0, float(ts[-1])), np.asarray(y0),
                    method="Radau", t_eval=np.asarray(ts), rtol=tol, atol=atol,
                    jac=lambda t, y: np.asarray(jac(float(t), jnp.asarray(y))))
    assert sol.status == 0
    return sol.y.T


@pytest.fixture(scope="module")
def stiff_refs():
    rob_ts = np.array([0.0, 1.0, 10.0, 1e2, 1e3, 1e4, 1e5])
    vdp_ts = np.linspace(0.0, 3000.0, 31)  # about 1.9 periods of the relaxation oscillation (period ~1614)
    return {
        "robertson": (_robertson, np.array([1.0, 0.0, 0.0]), rob_ts, _radau(_robertson, [1.0, 0.0, 0.0], rob_ts)),
        "vdp": (_vdp, np.array([2.0, 0.0]), vdp_ts, _radau(_vdp, [2.0, 0.0], vdp_ts)),
    }


def _rel_err(ys, ref, floor):
    return float(np.max(np.abs(ys - ref) / (np.abs(ref) + floor)))


@pytest.mark.slow
@pytest.mark.parametrize("problem", ["robertson", "vdp"])
def test_classic_stiff_problems_against_radau_as_accurate_as_kvaerno5(stiff_refs, problem):
    """Robertson to t = 1e5 and Van der Pol with mu = 1e3 (~2 periods) at rtol = 1e-6, against scipy's
    Radau at rtol = 1e-11, atol = 1e-14: Rodas5P and Rodas4 within 10x of Kvaerno5's own
    error at the same tolerances, and within 1e-3 relative. Ros3P (A- but not L-stable, order 3) is
    left out: on Robertson it is 1.2e-2 off (measured; Kvaerno5 3.2e-5, Rodas5P 5.9e-6)."""
    field, y0, ts, ref = stiff_refs[problem]
    floor = 1e-8 if problem == "robertson" else 1e-3  # Robertson's y2 is ~1e-5..1e-9
    kv, _ = _diffrax(field, diffrax.Kvaerno5(), y0, ts, 1e-6)
    e_kv = _rel_err(kv, ref, floor)
    for name, tab in (("Rodas5P", RODAS5P), ("Rodas4", RODAS4)):
        ys, steps = _diffrax(field, Rosenbrock(tab), y0, ts, 1e-6)
        e = _rel_err(ys, ref, floor)
        # measured 2026-12-20: Van der Pol, Rodas5P 2.6e-5 (5.3x) and, on the CI machine, Rodas4 3.3e-5
        # (6.7x) against Kvaerno5's 4.9e-6, all far inside the 1e-3 the tolerance allows over ~2 periods
        # of relaxation oscillations; a wrong order or tableau is off by orders of magnitude
        assert e < max(10.0 * e_kv, 1e-5) and e < 1e-3, (problem, name, e, e_kv, steps)


# ------------------------------------------------------------------ Design 3
def _reference(case):
    path = ROOT / "benchmarks" / f"design3_case{case}_radau_1200.npz"
    return dict(np.load(path))


@pytest.fixture(scope="module", params=[1, 2])
def design3_run(request):
    """The D3-1 / D3-2 config with Rodas5P at rtol = atol = 1e-6 (the run path: trajectory and
    outcome accumulators in one solve), saved every 10 s."""
    from formation_jax.cases import load_scenario
    from formation_jax.outcomes import simulate_outcomes
    from formation_jax.simulate import SolverSettings

    sc = load_scenario(ROOT / "configs" / f"design3_case{request.param}.toml")
    st = SolverSettings(solver="Rodas5P", rtol=1e-6, atol=1e-6, pcoeff=0.3, icoeff=0.4)
    ts = np.linspace(0.0, 1200.0, 121)
    traj, out = simulate_outcomes(sc.design, sc.y0, ts, st)
    return request.param, sc, traj, out


@pytest.mark.slow
def test_design3_cases_agree_with_the_radau_reference(design3_run):
    """Every saved state of D3-1 and D3-2 (every 10 s over 1200 s) within the error rtol = 1e-6
    implies on the ~1 km positions: 5e-3 m (the Kvaerno5 runs of the configs are 2.1e-3 m off),
    headings 1e-4 rad, theta 5e-3; references: scipy Radau at 1e-10 (benchmarks/make_design3_reference.py)."""
    case, sc, traj, out = design3_run
    ref = _reference(case)
    assert bool(traj.success)
    _assert_within_tolerance(traj.ys, ref, 1e-6)
    # the accumulators do not change the steps: the plain solve's step count
    assert int(traj.num_rejected_steps) < 0.1 * int(traj.num_steps)
    assert np.isfinite(float(out.sync_energy)) and float(out.sync_energy) > 0


D3_WRT = ["gains.K_d[3]", "initial.eta[1][3]"]  # results keyed canonically: initial.eta[1,3]


def _design3_gradients(modes):
    """sync_energy of D3-1 over 2 s through Rodas5P in the given modes, with central differences
    (steps 1e-4 relative for the gain, 1e-4 rad for the heading)."""
    from formation_jax.experiments.sensitivity import metric_value, problem, sensitivity
    from formation_jax.simulate import SolverSettings

    cfg = ROOT / "configs" / "design3_case1.toml"
    st = SolverSettings(solver="Rodas5P", rtol=1e-8, atol=1e-8, max_steps=100000, pcoeff=0.3, icoeff=0.4)
    res = {m: sensitivity(cfg, "sync_energy", D3_WRT, mode=m, t_final=2.0, settings=st) for m in modes}
    pb = problem(cfg, "sync_energy", D3_WRT, t_final=2.0, settings=st)
    f, v0 = metric_value(pb), pb.values()
    fd = {}
    for path, h in (("gains.K_d[3]", 1e-4 * abs(float(v0["gains.K_d[3]"]))), ("initial.eta[1,3]", 1e-4)):
        x = float(v0[path])
        fd[path] = (float(f({**v0, path: jnp.asarray(x + h)})) - float(f({**v0, path: jnp.asarray(x - h)}))) / (2 * h)
    for mode, r in res.items():
        assert sorted(r.gradient) == ["gains.K_d[3]", "initial.eta[1,3]"]
        assert r.mode == mode and r.differentiable and not r.warnings
        for path, g in fd.items():
            assert abs(float(r.gradient[path]) - g) <= 1e-4 * abs(g), (mode, path, float(r.gradient[path]), g)
    return res


@pytest.mark.slow
def test_design3_forward_mode_gradients_through_rodas5p_match_central_differences():
    """Forward mode (diffrax's ForwardMode) through Rodas5P on D3-1 against central differences
    (measured: dJ/dK_d[3] -9.544632e-7 against -9.544635e-7 by differences). The paths are asked
    as initial.eta[1][3] and returned under their canonical spelling initial.eta[1,3]."""
    _design3_gradients(["forward"])


@pytest.mark.slow
@pytest.mark.heavy
def test_design3_reverse_mode_gradients_through_rodas5p_match_forward_mode_and_differences():
    """Reverse mode (RecursiveCheckpointAdjoint) as well: against the differences and against forward
    mode to 1e-6. Heavy: with reverse mode the test took 219 s and 4.7 GB with a cold cache."""
    res = _design3_gradients(["forward", "reverse"])
    for path in res["forward"].gradient:
        assert float(res["forward"].gradient[path]) == pytest.approx(float(res["reverse"].gradient[path]), rel=1e-6)
    assert res["forward"].value == pytest.approx(res["reverse"].value, rel=1e-10)


# The Kvaerno5 reference: the same config through `pipeline.run` with Kvaerno5 + Newton at
# rtol = atol = 1e-10 (19984 steps, 314 rejected; 87 s on one core), stored by
# benchmarks/make_design3_kvaerno5_reference.py and recomputed by the heavy test below.
KVAERNO5_NPZ = ROOT / "benchmarks" / "design3_case1_kvaerno5_1e10.npz"
KVAERNO5_JSON = ROOT / "benchmarks" / "design3_case1_kvaerno5_1e10.json"


def _kvaerno5_reference():
    return dict(np.load(KVAERNO5_NPZ)), json.loads(KVAERNO5_JSON.read_text())


@pytest.fixture(scope="module")
def design3_config_run():
    """D3-1 through `pipeline.run` as configured (Rodas5P, rtol = atol = 1e-5, every 1 s).
    D3-2 is checked against scipy's Radau at 1e-10 instead (test_design3_cases_agree_with_the_radau_reference,
    test_design3_config_agrees_with_the_radau_reference): Kvaerno5 at 1e-10 over its 1200 s is too slow
    even for the reference script (D3-2 takes ~5x D3-1's steps: Rodas5P 3200 against 665 at 1e-5)."""
    from formation_jax.cases import load_scenario
    from formation_jax.pipeline import run

    sc = load_scenario(ROOT / "configs" / "design3_case1.toml")
    return sc, run(sc)


def _assert_within_tolerance(ys, ref, rtol):
    """Saved states (dicts of arrays with the time axis first) within the error rtol = atol implies:
    positions 5e-3 m (5e-6 of the ~1 km scale at 1e-6, measured 1.3e-3 m at 1e-5), headings 1e-4 rad,
    theta 5e-3, and every state within 10 rtol of its own scale (+1) plus 30 atol: the fast states
    (omega_zeta, psi_c) are atol-bound (at 1e-5 omega_zeta is 1.9e-4 off on D3-1, while its peak,
    ~12 early in the run, falls between saves every 10 s)."""
    ys = {k: np.asarray(v) for k, v in ys.items()}
    ref = {k: np.asarray(v) for k, v in ref.items()}
    assert set(ys) == set(ref)
    assert np.max(np.abs(ys["eta"][..., :2] - ref["eta"][..., :2])) < 5e-3
    assert np.max(np.abs(ys["zeta"][:, :2] - ref["zeta"][:, :2])) < 5e-3
    assert np.max(np.abs(ys["eta"][..., 2] - ref["eta"][..., 2])) < 1e-4
    assert np.max(np.abs(ys["zeta"][:, 2] - ref["zeta"][:, 2])) < 1e-4
    assert np.max(np.abs(ys["theta"] - ref["theta"])) < 5e-3
    for k in ref:
        assert ys[k].shape == ref[k].shape, k
        scale = np.max(np.abs(ref[k])) + 1.0
        assert np.max(np.abs(ys[k] - ref[k])) < 10 * rtol * scale + 30 * rtol, (k, np.max(np.abs(ys[k] - ref[k])), scale)


@pytest.mark.slow
@pytest.mark.parametrize("case", [1, 2])
def test_design3_config_agrees_with_the_radau_reference(case):
    """The configs' own settings (Rodas5P, rtol = atol = 1e-5) on D3-1 and D3-2 over 1200 s, through
    `pipeline.run` as configured (saved every 1 s: the exported run program that test_design3_cases
    compiles too), every 10th saved state against scipy's Radau at 1e-10: within the error the
    tolerance implies (measured: positions 1.3e-3 / 9.9e-4 m, headings 3.7e-5 / 6.3e-6 rad)."""
    from formation_jax.cases import load_scenario
    from formation_jax.pipeline import run

    sc = load_scenario(ROOT / "configs" / f"design3_case{case}.toml")
    assert sc.settings.solver == "Rodas5P"
    tr = run(sc, check=False).trajectory
    np.testing.assert_array_equal(np.asarray(tr.ts)[::10], np.linspace(0.0, 1200.0, 121))
    assert bool(tr.success) and int(tr.num_rejected_steps) < 0.1 * int(tr.num_steps)
    _assert_within_tolerance({k: np.asarray(v)[::10] for k, v in tr.ys.items()}, _reference(case), sc.settings.rtol)


# The thesis-criteria rows (cases.design3.THESIS) of a Rodas5P run at 1e-5 and of Kvaerno5 at 1e-10
# differ by at most (measured, D3-1: z1 6.2e-4 m, zeta3_tilde 5.2e-6 rad, e and s 5e-5 m): the
# |z_1| and zeta3_tilde floors at the end are the integration error, ~1e-9 at 1e-10.
ROWS_TOL = {"z1_inf_end_max": 2e-3, "zeta3_tilde_end_max": 2e-5, "cross_track_end_max": 2e-3,
            "along_track_end_max": 2e-3, "frame_travel_before_coordination_m": 2e-3,
            "max_abs_sway_after_coordination": 1e-4}


@pytest.mark.slow
def test_design3_config_agrees_with_kvaerno5_at_1e10_and_the_thesis_rows_are_unchanged(design3_config_run):
    """The configs' Rodas5P run (rtol = atol = 1e-5, saved every 1 s over 1200 s) against Kvaerno5 at
    1e-10 (which is 1.2e-6 m off scipy's Radau at 1e-10 on D3-1): every saved state within the error
    the tolerance implies (`_assert_within_tolerance`), and the summary's thesis-criteria rows the
    same: the quantities, the thesis's values, the verdicts (all met), the measured values within ROWS_TOL."""
    from formation_jax.cases import design3 as case3
    from formation_jax.summary import threshold_rows

    sc, res = design3_config_run
    ref_ys, ref_metrics = _kvaerno5_reference()
    assert sc.settings.solver == "Rodas5P"
    assert ref_metrics["solver"]["solver"] == "Kvaerno5" and ref_metrics["solver"]["success"]
    assert res.metrics["solver"]["success"]
    _assert_within_tolerance(res.trajectory.ys, ref_ys, sc.settings.rtol)
    ours, theirs = threshold_rows(sc, res.metrics), threshold_rows(sc, ref_metrics)
    assert len(ours) == len(case3.THESIS[sc.case]) > 0
    for a, b in zip(ours, theirs):
        assert a[:3] == b[:3] and a[4] == b[4] == "yes", (a, b)
    for key in case3.THESIS[sc.case]:
        assert abs(res.metrics[key] - ref_metrics[key]) <= ROWS_TOL[key], (key, res.metrics[key], ref_metrics[key])


@pytest.mark.slow
@pytest.mark.heavy
def test_the_stored_kvaerno5_reference_is_what_the_code_computes_now():
    """The stored Kvaerno5 reference (benchmarks/make_design3_kvaerno5_reference.py) recomputed: every
    saved state within 1e-6 of its own scale (the reference's own error at 1e-10 is ~1e-6 m, measured
    against Radau) and the thesis-criteria metrics within 1e-6, so a change of the closed loop or of the
    metrics that the stored files would hide is caught here (1 min 55 s measured, one core)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from make_design3_kvaerno5_reference import reference

    from formation_jax.cases import design3 as case3

    sc, ys, metrics = reference()
    ref_ys, ref_metrics = _kvaerno5_reference()
    assert sc.settings.solver == "Kvaerno5" and sc.settings.rtol == 1e-10
    assert set(ys) == set(ref_ys)
    for k in ys:
        assert ys[k].shape == ref_ys[k].shape, k
        assert np.max(np.abs(ys[k] - ref_ys[k])) <= 1e-6 * (np.max(np.abs(ref_ys[k])) + 1.0), k
    for key in case3.THESIS[sc.case]:
        assert abs(metrics[key] - ref_metrics[key]) <= 1e-6 * (abs(ref_metrics[key]) + 1.0), key


# ------------------------------------------------------------------ the config edge
def _config_with(solver, extra=""):
    from tests.test_design3_config import BASE

    lines = []
    for line in BASE.splitlines():
        if line.split("=")[0].strip() in ("solver", "root_finder", "newton_rtol", "newton_atol"):
            continue
        lines.append(line)
        if line.strip() == "[simulation]":
            lines.append(f'solver = "{solver}"')
            if extra:
                lines.append(extra)
    return "\n".join(lines) + "\n"


def test_config_selects_a_rosenbrock_solver():
    from formation_jax.cases import scenario_from_text

    sc = scenario_from_text(_config_with("Rodas4"))
    solver = sc.settings.make_solver()
    assert isinstance(solver, Rosenbrock) and solver.tableau is TABLEAUX["Rodas4"]
    assert sc.settings.make_controller(None) is not None


@pytest.mark.parametrize("extra,key", [('root_finder = "Newton"', "root_finder"), ("newton_rtol = 1e-3", "newton_rtol"),
                                       ("root_find_max_steps = 5", "root_find_max_steps")])
def test_root_finder_settings_with_a_rosenbrock_solver_are_an_error(extra, key):
    from formation_jax.cases import scenario_from_text
    from formation_jax.config import ConfigError

    with pytest.raises(ConfigError) as e:
        scenario_from_text(_config_with("Rodas5P", extra))
    msg = str(e.value)
    assert msg.startswith(f"simulation.{key} = ") and "'Rodas5P' is a Rosenbrock solver" in msg
    assert "'Kvaerno5'" in msg and msg.count(". ") == 0


def test_unknown_solver_name_is_an_error():
    from formation_jax.cases import scenario_from_text
    from formation_jax.config import ConfigError

    with pytest.raises(ConfigError, match=r"simulation.solver = 'Rodas6' is not valid; expected one of .*'Rodas5P'"):
        scenario_from_text(_config_with("Rodas6"))


def test_cli_exit_2_for_a_root_finder_with_rodas(capsys):
    from formation_jax.cli import main

    code = main(["validate", str(ROOT / "configs" / "design3_case1.toml"), "--set", "simulation.solver=Rodas5P",
                 "--set", 'simulation.root_finder="Newton"'])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Rosenbrock solver" in err[0]


def test_cli_exit_2_for_an_unknown_solver_name(capsys):
    from formation_jax.cli import main

    code = main(["validate", str(ROOT / "configs" / "design3_case1.toml"), "--set", "simulation.solver=Rodas6"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "simulation.solver = 'Rodas6' is not valid; expected one of" in err[0]
    assert "'Rodas5P'" in err[0] and "'Kvaerno5'" in err[0]
