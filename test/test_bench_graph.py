"""``cartpole bench`` (issue 5 item 3): one short run prints one valid JSON object with every
required key and finite numbers, and leaves no process behind.

No timing assertions: the targets are checked by the benchmark itself (BENCHMARKS.md),
never by timed unit tests on a shared machine.

Tiers (issue 24): `make test` runs the command in this process with stand-ins for its floor,
graph and lockstep runs (what the command itself does with their figures: every key, the
ratios, the one run's figures, every process id); the soak runs it for real (a floor ring, the
graph, four lockstep runs: 14 processes, ~30 s on the loaded machine) with the same checks and
those only a real run can answer (the window's periods, nothing left running).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys

import psutil
import pytest

from conftest import MARKER
from rosgraph import REPO, unique_domain_id

DOMAIN_ID = unique_domain_id()  # this file's own ROS_DOMAIN_ID

REQUIRED = ("rate_hz", "floor_p50_ms", "floor_p99_ms", "graph_p50_ms", "graph_p99_ms", "p99_ratio",
            "missed_period_pct", "lockstep_rtf_200hz", "cpu_pct", "core_step_us")
ALSO = ("p50_ratio", "lockstep_rtf_500hz", "graph_max_ms", "floor_max_ms", "load_average",
        "lockstep_container_rtf_200hz", "lockstep_container_rtf_500hz",
        "core_observer_controller_numpy_us")
NODES = ("plant", "observer", "controller")


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


def _processes_on_domain(domain: int) -> list[str]:
    """Command lines of live processes of this repo that run on ``domain`` and were started by this
    pytest session (the session's marker, conftest.MARKER: a concurrent run that drew the same
    domain id is not ours)."""
    found = []
    session = os.environ[MARKER]
    for p in psutil.process_iter():
        if p.pid == os.getpid():
            continue
        try:
            env = p.environ()
            cmd = " ".join(p.cmdline())
        except psutil.Error:
            continue
        if (env.get("ROS_DOMAIN_ID") == str(domain) and env.get(MARKER) == session and "cartpole_ros" in cmd
                and _alive(p.pid)):
            found.append(f"{p.pid}: {cmd}")
    return found


SECONDS, RATE = 3, 200  # the window asked for: --seconds 3 at --rate 200
ARGS = ["--seconds", str(SECONDS), "--rate", str(RATE), "--json", "--warmup", "0.5", "--lockstep-seconds", "2",
        "--domain-id", str(DOMAIN_ID)]


class _StandIns:
    """In place of the floor ring, the graph and the lockstep runs (``one_run`` imports them from
    their modules): figures a real run of SECONDS at RATE could give, distinct where the command
    passes them on (a swapped key shows), and made-up process ids, so that what the command does
    with them can be checked."""

    def __init__(self):
        self.pids: list[int] = []

    def _pids(self, names) -> dict:
        pids = {name: 900_000 + len(self.pids) + i for i, name in enumerate(names)}
        self.pids += pids.values()
        return pids

    def floor(self, rate_hz, seconds, **_kw):
        return {"floor_p50_ms": 0.41, "floor_p99_ms": 0.93, "floor_max_ms": 1.7, "floor_missed_period_pct": 0.5,
                "floor_cpu_pct": {n: 3.0 for n in NODES}, "floor_samples": int(rate_hz * seconds) - 3,
                "floor_window_s": float(seconds), "pids": self._pids(NODES)}

    def graph(self, rate_hz, seconds, **_kw):
        answered, lost, overruns, skipped = int(rate_hz * seconds) - 2, 1, 4, 1
        return {"graph_p50_ms": 0.82, "graph_p99_ms": 2.79, "graph_max_ms": 4.1,
                "missed_period_pct": 100.0 * (lost + overruns + skipped) / (answered + lost + skipped),
                "graph_samples": answered, "graph_lost": lost, "graph_overruns": overruns, "graph_skipped": skipped,
                "graph_period_jitter_p99_ms": 0.05, "cpu_pct": {n: 11.0 for n in NODES},
                "background_cpu_pct": 20.0, "graph_summaries": ["plant_node summary: stand-in"],
                "pids": self._pids(NODES)}

    def lockstep(self, rate_hz, seconds, composed=False, **_kw):
        return {"rtf": 7.5 if composed else 3.5, "rtf_total": 3.0, "cycle_us_p50": 210.0, "lockstep_timeouts": 0,
                "background_cpu_pct": 20.0, "pids": self._pids(["container"] if composed else NODES)}


def _bench_in_this_process(monkeypatch) -> tuple[dict, list[int]]:
    """``cartpole bench ARGS`` through the CLI's own main() here, the runs stood in for: (JSON, their pids)."""
    import contextlib
    import io

    from cartpole_ros.cli.main import main
    from cartpole_ros.tools.bench import core, floor, graph, lockstep

    fake = _StandIns()
    monkeypatch.setattr(floor, "run_floor", fake.floor)
    monkeypatch.setattr(graph, "run_graph", fake.graph)
    monkeypatch.setattr(lockstep, "run_lockstep", fake.lockstep)
    measure = core.measure  # the real core-step timing, 100 steps instead of 5 x 2000 (~3 s of CPU)
    monkeypatch.setattr(core, "measure", lambda **kw: measure(steps=100, repeats=1, **kw))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["bench", *ARGS]) == 0
    return out.getvalue(), fake.pids


