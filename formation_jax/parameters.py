"""Parameters addressed by their config path (docs/sensitivity.md, "Parameters").

    p = resolve(scenario, "gains.K_d")        # Parameter: its config value, shape, parameterization
    design, y0 = apply(scenario, {p.path: v})  # a traced value of the config field's shape written back

One registry (`REGISTRY`) maps a config path of each design to
- how to read it: the value as the config writes it (e.g. K_d = [a, b, c], shape (3,)),
  from the Scenario's config text, or the built default where the config omits it;
- how to write a (traced) value of that shape into the design / initial state, the way
  the config builder does it (a diagonal becomes a per-vessel (r, 3, 3) gain; A with P
  from the Lyapunov equation solved in JAX; ...);
- its parameterization for gradient steps (`to_free` / `from_free`), under which every
  step keeps the gain valid:

    log            positive scalars and vectors (potential a, b; rates; U_d; u_max; tau_max; ...)
    log-diagonal   SPD gains written as a diagonal (K_d, Gamma, A_zeta, Q, L1/L blocks)
    cholesky       SPD gains written as a full matrix: M = C C^T, C lower triangular, log diagonal
    hurwitz        A written as a diagonal: A = -exp(theta);  as a full matrix: A = S - C C^T,
                   S skew, C as above (symmetric part negative definite, so A is Hurwitz);
                   P is re-solved from P A + A^T P = -Q (Q of the config, or -(P A + A^T P) of
                   the config's P and A) by `gains.lyapunov_solve`, so the pair stays valid
    identity       initial states, fault times, the disturbance

The gradient of a metric with respect to a path has the shape of the config field.
"""

from __future__ import annotations

import math
import dataclasses
from dataclasses import dataclass
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .config import ConfigError, parse_array
from .config.paths import check_path, format_path, lookup, split_indices
from .gains import block_diagonal, is_full, lyapunov_Q, lyapunov_solve, matrix, per_vessel


# ------------------------------------------------------------ parameterizations
def _tril_free(M):
    C = np.linalg.cholesky(M)
    C[np.diag_indices_from(C)] = np.log(np.diag(C))
    return C[np.tril_indices_from(C)]


def _tril_matrix(theta, n):
    C = jnp.zeros((n, n), theta.dtype).at[jnp.tril_indices(n)].set(theta)
    d = jnp.diag_indices(n)
    return C.at[d].set(jnp.exp(C[d]))


def _spd_from_free(theta, shape):
    n = shape[-1]
    if len(shape) == 2:
        C = _tril_matrix(theta, n)
        return C @ C.T
    return jax.vmap(lambda t: _spd_from_free(t, shape[1:]))(theta)


def _hurwitz_to_free(A, field):
    if A.ndim == 3:
        return np.stack([_hurwitz_to_free(a, field) for a in A])
    S = 0.5 * (A - A.T)
    N = -0.5 * (A + A.T)
    if np.linalg.eigvalsh(N).min() <= 0:
        raise ConfigError(
            f"{field}: a full Hurwitz gain is tuned as A = S - C C^T, which needs the symmetric part of A "
            "negative definite; write A as a diagonal or a matrix whose symmetric part is negative definite"
        )
    iu = np.triu_indices(A.shape[0], 1)
    return np.concatenate([S[iu], _tril_free(N)])


def _hurwitz_from_free(theta, shape):
    n = shape[-1]
    if len(shape) == 3:
        return jax.vmap(lambda t: _hurwitz_from_free(t, shape[1:]))(theta)
    k = n * (n - 1) // 2
    iu = jnp.triu_indices(n, 1)
    S = jnp.zeros((n, n), theta.dtype).at[iu].set(theta[:k])
    C = _tril_matrix(theta[k:], n)
    return S - S.T - C @ C.T


def to_free(kind, value, field):
    """The unconstrained coordinates of a config value under its parameterization."""
    v = np.asarray(value, float)
    if kind == "identity":
        return v
    if kind in ("log", "log-diagonal"):
        if np.any(v <= 0):
            raise ConfigError(f"{field} = {v.tolist()} must be positive to be tuned (log parameterization)")
        return np.log(v)
    if kind == "cholesky":
        return _tril_free(v) if v.ndim == 2 else np.stack([_tril_free(m) for m in v])
    if kind == "hurwitz":
        if not is_full(v.shape):  # diagonal(s)
            if np.any(v >= 0):
                raise ConfigError(f"{field} = {v.tolist()} must be negative to be a Hurwitz diagonal")
            return np.log(-v)
        return _hurwitz_to_free(v, field)
    raise ValueError(kind)


