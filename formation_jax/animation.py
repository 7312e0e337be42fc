"""Animation of a run folder: `formation-jax animate RUN_DIR` (or `run --animate`).

From a run's `trajectory.nc` and its `config.toml` (the config is rebuilt only for the
path and the fault chain), every frame shows, in the north-east plane of the thesis's
figures (east horizontal, north vertical):

    the vessels' hull outlines rotated by psi (plotting.ship_polygon) and their trails;
    Design 2's virtual vessels as hollow outlines;
    the formation frame: Design 3's zeta, the FRP x_0 of Designs 1-2 (mean of the x_0i),
        as a black square with an arrow along its heading;
    the path and p_d(theta) (an arrow along the path heading);
    the time;
    a failed vessel: grey hull, red edge, a red cross and the fault's name, for every
        vessel masked by a fault whose window is open at that frame (window >= 0.5).

`draw_frame` draws one frame on an axis (and is what the tests inspect); `animate`
writes a GIF (matplotlib's PillowWriter) and, where ffmpeg exists, an MP4 beside it.
Everything here works on NumPy arrays after the solve.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import plotting as P
from .config import ConfigError

FAILED_FACE = "lightgrey"
FAILED_EDGE = "red"
MAX_AUTO_FRAMES = 200  # default stride: at most this many frames


@dataclass
class RunFrames:
    """What the animation draws, as NumPy arrays over the saved times (T)."""

    case: str
    time: np.ndarray  # (T,)
    eta: np.ndarray  # (T, r, 3)
    frame: np.ndarray  # (T, 3) pose of the formation frame (zeta or the FRP)
    frame_label: str
    p_d: np.ndarray | None  # (T, 3) path point and heading, or None
    path_xy: np.ndarray | None  # (n, 2) points of the path (north, east)
    failed: np.ndarray  # (T, r) bool
    fault_names: list  # [T][r] str ("" where healthy)
    eta_v: np.ndarray | None = None  # (T, r, 3) Design 2's virtual vessels


def fault_name(f) -> str:
    from . import faults as F

    if isinstance(f, F.Effectiveness):
        return "blackout" if np.all(np.asarray(f.delta) == 0.0) else "effectiveness"
    return {"SurgeLimit": "surge limit", "ForceLimit": "force limit", "EstimatorFreeze": "estimator off",
            "LinkLoss": "link lost"}.get(type(f).__name__, type(f).__name__)


def failed_vessels(faults, times, r: int, vessel_links: bool):
    """(failed (T, r) bool, names [T][r]): vessel i at time t is failed when a fault masking it
    has its window open (>= 0.5). LinkLoss masks vessels only where links are vessels'
    (`vessel_links`: Design 3); over the graph's links (Designs 1-2) it marks no vessel."""
    import jax
    import jax.numpy as jnp

    from . import faults as F

    T = len(times)
    failed = np.zeros((T, r), bool)
    names = [["" for _ in range(r)] for _ in range(T)]
    t = np.asarray(times, float)
    for f in faults.items:
        if isinstance(f, F.LinkLoss) and not vessel_links:
            continue
        mask = np.asarray(f.mask) > 0
        if mask.shape != (r,):
            continue
        w = np.asarray(jax.vmap(f.window)(jnp.asarray(t))) >= 0.5
        hit = w[:, None] & mask[None, :]
        failed |= hit
        for k, i in zip(*np.nonzero(hit)):
            names[k][i] = fault_name(f) if not names[k][i] else names[k][i] + ", " + fault_name(f)
    return failed, names


def frames_of(ds, scenario) -> RunFrames:
    """The drawable arrays of a run Dataset and its Scenario."""
    eta = ds.eta.values
    T, r, _ = eta.shape
    if scenario.design_name == "design3":  # (Design 1's "zeta" is the velocity error zeta_i (3.8))
        frame, label = ds.zeta.values, "formation frame zeta"
    elif "x0" in ds:
        x0 = ds.x0.values
        frame = np.concatenate([x0[:, :, :2].mean(axis=1), x0[:, :1, 2]], axis=1)
        label = "FRP x0"
    else:
        frame, label = np.concatenate([eta[:, :, :2].mean(axis=1), eta[:, :1, 2]], axis=1), "centroid"
    p_d = ds.p_d.values if "p_d" in ds else (ds.path_point.values if "path_point" in ds else None)
    path_xy = P.path_xy(scenario.design.reference_path(), ds.theta.values) if "theta" in ds else None
    failed, names = failed_vessels(scenario.design.faults, ds.time.values, r, vessel_links=scenario.design_name == "design3")
    return RunFrames(
        case=str(ds.attrs.get("case", scenario.case)),
        time=ds.time.values,
        eta=eta,
        frame=frame,
        frame_label=label,
        p_d=p_d,
        path_xy=path_xy,
        failed=failed,
        fault_names=names,
        eta_v=ds.eta_v.values if "eta_v" in ds else None,
    )


