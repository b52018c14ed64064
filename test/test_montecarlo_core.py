"""cartpole_ros.tools.montecarlo without Dask or ROS: specs, cases, metrics, the delayed loop, drivers.

Checked against independent computations: a hand-written loop over the core classes
(PlantSimulator, DiscreteObserver, StateFeedbackController) for simulate()'s
transport delay, numpy's own SeedSequence streams for the per-case draws, and
trajectories built by hand for the fault / end-stop / saturation metrics.

The refused command lines run through the CLI's own ``main()`` in this process in `make test` and as
real processes in the soak tier (issue 24: ~2 s of CPU a process, for the imports): the :func:`cli`
fixture.  The run that writes the Parquet table is test_montecarlo_dask.py's (one run, the
fixed cost of a run is its start).
"""

from __future__ import annotations

import dataclasses
import math
import subprocess

import numpy as np
import pytest

from cartpole_ros.core.controller import StateFeedbackController
from cartpole_ros.core.design import design
from cartpole_ros.tools.montecarlo import cases as mc_cases
from cartpole_ros.tools.montecarlo import evaluate, report, spec
from cartpole_ros.tools.montecarlo.designs import from_gains_file
from cartpole_ros.core.observer import DiscreteObserver
from cartpole_ros.core.paths import config_path
from cartpole_ros.core.plant import PlantSimulator
from cartpole_ros.core.rig import RigParams
from cartpole_ros.core.simulate import simulate

from rosgraph import PYTHON, REPO
from test_analysis_support import main_result


def _in_a_process(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([PYTHON, "-m", "cartpole_ros.cli.main", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=120)


@pytest.fixture(params=["main", pytest.param("process", marks=pytest.mark.soak)])
def cli(request):
    """Runs ``cartpole ARGS`` -> CompletedProcess: in this process (`make test`), as a process (soak)."""
    return main_result if request.param == "main" else _in_a_process


# --------------------------------------------------------------------------- specs
@pytest.mark.parametrize("text, kind, a, b", [
    ("20%", "pct", 0.2, 0.0), ("±20%", "pct", 0.2, 0.0), ("+-5 %", "pct", 0.05, 0.0),
    ("0:5.4", "uniform", 0.0, 5.4), ("normal:1,0.1", "normal", 1.0, 0.1), ("1.2", "fixed", 1.2, 0.0),
])
def test_cli_spec_forms(text, kind, a, b):
    d = spec.parse_cli_tolerances([f"M={text}"])["M"]
    assert (d.kind, d.a, d.b) == (kind, pytest.approx(a), pytest.approx(b))


def test_yaml_spec_forms(tmp_path):
    f = tmp_path / "tol.yaml"
    f.write_text("tolerances:\n  M: 20%\n  m: {pct: 10}\n  cart_viscous_friction: [0, 5.4]\n"
                 "  l: {normal: 2%}\n  rate_hz: {choice: [250, 500]}\n  delay_samples: {range: [0, 2]}\n")
    s = spec.load_spec_file(f)
    assert [d.kind for d in spec.ordered(s)] == ["pct", "pct", "normal", "uniform", "choice", "uniform"]
    assert [d.key for d in spec.ordered(s)] == ["M", "m", "l", "cart_viscous_friction", "rate_hz", "delay_samples"]
    assert s["l"].relative and s["l"].b == pytest.approx(0.02)


@pytest.mark.parametrize("item, words", [
    ("mass=20%", ["unknown key 'mass'"]),
    ("M=abc", ["'M'", "expected a number"]),
    ("M=5:1", ["'M'", "lo > hi"]),
    ("rate_hz=0:1000", ["'rate_hz'", "choice"]),
    ("delay_samples=10%", ["'delay_samples'", "whole number"]),
    ("M=normal:1,0", ["'M'", "standard deviation"]),
    ("M", ["expected KEY=SPEC"]),
])
def test_bad_cli_specs_name_the_key(item, words):
    with pytest.raises(spec.SpecError) as exc:
        spec.parse_cli_tolerances([item])
    assert "\n" not in str(exc.value) and all(w in str(exc.value) for w in words), str(exc.value)


@pytest.mark.parametrize("items, words", [
    (["cart_viscous_friction=20%"], ["'cart_viscous_friction'", "nominal value 0"]),
    (["M=120%"], ["'M'", "> 0"]),
    (["rate_hz=choice:300"], ["'rate_hz'", "divide"]),
    (["cart_viscous_friction=-1:2"], ["'cart_viscous_friction'", ">= 0"]),
])
def test_specs_checked_against_the_nominal(items, words):
    nominal = mc_cases.nominal_values(RigParams(), 500.0, 0.02)
    with pytest.raises(spec.SpecError) as exc:
        spec.check_against_nominal(spec.parse_cli_tolerances(items), nominal)
    assert all(w in str(exc.value) for w in words), str(exc.value)


def test_normal_reaching_impossible_values_is_refused():
    nominal = mc_cases.nominal_values(RigParams(), 500.0, 0.02)
    with pytest.raises(spec.SpecError, match="'M'.*6 std"):
        mc_cases.montecarlo_cases(3, 0, spec.parse_cli_tolerances(["M=normal:1,0.5"]), nominal)


@pytest.mark.parametrize("argv, words", [
    (["--tol", "Mass=20%"], ["unknown key 'Mass'"]),
    (["--tol", "cart_viscous_friction=10%"], ["cart_viscous_friction", "nominal value 0"]),
    (["--tolerances", "/nonexistent/tol.yaml"], ["/nonexistent/tol.yaml", "cannot read"]),
    (["--cases", "0"], ["--cases"]),
    (["--step", "3"], ["--step"]),
    (["--scheduler", "localhost:8786"], ["--scheduler", "tcp://HOST:PORT"]),
    (["--r", "2"], ["--r", "--q"]),
    (["--graph", "-1"], ["--graph"]),
])
def test_cli_errors_are_one_line_exit_2(argv, words, tmp_path, cli):
    res = cli("montecarlo", "-o", str(tmp_path / "o"), *argv)
    assert res.returncode == 2, res.stdout + res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr and all(w in lines[0] for w in words), res.stderr
    assert not (tmp_path / "o").exists()  # nothing started, nothing written


def test_sweep_grid_errors_exit_2(tmp_path, cli):
    for grid, word in (("q9=1,2", "unknown key 'q9'"), ("M=1:2", "cannot read"), ("r=0,1", "'r'")):
        res = cli("sweep", "--grid", grid, "-o", str(tmp_path / "o"))
        assert res.returncode == 2 and word in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


# --------------------------------------------------------------------------- cases
def test_case_draws_come_from_seed_and_index_only():
    nominal = mc_cases.nominal_values(RigParams(), 500.0, 0.02)
    s = spec.parse_cli_tolerances(["M=20%", "cart_viscous_friction=0:5.4", "delay_samples=0:2"])
    all_cases = mc_cases.montecarlo_cases(50, 7, s, nominal)
    # case 37 made on its own, from an independent generator built by hand from SeedSequence([7, 37])
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([7, 37])))
    seed = int(rng.integers(2**31 - 1))
    M = 1.04 * (1 + 0.2 * (2 * rng.random() - 1))
    f = 5.4 * rng.random()
    delay = float(rng.integers(0, 3))
    c = all_cases[37]
    assert (c.noise_seed, c.values["M"], c.values["cart_viscous_friction"], c.values["delay_samples"]) == \
        (seed, M, f, delay)
    # the spec written in another order draws the same cases
    s2 = dict(reversed(list(s.items())))
    assert mc_cases.montecarlo_cases(50, 7, s2, nominal) == all_cases
    assert mc_cases.montecarlo_cases(50, 8, s, nominal) != all_cases
    Ms = np.array([c.values["M"] for c in all_cases])
    assert Ms.min() >= 1.04 * 0.8 and Ms.max() <= 1.04 * 1.2 and Ms.std() > 0.05
    assert {c.values["delay_samples"] for c in all_cases} == {0.0, 1.0, 2.0}


