"""The leftover-process check of conftest.py finds what it must: a process a test started and did not end."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import conftest
from rosgraph import wait_until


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
    env = {k: v for k, v in os.environ.items() if k != conftest.MARKER}
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], env=env, start_new_session=True)
    try:
        # Running its own program (Popen returns once the exec succeeded), with its own environment that
        # /proc shows: there is something to look at, and it is not ours.  Popen returns when the exec
        # closes the child's close-on-exec pipe, which the kernel does before it lays out the new
        # environment: /proc/PID/environ reads empty for that moment (seen beside two CPU-bound processes).
        environ = wait_until(lambda: [e for e in Path(f"/proc/{proc.pid}/environ").read_bytes().split(b"\0") if e],
                             10, what="the child's environment in /proc")
        assert b"PATH=" + os.environ["PATH"].encode() in environ
        assert not any(e.startswith(conftest.MARKER.encode() + b"=") for e in environ)
        assert proc.pid not in dict(conftest._leftovers())
    finally:
        proc.kill()
        proc.wait()
