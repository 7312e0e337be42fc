"""The closed loop of many scenarios with the scenario axis innermost (last, contiguous).

`jax.vmap` puts the batch axis first: inside a vmapped diffrax solve (the while loop's
batching rule moves it to axis 0) every array of the closed loop is (N, r, 3), and XLA's CPU
loops over such arrays, whose inner extents are 3, run as scalar code. With the scenario axis
last, (r, 3, N), each fused loop runs over N contiguous values, which the CPU vectorizes
(benchmarks/RESULTS.md, "The scenario axis innermost").

`innermost(f)` returns f with a custom batching rule (`jax.custom_batching.custom_vmap`):
under `vmap` it traces f once for one scenario (a jaxpr) and evaluates that jaxpr on the
batched values with the scenario axis moved last, primitive by primitive
(`evaluate`). Every rule keeps the scenario axis last: elementwise primitives broadcast an
unbatched operand; slicing, reshaping, stacking, reductions and transposes act on the
leading (per-scenario) axes only; a gather or scatter-add with the same indices in every
scenario (the sparse graph's) gets the scenario axis as one more window axis; a small
dot_general (at most 8 products per entry: the closed loop's 3 x 3 algebra) is written as
broadcast products summed slice by slice, with no reduce op (XLA would give a reduced
operand a layout with the summed axis minor, through transposes). A primitive without such
a rule (a loop, a sort, a slice at a per-scenario index, a larger product) is batched by
JAX's own rule, between two transposes. The inputs are moved to the scenario-last layout
once, by a product with the identity (`_last`), and the outputs back. So the designs are
written once, for one scenario, and the layout stays behind the closed loop's API.

Derivatives: `custom_vmap` functions have no reverse mode, so `innermost` wraps the batched
function in a `jax.custom_jvp` whose rule is the jvp of f itself: gradients, Jacobians
(the Rosenbrock solvers') and their batches run the ordinary per-scenario code, as before.

`jacfwd(fun)`: a forward-mode Jacobian whose tangents are batched by the same rule, so that
the linearized closed loop runs on (..., n) arrays with the n tangents contiguous (the
Rosenbrock solvers' J; jax.jacfwd's vmap puts them first).
"""

from __future__ import annotations

import contextlib
import contextvars
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.custom_batching import custom_vmap
from jax.extend import core as jex_core

_ELEMENTWISE = {
    "abs", "acos", "acosh", "add", "add_any", "and", "asin", "asinh", "atan", "atan2", "atanh", "cbrt", "ceil",
    "clamp", "convert_element_type", "copy", "copy_p", "cos", "cosh", "div", "eq", "erf", "erf_inv", "erfc", "exp",
    "exp2", "expm1", "floor", "ge", "gt", "imag", "integer_pow", "is_finite", "le", "lgamma", "digamma", "log",
    "log1p", "logistic", "lt", "max", "min", "mul", "ne", "neg", "nextafter", "not", "or", "pow", "real",
    "reduce_precision", "rem", "round", "rsqrt", "select_n", "sign", "sin", "sinh", "sqrt", "square", "sub", "tan",
    "tanh", "xor", "shift_left", "shift_right_arithmetic", "shift_right_logical", "population_count",
}
_SAME_AXES = {"reduce_sum", "reduce_max", "reduce_min", "reduce_prod", "reduce_and", "reduce_or", "argmax", "argmin",
              "squeeze", "cumsum", "cumprod", "cummax", "cummin", "cumlogsumexp"}
_CALLS = {"pjit": "jaxpr", "jit": "jaxpr", "closed_call": "call_jaxpr", "core_call": "call_jaxpr",
          "custom_jvp_call": "call_jaxpr", "custom_vjp_call": "call_jaxpr", "remat": "jaxpr", "checkpoint": "jaxpr"}


class _B:
    """A batched value: `x` with the scenario axis last (shape per scenario + (N,))."""

    __slots__ = ("x",)

    def __init__(self, x):
        self.x = x


def _full(v, shape, n):
    """v as an array of the per-scenario `shape` + (n,)."""
    return jnp.broadcast_to(_with_axis(v), tuple(shape) + (n,))


def _with_axis(v):
    """The value with a trailing scenario axis (size N if batched, 1 if not)."""
    return v.x if isinstance(v, _B) else jnp.reshape(v, np.shape(v) + (1,))


