"""When a node process stops, and how it leaves: signals, the launcher gone, deadlines, a bounded teardown."""

from __future__ import annotations

import math
import os
import sys
import threading
import time


PARENT_PID_ENV = "CARTPOLE_PARENT_PID"  # set by the launcher: the node ends when that process is gone
STOP_AT_ENV = "CARTPOLE_STOP_AT"  # set by the launcher: wall-clock deadline (s since the epoch)
PARENT_WATCH_S = 0.05
ORPHAN_EXIT_S = 0.4  # launcher gone and the main thread not done by then: leave anyway


class ShutdownGuard:
    """When and why a node stops: SIGINT/SIGTERM, its launcher gone, the launcher's deadline.

    The handlers only set a flag: the context stays valid until the spin loop has
    ended, so no callback publishes into a shut-down context (the "publisher's
    context is invalid" FATALs), and the node can still apply 0 V and say so.
    The parent-watch thread is the second line of defence next to the launcher's
    PR_SET_PDEATHSIG: when the launcher is gone, the output (a dead pipe) goes to
    the run's log file and the process leaves within ``ORPHAN_EXIT_S`` whatever the
    main thread is doing.
    """

    def __init__(self, name: str, env=None):
        env = os.environ if env is None else env
        self.name = name
        self.reason: str | None = None
        self.orphaned = False
        self.parent = _int_env(env, PARENT_PID_ENV)
        self.stop_at = _float_env(env, STOP_AT_ENV)
        self.log_dir = env.get("ROS_LOG_DIR")
        self._done = threading.Event()
        self._lock = threading.RLock()  # the signal handler may run on a thread already holding it

    @property
    def requested(self) -> bool:
        return self.reason is not None

    def request(self, reason: str) -> None:
        if self.reason is None:
            self.reason = reason

    def install(self) -> None:
        import signal

        def on_signal(signum, _frame):
            self.check_parent()
            self.request(f"got {signal.Signals(signum).name}")

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, on_signal)
        from cartpole_ros.ros.nodes.early_signals import EARLY_SIGNALS

        for signum in EARLY_SIGNALS:  # came while the node was still importing
            on_signal(signum, None)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})  # held by the launcher
        if self.parent is not None or self.stop_at is not None:
            threading.Thread(target=self._watch, name="parent-watch", daemon=True).start()

    def done(self) -> None:
        self._done.set()

    def check_parent(self) -> bool:
        """True once the launcher is gone; the output is then redirected before this returns
        (in whichever thread, the signal handler's or the watch's, sees it first)."""
        if self.parent is None or os.getppid() == self.parent:
            return False
        with self._lock:
            if not self.orphaned:
                self._redirect_output()
                self.orphaned = True
        self.request(f"launcher (pid {self.parent}) gone")
        return True

    def _watch(self) -> None:
        while not self._done.wait(PARENT_WATCH_S):
            if self.check_parent():
                if not self._done.wait(ORPHAN_EXIT_S):
                    flush_all()
                    os._exit(1)  # the main thread could not finish in time (blocked callback)
                return
            if self.stop_at is not None and time.time() >= self.stop_at:
                self.request("the launcher's deadline passed (CARTPOLE_STOP_AT)")
                return

    def _redirect_output(self) -> None:
        """The launcher's pipe has no reader any more: the rest goes to the run's log file."""
        target = os.devnull
        if self.log_dir and os.path.isdir(self.log_dir):
            target = os.path.join(self.log_dir, f"{self.name}.log")
        try:
            fd = os.open(target, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            os.close(fd)
        except OSError:
            pass


def _int_env(env, key: str) -> int | None:
    try:
        return int(env[key])
    except (KeyError, ValueError):
        return None


def _float_env(env, key: str) -> float | None:
    try:
        value = float(env[key])
    except (KeyError, ValueError):
        return None
    return value if math.isfinite(value) else None


TEARDOWN_S = 2.0
STANDBY_ENV = "CARTPOLE_STANDBY"  # the launcher's warm spare for --respawn: imported, waiting for "go"


def wait_for_go(guard: ShutdownGuard) -> bool:
    """Stand by (everything imported, the context made, no node yet) until a line on stdin: True on "go",
    False on EOF or a stop signal.  Saves the seconds of a cold start when a respawn is needed."""
    import select

    while not guard.requested:
        try:
            ready, _, _ = select.select([sys.stdin], [], [], 0.05)
        except (OSError, ValueError):
            return False
        if ready:
            line = sys.stdin.readline()
            return line.strip() == "go"
    return False


def bound_teardown(seconds: float) -> None:
    """Leave (status 0: the last words are said, 0 V applied) if the teardown outlasts ``seconds``."""

    def leave() -> None:
        flush_all()
        os._exit(0)

    timer = threading.Timer(seconds, leave)
    timer.daemon = True
    timer.start()



def flush_all() -> None:
    """Python's and C's buffered output (rcutils logs through C stdio), before an os._exit."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass
