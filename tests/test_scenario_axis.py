"""scenario_axis.innermost: under vmap, the same values as jax.vmap for every kind of
primitive it has a rule for (and for those it hands to JAX's own rule), batched and unbatched
operands mixed; derivatives through f's own jvp, forward and reverse. The closed loops
themselves are checked batched against the frozen oracle (test_vector_field_oracle.py: its
eager vmap goes through the same rules, per-scenario times included)."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax import scenario_axis

pytestmark = pytest.mark.unit

N = 5


def _rng(seed=0):
    return np.random.default_rng(seed)


def _kinematics(x, A, t):
    """Elementwise algebra, slices, stacks, a small dot, a reduction, a custom_jvp and a pjit."""
    c, s = jnp.cos(x[..., 2]), jnp.sin(x[..., 2])
    rot = jnp.stack([c * x[..., 0] - s * x[..., 1], s * x[..., 0] + c * x[..., 1], x[..., 2]], axis=-1)
    y = rot @ A + t * jnp.array([1.0, 2.0, 3.0])
    z = jax.jit(lambda u: jnp.tanh(u) * jax.nn.relu(u - 0.1))(y)
    return {"y": y, "z": z, "norm": jnp.sqrt(jnp.sum(z**2)), "max": jnp.max(jnp.abs(y), axis=0)}


def _shapes(x, v):
    """Reshape, transpose, broadcast, concatenate, pad, squeeze, cumsum, where, clamp, split,
    unstack."""
    m = jnp.reshape(x, (3, 2))
    mt = jnp.transpose(m) * v[:2, None]
    b = jnp.broadcast_to(v[None, :], (2, 3)) + mt[:, :1]
    cat = jnp.concatenate([b, mt], axis=0)
    pad = jnp.pad(v, (1, 2))
    sq = jnp.squeeze(cat[:1, :], 0)
    w = jnp.where(sq > 0, sq, -2.0 * sq)
    cl = jnp.clip(jnp.cumsum(pad), -1.0, 1.0)
    parts = jnp.split(pad, [2, 4])
    u0, u1 = jnp.unstack(m, axis=-1)
    return {"cat": cat, "w": w, "cl": cl, "p0": parts[0], "p2": parts[2], "arg": jnp.argmax(pad),
            "u": u1 * v + u0}


def _graph(x, idx):
    """A gather and a scatter-add with the same indices in every scenario (the sparse graph)."""
    heads, tails = idx
    z = x[heads] - x[tails]
    force = jnp.zeros_like(x).at[heads].add(z).at[tails].add(-z)
    return z, force


def _fallbacks(x, k):
    """Primitives without a rule of their own: a loop, a dynamic slice at a batched index, a
    large dot (contracted over 12 > 8)."""
    looped = jax.lax.fori_loop(0, 3, lambda i, a: a * 0.5 + jnp.sin(a), x)
    piece = jax.lax.dynamic_slice(x, (k,), (2,))
    big = jnp.outer(x, x)
    return looped, piece, big @ x, jnp.sort(x)


def _assert_same(got, want):
    for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert np.shape(g) == np.shape(w)
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-14, atol=1e-14)


def test_elementwise_slices_stacks_dots_calls_match_vmap():
    r = _rng()
    x = jnp.asarray(r.normal(size=(N, 4, 3)))
    A = jnp.asarray(r.normal(size=(3, 3)))
    t = jnp.asarray(r.normal(size=N))
    for axes in ((0, None, 0), (0, 0, None), (None, 0, 0)):
        args = (x if axes[0] == 0 else x[0], jnp.broadcast_to(A, (N, 3, 3)) if axes[1] == 0 else A,
                t if axes[2] == 0 else t[0])
        want = jax.jit(jax.vmap(_kinematics, in_axes=axes))(*args)  # compiled, not op by op (alone: 4.4 -> 2.1 s)
        got = jax.jit(jax.vmap(scenario_axis.innermost(_kinematics), in_axes=axes))(*args)
        _assert_same(got, want)


def test_shape_primitives_match_vmap():
    r = _rng(1)
    x, v = jnp.asarray(r.normal(size=(N, 6))), jnp.asarray(r.normal(size=(N, 3)))
    _assert_same(jax.jit(jax.vmap(scenario_axis.innermost(_shapes)))(x, v), jax.vmap(_shapes)(x, v))
    _assert_same(jax.vmap(scenario_axis.innermost(_shapes), in_axes=(None, 0))(x[0], v),
                 jax.vmap(_shapes, in_axes=(None, 0))(x[0], v))


def test_gather_and_scatter_with_shared_indices_match_vmap():
    x = jnp.asarray(_rng(2).normal(size=(N, 4, 3)))
    idx = (jnp.array([0, 1, 1]), jnp.array([1, 2, 3]))
    f = scenario_axis.innermost(_graph)
    _assert_same(jax.jit(jax.vmap(f, in_axes=(0, None)))(x, idx), jax.vmap(_graph, in_axes=(0, None))(x, idx))


def test_primitives_without_a_rule_are_batched_by_jax():
    x = jnp.asarray(_rng(3).normal(size=(N, 12)))
    k = jnp.arange(N) % 4
    f = scenario_axis.innermost(_fallbacks)
    _assert_same(jax.jit(jax.vmap(f))(x, k), jax.vmap(_fallbacks)(x, k))


def test_unbatched_call_is_f_itself():
    x = jnp.asarray(_rng(4).normal(size=(4, 3)))
    A = jnp.eye(3) * 2.0
    _assert_same(scenario_axis.innermost(_kinematics)(x, A, 0.5), _kinematics(x, A, 0.5))


def test_reverse_and_forward_derivatives_are_those_of_f():
    """custom_vmap alone has no reverse mode; innermost's jvp is f's own, so grad, jacfwd and
    their vmaps give f's derivatives."""
    r = _rng(5)
    x = jnp.asarray(r.normal(size=(N, 4, 3)))
    A = jnp.asarray(r.normal(size=(3, 3)))

    def loss(g):
        return lambda A: jnp.sum(jax.vmap(lambda xx: g(xx, A, 0.3)["norm"])(x))

    # each derivative as one compiled program (op by op, this test compiled ~110 small ones)
    grad_innermost = jax.jit(jax.grad(loss(scenario_axis.innermost(_kinematics))))(A)
    np.testing.assert_allclose(grad_innermost, jax.jit(jax.grad(loss(_kinematics)))(A), rtol=1e-13)
    jf = jax.jit(jax.vmap(jax.jacfwd(lambda xx: scenario_axis.innermost(_kinematics)(xx, A, 0.3)["y"])))(x)
    np.testing.assert_allclose(jf, jax.jit(jax.vmap(jax.jacfwd(lambda xx: _kinematics(xx, A, 0.3)["y"])))(x), rtol=1e-13)
    eps = 1e-6
    dA = jnp.zeros((3, 3)).at[0, 1].set(1.0)
    plain = jax.jit(loss(_kinematics))
    fd = (plain(A + eps * dA) - plain(A - eps * dA)) / (2 * eps)
    assert abs(float(grad_innermost[0, 1]) - float(fd)) < 1e-6 * max(1.0, abs(float(fd)))


