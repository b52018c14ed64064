"""controller.delayed_loop_radius: the K check with one sample period of transport delay."""

import numpy as np
import yaml

from cartpole_ros.core.controller import delayed_loop_radius
from rosgraph import REPO

DOC = yaml.safe_load((REPO / "config" / "gains.yaml").read_text())
COMMON = DOC["/**"]["ros__parameters"]
AD = np.array(COMMON["Ad"]).reshape(4, 4)
BD = np.array(COMMON["Bd"]).reshape(4, 1)
K = np.array(DOC["controller_node"]["ros__parameters"]["K"])


def _delayed_growth(K, steps=20000):
    """|x| after simulating x_k+1 = Ad x_k + Bd u_k-1, u_k = -K x_k (independent of the eigenvalues)."""
    x = np.array([0.0, 1e-3, 0.0, 0.0])
    u_prev = 0.0
    for _ in range(steps):
        x, u_prev = AD @ x + BD[:, 0] * u_prev, float(-K @ x)
    return np.linalg.norm(x) / 1e-3


def test_shipped_k_is_stable_with_one_period_of_delay():
    assert delayed_loop_radius(AD, BD, K) < 1.0
    assert _delayed_growth(K) < 1.0


def test_fifty_times_k_is_stable_without_delay_but_not_with_it():
    # The figures: 0.9994 without delay, 1.060 with one period.
    K50 = 50 * K
    assert np.max(np.abs(np.linalg.eigvals(AD - BD @ K50.reshape(1, 4)))) < 1.0
    assert delayed_loop_radius(AD, BD, K50) > 1.05
    assert _delayed_growth(K50, steps=2000) > 1e6
