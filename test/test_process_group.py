"""cartpole_ros.orchestration.process_group (end_group, stop_groups): the leader and what it left in its group are
gone, each step only for what still runs; orchestration.procs: what it reads of a process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import psutil
import pytest

from rosgraph import wait_until

from cartpole_ros.orchestration.process_group import end_group, stop_groups
from cartpole_ros.orchestration.procs import cpu_seconds, machine_busy_s, signal_mask_has, thread_ids, threads_report

# A leader that ignores SIGINT (so the second step is needed) and leaves a child in its group.
LEADER = ("import signal, subprocess, sys, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
          "c = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)']); "
          "print(c.pid, flush=True); time.sleep(60)")


def _alive(pid: int) -> bool:
    try:  # a zombie is gone for our purpose
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_end_group_escalates_and_reaps_the_group():
    proc = subprocess.Popen([sys.executable, "-c", LEADER], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        child = int(proc.stdout.readline())
        assert _alive(child)
        status = end_group(proc, ((signal.SIGINT, 0.5), (signal.SIGTERM, 10.0)))
        assert status == -signal.SIGTERM  # SIGINT ignored, SIGTERM ended it
        wait_until(lambda: not _alive(child), 10, what="the child left in the group")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


# Exits on SIGINT (KeyboardInterrupt), after saying it is up.  The handler is set explicitly: Python leaves
# SIGINT ignored when it starts with it ignored, as every child of a background job of a non-interactive
# shell does (a fresh-clone run started that way escalated the polite one too).
POLITE = ("import signal, time; signal.signal(signal.SIGINT, signal.default_int_handler); print('up', flush=True); "
          "time.sleep(60)")
# Ignores SIGINT: only the second step ends it.
STUBBORN = "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); print('up', flush=True); time.sleep(60)"


def _started(code: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, start_new_session=True)
    assert proc.stdout.readline().strip() == "up"  # its handlers are in place
    return proc


def test_stop_groups_escalates_only_what_is_still_running():
    """One deadline a step for all; the next step's signal only to those still running, each announced."""
    polite, stubborn = _started(POLITE), _started(STUBBORN)
    escalated = []
    try:
        status = stop_groups([polite, stubborn], ((signal.SIGINT, 0.5), (signal.SIGTERM, 10.0)),
                             on_escalate=lambda p, sig: escalated.append((p.pid, sig)))
        assert escalated == [(stubborn.pid, signal.SIGTERM)]
        assert status[1] == -signal.SIGTERM and status[0] is not None and status[0] != -signal.SIGTERM
    finally:
        for p in (polite, stubborn):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def test_stop_groups_first_signal_per_process_and_hurry():
    """The first step's signal may depend on the process; hurry() ends the first wait at once."""
    stubborn = _started(STUBBORN)
    chosen = []

    def first(p):
        chosen.append(p.pid)
        return signal.SIGINT

    try:
        status = stop_groups([stubborn], ((first, 60.0), (signal.SIGKILL, 10.0)), hurry=lambda: True)
        assert chosen == [stubborn.pid] and status == [-signal.SIGKILL]
    finally:
        if stubborn.poll() is None:
            os.killpg(stubborn.pid, signal.SIGKILL)
            stubborn.wait()


def test_procs_reads_threads_cpu_time_and_signal_masks():
    """psutil for thread ids and CPU time; by hand the signal mask and the per-thread report."""
    import threading

    assert threading.get_native_id() in thread_ids()
    with_thread = ("import signal, sys, threading, time; signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}); "
                   "threading.Thread(target=time.sleep, args=(60,), daemon=True).start(); "
                   "print('up', flush=True); time.sleep(60)")
    proc = _started(with_thread)
    try:
        assert len(thread_ids(proc.pid)) == 2
        assert signal_mask_has(proc.pid, "SigBlk:", signal.SIGINT)
        assert not signal_mask_has(proc.pid, "SigBlk:", signal.SIGTERM)
        report = threads_report(proc.pid)
        assert len(report) == 2 and all(" state " in line and " wchan " in line for line in report), report
        assert cpu_seconds(proc.pid) is not None and cpu_seconds(proc.pid) >= 0.0
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert cpu_seconds(proc.pid) is None
    with pytest.raises(ProcessLookupError):
        thread_ids(proc.pid)
    busy = machine_busy_s()
    assert busy is not None and busy > 0.0
