"""The conformance checks as pure functions (no ROS): each passes on a conforming record and fails on the
record of the fault it is for -- built here by hand, figures computed independently."""

from __future__ import annotations

import math

import pytest

from cartpole_ros.tools.conformance import checks as C
from cartpole_ros.tools.conformance.declared import Declared
from cartpole_ros.tools.conformance.pulses import fit_acceleration
from cartpole_ros.tools.conformance.record import Phase, Readback, Record, Sample
from cartpole_ros.core.rig import RigParams

RIG = RigParams()
P = 2_000_000  # 500 Hz
T0 = 1_700_000_000 * 10**9


def declared():
    return Declared(500.0, 0.05, 12.0, RIG.x_resolution, RIG.theta_resolution, 1.5)


def record(n=500, age=300_000, volts=lambda k: 0.25, x=lambda k: 0.0, stamp=lambda k: T0 + k * P):
    rec = Record(declared())
    for k in range(n):
        s = stamp(k)
        rec.samples.append(Sample(s, T0 + k * P + age, x(k), 0.0, ("cart", "pendulum")))
        rec.readbacks.append(Readback(s, T0 + k * P + age, volts(k)))
    return rec


def test_stamps_clock_catches_future_and_wrong_clock():
    th = C.Thresholds()
    assert C.check_stamps_clock(record(), th).passed
    assert not C.check_stamps_clock(record(age=-2_000_000), th).passed  # stamped 2 ms after arrival
    assert not C.check_stamps_clock(record(stamp=lambda k: 12_345 * 10**9 + k * P), th).passed  # monotonic clock


def test_rate_jitter_figures():
    th = C.Thresholds()
    r = C.check_rate_jitter(record(), th)
    assert r.passed and "500.0 Hz" in r.figure
    slow = record(stamp=lambda k: T0 + k * 2 * P)
    assert not C.check_rate_jitter(slow, th).passed and "250.0 Hz" in C.check_rate_jitter(slow, th).figure


def test_rate_on_a_loaded_host_judges_the_median_period():
    """A loaded host drops periods of a correct driver: the loaded limits let the mean rate fall (to 0.6 here),
    never the period the driver runs at -- a driver 20 % slow, or publishing every other sample, still fails."""
    import random

    rng = random.Random(1)
    keep = [k for k in range(2000) if k < 2 or rng.random() > 0.4]  # 40 % of the periods lost
    lossy = record(n=len(keep), stamp=lambda i: T0 + keep[i] * P)
    assert not C.check_rate_jitter(lossy, C.Thresholds()).passed
    r = C.check_rate_jitter(lossy, C.Thresholds.loaded())
    assert r.passed, r.figure
    assert "median period 2.000 ms" in r.figure
    slow = record(n=1000, stamp=lambda k: T0 + k * 2_500_000)  # declares 500 Hz, runs at 400
    halves = record(n=1000, stamp=lambda k: T0 + k * 2 * P)  # every other sample
    for rec in (slow, halves):
        r = C.check_rate_jitter(rec, C.Thresholds.loaded())
        assert not r.passed and "median period off" in r.figure, r.figure
    # A host too loaded for the driver's cycle to fit its period stretches the intervals: the CI run's
    # 2.062 ms passes the loaded limits (10 %), not the rig computer's (3 %); 11 % fails both.
    stretched = record(n=1000, stamp=lambda k: T0 + k * 2_062_000)
    assert C.check_rate_jitter(stretched, C.Thresholds.loaded()).passed
    assert not C.check_rate_jitter(stretched, C.Thresholds()).passed
    too_slow = record(n=1000, stamp=lambda k: T0 + k * 2_220_000)
    assert "median period off" in C.check_rate_jitter(too_slow, C.Thresholds.loaded()).figure


def test_resolution_grid():
    th = C.Thresholds()
    assert C.check_resolution_grid(record(x=lambda k: k * RIG.x_resolution), th).passed
    assert not C.check_resolution_grid(record(x=lambda k: k * RIG.x_resolution * 1.001), th).passed


def _phase(rec, name, k0, k1, **info):
    rec.phases[name] = Phase(name, T0 + k0 * P, T0 + k1 * P + 400_000, info)


@pytest.mark.parametrize("bad,passed", [(0.25, True), (0.0, True), (0.75, False), (math.nan, False)])
def test_refusal_judged_by_the_injected_value(bad, passed):
    rec = record(volts=lambda k: bad if k == 150 else 0.25)
    _phase(rec, "nonfinite", 100, 200, base=0.25, probe=0.75, sent=50)
    assert C.check_refuse_nonfinite(rec).passed is passed


