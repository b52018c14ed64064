"""The supervision of a running launch: the loop, signals, and stopping every process.

A mixin of :class:`~cartpole_ros.orchestration.launch.supervisor.Launcher` (its methods use the
launcher's state).  :meth:`Supervision.wait` runs until the duration, a stop request or signal,
an essential process's exit or a failure of the graph client; a process that is not essential
exiting is said in one line and marks the run incomplete; a loop node that died under
``--respawn`` is handed to :mod:`cartpole_ros.orchestration.launch.respawn`.
:meth:`Supervision.stop` stops the nodes first, then the others (the recorder sees the end).
The rules, from outside: :mod:`cartpole_ros.orchestration.launch.supervisor`.
"""

from __future__ import annotations

import signal
import threading
import time

from cartpole_ros.orchestration.launch.options import NODES
from cartpole_ros.orchestration.launch.processes import CLEAN_EXIT, Child, killpg, status_text, stop_children

# The recorder holds the run's data: after the nodes have stopped it gets at least this long to
# take what is queued and close the bag (a second Ctrl-C cuts it short).  In one full test run
# beside two CPU-bound processes it was still closing 7 s after SIGINT and was killed.
RECORDER_GRACE_S = 30.0
# Lockstep: the plant's last sample (t = duration) is out; the launcher waits this long (wall s)
# for the loop's answer to it before it stops the nodes, so the bag holds an estimate and a
# command for every sample of the run.  Seen without the wait: beside two CPU-bound processes
# the observer was stopped before it had answered the last sample (1250 of 1251 estimates).
LAST_ANSWER_WAIT_S = 10.0


