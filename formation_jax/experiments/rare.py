"""Probabilities too small to sample: subset simulation in standard-normal space.

    est = subset_simulation(evaluate, dim, n=1000, seed=2011, target=b)

estimates P(Y < b) for a response Y = y(Z) of a standard-normal vector Z in R^dim
(Au & Beck 2001, "Estimation of small failure probabilities in high dimensions by
subset simulation", Probab. Eng. Mech. 16). The small probability is a product of
larger conditional ones,

    P(Y < b) = P(Y <= b_1) prod_{j>=2} P(Y <= b_j | Y <= b_{j-1}),   b_1 > b_2 > ... > b_m = b,

each about p0 = 0.1, so that each is estimated well by n samples: level 1 is plain
Monte Carlo (n independent draws); b_1 is their p0 quantile. The n p0 samples below
it seed n p0 Markov chains of length 1/p0 whose stationary law is N(0, I) conditional
on {Y <= b_1}; their n samples give b_2, and so on, until the p0 quantile falls below
b. Then P = p0^(m-1) N_F / n with N_F the samples of the last level below b.

The chains use adaptive conditional sampling (Papaioannou, Betz, Zwirglmaier, Straub
2015, "MCMC algorithms for subset simulation", Probab. Eng. Mech. 41, Algorithm 5): a
candidate v = rho u + sqrt(1 - rho^2) xi, xi ~ N(0, I), per component with
sigma_k = min(1, lambda s_k) (s_k: the spread of the seeds in component k) and
rho_k = sqrt(1 - sigma_k^2), is a draw of N(0, I) given u (no Metropolis ratio), and
is accepted iff Y(v) <= b_j. The scale lambda (start 0.6) moves the acceptance rate
towards 0.44: log lambda += (a - 0.44) / sqrt(i) after the i-th adaptation. Here
all chains of a level make step k together, as one batch of n p0 solves (the batched
engine's form; Papaioannou et al. run groups of chains one after another), and
lambda is adapted after each step from the acceptance of that step's batch.

The coefficient of variation of level j's estimate is (Au & Beck 2001, eqs. 27-29)

    delta_j^2 = (1 - p_j) / (n p_j) (1 + gamma_j),
    gamma_j = 2 sum_{k=1}^{Ns-1} (1 - k/Ns) rho_j(k),   Ns = 1/p0 (the chain length),

rho_j(k) the correlation of the level's event indicator k steps apart along the
chains (gamma_1 = 0: independent draws). delta^2 = sum_j delta_j^2 takes the levels
as uncorrelated (Au & Beck's estimate; their correlation makes it a lower bound,
their eq. 30 bounds it above by (sum_j delta_j)^2, also reported). The 95 %
interval is P (1 +- 1.96 delta), clipped at 0.

Randomness: level j's draws come from numpy.random.default_rng(SeedSequence(seed,
spawn_key=(SUBSET_KEY, j, k))) (k: the chain step), so the estimate is a function
of (seed, n, the response) only. `evaluate(name, Z)` is called once per batch with
the batch's name ("level-01", "level-02-step-03", ...): storing each batch under its
name is what makes a study resumable (experiments.rare_study).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .statistics import Z95

SUBSET_KEY = 0x5355  # "SU": keeps the subset draws apart from a plain study's (seed, i) streams
P0 = 0.1
TARGET_ACCEPTANCE = 0.44  # Papaioannou et al. 2015, Sec. 4.3
LAMBDA0 = 0.6


class RareError(ValueError):
    """Subset simulation cannot go on (the levels stall: the response does not decrease)."""


@dataclass(frozen=True)
class Level:
    """One level of a subset simulation (1-based `index`). `threshold` is b_j (the
    response's p0 quantile; for the last level the target b); `p` its conditional
    probability estimate; `cov` delta_j; `gamma` the chains' correlation factor."""

    index: int
    threshold: float
    p: float
    cov: float
    gamma: float
    solves: int
    acceptance: float = float("nan")  # mean acceptance rate of the chains that made it
    scale: float = float("nan")  # lambda after the level's adaptation
    final: bool = False


@dataclass(frozen=True)
class Estimate:
    p: float
    cov: float  # Au & Beck's delta (levels uncorrelated)
    cov_upper: float  # (sum_j delta_j): fully correlated levels
    lo: float
    hi: float
    solves: int
    n: int
    p0: float
    seed: int
    target: float
    levels: tuple
    reached: bool  # False: max_levels reached before the target; p is then an upper bound's centre

    @property
    def relative_half_width(self) -> float:
        return Z95 * self.cov

    def plain_solves(self, half_width: float | None = None) -> float:
        """Solves plain Monte Carlo needs for the same relative half-width at this p:
        (1.96 / h)^2 (1 - p) / p."""
        h = self.relative_half_width if half_width is None else half_width
        return (Z95 / h) ** 2 * (1 - self.p) / self.p if self.p > 0 else float("inf")

    def to_dict(self) -> dict:
        return {
            "p": self.p, "cov": self.cov, "cov_upper": self.cov_upper, "lo": self.lo, "hi": self.hi,
            "relative_half_width": self.relative_half_width, "solves": self.solves, "n": self.n, "p0": self.p0,
            "seed": self.seed, "target": self.target, "reached": self.reached,
            "plain_solves_same_precision": self.plain_solves(),
            "levels": [vars(lv) for lv in self.levels],
        }


def rng_for(seed: int, level: int, step: int = 0) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(SUBSET_KEY, int(level), int(step))))


