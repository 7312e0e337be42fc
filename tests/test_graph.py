"""Communication graph: incidence matrix (2.10) and Assumption 1 (Sec. 2.5)."""

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_jax.graph import GraphError, check_assumption1, components, incidence_matrix

pytestmark = pytest.mark.unit  # no solve (tests/conftest.py)


def test_thesis_graph():
    """Two links, vessel 1 the positive end of both (Sec. 3.2.6)."""
    B = incidence_matrix([(1, 2), (1, 3)], 3)
    np.testing.assert_array_equal(B, [[+1, +1], [-1, 0], [0, -1]])
    check_assumption1([(1, 2), (1, 3)], 3)
    # z_k = sum_i b_ik x_0i (3.12): z_1 = x_01 - x_02, z_2 = x_01 - x_03
    x0 = np.array([[1.0, 2.0, 3.0], [10.0, 20.0, 30.0], [100.0, 200.0, 300.0]])
    np.testing.assert_array_equal(B.T @ x0, [x0[0] - x0[1], x0[0] - x0[2]])


def prufer_to_edges(seq, r):
    """Decode a Pruefer sequence (length r - 2, entries 1..r) into the r - 1 edges of a labelled tree."""
    degree = [1] * (r + 1)
    for v in seq:
        degree[v] += 1
    edges = []
    for v in seq:
        leaf = min(u for u in range(1, r + 1) if degree[u] == 1)
        edges.append((leaf, v))
        degree[leaf] -= 1
        degree[v] -= 1
    u, w = [x for x in range(1, r + 1) if degree[x] == 1]
    edges.append((u, w))
    return edges


@st.composite
def trees(draw, r_min=2, r_max=12):
    """A random labelled tree (uniform over trees via Pruefer), random edge orientation and order."""
    r = draw(st.integers(r_min, r_max))
    seq = draw(st.lists(st.integers(1, r), min_size=r - 2, max_size=r - 2))
    edges = prufer_to_edges(seq, r)
    flips = draw(st.lists(st.booleans(), min_size=r - 1, max_size=r - 1))
    edges = [(n, m) if f else (m, n) for (m, n), f in zip(edges, flips)]
    order = draw(st.permutations(range(r - 1)))
    return r, [edges[k] for k in order]


def _bfs_components(edges, r):
    adj = {v: set() for v in range(1, r + 1)}
    for m, n in edges:
        adj[m].add(n)
        adj[n].add(m)
    seen, comps = set(), []
    for s in range(1, r + 1):
        if s in seen:
            continue
        comp, stack = set(), [s]
        while stack:
            v = stack.pop()
            if v not in comp:
                comp.add(v)
                stack.extend(adj[v] - comp)
        seen |= comp
        comps.append(comp)
    return comps


def _named_set(msg):
    m = re.search(r"vessels \{([\d, ]+)\} are not connected to the rest", msg)
    assert m, msg
    return {int(x) for x in m.group(1).split(",")}


@settings(max_examples=150, deadline=None)
@given(trees())
def test_random_trees_pass_and_have_rank_r_minus_1(tree):
    r, edges = tree
    assert len(_bfs_components(edges, r)) == 1  # the generator itself: a spanning tree
    check_assumption1(edges, r)
    B = incidence_matrix(edges, r)
    assert B.shape == (r, r - 1)
    assert np.linalg.matrix_rank(B) == r - 1
    np.testing.assert_array_equal(B.sum(axis=0), np.zeros(r - 1))  # columns sum to zero
    # each column: one +1 at the positive end, one -1 at the negative end (2.10)
    for k, (m, n) in enumerate(edges):
        assert B[m - 1, k] == 1 and B[n - 1, k] == -1 and np.count_nonzero(B[:, k]) == 2
    # null space of B^T is span(1_r) (3.35)
    np.testing.assert_allclose(B.T @ np.ones(r), 0)
    assert components(edges, r) == [set(range(1, r + 1))]