def _rates(z):
    """A small closed-loop-like vector field of one flat state: rotations, a 3 x 3 product, a
    linear solve, a reduction; z[-1] is the time."""
    x = jnp.reshape(z[:-1], (4, 3))
    c, s = jnp.cos(x[:, 2]), jnp.sin(x[:, 2])
    rot = jnp.stack([c * x[:, 0] - s * x[:, 1], s * x[:, 0] + c * x[:, 1], jnp.sin(z[-1]) * x[:, 2]], axis=-1)
    M = jnp.array([[2.0, 0.1, 0.0], [0.1, 3.0, 0.2], [0.0, 0.2, 1.5]])
    acc = jnp.linalg.solve(M, (rot @ M - jnp.abs(x) * x).T).T
    return jnp.concatenate([jnp.ravel(acc), jnp.sum(x**2, axis=0)])


def test_jacfwd_with_the_tangents_innermost_is_jacfwd():
    """scenario_axis.jacfwd (the Rosenbrock solvers' Jacobian): jax.jacfwd's matrix and the
    function's value, for one state, under vmap over states, and its own derivative (a
    reverse-mode gradient of a function of J, as a gradient through a Rosenbrock solve takes)
    against jax.jacfwd's."""
    r = _rng(7)
    z = jnp.asarray(r.normal(size=(13,)))
    zs = jnp.asarray(r.normal(size=(N, 13)))
    J, f0 = jax.jit(scenario_axis.jacfwd(_rates))(z)
    assert J.shape == (15, 13)
    np.testing.assert_allclose(J, jax.jacfwd(_rates)(z), rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(f0, _rates(z), rtol=1e-14)
    Js, fs = jax.jit(jax.vmap(scenario_axis.jacfwd(_rates)))(zs)
    np.testing.assert_allclose(Js, jax.vmap(jax.jacfwd(_rates))(zs), rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(fs, jax.vmap(_rates)(zs), rtol=1e-14)

    def loss(jac):
        return lambda z: jnp.sum(jnp.tanh(jac(z)) ** 2)

    g = jax.jit(jax.grad(loss(lambda z: scenario_axis.jacfwd(_rates)(z)[0])))(z)
    np.testing.assert_allclose(g, jax.grad(loss(jax.jacfwd(_rates)))(z), rtol=1e-12, atol=1e-13)


def test_the_batched_program_keeps_the_scenario_axis_last():
    """The compiled program of a vmapped small-vector chain moves its (N, 4, 3) arrays between
    layouts only at the ends: each of the two (4, 3) outputs back to scenario-first (a
    transpose and a copy at most), the input once, by a product with the identity (a plain
    transpose would be fused into, and redone by, every loop that reads it)."""
    x = jnp.asarray(_rng(6).normal(size=(64, 4, 3)))
    A = jnp.asarray(_rng(7).normal(size=(3, 3)))
    hlo = jax.jit(jax.vmap(scenario_axis.innermost(_kinematics), in_axes=(0, None, None))).lower(
        x, A, 0.2).compile().as_text()
    lines = [line for line in hlo.splitlines() if " transpose(" in line or " copy(" in line]
    moved = [line for line in lines if "[4,3,64]" in line or "[64,4,3]" in line]
    assert len(moved) <= 4, moved
    assert " dot(" in hlo


def test_a_short_scenario_axis_under_large_arrays_keeps_vmaps_layout():
    """Two scenarios of (100, 3) arrays (2 * SHORTEST < 300): plain vmap, the same values and
    the same compiled program as jax.vmap's (no product with the identity moving the inputs)."""
    x = jnp.asarray(_rng(8).normal(size=(2, 100, 3)))
    A = jnp.asarray(_rng(9).normal(size=(3, 3)))
    f = jax.jit(jax.vmap(scenario_axis.innermost(_kinematics), in_axes=(0, None, None)))
    _assert_same(f(x, A, 0.1), jax.vmap(_kinematics, in_axes=(0, None, None))(x, A, 0.1))
    assert 2 * scenario_axis.SHORTEST < 300
    g = jax.vmap(scenario_axis.innermost(_kinematics), in_axes=(0, None, None))
    plain = jax.vmap(_kinematics, in_axes=(0, None, None))

    def moved(fn, xs):  # the inputs moved scenario-last by a product with the 300 x 300 identity
        return "f64[300,300]" in str(jax.make_jaxpr(fn)(xs, A, 0.1))

    assert not moved(g, x) and not moved(plain, x)
    assert moved(g, jnp.asarray(_rng(8).normal(size=(64, 100, 3))))  # a long scenario axis


def test_one_off_evaluations_keep_vmaps_layout():
    """closed_loop.evaluate_at (a run's signals at its output times) traces the closed loop under
    scenario_first: vmap's own layout, no identity product moving the (3, 3) states; the same
    vmap in a solve's place moves them; both give the same signals."""
    from formation_jax import closed_loop
    from formation_jax.cases import load_scenario

    sc = load_scenario(Path(__file__).resolve().parents[1] / "configs" / "design1_case1.toml")
    ts = jnp.linspace(0.0, 5.0, 64)
    ys = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (64,) + np.shape(a)), sc.y0)

    def moved(fn):
        return "f64[9,9]" in str(jax.make_jaxpr(fn)(ts, ys))

    assert not moved(lambda t, y: closed_loop.evaluate_at(sc.design, t, y))
    assert moved(lambda t, y: jax.vmap(lambda tt, yy: closed_loop.evaluate(sc.design, tt, yy))(t, y))
    a = closed_loop.evaluate_at(sc.design, ts, ys)
    b = jax.vmap(lambda tt, yy: closed_loop.evaluate(sc.design, tt, yy))(ts, ys)
    _assert_same(a["tau"], b["tau"])


