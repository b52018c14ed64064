"""The timing floor ring (issue 5 item 3a): runs, measures, and always cleans up.

Tiers (issue 24): `make test` measures over 1 s windows (200 periods of the 200 Hz ring, a few
hundred lockstep cycles: enough for every figure the checks compare), the soak over the 3 s of
before; the tests that kill a child at the window's start are the same in both (the window's
length does not matter there).
"""

from __future__ import annotations

import math
import os
import signal

import psutil
import pytest

from cartpole_ros.core.cpus import format_cpu_list, parse_cpu_list
from cartpole_ros.tools.bench.floor import FloorError, run_floor
from rosgraph import unique_domain_id

DOMAIN_ID = unique_domain_id()  # this file's own ROS_DOMAIN_ID


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        pass
    else:
        return False
    try:
        os.killpg(pid, 0)  # each child leads its own process group
    except ProcessLookupError:
        return True
    return False


def test_parse_cpu_list():
    assert parse_cpu_list(None) is None
    assert parse_cpu_list("") is None
    assert parse_cpu_list("0") == {0}
    assert parse_cpu_list("0,1") == {0, 1}
    assert parse_cpu_list("0-2") == {0, 1, 2}
    assert parse_cpu_list([1]) == {1}
    with pytest.raises(ValueError):
        parse_cpu_list("1-0")


def test_format_cpu_list_is_what_parse_cpu_list_reads():
    assert format_cpu_list(None) == "" and format_cpu_list(set()) == ""
    assert format_cpu_list({2, 0, 1}) == "0,1,2"
    assert parse_cpu_list(format_cpu_list({3, 1})) == {1, 3}


# The window asked for, s: 1 in `make test`, 3 in the soak.
WINDOW_S = [pytest.param(1, id="1s"), pytest.param(3, id="3s", marks=pytest.mark.soak)]


@pytest.mark.slow
@pytest.mark.parametrize("window_s", WINDOW_S)
def test_floor_ring_measures_and_cleans_up(window_s):
    seen: dict = {}
    res = run_floor(200, window_s, domain_id=DOMAIN_ID, on_started=seen.update)
    assert res["floor_samples"] > 100 * window_s  # half the window's 200 Hz periods
    for key in ("floor_p50_ms", "floor_p99_ms", "floor_max_ms"):
        assert math.isfinite(res[key]) and res[key] > 0, (key, res[key])
    assert res["floor_p50_ms"] <= res["floor_p99_ms"] <= res["floor_max_ms"]
    # Missed periods (the module's doc): samples answered after the next one (overruns) or never (lost),
    # plus periods the timer skipped, as a share of all periods of the window -- and the window's periods
    # are its length at the rate, counted here from the window the plant reports (window_s asked for).
    sent, lost, overruns, skipped = (res[f"floor_{k}"] for k in ("sent", "lost", "overruns", "skipped"))
    periods = sent + skipped
    assert res["floor_window_s"] >= window_s and abs(periods - res["floor_window_s"] * 200) <= 1, (periods, res)
    assert res["floor_samples"] == sent - lost and 0 <= overruns <= sent - lost, res
    assert res["floor_missed_period_pct"] == pytest.approx(100.0 * (lost + overruns + skipped) / periods), res
    assert set(res["floor_cpu_pct"]) == {"plant", "observer", "controller"}
    assert all(math.isfinite(v) and v >= 0 for v in res["floor_cpu_pct"].values())
    assert set(seen) == {"plant", "observer", "controller"}
    assert res["pids"] == seen
    for role, pid in seen.items():
        assert _gone(pid), f"{role} (pid {pid}) still running"


@pytest.mark.slow
@pytest.mark.parametrize("window_s", WINDOW_S)
def test_lockstep_floor_runs_back_to_back_and_cleans_up(window_s):
    """No timer: each sample goes out as the last command comes back, over the window asked for
    (window_s, seen from here).  (Beside two CPU-bound processes the cycle's median was 0.57 ms but its
    mean 1.46 ms: a long tail, so cycles/s is not 1 / median and is not checked against it.)"""
    seen: dict = {}
    res = run_floor(500, window_s, domain_id=DOMAIN_ID, lockstep=True, on_started=seen.update)
    n, per_s = res["floor_lockstep_cycles"], res["floor_lockstep_cycles_per_s"]
    assert abs(n / window_s - per_s) <= 0.1 * per_s, (n, per_s)  # the window is the window_s asked for
    # back to back: a sample goes out only once the last one is answered, so none of the window is
    # left unanswered (a timer would run ahead of a slow ring and leave samples behind)
    assert res["floor_lockstep_unanswered"] == 0 and n > 100
    assert 0 < res["floor_lockstep_cycle_p50_ms"] <= res["floor_lockstep_cycle_p99_ms"]
    for role, pid in seen.items():
        assert _gone(pid), f"{role} (pid {pid}) still running"


def _allowed_cpus(pid: int) -> set[str]:
    """The CPU list ('0', '0,1') each thread of pid may run on (DDS threads included)."""
    return {format_cpu_list(os.sched_getaffinity(t.id)) for t in psutil.Process(pid).threads()}


@pytest.mark.slow
@pytest.mark.parametrize("victim", ["observer", "plant"])
def test_floor_cleans_up_when_a_child_dies(victim):
    seen: dict = {}
    affinity: dict = {}

    def kill_victim(pids):
        seen.update(pids)
        for role, pid in pids.items():
            affinity[role] = _allowed_cpus(pid)
        os.kill(pids[victim], signal.SIGKILL)

    with pytest.raises(FloorError, match=victim):
        run_floor(200, 3, domain_id=DOMAIN_ID, warmup_s=0.2, grace_s=2.0,
                  cpu_affinity="0", on_window_start=kill_victim)
    assert set(seen) == {"plant", "observer", "controller"}
    # --cpu-affinity pins every thread of every child, DDS threads included.
    assert affinity == {role: {"0"} for role in seen}
    for role, pid in seen.items():
        assert _gone(pid), f"{role} (pid {pid}) still running"
