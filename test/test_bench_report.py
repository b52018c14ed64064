"""`cartpole bench --report` / `--load` / the per-stage profile: the parts that need no ROS graph.

The report's met / not-met column is decided from the figures against the issue's bounds,
checked here on hand-made figures on both sides of each bound; the profile's stages are
differences of the noted times, checked on a hand-made timeline; the load processes really
burn CPU (read with psutil, not from the code) and are gone afterwards.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time

import psutil

from rosgraph import REPO

from cartpole_ros.tools.bench import profile, report
from cartpole_ros.tools.bench.load import CpuLoad


def _condition(missed500=0.05, p99=1.0, floor_p99=1.0, cpu=5.0, jitter=40.0, missed1k=0.4, p99_1k=0.4, theta=0.01,
               rtf200=11.0, rtf500=6.0, rtf_c=31.0):
    g = {"floor_p99_ms": floor_p99, "floor_missed_period_pct": 0.2, "floor_cpu_pct": {n: 4.0 for n in report.NODES},
         "graph_p99_ms": p99, "missed_period_pct": missed500, "cpu_pct": {n: cpu for n in report.NODES},
         "period_jitter_p99_us": jitter, "max_abs_theta_rad": theta}
    g1 = dict(g, missed_period_pct=missed1k, graph_p99_ms=p99_1k)
    return {"500hz": g, "1000hz": g1, "lockstep_200hz": {"rtf": rtf200}, "lockstep_500hz": {"rtf": rtf500},
            "lockstep_composed_200hz": {"rtf": rtf_c}, "load_average_start": [0.1, 0.1, 0.1]}


def _met(rows):
    return {r["target"]: r["met"] for r in rows}


def test_targets_met_on_the_right_side_of_every_bound():
    good = _met(report.target_rows("quiet", _condition()))
    assert len(good) == 12 and all(v is True for v in good.values()), good
    bad = _met(report.target_rows("quiet", _condition(missed500=0.1, p99=1.21, cpu=10.0, jitter=50.0, missed1k=0.5,
                                                      p99_1k=0.5, theta=0.2, rtf200=9.99, rtf500=4.99,
                                                      rtf_c=29.9)))
    assert all(v is False for v in bad.values()), bad
    missing = _met(report.target_rows("quiet", _condition(missed500=math.nan, rtf200=math.nan)))
    assert missing["500 Hz: missed periods < 0.1 % over the window"] is None
    assert missing["lockstep, three processes, 200 Hz ≥ 10× real time"] is None


def test_report_says_what_is_met_and_what_is_not(tmp_path):
    opts = report.ReportOptions(output=tmp_path / "B.md", command="cartpole bench --report B.md")
    text = report.format_report(opts, {"quiet": _condition(), "--load 2": _condition(rtf200=3.0)}, 600.0,
                                {"cpu_model": "x", "cpu_count": 2})
    assert "    cartpole bench --report B.md" in text
    assert "| lockstep, three processes, 200 Hz ≥ 10× real time | --load 2 | 3.00 × | – | – | not met |" in text
    assert "**Met (23 of 24):**" in text and "**Not met (1):** lockstep, three processes, 200 Hz ≥ 10× real time " \
                                             "(--load 2)." in text


def test_profile_stages_are_the_differences_of_the_noted_times():
    period = 5_000_000
    points = {p: {} for p in ("plant_cmd_in", "clock_pub0", "clock_pub1", "js_pub0", "js_pub1", "obs_in", "est_pub0",
                              "est_pub1", "ctl_in", "cmd_pub0", "cmd_pub1", "plant_done")}
    t = 0
    for k in range(100):
        s = k * period
        # the observer's callback starts 4 us before the plant's publish call returns (the other core)
        for p, dt in (("clock_pub0", 10_000), ("clock_pub1", 15_000), ("js_pub0", 5_000), ("obs_in", 100_000),
                      ("js_pub1", 4_000), ("est_pub0", 16_000), ("est_pub1", 10_000), ("ctl_in", 110_000),
                      ("cmd_pub0", 20_000), ("cmd_pub1", 10_000), ("plant_cmd_in", 130_000)):
            t += dt
            points[p][s] = t
        points["plant_done"][s] = points["js_pub1"][s] + 25_000
    st = profile.stages(points, period, skip=10)
    want = {"plant_step": 30, "deliver_js": 100, "observer": 20, "deliver_est": 120, "controller": 20,
            "deliver_cmd": 140, "publish_clock": 15, "publish_js": 104, "publish_est": 10, "publish_cmd": 10,
            "plant_rest": 25, "cycle": 430}
    assert {k: round(v["p50_us"], 6) for k, v in st.items()} == want
    # the stages on the path add up to the cycle; none is negative
    assert sum(want[s] for s in profile.STAGES) == want["cycle"] and min(want.values()) > 0
    assert st["plant_step"]["n"] == 90


def _cpu_s(pid: int) -> float:
    t = psutil.Process(pid).cpu_times()
    return t.user + t.system


def _gone(pid: int) -> bool:
    """Exited (a zombie not yet reaped counts as gone)."""
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_load_processes_burn_cpu_and_are_gone_after():
    with CpuLoad(2) as load:
        pids = load.pids
        assert len(pids) == 2
        t0 = [_cpu_s(p) for p in pids]
        time.sleep(1.0)
        used = [_cpu_s(p) - a for p, a in zip(pids, t0)]
    assert all(u > 0.02 for u in used), used  # CPU-bound: a sleeping process uses ~0 (a shared machine gives it less than a core)
    for p in pids:
        assert _gone(p)


def test_bench_refuses_bad_load_and_report_paths(tmp_path):
    for bad, what in ((["--load", "-1"], "--load"), (["--load", "65"], "--load"),
                      (["--report", str(tmp_path / "no" / "B.md")], "--report"), (["--report", str(tmp_path)], "--report")):
        proc = subprocess.run([sys.executable, "-m", "cartpole_ros.cli.main", "bench", *bad], cwd=REPO,
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, (bad, proc.stdout, proc.stderr)
        assert proc.stderr.startswith("cartpole bench: error:") and what in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr


def test_a_failed_measurement_is_no_figure_and_said(monkeypatch, tmp_path):
    """One failed run (a graph that never closed its loop) must not cost the whole report."""
    from cartpole_ros.tools.bench import floor, graph, lockstep
    from cartpole_ros.tools.bench.graph import GraphError

    def fails(*_a, **_k):
        raise GraphError("the loop never closed")

    for mod, name in ((floor, "run_floor"), (graph, "run_graph"), (lockstep, "run_lockstep")):
        monkeypatch.setattr(mod, name, fails)
    opts = report.ReportOptions(output=tmp_path / "B.md", seconds=1.0, command="cartpole bench --report B.md")
    cond = report.measure_condition(opts, 0, with_profile=True)
    rows = report.target_rows("no added load", cond)
    assert len(rows) == 12 and all(r["met"] is None for r in rows)
    text = report.format_report(opts, {"no added load": cond}, 1.0, {})
    assert "Measurements that failed (no figure): no added load: floor 500 Hz: the loop never closed" in text


def test_lockstep_rows_stand_beside_the_lockstep_floor(tmp_path):
    # the floor's ring ran 2000 cycles/s: 10x real time at 200 Hz, 4x at 500 Hz; no floor for the container
    c = dict(_condition(rtf200=5.0, rtf500=2.0), lockstep_floor={"floor_lockstep_cycles_per_s": 2000.0})
    rows = {r["target"]: r for r in report.target_rows("quiet", c)}
    r200 = rows["lockstep, three processes, 200 Hz ≥ 10× real time"]
    r500 = rows["lockstep, three processes, 500 Hz ≥ 5× real time"]
    rc = rows["lockstep, composed in one process, 200 Hz ≥ 30×"]
    assert (r200["floor"], r200["ratio"], r500["floor"], r500["ratio"]) == (10.0, 0.5, 4.0, 0.5)
    assert rc["floor"] is None and rc["ratio"] is None
    text = report.format_report(report.ReportOptions(output=tmp_path / "B.md"), {"quiet": c}, 60.0, {})
    assert "| lockstep, three processes, 200 Hz ≥ 10× real time | quiet | 5.00 × | 10.00 × | 0.50 | not met |" in text
