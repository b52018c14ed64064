"""`cartpole paper` (issue 4): the paper's runs through the graph, figures and the table.

docs/paper.md says every run equals the ideal loop ``simulate()`` bit for bit.
:func:`_assert_runs_equal_simulate` compares every sample of the bags with ``simulate()`` computed
here (not with the ``max_dev_vs_simulate`` that ``paper.py`` computes, which must also be 0) for the
three kinds of run, i.e. the three code paths: state feedback without N-bar, with N-bar, observer with
N-bar.

``test_paper_short`` (``make test``; q1 = 15, 1 simulated second, 501 samples a run): the three code
paths bit for bit, every figure is a PNG, the table has one row per run with the metric columns, the
run without N-bar moves the cart the wrong way (towards r / K_x < 0; -13 mm at 1 s in simulate()),
the observer run differs from the state-feedback run (by 6e-5 m at 1 s).  `--reuse` re-draws from the
bags without running anything; an existing bag without `--reuse` is refused.

``test_paper_graph_equals_simulate`` (soak tier, issue 24): the same comparison for the full 30 s
(15001 samples) with q1 = 1 (the slowest design: 2 % settling at 17.5 s, the largest excursion):
three lockstep runs of 30 s take 2.5-3 min on this 2-core machine.  q1 = 5 and 15 change only the
gains of the same code paths; running all nine for 30 s takes 3-10 min (199 s unloaded), too long for
any tier: ``cartpole paper`` itself prints the check for all nine.
"""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rosgraph import PYTHON, REPO, ros_env, unique_domain_id

pytestmark = pytest.mark.slow
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGS = ("fig8_cart_position_no_nbar.png", "fig9_pendulum_angle_no_nbar.png", "fig10_cart_position_nbar.png",
        "fig11_pendulum_angle_nbar.png")
SHORT_S = "1"  # simulated seconds of each run of test_paper_short


def _paper(out: Path, *extra: str, q1: str = "15", duration: str = SHORT_S, timeout: float = 180,
           env=None) -> subprocess.CompletedProcess:
    return subprocess.run([PYTHON, "-m", "cartpole_ros.cli.main", "paper", "-o", str(out), "--q1", q1,
                           "--duration", duration, *extra], cwd=REPO, env=env or ros_env(unique_domain_id()),
                          capture_output=True, text=True, timeout=timeout)