def _last(a):
    """a (N, ...) as (..., N), computed once: a product with the identity (a dot op, which XLA
    neither fuses into nor duplicates into its consumers; a plain transpose would be redone,
    as strided reads, in every fused loop that reads it). Integer, boolean and empty arrays
    by a plain transpose."""
    shape = a.shape[1:]
    m = int(np.prod(shape, dtype=int))
    if m == 0 or not jnp.issubdtype(a.dtype, jnp.floating):
        return jnp.moveaxis(a, 0, -1)
    flat = jnp.reshape(a, (a.shape[0], m))
    out = lax.dot_general(jnp.eye(m, dtype=a.dtype), flat, (((1,), (1,)), ((), ())))
    return jnp.reshape(out, shape + (a.shape[0],))


def _fallback(eqn, vals, n):
    """JAX's own batching rule for the primitive, the scenario axis moved first and back."""
    axes = [0 if isinstance(v, _B) else None for v in vals]
    args = [jnp.moveaxis(v.x, -1, 0) if isinstance(v, _B) else v for v in vals]
    prim, params = eqn.primitive, eqn.primitive.get_bind_params(eqn.params)

    def one(*a):
        out = prim.bind(*a, **params)
        return out if prim.multiple_results else [out]

    outs = jax.vmap(one, in_axes=axes, axis_size=n)(*args)
    return [_B(jnp.moveaxis(o, 0, -1)) for o in outs]


def _small_dot(eqn):
    """A dot_general with at most 8 products per output entry (the closed loop's 3 x 3
    algebra, for any number of vessels), which `_dot_general` writes out elementwise."""
    (lc, _), _ = eqn.params["dimension_numbers"]
    la = eqn.invars[0].aval
    return int(np.prod([la.shape[i] for i in lc], dtype=int)) <= 8


def _dot_general(eqn, lhs, rhs, n):
    """lhs . rhs written as a broadcast product and a sum over the contracted axes: out
    (batch..., lhs free..., rhs free..., N)."""
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    la, ra = eqn.invars[0].aval, eqn.invars[1].aval
    lf = [i for i in range(la.ndim) if i not in lc and i not in lb]
    rf = [i for i in range(ra.ndim) if i not in rc and i not in rb]
    L = jnp.transpose(_with_axis(lhs), list(lb) + lf + list(lc) + [la.ndim])
    R = jnp.transpose(_with_axis(rhs), list(rb) + rf + list(rc) + [ra.ndim])
    nb, nl, nr, nc = len(lb), len(lf), len(rf), len(lc)
    L = jnp.expand_dims(L, tuple(range(nb + nl, nb + nl + nr)))  # (b, lf, 1.., c, N)
    R = jnp.expand_dims(R, tuple(range(nb, nb + nl)))  # (b, 1.., rf, c, N)
    out_dtype = eqn.outvars[0].aval.dtype
    prod = L.astype(out_dtype) * R.astype(out_dtype)
    if nc == 0:
        return _B(prod)
    # the contracted axes summed by slices (small products): elementwise, one fused loop,
    # no reduce op (XLA would lay the operand out with the summed axis minor: transposes)
    free = nb + nl + nr
    size = int(np.prod(prod.shape[free:-1], dtype=int))
    if size == 0:  # an empty contraction
        return _B(jnp.zeros(prod.shape[:free] + prod.shape[-1:], prod.dtype))
    prod = jnp.reshape(prod, prod.shape[:free] + (size, prod.shape[-1]))
    out = prod[..., 0, :]
    for j in range(1, size):
        out = out + prod[..., j, :]
    return _B(out)


def _elementwise_operands(name, vals, shape, n):
    """The operands of an elementwise primitive of per-scenario output `shape`, each with the
    scenario axis last: lax broadcasts axes of size 1, so an unbatched operand gets a
    trailing axis of 1 (select_n, clamp and add_any broadcast nothing: full shape); a
    rank-0 operand of clamp or select_n stays as it is."""
    full = tuple(shape) + (n,)
    args = []
    for v in vals:
        if isinstance(v, _B):
            a = v.x if v.x.ndim == len(shape) + 1 else _full(v, shape, n)
        elif np.ndim(v) == len(shape):
            a = jnp.reshape(v, np.shape(v) + (1,))
        else:
            args.append(v)
            continue
        args.append(jnp.broadcast_to(a, full) if name in ("select_n", "clamp", "add_any") else a)
    return args