@settings(max_examples=100, deadline=None)
@given(trees(r_min=3), st.data())
def test_extra_edge_is_a_cycle(tree, data):
    r, edges = tree
    linked = {frozenset(e) for e in edges}
    candidates = [(m, n) for m in range(1, r + 1) for n in range(m + 1, r + 1) if frozenset((m, n)) not in linked]
    extra = data.draw(st.sampled_from(candidates))
    pos = data.draw(st.integers(0, len(edges)))
    bad = edges[:pos] + [extra] + edges[pos:]
    with pytest.raises(GraphError, match=r"graph\.edges: the graph has a cycle \(%d edges for %d vessels\)" % (r, r)):
        check_assumption1(bad, r)


@settings(max_examples=100, deadline=None)
@given(trees(r_min=2), st.data())
def test_missing_edge_is_disconnected(tree, data):
    r, edges = tree
    k = data.draw(st.integers(0, len(edges) - 1))
    bad = edges[:k] + edges[k + 1 :]
    with pytest.raises(GraphError, match="are not connected to the rest") as info:
        check_assumption1(bad, r)
    named = _named_set(str(info.value))
    comps = _bfs_components(bad, r)
    assert len(comps) == 2
    # the message names the vessels outside one largest component
    assert any(named == set(range(1, r + 1)) - c for c in comps if len(c) == max(map(len, comps)))


def test_disconnected_message_names_the_vessels():
    with pytest.raises(GraphError) as info:
        check_assumption1([(1, 2), (2, 3), (4, 5)], 5)
    assert "vessels {4, 5} are not connected to the rest" in str(info.value)
    with pytest.raises(GraphError, match=r"vessels \{3\} are not connected"):
        check_assumption1([(1, 2)], 3)


@settings(max_examples=60, deadline=None)
@given(trees(r_min=2), st.data())
def test_duplicate_edge(tree, data):
    r, edges = tree
    m, n = data.draw(st.sampled_from(edges))
    dup = data.draw(st.sampled_from([(m, n), (n, m)]))  # either orientation is the same pair
    with pytest.raises(GraphError, match=r"vessels \{%d, %d\} are linked more than once" % tuple(sorted((m, n)))):
        check_assumption1(edges + [dup], r)


@settings(max_examples=60, deadline=None)
@given(trees(r_min=2), st.data())
def test_self_loop(tree, data):
    r, edges = tree
    v = data.draw(st.integers(1, r))
    with pytest.raises(GraphError, match=r"edge \(%d, %d\) connects vessel %d to itself" % (v, v, v)):
        check_assumption1(edges + [(v, v)], r)


@settings(max_examples=60, deadline=None)
@given(trees(r_min=2), st.data())
def test_out_of_range_vessel(tree, data):
    r, edges = tree
    bad_v = data.draw(st.sampled_from([0, -1, r + 1, r + 7]))
    m = data.draw(st.integers(1, r))
    edge = data.draw(st.sampled_from([(m, bad_v), (bad_v, m)]))
    with pytest.raises(GraphError, match=r"names vessel %d, but vessels are numbered 1\.\.%d" % (bad_v, r)):
        check_assumption1(edges + [edge], r)


def test_non_integer_vessel_numbers():
    with pytest.raises(GraphError, match="names vessel 1.5"):
        check_assumption1([(1, 1.5)], 2)
    with pytest.raises(GraphError, match="names vessel True"):
        check_assumption1([(1, True)], 2)
    check_assumption1([(np.int64(1), np.int64(2))], 2)  # NumPy integers are fine


def test_custom_field_name_and_error_type():
    with pytest.raises(GraphError, match=r"^scenario\.links: "):
        check_assumption1([(1, 2), (2, 1)], 2, field="scenario.links")
    assert issubclass(GraphError, ValueError)


