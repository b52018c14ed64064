"""Ending processes started in their own process group (``start_new_session=True``): the leaders
and whatever they left behind in their groups.  Plain Python (no rclpy).

:func:`stop_groups` is the one escalation (e.g. SIGINT -> SIGTERM -> SIGKILL) of the project: the
launcher (:func:`cartpole_ros.orchestration.launch.processes.stop_children`), the benchmarks, the
viewer of ``cartpole play --view``, the Monte Carlo runs and the tests stop their processes with it,
each with its own signals, grace periods and logging.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from typing import Callable, Sequence

POLL_S = 0.02  # how often a wait looks whether the processes have exited


def _signal_group(proc: subprocess.Popen, sig: int) -> bool:
    """``sig`` to ``proc``'s group; False when the group is gone (nothing left to wait for)."""
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def stop_groups(procs: Sequence[subprocess.Popen], steps, *,
                on_escalate: Callable[[subprocess.Popen, int], None] | None = None,
                hurry: Callable[[], bool] | None = None, kill_leftovers: bool = True) -> list[int | None]:
    """Stop ``procs``, each the leader of its own process group, step by step.

    ``steps``: ``(signal, seconds)`` pairs.  Each step sends its signal to the group of every process
    still running, then waits up to ``seconds`` (one deadline for all of them) until they have
    exited; the next step goes to those still running.  A step's signal may be a function of the
    process (the launcher's first step: SIGTERM for a node still starting, else SIGINT).
    ``on_escalate(proc, sig)`` is called just before each signal of the second and later steps (the
    launcher logs there); ``hurry()`` true cuts the first step's wait short (a second Ctrl-C).
    ``kill_leftovers``: at the end SIGKILL every group, whatever its leader left behind.
    Returns each process's exit status (None while it still runs)."""
    running = [p for p in procs if p.poll() is None]
    for i, (sig, wait_s) in enumerate(steps):
        left = [p for p in running if p.poll() is None]
        if not left:
            break
        for p in left:
            s = sig(p) if callable(sig) else sig
            if i and on_escalate is not None:
                on_escalate(p, s)
            if not _signal_group(p, s):
                running.remove(p)  # its group is gone: the leader has been reaped
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and any(p.poll() is None for p in running):
            if i == 0 and hurry is not None and hurry():
                break  # no more grace
            time.sleep(POLL_S)
    if kill_leftovers:
        for p in procs:
            try:
                os.killpg(p.pid, signal.SIGKILL)  # children a leader left behind in its group
            except (ProcessLookupError, PermissionError):
                pass
    return [p.returncode for p in procs]


def end_group(proc: subprocess.Popen, steps=((signal.SIGINT, 10.0), (signal.SIGKILL, 5.0))) -> int | None:
    """Send each ``(signal, seconds to wait)`` of ``steps`` to ``proc``'s group until the leader has
    exited, then SIGKILL what is left in the group.  Returns the leader's exit status (None if it
    outlived every step)."""
    return stop_groups([proc], steps)[0]
