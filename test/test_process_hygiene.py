"""The leftover-process check of conftest.py finds what it must: a process a test started and did not end."""

from __future__ import annotations

import subprocess
import sys
import time

import conftest


def test_a_started_process_is_found_until_it_is_ended():
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], start_new_session=True)
    try:
        deadline = time.monotonic() + 10
        while proc.pid not in dict(conftest._leftovers()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.pid in dict(conftest._leftovers()), "the sleeping child carries the marker and is found"
        conftest._kill([proc.pid])
        proc.wait(timeout=10)
        assert proc.pid not in dict(conftest._leftovers())
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_process_without_the_marker_is_not_ours():
    env = {k: v for k, v in __import__("os").environ.items() if k != conftest.MARKER}
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], env=env, start_new_session=True)
    try:
        time.sleep(0.2)
        assert proc.pid not in dict(conftest._leftovers())
    finally:
        proc.kill()
        proc.wait()
