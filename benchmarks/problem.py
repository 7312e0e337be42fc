"""The throughput benchmark problem of issue 10, shared by the benchmark scripts.

D1-1 without its reference filters (constant formation l, U_d = 3 m/s), 0..1000 s,
rtol = atol = 1e-6, final state only; N starts whose positions and headings are
perturbed uniformly by +-20 m and +-0.3 rad (seeded). Design 2 likewise from D2-1
with its steps removed.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from formation_jax.cases import build_scenario
from formation_jax.config import load_config

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = {"design1": ROOT / "configs" / "design1_case1.toml", "design2": ROOT / "configs" / "design2_case1.toml",
           "design3": ROOT / "configs" / "design3_case1.toml"}
T_FINAL = 1000.0
TOL = 1e-6


def scenario(design="design1", tol=TOL, t_final=T_FINAL, solver=None):
    """The benchmark Scenario (constant formation and speed)."""
    cfg, _ = load_config(CONFIGS[design])
    cfg = copy.deepcopy(cfg)
    for sec in ("formation", "speed"):
        if sec in cfg:
            cfg[sec].pop("steps", None)
    if "speed" in cfg:
        cfg["speed"]["U_d"] = 3.0
    sim = cfg.setdefault("simulation", {})
    sim["rtol"] = sim["atol"] = tol
    sim["t_final"] = t_final
    sim["dt_save"] = t_final
    if solver:
        sim["solver"] = solver
    return build_scenario(cfg)


def starts(y0, n, seed=0, dpos=20.0, dpsi=0.3):
    """n initial states: y0 with eta positions +-dpos m and headings +-dpsi rad (uniform);
    a design's other states (virtual vessels of Design 2) start on the perturbed vessels
    when they started on them in y0."""
    rng = np.random.default_rng(seed)
    eta = np.asarray(y0["eta"], float)
    r = eta.shape[0]
    d = np.concatenate([rng.uniform(-dpos, dpos, (n, r, 2)), rng.uniform(-dpsi, dpsi, (n, r, 1))], axis=-1)
    out = {k: np.repeat(np.asarray(v, float)[None], n, axis=0) for k, v in y0.items()}
    out["eta"] = eta[None] + d
    if "eta_v" in y0 and np.allclose(np.asarray(y0["eta_v"]), eta):
        out["eta_v"] = out["eta"].copy()
    return out