def test_watchdog_from_the_last_commands_first_readback():
    th = C.Thresholds()
    # last command shows at k = 100; 0 V from k = 100 + 26 (52 ms: timeout 50 + one period) -> pass
    def volts(cut):
        return lambda k: 0.25 if k < 100 else 0.5 if k < 100 + cut else 0.0
    for cut, ok in ((26, True), (29, True), (30, False), (10_000, False)):  # held (cut-1)*2 ms
        rec = record(volts=volts(cut))
        rec.phases["last_value"] = Phase("last_value", T0 + 99 * P, T0 + 99 * P, {})
        _phase(rec, "watchdog", 99, 499, base=0.5, last_command_ns=T0 + 99 * P)
        # limit = 50 ms + 2 ms + 5 ms = 57 ms = 28.5 periods
        assert C.check_watchdog(rec, th).passed is ok, (cut, C.check_watchdog(rec, th).figure)


def test_clamp():
    rec = record(volts=lambda k: 12.0 if 100 <= k < 106 else -12.0 if 200 <= k < 206 else 0.25)
    _phase(rec, "clamp_pos", 101, 105)
    _phase(rec, "clamp_neg", 201, 205)
    assert C.check_clamp(rec).passed
    rec = record(volts=lambda k: 24.0 if 100 <= k < 106 else -12.0 if 200 <= k < 206 else 0.25)
    _phase(rec, "clamp_pos", 101, 105)
    _phase(rec, "clamp_neg", 201, 205)
    assert not C.check_clamp(rec).passed


def test_sign_from_the_fitted_acceleration():
    a = 0.5  # m/s^2 per +6 V
    def build(sign):
        acc = [sign * a] * 25 + [-sign * a] * 50 + [sign * a] * 25
        xs, v, x = [], 0.0, 0.0
        for k in range(100):
            xs.append(round(x / RIG.x_resolution) * RIG.x_resolution)
            v += acc[k] * P / 1e9
            x += v * P / 1e9
        volts = [6.0] * 25 + [-6.0] * 50 + [6.0] * 25
        rec = record(n=100, volts=lambda k: volts[k], x=lambda k: xs[k])
        rec.sign_pulse = True
        _phase(rec, "sign_a", 0, 24, volts=6.0)
        _phase(rec, "sign_b", 25, 74, volts=-6.0)
        _phase(rec, "sign_c", 75, 99, volts=6.0)
        return rec
    assert C.check_sign_convention(build(+1)).passed
    assert not C.check_sign_convention(build(-1)).passed
    assert fit_acceleration([0, 1, 2, 3, 4, 5], [0.5 * 0.3 * t * t for t in range(6)]) == pytest.approx(0.3)


def _sign_record(sign, n_a, n_b, n_c, lag=2, dropout=()):
    """Pulses of n_a / n_b / n_c samples; the readback shows a new voltage ``lag`` samples after it was asked
    (a slow loop) and 0 V during ``dropout`` (watchdog cuts of a loaded host); the cart follows the readback
    (what the driver applied), times ``sign`` (-1: motor leads swapped, the readback unaware)."""
    a = 0.5  # m/s^2 per +6 V
    asked = [6.0] * n_a + [-6.0] * n_b + [6.0] * n_c + [0.0] * 20
    n = len(asked)
    applied = [0.0] * lag + asked[:n - lag]
    applied = [0.0 if k in dropout else v for k, v in enumerate(applied)]
    xs, v, x = [], 0.0, 0.0
    for k in range(n):
        xs.append(round(x / RIG.x_resolution) * RIG.x_resolution)
        v += sign * a * applied[k] / 6.0 * P / 1e9
        x += v * P / 1e9
    rec = record(n=n, volts=lambda k: applied[k], x=lambda k: xs[k])
    rec.sign_pulse = True
    _phase(rec, "sign_a", 0, n_a - 1, volts=6.0)
    _phase(rec, "sign_b", n_a, n_a + n_b - 1, volts=-6.0)
    _phase(rec, "sign_c", n_a + n_b, n_a + n_b + n_c - 1, volts=6.0)
    return rec


def test_sign_judged_on_the_readback_through_lag_and_dropouts():
    rec = _sign_record(+1, 40, 80, 40, lag=5, dropout=range(60, 64))  # a slow loop, one watchdog cut
    r = C.check_sign_convention(rec)
    assert r.passed, r.figure
    assert not C.check_sign_convention(_sign_record(-1, 40, 80, 40, lag=5, dropout=range(60, 64))).passed


def test_sign_windows_too_short_are_not_judged():
    # 8 samples a pulse (a 180 Hz driver got 5 / 18 / 6 once): too little motion to tell the sign
    r = C.check_sign_convention(_sign_record(+1, 8, 16, 8, lag=0))
    assert r.passed is False and "too short to judge" in r.figure, r.figure


def test_report_names_the_failures():
    results = [C.Result("a", True, "x"), C.Result("b", False, "y"), C.Result("c", None, "z")]
    text = C.report(results)
    assert "FAIL  b" in text and text.endswith("1 passed, 1 failed, 1 skipped: b")
