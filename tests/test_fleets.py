"""Fleets (configs/fleets/): the compiled vector field does not grow with the number of vessels
(the per-vessel laws are vectorized over vessels and the graph is an edge list, issue 16), and
fleets of 10 and 30 vessels keep their formation (the synchronization error converges)."""

from __future__ import annotations

import re
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax import simulate
from formation_jax.cases import load_scenario

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = {3: ROOT / "configs" / "design1_case1.toml", 10: ROOT / "configs" / "fleets" / "tree_10.toml",
           30: ROOT / "configs" / "fleets" / "tree_30.toml"}


def _ops(design, y0, closed_over):
    """Number of operations of the lowered (StableHLO) vector field: the design closed over (its
    values compiled in as constants, as a study's shared parameters are) or passed as an argument
    (traced, as `run`'s exported solve has it). Constants are not counted: their size is data."""
    t = jnp.asarray(10.0)
    if closed_over:
        text = jax.jit(lambda y: design.vector_field(t, y)).lower(y0).as_text()
    else:
        text = eqx.filter_jit(lambda d, y: d.vector_field(t, y)).lower(design, y0).as_text()
    return len([ln for ln in text.splitlines() if re.search(r"= stablehlo\.(?!constant)", ln)])


@pytest.mark.parametrize("closed_over", [True, False])
def test_program_size_does_not_grow_with_r(closed_over):
    counts = {}
    for r, cfg in CONFIGS.items():
        sc = load_scenario(cfg)
        assert np.shape(sc.y0["eta"]) == (r, 3)
        counts[r] = _ops(sc.design, sc.y0, closed_over)
    # a vessel or a link unrolled would add dozens of operations per vessel (r = 30: 27 more
    # vessels than r = 3); the fleets also differ from D1-1 in their path (a line, not an ellipse)
    assert counts[30] <= 1.15 * counts[10], counts
    assert counts[30] <= 1.5 * counts[3], counts


@pytest.mark.parametrize("name, r", [("tree_10", 10), ("line_30", 30)])
def test_fleet_keeps_its_formation(name, r):
    sc = load_scenario(ROOT / "configs" / "fleets" / f"{name}.toml")
    d = sc.design
    ts = np.linspace(0.0, 300.0, 61)
    traj = jax.jit(lambda y: simulate.solve(d, y, ts, sc.settings))(sc.y0)
    assert bool(traj.success)
    assert traj.ys["eta"].shape == (len(ts), r, 3)
    z = np.asarray(jax.vmap(lambda e, t: jnp.max(jnp.abs(d.sync_errors(d.frp(e, t)))))(traj.ys["eta"], traj.ts))
    assert z[0] > 1.0  # the fleets start displaced by up to 10 m from their formation
    assert z[-1] < 0.05 * z[0], (z[0], z[-1])
    assert np.all(z[-10:] < 0.1 * z[0])  # converged, not passing through
