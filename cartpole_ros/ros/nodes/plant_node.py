"""plant_node: the generic rig node -- everything the topic contract promises, once, over any
:class:`cartpole_ros.core.rig_interface.Rig` (``rig_backend``: ``sim`` = :class:`cartpole_ros.core.sim_rig.SimulatedRig`).

Publishes /cartpole/joint_states (the rig's encoders), /cartpole/applied_voltage (the
voltage the rig applies at the sample instant, after clamp, watchdog and faults; same
stamp as the sample) and, when the rig has the exact state (a simulator),
/cartpole/true_state, all at the sensor rate; subscribes /cartpole/voltage_cmd.

Real-time mode (default)
    A dedicated sampling thread takes the samples against absolute deadlines on the
    monotonic clock (a late wake-up skips the missed periods, counted, and keeps the
    grid); it latches the rig and hands the sample to a publishing thread, so a
    publish that blocks in the middleware never delays the sampling or the physics.
    At SCHED_FIFO the sampling thread runs one priority above the node's other threads
    (and the other nodes' on the launcher's pinned CPU), as a rig's hardware clock would.
    Commands (executor thread) and samples meet under one lock.  The simulator is
    integrated up to each sample instant and up to each command's arrival (the old
    voltage until then).  ``hold_until_first_command``: the state is held at the
    initial state (as a hand holds the real pendulum) until a command releases it.
Lockstep mode (``lockstep: true``, rigs with the ``lockstep`` capability)
    The plant owns /clock: sample k has stamp t_k = k/sensor_rate_hz (simulated
    time from 0), and the plant integrates one period and takes sample k+1 only
    when the command stamped t_k has arrived (or after ``lockstep_timeout_s`` of
    wall time, counted).  u_k is applied from t_k: exactly the one-sample
    structure of :func:`cartpole_ros.core.simulate.simulate`.

Command rule (both modes; :class:`cartpole_ros.core.stamps.CommandGate`): a command
applies only when it is well formed, finite, stamped with the stamp of a sample this
plant published (real time: one of the last 256; not older than
``command_timeout_s``; not more than ``future_tolerance_s`` ahead of the clock) and
newer than the last applied one; the volts are clamped to ``rig.voltage_limit``.
Anything else is refused and counted by kind and never changes the loop's state, so
a foreign publisher cannot lock the genuine stream out.  Watchdog: no valid command
for longer than ``command_timeout_s`` -> 0 V and a throttled warning.

Hold and reset: ``~/reset`` puts the rig back to ``initial_state``, forgets every
sample and command stamp, and (real time, ``hold_until_first_command``) holds the
state again.  The hold is released only by an accepted command with a non-zero
voltage: a controller with a latched fault publishes stamped 0 V and so never
releases it, whatever the time between the recovery's service calls (docs/interfaces.md).

Services: ``~/reset`` (std_srvs/Trigger: back to ``initial_state``),
``~/push_cart`` (Trigger: cart impulse of ``push_cart_impulse_ns`` N*s),
``~/kick_pendulum`` (Trigger: adds ``kick_pendulum_rad_s`` to the pendulum rate);
the disturbances need a rig with the ``disturbances`` capability.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque

from rclpy.node import Node

from cartpole_ros.core import stamps
from cartpole_ros.ros import topics
from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.ros.nodes.common import NodeMixin, Param, Stat, rig_from_values, rig_params, run
from cartpole_ros.hardware.backends import make_rig, parse_spec

NODE_NAME = "plant_node"
LOCKSTEP_RESEND_S = 0.25  # re-publish an unanswered lockstep sample this often (idempotent downstream)...
# ...but only while a re-send can help: before the first answer, or after one of the plant's matched
# endpoints went away (a node died, is being respawned) until the next answer.  Otherwise the sample is on
# its way on reliable links and a re-send is a duplicate in every bag (seen under load: 7503 of 7501).
SUPERVISOR_PERIOD_S = 0.01
PUBLISH_QUEUE_MAX = 64  # samples waiting for the publishing thread (128 ms at 500 Hz); older ones are dropped
MIN_TIMEOUT_PERIODS = 3  # command_timeout_s >= this many sample periods (else every command is refused)
FINAL_READBACK_ACK_S = 0.1  # on shutdown: how long the final 0 V readback may wait for its readers' acknowledgements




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


def plant_params() -> list[Param]:
    def _state(v):
        return None if len(v) == 4 else f"must have 4 entries, got {len(v)}"

    def _backend(v):
        try:
            parse_spec(v)
        except CartpoleError as exc:
            return str(exc).replace("parameter 'rig_backend': ", "")
        return None

    return rig_params() + [
        Param("rate_hz", "double", "loop rate the gains were designed for, Hz (read-only design record)",
              read_only=True, lo=1e-3, hi=1e6),
        Param("sensor_rate_hz", "double", "encoder sampling rate = loop rate, Hz", read_only=True, lo=1e-3, hi=1e5),
        Param("physics_rate_hz", "double",
              "integration rate of the nonlinear model (fixed-step RK4), Hz; >= sensor_rate_hz "
              "(an integer multiple of it in lockstep)", read_only=True, lo=1e-3, hi=1e7),
        Param("initial_state", "double[]",
              "initial state [x m, theta rad, xdot m/s, thetadot rad/s]; used at start and by ~/reset",
              length=4, check=_state),
        Param("command_timeout_s", "double",
              "watchdog: 0 V after this long without a valid command; commands stamped older are refused, s",
              lo=1e-4, hi=60.0),
        Param("noise_seed", "integer", "seed of the measurement-noise generator (noise std from rig.*)",
              read_only=True, lo=0, hi=2**31 - 1),
        Param("hold_until_first_command", "bool",
              "real-time mode: hold the initial state until the first valid command arrives (after start and "
              "after ~/reset), as a hand holds the real pendulum", default=True),
        Param("push_cart_impulse_ns", "double", "impulse ~/push_cart applies to the cart, N*s",
              lo=-100.0, hi=100.0, default=0.1),
        Param("kick_pendulum_rad_s", "double", "angular-rate step ~/kick_pendulum gives the pendulum, rad/s",
              lo=-100.0, hi=100.0, default=0.2),
        Param("lockstep", "bool", "lockstep mode: own /clock, advance one period per answered sample",
              read_only=True, default=False),
        Param("lockstep_timeout_s", "double",
              "lockstep: wall seconds to wait for the command answering a sample before advancing "
              "without it (counted)", lo=1e-3, hi=3600.0, default=1.0),
        Param("lockstep_clock_first", "bool",
              "lockstep: publish /clock t_k before sample k (the observer's and controller's clock callbacks "
              "then run while they wait, off the loop's path); false = after the sample", read_only=True,
              default=True),
        Param("paused", "bool", "do not take the next sample while true (lockstep: the loop waits; real time: "
              "no sample is taken -- a start gate, e.g. until a recorder listens; plant time runs on once "
              "started)", default=False),
        Param("duration_s", "double",
              "stop sampling after this much plant time (s; simulated time in lockstep); 0 = run until stopped",
              read_only=True, lo=0.0, hi=1e9, default=0.0),
        Param("rig_backend", "string",
              "the rig behind the node: 'sim' (the simulator; other backends register in "
              "cartpole_ros/hardware/backends.py, e.g. serial:PORT)", read_only=True, default="sim",
              check=_backend),
        Param("future_tolerance_s", "double",
              "a command stamped more than this (+2 sample periods) ahead of the plant's clock is refused, s",
              lo=0.0, hi=10.0, default=stamps.DEFAULT_FUTURE_TOLERANCE_S),
        Param("start_timeout_s", "double",
              "lockstep: wall seconds to wait for a voltage_cmd publisher and a joint_states subscriber "
              "before the first sample (then start anyway, with a warning)", lo=0.0, hi=3600.0, default=10.0),
    ]



class PlantNode(NodeMixin, Node):
    NODE_NAME = NODE_NAME

    def __init__(self):
        super().__init__(NODE_NAME)
        p = self.setup_common(plant_params())
        self.lockstep = bool(p["lockstep"])
        self.rate = p["sensor_rate_hz"]
        self.period_ns = int(round(1e9 / self.rate))
        self.substeps = int(round(p["physics_rate_hz"] / self.rate))
        self.rig = make_rig(p["rig_backend"], p)
        caps = self.rig.capabilities
        if self.lockstep and not caps.lockstep:
            raise CartpoleError(f"parameter 'lockstep': rig_backend {p['rig_backend']!r} runs in real time only")
        if abs(p["rate_hz"] - self.rate) > 1e-9 * self.rate:
            self.get_logger().warning(f"sensor_rate_hz {self.rate:g} Hz differs from the design's rate_hz "
                                      f"{p['rate_hz']:g} Hz: the discrete gains assume {p['rate_hz']:g} Hz")
        if self.get_parameter("use_sim_time").value:
            self.get_logger().warning("use_sim_time is ignored by the plant: it keeps (and, in lockstep, "
                                      "publishes) the time itself")
        self._apply_timeout()
        self.gate = stamps.CommandGate(self.rig.limits.voltage_limit_v, self.timeout_ns)
        qos = topics.qos_profile()
        self._js = topics.make_joint_states()
        self._ts = topics.make_true_state()
        self._av = topics.make_voltage_cmd()
        self._js_pub = self.loop_publisher(type(self._js), topics.JOINT_STATES)
        self._ts_pub = self.loop_publisher(type(self._ts), topics.TRUE_STATE) if caps.true_state else None
        self._av_pub = self.loop_publisher(type(self._av), topics.APPLIED_VOLTAGE)
        self._cmd_sub = self.create_subscription(type(self._js), topics.relative(topics.VOLTAGE_CMD),
                                                 self._on_command_lockstep if self.lockstep else self._on_command, qos)
        from cartpole_ros.ros.urdf import publish_robot_description

        self._robot_description_pub = publish_robot_description(self, rig_from_values(p))  # latched URDF (issue 14)
        from std_srvs.srv import Trigger

        self.create_service(Trigger, "~/reset", self._srv_reset)
        self.create_service(Trigger, "~/push_cart", self._srv_push_cart)
        self.create_service(Trigger, "~/kick_pendulum", self._srv_kick_pendulum)

        # counters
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

        # state of the loop
        self._lock = threading.Lock()  # rig + loop state: sampling thread vs executor (commands, services)
        self._cmd_active = False  # a valid command is being held (not timed out)
        self._ever_commanded = False
        self._last_cmd_stamp = -(1 << 62)
        self._last_cmd_arrival = 0
        self._at_end_stop = 0
        self._latest_sample_stamp = -(1 << 62)
        self.rig_no_new_sample = 0  # periods the rig had no new sample for (nothing published)
        self._last_sample_ns = None
        self._done = False
        self._duration_ns = int(round(p["duration_s"] * 1e9))
        self._queued: list[tuple[str, float]] = []  # lockstep: disturbances/reset for the next advance
        self._future_tol_ns = stamps.future_tolerance_ns(p["future_tolerance_s"], self.period_ns)

        if self.lockstep:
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
        else:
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

    # ------------------------------------------------------------------ parameters
    def cross_check(self, values, changed):
        try:
            rig = rig_from_values(values)
        except CartpoleError as exc:
            return str(exc)
        if values["physics_rate_hz"] < values["sensor_rate_hz"]:
            return (f"physics_rate_hz ({values['physics_rate_hz']:g} Hz) must be >= sensor_rate_hz "
                    f"({values['sensor_rate_hz']:g} Hz)")
        x0 = values["initial_state"]
        if abs(x0[0]) > rig.rail_half_length:
            return f"initial_state x = {x0[0]:g} m is beyond the rail (|x| <= {rig.rail_half_length:g} m)"
        floor = MIN_TIMEOUT_PERIODS / values["sensor_rate_hz"]
        if values["command_timeout_s"] < floor:
            return (f"command_timeout_s {values['command_timeout_s']:g} s is shorter than {MIN_TIMEOUT_PERIODS} "
                    f"sample periods ({floor:g} s): every command would be refused as stale")
        return None

    def _apply_timeout(self):
        self.timeout_ns = int(self.params["command_timeout_s"] * 1e9)
        if hasattr(self, "gate"):
            self.gate.timeout_ns = self.timeout_ns

    def apply_parameters(self, changed):
        if "command_timeout_s" in changed:
            self._apply_timeout()
        if "initial_state" in changed and hasattr(self.rig, "set_initial_state"):
            self.rig.set_initial_state(self.params["initial_state"])
        if "hold_until_first_command" in changed and not self.lockstep:
            self._hold = bool(self.params["hold_until_first_command"])

    def hardware_id(self) -> str:
        return self.rig.capabilities.hardware_id

    # ------------------------------------------------------------------ shared pieces
    def _publish_sample(self, stamp: int) -> None:
        """Latch the rig at ``stamp`` and publish (lockstep) or hand off (real time) the sample."""
        rig = self.rig
        reading = rig.read(stamp)
        self._note_reading(reading)
        if reading.latched_ns != stamp:
            # A device rig latches when its request reaches it (a little after ``stamp``) and may have no new
            # sample this period (a serial answer missed): publish the latch instant, never a repeat.
            if reading.latched_ns <= self._latest_sample_stamp:
                self.rig_no_new_sample += 1
                return
            stamp = reading.latched_ns
        state = rig.true_state() if self._ts_pub is not None else None
        volts = rig.applied_voltage()
        self.gate.sample(stamp)
        self.samples += 1
        self._latest_sample_stamp = stamp
        if self.lockstep:
            self._publish_now(stamp, reading.x_m, reading.theta_rad, state, volts)
        else:
            item = (stamp, reading.x_m, reading.theta_rad, state, volts)
            with self._outbox_ready:
                if len(self._outbox) >= PUBLISH_QUEUE_MAX:
                    self._outbox.popleft()
                    self.publish_dropped += 1
                self._outbox.append(item)
                self._outbox_ready.notify()
        self.on_sample_taken(stamp)

    # Public measurement hooks (no-ops here): `cartpole bench` subclasses the plant and
    # overrides these, nothing else.  Called with the plant's lock held: keep them short.
    def on_sample_taken(self, stamp_ns: int) -> None:
        """Sample ``stamp_ns`` was latched and handed to publishing."""

    def on_command_accepted(self, stamp_ns: int, latency_us: float) -> None:
        """The command answering sample ``stamp_ns`` was applied, ``latency_us`` after the sample."""

    def on_sampling_done(self) -> None:
        """``duration_s`` was reached: no more samples."""

    def _publish_now(self, stamp, x, theta, state, volts) -> None:
        self._js_pub.publish(topics.write_measurement(self._js, stamp, x, theta))
        if state is not None:
            self._ts_pub.publish(topics.write_state(self._ts, stamp, state))
        self._av_pub.publish(topics.write_voltage(self._av, stamp, volts))

    def _note_reading(self, reading) -> None:
        side = reading.at_end_stop
        if side and side != self._at_end_stop:
            self.end_stop_hits += 1
            self.warn_throttled("endstop", f"cart hit the rail end stop at x = {reading.x_m:+.3f} m "
                                           f"({self.end_stop_hits} hits so far)")
        self._at_end_stop = side
        if reading.fault:
            self.warn_throttled("rig-fault", f"rig fault: {reading.fault}")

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

    def on_shutdown(self) -> None:
        """Stopping (signal, launcher gone): sampling stopped, 0 V first, said in the log."""
        self._stop_threads()
        was = self.rig.applied_voltage()
        at_ns = time.time_ns() if not self.lockstep else self._t_ns
        self.rig.stop(at_ns)
        # The final readback, so that a listener sees the rig's last applied voltage (0 V) on the
        # applied-voltage topic and not the last loop voltage; acknowledged before the process
        # goes (bounded: the launcher's death gives the nodes 0.5 s in all).  Real time only: in
        # lockstep every readback answers one sample of the simulated clock.
        if not self.lockstep:
            from rclpy.duration import Duration

            stamp = max(at_ns, self._latest_sample_stamp + 1)
            self._av_pub.publish(topics.write_voltage(self._av, stamp, self.rig.applied_voltage()))
            self._av_pub.wait_for_all_acked(Duration(seconds=FINAL_READBACK_ACK_S))
        self.get_logger().info(f"stopping: 0 V applied (was {was:+.3f} V)")

    def _trip_watchdog(self, age_ns: int, at_ns: int) -> None:
        self.rig.stop(at_ns)
        self._cmd_active = False
        self.watchdog_trips += 1
        self._watchdog_trip_delay_ms = age_ns / 1e6
        self._throttle["watchdog-still"] = time.monotonic()  # the "still" reminder comes later
        self.warn_throttled("watchdog", f"watchdog: no valid command for {age_ns / 1e6:.1f} ms "
                                        f"(command_timeout_s {self.params['command_timeout_s']:g}): applying 0 V")

    # ------------------------------------------------------------------ real-time mode
    def _held(self) -> bool:
        return (not self.lockstep) and getattr(self.rig, "held", False)

    def _catch_up(self, now: int) -> None:
        """Apply the watchdog cut-off at its exact time (the rig integrates to it)."""
        if self._held():
            return
        if self._cmd_active and now - self._last_cmd_arrival > self.timeout_ns:
            self._trip_watchdog(self.timeout_ns, self._last_cmd_arrival + self.timeout_ns)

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

    def _stop_threads(self) -> None:
        if not self.lockstep:
            self._stop.set()
            with self._outbox_ready:
                self._outbox_ready.notify_all()
            for t in (self._sampler_thread, self._publisher_thread):
                if t.is_alive() and t is not threading.current_thread():
                    t.join(timeout=1.0)

    def destroy_node(self):
        self._stop_threads()
        try:
            self.rig.close()
        except Exception:  # noqa: BLE001 - shutting down
            pass
        return super().destroy_node()

    # ------------------------------------------------------------------ lockstep mode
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
        if self._cmd_active and self._t_ns - self._last_cmd_sim >= self.timeout_ns:
            self._trip_watchdog(self._t_ns - self._last_cmd_sim, self._t_ns)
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

    # ------------------------------------------------------------------ services
    def _apply_disturbance(self, kind: str, value: float, now_ns: int) -> None:
        if kind == "push":
            self.rig.push_cart(value, now_ns)
        else:
            self.rig.kick_pendulum(value, now_ns)

    def _do_reset(self) -> None:
        self.rig.reset(tuple(self.params["initial_state"]))
        self.gate.reset()  # forget every sample and command stamp
        self._at_end_stop = 0
        self._cmd_active = False
        self._ever_commanded = False
        self._last_cmd_stamp = -(1 << 62)
        if not self.lockstep and not self._hold:
            self.rig.start_clock(time.time_ns())

    def _now_or_queue(self, kind: str, value: float = 0.0) -> str:
        if self.lockstep and self._ls_awaiting:
            self._queued.append((kind, value))
            return f"at t = {self._t_ns / 1e9:.4f} s (lockstep: before the next period)"
        if self.lockstep:
            now = self._t_ns
            if kind == "reset":
                self._do_reset()
            else:
                self._apply_disturbance(kind, value, now)
            return "now"
        with self._lock:
            now = time.time_ns()
            self._catch_up(now)
            if kind == "reset":
                self._do_reset()
            else:
                self._apply_disturbance(kind, value, now)
        return "now"

    def _srv_reset(self, request, response):  # noqa: ARG002
        when = self._now_or_queue("reset")
        response.success = True
        response.message = f"plant reset to initial_state {list(self.params['initial_state'])} {when}"
        self.get_logger().info(response.message)
        return response

    def _disturb(self, response, kind: str, param: str, what: str):
        """Apply (or queue, in lockstep, for the next step) the disturbance ``kind`` of size ``params[param]``."""
        if not self.rig.capabilities.disturbances:
            response.success = False
            response.message = f"rig {self.rig.capabilities.hardware_id} takes no disturbances (a simulator does)"
            return response
        size = self.params[param]
        when = self._now_or_queue(kind, size)
        response.success = True
        response.message = what.format(size) + f" {when}"
        self.get_logger().info(response.message)
        return response

    def _srv_push_cart(self, request, response):  # noqa: ARG002
        return self._disturb(response, "push", "push_cart_impulse_ns", "cart impulse {:g} N*s applied")

    def _srv_kick_pendulum(self, request, response):  # noqa: ARG002
        return self._disturb(response, "kick", "kick_pendulum_rad_s", "pendulum kicked by {:g} rad/s")

    # ------------------------------------------------------------------ diagnostics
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


def main(args=None) -> int:
    return run(PlantNode, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