class Supervision:
    """wait() / run() / stop(): watch the processes, forward signals, stop them all."""

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask :meth:`wait` to stop the graph (thread- and signal-safe)."""
        self._signals += 1
        if self._stop_requested is None:
            self._stop_requested = reason

    def elapsed(self) -> float:
        """How long the run has lasted, s, in the time ``duration`` counts.

        * lockstep: simulated time (from /clock);
        * real time with a graph client (reference steps, summary): graph time t,
          i.e. wall seconds since the loop closed (the same t as the steps);
        * otherwise: wall seconds since the nodes were started.
        """
        if self.client is not None:
            if self.lockstep:
                return self.client.sim_elapsed()
            if self.client.t0 is None:
                return 0.0
            return time.time() - self.client.t0
        return 0.0 if self._started_at is None else time.monotonic() - self._started_at

    def _awaiting_last_answer(self) -> bool:
        """Lockstep, the last sample out: its answer not seen yet, and LAST_ANSWER_WAIT_S not over."""
        if not self.lockstep or self.client is None or self.client.last_sample_answered():
            return False
        if self._last_sample_at is None:
            self._last_sample_at = time.monotonic()
        if time.monotonic() - self._last_sample_at < LAST_ANSWER_WAIT_S:
            return True
        self.log(f"the loop did not answer the last sample within {LAST_ANSWER_WAIT_S:g} s")  # once: the run ends
        return False

    def poll(self) -> Child | None:
        """The first essential child that has exited on its own, if any; a non-essential one
        that exited is reported once (one line) and the run goes on, marked incomplete."""
        for child in self.children:
            if child.stopping or not child.exited():
                continue
            if child.essential:
                return child
            child.stopping = True  # reported: not again
            if child.reader is not None:
                child.reader.join(timeout=1.0)  # its last words before ours
            why = f"{child.name} exited with status {status_text(child.returncode)}"
            last = self.logs.last_line.get(child.name) if self.logs is not None else None
            what = "the recording stops here" if child.role == "recorder" else f"no more {child.role}"
            self.incomplete.append(why)
            self.log(f"{why}{f' ({last})' if last and child.returncode and child.returncode > 0 else ''}: "
                     f"{what}; the loop keeps running (this run will end incomplete)")
        return None

    def wait(self, timeout: float | None = None) -> int:
        """Run until the duration, a stop request/signal, an essential process's exit (or
        ``timeout`` wall seconds); stop everything; return the exit status (0 clean and
        complete, 1 failure or incomplete)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        status = 0
        try:
            while True:
                dead = self.poll()
                if dead is not None:
                    if dead.reader is not None:
                        dead.reader.join(timeout=1.0)  # its last words before ours
                    self.failed = f"{dead.name} exited with status {status_text(dead.returncode)}"
                    if self._may_respawn(dead):
                        self._schedule_respawn(dead)
                        continue
                    limit = (f" (respawned {self._respawns[dead.role]} times: the limit)"
                             if dead.role in self.options.respawn else "")
                    self.log(f"{self.failed}{limit}; stopping the others")
                    status = 1
                    break
                if self._respawning:
                    problem = self._respawn_tick()
                    if problem:
                        self.failed = problem
                        self.log(f"{problem}; stopping the nodes")
                        status = 1
                        break
                if self._stop_requested is not None:
                    self.log(f"{self._stop_requested}: stopping the nodes")
                    break
                if self.duration is not None and self.elapsed() >= self.duration - 1e-6:
                    if self._awaiting_last_answer():
                        time.sleep(0.005)
                        continue
                    self.log(f"duration {self.duration:g} s reached: stopping the nodes")
                    # No pause for messages in flight: the nodes stop before the recorder, and a node
                    # stops only once every reader (the recorder's too) acknowledged what it published
                    # (nodes/main.py shut_down); the recorder then takes all it received before closing.
                    break
                if (self.client is not None and self.client.t0 is None and self._started_at is not None
                        and time.monotonic() - self._started_at > self.options.loop_timeout):
                    self.failed = f"the loop did not close within {self.options.loop_timeout:g} s (no command seen)"
                    self.log(f"{self.failed}: stopping the nodes")
                    status = 1
                    break
                if self.client is not None and self.client.error:
                    self.failed = self.client.error
                    self.log(f"graph client failed: {self.failed}; stopping the nodes")
                    status = 1
                    break
                if deadline is not None and time.monotonic() > deadline:
                    self.log("timeout: stopping the nodes")
                    status = 1
                    self.failed = "timeout"
                    break
                time.sleep(0.02)
        finally:
            clean = self.stop()
        if status == 0 and not clean:
            status = 1
            self.failed = "a node did not exit cleanly when asked to stop"
        if status == 0 and self.incomplete:
            status = 1
            self.failed = "run incomplete: " + "; ".join(self.incomplete)
        if self.incomplete:
            self.log("run incomplete: " + "; ".join(self.incomplete))
        self.exit_status = status
        self._close_logs()
        return status

    def run(self) -> int:
        """start() + wait() with SIGINT/SIGTERM forwarded (main thread only)."""
        restore = {}
        if threading.current_thread() is threading.main_thread():

            def on_signal(signum, _frame):
                self.request_stop(f"got {signal.Signals(signum).name}")

            for sig in (signal.SIGINT, signal.SIGTERM):
                restore[sig] = signal.signal(sig, on_signal)
        try:
            self.start()
            return self.wait()
        finally:
            self._close_logs()
            for sig, handler in restore.items():
                signal.signal(sig, handler)

    def stop(self) -> bool:
        """SIGINT every process group, wait ``grace`` s, then SIGTERM, then SIGKILL.

        Nodes are stopped before the other processes (the recorder sees the end).
        Returns True when every essential process still running exited cleanly."""
        nodes = [c for c in self.children if c.role in NODES]
        others = [c for c in self.children if c not in nodes]
        signals_before = self._signals
        hurry = lambda: self._signals > signals_before + 1  # noqa: E731
        clean = stop_children(nodes, self.grace, self.log, hurry)
        spares, self._standby = list(self._standby.values()), {}
        stop_children(spares, self.grace, lambda _text: None, hurry)  # never part of the run
        running = [c for c in others if not c.exited()]
        clean_others = stop_children(others, max(self.grace, RECORDER_GRACE_S) if self.record else self.grace,
                                     self.log, hurry)
        if any(c.essential for c in others):
            clean &= clean_others
        for c in running:
            if not c.essential and c.returncode not in CLEAN_EXIT:
                self.incomplete.append(f"{c.name} exited with status {status_text(c.returncode)} while stopping")
        if self.client is not None:
            self.client.stop()
        for child in [*self.children, *spares]:
            killpg(child.pid, signal.SIGKILL)  # whatever a process left in its group
            if child.reader is not None:
                child.reader.join(timeout=2.0)
        if self.record is not None and not self._record_finished:
            self._finish_recording()
        if self._cpu_claim is not None:
            self._cpu_claim.release()
        return clean
