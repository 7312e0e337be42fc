"""Thesis Chapter 4 failure cases (Sec. 4.2.2, 4.2.3) and the paper of Appendix D, from configs/.

Fast tests run a case's config on a short horizon (text edits of the config, named in each
test); the slow ones solve every Chapter 4 config once (module-scoped cache) through the same
pipeline as `formation-jax reproduce` and check what the thesis reports, beside the numbers
an independent physical model gave (issue 7, "Facts measured here"; docs/chapter4.md).
"""

from pathlib import Path

import numpy as np
import pytest

from formation_jax.cases import load_scenario, scenario_from_text
from formation_jax.metrics import ground_velocity
from formation_jax.pipeline import run, write_outputs
from formation_jax.summary import write_summary

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def text_of(stem, **replace):
    """The config text of configs/<stem>.toml with literal replacements (old -> new)."""
    text = (CONFIGS / f"{stem}.toml").read_text()
    for old, new in replace.values():
        assert old in text, old
        text = text.replace(old, new)
    return text


def short(stem, t_final, **replace):
    return scenario_from_text(text_of(stem, horizon=("t_final = 1000.0", f"t_final = {t_final}"), **replace))


@pytest.fixture(scope="module")
def solved():
    """configs/<stem>.toml solved once per module: (Scenario, RunResult)."""
    cache = {}

    def get(stem):
        if stem not in cache:
            sc = load_scenario(CONFIGS / f"{stem}.toml")
            cache[stem] = (sc, run(sc, check=False))
        return cache[stem]

    return get


# ------------------------------------------------------------------ fast: short horizons
def assert_surge_limited(res, vessel, u_max):
    """The limited vessel's surge never exceeds u_max (up to the integration tolerance), it
    reaches the limit, the limit only ever removes surge thrust, and nothing else is altered."""
    ds, m = res.dataset, res.metrics
    u = ds.nu.values[:, vessel, 0]
    # the hard limit switches the surge thrust off once u reaches u_max; u overshoots by what the
    # step that crosses it carries (measured: up to 2.2e-4 m/s on design2_saturation_windup)
    assert u.max() <= u_max + 5e-4
    assert u.max() >= u_max - 0.02  # it did saturate (band 0.02 m/s)
    # per vessel, NaN for the vessels the limit does not touch
    assert m["surge_max_limited"][vessel] == pytest.approx(u.max())
    assert np.isnan([x for i, x in enumerate(m["surge_max_limited"]) if i != vessel]).all()
    assert m["time_at_limit"] > 0.0
    tau, cmd = ds.tau.values, ds.tau_command.values
    assert np.all(tau[:, vessel, 0] <= cmd[:, vessel, 0] + 1e-9 * (1 + np.abs(cmd[:, vessel, 0])))
    assert np.array_equal(tau[:, vessel, 1:], cmd[:, vessel, 1:])  # sway and yaw untouched
    others = [i for i in range(tau.shape[1]) if i != vessel]
    assert np.array_equal(tau[:, others], cmd[:, others])


def test_design1_surge_limit_short_horizon():
    """design1_saturation.toml with u_max = 1.5 m/s over 150 s: vessel 3 (2.9 m/s at 100 s
    without the limit) is held at 1.5 m/s for part of the run."""
    sc = short("design1_saturation", 150.0, u=("u_max = 5.0", "u_max = 1.5"), after=("after = 500.0", "after = 0.0"))
    res = run(sc)
    assert_surge_limited(res, 2, 1.5)
    m = res.metrics
    assert m["limited_vessels"] == [3] and m["u_max"] == 1.5
    assert 0.0 < m["limited_fraction_after"] < 1.0


