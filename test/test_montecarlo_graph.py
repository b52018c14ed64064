"""The graph path of `cartpole montecarlo`: the real node graph in lockstep, recorded, agrees
with the ideal loop simulate() on every metric - and on every sample before a fault.

Independent checks: the trajectories are read back from the bag (rosbags), compared
sample by sample with simulate(); the controller node's own fault latch is seen in the
bag (0 V from the fault sample on), where the metrics' fault rule put it; the bag opens
with `cartpole analyze` like any run.

Tiers (issue 24): `make test` makes one graph-path run, the fault case for 1.5 simulated s (the
trip latches at sample 619, 1.238 s: 132 samples of 0 V after it), ~25 s beside two CPU-bound
processes; `make soak` runs the three cases for 3 s each (held with noise, the fault, 250 Hz) and
the CLI's graph path (`cartpole montecarlo --graph 2`: two lockstep runs on a Dask cluster, the
fast path and the report; 50-120 s on the loaded machine, where one run of it was all of this
file's share of `make test`): the same run_graph_case and compare, with the CLI's choice of the
worst cases, their domain ids, graph.csv and the summary around them.
"""

from __future__ import annotations

import csv
import dataclasses
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from cartpole_ros.tools.montecarlo import cases as mc_cases
from cartpole_ros.tools.montecarlo import evaluate
from cartpole_ros.tools.montecarlo.designs import from_gains_file
from cartpole_ros.tools.montecarlo.graph import bag_arrays, compare, run_graph_case
from cartpole_ros.tools.montecarlo.report import severity
from cartpole_ros.tools.montecarlo.results import read_table
from cartpole_ros.core.paths import config_path
from cartpole_ros.core.simulate import simulate

import rosgraph
from rosgraph import PYTHON, REPO, consecutive_domain_ids, ros_env, unique_domain_id

pytestmark = pytest.mark.slow

CASES = [
    mc_cases.Case(0, 12345, {"M": 1.1, "noise_std_x": 5e-5, "noise_std_theta": 2e-4}),  # held, with noise
    mc_cases.Case(1, 7, {"cart_viscous_friction": 5.4, "m": 0.21}),  # the IP02's B_eq: the trip latches
    mc_cases.Case(2, 99, {"rate_hz": 250.0, "l": 0.44}),  # another loop rate: designed again at 250 Hz
]


@pytest.mark.parametrize("case,duration", [
    pytest.param(CASES[1], 1.5, id="fault-1.5s"),
    pytest.param(CASES[0], 3.0, id="noise", marks=pytest.mark.soak),
    pytest.param(CASES[1], 3.0, id="fault", marks=pytest.mark.soak),
    pytest.param(CASES[2], 3.0, id="250Hz", marks=pytest.mark.soak),
])
def test_graph_equals_simulate_on_every_metric(case: mc_cases.Case, duration: float, tmp_path: Path) -> None:
    src = from_gains_file(config_path("gains.yaml"))
    sc = evaluate.Scenario(duration=duration, step=0.5, theta_trip=src.theta_trip_rad)
    ds = evaluate.make_designs(src, [case])
    fast = evaluate.evaluate_fast(case, ds, src.rig, sc, src.initial_estimate)
    graph = run_graph_case(case, ds, src.rig, sc, src.initial_estimate, str(tmp_path), unique_domain_id())
    assert graph["lockstep_timeouts"] == 0  # the plant's own count: every sample waited for its command
    diff = compare(fast, graph)
    assert all(v is True or v == 0.0 for v in diff.values()), diff

    # sample by sample, from the bag, against simulate() itself
    inp = evaluate.case_inputs(case, src.rig, src.rate_hz, sc)
    d = dataclasses.replace(ds[evaluate.design_key(inp["rate_hz"], {})], rig=inp["rig"])
    res = simulate(d, sc.duration, sc.step, initial_state=inp["initial_state"], initial_estimate=src.initial_estimate,
                   seed=case.noise_seed)
    n = res.t.size
    a = bag_arrays(Path(graph["_bag"]), inp["rate_hz"], n)
    end = graph["samples"]
    # The run ends at the fault (montecarlo.evaluate's doc; docs/montecarlo.md): at the first estimate with
    # |theta_hat| > the gains file's theta_trip_rad or |x_hat| beyond the rail (or a non-finite one),
    # counted here from simulate()'s own estimates, not by the metrics code.
    trip = yaml.safe_load(Path(config_path("gains.yaml")).read_text())["controller_node"]["ros__parameters"][
        "theta_trip_rad"]
    xhat = res.estimate
    tripped = np.flatnonzero(~np.isfinite(xhat[:, :2]).all(axis=1) | (np.abs(xhat[:, 1]) > trip)
                             | (np.abs(xhat[:, 0]) > inp["rig"].rail_half_length))
    assert end == (int(tripped[0]) if tripped.size else n) and end > 10, (end, tripped[:3], n)
    assert (graph["fault"] == "") == (tripped.size == 0), graph["fault"]
    assert np.array_equal(a["x"][:end], res.state[:end, 0]) and np.array_equal(a["theta"][:end], res.state[:end, 1])
    assert np.array_equal(a["u"][:end], res.voltage[:end])
    if case.index == 1:  # the node latched its fault where the metrics say: 0 V from that sample on
        assert not graph["held"] and graph["fault"] in ("theta", "x")
        assert np.all(a["u"][end:] == 0.0) and a["u"][end - 1] != 0.0
    else:
        assert graph["held"], graph

    ana = subprocess.run([PYTHON, "-m", "cartpole_ros.cli.main", "analyze", graph["_bag"]], cwd=REPO,
                         capture_output=True, text=True, timeout=300)
    assert ana.returncode == 0, ana.stdout + ana.stderr


