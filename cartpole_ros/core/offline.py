"""Offline re-estimation (no rclpy): run the discrete observer over recorded
measurements and the voltages that answered them, without ROS timing.

This is how a user tunes ``L`` from a recording of the real rig: record once,
re-run the observer with any gains file, compare.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cartpole_ros.core.controller import clamp
from cartpole_ros.core.observer import DiscreteObserver


@dataclass
class Reestimate:
    """Per-measurement arrays: stamps (s), estimates (n, 4), voltages used (n,), skipped count."""

    stamp: np.ndarray
    estimate: np.ndarray
    voltage: np.ndarray
    predicted_through: int


def reestimate(
    meas_stamp: np.ndarray,
    meas_xy: np.ndarray,
    cmd_stamp: np.ndarray,
    cmd_voltage: np.ndarray,
    Ad: np.ndarray,
    Bd: np.ndarray,
    L: np.ndarray,
    voltage_limit: float,
    rate_hz: float,
    initial_estimate=None,
) -> Reestimate:
    """Re-run the observer of the gains file over a recording.

    Parameters
    ----------
    meas_stamp : (n,) sample stamps of /cartpole/joint_states, s
    meas_xy : (n, 2) measured x (m), theta (rad)
    cmd_stamp, cmd_voltage : (m,) stamps and volts of /cartpole/voltage_cmd (the stamp is the
        sample a command answers)
    Ad, Bd, L : discrete model (4x4, 4x1) and predictor gain (4x2) of the gains file
    voltage_limit : V; commands are clamped as the plant applies them
    rate_hz : loop rate; a stamp gap above 1.5 periods is predicted through
    initial_estimate : first prediction; None (as observer_node without the parameter): the
        first measurement with zero velocities

    The voltage used after sample k is the command that answered sample k, or, when
    none did, the last applied one (what the plant held).
    """
    order = np.argsort(meas_stamp, kind="stable")
    meas_stamp = np.asarray(meas_stamp, dtype=float)[order]
    meas_xy = np.asarray(meas_xy, dtype=float)[order]
    answers = {}
    for s, v in zip(np.asarray(cmd_stamp, dtype=float), np.asarray(cmd_voltage, dtype=float)):
        if math.isfinite(v):
            answers.setdefault(round(float(s) * 1e9), v)  # first answer wins, as in the plant
    M = np.linalg.solve(Ad, L)
    observer = DiscreteObserver(Ad, Bd, M, initial_estimate)
    period = 1.0 / rate_hz
    n = len(meas_stamp)
    est = np.empty((n, 4))
    used = np.empty(n)
    applied = 0.0
    skipped = 0
    last = None
    for k in range(n):
        t = meas_stamp[k]
        if last is not None:
            missing = int(round((t - last) / period)) - 1
            for _ in range(max(0, missing)):
                observer.skip(applied)
                skipped += 1
        est[k] = observer.update(meas_xy[k, 0], meas_xy[k, 1])
        v = answers.get(round(float(t) * 1e9))
        if v is not None:
            applied = clamp(v, voltage_limit)
        used[k] = applied
        observer.predict(applied)
        last = t
    return Reestimate(meas_stamp, est, used, skipped)
