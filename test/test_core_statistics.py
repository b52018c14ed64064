"""cartpole_ros.core.statistics against numpy and against counts made in the test (no ROS)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from cartpole_ros.core.statistics import Stat, percentile


def test_percentile_is_the_linear_definition():
    data = [5.0, 1.0, 3.0, 2.0, 4.0]
    # by hand: sorted 1..5, position (n-1) q/100
    assert [percentile(data, q) for q in (0, 25, 50, 100)] == [1.0, 2.0, 3.0, 5.0]
    assert percentile([1.0, 2.0], 99) == pytest.approx(1.99)
    assert percentile([7.0], 99) == 7.0
    for bad in ([], ):
        with pytest.raises(ValueError):
            percentile(bad, 50)
    for q in (-1, 101, math.nan):
        with pytest.raises(ValueError):
            percentile(data, q)


def test_stat_window_is_exact_and_run_is_within_one_percent():
    rng = random.Random(7)
    values = [rng.lognormvariate(4.0, 1.0) for _ in range(20000)]  # µs-like, 1 to ~5000
    s = Stat()
    for v in values[:500]:
        s.add(v)
    n, p50, p99, mx = s.take_window()
    w = sorted(values[:500])
    # the window: exact, against a percentile written out here (rank (n-1) q/100, linear)
    def by_hand(q):
        pos = (len(w) - 1) * q / 100
        i = int(pos)
        return w[i] + (w[min(i + 1, len(w) - 1)] - w[i]) * (pos - i)
    assert (n, mx) == (500, w[-1]) and p50 == pytest.approx(by_hand(50), rel=1e-12)
    assert p99 == pytest.approx(by_hand(99), rel=1e-12)
    assert s.take_window()[0] == 0  # cleared
    for v in values[500:]:
        s.add(v)
    assert s.n == 20000 and s.max == max(values) and s.total == pytest.approx(sum(values))
    for q in (1, 10, 50, 90, 99, 99.9):
        assert s.percentile(q) == pytest.approx(float(np.percentile(values, q)), rel=0.011), q


def test_stat_edges():
    s = Stat()
    assert math.isnan(s.percentile(50)) and s.summary() == "none"
    s.add(0.0)
    s.add(0.0)
    assert s.percentile(50) == 0.0
    s.add(5e12)  # beyond the top bin: counted, max kept
    assert s.percentile(100) == 5e12 and s.n == 3
    assert "n 3" in s.summary()
