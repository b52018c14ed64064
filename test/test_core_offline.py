"""Offline re-estimation reproduces the in-loop observer exactly."""

import numpy as np

from cartpole_ros.design import design
from cartpole_ros.offline import reestimate
from cartpole_ros.rig import RigParams
from cartpole_ros.simulate import simulate


def test_reestimate_equals_the_loop_observer():
    d = design(RigParams())
    r = simulate(d, 3.0, lambda t: 0.3 if t > 1 else 0.0, initial_state=(0, 0.02, 0, 0))
    out = reestimate(r.t, r.measured, r.t, r.voltage, d.Ad, d.Bd, d.Lp, 12.0, d.rate_hz)
    np.testing.assert_allclose(out.estimate, r.estimate, rtol=0, atol=1e-12)
    assert out.predicted_through == 0


def test_missing_samples_are_predicted_through_and_other_gains_differ():
    d = design(RigParams())
    r = simulate(d, 2.0, 0.0, initial_state=(0, 0.02, 0, 0))
    keep = np.ones(len(r.t), bool)
    keep[100:103] = False  # three samples lost
    out = reestimate(r.t[keep], r.measured[keep], r.t, r.voltage, d.Ad, d.Bd, d.Lp, 12.0, d.rate_hz)
    assert out.predicted_through == 3
    # after the gap the estimate re-converges to the loop's own
    np.testing.assert_allclose(out.estimate[-1], r.estimate[-1], atol=1e-6)
    slow = design(RigParams(), observer_poles=(-10, -11, -12, -13))
    other = reestimate(r.t, r.measured, r.t, r.voltage, slow.Ad, slow.Bd, slow.Lp, 12.0, d.rate_hz)
    assert np.max(np.abs(other.estimate - r.estimate)) > 1e-3
