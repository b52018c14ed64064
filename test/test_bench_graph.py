"""``cartpole bench`` (issue 5 item 3): one short run prints one valid JSON object with every
required key and finite numbers, and leaves no process behind.

No timing assertions: the targets are checked by the benchmark itself (BENCHMARKS.md),
never by timed unit tests on a shared machine.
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
    """Command lines of live processes of this repo that run on ``domain``."""
    found = []
    for p in psutil.process_iter():
        if p.pid == os.getpid():
            continue
        try:
            env = p.environ()
            cmd = " ".join(p.cmdline())
        except psutil.Error:
            continue
        if env.get("ROS_DOMAIN_ID") == str(domain) and "cartpole_ros" in cmd and _alive(p.pid):
            found.append(f"{p.pid}: {cmd}")
    return found


@pytest.mark.slow
def test_bench_json_has_every_key_and_cleans_up():
    cmd = [sys.executable, "-m", "cartpole_ros.cli.main", "bench", "--seconds", "3", "--rate", "200", "--json",
           "--warmup", "0.5", "--lockstep-seconds", "2", "--domain-id", str(DOMAIN_ID)]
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
    # Missed periods (bench.graph's doc): samples answered after the next one was taken (overruns),
    # never or refused (lost), plus timer periods the plant skipped, over all periods of the window; the
    # window's periods are what was answered, lost or skipped, and the window spans the 3 s asked for
    # at 200 Hz (it ends at the first sample 3 s after its start; a second more only if the plant
    # stalled at its very end).
    run = res["per_run"][0]
    answered, lost, overruns, skipped = (run[f"graph_{k}"] for k in ("samples", "lost", "overruns", "skipped"))
    periods = answered + lost + skipped
    assert 3 * 200 - 1 <= periods <= 4 * 200 and 0 <= overruns <= answered, run
    assert run["missed_period_pct"] == pytest.approx(100.0 * (lost + overruns + skipped) / periods), run
    assert res["missed_period_pct"] == run["missed_period_pct"]  # one run: its figure is the result
    # Nothing left behind: every process the benchmark started is gone, nothing runs on its domain.
    assert len(res["pids"]) >= 3 + 3 + 2 * 3 + 2
    assert [pid for pid in res["pids"] if _alive(pid)] == []
    assert _processes_on_domain(DOMAIN_ID) == []


def test_bench_refuses_bad_arguments():
    for bad in (["--rate", "0"], ["--seconds", "-1"], ["--runs", "0"], ["--cpu-affinity", "1-0"]):
        proc = subprocess.run([sys.executable, "-m", "cartpole_ros.cli.main", "bench", *bad], cwd=REPO,
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, (bad, proc.stdout, proc.stderr)
        assert proc.stderr.startswith("cartpole bench: error:"), proc.stderr
        assert "Traceback" not in proc.stderr
