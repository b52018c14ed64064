"""observer_node: the discrete observer (a thin rclpy shell over :class:`cartpole_ros.core.observer.DiscreteObserver`).

Per sample k, in steady state::

    /cartpole/joint_states y_k   -> xhat_k|k = update(y_k) -> publish /cartpole/state_estimate (stamp t_k)
    /cartpole/voltage_cmd  u_k   -> predict(clamp(u_k))     (the voltage the plant holds from t_k)

If measurement k+1 arrives before command k, the prediction is made with the
voltage the plant still holds (the last applied command, 0 V once it is older
than ``command_timeout_s`` as the plant's watchdog does) and the late command is
only remembered as the held voltage.  A gap of more than 1.5 periods between
stamps is predicted through (``skip`` per missing sample); an older stamp is
dropped and counted; a repeated stamp is answered with the stored estimate
(idempotent, so a re-sent lockstep sample is harmless).

Every input goes through :mod:`cartpole_ros.core.stamps` (the checks the plant and drivers share):
a measurement stamped ahead of this node's clock by more than ``stamp_future_tolerance_s``
(+ two periods) is refused, as is one not newer than the last accepted, and one that moved
farther than the rig can in the time between the stamps (:class:`~cartpole_ros.core.stamps.JumpBound`);
a jump that persists for 0.25 s (the plant was reset) restarts the estimate from
the measurement.  A gap longer than ``max_gap_s`` is not predicted through (bounded work per
callback): the estimate restarts from the next measurement.  A command is held only if the plant
would apply it (:class:`~cartpole_ros.core.stamps.CommandGate`: finite, stamped with a sample this
node saw, newer than the last held one, not stale), clamped to the amplifier limit.  Refusals
are counted by kind (``refused <input> <kind>`` on /diagnostics) and logged at most once a
second per kind.  No measurement for longer than ``measurement_timeout_s`` is an ERROR on
/diagnostics.

Gains: ``M = Ad^-1 L`` from the discrete predictor gain ``L`` (4x2, row-major)
of the params file; a new ``L`` is refused unless ``Ad - L C`` is stable and
takes effect on the next sample.  ``~/reset`` (std_srvs/Trigger) restarts the
estimate from ``initial_estimate`` (unset: from the next measurement, [x, theta, 0, 0]) and
clears the stamp/jump/command history (part of the recovery, ``cartpole reset``: docs/interfaces.md).
"""

from __future__ import annotations

from cartpole_ros.ros.nodes import early_signals

early_signals.install()  # first: a stop signal during the imports below ends the process quietly

import math  # noqa: E402 - after the early signal handling, as every import below
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from rclpy.node import Node  # noqa: E402

from cartpole_ros.core import stamps  # noqa: E402
from cartpole_ros.ros import topics  # noqa: E402
from cartpole_ros.core.gains import check_observer_gain  # noqa: E402
from cartpole_ros.ros.nodes.common import NodeMixin, Stat, rig_from_values, run  # noqa: E402
from cartpole_ros.ros.nodes.observer_params import C_SELECT, MIN_TIMEOUT_PERIODS, observer_params  # noqa: E402
from cartpole_ros.core.observer import DiscreteObserver  # noqa: E402

NODE_NAME = "observer_node"


