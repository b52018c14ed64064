"""Discrete full-state observer in current-estimator form (no rclpy, hot path).

Per sample k (see :mod:`cartpole_ros.core.design`)::

    xhat_k|k  = xpred_k + M (y_k - C xpred_k)       # update(y)
    xpred_k+1 = Ad xhat_k|k + Bd u_k                # predict(u)

``C`` selects (x, theta), so ``C xpred`` is just the first two entries.

Start: without an initial estimate the first prediction is the first measurement
with zero velocities, ``xpred_0 = [x_0, theta_0, 0, 0]`` (zero innovation), so a run
does not open with the saturated kick an estimate converging from zero gives (a
jolt of the cart on a real rig).  ``simulate()`` and observer_node use this same
rule, so the ideal loop and the lockstep graph stay equal bit for bit.
Matrices are stored as tuples of tuples: for 4-element vectors plain Python
is several times faster than numpy per call (measured in BENCHMARKS.md).
"""

from __future__ import annotations

import math


def _rows(matrix, shape, name):
    rows = tuple(tuple(float(v) for v in row) for row in matrix)
    if len(rows) != shape[0] or any(len(r) != shape[1] for r in rows):
        got = f"{len(rows)}x{len(rows[0]) if rows else 0}"
        raise ValueError(f"{name} must be {shape[0]}x{shape[1]}, got {got}")
    if not all(math.isfinite(v) for r in rows for v in r):
        raise ValueError(f"{name} has non-finite entries")
    return rows


class DiscreteObserver:
    """Luenberger / Kalman observer for the sampled rig.

    Parameters
    ----------
    Ad : (4, 4) discrete state matrix
    Bd : (4, 1) discrete input matrix (ZOH, volts)
    M : (4, 2) current-estimator gain (``Lp = Ad M`` is the predictor gain)
    x0 : initial prediction of the state; None (default): from the first measurement
    """

    def __init__(self, Ad, Bd, M, x0=None):
        self.set_matrices(Ad, Bd, M)
        self.reset(x0)

    def set_matrices(self, Ad, Bd, M) -> None:
        self._Ad = _rows(Ad, (4, 4), "Ad")
        self._Bd = tuple(r[0] for r in _rows(Bd, (4, 1), "Bd"))
        self._M = _rows(M, (4, 2), "observer gain M")

    def reset(self, x0=None) -> None:
        """Re-initialise: the next :meth:`update` starts from prediction ``x0``
        (None: from that measurement, ``[x, theta, 0, 0]``)."""
        if x0 is None:
            self.from_measurement = True
            self.prediction = self.estimate = (0.0, 0.0, 0.0, 0.0)
            return
        x0 = tuple(float(v) for v in x0)
        if len(x0) != 4:
            raise ValueError(f"initial estimate must have 4 entries, got {len(x0)}")
        if not all(math.isfinite(v) for v in x0):
            raise ValueError(f"initial estimate must be finite, got {x0}")
        self.from_measurement = False
        self.prediction = x0
        self.estimate = x0

    def update(self, x_meas: float, theta_meas: float):
        """Fold measurement y_k into the prediction; returns ``xhat_k|k`` (4-tuple)."""
        if self.from_measurement:
            self.from_measurement = False
            self.prediction = (float(x_meas), float(theta_meas), 0.0, 0.0)
        p = self.prediction
        e0 = x_meas - p[0]
        e1 = theta_meas - p[1]
        M = self._M
        self.estimate = (
            p[0] + M[0][0] * e0 + M[0][1] * e1,
            p[1] + M[1][0] * e0 + M[1][1] * e1,
            p[2] + M[2][0] * e0 + M[2][1] * e1,
            p[3] + M[3][0] * e0 + M[3][1] * e1,
        )
        return self.estimate

    def predict(self, u: float):
        """Propagate the estimate through one sample with voltage ``u`` held."""
        x = self.estimate
        A = self._Ad
        B = self._Bd
        self.prediction = tuple(
            A[i][0] * x[0] + A[i][1] * x[1] + A[i][2] * x[2] + A[i][3] * x[3] + B[i] * u for i in range(4)
        )
        # Until the next measurement arrives the best estimate is the prediction
        # (this is what "predicting through" a missing sample publishes).
        return self.prediction

    def skip(self, u: float):
        """A sample was missed: no measurement to fold in; predict one more period."""
        if self.from_measurement:
            return self.prediction  # nothing measured yet: the first measurement starts it
        self.estimate = self.prediction
        return self.predict(u)
