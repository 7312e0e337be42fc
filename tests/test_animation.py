"""formation_jax.animation and `formation-jax animate` / `run --animate`.

The fast tests use a small hand-made run folder (a Dataset with the variables a Design 1
run writes, and its config.toml with a blackout of vessel 2 from 10 s to 30 s); the slow
one runs the CLI end to end on a 20-s run.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402
from PIL import Image  # noqa: E402

from formation_jax import animation as A  # noqa: E402
from formation_jax import plotting as P  # noqa: E402
from formation_jax.cli import main  # noqa: E402
from formation_jax.results import write_netcdf  # noqa: E402

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
CONFIG = (CONFIGS / "design1_case1.toml").read_text().replace("t_final = 1000.0", "t_final = 20.0") + """
[[faults]]
kind = "blackout"
vessels = [2]
start = 10.0
end = 30.0
"""
T = 21  # saved times 0, 1, ..., 20 s


def synthetic_dataset():
    """Three vessels moving north at 2 m/s, 80 m apart, with their FRP and p_d."""
    t = np.arange(T, dtype=float)
    eta = np.zeros((T, 3, 3))
    eta[:, :, 0] = 2.0 * t[:, None]
    eta[:, :, 1] = np.array([80.0, 0.0, -80.0])[None, :]
    eta[:, :, 2] = 0.1
    x0 = eta.copy()
    x0[:, :, 1] = 0.0
    p_d = np.column_stack([2.0 * t + 5.0, np.zeros(T), np.zeros(T)])
    ds = xr.Dataset(
        {
            "eta": (("time", "vessel", "dof"), eta),
            "x0": (("time", "vessel", "dof"), x0),
            "p_d": (("time", "dof"), p_d),
            "theta": (("time",), 4200.0 + 2.0 * t),
        },
        coords={"time": t, "vessel": [1, 2, 3], "dof": ["x", "y", "psi"]},
        attrs={"design": "design1", "case": "D1-1", "config": CONFIG},
    )
    return ds


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    write_netcdf(synthetic_dataset(), d / "trajectory.nc")
    (d / "config.toml").write_text(CONFIG)
    return d


def gif_frames(path):
    with Image.open(path) as im:
        assert im.format == "GIF"
        durations = []
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info.get("duration"))
        return im.n_frames, durations


def test_failed_vessels_follow_the_fault_window(run_dir):
    data = A.load_run(run_dir)
    assert data.failed.shape == (T, 3)
    np.testing.assert_array_equal(np.nonzero(data.failed[:, 1])[0], np.arange(10, 21))  # [10, 30) s
    assert not data.failed[:, [0, 2]].any()
    assert data.fault_names[15][1] == "blackout" and data.fault_names[5][1] == ""
    assert data.frame_label == "FRP x0"
    np.testing.assert_allclose(data.frame[7], [14.0, 0.0, 0.1])  # mean of the x_0i and their heading


def artists(ax):
    patches = {p.get_label(): p for p in ax.patches if isinstance(p, Polygon)}
    lines = {l.get_label(): l for l in ax.lines if isinstance(l, Line2D)}
    return patches, lines


def test_draw_frame_marks_the_failed_vessel_only_while_it_is_failed(run_dir):
    data = A.load_run(run_dir)
    fig, ax = plt.subplots()
    try:
        A.draw_frame(ax, data, 15)
        patches, lines = artists(ax)
        failed = patches["vessel 2 failed (blackout)"]
        assert to_rgba(failed.get_facecolor(), 1) == to_rgba(A.FAILED_FACE, 1)
        assert to_rgba(failed.get_edgecolor(), 1) == to_rgba(A.FAILED_EDGE, 1)
        for i in (0, 2):
            assert to_rgba(patches[f"vessel {i + 1}"].get_facecolor(), 1) == to_rgba(P.color(i), 1)
        cross = lines["failed vessel 2"]
        assert (cross.get_xdata()[0], cross.get_ydata()[0]) == (0.0, 30.0)  # (east, north) of vessel 2 at 15 s
        assert "failed vessel 1" not in lines and "failed vessel 3" not in lines
        # the hull is the ship outline at (30 m north, 0 east) rotated by psi = 0.1
        np.testing.assert_allclose(failed.get_xy()[:5], P.ship_polygon(30.0, 0.0, 0.1, 30 * A.ship_scale(data), 8 * A.ship_scale(data)))
        assert {"FRP x0", "p_d(theta)", "path", "trail 1", "trail 2", "trail 3"} <= set(lines)
        np.testing.assert_array_equal(lines["trail 2"].get_ydata(), 2.0 * np.arange(16))  # the trail up to the frame
        assert [t.get_text() for t in ax.texts if t.get_gid() == "time"] == ["t = 15.0 s"]

        A.draw_frame(ax, data, 5)  # before the blackout: no mark
        patches, lines = artists(ax)
        assert to_rgba(patches["vessel 2"].get_facecolor(), 1) == to_rgba(P.color(1), 1)
        assert not [k for k in list(patches) + list(lines) if "failed" in k]
    finally:
        plt.close(fig)


def test_animate_writes_a_gif_with_one_frame_per_stride(run_dir, tmp_path):
    out = tmp_path / "a.gif"
    assert main(["animate", str(run_dir), "--out", str(out), "--stride", "5", "--fps", "4"]) == 0
    n, durations = gif_frames(out)
    assert n == len(range(0, T, 5)) == 5
    assert durations[0] == 250  # ms per frame at 4 fps
    assert [p.name for p in tmp_path.iterdir()] == ["a.gif"]  # no temporary file left
    files = A.animate(run_dir, fps=10, mp4=False)  # default: RUN_DIR/animation.gif, every saved time
    assert files == [str(run_dir / "animation.gif")]
    assert gif_frames(run_dir / "animation.gif")[0] == T


@pytest.mark.parametrize(
    "args,message",
    [
        (["--fps", "0"], "--fps = 0 must be a positive whole number"),
        (["--stride", "-2"], "--stride = -2 must be a positive whole number"),
        (["--out", "x.png"], "must name a .gif file"),
    ],
)
def test_animate_bad_options_get_one_sentence_and_exit_code_2(run_dir, capsys, args, message):
    assert main(["animate", str(run_dir), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_animate_a_folder_without_a_run(tmp_path, capsys):
    assert main(["animate", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "has no trajectory.nc" in err and len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_run_animate_end_to_end(tmp_path):
    cfg = tmp_path / "case.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "out"
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--no-plots", "--animate"]) == 0
    assert gif_frames(out / "animation.gif")[0] == T
    data = A.load_run(out)
    np.testing.assert_array_equal(np.nonzero(data.failed.any(axis=1))[0], np.arange(10, 21))
    assert data.failed[:, 1].sum() == 11 and not data.failed[:, [0, 2]].any()


def test_design3_frame_is_zeta_and_a_lost_vessel_link_is_marked():
    from formation_jax.cases import scenario_from_text

    text = (CONFIGS / "design3_case1.toml").read_text() + '\n[[faults]]\nkind = "link_loss"\nvessels = [3]\nstart = 4.0\n'
    sc = scenario_from_text(text)
    ds = synthetic_dataset()
    zeta = np.column_stack([np.arange(T) * 1.5, np.full(T, 3.0), np.full(T, -0.2)])
    ds["zeta"] = (("time", "dof"), zeta)
    ds["path_point"] = ds["p_d"]
    ds = ds.drop_vars(["x0", "p_d"])
    data = A.frames_of(ds, sc)
    assert data.frame_label == "formation frame zeta"
    np.testing.assert_array_equal(data.frame, zeta)
    np.testing.assert_array_equal(data.p_d, ds.path_point.values)
    np.testing.assert_array_equal(np.nonzero(data.failed[:, 2])[0], np.arange(4, T))
    assert data.fault_names[4][2] == "link lost" and not data.failed[:, :2].any()
