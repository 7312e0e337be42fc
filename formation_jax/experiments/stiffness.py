"""Where the stiffness of a closed loop comes from: eigenvalues of the Jacobian.

The Jacobian of `design.vector_field` with respect to the (flattened) state is
taken by forward-mode autodiff (`jax.jacfwd` over `jax.flatten_util.ravel_pytree`)
at sampled points of a trajectory (or at one state). For each sample the report
gives the eigenvalues, the stiffness ratio

    max |Re lambda| / min |Re lambda|   over eigenvalues with Re lambda < 0 and
                                        |Re lambda| > floor * max |Re lambda|

(eigenvalues with |Re lambda| below `floor` of the largest are the slow/neutral
modes of the path variable and the frame position; they are counted apart as
`n_neutral`), the step an explicit method could take at most (roughly
|h lambda| <= 3.5 for Tsit5, 2.8 for RK4, with the largest |lambda|), and which state components dominate the
eigenvectors of the stiffest eigenvalues (share of |v_k|^2, states in their own
units).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

EXPLICIT_STABILITY = {"Tsit5": 3.5, "Dopri5": 3.3, "RK4": 2.8, "Euler": 2.0}


def _key_name(k) -> str:
    """A state pytree's path entry as a name: a dict key, a sequence index, else its text."""
    if isinstance(k, jax.tree_util.DictKey):
        return str(k.key)
    if isinstance(k, jax.tree_util.SequenceKey):
        return str(k.idx)
    return str(k)


def state_labels(y) -> list[str]:
    """Names of the flattened state components, e.g. 'eta[1,2]' (vessel 1's east position),
    'omega_zeta[2]', 'theta' (1-based indices as in config paths, in the order of ravel_pytree)."""
    from ..config.paths import format_index

    labels = []
    leaves = jax.tree_util.tree_leaves_with_path(y)
    for path, leaf in leaves:
        name = ".".join(_key_name(k) for k in path)
        shape = np.shape(leaf)
        if shape == ():
            labels.append(name)
        else:
            for idx in np.ndindex(*shape):
                labels.append(name + format_index(idx))
    return labels


@eqx.filter_jit
def _jacobians(design, ts, ys):
    def one(t, y):
        flat, unravel = ravel_pytree(y)
        f = lambda x: ravel_pytree(design.vector_field(t, unravel(x), None))[0]
        return jax.jacfwd(f)(flat)

    return jax.vmap(one)(ts, ys)


