"""controller_node: state feedback (a thin rclpy shell over :class:`cartpole_ros.controller.StateFeedbackController`).

On each /cartpole/state_estimate: ``u = Nbar r - K xhat``, clamped to +-V_max,
published on /cartpole/voltage_cmd with the estimate's stamp (= the stamp of the
measurement it answers).

Reference ``r``: the ``reference`` parameter at start (setting it later changes r
too), then /cartpole/reference (std_msgs/Float64, m).  ``reference_schedule``
[t0, r0, t1, r1, ...] sets r = r_i at the first estimate whose stamp is at least
t_i seconds after the first estimate's stamp (in lockstep: simulated time from 0),
which makes reference steps repeatable in lockstep runs.

Safety: a stale estimate (stamp older than ``estimate_timeout_s`` by the node
clock - simulated time with use_sim_time; before the first fresh estimate, stale
ones are start-up backlog: dropped and counted, no fault), a non-finite one, |theta_hat| >
``theta_trip_rad`` or |x_hat| > rig.rail_half_length latches a fault: 0 V is
published from then on (still stamped, so the plant's watchdog stays quiet)
until ``~/reset`` (std_srvs/Trigger).  Reported in the log and on /diagnostics.

K (4, discrete) and Nbar can be changed at run time (``ros2 param set``); a K that
leaves Ad - Bd K unstable is refused with the reason; a valid one is used from the
next sample on.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
from rclpy.node import Node

from cartpole_ros import topics
from cartpole_ros.controller import StateFeedbackController
from cartpole_ros.gains import check_feedback_gain
from cartpole_ros.nodes.common import NodeMixin, Param, Stat, rig_params, run

NODE_NAME = "controller_node"


def _schedule_check(v):
    if len(v) % 2:
        return f"must hold pairs [t0, r0, t1, r1, ...], got {len(v)} numbers"
    times = v[0::2]
    if any(t < 0 for t in times) or any(b < a for a, b in zip(times, times[1:])):
        return "times must be >= 0 and non-decreasing"
    return None


def controller_params() -> list[Param]:
    return rig_params() + [
        Param("rate_hz", "double", "loop rate the gains were designed for, Hz", read_only=True, lo=1e-3, hi=1e6),
        Param("Ad", "double[]", "discrete state matrix, 4x4 row-major (for the stability check of K)",
              read_only=True, length=16),
        Param("Bd", "double[]", "discrete input matrix, 4x1 (for the stability check of K)", read_only=True,
              length=4),
        Param("K", "double[]",
              "discrete state-feedback gain [V/m, V/rad, V*s/m, V*s/rad]; Ad - Bd K must be stable", length=4),
        Param("Nbar", "double", "reference pre-gain, V/m", lo=-1e9, hi=1e9),
        Param("reference", "double", "initial cart position reference (also set by /cartpole/reference), m",
              lo=-1e3, hi=1e3),
        Param("reference_schedule", "double[]",
              "optional reference steps [t0 s, r0 m, t1 s, r1 m, ...], t relative to the first estimate's stamp; "
              "entries already past when set are ignored", optional=True, check=_schedule_check),
        Param("theta_trip_rad", "double", "fault when |theta_hat| exceeds this, rad", lo=1e-6, hi=math.pi),
        Param("estimate_timeout_s", "double", "fault when an estimate's stamp is older than this by the node clock, s",
              lo=1e-4, hi=60.0),
        Param("lockstep", "bool", "lockstep mode (implies use_sim_time: time from the plant's /clock)",
              read_only=True, default=False),
    ]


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
        self._apply_limits()
        self._schedule: list[tuple[float, float]] = []
        self._sched_i = 0
        self._first_stamp = None
        self._t_rel = -math.inf
        self._set_schedule(p["reference_schedule"])
        qos = topics.qos_profile()
        self._cmd = topics.make_voltage_cmd()
        self._cmd_pub = self.loop_publisher(type(self._cmd), topics.VOLTAGE_CMD)
        self.create_subscription(type(self._cmd), topics.STATE_ESTIMATE, self._on_estimate, qos)
        from std_msgs.msg import Float64
        from std_srvs.srv import Trigger

        self.create_subscription(Float64, topics.REFERENCE, self._on_reference, qos)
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
        self._last_stamp = -(1 << 62)
        self._last_arrival = None
        self.get_logger().info(f"K = {list(p['K'])}, Nbar = {p['Nbar']:.6g}, reference = {self.reference:g} m")

    # ------------------------------------------------------------------ parameters
    def cross_check(self, values, changed):
        if changed & {"K", "Ad", "Bd"}:
            problem = check_feedback_gain(np.array(values["Ad"]).reshape(4, 4), np.array(values["Bd"]).reshape(4, 1),
                                          values["K"])
            if problem:
                return problem
        return None

    def _apply_limits(self):
        self.timeout_ns = self.params["estimate_timeout_s"] * 1e9
        self.trip = self.params["theta_trip_rad"]

    def _set_schedule(self, values) -> None:
        v = list(values or [])
        self._schedule = list(zip(v[0::2], v[1::2]))
        # Entries already in the past are not replayed.
        self._sched_i = sum(1 for t, _ in self._schedule if t < self._t_rel - 1e-12)

    def apply_parameters(self, changed):
        if changed & {"K", "Nbar"}:
            self.ctl.set_gains(self.params["K"], self.params["Nbar"])
        if "reference" in changed:
            self.reference = self.params["reference"]
        if changed & {"estimate_timeout_s", "theta_trip_rad"}:
            self._apply_limits()
        if "reference_schedule" in changed:
            self._set_schedule(self.params["reference_schedule"])

    # ------------------------------------------------------------------ hot path
    def _latch(self, reason: str) -> None:
        self.fault = reason
        self.faults += 1
        self.get_logger().error(f"FAULT latched: {reason}; publishing 0 V until ~/reset")

    def _on_estimate(self, msg) -> None:
        t_cb = time.perf_counter_ns()
        stamp = topics.stamp_ns(msg)
        if stamp <= self._last_stamp:
            if stamp == self._last_stamp:
                self.duplicates += 1
                self._cmd_pub.publish(self._cmd)  # the stored answer to the same sample
            else:
                self.out_of_order += 1
            return
        xhat = topics.read_state(msg)
        if xhat is None:
            self.refused_estimates += 1
            self.warn_throttled("bad-est", f"refused malformed estimate ({self.refused_estimates} refused)")
            return
        now = self._clock.now().nanoseconds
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
        if not self._armed:
            if age > self.timeout_ns:
                # Start-up backlog (delivered while this process was still starting): not answered, no fault.
                self.stale_at_start += 1
                self._last_stamp = stamp
                return
            self._armed = True
        if self.fault is None:
            if not (math.isfinite(xhat[0]) and math.isfinite(xhat[1]) and math.isfinite(xhat[2])
                    and math.isfinite(xhat[3])):
                self._latch(f"non-finite estimate {xhat}")
            elif age > self.timeout_ns:
                self._latch(f"stale estimate: stamp {age / 1e6:.1f} ms old (> estimate_timeout_s "
                            f"{self.params['estimate_timeout_s']:g})")
            elif abs(xhat[1]) > self.trip:
                self._latch(f"|theta_hat| = {abs(xhat[1]):.4f} rad > theta_trip_rad {self.trip:g}")
            elif abs(xhat[0]) > self.rail:
                self._latch(f"|x_hat| = {abs(xhat[0]):.4f} m beyond the rail ({self.rail:g} m)")
        if self.fault is None:
            u = self.ctl.command(xhat, self.reference)
            if abs(u) >= self.ctl.voltage_limit:
                self.saturated += 1
        else:
            u = 0.0
        self._cmd_pub.publish(topics.write_voltage(self._cmd, stamp, u))
        self._last_stamp = stamp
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
        if not math.isfinite(r):
            self.refused_references += 1
            self.warn_throttled("bad-ref", f"refused non-finite reference {r}")
            return
        self.reference = r
        self.get_logger().info(f"reference = {r:g} m (from {topics.REFERENCE})")

    # ------------------------------------------------------------------ services
    def _srv_reset(self, request, response):  # noqa: ARG002
        if self.fault is None:
            response.message = "no fault latched"
        else:
            response.message = f"fault cleared (was: {self.fault})"
            self.fault = None
            self.get_logger().info(response.message)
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
            ("estimate_age_us_p50", a50), ("estimate_age_us_p99", a99), ("estimate_age_us_max", amax),
            ("callback_us_p50", cb50), ("callback_us_p99", cb99), ("callback_us_max", cbmax),
            ("period_jitter_us_p50", j50), ("period_jitter_us_p99", j99), ("period_jitter_us_max", jmax),
        ]
        if self.fault is not None:
            return 2, f"fault latched: {self.fault}", values
        if not self.samples:
            return 0, "waiting for estimates", values
        return 0, "OK", values

    def summary_lines(self):
        return [
            f"{self.samples} commands, {self.saturated} saturated, faults latched: {self.faults}"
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