def test_design2_estimator_freeze_short_horizon():
    """design2_saturation.toml with u_max = 1.5 m/s over 150 s, vessel 3's estimator frozen from
    100 s, against the same scenario with the freeze starting after the horizon (start = 1e6 s:
    the same compiled solve). Frozen, b_hat_3 stays at its 100 s value while vessels 1 and 2 keep
    estimating; left on, b_hat_3 keeps integrating the saturated tracking error (3.81)."""
    kw = dict(u=("u_max = 5.0", "u_max = 1.5"), after=("after = 500.0", "after = 0.0"))
    frozen = run(short("design2_saturation", 150.0, start=("start = 500.0", "start = 100.0"), **kw))
    on = run(short("design2_saturation", 150.0, start=("start = 500.0", "start = 1e6"), **kw))
    t = frozen.dataset.time.values
    k = int(np.argmin(np.abs(t - 100.0)))
    bf, bo = frozen.dataset.b_hat.values, on.dataset.b_hat.values
    np.testing.assert_allclose(bf[k:, 2], np.broadcast_to(bf[k, 2], bf[k:, 2].shape), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(frozen.dataset.estimating.values[k + 1:], np.broadcast_to([1.0, 1.0, 0.0], (len(t) - k - 1, 3)))
    assert np.max(np.abs(bf[k:, :2] - bf[k, :2])) > 1.0  # the others still estimate
    assert np.max(np.abs(bo[k:, 2] - bo[k, 2])) > 1e3  # the wind-up: tens of kN within 50 s
    # the same before the freeze (up to the step-size controller landing on the jump time at 100 s)
    np.testing.assert_allclose(bf[: k + 1], bo[: k + 1], rtol=1e-7, atol=1e-6)
    assert frozen.metrics["frozen_vessels"] == [3] and frozen.metrics["frozen_at_s"] == 100.0
    for res in (frozen, on):
        assert_surge_limited(res, 2, 1.5)


# the speed step at 500 s of design3_saturation.toml, dropped on the short horizon (so that the
# scenario has the swap's schedule structure and shares its compiled solve)
STEP = """[[speed.steps]]      # filter not given in the thesis: second order, 0.05 rad/s (as Designs 1, 2)
time = 500.0
U_d = 8.0
filter_order = 2
bandwidth = 0.05
"""
SWAP_SHORT = 130.0  # s: the turn, the coordination and the start of F (sigma_1 >= 0.5 at ~85 s)


@pytest.fixture(scope="module")
def design3_short():
    """Design 3 on 130 s, three scenarios of one compiled solve (the same fault structure: an
    inert surge limit, `vessels = []`, where the case has none): the swap; the swap with F
    fixed (mu_zeta = 1e-15: no gradient optimization); and design3_saturation.toml with
    u_max = 1.5 m/s (vessel 3 reaches 2.2 m/s at 100 s without the limit) and without its
    speed step at 500 s (beyond the horizon)."""
    inert = "[initial]\n"
    limit = '[[faults]]\nkind = "surge_limit"\nvessels = []\nu_max = 5.0\n\n[initial]\n'
    swap_kw = dict(horizon=("t_final = 1000.0", f"t_final = {SWAP_SHORT}"), inert=(inert, limit))
    out = {
        "swap": run(scenario_from_text(text_of("design3_swap", **swap_kw))),
        "fixed": run(scenario_from_text(text_of("design3_swap", mu=("mu_zeta = 2.1021e-5", "mu_zeta = 1e-15"), **swap_kw))),
        "sat": run(short("design3_saturation", SWAP_SHORT, u=("u_max = 5.0", "u_max = 1.5"), after=("after = 500.0", "after = 0.0"),
                         step=(STEP, ""))),
    }
    return out


def test_design3_surge_limit_short_horizon(design3_short):
    assert_surge_limited(design3_short["sat"], 2, 1.5)


def test_design3_swap_turns_frame_by_pi_without_collision(design3_short):
    """Sec. 4.2.3: F rotates by pi at once (within 1 s), the vessels turn by pi on the spot,
    and no two vessels come closer than 79 m (their spacing is 80 m). (By the time F starts along the
    path, sigma_1 >= 0.5, its LOS law has begun to turn it a little further.)"""
    res = design3_short["swap"]
    ds, m = res.dataset, res.metrics
    t = ds.time.values
    turn = ds.zeta.values[:, 2] - ds.zeta.values[0, 2]
    assert abs(abs(turn[t == 1.0][0]) - np.pi) < 0.1
    assert abs(abs(m["frame_turn_rad"]) - np.pi) < 0.2
    np.testing.assert_allclose(np.abs(m["vessel_turn_rad"]), np.pi, atol=0.3)
    assert m["min_distance"] > 79.0 and not m["collision"]
    # the vessels stayed near their start (they only turned): nobody crossed
    assert np.max(np.linalg.norm(ds.eta.values[t <= 60, :, :2] - ds.eta.values[0, :, :2], axis=-1)) < 5.0


def test_design3_swap_with_frame_fixed_collides(design3_short):
    """The thesis's counterfactual: with F fixed the vessels cross and collide (vessels 1 and 3
    run through vessel 2's slot)."""
    m = design3_short["fixed"].metrics
    assert abs(m["frame_turn_rad"]) < 1e-3
    assert m["collision"] and m["min_distance"] < 10.0


def test_failed_solve_is_reported_not_raised(tmp_path):
    """A run that stops early (here max_steps = 40 on design1_saturation.toml) still gets
    metrics, summary rows and figures over the part it solved, as `reproduce` needs for a
    case that may blow up (the wind-up)."""
    sc = short("design1_saturation", 150.0, steps=("atol = 1e-8\n", "atol = 1e-8\nmax_steps = 40\n"),
               after=("after = 500.0", "after = 0.0"))
    res = run(sc, check=False)
    m = res.metrics
    assert not m["solver"]["success"]
    assert not m["solved_to_end"] and 0 < m["solved_until_s"] < 150.0
    assert np.isfinite(m["z_inf_max_after"])  # over the solved part
    rows = sc.module.summary_rows(sc, m)
    solve_row = [r for r in rows if r[1] == "solve"]
    assert solve_row and solve_row[0][4] == "NO" and f"t = {m['solved_until_s']:.0f} s" in solve_row[0][3]
    files = write_outputs(sc, res, tmp_path / "out")
    assert (tmp_path / "out" / "trajectory.nc").is_file() and len(files) == 4
    summary = write_summary([(tmp_path / "out", sc, m, files)], tmp_path / "summary.md")
    assert "stopped at" in Path(summary).read_text()


# ------------------------------------------------------------------ slow: the configs
@pytest.mark.slow
def test_design1_saturation(solved):
    """Sec. 4.2.2.1, Design 1: after 500 s |z|_inf <= 1.6 (thesis; independent model 1.53) and
    |q|_inf below 1 (thesis 0.85; an independent physical limit gives 0.90-0.98: the thesis's
    bound is not met by a physical limit, reported beside it); the formation travels at what
    vessel 3 allows: slower than U_d = 8 m/s whenever vessel 3 is at u_max."""
    sc, res = solved("design1_saturation")
    m = res.metrics
    assert m["solver"]["success"]
    assert m["z_inf_max_after"] <= 1.6
    assert 0.85 < m["q_inf_max_after"] < 1.0
    assert_surge_limited(res, 2, 5.0)
    assert m["limited_fraction_after"] > 0.3
    assert m["formation_speed_while_limited"] < 0.75 * m["U_d_end"]
    assert m["formation_speed_while_limited"] < m["formation_speed_while_free"]
    assert max(m["surge_max_per_vessel_after"][:2]) > 5.0  # vessels 1 and 2 are not limited


@pytest.mark.slow
def test_design2_windup_destabilizes_and_freeze_cures(solved):
    """Sec. 4.2.2.1, Design 2: with vessel 3's estimator frozen after 500 s, |z|_inf <= 3.3 and
    |q|_inf <= 3.0 (thesis); left on, b_hat_3 winds up (|b_tilde_3|_inf above 1e5 N, the size
    of b's own force components) and the errors exceed those bounds, about twice the cured ones."""
    _, cured = solved("design2_saturation")
    _, wind = solved("design2_saturation_windup")
    c, w = cured.metrics, wind.metrics
    assert c["solver"]["success"]
    assert c["z_inf_max_after"] <= 3.3 and c["q_inf_max_after"] <= 3.0
    assert c["b_tilde_inf_max_after_per_vessel"][2] < 1.0  # frozen at its converged value
    assert w["b_tilde_inf_max_after_per_vessel"][2] > 1e5
    assert w["z_inf_max_after"] > 1.5 * c["z_inf_max_after"] and w["z_inf_max_after"] > 3.3
    assert w["q_inf_max_after"] > 3.0
    assert max(w["s1_inf_max_after_per_vessel"]) > 2.0 * max(c["s1_inf_max_after_per_vessel"])
    for res in (cured, wind):
        assert_surge_limited(res, 2, 5.0)


@pytest.mark.slow
def test_design3_saturation(solved):
    """Sec. 4.2.2.1, Design 3: after 500 s |z1|_inf <= 1.65, |zeta3 - psi_los| <= 0.01 rad,
    |s| <= 0.35 m, |e| <= 0.3 m; F slower than U_d while vessel 3 is at u_max."""
    _, res = solved("design3_saturation")
    m = res.metrics
    assert m["solver"]["success"]
    assert m["z1_inf_max_after"] <= 1.65
    assert m["zeta3_tilde_max_after"] <= 0.01
    assert m["along_track_max_after"] <= 0.35 and m["cross_track_max_after"] <= 0.3
    assert_surge_limited(res, 2, 5.0)
    assert m["formation_speed_while_limited"] < 0.75 * m["U_d_end"]


def drift(res, vessel=0):
    """(t, speed over ground, course [deg]) of a vessel, from the saved eta and nu."""
    ds = res.dataset
    v = ground_velocity(ds.eta.values[:, vessel], ds.nu.values[:, vessel])
    return ds.time.values, np.hypot(v[:, 0], v[:, 1]), np.degrees(np.arctan2(v[:, 1], v[:, 0])) % 360


@pytest.mark.slow
def test_design1_blackout(solved):
    """Sec. 4.2.2.2, Design 1: the others abandon the path (sigma_2 -> 0) and keep the formation
    around the drifting vessel 1. Independent model: peak |z|_inf ~11 m near 660 s, 3.7 m at
    1000 s, 2.6 m at 1500 s, never closer than ~49 m; vessel 1 drifts NE (43-54 deg) at 0.2 m/s."""
    _, res = solved("design1_blackout")
    ds, m = res.dataset, res.metrics
    t = ds.time.values
    assert m["solver"]["success"]
    assert np.all(ds.tau.values[t >= 550, 0] == 0.0) and np.any(ds.tau_command.values[t >= 550, 0] != 0.0)
    z = np.max(np.abs(ds.z.values), axis=(1, 2))
    assert 9.0 < m["z_inf_max_after"] < 13.0 and 620 <= m["z_inf_max_after_time_s"] <= 700
    assert 3.0 < z[t == 1000][0] < 4.5 and 2.0 < z[-1] < 3.2
    assert m["min_distance"] > 45.0
    assert m["path_following_min_after"] < 1e-6  # the path is forgotten
    assert m["spacing_error_end"] < 3.0  # 80 m spacing kept within a few metres
    tt, sp, crs = drift(res)
    assert 0.15 < sp[tt == 1000][0] < 0.3
    assert np.all((crs[tt > 560] > 40.0) & (crs[tt > 560] < 56.0))


@pytest.mark.slow
def test_paper_blackout(solved):
    """Appendix D: vessel 1 is ~1250 m east at 550 s (independent model: 1211 m); it then
    coasts south-east (course 127-143 deg) with its speed decaying like 1/t: 2.8 m/s at 550 s,
    ~0.6 near 700 s, 0.3 at 900 s. Without thrust, m_11 u_dot = -d_u |u| u: 1/u grows at
    d_u/m_11 (Appendix B). |z| spikes to 11-16 m, then settles near 2.6 m."""
    _, res = solved("paper_blackout")
    m = res.metrics
    assert m["solver"]["success"]
    assert 1150.0 < m["failed_east_at_fault"] < 1300.0
    tt, sp, crs = drift(res)
    assert sp[tt == 550][0] == pytest.approx(2.8, abs=0.15)
    assert sp[tt == 700][0] == pytest.approx(0.6, abs=0.1)
    assert sp[tt == 900][0] == pytest.approx(0.3, abs=0.05)
    after = tt > 550
    assert np.all((crs[after] > 120.0) & (crs[after] < 150.0))  # south-east
    assert m["failed_inverse_surge_slope"] == pytest.approx(m["failed_inverse_surge_slope_model"], rel=0.1)
    assert 11.0 < m["z_inf_max_after"] < 17.0 and 2.0 < m["z_inf_end"] < 3.2
    assert m["spacing_error_end"] < 3.0


@pytest.mark.slow
def test_design2_blackout_kept_reasonably_less_smooth(solved):
    """Sec. 4.2.2.2, Design 2 (b = 0): the formation is kept reasonably, its errors come from
    vessel 1's tracking error, and the healthy vessels' surge is less smooth than Design 1's
    (stop-and-go): more reversals of their surge acceleration."""
    _, d2 = solved("design2_blackout")
    _, d1 = solved("design1_blackout")
    m = d2.metrics
    assert m["solver"]["success"]
    assert m["spacing_error_max_after"] < 15.0 and m["min_distance"] > 45.0
    s1 = m["s1_inf_max_after_per_vessel"]
    assert s1[0] > 3.0 * max(s1[1:])  # vessel 1 out of its virtual vessel's track

    def reversals(res):
        t = res.dataset.time.values
        du = np.diff(res.dataset.nu.values[t >= 550, 1:, 0], axis=0)
        return int(np.sum(np.diff(np.sign(du), axis=0) != 0))

    assert reversals(d2) > 2 * reversals(d1)


@pytest.mark.slow
def test_design3_blackout_positions_kept_headings_not(solved):
    """Sec. 4.2.2.2, Design 3: the positions stay in formation around the drifting vessel,
    the relative headings do not (Design 1 keeps both). Measured here the positions are kept
    less tightly than the thesis's Fig. 4.20 suggests: spacing errors up to ~20 m of the 80 m
    (the gradient law trades vessel 1's heading error against the position errors), with no
    two vessels closer than 79 m after the blackout; the relative headings are off by ~0.9 rad."""
    _, d3 = solved("design3_blackout")
    _, d1 = solved("design1_blackout")
    m = d3.metrics
    assert m["solver"]["success"]
    ds = d3.dataset
    after = ds.time.values >= 550
    eta = ds.eta.values[after]
    gaps = [np.linalg.norm(eta[:, i, :2] - eta[:, j, :2], axis=-1).min() for i, j in ((0, 1), (0, 2), (1, 2))]
    assert min(gaps) > 70.0
    assert m["spacing_error_end"] < 25.0
    assert m["relative_heading_error_end"] > 0.3
    assert d1.metrics["relative_heading_error_end"] < 0.05
    assert m["relative_heading_error_end"] > 10 * d1.metrics["relative_heading_error_end"]


def test_damping_frame_config_key():
    """[gains] damping_frame selects the form of Design 1's damping: the paper case is built in
    the Earth frame, the thesis cases in the body frame (default); a bad value gets one sentence."""
    from formation_jax.config import ConfigError

    assert load_scenario(CONFIGS / "paper_blackout.toml").design.damping_frame == "earth"
    assert load_scenario(CONFIGS / "design1_blackout.toml").design.damping_frame == "body"
    bad = text_of("paper_blackout", frame=('damping_frame = "earth"', 'damping_frame = "world"'))
    with pytest.raises(ConfigError, match=r"^gains\.damping_frame = 'world' is not valid; expected one of 'body', 'earth'$"):
        scenario_from_text(bad)
    d2 = text_of("design2_blackout", frame=("[gains]\n", '[gains]\ndamping_frame = "earth"\n'))
    with pytest.raises(ConfigError, match=r"gains\.damping_frame is not a known key"):
        scenario_from_text(d2)
