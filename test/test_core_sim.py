"""The ideal closed-loop simulation (the yardstick for the ROS graph)."""

import numpy as np
import pytest

from cartpole_ros.core.controller import StateFeedbackController
from cartpole_ros.core.design import design
from cartpole_ros.core.observer import DiscreteObserver
from cartpole_ros.core.rig import RigParams
from cartpole_ros.core.simulate import simulate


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


def _below_one_percent_from(t: np.ndarray, norm: np.ndarray, e0: float) -> float:
    """The first sample time from which ``norm`` stays below 1 % of ``e0``."""
    above = np.flatnonzero(norm >= 0.01 * e0)
    return float(t[above[-1] + 1])


def test_observer_peaking_figures_of_design_md():
    """docs/design.md: position error below 1 % within 0.148 s, full state after 0.256 s, peak ~15x.

    Checked twice: on the nonlinear simulated loop (what the doc describes), and on the
    observer's error recursion written out here with numpy matrices,
    e_k+1|k+1 = (I - M C) Ad e_k|k, e_0|0 = (I - M C) e_0|-1, which holds exactly for a linear
    plant and needs neither the simulator nor the observer class.
    """
    d = design(RigParams())
    x0 = np.array([0.05, 0.02, 0.0, 0.0])
    e0 = float(np.linalg.norm(x0))
    r = simulate(d, 0.5, 0.0, initial_state=tuple(x0), initial_estimate=(0, 0, 0, 0), physics_rate_hz=5000.0,
                 quantise=False)
    err = r.state - r.estimate
    sim_pos = _below_one_percent_from(r.t, np.linalg.norm(err[:, :2], axis=1), e0)
    sim_full = _below_one_percent_from(r.t, np.linalg.norm(err, axis=1), e0)
    sim_peak = float(np.linalg.norm(err, axis=1).max()) / e0

    gain = np.eye(4) - d.M_d @ d.C
    errs = [gain @ x0]
    for _ in range(r.t.size - 1):
        errs.append(gain @ d.Ad @ errs[-1])
    lin = np.array(errs)
    t = np.arange(lin.shape[0]) / d.rate_hz
    lin_pos = _below_one_percent_from(t, np.linalg.norm(lin[:, :2], axis=1), e0)
    lin_full = _below_one_percent_from(t, np.linalg.norm(lin, axis=1), e0)
    lin_peak = float(np.linalg.norm(lin, axis=1).max()) / e0

    for pos, full, peak in ((sim_pos, sim_full, sim_peak), (lin_pos, lin_full, lin_peak)):
        assert pos == pytest.approx(0.148, abs=1e-9)  # to the sample (2 ms)
        assert full == pytest.approx(0.256, abs=1e-9)
        assert round(peak) == 15  # "~15x the initial estimation error"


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