def load_run(run_dir) -> RunFrames:
    """RunFrames of a run folder (trajectory.nc + config.toml, or the config stored in the file)."""
    from .cases import scenario_from_text
    from .results import read_netcdf

    run_dir = Path(run_dir)
    nc = run_dir / "trajectory.nc"
    if not nc.is_file():
        raise FileNotFoundError(f"{run_dir} has no trajectory.nc; give the folder written by `formation-jax run`")
    ds = read_netcdf(nc)
    cfg = run_dir / "config.toml"
    text = cfg.read_text() if cfg.is_file() else ds.attrs.get("config", "")
    if not text:
        raise ConfigError(f"{run_dir} has neither config.toml nor a config attribute in trajectory.nc")
    return frames_of(ds, scenario_from_text(text))


def _limits(data: RunFrames, margin=0.08):
    pts = [data.eta[:, :, :2].reshape(-1, 2), data.frame[:, :2]]
    if data.p_d is not None:
        pts.append(data.p_d[:, :2])
    pts = np.concatenate(pts)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = max(float(np.max(hi - lo)), 50.0)
    c = 0.5 * (lo + hi)
    half = 0.5 * span * (1 + 2 * margin)
    return (c[1] - half, c[1] + half), (c[0] - half, c[0] + half)  # (east, north)


def ship_scale(data: RunFrames) -> float:
    """Hull scale so a ship is about 1/25 of the plotted extent (never below true size)."""
    (e0, e1), _ = _limits(data)
    return max(1.0, (e1 - e0) / 25.0 / 30.0)


def draw_frame(ax, data: RunFrames, k: int, trail: int | None = None, scale: float | None = None):
    """Draw frame k of `data` on `ax` (cleared first). Artists carry labels: hull patches
    "vessel i" (failed: "vessel i failed (<fault>)"), the cross "failed vessel i", the frame
    `data.frame_label`, "p_d(theta)", "path", "trail i", the time text gid "time"."""
    from matplotlib.patches import Polygon

    ax.clear()
    scale = ship_scale(data) if scale is None else scale
    r = data.eta.shape[1]
    k0 = 0 if trail is None else max(0, k - trail)
    if data.path_xy is not None:
        ax.plot(data.path_xy[:, 1], data.path_xy[:, 0], "k--", lw=0.7, label="path")
    for i in range(r):
        ax.plot(data.eta[k0 : k + 1, i, 1], data.eta[k0 : k + 1, i, 0], color=P.color(i), lw=0.9, alpha=0.7, label=f"trail {i + 1}")
    if data.eta_v is not None:
        for i in range(r):
            x, y, psi = data.eta_v[k, i]
            ax.add_patch(Polygon(P.ship_polygon(x, y, psi, 30.0 * scale, 8.0 * scale), closed=True, fill=False,
                                 ec=P.color(i), lw=0.8, ls=":", label=f"virtual vessel {i + 1}"))
    for i in range(r):
        x, y, psi = data.eta[k, i]
        failed = bool(data.failed[k, i])
        label = f"vessel {i + 1} failed ({data.fault_names[k][i]})" if failed else f"vessel {i + 1}"
        ax.add_patch(Polygon(P.ship_polygon(x, y, psi, 30.0 * scale, 8.0 * scale), closed=True,
                             fc=FAILED_FACE if failed else P.color(i), ec=FAILED_EDGE if failed else "k",
                             lw=1.5 if failed else 0.5, alpha=0.95, label=label))
        if failed:
            ax.plot([y], [x], marker="x", color=FAILED_EDGE, ms=12, mew=2.5, ls="none", label=f"failed vessel {i + 1}")
            ax.annotate(data.fault_names[k][i], (y, x), xytext=(8, 8), textcoords="offset points", color=FAILED_EDGE, fontsize=8)
    fx, fy, fpsi = data.frame[k]
    legend = ax.plot([fy], [fx], marker="s", color="k", ms=6, ls="none", label=data.frame_label)
    P.draw_arrow(ax, fx, fy, fpsi, length=40.0 * scale, col="k")
    if data.p_d is not None:
        px, py, ppsi = data.p_d[k]
        legend += ax.plot([py], [px], marker="o", color="tab:gray", ms=5, ls="none", label="p_d(theta)")
        P.draw_arrow(ax, px, py, ppsi, length=40.0 * scale, col="tab:gray")
    ax.legend(handles=legend, loc="lower right", fontsize=7)
    txt = ax.text(0.02, 0.97, f"t = {data.time[k]:.1f} s", transform=ax.transAxes, va="top", fontsize=10)
    txt.set_gid("time")
    (e0, e1), (n0, n1) = _limits(data)
    ax.set_xlim(e0, e1)
    ax.set_ylim(n0, n1)
    ax.set_aspect("equal")
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    ax.set_title(f"{data.case}", fontsize=10)
    ax.grid(True, lw=0.3)
    return ax