def _by_sample(stamps_ns: np.ndarray, values: np.ndarray, period_ns: int) -> dict[int, np.ndarray]:
    """Sample index k -> value, from lockstep stamps that are exact multiples of the period."""
    assert np.all(stamps_ns % period_ns == 0), "lockstep stamps are k * period exactly"
    out: dict[int, np.ndarray] = {}
    for k, v in zip((stamps_ns // period_ns).tolist(), values):
        if k in out:  # a re-sent sample's repeated answer must be the same answer
            assert np.array_equal(out[k], v), k
        out[k] = v
    return out


def _check_against_simulate(bag: Path, q1: float, observer: bool, nbar: bool, duration: float) -> int:
    """Every recorded x, theta, u equals simulate() of the same design and scenario; returns n."""
    from cartpole_ros.orchestration.bag.series import load_series
    from cartpole_ros.core.design import design
    from cartpole_ros.core.rig import default_rig_path, load_rig
    from cartpole_ros.core.simulate import simulate

    d = design(load_rig(default_rig_path()), (q1, 1.0, 0.0, 0.0))
    sim = simulate(d, duration, 1.0, initial_state=(0.0, 0.0, 0.0, 0.0), use_observer=observer, use_pregain=nbar)
    n = sim.t.size
    assert n == round(duration * d.rate_hz) + 1
    period = round(1e9 / d.rate_hz)
    series = load_series(bag)
    true = _by_sample(series.true_state.t_stamp, series.true_state.states[:, :2], period)
    volts = _by_sample(series.voltage_cmd.t_stamp, series.voltage_cmd.v, period)
    assert sorted(true) == list(range(n)), f"{bag}: true_state samples {len(true)} of {n}"
    assert set(range(n - 1)) <= set(volts), f"{bag}: voltage answers {len(volts)} of {n}"
    graph_xt = np.array([true[k] for k in range(n)])
    graph_u = np.array([volts[k] for k in range(n - 1)])
    assert np.array_equal(graph_xt, sim.state[:, :2]), (
        f"{bag}: max |x - sim| {np.max(np.abs(graph_xt - sim.state[:, :2]), axis=0)}")
    assert np.array_equal(graph_u, sim.voltage[: n - 1]), f"{bag}: max |u - sim| {np.max(np.abs(graph_u - sim.voltage[: n - 1]))}"
    return n


def _assert_runs_equal_simulate(out: Path, q1: float, duration: float) -> list[dict]:
    """The three runs of ``cartpole paper -o OUT --q1 Q1 --duration DURATION``, in the order of the code
    paths, each equal to simulate() at every sample, and paper.py's own check agrees; returns the runs."""
    runs = json.loads((out / "runs.json").read_text())["runs"]
    assert [(r["observer"], r["nbar"]) for r in runs] == [(False, False), (False, True), (True, True)]
    for r in runs:
        # docs/interfaces.md: a lockstep timeout (no answer within 1 s of wall time) advances
        # without u_k, so the run can then differ from simulate(); the plant's summary says so
        log = (out / "logs" / f"{r['name']}.log").read_text()
        summary = [ln for ln in log.splitlines() if "lockstep timeouts" in ln]
        try:
            n = _check_against_simulate(out / r["bag"], q1, r["observer"], r["nbar"], duration)
        except AssertionError as exc:
            raise AssertionError(f"{exc}\n{r['name']}: {summary}") from None
        assert n == r["samples"] == round(duration * 500) + 1
        assert r["max_dev_vs_simulate"] == {"x_m": 0.0, "theta_rad": 0.0, "u_v": 0.0}, r  # and paper.py agrees
    return runs


@pytest.mark.soak
def test_paper_graph_equals_simulate(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    res = _paper(out, q1="1", duration="30", timeout=1200)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert [r["samples"] for r in _assert_runs_equal_simulate(out, 1.0, 30.0)] == [15001] * 3


def test_paper_short(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    res = _paper(out)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    for name in FIGS:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC, name
    runs = _assert_runs_equal_simulate(out, 15.0, float(SHORT_S))
    assert [r["name"] for r in runs] == ["q1-15_sf-nonbar", "q1-15_sf-nbar", "q1-15_obs-nbar"]
    for r in runs:
        assert r["samples"] == 501  # 1 s at 500 Hz, both ends
        assert (out / r["bag"] / "metadata.yaml").is_file() and (out / r["bag"] / "params.yaml").is_file()
    nonbar, nbar, obs = (r["metrics"] for r in runs)
    assert nonbar["final_value_m"] < 0 < nbar["final_value_m"]  # without N-bar: the wrong side
    assert abs(nbar["final_value_m"] - obs["final_value_m"]) > 1e-6  # the observer makes a difference
    # the table: one row per run, the metric columns, parseable CSV with the same numbers
    md = (out / "metrics.md").read_text().splitlines()
    assert len(md) == 2 + 3 and "settling time" in md[0] and "max \\|θ\\|" in md[0]
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [r["run"] for r in rows] == [r["name"] for r in runs]
    for row, r in zip(rows, runs):
        for key in ("overshoot_pct", "steady_state_error_m", "max_abs_theta_rad", "max_abs_voltage_v"):
            assert float(row[key]) == pytest.approx(r["metrics"][key]), key
    assert "| q1-15_sf-nonbar | 15 | no (Nbar = 1) | true state (no observer) |" in res.stdout

    # again: refused without --reuse (nothing overwritten), re-drawn with it
    again = _paper(out)
    assert again.returncode == 2 and "--reuse" in again.stderr and "Traceback" not in again.stderr
    (out / FIGS[0]).unlink()
    reused = _paper(out, "--reuse")
    assert reused.returncode == 0, reused.stderr
    assert reused.stdout.count("reusing") == 3 and (out / FIGS[0]).is_file()


@pytest.mark.parametrize(("args", "expect"), [
    (["--q1", "1,x"], "--q1"),
    (["--q1", "-1"], "positive"),
    (["--step", "2"], "inside the rail"),
    (["--duration", "0"], "--duration"),
])
def test_paper_bad_arguments(tmp_path: Path, args: list[str], expect: str) -> None:
    res = subprocess.run([PYTHON, "-m", "cartpole_ros.cli.main", "paper", "-o", str(tmp_path / "p"), *args], cwd=REPO,
                         env=ros_env(unique_domain_id()), capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stdout + res.stderr
    assert expect in res.stderr and "Traceback" not in res.stderr