@pytest.mark.soak
def test_cli_graph_path_worst_cases(tmp_path: Path) -> None:
    base = consecutive_domain_ids(2)[0]  # base + 1 is ours too (the two graph runs)
    out = tmp_path / "mc"
    argv = [PYTHON, "-m", "cartpole_ros.cli.main", "montecarlo", "--cases", "6", "--seed", "2", "--duration", "2.5",
            "--tol", "cart_viscous_friction=0:5.4", "--tol", "M=20%", "--graph", "2", "--domain-base", str(base),
            "--workers", "2", "-o", str(out)]
    res = subprocess.run(argv, cwd=REPO, env=ros_env(base), capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stdout + res.stderr
    rows = list(csv.DictReader((out / "graph.csv").open()))
    # the CLI's output names a failed run's error (and its log) or the metrics that differ; the logs' ends
    # say why (a CI run once had one of the two runs fail with only its truncated row shown)
    logs = "".join(f"\n--- {p.name}:\n{p.read_text(errors='replace')[-3000:]}" for p in sorted((out / "graph").glob("*.log")))
    assert len(rows) == 2 and all(r["agree"] == "true" for r in rows), res.stdout + res.stderr + logs
    assert {r["_domain_id"] for r in rows} == {str(base), str(base + 1)}
    fast = read_table(out / "results.csv")
    worst = sorted(fast, key=lambda r: (severity(r), r["case"]))[:2]
    assert {int(r["case"]) for r in rows} == {int(r["case"]) for r in worst}
    assert "2 of 2 agree with simulate() on every metric" in res.stdout
    assert "worst graph case's bag:" in res.stdout
    for r in rows:
        assert (Path(r["bag"]) / "metadata.yaml").is_file() and (Path(r["bag"]) / "params.yaml").is_file()
    assert "## Graph path" in (out / "summary.md").read_text()


def test_consecutive_domain_ids_skip_the_end_of_a_block(monkeypatch) -> None:
    # The pid-drawn counter at the last id this process may use (101, the last valid id, when pytest runs
    # alone; its share's last under pytest-xdist): unique_domain_id() twice gives that id, then the first.
    monkeypatch.setattr(rosgraph, "_next_domain", len(rosgraph.worker_domain_ids()) - 1)
    ids = consecutive_domain_ids(2)
    assert ids[1] == ids[0] + 1 and ids[1] <= 101, ids
