"""Step-response and timing metrics from arrays (pure numpy, no rclpy).

Conventions:

* ``t`` in seconds (float), ``y`` the response samples; crossing times are
  interpolated linearly between samples.
* The step goes from ``y0`` (the response before/at ``t_step``; default: the first
  sample at or after ``t_step``) to ``y_final`` (default: the mean of the last
  ``tail`` fraction of the record, 5 %), amplitude ``delta = y_final - y0``.
* rise time: from the first crossing of ``y0 + 10 % delta`` to the first crossing of
  ``y0 + 90 % delta`` (after ``t_step``).
* settling time: from ``t_step`` until the response stays within
  ``band * |delta|`` (2 %) of ``y_final`` for good; ``nan`` if it never settles
  within the record, ``0`` if it never leaves the band.
* overshoot: ``100 * max(sign(delta) * (y - y_final)) / |delta|``, at least 0.
* steady-state error: ``target - y_final`` (when a target is given).
* latency: log time - stamp, from int64 nanoseconds, reported in seconds.

Why not ``control.step_info`` (python-control, pinned): it has the same definitions (10-90 %
rise, 2 % settling, overshoot against the final value) but takes the times of the samples
as they are (a rise or settling time is always a sample time: 2 ms steps at 500 Hz), assumes
the response starts at 0 at ``t[0]`` with the step there, raises IndexError when the
response never reaches 90 %, and its peak time is that of max |y| even without overshoot.
A bag's step comes at ``t_step`` from ``y0 != 0``, and we want crossing times between
samples, so the few lines below are kept; ``test/test_bag_metrics.py`` checks them against
``control.step_info`` (agreement to one sample period).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cartpole_ros.core.errors import CartpoleError

FloatArray = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike


@dataclass(frozen=True)
class StepMetrics:
    y0: float
    y_final: float
    rise_time: float  # s, 10-90 %
    settling_time: float  # s after t_step, band (2 %) of |delta|
    overshoot_pct: float
    peak_time: float  # s after t_step (time of the largest excursion past y_final; nan if none)
    steady_state_error: float  # target - y_final (nan without a target)


@dataclass(frozen=True)
class LatencyStats:
    count: int
    median: float  # s
    p99: float
    max: float
    min: float
    mean: float


@dataclass(frozen=True)
class RateStats:
    count: int
    rate_hz: float  # (n - 1) / span
    median_period: float  # s
    max_gap: float  # s, the largest interval between samples
    gaps: int  # intervals longer than gap_factor * median period


def _vector(name: str, values: ArrayLike) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1:
        raise CartpoleError(f"{name} must be one-dimensional, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CartpoleError(f"{name} contains NaN or infinite values")
    return arr


def _pair(t: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
    tt = _vector("t", t)
    yy = _vector("y", y)
    if tt.shape != yy.shape:
        raise CartpoleError(f"t and y differ in length ({tt.size} vs {yy.size})")
    if tt.size < 2:
        raise CartpoleError("at least two samples are needed")
    if np.any(np.diff(tt) <= 0):
        raise CartpoleError("t must be strictly increasing")
    return tt, yy


def _first_crossing(t: FloatArray, e: FloatArray) -> float:
    """First time the signal ``e`` (already made increasing-positive) reaches 0."""
    idx = np.flatnonzero(e >= 0.0)
    if idx.size == 0:
        return float("nan")
    k = int(idx[0])
    if k == 0:
        return float(t[0])
    e0, e1 = e[k - 1], e[k]
    return float(t[k - 1] + (t[k] - t[k - 1]) * (-e0) / (e1 - e0))


def step_metrics(
    t: ArrayLike,
    y: ArrayLike,
    *,
    t_step: float | None = None,
    y0: float | None = None,
    y_final: float | None = None,
    target: float | None = None,
    band: float = 0.02,
    tail: float = 0.05,
) -> StepMetrics:
    """Metrics of the step response ``y(t)`` (see module doc); ``t_step`` default t[0]."""
    tt, yy = _pair(t, y)
    if not 0 < band < 1 or not 0 < tail <= 1:
        raise CartpoleError("band and tail must be fractions in (0, 1)")
    ts = float(tt[0]) if t_step is None else float(t_step)
    after = tt >= ts
    if after.sum() < 2:
        raise CartpoleError(f"fewer than two samples after the step at t = {ts}")
    ta, ya = tt[after], yy[after]
    start = float(ya[0]) if y0 is None else float(y0)
    n_tail = max(1, int(round(tail * ta.size)))
    final = float(np.mean(ya[-n_tail:])) if y_final is None else float(y_final)
    delta = final - start
    if delta == 0.0:
        raise CartpoleError("the response has no step (final value equals initial value)")
    sign = 1.0 if delta > 0 else -1.0
    mag = abs(delta)
    norm = sign * (ya - start) / mag  # 0 -> 1 for any step direction
    t10 = _first_crossing(ta, norm - 0.1)
    t90 = _first_crossing(ta, norm - 0.9)
    rise = t90 - t10

    err = np.abs(ya - final) - band * mag
    outside = np.flatnonzero(err > 0.0)
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == ta.size - 1:
        settling = float("nan")
    else:
        k = int(outside[-1])
        e0, e1 = err[k], err[k + 1]
        settling = float(ta[k] + (ta[k + 1] - ta[k]) * e0 / (e0 - e1)) - ts

    excess = sign * (ya - final)
    peak = int(np.argmax(excess))
    overshoot = max(0.0, 100.0 * float(excess[peak]) / mag)
    peak_time = float(ta[peak]) - ts if excess[peak] > 0 else float("nan")
    sse = float(target) - final if target is not None else float("nan")
    return StepMetrics(start, final, rise, settling, overshoot, peak_time, sse)


def max_abs(values: ArrayLike) -> float:
    """max |value| (e.g. max |theta|, max |u|); 0 for an empty array."""
    arr = np.asarray(values, dtype=np.float64)
    return float(np.max(np.abs(arr))) if arr.size else 0.0


def rms_error(
    t_est: ArrayLike, est: ArrayLike, t_true: ArrayLike, true: ArrayLike
) -> FloatArray:
    """RMS of est - true per column, with ``true`` interpolated at the estimate times.

    Only estimate samples inside the time span of ``true`` count.  ``est`` and
    ``true``: shape (N,) or (N, k).
    """
    te = _vector("t_est", t_est)
    tt = _vector("t_true", t_true)
    e = np.asarray(est, dtype=np.float64)
    x = np.asarray(true, dtype=np.float64)
    e2 = e.reshape(e.shape[0], -1) if e.ndim > 0 else e
    x2 = x.reshape(x.shape[0], -1) if x.ndim > 0 else x
    if e2.shape[0] != te.size or x2.shape[0] != tt.size or e2.shape[1] != x2.shape[1]:
        raise CartpoleError(f"shapes do not match: est {e.shape} at {te.size}, true {x.shape} at {tt.size}")
    if tt.size < 2 or np.any(np.diff(tt) <= 0):
        raise CartpoleError("t_true needs two or more strictly increasing samples")
    inside = (te >= tt[0]) & (te <= tt[-1])
    if not inside.any():
        raise CartpoleError("the estimate and the true state do not overlap in time")
    cols = [np.interp(te[inside], tt, x2[:, j]) for j in range(x2.shape[1])]
    diff = e2[inside] - np.stack(cols, axis=1)
    return np.sqrt(np.mean(diff**2, axis=0))


def latency(t_stamp_ns: ArrayLike, t_log_ns: ArrayLike) -> LatencyStats:
    """Statistics of log time - stamp (int64 ns in, seconds out)."""
    s = np.asarray(t_stamp_ns, dtype=np.int64)
    g = np.asarray(t_log_ns, dtype=np.int64)
    if s.shape != g.shape or s.ndim != 1:
        raise CartpoleError(f"stamps and log times differ in shape ({s.shape} vs {g.shape})")
    if s.size == 0:
        raise CartpoleError("no samples to compute a latency from")
    d = (g - s).astype(np.float64) / 1e9
    return LatencyStats(
        count=int(d.size),
        median=float(np.median(d)),
        p99=float(np.percentile(d, 99)),
        max=float(np.max(d)),
        min=float(np.min(d)),
        mean=float(np.mean(d)),
    )


def rate(t: ArrayLike, gap_factor: float = 1.5) -> RateStats:
    """Rate and gaps of a stream of sample times (seconds, or int64 ns via :func:`ns`)."""
    tt = _vector("t", t)
    if tt.size < 2:
        raise CartpoleError("at least two samples are needed for a rate")
    dt = np.diff(tt)
    if np.any(dt < 0):
        raise CartpoleError("sample times must not decrease")
    span = float(tt[-1] - tt[0])
    med = float(np.median(dt))
    return RateStats(
        count=int(tt.size),
        rate_hz=(tt.size - 1) / span if span > 0 else float("inf"),
        median_period=med,
        max_gap=float(np.max(dt)),
        gaps=int(np.count_nonzero(dt > gap_factor * med)),
    )


def ns(t_ns: ArrayLike, origin_ns: int = 0) -> FloatArray:
    """int64 nanoseconds -> float seconds relative to ``origin_ns`` (exact before the division)."""
    return (np.asarray(t_ns, dtype=np.int64) - np.int64(origin_ns)).astype(np.float64) / 1e9
