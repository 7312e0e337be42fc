"""Metrics by hand: made-up series whose values are known (unit tier: no solve)."""

import jax.numpy as jnp
import numpy as np
import pytest

from formation_jax.closed_loop import Observation
from formation_jax.metrics import converge
from formation_jax.metrics.smooth import PEAK_POWER, smooth_min_distance


@pytest.mark.unit
def test_convergence_metrics_by_hand():
    """metrics.converge on a made-up series: the formation error 3, 2, 0.05, 0.2, 0.05, 0.01 at
    t = 0..5 s is below 0.1 for good from t = 4 s; the path error 5, 4, 3, 0.5, 0.4, 0.3 below 1
    from t = 3 s, and 0.4 at coordination. A threshold never met gives inf and NaN."""
    ts = jnp.arange(6.0)
    one = jnp.ones(6)
    obs = Observation(min_distance=one * 50.0, pair=jnp.zeros((6, 2)),
                      formation_error=jnp.array([3.0, 2.0, 0.05, 0.2, 0.05, 0.01]),
                      path_error=jnp.array([5.0, 4.0, 3.0, 0.5, 0.4, 0.3]), path_following=one, at_limit=0 * one)
    c = converge(ts, obs, 0.1, 1.0).as_dict()
    assert c == {"formation_error_initial": 3.0, "formation_error_final": 0.01, "formation_error_max": 3.0,
                 "path_error_final": 0.3, "path_error_max": 5.0, "coordination_time": 4.0,
                 "path_error_at_coordination": 0.4, "path_convergence_time": 3.0}
    c = converge(ts, obs, 0.001, 1.0).as_dict()
    assert c["coordination_time"] == float("inf") and c["path_error_at_coordination"] != c["path_error_at_coordination"]



@pytest.mark.unit
def test_smooth_minimum_distance_over_the_window_after_the_fault():
    """Two pairs at four times; the closest approach (5 m) is at t = 0, before the fault at t = 2:
    min_distance_smooth follows it, min_distance_after_fault_smooth the minimum from t = 2 on (20 m),
    within the power mean's bound x_min N^(1/p) for the N = 4 distances in the window."""
    d = jnp.array([[5.0, 50.0], [30.0, 60.0], [20.0, 40.0], [25.0, 45.0]])
    w = jnp.array([0.0, 0.0, 1.0, 1.0])
    whole, after = float(smooth_min_distance(d)), float(smooth_min_distance(d, w))
    assert 5.0 <= whole <= 5.0 * 8 ** (1 / PEAK_POWER)
    assert 20.0 <= after <= 20.0 * 4 ** (1 / PEAK_POWER)
    assert float(smooth_min_distance(d, jnp.ones(4))) == pytest.approx(whole, rel=1e-14)
    assert np.isinf(float(smooth_min_distance(jnp.zeros((4, 0)), w)))  # one vessel: no pairs
