"""Gain sensitivities by automatic differentiation through the solve (docs/sensitivity.md).

    res = sensitivity("configs/design1_case1.toml", "sync_energy", wrt=["gains.K_d", "initial.eta"])
    res.value, res.gradient["gains.K_d"], res.elasticity, res.mode

The metric is one of `outcomes.NAMES` (accumulated during the solve); `wrt` are
config paths (`parameters.REGISTRY`), each gradient has the shape of its config
field. Modes: "forward" (jax.jacfwd with diffrax.ForwardMode: one tangent per
scalar parameter, cheapest for few), "reverse" (jax.grad with diffrax's
RecursiveCheckpointAdjoint: one adjoint sweep whatever the number of parameters),
"auto" = forward when the parameters have at most FORWARD_MAX_SCALARS scalars.

With n > 0 the metric and its gradient are evaluated over n scenarios whose
initial states are perturbed (experiments.batch.perturb_initial_states),
through `map_scenarios` (vmap), and the result carries the distribution of
every gradient entry across them (mean, std, quantiles); `value` and
`gradient` are then the batch means (the expected metric and its gradient).

The gradient remedy (docs/sensitivity.md): the damping |u|, |v|, |r| of (B.3)
is replaced by sqrt(x^2 + eps^2), eps = ABS_EPS, in the plant and in the
controllers' models alike, for the value and the gradient (they are of the
same function, which finite differences of `metric_value` reproduce); and the slopes
sign_eps(nu) of that smooth |x| are integrated as states inside the step-size
controller's norm (outcomes._solve, kink_eps = eps), so that the steps resolve each
passage of a velocity through zero, which the tangent and adjoint equations need
(without it Design 2's gradients were off by 1e-5..1e-4 and the two modes took different
steps; docs/sensitivity.md, "Design 2"). `problem(..., resolve_kinks=False)` leaves it out.

`tune` minimizes the mean metric over a training batch with optax (Adam) in
the parameters' unconstrained coordinates (parameters.to_free), and reports it
on a separate held-out batch before and after.

The lower-level `cost_and_gradient` (any cost of a saved trajectory, any leaves
of the design) is kept for Python use.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import outcomes as O
from ..config import ConfigError, parse_array
from ..config.paths import format_index, format_path, lookup, set_path
from ..parameters import apply, from_free, resolve, to_free
from ..pipeline import SolveFailed
from ..closed_loop import evaluate_at
from ..simulate import SolverSettings, solve

if TYPE_CHECKING:
    from ..cases import Scenario
    from ..designs.common import Design

ABS_EPS = 1e-4  # m/s and rad/s: the smooth |x| of the damping (B.3) on the gradient path
# Tolerances of the gradient solves when the caller gives no settings: the config's, tightened
# to at most these (explicit / implicit and Rosenbrock solvers); docs/sensitivity.md, "The gradient remedy".
GRADIENT_RTOL = {"explicit": 1e-10, "implicit": 1e-8}
FORWARD_MAX_SCALARS = 4  # "auto": forward mode up to this many scalar parameters (docs/sensitivity.md)
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
MODES = ("auto", "forward", "reverse")


# ------------------------------------------------------------------ low level (kept)
def integrated_error(name: str):
    """Cost: trapezoidal integral over the saved times of |signal|^2 (e.g. "z", "q")."""

    def cost(design, traj):
        sig = evaluate_at(design, traj.ts, traj.ys)[name]
        e2 = jnp.sum(sig.reshape(sig.shape[0], -1) ** 2, axis=1)
        return jnp.trapezoid(e2, traj.ts)

    return cost


def cost_and_gradient(design, y0, ts, settings: SolverSettings, cost, where, mode: str = "reverse"):
    """(J, dJ/dparams) with params = where(design)."""
    params = where(design)

    def J(p, adjoint):
        d = eqx.tree_at(where, design, p)
        return cost(d, solve(d, y0, ts, settings, adjoint=adjoint))

    if mode == "reverse":
        return jax.value_and_grad(lambda p: J(p, None))(params)
    if mode == "forward":
        f = lambda p: J(p, diffrax.ForwardMode())  # noqa: E731
        return f(params), jax.jacfwd(f)(params)
    raise ValueError(f"mode must be 'reverse' or 'forward', got {mode!r}")


def log_sensitivity(params, grads):
    """dJ/dlog(k) = k * dJ/dk, leaf by leaf."""
    return jax.tree_util.tree_map(lambda k, g: k * g, params, grads)


# ------------------------------------------------------------------ problem set-up
@dataclass
class Problem:
    """A metric as a function of config-path parameters on one scenario (smoothed damping)."""

    scenario: Scenario
    metric: str
    params: dict  # path -> Parameter
    ts: np.ndarray
    settings: SolverSettings
    eps: float
    base: Design | None = None  # the design with the smooth damping
    kink_eps: float = 0.0  # > 0: the steps resolve the smooth |nu| (outcomes._solve)

    @property
    def n_scalars(self):
        return sum(p.size for p in self.params.values())

    def values(self):
        return {k: jnp.asarray(p.value, float) for k, p in self.params.items()}


def _load(config):
    from ..cases import Scenario, load_scenario

    return config if isinstance(config, Scenario) else load_scenario(config)


def problem(config, metric, wrt, t_final=None, settings=None, eps=ABS_EPS, resolve_kinks=True) -> Problem:
    """Validate the metric and the paths (ConfigError naming what is valid) and set up."""
    sc = _load(config)
    if metric not in O.NAMES:
        raise ConfigError(f"--metric {metric!r} is not an outcome metric; valid metrics are: {', '.join(O.NAMES)}")
    if not wrt:
        raise ConfigError("--wrt needs at least one config path, e.g. gains.K_d")
    params = {}
    for p in wrt:
        prm = resolve(sc, p)
        if prm.path in params:
            raise ConfigError(f"--wrt {' '.join(wrt)} names {prm.path} twice; give each path once")
        params[prm.path] = prm
    ts = np.asarray(sc.ts, float)
    if t_final is not None:
        if not ts[0] < t_final:
            raise ConfigError(f"t_final = {t_final} must be after the start time {ts[0]:g}")
        dt = ts[1] - ts[0] if ts.size > 1 else 1.0
        ts = np.linspace(ts[0], t_final, int(round((t_final - ts[0]) / dt)) + 1)
    st = gradient_settings(sc.settings) if settings is None else settings
    base = O.smooth_damping(sc.design, eps) if eps > 0 else sc.design
    return Problem(sc, metric, params, ts, st, eps, base, eps if resolve_kinks else 0.0)


def gradient_settings(settings: SolverSettings) -> SolverSettings:
    """The config's solver settings with rtol, atol tightened to GRADIENT_RTOL (and
    max_steps raised by the expected step growth of a 5th-order method)."""
    import dataclasses

    from ..simulate import IMPLICIT_SOLVERS, ROSENBROCK_SOLVERS

    stiff = settings.solver in IMPLICIT_SOLVERS + ROSENBROCK_SOLVERS
    tol = GRADIENT_RTOL["implicit" if stiff else "explicit"]
    rtol, atol = min(settings.rtol, tol), min(settings.atol, tol)
    grow = max(settings.rtol / rtol, 1.0) ** 0.2
    return dataclasses.replace(settings, rtol=rtol, atol=atol, max_steps=int(settings.max_steps * grow) + 1)


def _metric_fn(pb: Problem, adjoint):
    """(values, y0 offset) -> (metric, Outcomes). Pure."""

    def J(values, offset):
        d, y0 = apply(pb.scenario, values, pb.params, design=pb.base)
        if offset is not None:
            y0 = jax.tree_util.tree_map(lambda a, b: a + b, y0, offset)
        out = O.solve_outcomes(d, y0, jnp.asarray(pb.ts), pb.settings, adjoint=adjoint, kink_eps=pb.kink_eps)
        return getattr(out, pb.metric), out

    return J


def choose_mode(mode, n_scalars):
    if mode not in MODES:
        raise ConfigError(f"--mode {mode!r} is not valid; expected one of {', '.join(MODES)}")
    if mode == "auto":
        return "forward" if n_scalars <= FORWARD_MAX_SCALARS else "reverse"
    return mode


def value_and_gradient(pb: Problem, mode: str):
    """(values, offset) -> (metric, gradient dict, Outcomes) in the chosen mode; jit-able."""
    if mode == "forward":
        J = _metric_fn(pb, diffrax.ForwardMode())

        def f(values, offset):
            def both(v):
                val, out = J(v, offset)
                return val, (val, out)

            grad, (val, out) = jax.jacfwd(both, has_aux=True)(values)
            return val, grad, out

        return f
    J = _metric_fn(pb, diffrax.RecursiveCheckpointAdjoint())

    def r(values, offset):
        (val, out), grad = jax.value_and_grad(J, has_aux=True)(values, offset)
        return val, grad, out

    return r


def metric_value(pb: Problem):
    """(values, offset) -> metric, the same function the gradients differentiate (for finite
    differences). The values enter as float64 arrays whatever their Python or NumPy type, so
    that every call compiles the same program: a Python float (weakly typed in JAX) in place
    of one of `pb.values()` would otherwise compile it again (measured: 13-14 s each on D3-1)."""
    J = _metric_fn(pb, None)
    jitted = eqx.filter_jit(lambda values, offset: J(values, offset)[0])

    def value(values, offset=None):
        return jitted({k: jnp.asarray(v, float) for k, v in values.items()}, offset)

    return value


def map_scenarios(fn, offsets):
    """fn(offset) over a batch of initial-state offsets (leading axis N): one vmapped call.
    The one place a batch is formed here, so that a batched engine (experiments.batch,
    chunks, devices) can take it over."""
    return jax.vmap(fn)(offsets)


def initial_offsets(scenario, n, seed, sigma_position=10.0, sigma_heading=0.2):
    """Offsets y0_i - y0 of n scenarios with perturbed positions and headings."""
    from .batch import perturb_initial_states

    y0 = scenario.y0
    ys = perturb_initial_states(y0, n, jax.random.PRNGKey(seed), sigma_position, sigma_heading)
    return {k: ys[k] - jnp.asarray(y0[k])[None] for k in y0}


# ------------------------------------------------------------------ result
@dataclass
class SensitivityResult:
    metric: str
    value: float
    gradient: dict  # path -> np.ndarray (config shape); batch mean with n
    elasticity: dict  # path -> np.ndarray: d ln metric / d ln parameter = x dJ/dx / J
    mode: str
    params: dict  # path -> config value
    n: int = 0
    values: np.ndarray | None = None  # (n,) metric per scenario
    distribution: dict = field(default_factory=dict)  # path -> {"mean", "std", "q05", ...}
    differentiable: bool = True
    warnings: list = field(default_factory=list)
    wall_time_s: float = float("nan")
    eps: float = ABS_EPS
    rtol: float = float("nan")
    atol: float = float("nan")

    def to_json(self) -> dict:
        out = {
            "metric": self.metric,
            "value": self.value,
            "gradient": {k: _listify(v) for k, v in self.gradient.items()},
            "elasticity": {k: _listify(v) for k, v in self.elasticity.items()},
            "mode": self.mode,
            "parameters": {k: _listify(v) for k, v in self.params.items()},
            "differentiable": self.differentiable,
            "warnings": list(self.warnings),
            "abs_eps": self.eps,
            "rtol": self.rtol,
            "atol": self.atol,
            "n": self.n,
            "wall_time_s": self.wall_time_s,
        }
        if self.n:
            out["values"] = _listify(self.values)
            out["distribution"] = {k: {s: _listify(a) for s, a in d.items()} for k, d in self.distribution.items()}
        return out

    def rows(self):
        """(path, index, value, gradient, elasticity[, mean, std, q05, q50, q95]) per scalar entry."""
        out = []
        for path, g in self.gradient.items():
            x = np.asarray(self.params[path])
            for idx in np.ndindex(*g.shape) if g.ndim else [()]:
                row = {
                    "path": path,
                    "index": format_index(idx),
                    "value": float(x[idx]),
                    "gradient": float(g[idx]),
                    "elasticity": float(self.elasticity[path][idx]),
                }
                if self.n:
                    d = self.distribution[path]
                    row.update({s: float(np.asarray(d[s])[idx]) for s in ("std", "q05", "q50", "q95")})
                out.append(row)
        return out


def _listify(v):
    a = np.asarray(v)
    return a.tolist() if a.ndim else float(a)


def _warnings(pb: Problem, hard_limit_any: bool):
    """(warnings, differentiable): differentiable is False where a hard switch makes the
    metric non-differentiable in the parameters; other warnings only qualify accuracy."""
    w = []
    nondiff = hard_limit_any
    if hard_limit_any:
        kinds = [format_path(("faults", k)) for k, f in enumerate(pb.base.faults.items) if f.is_limit and not f.smooth]
        w.append(
            f"{pb.metric} is not differentiable here: the hard limit {', '.join(kinds)} binds during the run, so the "
            "gradient ignores the switch; set smooth = true (and a sharpness) in that [[faults]] table"
        )
    for path, p in pb.params.items():
        if p.note and path.rsplit(".", 1)[-1] in ("start", "end", "sharpness"):
            w.append(f"d {pb.metric} / d {path}: {p.note}; the fault's switch time enters only through the smooth variant "
                     "(set smooth = true in that [[faults]] table)")
            nondiff = True
    if pb.metric == "peak_formation_error_smooth":
        first = [f for f in pb.base.faults.items if not f.smooth]
        if first:
            w.append("peak_formation_error_smooth: the window after the first fault is a hard step (a hard fault); "
                     "its start time is not differentiable")
            nondiff = True
    return w, not nondiff


def sensitivity(config, metric, wrt, mode="auto", n=0, seed=0, t_final=None, settings=None, eps=ABS_EPS):
    """SensitivityResult of `metric` with respect to the config paths `wrt` (module docstring)."""
    pb = problem(config, metric, wrt, t_final, settings, eps)
    mode = choose_mode(mode, pb.n_scalars)
    vg = value_and_gradient(pb, mode)
    values = pb.values()
    start = time.perf_counter()
    if n and n > 0:
        offsets = initial_offsets(pb.scenario, int(n), seed)
        run = eqx.filter_jit(lambda v, offs: map_scenarios(lambda o: vg(v, o), offs))
        val, grad, out = run(values, offsets)
    else:
        val, grad, out = eqx.filter_jit(vg)(values, None)
    jax.block_until_ready(val)
    wall = time.perf_counter() - start
    val = np.asarray(val)
    grad = {k: np.asarray(g) for k, g in grad.items()}
    ok = np.asarray(out.success)
    if not np.all(ok):
        bad = int(np.sum(~ok)) if ok.ndim else 1
        raise SolveFailedError(
            f"{bad} of {max(int(n or 0), 1)} solve(s) failed (max_steps or a non-finite state); "
            "raise simulation.max_steps or loosen the tolerances"
        )
    warns, differentiable = _warnings(pb, bool(np.any(np.asarray(out.hard_limit_active))))
    res = SensitivityResult(metric, 0.0, {}, {}, mode, {k: p.value for k, p in pb.params.items()},
                            wall_time_s=wall, eps=eps, warnings=warns, differentiable=differentiable,
                            rtol=pb.settings.rtol, atol=pb.settings.atol)
    if n and n > 0:
        res.n = int(n)
        res.values = val
        res.value = float(np.mean(val))
        res.gradient = {k: g.mean(axis=0) for k, g in grad.items()}
        res.distribution = {k: _distribution(g) for k, g in grad.items()}
    else:
        res.value = float(val)
        res.gradient = grad
    res.elasticity = {k: _elasticity(pb.params[k].value, g, res.value) for k, g in res.gradient.items()}
    return res


class SolveFailedError(SolveFailed):
    """A solve of the sensitivity or tuning batch failed (a pipeline.SolveFailed: exit code 1 on the CLI)."""


def _distribution(g):
    out = {"mean": g.mean(axis=0), "std": g.std(axis=0, ddof=1) if g.shape[0] > 1 else np.zeros(g.shape[1:])}
    for q in QUANTILES:
        out[f"q{int(round(q * 100)):02d}"] = np.quantile(g, q, axis=0)
    return out


def _elasticity(x, g, J):
    """d ln J / d ln x = x dJ/dx / J, entry by entry (0 where x = 0)."""
    return np.asarray(x, float) * np.asarray(g) / J if J != 0 else np.full(np.shape(g), np.nan)


# ------------------------------------------------------------------ tuning
@dataclass
class TuneResult:
    metric: str
    initial: dict  # path -> config value
    tuned: dict  # path -> config value
    train_before: float
    train_after: float
    heldout_before: float
    heldout_after: float
    history: list  # training mean metric per step
    mode: str
    n_train: int
    n_heldout: int
    steps: int
    learning_rate: float
    wall_time_s: float

    def to_json(self):
        return {
            "metric": self.metric,
            "initial": {k: _listify(v) for k, v in self.initial.items()},
            "tuned": {k: _listify(v) for k, v in self.tuned.items()},
            "train_before": self.train_before,
            "train_after": self.train_after,
            "heldout_before": self.heldout_before,
            "heldout_after": self.heldout_after,
            "heldout_change_relative": (self.heldout_after - self.heldout_before) / self.heldout_before,
            "history": self.history,
            "mode": self.mode,
            "n_train": self.n_train,
            "n_heldout": self.n_heldout,
            "steps": self.steps,
            "learning_rate": self.learning_rate,
            "wall_time_s": self.wall_time_s,
        }


def tune(config, metric, wrt, n=4, n_heldout=None, steps=20, learning_rate=0.05, mode="auto", seed=0,
         t_final=None, settings=None, eps=ABS_EPS, log=None) -> TuneResult:
    """Minimize the mean metric over a training batch of n scenarios (seed) by Adam on the
    unconstrained coordinates (parameters.to_free); evaluate the held-out batch (seed + 1,
    n_heldout scenarios, default n) before and after. Keeps the best training iterate."""
    import optax

    pb = problem(config, metric, wrt, t_final, settings, eps)
    if not (isinstance(learning_rate, (int, float)) and math.isfinite(learning_rate) and learning_rate > 0):
        raise ConfigError(f"--lr = {learning_rate!r} must be a positive finite learning rate, e.g. 0.05")
    if steps < 1:
        raise ConfigError(f"--steps = {steps} must be at least 1")
    if n < 1:
        raise ConfigError(f"--n = {n} must be at least 1 for tuning (the training batch)")
    n_heldout = n if n_heldout is None else n_heldout
    mode = choose_mode(mode, pb.n_scalars)
    shapes = {k: p.shape for k, p in pb.params.items()}
    kinds = {k: p.kind for k, p in pb.params.items()}
    theta0 = {k: jnp.asarray(to_free(p.kind, p.value, k)) for k, p in pb.params.items()}

    def to_values(theta):
        return {k: from_free(kinds[k], theta[k], shapes[k]) for k in theta}

    train = initial_offsets(pb.scenario, n, seed)
    held = initial_offsets(pb.scenario, n_heldout, seed + 1)
    vg = value_and_gradient(pb, mode)
    J = _metric_fn(pb, None)

    Jr = _metric_fn(pb, diffrax.RecursiveCheckpointAdjoint())

    @eqx.filter_jit
    def batch_loss_grad(theta, offs):
        """(mean metric, its gradient in the free coordinates, success per scenario)."""
        if mode == "forward":
            vals, pull = jax.vjp(to_values, theta)
            v, g, out = map_scenarios(lambda o: vg(vals, o), offs)
            gm = jax.tree_util.tree_map(lambda a: jnp.mean(a, axis=0), g)
            return jnp.mean(v), pull(gm)[0], out.success  # chain rule: J_values^T mean(dJ/dvalues)

        def loss(th):
            vals = to_values(th)
            v, out = map_scenarios(lambda o: Jr(vals, o), offs)
            return jnp.mean(v), out.success

        (v, ok), g = jax.value_and_grad(loss, has_aux=True)(theta)
        return v, g, ok

    @eqx.filter_jit
    def batch_value(theta, offs):
        vals = to_values(theta)
        v, out = map_scenarios(lambda o: J(vals, o), offs)
        return jnp.mean(v), out.success

    start = time.perf_counter()
    held_before, ok_h = batch_value(theta0, held)
    opt = optax.adam(learning_rate)
    state = opt.init(theta0)
    theta, best, best_theta, history = theta0, np.inf, theta0, []
    for k in range(steps):
        v, g, ok = batch_loss_grad(theta, train)
        v = float(v)
        if not bool(np.all(np.asarray(ok))) or not np.isfinite(v):
            if log:
                log(f"step {k}: a training solve failed; stopping at the best iterate so far")
            break
        history.append(v)
        if v < best:
            best, best_theta = v, theta
        if log:
            log(f"step {k:3d}: mean {metric} over the training batch = {v:.6g}")
        updates, state = opt.update(g, state, theta)
        theta = optax.apply_updates(theta, updates)
    # the last update has not been evaluated on the training batch: do so before choosing the best
    v_last, ok = batch_value(theta, train)
    if bool(np.all(np.asarray(ok))) and float(v_last) < best:
        best, best_theta = float(v_last), theta
        history.append(float(v_last))
    held_after, ok_a = batch_value(best_theta, held)
    if not (bool(np.all(np.asarray(ok_h))) and bool(np.all(np.asarray(ok_a)))):
        raise SolveFailedError("a held-out solve failed; raise simulation.max_steps or loosen the tolerances")
    wall = time.perf_counter() - start
    tuned = {k: np.asarray(v) for k, v in to_values(best_theta).items()}
    return TuneResult(
        metric=metric,
        initial={k: p.value for k, p in pb.params.items()},
        tuned=tuned,
        train_before=history[0] if history else float("nan"),
        train_after=best,
        heldout_before=float(held_before),
        heldout_after=float(held_after),
        history=history,
        mode=mode,
        n_train=n,
        n_heldout=n_heldout,
        steps=steps,
        learning_rate=learning_rate,
        wall_time_s=wall,
    )


def tuned_config(scenario, tuned: dict) -> dict:
    """The scenario's config with the tuned values written at their paths; where A (A1)
    is tuned and the config gives P (P1), P is re-solved from the Lyapunov equation with
    the config's Q, so the written config passes `validate`."""
    from ..gains import lyapunov_Q, lyapunov_solve, matrix, per_vessel

    cfg = copy.deepcopy(scenario.config)
    for path, v in tuned.items():
        cfg = set_path(cfg, path, np.asarray(v).tolist())
    d = scenario.design.guidance if scenario.design_name == "design2" else scenario.design
    for A_key, P_key in (("A", "P"), ("A1", "P1")):
        P_raw = lookup(cfg, ("gains", P_key))
        if f"gains.{A_key}" in tuned and P_raw is not None:
            A0, P0 = np.asarray(getattr(d, A_key)), np.asarray(getattr(d, P_key))
            Q0 = lyapunov_Q(A0, P0)
            v = jnp.asarray(tuned[f"gains.{A_key}"])
            A = per_vessel(v, A0.shape[0]) if A0.ndim == 3 else matrix(v)
            P = np.asarray(lyapunov_solve(A, jnp.asarray(Q0)))
            cfg = set_path(cfg, ("gains", P_key), _as_written(P, np.shape(parse_array(P_raw, f"gains.{P_key}"))))
    return cfg


def _as_written(P, shape):
    """A solved P (3, 3) or (r, 3, 3) in the form the config wrote it: a diagonal where it
    was one and P is diagonal, one matrix for all vessels where they are equal."""
    if P.ndim == 3 and np.all(P == P[:1]) and len(shape) < 3:
        P = P[0]
    diagonal = np.all(P == (np.diag(np.diag(P)) if P.ndim == 2 else np.einsum("rii->ri", P)[..., None] * np.eye(3)))
    if diagonal and len(shape) == 1 and P.ndim == 2:
        return np.diag(P).tolist()
    if diagonal and len(shape) == 2 and P.ndim == 3:
        return np.einsum("rii->ri", P).tolist()
    return P.tolist()
