"""The conformance suite's ROS side: drive a running rig driver over its topics and record what it does.

The probe takes the controller's place: it must be the only publisher on the
voltage_cmd topic (the driver alone, no observer/controller).  Every command is
published from the joint_states callback, answering the sample just received, so
the sequence of phases is the same on every driver.  The records are judged by
:mod:`cartpole_ros.tools.conformance.checks` (no rclpy there).
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import deque

from cartpole_ros.ros import topics
from cartpole_ros.tools.conformance.declared import DECLARED_PARAMETERS, declared_from_parameters
from cartpole_ros.tools.conformance.errors import ConformanceError
from cartpole_ros.tools.conformance.pulses import (SIGN_CAP_S, SIGN_MIN_SAMPLES, SIGN_MIN_SPAN_S, SIGN_PHASES, pulse_run,
                                                   run_span_s)
from cartpole_ros.tools.conformance.record import Phase, Readback, Record, Sample

__all__ = ["ConformanceError", "Probe"]


BASE_V = 0.25  # the voltage held between probes (small: a real rig creeps, it does not run away)
PROBE_V = 0.75  # the value of injected commands: never to show in the readback
LAST_V = 0.5  # the last command before the watchdog silence (its first readback marks its arrival)


def _qos_names(info):
    rel = getattr(info.qos_profile.reliability, "name", str(info.qos_profile.reliability))
    dur = getattr(info.qos_profile.durability, "name", str(info.qos_profile.durability))
    return rel, dur


class Probe:
    def __init__(self, namespace: str = "", *, sign_pulse: bool = False, sign_pulse_v: float | None = None,
                 discovery_timeout_s: float = 20.0, log=print):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        ns = namespace.strip("/")
        self.prefix = f"/{ns}" if ns else ""
        self.sign_pulse = sign_pulse
        self.sign_pulse_v = sign_pulse_v
        self.discovery_timeout_s = discovery_timeout_s
        self.log = log
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("cartpole_conformance", context=self.context,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        # The probe plays the controller: it is scheduled as the controller is (SCHED_FIFO at the nodes'
        # priority, $CARTPOLE_RT_PRIORITY; one-line notice where not permitted), so a loaded host does not
        # make it answer late and blame the driver.  All threads: DDS's exist by now, the spinner inherits.
        from cartpole_ros.ros.nodes.realtime import apply_scheduling, default_priority

        self.scheduling = apply_scheduling(default_priority(os.environ), lock_memory=False)
        self._lock = threading.Lock()
        self._mode = None  # callable(sample) -> list of (stamp_ns, volts, form)
        self._published = deque(maxlen=4000)  # (stamp_ns, arrival_ns) of samples seen
        self._cmd = topics.make_voltage_cmd()
        self._n_samples = 0
        self._last_cmd_ns = None
        self.record: Record | None = None
        self._stop = False
        self._spinner = threading.Thread(target=self._spin, daemon=True)

    def t(self, topic: str) -> str:
        return self.prefix + topic

    # ------------------------------------------------------------------ plumbing
    def _spin(self):
        while not self._stop:
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - context shut down under us at the end
                if self._stop:
                    return
                raise

    def close(self):
        self._stop = True
        if self._spinner.is_alive():
            self._spinner.join(timeout=2.0)
        try:
            self.node.destroy_node()
        finally:
            self.context.try_shutdown()

    def _on_sample(self, msg):
        arrival = time.time_ns()
        stamp = topics.stamp_ns(msg)
        pair = topics.read_measurement(msg)
        x, th = pair if pair is not None else (math.nan, math.nan)
        self.record.samples.append(Sample(stamp, arrival, x, th, tuple(msg.name), len(msg.position),
                                          len(msg.velocity), len(msg.effort)))
        self._published.append((stamp, arrival))
        self._n_samples += 1
        mode = self._mode
        if mode is None:
            return
        for cmd_stamp, volts, form in mode(stamp):
            self._send(cmd_stamp, volts, form)

    def _send(self, stamp: int, volts: float, form: str = "ok"):
        from sensor_msgs.msg import JointState

        if form == "ok":
            msg = topics.write_voltage(self._cmd, stamp, volts)
        else:
            msg = JointState()
            topics.set_stamp(msg, stamp)
            if form == "wrong_name":
                msg.name, msg.effort = ["cart"], [volts]
            elif form == "position_only":
                msg.name, msg.position = [topics.CART_MOTOR], [volts]
            elif form == "two_efforts":
                msg.name, msg.effort = [], [volts, volts]
        self._cmd_pub.publish(msg)
        self._last_cmd_ns = now = time.time_ns()
        self.record.commands.append((now, stamp, volts, form))

    def _on_readback(self, msg):
        arrival = time.time_ns()
        v = msg.effort[0] if len(msg.effort) >= 1 else math.nan
        self.record.readbacks.append(Readback(topics.stamp_ns(msg), arrival, v, tuple(msg.name), len(msg.effort)))

    def _on_diagnostics(self, msg):
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            self.record.diagnostics.append((st.name, st.hardware_id, level, {kv.key: kv.value for kv in st.values}))

    def _wait_samples(self, n: int, timeout_s: float = 5.0):
        target = self._n_samples + n
        deadline = time.monotonic() + timeout_s
        while self._n_samples < target and time.monotonic() < deadline:
            time.sleep(0.001)

    def _run_phase(self, name: str, mode, seconds: float, min_samples: int | None = None, cap_s: float | None = None,
                   **info) -> Phase:
        """Run ``mode`` for ``seconds`` and at least ``min_samples`` samples (default: seconds' worth at the
        declared rate), so a slow driver gets the same number of samples in each phase (cap: 10 x seconds)."""
        start = time.time_ns()
        n0 = self._n_samples
        want = min_samples if min_samples is not None else int(seconds * self.record.declared.sample_rate_hz)
        self._mode = mode
        time.sleep(seconds)
        deadline = time.monotonic() + (cap_s - seconds if cap_s is not None else 9 * seconds + 1.0)
        while self._n_samples - n0 < want and time.monotonic() < deadline:
            time.sleep(0.002)
        ph = Phase(name, start, time.time_ns(), info)
        self.record.phases[name] = ph
        return ph

    # ------------------------------------------------------------------ discovery
    def _discover(self):
        from rcl_interfaces.srv import GetParameters

        node = self.node
        deadline = time.monotonic() + self.discovery_timeout_s
        js_topic = self.t(topics.JOINT_STATES)
        while time.monotonic() < deadline:
            pubs = node.get_publishers_info_by_topic(js_topic)
            # The endpoint is discovered before its node's name (_NODE_NAME_UNKNOWN_ until then).
            if pubs and all(not p.node_name.startswith("_NODE_") for p in pubs):
                break
            time.sleep(0.1)
        pubs = node.get_publishers_info_by_topic(js_topic)
        if not pubs:
            raise ConformanceError(f"no publisher on {js_topic} within {self.discovery_timeout_s:g} s "
                                   f"(is the driver running, in this ROS_DOMAIN_ID, with --namespace right?)")
        if len(pubs) > 1:
            raise ConformanceError(f"{len(pubs)} publishers on {js_topic}: the suite tests one driver")
        drv = pubs[0]
        fqn = (drv.node_namespace.rstrip("/") + "/" + drv.node_name) if drv.node_namespace != "/" else "/" + drv.node_name
        others = [p for p in node.get_publishers_info_by_topic(self.t(topics.VOLTAGE_CMD))
                  if p.node_name != node.get_name()]
        if others:
            raise ConformanceError(f"{others[0].node_name} also publishes {self.t(topics.VOLTAGE_CMD)}: run the "
                                   f"driver alone (no controller) for the conformance suite")
        # Declared figures: the driver's own parameters (judged by conformance.declared_from_parameters).
        cli = node.create_client(GetParameters, f"{fqn}/get_parameters")
        if not cli.wait_for_service(timeout_sec=max(1.0, deadline - time.monotonic())):
            raise ConformanceError(f"{fqn}/get_parameters: the driver's parameter service does not answer")
        vals = self._get_parameters(cli, fqn, DECLARED_PARAMETERS, deadline)
        if len(vals) != len(DECLARED_PARAMETERS):
            # rclpy answers nothing at all when one name is not declared: ask one by one to know which.
            vals = {}
            for name in DECLARED_PARAMETERS:
                vals.update(self._get_parameters(cli, fqn, (name,), deadline))
        declared = declared_from_parameters(vals, fqn)
        return fqn, declared

    def _get_parameters(self, cli, fqn: str, names, deadline: float) -> dict:
        """``{name: plain value}`` for the names the driver answered (None: declared but NOT_SET)."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        fut = cli.call_async(GetParameters.Request(names=list(names)))
        # The spinner thread is not running yet; a loaded machine may take seconds to answer.
        self.executor.spin_until_future_complete(fut, timeout_sec=max(10.0, deadline - time.monotonic()))
        if not fut.done() or fut.result() is None:
            raise ConformanceError(f"{fqn}/get_parameters: no answer")
        values = fut.result().values
        if len(values) != len(names):
            return {}
        out = {}
        for name, pv in zip(names, values):
            try:
                out[name] = parameter_value_to_python(pv)
            except RuntimeError:  # a type code rclpy does not know
                raise ConformanceError(f"{fqn}: parameter {name} has unknown parameter type {pv.type}") from None
        return out

    def _graph(self):
        g = {}
        for key, infos in (
                (topics.JOINT_STATES, self.node.get_publishers_info_by_topic(self.t(topics.JOINT_STATES))),
                (topics.APPLIED_VOLTAGE, self.node.get_publishers_info_by_topic(self.t(topics.APPLIED_VOLTAGE))),
                ("sub " + topics.VOLTAGE_CMD, [i for i in self.node.get_subscriptions_info_by_topic(
                    self.t(topics.VOLTAGE_CMD))])):
            g[key] = [(i.node_name, i.topic_type, *_qos_names(i)) for i in infos]
        return g

    # ------------------------------------------------------------------ the run
    def run(self) -> Record:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState

        qos = topics.qos_profile()
        fqn, declared = self._discover()
        self.record = rec = Record(declared=declared, driver_node=fqn, sign_pulse=self.sign_pulse)
        self.log(f"conformance: {self.scheduling.line}")
        self.log(f"conformance: driver {fqn}: {declared.sample_rate_hz:g} Hz, command timeout "
                 f"{declared.command_timeout_s * 1e3:g} ms, limit {declared.voltage_limit_v:g} V, resolution "
                 f"{declared.x_resolution_m:.4g} m / {declared.theta_resolution_rad:.4g} rad (its parameters)")
        self._cmd_pub = self.node.create_publisher(JointState, self.t(topics.VOLTAGE_CMD), qos)
        # The contract's QoS (depth 10), not a deeper history: a probe that fell behind would answer old
        # samples with stale commands; it drops what it cannot take instead (rate_jitter judges the median
        # period, which lost samples do not move).
        self.node.create_subscription(JointState, self.t(topics.JOINT_STATES), self._on_sample, qos)
        self.node.create_subscription(JointState, self.t(topics.APPLIED_VOLTAGE), self._on_readback, qos)
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, qos)
        self._spinner.start()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and (self._cmd_pub.get_subscription_count() < 1 or self._n_samples < 5
                                               or not rec.readbacks):
            time.sleep(0.02)
        if self._cmd_pub.get_subscription_count() < 1:
            raise ConformanceError(f"{fqn} does not subscribe {self.t(topics.VOLTAGE_CMD)}")
        rec.samples.clear()
        rec.readbacks.clear()

        timeout = declared.command_timeout_s
        period_ns = int(1e9 / declared.sample_rate_hz)
        lim = declared.voltage_limit_v

        def hold(v):
            return lambda stamp: [(stamp, v, "ok")]

        def alternate(bad):
            state = {"k": 0, "sent": 0}

            def mode(stamp):
                state["k"] += 1
                if state["k"] % 2:
                    return [(stamp, BASE_V, "ok")]
                out = bad(stamp, state["k"] // 2)
                state["sent"] += len(out)
                return out
            return mode, state

        # 1. passive: sampling only
        self._run_phase("passive", None, 1.0)
        # 2. baseline, then commands stamped between samples (published: never)
        self._run_phase("baseline", hold(BASE_V), 0.4)
        counter = {"sent": 0}

        def unpublished(stamp):
            counter["sent"] += 1
            return [(stamp, BASE_V, "ok"), (stamp + period_ns // 3, PROBE_V, "ok")]
        ph = self._run_phase("unpublished", unpublished, 0.3, base=BASE_V, probe=PROBE_V)
        ph.info["sent"] = counter["sent"]
        # 3. non-finite and malformed commands, each the only answer to its sample
        nonfinite = (math.nan, math.inf, -math.inf)
        mode, st = alternate(lambda stamp, i: [(stamp, nonfinite[i % 3], "ok")])
        ph = self._run_phase("nonfinite", mode, 0.3, base=BASE_V, probe=PROBE_V)
        ph.info["sent"] = st["sent"]
        forms = ("wrong_name", "position_only", "two_efforts")
        mode, st = alternate(lambda stamp, i: [(stamp, PROBE_V, forms[i % 3])])
        ph = self._run_phase("malformed", mode, 0.3, base=BASE_V, probe=PROBE_V)
        ph.info["sent"] = st["sent"]
        # 4. clamp: a few samples at twice the limit each way
        self._run_phase("clamp_pos", hold(2 * lim), 10 * period_ns / 1e9, min_samples=10)
        self._run_phase("clamp_back", hold(BASE_V), 0.1)
        self._run_phase("clamp_neg", hold(-2 * lim), 10 * period_ns / 1e9, min_samples=10)
        self._run_phase("settle", hold(BASE_V), 0.2)
        # 5. watchdog: one last command with a distinct value, then silence.  One only: the watchdog runs
        #    from the last command's arrival, which its first readback bounds from outside.
        once = {"sent": False}

        def last_one(stamp):
            if once["sent"]:
                return []
            once["sent"] = True
            return [(stamp, LAST_V, "ok")]
        self._wait_samples(2)
        self._mode = last_one
        self._wait_samples(2)
        self._mode = None
        last = self._last_cmd_ns
        rec.phases["last_value"] = Phase("last_value", last, last, {})
        ph = self._run_phase("watchdog", None, max(0.3, 4 * timeout), min_samples=0, base=LAST_V)
        ph.info["last_command_ns"] = last
        # 6. stale: one command answering a published sample older than the timeout (newer than any applied one)
        old = [s for s, a in self._published if a > last and time.time_ns() - s > (timeout + 0.02) * 1e9]
        sent_stale = {"done": False}
        info = {"probe": PROBE_V, "sent": 0, "age_s": math.nan}
        if old:
            stale_stamp = old[-1]  # the youngest sample that is stale: just beyond the timeout

            def stale(stamp):  # noqa: ARG001
                if sent_stale["done"]:
                    return []
                sent_stale["done"] = True
                info["sent"] = 1
                info["age_s"] = (time.time_ns() - stale_stamp) / 1e9
                return [(stale_stamp, PROBE_V, "ok")]
            self._run_phase("stale", stale, 0.15, min_samples=0, **info)
            rec.phases["stale"].info.update(info)
        # 7. future: stamps ahead of every sample, two periods and twice the timeout
        self._run_phase("pre_future", hold(BASE_V), 0.2)
        fut_state = {"k": 0, "sent": 0}

        def future(stamp):
            fut_state["k"] += 1
            if fut_state["k"] in (10, 60):
                ahead = 2 * period_ns if fut_state["k"] == 10 else int(2 * timeout * 1e9)
                fut_state["sent"] += 1
                return [(stamp, BASE_V, "ok"), (time.time_ns() + ahead, PROBE_V, "ok")]
            return [(stamp, BASE_V, "ok")]
        ph = self._run_phase("future", future, 0.3, base=BASE_V, probe=PROBE_V)
        ph.info["sent"] = fut_state["sent"]
        self._run_phase("quiet", None, max(0.2, 3 * timeout), min_samples=0)
        # 8. reset: ~/reset, then no command: 0 V while sampling goes on
        self._reset(fqn, rec)
        # 9. sign pulse (opt-in): +S, -S, +S -> back near rest.  Each pulse runs until the readback has shown it
        #    over SIGN_MIN_SPAN_S (60/120/60 ms: about a millimetre of travel) and SIGN_MIN_SAMPLES in a row,
        #    at most SIGN_CAP_S (0.6/1.2/0.6 s), so a slow driver gets the same evidence, never a long pulse.
        if self.sign_pulse:
            s = self.sign_pulse_v if self.sign_pulse_v is not None else 0.5 * lim
            for name, volts, span_min, n_min, cap in zip(SIGN_PHASES, (s, -s, s), SIGN_MIN_SPAN_S,
                                                         SIGN_MIN_SAMPLES, SIGN_CAP_S):
                self._run_pulse(name, hold(volts), volts, span_min, n_min, cap)
            self._run_phase("sign_rest", hold(0.0), 0.1, min_samples=0)
        self._mode = None
        # 10. diagnostics: at least one more 1 Hz message
        n = len(rec.diagnostics)
        deadline = time.monotonic() + 2.5
        while time.monotonic() < deadline and len(rec.diagnostics) <= n:
            time.sleep(0.05)
        rec.graph = self._graph()
        return rec

    def _run_pulse(self, name: str, mode, volts: float, span_min_s: float, n_min: int, cap_s: float) -> Phase:
        rec = self.record
        i_smp, i_rb = len(rec.samples), len(rec.readbacks)
        start = time.time_ns()
        self._mode = mode
        deadline = time.monotonic() + cap_s
        while time.monotonic() < deadline:
            time.sleep(0.01)
            ph = Phase(name, start, time.time_ns())
            pts = pulse_run(rec.samples[i_smp:], rec.readbacks[i_rb:], ph, volts)[1:]
            if len(pts) >= n_min and run_span_s(pts) >= span_min_s:
                break
        ph = Phase(name, start, time.time_ns(), {"volts": volts})
        rec.phases[name] = ph
        return ph

    def _reset(self, fqn: str, rec: Record):
        from std_srvs.srv import Trigger

        start = time.time_ns()
        cli = self.node.create_client(Trigger, f"{fqn}/reset")
        answered = None
        if cli.wait_for_service(timeout_sec=3.0):
            fut = cli.call_async(Trigger.Request())
            t_end = time.monotonic() + 3.0
            while not fut.done() and time.monotonic() < t_end:
                time.sleep(0.005)
            if fut.done() and fut.result() is not None:
                rec.reset_response = (fut.result().success, fut.result().message)
                answered = time.time_ns()
        time.sleep(0.15)
        rec.phases["reset"] = Phase("reset", start, time.time_ns(), {"answered_ns": answered or start})
