"""plant_node's lockstep mode: the plant owns /clock and advances one period per answered sample.

Sample k has stamp t_k = k/sensor_rate_hz (simulated time from 0); the plant integrates one period
and takes sample k+1 only when the command stamped t_k has arrived (nodes/plant_command.py,
``_on_command_lockstep``) or after ``lockstep_timeout_s`` of wall time (counted).  u_k is applied
from t_k: exactly the one-sample structure of :func:`cartpole_ros.core.simulate.simulate`.  A
supervisor timer (steady clock) starts the loop once it is matched, resumes it after a pause, and
re-sends an unanswered sample while a re-send can help.  Mixed into
:class:`cartpole_ros.ros.nodes.plant_node.PlantNode`.
"""

from __future__ import annotations

import time

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.ros import topics

LOCKSTEP_RESEND_S = 0.25  # re-publish an unanswered lockstep sample this often (idempotent downstream)...
# ...but only while a re-send can help: before the first answer, or after one of the plant's matched
# endpoints went away (a node died, is being respawned) until the next answer.  Otherwise the sample is on
# its way on reliable links and a re-send is a duplicate in every bag (seen under load: 7503 of 7501).
SUPERVISOR_PERIOD_S = 0.01


class PlantLockstep:
    """The lockstep loop: its start, one advance per answered sample, timeouts and re-sends."""

    def _setup_lockstep(self, p: dict) -> None:
        """The lockstep part of the node's state, /clock and the supervisor timer."""
        from rosgraph_msgs.msg import Clock

        if abs(p["physics_rate_hz"] / self.rate - self.substeps) > 1e-9:
            raise CartpoleError(f"parameter 'physics_rate_hz' ({p['physics_rate_hz']:g} Hz) must be an integer "
                                f"multiple of sensor_rate_hz ({self.rate:g} Hz) in lockstep mode")
        self._clock_msg = Clock()
        self._clock_pub = self.loop_publisher(Clock, topics.CLOCK)
        self._k = 0
        self._t_ns = 0
        self._ls_started = False
        self._ls_clock_first = bool(p["lockstep_clock_first"])
        self._ls_links = (0, 0)  # (voltage_cmd publishers, joint_states subscribers) last seen
        self._ls_link_lost = False  # an endpoint went away since the last answer
        self._ls_awaiting = False
        self._ls_sent = 0
        self._ls_resends_now = 0
        self._last_cmd_sim = 0
        self._supervisor = self.create_timer(SUPERVISOR_PERIOD_S, self._ls_supervise, clock=self._steady)
        self.get_logger().info(
            f"lockstep: {self.rate:g} Hz samples, {self.substeps} RK4 steps each; waiting for a voltage_cmd "
            f"publisher and a joint_states subscriber (at most {p['start_timeout_s']:g} s)")

    def _ls_supervise(self) -> None:
        if self._done or self.params["paused"]:
            return
        if not self._ls_started:
            matched = self._cmd_sub.get_publisher_count() >= 1 and self._js_pub.get_subscription_count() >= 1
            waited = time.monotonic() - self._started_mono
            if matched or waited >= self.params["start_timeout_s"]:
                if not matched:
                    self.get_logger().warning(
                        f"lockstep: starting after {waited:.1f} s without "
                        + ("a voltage_cmd publisher" if self._cmd_sub.get_publisher_count() < 1
                           else "a joint_states subscriber"))
                else:
                    self.get_logger().info("lockstep: loop matched, first sample")
                self._ls_started = True
                # the links as the loop starts: what matched before the first sample is no change
                self._ls_links = (self._cmd_sub.get_publisher_count(), self._js_pub.get_subscription_count())
                self._ls_publish()
            return
        if not self._ls_awaiting:
            self._ls_publish()  # resumed after a pause
            return
        links = (self._cmd_sub.get_publisher_count(), self._js_pub.get_subscription_count())
        if links != self._ls_links:
            if links[0] < self._ls_links[0] or links[1] < self._ls_links[1]:
                self._ls_link_lost = True  # a reader or the controller went: re-send until answered again
            self._ls_links = links
        waited = (time.perf_counter_ns() - self._ls_sent) * 1e-9
        if waited >= self.params["lockstep_timeout_s"]:
            self.lockstep_timeouts += 1
            self.warn_throttled("ls-timeout", f"lockstep: no command for sample t = {self._t_ns / 1e9:.4f} s "
                                              f"after {waited:.2f} s: advancing without it "
                                              f"({self.lockstep_timeouts} timeouts)")
            self._ls_advance()
        elif waited >= LOCKSTEP_RESEND_S * (self._ls_resends_now + 1) and (
                self.commands_answered == 0 or self._ls_link_lost):
            # Re-send the same sample: a message lost before every link was matched.
            # Observer and controller answer a repeated stamp with their stored answer.
            self._ls_resends_now += 1
            self.lockstep_resends += 1
            self._clock_pub.publish(self._clock_msg)
            self._js_pub.publish(self._js)
            if self._ts_pub is not None:
                self._ts_pub.publish(self._ts)
            self._av_pub.publish(self._av)

    def _ls_publish(self) -> None:
        t_ns = self._t_ns
        if self._duration_ns and t_ns > self._duration_ns:
            self._done = True
            self._ls_awaiting = False
            self._supervisor.cancel()
            self.get_logger().info(f"lockstep: duration_s reached: {self.samples} samples, t = "
                                   f"{(t_ns - self.period_ns) / 1e9:.4f} s; sampling stopped")
            self.on_sampling_done()
            return
        self._ls_awaiting = True
        self._ls_resends_now = 0
        self._ls_sent = time.perf_counter_ns()
        # /clock t_k is never ahead of sample k (the nodes' checks need no more).  Published first
        # (default), the observer's and controller's time-source callbacks run while they wait for
        # sample k / estimate k instead of delaying them (bench.profile: deliver_js, deliver_est).
        c = self._clock_msg.clock
        c.sec, c.nanosec = divmod(t_ns, topics.NS)
        clock_first = self._ls_clock_first
        if clock_first:
            self._clock_pub.publish(self._clock_msg)
        self._publish_sample(t_ns)
        if not clock_first:
            self._clock_pub.publish(self._clock_msg)

    def _ls_advance(self) -> None:
        """Integrate one period from t_k (u_k held) and take sample k+1."""
        t_cb = time.perf_counter_ns()
        self._ls_awaiting = False
        self._watchdog_lockstep()
        reset = False
        for kind, value in self._queued:
            if kind == "reset":
                reset = True
            else:
                self._apply_disturbance(kind, value, self._t_ns)
        self._queued.clear()
        if reset:
            self._do_reset()
        else:
            self.rig.step_period(self.substeps)
        self._k += 1
        self._t_ns = self._stamp_of(self._k)
        self.sample_cb.add((time.perf_counter_ns() - t_cb) / 1e3)
        if not self.params["paused"]:
            self._ls_publish()

    def _stamp_of(self, k: int) -> int:
        return k * self.period_ns if 1e9 % self.rate == 0 else int(round(k * 1e9 / self.rate))
