"""The batch engine: many scenarios of one design in one compiled solve per block.

    result = solve_batch(base_design, vary, params, y0s, ts, settings, chunk_size=64)

`vary(base_design, p) -> design` builds scenario i from the shared base and its
parameters p = params[i] (any pytree with a leading batch axis: gains, fault
times, disturbances, ...); y0s is the batch of initial states. Scenarios built
one by one (Monte Carlo studies, sweeps) are stacked by `stack_designs` and run
with `vary = combine`.

The batch runs in blocks of `width` scenarios per device (the last block padded
with copies of its last scenario, so one compilation serves them all). With
several local devices a block holds width x devices scenarios and the vmapped
solve runs inside `jax.shard_map`, each device solving its own `width` lanes;
with an implicit solver (whose lineax linear solves reject shard_map's
manual-axis shardings, patrick-kidger/lineax#185) each device gets its own
committed copy of the same block program, dispatched asynchronously.
The lanes of a block are solved one after another (`lanes="map"`, `lax.map`, the
default on the CPU) or side by side (`lanes="vmap"`, the default on other backends).
On the CPU one after another is faster: one scenario's solve loop is small enough for
XLA to compile it into one function (formation_jax/__init__.py, the small-loop
threshold), while a vmapped block's operations are dispatched one by one. The study
commands' solves, measured (benchmarks/RESULTS.md, "Lanes one after another"): Design 1
1.1-1.5x, Design 2 3.5-4x, Design 3 1.2x the scenarios per CPU second of vmap.
A scenario's result depends only on its own inputs, on `lanes` and on `width` (XLA
compiles a block of 1 lane differently from 8 lanes, so the last bits can differ
between widths), never on its neighbours, the block it lands in or the device count:
that is what makes Monte Carlo tables identical across chunk sizes, devices and
processes.

Only per-scenario summaries (pure JAX, computed on the device) come back, not the
full trajectories. A failed scenario (max_steps, non-finite state) is flagged in
`success` with its diffrax result code and its summaries are NaN; the others are
unaffected.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..closed_loop import evaluate_at
from ..simulate import IMPLICIT_SOLVERS, RESULT_NAMES, SolverSettings, solve


# ------------------------------------------------------------------ summaries
def inter_vessel_distances(eta):
    """Distances of every vessel pair (i < j) at every saved time: eta (T, r, 3) -> (T, r(r-1)/2)."""
    from ..closed_loop import pair_distances

    return pair_distances(eta[..., :2])


def inter_vessel_distance_min(eta):
    """Minimum distance between any two vessels over the saved times. eta: (T, r, 3)."""
    return jnp.min(inter_vessel_distances(eta))


def default_summary(design, traj) -> dict:
    """Per-scenario scalars: final and max inf-norm of each of the design's error
    signals (ClassVar `error_signals`), and the minimum inter-vessel distance."""
    sig = evaluate_at(design, traj.ts, traj.ys)
    out = {"min_distance": inter_vessel_distance_min(traj.ys["eta"])}
    for name in design.error_signals:
        x = jnp.abs(sig[name]).reshape(sig[name].shape[0], -1)
        n = jnp.max(x, axis=1)
        out[f"{name}_inf_final"] = n[-1]
        out[f"{name}_inf_max"] = jnp.max(n)
    return out


def status(traj) -> dict:
    return {
        "success": traj.success,
        "result_code": traj.result_code,
        "num_steps": traj.num_steps,
        "num_rejected_steps": traj.num_rejected_steps,
    }


def without_faults(design):
    """The same scenario healthy: every fault's mask zeroed (the same pytree structure, so
    the healthy twin runs in the same compiled, vmapped solve)."""
    items = design.faults.items
    if not items:
        return design
    return eqx.tree_at(lambda d: [f.mask for f in d.faults.items], design, [jnp.zeros_like(f.mask) for f in items])


class StudySummary(eqx.Module):
    """One scenario's solve and its metrics (simulate.solve_summary: the safety metrics
    from the Observations and the outcome metrics accumulated during the solve; memory
    per scenario does not grow with the output times): {success, result_code, num_steps,
    num_rejected_steps, "metrics": {column: scalar} (metrics.table), "final": the state at
    the end}, NaN where the solve failed. healthy=True: the scenario is solved a second
    time without its faults in the same lane (the healthy twin, measured over the
    scenario's fault window) and the table gains NAME_healthy and NAME_vs_healthy."""

    coordination_threshold: float = eqx.field(static=True, default=0.1)
    healthy: bool = eqx.field(static=True, default=False)
    path_threshold: float = eqx.field(static=True, default=1.0)
    # the per-design metrics (metrics.scenario) of this design name with the scenario's
    # [report] options (as sorted (key, value) pairs, lists as tuples); None: none
    design_name: str | None = eqx.field(static=True, default=None)
    report_options: tuple = eqx.field(static=True, default=())

    @classmethod
    def of(cls, scenario, healthy: bool = False) -> "StudySummary":
        """The summary of a study or sweep of `scenario`'s structure, with its [report] options."""
        opts = scenario.options
        frozen = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in opts.items()))
        return cls(float(opts.get("coordination_threshold", 0.1)), healthy=bool(healthy),
                   path_threshold=float(opts.get("path_threshold", 1.0)), design_name=scenario.design_name,
                   report_options=frozen)

    def _summary(self, design, y0, ts, settings, safety_distance, healthy_of=None):
        from ..simulate import solve_summary

        report = None if self.design_name is None else (self.design_name, dict(self.report_options))
        return solve_summary(design, y0, ts, settings, safety_distance=safety_distance,
                             coordination_threshold=self.coordination_threshold, path_threshold=self.path_threshold,
                             healthy_of=healthy_of, report=report)

    def __call__(self, design, y0, ts, settings, safety_distance):
        from ..metrics import table

        rs = self._summary(design, y0, ts, settings, safety_distance)
        m = table.row(rs.summary, rs.outcomes, rs.convergence, rs.design_metrics)
        ok = rs.success
        if self.healthy:
            from ..metrics.scenario import fault_case_columns

            hs = self._summary(without_faults(design), y0, ts, settings, safety_distance, healthy_of=design)
            skip = fault_case_columns(self.design_name, rs.design_metrics) if self.design_name else ()
            m = table.with_healthy(m, {k: jnp.where(hs.success, v, jnp.nan) for k, v in
                                       table.row(hs.summary, hs.outcomes, hs.convergence, hs.design_metrics).items()},
                                   skip=set(skip))
        return {"success": ok, "result_code": rs.result_code, "num_steps": rs.num_steps,
                "num_rejected_steps": rs.num_rejected_steps, "metrics": m, "final": rs.final_state}


