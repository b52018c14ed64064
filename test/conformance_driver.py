"""A minimal rig driver node for the conformance tests, with switches that break one rule each.

Test-only (not installed).  It is a small, complete driver over a
:class:`~cartpole_ros.core.rig_interface.Rig` (``--backend example`` or ``serial:PORT``):
samples on a timer, publishes joint_states and the applied-voltage readback
stamped with the latch instant, applies a command only when it answers a published
sample, is finite, well-formed, not stale and not from the future, clamps, runs a
watchdog, serves ``~/reset``, reports /diagnostics.  ``--break FAULT`` removes one
of those (the mutation tests check that the suite's matching check goes red):

    no_watchdog     never cuts to 0 V
    accepts_nan     applies NaN / inf (passed to the rig unclamped)
    accepts_stale   no age check, and any stamp newer than the last applied one
    accepts_future  no future check, and any stamp newer than the last applied one
    wrong_sign      motor wired the wrong way round (readback still says what was asked)
    no_clamp        passes any voltage through (over a rig whose amplifier has no limit)
    wrong_clock     stamps from the monotonic clock instead of the system clock
    wrong_rate      samples at 80 % of the rate it declares (sensor_rate_hz)

``--declare NAME=JSON`` declares a parameter with any value instead (the suite must refuse it in one line).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections import deque

import rclpy
from rclpy.node import Node

from cartpole_ros.ros import topics
from cartpole_ros.core.rig import RigParams

FAULTS = ("none", "no_watchdog", "accepts_nan", "accepts_stale", "accepts_future", "wrong_sign", "no_clamp",
          "wrong_clock", "wrong_rate")


class WrongSign:
    """The motor leads swapped: the rig gets -V, the driver believes (and reports) +V."""

    def __init__(self, rig):
        self.rig, self.limits, self.capabilities = rig, rig.limits, rig.capabilities
        self._asked = 0.0

    def read(self, now_ns):
        return self.rig.read(now_ns)

    def write(self, volts, now_ns):
        self._asked = -self.rig.write(-volts, now_ns)
        return self._asked

    def applied_voltage(self):
        return self._asked

    def stop(self, now_ns):
        self.write(0.0, now_ns)

    def reset(self, initial_state=None):
        self.rig.reset(initial_state)
        self._asked = 0.0

    def status(self):
        return self.rig.status()

    def open(self):
        self.rig.open()

    def close(self):
        self.rig.close()


class Naive(WrongSign):
    """A rig that takes any number as a voltage and reports it (NaN included): no defence of its own."""

    def write(self, volts, now_ns):
        self.rig.write(volts if math.isfinite(volts) else 0.0, now_ns)
        self._asked = volts
        return volts


class Driver(Node):
    def __init__(self, rig, fault: str, rate_hz: float, timeout_s: float, rigp: RigParams, declare=None):
        super().__init__("conformance_driver")
        from rcl_interfaces.msg import ParameterDescriptor

        self.rig, self.fault = rig, fault
        declare = declare or {}
        params = {**{f"rig.{k}": v for k, v in dataclasses.asdict(rigp).items()},
                  "sensor_rate_hz": rate_hz, "command_timeout_s": timeout_s}
        for name, value in {**params, **declare}.items():
            # --declare: what a careless driver might declare (any type), for the suite's error tests
            if name in declare:
                self.declare_parameter(name, value, ParameterDescriptor(dynamic_typing=True))
            else:
                self.declare_parameter(name, value)
        self.timeout_ns = int(timeout_s * 1e9)
        qos = topics.qos_profile()
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        self.js, self.av = topics.make_joint_states(), topics.make_voltage_cmd()
        self.js_pub = self.create_publisher(JointState, topics.JOINT_STATES, qos)
        self.av_pub = self.create_publisher(JointState, topics.APPLIED_VOLTAGE, qos)
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos)
        self.create_subscription(JointState, topics.VOLTAGE_CMD, self.on_command, qos)
        self.create_service(Trigger, "~/reset", self.on_reset)
        self.published = deque(maxlen=256)
        self.last_stamp = -1
        self.last_arrival = None
        self.count = dict(samples=0, commands_applied=0, refused_nonfinite=0, refused_malformed=0, refused_stale=0,
                          refused_future=0, refused_unpublished=0, watchdog_trips=0, end_stop_hits=0)
        self.create_timer(1.0 / (0.8 * rate_hz if fault == "wrong_rate" else rate_hz), self.on_sample)
        self.create_timer(1.0, self.on_diagnostics)

    def on_sample(self):
        now = time.time_ns()
        if self.last_arrival is not None and now - self.last_arrival > self.timeout_ns and self.fault != "no_watchdog":
            self.rig.stop(now)
            self.last_arrival = None
            self.count["watchdog_trips"] += 1
        r = self.rig.read(now)
        if r.fault is not None:
            self.rig.stop(now)
        if self.published and r.latched_ns <= self.published[-1]:
            return  # no new sample
        stamp = time.monotonic_ns() if self.fault == "wrong_clock" else r.latched_ns
        self.published.append(stamp)
        self.js_pub.publish(topics.write_measurement(self.js, stamp, r.x_m, r.theta_rad))
        self.av_pub.publish(topics.write_voltage(self.av, stamp, self.rig.applied_voltage()))
        self.count["samples"] += 1

    def on_command(self, msg):
        arrival = time.time_ns()
        u, stamp, c = topics.read_voltage(msg), topics.stamp_ns(msg), self.count
        if self.fault == "wrong_clock":
            arrival = time.monotonic_ns()
        if u is None:
            c["refused_malformed"] += 1
            return
        if not math.isfinite(u) and self.fault != "accepts_nan":
            c["refused_nonfinite"] += 1
            return
        if arrival - stamp > self.timeout_ns and self.fault != "accepts_stale":
            c["refused_stale"] += 1
            return
        if stamp > arrival and self.fault != "accepts_future":
            c["refused_future"] += 1
            return
        loose = self.fault in ("accepts_stale", "accepts_future")
        if stamp <= self.last_stamp or (stamp not in self.published and not loose):
            c["refused_unpublished"] += 1
            return
        lim = self.rig.limits.voltage_limit_v
        if self.fault not in ("no_clamp", "accepts_nan"):
            u = max(-lim, min(lim, u))
        self.rig.write(u, arrival)
        self.last_stamp, self.last_arrival = stamp, arrival
        c["commands_applied"] += 1

    def on_reset(self, request, response):  # noqa: ARG002
        self.rig.reset()
        self.last_arrival = None
        response.success, response.message = True, "rig reset, 0 V until the next command"
        return response

    def on_diagnostics(self):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        st = self.rig.status()
        msg = DiagnosticArray()
        msg.header.stamp = topics.time_msg(time.time_ns())
        values = {**{k: str(v) for k, v in self.count.items()}, "applied_voltage_v": str(self.rig.applied_voltage()),
                  **st.values}
        msg.status = [DiagnosticStatus(level=bytes([st.level]), name=f"cartpole_ros: {self.get_name()}",
                                       message=st.message, hardware_id=self.rig.capabilities.hardware_id,
                                       values=[KeyValue(key=k, value=v) for k, v in values.items()])]
        self.diag_pub.publish(msg)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--backend", default="example")
    ap.add_argument("--break", dest="fault", choices=FAULTS, default="none")
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--timeout", type=float, default=0.05)
    ap.add_argument("--declare", action="append", default=[], metavar="NAME=JSON",
                    help="declare parameter NAME with this value instead (any type; the driver runs as before)")
    args = ap.parse_args(argv)
    import json

    declare = {}
    for item in args.declare:
        name, _, value = item.partition("=")
        declare[name] = json.loads(value)
    from cartpole_ros.hardware.example_backend import ExampleRig
    from cartpole_ros.hardware.serial_rig import SerialRig, parse_serial_spec
    from cartpole_ros.core.rig_interface import RigLimits

    rigp = RigParams()
    limit = 1000.0 if args.fault == "no_clamp" else rigp.voltage_limit  # no_clamp: an amplifier without a limit
    limits = RigLimits(limit, rigp.rail_half_length, rigp.x_resolution, rigp.theta_resolution, args.rate)
    if args.backend == "example":
        rig = ExampleRig(limits)
    else:
        port, baud = parse_serial_spec(args.backend)
        rig = SerialRig(port, limits, baud=baud)
    rig.open()
    if args.fault == "wrong_sign":
        rig = WrongSign(rig)
    elif args.fault == "accepts_nan":
        rig = Naive(rig)
    rclpy.init()
    node = Driver(rig, args.fault, args.rate, args.timeout, rigp, declare)
    # Scheduled as every driver node is (SCHED_FIFO at the nodes' priority; notice where not permitted).
    import os

    from cartpole_ros.ros.nodes.realtime import apply_scheduling, default_priority

    print(f"conformance_driver: {apply_scheduling(default_priority(os.environ), lock_memory=False).line}", flush=True)
    print(f"conformance_driver: {args.backend}, break={args.fault}", flush=True)
    from rclpy.experimental import EventsExecutor

    executor = EventsExecutor() if "--events" in sys.argv else rclpy.executors.SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001 - SIGINT shut the context down under the executor
        if rclpy.ok():
            raise
    finally:
        rig.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
