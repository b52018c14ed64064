"""CPU claims (orchestration/launch/cpu_claims.py): launchers choosing at the same instant choose apart.

Two real processes released by one barrier choose with the documented rule (the CPU with the fewest
other graphs' nodes, the lowest on a tie) on CPUs {0, 1}: every round they get different CPUs --
from /proc alone both would see nobody and take CPU 0.  A claim whose launcher is gone is not
counted; with one CPU both take it and each sees the other as sharing it.  No ROS, no real time.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import subprocess
import sys

from cartpole_ros.orchestration.launch import cpu_claims
from cartpole_ros.orchestration.launch.options import auto_cpu


def _rule(allowed):
    return lambda occupied: {auto_cpu(allowed, occupied)}


def _chooser(directory, allowed, start, chosen, out):
    start.wait()
    cpus, claim, sharing, problem = cpu_claims.claim_cpus(_rule(allowed), 3, f"pid {os.getpid()}",
                                                           lambda _excluded: {}, directory)
    out.put((sorted(cpus), [g.pid for g in sharing], problem))
    chosen.wait()  # both claims stand until both have chosen (two running launchers)
    claim.release()


def _race(directory, allowed, n=2):
    ctx = mp.get_context("fork")
    start, chosen, out = ctx.Barrier(n), ctx.Barrier(n), ctx.Queue()
    procs = [ctx.Process(target=_chooser, args=(directory, allowed, start, chosen, out)) for _ in range(n)]
    for p in procs:
        p.start()
    try:
        results = [out.get(timeout=30) for _ in procs]
    finally:
        for p in procs:
            p.join(timeout=30)
    assert all(p.exitcode == 0 for p in procs), [p.exitcode for p in procs]
    return results, [p.pid for p in procs]


def test_two_launchers_choosing_together_get_different_cpus(tmp_path):
    for round_ in range(20):
        directory = tmp_path / f"round{round_}"
        results, _pids = _race(directory, [0, 1])
        assert sorted(cpus for cpus, _s, _p in results) == [[0], [1]], (round_, results)
        assert all(not sharing and problem is None for _c, sharing, problem in results), results
        assert not list(directory.glob("*.json"))  # both released


def test_on_one_cpu_both_take_it_and_the_second_says_it_shares(tmp_path):
    results, pids = _race(tmp_path, [0])
    assert [cpus for cpus, _s, _p in results] == [[0], [0]]
    # exactly one of them (the one that chose second) saw the other's claim
    seen = sorted(len(sharing) for _c, sharing, _p in results)
    assert seen == [0, 1], results
    assert {s for _c, sharing, _p in results for s in sharing} <= set(pids)


def test_a_claim_of_a_launcher_that_is_gone_is_not_counted(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    tmp_path.mkdir(exist_ok=True)
    (tmp_path / "stale.json").write_text(json.dumps(
        {"pid": int(dead.stdout), "start_time": 0.0, "cpus": [0], "nodes": 3, "label": "killed -9"}))
    # a live pid whose process started at another time than the claim says: pid reuse
    (tmp_path / "reused.json").write_text(json.dumps(
        {"pid": os.getpid(), "start_time": 1.0, "cpus": [0], "nodes": 3, "label": "reused pid"}))
    cpus, claim, sharing, problem = cpu_claims.claim_cpus(_rule([0, 1]), 3, "me", lambda _e: {}, tmp_path)
    assert cpus == {0} and sharing == [] and problem is None
    claim.release()


def test_a_live_claim_is_counted_and_its_nodes_not_twice(tmp_path):
    import psutil

    record = {"pid": os.getppid(), "start_time": psutil.Process(os.getppid()).create_time(), "cpus": [0],
              "nodes": 3, "label": "namespace /rig2"}
    (tmp_path / "other.json").write_text(json.dumps(record))
    excluded = []

    def unclaimed(pids):
        excluded.append(set(pids))
        return {}

    cpus, claim, _sharing, _problem = cpu_claims.claim_cpus(_rule([0, 1]), 3, "me", unclaimed, tmp_path)
    assert cpus == {1}
    assert excluded == [{os.getppid()}]  # its /proc nodes are left to the claim
    claim.release()
    # and /proc nodes of a launcher without a claim still count: 3 unclaimed on CPU 1, the claim's 3 on CPU 0
    cpus, claim, _s, _p = cpu_claims.claim_cpus(_rule([0, 1]), 3, "me", lambda _e: {1: 4}, tmp_path)
    assert cpus == {0}
    claim.release()


def test_no_writable_claims_directory_falls_back_with_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    cpus, claim, sharing, problem = cpu_claims.claim_cpus(_rule([0, 1]), 3, "me", lambda _e: {1: 3},
                                                          blocker / "claims")
    assert cpus == {0} and sharing == []
    assert problem is not None and "cannot write CPU claims" in problem and str(blocker) in problem
    assert "\n" not in problem
    claim.release()


def test_claims_directory_follows_the_environment(tmp_path):
    assert cpu_claims.claims_dir({"CARTPOLE_RUN_DIR": str(tmp_path)}) == tmp_path / "cpu-claims"
    assert cpu_claims.claims_dir({"XDG_RUNTIME_DIR": "/run/user/7"}).parts[-3:] == ("7", "cartpole_ros",
                                                                                     "cpu-claims")
