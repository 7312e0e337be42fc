"""Builders shared by the per-design config builders (formation_jax.cases): vessels,
path, schedules, activations, graph, simulation settings, gains, disturbance."""

from __future__ import annotations

import numpy as np

from .errors import ConfigError
from .matrices import check_hurwitz, check_psd, check_spd
from .numbers import _shape_str, parse_array
from .section import MISSING as _MISSING, Section

def build_vessels(sec: Section, r_default=None):
    """[vessels]: count, and either preset = "waterfall" or [[vessels.model]] tables
    (one for all vessels or one per vessel) with preset or M, D_L, D_u, D_v, D_r."""
    from .. import vessel as vm

    r = sec.number("count", integer=True, lo=1) if r_default is None else r_default
    preset = sec.string("preset", "waterfall", choices=tuple(vm.PRESETS))
    models = sec.sections("model")
    if models and len(models) not in (1, r):
        raise ConfigError(f"{sec.field('model')} has {len(models)} entries; expected 1 (for all vessels) or {r}")
    out = []
    for k in range(r):
        if not models:
            out.append(vm.PRESETS[preset]())
            continue
        m = models[k if len(models) == r else 0]
        base = vm.WATERFALL_MATRICES if m.string("preset", "waterfall", choices=tuple(vm.PRESETS)) else None
        mats = {}
        for name in ("M", "D_L", "D_u", "D_v", "D_r"):
            mats[name] = m.matrix(name, 3, base[name])
        check_spd(mats["M"], m.field("M"), "symmetric positive definite mass")
        for name in ("D_L", "D_u", "D_v", "D_r"):
            if not np.all(np.isfinite(mats[name])):
                raise ConfigError(f"{m.field(name)} has non-finite entries")
        DL = mats["D_L"]
        if np.linalg.eigvalsh(0.5 * (DL + DL.T)).min() <= 0:
            raise ConfigError(f"{m.field('D_L')} is not positive definite; (2.7) needs q^T D q > 0 for every q != 0")
        m.finish()
        out.append(vm.Vessel(**{k2: np.asarray(v) for k2, v in mats.items()}))
    sec.finish()
    return out


def build_path(sec: Section):
    from .. import paths as pm

    kind = sec.string("kind", choices=("ellipse", "circle", "sine", "line"))
    if kind == "ellipse":
        path = pm.Ellipse(
            R1=sec.number("R1", positive=True),
            R2=sec.number("R2", positive=True),
            k=sec.number("k"),
            center=tuple(sec.array("center", (2,), [0.0, 0.0]).tolist()),
        )
    elif kind == "circle":
        path = pm.Circle(R=sec.number("R", positive=True), k=sec.number("k"), center=tuple(sec.array("center", (2,), [0.0, 0.0]).tolist()))
    elif kind == "sine":
        path = pm.SineWave(
            amplitude=sec.number("amplitude"),
            wavelength=sec.number("wavelength", positive=True),
            offset=tuple(sec.array("offset", (2,), [0.0, 0.0]).tolist()),
        )
    else:
        start = sec.array("start", (2,), [0.0, 0.0])
        direction = sec.array("direction", (2,))
        if np.linalg.norm(direction) == 0:
            raise ConfigError(f"{sec.field('direction')} = [0, 0]; a straight line needs a nonzero direction")
        path = pm.StraightLine(start=tuple(start.tolist()), direction=tuple(direction.tolist()))
    if kind in ("ellipse", "circle") and path.k == 0:
        raise ConfigError(f"{sec.field('k')} = 0 makes the path a single point; expected a nonzero k")
    sec.finish()
    try:
        pm.check_regular(path, name=sec.where)
    except pm.PathError as e:
        raise ConfigError(str(e)) from None
    return path


def build_schedule(sec: Section, key: str, shape, steps_key: str, default_order: int, default_bandwidth: float):
    """A signal with an initial value `key` and [[steps_key]] tables (time, value, bandwidth, order)."""
    from .. import schedules as sm

    initial = sec.array(key, shape) if shape else np.asarray(sec.number(key))
    changes = []
    orders = set()
    for st in sec.sections(steps_key):
        t = st.number("time", nonneg=True)
        value = st.array(key, shape) if shape else np.asarray(st.number(key))
        bw = st.number("bandwidth", default_bandwidth, positive=True)
        orders.add(st.number("filter_order", default_order, integer=True, lo=1, hi=4))
        st.finish()
        changes.append((t, value, bw))
    if len(orders) > 1:
        raise ConfigError(f"{sec.field(steps_key)} mixes filter orders {sorted(orders)}; use one order per signal")
    order = orders.pop() if orders else default_order
    return sm.steps(initial, changes, order=order)


