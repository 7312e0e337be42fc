"""Ahead-of-time solves: the traced and lowered solve of a scenario, kept on disk.

A single run's start-up is dominated by work that does not depend on the
numbers of the scenario: tracing the closed loop through diffrax (the nested
jvp/jacfwd of the designs), lowering it to StableHLO, and XLA's compilation.
JAX's persistent compilation cache saves the last step only, and only for
executables without host callbacks. This module saves the first two as well:

    solve_and_signals(design, y0, ts, settings) -> (Trajectory, signals)

exports (jax.export) the function "solve, then every diagnostic signal at the
saved times" for the scenario's *structure* (the design's pytree structure and
static fields, the shapes and dtypes of its leaves, the solver settings), and
writes the serialized artifact to the cache folder. A later process with a
scenario of the same structure -- any gains, initial state, fault times --
deserializes it (milliseconds), and its XLA compilation is a hit in the
persistent compilation cache. The numbers are inputs, never compiled in.

The key also holds the versions of jax, jaxlib, diffrax, equinox, optimistix
and lineax and a hash of formation_jax's own source files, so an artifact is
never used by other code than the one that made it. Exporting needs a solve
without host callbacks: formation_jax sets EQX_ON_ERROR=nan (see __init__),
and a run with a progress bar (a callback) takes the ordinary jit path.
A study's single-device block (experiments/batch.py, `_block_exported`) is exported
the same way, keyed also by the constants it compiles in.
The folder is `$FORMATION_JAX_CACHE/exported` (default
~/.cache/formation_jax/jax/exported); delete it to start afresh.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from importlib import metadata
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from .closed_loop import Observation
from .outcomes import Outcomes, observed_run
from .simulate import SolverSettings, Trajectory

_VERSIONED = ("jax", "jaxlib", "diffrax", "equinox", "optimistix", "lineax")


def cache_root() -> Path:
    return Path(os.environ.get("FORMATION_JAX_CACHE", str(Path.home() / ".cache" / "formation_jax" / "jax")))


@lru_cache(maxsize=1)
def _code_identity() -> str:
    """Versions of the numerical stack and a hash of this package's source."""
    h = hashlib.sha256()
    for name in _VERSIONED:
        try:
            h.update(f"{name}={metadata.version(name)};".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{name}=?;".encode())
    pkg = Path(__file__).resolve().parent
    for f in sorted(pkg.rglob("*.py")):
        h.update(str(f.relative_to(pkg)).encode())
        h.update(f.read_bytes())
    h.update(str(jax.config.jax_enable_x64).encode())
    h.update(os.environ.get("EQX_ON_ERROR", "raise").encode())
    return h.hexdigest()


def structure_key(name: str, treedef, leaves, settings: SolverSettings, extra: str = "") -> str:
    """The cache key of what `name` computes for one structure: this package's source and
    numerical stack (`_code_identity`), the pytree structure with its static fields, the
    leaves' shapes and dtypes, the solver settings and `extra`; never the values."""
    h = hashlib.sha256(_code_identity().encode())
    h.update(name.encode())
    h.update(extra.encode())
    h.update(str(treedef).encode())
    for x in leaves:
        h.update(f"{x.shape}{x.dtype};".encode())
    h.update(repr(settings).encode())
    return h.hexdigest()[:32]


def _solve_and_signals(design, y0, ts, settings):
    # implicit solvers too: their Newton iteration runs on the closed loop's state alone
    # (outcomes.StatesApart), so the outcome integrals leave the steps unchanged
    traj, outcomes, sig, obs = observed_run(design, y0, ts, settings)
    # plain dicts and tuples only: the exported function's output tree must serialize (the
    # trajectory without diffrax's result item, whose code it keeps, and the wall time)
    trajectory = {k: v for k, v in _fields(traj).items() if k not in ("result", "wall_time")}
    return {"trajectory": trajectory, "signals": sig, "observations": _fields(obs), "outcomes": _fields(outcomes)}


def _fields(module) -> dict:
    return {f.name: getattr(module, f.name) for f in dataclasses.fields(module)}


@dataclass
class Solved:
    """A solve with its diagnostic signals, closed_loop.Observation series and outcomes."""

    trajectory: Trajectory
    signals: dict
    observations: Observation
    outcomes: Outcomes
    from_cache: bool


def write_atomic(path: Path, data: bytes):
    """A cache file written whole (a temporary file beside it, then renamed over it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name, dir=path.parent)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def exported(name, fn, static, leaves, treedef, settings, folder: Path | None = None, key: str = ""):
    """The jax.export.Exported of `fn(*args, settings)` (which must return dicts, tuples
    and arrays only), args = eqx.combine(unflatten(treedef, leaves), static) -- for `run`,
    (design, y0, ts) -- for this structure: from the cache folder if present, else traced,
    exported and written there. `key`: whatever else `fn` compiles in (a study block's
    shared constants, by digest; `experiments.batch`). Returns (exported, from_cache)."""
    if jax.tree_util.tree_leaves(static):
        raise ValueError("exported: the static part must be structure only (every leaf an array)")
    folder = (folder or cache_root()) / "exported"
    key = structure_key(name, treedef, leaves, settings, key)
    path = folder / f"{name}-{key}.bin"
    if path in _LOADED:
        return _LOADED[path], True
    if path.is_file():
        try:
            _LOADED[path] = jax.export.deserialize(bytearray(path.read_bytes()))
            return _LOADED[path], True
        except Exception:  # noqa: BLE001 - a damaged or foreign artifact is rebuilt, never trusted
            path.unlink(missing_ok=True)

    def flat(*xs):
        return fn(*eqx.combine(jax.tree_util.tree_unflatten(treedef, xs), static), settings)

    specs = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves]
    exp = jax.export.export(jax.jit(flat))(*specs)
    write_atomic(path, bytes(exp.serialize()))
    _LOADED[path] = exp
    return exp, False


# Artifacts this process has loaded or made, by path: a second run of the same structure in
# one process (a study's K worst runs, `reproduce` over configs of one structure) calls the
# same Exported, whose compiled executable JAX keeps, instead of deserializing it again and
# loading XLA's executable from the persistent cache once more.
_LOADED: dict = {}


def solve_and_signals(design, y0, ts, settings: SolverSettings = SolverSettings(), folder: Path | None = None) -> Solved:
    """`outcomes.simulate_outcomes` (the trajectory and the outcome metrics of one solve),
    `simulate.signals` and `simulate.observations` in one exported, disk-cached
    computation (see the module docstring)."""
    import time

    ts = np.asarray(ts, dtype=float)
    dyn, static = eqx.partition((design, y0, ts), eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dyn)
    leaves = [jax.device_put(x) for x in leaves]  # jnp.asarray of a NumPy array compiles a copy per shape
    exp, hit = exported("run", _solve_and_signals, static, leaves, treedef, settings, folder)
    start = time.perf_counter()
    out = exp.call(*leaves)
    jax.block_until_ready(out)
    wall = time.perf_counter() - start
    traj = Trajectory(**out["trajectory"], wall_time=wall)
    outcomes = Outcomes(**out["outcomes"])
    return Solved(traj, out["signals"], Observation(**out["observations"]), outcomes, hit)
