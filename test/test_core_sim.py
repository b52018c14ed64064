"""The ideal closed-loop simulation (the yardstick for the ROS graph)."""

import time

import numpy as np
import pytest

from cartpole_ros.controller import StateFeedbackController
from cartpole_ros.design import design
from cartpole_ros.observer import DiscreteObserver
from cartpole_ros.rig import RigParams
from cartpole_ros.simulate import simulate


@pytest.mark.parametrize("q1", [1.0, 5.0, 15.0])
def test_one_metre_step_settles_with_small_angle(q1):
    d = design(RigParams(), (q1, 1, 0, 0))
    # Ideal sensors: the yardstick is the design itself, not the encoder resolution
    # (quantised runs are characterised in docs/design.md).
    r = simulate(d, 40.0, 1.0, initial_state=(0, 0, 0, 0), physics_rate_hz=2000.0, quantise=False)
    assert abs(r.state[-1, 0] - 1.0) < 0.005
    assert np.max(np.abs(r.state[:, 1])) < 0.05
    assert np.all(np.abs(r.voltage) <= 12.0)


def test_without_pregain_the_cart_misses_the_reference():
    # Fig. 8 of the paper: u = r - K x does not track (here x -> r / K_x = -r / sqrt(q1)).
    d = design(RigParams(), (5, 1, 0, 0))
    r = simulate(d, 40.0, 1.0, initial_state=(0, 0, 0, 0), physics_rate_hz=2000.0, quantise=False, use_pregain=False)
    assert abs(r.state[-1, 0] - 1.0 / d.Kd[0, 0]) < 0.01


def test_estimation_error_falls_below_one_percent_in_200_ms():
    d = design(RigParams())
    x0 = (0.05, 0.02, 0.0, 0.0)
    r = simulate(d, 0.5, 0.0, initial_state=x0, initial_estimate=(0, 0, 0, 0), physics_rate_hz=5000.0, quantise=False)
    err = r.state - r.estimate
    e0 = np.linalg.norm(x0)
    k = int(round(0.2 * d.rate_hz))
    # Position error (x, theta): below 1 % of the initial error from 0.2 s on (measured: from 0.148 s).
    pos = np.linalg.norm(err[:, :2], axis=1)
    assert np.all(pos[k:] < 0.01 * e0), f"max position error after 0.2 s: {pos[k:].max() / e0:.4%}"
    # Full state: the velocity estimates peak (about 15x the initial error, four fast poles)
    # and the full error norm needs 0.26 s to fall below 1 %: documented in docs/design.md.
    full = np.linalg.norm(err, axis=1)
    assert full.max() > 5 * e0
    assert np.all(full[int(0.3 * d.rate_hz):] < 0.01 * e0)


def test_observer_loop_equals_state_feedback_from_a_correct_estimate():
    d = design(RigParams())
    x0 = (0.1, 0.03, 0.0, 0.0)
    a = simulate(d, 5.0, 0.5, initial_state=x0, initial_estimate=x0, plant="linear", use_observer=True)
    b = simulate(d, 5.0, 0.5, initial_state=x0, initial_estimate=x0, plant="linear", use_observer=False)
    assert np.max(np.abs(a.state - b.state)) < 1e-9
    assert np.max(np.abs(a.voltage - b.voltage)) < 1e-9
    # and the difference is not vacuous: the loop moved
    assert np.ptp(a.state[:, 0]) > 0.1


def test_wrong_estimate_differs_from_state_feedback():
    d = design(RigParams())
    x0 = (0.1, 0.03, 0.0, 0.0)
    a = simulate(d, 1.0, 0.0, initial_state=x0, initial_estimate=(0, 0, 0, 0), plant="linear")
    b = simulate(d, 1.0, 0.0, initial_state=x0, initial_estimate=x0, plant="linear", use_observer=False)
    assert np.max(np.abs(a.voltage - b.voltage)) > 0.1


def test_hot_path_classes_match_numpy():
    d = design(RigParams())
    obs = DiscreteObserver(d.Ad, d.Bd, d.M_d, (0.01, 0.02, 0.1, -0.2))
    ctl = StateFeedbackController(d.Kd[0], d.Nbar_d, 12.0)
    xp = np.array([0.01, 0.02, 0.1, -0.2])
    y = (0.012, 0.018)
    xh = xp + d.M_d @ (np.array(y) - d.C @ xp)
    np.testing.assert_allclose(obs.update(*y), xh, rtol=1e-13)
    u = d.Nbar_d * 0.3 - (d.Kd @ xh).item()
    assert ctl.command(obs.estimate, 0.3) == pytest.approx(float(np.clip(u, -12, 12)), rel=1e-13)
    np.testing.assert_allclose(obs.predict(u), d.Ad @ xh + d.Bd[:, 0] * u, rtol=1e-13)
    with pytest.raises(ValueError, match="4x2"):
        DiscreteObserver(d.Ad, d.Bd, d.M_d[:3])
    with pytest.raises(ValueError, match="4 entries"):
        ctl.set_gains([1, 2, 3], 1.0)
