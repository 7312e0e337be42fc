"""solvers/small_lu.py (the Rosenbrock stages' LU in XLA operations) against LAPACK, and the
small-loop threshold that formation_jax/__init__.py adds to XLA_FLAGS."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from formation_jax.solvers import RODAS5P, Rosenbrock, small_lu

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.unit


def _matrices(n, k=4, seed=0):
    rng = np.random.default_rng(seed + n)
    out = [rng.normal(size=(n, n)) for _ in range(k)]
    if n > 1:  # a zero leading entry: the first column must pivot
        a = rng.normal(size=(n, n))
        a[0, 0] = 0.0
        out.append(a)
        out.append(np.eye(n)[::-1] + 1e-3 * rng.normal(size=(n, n)))  # every column pivots
    return out


@pytest.mark.parametrize("n", [1, 2, 3, 25, 35])
def test_factors_and_pivots_are_lapacks(n):
    for a in _matrices(n):
        lu, perm = small_lu.lu_factor(jnp.asarray(a))
        ref, piv = scipy.linalg.lu_factor(a)
        ref_perm = np.arange(n)
        for i, p in enumerate(piv):  # LAPACK's row interchanges as a permutation
            ref_perm[[i, p]] = ref_perm[[p, i]]
        np.testing.assert_array_equal(np.asarray(perm), ref_perm)
        np.testing.assert_allclose(np.asarray(lu), ref, rtol=0, atol=1e-12 * np.abs(ref).max())
        b = np.random.default_rng(n).normal(size=n)
        x = np.asarray(small_lu.lu_solve((lu, perm), jnp.asarray(b)))
        np.testing.assert_allclose(x, scipy.linalg.lu_solve((ref, piv), b), rtol=1e-11, atol=1e-11)
        assert np.linalg.norm(a @ x - b) <= 1e-12 * np.linalg.norm(a) * np.linalg.norm(x) * n


def test_batched_equals_one_by_one():
    a = jnp.asarray(np.stack(_matrices(25, k=6)))
    b = jnp.asarray(np.random.default_rng(3).normal(size=(a.shape[0], 25)))
    xs = jax.vmap(lambda m, v: small_lu.lu_solve(small_lu.lu_factor(m), v))(a, b)
    for i in range(a.shape[0]):
        one = small_lu.lu_solve(small_lu.lu_factor(a[i]), b[i])
        np.testing.assert_array_equal(np.asarray(xs[i]), np.asarray(one))


def test_gradients_equal_those_of_lapacks_solve():
    a = jnp.asarray(_matrices(6)[-2])  # one that pivots
    b = jnp.asarray(np.random.default_rng(5).normal(size=6))

    def loss(solve):
        return lambda m, v: jnp.sum(jnp.sin(solve(m, v)))

    ours = loss(lambda m, v: small_lu.lu_solve(small_lu.lu_factor(m), v))
    ref = loss(lambda m, v: jax.scipy.linalg.lu_solve(jax.scipy.linalg.lu_factor(m), v))
    for argnum in (0, 1):
        g, g_ref = jax.grad(ours, argnum)(a, b), jax.grad(ref, argnum)(a, b)
        np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-10, atol=1e-12)
    t = jnp.asarray(np.random.default_rng(6).normal(size=(6, 6)))
    jv = jax.jvp(lambda m: ours(m, b), (a,), (t,))[1]
    jv_ref = jax.jvp(lambda m: ref(m, b), (a,), (t,))[1]
    np.testing.assert_allclose(float(jv), float(jv_ref), rtol=1e-10)


def test_a_rosenbrock_solve_is_compiled_as_one_function():
    """No LAPACK custom call is left in a Rosenbrock solve, and with the package's threshold
    diffrax's whole step loop is one small call: no while loop is left in the program's entry
    computation (each one there would run as thunks dispatched one by one)."""

    def f(t, y, args):
        return jnp.stack([-1000.0 * (y[0] - jnp.cos(t)), y[0] - y[1]])

    def solve(y0):
        return diffrax.diffeqsolve(diffrax.ODETerm(f), Rosenbrock(RODAS5P), 0.0, 1.0, 1e-3, y0,
                                   stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-6)).ys

    txt = jax.jit(solve).lower(jnp.ones(2)).compile().as_text()
    assert re.findall(r'custom_call_target="([^"]+)"', txt) == []
    entry = txt[txt.index("ENTRY"):]
    entry = entry[: entry.index("\n}")]
    assert " while(" not in entry
    assert re.search(r'call\(.*xla_cpu_small_call="true".*outer-loop', entry)


def _xla_flags_after_import(env_flags):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if env_flags is not None:
        env["XLA_FLAGS"] = env_flags
    code = "import formation_jax, os; print(os.environ.get('XLA_FLAGS', ''))"
    out = subprocess.run([sys.executable, "-c", code], env=dict(env, PYTHONPATH=str(ROOT)), capture_output=True,
                         text=True, timeout=120, check=True)
    return out.stdout.strip()


def test_the_threshold_is_added_to_xla_flags_unless_the_user_set_backend_options():
    flags = _xla_flags_after_import(None)
    assert "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000" in flags
    mine = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=5"
    flags = _xla_flags_after_import(mine)
    assert flags.count("--xla_backend_extra_options") == 1 and mine in flags