# ------------------------------------------------------------------ edge list (sparse B)
@settings(max_examples=40, deadline=None)
@given(trees(r_min=2, r_max=30), st.integers(0, 2**31 - 1))
def test_edge_list_equals_the_dense_incidence_matrix(tree, seed):
    """z = B^T x (3.12) by gathers and B g (3.11) by segment sums equal the dense B products on
    random trees up to r = 30, and the block-diagonal |z|_L1^2 equals the full quadratic form."""
    from formation_jax.graph import diagonal_blocks, is_block_diagonal, link_differences, link_sums, links_of

    r, edges = tree
    B = incidence_matrix(edges, r)
    links = links_of(B)
    assert links.p == r - 1 and links.r == r
    assert [(h + 1, t + 1) for h, t in zip(links.heads, links.tails)] == [tuple(e) for e in edges]
    rng = np.random.default_rng(seed)
    x, g = rng.standard_normal((r, 3)), rng.standard_normal((r - 1, 3))
    np.testing.assert_allclose(np.asarray(link_differences(links, x)), B.T @ x, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.asarray(link_sums(links, g)), B @ g, rtol=1e-13, atol=1e-13)
    blocks = rng.uniform(0.5, 2.0, (r - 1, 3))
    L1 = np.zeros((3 * (r - 1), 3 * (r - 1)))
    for k in range(r - 1):
        L1[3 * k:3 * k + 3, 3 * k:3 * k + 3] = np.diag(blocks[k])
    assert is_block_diagonal(L1)
    zf = g.reshape(-1)
    quad = np.einsum("ki,kij,kj->", g, np.asarray(diagonal_blocks(L1)), g)
    assert quad == pytest.approx(zf @ L1 @ zf, rel=1e-13)
    if r > 2:  # one coupling entry between two links: not block diagonal
        L1[0, 3] = L1[3, 0] = 0.1
        assert not is_block_diagonal(L1)


def test_stacked_quadratic_by_blocks_and_in_full():
    """x^T L x of stacked 3-vectors: by diagonal blocks when L is known (or flagged) block
    diagonal, in full otherwise -- the same value each way; a traced L without the flag takes
    the full form, so an entry outside the blocks still counts (and is differentiated)."""
    import jax

    from formation_jax.graph import stacked_quadratic

    rng = np.random.default_rng(3)
    x = rng.standard_normal((4, 3))
    L = np.zeros((12, 12))
    for k in range(4):
        A = rng.standard_normal((3, 3))
        L[3 * k:3 * k + 3, 3 * k:3 * k + 3] = A @ A.T
    want = x.reshape(-1) @ L @ x.reshape(-1)
    assert float(stacked_quadratic(x, L)) == pytest.approx(want, rel=1e-13)
    traced = jax.jit(lambda L, flag: stacked_quadratic(x, L, flag), static_argnums=1)
    assert float(traced(L, True)) == pytest.approx(want, rel=1e-13)
    assert float(traced(L, None)) == pytest.approx(want, rel=1e-13)
    L2 = L.copy()
    L2[0, 3] = L2[3, 0] = 0.5  # couples the first two stacked vectors
    want2 = x.reshape(-1) @ L2 @ x.reshape(-1)
    assert float(stacked_quadratic(x, L2)) == pytest.approx(want2, rel=1e-13)
    assert float(traced(L2, None)) == pytest.approx(want2, rel=1e-13)
    grad = jax.grad(lambda L: stacked_quadratic(x, L))(jax.numpy.asarray(L2))
    assert float(grad[0, 3]) == pytest.approx(x[0, 0] * x[1, 0], rel=1e-13)


def test_links_of_rejects_a_matrix_that_is_not_an_incidence_matrix():
    from formation_jax.graph import links_of

    assert links_of(np.array([[1.0, 0.0], [1.0, 1.0], [-1.0, -1.0]])) is None
    assert links_of(np.array([[2.0], [-1.0]])) is None
