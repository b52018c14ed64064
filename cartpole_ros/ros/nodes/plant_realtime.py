"""plant_node's real-time mode: the sampling thread and the publishing thread.

A dedicated sampling thread takes the samples against absolute deadlines on the monotonic clock
(a late wake-up skips the missed periods, counted, and keeps the grid); it latches the rig and
hands the sample to a publishing thread, so a publish that blocks in the middleware never delays
the sampling or the physics.  At SCHED_FIFO the sampling thread runs one priority above the
node's other threads.  Commands (executor thread, nodes/plant_command.py) and samples meet under
the node's one lock.  Mixed into :class:`cartpole_ros.ros.nodes.plant_node.PlantNode`.
"""

from __future__ import annotations

import threading
import time
from collections import deque

PUBLISH_QUEUE_MAX = 64  # samples waiting for the publishing thread (128 ms at 500 Hz); older ones are dropped


def _above_the_loop() -> None:
    """The calling (sampling) thread one SCHED_FIFO priority above the rest of the process, when the
    process runs at SCHED_FIFO: a real rig samples on a hardware clock, and at equal priority the sample
    waited behind whichever loop thread (a callback, a publish) held the CPU -- on the launcher's one
    pinned CPU, for a whole callback of another node (bench: plant period jitter p99)."""
    import os

    try:
        if os.sched_getscheduler(0) != os.SCHED_FIFO:
            return
        prio = os.sched_getparam(0).sched_priority
        if prio < os.sched_get_priority_max(os.SCHED_FIFO):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio + 1))
    except (OSError, AttributeError):
        pass  # not permitted / not Linux: the thread keeps the process's scheduling


class PlantRealtime:
    """The real-time loop: two threads, started from the executor's first tick, stopped at shutdown."""

    def _setup_realtime(self, p: dict, caps) -> None:
        """The real-time part of the node's state and its threads (not started yet)."""
        self._hold = bool(p["hold_until_first_command"])
        self._started_ns = time.time_ns()
        self._stop = threading.Event()
        self._outbox: deque = deque()
        self._outbox_ready = threading.Condition(threading.Lock())
        self._publisher_thread = threading.Thread(target=self._publish_loop, name="plant-publish", daemon=True)
        self._sampler_thread = threading.Thread(target=self._sample_loop, name="plant-sample", daemon=True)
        # Started from the executor's first tick, once the node (and any subclass) is complete.
        self._starter = self.create_timer(0.001, self._start_threads, clock=self._steady)
        self.get_logger().info(
            f"real time: {self.rate:g} Hz samples (own thread, absolute deadlines), rig {caps.hardware_id}"
            + (f", physics {p['physics_rate_hz']:g} Hz" if caps.true_state else "")
            + ("; holding the initial state until a command releases it" if self._hold else ""))

    def _held(self) -> bool:
        return (not self.lockstep) and getattr(self.rig, "held", False)

    def _start_threads(self) -> None:
        self._starter.cancel()
        if not self._sampler_thread.is_alive() and not self._stop.is_set():
            self._publisher_thread.start()
            self._sampler_thread.start()

    def _sample_loop(self) -> None:
        """The sampling thread: absolute deadlines on the monotonic clock, missed periods skipped."""
        _above_the_loop()
        period = self.period_ns
        next_t = time.monotonic_ns() + period
        while not self._stop.is_set():
            delay = next_t - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay / 1e9)
            late = time.monotonic_ns() - next_t
            if late >= period:  # a stall: keep the grid, count what was missed
                skipped = late // period
                self.missed_periods += skipped
                next_t += skipped * period
            next_t += period
            try:
                self._on_sample()
            except Exception as exc:  # noqa: BLE001 - a sampling thread must not die silently
                if self._stop.is_set():
                    return
                self.get_logger().error(f"sampling failed: {type(exc).__name__}: {exc}")
            if self._done:
                return

    def _publish_loop(self) -> None:
        """The publishing thread: what the sampler handed off, in order; a slow publish delays only this."""
        box, ready = self._outbox, self._outbox_ready
        while not self._stop.is_set():
            with ready:
                while not box and not self._stop.is_set():
                    ready.wait(0.25)
                if not box:
                    continue
                item = box.popleft()
            t = time.perf_counter_ns()
            try:
                self._publish_now(*item)
            except Exception:  # noqa: BLE001 - the context went away at shutdown
                if self._stop.is_set():
                    return
                raise
            self.publish_time.add((time.perf_counter_ns() - t) / 1e3)

    def _on_sample(self) -> None:
        if self.params["paused"]:
            return  # start gate (launch --record): nothing is sampled or published
        t_cb = time.perf_counter_ns()
        with self._lock:
            now = time.time_ns()
            if self._held() and not self._hold:
                self.rig.start_clock(now)
            self._catch_up(now)
            self._publish_sample(now)
            if self._last_sample_ns is not None:
                self.jitter.add(abs(now - self._last_sample_ns - self.period_ns) / 1e3)
            self._last_sample_ns = now
            held = self._held()
            plant_t = getattr(self.rig, "plant_time_s", None)
            if plant_t is None:  # a rig without a plant clock: the samples taken since the start
                plant_t = self.samples / self.rate
        if not self._cmd_active:
            if self._ever_commanded and not held:
                self.warn_throttled("watchdog-still", "watchdog: still no valid command: holding 0 V", 2.0)
            elif held and self.throttled("waiting", 5.0) and now - self._started_ns > 2e9:
                self.get_logger().info("waiting for a command on /cartpole/voltage_cmd that answers a sample "
                                       "(state held at initial_state)")
        if self._duration_ns and plant_t is not None and plant_t * 1e9 >= self._duration_ns - 1:
            self._done = True
            self.get_logger().info(f"duration_s reached after {self.samples} samples: sampling stopped")
            self.on_sampling_done()
        self.sample_cb.add((time.perf_counter_ns() - t_cb) / 1e3)

    def _stop_threads(self) -> None:
        if not self.lockstep:
            self._stop.set()
            with self._outbox_ready:
                self._outbox_ready.notify_all()
            for t in (self._sampler_thread, self._publisher_thread):
                if t.is_alive() and t is not threading.current_thread():
                    t.join(timeout=1.0)

    def _hand_off(self, item: tuple) -> None:
        """A sample to the publishing thread (the oldest dropped, counted, when it is that far behind)."""
        with self._outbox_ready:
            if len(self._outbox) >= PUBLISH_QUEUE_MAX:
                self._outbox.popleft()
                self.publish_dropped += 1
            self._outbox.append(item)
            self._outbox_ready.notify()
