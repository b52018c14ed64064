"""``cartpole bench --load N``: N CPU-bound processes beside the benchmark, for the whole run.

Each is a plain Python busy loop (``while True: pass``) at normal scheduling and niceness
0, unpinned, in its own process group, so it competes for the CPUs the way a compile or
another user's job does.  They are started before the first measurement and stopped
(SIGKILL: they hold nothing) however the run ends.  The issue's "under load" is ``--load 2``
on the 2-core machine: one busy process per core.
"""

from __future__ import annotations

import signal
import subprocess
import sys

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.orchestration.process_group import stop_groups

MAX_LOAD = 64
BUSY_LOOP = "while True:\n    pass\n"


class LoadError(CartpoleError):
    """A bad --load value or a load process that could not be started."""


class CpuLoad:
    """Context manager: ``n`` busy processes while inside."""

    def __init__(self, n: int):
        if not 0 <= int(n) <= MAX_LOAD:
            raise LoadError(f"--load must be within 0..{MAX_LOAD} CPU-bound processes, got {n}")
        self.n = int(n)
        self.procs: list[subprocess.Popen] = []

    def __enter__(self) -> "CpuLoad":
        try:
            for _ in range(self.n):
                self.procs.append(subprocess.Popen([sys.executable, "-c", BUSY_LOOP], stdin=subprocess.DEVNULL,
                                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                                   start_new_session=True))
        except OSError as exc:
            self.__exit__(None, None, None)
            raise LoadError(f"--load: could not start a load process: {exc}") from None
        return self

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self.procs]

    def __exit__(self, *exc) -> None:
        stop_groups(self.procs, ((signal.SIGKILL, 5.0),))
        self.procs = []


__all__ = ["CpuLoad", "LoadError", "MAX_LOAD"]
