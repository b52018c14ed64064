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

from cartpole_ros.ros.nodes import early_signals

early_signals.install()  # first: a stop signal during the imports below ends the process quietly

import sys  # noqa: E402 - after the early signal handling, as every import below
import threading  # noqa: E402
import time  # noqa: E402

from rclpy.node import Node  # noqa: E402

from cartpole_ros.core import stamps  # noqa: E402
from cartpole_ros.ros import topics  # noqa: E402
from cartpole_ros.core.errors import CartpoleError  # noqa: E402
from cartpole_ros.ros.nodes.common import NodeMixin, rig_from_values, run  # noqa: E402
from cartpole_ros.ros.nodes.plant_command import PlantCommands  # noqa: E402
from cartpole_ros.ros.nodes.plant_diagnostics import PlantDiagnostics  # noqa: E402
from cartpole_ros.ros.nodes.plant_lockstep import PlantLockstep  # noqa: E402
from cartpole_ros.ros.nodes.plant_params import MIN_TIMEOUT_PERIODS, plant_params  # noqa: E402
from cartpole_ros.ros.nodes.plant_realtime import PlantRealtime  # noqa: E402
from cartpole_ros.ros.nodes.plant_services import PlantServices  # noqa: E402
from cartpole_ros.hardware.backends import make_rig  # noqa: E402

NODE_NAME = "plant_node"
FINAL_READBACK_ACK_S = 0.1  # on shutdown: how long the final 0 V readback may wait for its readers' acknowledgements


class PlantNode(PlantCommands, PlantRealtime, PlantLockstep, PlantServices, PlantDiagnostics, NodeMixin, Node):
    """The plant: its topics and state here; by concern, in the mixins (one module each):
    plant_command.py (the command rule and the watchdog), plant_realtime.py (the sampling and
    publishing threads), plant_lockstep.py (the lockstep stepping), plant_services.py (reset and
    disturbances), plant_diagnostics.py (counters, /diagnostics, summary, measurement hooks);
    its parameters in plant_params.py."""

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
        self._setup_services()

        self._setup_counters()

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
            self._setup_lockstep(p)
        else:
            self._setup_realtime(p, caps)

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
            self._hand_off((stamp, reading.x_m, reading.theta_rad, state, volts))
        self.on_sample_taken(stamp)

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

    def destroy_node(self):
        self._stop_threads()
        try:
            self.rig.close()
        except Exception:  # noqa: BLE001 - shutting down
            pass
        return super().destroy_node()


def main(args=None) -> int:
    return run(PlantNode, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
