"""The rest of the machine during a benchmark: how busy it is while a run measures, and waiting
until it is idle before one starts (other developers' runs share the CPUs).

The busy time is the machine's and the watched processes' CPU time
(:func:`cartpole_ros.orchestration.procs.machine_busy_s`, :func:`~cartpole_ros.orchestration.procs.cpu_seconds`).
"""

from __future__ import annotations

import math
import os
import time

from cartpole_ros.orchestration.procs import cpu_seconds, machine_busy_s


class LoadSampler:
    """Background thread: every ``period_s`` the machine's busy CPU time and that of ``pids``.

    :meth:`background_pct` is the CPU the rest of the machine (other developers' runs)
    used between two instants, in % of one core: what disturbed a measurement window.
    """

    def __init__(self, period_s: float = 0.5):
        import threading

        self.period_s = period_s
        self.pids: set[int] = set()
        self.samples: list[tuple[float, float | None, dict]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="load-sampler", daemon=True)

    def __enter__(self) -> "LoadSampler":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def watch(self, pids) -> None:
        self.pids |= set(pids)
        self.sample()

    def sample(self) -> None:
        mine = {pid: cpu_seconds(pid) for pid in list(self.pids)}
        self.samples.append((time.monotonic(), machine_busy_s(), mine))

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.sample()

    def background_pct(self, t0: float, t1: float) -> float:
        """% of one core used by everything but the watched processes (and this one) in [t0, t1]."""
        inside = [s for s in self.samples if t0 - self.period_s <= s[0] <= t1 + self.period_s]
        a = min(inside, key=lambda s: abs(s[0] - t0), default=None)
        b = min(inside, key=lambda s: abs(s[0] - t1), default=None)
        if a is None or b is None or b[0] <= a[0] or a[1] is None or b[1] is None:
            return math.nan
        mine = 0.0
        for pid, c1 in b[2].items():
            c0 = a[2].get(pid)
            if c0 is not None and c1 is not None:
                mine += c1 - c0
        return max(0.0, 100.0 * ((b[1] - a[1]) - mine) / (b[0] - a[0]))


def wait_idle(max_wait_s: float, min_idle_cores: float = 1.7, probe_s: float = 1.0) -> dict:
    """Wait (up to ``max_wait_s``) until the machine was idle for ``min_idle_cores`` cores over
    ``probe_s``; returns {"waited_s", "idle_cores"} (the last probe)."""
    t_start = time.monotonic()
    idle = math.nan
    while True:
        b0, t0 = machine_busy_s(), time.monotonic()
        time.sleep(probe_s)
        b1, t1 = machine_busy_s(), time.monotonic()
        if b0 is None or b1 is None:
            break
        idle = len(os.sched_getaffinity(0)) - (b1 - b0) / (t1 - t0)
        if idle >= min_idle_cores or time.monotonic() - t_start >= max_wait_s:
            break
    return {"waited_s": time.monotonic() - t_start, "idle_cores": idle}
