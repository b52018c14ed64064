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


def test_the_loop_latency_is_the_plants_and_the_watchers_is_shown_apart():
    """`latency_ms` of the launcher's summary is the plant's exit figure (command applied - sample stamp),
    read from the line plant_diagnostics writes; the launcher's own receive-time figure is
    `watcher_latency_ms`; samples.joint_states is the plant's sample count (issue 25: it said 1-2)."""
    import io

    from cartpole_ros.core.statistics import Stat
    from cartpole_ros.orchestration.launch import Launcher
    from cartpole_ros.orchestration.launch.summary import plant_figures_from_line

    rng = np.random.default_rng(3)
    values_us = rng.gamma(2.0, 400.0, 5000)
    stat = Stat()
    for v in values_us:
        stat.add(float(v))
    figures: dict = {}
    # the two lines as the plant logs them (rclpy's prefix before the text)
    plant_figures_from_line("[INFO] [1798.1] [plant_node]: real time, 45012 samples, plant time 90.020 s, "
                            "45010 commands applied (0 saturated), rig cartpole_sim", figures)
    plant_figures_from_line(f"[INFO] [1798.2] [plant_node]: sample -> command latency: {stat.summary('ms', 1e-3)}",
                            figures)
    assert figures["samples"] == 45012
    lat = figures["latency_ms"]
    # %.3g of the plant's own (1 %-binned) percentiles: within 1 % + rounding of numpy's
    assert lat["n"] == 5000
    assert lat["median"] == pytest.approx(np.percentile(values_us, 50) / 1e3, rel=0.02)
    assert lat["p99"] == pytest.approx(np.percentile(values_us, 99) / 1e3, rel=0.02)
    assert lat["max"] == pytest.approx(values_us.max() / 1e3, rel=0.005)

    class Client:
        def summary(self):
            t, x, th, u, lat_s, true, cmd = _series()
            return summarize(true, [], cmd, 1.0, "first command", 0.0, {"true_state": len(true), "joint_states": 2},
                             [], lockstep=False)

    launcher = Launcher(nodes=["plant"], commands={"plant": ["true"]}, output=io.StringIO())
    launcher.client, launcher.plant_figures = Client(), figures
    s = launcher.summary()
    assert s["latency_ms"]["median"] == lat["median"] and s["latency_ms"]["source"].startswith("plant_node")
    assert s["watcher_latency_ms"]["n"] == int((_series()[0] >= 1.0 - 1e-9).sum())
    assert s["samples"]["joint_states"] == 45012
    text = format_summary(s)
    assert f"loop latency (at the plant: sample stamp -> command applied) median {lat['median']:.3f} ms" in text
    assert "at the launcher's watcher" in text and "joint_states 45012" in text
    # without the plant's figures (a driver of its own): the watcher's figure, said to be the watcher's
    launcher.plant_figures = {}
    s = launcher.summary()
    assert s["latency_ms"]["source"].startswith("the launcher's watcher")
    assert "sample stamp -> command received" in format_summary(s)