def test_grid_cases_product_and_draws():
    nominal = mc_cases.nominal_values(RigParams(), 500.0, 0.02)
    axes = [mc_cases.parse_grid_axis("q1=1,5,15", nominal), mc_cases.parse_grid_axis("M=±10%:3", nominal)]
    assert axes[1][1] == pytest.approx((0.936, 1.04, 1.144))
    cs = mc_cases.grid_cases(axes, 2, 0, spec.parse_cli_tolerances(["m=5%", "M=50%"]), nominal)
    assert len(cs) == 18 and [c.index for c in cs] == list(range(18))
    assert [(c.values["q1"], c.values["M"]) for c in cs[::2]] == [(q, M) for q in (1, 5, 15) for M in axes[1][1]]
    assert cs[0].values["m"] != cs[1].values["m"]  # two draws at a point


# --------------------------------------------------------------------------- the ideal loop with a delay
def _hand_loop(d, rig, duration, r, x0, seed, delay):
    """The loop of simulate()'s docstring written out with the core classes, a FIFO for the delay."""
    ctl = StateFeedbackController(d.Kd[0], d.Nbar_d, rig.voltage_limit)
    obs = DiscreteObserver(d.Ad, d.Bd, d.M_d)
    plant = PlantSimulator(rig, 5000.0, x0, seed=seed)
    pending = [0.0] * delay
    xs, us = [], []
    for k in range(int(round(duration * d.rate_hz)) + 1):
        xs.append(plant.state)
        y = plant.measure()
        u = ctl.command(obs.update(*y), r)
        obs.predict(u)
        us.append(u)
        pending.append(u)
        plant.set_voltage(pending.pop(0))
        plant.step(10)
    return np.array(xs), np.array(us)


@pytest.mark.parametrize("delay", [0, 2])
def test_simulate_delay_matches_a_hand_loop_exactly(delay):
    rig = dataclasses.replace(RigParams(), noise_std_x=1e-4, cart_viscous_friction=0.2)
    d = dataclasses.replace(design(RigParams()), rig=rig)  # nominal gains on another rig
    res = simulate(d, 1.0, 0.3, initial_state=(0.0, 0.03, 0.0, 0.0), seed=5, delay_samples=delay)
    xs, us = _hand_loop(d, rig, 1.0, 0.3, (0.0, 0.03, 0.0, 0.0), 5, delay)
    assert np.array_equal(res.state, xs) and np.array_equal(res.voltage, us)


