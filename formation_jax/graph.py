"""Communication graph: incidence matrix (2.10) and the checks of Assumption 1.

Edges are given as pairs (m, n) of 1-based vessel numbers, m the positive end.
All checks run once, at the edge (config/API), in NumPy.
"""

from __future__ import annotations

import numpy as np


class GraphError(ValueError):
    """Raised for a communication graph that violates Assumption 1."""


def incidence_matrix(edges, r: int) -> np.ndarray:
    """B in R^{r x p} of (2.10): b_ik = +1 at the positive end of link k, -1 at the negative end."""
    B = np.zeros((r, len(edges)))
    for k, (m, n) in enumerate(edges):
        B[m - 1, k] = 1.0
        B[n - 1, k] = -1.0
    return B


def components(edges, r: int) -> list[set[int]]:
    """Connected components (1-based vessel numbers) of the undirected graph."""
    parent = list(range(r + 1))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for m, n in edges:
        parent[find(m)] = find(n)
    groups: dict[int, set[int]] = {}
    for v in range(1, r + 1):
        groups.setdefault(find(v), set()).add(v)
    return sorted(groups.values(), key=lambda g: min(g))


def _fmt(vs):
    return "{" + ", ".join(str(v) for v in sorted(vs)) + "}"


def check_assumption1(edges, r: int, field: str = "graph.edges") -> None:
    """Assumption 1: connected, no cycles, at most one edge per pair, no self-loops.

    Raises GraphError with one sentence naming the problem.
    """
    seen = set()
    for m, n in edges:
        for v in (m, n):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 1 <= v <= r:
                raise GraphError(f"{field}: edge ({m}, {n}) names vessel {v!r}, but vessels are numbered 1..{r}")
        if m == n:
            raise GraphError(f"{field}: edge ({m}, {n}) connects vessel {m} to itself; an edge needs two different vessels")
        key = frozenset((m, n))
        if key in seen:
            raise GraphError(
                f"{field}: vessels {_fmt(key)} are linked more than once; Assumption 1 allows at most one edge per pair"
            )
        seen.add(key)
    comps = components(edges, r)
    if len(comps) > 1:
        main = max(comps, key=len)
        rest = sorted(set().union(*[c for c in comps if c is not main]))
        raise GraphError(
            f"{field}: vessels {_fmt(rest)} are not connected to the rest; "
            "Assumption 1 needs a connected graph (a tree with r - 1 edges)"
        )
    if len(edges) != r - 1:
        raise GraphError(
            f"{field}: the graph has a cycle ({len(edges)} edges for {r} vessels); "
            f"Assumption 1 needs a tree with exactly {r - 1} edges"
        )