def _rule(eqn, vals, n):
    """The outputs of one equation, some inputs batched (`_B`)."""
    name, p = eqn.primitive.name, eqn.params
    outs = eqn.outvars
    if name in _ELEMENTWISE:
        return [_B(eqn.primitive.bind(*_elementwise_operands(name, vals, outs[0].aval.shape, n), **p))]
    if name in _CALLS:
        inner = p[_CALLS[name]]
        closed = inner if isinstance(inner, jex_core.ClosedJaxpr) else jex_core.ClosedJaxpr(inner, ())
        return evaluate(closed.jaxpr, closed.consts, vals, n)
    x = vals[0]
    if name == "broadcast_in_dim":
        if not isinstance(x, _B):
            return [_B(_full(eqn.primitive.bind(x, *vals[1:], **p), p["shape"], n))]
        dims = tuple(p["broadcast_dimensions"]) + (len(p["shape"]),)
        return [_B(lax.broadcast_in_dim(x.x, tuple(p["shape"]) + (n,), dims))]
    if name == "reshape":
        return [_B(jnp.reshape(_with_axis(x), tuple(p["new_sizes"]) + (x.x.shape[-1] if isinstance(x, _B) else 1,)))]
    if name == "slice":
        strides = p["strides"] or (1,) * len(p["start_indices"])
        return [_B(lax.slice(x.x, tuple(p["start_indices"]) + (0,), tuple(p["limit_indices"]) + (n,),
                             tuple(strides) + (1,)))]
    if name == "transpose":
        perm = tuple(p["permutation"])
        return [_B(lax.transpose(x.x, perm + (len(perm),)))]
    if name in _SAME_AXES:  # the axes named are per-scenario axes, unchanged
        return [_B(eqn.primitive.bind(x.x, **p))]
    if name in ("concatenate", "stack"):
        shapes = [v.aval.shape for v in eqn.invars]
        args = [_full(v, s, n) for v, s in zip(vals, shapes)]
        return [_B(eqn.primitive.bind(*args, **p))]
    if name == "pad" and not isinstance(vals[1], _B):
        cfg = tuple(p["padding_config"]) + ((0, 0, 0),)
        return [_B(lax.pad(x.x, vals[1], cfg))]
    if name == "dot_general" and _small_dot(eqn):
        return [_dot_general(eqn, vals[0], vals[1], n)]
    if name == "gather" and not isinstance(vals[1], _B):  # indices per scenario alike: N an offset axis
        dn = p["dimension_numbers"]
        dn = dn._replace(offset_dims=tuple(dn.offset_dims) + (outs[0].aval.ndim,))
        return [_B(eqn.primitive.bind(x.x, vals[1], **{**p, "dimension_numbers": dn,
                                                      "slice_sizes": tuple(p["slice_sizes"]) + (n,)}))]
    if name == "scatter-add" and not isinstance(vals[1], _B):
        dn = p["dimension_numbers"]
        dn = dn._replace(update_window_dims=tuple(dn.update_window_dims) + (eqn.invars[2].aval.ndim,))
        operand = _full(vals[0], eqn.invars[0].aval.shape, n)
        updates = _full(vals[2], eqn.invars[2].aval.shape, n)
        return [_B(eqn.primitive.bind(operand, vals[1], updates, **{**p, "dimension_numbers": dn}))]
    if name == "split":
        return [_B(o) for o in lax.split(x.x, p["sizes"], p["axis"])]
    if name == "unstack":  # along a per-scenario axis
        axis = p["axis"] % eqn.invars[0].aval.ndim
        return [_B(o) for o in eqn.primitive.bind(x.x, **{**p, "axis": axis})]
    return _fallback(eqn, vals, n)


def _bind(eqn, vals):
    """An equation of unbatched values, as it is."""
    out = eqn.primitive.bind(*vals, **eqn.primitive.get_bind_params(eqn.params))
    return list(out) if eqn.primitive.multiple_results else [out]


def evaluate(jaxpr, consts, args, n):
    """Evaluate `jaxpr` (one scenario) on `args`, of which the batched ones (`_B`) carry the
    N scenarios on their last axis. Returns the outputs, batched ones as `_B`."""
    env = {}

    def read(v):
        if isinstance(v, jex_core.Literal):
            return v.val
        return env[v]

    for v, c in zip(jaxpr.constvars, consts):
        env[v] = c
    for v, a in zip(jaxpr.invars, args):
        env[v] = a
    for eqn in jaxpr.eqns:
        vals = [read(v) for v in eqn.invars]
        outs = _rule(eqn, vals, n) if any(isinstance(v, _B) for v in vals) else _bind(eqn, vals)
        for v, o in zip(eqn.outvars, outs):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