def test_delay_changes_the_run_and_is_validated():
    d = design(RigParams())
    a = simulate(d, 0.5, 0.3, delay_samples=0)
    b = simulate(d, 0.5, 0.3, delay_samples=3)
    assert not np.array_equal(a.state, b.state)
    # nothing reaches the plant before u_0 arrives at t_3: the first samples are the open loop at 0 V
    plant = PlantSimulator(d.rig, 5000.0, (0.0, 0.02, 0.0, 0.0))
    open_loop = []
    for _ in range(4):
        open_loop.append(plant.state)
        plant.step(10)
    assert np.array_equal(b.state[:4], np.array(open_loop))
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="delay_samples"):
            simulate(d, 0.1, 0.0, delay_samples=bad)


# --------------------------------------------------------------------------- metrics
def test_run_metrics_on_a_hand_made_trajectory():
    rig = RigParams(rail_half_length=1.0, voltage_limit=10.0)
    n, Ts = 101, 0.01
    t = np.arange(n) * Ts
    x = np.linspace(0.0, 1.0, n)  # reaches the stop (exactly 1.0) at the last sample only
    theta = np.zeros(n)
    theta[40:] = 0.5  # the true angle jumps at sample 40 ...
    xhat_theta = np.zeros(n)
    xhat_theta[42:] = 0.5  # ... the estimate crosses the trip angle at sample 42
    u = np.where(np.arange(n) < 10, 10.0, 1.0)  # 10 samples at the limit
    sc = evaluate.Scenario(duration=1.0, step=0.5, theta_trip=0.35)
    m = evaluate.run_metrics(t, x, theta, u, x.copy(), xhat_theta, rig, sc, 0.0)
    assert (m["held"], m["fault"], m["fault_time_s"], m["samples"]) == (False, "theta", 0.42, 42)
    assert m["max_abs_theta_rad"] == 0.5 and m["max_abs_x_m"] == pytest.approx(x[41])
    assert m["saturation_time_s"] == pytest.approx(0.10) and m["end_stop_hits"] == 0
    assert math.isnan(m["settling_time_s"]) and m["settled"] is False
    # no fault: the end stop at the last sample counts, and a hit is not held
    m = evaluate.run_metrics(t, x, np.zeros(n), u, np.zeros(n), np.zeros(n), rig, sc, 0.0)
    assert (m["fault"], m["end_stop_hits"], m["held"]) == ("", 1, False)
    assert evaluate.end_stop_hits(np.array([0, 1.0, 1.0, 0.5, -1.0, -1.0, 0]), 1.0) == 2


def test_fast_path_row_for_a_held_and_a_failed_case():
    src = from_gains_file(config_path("gains.yaml"))
    cases = [mc_cases.Case(0, 0, {}), mc_cases.Case(1, 0, {"cart_viscous_friction": 5.4})]
    ds = evaluate.make_designs(src, cases)
    sc = evaluate.Scenario(duration=4.0, step=0.2)
    held = evaluate.evaluate_fast(cases[0], ds, src.rig, sc)
    fell = evaluate.evaluate_fast(cases[1], ds, src.rig, sc)
    # independent: the same loop by simulate() directly on the nominal rig
    res = simulate(src.make(), 4.0, 0.2)
    assert held["held"] and held["max_abs_theta_rad"] == float(np.max(np.abs(res.state[:, 1])))
    assert held["max_abs_u_v"] == float(np.max(np.abs(res.voltage)))
    assert not fell["held"] and fell["fault"] in ("theta", "x") and fell["fault_time_s"] < 4.0


def test_gains_file_design_is_the_files_gains():
    from cartpole_ros.core.gains import load_gains

    src = from_gains_file(config_path("gains.yaml"))
    g = load_gains(config_path("gains.yaml"))
    d = src.make()
    assert np.array_equal(d.Kd[0], g["K"]) and d.Nbar_d == g["Nbar"] and np.array_equal(d.Lp, g["L"])
    d250 = src.make(250.0)
    assert d250.rate_hz == 250.0 and not np.array_equal(d250.Kd[0], g["K"])


def test_drivers_find_the_key_the_failures_follow():
    rng = np.random.default_rng(0)
    rows = [{"M": float(rng.uniform(0.8, 1.2)), "f": float(f), "held": bool(f < 2.0)}
            for f in rng.uniform(0, 5.4, 300)]
    d = report.drivers(rows, ["M", "f"])
    assert d[0]["key"] == "f" and d[0]["spearman_fail"] > 0.6 and abs(d[1]["spearman_fail"]) < 0.2
    assert d[0]["fail_rate_low_third"] < 0.1 and d[0]["fail_rate_high_third"] == 1.0  # f < 2 held, all of f > 3.6 failed
    lo, hi = report.wilson(50, 100)
    assert lo == pytest.approx(0.404, abs=1e-3) and hi == pytest.approx(0.596, abs=1e-3)