class TrajectorySummary(eqx.Module):
    """Adapts a `summary(design, traj) -> dict` (solve_batch's form) to the engine's form."""

    fn: Callable = eqx.field(static=True)

    def __call__(self, design, y0, ts, settings, safety_distance):
        tr = solve(design, y0, ts, settings)
        return {**status(tr), "metrics": self.fn(design, tr), "final": jax.tree_util.tree_map(lambda x: x[-1], tr.ys)}


# ------------------------------------------------------------------- reasons
def failure_reasons(success, result_code) -> list[str]:
    """One short reason per scenario ('' where it succeeded)."""
    out = []
    for ok, code in zip(np.asarray(success), np.asarray(result_code)):
        if ok:
            out.append("")
        elif int(code) == 0:
            out.append("nonfinite_state")
        else:
            out.append(RESULT_NAMES[int(code)] if int(code) < len(RESULT_NAMES) else f"diffrax_result_{int(code)}")
    return out


# ------------------------------------------------------------------- stacking
def combine(static, arrays):
    """vary for stacked scenarios: the scenario's arrays into the shared static skeleton."""
    return eqx.combine(arrays, static)


def _leaf_arrays(tree):
    return jax.tree_util.tree_map(lambda x: np.asarray(x) if not isinstance(x, bool) else x, tree)


