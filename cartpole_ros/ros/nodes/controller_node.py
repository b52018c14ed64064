"""controller_node: state feedback (a thin rclpy shell over :class:`cartpole_ros.core.controller.StateFeedbackController`).

On each /cartpole/state_estimate: ``u = Nbar r - K xhat``, clamped to +-V_max,
published on /cartpole/voltage_cmd with the estimate's stamp (= the stamp of the
measurement it answers).

Reference ``r``: the ``reference`` parameter at start and whenever it is set, and
<ns>/cartpole/reference (std_msgs/Float64, m) -- a message replaces the reference in use
without changing the parameter (the reference in use is ``reference_m`` on /diagnostics).
Either is refused, with the reason, when ``|r| > rig.rail_half_length - reference_margin_m``
(a reference the cart cannot reach without hitting the end stop).  ``reference_schedule``
[t0, r0, t1, r1, ...] sets r = r_i at the first estimate whose stamp is at least
t_i seconds after the first estimate's stamp (in lockstep: simulated time from 0),
which makes reference steps repeatable in lockstep runs; ``[]`` = no schedule.

Inputs (:mod:`cartpole_ros.core.stamps`): an estimate stamped ahead of the node clock by more than
``stamp_future_tolerance_s`` (+ two periods), not newer than the last accepted, non-finite, or
whose (x, theta) moved farther than the rig can since the last accepted is refused (counted by
kind, logged at most once a second per kind) -- never a fault: one bad message must not stop
the loop.

Ride-through: an estimate older than ``estimate_timeout_s`` by the node clock is not answered
(the plant would refuse the answer as stale) and counted; the loop only latches a fault when no
fresh estimate came for longer than ``ride_through_s`` (default 0.5 s: at the rig's unstable pole,
5.4 rad/s, theta grows e^(5.4*0.5) = 15x in that time -- from the ~3 mrad of a balanced loop to
0.045 rad, well inside what the loop recovers from; the plant's watchdog applies 0 V after
``command_timeout_s`` meanwhile).  Faults latched: |theta_hat| > ``theta_trip_rad``,
|x_hat| > rig.rail_half_length (each on ``TRIP_SAMPLES`` consecutive estimates; one beyond
the limits is not answered), a gap longer than ``ride_through_s``.  While faulted the
controller publishes NO command in real time (so it can never release the plant's hold after a
plant reset; the plant's watchdog applies 0 V) and 0 V answers in lockstep (the lockstep plant
waits for an answer to every sample).  ``~/reset`` (std_srvs/Trigger) clears the fault; the
controller then answers again once ``REARM_SAMPLES`` consecutive fresh estimates are inside the
trip limits (a pendulum still lying on its stop is not "caught" by a reset that came first --
the recovery, ``cartpole reset``, works in any order and with any time between its calls).
Reported in the log and on /diagnostics; no estimates for longer than ``estimate_timeout_s``
is an ERROR there.

K (4, discrete) and Nbar can be changed at run time (``ros2 param set``); a K that
leaves Ad - Bd K unstable is refused with the reason; one that is stable but not with one
period of transport delay (:func:`cartpole_ros.core.controller.delayed_loop_radius` >= 1) is
accepted with a warning (log and /diagnostics); a valid one is used from the next sample on.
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
from cartpole_ros.core.controller import StateFeedbackController, delayed_loop_radius  # noqa: E402
from cartpole_ros.core.gains import check_feedback_gain  # noqa: E402
from cartpole_ros.ros.nodes.common import NodeMixin, Stat, rig_from_values, run  # noqa: E402
from cartpole_ros.ros.nodes.controller_params import MIN_TIMEOUT_PERIODS, controller_params  # noqa: E402

NODE_NAME = "controller_node"
REARM_SAMPLES = 10  # consecutive in-limit fresh estimates after ~/reset before the first command
TRIP_SAMPLES = 3  # consecutive accepted estimates beyond a trip limit before the fault latches


class ControllerNode(NodeMixin, Node):
    NODE_NAME = NODE_NAME

    def __init__(self):
        super().__init__(NODE_NAME)
        p = self.setup_common(controller_params())
        self.lockstep_needs_sim_time()
        self.rail = p["rig.rail_half_length"]
        self.period_ns = 1e9 / p["rate_hz"]
        self.ctl = StateFeedbackController(p["K"], p["Nbar"], p["rig.voltage_limit"])
        self.reference = p["reference"]
        self.lockstep = bool(p["lockstep"])
        self.refusals = stamps.Refusals()
        self._gate = stamps.StampGate(0)
        self._jumps = stamps.JumpCheck(stamps.JumpBound.from_rig(rig_from_values(p), p["jump_safety"]),
                                       1.0 / p["rate_hz"])
        self._apply_limits()
        self._schedule: list[tuple[float, float]] = []
        self._sched_i = 0
        self._first_stamp = None
        self._t_rel = -math.inf
        self._set_schedule(p["reference_schedule"])
        self._cmd = topics.make_voltage_cmd()
        self._cmd_pub = self.loop_publisher(type(self._cmd), topics.VOLTAGE_CMD)
        self.loop_subscription(type(self._cmd), topics.STATE_ESTIMATE, self._on_estimate)
        from std_msgs.msg import Float64
        from std_srvs.srv import Trigger

        self.loop_subscription(Float64, topics.REFERENCE, self._on_reference)
        self.create_service(Trigger, "~/reset", self._srv_reset)
        self._clock = self.get_clock()

        self.samples = 0
        self.commands = 0
        self.saturated = 0
        self.duplicates = 0
        self.out_of_order = 0
        self.refused_estimates = 0
        self.refused_references = 0
        self.late_answers = 0  # answered more than one period after the sample stamp
        self.faults = 0
        self.stale_at_start = 0
        self._armed = False  # first fresh estimate seen (stale ones before it are start-up backlog)
        self.cb = Stat()
        self.jitter = Stat()
        self.age = Stat()  # us, estimate stamp -> controller receive (node clock)
        self.fault: str | None = None
        self.stale_dropped = 0  # stale estimates once running: not answered (ridden through)
        self.reference_updates = 0
        self._rearm = 0  # after ~/reset: in-limit fresh estimates still needed before commanding
        self._last_fresh_ns = None  # node clock when the last fresh estimate came
        self._last_fresh_mono = None
        self._answered_last = False
        self._beyond = 0  # consecutive estimates beyond a trip limit
        self._last_stamp = -(1 << 62)
        self._last_arrival = None
        self.delay_radius = delayed_loop_radius(p["Ad"], p["Bd"], p["K"])
        self.get_logger().info(f"K = {list(p['K'])}, Nbar = {p['Nbar']:.6g}, reference = {self.reference:g} m")
        self._warn_delay()

    # ------------------------------------------------------------------ parameters
    def cross_check(self, values, changed):
        if changed & {"K", "Ad", "Bd"}:
            problem = check_feedback_gain(np.array(values["Ad"]).reshape(4, 4), np.array(values["Bd"]).reshape(4, 1),
                                          values["K"])
            if problem:
                return problem
        floor = MIN_TIMEOUT_PERIODS / values["rate_hz"]
        if values["estimate_timeout_s"] < floor:
            return (f"estimate_timeout_s {values['estimate_timeout_s']:g} s is shorter than {MIN_TIMEOUT_PERIODS} "
                    f"sample periods ({floor:g} s at rate_hz {values['rate_hz']:g}): every estimate would be stale")
        if values["ride_through_s"] < values["estimate_timeout_s"]:
            return (f"ride_through_s {values['ride_through_s']:g} s must be >= estimate_timeout_s "
                    f"{values['estimate_timeout_s']:g} s")
        rail = values["rig.rail_half_length"]
        margin = values["reference_margin_m"]
        if margin >= rail:
            return f"reference_margin_m {margin:g} m leaves no reference on a rail of half-length {rail:g} m"
        problem = stamps.reference_problem(values["reference"], rail, margin)
        if problem:
            return f"parameter 'reference': {problem}"
        sched = values.get("reference_schedule") or []
        for r in sched[1::2]:
            problem = stamps.reference_problem(r, rail, margin)
            if problem:
                return f"parameter 'reference_schedule': {problem}"
        return None

    def _warn_delay(self) -> None:
        if self.delay_radius >= 1.0:
            self.get_logger().warning(
                f"K is stable without delay but NOT with one sample period of transport delay (spectral radius "
                f"{self.delay_radius:.4f} >= 1): in real time a late command can make the loop unstable")

    def _apply_limits(self):
        self.timeout_ns = self.params["estimate_timeout_s"] * 1e9
        self.ride_ns = self.params["ride_through_s"] * 1e9
        self.trip = self.params["theta_trip_rad"]
        self.future_ns = stamps.future_tolerance_ns(self.params["stamp_future_tolerance_s"], self.period_ns)
        self._gate.future_tolerance_ns = self.future_ns
        self._jumps.bound = stamps.JumpBound.from_rig(rig_from_values(self.params), self.params["jump_safety"])

    def _set_schedule(self, values) -> None:
        v = list(values or [])
        self._schedule = list(zip(v[0::2], v[1::2]))
        # Entries already in the past are not replayed.
        self._sched_i = sum(1 for t, _ in self._schedule if t < self._t_rel - 1e-12)

    def apply_parameters(self, changed):
        if changed & {"K", "Nbar"}:
            self.ctl.set_gains(self.params["K"], self.params["Nbar"])
            self.delay_radius = delayed_loop_radius(self.params["Ad"], self.params["Bd"], self.params["K"])
            self._warn_delay()
        if "reference" in changed:
            self.reference = self.params["reference"]
        if changed & {"estimate_timeout_s", "theta_trip_rad", "ride_through_s", "stamp_future_tolerance_s",
                      "jump_safety"}:
            self._apply_limits()
        if "reference_schedule" in changed:
            self._set_schedule(self.params["reference_schedule"])

    # ------------------------------------------------------------------ hot path
    def _latch(self, reason: str) -> None:
        self.fault = reason
        self.faults += 1
        what = "publishing 0 V" if self.lockstep else "publishing no command (the plant's watchdog applies 0 V)"
        self.get_logger().error(f"FAULT latched: {reason}; {what} until ~/reset")

    def _gap_fault(self, now: int) -> str | None:
        """The fault of a gap without fresh estimates longer than ride_through_s, or None."""
        last = self._last_fresh_ns
        # Re-arming (after ~/reset, no command yet): nothing is controlled, so a gap is no fault --
        # the plant's reset, the observer's restart on it, or a reset order that leaves the
        # estimates jumping must not latch a fault that then needs another reset.
        if last is None or self.fault is not None or self._rearm > 0 or now - last <= self.ride_ns:
            return None
        return (f"no fresh estimate for {(now - last) / 1e6:.1f} ms (> ride_through_s "
                f"{self.params['ride_through_s']:g})")

    def _on_estimate(self, msg) -> None:
        t_cb = time.perf_counter_ns()
        stamp = topics.stamp_ns(msg)
        now = self._clock.now().nanoseconds
        kind = self._gate.check(stamp, now)
        if kind is not None:
            if kind == stamps.DUPLICATE:
                self.duplicates += 1
                if self._answered_last:
                    self._cmd_pub.publish(self._cmd)  # the stored answer to the same sample
            elif kind == stamps.OLD:
                self.out_of_order += 1
                self.refuse("state_estimate old", f"stamp {(self._gate.last_ns - stamp) / 1e6:.3f} ms older than "
                                                  f"the last accepted")
            else:
                self.refused_estimates += 1
                self.refuse("state_estimate future", f"stamp {(stamp - now) / 1e9:.6g} s ahead of this node's clock")
            return
        xhat = topics.read_state(msg)
        if xhat is None or not (math.isfinite(xhat[0]) and math.isfinite(xhat[1]) and math.isfinite(xhat[2])
                                and math.isfinite(xhat[3])):
            self.refused_estimates += 1
            kind = stamps.MALFORMED if xhat is None else stamps.NONFINITE
            self.refuse(f"state_estimate {kind}", f"{kind} estimate {xhat}")
            return
        jump = self._jumps.check(stamp, xhat[0], xhat[1])
        rearming = self.fault is None and self._rearm > 0
        if jump == stamps.JUMP and rearming:
            # Re-arming after ~/reset: not commanding, so a jump is no danger -- it is the observer
            # restarting on the plant's reset state.  Take it as the new anchor and count the
            # consistent estimates again from here (waiting out the 0.25 s re-anchor would stack
            # on the observer's own 0.25 s).
            self._rearm = REARM_SAMPLES
            jump = stamps.REANCHOR
        if jump == stamps.JUMP:
            self.refused_estimates += 1
            last = self._jumps.last
            self.refuse("state_estimate jump", f"(x_hat, theta_hat) moved ({xhat[0] - last[1]:+.4g} m, "
                                               f"{xhat[1] - last[2]:+.4g} rad) in {(stamp - last[0]) / 1e6:.3f} ms, "
                                               f"more than the rig can")
            return
        age = now - stamp
        if self._first_stamp is None:
            self._first_stamp = stamp
        t_rel = (stamp - self._first_stamp) * 1e-9
        self._t_rel = t_rel
        sched = self._schedule
        while self._sched_i < len(sched) and t_rel >= sched[self._sched_i][0] - 1e-12:
            self.reference = sched[self._sched_i][1]
            self._sched_i += 1
            self.get_logger().info(f"reference_schedule: r = {self.reference:g} m at t = {t_rel:.4f} s")
        self._gate.accept(stamp)
        self._jumps.accept(stamp, xhat[0], xhat[1])
        self._last_stamp = stamp
        self._answered_last = False
        if not self._armed:
            if age > self.timeout_ns:
                # Start-up backlog (delivered while this process was still starting): not answered, no fault.
                self.stale_at_start += 1
                return
            self._armed = True
        if rearming and self._last_fresh_ns is not None and now - self._last_fresh_ns > self.ride_ns:
            self._rearm = REARM_SAMPLES  # a gap while re-arming restarts the count, never a fault
        if self.fault is None:
            problem = self._gap_fault(now)
            if problem:
                self._latch(problem)
        if age > self.timeout_ns:
            # Riding through a gap: the backlog of a stall is not answered (the plant would refuse
            # the answer as stale); a gap longer than ride_through_s latched above.
            self.stale_dropped += 1
            self.warn_throttled("stale", f"estimate {age / 1e6:.1f} ms old (> estimate_timeout_s "
                                         f"{self.params['estimate_timeout_s']:g}) not answered; "
                                         f"{self.stale_dropped} so far (riding through)")
            return
        in_limits = abs(xhat[1]) <= self.trip and abs(xhat[0]) <= self.rail
        if self.fault is None and self._rearm == 0 and not in_limits:
            # TRIP_SAMPLES in a row (6 ms): a falling pendulum stays out; a single stray estimate that
            # got past the jump check does not latch a fault (and is not answered).
            self._beyond += 1
            if self._beyond >= TRIP_SAMPLES:
                if abs(xhat[1]) > self.trip:
                    self._latch(f"|theta_hat| = {abs(xhat[1]):.4f} rad > theta_trip_rad {self.trip:g}")
                else:
                    self._latch(f"|x_hat| = {abs(xhat[0]):.4f} m beyond the rail ({self.rail:g} m)")
        else:
            self._beyond = 0
        if self.fault is None and self._rearm > 0:
            # Re-arming after ~/reset: not controlling yet, so nothing to trip on -- wait for the
            # pendulum to be inside the limits (the plant's reset puts it there).
            self._rearm = self._rearm - 1 if in_limits else REARM_SAMPLES
        self._last_fresh_ns = now
        self._last_fresh_mono = time.monotonic()
        if self.fault is None and self._rearm == 0 and in_limits:
            u = self.ctl.command(xhat, self.reference)
            if abs(u) >= self.ctl.voltage_limit:
                self.saturated += 1
        elif self.lockstep:
            u = 0.0  # the lockstep plant waits for an answer to every sample
        else:
            return  # faulted / re-arming: no command, so the plant's hold is never released
        self._cmd_pub.publish(topics.write_voltage(self._cmd, stamp, u))
        self._answered_last = True
        self.commands += 1
        self.samples += 1
        if age > self.period_ns:
            self.late_answers += 1
        self.age.add(max(age, 0) / 1e3)
        if self._last_arrival is not None:
            self.jitter.add(abs(t_cb - self._last_arrival - self.period_ns) / 1e3)
        self._last_arrival = t_cb
        self.cb.add((time.perf_counter_ns() - t_cb) / 1e3)

    def _on_reference(self, msg) -> None:
        r = msg.data
        problem = stamps.reference_problem(r, self.rail, self.params["reference_margin_m"])
        if problem:
            self.refused_references += 1
            self.refuse(f"reference {'nonfinite' if not math.isfinite(r) else 'beyond_rail'}", problem)
            return
        self.reference = r
        self.reference_updates += 1
        if self.throttled("ref-info", 1.0):
            self.get_logger().info(f"reference = {r:g} m (from {self.full_name(topics.REFERENCE)}; "
                                   f"{self.reference_updates} updates so far)")

    # ------------------------------------------------------------------ services
    def _srv_reset(self, request, response):  # noqa: ARG002
        if self.fault is None:
            response.message = "no fault latched"
        else:
            response.message = (f"fault cleared (was: {self.fault}); commanding again after {REARM_SAMPLES} "
                                f"fresh estimates inside the trip limits")
            self.fault = None
            self._rearm = REARM_SAMPLES
            self.get_logger().info(response.message)
        # History cleared (the observer may restart its estimate): the next estimates are accepted.
        self._gate.reset()
        self._jumps.reset()
        self._last_fresh_ns = None
        response.success = True
        return response

    # ------------------------------------------------------------------ diagnostics
    def diagnostic_status(self):
        _, cb50, cb99, cbmax = self.cb.take_window()
        _, j50, j99, jmax = self.jitter.take_window()
        _, a50, a99, amax = self.age.take_window()
        values = [
            ("mode", "lockstep" if self.params["lockstep"] else "realtime"),
            ("samples", self.samples),
            ("fault", self.fault or ""),
            ("faults", self.faults),
            ("reference_m", self.reference),
            ("saturated_commands", self.saturated),
            ("duplicate_estimates", self.duplicates),
            ("out_of_order_dropped", self.out_of_order),
            ("refused_estimates", self.refused_estimates),
            ("refused_references", self.refused_references),
            ("late_answers", self.late_answers),
            ("stale_at_start_dropped", self.stale_at_start),
            ("stale_dropped", self.stale_dropped),
            ("reference_updates", self.reference_updates),
            ("delayed_loop_radius", self.delay_radius),
            ("rearming", self._rearm > 0),
        ] + [(f"refused {k}", n) for k, n in self.refusals.items()] + [
            ("estimate_age_us_p50", a50), ("estimate_age_us_p99", a99), ("estimate_age_us_max", amax),
            ("callback_us_p50", cb50), ("callback_us_p99", cb99), ("callback_us_max", cbmax),
            ("period_jitter_us_p50", j50), ("period_jitter_us_p99", j99), ("period_jitter_us_max", jmax),
        ]
        if self.fault is None and self._armed:
            problem = self._gap_fault(self._clock.now().nanoseconds)
            if problem:
                self._latch(problem)
        if self.fault is not None:
            return 2, f"fault latched: {self.fault}", values
        if not self._armed:
            waited = time.monotonic() - self._started_mono
            if waited > 5.0:
                return 1, f"no estimate on {self.full_name(topics.STATE_ESTIMATE)} for {waited:.0f} s", values
            return 0, "waiting for estimates", values
        silent = time.monotonic() - (self._last_fresh_mono or self._started_mono)
        if silent > self.params["estimate_timeout_s"]:
            return 2, (f"no fresh estimates for {silent:.2f} s (> estimate_timeout_s "
                       f"{self.params['estimate_timeout_s']:g}): is the observer running?"), values
        if self._rearm > 0:
            return 1, f"reset: waiting for {REARM_SAMPLES} fresh estimates inside the trip limits", values
        if self.delay_radius >= 1.0:
            return 1, (f"K unstable with one period of transport delay (spectral radius "
                       f"{self.delay_radius:.4f})"), values
        return 0, "OK", values

    def summary_lines(self):
        return [
            f"{self.samples} commands, {self.saturated} saturated, faults latched: {self.faults}, "
            f"{self.stale_dropped} stale estimates ridden through, refusals by kind: "
            f"{dict(self.refusals.items()) or 'none'}"
            + (f" (active: {self.fault})" if self.fault else ""),
            f"estimates: {self.duplicates} duplicate, {self.out_of_order} out of order, {self.refused_estimates} "
            f"refused, {self.stale_at_start} stale at start dropped; {self.late_answers} answered more than one "
            f"period after their stamp",
            f"callback: {self.cb.summary()}; estimate age at arrival: {self.age.summary()}",
            f"arrival jitter: {self.jitter.summary()}",
        ]


def main(args=None) -> int:
    return run(ControllerNode, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
