"""`cartpole montecarlo` on Dask: the same seed gives the same table on 1 worker and on 2,
that table is the one a plain serial loop over simulate() gives (no Dask), the report is
written, and a run interrupted half-way keeps what finished.
"""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from cartpole_ros.tools.montecarlo import cases as mc_cases
from cartpole_ros.tools.montecarlo import evaluate, spec
from cartpole_ros.tools.montecarlo.designs import from_gains_file
from cartpole_ros.tools.montecarlo.results import cell, columns
from cartpole_ros.tools.montecarlo.run import fast_task
from cartpole_ros.tools.montecarlo.runner import open_cluster, run_all
from cartpole_ros.core.paths import config_path

from rosgraph import PYTHON, REPO, start, stop

pytestmark = pytest.mark.slow
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TOLS = ["M=20%", "m=20%", "l=20%", "cart_viscous_friction=0:5.4", "noise_std_x=0:1e-4", "delay_samples=0:1"]
N_CASES = 30
DURATION = "2.5"


def _montecarlo(out: Path, *extra: str, timeout: float = 900) -> subprocess.CompletedProcess:
    argv = [PYTHON, "-m", "cartpole_ros.cli.main", "montecarlo", "--cases", str(N_CASES), "--seed", "11",
            "--duration", DURATION, "--step", "0.5", "-o", str(out)]
    for t in TOLS:
        argv += ["--tol", t]
    return subprocess.run(argv + list(extra), cwd=REPO, capture_output=True, text=True, timeout=timeout)


def test_same_seed_same_table_on_1_and_2_workers(tmp_path: Path) -> None:
    one = _montecarlo(tmp_path / "w1", "--workers", "1")
    assert one.returncode == 0, one.stdout + one.stderr
    two = _montecarlo(tmp_path / "w2", "--workers", "2")
    assert two.returncode == 0, two.stdout + two.stderr
    assert "Dask LocalCluster, 1 worker process" in one.stdout and "2 worker processes" in two.stdout
    t1 = (tmp_path / "w1" / "results.csv").read_bytes()
    t2 = (tmp_path / "w2" / "results.csv").read_bytes()
    assert t1 == t2
    rows = list(csv.DictReader(t1.decode().splitlines()))
    assert [int(r["case"]) for r in rows] == list(range(N_CASES))

    # independent of Dask: the same cases made here and run one after another in this process
    src = from_gains_file(config_path("gains.yaml"))
    sc = evaluate.Scenario(duration=float(DURATION), step=0.5, theta_trip=src.theta_trip_rad)
    nominal = mc_cases.nominal_values(src.rig, src.rate_hz, sc.theta0)
    s = spec.parse_cli_tolerances(TOLS)
    cs = mc_cases.montecarlo_cases(N_CASES, 11, s, nominal)
    ds = evaluate.make_designs(src, cs)
    cols = columns(s)
    assert list(rows[0]) == cols
    for case, row in zip(cs, rows):
        mine = evaluate.evaluate_fast(case, ds, src.rig, sc, src.initial_estimate)
        assert [cell(mine[c]) for c in cols] == [row[c] for c in cols], case.index
    # the columns the issue asks for, and a spread of outcomes
    for c in ("held", "settling_time_s", "overshoot_pct", "steady_state_error_m", "max_abs_theta_rad", "max_abs_u_v",
              "saturation_time_s", "end_stop_hits", "M", "m", "l", "cart_viscous_friction"):
        assert c in cols
    assert {r["held"] for r in rows} == {"true", "false"}
    # the report
    out = tmp_path / "w2"
    for name in ("success_vs_params.png", "distributions.png", "worst_cases.png"):
        assert (out / name).read_bytes()[:8] == PNG_MAGIC, name
    summary = (out / "summary.md").read_text()
    held = sum(r["held"] == "true" for r in rows)
    assert f"**Held: {held} of {N_CASES} cases" in summary and "What drives the failures" in summary
    # says that Parquet was written (pyarrow is pinned): the same table, readable with pyarrow
    assert f"wrote {out / 'results.parquet'}" in two.stdout, two.stdout
    import pyarrow.parquet as pq

    parquet = pq.read_table(out / "results.parquet").to_pylist()
    assert [[cell(r[c]) for c in cols] for r in parquet] == [[row[c] for c in cols] for row in rows]


def test_run_all_streams_results_in_completion_order() -> None:
    """run_all hands each row over as it finishes (the CSV is appended from that callback)."""
    src = from_gains_file(config_path("gains.yaml"))
    sc = evaluate.Scenario(duration=0.2, step=0.1)
    cs = [mc_cases.Case(i, i, {}) for i in range(6)]
    ds = evaluate.make_designs(src, cs)
    seen: list[tuple[int, float]] = []
    cluster = open_cluster(None, 2)
    try:
        outcome = run_all(cluster, fast_task, cs, (ds, src.rig, sc, src.initial_estimate),
                          lambda r: seen.append((r["case"], time.monotonic())))
    finally:
        cluster.close()
    assert sorted(c for c, _ in seen) == list(range(6)) and not outcome.errors and not outcome.interrupted
    assert [c for c, _ in seen] == [r["case"] for r in outcome.rows]


