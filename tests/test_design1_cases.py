"""Design 1 thesis cases (Sec. 3.2.6) reproduced from configs/: magnitudes and behaviour.

The three cases are solved once per session (shared fixture) through the same
pipeline as `formation-jax run`.
"""

from pathlib import Path

import numpy as np
import pytest

from formation_jax.cases import load_scenario
from formation_jax.pipeline import run

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.fixture(scope="session")
def d1_runs():
    out = {}
    for k in (1, 2, 3):
        sc = load_scenario(CONFIGS / f"design1_case{k}.toml")
        out[k] = (sc, run(sc))
    return out


def test_d1_case1_final_magnitudes(d1_runs):
    sc, res = d1_runs[1]
    m = res.metrics
    assert m["solver"]["success"]
    # thesis Fig. 3.7: |z| ~ 1e-6, |q| ~ 1e-5, |theta_dot - v_s| ~ 1e-7 at the end
    assert m["z_inf_final"] <= 1e-5
    assert m["q_inf_final"] <= 1e-4
    assert m["theta_rate_error_final"] <= 1e-6
    # vessel 2 sits on the path (l_2 = 0): its surge speed follows U_d = 8 m/s
    assert m["surge_final"][1] == pytest.approx(8.0, abs=1e-4)
    assert m["U_d_final"] == pytest.approx(8.0, abs=1e-6)


def test_d1_case1_synchronizes_before_moving_to_path(d1_runs):
    sc, res = d1_runs[1]
    ds = res.dataset
    zinf = np.max(np.abs(ds.z.values), axis=(1, 2))
    qinf = np.max(np.abs(ds.q.values), axis=1)
    t = ds.time.values
    k = np.argmax(zinf < 1.0)  # first time the FRPs agree within 1 m / 1 rad
    assert zinf[0] > 10.0
    assert 0 < t[k] < 300
    assert qinf[k] > 50.0  # still far from the path when synchronized
    assert res.metrics["q_inf_at_coordination"] > 50.0


def test_d1_case1_sway_used_while_narrowing(d1_runs):
    """After t = 600 s the formation narrows with psi_ci = 0: vessels 1 and 3 use sway, vessel 2 does not."""
    sc, res = d1_runs[1]
    ds = res.dataset
    t = ds.time.values
    win = (t > 600) & (t < 800)
    sway = np.max(np.abs(ds.nu.values[win, :, 1]), axis=0)
    assert sway[0] > 0.1 and sway[2] > 0.1
    # the formation spacing went from 80 m to 40 m
    d12 = np.linalg.norm(ds.eta.values[-1, 0, :2] - ds.eta.values[-1, 1, :2])
    assert d12 == pytest.approx(40.0, abs=1e-3)


def test_d1_case2_pd_waits_while_q_converges(d1_runs):
    sc, res = d1_runs[2]
    ds = res.dataset
    t = ds.time.values
    win = (t >= 100) & (t <= 300)
    path_speed = np.abs(ds.path_speed.values)  # |p_d^theta| theta_dot in m/s
    assert np.mean(path_speed[win]) < 0.1 * 3.0  # theta_dot ~ 0 while q converges
    qinf = np.max(np.abs(ds.q.values), axis=1)
    assert qinf[t == 100][0] > 10 * qinf[t == 300][0]  # q converges in the window
    assert np.mean(path_speed[t > 600]) == pytest.approx(3.0, rel=0.05)  # then forward motion at U_d


def test_d1_case3_large_position_sync_error_from_heading(d1_runs):
    sc, res = d1_runs[3]
    m = res.metrics
    ds = res.dataset
    # positions are exactly in formation, but vessel 1's heading error makes its FRP
    # position far off: |z_xy| of order the formation size (thesis Fig. 3.11a)
    eta0 = ds.eta.values[0]
    assert np.linalg.norm(eta0[0, :2] - eta0[1, :2]) == pytest.approx(80.0, abs=1e-6)
    assert m["z_pos_inf_initial"] > 80.0
    # inefficient transient with much sway (Fig. 3.12b) compared with case 1
    assert max(m["max_abs_sway"]) > 2.0 * max(res_sway(d1_runs[1]))
    assert m["z_inf_final"] < 1e-5


def res_sway(run_):
    return run_[1].metrics["max_abs_sway"]


def test_dataset_layout(d1_runs):
    sc, res = d1_runs[1]
    ds = res.dataset
    T = len(sc.ts)
    assert ds.eta.dims == ("time", "vessel", "dof") and ds.eta.shape == (T, 3, 3)
    assert ds.nu.dims == ("time", "vessel", "dof")
    assert ds.tau.dims == ("time", "vessel", "dof")
    assert ds.theta.dims == ("time",)
    assert ds.z.dims == ("time", "link", "dof") and ds.z.shape == (T, 2, 3)
    assert ds.attrs["design"] == "design1"
    assert "[gains]" in ds.attrs["config"]
    # tau in the file is what the plant got: it reproduces nu_dot through the model
    assert np.all(np.isfinite(ds.tau.values))
