"""[[faults]] tables -> a `faults.Faults` chain, validated (docs/faults.md).

    [[faults]]
    kind = "blackout"       # effectiveness, surge_limit, force_limit, estimator_freeze, link_loss
    vessels = [1]           # 1-based; [] = inert (no vessel), for studies that sometimes fail none
    start = 550.0           # s, default 0; inf = never
    end = inf               # s, default never
    smooth = false          # smooth variant (for gradients), sharpness = k

Kind-specific keys: effectiveness `delta` (a number or 3 numbers in [0, 1]);
surge_limit `u_max` (> 0, m/s) and `band` (> 0, m/s, default 0.02);
force_limit `tau_max` (a number or 3 numbers > 0, N and N m);
link_loss `links = [[1, 2], ...]` (links of the graph, Designs 1 and 2) or
`vessels` (the vessels' links to the frame update, Design 3);
estimator_freeze: Design 2 only.
"""

from __future__ import annotations

import math

import numpy as np

from .. import config as C
from ..faults import EstimatorFreeze, Effectiveness, Faults, ForceLimit, LinkLoss, SurgeLimit, blackout

KINDS = ("blackout", "effectiveness", "surge_limit", "force_limit", "estimator_freeze", "link_loss")
_DEFAULT_SHARPNESS = {"surge_limit": 50.0, "force_limit": 20.0}


def _time(sec: C.Section, key: str, default: float) -> float:
    """A time in seconds >= 0, or inf (TOML `inf`, or the strings "inf" / "never")."""
    v = sec.raw(key, default)
    if isinstance(v, float) and math.isinf(v) and v > 0:
        return math.inf
    if isinstance(v, str) and v.strip().lower() in ("inf", "never"):
        return math.inf
    x = C.parse_number(v, sec.field(key))
    if x < 0:
        raise C.ConfigError(f"{sec.field(key)} = {v!r} must be a time >= 0 s (or inf for never)")
    return x


def _vessel_mask(sec: C.Section, r: int) -> np.ndarray:
    vs = sec.raw("vessels")
    f = sec.field("vessels")
    if not isinstance(vs, list) or not all(isinstance(v, int) and not isinstance(v, bool) for v in vs):
        raise C.ConfigError(f"{f} = {vs!r} must be a list of vessel numbers, e.g. [1]")
    for v in vs:
        if not 1 <= v <= r:
            raise C.ConfigError(f"{f} = {vs!r}: vessel {v} does not exist; expected numbers from 1 to {r}")
    mask = np.zeros(r)
    mask[[v - 1 for v in vs]] = 1.0
    return mask


def _link_mask(sec: C.Section, B: np.ndarray) -> np.ndarray:
    links = sec.raw("links")
    f = sec.field("links")
    ok = isinstance(links, list) and all(
        isinstance(l, list) and len(l) == 2 and all(isinstance(v, int) and not isinstance(v, bool) for v in l) for l in links
    )
    if not ok:
        raise C.ConfigError(f"{f} = {links!r} must be a list of vessel pairs, e.g. [[1, 2]]")
    r, p = B.shape
    mask = np.zeros(p)
    for a, b in links:
        hit = [k for k in range(p) if 1 <= a <= r and 1 <= b <= r and a != b and B[a - 1, k] != 0 and B[b - 1, k] != 0]
        if not hit:
            edges = [sorted(int(i) + 1 for i in np.nonzero(B[:, k])[0]) for k in range(p)]
            raise C.ConfigError(f"{f}: [{a}, {b}] is not a link of the graph; its links are {edges}")
        mask[hit[0]] = 1.0
    return mask


def _triple(sec: C.Section, key: str, default=C.MISSING) -> np.ndarray:
    v = sec.raw(key, default)
    f = sec.field(key)
    if isinstance(v, list):
        a = C.parse_array(v, f)
        if a.shape != (3,):
            raise C.ConfigError(f"{f} has shape {a.shape}; expected one number or 3 numbers (surge, sway, yaw)")
        return a
    return np.full(3, C.parse_number(v, f))


def build_fault(sec: C.Section, r: int, design: str, B: np.ndarray | None):
    kind = sec.string("kind", choices=KINDS)
    if kind == "estimator_freeze" and design != "design2":
        raise C.ConfigError(f"{sec.field('kind')} = 'estimator_freeze' needs Design 2 (the only design with a bias estimator)")
    if kind == "link_loss" and design != "design3":
        mask = _link_mask(sec, B)
    else:
        mask = _vessel_mask(sec, r)
    start = _time(sec, "start", 0.0)
    end = _time(sec, "end", math.inf)
    if end <= start and math.isfinite(start):
        raise C.ConfigError(f"{sec.field('end')} = {end:g} is not after start = {start:g}; a fault window needs end > start")
    smooth = sec.boolean("smooth", False)
    sharp = sec.number("sharpness", _DEFAULT_SHARPNESS.get(kind, 10.0), positive=True)
    common = dict(mask=mask, start=start, end=end, smooth=smooth, sharpness=sharp)
    if kind == "blackout":
        fault = blackout(**common)
    elif kind == "effectiveness":
        delta = _triple(sec, "delta")
        if np.any(delta < 0) or np.any(delta > 1):
            raise C.ConfigError(f"{sec.field('delta')} = {delta.tolist()} must lie in [0, 1] (1 = healthy, 0 = no thrust)")
        fault = Effectiveness(delta=delta, **common)
    elif kind == "surge_limit":
        u_max = sec.number("u_max", positive=True)
        band = sec.number("band", 0.02, positive=True)
        fault = SurgeLimit(u_max=u_max, band=band, **common)
    elif kind == "force_limit":
        tau_max = _triple(sec, "tau_max")
        if np.any(tau_max <= 0):
            raise C.ConfigError(f"{sec.field('tau_max')} = {tau_max.tolist()} must be positive (> 0)")
        fault = ForceLimit(tau_max=tau_max, **common)
    elif kind == "estimator_freeze":
        fault = EstimatorFreeze(**common)
    else:
        fault = LinkLoss(**common)
    sec.finish()
    return fault


def build_faults(root: C.Section, r: int, design: str, B: np.ndarray | None = None) -> Faults:
    """The [[faults]] array of tables of the config root (empty: a healthy loop)."""
    if root.has("faults") and isinstance(root.raw("faults"), dict):
        raise C.ConfigError("faults must be an array of tables: write [[faults]] with kind = \"...\" for each fault")
    return Faults(tuple(build_fault(s, r, design, B) for s in root.sections("faults")))
