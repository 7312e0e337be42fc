"""Figures like the thesis's: north-east plots with ship outlines, error norms on
log scales, surge/sway speeds. Everything here works on the results Dataset
(NumPy), never inside a solve."""

from __future__ import annotations

import contextlib
import contextvars

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

VESSEL_COLORS = ["tab:red", "tab:purple", "tab:blue", "tab:green", "tab:orange", "tab:brown", "tab:pink", "tab:olive"]


def color(i):
    return VESSEL_COLORS[i % len(VESSEL_COLORS)]


def ship_polygon(x, y, psi, length=30.0, beam=8.0):
    """Ship outline (pointed bow) at north x, east y, heading psi, in (east, north) plot coordinates."""
    L, B = length, beam
    body = np.array([[0.5 * L, 0.0], [0.25 * L, 0.5 * B], [-0.5 * L, 0.5 * B], [-0.5 * L, -0.5 * B], [0.25 * L, -0.5 * B]])
    c, s = np.cos(psi), np.sin(psi)
    north = x + c * body[:, 0] - s * body[:, 1]
    east = y + s * body[:, 0] + c * body[:, 1]
    return np.column_stack([east, north])


def draw_ship(ax, x, y, psi, col, scale=1.0, alpha=0.9):
    ax.add_patch(Polygon(ship_polygon(x, y, psi, 30.0 * scale, 8.0 * scale), closed=True, fc=col, ec="k", lw=0.5, alpha=alpha))


def draw_arrow(ax, x, y, psi, length=40.0, col="k"):
    ax.annotate(
        "",
        xy=(y + length * np.sin(psi), x + length * np.cos(psi)),
        xytext=(y, x),
        arrowprops=dict(arrowstyle="-|>", color=col, lw=1.5),
    )


def north_east(ax, eta, path_xy=None, pd=None, n_ships=8, extra=None, ship_scale=None):
    """North-east plot: trajectories (east horizontal, north vertical), ship outlines
    at `n_ships` instants, the path and p_d(theta) arrows (Fig. 3.3).

    Ships are drawn 30 m x 8 m scaled by `ship_scale` (default: so that a ship is
    about 1/35 of the plotted extent, as in the thesis's figures)."""
    eta = np.asarray(eta)
    T, r, _ = eta.shape
    if ship_scale is None:
        ext = max(np.ptp(eta[:, :, 0]), np.ptp(eta[:, :, 1]), 1.0)
        ship_scale = max(1.0, ext / 35.0 / 30.0)
    if path_xy is not None:
        ax.plot(path_xy[:, 1], path_xy[:, 0], "k--", lw=0.8, label="path")
    for i in range(r):
        ax.plot(eta[:, i, 1], eta[:, i, 0], color=color(i), lw=1.0, label=f"vessel {i + 1}")
    idx = np.unique(np.linspace(0, T - 1, n_ships).astype(int))
    for k in idx:
        for i in range(r):
            draw_ship(ax, eta[k, i, 0], eta[k, i, 1], eta[k, i, 2], color(i), scale=ship_scale * (0.7 if k == 0 else 1.0))
        if pd is not None:
            draw_arrow(ax, pd[k, 0], pd[k, 1], pd[k, 2], length=40.0 * ship_scale)
    if extra is not None:
        extra(ax, idx)
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.3)
    ax.legend(loc="best", fontsize=8)


def log_series(ax, t, series: dict, ylabel="", title=""):
    for label, y in series.items():
        ax.semilogy(t, np.maximum(np.abs(np.asarray(y)), 1e-16), label=label, lw=1.0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=8)


def speeds(nu, t, labels=None, title_prefix=""):
    """Surge and sway speeds of every vessel (Fig. 3.6)."""
    nu = np.asarray(nu)
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for i in range(nu.shape[1]):
        lab = labels[i] if labels else f"vessel {i + 1}"
        axes[0].plot(t, nu[:, i, 0], color=color(i), label=lab, lw=1.0)
        axes[1].plot(t, nu[:, i, 1], color=color(i), label=lab, lw=1.0)
    axes[0].set_ylabel("surge u [m/s]")
    axes[1].set_ylabel("sway v [m/s]")
    axes[1].set_xlabel("time [s]")
    axes[0].set_title(f"{title_prefix}surge and sway speeds", fontsize=10)
    for ax in axes:
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
    return fig


def path_xy(path, theta, n=800):
    """Points of the path for plotting: one period of a periodic path, else the
    visited theta range with a margin (one compiled evaluation, paths.sample: vmapped
    eagerly, its dozen operations compiled one by one, ~0.2 s of a first run)."""
    from .paths import sample

    lo, hi = path.sample_range()
    th = np.asarray(theta)
    if not path.periodic or hi - lo < np.ptp(th):
        lo, hi = th.min() - 0.1 * max(np.ptp(th), 100.0), th.max() + 0.1 * max(np.ptp(th), 100.0)
    return np.asarray(sample(path, "position", np.linspace(lo, hi, n)))


# The error norms' labels (matplotlib mathtext); the entries mix positions [m] and headings [rad].
Z_INF, Q_INF = r"$|z|_\infty$", r"$|q|_\infty$"
NORM_UNIT = "[m or rad]"
NORM_AXIS = f"largest entry {NORM_UNIT}"


