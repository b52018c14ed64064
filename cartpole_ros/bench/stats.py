"""Small statistics helpers for the timing benchmarks (no numpy needed)."""

from __future__ import annotations

import math
from typing import Iterable, Sequence


def percentile(values: Iterable[float], q: float) -> float:
    """The q-th percentile (0 <= q <= 100) of ``values``, linear interpolation.

    Same definition as ``numpy.percentile(values, q)`` (method "linear").
    Raises ValueError for an empty input or q outside [0, 100].
    """
    data = sorted(float(v) for v in values)
    if not data:
        raise ValueError("percentile of an empty sequence")
    if not 0.0 <= q <= 100.0 or math.isnan(q):
        raise ValueError(f"percentile q must be in [0, 100], got {q}")
    pos = (len(data) - 1) * (q / 100.0)
    lo = math.floor(pos)
    hi = math.ceil(pos)
    if lo == hi:
        return data[lo]
    frac = pos - lo
    return data[lo] + (data[hi] - data[lo]) * frac


def summarize_ms(values_ns: Sequence[int] | Sequence[float]) -> dict:
    """p50/p99/max/mean (milliseconds) and n of a sequence of nanosecond durations."""
    if not values_ns:
        return {"n": 0, "p50_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan,
                "mean_ms": math.nan}
    ms = [v / 1e6 for v in values_ns]
    return {
        "n": len(ms),
        "p50_ms": percentile(ms, 50),
        "p99_ms": percentile(ms, 99),
        "max_ms": max(ms),
        "mean_ms": sum(ms) / len(ms),
    }
