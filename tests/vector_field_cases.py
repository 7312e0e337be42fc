"""The closed loops whose vector field is frozen in tests/data/vector_field_oracle.npz: every
design, every fault kind (hard and smooth), both damping frames of Design 1, and random
states and times around each case's start. `python tests/vector_field_cases.py OUT.npz`
(with PYTHONPATH at the implementation to freeze) writes the file; `... --add FILE.npz` writes
only the cases FILE does not hold yet into it (a new case is frozen by the code of its day,
the old entries stay as they were); test_vector_field_oracle.py compares the present code
with it."""

from __future__ import annotations

import sys
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
N_STATES = 6
EAGER = True  # op by op (jax.disable_jit): no compilation per fault structure (the comparison tolerance is 1e-12)


def _faults(kind, r, p, smooth):
    from formation_jax import faults as F

    m = np.zeros(r)
    m[0] = 1.0
    kw = dict(start=5.0, end=400.0, smooth=smooth)
    if kind == "blackout":
        return F.blackout(m, **kw)
    if kind == "effectiveness":
        return F.Effectiveness(m, [0.5, 0.3, 0.8], **kw)
    if kind == "surge_limit":
        return F.SurgeLimit(np.ones(r), 1.5, **kw)
    if kind == "force_limit":
        return F.ForceLimit(np.ones(r), [2e4, 2e4, 1e6], **kw)
    if kind == "estimator_freeze":
        return F.EstimatorFreeze(m, **kw)
    if kind == "link_loss":
        lk = np.zeros(p)
        lk[0] = 1.0
        return F.LinkLoss(lk, **kw)
    raise ValueError(kind)


KINDS = {"design1": ("blackout", "effectiveness", "surge_limit", "force_limit", "link_loss"),
         "design2": ("blackout", "effectiveness", "surge_limit", "force_limit", "estimator_freeze", "link_loss"),
         "design3": ("blackout", "surge_limit", "force_limit", "link_loss")}
CONFIGS = {"design1": "design1_case1.toml", "design1_earth": "paper_blackout.toml", "design2": "design2_case1.toml",
           "design3": "design3_case1.toml", "design3_heading": "design3_case2.toml"}
# Fault kinds of the variants beyond their design's own list (the Earth-frame damping of
# Design 1 and Design 3's relative headings (3.188) change the laws, not the fault chain).
VARIANT_KINDS = {"design1_earth": ("blackout",), "design3_heading": ("link_loss",)}


def cases():
    """{name: (design, y0, t_max)}."""
    from formation_jax.cases import load_scenario
    from formation_jax.faults import Faults

    out = {}
    for key, cfg in CONFIGS.items():
        sc = load_scenario(ROOT / "configs" / cfg)
        d = eqx.tree_at(lambda d: d.faults, sc.design, Faults(()))
        out[key] = (d, sc.y0, float(sc.ts[-1]))
        des = key.split("_")[0]
        r = int(np.shape(sc.y0["eta"])[0])
        p = r - 1 if des != "design3" else r
        for kind in VARIANT_KINDS.get(key, KINDS[des]):
            for smooth in (False, True):
                f = _faults(kind, r, p, smooth)
                out[f"{key}_{kind}{'_smooth' if smooth else ''}"] = (eqx.tree_at(lambda d: d.faults, d, Faults((f,))), sc.y0, float(sc.ts[-1]))
    return out


def random_states(y0, n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        y = {}
        for k, v in y0.items():
            v = np.asarray(v, float)
            scale = 20.0 if k.startswith("eta") else 0.5
            y[k] = v + scale * rng.standard_normal(v.shape) * (1.0 if v.ndim else 0.1)
            if k.startswith("eta"):
                y[k][..., 2] = v[..., 2] + 0.5 * rng.standard_normal(v.shape[:-1])
        out.append(y)
    return out


def evaluate_all(only=None):
    """The oracle's entries of every case (or of the cases named in `only`)."""
    data = {}
    f = (lambda d, t, y: d.vector_field(t, y)) if EAGER else eqx.filter_jit(lambda d, t, y: d.vector_field(t, y))
    for i, (name, (d, y0, tmax)) in enumerate(sorted(cases().items())):
        if only is not None and name not in only:
            continue
        rng = np.random.default_rng(1000 + i)
        for j, y in enumerate(random_states(y0, N_STATES, seed=i)):
            t = float(rng.uniform(0.0, min(tmax, 800.0)))
            if EAGER:
                with jax.disable_jit():
                    dy = f(d, t, y)
            else:
                dy = f(d, t, y)
            data[f"{name}/{j}/t"] = np.asarray(t)
            for k in y:
                data[f"{name}/{j}/y/{k}"] = np.asarray(y[k])
                data[f"{name}/{j}/dy/{k}"] = np.asarray(dy[k])
    return data


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    if sys.argv[1] == "--add":
        with np.load(sys.argv[2]) as old:
            frozen = {k: old[k] for k in old.files}
        have = {k.split("/")[0] for k in frozen}
        new = evaluate_all(only=set(cases()) - have)
        print("added:", sorted({k.split("/")[0] for k in new}))
        np.savez_compressed(sys.argv[2], **frozen, **new)
    else:
        np.savez_compressed(sys.argv[1], **evaluate_all())
