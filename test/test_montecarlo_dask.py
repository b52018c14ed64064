"""`cartpole montecarlo` on Dask: the same seed gives the same table on 1 worker and on 2,
that table is the one a plain serial loop over simulate() gives (no Dask), the report is
written (results.parquet too), and a run interrupted half-way keeps what finished.

Tiers (issue 24): the fixed cost of each command is its start (python-control, a LocalCluster
of worker processes, the report's figures), not its cases, so `make test` runs the 1-and-2-worker
comparison on 6 cases (both outcomes among them: 3 held, 3 fell) and the soak tier re-checks it
on 30.  The two runs of a comparison run side by side.  One LocalCluster of 2 worker processes
serves the module (:func:`cluster`: the "existing scheduler" and run_all's cluster), and the
refused-port run, which waits out distributed's 30 s connect timeout before it can say so, starts
with the module (:func:`unreachable_scheduler`) so that its wait overlaps the other tests.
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
DURATION = "2.5"
SWEEP = [PYTHON, "-m", "cartpole_ros.cli.main", "sweep", "--grid", "q1=1,15", "--grid", "cart_viscous_friction=0,3",
         "--duration", "2", "--step", "0.5"]


def _side_by_side(*argvs: list[str], timeout: float = 900) -> list[subprocess.CompletedProcess]:
    """Run the commands at the same time (each is mostly its start); their results, in order."""
    procs = [subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              start_new_session=True) for argv in argvs]
    try:
        outputs = [p.communicate(timeout=timeout) for p in procs]
        return [subprocess.CompletedProcess(p.args, p.returncode, *o) for p, o in zip(procs, outputs)]
    finally:
        for p in procs:
            stop(p)


@pytest.fixture(scope="module")
def cluster():
    """A Dask LocalCluster of 2 worker processes (one thread each) for the module's tests."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        yield c


@pytest.fixture(scope="module", autouse=True)
def unreachable_scheduler(tmp_path_factory):
    """`cartpole sweep --scheduler tcp://127.0.0.1:1` (nothing listens there), started with the module:
    it says "cannot connect" only after distributed's 30 s connect timeout; the process and its -o DIR."""
    out = tmp_path_factory.mktemp("unreachable") / "bad"
    proc = start(SWEEP + ["--scheduler", "tcp://127.0.0.1:1", "-o", str(out)], env=dict(os.environ),
                 stderr=subprocess.PIPE)
    try:
        yield proc, out
    finally:
        stop(proc)


def _montecarlo(out: Path, n_cases: int, *extra: str) -> list[str]:
    argv = [PYTHON, "-m", "cartpole_ros.cli.main", "montecarlo", "--cases", str(n_cases), "--seed", "11",
            "--duration", DURATION, "--step", "0.5", "-o", str(out)]
    for t in TOLS:
        argv += ["--tol", t]
    return argv + list(extra)


@pytest.fixture(scope="module", params=[6, pytest.param(30, marks=pytest.mark.soak)])
def seed_11_runs(request, tmp_path_factory):
    """`cartpole montecarlo --seed 11` on 1 and on 2 workers, side by side: (n_cases, DIR, the two results);
    DIR/w1 and DIR/w2 are their -o."""
    n_cases, tmp_path = request.param, tmp_path_factory.mktemp("seed11")
    return n_cases, tmp_path, _side_by_side(_montecarlo(tmp_path / "w1", n_cases, "--workers", "1"),
                                            _montecarlo(tmp_path / "w2", n_cases, "--workers", "2"))