def stack_designs(trees, names=None):
    """Stack pytrees of identical structure (designs or initial states) along a new axis 0.

    Returns (static, stacked): `static` holds the non-array parts, `stacked` the arrays
    as NumPy with a leading batch axis. A tree whose structure or leaf shapes differ
    from the first's raises ValueError naming the field and the scenario."""
    names = list(names) if names is not None else list(range(len(trees)))
    first = trees[0]
    ref = jax.tree_util.tree_flatten_with_path(_leaf_arrays(first))
    ref_paths = [jax.tree_util.keystr(p) for p, _ in ref[0]]
    leaves = [[] for _ in ref[0]]
    for name, t in zip(names, trees):
        flat, tdef = jax.tree_util.tree_flatten_with_path(_leaf_arrays(t))
        paths = [jax.tree_util.keystr(p) for p, _ in flat]
        if tdef != ref[1]:
            diff = next((a for a, b in zip(paths, ref_paths) if a != b), None)
            if diff is None:
                diff = (paths + ref_paths)[min(len(paths), len(ref_paths))]
            if diff is None or paths == ref_paths:
                diff = next((p for (p, x), (_, y) in zip(flat, ref[0]) if type(x) is not type(y)), "a static field")
            raise ValueError(f"scenario {name} differs from scenario {names[0]} in the structure of field {diff}")
        for k, ((p, x), (_, x0)) in enumerate(zip(flat, ref[0])):
            if np.shape(x) != np.shape(x0):
                raise ValueError(
                    f"scenario {name} differs from scenario {names[0]} in field {jax.tree_util.keystr(p)}: "
                    f"shape {np.shape(x)} vs {np.shape(x0)}"
                )
            leaves[k].append(x)
    stacked = [np.stack([np.asarray(x) for x in ls]) for ls in leaves]
    tree = jax.tree_util.tree_unflatten(ref[1], stacked)
    arrays, static = eqx.partition(tree, eqx.is_array_like)
    static = jax.tree_util.tree_map(lambda x: x, static)
    return static, arrays


# ---------------------------------------------------------------------- blocks
class Constants:
    """The parameters a study shares across all its scenarios, as one hashable static
    argument of the compiled block: compiled in as constants, so XLA folds them (the zero
    entries of diagonal gains, the vessel models, the path) instead of carrying a copy per
    lane (benchmarks/RESULTS.md, "The study gap"). `leaves[k]` is None where leaf k of the
    flattened parameters varies between scenarios (those stay traced and batched)."""

    def __init__(self, treedef, leaves):
        import hashlib

        self.treedef = treedef
        self.leaves = tuple(None if x is None else np.asarray(x) for x in leaves)
        h = hashlib.sha256(str(treedef).encode())
        for x in self.leaves:
            h.update(b"-" if x is None else f"{x.dtype}{x.shape}".encode() + np.ascontiguousarray(x).tobytes())
        self._digest = h.hexdigest()

    @property
    def digest(self) -> str:
        """sha256 of the structure and every constant's bytes: stable across processes."""
        return self._digest

    def __hash__(self):
        return hash(self._digest)

    def __eq__(self, other):
        return isinstance(other, Constants) and other._digest == self._digest

    def split(self, params) -> list:
        """The batched part of `params` (leading axis N): its varying leaves, None elsewhere."""
        leaves = jax.tree_util.tree_leaves(params)
        return [x if c is None else None for x, c in zip(leaves, self.leaves)]

    def merge(self, batched):
        """One scenario's parameters from its batched part and the constants. The constants
        are made concrete JAX arrays even inside the block's trace (where jnp.asarray would
        give a tracer), so the design sees their values (linalg3.entries skips their zeros)."""
        with jax.ensure_compile_time_eval():
            leaves = [b if c is None else jnp.asarray(c) for b, c in zip(batched, self.leaves)]
        return jax.tree_util.tree_unflatten(self.treedef, leaves)

    def mismatch(self, params) -> list[int]:
        """Indices of the constant leaves that some scenario of `params` does not share."""
        leaves = jax.tree_util.tree_leaves(params)
        return [k for k, (x, c) in enumerate(zip(leaves, self.leaves))
                if c is not None and not np.all(np.asarray(x) == c[None])]

    def without(self, ks) -> "Constants":
        """The same with leaves `ks` turned into varying ones."""
        return Constants(self.treedef, [None if k in ks else c for k, c in enumerate(self.leaves)])


def constants_of(reference, others) -> Constants:
    """Constants of parameter trees (one scenario each, identical structure): the leaves of
    `reference` that equal those of every tree in `others`."""
    ref, treedef = jax.tree_util.tree_flatten(reference)
    rest = [jax.tree_util.tree_leaves(o) for o in others]
    keep = [x if all(np.array_equal(np.asarray(x), np.asarray(o[k])) for o in rest) else None for k, x in enumerate(ref)]
    return Constants(treedef, keep)


LANES = ("map", "vmap")


def default_lanes() -> str:
    """"map" on the CPU (each scenario's solve compiled whole), "vmap" on other backends."""
    return "map" if jax.default_backend() == "cpu" else "vmap"


def _lanes(base, params, y0s, ts, settings, vary, summary, safety, constants=None, lanes="vmap"):
    def one(p, y0):
        if constants is not None:
            p = constants.merge(p)
        out = summary(vary(base, p), y0, ts, settings, safety)
        out["metrics"] = {k: jnp.where(out["success"], v, jnp.nan) for k, v in out["metrics"].items()}
        return out

    if lanes == "map":
        return jax.lax.map(lambda a: one(*a), (params, y0s))
    return jax.vmap(one)(params, y0s)


