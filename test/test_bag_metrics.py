"""cartpole_ros.orchestration.bag.metrics against signals whose metrics are known analytically."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cartpole_ros.orchestration.bag import metrics
from cartpole_ros.core.errors import CartpoleError

TAU = 0.5


def _first_order(amplitude: float = 1.0, offset: float = 0.0, dt: float = 1e-4, t_end: float = 20 * TAU):
    t = np.arange(0.0, t_end, dt)
    return t, offset + amplitude * (1.0 - np.exp(-t / TAU))


def test_first_order_step() -> None:
    t, y = _first_order()
    m = metrics.step_metrics(t, y, target=1.0)
    assert m.y0 == 0.0 and m.y_final == pytest.approx(1.0, abs=1e-6)
    assert m.rise_time == pytest.approx(TAU * math.log(9.0), rel=1e-4)  # 10 % -> 90 %
    assert m.settling_time == pytest.approx(TAU * math.log(50.0), rel=1e-4)  # 2 % band
    assert m.overshoot_pct == pytest.approx(0.0, abs=1e-5)  # y_final: mean of the last 5 %
    exact = metrics.step_metrics(t, y, y_final=1.0)
    assert exact.overshoot_pct == 0.0 and math.isnan(exact.peak_time)
    assert m.steady_state_error == pytest.approx(0.0, abs=1e-6)


def test_first_order_negative_step_with_offset_and_delay() -> None:
    t, y = _first_order(amplitude=-2.0, offset=1.0)
    t_step = 1.0
    shifted = np.where(t < t_step, 1.0, 1.0 - 2.0 * (1.0 - np.exp(-(t - t_step) / TAU)))
    m = metrics.step_metrics(t, shifted, t_step=t_step, target=-1.2)
    assert m.y0 == pytest.approx(1.0) and m.y_final == pytest.approx(-1.0, abs=1e-5)
    assert m.rise_time == pytest.approx(TAU * math.log(9.0), rel=1e-3)
    assert m.settling_time == pytest.approx(TAU * math.log(50.0), rel=1e-3)
    assert m.steady_state_error == pytest.approx(-0.2, abs=1e-5)


def test_second_order_overshoot_and_peak() -> None:
    zeta, wn = 0.5, 4.0
    wd = wn * math.sqrt(1 - zeta**2)
    t = np.arange(0.0, 15.0, 1e-4)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    m = metrics.step_metrics(t, y)
    assert m.overshoot_pct == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-4)
    assert m.peak_time == pytest.approx(math.pi / wd, abs=2e-4)
    # settling: the last time |y - 1| = 2 %, found from the envelope-bounded signal itself
    later = t > m.settling_time + 1e-3
    assert np.all(np.abs(y[later] - 1) <= 0.02 + 1e-9)
    assert np.abs(y[np.searchsorted(t, m.settling_time) - 1] - 1) == pytest.approx(0.02, abs=1e-4)


def test_steady_state_error_and_unsettled() -> None:
    t, y = _first_order(amplitude=0.9)
    m = metrics.step_metrics(t, y, target=1.0)
    assert m.steady_state_error == pytest.approx(0.1, abs=1e-6)
    ramp_t = np.linspace(0, 1, 101)
    unsettled = metrics.step_metrics(ramp_t, ramp_t, y_final=2.0)  # never gets within 2 % of 2
    assert math.isnan(unsettled.settling_time)


def test_step_metrics_bad_input() -> None:
    with pytest.raises(CartpoleError, match="no step"):
        metrics.step_metrics([0, 1, 2], [1, 1, 1])
    with pytest.raises(CartpoleError, match="strictly increasing"):
        metrics.step_metrics([0, 0, 1], [0, 1, 1])
    with pytest.raises(CartpoleError, match="differ in length"):
        metrics.step_metrics([0, 1], [0, 1, 1])


def test_max_abs() -> None:
    assert metrics.max_abs([0.1, -0.3, 0.2]) == pytest.approx(0.3)
    assert metrics.max_abs([]) == 0.0


def test_rms_error_interpolates_truth() -> None:
    t_true = np.linspace(0.0, 1.0, 1001)
    true = np.stack([t_true, 2 * t_true], axis=1)  # linear: interpolation is exact
    t_est = np.linspace(0.0005, 0.9995, 500)
    est = np.stack([t_est + 0.01, 2 * t_est - 0.03], axis=1)
    rms = metrics.rms_error(t_est, est, t_true, true)
    assert rms == pytest.approx([0.01, 0.03], rel=1e-9)
    sine = metrics.rms_error(t_est, np.sin(40 * t_est) * 0.1 + 2 * t_est, t_true, 2 * t_true)
    assert sine[0] == pytest.approx(0.1 / math.sqrt(2), rel=0.02)


def test_latency_stats() -> None:
    stamps = np.arange(1000, dtype=np.int64) * 2_000_000 + 1_700_000_000 * 10**9
    delay = np.full(1000, 300_000, dtype=np.int64)  # 0.3 ms
    delay[500] = 25_000_000  # one 25 ms outlier
    lat = metrics.latency(stamps, stamps + delay)
    assert lat.count == 1000
    assert lat.median == pytest.approx(3e-4) and lat.min == pytest.approx(3e-4)
    assert lat.max == pytest.approx(0.025)
    assert lat.p99 == pytest.approx(3e-4)  # one sample in a thousand is above p99
    assert lat.mean == pytest.approx(3e-4 + (0.025 - 3e-4) / 1000)


def test_rate_and_gaps() -> None:
    t_ns = np.arange(0, 1_000_000_000, 2_000_000, dtype=np.int64)  # 500 Hz, 1 s
    t_ns = np.delete(t_ns, [100, 300, 301])  # one lost sample, then two
    r = metrics.rate(metrics.ns(t_ns))
    assert r.count == 497
    assert r.median_period == pytest.approx(0.002)
    assert r.max_gap == pytest.approx(0.006)
    assert r.gaps == 2
    assert r.rate_hz == pytest.approx(496 / 0.998)


def test_ns_is_exact_relative_to_origin() -> None:
    t = np.array([1_797_188_748_557_663_707, 1_797_188_748_557_663_708], dtype=np.int64)
    assert metrics.ns(t, int(t[0])).tolist() == [0.0, 1e-9]


@pytest.mark.parametrize("zeta", [0.3, 0.7, 1.5])
def test_step_metrics_agree_with_python_control(zeta: float) -> None:
    """Against control.step_info (an independent implementation): within one sample period."""
    import control

    wn, dt = 2.0, 0.002
    sys_ = control.tf([wn**2], [1, 2 * zeta * wn, wn**2])
    t = np.arange(0.0, 20.0, dt)
    resp = control.step_response(sys_, t)
    y = np.asarray(resp.outputs).ravel()
    info = control.step_info(y, t, final_output=1.0)
    m = metrics.step_metrics(t, y, y0=0.0, y_final=1.0)
    assert m.rise_time == pytest.approx(info["RiseTime"], abs=2 * dt)
    assert m.settling_time == pytest.approx(info["SettlingTime"], abs=dt)
    assert m.overshoot_pct == pytest.approx(info["Overshoot"], abs=1e-6)
    if info["Overshoot"] > 0:
        assert m.peak_time == pytest.approx(info["PeakTime"], abs=dt)
    # the same response 1.5 s late, from y0 = 0.4 down to -0.6 (what step_info cannot take directly)
    shifted = metrics.step_metrics(t + 1.5, 0.4 - y, t_step=1.5, y0=0.4, y_final=-0.6)
    assert shifted.rise_time == pytest.approx(m.rise_time, abs=1e-9)
    assert shifted.settling_time == pytest.approx(m.settling_time, abs=1e-9)
