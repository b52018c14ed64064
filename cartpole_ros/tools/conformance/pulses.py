"""The sign-convention pulses (no rclpy): how long each runs, the run of samples that shows its voltage,
and the cart's acceleration fitted over it (the probe drives the pulses, the check judges them)."""

from __future__ import annotations

import math

from cartpole_ros.tools.conformance.record import Phase


def fit_acceleration(t, x) -> float:
    """Least-squares x = a + b t + c t^2; returns 2c (m/s^2)."""
    import numpy as np

    t = np.asarray(t, float)
    if len(t) < 5:
        return math.nan
    t = t - t[0]
    c = np.polyfit(t, np.asarray(x, float), 2)[0]
    return float(2 * c)


# Sign pulses +S, -S, +S: each runs until the readback has shown its voltage over at least this span of sample
# stamps and this many samples in a row (a slow or loaded driver gets the same evidence, it just takes
# longer), at most SIGN_CAP_S each.  60 ms at 0.5 m/s^2 is ~1 mm of travel: ~6 counts of the paper's cart
# encoder, enough for a fitted acceleration ~5 sigma from the other sign's (the quantisation noise).
SIGN_PHASES = ("sign_a", "sign_b", "sign_c")
SIGN_MIN_SPAN_S = (0.06, 0.12, 0.06)
SIGN_MIN_SAMPLES = (12, 24, 12)
SIGN_CAP_S = (0.6, 1.2, 0.6)


def pulse_run(samples, readbacks, phase: Phase, volts: float, grace_ns: int = int(0.05e9)) -> list:
    """The longest run of consecutive samples (arrived during ``phase``, or just after it) whose readback --
    the voltage the driver says it applied at that sample's latch -- shows ``volts``."""
    volts_at = {r.stamp_ns: r.volts for r in readbacks}
    run, best = [], []
    for smp in samples:
        if not phase.start_ns <= smp.arrival_ns <= phase.end_ns + grace_ns:
            continue
        if abs(volts_at.get(smp.stamp_ns, math.nan) - volts) < 0.1 * abs(volts):
            run.append(smp)
            if len(run) > len(best):
                best = list(run)
        else:
            run = []
    return best


def run_span_s(run: list) -> float:
    return (run[-1].stamp_ns - run[0].stamp_ns) / 1e9 if len(run) > 1 else 0.0