def test_interrupted_run_keeps_what_finished(tmp_path: Path) -> None:
    out = tmp_path / "int"
    argv = [PYTHON, "-m", "cartpole_ros.cli.main", "montecarlo", "--cases", "400", "--seed", "3", "--duration", "2",
            "--step", "0.2", "--workers", "1", "--tol", "M=20%", "-o", str(out)]
    # SIGINT at its default in the child, as a shell gives a foreground job: an ignored SIGINT is
    # inherited through exec (a pytest started in the background has it), and the run would then
    # rightly go on to the end.
    proc = start(argv, env=dict(os.environ), preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        table = out / "results.csv"
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            if table.exists() and len(table.read_text().splitlines()) >= 4:  # header + 3 rows
                break
            assert proc.poll() is None, proc.stdout.read()
            time.sleep(0.2)
        else:
            pytest.fail("no rows after 600 s")
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole foreground group
        text, _ = proc.communicate(timeout=120)
    finally:
        stop(proc)
    assert proc.returncode == 130, (f"exit {proc.returncode} after SIGINT (pytest's own SIGINT: "
                                    f"{signal.getsignal(signal.SIGINT)!r})\n" + text[-3000:])
    line = next(l for l in text.splitlines() if l.startswith("interrupted:"))
    done = int(line.split()[1])
    rows = list(csv.DictReader(table.open()))
    assert 3 <= done < 400 and len(rows) == done, (line, len(rows))
    assert [int(r["case"]) for r in rows] == sorted(int(r["case"]) for r in rows)  # sorted at the end
    # each kept row is the case's own result (recomputed here)
    src = from_gains_file(config_path("gains.yaml"))
    sc = evaluate.Scenario(duration=2.0, step=0.2, theta_trip=src.theta_trip_rad)
    s = spec.parse_cli_tolerances(["M=20%"])
    cs = mc_cases.montecarlo_cases(400, 3, s, mc_cases.nominal_values(src.rig, src.rate_hz, sc.theta0))
    ds = evaluate.make_designs(src, cs)
    row = rows[-1]
    mine = evaluate.evaluate_fast(cs[int(row["case"])], ds, src.rig, sc, src.initial_estimate)
    assert cell(mine["max_abs_theta_rad"]) == row["max_abs_theta_rad"] and cell(mine["M"]) == row["M"]
    assert not math.isnan(float(row["max_abs_u_v"]))


def test_existing_scheduler_and_sweep(tmp_path: Path) -> None:
    """--scheduler tcp://HOST:PORT runs on a cluster someone already runs (here: one this test starts),
    and gives the same rows as a LocalCluster; `cartpole sweep` makes one design per grid point."""
    from distributed import LocalCluster

    argv = [PYTHON, "-m", "cartpole_ros.cli.main", "sweep", "--grid", "q1=1,15", "--grid", "cart_viscous_friction=0,3",
            "--duration", "2", "--step", "0.5"]
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        res = subprocess.run(argv + ["--scheduler", cluster.scheduler_address, "--workers", "2", "-o",
                                     str(tmp_path / "ext")], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"Dask scheduler {cluster.scheduler_address} (2 workers)" in res.stdout
    local = subprocess.run(argv + ["--workers", "1", "-o", str(tmp_path / "loc")], cwd=REPO, capture_output=True,
                           text=True, timeout=900)
    assert local.returncode == 0, local.stdout + local.stderr
    assert (tmp_path / "ext" / "results.csv").read_bytes() == (tmp_path / "loc" / "results.csv").read_bytes()
    rows = list(csv.DictReader((tmp_path / "ext" / "results.csv").open()))
    assert [(float(r["q1"]), float(r["cart_viscous_friction"])) for r in rows] == [(1, 0), (1, 3), (15, 0), (15, 3)]
    # one design per grid point: q1 = 1 and q1 = 15 give different runs on the same rig
    assert rows[0]["max_abs_x_m"] != rows[2]["max_abs_x_m"]
    # independent: the q1 = 1 point is the design of `--q 1,1,0,0` run by simulate() here
    from cartpole_ros.core.design import design
    from cartpole_ros.core.rig import default_rig_path, load_rig
    from cartpole_ros.core.simulate import simulate

    sim = simulate(design(load_rig(default_rig_path()), (1.0, 1.0, 0.0, 0.0)), 2.0, 0.5,
                   seed=int(rows[0]["noise_seed"]))
    assert float(rows[0]["max_abs_x_m"]) == float(max(abs(sim.state[:, 0])))
    assert "## Grid points" in (tmp_path / "ext" / "summary.md").read_text()
    bad = subprocess.run(argv + ["--scheduler", "tcp://127.0.0.1:1", "-o", str(tmp_path / "bad")], cwd=REPO,
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "--scheduler tcp://127.0.0.1:1: cannot connect" in bad.stderr, bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "bad").exists(), bad.stderr