def stiffness_report(
    design,
    traj_or_y0=None,
    t=None,
    n_samples: int = 12,
    top: int = 3,
    floor: float = 1e-9,
    n_times: int | None = None,
) -> dict:
    """Eigen-analysis of the closed-loop Jacobian.

    `design` is a design module, or a `cases.Scenario` (then, without
    `traj_or_y0`, the scenario is simulated with its own settings first).
    `traj_or_y0` is a `Trajectory` (n_samples times spread over its saved times)
    or one state pytree (evaluated at time `t`, default 0). `n_times` is an alias
    of `n_samples`. Returns a JSON-friendly dict with `times`, `eigenvalues_real`
    and `eigenvalues_imag` (n, N), `max_rate`, `min_rate`, `ratio`, `n_neutral`
    (n,), `dominant` (per sample: list of {eigenvalue, states: [[label, share], ...]}),
    `labels` and `explicit_step_limit` {method: step} from the stiffest sample.
    """
    if n_times is not None:
        n_samples = n_times
    from ..cases import Scenario
    from ..simulate import Trajectory

    if isinstance(design, Scenario):
        sc = design
        design = sc.design
        if traj_or_y0 is None:
            from ..simulate import failure_reason, simulate

            traj_or_y0 = simulate(design, sc.y0, sc.ts, sc.settings)
            if not bool(np.asarray(traj_or_y0.success)):
                raise RuntimeError(f"{sc.case}: {failure_reason(traj_or_y0)}")
    if traj_or_y0 is None:
        raise ValueError("stiffness_report needs a Trajectory or a state")
    if isinstance(traj_or_y0, Trajectory):
        ts_all = np.asarray(traj_or_y0.ts)
        idx = np.unique(np.linspace(0, len(ts_all) - 1, min(n_samples, len(ts_all))).round().astype(int))
        ts = jnp.asarray(ts_all[idx])
        ys = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[idx], traj_or_y0.ys)
        y_example = jax.tree_util.tree_map(lambda a: a[0], ys)
    else:
        y_example = traj_or_y0
        ts = jnp.asarray([0.0 if t is None else float(t)])
        ys = jax.tree_util.tree_map(lambda a: jnp.asarray(a, float)[None], traj_or_y0)
    J = np.asarray(_jacobians(design, ts, ys))
    labels = state_labels(y_example)
    eigs, max_rate, min_rate, ratio, n_neutral, dominant, max_abs = [], [], [], [], [], [], []
    for Jk in J:
        if not np.all(np.isfinite(Jk)):
            raise FloatingPointError("the Jacobian of the vector field is not finite at a sampled state")
        lam, V = np.linalg.eig(Jk)
        order = np.argsort(-np.abs(lam.real))
        lam, V = lam[order], V[:, order]
        rates = np.abs(lam.real)
        big = rates[0] if rates[0] > 0 else 1.0
        stable = (lam.real < 0) & (rates > floor * big)
        mx = float(rates[0])
        mn = float(rates[stable].min()) if stable.any() else float("nan")
        eigs.append(lam)
        max_abs.append(float(np.abs(lam).max()))
        max_rate.append(mx)
        min_rate.append(mn)
        ratio.append(mx / mn if stable.any() else float("inf"))
        n_neutral.append(int((~stable).sum()))
        doms, seen = [], 0
        for j in range(len(lam)):
            if seen >= top:
                break
            if lam[j].imag < 0:  # one of each complex pair
                continue
            w = np.abs(V[:, j]) ** 2
            w = w / w.sum()
            best = np.argsort(-w)[:3]
            doms.append(
                {
                    "eigenvalue": [float(lam[j].real), float(lam[j].imag)],
                    "states": [[labels[b], float(w[b])] for b in best],
                }
            )
            seen += 1
        dominant.append(doms)
    worst = int(np.argmax(max_abs))
    eigs = np.asarray(eigs)
    return {
        "times": np.asarray(ts).tolist(),
        "eigenvalues_real": eigs.real.tolist(),
        "eigenvalues_imag": eigs.imag.tolist(),
        "labels": labels,
        "max_rate": max_rate,
        "max_modulus": max_abs,
        "min_rate": min_rate,
        "ratio": ratio,
        "n_neutral": n_neutral,
        "dominant": dominant,
        # |h lambda| <= c along the (near-)imaginary direction of the oscillatory pair too
        "explicit_step_limit": {k: v / max_abs[worst] for k, v in EXPLICIT_STABILITY.items()},
    }


def eigenvalues(report: dict) -> np.ndarray:
    """The (n_samples, N) complex eigenvalues of a report."""
    return np.asarray(report["eigenvalues_real"]) + 1j * np.asarray(report["eigenvalues_imag"])


def format_report(report: dict) -> str:
    """A plain-text table of a `stiffness_report`."""
    lines = [
        "Closed-loop Jacobian eigenvalues (jax.jacfwd of the vector field)",
        f"{'t [s]':>9} {'max|Re l|':>11} {'min|Re l|':>11} {'ratio':>10} {'neutral':>7}  stiffest modes (state share)",
    ]
    for k, t in enumerate(report["times"]):
        modes = "; ".join(
            f"{m['eigenvalue'][0]:.3g}{m['eigenvalue'][1]:+.3g}j: "
            + ", ".join(f"{lab} {w:.0%}" for lab, w in m["states"][:2])
            for m in report["dominant"][k][:3]
        )
        lines.append(
            f"{t:9.1f} {report['max_rate'][k]:11.4g} {report['min_rate'][k]:11.4g} {report['ratio'][k]:10.3g} "
            f"{report['n_neutral'][k]:7d}  {modes}"
        )
    lim = report["explicit_step_limit"]
    lines.append(
        "explicit stability limit on the step (stiffest sample): "
        + ", ".join(f"{k} h <= {v:.3g} s" for k, v in lim.items())
    )
    return "\n".join(lines)
