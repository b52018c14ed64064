"""Offline re-estimation reproduces the in-loop observer exactly."""

import numpy as np

from cartpole_ros.core.design import design
from cartpole_ros.core.offline import reestimate
from cartpole_ros.core.rig import RigParams
from cartpole_ros.core.simulate import simulate


def predictor_observer(Ad, Bd, C, Lp, y, u, x0=None) -> np.ndarray:
    """The estimates x_k|k, written out with numpy matrices (neither DiscreteObserver nor M).

    Predictor form: x_k+1|k = Ad x_k|k-1 + Bd u_k + Lp (y_k - C x_k|k-1); the current
    estimate follows from the next prediction, x_k|k = Ad^-1 (x_k+1|k - Bd u_k).
    ``x0`` None: the first prediction is the first measurement with zero velocities.
    """
    pred = np.array([y[0][0], y[0][1], 0.0, 0.0] if x0 is None else x0, dtype=float)
    out = np.empty((len(y), 4))
    for k in range(len(y)):
        nxt = Ad @ pred + Bd[:, 0] * u[k] + Lp @ (np.asarray(y[k]) - C @ pred)
        out[k] = np.linalg.solve(Ad, nxt - Bd[:, 0] * u[k])
        pred = nxt
    return out


def test_reestimate_equals_an_observer_written_out():
    d = design(RigParams())
    r = simulate(d, 3.0, lambda t: 0.3 if t > 1 else 0.0, initial_state=(0, 0.02, 0, 0))
    out = reestimate(r.t, r.measured, r.t, r.voltage, d.Ad, d.Bd, d.Lp, 12.0, d.rate_hz)
    expected = predictor_observer(d.Ad, d.Bd, d.C, d.Lp, r.measured, np.clip(r.voltage, -12, 12))
    np.testing.assert_allclose(out.estimate, expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.estimate, expected, rtol=0, atol=1e-9)  # and so does the loop's own observer
    assert out.predicted_through == 0
    assert np.ptp(expected[:, 0]) > 0.05  # not vacuous: the cart moved
    # a given initial estimate is used as given
    zero = reestimate(r.t, r.measured, r.t, r.voltage, d.Ad, d.Bd, d.Lp, 12.0, d.rate_hz,
                      initial_estimate=(0.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(zero.estimate, predictor_observer(d.Ad, d.Bd, d.C, d.Lp, r.measured, np.clip(
        r.voltage, -12, 12), x0=(0.0, 0.0, 0.0, 0.0)), rtol=0, atol=1e-9)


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