_FIRST = contextvars.ContextVar("scenario_axis_first", default=False)


@contextlib.contextmanager
def scenario_first():
    """While tracing inside this block, `closed_loop.step` batches with vmap's own layout: for
    one-off evaluations (a run's signals at its output times), where tracing the layout rule
    costs more than it saves."""
    token = _FIRST.set(True)
    try:
        yield
    finally:
        _FIRST.reset(token)


def wanted() -> bool:
    """Whether a closed loop traced now should batch with the scenario axis last."""
    return not _FIRST.get()


# The scenario axis goes last only if it is at least 1/SHORTEST of the largest batched input
# per scenario: a fleet of 100 vessels in blocks of 16 scenarios ran at 0.7-0.8x with (100, 3, 16)
# arrays against vmap's (16, 100, 3); 30 vessels at 1.1x (benchmarks/RESULTS.md).
SHORTEST = 8


def innermost(f):
    """f (a function of array pytrees, for one scenario) batched with the scenario axis last
    (module docstring). Same values as `jax.vmap(f)`; derivatives by f's own jvp."""

    def batched(axis_size, in_batched, *args):
        flat, tree = jax.tree_util.tree_flatten(args)
        flags = jax.tree_util.tree_leaves(in_batched)
        largest = max((int(np.prod(np.shape(a)[1:], dtype=int)) for a, b in zip(flat, flags) if b), default=0)
        if axis_size * SHORTEST < largest:  # a short scenario axis under large arrays: vmap's layout
            axes = jax.tree_util.tree_unflatten(tree, [0 if b else None for b in flags])
            out = jax.vmap(f, in_axes=tuple(axes), axis_size=axis_size)(*args)
            return out, jax.tree_util.tree_map(lambda _: True, out)
        one = [jax.ShapeDtypeStruct(np.shape(a)[1:] if b else np.shape(a), jnp.result_type(a))
               for a, b in zip(flat, flags)]
        closed, out_shape = jax.make_jaxpr(lambda *leaves: f(*jax.tree_util.tree_unflatten(tree, leaves)),
                                           return_shape=True)(*one)
        vals = [_B(_last(a)) if b else a for a, b in zip(flat, flags)]
        outs = evaluate(closed.jaxpr, closed.consts, vals, axis_size)
        res = [jnp.moveaxis(o.x, -1, 0) if isinstance(o, _B) else o for o in outs]
        out_tree = jax.tree_util.tree_structure(out_shape)
        return (jax.tree_util.tree_unflatten(out_tree, res),
                jax.tree_util.tree_unflatten(out_tree, [isinstance(o, _B) for o in outs]))

    fv = custom_vmap(f)
    fv.def_vmap(batched)

    @jax.custom_jvp
    def g(*args):
        return fv(*args)

    @g.defjvp
    def _jvp(primals, tangents):
        return jax.jvp(f, primals, tangents)

    return functools.wraps(f)(g)


def jacfwd(fun):
    """`jax.jacfwd(fun, has_aux=True)` with the primal as the aux, for `fun` of one vector z:
    returns (J, fun(z)), J = d fun / dz. The n tangents are batched by `innermost`, so every
    array of the linearized function is (..., n) with the tangents contiguous, where jacfwd's
    vmap puts them first, over inner extents of 3 (the Rosenbrock solvers' Jacobian of D3-1:
    53 against 84 us; batched Design 3 1.4x the throughput, benchmarks/RESULTS.md). Same
    values up to rounding; differentiable like `innermost`'s functions (by the jvp of fun's
    own jvp). fun returns one array."""

    def jac(z):
        # everything fun closes over (traced design values, the state's passive part, of any
        # dtype) becomes an explicit argument: innermost's rule may run after this trace has
        # ended (when an enclosing loop is batched later) and must hold no tracer of it
        closed = jax.make_jaxpr(fun)(z)
        jaxpr = closed.jaxpr

        def tangent_of(z, v, consts):
            return jax.jvp(lambda z: evaluate(jaxpr, consts, [z], 1)[0], (z,), (v,))

        f0, cols = jax.vmap(innermost(tangent_of), in_axes=(None, 0, None), out_axes=(None, 0))(
            z, jnp.eye(z.size, dtype=z.dtype), list(closed.consts))
        return cols.T, f0

    return jac
