"""Ending a process started in its own process group (``start_new_session=True``): the leader
and whatever it left behind in its group.  Plain Python (no rclpy)."""

from __future__ import annotations

import os
import signal
import subprocess


def end_group(proc: subprocess.Popen, steps=((signal.SIGINT, 10.0), (signal.SIGKILL, 5.0))) -> int | None:
    """Send each ``(signal, seconds to wait)`` of ``steps`` to ``proc``'s group until the leader has
    exited, then SIGKILL what is left in the group.  Returns the leader's exit status (None if it
    outlived every step)."""
    if proc.poll() is None:
        for sig, wait in steps:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                proc.wait(timeout=wait)
                break
            except subprocess.TimeoutExpired:
                continue
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # children the leader left behind in its group
    except (ProcessLookupError, PermissionError):
        pass
    return proc.returncode