def _bench_as_a_process() -> str:
    cmd = [sys.executable, "-m", "cartpole_ros.cli.main", "bench", *ARGS]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(DOMAIN_ID))
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    assert proc.returncode == 0, err[-3000:]
    return out


@pytest.mark.parametrize("runs", ["stand-ins", pytest.param("real", marks=[pytest.mark.slow, pytest.mark.soak])])
def test_bench_json_has_every_key_and_cleans_up(runs, monkeypatch):
    real = runs == "real"
    if real:
        out = _bench_as_a_process()
    else:
        out, stand_in_pids = _bench_in_this_process(monkeypatch)
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one JSON line, got {len(lines)}: {out[:2000]}"
    res = json.loads(lines[0])  # strict JSON: NaN would have been written as null
    assert isinstance(res, dict)
    for key in REQUIRED + ALSO:
        assert key in res, key
    for key in REQUIRED + ALSO:
        if key in ("cpu_pct", "load_average"):
            continue
        assert _finite(res[key]), (key, res[key])
    assert res["rate_hz"] == 200.0
    assert set(res["cpu_pct"]) == set(NODES)
    assert all(_finite(v) and v >= 0 for v in res["cpu_pct"].values()), res["cpu_pct"]
    assert len(res["load_average"]) == 3 and all(_finite(v) for v in res["load_average"])
    for key in ("cpu_model", "cpu_count", "python", "rclpy"):
        assert res["machine"][key], key
    # Consistency (not timing): ordered percentiles, ratios are the quotients, percentages.
    assert res["graph_p50_ms"] <= res["graph_p99_ms"] <= res["graph_max_ms"]
    assert res["floor_p50_ms"] <= res["floor_p99_ms"] <= res["floor_max_ms"]
    assert res["p99_ratio"] == pytest.approx(res["graph_p99_ms"] / res["floor_p99_ms"])
    assert res["graph_samples"] > 0 and res["lockstep_rtf_200hz"] > 0
    assert res["per_run"] and len(res["per_run"]) == 1
    run = res["per_run"][0]
    assert res["missed_period_pct"] == run["missed_period_pct"]  # one run: its figure is the result
    # Every process the benchmark started is named: floor, graph, 2 lockstep rates x (3 nodes + 1 container).
    assert len(res["pids"]) >= 3 + 3 + 2 * 3 + 2
    if not real:
        assert res["pids"] == stand_in_pids  # each run's, in order, none left out
        return
    # Missed periods (bench.graph's doc): samples answered after the next one was taken (overruns),
    # never or refused (lost), plus timer periods the plant skipped, over all periods of the window; the
    # window's periods are what was answered, lost or skipped, and the window spans the 3 s asked for
    # at 200 Hz (it ends at the first sample 3 s after its start; a second more only if the plant
    # stalled at its very end).
    answered, lost, overruns, skipped = (run[f"graph_{k}"] for k in ("samples", "lost", "overruns", "skipped"))
    periods = answered + lost + skipped
    assert SECONDS * RATE - 1 <= periods <= (SECONDS + 1) * RATE and 0 <= overruns <= answered, run
    assert run["missed_period_pct"] == pytest.approx(100.0 * (lost + overruns + skipped) / periods), run
    # Nothing left behind: every process the benchmark started is gone, nothing runs on its domain.
    assert [pid for pid in res["pids"] if _alive(pid)] == []
    assert _processes_on_domain(DOMAIN_ID) == []


@pytest.mark.parametrize("how", ["main", pytest.param("process", marks=pytest.mark.soak)])
def test_bench_refuses_bad_arguments(how):
    """Through the CLI's own main() in this process (`make test`), as a process (the soak)."""
    from test_analysis_support import main_result

    for bad in (["--rate", "0"], ["--seconds", "-1"], ["--runs", "0"], ["--cpu-affinity", "1-0"]):
        if how == "main":
            proc = main_result("bench", *bad)
        else:
            proc = subprocess.run([sys.executable, "-m", "cartpole_ros.cli.main", "bench", *bad], cwd=REPO,
                                  capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, (bad, proc.stdout, proc.stderr)
        assert proc.stderr.startswith("cartpole bench: error:"), proc.stderr
        assert "Traceback" not in proc.stderr