def frame_indices(n_times: int, stride: int | None) -> np.ndarray:
    """Saved-time indices drawn: every `stride`-th (default: at most MAX_AUTO_FRAMES frames)."""
    if stride is None:
        stride = max(1, -(-n_times // MAX_AUTO_FRAMES))
    return np.arange(0, n_times, stride)


def _sign_gif(path: Path, text: str) -> None:
    """Add a GIF89a comment extension holding `text` before the trailer (how the output
    rule, formation_jax.outputs, recognizes a GIF this command wrote)."""
    data = Path(path).read_bytes()
    t = text.encode()[:255]
    if data.endswith(b";"):
        Path(path).write_bytes(data[:-1] + b"\x21\xfe" + bytes([len(t)]) + t + b"\x00;")


def animate(run_dir, out=None, fps: int = 10, stride: int | None = None, trail: int | None = None,
            mp4: bool | None = None, overwrite: bool = False) -> list[str]:
    """Write the animation of a run folder: a GIF at `out` (default RUN_DIR/animation.gif)
    and, where ffmpeg exists (or `mp4` is True), the MP4 beside it. Returns the paths written.
    Each file is written to a temporary name and renamed, so nothing half-written is left;
    a file this command did not write is replaced only with `overwrite` (formation_jax.outputs)."""
    from .outputs import check_file, signature, write_file

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    if not isinstance(fps, int) or fps <= 0:
        raise ConfigError(f"--fps = {fps!r} must be a positive whole number of frames per second")
    if stride is not None and (not isinstance(stride, int) or stride <= 0):
        raise ConfigError(f"--stride = {stride!r} must be a positive whole number of saved times per frame")
    data = load_run(run_dir)
    out = Path(run_dir) / "animation.gif" if out is None else Path(out)
    if out.suffix.lower() != ".gif":
        raise ConfigError(f"--out = {str(out)!r} must name a .gif file (the MP4 is written beside it)")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"--out = {str(out)!r}: folder {out.parent} does not exist")
    want_mp4 = (shutil.which("ffmpeg") is not None) if mp4 is None else mp4
    sig = signature("animate")
    targets = [(out, PillowWriter(fps=fps))]
    if want_mp4:
        targets.append((out.with_suffix(".mp4"), FFMpegWriter(fps=fps, metadata={"comment": sig})))
    for path, _ in targets:
        check_file(path, "animate", overwrite)
    idx = frame_indices(len(data.time), stride)
    scale = ship_scale(data)
    fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=80)
    anim = FuncAnimation(fig, lambda j: draw_frame(ax, data, int(idx[j]), trail, scale), frames=len(idx), blit=False)
    written = []
    try:
        for path, writer in targets:

            def write(tmp, writer=writer, gif=path.suffix.lower() == ".gif"):
                anim.save(tmp, writer=writer)
                if gif:
                    _sign_gif(tmp, sig)

            write_file(path, write)
            written.append(str(path))
    finally:
        plt.close(fig)
    return written
