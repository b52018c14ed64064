"""Statistics of durations, shared by the nodes' instrumentation and ``cartpole bench`` (no rclpy).

- :func:`percentile`: the exact percentile of a finished list of values, numpy's default
  definition (method "linear").
- :class:`Stat`: what numpy does not offer, a streaming statistic of a whole run in bounded
  memory — every value of the current diagnostics window kept exactly, the whole run in a
  histogram of 1 %-wide logarithmic bins (so a node running for days holds ~2.3k integers,
  and its whole-run percentiles are right to 1 %).

Plain Python on purpose, no numpy: the benchmark floor's processes must not load it
(numpy's BLAS threads start at import and escape ``--cpu-affinity`` pinning, which
``test_bench_floor.py`` checks), and the nodes' hot path needs none of it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

_LOG_STEP = math.log(1.01)  # 1 % bins
_MIN = 0.01  # values at or below this (in the caller's unit, µs for the nodes) share bin 0
_NBINS = int(math.log(1e9 / _MIN) / _LOG_STEP) + 2  # up to 1e9 units; larger ones share the top bin


def percentile(values: Iterable[float], q: float) -> float:
    """The q-th percentile (0 <= q <= 100) of ``values``, linear interpolation (numpy's default).

    Raises ValueError for an empty input or q outside [0, 100].
    """
    data = sorted(float(v) for v in values)
    if not data:
        raise ValueError("percentile of an empty sequence")
    if not 0.0 <= q <= 100.0 or math.isnan(q):
        raise ValueError(f"percentile q must be in [0, 100], got {q}")
    return _percentile_sorted(data, q)


def _percentile_sorted(data: list[float], q: float) -> float:
    pos = (len(data) - 1) * (q / 100.0)
    lo = math.floor(pos)
    hi = min(lo + 1, len(data) - 1)
    return data[lo] + (data[hi] - data[lo]) * (pos - lo)


class Stat:
    """Non-negative durations (µs in the nodes): last window exactly, whole run in a histogram."""

    __slots__ = ("window", "bins", "n", "total", "max")

    def __init__(self) -> None:
        self.window: list[float] = []
        self.bins = [0] * _NBINS
        self.n = 0
        self.total = 0.0
        self.max = 0.0

    def add(self, v: float) -> None:
        """One value (hot path: plain Python, no allocation but the window's append)."""
        self.window.append(v)
        self.n += 1
        self.total += v
        if v > self.max:
            self.max = v
        if v > _MIN:
            b = int(math.log(v / _MIN) / _LOG_STEP) + 1
            if b >= _NBINS:
                b = _NBINS - 1
        else:
            b = 0
        self.bins[b] += 1

    def take_window(self) -> tuple[int, float, float, float]:
        """(n, p50, p99, max) of the values since the last call; clears the window."""
        w = self.window
        self.window = []
        if not w:
            return 0, math.nan, math.nan, math.nan
        w.sort()
        return len(w), _percentile_sorted(w, 50), _percentile_sorted(w, 99), w[-1]

    def percentile(self, q: float) -> float:
        """Whole-run percentile (to 1 %), nan when empty."""
        if not self.n:
            return math.nan
        rank = q / 100.0 * self.n
        acc = 0
        for b, c in enumerate(self.bins):
            acc += c
            if acc >= rank and c:
                if b == 0:
                    return 0.0
                if b == _NBINS - 1:  # the open top bin: its values are not bounded by a bin edge
                    return self.max
                return min(_MIN * math.exp((b - 0.5) * _LOG_STEP), self.max)
        return self.max

    def summary(self, unit: str = "us", scale: float = 1.0) -> str:
        if not self.n:
            return "none"
        return (f"p50 {self.percentile(50) * scale:.3g} {unit}, p99 {self.percentile(99) * scale:.3g} {unit}, "
                f"max {self.max * scale:.3g} {unit} (n {self.n})")


__all__ = ["Stat", "percentile"]