def from_free(kind, theta, shape):
    """The config value (of `shape`) from its unconstrained coordinates; differentiable."""
    if kind == "identity":
        return theta
    if kind in ("log", "log-diagonal"):
        return jnp.exp(theta)
    if kind == "cholesky":
        return _spd_from_free(theta, shape)
    if kind == "hurwitz":
        if not is_full(shape):
            return -jnp.exp(theta)
        return _hurwitz_from_free(theta, shape)
    raise ValueError(kind)


def _gain_kind(shape):
    """log-diagonal for diagonals, cholesky for full matrices."""
    return "cholesky" if is_full(shape) else "log-diagonal"


@dataclass(frozen=True)
class Parameter:
    """A config field as a parameter: path, value (as the config writes it), kind, writer."""

    path: str
    value: np.ndarray
    kind: str
    write: Callable  # (design, y0, v) -> (design, y0)
    note: str = ""

    @property
    def shape(self):
        return self.value.shape

    @property
    def size(self):
        return int(self.value.size)


# ------------------------------------------------------------ the registry
def _guid(d):
    """The group-agreement part that holds the guidance gains (Design 2: its virtual vessels)."""
    return d.guidance if d.name == "design2" else d


def _leaf(where):
    def write(d, y0, v):
        return eqx.tree_at(where, d, jnp.asarray(v, float)), y0

    return write


def _matrix_leaf(where):
    def write(d, y0, v):
        return eqx.tree_at(where, d, matrix(jnp.asarray(v, float))), y0

    return write


def _per_vessel(where):
    def write(d, y0, v):
        old = where(d)
        return eqx.tree_at(where, d, per_vessel(jnp.asarray(v, float), old.shape[0])), y0

    return write


