"""plant_node's measurements: its counters and statistics, /diagnostics, the exit summary, and
the public measurement hooks ``cartpole bench`` overrides.  Mixed into
:class:`cartpole_ros.ros.nodes.plant_node.PlantNode`.
"""

from __future__ import annotations

import math
import time

from cartpole_ros.core.statistics import Stat


class PlantDiagnostics:
    """What the plant counts and measures, and how it reports it."""

    def _setup_counters(self) -> None:
        self.samples = 0
        self.commands_applied = 0
        self.commands_answered = 0
        self.saturated_commands = 0
        self.refused_nonfinite = 0
        self.refused_malformed = 0
        self.refused_stale = 0
        self.refused_future = 0
        self.refused_unmatched = 0
        self.ignored_old = 0
        self.overruns = 0
        self.watchdog_trips = 0
        self.end_stop_hits = 0
        self.lockstep_timeouts = 0
        self.lockstep_resends = 0
        self.missed_periods = 0
        self.publish_dropped = 0
        self.latency = Stat()  # us, sample stamp -> command arrival
        self.sample_cb = Stat()  # us
        self.command_cb = Stat()  # us
        self.publish_time = Stat()  # us, one sample's publishes (publishing thread)
        self.jitter = Stat()  # us, |interval - period|
        self._window_refused = 0
        self._watchdog_trip_delay_ms = math.nan

    # Public measurement hooks (no-ops here): `cartpole bench` subclasses the plant and
    # overrides these, nothing else.  Called with the plant's lock held: keep them short.
    def on_sample_taken(self, stamp_ns: int) -> None:
        """Sample ``stamp_ns`` was latched and handed to publishing."""

    def on_command_accepted(self, stamp_ns: int, latency_us: float) -> None:
        """The command answering sample ``stamp_ns`` was applied, ``latency_us`` after the sample."""

    def on_sampling_done(self) -> None:
        """``duration_s`` was reached: no more samples."""

    def diagnostics_stamp_ns(self) -> int:
        return self._t_ns if self.lockstep else time.time_ns()

    def _plant_time(self) -> float:
        return getattr(self.rig, "plant_time_s", math.nan)

    def diagnostic_status(self):
        n_lat, lat50, lat99, latmax = self.latency.take_window()
        _, cb50, cb99, cbmax = self.sample_cb.take_window()
        _, ccb50, ccb99, ccbmax = self.command_cb.take_window()
        _, j50, j99, jmax = self.jitter.take_window()
        _, pub50, pub99, pubmax = self.publish_time.take_window()
        refused = self._window_refused
        self._window_refused = 0
        rig_status = self.rig.status()
        held = self._held()
        values = [
            ("mode", "lockstep" if self.lockstep else "realtime"),
            ("rig_backend", self.params["rig_backend"]),
            ("samples", self.samples),
            ("rig_no_new_sample", self.rig_no_new_sample),
            ("plant_time_s", self._plant_time()),
            ("state_held", held),
            ("applied_voltage_v", self.rig.applied_voltage()),
            ("commands_applied", self.commands_applied),
            ("saturated_commands", self.saturated_commands),
            ("latency_ms_p50", lat50 / 1e3), ("latency_ms_p99", lat99 / 1e3), ("latency_ms_max", latmax / 1e3),
            ("latency_window_n", n_lat),
            ("latency_ms_p99_run", self.latency.percentile(99) / 1e3),
            ("overruns", self.overruns),
            ("unanswered_samples", max(0, self.samples - self.commands_answered)),
            ("refused_nonfinite", self.refused_nonfinite),
            ("refused_malformed", self.refused_malformed),
            ("refused_stale", self.refused_stale),
            ("refused_future", self.refused_future),
            ("refused_unmatched", self.refused_unmatched),
            ("ignored_old_or_duplicate", self.ignored_old),
            ("watchdog_active", self._ever_commanded and not self._cmd_active),
            ("watchdog_trips", self.watchdog_trips),
            ("watchdog_trip_after_ms", self._watchdog_trip_delay_ms),
            ("end_stop_hits", self.end_stop_hits),
            ("at_end_stop", self._at_end_stop),
            ("sample_callback_us_p50", cb50), ("sample_callback_us_p99", cb99), ("sample_callback_us_max", cbmax),
            ("command_callback_us_p50", ccb50), ("command_callback_us_p99", ccb99),
            ("command_callback_us_max", ccbmax),
            ("publish_us_p50", pub50), ("publish_us_p99", pub99), ("publish_us_max", pubmax),
            ("publish_queue_dropped", self.publish_dropped),
            ("missed_periods", self.missed_periods),
            ("period_jitter_us_p50", j50), ("period_jitter_us_p99", j99), ("period_jitter_us_max", jmax),
            ("lockstep_timeouts", self.lockstep_timeouts),
            ("lockstep_resends", self.lockstep_resends),
        ] + [(f"rig {k}", v) for k, v in rig_status.values.items()]
        if rig_status.level >= 2:
            return 2, f"rig: {rig_status.message}", values
        if self._ever_commanded and not self._cmd_active:
            return 1, "watchdog: no valid command, 0 V applied", values
        if self._at_end_stop:
            return 1, "cart at the rail end stop", values
        if refused:
            return 1, f"{refused} command(s) refused in the last second", values
        if rig_status.level == 1:
            return 1, f"rig: {rig_status.message}", values
        if held:
            return 0, "waiting for a command (state held)", values
        return 0, "OK", values

    def summary_lines(self):
        mode = "lockstep" if self.lockstep else "real time"
        answered = self.latency.n
        span = (f"last sample at t = {self._latest_sample_stamp / 1e9:.4f} s" if self.lockstep and self.samples
                else f"plant time {self._plant_time():.3f} s")
        lines = [
            f"{mode}, {self.samples} samples, {span}, {self.commands_applied} commands applied "
            f"({self.saturated_commands} saturated), rig {self.rig.capabilities.hardware_id}",
            f"sample -> command latency: {self.latency.summary('ms', 1e-3)}",
            f"overruns (answered after the next sample): {self.overruns}"
            + (f" ({100.0 * self.overruns / answered:.2f} %)" if answered else "")
            + f", unanswered samples: {max(0, self.samples - self.commands_answered)}",
            f"refused commands: {self.refused_nonfinite} non-finite, {self.refused_malformed} malformed, "
            f"{self.refused_stale} stale, {self.refused_future} future, {self.refused_unmatched} unmatched "
            f"(answer no published sample); {self.ignored_old} old/duplicate ignored",
            f"watchdog trips: {self.watchdog_trips}, end-stop hits: {self.end_stop_hits}",
            f"sample callback: {self.sample_cb.summary()}; command callback: {self.command_cb.summary()}",
        ]
        if self.lockstep:
            lines.append(f"lockstep timeouts: {self.lockstep_timeouts}, resends: {self.lockstep_resends}")
        else:
            lines.append(f"period jitter: {self.jitter.summary()}; missed periods: {self.missed_periods}; "
                         f"publish: {self.publish_time.summary()}, {self.publish_dropped} samples dropped")
        return lines
