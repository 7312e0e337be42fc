"""Small statistics of study tables."""

from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054  # the 0.975 quantile of the standard normal


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (95 % by default); (nan, nan) if n = 0."""
    if n <= 0:
        return float("nan"), float("nan")
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exactly 0 (1) analytically; no round-off
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def rate(flags) -> dict:
    """{n, k, rate, lo, hi} of boolean flags (NaN entries, i.e. failed solves, left out)."""
    f = np.asarray(flags, dtype=float)
    f = f[np.isfinite(f)]
    n, k = int(f.size), int(np.sum(f > 0.5))
    lo, hi = wilson_interval(k, n)
    return {"n": n, "k": k, "rate": k / n if n else float("nan"), "lo": lo, "hi": hi}


def ranks(a) -> np.ndarray:
    """The ranks 1..n of the entries of a, tied entries given the mean of their ranks."""
    a = np.asarray(a, float)
    order = np.argsort(a, kind="mergesort")
    r = np.empty(a.size)
    r[order] = np.arange(1, a.size + 1)
    _, group, count = np.unique(a, return_inverse=True, return_counts=True)
    return (np.bincount(group, weights=r) / count)[group]


def spearman(x, y) -> float:
    """Rank correlation of x and y over the entries where both are finite (nan if < 3 or
    constant): the Pearson correlation of their ranks, ties averaged (scipy's spearmanr,
    without importing scipy.stats: ~0.9 s of a study command)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
        return float("nan")
    return float(np.corrcoef(ranks(x[ok]), ranks(y[ok]))[0, 1])