def build_activation(value, field: str, allow_floor: bool = True):
    """{kind = "exp", rate = 2.5[, floor = 0]} -> exp(-rate s) (3.64); {kind = "one"} -> 1."""
    from .. import activation as am

    sec = Section(value, field) if isinstance(value, dict) else None
    if sec is None:
        raise ConfigError(f"{field} must be a table such as {{kind = \"exp\", rate = 2.5}} or {{kind = \"one\"}}")
    kind = sec.string("kind", choices=("exp", "one"))
    if kind == "one":
        sec.finish()
        return am.One()
    rate = sec.number("rate", positive=True)
    floor = sec.number("floor", 0.0, lo=0.0, hi=1.0) if allow_floor else 0.0
    if floor >= 1.0:
        raise ConfigError(f"{sec.field('floor')} = {floor} must be < 1 so that the function decreases")
    sec.finish()
    return am.Exponential(rate=rate, floor=floor)


def build_potential(value, field: str):
    """{kind = "quadratic", a, b} (3.62) or {kind = "quartic", a, b, a4, b4} (3.63)."""
    from .. import activation as am

    if not isinstance(value, dict):
        raise ConfigError(f"{field} must be a table such as {{kind = \"quadratic\", a = 3000, b = 6e5}}")
    sec = Section(value, field)
    kind = sec.string("kind", choices=("quadratic", "quartic"))
    a, b = sec.number("a", positive=True), sec.number("b", positive=True)
    if kind == "quartic":
        pot = am.QuarticPotential(a, b, sec.number("a4", positive=True), sec.number("b4", positive=True))
    else:
        pot = am.QuadraticPotential(a, b)
    sec.finish()
    return pot


def build_graph(sec: Section, r: int):
    """[graph]: edges = [[m, n], ...] (1-based, m positive end), leader = j* (1-based)."""
    from ..graph import GraphError, check_assumption1, incidence_matrix

    raw = sec.raw("edges")
    f = sec.field("edges")
    if not isinstance(raw, list) or not all(isinstance(e, list) and len(e) == 2 for e in raw):
        raise ConfigError(f"{f} must be a list of [m, n] vessel pairs, e.g. [[1, 2], [1, 3]]")
    edges = []
    for e in raw:
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in e):
            raise ConfigError(f"{f} entry {e!r} must hold two whole vessel numbers")
        edges.append((e[0], e[1]))
    try:
        check_assumption1(edges, r, field=f)
    except GraphError as err:
        raise ConfigError(str(err)) from None
    leader = sec.raw("leader", 1)
    if not isinstance(leader, int) or isinstance(leader, bool) or not 1 <= leader <= r:
        raise ConfigError(f"{sec.field('leader')} = {leader!r} is not a vessel; expected a number from 1 to {r}")
    sec.finish()
    return incidence_matrix(edges, r), leader - 1


def build_simulation(sec: Section, default_solver: str):
    """[simulation]: t_final, dt_save, solver, rtol, atol, max_steps, dt0, fixed_step, ..."""
    from ..simulate import IMPLICIT_SOLVERS, ROOT_FINDER_KEYS, ROOT_FINDERS, ROSENBROCK_SOLVERS, SOLVERS, SolverSettings

    t0 = sec.number("t_start", 0.0)
    t1 = sec.number("t_final", positive=True)
    if t1 <= t0:
        raise ConfigError(f"{sec.field('t_final')} = {t1} must be after simulation.t_start = {t0}")
    dt = sec.number("dt_save", 1.0, positive=True)
    n = int(round((t1 - t0) / dt)) + 1
    if n > 2_000_000:
        raise ConfigError(f"{sec.field('dt_save')} = {dt} gives {n} output times; expected at most 2,000,000")
    solver = sec.string("solver", default_solver, choices=SOLVERS)
    if solver in ROSENBROCK_SOLVERS:
        for key in ROOT_FINDER_KEYS:
            if sec.has(key):
                raise ConfigError(
                    f"{sec.field(key)} = {sec.raw(key)!r} is set, but {sec.field('solver')} = {solver!r} is a "
                    f"Rosenbrock solver without a root finder; remove {key} or choose one of "
                    f"{', '.join(repr(s) for s in IMPLICIT_SOLVERS)}")
    kw = dict(
        solver=solver,
        rtol=sec.number("rtol", 1e-8, positive=True),
        atol=sec.number("atol", 1e-8, positive=True),
        max_steps=sec.number("max_steps", 200_000, integer=True, lo=1),
        dt0=sec.number("dt0", None, positive=True) if sec.has("dt0") else None,
        fixed_step=sec.number("fixed_step", None, positive=True) if sec.has("fixed_step") else None,
    )
    for key in ("newton_rtol", "newton_atol", "pcoeff", "icoeff", "dtmax"):
        if sec.has(key):
            kw[key] = sec.number(key, nonneg=True)
    if sec.has("root_finder"):
        kw["root_finder"] = sec.string("root_finder", choices=ROOT_FINDERS)
    if sec.has("root_find_max_steps"):
        kw["root_find_max_steps"] = sec.number("root_find_max_steps", integer=True, lo=1)
    sec.finish()
    ts = np.linspace(t0, t1, n)
    return ts, SolverSettings(**kw)