class ObserverNode(NodeMixin, Node):
    NODE_NAME = NODE_NAME

    def __init__(self):
        super().__init__(NODE_NAME)
        p = self.setup_common(observer_params())
        self.lockstep_needs_sim_time()
        self.vlim = p["rig.voltage_limit"]
        self.period_ns = 1e9 / p["rate_hz"]
        self._Ad = np.array(p["Ad"]).reshape(4, 4)
        self._Bd = np.array(p["Bd"]).reshape(4, 1)
        self.obs = DiscreteObserver(self._Ad, self._Bd, self._M(p["L"]), p["initial_estimate"])
        self.refusals = stamps.Refusals()
        self._meas_gate = stamps.StampGate(0)
        self._jumps = stamps.JumpCheck(stamps.JumpBound.from_rig(rig_from_values(p), p["jump_safety"]),
                                       1.0 / p["rate_hz"])
        self._cmd_gate = stamps.CommandGate(self.vlim, 0)
        self._apply_timeout()
        self._clock = self.get_clock()
        self._est = topics.make_state_estimate()
        self._est_pub = self.loop_publisher(type(self._est), topics.STATE_ESTIMATE)
        self.loop_subscription(type(self._est), topics.JOINT_STATES, self._on_measurement)
        self.loop_subscription(type(self._est), topics.VOLTAGE_CMD, self._on_command)
        from std_srvs.srv import Trigger

        self.create_service(Trigger, "~/reset", self._srv_reset)

        self.samples = 0
        self.skipped = 0  # missing samples predicted through
        self.out_of_order = 0
        self.duplicates = 0
        self.refused_measurements = 0
        self.refused_commands = 0
        self.stale_commands = 0
        self.late_commands = 0  # measurement k+1 before command k (the plant's overrun, seen here)
        self.unmatched_commands = 0
        self.duplicate_commands = 0
        self.overruns = 0  # callback longer than a period
        self.cb = Stat()
        self.cmd_cb = Stat()
        self.jitter = Stat()

        self._last_stamp = None
        self._pending = False  # update done for _last_stamp, predict still to do
        self._u = 0.0  # clamped voltage the plant holds
        self._u_stamp = -(1 << 62)  # stamp of the command that set _u
        self._last_arrival = None
        self.lockstep = bool(p["lockstep"])
        self._deferred = None  # lockstep: (stamp, y, t) of a sample that overtook the command before it
        self.deferred = 0
        self.reanchored = 0  # persistent jumps taken as the rig's new state (estimate restarted)
        self.restarts = 0  # gaps longer than max_gap_s (estimate restarted)
        self._last_meas_mono = None
        self.get_logger().info(f"observer at {p['rate_hz']:g} Hz, eig(Ad - L C) radius "
                               f"{self._radius(p['L']):.6f}")

    # ------------------------------------------------------------------ parameters
    def _M(self, L):
        return np.linalg.solve(self._Ad, np.array(L).reshape(4, 2))

    def _radius(self, L) -> float:
        C = np.array(C_SELECT).reshape(2, 4)
        return float(np.max(np.abs(np.linalg.eigvals(self._Ad - np.array(L).reshape(4, 2) @ C))))

    def cross_check(self, values, changed):
        floor = MIN_TIMEOUT_PERIODS / values["rate_hz"]
        if values["command_timeout_s"] < floor:
            return (f"command_timeout_s {values['command_timeout_s']:g} s is shorter than {MIN_TIMEOUT_PERIODS} "
                    f"sample periods ({floor:g} s at rate_hz {values['rate_hz']:g}): every command would be "
                    f"refused as stale")
        Ad = np.array(values["Ad"]).reshape(4, 4)
        if abs(np.linalg.det(Ad)) < 1e-12:
            return "Ad is singular: the current-estimator gain M = Ad^-1 L does not exist"
        if changed & {"L", "Ad", "C"}:
            problem = check_observer_gain(Ad, np.array(values["C"]).reshape(2, 4), values["L"])
            if problem:
                return problem
        return None

    def _apply_timeout(self):
        self.timeout_ns = self.params["command_timeout_s"] * 1e9
        self._cmd_gate.timeout_ns = self.timeout_ns
        self.future_ns = stamps.future_tolerance_ns(self.params["stamp_future_tolerance_s"], self.period_ns)
        self._meas_gate.future_tolerance_ns = self.future_ns
        self.max_gap_ns = self.params["max_gap_s"] * 1e9
        self._jumps.bound = stamps.JumpBound.from_rig(rig_from_values(self.params), self.params["jump_safety"])

    def apply_parameters(self, changed):
        if "L" in changed:
            self.obs.set_matrices(self._Ad, self._Bd, self._M(self.params["L"]))
        if changed & {"command_timeout_s", "stamp_future_tolerance_s", "max_gap_s", "jump_safety"}:
            self._apply_timeout()

    # ------------------------------------------------------------------ hot path
    def _held(self, stamp: int) -> float:
        """The voltage the plant holds at sample ``stamp`` (its watchdog mirrored)."""
        return self._u if stamp - self._u_stamp <= self.timeout_ns else 0.0

    def _on_measurement(self, msg) -> None:
        t_cb = time.perf_counter_ns()
        self._last_meas_mono = time.monotonic()
        stamp = topics.stamp_ns(msg)
        y = topics.read_measurement(msg)
        if y is None or not (math.isfinite(y[0]) and math.isfinite(y[1])):
            self.refused_measurements += 1
            kind = stamps.MALFORMED if y is None else stamps.NONFINITE
            self.refuse(f"joint_states {kind}", f"{'malformed' if y is None else 'non-finite'} measurement")
            return
        kind = self._meas_gate.check(stamp, self._clock.now().nanoseconds)
        if kind == stamps.DUPLICATE:
            self.duplicates += 1
            self._est_pub.publish(self._est)  # the stored answer to the same sample
            return
        if kind == stamps.OLD:
            self.out_of_order += 1
            self.refuse("joint_states old", f"stamp {(self._meas_gate.last_ns - stamp) / 1e6:.3f} ms older than "
                                            f"the last accepted")
            return
        if kind == stamps.FUTURE:
            self.refused_measurements += 1
            self.refuse("joint_states future", f"stamp {(stamp - self._clock.now().nanoseconds) / 1e9:.6g} s ahead "
                                               f"of this node's clock")
            return
        jump = self._jumps.check(stamp, y[0], y[1])
        if jump == stamps.JUMP:
            self.refused_measurements += 1
            last = self._jumps.last
            self.refuse("joint_states jump", f"(x, theta) moved ({y[0] - last[1]:+.4g} m, {y[1] - last[2]:+.4g} rad) "
                                             f"in {(stamp - last[0]) / 1e6:.3f} ms, more than the rig can")
            return
        if jump == stamps.REANCHOR:
            # The rig really is elsewhere (plant reset): restart the estimate from the measurement.
            self.reanchored += 1
            self._restart_from(stamp, y)
            self.get_logger().warning(f"measurements jumped and stayed (x {y[0]:.4g} m, theta {y[1]:.4g} rad): "
                                      f"estimate restarted from them ({self.reanchored} times)")
        if self._pending and self.lockstep:
            # Lockstep: y_k+1 may overtake u_k (different topics, no order between them), but the
            # plant only took y_k+1 after u_k arrived: wait for u_k instead of guessing it.
            deferred = self._deferred
            if deferred is None:
                self._deferred = (stamp, y, t_cb)
                return
            if stamp == deferred[0]:
                self.duplicates += 1
                return
            # A second sample while waiting: the plant advanced without u_k (its lockstep timeout).
            self._deferred = None
            self._process(deferred[0], deferred[1], deferred[2])
        self._process(stamp, y, t_cb)

    def _restart_from(self, stamp: int, y) -> None:
        """Forget the history; the next _process starts the estimate at the measurement, at rest."""
        self.obs.reset((y[0], y[1], 0.0, 0.0))
        self._last_stamp = None
        self._pending = False
        self._deferred = None
        self._meas_gate.reset()

    def _process(self, stamp: int, y, t_cb: int) -> None:
        obs = self.obs
        last = self._last_stamp
        if last is not None and stamp - last > self.max_gap_ns:
            self.restarts += 1
            self.get_logger().warning(f"{(stamp - last) / 1e9:.3f} s without measurements (> max_gap_s "
                                      f"{self.params['max_gap_s']:g}): estimate restarted from the measurement")
            self._restart_from(stamp, y)
            last = None
        if last is not None:
            if self._pending:
                # Command for `last` not here yet: the plant still holds the previous voltage.
                obs.predict(self._held(last))
                if self._u_stamp > -(1 << 62):
                    self.late_commands += 1  # (no controller yet is not "late")
                self._pending = False
            gap = stamp - last
            if gap > 1.5 * self.period_ns:
                missing = int(round(gap / self.period_ns)) - 1
                for i in range(missing):
                    obs.skip(self._held(last + (i + 1) * self.period_ns))
                self.skipped += missing
                self.warn_throttled("gap", f"{missing} missing sample(s) predicted through "
                                           f"({self.skipped} so far)")
        xhat = obs.update(y[0], y[1])
        self._est_pub.publish(topics.write_state(self._est, stamp, xhat))
        self._last_stamp = stamp
        self._meas_gate.accept(stamp)
        self._jumps.accept(stamp, y[0], y[1])
        self._cmd_gate.sample(stamp)
        self._pending = True
        self.samples += 1
        t_end = time.perf_counter_ns()
        if self._last_arrival is not None:
            self.jitter.add(abs(t_cb - self._last_arrival - self.period_ns) / 1e3)
        self._last_arrival = t_cb
        dt = t_end - t_cb
        if dt > self.period_ns:
            self.overruns += 1
        self.cb.add(dt / 1e3)

    def _on_command(self, msg) -> None:
        t_cb = time.perf_counter_ns()
        stamp = topics.stamp_ns(msg)
        u = topics.read_voltage(msg)
        # The plant's rule (stamps.CommandGate): this node holds only what the plant would apply.
        kind = self._cmd_gate.check(stamp, u)
        if kind is not None:
            if kind == stamps.DUPLICATE:
                self.duplicate_commands += 1  # a repeated answer
            elif kind == stamps.STALE:
                self.stale_commands += 1
            elif kind in (stamps.UNMATCHED, stamps.OLD):
                self.unmatched_commands += 1
                ahead = stamp - self._clock.now().nanoseconds
                what = (f"stamp {ahead / 1e9:.6g} s ahead of this node's clock" if ahead > self.future_ns else
                        "stamp of no sample seen here" if kind == stamps.UNMATCHED else
                        "not newer than the last held command")
                self.refuse(f"voltage_cmd {stamps.FUTURE if ahead > self.future_ns else kind}",
                            f"{u} V, {what} (the plant refuses it too)")
            else:
                self.refused_commands += 1  # the plant refuses it too
                self.refuse(f"voltage_cmd {kind}", f"{kind} command")
            return
        self._cmd_gate.accept(stamp)
        u = self._cmd_gate.clamp(u)
        if self._pending and stamp == self._last_stamp:
            self.obs.predict(u)
            self._pending = False
            self._u = u
            self._u_stamp = stamp
            if self._deferred is not None:
                deferred = self._deferred
                self._deferred = None
                self.deferred += 1
                self._process(*deferred)
            self.cmd_cb.add((time.perf_counter_ns() - t_cb) / 1e3)
            return
        # A late answer to an earlier sample (the prediction went on with the voltage held then):
        # the plant applies it from now on, so it is the voltage held from here.
        self._u = u
        self._u_stamp = stamp
        self.cmd_cb.add((time.perf_counter_ns() - t_cb) / 1e3)

    # ------------------------------------------------------------------ services
    def _srv_reset(self, request, response):  # noqa: ARG002
        self.obs.reset(self.params["initial_estimate"])
        self._pending = False
        self._deferred = None
        self._last_stamp = None
        self._meas_gate.reset()
        self._jumps.reset()
        self._cmd_gate.reset()
        self._u = 0.0
        self._u_stamp = -(1 << 62)
        response.success = True
        x0 = self.params["initial_estimate"]
        response.message = ("estimate re-initialised to " + (str(list(x0)) if x0 is not None
                                                              else "the next measurement, zero velocities")
                            + "; stamp, jump and command history cleared")
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ diagnostics
    def diagnostic_status(self):
        _, cb50, cb99, cbmax = self.cb.take_window()
        _, ccb50, ccb99, ccbmax = self.cmd_cb.take_window()
        _, j50, j99, jmax = self.jitter.take_window()
        e = self.obs.estimate
        values = [
            ("mode", "lockstep" if self.params["lockstep"] else "realtime"),
            ("samples", self.samples),
            ("estimate_x_m", e[0]), ("estimate_theta_rad", e[1]),
            ("held_voltage_v", self._u),
            ("skipped_samples", self.skipped),
            ("out_of_order_dropped", self.out_of_order),
            ("duplicate_measurements", self.duplicates),
            ("refused_measurements", self.refused_measurements),
            ("refused_commands", self.refused_commands),
            ("stale_commands", self.stale_commands),
            ("late_commands", self.late_commands),
            ("deferred_measurements", self.deferred),
            ("unmatched_commands", self.unmatched_commands),
            ("overruns", self.overruns),
            ("reanchored", self.reanchored),
            ("restarts_after_gap", self.restarts),
        ] + [(f"refused {k}", n) for k, n in self.refusals.items()] + [
            ("callback_us_p50", cb50), ("callback_us_p99", cb99), ("callback_us_max", cbmax),
            ("command_callback_us_p50", ccb50), ("command_callback_us_p99", ccb99),
            ("command_callback_us_max", ccbmax),
            ("period_jitter_us_p50", j50), ("period_jitter_us_p99", j99), ("period_jitter_us_max", jmax),
        ]
        if not self.samples:
            waited = time.monotonic() - self._started_mono
            if waited > 5.0:
                return 1, f"no measurement on {self.full_name(topics.JOINT_STATES)} for {waited:.0f} s", values
            return 0, "waiting for measurements", values
        silent = time.monotonic() - (self._last_meas_mono or 0.0)
        if silent > self.params["measurement_timeout_s"]:
            return 2, (f"no measurements for {silent:.2f} s (> measurement_timeout_s "
                       f"{self.params['measurement_timeout_s']:g}): is the plant running?"), values
        return 0, "OK", values

    def summary_lines(self):
        return [
            f"{self.samples} estimates, {self.skipped} missing samples predicted through, "
            f"{self.out_of_order} out-of-order and {self.duplicates} duplicate measurements dropped, "
            f"{self.refused_measurements} refused",
            f"commands: {self.late_commands} late (after the next sample), {self.deferred} overtaken by the next "
            f"sample (lockstep: sample held back), {self.stale_commands} stale, "
            f"{self.refused_commands} refused, {self.unmatched_commands} unmatched",
            f"refusals by kind: {dict(self.refusals.items()) or 'none'}; {self.reanchored} re-anchored after a "
            f"persistent jump, {self.restarts} restarts after a gap > max_gap_s",
            f"callback: {self.cb.summary()}; overruns (callback > period): {self.overruns}",
            f"command callback: {self.cmd_cb.summary()}; arrival jitter: {self.jitter.summary()}",
        ]


def main(args=None) -> int:
    return run(ObserverNode, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