def _block_gain(where):
    def write(d, y0, v):
        old = where(d)
        return eqx.tree_at(where, d, block_diagonal(jnp.asarray(v, float), old.shape[0] // 3)), y0

    return write


def _hurwitz(whereA, whereP, vessel_wise):
    """Write A; P re-solved from the Lyapunov equation with the scenario's Q held fixed."""

    def write(d, y0, v):
        A0, P0 = whereA(d), whereP(d)
        Q0 = lyapunov_Q(A0, P0)
        v = jnp.asarray(v, float)
        A = per_vessel(v, A0.shape[0]) if vessel_wise else matrix(v)
        return eqx.tree_at(lambda x: (whereA(x), whereP(x)), d, (A, lyapunov_solve(A, Q0))), y0

    return write


def _lyapunov_Q(whereA, whereP, vessel_wise):
    def write(d, y0, v):
        A = whereA(d)
        v = jnp.asarray(v, float)
        Q = per_vessel(v, A.shape[0]) if vessel_wise else matrix(v)
        return eqx.tree_at(whereP, d, lyapunov_solve(A, Q)), y0

    return write


def _schedule_initial(where):
    """The initial level of a stepped signal; the later levels (the [[steps]] values) stay."""

    def write(d, y0, v):
        s = where(d)
        v = jnp.asarray(v, float)
        deltas = jnp.asarray(s.deltas)  # NumPy when the config built it
        if deltas.shape[0]:
            deltas = deltas.at[0].add(s.initial - v)
        return eqx.tree_at(lambda x: (where(x).initial, where(x).deltas), d, (v, deltas)), y0

    return write


def _state(*keys):
    def write(d, y0, v):
        y = dict(y0)
        for k in keys:
            y[k] = jnp.asarray(v, float)
        return d, y

    return write


def _fault_field(k, name):
    def where(d):
        return getattr(d.faults.items[k], name)

    def write(d, y0, v):
        old = where(d)
        v = jnp.broadcast_to(jnp.asarray(v, float), jnp.shape(old))
        return eqx.tree_at(where, d, v), y0

    return write


_POS = "log"
_ID = "identity"


def _registry_entries(design_name):
    """{path: (kind or None for 'from the config shape', writer factory)} of one design."""
    g = _guid
    common = {
        "gains.potential.a": (_POS, _leaf(lambda d: g(d).potential.a)),
        "gains.potential.b": (_POS, _leaf(lambda d: g(d).potential.b)),
        "gains.potential.a4": (_POS, _leaf(lambda d: g(d).potential.a4)),
        "gains.potential.b4": (_POS, _leaf(lambda d: g(d).potential.b4)),
        "gains.sigma1.rate": (_POS, _leaf(lambda d: g(d).sigma1.rate)),
        "gains.sigma2.rate": (_POS, _leaf(lambda d: g(d).sigma2.rate)),
        "gains.A": ("hurwitz", _hurwitz(lambda d: g(d).A, lambda d: g(d).P, False)),
        "gains.Q": ("spd", _lyapunov_Q(lambda d: g(d).A, lambda d: g(d).P, False)),
        "gains.L1": ("spd", _block_gain(lambda d: g(d).L1)),
        "speed.U_d": (_POS, _schedule_initial(lambda d: g(d).speed.U_d)),
        "speed.mu_gain": (_POS, _leaf(lambda d: g(d).speed.mu_gain)),
        "disturbance.b": (_ID, _leaf(lambda d: d.disturbance)),
        "initial.nu": (_ID, None),
        "initial.eta": (_ID, None),
        "initial.theta": (_ID, _state("theta")),
    }
    if design_name == "design1":
        common["gains.K_d"] = ("spd", _per_vessel(lambda d: d.K_d))
    elif design_name == "design2":
        common.update({
            "gains.K_dv": ("spd", _per_vessel(lambda d: d.guidance.K_d)),
            "gains.K_d": ("spd", _per_vessel(lambda d: d.K_d)),
            "gains.Gamma": ("spd", _per_vessel(lambda d: d.Gamma)),
            "gains.Lambda": ("log-diagonal", _per_vessel(lambda d: d.Lambda)),
            "initial.b_hat": (_ID, _state("b_hat")),
        })
    else:
        for k in ("potential.a", "potential.b", "potential.a4", "potential.b4", "A", "Q", "L1", "speed.mu_gain"):
            common.pop("gains." + k if not k.startswith("speed") else k)
        common.update({
            "gains.A1": ("hurwitz", _hurwitz(lambda d: d.A1, lambda d: d.P1, True)),
            "gains.Q1": ("spd", _lyapunov_Q(lambda d: d.A1, lambda d: d.P1, True)),
            "gains.K_d": ("spd", _per_vessel(lambda d: d.K_d)),
            "gains.A_zeta": ("spd", _matrix_leaf(lambda d: d.A_zeta)),
            "gains.L": ("spd", _block_gain(lambda d: d.L)),
            "speed.U_d": (_POS, _schedule_initial(lambda d: d.U_d)),
            "initial.zeta": (_ID, _state("zeta")),
            "initial.omega_zeta": (_ID, _state("omega_zeta")),
        })
        for key in ("mu_theta", "mu_zeta", "rho", "k_zeta3", "Delta"):
            common[f"gains.{key}"] = (_POS, _leaf(lambda d, key=key: getattr(d, key)))
    return common


REGISTRY = {name: _registry_entries(name) for name in ("design1", "design2", "design3")}
FAULT_FIELDS = {"start": _ID, "end": _ID, "u_max": _POS, "band": _POS, "tau_max": _POS, "delta": _ID, "sharpness": _POS}


def fault_parameters(fault) -> list[str]:
    """The differentiable parameters (FAULT_FIELDS) that this fault's kind declares."""
    fields = {f.name for f in dataclasses.fields(fault)}
    return [f for f in FAULT_FIELDS if f in fields]


def known_paths(design_name, n_faults=0):
    paths = sorted(REGISTRY[design_name])
    for k in range(n_faults):
        paths += [format_path(("faults", k, f)) for f in FAULT_FIELDS]
    return paths


def _number_array(raw, field):
    if isinstance(raw, float) and math.isinf(raw):
        return np.asarray(raw)
    if isinstance(raw, str) and raw.strip().lower() in ("inf", "never"):
        return np.asarray(math.inf)
    return parse_array(raw, field)


def _is_matrix_gain(base: Parameter) -> bool:
    """A gain the config writes as the diagonal of one matrix (K_d = [a, b, c], A, L1, ...)."""
    return base.value.ndim == 1 and base.kind in ("log-diagonal", "hurwitz") and base.path.startswith("gains.")


def resolve(scenario, path: str) -> Parameter:
    """The Parameter at a config path of the scenario (formation_jax.config.paths, 1-based);
    a ConfigError naming the valid paths otherwise.

    A path may end in indices into its config field (`initial.eta[1,3]`, `gains.K_d[3]`):
    one entry as a scalar parameter, the other entries held at their config values. On a
    gain written as its diagonal, `gains.K_d[i,j]` is the matrix element ([i,i] the i-th
    diagonal entry), as for --set."""
    if scenario.config:
        check_path(scenario.config, path)  # an unknown path: the sentence --set gets
    key, idx = split_indices(path)
    base = _resolve_field(scenario, key)
    if not idx:
        return base
    text = format_path(key + idx)
    full = np.asarray(base.value, float)
    kind = {"log-diagonal": "log", "cholesky": "identity"}.get(base.kind, base.kind)
    if len(idx) == 2 and _is_matrix_gain(base):
        if idx[0] == idx[1]:
            idx = idx[:1]  # a diagonal entry of the diagonal the config writes
        else:  # an off-diagonal entry: of the full matrix, zeros off the diagonal
            full, kind = np.diag(full), "identity"
    if len(idx) != full.ndim or any(not 0 <= i < n for i, n in zip(idx, full.shape)):
        ranges = ", ".join(f"1 to {n}" for n in full.shape)
        raise ConfigError(
            f"{text} does not exist; {base.path} has shape {tuple(full.shape)}, so an entry takes "
            f"{full.ndim} indices ({ranges})"
        )
    if kind == "hurwitz" and is_full(full.shape):
        kind = "identity"

    def write(d, y0, v, base=base, idx=idx, full=full):
        return base.write(d, y0, jnp.asarray(full).at[idx].set(v))

    return Parameter(text, np.asarray(full[idx]), kind, write, base.note)


def _resolve_field(scenario, key: tuple) -> Parameter:
    name = scenario.design_name
    path = format_path(key)
    cfg = scenario.config
    d, y0 = scenario.design, scenario.y0
    n_faults = len(d.faults.items)
    if len(key) == 3 and key[0] == "faults" and isinstance(key[1], int):
        k, field = key[1], key[2]
        if k >= n_faults or field not in fault_parameters(d.faults.items[k]):
            raise ConfigError(
                f"--wrt {path!r} is not a parameter of this scenario; it has {n_faults} fault(s), whose parameters are "
                f"{', '.join(fault_parameters(d.faults.items[min(k, n_faults - 1)]) if n_faults else []) or 'none'}"
            )
        kind, write = FAULT_FIELDS[field], _fault_field(k, field)
        raw = lookup(cfg, key)
        value = np.asarray(getattr(d.faults.items[k], field), float) if raw is None else _number_array(raw, path)
        if not np.all(np.isfinite(value)):
            raise ConfigError(f"{path} = {value.tolist()} is not finite; only a finite value can be differentiated")
        note = "" if d.faults.items[k].smooth else "hard fault (smooth = false): not differentiable at its switches"
        return Parameter(path, value, kind, write, note)
    entries = REGISTRY[name]
    if path not in entries:
        raise ConfigError(
            f"--wrt {path!r} is not a parameter of {name}; valid paths are: {', '.join(known_paths(name, n_faults))}"
        )
    kind, write = entries[path]
    raw = lookup(cfg, key)
    if path.startswith("initial."):
        state = key[1]
        value = np.asarray(y0[state], float) if raw is None else parse_array(raw, path)
        if write is None:  # eta / nu: Design 2's virtual vessels start on the real ones unless given
            keys = (state,)
            if name == "design2" and lookup(cfg, ("initial", f"{state}_v")) is None:
                keys += (f"{state}_v",)
            write = _state(*keys)
    elif raw is None and path == "disturbance.b":
        value = np.asarray(d.disturbance, float)  # no [disturbance] table: b = 0
    else:
        if raw is None:
            raise ConfigError(f"--wrt {path!r}: the config does not set {path}; write it into the config to differentiate it")
        value = parse_array(raw, path)
    if kind == "spd":
        kind = _gain_kind(value.shape)
    return Parameter(path, value, kind, write)


def apply(scenario, values: dict, params: dict[str, Parameter] | None = None, design=None, y0=None):
    """(design, y0) with every path of `values` (config-shaped, possibly traced) written in."""
    d = scenario.design if design is None else design
    y = scenario.y0 if y0 is None else y0
    for path, v in values.items():
        p = params[path] if params is not None else resolve(scenario, path)
        d, y = p.write(d, y, v)
    return d, y
