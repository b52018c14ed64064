"""cartpole_ros.orchestration.process_group.end_group: the leader and what it left in its group are gone."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import psutil

from rosgraph import wait_until

from cartpole_ros.orchestration.process_group import end_group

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
