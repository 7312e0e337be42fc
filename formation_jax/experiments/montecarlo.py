"""Batched Monte Carlo: many scenarios of one design in one compiled, vmapped solve.

    result = solve_batch(base_design, vary, params, y0s, ts, settings, chunk_size=64)

`vary(base_design, p) -> design` builds scenario i from the shared base and its
parameters p = params[i] (any pytree with a leading batch axis: gains, fault
times, disturbances, ...); y0s is the batch of initial states. The batch runs in
chunks of `chunk_size` (the last one padded, so one compilation serves them
all) and, with several devices, each chunk is sharded across them along the
batch axis (jax.sharding). Only per-scenario summaries (pure JAX, computed on
the device) come back, not the full trajectories, so thousands of scenarios fit.

A failed scenario (max_steps, non-finite state) is flagged in `success` and its
summaries are NaN; the others are unaffected.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..simulate import SolverSettings, Trajectory, solve, solve_many


def inter_vessel_distance_min(eta):
    """Minimum distance between any two vessels over the saved times. eta: (T, r, 3)."""
    p = eta[..., :2]
    d = jnp.linalg.norm(p[:, :, None, :] - p[:, None, :, :] + jnp.eye(p.shape[1])[None, :, :, None], axis=-1)
    r = p.shape[1]
    mask = ~jnp.eye(r, dtype=bool)
    return jnp.min(jnp.where(mask[None], d, jnp.inf))


def default_summary(design, traj) -> dict:
    """Per-scenario scalars: final and max inf-norm of each of the design's error
    signals (ClassVar `error_signals`), and the minimum inter-vessel distance."""
    sig = jax.vmap(design.evaluate)(traj.ts, traj.ys)
    out = {"min_distance": inter_vessel_distance_min(traj.ys["eta"])}
    for name in getattr(design, "error_signals", ()):
        x = jnp.abs(sig[name]).reshape(sig[name].shape[0], -1)
        n = jnp.max(x, axis=1)
        out[f"{name}_inf_final"] = n[-1]
        out[f"{name}_inf_max"] = jnp.max(n)
    return out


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


def _pad(tree, n_to):
    def pad(x):
        x = jnp.asarray(x)
        k = n_to - x.shape[0]
        return x if k == 0 else jnp.concatenate([x, jnp.repeat(x[-1:], k, axis=0)])

    return jax.tree_util.tree_map(pad, tree)


def _take(tree, sl):
    return jax.tree_util.tree_map(lambda x: x[sl], tree)


@eqx.filter_jit
def _batched(base, params, y0s, ts, settings, vary, summary):
    """The compiled batch: cached on (shapes, settings, vary, summary), so repeated
    calls and all chunks of one call share one compilation."""

    def one(p, y0):
        d = vary(base, p)
        tr = solve(d, y0, ts, settings)
        s = summary(d, tr)
        s = {k: jnp.where(tr.success, v, jnp.nan) for k, v in s.items()}
        final = jax.tree_util.tree_map(lambda x: x[-1], tr.ys)
        return tr.success, tr.num_steps, tr.num_rejected_steps, tr.result_code, s, final

    return jax.vmap(one)(params, y0s)


@eqx.filter_jit
def _batched_shared(base, params, y0s, ts, settings, vary, summary):
    """The compiled batch with one shared step for the chunk (simulate.solve_many: the
    scenario axis innermost); the summaries are then computed per scenario as in `_batched`."""
    sol = solve_many(lambda p: vary(base, p), params, y0s, ts, settings, save="ts")

    def one(p, ys, ok, steps, rej, code):
        d = vary(base, p)
        tr = Trajectory(ts=ts, ys=ys, num_steps=steps, num_accepted_steps=steps - rej, num_rejected_steps=rej,
                        result_code=code, success=ok)
        s = summary(d, tr)
        return {k: jnp.where(ok, v, jnp.nan) for k, v in s.items()}

    summ = jax.vmap(one)(params, sol.ys, sol.success, sol.num_steps, sol.num_rejected_steps, sol.result_code)
    return sol.success, sol.num_steps, sol.num_rejected_steps, sol.result_code, summ, sol.final_state


def solve_batch(base, vary, params, y0s, ts, settings: SolverSettings = SolverSettings(), chunk_size=None,
                summary=default_summary, devices=None, stepping="per_scenario") -> BatchResult:
    """Solve N scenarios; see the module docstring.

    stepping: "per_scenario" (vmap of one diffrax solve per scenario: each keeps its own
    step size) or "shared" (one solve per chunk with a step that every scenario of the
    chunk accepts, scenario axis innermost: simulate.solve_many; benchmarks/RESULTS.md
    compares the two). With "shared", num_steps is that of the chunk."""
    if stepping not in ("per_scenario", "shared"):
        raise ValueError(f"stepping must be 'per_scenario' or 'shared', got {stepping!r}")
    batched = _batched if stepping == "per_scenario" else _batched_shared
    leaves = jax.tree_util.tree_leaves(y0s)
    N = int(leaves[0].shape[0])
    if N == 0:
        raise ValueError("solve_batch needs at least one scenario")
    devices = list(devices) if devices is not None else jax.devices()
    nd = len(devices)
    C = int(chunk_size or N)
    C = ((C + nd - 1) // nd) * nd  # a multiple of the device count
    ts = jnp.asarray(ts, dtype=float)

    sharding = None
    if nd > 1:
        mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))

    outs = []
    start = time.perf_counter()
    n_chunks = (N + C - 1) // C
    for c in range(n_chunks):
        lo, hi = c * C, min((c + 1) * C, N)
        p_c = _pad(_take(params, slice(lo, hi)), C)
        y_c = _pad(_take(y0s, slice(lo, hi)), C)
        if sharding is not None:
            p_c = jax.device_put(p_c, sharding)
            y_c = jax.device_put(y_c, sharding)
        o = batched(base, p_c, y_c, ts, settings, vary, summary)
        o = jax.tree_util.tree_map(lambda x: np.asarray(x)[: hi - lo], o)
        outs.append(o)
    wall = time.perf_counter() - start
    cat = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)
    success, steps, rej, code, summ, final = cat
    return BatchResult(success.astype(bool), steps, rej, code, summ, final, wall, n_chunks, nd)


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