@eqx.filter_jit
def _block(base, params, y0s, ts, settings, vary, summary, safety, mesh, constants=None, lanes="vmap"):
    """One block: cached on (shapes, settings, vary, summary, mesh, constants, lanes), so
    every block of every call with the same width shares one compilation."""
    if mesh is None:
        return _lanes(base, params, y0s, ts, settings, vary, summary, safety, constants, lanes)
    P = jax.sharding.PartitionSpec
    base_dyn, base_static = eqx.partition(base, eqx.is_array)

    def local(bd, p, y, t, s):
        return _lanes(eqx.combine(bd, base_static), p, y, t, settings, vary, summary, s, constants, lanes)

    spec = P("batch")
    return jax.shard_map(local, mesh=mesh, in_specs=(P(), spec, spec, P(), P()), out_specs=spec, check_vma=False)(
        base_dyn, params, y0s, ts, safety
    )


def _block_exported(base, params, y0s, ts, settings, summary, safety, constants=None, lanes="vmap"):
    """A study's single-device block (`_block` with vary = combine) as a jax.export artifact
    kept in the cache folder (aot.exported), so a later process deserializes it instead of
    tracing the closed loop through diffrax again: that trace cost ~2.8 CPU-s per process
    for a Design 1 study (benchmarks/RESULTS.md, "One vector for the explicit solvers, study
    width, exported study blocks"). Every process calls the exported program, the first one
    too, so a resumed study's table is the uninterrupted one's bit for bit. The key holds
    what the program compiles in: the summary's settings (StudySummary: static fields only),
    the lane mode and the shared constants' digest."""
    from ..aot import exported

    def fn(b, p, y, t, s, settings):
        return _lanes(b, p, y, t, settings, combine, summary, s, constants, lanes)

    dyn, static = eqx.partition((base, params, y0s, ts, safety), eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dyn)
    leaves = [jax.device_put(x) for x in leaves]  # jnp.asarray of a NumPy array compiles a copy per shape
    key = repr(summary) + lanes + ("" if constants is None else constants.digest)
    exp, _ = exported("study-block", fn, static, leaves, treedef, settings, key=key)
    return exp.call(*leaves)


def _pad(tree, n_to):
    def pad(x):
        x = np.asarray(x)
        k = n_to - x.shape[0]
        return x if k == 0 else np.concatenate([x, np.repeat(x[-1:], k, axis=0)])

    return jax.tree_util.tree_map(pad, tree)


def _take(tree, sl):
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[sl], tree)


class Engine:
    """Solves blocks of scenarios: `width` lanes per device over `devices` (default: the
    local devices), one after another or side by side (`lanes`, module docstring; default
    `default_lanes()`)."""

    def __init__(self, ts, settings: SolverSettings, width: int = 16, devices=None, summary=StudySummary(),
                 safety_distance: float = 0.0, constants: Constants | None = None, lanes: str | None = None):
        self.lanes = default_lanes() if lanes is None else lanes
        if self.lanes not in LANES:
            raise ValueError(f"lanes must be one of {', '.join(LANES)}, got {lanes!r}")
        self.constants = constants
        self.devices = list(devices) if devices is not None else jax.local_devices()
        self.width = int(width)
        self.block = self.width * len(self.devices)
        self.ts = jnp.asarray(ts, dtype=float)
        self.settings = settings
        self.summary = summary
        self.safety = jnp.asarray(float(safety_distance))
        self.mesh = None
        self.sharding = None
        # lineax's linear solves (the implicit solvers' Newton steps) reject the manual-axis
        # shardings that shard_map puts on their operands (patrick-kidger/lineax#185): with an
        # implicit solver, each device gets its own committed copy of the same vmapped block.
        self.mode = "single" if len(self.devices) == 1 else ("per_device" if settings.solver in IMPLICIT_SOLVERS else "shard_map")
        if self.mode == "shard_map":
            self.mesh = jax.sharding.Mesh(np.array(self.devices), ("batch",))
            self.sharding = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec("batch"))

    def solve(self, base, vary, params, y0s) -> dict:
        """At most `block` scenarios (NumPy leading axis) -> dict of NumPy results."""
        k = int(jax.tree_util.tree_leaves(y0s)[0].shape[0])
        if not 0 < k <= self.block:
            raise ValueError(f"a block holds 1 to {self.block} scenarios, got {k}")
        if self.constants is not None:
            bad = self.constants.mismatch(params)
            if bad:  # a leaf the study's probes did not vary: from now on it is a varying one
                self.constants = self.constants.without(bad)
            params = self.constants.split(params)
        p, y = _pad(params, self.block), _pad(y0s, self.block)
        c = self.constants
        if self.mode == "per_device":
            outs = []  # dispatched asynchronously: the devices run concurrently
            for j, d in enumerate(self.devices):
                sl = slice(j * self.width, (j + 1) * self.width)
                pj, yj, tj, sj = jax.device_put((_take(p, sl), _take(y, sl), self.ts, self.safety), d)
                outs.append(_block(base, pj, yj, tj, self.settings, vary, self.summary, sj, None, c, self.lanes))
            out = concat([jax.tree_util.tree_map(np.asarray, o) for o in outs])
            return jax.tree_util.tree_map(lambda x: x[:k], out)
        if self.sharding is not None:
            p, y = jax.device_put((p, y), self.sharding)
        else:
            p, y = jax.device_put((p, y), self.devices[0])
        # exported: a study's own block only (a closure or a callable summary cannot be keyed
        # across processes), and a skeleton without non-array leaves (those would be compiled in)
        if (self.mesh is None and vary is combine and isinstance(self.summary, StudySummary)
                and not jax.tree_util.tree_leaves(base)):
            out = _block_exported(base, p, y, self.ts, self.settings, self.summary, self.safety, c, self.lanes)
        else:
            out = _block(base, p, y, self.ts, self.settings, vary, self.summary, self.safety, self.mesh, c,
                         self.lanes)
        return jax.tree_util.tree_map(lambda x: np.asarray(x)[:k], out)


