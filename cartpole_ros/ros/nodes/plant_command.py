"""plant_node's command rule and watchdog, both modes: which command applies, and when 0 V does.

The one place the plant decides about a command (mixed into
:class:`cartpole_ros.ros.nodes.plant_node.PlantNode`; the stamp bookkeeping is
:class:`cartpole_ros.core.stamps.CommandGate`, shared with the observer and the drivers):

- a command applies only when it is well formed, finite, stamped with the stamp of a sample this
  plant published (real time: one of the last 256; not older than ``command_timeout_s``; not more
  than ``future_tolerance_s`` ahead of the clock; lockstep: the stamp of the sample it waits for)
  and newer than the last applied one; the volts are clamped by the rig;
- anything else is refused, counted by kind and never changes the loop's state;
- watchdog: no valid command for longer than ``command_timeout_s`` -> 0 V at the exact cut-off
  instant, and a throttled warning;
- in real time, while the rig holds the initial state, only an accepted command with a non-zero
  voltage releases it.
"""

from __future__ import annotations

import math
import time

from cartpole_ros.core import stamps
from cartpole_ros.ros import topics


class PlantCommands:
    """The command callbacks (``_on_command``: real time, ``_on_command_lockstep``) and the watchdog."""

    def _refuse(self, kind: str, text: str) -> None:
        self._window_refused += 1
        self.warn_throttled("refused-" + kind, f"refused command: {text}")

    def _read_command(self, msg):
        """(stamp ns, volts) or None after counting a malformed / non-finite command."""
        u = topics.read_voltage(msg)
        stamp = topics.stamp_ns(msg)
        if u is None:
            self.refused_malformed += 1
            self._refuse("malformed", f"not name [cart_motor] + effort [volts] (name {list(msg.name)}, "
                                      f"{len(msg.effort)} efforts) ({self.refused_malformed} refused)")
            return None
        if not math.isfinite(u):
            self.refused_nonfinite += 1
            self._refuse("nonfinite", f"non-finite voltage {u} ({self.refused_nonfinite} refused)")
            return None
        return stamp, u

    def _set_voltage(self, u: float, now_ns: int) -> None:
        applied = self.rig.write(u, now_ns)
        if abs(u) > self.rig.limits.voltage_limit_v:  # not applied != u: a PWM rig quantises every command
            self.saturated_commands += 1
        self.commands_applied += 1
        if not self._cmd_active and self._ever_commanded:
            self.get_logger().info("valid commands again: watchdog released")
        self._cmd_active = True
        self._ever_commanded = True

    def _trip_watchdog(self, age_ns: int, at_ns: int) -> None:
        self.rig.stop(at_ns)
        self._cmd_active = False
        self.watchdog_trips += 1
        self._watchdog_trip_delay_ms = age_ns / 1e6
        self._throttle["watchdog-still"] = time.monotonic()  # the "still" reminder comes later
        self.warn_throttled("watchdog", f"watchdog: no valid command for {age_ns / 1e6:.1f} ms "
                                        f"(command_timeout_s {self.params['command_timeout_s']:g}): applying 0 V")

    def _watchdog_lockstep(self) -> None:
        """Lockstep: the watchdog at t_k, on simulated time since the last answered command."""
        if self._cmd_active and self._t_ns - self._last_cmd_sim >= self.timeout_ns:
            self._trip_watchdog(self._t_ns - self._last_cmd_sim, self._t_ns)

    def _catch_up(self, now: int) -> None:
        """Apply the watchdog cut-off at its exact time (the rig integrates to it)."""
        if self._held():
            return
        if self._cmd_active and now - self._last_cmd_arrival > self.timeout_ns:
            self._trip_watchdog(self.timeout_ns, self._last_cmd_arrival + self.timeout_ns)

    def _on_command(self, msg) -> None:
        t_cb = time.perf_counter_ns()
        cmd = self._read_command(msg)
        if cmd is None:
            return
        stamp, u = cmd
        with self._lock:
            arrival = time.time_ns()
            age = arrival - stamp
            if -age > self._future_tol_ns:
                self.refused_future += 1
                self._refuse("future", f"stamp {-age / 1e6:.1f} ms in the future ({self.refused_future} refused)")
                return
            if age > self.timeout_ns:
                self.refused_stale += 1
                self._refuse("stale", f"stamp {age / 1e6:.1f} ms old (> command_timeout_s "
                                      f"{self.params['command_timeout_s']:g}) ({self.refused_stale} refused)")
                return
            kind = self.gate.check(stamp, u)
            if kind is not None:
                if kind in (stamps.OLD, stamps.DUPLICATE):
                    self.ignored_old += 1  # duplicate or overtaken by a newer command
                elif kind == stamps.STALE:
                    self.refused_stale += 1
                    self._refuse("stale", f"stamp {age / 1e6:.1f} ms older than the latest sample's "
                                          f"({self.refused_stale} refused)")
                else:
                    self.refused_unmatched += 1
                    self._refuse("unmatched", f"stamp {stamp / 1e9:.6f} s is no sample this plant published "
                                              f"(a foreign publisher?) ({self.refused_unmatched} refused)")
                return
            self.gate.accept(stamp)
            if self._held():
                if u == 0.0:
                    # A controller holding 0 V (a latched fault) never releases the hand.
                    self.commands_answered += 1
                    self._cmd_active = True
                    self._last_cmd_stamp = stamp
                    self._last_cmd_arrival = arrival
                    self.command_cb.add((time.perf_counter_ns() - t_cb) / 1e3)
                    return
                self.rig.start_clock(arrival)
                self.get_logger().info("first valid command: state released, plant time starts")
            else:
                self._catch_up(arrival)
            self._set_voltage(u, arrival)
            self._last_cmd_stamp = stamp
            self._last_cmd_arrival = arrival
            self.commands_answered += 1
            self.latency.add(age / 1e3)
            self.on_command_accepted(stamp, age / 1e3)
            if stamp < self._latest_sample_stamp:
                self.overruns += 1
        self.command_cb.add((time.perf_counter_ns() - t_cb) / 1e3)

    def _on_command_lockstep(self, msg) -> None:
        t_cb = time.perf_counter_ns()
        cmd = self._read_command(msg)
        if cmd is None:
            return
        stamp, u = cmd
        if not self._ls_awaiting or stamp != self._t_ns:
            if stamp <= self._t_ns:
                self.ignored_old += 1  # a repeated answer
            else:
                self.refused_future += 1
                self._refuse("future", f"stamp {stamp / 1e9:.6f} s answers no sample (now t = "
                                       f"{self._t_ns / 1e9:.6f} s)")
            return
        self.gate.accept(stamp)
        self._ls_link_lost = False
        self._set_voltage(u, stamp)
        self._last_cmd_stamp = stamp
        self._last_cmd_sim = stamp
        self.commands_answered += 1
        self.latency.add((t_cb - self._ls_sent) / 1e3)
        self.command_cb.add((time.perf_counter_ns() - t_cb) / 1e3)
        self._ls_advance()