def gain_matrix(sec: Section, key: str, n: int, kind: str, default=_MISSING):
    """A gain matrix checked as kind in {"spd", "psd", "hurwitz", None}."""
    M = sec.matrix(key, n, default)
    if M is None:
        return None
    if not np.all(np.isfinite(M)):
        raise ConfigError(f"{sec.field(key)} has non-finite entries")
    if kind == "spd":
        check_spd(M, sec.field(key))
    elif kind == "psd":
        check_psd(M, sec.field(key))
    elif kind == "hurwitz":
        check_hurwitz(M, sec.field(key))
    return M


def per_vessel_matrix(sec: Section, key: str, r: int, kind="spd"):
    """A 3x3 gain for every vessel: one matrix/diagonal for all, or a list of r of them."""
    v = sec.raw(key)
    f = sec.field(key)
    from ..gains import per_vessel

    a = parse_array(v, f)
    if a.shape not in ((3,), (3, 3), (r, 3), (r, 3, 3)):
        raise ConfigError(
            f"{f} has shape {_shape_str(a.shape)}; expected a diagonal (3 numbers), a 3x3 matrix, or one of those per vessel ({r} of them)"
        )
    mats = np.array(per_vessel(a, r))
    if kind == "spd":
        one_for_all = a.shape in ((3,), (3, 3))
        for k, M in enumerate(mats[:1] if one_for_all else mats):
            check_spd(M, f if one_for_all else f"{f}[{k + 1}]")
    return mats


def check_lyapunov_pair(A, P, fieldP):
    """P = P^T > 0 with P A + A^T P = -Q, Q > 0 (Sec. 3.2.3.2)."""
    from ..gains import lyapunov_Q

    check_spd(P, fieldP)
    Q = lyapunov_Q(A, P)
    ev = np.linalg.eigvalsh(0.5 * (Q + Q.T))
    if ev.min() <= 0:
        raise ConfigError(
            f"{fieldP}: Q = -(P A + A^T P) has eigenvalue {ev.min():.3g}; expected P with P A + A^T P negative definite"
        )


def block_diagonal_gain(sec: Section, key: str, n_blocks: int, what: str):
    """A PSD weight over n_blocks 3-vectors: the 3x3 block L0 (3 numbers or 3x3),
    repeated as diag(L0, ..., L0), or the full (3n)x(3n) matrix (or its diagonal)."""
    f = sec.field(key)
    from ..gains import block_diagonal, matrix

    a = parse_array(sec.raw(key), f)
    n = 3 * n_blocks
    if a.shape in ((3,), (3, 3), (n,), (n, n)):
        check_psd(matrix(a), f)  # the block L0, or the full matrix
        return block_diagonal(a, n_blocks)
    raise ConfigError(
        f"{f} has shape {_shape_str(a.shape)}; expected the 3x3 block L0 (3 numbers or 3x3) "
        f"repeated for each of the {n_blocks} {what}, or the full {n}x{n} matrix"
    )


def report_options(sec: Section | None, defaults: dict) -> dict:
    """[report]: edge options of the metrics (thresholds, windows), each optional.
    Every design has `safety_distance` (m, default 10): the collision flag of the
    safety metrics (metrics.summarize)."""
    defaults = {"safety_distance": 10.0, **defaults}
    out = dict(defaults)
    if sec is None:
        return out
    for key, value in defaults.items():
        if isinstance(value, (list, tuple)):
            out[key] = sec.array(key, (len(value),), list(value)).tolist()
        elif key.endswith("threshold"):
            out[key] = sec.number(key, value, positive=True)
        else:
            out[key] = sec.number(key, value, nonneg=True)
    sec.finish()
    return out


def build_disturbance(sec: Section | None) -> np.ndarray:
    """[disturbance]: b = (b_N, b_E, b_psi), the constant Earth-frame disturbance of (2.9); default 0."""
    if sec is None:
        return np.zeros(3)
    b = sec.array("b", (3,))
    sec.finish()
    return b