def sync_path_norms(ds) -> dict:
    """The synchronization and path error norms of Designs 1 and 2: label -> (T,) array."""
    return {Z_INF: np.max(np.abs(ds.z.values), axis=(1, 2)), Q_INF: np.max(np.abs(ds.q.values), axis=1)}


def sync_path_errors(ds, outfile, title, bounds=None, events=()):
    """|z|_inf and |q|_inf on a log scale (Figs. 3.7a, 3.9a, 3.14, 4.2a, 4.5, 4.14, 4.17),
    with the thesis's bounds (label -> (value, t_from)) and fault times (`events`)."""
    fig, ax = plt.subplots(figsize=(8, 4))
    log_series(ax, ds.time.values, sync_path_norms(ds), ylabel=NORM_AXIS, title=title)
    bound_lines(ax, bounds, ds.time.values[-1])
    event_lines(ax, events)
    return save(fig, outfile)


def bound_lines(ax, bounds, t_end):
    """Horizontal dashed lines of the thesis's bounds: label -> (value, from time)."""
    for k, (label, (value, t0)) in enumerate((bounds or {}).items()):
        ax.plot([t0, t_end], [value, value], ls="--", lw=1.0, color=f"C{k}", label=f"{label} (thesis)")
    if bounds:
        ax.legend(fontsize=8)


def event_lines(ax, events):
    """Vertical dotted lines at fault times: events = [(time, label), ...]."""
    for t, label in events:
        ax.axvline(t, color="k", ls=":", lw=0.8)
        ax.annotate(label, (t, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -10),
                    textcoords="offset points", fontsize=7)


def mark_failures(ax, eta, t, failures):
    """On a north-east plot, a cross where each failed vessel was at its failure time:
    failures = [(vessel index, time, label), ...]."""
    for i, tf, label in failures:
        k = int(np.argmin(np.abs(np.asarray(t) - tf)))
        ax.plot(eta[k, i, 1], eta[k, i, 0], "kx", ms=10, mew=2)
        ax.annotate(label, (eta[k, i, 1], eta[k, i, 0]), xytext=(6, 6), textcoords="offset points", fontsize=8)


def fault_annotations(faults):
    """(failures for mark_failures, events for event_lines, {vessel index: u_max}) of a fault chain."""
    from .metrics import fault_events

    ev = fault_events(faults)
    failures, events, limits = [], [], {}
    for vs, start, _ in ev["blackout"]:
        for i in vs:
            failures.append((i, start, f"vessel {i + 1} blackout, {start:g} s"))
        events.append((start, "blackout"))
    for vs, start, f in ev["surge_limit"]:
        for i in vs:
            limits[i] = float(np.asarray(f.u_max))
        if start > 0:
            events.append((start, "surge limit"))
    for vs, start, _ in ev["estimator_freeze"]:
        events.append((start, "estimator off"))
    return failures, events, limits


def surge_limits(fig, limits, t):
    """Dashed u_max line of each surge-limited vessel on the surge panel of `speeds`."""
    ax = fig.axes[0]
    for i, u_max in limits.items():
        ax.plot([t[0], t[-1]], [u_max, u_max], ls="--", color=color(i), lw=1.0, label=f"u_max, vessel {i + 1}")
    if limits:
        ax.legend(fontsize=8)
    return fig


def finite_part(ds):
    """The leading output times at which the state is finite (all of them for a successful solve)."""
    from .metrics import finite_length

    n = finite_length(ds)
    return ds if n == ds.time.size else ds.isel(time=slice(0, max(n, 1)))


def after_bounds(sc, names):
    """{label: (bound, t_after)} for the thesis's '<name>_max_after' criteria of a case
    (sc.thesis), for bound_lines; names: metric stem -> plot label."""
    from .metrics import evaluation_start

    t0 = evaluation_start(sc.design.faults, sc.options.get("after"))
    out = {}
    for stem, label in names.items():
        entry = sc.thesis.get(f"{stem}_max_after")
        if entry and isinstance(entry[1], (int, float)) and np.isfinite(t0):
            out[label] = (float(entry[1]), t0)
    return out


def per_vessel_log(t, vals, title, outfile, unit=""):
    """One log-scale panel per vessel of vals (T, r) (Figs. 3.15, 3.16); `unit` such as "[m or rad]"."""
    fig, axes = plt.subplots(vals.shape[1], 1, figsize=(8, 2.2 * vals.shape[1]), sharex=True, squeeze=False)
    for i in range(vals.shape[1]):
        ax = axes[i, 0]
        ax.semilogy(t, np.maximum(vals[:, i], 1e-16), color=color(i), lw=1.0)
        ax.set_ylabel(f"vessel {i + 1} {unit}".strip(), fontsize=8)
        ax.grid(True, which="both", lw=0.3)
    axes[0, 0].set_title(title, fontsize=10)
    axes[-1, 0].set_xlabel("time [s]")
    return save(fig, outfile)


_ON_SAVE: contextvars.ContextVar = contextvars.ContextVar("formation_jax_on_save", default=None)


@contextlib.contextmanager
def on_save(callback):
    """Within the block, `callback(path)` is called after each figure `save` writes
    (the CLI's "writing figures" feedback); the figures themselves are unchanged."""
    token = _ON_SAVE.set(callback)
    try:
        yield
    finally:
        _ON_SAVE.reset(token)


def save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    if (callback := _ON_SAVE.get()) is not None:
        callback(str(path))
    return str(path)
