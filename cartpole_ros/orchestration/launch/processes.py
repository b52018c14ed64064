"""Starting and stopping the launcher's processes: no orphans, whatever kills the launcher.

Each process runs in its own session and process group (a terminal's Ctrl-C
reaches only the launcher, which then stops the groups in order) and is told by
the kernel when the launcher dies: ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` is set in
the child between fork and exec, so a ``kill -9`` of the launcher still sends
every child SIGTERM (the nodes then stop as on a Ctrl-C: the plant applies 0 V
first).  The kernel sends it when the *thread* that forked the child ends, so
every process is started from the supervising (main) thread.  The nodes also
watch their parent themselves (``CARTPOLE_PARENT_PID``, see
:mod:`cartpole_ros.ros.nodes.common`): the second line of defence, e.g. for a node
started through a wrapper that re-forks.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping, Sequence

import psutil

from cartpole_ros.orchestration.launch.errors import LaunchError
from cartpole_ros.orchestration.process_group import stop_groups
from cartpole_ros.orchestration.procs import signal_mask_has, thread_ids, threads_report

# Exit statuses that count as "stopped cleanly" after the launcher asked a process to stop.
CLEAN_EXIT = {0, -signal.SIGINT, 128 + signal.SIGINT, -signal.SIGTERM, 128 + signal.SIGTERM}
PARENT_DEATH_SIGNAL = signal.SIGTERM
PARENT_PID_ENV = "CARTPOLE_PARENT_PID"  # the nodes' parent-watch (nodes/common.py)
_PR_SET_PDEATHSIG = 1


def _libc_prctl():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        return libc.prctl
    except (OSError, AttributeError):  # not Linux: the nodes' parent-watch remains
        return None


_PRCTL = _libc_prctl()  # looked up here, not in the child between fork and exec


HELD_SIGNALS = {signal.SIGINT}  # held (blocked) in our nodes until their handlers exist


def _preexec(parent: int, hold_stop_signals: bool) -> Callable[[], None] | None:
    """In the child between fork and exec: die with the launcher; for our own nodes also hold
    SIGINT blocked (pending, not lost: the mask and pending signals survive exec) until the node
    has its handlers (cartpole_ros/ros/nodes/__init__.py unblocks it) -- a SIGINT that comes while
    Python is still starting would otherwise be a KeyboardInterrupt traceback or a "Fatal Python
    error: init_import_site".  A node still starting is stopped with SIGTERM instead
    (:func:`stop_children`), which ends it silently: it has nothing to stop yet."""
    if _PRCTL is None and not hold_stop_signals:
        return None
    sig = int(PARENT_DEATH_SIGNAL)

    def preexec() -> None:  # nothing here may allocate much or lock
        if hold_stop_signals:
            signal.pthread_sigmask(signal.SIG_BLOCK, HELD_SIGNALS)
        if _PRCTL is not None:
            _PRCTL(_PR_SET_PDEATHSIG, sig, 0, 0, 0)
            if os.getppid() != parent:  # the launcher died between fork and prctl
                os.kill(os.getpid(), sig)

    return preexec


@dataclass
class Child:
    """One started process.

    role : what it is to the run: plant, observer, controller (the loop: essential),
        recorder or viewer (not essential: the loop keeps running without them)
    """

    name: str
    role: str
    argv: list[str]
    proc: subprocess.Popen
    essential: bool = True
    reader: object | None = None  # the thread draining its output
    returncode: int | None = None
    stopping: bool = False  # the launcher asked it to stop
    started_at: float = field(default_factory=time.monotonic)
    generation: int = 0  # how many times this role was respawned before this process

    @property
    def pid(self) -> int:
        return self.proc.pid

    def exited(self) -> bool:
        if self.returncode is None and self.proc.poll() is not None:
            self.returncode = self.proc.returncode
        return self.returncode is not None


def spawn(name: str, role: str, argv: Sequence[str], env: Mapping[str, str], essential: bool = True,
          cpus: set[int] | None = None, stdin_pipe: bool = False, hold_stop_signals: bool = False) -> Child:
    """Start ``argv`` in its own session, stdout+stderr into one pipe, dying with this process
    (``stdin_pipe``: a pipe to its stdin, e.g. for a standby's "go"; else /dev/null)."""
    env = dict(env)
    env[PARENT_PID_ENV] = str(os.getpid())
    try:
        proc = subprocess.Popen(
            list(argv),
            env=env,
            stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_preexec(os.getpid(), hold_stop_signals),
        )
    except OSError as exc:
        raise LaunchError(f"cannot start {name} ({argv[0]}): {exc.strerror or exc}") from None
    if cpus is not None:
        # Popen returns after exec: the child is a single-threaded interpreter
        # still starting up, so every thread it makes later inherits the mask.
        try:
            os.sched_setaffinity(proc.pid, cpus)
        except OSError:
            pass
    return Child(name, role, list(argv), proc, essential=essential)


def pinned_rig_nodes(exclude_parents: Iterable[int] = ()) -> dict[int, int]:
    """{CPU: number of processes started by a cartpole launcher (:data:`PARENT_PID_ENV` in their
    environment: the loop nodes of other graphs on this machine) that are pinned to that one CPU},
    leaving out those of this launcher and of the launchers ``exclude_parents`` (counted from
    their CPU claims instead, cpu_claims.py).

    Reads every process this user may read (its environment); others are not counted."""
    counts: dict[int, int] = {}
    me = os.getpid()
    skip = {str(me), *(str(pid) for pid in exclude_parents)}
    for p in psutil.process_iter():
        if p.pid == me:
            continue
        try:
            parent = p.environ().get(PARENT_PID_ENV)
            if parent is None or parent in skip:
                continue
            cpus = p.cpu_affinity()
        except psutil.Error:
            continue  # gone meanwhile, or another user's
        if len(cpus) == 1:
            (cpu,) = cpus
            counts[cpu] = counts.get(cpu, 0) + 1
    return counts


def raise_to_fifo(pid: int, priority: int) -> str | None:
    """Every thread of process ``pid`` at SCHED_FIFO ``priority``; None, or why not (nothing changed).

    For a standby taking over (--respawn): its node is made -- DDS participant, endpoints, a few
    hundred ms of Python -- at SCHED_FIFO 1, above every normal-priority process and below the
    running loop's threads (the nodes' rt_priority, 50), instead of queueing behind a loaded
    machine's normal processes for seconds; the node then sets its own rt_priority on every thread."""
    try:
        tids = thread_ids(pid)
    except OSError as exc:
        return exc.strerror or str(exc)
    done = []
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            done.append(tid)
        except ProcessLookupError:
            continue  # a thread that ended meanwhile
        except OSError as exc:
            for t in done:  # all or nothing
                try:
                    os.sched_setscheduler(t, os.SCHED_OTHER, os.sched_param(0))
                except OSError:
                    pass
            return exc.strerror or str(exc)
    return None


def pin_threads(pid: int, cpus: set[int]) -> None:
    """Every thread of process ``pid`` onto ``cpus`` (threads it makes later inherit the mask)."""
    try:
        tids = thread_ids(pid)
    except OSError:
        return
    for tid in tids:
        try:
            os.sched_setaffinity(tid, cpus)
        except OSError:
            pass  # a thread that ended meanwhile


def sigint_held(pid: int) -> bool:
    """The process still blocks SIGINT (a node of ours that has not reached its handlers yet)."""
    return signal_mask_has(pid, "SigBlk:", signal.SIGINT)


STACK_DUMP_SIGNAL = signal.SIGUSR1  # faulthandler.register()ed by the recorder: its Python stacks


def catches(pid: int, sig: int) -> bool:
    """Process ``pid`` has a handler for ``sig``."""
    return signal_mask_has(pid, "SigCgt:", sig)


def killpg(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def status_text(code: int | None) -> str:
    if code is None:
        return "unknown"
    if code < 0:
        try:
            return f"{code} ({signal.Signals(-code).name})"
        except ValueError:
            return str(code)
    return str(code)


def stop_children(group: Sequence[Child], grace: float, log: Callable[[str], None],
                  hurry: Callable[[], bool] = lambda: False) -> bool:
    """SIGINT each running process group, wait ``grace`` s, then SIGTERM, then SIGKILL (2 s each).

    ``hurry()`` true (a second Ctrl-C) cuts the grace short.  Returns True when every
    process that was still running exited cleanly (:data:`CLEAN_EXIT`)."""
    running = [c for c in group if not c.exited()]
    by_proc = {id(c.proc): c for c in running}
    escalated = []

    def first_signal(proc: subprocess.Popen) -> int:
        c = by_proc[id(proc)]
        c.stopping = True
        # SIGINT = Ctrl-C for a running node; one still starting (SIGINT held) gets SIGTERM
        return signal.SIGTERM if sigint_held(c.pid) else signal.SIGINT

    def on_escalate(proc: subprocess.Popen, sig: int) -> None:
        c = by_proc[id(proc)]
        if sig == signal.SIGKILL:  # say where it is stuck before it is gone
            for line in threads_report(c.pid):
                log(f"{c.name} {line}")
            if catches(c.pid, STACK_DUMP_SIGNAL):
                os.kill(c.pid, STACK_DUMP_SIGNAL)
                time.sleep(0.5)  # its Python stacks reach its log
        log(f"{c.name} did not exit after SIG{'INT' if sig == signal.SIGTERM else 'TERM'}: "
            f"sending {signal.Signals(sig).name}")
        escalated.append(c)

    stop_groups([c.proc for c in running], ((first_signal, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)),
                on_escalate=on_escalate, hurry=hurry, kill_leftovers=False)  # the launcher kills the groups last
    clean = not escalated
    for c in running:
        try:
            c.returncode = c.proc.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            clean = False
            continue
        if c.returncode not in CLEAN_EXIT:
            clean = False
            log(f"{c.name} exited with status {status_text(c.returncode)} while stopping")
        else:
            log(f"{c.name} stopped (status {status_text(c.returncode)})")
    return clean
