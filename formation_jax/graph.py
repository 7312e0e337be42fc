"""Communication graph: incidence matrix (2.10) and the checks of Assumption 1.

Edges are given as pairs (m, n) of 1-based vessel numbers, m the positive end.
All checks run once, at the edge (config/API), in NumPy. The designs evaluate the
graph through its edge list (`Links`: gathers and segment sums, O(r + p) per
evaluation); the dense B stays their public field and the tests' oracle.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import linalg3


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


# ------------------------------------------------------------------ edge list
class Links(NamedTuple):
    """The links of a graph as an edge list (0-based vessel indices), the sparse form of B:
    link k runs from heads[k] (b_ik = +1) to tails[k] (b_ik = -1). Hashable, so a design
    holds it as a static field: the indices are known at trace time and an evaluation
    costs O(r + p) gathers and segment sums instead of the O(r p) of a dense B."""

    heads: tuple
    tails: tuple
    r: int

    @property
    def p(self) -> int:
        return len(self.heads)


def links_of(B) -> Links | None:
    """The edge list of an incidence matrix B (r, p) whose every column holds one +1 and one
    -1 (2.10); None if B is not concrete (a tracer) or not of that form."""
    try:
        Bn = np.asarray(B, dtype=float)
    except Exception:  # a tracer: no values at construction
        return None
    if Bn.ndim != 2:
        return None
    r, p = Bn.shape
    heads, tails = np.argmax(Bn == 1.0, axis=0), np.argmax(Bn == -1.0, axis=0)
    expected = np.zeros_like(Bn)
    expected[heads, np.arange(p)] = 1.0
    expected[tails, np.arange(p)] -= 1.0
    if p and not np.array_equal(expected, Bn):
        return None
    return Links(tuple(int(i) for i in heads), tuple(int(i) for i in tails), int(r))


def describes(links: Links, B) -> bool:
    """Whether the edge list is that of the (concrete) incidence matrix B."""
    Bn = np.asarray(B)
    if Bn.ndim != 2 or Bn.shape != (links.r, links.p):
        return False
    k = np.arange(links.p)
    expected = np.zeros_like(Bn, dtype=float)
    expected[np.asarray(links.heads, dtype=int), k] = 1.0
    expected[np.asarray(links.tails, dtype=int), k] -= 1.0
    return bool(np.array_equal(expected, Bn))


def link_differences(links: Links, x):
    """z_k = sum_i b_ik x_i = x_heads[k] - x_tails[k] (B^T x of (3.12)) for x (r, n): (p, n)."""
    return x[np.asarray(links.heads, dtype=np.int32)] - x[np.asarray(links.tails, dtype=np.int32)]


def link_sums(links: Links, g):
    """sum_k b_ik g_k (B g of (3.11)) for g (p, n): (r, n), by two segment sums."""
    h = np.asarray(links.heads, dtype=np.int32)
    t = np.asarray(links.tails, dtype=np.int32)
    return (jax.ops.segment_sum(g, h, num_segments=links.r) - jax.ops.segment_sum(g, t, num_segments=links.r))


def is_block_diagonal(L, n: int = 3) -> bool | None:
    """Whether the (n p, n p) matrix L is block diagonal with n x n blocks; None if L is not
    concrete (a tracer)."""
    try:
        Ln = np.asarray(L, dtype=float)
    except Exception:
        return None
    if Ln.ndim != 2 or Ln.shape[0] != Ln.shape[1] or Ln.shape[0] % n:
        return None
    p = Ln.shape[0] // n
    mask = np.kron(np.eye(p), np.ones((n, n))) == 0
    return bool(np.all(Ln[mask] == 0))


def diagonal_blocks(L, n: int = 3):
    """The p diagonal n x n blocks of an (n p, n p) matrix: (p, n, n), one gather."""
    p = L.shape[-1] // n
    k = np.arange(p)
    return jnp.reshape(L, L.shape[:-2] + (p, n, p, n))[..., k, :, k, :]


def stacked_quadratic(x, L, block_diagonal: bool | None = None):
    """x^T L x of the stacked x (p, n) for L (n p, n p), without a dot op (linalg3: under vmap
    a dot of small operands is a batched dot, slow on XLA's CPU backend).

    With L block diagonal -- known from its values at trace time, else from `block_diagonal`
    (a design's static flag, derived from L while it was concrete) -- it is
    sum_k x_k^T L_kk x_k, O(p), the zeros of known blocks skipped; otherwise the full form.
    One implementation for |z|_L1^2 of Design 1 (3.17) and |z_1|_L^2 of Design 3 (3.148)."""
    n = np.shape(x)[-1]
    known = is_block_diagonal(L, n)
    if known if known is not None else bool(block_diagonal):
        return jnp.sum(linalg3.quadratic(x, diagonal_blocks(L, n)))
    return linalg3.quadratic(jnp.reshape(x, np.shape(x)[:-2] + (-1,)), L)