def test_integer_and_boolean_inputs():
    """A batched mask and an integer index (a fault's failed vessel) move by a plain transpose."""
    x = jnp.asarray(_rng(10).normal(size=(N, 4, 3)))
    mask = jnp.asarray(_rng(11).random(size=(N, 4)) > 0.5)
    idx = jnp.arange(N) % 4

    def f(x, mask, i):
        return jnp.where(mask[:, None], x, 0.0) * (i + 1).astype(x.dtype), mask.astype(jnp.int32) + i

    _assert_same(jax.jit(jax.vmap(scenario_axis.innermost(f)))(x, mask, idx), jax.vmap(f)(x, mask, idx))


def test_nested_vmaps_and_a_jvp_of_the_batch():
    """vmap of vmap (a sweep of studies, devices x lanes): the inner one takes the rule, the
    outer one batches its result; and a jvp through the batched call (forward sensitivities of
    a batch) is f's own."""
    r = _rng(12)
    x = jnp.asarray(r.normal(size=(3, N, 4, 3)))
    A = jnp.asarray(r.normal(size=(3, 3)))
    g = scenario_axis.innermost(_kinematics)
    inner = lambda f: jax.vmap(lambda xx: f(xx, A, 0.4))  # noqa: E731
    _assert_same(jax.jit(jax.vmap(inner(g)))(x), jax.jit(jax.vmap(inner(_kinematics)))(x))
    dx = jnp.asarray(r.normal(size=x.shape[1:]))
    got = jax.jit(lambda p, t: jax.jvp(inner(g), (p,), (t,)))(x[0], dx)
    want = jax.jit(lambda p, t: jax.jvp(inner(_kinematics), (p,), (t,)))(x[0], dx)
    _assert_same(got, want)