def gamma_factor(indicator: np.ndarray) -> float:
    """Au & Beck's gamma of one level from its event indicators arranged as chains,
    I[k, l] = sample k (0 = the seed) of chain l (eq. 29; R(k) by eq. 28)."""
    ind = np.asarray(indicator, float)
    ns, nc = ind.shape
    p = ind.mean()
    r0 = p * (1 - p)
    if ns < 2 or r0 <= 0:
        return 0.0
    g = 0.0
    for k in range(1, ns):
        rk = np.sum(ind[: ns - k] * ind[k:]) / ((ns - k) * nc) - p * p
        g += 2 * (1 - k / ns) * rk / r0
    return float(g)


def _cov(p: float, n: int, gamma: float) -> float:
    return math.sqrt((1 - p) / (n * p) * (1 + gamma)) if p > 0 else float("inf")


def _finite(y) -> np.ndarray:
    """NaN (no value: a failed solve, no fault window) counts as 'not an event': +inf."""
    y = np.asarray(y, float).copy()
    y[np.isnan(y)] = np.inf
    return y


def subset_simulation(evaluate: Callable[[str, np.ndarray], np.ndarray], dim: int, n: int, seed: int, target: float,
                      p0: float = P0, max_levels: int = 12, on_level: Callable | None = None,
                      first: tuple | None = None) -> Estimate:
    """P(Y < target) for Y = evaluate(name, Z) (Z: (k, dim) standard normal -> (k,) floats;
    NaN counts as no event) by subset simulation with adaptive conditional sampling.

    n samples per level (n p0 and 1/p0 whole numbers); at most max_levels levels (then
    `reached` is False and p is the product so far times the last level's fraction
    below the target). on_level(level) is called after each level. `first` = (Z, Y): the
    n independent standard-normal samples of level 1 and their responses, given instead of
    drawn (a plain study's scenarios as level 1, experiments.rare_study)."""
    if dim < 1:
        raise RareError(f"the space has {dim} dimensions; subset simulation needs at least one varied number")
    nc = int(round(n * p0))
    ns = int(round(1 / p0))
    if nc < 2 or abs(nc - n * p0) > 1e-9 or abs(ns - 1 / p0) > 1e-9 or nc * ns != n:
        raise RareError(f"n = {n} samples per level with p0 = {p0:g}: n p0 and 1/p0 must be whole numbers, n p0 >= 2")
    if first is None:
        z = rng_for(seed, 1).standard_normal((n, dim))
        y = _finite(evaluate("level-01", z))
    else:
        z, y = np.asarray(first[0], float), _finite(first[1])
        if z.shape != (n, dim) or y.shape != (n,):
            raise ValueError(f"first level: expected Z of shape {(n, dim)} and Y of shape {(n,)}, got {z.shape}, {y.shape}")
    chains_ind_shape = None  # level 1: independent draws (gamma = 0)
    levels, p_prod, solves = [], 1.0, n
    acc_rate, lam = float("nan"), float("nan")
    for j in range(1, max_levels + 1):
        order = np.argsort(y, kind="stable")
        n_f = int(np.sum(y < target))
        last = n_f >= nc or j == max_levels
        b = float(target) if last else float(0.5 * (y[order[nc - 1]] + y[order[nc]]))
        if not last and not np.isfinite(b):
            raise RareError(f"level {j}: more than {100 * (1 - p0):g} % of the samples have no value of the metric "
                            "(NaN: no fault window or a failed solve), so no next level can be chosen")
        ind = (y < b) if last else (y <= b)
        p_j = float(ind.mean())
        gam = 0.0 if chains_ind_shape is None else gamma_factor(ind.reshape(chains_ind_shape))
        lv = Level(j, b, p_j, _cov(p_j, n, gam), gam, solves if j == 1 else n - nc, acc_rate, lam, final=last)
        levels.append(lv)
        p_prod *= p_j
        if on_level is not None:
            on_level(lv)
        if last:
            break
        if len(levels) >= 2 and b >= levels[-2].threshold:
            raise RareError(f"level {j}: the threshold {b:g} is not below the previous level's "
                            f"{levels[-2].threshold:g}; the metric does not decrease further in this space")
        # seeds: the n p0 samples at or below b, in a random order (Papaioannou et al. 2015)
        rng = rng_for(seed, j + 1, 0)
        seeds = order[:nc][rng.permutation(nc)]
        cur, ycur = z[seeds], y[seeds]
        spread = np.std(cur, axis=0, ddof=1)
        lam = LAMBDA0
        zs, ys, accs = [cur], [ycur], []
        for k in range(1, ns):
            sigma = np.minimum(1.0, lam * spread)
            rho = np.sqrt(1.0 - sigma ** 2)
            cand = rho * cur + sigma * rng_for(seed, j + 1, k).standard_normal(cur.shape)
            yc = _finite(evaluate(f"level-{j + 1:02d}-step-{k:02d}", cand))
            acc = yc <= b
            cur = np.where(acc[:, None], cand, cur)
            ycur = np.where(acc, yc, ycur)
            zs.append(cur)
            ys.append(ycur)
            a = float(acc.mean())
            accs.append(a)
            lam = float(math.exp(math.log(lam) + (a - TARGET_ACCEPTANCE) / math.sqrt(k)))
        solves += nc * (ns - 1)
        acc_rate = float(np.mean(accs))
        z = np.concatenate(zs)  # row k * nc + l: step k of chain l
        y = np.concatenate(ys)
        chains_ind_shape = (ns, nc)
    deltas = np.array([lv.cov for lv in levels])
    cov = float(math.sqrt(np.sum(deltas ** 2)))
    lo = max(0.0, p_prod * (1 - Z95 * cov))
    hi = p_prod * (1 + Z95 * cov) if np.isfinite(cov) else 1.0
    return Estimate(p_prod, cov, float(np.sum(deltas)), lo, hi, solves, n, p0, int(seed), float(target),
                    tuple(levels), bool(n_f >= nc))
