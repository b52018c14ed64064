"""The launcher's run summary (`cartpole launch --summary`, `make demo`): each figure by its documented
definition (README, docs/interfaces.md: final error, max |θ|, max |u|, loop latency median / p99 of
"sample stamp -> command received", over t >= t0), computed here with numpy from the same series."""

from __future__ import annotations

import numpy as np
import pytest

from cartpole_ros.orchestration.launch.summary import format_summary, summarize


def _series(seed: int = 1):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 6.0, 0.002)  # 500 Hz, t0 = 1.0 s below
    x = 0.5 * (1 - np.exp(-t)) + rng.normal(0, 1e-3, t.size)
    th = 0.02 * np.cos(7 * t) * np.exp(-t) + rng.normal(0, 1e-4, t.size)
    u = 12.0 * np.tanh(rng.normal(0, 1, t.size))
    lat = rng.gamma(2.0, 0.5e-3, t.size)  # receive time - stamp, s
    true = list(zip(t, x, th))
    cmd = list(zip(t, u, lat))
    return t, x, th, u, lat, true, cmd


def test_each_figure_is_its_definition_over_t_from_t0():
    t, x, th, u, lat, true, cmd = _series()
    t0 = 1.0
    s = summarize(true, [], cmd, t0, "first command", 0.5, {"true_state": len(true)}, [(3.0, 0.5)], lockstep=False)
    keep = t >= t0 - 1e-9
    assert s["source"] == "true_state" and s["time_zero"] == "first command"
    assert s["duration_s"] == pytest.approx(t[-1] - t0, abs=1e-12)
    assert s["final_x_m"] == x[-1] and s["final_error_m"] == pytest.approx(abs(x[-1] - 0.5), abs=1e-15)
    assert s["max_abs_theta_rad"] == np.max(np.abs(th[keep]))
    assert s["max_abs_theta_rad"] < np.max(np.abs(th))  # the transient before t0 is left out
    assert s["max_abs_u_v"] == np.max(np.abs(u[keep]))
    ms = lat[keep] * 1e3
    assert s["latency_ms"] == {"median": pytest.approx(float(np.median(ms)), rel=1e-12),
                               "p99": pytest.approx(float(np.percentile(ms, 99)), rel=1e-12),
                               "max": pytest.approx(float(np.max(ms)), rel=1e-12), "n": int(keep.sum())}
    assert s["reference_published"] == [{"t_s": 3.0, "value_m": 0.5}]
    text = format_summary(s)
    assert f"final error {1e3 * abs(x[-1] - 0.5):.1f} mm" in text
    assert f"median {np.median(ms):.3f} ms" in text


def test_lockstep_has_no_latency_and_measurements_stand_in_for_a_missing_true_state():
    t, x, th, u, lat, true, cmd = _series(2)
    s = summarize([], true, cmd, 0.0, "first sample", 0.0, {}, [], lockstep=True)
    assert "latency_ms" not in s  # simulated time: no transport delay to report
    assert s["source"] == "joint_states" and s["max_abs_theta_rad"] == np.max(np.abs(th))
