"""The reproduction table's criteria rows of a shortened run (no solves)."""

from types import SimpleNamespace

import numpy as np
import pytest

from formation_jax.cases import design1, design3
from formation_jax.summary import NOT_EVALUATED, threshold_rows

pytestmark = pytest.mark.unit  # no solve (tests/conftest.py)


def _case(thesis, t_final, **options):
    return SimpleNamespace(case="X", thesis=thesis, ts=np.linspace(0.0, t_final, 11), options=options)


def test_a_criterion_whose_window_is_beyond_a_shortened_horizon_is_not_evaluated():
    passing = {"z_inf_final": 1e-7, "q_inf_final": 1e-6, "theta_rate_error_final": 1e-8, "path_speed_mean_window": 0.1}
    full = threshold_rows(_case(design1.THESIS["D1-1"], 1000.0), passing)
    assert [r[4] for r in full] == ["yes", "yes", "yes"]
    short = threshold_rows(_case(design1.THESIS["D1-1"], 200.0), passing)
    assert [r[3] for r in short] == [NOT_EVALUATED] * 3 and [r[4] for r in short] == ["", "", ""]
    assert short[0][1] == "z_inf_final (<= 1e-05)"
    # D1-2: the mean over report.window = [100, 300] s needs the run to reach 300 s
    window = design1.THESIS["D1-2"]
    assert threshold_rows(_case(window, 250.0, window=[100.0, 300.0]), passing)[0][3] == NOT_EVALUATED
    assert threshold_rows(_case(window, 800.0, window=[100.0, 300.0]), passing)[0][4] == "yes"
    # Design 3: travel of F before coordination, in a run that never coordinates
    m = {"frame_travel_before_coordination_m": 1.0, "coordination_time_s": float("inf")}
    row = [r for r in threshold_rows(_case(design3.THESIS["D3-1"], 1200.0), m) if r[1].startswith("frame_travel")][0]
    assert row[3] == NOT_EVALUATED
    m["coordination_time_s"] = 150.0
    row = [r for r in threshold_rows(_case(design3.THESIS["D3-1"], 1200.0), m) if r[1].startswith("frame_travel")][0]
    assert row[4] == "yes"


def test_a_chapter4_bound_after_t_is_not_evaluated_before_t():
    thesis = {"z_inf_max_after": ("<= 1.6 after 500 s (Fig. 4.2a)", 1.6)}
    assert threshold_rows(_case(thesis, 400.0), {"z_inf_max_after": float("nan"), "after_s": 500.0})[0][3] == NOT_EVALUATED
    assert threshold_rows(_case(thesis, 1000.0), {"z_inf_max_after": 1.0, "after_s": 500.0})[0][4] == "yes"
    assert threshold_rows(_case(thesis, 1000.0), {"z_inf_max_after": 2.0, "after_s": 500.0})[0][4] == "NO"


def test_error_figure_has_mathtext_norms_and_a_unit(tmp_path, monkeypatch):
    import xarray as xr

    from formation_jax import plotting as P

    figs = []
    monkeypatch.setattr(P, "save", lambda fig, path: figs.append(fig) or str(path))
    t = np.linspace(0.0, 10.0, 11)
    ds = xr.Dataset({"z": (("time", "link", "dof"), np.exp(-t)[:, None, None] * np.ones((1, 2, 3))),
                     "q": (("time", "dof"), np.exp(-2 * t)[:, None] * np.ones((1, 3)))},
                    coords={"time": t})
    P.sync_path_errors(ds, tmp_path / "errors.png", "title", bounds={P.Z_INF + " max": (0.5, 2.0)})
    ax = figs[0].axes[0]
    assert ax.get_ylabel() == "largest entry [m or rad]" and ax.get_xlabel() == "time [s]"
    labels = [line.get_label() for line in ax.get_lines()]
    assert labels == [r"$|z|_\infty$", r"$|q|_\infty$", r"$|z|_\infty$ max (thesis)"]
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), np.exp(-t))

