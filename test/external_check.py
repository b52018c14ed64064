#!/usr/bin/env python3
"""An independent ROS 2 client that checks the running graph from outside.

Plain rclpy and standard messages only: nothing from cartpole_ros is imported,
so this is what any other ROS 2 program sees of the graph (the topic contract
of docs/interfaces.md, nothing more).

While the graph runs (e.g. ``cartpole launch --duration 30``) it

  * waits for /cartpole/joint_states; t = stamp - t0 where t0 is the stamp of the
    first sample it receives (wall-clock stamps), or 0 when the stamps are
    simulated time from 0 (the graph in lockstep);
  * publishes /cartpole/reference (std_msgs/Float64) = STEP metres once t >= AT
    (default 0.5 m at 3 s), after the controller's subscription has matched, and
    again every REPUBLISH_S of sample time, as a setpoint source holding its value
    does: a writer sees the reader matched before the reader has matched the writer,
    and a volatile sample sent in between is lost (seen beside two CPU-bound
    processes: the step never reached the controller).  The tests read the sample
    from which the controller used it from the loop itself, not from this time;
  * watches /cartpole/joint_states, /cartpole/voltage_cmd, /cartpole/state_estimate,
    /cartpole/true_state and /cartpole/reference;
  * ends when the graph stops publishing (no sample for --idle s), at --duration
    of sample time, or after --timeout wall seconds;

then prints one JSON object: message counts, max |theta|, final x, the estimate's
RMS error against the true state (matched by stamp, after --settle s) and a
pass/fail per criterion:

  >= --min-messages on each of joint_states, voltage_cmd, state_estimate, true_state;
  max |theta| < --theta-max rad; |final x - step| < --final-tol m;
  estimate RMS error (x) < --est-rms m.

Exit status 0 when every criterion passed, 1 otherwise, 2 when no graph was seen.
``--save FILE.npz`` also stores the raw series (for the integration tests).

Environment: ROS_DOMAIN_ID as the graph; ROS_AUTOMATIC_DISCOVERY_RANGE is set to
LOCALHOST unless given.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

JOINT_STATES = "/cartpole/joint_states"
VOLTAGE = "/cartpole/voltage_cmd"
ESTIMATE = "/cartpole/state_estimate"
TRUE_STATE = "/cartpole/true_state"
REFERENCE = "/cartpole/reference"
REPUBLISH_S = 0.1  # s of sample time between publications of the held reference
WATCHED = ("joint_states", "voltage_cmd", "state_estimate", "true_state")
SIM_TIME_LIMIT_NS = 10**8 * 10**9  # stamps below ~3 years are simulated time, not the wall clock


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


class Checker:
    def __init__(self, node, step: float, at: float):
        self.node = node
        self.step, self.at = step, at
        self.t0_ns: int | None = None
        self.last_t = -1.0
        self.last_sample_wall: float | None = None
        self.published_at: float | None = None
        self.published_wall: float | None = None
        self.last_published_t: float | None = None
        self.counts = {k: 0 for k in (*WATCHED, "reference")}
        self.meas: list[tuple] = []  # (stamp_ns, x, theta)
        self.cmd: list[tuple] = []  # (stamp_ns, u, receive wall time - stamp)
        self.est: list[tuple] = []  # (stamp_ns, x, theta, xdot, thetadot)
        self.true: list[tuple] = []
        self.refs: list[tuple] = []  # (wall time, value)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        self.pub = node.create_publisher(Float64, REFERENCE, 10)
        # Kept: unpausing waits until each is matched at the DDS level, not only seen in the graph.
        self.loop_subs = [node.create_subscription(JointState, JOINT_STATES, self.on_meas, qos),
                          node.create_subscription(JointState, VOLTAGE, self.on_cmd, qos),
                          node.create_subscription(JointState, ESTIMATE, self.on_est, qos),
                          node.create_subscription(JointState, TRUE_STATE, self.on_true, qos)]
        node.create_subscription(Float64, REFERENCE, self.on_ref, 10)
        # The writers' side of each match (docs/interfaces.md: every node reports
        # `subscribers <topic>` per loop publisher on /diagnostics): a volatile writer sends a
        # reader it has not matched yet nothing, so unpausing waits for these too.
        from diagnostic_msgs.msg import DiagnosticArray

        self.writer_matches: dict[str, int] = {}
        node.create_subscription(DiagnosticArray, "/diagnostics", self.on_diag, 50)

    def on_diag(self, msg):
        for status in msg.status:
            for kv in status.values:
                if kv.key.startswith("subscribers /"):
                    self.writer_matches[kv.key.split(" ", 1)[1]] = int(kv.value)

    def writers_matched(self) -> bool:
        """Every loop publisher reports at least as many matched readers as the graph shows
        subscriptions of its topic (ours among them)."""
        return all(self.writer_matches.get(sub.topic_name, -1) >= self.node.count_subscribers(sub.topic_name)
                   for sub in self.loop_subs)

    def on_meas(self, msg):
        self.counts["joint_states"] += 1
        s = stamp_ns(msg)
        if self.t0_ns is None:
            # Wall-clock stamps: time zero is the first sample seen.  Stamps near
            # zero are simulated time that starts at 0 (lockstep): keep them.
            self.t0_ns = s if s > SIM_TIME_LIMIT_NS else 0
        self.last_t = max(self.last_t, (s - self.t0_ns) * 1e-9)
        self.last_sample_wall = time.monotonic()
        if len(msg.position) >= 2:
            self.meas.append((s, msg.position[0], msg.position[1]))

    def on_cmd(self, msg):
        now = time.time()
        self.counts["voltage_cmd"] += 1
        if msg.effort:
            s = stamp_ns(msg)
            self.cmd.append((s, msg.effort[0], now - s * 1e-9))

    def on_est(self, msg):
        self.counts["state_estimate"] += 1
        if len(msg.position) >= 2 and len(msg.velocity) >= 2:
            self.est.append((stamp_ns(msg), msg.position[0], msg.position[1], msg.velocity[0], msg.velocity[1]))

    def on_true(self, msg):
        self.counts["true_state"] += 1
        if len(msg.position) >= 2:
            vel = list(msg.velocity[:2]) + [math.nan] * (2 - len(msg.velocity[:2]))
            self.true.append((stamp_ns(msg), msg.position[0], msg.position[1], *vel))

    def on_ref(self, msg):
        self.counts["reference"] += 1
        self.refs.append((time.time(), msg.data))

    def maybe_publish(self):
        if self.step is None or self.t0_ns is None or self.last_t < self.at:
            return
        due = self.last_published_t is None or self.last_t >= self.last_published_t + REPUBLISH_S
        if due and self.pub.get_subscription_count() > 0:
            self.pub.publish(Float64(data=float(self.step)))
            self.last_published_t = self.last_t
            if self.published_at is None:
                self.published_at = self.last_t
                self.published_wall = time.time()


def rms(values) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else math.nan


def analyse(c: Checker, args) -> dict:
    out: dict = {"counts": dict(c.counts), "step_m": args.step, "step_at_s": args.at}
    out["reference_published_at_s"] = c.published_at
    out["duration_seen_s"] = round(c.last_t, 4) if c.t0_ns is not None else None
    t0 = c.t0_ns or 0
    true_by_stamp = {s: row for s, *row in c.true}
    if c.true:
        thetas = [abs(r[2]) for r in c.true]
        out["max_abs_theta_rad"] = max(thetas)
        out["final_x_m"] = c.true[-1][1]
        tail = [r[1] for r in c.true if (r[0] - c.true[-1][0]) * 1e-9 >= -2.0]
        out["mean_x_last_2s_m"] = sum(tail) / len(tail)
        out["final_error_m"] = abs(c.true[-1][1] - args.step)
    errs_x, errs_th, matched = [], [], 0
    for s, x, th, *_ in c.est:
        if (s - t0) * 1e-9 < args.settle:
            continue
        row = true_by_stamp.get(s)
        if row is None:
            continue
        matched += 1
        errs_x.append(x - row[0])
        errs_th.append(th - row[1])
    out["estimate_matched"] = matched
    out["estimate_rms_x_m"] = rms(errs_x)
    out["estimate_rms_theta_rad"] = rms(errs_th)
    if c.cmd:
        out["max_abs_u_v"] = max(abs(r[1]) for r in c.cmd)
    if c.cmd and c.t0_ns:  # wall-clock stamps (not lockstep): receive time - sample stamp
        lat = sorted(r[2] * 1e3 for r in c.cmd)
        out["latency_ms_median"] = lat[len(lat) // 2]
        out["latency_ms_p99"] = lat[min(len(lat) - 1, int(0.99 * len(lat)))]
    checks = {f"min_messages_{k}": c.counts[k] >= args.min_messages for k in WATCHED}
    checks["max_abs_theta"] = out.get("max_abs_theta_rad", math.inf) < args.theta_max
    checks["final_x"] = out.get("final_error_m", math.inf) < args.final_tol
    checks["estimate_rms"] = out["estimate_rms_x_m"] < args.est_rms if matched else False
    if c.step is not None:
        checks["reference_published"] = c.published_at is not None
    out["checks"] = checks
    out["passed"] = all(checks.values())
    return out


def save(c: Checker, path: str) -> None:
    import numpy as np

    t0 = c.t0_ns or 0

    def arr(rows, width):
        a = np.array(rows, dtype=float).reshape(-1, width)
        if a.size:
            a[:, 0] = (np.array([r[0] for r in rows], dtype=np.int64) - t0) * 1e-9
        return a

    np.savez(
        path,
        joint_states=arr(c.meas, 3),
        voltage_cmd=arr(c.cmd, 3),
        state_estimate=arr(c.est, 5),
        true_state=arr(c.true, 5),
        reference_published_at=np.array([math.nan if c.published_at is None else c.published_at]),
        t0_ns=np.array([t0], dtype=np.int64),
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--step", type=float, default=0.5, help="reference to publish, m (default 0.5)")
    p.add_argument("--no-publish", action="store_true", help="only watch (someone else publishes the reference)")
    p.add_argument("--at", type=float, default=3.0, help="publish it at this sample time, s (default 3)")
    p.add_argument("--duration", type=float, default=None, help="stop at this sample time, s (default: when the graph stops)")
    p.add_argument("--timeout", type=float, default=120.0, help="wall-clock limit, s")
    p.add_argument("--wait", type=float, default=30.0, help="wall seconds to wait for the first sample")
    p.add_argument("--idle", type=float, default=1.0, help="the graph has stopped after this long without a sample, s")
    p.add_argument("--settle", type=float, default=1.0, help="estimate error counted from this sample time, s")
    p.add_argument("--min-messages", type=int, default=1000)
    p.add_argument("--theta-max", type=float, default=0.05)
    p.add_argument("--final-tol", type=float, default=0.01)
    p.add_argument("--est-rms", type=float, default=0.005)
    p.add_argument("--save", metavar="FILE.npz")
    p.add_argument("--ready-file", metavar="PATH", help="touched once the subscriptions exist")
    p.add_argument("--unpause", metavar="NODE",
                   help="set parameter paused=false on NODE (e.g. plant_node, started paused in lockstep) once "
                   "every watched topic has a publisher, so that no sample is missed")
    args = p.parse_args(argv)

    rclpy.init(args=[])
    node = rclpy.create_node("external_check")
    checker = Checker(node, None if args.no_publish else args.step, args.at)
    try:  # much cheaper per message; spun with a timeout only (see CONTRIBUTING.md)
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor()
    except ImportError:
        executor = SingleThreadedExecutor()
    executor.add_node(node)
    if args.ready_file:
        open(args.ready_file, "w").close()
    start = time.monotonic()
    status = 0
    unpause = None
    if args.unpause:
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        unpause = AsyncParameterClient(node, args.unpause)
    try:
        while True:
            executor.spin_once(timeout_sec=0.05)
            checker.maybe_publish()
            now = time.monotonic()
            if unpause is not None:
                topics_up = all(sub.get_publisher_count() >= 1 for sub in checker.loop_subs)
                if topics_up and checker.writers_matched() and unpause.services_are_ready():
                    unpause.set_parameters([Parameter("paused", Parameter.Type.BOOL, False)])
                    unpause = None
                    start = now  # --wait counts from here
            if now - start > args.timeout:
                break
            if checker.last_sample_wall is None:
                if now - start > args.wait:
                    break
                continue
            if now - checker.last_sample_wall > args.idle:
                break
            if args.duration is not None and checker.last_t >= args.duration:
                break
    except KeyboardInterrupt:
        pass
    finally:
        result = analyse(checker, args)
        if args.save:
            save(checker, args.save)
        node.destroy_node()
        rclpy.try_shutdown()
    if checker.t0_ns is None:
        result["error"] = f"no sample on {JOINT_STATES} within {args.wait:g} s"
        status = 2
    elif not result["passed"]:
        status = 1
    print(json.dumps(result, default=float))
    return status


if __name__ == "__main__":
    sys.exit(main())