def concat(outs: list[dict]) -> dict:
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)


# ---------------------------------------------------------------- solve_batch
@dataclass
class BatchResult:
    success: np.ndarray  # (N,) bool
    num_steps: np.ndarray  # (N,)
    num_rejected_steps: np.ndarray
    result_code: np.ndarray
    summaries: dict  # name -> (N,) float, NaN where the scenario failed
    final_state: dict  # the state at the last saved time, leading axis N
    wall_time: float  # seconds, including compilation
    chunks: int
    devices: int

    @property
    def reasons(self) -> list[str]:
        return failure_reasons(self.success, self.result_code)


def solve_batch(base, vary, params, y0s, ts, settings: SolverSettings = SolverSettings(), chunk_size=None,
                summary=default_summary, devices=None, lanes=None) -> BatchResult:
    """Solve N scenarios in blocks of chunk_size (rounded up to a multiple of the device
    count); see the module docstring."""
    N = int(jax.tree_util.tree_leaves(y0s)[0].shape[0])
    if N == 0:
        raise ValueError("solve_batch needs at least one scenario")
    devices = list(devices) if devices is not None else jax.local_devices()
    nd = len(devices)
    C = int(chunk_size or N)
    width = (C + nd - 1) // nd
    eng = Engine(ts, settings, width=width, devices=devices, summary=TrajectorySummary(summary), lanes=lanes)
    start = time.perf_counter()
    outs = []
    for lo in range(0, N, eng.block):
        sl = slice(lo, min(lo + eng.block, N))
        outs.append(eng.solve(base, vary, _take(params, sl), _take(y0s, sl)))
    wall = time.perf_counter() - start
    o = concat(outs)
    return BatchResult(o["success"].astype(bool), o["num_steps"], o["num_rejected_steps"], o["result_code"],
                       o["metrics"], o["final"], wall, len(outs), nd)


def perturb_initial_states(y0, n, key, sigma_position=10.0, sigma_heading=0.2, sigma_theta=0.0):
    """n copies of y0 with Gaussian perturbations of the vessels' positions and headings
    (and theta): the usual Monte Carlo over initial conditions."""
    k1, k2, k3 = jax.random.split(key, 3)
    eta = jnp.asarray(y0["eta"])
    r = eta.shape[0]
    dpos = sigma_position * jax.random.normal(k1, (n, r, 2))
    dpsi = sigma_heading * jax.random.normal(k2, (n, r, 1))
    out = {k: jnp.repeat(jnp.asarray(v)[None], n, axis=0) for k, v in y0.items()}
    out["eta"] = out["eta"] + jnp.concatenate([dpos, dpsi], axis=-1)
    if "theta" in out and sigma_theta > 0:
        out["theta"] = out["theta"] + sigma_theta * jax.random.normal(k3, (n,))
    return out
