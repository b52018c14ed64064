"""Real-time scheduling of a node process: SCHED_FIFO, locked memory, garbage collection off the hot path.

As ros2_control's ``ros2_control_node`` does (SCHED_FIFO priority 50 when the OS
allows it, a one-line notice otherwise), every cartpole node puts its threads
-- the executor's, Fast DDS' receive/event threads, the plant's sampling and
publishing threads -- at SCHED_FIFO ``rt_priority`` right after the node is
created, all but one: Fast DDS' asynchronous sender (thread name ``dds.asyn...``)
stays at normal scheduling (:data:`NORMAL_THREAD_PREFIXES`).  The loop's own messages
hardly use it (the plant's: 0.03 s of CPU in a 5 s run at 1 kHz); it re-sends what a
slow reader asks for again.  At SCHED_FIFO, after a 1 kHz graph's recorder was stopped
for 2.5 s, those re-sends took 40-60 % of a CPU in each node and starved the
normal-priority recorder and launcher that had asked for them; the loop's
sample-to-command latency p99 went to 10.7-12.3 ms (1.8-2.4 ms with the sender at
normal scheduling; docs/reliability.md).  Threads created later inherit the policy;
the plant's sampling thread then raises itself one priority above the rest
(plant_realtime._above_the_loop).  Measured (docs/reliability.md): beside three CPU-bound
processes at normal priority the loop keeps its period only this way.

* ``rt_priority`` (integer, default 50, or ``$CARTPOLE_RT_PRIORITY``): 1..99 =
  SCHED_FIFO at that priority; 0 = normal scheduling (SCHED_OTHER).  Not permitted
  (no CAP_SYS_NICE, RLIMIT_RTPRIO 0, a container): one-line notice, normal scheduling.
* ``lock_memory`` (bool, default true): ``mlockall(MCL_CURRENT | MCL_FUTURE)`` with
  real-time scheduling, so no page of the process is swapped out or faulted in
  lazily under memory pressure; refused: one-line notice.
* Garbage collection: the objects built at start are frozen (``gc.freeze``: never
  scanned again) and automatic collection is switched off; the node collects the
  young generation itself at points of its choosing (:meth:`Realtime.collect`, called
  by the plant right after a sample is handed off, by the others from a 0.1 s
  timer), where a pause costs the loop nothing.  Their duration is on /diagnostics.

The decision is one line at start and the ``scheduling`` value on /diagnostics.
Functional part (what to do with which values) is plain Python; the system calls
are behind :class:`System` so the decisions are unit-testable.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import time
from dataclasses import dataclass

from cartpole_ros.core.errors import CartpoleError

ENV_PRIORITY = "CARTPOLE_RT_PRIORITY"
DEFAULT_PRIORITY = 50  # ros2_control_node's
GC_YOUNG_EVERY_S = 0.1
MCL_CURRENT, MCL_FUTURE = 1, 2
# Threads kept at SCHED_OTHER in a real-time node (by the start of their name, /proc/self/task/TID/comm):
# Fast DDS' asynchronous sender, which re-sends to slow readers (module doc).
NORMAL_THREAD_PREFIXES = ("dds.asyn",)


class RealtimeError(CartpoleError):
    """A bad real-time setting (priority out of range, malformed $CARTPOLE_RT_PRIORITY)."""


def default_priority(environ) -> int:
    text = environ.get(ENV_PRIORITY, "").strip()
    if not text:
        return DEFAULT_PRIORITY
    try:
        value = int(text)
    except ValueError:
        raise RealtimeError(f"${ENV_PRIORITY}={text!r}: must be an integer 0..99 (0 = normal scheduling)") from None
    if not 0 <= value <= 99:
        raise RealtimeError(f"${ENV_PRIORITY}={value}: must be within 0..99 (0 = normal scheduling)")
    return value


@dataclass
class Outcome:
    """What was asked and what the OS gave; ``line`` is the start-up line, ``value`` the /diagnostics value."""

    requested: int
    policy: str  # "SCHED_FIFO" or "SCHED_OTHER"
    priority: int
    threads: int
    memory_locked: bool
    notice: str | None
    normal_threads: int = 0  # kept at SCHED_OTHER (NORMAL_THREAD_PREFIXES)

    @property
    def value(self) -> str:
        s = f"{self.policy} {self.priority}" if self.policy == "SCHED_FIFO" else "SCHED_OTHER"
        return s + (", memory locked" if self.memory_locked else "")

    @property
    def line(self) -> str:
        base = f"scheduling: {self.value} ({self.threads} threads"
        base += f"; {self.normal_threads} Fast DDS re-send thread(s) at SCHED_OTHER)" if self.normal_threads else ")"
        return base + (f"; {self.notice}" if self.notice else "")


class System:
    """The system calls (a test replaces them)."""

    def thread_ids(self) -> list[int]:
        import psutil

        try:
            return sorted(t.id for t in psutil.Process().threads())
        except (psutil.Error, OSError):
            return [0]

    def thread_name(self, tid: int) -> str:
        try:  # by hand: psutil has no per-thread name
            with open(f"/proc/self/task/{tid}/comm") as f:
                return f.read().strip()
        except OSError:
            return ""

    def set_fifo(self, tid: int, priority: int) -> None:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))

    def set_other(self, tid: int) -> None:
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))

    def mlockall(self) -> str | None:
        name = ctypes.util.find_library("c")
        try:
            libc = ctypes.CDLL(name, use_errno=True)
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                return os.strerror(ctypes.get_errno())
        except (OSError, AttributeError) as exc:
            return str(exc)
        return None


def apply_scheduling(priority: int, lock_memory: bool, system: System | None = None) -> Outcome:
    """Put the threads of this process at SCHED_FIFO ``priority`` (0: SCHED_OTHER), all but those named
    in :data:`NORMAL_THREAD_PREFIXES`, which stay at SCHED_OTHER; lock memory."""
    system = system or System()
    tids = system.thread_ids()
    if priority <= 0:
        return Outcome(priority, "SCHED_OTHER", 0, len(tids), False, "real-time scheduling off (rt_priority 0)")
    done = 0
    problem = None
    normal = [t for t in tids if system.thread_name(t).startswith(NORMAL_THREAD_PREFIXES)]
    for tid in tids:
        if tid in normal:
            try:  # explicitly: it inherited its creator's policy (a standby's SCHED_FIFO 1, launch/processes)
                system.set_other(tid)
            except OSError:
                pass  # ended meanwhile
            continue
        try:
            system.set_fifo(tid, priority)
            done += 1
        except PermissionError as exc:
            problem = exc.strerror or str(exc)
            break
        except OSError as exc:  # a thread that ended meanwhile
            if exc.errno != 3:  # ESRCH
                problem = exc.strerror or str(exc)
                break
    if problem is not None:
        # all or nothing: a half-FIFO process inverts priorities
        for tid in [t for t in tids if t not in normal][:done]:
            try:
                system.set_other(tid)
            except OSError:
                pass
        return Outcome(priority, "SCHED_OTHER", 0, len(tids), False,
                       f"SCHED_FIFO {priority} not permitted ({problem}): running at normal priority "
                       f"(rt_priority 0 silences this)")
    locked, notice = False, None
    if lock_memory:
        err = system.mlockall()
        locked = err is None
        if err:
            notice = f"mlockall refused ({err}): memory not locked"
    return Outcome(priority, "SCHED_FIFO", priority, done, locked, notice, len(normal))


class GcPolicy:
    """Automatic collection off; the node collects the young generation where a pause is harmless."""

    def __init__(self):
        self.collections = 0
        self.max_us = 0.0
        self.window_max_us = 0.0
        self._last = time.monotonic()

    def start(self) -> None:
        gc.collect()
        gc.freeze()  # everything built so far (modules, node, messages) is never scanned again
        gc.disable()

    def collect(self, force: bool = False) -> None:
        """Collect generation 0 if ``GC_YOUNG_EVERY_S`` has passed (or ``force``)."""
        now = time.monotonic()
        if not force and now - self._last < GC_YOUNG_EVERY_S:
            return
        self._last = now
        t = time.perf_counter_ns()
        gc.collect(0)
        us = (time.perf_counter_ns() - t) / 1e3
        self.collections += 1
        self.max_us = max(self.max_us, us)
        self.window_max_us = max(self.window_max_us, us)

    def take_window_max(self) -> float:
        v, self.window_max_us = self.window_max_us, 0.0
        return v


class Realtime:
    """A node's real-time set-up: scheduling outcome + GC policy (one per node process)."""

    def __init__(self, outcome: Outcome, gc_policy: GcPolicy | None):
        self.outcome = outcome
        self.gc = gc_policy

    def collect(self, force: bool = False) -> None:
        if self.gc is not None:
            self.gc.collect(force)

    def diagnostics(self) -> list[tuple[str, object]]:
        out: list[tuple[str, object]] = [("scheduling", self.outcome.value)]
        if self.gc is not None:
            out += [("gc_young_collections", self.gc.collections),
                    ("gc_pause_us_max_window", self.gc.take_window_max()), ("gc_pause_us_max", self.gc.max_us)]
        return out


def setup(priority: int, lock_memory: bool, manage_gc: bool = True, system: System | None = None) -> Realtime:
    """Apply scheduling (all threads of the process) and the GC policy."""
    outcome = apply_scheduling(priority, lock_memory, system)
    policy = None
    if manage_gc:
        policy = GcPolicy()
        policy.start()
    return Realtime(outcome, policy)