def test_same_seed_same_table_on_1_and_2_workers(seed_11_runs) -> None:
    n_cases, tmp_path, (one, two) = seed_11_runs
    assert one.returncode == 0, one.stdout + one.stderr
    assert two.returncode == 0, two.stdout + two.stderr
    assert "Dask LocalCluster, 1 worker process" in one.stdout and "2 worker processes" in two.stdout
    t1 = (tmp_path / "w1" / "results.csv").read_bytes()
    t2 = (tmp_path / "w2" / "results.csv").read_bytes()
    assert t1 == t2
    rows = list(csv.DictReader(t1.decode().splitlines()))
    assert [int(r["case"]) for r in rows] == list(range(n_cases))

    # independent of Dask: the same cases made here and run one after another in this process
    src = from_gains_file(config_path("gains.yaml"))
    sc = evaluate.Scenario(duration=float(DURATION), step=0.5, theta_trip=src.theta_trip_rad)
    nominal = mc_cases.nominal_values(src.rig, src.rate_hz, sc.theta0)
    s = spec.parse_cli_tolerances(TOLS)
    cs = mc_cases.montecarlo_cases(n_cases, 11, s, nominal)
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
    assert f"**Held: {held} of {n_cases} cases" in summary and "What drives the failures" in summary
    # says that Parquet was written (pyarrow is pinned): the same table, readable with pyarrow
    assert f"wrote {out / 'results.parquet'}" in two.stdout, two.stdout
    import pyarrow.parquet as pq

    parquet = pq.read_table(out / "results.parquet").to_pylist()
    assert [[cell(r[c]) for c in cols] for r in parquet] == [[row[c] for c in cols] for row in rows]


def test_the_run_writes_the_parquet_table(seed_11_runs) -> None:
    """docs/montecarlo.md: results.parquet holds the table of results.csv (pyarrow is pinned in
    requirements.txt): pyarrow reads it back, every cell as the CSV wrote it, in the CSV's column order."""
    import pyarrow.parquet as pq

    n_cases, tmp_path, (res, _) = seed_11_runs
    out = tmp_path / "w1"
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"wrote {out / 'results.parquet'}" in res.stdout, res.stdout
    table = pq.read_table(out / "results.parquet")
    with (out / "results.csv").open(newline="") as f:
        rows = list(csv.reader(f))
    assert table.column_names == rows[0] and table.num_rows == len(rows) - 1 == n_cases
    assert dict(zip(table.column_names, (str(t) for t in table.schema.types)))["held"] == "bool"
    assert [[cell(v) for v in r.values()] for r in table.to_pylist()] == rows[1:]


def test_run_all_streams_results_in_completion_order(cluster) -> None:
    """run_all hands each row over as it finishes (the CSV is appended from that callback)."""
    src = from_gains_file(config_path("gains.yaml"))
    sc = evaluate.Scenario(duration=0.2, step=0.1)
    cs = [mc_cases.Case(i, i, {}) for i in range(6)]
    ds = evaluate.make_designs(src, cs)
    seen: list[tuple[int, float]] = []
    client = open_cluster(cluster.scheduler_address, 2)
    try:
        outcome = run_all(client, fast_task, cs, (ds, src.rig, sc, src.initial_estimate),
                          lambda r: seen.append((r["case"], time.monotonic())))
    finally:
        client.close()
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


def test_existing_scheduler_and_sweep(tmp_path: Path, cluster, unreachable_scheduler) -> None:
    """--scheduler tcp://HOST:PORT runs on a cluster someone already runs (here: the module's),
    and gives the same rows as a LocalCluster; `cartpole sweep` makes one design per grid point."""
    res, local = _side_by_side(SWEEP + ["--scheduler", cluster.scheduler_address, "--workers", "2", "-o",
                                        str(tmp_path / "ext")],
                               SWEEP + ["--workers", "1", "-o", str(tmp_path / "loc")])
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"Dask scheduler {cluster.scheduler_address} (2 workers)" in res.stdout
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
    proc, bad_out = unreachable_scheduler
    _, bad_stderr = proc.communicate(timeout=300)
    assert proc.returncode == 2 and "--scheduler tcp://127.0.0.1:1: cannot connect" in bad_stderr, bad_stderr
    assert len(bad_stderr.strip().splitlines()) == 1 and not bad_out.exists(), bad_stderr
