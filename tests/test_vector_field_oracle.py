"""The closed loops' vector field against the frozen oracle (tests/data/vector_field_oracle.npz,
written by tests/vector_field_cases.py from the code before the structure-of-arrays rewrite of
issue 16; Design 3's link losses and relative headings (3.188) from the code before its closed
loop was written elementwise, issue 17): every design, every fault kind (hard and smooth),
both damping frames of Design 1, Design 3 with and without relative headings, six random
states and times per case, to 1e-12 relative.

Each case's six states are evaluated in one eager vmap under `jax.disable_jit()`: op by op, so
no program is compiled per case (the closed loop's jitted `step` would compile each of the 39
structures, ~1.5 s each: 58 against 27 s for all cases with an empty cache); the same Python
code, the design's concrete arrays still concrete (closed_loop.step). The batched evaluation
is itself part of what is checked, since the batch engine vmaps the vector field. The
compiled programs are what the solve tests check."""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

import vector_field_cases as vfc

ORACLE = vfc.ROOT / "tests" / "data" / "vector_field_oracle.npz"
RTOL = 1e-12


@functools.lru_cache(maxsize=1)
def _oracle():
    with np.load(ORACLE) as d:
        return {k: d[k] for k in d.files}


@functools.lru_cache(maxsize=1)
def _cases():
    return vfc.cases()


def _case_names():
    return sorted({k.split("/")[0] for k in _oracle()})


def _stacked(data, name, part):
    """{state key: (N_STATES, ...)} of the oracle's states (part = "y") or derivatives ("dy")."""
    keys = sorted({k.split("/")[3] for k in data if k.startswith(f"{name}/0/{part}/")})
    return {k: np.stack([data[f"{name}/{j}/{part}/{k}"] for j in range(vfc.N_STATES)]) for k in keys}


def test_oracle_covers_every_case():
    """The frozen file holds every case that vector_field_cases.py defines (a new case needs a
    new oracle, written by the code it is meant to freeze)."""
    assert _case_names() == sorted(_cases())
    assert len(_case_names()) == 39


@pytest.mark.parametrize("name", _case_names())
def test_vector_field_equals_oracle(name):
    data = _oracle()
    design = _cases()[name][0]
    t = np.stack([data[f"{name}/{j}/t"] for j in range(vfc.N_STATES)])
    y = _stacked(data, name, "y")
    want = _stacked(data, name, "dy")
    with jax.disable_jit():
        got = jax.vmap(lambda tt, yy: design.vector_field(tt, yy))(t, y)
    assert sorted(got) == sorted(want)
    for k in want:
        g, w = np.asarray(got[k]), want[k]
        assert g.shape == w.shape, k
        scale = np.max(np.abs(w))
        np.testing.assert_allclose(g, w, rtol=RTOL, atol=RTOL * scale, err_msg=f"{name}: d{k}/dt")
