"""State feedback with pre-gain, ``u = Nbar r - K xhat``, clamped (no rclpy, hot path)."""

from __future__ import annotations

import math

import numpy as np


class StateFeedbackController:
    """Parameters
    ----------
    K : 4 gains (V/m, V/rad, V s/m, V s/rad)
    Nbar : pre-gain on the reference, V/m
    voltage_limit : |u| is clamped to this, V
    """

    def __init__(self, K, Nbar: float, voltage_limit: float):
        self.set_gains(K, Nbar)
        if not (math.isfinite(voltage_limit) and voltage_limit > 0):
            raise ValueError(f"voltage_limit must be > 0, got {voltage_limit}")
        self.voltage_limit = float(voltage_limit)

    def set_gains(self, K, Nbar: float) -> None:
        K = tuple(float(v) for v in K)
        if len(K) != 4:
            raise ValueError(f"K must have 4 entries, got {len(K)}")
        if not all(math.isfinite(v) for v in K) or not math.isfinite(Nbar):
            raise ValueError("K and Nbar must be finite")
        self.K = K
        self.Nbar = float(Nbar)

    def unclamped(self, xhat, reference: float) -> float:
        K = self.K
        return self.Nbar * reference - (K[0] * xhat[0] + K[1] * xhat[1] + K[2] * xhat[2] + K[3] * xhat[3])

    def command(self, xhat, reference: float) -> float:
        """Voltage for estimate ``xhat`` (4 values) and reference position (m)."""
        u = self.unclamped(xhat, reference)
        lim = self.voltage_limit
        return lim if u > lim else -lim if u < -lim else u


def clamp(u: float, limit: float) -> float:
    """Saturate like the amplifier does."""
    return limit if u > limit else -limit if u < -limit else u


def delayed_loop_radius(Ad, Bd, K) -> float:
    """Spectral radius of the loop with one sample period of transport delay.

    ``x_k+1 = Ad x_k + Bd u_k-1``, ``u_k = -K x_k``: the augmented state (x_k, u_k-1) evolves by
    ``[[Ad, Bd], [-K, 0]]``.  In real time the command for sample k arrives a fraction of a
    period after t_k; a full period is the worst case the loop must survive.
    """
    Ad = np.asarray(Ad, dtype=float).reshape(4, 4)
    Bd = np.asarray(Bd, dtype=float).reshape(4, 1)
    K = np.asarray(K, dtype=float).reshape(1, 4)
    aug = np.block([[Ad, Bd], [-K, np.zeros((1, 1))]])
    return float(np.max(np.abs(np.linalg.eigvals(aug))))
